"""VisualLearningTask (seed §7.2): a PAS shape model per (grasp type, aspect cluster), filtered in two steps.

Training objects (leave-one-object-out, ``data.test_object``) learn the models from
the grasp-region fragments of both stereo images; the validation object filters
them (step I: mean energy top-k; step II: kappa threshold on validation matches
labelled by the Appendix B assessment); the test object is left for evaluation.
Artefacts in ``<run_dir>/visual_learning``: ``bank.pt`` (plain tensors and lists,
``torch.load(weights_only=True)``) and ``bank.json`` (summary).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import asdict
from typing import NamedTuple

import numpy as np
import torch

from graspnet_affordance import geometry as G
from graspnet_affordance.assessment import CORRECT, WRONG, assess_against
from graspnet_affordance.config import EvaluateConfig, VisualLearningConfig
from graspnet_affordance.data.folds import leave_one_object_out
from graspnet_affordance.errors import UserError
from graspnet_affordance.io import atomic_json_and_torch
from graspnet_affordance.matching.hough import HoughGrid, HoughHypotheses, hough_hypotheses
from graspnet_affordance.matching.tps import scaled_system, tps_system
from graspnet_affordance.matching.tps_rpm import AnnealState, TPSRPMConfig, tps_rpm
from graspnet_affordance.tasks.base import RunContext, log, progress
from graspnet_affordance.vision.codebook import learn_codebook, soft_assign
from graspnet_affordance.vision.contact import ColourModel, read_rgb, suppress_background
from graspnet_affordance.vision.filtering import energy_filter, sweep_thresholds
from graspnet_affordance.vision.pas import extract_pas
from graspnet_affordance.vision.shape_model import (
    ShapeModelParams,
    deformation_at_scale,
    fragment_from_contours,
    learn_shape_models,
    match_onto,
    sample_segments,
)

STAGE = "visual_learning"
# The task's options are the fields of VisualLearningConfig (one source of defaults for the CLI and the API).
DEFAULTS = asdict(VisualLearningConfig())
# PAS extraction on the 320 x 240 renders: objects span 40-80 pixels, so thresholds and lengths are lower
# than extract_pas' defaults (its defaults find a handful of segments on an object).
PAS_OPTIONS = {k: DEFAULTS[k] for k in ("low", "high", "sigma", "min_length", "min_link_edgels")}
MATCH_OPTIONS = ("max_anisotropy", "prune_after", "keep_seeds", "max_box_shift")  # options of match_bank


def match_options(opts: dict) -> dict:
    """The :func:`match_bank` keywords in a visual-learning options dict (defaults where missing)."""
    return {k: opts.get(k, DEFAULTS[k]) for k in MATCH_OPTIONS}


DETECT = dict(t_init=0.05, t_final=0.002, anneal_rate=0.85, orientation_weight=1.0)


def _camera_hand(d, rows):
    return G.quat_multiply(torch.as_tensor(d.obj_q[rows]), torch.as_tensor(d.hand_q[rows]))


def object_split(d, test_object: int) -> dict:
    """Leave-one-object-out roles per category: ``{category: {"train", "val", "test"}}`` (object ids)."""
    cats: dict = {}
    for o, c in zip(d.object_id, d.category, strict=True):
        cats.setdefault(str(c), set()).add(str(o))
    return leave_one_object_out({c: sorted(v) for c, v in cats.items()}, test_object)


def object_contours(d, col: str, i: int, opts: dict):
    """PAS of the object image ``col`` (``img_obj_left|right``) of row i, its triplet's background suppressed
    where ``opts["suppress_background"]``, with the PAS settings in ``opts`` (keys of :data:`PAS_OPTIONS`)."""
    img = read_rgb(d.image_path(col, i), d.sample_id[i], col)
    if opts.get("suppress_background", True):
        bg = col.replace("img_obj_", "img_bg_")
        img = suppress_background(img, read_rgb(d.image_path(bg, i), d.sample_id[i], bg), shadow=shadow_model(opts))
    return extract_pas(img, **{k: opts.get(k, v) for k, v in PAS_OPTIONS.items()})


def shadow_model(opts: dict) -> ColourModel | None:
    """The shadow colour model background suppression uses: ``opts["shadow_model"]`` (a
    :meth:`ColourModel.to_dict`, put there from the data set's ``vision.shadow_model`` when
    ``suppress_shadow`` is on, and saved with the bank's options), else None."""
    m = opts.get("shadow_model") if opts.get("suppress_shadow", False) else None
    return ColourModel.from_dict(m) if m else None


class BankMatch(NamedTuple):
    """Best match per model: score (M,) (-inf without a hypothesis), region box (M, 4), warped model points
    (M, K, 2), and the seed it came from: centre (M, 2) and scale (M,) pixels (a model without any Hough
    peak keeps its first seed's placement, unmatched, with score -inf). ``seed_boxes`` (M, H, 4):
    the model's region box at every seed's placement before matching, NaN for invalid seeds (what the
    hypotheses alone would propose; for diagnosing the seeding step)."""

    score: torch.Tensor
    box: torch.Tensor
    warped: torch.Tensor
    seed_centre: torch.Tensor
    seed_scale: torch.Tensor
    seed_boxes: torch.Tensor


class _Annealed(NamedTuple):
    """What :func:`match_bank` keeps of a TPS-RPM run: score (B,), affine (B, 3, 2), warped (B, K, 2), state."""

    score: torch.Tensor
    affine: torch.Tensor
    warped: torch.Tensor
    state: AnnealState


def match_bank(models: list[dict], contours, book, hypotheses: int = 3, scale_range: tuple | None = (0.7, 1.4),
               seeds: tuple | None = None, dtype: torch.dtype = torch.float32,
               max_anisotropy: float = DEFAULTS["max_anisotropy"], prune_after: float = DEFAULTS["prune_after"],
               keep_seeds: int = DEFAULTS["keep_seeds"], max_box_shift: float = DEFAULTS["max_box_shift"]) -> BankMatch:
    """Best match of every model in one image: Hough seeds, then TPS-RPM for all (model, seed) pairs at once.

    ``contours``: the image's :class:`ImageContours` or its :meth:`~ImageContours.light` form (segments, PAS
    and image size are all that is read).

    ``scale_range``: the Hough scales searched, relative to the models' training window diagonals (the
    camera sees the table from a known distance); ``None`` searches 8 to 400 pixels.
    ``seeds``: ``(centre (M, H, 2), scale (M, H))`` placements to match from instead of Hough voting
    (e.g. along the epipolar line of a match in the other image).
    ``max_anisotropy``: TPS-RPM's bound on the singular-value ratio of each match's linear part (0: off).
    ``dtype``: of the matching (float32 by default: about half the time of float64 and the same best
    match on the benchmark's views, BENCHMARKS.md); the result is float64 either way.
    ``prune_after``, ``keep_seeds``: coarse-to-fine seed pruning: all seeds are annealed over the first
    ``prune_after`` of the temperatures (a fraction; 0: no pruning), then only each model's
    ``keep_seeds`` best (by the matching score there) are annealed to the end.
    ``max_box_shift``: how far the match's region box may move from where its seed placed it, as a
    fraction of the seed's scale (``inf``: follow the fit). The box is the model's region carried by the
    fit's affine part, an extrapolation from the model's points; on held-out views that move was
    unreliable (docs/shape_models.md: the seed's placement hit the region more often than the fitted box).
    """
    if not 0 <= prune_after < 1 or keep_seeds < 1:
        raise ValueError(f"need 0 <= prune_after < 1 and keep_seeds >= 1, got {prune_after}, {keep_seeds}")
    if not max_box_shift >= 0:
        raise ValueError(f"max_box_shift: expected >= 0 (a fraction of the seed scale), got {max_box_shift}")
    M = len(models)
    pas = contours.pas
    dt = dtype
    K = max(len(m["points"]) for m in models)
    Q = max(len(m["part_type"]) for m in models)
    pts = torch.zeros(M, K, 2, dtype=dt)
    ori = torch.zeros(M, K, dtype=dt)
    pmask = torch.zeros(M, K, dtype=torch.bool)
    ppos, pscale = torch.zeros(M, Q, 2, dtype=dt), torch.ones(M, Q, dtype=dt)
    ptype, pw, qmask = torch.zeros(M, Q, dtype=torch.long), torch.zeros(M, Q, dtype=dt), torch.zeros(M, Q, dtype=bool)
    P = 6 + 2 * K
    qd = max(m["deformation_basis"].shape[1] for m in models)
    dmean, dbasis = torch.zeros(M, P, dtype=dt), torch.zeros(M, P, qd, dtype=dt)
    for i, m in enumerate(models):  # padding ragged models into one batch
        k, q = len(m["points"]), len(m["part_type"])
        pts[i, :k], ori[i, :k], pmask[i, :k] = m["points"].to(dt), m["orientation"].to(dt), True
        ppos[i, :q], pscale[i, :q], ptype[i, :q], pw[i, :q], qmask[i, :q] = (
            m["part_pos"].to(dt), m["part_scale"].to(dt), m["part_type"], m["part_weight"].to(dt), True)
        idx = torch.cat([torch.arange(6), 6 + torch.arange(2 * k)])
        dmean[i, idx] = m["deformation_mean"].to(dt)
        dbasis[i, idx, : m["deformation_basis"].shape[1]] = m["deformation_basis"].to(dt)
    if len(contours.segments.back) == 0 or (len(pas) == 0 and seeds is None):
        f64 = torch.float64
        return BankMatch(torch.full((M,), -np.inf, dtype=f64), torch.zeros(M, 4, dtype=f64), pts.to(f64),
                         torch.zeros(M, 2, dtype=f64), torch.ones(M, dtype=f64),
                         torch.full((M, 0, 4), np.nan, dtype=f64))
    h, w = contours.shape
    if scale_range is None:
        grid = HoughGrid(w, h, bin_xy=8.0, scale_min=8.0, scale_max=400.0)
    else:
        diag = [float(m["box_diagonal"]) for m in models]
        grid = HoughGrid(w, h, bin_xy=4.0, scale_min=scale_range[0] * min(diag), scale_max=scale_range[1] * max(diag),
                         bin_log_scale=0.1)
    if seeds is not None:
        sc, ss = (torch.as_tensor(x, dtype=dt) for x in seeds)
        hyp = HoughHypotheses(sc, ss, torch.zeros_like(ss), torch.ones_like(ss), torch.ones_like(ss, dtype=torch.bool))
        hypotheses = ss.shape[1]
    else:
        hyp = hough_hypotheses(ppos, pscale, ptype, torch.as_tensor(pas.location, dtype=dt),
                               torch.as_tensor(pas.scale, dtype=dt), soft_assign(book, pas.descriptor).to(dt), grid,
                               image_strength=torch.as_tensor(pas.strength, dtype=dt), model_weight=pw,
                               model_mask=qmask, top_k=hypotheses)
    seg_pts, seg_ori = sample_segments(contours.segments.back, contours.segments.front, 4)
    scene = torch.as_tensor(seg_pts.reshape(-1, 2), dtype=dt)
    sori = torch.as_tensor(np.repeat(seg_ori, 4), dtype=dt)
    H = hypotheses
    centre, scale = hyp.centre.reshape(-1, 2), hyp.scale.reshape(-1)
    model_of = torch.arange(M).repeat_interleave(H)
    # Scene per seed: the edgel points inside the seed's box enlarged by 30 %, at most 300 of them.
    lo = centre - 0.5 * scale[:, None]
    inside = ((scene[None] >= lo[:, None]) & (scene[None] <= (lo + scale[:, None])[:, None])).all(-1)
    # One random order of the image's points, shared by every seed: a seed's scene does not depend on the
    # other models or seeds in the batch.
    rank = torch.rand(len(scene), generator=torch.Generator().manual_seed(0), dtype=dt) + inside.to(dt)
    sel = rank.topk(min(300, len(scene)), dim=1).indices
    smask = inside.gather(1, sel) & hyp.valid.reshape(-1, 1)
    smask[:, 0] |= ~smask.any(1)  # an empty scene still needs one (outlier) point
    placed_centre = centre + scale[:, None] * (pts[model_of] * pmask[model_of, :, None]).sum(1) / pmask[
        model_of].sum(1, keepdim=True)
    dm, db = deformation_at_scale(dmean[model_of], dbasis[model_of], scale)
    valid = hyp.valid.reshape(-1)
    # One TPS eigendecomposition per model, shared by its seeds (the system scales with the placement).
    w = pmask.unsqueeze(-1).to(dt)
    centred = (pts - (pts * w).sum(1, keepdim=True) / w.sum(1, keepdim=True)) * w  # (M, K, 2)
    systems = tps_system(centred, pmask)

    def anneal_rows(rows, n, steps, state):  # TPS-RPM on the (model, seed) problems ``rows``, n scene points
        return tps_rpm(pts[model_of[rows]], scene[sel[rows, :n]], pmask[model_of[rows]], smask[rows, :n],
                       (placed_centre[rows], scale[rows]), model_orientation=ori[model_of[rows]],
                       scene_orientation=sori[sel[rows, :n]], deformation=(dm[rows], db[rows]), steps=steps,
                       state=state, system=scaled_system(systems, model_of[rows], scale[rows]),
                       max_anisotropy=max_anisotropy, **DETECT)

    def anneal(rows, steps=None, state=None):
        """TPS-RPM on the problems ``rows``; those of invalid seeds (a model with fewer Hough peaks than H)
        are skipped (their score is -inf either way) and keep the seed's placement."""
        B = len(rows)
        v0 = scale[rows, None, None] * centred[model_of[rows]]
        ident = torch.eye(3, dtype=dt)[:, 1:].expand(B, 3, 2)
        out = _Annealed(torch.full((B,), -np.inf, dtype=dt), ident.clone(),
                        (placed_centre[rows, None] + v0) * w[model_of[rows]],
                        AnnealState(torch.zeros(B, K, dtype=dt), torch.zeros(B, sel.shape[1], dtype=dt), v0,
                                    ident.clone(), torch.zeros_like(v0)))
        live = torch.nonzero(valid[rows]).squeeze(1)
        if len(live):
            # Only the columns of ``sel`` that some problem uses (inside points rank first, so a prefix about
            # as wide as the largest scene among them): padded columns cost as much as real ones.
            n = int(smask[rows[live]].any(0).nonzero().max()) + 1
            st = None if state is None else state.select(live)._replace(g=state.g[live, :n])
            res = anneal_rows(rows[live], n, steps, st)
            out.score[live] = res.score
            for x, y in zip((*out[1:3], *out.state), (res.affine, res.warped, *res.state), strict=True):
                x[live, : y.shape[1]] = y  # g (B, n) fills the first n columns; the rest stay 0 (masked points)
        return out

    kept = torch.arange(M * H).view(M, H)  # (M, kept seeds) problem indices
    n_temp = len(TPSRPMConfig(**DETECT).temperatures)
    k = round(prune_after * n_temp)
    if keep_seeds < H and 0 < k < n_temp:
        first = anneal(kept.reshape(-1), slice(0, k))
        top = first.score.view(M, H).topk(keep_seeds, 1).indices  # (M, keep_seeds)
        kept = kept.gather(1, top)
        res = anneal(kept.reshape(-1), slice(k, None), first.state.select(kept.reshape(-1)))
    else:
        res = anneal(kept.reshape(-1))
    score = res.score.view(M, kept.shape[1])
    j = score.argmax(1)
    b = kept.gather(1, j[:, None]).squeeze(1)  # the best problem of each model
    rb = torch.arange(M) * kept.shape[1] + j  # ... its row in ``res``
    # The match's grasp region: the model's region box placed by the seed, then moved and scaled by the
    # affine part of the fitted TPS (its centre through the affine map, its size by sqrt |det A|). The warp
    # is left out: the region's corners can lie away from the model's points, where a TPS extrapolates badly.
    region = torch.stack([m["region"].to(dt) for m in models])[model_of]  # (M·H, 4)
    seed_mid = centre + scale[:, None] * (region[:, :2] + region[:, 2:]) / 2  # (M·H, 2) pixels
    seed_half = scale[:, None] * (region[:, 2:] - region[:, :2]) / 2
    A = res.affine[rb]  # (M, 3, 2) in image coordinates: x -> A[0] + x A[1:]
    mid = A[:, 0] + (seed_mid[b].unsqueeze(1) @ A[:, 1:]).squeeze(1)
    if math.isfinite(max_box_shift):  # at most max_box_shift x scale away from the seed's placement
        move = mid - seed_mid[b]
        limit = max_box_shift * scale[b]
        mid = seed_mid[b] + move * (limit / move.norm(dim=1).clamp_min(1e-12)).clamp_max(1.0)[:, None]
    half = seed_half[b] * torch.linalg.det(A[:, 1:]).abs().sqrt().clamp(0.5, 2.0)[:, None]
    box = torch.cat([mid - half, mid + half], 1)
    seed_boxes = torch.cat([seed_mid - seed_half, seed_mid + seed_half], 1).view(M, H, 4)
    seed_boxes = torch.where(hyp.valid.view(M, H, 1), seed_boxes, torch.full_like(seed_boxes, float("nan")))
    out = (score.max(1).values, box, res.warped[rb], centre[b], scale[b], seed_boxes)
    return BankMatch(*(x.to(torch.float64) for x in out))


def _figures(ctx, d, region_boxes, models, meta, keep1, keep2, sweep, groups, gidx, opts, out, fragment,
             params) -> None:
    """Fig. 7.4 (models over a training fragment, per category), Fig. 7.5 (criterion vs threshold per
    grasp type), model counts per filter step: PNGs in ``out`` and the same in TensorBoard.

    Each model is drawn matched onto one of its training fragments (``match_onto``: the back-matching whose
    energies make its mean energy), in that fragment's frame: ``fragment(r, 0)`` the left-image fragment of
    row r as learning built it, ``params`` learning's."""
    from graspnet_affordance import plots

    w = ctx.writer
    for cat in sorted({m["category"] for m in meta}):
        ids = [i for i, m in enumerate(meta) if m["category"] == cat]
        # the lowest-energy model of each (grasp type, aspect), grasp types interleaved, at most 12 panels
        ids.sort(key=lambda i: (meta[i]["group"], models[i]["mean_energy"]))
        by_type: dict = {}
        for i in ids:
            by_type.setdefault(meta[i]["group"], []).append(i)
        order = [v[k] for k in range(max(len(v) for v in by_type.values())) for v in by_type.values() if k < len(v)]
        panels, frags, shown = [], [], []
        for i in order[:12]:
            r = next((r for r in meta[i]["rows"] if np.isfinite(region_boxes[r, 0]).all()), None)
            if r is None:
                continue
            box = region_boxes[r, 0]
            img = read_rgb(d.image_path("img_obj_left", r), d.sample_id[r], "img_obj_left")
            m = models[i]
            frags.append(fragment(r, 0))
            shown.append(i)
            state = "kept" if bool(keep2[i]) else ("step II drop" if bool(keep1[i]) else "step I drop")
            panels.append({"image": img, "box": np.asarray(box, float), "unit": frags[-1].diagonal,
                           "orientation": m["orientation"].numpy(),
                           "label": f"{meta[i]['group'].partition('/')[2]} a{meta[i]['cluster']}\n"
                                    f"E={m['mean_energy']:.3f} {state}"})
        matched = match_onto([models[i]["points"] for i in shown], [models[i]["orientation"] for i in shown], frags,
                             params)
        for panel, pts in zip(panels, matched, strict=True):
            panel["points"] = pts.numpy()
        fig = plots.shape_model_montage(panels, 4, f"{cat}: shape models matched onto a training image (green)")
        w.add_figure(f"visual_learning_models/{cat}", fig, 0, close=False)
        plots.save(fig, out / f"models_{cat}.png")
    label = "Cohen's kappa" if opts["measure"] == "kappa" else "KSD"
    curve = sweep.kappa if opts["measure"] == "kappa" else sweep.ksd
    for n, g in enumerate(groups):
        ids = [i for i in range(len(models)) if int(gidx[i]) == n and bool(keep1[i])]
        if not ids:
            continue
        names = [f"a{meta[i]['cluster']}" for i in ids]
        fig = plots.kappa_figure({k: sweep.thresholds[i].numpy() for k, i in zip(names, ids)},
                                 {k: curve[i].numpy() for k, i in zip(names, ids)},
                                 {k: (float(sweep.threshold[i]), float(sweep.value[i])) for k, i in zip(names, ids)},
                                 label)
        w.add_figure(f"visual_learning_kappa/{g}", fig, 0, close=False)
        plots.save(fig, out / f"kappa_{g.replace('/', '__')}.png")
    steps = {"learned": torch.ones(len(models), dtype=torch.bool), "after step I": keep1, "after step II": keep2}
    x = np.arange(len(groups))
    fig, ax = plots.plt.subplots(figsize=(max(6, 0.3 * len(groups)), 3.6))
    for k, (name, keep) in enumerate(steps.items()):
        ax.bar(x + (k - 1) * 0.28, [int((keep & (gidx == n)).sum()) for n in range(len(groups))], 0.28, label=name)
    ax.set_xticks(x, groups, rotation=75, fontsize=6)
    ax.set_ylabel("shape models")
    ax.legend(fontsize=7)
    fig.tight_layout()
    w.add_figure("visual_learning/model_counts", fig, 0, close=False)
    plots.save(fig, out / "model_counts.png")


def run_visual_learning(ctx: RunContext, **overrides) -> dict:
    """Learn, filter and save the shape-model bank; returns the summary (also in done.json)."""
    from graspnet_affordance.data.images import ImageDataModule

    started = time.time()
    opts = {**DEFAULTS, **dict(ctx.cfg.get("visual_learning", {}) or {}), **overrides}
    d = ctx.dataset()
    if "img_obj_left" not in d.images or not (np.asarray(d.images["img_obj_left"]) != "").any():
        raise UserError("visual_learning needs an imaged data set (run add_images / data with images)")
    if opts["suppress_shadow"]:
        model = (d.meta.get("vision") or {}).get("shadow_model")
        if model:
            opts["shadow_model"] = model
        else:
            log.warning("visual_learning.suppress_shadow: the data set has no vision.shadow_model in its meta; "
                        "cast shadows are kept (background suppression only)")
    dm = ImageDataModule(d, workers=min(8, os.cpu_count() or 1),
                         bandwidth_unidirectional=float(opts["bandwidth_unidirectional"]),
                         bandwidth_symmetric=float(opts["bandwidth_symmetric"]))
    dm.setup()
    split = object_split(d, int(ctx.cfg.data.get("test_object", 0)))
    train = {o for s in split.values() for o in s["train"]}
    val = {o for s in split.values() for o in s["val"]}
    cache: dict = {}

    def contours(col, i):
        if (col, i) not in cache:
            cache[(col, i)] = object_contours(d, col, i, opts).light()  # edge maps and chains are not read
        return cache[(col, i)]

    f_px = float(d.camera.P_left[0, 0])

    def window(r):
        """Fragment window in pixels: window_metres at the object's depth (context around the box without poses)."""
        if opts["window_metres"] and d.obj_p is not None and d.obj_p[r, 2] > 0:
            return opts["window_metres"] * f_px / float(d.obj_p[r, 2])
        return None

    def fragment(r, v):
        """The training fragment of row r in view v (0 left, 1 right): its region box in that view's contours."""
        side = ("left", "right")[v]
        return fragment_from_contours(contours(f"img_obj_{side}", r), dm.region_boxes[r, v], context=opts["context"],
                                      min_window=opts["min_window"], window=window(r))

    clusters, frags = [], []
    for c in dm.clusters:
        rows = [r for r in c["rows"] if d.object_id[r] in train]
        if len(rows) < opts["min_fragments"]:
            continue
        fs = [fragment(r, v) for r in rows for v in (0, 1) if np.isfinite(dm.region_boxes[r, v]).all()]
        clusters.append({**c, "rows": np.asarray(rows)})
        frags.append(fs)
    models, meta = [], []
    params = ShapeModelParams(part_region=float(opts["part_region"]))
    books = {}
    for cat in sorted({c["group"].partition("/")[0] for c in clusters}):
        idx = [k for k, c in enumerate(clusters) if c["group"].startswith(cat + "/")]
        desc = torch.cat([f.pas_descriptor for k in idx for f in frags[k]])
        strength = torch.cat([f.pas_strength for k in idx for f in frags[k]])
        books[cat] = learn_codebook(desc, strength, threshold=opts["codebook_threshold"], max_types=opts["max_types"])
        learned = learn_shape_models([frags[k] for k in idx], books[cat], params)
        for k, m in zip(idx, learned, strict=True):
            if m is not None:
                models.append(m)
                meta.append({"group": clusters[k]["group"], "cluster": clusters[k]["cluster"], "category": cat,
                             "rows": clusters[k]["rows"].tolist()})
    groups = sorted({m["group"] for m in meta})
    gidx = torch.tensor([groups.index(m["group"]) for m in meta])
    obj_meta = (d.meta.get("synthetic") or {}).get("objects", {})
    girdle = torch.tensor([bool(obj_meta.get(str(d.object_id[m["rows"][0]]), {}).get("grasp_types", {})
                                .get(m["group"].partition("/")[2], {}).get("symmetric", False)) for m in meta])
    energy = torch.tensor([m["mean_energy"] for m in models])
    keep1 = energy_filter(energy, gidx, girdle) if len(models) else torch.zeros(0, dtype=torch.bool)

    # Step II: match the step-I survivors to the validation object's images of their category.
    test_index = {int(r): k for k, r in enumerate(dm.test_rows)}
    M = len(models)
    n_val = opts["max_validation_images"]
    ev = {**asdict(EvaluateConfig()), **dict(ctx.cfg.get("evaluate", {}) or {})}  # evaluation's thresholds
    thresholds = {k: float(ev[k]) for k in ("iou_threshold", "hoe_threshold_deg")}
    val_rows = {cat: [r for r in dm.test_rows if d.object_id[r] in val and str(d.category[r]) == cat][:n_val]
                for cat in books}
    V = max([len(v) for v in val_rows.values()] + [1])
    score = torch.full((M, V), -np.inf, dtype=torch.float64)
    label = torch.full((M, V), -1, dtype=torch.long)
    bar = progress(None, "visual_learning: validation images", bool(ctx.cfg.get("progress", True)),
                   total=sum(len(v) for v in val_rows.values()))
    for cat, rows in val_rows.items():
        ids = [i for i in range(M) if meta[i]["category"] == cat and bool(keep1[i])]
        if not ids:
            continue
        q_est = [_camera_hand(d, meta[i]["rows"]) for i in ids]
        S = max(len(q) for q in q_est)
        qe = torch.zeros(len(ids), S, 4, dtype=torch.float64)
        qm = torch.zeros(len(ids), S, dtype=torch.bool)
        for j, q in enumerate(q_est):
            qe[j, : len(q)], qm[j, : len(q)] = q, True
        for v, r in enumerate(rows):  # one image at a time: all its models in one batched match
            bar.update(1)
            s, box, *_ = match_bank([models[i] for i in ids], contours("img_obj_left", r), books[cat],
                                   opts["hypotheses"], **match_options(opts))
            # labelled against evaluation's ground truth (girdle types by their circle, balls by IoU only)
            verdict = assess_against(dm.ground_truth(test_index[int(r)]), box.numpy(), qe.numpy(), qm.numpy(),
                                     **thresholds)
            score[ids, v] = s
            label[ids, v] = torch.as_tensor(np.where(verdict == CORRECT, 1, np.where(verdict == WRONG, 0, -1)))
    bar.close()
    sweep = sweep_thresholds(score, label, opts["measure"])
    keep2 = keep1 & (sweep.value >= opts["kappa_threshold"])
    mean_kappa = lambda keep: float(sweep.value[keep].mean()) if bool(keep.any()) else float("nan")  # noqa: E731
    counts = {g: {"learned": int((gidx == n).sum()), "after_energy": int((keep1 & (gidx == n)).sum()),
                  "after_kappa": int((keep2 & (gidx == n)).sum())} for n, g in enumerate(groups)}
    summary = {"models_learned": M, "after_energy": int(keep1.sum()), "after_kappa": int(keep2.sum()),
               "mean_validation_kappa": {"learned": mean_kappa(torch.ones(M, dtype=torch.bool)),
                                         "after_energy": mean_kappa(keep1), "after_kappa": mean_kappa(keep2)},
               "per_grasp_type": counts, "options": opts, "split": split}
    bank = {"models": [{**{k: v for k, v in m.items() if torch.is_tensor(v)}, "mean_energy": m["mean_energy"],
                        "box_diagonal": m["box_diagonal"], "threshold": float(sweep.threshold[i]),
                        "kappa": float(sweep.value[i]), "kept_energy": bool(keep1[i]), "kept": bool(keep2[i]),
                        "hand_q": _camera_hand(d, meta[i]["rows"]), "girdle": bool(girdle[i]), **meta[i]}
                       for i, m in enumerate(models)],
            "codebooks": {c: b.types for c, b in books.items()}, "codebook_threshold": opts["codebook_threshold"]}
    out = ctx.run_dir / STAGE
    atomic_json_and_torch(out / "bank.json", summary, out / "bank.pt", bank)
    w = ctx.writer
    for g in groups:
        for step, key in enumerate(("learned", "after_energy", "after_kappa")):
            w.add_scalar(f"visual_learning_models/{g}", counts[g][key], step)
    if opts["figures"] and M:
        _figures(ctx, d, dm.region_boxes, models, meta, keep1, keep2, sweep, groups, gidx, opts, out / "figures",
                 fragment, params)
    log.info("visual learning: %s", {k: summary[k] for k in ("models_learned", "after_energy", "after_kappa")})
    ctx.mark_done(STAGE, summary, started)
    return summary


__all__ = ["run_visual_learning", "match_bank", "BankMatch", "object_contours", "object_split",
           "STAGE", "DEFAULTS", "PAS_OPTIONS"]
