"""The named steps of the M-step and of the EM starts, each against a brute-force or scipy reference."""

import math

import numpy as np
import pytest
import scipy.optimize as so
import scipy.special as sp
import scipy.stats as st
import torch
from test_em import expanded_form_scale

from graspnet_affordance.geometry import quat_to_matrix, random_quaternion
from graspnet_affordance.mixtures import PoseMixture, fit_pose_mixture, initial_mixtures
from graspnet_affordance.mixtures.em import (
    _EXPAND_M,
    _S,
    _axes_step,
    _centre_mean,
    _covariance_step,
    _family_step,
    _fit_hard_labels,
    _kmeanspp_seeds,
    _moments,
    _nearest_seed,
    _neutral_mixtures,
    _offset_step,
    _pose_distance,
    _start_labels,
    pose_features,
)
from graspnet_affordance.mixtures.icl import _check_fit_inputs, _complete_log_likelihood, _held_out_log_likelihoods
from graspnet_affordance.mixtures.orientation import KAPPA_MAX

EPS = torch.finfo(torch.float64).eps
F64 = {"dtype": torch.float64}


def _weighted_means(p, q, r):
    """T (146, A) in the M-step's order and the weights (A,), as ``_m_step_flat`` forms them from r (A, N)."""
    T = torch.mm(pose_features(p, q).T, r.T)
    W = T[0]
    return T.index_select(0, _EXPAND_M) / W, W


def _problem(seed, A=3, N=60):
    g = torch.Generator().manual_seed(seed)
    p = 0.05 * torch.randn(N, 3, generator=g, **F64)
    q = random_quaternion(N, g, dtype=torch.float64)
    r = torch.rand(A, N, generator=g, **F64) * 2.0
    B = 0.01 * torch.randn(A, 3, 3, generator=g, **F64)
    L = torch.linalg.cholesky(B @ B.mT + 1e-4 * torch.eye(3, **F64))  # (A, 3, 3)
    return p, q, r, L


@pytest.mark.parametrize("tau", [0.01, 0.25, math.inf])  # 0.01 m: the prior matters (1/τ² ~ |H|)
def test_offset_step_is_the_weighted_least_squares_solution(tau):
    """Reference: argmin over (o, μ) of Σ r_n |L⁻¹(p_n + R_n o − μ)|² + |o|²/τ², by lstsq on the stacked residuals."""
    p, q, r, L = _problem(0)
    T, W = _weighted_means(p, q, r)
    S = _moments(T)
    o = _offset_step(S, W, L.permute(1, 2, 0).contiguous(), tau)
    mu = _centre_mean(S, o)
    R = quat_to_matrix(q)
    eye = torch.eye(3, **F64)
    for k in range(r.shape[0]):
        Li = torch.linalg.inv(L[k])
        w = r[k].sqrt()[:, None, None]
        design = (w * (Li @ torch.cat((R, -eye.expand(len(p), 3, 3)), -1))).reshape(-1, 6)
        rhs = -(w[..., 0] * (p @ Li.T)).reshape(-1)
        if math.isfinite(tau):
            design = torch.cat((design, torch.cat((eye / tau, torch.zeros(3, 3, **F64)), 1)))
            rhs = torch.cat((rhs, torch.zeros(3, **F64)))
        x = torch.linalg.lstsq(design, rhs[:, None], driver="gelsd").solution[:, 0]
        # The step solves the normal equations N x = b from expanded moments: each of their entries sums up to
        # 81 terms of at most Σ r |P| (|p| + 1)² (|R| = 1), rounding at an eps of that each (the adjugate
        # solve adds a few more: 256 eps), and the solution moves by |N⁻¹| times that times (1 + |x|).
        normal = design.T @ design
        size = float(r[k].sum()) / float(torch.linalg.svdvals(L[k])[-1]) ** 2 * (1 + float(p.abs().max())) ** 2
        inv_norm = float(torch.linalg.matrix_norm(torch.linalg.inv(normal), 2))
        tol = 256 * EPS * inv_norm * size * (1 + float(x.abs().max()))
        torch.testing.assert_close(o[:, k], x[:3], rtol=0, atol=tol)
        torch.testing.assert_close(mu[:, k], x[3:], rtol=0, atol=tol)


def test_covariance_step_is_the_weighted_covariance_of_the_centres():
    p, q, r, L = _problem(1)
    T, W = _weighted_means(p, q, r)
    S = _moments(T)
    o = 0.05 * torch.randn(3, r.shape[0], generator=torch.Generator().manual_seed(2), **F64)
    mu = _centre_mean(S, o)
    floor = 1e-6
    Lnew = _covariance_step(S, o, mu, floor)
    R = quat_to_matrix(q)
    for k in range(r.shape[0]):
        c = p + R @ o[:, k]  # (N, 3) grasp centres
        w = r[k] / r[k].sum()
        cbar = (w[:, None] * c).sum(0)
        torch.testing.assert_close(mu[:, k], cbar, rtol=0, atol=64 * EPS * float(c.abs().max()))
        cov = ((c - cbar).T * w) @ (c - cbar) + floor * torch.eye(3, **F64)
        got = Lnew[:, :, k] @ Lnew[:, :, k].T
        # E[c cᵀ] − μ μᵀ from moments: the round-off is a few eps of the largest |c|² (64 eps |c|²max)
        torch.testing.assert_close(got, cov, rtol=0, atol=64 * EPS * float(c.abs().max()) ** 2)
        assert bool((torch.diagonal(Lnew[:, :, k]) > 0).all())


def _scatter(eigenvalues, generator):
    V = torch.linalg.qr(torch.randn(4, 4, generator=generator, **F64))[0]
    return V @ torch.diag(torch.tensor(eigenvalues, **F64)) @ V.T, V


def test_axes_step_finds_the_top_eigenspace_and_its_rayleigh_quotients():
    g = torch.Generator().manual_seed(3)
    lam = [0.05, 0.1, 0.25, 0.6]  # ascending, as eigh
    Tq, V = _scatter(lam, g)
    top = V[:, [3, 2]].T  # (2, 4) rows: the reference axes
    # (a) a start that spans the right plane (rotated within it): only the Ritz rotation is left to do
    c, s = math.cos(0.7), math.sin(0.7)
    start = torch.stack((c * top[0] + s * top[1], c * top[1] - s * top[0]))
    # (b) a start off the plane by 1e-2: each of the 5 sweeps of S² shrinks the error by (λ₃/λ₂)² = 0.16
    start_b = torch.linalg.qr((top + 1e-2 * torch.randn(2, 4, generator=g, **F64)).T)[0].T
    for st_, tol in ((start, 64 * EPS), (start_b, 1e-2 * (0.1 / 0.25) ** 10 * 10)):
        axes, r1, r2 = _axes_step(Tq[:, :, None].repeat(1, 1, 2), st_[:, :, None].repeat(1, 1, 2))
        for k in range(2):
            u = axes[:, :, k]
            torch.testing.assert_close(u @ u.T, torch.eye(2, **F64), rtol=0, atol=64 * EPS)
            assert float((u[0] @ top[0]).abs()) == pytest.approx(1.0, abs=tol)  # the top axis, up to sign
            torch.testing.assert_close(u.T @ u, top.T @ top, rtol=0, atol=tol)  # the plane
            # Rayleigh quotients: exact for the achieved axes, and quadratic in the axes' error
            assert float(r1[k]) == pytest.approx(float(u[0] @ Tq @ u[0]), abs=64 * EPS)
            assert float(r1[k]) == pytest.approx(lam[3], abs=tol**2 + 64 * EPS)
            assert float(r2[k]) == pytest.approx(lam[3] + lam[2], abs=tol**2 + 64 * EPS)


def _profile(r, girdle):
    """scipy: max over κ in [0, 700] of κ r − log normaliser (hyp1f1 for Watson, (e^κ − 1)/κ for the girdle)."""
    def nll(k):
        log_c = math.log(sp.hyp1f1(0.5, 2.0, k)) if not girdle else (k + math.log(-math.expm1(-k)) - math.log(k))
        return -(k * r - log_c)

    res = so.minimize_scalar(nll, bounds=(1e-9, 700.0), method="bounded", options={"xatol": 1e-10})
    return res.x, -res.fun


def test_family_step_against_scipy_profile_likelihoods():
    # Mean resultants: Watson-like (top axis dominant), girdle-like (two equal axes), and near uniform.
    r1 = torch.tensor([0.8, 0.45, 0.26], **F64)
    r2 = torch.tensor([0.85, 0.9, 0.51], **F64)
    weight = torch.tensor([50.0, 50.0, 50.0], **F64)
    penalty = 0.5 * math.log(50)
    girdle, kappa = _family_step(r1, r2, weight, penalty, "both")
    for k in range(3):
        kw, lw = _profile(float(r1[k]), False)
        kg, lg = _profile(float(r2[k]), True)
        want = 50.0 * (lg - lw) > penalty
        assert bool(girdle[k]) == want
        # κ solves r(κ) = r̄ (5 Newton steps to round-off); scipy's bounded search stops at xatol 1e-10,
        # and its κ moves by that over a flat optimum: 1e-6 relative covers both.
        assert float(kappa[k]) == pytest.approx(kg if want else kw, rel=1e-6, abs=1e-6)
    assert girdle.tolist() == [False, True, False]  # the cases are far from the decision boundary
    for families, r in (("watson", r1), ("girdle", r2)):
        flags, kappa = _family_step(r1, r2, weight, penalty, families)
        assert flags.tolist() == [families == "girdle"] * 3
        for k in range(3):
            assert float(kappa[k]) == pytest.approx(_profile(float(r[k]), families == "girdle")[0], rel=1e-6, abs=1e-6)
    # the bound: a mean resultant beyond r(KAPPA_MAX) gives KAPPA_MAX
    _, kappa = _family_step(torch.tensor([1.0 - 1e-9], **F64), torch.tensor([1.0], **F64), weight[:1], 0.0, "watson")
    assert float(kappa[0]) == KAPPA_MAX


def test_moments_are_the_named_feature_blocks():
    p, q, r, _ = _problem(4, A=2, N=30)
    T, _ = _weighted_means(p, q, r)
    S = _moments(T)
    R = quat_to_matrix(q)
    w = r / r.sum(1, keepdim=True)  # (A, N)
    torch.testing.assert_close(S.p, (w @ p).T, rtol=0, atol=16 * EPS)
    torch.testing.assert_close(S.R.permute(2, 0, 1), torch.einsum("kn,nab->kab", w, R), rtol=0, atol=16 * EPS)
    torch.testing.assert_close(S.pp.permute(2, 0, 1), torch.einsum("kn,na,nc->kac", w, p, p), rtol=0, atol=16 * EPS)
    Rp = torch.einsum("kn,nab,nc->kacb", w, R, p).reshape(2, 9, 3)  # [(a, c), b] = E[R_ab p_c]
    torch.testing.assert_close(S.Rp.permute(2, 0, 1), Rp, rtol=0, atol=16 * EPS)
    RR = torch.einsum("kn,nab,ncd->kacbd", w, R, R).reshape(2, 9, 9)  # [(a, c), (b, d)] = E[R_ab R_cd]
    torch.testing.assert_close(S.RR.permute(2, 0, 1), RR, rtol=0, atol=16 * EPS)
    Tq = T[_S["qq"]].reshape(4, 4, 2).permute(2, 0, 1)
    torch.testing.assert_close(Tq, torch.einsum("kn,ni,nj->kij", w, q, q), rtol=0, atol=16 * EPS)
    assert np.isfinite(S.RR.numpy()).all()


def test_pose_distance_and_nearest_seed_brute_force():
    g = torch.Generator().manual_seed(5)
    N = 9
    p = 0.1 * torch.randn(N, 3, generator=g, **F64)
    q = random_quaternion(N, g, dtype=torch.float64)
    dist = _pose_distance(p, q)
    P, Q = p.numpy(), q.numpy()
    scale = ((P - P.mean(0)) ** 2).mean(0).sum()
    want = np.array([[max(0.0, ((P[i] - P[j]) ** 2).sum() / scale + 1 - (Q[i] @ Q[j]) ** 2) for j in range(N)]
                     for i in range(N)])  # fmt: skip
    np.testing.assert_allclose(dist.numpy(), want, rtol=0, atol=64 * EPS * (1 + want.max()))
    assert float(_pose_distance(p, -q).sub(dist).abs().max()) <= 64 * EPS  # q and −q alike
    seeds = torch.randint(N, (6, 4), generator=g)
    size = torch.tensor([1, 2, 3, 4, 4, 2])
    labels = _nearest_seed(dist, seeds, size)
    for i in range(6):
        for n in range(N):
            d = [want[seeds[i, j], n] for j in range(int(size[i]))]
            assert want[seeds[i, labels[i, n]], n] == pytest.approx(min(d), abs=64 * EPS * (1 + want.max()))
            assert int(labels[i, n]) < int(size[i])


def test_kmeanspp_seeds_follow_the_kmeanspp_law():
    """Chi-square goodness of fit (p > 1e-3, fixed seed): the first seed uniform, each next one ∝ its distance
    to the nearest earlier seed (+ 1e-12, the draw's floor)."""
    g = torch.Generator().manual_seed(6)
    N, n = 5, 40_000
    A = torch.rand(N, N, generator=g, **F64)
    dist = (A + A.T).fill_diagonal_(0.0)
    seeds = _kmeanspp_seeds(dist, n, 3, g)
    D = dist.numpy() + 1e-12
    counts = np.bincount(seeds[:, 0].numpy(), minlength=N)
    assert st.chisquare(counts, np.full(N, n / N)).pvalue > 1e-3
    for j in (1, 2):
        near = D[seeds[:, 0].numpy()]
        for i in range(1, j):
            near = np.minimum(near, D[seeds[:, i].numpy()])
        key = seeds[:, :j].numpy() @ (N ** np.arange(j))  # the earlier seeds as one context number
        for c in np.unique(key):
            rows = key == c
            observed = np.bincount(seeds[rows, j].numpy(), minlength=N)
            prob = near[rows][0] / near[rows][0].sum()
            keep = prob * rows.sum() > 1e-6  # contexts' impossible seeds (an earlier seed: distance 0)
            assert observed[~keep].sum() == 0
            expected_c = prob[keep] * rows.sum()
            if keep.sum() > 1:
                assert st.chisquare(observed[keep], expected_c).pvalue > 1e-3


def test_neutral_mixtures_and_the_hard_label_fit():
    g = torch.Generator().manual_seed(7)
    N, restarts, B = 40, 2, 3
    p = 0.1 * torch.randn(N, 3, generator=g, **F64)
    q = random_quaternion(N, g, dtype=torch.float64)
    m = _neutral_mixtures(p, q, restarts, B, True, True)
    assert m.batch_shape == (restarts, B) and m.num_components == B
    assert m.active().sum(-1).tolist() == [[1, 2, 3]] * restarts
    P = p.numpy()
    cov = np.cov(P.T, bias=True) + 1e-6 * np.eye(3)
    L = m.scale_tril[0, 0, 0].numpy()
    np.testing.assert_allclose(L @ L.T, cov, rtol=0, atol=64 * EPS * np.abs(cov).max())
    np.testing.assert_allclose(m.component_means[1, 2, 1].numpy(), P.mean(0), rtol=0, atol=64 * EPS)
    w, V = np.linalg.eigh(q.numpy().T @ q.numpy() / N)
    top = m.axes[0, 0, 0].numpy()  # (4, 2)
    # the span of the scatter's top two eigenvectors (the eigenvalues are distinct for random data)
    np.testing.assert_allclose(top @ top.T, V[:, 2:] @ V[:, 2:].T, rtol=0, atol=1e3 * EPS / (w[2] - w[1]))
    # One M-step on hard labels, position only: every component is its labelled points' mean and covariance.
    labels = torch.randint(B, (restarts * B, N), generator=g) % torch.arange(1, B + 1).repeat(restarts)[:, None]
    position = _neutral_mixtures(p, q, restarts, B, False, False)
    fit = _fit_hard_labels(position, p, q, labels, {"family_penalty": 0.0})
    for s in range(restarts * B):
        r, b = divmod(s, B)
        for k in range(b + 1):
            x = P[labels[s].numpy() == k]
            if len(x) < 2:
                continue
            assert math.exp(float(fit.log_weights[r, b, k])) == pytest.approx(len(x) / N, abs=64 * EPS)
            np.testing.assert_allclose(fit.component_means[r, b, k].numpy(), x.mean(0), rtol=0, atol=1e3 * EPS)
            Lk = fit.scale_tril[r, b, k].numpy()
            want = np.cov(x.T, bias=True) + 1e-6 * np.eye(3)
            # expanded moments E[p pᵀ] − μ μᵀ about the data mean: round-off of a few eps of |p|²max
            np.testing.assert_allclose(Lk @ Lk.T, want, rtol=0, atol=64 * EPS * float(np.abs(P).max()) ** 2)
        assert bool(torch.isinf(fit.log_weights[r, b, b + 1 :]).all())


def test_start_labels_ranges():
    g = torch.Generator().manual_seed(8)
    p = 0.1 * torch.randn(30, 3, generator=g, **F64)
    q = random_quaternion(30, g, dtype=torch.float64)
    for frac in (0.0, 0.5, 1.0):
        labels = _start_labels(p, q, 4, 5, frac, torch.Generator().manual_seed(9))
        assert labels.shape == (20, 30)
        assert bool((labels <= torch.arange(5).repeat(4)[:, None]).all()) and bool((labels >= 0).all())
    # seeded rows label each sample with its nearest seed, and k-means++ spreads the 5 seeds of an element
    # over 30 random poses: more than one label is used
    seeded = _start_labels(p, q, 4, 5, 1.0, torch.Generator().manual_seed(9))
    assert all(len(torch.unique(seeded[s])) > 1 for s in range(4, 20, 5))


def _two_types(n, seed):
    g = torch.Generator().manual_seed(seed)
    dd = F64
    axes = torch.linalg.qr(torch.randn(2, 4, 2, generator=g, **dd))[0]
    truth = PoseMixture(torch.log(torch.tensor([0.4, 0.6], **dd)), torch.tensor([[0.0, 0, 0], [0.2, 0, 0]], **dd),
                        0.01 * torch.eye(3, **dd).expand(2, 3, 3), torch.tensor([[0, 0, 0.05], [0, 0.04, 0]], **dd),
                        torch.tensor([False, True]), axes, torch.tensor([40.0, 20.0], **dd))  # fmt: skip
    return truth.sample_poses(n, g)


def test_complete_log_likelihood_is_the_best_component_per_sample():
    """Reference: each candidate's own per-component densities (triangular solves, no feature expansion)."""
    p, q = _two_types(120, 10)
    init = initial_mixtures(p[:60], q[:60], 2, 3, torch.Generator().manual_seed(11))
    shift = p[:60].mean(0)
    got = _complete_log_likelihood(init, shift, p[60:], q[60:])
    assert got.shape == (2, 3) and got.dtype == torch.float64
    scale, _ = expanded_form_scale(init, p[:60])
    for r in range(2):
        for b in range(3):
            m = init.select((r, b))
            want = m.log_joint(p[60:], q[60:]).amax(-1).sum()
            # 60 samples, each a 101-term expansion whose terms reach ``scale`` (test_em.expanded_form_scale)
            assert float(got[r, b]) == pytest.approx(float(want), abs=60 * 64 * EPS * scale, rel=0)


def test_check_fit_inputs_and_held_out_likelihoods():
    p, q = _two_types(40, 12)
    bad = q.clone()
    bad[3, 1] = math.nan
    with pytest.raises(ValueError, match="q_val: contains non-finite"):
        _check_fit_inputs(p, q, p, bad)
    with pytest.raises(ValueError, match="counts differ"):
        _check_fit_inputs(p, q, p[:-1], q)
    with pytest.raises(ValueError, match=r"p_train: expected shape \(N, 3\)"):
        _check_fit_inputs(p[:, :2], q, p, q)
    with pytest.raises(ValueError, match="at least one"):
        _check_fit_inputs(p, q, p[:0], q[:0])
    _check_fit_inputs(p, q, p, q)  # valid: no error
    fit = fit_pose_mixture(p[:20], q[:20], p[20:30], q[20:30], 2, 2, 3, generator=torch.Generator().manual_seed(13))
    assert fit.test_log_likelihood is None
    _held_out_log_likelihoods(fit, p[:20], q[:20], p[20:30], q[20:30], p[30:], q[30:])
    for value, (lo, hi) in ((fit.train_log_likelihood, (0, 20)), (fit.val_log_likelihood, (20, 30)),
                            (fit.test_log_likelihood, (30, 40))):  # fmt: skip
        x = torch.cat((p[lo:hi], q[lo:hi]), -1)[:, None]  # (n, 1, 7): the Distribution form, batch ()
        assert value == pytest.approx(float(fit.model.log_prob(x).sum()), abs=64 * EPS * (hi - lo) * (1 + abs(value)))
