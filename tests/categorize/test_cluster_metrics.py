"""Rand and adjusted Rand index against scikit-learn's implementations."""

import numpy as np
import pytest

from graspnet_affordance.categorize import adjusted_rand_index, contingency_table, rand_index

metrics = pytest.importorskip("sklearn.metrics")


@pytest.mark.parametrize("seed", range(20))
def test_random_labelings_match_sklearn(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 60))
    a = rng.integers(0, int(rng.integers(1, 8)), n)
    b = rng.integers(0, int(rng.integers(1, 8)), n)
    assert rand_index(a, b) == pytest.approx(metrics.rand_score(a, b), abs=1e-12)
    assert adjusted_rand_index(a, b) == pytest.approx(metrics.adjusted_rand_score(a, b), abs=1e-12)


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
    assert rand_index(a, b) == pytest.approx(metrics.rand_score(a, b), abs=1e-12)
    assert adjusted_rand_index(a, b) == pytest.approx(metrics.adjusted_rand_score(a, b), abs=1e-12)


def test_contingency_table_counts_and_torch_input():
    torch = pytest.importorskip("torch")
    t = np.array([0, 0, 1, 1, 1, 2])
    p = np.array([4, 4, 4, 5, 5, 5])
    brute = np.array([[np.sum((t == i) & (p == j)) for j in (4, 5)] for i in (0, 1, 2)])
    np.testing.assert_array_equal(contingency_table(t, p), brute)
    assert adjusted_rand_index(torch.tensor(t), torch.tensor(p)) == pytest.approx(metrics.adjusted_rand_score(t, p))


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="lengths differ"):
        rand_index([0, 1], [0, 1, 2])
    with pytest.raises(ValueError, match="1-D"):
        adjusted_rand_index(np.zeros((2, 2)), np.zeros((2, 2)))
