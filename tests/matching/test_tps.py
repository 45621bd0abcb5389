"""Thin-plate splines against scipy's RBFInterpolator and closed forms."""

import numpy as np
import pytest
import torch
from scipy.interpolate import RBFInterpolator

from graspnet_affordance.matching import bending_energy, tps_fit, tps_kernel, tps_system, tps_warp

DTYPES = [torch.float32, torch.float64]
EPS64 = torch.finfo(torch.float64).eps


def condition(c, lam=0.0):
    """(B,) condition numbers of the TPS systems [[Phi + lam I, X], [X^T, 0]] of control points c (B, K, 2).

    A fit is accurate to about cond eps relative to the size of its targets, whatever the solver; the
    tolerances below are 64 cond eps times that size (a margin of 100 or more on what this costs here).
    """
    c = c.double()
    B, K, _ = c.shape
    X = torch.cat([torch.ones(B, K, 1, dtype=c.dtype), c], -1)
    M = torch.zeros(B, K + 3, K + 3, dtype=c.dtype)
    M[:, :K, :K] = tps_kernel(c, c) + lam * torch.eye(K, dtype=c.dtype)
    M[:, :K, K:] = X
    M[:, K:, :K] = X.mT
    return torch.linalg.cond(M)


def assert_within(actual, expected, tol):
    """|actual - expected| <= tol elementwise (tol broadcast), with assert_close's report on failure."""
    torch.testing.assert_close((actual - expected) / tol, torch.zeros_like(actual), rtol=0, atol=1.0)


def _problem(B=3, K=15, dtype=torch.float64, seed=0):
    g = torch.Generator().manual_seed(seed)
    c = torch.rand(B, K, 2, generator=g, dtype=torch.float64)
    y = c + 0.1 * torch.randn(B, K, 2, generator=g, dtype=torch.float64)
    return c.to(dtype), y.to(dtype)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("lam", [0.0, 0.05, 1.0])
def test_fit_equals_scipy_rbf(dtype, lam):
    c, y = _problem(dtype=dtype)
    d, w = tps_fit(c, y, lam)
    p = torch.rand(3, 20, 2, dtype=torch.float64).to(dtype)
    out = tps_warp(p, c, d, w)
    # scipy solves in float64 from the same (rounded) points: the difference is the fit's round-off in dtype
    tol = 64 * torch.finfo(dtype).eps * condition(c, lam) * y.abs().amax((1, 2))
    for b in range(3):
        ref = RBFInterpolator(
            c[b].double().numpy(), y[b].double().numpy(), kernel="thin_plate_spline", smoothing=lam, degree=1
        )(p[b].double().numpy())
        np.testing.assert_allclose(out[b].double().numpy(), ref, rtol=0, atol=float(tol[b]))


@pytest.mark.parametrize("dtype", DTYPES)
def test_interpolates_exactly_without_smoothing(dtype):
    c, y = _problem(dtype=dtype)
    d, w = tps_fit(c, y, 0.0)
    tol = 64 * torch.finfo(dtype).eps * condition(c) * y.abs().amax((1, 2))
    assert_within(tps_warp(c, c, d, w), y, tol[:, None, None].to(dtype))


def test_affine_map_has_zero_bending_and_is_recovered():
    c, _ = _problem()
    lin = torch.tensor([[1.2, 0.3], [-0.2, 0.8]], dtype=torch.float64)
    t = torch.tensor([0.5, -1.0], dtype=torch.float64)
    y = c @ lin + t
    d, w = tps_fit(c, y, 0.3)
    # w vanishes up to the fit's round-off delta = 64 cond eps |y|, so the energy w^T Phi w is below
    # K |Phi| delta^2 (a warp that kept part of the affine map would have an energy of order 1e-2 or more)
    delta = 64 * EPS64 * condition(c, 0.3) * y.abs().amax((1, 2))
    assert (bending_energy(c, w).abs() <= c.shape[1] * tps_kernel(c, c).abs().amax((1, 2)) * delta**2).all()
    assert_within(d[:, 1:], lin.expand(3, 2, 2), delta[:, None, None])
    assert_within(d[:, 0], t.expand(3, 2), delta[:, None])


def test_lambda2_is_the_ridge_toward_identity():
    # For an affine target the warp vanishes and d solves the ridge problem
    # min |Y - [1 c] d|^2 + lambda2 |A - I|^2, here by augmented least squares.
    c, _ = _problem(B=1)
    y = c @ torch.tensor([[2.0, 0.5], [0.1, 0.4]], dtype=torch.float64) + 0.3
    lam2 = 0.7
    d, _ = tps_fit(c, y, 0.1, lam2)
    X = np.c_[np.ones(c.shape[1]), c[0].numpy()]
    Xa = np.r_[X, np.sqrt(lam2) * np.array([[0, 1, 0], [0, 0, 1.0]])]
    Ya = np.r_[y[0].numpy(), np.sqrt(lam2) * np.eye(2)]
    ref = np.linalg.lstsq(Xa, Ya, rcond=None)[0]
    # a least-squares problem is accurate to about cond(Xa)^2 eps (the normal equations); cond(Xa) ~ 5
    np.testing.assert_allclose(d[0].numpy(), ref, rtol=0, atol=64 * EPS64 * np.linalg.cond(Xa) ** 2 * np.abs(ref).max())


def test_bending_energy_matches_scipy_weights():
    # trace(w^T Phi w) with scipy's own coefficients (RBFInterpolator._coeffs holds w first).
    c, y = _problem(B=1)
    _, w = tps_fit(c, y, 0.0)
    rbf = RBFInterpolator(c[0].numpy(), y[0].numpy(), kernel="thin_plate_spline", degree=1)
    w_ref = rbf._coeffs[: c.shape[1]]
    r = np.linalg.norm(c[0].numpy()[:, None] - c[0].numpy()[None], axis=-1)
    phi = np.where(r > 0, r**2 * np.log(np.where(r > 0, r, 1)), 0)
    # Phi is indefinite: the energy (~27) is what is left of terms summing to E = sum |w| |Phi| |w| (~5e3).
    # w is accurate to 64 cond eps |y| / |w| relative, so the energy to twice that of E, plus its own
    # round-off. (Scipy's own coefficients: a wrong energy formula is off by a factor.)
    E = np.trace(np.abs(w_ref).T @ np.abs(phi) @ np.abs(w_ref))
    rel_w = 64 * EPS64 * float(condition(c)[0]) * float(y.abs().max()) / np.abs(w_ref).max()
    np.testing.assert_allclose(bending_energy(c, w)[0].item(), np.trace(w_ref.T @ phi @ w_ref), rtol=0,
                               atol=(2 * rel_w + 64 * EPS64) * E)


def test_padding_mask_equals_unpadded_problem():
    c, y = _problem(B=2, K=12)
    cp = torch.cat([c, torch.randn(2, 5, 2, dtype=c.dtype)], 1)
    yp = torch.cat([y, torch.randn(2, 5, 2, dtype=c.dtype)], 1)
    mask = torch.zeros(2, 17, dtype=torch.bool)
    mask[:, :12] = True
    d, w = tps_fit(c, y, 0.1, 0.01)
    dp, wp = tps_fit(cp, yp, 0.1, 0.01, mask)
    # other matrix sizes, other LAPACK rounding: equal to the fits' round-off (the ridge only helps)
    tol = (64 * EPS64 * condition(c, 0.1) * y.abs().amax((1, 2)))[:, None, None]
    assert_within(dp, d, tol)
    assert_within(wp[:, :12], w, tol)
    assert wp[:, 12:].abs().max() == 0


def test_degenerate_inputs():
    c, y = _problem(B=1, K=6)
    with pytest.raises(ValueError, match="at least 3"):
        tps_fit(c[:, :2], y[:, :2])
    line = torch.stack([torch.linspace(0, 1, 6), 2 * torch.linspace(0, 1, 6)], -1)[None].double()
    with pytest.raises(ValueError, match="collinear"):
        tps_fit(line, y)
    dup = torch.cat([c, c[:, :2]], 1)
    ydup = torch.cat([y, y[:, :2] + 0.1], 1)
    with pytest.raises(ValueError, match="duplicate"):
        tps_fit(dup, ydup, 0.0)
    d, w = tps_fit(dup, ydup, 0.1)
    assert torch.isfinite(d).all() and torch.isfinite(w).all()
    with pytest.raises(ValueError, match=r"\(B, K, 2\)"):
        tps_fit(c[0], y[0])


def test_gradcheck_through_control_and_target():
    c, y = _problem(B=2, K=7)
    c.requires_grad_(True)
    y.requires_grad_(True)
    p = torch.rand(2, 4, 2, dtype=torch.float64)

    def fn(c, y):
        d, w = tps_fit(c, y, 0.2, 0.05)
        return tps_warp(p, c, d, w), bending_energy(c, w)

    assert torch.autograd.gradcheck(fn, (c, y))


def test_system_is_reusable_for_many_lambdas():
    c, y = _problem(B=2)
    sys_ = tps_system(c)
    assert sys_.eigval.shape == (2, c.shape[1] - 3)
    # Q2^T Phi Q2 is positive definite for distinct points (r^2 log r is CPD of order 2).
    assert (sys_.eigval > 0).all()


def test_scaled_system_equals_the_system_of_the_scaled_points():
    # One eigendecomposition per model, many placements: scaled_system must solve exactly as tps_system does.
    from graspnet_affordance.matching.tps import scaled_system, tps_solve

    g = torch.Generator().manual_seed(0)
    c = torch.randn(3, 9, 2, generator=g, dtype=torch.float64) + 2.0  # not centred
    mask = torch.ones(3, 9, dtype=torch.bool)
    mask[1, 6:] = False  # padded
    base = tps_system(c, mask)
    index = torch.tensor([0, 1, 1, 2, 0])
    scale = torch.tensor([0.3, 1.0, 40.0, 7.5, 120.0], dtype=torch.float64)
    got = scaled_system(base, index, scale)
    ref = tps_system(c[index] * scale[:, None, None], mask[index])
    # Elementwise round-off bounds: coordinates scale by s; a kernel entry s^2 r^2 log(s r) is formed from
    # s^2 r^2 log r and s^2 r^2 log s, which cancel where s r ~ 1, and r^2 from differences of coordinates
    # of size |c| (not centred: ~3), which carry round-off 2 r |c| s^2 eps: relative to the sum of sizes.
    ci = c[index]
    r2 = (ci[:, :, None] - ci[:, None]).square().sum(-1)
    log_r = 0.5 * torch.log(torch.where(r2 > 0, r2, 1.0))
    s = scale[:, None, None]
    reach = float(ci.norm(dim=-1).max())
    sizes = {"control": s * ci.abs(), "hom": 1 + s * ci.abs().amax(-1, keepdim=True),
             "kernel": 1 + s**2 * (r2 + 2 * r2.sqrt() * reach) * (log_r.abs() + torch.log(s).abs() + 1)}
    for name, size in sizes.items():
        assert_within(getattr(got, name), getattr(ref, name), 64 * EPS64 * size)
    target = torch.randn(5, 9, 2, generator=g, dtype=torch.float64) * scale[:, None, None]
    lam1 = torch.tensor([0.0, 0.1, 1.0, 3.0, 10.0], dtype=torch.float64) * scale**2
    # The two systems are equal to round-off, so the solves agree to the fits' round-off; conditioning is
    # scale-free (lambda1 scales with s^2), so the unscaled points' condition numbers serve.
    cond = torch.stack([condition(ci[b : b + 1, : int(mask[i].sum())], float(lam1[b] / scale[b] ** 2))[0]
                        for b, i in enumerate(index.tolist())])  # fmt: skip
    tol = (64 * EPS64 * cond * target.abs().amax((1, 2)))[:, None, None]
    for a, b in zip(tps_solve(got, target, lam1, 0.05, True), tps_solve(ref, target, lam1, 0.05, True), strict=True):
        assert_within(a * mask[index, :, None] if a.shape[1] == 9 else a,
                      b * mask[index, :, None] if b.shape[1] == 9 else b, tol)
    with pytest.raises(ValueError, match="scale"):
        scaled_system(base, index, -scale)


def test_thin_matmul_is_the_product():
    from graspnet_affordance.matching.tps import thin_matmul

    g = torch.Generator().manual_seed(0)
    for dtype in (torch.float32, torch.float64):
        a = torch.randn(3, 4, 7, 9, generator=g, dtype=dtype)
        b = torch.randn(3, 4, 9, 2, generator=g, dtype=dtype)
        # Any order of summing n = 9 products is within n eps |a| |b| of the exact product (to first
        # order), so two orders are within twice that of each other, elementwise.
        eps = torch.finfo(dtype).eps
        assert_within(thin_matmul(a, b), a @ b, 2 * 9 * eps * (a.abs() @ b.abs()))
        # non-contiguous operands (transposed views), broadcast batch
        at = torch.randn(3, 1, 9, 7, generator=g, dtype=dtype).transpose(-1, -2)
        assert_within(thin_matmul(at, b), at @ b, 2 * 9 * eps * (at.abs() @ b.abs()))
