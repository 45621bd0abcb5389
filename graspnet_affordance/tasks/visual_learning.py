"""VisualLearningTask (seed §7.2): a PAS shape model per (grasp type, aspect cluster), filtered in two steps.

Training objects (leave-one-object-out, ``data.test_object``) learn the models from the grasp-region
fragments of both stereo images; the validation object filters them (step I: mean energy top-k; step
II: kappa threshold on validation matches labelled by the Appendix B assessment); the test object is
left for evaluation. The algorithms are in :mod:`graspnet_affordance.detection`; this task reads the
data set, calls them and writes ``<run_dir>/visual_learning``: ``bank.pt`` (a
:class:`~graspnet_affordance.detection.ShapeModelBank`, ``torch.load(weights_only=True)``), ``bank.json``
(summary) and ``figures/``.
"""

from __future__ import annotations

import csv
import dataclasses
import os
import time
from collections.abc import Sequence
from dataclasses import asdict

import numpy as np
import torch

from graspnet_affordance import geometry as G
from graspnet_affordance.data.folds import ObjectSplit, leave_one_object_out
from graspnet_affordance.data.images import read_view
from graspnet_affordance.detection import (
    PASConfig,
    ShapeModelBank,
    image_pas,
    train_window_classifiers,
)
from graspnet_affordance.detection.images import view_contours
from graspnet_affordance.detection.learning import (
    group_index,
    learn_models,
    step_one,
    step_two,
    validation_matches,
    validation_rows,
)
from graspnet_affordance.detection.settings import VisualSettings
from graspnet_affordance.errors import UserError
from graspnet_affordance.io import atomic_write_json
from graspnet_affordance.tasks.base import RunContext, log, progress
from graspnet_affordance.vision.contact import ColourModel
from graspnet_affordance.vision.shape_model import fragment_from_contours, fragment_window

STAGE = "visual_learning"


GRASP_TYPES = ("auto", "labels", "learned")


def check_grasp_types(mode) -> None:
    """``visual_learning.grasp_types``: one of :data:`GRASP_TYPES` (a one-line UserError otherwise)."""
    if mode not in GRASP_TYPES:
        raise UserError(f"visual_learning.grasp_types must be one of {GRASP_TYPES}, got {mode!r}")


def resolve_grasp_types(d, mode: str) -> str:
    """``visual_learning.grasp_types`` resolved for data set ``d``: ``labels`` or ``learned`` (``auto``: labels
    when every sample has a ``grasp_label``); a one-line UserError for an unknown mode or labels the data lacks."""
    check_grasp_types(mode)
    labelled = d.grasp_label is not None and bool((np.asarray(d.grasp_label).astype(str) != "").all())
    if mode == "auto":
        return "labels" if labelled else "learned"
    if mode == "labels" and not labelled:
        raise UserError("visual_learning.grasp_types=labels: the data set has no grasp_label column, or "
                        "empty cells in it (use visual_learning.grasp_types=learned)")
    return mode


def grasp_groups(ctx: RunContext, d, mode: str) -> tuple[np.ndarray | None, str]:
    """The visual stages' grasp types: (S,) ``category/type`` group per sample (None: the data set's
    ``category/grasp_label``) and the mode resolved (``auto``: labels when the data set has them).

    ``learned`` takes every sample's grasp type from the unified category models (seed §5.4,
    ``categorize/grasp_types.csv``; the categorisation must have finished): ``type<c>.<k>``,
    component k of found category c's model, under the data set's category (``category<c>`` without one).
    A label column with empty cells counts as absent.
    """
    mode = resolve_grasp_types(d, mode)
    if mode == "labels":
        return None, mode
    if not ctx.is_done("categorize"):
        raise UserError("visual_learning.grasp_types=learned reads the unified models' grasp types: run "
                        "task=categorize first (task=visual_learning and the pipeline do)")
    path = ctx.stage_dir("categorize") / "grasp_types.csv"
    with open(path, newline="", encoding="utf-8") as fh:
        assigned = {r["sample_id"]: (r["category"], r["grasp_type"]) for r in csv.DictReader(fh)}
    missing = [str(sid) for sid in d.sample_id if str(sid) not in assigned]
    if missing:
        raise UserError(f"{path}: no grasp type for {len(missing)} samples of this data set (first "
                        f"{missing[0]!r}): rerun task=categorize on it")
    found = [assigned[str(sid)] for sid in d.sample_id]
    cats = d.category.astype(str) if d.category is not None else [f"category{c}" for c, _ in found]
    # Type k of found category c: a category the clustering split keeps its parts' types apart.
    return np.array([f"{name}/type{c}.{k}" for name, (c, k) in zip(cats, found, strict=True)]), mode


def object_split(d, test_object: int) -> ObjectSplit:
    """Leave-one-object-out roles per category (:class:`~graspnet_affordance.data.folds.ObjectSplit`)."""
    if d.category is None:
        raise UserError("the visual stages split objects per category (leave one object out): the data set "
                        "needs a category column")
    cats: dict = {}
    for o, c in zip(d.object_id, d.category, strict=True):
        cats.setdefault(str(c), set()).add(str(o))
    return leave_one_object_out({c: sorted(v) for c, v in cats.items()}, test_object)


class ViewSource:
    """A data set's object images as the detection library reads them: PAS (cached, light form) and
    training fragments in the window learning uses."""

    def __init__(self, d, region_boxes: np.ndarray, s: VisualSettings, shadow: dict | None):
        self.d, self.boxes, self.s = d, region_boxes, s
        self.shadow = ColourModel.from_dict(shadow) if shadow and s.pas.suppress_shadow else None
        self.f_px = float(d.camera.P_left[0, 0])
        self._cache: dict = {}

    def contours(self, column: str, row: int):
        """PAS of an object image (``img_obj_left|right``); edge maps and chains are not kept."""
        if (column, row) not in self._cache:
            self._cache[(column, row)] = view_contours(self.d, column, row, self.s.pas, self.shadow).light()
        return self._cache[(column, row)]

    def _window(self, row: int) -> float | None:
        lc = self.s.learning
        z = None if self.d.obj_p is None else float(self.d.obj_p[row, 2])
        return lc.window_metres * self.f_px / z if lc.window_metres and z and z > 0 else None

    def fragment(self, row: int, view: int):
        """The training fragment of ``row`` in view 0 (left) or 1 (right): its grasp region in a window of
        ``window_metres`` at the object's depth (the widened box without object poses)."""
        lc = self.s.learning
        return fragment_from_contours(self.contours(f"img_obj_{('left', 'right')[view]}", row),
                                      self.boxes[row, view], context=lc.context, min_window=lc.min_window,
                                      window=self._window(row))

    def window_box(self, row: int, view: int) -> np.ndarray:
        """(4,) the window of :meth:`fragment` in the image, [x0, y0, x1, y1] pixels."""
        lc = self.s.learning
        box = self.boxes[row, view]
        half = fragment_window(box, lc.context, lc.min_window, self._window(row)) / 2
        centre = (box[:2] + box[2:]) / 2
        return np.concatenate([centre - half, centre + half])

    def background(self, row: int):
        """The PAS of the left background image of ``row``, nothing suppressed (a negative for the windows)."""
        key = ("img_bg_left", row)
        if key not in self._cache:
            pas = dataclasses.replace(self.s.pas, suppress_background=False, suppress_shadow=False)
            self._cache[key] = image_pas(read_view(self.d, "img_bg_left", row), None, pas).light()
        return self._cache[key]


class _Lazy(Sequence):
    """A sequence whose item k is ``fn(keys[k])``, computed when read."""

    def __init__(self, keys: list, fn):
        self.keys, self.fn = keys, fn

    def __len__(self) -> int:
        return len(self.keys)

    def __getitem__(self, k):
        return self.fn(self.keys[k])


def learn_windows(ctx: RunContext, views: ViewSource, bank: ShapeModelBank, train: set,
                  s: VisualSettings) -> ShapeModelBank:
    """The bank with a sliding-window classifier per model (``detection.hypotheses=window``): positives its
    fragments' windows, negatives other categories' training views and training backgrounds."""
    d = views.d
    rows = [r for r in range(len(d.object_id)) if d.object_id[r] in train and d.images["img_obj_left"][r] != ""]
    bg_rows = [r for r in rows if d.images["img_bg_left"][r] != ""] if "img_bg_left" in d.images else []
    positives, negatives, backgrounds = [], [], []
    for i in range(len(bank)):
        positives.append([(views.contours(f"img_obj_{('left', 'right')[v]}", r), views.window_box(r, v))
                          for r in bank.rows[i] for v in (0, 1) if np.isfinite(views.boxes[r, v]).all()])
        other = [r for r in rows if str(d.category[r]) != bank.category[i]]
        negatives.append(_Lazy(other, lambda r: views.contours("img_obj_left", r)))
        backgrounds.append(_Lazy(bg_rows, views.background))
    bar = progress(None, "visual_learning: window classifiers", bool(ctx.cfg.progress), total=len(bank))
    windows = train_window_classifiers(bank, positives, negatives, backgrounds, s.windows, s.detection,
                                       seed=int(ctx.cfg.seed), step=lambda: bar.update(1))
    bar.close()
    return bank.with_windows(windows)


def _shadow_model(d, pas: PASConfig) -> dict | None:
    if not pas.suppress_shadow:
        return None
    model = (d.meta.get("vision") or {}).get("shadow_model")
    if not model:
        log.warning("visual_learning.pas.suppress_shadow: the data set has no vision.shadow_model in its meta; "
                    "cast shadows are kept (background suppression only)")
    return model or None


def _camera_hand(d, rows) -> torch.Tensor:
    return G.quat_multiply(torch.as_tensor(d.obj_q[rows]), torch.as_tensor(d.hand_q[rows]))


def learn_bank(d, dm, views: ViewSource, train: set, s: VisualSettings, shadow: dict | None,
               show: bool = False) -> ShapeModelBank:
    """Codebooks and one model per (grasp type, aspect) cluster with enough training images, as a bank (``show``:
    progress bars for the training fragments' PAS and for the categories' models)."""
    clusters = [dataclasses.replace(c, rows=rows, boxes=dm.region_boxes[rows, 0]) for c in dm.clusters
                if len(rows := [int(r) for r in c.rows if d.object_id[r] in train]) >= s.learning.min_fragments]
    bar = progress(None, "visual_learning: training fragments", show, total=len(clusters))
    frags = []
    for c in clusters:
        frags.append([views.fragment(r, v) for r in c.rows for v in (0, 1) if np.isfinite(dm.region_boxes[r, v]).all()])
        bar.update(1)
    bar.close()
    bar = progress(None, "visual_learning: codebooks and shape models", show,
                   total=len({c.group.partition("/")[0] for c in clusters}))
    learned = learn_models(frags, [c.group for c in clusters], s.learning, step=lambda: bar.update(1))
    bar.close()
    src = [clusters[k] for k in learned.cluster]
    W, H = d.camera.image_size
    return ShapeModelBank.from_models(
        learned.models, [c.group for c in src], [c.cluster for c in src], [c.rows for c in src],
        [_camera_hand(d, c.rows) for c in src], [bool(dm.geometry.girdle[c.rows[0]]) for c in src],
        learned.codebooks, pas=s.pas, shadow_model=shadow, detection=s.detection, image_size=(int(W), int(H)))


def filter_bank(ctx: RunContext, dm, views: ViewSource, bank: ShapeModelBank, val: set, s: VisualSettings):
    """Step I, then step II on the validation object's images; the bank with both steps' results."""
    d = views.d
    keep1 = step_one(bank)
    test_index = {int(r): k for k, r in enumerate(dm.test_rows)}
    rows = {cat: validation_rows([int(r) for r in dm.test_rows if d.object_id[r] in val and str(d.category[r]) == cat],
                                 s.filtering.max_validation_images) for cat in bank.categories}
    bar = progress(None, "visual_learning: validation images", bool(ctx.cfg.progress),
                   total=sum(len(v) for v in rows.values()))
    matches = validation_matches(bank.to(ctx.device), keep1, rows, lambda r: views.contours("img_obj_left", r),
                                 lambda r: dm.ground_truth(test_index[r]), s.detection, s.assessment,
                                 step=lambda: bar.update(1))
    bar.close()
    sweep, keep2 = step_two(matches, keep1, s.filtering)
    return bank.with_filters(keep1, sweep.threshold, sweep.value, keep2), sweep


def bank_summary(bank: ShapeModelBank, split: ObjectSplit, s: VisualSettings) -> dict:
    """``bank.json``: model counts per filter step and grasp type, mean validation kappa, settings, split."""
    groups, gidx = group_index(bank)
    M = len(bank)

    def mean_kappa(keep):
        return float(bank.kappa[keep].mean()) if bool(keep.any()) else float("nan")

    counts = {g: {"learned": int((gidx == n).sum()), "after_energy": int((bank.kept_energy & (gidx == n)).sum()),
                  "after_kappa": int((bank.kept & (gidx == n)).sum())} for n, g in enumerate(groups)}
    return {"models_learned": M, "after_energy": int(bank.kept_energy.sum()), "after_kappa": int(bank.kept.sum()),
            "mean_validation_kappa": {"learned": mean_kappa(torch.ones(M, dtype=torch.bool)),
                                      "after_energy": mean_kappa(bank.kept_energy),
                                      "after_kappa": mean_kappa(bank.kept)},
            "per_grasp_type": counts, "settings": {k: asdict(v) for k, v in vars(s).items()}, "split": split.to_dict()}


def run_visual_learning(ctx: RunContext) -> dict:
    """Learn, filter and save the shape-model bank; returns the summary (also in done.json)."""
    from graspnet_affordance.detection.images import ImageDataModule

    started = time.time()
    s = VisualSettings.from_config(ctx.cfg)
    d = ctx.dataset()
    if "img_obj_left" not in d.images or not (np.asarray(d.images["img_obj_left"]) != "").any():
        raise UserError("visual_learning needs an imaged data set (run add_images / data with images)")
    split = object_split(d, int(ctx.cfg.data.test_object))
    shadow = _shadow_model(d, s.pas)
    groups, mode = grasp_groups(ctx, d, str(ctx.cfg.visual_learning.grasp_types))
    dm = ImageDataModule(d, groups=groups, workers=min(8, os.cpu_count() or 1),
                         bandwidth_unidirectional=s.aspects.bandwidth_unidirectional,
                         bandwidth_symmetric=s.aspects.bandwidth_symmetric,
                         orientation_free=s.assessment.orientation_free, progress=bool(ctx.cfg.progress))
    dm.setup()
    views = ViewSource(d, dm.region_boxes, s, shadow)
    train = split.objects("train")
    bank = learn_bank(d, dm, views, train, s, shadow, show=bool(ctx.cfg.progress))
    if s.detection.hypotheses == "window" and len(bank):
        bank = learn_windows(ctx, views, bank, train, s)
    bank, sweep = filter_bank(ctx, dm, views, bank, split.objects("val"), s)
    summary = {**bank_summary(bank, split, s), "grasp_types": mode}
    out = ctx.run_dir / STAGE
    bank.save(out / "bank.pt")
    atomic_write_json(out / "bank.json", summary)
    for g, c in summary["per_grasp_type"].items():
        for step, key in enumerate(("learned", "after_energy", "after_kappa")):
            ctx.writer.add_scalar(f"visual_learning_models/{g}", c[key], step)
    if len(bank):
        _pr_curves(ctx.writer, bank, sweep)
    if ctx.cfg.visual_learning.figures and len(bank):
        _figures(ctx, views, bank, sweep, s.filtering.measure, out / "figures")
    log.info("visual learning: %s", {k: summary[k] for k in ("models_learned", "after_energy", "after_kappa")})
    ctx.mark_done(STAGE, summary, started)
    return summary


def _model_panels(views: ViewSource, bank: ShapeModelBank, category: str) -> tuple[list[dict], list]:
    """Fig. 7.4's panels of one category: the lowest-energy model of each (grasp type, aspect), grasp types
    interleaved, at most 12, each over the first of its training images with a grasp region."""
    ids = sorted((i for i in range(len(bank)) if bank.category[i] == category),
                 key=lambda i: (bank.group[i], float(bank.mean_energy[i])))
    by_type: dict = {}
    for i in ids:
        by_type.setdefault(bank.group[i], []).append(i)
    order = [v[k] for k in range(max(len(v) for v in by_type.values())) for v in by_type.values() if k < len(v)]
    panels, frags = [], []
    for i in order[:12]:
        r = next((r for r in bank.rows[i] if np.isfinite(views.boxes[r, 0]).all()), None)
        if r is None:
            continue
        frags.append(views.fragment(r, 0))
        state = "kept" if bool(bank.kept[i]) else ("step II drop" if bool(bank.kept_energy[i]) else "step I drop")
        k = int(bank.point_mask[i].sum())
        panels.append({"image": read_view(views.d, "img_obj_left", r), "box": np.asarray(views.boxes[r, 0], float),
                       "unit": frags[-1].diagonal, "orientation": bank.orientation[i, :k].numpy(), "model": i,
                       "label": f"{bank.group[i].partition('/')[2]} a{bank.cluster[i]}\n"
                                f"E={float(bank.mean_energy[i]):.3f} {state}"})
    return panels, frags


def _pr_curves(writer, bank: ShapeModelBank, sweep) -> None:
    """Step II's threshold sweep as TensorBoard PR curves, one per grasp type: its models' validation counts
    pooled with every model's threshold at the same rank of its own sorted validation scores (T candidates)."""
    groups, gidx = group_index(bank)
    gidx = torch.as_tensor(gidx)
    for n, g in enumerate(groups):
        sel = gidx == n
        if not bool(sel.any()):
            continue
        tp, fp, fn, tn = (x[sel].sum(0) for x in (sweep.tp, sweep.fp, sweep.fn, sweep.tn))
        precision = torch.where(tp + fp > 0, tp / (tp + fp).clamp_min(1), torch.ones_like(tp))
        recall = tp / (tp + fn).clamp_min(1)
        writer.add_pr_curve_raw(f"visual_learning_pr/{g}", tp, fp, tn, fn, precision, recall, 0,
                                num_thresholds=len(tp))


def _figures(ctx: RunContext, views: ViewSource, bank: ShapeModelBank, sweep, measure: str, out) -> None:
    """Fig. 7.4 (models matched onto a training fragment, per category), Fig. 7.5 (criterion against
    threshold per grasp type), model counts per filter step: PNGs in ``out`` and in TensorBoard."""
    from graspnet_affordance import plots
    from graspnet_affordance.vision.shape_model import ShapeModelParams, match_onto

    w = ctx.writer
    params = ShapeModelParams(part_region=float(views.s.learning.part_region))
    for cat in bank.categories:
        panels, frags = _model_panels(views, bank, cat)
        pts = [bank.points[p["model"], : len(p["orientation"])] for p in panels]
        ori = [bank.orientation[p["model"], : len(p["orientation"])] for p in panels]
        for panel, matched in zip(panels, match_onto(pts, ori, frags, params), strict=True):
            panel["points"] = matched.numpy()
        fig = plots.shape_model_montage(panels, 4, f"{cat}: shape models matched onto a training image (green)")
        w.add_figure(f"visual_learning_models/{cat}", fig, 0, close=False)
        plots.save(fig, out / f"models_{cat}.png")
    groups, gidx = group_index(bank)
    for g, fig in plots.threshold_figures(sweep, groups, gidx, bank.kept_energy, bank.cluster, measure):
        w.add_figure(f"visual_learning_kappa/{g}", fig, 0, close=False)
        plots.save(fig, out / f"kappa_{g.replace('/', '__')}.png")
    fig = plots.model_counts_figure(groups, gidx, bank.kept_energy, bank.kept)
    w.add_figure("visual_learning/model_counts", fig, 0, close=False)
    plots.save(fig, out / "model_counts.png")


__all__ = ["run_visual_learning", "grasp_groups", "resolve_grasp_types", "object_split", "learn_bank", "filter_bank",
           "bank_summary", "ViewSource", "STAGE"]
