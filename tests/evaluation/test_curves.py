"""evaluation.curves: coverage against precision under one threshold, the kappa curves, the top 1 by aspect and
the box sources, over one run and over folds, from hand-made evaluation records (what
experiments/threshold_curves.py writes)."""

import csv
import json
from pathlib import Path

import pytest

from graspnet_affordance.errors import UserError
from graspnet_affordance.evaluation import figures
from graspnet_affordance.evaluation.curves import fold_curves, kappa_curves, run_curves, smoothed_map, versus_curves
from graspnet_affordance.evaluation.measures import detection_measures
from graspnet_affordance.evaluation.runs import bank_filtering, json_finite, load_evaluation

VIEW_FIELDS = ["row", "sample_id", "category", "group", "hypotheses", "top1", "top2", "top3", "view_elevation_deg"]
MATCH_FIELDS = ["row", "rank", "model", "model_group", "left_score", "right_score", "score", "threshold", "kept",
                "verdict"]


def _as_written(record: dict) -> dict:
    """A record as its JSON artefact reads back (NaN and infinities as None)."""
    return json.loads(json.dumps(json_finite(record)))


def _one_run(run: Path, points: int = 60, elevation_bins: int = 6, uniform_t=None, kernel_deg: float = 20.0) -> dict:
    """threshold_curves.json's numbers of one run, as the script computes them (its defaults)."""
    return _as_written(run_curves(load_evaluation(run), points, elevation_bins, uniform_t, kernel_deg,
                                  bank_filtering(run).kappa_threshold))


def _write(path: Path, fields, rows):
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fields)
        w.writeheader()
        w.writerows(rows)


def _run(root: Path, matches_mode="all") -> Path:
    """Mug: view 0 (elevation 10) ranks a wrong match (0.9, t* 0.5) over a right one (0.4, t* 0.6); view 1
    (elevation 50) one right match (0.7, t* 0.8, below its t*); view 2 (elevation -30) no match. Ball: view 3,
    one right match above its t*."""
    ev = root / "evaluate"
    ev.mkdir(parents=True)
    views = [(0, "mug", "1", 10.0), (1, "mug", "", 50.0), (2, "mug", "", -30.0), (3, "ball", "0", 5.0)]
    _write(ev / "images.csv", VIEW_FIELDS, [{"row": r, "sample_id": f"s{r}", "category": c, "group": f"{c}/a",
                                             "hypotheses": int(t != ""), "top1": t, "top2": t, "top3": t,
                                             "view_elevation_deg": e} for r, c, t, e in views])
    m = [(0, 0, 0.9, 0.5, 1, 1), (0, 1, 0.4, 0.6, 0, 0), (1, 0, 0.7, 0.8, 0, 0), (3, 0, 0.3, 0.1, 1, 0)]
    _write(ev / "matches.csv", MATCH_FIELDS, [{"row": r, "rank": k, "model": k, "model_group": "x/a", "left_score": s,
                                               "right_score": s, "score": s, "threshold": t, "kept": kp, "verdict": v}
                                              for r, k, s, t, kp, v in m])
    (ev / "metrics.json").write_text(json.dumps({"settings": {"evaluate": {"matches": matches_mode}}}))
    return root


def test_curves_and_aspect_bins_from_hand_made_records(tmp_path):
    run = _run(tmp_path / "run")
    res = _one_run(run, points=5, elevation_bins=3)
    mug = res["curves"]["mug"]
    points = list(zip(mug["threshold"], mug["top1"]["tp"], mug["top1"]["fp"], strict=True))

    def at(t):  # (tp, fp) at the grid threshold nearest t (None: -inf)
        return next((tp, fp) for th, tp, fp in points if th is None) if t is None else \
            min(((abs(th - t), (tp, fp)) for th, tp, fp in points if th is not None))[1]

    assert at(None) == (1, 1)  # -inf: view 0's top 1 is the wrong 0.9 match, view 1's the right 0.7
    # just below 0.4 and 0.7 the same (view 0 still ranks 0.9 first); just below 0.9: view 0 alone
    assert at(0.4) == (1, 1) and at(0.7) == (1, 1) and at(0.9) == (0, 1)
    # the grid: the five quantiles of the scores 0.9, 0.4, 0.7 (0.4, 0.55, 0.7, 0.8, 0.9), each less 1e-9
    assert [round(th, 6) for th, _, _ in points[1:]] == [0.4, 0.55, 0.7, 0.8, 0.9]
    assert at(0.55) == (1, 1) and at(0.8) == (0, 1)
    assert mug["top1"]["coverage"][0] == pytest.approx(2 / 3) and mug["top1"]["precision"][0] == pytest.approx(0.5)
    assert mug["top1"]["at_t_star"] == {"coverage": pytest.approx(1 / 3), "precision": 0.0, "tp": 0, "fp": 1}
    # t*'s coverage 1/3 is reached by a uniform t only just below 0.9 (view 0's wrong match alone): precision 0
    assert mug["top1"]["uniform_at_same_coverage"]["coverage"] == pytest.approx(1 / 3)
    assert mug["top1"]["uniform_at_same_coverage"]["precision"] == 0.0
    assert mug["top2"]["tp"][0] == 2 and mug["top2"]["fp"][0] == 0  # -inf: view 0's second match is right
    assert res["curves"]["ball"]["top1"]["at_t_star"]["precision"] == 1.0
    # elevation bins [-90, -30), [-30, 30), [30, 90]: view 2 (-30) and view 0 (10) share the middle bin
    cells = res["aspect"]["categories"]["mug"]
    assert [c["views"] for c in cells] == [0, 2, 1]
    assert cells[1]["coverage"] == 0.5 and cells[1]["precision"] == 0.0 and cells[2]["coverage"] == 0.0
    figures.coverage_precision_figure(res["curves"], tmp_path / "out" / "coverage_precision.png")
    figures.aspect_figure(res["aspect"], tmp_path / "out" / "aspect.png")
    assert (tmp_path / "out" / "coverage_precision.png").stat().st_size > 0
    assert (tmp_path / "out" / "aspect.png").stat().st_size > 0


def test_a_run_that_recorded_only_the_kept_matches_is_refused(tmp_path):
    run = _run(tmp_path / "run", matches_mode="kept")
    with pytest.raises(UserError, match="evaluate.matches=all"):
        load_evaluation(run)


def _models_run(root: Path) -> Path:
    """Recorded with evaluate.models=all: mug view 0 ranks a right match of an unkept model (kappa 0.05, score 0.9
    above its t* 0.5) over a wrong match of a kept one (kappa 0.3, 0.8 > 0.6) and a right kept one (kappa 0.2,
    0.45 below its t* 0.5); view 1 another kept model's match (kappa 0.2, 0.7 > 0.4) whose boxes are right but
    orientation wrong (verdict 1, location 0); view 2 nothing. Step II's kappa threshold: 0.1."""
    ev = root / "evaluate"
    ev.mkdir(parents=True)
    # top 1 at t*, elevation, azimuth, grasp types with a box, those whose box is the view's own region
    views = [(0, "1", 10.0, 0.0, "mug/handle", "mug/handle"), (1, "1", 50.0, 90.0, "mug/handle;mug/top", "mug/top"),
             (2, "", -30.0, 180.0, "mug/handle", "")]
    _write(ev / "images.csv", VIEW_FIELDS + ["view_azimuth_deg", "gt_types", "gt_own"],
           [{"row": r, "sample_id": f"s{r}", "category": "mug", "group": "mug/handle", "hypotheses": int(t != ""),
             "top1": t, "top2": t, "top3": t, "view_elevation_deg": e, "view_azimuth_deg": a, "gt_types": g,
             "gt_own": o} for r, t, e, a, g, o in views])
    m = [  # row, rank, model, score, t*, kept, verdict, location, model_kept, kappa
        (0, 0, 5, 0.9, 0.5, 0, 0, 0, 0, 0.05), (0, 1, 1, 0.8, 0.6, 1, 1, 1, 1, 0.3),
        (0, 2, 2, 0.45, 0.5, 0, 0, 0, 1, 0.2), (1, 0, 3, 0.7, 0.4, 1, 1, 0, 1, 0.2)]
    fields = MATCH_FIELDS + ["location", "model_kept", "kappa"]
    _write(ev / "matches.csv", fields, [dict(zip(fields, (r, k, mo, "mug/handle", s, s, s, t, kp, v, loc, mk, ka),
                                                 strict=True)) for r, k, mo, s, t, kp, v, loc, mk, ka in m])
    (ev / "metrics.json").write_text(json.dumps({"settings": {"evaluate": {"matches": "all", "models": "all"}}}))
    (root / "visual_learning").mkdir()
    (root / "visual_learning" / "bank.json").write_text(json.dumps({"settings": {"filtering": {"kappa_threshold":
                                                                                               0.1}}}))
    return root


def test_kappa_curves_and_aspect_maps_from_hand_made_records(tmp_path):
    run = _models_run(tmp_path / "run")
    res = _one_run(run, points=5)
    k = res["kappa_curves"]["mug"]
    assert k["kappa"] == [0.05, 0.1, 0.2, 0.3]  # the models' kappas and the run's threshold
    top1 = list(zip(k["top1"]["tp"], k["top1"]["fp"], strict=True))
    # kappa_th 0.05: the unkept model's right 0.9 leads view 0; view 1's right-boxed, wrong-hand match is wrong
    # 0.1 and 0.2 (the run's own models): view 0's wrong 0.8, view 1's wrong 0.7; 0.3: view 0's wrong 0.8 alone
    assert top1 == [(1, 1), (0, 2), (0, 2), (0, 1)]
    assert k["top1"]["coverage"] == pytest.approx([2 / 3, 2 / 3, 2 / 3, 1 / 3])
    # top 2 at 0.05: view 0 holds the right 0.9; below t* (0.45 < 0.5) the right kept match never counts
    assert (k["top2"]["tp"][0], k["top2"]["fp"][0]) == (1, 1) and (k["top2"]["tp"][1], k["top2"]["fp"][1]) == (0, 2)
    # the run's own point (kappa_th 0.1) is its images.csv: two views covered, none right
    own = detection_measures([1, 1, None])
    assert (own["tp"], own["fp"]) == top1[1]
    maps = res["aspect_maps"]["mug"]
    # uniform t: the lowest t* of the kept models (0.4); kept models above it: view 0's 0.8 (wrong boxes) and
    # 0.45 (right boxes, ranked second), view 1's 0.7 (right boxes)
    assert maps["uniform_t"] == 0.4
    h = maps["types"]["mug/handle"]
    assert h["covered"] == [1, 1, 0] and h["success"] == [0, 0, 0]
    assert h["location"] == [0, 1, 0] and h["location_uniform"] == [0, 1, 0]
    assert h["rates"]["location"] == pytest.approx(1 / 3)
    h2 = _one_run(run, uniform_t=0.85)["aspect_maps"]["mug"]["types"]  # above every kept score
    assert h2["mug/handle"]["location_uniform"] == [0, 0, 0]
    # Fig. 8.60: the handle models' top 1 (kept hypotheses) on view 0 (its own handle box: the wrong 0.8) against
    # views 1 and 2 (handle boxes synthesised: view 1's wrong 0.7; view 2 no match)
    box = res["box_sources"]["types"]["mug/handle"]
    assert box["own"] == {"views": 1, "tp": 0, "fp": 1, "coverage": 1.0, "precision": 0.0}
    assert box["synthesised"] == {"views": 2, "tp": 0, "fp": 1, "coverage": 0.5, "precision": 0.0}
    from scipy.stats import fisher_exact

    assert res["box_sources"]["pooled"]["p_coverage"] == pytest.approx(fisher_exact([[1, 0], [1, 1]])[1])
    figures.box_sources_figure(res["box_sources"], tmp_path / "out" / "box_sources.png")
    figures.kappa_curves_figure(res["kappa_curves"], 0.1, tmp_path / "out" / "kappa_curves.png")
    figures.aspect_map_figures(res["aspect_maps"], tmp_path / "out" / "aspect_maps")
    assert (tmp_path / "out" / "box_sources.png").stat().st_size > 0
    assert (tmp_path / "out" / "kappa_curves.png").stat().st_size > 0
    assert (tmp_path / "out" / "aspect_maps" / "mug.png").stat().st_size > 0


def test_the_smoothed_map_is_the_kernel_mean_and_undefined_far_from_every_view():
    import numpy as np

    # two views on the equator, 90 degrees apart, values 1 and 0; a 20-degree kernel
    mean, support = smoothed_map(np.array([0.0, 0.0]), np.array([0.0, 90.0]), np.array([1.0, 0.0]), 20.0,
                                     grid=(18, 36))
    el = np.linspace(-90, 90, 19)[:-1] + 5
    az = np.linspace(-180, 180, 37)[:-1] + 5
    i, j = np.argmin(np.abs(el - 5)), np.argmin(np.abs(az - 5))  # the cell at (5, 5): next to the first view
    d = [np.arccos(np.cos(np.radians(5)) * np.cos(np.radians(5 - a))) for a in (0.0, 90.0)]  # great-circle angles
    w = np.exp((np.cos(d) - 1) / np.radians(20) ** 2)
    assert mean[i, j] == pytest.approx(w[0] / w.sum(), rel=1e-9)
    assert support[i, j] == pytest.approx(w.sum(), rel=1e-9)
    assert np.isnan(mean[np.argmin(np.abs(el - 85)), 0])  # the pole, far from both views


def test_two_runs_filtered_by_two_measures_are_drawn_against_each_other(tmp_path):
    kappa = _models_run(tmp_path / "kappa")
    ksd = _models_run(tmp_path / "ksd")
    (ksd / "visual_learning" / "bank.json").write_text(json.dumps({"settings": {"filtering": {
        "kappa_threshold": 0.2, "measure": "ksd"}}}))
    res = _one_run(kappa)
    versus = _as_written(versus_curves(str(ksd), load_evaluation(ksd), bank_filtering(ksd)))
    alone = json_finite(kappa_curves(*load_evaluation(ksd), 0.2))
    assert versus["measure"] == "ksd" and versus["threshold"] == 0.2 and versus["run"] == str(ksd)
    assert versus["kappa_curves"] == alone
    assert bank_filtering(kappa).measure == "kappa"  # the bank records no measure: kappa
    runs = {"kappa": figures.MeasureCurves(res["kappa_curves"], 0.1),
            "ksd": figures.MeasureCurves(versus["kappa_curves"], versus["threshold"])}
    figures.measures_figure(runs, tmp_path / "out" / "kappa_vs_ksd.png")
    assert (tmp_path / "out" / "kappa_vs_ksd.png").stat().st_size > 0


def _second_fold(root: Path) -> Path:
    """Another fold's mug: view 10 one right match (0.6, t* 0.5, kept), view 11 one wrong (0.5, t* 0.6, not)."""
    ev = root / "evaluate"
    ev.mkdir(parents=True)
    _write(ev / "images.csv", VIEW_FIELDS, [{"row": r, "sample_id": f"s{r}", "category": "mug", "group": "mug/a",
                                             "hypotheses": 1, "top1": t, "top2": t, "top3": t,
                                             "view_elevation_deg": 0.0} for r, t in ((10, "0"), (11, ""))])
    _write(ev / "matches.csv", MATCH_FIELDS, [{"row": r, "rank": 0, "model": 0, "model_group": "mug/a",
                                               "left_score": s, "right_score": s, "score": s, "threshold": t,
                                               "kept": kp, "verdict": v}
                                              for r, s, t, kp, v in ((10, 0.6, 0.5, 1, 0), (11, 0.5, 0.6, 0, 1))])
    (ev / "metrics.json").write_text(json.dumps({"settings": {"evaluate": {"matches": "all"}}}))
    return root


def test_curves_over_folds_are_the_mean_and_sd_on_common_thresholds(tmp_path):
    """--folds: one grid from both folds' scores pooled (0.4, 0.5, 0.6, 0.7, 0.9 for five points), each fold's
    top 1 on it, their mean and SD up to where a fold covers nothing (fold 2 above 0.7); the t* points are the
    folds' means; a category not in every fold (the ball) is left out."""
    a, b = _run(tmp_path / "a"), _second_fold(tmp_path / "b")
    folds = fold_curves([load_evaluation(a), load_evaluation(b)], 5, [None, None])
    res = _as_written({"curves": folds.uniform})
    assert set(res["curves"]) == {"mug"}
    mug = res["curves"]["mug"]
    assert mug["threshold"][0] is None  # -inf
    assert [round(t, 6) for t in mug["threshold"][1:]] == [0.4, 0.5, 0.6, 0.7, 0.9]
    c = mug["top1"]
    # fold 1 (3 views): coverage 2/3, precision 1/2 up to 0.7, then 1/3 and 0; fold 2 (2 views): coverage 1,
    # precision 1/2 up to 0.5, then 1/2 and 1 at 0.6, then nothing covered (the curve ends)
    assert c["points"] == 4
    assert c["coverage"] == pytest.approx([5 / 6, 5 / 6, 5 / 6, 7 / 12])
    assert c["precision"] == pytest.approx([0.5, 0.5, 0.5, 0.75])
    assert c["precision_sd"] == pytest.approx([0, 0, 0, 0.25])
    assert c["coverage_sd"] == pytest.approx([1 / 6, 1 / 6, 1 / 6, 1 / 12])
    own = c["at_t_star"]  # fold 1: view 0's wrong match (1 of 3 views); fold 2: view 10's right one (1 of 2)
    assert own["coverage"] == pytest.approx(5 / 12) and own["precision"] == pytest.approx(0.5)
    assert own["precision_sd"] == pytest.approx(0.5)
    assert folds.kappa is None and not folds.all_models  # models=kept runs: no kappa curves
    figures.fold_curves_figure(folds.uniform, folds.marks, "folds", tmp_path / "out" / "coverage_precision_folds.png")
    assert (tmp_path / "out" / "coverage_precision_folds.png").stat().st_size > 0


def test_kappa_curves_over_two_identical_folds_are_the_single_runs_with_no_spread(tmp_path):
    a, b = _models_run(tmp_path / "a"), _models_run(tmp_path / "b")
    one = _one_run(a, points=5)["kappa_curves"]["mug"]
    folds = fold_curves([load_evaluation(a), load_evaluation(b)], 5,
                        [bank_filtering(a).kappa_threshold, bank_filtering(b).kappa_threshold])
    k = _as_written(folds.kappa)["mug"]
    assert k["kappa"] == one["kappa"] == [0.05, 0.1, 0.2, 0.3] and folds.kappa_threshold == 0.1
    for n in (1, 2, 3):
        assert k[f"top{n}"]["coverage"] == pytest.approx(one[f"top{n}"]["coverage"])
        assert k[f"top{n}"]["precision"] == pytest.approx(one[f"top{n}"]["precision"])
        assert k[f"top{n}"]["precision_sd"] == pytest.approx([0, 0, 0, 0])
    mark = k["top1"]["at_kappa_threshold"]
    assert mark["coverage"] == pytest.approx(one["top1"]["coverage"][1]) and mark["precision_sd"] == 0
    figures.fold_curves_figure(folds.kappa, folds.kappa_marks, "folds", tmp_path / "two" / "kappa_curves_folds.png")
    assert (tmp_path / "two" / "kappa_curves_folds.png").stat().st_size > 0
