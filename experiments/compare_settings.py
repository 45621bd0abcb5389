"""Two settings of the visual stages compared on the same folds: is B's top 1 better than A's?

    python experiments/compare_settings.py --a RUN_A0 RUN_A1 ... --b RUN_B0 RUN_B1 ... --out OUT

``--a`` and ``--b`` are evaluation run directories (``<run>/evaluate/images.csv``), one per fold, in the same
fold order: the k-th run of each must have evaluated the same test views (checked by ``sample_id``). Used for
Table 8.1's rows (the seed's parameter value against this project's), e.g. the codebook threshold:

    for f in 0 1 2 3 4; do graspnet-affordance task=pipeline 'task.stages=[visual_learning,evaluate]' \\
        data=directory data.root=DATASET data.test_object=$f \\
        visual_learning.learning.codebook_threshold=4.0 hydra.run.dir=outputs/cb4/$f; done

Writes ``OUT/compare.json`` and ``OUT/compare.md`` and prints the latter:

* per category, pooled over the folds: views whose top 1 is correct / views with a top 1, for A and B, and the
  mean over the folds of the top-1 precision (the README's measure);
* per view, paired: the views only A gets right against those only B gets right, with the exact two-sided
  McNemar test (a binomial test of one count given their sum), pooled and per category;
* per category-fold, paired: B's top-1 precision minus A's, over the category-folds where both have a
  top 1, with a two-sided paired t-test.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np
from scipy import stats

from graspnet_affordance.io import atomic_write_json, atomic_write_text

CORRECT = "0"  # assessment.CORRECT as images.csv writes it; an empty cell: no hypothesis


def read_views(run: Path) -> dict[str, tuple[str, str]]:
    """``sample_id`` -> (category, top-1 verdict cell) of one evaluation run."""
    path = Path(run) / "evaluate" / "images.csv"
    if not path.is_file():
        raise SystemExit(f"{run}: no evaluate/images.csv (not a finished evaluation run)")
    with open(path, newline="") as f:
        return {r["sample_id"]: (r["category"], r["top1"]) for r in csv.DictReader(f)}


def mcnemar(only_a: int, only_b: int) -> float:
    """Exact two-sided McNemar p-value: the discordant pairs' split under a fair coin."""
    n = only_a + only_b
    return float(stats.binomtest(only_b, n, 0.5).pvalue) if n else float("nan")


def compare(runs_a: list[Path], runs_b: list[Path]) -> dict:
    """The comparison's numbers (see the module docstring) for paired lists of run directories."""
    if len(runs_a) != len(runs_b) or not runs_a:
        raise SystemExit(f"--a and --b need the same number of runs (one per fold), got {len(runs_a)} and "
                         f"{len(runs_b)}")
    pooled: dict[str, dict] = {}
    fold_pairs: list[tuple[str, int, float, float]] = []
    for k, (ra, rb) in enumerate(zip(runs_a, runs_b)):
        va, vb = read_views(ra), read_views(rb)
        if set(va) != set(vb):
            raise SystemExit(f"fold {k}: {ra} and {rb} evaluated different views ({len(set(va) ^ set(vb))} differ)")
        per_fold: dict[str, list[int]] = {}
        for sid, (cat, ta) in va.items():
            tb = vb[sid][1]
            p = pooled.setdefault(cat, {"views": 0, "a_correct": 0, "a_matched": 0, "b_correct": 0, "b_matched": 0,
                                        "only_a": 0, "only_b": 0})
            ca, cb = ta == CORRECT, tb == CORRECT
            p["views"] += 1
            p["a_correct"] += ca
            p["b_correct"] += cb
            p["a_matched"] += ta != ""
            p["b_matched"] += tb != ""
            p["only_a"] += ca and not cb
            p["only_b"] += cb and not ca
            f = per_fold.setdefault(cat, [0, 0, 0, 0])
            f[0] += ca
            f[1] += ta != ""
            f[2] += cb
            f[3] += tb != ""
        for cat, (a_tp, a_n, b_tp, b_n) in sorted(per_fold.items()):
            fold_pairs.append((cat, k, a_tp / a_n if a_n else float("nan"), b_tp / b_n if b_n else float("nan")))
    cats = sorted(pooled)
    out: dict = {"folds": len(runs_a), "a": [str(r) for r in runs_a], "b": [str(r) for r in runs_b],
                 "categories": {}}
    for cat in cats:
        p = pooled[cat]
        pa = [a for c, _, a, b in fold_pairs if c == cat and a == a]
        pb = [b for c, _, a, b in fold_pairs if c == cat and b == b]
        out["categories"][cat] = {**p, "a_mean_precision": float(np.mean(pa)) if pa else float("nan"),
                                  "b_mean_precision": float(np.mean(pb)) if pb else float("nan"),
                                  "mcnemar_p": mcnemar(p["only_a"], p["only_b"])}
    total = {key: sum(pooled[c][key] for c in cats) for key in next(iter(pooled.values()))} if cats else {}
    both = [(a, b) for _, _, a, b in fold_pairs if a == a and b == b]
    diff = np.array([b - a for a, b in both])
    t_p = float(stats.ttest_rel([b for _, b in both], [a for a, _ in both]).pvalue) if len(both) > 1 and diff.std() \
        else float("nan")
    means = {s: [m[f"{s}_mean_precision"] for m in out["categories"].values()
                 if m[f"{s}_mean_precision"] == m[f"{s}_mean_precision"]] for s in "ab"}
    out["all"] = {**total, "mcnemar_p": mcnemar(total.get("only_a", 0), total.get("only_b", 0)),
                  **{f"{s}_mean_precision": float(np.mean(v)) if v else float("nan") for s, v in means.items()},
                  "category_folds": len(both), "mean_difference": float(diff.mean()) if len(both) else float("nan"),
                  "b_higher": int((diff > 0).sum()), "b_lower": int((diff < 0).sum()), "ttest_p": t_p}
    return out


def markdown(res: dict) -> str:
    def f(x: float) -> str:
        return "-" if x != x else f"{x:.2f}"

    lines = [f"A: {' '.join(res['a'])}", "", f"B: {' '.join(res['b'])}", "",
             f"Top 1 over {res['folds']} folds: correct / views with a top 1 (pooled), mean over the folds of the "
             "top-1 precision, and the views only A or only B gets right (exact McNemar, two-sided)", "",
             "| category | views | A correct / matched | B correct / matched | A mean precision | B mean precision | "
             "only A | only B | McNemar p |", "|---|---|---|---|---|---|---|---|---|"]
    for cat, m in [*res["categories"].items(), ("all", res["all"])]:
        lines.append(f"| {cat} | {m['views']} | {m['a_correct']} / {m['a_matched']} | {m['b_correct']} / "
                     f"{m['b_matched']} | {f(m['a_mean_precision'])} | {f(m['b_mean_precision'])} | {m['only_a']} | "
                     f"{m['only_b']} | {m['mcnemar_p']:.3g} |")
    a = res["all"]
    lines += ["", f"Per category-fold (both with a top 1, {a['category_folds']} pairs): B - A top-1 precision "
              f"{a['mean_difference']:+.3f} on average, B higher in {a['b_higher']}, lower in {a['b_lower']}; "
              f"paired t-test (two-sided) p = {a['ttest_p']:.3g}", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--a", nargs="+", type=Path, required=True, help="evaluation runs of setting A, one per fold")
    ap.add_argument("--b", nargs="+", type=Path, required=True, help="evaluation runs of setting B, same folds")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    res = compare(args.a, args.b)
    args.out.mkdir(parents=True, exist_ok=True)
    text = markdown(res)
    atomic_write_json(args.out / "compare.json", res)
    atomic_write_text(args.out / "compare.md", text)
    print(text)


if __name__ == "__main__":
    main()
