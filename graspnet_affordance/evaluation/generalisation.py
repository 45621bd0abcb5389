"""Which category's models find which category's grasps (seed Figs. 8.33-8.57), and match-against-all against
match-within-class (Figs. 8.58-8.59), from evaluation runs' per-view records (:class:`~.runs.Views`).

* :func:`category_matrix` - test-view category (rows) against the category of the model ranked first
  (columns): the views in each cell and how many of them have a correct top 1 (Algorithm 9 against the view's
  own ground truth: a mug's handle model can be right on a watering can's);
* :func:`top1_precision` - per category, correct / views with a top 1;
* :func:`require_match_all` - that a run matched every view against every model (``evaluate.match=all``);
* :func:`generalisation_markdown` - both as ``generalisation.md``.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from graspnet_affordance.errors import UserError
from graspnet_affordance.evaluation.assessment import CORRECT
from graspnet_affordance.evaluation.runs import NO_HYPOTHESIS, Views, evaluation_settings

__all__ = ["CategoryMatrix", "category_matrix", "top1_precision", "require_match_all", "generalisation_markdown"]


class CategoryMatrix(NamedTuple):
    """Views by (view category, top-1 model category).

    Fields:
        view_categories: the R rows, sorted; model_categories: the C columns, sorted (every view category too).
        views: R x C lists, the views whose top-1 model is of the column's category; correct: R x C lists,
            those of them whose top 1 is correct.
    """

    view_categories: list[str]
    model_categories: list[str]
    views: list[list[int]]
    correct: list[list[int]]

    def record(self) -> dict:
        """The JSON record: the four fields by name."""
        return dict(zip(self._fields, self, strict=True))


def category_matrix(views: Views) -> CategoryMatrix:
    """Counts and correct top-1 matches per (view category, top-1 model category); views without a top-1
    model are left out."""
    rows = views.categories()
    cols = sorted({str(g).split("/")[0] for g in views.top1_group if g} | set(rows))
    n = np.zeros((len(rows), len(cols)), int)
    ok = np.zeros_like(n)
    for cat, group, top in zip(views.category, views.top1_group, views.top[:, 0], strict=True):
        if not group:
            continue
        i, j = rows.index(str(cat)), cols.index(str(group).split("/")[0])
        n[i, j] += 1
        ok[i, j] += int(top) == CORRECT
    return CategoryMatrix(rows, cols, n.tolist(), ok.tolist())


def top1_precision(views: Views) -> dict[str, float]:
    """Top-1 precision per category (sorted): correct / views with a top 1 (NaN where none has)."""
    out = {}
    for cat in views.categories():
        top = views.top[(views.category == cat) & (views.top[:, 0] != NO_HYPOTHESIS), 0]
        out[cat] = float(np.mean([int(v) == CORRECT for v in top])) if len(top) else float("nan")
    return out


def require_match_all(run: str | Path) -> None:
    """A UserError unless the run was evaluated with ``evaluate.match=all``."""
    match = evaluation_settings(run).get("match")
    if match != "all":
        raise UserError(f"{run}: evaluated with evaluate.match={match}, not all")


def generalisation_markdown(m: CategoryMatrix, against_all: dict, within: dict | None) -> str:
    """``generalisation.md``: the matrix (correct / views per cell) and per category the top-1 precision
    matched against all and within the class (``within`` None: not given)."""
    cols = m.model_categories
    lines = ["Views whose top-1 model is of each category (columns), correct / views:", "",
             "| view \\ model | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for i, r in enumerate(m.view_categories):
        cells = [f"{m.correct[i][j]}/{m.views[i][j]}" if m.views[i][j] else "" for j in range(len(cols))]
        lines.append(f"| {r} | " + " | ".join(cells) + " |")
    lines += ["", "| category | top-1 precision, against all | within its class |", "|---|---|---|"]
    fmt = lambda v: "-" if v != v else f"{v:.2f}"  # noqa: E731
    for c, v in against_all.items():
        lines.append(f"| {c} | {fmt(v)} | {fmt(within.get(c, float('nan'))) if within else '-'} |")
    return "\n".join(lines) + "\n"
