"""The similarity per grasp type (categorize.per_type): brute force per component on hand-made mixtures, and
a planted nested pair whose missing type lies beside a type the subset has (split by the per-type rule,
merged by the object-level rule)."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from scipy.special import hyp1f1, logsumexp
from scipy.stats import multivariate_normal
from test_similarity import rigid_copy  # the same exact change of frame

from graspnet_affordance.categorize import (
    Alignment,
    EdgeRule,
    ObjectAligner,
    TypeScores,
    attach_singletons,
    cluster_objects,
    edge_levels,
    edge_weights,
    modified_hcs,
    one_way_weights,
    pad_samples,
    pairwise_log_likelihood,
    reference_log_density,
    reference_sample_log_density,
    stack_mixtures,
    type_log_likelihood,
    type_ratios,
    type_scores,
)
from graspnet_affordance.mixtures import PoseMixture

EPS = np.finfo(np.float64).eps


def mixture(K, gen, girdle=None):
    g = lambda *s: torch.randn(*s, generator=gen, dtype=torch.float64)  # noqa: E731
    A = torch.linalg.cholesky(1e-4 * (torch.eye(3, dtype=torch.float64) + 0.3 * torch.diag(g(3).abs())))
    w = torch.softmax(g(K), 0)
    return PoseMixture(w.log(), 0.06 * g(K, 3), A.expand(K, 3, 3).clone(), 0.03 * g(K, 3),
                       torch.tensor(girdle if girdle is not None else [k % 2 == 1 for k in range(K)]),
                       torch.linalg.qr(g(K, 4, 2))[0], 5.0 + 20.0 * torch.rand(K, generator=gen, dtype=torch.float64))


def log_density(m: PoseMixture, p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Mixture log-density per sample and component joint, written out with scipy: Gaussian on the centre
    p + R(q) o_k, Watson exp(k (a1.q)^2) / 1F1(1/2; 2; k) or girdle exp(k ((a1.q)^2 + (a2.q)^2)) k / (e^k - 1)
    (normalised uniform measure on S^3). Returns (N, K) log w_k + log f_k."""
    R = Rotation.from_quat(q, scalar_first=True).as_matrix()  # (N, 3, 3)
    out = np.empty((len(p), len(m.log_weights)))
    for k in range(len(m.log_weights)):
        c = p + R @ m.offset[k].numpy()
        cov = (m.scale_tril[k] @ m.scale_tril[k].T).numpy()
        lp = multivariate_normal(m.component_means[k].numpy(), cov).logpdf(c)
        kap, a = float(m.kappa[k]), m.axes[k].numpy()
        if bool(m.girdle[k]):
            s, norm = (q @ a[:, 0]) ** 2 + (q @ a[:, 1]) ** 2, math.log(math.expm1(kap) / kap)
        else:
            s, norm = (q @ a[:, 0]) ** 2, math.log(hyp1f1(0.5, 2.0, kap))
        out[:, k] = float(m.log_weights[k]) + lp + kap * s - norm
    return out


def brute_force(models, p, q, mask, alignment):
    """TypeScores by loops over pairs, components and samples in float64 (scipy densities and rotations)."""
    n = len(models)
    K = max(len(m.log_weights) for m in models)
    L = np.full((n, n, K), np.nan)
    ref, share = np.full((n, K), np.nan), np.zeros((n, K))
    for j in range(n):
        keep = mask[j].numpy()
        pj, qj = p[j].numpy()[keep], q[j].numpy()[keep]
        joint = log_density(models[j], pj, qj)
        r = np.exp(joint - logsumexp(joint, axis=1, keepdims=True))  # (N_j, K_j)
        cov = np.cov(pj.T, bias=True)
        cov = cov + 1e-12 * np.trace(cov) * np.eye(3)
        blob = multivariate_normal(pj.mean(0), cov).logpdf(pj)
        for k in range(r.shape[1]):
            share[j, k] = r[:, k].sum() / len(pj)
            ref[j, k] = (r[:, k] * blob).sum() / r[:, k].sum()
        for i in range(n):
            rot = Rotation.from_quat(alignment.rotation[i, j].numpy(), scalar_first=True)
            axes = Rotation.from_quat(alignment.scale_axes[i, j].numpy(), scalar_first=True).as_matrix()
            A = axes.T @ np.diag(alignment.scales[i, j].numpy()) @ axes
            x = (rot.apply(pj) + alignment.translation[i, j].numpy()) @ A.T
            y = (rot * Rotation.from_quat(qj, scalar_first=True)).as_quat(scalar_first=True)
            lp = logsumexp(log_density(models[i], x, y), axis=1)
            for k in range(r.shape[1]):
                L[i, j, k] = (r[:, k] * lp).sum() / r[:, k].sum()
    return L, ref, share


def random_alignments(n, rng):
    """Alignments of every pair near the identity (rotations up to ~30 degrees, 2 cm, scales 0.8 to 1.25)."""
    rot = Rotation.from_rotvec(rng.normal(0.0, 0.3, (n * n, 3))).as_quat(scalar_first=True)
    axes = Rotation.random(n * n, random_state=rng).as_quat(scalar_first=True)
    t = rng.normal(0.0, 0.02, (n * n, 3))
    s = np.exp(rng.uniform(np.log(0.8), np.log(1.25), (n * n, 3)))
    f = lambda a: torch.tensor(a).reshape(n, n, -1)  # noqa: E731
    return Alignment(f(rot), f(t), f(axes), f(s), torch.zeros(n, n, dtype=torch.float64))


def test_type_scores_against_a_brute_force_per_component_computation():
    """Mixtures of different K (padded), samples of different counts (padded), random alignments: every
    L_ij^k, B_j^k and share against loops over pairs, components and samples with scipy's densities.

    Tolerance: the package evaluates the density by its feature matmul, each whitened coordinate a 14-term
    dot product of features (|p| < 0.5 m, 1, quaternion monomials) with coefficients up to |L^-1| ~ 100 / m:
    an absolute error of about 14 eps x 100 per coordinate, and the squared distances here stay below 10^4
    (z up to 100), so about 2 x 100 x 1400 eps ~ 3e5 eps per log-density; a mean over samples does not
    add to it. 1e6 eps = 2.2e-10 on values of order 10 to 10^3."""
    gen = torch.Generator().manual_seed(4)
    rng = np.random.default_rng(4)
    models = [mixture(K, gen) for K in (2, 3, 1, 3)]
    stacked = stack_mixtures(models)
    counts = (17, 11, 14, 9)
    samples = [m.sample_poses(c, generator=gen) for m, c in zip(models, counts, strict=True)]
    p, q, mask = pad_samples([s[0] for s in samples], [s[1] for s in samples])
    al = random_alignments(len(models), rng)
    got = type_scores(stacked, p, q, al, mask)
    L, ref, share = brute_force(models, p, q, mask, al)
    tol = 1e6 * EPS
    assert got.log_likelihood.shape == (4, 4, 3) and got.reference.shape == got.share.shape == (4, 3)
    np.testing.assert_array_equal(np.isnan(got.log_likelihood.numpy()), np.isnan(L))  # padded components
    np.testing.assert_allclose(got.log_likelihood.numpy(), L, rtol=tol, atol=tol)
    np.testing.assert_allclose(got.reference.numpy(), ref, rtol=tol, atol=tol)
    np.testing.assert_allclose(got.share.numpy(), share, rtol=0, atol=64 * EPS)
    # The shares sum to 1, the share-weighted components give the mean over all samples (the object-level L
    # under the same alignment), and the component references average to reference_log_density.
    sh = got.share.numpy()
    np.testing.assert_allclose(sh.sum(1), 1.0, rtol=0, atol=64 * EPS)
    per_sample = np.nansum(got.log_likelihood.numpy() * sh[None], -1)
    whole = [[logsumexp(log_density(models[i], *applied(al, i, j, p, q, mask)), axis=1).mean() for j in range(4)]
             for i in range(4)]
    np.testing.assert_allclose(per_sample, whole, rtol=tol, atol=tol)
    np.testing.assert_allclose(np.nansum(got.reference.numpy() * sh, -1), reference_log_density(p, mask).numpy(),
                               rtol=0, atol=tol)


def applied(al, i, j, p, q, mask):
    keep = mask[j].numpy()
    pj, qj = p[j].numpy()[keep], q[j].numpy()[keep]
    rot = Rotation.from_quat(al.rotation[i, j].numpy(), scalar_first=True)
    axes = Rotation.from_quat(al.scale_axes[i, j].numpy(), scalar_first=True).as_matrix()
    A = axes.T @ np.diag(al.scales[i, j].numpy()) @ axes
    return (rot.apply(pj) + al.translation[i, j].numpy()) @ A.T, \
        (rot * Rotation.from_quat(qj, scalar_first=True)).as_quat(scalar_first=True)


def test_reference_sample_log_density_is_scipys_and_averages_to_the_reference():
    rng = np.random.default_rng(2)
    p = torch.tensor(rng.normal(size=(2, 30, 3)) * [0.02, 0.05, 0.01])
    mask = torch.ones(2, 30, dtype=torch.bool)
    mask[1, 22:] = False
    got = reference_sample_log_density(p, mask).numpy()
    for j, n in ((0, 30), (1, 22)):
        x = p[j, :n].numpy()
        cov = np.cov(x.T, bias=True)
        cov = cov + 1e-12 * np.trace(cov) * np.eye(3)
        # log-densities of order 10 from a Cholesky solve of a covariance of condition ~25: a few hundred eps.
        np.testing.assert_allclose(got[j, :n], multivariate_normal(x.mean(0), cov).logpdf(x), rtol=0,
                                   atol=1024 * EPS * 10)
    assert np.all(got[1, 22:] == 0.0)
    # The masked mean is reference_log_density's closed form, which takes the mean squared Mahalanobis
    # distance at the unfloored ML fit (3); the floor 1e-12 tr(Sigma) I lowers the distances by
    # 1e-12 tr(Sigma) tr(Sigma^-1) on average to first order (~4e-11 here, the second order ~1e-22).
    means = got.sum(1) / mask.sum(1).numpy()
    for j, n in ((0, 30), (1, 22)):
        cov = np.cov(p[j, :n].numpy().T, bias=True)
        shift = 0.5e-12 * np.trace(cov) * np.trace(np.linalg.inv(cov))
        assert means[j] == pytest.approx(float(reference_log_density(p, mask)[j]) + shift, rel=0,
                                         abs=1024 * EPS * 10)


def planted_scores(L, ref_obj, comps):
    """TypeScores from hand-written per-component values: comps[j] = (shares, self advantages); cross values
    L_ij^k = B + ratio_ij^k x advantage with the ratios given in L (I, J, K)."""
    n, K = L.shape[0], L.shape[2]
    share = torch.zeros(n, K, dtype=torch.float64)
    B = torch.full((n, K), math.nan, dtype=torch.float64)
    Lk = torch.full((n, n, K), math.nan, dtype=torch.float64)
    for j, (sh, adv) in enumerate(comps):
        k = len(sh)
        share[j, :k] = torch.tensor(sh, dtype=torch.float64)
        B[j, :k] = ref_obj[j]
        Lk[:, j, :k] = ref_obj[j] + L[:, j, :k] * torch.tensor(adv, dtype=torch.float64)
    return TypeScores(Lk, B, share)


def test_type_ratios_and_type_log_likelihood_against_loops():
    rng = np.random.default_rng(7)
    n, K = 6, 3
    comps = [(list(rng.dirichlet(np.ones(k))), list(rng.uniform(-1.0, 9.0, k))) for k in rng.integers(1, K + 1, n)]
    rho = torch.tensor(rng.uniform(-0.5, 1.1, (n, n, K)))
    for j in range(n):
        rho[j, j] = 1.0
    ref = torch.tensor(rng.normal(-2.0, 1.0, n))
    scores = planted_scores(rho, ref, comps)
    ratio, worst = type_ratios(scores)
    L = torch.tensor(rng.normal(0.0, 3.0, (n, n))) + torch.diag(torch.tensor(rng.uniform(4.0, 9.0, n)))
    Lt = type_log_likelihood(L, ref, scores)
    for i in range(n):
        for j in range(n):
            sh, adv = comps[j]
            valid = [k for k in range(len(sh)) if adv[k] > 0]
            if not valid:
                assert ratio[i, j] == math.inf and worst[i, j] == -1 and Lt[i, j] == L[i, j]
                continue
            # A shortfall counts in proportion to the share, up to an even share of the valid components.
            w = [min(1.0, sh[k] * len(valid)) for k in range(len(sh))]
            soft = {k: 1.0 - (1.0 - float(rho[i, j, k])) * w[k] for k in valid}
            k = min(valid, key=lambda k: soft[k])
            assert int(worst[i, j]) == k
            assert float(ratio[i, j]) == pytest.approx(soft[k], rel=0, abs=16 * EPS)
            expect = L[i, j] if i == j else min(float(L[i, j]), float(ref[j] + soft[k] * (L[j, j] - ref[j])))
            assert float(Lt[i, j]) == pytest.approx(float(expect), rel=0, abs=64 * EPS * 10)
    assert bool((Lt <= L).all()) and torch.equal(Lt.diagonal(), L.diagonal())


@pytest.mark.parametrize("rule", [EdgeRule("ratio", 0.65), EdgeRule("ratio", 0.65, "type"), EdgeRule("seed", 0.0),
                                  EdgeRule("relative", -1.0, "type"), EdgeRule("gap", 2.0, "type"),
                                  EdgeRule("ratio_auto", 0.0, "type")], ids=str)
def test_one_way_weights_make_the_edge_weights_and_the_levels(rule):
    """Both directions of a pair: edge_weights is the elementwise min of one_way_weights and its transpose
    (every rule reads min(L_ij, L_ji)), and a direction is > 0 exactly where edge_levels says it beats its
    level (every rule but ratio_auto)."""
    rng = np.random.default_rng(11)
    n, K = 7, 2
    comps = [([0.5, 0.5], [6.0, 7.0]) for _ in range(n)]
    rho = torch.tensor(rng.uniform(0.2, 1.1, (n, n, K)))
    ref = torch.tensor(rng.normal(-1.0, 1.0, n))
    L = torch.tensor(rng.normal(2.0, 3.0, (n, n))) + torch.diag(torch.full((n,), 6.5, dtype=torch.float64))
    scores = planted_scores(rho, ref, comps)
    one = one_way_weights(L, ref, rule, scores)
    both = edge_weights(L, ref, rule, scores)
    torch.testing.assert_close(torch.minimum(one, one.T), both, rtol=0, atol=0)
    if rule.name != "ratio_auto":
        Lr = type_log_likelihood(L, ref, scores) if rule.similarity == "type" else L
        level, _ = edge_levels(Lr.diagonal(), ref, rule)
        beats = Lr > level
        beats.fill_diagonal_(False)
        assert torch.equal(one > 0, beats)


def test_attach_singletons_against_the_rule_written_out():
    """A singleton joins the cluster with one-way edges to more than half its members, the highest mean
    one-way weight among several; a weak relation (half or fewer) does not attach it."""
    labels = np.array([0, 0, 0, 0, 1, 1, 1, 2, 3, 4])  # 7: one-way to cluster 0 (3 of 4) and 1 (3 of 3)
    w = np.zeros((10, 10))
    w[0, 7], w[1, 7], w[7, 2] = 0.9, 0.9, 0.9  # cluster 0: mean 0.675
    w[4, 7], w[5, 7], w[6, 7] = 0.7, 0.7, 0.7  # cluster 1: mean 0.7, the higher
    w[0, 8], w[8, 1] = 0.95, 0.95  # 8: 2 of 4 members of cluster 0: not more than half
    w[9, 8] = 0.99  # 9 and 8 relate, but a singleton never joins a singleton
    got, attached = attach_singletons(labels, torch.tensor(w))
    assert got.tolist() == [0, 0, 0, 0, 1, 1, 1, 1, 2, 3]
    assert attached.tolist() == [False] * 7 + [True, False, False]
    same, none = attach_singletons(np.array([0, 0, 1, 1]), np.zeros((4, 4)))
    assert same.tolist() == [0, 0, 1, 1] and not none.any()
    with pytest.raises(ValueError, match="one_way"):
        attach_singletons(labels, np.zeros((3, 3)))


def test_an_object_that_skipped_a_type_joins_its_category():
    """Five objects with types A, B, C; object 4 lacks C (its model's L on the others' C falls to half the
    self-fit). Per type, no pair with object 4 is an edge (object 4's model misses the others' C): HCS leaves
    it alone, and the attachment puts it back, since every other model explains object 4's grasps."""
    n, ref = 5, torch.zeros(5)
    comps = [([1 / 3, 1 / 3, 1 / 3], [8.0, 8.0, 8.0])] * 4 + [([0.5, 0.5], [8.0, 8.0])]
    rho = torch.full((n, n, 3), 0.92, dtype=torch.float64)
    rho[4, :4, 2] = 0.5  # object 4's model on the others' type C
    for j in range(n):
        rho[j, j] = 1.0
    L = torch.full((n, n), 7.3, dtype=torch.float64)
    L[4, :4] = 8.0 * (0.92 * 2 + 0.5) / 3  # the object-level mean hides the missing type
    L.fill_diagonal_(8.0)
    scores = planted_scores(rho, ref, comps)
    rule = EdgeRule("ratio", 0.65, "type")
    alone = cluster_objects(L, ref, rule, scores)
    assert alone.labels.tolist() == [0, 0, 0, 0, 1] and not alone.attached.any()
    joined = cluster_objects(L, ref, rule, scores, attach=True)
    assert joined.labels.tolist() == [0] * 5 and joined.attached.tolist() == [False] * 4 + [True]
    # The object-level rule never cut it off: the average over its types hides what is missing.
    assert cluster_objects(L, ref, EdgeRule("ratio", 0.65), scores).labels.tolist() == [0] * 5




def nested_prototypes():
    """Subset: a top and a side type (girdles about the object's z axis) and a bottom type (Watson); superset:
    the same three and a handle type with the side type's orientations, its centre 3.5 cm (7 sigma) beside the
    side type's. The best alignment of a superset to a subset's model puts its side and handle types either
    side of the subset's side type, 3.5 sigma off each: the handle costs a few nats per sample of it, and the
    side type as much."""
    sigma, kappa, z = 0.005, 60.0, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    top_axes = torch.tensor([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]], dtype=torch.float64).T  # turns about z
    side_axes = torch.linalg.qr(torch.tensor([[0.5, 0.5, 0.5, 0.5], [0.5, -0.5, 0.5, -0.5]],
                                             dtype=torch.float64).T)[0]
    bottom_axes = torch.linalg.qr(torch.tensor([[0.0, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0]],
                                               dtype=torch.float64).T)[0]

    def proto(centres, axes, girdle):
        K = len(centres)
        return PoseMixture(torch.full((K,), -math.log(K), dtype=torch.float64), torch.stack(centres),
                           sigma * torch.eye(3, dtype=torch.float64).expand(K, 3, 3).clone(),
                           torch.zeros(K, 3, dtype=torch.float64), torch.tensor(girdle), torch.stack(axes),
                           torch.full((K,), kappa, dtype=torch.float64))

    top, side, bottom = 0.12 * z, torch.tensor([0.05, 0.0, 0.05], dtype=torch.float64), -0.01 * z
    handle = side + torch.tensor([7 * sigma, 0.0, 0.0], dtype=torch.float64)
    centres, axes, girdle = [top, side, bottom], [top_axes, side_axes, bottom_axes], [True, True, False]
    return proto(centres, axes, girdle), proto(centres + [handle], axes + [side_axes], girdle + [True])


@pytest.fixture(scope="module")
def nested():
    gen = torch.Generator().manual_seed(3)
    rng = np.random.default_rng(3)
    subset, superset = nested_prototypes()
    objects = [rigid_copy(subset if c == 0 else superset, rng) for c in (0, 0, 0, 1, 1, 1)]
    models = stack_mixtures(objects)
    p, q = models.sample_poses(120, generator=gen)
    L, al = pairwise_log_likelihood(models, p, q, aligner=ObjectAligner(n_starts=24, steps=60, explore_steps=15,
                                                                        keep=3, max_samples=None))
    reference = reference_log_density(p)
    return models, p, q, L, al, reference


def test_a_nested_pair_whose_missing_type_sits_beside_one_it_has(nested):
    """Today's rule (ratio 0.65 on Eq. 5.2's L) merges the subset and the superset: the subset's side model
    explains the superset's handle grasps at a cost of a few nats per sample, a third of the samples, and the
    mean hides it. Per type the handle's share of its self-fit falls below the threshold, and the pair is
    cut; within the categories every type keeps most of it."""
    models, p, q, L, al, reference = nested
    truth = np.array([0, 0, 0, 1, 1, 1])
    scores = type_scores(models, p, q, al)
    old = modified_hcs(edge_weights(L, reference, EdgeRule("ratio", 0.65)), 0.0).labels
    assert len(set(old)) == 1  # today's rule: one category
    new = cluster_objects(L, reference, EdgeRule("ratio", 0.65, "type"), scores, attach=True).labels
    assert new.tolist() == truth.tolist()
    ratio, worst = type_ratios(scores)
    s = torch.minimum(ratio, ratio.T)
    same = torch.tensor(truth[:, None] == truth[None])
    off = ~torch.eye(6, dtype=torch.bool)
    assert float(s[same & off].min()) > 0.9 and float(s[~same].max()) < 0.55
    # The worst explained type of a superset under a subset's model is its side or its handle type (1 or 3),
    # the two the alignment puts either side of the subset's side type; never the top or the bottom.
    assert bool(((worst[:3, 3:] == 1) | (worst[:3, 3:] == 3)).all())
    # The object-level ratio of the same pairs stays above 0.65: what today's rule sees.
    own = L.diagonal() - reference
    cross = (L[:3, 3:] - reference[3:]) / torch.maximum(own[:3, None], own[None, 3:])
    assert float(cross.min()) > 0.7


def test_a_small_type_counts_by_its_share_of_an_even_one():
    """Objects 0-3 have types A, B (0.45 each) and C (0.10); the models of objects 0 and 1 are coarse at C and
    explain the others' C at half their self-fit. Objects 4-6 lack C: every other model explains their grasps,
    their models leave C below the blob (rho = -0.7). Counted by its share against an even one (0.3), C's
    shortfall keeps objects 0-3 together (rho~ = 0.85) and still cuts the nested pairs (rho~ = 0.49); the
    strict minimum, written out here, would cut objects 0 and 1 off the others of their category."""
    n, ref = 7, torch.zeros(7)
    comps = [([0.45, 0.45, 0.10], [8.0, 8.0, 8.0])] * 4 + [([0.5, 0.5], [8.0, 8.0])] * 3
    rho = torch.full((n, n, 3), 0.95, dtype=torch.float64)
    rho[:2, :4, 2] = 0.5  # coarse models of objects 0 and 1 on the others' C
    rho[4:, :4, 2] = -0.7  # the subset objects' models miss C
    for j in range(n):
        rho[j, j] = 1.0
    L = torch.full((n, n), 7.6, dtype=torch.float64)
    L.fill_diagonal_(8.0)
    scores = planted_scores(rho, ref, comps)
    ratio, _ = type_ratios(scores)
    assert float(ratio[0, 2]) == pytest.approx(1.0 - 0.5 * 0.3, abs=1e-12)
    assert float(ratio[4, 2]) == pytest.approx(1.0 - 1.7 * 0.3, abs=1e-12)
    rule = EdgeRule("ratio", 0.65, "type")
    got = cluster_objects(L, ref, rule, scores, attach=True).labels
    assert got.tolist() == [0, 0, 0, 0, 1, 1, 1]
    strict = rho.clone()
    strict[:, 4:, 2] = math.inf  # objects 4-6 have no C
    s = strict.min(-1).values
    edges = (torch.minimum(s, s.T) > 0.65).numpy()
    np.fill_diagonal(edges, False)
    assert not edges[0, 2] and not edges[1, 3] and edges[2, 3]  # the strict minimum cuts the coarse models off
