"""The similarity per grasp type: every grasp type of an object must be explained, not the average.

L_ij of Eq. 5.1 is a mean over object j's samples, so a grasp type that object i's model lacks costs
only its share of the samples: a subset category (grasp types A, B) explains a superset's data (A, B, H)
well on average when H is a third of it, and the mean hides the type it misses. Here the samples of
object j are split by its own proto-grasp components (the responsibilities of object j's own model at
its own samples, so that a sample belongs to the grasp type object j's model gives it), and for every
pair and component k of j

    L_ij^k = sum_n r_jnk log p(A_ij g_jn | M_i) / sum_n r_jnk,

the mean log-density of component k's samples under model i after the pair's alignment A_ij (the one
the search found for L_ij: no other search), and the same mean of the reference blob's log-density
(``reference_log_density``'s Gaussian on object j's positions), B_j^k. The share-weighted mean of the
components is L_ij itself (the responsibilities sum to 1 per sample), and of the B_j^k the reference.

A component's ratio is the share of its own self-fit advantage over the blob that model i keeps,

    rho_ij^k = (L_ij^k - B_j^k) / (L_jj^k - B_j^k),

1 on the diagonal. Its shortfall counts in proportion to the component's share of object j's samples, up to
an even share (1 / K_j of them, K_j the object's components): a grasp type at an even share or more counts
fully, one with a tenth of the samples among three types (a share of 0.3 of an even one) with 0.3 of its
shortfall,

    rho~_ij^k = 1 - (1 - rho_ij^k) min(1, K_j pi_jk).

(Proto-grasp fits of one category differ in how finely they split small types: an object whose fit merged a
small type into a neighbour's component has a broader model there, which explains another object's tight
component of that type at about half its self-fit. Counted in full, that shortfall splits the category; a
type missing altogether, as across a nested pair, falls far below 0, and after the discount still well below
the shortfall of a coarse fit. docs/categorize.md, the panel's ``few`` set.)

The pair's ratio is the smallest over object j's components (the worst explained grasp type), and the
per-type log-likelihood is the object-level L at which object j's self-fit share equals it, capped at L:

    L~_ij = min(L_ij, R_j + min_k rho~_ij^k (L_jj - R_j)),  L~_jj = L_jj.

Every edge rule then applies to L~ unchanged (``EdgeRule(similarity="type")``), and since L~ <= L, an
edge under the per-type similarity is an edge under the object-level one: ``edge_levels`` (from the
self-fits alone) stay necessary conditions. (The object-level ratio (L_ij - R_j) / (L_jj - R_j) is the mean
of the rho_ij^k weighted by pi_k (L_jj^k - B_j^k), so without the share discount the cap binds only where a
component is left out.) A component that is no better than the blob under its own model (L_jj^k <= B_j^k)
carries no type to miss and is left out of the minimum; an object with no other component keeps L.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from .align import Alignment, mixture_log_prob_fn
from .similarity import reference_blob

__all__ = [
    "TypeScores",
    "component_responsibilities",
    "reference_sample_log_density",
    "aligned_sample_log_density",
    "type_scores",
    "type_ratios",
    "type_log_likelihood",
]


@dataclass(frozen=True)
class TypeScores:
    """Per-component statistics of every (model i, data j) pair; K components per object (padded).

    Attributes:
        log_likelihood: (I, J, K) L_ij^k, mean log-density of the samples of object j's component k under
            model i after the pair's alignment; NaN where the component holds no samples (padding).
        reference: (J, K) B_j^k, the reference blob's mean log-density on those samples (NaN likewise).
        share: (J, K) pi_jk, the component's share of object j's samples (0 for padding).
    """

    log_likelihood: Tensor
    reference: Tensor
    share: Tensor

    def select(self, rows: Tensor, cols: Tensor) -> Tensor:
        """(P, K) L_ij^k at the pairs (rows[p], cols[p])."""
        return self.log_likelihood[rows, cols]


def component_responsibilities(models: nn.Module, p: Tensor, q: Tensor, mask: Tensor | None = None) -> Tensor:
    """Each object's samples split among its own model's components.

    Args:
        models: PoseMixture with batch shape (J,) and K (padded) components, object j's model at j.
        p: (J, N, 3), q: (J, N, 4) object j's samples in its own frame; mask: optional (J, N), True for
            real samples.
    Returns:
        (J, N, K) responsibilities r_jnk of model j at its sample n (rows sum to 1 at real samples, 0 at
        padding and for padded components).
    """
    r = models.responsibilities(p, q)
    if mask is not None:
        r = torch.where(mask.unsqueeze(-1), r, torch.zeros_like(r))
    return r


def reference_sample_log_density(p: Tensor, mask: Tensor | None = None) -> Tensor:
    """Log-density of every sample under the reference blob of ``reference_log_density``.

    The blob is one Gaussian on positions fitted by maximum likelihood to the object's own positions
    (covariance floored by 1e-12 tr(Sigma) I, as there) times the uniform orientation density (log 1 = 0),
    so the masked mean over an object's samples is ``reference_log_density`` (at the ML fit the mean
    squared Mahalanobis distance is 3).

    Args:
        p: (J, N, 3) positions; mask: optional (J, N).
    Returns:
        (J, N) log-densities, 0 at padding.
    """
    c, cov, w = reference_blob(p, mask)
    tril = torch.linalg.cholesky(cov)  # (J, 3, 3)
    z = torch.linalg.solve_triangular(tril.unsqueeze(-3), (p - c.unsqueeze(-2)).unsqueeze(-1), upper=False)
    maha = z.squeeze(-1).square().sum(-1)  # (J, N)
    log_det = 2.0 * torch.log(tril.diagonal(dim1=-2, dim2=-1)).sum(-1, keepdim=True)
    out = -0.5 * (3.0 * math.log(2.0 * math.pi) + log_det + maha)
    return out * w


def aligned_sample_log_density(
    models: nn.Module,
    p: Tensor,
    q: Tensor,
    rows: Tensor,
    cols: Tensor,
    alignment: Alignment,
    mask: Tensor | None = None,
    max_elements: int = 2**22,
) -> Tensor:
    """Per-sample log-density of object cols[p]'s samples under model rows[p] after the pair's alignment.

    Args:
        models: PoseMixture with batch shape (I,).
        p: (J, N, 3), q: (J, N, 4) the data objects' samples; mask: optional (J, N).
        rows, cols: (P,) model index i and data index j of each pair.
        alignment: Alignment with batch shape (P,), mapping object cols[p] into rows[p]'s frame.
        max_elements: memory bound, pairs are evaluated in chunks of at most this many (pair x sample x 4K)
            density terms.
    Returns:
        (P, N) log-densities in the models' dtype, 0 at padding.
    """
    dtype = models.component_means.dtype
    P, N = rows.shape[0], p.shape[-2]
    out = p.new_zeros((P, N), dtype=dtype)
    chunk = max(1, max_elements // max(1, N * 4 * models.log_weights.shape[-1]))  # the (P, N, 4K) features
    for s in range(0, P, chunk):
        r, c = rows[s : s + chunk], cols[s : s + chunk]
        a = Alignment(*(v[s : s + chunk].to(dtype) for v in alignment.__dict__.values()))
        x, y = a.apply(p[c].to(dtype), q[c].to(dtype))
        lp = mixture_log_prob_fn(models.select(r))(x, y)  # (P_c, N)
        if mask is not None:
            lp = torch.where(mask[c], lp, torch.zeros_like(lp))
        out[s : s + chunk] = lp
    return out


def type_scores(
    models: nn.Module,
    p: Tensor,
    q: Tensor,
    alignment: Alignment,
    mask: Tensor | None = None,
    max_elements: int = 2**22,
) -> TypeScores:
    """``TypeScores`` of every ordered pair from the alignments of ``pairwise_log_likelihood``.

    Args:
        models: PoseMixture with batch shape (n,) (object i's model at i), K components.
        p: (n, N, 3), q: (n, N, 4) each object's samples in its own frame; mask: optional (n, N).
        alignment: Alignment with batch shape (n, n), entry (i, j) mapping object j into object i's frame.
        max_elements: memory bound of ``aligned_sample_log_density``.
    Returns:
        TypeScores with log_likelihood (n, n, K), reference and share (n, K), in the models' dtype.
    """
    n = models.log_weights.shape[0]
    dtype = models.component_means.dtype
    p, q = p.to(dtype), q.to(dtype)
    if mask is not None:  # padding at the centroid, as in the search: the models never see garbage
        w = mask.to(dtype).unsqueeze(-1)
        c = (p * w).sum(-2, keepdim=True) / w.sum(-2, keepdim=True).clamp_min(1.0)
        p = torch.where(mask.unsqueeze(-1), p, c)
        q = torch.where(mask.unsqueeze(-1), q, q.new_tensor([1.0, 0.0, 0.0, 0.0]))
    resp = component_responsibilities(models, p, q, mask)  # (n, N, K)
    count = resp.sum(-2)  # (n, K)
    total = count.sum(-1, keepdim=True).clamp_min(torch.finfo(dtype).tiny)
    empty = count <= 0
    denom = torch.where(empty, torch.ones_like(count), count)
    nan = torch.full_like(count, math.nan)
    blob = reference_sample_log_density(p, mask)  # (n, N)
    reference = torch.where(empty, nan, (resp * blob.unsqueeze(-1)).sum(-2) / denom)
    rows, cols = (g.reshape(-1) for g in torch.meshgrid(torch.arange(n, device=p.device),
                                                       torch.arange(n, device=p.device), indexing="ij"))
    flat = Alignment(*(v.reshape((n * n,) + v.shape[2:]) for v in alignment.__dict__.values()))
    lp = aligned_sample_log_density(models, p, q, rows, cols, flat, mask, max_elements).reshape(n, n, -1)
    L = torch.einsum("ijn,jnk->ijk", lp, resp) / denom.unsqueeze(0)
    L = torch.where(empty.unsqueeze(0), nan.unsqueeze(0).expand_as(L), L)
    return TypeScores(log_likelihood=L, reference=reference, share=count / total)


def type_ratios(scores: TypeScores) -> tuple[Tensor, Tensor]:
    """The worst explained grasp type of every pair: ``min_k rho~_ij^k`` over object j's components.

    Args:
        scores: TypeScores with log_likelihood (n, n, K).
    Returns:
        ratio: (n, n) min_k 1 - (1 - rho_ij^k) min(1, K_j pi_jk), rho_ij^k = (L_ij^k - B_j^k) / (L_jj^k - B_j^k),
            over the K_j components k of object j with samples and a self-fit above the blob (+inf where
            object j has none).
        worst: (n, n) long, the component that attains it (-1 where none).
    """
    L, B = scores.log_likelihood, scores.reference
    n = L.shape[0]
    idx = torch.arange(n, device=L.device)
    own = L[idx, idx] - B  # (n, K) the self-fit advantage of each component of object j
    valid = (scores.share > 0) & (own > 0)  # NaN (empty) compares False
    rho = (L - B.unsqueeze(0)) / torch.where(valid, own, torch.ones_like(own)).unsqueeze(0)
    even = (scores.share * valid.sum(-1, keepdim=True)).clamp(max=1.0)  # (n, K) share against an even one
    ratio = 1.0 - (1.0 - rho) * even.unsqueeze(0)
    ratio = torch.where(valid.unsqueeze(0), ratio, torch.full_like(ratio, math.inf))
    best, worst = ratio.min(-1)
    return best, torch.where(torch.isfinite(best), worst, torch.full_like(worst, -1))


def type_log_likelihood(L: Tensor, reference: Tensor, scores: TypeScores) -> Tensor:
    """The per-type L~ (see the module docstring): the object-level L whose self-fit share is the pair's
    worst component ratio, capped at L; the diagonal is L's.

    Args:
        L: (n, n) mean log-density per sample, model i (row), data j (column).
        reference: (n,) each object's reference mean log-density (``reference_log_density``).
        scores: the pairs' TypeScores (from the alignments that gave L).
    Returns:
        (n, n) L~ <= L, in L's dtype.
    """
    ratio, _ = type_ratios(scores)
    ratio = ratio.to(L.dtype)
    own = (L.diagonal() - reference).unsqueeze(0)  # s_jj of the data object j
    adjusted = reference.unsqueeze(0) + ratio * own
    out = torch.where(torch.isfinite(ratio), torch.minimum(adjusted, L), L)
    idx = torch.arange(L.shape[0], device=L.device)
    out[idx, idx] = L[idx, idx]
    return out
