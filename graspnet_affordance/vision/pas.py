"""Pairs of Adjacent Segments (PAS): network, detection, descriptor and dissimilarity (seed §2.4.2, App. A).

A PAS is a pair of contour segments that are adjacent in the contour segment
network of Ferrari et al. (2006, 2008): successive on one edgel chain, or linked
because the end of one chain points at the other chain. It has a location (mean of
the two segment centres), a scale ``N_d`` (distance between the centres), a
strength (mean of the two segment strengths) and the 6-D descriptor of the seed

    d = (r_x / N_d, r_y / N_d, theta_1, theta_2, l_1 / N_d, l_2 / N_d),

with ``r`` from the first segment's centre to the second's, ``theta_i`` the
segment orientations mod pi and ``l_i`` their lengths. The first segment is the
left one if ``|r_x| / N_d > 0.2``, else the top one (the seed's ordering).

The rotation-invariant variant (seed Appendix A) orders the segments by length,
shorter first, takes the centre-to-centre vector as the x axis of the PAS frame
and measures both orientations in that frame. Its ``r`` is then (1, 0) for every
PAS: we keep the 6-D layout so that one distance serves both variants (the
position term vanishes), and keep the angle of ``r`` in the image as the PAS's
canonical orientation, for 4-D Hough voting.

The dissimilarity is that of Ferrari et al. (2008),

    D(a, b) = w_r |r^a - r^b| + w_theta sum_i D_theta(theta_i^a, theta_i^b) + sum_i |log(l_i^a / l_i^b)|,

with ``D_theta`` the undirected angle difference in [0, pi/2] and ``w_r = 4``,
``w_theta = 2``. When a descriptor's segment order sits near its rule's boundary
the order is unstable under noise, so both orders are tried and the smaller D kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import Tensor

from graspnet_affordance.vision.edges import (
    EDGE_HIGH,
    EDGE_LOW,
    EDGE_SIGMA,
    SEGMENT_MAX_TURN,
    SEGMENT_MIN_LENGTH,
    SEGMENT_TOL,
    EdgelChains,
    EdgeMap,
    Segments,
    chain_edgels,
    chain_segments,
    edge_map,
)

__all__ = ["PASConfig", "PASFeatures", "ImageContours", "PASImage", "segment_network", "describe_pas", "extract_pas",
           "pas_distance", "ORDER_THRESHOLD"]

ORDER_THRESHOLD = 0.2  # |r_x| / N_d above which the left segment comes first (the seed's ordering rule)


@dataclass(frozen=True)
class PASConfig:
    """Image -> PAS (:func:`extract_pas`), with the foreground isolated
    (:func:`~graspnet_affordance.detection.image_pas`): the one place these settings' defaults live (the CLI's
    ``visual_learning.pas.*`` keys are generated from the fields).

    The thresholds and lengths suit 320 x 240 images whose objects span 40-80 pixels. kAS's settings on
    pb edges (sigma 1, hysteresis 0.04 / 0.1, segments over 10 px, links only from chains of 30 edgels)
    find only a handful of segments on such an object; they suit outlines of a hundred pixels and more.
    """

    low: float = EDGE_LOW  # Canny hysteresis thresholds on the normalised gradient magnitude (contrast units)
    high: float = EDGE_HIGH
    sigma: float = EDGE_SIGMA  # Gaussian smoothing before the gradient, pixels
    min_length: float = SEGMENT_MIN_LENGTH  # shortest segment kept (arclength), pixels
    min_link_edgels: int = 8  # a link between two chains needs one of them this long (edgels)
    suppress_background: bool = True  # grey out what the triplet's background image explains
    suppress_shadow: bool = True  # ... and the cast shadow (the data set's shadow colour model, where it has one)
    tol: float = SEGMENT_TOL  # largest distance of a segment's edgels from its chord, pixels
    max_turn: float = SEGMENT_MAX_TURN  # largest turn of the local tangent away from a segment's direction (kAS)
    reach: float = 12.0  # how far along a chain's end tangent it links to another chain, pixels

    def __post_init__(self) -> None:
        if not 0.0 <= self.low <= self.high:
            raise ValueError(f"low, high: expected 0 <= low <= high, got low={self.low}, high={self.high}")
        for name in ("sigma", "min_length", "min_link_edgels"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("tol", "max_turn", "reach"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")

    def extract_kwargs(self) -> dict:
        """The settings :func:`extract_pas` reads, as its keywords (every field but the two suppressions)."""
        return {name: getattr(self, name) for name in _EXTRACT_FIELDS}


# The fields of PASConfig that extract_pas reads; the suppressions act on the image before it.
_EXTRACT_FIELDS = ("low", "high", "sigma", "min_length", "min_link_edgels", "tol", "max_turn", "reach")


@dataclass
class PASFeatures:
    """PAS of one image.

    Attributes:
        pairs: (P, 2) int, indices into the :class:`Segments` of (first, second) segment in descriptor order.
        location: (P, 2) float, mean of the two segment centres (x, y).
        scale: (P,) float, distance between the centres, ``N_d`` > 0.
        strength: (P,) float, mean of the two segments' strengths.
        descriptor: (P, 6) float, ``(r_x, r_y, theta_1, theta_2, l_1, l_2)`` normalised by ``N_d``;
            ``theta`` in [0, pi), and in the rotation-invariant variant relative to ``r`` (so r = (1, 0)).
        angle: (P,) float in [0, 2 pi), image angle of the centre-to-centre vector first -> second.
        rotation_invariant: which variant the descriptors are.
    """

    pairs: np.ndarray
    location: np.ndarray
    scale: np.ndarray
    strength: np.ndarray
    descriptor: np.ndarray
    angle: np.ndarray
    rotation_invariant: bool = False

    def __len__(self) -> int:
        return int(self.scale.shape[0])


@dataclass
class ImageContours:
    """Everything :func:`extract_pas` computes on the way: edge map, chains, segments, network, PAS.

    Attributes:
        edges: :class:`EdgeMap`; chains: :class:`EdgelChains`; segments: :class:`Segments` (S of them);
        network: (A, 2) int adjacent segment pairs, i < j; pas: :class:`PASFeatures`.
    """

    edges: EdgeMap
    chains: EdgelChains
    segments: Segments
    network: np.ndarray
    pas: PASFeatures

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the image."""
        return tuple(self.edges.mask.shape)

    def light(self) -> PASImage:
        """What fragments and matching read (segments, PAS, image size), without the edge map and chains:
        a fraction of the memory, for keeping many images' contours at once."""
        return PASImage(segments=self.segments, pas=self.pas, shape=self.shape)


@dataclass
class PASImage:
    """Segments and PAS of one image of size ``shape`` (H, W): an :class:`ImageContours` without the edge map,
    chains and network (see :meth:`ImageContours.light`); accepted wherever only segments and PAS are read."""

    segments: Segments
    pas: PASFeatures
    shape: tuple[int, int]


def _segment_cover(chains: EdgelChains, segments: Segments, offsets: np.ndarray) -> np.ndarray:
    """(E,) index of the segment covering each edgel of the concatenated chains, -1 where none does."""
    n_c = np.diff(offsets)[segments.chain]
    span = segments.last - segments.first
    span = np.where(span >= 0, span, span + n_c)  # a segment across a closed chain's start wraps
    count = span + 1
    seg = np.repeat(np.arange(len(segments)), count)
    step = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    local = (segments.first[seg] + step) % n_c[seg]  # closed chains wrap
    cover = np.full(offsets[-1], -1, dtype=np.int64)
    cover[offsets[segments.chain[seg]] + local] = seg
    return cover


def _window_cover(cover, offsets, chain, local, closed, half):
    """(L, 2*half+1) covering segments of the edgels within +-half of each (chain, local index)."""
    n = np.diff(offsets)[chain][:, None]
    idx = local[:, None] + np.arange(-half, half + 1)[None, :]
    wrap = closed[chain][:, None]
    inside = wrap | ((idx >= 0) & (idx < n))
    idx = np.where(wrap, idx % n, np.clip(idx, 0, n - 1))
    return np.where(inside, cover[offsets[chain][:, None] + idx], -1)


def _chain_neighbour_pairs(chains: EdgelChains, segments: Segments) -> np.ndarray:
    """(A, 2) pairs of segments adjacent along their chain: successive ones, and a closed chain's last and
    first (when it has two or more)."""
    s = len(segments)
    same = segments.chain[1:] == segments.chain[:-1]  # segments come ordered along their chains
    successive = np.stack([np.arange(s - 1)[same], np.arange(1, s)[same]], axis=1)
    seg_ids = np.arange(s)
    first_of = np.full(len(chains), -1)
    last_of = np.full(len(chains), -1)
    np.maximum.at(last_of, segments.chain, seg_ids)
    first_of[segments.chain[::-1]] = seg_ids[::-1]  # reversed, so the smallest index is written last
    wrap = chains.closed & (last_of > first_of) & (first_of >= 0)
    return np.concatenate([successive, np.stack([first_of[wrap], last_of[wrap]], axis=1)])


class _ChainLayout(NamedTuple):
    """The E edgels of C chains concatenated.

    lengths: (C,) edgels per chain; offsets: (C + 1,) where each chain starts; xy: (E, 2) float edgels;
    owner: (E,) chain of each edgel; local: (E,) its index along the chain; cover: (E,) the segment
    covering it (-1: none); closed: (C,) bool.
    """

    lengths: np.ndarray
    offsets: np.ndarray
    xy: np.ndarray
    owner: np.ndarray
    local: np.ndarray
    cover: np.ndarray
    closed: np.ndarray


def _chain_layout(chains: EdgelChains, segments: Segments) -> _ChainLayout:
    """The :class:`_ChainLayout` of ``chains`` and the ``segments`` on them."""
    lengths = np.array([len(p) for p in chains.points], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    owner = np.repeat(np.arange(len(chains)), lengths)
    return _ChainLayout(lengths, offsets, np.concatenate(chains.points).astype(np.float64), owner,
                        np.arange(offsets[-1]) - offsets[owner], _segment_cover(chains, segments, offsets),
                        chains.closed)


class _ChainEnds(NamedTuple):
    """The 2 O ends of the O open chains, all first ends then all last ends.

    edgel: (2 O,) index of the end edgel in the layout; chain: (2 O,) its chain; tangent: (2 O, 2) unit
    outward direction; is_first: (2 O,) bool, the chain's first end.
    """

    edgel: np.ndarray
    chain: np.ndarray
    tangent: np.ndarray
    is_first: np.ndarray


def _open_ends(layout: _ChainLayout) -> _ChainEnds:
    """Endpoints of the open chains with their outward tangents, taken over up to 4 edgels inward (pixel
    staircases are noisy over fewer)."""
    open_c = np.nonzero(~layout.closed)[0]
    k = np.minimum(4, layout.lengths[open_c] - 1)
    ends = np.concatenate([layout.offsets[open_c], layout.offsets[open_c + 1] - 1])
    inner = np.concatenate([layout.offsets[open_c] + k, layout.offsets[open_c + 1] - 1 - k])
    t = layout.xy[ends] - layout.xy[inner]
    t /= np.linalg.norm(t, axis=1, keepdims=True).clip(1e-9)
    return _ChainEnds(ends, np.concatenate([open_c, open_c]), t, np.arange(ends.size) < open_c.size)


def _edgels_ahead(layout: _ChainLayout, ends: _ChainEnds, reach: float, near_width: float, far_width: float,
                  min_link_edgels: int) -> tuple[np.ndarray, np.ndarray]:
    """Every (end, edgel of another chain) in the end's trapezoid: ``near_width`` wide at the end,
    ``far_width`` wide ``reach`` pixels out along its tangent; links between two chains both shorter than
    ``min_link_edgels`` are left out (kAS).

    Returns:
        e_idx (L,) index into ``ends`` and g (L,) edgel index in the layout, L pairs.
    """
    hits = cKDTree(layout.xy).query_ball_point(layout.xy[ends.edgel], r=reach + 0.5)
    n_hits = np.array([len(h) for h in hits], dtype=np.int64)
    if not n_hits.sum():
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    e_idx = np.repeat(np.arange(ends.edgel.size), n_hits)
    g = np.concatenate([np.asarray(h, dtype=np.int64) for h in hits if h])  # the ball queries are ragged
    d = layout.xy[g] - layout.xy[ends.edgel[e_idx]]
    t = ends.tangent[e_idx]
    u = (d * t).sum(1)  # along the tangent
    v = np.abs(d[:, 0] * t[:, 1] - d[:, 1] * t[:, 0])  # across it
    ok = (u > 0) & (u <= reach) & (v <= near_width / 2 + (far_width - near_width) / 2 * u / reach)
    ok &= layout.owner[g] != ends.chain[e_idx]
    ok &= np.maximum(layout.lengths[layout.owner[g]], layout.lengths[ends.chain[e_idx]]) >= min_link_edgels
    return e_idx[ok], g[ok]


def _link_points(layout: _ChainLayout, e_idx: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One link per (end, other chain) from the pairs of :func:`_edgels_ahead`: to the other chain's endpoint
    if one is in the trapezoid, else to the median (along that chain) of its edgels there, a T-junction.

    Returns:
        e_sel (J,) end and g_sel (J,) edgel of each link, sorted by end then chain.
    """
    other = layout.owner[g]
    is_end = (layout.local[g] == 0) | (layout.local[g] == layout.lengths[other] - 1)
    order = np.lexsort((layout.local[g], ~is_end, other, e_idx))
    e_idx, g, other, is_end = e_idx[order], g[order], other[order], is_end[order]
    key = e_idx * len(layout.lengths) + other
    start = np.nonzero(np.r_[True, key[1:] != key[:-1]])[0]
    count = np.diff(np.r_[start, key.size])
    pick = np.where(is_end[start], start, start + count // 2)
    return e_idx[pick], g[pick]


def _link_pairs(layout: _ChainLayout, ends: _ChainEnds, e_sel: np.ndarray, g_sel: np.ndarray,
                slack: int) -> np.ndarray:
    """(A, 2) segment pairs of the links (``e_sel``, ``g_sel``) (J,): the linking chain's end segment (the
    first covered edgel within ``2 slack`` going inward from the end) with every segment covering the other
    chain within ``slack`` edgels of the link point."""
    chain = ends.chain[e_sel]
    src_local = np.where(ends.is_first, 0, layout.lengths[ends.chain] - 1)[e_sel]
    src_dir = np.where(ends.is_first, 1, -1)[e_sel]
    walk = src_local[:, None] + src_dir[:, None] * np.arange(2 * slack + 1)[None, :]
    walk = np.clip(walk, 0, layout.lengths[chain][:, None] - 1)
    walk_cover = layout.cover[layout.offsets[chain][:, None] + walk]
    has = (walk_cover >= 0).any(1)
    src = walk_cover[np.arange(walk.shape[0]), np.argmax(walk_cover >= 0, axis=1)]
    tgt = _window_cover(layout.cover, layout.offsets, layout.owner[g_sel], layout.local[g_sel], layout.closed, slack)
    src_b = np.broadcast_to(src[:, None], tgt.shape)
    ok = has[:, None] & (tgt >= 0)
    return np.stack([src_b[ok], tgt[ok]], axis=1)


def segment_network(
    chains: EdgelChains,
    segments: Segments,
    reach: float = PASConfig.reach,
    near_width: float = 2.0,
    far_width: float = 6.0,
    min_link_edgels: int = PASConfig.min_link_edgels,
    slack: int = 6,
) -> np.ndarray:
    """Adjacent segment pairs of the contour segment network (Ferrari et al. 2006; kAS ``BuildMainLinesNetwork``).

    Two segments are adjacent when they are successive on a chain (a closed chain also joins its last
    segment to its first), or when the end of one chain points at another chain: an edgel of the other
    chain lies in the trapezoid ``near_width`` wide at the endpoint, ``far_width`` wide ``reach`` pixels out
    along the end tangent. The chain's end segment is then joined to the other chain's segments within
    ``slack`` edgels of the link point: its end segment for an endpoint-to-endpoint link, the segment under a
    T-junction, and its neighbour too when the junction falls at a segment boundary. As in kAS, a link is
    dropped when both chains have fewer than ``min_link_edgels`` edgels. (kAS's segments bridging a link
    across two chains are not built.)

    Args:
        chains: C edgel chains; segments: S segments on them (from :func:`chain_segments`).
    Returns:
        (A, 2) int array of adjacent segment index pairs, i < j, sorted, unique.
    """
    if len(segments) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    pairs = [_chain_neighbour_pairs(chains, segments)]
    layout = _chain_layout(chains, segments)
    ends = _open_ends(layout)
    e_idx, g = _edgels_ahead(layout, ends, reach, near_width, far_width, min_link_edgels)
    if g.size:
        pairs.append(_link_pairs(layout, ends, *_link_points(layout, e_idx, g), slack))
    net = np.concatenate(pairs).astype(np.int64)
    net = np.sort(net, axis=1)
    net = net[net[:, 0] != net[:, 1]]
    return np.unique(net, axis=0).reshape(-1, 2)


def describe_pas(segments: Segments, network: np.ndarray, rotation_invariant: bool = False) -> PASFeatures:
    """PAS descriptors for the adjacent segment pairs; pairs with coincident centres are dropped.

    Args:
        segments: S segments (centre, orientation, length, strength).
        network: (A, 2) int adjacent segment pairs.
        rotation_invariant: Appendix A variant (length order, orientations relative to r).
    Returns:
        :class:`PASFeatures` with P <= A features.
    """
    network = np.asarray(network, dtype=np.int64).reshape(-1, 2)
    i, j = network[:, 0], network[:, 1]
    r = segments.centre[j] - segments.centre[i]
    n = np.hypot(r[:, 0], r[:, 1])
    keep = n > 1e-9
    i, j, r, n = i[keep], j[keep], r[keep], n[keep]
    if rotation_invariant:
        # Shorter segment first; equal lengths fall back to the index order, which rotation does not change.
        swap = segments.length[j] < segments.length[i]
    else:
        left_right = np.abs(r[:, 0]) / n > ORDER_THRESHOLD
        swap = np.where(left_right, r[:, 0] < 0, r[:, 1] < 0)
    first, second = np.where(swap, j, i), np.where(swap, i, j)
    r = np.where(swap[:, None], -r, r)
    angle = np.mod(np.arctan2(r[:, 1], r[:, 0]), 2 * np.pi)
    theta = segments.orientation[np.stack([first, second], 1)]
    if rotation_invariant:
        theta = theta - angle[:, None]
        unit = np.broadcast_to(np.array([1.0, 0.0]), r.shape)
    else:
        unit = r / n[:, None]
    lengths = segments.length[np.stack([first, second], 1)] / n[:, None]
    desc = np.concatenate([unit, np.mod(theta, np.pi), lengths], axis=1)
    return PASFeatures(
        pairs=np.stack([first, second], axis=1),
        location=(segments.centre[first] + segments.centre[second]) / 2,
        scale=n,
        strength=(segments.strength[first] + segments.strength[second]) / 2,
        descriptor=desc,
        angle=angle,
        rotation_invariant=rotation_invariant,
    )


def extract_pas(image: np.ndarray, config: PASConfig | None = None, rotation_invariant: bool = False,
                **overrides) -> ImageContours:
    """Image -> edge map -> chains -> segments -> network -> PAS.

    Args:
        image: (H, W) grey or (H, W, 3) RGB, uint8 or float in [0, 1].
        config: the settings (:class:`PASConfig`, default its defaults); the suppressions are not read here.
        rotation_invariant: the Appendix A descriptor variant (a property of the codebook and models that
            read the PAS, so not a setting of its own).
        overrides: keywords replacing fields of ``config`` (any of :meth:`PASConfig.extract_kwargs`' keys).
    Returns:
        :class:`ImageContours`.
    """
    config = config if config is not None else PASConfig()
    if not isinstance(config, PASConfig):
        raise TypeError(f"config: expected a PASConfig or None, got {type(config).__name__}")
    if overrides:
        unknown = sorted(set(overrides) - set(_EXTRACT_FIELDS))
        if unknown:
            raise TypeError(f"extract_pas: unknown keywords {unknown}; the settings are {list(_EXTRACT_FIELDS)}")
        config = replace(config, **overrides)
    edges = edge_map(image, sigma=config.sigma, low=config.low, high=config.high)
    chains = chain_edgels(edges)
    segments = chain_segments(chains, edges.strength, tol=config.tol, max_turn=config.max_turn,
                              min_length=config.min_length)
    network = segment_network(chains, segments, reach=config.reach, min_link_edgels=config.min_link_edgels)
    pas = describe_pas(segments, network, rotation_invariant=rotation_invariant)
    return ImageContours(edges=edges, chains=chains, segments=segments, network=network, pas=pas)


def _ambiguous(d: Tensor, rotation_invariant: bool, margin: float) -> Tensor:
    if rotation_invariant:
        return (d[..., 4] - d[..., 5]).abs() < margin * (d[..., 4] + d[..., 5])
    return (d[..., 0].abs() - ORDER_THRESHOLD).abs() < margin


def _swap_order(d: Tensor, rotation_invariant: bool) -> Tensor:
    # Swapping the segments reverses r; in the rotation-invariant frame the axis flips with it, so r stays (1, 0)
    # and the orientations, being mod pi, are unchanged: only the segment slots trade places.
    r = d[..., :2] if rotation_invariant else -d[..., :2]
    return torch.cat([r, d[..., 3:4], d[..., 2:3], d[..., 5:6], d[..., 4:5]], dim=-1)


def _raw_distance(a: Tensor, b: Tensor, w_r: float, w_theta: float) -> Tensor:
    """(..., Na, Nb) D of (..., Na, 6) and (..., Nb, 6) in the given segment orders. Per coordinate on
    (Na, Nb) planes (reductions over a trailing pair are slow); ``min(d, pi - d) = pi/2 - |d - pi/2|`` for the
    angle difference d in [0, pi) of angles reduced mod pi, logs of the lengths taken once per descriptor."""
    h = math.pi / 2
    ta, tb = a[..., 2:4].remainder(math.pi).unsqueeze(-2), b[..., 2:4].remainder(math.pi).unsqueeze(-3)
    tiny = torch.finfo(a.dtype).tiny
    la, lb = a[..., 4:6].clamp_min(tiny).log().unsqueeze(-2), b[..., 4:6].clamp_min(tiny).log().unsqueeze(-3)
    ra, rb = a[..., :2].unsqueeze(-2), b[..., :2].unsqueeze(-3)
    pos = torch.hypot(ra[..., 0] - rb[..., 0], ra[..., 1] - rb[..., 1])
    ori = (h - ((ta[..., 0] - tb[..., 0]).abs() - h).abs()) + (h - ((ta[..., 1] - tb[..., 1]).abs() - h).abs())
    length = (la[..., 0] - lb[..., 0]).abs() + (la[..., 1] - lb[..., 1]).abs()
    return w_r * pos + w_theta * ori + length


def pas_distance(
    a: Tensor | np.ndarray,
    b: Tensor | np.ndarray,
    w_r: float = 4.0,
    w_theta: float = 2.0,
    order_margin: float = 0.05,
    rotation_invariant: bool = False,
) -> Tensor:
    """Pairwise PAS dissimilarity D of Ferrari et al. (2008).

    Args:
        a: (..., Na, 6) descriptors; b: (..., Nb, 6) descriptors (same variant, batch dims broadcast).
        w_r, w_theta: weights of the position and orientation terms (4 and 2 in the paper).
        order_margin: a descriptor whose segment order is within this of its rule's boundary (``| |r_x| - 0.2 |``,
            or relative length difference in the rotation-invariant variant) is also compared in the other
            order, keeping the smaller D; 0 disables.
        rotation_invariant: the descriptors are the Appendix A variant (decides the order rule above).
    Returns:
        (..., Na, Nb) dissimilarities >= 0, in the dtype and on the device of ``a``.
    """
    a = a if isinstance(a, Tensor) else torch.as_tensor(a)
    b = torch.as_tensor(b, dtype=a.dtype, device=a.device)
    if a.shape[-1] != 6 or b.shape[-1] != 6 or a.dim() < 2 or b.dim() < 2:
        raise ValueError(f"descriptors: expected (..., N, 6), got a {tuple(a.shape)}, b {tuple(b.shape)}")
    if not a.is_floating_point():
        raise ValueError(f"descriptors: expected a floating dtype, got {a.dtype}")
    dist = _raw_distance(a, b, w_r, w_theta)
    if order_margin > 0:
        amb = _ambiguous(a, rotation_invariant, order_margin).unsqueeze(-1) | _ambiguous(
            b, rotation_invariant, order_margin
        ).unsqueeze(-2)
        if bool(amb.any()):
            swapped = _raw_distance(a, _swap_order(b, rotation_invariant), w_r, w_theta)
            dist = torch.where(amb, torch.minimum(dist, swapped), dist)
    return dist
