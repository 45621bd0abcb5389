"""Agreement of two partitions: Rand index and adjusted Rand index (§6.2).

Both count pairs of elements through the contingency table ``n_xy`` of the
two labelings: ``a = sum C(n_xy, 2)`` pairs are together in both partitions.
The Rand index (Rand, 1971) is the fraction of pairs on which the partitions
agree; the adjusted index (Hubert and Arabie, 1985) subtracts its expectation
under random labelings with the same cluster sizes and rescales so that
identical partitions score 1.
"""

from __future__ import annotations

import numpy as np

__all__ = ["adjusted_rand_index", "contingency_table", "rand_index"]


def _labels(x, name: str) -> np.ndarray:
    a = x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x)
    if a.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D label vector (n,), got shape {a.shape}")
    return a


def contingency_table(labels_true, labels_pred) -> np.ndarray:
    """Counts of elements per (true cluster, found cluster).

    Args:
        labels_true: (n,) labels of the reference partition (any hashable values).
        labels_pred: (n,) labels of the partition to assess.
    Returns:
        (r, s) int64 table, r and s the numbers of distinct labels.
    """
    t, p = _labels(labels_true, "labels_true"), _labels(labels_pred, "labels_pred")
    if t.shape != p.shape:
        raise ValueError(f"labels_true and labels_pred: lengths differ ({t.shape[0]} vs {p.shape[0]})")
    _, ti = np.unique(t, return_inverse=True)
    _, pi = np.unique(p, return_inverse=True)
    table = np.zeros((ti.max(initial=-1) + 1, pi.max(initial=-1) + 1), dtype=np.int64)
    np.add.at(table, (ti.ravel(), pi.ravel()), 1)
    return table


def _pair_counts(table: np.ndarray) -> tuple[float, float, float, float]:
    """(pairs together in both, together in true, together in pred, all pairs)."""

    def c2(x: np.ndarray) -> float:
        x = x.astype(np.float64)
        return float((x * (x - 1.0) / 2.0).sum())

    n = table.sum()
    return c2(table), c2(table.sum(1)), c2(table.sum(0)), float(n * (n - 1) / 2.0)


def rand_index(labels_true, labels_pred) -> float:
    """Rand index ``(a + b) / C(n, 2)``, the fraction of agreeing pairs.

    Args:
        labels_true, labels_pred: (n,) labels.
    Returns:
        value in [0, 1]; 1.0 for fewer than two elements.
    """
    a, t, p, total = _pair_counts(contingency_table(labels_true, labels_pred))
    if total == 0:
        return 1.0
    # b = pairs apart in both = total - (together in true) - (together in pred) + a.
    return (a + (total - t - p + a)) / total


def adjusted_rand_index(labels_true, labels_pred) -> float:
    """Adjusted Rand index of Hubert and Arabie (1985).

    ``(a - E[a]) / (max - E[a])`` with ``E[a] = T P / C(n, 2)`` and
    ``max = (T + P) / 2``, T and P the together-pairs of each partition.

    Args:
        labels_true, labels_pred: (n,) labels.
    Returns:
        value <= 1; 1.0 when max == E[a], which happens only when both
        partitions are the same trivial one (one cluster, or all singletons).
    """
    a, t, p, total = _pair_counts(contingency_table(labels_true, labels_pred))
    if total == 0:
        return 1.0
    expected = t * p / total
    best = 0.5 * (t + p)
    if best == expected:
        return 1.0
    return (a - expected) / (best - expected)
