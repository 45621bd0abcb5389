"""Sliding-window hypotheses (seed §7.3.2): histograms, the torch linear SVM vs scikit-learn, scanning."""

import numpy as np
import pytest
import torch
from sklearn.svm import LinearSVC

from graspnet_affordance.matching.window import (
    scan_windows,
    train_linear_svm,
    window_histograms,
    window_hypotheses,
)


def test_histograms_match_a_brute_force_count():
    g = torch.Generator().manual_seed(0)
    loc = torch.rand(50, 2, generator=g, dtype=torch.float64) * 100
    w = torch.rand(50, 4, generator=g, dtype=torch.float64)
    windows = torch.tensor([[0.0, 0.0, 60.0, 60.0], [30.0, 20.0, 90.0, 50.0]], dtype=torch.float64)
    h = window_histograms(loc, w, windows, grid=(2, 3))
    for k, (x0, y0, x1, y1) in enumerate(windows.tolist()):
        ref = np.zeros((2, 3, 4))
        for (x, y), wt in zip(loc.tolist(), w.numpy(), strict=True):
            if x0 <= x < x1 and y0 <= y < y1:
                ref[int((x - x0) / (x1 - x0) * 2), int((y - y0) / (y1 - y0) * 3)] += wt
        ref = ref.reshape(-1)
        np.testing.assert_allclose(h[k].numpy(), ref / np.linalg.norm(ref), atol=1e-12)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_linear_svm_agrees_with_scikit_learn(dtype):
    rng = np.random.default_rng(0)
    n, d = 200, 12
    x = rng.normal(size=(n, d))
    true_w = rng.normal(size=d)
    y = np.where(x @ true_w + 0.3 * rng.normal(size=n) > 0, 1, -1)  # not quite separable
    svm = train_linear_svm(torch.tensor(x, dtype=dtype), torch.tensor(y), C=1.0)
    ref = LinearSVC(C=1.0, loss="squared_hinge", intercept_scaling=100.0, tol=1e-8, max_iter=20000).fit(x, y)
    ours = svm.decision(torch.tensor(x, dtype=dtype)).double().numpy()
    theirs = ref.decision_function(x)
    assert np.mean(np.sign(ours) == np.sign(theirs)) > 0.98
    assert abs(np.mean(np.sign(ours) == y) - ref.score(x, y)) < 0.02
    np.testing.assert_allclose(svm.w.double().numpy(), ref.coef_[0], atol=0.05, rtol=0.05)


def test_separable_planted_histograms_are_separated():
    rng = np.random.default_rng(1)
    pos = rng.dirichlet(np.r_[np.full(5, 5.0), np.full(5, 0.3)], 40)
    neg = rng.dirichlet(np.r_[np.full(5, 0.3), np.full(5, 5.0)], 60)
    x = torch.tensor(np.concatenate([pos, neg]))
    y = torch.tensor(np.r_[np.ones(40), -np.ones(60)])
    svm = train_linear_svm(x, y)
    assert bool(((svm.decision(x) > 0) == (y > 0)).all())


def test_scanning_finds_the_planted_window():
    rng = np.random.default_rng(2)
    T = 3
    # target: type 0 PAS in the left half of a 40x40 window, type 1 in its right half; clutter: type 2 anywhere
    def target(x0, y0, n=12):
        a = np.c_[rng.uniform(x0, x0 + 20, n), rng.uniform(y0, y0 + 40, n)]
        b = np.c_[rng.uniform(x0 + 20, x0 + 40, n), rng.uniform(y0, y0 + 40, n)]
        return np.r_[a, b], np.r_[np.zeros(n, int), np.ones(n, int)]
    train_x, train_y = [], []
    for _ in range(20):
        loc, t = target(0, 0)
        clutter = rng.uniform(0, 40, (6, 2))
        loc, t = np.r_[loc, clutter], np.r_[t, np.full(6, 2)]
        train_x.append(window_histograms(torch.tensor(loc), torch.nn.functional.one_hot(torch.tensor(t), T).double(),
                                         torch.tensor([[0.0, 0.0, 40.0, 40.0]]))[0])
        train_y.append(1)
        neg = rng.uniform(0, 40, (20, 2))
        nt = rng.integers(0, T, 20)
        train_x.append(window_histograms(torch.tensor(neg), torch.nn.functional.one_hot(torch.tensor(nt), T).double(),
                                         torch.tensor([[0.0, 0.0, 40.0, 40.0]]))[0])
        train_y.append(-1)
    svm = train_linear_svm(torch.stack(train_x), torch.tensor(train_y))
    loc, t = target(120, 60)
    clutter = rng.uniform(0, 200, (80, 2))
    loc, t = np.r_[loc, clutter], np.r_[t, rng.integers(0, T, 80)]
    windows, scales = scan_windows(200, 160, (40, 40), [0.8, 1.0, 1.25], stride=0.125)
    hyp = window_hypotheses(svm, torch.tensor(loc), torch.nn.functional.one_hot(torch.tensor(t), T).double(),
                            windows, scales, top_k=5)
    assert np.linalg.norm(hyp.centre[0].numpy() - [140, 80]) <= 10  # a quarter window
    assert float(hyp.scale[0]) == pytest.approx(1.0, abs=0.3)
    assert bool((hyp.score[:-1] >= hyp.score[1:]).all())
