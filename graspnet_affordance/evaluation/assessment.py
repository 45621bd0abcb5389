"""Automatic assessment of shape-model matches (seed Appendix B, Algorithms 9-11).

A match of shape model i in an image is

* **not found** when its score does not exceed the model threshold t*_i;
* **invalid** when it was found but the image has no ground-truth box at all;
* **correct** when, for *any* ground-truth grasp type G_m of the image, the match
  box overlaps the type's box with IoU > 0.2 (Algorithm 10) and the hand
  orientation error HOE < 30 degrees (Algorithm 11);
* **wrong** otherwise.

Comparing against every ground-truth type of the image (not just the model's own
type) is what lets a model generalise across categories (a glass-bottom model on a
mug's rim) and what makes types that share one grasp region (overhand / underhand
pairs of spatulas, bowls, drills) harmless: a match is correct if it agrees with
either of them. Types whose hand orientation is arbitrary (balls) are assessed by
IoU only (``orientation_free``).

HOE (Algorithm 11) is the mean, over the hand orientations O_i of the model's
training samples, of the rotation angle between O_i and the ground truth. For a
rotationally symmetric (girdle) ground truth the ground truth is the whole circle
of orientations spanned by its two axes u1, u2, and the error is taken to its
nearest member, the normalised projection of O_i onto span(u1, u2) (de Granville
2008). The seed's pseudo-code compares that projection with O_gt; its text
defines O_min as the ground-truth orientation closest to O_i, so the error used
here is angle(O_i, O_min), which is what "respects the symmetry" requires.

Pure numpy / torch: everything is batched over matches with leading dims.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from graspnet_affordance import geometry as G
from graspnet_affordance.vision.boxes import box_iou

__all__ = ["AssessmentConfig", "CORRECT", "WRONG", "INVALID", "NOT_FOUND", "VERDICTS", "GroundTruth", "box_iou",
           "girdle_axes", "project_to_girdle", "hand_orientation_error", "assess_matches", "assess_against"]

CORRECT, WRONG, INVALID, NOT_FOUND = 0, 1, 2, 3
VERDICTS = ("correct", "wrong", "invalid", "not found")


@dataclass(frozen=True)
class AssessmentConfig:
    """Algorithm 9's thresholds: a match is correct with IoU above one and hand-orientation error below the other.

    Step II's validation labels and the evaluation share them.
    """

    iou_threshold: float = 0.2
    hoe_threshold_deg: float = 30.0
    orientation_free: tuple[str, ...] = ("ball",)  # categories judged by IoU only (any hand orientation fits)

    def __post_init__(self) -> None:
        if not 0 <= self.iou_threshold < 1 or not self.hoe_threshold_deg > 0:
            raise ValueError(f"need 0 <= iou_threshold < 1 and hoe_threshold_deg > 0, got {self}")


class GroundTruth(NamedTuple):
    """What a match is compared with, per ground-truth grasp type (G types, leading dims ``...``).

    box: (..., G, 4) or, for both cameras, (..., G, 2, 4) boxes, NaN where a type has none;
    q: (..., G, 4) hand orientations (the box's source sample, camera frame);
    girdle: (..., G) bool rotationally symmetric ground truth, with axes (..., G, 2, 4) its circle;
    orientation_free: (..., G) bool, judged by IoU only (balls). None: all False.
    """

    box: np.ndarray
    q: np.ndarray
    girdle: np.ndarray | None = None
    axes: np.ndarray | None = None
    orientation_free: np.ndarray | None = None


def girdle_axes(q_gt: Tensor, axis: Tensor) -> Tensor:
    """The two orthonormal quaternions spanning a girdle through ``q_gt`` about a symmetry ``axis``.

    Rotating the hand by phi about the axis (applied on the left, in the frame the
    quaternions are expressed in) gives ``cos(phi/2) q + sin(phi/2) (0, a) q``: the
    circle spanned by u1 = q and u2 = (0, a) (x) q, which are orthogonal unit quaternions.

    Args:
        q_gt: (..., 4) unit quaternions (w, x, y, z); axis: (..., 3) symmetry axes (normalised here).
    Returns:
        (..., 2, 4) the axes u1, u2.
    """
    if q_gt.shape[-1] != 4 or axis.shape[-1] != 3:
        raise ValueError(f"expected q_gt (..., 4) and axis (..., 3), got {tuple(q_gt.shape)}, {tuple(axis.shape)}")
    a = axis / axis.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(axis.dtype).tiny)
    pure = torch.cat([torch.zeros_like(a[..., :1]), a], -1)
    q_gt, pure = torch.broadcast_tensors(q_gt, pure)
    return torch.stack([q_gt, G.quat_multiply(pure, q_gt)], -2)


def project_to_girdle(q: Tensor, axes: Tensor) -> Tensor:
    """Nearest member of the girdle span(u1, u2) to each quaternion (up to sign).

    Args:
        q: (..., 4) unit quaternions; axes: (..., 2, 4) orthonormal u1, u2 (broadcast against q).
    Returns:
        (..., 4) unit quaternions ``((q.u1) u1 + (q.u2) u2) / |.|``; where q is orthogonal to the
        plane every member is equally far and u1 is returned.
    """
    if q.shape[-1] != 4 or axes.shape[-2:] != (2, 4):
        raise ValueError(f"expected q (..., 4) and axes (..., 2, 4), got {tuple(q.shape)}, {tuple(axes.shape)}")
    c = (q.unsqueeze(-2) * axes).sum(-1, keepdim=True)  # (..., 2, 1)
    p = (c * axes).sum(-2)
    n = p.norm(dim=-1, keepdim=True)
    u1 = torch.broadcast_to(axes[..., 0, :], p.shape)
    return torch.where(n > 1e-12, p / n.clamp_min(1e-12), u1)


def hand_orientation_error(q_est: Tensor, q_gt: Tensor, girdle: Tensor | None = None,
                           axes: Tensor | None = None, mask: Tensor | None = None) -> Tensor:
    """Algorithm 11: mean rotation angle between the model's hand orientations and the ground truth.

    Args:
        q_est: (..., S, 4) hand orientations of the training samples the model was learned from.
        q_gt: (..., 4) ground-truth hand orientation.
        girdle: (...,) bool, ground truth is rotationally symmetric (default all False).
        axes: (..., 2, 4) girdle axes u1, u2 where ``girdle`` (default :func:`girdle_axes` is the caller's job).
        mask: (..., S) bool, real samples (padding otherwise; default all real).
    Returns:
        (...) mean angle in radians (NaN where a row has no real sample).
    """
    if q_est.dim() < 2 or q_est.shape[-1] != 4 or q_gt.shape[-1] != 4:
        raise ValueError(f"expected q_est (..., S, 4) and q_gt (..., 4), got {tuple(q_est.shape)}, "
                         f"{tuple(q_gt.shape)}")
    batch = torch.broadcast_shapes(q_est.shape[:-2], q_gt.shape[:-1])
    S = q_est.shape[-2]
    q_est = q_est.expand(*batch, S, 4)
    target = q_gt.unsqueeze(-2).expand(*batch, S, 4)
    if girdle is not None and bool(torch.as_tensor(girdle).any()):
        if axes is None:
            raise ValueError("girdle ground truth needs its axes (..., 2, 4)")
        proj = project_to_girdle(q_est, axes.unsqueeze(-3))
        target = torch.where(torch.as_tensor(girdle, device=q_est.device).expand(batch)[..., None, None], proj,
                             target)
    angle = G.quat_angle(q_est, target)  # (..., S)
    m = torch.ones_like(angle, dtype=torch.bool) if mask is None else mask.expand(*batch, S)
    n = m.sum(-1)
    total = torch.where(m, angle, torch.zeros_like(angle)).sum(-1)
    return torch.where(n > 0, total / n.clamp_min(1), torch.full_like(total, math.nan))


def assess_matches(score, threshold, match_box, q_est, truth: GroundTruth, q_mask=None, iou_threshold: float = 0.2,
                   hoe_threshold_deg: float = 30.0) -> np.ndarray:
    """Algorithm 9 for M matches at once, each against the G ground-truth types of its image.

    Args:
        score: (M,) match scores; threshold: (M,) or scalar model thresholds t*.
        match_box: (M, 4) match boxes [x0, y0, x1, y1].
        q_est: (M, S, 4) hand orientations of each model's training samples; q_mask: (M, S) bool.
        truth: the match's image's :class:`GroundTruth`, boxes (M, G, 4) in the match's camera.
        iou_threshold, hoe_threshold_deg: the seed's 0.2 and 30 degrees.
    Returns:
        (M,) int verdicts: CORRECT, WRONG, INVALID or NOT_FOUND (see :data:`VERDICTS`).
    """
    gt_box, gt_q, gt_girdle, gt_axes, orientation_free = truth
    score = np.asarray(score, float).reshape(-1)
    M = score.shape[0]
    gt_box = np.asarray(gt_box, float)
    match_box = np.asarray(match_box, float)
    if match_box.shape != (M, 4) or gt_box.ndim != 3 or gt_box.shape[0] != M or gt_box.shape[2] != 4:
        raise ValueError(f"expected match_box ({M}, 4) and gt_box ({M}, G, 4), got {match_box.shape}, "
                         f"{gt_box.shape}")
    Gn = gt_box.shape[1]
    found = score > np.broadcast_to(np.asarray(threshold, float), (M,))
    has_box = np.isfinite(gt_box).all(-1)  # (M, G)
    iou = np.nan_to_num(box_iou(match_box[:, None, :], gt_box), nan=0.0)
    q_est_t = torch.as_tensor(np.asarray(q_est, float))
    gt_q_t = torch.as_tensor(np.nan_to_num(np.asarray(gt_q, float), nan=0.0))
    if q_est_t.shape[0] != M or gt_q_t.shape != (M, Gn, 4):
        raise ValueError(f"expected q_est ({M}, S, 4) and gt_q ({M}, {Gn}, 4), got {tuple(q_est_t.shape)}, "
                         f"{tuple(gt_q_t.shape)}")
    girdle = None if gt_girdle is None else torch.as_tensor(np.asarray(gt_girdle, bool))
    axes = None if gt_axes is None else torch.as_tensor(np.asarray(gt_axes, float))
    mask = None if q_mask is None else torch.as_tensor(np.asarray(q_mask, bool))[:, None, :]
    hoe = hand_orientation_error(q_est_t[:, None], gt_q_t, girdle, axes, mask).numpy()  # (M, G)
    hoe_ok = np.degrees(np.nan_to_num(hoe, nan=np.inf)) < hoe_threshold_deg
    if orientation_free is not None:
        hoe_ok = hoe_ok | np.asarray(orientation_free, bool)
    correct = (has_box & (iou > iou_threshold) & hoe_ok).any(-1)
    valid = has_box.any(-1)
    out = np.where(correct, CORRECT, np.where(valid, WRONG, INVALID))
    return np.where(found, out, NOT_FOUND).astype(np.int64)


def assess_against(gt, box, q_est, q_mask=None, camera: int = 0, iou_threshold: float = 0.2,
                   hoe_threshold_deg: float = 30.0) -> np.ndarray:
    """Algorithm 9 for M found matches in one image against that image's ground truth.

    Args:
        gt: the image's :class:`GroundTruth` with boxes (G, 2, 4) in both cameras, as
            :meth:`~graspnet_affordance.detection.images.ImageDataModule.ground_truth` gives it.
        box: (M, 4) match boxes in camera ``camera`` (0 left, 1 right); q_est (M, S, 4), q_mask (M, S).
    Returns:
        (M,) verdicts (every match counts as found).
    """
    gt_box, gt_q, girdle, axes, free = gt
    M = len(box)
    rep = lambda a: None if a is None else np.repeat(np.asarray(a)[None], M, 0)  # noqa: E731
    truth = GroundTruth(rep(gt_box[:, camera]), rep(gt_q), rep(girdle), rep(axes), rep(free))
    return assess_matches(np.zeros(M), -np.inf, box, q_est, truth, q_mask, iou_threshold, hoe_threshold_deg)
