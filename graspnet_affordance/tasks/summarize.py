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
    std over folds) and paired one-sided t-tests of Top-1 against each random baseline, Bonferroni-adjusted
    over all (category, baseline) tests (scipy.stats.ttest_rel, ``alternative="greater"``)."""
    from scipy import stats

    from graspnet_affordance.tasks.evaluate import BASELINES, TOP

    runs = []
    for path in sorted(Path(sweep_dir).glob("*/evaluate/metrics.json")):
        cfg_path = path.parent.parent / ".hydra" / "config.yaml"
        cfg = yaml.safe_load(cfg_path.read_text()) if cfg_path.is_file() else {}
        runs.append({"job": path.parent.parent.name, "test_object": cfg.get("data", {}).get("test_object"),
                     **load_json(path, "evaluate")})
    if not runs:
        return None
    cats = sorted({c for r in runs for c in r["categories"]})
    table, tests = {}, []
    for c in cats:
        per = {n: [r["categories"].get(c, {}).get(n, {}).get("precision", float("nan")) for r in runs]
               for n in (*TOP, *BASELINES)}
        table[c] = {n: {"mean": float(np.nanmean(v)) if np.isfinite(v).any() else float("nan"),
                        "std": float(np.nanstd(v)) if np.isfinite(v).any() else float("nan"), "folds": v}
                    for n, v in per.items()}
        for b in BASELINES:
            a, z = np.asarray(per["top1"], float), np.asarray(per[b], float)
            ok = np.isfinite(a) & np.isfinite(z)
            p = float(stats.ttest_rel(a[ok], z[ok], alternative="greater").pvalue) if ok.sum() >= 2 and np.any(
                a[ok] != z[ok]) else float("nan")
            tests.append({"category": c, "baseline": b, "folds": int(ok.sum()), "p": p})
    m = _bonferroni(tests)
    # Fig. 8.32's other tests, as the seed makes them: top 1 lower than top 2, top 3 and top all (paired
    # one-sided t-tests over the folds, Bonferroni over the three per category: alpha 0.05 / 3 = 0.017), and top 3
    # lower than top all (unadjusted); per category and over every (category, fold) pair of all categories
    pairs = [("top1", "top2"), ("top1", "top3"), ("top1", "top_all"), ("top3", "top_all")]
    rank_tests = []
    for c in [*cats, "(all)"]:
        for lo, hi in pairs:
            a, z = [], []
            for k in (cats if c == "(all)" else [c]):
                x, y = np.asarray(table[k][lo]["folds"], float), np.asarray(table[k][hi]["folds"], float)
                ok = np.isfinite(x) & np.isfinite(y)
                a, z = a + x[ok].tolist(), z + y[ok].tolist()
            a, z = np.asarray(a), np.asarray(z)
            p = _paired_p(a, z, "less")
            rank_tests.append({"category": c, "lower": lo, "higher": hi, "pairs": len(a), "p": p,
                               "mean_difference": float(np.mean(a - z)) if len(a) else float("nan"),
                               "p_bonferroni": min(1.0, 3 * p) if lo == "top1" and np.isfinite(p) else p})
    for t in rank_tests:
        t["significant_0.05"] = bool(t["p_bonferroni"] < 0.05) if np.isfinite(t["p"]) else False
    out = {"folds": len(runs), "precision": table, "tests": tests, "rank_tests": rank_tests}
    atomic_write_json(Path(sweep_dir) / "evaluation.json", out)
    fmt = lambda d: "-" if d["mean"] != d["mean"] else f"{d['mean']:.2f} ± {d['std']:.2f}"  # noqa: E731
    names = (*BASELINES, *TOP)
    lines = [f"Precision over {len(runs)} leave-one-object-out folds (mean ± std)", "",
             "| category | " + " | ".join(n.replace("_", " ") for n in names) + " |", "|---" * (len(names) + 1) + "|"]
    lines += [f"| {c} | " + " | ".join(fmt(table[c][n]) for n in names) + " |" for c in cats]
    lines += ["", "Top 1 > baseline, paired one-sided t-test over the folds, Bonferroni over "
              f"{m} tests:", "", "| category | baseline | folds | p | p (Bonferroni) |", "|---|---|---|---|---|"]
    lines += [f"| {t['category']} | {t['baseline']} | {t['folds']} | {t['p']:.3g} | {t['p_bonferroni']:.3g} |"
              for t in tests]
    lines += ["", "Top 1 lower than top 2, 3, all and top 3 lower than top all, paired one-sided t-tests (per "
              "category over the folds; (all): over every category's folds); top 1's three tests Bonferroni-adjusted "
              "(x 3), top 3 against top all not:", "",
              "| category | lower | higher | pairs | mean difference | p | p (adjusted) |", "|---" * 7 + "|"]
    lines += [f"| {t['category']} | {t['lower'].replace('_', ' ')} | {t['higher'].replace('_', ' ')} | {t['pairs']} | "
              f"{t['mean_difference']:.3f} | {t['p']:.3g} | {t['p_bonferroni']:.3g} |" for t in rank_tests]
    atomic_write_text(Path(sweep_dir) / "evaluation.md", "\n".join(lines) + "\n")
    log.info("%s", "\n".join(lines))
    return out


def _paired_p(a: np.ndarray, z: np.ndarray, alternative: str = "two-sided") -> float:
    """Paired t-test p (scipy.stats.ttest_rel; NaN with fewer than two pairs or no difference at all)."""
    from scipy import stats

    if len(a) < 2 or not np.any(a != z):
        return float("nan")
    return float(stats.ttest_rel(a, z, alternative=alternative).pvalue)


def _bonferroni(tests: list[dict]) -> int:
    """Adds ``p_bonferroni`` and ``significant_0.05`` to each test; returns the number of finite tests."""
    m = sum(1 for t in tests if np.isfinite(t["p"]))
    for t in tests:
        t["p_bonferroni"] = min(1.0, t["p"] * m) if np.isfinite(t["p"]) else float("nan")
        t["significant_0.05"] = bool(t["p_bonferroni"] < 0.05) if np.isfinite(t["p"]) else False
    return m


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
