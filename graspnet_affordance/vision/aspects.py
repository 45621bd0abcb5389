"""Aspect sphere and mean-shift aspect clustering (seed §7.1, Fig. 7.2, 7.3).

Each grasp sample is seen from one point of the *aspect sphere*: the unit
vector from the object centre to the camera, in the object frame, together
with the camera X direction (which tells in-plane rotations apart, notably near
the poles where the turntable spins the image). Image fragments of one grasp
type are grouped into aspect clusters with mean shift (Comaniciu and Meer,
2002), which needs no number of clusters: on the 6-D (direction, X direction)
vectors for unidirectional types, on the 1-D latitude about the symmetry axis
for rotationally symmetric types, where a cluster is a band of the sphere.

The mean shift here is batched: many independent problems (one per grasp type)
padded into one ``(B, N, D)`` tensor and iterated together, every seed at once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import Tensor

from graspnet_affordance import geometry as G

__all__ = ["camera_in_object", "aspect_vectors", "latitude", "mean_shift", "MeanShiftResult", "cluster_aspects",
           "farthest_point_sampling", "pad_groups", "GroupSlots"]


def camera_in_object(obj_p: Tensor, obj_q: Tensor, frame_p: Tensor | None = None, frame_q: Tensor | None = None,
                     centre: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Camera direction and camera X direction in the object frame (a point of the aspect sphere).

    Args:
        obj_p: (..., 3) object (sensor) frame position in the camera frame.
        obj_q: (..., 4) its orientation (w, x, y, z): x_cam = R(obj_q) x_obj + obj_p.
        frame_p, frame_q: optional (..., 3), (..., 4) pose of the object frame in another frame F
            (e.g. the canonical frame whose z is the symmetry axis, or the frame of an aligned
            reference object): x_F = R(frame_q) x_obj + frame_p. The result is then given in F.
        centre: optional (..., 3) object centre in the output frame (default its origin).
    Returns:
        direction (..., 3) unit vector from the centre towards the camera; x_dir (..., 3) the
        camera X axis, both in the output frame.
    """
    if obj_p.shape[-1] != 3 or obj_q.shape[-1] != 4:
        raise ValueError(f"expected obj_p (..., 3) and obj_q (..., 4), got {tuple(obj_p.shape)}, {tuple(obj_q.shape)}")
    inv = G.quat_conjugate(obj_q)
    cam = -G.quat_rotate(inv, obj_p)  # camera centre in the object frame
    ex = torch.zeros_like(obj_p)
    ex[..., 0] = 1.0
    x_dir = G.quat_rotate(inv, ex)
    if (frame_p is None) != (frame_q is None):
        raise ValueError("frame_p and frame_q go together")
    if frame_q is not None:
        cam = G.quat_rotate(frame_q, cam) + frame_p
        x_dir = G.quat_rotate(frame_q, x_dir)
    if centre is not None:
        cam = cam - centre
    return cam / cam.norm(dim=-1, keepdim=True).clamp_min(1e-12), x_dir


def aspect_vectors(direction: Tensor, x_dir: Tensor) -> Tensor:
    """(..., 6) features of unidirectional aspect clustering: camera direction and X direction."""
    if direction.shape[-1] != 3 or x_dir.shape != direction.shape:
        raise ValueError(f"expected two (..., 3) tensors, got {tuple(direction.shape)}, {tuple(x_dir.shape)}")
    return torch.cat([direction, x_dir], dim=-1)


def latitude(direction: Tensor, axis: Tensor) -> Tensor:
    """(..., 1) latitude in radians of ``direction`` (..., 3) about the symmetry ``axis`` (..., 3).

    The seed clusters the u_z component; its arcsine is used so that one bandwidth (an angle)
    means the same band width near the equator and near the poles.
    """
    if direction.shape[-1] != 3 or axis.shape[-1] != 3:
        raise ValueError(f"expected (..., 3) direction and axis, got {tuple(direction.shape)}, {tuple(axis.shape)}")
    a = axis / axis.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return torch.asin((direction * a).sum(-1, keepdim=True).clamp(-1.0, 1.0))


@dataclass
class MeanShiftResult:
    """``labels`` (B, N) cluster per point (-1 for padding), ``centres`` (B, K, D) modes ordered by
    decreasing density (NaN past ``n_clusters`` (B,))."""

    labels: Tensor
    centres: Tensor
    n_clusters: Tensor


def _sqdist(a: Tensor, b: Tensor) -> Tensor:
    """(B, N, M) squared distances of (B, N, D) and (B, M, D), computed directly (not through a
    matrix product), so that points on a flat kernel's boundary fall on the same side as in
    scikit-learn's exact neighbour search."""
    return torch.cdist(a, b, compute_mode="donot_use_mm_for_euclid_dist").square()


def _weights(d2: Tensor, h2: Tensor, kernel: str) -> Tensor:
    """Kernel weights of squared distances ``d2`` for squared bandwidths ``h2`` (broadcast): the normal
    kernel, or 1 within the bandwidth for the flat one."""
    if kernel == "gaussian":
        return torch.exp(-0.5 * d2 / h2)
    return (d2 <= h2).to(d2.dtype)


def _check_mean_shift(x: Tensor, bandwidth: float | Tensor, mask: Tensor | None,
                      kernel: str) -> tuple[Tensor, Tensor, Tensor]:
    """Validated inputs of :func:`mean_shift`.

    Args:
        x: (B, N, D) points; bandwidth: scalar or (B,); mask: (B, N) or None (all real); kernel: its name.
    Returns:
        x (B, N, D) with the padding zeroed (so that it cannot turn a product into NaN), mask (B, N) bool and
        h (B, 1, 1) the bandwidths.
    """
    if x.dim() != 3:
        raise ValueError(f"expected x of shape (B, N, D) or (N, D), got {tuple(x.shape)}")
    if kernel not in ("gaussian", "flat"):
        raise ValueError(f"kernel must be 'gaussian' or 'flat', got {kernel!r}")
    B, N, _ = x.shape
    mask = torch.ones(B, N, dtype=torch.bool, device=x.device) if mask is None else mask.to(torch.bool)
    if mask.shape != (B, N):
        raise ValueError(f"expected mask of shape {(B, N)}, got {tuple(mask.shape)}")
    h = torch.as_tensor(bandwidth, dtype=x.dtype, device=x.device).expand(B).reshape(B, 1, 1)
    if not (h > 0).all():
        raise ValueError("bandwidth must be > 0")
    if not torch.isfinite(x[mask]).all():
        raise ValueError("x has non-finite entries")
    x = torch.where(mask[..., None], x, torch.zeros((), dtype=x.dtype, device=x.device))
    return x, mask, h


def _climb(x: Tensor, mask: Tensor, h: Tensor, kernel: str, max_iter: int, tol: float) -> tuple[Tensor, Tensor]:
    """Every seed (one per point) climbs the kernel density estimate of the real points.

    A seed moves to the kernel-weighted mean of the points around it until its step is at most
    ``tol * h`` (or ``max_iter`` steps).

    Args:
        x: (B, N, D) points, padding zeroed; mask: (B, N) real points; h: (B, 1, 1) bandwidths.
    Returns:
        y (B, N, D) where each seed stopped, and y_prev (B, N, D) where it stood before its last step
        (scikit-learn counts a flat-kernel mode's strength there). Padding seeds do not move.
    """
    h2 = h * h
    valid = mask[:, None, :].to(x.dtype)  # (B, 1, N) only real points pull
    y = x.clone()
    y_prev = x.clone()
    active = mask.clone()
    for _ in range(max_iter):
        # Only problems with seeds still moving are iterated; within them every seed at once.
        rows = torch.nonzero(active.any(1), as_tuple=True)[0]
        if len(rows) == 0:
            break
        yr, xr, act = y[rows], x[rows], active[rows]
        w = _weights(_sqdist(yr, xr), h2[rows], kernel) * valid[rows]  # (R, N_seeds, N)
        s = w.sum(-1, keepdim=True)
        new = torch.where(s > 0, (w @ xr) / s.clamp_min(torch.finfo(x.dtype).tiny), yr)
        y_prev[rows] = torch.where(act[..., None], yr, y_prev[rows])
        y[rows] = torch.where(act[..., None], new, yr)
        active[rows] = act & ((new - yr).norm(dim=-1) > tol * h[rows, :, 0])
    return y, y_prev


def _mode_strength(y: Tensor, y_prev: Tensor, x: Tensor, mask: Tensor, h: Tensor, kernel: str) -> Tensor:
    """(B, N) strength of each seed's mode: the kernel density of the real points at it (for the flat kernel
    the number of points within the bandwidth of where the seed stood before its last step, as scikit-learn
    counts it); -1 for padding.

    Args:
        y, y_prev: (B, N, D) from :func:`_climb`; x: (B, N, D) points; mask: (B, N); h: (B, 1, 1).
    """
    valid = mask[:, None, :].to(x.dtype)
    strength = (_weights(_sqdist(y_prev if kernel == "flat" else y, x), h * h, kernel) * valid).sum(-1)
    return torch.where(mask, strength, torch.full_like(strength, -1.0))


def _strength_order(y: Tensor, strength: Tensor) -> Tensor:
    """(B, N) seeds strongest first, ties broken by the mode's coordinates, largest first.

    This is scikit-learn's order (it sorts (strength, centre) pairs in reverse), built as stable sorts
    from the least significant key to the most; fully tied seeds keep their index order.

    Args:
        y: (B, N, D) modes; strength: (B, N).
    """
    B, N, D = y.shape
    order = torch.arange(N, device=y.device).expand(B, N)
    for d in reversed(range(D)):
        order = order.gather(1, torch.argsort(-y[..., d].gather(1, order), dim=1, stable=True))
    return order.gather(1, torch.argsort(-strength.gather(1, order), dim=1, stable=True))


def _prune_modes(y: Tensor, order: Tensor, mask: Tensor, h: Tensor) -> Tensor:
    """(B, N) bool, the modes kept: visiting them in ``order``, a mode goes when a kept one lies within
    one bandwidth of it (distance <= h).

    Args:
        y: (B, N, D) modes; order: (B, N) visiting order (:func:`_strength_order`); mask: (B, N) real seeds;
        h: (B, 1, 1) bandwidths.
    """
    B, N = mask.shape
    rank = torch.empty_like(order)
    rank.scatter_(1, order, torch.arange(N, device=y.device).expand(B, N))
    stronger = (rank[:, None, :] < rank[:, :, None]) & (_sqdist(y, y) <= h * h) & mask[:, None, :]  # j beats i
    keep = mask.clone()
    # Greedy pruning in order of strength as a fixed point: after t sweeps the t strongest
    # decisions are final, and it settles as soon as nothing changes.
    for _ in range(N):
        new_keep = mask & ~(stronger & keep[:, None, :]).any(-1)
        if torch.equal(new_keep, keep):
            break
        keep = new_keep
    return keep


def _label_points(x: Tensor, y: Tensor, keep: Tensor, order: Tensor, mask: Tensor) -> MeanShiftResult:
    """Every real point joins its nearest kept mode; kept modes are numbered 0..K-1 in ``order``.

    Args:
        x: (B, N, D) points; y: (B, N, D) modes; keep: (B, N) bool kept modes; order: (B, N) strength order;
        mask: (B, N) real points.
    Returns:
        :class:`MeanShiftResult` with K = the largest number of kept modes of a problem.
    """
    B, N, D = x.shape
    d = _sqdist(x, y).masked_fill(~keep[:, None, :], float("inf"))  # (B, N points, N modes)
    nearest = d.argmin(-1)
    kept_rank = torch.cumsum(keep.gather(1, order).long(), 1) - 1  # position among kept, in strength order
    cid = torch.full_like(order, -1)
    cid.scatter_(1, order, torch.where(keep.gather(1, order), kept_rank, torch.full_like(kept_rank, -1)))
    labels = torch.where(mask, cid.gather(1, nearest), torch.full_like(nearest, -1))
    n_clusters = keep.sum(1)
    K = int(n_clusters.max()) if B else 0
    centres = torch.full((B, max(K, 1), D), float("nan"), dtype=x.dtype, device=x.device)
    bi, mi = torch.nonzero(keep, as_tuple=True)
    centres[bi, cid[bi, mi]] = y[bi, mi]
    return MeanShiftResult(labels, centres[:, :K], n_clusters)


def mean_shift(x: Tensor, bandwidth: float | Tensor, mask: Tensor | None = None, kernel: str = "gaussian",
               max_iter: int = 300, tol: float = 1e-3) -> MeanShiftResult:
    """Batched mean-shift clustering seeded at every point.

    Every seed climbs the kernel density estimate until its shift is at most ``tol * bandwidth``
    (or ``max_iter``); modes are then kept strongest first, dropping any mode within one
    bandwidth of a stronger kept one, and each point joins its nearest kept mode. With
    ``kernel="flat"`` this is scikit-learn's ``MeanShift`` procedure (its stopping rule, mode
    pruning and assignment); ``"gaussian"`` is the normal kernel the seed uses.

    Args:
        x: (B, N, D) points of B independent problems (or (N, D) for one).
        bandwidth: scalar or (B,) kernel bandwidths (Gaussian std, or flat-kernel radius).
        mask: (B, N) bool, True for real points (padding is ignored); default all.
        kernel: "gaussian" or "flat".
    Returns:
        :class:`MeanShiftResult` (without the batch dim if ``x`` had none).
    """
    single = x.dim() == 2
    if single:
        x = x[None]
        mask = None if mask is None else mask[None]
    x, mask, h = _check_mean_shift(x, bandwidth, mask, kernel)
    y, y_prev = _climb(x, mask, h, kernel, max_iter, tol)
    order = _strength_order(y, _mode_strength(y, y_prev, x, mask, h, kernel))
    res = _label_points(x, y, _prune_modes(y, order, mask, h), order, mask)
    if single:
        return MeanShiftResult(res.labels[0], res.centres[0], res.n_clusters[0])
    return res


class GroupSlots(NamedTuple):
    """Where the items of a ragged grouping sit in a padded (G, M) layout.

    ids: (G,) the distinct groups, ascending; row: (S,) and col: (S,) long, each item's slot
    (``padded[row, col] = items``); mask: (G, M) bool, True at the occupied slots.
    """

    ids: Tensor
    row: Tensor
    col: Tensor
    mask: Tensor


def pad_groups(groups: Tensor) -> GroupSlots:
    """Slots of a ragged grouping in a padded (G, M) layout.

    Args:
        groups: (S,) long group index per item (any non-negative ids).
    Returns:
        :class:`GroupSlots` (ids (G,), row (S,), col (S,), mask (G, M)); items keep their order within a group.
    """
    ids, inverse, counts = torch.unique(groups, return_inverse=True, return_counts=True)
    order = torch.argsort(inverse, stable=True)
    start = torch.cumsum(counts, 0) - counts
    col = torch.empty_like(inverse)
    col[order] = torch.arange(len(groups), device=groups.device) - start[inverse[order]]
    M = int(counts.max()) if len(counts) else 0
    mask = torch.arange(M, device=groups.device)[None, :] < counts[:, None]
    return GroupSlots(ids, inverse, col, mask)


def cluster_aspects(direction: Tensor, x_dir: Tensor, groups: Tensor, symmetric: Tensor, axis: Tensor | None = None,
                    bandwidth_unidirectional: float = 0.45, bandwidth_symmetric: float = 0.26,
                    kernel: str = "gaussian") -> Tensor:
    """Aspect cluster of every sample, clustering each group (e.g. a grasp type) separately.

    Args:
        direction: (S, 3) camera directions on the aspect sphere (see :func:`camera_in_object`).
        x_dir: (S, 3) camera X directions.
        groups: (S,) long group of each sample (category x grasp type, or learned types).
        symmetric: (S,) bool, True where the sample's grasp type is rotationally symmetric.
        axis: (S, 3) symmetry axes in the same frame (needed where ``symmetric``).
        bandwidth_unidirectional: bandwidth on the 6-D vectors (chordal units).
        bandwidth_symmetric: bandwidth on the latitude (radians).
    Returns:
        (S,) long cluster index within the sample's group.
    """
    S = direction.shape[0]
    if direction.shape != (S, 3) or x_dir.shape != (S, 3) or groups.shape != (S,) or symmetric.shape != (S,):
        raise ValueError("expected direction (S, 3), x_dir (S, 3), groups (S,), symmetric (S,); got "
                         f"{tuple(direction.shape)}, {tuple(x_dir.shape)}, {tuple(groups.shape)}, "
                         f"{tuple(symmetric.shape)}")
    symmetric = symmetric.to(torch.bool)
    if symmetric.any() and (axis is None or axis.shape != (S, 3)):
        raise ValueError("axis (S, 3) is required for rotationally symmetric samples")
    out = torch.full((S,), -1, dtype=torch.long, device=direction.device)
    for sym, feats, bw in ((False, None, bandwidth_unidirectional), (True, None, bandwidth_symmetric)):
        sel = torch.nonzero(symmetric == sym, as_tuple=True)[0]
        if len(sel) == 0:
            continue
        feats = latitude(direction[sel], axis[sel]) if sym else aspect_vectors(direction[sel], x_dir[sel])
        _, row, col, mask = pad_groups(groups[sel])
        padded = torch.zeros(*mask.shape, feats.shape[-1], dtype=feats.dtype, device=feats.device)
        padded[row, col] = feats
        res = mean_shift(padded, bw, mask, kernel=kernel)
        out[sel] = res.labels[row, col]
    return out


def farthest_point_sampling(x: Tensor, k: int, mask: Tensor | None = None, start: Tensor | None = None) -> Tensor:
    """Indices of ``k`` points per problem spread by greedy farthest-point selection.

    Args:
        x: (B, N, D) points; mask: (B, N) bool real points; start: (B,) first index (default 0).
    Returns:
        (B, k) long indices; -1 where a problem has fewer than k real points.
    """
    if x.dim() != 3:
        raise ValueError(f"expected x of shape (B, N, D), got {tuple(x.shape)}")
    B, N, _ = x.shape
    mask = torch.ones(B, N, dtype=torch.bool, device=x.device) if mask is None else mask
    start = torch.zeros(B, dtype=torch.long, device=x.device) if start is None else start
    idx = torch.full((B, k), -1, dtype=torch.long, device=x.device)
    dist = torch.full((B, N), float("inf"), dtype=x.dtype, device=x.device).masked_fill(~mask, -1.0)
    cur = start
    counts = mask.sum(1)
    ar = torch.arange(B, device=x.device)
    for t in range(k):
        idx[:, t] = torch.where(counts > t, cur, torch.full_like(cur, -1))
        d = (x - x[ar, cur][:, None]).norm(dim=-1)
        dist = torch.minimum(dist, d).masked_fill(~mask, -1.0)
        dist[ar, cur] = -1.0
        cur = dist.argmax(1)
    return idx
