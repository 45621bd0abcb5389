"""Hough voting over (x, y, scale[, rotation]) from PAS matches."""

import itertools
import math

import numpy as np
import pytest
import torch

from graspnet_affordance.matching.hough import (
    HoughGrid,
    HoughVotes,
    ImagePAS,
    ModelPAS,
    accumulate_votes,
    find_peaks,
    hough_hypotheses,
    pas_votes,
)

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def _vote(centre, log_scale, rotation, weight, dtype, device="cpu"):
    t = lambda x: torch.tensor(x, dtype=dtype, device=device)  # noqa: E731
    v = len(weight)
    z = torch.zeros(v, dtype=torch.long, device=device)
    return HoughVotes(z, t(centre), t(log_scale), t(rotation), t(weight), z, z)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("rotation_bins", [1, 12])
def test_lone_vote_recovered_exactly(dtype, rotation_bins):
    # The centroid of a multilinear splat is the splatted point: sub-bin recovery is exact.
    grid = HoughGrid(320, 240, rotation_bins=rotation_bins)
    rot = 1.234 if rotation_bins > 1 else 0.0
    votes = _vote([[123.4, 87.9]], [math.log(1.37)], [rot], [2.0], dtype)
    hyp = find_peaks(accumulate_votes(votes, grid, 1), grid, top_k=1)
    # Exact up to round-off, relative to the size of each coordinate and of the bin origin it is measured
    # from: the centre (~120 px), the log scale (|log 1.37| + |log scale_min|), the angle (below 2 pi).
    # A centroid off by a bin's share (wrong tent weights) is off by a good fraction of a bin.
    eps = torch.finfo(dtype).eps
    np.testing.assert_allclose(hyp.centre[0, 0].numpy(), [123.4, 87.9], rtol=0, atol=64 * eps * 123.4)
    log_size = abs(math.log(1.37)) + abs(math.log(grid.scale_min))
    assert hyp.scale[0, 0].item() == pytest.approx(1.37, abs=64 * eps * log_size * 1.37, rel=0)
    assert hyp.rotation[0, 0].item() == pytest.approx(rot, abs=64 * eps * 2 * math.pi, rel=0)
    assert bool(hyp.valid[0, 0])


def _brute_force_grid(centre, log_scale, rotation, weight, grid):
    """Independent accumulation: every bin gets the product of 1-D tent weights, rotation distance circular."""
    r_n, s_n, y_n, x_n = grid.shape
    out = np.zeros(grid.shape)
    for c, ls, rot, w in zip(centre, log_scale, rotation, weight, strict=True):
        ux, uy = c[0] / grid.bin_xy - 0.5, c[1] / grid.bin_xy - 0.5
        us = (ls - math.log(grid.scale_min)) / grid.bin_log_scale
        ur = (rot % (2 * math.pi)) * r_n / (2 * math.pi)
        for r, s, y, x in itertools.product(range(r_n), range(s_n), range(y_n), range(x_n)):
            dr = abs(ur - r) % r_n
            rtent = 1.0 if r_n == 1 else max(0, 1 - min(dr, r_n - dr))  # one rotation bin takes every vote
            out[r, s, y, x] += w * rtent * max(0, 1 - abs(us - s)) * max(0, 1 - abs(uy - y)) * max(0, 1 - abs(ux - x))
    return out


@pytest.mark.parametrize("rotation_bins", [1, 6])
def test_accumulation_matches_brute_force(rotation_bins):
    grid = HoughGrid(48, 40, bin_xy=8, scale_min=0.5, scale_max=2.0, bin_log_scale=0.35, rotation_bins=rotation_bins)
    rng = np.random.default_rng(0)
    centre = rng.uniform(-6, 52, (6, 2))  # some votes fall partly or wholly outside
    ls = rng.uniform(-1.0, 1.0, 6)
    rot = rng.uniform(0, 2 * math.pi, 6)
    w = rng.uniform(0.1, 1.0, 6)
    acc = accumulate_votes(_vote(centre, ls, rot, w, torch.float64), grid, 1)[0].numpy()
    # a bin sums at most 6 products of a weight and three or four tents (each in [0, 1], formed from
    # coordinates of size ~50 / bin): round-off relative to the coordinates' size times the total weight
    eps = np.finfo(np.float64).eps
    np.testing.assert_allclose(acc, _brute_force_grid(centre, ls, rot, w, grid), rtol=0, atol=64 * eps * 10 * w.sum())


def _scene(seed, n_types=10, k=25, clutter=150, scale=1.3, centre=(170.0, 110.0), rotation=0.0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    opts = dict(dtype=dtype)
    pos = torch.rand(k, 2, generator=g, **opts) * 120 - 60
    m_scale = torch.rand(k, generator=g, **opts) * 30 + 10
    m_type = torch.randint(0, n_types, (k,), generator=g)
    m_angle = torch.rand(k, generator=g, **opts) * 2 * math.pi
    c, s = math.cos(rotation), math.sin(rotation)
    rot = torch.tensor([[c, -s], [s, c]], **opts)
    on = torch.tensor(centre, **opts) + scale * pos @ rot.T + torch.randn(k, 2, generator=g, **opts)
    on_scale = scale * m_scale * torch.exp(0.03 * torch.randn(k, generator=g, **opts))
    on_angle = m_angle + rotation + 0.02 * torch.randn(k, generator=g, **opts)
    cl_pos = torch.rand(clutter, 2, generator=g, **opts) * torch.tensor([320.0, 240.0], **opts)
    cl_scale = torch.rand(clutter, generator=g, **opts) * 50 + 8
    cl_type = torch.randint(0, n_types, (clutter,), generator=g)
    cl_angle = torch.rand(clutter, generator=g, **opts) * 2 * math.pi
    match = torch.nn.functional.one_hot(torch.cat([m_type, cl_type]), n_types).to(dtype)
    image = (torch.cat([on, cl_pos]), torch.cat([on_scale, cl_scale]), match, torch.cat([on_angle, cl_angle]))
    return (pos, m_scale, m_type, m_angle), image


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_planted_model_found_among_clutter(device, dtype):
    (pos, m_scale, m_type, _), (i_pos, i_scale, match, _) = _scene(1, dtype=dtype)
    grid = HoughGrid(320, 240)
    to = lambda x: x.to(device)[None]  # noqa: E731
    hyp = hough_hypotheses(ModelPAS(to(pos), to(m_scale), to(m_type)),
                           ImagePAS(i_pos.to(device), i_scale.to(device), match.to(device)), grid, top_k=5)
    assert hyp.centre.device.type == device and hyp.centre.dtype == dtype
    assert torch.linalg.norm(hyp.centre[0, 0].cpu() - torch.tensor([170.0, 110.0], dtype=dtype)) < 3.0
    assert abs(hyp.scale[0, 0].item() / 1.3 - 1) < 0.1
    assert hyp.score[0, 0] > 3 * hyp.score[0, 1]  # clutter peaks are far lower


def test_planted_rotated_model_found_in_4d():
    rotation = 2.1
    (pos, m_scale, m_type, m_angle), (i_pos, i_scale, match, i_angle) = _scene(2, rotation=rotation, scale=0.8)
    grid = HoughGrid(320, 240, rotation_bins=16)
    hyp = hough_hypotheses(ModelPAS(pos[None], m_scale[None], m_type[None], angle=m_angle[None]),
                           ImagePAS(i_pos, i_scale, match, angle=i_angle), grid, top_k=3)
    assert torch.linalg.norm(hyp.centre[0, 0] - torch.tensor([170.0, 110.0], dtype=torch.float64)) < 3.0
    assert abs(hyp.scale[0, 0].item() / 0.8 - 1) < 0.1
    assert abs(math.remainder(hyp.rotation[0, 0].item() - rotation, 2 * math.pi)) < 0.1
    # Without rotation voting the same rotated model gives no clear peak at the planted centre.
    flat = hough_hypotheses(ModelPAS(pos[None], m_scale[None], m_type[None]), ImagePAS(i_pos, i_scale, match),
                            HoughGrid(320, 240))
    assert flat.score[0, 0] < 0.5 * hyp.score[0, 0]


def _padded(models):
    """Models' (pos, scale, type, angle) padded to a common K: the four (M, K, ...) tensors, the mask, K."""
    k_max = max(m[0].shape[0] for m in models)

    def pad(x, fill=0):
        return torch.cat([x, torch.full((k_max - x.shape[0], *x.shape[1:]), fill, dtype=x.dtype)])

    batch = [torch.stack([pad(m[j]) for m in models]) for j in range(4)]
    mask = torch.stack([pad(torch.ones(m[0].shape[0], dtype=torch.bool), False) for m in models])
    batch[1] = torch.where(mask, batch[1], torch.ones_like(batch[1]))  # padded scales stay positive
    return batch, mask, k_max


@pytest.mark.parametrize("rotation_bins", [1, 8])
def test_batched_equals_per_model(rotation_bins):
    models = [_scene(s, k=k)[0] for s, k in [(3, 12), (4, 25), (5, 7)]]
    _, (i_pos, i_scale, match, i_angle) = _scene(4, k=25)
    batch, mask, k_max = _padded(models)
    grid = HoughGrid(320, 240, rotation_bins=rotation_bins)
    rot = rotation_bins > 1
    kw = dict(top_k=4)
    image = ImagePAS(i_pos, i_scale, match, angle=i_angle if rot else None)
    together = hough_hypotheses(ModelPAS(batch[0], batch[1], batch[2], mask=mask, angle=batch[3] if rot else None),
                                image, grid, **kw)
    # A bin sums at most K N votes (every model PAS with every image PAS), in an order that the batch
    # may change: round-off up to 2 K N eps of each quantity's size. Votes of another model in the same
    # grid would change scores by whole votes.
    bound = 2 * k_max * len(i_pos) * torch.finfo(torch.float64).eps
    for i, m in enumerate(models):
        alone = hough_hypotheses(ModelPAS(m[0][None], m[1][None], m[2][None], angle=m[3][None] if rot else None),
                                 image, grid, **kw)
        for a, b in zip(together, alone, strict=True):
            if b.is_floating_point():
                torch.testing.assert_close(a[i], b[0], rtol=0, atol=bound * max(float(b.abs().max()), 1.0))
            else:
                assert torch.equal(a[i], b[0])


def test_weights_multiply_and_mask_drops_votes():
    (pos, m_scale, m_type, _), (i_pos, i_scale, match, _) = _scene(6, k=5, clutter=0)
    strength = torch.linspace(0.5, 1.0, 5, dtype=torch.float64)
    m_weight = torch.linspace(1.0, 2.0, 5, dtype=torch.float64)[None]
    mask = torch.tensor([[True, True, False, True, True]])
    votes = pas_votes(ModelPAS(pos[None], m_scale[None], m_type[None], m_weight, mask),
                      ImagePAS(i_pos, i_scale, match, strength))
    # Reference: every (image n, model k) with the same type votes with strength_n * weight_k.
    ref = {(n, k): strength[n].item() * m_weight[0, k].item()
           for n in range(5) for k in range(5) if m_type[n] == m_type[k] and mask[0, k]}
    cast = zip(votes.image_pas.tolist(), votes.model_pas.tolist(), votes.weight.tolist(), strict=True)
    got = {(n, k): w for n, k, w in cast}
    assert got.keys() == ref.keys()
    for key in ref:
        assert got[key] == pytest.approx(ref[key], rel=4 * torch.finfo(torch.float64).eps, abs=0)  # one product


def test_bad_arguments():
    (pos, m_scale, m_type, m_angle), (i_pos, i_scale, match, i_angle) = _scene(7, k=5, clutter=3)
    grid = HoughGrid(320, 240)
    image = ImagePAS(i_pos, i_scale, match)
    with pytest.raises(ValueError):
        hough_hypotheses(ModelPAS(pos, m_scale[None], m_type[None]), image, grid)
    with pytest.raises(ValueError):
        hough_hypotheses(ModelPAS(pos[None], m_scale[None], m_type[None] + 100), image, grid)
    with pytest.raises(ValueError):  # rotation voting on a 3-D grid
        hough_hypotheses(ModelPAS(pos[None], m_scale[None], m_type[None], angle=m_angle[None]),
                         image._replace(angle=i_angle), grid)
    with pytest.raises(ValueError):
        HoughGrid(320, 240, scale_min=2.0, scale_max=1.0)


def test_covering_grid_puts_scale_bins_on_one_lattice():
    b = 0.15
    grid = HoughGrid.covering(320, 240, 0.37, 2.9, bin_log_scale=b)
    wide = HoughGrid.covering(320, 240, 0.1, 9.0, bin_log_scale=b)
    for g in (grid, wide):  # the lowest bin centre is an integer multiple of the bin size in log scale
        j = math.log(g.scale_min) / b
        assert abs(j - round(j)) < 1e-9
        n_s = g.shape[1]
        assert math.log(g.scale_min) + (n_s - 1) * b == pytest.approx(math.log(g.scale_max), abs=1e-9)
    # one spare bin (and less than two) beyond each end of the range
    assert b <= math.log(0.37) - math.log(grid.scale_min) < 2 * b
    assert b <= math.log(grid.scale_max) - math.log(2.9) < 2 * b
    # the wider grid holds the narrower one's bins: the same centres, shifted by a whole number of bins
    shift = (math.log(grid.scale_min) - math.log(wide.scale_min)) / b
    assert abs(shift - round(shift)) < 1e-9 and round(shift) > 0
    assert round(shift) + grid.shape[1] <= wide.shape[1]
    with pytest.raises(ValueError):
        HoughGrid.covering(320, 240, 0.0, 1.0)


def test_scale_bounds_drop_votes_outside_them():
    (pos, m_scale, m_type, _), (i_pos, i_scale, match, _) = _scene(8, k=20, clutter=100)
    model, image = ModelPAS(pos[None], m_scale[None], m_type[None]), ImagePAS(i_pos, i_scale, match)
    lo, hi = 0.8, 2.0
    grid = HoughGrid.covering(320, 240, lo, hi)
    got = hough_hypotheses(model, image, grid, top_k=5, scale_bounds=torch.tensor([[lo, hi]], dtype=torch.float64))
    # Reference: the votes kept one by one, then the same accumulation and peaks
    votes = pas_votes(model, image)
    keep = torch.tensor([lo <= math.exp(s) <= hi for s in votes.log_scale.tolist()])
    assert 0 < int(keep.sum()) < len(keep)  # the bounds drop some votes and keep others
    ref = find_peaks(accumulate_votes(HoughVotes(*(x[keep] for x in votes)), grid, 1), grid, top_k=5)
    for a, r in zip(got, ref, strict=True):
        assert torch.equal(a, r)
    # The planted placement (scale 1.3) is within the bounds and still the top peak; outside them it is gone
    assert abs(got.scale[0, 0].item() / 1.3 - 1) < 0.1
    off = hough_hypotheses(model, image, HoughGrid.covering(320, 240, 2.0, 4.0), top_k=5,
                           scale_bounds=torch.tensor([[2.0, 4.0]], dtype=torch.float64))
    assert not (torch.linalg.norm(off.centre[0] - torch.tensor([170.0, 110.0], dtype=torch.float64), dim=-1)
                < 3.0)[off.valid[0]].any()


@pytest.mark.parametrize("rotation_bins", [1, 8])
def test_a_models_hypotheses_do_not_depend_on_the_other_models_scale_bounds(rotation_bins):
    # Each model votes only within its own scale bounds, on a grid covering every model's: its hypotheses are
    # those it gets alone, on the grid covering its own bounds, whatever range the other models widen it to.
    models = [_scene(s, k=k)[0] for s, k in [(3, 12), (4, 25), (5, 7)]]
    bounds = torch.tensor([[0.9, 1.8], [0.3, 4.0], [1.1, 2.5]], dtype=torch.float64)
    _, (i_pos, i_scale, match, i_angle) = _scene(4, k=25)
    batch, mask, k_max = _padded(models)
    rot = rotation_bins > 1
    image = ImagePAS(i_pos, i_scale, match, angle=i_angle if rot else None)
    bins = dict(bin_log_scale=0.1, rotation_bins=rotation_bins)
    union = HoughGrid.covering(320, 240, float(bounds[:, 0].min()), float(bounds[:, 1].max()), **bins)
    together = hough_hypotheses(ModelPAS(batch[0], batch[1], batch[2], mask=mask, angle=batch[3] if rot else None),
                                image, union, top_k=4, scale_bounds=bounds)
    # Round-off as in test_batched_equals_per_model, plus the bins' origin recomputed from another range
    # (exp then log: a few eps of |log scale_min| / bin size, far below it).
    bound = 2 * k_max * len(i_pos) * torch.finfo(torch.float64).eps
    for i, m in enumerate(models):
        own = HoughGrid.covering(320, 240, float(bounds[i, 0]), float(bounds[i, 1]), **bins)
        alone = hough_hypotheses(ModelPAS(m[0][None], m[1][None], m[2][None], angle=m[3][None] if rot else None),
                                 image, own, top_k=4, scale_bounds=bounds[i:i + 1])
        assert bool(alone.valid[0].any())
        for a, b in zip(together, alone, strict=True):
            if b.is_floating_point():
                torch.testing.assert_close(a[i], b[0], rtol=0, atol=bound * max(float(b.abs().max()), 1.0))
            else:
                assert torch.equal(a[i], b[0])
