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
from graspnet_affordance.mixtures.orientation import axial_log_normalizer

KAPPAS = [0.0, 1e-6, 0.3, 2.0, 17.0, 150.0, 700.0, 3000.0, 1e4]
EPS = torch.finfo(torch.float64).eps


def _beta_moments(kappa, a, b, powers=(0,)):
    """E[(1 - t)^j e^{κ(t - 1)}] for t ~ Beta(a, b) and j in ``powers``, by scipy quadrature, with the
    largest relative error quad estimates.

    For κ >= 1 in the variable u = κ (1 - t), where the integrand e^{-u} pdf(1 - u/κ) / κ is spread over
    u of O(1) whatever κ (in t it is a spike of width 1/κ, whose error quad misjudged at κ = 1e4).
    """
    vals, err = [], 0.0
    for j in powers:
        if kappa < 1.0:
            f = lambda t, j=j: (1.0 - t) ** j * math.exp(kappa * (t - 1.0)) * st.beta.pdf(t, a, b)  # noqa: E731
            v, e = si.quad(f, 0.0, 1.0, limit=400, epsabs=0, epsrel=1e-12)
        else:
            f = lambda u, j=j: (u / kappa) ** j * math.exp(-u) * st.beta.pdf(1.0 - u / kappa, a, b) / kappa  # noqa: E731
            v, e = si.quad(f, 0.0, kappa, points=[x for x in (1.0, 20.0) if x < kappa], limit=400, epsabs=0,
                           epsrel=1e-12)
        vals.append(v)
        err = max(err, e / v)
    return vals, err


def _beta_expectation_log(kappa, a, b):
    """log E[exp(κ t)] for t ~ Beta(a, b), and quad's estimate of its absolute error."""
    (val,), err = _beta_moments(kappa, a, b)
    return kappa + math.log(val), err


def _variance_of_t(kappa, a, b):
    """Var(t) when t has density ∝ e^{κ t} Beta(a, b): the Fisher information of κ per sample."""
    (m0, m1, m2), _ = _beta_moments(kappa, a, b, (0, 1, 2))  # moments of 1 - t: no cancellation near t = 1
    return m2 / m0 - (m1 / m0) ** 2


def _normaliser_tolerance(got, quad_error):
    # The reference's error (10 times quad's estimate), and the normaliser's own round-off: a few eps
    # relative to the value (κ plus a logarithm; the Bessel difference cancels to ~1/κ of its terms,
    # but it is formed in float64 before the log). 64 eps (1 + |value|): a margin of 10 or more.
    return 10 * quad_error + 64 * EPS * (1 + abs(got))


@pytest.mark.parametrize("kappa", KAPPAS)
def test_watson_normaliser_matches_hyp1f1_and_quadrature(kappa):
    got = float(watson_log_normalizer(torch.tensor(kappa, dtype=torch.float64)))
    ref, err = _beta_expectation_log(kappa, 0.5, 1.5)
    assert got == pytest.approx(ref, abs=_normaliser_tolerance(got, err), rel=0)
    if kappa <= 700:  # scipy's 1F1 overflows beyond; to an ulp or two of its value below
        assert got == pytest.approx(math.log(sp.hyp1f1(0.5, 2.0, kappa)), abs=_normaliser_tolerance(got, 0.0), rel=0)


@pytest.mark.parametrize("kappa", KAPPAS)
def test_girdle_normaliser_matches_closed_form_and_quadrature(kappa):
    got = float(girdle_log_normalizer(torch.tensor(kappa, dtype=torch.float64)))
    ref, err = _beta_expectation_log(kappa, 1.0, 1.0)
    assert got == pytest.approx(ref, abs=_normaliser_tolerance(got, err), rel=0)
    ref = 0.0 if kappa == 0 else kappa + math.log(-math.expm1(-kappa)) - math.log(kappa)
    # The closed form's terms (κ and log κ) cancel for small κ: round-off relative to their size.
    assert got == pytest.approx(ref, abs=64 * EPS * (1 + kappa + abs(math.log(max(kappa, 1e-300)))), rel=0)


GRADIENT_KAPPAS = [0.0, 1e-3, 10.0, -1e-3, -10.0]  # the families use κ ≥ 0; the function is smooth through 0


def _log_hyp1f1(k):
    return math.log(sp.hyp1f1(0.5, 2.0, k))


@pytest.mark.parametrize("kappa", GRADIENT_KAPPAS)
def test_watson_normaliser_derivative_matches_a_finite_difference_of_scipy(kappa):
    """d/dκ log ₁F₁(½; 2; κ) against the 5-point central difference of scipy's hyp1f1 (step h = 1e-3).

    The stencil's truncation error is h⁴/30 |f⁽⁵⁾|, and f⁽⁵⁾ (the fifth cumulant of t ∈ [0, 1]) stays below
    0.0054 on [−30, 30] (mpmath; 0.01 taken), so below 1e-15 here; its round-off is 1.5/h times the
    reference's error, which is under 3 eps (1 + |f|) for scipy's log hyp1f1 near these κ (mpmath; 8 eps
    taken). Autograd's derivative through i0e gave 0.75 instead of 0.25 at κ = 0.
    """
    h = 1e-3
    f = [_log_hyp1f1(kappa + j * h) for j in (-2, -1, 1, 2)]
    fd = (f[0] - 8 * f[1] + 8 * f[2] - f[3]) / (12 * h)
    tol = h**4 / 30 * 0.01 + 1.5 * 8 * EPS * (1 + max(map(abs, f))) / h + 16 * EPS
    k = torch.tensor(kappa, dtype=torch.float64, requires_grad=True)
    (got,) = torch.autograd.grad(watson_log_normalizer(k), k)
    assert float(got) == pytest.approx(fd, abs=tol, rel=0)
    if kappa == 0.0:
        assert float(got) == 0.25  # E[t] under the uniform law, t ~ Beta(½, 3/2): exactly ¼


@pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated")  # torch's forward-AD set-up, on first use
@pytest.mark.parametrize("kappa", GRADIENT_KAPPAS)
def test_normalisers_pass_gradcheck_float64(kappa):
    """torch.autograd.gradcheck (central differences, step 1e-6): the difference's round-off is about
    eps |f| / step and its truncation step² |f‴| / 6 (|f‴| < 1/64): 64 eps (1 + |f|) / step covers both."""
    k = torch.tensor([kappa], dtype=torch.float64, requires_grad=True)
    step = 1e-6
    atol = 64 * EPS * (1 + abs(_log_hyp1f1(kappa))) / step
    assert torch.autograd.gradcheck(watson_log_normalizer, (k,), eps=step, atol=atol, rtol=0, check_forward_ad=True)
    if kappa >= 0:  # the families' combined normaliser, both flags (girdle: log((e^κ − 1)/κ) ≤ κ)
        for girdle in (False, True):
            flag = torch.tensor([girdle])
            atol = 64 * EPS * (1 + kappa) / step
            assert torch.autograd.gradcheck(lambda x, f=flag: axial_log_normalizer(x, f), (k,), eps=step, atol=atol,
                                            rtol=0)  # fmt: skip
    # second derivatives (Var(t)): the same differences of the first, whose size is below 1
    assert torch.autograd.gradgradcheck(watson_log_normalizer, (k,), eps=step, atol=64 * EPS / step, rtol=0)
    if kappa == 0.0:  # Var(t) for t ~ Beta(½, 3/2) is ab / ((a + b)² (a + b + 1)) = 1/16, also forward over reverse
        assert float(torch.func.hessian(watson_log_normalizer)(k[0].detach())) == pytest.approx(1 / 16, abs=4 * EPS)


KAPPAS_MP = [0.0, 1e-8, 1e-3, 0.5, 0.999, 1.0, 3.0, 10.0, 30.0, 59.9, 60.0, 100.0, 1e3, 1e4, -1e-3, -1.0, -10.0, -1e3]


def test_watson_normaliser_derivatives_against_mpmath():
    """First and second derivatives (E[t] and Var(t)) against mpmath's at 40 digits: a few eps relative;
    the second derivative for |κ| ≥ 1 below κ = 60 (where the large-κ series takes over) comes from
    Kummer's relation, which cancels to about eps κ² relative (16 eps (1 + κ²) allowed there)."""
    mpmath = pytest.importorskip("mpmath")
    mpmath.mp.dps = 40
    f = lambda x: mpmath.log(mpmath.hyp1f1(0.5, 2, x))  # noqa: E731
    for kappa in KAPPAS_MP:
        k = torch.tensor(kappa, dtype=torch.float64, requires_grad=True)
        (d1,) = torch.autograd.grad(watson_log_normalizer(k), k, create_graph=True)
        (d2,) = torch.autograd.grad(d1, k)
        d1 = d1.detach()
        r1, r2 = float(mpmath.diff(f, kappa, 1)), float(mpmath.diff(f, kappa, 2))
        assert float(d1) == pytest.approx(r1, rel=16 * EPS, abs=0), kappa
        tol2 = 16 * EPS * ((1 + kappa**2) if abs(kappa) >= 1 and kappa < 60 else 1)
        assert float(d2) == pytest.approx(r2, rel=tol2, abs=0), kappa


def test_watson_log_prob_gradient_in_kappa_at_zero():
    """d/dκ log f(q) = t − E_κ[t]: at κ = 0 and q = u (t = 1) it is 1 − ¼ = 0.75 (autograd through i0e: 0.25)."""
    u = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)
    k = torch.tensor(0.0, dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad(DimrothWatson(u, k).log_prob(u), k)
    assert float(g) == 0.75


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
        f = d.log_prob(q).exp()
        # 5 standard errors of the sample mean (the density is 1 exactly at κ = 0: round-off only).
        se = float(f.std()) / math.sqrt(f.numel())
        assert f.mean().item() == pytest.approx(1.0, abs=5 * se + 64 * EPS, rel=0)


def _graded_nodes(n=40):
    """Gauss-Legendre nodes (n per panel) and weights on y in [0, 1], graded towards y = 0 (log-spaced panels)."""
    x, w = np.polynomial.legendre.leggauss(n)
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

    def integral(d, a, b, n):
        y, wy = _graded_nodes(n)
        t = (1.0 - y) ** 2  # t = w², w = 1 − y: removes the t^(-1/2) end point singularity
        wy = wy * 2.0 * (1.0 - y)
        q = torch.as_tensor(np.sqrt(t))[:, None] * U[:, 0] + torch.as_tensor(np.sqrt(1 - t))[:, None] * w_perp
        return float((d.log_prob(q).exp().numpy() * st.beta.pdf(t, a, b) * wy).sum())

    for d, (a, b) in ((DimrothWatson(U[:, 0], kappa), (0.5, 1.5)), (Girdle(U, kappa), (1.0, 1.0))):
        val = integral(d, a, b, 40)
        # The rule's error, estimated against twice the nodes (x10), and round-off: t is formed from q
        # (a few eps relative), κ t and the normaliser round at eps κ each, exp makes that absolute
        # error in the log a relative one in the density: about 6 eps (1 + κ); 128 leaves a margin of 20.
        # A wrong normaliser or density convention is off by a factor (2π² between measures).
        tol = 10 * abs(val - integral(d, a, b, 80)) + 128 * EPS * (1 + kappa)
        assert val == pytest.approx(1.0, abs=tol, rel=0)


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
    # unit vectors, to the few eps of a normalisation
    torch.testing.assert_close(x.norm(dim=-1), torch.ones(n, dtype=torch.float64), rtol=0, atol=64 * EPS)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("kappa", [2.0, 40.0, 900.0])
def test_m_steps_recover_planted_parameters(kappa, dtype):
    g = torch.Generator().manual_seed(4)
    U = _frame(g)
    n = 20000
    x = DimrothWatson(U[:, 0], kappa).sample((n,), generator=g).to(dtype)
    w = fit_watson(x)
    # The ML estimate of κ has standard error 1 / sqrt(n Var_κ(t)) (Var(t), the Fisher information per
    # sample, by quadrature); 5 of them, plus the round-off of the mean resultant (relative, from sums
    # in dtype) that κ = r^-1(t̄) amplifies by 1 / Var(t): 64 eps / Var(t).
    var = _variance_of_t(kappa, 0.5, 1.5)
    tol = 5 / math.sqrt(n * var) + 64 * torch.finfo(dtype).eps / var
    assert float(w.concentration) == pytest.approx(kappa, abs=tol, rel=0)
    assert float((w.axis.double() @ U[:, 0]).abs()) > 1 - 5 / kappa
    y = Girdle(U, kappa).sample((n,), generator=g).to(dtype)
    gd = fit_girdle(y)
    var = _variance_of_t(kappa, 1.0, 1.0)
    tol = 5 / math.sqrt(n * var) + 64 * torch.finfo(dtype).eps / var
    assert float(gd.concentration) == pytest.approx(kappa, abs=tol, rel=0)
    proj = gd.axes.double() @ gd.axes.double().T
    assert torch.linalg.matrix_norm(proj - U @ U.T) < 3 / math.sqrt(kappa)


def test_weighted_fit_matches_duplicated_samples():
    g = torch.Generator().manual_seed(5)
    x = DimrothWatson(_frame(g)[:, 0], 10.0).sample((300,), generator=g)
    reps = torch.randint(1, 4, (300,), generator=g)
    a = fit_watson(x, reps.double())
    b = fit_watson(x.repeat_interleave(reps, 0))
    # The two scatter matrices are sums of up to 900 O(1) products in other orders (worst case n eps,
    # some tens of eps in practice: 256 eps), and κ = r^-1(λ) moves by δλ / Var(t). Counting a
    # duplicate once (a wrong weight) changes κ by percent.
    k = float(b.concentration)
    assert float(a.concentration) == pytest.approx(k, abs=256 * EPS / _variance_of_t(k, 0.5, 1.5), rel=0)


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
    assert torch.equal(d.log_prob(q), d.log_prob(-q))  # negation is exact: the same products, negated, squared
    assert d.sample((3,), generator=g).shape == (3, 5, 4)
