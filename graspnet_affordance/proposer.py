"""GraspProposer: ranked grasp hypotheses for a new stereo pair from a learned shape-model bank (seed §7.4).

For a stereo pair (left, right images; optionally their background images, which
suppresses everything but the object as the seed assumes the foreground is known,
and a category restriction, the seed's match-within-class), every shape model of the
bank is matched (Hough or sliding-window seeds, each category's with its codebook, and
TPS-RPM; all the models asked for in one batched call) in one of two ways
(``ProposerConfig.stereo``):

* ``independent``: in the left image, then in the right image from seeds on the left
  match's epipolar line at the disparities of the workspace's depth range (a rectified
  rig; otherwise the right image is matched on its own); ranked by the left score;
* ``joint`` (seed §7.3.1, Algorithm 8): both images' seeds paired by Eq. 7.3, each pair
  matched in both images at once, ranked by the pair's score (left + right - Wepi x the
  epipolar error of the matched model points);
* ``auto`` (the default): ``joint`` for a rectified rig, ``independent`` otherwise.

Matches whose left score exceeds the model's threshold t* (chosen on single-image
matches of the validation views) are kept, and each becomes a :class:`GraspHypothesis`:

* grasp type (``group`` = ``category/grasp type``) and its aspect cluster;
* score (what it is ranked by; ``left_score``, ``right_score`` each image's) and the
  grasp-region boxes in both images;
* the 3-D grasp location: the two box centres triangulated with the rig's P matrices
  (left camera frame, the data set's units); a right match whose centre does not reproject
  with the left one within ``epipolar_tolerance`` pixels (it breaks the stereo constraint) is
  dropped, and the hypothesis has no right box and no location;
* the hand orientation in the left camera frame, from the orientations the model was
  learned from: for a unidirectional (Watson) type their mean (principal axis of their
  scatter, sign-free); for a rotationally symmetric (girdle) type the circle spanned by the
  two principal axes, reported as its member nearest to a given current hand orientation
  (its first axis without one) together with the axes. ``hand_set`` is what the hypothesis
  recommends (``detection.hand_orientation``): that mean (the default, seed §7.4), every
  training orientation (``model``), or those turned about the camera's viewing axis by the
  match's in-image rotation (``match``).

Usage::

    proposer = GraspProposer.from_run("outputs/2026-12-15/10-00-00")
    left, right = read_rgb("left.png"), read_rgb("right.png")  # RGB (H, W, 3) uint8
    for h in proposer.propose(left, right, background_left=bg_l, background_right=bg_r, category="mug")[:3]:
        print(h.group, h.score, h.location, h.orientation)
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from graspnet_affordance import geometry as G
from graspnet_affordance.artefacts import run_chain  # a run and the runs it reused (re-exported)
from graspnet_affordance.data.format import Camera, camera_from_yaml, read_camera
from graspnet_affordance.detection import (
    DetectionConfig,
    ProposerConfig,
    ShapeModelBank,
    image_pas,
    match_bank,
    match_bank_stereo,
)
from graspnet_affordance.detection.orientation import in_image_rotation, match_hand_orientations, turn_about_view_axis
from graspnet_affordance.evaluation.assessment import project_to_girdle
from graspnet_affordance.geometry import mean_orientation
from graspnet_affordance.vision.contact import read_rgb

__all__ = ["GraspHypothesis", "GraspProposer", "ModelMatches", "Proposals", "mean_orientation", "read_rgb", "run_chain",
           "run_camera", "workspace_disparity"]


@dataclass
class GraspHypothesis:
    """One proposed grasp. Boxes are [x0, y0, x1, y1] pixels; location (3,) in the left camera frame;
    orientation (4,) unit quaternion (w, x, y, z) in the left camera frame; ``axes`` (2, 4) for girdle types;
    ``outline_left`` (K, 2) the model's points as TPS-RPM warped them onto the left image (pixels); ``hand_set``
    (S, 4) the hand orientations the match recommends, those of the model's training samples (turned by
    ``rotation_deg``, the match's in-image rotation, where ``detection.hand_orientation=match``): ``orientation``
    is their mean or the nearest member of their girdle, and Algorithm 11 averages its error over them."""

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
    left_score: float = float("nan")
    outline_left: np.ndarray | None = None
    hand_set: np.ndarray | None = None
    rotation_deg: float = 0.0
    extra: dict = field(default_factory=dict)


class ModelMatches(NamedTuple):
    """The matches of a bank's models in a stereo pair (on the CPU): ``ids`` (M,) model indices; ``score`` (M, 3)
    left, right (-inf: no hypothesis, or not matched in the right image) and the ranking score; ``box`` (M, 2, 4)
    left and right boxes (NaN where not matched in the right image). Of the left image's matching, where the
    models started: ``seed_boxes`` (M, H, 4) each model's grasp-region box at every seed TPS-RPM started from
    (NaN: no seed), ``seed_box`` (M, 4) that box at the seed its match came from; and ``affine`` (M, 3, 2) the
    match's affine part (:class:`~graspnet_affordance.detection.BankMatch`)."""

    ids: torch.Tensor
    score: torch.Tensor
    box: torch.Tensor
    seed_boxes: torch.Tensor
    seed_box: torch.Tensor
    affine: torch.Tensor


class Proposals(NamedTuple):
    """What :meth:`GraspProposer.proposals` gives: the ranked ``hypotheses`` (as :meth:`GraspProposer.propose`)
    and the ``matches`` of every model they were chosen from (:class:`ModelMatches`)."""

    hypotheses: list
    matches: ModelMatches


class _WarpedMatches(NamedTuple):
    """:class:`ModelMatches` and each model's left match as TPS-RPM warped it (M arrays (K_i, 2), pixels)."""

    matches: ModelMatches
    outlines: list


class _Hands(NamedTuple):
    """The hand orientations of n hypotheses (left camera frame): ``hand_set`` (n, S, 4) the training samples'
    orientations as the match recommends them, ``mean`` (n, 4) their sign-free mean, ``axes`` (n, 2, 4) the girdle
    they span, ``nearest`` (n, 4) its member nearest the current hand (its first axis without one), and
    ``rotation_deg`` (n,) the match's in-image rotation (what they are turned by with ``hand_orientation=match``)."""

    hand_set: torch.Tensor
    mean: torch.Tensor
    axes: torch.Tensor
    nearest: torch.Tensor
    rotation_deg: torch.Tensor


class _CategoryMatch(NamedTuple):
    """One category's models matched: ``score`` (M, 3), ``box`` (M, 2, 4) as :class:`ModelMatches`, and the left
    image's :class:`~graspnet_affordance.detection.BankMatch`."""

    score: torch.Tensor
    box: torch.Tensor
    left: object


def _stack_matches(ids: list[int], parts: list[_CategoryMatch]) -> ModelMatches:
    """The categories' matches as one :class:`ModelMatches` on the CPU (seed lists padded with NaN to the longest)."""
    cpu = torch.device("cpu")
    f64 = dict(dtype=torch.float64, device=cpu)
    if not ids:
        return ModelMatches(torch.zeros(0, dtype=torch.long, device=cpu), torch.zeros(0, 3, **f64),
                            torch.zeros(0, 2, 4, **f64), torch.zeros(0, 0, 4, **f64), torch.zeros(0, 4, **f64),
                            torch.zeros(0, 3, 2, **f64))
    H = max(p.left.seed_boxes.shape[1] for p in parts)
    seeds = [torch.nn.functional.pad(p.left.seed_boxes.to(cpu), (0, 0, 0, H - p.left.seed_boxes.shape[1]),
                                     value=float("nan")) for p in parts]
    cat = lambda f: torch.cat([f(p).to(cpu) for p in parts])  # noqa: E731
    return ModelMatches(torch.tensor(ids, device=cpu), cat(lambda p: p.score), cat(lambda p: p.box), torch.cat(seeds),
                        cat(lambda p: p.left.seed_box), cat(lambda p: p.left.affine))


def _check_image(image, name: str, like: np.ndarray | None = None) -> np.ndarray:
    """An RGB (H, W, 3) uint8 array, or a ValueError that says what is wrong with it."""
    if not isinstance(image, np.ndarray):
        raise ValueError(f"{name}: expected an RGB (H, W, 3) uint8 numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ValueError(f"{name}: expected uint8 pixels (0-255), got {image.dtype}; e.g. "
                         "(np.clip(x, 0, 1) * 255).round().astype(np.uint8) for floats in [0, 1]")
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"{name}: expected RGB (H, W, 3), got shape {image.shape} (grey images: "
                         "np.repeat(x[..., None], 3, 2); RGBA: x[..., :3])")
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise ValueError(f"{name}: an empty image, shape {image.shape}")
    if like is not None and image.shape != like.shape:
        raise ValueError(f"{name}: shape {image.shape} differs from the left image's {like.shape}")
    return image


def run_camera(run_dir: str | Path) -> Camera | None:
    """The stereo rig of a run's data set: its copy in ``<run>/dataset``, else the record of the data set it read."""
    here = Path(run_dir) / "dataset"
    if (here / "dataset.yaml").is_file():
        return read_camera(here)
    record = here / "source.json"
    if record.is_file():
        spec = json.loads(record.read_text()).get("camera")
        return camera_from_yaml(spec, record) if spec else None
    return None


def workspace_disparity(camera: Camera | None, config: ProposerConfig | None = None) -> tuple[float, float] | None:
    """The horizontal disparities ``x_left - x_right`` (pixels) of the workspace's far and near ends
    (``config.depth_far``, ``config.depth_near``), lowest first, for a rectified rig; None without a camera or
    for a rig that is not rectified (:func:`~graspnet_affordance.geometry.rectified_disparity`)."""
    if camera is None:
        return None
    c = config or ProposerConfig()
    d = G.rectified_disparity(camera.P_left, camera.P_right,
                              torch.tensor([c.depth_far, c.depth_near], dtype=torch.float64, device="cpu"))
    return None if d is None else (float(d[0]), float(d[1]))


class GraspProposer:
    """Ranked grasp hypotheses from a :class:`~graspnet_affordance.detection.ShapeModelBank`.

    Args:
        bank: the learned bank (``ShapeModelBank.load(<run>/visual_learning/bank.pt)``).
        camera: the stereo rig (P matrices for triangulation; without it no 3-D location).
        config: the stereo settings; detection: the matching settings (default: the bank's own, those its
            thresholds t* were chosen under).
        only_kept: use the models that passed both filters (default), else every learned model.
        device: where the models are matched (e.g. ``"cuda"``; default the bank's device): Hough voting or
            the window scan, TPS-RPM and the region boxes run there. PAS extraction (OpenCV), triangulation
            and the hypotheses are on the CPU.
    """

    def __init__(self, bank: ShapeModelBank, camera: Camera | None = None, config: ProposerConfig | None = None,
                 detection: DetectionConfig | None = None, only_kept: bool = True,
                 device: torch.device | str | None = None):
        if not isinstance(bank, ShapeModelBank):
            raise TypeError(f"bank: expected a ShapeModelBank, got {type(bank).__name__} "
                            "(ShapeModelBank.load(path) reads a saved one)")
        base = bank.select(kept=True) if only_kept else bank
        self.device = torch.device(device) if device is not None else base.device
        self.bank = base.to(self.device)
        self.camera = camera
        self.config = config or ProposerConfig()
        self.detection = detection or bank.detection
        self._shadow = bank.colour_shadow()
        self._by_category: dict[str, list[int]] = {}
        for i, c in enumerate(self.bank.category):
            self._by_category.setdefault(c, []).append(i)
        # what packaging the hypotheses reads, on the CPU
        self.hand_q, self.hand_mask = base.hand_q.cpu(), base.hand_mask.cpu()  # (M, S, 4), (M, S)
        self._threshold, self._girdle = base.threshold.cpu(), base.girdle.tolist()
        if len(self.bank) and self.hand_q.shape[1]:
            self.mean_q, self.girdle_axes = mean_orientation(self.hand_q, self.hand_mask)
        else:
            self.mean_q = torch.zeros(len(self.bank), 4, dtype=self.hand_q.dtype, device="cpu")
            self.girdle_axes = torch.zeros(len(self.bank), 2, 4, dtype=self.hand_q.dtype, device="cpu")

    @classmethod
    def from_run(cls, run_dir: str | Path, only_kept: bool = True, camera: Camera | None = None,
                 config: ProposerConfig | None = None, device: torch.device | str | None = None,
                 detection: DetectionConfig | Callable[[DetectionConfig], DetectionConfig] | None = None
                 ) -> GraspProposer:
        """The bank of a run and the camera of its data set (unless ``camera`` is given).

        The bank is ``<run>/visual_learning/bank.pt``, or that of the run the run took its finished stages
        from (``from_run=``, followed along a chain); the camera is that of the run's data set: its copy in
        ``<run>/dataset`` or the record of the data set it read (``<run>/dataset/source.json``). ``detection``:
        as for the constructor, or a function of the bank's settings that returns them.
        """
        from graspnet_affordance.artefacts import load_bank, run_chain

        runs = run_chain(run_dir)
        stage = next((r / "visual_learning" for r in runs if (r / "visual_learning" / "done.json").is_file()),
                     runs[0] / "visual_learning")
        bank, _ = load_bank(stage)  # one-line errors naming the file and the stage to rerun
        if camera is None:
            camera = next((c for c in map(run_camera, runs) if c is not None), None)
        if callable(detection):
            detection = detection(bank.detection)
        return cls(bank, camera, config, detection, only_kept=only_kept, device=device)

    def __len__(self) -> int:
        return len(self.bank)

    @property
    def categories(self) -> list[str]:
        """The categories the proposer has models of."""
        return sorted(self._by_category)

    def _disparities(self) -> torch.Tensor | None:
        """Horizontal disparities (pixels) of a rectified rig over the workspace's depths, on the device."""
        d = workspace_disparity(self.camera, self.config)
        return None if d is None else torch.linspace(*d, self.config.disparity_steps, dtype=torch.float64,
                                                     device=self.device)

    def contours(self, image: np.ndarray, background: np.ndarray | None = None):
        """The PAS of an RGB image, extracted as the bank's training images were."""
        return image_pas(image, background, self.bank.pas, self._shadow)

    def _checked(self, left, right, background_left, background_right):
        left = _check_image(left, "left")
        if self.bank.image_size is not None and tuple(left.shape[1::-1]) != tuple(self.bank.image_size):
            w, h = self.bank.image_size
            raise ValueError(f"left: a {left.shape[1]} x {left.shape[0]} image, the bank was learned on {w} x {h} "
                             "images: its scales and thresholds hold for that size (resize, e.g. cv2.resize)")
        right = None if right is None else _check_image(right, "right", left)
        for bg, name in ((background_left, "background_left"), (background_right, "background_right")):
            if bg is not None:
                _check_image(bg, name, left)
        return left, right

    def match(self, left, right, background_left=None, background_right=None, category: str | None = None,
              threshold: float | str | None = None):
        """Match the models (of ``category``, or all) in both images.

        Args:
            left, right: RGB (H, W, 3) uint8 images of the rig (``read_rgb(path)`` reads a file so); ``right=None``
                matches the left image alone; background_left/right: the same views without the object (optional).
            threshold: match in the right image only the models whose left score is above it: a number,
                ``"model"`` (each model's own t*; what :meth:`propose` keeps), or None (every model).
        Returns:
            :class:`ModelMatches` on the CPU: ``ids`` (M,) model indices; ``score`` (M, 3): left, right (-inf: no
            hypothesis, or not matched in the right image) and what hypotheses are ranked by (the left score;
            when matched jointly, the pair's score, left + right - Wepi x epipolar error); ``box``
            (M, 2, 4) (NaN where not matched in the right image). Matched jointly (``stereo="joint"``, or
            ``"auto"`` with a rectified rig) every model is matched in both images at once and ``threshold``
            is not used.
        """
        return self._match_images(left, right, background_left, background_right, category, threshold).matches

    def _match_images(self, left, right, background_left, background_right, category, threshold) -> _WarpedMatches:
        """:meth:`match` and each model's warped left match (see :meth:`_match_contours`)."""
        left, right = self._checked(left, right, background_left, background_right)
        self._categories(category)  # before the (slower) PAS extraction
        return self._match_contours(self.contours(left, background_left),
                                    None if right is None else self.contours(right, background_right), category,
                                    threshold)

    def _categories(self, category: str | None) -> list[str]:
        cats = [category] if category is not None else self.categories
        unknown = [c for c in cats if c not in self._by_category]
        if unknown:
            raise ValueError(f"no shape models for category {unknown[0]!r}; the bank has {self.categories}")
        return cats

    def match_contours(self, left, right, category: str | None = None, threshold: float | str | None = None):
        """:meth:`match` on the images' PAS (:meth:`contours`), e.g. to match several banks against one
        extraction."""
        return self._match_contours(left, right, category, threshold).matches

    def _match_contours(self, left, right, category, threshold) -> _WarpedMatches:
        """:meth:`match_contours` and each model's left match warped (a list of (K_i, 2) CPU arrays)."""
        cats = self._categories(category)
        if isinstance(threshold, str) and threshold != "model":
            raise ValueError(f"threshold: a number, 'model' or None, got {threshold!r}")
        shifts = self._disparities()
        joint = self.config.stereo != "independent" and right is not None
        if joint and shifts is None:
            if self.config.stereo == "joint":
                raise ValueError("stereo=joint pairs left and right hypotheses along horizontal epipolar lines: it "
                                 "needs the camera of a rectified rig (or stereo=independent or auto)")
            joint = False  # auto: a rig that is not rectified matches the images independently
        # every category asked for in one batch (each category's models seeded with its own codebook)
        ids = [i for c in cats for i in self._by_category[c]]
        sub = self.bank.select(ids)
        if joint:
            part = self._match_joint(sub, left, right, shifts)
        else:
            part = self._match_independent(sub, left, right, shifts, threshold)
        mask = sub.point_mask.cpu()
        outlines = [w[m].numpy() for w, m in zip(part.left.warped.cpu(), mask, strict=True)]
        return _WarpedMatches(_stack_matches(ids, [part]), outlines)

    def _match_independent(self, sub: ShapeModelBank, left, right, shifts, threshold):
        """The left image alone, then the right one from seeds on the left match's epipolar line."""
        lm = match_bank(sub, left, self.detection)
        go = torch.isfinite(lm.score)
        if threshold is not None:
            t = sub.threshold.to(lm.score.dtype) if threshold == "model" else torch.full_like(lm.score,
                                                                                              float(threshold))
            go &= lm.score > t
        r_score = torch.full_like(lm.score, -np.inf)
        r_box = torch.full_like(lm.box, np.nan)
        if bool(go.any()) and right is not None:
            sel = sub.select(go)
            if shifts is None:  # no rectified rig: the right image on its own
                rm = match_bank(sel, right, self.detection)
            else:  # stereo: seeds on the left match's epipolar line, over the workspace's disparities
                centre = lm.seed_centre[go, None, :] - torch.stack([shifts, torch.zeros_like(shifts)], -1)[None]
                rm = match_bank(sel, right, self.detection,
                                seeds=(centre, lm.seed_scale[go, None].expand(-1, len(shifts))))
            r_score[go], r_box[go] = rm.score, rm.box
        return _CategoryMatch(torch.stack([lm.score, r_score, lm.score], 1), torch.stack([lm.box, r_box], 1), lm)

    def _match_joint(self, sub: ShapeModelBank, left, right, shifts):
        """Both images' hypotheses paired by Eq. 7.3, each pair matched by Algorithm 8."""
        c = self.config
        # the depth range's disparities widened by half their span and a pixel: seeds lie on a grid
        slack = 0.5 * float(shifts[-1] - shifts[0]) + 1.0
        sm = match_bank_stereo(sub, left, right, self.detection, disparity=(float(shifts[0]) - slack,
                                                                            float(shifts[-1]) + slack),
                               pair_sigma=c.pair_sigma, epipolar_weight=c.epipolar_weight)
        ok = torch.isfinite(sm.score)
        r_box = torch.where(ok[:, None], sm.right.box, torch.full_like(sm.right.box, np.nan))
        r_score = torch.where(ok, sm.right.score, torch.full_like(sm.right.score, -np.inf))
        return _CategoryMatch(torch.stack([sm.left.score, r_score, sm.score], 1), torch.stack([sm.left.box, r_box], 1),
                              sm.left)

    def propose(self, left, right, background_left=None, background_right=None, category: str | None = None,
                current_q=None, threshold: float | None = None) -> list[GraspHypothesis]:
        """Ranked hypotheses, best first.

        Args:
            left, right: RGB (H, W, 3) uint8 images of the rig; ``right=None`` gives single-image proposals (left
                boxes and hand orientations, no right box, no 3-D location); background_left/right: the same
                views without the object (optional; suppresses everything but the object).
            category: match only this category's models (match-within-class).
            current_q: (4,) the hand's current orientation (left camera frame): picks the member of a
                girdle type's circle nearest to it.
            threshold: one threshold for every model instead of each model's own t*.
        """
        return self.proposals(left, right, background_left, background_right, category, current_q,
                              threshold).hypotheses

    def proposals(self, left, right, background_left=None, background_right=None, category: str | None = None,
                  current_q=None, threshold: float | None = None) -> Proposals:
        """:meth:`propose`'s hypotheses together with the matches of every model they were chosen from (scores,
        boxes, the seeds the left matches started from): :class:`Proposals`."""
        warped = self._match_images(left, right, background_left, background_right, category,
                                    "model" if threshold is None else threshold)
        return Proposals(self._hypotheses(warped, current_q, threshold), warped.matches)

    def _hypotheses(self, warped: _WarpedMatches, current_q, threshold: float | None) -> list[GraspHypothesis]:
        """The matches above their thresholds as hypotheses, ranked by the ranking score."""
        m, outlines = warped
        if len(m.ids) == 0:
            return []
        row_of = {int(i): k for k, i in enumerate(m.ids.tolist())}  # model id -> its row (and outline)
        score = m.score
        t = (self._threshold[m.ids].to(score.dtype) if threshold is None
             else torch.full((len(m.ids),), threshold, dtype=score.dtype, device=score.device))
        keep = torch.nonzero(torch.isfinite(score[:, 0]) & (score[:, 0] > t)).squeeze(1)
        keep = keep[torch.argsort(score[keep, 2], descending=True)]
        ids, score, box = m.ids[keep], score[keep], m.box[keep]
        location, stereo_ok = self._locate(box, torch.isfinite(score[:, 1]))
        hands = self._hands(ids, m.affine[keep], current_q)
        b = self.bank
        out = []
        for k, i in enumerate(ids.tolist()):  # packaging the (few) hypotheses; the matching above is batched
            girdle, right_ok = self._girdle[i], bool(stereo_ok[k])
            out.append(GraspHypothesis(
                group=b.group[i], category=b.category[i], grasp_type=b.group[i].partition("/")[2],
                aspect=int(b.cluster[i]), model=i, score=float(score[k, 2]), box_left=box[k, 0].numpy(),
                box_right=box[k, 1].numpy() if right_ok else None,
                location=location[k].numpy() if location is not None and right_ok else None,
                orientation=(hands.nearest[k] if girdle else hands.mean[k]).numpy(), girdle=girdle,
                axes=hands.axes[k].numpy() if girdle else None, right_score=float(score[k, 1]),
                left_score=float(score[k, 0]), outline_left=outlines[row_of[i]],
                hand_set=self._hand_set(hands.hand_set[k], i), rotation_deg=float(hands.rotation_deg[k])))
        return out

    def _hand_set(self, hand_set: torch.Tensor, model: int) -> np.ndarray:
        """(S_i, 4) a hypothesis's hand set, its model's real samples; the one mean with ``hand_orientation=mean``."""
        real = hand_set[self.hand_mask[model]]
        return (real[:1] if self.detection.hand_orientation == "mean" else real).numpy()

    def _hands(self, ids: torch.Tensor, affine: torch.Tensor, current_q) -> _Hands:
        """The hand orientations of n hypotheses of models ``ids`` (n,) whose left matches have ``affine`` (n, 3, 2)
        parts: the training orientations, turned by each match's in-image rotation where
        ``detection.hand_orientation`` is ``match`` (:mod:`~graspnet_affordance.detection.orientation`)."""
        rotation = in_image_rotation(affine.to(self.hand_q.dtype))
        angle = rotation if self.detection.hand_orientation == "match" else torch.zeros_like(rotation)
        hand_set = match_hand_orientations(self.hand_q[ids], affine, self.detection.hand_orientation,
                                           self.hand_mask[ids])
        mean = G.quat_canonical(turn_about_view_axis(self.mean_q[ids, None], angle)[:, 0])
        axes = turn_about_view_axis(self.girdle_axes[ids], angle)
        if current_q is not None:
            cur = torch.as_tensor(np.asarray(current_q, float), dtype=torch.float64, device=mean.device)
            nearest = G.quat_canonical(project_to_girdle(cur.expand_as(mean), axes))
        else:
            nearest = axes[:, 0]
        return _Hands(hand_set, mean, axes, nearest, torch.rad2deg(rotation))

    def _locate(self, box: torch.Tensor, stereo_ok: torch.Tensor):
        """3-D grasp locations (n, 3) of (n, 2, 4) box pairs, and which pairs keep the stereo constraint: the
        two box centres must be images of one point (reprojection within ``epipolar_tolerance``) in front."""
        if self.camera is None or not len(box):
            return None, stereo_ok
        P = torch.as_tensor(np.stack([self.camera.P_left, self.camera.P_right]), dtype=torch.float64,
                            device=box.device)
        centre = (box[..., :2] + box[..., 2:]) / 2  # (n, 2, 2)
        location = G.triangulate(P[0], P[1], centre[:, 0], centre[:, 1])
        err = torch.stack([(G.project(P[v], location) - centre[:, v]).norm(dim=-1) for v in range(2)], 1)
        return location, stereo_ok & (err.amax(1) <= self.config.epipolar_tolerance) & (location[:, 2] > 0)
