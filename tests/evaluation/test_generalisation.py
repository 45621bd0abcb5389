"""evaluation.generalisation: the view-category x model-category matrix and the two precisions (what
experiments/generalisation.py writes), from hand-made per-view records."""

import csv
import json
import math
from pathlib import Path

import pytest

from graspnet_affordance.errors import UserError
from graspnet_affordance.evaluation.figures import generalisation_figure
from graspnet_affordance.evaluation.generalisation import (
    category_matrix,
    generalisation_markdown,
    require_match_all,
    top1_precision,
)
from graspnet_affordance.evaluation.runs import read_views, views_from_rows

FIELDS = ["row", "sample_id", "category", "group", "hypotheses", "top1_group", "top1"]


def _run(root: Path, match: str, views: list[tuple[str, str, str]]) -> Path:
    """views: (category, top-1 model's group or "", top1 verdict "0"/"1"/"")."""
    (root / "evaluate").mkdir(parents=True)
    with open(root / "evaluate" / "images.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, FIELDS)
        w.writeheader()
        for k, (cat, top, verdict) in enumerate(views):
            w.writerow({"row": k, "sample_id": f"s{k}", "category": cat, "group": f"{cat}/a", "hypotheses": 1,
                        "top1_group": top, "top1": verdict})
    (root / "evaluate" / "metrics.json").write_text(json.dumps({"settings": {"evaluate": {"match": match}}}))
    return root


def test_matrix_counts_each_view_under_its_top_model_and_precision_counts_matched_views(tmp_path):
    views = [("mug", "mug/handle", "0"), ("mug", "jug/handle", "0"), ("mug", "jug/handle", "1"),
             ("mug", "", ""), ("jug", "mug/top", "1"), ("jug", "jug/handle", "0"), ("glass", "mug/top", "1")]
    run_all = _run(tmp_path / "all", "all", views)
    run_within = _run(tmp_path / "within", "within", [("mug", "mug/top", "1"), ("jug", "jug/handle", "0")])
    require_match_all(run_all)
    matrix = category_matrix(read_views(run_all))
    against_all, within = top1_precision(read_views(run_all)), top1_precision(read_views(run_within))
    rec = json.loads(json.dumps({"matrix": matrix.record(), "top1_precision_against_all": against_all,
                                 "top1_precision_within": within}))  # generalisation.json as written
    m = rec["matrix"]
    assert m["view_categories"] == ["glass", "jug", "mug"] and m["model_categories"] == ["glass", "jug", "mug"]
    assert m["views"] == [[0, 0, 1], [0, 1, 1], [0, 2, 1]]
    assert m["correct"] == [[0, 0, 0], [0, 1, 0], [0, 1, 1]]
    assert rec["top1_precision_against_all"] == pytest.approx({"glass": 0.0, "jug": 0.5, "mug": 2 / 3})
    assert rec["top1_precision_within"]["mug"] == 0.0 and rec["top1_precision_within"]["jug"] == 1.0
    generalisation_figure(matrix, tmp_path / "out" / "generalisation.png")
    assert (tmp_path / "out" / "generalisation.png").stat().st_size > 0
    assert "| mug | 0.67 | 0.00 |" in generalisation_markdown(matrix, against_all, within)


def test_a_run_evaluated_within_the_class_is_refused_as_the_against_all_run(tmp_path):
    run = _run(tmp_path / "w", "within", [("mug", "mug/top", "0")])
    with pytest.raises(UserError, match="not all"):
        require_match_all(run)
    assert math.isnan(top1_precision(views_from_rows(["category", "top1"], [{"row": "0", "category": "mug",
                                                                              "top1": ""}]))["mug"])
