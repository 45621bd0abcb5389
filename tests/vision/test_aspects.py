"""Aspect sphere and torch mean shift against scikit-learn, a numpy reference and closed forms."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from sklearn.cluster import MeanShift
from sklearn.metrics import adjusted_rand_score

from graspnet_affordance.vision.aspects import (
    _climb,
    _label_points,
    _mode_strength,
    _prune_modes,
    _strength_order,
    camera_in_object,
    cluster_aspects,
    farthest_point_sampling,
    latitude,
    mean_shift,
    pad_groups,
)


def _blobs(rng, n_clusters=4, n=60, d=3, spread=0.25):
    centres = rng.uniform(-3, 3, (n_clusters, d))
    return np.concatenate([rng.normal(c, spread, (n, d)) for c in centres]), np.repeat(np.arange(n_clusters), n)


@pytest.mark.parametrize("seed", range(3))
def test_flat_kernel_matches_sklearn(seed):
    rng = np.random.default_rng(seed)
    X, _ = _blobs(rng, d=6 if seed == 2 else 3, spread=0.4)
    ref = MeanShift(bandwidth=1.0).fit(X).labels_
    got = mean_shift(torch.tensor(X), 1.0, kernel="flat").labels.numpy()
    assert adjusted_rand_score(ref, got) >= 0.99


def _numpy_gaussian_mean_shift(X, h, iters=300, tol=1e-3):
    """Reference: each seed climbs separately; modes closer than h merged, strongest first."""
    modes = []
    for x in X:
        y = x.copy()
        for _ in range(iters):
            w = np.exp(-0.5 * ((X - y) ** 2).sum(1) / h**2)
            new = w @ X / w.sum()
            done = np.linalg.norm(new - y) <= tol * h
            y = new
            if done:
                break
        modes.append(y)
    modes = np.array(modes)
    dens = np.array([np.exp(-0.5 * ((X - m) ** 2).sum(1) / h**2).sum() for m in modes])
    kept = []
    for i in np.argsort(-dens, kind="stable"):
        if all(np.linalg.norm(modes[i] - modes[k]) > h for k in kept):
            kept.append(i)
    centres = modes[kept]
    return np.argmin(((X[:, None] - centres[None]) ** 2).sum(-1), 1), centres


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_gaussian_kernel_matches_numpy_reference_and_planted_clusters(dtype):
    rng = np.random.default_rng(5)
    X, truth = _blobs(rng, n_clusters=3, n=40, spread=0.3)
    ref, ref_centres = _numpy_gaussian_mean_shift(X, 0.5)
    res = mean_shift(torch.tensor(X, dtype=dtype), 0.5)
    assert res.labels.dtype == torch.long and res.centres.dtype == dtype
    assert adjusted_rand_score(ref, res.labels.numpy()) == 1.0
    assert adjusted_rand_score(truth, res.labels.numpy()) == 1.0
    got = res.centres.double().numpy()
    assert np.allclose(np.sort(got, 0), np.sort(ref_centres, 0), atol=1e-2)


def test_batched_with_padding_equals_one_by_one():
    rng = np.random.default_rng(7)
    Xa, _ = _blobs(rng, n=30)
    Xb, _ = _blobs(rng, n_clusters=2, n=20)
    x = torch.zeros(2, len(Xa), 3, dtype=torch.float64)
    x[0], x[1, : len(Xb)] = torch.tensor(Xa), torch.tensor(Xb)
    mask = torch.zeros(2, len(Xa), dtype=torch.bool)
    mask[0], mask[1, : len(Xb)] = True, True
    res = mean_shift(x, torch.tensor([0.8, 0.6], dtype=torch.float64), mask)
    a = mean_shift(torch.tensor(Xa), 0.8)
    b = mean_shift(torch.tensor(Xb), 0.6)
    assert torch.equal(res.labels[0], a.labels) and torch.equal(res.labels[1, : len(Xb)], b.labels)
    assert (res.labels[1, len(Xb):] == -1).all()
    assert res.n_clusters.tolist() == [int(a.n_clusters), int(b.n_clusters)]


def test_mean_shift_rejects_bad_input():
    with pytest.raises(ValueError, match="bandwidth"):
        mean_shift(torch.zeros(5, 2), 0.0)
    with pytest.raises(ValueError, match="kernel"):
        mean_shift(torch.zeros(5, 2), 1.0, kernel="box")
    with pytest.raises(ValueError, match="shape"):
        mean_shift(torch.zeros(5), 1.0)
    with pytest.raises(ValueError, match="mask"):
        mean_shift(torch.zeros(2, 5, 2), 1.0, torch.ones(2, 4, dtype=torch.bool))
    with pytest.raises(ValueError, match="non-finite"):
        mean_shift(torch.tensor([[0.0, 1.0], [float("nan"), 0.0]]), 1.0)


@pytest.mark.parametrize("kernel", ["gaussian", "flat"])
def test_one_climbing_step_is_the_kernel_weighted_mean_of_the_real_points(kernel):
    rng = np.random.default_rng(11)
    X = rng.normal(size=(2, 9, 3))
    mask = np.ones((2, 9), bool)
    mask[1, 6:] = False
    h = np.array([0.9, 1.4])
    x = torch.tensor(np.where(mask[..., None], X, 0.0))
    y, y_prev = _climb(x, torch.tensor(mask), torch.tensor(h).view(2, 1, 1), kernel, max_iter=1, tol=1e-3)
    for b in range(2):
        real = X[b][mask[b]]
        for i in range(9):
            if not mask[b, i]:  # padding seeds stay put
                assert np.array_equal(y[b, i].numpy(), np.zeros(3))
                continue
            d2 = ((real - X[b, i]) ** 2).sum(1)
            w = np.exp(-0.5 * d2 / h[b] ** 2) if kernel == "gaussian" else (d2 <= h[b] ** 2).astype(float)
            assert np.allclose(y[b, i].numpy(), w @ real / w.sum())
    assert torch.equal(y_prev, x)  # one step: every seed stood at its point before it


def test_flat_strength_counts_the_points_within_the_bandwidth_of_the_last_start():
    rng = np.random.default_rng(12)
    X = rng.normal(size=(1, 12, 2))
    y_prev = rng.normal(size=(1, 12, 2))
    mask = np.ones((1, 12), bool)
    mask[0, -2:] = False
    s = _mode_strength(torch.tensor(y_prev + 5.0), torch.tensor(y_prev), torch.tensor(X), torch.tensor(mask),
                       torch.tensor(0.8).view(1, 1, 1), "flat")[0].numpy()
    ref = (((y_prev[0][:, None] - X[0][mask[0]][None]) ** 2).sum(-1) <= 0.64).sum(1)
    assert np.array_equal(s[:-2], ref[:-2]) and (s[-2:] == -1).all()


def test_strength_order_is_scikit_learns_reverse_sort_of_strength_and_centre():
    rng = np.random.default_rng(13)
    y = rng.integers(0, 3, (3, 20, 2)).astype(float)  # ties in strength and in coordinates
    strength = rng.integers(0, 4, (3, 20)).astype(float)
    got = _strength_order(torch.tensor(y), torch.tensor(strength)).numpy()
    for b in range(3):
        ref = sorted(range(20), key=lambda i: (strength[b, i], tuple(y[b, i])), reverse=True)
        assert got[b].tolist() == ref


def test_mode_pruning_is_the_greedy_loop_in_order_of_strength():
    rng = np.random.default_rng(14)
    y = rng.uniform(0, 3, (2, 25, 2))
    order = np.stack([rng.permutation(25) for _ in range(2)])
    mask = np.ones((2, 25), bool)
    mask[1, 20:] = False
    h = np.array([0.7, 1.1])
    keep = _prune_modes(torch.tensor(y), torch.tensor(order), torch.tensor(mask), torch.tensor(h).view(2, 1, 1))
    for b in range(2):
        kept = []
        for i in order[b]:
            if mask[b, i] and all(np.linalg.norm(y[b, i] - y[b, k]) > h[b] for k in kept):
                kept.append(i)
        assert sorted(kept) == torch.nonzero(keep[b]).flatten().tolist()


def test_points_join_their_nearest_kept_mode_numbered_in_strength_order():
    x = torch.tensor([[[0.0], [0.2], [5.0], [5.3], [9.0], [0.0]]], dtype=torch.float64)
    y = torch.tensor([[[0.1], [0.1], [5.1], [5.1], [9.0], [0.0]]], dtype=torch.float64)
    keep = torch.tensor([[False, True, True, False, True, False]])
    order = torch.tensor([[2, 3, 4, 1, 0, 5]])  # mode 2 strongest, then 4, then 1
    mask = torch.tensor([[True] * 5 + [False]])
    res = _label_points(x, y, keep, order, mask)
    assert res.labels.tolist() == [[2, 2, 0, 0, 1, -1]]
    assert res.centres[0, :, 0].tolist() == [5.1, 9.0, 0.1] and res.n_clusters.tolist() == [3]


def test_pad_groups_lays_each_group_out_in_one_row_in_item_order():
    groups = torch.tensor([7, 2, 7, 7, 4, 2])
    slots = pad_groups(groups)
    assert slots.ids.tolist() == [2, 4, 7]
    padded = torch.full(slots.mask.shape, -1)
    padded[slots.row, slots.col] = torch.arange(6)
    assert padded.tolist() == [[1, 5, -1], [4, -1, -1], [0, 2, 3]]
    assert torch.equal(slots.mask, padded >= 0)


def test_camera_direction_and_x_axis_in_the_object_frame():
    rot = Rotation.random(4, random_state=1)
    p = np.random.default_rng(1).normal(0, 0.3, (4, 3)) + [0, 0, 1.0]
    x, y, z, w = rot.as_quat().T
    q = torch.tensor(np.stack([w, x, y, z], -1))
    d, xd = camera_in_object(torch.tensor(p), q)
    R = rot.as_matrix()
    cam = -np.einsum("nji,nj->ni", R, p)  # R^T (0 - p)
    assert np.allclose(d.numpy(), cam / np.linalg.norm(cam, axis=1, keepdims=True))
    assert np.allclose(xd.numpy(), R[:, 0, :])  # R^T e_x is the first row of R
    lat = latitude(d, torch.tensor([[0.0, 0.0, 2.0]]).expand(4, 3))
    assert np.allclose(lat[:, 0].numpy(), np.arcsin(d[:, 2].numpy()))


def test_symmetric_types_cluster_into_latitude_bands():
    rng = np.random.default_rng(3)
    n = 80
    lat = np.where(np.arange(n) < n // 2, np.radians(-40), np.radians(30)) + rng.normal(0, 0.03, n)
    lon = rng.uniform(0, 2 * np.pi, n)  # any longitude: a band, not a cap
    d = np.stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)], -1)
    # A unidirectional group in the same call: two caps.
    u = np.concatenate([rng.normal([1, 0, 0], 0.03, (30, 3)), rng.normal([0, 1, 0], 0.03, (30, 3))])
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    direction = torch.tensor(np.concatenate([d, u]))
    xdir = torch.tensor(np.tile([0.0, 0.0, 1.0], (n + 60, 1)))
    groups = torch.tensor([0] * n + [1] * 60)
    sym = torch.tensor([True] * n + [False] * 60)
    axis = torch.tensor(np.tile([0.0, 0.0, 1.0], (n + 60, 1)))
    cl = cluster_aspects(direction, xdir, groups, sym, axis).numpy()
    assert adjusted_rand_score(np.arange(n) < n // 2, cl[:n]) == 1.0
    assert adjusted_rand_score(np.arange(60) < 30, cl[n:]) == 1.0


def test_farthest_point_sampling_matches_greedy_loop():
    rng = np.random.default_rng(4)
    X = rng.normal(size=(50, 3))
    got = farthest_point_sampling(torch.tensor(X)[None], 6)[0].numpy()
    sel = [0]
    for _ in range(5):
        dist = np.min(np.linalg.norm(X[:, None] - X[sel][None], axis=-1), 1)
        sel.append(int(np.argmax(dist)))
    assert got.tolist() == sel
