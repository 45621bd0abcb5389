"""Similarity of objects by how they are grasped (§5.3, Eq. 5.2) and its graph.

``L[i, j]`` is Eq. 5.1 with model i and the samples of object j: the best mean
log-density per sample of object j's grasps under object i's model after
alignment (the MEAN, so that objects with different sample counts compare).
Eq. 5.2 symmetrises it, ``s_ij = min(L_ij, L_ji)``, and the seed's weighted
adjacency is ``m_ij = max(s_ij, 0) / max(s_ii, s_jj)``.

The seed's threshold 0 on ``s`` is not unit-free: positions in metres with
centimetre spreads give log-densities of several nats per sample even for poor
fits, and a change of units shifts every L by the same constant. Two
normalisations that are invariant to that shift are provided:

* ``relative_log_likelihood``: L minus a reference log-density of the data
  (a single Gaussian fitted to the object's own positions, uniform
  orientation). Then 0 means "explains object j no better than a structureless
  blob of the right size", and the seed's formulas apply unchanged.
* ``gap_adjacency``: ``exp(s_ij - max(s_ii, s_jj))``, the per-sample
  (geometric mean) likelihood ratio against the better self-fit, with an edge
  when the gap is under ``tau`` nats per sample.

The expensive part is L (all ordered pairs); ``threshold_sweep`` re-clusters
from a fixed s for any number of thresholds at the cost of HCS alone.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor, nn

from .align import Alignment, LogProbFn, ObjectAligner, mixture_log_prob_fn
from .hcs import modified_hcs
from .metrics import adjusted_rand_index, rand_index

__all__ = [
    "gap_adjacency",
    "log_likelihood_gap",
    "pad_samples",
    "pair_log_likelihood",
    "pairwise_log_likelihood",
    "reference_log_density",
    "relative_log_likelihood",
    "sample_centroids",
    "similarity_matrix",
    "threshold_sweep",
    "weighted_adjacency",
]


def pad_samples(p_list: list[Tensor], q_list: list[Tensor]) -> tuple[Tensor, Tensor, Tensor]:
    """Stack per-object samples of different counts N_j into padded tensors.

    Args:
        p_list: J tensors (N_j, 3) of hand positions.
        q_list: J tensors (N_j, 4) of unit quaternions.
    Returns:
        p (J, N, 3), q (J, N, 4), mask (J, N) bool with N = max N_j.
    """
    if len(p_list) != len(q_list) or not p_list:
        raise ValueError(f"p_list and q_list: need the same non-zero length, got {len(p_list)}, {len(q_list)}")
    N = max(x.shape[0] for x in p_list)
    ref = p_list[0]
    p = ref.new_zeros(len(p_list), N, 3)
    q = ref.new_zeros(len(p_list), N, 4)
    q[..., 0] = 1.0
    mask = torch.zeros(len(p_list), N, dtype=torch.bool, device=ref.device)
    for j, (pj, qj) in enumerate(zip(p_list, q_list, strict=True)):
        if pj.dim() != 2 or pj.shape[1] != 3 or qj.shape != pj.shape[:1] + (4,):
            raise ValueError(f"object {j}: expected (N, 3) and (N, 4), got {tuple(pj.shape)}, {tuple(qj.shape)}")
        p[j, : len(pj)], q[j, : len(qj)], mask[j, : len(pj)] = pj, qj, True
    return p, q, mask


def sample_centroids(p: Tensor, mask: Tensor | None = None) -> Tensor:
    """Centroids of each object's hand positions: p (J, N, 3), mask (J, N) -> (J, 3)."""
    if mask is None:
        return p.mean(-2)
    w = mask.to(p.dtype).unsqueeze(-1)
    return (p * w).sum(-2) / w.sum(-2).clamp_min(1.0)


def pairwise_log_likelihood(
    model: nn.Module | LogProbFn,
    p: Tensor,
    q: Tensor,
    mask: Tensor | None = None,
    aligner: ObjectAligner | None = None,
    model_centroids: Tensor | None = None,
    sample_keys: Tensor | None = None,
) -> tuple[Tensor, Alignment]:
    """Eq. 5.1 for every (model i, data j) pair, all pairs and starts in one batch.

    Args:
        model: PoseMixture with batch shape (I,), or a log-density callable
            taking (..., I, N, 3), (..., I, N, 4) and returning (..., I, N).
        p: (J, N, 3), q: (J, N, 4) samples of the J objects; mask (J, N).
        aligner: the search; default ``ObjectAligner()``.
        model_centroids: (I, 3) centroids of model i's own samples, the
            translation start; default: the data centroids when I == J (the
            usual case, same objects), else the seed's p^ = 0.
        sample_keys: optional (J, N) keys of the data objects' samples (``ObjectAligner``):
            keys drawn per object make each L independent of how the pairs are batched.
    Returns:
        L: (I, J) mean log-density per sample, model i, data j.
        alignment: Alignment with batch shape (I, J) mapping object j into i.
    """
    if p.dim() != 3:
        raise ValueError(f"p: expected shape (J, N, 3), got {tuple(p.shape)}")
    fn = mixture_log_prob_fn(model) if isinstance(model, nn.Module) else model
    J, N = p.shape[:2]
    I = model.log_weights.shape[0] if isinstance(model, nn.Module) else J
    if model_centroids is None and I == J:
        model_centroids = sample_centroids(p, mask)
    target = None if model_centroids is None else model_centroids.to(p).unsqueeze(0).expand(J, I, 3)
    pe = p.unsqueeze(1).expand(J, I, N, 3)
    qe = q.unsqueeze(1).expand(J, I, N, 4)
    me = None if mask is None else mask.unsqueeze(1).expand(J, I, N)
    keys = None if sample_keys is None else sample_keys.unsqueeze(1)  # (J, 1, N), broadcast over models
    found = (aligner or ObjectAligner())(fn, pe, qe, mask=me, target_centroid=target, sample_keys=keys)  # (J, I)
    found = Alignment(*(v.transpose(0, 1) for v in found.__dict__.values()))
    return found.log_likelihood, found


def pair_log_likelihood(
    model: nn.Module,
    p: Tensor,
    q: Tensor,
    rows: Tensor,
    cols: Tensor,
    mask: Tensor | None = None,
    aligner: ObjectAligner | None = None,
    model_centroids: Tensor | None = None,
    sample_keys: Tensor | None = None,
) -> tuple[Tensor, Alignment]:
    """Eq. 5.1 for a list of (model i, data j) pairs, all pairs and starts in one batch.

    ``pairwise_log_likelihood`` computes the whole (I, J) matrix; this computes only the pairs
    asked for (the diagonal, or the pairs a screen kept), with the same search.

    Args:
        model: PoseMixture with batch shape (I,).
        p: (J, N, 3), q: (J, N, 4) samples of the J objects; mask (J, N).
        rows: (P,) model index i of each pair; cols: (P,) data index j of each pair.
        aligner: the search; default ``ObjectAligner()``.
        model_centroids: (I, 3) centroids of model i's own samples, the translation start
            (None: the seed's p^ = 0).
        sample_keys: optional (J, N) keys of the data objects' samples (``ObjectAligner``).
    Returns:
        L: (P,) mean log-density per sample of data j under model i after alignment.
        alignment: Alignment with batch shape (P,) mapping object j into i.
    """
    if p.dim() != 3:
        raise ValueError(f"p: expected shape (J, N, 3), got {tuple(p.shape)}")
    rows, cols = torch.as_tensor(rows, device=p.device).long(), torch.as_tensor(cols, device=p.device).long()
    if rows.shape != cols.shape or rows.dim() != 1:
        raise ValueError(f"rows, cols: expected two (P,) index tensors, got {tuple(rows.shape)}, {tuple(cols.shape)}")
    fn = mixture_log_prob_fn(model.select(rows))
    target = None if model_centroids is None else model_centroids.to(p)[rows]
    found = (aligner or ObjectAligner())(fn, p[cols], q[cols], mask=None if mask is None else mask[cols],
                                         target_centroid=target,
                                         sample_keys=None if sample_keys is None else sample_keys[cols])
    return found.log_likelihood, found


def similarity_matrix(L: Tensor) -> Tensor:
    """Eq. 5.2: ``s_ij = min(L_ij, L_ji)``; L (n, n) -> s (n, n)."""
    if L.dim() != 2 or L.shape[0] != L.shape[1]:
        raise ValueError(f"L: expected a square (n, n) matrix, got {tuple(L.shape)}")
    return torch.minimum(L, L.transpose(0, 1))


def weighted_adjacency(s: Tensor, threshold: float = 0.0) -> Tensor:
    """The seed's normalised adjacency, with the threshold as a reference level.

    ``m_ij = max(s_ij - t, 0) / max(s_ii - t, s_jj - t)`` for i != j, 0 on the
    diagonal and where the denominator is <= 0. With t = 0 this is exactly the
    seed's formula; m_ij > 0 exactly when s_ij > t, so ``modified_hcs(m, 0)``
    thresholds s at t.

    Args:
        s: (n, n) similarity scores (Eq. 5.2).
        threshold: t, in the units of s.
    Returns:
        (n, n) weights in [0, 1] (when s_ii >= s_ij, as for ML self-fits).
    """
    if s.dim() != 2 or s.shape[0] != s.shape[1]:
        raise ValueError(f"s: expected a square (n, n) matrix, got {tuple(s.shape)}")
    d = s.diagonal() - threshold
    denom = torch.maximum(d.unsqueeze(0), d.unsqueeze(1))
    m = (s - threshold).clamp_min(0.0) / denom.clamp_min(torch.finfo(s.dtype).tiny)
    m = torch.where(denom > 0, m, torch.zeros_like(m))
    return m.fill_diagonal_(0.0)


def log_likelihood_gap(s: Tensor) -> Tensor:
    """``s_ij - max(s_ii, s_jj)`` (nats per sample), unchanged by a change of units."""
    d = s.diagonal()
    return s - torch.maximum(d.unsqueeze(0), d.unsqueeze(1))


def gap_adjacency(s: Tensor, tau: float) -> Tensor:
    """Unit-free adjacency ``exp(gap_ij)`` where ``gap_ij > -tau``, else 0 (diagonal 0).

    Args:
        s: (n, n) similarity scores; tau: allowed gap in nats per sample (> 0).
    Returns:
        (n, n) weights in [0, 1].
    """
    if tau <= 0:
        raise ValueError(f"tau: expected > 0, got {tau}")
    g = log_likelihood_gap(s)
    m = torch.where(g > -tau, g.clamp_max(0.0).exp(), torch.zeros_like(g))
    return m.fill_diagonal_(0.0)


def reference_log_density(p: Tensor, mask: Tensor | None = None) -> Tensor:
    """Mean log-density of each object's samples under a structureless reference.

    The reference is one Gaussian on positions fitted by maximum likelihood to
    the object's own positions, times the uniform orientation density (log 1 =
    0 in the normalised-uniform convention of the mixtures). At the ML fit the
    mean log-density is ``-(3 log 2 pi + log det Sigma + 3) / 2`` in closed form.

    Args:
        p: (J, N, 3) positions; mask: optional (J, N).
    Returns:
        (J,) reference mean log-densities, in the units of L.
    """
    _, cov, _ = reference_blob(p, mask)
    return -0.5 * (3.0 * math.log(2.0 * math.pi) + torch.logdet(cov) + 3.0)


def reference_blob(p: Tensor, mask: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """The reference blob: each object's maximum-likelihood Gaussian on its positions (the covariance
    regularised by 1e-12 x its trace).

    Args:
        p: (J, N, 3) positions; mask: optional (J, N).
    Returns:
        centre (J, 3), covariance (J, 3, 3) and the sample weights (J, N) (the mask as p's dtype, ones without).
    """
    w = torch.ones(p.shape[:-1], dtype=p.dtype, device=p.device) if mask is None else mask.to(p.dtype)
    n = w.sum(-1, keepdim=True).clamp_min(1.0)
    c = (p * w.unsqueeze(-1)).sum(-2) / n
    d = (p - c.unsqueeze(-2)) * w.unsqueeze(-1).sqrt()
    cov = d.transpose(-1, -2) @ d / n.unsqueeze(-1)
    eps = 1e-12 * cov.diagonal(dim1=-2, dim2=-1).sum(-1).clamp_min(1e-30)
    return c, cov + eps[..., None, None] * torch.eye(3, dtype=p.dtype, device=p.device), w


def relative_log_likelihood(L: Tensor, reference: Tensor) -> Tensor:
    """L (I, J) minus the reference of each DATA object j: reference (J,) -> (I, J)."""
    if reference.shape != L.shape[1:]:
        raise ValueError(f"reference: expected shape ({L.shape[1]},), got {tuple(reference.shape)}")
    return L - reference.unsqueeze(0)


def threshold_sweep(s: Tensor, thresholds, labels_true=None, mode: str = "seed") -> list[dict]:
    """Cluster from one similarity matrix for many thresholds (cheap: HCS only).

    Args:
        s: (n, n) similarity scores (raw or relative L symmetrised).
        thresholds: iterable of t (mode "seed": ``weighted_adjacency(s, t)``)
            or of tau (mode "gap": ``gap_adjacency(s, tau)``).
        labels_true: optional (n,) ground-truth categories.
        mode: "seed" or "gap".
    Returns:
        one dict per threshold: threshold, edges (count), clusters (count),
        labels (n,) and, with labels_true, rand and ari.
    """
    if mode not in ("seed", "gap"):
        raise ValueError(f"mode: expected 'seed' or 'gap', got {mode!r}")
    rows = []
    for t in thresholds:
        m = weighted_adjacency(s, float(t)) if mode == "seed" else gap_adjacency(s, float(t))
        result = modified_hcs(m, 0.0)
        row = {
            "threshold": float(t),
            "edges": int(np.count_nonzero(np.triu(m.detach().cpu().numpy() > 0, k=1))),
            "clusters": int(result.labels.max() + 1),
            "labels": result.labels,
        }
        if labels_true is not None:
            row["rand"] = rand_index(labels_true, result.labels)
            row["ari"] = adjusted_rand_index(labels_true, result.labels)
        rows.append(row)
    return rows
