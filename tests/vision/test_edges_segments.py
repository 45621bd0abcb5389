"""Edge map, edgel chains and segments against drawn images with known geometry."""

import math

import cv2
import numpy as np
import pytest

from graspnet_affordance.vision.edges import (
    EdgeMap,
    _chain_runs,
    _smooth,
    _straight_pieces,
    _tangents,
    _unroll,
    chain_edgels,
    chain_segments,
    edge_map,
)


def _undirected_diff(a, b):
    d = np.abs(np.asarray(a) - np.asarray(b)) % np.pi
    return np.minimum(d, np.pi - d)


def _line_map(p, q, shape=(240, 320)):
    img = np.zeros(shape, np.float32)
    cv2.line(img, p, q, 1.0, 1)
    return img


@pytest.mark.parametrize("contrast", [0.3, 0.8])
def test_edge_strength_is_step_contrast(contrast):
    # A vertical step of known contrast: edgels in one column beside the step, strength = contrast.
    img = np.zeros((60, 80), np.float32)
    img[:, 40:] = contrast
    em = edge_map(img)
    assert em.strength.dtype == np.float32 and em.strength.min() >= 0 and em.strength.max() <= 1
    cols = np.unique(np.nonzero(em.mask[5:-5])[1])
    assert set(cols.tolist()) <= {39, 40}
    assert em.mask[5:-5].sum(1).min() >= 1
    np.testing.assert_allclose(em.strength[em.mask][10:-10], contrast, rtol=0.05)
    assert not em.mask[:, :30].any() and not em.mask[:, 50:].any()


def test_edge_map_rejects_bad_input():
    with pytest.raises(ValueError):
        edge_map(np.zeros((4, 4, 2)))
    with pytest.raises(ValueError):
        edge_map(np.zeros((10, 10)), low=0.2, high=0.1)


@pytest.mark.parametrize("p,q", [((20, 30), (250, 140)), ((40, 200), (40, 20)), ((10, 100), (300, 90))])
def test_straight_line_gives_one_segment(p, q):
    strength = _line_map(p, q)
    chains = chain_edgels(strength)
    assert len(chains) == 1 and not chains.closed[0]
    seg = chain_segments(chains, strength)
    assert len(seg) == 1
    chord = math.hypot(q[0] - p[0], q[1] - p[1])
    assert abs(seg.length[0] - chord) < 0.02 * chord
    assert _undirected_diff(seg.orientation[0], math.atan2(q[1] - p[1], q[0] - p[0])) < math.radians(1.0)
    np.testing.assert_allclose(seg.centre[0], [(p[0] + q[0]) / 2, (p[1] + q[1]) / 2], atol=1.0)
    assert seg.strength[0] == pytest.approx(1.0)


def test_circle_gives_tangent_segments():
    centre, radius = np.array([160.0, 120.0]), 60
    img = np.zeros((240, 320), np.float32)
    cv2.circle(img, (160, 120), radius, 1.0, 1)
    chains = chain_edgels(img)
    assert len(chains) == 1 and chains.closed[0]
    seg = chain_segments(chains, img)
    assert 6 <= len(seg) <= 40
    # Each segment's direction is the tangent at the polar angle of its midpoint, and its end edgels lie on the circle.
    polar = np.arctan2(*(seg.centre - centre).T[::-1])
    assert _undirected_diff(seg.orientation, polar + np.pi / 2).max() < math.radians(5)
    for ends in (seg.back, seg.front):
        np.testing.assert_allclose(np.linalg.norm(ends - centre, axis=1), radius, atol=1.5)
    assert seg.length.max() < math.pi * radius / 3  # no segment spans more than 60 degrees of arc
    assert abs(seg.length.sum() - 2 * math.pi * radius) < 0.1 * 2 * math.pi * radius


def test_filled_rectangle_gives_four_sides():
    img = np.zeros((240, 320), np.uint8)
    cv2.rectangle(img, (60, 50), (200, 150), 200, -1)
    em = edge_map(img)
    chains = chain_edgels(em)
    assert len(chains) == 1 and chains.closed[0]
    seg = chain_segments(chains, em.strength)
    assert len(seg) == 4
    horizontal = _undirected_diff(seg.orientation, 0.0) < 0.02
    vertical = _undirected_diff(seg.orientation, np.pi / 2) < 0.02
    assert horizontal.sum() == 2 and vertical.sum() == 2
    np.testing.assert_allclose(np.sort(seg.length[horizontal]), [140, 140], atol=3)
    np.testing.assert_allclose(np.sort(seg.length[vertical]), [100, 100], atol=3)
    np.testing.assert_allclose(seg.strength, 200 / 255, rtol=0.05)


def test_tracer_bridges_one_pixel_gaps_only():
    one = _line_map((20, 50), (200, 50))
    one[50, 100] = 0  # 1-px hole: the 5x5 ring steps over it
    assert len(chain_edgels(one)) == 1
    three = _line_map((20, 50), (200, 50))
    three[50, 100:103] = 0
    chains = chain_edgels(three)
    assert len(chains) == 2
    assert sorted(len(c) for c in chains.points) == [80, 98]


def test_short_chains_dropped_and_deterministic():
    img = _line_map((20, 50), (200, 120))
    img[200, 10:13] = 1.0  # a 3-edgel speck
    a, b = chain_edgels(EdgeMap(img, img > 0)), chain_edgels(img)
    assert len(a) == 1
    assert all(np.array_equal(x, y) for x, y in zip(a.points, b.points, strict=True))
    assert len(chain_edgels(img, min_edgels=3)) == 2


def test_unroll_starts_a_closed_contour_at_its_farthest_edgel_and_returns_to_it():
    pts = np.array([[0, 0], [1, 0], [2, 0], [9, 1], [2, 2], [1, 2], [0, 2]], float)
    order = _unroll(pts, closed=True)
    assert order.tolist() == [3, 4, 5, 6, 0, 1, 2, 3]
    assert _unroll(pts, closed=False).tolist() == list(range(7))


def _polyline(corners):
    """Edgels (x, y) along a polyline of integer corners, one per pixel step, each corner once."""
    out = [np.asarray(corners[0])]
    for p, q in zip(corners[:-1], corners[1:], strict=True):
        n = int(np.abs(np.subtract(q, p)).max())
        out += [np.asarray(p) + (np.subtract(q, p) * k) // n for k in range(1, n + 1)]
    return np.array(out, float)


def test_straight_pieces_tile_the_chain_and_break_at_corners():
    pts = _polyline([(0, 0), (40, 0), (40, 30)])  # an L: 71 edgels, the corner at index 40
    tangent = _tangents(_smooth(pts, False), False)
    pieces = _straight_pieces(pts, tangent, False, tol=2.0, max_turn=math.pi / 6)
    assert pieces[0][0] == 0 and pieces[-1][1] == len(pts) - 1
    assert all(b == a2 for (_, b), (a2, _) in zip(pieces[:-1], pieces[1:], strict=True))  # they share ends
    assert any(abs(b - 40) <= 3 for _, b in pieces[:-1])  # a break at the corner
    line = _polyline([(0, 0), (60, 0)])
    assert _straight_pieces(line, np.zeros(len(line)), False, 2.0, math.pi / 6) == [(0, 60)]
    square = _polyline([(0, 0), (30, 0), (30, 30), (0, 30), (0, 0)])[:-1]  # closed: 120 edgels
    order = _unroll(square, True)
    tangent = _tangents(_smooth(square, True), True)[order]
    closed = _straight_pieces(square[order], tangent, True, 2.0, math.pi / 6)
    assert closed[0][0] == 0 and closed[-1][1] == len(square)  # around and back to the start
    assert len(closed) == 4


def test_chain_runs_keep_long_pieces_with_their_arclength_and_mean_strength():
    pts = _polyline([(5, 5), (45, 5), (45, 12)]).astype(np.int64)  # 40 + 7 edgels: the short leg is dropped
    strength = np.zeros((20, 50), np.float32)
    strength[pts[:, 1], pts[:, 0]] = np.linspace(0.2, 1.0, len(pts), dtype=np.float32)
    runs = _chain_runs(pts, False, strength, 2.0, math.pi / 6, min_length=10.0)
    assert len(runs.first) == 1 and runs.first[0] == 0 and abs(runs.last[0] - 40) <= 3
    i, j = runs.first[0], runs.last[0]
    assert np.array_equal(runs.back[0], pts[i]) and np.array_equal(runs.front[0], pts[j])
    assert runs.strength[0] == pytest.approx(strength[pts[i:j + 1, 1], pts[i:j + 1, 0]].mean())
    assert runs.length[0] == pytest.approx(j - i, abs=2.5)  # arclength of the (smoothed) straight run
    assert len(_chain_runs(pts, False, strength, 2.0, math.pi / 6, min_length=100.0).first) == 0
