"""Stereo pairing (Eq. 7.3) and stereo TPS-RPM (Algorithm 8)."""

import numpy as np
import pytest
import torch
from test_tps_rpm import FAST, _planted, _spread, _tol

from graspnet_affordance.matching import epipolar_error, stereo_candidate_pairs, stereo_tps_rpm, tps_rpm
from graspnet_affordance.matching.stereo import EPIPOLAR_WEIGHT, StereoTPSRPM

EPS = np.finfo(np.float64).eps


def test_candidate_pairs_equal_brute_force_eq_7_3():
    g = torch.Generator().manual_seed(0)
    lc, rc = torch.rand(7, 2, generator=g).double() * 10, torch.rand(5, 2, generator=g).double() * 10
    ls, rs = torch.rand(7, generator=g).double() + 0.5, torch.rand(5, generator=g).double() + 0.5
    li, ri, cost = stereo_candidate_pairs(lc, ls, rc, rs, k=6, sigma=2.0)
    ref = np.array([[np.exp((lc[i, 1] - rc[j, 1]).item() ** 2 / 4.0) * max(ls[i] / rs[j], rs[j] / ls[i]).item()
                     for j in range(5)] for i in range(7)])
    order = np.argsort(ref, axis=None)[:6]
    np.testing.assert_array_equal(li.numpy() * 5 + ri.numpy(), order)
    # exp of a log cost (up to ~25 here) formed in other operations: relative round-off ~ eps |log cost|
    np.testing.assert_allclose(cost.numpy(), ref.flatten()[order], rtol=64 * EPS * (1 + np.log(ref.max())), atol=0)
    with pytest.raises(ValueError):
        stereo_candidate_pairs(lc, -ls, rc, rs, k=2)


def test_epipolar_error_equals_direct_formula():
    g = torch.Generator().manual_seed(1)
    left, right = torch.rand(2, 9, 2, generator=g).double(), torch.rand(2, 9, 2, generator=g).double()
    F = torch.randn(3, 3, generator=g).double()
    hl = np.c_[left[1].numpy(), np.ones(9)]
    hr = np.c_[right[1].numpy(), np.ones(9)]
    ref = np.sqrt(sum((hl[a] @ F.numpy() @ hr[a]) ** 2 for a in range(9)))
    # each residual hl^T F hr cancels from terms of total size |hl|^T |F| |hr|: round-off relative to those
    size = np.sqrt(sum((np.abs(hl[a]) @ np.abs(F.numpy()) @ np.abs(hr[a])) ** 2 for a in range(9)))
    np.testing.assert_allclose(epipolar_error(left, right, F)[1].item(), ref, rtol=0, atol=64 * EPS * size)
    # rectified default: the y difference
    expect = (left[0, :, 1] - right[0, :, 1]).norm().item()
    np.testing.assert_allclose(epipolar_error(left, right)[0].item(), expect, rtol=64 * EPS, atol=0)


def test_uncoupled_stereo_is_two_single_matches_and_score_adds_up():
    model, scene, _, _ = _planted(B=2)
    right = scene + torch.tensor([0.3, 0.0], dtype=scene.dtype)  # horizontal disparity
    res = stereo_tps_rpm(model, scene, right[:, :40], stereo_coupling=0.0, epipolar_weight=0.7, **FAST)
    # The stereo match runs both views in one program: compare at each single match's precision (_spread).
    lone, s_left = _spread(lambda sc: tps_rpm(model, sc, **FAST), scene)
    rone, s_right = _spread(lambda sc: tps_rpm(model, sc, **FAST), right[:, :40])
    torch.testing.assert_close(res.left.warped, lone.warped, rtol=0, atol=_tol(s_left["warped"], lone.warped))
    torch.testing.assert_close(res.right.warped, rone.warped, rtol=0, atol=_tol(s_right["warped"], rone.warped))
    assert res.right.assignment.shape == (2, 30, 40)
    tol = _tol(s_left["score"], lone.score) + _tol(s_right["score"], rone.score) + 64 * EPS * float(res.epipolar.max())
    torch.testing.assert_close(res.score, lone.score + rone.score - 0.7 * res.epipolar, rtol=0, atol=tol)


def test_coupling_pulls_the_two_warps_together():
    model, scene, _, _ = _planted(B=2, n_out=30)
    right = scene.clone()
    right[:, :30] = right[:, :30] * torch.tensor([1.0, 1.08], dtype=scene.dtype)  # a different shape
    free = stereo_tps_rpm(model, scene, right, stereo_coupling=0.0, **FAST)
    tied = stereo_tps_rpm(model, scene, right, stereo_coupling=0.5, **FAST)

    def gap(r):
        return (r.left.affine[:, 1:] - r.right.affine[:, 1:]).norm() + (r.left.warp - r.right.warp).norm()

    assert gap(tied) < gap(free)
    assert torch.isfinite(tied.score).all()


def test_default_epipolar_weight_is_table_8_1s_wepi():
    assert EPIPOLAR_WEIGHT == 0.01
    model, scene, _, _ = _planted(B=2)
    right = scene + torch.tensor([0.3, 0.05], dtype=scene.dtype)  # a vertical offset: a non-zero epipolar error
    cfg = dict(t_final=0.1, anneal_rate=0.7)
    res = stereo_tps_rpm(model, scene, right, **cfg)
    assert (res.epipolar > 0.1).all()
    # the same program as an explicit weight; the score adds up to the round-off of three terms
    explicit = stereo_tps_rpm(model, scene, right, epipolar_weight=EPIPOLAR_WEIGHT, **cfg)
    assert torch.equal(res.score, explicit.score)
    size = float((res.left.score.abs() + res.right.score.abs() + res.epipolar).max())
    torch.testing.assert_close(res.score, res.left.score + res.right.score - 0.01 * res.epipolar, rtol=0,
                               atol=4 * EPS * size)
    assert StereoTPSRPM().epipolar_weight == EPIPOLAR_WEIGHT
