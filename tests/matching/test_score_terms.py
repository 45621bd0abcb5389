"""The matching score's terms (seed §2.4.2) against their closed forms."""

import math

import pytest
import torch

from graspnet_affordance.matching import tps_fit
from graspnet_affordance.matching.score import (
    ScoreWeights,
    affine_deviation,
    bending_term,
    distance_term,
    matched_points,
    matching_score,
    radius_sq,
)

EPS64 = torch.finfo(torch.float64).eps


def _rotation(theta, scale):
    c, s = torch.cos(theta), torch.sin(theta)
    return scale[:, None, None] * torch.stack([c, s, -s, c], -1).reshape(-1, 2, 2)


def test_matched_points_is_the_max_above_one_over_n_test():
    N = 4
    a = torch.full((3, 5, 6), 0.01, dtype=torch.float64)
    a[:, 0, 1] = 0.25 + 1e-9  # just above 1/N: matched
    a[:, 1, 2] = 0.25  # exactly 1/N: not matched (strict test)
    a[:, 2, 0] = 0.25 - 1e-9
    a[:, 3, 3] = 0.9
    a[:, 4, 5] = 0.9  # only in a padded column
    scene_mask = torch.tensor([True, True, True, True, False, False]).expand(3, 6).clone()
    model_mask = torch.ones(3, 5, dtype=torch.bool)
    model_mask[1, 3] = False
    scene_mask[2] = False  # a scene without real points: nothing is matched
    a = a * scene_mask[:, None, :]  # the soft-assign of masked columns is 0
    got = matched_points(a, model_mask, scene_mask)
    expect = torch.tensor([True, False, False, True, False])
    assert got[0].tolist() == expect.tolist()
    assert got[1].tolist() == (expect & model_mask[1]).tolist()
    assert not got[2].any()
    assert matched_points(a[:, :, :N]).tolist() == [expect.tolist()] * 2 + [[False] * 5]  # default masks
    assert not matched_points(a[:, :, :0]).any()  # an empty scene


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_radius_of_points_on_a_circle_is_its_radius(dtype):
    g = torch.Generator().manual_seed(0)
    K = 12
    ang = torch.arange(K, dtype=torch.float64) * (2 * math.pi / K)  # a regular polygon: centroid at the centre
    R = torch.tensor([0.5, 3.0], dtype=torch.float64)
    centre = torch.tensor([[10.0, -4.0], [0.5, 0.2]], dtype=torch.float64)
    pts = centre[:, None] + R[:, None, None] * torch.stack([ang.cos(), ang.sin()], -1)
    junk = torch.randn(2, 3, 2, generator=g, dtype=torch.float64) * 100  # padding: must not count
    pts = torch.cat([pts, junk], 1).to(dtype)
    mask = (torch.arange(K + 3) < K).expand(2, K + 3)
    # a mean of K squared distances, each formed from coordinates ~|centre| + R: a few eps of (|c| + R)^2
    size = (centre.abs().max(-1).values + R) ** 2
    eps = torch.finfo(dtype).eps
    torch.testing.assert_close(radius_sq(pts, mask).double(), R**2, rtol=0, atol=float(64 * eps * size.max()))
    # a single point (or points all in one place) has radius 0: clamped at tiny, so terms stay finite
    assert radius_sq(pts[:, :1]).tolist() == [torch.finfo(dtype).tiny] * 2


def test_distance_term_is_the_sum_of_squared_offsets_of_matched_points_over_r2():
    g = torch.Generator().manual_seed(1)
    warped = torch.randn(2, 7, 2, generator=g, dtype=torch.float64)
    ang = torch.rand(2, 7, generator=g, dtype=torch.float64) * 2 * math.pi
    d = torch.rand(2, 7, generator=g, dtype=torch.float64)
    target = warped + d[..., None] * torch.stack([ang.cos(), ang.sin()], -1)
    matched = torch.rand(2, 7, generator=g) > 0.4
    r2 = torch.tensor([0.7, 2.5], dtype=torch.float64)
    expect = (d**2 * matched).sum(-1) / r2
    # 7 non-negative squared offsets, each from coordinates ~3: their rounding is a few eps of 3^2
    torch.testing.assert_close(distance_term(warped, target, matched, r2), expect, rtol=0, atol=64 * EPS64 * 9 * 7)


def test_affine_deviation_closed_forms():
    g = torch.Generator().manual_seed(2)
    theta = torch.rand(20, generator=g, dtype=torch.float64) * 2 * math.pi
    scale = torch.rand(20, generator=g, dtype=torch.float64) * 5 + 0.1
    shift = torch.randn(20, 1, 2, generator=g, dtype=torch.float64) * 100  # the translation plays no part
    # a rotation at any scale: |I - R|^2 = 2 (1 - cos)^2 + 2 sin^2 = 4 (1 - cos theta)
    rot = torch.cat([shift, _rotation(theta, scale)], 1)
    torch.testing.assert_close(affine_deviation(rot), 4 * (1 - torch.cos(theta)), rtol=0, atol=64 * EPS64)
    # a stretch diag(a, b): (1 - sqrt(a / b))^2 + (1 - sqrt(b / a))^2, mirrored or not (|det| is used)
    a = torch.rand(20, generator=g, dtype=torch.float64) * 3 + 0.2
    b = torch.rand(20, generator=g, dtype=torch.float64) * 3 + 0.2
    for sign in (1.0, -1.0):
        lin = torch.diag_embed(torch.stack([a, sign * b], -1))
        expect = (1 - (a / b).sqrt()) ** 2 + (1 - sign * (b / a).sqrt()) ** 2
        # entries up to sqrt(3.2 / 0.2) = 4, squared: a few eps of 16
        torch.testing.assert_close(affine_deviation(torch.cat([shift, lin], 1)), expect, rtol=0, atol=64 * EPS64 * 16)


def test_bending_term_is_trace_w_phi_w_over_r2_and_zero_for_affine_maps():
    g = torch.Generator().manual_seed(3)
    control = torch.rand(2, 9, 2, generator=g, dtype=torch.float64)
    mask = torch.ones(2, 9, dtype=torch.bool)
    mask[1, 7:] = False
    lin = torch.tensor([[1.2, 0.3], [-0.1, 0.8]], dtype=torch.float64)
    _, w_affine = tps_fit(control, control @ lin + 0.5, 0.0, 0.0, mask)
    r2 = torch.tensor([0.3, 1.7], dtype=torch.float64)
    # an affine target leaves a warp of round-off only: its energy is round-off squared
    assert bending_term(control, w_affine, r2, mask).abs().max() <= 1e3 * EPS64
    target = control + 0.05 * torch.randn(2, 9, 2, generator=g, dtype=torch.float64)
    _, w = tps_fit(control, target, 0.01, 0.0, mask)
    w = w * mask[..., None]
    rr = torch.cdist(control, control)
    phi = torch.where(rr > 0, rr**2 * torch.log(torch.where(rr > 0, rr, 1.0)), 0.0) * (mask[:, :, None] & mask[:, None])
    expect = (w * (phi @ w)).sum((-2, -1)) / r2
    # the kernel is indefinite: the energy is what is left of terms summing to sum |w| |Phi| |w| / r2
    size = (w.abs() * (phi.abs() @ w.abs())).sum((-2, -1)) / r2
    tol = (64 * EPS64 * size).max()
    # padded rows of the warp and of Phi w may hold anything: both paths ignore them
    junk = (~mask)[..., None] * 7.0
    torch.testing.assert_close(bending_term(control, w + junk, r2, mask), expect, rtol=0, atol=float(tol))
    torch.testing.assert_close(bending_term(control, w + junk, r2, mask, kernel_warp=phi @ w + junk), expect,
                               rtol=0, atol=float(tol))


def test_matching_score_weighs_the_terms():
    g = torch.Generator().manual_seed(4)
    B, K, N = 2, 8, 10
    a = torch.softmax(torch.randn(B, K, N, generator=g, dtype=torch.float64) * 3, -1)
    a[:, 0] = 0.5 / N  # a row that found no partner (its other half in the outlier column)
    control = torch.rand(B, K, 2, generator=g, dtype=torch.float64)
    warped = control * 1.1 + 0.02 * torch.randn(B, K, 2, generator=g, dtype=torch.float64)
    target = warped + 0.03 * torch.randn(B, K, 2, generator=g, dtype=torch.float64)
    affine, warp = tps_fit(control, warped, 0.01, 0.0)
    mask = torch.ones(B, K, dtype=torch.bool)
    mask[0, 6:] = False
    w = ScoreWeights(0.5, 2.0, 3.0, 4.0)
    score, terms = matching_score(a, warped, target, affine, warp, control, mask, None, w)
    good = matched_points(a, mask)
    r2 = radius_sq(warped, mask)
    n = mask.sum(-1).double()
    # each term is its function's value: the same operations on the same inputs
    for name, value in (("matched", good.sum(-1).double()), ("matched_fraction", good.sum(-1) / n),
                        ("distance", distance_term(warped, target, good, r2)), ("affine", affine_deviation(affine)),
                        ("bending", bending_term(control, warp, r2, mask)), ("radius", r2.sqrt())):
        assert torch.equal(terms[name], value), name
    assert (terms["matched"] > 0).all() and (terms["matched"] < n).all()  # the test sees both outcomes
    expect = 0.5 * terms["matched_fraction"] - 2 * terms["distance"] - 3 * terms["affine"] - 4 * terms["bending"]
    size = 0.5 + 2 * terms["distance"] + 3 * terms["affine"] + 4 * terms["bending"].abs()
    torch.testing.assert_close(score, expect, rtol=0, atol=float((16 * EPS64 * size).max()))
    with pytest.raises(ValueError, match="expected warped"):
        matching_score(a, warped[:, :5], target, affine, warp, control)
