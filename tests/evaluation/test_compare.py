"""evaluation.compare: two settings' top 1 compared per view and per category-fold, on hand-made evaluation
records with hand-computed counts and p-values (what experiments/compare_settings.py writes)."""

import csv
import json
import math
from pathlib import Path

import pytest

from graspnet_affordance.errors import UserError
from graspnet_affordance.evaluation.compare import compare_markdown, compare_runs


def _run(root: Path, name: str, views: list[tuple[str, str, str]]) -> Path:
    """A run directory whose evaluate/images.csv holds (sample_id, category, top1 cell) rows."""
    d = root / name / "evaluate"
    d.mkdir(parents=True)
    with open(d / "images.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, ["row", "sample_id", "category", "top1"])
        w.writeheader()
        w.writerows({"row": i, "sample_id": s, "category": c, "top1": t} for i, (s, c, t) in enumerate(views))
    return root / name


def test_counts_and_tests_against_hand_computed(tmp_path):
    # fold 0: mug views m1..m4, ball views b1, b2; fold 1: mug views n1..n3, ball n4
    a0 = _run(tmp_path, "a0", [("m1", "mug", "0"), ("m2", "mug", "1"), ("m3", "mug", ""), ("m4", "mug", "1"),
                               ("b1", "ball", "0"), ("b2", "ball", "1")])
    b0 = _run(tmp_path, "b0", [("m1", "mug", "1"), ("m2", "mug", "0"), ("m3", "mug", "0"), ("m4", "mug", "0"),
                               ("b1", "ball", "0"), ("b2", "ball", "0")])
    a1 = _run(tmp_path, "a1", [("n1", "mug", "1"), ("n2", "mug", "1"), ("n3", "mug", "0"), ("n4", "ball", "")])
    b1 = _run(tmp_path, "b1", [("n1", "mug", "0"), ("n2", "mug", "0"), ("n3", "mug", "0"), ("n4", "ball", "")])
    res = compare_runs([a0, a1], [b0, b1])
    mug, ball, total = res["categories"]["mug"], res["categories"]["ball"], res["all"]
    # mug: A right on m1, n3; B right on m2, m3, m4, n1, n2, n3
    assert (mug["views"], mug["a_correct"], mug["a_matched"], mug["b_correct"], mug["b_matched"]) == (7, 2, 6, 6, 7)
    assert (mug["only_a"], mug["only_b"]) == (1, 5)
    # exact two-sided McNemar, 1 against 5 discordant: 2 * (C(6,0) + C(6,1)) / 2^6 = 14 / 64
    assert mug["mcnemar_p"] == pytest.approx(14 / 64, rel=1e-12)
    # fold precisions: A 1/3 and 1/3, B 3/4 and 3/3
    assert mug["a_mean_precision"] == pytest.approx(1 / 3)
    assert mug["b_mean_precision"] == pytest.approx((3 / 4 + 1) / 2)
    # ball: fold 1 has no top 1 in either (no category-fold pair); fold 0 A 1/2, B 2/2
    assert (ball["only_a"], ball["only_b"]) == (0, 1)
    assert ball["mcnemar_p"] == pytest.approx(1.0)  # 0 against 1: the smallest split is all there is
    assert (total["only_a"], total["only_b"]) == (1, 6)
    assert total["mcnemar_p"] == pytest.approx(2 * (1 + 7) / 2 ** 7, rel=1e-12)
    # category-fold pairs: mug0 (1/3, 3/4), mug1 (1/3, 1), ball0 (1/2, 1)
    diffs = [3 / 4 - 1 / 3, 1 - 1 / 3, 1 - 1 / 2]
    mean = sum(diffs) / 3
    sd = math.sqrt(sum((d - mean) ** 2 for d in diffs) / 2)
    t = mean / (sd / math.sqrt(3))
    assert total["category_folds"] == 3 and total["b_higher"] == 3 and total["b_lower"] == 0
    assert total["mean_difference"] == pytest.approx(mean)
    # two-sided p of t with 2 degrees of freedom in closed form: 1 - t / sqrt(t^2 + 2)
    assert total["ttest_p"] == pytest.approx(1 - t / math.sqrt(t * t + 2), rel=1e-9)
    assert total["a_mean_precision"] == pytest.approx((1 / 3 + 1 / 2) / 2)


def test_the_record_and_table_of_one_fold_and_mismatched_folds_refused(tmp_path):
    a = _run(tmp_path, "a", [("v1", "mug", "0"), ("v2", "mug", "1")])
    b = _run(tmp_path, "b", [("v1", "mug", "0"), ("v2", "mug", "0")])
    res = json.loads(json.dumps(compare_runs([a], [b])))  # compare.json as written
    assert res["all"]["only_b"] == 1 and res["all"]["only_a"] == 0
    text = compare_markdown(res)
    assert "| mug | 2 | 1 / 2 | 2 / 2 |" in text
    assert "McNemar" in text
    other = _run(tmp_path, "c", [("v1", "mug", "0"), ("v3", "mug", "0")])
    with pytest.raises(UserError, match="different views"):
        compare_runs([a], [other])
    with pytest.raises(UserError, match="same number of runs"):
        compare_runs([a, a], [b])
    with pytest.raises(UserError, match="no evaluate/images.csv"):
        compare_runs([tmp_path / "missing"], [b])
