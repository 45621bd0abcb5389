"""Aggregate a Hydra multirun: every job's ``categorize/metrics.json`` into mean and std, and every job's
``evaluate/metrics.json`` into precision per category with t-tests (``evaluation.md``, ``evaluation.json``).

    graspnet-affordance -m task=categorize data.fold='range(10)' data.n_train_folds=3,6,9
    graspnet-affordance task=summarize summarize.sweep_dir=outputs/multirun/DATE/TIME

Jobs are grouped by ``data.n_train_folds`` (from each job's ``.hydra/config.yaml``);
the summary goes to ``<sweep_dir>/summary.json`` and ``summary.md`` and a plot of the
Rand and adjusted Rand index against the number of training folds (Fig. 6.17) to
``summary.png`` and TensorBoard.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from graspnet_affordance.artefacts import load_json
from graspnet_affordance.errors import UserError
from graspnet_affordance.evaluation.runs import read_fold_metrics
from graspnet_affordance.evaluation.summary import evaluation_markdown, summarise_folds
from graspnet_affordance.evaluation.waterfall import (
    add_waterfalls,
    log_waterfall,
    waterfall_figure,
    waterfall_markdown,
)
from graspnet_affordance.io import atomic_write_json, atomic_write_text
from graspnet_affordance.tasks.base import RunContext, log

KEYS = ("rand_index", "adjusted_rand_index", "categories_found", "grasp_type_ari_mean", "align_seconds")


def collect(sweep_dir: Path) -> list[dict]:
    jobs = []
    for metrics in sorted(Path(sweep_dir).glob("*/categorize/metrics.json")):
        job = metrics.parent.parent
        cfg_path = job / ".hydra" / "config.yaml"
        cfg = yaml.safe_load(cfg_path.read_text()) if cfg_path.is_file() else {}
        data = cfg.get("data", {})
        jobs.append({"job": job.name, "fold": data.get("fold"), "n_train_folds": data.get("n_train_folds"),
                     **load_json(metrics, "categorize")})
    return jobs


def summarise_jobs(jobs: list[dict]) -> dict:
    groups: dict = {}
    for j in jobs:
        groups.setdefault(j["n_train_folds"], []).append(j)
    out = {}
    for n, js in sorted(groups.items(), key=lambda kv: (kv[0] is None, kv[0])):
        row = {"jobs": len(js), "folds": sorted(j["fold"] for j in js if j["fold"] is not None)}
        for k in KEYS:
            v = [j[k] for j in js if isinstance(j.get(k), (int, float))]
            if v:
                row[k] = {"mean": float(np.mean(v)), "std": float(np.std(v)), "min": float(np.min(v))}
        out[str(n)] = row
    return out


def summarise_evaluation(sweep_dir: Path) -> dict | None:
    """The leave-one-object-out folds' ``evaluate/metrics.json``: precision per category and measure (mean,
    std over folds) and Fig. 8.32's paired one-sided t-tests (:func:`~graspnet_affordance.evaluation.summary.
    summarise_folds`: top 1 against each random baseline, Bonferroni over the category's three tests and, as a
    second column, over all; top 1 against top 2, 3, all), written to ``evaluation.json`` and ``evaluation.md``;
    None where the sweep has no evaluation."""
    from graspnet_affordance.tasks.evaluate import BASELINES, TOP

    folds = read_fold_metrics(sweep_dir)
    if not folds:
        return None
    summary = summarise_folds(folds, TOP, BASELINES)
    out = summary.record()
    waterfalls = fold_waterfalls(sweep_dir)
    text = evaluation_markdown(summary, TOP, BASELINES)
    if waterfalls:
        out["waterfall"] = add_waterfalls(waterfalls)
        out["waterfall_folds"] = len(waterfalls)
        out["orientation_of_location_right_top1"] = orientation_share(sweep_dir)
        text += "\n\n" + waterfall_markdown(out["waterfall"], f"Where the test views are lost, {len(waterfalls)} folds")
        from graspnet_affordance.plots import save

        save(waterfall_figure(out["waterfall"], f"where the test views are lost ({len(waterfalls)} folds)"),
             Path(sweep_dir) / "waterfall.png")
    atomic_write_json(Path(sweep_dir) / "evaluation.json", out)
    atomic_write_text(Path(sweep_dir) / "evaluation.md", text + "\n")
    log.info("%s", text)
    return out


def _fold_metrics(sweep_dir: Path) -> list[dict]:
    return [load_json(p, "evaluate") for p in sorted(Path(sweep_dir).glob("*/evaluate/metrics.json"))]


def fold_waterfalls(sweep_dir: Path) -> list[dict]:
    """The waterfall of every fold's ``evaluate/metrics.json`` that has one (folds evaluated before it: none)."""
    return [m["waterfall"] for m in _fold_metrics(sweep_dir) if "waterfall" in m]


def orientation_share(sweep_dir: Path) -> dict:
    """Over the folds: the top-1 hypotheses right by location, and those of them whose hand orientation passes too,
    per model grasp type and pooled (``all``)."""
    out: dict = {}
    for m in _fold_metrics(sweep_dir):
        for g, v in (m.get("hand_orientation") or {}).get("top1_location_right", {}).items():
            for key in (g, "all"):
                n, k = out.get(key, (0, 0))
                out[key] = (n + v["views"], k + v["orientation_right"])
    return {g: {"views": n, "orientation_right": k, "share": k / n if n else None} for g, (n, k) in sorted(out.items())}


def run_summarize(ctx: RunContext) -> dict:
    sweep = ctx.cfg.summarize.sweep_dir
    if not sweep:
        raise UserError("task=summarize needs summarize.sweep_dir=PATH (a multirun directory)")
    sweep = Path(sweep)
    jobs = collect(sweep)
    evaluation = summarise_evaluation(sweep)
    if not jobs and evaluation is None:
        raise UserError(f"{sweep}: no */categorize/metrics.json or */evaluate/metrics.json found "
                        "(is it a multirun of task=categorize or task=evaluate?)")
    if evaluation is not None and "waterfall" in evaluation:
        log_waterfall(ctx.writer, evaluation["waterfall"], "summary/waterfall")
    if not jobs:
        return {"evaluation": evaluation}
    summary = summarise_jobs(jobs)
    atomic_write_json(sweep / "summary.json", {"groups": summary, "jobs": jobs})
    lines = ["| training folds | jobs | Rand index | adjusted Rand index | categories found |", "|---|---|---|---|---|"]
    for n, r in summary.items():
        def cell(k, r=r):
            return f"{r[k]['mean']:.3f} ± {r[k]['std']:.3f}" if k in r else "-"
        lines.append(f"| {n} | {r['jobs']} | {cell('rand_index')} | {cell('adjusted_rand_index')} | "
                     f"{cell('categories_found')} |")
    text = "\n".join(lines)
    atomic_write_text(sweep / "summary.md", text + "\n")
    log.info("%s", text)
    numeric = [(int(n), r) for n, r in summary.items() if n != "None" and "rand_index" in r]
    if numeric:
        from graspnet_affordance.plots import errorbar_figure, save

        xs = [n for n, _ in numeric]
        series = {k: ([r[k]["mean"] for _, r in numeric], [r[k]["std"] for _, r in numeric])
                  for k in ("rand_index", "adjusted_rand_index") if all(k in r for _, r in numeric)}
        fig = errorbar_figure(xs, series, "training folds", "index", "categorisation vs training folds")
        ctx.writer.add_figure("summary/categorisation_vs_training_folds", fig, 0)
        fig = errorbar_figure(xs, series, "training folds", "index", "categorisation vs training folds")
        save(fig, sweep / "summary.png")
    return summary
