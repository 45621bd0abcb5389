"""Similarity matrix (Eq. 5.2), adjacency and normalisations on planted categories; unified model."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from scipy.stats import multivariate_normal

from graspnet_affordance.categorize import (
    ObjectAligner,
    gap_adjacency,
    log_likelihood_gap,
    pairwise_log_likelihood,
    reference_log_density,
    similarity_matrix,
    stack_mixtures,
    unified_category_model,
    weighted_adjacency,
)
from graspnet_affordance.mixtures import PoseMixture

EPS = torch.finfo(torch.float64).eps


def prototype(K, gen):
    g = lambda *s: torch.randn(*s, generator=gen, dtype=torch.float64)  # noqa: E731
    return PoseMixture(torch.full((K,), -np.log(K), dtype=torch.float64), 0.07 * g(K, 3),
                       0.006 * torch.eye(3, dtype=torch.float64).expand(K, 3, 3).clone(), 0.02 * g(K, 3),
                       torch.zeros(K, dtype=torch.bool), torch.linalg.qr(g(K, 4, 2))[0],
                       torch.full((K,), 30.0, dtype=torch.float64))  # fmt: skip


def rigid_copy(m, rng):
    """The same mixture seen from another frame (an exact rigid change of frame, via scipy)."""
    R = Rotation.random(random_state=rng)
    t = rng.uniform(-0.2, 0.2, 3)
    Rm = torch.tensor(R.as_matrix())
    mean = (m.component_means - torch.tensor(t)) @ Rm  # x_obj = R^T (x - t)
    tril = torch.linalg.cholesky(Rm.T @ m.scale_tril @ m.scale_tril.mT @ Rm)
    conj = R.inv()
    axes = torch.stack([torch.tensor((conj * Rotation.from_quat(m.axes[:, :, c].numpy(), scalar_first=True))
                                     .as_quat(scalar_first=True)) for c in range(2)], -1)  # fmt: skip
    return PoseMixture(m.log_weights, mean, tril, m.offset, m.girdle, axes, m.kappa)


@pytest.fixture(scope="module")
def planted():
    gen = torch.Generator().manual_seed(1)
    rng = np.random.default_rng(1)
    protos = [prototype(3, gen), prototype(4, gen)]
    objects = [rigid_copy(protos[c], rng) for c in (0, 0, 0, 1, 1, 1)]
    models = stack_mixtures(objects)
    p, q = models.sample_poses(80, generator=gen)
    L, _ = pairwise_log_likelihood(models, p, q, aligner=ObjectAligner(n_starts=24, steps=60, explore_steps=15, keep=3))
    return objects, models, p, q, L


def test_self_similarity_dominates_and_categories_separate(planted):
    _, models, p, q, L = planted
    s = similarity_matrix(L)
    assert torch.equal(s, s.T)
    # s_ii >= s_ij (the ML self-fit), and within-category pairs beat cross-category ones.
    assert bool((s.diagonal().unsqueeze(0) >= s - 0.05).all())
    truth = torch.tensor([0, 0, 0, 1, 1, 1])
    same = truth[:, None] == truth[None, :]
    off = ~torch.eye(6, dtype=torch.bool)
    assert float(s[same & off].min()) > float(s[~same].max())
    # L_ii is at least the unaligned own log-likelihood (identity is one feasible alignment).
    own = models.pose_log_prob(p, q).mean(-1)
    assert bool((L.diagonal() >= own - 0.02).all())


def test_weighted_adjacency_brute_force():
    rng = np.random.default_rng(0)
    s = rng.normal(size=(5, 5))
    s = np.minimum(s, s.T)
    np.fill_diagonal(s, rng.uniform(0.5, 2, 5))
    for t in (0.0, -0.5):
        expect = np.zeros((5, 5))
        for i in range(5):
            for j in range(5):
                den = max(s[i, i] - t, s[j, j] - t)
                if i != j and den > 0:
                    expect[i, j] = max(s[i, j] - t, 0.0) / den
        # Weights in [0, 1] from one subtraction and one division on either side (at most 2 eps).
        np.testing.assert_allclose(weighted_adjacency(torch.tensor(s), t).numpy(), expect, rtol=0, atol=16 * EPS)


def test_gap_normalisation_is_unit_free(planted):
    *_, L = planted
    s = similarity_matrix(L)
    # Metres -> centimetres shifts every log-density by -3 log 100.
    shift = 3 * np.log(100.0)
    shifted = s - shift
    # Equal up to the rounding of the shifted scores (eps/2 of |s| + shift each; a gap is a difference
    # of two, then rounded once more; exp of a gap <= 0 has slope at most 1 and rounds once): at most
    # about 1.5 eps of |s| + shift, so 16 eps of it leaves a margin of 10. Units that leaked into the gaps
    # would move them by the whole shift, 13.8 nats.
    tol = 16 * EPS * (float(s.abs().max()) + shift)
    torch.testing.assert_close(log_likelihood_gap(shifted), log_likelihood_gap(s), rtol=0, atol=tol)
    torch.testing.assert_close(gap_adjacency(shifted, 2.0), gap_adjacency(s, 2.0), rtol=0, atol=tol)
    assert not torch.allclose(weighted_adjacency(shifted), weighted_adjacency(s))


def test_reference_log_density_against_scipy():
    rng = np.random.default_rng(2)
    p = rng.normal(size=(3, 40, 3)) * [0.02, 0.05, 0.01]
    ref = reference_log_density(torch.tensor(p))
    for j in range(3):
        mu, cov = p[j].mean(0), np.cov(p[j].T, bias=True)
        expect = multivariate_normal(mu, cov).logpdf(p[j]).mean()
        # The package floors the ML covariance by 1e-12 tr(Sigma) I inside its closed form's log det, which
        # lowers the value by 0.5e-12 tr(Sigma) tr(Sigma^-1) to first order (~2e-11 here, far above
        # round-off; the second order is ~1e-22). Round-off: the log-determinant of a 3x3 matrix loses
        # about cond(Sigma) eps, the sum of the O(1) terms a few eps of its size.
        expect -= 0.5e-12 * np.trace(cov) * np.trace(np.linalg.inv(cov))
        tol = 64 * EPS * (abs(expect) + np.linalg.cond(cov))
        assert float(ref[j]) == pytest.approx(expect, abs=tol, rel=0)


def test_unified_model_recovers_planted_grasp_types(planted):
    objects, models, p, q, _ = planted
    gen = torch.Generator().manual_seed(0)
    # zeta = 13 suits the seed's ~20,000 samples; with 240 its penalty swamps every split, so 2 here.
    aligner = ObjectAligner(24, 60, 15, 3)
    result = unified_category_model(objects, list(p), list(q), [0, 1, 2], zeta=2.0, aligner=aligner,
                                    generator=gen, max_components=5, restarts=6, steps=15)  # fmt: skip
    assert result.p.shape == (240, 3) and result.member.tolist() == [0] * 80 + [1] * 80 + [2] * 80
    # The planted component of each sample, from the object's own model, is the ground truth.
    truth = torch.cat([objects[k].log_joint(p[k], q[k]).argmax(-1) for k in range(3)])
    from sklearn.metrics import adjusted_rand_score

    assert adjusted_rand_score(truth.numpy(), result.grasp_type.numpy()) > 0.8
    # Any sample of a member, in its own frame, goes through that member's alignment: the training samples
    # get the types the fit gave them, and new samples of a planted component agree with the planted one.
    for k in range(3):
        assert torch.equal(result.assign(k, p[k], q[k]), result.grasp_type[result.member == k])
    fresh_p, fresh_q = objects[2].sample_poses(200, generator=gen)
    fresh = objects[2].log_joint(fresh_p, fresh_q).argmax(-1)
    assert adjusted_rand_score(fresh.numpy(), result.assign(2, fresh_p, fresh_q).numpy()) > 0.8
    assert result.alignments[0] is None and all(a.rotation.shape == (4,) for a in result.alignments[1:])


def test_pair_log_likelihood_is_the_matrix_at_the_pairs_asked_for(planted):
    """``pair_log_likelihood`` runs the same search as ``pairwise_log_likelihood`` on a list of pairs: on all
    samples (no subset, whose draw depends on the batch) its L equals the matrix's entries. Every problem is
    optimised independently, so the two batches differ only by the round-off of differently shaped
    products. Adam's normalised steps can carry that round-off to parameter differences of the order of the
    last step size (lr / 100 = 8e-4), which moves L only to second order at the optimum, (8e-4)^2 ~ 1e-6
    nats per sample, and the scales to first order, 1e-3."""
    from graspnet_affordance.categorize import pair_log_likelihood, sample_centroids

    _, models, p, q, _ = planted
    al = ObjectAligner(n_starts=12, steps=30, explore_steps=10, keep=2, max_samples=None)
    L, a = pairwise_log_likelihood(models, p, q, aligner=al)
    rows, cols = torch.tensor([0, 3, 1, 5, 2]), torch.tensor([0, 1, 4, 5, 2])
    Lp, ap = pair_log_likelihood(models, p, q, rows, cols, aligner=al, model_centroids=sample_centroids(p))
    torch.testing.assert_close(Lp, L[rows, cols], rtol=0, atol=1e-6)
    torch.testing.assert_close(ap.scales, a.scales[rows, cols], rtol=0, atol=1e-3)
    with pytest.raises(ValueError, match="rows, cols"):
        pair_log_likelihood(models, p, q, rows, cols[:2])
