"""Codebook of PAS types on planted descriptor clusters."""

import math

import numpy as np
import pytest
import torch
from sklearn.metrics import adjusted_rand_score

from graspnet_affordance.vision.codebook import (
    _Dissimilarity,
    _largest_clusters,
    _leader_order,
    _leader_pass,
    _refine_medoids,
    assign_types,
    cluster_medoids,
    learn_codebook,
    soft_assign,
)


def _reference_distance(a, b, w_r=4.0, w_theta=2.0):
    def dtheta(x, y):
        d = abs(x - y) % math.pi
        return min(d, math.pi - d)

    return (w_r * math.hypot(a[0] - b[0], a[1] - b[1]) + w_theta * (dtheta(a[2], b[2]) + dtheta(a[3], b[3]))
            + abs(math.log(a[4] / b[4])) + abs(math.log(a[5] / b[5])))


def _planted(seed=0, n_types=5, per_type=30):
    """Types far apart under D (ordering angle kept well clear of the |r_x| = 0.2 boundary), members close."""
    rng = np.random.default_rng(seed)
    r_angles = np.array([0.0, 0.9, -0.9, 2.2, -2.4])[:n_types]
    theta = rng.uniform(0, np.pi, (2, n_types))
    length = rng.uniform(0.4, 2.0, (2, n_types))
    centres = np.stack([np.cos(r_angles), np.sin(r_angles), theta[0], theta[1], length[0], length[1]], 1)
    labels = np.repeat(np.arange(n_types), per_type)
    jitter = rng.normal(0, 1, (labels.size, 4)) * [0.02, 0.03, 0.03, 0.03]
    ang = r_angles[labels] + jitter[:, 0]
    desc = np.stack([np.cos(ang), np.sin(ang), (centres[labels, 2] + jitter[:, 1]) % np.pi,
                     (centres[labels, 3] + jitter[:, 2]) % np.pi, centres[labels, 4] * np.exp(jitter[:, 3]),
                     centres[labels, 5] * np.exp(-jitter[:, 3])], 1)
    perm = rng.permutation(labels.size)
    return desc[perm], labels[perm], centres


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_planted_clusters_recovered(dtype):
    desc, labels, centres = _planted()
    strength = np.random.default_rng(1).uniform(0.2, 1.0, len(desc))
    book = learn_codebook(torch.tensor(desc, dtype=dtype), torch.tensor(strength), threshold=1.5)
    assert len(book) == 5 and book.types.dtype == dtype
    assert book.size.sum().item() == len(desc)
    found, dist = assign_types(book, torch.tensor(desc, dtype=dtype))
    assert adjusted_rand_score(labels, found.numpy()) == 1.0
    assert dist.max().item() < 1.5
    # Each type is the brute-force medoid of its planted cluster, and close to the planted centre.
    for t in range(len(book)):
        members = np.nonzero(found.numpy() == t)[0]
        cost = [sum(_reference_distance(desc[i], desc[j]) for j in members) for i in members]
        assert book.medoid[t].item() == members[int(np.argmin(cost))]
        truth = labels[members[0]]
        assert _reference_distance(book.types[t].double().numpy(), centres[truth]) < 0.5


def test_outliers_and_max_types():
    desc, _, _ = _planted(n_types=4)
    outlier = np.array([[math.cos(2.9), math.sin(2.9), 0.1, 0.1, 9.0, 0.05]])
    book = learn_codebook(np.concatenate([desc, outlier]), threshold=1.5)
    assert len(book) == 4  # the singleton is not a type
    assert book.size.tolist() == [30, 30, 30, 30]
    assert len(learn_codebook(desc, threshold=1.5, max_types=2)) == 2
    with pytest.raises(ValueError):
        learn_codebook(desc[:, :5])


def test_soft_assign_weights():
    desc, _, _ = _planted(seed=2)
    book = learn_codebook(desc, threshold=1.5)
    w = soft_assign(book, desc[:10], tau=2.0).numpy()
    ref = np.array([[max(0.0, 1 - _reference_distance(x, t) / 2.0) for t in book.types.numpy()] for x in desc[:10]])
    np.testing.assert_allclose(w, ref, atol=1e-9)
    assert (w > 0).sum(1).min() >= 1


def test_cluster_medoids_brute_force():
    rng = np.random.default_rng(4)
    pts = rng.normal(size=(25, 3))
    dist = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    labels = rng.integers(-1, 4, 25)
    med = cluster_medoids(torch.tensor(dist), torch.tensor(labels), 5).numpy()
    for c in range(5):
        members = np.nonzero(labels == c)[0]
        if members.size == 0:
            assert med[c] == -1
        else:
            assert med[c] == members[np.argmin(dist[np.ix_(members, members)].sum(1))]


def test_blocked_dissimilarities_give_the_same_codebook(monkeypatch):
    # learn_codebook never holds the N x N dissimilarities: blocks of about chunk_elements (rows of N in the
    # sequential leader pass). Small blocks must give the codebook of one block per step.
    import graspnet_affordance.vision.codebook as cb

    desc, _, _ = _planted(seed=3, n_types=5, per_type=40)
    rng = np.random.default_rng(7)
    noise = np.stack([np.cos(a := rng.uniform(-3, 3, 60)), np.sin(a), rng.uniform(0, np.pi, 60),
                      rng.uniform(0, np.pi, 60), rng.uniform(0.3, 3, 60), rng.uniform(0.3, 3, 60)], 1)
    desc = np.concatenate([desc, noise])  # 200 planted + 60 scattered (small clusters, singletons)
    strength = torch.tensor(rng.uniform(0.2, 1.0, len(desc)))
    whole = learn_codebook(desc, strength, threshold=1.5, chunk_elements=1 << 30)
    sizes = []
    real = cb.pas_distance

    def spy(a, b, **kw):
        out = real(a, b, **kw)
        sizes.append(out.numel())
        return out

    monkeypatch.setattr(cb, "pas_distance", spy)
    small = learn_codebook(desc, strength, threshold=1.5, chunk_elements=600)
    assert max(sizes) <= 600 and len(sizes) > 3 * 20
    assert torch.equal(small.medoid, whole.medoid) and torch.equal(small.size, whole.size)
    torch.testing.assert_close(small.types, whole.types, rtol=0, atol=0)
    assert len(whole) >= 5
    with pytest.raises(ValueError, match="chunk_elements"):
        learn_codebook(desc, threshold=1.5, chunk_elements=0)


def _reference_matrix(desc):
    return np.array([[_reference_distance(a, b) for b in desc] for a in desc])


def test_leader_pass_is_the_sequential_leader_loop():
    desc, _, _ = _planted(seed=5, per_type=12)
    strength = np.random.default_rng(5).uniform(0.2, 1.0, len(desc))
    threshold = 0.25  # under the members' spread: the planted clusters split, by who leads first
    D = _reference_matrix(desc)
    d = torch.tensor(desc)
    labels, leaders = _leader_pass(_Dissimilarity(d, 4.0, 2.0, False), _leader_order(torch.tensor(strength), d),
                                   threshold)
    ref_labels, ref_leaders = np.full(len(desc), -1), []
    for i in np.argsort(-strength, kind="stable"):
        if ref_labels[i] >= 0:
            continue
        ref_labels[(ref_labels < 0) & (D[i] < threshold)] = len(ref_leaders)
        ref_labels[i] = len(ref_leaders)
        ref_leaders.append(i)
    assert leaders.tolist() == ref_leaders and labels.tolist() == ref_labels.tolist()
    assert len(ref_leaders) > 5  # the pass did split clusters


def test_one_refinement_round_reassigns_to_the_nearest_medoid_then_takes_new_medoids():
    desc, _, _ = _planted(seed=6, per_type=12)
    threshold = 0.3
    D = _reference_matrix(desc)
    d = torch.tensor(desc)
    dist = _Dissimilarity(d, 4.0, 2.0, False)
    labels0, leaders = _leader_pass(dist, _leader_order(None, d), threshold)
    labels, medoid = _refine_medoids(dist, labels0, leaders, threshold, 1, 1 << 16)
    lead = leaders.numpy()
    ref = np.where(D[:, lead].min(1) < threshold, D[:, lead].argmin(1), -1)
    ref[lead] = np.arange(len(lead))
    assert labels.tolist() == ref.tolist()
    for c in range(len(lead)):
        members = np.nonzero(ref == c)[0]
        cost = D[np.ix_(members, members)].sum(1)
        # the least summed D, the lowest index on a tie (a pair's two costs are one sum; the reference's
        # log ratios make them differ in the last bit)
        assert medoid[c].item() == members[np.nonzero(cost <= cost.min() + 1e-12)[0][0]]
    same_labels, same_medoid = _refine_medoids(dist, labels0, leaders, threshold, 0, 1 << 16)
    assert torch.equal(same_labels, labels0) and torch.equal(same_medoid, leaders)  # no round: the leader pass


def test_types_are_the_largest_clusters_of_at_least_min_size():
    labels = torch.tensor([0, 0, 1, 2, 2, 2, -1, 3, 3, 4, 4])
    keep, size = _largest_clusters(labels, 6, min_size=2, max_types=None)
    assert size.tolist() == [2, 1, 3, 2, 2, 0] and keep.tolist() == [2, 0, 3, 4]  # ties by index
    assert _largest_clusters(labels, 6, min_size=2, max_types=2)[0].tolist() == [2, 0]
    assert _largest_clusters(labels, 6, min_size=3, max_types=None)[0].tolist() == [2]


def test_leaders_go_strongest_first_and_bad_strengths_are_named():
    d = torch.zeros(4, 6)
    assert _leader_order(torch.tensor([0.1, 0.5, 0.5, 0.9]), d).tolist() == [3, 1, 2, 0]
    assert _leader_order(None, d).tolist() == [0, 1, 2, 3]
    with pytest.raises(ValueError, match="strength"):
        learn_codebook(np.ones((4, 6)), np.ones(3), threshold=1.0)
    with pytest.raises(ValueError, match="threshold"):
        learn_codebook(np.ones((4, 6)), threshold=0.0)
    with pytest.raises(ValueError, match="at least one"):
        learn_codebook(np.ones((0, 6)), threshold=1.0)


def test_the_codebook_threshold_has_one_default():
    import inspect

    from graspnet_affordance.detection import LearningConfig
    from graspnet_affordance.vision.codebook import CODEBOOK_THRESHOLD

    assert inspect.signature(learn_codebook).parameters["threshold"].default == CODEBOOK_THRESHOLD
    assert LearningConfig().codebook_threshold == CODEBOOK_THRESHOLD == 4.0  # the visual stages' value (Table 8.1)
