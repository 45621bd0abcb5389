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

import math

import torch
from torch import Tensor
from torch.autograd.function import once_differentiable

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
    "axial_second_moment",
    "axial_mean",
    "canonical_sign",
]


def _small(kappa: Tensor, threshold: float) -> tuple[Tensor, Tensor]:
    small = kappa < threshold
    return small, torch.where(small, torch.ones_like(kappa), kappa)


def watson_log_normalizer(kappa: Tensor) -> Tensor:
    """``log ₁F₁(½; 2; κ)``: ``κ + log(i0e(κ/2) − i1e(κ/2))`` for κ ≥ 0, ``log(i0e(|κ|/2) + i1e(|κ|/2))`` below.

    The scaled Bessel functions make this exact and overflow-free up to
    κ = 1e4; the difference is formed in float64 because it cancels to about
    ``1/κ`` of its terms for large κ. The families use κ ≥ 0; negative κ (the
    same function, ``I₁`` being odd) is evaluated too, so that the function is
    smooth through 0 (two-sided differences, ``gradcheck``).

    The derivative is not autograd's through ``i0e``, which has a kink at 0
    (``i0e(x) = e^{-|x|} I₀(x)``: autograd gives 0.75 at κ = 0, the true value is
    ¼): it is the mean resultant ``E_κ[t]`` from ``_watson_moments`` (power series
    for |κ| < 1, Bessel ratio beyond), and its derivative ``Var_κ(t)``, so first
    and second derivatives are exact.

    Args:
        kappa: (...) concentrations (the families use κ ≥ 0).
    Returns:
        (...) log-normalisers, same dtype as ``kappa``; twice differentiable.
    """
    return _WatsonLogNormalizer.apply(kappa.to(torch.float64)).to(kappa.dtype)


_SERIES_TERMS = 24  # |κ| < 1: the terms of ₁F₁'s series fall below 1/n!, about 1.6e-24 at n = 24
_ASYMPTOTIC_FROM, _ASYMPTOTIC_TERMS = 60.0, 40  # κ ≥ 60: the asymptotic series' 40th term is below 1e-20


def _watson_moments(kappa: Tensor) -> tuple[Tensor, Tensor]:
    """``E_κ[t]`` and ``Var_κ(t)`` of ``t`` with density ∝ e^{κt} Beta(½, 3/2): the first two derivatives
    of ``log ₁F₁(½; 2; κ)``, for any real float64 κ: the mean to a few eps relative, the variance too
    except for 10 ≲ κ < 60, where Kummer's form cancels to about 1e-12 relative.

    With ``M(a, c, κ) = ₁F₁(a; c; κ)``, a = ½, c = 2:

    * |κ| < 1: the power series, ``E[t] = (a/c) M(a+1, c+1)/M(a, c)`` and
      ``E[t²] = a(a+1)/(c(c+1)) M(a+2, c+2)/M(a, c)``;
    * κ ≥ 60: the large-κ expansion ``M ∝ e^κ κ^{a−c} S(κ)``, ``S = Σ (c−a)ₙ (1−a)ₙ / n! κ⁻ⁿ``, so
      ``E[t] = 1 − 3/(2κ) + S'/S`` and ``Var(t) = 3/(2κ²) + S''/S − (S'/S)²`` (no cancellation, unlike
      the Bessel difference, whose round-off of eps κ would swamp the variance of about 1/κ²);
    * otherwise ``E[t] = i1e(h) / (|κ| (i0e(h) − sign(κ) i1e(h)))``, h = |κ|/2, and the variance
      from Kummer's equation, ``(a − (c − κ) E[t])/κ − E[t]²``.
    """
    small = kappa.abs() < 1.0
    large = kappa >= _ASYMPTOTIC_FROM
    ks = torch.where(small, kappa, torch.zeros_like(kappa))
    terms = [torch.ones_like(ks) for _ in range(3)]  # the n-th terms of M(½, 2), M(3/2, 3), M(5/2, 4)
    sums = [torch.ones_like(ks) for _ in range(3)]
    for n in range(_SERIES_TERMS):
        for j, (a, c) in enumerate(((0.5, 2.0), (1.5, 3.0), (2.5, 4.0))):
            terms[j] = terms[j] * ((a + n) / (c + n) / (n + 1)) * ks
            sums[j] = sums[j] + terms[j]
    mean_s = 0.25 * sums[1] / sums[0]
    var_s = 0.125 * sums[2] / sums[0] - mean_s * mean_s
    inv = 1.0 / torch.where(large, kappa, torch.full_like(kappa, _ASYMPTOTIC_FROM))
    term, S, S1, S2 = torch.ones_like(inv), torch.ones_like(inv), torch.zeros_like(inv), torch.zeros_like(inv)
    for n in range(1, _ASYMPTOTIC_TERMS):
        term = term * ((0.5 + n) * (n - 0.5) / n) * inv  # (3/2)_n (1/2)_n / n! κ⁻ⁿ
        S, S1, S2 = S + term, S1 - n * term * inv, S2 + n * (n + 1) * term * inv * inv
    mean_a = 1.0 - 1.5 * inv + S1 / S
    var_a = 1.5 * inv * inv + S2 / S - (S1 / S) ** 2
    kb = torch.where(small, torch.ones_like(kappa), kappa)
    h = 0.5 * kb.abs()
    i0, i1 = torch.special.i0e(h), torch.special.i1e(h)
    mean_b = i1 / (kb.abs() * (i0 - torch.sign(kb) * i1))
    var_b = (0.5 - (2.0 - kb) * mean_b) / kb - mean_b * mean_b
    mean = torch.where(small, mean_s, torch.where(large, mean_a, mean_b))
    return mean, torch.where(small, var_s, torch.where(large, var_a, var_b))


class _WatsonLogNormalizer(torch.autograd.Function):
    """``log ₁F₁(½; 2; κ)`` on float64 κ with the derivative ``E_κ[t]`` (see ``watson_log_normalizer``),
    in reverse and forward mode (``torch.func.hessian`` is forward over reverse)."""

    generate_vmap_rule = True

    @staticmethod
    def forward(kappa: Tensor) -> Tensor:
        h = 0.5 * kappa.abs()
        i0, i1 = torch.special.i0e(h), torch.special.i1e(h)
        up = kappa >= 0
        return torch.where(up, kappa, torch.zeros_like(kappa)) + torch.log(torch.where(up, i0 - i1, i0 + i1))

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:
        ctx.save_for_backward(inputs[0])
        ctx.save_for_forward(inputs[0])

    @staticmethod
    def backward(ctx, grad: Tensor) -> Tensor:
        (kappa,) = ctx.saved_tensors
        return grad * _WatsonMeanT.apply(kappa)

    @staticmethod
    def jvp(ctx, tangent: Tensor) -> Tensor:
        (kappa,) = ctx.saved_tensors
        return tangent * _WatsonMeanT.apply(kappa)


class _WatsonMeanT(torch.autograd.Function):
    """``E_κ[t]`` on float64 κ with the derivative ``Var_κ(t)`` (no third derivative)."""

    generate_vmap_rule = True

    @staticmethod
    def forward(kappa: Tensor) -> Tensor:
        return _watson_moments(kappa)[0]

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:
        ctx.save_for_backward(inputs[0])
        ctx.save_for_forward(inputs[0])

    @staticmethod
    @once_differentiable
    def backward(ctx, grad: Tensor) -> Tensor:
        (kappa,) = ctx.saved_tensors
        return grad * _watson_moments(kappa)[1]

    @staticmethod
    def jvp(ctx, tangent: Tensor) -> Tensor:
        (kappa,) = ctx.saved_tensors
        return tangent * _watson_moments(kappa)[1]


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


def axial_second_moment(axes: Tensor, kappa: Tensor, girdle: Tensor) -> Tensor:
    """``E[q qᵀ]`` of ``f(q) ∝ exp(κ s(q))`` in closed form.

    The law is invariant under the rotations of R⁴ that keep span(A) (``m`` axes) and its
    complement, so ``E[q qᵀ] = α P + β (I − P)`` with ``P = A Aᵀ``; ``tr P E[q qᵀ] = E[s] = r(κ)``
    and the trace 1 give ``α = r/m``, ``β = (1 − r)/(4 − m)``.

    Args:
        axes: (..., 4, 2) orthonormal axes (Watson uses column 0 only).
        kappa: (...) concentrations ≥ 0; girdle: (...) bool family flags.
    Returns:
        (..., 4, 4) symmetric, trace 1, in the dtype of ``axes``; differentiable.
    """
    k = kappa.to(torch.float64)
    r = torch.where(girdle, girdle_mean_resultant(k)[0], _WatsonMeanT.apply(k)).to(axes.dtype)
    m = 1.0 + girdle.to(axes.dtype)
    u1, u2 = axes[..., 0], axes[..., 1]
    P = u1[..., :, None] * u1[..., None, :] + (m - 1.0)[..., None, None] * (u2[..., :, None] * u2[..., None, :])
    alpha, beta = r / m, (1.0 - r) / (4.0 - m)
    eye = torch.eye(4, dtype=axes.dtype, device=axes.device)
    return alpha[..., None, None] * P + beta[..., None, None] * (eye - P)


def canonical_sign(q: Tensor) -> Tensor:
    """(..., 4) ``q`` or ``−q``, whichever has its first nonzero component positive (w ≥ 0 unless w = 0)."""
    s = torch.zeros_like(q[..., 0])
    for c in q.unbind(-1):
        s = torch.where(s == 0, torch.sign(c), s)
    return q * torch.where(s == 0, torch.ones_like(s), s)[..., None]


def axial_mean(second_moment: Tensor, factor: float = 64.0) -> Tensor:
    """The axial mean: the principal eigenvector of ``E[q qᵀ]``, with ``canonical_sign``.

    ``E[q]`` of an antipodally symmetric law is 0; the axis ``±u`` that maximises ``E[(uᵀq)²]``
    is its mean orientation. It is defined where the top eigenvalue is simple; where the gap to
    the second is within ``factor`` eps of the dtype (of a trace-1 matrix: a girdle, whose top
    eigenvalue is double, or the uniform law) it is NaN, as torch returns NaN for moments that
    do not exist.

    Args:
        second_moment: (..., 4, 4) symmetric PSD matrices of trace 1.
    Returns:
        (..., 4) unit quaternions or NaN, in the input's dtype.
    """
    lam, vec = torch.linalg.eigh(second_moment.to(torch.float64))
    u = canonical_sign(vec[..., 3]).to(second_moment.dtype)
    unique = (lam[..., 3] - lam[..., 2]) > factor * torch.finfo(second_moment.dtype).eps
    return torch.where(unique[..., None], u, torch.full_like(u, math.nan))
