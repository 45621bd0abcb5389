"""The tests the evaluation makes (seed §8.3): paired t-tests, the exact McNemar test, Fisher's exact test and
Bonferroni corrections.

* :func:`paired_t_p` - a paired t-test's p (scipy.stats.ttest_rel), NaN where it is undefined;
* :func:`mcnemar_exact_p` - two paired classifiers' discordant views under a fair coin (two-sided);
* :func:`fisher_exact_p` - two-sided Fisher exact test of a 2 x 2 table;
* :func:`binomial_greater_p` - one-sided binomial test of a hit count against a chance rate;
* :func:`bonferroni` - one p-value corrected for ``m`` tests; :func:`finite_count` - how many tests a
  family has (those with a p-value).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

__all__ = ["paired_t_p", "mcnemar_exact_p", "fisher_exact_p", "binomial_greater_p", "bonferroni", "finite_count"]


def paired_t_p(a: np.ndarray, z: np.ndarray, alternative: str = "two-sided") -> float:
    """p of a paired t-test of ``a`` (N,) against ``z`` (N,) (scipy.stats.ttest_rel; ``alternative``
    ``greater``: a's mean above z's); NaN with fewer than two pairs or no difference at all."""
    from scipy import stats

    a, z = np.asarray(a, float), np.asarray(z, float)
    if len(a) < 2 or not np.any(a != z):
        return float("nan")
    return float(stats.ttest_rel(a, z, alternative=alternative).pvalue)


def mcnemar_exact_p(only_a: int, only_b: int) -> float:
    """Exact two-sided McNemar p-value: the split of the discordant pairs (``only_a`` right only by A,
    ``only_b`` only by B) as a binomial test under a fair coin; NaN where there are none."""
    from scipy import stats

    n = only_a + only_b
    return float(stats.binomtest(only_b, n, 0.5).pvalue) if n else float("nan")


def fisher_exact_p(table) -> float:
    """Two-sided Fisher exact p of the 2 x 2 table ``[[a_yes, a_no], [b_yes, b_no]]``."""
    from scipy.stats import fisher_exact

    return float(fisher_exact(table)[1])


def binomial_greater_p(hits: int, n: int, chance: float) -> float:
    """One-sided binomial p of ``hits`` or more successes in ``n`` trials of success rate ``chance``."""
    from scipy import stats

    return float(stats.binomtest(hits, n, chance, alternative="greater").pvalue)


def finite_count(ps: Iterable[float]) -> int:
    """The tests of a family that have a p-value (NaN: the test was not defined)."""
    return sum(1 for p in ps if math.isfinite(p))


def bonferroni(p: float, m: int) -> float:
    """``p`` corrected for ``m`` tests: min(1, m p); NaN stays NaN."""
    return min(1.0, p * m) if math.isfinite(p) else float("nan")
