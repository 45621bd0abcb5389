"""PAS shape models learnt from grasp-region fragments, and their deformation model (seed §7.2; FJS10 §4).

One model per (grasp type, aspect cluster), from the fragments inside the grasp-region
boxes of both stereo images. All models are learnt together, as padded tensors:

1. **Frame.** Each fragment is normalised by its box: origin at the box centre, unit
   = box diagonal (a similarity, so shapes are not stretched).
2. **Parts.** Every PAS votes, with weight ``soft type weight x strength``, for its
   (type, x, y, log s) cell and the cells one bin above (a 2x2x2 block: "about the same
   place"); each fragment counts once per cell (max over its PAS), so a cell's height
   is the number of fragments that have such a PAS. Local maxima present in at least
   ``min_repeat`` of the fragments are model parts; a model none of whose cells gets there
   (plain, textured objects such as glasses: no PAS of theirs recurs in 30 % of the fragments)
   takes its cells within ``relative_repeat`` of its best one, if that best reaches
   ``fallback_repeat``, so that every aspect gets a model and the filters judge it.
   Parts that share most of their occurrences (same PAS) are suppressed in favour of the
   stronger (fixed-point NMS).
3. **Initial model.** Each part's most central occurrence contributes its two segments;
   the connected component of parts (segment ends within ``link_radius``) with the
   largest total strength is kept; its segments are sampled into edgel points with
   orientations and near-duplicates merged on a grid.
4. **Refinement.** The model is matched back to every training fragment with TPS-RPM
   (every fragment of every model in one batched call); the corresponding points
   are aligned by generalised Procrustes (similarity) and their mean is the refined
   model; points far from the fragments' edgels in most fragments are dropped.
5. **Deformation model.** A second back-matching gives each fragment's TPS parameters
   ``[affine, warp]`` (``TPSRPMResult.parameters``). PCA of the warp part keeps the
   modes holding ``variance_kept`` of the variance; the basis for
   :func:`~graspnet_affordance.matching.tps_rpm` is ``[free affine | relaxation x sqrt(lambda)
   x modes]``: the affine part stays free because a Hough / window hypothesis is only
   approximate in position and scale, and the columns carry the ``relaxation sqrt(lambda)``
   bound (FJS10 use 3) for a bounded projection (TPS-RPM itself projects onto the span).
   The mean matching energy (distance + affine + bending terms) is step I's quality.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from graspnet_affordance.matching.tps_rpm import BACK_MATCH, TPSRPMResult, tps_rpm
from graspnet_affordance.vision.codebook import PASCodebook, soft_assign
from graspnet_affordance.vision.pas import ImageContours, PASImage

__all__ = ["Fragment", "ShapeModel", "ShapeModelParams", "fragment_from_contours", "fragment_window", "sample_segments",
           "learn_shape_models", "deformation_at_scale", "back_match", "BackMatch", "match_onto", "BACK_MATCH",
           "PART_REGION"]

# Model parts only within the mean grasp-region box scaled by this about its centre (0: anywhere): with a
# fixed-size window a model's parts would otherwise come from anywhere in it (docs/shape_models.md measures
# 2.0 against 0). The default of ShapeModelParams.part_region and of LearningConfig.part_region.
PART_REGION = 2.0

# Without a window of known size (object poses), a fragment's window is its grasp-region box widened by
# FRAGMENT_CONTEXT (per side: size x (1 + context)) and at least FRAGMENT_MIN_WINDOW pixels wide and high: a grasp
# region of a few pixels holds too few segments to learn a shape from. The defaults of LearningConfig.context
# and .min_window.
FRAGMENT_CONTEXT, FRAGMENT_MIN_WINDOW = 1.0, 48.0



@dataclass
class Fragment:
    """One training fragment in its box frame (origin = box centre, unit = box diagonal).

    points: (E, 2) edgel points sampled along the segments; orientation: (E,) radians mod pi.
    pas_location: (P, 2); pas_scale: (P,); pas_strength: (P,); pas_descriptor: (P, 6);
    pas_points: (P, 2 n, 2) and pas_orientation: (P, 2 n) the sampled points of the PAS's two segments.
    diagonal: the frame unit in pixels (the window diagonal); region: (4,) the grasp-region box in the frame.
    """

    points: Tensor
    orientation: Tensor
    pas_location: Tensor
    pas_scale: Tensor
    pas_strength: Tensor
    pas_descriptor: Tensor
    pas_points: Tensor
    pas_orientation: Tensor
    diagonal: float
    region: Tensor | None = None


@dataclass(frozen=True)
class ShapeModel:
    """One learned shape model, in the box frame of its training fragments (origin = box centre, unit = the
    fragments' window diagonal).

    points: (K, 2) edgel points; orientation: (K,) radians mod pi.
    part_pos: (Q, 2), part_scale: (Q,), part_type: (Q,) long, part_weight: (Q,) repeatability: the PAS parts
    that vote for the model's centre and scale.
    deformation_mean: (6 + 2K,), deformation_basis: (6 + 2K, 6 + q): the TPS parameter subspace
    ``[affine, warp]`` of its training matches (see :func:`learn_shape_models`).
    energy: (F,) matching energy on each training fragment; mean_energy: its mean (step I's criterion).
    box_diagonal: mean window diagonal of its fragments, pixels; region: (4,) the mean grasp-region box.
    """

    points: Tensor
    orientation: Tensor
    part_pos: Tensor
    part_scale: Tensor
    part_type: Tensor
    part_weight: Tensor
    deformation_mean: Tensor
    deformation_basis: Tensor
    energy: Tensor
    mean_energy: float
    box_diagonal: float
    region: Tensor


@dataclass(frozen=True)
class ShapeModelParams:
    """Settings of model learning (FJS10 §4; inferred defaults marked in docs/shape_models.md).

    ``part_region`` is also :class:`~graspnet_affordance.detection.LearningConfig`'s (the CLI's
    ``visual_learning.learning.part_region``); the other fields are not CLI settings.
    """

    bin_xy: float = 0.06  # of the box diagonal
    bin_log_scale: float = 0.3
    min_repeat: float = 0.3  # share of fragments a part must recur in
    fallback_repeat: float = 0.15  # a model with no cell at min_repeat: its best cell must reach this share
    relative_repeat: float = 0.8  # ... and its parts are the cells within this factor of its best
    max_parts: int = 12
    occurrence_overlap: float = 0.5  # parts sharing more occurrences than this are duplicates
    link_radius: float = 0.06  # segment ends closer than this connect two parts
    point_spacing: float = 0.02  # grid on which near-duplicate model points merge
    drop_distance: float = 0.035  # model points farther than this from edgels in most fragments go
    procrustes_iters: int = 3
    variance_kept: float = 0.95
    relaxation: float = 3.0
    # Edgel points of each training fragment a model is matched back onto (a seeded random subset). Not
    # DetectionConfig.max_scene_points: that caps a seed's scene in a test image, this a fragment's in learning.
    back_match_scene_points: int = 400
    min_spread: float = 0.01  # minor-axis std of a model's points, box diagonals; flatter models are dropped
    part_region: float = PART_REGION  # parts lie in the mean grasp-region box scaled by this about its centre


def sample_segments(back: np.ndarray, front: np.ndarray, n: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """(S, 2) ends -> points (S, n, 2) evenly along each segment and orientations (S,) mod pi."""
    t = (np.arange(n) + 0.5) / n
    pts = back[:, None, :] + t[None, :, None] * (front - back)[:, None, :]
    d = front - back
    return pts, np.mod(np.arctan2(d[:, 1], d[:, 0]), np.pi)


def fragment_window(box: np.ndarray, context: float = FRAGMENT_CONTEXT, min_window: float = FRAGMENT_MIN_WINDOW,
                    window: float | None = None) -> np.ndarray:
    """(2,) width and height in pixels of the fragment window of ``fragment_from_contours`` around ``box``."""
    box = np.asarray(box, float)
    if window is not None:
        return np.full(2, float(window))
    return np.maximum((box[2:] - box[:2]) * (1 + context), min_window)


def fragment_from_contours(c: ImageContours | PASImage, box: np.ndarray, margin: float = 0.1,
                           context: float = FRAGMENT_CONTEXT, min_window: float = FRAGMENT_MIN_WINDOW,
                           window: float | None = None, per_segment: int = 6,
                           dtype=torch.float64) -> Fragment:
    """The PAS and edgel points of an image around ``box``, in the frame of its window.

    The window is the box widened by ``context`` (per side: ``size (1 + context)``) and to at least
    ``min_window`` pixels: a grasp region of a few pixels holds too few segments to learn a shape from,
    its surroundings hold the rest of the part. The frame's origin is the window centre, its unit the
    window diagonal; points and PAS within the window enlarged by ``margin`` are kept, and
    ``region`` records where the box lies in the frame. ``context=0, min_window=0`` is the box frame.
    ``window`` (pixels) fixes a square window instead: extracted grasp-region boxes vary in size with
    what of the contact is visible, a window of fixed metric size (pixels = metres x f / depth) gives
    the fragments of one aspect one scale.

    Args:
        c: contours of the image, full or :meth:`~ImageContours.light` (or of a crop: then ``box`` is in crop
            coordinates).
        box: (4,) [x0, y0, x1, y1] pixels.
    """
    box = np.asarray(box, float)
    centre = (box[:2] + box[2:]) / 2
    size = box[2:] - box[:2]
    if not (size > 0).all():
        raise ValueError(f"box must have positive size, got {box}")
    window = fragment_window(box, context, min_window, window)
    diag = float(np.hypot(*window))
    half = window / 2 * (1 + margin)
    seg = c.segments
    pts, ori = sample_segments(seg.back, seg.front, per_segment)  # (S, n, 2), (S,)
    inside = (np.abs(pts - centre) <= half).all(-1)  # (S, n)
    flat = pts[inside]
    flat_o = np.broadcast_to(ori[:, None], inside.shape)[inside]
    pas = c.pas
    keep = (np.abs(pas.location - centre) <= half).all(-1)
    pairs = pas.pairs[keep]
    pp = pts[pairs].reshape(len(pairs), 2 * per_segment, 2)
    po = np.repeat(ori[pairs], per_segment, axis=1)
    t = lambda a: torch.as_tensor(np.asarray(a, float), dtype=dtype)  # noqa: E731
    region = np.concatenate([-size / 2, size / 2]) / diag
    return Fragment(t((flat - centre) / diag), t(flat_o), t((pas.location[keep] - centre) / diag),
                    t(pas.scale[keep] / diag), t(pas.strength[keep]), t(pas.descriptor[keep]),
                    t((pp - centre) / diag), t(po), diag, t(region))


def _pad(seqs: list[Tensor], fill=0.0) -> tuple[Tensor, Tensor]:
    """List of (n_i, ...) -> padded (B, n_max, ...) and mask (B, n_max)."""
    n = max([len(s) for s in seqs] + [1])
    out = seqs[0].new_full((len(seqs), n, *seqs[0].shape[1:]), fill)
    mask = torch.zeros(len(seqs), n, dtype=torch.bool, device=seqs[0].device)
    for i, s in enumerate(seqs):  # copying ragged inputs into one tensor; the work below is batched
        out[i, : len(s)] = s
        mask[i, : len(s)] = True
    return out, mask


def _subsample(points: Tensor, orient: Tensor, k: int, seed: int) -> tuple[Tensor, Tensor]:
    if len(points) <= k:
        return points, orient
    idx = torch.randperm(len(points), generator=torch.Generator().manual_seed(seed))[:k]
    return points[idx], orient[idx]


class BackMatch(NamedTuple):
    """Models matched back onto fragments: ``result`` the
    :class:`~graspnet_affordance.matching.tps_rpm.TPSRPMResult` of the B pairs, ``scene`` (B, N, 2) the
    fragments' (subsampled) edgel points it matched and ``scene_mask`` (B, N) bool the real ones."""

    result: TPSRPMResult
    scene: Tensor
    scene_mask: Tensor


def back_match(points: Tensor, orient: Tensor, mask: Tensor, owner: Tensor, fragments: list[Fragment],
               params: ShapeModelParams, deformation=None, **config) -> BackMatch:
    """TPS-RPM of model ``owner[b]`` onto fragment b, all B pairs in one call (box frame, no placement).

    Args:
        points: (M, K, 2), orient: (M, K), mask: (M, K) models; owner: (B,) model of each fragment;
        config: TPS-RPM settings over :data:`~graspnet_affordance.matching.tps_rpm.BACK_MATCH` (back-matching
            starts from the box placement, so its annealing starts colder than Chui's generic schedule).
    Returns:
        :class:`BackMatch` (a named triple: result, scene, scene mask).
    """
    scenes = [_subsample(f.points, f.orientation, params.back_match_scene_points, i) for i, f in enumerate(fragments)]
    scene, smask = _pad([s[0] for s in scenes])
    sori, _ = _pad([s[1] for s in scenes])
    res = tps_rpm(points[owner], scene, mask[owner], smask, model_orientation=orient[owner],
                  scene_orientation=sori, deformation=deformation, **asdict(replace(BACK_MATCH, **config)))
    return BackMatch(res, scene, smask)


def match_onto(points: list[Tensor], orient: list[Tensor], fragments: list[Fragment],
               params: ShapeModelParams | None = None) -> list[Tensor]:
    """Model i matched onto fragment i (the back-matching of learning: TPS-RPM from the box placement).

    Args:
        points: per model (K_i, 2) points and orient (K_i,) orientations, in the fragments' frame;
        fragments: one per model.
    Returns:
        per model the (K_i, 2) warped points, in the fragment's frame (what its energy was measured on).
    """
    if not (len(points) == len(orient) == len(fragments)):
        raise ValueError(f"match_onto: {len(points)} models, {len(orient)} orientations, {len(fragments)} fragments")
    if not points:
        return []
    pts, mask = _pad(list(points))
    ori, _ = _pad(list(orient))
    res, _, _ = back_match(pts, ori, mask, torch.arange(len(points)), fragments, params or ShapeModelParams())
    return [res.warped[i, : len(q)] for i, q in enumerate(points)]


class _Parts(NamedTuple):
    """Q model parts (or candidates for them).

    model: (Q,) long model of each part; pas_type: (Q,) long its PAS type; centre: (Q, 3) its cell centre
    (x, y, log s) in the box frame; height: (Q,) the share of its model's fragments that have such a PAS
    (repeatability); points: (Q, 2 n, 2) and orientation: (Q, 2 n) the sampled segments of its most central
    occurrence (None for candidates).
    """

    model: Tensor
    pas_type: Tensor
    centre: Tensor
    height: Tensor
    points: Tensor | None = None
    orientation: Tensor | None = None

    def select(self, index: Tensor) -> _Parts:
        """The parts at ``index`` (a (Q,) bool mask or long indices)."""
        return _Parts(*(None if x is None else x[index] for x in self))


class _CellGrid(NamedTuple):
    """The (x, y, log s) voting grid: cell k spans ``lo + k bins`` to ``lo + (k + 1) bins``; shape: (3,) long
    cells per axis. It covers the box frame with a margin (x, y in [-0.75, 0.75] box diagonals) and PAS
    scales from 1e-3 to 2 diagonals."""

    lo: Tensor
    bins: Tensor
    shape: Tensor

    @property
    def size(self) -> int:
        return int(self.shape.prod())


def _cell_grid(p: ShapeModelParams, dtype: torch.dtype) -> _CellGrid:
    """The :class:`_CellGrid` of bin sizes ``p.bin_xy``, ``p.bin_log_scale``."""
    lo = torch.tensor([-0.75, -0.75, math.log(1e-3)], dtype=dtype)
    bins = torch.tensor([p.bin_xy, p.bin_xy, p.bin_log_scale], dtype=dtype)
    shape = ((torch.tensor([0.75, 0.75, math.log(2.0)], dtype=dtype) - lo) / bins).ceil().long()
    return _CellGrid(lo, bins, shape)


class _PASPool(NamedTuple):
    """The N PAS of all fragments in one table.

    cell: (N, 3) continuous grid coordinates of (x, y, log s); strength: (N,); frag: (N,) long fragment
    of each; weight: (N, T) soft assignment to the T types, in the fragments' points' dtype; points:
    (N, 2 n, 2) and orientation: (N, 2 n) the sampled points of their two segments.
    """

    cell: Tensor
    strength: Tensor
    frag: Tensor
    weight: Tensor
    points: Tensor
    orientation: Tensor


def _pas_pool(frags: list[Fragment], book: PASCodebook, grid: _CellGrid) -> _PASPool:
    """The :class:`_PASPool` of ``frags`` under the codebook ``book``, in the fragments' dtype."""
    dt = frags[0].points.dtype
    loc = torch.cat([f.pas_location for f in frags])
    logs = torch.cat([f.pas_scale for f in frags]).clamp_min(1e-9).log()
    w = soft_assign(book, torch.cat([f.pas_descriptor for f in frags]).to(book.types.dtype)).to(dt)  # (N, T)
    return _PASPool(cell=(torch.cat([loc, logs[:, None]], 1) - grid.lo) / grid.bins,
                    strength=torch.cat([f.pas_strength for f in frags]),
                    frag=torch.cat([torch.full((len(f.pas_scale),), i) for i, f in enumerate(frags)]),
                    weight=w, points=torch.cat([f.pas_points for f in frags]),
                    orientation=torch.cat([f.pas_orientation for f in frags]))


def _cell_counts(pool: _PASPool, owner: Tensor, n_models: int, grid: _CellGrid) -> Tensor:
    """(M, T, *grid.shape) per model, type and cell: the number of the model's fragments with a PAS of that
    type voting there (fragments count once per cell, however many of their PAS vote there).

    A PAS votes, with weight ``type weight x strength``, for its cell and the cells one bin above it on
    each axis (the 2x2x2 block around it: "about the same place").

    Args:
        owner: (F,) long model of each fragment.
    """
    dt = pool.weight.dtype
    T, C = pool.weight.shape[1], grid.size
    base = pool.cell.floor().long()
    n_i, t_i = torch.nonzero(pool.weight > 0, as_tuple=True)
    key_all, val_all = [], []
    for corner in range(8):  # the fixed 8 corners of the block
        off = torch.tensor([(corner >> d) & 1 for d in range(3)])
        cell = (base + off).clamp(torch.zeros(3, dtype=torch.long), grid.shape - 1)
        lin = (cell[:, 0] * grid.shape[1] + cell[:, 1]) * grid.shape[2] + cell[:, 2]  # (N,)
        key_all.append((pool.frag[n_i] * T + t_i) * C + lin[n_i])
        val_all.append(pool.weight[n_i, t_i] * pool.strength[n_i])
    # Per (fragment, type, cell): the best vote; present where it is positive.
    key, val = torch.cat(key_all), torch.cat(val_all)
    uniq, inv = torch.unique(key, return_inverse=True)
    best = torch.zeros(len(uniq), dtype=dt).scatter_reduce(0, inv, val, reduce="amax")
    present = (best > 0).to(dt)
    frag_u, rest = uniq // (T * C), uniq % (T * C)
    acc = torch.zeros(n_models * T * C, dtype=dt).index_add_(0, owner[frag_u] * T * C + rest, present)
    return acc.view(n_models, T, *grid.shape.tolist())


def _repeat_needed(counts: Tensor, n_frag: Tensor, p: ShapeModelParams) -> Tensor:
    """(M,) the share of its fragments a model's part must recur in: ``p.min_repeat``; for a model none of
    whose cells gets there, ``p.relative_repeat`` x its best share if that reaches ``p.fallback_repeat``;
    else inf (no part).

    Args:
        counts: (M, ...) fragments per cell (:func:`_cell_counts`); n_frag: (M,) fragments per model.
    """
    best_share = counts.flatten(1).amax(1) / n_frag.clamp_min(1)
    return torch.where(best_share >= p.min_repeat, torch.full_like(best_share, p.min_repeat),
                       torch.where(best_share >= p.fallback_repeat, p.relative_repeat * best_share,
                                   torch.full_like(best_share, math.inf)))


def _peaks(counts: Tensor, need: Tensor, n_frag: Tensor, grid: _CellGrid) -> _Parts:
    """Candidate parts: the cells that are local maxima of their (model, type) volume (3x3x3), recur in at
    least ``need`` (M,) of the model's ``n_frag`` (M,) fragments, and in two of them at least.

    Args:
        counts: (M, T, X, Y, S) from :func:`_cell_counts`.
    Returns:
        :class:`_Parts` without points, in (model, type, cell) order.
    """
    M, T = counts.shape[:2]
    vol = counts.reshape(M * T, 1, *counts.shape[2:])
    peak = (vol == torch.nn.functional.max_pool3d(vol, 3, 1, 1)) & (vol >= (need * n_frag).repeat_interleave(
        T).view(-1, 1, 1, 1, 1)) & (vol >= 2)
    mt, _, cx, cy, cs = torch.nonzero(peak, as_tuple=True)
    height = vol[mt, 0, cx, cy, cs] / n_frag[mt // T]
    centre = grid.lo + (torch.stack([cx, cy, cs], 1).to(counts.dtype) + 0.5) * grid.bins  # (Q, 3)
    return _Parts(mt // T, mt % T, centre, height)


def _in_part_region(parts: _Parts, regions: Tensor, scale: float) -> Tensor:
    """(Q,) bool: the part's cell centre lies in its model's mean grasp-region box ``regions`` (M, 4) scaled
    by ``scale`` about the box centre."""
    mid, half = (regions[:, :2] + regions[:, 2:]) / 2, (regions[:, 2:] - regions[:, :2]) / 2 * scale
    return ((parts.centre[:, :2] - mid[parts.model]).abs() <= half[parts.model]).all(1)


def _occurrences(parts: _Parts, pool: _PASPool, owner: Tensor, grid: _CellGrid,
                 n_frags: int) -> tuple[Tensor, Tensor]:
    """Each part's occurrences: in every fragment of its model, the PAS of its type nearest its cell centre,
    within one bin (Chebyshev distance in bins).

    Args:
        owner: (F,) long model of each fragment; n_frags: F.
    Returns:
        chosen (Q, N) bool the occurrences (all of a fragment's PAS tied for nearest), cost (Q, N) their
        distance in bins (inf for PAS that cannot be one).
    """
    dt = pool.weight.dtype
    Q = len(parts.model)
    dist = ((pool.cell[None, :, :] - ((parts.centre - grid.lo) / grid.bins)[:, None, :]).abs()).amax(-1)  # (Q, N)
    ok = (pool.weight[:, parts.pas_type].T > 0) & (owner[pool.frag][None, :] == parts.model[:, None]) & (dist <= 1.0)
    cost = torch.where(ok, dist, torch.full_like(dist, math.inf))
    frag = pool.frag.expand(Q, -1)
    per_frag = torch.full((Q, n_frags), math.inf, dtype=dt).scatter_reduce(1, frag, cost, reduce="amin")
    return ok & (cost == per_frag.gather(1, frag)), cost


def _suppress_duplicates(chosen: Tensor, height: Tensor, model: Tensor, n_frag: Tensor, overlap: float) -> Tensor:
    """(Q,) bool parts kept: a part goes when a stronger kept part of its model shares more than ``overlap``
    of the model's fragments' occurrences (the same PAS), visiting parts strongest first (ties: lower index).

    Args:
        chosen: (Q, N) bool occurrences; height: (Q,); model: (Q,) long; n_frag: (M,) fragments per model.
    """
    dt = height.dtype
    shared = chosen.to(dt) @ chosen.to(dt).T / n_frag[model][:, None]
    idx = torch.arange(len(height))
    stronger = (height[None, :] > height[:, None]) | ((height[None, :] == height[:, None])
                                                      & (idx[None, :] < idx[:, None]))
    dup = (shared > overlap) & stronger & (model[:, None] == model[None, :])
    # The greedy visit as a fixed point: after t rounds the t strongest decisions are final.
    keep = torch.ones(len(height), dtype=torch.bool)
    for _ in range(len(height) + 1):  # converges in a few rounds; bounded for safety
        new = ~(dup & keep[None, :]).any(1)
        if bool((new == keep).all()):
            break
        keep = new
    return keep


def _strongest_per_model(height: Tensor, keep: Tensor, model: Tensor, max_parts: int) -> Tensor:
    """(Q',) long indices of the kept parts, by model, strongest first within a model (ties: lower index),
    at most ``max_parts`` per model.

    Args:
        height, keep, model: (Q,) heights, bool kept parts, long models.
    """
    order = torch.sort(height, descending=True, stable=True).indices
    order = order[keep[order]]
    order = order[torch.sort(model[order], stable=True).indices]
    first = torch.searchsorted(model[order], model[order])
    return order[(torch.arange(len(order)) - first) < max_parts]


def _parts(frags: list[Fragment], owner: Tensor, n_models: int, book: PASCodebook, p: ShapeModelParams,
           regions: Tensor) -> _Parts:
    """The models' parts (module docstring, step 2), with each part's most central occurrence.

    Args:
        frags: the F fragments of all models; owner: (F,) long model of each; book: the PAS types;
        regions: (M, 4) the models' mean grasp-region boxes (:func:`_model_regions`), for ``p.part_region``.
    Returns:
        :class:`_Parts`, by model, strongest first within a model.
    """
    grid = _cell_grid(p, frags[0].points.dtype)
    pool = _pas_pool(frags, book, grid)
    n_frag = torch.bincount(owner, minlength=n_models).to(pool.weight.dtype)
    counts = _cell_counts(pool, owner, n_models, grid)
    parts = _peaks(counts, _repeat_needed(counts, n_frag, p), n_frag, grid)
    if p.part_region > 0:  # only parts on or near the grasped part (the models' mean grasp-region boxes)
        parts = parts.select(_in_part_region(parts, regions, p.part_region))
    chosen, cost = _occurrences(parts, pool, owner, grid, len(frags))
    keep = _suppress_duplicates(chosen, parts.height, parts.model, n_frag, p.occurrence_overlap)
    order = _strongest_per_model(parts.height, keep, parts.model, p.max_parts)
    central = torch.where(chosen[order], cost[order], torch.full_like(cost[order], math.inf)).argmin(1)
    return parts.select(order)._replace(points=pool.points[central], orientation=pool.orientation[central])


def _connected(q_model: Tensor, pts: Tensor, strength: Tensor, radius: float) -> Tensor:
    """(Q,) bool: parts in the strongest connected component of their model (segment points within radius)."""
    Q = len(q_model)
    ends = pts  # (Q, P, 2)
    dmin = torch.cdist(ends.reshape(1, -1, 2), ends.reshape(1, -1, 2))[0].view(Q, ends.shape[1], Q, ends.shape[1])
    adj = (dmin.amin((1, 3)) < radius) & (q_model[:, None] == q_model[None, :])
    reach = adj | torch.eye(Q, dtype=torch.bool)
    for _ in range(max(1, math.ceil(math.log2(max(Q, 2))))):  # transitive closure by squaring
        reach = (reach.to(torch.float32) @ reach.to(torch.float32)) > 0
    comp_strength = reach.to(strength.dtype) @ strength  # (Q,) total strength of each part's component
    best = torch.full((int(q_model.max()) + 1,), -math.inf, dtype=strength.dtype).scatter_reduce(
        0, q_model, comp_strength, reduce="amax")
    # the first part (lowest index) reaching the best total names the component
    is_best = comp_strength >= best[q_model] - 1e-12
    leader = torch.where(is_best, torch.arange(Q), Q)
    lead = torch.full_like(best, Q, dtype=torch.long).scatter_reduce(0, q_model, leader, reduce="amin")
    return reach[lead[q_model], torch.arange(Q)]


def _merge_points(model_of: Tensor, pts: Tensor, ori: Tensor, spacing: float):
    """Average points that fall into one grid cell of their model; orientations by doubled-angle mean."""
    cell = torch.floor(pts / spacing).long()
    key = (model_of * 100_003 + cell[:, 0] + 50_000) * 100_003 + cell[:, 1] + 50_000
    uniq, inv = torch.unique(key, return_inverse=True)
    n = torch.zeros(len(uniq), dtype=pts.dtype).index_add_(0, inv, torch.ones_like(ori))
    mean = torch.zeros(len(uniq), 2, dtype=pts.dtype).index_add_(0, inv, pts) / n[:, None]
    dbl = torch.stack([torch.cos(2 * ori), torch.sin(2 * ori)], -1)
    v = torch.zeros(len(uniq), 2, dtype=pts.dtype).index_add_(0, inv, dbl)
    m = torch.zeros(len(uniq), dtype=torch.long).scatter_reduce(0, inv, model_of, reduce="amax")
    return m, mean, torch.remainder(torch.atan2(v[:, 1], v[:, 0]) / 2, math.pi)


def _model_regions(frags: list[Fragment], owner: Tensor, n_models: int, dtype) -> Tensor:
    """(M, 4) mean grasp-region box of each model's fragments in their frames (the whole box frame if
    none of them recorded one); owner (F,) the model of each fragment."""
    has = torch.tensor([f.region is not None for f in frags], dtype=torch.bool)
    boxes = torch.stack([f.region.to(dtype) if f.region is not None else torch.zeros(4, dtype=dtype) for f in frags])
    total = torch.zeros(n_models, 4, dtype=dtype).index_add_(0, owner, boxes)
    count = torch.zeros(n_models, dtype=dtype).index_add_(0, owner, has.to(dtype))
    whole = torch.tensor([-0.4, -0.3, 0.4, 0.3], dtype=dtype)
    return torch.where(count[:, None] > 0, total / count.clamp_min(1)[:, None], whole)


def _spread(points: Tensor, mask: Tensor) -> Tensor:
    """(M, K, 2) padded points -> (M,) std along their minor principal axis (0 for collinear points)."""
    w = mask.to(points.dtype)[..., None]
    n = w.sum(1).clamp_min(1)
    c = (points - (points * w).sum(1, keepdim=True) / n[:, None]) * w
    cov = c.transpose(1, 2) @ c / n[..., None]
    return torch.linalg.eigvalsh(cov)[:, 0].clamp_min(0).sqrt()


def _procrustes(shapes: Tensor, weight: Tensor, iters: int) -> Tensor:
    """Generalised Procrustes (similarity) of (B, K, 2) shapes with (B, K) weights -> (K, 2) mean."""
    mean = (shapes * weight[..., None]).sum(0) / weight.sum(0).clamp_min(1e-9)[:, None]
    centre0 = mean.mean(0)
    rms0 = (mean - centre0).square().sum(-1).mean().sqrt()
    for _ in range(iters):
        w = weight[..., None]
        mu_x = (shapes * w).sum(1, keepdim=True) / w.sum(1, keepdim=True).clamp_min(1e-9)
        mu_m = (mean * w).sum(1, keepdim=True) / w.sum(1, keepdim=True).clamp_min(1e-9)
        x, y = shapes - mu_x, mean - mu_m
        a = (w * (x * y)).sum((1, 2))  # complex-number form of the 2-D similarity
        b = (w[..., 0] * (x[..., 0] * y[..., 1] - x[..., 1] * y[..., 0])).sum(1)
        den = (w * x.square()).sum((1, 2)).clamp_min(1e-12)
        sa, sb = a / den, b / den
        rot = torch.stack([torch.stack([sa, sb], -1), torch.stack([-sb, sa], -1)], -2)  # row-vector form
        aligned = x @ rot + mu_m
        mean = (aligned * w).sum(0) / weight.sum(0).clamp_min(1e-9)[:, None]
        # GPA leaves the mean's scale free and it shrinks; keep the box-frame size and place.
        c = mean.mean(0)
        mean = centre0 + (mean - c) * rms0 / (mean - c).square().sum(-1).mean().sqrt().clamp_min(1e-12)
    return mean


def deformation_at_scale(mean: Tensor, basis: Tensor, scale: Tensor) -> tuple[Tensor, Tensor]:
    """A deformation model learnt in box units, for a model placed at ``scale`` pixels per unit.

    Under x -> s x the TPS kernel r^2 log r becomes s^2 (r^2 log r) plus an affine term, so warp
    coefficients scale by 1/s while the linear part is unchanged; the translation (free here) absorbs
    the rest.

    Args:
        mean: (P,) or (B, P); basis: (P, q) or (B, P, q); scale: (B,). Returns (B, P), (B, P, q).
    """
    s = torch.as_tensor(scale, dtype=mean.dtype, device=mean.device).reshape(-1)
    B = s.shape[0]
    factor = torch.ones(B, mean.shape[-1], dtype=mean.dtype, device=mean.device)
    factor[:, 6:] = 1.0 / s[:, None]
    mean = mean.expand(B, -1) * factor
    basis = basis.expand(B, *basis.shape[-2:]) * factor[..., None]
    return mean, basis


class _ModelPoints(NamedTuple):
    """The edgel points of M' models, padded.

    model: (M',) long index of each row's model; points: (M', K, 2); mask: (M', K) bool real points;
    orientation: (M', K) radians mod pi.
    """

    model: Tensor
    points: Tensor
    mask: Tensor
    orientation: Tensor

    def select(self, index: Tensor) -> _ModelPoints:
        """The rows at ``index`` ((M',) bool or long)."""
        return _ModelPoints(*(x[index] for x in self))


def _initial_points(parts: _Parts, p: ShapeModelParams) -> _ModelPoints:
    """The initial models (module docstring, step 3): the sampled segments of each model's parts, points
    closer than ``p.point_spacing`` merged; models flatter than ``p.min_spread`` are left out (a model on
    one straight line has no shape, and its TPS no affine part)."""
    n_pts = parts.points.shape[1]
    m_of, pts, ori = _merge_points(parts.model.repeat_interleave(n_pts), parts.points.reshape(-1, 2),
                                   parts.orientation.reshape(-1), p.point_spacing)
    have = torch.unique(parts.model)
    points, mask = _pad([pts[m_of == m] for m in have])
    orient, _ = _pad([ori[m_of == m] for m in have])
    return _ModelPoints(have, points, mask, orient).select(_spread(points, mask) >= p.min_spread)


def _refine(models: _ModelPoints, match: BackMatch, own: Tensor, p: ShapeModelParams) -> _ModelPoints:
    """Refined models (module docstring, step 4) from their back-matching ``match`` onto the fragments,
    ``own`` (B,) the model row of each fragment.

    Each model's points are the generalised Procrustes mean of their correspondences, weighted by matched
    mass; points farther than ``p.drop_distance`` from the fragment's edgels in most fragments go (unless
    fewer than 8 would stay); a model that refinement flattens keeps its initial points.
    """
    res = match.result
    weight = (1 - res.outlier).clamp(0, 1) * models.mask[own]
    near = torch.cdist(res.warped, match.scene).masked_fill(~match.scene_mask[:, None, :], math.inf).amin(-1)  # (B, K)
    rows, oris = [], []
    for i in range(len(models.model)):  # models differ in K and fragment count; each step below is batched
        b = own == i
        refined = _procrustes(res.target[b], weight[b], p.procrustes_iters)
        far = (near[b] > p.drop_distance).to(models.points.dtype).mean(0) > 0.5
        keep = models.mask[i] & ~far if int((models.mask[i] & ~far).sum()) >= 8 else models.mask[i]
        rows.append(refined[keep])
        oris.append(models.orientation[i][keep])
    points, mask = _pad(rows)
    spread = _spread(points, mask)
    if not bool((spread >= p.min_spread).all()):  # refinement flattened a model: keep its start
        bad = torch.nonzero(spread < p.min_spread).flatten().tolist()
        rows = [models.points[i][models.mask[i]] if i in bad else rows[i] for i in range(len(rows))]
        oris = [models.orientation[i][models.mask[i]] if i in bad else oris[i] for i in range(len(oris))]
        points, mask = _pad(rows)
    orient, _ = _pad(oris)
    return _ModelPoints(models.model, points, mask, orient)


def _deformation_model(theta: Tensor, p: ShapeModelParams) -> tuple[Tensor, Tensor]:
    """A model's deformation subspace (module docstring, step 5) from its training fits.

    Args:
        theta: (F, 6 + 2 k) TPS parameters ``[affine, warp]`` of its F training matches.
    Returns:
        mean (6 + 2 k,) and basis (6 + 2 k, 6 + q): the affine part free, the warp's q principal modes
        (those holding ``p.variance_kept`` of the variance, at most F - 1) scaled by ``p.relaxation``
        x sqrt(lambda).
    """
    warp = theta[:, 6:]
    k2 = warp.shape[1]
    lam, vec = torch.linalg.eigh(torch.cov(warp.T).reshape(k2, k2) if len(warp) > 1
                                 else torch.zeros(k2, k2, dtype=warp.dtype))
    lam, vec = lam.flip(0).clamp_min(0), vec.flip(1)
    share = lam.cumsum(0) / lam.sum().clamp_min(1e-30)
    q = int((share < p.variance_kept).sum()) + 1 if float(lam.sum()) > 0 else 0
    q = min(q, max(len(warp) - 1, 0))
    basis = torch.zeros(6 + k2, 6 + q, dtype=warp.dtype)
    basis[:6, :6] = torch.eye(6, dtype=warp.dtype)
    basis[6:, 6:] = vec[:, :q] * (p.relaxation * lam[:q].sqrt())
    return torch.cat([theta[:, :6].mean(0), warp.mean(0)]), basis


def learn_shape_models(fragments: list[list[Fragment]], codebook: PASCodebook,
                       params: ShapeModelParams | None = None) -> list[ShapeModel | None]:
    """Learn one shape model per fragment list (all models at once).

    Args:
        fragments: per model, its training fragments (both stereo images).
        codebook: PAS types.
    Returns:
        per model a :class:`ShapeModel`, ``None`` for a model with no part.
    """
    p = params or ShapeModelParams()
    frags = [f for fs in fragments for f in fs]
    M = len(fragments)
    owner = torch.cat([torch.full((len(fs),), m) for m, fs in enumerate(fragments)])
    regions = _model_regions(frags, owner, M, frags[0].points.dtype)
    parts = _parts(frags, owner, M, codebook, p, regions)
    out: list[ShapeModel | None] = [None] * M
    if len(parts.model) == 0:
        return out
    parts = parts.select(_connected(parts.model, parts.points, parts.height, p.link_radius))
    initial = _initial_points(parts, p)
    if len(initial.model) == 0:
        return out
    idx = {int(m): i for i, m in enumerate(initial.model)}
    sel = [b for b in range(len(frags)) if int(owner[b]) in idx]
    own = torch.tensor([idx[int(owner[b])] for b in sel])
    sub = [frags[b] for b in sel]
    final = _refine(initial, back_match(initial.points, initial.orientation, initial.mask, own, sub, p), own, p)
    res = back_match(final.points, final.orientation, final.mask, own, sub, p).result
    energy = res.terms["distance"] + res.terms["affine"] + res.terms["bending"]
    K = final.points.shape[1]
    for i, m in enumerate(final.model.tolist()):
        b = own == i
        k = int(final.mask[i].sum())
        fit = res.parameters[b]
        mean, basis = _deformation_model(torch.cat([fit[:, :6], fit[:, 6:].view(-1, K, 2)[:, :k].flatten(1)], 1), p)
        sel_q = parts.model == m
        out[m] = ShapeModel(
            points=final.points[i, :k].clone(), orientation=final.orientation[i, :k].clone(),
            part_pos=parts.centre[sel_q, :2].clone(), part_scale=parts.centre[sel_q, 2].exp(),
            part_type=parts.pas_type[sel_q].clone(), part_weight=parts.height[sel_q].clone(),
            deformation_mean=mean, deformation_basis=basis,
            energy=energy[b].clone(), mean_energy=float(energy[b].mean()),
            box_diagonal=float(np.mean([f.diagonal for f in fragments[m]])),
            region=regions[m].to(final.points.dtype),
        )
    return out
