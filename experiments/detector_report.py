"""The detector's five-fold figures, setting by setting: the loss waterfall, the goals, and each setting against a
baseline on the same folds (exact McNemar test of the views' top 1, paired t-test of the category-folds).

    python experiments/detector_report.py --sweep NAME=SWEEP_DIR [--sweep NAME=SWEEP_DIR ...] --baseline NAME \\
        [--default NAME] [--clutter NAME] --out docs/figures/detector

Each SWEEP_DIR is a leave-one-object-out sweep (the README's command; its jobs' ``evaluate/metrics.json`` and
``images.csv``). Writes into ``--out``:

* ``detector.json``: per sweep its folds, the waterfall summed over the folds (per category and pooled), the share of
  location-right top-1 hypotheses whose orientation passes, per category the mean over the folds of the top-1
  precision and coverage, whether top 1 is above each random baseline (paired one-sided t-test over the folds,
  Bonferroni over the category's three, the seed's §8.3.2), the mean top-1 precision over the categories, and the
  comparison with the baseline sweep;
* ``detector.md``: the same as tables; ``waterfall_<NAME>.png`` per sweep.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np

from graspnet_affordance.evaluation.compare import compare_runs
from graspnet_affordance.evaluation.runs import read_fold_metrics
from graspnet_affordance.evaluation.summary import summarise_folds
from graspnet_affordance.evaluation.waterfall import LABELS, POOLED, WATERFALL, add_waterfalls, waterfall_figure
from graspnet_affordance.io import atomic_write_json, atomic_write_text
from graspnet_affordance.plots import save
from graspnet_affordance.tasks.evaluate import BASELINES, TOP
from graspnet_affordance.tasks.summarize import orientation_share


def jobs(sweep: Path) -> list[Path]:
    return sorted(p.parent.parent for p in sweep.glob("*/evaluate/metrics.json"))


def sweep_record(sweep: Path) -> dict:
    """One sweep's figures (see the module docstring)."""
    runs = jobs(sweep)
    metrics = [json.loads((r / "evaluate" / "metrics.json").read_text()) for r in runs]
    folds = read_fold_metrics(sweep)
    s = summarise_folds(folds, TOP, BASELINES)
    cats = {}
    for c, per in s.precision.items():
        cov = [f.categories.get(c, {}).get("top1", {}).get("coverage", float("nan")) for f in folds]
        above = {t.baseline: bool(t.significant) for t in s.tests if t.category == c}
        cats[c] = {"top1_precision": per["top1"]["mean"], "top1_precision_sd": per["top1"]["std"],
                   "coverage": float(np.nanmean(cov)), "top1_above_baselines": above,
                   "top1_above_all_baselines": all(above.values())}
    prec = [v["top1_precision"] for v in cats.values() if v["top1_precision"] == v["top1_precision"]]
    w = add_waterfalls([m["waterfall"] for m in metrics if "waterfall" in m])
    return {"sweep": str(sweep), "folds": len(runs), "runs": [str(r) for r in runs], "waterfall": w,
            "orientation_of_location_right_top1": orientation_share(sweep),
            "mean_top1_precision": float(np.mean(prec)) if prec else float("nan"), "categories": cats,
            "seconds_per_view": float(np.mean([m["seconds_per_view"] for m in metrics])),
            **view_seconds(runs)}


def view_seconds(runs: list[Path]) -> dict:
    """The evaluation's matching seconds per test view (``images.csv``'s ``seconds``) over every fold's views:
    median and worst case."""
    t = []
    for r in runs:
        with open(r / "evaluate" / "images.csv", newline="") as f:
            t += [float(row["seconds"]) for row in csv.DictReader(f)]
    return {"seconds_per_view_median": float(np.median(t)) if t else float("nan"),
            "seconds_per_view_max": float(np.max(t)) if t else float("nan")}


def _f(x) -> str:
    return "-" if x is None or x != x else f"{x:.2f}"


def markdown(records: dict, baseline: str) -> str:
    names = list(records)
    lines = ["Loss waterfall summed over the folds (views; pooled over the categories)", "",
             "| stage | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for r in WATERFALL:
        lines.append(f"| {LABELS[r]} | " + " | ".join(str(records[n]["waterfall"][POOLED][r]) for n in names) + " |")
    o = {n: records[n]["orientation_of_location_right_top1"].get("all", {}) for n in names}
    lines.append("| location-right top 1 whose orientation passes | " + " | ".join(
        f"{v.get('orientation_right', 0)} / {v.get('views', 0)} ({_f(v.get('share'))})" for v in o.values()) + " |")
    lines.append("| mean top-1 precision over the categories | "
                 + " | ".join(_f(records[n]["mean_top1_precision"]) for n in names) + " |")
    lines.append("| seconds per view (evaluation: mean, median, worst) | " + " | ".join(
        f"{_f(records[n]['seconds_per_view'])}, {_f(records[n]['seconds_per_view_median'])}, "
        f"{_f(records[n]['seconds_per_view_max'])}" for n in names) + " |")
    for n in names:
        rec = records[n]
        lines += ["", f"{n} ({rec['folds']} folds, {rec['sweep']}): per category", "",
                  "| category | " + " | ".join(LABELS[r] for r in WATERFALL) + " | top-1 precision | coverage | "
                  "top 1 > all baselines |", "|---" * (len(WATERFALL) + 4) + "|"]
        for c, v in rec["categories"].items():
            wf = rec["waterfall"].get(c, {})
            lines.append(f"| {c} | " + " | ".join(str(wf.get(r, 0)) for r in WATERFALL)
                         + f" | {_f(v['top1_precision'])} ± {_f(v['top1_precision_sd'])} | {_f(v['coverage'])} | "
                         f"{'yes' if v['top1_above_all_baselines'] else 'no'} |")
        cmp = rec.get("against_baseline")
        if cmp:
            a = cmp["all"]
            lines += ["", f"{n} against {baseline}: top 1 right in {a['b_correct']} views against {a['a_correct']} "
                      f"(only {n} {a['only_b']}, only {baseline} {a['only_a']}; exact McNemar p = "
                      f"{a['mcnemar_p']:.3g}); "
                      f"category-folds: {n} - {baseline} top-1 precision {a['mean_difference']:+.3f}, higher in "
                      f"{a['b_higher']}, lower in {a['b_lower']}, paired t-test p = {a['ttest_p']:.3g}"]
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sweep", action="append", required=True, help="NAME=SWEEP_DIR")
    ap.add_argument("--baseline", required=True)
    ap.add_argument("--default", help="the sweep that ran the default detector (the README's per-category table)")
    ap.add_argument("--clutter", help="the sweep that evaluated the default banks on cluttered test views without "
                    "background images (evaluate.test_images, evaluate.background=false): the README's third column")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    sweeps = dict(s.split("=", 1) for s in args.sweep)
    records = {n: sweep_record(Path(p)) for n, p in sweeps.items()}
    base = jobs(Path(sweeps[args.baseline]))
    for n, p in sweeps.items():
        if n != args.baseline:
            records[n]["against_baseline"] = compare_runs(base, jobs(Path(p)))
    args.out.mkdir(parents=True, exist_ok=True)
    for n, rec in records.items():
        save(waterfall_figure(rec["waterfall"], f"where the test views are lost: {n} ({rec['folds']} folds)"),
             args.out / f"waterfall_{n}.png")
    for flag in ("default", "clutter"):
        if getattr(args, flag) is not None and getattr(args, flag) not in records:
            ap.error(f"--{flag} {getattr(args, flag)}: not one of the sweeps {list(records)}")
    head = {"baseline": args.baseline, **({"default": args.default} if args.default else {}),
            **({"clutter": args.clutter} if args.clutter else {})}
    atomic_write_json(args.out / "detector.json", {**head, "sweeps": records})
    text = markdown(records, args.baseline)
    atomic_write_text(args.out / "detector.md", text + "\n")
    print(text)


if __name__ == "__main__":
    main()
