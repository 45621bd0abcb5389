"""evaluation.boxes: hits of planted boxes by hand-computed IoU, random placements inside their region, and the
tally's rates against chance where chance is 0 or 1 by construction, its binomial tests in closed form."""

import numpy as np
import pytest

from graspnet_affordance.evaluation.boxes import HitTally, box_hits, random_placements, seed_hits

TRUTH = np.array([0.0, 0.0, 10.0, 10.0])
REGION = np.array([0.0, 0.0, 10.0, 10.0])


def test_box_hits_are_iou_above_the_threshold_with_any_truth_box():
    boxes = np.array([[0, 0, 10, 5],  # IoU 50 / 100
                      [8, 8, 18, 18],  # 4 / 196
                      [np.nan, 0, 1, 1],  # invalid: no hit
                      [20, 20, 30, 25]])  # only the second truth box: 50 / 100
    truth = np.array([TRUTH, [20, 20, 30, 30]])
    assert box_hits(boxes, truth).tolist() == [True, False, False, True]
    assert box_hits(boxes, truth, iou_threshold=0.6).tolist() == [False] * 4
    assert box_hits(boxes[None], truth[:1]).tolist() == [[True, False, False, False]]  # leading dims kept


def test_random_placements_keep_their_sizes_inside_the_region():
    rng = np.random.default_rng(0)
    sizes = np.array([[2.0, 4.0], [12.0, 3.0]])  # the second wider than the region: starts at its left edge
    boxes = random_placements(sizes, REGION, 4000, rng)
    assert boxes.shape == (2, 4000, 4)
    np.testing.assert_allclose(boxes[..., 2:] - boxes[..., :2], np.broadcast_to(sizes[:, None], (2, 4000, 2)))
    assert (boxes[0, :, :2] >= 0).all() and (boxes[0, :, 2:] <= 10).all()
    assert (boxes[1, :, 0] == 0).all()
    # uniform corners: x0 on [0, 8], y0 on [0, 6]; means 4 and 3 within a few standard errors
    assert boxes[0, :, 0].mean() == pytest.approx(4.0, abs=0.15)
    assert boxes[0, :, 1].mean() == pytest.approx(3.0, abs=0.15)


def test_seed_hits_are_the_best_seed_and_any_seed():
    boxes = np.array([[[0, 0, 10, 5], [30, 30, 31, 31], [np.nan] * 4],
                      [[30, 30, 31, 31], [0, 0, 10, 10], [0, 0, 1, 1]]])  # (M=2, H=3)
    hit1, hit_h = seed_hits(boxes, TRUTH[None])
    assert hit1.tolist() == [True, False] and hit_h.tolist() == [True, True]


def test_the_tally_against_chance_where_chance_is_certain_or_impossible():
    rng = np.random.default_rng(1)
    tally = HitTally(draws=50)
    # a 5 x 10 box anywhere in the region overlaps the 10 x 10 truth by 1/2: chance 1; a 1 x 1 box by 1/100: 0
    score = np.array([0.5, -np.inf, 0.9])
    boxes = np.array([[0, 0, 5, 10], [40, 40, 41, 41], [3, 3, 4, 4]], float)
    tally.add_matches(score, boxes, TRUTH, REGION, rng)
    tally.add_matches(np.full(3, -np.inf), boxes, TRUTH, REGION, rng)  # no match: the image is left out
    tally.add_seeds(np.array([[0, 0, 5, 10], [3, 3, 4, 4]], float), TRUTH, REGION, rng)
    tally.add_seeds(np.zeros((0, 4)), TRUTH, REGION, rng)  # no valid seed: no pair
    s = tally.summary()
    # the best-scoring match is the 1 x 1 box (0.9): no hit, chance 0; every match: 1 of 2, chance (1 + 0) / 2
    assert (s.images, s.best_model_hit_rate, s.best_model_chance_rate) == (1, 0.0, 0.0)
    assert (s.all_matches, s.all_matches_hit_rate, s.all_matches_chance_rate) == (2, 0.5, 0.5)
    assert s.best_model_median_iou == pytest.approx(0.01)
    # the seeds: one pair, hit; chance: one of the two random boxes is 5 x 10, so every draw hits
    assert (s.seed_pairs, s.seed_recall, s.seed_chance) == (1, 1.0, 1.0)
    # binomial, one-sided: P(X >= 0) = 1; P(X >= 1 | n 2, 1/2) = 3/4
    assert s.p_best_vs_chance == pytest.approx(1.0) and s.p_all_vs_chance == pytest.approx(0.75)
    empty = HitTally(draws=5).summary()
    assert empty.images == 0 and empty.best_model_hit_rate is None and empty.p_best_vs_chance is None
