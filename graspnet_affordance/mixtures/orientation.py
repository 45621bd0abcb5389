"""Shared machinery of the antipodally symmetric orientation distributions.

Both orientation families of the pose mixture (seed §5.1, after Mardia and
Jupp 1999) have the form ``f(q) ∝ exp(κ s(q))`` with ``s(q) = |Aᵀ q|²`` for an
orthonormal frame ``A`` of ``m`` axes in R⁴: ``m = 1`` is the Dimroth-Watson
law (one mean direction), ``m = 2`` the girdle (a great circle of hand
orientations, the turns about a symmetry axis). Everything here works on a
family flag per element so that a mixture can hold both kinds in one tensor.

Density convention (shared by the whole project): orientation densities are
taken with respect to the *normalised* uniform measure on S³, so the uniform
density is 1 and its log is 0. Under that measure ``s`` is Beta(m/2, (4-m)/2)
distributed, which gives the normalisers in closed form:

* Watson: ``E[exp(κ t)] = ₁F₁(½; 2; κ) = e^{κ/2} [I₀(κ/2) − I₁(κ/2)]``
* girdle: ``E[exp(κ s)] = (e^κ − 1) / κ`` (``s`` is uniform on [0, 1]).
"""

from __future__ import annotations

import torch
from torch import Tensor

KAPPA_MAX = 1.0e4  # concentrations are kept in [0, KAPPA_MAX] (σ ≈ 0.6° for Watson)

__all__ = [
    "KAPPA_MAX",
    "watson_log_normalizer",
    "girdle_log_normalizer",
    "axial_log_normalizer",
    "watson_mean_resultant",
    "girdle_mean_resultant",
    "solve_concentration",
    "top_axes",
    "sample_axial",
]


def _small(kappa: Tensor, threshold: float) -> tuple[Tensor, Tensor]:
    small = kappa < threshold
    return small, torch.where(small, torch.ones_like(kappa), kappa)


def watson_log_normalizer(kappa: Tensor) -> Tensor:
    """``log ₁F₁(½; 2; κ) = κ + log(i0e(κ/2) − i1e(κ/2))``.

    The scaled Bessel functions make this exact and overflow-free up to
    κ = 1e4; the difference is formed in float64 because it cancels to about
    ``1/κ`` of its terms for large κ.

    Args:
        kappa: (...) concentrations ≥ 0.
    Returns:
        (...) log-normalisers, same dtype as ``kappa``; differentiable.
    """
    k = kappa.to(torch.float64)
    half = 0.5 * k
    out = k + torch.log(torch.special.i0e(half) - torch.special.i1e(half))
    return out.to(kappa.dtype)


def girdle_log_normalizer(kappa: Tensor) -> Tensor:
    """``log((e^κ − 1) / κ) = κ + log(−expm1(−κ)) − log κ``, with its series near 0.

    Args:
        kappa: (...) concentrations ≥ 0.
    Returns:
        (...) log-normalisers; differentiable (the series avoids 0/0 at κ = 0).
    """
    small, safe = _small(kappa, 1e-4)
    big = safe + torch.log(-torch.expm1(-safe)) - torch.log(safe)
    return torch.where(small, 0.5 * kappa + kappa**2 / 24.0, big)


def axial_log_normalizer(kappa: Tensor, girdle: Tensor) -> Tensor:
    """Log-normaliser of either family, chosen per element.

    Args:
        kappa: (...) concentrations; girdle: (...) bool, True for girdle.
    Returns:
        (...) log-normalisers.
    """
    return torch.where(girdle, girdle_log_normalizer(kappa), watson_log_normalizer(kappa))


def watson_mean_resultant(kappa: Tensor) -> tuple[Tensor, Tensor]:
    """``r(κ) = E_κ[(uᵀq)²] = d/dκ log ₁F₁(½; 2; κ)`` and its derivative.

    From the Bessel form, ``r = i1e(κ/2) / (κ (i0e(κ/2) − i1e(κ/2)))``, which is
    the ``(a/c) M(a+1, c+1, κ) / M(a, c, κ)`` of the M-step; the derivative
    (the variance of t) follows from Kummer's equation
    ``κ M'' + (c − κ) M' − a M = 0``: ``r' = (a − (c − κ) r) / κ − r²``.
    Near 0 both come from the Beta(½, 3/2) moments (mean ¼, variance 1/16).

    Args:
        kappa: (...) float64 concentrations ≥ 0.
    Returns:
        (r, dr): (...) each.
    """
    small, safe = _small(kappa, 1e-3)
    half = 0.5 * safe
    i0, i1 = torch.special.i0e(half), torch.special.i1e(half)
    r = i1 / (safe * (i0 - i1))
    dr = (0.5 - (2.0 - safe) * r) / safe - r * r
    r = torch.where(small, 0.25 + kappa / 16.0, r)
    dr = torch.where(small, torch.full_like(kappa, 1.0 / 16.0), dr)
    return r, dr.clamp_min(1e-300)


def girdle_mean_resultant(kappa: Tensor) -> tuple[Tensor, Tensor]:
    """``r(κ) = E_κ[s] = 1/(1 − e^{−κ}) − 1/κ`` and ``r'(κ) = 1/κ² − e^{−κ}/(1 − e^{−κ})²``.

    Args:
        kappa: (...) float64 concentrations ≥ 0.
    Returns:
        (r, dr): (...) each; the series ``½ + κ/12`` and ``1/12`` near 0.
    """
    small, safe = _small(kappa, 1e-3)
    em = -torch.expm1(-safe)
    r = 1.0 / em - 1.0 / safe
    dr = 1.0 / safe**2 - torch.exp(-safe) / em**2
    r = torch.where(small, 0.5 + kappa / 12.0, r)
    dr = torch.where(small, torch.full_like(kappa, 1.0 / 12.0), dr)
    return r, dr.clamp_min(1e-300)


def solve_concentration(target: Tensor, girdle: Tensor, iterations: int = 5) -> Tensor:
    """Maximum-likelihood κ: solve ``r(κ) = target`` on [0, KAPPA_MAX].

    ``r`` is increasing, so a bracketed Newton iteration (bisection whenever
    Newton would leave the bracket) converges for every element within a fixed
    number of steps; targets below the uniform value (¼ Watson, ½ girdle) give
    κ = 0 (the constraint κ ≥ 0 binds), targets above r(KAPPA_MAX) give the bound.

    Args:
        target: (...) mean resultants: top eigenvalue (Watson) or sum of the
            top two eigenvalues (girdle) of the weighted scatter matrix.
        girdle: (...) bool family flags.
        iterations: fixed number of safeguarded Newton steps (from the starts below,
            4 reach round-off for κ in [1e-4, 1e4]; 5 leave a margin).
    Returns:
        (...) κ in the dtype of ``target``.
    """
    t = target.detach().to(torch.float64)
    g = girdle.expand_as(t)
    lo = torch.zeros_like(t)
    hi = torch.full_like(t, KAPPA_MAX)
    # Starts: Sra and Karp's (2013) approximation for Watson,
    # (c r − a)/(r (1 − r)) + r/(2c (1 − r)) with a = ½, c = 2; for the girdle
    # the small-κ series r ≈ ½ + κ/12 or the large-κ asymptote 1 − r ≈ 1/κ.
    tc = t.clamp(1e-6, 1.0 - 1.0 / KAPPA_MAX)
    k_w = (2.0 * tc - 0.5) / (tc * (1.0 - tc)) + tc / (4.0 * (1.0 - tc))
    k_g = torch.where(tc < 0.6, 12.0 * (tc - 0.5), 1.0 / (1.0 - tc))
    k = torch.where(g, k_g, k_w).clamp(0.0, KAPPA_MAX)
    only = bool(g.all()) if g.numel() else True
    none = not bool(g.any())
    for _ in range(iterations):
        if only or none:  # one family for all elements: evaluate only its functions
            r, dr = (girdle_mean_resultant if only else watson_mean_resultant)(k)
        else:
            rw, dw = watson_mean_resultant(k)
            rg, dg = girdle_mean_resultant(k)
            r, dr = torch.where(g, rg, rw), torch.where(g, dg, dw)
        f = r - t
        lo = torch.where(f < 0, k, lo)
        hi = torch.where(f >= 0, k, hi)
        step = k - f / dr
        inside = (step >= lo) & (step <= hi)
        k = torch.where(inside, step, 0.5 * (lo + hi))
    r0 = torch.where(g, 0.5, 0.25)
    k = torch.where(t <= r0, torch.zeros_like(k), k)
    return k.to(target.dtype)


def _norm(x: Tensor, dim: int) -> Tensor:
    """Euclidean norm over ``dim`` (kept); on batches of 4-vectors ``sqrt(sum(x²))`` is far faster
    than ``torch.linalg.vector_norm`` on CPU."""
    return x.square().sum(dim, keepdim=True).sqrt()


def _orthonormal_rows(V: Tensor, tol: Tensor | None = None, best: Tensor | None = None) -> Tensor:
    """Gram-Schmidt of two 4-vectors stored component-first: ``V`` (2, 4, B).

    With ``tol`` (B,) and ``best`` (4, B) it also repairs degenerate vectors, so
    that every output is defined: a first vector shorter than ``tol`` (a start
    orthogonal to the dominant subspace, which would be lost) becomes ``best``, the
    largest column of the iterated matrix (in its range); a second vector that
    vanishes after the projection becomes one orthogonal to the first (the first
    times the unit quaternion i).
    """
    v1, v2 = V[0], V[1]
    if tol is not None:
        v1 = torch.where(_norm(v1, 0) > tol, v1, best)
    n1 = _norm(v1, 0)
    v1 = v1 / n1.clamp_min(1e-30)
    if tol is not None:
        fixed = torch.zeros_like(v1)
        fixed[0] = 1.0
        v1 = torch.where(n1 > 1e-30, v1, fixed)
    v2 = v2 - (v2 * v1).sum(0, keepdim=True) * v1
    n2 = _norm(v2, 0)
    v2 = v2 / n2.clamp_min(1e-30)
    if tol is not None:
        perp = torch.stack((-v1[1], v1[0], -v1[3], v1[2]))
        v2 = torch.where(n2 > tol, v2, perp)
    return torch.stack((v1, v2))


def top_axes(scatter: Tensor, start: Tensor, squarings: int = 1, sweeps: int = 5) -> Tensor:
    """Top two eigenvectors of 4x4 PSD scatter matrices, warm-started.

    Batched LAPACK ``eigh`` on thousands of 4x4 matrices dominates an EM step,
    so the dominant 2-D subspace is found by orthogonal iteration with
    ``S^(2^squarings)`` (repeated squaring, trace-normalised; a low power, as a
    high one would bury the second axis under the round-off of the first
    before each re-orthogonalisation), followed by a
    closed-form 2x2 Rayleigh-Ritz rotation. Power steps never lower the Ritz
    values of a PSD matrix, so warm-starting from the previous axes keeps EM
    monotone (the M-step then uses the achieved quotient, not an eigenvalue).
    The iteration stores matrices and vectors component-first ((4, 4, B) and
    (2, 4, B)), so every product and dot product is an elementwise pass over
    contiguous length-B arrays (small-matrix ``bmm`` and reductions over a
    trailing dimension of 4 are several times slower on CPU). Degenerate
    vectors are repaired after the first product (a start orthogonal to the
    range) and at the end (a rank-1 matrix), and stay defined in between.

    Args:
        scatter: (..., 4, 4) symmetric PSD matrices.
        start: (..., 4, 2) previous axes (any two independent columns).
    Returns:
        (..., 4, 2) orthonormal axes, first column the top Ritz vector.
    """
    batch = scatter.shape[:-2]
    S0 = scatter.reshape(-1, 4, 4).permute(1, 2, 0).contiguous()  # (4, 4, B)
    U = _top_axes_cl(S0, start.reshape(-1, 4, 2).permute(2, 1, 0), squarings, sweeps)
    return U.permute(2, 1, 0).reshape(batch + (4, 2))


def _top_axes_cl(S0: Tensor, start: Tensor, squarings: int = 1, sweeps: int = 5) -> Tensor:
    """``top_axes`` component-first: S0 (4, 4, B), start (2, 4, B) rows; returns (2, 4, B) rows."""
    M = S0 / S0.diagonal(dim1=0, dim2=1).sum(-1).clamp_min(1e-30)
    for _ in range(squarings):
        M = (M[:, :, None] * M[None]).sum(1)  # M @ M
        M = M / M.diagonal(dim1=0, dim2=1).sum(-1).clamp_min(1e-30)
    col = _norm(M, 0)[0]  # (4, B) column norms
    best, top = M[:, 0], col[0]  # the largest column, by comparisons (argmax over 4 rows is slow)
    for j in range(1, 4):
        take = col[j] > top
        best, top = torch.where(take, M[:, j], best), torch.where(take, col[j], top)
    tol = 1e-12 * top
    V = _orthonormal_rows(start, tol, best)  # (2, 4, B)
    for i in range(sweeps):
        V = (V[:, :, None] * M[None]).sum(1)  # rows times a symmetric M: the power step
        V = _orthonormal_rows(V, tol, best) if i in (0, sweeps - 1) else _orthonormal_rows(V)
    v1, v2 = V[0], V[1]
    # Rayleigh-Ritz in span(v1, v2): rotate so that v1 is the top Ritz vector.
    SV = (V[:, :, None] * S0[None]).sum(1)  # (2, 4, B): rows v1ᵀS, v2ᵀS
    a, b, c = (v1 * SV[0]).sum(0), (v1 * SV[1]).sum(0), (v2 * SV[1]).sum(0)
    theta = 0.5 * torch.atan2(2.0 * b, a - c)
    cos, sin = torch.cos(theta), torch.sin(theta)
    return torch.stack((cos * v1 + sin * v2, cos * v2 - sin * v1))  # (2, 4, B)


def sample_axial(
    axes: Tensor, kappa: Tensor, girdle: Tensor, generator: torch.Generator | None = None, max_rounds: int = 1000
) -> Tensor:
    """Exact samples of ``f(q) ∝ exp(κ s(q))`` by rejection from an angular central Gaussian.

    Kent, Ganeiber and Mardia (2018) bound a Bingham density
    ``exp(−qᵀ B q)`` by the ACG density ``(qᵀ Ω q)^(-2)`` with ``Ω = I + 2B/b``;
    here ``B = κ P`` with ``P`` the projector onto the complement of the
    axes, so ``qᵀ B q = κ (1 − s)``. Any ``b`` in (0, 4] gives a valid
    envelope; the root of ``Σ 1/(b + 2λᵢ) = 1`` (here ``b² + (2κ − 4) b − 2mκ = 0``
    for m axes) makes it tight. All elements are drawn together; only the
    rejected ones are redrawn in the next round.

    Args:
        axes: (..., 4, 2) orthonormal axes (Watson uses column 0 only).
        kappa: (...) concentrations ≥ 0.
        girdle: (...) bool family flags.
        generator: optional torch.Generator.
    Returns:
        (..., 4) unit quaternions, one per element.
    """
    shape = torch.broadcast_shapes(axes.shape[:-2], kappa.shape, girdle.shape)
    axes = axes.expand(shape + (4, 2))
    kappa = kappa.expand(shape)
    m = 1.0 + girdle.expand(shape).to(kappa.dtype)
    U = torch.cat((axes[..., :1], axes[..., 1:] * (m - 1.0)[..., None, None]), dim=-1)  # girdle column masked
    beta = 2.0 * kappa - 4.0
    disc = torch.sqrt(beta * beta + 8.0 * m * kappa)
    # Two algebraically equal forms of the positive root, each stable on its side.
    b = torch.where(beta > 0, 4.0 * m * kappa / (beta + disc).clamp_min(1e-30), 0.5 * (disc - beta))
    b = b.clamp(1e-12, 4.0)
    shrink = 1.0 / torch.sqrt(1.0 + 2.0 * kappa / b)
    out = torch.zeros(shape + (4,), dtype=axes.dtype, device=axes.device)
    pending = torch.ones(shape, dtype=torch.bool, device=axes.device)
    for _ in range(max_rounds):
        z = torch.randn(shape + (4,), generator=generator, dtype=axes.dtype, device=axes.device)
        along = U @ (U.mT @ z[..., None])
        y = along[..., 0] + shrink[..., None] * (z - along[..., 0])
        x = y / y.norm(dim=-1, keepdim=True)
        gap = (1.0 - ((U.mT @ x[..., None])[..., 0] ** 2).sum(-1)).clamp_min(0.0)  # 1 − s
        log_bound = 0.5 * (4.0 - b) + 2.0 * torch.log(b / 4.0)
        log_accept = -kappa * gap + 2.0 * torch.log1p(2.0 * kappa * gap / b) + log_bound
        u = torch.rand(shape, generator=generator, dtype=axes.dtype, device=axes.device)
        take = pending & (torch.log(u) < log_accept)
        out = torch.where(take[..., None], x, out)
        pending = pending & ~take
        if not bool(pending.any()):
            return out
    raise RuntimeError("sample_axial: rejection sampler did not finish")
