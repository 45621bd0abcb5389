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

EPS = torch.finfo(torch.float64).eps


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
                lg = st.multivariate_normal(m.component_means[b, k].numpy(), L @ L.T).logpdf(c)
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
    got = m.pose_log_prob(p, q)
    assert got.shape == (2, 6)
    # Round-off relative to the largest component log-joint X (~300: the quadratic forms of far components;
    # both sides take a few dozen operations): 64 eps (1 + X). A wrong term is off by O(1) or more.
    joint = m.log_joint(p, q)
    X = float(joint[torch.isfinite(joint)].abs().max())
    np.testing.assert_allclose(got.numpy(), _reference_log_prob(m, p, q), rtol=0, atol=64 * EPS * (1 + X))
    r = m.responsibilities(p, q)
    assert r.shape == (2, 6, 3)
    torch.testing.assert_close(r.sum(-1), torch.ones(2, 6, dtype=torch.float64), rtol=0, atol=64 * EPS)  # K terms
    assert (r[..., -1] == 0).all()


def test_broadcasting_and_differentiability():
    m = _random_mixture(batch=(2,))
    g = torch.Generator().manual_seed(2)
    p = (torch.randn(5, 3, generator=g, dtype=torch.float64) * 0.1).requires_grad_()
    q = random_quaternion(5, g, dtype=torch.float64).requires_grad_()
    out = m.pose_log_prob(p, q)  # (5,) samples against batch (2,) -> (2, 5)
    assert out.shape == (2, 5)
    torch.autograd.gradcheck(lambda a, b: m.pose_log_prob(a, b), (p, q))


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
    assert torch.equal(m.pose_log_prob(p, q), m2.pose_log_prob(p, q))  # the same program on the same numbers
    sel = m.select(1)
    assert sel.batch_shape == ()
    # One element is another batch (vectorised exp and log treat its shorter arrays with other code paths):
    # equal up to round-off of the component log-joints.
    joint = m.log_joint(p, q)
    X = float(joint[torch.isfinite(joint)].abs().max())
    torch.testing.assert_close(sel.pose_log_prob(p[1], q[1]), m.pose_log_prob(p, q)[1], rtol=0, atol=64 * EPS * (1 + X))


def test_sample_statistics_match_components():
    m = _random_mixture(batch=(), K=3, seed=4)
    n = 20000
    p, q = m.sample_poses(n, generator=torch.Generator().manual_seed(5))
    assert p.shape == (n, 3) and q.shape == (n, 4)
    # E[responsibility of k] = w_k: the mean responsibilities match the weights to 5 standard errors
    w = m.log_weights.exp()
    resp = m.responsibilities(p, q)
    se = resp.std(0) / math.sqrt(n)
    assert ((resp.mean(0) - w).abs() <= 5 * se + 64 * EPS).all()
    # per component: the grasp centres p + R(q) o_k are N(μ_k, Σ_k) (moments vs planted values)
    one = m.select(...)
    for k in range(2):
        single = PoseMixture(torch.zeros(1, dtype=torch.float64), *(getattr(one, n)[k : k + 1] for n in
                             ("component_means", "scale_tril", "offset", "girdle", "axes", "kappa")))  # fmt: skip
        pk, qk = single.sample_poses(n, generator=torch.Generator().manual_seed(7 + k))
        c = pk + (quat_to_matrix(qk) @ single.offset[0])
        cov = single.scale_tril[0] @ single.scale_tril[0].T
        # 5 standard errors: sqrt(S_ii / n) for the mean, sqrt((S_ii S_jj + S_ij^2) / n) for the covariance
        d = cov.diagonal()
        assert ((c.mean(0) - single.component_means[0]).abs() <= 5 * (d / n).sqrt()).all()
        se_cov = ((d[:, None] * d[None] + cov**2) / n).sqrt()
        assert ((torch.cov(c.T) - cov).abs() <= 5 * se_cov).all()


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
        m.pose_log_prob(torch.zeros(2, 5, 2), torch.zeros(2, 5, 4))
    with pytest.raises(ValueError, match="differ"):
        m.pose_log_prob(torch.zeros(2, 5, 3), torch.zeros(2, 4, 4))
    with pytest.raises(ValueError, match="mean"):
        PoseMixture(torch.zeros(3), torch.zeros(2, 3), torch.eye(3).expand(3, 3, 3))
