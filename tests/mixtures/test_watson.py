"""Dimroth-Watson and girdle laws against scipy: normalisers, integrals, samplers, M-steps."""

import math

import numpy as np
import pytest
import scipy.integrate as si
import scipy.special as sp
import scipy.stats as st
import torch

from graspnet_affordance.geometry import random_quaternion
from graspnet_affordance.mixtures import (
    DimrothWatson,
    Girdle,
    fit_girdle,
    fit_watson,
    girdle_log_normalizer,
    watson_log_normalizer,
)

KAPPAS = [0.0, 1e-6, 0.3, 2.0, 17.0, 150.0, 700.0, 3000.0, 1e4]


def _beta_expectation_log(kappa, a, b):
    """log E[exp(κ t)] for t ~ Beta(a, b), by scipy quadrature in the scaled form e^{κ(t-1)}."""
    f = lambda t: math.exp(kappa * (t - 1.0)) * st.beta.pdf(t, a, b)  # noqa: E731
    pts = [max(0.0, 1.0 - 20.0 / max(kappa, 1e-9)), 1.0 - 1.0 / max(kappa, 1.0)]
    val = si.quad(f, 0.0, 1.0, points=[x for x in pts if 0 < x < 1], limit=400, epsabs=0, epsrel=1e-11)[0]
    return kappa + math.log(val)


@pytest.mark.parametrize("kappa", KAPPAS)
def test_watson_normaliser_matches_hyp1f1_and_quadrature(kappa):
    got = float(watson_log_normalizer(torch.tensor(kappa, dtype=torch.float64)))
    assert got == pytest.approx(_beta_expectation_log(kappa, 0.5, 1.5), abs=1e-7, rel=1e-9)
    if kappa <= 700:
        assert got == pytest.approx(math.log(sp.hyp1f1(0.5, 2.0, kappa)), abs=1e-9, rel=1e-9)


@pytest.mark.parametrize("kappa", KAPPAS)
def test_girdle_normaliser_matches_closed_form_and_quadrature(kappa):
    got = float(girdle_log_normalizer(torch.tensor(kappa, dtype=torch.float64)))
    assert got == pytest.approx(_beta_expectation_log(kappa, 1.0, 1.0), abs=1e-7, rel=1e-9)
    ref = 0.0 if kappa == 0 else kappa + math.log(-math.expm1(-kappa)) - math.log(kappa)
    assert got == pytest.approx(ref, abs=1e-12)


def test_normalisers_differentiable_float32():
    k = torch.tensor([0.5, 5.0, 500.0], requires_grad=True)
    (watson_log_normalizer(k).sum() + girdle_log_normalizer(k).sum()).backward()
    assert torch.isfinite(k.grad).all()


def _frame(generator):
    U = torch.linalg.qr(torch.randn(4, 2, dtype=torch.float64, generator=generator))[0]
    return U


@pytest.mark.parametrize("kappa", [0.0, 1.0, 4.0])
def test_densities_integrate_to_one_monte_carlo(kappa):
    g = torch.Generator().manual_seed(1)
    U = _frame(g)
    q = random_quaternion(200_000, g, dtype=torch.float64)
    for d in (DimrothWatson(U[:, 0], kappa), Girdle(U, kappa)):
        mean = d.log_prob(q).exp().mean().item()
        assert mean == pytest.approx(1.0, abs=0.02)


def _graded_nodes():
    """Gauss-Legendre nodes and weights on y in [0, 1], graded towards y = 0 (log-spaced panels)."""
    x, w = np.polynomial.legendre.leggauss(40)
    edges = np.concatenate(([0.0], np.geomspace(1e-9, 1.0, 19)))
    ys, ws = [], []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        ys.append(lo + (hi - lo) * (x + 1) / 2)
        ws.append(w * (hi - lo) / 2)
    return np.concatenate(ys), np.concatenate(ws)


@pytest.mark.parametrize("kappa", [0.5, 30.0, 1e4])
def test_densities_integrate_to_one_beta_quadrature(kappa):
    # Under the uniform measure t = (u.q)^2 ~ Beta(1/2, 3/2), s = |U^T q|^2 ~ U(0, 1); the
    # density is evaluated by log_prob on quaternions built with a given t, and integrated
    # against the Beta law with panels graded towards t = 1 (where the mass sits for large κ).
    U = _frame(torch.Generator().manual_seed(2))
    w_perp = torch.linalg.qr(torch.cat((U, torch.randn(4, 2, dtype=torch.float64)), 1))[0][:, 2]
    y, wy = _graded_nodes()
    t = (1.0 - y) ** 2  # t = w², w = 1 − y: removes the t^(-1/2) end point singularity
    wy = wy * 2.0 * (1.0 - y)
    q = torch.as_tensor(np.sqrt(t))[:, None] * U[:, 0] + torch.as_tensor(np.sqrt(1 - t))[:, None] * w_perp
    for d, (a, b) in ((DimrothWatson(U[:, 0], kappa), (0.5, 1.5)), (Girdle(U, kappa), (1.0, 1.0))):
        dens = d.log_prob(q).exp().numpy()
        val = float((dens * st.beta.pdf(t, a, b) * wy).sum())
        assert val == pytest.approx(1.0, abs=1e-5)


def _watson_cdf(kappa):
    """CDF of t = (u.q)^2 under Watson: scipy quadrature of e^{κ t} Beta(1/2, 3/2) on panels, interpolated."""
    nodes = np.unique(np.concatenate((np.linspace(0, 1, 200), 1 - np.geomspace(1e-8, 1, 200))))
    f = lambda t: math.exp(kappa * (t - 1)) * st.beta.pdf(t, 0.5, 1.5)  # noqa: E731
    pieces = [si.quad(f, lo, hi, limit=200)[0] for lo, hi in zip(nodes[:-1], nodes[1:], strict=True)]
    cum = np.concatenate(([0.0], np.cumsum(pieces)))
    return lambda x: np.interp(x, nodes, cum / cum[-1])


def _girdle_cdf(kappa):
    """s = |U^T q|^2 has density ∝ e^{κ s} on [0, 1]: CDF (e^{κ s} − 1)/(e^κ − 1)."""
    if kappa == 0:
        return lambda v: v
    return lambda v: (np.exp(kappa * (v - 1)) - np.exp(-kappa)) / -np.expm1(-kappa)


@pytest.mark.parametrize("kappa", [0.0, 3.0, 60.0, 2000.0])
def test_samplers_goodness_of_fit(kappa):
    g = torch.Generator().manual_seed(3)
    U = _frame(g)
    n = 3000
    x = DimrothWatson(U[:, 0], kappa).sample((n,), generator=g)
    t = ((x @ U[:, 0]) ** 2).numpy()
    assert st.kstest(t, _watson_cdf(kappa)).pvalue > 1e-3
    y = Girdle(U, kappa).sample((n,), generator=g)
    proj = y @ U
    assert st.kstest((proj**2).sum(-1).numpy(), _girdle_cdf(kappa)).pvalue > 1e-3
    # along the great circle the girdle is uniform (the angle of q within the plane, mod π)
    phi = (torch.atan2(proj[:, 1], proj[:, 0]) % math.pi).numpy()
    assert st.kstest(phi, st.uniform(0, math.pi).cdf).pvalue > 1e-3
    assert torch.allclose(x.norm(dim=-1), torch.ones(n, dtype=torch.float64))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("kappa", [2.0, 40.0, 900.0])
def test_m_steps_recover_planted_parameters(kappa, dtype):
    g = torch.Generator().manual_seed(4)
    U = _frame(g)
    x = DimrothWatson(U[:, 0], kappa).sample((20000,), generator=g).to(dtype)
    w = fit_watson(x)
    assert float(w.concentration) == pytest.approx(kappa, rel=0.05)
    assert float((w.axis.double() @ U[:, 0]).abs()) > 1 - 5 / kappa
    y = Girdle(U, kappa).sample((20000,), generator=g).to(dtype)
    gd = fit_girdle(y)
    assert float(gd.concentration) == pytest.approx(kappa, rel=0.05)
    proj = gd.axes.double() @ gd.axes.double().T
    assert torch.linalg.matrix_norm(proj - U @ U.T) < 3 / math.sqrt(kappa)


def test_weighted_fit_matches_duplicated_samples():
    g = torch.Generator().manual_seed(5)
    x = DimrothWatson(_frame(g)[:, 0], 10.0).sample((300,), generator=g)
    reps = torch.randint(1, 4, (300,), generator=g)
    a = fit_watson(x, reps.double())
    b = fit_watson(x.repeat_interleave(reps, 0))
    assert float(a.concentration) == pytest.approx(float(b.concentration), rel=1e-8)


def test_validation_errors():
    with pytest.raises(ValueError, match="axis"):
        DimrothWatson(torch.ones(3), 1.0)
    with pytest.raises(ValueError, match="unit"):
        DimrothWatson(torch.ones(4), 1.0)
    with pytest.raises(ValueError, match="orthonormal"):
        Girdle(torch.ones(4, 2), 1.0)
    with pytest.raises(ValueError):
        DimrothWatson(torch.tensor([1.0, 0, 0, 0]), -1.0)


def test_antipodal_symmetry_and_batch_shapes():
    g = torch.Generator().manual_seed(6)
    axes = torch.linalg.qr(torch.randn(5, 4, 2, generator=g))[0]
    d = Girdle(axes, torch.rand(5, generator=g) * 10)
    q = random_quaternion((7, 5), g)
    assert d.batch_shape == (5,) and d.log_prob(q).shape == (7, 5)
    assert torch.allclose(d.log_prob(q), d.log_prob(-q))
    assert d.sample((3,), generator=g).shape == (3, 5, 4)
