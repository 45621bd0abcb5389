"""An evaluation run's records as typed columns, and a sweep's per-fold metrics.

* :func:`read_views` - ``<run>/evaluate/images.csv`` (one row per test view) as :class:`Views`;
* :func:`read_matches` - ``<run>/evaluate/matches.csv`` (every recorded hypothesis) as :class:`Matches`;
* :func:`load_evaluation` - both, for the curves over one threshold (a run recorded with
  ``evaluate.matches=all``), as :class:`EvaluationRecords`;
* :func:`bank_filtering` - step II's filtering settings of a run's bank (its kappa threshold and measure);
* :func:`read_fold_metrics` - every job's ``evaluate/metrics.json`` of a sweep, as :class:`FoldMetrics`;
* :func:`json_finite` - NaN and infinities as None, for JSON artefacts read by other tools.

A run's files are what ``task=evaluate`` writes; a missing file is a
:class:`~graspnet_affordance.errors.UserError` whose message says which and what to run.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from graspnet_affordance.errors import UserError

__all__ = ["Views", "Matches", "EvaluationRecords", "BankFiltering", "FoldMetrics", "NO_HYPOTHESIS", "read_csv",
           "views_from_rows", "matches_from_rows", "read_views", "read_matches", "load_evaluation",
           "evaluation_settings", "bank_filtering", "read_fold_metrics", "json_finite"]

NO_HYPOTHESIS = -1  # a Top N cell of images.csv left empty: the view has no hypothesis above its model's t*


class Views(NamedTuple):
    """A run's test views (``images.csv``), V of them in the file's order.

    Fields:
        row: (V,) int, the view's data-set row (matches.csv's ``row``).
        sample_id, category, group: (V,) str; ``group`` the view's own grasp type (``category/label``).
        top: (V, 3) int, the verdict of Top 1, 2 and 3 (``assessment.CORRECT``, ``WRONG``, ...), and
            :data:`NO_HYPOTHESIS` where the cell is empty or the column absent.
        top1_group: (V,) str, the grasp type of the top-1 hypothesis's model ("" none or absent).
        elevation_deg, azimuth_deg: (V,) float, the camera's direction seen from the object (NaN where not
            recorded).
        gt_types, gt_own: per view the grasp types with a ground-truth box in both images and those whose box is
            the view's own grasp region (tuples of names); None where images.csv has no such column.
    """

    row: np.ndarray
    sample_id: np.ndarray
    category: np.ndarray
    group: np.ndarray
    top: np.ndarray
    top1_group: np.ndarray
    elevation_deg: np.ndarray
    azimuth_deg: np.ndarray
    gt_types: tuple[tuple[str, ...], ...] | None
    gt_own: tuple[tuple[str, ...], ...] | None

    def categories(self) -> list[str]:
        """The views' categories, sorted."""
        return sorted({str(c) for c in self.category})

    def rows_of(self, category: str, mask: np.ndarray | None = None) -> np.ndarray:
        """The distinct rows (sorted) of the views of ``category`` (and ``mask`` (V,), where given)."""
        sel = self.category == category
        return np.unique(self.row[sel if mask is None else sel & mask])


class Matches(NamedTuple):
    """Every recorded hypothesis of a run's test views (``matches.csv``), H of them in the file's order.

    Fields:
        row: (H,) int, the view (Views.row); rank: (H,) int, its rank within the view (0 best).
        model_group: (H,) str, the grasp type of the hypothesis's model.
        left_score: (H,) float, what the model's threshold is compared with; threshold: (H,) float, the model's
            t* (NaN: never passes).
        kept: (H,) bool, counted by the run's Top N (a kept model's match above its t*).
        verdict: (H,) int, Algorithm 9's verdict in both images.
        location: (H,) int, the verdict of the boxes alone (any hand orientation), or None where the column is
            absent.
        model_kept: (H,) bool, whether the model passed both of step II's filters (all True where the column is
            absent: a ``models=kept`` run records those alone).
        kappa: (H,) float, the model's kappa (NaN where empty), or None where the column is absent.
    """

    row: np.ndarray
    rank: np.ndarray
    model_group: np.ndarray
    left_score: np.ndarray
    threshold: np.ndarray
    kept: np.ndarray
    verdict: np.ndarray
    location: np.ndarray | None
    model_kept: np.ndarray
    kappa: np.ndarray | None


class EvaluationRecords(NamedTuple):
    """One evaluation run's records: its views and its matches."""

    views: Views
    matches: Matches


class BankFiltering(NamedTuple):
    """Step II's filtering of a run's bank: ``kappa_threshold`` (None where not recorded) and ``measure``
    (``kappa`` where not recorded)."""

    kappa_threshold: float | None
    measure: str


class FoldMetrics(NamedTuple):
    """One job of a sweep: its directory name, ``data.test_object`` (None where not configured) and its
    ``evaluate/metrics.json`` ``categories`` (per category per measure ``tp``, ``fp``, ``precision``, ...)."""

    job: str
    test_object: Any
    categories: dict


def read_csv(path: Path) -> tuple[list[str], list[dict]]:
    """(header, rows as dicts of cells) of a CSV file."""
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
        return list(reader.fieldnames or []), rows


def _column(rows: list[dict], fields: list[str], name: str, parse, default) -> np.ndarray:
    """One column of ``rows`` parsed cell by cell (``default`` for every row where the column is absent)."""
    if name not in fields:
        return np.array([default] * len(rows))
    return np.array([parse(r[name]) for r in rows])


def _float(cell: str) -> float:
    return float(cell) if cell != "" else math.nan


def _verdict(cell: str) -> int:
    return int(cell) if cell != "" else NO_HYPOTHESIS


def _names(rows: list[dict], fields: list[str], name: str) -> tuple[tuple[str, ...], ...] | None:
    return tuple(tuple(r[name].split(";")) for r in rows) if name in fields else None


def views_from_rows(fields: list[str], rows: list[dict]) -> Views:
    """:class:`Views` from images.csv's header and rows (cells as strings)."""
    text = lambda name: np.array([r.get(name, "") for r in rows], dtype=str) if rows else np.zeros(0, str)  # noqa: E731
    top = np.stack([_column(rows, fields, f"top{n}", _verdict, NO_HYPOTHESIS) for n in (1, 2, 3)], -1) \
        if rows else np.zeros((0, 3), int)
    return Views(np.array([int(r["row"]) for r in rows], int), text("sample_id"), text("category"), text("group"),
                 top.astype(int), text("top1_group"),
                 _column(rows, fields, "view_elevation_deg", _float, math.nan).astype(float),
                 _column(rows, fields, "view_azimuth_deg", _float, math.nan).astype(float),
                 _names(rows, fields, "gt_types"), _names(rows, fields, "gt_own"))


def matches_from_rows(fields: list[str], rows: list[dict]) -> Matches:
    """:class:`Matches` from matches.csv's header and rows (cells as strings)."""
    num = lambda name, parse, dtype: np.array([parse(r[name]) for r in rows], dtype)  # noqa: E731
    return Matches(num("row", int, int), num("rank", int, int),
                   np.array([r["model_group"] for r in rows], dtype=str) if rows else np.zeros(0, str),
                   num("left_score", float, float), num("threshold", float, float),
                   num("kept", lambda c: c == "1", bool), num("verdict", int, int),
                   num("location", int, int) if "location" in fields else None,
                   _column(rows, fields, "model_kept", lambda c: c == "1", True).astype(bool),
                   num("kappa", _float, float) if "kappa" in fields else None)


def read_views(run: str | Path) -> Views:
    """``<run>/evaluate/images.csv`` as :class:`Views`; a UserError where the run has none."""
    path = Path(run) / "evaluate" / "images.csv"
    if not path.is_file():
        raise UserError(f"{run}: no evaluate/images.csv (not a finished evaluation run)")
    return views_from_rows(*read_csv(path))


def read_matches(run: str | Path) -> Matches:
    """``<run>/evaluate/matches.csv`` as :class:`Matches`."""
    return matches_from_rows(*read_csv(Path(run) / "evaluate" / "matches.csv"))


def evaluation_settings(run: str | Path) -> dict:
    """The ``evaluate`` settings a run recorded in ``evaluate/metrics.json`` (empty where none)."""
    metrics = json.loads((Path(run) / "evaluate" / "metrics.json").read_text())
    return metrics.get("settings", {}).get("evaluate", {})


def load_evaluation(run: str | Path) -> EvaluationRecords:
    """The views and matches of a finished evaluation that recorded every match (``evaluate.matches=all``, so
    that curves over a uniform threshold reach below each model's t*); a UserError naming what is missing."""
    ev = Path(run) / "evaluate"
    for name in ("images.csv", "matches.csv", "metrics.json"):
        if not (ev / name).is_file():
            raise UserError(f"error: {ev / name} missing: run task=evaluate first (with evaluate.matches=all)")
    settings = evaluation_settings(run)
    if settings.get("matches") != "all":
        raise UserError(f"error: {ev} recorded only the matches above each model's t* (evaluate.matches="
                        f"{settings.get('matches')}); rerun the evaluation with evaluate.matches=all")
    return EvaluationRecords(views_from_rows(*read_csv(ev / "images.csv")), read_matches(run))


def bank_filtering(run: str | Path) -> BankFiltering:
    """Step II's filtering settings of the run's bank: the first ``visual_learning/bank.json`` along the run
    and the runs it took finished stages from (``from_run``)."""
    from graspnet_affordance.artefacts import run_chain

    for r in run_chain(run):
        path = r / "visual_learning" / "bank.json"
        if path.is_file():
            f = json.loads(path.read_text()).get("settings", {}).get("filtering", {})
            return BankFiltering(float(f["kappa_threshold"]) if "kappa_threshold" in f else None,
                                 str(f.get("measure", "kappa")))
    return BankFiltering(None, "kappa")


def read_fold_metrics(sweep_dir: str | Path) -> list[FoldMetrics]:
    """Every job's ``evaluate/metrics.json`` under a sweep directory (``*/evaluate/metrics.json``, sorted by
    path), with the job's ``data.test_object`` from its ``.hydra/config.yaml``."""
    import yaml

    from graspnet_affordance.artefacts import load_json

    folds = []
    for path in sorted(Path(sweep_dir).glob("*/evaluate/metrics.json")):
        cfg_path = path.parent.parent / ".hydra" / "config.yaml"
        cfg = yaml.safe_load(cfg_path.read_text()) if cfg_path.is_file() else {}
        metrics = load_json(path, "evaluate")
        folds.append(FoldMetrics(path.parent.parent.name, cfg.get("data", {}).get("test_object"),
                                 metrics["categories"]))
    return folds


def json_finite(obj):
    """``obj`` (nested dicts, lists, floats) with NaN and infinities as None (JSON has neither)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [json_finite(v) for v in obj]
    return obj
