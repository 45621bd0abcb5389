"""Hand-orientation errors of well-placed hypotheses: how far off the orientation is where the boxes are right.

* :func:`location_hoe` - per hypothesis Algorithm 11's HOE against the ground-truth grasp types whose boxes it
  gets right in both images (the smallest over them), NaN where it gets none right (or only types judged by IoU
  alone, the balls);
* :func:`hoe_histogram` - counts of such errors in bins, per grasp type, for the histogram figure;
* :func:`hoe_figure` - that figure: one panel per category, one bar series per grasp type, the 30 degree bound.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from graspnet_affordance.evaluation.assessment import AssessmentConfig, box_iou, hand_orientation_error

__all__ = ["location_hoe", "hoe_histogram", "hoe_figure", "HOE_BINS"]

HOE_BINS = np.arange(0.0, 181.0, 10.0)  # degrees


def location_hoe(boxes: np.ndarray, q_est: np.ndarray, q_mask: np.ndarray | None, gt: tuple,
                 config: AssessmentConfig | None = None) -> np.ndarray:
    """(H,) degrees: each hypothesis's hand-orientation error (Algorithm 11) against the ground-truth types its
    boxes get right in both images (IoU above ``config.iou_threshold`` in each), the smallest over them.

    Args:
        boxes: (H, 2, 4) left and right boxes; q_est: (H, S, 4) the hand orientations each recommends, q_mask:
            (H, S) the real ones (None: all).
        gt: the view's ground truth (:class:`~graspnet_affordance.evaluation.assessment.GroundTruth`, boxes
            (G, 2, 4) in both cameras).
    Returns:
        NaN where no orientation-bound type is right by location.
    """
    c = config or AssessmentConfig()
    gt_box, gt_q, girdle, axes, free = gt
    boxes, gt_box = np.asarray(boxes, float), np.asarray(gt_box, float)
    H, Gn = len(boxes), len(gt_box)
    if H == 0:
        return np.zeros(0)
    iou = np.nan_to_num(box_iou(boxes[:, None], gt_box[None]), nan=0.0)  # (H, G, 2)
    ok = (iou > c.iou_threshold).all(-1) & np.isfinite(gt_box).all(-1).all(-1)[None]
    if free is not None:
        ok &= ~np.asarray(free, bool)[None]
    qe = torch.as_tensor(np.asarray(q_est, float))[:, None]  # (H, 1, S, 4)
    qg = torch.as_tensor(np.nan_to_num(np.asarray(gt_q, float)))[None].expand(H, Gn, 4)
    g = None if girdle is None else torch.as_tensor(np.asarray(girdle, bool))[None].expand(H, Gn)
    ax = None if axes is None else torch.as_tensor(np.asarray(axes, float))[None].expand(H, Gn, 2, 4)
    mask = None if q_mask is None else torch.as_tensor(np.asarray(q_mask, bool))[:, None]
    hoe = np.degrees(hand_orientation_error(qe, qg, g, ax, mask).numpy())  # (H, G)
    hoe = np.where(ok, hoe, np.inf).min(-1)
    return np.where(np.isfinite(hoe), hoe, np.nan)


def hoe_histogram(hoe_deg: np.ndarray, groups: Sequence[str], bins: np.ndarray = HOE_BINS) -> dict[str, list[int]]:
    """Per grasp type (sorted) the counts of the finite errors ``hoe_deg`` (N,) of its hypotheses (``groups``
    (N,)) in ``bins`` (B + 1 edges, degrees): {group: B counts}."""
    hoe_deg, groups = np.asarray(hoe_deg, float), np.asarray(groups, str)
    ok = np.isfinite(hoe_deg)
    return {str(g): np.histogram(hoe_deg[ok & (groups == g)], bins)[0].tolist() for g in sorted(set(groups[ok]))}


def hoe_figure(histogram: dict[str, list[int]], bins: np.ndarray = HOE_BINS, bound_deg: float = 30.0,
               title: str = "hand-orientation error of the location-right hypotheses"):
    """One panel per category (the part of a group before ``/``), each grasp type's counts as a step line; the
    bound of Algorithm 9 as a vertical line. Returns the matplotlib figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cats = sorted({g.partition("/")[0] for g in histogram})
    n = max(1, len(cats))
    cols = min(5, n)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.6 * rows), squeeze=False)
    for ax, cat in zip(axes.flat, cats, strict=False):
        for g, counts in histogram.items():
            if g.partition("/")[0] == cat:
                ax.stairs(counts, bins, label=f"{g.partition('/')[2]} ({sum(counts)})")
        ax.axvline(bound_deg, color="k", lw=0.8, ls="--")
        ax.set_title(cat, fontsize=9)
        ax.set_xlabel("HOE (degrees)", fontsize=8)
        ax.legend(fontsize=6)
    for ax in list(axes.flat)[len(cats):]:
        ax.axis("off")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def twist_swing(q_from: torch.Tensor, q_to: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The rotation from ``q_from`` to ``q_to`` (both (..., 4), camera frame), ``q_to q_from^-1``, split into a twist
    about the camera's viewing (z) axis followed by a swing about an axis in the image plane (swing-twist
    decomposition): (twist (...,) in (-pi, pi], swing (...,) in [0, pi]) radians. A twist is what an in-image
    rotation of the view shows; a swing turns the part out of the image plane (another aspect)."""
    from graspnet_affordance import geometry as G

    rel = G.quat_multiply(q_to, G.quat_conjugate(q_from))
    rel = torch.where(rel[..., :1] < 0, -rel, rel)
    twist = 2 * torch.atan2(rel[..., 3], rel[..., 0])
    twist = torch.remainder(twist + torch.pi, 2 * torch.pi) - torch.pi
    half = twist / 2
    t = torch.stack([half.cos(), torch.zeros_like(half), torch.zeros_like(half), half.sin()], -1)
    swing = G.quat_multiply(rel, G.quat_conjugate(t))  # rel = swing (x) twist
    return twist, 2 * torch.acos(swing[..., 0].abs().clamp(max=1.0))
