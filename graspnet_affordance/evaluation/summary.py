"""A leave-one-object-out sweep summarised (seed Fig. 8.32, §8.3.2): precision per category and measure over
the folds, and the paired one-sided t-tests of top 1 against the random baselines and against top 2, 3, all.

* :func:`precision_table` - per category and measure the folds' precisions, their mean and SD;
* :func:`baseline_tests` - top 1 above each random baseline (:class:`BaselineTest`), Bonferroni-corrected over
  the category's three comparisons (the seed's convention) and, as a second column, over the whole family;
* :func:`rank_tests` - top 1 below top 2, 3, all and top 3 below top all (:class:`RankTest`);
* :func:`summarise_folds` - all three (:class:`EvaluationSummary`); :func:`evaluation_markdown` its tables;
* :func:`pooled_top1` - views whose top 1 is correct / views with a top 1, summed over the folds.

The measures' names are the keys of ``evaluate/metrics.json`` (``top1``, ..., the baselines), passed in.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from graspnet_affordance.evaluation.runs import FoldMetrics
from graspnet_affordance.evaluation.stats import bonferroni, finite_count, paired_t_p

__all__ = ["RANK_PAIRS", "BaselineTest", "RankTest", "EvaluationSummary", "precision_table", "baseline_tests",
           "rank_tests", "summarise_folds", "evaluation_markdown", "pooled_top1", "pooled_top1_markdown"]

# Fig. 8.32's rank tests: (lower, higher); top 1's three are Bonferroni-corrected x 3, top 3 against top all not
RANK_PAIRS = (("top1", "top2"), ("top1", "top3"), ("top1", "top_all"), ("top3", "top_all"))
ALL = "(all)"  # the rank tests' row pooled over every category's folds


@dataclass
class BaselineTest:
    """Top 1 above one random baseline for one category: paired one-sided t-test over the ``folds`` where both
    have a precision.

    ``p_bonferroni`` is corrected over the category's ``category_tests`` comparisons (the seed's §8.3.2: its
    three random baselines, alpha 0.05 / 3 = 0.017; a baseline counts where it has two folds or more, also when
    it scores exactly as top 1 and the test has no p, as the balls' random orientation) and ``significant`` is
    ``p_bonferroni < 0.05``; ``p_family`` is corrected over every category's tests with a p (``family_tests``).
    """

    category: str
    baseline: str
    folds: int
    p: float
    p_bonferroni: float = math.nan
    category_tests: int = 0
    significant: bool = False
    p_family: float = math.nan
    family_tests: int = 0

    def record(self) -> dict:
        """The JSON record (``significant_0.05`` for :attr:`significant`)."""
        return {"category": self.category, "baseline": self.baseline, "folds": self.folds, "p": self.p,
                "p_bonferroni": self.p_bonferroni, "category_tests": self.category_tests,
                "significant_0.05": self.significant, "p_family": self.p_family, "family_tests": self.family_tests}


@dataclass
class RankTest:
    """``lower`` below ``higher`` for one category (or :data:`ALL`): paired one-sided t-test over ``pairs``
    category-folds; ``p_bonferroni`` x 3 where ``lower`` is top 1 (its three tests), else ``p``."""

    category: str
    lower: str
    higher: str
    pairs: int
    p: float
    mean_difference: float
    p_bonferroni: float
    significant: bool = False

    def record(self) -> dict:
        """The JSON record (``significant_0.05`` for :attr:`significant`)."""
        return {"category": self.category, "lower": self.lower, "higher": self.higher, "pairs": self.pairs,
                "p": self.p, "mean_difference": self.mean_difference, "p_bonferroni": self.p_bonferroni,
                "significant_0.05": self.significant}


class EvaluationSummary(NamedTuple):
    """A sweep's summary: ``folds`` jobs, ``precision`` (:func:`precision_table`), the baseline and rank tests,
    and ``family_tests``, the number of finite baseline tests the family-wide correction is over."""

    folds: int
    precision: dict
    tests: list[BaselineTest]
    rank_tests: list[RankTest]
    family_tests: int

    def record(self) -> dict:
        """``evaluation.json``: folds, precision, tests, rank_tests."""
        return {"folds": self.folds, "precision": self.precision, "tests": [t.record() for t in self.tests],
                "rank_tests": [t.record() for t in self.rank_tests]}


def _mean_sd(v: list[float]) -> tuple[float, float]:
    finite = np.isfinite(v).any()
    return (float(np.nanmean(v)) if finite else float("nan"), float(np.nanstd(v)) if finite else float("nan"))


def precision_table(folds: Sequence[FoldMetrics], names: Sequence[str]) -> dict:
    """Per category (sorted) and measure ``names``: ``{"mean", "std", "folds"}``, the precision of each fold
    (NaN where the fold lacks the category or it has no hypothesis), their mean and SD over the finite ones."""
    cats = sorted({c for f in folds for c in f.categories})
    table = {}
    for c in cats:
        per = {n: [f.categories.get(c, {}).get(n, {}).get("precision", float("nan")) for f in folds] for n in names}
        table[c] = {n: dict(zip(("mean", "std"), _mean_sd(v), strict=True)) | {"folds": v} for n, v in per.items()}
    return table


def baseline_tests(table: dict, baselines: Sequence[str]) -> tuple[list[BaselineTest], int]:
    """Top 1 above each baseline per category (paired one-sided t-tests over the folds where both are finite),
    Bonferroni over the category's comparisons (``p_bonferroni``, ``significant``; see :class:`BaselineTest`)
    and over every (category, baseline) test with a p (``p_family``); (tests, number of tests of the family)."""
    tests = []
    for c, per in table.items():
        for b in baselines:
            a, z = np.asarray(per["top1"]["folds"], float), np.asarray(per[b]["folds"], float)
            ok = np.isfinite(a) & np.isfinite(z)
            tests.append(BaselineTest(c, b, int(ok.sum()), paired_t_p(a[ok], z[ok], "greater")))
    m = finite_count(t.p for t in tests)
    per_category = {c: sum(1 for t in tests if t.category == c and t.folds >= 2) for c in table}
    for t in tests:
        t.category_tests, t.family_tests = per_category[t.category], m
        t.p_bonferroni, t.p_family = bonferroni(t.p, t.category_tests), bonferroni(t.p, m)
        t.significant = bool(t.p_bonferroni < 0.05) if math.isfinite(t.p) else False
    return tests, m


def _pairs(table: dict, cats: Sequence[str], lower: str, higher: str) -> tuple[np.ndarray, np.ndarray]:
    """The (lower, higher) precisions of ``cats``' folds where both are finite, category by category."""
    a, z = [], []
    for k in cats:
        x, y = np.asarray(table[k][lower]["folds"], float), np.asarray(table[k][higher]["folds"], float)
        ok = np.isfinite(x) & np.isfinite(y)
        a, z = a + x[ok].tolist(), z + y[ok].tolist()
    return np.asarray(a), np.asarray(z)


def rank_tests(table: dict, pairs: Sequence[tuple[str, str]] = RANK_PAIRS) -> list[RankTest]:
    """Fig. 8.32's rank tests as the seed makes them, per category and over every (category, fold) pair of all
    categories (:data:`ALL`): ``lower`` below ``higher`` (paired one-sided t-tests), x 3 where ``lower`` is top 1
    (alpha 0.05 / 3 = 0.017), unadjusted otherwise."""
    cats = list(table)
    out = []
    for c in [*cats, ALL]:
        for lo, hi in pairs:
            a, z = _pairs(table, cats if c == ALL else [c], lo, hi)
            p = paired_t_p(a, z, "less")
            t = RankTest(c, lo, hi, len(a), p, float(np.mean(a - z)) if len(a) else float("nan"),
                         bonferroni(p, 3) if lo == "top1" and np.isfinite(p) else p)
            t.significant = bool(t.p_bonferroni < 0.05) if np.isfinite(t.p) else False
            out.append(t)
    return out


def summarise_folds(folds: Sequence[FoldMetrics], tops: Sequence[str], baselines: Sequence[str]) -> EvaluationSummary:
    """Precision table, baseline tests and rank tests of a sweep's folds (``tops``: the Top N measures)."""
    table = precision_table(folds, (*tops, *baselines))
    tests, m = baseline_tests(table, baselines)
    return EvaluationSummary(len(folds), table, tests, rank_tests(table), m)


def evaluation_markdown(summary: EvaluationSummary, tops: Sequence[str], baselines: Sequence[str]) -> str:
    """``evaluation.md``'s three tables (no final newline): precision (mean ± SD), the baseline tests and the
    rank tests."""
    fmt = lambda d: "-" if d["mean"] != d["mean"] else f"{d['mean']:.2f} ± {d['std']:.2f}"  # noqa: E731
    names, table = (*baselines, *tops), summary.precision
    lines = [f"Precision over {summary.folds} leave-one-object-out folds (mean ± std)", "",
             "| category | " + " | ".join(n.replace("_", " ") for n in names) + " |", "|---" * (len(names) + 1) + "|"]
    lines += [f"| {c} | " + " | ".join(fmt(table[c][n]) for n in names) + " |" for c in table]
    lines += ["", "Top 1 > baseline, paired one-sided t-test over the folds; p (Bonferroni): over the category's "
              "comparisons (its three baselines, alpha 0.05 / 3 = 0.017, as the seed's §8.3.2; fewer where a "
              f"baseline has under two folds); p (family): over all {summary.family_tests} tests with a p:", "",
              f"| category | baseline | folds | p | p (Bonferroni) | p (family, {summary.family_tests} tests) |",
              "|---|---|---|---|---|---|"]
    lines += [f"| {t.category} | {t.baseline} | {t.folds} | {t.p:.3g} | {t.p_bonferroni:.3g} | {t.p_family:.3g} |"
              for t in summary.tests]
    lines += ["", "Top 1 lower than top 2, 3, all and top 3 lower than top all, paired one-sided t-tests (per "
              "category over the folds; (all): over every category's folds); top 1's three tests Bonferroni-adjusted "
              "(x 3), top 3 against top all not:", "",
              "| category | lower | higher | pairs | mean difference | p | p (adjusted) |", "|---" * 7 + "|"]
    lines += [f"| {t.category} | {t.lower.replace('_', ' ')} | {t.higher.replace('_', ' ')} | {t.pairs} | "
              f"{t.mean_difference:.3f} | {t.p:.3g} | {t.p_bonferroni:.3g} |" for t in summary.rank_tests]
    return "\n".join(lines)


def pooled_top1(folds: Sequence[FoldMetrics]) -> dict[str, tuple[int, int]]:
    """Per category (first seen first): (views whose top 1 is correct, views with a top 1) summed over the
    folds (``top1``'s ``tp`` and ``tp + fp``)."""
    out: dict[str, tuple[int, int]] = {}
    for f in folds:
        for cat, m in f.categories.items():
            tp, n = out.get(cat, (0, 0))
            out[cat] = (tp + m["top1"]["tp"], n + m["top1"]["tp"] + m["top1"]["fp"])
    return out


def pooled_top1_markdown(names: Sequence[str], tables: Sequence[dict[str, tuple[int, int]]]) -> list[str]:
    """The lines of a table of :func:`pooled_top1` per sweep (columns ``names``), categories sorted, then all."""
    cats = sorted({c for t in tables for c in t})
    lines = ["| category | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for c in cats + ["all"]:
        cells = []
        for t in tables:
            tp, n = (sum(v[0] for v in t.values()), sum(v[1] for v in t.values())) if c == "all" else t.get(c, (0, 0))
            cells.append(f"{tp} / {n}")
        lines.append(f"| {c} | " + " | ".join(cells) + " |")
    return lines
