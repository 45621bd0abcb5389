"""Codebook of PAS types: threshold clustering under the PAS dissimilarity, medoids as types (seed §2.4.2).

Ferrari et al. (2008, 2010) group PAS descriptors with a dissimilarity threshold
and represent each group by its most central member; those members are the PAS
types, and the seed's codebook C is the set of them. D is not Euclidean (angles
wrap, lengths compare by log ratio), so centres are medoids, never means.

Clustering here is leader clustering refined by medoid reassignment: visit the
PAS from strongest to weakest; each PAS not yet taken starts a cluster and takes
every untaken PAS with D < ``threshold``; then alternate "medoid of every
cluster" and "every PAS to its nearest medoid within the threshold" a few
times; drop clusters smaller than ``min_size``. The leader pass is sequential by
nature (a loop over clusters, each step one vector operation over all PAS); the
refinement is vectorised, in blocks of bounded memory (the N x N dissimilarities of
a category's tens of thousands of PAS are never held at once). The seed's settings (Table 8.1) are a difference
threshold of 4.0 and 30 PAS types, which ``threshold`` and ``max_types`` set.

Test-time assignment is soft: a PAS matches every type with D < ``tau`` with
weight ``1 - D / tau``, the weighting used for Hough votes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from graspnet_affordance.vision.pas import pas_distance

__all__ = ["PASCodebook", "learn_codebook", "cluster_medoids", "assign_types", "soft_assign", "CODEBOOK_THRESHOLD"]

# D below which a PAS joins a cluster: learn_codebook's default and the visual stages'
# (visual_learning.learning.codebook_threshold). The seed's Table 8.1 value; over five leave-one-object-out folds it
# gets more views right than 1.0 (docs/detector.md, docs/history.md).
CODEBOOK_THRESHOLD = 4.0


@dataclass
class PASCodebook:
    """PAS types.

    Attributes:
        types: (T, 6) medoid descriptors, largest cluster first.
        size: (T,) int, members per cluster.
        medoid: (T,) int, index of each type's medoid in the descriptors the codebook was learnt from.
        threshold: the clustering threshold on D.
        rotation_invariant: descriptor variant; w_r, w_theta: distance weights.
    """

    types: Tensor
    size: Tensor
    medoid: Tensor
    threshold: float
    rotation_invariant: bool = False
    w_r: float = 4.0
    w_theta: float = 2.0

    def __len__(self) -> int:
        return int(self.types.shape[0])

    def distance(self, descriptors: Tensor | np.ndarray) -> Tensor:
        """(N, 6) descriptors -> (N, T) dissimilarities to the types."""
        d = torch.as_tensor(descriptors, dtype=self.types.dtype, device=self.types.device)
        return pas_distance(d, self.types, self.w_r, self.w_theta, rotation_invariant=self.rotation_invariant)


def cluster_medoids(dist: Tensor, labels: Tensor, n_clusters: int) -> Tensor:
    """Medoid of each cluster: the member with the smallest summed dissimilarity to its cluster.

    Args:
        dist: (N, N) dissimilarities; labels: (N,) int in [0, n_clusters) or -1 (no cluster).
    Returns:
        (n_clusters,) int medoid indices (-1 for an empty cluster).
    """
    same = (labels[:, None] == labels[None, :]) & (labels[:, None] >= 0)
    return _medoids_from_cost(torch.where(same, dist, torch.zeros_like(dist)).sum(1), labels, n_clusters)


def _medoids_from_cost(cost: Tensor, labels: Tensor, n_clusters: int) -> Tensor:
    """(n_clusters,) the member of least ``cost`` (N,) per cluster, the lowest index on ties; -1 if empty."""
    cost = torch.where(labels >= 0, cost, torch.full_like(cost, float("inf")))
    best = torch.full((n_clusters,), float("inf"), dtype=cost.dtype, device=cost.device)
    lab = labels.clamp_min(0)
    best = best.scatter_reduce(0, lab, cost, reduce="amin")
    at_min = (labels >= 0) & (cost == best[lab])
    n = cost.shape[0]
    idx = torch.where(at_min, torch.arange(n, device=cost.device), torch.full_like(labels, n))
    med = torch.full((n_clusters,), n, dtype=labels.dtype, device=labels.device).scatter_reduce(
        0, lab, idx, reduce="amin"
    )
    return torch.where(med < n, med, torch.full_like(med, -1))


class _Dissimilarity:
    """D between blocks of the descriptors ``d`` (N, 6): ``dist(rows, cols)`` -> (len(rows), len(cols)).
    D is symmetric, so one direction serves both (to the last bit only up to rounding: the vectorised and the
    scalar path of an elementwise op can differ by an ulp, so a block's layout can decide an exact tie)."""

    def __init__(self, d: Tensor, w_r: float, w_theta: float, rotation_invariant: bool):
        self.d, self.kw = d, {"w_r": w_r, "w_theta": w_theta, "rotation_invariant": rotation_invariant}

    def __call__(self, rows: Tensor | slice, cols: Tensor | slice) -> Tensor:
        return pas_distance(self.d[rows], self.d[cols], **self.kw)


def _nearest(dist: _Dissimilarity, n: int, targets: Tensor, chunk: int) -> tuple[Tensor, Tensor]:
    """(n,) D to the nearest of ``targets`` (K,) and its position in ``targets``, in row blocks of ``chunk``
    elements."""
    rows = max(1, chunk // max(1, targets.numel()))
    parts = [dist(slice(i, i + rows), targets).min(1) for i in range(0, n, rows)]
    return torch.cat([p.values for p in parts]), torch.cat([p.indices for p in parts])


def _cluster_cost(dist: _Dissimilarity, labels: Tensor, chunk: int) -> Tensor:
    """(N,) summed D from each clustered PAS to the members of its cluster (inf where unclustered).

    Members sorted by cluster make the same-cluster pairs a block diagonal; each block of rows is
    compared with the columns its clusters span, so no more than about ``chunk`` elements at once."""
    n = labels.shape[0]
    cost = torch.full((n,), float("inf"), dtype=dist.d.dtype, device=labels.device)
    member = torch.nonzero(labels >= 0).flatten()
    if member.numel() == 0:
        return cost
    order = member[torch.sort(labels[member], stable=True).indices]
    lab = labels[order]
    size = torch.bincount(lab)
    end = torch.cumsum(size, 0)
    start = end - size
    m = int(size.max())
    rows = max(1, math.isqrt(m * m + chunk) - m)  # a block spans at most rows + 2 m columns: rows (rows + 2 m) <= chunk
    out = torch.empty(order.numel(), dtype=cost.dtype, device=cost.device)
    for i in range(0, order.numel(), rows):  # a loop over memory blocks, not over clusters
        r = slice(i, min(i + rows, order.numel()))
        c0, c1 = int(start[lab[r.start]]), int(end[lab[r.stop - 1]])
        block = dist(order[r], order[c0:c1])
        same = lab[r, None] == lab[None, c0:c1]
        out[r] = torch.where(same, block, torch.zeros_like(block)).sum(1)
    return cost.index_put((order,), out)


def _check_descriptors(descriptors: Tensor | np.ndarray, threshold: float, chunk_elements: int) -> Tensor:
    """(N, 6) floating descriptors (integers become float64), N >= 1, or a ValueError naming the bad argument."""
    d = torch.as_tensor(descriptors)
    if not d.is_floating_point():
        d = d.double()
    if d.dim() != 2 or d.shape[1] != 6:
        raise ValueError(f"descriptors: expected (N, 6), got {tuple(d.shape)}")
    if threshold <= 0:
        raise ValueError(f"threshold must be positive, got {threshold}")
    if chunk_elements < 1:
        raise ValueError(f"chunk_elements must be >= 1, got {chunk_elements}")
    if d.shape[0] == 0:
        raise ValueError("descriptors: need at least one PAS to learn a codebook")
    return d


def _leader_order(strength: Tensor | np.ndarray | None, d: Tensor) -> Tensor:
    """(N,) the order in which PAS may lead clusters: strongest first (ties in input order), or the input
    order without ``strength`` (N,)."""
    n = d.shape[0]
    if strength is None:
        return torch.arange(n, device=d.device)
    s = torch.as_tensor(strength, device=d.device)
    if s.shape != (n,):
        raise ValueError(f"strength: expected ({n},), got {tuple(s.shape)}")
    return torch.sort(-s.to(d.dtype), stable=True).indices


def _leader_pass(dist: _Dissimilarity, order: Tensor, threshold: float) -> tuple[Tensor, Tensor]:
    """Leader clustering: the first PAS in ``order`` not yet taken leads a new cluster and takes every untaken
    PAS with D < ``threshold``, until all are taken.

    Sequential by nature: one step per cluster, each one vector operation over the untaken PAS.

    Args:
        dist: the dissimilarity of the N descriptors; order: (N,) visiting order.
    Returns:
        labels (N,) long cluster of every PAS (0..K-1 in order of creation), leaders (K,) long.
    """
    n = order.shape[0]
    device = order.device
    labels = torch.full((n,), -1, dtype=torch.long, device=device)
    leaders = []
    taken = torch.zeros(n, dtype=torch.bool, device=device)
    while not bool(taken.all()):
        i = int(order[~taken[order]][0])
        free = torch.nonzero(~taken).flatten()
        members = free[dist(slice(i, i + 1), free)[0] < threshold]
        labels[members] = len(leaders)
        labels[i] = len(leaders)
        taken[members] = True
        taken[i] = True
        leaders.append(i)
    return labels, torch.tensor(leaders, dtype=torch.long, device=device)


def _refine_medoids(dist: _Dissimilarity, labels: Tensor, medoid: Tensor, threshold: float, iterations: int,
                    chunk: int) -> tuple[Tensor, Tensor]:
    """Alternate "every PAS to its nearest medoid within the threshold" and "medoid of every cluster".

    Args:
        dist: the dissimilarity of the N descriptors; labels: (N,) clusters of the leader pass;
        medoid: (K,) long, the leaders; iterations: rounds; chunk: elements per block of D.
    Returns:
        labels (N,) long (-1: no medoid within the threshold) and medoid (K,) long after the rounds; a
        medoid always stays in its own cluster.
    """
    n, k = labels.shape[0], medoid.shape[0]
    for _ in range(iterations):
        nearest, lab = _nearest(dist, n, medoid, chunk)
        labels = torch.where(nearest < threshold, lab, torch.full_like(lab, -1))
        labels[medoid] = torch.arange(k, device=labels.device)
        medoid = _medoids_from_cost(_cluster_cost(dist, labels, chunk), labels, k)
    return labels, medoid


def _largest_clusters(labels: Tensor, k: int, min_size: int, max_types: int | None) -> tuple[Tensor, Tensor]:
    """The clusters kept as types: at least ``min_size`` members, largest first (ties by index), at most
    ``max_types`` of them.

    Args:
        labels: (N,) long cluster per PAS in [0, k) or -1.
    Returns:
        keep (T,) long cluster indices and size (k,) members of every cluster.
    """
    size = torch.bincount(labels[labels >= 0], minlength=k)
    keep = torch.nonzero(size >= min_size).flatten()
    keep = keep[torch.sort(-size[keep], stable=True).indices]
    if max_types is not None:
        keep = keep[:max_types]
    return keep, size


def learn_codebook(
    descriptors: Tensor | np.ndarray,
    strength: Tensor | np.ndarray | None = None,
    threshold: float = CODEBOOK_THRESHOLD,
    iterations: int = 3,
    min_size: int = 2,
    max_types: int | None = None,
    rotation_invariant: bool = False,
    w_r: float = 4.0,
    w_theta: float = 2.0,
    chunk_elements: int = 1 << 16,
) -> PASCodebook:
    """Cluster PAS descriptors into types (leader clustering + medoid refinement).

    Args:
        descriptors: (N, 6) PAS descriptors (float32 or float64, any device).
        strength: (N,) PAS strengths; stronger PAS lead clusters first (default: input order).
        threshold: D below which a PAS joins a cluster (default :data:`CODEBOOK_THRESHOLD`, the seed's 4.0).
        iterations: medoid / reassignment rounds after the leader pass.
        min_size: smaller clusters are dropped.
        max_types: keep at most this many types, largest clusters first (the seed: 30).
        chunk_elements: dissimilarities are computed in blocks of about this many (the N x N matrix of a large
            category, tens of thousands of PAS, would not fit in memory; blocks that stay in cache are also
            several times faster than whole planes); the result does not depend on it (up to exact ties at
            the last bit).
    Returns:
        :class:`PASCodebook`.
    """
    d = _check_descriptors(descriptors, threshold, chunk_elements)
    dist = _Dissimilarity(d, w_r, w_theta, rotation_invariant)
    labels, leaders = _leader_pass(dist, _leader_order(strength, d), threshold)
    labels, medoid = _refine_medoids(dist, labels, leaders, threshold, iterations, chunk_elements)
    keep, size = _largest_clusters(labels, len(leaders), min_size, max_types)
    return PASCodebook(
        types=d[medoid[keep]].clone(),
        size=size[keep],
        medoid=medoid[keep],
        threshold=float(threshold),
        rotation_invariant=rotation_invariant,
        w_r=w_r,
        w_theta=w_theta,
    )


def assign_types(codebook: PASCodebook, descriptors: Tensor | np.ndarray) -> tuple[Tensor, Tensor]:
    """Nearest type of each PAS under D.

    Args:
        descriptors: (N, 6).
    Returns:
        index (N,) int nearest type, distance (N,) its D.
    """
    dist, index = codebook.distance(descriptors).min(1)
    return index, dist


def soft_assign(codebook: PASCodebook, descriptors: Tensor | np.ndarray, tau: float | None = None) -> Tensor:
    """Soft assignment weights ``max(0, 1 - D / tau)`` of each PAS to every type.

    Args:
        descriptors: (N, 6).
        tau: assignment radius; default 1.2 x the clustering threshold (slightly above it, as suggested).
    Returns:
        (N, T) weights in [0, 1].
    """
    tau = 1.2 * codebook.threshold if tau is None else tau
    if tau <= 0:
        raise ValueError(f"tau must be positive, got {tau}")
    return (1.0 - codebook.distance(descriptors) / tau).clamp_min(0.0)
