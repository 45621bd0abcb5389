"""The Ch. 8 measures and random baselines: hand-made cases and closed forms."""

import math

import numpy as np
import pytest
import torch

from graspnet_affordance import geometry as G
from graspnet_affordance.detection import AssessmentConfig
from graspnet_affordance.evaluation.assessment import CORRECT, INVALID, WRONG, GroundTruth
from graspnet_affordance.evaluation.measures import (
    detection_measures,
    random_baselines,
    stereo_verdicts,
    threshold_curve,
    top_n,
)


def test_measures_of_a_hand_made_list():
    m = detection_measures([CORRECT, WRONG, None, CORRECT, None])
    assert (m["tp"], m["fp"], m["images"]) == (2, 1, 5)
    assert m["coverage"] == pytest.approx(3 / 5) and m["precision"] == pytest.approx(2 / 3)
    assert m["success"] == pytest.approx(2 / 5)  # Eq. 8.1: coverage x precision = TP / images
    none = detection_measures([None, None])
    assert none["coverage"] == 0 and math.isnan(none["precision"]) and none["success"] == 0
    assert top_n(np.array([WRONG, WRONG, CORRECT]), 2) == WRONG and top_n(np.array([WRONG, CORRECT]), 2) == CORRECT


def _truth(box_left, box_right, q):
    """One grasp type, both cameras."""
    return GroundTruth(np.array([[box_left, box_right]], float), q[None].numpy(), np.zeros(1, bool),
                       np.zeros((1, 2, 4)), np.zeros(1, bool))


def test_stereo_verdicts_need_both_images():
    q = torch.tensor([1.0, 0, 0, 0], dtype=torch.float64)
    gt = _truth([10, 10, 30, 30], [5, 10, 25, 30], q)
    hands = q.expand(3, 1, 4).numpy()
    boxes = np.array([[[10, 10, 30, 30], [5, 10, 25, 30]],  # both right
                      [[10, 10, 30, 30], [60, 10, 80, 30]],  # right image wrong
                      [[60, 60, 80, 80], [5, 10, 25, 30]]], float)  # left image wrong
    assert stereo_verdicts(boxes, hands, None, gt).tolist() == [CORRECT, WRONG, WRONG]
    empty = _truth([np.nan] * 4, [np.nan] * 4, q)
    assert stereo_verdicts(boxes, hands, None, empty).tolist() == [INVALID] * 3


def test_random_baselines_follow_their_closed_forms():
    # The ground-truth box fills the image, so every random box of the top-1's size overlaps it by its area
    # share (0.6; at least 0.49 for a right box shifted 15 px over the image's edge, > 0.2): random boxes are
    # correct exactly when the orientation is. With the model's hands
    # equal to the ground truth that is always; a uniform random rotation is within 30 degrees of it with
    # probability (theta - sin theta) / pi (the angle of a uniform rotation has density (1 - cos t) / pi).
    W, H = 100, 80
    q = G.random_quaternion((), generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    gt = _truth([0, 0, W, H], [0, 0, W, H], q)
    top = np.array([[10, 10, 90, 70], [0, 10, 80, 70]], float)
    hands = (q.expand(1, 1, 4).numpy(), np.ones((1, 1), bool))
    n = 40000
    out = random_baselines(top, hands, gt, (W, H), (5.0, 15.0), n, np.random.default_rng(0))
    assert out["random_boxes"] == 1.0 and out["random_boxes_stereo"] == 1.0
    theta = math.radians(30)
    p = (theta - math.sin(theta)) / math.pi
    assert abs(out["random_orientation"] - p) < 5 * math.sqrt(p * (1 - p) / n)
    # a box far smaller than the ground truth is never correct wherever it lands; no rig: no stereo baseline
    small = np.array([[0, 0, 5, 5], [0, 0, 5, 5]], float)
    out = random_baselines(small, hands, gt, (W, H), None, 50, np.random.default_rng(1),
                           AssessmentConfig(iou_threshold=0.2))
    assert out["random_boxes"] == 0.0 and math.isnan(out["random_boxes_stereo"])


def test_stereo_baseline_keeps_rows_and_draws_the_disparity():
    # ground truth: a box on the left and the same box shifted by exactly 10 px on the right; a disparity range
    # around 10 px puts the random right box on it whenever the left one is (IoU of a 1-px shift of a 40-px box).
    W, H = 60, 50
    q = torch.tensor([1.0, 0, 0, 0], dtype=torch.float64)
    gt = _truth([0, 0, W, H], [-10, 0, W - 10, H], q)
    top = np.array([[0, 0, 40, 40], [0, 0, 40, 40]], float)
    hands = (q.expand(1, 1, 4).numpy(), None)
    out = random_baselines(top, hands, gt, (W, H), (9.5, 10.5), 200, np.random.default_rng(2))
    assert out["random_boxes_stereo"] == 1.0
    far = random_baselines(top, hands, gt, (W, H), (45.0, 50.0), 200, np.random.default_rng(2))
    assert far["random_boxes_stereo"] < out["random_boxes_stereo"]


def test_threshold_curve_of_a_hand_made_table():
    """Two views and one without hypotheses: view 7 ranks a (score 0.9, wrong) over b (0.5, right), view 3 has
    c (0.7, right). t = 0.6: view 7's top 1 is a (wrong), view 3's c: 1 TP, 1 FP of 3 views. t = 0.8: only a.
    t = 0.2: the same as 0.6 (the ranking, not the threshold, picks a). t = 0.95: nothing covered."""
    view, rank = np.array([7, 7, 3]), np.array([0, 1, 0])
    score, verdict = np.array([0.9, 0.5, 0.7]), np.array([WRONG, CORRECT, CORRECT])
    c = threshold_curve(view, rank, score, verdict, 3, np.array([0.2, 0.6, 0.8, 0.95]))
    assert c["tp"].tolist() == [1, 1, 0, 0] and c["fp"].tolist() == [1, 1, 1, 0]
    np.testing.assert_allclose(c["coverage"], [2 / 3, 2 / 3, 1 / 3, 0])
    np.testing.assert_allclose(c["precision"][:3], [0.5, 0.5, 0.0])
    assert math.isnan(c["precision"][3])
    # Top 2: at 0.2 view 7's second (b) is right too; at 0.6 b is below t, so view 7 stays wrong
    c2 = threshold_curve(view, rank, score, verdict, 3, np.array([0.2, 0.6]), top=2)
    assert c2["tp"].tolist() == [2, 1] and c2["fp"].tolist() == [0, 1]
    # a lower-ranked match is the top 1 once the better-ranked one falls below t (ranks need not follow scores)
    c = threshold_curve(np.array([1, 1]), np.array([0, 1]), np.array([0.4, 0.8]), np.array([WRONG, CORRECT]), 1,
                        np.array([0.5]))
    assert c["tp"].tolist() == [1] and c["fp"].tolist() == [0]


def test_threshold_curve_is_a_loop_over_views_and_thresholds():
    """Random tables in shuffled row order, Top 1 to 3, against the definition written as loops."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        n_views, H = int(rng.integers(1, 8)), int(rng.integers(0, 30))
        view = rng.integers(0, n_views, H)
        rank = np.zeros(H, int)
        for v in np.unique(view):  # ranks 0.. within each view, in a random order
            idx = np.flatnonzero(view == v)
            rank[idx] = rng.permutation(len(idx))
        score, verdict = rng.normal(size=H), rng.choice([CORRECT, WRONG, INVALID], H)
        t = np.sort(rng.normal(size=6))
        n = int(rng.integers(1, 4))
        got = threshold_curve(view, rank, score, verdict, n_views, t, top=n)
        for k, tk in enumerate(t):
            tp = fp = 0
            for v in range(n_views):
                cand = sorted((rank[h], h) for h in range(H) if view[h] == v and score[h] > tk)
                if cand:
                    hit = any(verdict[h] == CORRECT for _, h in cand[:n])
                    tp, fp = tp + hit, fp + (not hit)
            assert (got["tp"][k], got["fp"][k]) == (tp, fp)
            assert got["coverage"][k] == pytest.approx((tp + fp) / n_views)
