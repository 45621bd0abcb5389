"""evaluation.variants: Table 7.1 (experiments/detector_variants.py's), pooled and per-fold figures from the runs'
evaluation records."""

import json
import math
from pathlib import Path

import pytest

from graspnet_affordance.evaluation.figures import variants_figure
from graspnet_affordance.evaluation.variants import variant_table, variants_markdown


def _run(root: Path, variant: str, fold: int, cats: dict, seconds: float) -> None:
    d = root / variant / str(fold) / "evaluate"
    d.mkdir(parents=True)
    metrics = {"categories": {c: {"top1": {"tp": tp, "fp": fp, "images": n,
                                           "precision": tp / (tp + fp) if tp + fp else float("nan")}}
                              for c, (tp, fp, n) in cats.items()}, "seconds_per_view": seconds}
    (d / "metrics.json").write_text(json.dumps(metrics))
    (d / "done.json").write_text("{}")


def test_the_table_pools_views_and_averages_precision_over_the_folds_with_a_match(tmp_path):
    _run(tmp_path, "hough_independent", 0, {"mug": (2, 2, 10), "ball": (0, 0, 5)}, 0.5)
    _run(tmp_path, "hough_independent", 1, {"mug": (1, 3, 8), "ball": (3, 1, 6)}, 0.7)
    _run(tmp_path, "window_joint", 0, {"mug": (4, 0, 10), "ball": (1, 1, 5)}, 1.5)
    (tmp_path / "window_joint" / "1").mkdir()  # an unfinished fold is left out
    table = variant_table(tmp_path, [0, 1])
    assert set(table) == {"hough_independent", "window_joint"}
    h = table["hough_independent"]
    assert (h["views"], h["top1_correct"], h["folds"]) == (29, 6, [0, 1])
    assert h["share_correct_top1"] == pytest.approx(6 / 29)
    assert h["precision_top1"]["mug"]["mean"] == pytest.approx((0.5 + 0.25) / 2)
    assert h["precision_top1"]["mug"]["std"] == pytest.approx(0.125)
    # the ball had no match in fold 0: its precision is fold 1's alone
    assert h["precision_top1"]["ball"] == {"mean": 0.75, "std": 0.0, "folds": 1}
    assert h["seconds_per_stereo_pair"] == pytest.approx(0.6)
    w = table["window_joint"]
    assert w["folds"] == [0] and math.isclose(w["share_correct_top1"], 5 / 15)
    md = variants_markdown(table)
    assert "| hough, independent | 2 | 29 | 6 (0.207) | 0.60 |" in md and "| window, joint | 1 |" in md
    variants_figure(table, tmp_path / "t.png")
    assert (tmp_path / "t.png").stat().st_size > 0
