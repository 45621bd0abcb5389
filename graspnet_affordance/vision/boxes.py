"""Ground-truth grasp boxes synthesised from aspect neighbours (seed §4.3, Fig. 4.3).

A triplet shows one demonstrated grasp, so image differencing gives one grasp
region per image; a test image affords the object's other grasps too. For every
image and every other grasp type of its object, the seed takes the sample of that
type with the nearest viewing angle on the aspect sphere; if it is within
alpha = 10 degrees of viewing angle and beta = 25 degrees of camera in-plane
rotation, its box is moved by the projected sensor positions and scaled by the
depth ratio s = Z1 / Z2:

    2B = p2 + s (1B - p1)

(the seed's "translate into p1's frame, back into image 2's frame, scale"; the
scaling is taken about p2, the point the box is attached to, so that a change of
distance does not move the box). Otherwise the type gets no box in that image.
Samples of an upside-down object are never neighbours of samples of an upright
one; types whose two hand orientations share one grasp region (the seed's list)
lend each other their boxes where one is missing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

from graspnet_affordance import geometry as G
from graspnet_affordance.vision.aspects import camera_in_object

__all__ = ["box_from_mask", "box_iou", "in_plane_rotation", "BoxSamples", "BoxSynthesis", "synthesize_boxes",
           "SynthesizedBoxes",
           "SEED_SHARED_REGIONS", "shared_partners"]

# Seed §4.3, "special cases": the two hand orientations of these types share grasp regions.
SEED_SHARED_REGIONS = {"spray_bottle": ("nozzle", "bottom"), "detergent_bottle": ("bottom",), "bowl": ("rim",),
                       "spatula": ("handle",), "hammer": ("top",)}
_ORIENTATION_SUFFIXES = (("_overhand", "_underhand"), ("_thumb_in", "_thumb_out"))


def box_from_mask(mask: np.ndarray) -> np.ndarray | None:
    """(4,) [x0, y0, x1, y1] bounding box of a (H, W) mask (x1, y1 exclusive), None if empty."""
    ys = np.flatnonzero(mask.any(1))
    xs = np.flatnonzero(mask.any(0))
    if len(xs) == 0:
        return None
    return np.array([xs[0], ys[0], xs[-1] + 1, ys[-1] + 1], float)


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(...,) intersection over union of boxes a, b (..., 4) [x0, y0, x1, y1]; NaN where either is NaN."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape[-1] != 4 or b.shape[-1] != 4:
        raise ValueError(f"expected boxes (..., 4), got {a.shape}, {b.shape}")
    iw = np.clip(np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0]), 0, None)
    ih = np.clip(np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1]), 0, None)
    inter = iw * ih
    area = lambda x: np.clip(x[..., 2] - x[..., 0], 0, None) * np.clip(x[..., 3] - x[..., 1], 0, None)  # noqa: E731
    union = area(a) + area(b) - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, inter / union, 0.0) + 0.0 * (a.sum(-1) + b.sum(-1))  # NaN propagates


def shared_partners(categories: np.ndarray, labels: np.ndarray, vocabulary: list[str]) -> np.ndarray:
    """(G,) index of the type sharing its grasp region with each vocabulary entry (-1 for none).

    ``vocabulary`` entries are "category/label"; pairs follow :data:`SEED_SHARED_REGIONS` with the
    generator's orientation suffixes (overhand/underhand, thumb in/out).
    """
    index = {v: k for k, v in enumerate(vocabulary)}
    out = np.full(len(vocabulary), -1)
    for v, k in index.items():
        cat, _, label = v.partition("/")
        for a, b in _ORIENTATION_SUFFIXES:
            for x, y in ((a, b), (b, a)):
                if label.endswith(x) and label[: -len(x)] in SEED_SHARED_REGIONS.get(cat, ()):
                    out[k] = index.get(f"{cat}/{label[: -len(x)]}{y}", -1)
    return out


def in_plane_rotation(q_a: torch.Tensor, q_b: torch.Tensor) -> torch.Tensor:
    """(...,) camera in-plane rotation (radians, in [0, pi]) between two views of one object.

    Args:
        q_a, q_b: (..., 4) object orientations in the camera frame (x_cam = R(q) x_obj + p).
    The relative camera rotation R_a R_b^T is split into swing and twist about the optical axis;
    the twist angle is the in-plane rotation.
    """
    rel = G.quat_multiply(q_a, G.quat_conjugate(q_b))
    twist = 2.0 * torch.atan2(rel[..., 3], rel[..., 0])
    return torch.remainder(twist + torch.pi, 2 * torch.pi).sub(torch.pi).abs()


class BoxSamples(NamedTuple):
    """The S samples box synthesis reads.

    boxes: (S, 2, 4) extracted grasp-region boxes [left, right] per sample (NaN where none);
    object_id: (S,) object of each sample; type_index: (S,) long grasp type (vocabulary index);
    obj_p, obj_q: (S, 3), (S, 4) object (sensor) pose in the left camera frame;
    upside_down: (S,) bool, True where the object was presented upside down.
    """

    boxes: np.ndarray
    object_id: np.ndarray
    type_index: np.ndarray
    obj_p: np.ndarray
    obj_q: np.ndarray
    upside_down: np.ndarray


@dataclass(frozen=True)
class BoxSynthesis:
    """§4.3's rule: a neighbour passes within ``alpha_deg`` of viewing angle and ``beta_deg`` of in-plane
    rotation, in the same placement; ``neighbours`` > 1 takes the coordinate-wise median of the moved boxes
    of those of the type's ``neighbours`` nearest samples that pass (1 is the seed's rule: more average out
    the demonstrations' own spread). ``exclude_self``: never use a target as its own neighbour (to check
    synthesis against extraction)."""

    alpha_deg: float = 10.0
    beta_deg: float = 25.0
    neighbours: int = 1
    exclude_self: bool = False

    def __post_init__(self) -> None:
        if self.neighbours < 1:
            raise ValueError(f"neighbours must be >= 1, got {self.neighbours}")


@dataclass
class SynthesizedBoxes:
    """``boxes`` (T, G, 2, 4) per target row, vocabulary type and camera (NaN where none);
    ``neighbour`` (T, G, 2) source row (-1 where none)."""

    boxes: np.ndarray
    neighbour: np.ndarray


class _SampleViews(NamedTuple):
    """What box synthesis reads of the S samples, in the forms it computes with.

    direction: (S, 3) float64 camera direction on the aspect sphere; q: (S, 4) float64 object orientation;
    pix: (S, 2, 2) pixel position and depth: (S, 2) depth of each sensor origin in the left and right
    cameras; obj: (S,) long object index; types: (S,) long grasp type; upside: (S,) upside-down flags;
    start, counts: (G,) first column and size of each type's block once the columns are sorted by type.
    """

    direction: torch.Tensor
    q: torch.Tensor
    pix: np.ndarray
    depth: np.ndarray
    obj: torch.Tensor
    types: torch.Tensor
    upside: torch.Tensor
    start: torch.Tensor
    counts: torch.Tensor


def _check_box_inputs(samples: BoxSamples, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(S, 2, 4) float boxes and (2, 3, 4) float projections, or a ValueError naming the bad argument."""
    S = len(samples.object_id)
    boxes = np.asarray(samples.boxes, float)
    if (boxes.shape != (S, 2, 4) or samples.obj_p.shape != (S, 3) or samples.obj_q.shape != (S, 4)
            or len(samples.type_index) != S):
        raise ValueError(f"expected boxes (S, 2, 4), obj_p (S, 3), obj_q (S, 4), type_index (S,) with S={S}; got "
                         f"{boxes.shape}, {samples.obj_p.shape}, {samples.obj_q.shape}, "
                         f"{np.shape(samples.type_index)}")
    P = np.asarray(P, float)
    if P.shape != (2, 3, 4):
        raise ValueError(f"expected P of shape (2, 3, 4), got {P.shape}")
    return boxes, P


def _project_origins(P: np.ndarray, obj_p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel positions (S, 2, 2) and depths (S, 2) of the sensor origins ``obj_p`` (S, 3) in the two cameras
    ``P`` (2, 3, 4): the homogeneous projection ``P [p; 1]``."""
    h = np.einsum("vij,sj->svi", P, np.concatenate([obj_p, np.ones((len(obj_p), 1))], 1))  # (S, 2, 3)
    return h[..., :2] / h[..., 2:], h[..., 2]


def _sample_views(samples: BoxSamples, P: np.ndarray, n_types: int) -> _SampleViews:
    """The :class:`_SampleViews` of ``samples`` seen through the cameras ``P`` (2, 3, 4), ``n_types`` types."""
    t = lambda a: torch.as_tensor(np.asarray(a, float))  # noqa: E731
    direction, _ = camera_in_object(t(samples.obj_p), t(samples.obj_q))
    pix, depth = _project_origins(P, samples.obj_p)
    _, obj_idx = np.unique(samples.object_id, return_inverse=True)
    types = torch.as_tensor(np.asarray(samples.type_index), dtype=torch.long)
    # Columns sorted by type once; within a row, the nearest neighbour of type g is the first
    # column of g's block after sorting that row by (type, viewing angle).
    counts = torch.bincount(types, minlength=n_types)
    return _SampleViews(direction, t(samples.obj_q), pix, depth, torch.as_tensor(obj_idx), types,
                        torch.as_tensor(samples.upside_down), torch.cumsum(counts, 0) - counts, counts)


def _nearest_of_each_type(cos: torch.Tensor, ok: torch.Tensor, views: _SampleViews,
                          k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``k`` candidates of every type nearest to each target in viewing angle.

    Args:
        cos: (R, S) cosine of the viewing angle between each target row and each sample;
        ok: (R, S) bool, the samples that may lend a target their box (same object, box present).
    Returns:
        j (R, G, k) long sample indices, nearest first (meaningless where not found), and found (R, G, k) bool.
    """
    S = cos.shape[1]
    # One sort per row by (type, viewing angle), non-candidates last within their type's block.
    key = torch.where(ok, 1.0 - cos, torch.full_like(cos, 3.0)) + 4.0 * views.types[None].to(cos.dtype)
    order = torch.argsort(key, dim=1, stable=True)
    rank = torch.arange(k)
    j = order[:, (views.start[:, None] + rank).clamp_max(S - 1)]
    found = (rank[None] < views.counts[:, None])[None] & ok.gather(1, j.flatten(1)).view(j.shape)
    return j, found


def _passes_rule(views: _SampleViews, rows: torch.Tensor, j: torch.Tensor, found: torch.Tensor, cos: torch.Tensor,
                 rule: BoxSynthesis) -> torch.Tensor:
    """(R, G, k) bool: the candidates ``j`` (R, G, k) of the target ``rows`` (R,) within ``alpha`` of viewing
    angle (``cos`` (R, S)) and ``beta`` of in-plane rotation, in the same placement (upright or upside down)."""
    close = found & (cos.gather(1, j.flatten(1)).view(j.shape) >= np.cos(np.radians(rule.alpha_deg)))
    roll = in_plane_rotation(views.q[rows][:, None, None].expand(*j.shape, 4), views.q[j])
    close &= roll <= np.radians(rule.beta_deg)
    close &= views.upside[rows][:, None, None] == views.upside[j]
    return close


def _move_boxes(boxes: np.ndarray, pix: np.ndarray, depth: np.ndarray, rows: np.ndarray, j: np.ndarray,
                close: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """§4.3's move of the neighbours' boxes into the targets' images, in one camera: 2B = p2 + s (1B - p1).

    Args:
        boxes: (S, 4) the samples' boxes; pix: (S, 2) and depth: (S,) their sensor origins in this camera;
        rows: (R,) targets; j: (R, G, k) candidates; close: (R, G, k) bool, those that pass the rule.
    Returns:
        box (R, G, 4): the moved box (the coordinate-wise median over the passing candidates when k > 1),
        has (R, G) bool: some candidate passed, and source (R, G): the nearest that passed.
    """
    s = (depth[j] / depth[rows][:, None, None])[..., None]  # (R, G, k, 1) Z1 / Z2
    p1, p2 = np.tile(pix[j], 2), np.tile(pix[rows], 2)[:, None, None]
    moved = np.where(close[..., None], p2 + s * (boxes[j] - p1), np.nan)
    with np.errstate(all="ignore"):
        box = moved[..., 0, :] if j.shape[-1] == 1 else np.nanmedian(moved, axis=2)
    first = np.argmax(close, -1)  # the nearest one that passed
    return box, close.any(-1), np.take_along_axis(j, first[..., None], -1)[..., 0]


def _borrow_from_partners(out: np.ndarray, nb: np.ndarray, partners: np.ndarray) -> None:
    """Where a type has no box, take its partner's (the types sharing one grasp region), in place.

    Args:
        out: (T, G, 2, 4) boxes (NaN where none); nb: (T, G, 2) their source rows; partners: (G,) (-1 none).
    """
    has = partners >= 0
    borrowed = out[:, np.where(has, partners, 0)]
    nb_borrowed = nb[:, np.where(has, partners, 0)]
    take = has[None, :, None] & np.isnan(out).any(-1) & np.isfinite(borrowed).all(-1)
    out[take] = borrowed[take]
    nb[take] = nb_borrowed[take]


def synthesize_boxes(samples: BoxSamples, P: np.ndarray, targets: np.ndarray | None = None, n_types: int | None = None,
                     partners: np.ndarray | None = None, config: BoxSynthesis | None = None,
                     chunk: int = 1024) -> SynthesizedBoxes:
    """Ground-truth boxes of every type in every target image from its nearest aspect neighbour.

    Args:
        samples: the S samples (:class:`BoxSamples`).
        P: (2, 3, 4) projection matrices of the left and right cameras.
        targets: (T,) rows to synthesise boxes for (default all rows).
        n_types: vocabulary size G (default ``type_index.max() + 1``).
        partners: (G,) type sharing its grasp region with each type (-1 none), see :func:`shared_partners`.
        config: the neighbour rule (:class:`BoxSynthesis`, default the seed's).
        chunk: target rows per block (memory).
    Returns:
        :class:`SynthesizedBoxes`.
    """
    rule = config or BoxSynthesis()
    boxes, P = _check_box_inputs(samples, P)
    S = len(samples.object_id)
    targets = np.arange(S) if targets is None else np.asarray(targets)
    G_ = int(n_types if n_types is not None else np.max(samples.type_index) + 1)
    views = _sample_views(samples, P, G_)
    out = np.full((len(targets), G_, 2, 4), np.nan)
    nb = np.full((len(targets), G_, 2), -1)
    for c0 in range(0, len(targets), chunk):
        rows = torch.as_tensor(targets[c0:c0 + chunk], dtype=torch.long)
        cos = (views.direction[rows] @ views.direction.T).clamp(-1.0, 1.0)  # (R, S)
        same = views.obj[rows][:, None] == views.obj[None]
        if rule.exclude_self:
            same &= rows[:, None] != torch.arange(S)[None]
        for v in range(2):
            ok = same & torch.as_tensor(np.isfinite(boxes[:, v]).all(-1))[None]
            j, found = _nearest_of_each_type(cos, ok, views, rule.neighbours)
            close = _passes_rule(views, rows, j, found, cos, rule)
            box, has, source = _move_boxes(boxes[:, v], views.pix[:, v], views.depth[:, v], rows.numpy(), j.numpy(),
                                           close.numpy())
            out[c0:c0 + len(rows), :, v][has] = box[has]
            nb[c0:c0 + len(rows), :, v][has] = source[has]
    if partners is not None:
        _borrow_from_partners(out, nb, np.asarray(partners))
    return SynthesizedBoxes(out, nb)
