"""Boxes on a grasp region against chance (Algorithm 10's IoU > 0.2), for the seeding and matching experiments.

* :func:`box_hits` - whether each box overlaps any ground-truth box with IoU above the threshold;
* :func:`random_placements` - boxes of given sizes placed uniformly at random inside a region (chance);
* :func:`seed_hits` - per model whether its best seed and any of its seeds hit (hit@1, hit@H);
* :class:`HitTally` - per image the best match's and every match's hit and chance rate, the seeds' hit and
  chance, summarised with one-sided binomial tests against chance (:class:`HitSummary`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from graspnet_affordance.evaluation.assessment import box_iou
from graspnet_affordance.evaluation.stats import binomial_greater_p

__all__ = ["IOU_THRESHOLD", "box_hits", "random_placements", "seed_hits", "HitTally", "HitSummary"]

IOU_THRESHOLD = 0.2  # Algorithm 10


def box_hits(boxes: np.ndarray, truth: np.ndarray, iou_threshold: float = IOU_THRESHOLD) -> np.ndarray:
    """(...,) bool: whether each of ``boxes`` (..., 4) overlaps one of ``truth`` (G, 4) with IoU above
    ``iou_threshold`` (an undefined IoU, a NaN box: no hit)."""
    iou = np.nan_to_num(box_iou(np.asarray(boxes)[..., None, :], np.asarray(truth)), nan=0.0)  # (..., G)
    return (iou > iou_threshold).any(-1)


def random_placements(sizes: np.ndarray, region: np.ndarray, draws: int, rng: np.random.Generator) -> np.ndarray:
    """(S, draws, 4) boxes of ``sizes`` (S, 2) (width, height) whose corners are uniform inside ``region``
    (4,) ``(x0, y0, x1, y1)`` (a box larger than the region starts at its corner)."""
    sizes, region = np.asarray(sizes), np.asarray(region)
    lo = region[:2]
    x0 = rng.uniform(lo, np.maximum(region[2:] - sizes[:, None], lo), (len(sizes), draws, 2))
    return np.concatenate([x0, x0 + sizes[:, None]], -1)


def seed_hits(boxes: np.ndarray, truth: np.ndarray,
              iou_threshold: float = IOU_THRESHOLD) -> tuple[np.ndarray, np.ndarray]:
    """Per model whether its best seed's box (``hit@1``) and whether any of its seeds' boxes (``hit@H``)
    overlaps a ground-truth box: ``boxes`` (M, H, 4), best seed first (NaN: an invalid seed), ``truth``
    (G, 4); two (M,) bool arrays."""
    hit = box_hits(boxes, truth, iou_threshold)  # (M, H)
    return hit[:, 0], hit.any(1)


class HitSummary(NamedTuple):
    """:meth:`HitTally.summary`: rates over the images with a match (``images``; the rates None where none),
    over every match (``all_matches``), over the (model, image) pairs with a seed (``seed_pairs``), with their
    chance rates; ``p_best_vs_chance`` and ``p_all_vs_chance`` one-sided binomial tests (None without images)."""

    images: int
    best_model_hit_rate: float | None
    best_model_chance_rate: float | None
    all_matches: int
    all_matches_hit_rate: float | None
    all_matches_chance_rate: float | None
    best_model_median_iou: float | None
    seed_pairs: int
    seed_recall: float | None
    seed_chance: float | None
    p_best_vs_chance: float | None
    p_all_vs_chance: float | None


@dataclass
class HitTally:
    """Per image and (model, image) pair, whether matched and seeded boxes hit the image's grasp region, and
    how often boxes of the same sizes placed at random inside the object's region do (``draws`` each)."""

    draws: int
    best_hit: list = field(default_factory=list)
    best_chance: list = field(default_factory=list)
    best_iou: list = field(default_factory=list)
    all_hit: list = field(default_factory=list)
    all_chance: list = field(default_factory=list)
    seed_hit: list = field(default_factory=list)
    seed_chance: list = field(default_factory=list)

    def add_seeds(self, boxes: np.ndarray, truth: np.ndarray, region: np.ndarray, rng: np.random.Generator) -> None:
        """One model's seeds in one image: ``boxes`` (S, 4) its valid seeds' region boxes (none: skipped),
        ``truth`` (4,) the image's grasp region, ``region`` (4,) where chance places boxes. Chance: any of S
        random boxes of the seeds' sizes hits."""
        if len(boxes) == 0:
            return
        self.seed_hit.append(bool(box_hits(boxes, truth[None]).any()))
        rand = random_placements(boxes[:, 2:] - boxes[:, :2], region, self.draws, rng)  # (S, draws, 4)
        self.seed_chance.append(float(box_hits(rand, truth[None]).any(0).mean()))

    def add_matches(self, score: np.ndarray, boxes: np.ndarray, truth: np.ndarray, region: np.ndarray,
                    rng: np.random.Generator) -> None:
        """Every model's match in one image: ``score`` (M,) (not finite: no match; none: the image skipped),
        ``boxes`` (M, 4); the best-scoring match and every match, each against boxes of its size at random."""
        iou = np.nan_to_num(box_iou(boxes, truth[None]), nan=0.0)  # (M,)
        ok = np.isfinite(score)
        if not ok.any():
            return
        b = int(np.argmax(score))
        self.best_hit.append(iou[b] > IOU_THRESHOLD)
        self.all_hit.extend((iou[ok] > IOU_THRESHOLD).tolist())
        self.best_iou.append(float(iou[b]))
        size = boxes[:, 2:] - boxes[:, :2]
        for k in np.flatnonzero(ok):
            hit = box_hits(random_placements(size[k][None], region, self.draws, rng)[0], truth[None]).mean()
            self.all_chance.append(hit)
            if k == b:
                self.best_chance.append(hit)

    def summary(self) -> HitSummary:
        """The rates and the tests against chance."""
        n, m, s = len(self.best_hit), len(self.all_hit), len(self.seed_hit)
        mean = lambda v, any_: float(np.mean(v)) if any_ else None  # noqa: E731
        best_chance, all_chance = mean(self.best_chance, n), mean(self.all_chance, m)
        return HitSummary(n, mean(self.best_hit, n), best_chance, m, mean(self.all_hit, m), all_chance,
                          float(np.median(self.best_iou)) if n else None, s, mean(self.seed_hit, s),
                          mean(self.seed_chance, s),
                          binomial_greater_p(int(np.sum(self.best_hit)), n, best_chance) if n else None,
                          binomial_greater_p(int(np.sum(self.all_hit)), m, all_chance) if n else None)
