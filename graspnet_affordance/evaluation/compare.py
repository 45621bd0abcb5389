"""Two settings of the visual stages compared on the same folds: is B's top 1 better than A's? (Table 8.1's rows)

:func:`compare_runs` takes two lists of evaluation run directories, one per fold in the same fold order (the
k-th run of each must have evaluated the same test views, by ``sample_id``), and gives

* per category, pooled over the folds: views whose top 1 is correct / views with a top 1, for A and B, and the
  mean over the folds of the top-1 precision;
* per view, paired: the views only A gets right against those only B gets right, with the exact two-sided
  McNemar test, pooled and per category;
* per category-fold, paired: B's top-1 precision minus A's over the category-folds where both have a top 1,
  with a two-sided paired t-test.

:func:`compare_markdown` writes the record as ``compare.md``'s text.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import NamedTuple

import numpy as np

from graspnet_affordance.errors import UserError
from graspnet_affordance.evaluation.assessment import CORRECT
from graspnet_affordance.evaluation.runs import NO_HYPOTHESIS, read_views
from graspnet_affordance.evaluation.stats import mcnemar_exact_p, paired_t_p

__all__ = ["PairedCounts", "FoldPrecision", "top1_by_sample", "compare_runs", "compare_markdown"]


@dataclass
class PairedCounts:
    """One category's views pooled over the folds: ``views``; A's and B's correct top 1 and views with a top 1
    (``matched``); the views only A (``only_a``) and only B (``only_b``) gets right."""

    views: int = 0
    a_correct: int = 0
    a_matched: int = 0
    b_correct: int = 0
    b_matched: int = 0
    only_a: int = 0
    only_b: int = 0

    def add(self, a: int, b: int) -> None:
        """One view with A's and B's top-1 verdicts (``NO_HYPOTHESIS``: none)."""
        ca, cb = a == CORRECT, b == CORRECT
        self.views += 1
        self.a_correct += ca
        self.b_correct += cb
        self.a_matched += a != NO_HYPOTHESIS
        self.b_matched += b != NO_HYPOTHESIS
        self.only_a += ca and not cb
        self.only_b += cb and not ca


class FoldPrecision(NamedTuple):
    """A and B's top-1 precision on one category of one fold (NaN where the setting has no top 1 there)."""

    category: str
    fold: int
    a: float
    b: float


def top1_by_sample(run: str | Path) -> dict[str, tuple[str, int]]:
    """``sample_id`` -> (category, top-1 verdict or ``NO_HYPOTHESIS``) of one evaluation run."""
    v = read_views(run)
    return {str(s): (str(c), int(t)) for s, c, t in zip(v.sample_id, v.category, v.top[:, 0], strict=True)}


def _fold(k: int, va: dict, vb: dict, pooled: dict[str, PairedCounts]) -> list[FoldPrecision]:
    """Adds fold ``k``'s views to ``pooled``; the fold's per-category precisions (categories sorted)."""
    per_fold: dict[str, list[int]] = {}
    for sid, (cat, ta) in va.items():
        tb = vb[sid][1]
        pooled.setdefault(cat, PairedCounts()).add(ta, tb)
        f = per_fold.setdefault(cat, [0, 0, 0, 0])  # A correct, A with a top 1, B correct, B with a top 1
        f[0] += ta == CORRECT
        f[1] += ta != NO_HYPOTHESIS
        f[2] += tb == CORRECT
        f[3] += tb != NO_HYPOTHESIS
    return [FoldPrecision(cat, k, a_tp / a_n if a_n else float("nan"), b_tp / b_n if b_n else float("nan"))
            for cat, (a_tp, a_n, b_tp, b_n) in sorted(per_fold.items())]


def _paired_folds(pairs: list[FoldPrecision]) -> dict:
    """B - A over the category-folds where both have a top 1, with the two-sided paired t-test."""
    both = [(p.a, p.b) for p in pairs if p.a == p.a and p.b == p.b]
    diff = np.array([b - a for a, b in both])
    t_p = paired_t_p(np.array([b for _, b in both]), np.array([a for a, _ in both])) \
        if len(both) > 1 and diff.std() else float("nan")
    return {"category_folds": len(both), "mean_difference": float(diff.mean()) if len(both) else float("nan"),
            "b_higher": int((diff > 0).sum()), "b_lower": int((diff < 0).sum()), "ttest_p": t_p}


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else float("nan")


def compare_runs(runs_a: Sequence[str | Path], runs_b: Sequence[str | Path]) -> dict:
    """The comparison's record (``compare.json``; see the module docstring) of paired lists of run directories:
    ``folds``, ``a``, ``b``, ``categories`` (per category :class:`PairedCounts`' fields, ``a_mean_precision``,
    ``b_mean_precision``, ``mcnemar_p``) and ``all`` (the same summed, and the category-fold t-test). A
    UserError where the lists differ in length or a fold's runs evaluated different views."""
    if len(runs_a) != len(runs_b) or not runs_a:
        raise UserError(f"--a and --b need the same number of runs (one per fold), got {len(runs_a)} and "
                        f"{len(runs_b)}")
    pooled: dict[str, PairedCounts] = {}
    fold_pairs: list[FoldPrecision] = []
    for k, (ra, rb) in enumerate(zip(runs_a, runs_b)):
        va, vb = top1_by_sample(ra), top1_by_sample(rb)
        if set(va) != set(vb):
            raise UserError(f"fold {k}: {ra} and {rb} evaluated different views ({len(set(va) ^ set(vb))} differ)")
        fold_pairs += _fold(k, va, vb, pooled)
    cats = sorted(pooled)
    out: dict = {"folds": len(runs_a), "a": [str(r) for r in runs_a], "b": [str(r) for r in runs_b],
                 "categories": {}}
    for cat in cats:
        p = pooled[cat]
        pa = [f.a for f in fold_pairs if f.category == cat and f.a == f.a]
        pb = [f.b for f in fold_pairs if f.category == cat and f.b == f.b]
        out["categories"][cat] = {**asdict(p), "a_mean_precision": _mean(pa), "b_mean_precision": _mean(pb),
                                  "mcnemar_p": mcnemar_exact_p(p.only_a, p.only_b)}
    total = {f.name: sum(getattr(pooled[c], f.name) for c in cats) for f in fields(PairedCounts)} if cats else {}
    means = {s: [m[f"{s}_mean_precision"] for m in out["categories"].values()
                 if m[f"{s}_mean_precision"] == m[f"{s}_mean_precision"]] for s in "ab"}
    out["all"] = {**total, "mcnemar_p": mcnemar_exact_p(total.get("only_a", 0), total.get("only_b", 0)),
                  **{f"{s}_mean_precision": _mean(v) for s, v in means.items()}, **_paired_folds(fold_pairs)}
    return out


def compare_markdown(res: dict) -> str:
    """``compare.md``: the runs, the per-category table (pooled counts, mean precisions, McNemar) and the
    category-fold t-test, from :func:`compare_runs`' record."""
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

