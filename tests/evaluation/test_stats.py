"""evaluation.stats against closed forms: the paired t-test with two degrees of freedom, McNemar's exact test as
binomial sums, Fisher's exact test as a hypergeometric count, Bonferroni by hand."""

import math

import numpy as np
import pytest

from graspnet_affordance.evaluation.stats import (
    binomial_greater_p,
    bonferroni,
    finite_count,
    fisher_exact_p,
    mcnemar_exact_p,
    paired_t_p,
)


def _t_df2(d):
    """t of three paired differences (two degrees of freedom)."""
    mean = sum(d) / 3
    sd = math.sqrt(sum((x - mean) ** 2 for x in d) / 2)
    return mean / (sd / math.sqrt(3))


def test_paired_t_p_is_the_closed_form_with_two_degrees_of_freedom():
    a, z = np.array([0.9, 0.7, 0.8]), np.array([0.5, 0.6, 0.2])
    t = _t_df2(list(a - z))
    # the t distribution with 2 degrees of freedom: P(|T| > t) = 1 - t / sqrt(t^2 + 2)
    assert paired_t_p(a, z) == pytest.approx(1 - t / math.sqrt(t * t + 2), rel=1e-9)
    assert paired_t_p(a, z, "greater") == pytest.approx((1 - t / math.sqrt(t * t + 2)) / 2, rel=1e-9)
    assert paired_t_p(a, z, "less") == pytest.approx(1 - (1 - t / math.sqrt(t * t + 2)) / 2, rel=1e-9)


def test_paired_t_p_is_undefined_with_one_pair_or_no_difference():
    assert math.isnan(paired_t_p(np.array([0.5]), np.array([0.1])))
    assert math.isnan(paired_t_p(np.array([0.5, 0.2]), np.array([0.5, 0.2])))
    assert math.isnan(paired_t_p(np.zeros(0), np.zeros(0)))


def test_mcnemar_is_twice_the_smaller_binomial_tail():
    # 1 against 5 discordant: 2 (C(6,0) + C(6,1)) / 2^6
    assert mcnemar_exact_p(1, 5) == pytest.approx(14 / 64, rel=1e-12)
    assert mcnemar_exact_p(5, 1) == pytest.approx(14 / 64, rel=1e-12)
    # 0 against 7: 2 / 2^7
    assert mcnemar_exact_p(0, 7) == pytest.approx(2 / 128, rel=1e-12)
    assert mcnemar_exact_p(3, 3) == pytest.approx(1.0)  # the split at its mean: capped at 1
    assert math.isnan(mcnemar_exact_p(0, 0))


def test_fisher_exact_is_the_hypergeometric_tail():
    # [[3, 0], [0, 3]]: margins 3/3; P(the observed table) = 1 / C(6, 3); two-sided: it and its mirror
    assert fisher_exact_p([[3, 0], [0, 3]]) == pytest.approx(2 / math.comb(6, 3), rel=1e-12)
    # [[2, 1], [0, 2]]: row margins 3, 2, column margins 2, 3; tables by the top-left cell x = 0, 1, 2 have
    # probabilities C(3, x) C(2, 2 - x) / C(5, 2) = 1/10, 6/10, 3/10; two-sided: those no more likely than x = 2
    assert fisher_exact_p([[2, 1], [0, 2]]) == pytest.approx(0.4, rel=1e-12)


def test_binomial_greater_is_the_upper_tail():
    # P(X >= 3 | n 4, 1/4) = C(4,3) (1/4)^3 (3/4) + (1/4)^4 = 13 / 256
    assert binomial_greater_p(3, 4, 0.25) == pytest.approx(13 / 256, rel=1e-12)
    assert binomial_greater_p(0, 5, 0.3) == pytest.approx(1.0)


def test_bonferroni_and_the_family_size():
    assert bonferroni(0.01, 3) == pytest.approx(0.03)
    assert bonferroni(0.4, 3) == 1.0  # capped
    assert math.isnan(bonferroni(float("nan"), 3))
    assert finite_count([0.1, float("nan"), 0.2]) == 2
