"""Sliding-window hypotheses (seed §7.3.2): histograms, the torch linear SVM vs scikit-learn, scanning."""

import numpy as np
import pytest
import torch
from sklearn.svm import LinearSVC

from graspnet_affordance.matching.window import (
    TILE_GRID,
    PolynomialSVM,
    box_iou_pairs,
    integral_histogram,
    pixel_histograms,
    scan_grid,
    scan_windows,
    tiled_histograms,
    top_windows,
    train_linear_svm,
    window_histograms,
    window_hypotheses,
)

EPS = np.finfo(np.float64).eps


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
        # sums of at most 50 weights in [0, 1], normalised: a few dozen eps of values at most 1, either side
        np.testing.assert_allclose(h[k].numpy(), ref / np.linalg.norm(ref), rtol=0, atol=128 * EPS)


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
    # f(w, b) = |w|^2 / 2 + C sum max(0, 1 - y (x w + b))^2 is ours; scikit-learn's differs by (b / 100)^2 / 2.
    # f is quadratic wherever the set of margin violators is fixed, so Newton steps on that set reach its
    # minimiser theta* to round-off: the float64 reference.
    X1 = np.c_[x, np.ones(n)]

    def gradient_and_hessian(t):
        m = 1 - y * (X1 @ t)
        act = m > 0
        g = np.r_[t[:d], 0.0] - 2 * ((m * y)[act, None] * X1[act]).sum(0)
        return g, np.diag(np.r_[np.ones(d), 0.0]) + 2 * X1[act].T @ X1[act], act

    def f(t):
        return 0.5 * t[:d] @ t[:d] + (np.maximum(0, 1 - y * (X1 @ t)) ** 2).sum()

    best = np.zeros(d + 1)
    for _ in range(10):
        g, H, _ = gradient_and_hessian(best)
        best = best - np.linalg.solve(H, g)
    g, H, act = gradient_and_hessian(best)
    assert np.linalg.norm(g) <= 64 * EPS * n * np.abs(X1).max() * (1 + np.abs(best).sum())  # stationary
    # Ours minimises f as far as its stopping rule reaches: L-BFGS stops once the loss changes by less than
    # 1e-12, or by less than the loss's round-off in dtype (a sum of n terms: n eps f), and converges
    # superlinearly, so the gap left is of the order of that change (100 of it allowed). A wrong C or a
    # missing intercept leaves a gap of order 1.
    ours = np.r_[svm.w.double().numpy(), float(svm.b)]
    gap = f(ours) - f(best)  # >= 0 up to the round-off of evaluating f in float64
    assert -n * EPS * f(best) <= gap <= 100 * max(1e-12, n * torch.finfo(dtype).eps * f(best))
    # And scikit-learn's solution against ours: where two points have the same violators so does the segment
    # between them (margins are affine along it), f is quadratic there with Hessian H, and
    # |theta_1 - theta_2| <= (|grad f(theta_1)| + |grad f(theta_2)|) / lambda_min(H).
    theirs = np.r_[ref.coef_[0], ref.intercept_[0]]
    (g_ours, _, act_ours), (g_theirs, _, act_theirs) = gradient_and_hessian(ours), gradient_and_hessian(theirs)
    assert (act_ours == act).all() and (act_theirs == act).all()
    roundoff = 64 * EPS * n * np.abs(X1).max() * (1 + np.abs(best).sum())  # of the float64 gradients
    bound = (np.linalg.norm(g_ours) + np.linalg.norm(g_theirs) + 2 * roundoff) / np.linalg.eigvalsh(H)[0]
    assert np.linalg.norm(ours - theirs) <= bound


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
                                         torch.tensor([[0.0, 0.0, 40.0, 40.0]]), grid=(3, 3))[0])
        train_y.append(1)
        neg = rng.uniform(0, 40, (20, 2))
        nt = rng.integers(0, T, 20)
        train_x.append(window_histograms(torch.tensor(neg), torch.nn.functional.one_hot(torch.tensor(nt), T).double(),
                                         torch.tensor([[0.0, 0.0, 40.0, 40.0]]), grid=(3, 3))[0])
        train_y.append(-1)
    svm = train_linear_svm(torch.stack(train_x), torch.tensor(train_y))
    loc, t = target(120, 60)
    clutter = rng.uniform(0, 200, (80, 2))
    loc, t = np.r_[loc, clutter], np.r_[t, rng.integers(0, T, 80)]
    windows, scales = scan_windows(200, 160, (40, 40), [0.8, 1.0, 1.25], stride=0.125)
    hyp = window_hypotheses(svm, torch.tensor(loc), torch.nn.functional.one_hot(torch.tensor(t), T).double(),
                            windows, scales, grid=(3, 3), top_k=5)
    assert np.linalg.norm(hyp.centre[0].numpy() - [140, 80]) <= 10  # a quarter window
    # The scale: every scanned scale (0.8, 1, 1.25) is within 0.3 of 1, so that cannot fail; instead the
    # detection criterion of PASCAL VOC, an intersection over union of at least 1/2 with the planted window.
    half = 20.0 * float(hyp.scale[0])
    (cx, cy), (x0, y0, x1, y1) = hyp.centre[0].tolist(), (120.0, 60.0, 160.0, 100.0)
    inter = max(0.0, min(cx + half, x1) - max(cx - half, x0)) * max(0.0, min(cy + half, y1) - max(cy - half, y0))
    assert inter / ((2 * half) ** 2 + 40.0**2 - inter) >= 0.5
    assert bool((hyp.score[:-1] >= hyp.score[1:]).all())


# --- the seed's detector: summed-area tables, the polynomial C-SVC, batched scanning ----------------------------


def _pas(n, T, size, seed):
    g = torch.Generator().manual_seed(seed)
    loc = torch.rand(n, 2, generator=g, dtype=torch.float64) * torch.tensor(size, dtype=torch.float64)
    return loc, torch.rand(n, T, generator=g, dtype=torch.float64)


def test_table_histograms_are_the_brute_force_count_where_tile_borders_are_whole_pixels():
    loc, w = _pas(80, 5, (120, 90), 0)
    # tile borders at whole pixels (sizes multiples of the grid): the same sets as the continuous count
    windows = torch.tensor([[0.0, 0.0, 60.0, 60.0], [30.0, 12.0, 90.0, 72.0], [-12.0, 30.0, 48.0, 90.0]],
                           dtype=torch.float64)
    table = integral_histogram(loc, w, (120, 90))
    got = tiled_histograms(table, windows, (3, 4))
    ref = window_histograms(loc.clamp(0, None), w, windows, grid=(3, 4))
    # partial sums of at most 80 weights in [0, 1] formed in two different orders: 80 eps of a sum of at most
    # 80, normalised by a norm of the same order
    torch.testing.assert_close(got, ref, rtol=0, atol=256 * EPS)
    # and the direct count equals the table for any window (borders rounded the same way)
    g = torch.Generator().manual_seed(1)
    lo = torch.rand(40, 2, generator=g, dtype=torch.float64) * 100 - 10
    windows = torch.cat([lo, lo + 10 + torch.rand(40, 2, generator=g, dtype=torch.float64) * 60], 1)
    torch.testing.assert_close(pixel_histograms(loc, w, windows, (6, 5), (120, 90)),
                               tiled_histograms(table, windows, (6, 5)), rtol=0, atol=256 * EPS)
    # batched windows: leading dims carried through
    assert tiled_histograms(table, windows.view(8, 5, 4), (6, 5)).shape == (8, 5, 6 * 5 * 5)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_polynomial_svm_decision_is_scikit_learns(dtype):
    from sklearn.svm import SVC

    rng = np.random.default_rng(0)
    x = rng.dirichlet(np.ones(20), 300)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = (x[:, :5].sum(1) > x[:, 5:10].sum(1)).astype(int)
    svms = [SVC(kernel="poly", degree=d, gamma=1.0, coef0=1.0, C=c).fit(x, y) for d, c in ((10, 1.0), (3, 10.0))]
    probe = rng.dirichlet(np.ones(20), 50)
    probe /= np.linalg.norm(probe, axis=1, keepdims=True)
    for svc, d in zip(svms, (10, 3), strict=True):
        ours = PolynomialSVM(torch.tensor(svc.support_vectors_, dtype=dtype),
                             torch.tensor(svc.dual_coef_[0], dtype=dtype), torch.tensor(svc.intercept_[0], dtype=dtype),
                             torch.tensor(1.0, dtype=dtype), 1.0, d)
        got = ours.decision(torch.tensor(probe, dtype=dtype)).double().numpy()
        ref = svc.decision_function(probe)
        # each kernel value (1 + <x, y>)^d <= 2^d carries d eps relative error; V of them weighted by |dual| <= C
        eps = torch.finfo(dtype).eps
        bound = 4 * d * eps * (np.abs(svc.dual_coef_).sum() * 2.0**d + abs(svc.intercept_[0]))
        np.testing.assert_allclose(got, ref, rtol=0, atol=bound)
    # a batch of two classifiers (padded support: dual 0) gives each one's decision
    V = max(len(s.support_vectors_) for s in svms)
    pad = lambda a, n: np.concatenate([a, np.zeros((n - len(a), *a.shape[1:]))])  # noqa: E731
    batch = PolynomialSVM(torch.tensor(np.stack([pad(s.support_vectors_, V) for s in svms])),
                          torch.tensor(np.stack([pad(s.dual_coef_[0], V) for s in svms])),
                          torch.tensor([s.intercept_[0] for s in svms]), torch.ones(2), 1.0, 10)
    got = batch.decision(torch.tensor(probe)[None].expand(2, -1, -1))
    np.testing.assert_allclose(got[0].numpy(), svms[0].decision_function(probe), rtol=1e-9, atol=1e-9)


def test_scan_grid_and_top_windows_against_a_sequential_reference():
    base = torch.tensor([[20.0, 30.0], [50.0, 40.0]], dtype=torch.float64)
    scales = torch.tensor([0.8, 1.0, 2.5], dtype=torch.float64)
    windows, sc, valid = scan_grid(torch.tensor([10.0, 10.0, 30.0, 20.0]), base, scales, 5.0, (100, 90))
    assert windows.shape == (2, 3 * 5 * 3, 4) and sc.shape == valid.shape == (2, 45)
    centres = (windows[..., :2] + windows[..., 2:]) / 2
    assert set(map(tuple, centres[0].tolist())) == {(x, y) for x in (10.0, 15, 20, 25, 30) for y in (10.0, 15, 20)}
    torch.testing.assert_close(windows[..., 2:] - windows[..., :2], base[:, None] * sc[..., None])
    # the largest windows of model 1 (125 x 100 pixels) do not fit the 100 x 90 image; all others do
    assert valid[0].all() and valid[1].tolist() == [s < 2.5 for s in sc[1].tolist()]
    g = torch.Generator().manual_seed(4)
    score = torch.randn(2, 45, generator=g, dtype=torch.float64)
    idx, found = top_windows(score, windows, valid, 6, 0.3)
    for m in range(2):  # greedy NMS, one window at a time
        order = [int(i) for i in torch.argsort(score[m], descending=True) if valid[m, i]]
        picked = []
        for i in order:
            if all(float(box_iou_pairs(windows[m, j], windows[m, i][None])[0]) <= 0.3 for j in picked):
                picked.append(i)
        n = min(6, len(picked))
        assert idx[m, :n].tolist() == picked[:n] and found[m].tolist() == [k < n for k in range(6)]


def test_histograms_default_to_table_8_1s_tile_grid():
    # one default for every histogram (Table 8.1: 6 x 5 tiles), the same whichever function computes it
    assert TILE_GRID == (6, 5)
    loc, w = _pas(60, 4, (120, 90), 3)
    windows = torch.tensor([[0.0, 0.0, 60.0, 50.0], [30.0, 10.0, 90.0, 60.0]], dtype=torch.float64)
    direct = window_histograms(loc, w, windows)
    assert direct.shape == (2, 6 * 5 * 4)
    torch.testing.assert_close(direct, window_histograms(loc, w, windows, grid=(6, 5)), rtol=0, atol=0)
    # tile borders at whole pixels here (10 x 10 tiles): the table reads the same counts
    table = integral_histogram(loc, w, (120, 90))
    torch.testing.assert_close(tiled_histograms(table, windows), direct, rtol=0, atol=256 * EPS)
