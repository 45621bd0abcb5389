"""Batched EM for ``PoseMixture``: all restarts and candidate sizes in one tensor program.

Every restart and every candidate number of components is one element of the
mixture's batch (padded to ``B`` components, unused ones with log weight
``-inf``), so the 40 restarts x 10 sizes of Table 6.1 advance together.

Both steps go through per-sample features ``F_n = [1, p, R, p⊗p, R⊗p, R⊗R,
q⊗q]`` (146 numbers, 101 distinct, ``R = R(q_n)``): the component log density of the pose
model is linear in them (the Mahalanobis distance of ``p + R o − μ`` and
``κ qᵀAq`` are quadratic forms), and so are the M-step's sufficient
statistics. Each step is therefore one (A x 101) x (101 x N) matrix
product instead of (batch, N, K, 3) elementwise work, A the components of
nonzero weight: ``run_em`` lays them out once (``_Layout``, one block per
component count), so the padding of the grid takes neither time nor memory,
and keeps their parameters component-last (``_Flat``: A innermost) for the
whole run, so the per-component 3x3 and 4x4 algebra of both steps is
elementwise passes over length-A arrays (no small-matrix ``bmm``, no gather or
scatter inside the loop).

The M-step is a conditional maximisation (ECM): weights; then mean and
offset given the previous covariance (generalised least squares with a
Gaussian prior on the offset); then the covariance; then per family the
axes (warm-started power iteration) and κ; then the family. Each part
cannot lower the expected complete log-likelihood, so EM is monotone in the
training log-likelihood up to the offset prior, the covariance floor and the
family penalty (all three documented below, all switchable off).
"""

from __future__ import annotations

import inspect
import math
from typing import NamedTuple

import torch
from torch import Tensor

from ..geometry import quat_to_matrix
from .mixture import PoseMixture
from .orientation import KAPPA_MAX, _top_axes_cl, girdle_log_normalizer, solve_concentration, watson_log_normalizer

__all__ = ["pose_features", "e_step", "m_step", "run_em", "initial_mixtures", "NUM_FEATURES"]

_FULL = 146
_LOG_2PI = math.log(2.0 * math.pi)
_S = {"one": slice(0, 1), "p": slice(1, 4), "R": slice(4, 13), "pp": slice(13, 22), "Rp": slice(22, 49),
      "RR": slice(49, 130), "qq": slice(130, 146)}  # fmt: skip


def _symmetry_map() -> tuple[Tensor, Tensor]:
    """Column ``j`` of the full features equals column ``expand[j]`` of the stored ones.

    p⊗p, R⊗R and q⊗q are symmetric, so only their upper triangles are stored
    (101 of 146 columns), which is a third less work in both matrix products.
    """
    expand = torch.arange(_FULL)
    for name, n in (("pp", 3), ("RR", 9), ("qq", 4)):
        i, j = torch.meshgrid(torch.arange(n), torch.arange(n), indexing="ij")
        lo, hi = torch.minimum(i, j), torch.maximum(i, j)
        expand[_S[name]] = _S[name].start + (lo * n + hi).reshape(-1)
    keep, expand = torch.unique(expand, return_inverse=True)
    return keep, expand


_KEEP, _EXPAND = _symmetry_map()
NUM_FEATURES = int(_KEEP.numel())


def _m_step_order() -> Tensor:
    """Columns of the stored features in the M-step's order: the full layout, except R⊗p as
    ``[(a, c), b]`` and R⊗R as ``[(a, c), (b, d)]`` (row-major), so that contracting them with
    a 3x3 precision over (a, c) or with o over b, d is a matrix product."""
    full = torch.arange(_FULL)
    a, c, b = torch.meshgrid(torch.arange(3), torch.arange(3), torch.arange(3), indexing="ij")
    full[_S["Rp"]] = _S["Rp"].start + (9 * a + 3 * b + c).reshape(-1)
    a, c, b, d = torch.meshgrid(*(torch.arange(3),) * 4, indexing="ij")
    full[_S["RR"]] = _S["RR"].start + (27 * a + 9 * b + 3 * c + d).reshape(-1)
    return _EXPAND[full]


_EXPAND_M = _m_step_order()


def _fold_map() -> tuple[Tensor, Tensor]:
    """For stored column j: one M-order full column ``rep[j]`` that maps to it and how many do.

    Coefficients of symmetric pairs of full columns are equal (P, o oᵀ and κ A are symmetric),
    so summing them into the stored column is ``G[:, rep] * count``: a gather, not a scatter.
    """
    count = torch.bincount(_EXPAND_M, minlength=NUM_FEATURES)
    rep = torch.full((NUM_FEATURES,), -1, dtype=torch.long).scatter_reduce(
        0, _EXPAND_M, torch.arange(_FULL), "amin", include_self=False)
    return rep, count


_FOLD_REP, _FOLD_COUNT = _fold_map()


def pose_features(p: Tensor, q: Tensor) -> Tensor:
    """Per-sample features in which the pose log density and the M-step statistics are linear.

    Args:
        p: (N, 3) wrist positions; q: (N, 4) unit quaternions.
    Returns:
        (N, 101) the distinct entries of ``[1, p, R(q) (row-major), p pᵀ, R_ab p_c, R_ab R_cd, q qᵀ]``.
    """
    if p.dim() != 2 or p.shape[-1] != 3 or q.dim() != 2 or q.shape[-1] != 4 or p.shape[0] != q.shape[0]:
        raise ValueError(f"p, q: expected (N, 3) and (N, 4), got {tuple(p.shape)} and {tuple(q.shape)}")
    N = p.shape[0]
    R = quat_to_matrix(q)
    cols = (
        torch.ones(N, 1, dtype=p.dtype, device=p.device),
        p,
        R.reshape(N, 9),
        (p[:, :, None] * p[:, None, :]).reshape(N, 9),
        (R[:, :, :, None] * p[:, None, None, :]).reshape(N, 27),
        (R[:, :, :, None, None] * R[:, None, None, :, :]).reshape(N, 81),
        (q[:, :, None] * q[:, None, :]).reshape(N, 16),
    )
    return torch.cat(cols, dim=1)[:, _KEEP.to(p.device)]


def _precision_cl(L: Tensor) -> Tensor:
    """``(L Lᵀ)⁻¹`` for component-last lower-triangular ``L`` (3, 3, A) with a positive diagonal: (3, 3, A).

    In closed form (equals ``torch.cholesky_inverse``, tested); on CPU a few elementwise passes over
    the batch are several times faster than one LAPACK call per 3x3 matrix.
    """
    ia, ic, iF = 1.0 / L[0, 0], 1.0 / L[1, 1], 1.0 / L[2, 2]
    b, d, e = L[1, 0], L[2, 0], L[2, 1]
    m10 = -b * ia * ic  # the entries of L⁻¹ below the diagonal
    m21 = -e * ic * iF
    m20 = -(d * ia + e * m10) * iF
    p00 = ia * ia + m10 * m10 + m20 * m20
    p01, p02 = m10 * ic + m20 * m21, m20 * iF
    p11, p12, p22 = ic * ic + m21 * m21, m21 * iF, iF * iF
    return torch.stack((p00, p01, p02, p01, p11, p12, p02, p12, p22)).reshape(L.shape)


def _cholesky_cl(C: Tensor, floor: float) -> Tensor:
    """Lower Cholesky factors of symmetric (3, 3, A) ``C``, component-last, in closed form.

    A matrix that is not numerically positive definite (a pivot ≤ 0 or NaN, as
    LAPACK's ``info > 0``: float32 round-off on a singular cluster) gets the
    square root of its diagonal, clamped at ``floor``, instead.
    """
    l00 = C[0, 0].sqrt()
    l10, l20 = C[1, 0] / l00, C[2, 0] / l00
    d1 = C[1, 1] - l10 * l10
    l11 = d1.sqrt()
    l21 = (C[2, 1] - l20 * l10) / l11
    d2 = C[2, 2] - l20 * l20 - l21 * l21
    ok = (C[0, 0] > 0) & (d1 > 0) & (d2 > 0)
    zero = torch.zeros_like(l00)
    L = torch.stack((l00, zero, zero, l10, l11, zero, l20, l21, d2.sqrt())).reshape(C.shape)
    s0, s1, s2 = (C[i, i].clamp_min(floor).sqrt() for i in range(3))
    diag = torch.stack((s0, zero, zero, zero, s1, zero, zero, zero, s2)).reshape(C.shape)
    return torch.where(ok, L, diag)


def _mm_cl(X: Tensor, Y: Tensor) -> Tensor:
    """Matrix products of component-last stacks: X (i, k, A), Y (k, j, A) -> (i, j, A).

    Broadcast products and a sum over k keep the length-A dimension innermost, so every pass
    is vectorised; CPU ``bmm`` on thousands of 3x3 matrices is several times slower.
    """
    return (X[:, :, None] * Y[None]).sum(1)


class _Flat(NamedTuple):
    """The A laid-out components of a mixture batch, component-last (A innermost, contiguous).

    ``log_w`` (A,), ``mean`` (3, A), ``L`` (3, 3, A) Cholesky factors, ``offset`` (3, A),
    ``girdle`` (A,) bool, ``axes`` (2, 4, A) (rows u1, u2), ``kappa`` (A,). Keeping EM's state
    in this layout makes the per-component algebra of both steps elementwise passes over
    length-A arrays and leaves no gather or scatter inside the EM loop.
    """

    log_w: Tensor
    mean: Tensor
    L: Tensor
    offset: Tensor
    girdle: Tensor
    axes: Tensor
    kappa: Tensor


def _gather(m: PoseMixture, idx: Tensor) -> _Flat:
    """The components ``idx`` (A,) (flat indices ``s·K + k``) of ``m`` as a ``_Flat``."""
    def pick(x: Tensor, event: int) -> Tensor:
        x = x.reshape((-1,) + x.shape[x.dim() - event :])[idx]
        return x.permute(tuple(range(1, event + 1)) + (0,)).contiguous() if event else x

    offset = pick(m.offset, 1) if m.offsets else m.component_means.new_zeros(3, idx.numel())
    axes = pick(m.axes, 2).transpose(0, 1).contiguous()  # (4, 2, A) -> (2, 4, A)
    return _Flat(pick(m.log_weights, 0), pick(m.component_means, 1), pick(m.scale_tril, 2), offset, pick(m.girdle, 0),
                 axes, pick(m.kappa, 0))  # fmt: skip


def _scatter(m: PoseMixture, flat: _Flat, layout: _Layout) -> PoseMixture:
    """``m`` with the laid-out components replaced by ``flat``; every other component gets weight 0."""
    batch, K, idx = m.batch_shape, layout.K, layout.perm
    log_w = flat.log_w.new_full((layout.S * K,), -math.inf)
    log_w[idx] = flat.log_w
    values = {"mean": flat.mean.movedim(-1, 0), "scale_tril": flat.L.movedim(-1, 0), "offset": flat.offset.T,
              "girdle": flat.girdle, "axes": flat.axes.permute(2, 1, 0), "kappa": flat.kappa}  # fmt: skip
    new = {}
    for name, value in values.items():
        full = m._buffers[name]  # "mean": the component means (PoseMixture.mean is the mixture's mean pose)
        full = full.reshape((layout.S * K,) + full.shape[len(batch) + 1 :]).clone()
        if name != "offset" or m.offsets:
            full[idx] = value.to(full.dtype)
        new[name] = full.reshape(batch + (K,) + full.shape[1:])
    return PoseMixture._unchecked(log_w.reshape(batch + (K,)), *(new[n] for n in values), orientation=m.orientation,
                                  offsets=m.offsets)  # fmt: skip


def _flat_coefficients(c: _Flat, orientation: bool) -> Tensor:
    """Coefficients ``G`` with ``log π_k f_k(x) = F(x)·G_k``, component-last: (101, A).

    The coefficient of the constant feature holds the normalisers and the log
    weight (``-1e30`` for a component of weight 0: a finite stand-in for
    ``-inf`` that stays finite in the matrix product and exponentiates to 0).
    """
    A = c.log_w.shape[0]
    w = torch.where(torch.isfinite(c.log_w), c.log_w, torch.full_like(c.log_w, -1e30))
    mu, o = c.mean, c.offset
    P = _precision_cl(c.L)  # (3, 3, A)
    Pmu = (P * mu[None]).sum(1)  # (3, A)
    Pf = P.reshape(9, 1, A)
    G = [  # the blocks of the full features, R⊗p and R⊗R in the M-step's order (see _EXPAND_M)
        None,  # the constant feature: filled below
        Pmu,
        (Pmu[:, None] * o[None]).reshape(9, A),  # R_ab: (Pμ)_a o_b
        -0.5 * P.reshape(9, A),
        -(Pf * o[None]).reshape(27, A),  # [(a, c), b] = -P_ac o_b
        -0.5 * (Pf * (o[:, None] * o[None]).reshape(1, 9, A)).reshape(81, A),
    ]
    log_det = 2.0 * (torch.log(c.L[0, 0]) + torch.log(c.L[1, 1]) + torch.log(c.L[2, 2]))
    const = -0.5 * (mu * Pmu).sum(0) - 0.5 * log_det - 1.5 * _LOG_2PI + w
    if orientation:
        u1, u2 = c.axes[0], c.axes[1]
        Aq = u1[:, None] * u1[None] + c.girdle.to(mu.dtype) * (u2[:, None] * u2[None])  # (4, 4, A)
        G.append(c.kappa * Aq.reshape(16, A))
        const = const - torch.where(c.girdle, girdle_log_normalizer(c.kappa), watson_log_normalizer(c.kappa))
    else:
        G.append(mu.new_zeros(16, A))
    G[0] = const[None]
    G = torch.cat(G)  # (146, A)
    return G.index_select(0, _FOLD_REP.to(G.device)) * _FOLD_COUNT.to(G.device, G.dtype)[:, None]


class _Layout(NamedTuple):
    """Where the components of nonzero weight of a flattened batch of S mixtures sit in (A, N) arrays.

    ``perm`` (A,): flat indices ``s·K + k`` of the laid-out components. ``blocks``: per component
    count c present, ``(start, c, rows)``: the batch elements ``rows`` (S_c,) have c components of
    nonzero weight, stored in rows ``start .. start + c·S_c`` component-major (a (c, S_c) grid),
    so every reduction over an element's components is an elementwise pass over c contiguous
    (S_c, N) slabs, and the padding of a (restarts, sizes) grid (about half of it) takes no room.
    """

    perm: Tensor
    blocks: tuple[tuple[int, int, Tensor], ...]
    S: int
    K: int


def _layout(log_weights: Tensor) -> _Layout:
    """The ``_Layout`` of the components of finite log weight; log_weights (..., K)."""
    K = log_weights.shape[-1]
    live = torch.isfinite(log_weights.reshape(-1, K))  # (S, K)
    count = live.sum(1)
    first = torch.argsort((~live).to(torch.uint8), dim=1, stable=True)  # live components first, in order
    perm, blocks, start = [], [], 0
    for c in torch.unique(count).tolist():  # one block per component count (at most K)
        if c == 0:
            continue
        rows = (count == c).nonzero()[:, 0]
        perm.append((rows[:, None] * K + first[rows, :c]).T.reshape(-1))
        blocks.append((start, c, rows))
        start += c * rows.numel()
    empty = torch.empty(0, dtype=torch.long, device=log_weights.device)
    return _Layout(torch.cat(perm) if perm else empty, tuple(blocks), live.shape[0], K)


def _laid_log_joint(c: _Flat, orientation: bool, features: Tensor, out: Tensor | None = None) -> Tensor:
    """(A, N) ``log π_k + log f_k(x_n)`` of the laid-out components: one matrix product (into ``out``)."""
    G = _flat_coefficients(c, orientation).T  # (A, 101), a transposed view: BLAS reads it as is
    if out is None or G.requires_grad or features.requires_grad:
        return G @ features.T
    return torch.mm(G, features.T, out=out)


def _normalise(x: Tensor, layout: _Layout) -> tuple[Tensor, Tensor]:
    """Log joints (A, N) to responsibilities (in place unless they need gradients) and (S,) log-likelihoods.

    A softmax with one exp per block: shift by the maximum over the element's components,
    exponentiate, normalise. exp on CPU takes a slow path below -708 and subnormal
    responsibilities slow the M-step's matrix product about eightfold, so the shifted logits are
    clamped at -600: every responsibility is at least about e^-600 (3e-261, a normal float) of the
    best component's, and ``_m_step_laid`` treats a component whose responsibilities sum to less
    than 1e-250 per sample as having none. Elements without components get log-likelihood -inf.
    """
    ll = x.new_full((layout.S,), -math.inf)
    inplace = not x.requires_grad
    parts = []
    for start, c, rows in layout.blocks:
        xb = x[start : start + c * rows.numel()].view(c, rows.numel(), -1)
        if c == 1:  # one component: responsibility 1, log-likelihood the log joint
            ll = ll.index_put((rows,), xb[0].sum(-1))
            resp = xb.fill_(1.0) if inplace else torch.ones_like(xb)
        else:
            top = xb.amax(0, keepdim=True)
            e = xb.sub_(top).clamp_min_(-600.0).exp_() if inplace else (xb - top).clamp_min(-600.0).exp()
            total = e.sum(0, keepdim=True)
            ll = ll.index_put((rows,), (top + torch.log(total))[0].sum(-1))
            resp = e.div_(total) if inplace else e / total
        if not inplace:
            parts.append(resp.reshape(-1, x.shape[1]))
    if inplace or not parts:
        return x, ll
    return torch.cat(parts), ll


def e_step(mixture: PoseMixture, features: Tensor, *, out: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Responsibilities and log-likelihood of every batch element.

    Args:
        mixture: PoseMixture with batch shape (...) and K components.
        features: (N, 101) from ``pose_features``.
        out: optional (K·S, N) buffer (S the flattened batch size) the responsibilities are
            written to; its contents are overwritten and ``resp`` is a view of it.
    Returns:
        resp: (..., N, K) responsibilities, exactly 0 for components of weight 0
            (a view of a (K, ..., N) tensor, the layout ``m_step`` gathers from);
        log_lik: (...) total log-likelihood Σₙ log Σₖ πₖ fₖ(xₙ).
    """
    layout = _layout(mixture.log_weights)
    r, ll = _normalise(_laid_log_joint(_gather(mixture, layout.perm), mixture.orientation, features), layout)
    batch, K = mixture.batch_shape, mixture.num_components
    N = features.shape[0]
    rows = _component_major(layout.perm, layout.S, K)
    if out is not None and not r.requires_grad:
        if tuple(out.shape) != (K * layout.S, N) or out.dtype != features.dtype:
            raise ValueError(f"out: expected {(K * layout.S, N)} {features.dtype}, got {tuple(out.shape)} {out.dtype}")
        dense = out.zero_().index_put_((rows,), r)
    else:
        dense = r.new_zeros(K * layout.S, N).index_put((rows,), r)
    return dense.reshape(K, layout.S, N).permute(1, 2, 0).reshape(batch + (N, K)), ll.reshape(batch)


def _component_major(flat: Tensor, S: int, K: int) -> Tensor:
    """Flat (batch, component) indices ``s·K + k`` as rows ``k·S + s`` of the (K, S, ...) layout."""
    return (flat % K) * S + flat // K


def _log_joint(mixture: PoseMixture, features: Tensor) -> Tensor:
    """(K, S, N) ``log π_k + log f_k(x_n)`` for the flattened batch S; ``-1e30`` for weight 0.

    Only components of nonzero weight are evaluated (one matrix product); the
    others get ``-1e30``, not ``-inf``, as ``exp(-inf)`` is slow on CPU.
    """
    layout = _layout(mixture.log_weights)
    K, S, N = layout.K, layout.S, features.shape[0]
    out = features.new_full((K * S, N), -1e30)
    rows = _component_major(layout.perm, S, K)
    out[rows] = _laid_log_joint(_gather(mixture, layout.perm), mixture.orientation, features)
    return out.reshape(K, S, N)


def m_step(
    mixture: PoseMixture,
    features: Tensor,
    resp: Tensor,
    *,
    covariance_floor: float = 1e-6,
    offset_prior_scale: float = 0.25,
    family_penalty: float = 0.0,
    families: str = "both",
    min_support: float = 1.0,
) -> PoseMixture:
    """One conditional-maximisation M-step, batched over all mixtures.

    Args:
        mixture: current PoseMixture (batch (...), K); its covariance is used
            for the mean/offset step and its axes warm-start the eigen-solver.
        features: (N, 101) from ``pose_features``.
        resp: (..., N, K) responsibilities (from ``e_step``).
        covariance_floor: added to the covariance diagonal [m²] (1e-6 m²: σ ≥ 1 mm),
            as scikit-learn's ``reg_covar``, keeping singular clusters defined.
        offset_prior_scale: τ [m] of the prior o ~ N(0, τ² I) that makes the offset
            defined when all R(qᵢ) are equal (it is not identifiable then and
            shrinks to 0); ``inf`` gives the plain least-squares offset.
        family_penalty: nats the girdle (one more parameter) must gain over the
            Watson fit to be chosen; ``run_em`` passes ½ log N (BIC's price).
        families: "both", "watson" or "girdle" (force one family).
        min_support: components whose effective sample count Σₙ rₙₖ falls below
            this keep their parameters (only their weight follows the data), so
            a component that loses its support never produces NaN.
    Returns:
        A new PoseMixture of the same shape. Components of weight 0 (padding)
        keep weight 0 and their parameters, whatever ``resp`` gives them.
    """
    K = mixture.num_components
    N = features.shape[0]
    r = resp.reshape((-1, N, K)).permute(2, 0, 1).reshape(-1, N)  # (K·S, N): a view for e_step's layout
    # Components of weight 0 (padding: about half of a (restarts, sizes) grid) have no
    # responsibility and keep weight 0; the others are gathered into one flat batch of A.
    layout = _layout(mixture.log_weights)
    opts = _m_step_defaults({"covariance_floor": covariance_floor, "offset_prior_scale": offset_prior_scale,
                             "family_penalty": family_penalty, "families": families, "min_support": min_support}, N)
    return _m_step_laid(mixture, features, r[_component_major(layout.perm, layout.S, K)], layout, **opts)


def _m_step_laid(mixture: PoseMixture, features: Tensor, r: Tensor, layout: _Layout, **opts) -> PoseMixture:
    """``m_step`` on responsibilities r (A, N) of the components ``layout.perm``; the others get weight 0."""
    flat = _m_step_flat(_gather(mixture, layout.perm), features, r, mixture.orientation, mixture.offsets, **opts)
    return _scatter(mixture, flat, layout)


def _m_step_flat(c: _Flat, features: Tensor, r: Tensor, orientation: bool, offsets: bool, *,
                 covariance_floor: float, offset_prior_scale: float, family_penalty: float, families: str,
                 min_support: float) -> _Flat:  # fmt: skip
    """The M-step of the laid-out components ``c`` given their responsibilities r (A, N).

    A component whose responsibilities sum to less than 1e-250 per sample (only the e^-600 floor
    of ``_normalise``) gets weight 0; one with fewer than ``min_support`` effective samples keeps
    its parameters (its weight follows the data).
    """
    N = features.shape[0]
    T = torch.mm(features.T, r.T)  # (101, A) weighted sums, component-last
    W = T[0]  # effective sample counts
    log_w = torch.log(torch.where(W < 1e-250 * N, 0.0, W) / N)
    upd = W >= min_support
    weight = torch.where(upd, W, 1.0)
    T = T.index_select(0, _EXPAND_M.to(T.device)) / weight  # (146, A) weighted means, M order
    new = _update_components(T, weight, c, orientation, offsets, covariance_floor, offset_prior_scale,
                             family_penalty, families)  # fmt: skip
    return _Flat(log_w, *(torch.where(upd, v, old) for v, old in zip(new, c[1:])))


class _Moments(NamedTuple):
    """Responsibility-weighted means of the position features of A components, component-last.

    ``p`` (3, A) E[p], ``R`` (3, 3, A) E[R], ``pp`` (3, 3, A) E[p pᵀ], ``Rp`` (9, 3, A) with
    ``[(a, c), b] = E[R_ab p_c]``, ``RR`` (9, 9, A) with ``[(a, c), (b, d)] = E[R_ab R_cd]``.
    """

    p: Tensor
    R: Tensor
    pp: Tensor
    Rp: Tensor
    RR: Tensor


def _moments(T: Tensor) -> _Moments:
    """The position blocks of T (146, A) (weighted means in ``_EXPAND_M`` order) as a ``_Moments``."""
    A = T.shape[1]
    return _Moments(T[_S["p"]], T[_S["R"]].reshape(3, 3, A), T[_S["pp"]].reshape(3, 3, A),
                    T[_S["Rp"]].reshape(9, 3, A), T[_S["RR"]].reshape(9, 9, A))  # fmt: skip


def _offset_step(S: _Moments, weight: Tensor, L: Tensor, offset_prior_scale: float) -> Tensor:
    """The offsets o (3, A) minimising ``Σ r |p + R o − μ|²_P + |o|²/τ²`` with μ = p̄ + R̄ o, P = (L Lᵀ)⁻¹.

    Substituting μ leaves normal equations ``H o = −g`` in o per component (per unit weight: the
    moments are means, so the prior's λ = 1/τ² is divided by the weight), with a relative ridge of
    1e-12 of the trace; a singular system gives o = 0 (``_solve3_cl``).

    Args:
        S: the components' moments; weight: (A,) effective sample counts;
        L: (3, 3, A) the previous Cholesky factors (P is held fixed: conditional maximisation).
        offset_prior_scale: τ [m]; ``inf`` for no prior.
    """
    A = weight.shape[0]
    eye3 = torch.eye(3, dtype=L.dtype, device=L.device)[:, :, None]
    P = _precision_cl(L)
    Pf = P.reshape(9, 1, A)
    PSR = _mm_cl(P, S.R)
    H = (Pf * S.RR).sum(0).reshape(3, 3, A) - _mm_cl(S.R.transpose(0, 1), PSR)  # H_bd = Σ_ac P_ac SRR_abcd − ...
    g = (Pf * S.Rp).sum(0) - (PSR * S.p[:, None]).sum(0)  # g_b = Σ_ac P_ac SRp_abc − ...
    lam = 0.0 if math.isinf(offset_prior_scale) else 1.0 / offset_prior_scale**2
    H = 0.5 * (H + H.transpose(0, 1))
    H = H + (lam / weight + 1e-12 * (H[0, 0] + H[1, 1] + H[2, 2])) * eye3
    return -_solve3_cl(H, g)


def _centre_mean(S: _Moments, o: Tensor) -> Tensor:
    """(3, A) ``μ = E[p + R o] = p̄ + R̄ o``, the weighted mean of the grasp centres for offsets o (3, A)."""
    return S.p + (S.R * o[None]).sum(1)


def _covariance_step(S: _Moments, o: Tensor, mu: Tensor, covariance_floor: float) -> Tensor:
    """(3, 3, A) Cholesky factors of the centres' weighted covariance ``E[c cᵀ] − μ μᵀ + floor I``, c = p + R o.

    ``E[c cᵀ]`` is expanded in the moments (E[p pᵀ] + E[p (R o)ᵀ] and its transpose + E[R o oᵀ Rᵀ]);
    a factor that is not numerically positive definite falls back as in ``_cholesky_cl``.
    """
    A = o.shape[1]
    eye3 = torch.eye(3, dtype=o.dtype, device=o.device)[:, :, None]
    X = (S.Rp * o[None]).sum(1).reshape(3, 3, A)  # [a, c] = Σ_b E[R_ab p_c] o_b
    oo = (o[:, None] * o[None]).reshape(1, 9, A)
    Scc = S.pp + X + X.transpose(0, 1) + (S.RR * oo).sum(1).reshape(3, 3, A)
    cov = Scc - mu[:, None] * mu[None]
    cov = 0.5 * (cov + cov.transpose(0, 1)) + covariance_floor * eye3
    return _cholesky_cl(cov, covariance_floor)


def _axes_step(Tq: Tensor, start: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """The top two eigen-axes of the weighted quaternion scatter and their Rayleigh quotients.

    Args:
        Tq: (4, 4, A) ``E[q qᵀ]`` per component (symmetrised here).
        start: (2, 4, A) the previous axes (rows), the warm start of ``_top_axes_cl``.
    Returns:
        axes (2, 4, A) orthonormal rows u1, u2; r1 (A,) ``u1ᵀ Tq u1`` (Watson's mean resultant);
        r2 (A,) ``r1 + u2ᵀ Tq u2`` (the girdle's).
    """
    Tq = 0.5 * (Tq + Tq.transpose(0, 1))
    axes = _top_axes_cl(Tq, start)  # (2, 4, A)
    SU = _mm_cl(axes, Tq)  # rows u1ᵀ Tq, u2ᵀ Tq
    r1 = (axes[0] * SU[0]).sum(0)  # Rayleigh quotients
    r2 = r1 + (axes[1] * SU[1]).sum(0)
    return axes, r1, r2


def _family_step(r1: Tensor, r2: Tensor, weight: Tensor, family_penalty: float, families: str) -> tuple[Tensor, Tensor]:
    """The family and concentration of each component from its mean resultants r1, r2 (A,).

    With ``families="both"``: the ML κ of both families; a girdle where its log-likelihood over
    the component's ``weight`` (A,) samples exceeds Watson's by more than ``family_penalty`` nats.
    Otherwise the forced family's ML κ.

    Returns:
        girdle (A,) bool, kappa (A,) in [0, KAPPA_MAX].
    """
    if families == "both":
        zero = torch.zeros_like(r1, dtype=torch.bool)
        k_w = solve_concentration(r1, zero).clamp(0.0, KAPPA_MAX)
        k_g = solve_concentration(r2, ~zero).clamp(0.0, KAPPA_MAX)
        ll_w = k_w * r1 - watson_log_normalizer(k_w)  # per sample
        ll_g = k_g * r2 - girdle_log_normalizer(k_g)
        girdle = weight * (ll_g - ll_w) > family_penalty
        return girdle, torch.where(girdle, k_g, k_w)
    girdle = torch.full_like(r1, families == "girdle", dtype=torch.bool)
    return girdle, solve_concentration(r2 if families == "girdle" else r1, girdle).clamp(0.0, KAPPA_MAX)


def _update_components(
    T: Tensor,
    weight: Tensor,
    old: _Flat,
    orientation: bool,
    offsets: bool,
    covariance_floor: float,
    offset_prior_scale: float,
    family_penalty: float,
    families: str,
) -> tuple[Tensor, ...]:
    """The conditional maximisation of ``m_step`` for the A laid-out components, component-last.

    In order: offset given the previous covariance (``_offset_step``), the centre mean given the
    offset (``_centre_mean``), the covariance (``_covariance_step``), then the axes (``_axes_step``)
    and the family and κ (``_family_step``).

    Args:
        T: (146, A) responsibility-weighted means of the full features in ``_EXPAND_M`` order
            (R⊗p as ``[(a, c), b]`` and R⊗R as ``[(a, c), (b, d)]``, so that the offset's
            contractions with the precision and with o are sums over leading dimensions).
        weight: (A,) the effective sample counts T's sums were divided by.
        old: the components' current parameters (the precision of the mean/offset step, the
            eigen-solver's warm start).
        family_penalty: nats the girdle must gain over the Watson fit (over all its samples).
    Returns:
        The new ``mean`` (3, A), ``L`` (3, 3, A), ``offset`` (3, A), ``girdle`` (A,), ``axes``
        (2, 4, A) and ``kappa`` (A,) (the fields of ``_Flat`` after the log weight).
    """
    S = _moments(T)
    o = _offset_step(S, weight, old.L, offset_prior_scale) if offsets else torch.zeros_like(old.offset)
    mu = _centre_mean(S, o)
    L = _covariance_step(S, o, mu, covariance_floor)
    if not orientation:
        return mu, L, o, old.girdle, old.axes, old.kappa
    axes, r1, r2 = _axes_step(T[_S["qq"]].reshape(4, 4, T.shape[1]), old.axes)
    girdle, kappa = _family_step(r1, r2, weight, family_penalty, families)
    return mu, L, o, girdle, axes, kappa


def _solve3_cl(H: Tensor, g: Tensor) -> Tensor:
    """``H⁻¹ g`` for symmetric (3, 3, A) ``H`` and (3, A) ``g``, by the adjugate (elementwise).

    A singular system (determinant exactly 0, or a result that is not finite) gives 0: the offset's
    normal equations are singular only without the prior (``offset_prior_scale=inf``) when the hand
    orientations do not vary, where the offset is not identifiable (LAPACK's solve raised there).
    """
    h00, h01, h02, h11, h12, h22 = H[0, 0], H[0, 1], H[0, 2], H[1, 1], H[1, 2], H[2, 2]
    c00, c01, c02 = h11 * h22 - h12 * h12, h02 * h12 - h01 * h22, h01 * h12 - h02 * h11
    c11, c12, c22 = h00 * h22 - h02 * h02, h01 * h02 - h00 * h12, h00 * h11 - h01 * h01
    det = h00 * c00 + h01 * c01 + h02 * c02
    x0 = c00 * g[0] + c01 * g[1] + c02 * g[2]
    x1 = c01 * g[0] + c11 * g[1] + c12 * g[2]
    x2 = c02 * g[0] + c12 * g[1] + c22 * g[2]
    x = torch.stack((x0, x1, x2)) / det
    good = (det != 0) & torch.isfinite(x).all(0)
    return torch.where(good, x, torch.zeros_like(x))


def run_em(
    p: Tensor,
    q: Tensor,
    init: PoseMixture,
    steps: int = 20,
    *,
    family_penalty: float | None = None,
    **m_step_options,
) -> tuple[PoseMixture, Tensor]:
    """Run a fixed number of EM steps on every mixture of a batch at once.

    The expanded quadratic forms of the feature products cancel (a component
    with σ = 1 mm has precisions of 1e6 m⁻²), so EM runs in float64 on
    positions centred on their mean whatever the input dtype; the result is
    cast back to the dtype of ``p``.

    Args:
        p: (N, 3) training wrist positions [m]; q: (N, 4) unit quaternions.
        init: PoseMixture with any batch shape (...), e.g. (restarts, B).
        steps: number of EM steps (Table 6.1: 20).
        family_penalty: nats a girdle must gain over a Watson fit; default
            ½ log N, the BIC price of its extra parameter.
        **m_step_options: passed to ``m_step``.
    Returns:
        (mixture, history): the fitted mixtures and (steps + 1, ...) training
        log-likelihoods, ``history[t]`` after t M-steps.
    """
    if steps < 0:
        raise ValueError(f"steps: expected >= 0, got {steps}")
    dtype = p.dtype
    p, q, init = p.double(), q.double(), init.cast(torch.float64)
    shift = p.mean(0)
    F = pose_features(p - shift, q)
    m = _shifted(init, -shift)
    opts = _m_step_defaults({**m_step_options, "family_penalty": family_penalty}, p.shape[0])
    # The components of nonzero weight at the start, laid out once: a component that loses its
    # weight on the way keeps its place (weight 0, responsibility 0) and is never revived.
    layout = _layout(m.log_weights)
    flat = _gather(m, layout.perm)  # the state the loop updates, component-last
    buffer = F.new_empty(layout.perm.numel(), F.shape[0])  # the (A, N) log joints, reused every step
    history = []
    for _ in range(steps):
        resp, ll = _normalise(_laid_log_joint(flat, m.orientation, F, out=buffer), layout)
        history.append(ll.reshape(m.batch_shape))
        flat = _m_step_flat(flat, F, resp, m.orientation, m.offsets, **opts)
    history.append(_normalise(_laid_log_joint(flat, m.orientation, F, out=buffer), layout)[1].reshape(m.batch_shape))
    return _shifted(_scatter(m, flat, layout), shift).cast(dtype), torch.stack(history)


def _shifted(m: PoseMixture, shift: Tensor) -> PoseMixture:
    return PoseMixture._unchecked(m.log_weights, m.component_means + shift, m.scale_tril, m.offset, m.girdle, m.axes,
                                  m.kappa, orientation=m.orientation, offsets=m.offsets)  # fmt: skip


def _pose_distance(p: Tensor, q: Tensor) -> Tensor:
    """(N, N) the seeding distance ``|Δp|²/tr Σ_p + 1 − (qᵢ·qⱼ)²`` (≥ 0; q and −q alike).

    Args:
        p: (N, 3) positions; q: (N, 4) unit quaternions.
    """
    scale = p.var(0, unbiased=False).sum().clamp_min(1e-12)
    dist = ((p[:, None] - p[None]) ** 2).sum(-1) / scale + 1.0 - (q @ q.T) ** 2  # (N, N)
    return dist.clamp_min(0.0)


def _kmeanspp_seeds(dist: Tensor, n: int, B: int, generator: torch.Generator | None) -> Tensor:
    """(n, B) sample indices: ``n`` independent k-means++ draws of ``B`` seeds each, under ``dist`` (N, N).

    The first seed is uniform, each next one drawn ∝ its distance to the nearest seed so far (by the
    inverse CDF: ``torch.multinomial`` is about 25x slower here). k-means++ is sequential in the seeds;
    the ``n`` draws advance together.
    """
    N = dist.shape[0]
    seeds = torch.empty(n, B, dtype=torch.long, device=dist.device)
    seeds[:, 0] = torch.randint(N, (n,), generator=generator, device=dist.device)
    nearest = dist[seeds[:, 0]]
    for j in range(1, B):
        cdf = (nearest + 1e-12).cumsum(-1)
        u = torch.rand(n, 1, generator=generator, dtype=dist.dtype, device=dist.device) * cdf[:, -1:]
        seeds[:, j] = torch.searchsorted(cdf, u)[:, 0].clamp_max(N - 1)
        nearest = torch.minimum(nearest, dist[seeds[:, j]])
    return seeds


def _nearest_seed(dist: Tensor, seeds: Tensor, size: Tensor) -> Tensor:
    """(n, N) labels: the nearest of the first ``size`` (n,) of each row's ``seeds`` (n, B) under ``dist`` (N, N)."""
    B = seeds.shape[1]
    d = dist[seeds]  # (n, B, N)
    d = d.masked_fill(torch.arange(B, device=dist.device)[None, :, None] >= size[:, None, None], math.inf)
    return d.min(1).indices  # (argmin over a middle dimension is 10x slower)


def _start_labels(p: Tensor, q: Tensor, restarts: int, B: int, seeded_fraction: float,
                  generator: torch.Generator | None) -> Tensor:  # fmt: skip
    """(restarts·B, N) hard labels, element ``r·B + b`` in [0, b]: uniformly random for all, then the first
    ``round(seeded_fraction · restarts)`` restarts' replaced by their nearest k-means++ seed."""
    N = p.shape[0]
    S = restarts * B
    size = torch.arange(1, B + 1, device=p.device).repeat(restarts)  # (S,) components of each element
    labels = (torch.rand(S, N, generator=generator, dtype=p.dtype, device=p.device) * size[:, None]).long()
    labels = labels.clamp_max(B - 1)
    n_seeded = int(round(seeded_fraction * restarts)) * B
    if n_seeded > 0:
        dist = _pose_distance(p, q)
        labels[:n_seeded] = _nearest_seed(dist, _kmeanspp_seeds(dist, n_seeded, B, generator), size[:n_seeded])
    return labels


def _neutral_mixtures(p: Tensor, q: Tensor, restarts: int, B: int, orientation: bool, offsets: bool) -> PoseMixture:
    """Batch (restarts, B) of mixtures whose element (r, b) has b + 1 equal components (the rest weight 0):
    the data's mean and covariance (plus 1e-6 I), zero offset, Watson on the scatter's top axes, κ = 0.
    Only the M-step's inputs matter (the previous covariance and axes: precision and warm start).

    Args:
        p: (N, 3) positions; q: (N, 4) unit quaternions.
    """
    dd = {"dtype": p.dtype, "device": p.device}
    cov = torch.cov(p.T, correction=0).reshape(3, 3) + 1e-6 * torch.eye(3, **dd)
    scatter = (q.T @ q) / p.shape[0]
    axes0 = torch.linalg.eigh(scatter)[1][:, [3, 2]]
    shape = (restarts, B, B)
    size = torch.arange(1, B + 1, device=p.device).repeat(restarts)
    live = torch.arange(B, device=p.device) < size[:, None]  # (S, B): element (r, b) has b + 1 components
    return PoseMixture._unchecked(
        torch.zeros(restarts * B, B, **dd).masked_fill(~live, -math.inf).reshape(shape),
        p.mean(0).expand(shape + (3,)),
        torch.linalg.cholesky(cov).expand(shape + (3, 3)),
        torch.zeros(shape + (3,), **dd),
        torch.zeros(shape, dtype=torch.bool, device=p.device),
        axes0.expand(shape + (4, 2)),
        torch.zeros(shape, **dd),
        orientation=orientation,
        offsets=offsets,
    )


def _fit_hard_labels(neutral: PoseMixture, p: Tensor, q: Tensor, labels: Tensor, m_step_options: dict) -> PoseMixture:
    """One M-step of ``neutral`` (batch (restarts, B)) on the one-hot responsibilities of ``labels`` (S, N),
    on positions centred on their mean as in ``run_em``."""
    B = neutral.num_components
    shift = p.mean(0)
    F = pose_features(p - shift, q)
    layout = _layout(neutral.log_weights)
    hard = (labels[layout.perm // B] == (layout.perm % B)[:, None]).to(p.dtype)  # (A, N) one-hot, laid out
    opts = _m_step_defaults(m_step_options, p.shape[0])
    return _shifted(_m_step_laid(_shifted(neutral, -shift), F, hard, layout, **opts), shift)


def initial_mixtures(
    p: Tensor,
    q: Tensor,
    restarts: int = 40,
    max_components: int = 10,
    generator: torch.Generator | None = None,
    *,
    seeded_fraction: float = 0.5,
    orientation: bool = True,
    offsets: bool = True,
    **m_step_options,
) -> PoseMixture:
    """Random starting mixtures for every restart and candidate size.

    Element ``(r, b)`` has ``b + 1`` components (padded to ``max_components``)
    fitted by one M-step to hard assignments: for the first ``seeded_fraction``
    of the restarts the assignment to the nearest of k-means++ seeds, drawn with
    a pose distance ``|Δp|²/tr Σ_p + 1 − (qᵢ·qⱼ)²`` that treats q and −q alike
    and is largest for a half turn about any axis (two grasp types that differ
    only by such a turn are then seeded apart); for the others uniformly random
    labels. Steps: ``_start_labels`` (``_pose_distance``, ``_kmeanspp_seeds``,
    ``_nearest_seed``), ``_neutral_mixtures``, ``_fit_hard_labels``.

    Args:
        p: (N, 3) positions; q: (N, 4) unit quaternions.
    Returns:
        PoseMixture with batch shape (restarts, max_components), K = max_components.
    """
    dtype = p.dtype
    p, q = p.double(), q.double()
    N, B = p.shape[0], max_components
    if N < 1 or restarts < 1 or B < 1:
        raise ValueError(f"initial_mixtures: need N, restarts, max_components >= 1, got {N}, {restarts}, {B}")
    labels = _start_labels(p, q, restarts, B, seeded_fraction, generator)
    neutral = _neutral_mixtures(p, q, restarts, B, orientation, offsets)
    return _fit_hard_labels(neutral, p, q, labels, m_step_options).cast(dtype)


def _m_step_defaults(options: dict, n: int) -> dict:
    """``m_step``'s keyword options (``None``: the default), checked."""
    # m_step's keyword defaults, except the family penalty: run_em's ½ log n (BIC's price) where not given
    opts = {k: v.default for k, v in inspect.signature(m_step).parameters.items() if v.kind is v.KEYWORD_ONLY}
    opts["family_penalty"] = 0.5 * math.log(max(n, 1))
    unknown = set(options) - set(opts)
    if unknown:
        raise TypeError(f"unexpected m_step options {sorted(unknown)}")
    opts.update({k: v for k, v in options.items() if v is not None})
    if opts["min_support"] <= 0:
        raise ValueError(f"min_support: expected > 0 effective samples, got {opts['min_support']}")
    if opts["families"] not in ("both", "watson", "girdle"):
        raise ValueError(f"families: expected 'both', 'watson' or 'girdle', got {opts['families']!r}")
    return opts
