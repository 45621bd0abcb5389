"""TPS-RPM on planted problems: known correspondences, known warps, outliers."""

import math
from dataclasses import asdict, replace

import pytest
import torch

from graspnet_affordance.matching import (
    BACK_MATCH,
    SEEDED,
    TPSRPM,
    TPSRPMConfig,
    matching_score,
    tps_fit,
    tps_rpm,
    tps_warp,
)

EPS64 = torch.finfo(torch.float64).eps

# A fast schedule (rate 0.85 instead of 0.93) for small planted problems; it needs Chui's
# full warp regularisation (lambda1 = K T), not the default's half, to stay out of local minima.
FAST = dict(t_final=0.005, anneal_rate=0.85, lambda1=2.0)


def _shape(K, g, dtype=torch.float64):
    # A closed wobbly curve: distinct, non-collinear points like an edgel model.
    a = torch.linspace(0, 2 * math.pi, K + 1, dtype=torch.float64)[:-1]
    r = 1 + 0.3 * torch.sin(3 * a) + 0.05 * torch.rand(K, generator=g, dtype=torch.float64)
    return torch.stack([r * torch.cos(a), 0.7 * r * torch.sin(a)], -1).to(dtype)


def _planted(B=4, K=30, n_out=15, dtype=torch.float64, seed=0):
    """Model, scene = smooth TPS warp of the model (shuffled) + uniform outliers, and truth."""
    g = torch.Generator().manual_seed(seed)
    model = torch.stack([_shape(K, g) for _ in range(B)])
    ctrl = torch.rand(B, 6, 2, generator=g, dtype=torch.float64) * 2 - 1
    disp = ctrl + 0.04 * torch.randn(B, 6, 2, generator=g, dtype=torch.float64)
    d, w = tps_fit(ctrl, disp, 0.0)
    truth = tps_warp(model, ctrl, d, w)
    perm = torch.stack([torch.randperm(K, generator=g) for _ in range(B)])
    outliers = torch.rand(B, n_out, 2, generator=g, dtype=torch.float64) * 3 - 1.5
    scene = torch.cat([torch.gather(truth, 1, perm[..., None].expand(B, K, 2)), outliers], 1)
    return model.to(dtype), scene.to(dtype), truth.to(dtype), perm


def _spread(run, scene, draws=3, ulps=4, seed=11):
    """The precision TPS-RPM has on a problem: ``run(scene)``, and the largest change of its warped points,
    assignment and score when the scene is scaled by 1 + ``ulps`` eps u, u uniform in [-1, 1] (``draws`` draws).

    Another batch (one problem of it, a padded one), another code path or another device rounds
    differently at the ulp level in every iteration (LAPACK and BLAS round with the batch's sizes and
    alignment, vectorised kernels treat array tails with other code), and the annealing amplifies that
    as it amplifies the perturbation, which also enters every iteration: both effects are of one order.
    Comparisons use 30 times the spread, plus a floor of 64 eps of the compared values' size for a
    problem that amplifies nothing; a wrong correspondence or state leaking between problems moves
    points by 1e-2 or more.
    """
    base = run(scene)
    gen = torch.Generator().manual_seed(seed)
    spread = dict.fromkeys(("warped", "assignment", "score"), 0.0)
    for _ in range(draws):
        u = (torch.rand(scene.shape, generator=gen, dtype=torch.float64) * 2 - 1).to(scene.device, scene.dtype)
        pert = run(scene * (1 + ulps * torch.finfo(scene.dtype).eps * u))
        for name in spread:
            spread[name] = max(spread[name], float((getattr(pert, name) - getattr(base, name)).abs().max()))
    return base, spread


def _tol(spread, value):
    return 30 * spread + 64 * torch.finfo(value.dtype).eps * float(value.abs().max())


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_recovers_planted_warp_and_correspondence(dtype):
    model, scene, truth, perm = _planted(dtype=dtype)
    res = TPSRPM(**FAST)(model, scene)
    err = (res.warped - truth).norm(dim=-1).mean(-1)
    assert (err < 0.03).all(), err
    # model point a sits at scene index inv_perm[a]
    inv = torch.argsort(perm, dim=-1)
    assert (res.assignment.argmax(-1) == inv).double().mean() > 0.95
    for x in res[:9]:
        assert torch.isfinite(x).all()
    assert res.assignment.shape == (4, 30, 45) and res.score.shape == (4,)


def test_batch_equals_one_problem_at_a_time_and_padding_is_inert():
    model, scene, _, _ = _planted(B=3)
    res, spread = _spread(lambda sc: tps_rpm(model, sc, **FAST), scene)
    tol_w, tol_a = _tol(spread["warped"], res.warped), _tol(spread["assignment"], res.assignment)
    for b in range(3):
        one = tps_rpm(model[b : b + 1], scene[b : b + 1], **FAST)
        torch.testing.assert_close(one.warped[0], res.warped[b], rtol=0, atol=tol_w)
    # pad the model with 4 and the scene with 7 junk points
    mp = torch.cat([model, torch.randn(3, 4, 2, dtype=model.dtype)], 1)
    sp = torch.cat([scene, torch.randn(3, 7, 2, dtype=model.dtype)], 1)
    mm = torch.arange(34) < 30
    sm = torch.arange(52) < 45
    pad = tps_rpm(mp, sp, mm.expand(3, 34), sm.expand(3, 52), **FAST)
    torch.testing.assert_close(pad.warped[:, :30], res.warped, rtol=0, atol=tol_w)
    torch.testing.assert_close(pad.assignment[:, :30, :45], res.assignment, rtol=0, atol=tol_a)
    assert pad.assignment[:, 30:].abs().max() == 0 and pad.assignment[:, :, 45:].abs().max() == 0


def test_initial_similarity_places_the_model():
    model, scene, truth, _ = _planted(B=2)
    # shrink and move the model: the hypothesis (true centre, true scale) undoes it
    small = 0.25 * model + torch.tensor([5.0, -3.0], dtype=model.dtype)
    centre = model.mean(1)
    res = tps_rpm(small, scene, init=(centre, torch.full((2,), 4.0, dtype=model.dtype)), **FAST)
    assert ((res.warped - truth).norm(dim=-1).mean(-1) < 0.03).all()
    # the placement undone: round-off of the placed points (|small| ~ 6, scaled by 4)
    torch.testing.assert_close(res.control, model, rtol=0, atol=64 * EPS64 * 4 * float(small.abs().max()))


def test_outliers_go_to_the_outlier_row():
    model, scene, _, _ = _planted(B=2, n_out=30)
    res = tps_rpm(model, scene, **FAST)
    col_mass = res.assignment.sum(1)  # (B, N)
    assert col_mass[:, :30].mean() > 0.8 and col_mass[:, 30:].mean() < 0.2


def test_deformation_model_with_empty_basis_forces_the_mean():
    # Subspace = a single point: the TPS must end as that similarity, exactly.
    model, scene, _, _ = _planted(B=2)
    K = model.shape[1]
    lin = torch.tensor([[0.9, 0.2], [-0.2, 0.9]], dtype=model.dtype)
    shift = torch.tensor([0.1, -0.2], dtype=model.dtype)
    mean = torch.cat([shift, lin.flatten(), torch.zeros(2 * K, dtype=model.dtype)])
    res = tps_rpm(model, scene, deformation=(mean, torch.zeros(6 + 2 * K, 0, dtype=model.dtype)), **FAST)
    c = model.mean(1, keepdim=True)
    expect = c + (model - c) @ lin + torch.tensor([0.1, -0.2], dtype=model.dtype)
    torch.testing.assert_close(res.warped, expect, rtol=0, atol=64 * EPS64 * float(model.abs().max()))


def test_affine_only_deformation_model_recovers_a_moved_rigid_shape():
    # Warp fixed at zero, affine free, a model placed near a moved copy of itself in pixel units with a
    # cold schedule (a detection from a Hough seed): the match must land on the copy. The affine part is
    # refit to the targets once the warp is constrained; without that the match drifted 150 px away.
    g = torch.Generator().manual_seed(0)
    model = torch.rand(1, 40, 2, generator=g, dtype=torch.float64) - 0.5
    scene = 100 * model + torch.tensor([154.0, 117.0], dtype=torch.float64)
    init = (torch.tensor([[150.0, 120.0]], dtype=torch.float64) + 100 * model.mean(1),
            torch.tensor([100.0], dtype=torch.float64))
    P = 6 + 2 * model.shape[1]
    affine_only = (torch.zeros(P, dtype=torch.float64), torch.eye(P, 6, dtype=torch.float64))
    res = tps_rpm(model, scene, None, None, init, deformation=affine_only, t_init=0.05, t_final=0.002,
                  anneal_rate=0.85)
    assert float((res.warped - scene).norm(dim=-1).max()) < 0.5
    # the warp is held at zero: round-off of the projection, relative to the parameters (~100 px)
    torch.testing.assert_close(res.warp, torch.zeros_like(res.warp), rtol=0,
                               atol=64 * EPS64 * float(res.parameters.abs().max()))
    # a match quality, not round-off: the soft assignment at the final temperature leaves ~4e-4 here; the
    # drifted match of the bug above had a linear part far from the identity
    torch.testing.assert_close(res.affine[0, 1:], torch.eye(2, dtype=torch.float64), atol=5e-3, rtol=0)


def test_orientation_and_strength_terms_reject_distractors():
    # Each true scene edgel gets a distractor at the same small offset; distractors
    # have the wrong orientation and weak strength.
    g = torch.Generator().manual_seed(3)
    model = _shape(30, g)[None]
    theta = torch.rand(1, 30, generator=g, dtype=torch.float64) * math.pi
    distract = model + 0.02
    scene = torch.cat([model, distract], 1)
    s_theta = torch.cat([theta, theta + math.pi / 2], 1)
    strength = torch.cat([torch.ones(1, 30), torch.full((1, 30), 0.05)], 1).double()
    base = tps_rpm(model, scene, **FAST)
    orient = tps_rpm(model, scene, model_orientation=theta, scene_orientation=s_theta, orientation_weight=0.5, **FAST)
    strong = tps_rpm(model, scene, scene_strength=strength, strength_weight=0.01, **FAST)
    true_mass = lambda r: torch.diagonal(r.assignment[0, :, :30]).mean()  # noqa: E731
    assert true_mass(orient) > true_mass(base) + 0.2
    assert true_mass(strong) > true_mass(base) + 0.2


def test_score_terms_match_a_direct_computation():
    model, scene, _, _ = _planted(B=2)
    res = tps_rpm(model, scene, **FAST)
    N = scene.shape[1]
    score_tol = []
    for b in range(2):
        m = res.assignment[b]
        good = m.max(-1).values > 1 / N
        wp = res.warped[b]
        r2 = (wp - wp.mean(0)).square().sum(-1).mean()
        dist = ((wp - res.target[b]).square().sum(-1) * good).sum() / r2
        A = res.affine[b, 1:]
        aff = ((torch.eye(2, dtype=A.dtype) - A / A.det().abs().sqrt()) ** 2).sum()
        c = res.control[b]
        rr = torch.cdist(c, c)
        phi = torch.where(rr > 0, rr**2 * torch.log(torch.where(rr > 0, rr, 1)), 0)
        w = res.warp[b]
        bend = torch.trace(w.T @ phi @ w) / r2
        # The same formulas in other orders (the package forms Phi w from its modes). Round-off bounds:
        # the distance is a sum of 30 non-negative terms (rounding at most ~40 eps of it in either order);
        # the affine term squares differences of O(1) entries; the kernel is indefinite, so the bending
        # energy is what is left of terms summing to E = sum |w| |Phi| |w| / r2, and Phi w carries the
        # round-off of the TPS solve, a few eps of |Phi| |w|.
        E = float((w.abs().T @ phi.abs() @ w.abs()).trace() / r2)
        tols = {"distance": 128 * EPS64 * float(dist), "affine": 64 * EPS64 * (1 + float(A.abs().max())) ** 2,
                "bending": 64 * EPS64 * E}
        assert res.terms["matched"][b] == good.sum()
        for name, value in (("distance", dist), ("affine", aff), ("bending", bend)):
            torch.testing.assert_close(res.terms[name][b], value, rtol=0, atol=tols[name])
        score_tol.append(sum(tols.values()) + 64 * EPS64)
        torch.testing.assert_close(res.score[b], good.sum() / 30 - dist - aff - bend, rtol=0, atol=score_tol[-1])
    s2, _ = matching_score(res.assignment, res.warped, res.target, res.affine, res.warp, res.control)
    assert ((s2 - res.score).abs() <= torch.tensor(score_tol, dtype=s2.dtype)).all()


def test_gradcheck_to_model_points():
    g = torch.Generator().manual_seed(1)
    model = _shape(6, g)[None].clone().requires_grad_(True)
    scene = (_shape(6, g)[None] * 1.1 + 0.05).detach()
    cfg = dict(t_init=1.0, t_final=0.5, anneal_rate=0.8, iters_per_temperature=2)
    fn = lambda m: tps_rpm(m, scene, **cfg).warped  # noqa: E731
    # Central differences with h = 1e-6 are accurate to ~h^2 |f'''| + |round-off of f| / h (~1e-9 here, the
    # few iterations amplifying nothing): atol 1e-5 is far above that, far below a wrong derivative (O(1)).
    assert torch.autograd.gradcheck(fn, (model,), atol=1e-5)


def test_orientation_features_give_the_squared_cosine():
    from graspnet_affordance.matching.tps_rpm import _unit_pairs

    g = torch.Generator().manual_seed(7)
    a, b = (torch.rand(500, generator=g, dtype=torch.float64) * 2 * math.pi for _ in range(2))
    dot = (_unit_pairs(a) * _unit_pairs(b)).sum(-1)
    # (n_a . n_i)^2, at most 1: a few products of sines and cosines on either side
    torch.testing.assert_close(dot, torch.cos(a - b) ** 2, rtol=0, atol=64 * EPS64)


def test_orientation_term_stays_finite_in_float32_at_low_temperature():
    # The orientation term is a cost c_o sin^2 with c_o ~ 1 / (2 t): at t = 0.002 a kernel entry that it
    # raised above 88 would overflow float32 (edgels at 45 degrees did, with a wrong cross term).
    # Padded model rows meeting masked scene columns have potentials fixed at 0, so nothing offsets it there.
    g = torch.Generator().manual_seed(8)
    model = _shape(12, g)[None].float()
    mm = torch.ones(1, 12, dtype=torch.bool)
    mm[:, 10:] = False
    sm = mm.clone()
    theta = torch.full((1, 12), math.pi / 4)
    kw = dict(orientation_weight=1.0, t_init=0.05, t_final=0.002, anneal_rate=0.85)
    res, spread = _spread(lambda sc: tps_rpm(model, sc, mm, sm, model_orientation=theta, scene_orientation=theta,
                                             **kw), model * 1.05)  # fmt: skip
    assert torch.isfinite(res.score).all() and torch.isfinite(res.warped).all()
    # The same match in float64, at float32's precision on this problem (see _spread).
    ref = tps_rpm(model.double(), model.double() * 1.05, mm, sm, model_orientation=theta.double(),
                  scene_orientation=theta.double(), **kw)  # fmt: skip
    torch.testing.assert_close(res.warped.double(), ref.warped, rtol=0, atol=_tol(spread["warped"], res.warped))
    # And a match quality: the soft assignment at the final temperature leaves ~1e-5 (in float64 too); a
    # match that an overflow broke puts points on neighbours or keeps them, ~0.05 to 0.5 away.
    torch.testing.assert_close(res.warped[:, :10], model[:, :10] * 1.05, atol=0.02, rtol=0.0)


def test_near_similarity_bounds_anisotropy_and_removes_reflections():
    from graspnet_affordance.matching.tps_rpm import _near_similarity

    g = torch.Generator().manual_seed(9)
    A = torch.randn(200, 2, 2, generator=g, dtype=torch.float64)
    B = _near_similarity(A, 1.5)
    s = torch.linalg.svdvals(B)
    # the ratio of singular values, each computed to a few eps relative
    assert (torch.linalg.det(B) > 0).all() and (s[:, 0] / s[:, 1] <= 2.25 * (1 + 64 * EPS64)).all()
    # a rotation times a scale is already a similarity: unchanged, to round-off of entries of size 1.7
    th = torch.rand(50, generator=g, dtype=torch.float64) * 6.28
    R = torch.stack([torch.cos(th), -torch.sin(th), torch.sin(th), torch.cos(th)], -1).reshape(50, 2, 2) * 1.7
    torch.testing.assert_close(_near_similarity(R, 1.5), R, rtol=0, atol=64 * EPS64 * 1.7)
    # a collapsed, mirrored map is opened up and turned into a rotation-like map
    C = _near_similarity(torch.tensor([[[1.0, 0.0], [0.0, -0.05]]], dtype=torch.float64), 1.5)
    assert torch.linalg.det(C).item() > 0.2
    with pytest.raises(ValueError, match="max_anisotropy"):
        tps_rpm(_shape(6, g)[None], _shape(6, g)[None], max_anisotropy=0.5)


def test_in_place_kernel_path_equals_the_autograd_path():
    # Without gradients the soft-assign kernel is formed in place in one buffer; with them, out of place.
    g = torch.Generator().manual_seed(4)
    model = _shape(12, g)[None].repeat(3, 1, 1)
    scene = model * 1.2 + 0.03 * torch.randn(3, 12, 2, generator=g, dtype=model.dtype)
    with torch.no_grad():
        plain, spread = _spread(lambda sc: tps_rpm(model, sc, **FAST), scene)
    tracked = tps_rpm(model.clone().requires_grad_(True), scene, **FAST)
    torch.testing.assert_close(tracked.warped.detach(), plain.warped, rtol=0, atol=_tol(spread["warped"], plain.warped))
    torch.testing.assert_close(tracked.assignment.detach(), plain.assignment, rtol=0,
                               atol=_tol(spread["assignment"], plain.assignment))
    assert tracked.warped.requires_grad


def test_annealing_in_stages_equals_one_run_and_continues_on_a_subset():
    # steps + state: the schedule split in two gives the same match, and the second stage run on some of
    # the problems (coarse-to-fine seed pruning) gives those problems' full-run match.
    model, scene, _, _ = _planted(B=4)
    g = torch.Generator().manual_seed(7)
    ori_m = torch.rand(4, 30, generator=g, dtype=torch.float64) * math.pi
    ori_s = torch.rand(4, 45, generator=g, dtype=torch.float64) * math.pi
    init = (torch.randn(4, 2, generator=g, dtype=torch.float64) * 0.1, 1 + 0.1 * torch.rand(4, generator=g,
                                                                                         dtype=torch.float64))
    P = 6 + 2 * 30
    basis = torch.linalg.qr(torch.randn(P, 5, generator=g, dtype=torch.float64)).Q
    mean = torch.zeros(P, dtype=torch.float64)
    mean[[0, 1, 2, 3, 4, 5]] = torch.tensor([0.0, 0.0, 1.0, 0.0, 0.0, 1.0], dtype=torch.float64)
    kw = dict(model_orientation=ori_m, scene_orientation=ori_s, deformation=(mean, basis), orientation_weight=0.5,
              **FAST)
    full = tps_rpm(model, scene, init=init, **kw)
    n = len(TPSRPM(**FAST).config.temperatures)
    first = tps_rpm(model, scene, init=init, steps=slice(0, n // 3), **kw)
    assert not torch.allclose(first.warped, full.warped)
    rest = tps_rpm(model, scene, init=init, steps=slice(n // 3, None), state=first.state, **kw)
    # The same program on the same batch: bitwise equal.
    for a, b in zip(rest[:9], full[:9], strict=True):
        assert torch.equal(a, b)
    idx = torch.tensor([3, 1])
    sub = tps_rpm(model[idx], scene[idx], init=(init[0][idx], init[1][idx]), steps=slice(n // 3, None),
                  state=first.state.select(idx), model_orientation=ori_m[idx], scene_orientation=ori_s[idx],
                  deformation=(mean, basis), orientation_weight=0.5, **FAST)
    # A subset is another batch: LAPACK (eigh, LU) rounds with the batch's memory alignment and the
    # vectorised elementwise kernels with its size, so the two differ at the ulp level from the first step;
    # the cold end of the annealing, with a subspace that does not hold the planted warp, amplifies such
    # differences by ~1e9. Compare at the precision the algorithm itself has: the spread of the full run
    # when its scene is perturbed by 4 ulps (3 draws; a wrong continuation, e.g. state of other problems,
    # moves points by 1e-2 or more).
    gen = torch.Generator().manual_seed(11)
    spread_w = spread_s = 0.0
    for _ in range(3):
        u = torch.rand(scene.shape, generator=gen, dtype=scene.dtype) * 2 - 1
        pert = tps_rpm(model, scene * (1 + 4 * torch.finfo(scene.dtype).eps * u), init=init, **kw)
        spread_w = max(spread_w, float((pert.warped - full.warped).abs().max()))
        spread_s = max(spread_s, float((pert.score - full.score).abs().max()))
    assert 0 < spread_w < 1e-3
    assert float((sub.warped - full.warped[idx]).abs().max()) <= spread_w
    assert float((sub.score - full.score[idx]).abs().max()) <= spread_s
    with pytest.raises(ValueError, match="selects none"):
        tps_rpm(model, scene, steps=slice(n, None), **FAST)
    with pytest.raises(ValueError, match="state.g"):
        tps_rpm(model, scene[:, :40], steps=slice(n // 3, None), state=first.state, **FAST)


def test_deformation_model_is_the_same_whatever_the_padding_in_float32():
    # A subspace with directions of very different magnitude (warp coefficients of a model in pixels are
    # ~1e-5 of its affine ones): padding K (and q) must not change which directions the projection keeps
    # (pinv's default cut-off grows with the padded size: it dropped them at K = 58, kept them at K = 12).
    model, scene, _, _ = _planted(B=2, K=12, n_out=10, dtype=torch.float32)
    g = torch.Generator().manual_seed(3)
    P = 6 + 2 * 12
    basis = torch.zeros(2, P, 8)
    basis[:, :6, :6] = torch.eye(6)
    for b in range(2):  # warp directions that keep the TPS side conditions, [1, v]^T w = 0
        hom = torch.cat([torch.ones(12, 1), model[b]], 1).double()
        null = torch.linalg.qr(hom, mode="complete").Q[:, 3:]
        for j in range(2):
            w = null @ torch.randn(9, 2, generator=g, dtype=torch.float64)
            basis[b, 6:, 6 + j] = 3e-6 * w.flatten().float()
    mean = torch.zeros(P)
    mean[[2, 5]] = 1.0
    # One temperature: enough to see which directions the projection keeps (the cold end of a full run
    # amplifies float32 round-off, padded or not).
    plain = tps_rpm(model, scene, deformation=(mean, basis), steps=slice(0, 1), **FAST)
    K2 = 58
    idx = torch.cat([torch.arange(6), 6 + torch.arange(24)])
    basis2 = torch.zeros(2, 6 + 2 * K2, 11)
    basis2[:, idx, :8] = basis
    mean2 = torch.zeros(6 + 2 * K2)
    mean2[idx] = mean
    mp = torch.cat([model, torch.zeros(2, K2 - 12, 2)], 1)
    padded = tps_rpm(mp, scene, (torch.arange(K2) < 12).expand(2, K2), deformation=(mean2, basis2),
                     steps=slice(0, 1), **FAST)
    # The reference: the same two runs in float64, where padding changes nothing beyond round-off.
    ref, ref_padded = (tps_rpm(m.double(), scene.double(), mk, deformation=(mu.double(), bs.double()),
                               steps=slice(0, 1), **FAST)
                       for m, mk, mu, bs in ((model, None, mean, basis),
                                             (mp, (torch.arange(K2) < 12).expand(2, K2), mean2, basis2)))
    eps64, eps32 = torch.finfo(torch.float64).eps, torch.finfo(torch.float32).eps
    w_ref = ref.warp
    assert w_ref.abs().max() > 1e-9  # the small directions are used
    # Round-off of the solve is relative to the whole parameter vector (the affine part, ~1), not to the warp.
    theta = float(ref.parameters.abs().max())
    torch.testing.assert_close(ref_padded.warp[:, :12], w_ref, rtol=0, atol=1e3 * eps64 * theta)
    # In float32 that round-off, projected onto warp directions ~3e-8 of the affine part's size, is large
    # relative to the warp (0.2-1.6 % on this problem, under every CPU capability tried). Dropped directions
    # would give a zero warp, a relative error of 1: each run, padded or not, must stay well below that.
    for got in (plain.warp, padded.warp[:, :12]):
        rel = (got.double() - w_ref).flatten(1).norm(dim=1) / w_ref.flatten(1).norm(dim=1)
        assert (rel < 0.1).all(), rel
    # The warped points are dominated by the affine part: float32 round-off of a few hundred operations.
    scale = float(ref.warped.abs().max())
    for got in (plain.warped, padded.warped[:, :12]):
        torch.testing.assert_close(got.double(), ref.warped, rtol=0, atol=1e3 * eps32 * scale)


def test_degenerate_inputs_raise_or_are_defined():
    g = torch.Generator().manual_seed(2)
    model = _shape(10, g)[None]
    scene = model + 0.01
    with pytest.raises(ValueError, match="at least 3"):
        tps_rpm(model[:, :2], scene, **FAST)
    line = torch.stack([torch.linspace(0, 1, 8)] * 2, -1)[None].double()
    with pytest.raises(ValueError, match="collinear"):
        tps_rpm(line, scene, **FAST)
    with pytest.raises(ValueError, match="expected"):
        tps_rpm(model[0], scene, **FAST)
    # fully masked and empty scenes: identity match, nothing matched, no NaN
    # (the identity is refit in each of the schedule's iterations, each adding a few eps of round-off)
    iterations = len(TPSRPM(**FAST).config.temperatures) * TPSRPM(**FAST).config.iters_per_temperature
    for sc, sm in ((scene, torch.zeros(1, 10, dtype=torch.bool)), (scene[:, :0], None)):
        res = tps_rpm(model, sc, scene_mask=sm, **FAST)
        torch.testing.assert_close(res.warped, model, rtol=0,
                                   atol=64 * EPS64 * iterations * float(model.abs().max()))
        assert res.terms["matched"].item() == 0 and torch.isfinite(res.score).all()
    # duplicated model and scene points
    dup = torch.cat([model, model[:, :3]], 1)
    res = tps_rpm(dup, torch.cat([scene, scene], 1), **FAST)
    assert all(torch.isfinite(x).all() for x in res[:9])
    with pytest.raises(ValueError, match="lambda1"):
        TPSRPM(lambda1=0.0)


DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.mark.parametrize("device", DEVICES)
def test_same_result_on_every_device(device):
    # On CPU this is the float32-vs-float64 agreement; with a GPU, CUDA against the CPU result.
    model, scene, _, _ = _planted(B=3)
    ref = tps_rpm(model, scene, **FAST)
    m32 = model.to(device, torch.float32)
    res, spread = _spread(lambda sc: tps_rpm(m32, sc, **FAST), scene.to(device, torch.float32))
    assert res.warped.device.type == device and res.warped.dtype == torch.float32
    # At float32's precision on this problem (see _spread): rounding the inputs to float32 is a
    # perturbation of half an ulp, and every step rounds in float32.
    torch.testing.assert_close(res.warped.cpu().double(), ref.warped, rtol=0, atol=_tol(spread["warped"], res.warped))
    torch.testing.assert_close(res.score.cpu().double(), ref.score, rtol=0, atol=_tol(spread["score"], res.score))


def test_named_schedules_start_colder_than_chuis_and_run_as_configs():
    chui = TPSRPMConfig()
    assert (chui.t_init, chui.t_final, chui.anneal_rate) == (4.5, 0.009, 0.93)
    assert (SEEDED.t_init, SEEDED.t_final, SEEDED.anneal_rate, SEEDED.orientation_weight) == (0.05, 0.002, 0.85, 1.0)
    assert (BACK_MATCH.t_init, BACK_MATCH.t_final, BACK_MATCH.anneal_rate, BACK_MATCH.orientation_weight) == (
        0.02, 0.001, 0.85, 1.0)
    # a placed model: cold starts, BACK_MATCH (placed by the fragment's own box) colder still and finer
    assert BACK_MATCH.t_init < SEEDED.t_init < chui.t_init and BACK_MATCH.t_final < SEEDED.t_final
    # every other setting is the class default
    schedule = ("t_init", "t_final", "anneal_rate", "orientation_weight")
    for cfg in (SEEDED, BACK_MATCH):
        rest = {k: v for k, v in asdict(cfg).items() if k not in schedule}
        assert rest == {k: v for k, v in asdict(chui).items() if k in rest}
    # a schedule's fields are tps_rpm's keywords; replace() changes one
    model, scene, _, _ = _planted(B=1, K=12, n_out=4)
    cfg = replace(SEEDED, t_final=0.01)
    assert len(cfg.temperatures) == math.ceil(math.log(0.2) / math.log(0.85))
    res = tps_rpm(model, scene, init=(model.mean(1), torch.ones(1, dtype=model.dtype)), **asdict(cfg))
    assert torch.isfinite(res.score).all()
