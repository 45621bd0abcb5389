"""Edge map, edgel chains and roughly straight contour segments (seed §2.4.2; Ferrari et al. 2008, 2010).

The PAS pipeline starts from a map of edge pixels (edgels) with a strength in
[0, 1], links them into chains, and cuts the chains into roughly straight
segments; :mod:`graspnet_affordance.vision.pas` then pairs adjacent segments.

* Edge map: OpenCV has no Berkeley pb detector, so we use Canny (non-maximum
  suppression and hysteresis) on the Gaussian-smoothed grey image and give each
  edgel its gradient magnitude relative to the response to an ideal step of
  contrast 1. Strength is then a contrast in [0, 1], comparable across images,
  and the hysteresis thresholds are contrasts too (kAS uses 0.1 on pb).
* Chains: the kAS tracer (``ChainEdgels``): start at the strongest unused edgel,
  step to the strongest unused 4-neighbour, else diagonal neighbour, else edgel
  on the outer ring of the 5x5 window (bridging 1-px gaps); when stuck, return to
  the seed and grow the other way. ``cv2.findContours`` is no substitute: on 1-px
  curves it traces both sides and closes them.
* Segments: kAS grows segments edgel by edgel from the flattest point; we split
  recursively instead (Ramer-Douglas-Peucker at the edgel farthest from the
  chord), with the same two limits: distance of the covered edgels to the line
  and turn of the local tangent away from the segment direction. This costs one
  vector operation per split rather than per edgel, and gives the same kind of
  segments: straight runs are kept whole, arcs are cut into pieces that turn by at
  most ``max_turn``.

Coordinates are image pixels ``(x, y)``, x to the right, y down; angles are
``atan2(dy, dx)`` in that frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np

__all__ = ["EdgeMap", "EdgelChains", "Segments", "edge_map", "chain_edgels", "chain_segments"]

# The edge and segment settings' one default each (PASConfig's fields read them): they suit 320 x 240 images
# whose objects span 40-80 pixels (docs/pas.md; kAS's sigma 1, hysteresis 0.04 / 0.1 and 10-pixel segments
# find only a handful of segments on such an object).
EDGE_SIGMA, EDGE_LOW, EDGE_HIGH = 0.8, 0.02, 0.05
SEGMENT_TOL, SEGMENT_MAX_TURN, SEGMENT_MIN_LENGTH = 2.0, math.pi / 6, 6.0

# Neighbour offsets in the order the tracer prefers them: 4-neighbours, diagonals, outer ring of the 5x5 window.
_FOUR = [(1, 0), (0, 1), (-1, 0), (0, -1)]
_DIAG = [(1, 1), (-1, 1), (-1, -1), (1, -1)]
_RING = [(dx, dy) for dy in range(-2, 3) for dx in range(-2, 3) if max(abs(dx), abs(dy)) == 2]
_OFFSETS = np.array(_FOUR + _DIAG + _RING, dtype=np.int64)  # (24, 2)
_GROUP = np.array([0] * 4 + [1] * 4 + [2] * 16)


@dataclass
class EdgeMap:
    """Edgels of one image.

    Attributes:
        strength: (H, W) float32 in [0, 1]; 0 off the edgels.
        mask: (H, W) bool, the edgels.
    """

    strength: np.ndarray
    mask: np.ndarray


@dataclass
class EdgelChains:
    """Edgel chains in traversal order.

    Attributes:
        points: list of C integer arrays (n_c, 2) of edgel coordinates (x, y), n_c >= ``min_edgels``.
        closed: (C,) bool, the chain's last edgel is next to its first (a closed contour).
    """

    points: list
    closed: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


@dataclass
class Segments:
    """Roughly straight contour segments.

    Attributes:
        back: (S, 2) float, first end edgel (x, y) in chain order.
        front: (S, 2) float, last end edgel.
        centre: (S, 2) float, midpoint = mean of the two end edgels (kAS).
        orientation: (S,) float, back-to-front angle in [0, 2 pi).
        length: (S,) float, arclength of the (lightly smoothed) edgel run, not the chord.
        strength: (S,) float, mean edge strength of the segment's edgels.
        chain: (S,) int, index of the chain the segment lies on.
        first: (S,) int, index of the back edgel on its chain.
        last: (S,) int, index of the front edgel on its chain (< first when it wraps a closed chain).
    """

    back: np.ndarray
    front: np.ndarray
    centre: np.ndarray
    orientation: np.ndarray
    length: np.ndarray
    strength: np.ndarray
    chain: np.ndarray
    first: np.ndarray
    last: np.ndarray

    def __len__(self) -> int:
        return int(self.centre.shape[0])


def _grey(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3 and image.shape[2] in (3, 4):
        image = cv2.cvtColor(image[..., :3], cv2.COLOR_RGB2GRAY)
    elif image.ndim != 2:
        raise ValueError(f"image: expected (H, W) or (H, W, 3), got {image.shape}")
    grey = image.astype(np.float32)
    if image.dtype == np.uint8:
        grey /= 255.0
    return grey


def _step_response(sigma: float) -> float:
    """Sobel magnitude of an ideal unit step after the same Gaussian smoothing: the strength unit."""
    step = np.zeros((33, 33), np.float32)
    step[:, 16:] = 1.0
    if sigma > 0:
        step = cv2.GaussianBlur(step, (0, 0), sigma)
    return float(np.abs(cv2.Sobel(step, cv2.CV_32F, 1, 0, ksize=3)).max())


def edge_map(image: np.ndarray, sigma: float = EDGE_SIGMA, low: float = EDGE_LOW, high: float = EDGE_HIGH) -> EdgeMap:
    """Canny edgels with strength = gradient magnitude in units of a unit-contrast step, clipped to [0, 1].

    Args:
        image: (H, W) grey or (H, W, 3) RGB, uint8 (0-255) or float (0-1).
        sigma: Gaussian smoothing in pixels before differentiation (0 for none).
        low, high: hysteresis thresholds on the strength (contrast units), ``0 <= low <= high``.
    Returns:
        :class:`EdgeMap` with (H, W) strength and mask.
    """
    if not 0.0 <= low <= high:
        raise ValueError(f"thresholds: expected 0 <= low <= high, got low={low}, high={high}")
    grey = _grey(np.asarray(image))
    if sigma > 0:
        grey = cv2.GaussianBlur(grey, (0, 0), sigma)
    unit = _step_response(sigma)
    dx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3) / unit
    dy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3) / unit
    # Canny wants int16 derivatives: fixed point with 1/1000 of a unit step per count (|d| <= ~1.5 units).
    fixed = 1000.0
    dx16 = np.clip(np.rint(dx * fixed), -32767, 32767).astype(np.int16)
    dy16 = np.clip(np.rint(dy * fixed), -32767, 32767).astype(np.int16)
    mask = cv2.Canny(dx16, dy16, low * fixed, high * fixed, L2gradient=True) > 0
    strength = np.where(mask, np.clip(np.hypot(dx, dy), 0.0, 1.0), 0.0).astype(np.float32)
    return EdgeMap(strength=strength, mask=mask)


def _neighbour_table(xy: np.ndarray, strength: np.ndarray, shape: tuple[int, int]) -> list:
    """Per edgel, the indices of its neighbours in the tracer's order of preference.

    Within each group (4-neighbours, diagonals, ring) neighbours are sorted by strength, strongest first;
    missing neighbours point at the sentinel index E, which the tracer treats as always used.
    """
    h, w = shape
    e = xy.shape[0]
    index = np.full((h + 4, w + 4), e, dtype=np.int64)
    index[xy[:, 1] + 2, xy[:, 0] + 2] = np.arange(e)
    nb = index[xy[:, None, 1] + 2 + _OFFSETS[None, :, 1], xy[:, None, 0] + 2 + _OFFSETS[None, :, 0]]  # (E, 24)
    s = np.append(strength, -np.inf)[nb]
    order = np.lexsort((-s, np.broadcast_to(_GROUP, nb.shape)), axis=-1)
    return np.take_along_axis(nb, order, axis=-1).tolist()


def chain_edgels(edges: EdgeMap | np.ndarray, min_edgels: int = 4) -> EdgelChains:
    """Link edgels into chains with the kAS tracer (deterministic: ties go to raster order).

    Args:
        edges: an :class:`EdgeMap`, or an (H, W) strength map whose non-zero pixels are the edgels.
        min_edgels: chains with fewer edgels are dropped (kAS: 4).
    Returns:
        :class:`EdgelChains`.
    """
    strength = edges.strength if isinstance(edges, EdgeMap) else np.asarray(edges, dtype=np.float32)
    if strength.ndim != 2:
        raise ValueError(f"edges: expected an (H, W) strength map, got {strength.shape}")
    ys, xs = np.nonzero(strength > 0)
    xy = np.stack([xs, ys], axis=1).astype(np.int64)
    s = strength[ys, xs].astype(np.float64)
    e = xy.shape[0]
    if e == 0:
        return EdgelChains(points=[], closed=np.zeros(0, dtype=bool))
    table = _neighbour_table(xy, s, strength.shape)
    used = bytearray(e + 1)
    used[e] = 1  # sentinel for "no neighbour"

    def grow(start: int) -> list:
        run, cur = [], start
        while True:
            for nxt in table[cur]:
                if not used[nxt]:
                    break
            else:
                return run
            used[nxt] = 1
            run.append(nxt)
            cur = nxt

    chains, closed = [], []
    for seed in np.argsort(-s, kind="stable").tolist():  # strongest unused edgel first
        if used[seed]:
            continue
        used[seed] = 1
        forward = grow(seed)
        backward = grow(seed)
        run = backward[::-1] + [seed] + forward
        if len(run) < min_edgels:
            continue
        pts = xy[run]
        chains.append(pts)
        closed.append(len(run) >= 8 and int(np.abs(pts[0] - pts[-1]).max()) <= 2)
    return EdgelChains(points=chains, closed=np.array(closed, dtype=bool))


def _smooth(pts: np.ndarray, closed: bool, half: int = 2) -> np.ndarray:
    """Moving average over 2*half+1 edgels (a stand-in for kAS's smoothing spline); shrinks at open ends."""
    n = pts.shape[0]
    if closed:
        idx = (np.arange(n)[:, None] + np.arange(-half, half + 1)[None, :]) % n
        return pts[idx].mean(axis=1)
    k = np.ones(2 * half + 1)
    count = np.convolve(np.ones(n), k, mode="same")
    return np.stack([np.convolve(pts[:, i], k, mode="same") / count for i in range(2)], axis=1)


def _tangents(sm: np.ndarray, closed: bool, step: int = 3) -> np.ndarray:
    """Local tangent angle at every edgel from the smoothed chain, central differences over +-step edgels."""
    n = sm.shape[0]
    i = np.arange(n)
    if closed:
        d = sm[(i + step) % n] - sm[(i - step) % n]
    else:
        d = sm[np.minimum(i + step, n - 1)] - sm[np.maximum(i - step, 0)]
    return np.arctan2(d[:, 1], d[:, 0])


def _split(pts: np.ndarray, tangent: np.ndarray, i0: int, i1: int, tol: float, max_turn: float, out: list) -> None:
    """Recursive split of the run pts[i0..i1] (indices into an unrolled chain) into straight pieces."""
    stack = [(i0, i1)]
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            out.append((a, b))
            continue
        p = pts[a : b + 1]
        chord = pts[b] - pts[a]
        norm = math.hypot(chord[0], chord[1])
        if norm < 1e-9:
            dist = np.hypot(*(p - pts[a]).T)
        else:
            dist = np.abs((p[:, 0] - pts[a, 0]) * chord[1] - (p[:, 1] - pts[a, 1]) * chord[0]) / norm
        k = int(np.argmax(dist))
        if dist[k] <= tol and norm > 0:
            # Tangents are undirected here (mod pi): a staircase can flip the local difference direction.
            turn = np.abs(np.angle(np.exp(2j * (tangent[a : b + 1] - math.atan2(chord[1], chord[0]))))) / 2
            k = int(np.argmax(turn))
            if turn[k] <= max_turn or k in (0, b - a):
                out.append((a, b))
                continue
        if k in (0, b - a):
            k = (b - a) // 2
        stack.append((a + k, b))
        stack.append((a, a + k))


def _unroll(pts: np.ndarray, closed: bool) -> np.ndarray:
    """The order in which a chain's edgels (n, 2) are split: (n,) as traced for an open chain; for a closed
    one (n + 1,) around the contour from its edgel farthest from the centroid (a corner, if it has any) and
    back to it, so that no side is cut by the tracer's arbitrary start."""
    n = pts.shape[0]
    if not closed:
        return np.arange(n)
    start = int(np.argmax(((pts - pts.mean(0)) ** 2).sum(1)))
    return (np.arange(n + 1) + start) % n


def _straight_pieces(unrolled: np.ndarray, tangent: np.ndarray, closed: bool, tol: float,
                     max_turn: float) -> list:
    """Sorted (a, b) index pairs into ``unrolled`` (L, 2) of the straight runs that tile it (successive runs
    share their end edgel); ``tangent`` (L,) the local tangent angles. A closed contour (L = n + 1) is split
    once at the edgel farthest from its start first, so both halves are open runs."""
    pieces: list = []
    if closed:
        n = unrolled.shape[0] - 1
        far = int(np.argmax(((unrolled - unrolled[0]) ** 2).sum(1)))
        _split(unrolled, tangent, 0, far, tol, max_turn, pieces)
        _split(unrolled, tangent, far, n, tol, max_turn, pieces)
    else:
        _split(unrolled, tangent, 0, unrolled.shape[0] - 1, tol, max_turn, pieces)
    return sorted(pieces)


class _ChainRuns(NamedTuple):
    """The s segments found on one chain, in order along it.

    first, last: (s,) int64 indices of the end edgels on the chain; back, front: (s, 2) float the end
    edgels (x, y); length: (s,) float arclength; strength: (s,) float mean edge strength of the edgels.
    """

    first: np.ndarray
    last: np.ndarray
    back: np.ndarray
    front: np.ndarray
    length: np.ndarray
    strength: np.ndarray


def _chain_runs(pts: np.ndarray, closed: bool, strength: np.ndarray, tol: float, max_turn: float,
                min_length: float) -> _ChainRuns:
    """The segments of one chain of edgels ``pts`` (n, 2) on the strength map (H, W), those with an
    arclength at most ``min_length`` dropped (see :func:`chain_segments`)."""
    n = pts.shape[0]
    ptsf = pts.astype(np.float64)
    order = _unroll(ptsf, closed)
    unrolled = ptsf[order]
    sm = _smooth(ptsf, closed)
    tangent = _tangents(sm, closed)[order]
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(sm[order], axis=0).T))])
    pieces = np.array(_straight_pieces(unrolled, tangent, closed, tol, max_turn), dtype=np.int64).reshape(-1, 2)
    a, b = pieces[:, 0], pieces[:, 1]
    length = arc[b] - arc[a]
    long = length > min_length
    a, b, length = a[long], b[long], length[long]
    s_edgel = strength[pts[order, 1], pts[order, 0]]
    stop = np.where(closed & (b == n), b - 1, b)  # the closing edgel repeats the first
    # One mean per run, as numpy sums a slice (pairwise, in the map's float32): a cumulative sum would
    # round differently.
    mean = np.array([float(s_edgel[i : j + 1].mean()) for i, j in zip(a.tolist(), stop.tolist(), strict=True)])
    return _ChainRuns(order[a], order[b], unrolled[a], unrolled[b], length, mean.reshape(-1))


def chain_segments(
    chains: EdgelChains,
    strength: np.ndarray,
    tol: float = SEGMENT_TOL,
    max_turn: float = SEGMENT_MAX_TURN,
    min_length: float = SEGMENT_MIN_LENGTH,
) -> Segments:
    """Cut every chain into roughly straight segments.

    Args:
        chains: :class:`EdgelChains` from :func:`chain_edgels`.
        strength: (H, W) edge strength map (for each segment's mean strength).
        tol: largest distance in pixels of a segment's edgels from its chord.
        max_turn: largest angle (radians) between the local tangent and the segment direction (kAS: pi/6).
        min_length: segments with arclength at most this are dropped (kAS: 10 px).
    Returns:
        :class:`Segments`, ordered by chain and by position along the chain.
    """
    if tol <= 0 or max_turn <= 0:
        raise ValueError(f"tol and max_turn must be positive, got {tol}, {max_turn}")
    runs = [_chain_runs(pts, bool(chains.closed[c]), strength, tol, max_turn, min_length)
            for c, pts in enumerate(chains.points)]  # the splits are sequential per chain
    count = np.array([len(r.first) for r in runs], dtype=np.int64)
    if not count.sum():
        z2, z1, zi = np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=np.int64)
        return Segments(z2, z2, z2, z1, z1, z1, zi, zi, zi)
    first, last, back, front, length, seg_strength = (np.concatenate(v) for v in zip(*runs, strict=True))
    d = front - back
    return Segments(
        back=back,
        front=front,
        centre=(back + front) / 2,
        orientation=np.mod(np.arctan2(d[:, 1], d[:, 0]), 2 * np.pi),
        length=length.astype(np.float64),
        strength=seg_strength.astype(np.float64),
        chain=np.repeat(np.arange(len(runs), dtype=np.int64), count),
        first=first.astype(np.int64),
        last=last.astype(np.int64),
    )
