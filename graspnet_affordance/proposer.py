"""GraspProposer: ranked grasp hypotheses for a new stereo pair from a learned shape-model bank (seed §7.4).

For a stereo pair (left, right images; optionally their background images, which
suppresses everything but the object as the seed assumes the foreground is known,
and a category restriction, the seed's match-within-class), every shape model of the
bank is matched in the left image (Hough seeds and TPS-RPM; all models sharing a
codebook in one batched call), then in the right image from seeds on the left match's
epipolar line at the disparities of ``depth_range`` (a rectified rig; otherwise the
right image is matched on its own). Matches whose left score exceeds the model's
threshold t* are kept, and each becomes a :class:`GraspHypothesis`:

* grasp type (``group`` = ``category/grasp type``) and its aspect cluster;
* score (the left match's) and the grasp-region boxes in both images;
* the 3-D grasp location: the two box centres triangulated with the rig's P matrices
  (left camera frame, the data set's units); a right match whose centre does not reproject
  with the left one within ``epipolar_tolerance`` pixels (it breaks the stereo constraint) is
  dropped, and the hypothesis has no right box and no location;
* the hand orientation in the left camera frame: for a unidirectional (Watson) type
  the mean of the orientations the model was learned from (principal axis of their
  scatter, sign-free); for a rotationally symmetric (girdle) type the circle spanned
  by the two principal axes, reported as its member nearest to a given current hand
  orientation (its first axis without one) together with the axes.

Usage::

    proposer = GraspProposer.from_run("outputs/2026-12-15/10-00-00")
    for h in proposer.propose(left, right, background_left=bg_l, background_right=bg_r, category="mug")[:3]:
        print(h.group, h.score, h.location, h.orientation)
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from graspnet_affordance import geometry as G
from graspnet_affordance.assessment import project_to_girdle
from graspnet_affordance.data.format import Camera, read_dataset
from graspnet_affordance.tasks.visual_learning import DEFAULTS, PAS_OPTIONS, match_bank, match_options, shadow_model
from graspnet_affordance.vision.codebook import PASCodebook
from graspnet_affordance.vision.contact import suppress_background
from graspnet_affordance.vision.pas import extract_pas

__all__ = ["GraspHypothesis", "GraspProposer", "mean_orientation"]


def mean_orientation(q: torch.Tensor, mask: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Sign-free mean of unit quaternions and the plane of the best girdle through them.

    Args:
        q: (..., S, 4); mask: (..., S) bool (default all real).
    Returns:
        mean (..., 4): principal eigenvector of ``sum q q^T`` (canonical sign);
        axes (..., 2, 4): the two leading eigenvectors (u1 = mean, u2), spanning the girdle.
    """
    w = torch.ones(q.shape[:-1], dtype=q.dtype, device=q.device) if mask is None else mask.to(q.dtype)
    scatter = (q.unsqueeze(-1) * q.unsqueeze(-2) * w[..., None, None]).sum(-3)
    _, vec = torch.linalg.eigh(scatter)
    u1, u2 = G.quat_canonical(vec[..., :, -1]), vec[..., :, -2]
    return u1, torch.stack([u1, u2], -2)


@dataclass
class GraspHypothesis:
    """One proposed grasp. Boxes are [x0, y0, x1, y1] pixels; location (3,) in the left camera frame;
    orientation (4,) unit quaternion (w, x, y, z) in the left camera frame; ``axes`` (2, 4) for girdle types."""

    group: str
    category: str
    grasp_type: str
    aspect: int
    model: int
    score: float
    box_left: np.ndarray
    box_right: np.ndarray | None
    location: np.ndarray | None
    orientation: np.ndarray
    girdle: bool
    axes: np.ndarray | None = None
    right_score: float = float("nan")
    extra: dict = field(default_factory=dict)


class GraspProposer:
    """Ranked grasp hypotheses from a shape-model bank (``visual_learning/bank.pt`` of a run).

    Args:
        bank: the bank dict (``torch.load(..., weights_only=True)``).
        camera: the stereo rig (P matrices for triangulation; without it no 3-D location).
        options: visual-learning options (PAS settings, hypotheses per model; defaults: the task's).
        only_kept: use the models that passed both filters (default), else every learned model.
    """

    def __init__(self, bank: dict, camera: Camera | None = None, options: dict | None = None,
                 only_kept: bool = True):
        self.options = {**DEFAULTS, "epipolar_tolerance": 6.0, "depth_range": (0.5, 1.2), **(options or {})}
        self.camera = camera
        models = [m for m in bank["models"] if m.get("kept", True) or not only_kept]
        self.models = models
        self.books = {c: PASCodebook(t, torch.zeros(len(t), dtype=torch.long), torch.zeros(len(t), dtype=torch.long),
                                     float(bank["codebook_threshold"])) for c, t in bank["codebooks"].items()}
        self._by_category: dict[str, list[int]] = {}
        for i, m in enumerate(models):
            self._by_category.setdefault(m["category"], []).append(i)
        S = max([len(m["hand_q"]) for m in models] + [1])
        q = torch.zeros(len(models), S, 4, dtype=torch.float64)
        qm = torch.zeros(len(models), S, dtype=torch.bool)
        for i, m in enumerate(models):  # ragged training orientations into one padded batch
            q[i, : len(m["hand_q"])], qm[i, : len(m["hand_q"])] = m["hand_q"], True
        self.hand_q, self.hand_mask = q, qm
        self.mean_q, self.girdle_axes = mean_orientation(q, qm) if len(models) else (q[:, 0], q[:, :2])

    @classmethod
    def from_run(cls, run_dir: str | Path, only_kept: bool = True, camera: Camera | None = None) -> GraspProposer:
        """The bank of a run (``<run>/visual_learning``) and the camera of its data set (``<run>/dataset``,
        unless ``camera`` is given)."""
        run_dir = Path(run_dir)
        stage = run_dir / "visual_learning"
        if not (stage / "bank.pt").is_file():
            raise FileNotFoundError(f"{stage / 'bank.pt'}: no shape-model bank (run task=visual_learning first)")
        bank = torch.load(stage / "bank.pt", weights_only=True)
        options = json.loads((stage / "bank.json").read_text()).get("options", {})
        if camera is None and (run_dir / "dataset").is_dir():
            camera = read_dataset(run_dir / "dataset").camera
        return cls(bank, camera, options, only_kept)

    def __len__(self) -> int:
        return len(self.models)

    def _disparities(self) -> torch.Tensor | None:
        """Horizontal disparities (pixels) of a rectified rig over ``depth_range`` metres, in 5 steps."""
        if self.camera is None:
            return None
        P = np.asarray(self.camera.P_right, float)
        if not np.allclose(P[:, :3], np.asarray(self.camera.P_left, float)[:, :3]) or abs(P[1, 3]) > 1e-9:
            return None  # not rectified with a horizontal baseline
        fb = -P[0, 3]  # f x baseline
        near, far = self.options["depth_range"]
        return torch.linspace(fb / far, fb / near, 5, dtype=torch.float64)

    def _contours(self, image, background):
        if background is not None:
            image = suppress_background(image, background, shadow=shadow_model(self.options))
        return extract_pas(image, **{k: self.options[k] for k in PAS_OPTIONS})

    def match(self, left, right, background_left=None, background_right=None, category: str | None = None,
              threshold: float | str | None = None):
        """Match the models (of ``category``, or all) in both images.

        ``threshold``: match in the right image only the models whose left score is above it: a number,
        ``"model"`` (each model's own t*; what :meth:`propose` keeps), or None (every model).
        Returns:
            ids (M,) model indices; score (M, 2) left/right (-inf: no hypothesis, or not matched in the
            right image); box (M, 2, 4) (NaN where not matched in the right image).
        """
        self._categories(category)  # before the (slower) PAS extraction
        return self.match_contours(self._contours(left, background_left), self._contours(right, background_right),
                                   category, threshold)

    def _categories(self, category: str | None) -> list[str]:
        cats = [category] if category is not None else sorted(self._by_category)
        unknown = [c for c in cats if c not in self.books]
        if unknown:
            raise ValueError(f"no shape models for category {unknown[0]!r}; the bank has {sorted(self.books)}")
        return cats

    def match_contours(self, left, right, category: str | None = None, threshold: float | str | None = None):
        """:meth:`match` on the images' PAS (:func:`~graspnet_affordance.vision.pas.extract_pas` with the
        bank's PAS options), e.g. to match several banks against one extraction."""
        cats = self._categories(category)
        if isinstance(threshold, str) and threshold != "model":
            raise ValueError(f"threshold: a number, 'model' or None, got {threshold!r}")
        shifts = self._disparities()
        opts = match_options(self.options)
        hyps = self.options["hypotheses"]
        ids, scores, boxes = [], [], []
        for c in cats:
            idx = self._by_category.get(c, [])
            if not idx:
                continue
            models = [self.models[i] for i in idx]
            lm = match_bank(models, left, self.books[c], hyps, **opts)
            go = torch.isfinite(lm.score)
            if threshold is not None:
                t = torch.tensor([m["threshold"] for m in models], dtype=lm.score.dtype) \
                    if threshold == "model" else torch.full_like(lm.score, float(threshold))
                go &= lm.score > t
            sel = [m for m, g in zip(models, go.tolist(), strict=True) if g]
            r_score = torch.full_like(lm.score, -np.inf)
            r_box = torch.full_like(lm.box, np.nan)
            if sel and shifts is None:  # no rig: the right image on its own
                rm = match_bank(sel, right, self.books[c], hyps, **opts)
            elif sel:  # stereo: seeds on the left match's epipolar line, over the workspace's disparities
                centre = lm.seed_centre[go, None, :] - torch.stack([shifts, torch.zeros_like(shifts)], -1)[None]
                rm = match_bank(sel, right, self.books[c],
                                seeds=(centre, lm.seed_scale[go, None].expand(-1, len(shifts))), **opts)
            if sel:
                r_score[go], r_box[go] = rm.score, rm.box
            ids += idx
            scores.append(torch.stack([lm.score, r_score], 1))
            boxes.append(torch.stack([lm.box, r_box], 1))
        if not ids:
            return torch.zeros(0, dtype=torch.long), torch.zeros(0, 2, dtype=torch.float64), torch.zeros(0, 2, 4)
        return torch.tensor(ids), torch.cat(scores), torch.cat(boxes)

    def propose(self, left, right, background_left=None, background_right=None, category: str | None = None,
                current_q=None, threshold: float | None = None) -> list[GraspHypothesis]:
        """Ranked hypotheses, best first.

        Args:
            left, right: (H, W, 3) uint8 images of the rig; background_left/right: the same views without
                the object (optional; suppresses everything but the object).
            category: match only this category's models (match-within-class).
            current_q: (4,) the hand's current orientation (left camera frame): picks the member of a
                girdle type's circle nearest to it.
            threshold: one threshold for every model instead of each model's own t*.
        """
        ids, score, box = self.match(left, right, background_left, background_right, category,
                                     "model" if threshold is None else threshold)
        if len(ids) == 0:
            return []
        t = torch.tensor([self.models[int(i)]["threshold"] if threshold is None else threshold for i in ids],
                         dtype=score.dtype)
        keep = torch.isfinite(score[:, 0]) & (score[:, 0] > t)
        ids, score, box = ids[keep], score[keep], box[keep]
        order = torch.argsort(score[:, 0], descending=True)
        ids, score, box = ids[order], score[order], box[order]
        location = None
        stereo_ok = torch.isfinite(score[:, 1])
        if self.camera is not None and len(ids):
            P = torch.as_tensor(np.stack([self.camera.P_left, self.camera.P_right]), dtype=torch.float64)
            centre = (box[..., :2] + box[..., 2:]) / 2  # (n, 2, 2)
            location = G.triangulate(P[0], P[1], centre[:, 0], centre[:, 1])
            # stereo constraint: the two box centres must be images of one point (reprojection within tolerance)
            err = torch.stack([(G.project(P[v], location) - centre[:, v]).norm(dim=-1) for v in range(2)], 1)
            stereo_ok &= (err.amax(1) <= self.options["epipolar_tolerance"]) & (location[:, 2] > 0)
        q = self.mean_q[ids]
        axes = self.girdle_axes[ids]
        if current_q is not None:
            cur = torch.as_tensor(np.asarray(current_q, float), dtype=torch.float64).expand_as(q)
            q_near = G.quat_canonical(project_to_girdle(cur, axes))
        else:
            q_near = axes[:, 0]
        out = []
        for k, i in enumerate(ids.tolist()):  # packaging the (few) hypotheses; the matching above is batched
            m = self.models[i]
            girdle = bool(m.get("girdle", False))
            right_ok = bool(stereo_ok[k])
            out.append(GraspHypothesis(
                group=m["group"], category=m["category"], grasp_type=m["group"].partition("/")[2],
                aspect=int(m["cluster"]), model=i, score=float(score[k, 0]), box_left=box[k, 0].numpy(),
                box_right=box[k, 1].numpy() if right_ok else None,
                location=location[k].numpy() if location is not None and right_ok else None,
                orientation=(q_near[k] if girdle else q[k]).numpy(), girdle=girdle,
                axes=axes[k].numpy() if girdle else None, right_score=float(score[k, 1])))
        return out
