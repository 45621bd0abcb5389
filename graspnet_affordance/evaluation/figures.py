"""The evaluation's figures (matplotlib, Agg), each saved to a PNG and closed (:func:`graspnet_affordance.plots.save`).

* :func:`coverage_precision_figure`, :func:`kappa_curves_figure`, :func:`fold_curves_figure`,
  :func:`measures_figure` - coverage against precision, one panel per category (Figs. 8.61-8.82);
* :func:`aspect_figure`, :func:`aspect_map_figures` - the top 1 by aspect (Figs. 8.17-8.31);
* :func:`box_sources_figure` - own against synthesised boxes (Fig. 8.60);
* :func:`variants_figure` - the detector variants' top-1 precision (Table 7.1);
* :func:`generalisation_figure` - view category against top-1 model category (Figs. 8.33-8.57).

Inputs are the records of :mod:`.curves`, :mod:`.variants` and :mod:`.generalisation`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple

import numpy as np

from graspnet_affordance.evaluation.curves import TOPS, smoothed_map
from graspnet_affordance.evaluation.generalisation import CategoryMatrix
from graspnet_affordance.plots import plt, save

__all__ = ["COLOURS", "MeasureCurves", "coverage_precision_figure", "aspect_figure", "kappa_curves_figure",
           "fold_curves_figure", "measures_figure", "box_sources_figure", "aspect_map_figures", "variants_figure",
           "generalisation_figure"]

COLOURS = {1: "tab:red", 2: "tab:green", 3: "tab:blue"}  # the seed's Figs. 8.61-8.70


class MeasureCurves(NamedTuple):
    """One run's kappa curves (:func:`~.curves.kappa_curves`) and its bank's threshold (None: not recorded)."""

    kappa_curves: dict
    threshold: float | None


def _category_grid(n: int):
    """A figure with one panel per category, five per row: (fig, axes (rows, cols))."""
    cols = min(5, n) or 1
    rows = math.ceil(n / cols) or 1
    return plt.subplots(rows, cols, figsize=(3.2 * cols, 3.0 * rows), squeeze=False)


def _panel(ax, title: str, ylabel: str) -> None:
    ax.set(title=title, xlim=(0, 1.02), ylim=(0, 1.02), xlabel="rate of coverage", ylabel=ylabel)
    ax.grid(alpha=0.3)


def _finish_grid(fig, axes, n: int, legend: str, title: str, path: Path) -> None:
    """Blank the unused panels, a legend in the first, the title; saved to ``path`` and closed."""
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7, loc=legend)
    fig.suptitle(title)
    fig.tight_layout()
    save(fig, path)


def coverage_precision_figure(curves: dict, path: Path) -> None:
    """Figs. 8.61-8.70: per category top 1-3 as one threshold varies (:func:`~.curves.coverage_precision_curves`),
    each model's t* marked."""
    cats = list(curves)
    fig, axes = _category_grid(len(cats))
    for ax, cat in zip(axes.flat, cats, strict=False):
        r = curves[cat]
        for n in TOPS:
            c = r[f"top{n}"]
            ax.plot(c["coverage"], c["precision"], "-", color=COLOURS[n], lw=1.3, label=f"top {n}, uniform t")
            own = c["at_t_star"]
            if own["tp"] + own["fp"]:
                ax.plot([own["coverage"]], [own["precision"]], "o", color=COLOURS[n], mec="k",
                        label=f"top {n}, each model's t*")
        _panel(ax, f"{cat} ({r['views']} views)", "precision")
    _finish_grid(fig, axes, len(cats), "lower left",
                 "Coverage against precision as one threshold for every model varies (points: each model's t*)", path)


def aspect_figure(aspect: dict, path: Path) -> None:
    """Top-1 coverage and precision per elevation bin, one line per category (:func:`~.curves.by_aspect`)."""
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
    save(fig, path)


def kappa_curves_figure(result: dict, kappa_threshold: float | None, path: Path) -> None:
    """Figs. 8.71-8.80: per category top 1-3 as step II's kappa threshold varies, the run's own marked."""
    cats = list(result)
    fig, axes = _category_grid(len(cats))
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
    _finish_grid(fig, axes, len(cats), "lower left",
                 "Coverage against precision as step II's kappa threshold varies (each model at its own t*)", path)


def fold_curves_figure(result: dict, marks: dict, title: str, path: Path) -> None:
    """Fold-mean curves (:func:`~.curves.fold_mean`) with a band of one SD of precision; ``marks`` per
    category per top N an optional :class:`~.curves.FoldMark` drawn with error bars."""
    cats = list(result)
    fig, axes = _category_grid(len(cats))
    for ax, cat in zip(axes.flat, cats, strict=False):
        r = result[cat]
        for n in TOPS:
            c = r[f"top{n}"]
            x, y, sd = (np.asarray(c[k], float) for k in ("coverage", "precision", "precision_sd"))
            ax.plot(x, y, "-", color=COLOURS[n], lw=1.3, label=f"top {n}")
            ax.fill_between(x, y - sd, y + sd, color=COLOURS[n], alpha=0.15, lw=0)
            mark = marks.get(cat, {}).get(n)
            if mark is not None and math.isfinite(mark.precision):
                ax.errorbar([mark.coverage], [mark.precision], xerr=[mark.coverage_sd], yerr=[mark.precision_sd],
                            fmt="o", color=COLOURS[n], mec="k", ms=5, capsize=2, lw=0.8, label=f"top {n}, {mark.label}")
        views = r["views"]
        _panel(ax, f"{cat} ({min(views)}-{max(views)} views x {r['folds']})", "precision")
    _finish_grid(fig, axes, len(cats), "lower left", title, path)


def measures_figure(runs: dict[str, MeasureCurves], path: Path) -> None:
    """Fig. 8.82: top-1 coverage against precision as step II's threshold varies, one curve per run (each run's
    bank filtered by its own measure, kappa or KSD), each run's own threshold marked."""
    cats = sorted(set.intersection(*(set(r.kappa_curves) for r in runs.values())))
    fig, axes = _category_grid(len(cats))
    for ax, cat in zip(axes.flat, cats, strict=False):
        for (name, (res, th)), colour in zip(runs.items(), ("tab:red", "tab:blue", "tab:green"), strict=False):
            c = res[cat]["top1"]
            ax.plot(c["coverage"], c["precision"], ".-", color=colour, lw=1.2, ms=3, label=name)
            if th is not None and th in res[cat]["kappa"]:
                k = res[cat]["kappa"].index(th)
                ax.plot([c["coverage"][k]], [c["precision"][k]], "o", color=colour, mec="k",
                        label=f"{name} threshold {th:g}")
        _panel(ax, cat, "precision (top 1)")
    _finish_grid(fig, axes, len(cats), "upper right",
                 "Top 1 as step II's threshold varies, one curve per filtering measure", path)


def box_sources_figure(result: dict, path: Path) -> None:
    """Fig. 8.60: per grasp type with both kinds of views and pooled, top-1 coverage and precision on views
    with the type's own box against synthesised ones (:func:`~.curves.box_sources`)."""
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
    save(fig, path)


def _aspect_map_figure(cat: str, m: dict, path: Path) -> None:
    import matplotlib

    panels = (("covered", "rate of coverage (t*)"), ("location", "correct location (t*)"),
              ("success", "success (t*)"), ("location_uniform", "correct location (uniform t)"))
    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="0.85")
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
    save(fig, path)


def aspect_map_figures(maps: dict, directory: Path) -> None:
    """Figs. 8.17-8.21: ``<directory>/<category>.png`` per category of :func:`~.curves.aspect_maps`, one row per
    grasp type: coverage, correct location, success and correct location at the uniform t over the sphere."""
    Path(directory).mkdir(parents=True, exist_ok=True)
    for cat, m in maps.items():
        _aspect_map_figure(cat, m, Path(directory) / f"{cat}.png")


def variants_figure(table: dict, path: Path) -> None:
    """Table 7.1's top-1 precision per category and variant, mean ± SD over the folds
    (:func:`~.variants.variant_table`)."""
    cats = sorted({c for v in table.values() for c in v["precision_top1"]})
    fig, ax = plt.subplots(figsize=(max(6.0, 0.9 * len(cats) + 2), 3.6))
    width = 0.8 / max(len(table), 1)
    for k, (name, v) in enumerate(table.items()):
        mean = [v["precision_top1"].get(c, {}).get("mean", np.nan) for c in cats]
        std = [v["precision_top1"].get(c, {}).get("std", 0.0) for c in cats]
        ax.bar(np.arange(len(cats)) + (k - (len(table) - 1) / 2) * width, mean, width, yerr=std, capsize=2,
               label=f"{name.replace('_', ', ')} ({v['share_correct_top1']:.2f} of views)")
    ax.set_xticks(np.arange(len(cats)), [c.replace("_", " ") for c in cats], rotation=30, ha="right")
    ax.set_ylabel("top-1 precision")
    ax.set_title("Detector variants (seed Table 7.1), mean ± std over the folds")
    ax.legend(fontsize=7)
    fig.tight_layout()
    save(fig, path)


def generalisation_figure(m: CategoryMatrix, path: Path) -> None:
    """Figs. 8.33-8.57 in one: the share of correct top 1 per (view category, top-1 model category), each cell
    labelled correct / views (:func:`~.generalisation.category_matrix`)."""
    n, ok = np.array(m.views), np.array(m.correct)
    share = np.where(n > 0, ok / np.maximum(n, 1), np.nan)
    fig, ax = plt.subplots(figsize=(1.0 + 0.6 * n.shape[1], 1.0 + 0.5 * n.shape[0]))
    im = ax.imshow(share, vmin=0, vmax=1, cmap="viridis")
    for i in range(n.shape[0]):
        for j in range(n.shape[1]):
            if n[i, j]:
                ax.text(j, i, f"{ok[i, j]}/{n[i, j]}", ha="center", va="center", fontsize=6,
                        color="white" if share[i, j] < 0.5 else "black")
    ax.set_xticks(range(n.shape[1]), [c.replace("_", " ") for c in m.model_categories], rotation=40, ha="right",
                  fontsize=7)
    ax.set_yticks(range(n.shape[0]), [c.replace("_", " ") for c in m.view_categories], fontsize=7)
    ax.set_xlabel("category of the top-1 model")
    ax.set_ylabel("category of the test view")
    ax.set_title("Matched against all models: correct top 1 / views", fontsize=8)
    fig.colorbar(im, ax=ax, label="share correct", shrink=0.8)
    fig.tight_layout()
    save(fig, path)
