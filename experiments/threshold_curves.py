"""Rate of coverage against precision of top 1, 2 and 3 as one threshold for every model varies (seed Figs.
8.61-8.70), and the top 1 by aspect (Figs. 8.17-8.31), from one evaluation run's records, with no re-matching.

Reads ``<run>/evaluate/matches.csv`` (every hypothesis of every test view, with its scores, its model's t*
and Algorithm 9's verdict) and ``images.csv`` (the views, with the camera's elevation and azimuth seen from
the object). The run must have recorded the matches below t* too (``evaluate.matches=all``), else the curve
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

The computation is :mod:`graspnet_affordance.evaluation.curves`, the figures
:mod:`graspnet_affordance.evaluation.figures`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from graspnet_affordance.errors import UserError
from graspnet_affordance.evaluation import figures
from graspnet_affordance.evaluation.curves import fold_curves, most_precise, run_curves, versus_curves
from graspnet_affordance.evaluation.runs import bank_filtering, json_finite, load_evaluation
from graspnet_affordance.io import atomic_write_json


def folds(runs: list[Path], out: Path, points: int) -> None:
    """Figs. 8.61-8.80 over several folds: ``coverage_precision_folds.png``, ``kappa_curves_folds.png`` (where
    every run matched all models) and ``threshold_curves_folds.json``."""
    res = fold_curves([load_evaluation(r) for r in runs], points, [bank_filtering(r).kappa_threshold for r in runs])
    record = {"runs": [str(r) for r in runs], "curves": res.uniform}
    figures.fold_curves_figure(res.uniform, res.marks, f"Coverage against precision as one threshold for every "
                               f"model varies, mean and SD of {len(runs)} folds (points: each model's t*)",
                               out / "coverage_precision_folds.png")
    for cat, r in res.uniform.items():
        c = r["top1"]
        if "uniform_at_same_coverage" not in c:
            continue
        own, same = c["at_t_star"], c["uniform_at_same_coverage"]
        print(f"{cat:16s} top 1 over {r['folds']} folds, each model's t*: coverage {own['coverage']:.2f} "
              f"precision {own['precision']:.2f} (SD {own['precision_sd']:.2f}) | one uniform t at that coverage: "
              + ("n/a" if same is None else f"coverage {same['coverage']:.2f} precision {same['precision']:.2f}"))
    if res.kappa is not None:
        record["kappa_curves"] = res.kappa
        record["kappa_threshold"] = res.kappa_threshold
        figures.fold_curves_figure(res.kappa, res.kappa_marks, f"Coverage against precision as step II's kappa "
                                   f"threshold varies, mean and SD of {len(runs)} folds (each model at its own t*)",
                                   out / "kappa_curves_folds.png")
    elif res.all_models:
        print(f"note: the runs' banks have different kappa thresholds {sorted(map(str, res.kappa_thresholds))}: "
              "no kappa curves")
    atomic_write_json(out / "threshold_curves_folds.json", json_finite(record))
    print(f"wrote {out}")


def _print_kappa(curves: dict, kth: float | None) -> None:
    for cat, r in curves.items():
        c = r["top1"]
        best = most_precise(c)
        own = r["kappa"].index(kth) if kth in r["kappa"] else None
        print(f"{cat:16s} top 1 by kappa_th: at {kth:g} coverage {c['coverage'][own]:.2f} precision "
              f"{c['precision'][own]:.2f} | most precise at kappa_th {r['kappa'][best]:.2f}: coverage "
              f"{c['coverage'][best]:.2f} precision {c['precision'][best]:.2f}" if own is not None else cat)


def _print_versus(names: list[str], runs: list[figures.MeasureCurves]) -> None:
    for cat in sorted(set(runs[1].kappa_curves) & set(runs[0].kappa_curves)):
        line = []
        for name, (res, th) in zip(names, runs, strict=True):
            c, k = res[cat]["top1"], res[cat]["kappa"]
            i = k.index(th) if th in k else 0
            line.append(f"{name} at {th:g}: coverage {c['coverage'][i]:.2f} precision {c['precision'][i]:.2f}")
        print(f"{cat:16s} " + " | ".join(line))


def _print_box_sources(p: dict) -> None:
    for src in ("own", "synthesised"):
        r = p[src]
        print(f"top 1 on views with the type's {src} box: {r['views']} views, coverage {r['coverage']:.2f}, "
              f"precision {r['precision']:.2f} ({r['tp']} of {r['tp'] + r['fp']})")
    print(f"Fisher exact, own against synthesised: coverage p = {p['p_coverage']:.3g}, precision p = "
          f"{p['p_precision']:.3g}")


def _print_aspect_maps(maps: dict) -> None:
    for m in maps.values():
        for g, rec in m["types"].items():
            r = rec["rates"]
            print(f"{g:32s} {len(rec['covered']):3d} views: coverage {r['covered']:.2f}, correct location "
                  f"{r['location']:.2f}, success {r['success']:.2f}; correct location at uniform t "
                  f"{m['uniform_t']:.3g}: {r['location_uniform']:.2f}")


def _print_t_star(curves: dict) -> None:
    for cat, r in curves.items():
        own, same = r["top1"]["at_t_star"], r["top1"]["uniform_at_same_coverage"]
        print(f"{cat:16s} top 1, each model's t*: coverage {own['coverage']:.2f} precision {own['precision']:.2f} | "
              "one uniform t at that coverage: " + ("n/a" if same is None else
                                                   f"coverage {same['coverage']:.2f} precision "
                                                   f"{same['precision']:.2f}"))


def one_run(args: argparse.Namespace, out: Path) -> None:
    """The figures and ``threshold_curves.json`` of one run (and ``--versus``)."""
    kth = bank_filtering(args.run).kappa_threshold
    record = {"run": str(args.run), **run_curves(load_evaluation(args.run), args.points, args.elevation_bins,
                                                 args.uniform_t, args.kernel_deg, kth)}
    if args.versus is not None and "kappa_curves" in record:
        record["versus"] = versus_curves(str(args.versus), load_evaluation(args.versus), bank_filtering(args.versus))
    atomic_write_json(out / "threshold_curves.json", json_finite(record))
    figures.coverage_precision_figure(record["curves"], out / "coverage_precision.png")
    figures.aspect_figure(record["aspect"], out / "aspect.png")
    if "kappa_curves" in record:
        figures.kappa_curves_figure(record["kappa_curves"], kth, out / "kappa_curves.png")
        _print_kappa(record["kappa_curves"], kth)
    if "versus" in record:
        names = [bank_filtering(args.run).measure, record["versus"]["measure"]]
        if names[0] == names[1]:  # the same measure: told apart by their run directories
            names = [f"{n} ({r.name})" for n, r in zip(names, (args.run, args.versus), strict=True)]
        runs = [figures.MeasureCurves(record["kappa_curves"], kth),
                figures.MeasureCurves(record["versus"]["kappa_curves"], record["versus"]["threshold"])]
        figures.measures_figure(dict(zip(names, runs, strict=True)), out / "kappa_vs_ksd.png")
        _print_versus(names, runs)
    if "box_sources" in record:
        figures.box_sources_figure(record["box_sources"], out / "box_sources.png")
        _print_box_sources(record["box_sources"]["pooled"])
    if "aspect_maps" in record:
        figures.aspect_map_figures(record["aspect_maps"], out / "aspect_maps")
        _print_aspect_maps(record["aspect_maps"])
    _print_t_star(record["curves"])
    print(f"wrote {out}")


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
    try:
        if args.folds:
            folds([args.run, *args.folds], out, args.points)
        else:
            one_run(args, out)
    except UserError as err:
        raise SystemExit(str(err)) from None

if __name__ == "__main__":
    main()
