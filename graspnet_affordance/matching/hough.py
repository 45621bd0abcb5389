"""Hough voting for shape-model hypotheses from PAS matches, batched over models (seed §2.4.2, App. A).

A model PAS ``k`` has a type, a position ``pos_k`` relative to the model centre
and a scale ``s_k`` in model units (Ferrari et al. 2010). An image PAS ``n``
matched to it (its soft type weight for ``k``'s type is non-zero) votes for the
model's scale and centre

    sigma = s_n / s_k,        c = loc_n - sigma R(rho) pos_k,

with ``rho = 0`` for plain PAS, and ``rho = phi_n - phi_k`` (difference of the
canonical PAS angles) for the rotation-invariant PAS of the seed's Appendix A,
which vote in 4-D. Each vote weighs ``type weight x image strength x model
weight``. Votes are splatted multilinearly into a dense grid over (x, y, log
scale[, rotation]) per model, rotation bins wrapping round; hypotheses are the
local maxima (the cell equals the maximum of its 3x3x3(x3) window) ranked by height, located
to sub-bin accuracy by the centroid of their neighbourhood. The centroid of a
multilinear splat is the vote itself, so a lone vote is recovered exactly.

Everything is one tensor program over all models: per-model arguments are
padded to a common K with a mask, and only the non-zero matches become votes.
Pure torch, any device, float32 or float64.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import Tensor

__all__ = ["HoughGrid", "ModelPAS", "ImagePAS", "HoughVotes", "HoughHypotheses", "pas_votes", "accumulate_votes",
           "find_peaks", "hough_hypotheses"]


@dataclass(frozen=True)
class HoughGrid:
    """Voting space: x, y over the image, log scale, and optionally in-plane rotation.

    Attributes:
        width, height: image size in pixels; x bin centres at ``(i + 0.5) bin_xy``.
        bin_xy: bin size in pixels (about 1/10-1/20 of the object size).
        scale_min, scale_max: range of model scales; bin centres at ``log(scale_min) + j bin_log_scale``.
        bin_log_scale: bin size in natural log scale.
        rotation_bins: 1 for 3-D voting (no rotation); R > 1 splits [0, 2 pi) into R circular bins.
    """

    width: float
    height: float
    bin_xy: float = 8.0
    scale_min: float = 0.25
    scale_max: float = 4.0
    bin_log_scale: float = 0.15
    rotation_bins: int = 1

    def __post_init__(self):
        if self.width <= 0 or self.height <= 0 or self.bin_xy <= 0 or self.bin_log_scale <= 0:
            raise ValueError(f"HoughGrid: sizes must be positive, got {self}")
        if not 0 < self.scale_min < self.scale_max:
            raise ValueError(f"HoughGrid: expected 0 < scale_min < scale_max, got {self.scale_min}, {self.scale_max}")
        if self.rotation_bins < 1:
            raise ValueError(f"HoughGrid: rotation_bins must be >= 1, got {self.rotation_bins}")

    @classmethod
    def covering(cls, width: float, height: float, scale_min: float, scale_max: float, bin_xy: float = 8.0,
                 bin_log_scale: float = 0.15, rotation_bins: int = 1) -> HoughGrid:
        """A grid whose scale bins lie on one lattice for any range (bin centres at integer multiples of
        ``bin_log_scale`` in log scale), reaching one bin past ``[scale_min, scale_max]`` on each side.

        Every vote in the range then splats wholly inside the grid, and the grid of any wider range holds the
        same bins and more: a model's accumulator, and so its peaks, do not depend on the range, which a batch
        of models with different scale ranges sets by its extremes (``hough_hypotheses(scale_bounds=)``)."""
        if not 0 < scale_min <= scale_max:
            raise ValueError(f"HoughGrid.covering: expected 0 < scale_min <= scale_max, got {scale_min}, {scale_max}")
        lo = math.floor(math.log(scale_min) / bin_log_scale) - 1
        hi = max(math.ceil(math.log(scale_max) / bin_log_scale) + 1, lo + 1)
        return cls(width, height, bin_xy=bin_xy, scale_min=math.exp(lo * bin_log_scale),
                   scale_max=math.exp(hi * bin_log_scale), bin_log_scale=bin_log_scale, rotation_bins=rotation_bins)

    @property
    def shape(self) -> tuple[int, int, int, int]:
        """(R, S, Y, X) bins."""
        n_s = int(math.floor(math.log(self.scale_max / self.scale_min) / self.bin_log_scale + 1e-9)) + 1
        return (self.rotation_bins, n_s, math.ceil(self.height / self.bin_xy), math.ceil(self.width / self.bin_xy))

    def to_bins(self, centre: Tensor, log_scale: Tensor, rotation: Tensor) -> Tensor:
        """(..., 2), (...), (...) -> (..., 4) continuous bin coordinates (r, s, y, x)."""
        r = rotation.remainder(2 * math.pi) * (self.rotation_bins / (2 * math.pi))
        s = (log_scale - math.log(self.scale_min)) / self.bin_log_scale
        return torch.stack([r, s, centre[..., 1] / self.bin_xy - 0.5, centre[..., 0] / self.bin_xy - 0.5], dim=-1)

    def from_bins(self, u: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """(..., 4) bin coordinates -> centre (..., 2), scale (...), rotation (...) in [0, 2 pi)."""
        rotation = (u[..., 0] * (2 * math.pi / self.rotation_bins)).remainder(2 * math.pi)
        scale = torch.exp(math.log(self.scale_min) + u[..., 1] * self.bin_log_scale)
        centre = torch.stack([(u[..., 3] + 0.5) * self.bin_xy, (u[..., 2] + 0.5) * self.bin_xy], dim=-1)
        return centre, scale, rotation


class ModelPAS(NamedTuple):
    """The PAS parts of M models, padded to a common K.

    pos: (M, K, 2) positions relative to the model centre (model units); scale: (M, K) scales (> 0 where
    valid); type: (M, K) long PAS type in [0, T); weight: (M, K) e.g. part repeatability (None: 1);
    mask: (M, K) bool, False on padding (None: all real); angle: (M, K) canonical PAS angles, for rotation
    voting (None: 3-D voting).
    """

    pos: Tensor
    scale: Tensor
    type: Tensor
    weight: Tensor | None = None
    mask: Tensor | None = None
    angle: Tensor | None = None


class ImagePAS(NamedTuple):
    """The N PAS of one image, matched to a codebook of T types.

    pos: (N, 2) locations (pixels); scale: (N,) scales (> 0); match: (N, T) soft type weights (e.g.
    ``1 - D / tau`` clamped at 0); strength: (N,) (None: 1); angle: (N,) canonical angles (rotation voting).
    """

    pos: Tensor
    scale: Tensor
    match: Tensor
    strength: Tensor | None = None
    angle: Tensor | None = None


class HoughVotes(NamedTuple):
    """V votes: model (V,) int, centre (V, 2), log_scale (V,), rotation (V,), weight (V,),
    and the indices of the image PAS (V,) and model PAS (V,) that cast them."""

    model: Tensor
    centre: Tensor
    log_scale: Tensor
    rotation: Tensor
    weight: Tensor
    image_pas: Tensor
    model_pas: Tensor


class HoughHypotheses(NamedTuple):
    """Top H hypotheses per model: centre (M, H, 2), scale (M, H), rotation (M, H), score (M, H), valid (M, H)."""

    centre: Tensor
    scale: Tensor
    rotation: Tensor
    score: Tensor
    valid: Tensor


def _check(x: Tensor, shape: tuple, name: str) -> None:
    if tuple(x.shape) != tuple(shape):
        raise ValueError(f"{name}: expected shape {tuple(shape)}, got {tuple(x.shape)}")


def pas_votes(model: ModelPAS, image: ImagePAS) -> HoughVotes:
    """Votes of every (model, image PAS, model PAS) match with non-zero weight.

    Args:
        model: the models' parts (:class:`ModelPAS`, shapes (M, K, ...)).
        image: the image's PAS (:class:`ImagePAS`, shapes (N, ...)); angles in both or neither.
    Returns:
        :class:`HoughVotes` (rotation 0 without angles).
    """
    model_pos, model_scale, model_type, model_weight, model_mask, model_angle = model
    image_pos, image_scale, image_match, image_strength, image_angle = image
    if model_pos.dim() != 3 or model_pos.shape[-1] != 2:
        raise ValueError(f"model_pos: expected (M, K, 2), got {tuple(model_pos.shape)}")
    if image_pos.dim() != 2 or image_pos.shape[-1] != 2:
        raise ValueError(f"image_pos: expected (N, 2), got {tuple(image_pos.shape)}")
    m, k = model_pos.shape[:2]
    n = image_pos.shape[0]
    _check(model_scale, (m, k), "model_scale")
    _check(model_type, (m, k), "model_type")
    _check(image_scale, (n,), "image_scale")
    if image_match.dim() != 2 or image_match.shape[0] != n:
        raise ValueError(f"image_match: expected ({n}, T), got {tuple(image_match.shape)}")
    if (model_angle is None) != (image_angle is None):
        raise ValueError("model_angle and image_angle: give both (rotation voting) or neither")
    opts = dict(dtype=image_pos.dtype, device=image_pos.device)
    mask = torch.ones(m, k, dtype=torch.bool, device=image_pos.device) if model_mask is None else model_mask.bool()
    _check(mask, (m, k), "model_mask")
    t = image_match.shape[1]
    if bool(((model_type < 0) | (model_type >= t))[mask].any()):
        raise ValueError(f"model_type: expected values in [0, {t}) on unmasked entries")
    w_model = torch.ones(m, k, **opts) if model_weight is None else model_weight.to(**opts)
    w_model = torch.where(mask, w_model, torch.zeros_like(w_model))
    w_image = torch.ones(n, **opts) if image_strength is None else image_strength.to(**opts)

    match = image_match.to(**opts)[:, model_type.clamp(0, max(t - 1, 0))]  # (N, M, K)
    weight = match.permute(1, 0, 2) * w_image[None, :, None] * w_model[:, None, :]  # (M, N, K)
    mi, ni, ki = torch.nonzero(weight > 0, as_tuple=True)
    log_sigma = image_scale.to(**opts)[ni].log() - model_scale.to(**opts)[mi, ki].log()
    pos = model_pos.to(**opts)[mi, ki]  # (V, 2)
    if model_angle is None:
        rho = torch.zeros_like(log_sigma)
        turned = pos
    else:
        rho = (image_angle.to(**opts)[ni] - model_angle.to(**opts)[mi, ki]).remainder(2 * math.pi)
        c, s = rho.cos(), rho.sin()
        turned = torch.stack([c * pos[:, 0] - s * pos[:, 1], s * pos[:, 0] + c * pos[:, 1]], dim=-1)
    centre = image_pos.to(**opts)[ni] - log_sigma.exp()[:, None] * turned
    return HoughVotes(mi, centre, log_sigma, rho, weight[mi, ni, ki], ni, ki)


def accumulate_votes(votes: HoughVotes, grid: HoughGrid, n_models: int) -> Tensor:
    """Multilinear splat of the votes into the voting grid; out-of-range corners are dropped, rotation wraps.

    Args:
        votes: V votes (model index in [0, n_models)).
    Returns:
        (M, R, S, Y, X) accumulated weights.
    """
    shape = grid.shape
    dtype, device = votes.weight.dtype, votes.weight.device
    acc = torch.zeros((n_models, *shape), dtype=dtype, device=device)
    if votes.weight.numel() == 0:
        return acc
    u = grid.to_bins(votes.centre, votes.log_scale, votes.rotation)  # (V, 4)
    lo = u.floor()
    frac = u - lo
    lo = lo.long()
    size = torch.tensor(shape, device=device)
    flat = acc.view(-1)
    for corner in range(16):  # the 2^4 corners of the cell around each vote
        bit = torch.tensor([(corner >> d) & 1 for d in range(4)], device=device)
        idx = lo + bit
        w = torch.where(bit.bool(), frac, 1 - frac).prod(-1) * votes.weight
        idx[:, 0] = idx[:, 0].remainder(shape[0])  # rotation is circular
        inside = ((idx >= 0) & (idx < size)).all(-1)
        idx = torch.where(inside[:, None], idx, torch.zeros_like(idx))
        lin = ((votes.model * shape[0] + idx[:, 0]) * shape[1] + idx[:, 1]) * shape[2] + idx[:, 2]
        lin = lin * shape[3] + idx[:, 3]
        flat.index_add_(0, lin, torch.where(inside, w, torch.zeros_like(w)))
    return acc


def _neighbour_offsets(r: int, device) -> Tensor:
    """(W, 4) offsets (r, s, y, x) of the window around a cell: 3x3x3, times the distinct rotation neighbours."""
    r_steps = (0,) if r == 1 else (0, 1) if r == 2 else (-1, 0, 1)
    steps = (-1, 0, 1)
    return torch.tensor(list(itertools.product(r_steps, steps, steps, steps)), device=device)


def _gather_cells(acc: Tensor, model: Tensor, cell: Tensor) -> Tensor:
    """Values of acc (M, R, S, Y, X) at (...,) models and (..., 4) cells; 0 outside, rotation wrapping."""
    shape = acc.shape
    cell = cell.clone()
    cell[..., 0] = cell[..., 0].remainder(shape[1])
    size = torch.tensor(shape[1:], device=acc.device)
    inside = ((cell >= 0) & (cell < size)).all(-1)
    cell = torch.where(inside[..., None], cell, torch.zeros_like(cell))
    lin = (((model * shape[1] + cell[..., 0]) * shape[2] + cell[..., 1]) * shape[3] + cell[..., 2]) * shape[4]
    return torch.where(inside, acc.reshape(-1)[lin + cell[..., 3]], acc.new_zeros(()))


def find_peaks(acc: Tensor, grid: HoughGrid, top_k: int = 10, min_score: float = 0.0) -> HoughHypotheses:
    """Local maxima of the voting grid, highest first, at sub-bin accuracy.

    The grid is mostly empty, so maxima are sought among the cells above ``min_score`` only: each candidate is
    compared with its window neighbours one offset at a time, and the candidates shrink as they fail.

    Args:
        acc: (M, R, S, Y, X) accumulated votes.
        top_k: hypotheses per model (H).
        min_score: peaks must be higher than this.
    Returns:
        :class:`HoughHypotheses` with H = top_k; ``valid`` False where a model has fewer peaks.
    """
    if acc.dim() != 5 or tuple(acc.shape[1:]) != grid.shape:
        raise ValueError(f"acc: expected (M, *{grid.shape}), got {tuple(acc.shape)}")
    m, r = acc.shape[:2]
    device = acc.device
    flat = torch.nonzero(acc.reshape(-1) > min_score).squeeze(1)
    coords = []
    rest = flat
    for size in reversed(acc.shape):
        coords.append(rest % size)
        rest = rest // size
    coords = torch.stack(coords[::-1], dim=-1)  # (C, 5) as (model, r, s, y, x)
    value = acc.reshape(-1)[flat]
    offsets = _neighbour_offsets(r, device)
    offsets = offsets[(offsets != 0).any(-1)]
    # Axis neighbours first: each removes about a quarter of the candidates, diagonal ones far fewer.
    offsets = offsets[torch.sort(offsets.abs().sum(-1), stable=True).indices]
    for off in offsets:
        keep = value >= _gather_cells(acc, coords[:, 0], coords[:, 1:] + off)
        coords, value = coords[keep], value[keep]

    # Top H per model from the ragged peak list: sort by height, then stably by model, rank within model.
    order = torch.sort(value, descending=True, stable=True).indices
    order = order[torch.sort(coords[order, 0], stable=True).indices]
    model_of = coords[order, 0]
    first = torch.searchsorted(model_of, torch.arange(m, device=device))
    rank = torch.arange(order.numel(), device=device) - first[model_of]
    sel = order[rank < top_k]
    slot = rank[rank < top_k]
    top = torch.full((m, top_k), -math.inf, dtype=acc.dtype, device=device)
    cell = torch.zeros((m, top_k, 4), dtype=torch.long, device=device)
    top[coords[sel, 0], slot] = value[sel]
    cell[coords[sel, 0], slot] = coords[sel, 1:]

    # Sub-bin location: centroid of the peak's window; a rotation neighbour counts once even when R = 2.
    off = _neighbour_offsets(r if r != 2 else 1, device)
    models = torch.arange(m, device=device)[:, None, None]
    w = _gather_cells(acc, models, cell[:, :, None, :] + off)  # (M, H, W)
    mass = w.sum(-1, keepdim=True).clamp_min(torch.finfo(acc.dtype).tiny)
    offset = (w[..., None] * off.to(acc.dtype)).sum(-2) / mass  # (M, H, 4)
    cell = cell.to(acc.dtype)
    centre, scale, rotation = grid.from_bins(cell + offset)
    valid = torch.isfinite(top)
    return HoughHypotheses(centre, scale, rotation, torch.where(valid, top, torch.zeros_like(top)), valid)


def hough_hypotheses(model: ModelPAS, image: ImagePAS, grid: HoughGrid, top_k: int = 10,
                     min_score: float = 0.0, scale_bounds: Tensor | None = None) -> HoughHypotheses:
    """Model centre / scale (/ rotation) hypotheses in one image for M models at once.

    Args:
        model, image: as in :func:`pas_votes`; grid: the voting space; ``top_k`` / ``min_score`` as in
            :func:`find_peaks`. Rotation voting needs the angles and ``grid.rotation_bins > 1``.
        scale_bounds: (M, 2) each model's lowest and highest scale; its votes outside are dropped (None: the
            grid's range for every model). With a grid from :meth:`HoughGrid.covering` of the bounds' extremes,
            a model's hypotheses are those it gets alone.
    Returns:
        :class:`HoughHypotheses`: centre (M, H, 2) pixels, scale (M, H), rotation (M, H), score (M, H), valid (M, H).

    Example:
        >>> grid = HoughGrid(320, 240)
        >>> hyp = hough_hypotheses(ModelPAS(pos, scale, types), ImagePAS(loc, img_scale, soft_weights), grid)
    """
    model_angle = model.angle
    if (model_angle is not None) and grid.rotation_bins == 1:
        raise ValueError("rotation voting needs grid.rotation_bins > 1")
    votes = pas_votes(model, image)
    if scale_bounds is not None:
        _check(scale_bounds, (model.pos.shape[0], 2), "scale_bounds")
        bounds = scale_bounds.to(votes.log_scale).log()[votes.model]
        keep = (votes.log_scale >= bounds[:, 0]) & (votes.log_scale <= bounds[:, 1])
        votes = HoughVotes(*(x[keep] for x in votes))
    acc = accumulate_votes(votes, grid, model.pos.shape[0])
    return find_peaks(acc, grid, top_k=top_k, min_score=min_score)
