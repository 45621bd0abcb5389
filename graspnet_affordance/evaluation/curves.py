"""Curves and maps of a run's recorded matches, with no re-matching (seed Figs. 8.17-8.31, 8.60-8.80, 8.82).

* :func:`coverage_precision_curves` - top 1-3 coverage and precision as one threshold for every kept model
  varies (Figs. 8.61-8.70), with the run's own result at each model's t*;
* :func:`kappa_curves` - the same as step II's kappa threshold varies, each model at its own t* (Figs.
  8.71-8.80);
* :func:`by_aspect`, :func:`aspect_maps`, :func:`smoothed_map` - the top 1 by the camera's direction seen from
  the object (Figs. 8.17-8.31);
* :func:`box_sources` - each grasp type's models on views where its box is the view's own region against
  those where it is synthesised (Fig. 8.60);
* :func:`fold_grids`, :func:`fold_mean`, :func:`fold_curves` - the curves over several folds on common
  thresholds, their mean and SD;
* :func:`run_curves`, :func:`versus_curves` - what one run's records give (the record of
  ``threshold_curves.json``).

Inputs are :class:`~graspnet_affordance.evaluation.runs.Views` and
:class:`~graspnet_affordance.evaluation.runs.Matches`; outputs are the JSON records (plain dicts and lists,
NaN where undefined: write them through :func:`~graspnet_affordance.evaluation.runs.json_finite`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from graspnet_affordance.errors import UserError
from graspnet_affordance.evaluation.assessment import CORRECT
from graspnet_affordance.evaluation.measures import detection_measures, threshold_curve
from graspnet_affordance.evaluation.runs import NO_HYPOTHESIS, BankFiltering, EvaluationRecords, Matches, Views
from graspnet_affordance.evaluation.stats import fisher_exact_p

__all__ = ["TOPS", "FoldGrids", "FoldMark", "FoldCurves", "score_grid", "coverage_precision_curves",
           "nearest_point", "kappa_curves", "most_precise", "fold_grids", "fold_mean", "fold_curves",
           "smoothed_map", "aspect_maps", "by_aspect", "box_sources", "run_curves", "versus_curves"]

TOPS = (1, 2, 3)


class FoldGrids(NamedTuple):
    """Common grids of several folds, per category: ``thresholds`` (T,) uniform t's and ``kappas`` (K,) kappa
    thresholds (empty where the runs recorded no kappa)."""

    thresholds: dict[str, np.ndarray]
    kappas: dict[str, np.ndarray]


class FoldMark(NamedTuple):
    """A point drawn over fold-mean curves: mean coverage and precision, their SDs over the folds, a label."""

    coverage: float
    precision: float
    coverage_sd: float
    precision_sd: float
    label: str


class FoldCurves(NamedTuple):
    """Figs. 8.61-8.80 over folds (:func:`fold_curves`).

    Fields:
        uniform: :func:`fold_mean` of the coverage-precision curves; each category's ``top1`` with
            ``uniform_at_same_coverage`` where the folds' t* point and the curve exist.
        marks: per category per N the folds' mean point at each model's t* (:class:`FoldMark`).
        kappa: :func:`fold_mean` of the kappa curves (each top N with ``at_kappa_threshold``), None where not
            every run matched every model or the runs' banks have different kappa thresholds.
        kappa_marks: per category per N the mean point at the banks' kappa threshold.
        kappa_threshold: that threshold (None where not recorded or ``kappa`` is None).
        all_models: whether every run matched every learned model (``evaluate.models=all``).
        kappa_thresholds: the runs' distinct kappa thresholds.
    """

    uniform: dict
    marks: dict
    kappa: dict | None
    kappa_marks: dict
    kappa_threshold: float | None
    all_models: bool
    kappa_thresholds: frozenset


def _labels(top: np.ndarray) -> list[int | None]:
    """A Top N column (V,) as detection_measures' labels (None: no hypothesis)."""
    return [int(v) if v != NO_HYPOTHESIS else None for v in top]


def score_grid(scores: Sequence[float], points: int) -> np.ndarray:
    """Uniform thresholds for a curve: -inf, then the ``points`` quantiles of the finite ``scores`` (just below
    each, so the quantile's match still counts)."""
    scores = np.asarray(scores, float)
    scores = scores[np.isfinite(scores)]
    grid = np.unique(np.quantile(scores, np.linspace(0, 1, points))) - 1e-9 if len(scores) else np.zeros(0)
    return np.r_[-np.inf, grid]  # -inf: every match counts


def nearest_point(curve: dict, coverage: float) -> dict | None:
    """The point of ``curve`` (``threshold``, ``coverage``, ``precision`` (T,)) whose coverage is nearest
    ``coverage`` (the last such, the highest t); None where ``coverage`` is not finite or the curve empty."""
    if not np.isfinite(coverage) or not len(curve["coverage"]):
        return None
    k = int(np.argmin(np.abs(np.asarray(curve["coverage"]) - coverage)[::-1]))
    k = len(curve["coverage"]) - 1 - k
    return {"threshold": float(curve["threshold"][k]), "coverage": float(curve["coverage"][k]),
            "precision": float(curve["precision"][k])}


def coverage_precision_curves(views: Views, matches: Matches, points: int, grids: dict | None = None) -> dict:
    """Per category: top 1-3 as one threshold for every kept model varies, and the run's result at t*.

    The thresholds are ``grids[category]`` where given (several folds on one grid), else :func:`score_grid` of
    the category's kept-model scores. Per category ``{"views", "threshold" (T,), "top1".."top3"}``, each top N
    ``{"coverage", "precision", "tp", "fp"}`` (T,), ``at_t_star`` (the run's own Top N: coverage, precision,
    tp, fp) and ``uniform_at_same_coverage`` (:func:`nearest_point`)."""
    out = {}
    for cat in views.categories():
        rows = views.rows_of(cat)
        # the kept models (a models=all run records the others too: not part of the seed's uniform-t curve)
        sel = np.isin(matches.row, rows) & matches.model_kept
        row, rank, score, verdict = matches.row[sel], matches.rank[sel], matches.left_score[sel], matches.verdict[sel]
        grid = np.asarray(grids[cat], float) if grids and cat in grids else score_grid(score, points)
        out[cat] = {"views": len(rows), "threshold": grid.tolist()}
        in_cat = views.category == cat
        for n in TOPS:
            c = threshold_curve(row, rank, score, verdict, len(rows), grid, top=n)
            own = detection_measures(_labels(views.top[in_cat, n - 1]))
            out[cat][f"top{n}"] = {"coverage": c["coverage"].tolist(), "precision": c["precision"].tolist(),
                                   "tp": c["tp"].tolist(), "fp": c["fp"].tolist(),
                                   "at_t_star": {k: own[k] for k in ("coverage", "precision", "tp", "fp")},
                                   "uniform_at_same_coverage": nearest_point(c, own["coverage"])}
    return out


def kappa_curves(views: Views, matches: Matches, kappa_threshold: float | None, grids: dict | None = None) -> dict:
    """Per category: top 1-3 coverage and precision when the models kept are those with kappa >= k (every model
    at its own t*), for k over the category's models' kappas and ``kappa_threshold`` (or ``grids[category]``).

    Per category ``{"views", "kappa" (K,), "top1".."top3"}``, each ``{"coverage", "precision", "tp", "fp"}``
    (K,). Needs a run that matched every model (matches.csv's ``kappa``)."""
    if matches.kappa is None:
        raise ValueError("kappa_curves: the matches have no kappa column (a run with evaluate.models=all)")
    out = {}
    for cat in views.categories():
        rows = views.rows_of(cat)
        sel = np.isin(matches.row, rows)
        row, rank, verdict, kappa = matches.row[sel], matches.rank[sel], matches.verdict[sel], matches.kappa[sel]
        margin = matches.left_score[sel] - matches.threshold[sel]  # > 0: above the model's t* (NaN t*: never)
        if grids and cat in grids:
            grid = np.asarray(grids[cat], float)
        else:
            kappas = np.unique(kappa[np.isfinite(kappa)])
            grid = np.unique(np.r_[kappas, [kappa_threshold]] if kappa_threshold is not None else kappas)
        res = {"views": len(rows), "kappa": grid.tolist()}
        for n in TOPS:
            pts = [threshold_curve(row, rank, np.where(kappa >= k, margin, -np.inf), verdict, len(rows),
                                   np.zeros(1), top=n) for k in grid]
            res[f"top{n}"] = {key: [float(p[key][0]) for p in pts] for key in ("coverage", "precision", "tp", "fp")}
        out[cat] = res
    return out


def most_precise(curve: dict) -> int:
    """The index of the most precise point of a curve (``precision``, ``tp``, ``fp`` (K,)) among those that
    cover a view (the first such)."""
    covered = np.asarray(curve["tp"]) + np.asarray(curve["fp"]) > 0
    return int(np.nanargmax(np.where(covered, curve["precision"], np.nan)))


def fold_grids(runs: Sequence[EvaluationRecords], points: int) -> FoldGrids:
    """Common grids for several folds' runs, per category: the uniform t's from the quantiles of every fold's
    kept-model scores pooled (:func:`score_grid`), and the kappa thresholds from every fold's models' kappas."""
    scores: dict[str, list[float]] = {}
    kappas: dict[str, set[float]] = {}
    for views, matches in runs:
        for cat in dict.fromkeys(str(c) for c in views.category):
            sel = np.isin(matches.row, views.rows_of(cat))
            scores.setdefault(cat, []).extend(matches.left_score[sel & matches.model_kept].tolist())
            k = matches.kappa[sel] if matches.kappa is not None else np.zeros(0)
            kappas.setdefault(cat, set()).update(k[np.isfinite(k)].tolist())
    return FoldGrids({cat: score_grid(s, points) for cat, s in scores.items()},
                     {cat: np.array(sorted(k)) for cat, k in kappas.items()})


def _fold_top(rs: list[dict], n: int, end_of_grid: int) -> dict:
    """Mean coverage, mean and SD of precision of the folds' top N up to the first grid point where some fold
    covers no view; and the mean and SD of the folds' own t* results where every fold has one."""
    cov = np.array([r[f"top{n}"]["coverage"] for r in rs], float)  # (F, T)
    prec = np.array([r[f"top{n}"]["precision"] for r in rs], float)
    live = (cov > 0).all(0) & np.isfinite(prec).all(0)
    end = int(np.argmin(live)) if not live.all() else end_of_grid
    c = {"coverage": cov[:, :end].mean(0).tolist(), "coverage_sd": cov[:, :end].std(0).tolist(),
         "precision": prec[:, :end].mean(0).tolist(), "precision_sd": prec[:, :end].std(0).tolist(), "points": end}
    own = [r[f"top{n}"].get("at_t_star") for r in rs]
    if all(o is not None for o in own):
        oc = np.array([o["coverage"] for o in own], float)
        op = np.array([o["precision"] for o in own], float)
        covered = np.isfinite(op).any()
        c["at_t_star"] = {"coverage": float(oc.mean()), "coverage_sd": float(oc.std()),
                          "precision": float(np.nanmean(op)) if covered else math.nan,
                          "precision_sd": float(np.nanstd(op)) if covered else math.nan,
                          "folds_covered": int(np.isfinite(op).sum())}
    return c


def fold_mean(results: Sequence[dict], axis: str) -> dict:
    """Mean and SD over folds of per-category curves on one grid (``axis``: the grid's key, ``threshold`` or
    ``kappa``), for the categories of every fold: per top N the mean coverage, and the mean and SD of precision,
    up to the first grid point where some fold covers no view (the seed's curves end there: precision is
    undefined); and the mean and SD of each fold's own result at t* where the curves have it."""
    out = {}
    for cat in sorted(set.intersection(*(set(r) for r in results))):
        rs = [r[cat] for r in results]
        grid = np.asarray(rs[0][axis], float)
        rec = {"folds": len(rs), "views": [r["views"] for r in rs], axis: grid.tolist()}
        for n in TOPS:
            rec[f"top{n}"] = _fold_top(rs, n, len(grid))
        out[cat] = rec
    return out


def _t_star_marks(uniform: dict) -> dict:
    """Per category per N the folds' mean point at each model's t*, where every fold has one."""
    return {cat: {n: FoldMark(c["at_t_star"]["coverage"], c["at_t_star"]["precision"], c["at_t_star"]["coverage_sd"],
                              c["at_t_star"]["precision_sd"], "each model's t*")
                  for n in TOPS if (c := r[f"top{n}"]).get("at_t_star")} for cat, r in uniform.items()}


def _add_uniform_at_same_coverage(uniform: dict) -> None:
    """Each category's top 1: the fold-mean curve's point nearest the folds' mean t* coverage."""
    for r in uniform.values():
        c = r["top1"]
        own = c.get("at_t_star")
        if own is None or not c["points"]:
            continue
        c["uniform_at_same_coverage"] = nearest_point({"coverage": c["coverage"], "precision": c["precision"],
                                                       "threshold": r["threshold"][: c["points"]]}, own["coverage"])


def _kappa_folds(runs: Sequence[EvaluationRecords], grids: dict, kth: float | None) -> tuple[dict, dict]:
    """The kappa curves' fold mean on ``grids`` and the marks at ``kth`` (also each top N's
    ``at_kappa_threshold``)."""
    per_fold = [kappa_curves(v, m, kth, grids) for v, m in runs]
    kappa = fold_mean(per_fold, "kappa")
    marks = {}
    for cat, r in kappa.items():
        if kth is None or kth not in r["kappa"]:
            continue
        i = r["kappa"].index(kth)
        marks[cat] = {}
        for n in TOPS:
            cov = np.array([f[cat][f"top{n}"]["coverage"][i] for f in per_fold], float)
            prec = np.array([f[cat][f"top{n}"]["precision"][i] for f in per_fold], float)
            ok = np.isfinite(prec)
            mark = FoldMark(float(cov.mean()), float(prec[ok].mean()) if ok.any() else math.nan, float(cov.std()),
                            float(prec[ok].std()) if ok.any() else math.nan, f"kappa_th = {kth:g}")
            marks[cat][n] = mark
            r[f"top{n}"]["at_kappa_threshold"] = {"coverage": mark.coverage, "precision": mark.precision,
                                                  "coverage_sd": mark.coverage_sd, "precision_sd": mark.precision_sd}
    return kappa, marks


def fold_curves(runs: Sequence[EvaluationRecords], points: int,
                kappa_thresholds: Sequence[float | None]) -> FoldCurves:
    """Figs. 8.61-8.80 over several folds: each fold's curves on common thresholds (:func:`fold_grids`),
    their mean and SD; the kappa curves too where every run matched every model and the runs' banks have one
    kappa threshold (``kappa_thresholds``, one per run)."""
    grids = fold_grids(runs, points)
    uniform = fold_mean([coverage_precision_curves(v, m, points, grids.thresholds) for v, m in runs], "threshold")
    marks = _t_star_marks(uniform)
    _add_uniform_at_same_coverage(uniform)
    kths = frozenset(kappa_thresholds)
    all_models = all(bool((~m.model_kept).any()) for _, m in runs)
    kappa, kappa_marks, kth = None, {}, None
    if all_models and len(kths) == 1:
        (kth,) = kths
        k_grids = {cat: np.unique(np.r_[g, [kth]]) if kth is not None else g for cat, g in grids.kappas.items()}
        kappa, kappa_marks = _kappa_folds(runs, k_grids, kth)
    return FoldCurves(uniform, marks, kappa, kappa_marks, kth, all_models, kths)


def _direction(elevation_deg: np.ndarray, azimuth_deg: np.ndarray) -> np.ndarray:
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1)


def smoothed_map(elevation_deg: np.ndarray, azimuth_deg: np.ndarray, value: np.ndarray, kernel_deg: float,
                 grid: tuple[int, int] = (36, 72)) -> tuple[np.ndarray, np.ndarray]:
    """A per-view value (V,) smoothed over the sphere of view directions: at each cell of an (elevation,
    azimuth) grid the von Mises-Fisher-weighted mean sum_i w_i y_i / sum_i w_i, w_i = exp(c (cos d_i - 1)),
    c = 1 / kernel^2 (radians), d_i the angle to view i; and the cells' support sum_i w_i (views within about a
    kernel width). Returns (mean, support), each (n_el, n_az); the mean is NaN where the support is under 0.5."""
    n_el, n_az = grid
    el = np.linspace(-90, 90, n_el + 1)[:-1] + 90 / n_el
    az = np.linspace(-180, 180, n_az + 1)[:-1] + 180 / n_az
    cells = _direction(*np.meshgrid(el, az, indexing="ij"))  # (n_el, n_az, 3)
    views = _direction(np.asarray(elevation_deg, float), np.asarray(azimuth_deg, float))  # (V, 3)
    c = 1.0 / np.radians(kernel_deg) ** 2
    w = np.exp(c * (cells @ views.T - 1.0))  # (n_el, n_az, V)
    support = w.sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = (w @ np.asarray(value, float)) / support
    return np.where(support > 0.5, mean, np.nan), support


def _top1(matches: Matches, keep: np.ndarray, value: np.ndarray) -> dict[int, int]:
    """Per view the ``value`` (H,) of its best-ranked hypothesis among those ``keep`` (H,) admits (the first
    such in the file where ranks tie; views without one left out)."""
    idx = np.flatnonzero(keep)
    order = idx[np.lexsort((idx, matches.rank[idx], matches.row[idx]))]
    first = np.r_[True, matches.row[order][1:] != matches.row[order][:-1]] if len(order) else np.zeros(0, bool)
    return {int(matches.row[i]): int(value[i]) for i in order[first]}


def aspect_maps(views: Views, matches: Matches, uniform_t: float | None, kernel_deg: float) -> dict:
    """Per category and grasp type: its views' directions and per view whether its top 1 exists (``covered``),
    has the right location (``location``), is right (``success``; each model's t*), and has the right location
    with one uniform threshold for every kept model (``location_uniform``; ``uniform_t``, default the lowest
    t* of the category's kept models); their ``rates``. Needs matches.csv's ``location``."""
    out = {}
    for cat in views.categories():
        in_cat = (views.category == cat) & np.isfinite(views.elevation_deg)
        sel = np.isin(matches.row, views.row[in_cat])
        t_stars = matches.threshold[sel & matches.model_kept & np.isfinite(matches.threshold)]
        t_u = uniform_t if uniform_t is not None else (float(t_stars.min()) if len(t_stars) else math.inf)
        at_t_star = _top1(matches, sel & matches.kept, matches.location)
        uniform = _top1(matches, sel & matches.model_kept & (matches.left_score > t_u), matches.location)
        types = {}
        for g in sorted({str(x) for x in views.group[in_cat]}):
            gv = np.flatnonzero(in_cat & (views.group == g))
            rows = views.row[gv].tolist()
            rec = {"elevation_deg": views.elevation_deg[gv].tolist(), "azimuth_deg": views.azimuth_deg[gv].tolist(),
                   "covered": (views.top[gv, 0] != NO_HYPOTHESIS).astype(int).tolist(),
                   "location": [int(at_t_star.get(r, -1) == CORRECT) for r in rows],
                   "success": (views.top[gv, 0] == CORRECT).astype(int).tolist(),
                   "location_uniform": [int(uniform.get(r, -1) == CORRECT) for r in rows]}
            rec["rates"] = {k: float(np.mean(rec[k])) for k in ("covered", "location", "success", "location_uniform")}
            types[g] = rec
        out[cat] = {"uniform_t": t_u, "kernel_deg": kernel_deg, "types": types}
    return out


def by_aspect(views: Views, bins: int) -> dict:
    """Per category the views binned by the camera's elevation (``bins`` equal bins over -90..90 degrees;
    views without one left out): views, top-1 coverage and precision at t* per bin, with the ``edges_deg``."""
    edges = np.linspace(-90.0, 90.0, bins + 1)
    out = {"edges_deg": edges.tolist(), "categories": {}}
    for cat in views.categories():
        vs = np.flatnonzero((views.category == cat) & np.isfinite(views.elevation_deg))
        idx = np.clip(np.digitize(views.elevation_deg[vs], edges) - 1, 0, bins - 1)
        cells = []
        for b in range(bins):
            m = detection_measures(_labels(views.top[vs[idx == b], 0]))
            cells.append({"views": m["images"], "coverage": m["coverage"], "precision": m["precision"]})
        out["categories"][cat] = cells
    return out


def _source_counts(views: Views, best: dict, group: str, own: bool) -> tuple[int, int, int]:
    """(views, TP, FP) of ``group``'s models on the views where its box is the view's own (``own``) or
    synthesised."""
    rows = [int(r) for r, types, mine in zip(views.row, views.gt_types, views.gt_own, strict=True)
            if group in types and (group in mine) == own]
    verdicts = [best[(r, group)][1] for r in rows if (r, group) in best]
    tp = sum(1 for x in verdicts if x == CORRECT)
    return len(rows), tp, len(verdicts) - tp


def _rates(n: int, tp: int, fp: int) -> dict:
    return {"views": n, "tp": tp, "fp": fp, "coverage": (tp + fp) / n if n else math.nan,
            "precision": tp / (tp + fp) if tp + fp else math.nan}


def box_sources(views: Views, matches: Matches) -> dict:
    """Fig. 8.60: each grasp type's models (top 1 among their kept hypotheses) on the views where that type's
    ground-truth box is the view's own region (``own``) and where it is synthesised from a neighbour
    (``synthesised``): views, TP, FP, coverage, precision; pooled over the types, with two-sided Fisher exact
    tests of equal coverage (``p_coverage``) and equal precision (``p_precision``). Needs images.csv's
    ``gt_types`` and ``gt_own``."""
    best: dict[tuple[int, str], tuple[int, int]] = {}  # (view, model group) -> (rank, verdict) of its top 1
    for i in np.flatnonzero(matches.kept):
        key, k = (int(matches.row[i]), str(matches.model_group[i])), int(matches.rank[i])
        if key not in best or k < best[key][0]:
            best[key] = (k, int(matches.verdict[i]))
    out: dict = {"types": {}, "pooled": {}}
    total = {src: [0, 0, 0] for src in ("own", "synthesised")}  # views, tp, fp
    for g in sorted({str(x) for x in matches.model_group}):
        rec = {}
        for src in ("own", "synthesised"):
            counts = _source_counts(views, best, g, src == "own")
            rec[src] = _rates(*counts)
            total[src] = [t + x for t, x in zip(total[src], counts, strict=True)]
        out["types"][g] = rec
    for src, (n, tp, fp) in total.items():
        out["pooled"][src] = {"views": n, "tp": tp, "fp": fp, "coverage": (tp + fp) / n if n else math.nan,
                              "precision": tp / (tp + fp) if tp + fp else math.nan}
    o, y = total["own"], total["synthesised"]
    out["pooled"]["p_coverage"] = fisher_exact_p([[o[1] + o[2], o[0] - o[1] - o[2]],
                                                  [y[1] + y[2], y[0] - y[1] - y[2]]]) if o[0] and y[0] else math.nan
    out["pooled"]["p_precision"] = fisher_exact_p([[o[1], o[2]], [y[1], y[2]]]) \
        if o[1] + o[2] and y[1] + y[2] else math.nan
    return out


def run_curves(records: EvaluationRecords, points: int, elevation_bins: int, uniform_t: float | None,
               kernel_deg: float, kappa_threshold: float | None) -> dict:
    """What one run's records give: ``curves`` (:func:`coverage_precision_curves`), ``aspect``
    (:func:`by_aspect`), and where the records allow ``kappa_curves`` (a run that matched every model),
    ``aspect_maps`` (matches with the boxes-alone verdict) and ``box_sources`` (views with their boxes' sources).
    ``kappa_threshold``: step II's, marked on the kappa curves."""
    views, matches = records
    record = {"curves": coverage_precision_curves(views, matches, points), "aspect": by_aspect(views, elevation_bins)}
    recorded = len(matches.row) > 0  # an empty matches.csv tells nothing of its columns
    if recorded and matches.kappa is not None and (~matches.model_kept).any():
        record["kappa_curves"] = kappa_curves(views, matches, kappa_threshold)
    if recorded and matches.location is not None:
        record["aspect_maps"] = aspect_maps(views, matches, uniform_t, kernel_deg)
    if len(views.row) and views.gt_own is not None:
        record["box_sources"] = box_sources(views, matches)
    return record


def versus_curves(run: str, records: EvaluationRecords, filtering: BankFiltering) -> dict:
    """Another run's kappa curves, for Fig. 8.82 (its bank filtered by another measure): ``run``, ``measure``,
    ``threshold`` and ``kappa_curves``; a UserError where the run did not match every model."""
    views, matches = records
    if not len(matches.row) or matches.kappa is None:
        raise UserError(f"error: {run}: matches.csv has no kappa column (rerun with evaluate.models=all)")
    return {"run": run, "measure": filtering.measure, "threshold": filtering.kappa_threshold,
            "kappa_curves": kappa_curves(views, matches, filtering.kappa_threshold)}
