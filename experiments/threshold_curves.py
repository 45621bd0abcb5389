"""Rate of coverage against precision of top 1, 2 and 3 as one threshold for every model varies (seed Figs.
8.61-8.70), and the top 1 by aspect (Figs. 8.17-8.31), from one evaluation run's records, with no re-matching.

Reads ``<run>/evaluate/matches.csv`` (every hypothesis of every test view, with its scores, its model's t* and
Algorithm 9's verdict) and ``images.csv`` (the views, with the camera's elevation and azimuth seen from the
object). The run must have recorded the matches below t* too (``evaluate.matches=all``), else the curve
would stop at each model's t*:

    graspnet-affordance task=evaluate from_run=RUN evaluate.matches=all hydra.run.dir=RUN_ALL
    python experiments/threshold_curves.py RUN_ALL --out outputs/threshold_curves

Per category, the curve's thresholds are the quantiles of its views' left scores (``--points``), and each
panel marks the run's own result (each model's t*, the seed's evaluation) beside the curve. Aspect: the
views binned by elevation (``--elevation-bins``), top-1 coverage and precision per bin at each model's t*.
Writes ``coverage_precision.png``, ``aspect.png`` and ``threshold_curves.json`` into ``--out``.

Runs recorded with ``evaluate.models=all`` (every learned model matched; matches.csv has each model's kappa)
also give the curves as step II's kappa threshold varies, each model at its own t* (Figs. 8.71-8.80,
``kappa_curves.png``). Runs whose matches.csv has the boxes-alone verdict (``location``) also give the aspect
maps of Figs. 8.17-8.21 (``aspect_maps/<category>.png``): per grasp type, over the camera's azimuth and
elevation seen from the object, the rate of coverage, the probability of a correct grasp location and of
success (top 1, each model's t*), and of a correct location with one uniform threshold for every kept model
(``--uniform-t``; default per category the lowest t* of its kept models), each smoothed over the views
with a von Mises-Fisher kernel (``--kernel-deg``). Runs whose images.csv has the views' ground-truth box
sources (``gt_types``, ``gt_own``) also give Fig. 8.60 (``box_sources.png``): each grasp type's models on the
views where its box is the view's own region against those where it is synthesised from a neighbour.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path

import numpy as np

from graspnet_affordance.evaluation.measures import detection_measures, threshold_curve
from graspnet_affordance.io import atomic_write_json
from graspnet_affordance.plots import save

TOPS = (1, 2, 3)
COLOURS = {1: "tab:red", 2: "tab:green", 3: "tab:blue"}  # the seed's Figs. 8.61-8.70


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def load(run: Path) -> tuple[list[dict], list[dict]]:
    """(views, matches) of a finished evaluation; a one-line SystemExit where the run lacks what is needed."""
    ev = run / "evaluate"
    for name in ("images.csv", "matches.csv", "metrics.json"):
        if not (ev / name).is_file():
            raise SystemExit(f"error: {ev / name} missing: run task=evaluate first (with evaluate.matches=all)")
    settings = json.loads((ev / "metrics.json").read_text()).get("settings", {}).get("evaluate", {})
    if settings.get("matches") != "all":
        raise SystemExit(f"error: {ev} recorded only the matches above each model's t* (evaluate.matches="
                         f"{settings.get('matches')}); rerun the evaluation with evaluate.matches=all")
    return read_csv(ev / "images.csv"), read_csv(ev / "matches.csv")


def _kept_model(m: dict) -> bool:
    """Whether a match's model passed both filters (a models=kept run records only those)."""
    return m.get("model_kept", "1") == "1"


def _kept_scores(matches: list[dict], rows: set[int]) -> list[float]:
    """The kept models' left scores on the views ``rows``."""
    return [float(m["left_score"]) for m in matches if int(m["row"]) in rows and _kept_model(m)]


def score_grid(scores: list[float], points: int) -> np.ndarray:
    """Uniform thresholds for a curve: -inf, then the ``points`` quantiles of the finite ``scores`` (just below
    each, so the quantile's match still counts)."""
    scores = np.asarray(scores, float)
    scores = scores[np.isfinite(scores)]
    grid = np.unique(np.quantile(scores, np.linspace(0, 1, points))) - 1e-9 if len(scores) else np.zeros(0)
    return np.r_[-np.inf, grid]  # -inf: every match counts


def curves(views: list[dict], matches: list[dict], points: int, grids: dict | None = None) -> dict:
    """Per category: the uniform-threshold curve of the kept models and the run's result at each model's t*;
    the thresholds are ``grids[category]`` where given (several folds on one grid), else :func:`score_grid`."""
    out = {}
    for cat in sorted({v["category"] for v in views}):
        rows = {int(v["row"]) for v in views if v["category"] == cat}
        # the kept models (a models=all run records the others too: not part of the seed's uniform-t curve)
        mine = [m for m in matches if int(m["row"]) in rows and _kept_model(m)]
        arr = {k: np.array([float(m[k]) for m in mine]) for k in ("row", "rank", "left_score", "threshold",
                                                                  "verdict")}
        grid = np.asarray(grids[cat], float) if grids and cat in grids else score_grid(arr["left_score"], points)
        out[cat] = {"views": len(rows), "threshold": grid.tolist()}
        for n in TOPS:
            c = threshold_curve(arr["row"].astype(int), arr["rank"].astype(int), arr["left_score"],
                                arr["verdict"].astype(int), len(rows), grid, top=n)
            own = detection_measures([int(v[f"top{n}"]) if v[f"top{n}"] != "" else None for v in views
                                      if v["category"] == cat])
            out[cat][f"top{n}"] = {"coverage": c["coverage"].tolist(), "precision": c["precision"].tolist(),
                                   "tp": c["tp"].tolist(), "fp": c["fp"].tolist(),
                                   "at_t_star": {k: own[k] for k in ("coverage", "precision", "tp", "fp")},
                                   "uniform_at_same_coverage": _nearest(c, own["coverage"])}
    return out


def _nearest(curve: dict, coverage: float) -> dict | None:
    """The uniform-threshold point whose coverage is nearest ``coverage`` (the first such, the highest t)."""
    if not np.isfinite(coverage) or not len(curve["coverage"]):
        return None
    k = int(np.argmin(np.abs(np.asarray(curve["coverage"]) - coverage)[::-1]))
    k = len(curve["coverage"]) - 1 - k
    return {"threshold": float(curve["threshold"][k]), "coverage": float(curve["coverage"][k]),
            "precision": float(curve["precision"][k])}


def _arrays(mine: list[dict], keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    return {k: np.array([float(m[k]) for m in mine], float) for k in keys}


def kappa_curves(views: list[dict], matches: list[dict], kappa_threshold: float | None,
                 grids: dict | None = None) -> dict:
    """Per category: top 1-3 coverage and precision when the models kept are those with kappa >= k (every model
    at its own t*), for k over the category's models' kappas (or ``grids[category]``); and the point at the
    run's own threshold."""
    out = {}
    for cat in sorted({v["category"] for v in views}):
        rows = {int(v["row"]) for v in views if v["category"] == cat}
        mine = [m for m in matches if int(m["row"]) in rows]
        a = _arrays(mine, ("row", "rank", "left_score", "threshold", "verdict", "kappa"))
        margin = a["left_score"] - a["threshold"]  # > 0: above the model's t* (NaN t*: never)
        if grids and cat in grids:
            grid = np.asarray(grids[cat], float)
        else:
            kappas = np.unique(a["kappa"][np.isfinite(a["kappa"])])
            grid = np.unique(np.r_[kappas, [kappa_threshold]] if kappa_threshold is not None else kappas)
        res = {"views": len(rows), "kappa": grid.tolist()}
        for n in TOPS:
            pts = [threshold_curve(a["row"].astype(int), a["rank"].astype(int),
                                   np.where(a["kappa"] >= k, margin, -np.inf), a["verdict"].astype(int), len(rows),
                                   np.zeros(1), top=n) for k in grid]
            res[f"top{n}"] = {key: [float(p[key][0]) for p in pts] for key in ("coverage", "precision", "tp", "fp")}
        out[cat] = res
    return out


def _category_rows(views: list[dict]) -> dict[str, set[int]]:
    out: dict[str, set[int]] = {}
    for v in views:
        out.setdefault(v["category"], set()).add(int(v["row"]))
    return out


def fold_grids(runs: list[tuple[list[dict], list[dict]]], points: int) -> tuple[dict, dict]:
    """Common thresholds for several folds' runs ((views, matches) each), per category: the uniform t's from
    the quantiles of every fold's kept-model scores pooled (:func:`score_grid`), and the kappa thresholds
    from every fold's models' kappas (empty where a run has no kappa column)."""
    scores: dict[str, list[float]] = {}
    kappas: dict[str, set[float]] = {}
    for views, matches in runs:
        for cat, rows in _category_rows(views).items():
            scores.setdefault(cat, []).extend(_kept_scores(matches, rows))
            kappas.setdefault(cat, set()).update(float(m["kappa"]) for m in matches if int(m["row"]) in rows
                                                 and m.get("kappa", "") != "" and math.isfinite(float(m["kappa"])))
    t_grids = {cat: score_grid(s, points) for cat, s in scores.items()}
    return t_grids, {cat: np.array(sorted(k)) for cat, k in kappas.items()}


def fold_mean(results: list[dict], axis: str) -> dict:
    """Mean and standard deviation over folds of per-category curves on one grid (``axis``: the grid's key,
    ``threshold`` or ``kappa``): per top N the mean coverage, and the mean and SD of precision, up to the
    first grid point where some fold covers no view (the seed's curves end there: precision is undefined);
    and the mean and SD of each fold's own result at t* where the curves have it."""
    out = {}
    for cat in sorted(set.intersection(*(set(r) for r in results))):
        rs = [r[cat] for r in results]
        grid = np.asarray(rs[0][axis], float)
        rec = {"folds": len(rs), "views": [r["views"] for r in rs], axis: grid.tolist()}
        for n in TOPS:
            cov = np.array([r[f"top{n}"]["coverage"] for r in rs], float)  # (F, T)
            prec = np.array([r[f"top{n}"]["precision"] for r in rs], float)
            live = (cov > 0).all(0) & np.isfinite(prec).all(0)
            end = int(np.argmin(live)) if not live.all() else len(grid)
            c = {"coverage": cov[:, :end].mean(0).tolist(), "coverage_sd": cov[:, :end].std(0).tolist(),
                 "precision": prec[:, :end].mean(0).tolist(), "precision_sd": prec[:, :end].std(0).tolist(),
                 "points": end}
            own = [r[f"top{n}"].get("at_t_star") for r in rs]
            if all(o is not None for o in own):
                oc = np.array([o["coverage"] for o in own], float)
                op = np.array([o["precision"] for o in own], float)
                c["at_t_star"] = {"coverage": float(oc.mean()), "coverage_sd": float(oc.std()),
                                  "precision": float(np.nanmean(op)) if np.isfinite(op).any() else math.nan,
                                  "precision_sd": float(np.nanstd(op)) if np.isfinite(op).any() else math.nan,
                                  "folds_covered": int(np.isfinite(op).sum())}
            rec[f"top{n}"] = c
        out[cat] = rec
    return out


def plot_folds(result: dict, axis: str, marks: dict, title: str, path: Path) -> None:
    """Mean curves with a band of one SD of precision over the folds; ``marks`` per category per top N an
    optional (coverage, precision, coverage SD, precision SD, label) point with error bars."""
    cats = list(result)
    plt, fig, axes = _category_grid(len(cats))
    for ax, cat in zip(axes.flat, cats, strict=False):
        r = result[cat]
        for n in TOPS:
            c = r[f"top{n}"]
            x, y, sd = (np.asarray(c[k], float) for k in ("coverage", "precision", "precision_sd"))
            ax.plot(x, y, "-", color=COLOURS[n], lw=1.3, label=f"top {n}")
            ax.fill_between(x, y - sd, y + sd, color=COLOURS[n], alpha=0.15, lw=0)
            mark = marks.get(cat, {}).get(n)
            if mark is not None and math.isfinite(mark[1]):
                ax.errorbar([mark[0]], [mark[1]], xerr=[mark[2]], yerr=[mark[3]], fmt="o", color=COLOURS[n],
                            mec="k", ms=5, capsize=2, lw=0.8, label=f"top {n}, {mark[4]}")
        views = r["views"]
        _panel(ax, f"{cat} ({min(views)}-{max(views)} views x {r['folds']})", "precision")
    _finish_grid(plt, fig, axes, len(cats), "lower left", title, path)


def _top1(matches: list[dict], rows: set[int], keep, column: str) -> dict[int, int]:
    """Per view the ``column`` of its best-ranked hypothesis that ``keep(match)`` admits (views without one left
    out)."""
    best: dict[int, tuple[int, int]] = {}
    for m in matches:
        r = int(m["row"])
        if r in rows and keep(m):
            k = int(m["rank"])
            if r not in best or k < best[r][0]:
                best[r] = (k, int(m[column]))
    return {r: v for r, (_, v) in best.items()}


def _direction(elevation_deg: np.ndarray, azimuth_deg: np.ndarray) -> np.ndarray:
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1)


def smoothed_map(elevation_deg: np.ndarray, azimuth_deg: np.ndarray, value: np.ndarray, kernel_deg: float,
                 grid: tuple[int, int] = (36, 72)) -> tuple[np.ndarray, np.ndarray]:
    """A per-view value (V,) smoothed over the sphere of view directions: at each cell of an (elevation,
    azimuth) grid the von Mises-Fisher-weighted mean sum_i w_i y_i / sum_i w_i, w_i = exp(c (cos d_i - 1)),
    c = 1 / kernel^2 (radians), d_i the angle to view i; and the cells' support sum_i w_i (views within about a
    kernel width), where the mean is undefined the value is NaN."""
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


def aspect_maps(views: list[dict], matches: list[dict], uniform_t: float | None, kernel_deg: float) -> dict:
    """Per category and grasp type: its views' directions and per view whether its top 1 exists, has the right
    location, is right (each model's t*), and has the right location with one uniform threshold."""
    out = {}
    for cat in sorted({v["category"] for v in views}):
        vs = [v for v in views if v["category"] == cat and v.get("view_elevation_deg", "") != ""]
        rows = {int(v["row"]) for v in vs}
        mine = [m for m in matches if int(m["row"]) in rows]
        t_stars = [float(m["threshold"]) for m in mine if _kept_model(m) and math.isfinite(float(m["threshold"]))]
        t_u = uniform_t if uniform_t is not None else (min(t_stars) if t_stars else math.inf)
        at_t_star = _top1(mine, rows, lambda m: m["kept"] == "1", "location")
        uniform = _top1(mine, rows, lambda m, t=t_u: _kept_model(m) and float(m["left_score"]) > t, "location")
        types = {}
        for g in sorted({v["group"] for v in vs}):
            gv = [v for v in vs if v["group"] == g]
            rec = {"elevation_deg": [float(v["view_elevation_deg"]) for v in gv],
                   "azimuth_deg": [float(v["view_azimuth_deg"]) for v in gv],
                   "covered": [int(v["top1"] != "") for v in gv],
                   "location": [int(at_t_star.get(int(v["row"]), -1) == 0) for v in gv],
                   "success": [int(v["top1"] == "0") for v in gv],
                   "location_uniform": [int(uniform.get(int(v["row"]), -1) == 0) for v in gv]}
            rec["rates"] = {k: float(np.mean(rec[k])) for k in ("covered", "location", "success", "location_uniform")}
            types[g] = rec
        out[cat] = {"uniform_t": t_u, "kernel_deg": kernel_deg, "types": types}
    return out


def plot_aspect_maps(maps: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (("covered", "rate of coverage (t*)"), ("location", "correct location (t*)"),
              ("success", "success (t*)"), ("location_uniform", "correct location (uniform t)"))
    (out / "aspect_maps").mkdir(parents=True, exist_ok=True)
    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="0.85")
    for cat, m in maps.items():
        types = m["types"]
        fig, axes = plt.subplots(len(types), 4, figsize=(13, 2.2 * len(types) + 0.9), squeeze=False,
                                 layout="constrained")
        for row, (g, rec) in zip(axes, types.items(), strict=True):
            for ax, (key, _) in zip(row, panels, strict=True):
                mean, _ = smoothed_map(rec["elevation_deg"], rec["azimuth_deg"], rec[key], m["kernel_deg"])
                im = ax.imshow(mean, origin="lower", extent=(-180, 180, -90, 90), vmin=0, vmax=1, cmap=cmap,
                               aspect="auto")
                ax.scatter(rec["azimuth_deg"], rec["elevation_deg"], c=rec[key], cmap=cmap, vmin=0, vmax=1,
                           s=12, edgecolors="r", linewidths=0.6)
                ax.text(0.02, 0.04, f"{rec['rates'][key]:.2f} over {len(rec[key])} views", transform=ax.transAxes,
                        fontsize=7, color="k", bbox={"fc": "w", "alpha": 0.7, "lw": 0, "pad": 1})
                ax.set(xlim=(-180, 180), ylim=(-90, 90), xticks=(-180, -90, 0, 90, 180), yticks=(-90, 0, 90))
                ax.tick_params(labelsize=7)
            row[0].set_ylabel(f"{g.partition('/')[2]}\nelevation (deg)", fontsize=8)
        for ax, (_, title) in zip(axes[0], panels, strict=True):
            ax.set_title(title, fontsize=9)
        for ax in axes[-1]:
            ax.set_xlabel("azimuth seen from the object (deg)", fontsize=8)
        fig.colorbar(im, ax=axes, shrink=0.6, label="probability (dots: the views; grey: no view near)")
        fig.suptitle(f"{cat}: top 1 by aspect (vMF kernel {m['kernel_deg']:g} deg; uniform t = "
                     f"{m['uniform_t']:.3g}, the lowest t* of the kept models)", fontsize=10)
        save(fig, out / "aspect_maps" / f"{cat}.png")


def _category_grid(n: int):
    """pyplot (Agg), and a figure with one panel per category, five per row: (plt, fig, axes (rows, cols))."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = min(5, n) or 1
    rows = math.ceil(n / cols) or 1
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.0 * rows), squeeze=False)
    return plt, fig, axes


def _panel(ax, title: str, ylabel: str) -> None:
    ax.set(title=title, xlim=(0, 1.02), ylim=(0, 1.02), xlabel="rate of coverage", ylabel=ylabel)
    ax.grid(alpha=0.3)


def _finish_grid(plt, fig, axes, n: int, legend: str, title: str, path: Path) -> None:
    """Blank the unused panels, a legend in the first, the title; saved to ``path`` and closed."""
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7, loc=legend)
    fig.suptitle(title)
    fig.tight_layout()
    save(fig, path)


def plot_kappa(result: dict, kappa_threshold: float | None, out: Path) -> None:
    cats = list(result)
    plt, fig, axes = _category_grid(len(cats))
    for ax, cat in zip(axes.flat, cats, strict=False):
        r = result[cat]
        for n in TOPS:
            c = r[f"top{n}"]
            ax.plot(c["coverage"], c["precision"], ".-", color=COLOURS[n], lw=1.2, ms=3, label=f"top {n}")
            if kappa_threshold is not None and kappa_threshold in r["kappa"]:
                k = r["kappa"].index(kappa_threshold)
                ax.plot([c["coverage"][k]], [c["precision"][k]], "o", color=COLOURS[n], mec="k",
                        label=f"top {n}, kappa_th = {kappa_threshold:g}")
        _panel(ax, f"{cat} ({r['views']} views)", "precision")
    _finish_grid(plt, fig, axes, len(cats), "lower left",
                 "Coverage against precision as step II's kappa threshold varies (each model at its own t*)",
                 out / "kappa_curves.png")


def box_sources(views: list[dict], matches: list[dict]) -> dict:
    """Fig. 8.60: each grasp type's models (top 1 among their kept hypotheses) on the views where that type's
    ground-truth box is the view's own region (``own``) and where it is synthesised from a neighbour
    (``synthesised``): views, coverage, TP, FP, precision; pooled over the types, with two-sided Fisher exact
    tests of equal coverage and equal precision."""
    from scipy.stats import fisher_exact

    best: dict[tuple[int, str], tuple[int, int]] = {}  # (view, model group) -> (rank, verdict) of its top 1
    for m in matches:
        if m["kept"] == "1":
            key, k = (int(m["row"]), m["model_group"]), int(m["rank"])
            if key not in best or k < best[key][0]:
                best[key] = (k, int(m["verdict"]))
    groups = sorted({m["model_group"] for m in matches})
    out: dict = {"types": {}, "pooled": {}}
    total = {src: [0, 0, 0] for src in ("own", "synthesised")}  # views, tp, fp
    for g in groups:
        rec = {}
        for src in ("own", "synthesised"):
            rows = [int(v["row"]) for v in views if g in v["gt_types"].split(";")
                    and (g in v["gt_own"].split(";")) == (src == "own")]
            verdicts = [best[(r, g)][1] for r in rows if (r, g) in best]
            tp = sum(1 for x in verdicts if x == 0)
            fp = len(verdicts) - tp
            rec[src] = {"views": len(rows), "tp": tp, "fp": fp,
                        "coverage": len(verdicts) / len(rows) if rows else math.nan,
                        "precision": tp / len(verdicts) if verdicts else math.nan}
            for i, x in enumerate((len(rows), tp, fp)):
                total[src][i] += x
        out["types"][g] = rec
    for src, (n, tp, fp) in total.items():
        out["pooled"][src] = {"views": n, "tp": tp, "fp": fp, "coverage": (tp + fp) / n if n else math.nan,
                              "precision": tp / (tp + fp) if tp + fp else math.nan}
    o, y = total["own"], total["synthesised"]
    out["pooled"]["p_coverage"] = float(fisher_exact([[o[1] + o[2], o[0] - o[1] - o[2]],
                                                      [y[1] + y[2], y[0] - y[1] - y[2]]])[1]) if o[0] and y[0] \
        else math.nan
    out["pooled"]["p_precision"] = float(fisher_exact([[o[1], o[2]], [y[1], y[2]]])[1]) \
        if o[1] + o[2] and y[1] + y[2] else math.nan
    return out


def plot_box_sources(result: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [g for g, r in result["types"].items() if r["own"]["views"] and r["synthesised"]["views"]]
    x = np.arange(len(names) + 1)
    fig, axes = plt.subplots(2, 1, figsize=(max(7.0, 0.55 * len(x) + 2), 6.4), sharex=True)
    for ax, key in zip(axes, ("coverage", "precision"), strict=True):
        for k, (src, colour) in enumerate((("own", "tab:blue"), ("synthesised", "tab:orange"))):
            vals = [result["types"][g][src][key] for g in names] + [result["pooled"][src][key]]
            ax.bar(x + (k - 0.5) * 0.38, np.nan_to_num(vals), 0.38, color=colour,
                   label=f"views with the type's {'own' if src == 'own' else 'synthesised'} box")
        p = result["pooled"][f"p_{key}"]
        ax.set(ylabel=f"{key} (top 1)", ylim=(0, 1.05), title=f"pooled: Fisher exact p = {p:.2g}")
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=7)
    axes[1].set_xticks(x, names + ["pooled"], rotation=60, ha="right", fontsize=7)
    fig.suptitle("Each grasp type's models on views whose ground-truth box is their own region or synthesised")
    fig.tight_layout()
    save(fig, out / "box_sources.png")


def plot_measures(runs: dict[str, tuple[dict, float | None]], out: Path) -> None:
    """Fig. 8.82: top-1 coverage against precision as step II's threshold varies, one curve per run (each run's
    bank filtered by its own measure, kappa or KSD), each run's own threshold marked."""
    cats = sorted(set.intersection(*(set(r) for r, _ in runs.values())))
    plt, fig, axes = _category_grid(len(cats))
    for ax, cat in zip(axes.flat, cats, strict=False):
        for (name, (res, th)), colour in zip(runs.items(), ("tab:red", "tab:blue", "tab:green"), strict=False):
            c = res[cat]["top1"]
            ax.plot(c["coverage"], c["precision"], ".-", color=colour, lw=1.2, ms=3, label=name)
            if th is not None and th in res[cat]["kappa"]:
                k = res[cat]["kappa"].index(th)
                ax.plot([c["coverage"][k]], [c["precision"][k]], "o", color=colour, mec="k",
                        label=f"{name} threshold {th:g}")
        _panel(ax, cat, "precision (top 1)")
    _finish_grid(plt, fig, axes, len(cats), "upper right",
                 "Top 1 as step II's threshold varies, one curve per filtering measure", out / "kappa_vs_ksd.png")


def _measure(run: Path) -> str:
    from graspnet_affordance.proposer import run_chain

    for r in run_chain(run):
        path = r / "visual_learning" / "bank.json"
        if path.is_file():
            return str(json.loads(path.read_text()).get("settings", {}).get("filtering", {}).get("measure", "kappa"))
    return "kappa"


def by_aspect(views: list[dict], bins: int) -> dict:
    """Per category and elevation bin (degrees, -90..90): views, top-1 coverage and precision at t*."""
    edges = np.linspace(-90.0, 90.0, bins + 1)
    out = {"edges_deg": edges.tolist(), "categories": {}}
    for cat in sorted({v["category"] for v in views}):
        vs = [v for v in views if v["category"] == cat and v.get("view_elevation_deg", "") != ""]
        el = np.array([float(v["view_elevation_deg"]) for v in vs])
        idx = np.clip(np.digitize(el, edges) - 1, 0, bins - 1)
        cells = []
        for b in range(bins):
            m = detection_measures([int(v["top1"]) if v["top1"] != "" else None
                                    for v, k in zip(vs, idx, strict=True) if k == b])
            cells.append({"views": m["images"], "coverage": m["coverage"], "precision": m["precision"]})
        out["categories"][cat] = cells
    return out


def plot(result: dict, aspect: dict, out: Path) -> None:
    cats = list(result)
    plt, fig, axes = _category_grid(len(cats))
    for ax, cat in zip(axes.flat, cats, strict=False):
        r = result[cat]
        for n in TOPS:
            c = r[f"top{n}"]
            ax.plot(c["coverage"], c["precision"], "-", color=COLOURS[n], lw=1.3, label=f"top {n}, uniform t")
            own = c["at_t_star"]
            if own["tp"] + own["fp"]:
                ax.plot([own["coverage"]], [own["precision"]], "o", color=COLOURS[n], mec="k",
                        label=f"top {n}, each model's t*")
        _panel(ax, f"{cat} ({r['views']} views)", "precision")
    _finish_grid(plt, fig, axes, len(cats), "lower left",
                 "Coverage against precision as one threshold for every model varies (points: each model's t*)",
                 out / "coverage_precision.png")

    edges = np.array(aspect["edges_deg"])
    mid = 0.5 * (edges[1:] + edges[:-1])
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    for cat, cells in aspect["categories"].items():
        a1.plot(mid, [c["coverage"] for c in cells], "o-", label=cat, ms=3)
        a2.plot(mid, [c["precision"] for c in cells], "o-", label=cat, ms=3)
    a1.set(xlabel="camera elevation seen from the object (deg)", ylabel="rate of coverage (top 1, t*)")
    a2.set(xlabel="camera elevation seen from the object (deg)", ylabel="precision (top 1, t*)", ylim=(0, 1.02))
    for a in (a1, a2):
        a.grid(alpha=0.3)
    a2.legend(fontsize=7, ncol=2)
    fig.suptitle("Top 1 by aspect (views binned by elevation; empty bins left out)")
    fig.tight_layout()
    save(fig, out / "aspect.png")


def _kappa_threshold(run: Path) -> float | None:
    """Step II's kappa threshold of the run's bank (``visual_learning/bank.json``, here or along from_run)."""
    from graspnet_affordance.proposer import run_chain

    for r in run_chain(run):
        path = r / "visual_learning" / "bank.json"
        if path.is_file():
            f = json.loads(path.read_text()).get("settings", {}).get("filtering", {})
            return float(f["kappa_threshold"]) if "kappa_threshold" in f else None
    return None


def _finite(obj):
    """NaN and infinities as None (JSON has neither)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite(v) for v in obj]
    return obj


def folds(runs: list[Path], out: Path, points: int) -> dict:
    """Figs. 8.61-8.80 over several folds: each fold's curves on common thresholds, their mean and SD
    (``coverage_precision_folds.png``, ``kappa_curves_folds.png`` where every run matched all models, and
    ``threshold_curves_folds.json``); returns the record."""
    loaded = [load(r) for r in runs]
    t_grids, k_grids = fold_grids(loaded, points)
    per_fold = [curves(v, m, points, t_grids) for v, m in loaded]
    uniform = fold_mean(per_fold, "threshold")
    record = {"runs": [str(r) for r in runs], "curves": uniform}
    marks = {cat: {n: (c["at_t_star"]["coverage"], c["at_t_star"]["precision"], c["at_t_star"]["coverage_sd"],
                       c["at_t_star"]["precision_sd"], "each model's t*")
                   for n in TOPS if (c := r[f"top{n}"]).get("at_t_star")} for cat, r in uniform.items()}
    plot_folds(uniform, "threshold", marks, f"Coverage against precision as one threshold for every model varies, "
               f"mean and SD of {len(runs)} folds (points: each model's t*)", out / "coverage_precision_folds.png")
    for cat, r in uniform.items():
        c = r["top1"]
        own = c.get("at_t_star")
        if own is None or not c["points"]:
            continue
        same = _nearest({"coverage": c["coverage"], "precision": c["precision"],
                         "threshold": r["threshold"][: c["points"]]}, own["coverage"])
        c["uniform_at_same_coverage"] = same
        print(f"{cat:16s} top 1 over {r['folds']} folds, each model's t*: coverage {own['coverage']:.2f} "
              f"precision {own['precision']:.2f} (SD {own['precision_sd']:.2f}) | one uniform t at that coverage: "
              + ("n/a" if same is None else f"coverage {same['coverage']:.2f} precision {same['precision']:.2f}"))
    kths = {_kappa_threshold(r) for r in runs}
    all_models = all(any(m.get("model_kept") == "0" for m in ms) for _, ms in loaded)
    if all_models and len(kths) == 1:
        kth = kths.pop()
        grids = {cat: np.unique(np.r_[g, [kth]]) if kth is not None else g for cat, g in k_grids.items()}
        per_fold_k = [kappa_curves(v, m, kth, grids) for v, m in loaded]
        kappa = fold_mean(per_fold_k, "kappa")
        kmarks = {}
        for cat, r in kappa.items():
            if kth is None or kth not in r["kappa"]:
                continue
            i = r["kappa"].index(kth)
            kmarks[cat] = {}
            for n in TOPS:
                cov = np.array([f[cat][f"top{n}"]["coverage"][i] for f in per_fold_k], float)
                prec = np.array([f[cat][f"top{n}"]["precision"][i] for f in per_fold_k], float)
                ok = np.isfinite(prec)
                kmarks[cat][n] = (float(cov.mean()), float(prec[ok].mean()) if ok.any() else math.nan,
                                  float(cov.std()), float(prec[ok].std()) if ok.any() else math.nan,
                                  f"kappa_th = {kth:g}")
                r[f"top{n}"]["at_kappa_threshold"] = {"coverage": kmarks[cat][n][0], "precision": kmarks[cat][n][1],
                                                      "coverage_sd": kmarks[cat][n][2],
                                                      "precision_sd": kmarks[cat][n][3]}
        record["kappa_curves"] = kappa
        record["kappa_threshold"] = kth
        plot_folds(kappa, "kappa", kmarks, f"Coverage against precision as step II's kappa threshold varies, mean "
                   f"and SD of {len(runs)} folds (each model at its own t*)", out / "kappa_curves_folds.png")
    elif all_models:
        print(f"note: the runs' banks have different kappa thresholds {sorted(map(str, kths))}: no kappa curves")
    atomic_write_json(out / "threshold_curves_folds.json", _finite(record))
    print(f"wrote {out}")
    return record


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path, help="a run directory whose evaluation ran with evaluate.matches=all")
    ap.add_argument("--folds", type=Path, nargs="+", default=None,
                    help="the other folds' runs (same data set, evaluate.matches=all): the curves of Figs. "
                         "8.61-8.80 as mean and SD over RUN and these, on common thresholds; no per-run figures")
    ap.add_argument("--out", type=Path, default=None, help="where figures and numbers go (default <run>/curves)")
    ap.add_argument("--points", type=int, default=60, help="thresholds per category's curve")
    ap.add_argument("--elevation-bins", type=int, default=6)
    ap.add_argument("--uniform-t", type=float, default=None,
                    help="Fig. 8.21's threshold for every kept model (default per category its lowest t*)")
    ap.add_argument("--kernel-deg", type=float, default=20.0, help="the aspect maps' smoothing kernel width")
    ap.add_argument("--versus", type=Path, default=None,
                    help="another evaluate.models=all run whose bank was filtered by another measure "
                         "(visual_learning.filtering.measure=ksd): both runs' curves in kappa_vs_ksd.png (Fig. 8.82)")
    args = ap.parse_args(argv)
    out = args.out or args.run / "curves"
    out.mkdir(parents=True, exist_ok=True)
    if args.folds:
        folds([args.run, *args.folds], out, args.points)
        return
    views, matches = load(args.run)
    result, aspect = curves(views, matches, args.points), by_aspect(views, args.elevation_bins)
    record = {"run": str(args.run), "curves": result, "aspect": aspect}
    columns = set(matches[0]) if matches else set()
    kth = _kappa_threshold(args.run)
    if "kappa" in columns and any(m.get("model_kept") == "0" for m in matches):
        record["kappa_curves"] = kappa_curves(views, matches, kth)
    if "location" in columns:
        record["aspect_maps"] = aspect_maps(views, matches, args.uniform_t, args.kernel_deg)
    if views and "gt_own" in views[0]:
        record["box_sources"] = box_sources(views, matches)
    if args.versus is not None and "kappa_curves" in record:
        v_views, v_matches = load(args.versus)
        if not v_matches or "kappa" not in v_matches[0]:
            raise SystemExit(f"error: {args.versus}: matches.csv has no kappa column (rerun with evaluate.models=all)")
        v_kth = _kappa_threshold(args.versus)
        record["versus"] = {"run": str(args.versus), "measure": _measure(args.versus), "threshold": v_kth,
                            "kappa_curves": kappa_curves(v_views, v_matches, v_kth)}
    atomic_write_json(out / "threshold_curves.json", _finite(record))
    plot(result, aspect, out)
    if "kappa_curves" in record:
        plot_kappa(record["kappa_curves"], kth, out)
        for cat, r in record["kappa_curves"].items():
            c = r["top1"]
            best = int(np.nanargmax(np.where(np.asarray(c["tp"]) + np.asarray(c["fp"]) > 0, c["precision"], np.nan)))
            own = r["kappa"].index(kth) if kth in r["kappa"] else None
            print(f"{cat:16s} top 1 by kappa_th: at {kth:g} coverage {c['coverage'][own]:.2f} precision "
                  f"{c['precision'][own]:.2f} | most precise at kappa_th {r['kappa'][best]:.2f}: coverage "
                  f"{c['coverage'][best]:.2f} precision {c['precision'][best]:.2f}" if own is not None else cat)
    if args.versus is not None and "kappa_curves" in record:
        other, v_kth = record["versus"]["kappa_curves"], record["versus"]["threshold"]
        names = [_measure(args.run), _measure(args.versus)]
        if names[0] == names[1]:  # the same measure: told apart by their run directories
            names = [f"{n} ({r.name})" for n, r in zip(names, (args.run, args.versus), strict=True)]
        plot_measures({names[0]: (record["kappa_curves"], kth), names[1]: (other, v_kth)}, out)
        for cat in sorted(set(other) & set(record["kappa_curves"])):
            line = []
            for name, res, th in ((names[0], record["kappa_curves"], kth), (names[1], other, v_kth)):
                c, k = res[cat]["top1"], res[cat]["kappa"]
                i = k.index(th) if th in k else 0
                line.append(f"{name} at {th:g}: coverage {c['coverage'][i]:.2f} precision {c['precision'][i]:.2f}")
            print(f"{cat:16s} " + " | ".join(line))
    if "box_sources" in record:
        plot_box_sources(record["box_sources"], out)
        p = record["box_sources"]["pooled"]
        for src in ("own", "synthesised"):
            r = p[src]
            print(f"top 1 on views with the type's {src} box: {r['views']} views, coverage {r['coverage']:.2f}, "
                  f"precision {r['precision']:.2f} ({r['tp']} of {r['tp'] + r['fp']})")
        print(f"Fisher exact, own against synthesised: coverage p = {p['p_coverage']:.3g}, precision p = "
              f"{p['p_precision']:.3g}")
    if "aspect_maps" in record:
        plot_aspect_maps(record["aspect_maps"], out)
        for m in record["aspect_maps"].values():
            for g, rec in m["types"].items():
                r = rec["rates"]
                print(f"{g:32s} {len(rec['covered']):3d} views: coverage {r['covered']:.2f}, correct location "
                      f"{r['location']:.2f}, success {r['success']:.2f}; correct location at uniform t "
                      f"{m['uniform_t']:.3g}: {r['location_uniform']:.2f}")
    for cat, r in result.items():
        own, same = r["top1"]["at_t_star"], r["top1"]["uniform_at_same_coverage"]
        print(f"{cat:16s} top 1, each model's t*: coverage {own['coverage']:.2f} precision {own['precision']:.2f} | "
              "one uniform t at that coverage: " + ("n/a" if same is None else
                                                   f"coverage {same['coverage']:.2f} precision "
                                                   f"{same['precision']:.2f}"))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
