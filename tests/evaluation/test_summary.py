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
    """Mug and jug over ``folds`` folds (the jug's stereo baseline undefined: no rig), a glass in fold 0 alone;
    top N at least top 1."""
    rng = np.random.default_rng(seed)
    values = {}
    for cat in ("mug", "jug"):
        top1 = rng.uniform(0.4, 0.8, folds)
        v = {"top1": top1, **{n: top1 + rng.uniform(0.0, 0.2, folds) for n in TOP[1:]},
             **{b: rng.uniform(0.1, 0.6, folds) for b in BASELINES}}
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
    assert list(table) == ["glass", "jug", "mug"]
    assert table["mug"]["top1"]["mean"] == pytest.approx(values["mug"]["top1"].mean())
    assert table["mug"]["top1"]["std"] == pytest.approx(values["mug"]["top1"].std())  # population SD, ddof 0
    assert table["glass"]["top2"]["mean"] == 0.5 and table["glass"]["top2"]["std"] == 0.0
    assert math.isnan(table["glass"]["top1"]["folds"][1])  # fold 1 has no glass
    assert math.isnan(table["jug"]["random_boxes_stereo"]["mean"])


def test_baseline_tests_are_one_sided_paired_t_tests_bonferroni_over_the_finite_family():
    folds, values = _planted()
    summary = summarise_folds(folds, TOP, BASELINES)
    tests = {(t.category, t.baseline): t for t in summary.tests}
    # finite: mug x 3, jug x 2 (no stereo baseline); the glass has one fold (no test)
    assert summary.family_tests == 5
    for cat in ("mug", "jug"):
        for b in BASELINES:
            t = tests[(cat, b)]
            if cat == "jug" and b == "random_boxes_stereo":
                assert math.isnan(t.p) and t.folds == 0 and not t.significant
                continue
            p = stats.ttest_rel(values[cat]["top1"], values[cat][b], alternative="greater").pvalue
            assert t.folds == 6 and t.p == pytest.approx(p)
            assert t.p_bonferroni == pytest.approx(min(1.0, 5 * p))
            assert t.significant == (min(1.0, 5 * p) < 0.05)
    assert math.isnan(tests[("glass", "random_boxes")].p)


def test_rank_tests_per_category_and_pooled_over_every_category_fold():
    folds, values = _planted()
    rank = {(t.category, t.lower, t.higher): t for t in summarise_folds(folds, TOP, BASELINES).rank_tests}
    for lo, hi in (("top1", "top2"), ("top1", "top3"), ("top1", "top_all"), ("top3", "top_all")):
        for cat in ("mug", "jug"):
            x, y = values[cat][lo], values[cat][hi]
            p = stats.ttest_rel(x, y, alternative="less").pvalue
            t = rank[(cat, lo, hi)]
            assert t.p == pytest.approx(p) and t.pairs == 6
            assert t.p_bonferroni == pytest.approx(min(1.0, 3 * p) if lo == "top1" else p)
            assert t.mean_difference == pytest.approx(float(np.mean(x - y)))
        # (all): the glass's one fold, the jug's and the mug's six, categories in order
        x = np.r_[0.5, values["jug"][lo], values["mug"][lo]]
        y = np.r_[0.5, values["jug"][hi], values["mug"][hi]]
        pooled = rank[("(all)", lo, hi)]
        assert pooled.pairs == 13 and pooled.p == pytest.approx(stats.ttest_rel(x, y, alternative="less").pvalue)
        assert math.isnan(rank[("glass", lo, hi)].p)  # one fold, no difference


def test_the_record_and_the_markdown_tables():
    folds, _ = _planted()
    summary = summarise_folds(folds, TOP, BASELINES)
    rec = summary.record()
    assert list(rec) == ["folds", "precision", "tests", "rank_tests"] and rec["folds"] == 6
    assert list(rec["tests"][0]) == ["category", "baseline", "folds", "p", "p_bonferroni", "significant_0.05"]
    text = evaluation_markdown(summary, TOP, BASELINES)
    assert "Precision over 6 leave-one-object-out folds" in text and "Bonferroni over 5 tests" in text
    jug = next(line for line in text.splitlines() if line.startswith("| jug |"))
    assert "| glass | 0.50 ± 0.00 |" in text and jug.split(" | ")[3] == "-"  # the jug's stereo baseline: none


def test_pooled_top1_sums_over_the_folds():
    folds = [FoldMetrics("0", 0, {"mug": {"top1": {"tp": 1, "fp": 2}}, "ball": {"top1": {"tp": 0, "fp": 1}}}),
             FoldMetrics("1", 1, {"mug": {"top1": {"tp": 3, "fp": 0}}})]
    table = pooled_top1(folds)
    assert table == {"mug": (4, 6), "ball": (0, 1)}
    lines = pooled_top1_markdown(["s"], [table])
    assert lines[2:] == ["| ball | 0 / 1 |", "| mug | 4 / 6 |", "| all | 4 / 7 |"]
