"""ObjectAligner recovers planted transforms (Eq. 5.1); fast density equals PoseMixture's."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from scipy.special import hyp1f1

from graspnet_affordance.categorize import (
    ObjectAligner,
    align_to_mixture,
    apply_alignment,
    mixture_log_prob_fn,
    stack_mixtures,
)
from graspnet_affordance.geometry import quat_angle, random_quaternion
from graspnet_affordance.mixtures import PoseMixture

EPS = torch.finfo(torch.float64).eps


class GaussWatson:
    """Closed-form test density: sum_k w_k N(p + R(q) o_k; mu_k, sigma^2 I) Watson(q; u_k, kappa).

    Written with numpy-built rotation matrices and scipy's 1F1 normaliser,
    independently of the package (w.r.t. the normalised uniform measure on S^3).
    """

    def __init__(self, mu, offset, u, sigma, kappa):
        self.mu, self.offset, self.u, self.sigma, self.kappa = mu, offset, u, sigma, kappa
        self.lognorm = math.log(hyp1f1(0.5, 2.0, kappa))

    def log_prob(self, p, q):
        w, x, y, z = q.unbind(-1)
        R = torch.stack(
            (w*w + x*x - y*y - z*z, 2*(x*y - w*z), 2*(x*z + w*y),
             2*(x*y + w*z), w*w - x*x + y*y - z*z, 2*(y*z - w*x),
             2*(x*z - w*y), 2*(y*z + w*x), w*w - x*x - y*y + z*z), -1,
        ).unflatten(-1, (3, 3))  # fmt: skip
        centre = p.unsqueeze(-2) + torch.einsum("...ij,...kj->...ki", R, self.offset)
        lg = -0.5 * ((centre - self.mu) ** 2).sum(-1) / self.sigma**2
        lg = lg - 3 * math.log(self.sigma) - 1.5 * math.log(2 * math.pi)
        lw = self.kappa * (q.unsqueeze(-2) * self.u).sum(-1) ** 2 - self.lognorm
        K = self.mu.shape[-2]
        return torch.logsumexp(lg + lw, -1) - math.log(K)


def planted_problem(rng, B, N, dtype):
    """B models with their own samples in frame 1, and the samples mapped into frame 2."""
    K = 8
    mu = torch.tensor(rng.uniform(-0.1, 0.1, (B, 1, K, 3)), dtype=dtype)
    offset = torch.tensor(rng.normal(0, 0.03, (B, 1, K, 3)), dtype=dtype)
    u = Rotation.random(B * K, random_state=rng).as_quat(scalar_first=True)
    u = torch.tensor(u, dtype=dtype).reshape(B, 1, K, 4)
    sigma, kappa = 0.006, 40.0
    model = GaussWatson(mu, offset, u, sigma, kappa)
    comp = rng.integers(0, K, (B, N))
    idx = np.arange(B)[:, None]
    q1 = u[idx, 0, comp].numpy() + rng.normal(0, 1 / math.sqrt(2 * kappa), (B, N, 4))
    q1 /= np.linalg.norm(q1, axis=-1, keepdims=True)
    rot1 = Rotation.from_quat(q1.reshape(-1, 4), scalar_first=True)
    centre = mu[idx, 0, comp].numpy() + rng.normal(0, sigma, (B, N, 3))
    p1 = centre - rot1.apply(offset[idx, 0, comp].numpy().reshape(-1, 3)).reshape(B, N, 3)
    # Planted transform: y = Rr^T S Rr (R p2 + t), inverted with scipy/numpy to make frame-2 data.
    R12, Rr = Rotation.random(B, random_state=rng), Rotation.random(B, random_state=rng)
    t = rng.uniform(-0.3, 0.3, (B, 3))
    s = rng.uniform(0.6, 1.7, (B, 3))
    A = np.einsum("bji,bj,bjk->bik", Rr.as_matrix(), s, Rr.as_matrix())
    p2 = np.einsum("bji,bnj->bni", R12.as_matrix(), np.einsum("bij,bnj->bni", np.linalg.inv(A), p1) - t[:, None])
    q2 = np.stack([(R12[b].inv() * Rotation.from_quat(q1[b], scalar_first=True)).as_quat(scalar_first=True)
                   for b in range(B)])  # fmt: skip
    T = lambda x: torch.tensor(x, dtype=dtype)  # noqa: E731
    return model, T(p1), T(q1), T(p2), T(q2), T(R12.as_quat(scalar_first=True)), T(t), T(A)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_recovers_planted_transform(dtype):
    rng = np.random.default_rng(3)
    model, p1, q1, p2, q2, rot, t, A = planted_problem(rng, B=3, N=240, dtype=dtype)
    found = ObjectAligner(n_starts=32, steps=80, explore_steps=20, keep=4)(
        model.log_prob, p2, q2, target_centroid=p1.mean(-2)
    )
    L_true = model.log_prob(p1, q1).mean(-1)
    assert found.log_likelihood.dtype == dtype
    assert bool((found.log_likelihood > L_true - 0.02).all()), (found.log_likelihood, L_true)
    assert float(torch.rad2deg(quat_angle(found.rotation, rot)).max()) < 3.0
    _, R_, S_ = found.matrices()
    A_found = R_[..., :3, :3].transpose(-1, -2) @ S_[..., :3, :3] @ R_[..., :3, :3]
    # The scaling is a finite-sample ML estimate (240 samples, 6 mm spreads): a few percent.
    assert float((A_found - A).abs().max()) < 0.1
    # The mapped samples land on frame 1's samples (millimetres).
    err = (found.apply(p2, q2)[0] - p1).norm(dim=-1)
    assert float(err.mean()) < 0.004 and float(err.max()) < 0.015


def test_the_search_under_a_callers_no_grad_is_the_search_without():
    """The search differentiates its own objective, so a caller's ``torch.no_grad`` (Lightning's predict and
    test loops run under it) changes nothing: the same steps, bit for bit."""
    rng = np.random.default_rng(4)
    model, p1, q1, p2, q2, *_ = planted_problem(rng, B=2, N=60, dtype=torch.float64)
    aligner = ObjectAligner(n_starts=8, steps=20, explore_steps=5, keep=2)
    torch.manual_seed(0)
    free = aligner(model.log_prob, p2, q2, target_centroid=p1.mean(-2))
    torch.manual_seed(0)
    with torch.no_grad():
        held = aligner(model.log_prob, p2, q2, target_centroid=p1.mean(-2))
    assert torch.equal(held.log_likelihood, free.log_likelihood) and torch.equal(held.rotation, free.rotation)
    assert bool((free.log_likelihood > model.log_prob(p2, q2).mean(-1)).all())  # the search moved


def test_scales_stay_in_bounds():
    rng = np.random.default_rng(0)
    model, p1, q1, p2, q2, *_ = planted_problem(rng, B=2, N=60, dtype=torch.float64)
    aligner = ObjectAligner(n_starts=8, steps=60, explore_steps=0)
    found = aligner(model.log_prob, 4.0 * p2, q2, target_centroid=p1.mean(-2))  # would need s = 1/4
    # s = 0.5 * 4 ** sigmoid(z): in the bounds up to the rounding of one power (an ulp or two of 2).
    slack = 8 * EPS * 2.0
    assert bool(((found.scales >= 0.5 - slack) & (found.scales <= 2.0 + slack)).all())
    assert float(found.scales.mean()) < 0.75  # shrinking as far as the bounds allow helps


def test_apply_alignment_and_matrices_against_numpy():
    rng = np.random.default_rng(1)
    rot = torch.tensor(Rotation.random(3, random_state=rng).as_quat(scalar_first=True))
    r = torch.tensor(Rotation.random(3, random_state=rng).as_quat(scalar_first=True))
    t, s = torch.tensor(rng.normal(size=(3, 3))), torch.tensor(rng.uniform(0.5, 2, (3, 3)))
    p, q = torch.tensor(rng.normal(size=(3, 5, 3))), random_quaternion((3, 5), dtype=torch.float64)
    y, qy = apply_alignment(p, q, rot, t, r, s)
    # Round-off of two rotations, a translation and a scaling is relative to |s| (|p| + |t|) (~10 here).
    scale = float(s.max() * (p.norm(dim=-1).max() + t.norm(dim=-1).max()))
    Rq = Rotation.from_quat(rot.numpy(), scalar_first=True).as_matrix()
    Rr = Rotation.from_quat(r.numpy(), scalar_first=True).as_matrix()
    A = np.einsum("bji,bj,bjk->bik", Rr, s.numpy(), Rr)
    expect = np.einsum("bij,bnj->bni", A, np.einsum("bij,bnj->bni", Rq, p.numpy()) + t.numpy()[:, None])
    np.testing.assert_allclose(y.numpy(), expect, rtol=0, atol=64 * EPS * scale)
    for b in range(3):
        e = Rotation.from_quat(rot[b].numpy(), scalar_first=True) * Rotation.from_quat(q[b].numpy(), scalar_first=True)
        # A product of unit quaternions (a few eps per component); the angle is about twice that.
        assert float(quat_angle(qy[b], torch.tensor(e.as_quat(scalar_first=True))).max()) < 128 * EPS
    from graspnet_affordance.categorize import Alignment

    T, R4, S4 = Alignment(rot, t, r, s, torch.zeros(3)).matrices()
    h = torch.cat((p, torch.ones_like(p[..., :1])), -1)
    via = ((R4.transpose(-1, -2) @ S4 @ R4 @ T).unsqueeze(1) @ h.unsqueeze(-1)).squeeze(-1)[..., :3]
    np.testing.assert_allclose(via.numpy(), expect, rtol=0, atol=64 * EPS * scale)


def random_mixture(K, gen, dtype=torch.float64):
    g = torch.randn
    m = g(K, 3, 3, generator=gen, dtype=dtype)
    L = torch.linalg.cholesky(torch.eye(3, dtype=dtype) * 1e-4 + 1e-4 * m @ m.mT)
    axes = torch.linalg.qr(g(K, 4, 2, generator=gen, dtype=dtype))[0]
    return PoseMixture(
        torch.log_softmax(g(K, generator=gen, dtype=dtype), -1), 0.05 * g(K, 3, generator=gen, dtype=dtype), L,
        0.03 * g(K, 3, generator=gen, dtype=dtype), torch.rand(K, generator=gen) < 0.5, axes,
        20 * torch.rand(K, generator=gen, dtype=dtype),
    )  # fmt: skip


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_fast_density_equals_pose_mixture_and_stacking_pads(dtype):
    gen = torch.Generator().manual_seed(0)
    mixtures = [random_mixture(K, gen).to(dtype) for K in (2, 5, 3)]
    stacked = stack_mixtures(mixtures)
    assert stacked.log_weights.shape == (3, 5)
    p = (0.05 * torch.randn(4, 3, 20, 3, generator=gen, dtype=torch.float64)).to(dtype).requires_grad_(True)
    q = random_quaternion((4, 3, 20), generator=gen, dtype=torch.float64).to(dtype).requires_grad_(True)
    fast, ref = mixture_log_prob_fn(stacked)(p, q), stacked.pose_log_prob(p, q)
    # The two evaluators sum the same terms in other orders: their round-off is relative to the largest
    # component log-joint X (~300 here: far components, whose quadratic forms cancel least), ~30
    # operations deep, so 64 eps (1 + X).
    joint = stacked.log_joint(p, q)  # (4, 3, 20, 5), -inf for padded components
    live = torch.isfinite(joint)
    X = float(joint.detach()[live].abs().max())
    eps = torch.finfo(dtype).eps
    torch.testing.assert_close(fast, ref, rtol=0, atol=64 * eps * (1 + X))
    for b, m in enumerate(mixtures):  # padding changes nothing (components of weight 0 add exact zeros)
        torch.testing.assert_close(ref[:, b], m.pose_log_prob(p[:, b], q[:, b]), rtol=0, atol=64 * eps * (1 + X))
    # The gradient of a logsumexp is sum_k r_k grad x_k with r_k = exp(x_k - logsumexp): a round-off of
    # eps X in the log-joints moves each r_k by that relative amount, and the gradient by up to it times
    # the largest component gradient G. (A wrong term in either gradient is off by O(G).)
    G = 0.0
    for k in range(joint.shape[-1]):
        for g in torch.autograd.grad(joint[..., k].masked_fill(~live[..., k], 0.0).sum(), (p, q), retain_graph=True):
            G = max(G, float(g.abs().max()))
    g_fast = torch.autograd.grad(fast.sum(), (p, q))
    g_ref = torch.autograd.grad(ref.sum(), (p, q))
    for a, b in zip(g_fast, g_ref, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=64 * eps * (1 + X) * G)


def test_align_to_pose_mixture_recovers_rigid_transform():
    gen = torch.Generator().manual_seed(4)
    base = random_mixture(4, gen)
    model = stack_mixtures([base, base])  # batch (2,)
    p1, q1 = model.sample_poses(300, generator=gen)  # (2, N, 3)
    rng = np.random.default_rng(4)
    R12 = Rotation.random(2, random_state=rng)
    t = rng.uniform(-0.2, 0.2, (2, 3))
    p2 = np.einsum("bji,bnj->bni", R12.as_matrix(), p1.numpy() - t[:, None])
    q2 = np.stack([(R12[b].inv() * Rotation.from_quat(q1[b].numpy(), scalar_first=True)).as_quat(scalar_first=True)
                   for b in range(2)])  # fmt: skip
    found = align_to_mixture(model, torch.tensor(p2), torch.tensor(q2), target_centroid=p1.mean(-2))
    assert float(torch.rad2deg(quat_angle(found.rotation, torch.tensor(R12.as_quat(scalar_first=True)))).max()) < 6.0
    assert bool((found.log_likelihood >= model.pose_log_prob(p1, q1).mean(-1) - 0.02).all())


def test_bad_shapes_raise():
    al = ObjectAligner(n_starts=2, steps=1)
    f = lambda p, q: p.sum(-1)  # noqa: E731
    with pytest.raises(ValueError, match="p: expected"):
        al(f, torch.zeros(3), torch.zeros(4))
    with pytest.raises(ValueError, match="q: expected"):
        al(f, torch.zeros(2, 3, 3), torch.zeros(2, 3, 3))
    with pytest.raises(ValueError, match="target_centroid"):
        al(f, torch.zeros(2, 3, 3), torch.zeros(2, 3, 4), target_centroid=torch.zeros(3))
    with pytest.raises(ValueError, match="scale_bounds"):
        ObjectAligner(scale_bounds=(1.5, 2.0))
