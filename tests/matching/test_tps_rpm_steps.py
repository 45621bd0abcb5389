"""The steps of the TPS-RPM annealing, each against an independent reference."""

import math

import pytest
import torch
from test_tps_rpm import _planted

from graspnet_affordance.matching import tps_fit, tps_kernel, tps_warp
from graspnet_affordance.matching.stereo import split_views, stereo_problem
from graspnet_affordance.matching.tps_rpm import (
    AnnealState,
    TPSRPMConfig,
    _near_similarity,
    anneal_problem,
    centre_problem,
    couple_views,
    coupling_strength,
    match_problem,
    match_result,
    soft_assign,
    temperature,
    tps_update,
)

EPS64 = torch.finfo(torch.float64).eps


def _problem(dtype=torch.float64, B=3, seed=5):
    """Planted problems with padding, orientations, strengths and a placement, all terms of the kernel on."""
    model, scene, _, _ = _planted(B=B, seed=seed)
    g = torch.Generator().manual_seed(seed)
    K, N = model.shape[1], scene.shape[1]
    mm = torch.ones(B, K, dtype=torch.bool)
    mm[1, 26:] = False
    sm = torch.ones(B, N, dtype=torch.bool)
    sm[2, 38:] = False
    ori_m = torch.rand(B, K, generator=g, dtype=torch.float64) * math.pi
    ori_s = torch.rand(B, N, generator=g, dtype=torch.float64) * math.pi
    strength = torch.rand(B, N, generator=g, dtype=torch.float64) + 0.1
    init = (model.mean(1) + 0.05 * torch.randn(B, 2, generator=g, dtype=torch.float64),
            1 + 0.1 * torch.rand(B, generator=g, dtype=torch.float64))
    cast = lambda x: x.to(dtype)  # noqa: E731
    return match_problem(cast(model), cast(scene), mm, sm, (cast(init[0]), cast(init[1])),
                         model_orientation=cast(ori_m), scene_orientation=cast(ori_s), scene_strength=cast(strength))


def _state(frame, seed=6):
    """A state away from the identity: moved points and a rotated, sheared linear part."""
    g = torch.Generator().manual_seed(seed)
    B, K, _ = frame.model.shape
    dt = frame.model.dtype
    lin = torch.tensor([[0.9, 0.3], [-0.2, 1.1]], dtype=torch.float64).to(dt)
    affine = torch.cat([torch.zeros(B, 1, 2, dtype=dt), lin.expand(B, 2, 2)], 1)
    warped = (frame.model @ lin + 0.02 * torch.randn(B, K, 2, generator=g, dtype=torch.float64).to(dt))
    warped = warped * frame.model_weight.unsqueeze(-1)
    return frame.initial_state()._replace(warped=warped, affine=affine)


def _reference_log_kernel(problem, cfg, t, state):
    """Eq. 2.1 with the orientation and strength costs, entry by entry in float64 (B, K, N), and the outlier
    entries' log (B,): ``-(|s_i - f(v_a)|^2 + w_o r0² sin^2(angle) + w_s r0² / strength_i) / 2Γ - log Γ``."""
    d = lambda x: x.double()  # noqa: E731
    m = problem.model_mask.double()
    ctrl = d(problem.control)
    centre = (ctrl * m[..., None]).sum(1, keepdim=True) / m.sum(1)[:, None, None]
    r0_sq = (((ctrl - centre) ** 2).sum(-1) * m).sum(-1) / m.sum(-1)
    gamma = t * r0_sq
    scene = d(problem.scene) - centre
    dist = ((scene[:, None, :, :] - d(state.warped)[:, :, None, :]) ** 2).sum(-1)
    # the model edgel's direction after the linear part, against the scene edgel's
    ang_m = d(problem.model_orientation)
    dir_m = torch.stack([ang_m.cos(), ang_m.sin()], -1) @ d(state.affine)[:, 1:]
    ang_m = torch.atan2(dir_m[..., 1], dir_m[..., 0])
    sin2 = torch.sin(ang_m[:, :, None] - d(problem.scene_orientation)[:, None, :]) ** 2
    cost = dist + cfg.orientation_weight * r0_sq[:, None, None] * sin2 \
        + cfg.strength_weight * r0_sq[:, None, None] / d(problem.scene_strength)[:, None, :]
    log_out = -torch.log(cfg.outlier_temperature * r0_sq) - 1
    return -cost / (2 * gamma[:, None, None]) - gamma.log()[:, None, None], log_out


def _reference_sinkhorn(log_k, log_out, rows, cols, sweeps=2000):
    """Log-space Sinkhorn on the real rows and columns, outlier row and column unscaled: potentials with
    ``sum_i exp(log k_ai + f_a + g_i) + exp(log_out + f_a) = 1`` for every real row and likewise every column."""
    lk = log_k[rows][:, cols]
    f = torch.zeros(lk.shape[0], dtype=torch.float64)
    g = torch.zeros(lk.shape[1], dtype=torch.float64)
    out = torch.as_tensor(log_out, dtype=torch.float64)
    for _ in range(sweeps):
        f = -torch.logsumexp(torch.cat([lk + g[None, :], (out + 0 * f)[:, None]], 1), 1)
        g = -torch.logsumexp(torch.cat([lk + f[:, None], (out + 0 * g)[None, :]], 0), 0)
    return torch.exp(lk + f[:, None] + g[None, :]), torch.exp(out + f), torch.exp(out + g)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_soft_assign_is_the_balanced_kernel_of_eq_2_1_with_outliers(dtype):
    cfg = TPSRPMConfig(orientation_weight=0.5, strength_weight=0.02)
    problem = _problem(dtype)
    frame = centre_problem(problem, cfg)
    state = _state(frame)
    t = 0.2
    temp = temperature(frame, cfg, t)
    log_k, log_out = _reference_log_kernel(problem, cfg, t, state)
    # Warm started as in the annealing: 60 calls of 4 sweeps, each absorbing its sweeps into (f, g). Sinkhorn
    # on these problems converges to round-off in ~200 sweeps (measured); 240 leaves nothing of the start.
    for _ in range(60):
        assign = soft_assign(frame, temp, state, 4)
        state = state._replace(f=assign.f, g=assign.g)
    m = assign.assignment.double()
    eps = torch.finfo(dtype).eps
    for b in range(len(m)):
        rows, cols = problem.model_mask[b], problem.scene_mask[b]
        ref, ref_out_col, ref_out_row = _reference_sinkhorn(log_k[b], log_out[b], rows, cols)
        # The kernel's exponent is formed as a dot product of features: its round-off is a few eps of the
        # products summed (16 of it allowed), at most |log k| + (|f(v)| + |s|)^2 / 2Γ + |f| + |g| (~50 here; the float64
        # reference is exact to a few eps of that); an entry's relative error is that, and a balanced
        # matrix's entries are at most 1.
        w, s = state.warped[b].double().norm(dim=-1).max(), frame.scene[b].double().norm(dim=-1).max()
        size = float(log_k[b][rows][:, cols].abs().max() + (w + s) ** 2 * temp.inv2g[b]
                     + state.f[b].abs().max() + state.g[b].abs().max())
        tol = 16 * eps * size
        torch.testing.assert_close(m[b][rows][:, cols], ref, rtol=0, atol=tol)
        assert not m[b][~rows].any() and not m[b][:, ~cols].any()  # padding takes no mass
        # rows and columns of the whole matrix (outlier column and row included) sum to one: the column
        # sums exactly after the last sweep, the row sums once converged; sums of at most N + 1 entries
        out_col = (assign.row_scale * assign.outlier)[b].double()  # each row's outlier-column entry
        out_row = torch.exp(frame.log_outlier[b] + assign.g[b]).double()  # each column's outlier-row entry
        n_sum = 64 * eps * (problem.scene.shape[1] + 1)
        torch.testing.assert_close(m[b][rows].sum(-1) + out_col[rows], torch.ones_like(out_col[rows]), rtol=0,
                                   atol=tol + n_sum)
        torch.testing.assert_close(m[b][:, cols].sum(0) + out_row[cols], torch.ones_like(out_row[cols]), rtol=0,
                                   atol=tol + n_sum)
        torch.testing.assert_close(out_col[rows], ref_out_col, rtol=0, atol=tol)
        torch.testing.assert_close(out_row[cols], ref_out_row, rtol=0, atol=tol)


def test_soft_assign_in_place_buffer_is_the_same_kernel():
    cfg = TPSRPMConfig(orientation_weight=0.5, strength_weight=0.02)
    problem = _problem()
    frame = centre_problem(problem, cfg)
    state, temp = _state(frame), temperature(frame, cfg, 0.2)
    fresh = soft_assign(frame, temp, state, 2)
    buffer = torch.empty_like(fresh.kernel)
    inplace = soft_assign(frame, temp, state, 2, buffer)
    assert inplace.kernel.data_ptr() == buffer.data_ptr()
    for a, b in zip(fresh, inplace, strict=True):  # the same operations, only where they write differs
        assert torch.equal(a, b)


def test_weighted_means_and_the_tps_update_are_tps_fit_on_means_by_hand():
    cfg = TPSRPMConfig(lambda1=1.5, lambda2=0.05, orientation_weight=0.5, strength_weight=0.02)
    problem = _problem()
    frame = centre_problem(problem, cfg)
    state = _state(frame)
    t = 0.1
    temp = temperature(frame, cfg, t)
    assign = soft_assign(frame, temp, state, 3)
    m = assign.assignment
    # u_a = sum_i m_ai s_i / sum_i m_ai, with the step's 1e-6 weight on the current position (an empty row)
    by_hand = (m @ frame.scene + 1e-6 * state.warped) / (m.sum(-1, keepdim=True) + 1e-6)
    # sums of N products of entries <= 1 with |s| <= ~2, in another order: N eps of them
    torch.testing.assert_close(assign.target, by_hand, rtol=0, atol=64 * EPS64 * m.shape[-1] * 2)
    # the temperature's terms, from the placed model by hand
    real = problem.model_mask.double()
    ctrl = problem.control
    centre = (ctrl * real[..., None]).sum(1, keepdim=True) / real.sum(1)[:, None, None]
    r0_sq = (((ctrl - centre) ** 2).sum(-1) * real).sum(-1) / real.sum(-1)
    lam1, lam2 = cfg.lambda1 * real.sum(-1) * t * r0_sq, cfg.lambda2 * real.sum(-1) * t * r0_sq
    torch.testing.assert_close(temp.gamma, t * r0_sq, rtol=16 * EPS64, atol=0)
    torch.testing.assert_close(temp.lambda1, lam1, rtol=16 * EPS64, atol=0)
    torch.testing.assert_close(temp.lambda2, lam2, rtol=16 * EPS64, atol=0)
    affine, warp, kernel_warp = tps_update(frame, by_hand, temp, cfg)
    ref_affine, ref_warp = tps_fit(frame.model, by_hand, lam1, lam2, problem.model_mask)
    # one regularised solve from a separate eigendecomposition: round-off of ~K operations on entries ~1
    tol = 1e3 * EPS64
    torch.testing.assert_close(affine, ref_affine, rtol=0, atol=tol)
    torch.testing.assert_close(warp, ref_warp, rtol=0, atol=tol)
    phi = tps_kernel(frame.model, frame.model) * (real[:, :, None] * real[:, None, :])
    torch.testing.assert_close(kernel_warp * real[..., None], phi @ warp, rtol=0, atol=tol)
    # and the warped points: [1 v] d + Phi w on the real points
    torch.testing.assert_close(frame.warp_model(affine, kernel_warp),
                               tps_warp(frame.model, frame.model, affine, warp) * real[..., None], rtol=0, atol=tol)


def test_tps_update_limits_the_anisotropy_of_the_fit():
    cfg = TPSRPMConfig(max_anisotropy=1.5)
    problem = _problem()
    frame = centre_problem(problem, cfg)
    temp = temperature(frame, cfg, 0.05)
    target = frame.model @ torch.tensor([[3.0, 0.0], [0.0, 0.5]], dtype=torch.float64)  # a strong squeeze
    affine, warp, _ = tps_update(frame, target, temp, cfg)
    ref_affine, ref_warp = tps_fit(frame.model, target, temp.lambda1, temp.lambda2, problem.model_mask)
    s = torch.linalg.svdvals(ref_affine[:, 1:])
    assert (s[:, 0] / s[:, 1] > 4).all()  # the unconstrained fit is far outside the limit
    tol = 1e3 * EPS64 * 3
    torch.testing.assert_close(affine[:, 1:], _near_similarity(ref_affine[:, 1:], 1.5), rtol=0, atol=tol)
    torch.testing.assert_close(affine[:, :1], ref_affine[:, :1], rtol=0, atol=tol)  # translation and warp
    torch.testing.assert_close(warp, ref_warp, rtol=0, atol=tol)  # are left alone


def test_tps_update_with_an_affine_only_deformation_model_is_least_squares():
    # The subspace holds the affine parameters only (warp fixed at 0), at full strength: the update must be
    # the least-squares affine map of the model onto the targets, whatever the unconstrained fit was.
    problem = _problem()
    B, K, _ = problem.control.shape
    P = 6 + 2 * K
    g = torch.Generator().manual_seed(2)
    problem = problem._replace(deformation=(torch.zeros(P, dtype=torch.float64), torch.eye(P, 6, dtype=torch.float64)))
    cfg = TPSRPMConfig()
    frame = centre_problem(problem, cfg)
    temp = temperature(frame, cfg, 0.05)
    target = frame.model * 1.3 + 0.1 * torch.randn(B, K, 2, generator=g, dtype=torch.float64)
    target = target * frame.model_weight[..., None]
    affine, warp, kernel_warp = tps_update(frame, target, temp, cfg)
    X = torch.cat([torch.ones(B, K, 1, dtype=torch.float64), frame.model], -1) * frame.model_weight[..., None]
    ref = torch.linalg.lstsq(X, target).solution  # (B, 3, 2)
    # normal equations (with a 1e-9 ridge) against QR least squares, on well-conditioned X (|X| ~ 1):
    # round-off and the ridge, both far below 1e-9 relative
    torch.testing.assert_close(affine, ref, rtol=0, atol=1e-8)
    assert warp.abs().max() <= 64 * EPS64 * float(affine.abs().max())
    assert kernel_warp.abs().max() <= 64 * EPS64 * float(affine.abs().max())


def test_tps_update_with_an_empty_deformation_basis_is_the_mean():
    # A subspace of one point: whatever the targets, the update is that TPS (the refit in between moved the
    # affine part off it; the last projection puts it back).
    problem = _problem()
    B, K, _ = problem.control.shape
    P = 6 + 2 * K
    mean = torch.zeros(P, dtype=torch.float64)
    mean[:6] = torch.tensor([0.1, -0.2, 0.9, 0.2, -0.2, 0.9], dtype=torch.float64)
    problem = problem._replace(deformation=(mean, torch.zeros(P, 0, dtype=torch.float64)))
    cfg = TPSRPMConfig()
    frame = centre_problem(problem, cfg)
    target = frame.model * 1.3 * frame.model_weight[..., None]
    affine, warp, kernel_warp = tps_update(frame, target, temperature(frame, cfg, 0.1), cfg)
    torch.testing.assert_close(affine, mean[:6].reshape(3, 2).expand(B, 3, 2), rtol=0, atol=16 * EPS64)
    assert not warp.any() and not kernel_warp.any()


def test_tps_update_with_a_free_affine_part_projects_the_warp_and_refits_the_affine():
    # A subspace of every affine direction plus two warp directions, at full strength: the update's warp is
    # the unconstrained fit's warp projected onto those two directions, and its affine part the least-squares
    # affine map of the model onto the targets less that warp's displacement Phi w (the refit).
    problem = _problem()
    B, K, _ = problem.control.shape
    P = 6 + 2 * K
    g = torch.Generator().manual_seed(3)
    warp_dirs = torch.randn(2 * K, 2, generator=g, dtype=torch.float64)
    basis = torch.zeros(P, 8, dtype=torch.float64)
    basis[:6, :6] = torch.eye(6, dtype=torch.float64)
    basis[6:, 6:] = warp_dirs
    mean = torch.zeros(P, dtype=torch.float64)
    mean[[2, 5]] = 1.0
    problem = problem._replace(deformation=(mean, basis))
    cfg = TPSRPMConfig()
    frame = centre_problem(problem, cfg)
    temp = temperature(frame, cfg, 0.1)
    real = frame.model_weight[..., None]
    target = (frame.model * 1.2 + 0.05 * torch.randn(B, K, 2, generator=g, dtype=torch.float64)) * real
    affine, warp, kernel_warp = tps_update(frame, target, temp, cfg)
    _, free_warp = tps_fit(frame.model, target, temp.lambda1, temp.lambda2, problem.model_mask)
    coef = torch.linalg.lstsq(warp_dirs.expand(B, 2 * K, 2), free_warp.reshape(B, 2 * K, 1)).solution
    ref_warp = (warp_dirs @ coef).reshape(B, K, 2)
    phi = tps_kernel(frame.model, frame.model) * (real * real.transpose(1, 2))
    X = torch.cat([torch.ones(B, K, 1, dtype=torch.float64), frame.model], -1) * real
    ref_affine = torch.linalg.lstsq(X, (target - phi @ ref_warp) * real).solution
    # Projections and solves on well-conditioned matrices (|X|, |Phi| ~ 1, warps ~1e-2): round-off far below
    # 1e-9 relative, as is the refit's 1e-9 ridge; a missing refit or projection is off by ~1e-3.
    scale = float(affine.abs().max())
    torch.testing.assert_close(warp, ref_warp, rtol=0, atol=1e-9 * scale)
    torch.testing.assert_close(affine, ref_affine, rtol=0, atol=1e-8 * scale)
    torch.testing.assert_close(kernel_warp * real, phi @ warp, rtol=0, atol=1e3 * EPS64 * scale)


def test_couple_views_moves_each_pair_toward_its_mean():
    problem = _problem(B=4)
    cfg = TPSRPMConfig(stereo_coupling=0.4, t_init=2.0)
    frame = centre_problem(problem, cfg)
    g = torch.Generator().manual_seed(4)
    affine = torch.randn(4, 3, 2, generator=g, dtype=torch.float64)
    warp = torch.randn(4, 30, 2, generator=g, dtype=torch.float64) * frame.model_weight[..., None]
    assert coupling_strength(cfg, 2.0) == 0.4 and coupling_strength(cfg, 0.5) == pytest.approx(0.1, rel=4 * EPS64)
    for rho in (0.0, 0.1, 0.5):
        a2, w2, kw2 = couple_views(frame, affine, warp, rho)
        for x, y in ((a2[:, 1:], affine[:, 1:]), (w2, warp)):
            # the pair's sum is kept and its difference shrinks by 1 - 2 rho: a few roundings of entries ~3
            tol = 16 * EPS64 * 3
            torch.testing.assert_close(x[:2] + x[2:], y[:2] + y[2:], rtol=0, atol=tol)
            torch.testing.assert_close(x[:2] - x[2:], (1 - 2 * rho) * (y[:2] - y[2:]), rtol=0, atol=tol)
        assert torch.equal(a2[:, :1], affine[:, :1])  # the translation (disparity) stays free
        phi = tps_kernel(frame.model, frame.model) * (frame.model_weight[:, :, None] * frame.model_weight[:, None, :])
        torch.testing.assert_close(kw2 * frame.model_weight[..., None], phi @ w2, rtol=0, atol=1e3 * EPS64 * 3)


def test_stereo_problem_stacks_the_placed_views_and_split_views_undoes_it():
    model, scene, _, _ = _planted(B=2)
    right = scene[:, :38] + torch.tensor([0.3, 0.0], dtype=scene.dtype)
    init_l = (torch.tensor([[1.0, 2.0], [0.0, -1.0]], dtype=torch.float64),
              torch.tensor([2.0, 0.5], dtype=torch.float64))
    init_r = (init_l[0] + 0.3, init_l[1] * 1.1)
    P = 6 + 2 * 30
    mean, basis = torch.zeros(2, P, dtype=torch.float64), torch.ones(2, P, 3, dtype=torch.float64)
    problem = stereo_problem(model, scene, right, init_l, init_r, deformation=(mean, basis))
    c = model.mean(1, keepdim=True)
    for half, (centre, scale) in ((slice(0, 2), init_l), (slice(2, 4), init_r)):
        placed = centre[:, None] + scale[:, None, None] * (model - c)
        torch.testing.assert_close(problem.control[half], placed, rtol=0, atol=16 * EPS64 * 4)
    assert problem.scene.shape == (4, 45, 2) and torch.equal(problem.scene[2:, :38], right)
    assert problem.scene_mask[:2].all() and problem.scene_mask[2:, :38].all() and not problem.scene_mask[2:, 38:].any()
    assert problem.deformation[0].shape == (4, P) and problem.deformation[1].shape == (4, P, 3)
    res = anneal_problem(problem, TPSRPMConfig(t_final=0.1, anneal_rate=0.7), stereo=True)
    left, rgt = split_views(res, 2, 45, 38)
    assert left.assignment.shape == (2, 30, 45) and rgt.assignment.shape == (2, 30, 38)
    assert rgt.state.g.shape == (2, 38) and torch.equal(rgt.warped, res.warped[2:])


def test_match_result_is_the_same_tps_in_the_scenes_frame():
    cfg = TPSRPMConfig(orientation_weight=0.5, strength_weight=0.02)
    problem = _problem()
    frame = centre_problem(problem, cfg)
    state = _state(frame)
    temp = temperature(frame, cfg, 0.1)
    assign = soft_assign(frame, temp, state, 3)
    affine, warp, kernel_warp = tps_update(frame, assign.target, temp, cfg)
    state = AnnealState(assign.f, assign.g, frame.warp_model(affine, kernel_warp), affine, warp)
    res = match_result(problem, frame, assign, kernel_warp, state, cfg)
    real = frame.model_weight[..., None]
    # TPS is translation-covariant: the returned map applied to the placed model in the scene's frame
    size = float(problem.control.abs().max()) + 2
    torch.testing.assert_close(res.warped, tps_warp(problem.control, problem.control, res.affine, res.warp) * real,
                               rtol=0, atol=1e3 * EPS64 * size)
    torch.testing.assert_close(res.target, (assign.target + frame.centre) * real, rtol=0, atol=0)
    # the outlier column's mass u_a exp(log_out + f_a) is exp(log_out + f'_a) for the absorbed f' = f + log u
    # (relative round-off of an exp of arguments up to |log_out + f'|)
    mask = problem.model_mask
    expect = torch.exp(frame.log_outlier[:, None] + res.state.f)
    arg = float((frame.log_outlier[:, None] + res.state.f).abs().max())
    torch.testing.assert_close(res.outlier[mask], expect[mask], rtol=64 * EPS64 * (1 + arg), atol=0)
    assert not res.outlier[~mask].any()
    assert res.state is state and torch.equal(res.parameters[:, :6], affine.flatten(1))
