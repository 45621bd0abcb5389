"""Batched EM and ICL selection: monotonicity, scikit-learn agreement, planted recovery, degenerate input."""

import math

import numpy as np
import pytest
import torch
from sklearn.mixture import GaussianMixture

from graspnet_affordance.geometry import axis_angle_to_quat, quat_multiply, quat_rotate, quat_to_matrix
from graspnet_affordance.mixtures import (
    PoseMixture,
    e_step,
    fit_pose_mixture,
    initial_mixtures,
    m_step,
    pose_features,
    run_em,
    split_samples,
)
from graspnet_affordance.mixtures.em import _cholesky_cl, _precision_cl, _solve3_cl

S2 = 1 / math.sqrt(2)
EPS = torch.finfo(torch.float64).eps
NAMES = ("log_weights", "component_means", "scale_tril", "offset", "girdle", "axes", "kappa")


def expanded_form_scale(m, p):
    """(S, G): the size of the largest terms of EM's expanded log-joints, and of their mean gradients.

    EM evaluates each log-joint as a 101-term dot product of coefficients and pose features, in which the
    quadratic form of ``p + R o - mu`` is expanded about the positions' mean: its terms reach
    S = max_k |P_k| (r + |o_k| + |mu_k - pbar|)^2 (+ 2 kappa_k), r the largest |p - pbar|, and cancel to
    the log-joint, whose round-off is therefore a few eps S, not eps times its value. G = S / (r + ...)
    bounds a component's log-joint gradient with respect to its mean.
    """
    shift = p.mean(0)
    r = float((p - shift).norm(dim=-1).max())
    live = torch.isfinite(m.log_weights)
    precision = 1.0 / torch.linalg.svdvals(m.scale_tril[live])[..., -1] ** 2  # |P|_2 = 1 / sigma_min(L)^2
    reach = r + (m.offset[live].norm(dim=-1) if m.offsets else 0.0) + (m.component_means[live] - shift).norm(dim=-1)
    orient = 2 * m.kappa[live] if m.orientation else 0.0
    return float((precision * reach**2 + orient).max()), float((precision * reach).max())


def assert_within(actual, expected, tol):
    """|actual - expected| <= tol elementwise (tol broadcast), with assert_close's report on failure."""
    torch.testing.assert_close((actual - expected) / tol, torch.zeros_like(actual), rtol=0, atol=1.0)


def planted(n_per, kinds, generator, spread_deg=7.0, sigma=0.01):
    """Independent generator: a grasp type is a centre, a base orientation perturbed by small
    random rotations (spread about 7°), optionally turned uniformly about an object axis
    (girdle), a random sign (q ~ −q), and a hand-frame offset from wrist sensor to centre."""
    P, Q = [], []
    for c, q0, girdle_axis, off in kinds:
        c, q0, off = (torch.as_tensor(x, dtype=torch.float64) for x in (c, q0, off))
        noise = torch.randn(n_per, 3, generator=generator, dtype=torch.float64)
        noise = noise * math.radians(spread_deg) / math.sqrt(3)
        q = quat_multiply(q0, axis_angle_to_quat(noise))
        if girdle_axis is not None:
            th = torch.rand(n_per, 1, generator=generator, dtype=torch.float64) * 2 * math.pi
            q = quat_multiply(axis_angle_to_quat(th * torch.as_tensor(girdle_axis, dtype=torch.float64)), q)
        q = q * torch.where(torch.rand(n_per, 1, generator=generator, dtype=torch.float64) < 0.5, -1.0, 1.0)
        centre = c + sigma * torch.randn(n_per, 3, generator=generator, dtype=torch.float64)
        P.append(centre - quat_rotate(q, off.expand(n_per, 3)))
        Q.append(q)
    return torch.cat(P), torch.cat(Q)


OFF = (0.0, 0.0, 0.08)
Q_SIDE = (S2, 0.0, S2, 0.0)
Q_SIDE_FLIP = tuple(quat_multiply(torch.tensor(Q_SIDE), torch.tensor([0.0, 0, 0, 1])).tolist())  # half turn about z
THREE_TYPES = [((0, 0, 0.1), (1, 0, 0, 0), (0, 0, 1), OFF), ((0.1, 0, 0), Q_SIDE, None, OFF),
               ((0.1, 0, 0), Q_SIDE_FLIP, None, OFF)]  # fmt: skip


def test_em_never_lowers_training_log_likelihood():
    g = torch.Generator().manual_seed(0)
    p, q = planted(40, THREE_TYPES, g)
    init = initial_mixtures(p, q, restarts=4, max_components=5, generator=g)
    # family_penalty 0, no offset prior and a negligible covariance floor: the plain likelihood is the EM
    # objective (with the offset prior it is the penalised one, and the plain one may dip by ~1e-5)
    opts = dict(family_penalty=0.0, covariance_floor=1e-12, offset_prior_scale=float("inf"))
    _, hist = run_em(p, q, init, steps=15, **opts)
    assert torch.isfinite(hist).all()
    # Monotone up to the round-off of two evaluations of a sum of N log-joints, each a few eps S (16 eps S;
    # components collapse towards the floor, S ~ 3e10 here, so the bound is ~3e-2 nats; the model after t
    # steps is the t-step run's). A wrong update loses nats, not hundredths of one.
    S = max(expanded_form_scale(run_em(p, q, init, steps=t, **opts)[0], p)[0] for t in range(16))
    assert (hist.diff(dim=0) >= -2 * 16 * EPS * S * p.shape[0]).all()
    # with the default floor and penalty it still climbs overall
    _, hist = run_em(p, q, init, steps=15)
    assert (hist[-1] >= hist[0]).all()


def test_e_step_agrees_with_direct_log_prob():
    g = torch.Generator().manual_seed(1)
    p, q = planted(30, THREE_TYPES, g)
    m, _ = run_em(p, q, initial_mixtures(p, q, 2, 4, g), steps=3)
    resp, ll = e_step(m.cast(torch.float64), pose_features(p, q))
    # The expanded log-joints carry round-off of 16 eps S each (see expanded_form_scale), the direct ones
    # far less; the log-likelihood sums N of them, a responsibility moves by at most twice one.
    S, G = expanded_form_scale(m, p)
    N = p.shape[0]
    torch.testing.assert_close(ll, m.pose_log_prob(p, q).sum(-1), rtol=0, atol=16 * EPS * S * N)
    torch.testing.assert_close(resp, m.responsibilities(p, q), rtol=0, atol=2 * 16 * EPS * S)
    # with parameters that need gradients (the out-of-place path): same values, and the gradient of the
    # log-likelihood equals that of the direct log_prob
    mean = m.component_means.detach().clone().requires_grad_(True)
    fields = [m.log_weights, mean, m.scale_tril, m.offset, m.girdle, m.axes, m.kappa]
    resp_g, ll_g = e_step(PoseMixture(*fields, validate_args=False), pose_features(p, q))
    torch.testing.assert_close(resp_g.detach(), resp, rtol=0, atol=2 * 16 * EPS * S)
    (grad,) = torch.autograd.grad(ll_g.sum(), mean)
    mean2 = m.component_means.detach().clone().requires_grad_(True)
    fields[1] = mean2
    (ref,) = torch.autograd.grad(PoseMixture(*fields, validate_args=False).pose_log_prob(p, q).sum(), mean2)
    assert float(ref.abs().max()) > 1.0
    # Per sample, the gradient is sum_k r_k grad x_k: the round-off of the expanded terms of grad x_k
    # (eps G each, a few) and of the responsibilities (16 eps S relative) times |grad x_k| <= G.
    torch.testing.assert_close(grad, ref, rtol=0, atol=16 * EPS * (1 + S) * G * N)


def test_closed_form_precision_equals_lapack():
    g = torch.Generator().manual_seed(5)
    A = torch.randn(200, 3, 3, generator=g, dtype=torch.float64)
    C = A @ A.mT + 1e-3 * torch.eye(3, dtype=torch.float64)
    L = torch.linalg.cholesky(C)
    ref = torch.cholesky_inverse(L)
    P = _precision_cl(L.permute(1, 2, 0)).permute(2, 0, 1)  # component-last in and out
    # Perturbation bounds per matrix (cond(C) up to 1.4e4 here): an inverse is accurate to a few
    # cond(C) eps relative to its norm, and P C - I is of the same order.
    cond = torch.linalg.cond(C)[:, None, None]
    assert_within(P, ref, 16 * EPS * cond * torch.linalg.matrix_norm(ref, 2)[:, None, None])
    assert_within(P @ C, torch.eye(3, dtype=torch.float64).expand(200, 3, 3), 64 * EPS * cond)


def test_closed_form_cholesky_and_solve_equal_lapack():
    # EM's M-step factorises and solves thousands of 3x3 systems stored component-last (3, 3, A).
    g = torch.Generator().manual_seed(7)
    A = torch.randn(300, 3, 3, generator=g, dtype=torch.float64)
    C = A @ A.mT + 1e-3 * torch.eye(3, dtype=torch.float64)
    C[:10] *= 1e-6  # mm-sized clusters
    b = torch.randn(300, 3, generator=g, dtype=torch.float64)
    L = _cholesky_cl(C.permute(1, 2, 0), 1e-9).permute(2, 0, 1)
    # Per matrix: the Cholesky factor to a few cond(C) eps of |L|, the solve to a few cond(C) eps of |x|
    # (the adjugate is not backward stable, so 128 rather than 64). The mm-sized matrices are 1e-6 of
    # the others: absolute bounds in one size would not see their errors.
    cond = torch.linalg.cond(C)
    ref = torch.linalg.cholesky(C)
    assert_within(L, ref, 16 * EPS * (cond * torch.linalg.matrix_norm(ref, 2))[:, None, None])
    x = _solve3_cl(C.permute(1, 2, 0), b.T).T
    ref = torch.linalg.solve(C, b)
    assert_within(x, ref, 128 * EPS * (cond * ref.norm(dim=-1))[:, None])
    # Not positive definite (what LAPACK reports as info > 0): the square root of the diagonal, floored.
    bad = torch.tensor([[[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, -1.0]]], dtype=torch.float64)
    assert int(torch.linalg.cholesky_ex(bad).info[0]) > 0
    Lb = _cholesky_cl(bad.permute(1, 2, 0), 1e-4).permute(2, 0, 1)
    # square roots are correctly rounded: to an ulp
    torch.testing.assert_close(Lb[0], torch.diag(torch.tensor([1.0, 1.0, 1e-2], dtype=torch.float64)), rtol=EPS,
                               atol=0)


def test_no_offset_prior_on_identical_orientations_gives_a_finite_model():
    # Without the offset prior the offset is not identifiable when every hand orientation is the same
    # (its normal equations are singular): the fit must stay defined (offset 0), not NaN.
    noise = torch.randn(20, 3, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    p = 0.1 + 1e-3 * noise
    q = torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=torch.float64).expand(20, 4).clone()
    init = initial_mixtures(p, q, 2, 3, torch.Generator().manual_seed(0), offset_prior_scale=float("inf"))
    m, hist = run_em(p, q, init, 3, offset_prior_scale=float("inf"))
    assert torch.isfinite(hist).all()
    live = m.active()
    assert torch.isfinite(m.component_means[live]).all() and torch.isfinite(m.offset[live]).all()
    assert float(m.offset[live].abs().max()) == 0.0


def test_m_step_leaves_padded_and_unsupported_components_untouched():
    g = torch.Generator().manual_seed(6)
    p, q = planted(30, THREE_TYPES, g)
    init = initial_mixtures(p, q, restarts=3, max_components=4, generator=g)  # sizes 1..4 padded to 4
    m, _ = run_em(p, q, init, steps=2)
    assert (m.active().sum(-1) == torch.arange(1, 5)).all()  # padding stays padding
    padded = ~m.active()
    for name in ("component_means", "scale_tril", "offset", "axes", "kappa"):
        assert torch.equal(getattr(m, name)[padded], getattr(init, name)[padded]), name


def test_each_batch_element_fits_as_if_alone_and_as_by_the_public_steps():
    """run_em lays the components out once in blocks by component count; an element's fit must not
    depend on its neighbours (sizes 1..5, one element whose second component starts with weight 0 and
    one whose component dies on the way), and must equal e_step/m_step applied step by step."""
    g = torch.Generator().manual_seed(11)
    p, q = planted(30, THREE_TYPES, g)
    init = initial_mixtures(p, q, restarts=3, max_components=5, generator=g)
    lw = init.log_weights.clone()
    lw[1, 3, 1] = -math.inf  # an element of 4 components with a hole: 3 of nonzero weight
    lw[2, 4, 4] = -700.0  # a component with (almost) no weight: it loses its support and dies
    init = PoseMixture(lw, init.component_means, init.scale_tril, init.offset, init.girdle, init.axes, init.kappa)
    steps = 6
    batched, hist = run_em(p, q, init, steps=steps)
    assert not bool(torch.isfinite(batched.log_weights[2, 4, 4]))  # dead, and stays dead
    assert bool(torch.isfinite(batched.log_weights).sum() == torch.isfinite(init.log_weights).sum() - 1)
    # An element alone is another layout: the feature matrix product (BLAS) rounds each row with the
    # blocking of its matrix, so the two runs differ at the ulp level from the first step, and EM's
    # steps amplify that. Compare at the precision EM itself has on this batch: the spread of the batched
    # run when its positions are perturbed by 4 ulps (3 draws). The layout rounds afresh at every step, the
    # perturbation shifts the features for the whole run: both enter every step, and their effects are of
    # one order; 30 times the spread leaves a wide margin. Leaking neighbours or a wrong element's state
    # would move means by millimetres and log weights by percent.
    compared = ("hist", "log_weights", "component_means", "offset", "kappa")
    spread = dict.fromkeys(compared, 0.0)
    gen = torch.Generator().manual_seed(12)
    for _ in range(3):
        u = torch.rand(p.shape, generator=gen, dtype=p.dtype) * 2 - 1
        pert, h = run_em(p * (1 + 4 * EPS * u), q, init, steps=steps)
        for name in compared:
            a, b = (h, hist) if name == "hist" else (getattr(pert, name), getattr(batched, name))
            fin = torch.isfinite(b)
            spread[name] = max(spread[name], float((a - b)[fin].abs().max()))
    assert 0 < spread["component_means"] < 1e-6
    tol = {name: 30 * v for name, v in spread.items()}
    for r, b in ((0, 0), (0, 4), (1, 3), (2, 4), (2, 1)):
        one = PoseMixture(*(getattr(init, n)[r, b][None] for n in NAMES))
        alone, h = run_em(p, q, one, steps=steps)
        torch.testing.assert_close(hist[:, r, b], h[:, 0], rtol=0, atol=tol["hist"])
        for name in ("log_weights", "component_means", "offset", "kappa"):
            torch.testing.assert_close(getattr(batched, name)[r, b], getattr(alone, name)[0], rtol=0, atol=tol[name])
    # the public steps, which rebuild the layout from the weights every step (centred as run_em does)
    shift = p.mean(0)
    F = pose_features(p - shift, q)
    m = PoseMixture(init.log_weights, init.component_means - shift, init.scale_tril, init.offset, init.girdle,
                    init.axes, init.kappa, validate_args=False)
    for t in range(steps):
        resp, ll = e_step(m, F)
        torch.testing.assert_close(ll, hist[t], rtol=0, atol=tol["hist"])
        m = m_step(m, F, resp, family_penalty=0.5 * math.log(p.shape[0]))
    torch.testing.assert_close(m.component_means + shift, batched.component_means, rtol=0, atol=tol["component_means"])
    torch.testing.assert_close(m.log_weights, batched.log_weights, rtol=0, atol=tol["log_weights"])


def test_position_only_matches_sklearn_gaussian_mixture():
    rng = np.random.default_rng(2)
    X = np.concatenate([rng.normal(c, s, (80, 3)) for c, s in (((0, 0, 0), 0.02), ((0.1, 0, 0.05), 0.01),
                                                               ((0, 0.1, 0), 0.03))])  # fmt: skip
    K = 3
    means0 = X[rng.choice(len(X), K, replace=False)] + 0.01
    weights0 = np.full(K, 1 / K)
    cov0 = np.stack([np.cov(X.T) for _ in range(K)])
    steps = 10
    sk = GaussianMixture(K, covariance_type="full", max_iter=steps, tol=0.0, reg_covar=1e-6, weights_init=weights0,
                         means_init=means0, precisions_init=np.linalg.inv(cov0)).fit(X)  # fmt: skip
    p = torch.as_tensor(X)
    q = torch.tensor([[1.0, 0, 0, 0]], dtype=torch.float64).expand(len(X), 4)
    init = PoseMixture(torch.log(torch.as_tensor(weights0)), torch.as_tensor(means0),
                       torch.linalg.cholesky(torch.as_tensor(cov0)), orientation=False, offsets=False)  # fmt: skip
    m, _ = run_em(p, q, init, steps=steps)
    # Two implementations of the same 10 steps in float64. Each step's statistics are sums of N = 240
    # terms (round-off at most N eps relative to the sums of their sizes), and EM on these separated
    # clusters damps what earlier steps left: 16 N eps of each quantity's size. A different update
    # (another floor, a biased covariance) differs in the third digit or earlier.
    N = len(X)
    size = float(np.abs(X).max())
    assert float(m.pose_log_prob(p, q).mean()) == pytest.approx(sk.score(X), abs=16 * N * EPS * abs(sk.score(X)), rel=0)
    np.testing.assert_allclose(m.component_means.numpy(), sk.means_, rtol=0, atol=16 * N * EPS * size)
    np.testing.assert_allclose((m.scale_tril @ m.scale_tril.mT).numpy(), sk.covariances_, rtol=0,
                               atol=16 * N * EPS * size**2)


def _fit(p, q, seed, zeta, **kw):
    tr, va, te = split_samples(p.shape[0], torch.Generator().manual_seed(seed))
    return fit_pose_mixture(p[tr], q[tr], p[va], q[va], generator=torch.Generator().manual_seed(seed + 1), zeta=zeta,
                            p_test=p[te], q_test=q[te], **kw)  # fmt: skip


def test_planted_mixture_recovered_with_families_and_offsets():
    g = torch.Generator().manual_seed(3)
    p, q = planted(100, THREE_TYPES, g)  # about 25 validation samples per grasp type
    fit = _fit(p, q, 3, zeta=1.0, max_components=5, restarts=12)
    m = fit.model
    assert fit.n_components == 3
    # the girdle component sits at the top (z = 0.1), the two half-turn-related Watsons at the side
    top = m.component_means[:, 2].argmax()
    assert bool(m.girdle[top]) and int(m.girdle.sum()) == 1
    # Centre and offset of the girdle type against the planted ones, at 5 standard errors of their joint
    # least-squares estimate from its training samples: p_n = c - R_n o + noise (sigma = 1 cm), whose
    # Fisher information is sum_n r_n [I, -R_n]^T [I, -R_n] / sigma^2. The turns about the girdle axis
    # leave an offset along that axis unmoved: it and the centre's height are told apart only by the 7°
    # tilts (standard errors ~2 cm, against ~1.4 mm across). Each direction of the joint error is
    # compared with its own standard error (the offset prior's pull, ~1e-3 of the offset, is far below).
    # A Watson type's offset is weakly identifiable (the prior shrinks it), so only the girdle's is compared.
    tr, _, _ = split_samples(p.shape[0], torch.Generator().manual_seed(3))
    r = m.responsibilities(p[tr], q[tr])[:, top]
    X = torch.cat((torch.eye(3, dtype=torch.float64).expand(len(tr), 3, 3), -quat_to_matrix(q[tr])), -1)  # (n, 3, 6)
    cov = torch.linalg.inv((r[:, None, None] * X.mT @ X).sum(0) / 0.01**2)
    err = torch.cat((m.component_means[top] - torch.tensor([0, 0, 0.1], dtype=torch.float64),
                     m.offset[top] - torch.tensor(OFF, dtype=torch.float64)))
    var, axes = torch.linalg.eigh(cov)
    assert ((axes.T @ err).abs() <= 5 * var.sqrt()).all(), (axes.T @ err) / var.sqrt()
    assert fit.test_log_likelihood is not None and math.isfinite(fit.test_log_likelihood)
    # the cached ICL table: re-selecting with the same ζ is arithmetic and gives the same model
    again, k = fit.reselect(1.0)
    assert k == 3 and torch.equal(again.component_means, m.component_means)
    assert fit.icl.shape == (5,) and int(fit.icl.argmin()) + 1 == 3


def test_same_seed_same_fit():
    g = torch.Generator().manual_seed(4)
    p, q = planted(30, THREE_TYPES[:2], g)
    a = _fit(p, q, 5, zeta=5.0, max_components=3, restarts=4)
    b = _fit(p, q, 5, zeta=5.0, max_components=3, restarts=4)
    assert torch.equal(a.icl, b.icl) and torch.equal(a.model.component_means, b.model.component_means)


@pytest.mark.parametrize("case", ["identical", "few", "great_circle", "one_type"])
def test_degenerate_inputs_give_valid_models(case):
    g = torch.Generator().manual_seed(6)
    if case == "identical":
        p = torch.tensor([[0.1, 0.2, 0.3]], dtype=torch.float64).expand(40, 3).clone()
        q = torch.tensor([[S2, S2, 0, 0]], dtype=torch.float64).expand(40, 4).clone()
    elif case == "few":
        p, q = planted(3, THREE_TYPES[:1], g)
    elif case == "great_circle":
        th = torch.rand(60, 1, generator=g, dtype=torch.float64) * 2 * math.pi
        q = torch.cat((torch.cos(th), torch.zeros(60, 2, dtype=torch.float64), torch.sin(th)), 1)
        p = torch.randn(60, 3, generator=g, dtype=torch.float64) * 0.01
    else:
        p, q = planted(60, THREE_TYPES[1:2], g)
    fit = _fit(p, q, 7, zeta=5.0, max_components=4, restarts=4)
    for x in (fit.model.component_means, fit.model.scale_tril, fit.model.kappa, fit.model.offset, fit.icl):
        assert torch.isfinite(x).all()
    assert math.isfinite(fit.train_log_likelihood) and math.isfinite(fit.val_log_likelihood)
    assert fit.n_components >= 1
    if case == "great_circle":
        assert bool(fit.model.girdle.all())


def test_float32_input_gives_float32_model():
    g = torch.Generator().manual_seed(8)
    p, q = planted(40, THREE_TYPES[:2], g)
    fit = _fit(p.float(), q.float(), 9, zeta=5.0, max_components=3, restarts=4)
    assert fit.model.component_means.dtype == torch.float32 and math.isfinite(fit.val_log_likelihood)


def test_bad_input_raises():
    p, q = torch.zeros(5, 3), torch.zeros(5, 4)
    with pytest.raises(ValueError, match="p_train"):
        fit_pose_mixture(torch.zeros(5, 2), q, p, q)
    with pytest.raises(ValueError, match="validation"):
        fit_pose_mixture(p, q, torch.zeros(0, 3), torch.zeros(0, 4))
