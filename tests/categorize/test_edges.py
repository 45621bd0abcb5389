"""Edge rules (categorize.edges): each rule's weights against its formula written out per pair."""

import math

import numpy as np
import pytest
import torch

from graspnet_affordance.categorize import EDGE_RULES, EdgeRule, edge_weights, largest_gap_threshold, modified_hcs


def brute_force(L, ref, rule):
    """The rule's table in docs/categorize.md, one pair at a time in float64."""
    L = np.asarray(L, float)
    n = len(L)
    R = L if rule.name == "seed" else L - np.asarray(ref)[None, :]
    s = np.minimum(R, R.T)
    m = np.zeros((n, n))
    t = rule.threshold
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            if rule.name in ("seed", "relative"):
                d = max(s[i, i] - t, s[j, j] - t)
                m[i, j] = max(s[i, j] - t, 0.0) / d if d > 0 else 0.0
            elif rule.name == "ratio":
                d = max(s[i, i], s[j, j])
                w = max(s[i, j], 0.0) / d if d > 0 else 0.0
                m[i, j] = w if w > t else 0.0
            else:
                gap = s[i, j] - max(s[i, i], s[j, j])
                m[i, j] = math.exp(min(gap, 0.0)) if gap > -t else 0.0
    return m


@pytest.mark.parametrize("rule", [EdgeRule("seed", 0.0), EdgeRule("seed", 3.0), EdgeRule("relative", 0.0),
                                  EdgeRule("relative", -1.5), EdgeRule("ratio", 0.0), EdgeRule("ratio", 0.3),
                                  EdgeRule("gap", 2.0)], ids=str)
def test_weights_follow_the_rule_formula(rule):
    rng = np.random.default_rng(0)
    n = 9
    L = rng.normal(0.0, 4.0, (n, n)) + np.diag(rng.uniform(6.0, 9.0, n))
    ref = rng.normal(-1.0, 1.0, n)
    m = edge_weights(torch.tensor(L), torch.tensor(ref), rule)
    expected = brute_force(L, ref, rule)
    # One subtraction, one division and an exp per entry: a few eps of values of order 1.
    torch.testing.assert_close(m, torch.tensor(expected), rtol=0, atol=8 * np.finfo(float).eps)
    assert torch.equal(m, m.T) and torch.all(m.diagonal() == 0) and torch.all((m >= 0) & (m <= 1))
    assert torch.equal(m > 0, torch.tensor(expected > 0))


def test_ratio_rule_is_free_of_units_and_scale():
    """Shifting every L by a constant (units) and scaling relative L (nats) leave the ratio graph as it is."""
    rng = np.random.default_rng(1)
    L = torch.tensor(rng.normal(0.0, 3.0, (7, 7)) + np.diag(np.full(7, 8.0)))
    ref = torch.tensor(rng.normal(0.0, 1.0, 7))
    rule = EdgeRule("ratio", 0.25)
    m = edge_weights(L, ref, rule)
    shifted = edge_weights(L + 5.0, ref + 5.0, rule)
    scaled = edge_weights(3.0 * (L - ref[None]) + ref[None], ref, rule)
    # m is a ratio of differences of values of order 10: the shift moves it by a few eps of those.
    torch.testing.assert_close(shifted, m, rtol=0, atol=32 * np.finfo(float).eps)
    torch.testing.assert_close(scaled, m, rtol=0, atol=32 * np.finfo(float).eps)


def test_nested_block_is_cut_by_the_ratio_rule_and_kept_by_threshold_zero():
    """Planted L: objects 0-2 (types A, B) nested in 3-5 (types A, B, H); cross fits keep a small positive share."""
    self_fit, cross = 6.0, 1.2  # nats per sample above the reference: cross/self = 0.2
    L = np.full((6, 6), -4.0)
    L[:3, :3] = L[3:, 3:] = self_fit
    L[3:, :3] = self_fit - 0.3  # the superset's model explains the subset's grasps well
    L[:3, 3:] = cross  # the subset's model misses the handle grasps: s_ij = cross
    L = torch.tensor(L)
    ref = torch.zeros(6)
    truth = np.array([0, 0, 0, 1, 1, 1])
    merged = modified_hcs(edge_weights(L, ref, EdgeRule("relative", 0.0)), 0.0).labels
    split = modified_hcs(edge_weights(L, ref, EdgeRule("ratio", 0.25)), 0.0).labels
    assert len(set(merged)) == 1
    assert len(set(split)) == 2 and all(len(set(split[truth == c])) == 1 for c in (0, 1))


def test_bad_rules_are_refused():
    with pytest.raises(ValueError, match="expected one of"):
        EdgeRule("max", 0.0)
    with pytest.raises(ValueError, match=r"\[0, 1\)"):
        EdgeRule("ratio", 1.5)
    with pytest.raises(ValueError, match="> 0"):
        EdgeRule("gap", 0.0)
    assert set(EDGE_RULES) == {"seed", "relative", "ratio", "gap", "ratio_auto"}


def test_largest_gap_threshold_against_a_sorted_list():
    rng = np.random.default_rng(2)
    L = torch.tensor(rng.normal(0.0, 4.0, (8, 8)) + np.diag(np.full(8, 9.0)))
    ref = torch.zeros(8)
    m = edge_weights(L, ref, EdgeRule("ratio", 0.0))
    values = sorted([0.0] + [float(m[i, j]) for i in range(8) for j in range(i + 1, 8) if m[i, j] > 0])
    widths = [b - a for a, b in zip(values, values[1:])]
    k = int(np.argmax(widths))
    assert largest_gap_threshold(m) == pytest.approx(0.5 * (values[k] + values[k + 1]), abs=4 * np.finfo(float).eps)
    auto = edge_weights(L, ref, EdgeRule("ratio_auto", 0.0))
    assert torch.equal(auto, edge_weights(L, ref, EdgeRule("ratio", largest_gap_threshold(m))))
    assert largest_gap_threshold(torch.zeros(4, 4)) == 0.0


@pytest.mark.parametrize("rule", [EdgeRule("seed", 0.0), EdgeRule("seed", 3.0), EdgeRule("relative", 0.0),
                                  EdgeRule("relative", -1.5), EdgeRule("ratio", 0.0), EdgeRule("ratio", 0.65),
                                  EdgeRule("gap", 2.0), EdgeRule("gap", 0.5)], ids=str)
def test_edge_levels_decide_each_edge_from_the_self_fits(rule):
    """``edge_levels``: an edge exactly where both directions beat their level (against the per-pair formula),
    whatever the off-diagonal L; the scale is max(s_ii, s_jj) on relative L, clamped at 0."""
    from graspnet_affordance.categorize import edge_levels

    rng = np.random.default_rng(3)
    for trial in range(20):
        n = 8
        L = rng.normal(0.0, 4.0, (n, n)) + np.diag(rng.uniform(-2.0, 9.0, n))  # some self-fits below the blob
        ref = rng.normal(-1.0, 1.0, n)
        level, scale = edge_levels(torch.tensor(L.diagonal()), torch.tensor(ref), rule)
        lv = level.numpy()
        predicted = (L > lv) & (L.T > lv.T)
        np.fill_diagonal(predicted, False)
        assert np.array_equal(predicted, brute_force(L, ref, rule) > 0), trial
        d = L.diagonal() - ref
        np.testing.assert_array_equal(scale.numpy(), np.maximum(np.maximum.outer(d, d), 0.0))
    with pytest.raises(ValueError, match="ratio_auto"):
        edge_levels(torch.zeros(3), torch.zeros(3), EdgeRule("ratio_auto"))


def test_repair_candidates_are_the_unsure_pairs_with_enough_common_neighbours():
    from graspnet_affordance.categorize import repair_candidates

    rng = np.random.default_rng(5)
    n = 12
    for trial in range(10):
        e = np.triu(rng.random((n, n)) < 0.35, 1)
        e = e | e.T
        u = rng.random((n, n)) < 0.6  # not symmetric: a pair is unsure only when both directions are
        for k in (1, 2, 3):
            got = repair_candidates(torch.tensor(e), torch.tensor(u), k).numpy()
            want = np.zeros((n, n), bool)
            for i in range(n):
                for j in range(n):
                    common = sum(e[i, m] and e[j, m] for m in range(n))
                    want[i, j] = i != j and u[i, j] and u[j, i] and common >= k
            assert np.array_equal(got, want), (trial, k)
    with pytest.raises(ValueError, match="min_common"):
        repair_candidates(torch.zeros(2, 2, dtype=torch.bool), torch.zeros(2, 2, dtype=torch.bool), 0)
