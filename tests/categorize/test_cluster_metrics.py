"""Rand and adjusted Rand index against scikit-learn's implementations."""

import numpy as np
import pytest

from graspnet_affordance.categorize import adjusted_rand_index, contingency_table, rand_index

metrics = pytest.importorskip("sklearn.metrics")

EPS = np.finfo(np.float64).eps


def ari_bound(a, b):
    """Round-off bound for comparing two float64 evaluations of the adjusted Rand index.

    Both start from integer pair counts (exact in float64). scikit-learn's closed form rounds once;
    the package's ``(a - E) / (max - E)`` rounds the expected count E = T P / C(n, 2) (relative eps/2)
    and then subtracts it, so that rounding is amplified by E / |max - E|: at most about
    eps (2 + E / |max - E|) in all. 16 eps (1 + E / |max - E|) keeps a margin of 8 on that.
    """
    table = contingency_table(a, b).astype(np.float64)
    c2 = lambda x: float((x * (x - 1) / 2).sum())  # noqa: E731
    n = table.sum()
    t, p = c2(table.sum(1)), c2(table.sum(0))
    expected = t * p / (n * (n - 1) / 2)
    return 16 * EPS * (1 + expected / abs(0.5 * (t + p) - expected))


@pytest.mark.parametrize("seed", range(20))
def test_random_labelings_match_sklearn(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 60))
    a = rng.integers(0, int(rng.integers(1, 8)), n)
    b = rng.integers(0, int(rng.integers(1, 8)), n)
    # The Rand index is one ratio of exact integer counts on either side (one rounding each, in [0, 1]).
    assert rand_index(a, b) == pytest.approx(metrics.rand_score(a, b), abs=8 * EPS, rel=0)
    ari = metrics.adjusted_rand_score(a, b)
    if ari == 1.0 and len(set(a)) in (1, n):  # a trivial pair of partitions: the special value, exactly
        assert adjusted_rand_index(a, b) == 1.0
    else:
        assert adjusted_rand_index(a, b) == pytest.approx(ari, abs=ari_bound(a, b), rel=0)


@pytest.mark.parametrize(
    "a, b",
    [
        ([0, 0, 0, 0], [1, 1, 1, 1]),  # one cluster each
        ([0, 1, 2, 3], [3, 2, 1, 0]),  # all singletons
        ([0, 0, 0, 0], [0, 1, 2, 3]),
        ([0, 0, 1, 1, 2], [5, 5, 7, 7, 9]),  # relabelled, identical
        ([0], [0]),
        ([0, 1], [0, 0]),
    ],
)
def test_limit_cases_match_sklearn(a, b):
    # Limit cases give exact values (0 or 1: ratios of equal or zero integer counts, or the special case).
    assert rand_index(a, b) == metrics.rand_score(a, b)
    assert adjusted_rand_index(a, b) == metrics.adjusted_rand_score(a, b)


def test_contingency_table_counts_and_torch_input():
    torch = pytest.importorskip("torch")
    t = np.array([0, 0, 1, 1, 1, 2])
    p = np.array([4, 4, 4, 5, 5, 5])
    brute = np.array([[np.sum((t == i) & (p == j)) for j in (4, 5)] for i in (0, 1, 2)])
    np.testing.assert_array_equal(contingency_table(t, p), brute)
    assert adjusted_rand_index(torch.tensor(t), torch.tensor(p)) == pytest.approx(
        metrics.adjusted_rand_score(t, p), abs=ari_bound(t, p), rel=0)


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="lengths differ"):
        rand_index([0, 1], [0, 1, 2])
    with pytest.raises(ValueError, match="1-D"):
        adjusted_rand_index(np.zeros((2, 2)), np.zeros((2, 2)))
