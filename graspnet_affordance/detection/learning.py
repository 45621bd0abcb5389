"""Learning and filtering a shape-model bank (seed §7.2): codebooks, models, step I and step II.

The data stay with the caller: learning takes the training fragments of every (grasp type, aspect)
cluster, step II takes functions that give a validation image's PAS and ground truth. So the same
code serves a task reading a data set from disk and a test drawing its own images.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from graspnet_affordance.detection.bank import ShapeModelBank
from graspnet_affordance.detection.config import AssessmentConfig, DetectionConfig, FilterConfig, LearningConfig
from graspnet_affordance.detection.match import match_bank
from graspnet_affordance.detection.orientation import match_hand_orientations
from graspnet_affordance.evaluation.assessment import CORRECT, WRONG, assess_against
from graspnet_affordance.vision.codebook import PASCodebook, learn_codebook
from graspnet_affordance.vision.filtering import ThresholdSweep, energy_filter, sweep_thresholds
from graspnet_affordance.vision.shape_model import Fragment, ShapeModel, ShapeModelParams, learn_shape_models

__all__ = ["LearnedModels", "learn_models", "group_index", "step_one", "ValidationMatches", "validation_matches",
           "validation_rows", "step_two", "label_verdicts"]


class LearnedModels(NamedTuple):
    """Models learned from clusters: ``models`` (M,), ``cluster`` (M,) the index of the input cluster each
    came from (clusters that gave no model have none), and the PAS ``codebooks`` per category."""

    models: list[ShapeModel]
    cluster: list[int]
    codebooks: dict[str, PASCodebook]


def learn_models(fragments: Sequence[list[Fragment]], groups: Sequence[str], config: LearningConfig,
                 step: Callable[[], None] | None = None) -> LearnedModels:
    """One codebook per category from its clusters' PAS, then one shape model per cluster.

    The codebook takes the PAS of every fragment of the category's clusters, or with
    ``config.codebook_images`` > 0 of that many fragments (one image's window each) evenly spaced over
    them in cluster order, so that every cluster contributes about its share (the seed: 10 images).

    Args:
        fragments: per cluster its training fragments (both stereo images).
        groups: per cluster its ``category/grasp type``.
        step: called once per category learned (progress).
    """
    if len(fragments) != len(groups):
        raise ValueError(f"learn_models: {len(fragments)} fragment lists for {len(groups)} groups")
    params = ShapeModelParams(part_region=float(config.part_region))
    models, owner, books = [], [], {}
    for cat in sorted({g.partition("/")[0] for g in groups}):
        idx = [k for k, g in enumerate(groups) if g.startswith(cat + "/")]
        pool = [f for k in idx for f in fragments[k]]
        if 0 < config.codebook_images < len(pool):
            pool = [pool[i] for i in np.linspace(0, len(pool) - 1, config.codebook_images).round().astype(int)]
        desc = torch.cat([f.pas_descriptor for f in pool])
        strength = torch.cat([f.pas_strength for f in pool])
        books[cat] = learn_codebook(desc, strength, threshold=config.codebook_threshold, max_types=config.max_types)
        for k, m in zip(idx, learn_shape_models([fragments[k] for k in idx], books[cat], params), strict=True):
            if m is not None:
                models.append(m)
                owner.append(k)
        if step is not None:
            step()
    return LearnedModels(models, owner, books)


def group_index(bank: ShapeModelBank) -> tuple[list[str], Tensor]:
    """The bank's grasp types, sorted, and each model's index among them (M,)."""
    groups = sorted(set(bank.group))
    return groups, torch.tensor([groups.index(g) for g in bank.group], dtype=torch.long)


def step_one(bank: ShapeModelBank) -> Tensor:
    """Step I: the k lowest-energy models of every grasp type (M,) bool (see
    :func:`~graspnet_affordance.vision.filtering.energy_filter`)."""
    if not len(bank):
        return torch.zeros(0, dtype=torch.bool)
    return energy_filter(bank.mean_energy, group_index(bank)[1], bank.girdle)


def label_verdicts(verdict: np.ndarray) -> Tensor:
    """Algorithm 9's verdicts as step II's labels: 1 correct, 0 wrong, -1 left out (invalid: no ground truth)."""
    return torch.as_tensor(np.where(verdict == CORRECT, 1, np.where(verdict == WRONG, 0, -1)))


class ValidationMatches(NamedTuple):
    """Step II's data: score (M, V) of every model on the V validation images of its category (-inf: not
    matched, or not a survivor of step I), label (M, V) of those matches (see :func:`label_verdicts`)."""

    score: Tensor
    label: Tensor


def validation_matches(bank: ShapeModelBank, candidates: Tensor, rows: dict[str, list[int]],
                       contours: Callable[[int], object], truth: Callable[[int], tuple],
                       detection: DetectionConfig | None = None, assessment: AssessmentConfig | None = None,
                       step: Callable[[], None] | None = None) -> ValidationMatches:
    """Match the ``candidates`` (M,) bool models to the validation images of their category, on the bank's
    device (the returned records are on the CPU).

    Args:
        rows: per category its validation images (ids passed to ``contours`` and ``truth``).
        contours: image id -> its PAS (:func:`~graspnet_affordance.detection.match.image_pas`).
        truth: image id -> its ground truth as
            :func:`~graspnet_affordance.evaluation.assessment.assess_against` reads it.
        detection: the matching settings (default the bank's); assessment: Algorithm 9's thresholds.
        step: called once per image (progress).
    """
    assessment = assessment or AssessmentConfig()
    M = len(bank)
    V = max([len(v) for v in rows.values()] + [1])
    score = torch.full((M, V), -np.inf, dtype=torch.float64)
    label = torch.full((M, V), -1, dtype=torch.long)
    for cat, images in rows.items():
        ids = [i for i in range(M) if bank.category[i] == cat and bool(candidates[i])]
        if not ids:
            continue
        sub = bank.select(ids)
        for v, r in enumerate(images):  # one image at a time: all its models in one batched match
            if step is not None:
                step()
            match = match_bank(sub, contours(r), detection)
            # labelled against evaluation's ground truth (girdle types by their circle, balls by IoU only), with
            # the hand orientations the proposer would recommend for these matches
            hands = match_hand_orientations(sub.hand_q, match.affine, (detection or bank.detection).hand_orientation,
                                            sub.hand_mask)
            verdict = assess_against(truth(r), match.box.cpu().numpy(), hands.cpu().numpy(),
                                     sub.hand_mask.cpu().numpy(),
                                     iou_threshold=assessment.iou_threshold,
                                     hoe_threshold_deg=assessment.hoe_threshold_deg)
            score[ids, v] = match.score.cpu()
            label[ids, v] = label_verdicts(verdict)
    return ValidationMatches(score, label)


def validation_rows(rows: Sequence[int], max_images: int) -> list[int]:
    """Step II's validation images of one category: at most ``max_images`` of its validation object's ``rows``
    (0: all), evenly spaced over them, so that every grasp type and aspect has its share (the seed's validation set
    is drawn from all aspects, §7.2; the rows come type after type, and their first ``max_images`` left whole
    grasp types without a validation view of their own)."""
    rows = list(rows)
    if not max_images or len(rows) <= max_images:
        return rows
    return [rows[i] for i in np.linspace(0, len(rows) - 1, int(max_images)).round().astype(int)]


def step_two(matches: ValidationMatches, candidates: Tensor, config: FilterConfig) -> tuple[ThresholdSweep, Tensor]:
    """Step II: per model the threshold t* that maximises kappa (or KSD) on its validation matches, and
    which candidates reach ``config.kappa_threshold`` (M,) bool."""
    sweep = sweep_thresholds(matches.score, matches.label, config.measure)
    return sweep, candidates & (sweep.value >= config.kappa_threshold)
