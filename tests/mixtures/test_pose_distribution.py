"""PoseMixture as a torch.distributions.Distribution (event_shape (7,)) and TrainablePoseMixture."""

import math

import pytest
import torch
from torch.distributions import Categorical, MixtureSameFamily, MultivariateNormal

from graspnet_affordance.geometry import quat_to_matrix, random_quaternion
from graspnet_affordance.mixtures import DimrothWatson, Girdle, PoseMixture, TrainablePoseMixture
from graspnet_affordance.mixtures.orientation import girdle_mean_resultant, watson_mean_resultant

EPS = torch.finfo(torch.float64).eps


def _mixture(batch=(2,), K=3, seed=0, offsets=True, orientation=True, kappa=50.0):
    g = torch.Generator().manual_seed(seed)
    dd = {"dtype": torch.float64}
    A = torch.randn(batch + (K, 3, 3), generator=g, **dd) * 0.02
    lw = torch.log_softmax(torch.randn(batch + (K,), generator=g, **dd), -1)
    return PoseMixture(
        lw, torch.randn(batch + (K, 3), generator=g, **dd) * 0.1,
        torch.linalg.cholesky(A @ A.mT + 1e-4 * torch.eye(3, **dd)),
        torch.randn(batch + (K, 3), generator=g, **dd) * 0.05 if offsets else None,
        torch.arange(K).expand(batch + (K,)) % 2 == 1,
        torch.linalg.qr(torch.randn(batch + (K, 4, 2), generator=g, **dd))[0],
        torch.rand(batch + (K,), generator=g, **dd) * kappa, orientation=orientation, offsets=offsets)


def _poses(shape, seed=1):
    g = torch.Generator().manual_seed(seed)
    p = torch.randn(shape + (3,), generator=g, dtype=torch.float64) * 0.1
    return torch.cat([p, random_quaternion(shape, g, dtype=torch.float64)], -1)


def test_shapes_follow_the_distribution_conventions():
    m = _mixture(batch=(2,))
    assert m.batch_shape == (2,) and m.event_shape == (7,) and not m.has_rsample
    x = _poses((5, 2))
    lp = m.log_prob(x)
    assert lp.shape == (5, 2)
    # the same numbers as the two-tensor form, whose samples sit on the second-last dimension
    ref = m.pose_log_prob(x[..., :3].transpose(0, 1), x[..., 3:].transpose(0, 1)).T
    torch.testing.assert_close(lp, ref, rtol=0, atol=0)
    assert m.log_prob(_poses((4, 1))).shape == (4, 2)  # a value broadcast over the batch
    assert m.log_prob(_poses((7,))[:, None].expand(7, 2, 7).reshape(7, 2, 7)).shape == (7, 2)
    assert m.sample().shape == (2, 7) and m.sample((3, 4)).shape == (3, 4, 2, 7)
    assert m.expand((6, 2)).batch_shape == (6, 2)
    torch.testing.assert_close(m.expand((6, 2)).log_prob(x[:, None].expand(5, 6, 2, 7))[:, 3], lp, rtol=0, atol=0)
    with pytest.raises(TypeError, match="pose_log_prob"):
        m.log_prob(x[..., :3], x[..., 3:])
    with pytest.raises(ValueError, match=r"\(\.\.\., 7\)"):
        m.log_prob(x[..., :6])


def test_log_prob_is_mixture_same_family_without_orientation_or_offsets():
    """Uniform orientation (density 1) and no offsets: the mixture is a Gaussian mixture on p."""
    m = _mixture(batch=(3,), K=4, offsets=False, orientation=False)
    gauss = MultivariateNormal(m.component_means, scale_tril=m.scale_tril)
    ref = MixtureSameFamily(Categorical(logits=m.log_weights), gauss)
    x = _poses((9, 3))
    want = ref.log_prob(x[..., :3])
    torch.testing.assert_close(m.log_prob(x), want, rtol=0, atol=64 * EPS * (1 + want.abs().max()))


def test_log_prob_is_the_sum_over_components_of_torch_and_project_distributions():
    """Watson and girdle components: log sum_k w_k MVN_k(p + R(q) o_k) x (Watson_k or Girdle_k)(q)."""
    m = _mixture(batch=(), K=4)
    x = _poses((11,))
    p, q = x[:, :3], x[:, 3:]
    terms = []
    for k in range(4):
        centre = p + (quat_to_matrix(q) @ m.offset[k])
        lg = MultivariateNormal(m.component_means[k], scale_tril=m.scale_tril[k]).log_prob(centre)
        orient = Girdle(m.axes[k], m.kappa[k]) if bool(m.girdle[k]) else DimrothWatson(m.axes[k, :, 0], m.kappa[k])
        terms.append(m.log_weights[k] + lg + orient.log_prob(q))
    want = torch.logsumexp(torch.stack(terms, -1), -1)
    torch.testing.assert_close(m.log_prob(x), want, rtol=0, atol=256 * EPS * (1 + want.abs().max()))


def test_samples_fit_the_components_they_were_drawn_from():
    """Goodness of fit: with well separated components each sample is assigned back to one component; the
    shares follow the weights, the grasp centres p + R(q) o_k have the component's mean and covariance and the
    orientations the family's mean resultant E[|A^T q|^2] (closed form), each within 5 standard errors."""
    g = torch.Generator().manual_seed(3)
    dd = {"dtype": torch.float64}
    K, n = 2, 40_000
    axes = torch.linalg.qr(torch.randn(K, 4, 2, generator=g, **dd))[0]
    kappa = torch.tensor([30.0, 12.0], **dd)
    girdle = torch.tensor([False, True])
    mean = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], **dd)  # 1 m apart, 2 cm spread: separated
    tril = torch.linalg.cholesky(torch.tensor([[4.0, 1.0, 0.0], [1.0, 2.0, 0.5], [0.0, 0.5, 1.0]], **dd) * 1e-4)
    tril = tril.expand(K, 3, 3)
    m = PoseMixture(torch.log(torch.tensor([0.3, 0.7], **dd)), mean, tril, torch.tensor([[0.05, 0, 0], [0, 0.04, 0]],
                    **dd), girdle, axes, kappa)
    x = m.sample((n,), generator=g)
    assert x.shape == (n, 7)
    p, q = x[:, :3], x[:, 3:]
    torch.testing.assert_close(q.norm(dim=-1), torch.ones(n, **dd), rtol=0, atol=16 * EPS)
    k = m.responsibilities(p, q).argmax(-1)
    share = (k == 1).double().mean()
    assert abs(float(share) - 0.7) < 5 * math.sqrt(0.7 * 0.3 / n)
    resultant = [watson_mean_resultant(kappa[:1]), girdle_mean_resultant(kappa[1:])]
    for c in range(K):
        sel = k == c
        centre = p[sel] + quat_to_matrix(q[sel]) @ m.offset[c]
        cov = tril[c] @ tril[c].T
        se = (cov.diagonal() / sel.sum()).sqrt()
        assert bool(((centre.mean(0) - mean[c]).abs() < 5 * se).all())
        emp = torch.cov(centre.T)
        # var of a sample covariance entry: (S_ii S_jj + S_ij^2) / n
        se_cov = ((cov.diagonal()[:, None] * cov.diagonal()[None] + cov ** 2) / sel.sum()).sqrt()
        assert bool(((emp - cov).abs() < 5 * se_cov).all())
        dots = q[sel] @ axes[c]
        s = dots[:, 0] ** 2 + (dots[:, 1] ** 2 if bool(girdle[c]) else 0.0)
        r, var = resultant[c]  # E[s] and Var[s] = dE[s]/dkappa (an exponential family in s)
        assert abs(float(s.mean() - r)) < 5 * math.sqrt(float(var) / int(sel.sum()))


def test_log_prob_gradients_agree_with_finite_differences():
    m = _mixture(batch=(2,), K=3)
    x = _poses((4, 2)).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda v: m.log_prob(v), (x,))
    trainable = TrainablePoseMixture(m)
    names = ["logits", "mean", "raw_scale_tril", "offset", "raw_axes", "raw_kappa"]

    def f(*values):
        return torch.func.functional_call(trainable, dict(zip(names, values, strict=True)), (x.detach(),))

    inputs = tuple(getattr(trainable, n).detach().clone().requires_grad_(True) for n in names)
    assert torch.autograd.gradcheck(f, inputs)


def test_trainable_mixture_starts_at_the_mixture_and_fine_tunes_by_gradient():
    truth = _mixture(batch=(), K=2, seed=4, kappa=20.0)
    trainable = TrainablePoseMixture(truth)
    start = trainable.mixture()
    x = truth.sample((3000,), generator=torch.Generator().manual_seed(5))
    # the bijections reproduce the mixture they start from (to round-off)
    torch.testing.assert_close(start.log_prob(x), truth.log_prob(x), rtol=0, atol=1e-9)
    assert {n for n, p in trainable.named_parameters() if p.requires_grad} == {
        "logits", "mean", "raw_scale_tril", "offset", "raw_axes", "raw_kappa"}
    # perturb, then maximise the likelihood of the samples: back to at least the truth's likelihood
    with torch.no_grad():
        trainable.mean.add_(0.02)
        trainable.raw_kappa.sub_(1.0)
        trainable.logits.copy_(torch.zeros(2))
    nll_truth = float(-truth.log_prob(x).mean())
    with torch.no_grad():
        nll_start = float(-trainable(x).mean())
    opt = torch.optim.Adam(trainable.parameters(), lr=5e-3)
    for _ in range(300):
        opt.zero_grad()
        loss = -trainable(x).mean()
        loss.backward()
        opt.step()
    with torch.no_grad():
        nll_end = float(-trainable(x).mean())
    assert nll_start > nll_truth + 0.5  # the perturbation matters
    assert nll_end < nll_truth + 0.05 * (nll_start - nll_truth)
    tuned = trainable.mixture().detach()
    assert isinstance(tuned, PoseMixture) and not tuned.component_means.requires_grad
    assert bool((tuned.scale_tril.diagonal(dim1=-2, dim2=-1) > 0).all()) and bool((tuned.kappa > 0).all())
    torch.testing.assert_close(tuned.axes.mT @ tuned.axes, torch.eye(2, dtype=torch.float64).expand(2, 2, 2))


def test_inactive_components_stay_inactive_and_the_buffers_still_persist():
    m = _mixture(batch=(2,), K=3)
    lw = m.log_weights.clone()
    lw[:, -1] = -torch.inf
    m = PoseMixture(torch.log_softmax(lw, -1), m.component_means, m.scale_tril, m.offset, m.girdle, m.axes, m.kappa)
    trainable = TrainablePoseMixture(m)
    out = trainable.mixture()
    assert bool(torch.isinf(out.log_weights[:, -1]).all())
    torch.testing.assert_close(out.log_weights.exp().sum(-1), torch.ones(2, dtype=torch.float64))
    loss = -trainable(_poses((5, 2))).mean()
    loss.backward()
    assert bool(torch.isfinite(trainable.logits.grad).all()) and float(trainable.logits.grad[:, -1].abs().max()) == 0
    state = m.state_dict()
    assert list(state)[:3] == ["log_weights", "mean", "scale_tril"]
    back = PoseMixture.from_state_dict(state)
    torch.testing.assert_close(back.log_prob(_poses((3, 2))), m.log_prob(_poses((3, 2))), rtol=0, atol=0)
