"""Table 7.1 on a data set: the four detectors (Hough or sliding-window seeds x independent or joint stereo),
each evaluated per leave-one-object-out fold, summarised from the runs' ``evaluate/metrics.json``.

The runs of variant ``<seeds>_<stereo>`` and fold ``k`` live in ``<out>/<seeds>_<stereo>/<k>``
(:func:`variant_run`); :func:`variant_table` reads the finished ones, :func:`variants_markdown` writes the
table.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

__all__ = ["VARIANTS", "SEED_TABLE", "variant_name", "variant_run", "finished", "variant_table", "variants_markdown"]

VARIANTS = [("hough", "independent"), ("hough", "joint"), ("window", "independent"), ("window", "joint")]
SEED_TABLE = {  # seed Table 7.1, single / stereo, share of correct matches on 82 images of novel mugs
    "hough": {"mug": (0.78, 0.80), "handle": (0.28, 0.22), "top": (0.11, 0.24)},
    "window": {"mug": (0.73, 0.76), "handle": (0.40, 0.70), "top": (0.48, 0.74)},
}


def variant_name(hypotheses: str, stereo: str) -> str:
    """The variant's name, e.g. ``hough_joint``."""
    return f"{hypotheses}_{stereo}"


def variant_run(out: Path, hypotheses: str, stereo: str, fold: int) -> Path:
    """Where a variant's fold runs: ``<out>/<name>/<fold>``."""
    return Path(out) / variant_name(hypotheses, stereo) / str(fold)


def finished(run: Path) -> bool:
    """Whether the run's evaluation finished (``evaluate/done.json``)."""
    return (Path(run) / "evaluate" / "done.json").is_file()


def _row(runs: list[Path]) -> dict:
    metrics = [json.loads((r / "evaluate" / "metrics.json").read_text()) for r in runs]
    tp = sum(c["top1"]["tp"] for m in metrics for c in m["categories"].values())
    views = sum(c["top1"]["images"] for m in metrics for c in m["categories"].values())
    per_cat: dict = {}
    for m in metrics:
        for cat, c in m["categories"].items():
            if c["top1"]["tp"] + c["top1"]["fp"]:
                per_cat.setdefault(cat, []).append(c["top1"]["precision"])
    return {
        "folds": [int(r.name) for r in runs], "views": views, "top1_correct": tp,
        "share_correct_top1": tp / views if views else float("nan"),
        "precision_top1": {c: {"mean": float(np.mean(v)), "std": float(np.std(v)), "folds": len(v)}
                           for c, v in sorted(per_cat.items())},
        "seconds_per_stereo_pair": float(np.mean([m["seconds_per_view"] for m in metrics])),
    }


def variant_table(out: Path, folds: Sequence[int]) -> dict:
    """Per variant with a finished fold (in :data:`VARIANTS`' order): its ``folds``, ``views`` and
    ``top1_correct`` summed over them, ``share_correct_top1``, ``precision_top1`` per category (mean and SD over
    the folds where the category has a top 1, and their number) and ``seconds_per_stereo_pair`` (mean over the
    folds)."""
    table = {}
    for h, s in VARIANTS:
        runs = [variant_run(out, h, s, f) for f in folds if finished(variant_run(out, h, s, f))]
        if runs:
            table[variant_name(h, s)] = _row(runs)
    return table


def variants_markdown(table: dict) -> str:
    """``table71.md``: one row per variant, the top-1 precision per category as mean ± SD."""
    cats = sorted({c for v in table.values() for c in v["precision_top1"]})
    lines = ["| variant | folds | views | top 1 correct (share of views) | s per stereo pair | "
             + " | ".join(cats) + " |", "|---" * (5 + len(cats)) + "|"]
    for name, v in table.items():
        cells = [f"{v['precision_top1'][c]['mean']:.2f} ± {v['precision_top1'][c]['std']:.2f}"
                 if c in v["precision_top1"] else "-" for c in cats]
        lines.append(f"| {name.replace('_', ', ')} | {len(v['folds'])} | {v['views']} | {v['top1_correct']} "
                     f"({v['share_correct_top1']:.3f}) | {v['seconds_per_stereo_pair']:.2f} | " + " | ".join(cells)
                     + " |")
    return "\n".join(lines) + "\n"
