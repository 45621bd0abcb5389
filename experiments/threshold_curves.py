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
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from graspnet_affordance.detection.measures import detection_measures, threshold_curve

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


def curves(views: list[dict], matches: list[dict], points: int) -> dict:
    """Per category: the uniform-threshold curve and the run's result at each model's t*."""
    out = {}
    for cat in sorted({v["category"] for v in views}):
        rows = {int(v["row"]) for v in views if v["category"] == cat}
        mine = [m for m in matches if int(m["row"]) in rows]
        arr = {k: np.array([float(m[k]) for m in mine]) for k in ("row", "rank", "left_score", "threshold",
                                                                  "verdict")}
        scores = arr["left_score"][np.isfinite(arr["left_score"])]
        grid = np.unique(np.quantile(scores, np.linspace(0, 1, points))) - 1e-9 if len(scores) else np.zeros(0)
        grid = np.r_[-np.inf, grid]  # -inf: every match counts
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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cats = list(result)
    cols = min(5, len(cats)) or 1
    rows = math.ceil(len(cats) / cols) or 1
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.0 * rows), squeeze=False)
    for ax, cat in zip(axes.flat, cats, strict=False):
        r = result[cat]
        for n in TOPS:
            c = r[f"top{n}"]
            ax.plot(c["coverage"], c["precision"], "-", color=COLOURS[n], lw=1.3, label=f"top {n}, uniform t")
            own = c["at_t_star"]
            if own["tp"] + own["fp"]:
                ax.plot([own["coverage"]], [own["precision"]], "o", color=COLOURS[n], mec="k",
                        label=f"top {n}, each model's t*")
        ax.set(title=f"{cat} ({r['views']} views)", xlim=(0, 1.02), ylim=(0, 1.02), xlabel="rate of coverage",
               ylabel="precision")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(cats):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7, loc="lower left")
    fig.suptitle("Coverage against precision as one threshold for every model varies (points: each model's t*)")
    fig.tight_layout()
    _save(fig, out / "coverage_precision.png")
    plt.close(fig)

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
    _save(fig, out / "aspect.png")
    plt.close(fig)


def _finite(obj):
    """NaN and infinities as None (JSON has neither)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite(v) for v in obj]
    return obj


def _save(fig, path: Path) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".png")
    os.close(fd)
    fig.savefig(tmp, dpi=110)
    os.replace(tmp, path)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path, help="a run directory whose evaluation ran with evaluate.matches=all")
    ap.add_argument("--out", type=Path, default=None, help="where figures and numbers go (default <run>/curves)")
    ap.add_argument("--points", type=int, default=60, help="thresholds per category's curve")
    ap.add_argument("--elevation-bins", type=int, default=6)
    args = ap.parse_args(argv)
    views, matches = load(args.run)
    out = args.out or args.run / "curves"
    out.mkdir(parents=True, exist_ok=True)
    result, aspect = curves(views, matches, args.points), by_aspect(views, args.elevation_bins)
    fd, tmp = tempfile.mkstemp(dir=out, suffix=".json")
    with os.fdopen(fd, "w") as fh:
        json.dump(_finite({"run": str(args.run), "curves": result, "aspect": aspect}), fh, indent=1)
    os.replace(tmp, out / "threshold_curves.json")
    plot(result, aspect, out)
    for cat, r in result.items():
        own, same = r["top1"]["at_t_star"], r["top1"]["uniform_at_same_coverage"]
        print(f"{cat:16s} top 1, each model's t*: coverage {own['coverage']:.2f} precision {own['precision']:.2f} | "
              "one uniform t at that coverage: " + ("n/a" if same is None else
                                                   f"coverage {same['coverage']:.2f} precision "
                                                   f"{same['precision']:.2f}"))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
