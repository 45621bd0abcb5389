"""Edge map, edgel chains and segments against drawn images with known geometry."""

import math

import cv2
import numpy as np
import pytest

from graspnet_affordance.vision.edges import EdgeMap, chain_edgels, chain_segments, edge_map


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
