"""Where the test views are lost: the detector's stages as a waterfall of view counts, per category and pooled.

Each row counts the test views that still have what the row names (the rows after ``views`` need not be subsets
of each other, but in practice each loses views to the next):

=======================  ===========================================================================================
row                      a view counts when
=======================  ===========================================================================================
``views``                it is a test view
``seed_on_region``       some seed TPS-RPM started from (a Hough peak or a window, of any model matched) puts the
                         model's grasp-region box on a ground-truth grasp region in the left image (IoU > 0.2)
``kept_seed_on_region``  such a seed is the one some model's match came from (seed pruning kept it)
``covered``              some hypothesis is above its model's t* (rate of coverage's numerator)
``location_any``         some such hypothesis has its boxes right in both images (Algorithm 9 on the boxes alone)
``correct_any``          some such hypothesis is right by Algorithm 9 (Top all)
``top1_location``        the top-1 hypothesis has its boxes right in both images
``top1_correct``         the top-1 hypothesis is right by Algorithm 9 (Top 1's TP)
=======================  ===========================================================================================

:func:`view_stages` reads one view's record (``images.csv``'s row as ``task=evaluate`` writes it);
:func:`waterfall` counts records, :func:`add_waterfalls` sums folds, :func:`waterfall_markdown` and
:func:`waterfall_figure` show one, :func:`log_waterfall` puts it in TensorBoard.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from graspnet_affordance.evaluation.assessment import CORRECT

__all__ = ["WATERFALL", "LABELS", "POOLED", "view_stages", "waterfall", "add_waterfalls", "waterfall_markdown",
           "waterfall_figure", "log_waterfall"]

WATERFALL = ("views", "seed_on_region", "kept_seed_on_region", "covered", "location_any", "correct_any",
             "top1_location", "top1_correct")
LABELS = {
    "views": "test views",
    "seed_on_region": "a seed on a grasp region (left, IoU > 0.2)",
    "kept_seed_on_region": "... that TPS-RPM kept",
    "covered": "a hypothesis above its t* (coverage)",
    "location_any": "some hypothesis right by location (both images)",
    "correct_any": "some hypothesis right by Algorithm 9 (top all)",
    "top1_location": "top 1 right by location",
    "top1_correct": "top 1 right by Algorithm 9",
}
POOLED = "all"


def _flag(value) -> bool:
    """A record's 0/1 cell (int, bool, or its CSV text; empty or absent: False)."""
    return str(value).strip() in ("1", "True", "true")


def view_stages(record: dict) -> tuple[bool, ...]:
    """Which of :data:`WATERFALL`'s rows one view counts in, from its record: ``seed_hit``, ``kept_seed_hit``,
    ``location_any``, ``top1_location`` (0/1), ``hypotheses`` (kept hypotheses), ``top_all`` and ``top1``
    (Algorithm 9's verdicts; absent or empty without a hypothesis)."""
    covered = int(record.get("hypotheses") or 0) > 0
    verdict = lambda k: covered and str(record.get(k, "")) not in ("", "None") and int(record[k]) == CORRECT  # noqa: E731
    return (True, _flag(record.get("seed_hit")), _flag(record.get("kept_seed_hit")), covered,
            covered and _flag(record.get("location_any")), verdict("top_all"),
            covered and _flag(record.get("top1_location")), verdict("top1"))


def waterfall(records: Iterable[dict]) -> dict[str, dict[str, int]]:
    """{category: {row: views}} for every category of ``records`` (sorted), then :data:`POOLED` over all."""
    counts: dict[str, np.ndarray] = {}
    for rec in records:
        row = np.array(view_stages(rec), int)
        counts[str(rec["category"])] = counts.get(str(rec["category"]), 0) + row
    out = {c: dict(zip(WATERFALL, map(int, counts[c]), strict=True)) for c in sorted(counts)}
    total = sum(counts.values()) if counts else np.zeros(len(WATERFALL), int)
    out[POOLED] = dict(zip(WATERFALL, map(int, total), strict=True))
    return out


def add_waterfalls(folds: Sequence[dict[str, dict[str, int]]]) -> dict[str, dict[str, int]]:
    """Several folds' :func:`waterfall` s summed per category (a category missing in a fold counts 0 there); the
    pooled row last."""
    cats = sorted({c for w in folds for c in w if c != POOLED})
    out = {c: {r: sum(int(w.get(c, {}).get(r, 0)) for w in folds) for r in WATERFALL} for c in cats}
    out[POOLED] = {r: sum(out[c][r] for c in cats) for r in WATERFALL}
    return out


def waterfall_markdown(w: dict[str, dict[str, int]], title: str = "Where the test views are lost") -> str:
    """A table of a waterfall: one row per stage, one column per category and pooled, each cell the views (and,
    in the pooled column, their share of all views)."""
    cats = list(w)
    lines = [f"{title} (views per category; seeds and boxes against the ground-truth grasp regions)", "",
             "| stage | " + " | ".join(c.replace("_", " ") for c in cats) + " |", "|---" * (len(cats) + 1) + "|"]
    n = max(1, w[POOLED]["views"]) if POOLED in w else 1
    for r in WATERFALL:
        cells = [str(w[c][r]) if c != POOLED else f"{w[c][r]} ({100 * w[c][r] / n:.0f} %)" for c in cats]
        lines.append(f"| {LABELS[r]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def waterfall_figure(w: dict[str, dict[str, int]], title: str = "where the test views are lost"):
    """Each category's (and the pooled) share of its views left after each stage, one line per category."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9.0, 4.2))
    x = np.arange(len(WATERFALL))
    for c, row in w.items():
        n = max(1, row["views"])
        share = [row[r] / n for r in WATERFALL]
        ax.plot(x, share, marker="o", lw=2.5 if c == POOLED else 1.0, color="k" if c == POOLED else None,
                label=f"{c} ({row['views']})")
    ax.set_xticks(x, [LABELS[r].replace(" (", "\n(") for r in WATERFALL], rotation=30, ha="right", fontsize=7)
    ax.set_ylabel("share of the category's test views")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6, ncol=2, loc="upper right")
    ax.set_title(title)
    fig.tight_layout()
    return fig


def log_waterfall(writer, w: dict[str, dict[str, int]], tag: str = "evaluate/waterfall") -> None:
    """The waterfall in TensorBoard: the pooled views per stage as one chart (step: the stage's index in
    :data:`WATERFALL`), the figure and the table (text)."""
    for k, r in enumerate(WATERFALL):
        writer.add_scalar(tag, w[POOLED][r], k)
    writer.add_figure(f"{tag}_figure", waterfall_figure(w), 0)
    writer.add_text(tag, "\n".join(f"    {k}: {r}" for k, r in enumerate(WATERFALL)) + "\n\n" + waterfall_markdown(w))
