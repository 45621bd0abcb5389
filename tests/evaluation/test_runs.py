"""evaluation.runs: a run's images.csv and matches.csv as typed columns, its bank's filtering along from_run, a
sweep's per-fold metrics, and JSON without NaN."""

import json
import math

import numpy as np
import pytest

from graspnet_affordance.errors import UserError
from graspnet_affordance.evaluation.runs import (
    NO_HYPOTHESIS,
    bank_filtering,
    json_finite,
    load_evaluation,
    matches_from_rows,
    read_fold_metrics,
    read_views,
    views_from_rows,
)


def test_views_parse_empty_cells_and_absent_columns():
    fields = ["row", "sample_id", "category", "group", "top1", "top2", "view_elevation_deg", "gt_types", "gt_own"]
    rows = [{"row": "4", "sample_id": "a", "category": "mug", "group": "mug/top", "top1": "0", "top2": "",
             "view_elevation_deg": "12.5", "gt_types": "mug/top;mug/handle", "gt_own": ""},
            {"row": "7", "sample_id": "b", "category": "ball", "group": "ball/any", "top1": "", "top2": "1",
             "view_elevation_deg": "", "gt_types": "ball/any", "gt_own": "ball/any"}]
    v = views_from_rows(fields, rows)
    assert v.row.tolist() == [4, 7] and v.category.tolist() == ["mug", "ball"]
    # top 3 is no column: no hypothesis, like an empty cell
    assert v.top.tolist() == [[0, NO_HYPOTHESIS, NO_HYPOTHESIS], [NO_HYPOTHESIS, 1, NO_HYPOTHESIS]]
    assert v.elevation_deg[0] == 12.5 and math.isnan(v.elevation_deg[1]) and np.isnan(v.azimuth_deg).all()
    assert v.gt_types == (("mug/top", "mug/handle"), ("ball/any",)) and v.gt_own == (("",), ("ball/any",))
    assert v.top1_group.tolist() == ["", ""]
    assert v.categories() == ["ball", "mug"] and v.rows_of("mug").tolist() == [4]
    assert views_from_rows(["row", "category"], []).top.shape == (0, 3)


def test_matches_parse_verdicts_kept_flags_and_optional_columns():
    fields = ["row", "rank", "model_group", "left_score", "threshold", "kept", "verdict", "kappa"]
    rows = [{"row": "3", "rank": "0", "model_group": "mug/top", "left_score": "0.75", "threshold": "nan",
             "kept": "0", "verdict": "1", "kappa": ""},
            {"row": "3", "rank": "1", "model_group": "mug/top", "left_score": "0.5", "threshold": "0.25",
             "kept": "1", "verdict": "0", "kappa": "0.2"}]
    m = matches_from_rows(fields, rows)
    assert m.row.tolist() == [3, 3] and m.rank.tolist() == [0, 1] and m.verdict.tolist() == [1, 0]
    assert m.kept.tolist() == [False, True] and m.left_score.tolist() == [0.75, 0.5]
    assert math.isnan(m.threshold[0]) and m.threshold[1] == 0.25
    assert m.location is None  # no column
    assert m.model_kept.tolist() == [True, True]  # no column: a models=kept run records kept models alone
    assert math.isnan(m.kappa[0]) and m.kappa[1] == 0.2
    assert matches_from_rows(fields[:-1], rows).kappa is None


def _evaluation(root, settings):
    ev = root / "evaluate"
    ev.mkdir(parents=True)
    (ev / "images.csv").write_text("row,sample_id,category,top1\n0,s0,mug,0\n")
    (ev / "matches.csv").write_text("row,rank,model_group,left_score,threshold,kept,verdict\n0,0,mug/a,0.5,0.25,1,0\n")
    (ev / "metrics.json").write_text(json.dumps({"settings": {"evaluate": settings}}))
    return root


def test_load_evaluation_needs_every_match_and_names_what_is_missing(tmp_path):
    views, matches = load_evaluation(_evaluation(tmp_path / "all", {"matches": "all"}))
    assert views.row.tolist() == [0] and matches.kept.tolist() == [True]
    with pytest.raises(UserError, match="evaluate.matches=kept"):
        load_evaluation(_evaluation(tmp_path / "kept", {"matches": "kept"}))
    (tmp_path / "all" / "evaluate" / "matches.csv").unlink()
    with pytest.raises(UserError, match="matches.csv missing"):
        load_evaluation(tmp_path / "all")
    with pytest.raises(UserError, match="no evaluate/images.csv"):
        read_views(tmp_path / "nowhere")


def test_bank_filtering_follows_from_run(tmp_path):
    first, second = tmp_path / "first", tmp_path / "second"
    (first / "visual_learning").mkdir(parents=True)
    (first / "visual_learning" / "bank.json").write_text(json.dumps({"settings": {"filtering": {
        "kappa_threshold": 0.3, "measure": "ksd"}}}))
    (second / "dataset").mkdir(parents=True)
    (second / "dataset" / "source.json").write_text(json.dumps({"from_run": str(first)}))
    assert bank_filtering(second) == (0.3, "ksd")  # second took its bank from first
    assert bank_filtering(tmp_path / "none") == (None, "kappa")


def test_read_fold_metrics_reads_every_job_with_its_test_object(tmp_path):
    for job, obj in (("1", 4), ("0", None)):
        d = tmp_path / job
        (d / "evaluate").mkdir(parents=True)
        (d / "evaluate" / "metrics.json").write_text(json.dumps({"categories": {"mug": {"top1": {"tp": 1}}}}))
        if obj is not None:
            (d / ".hydra").mkdir()
            (d / ".hydra" / "config.yaml").write_text(f"data:\n  test_object: {obj}\n")
    folds = read_fold_metrics(tmp_path)
    assert [(f.job, f.test_object) for f in folds] == [("0", None), ("1", 4)]  # sorted by path
    assert folds[1].categories == {"mug": {"top1": {"tp": 1}}}


def test_json_finite_replaces_nan_and_infinities_at_any_depth():
    assert json_finite({"a": [1.0, float("nan"), {"b": -math.inf}], "c": 2, "d": "x"}) == \
        {"a": [1.0, None, {"b": None}], "c": 2, "d": "x"}
