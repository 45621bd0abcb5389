"""evaluation.summary: a sweep's precision table and Fig. 8.32's t-tests on planted folds, against
scipy.stats.ttest_rel and the Bonferroni factors by hand; the pooled top 1."""

import math

import numpy as np
import pytest
from scipy import stats

from graspnet_affordance.evaluation.runs import FoldMetrics
from graspnet_affordance.evaluation.summary import (
    evaluation_markdown,
    pooled_top1,
    pooled_top1_markdown,
    precision_table,
    summarise_folds,
)

TOP = ("top1", "top2", "top3", "top_all")
BASELINES = ("random_orientation", "random_boxes", "random_boxes_stereo")
NAN = float("nan")


def _planted(folds=6, seed=3):
    """Ball, mug and jug over ``folds`` folds (the ball's random orientation scores exactly as its top 1, the
    jug's stereo baseline is undefined: no rig), a glass in fold 0 alone; top N at least top 1."""
    rng = np.random.default_rng(seed)
    values = {}
    for cat in ("ball", "mug", "jug"):
        top1 = rng.uniform(0.4, 0.8, folds)
        v = {"top1": top1, **{n: top1 + rng.uniform(0.0, 0.2, folds) for n in TOP[1:]},
             **{b: rng.uniform(0.1, 0.6, folds) for b in BASELINES}}
        if cat == "ball":
            v["random_orientation"] = top1.copy()
        if cat == "jug":
            v["random_boxes_stereo"] = np.full(folds, NAN)
        values[cat] = v
    out = []
    for k in range(folds):
        cats = {c: {n: {"precision": float(v[n][k])} for n in (*TOP, *BASELINES)} for c, v in values.items()}
        if k == 0:
            cats["glass"] = {n: {"precision": 0.5} for n in (*TOP, *BASELINES)}
        out.append(FoldMetrics(str(k), k, cats))
    return out, values


def test_precision_table_means_over_the_folds_with_the_category():
    folds, values = _planted()
    table = precision_table(folds, (*TOP, *BASELINES))
    assert list(table) == ["ball", "glass", "jug", "mug"]
    assert table["mug"]["top1"]["mean"] == pytest.approx(values["mug"]["top1"].mean())
    assert table["mug"]["top1"]["std"] == pytest.approx(values["mug"]["top1"].std())  # population SD, ddof 0
    assert table["glass"]["top2"]["mean"] == 0.5 and table["glass"]["top2"]["std"] == 0.0
    assert math.isnan(table["glass"]["top1"]["folds"][1])  # fold 1 has no glass
    assert math.isnan(table["jug"]["random_boxes_stereo"]["mean"])


def test_baseline_tests_are_one_sided_paired_t_tests_bonferroni_per_category_and_over_the_family():
    """The seed's convention (§8.3.2): each category's three comparisons of top 1 with a baseline corrected x 3
    (alpha 0.05 / 3), the ball's too (its random orientation scores as its top 1: a comparison with no p); the
    jug's two (no stereo baseline) x 2; the family-wide correction over the 7 tests with a p a second column."""
    folds, values = _planted()
    summary = summarise_folds(folds, TOP, BASELINES)
    tests = {(t.category, t.baseline): t for t in summary.tests}
    # with a p: ball x 2, mug x 3, jug x 2; the glass has one fold (no test)
    assert summary.family_tests == 7
    factor = {"ball": 3, "mug": 3, "jug": 2}
    for cat in ("ball", "mug", "jug"):
        for b in BASELINES:
            t = tests[(cat, b)]
            if (cat, b) in (("jug", "random_boxes_stereo"), ("ball", "random_orientation")):
                assert math.isnan(t.p) and t.folds == (0 if cat == "jug" else 6) and not t.significant
                assert math.isnan(t.p_bonferroni) and math.isnan(t.p_family)
                continue
            p = stats.ttest_rel(values[cat]["top1"], values[cat][b], alternative="greater").pvalue
            assert t.folds == 6 and t.p == pytest.approx(p)
            assert t.p_bonferroni == pytest.approx(min(1.0, factor[cat] * p)) and t.category_tests == factor[cat]
            assert t.significant == (min(1.0, factor[cat] * p) < 0.05)
            assert t.p_family == pytest.approx(min(1.0, 7 * p)) and t.family_tests == 7
    assert math.isnan(tests[("glass", "random_boxes")].p) and tests[("glass", "random_boxes")].category_tests == 0


def test_the_per_category_correction_decides_where_the_family_one_would_not():
    """p = 0.01 in each of four categories' three baseline tests: x 3 per category 0.03 (significant at 0.05),
    x 12 over the family 0.12 (not): the seed counts the former."""
    t = stats.t(df=4)
    d = 0.1 * np.array([-1.0, -0.5, 0.0, 0.5, 1.0])  # differences about their mean: SD 0.1 sqrt(0.625)
    shift = t.isf(0.01) * 0.1 * np.sqrt(0.625 / 5)  # the mean difference whose one-sided p is 0.01
    folds = [FoldMetrics(str(k), k, {c: {"top1": {"precision": 0.5 + shift + d[k]}}
                                     | {b: {"precision": 0.5} for b in BASELINES} for c in "abcd"})
             for k in range(5)]
    summary = summarise_folds(folds, TOP, BASELINES)  # top 2, 3, all not recorded: NaN
    for test in summary.tests:
        assert test.p == pytest.approx(0.01, rel=1e-9)
        assert test.p_bonferroni == pytest.approx(0.03, rel=1e-9) and test.significant
        assert test.p_family == pytest.approx(0.12, rel=1e-9) and test.family_tests == 12


def test_rank_tests_per_category_and_pooled_over_every_category_fold():
    folds, values = _planted()
    rank = {(t.category, t.lower, t.higher): t for t in summarise_folds(folds, TOP, BASELINES).rank_tests}
    for lo, hi in (("top1", "top2"), ("top1", "top3"), ("top1", "top_all"), ("top3", "top_all")):
        for cat in ("ball", "mug", "jug"):
            x, y = values[cat][lo], values[cat][hi]
            p = stats.ttest_rel(x, y, alternative="less").pvalue
            t = rank[(cat, lo, hi)]
            assert t.p == pytest.approx(p) and t.pairs == 6
            assert t.p_bonferroni == pytest.approx(min(1.0, 3 * p) if lo == "top1" else p)
            assert t.mean_difference == pytest.approx(float(np.mean(x - y)))
        # (all): the ball's six folds, the glass's one, the jug's and the mug's six, categories in order
        x = np.r_[values["ball"][lo], 0.5, values["jug"][lo], values["mug"][lo]]
        y = np.r_[values["ball"][hi], 0.5, values["jug"][hi], values["mug"][hi]]
        pooled = rank[("(all)", lo, hi)]
        assert pooled.pairs == 19 and pooled.p == pytest.approx(stats.ttest_rel(x, y, alternative="less").pvalue)
        assert math.isnan(rank[("glass", lo, hi)].p)  # one fold, no difference


def test_the_record_and_the_markdown_tables():
    folds, _ = _planted()
    summary = summarise_folds(folds, TOP, BASELINES)
    rec = summary.record()
    assert list(rec) == ["folds", "precision", "tests", "rank_tests"] and rec["folds"] == 6
    assert list(rec["tests"][0]) == ["category", "baseline", "folds", "p", "p_bonferroni", "category_tests",
                                     "significant_0.05", "p_family", "family_tests"]
    text = evaluation_markdown(summary, TOP, BASELINES)
    assert "Precision over 6 leave-one-object-out folds" in text and "p (family, 7 tests)" in text
    mug = {t.baseline: t for t in summary.tests if t.category == "mug"}["random_boxes"]
    assert f"| mug | random_boxes | 6 | {mug.p:.3g} | {mug.p_bonferroni:.3g} | {mug.p_family:.3g} |" in text
    jug = next(line for line in text.splitlines() if line.startswith("| jug |"))
    assert "| glass | 0.50 ± 0.00 |" in text and jug.split(" | ")[3] == "-"  # the jug's stereo baseline: none


def test_pooled_top1_sums_over_the_folds():
    folds = [FoldMetrics("0", 0, {"mug": {"top1": {"tp": 1, "fp": 2}}, "ball": {"top1": {"tp": 0, "fp": 1}}}),
             FoldMetrics("1", 1, {"mug": {"top1": {"tp": 3, "fp": 0}}})]
    table = pooled_top1(folds)
    assert table == {"mug": (4, 6), "ball": (0, 1)}
    lines = pooled_top1_markdown(["s"], [table])
    assert lines[2:] == ["| ball | 0 / 1 |", "| mug | 4 / 6 |", "| all | 4 / 7 |"]
