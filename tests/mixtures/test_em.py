"""Batched EM and ICL selection: monotonicity, scikit-learn agreement, planted recovery, degenerate input."""

import math

import numpy as np
import pytest
import torch
from sklearn.mixture import GaussianMixture

from graspnet_affordance.geometry import axis_angle_to_quat, quat_multiply, quat_rotate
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
    # family_penalty 0 and a negligible covariance floor: the plain likelihood is the EM objective
    _, hist = run_em(p, q, init, steps=15, family_penalty=0.0, covariance_floor=1e-12)
    assert torch.isfinite(hist).all()
    assert (hist.diff(dim=0) >= -1e-7 * hist[1:].abs()).all()
    # with the default floor and penalty it still climbs overall
    _, hist = run_em(p, q, init, steps=15)
    assert (hist[-1] >= hist[0]).all()


def test_e_step_agrees_with_direct_log_prob():
    g = torch.Generator().manual_seed(1)
    p, q = planted(30, THREE_TYPES, g)
    m, _ = run_em(p, q, initial_mixtures(p, q, 2, 4, g), steps=3)
    resp, ll = e_step(m.cast(torch.float64), pose_features(p, q))
    assert torch.allclose(ll, m.log_prob(p, q).sum(-1), rtol=1e-9)
    assert torch.allclose(resp, m.responsibilities(p, q), atol=1e-9)
    # with parameters that need gradients (the out-of-place path): same values, and the gradient of the
    # log-likelihood equals that of the direct log_prob
    mean = m.mean.detach().clone().requires_grad_(True)
    fields = [m.log_weights, mean, m.scale_tril, m.offset, m.girdle, m.axes, m.kappa]
    resp_g, ll_g = e_step(PoseMixture(*fields, validate=False), pose_features(p, q))
    torch.testing.assert_close(resp_g.detach(), resp, rtol=1e-9, atol=1e-12)
    (grad,) = torch.autograd.grad(ll_g.sum(), mean)
    mean2 = m.mean.detach().clone().requires_grad_(True)
    fields[1] = mean2
    (ref,) = torch.autograd.grad(PoseMixture(*fields, validate=False).log_prob(p, q).sum(), mean2)
    assert float(ref.abs().max()) > 1.0
    torch.testing.assert_close(grad, ref, rtol=1e-6, atol=1e-6)


def test_closed_form_precision_equals_lapack():
    g = torch.Generator().manual_seed(5)
    A = torch.randn(200, 3, 3, generator=g, dtype=torch.float64)
    C = A @ A.mT + 1e-3 * torch.eye(3, dtype=torch.float64)
    L = torch.linalg.cholesky(C)
    ref = torch.cholesky_inverse(L)
    P = _precision_cl(L.permute(1, 2, 0)).permute(2, 0, 1)  # component-last in and out
    assert torch.allclose(P, ref, rtol=1e-9, atol=1e-9 * float(ref.abs().max()))
    assert torch.allclose(P @ C, torch.eye(3, dtype=torch.float64).expand(200, 3, 3), atol=1e-8)


def test_closed_form_cholesky_and_solve_equal_lapack():
    # EM's M-step factorises and solves thousands of 3x3 systems stored component-last (3, 3, A).
    g = torch.Generator().manual_seed(7)
    A = torch.randn(300, 3, 3, generator=g, dtype=torch.float64)
    C = A @ A.mT + 1e-3 * torch.eye(3, dtype=torch.float64)
    C[:10] *= 1e-6  # mm-sized clusters
    b = torch.randn(300, 3, generator=g, dtype=torch.float64)
    L = _cholesky_cl(C.permute(1, 2, 0), 1e-9).permute(2, 0, 1)
    torch.testing.assert_close(L, torch.linalg.cholesky(C), rtol=1e-10, atol=1e-12)
    x = _solve3_cl(C.permute(1, 2, 0), b.T).T
    torch.testing.assert_close(x, torch.linalg.solve(C, b), rtol=1e-8, atol=1e-8)
    # Not positive definite (what LAPACK reports as info > 0): the square root of the diagonal, floored.
    bad = torch.tensor([[[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, -1.0]]], dtype=torch.float64)
    assert int(torch.linalg.cholesky_ex(bad).info[0]) > 0
    Lb = _cholesky_cl(bad.permute(1, 2, 0), 1e-4).permute(2, 0, 1)
    torch.testing.assert_close(Lb[0], torch.diag(torch.tensor([1.0, 1.0, 1e-2], dtype=torch.float64)))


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
    assert torch.isfinite(m.mean[live]).all() and torch.isfinite(m.offset[live]).all()
    assert float(m.offset[live].abs().max()) == 0.0


def test_m_step_leaves_padded_and_unsupported_components_untouched():
    g = torch.Generator().manual_seed(6)
    p, q = planted(30, THREE_TYPES, g)
    init = initial_mixtures(p, q, restarts=3, max_components=4, generator=g)  # sizes 1..4 padded to 4
    m, _ = run_em(p, q, init, steps=2)
    assert (m.active().sum(-1) == torch.arange(1, 5)).all()  # padding stays padding
    padded = ~m.active()
    for name in ("mean", "scale_tril", "offset", "axes", "kappa"):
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
    init = PoseMixture(lw, init.mean, init.scale_tril, init.offset, init.girdle, init.axes, init.kappa)
    steps = 6
    batched, hist = run_em(p, q, init, steps=steps)
    assert not bool(torch.isfinite(batched.log_weights[2, 4, 4]))  # dead, and stays dead
    assert bool(torch.isfinite(batched.log_weights).sum() == torch.isfinite(init.log_weights).sum() - 1)
    for r, b in ((0, 0), (0, 4), (1, 3), (2, 4), (2, 1)):
        one = PoseMixture(*(getattr(init, n)[r, b][None] for n in ("log_weights", "mean", "scale_tril", "offset",
                                                                     "girdle", "axes", "kappa")))
        alone, h = run_em(p, q, one, steps=steps)
        torch.testing.assert_close(hist[:, r, b], h[:, 0], rtol=1e-10, atol=1e-8)
        for name in ("log_weights", "mean", "offset", "kappa"):
            torch.testing.assert_close(getattr(batched, name)[r, b], getattr(alone, name)[0], rtol=1e-8, atol=1e-10)
    # the public steps, which rebuild the layout from the weights every step (centred as run_em does)
    shift = p.mean(0)
    F = pose_features(p - shift, q)
    m = PoseMixture(init.log_weights, init.mean - shift, init.scale_tril, init.offset, init.girdle, init.axes,
                    init.kappa, validate=False)
    for t in range(steps):
        resp, ll = e_step(m, F)
        torch.testing.assert_close(ll, hist[t], rtol=1e-10, atol=1e-8)
        m = m_step(m, F, resp, family_penalty=0.5 * math.log(p.shape[0]))
    torch.testing.assert_close(m.mean + shift, batched.mean, rtol=1e-8, atol=1e-10)
    torch.testing.assert_close(m.log_weights, batched.log_weights, rtol=1e-8, atol=1e-10)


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
    assert float(m.log_prob(p, q).mean()) == pytest.approx(sk.score(X), abs=1e-8)
    np.testing.assert_allclose(m.mean.numpy(), sk.means_, atol=1e-8)
    np.testing.assert_allclose((m.scale_tril @ m.scale_tril.mT).numpy(), sk.covariances_, atol=1e-10)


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
    top = m.mean[:, 2].argmax()
    assert bool(m.girdle[top]) and int(m.girdle.sum()) == 1
    assert torch.allclose(m.mean[top], torch.tensor([0, 0, 0.1], dtype=torch.float64), atol=0.01)
    # the girdle's wrist positions circle its centre, so its offset is well identified; a Watson
    # type's 7° spread makes its offset only weakly identifiable (the prior shrinks it), so only
    # the girdle offset is compared with the planted one
    assert torch.allclose(m.offset[top], torch.tensor(OFF, dtype=torch.float64), atol=0.01)
    assert fit.test_log_likelihood is not None and math.isfinite(fit.test_log_likelihood)
    # the cached ICL table: re-selecting with the same ζ is arithmetic and gives the same model
    again, k = fit.reselect(1.0)
    assert k == 3 and torch.equal(again.mean, m.mean)
    assert fit.icl.shape == (5,) and int(fit.icl.argmin()) + 1 == 3


def test_same_seed_same_fit():
    g = torch.Generator().manual_seed(4)
    p, q = planted(30, THREE_TYPES[:2], g)
    a = _fit(p, q, 5, zeta=5.0, max_components=3, restarts=4)
    b = _fit(p, q, 5, zeta=5.0, max_components=3, restarts=4)
    assert torch.equal(a.icl, b.icl) and torch.equal(a.model.mean, b.model.mean)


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
    for x in (fit.model.mean, fit.model.scale_tril, fit.model.kappa, fit.model.offset, fit.icl):
        assert torch.isfinite(x).all()
    assert math.isfinite(fit.train_log_likelihood) and math.isfinite(fit.val_log_likelihood)
    assert fit.n_components >= 1
    if case == "great_circle":
        assert bool(fit.model.girdle.all())


def test_float32_input_gives_float32_model():
    g = torch.Generator().manual_seed(8)
    p, q = planted(40, THREE_TYPES[:2], g)
    fit = _fit(p.float(), q.float(), 9, zeta=5.0, max_components=3, restarts=4)
    assert fit.model.mean.dtype == torch.float32 and math.isfinite(fit.val_log_likelihood)


def test_bad_input_raises():
    p, q = torch.zeros(5, 3), torch.zeros(5, 4)
    with pytest.raises(ValueError, match="p_train"):
        fit_pose_mixture(torch.zeros(5, 2), q, p, q)
    with pytest.raises(ValueError, match="validation"):
        fit_pose_mixture(p, q, torch.zeros(0, 3), torch.zeros(0, 4))
