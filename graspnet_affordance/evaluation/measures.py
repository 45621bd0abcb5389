"""The seed's Ch. 8 measures of ranked grasp hypotheses on a test view.

* :func:`stereo_verdicts`: Algorithm 9 in both images (correct only when both boxes are);
* :func:`top_n`: a view is correct at Top N when one of its N best hypotheses is;
* :func:`detection_measures`: rate of coverage = (TP + FP) / views, precision = TP / (TP + FP) and
  probability of success = coverage x precision (Eq. 8.1);
* :func:`threshold_curve`: coverage and precision of the top 1 as one threshold for every model varies
  (Figs. 8.61-8.70), from a run's recorded matches;
* :func:`random_baselines`: the top-1 hypothesis with a uniform random hand orientation, with its boxes
  moved to uniform random places of the image, and the same with the stereo constraint (the right box
  on the left box's rows at a disparity drawn from the rig's range) (§8.3).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
import torch

from graspnet_affordance import geometry as G
from graspnet_affordance.evaluation.assessment import CORRECT, INVALID, WRONG, AssessmentConfig, assess_against

__all__ = ["stereo_verdicts", "location_verdicts", "top_n", "detection_measures", "threshold_curve", "random_baselines",
           "BASELINES"]

BASELINES = ("random_orientation", "random_boxes", "random_boxes_stereo")


def stereo_verdicts(boxes: np.ndarray, q_est: np.ndarray, q_mask: np.ndarray | None, gt: tuple,
                    config: AssessmentConfig | None = None) -> np.ndarray:
    """(H,) Algorithm 9 of H hypotheses in both images: CORRECT only when the left and the right box both are.

    Args:
        boxes: (H, 2, 4) left and right boxes; q_est: (H, S, 4) hand orientations, q_mask: (H, S).
        gt: the view's ground truth (:func:`~graspnet_affordance.evaluation.assessment.assess_against`).
    """
    c = config or AssessmentConfig()
    th = {"iou_threshold": c.iou_threshold, "hoe_threshold_deg": c.hoe_threshold_deg}
    left = assess_against(gt, boxes[:, 0], q_est, q_mask, 0, **th)
    right = assess_against(gt, boxes[:, 1], q_est, q_mask, 1, **th)
    return np.where((left == CORRECT) & (right == CORRECT), CORRECT, np.where(left == INVALID, INVALID, WRONG))


def location_verdicts(boxes: np.ndarray, q_est: np.ndarray, q_mask: np.ndarray | None, gt: tuple,
                      config: AssessmentConfig | None = None) -> np.ndarray:
    """(H,) Algorithm 9 of H hypotheses in both images on the boxes alone: :func:`stereo_verdicts` with any hand
    orientation accepted (no quaternion is more than 180 degrees off), so that a location found with the wrong
    hand orientation counts as correct here."""
    return stereo_verdicts(boxes, q_est, q_mask, gt, dataclasses.replace(config or AssessmentConfig(),
                                                                         hoe_threshold_deg=360.0))


def top_n(verdicts: np.ndarray, n: int) -> int:
    """CORRECT when one of the ``n`` best of the ranked ``verdicts`` (H,) is, else WRONG."""
    return int(CORRECT if (np.asarray(verdicts)[:n] == CORRECT).any() else WRONG)


def detection_measures(labels: Sequence[int | None]) -> dict:
    """Per view CORRECT, WRONG, or None (no hypothesis): TP, FP, coverage, precision, success (Eq. 8.1)."""
    n = len(labels)
    tp = sum(1 for v in labels if v == CORRECT)
    fp = sum(1 for v in labels if v is not None and v != CORRECT)
    cov = (tp + fp) / n if n else float("nan")
    prec = tp / (tp + fp) if tp + fp else float("nan")
    return {"images": n, "tp": tp, "fp": fp, "coverage": cov, "precision": prec,
            "success": cov * prec if tp + fp else 0.0}


def threshold_curve(view: np.ndarray, rank: np.ndarray, left_score: np.ndarray, verdict: np.ndarray,
                    n_views: int, thresholds: np.ndarray, top: int = 1) -> dict[str, np.ndarray]:
    """Top-N coverage and precision of ranked hypotheses when every model's threshold is ``t``, for each ``t``.

    A view's top N at ``t`` are its ``top`` best-ranked hypotheses whose left score exceeds ``t`` (the proposer
    keeps a model's match when its score passes the threshold and ranks what it keeps): the view is correct when
    one of them is, and uncovered when no hypothesis passes.

    Args:
        view: (H,) the view each hypothesis belongs to (any integer ids); rank: (H,) its rank within the view
            (0 best); left_score: (H,) what the threshold is compared with; verdict: (H,) Algorithm 9's
            verdict (CORRECT or not).
        n_views: the views of the set, covered or not (coverage's denominator).
        thresholds: (T,) the uniform thresholds; top: N of Top N.
    Returns:
        {"threshold", "tp", "fp" (T,) counts, "coverage", "precision" (T,) (precision NaN where nothing is
        covered)}.
    """
    view, rank = np.asarray(view), np.asarray(rank)
    left_score, verdict = np.asarray(left_score, float), np.asarray(verdict)
    t = np.asarray(thresholds, float)
    if top < 1:
        raise ValueError(f"top: N >= 1 of Top N, got {top}")
    if not (view.shape == rank.shape == left_score.shape == verdict.shape) or view.ndim != 1 or t.ndim != 1:
        raise ValueError(f"view, rank, left_score, verdict: expected four (H,) arrays and thresholds (T,), got "
                         f"{view.shape}, {rank.shape}, {left_score.shape}, {verdict.shape}, {t.shape}")
    order = np.lexsort((rank, view))  # by view, best first within a view
    view, left_score, correct = view[order], left_score[order], verdict[order] == CORRECT
    passes = left_score[None, :] > t[:, None]  # (T, H)
    count = np.cumsum(passes, axis=1)  # hypotheses passing so far, over all views
    start = np.flatnonzero(np.r_[True, view[1:] != view[:-1]]) if len(view) else np.zeros(0, int)
    group = np.cumsum(np.r_[True, view[1:] != view[:-1]]) - 1 if len(view) else np.zeros(0, int)
    before = np.where(start > 0, count[:, np.maximum(start - 1, 0)], 0)  # (T, groups): passing in earlier views
    within = count - before[:, group]  # 1, 2, ...: the position among the view's passing hypotheses
    best = passes & (within <= top)  # each view's first ``top`` passing hypotheses
    covered = np.zeros((len(t), len(start)), bool)
    right = np.zeros((len(t), len(start)), bool)
    np.logical_or.at(covered, (slice(None), group), best)
    np.logical_or.at(right, (slice(None), group), best & correct[None])
    tp = right.sum(1)
    fp = covered.sum(1) - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        precision = np.where(tp + fp > 0, tp / np.maximum(tp + fp, 1), np.nan)
    return {"threshold": t, "tp": tp, "fp": fp, "coverage": (tp + fp) / n_views if n_views else np.full(len(t), np.nan),
            "precision": precision}


def random_baselines(top: np.ndarray, hands: tuple[np.ndarray, np.ndarray | None], gt: tuple,
                     image_size: tuple[int, int], disparity: tuple[float, float] | None, draws: int,
                     rng: np.random.Generator, config: AssessmentConfig | None = None) -> dict[str, float]:
    """The three random baselines of a view's top-1 hypothesis: each the share of ``draws`` random draws
    that Algorithm 9 calls correct.

    Args:
        top: (2, 4) the top-1 left and right boxes; hands: ``(q_est (1, S, 4), q_mask (1, S))`` its hand
            orientations.
        image_size: (W, H); disparity: (low, high) pixels, the rig's range over the scene's depths (None: a rig
            that is not rectified; no stereo baseline, NaN).
        rng: the draws' generator (it also seeds the random orientations).
    """
    R = int(draws)
    W, H = image_size
    q_est, q_mask = hands
    tops = np.repeat(np.asarray(top)[None], R, 0)  # (R, 2, 4)
    rand_q = G.random_quaternion((R, 1), generator=torch.Generator().manual_seed(int(rng.integers(2**31))),
                                 dtype=torch.float64).numpy()
    size = tops[:, :, 2:] - tops[:, :, :2]
    x0 = rng.uniform(0, 1, (R, 2, 2)) * np.maximum(np.array([W, H]) - size, 0)
    rand_box = np.concatenate([x0, x0 + size], -1)
    stereo = None
    if disparity is not None:
        stereo = rand_box.copy()
        shift = rng.uniform(*disparity, R)
        stereo[:, 1, [1, 3]] = stereo[:, 0, [1, 3]]
        stereo[:, 1, [0, 2]] = stereo[:, 0, [0, 2]] - shift[:, None]
    qe, qm = np.repeat(q_est[:1], R, 0), None if q_mask is None else np.repeat(q_mask[:1], R, 0)
    share = lambda b, q, m: float((stereo_verdicts(b, q, m, gt, config) == CORRECT).mean())  # noqa: E731
    return {"random_orientation": share(tops, rand_q, None), "random_boxes": share(rand_box, qe, qm),
            "random_boxes_stereo": share(stereo, qe, qm) if stereo is not None else float("nan")}
