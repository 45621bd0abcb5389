"""Shape models learned from boxes drawn on single images, and their best matches (the seed's Table 7.1, §7.3.3).

The seed's detector comparison learns one model per region (a whole mug, its handle, its top) from a few
training images with a box drawn around the region, and matches each model alone in test stereo pairs:
Hough or sliding-window seeds, each image on its own or the pair under the stereo constraint. A match is
judged by its box alone. Here the same, with the bank's machinery: one codebook for all the regions' PAS,
one model per region (``detection.learning.learn_models``), sliding-window classifiers from the training
windows against negative images (``detection.windows``), and per test pair each model's best match in
``single`` (:func:`~graspnet_affordance.detection.match.match_bank` per image) or ``stereo``
(:func:`~graspnet_affordance.detection.match.match_bank_stereo`, Algorithm 8) mode.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from graspnet_affordance.detection.bank import ShapeModelBank
from graspnet_affordance.detection.config import DetectionConfig, LearningConfig, PASConfig, WindowConfig
from graspnet_affordance.detection.learning import learn_models
from graspnet_affordance.detection.match import match_bank, match_bank_stereo
from graspnet_affordance.detection.windows import train_window_classifiers
from graspnet_affordance.vision.shape_model import fragment_from_contours, fragment_window

__all__ = ["BoxedImage", "BoxedMatch", "learn_boxed_bank", "window_box", "with_boxed_windows", "best_boxes",
           "MATCH_MODES"]

MATCH_MODES = ("single", "stereo")


class BoxedImage(NamedTuple):
    """A training image's PAS (``ImageContours`` or its light form) and a region's box (4,) ``[x0, y0, x1, y1]``
    pixels."""

    contours: object
    box: np.ndarray


class BoxedMatch(NamedTuple):
    """Every model's best match in a stereo pair: ``box`` (M, 2, 4) (left, right; NaN without a match), ``score``
    (M, 2), and ``seed_boxes`` (M, 2, H, 4) the region box at every seed the matching started from (NaN: no
    seed), which says whether a miss is the seeds' or the matching's."""

    box: Tensor
    score: Tensor
    seed_boxes: Tensor


def learn_boxed_bank(training: Mapping[str, Sequence[BoxedImage]], category: str, learning: LearningConfig,
                     detection: DetectionConfig, pas: PASConfig, image_size: tuple[int, int]) -> ShapeModelBank:
    """One shape model per region of ``training`` (region name -> its boxed images), all of ``category`` and one
    codebook, as a bank whose groups are ``category/region`` (no hand orientations: hand_q is the identity).

    A region's fragments are its boxes widened by ``learning.context`` and to ``learning.min_window`` pixels
    (``vision.shape_model.fragment_from_contours``). Raises ValueError where a region gives no model.
    """
    names = list(training)
    if not names or any(not len(training[n]) for n in names):
        raise ValueError(f"learn_boxed_bank: every region needs boxed images, got "
                         f"{ {n: len(training[n]) for n in names} }")
    frags = [[fragment_from_contours(b.contours, b.box, context=learning.context, min_window=learning.min_window)
              for b in training[n]] for n in names]
    groups = [f"{category}/{n}" for n in names]
    learned = learn_models(frags, groups, learning)
    missing = sorted(set(range(len(names))) - set(learned.cluster))
    if missing:
        raise ValueError(f"learn_boxed_bank: no shape model learned for {[names[k] for k in missing]} "
                         f"(too few PAS in their boxes)")
    M = len(learned.models)
    return ShapeModelBank.from_models(
        learned.models, [groups[k] for k in learned.cluster], [0] * M, [[] for _ in range(M)],
        [torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=torch.float64)] * M, [False] * M, learned.codebooks,
        pas=pas, shadow_model=None, detection=detection, image_size=tuple(int(v) for v in image_size))


def window_box(box: np.ndarray, learning: LearningConfig) -> np.ndarray:
    """(4,) the training window of ``box`` (its fragment's window) ``[x0, y0, x1, y1]`` pixels."""
    box = np.asarray(box, float)
    half = fragment_window(box, learning.context, learning.min_window) / 2
    centre = (box[:2] + box[2:]) / 2
    return np.concatenate([centre - half, centre + half])


def with_boxed_windows(bank: ShapeModelBank, training: Mapping[str, Sequence[BoxedImage]], negatives: Sequence,
                       learning: LearningConfig, windows: WindowConfig, seed: int = 0) -> ShapeModelBank:
    """The bank of :func:`learn_boxed_bank` with a sliding-window classifier per model: positives the training
    windows of its region, negatives windows of the ``negatives`` images (PAS of images without the category)
    and of its own training images away from the region."""
    region = [g.partition("/")[2] for g in bank.group]
    positives = [[(b.contours, window_box(b.box, learning)) for b in training[r]] for r in region]
    clf = train_window_classifiers(bank, positives, [list(negatives)] * len(bank), [list(negatives)] * len(bank),
                                   windows, bank.detection, seed=seed)
    return bank.with_windows(clf)


def best_boxes(bank: ShapeModelBank, left, right, mode: str, hypotheses: str,
               disparity: tuple[float, float] | None = None) -> BoxedMatch:
    """Every model's best match in a stereo pair (:class:`BoxedMatch`).

    Args:
        left, right: the two images' PAS.
        mode: ``single`` (each image matched on its own) or ``stereo`` (the pair by Algorithm 8 within the
            ``disparity`` range (lowest, highest) pixels, ``x_left - x_right``).
        hypotheses: ``hough`` or ``window`` seeds (``window`` needs :func:`with_boxed_windows`).
    """
    if mode not in MATCH_MODES:
        raise ValueError(f"best_boxes: mode one of {MATCH_MODES}, got {mode!r}")
    config = dataclasses.replace(bank.detection, hypotheses=hypotheses)
    if mode == "single":
        ms = [match_bank(bank, c, config) for c in (left, right)]
    else:
        sm = match_bank_stereo(bank, left, right, config, disparity=disparity)
        ms = [sm.left, sm.right]
    box = torch.stack([m.box for m in ms], 1)
    score = torch.stack([m.score for m in ms], 1)
    box = torch.where(torch.isfinite(score)[..., None], box, torch.full_like(box, float("nan")))
    H = max(m.seed_boxes.shape[1] for m in ms)
    seeds = torch.full((len(bank), 2, H, 4), float("nan"), dtype=box.dtype, device=box.device)
    for v, m in enumerate(ms):
        seeds[:, v, : m.seed_boxes.shape[1]] = m.seed_boxes.to(box)
    return BoxedMatch(box, score, seeds)
