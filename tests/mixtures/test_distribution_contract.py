"""DimrothWatson, Girdle and PoseMixture used as a torch user uses a ``torch.distributions.Distribution``.

Each test runs for validate_args True and False and for float32 and float64 (the snippet a user would
write: construct, sample, log_prob, expand, broadcast, gradients w.r.t. the parameters, ``Independent``,
``MixtureSameFamily``), then checks the contract's parts: sample validation, parameter constraints,
dtype promotion, ``mean`` against Monte Carlo (5 standard errors, fixed seeds) and ``mode``.

``MixtureSameFamily`` takes batched DimrothWatson, Girdle and PoseMixture laws as components (log_prob and
sample); its ``mean`` averages the component means as vectors, which is no axial mean for the orientation
part, so it is not used here (``PoseMixture.mean`` is the mixture's own).
"""

import math
import warnings

import pytest
import torch
from torch.distributions import Categorical, Distribution, Independent, MixtureSameFamily
from torch.distributions.constraints import Constraint

from graspnet_affordance.geometry import quat_to_matrix, random_quaternion
from graspnet_affordance.mixtures import DimrothWatson, Girdle, PoseMixture
from graspnet_affordance.mixtures.constraints import (
    UNIT_FACTOR,
    orthonormal_columns,
    pose,
    unit_quaternion,
    unit_tolerance,
)
from graspnet_affordance.mixtures.mixture import _expected_rotation
from graspnet_affordance.mixtures.orientation import axial_second_moment

DTYPES = [torch.float32, torch.float64]
VALIDATE = [True, False]
FAMILIES = ["watson", "girdle", "mixture"]
EPS32 = torch.finfo(torch.float32).eps


def _parameters(family, seed=0):
    """float64 parameters of a batched law: Watson/girdle batch (2, 3), mixture batch (2,) with K = 3."""
    g = torch.Generator().manual_seed(seed)
    dd = {"dtype": torch.float64}
    if family == "watson":
        axis = torch.randn(2, 3, 4, generator=g, **dd)
        return {"axis": axis / axis.norm(dim=-1, keepdim=True),
                "concentration": 0.5 + 30 * torch.rand(2, 3, generator=g, **dd)}  # fmt: skip
    if family == "girdle":
        return {"axes": torch.linalg.qr(torch.randn(2, 3, 4, 2, generator=g, **dd))[0],
                "concentration": 0.5 + 30 * torch.rand(2, 3, generator=g, **dd)}  # fmt: skip
    K = 3
    A = 0.02 * torch.randn(2, K, 3, 3, generator=g, **dd)
    return {
        "log_weights": torch.log_softmax(torch.randn(2, K, generator=g, **dd), -1),
        "mean": 0.1 * torch.randn(2, K, 3, generator=g, **dd),
        "scale_tril": torch.linalg.cholesky(A @ A.mT + 1e-4 * torch.eye(3, **dd)),
        "offset": 0.05 * torch.randn(2, K, 3, generator=g, **dd),
        "girdle": torch.tensor([[False, True, False], [False, False, True]]),
        "axes": torch.linalg.qr(torch.randn(2, K, 4, 2, generator=g, **dd))[0],
        "kappa": 5.0 + 40 * torch.rand(2, K, generator=g, **dd),
    }


def _make(family, params, dtype, validate_args):
    p = {k: (v.to(dtype) if v.is_floating_point() else v) for k, v in params.items()}
    if family == "watson":
        return DimrothWatson(p["axis"], p["concentration"], validate_args=validate_args)
    if family == "girdle":
        return Girdle(p["axes"], p["concentration"], validate_args=validate_args)
    return PoseMixture(*p.values(), validate_args=validate_args)


def _kappa_max(params):
    return float(max(v.max() for k, v in params.items() if k in ("concentration", "kappa")))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("validate_args", VALIDATE)
@pytest.mark.parametrize("family", FAMILIES)
def test_the_usual_user_snippet(family, validate_args, dtype):
    params = _parameters(family)
    d = _make(family, params, dtype, validate_args)
    assert isinstance(d, Distribution) and d._validate_args is validate_args
    batch, event = d.batch_shape, d.event_shape
    assert event == ((7,) if family == "mixture" else (4,))
    assert isinstance(d.support, Constraint) and d.support.event_dim == 1
    g = torch.Generator().manual_seed(1)
    x = d.sample((5,), generator=g)
    assert x.shape == (5,) + batch + event and x.dtype == dtype
    assert bool(d.support.check(x).all())
    lp = d.log_prob(x)
    assert lp.shape == (5,) + batch and lp.dtype == dtype and bool(torch.isfinite(lp).all())
    # the same value in float64 arithmetic: each term (κ s, the normaliser, |z|²/2, log det) rounds at a few
    # eps of its size, at most about κ + |log f| + 10; 64 float32 eps of that
    ref = _make(family, params, torch.float64, False).log_prob(x.double())
    tol = (64 * EPS32 if dtype == torch.float32 else 64 * torch.finfo(torch.float64).eps) * (
        10 + _kappa_max(params) + float(ref.abs().max()))
    torch.testing.assert_close(lp.double(), ref, rtol=0, atol=tol)
    # expand: a view with the validation setting kept, the same densities
    e = d.expand((4,) + batch)
    assert e.batch_shape == (4,) + batch and e._validate_args is validate_args
    xe = x[:, None].expand((5, 4) + batch + event)
    torch.testing.assert_close(e.log_prob(xe)[:, 2], lp, rtol=0, atol=0)
    # broadcast: one value per sample against the whole batch
    x0 = x[(slice(None),) + (slice(0, 1),) * len(batch)]  # (5, 1, ..., event)
    lp0 = d.log_prob(x0)
    assert lp0.shape == (5,) + batch
    torch.testing.assert_close(lp0, d.log_prob(x0.expand(x.shape)), rtol=0, atol=0)
    # Independent: the last batch dimension becomes part of the event
    ind = Independent(d, 1, validate_args=validate_args)
    assert ind.batch_shape == batch[:-1] and ind.event_shape == batch[-1:] + event
    torch.testing.assert_close(ind.log_prob(x), lp.sum(-1), rtol=0, atol=0)
    assert ind.sample((2,)).shape == (2,) + batch + event


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("validate_args", VALIDATE)
@pytest.mark.parametrize("family", FAMILIES)
def test_gradients_with_respect_to_the_parameters(family, validate_args, dtype):
    """float64: ``gradcheck`` (its default tolerances: the functions are smooth, round-off is ~1e-16 / 1e-6);
    float32: finite gradients that agree with the float64 ones to float32 accuracy (relative 1e-3 of the
    largest: the float32 densities' round-off, amplified by their condition)."""
    params = _parameters(family)
    x = _make(family, params, torch.float64, False).sample((3,), generator=torch.Generator().manual_seed(2))
    if family == "mixture":
        names = ["log_weights", "mean", "scale_tril", "offset", "kappa"]

        def f(*values):
            p = dict(params, **dict(zip(names, values, strict=True)))
            p["scale_tril"] = p["scale_tril"].tril()  # perturbing the zeros above the diagonal keeps it a factor
            return PoseMixture(*p.values(), validate_args=validate_args).log_prob(x.to(values[0].dtype))
    else:
        names = ["axis" if family == "watson" else "axes", "concentration"]
        cls = DimrothWatson if family == "watson" else Girdle

        def f(*values):
            return cls(*values, validate_args=validate_args).log_prob(x.to(values[0].dtype))

    inputs64 = tuple(params[n].clone().requires_grad_(True) for n in names)
    if dtype == torch.float64:
        assert torch.autograd.gradcheck(f, inputs64)
    else:
        inputs32 = tuple(v.detach().float().requires_grad_(True) for v in inputs64)
        g32 = torch.autograd.grad(f(*inputs32).sum(), inputs32)
        g64 = torch.autograd.grad(f(*inputs64).sum(), inputs64)
        for a, b in zip(g32, g64, strict=True):
            assert bool(torch.isfinite(a).all())
            torch.testing.assert_close(a.double(), b, rtol=0, atol=1e-3 * float(b.abs().max()))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("validate_args", VALIDATE)
@pytest.mark.parametrize("family", FAMILIES)
def test_mixture_same_family(family, validate_args, dtype):
    """``MixtureSameFamily(Categorical(logits), batched law)``: log_prob is the log-sum-exp over the last batch
    dimension, samples have the right shape and lie in the support."""
    params = _parameters(family)
    d = _make(family, params, dtype, validate_args)
    logits = torch.randn(d.batch_shape, generator=torch.Generator().manual_seed(3), dtype=dtype)
    mix = MixtureSameFamily(Categorical(logits=logits), d, validate_args=validate_args)
    x = mix.sample((6,))
    assert x.shape == (6,) + d.batch_shape[:-1] + d.event_shape and bool(d.support.check(x).all())
    want = torch.logsumexp(torch.log_softmax(logits, -1) + d.log_prob(x.unsqueeze(-1 - len(d.event_shape))), -1)
    tol = 16 * torch.finfo(dtype).eps * float(want.abs().max())  # a log-sum-exp of the same terms, in another order
    torch.testing.assert_close(mix.log_prob(x), want, rtol=0, atol=tol)


def _off_unit(x, family, scale):
    y = x.clone()
    if family == "mixture":
        y[..., 3:] = y[..., 3:] * scale
    else:
        y = y * scale
    return y


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("family", FAMILIES)
def test_invalid_samples_raise_only_with_validation(family, dtype):
    params = _parameters(family)
    x = _make(family, params, dtype, False).sample((4,), generator=torch.Generator().manual_seed(4))
    tol = unit_tolerance(dtype)
    bad = _off_unit(x, family, 1.0 + 4 * tol)  # norms 1 + 4 tol: outside
    near = _off_unit(x, family, 1.0 + 0.25 * tol)  # inside (within the sample's own few eps)
    checked, unchecked = _make(family, params, dtype, True), _make(family, params, dtype, False)
    with pytest.raises(ValueError, match="support"):
        checked.log_prob(bad)
    assert checked.log_prob(near).shape == (4,) + checked.batch_shape
    assert bool(torch.isfinite(unchecked.log_prob(bad)).all())  # no check: a value, as before
    with pytest.raises(ValueError, match="support"):
        checked.expand((2,) + checked.batch_shape).log_prob(bad[:, None])  # expand keeps the validation
    if family == "mixture":
        nan = x.clone()
        nan[0, 0, 1] = math.nan  # a position that is not a number
        with pytest.raises(ValueError, match="support"):
            checked.log_prob(nan)
    with pytest.raises(ValueError):  # a value of the wrong event size, whatever the validation
        unchecked.log_prob(x[..., :-1])


@pytest.mark.parametrize("dtype", DTYPES)
def test_invalid_parameters_raise_only_with_validation(dtype):
    dd = {"dtype": dtype}
    u = torch.tensor([1.0, 1e-3, 0.0, 0.0], **dd)  # |u| − 1 = 5e-7, below the tolerance (7.6e-6): inside
    DimrothWatson(u, 1.0, validate_args=True)
    cases = [
        lambda v: DimrothWatson(torch.tensor([1.0, 0.01, 0, 0], **dd), 1.0, validate_args=v),  # |u| = 1 + 5e-5
        lambda v: DimrothWatson(torch.tensor([1.0, 0, 0, 0], **dd), -1.0, validate_args=v),
        lambda v: Girdle(torch.eye(4, 2, **dd) + 1e-3, 1.0, validate_args=v),
    ]
    params = _parameters("mixture")
    for name, change in (("kappa", lambda t: -t), ("scale_tril", lambda t: t + 0.01 * torch.ones(3, 3).triu(1)),
                         ("axes", lambda t: 1.01 * t)):  # fmt: skip
        bad = dict(params, **{name: change(params[name])})
        cases.append(lambda v, b=bad: _make("mixture", b, dtype, v))
    for case in cases:
        with pytest.raises(ValueError, match="Expected parameter"):
            case(True)
        case(False)  # not checked


def test_old_validate_keyword_is_a_deprecated_alias():
    p = _parameters("mixture")
    with pytest.warns(DeprecationWarning, match="validate_args"):
        m = PoseMixture(*p.values(), validate=False)
    assert m._validate_args is False
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert PoseMixture(*p.values(), validate_args=True)._validate_args is True
    kappa = -p["kappa"]
    with pytest.warns(DeprecationWarning), pytest.raises(ValueError, match="kappa"):
        PoseMixture(*dict(p, kappa=kappa).values(), validate=True)


@pytest.mark.parametrize("family", FAMILIES)
def test_lower_precision_values_are_promoted(family):
    params = _parameters(family)
    d64, d32 = _make(family, params, torch.float64, True), _make(family, params, torch.float32, True)
    x32 = d32.sample((5,), generator=torch.Generator().manual_seed(5))
    lp = d64.log_prob(x32)  # float32 value, float64 law: promoted (an exact cast), no error
    assert lp.dtype == torch.float64
    torch.testing.assert_close(lp, d64.log_prob(x32.double()), rtol=0, atol=0)
    lp_up = d32.log_prob(x32.double())  # float64 value on a float32 law: computed in float64 too
    assert lp_up.dtype == torch.float64
    ref = d32.log_prob(x32).double()
    torch.testing.assert_close(lp_up, ref, rtol=0, atol=64 * EPS32 * (10 + _kappa_max(params) + float(ref.abs().max())))


def test_unit_tolerance_accepts_float32_normalised_values_in_float64():
    """A torch-normalised float32 axis cast to float64 is off unit norm by a few float32 eps (issue: 5e-8);
    the tolerance is 64 float32 eps for float64 too, and refuses a value off by 1e-4."""
    assert unit_tolerance(torch.float64) == unit_tolerance(torch.float32) == UNIT_FACTOR * EPS32
    g = torch.Generator().manual_seed(6)
    a32 = torch.nn.functional.normalize(torch.randn(1000, 4, generator=g) * 100, dim=-1)
    a64 = a32.double()
    err = float((a64.norm(dim=-1) - 1).abs().max())
    assert 1e-9 < err < unit_tolerance(torch.float64)  # not float64-exact, but inside the stated tolerance
    d = DimrothWatson(a64, 3.0, validate_args=True)
    assert bool(torch.isfinite(d.log_prob(a64)).all())
    assert bool(unit_quaternion.check(a64).all()) and not bool(unit_quaternion.check(a64 * (1 + 1e-4)).any())
    U = torch.linalg.qr(torch.randn(4, 2, generator=g))[0].double()  # float32 QR, cast
    assert bool(orthonormal_columns.check(U)) and not bool(orthonormal_columns.check(U * (1 + 1e-4)))
    assert bool(pose.check(torch.cat((torch.zeros(3, dtype=torch.float64), a64[0]))))
    assert not bool(pose.check(torch.zeros(6)))  # wrong length: outside


def test_expected_rotation_is_the_rotation_of_a_pure_second_moment():
    q = random_quaternion(50, torch.Generator().manual_seed(7), dtype=torch.float64)
    M = q[:, :, None] * q[:, None, :]
    eps = torch.finfo(torch.float64).eps
    torch.testing.assert_close(_expected_rotation(M), quat_to_matrix(q), rtol=0, atol=16 * eps)


def _second_moment_check(q, M, w=None):
    """|mean(q qᵀ) − M| within 5 standard errors entrywise; returns the Frobenius norm of those errors."""
    outer = q[:, :, None] * q[:, None, :]
    n = q.shape[0]
    se = outer.std(0) / math.sqrt(n)
    assert bool(((outer.mean(0) - M).abs() <= 5 * se + 1e-12).all())
    return float(se.square().sum().sqrt())


def _assert_axis_near(mean_axis, q, M, se_f):
    """The sample scatter's top eigenvector is within the Davis-Kahan bound sin θ ≤ 2 ‖E‖ / gap of the mean
    axis, with ‖E‖ taken as 5 standard errors (Frobenius) of the scatter."""
    lam = torch.linalg.eigvalsh(M)
    gap = float(lam[-1] - lam[-2])
    assert gap > 20 * se_f  # the comparison means something
    top = torch.linalg.eigh((q.T @ q) / q.shape[0])[1][:, -1]
    sin = math.sqrt(max(0.0, 1 - float(top @ mean_axis) ** 2))
    assert sin <= 2 * 5 * se_f / gap


@pytest.mark.parametrize("dtype", DTYPES)
def test_watson_mean_and_mode_against_monte_carlo(dtype):
    params = _parameters("watson")
    d = _make("watson", params, dtype, True)
    n = 20_000
    x = d.sample((n,), generator=torch.Generator().manual_seed(8)).double()
    mean = d.mean.double()
    assert d.mean.shape == (2, 3, 4) and d.mean.dtype == dtype
    torch.testing.assert_close(d.mode, d.mean, rtol=0, atol=0)
    for i in range(2):
        for j in range(3):
            u = params["axis"][i, j]
            assert abs(float(mean[i, j] @ u)) == pytest.approx(1.0, abs=8 * torch.finfo(dtype).eps)
            assert float(mean[i, j][(mean[i, j] != 0).nonzero()[0]]) > 0  # canonical sign
            M = axial_second_moment(torch.stack((u, torch.zeros(4, dtype=u.dtype)), -1),
                                    params["concentration"][i, j], torch.tensor(False))  # fmt: skip
            se_f = _second_moment_check(x[:, i, j], M)
            _assert_axis_near(mean[i, j], x[:, i, j], M, se_f)
    uniform = DimrothWatson(params["axis"].to(dtype), torch.zeros(2, 3, dtype=dtype))
    assert bool(uniform.mean.isnan().all()) and bool(uniform.mode.isnan().all())


@pytest.mark.parametrize("dtype", DTYPES)
def test_girdle_second_moment_against_monte_carlo_and_its_mode_is_not_unique(dtype):
    params = _parameters("girdle")
    d = _make("girdle", params, dtype, True)
    x = d.sample((20_000,), generator=torch.Generator().manual_seed(9)).double()
    for i in range(2):
        for j in range(3):
            M = axial_second_moment(params["axes"][i, j], params["concentration"][i, j], torch.tensor(True))
            _second_moment_check(x[:, i, j], M)
    assert d.mean.shape == d.mode.shape == (2, 3, 4) and d.mean.dtype == dtype
    assert bool(d.mean.isnan().all()) and bool(d.mode.isnan().all())


@pytest.mark.parametrize("dtype", DTYPES)
def test_pose_mixture_mean_against_monte_carlo(dtype):
    """Position: ``E[p] = Σ π_k (μ_k − E_k[R] o_k)`` against the sample mean (5 standard errors); quaternion: the
    closed-form mixture second moment against the sample scatter (5 SE entrywise) and its top eigenvector
    against the sample's (Davis-Kahan with 5 SE)."""
    params = _parameters("mixture")
    m = _make("mixture", params, dtype, True)
    n = 40_000
    x = m.sample((n,), generator=torch.Generator().manual_seed(10)).double()
    mean = m.mean
    assert mean.shape == (2, 7) and mean.dtype == dtype
    w = params["log_weights"].exp()
    for b in range(2):
        p, q = x[:, b, :3], x[:, b, 3:]
        se = p.std(0) / math.sqrt(n)
        assert bool(((p.mean(0) - mean[b, :3].double()).abs() <= 5 * se).all())
        Mk = axial_second_moment(params["axes"][b], params["kappa"][b], params["girdle"][b])
        M = (w[b, :, None, None] * Mk).sum(0)
        se_f = _second_moment_check(q, M)
        _assert_axis_near(mean[b, 3:].double(), q, M, se_f)
    # the offsets matter: without the E[R] o term the position mean is off by many standard errors
    plain = (w[..., None] * params["mean"]).sum(-2)
    assert float((plain - x[..., :3].mean(0)).abs().max()) > 20 * float(x[..., :3].std(0).max()) / math.sqrt(n)


def test_pose_mixture_mean_without_orientation_or_with_a_single_girdle():
    p = _parameters("mixture")
    m = PoseMixture(*p.values(), orientation=False, offsets=False)
    mean = m.mean
    torch.testing.assert_close(mean[:, :3], (p["log_weights"].exp()[..., None] * p["mean"]).sum(-2), rtol=0,
                               atol=16 * torch.finfo(torch.float64).eps)  # fmt: skip
    assert bool(mean[:, 3:].isnan().all())  # uniform orientations: no mean axis
    one = {k: v[:, 1:2] for k, v in p.items()}  # component 1: a girdle in element 0, Watson in element 1
    one["log_weights"] = torch.zeros(2, 1, dtype=torch.float64)
    mean = PoseMixture(*one.values()).mean
    assert bool(mean[0, 3:].isnan().all()) and not bool(mean[1, 3:].isnan().any())
    # inactive components (weight 0) do not count, whatever their parameters
    q = dict(p)
    dead = torch.tensor([False, False, True])
    q["log_weights"] = torch.log_softmax(p["log_weights"].masked_fill(dead, -math.inf), -1)
    q["mean"] = p["mean"].clone()
    q["mean"][:, 2] = 1e6
    assert float(PoseMixture(*q.values()).mean[:, :3].abs().max()) < 1.0
