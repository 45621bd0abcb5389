"""PoseMixture densities against a scipy reference, persistence, sampling, parameter counts."""

import io
import math

import numpy as np
import pytest
import scipy.special as sp
import scipy.stats as st
import torch

from graspnet_affordance.geometry import quat_to_matrix, random_quaternion
from graspnet_affordance.mixtures import PoseMixture


def _random_mixture(batch=(2,), K=3, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    A = torch.randn(batch + (K, 3, 3), generator=g, dtype=dtype) * 0.02
    cov = A @ A.mT + 1e-4 * torch.eye(3, dtype=dtype)
    lw = torch.log_softmax(torch.randn(batch + (K,), generator=g, dtype=dtype), -1)
    lw[..., -1] = -math.inf  # a padded component
    lw = torch.log_softmax(lw, -1)
    return PoseMixture(
        lw,
        torch.randn(batch + (K, 3), generator=g, dtype=dtype) * 0.1,
        torch.linalg.cholesky(cov),
        torch.randn(batch + (K, 3), generator=g, dtype=dtype) * 0.05,
        torch.rand(batch + (K,), generator=g) < 0.5,
        torch.linalg.qr(torch.randn(batch + (K, 4, 2), generator=g, dtype=dtype))[0],
        torch.rand(batch + (K,), generator=g, dtype=dtype) * 50,
    )


def _reference_log_prob(m, p, q):
    """Brute force with scipy: per sample and component, no feature tricks."""
    out = np.zeros(p.shape[:-1])
    for b in range(p.shape[0]):
        for n in range(p.shape[1]):
            terms = []
            R = quat_to_matrix(q[b, n]).numpy()
            for k in range(m.num_components):
                lw = float(m.log_weights[b, k])
                if not math.isfinite(lw):
                    continue
                c = p[b, n].numpy() + R @ m.offset[b, k].numpy()
                L = m.scale_tril[b, k].numpy()
                lg = st.multivariate_normal(m.mean[b, k].numpy(), L @ L.T).logpdf(c)
                a = m.axes[b, k].numpy()
                kap = float(m.kappa[b, k])
                x = q[b, n].numpy()
                if bool(m.girdle[b, k]):
                    lo = kap * ((a.T @ x) ** 2).sum() - math.log(math.expm1(kap) / kap)
                else:
                    lo = kap * (a[:, 0] @ x) ** 2 - math.log(sp.hyp1f1(0.5, 2.0, kap))
                terms.append(lw + lg + lo)
            out[b, n] = sp.logsumexp(terms)
    return out


def test_log_prob_matches_scipy_reference():
    m = _random_mixture()
    g = torch.Generator().manual_seed(1)
    p = torch.randn(2, 6, 3, generator=g, dtype=torch.float64) * 0.1
    q = random_quaternion((2, 6), g, dtype=torch.float64)
    got = m.log_prob(p, q)
    assert got.shape == (2, 6)
    np.testing.assert_allclose(got.numpy(), _reference_log_prob(m, p, q), rtol=1e-9, atol=1e-9)
    r = m.responsibilities(p, q)
    assert r.shape == (2, 6, 3) and torch.allclose(r.sum(-1), torch.ones(2, 6, dtype=torch.float64))
    assert (r[..., -1] == 0).all()


def test_broadcasting_and_differentiability():
    m = _random_mixture(batch=(2,))
    g = torch.Generator().manual_seed(2)
    p = (torch.randn(5, 3, generator=g, dtype=torch.float64) * 0.1).requires_grad_()
    q = random_quaternion(5, g, dtype=torch.float64).requires_grad_()
    out = m.log_prob(p, q)  # (5,) samples against batch (2,) -> (2, 5)
    assert out.shape == (2, 5)
    torch.autograd.gradcheck(lambda a, b: m.log_prob(a, b), (p, q))


def test_state_dict_round_trip_weights_only():
    m = _random_mixture(batch=(3,), K=4)
    m.offsets = False
    buf = io.BytesIO()
    torch.save(m.state_dict(), buf)
    buf.seek(0)
    m2 = PoseMixture.from_state_dict(torch.load(buf, weights_only=True))
    assert m2.offsets is False and m2.orientation is True
    g = torch.Generator().manual_seed(3)
    p, q = torch.randn(3, 4, 3, generator=g, dtype=torch.float64), random_quaternion((3, 4), g, dtype=torch.float64)
    assert torch.equal(m.log_prob(p, q), m2.log_prob(p, q))
    sel = m.select(1)
    assert sel.batch_shape == () and torch.equal(sel.log_prob(p[1], q[1]), m.log_prob(p, q)[1])


def test_sample_statistics_match_components():
    m = _random_mixture(batch=(), K=3, seed=4)
    p, q = m.sample(20000, generator=torch.Generator().manual_seed(5))
    assert p.shape == (20000, 3) and q.shape == (20000, 4)
    # assign each sample to its generating component via the responsibilities: weights match
    w = m.log_weights.exp()
    share = m.responsibilities(p, q).mean(0)
    assert torch.allclose(share, w, atol=0.02)
    # per component: the grasp centres p + R(q) o_k are N(μ_k, Σ_k) (moments vs planted values)
    one = m.select(...)
    for k in range(2):
        single = PoseMixture(torch.zeros(1, dtype=torch.float64), *(getattr(one, n)[k : k + 1] for n in
                             ("mean", "scale_tril", "offset", "girdle", "axes", "kappa")))  # fmt: skip
        pk, qk = single.sample(20000, generator=torch.Generator().manual_seed(7 + k))
        c = pk + (quat_to_matrix(qk) @ single.offset[0])
        cov = single.scale_tril[0] @ single.scale_tril[0].T
        assert torch.allclose(c.mean(0), single.mean[0], atol=4 * cov.diagonal().max().sqrt() / 100)
        assert torch.allclose(torch.cov(c.T), cov, atol=0.05 * cov.diagonal().max())


def test_num_parameters():
    m = _random_mixture(batch=(2,), K=3)
    active = m.active().sum(-1)
    per = 9 + 3 + torch.where(m.girdle, 5, 4)
    expect = (per * m.active()).sum(-1) + active - 1
    assert torch.equal(m.num_parameters(), expect.double())
    m.orientation, m.offsets = False, False
    assert torch.equal(m.num_parameters(), (10 * active - 1).double())  # full-covariance GMM count


def test_shape_validation():
    m = _random_mixture()
    with pytest.raises(ValueError, match="p"):
        m.log_prob(torch.zeros(2, 5, 2), torch.zeros(2, 5, 4))
    with pytest.raises(ValueError, match="differ"):
        m.log_prob(torch.zeros(2, 5, 3), torch.zeros(2, 4, 4))
    with pytest.raises(ValueError, match="mean"):
        PoseMixture(torch.zeros(3), torch.zeros(2, 3), torch.eye(3).expand(3, 3, 3))
