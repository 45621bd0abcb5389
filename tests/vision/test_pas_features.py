"""PAS network, descriptors and dissimilarity against drawn shapes with known segments."""

import dataclasses
import itertools
import math

import cv2
import numpy as np
import pytest
import torch

from graspnet_affordance.vision.edges import EdgelChains, Segments, chain_edgels, chain_segments
from graspnet_affordance.vision.pas import (
    PASConfig,
    _chain_layout,
    _chain_neighbour_pairs,
    _ChainEnds,
    _ChainLayout,
    _edgels_ahead,
    _link_pairs,
    _link_points,
    _open_ends,
    describe_pas,
    extract_pas,
    pas_distance,
    segment_network,
)

# These drawn shapes span 100-200 px: extracted with kAS's settings (sigma 1, hysteresis 0.04 / 0.1, segments
# over 10 px, links from chains of 30 edgels), which suit that size (PASConfig's defaults suit 40-80 px objects).
KAS = PASConfig(sigma=1.0, low=0.04, high=0.1, min_length=10.0, min_link_edgels=30)


def _strokes(lines, shape=(240, 320)):
    img = np.zeros(shape, np.float32)
    for p, q in lines:
        cv2.line(img, p, q, 1.0, 1)
    return img


def _pas_of_map(strength):
    chains = chain_edgels(strength)
    seg = chain_segments(chains, strength)
    return seg, describe_pas(seg, segment_network(chains, seg))


def _expected_descriptor(s1, s2):
    """Seed descriptor of two planted segments ((x0, y0), (x1, y1)), written out from the definition."""
    m1, m2 = np.mean(s1, 0), np.mean(s2, 0)
    r = m2 - m1
    n = math.hypot(*r)
    first_is_1 = (m1[0] < m2[0]) if abs(r[0]) / n > 0.2 else (m1[1] < m2[1])
    a, b = (s1, s2) if first_is_1 else (s2, s1)
    ma, mb = np.mean(a, 0), np.mean(b, 0)
    r = mb - ma

    def theta(s):
        return math.atan2(s[1][1] - s[0][1], s[1][0] - s[0][0]) % math.pi

    def length(s):
        return math.hypot(s[1][0] - s[0][0], s[1][1] - s[0][1])

    return np.array([r[0] / n, r[1] / n, theta(a), theta(b), length(a) / n, length(b) / n])


def _assert_descriptor_close(got, want, tol_r=0.04, tol_theta=0.04, tol_l=0.06):
    np.testing.assert_allclose(got[:2], want[:2], atol=tol_r)
    dth = np.abs(got[2:4] - want[2:4]) % np.pi
    assert np.minimum(dth, np.pi - dth).max() < tol_theta
    np.testing.assert_allclose(got[4:], want[4:], rtol=tol_l)


def _match_by_location(feats, want):
    """Index of the PAS whose location is nearest each planted pair's mean midpoint."""
    out = []
    for s1, s2 in want:
        loc = (np.mean(s1, 0) + np.mean(s2, 0)) / 2
        out.append(int(np.argmin(np.linalg.norm(feats.location - loc, axis=1))))
    return out


def test_filled_rectangle_pas_are_the_four_corners():
    img = np.zeros((240, 320), np.uint8)
    cv2.rectangle(img, (60, 50), (200, 150), 255, -1)
    c = extract_pas(img, KAS)
    assert len(c.segments) == 4 and len(c.pas) == 4
    # Around a closed contour each side is adjacent to exactly its two neighbours: a 4-cycle.
    assert np.bincount(c.network.ravel(), minlength=4).tolist() == [2, 2, 2, 2]
    x0, y0, x1, y1 = 60, 50, 200, 150  # Canny puts the edge within a pixel of the drawn border
    sides = [((x0, y0), (x1, y0)), ((x1, y0), (x1, y1)), ((x0, y1), (x1, y1)), ((x0, y0), (x0, y1))]
    corners = [(sides[i], sides[(i + 1) % 4]) for i in range(4)]
    for k, (s1, s2) in zip(_match_by_location(c.pas, corners), corners, strict=True):
        _assert_descriptor_close(c.pas.descriptor[k], _expected_descriptor(s1, s2))


def test_polygon_outline_pas_match_planted_sides():
    verts = [(60, 200), (150, 40), (260, 170)]
    img = np.zeros((240, 320), np.float32)
    cv2.polylines(img, [np.array(verts, np.int32)], True, 1.0, 1)
    seg, feats = _pas_of_map(img)
    assert len(seg) == 3 and len(feats) == 3
    sides = [(verts[i], verts[(i + 1) % 3]) for i in range(3)]
    pairs = list(itertools.combinations(sides, 2))
    idx = _match_by_location(feats, pairs)
    assert sorted(idx) == [0, 1, 2]
    for k, (s1, s2) in zip(idx, pairs, strict=True):
        _assert_descriptor_close(feats.descriptor[k], _expected_descriptor(s1, s2))
        assert feats.strength[k] == pytest.approx(1.0)


@pytest.mark.parametrize(
    "lines",
    [
        [((50, 150), (120, 50)), ((120, 50), (190, 150))],  # V: the strokes share an end edgel, one chain
        [((50, 100), (200, 100)), ((120, 103), (120, 200))],  # T: stem ends 2 px below the bar
        [((50, 100), (150, 100)), ((158, 100), (158, 20))],  # L with an 8-px gap along the end tangent
    ],
)
def test_touching_strokes_make_one_pas(lines):
    seg, feats = _pas_of_map(_strokes(lines))
    assert len(seg) == 2 and len(feats) == 1
    _assert_descriptor_close(feats.descriptor[0], _expected_descriptor(*lines), tol_r=0.06, tol_l=0.08)
    np.testing.assert_allclose(feats.scale[0], np.linalg.norm(np.mean(lines[0], 0) - np.mean(lines[1], 0)), rtol=0.05)


@pytest.mark.parametrize(
    "lines",
    [
        [((50, 100), (150, 100)), ((180, 100), (180, 20))],  # gap of 30 px, beyond the 12-px trapezoid
        [((50, 100), (150, 100)), ((160, 90), (160, 20))],  # each end points 10 px beside the other stroke
    ],
)
def test_separate_strokes_make_no_pas(lines):
    seg, feats = _pas_of_map(_strokes(lines))
    assert len(seg) == 2 and len(feats) == 0


def _quad(angle, centre=(160.0, 120.0)):
    base = np.array([[-70, -40], [60, -55], [75, 35], [-40, 60]], np.float64)
    c, s = math.cos(angle), math.sin(angle)
    pts = base @ np.array([[c, s], [-s, c]]) + centre
    img = np.zeros((240, 320), np.uint8)
    cv2.fillPoly(img, [np.rint(pts * 16).astype(np.int32)], 255, lineType=cv2.LINE_AA, shift=4)
    return img


@pytest.mark.parametrize("angle", [math.radians(37), math.radians(90)])
def test_rotation_invariant_descriptors_survive_rotation(angle):
    centre = np.array([160.0, 120.0])
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    results = {}
    for ri in (False, True):
        a = extract_pas(_quad(0.0), KAS, rotation_invariant=ri).pas
        b = extract_pas(_quad(angle), KAS, rotation_invariant=ri).pas
        assert len(a) == len(b) == 4
        moved = (a.location - centre) @ rot.T + centre
        nearest = np.argmin(np.linalg.norm(moved[:, None] - b.location[None], axis=2), axis=1)
        assert np.linalg.norm(moved - b.location[nearest], axis=1).max() < 3.0
        d = pas_distance(a.descriptor, b.descriptor, rotation_invariant=ri).numpy()
        results[ri] = d[np.arange(len(a)), nearest]
        if ri:
            turn = np.angle(np.exp(1j * (b.angle[nearest] - a.angle - angle)))
            assert np.abs(turn).max() < 0.05
    assert results[True].max() < 0.3
    assert results[False].min() > 1.0


def _segments(centre, orientation, length):
    centre = np.asarray(centre, float)
    z = np.zeros(len(centre), dtype=np.int64)
    return Segments(centre, centre, centre, np.asarray(orientation, float), np.asarray(length, float),
                    np.ones(len(centre)), z, z, z)


@pytest.mark.parametrize("rotation_invariant", [False, True])
def test_descriptor_invariant_to_shift_and_scale(rotation_invariant):
    rng = np.random.default_rng(3)
    centre = rng.uniform(0, 100, (6, 2))
    ori, length = rng.uniform(0, 2 * np.pi, 6), rng.uniform(10, 40, 6)
    net = np.array(list(itertools.combinations(range(6), 2)))
    a = describe_pas(_segments(centre, ori, length), net, rotation_invariant)
    b = describe_pas(_segments(2.5 * centre + [30, -7], ori, 2.5 * length), net, rotation_invariant)
    np.testing.assert_allclose(a.descriptor, b.descriptor, atol=1e-12)
    np.testing.assert_allclose(b.scale, 2.5 * a.scale)
    np.testing.assert_allclose(b.location, 2.5 * a.location + [30, -7])


def _reference_distance(a, b, w_r=4.0, w_theta=2.0):
    def dtheta(x, y):
        d = abs(x - y) % math.pi
        return min(d, math.pi - d)

    return (w_r * math.hypot(a[0] - b[0], a[1] - b[1]) + w_theta * (dtheta(a[2], b[2]) + dtheta(a[3], b[3]))
            + abs(math.log(a[4] / b[4])) + abs(math.log(a[5] / b[5])))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_distance_matches_reference_formula(dtype):
    rng = np.random.default_rng(0)
    ang = rng.uniform(0.5, 1.2, 20) * rng.choice([-1, 1], 20)  # |r_x| well away from the 0.2 boundary
    desc = np.stack([np.cos(ang), np.sin(ang), rng.uniform(0, np.pi, 20), rng.uniform(0, np.pi, 20),
                     rng.uniform(0.2, 3, 20), rng.uniform(0.2, 3, 20)], axis=1)
    got = pas_distance(torch.tensor(desc, dtype=dtype), torch.tensor(desc[:7], dtype=dtype))
    assert got.shape == (20, 7) and got.dtype == dtype
    want = np.array([[_reference_distance(x, y) for y in desc[:7]] for x in desc])
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.diag(got.numpy()[:7]), 0.0, atol=1e-5)
    batched = pas_distance(torch.tensor(desc, dtype=dtype).reshape(4, 5, 6), torch.tensor(desc[:7], dtype=dtype))
    np.testing.assert_allclose(batched.reshape(20, 7).numpy(), got.numpy(), rtol=1e-6)


def test_distance_tries_both_orders_near_the_ordering_boundary():
    # Two nearly vertical pairs on either side of |r_x| = 0.2: the ordering rule picks opposite segments first.
    def desc(rx):
        ry = math.sqrt(1 - rx * rx)
        return np.array([rx, ry, 0.3, 1.4, 0.8, 1.6])

    a = desc(0.21)
    b = desc(0.19)
    b_swapped = np.array([-b[0], -b[1], b[3], b[2], b[5], b[4]])  # the same pair seen in the other order
    d = pas_distance(a[None], np.stack([b, b_swapped]))
    assert d[0, 1] == pytest.approx(min(_reference_distance(a, b_swapped), _reference_distance(a, b)), abs=1e-9)
    assert d[0, 1] < 0.2 and d[0, 0] < 0.2
    strict = pas_distance(a[None], b_swapped[None], order_margin=0.0)
    assert strict[0, 0] == pytest.approx(_reference_distance(a, b_swapped))


@pytest.mark.parametrize("rotation_invariant", [False, True])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_distance_is_symmetric(dtype, rotation_invariant):
    # learn_codebook computes each block of D in one direction only: D(a, b) must equal D(b, a) (to rounding),
    # also where the order-ambiguity fallback applies (a quarter of these sit near the ordering boundary).
    g = torch.Generator().manual_seed(0)
    d = torch.rand(400, 6, generator=g, dtype=dtype)
    d[:, :2] = d[:, :2] * 2 - 1
    d[:, 2:4] *= 7  # angles beyond [0, pi) too
    d[:, 4:] += 0.05
    d[:100, 0] = 0.2 + (torch.rand(100, generator=g, dtype=dtype) - 0.5) * 0.05
    d[100:150, 5] = d[100:150, 4] * (1 + (torch.rand(50, generator=g, dtype=dtype) - 0.5) * 0.05)
    a, b = d[:170], d[170:]
    ab = pas_distance(a, b, rotation_invariant=rotation_invariant)
    torch.testing.assert_close(ab, pas_distance(b, a, rotation_invariant=rotation_invariant).T)
    assert (ab > 0.05).float().mean() > 0.99  # not all zeros


def test_distance_rejects_bad_shapes():
    with pytest.raises(ValueError):
        pas_distance(torch.zeros(3, 5), torch.zeros(2, 6))
    with pytest.raises(ValueError):
        pas_distance(torch.zeros(6), torch.zeros(2, 6))


def _chain_only_segments(chain):
    """Segments of which only the chain index matters (the pairing along chains reads nothing else)."""
    chain = np.asarray(chain)
    z2, z1 = np.zeros((len(chain), 2)), np.zeros(len(chain))
    return Segments(z2, z2, z2, z1, z1, z1, chain, np.zeros(len(chain), int), np.zeros(len(chain), int))


def test_chain_neighbours_are_successive_segments_and_a_closed_chains_ends():
    chains = EdgelChains(points=[np.zeros((8, 2), int)] * 4, closed=np.array([True, False, True, True]))
    pairs = _chain_neighbour_pairs(chains, _chain_only_segments([0, 0, 0, 1, 1, 2]))  # chain 3 has none
    assert sorted(map(tuple, pairs.tolist())) == [(0, 1), (0, 2), (1, 2), (3, 4)]


def _layout_of(lines):
    chains = chain_edgels(_strokes(lines))
    seg = chain_segments(chains, _strokes(lines))
    return chains, seg, _chain_layout(chains, seg)


def test_edgels_ahead_are_those_in_the_end_trapezoid_of_another_long_chain():
    # a bar; strokes across its right and left end tangents (seen), one beside its right end and one out of
    # reach of its left end (not seen)
    lines = [((50, 100), (150, 100)), ((157, 80), (157, 130)), ((42, 99), (42, 140)), ((153, 104), (153, 160)),
             ((30, 90), (36, 60))]
    chains, seg, layout = _layout_of(lines)
    of = [int(layout.owner[np.nonzero((layout.xy == p).all(1))[0][0]]) for p, _ in lines]  # chain of each stroke
    assert len(set(of)) == 5
    ends = _open_ends(layout)
    reach, near, far = 12.0, 2.0, 6.0
    for min_link in (8, 120):  # the bar has 101 edgels: at 120 both chains of every link are too short
        e_idx, g = _edgels_ahead(layout, ends, reach, near, far, min_link)
        ref = set()
        for e in range(len(ends.edgel)):
            p, t, c = layout.xy[ends.edgel[e]], ends.tangent[e], ends.chain[e]
            for k in range(len(layout.xy)):
                d = layout.xy[k] - p
                u, v = d @ t, abs(d[0] * t[1] - d[1] * t[0])
                if (0 < u <= reach and v <= near / 2 + (far - near) / 2 * u / reach and layout.owner[k] != c
                        and max(layout.lengths[layout.owner[k]], layout.lengths[c]) >= min_link):
                    ref.add((e, k))
        assert set(zip(e_idx.tolist(), g.tolist(), strict=True)) == ref
        seen = {(int(ends.chain[e]), int(layout.owner[k])) for e, k in ref}
        assert seen == ({(of[0], of[1]), (of[0], of[2])} if min_link == 8 else set())  # the bar's ends see those
    # the outward tangent of an end points away from its chain
    inward = layout.xy[np.where(ends.is_first, ends.edgel + 1, ends.edgel - 1)] - layout.xy[ends.edgel]
    assert ((inward * ends.tangent).sum(1) < 0).all()


def test_a_link_goes_to_the_other_chains_endpoint_else_to_the_median_edgel_ahead():
    chains = EdgelChains(points=[np.zeros((10, 2), int), np.zeros((20, 2), int)], closed=np.array([False, False]))
    layout = _ChainLayout(np.array([10, 20]), np.array([0, 10, 30]), np.zeros((30, 2)), np.repeat([0, 1], [10, 20]),
                          np.r_[np.arange(10), np.arange(20)], np.full(30, -1), chains.closed)
    # end 0 sees edgels 4, 6, 7 of chain 1 (median: local 6); end 1 sees 18 and chain 1's last edgel (29)
    e_sel, g_sel = _link_points(layout, np.array([0, 0, 0, 1, 1]), np.array([14, 17, 16, 28, 29]))
    assert e_sel.tolist() == [0, 1] and g_sel.tolist() == [16, 29]


def test_link_pairs_join_the_end_segment_to_the_segments_near_the_link_point():
    cover = np.r_[[-1, -1, 0, 0, 0, 1, 1, 1, 1, 1], [2] * 8 + [3] * 12]  # chain 0's first two edgels uncovered
    layout = _ChainLayout(np.array([10, 20]), np.array([0, 10, 30]), np.zeros((30, 2)), np.repeat([0, 1], [10, 20]),
                          np.r_[np.arange(10), np.arange(20)], cover, np.array([False, False]))
    ends = _ChainEnds(np.array([0, 9]), np.array([0, 0]), np.zeros((2, 2)), np.array([True, False]))
    # chain 0's first end links to chain 1 at local 9 (a segment boundary within slack 2), its last at local 15
    pairs = _link_pairs(layout, ends, np.array([0, 1]), np.array([19, 25]), slack=2)
    assert sorted(set(map(tuple, pairs.tolist()))) == [(0, 2), (0, 3), (1, 3)]


def test_pas_config_holds_the_one_default_of_each_extraction_setting():
    import inspect

    from graspnet_affordance import detection
    from graspnet_affordance.detection import config as detection_config
    from graspnet_affordance.vision.edges import edge_map

    assert detection.PASConfig is PASConfig and detection_config.PASConfig is PASConfig
    c = PASConfig()
    # the CLI's values (visual_learning.pas.*), the record the runs use
    assert (c.low, c.high, c.sigma, c.min_length, c.min_link_edgels) == (0.02, 0.05, 0.8, 6.0, 8)
    assert (c.tol, c.max_turn, c.reach) == (2.0, math.pi / 6, 12.0)
    params = inspect.signature(extract_pas).parameters
    assert set(params) == {"image", "config", "rotation_invariant", "overrides"}  # no default of its own
    img = np.zeros((240, 320), np.uint8)
    cv2.rectangle(img, (100, 80), (160, 130), 255, -1)
    cv2.line(img, (20, 200), (120, 220), 180, 1)
    default, given = extract_pas(img), extract_pas(img, PASConfig())
    by_keywords = extract_pas(img, **c.extract_kwargs())
    # the same steps called by hand with the record's values
    edges = edge_map(img, sigma=c.sigma, low=c.low, high=c.high)
    chains = chain_edgels(edges)
    seg = chain_segments(chains, edges.strength, tol=c.tol, max_turn=c.max_turn, min_length=c.min_length)
    net = segment_network(chains, seg, reach=c.reach, min_link_edgels=c.min_link_edgels)
    for other in (given, by_keywords):
        assert np.array_equal(other.network, default.network)
        assert np.array_equal(other.pas.descriptor, default.pas.descriptor)
    assert np.array_equal(net, default.network) and np.array_equal(seg.centre, default.segments.centre)
    # a keyword replaces one field of the record
    kas = extract_pas(img, KAS)
    assert np.array_equal(extract_pas(img, KAS, min_length=6.0).segments.centre,
                          extract_pas(img, dataclasses.replace(KAS, min_length=6.0)).segments.centre)
    assert not np.array_equal(kas.segments.length, default.segments.length)  # the settings do matter here


def test_pas_config_names_a_bad_setting():
    with pytest.raises(ValueError, match="low"):
        PASConfig(low=0.2, high=0.1)
    with pytest.raises(ValueError, match="min_length"):
        PASConfig(min_length=-1.0)
    with pytest.raises(ValueError, match="reach"):
        PASConfig(reach=0.0)
    img = np.zeros((20, 20), np.uint8)
    with pytest.raises(TypeError, match="suppress_shadow"):
        extract_pas(img, suppress_shadow=False)  # acts on the image before extraction, not in it
    with pytest.raises(TypeError, match="config"):
        extract_pas(img, True)
    with pytest.raises(ValueError, match="tol"):
        extract_pas(img, tol=-1.0)
