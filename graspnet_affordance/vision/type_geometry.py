"""What the visual stages need to know of each grasp type, estimated from a data set's own columns.

Aspect clustering (§7.1), box synthesis (§4.3) and the assessment (App. B) need, per sample:

* whether its grasp type is rotationally symmetric (girdle) or unidirectional (Dimroth-Watson), and a
  symmetric type's axis in the object frame: from the hand orientations of the type, per object
  (objects' frames differ), by :func:`~graspnet_affordance.mixtures.families.orientation_families`; a
  type's family is the majority of its objects' (weighted by samples);
* how the object was placed (upright, upside down, on its side): placement is a property of a type's
  demonstrations, seen in the camera's up direction in the object frame, whose mean over a type's
  samples is the object's up axis in that placement; the types of an object whose mean up directions
  lie within 45 degrees share a placement (box synthesis takes neighbours of the same placement only;
  which placement is "upright" the poses cannot say, and need not);
* the aspect frame: the camera's position and X direction in the object frame, straight from the
  object-pose columns (a symmetric type's latitude is taken about its estimated axis).

A symmetric type's axis is signed to point up in the images of its samples on average, so that its
latitudes are consistent across objects.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from graspnet_affordance import geometry as G
from graspnet_affordance.mixtures.families import GIRDLE, UNIFORM, girdle_axis, orientation_families

__all__ = ["TypeGeometry", "estimate_type_geometry", "placements"]

_CAMERA_UP = (0.0, -1.0, 0.0)  # image y points down


class TypeGeometry(NamedTuple):
    """Per sample (S,): ``girdle`` bool its type is rotationally symmetric; ``axis`` (S, 3) that type's symmetry
    axis on its object (object frame; for unidirectional types the object's up axis in that placement);
    ``placement`` int, equal for samples of one object placed the same way (unique across objects).
    Per type (T,): ``type_girdle`` bool, and ``type_share`` the share of the type's samples whose object's
    fit agrees with the type's family (a measure of how clear the choice was)."""

    girdle: np.ndarray
    axis: np.ndarray
    placement: np.ndarray
    type_girdle: np.ndarray
    type_share: np.ndarray


def _camera_up_in_object(obj_q: Tensor) -> Tensor:
    up = torch.tensor(_CAMERA_UP, dtype=obj_q.dtype).expand(*obj_q.shape[:-1], 3)
    return G.quat_rotate(G.quat_conjugate(obj_q), up)


def placements(up: Tensor, obj: Tensor, count: Tensor, same_deg: float = 45.0) -> Tensor:
    """(P,) placement of P (object, type) pairs from their mean up directions ``up`` (P, 3) (object frame), object
    ``obj`` (P,) and sample ``count`` (P,): within an object, a pair takes the placement of the first pair (by
    decreasing count) whose up direction is within ``same_deg`` of its own. Returns indices of those pairs."""
    P = len(up)
    order = torch.argsort(-count.to(torch.float64) + torch.arange(P) * 1e-9)  # stable by count, descending
    rank = torch.empty(P, dtype=torch.long)
    rank[order] = torch.arange(P)
    u = up / up.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    close = (u @ u.T > torch.cos(torch.tensor(same_deg * torch.pi / 180))) & (obj[:, None] == obj[None])
    earlier = close & (rank[None] <= rank[:, None])  # (P, P): j ranks before i (or is i)
    first = torch.where(earlier, rank[None].expand(P, P), P).argmin(1)  # the earliest such pair
    for _ in range(2):  # a chain of close pairs takes its head's placement
        first = first[first]
    return first


def estimate_type_geometry(obj_q: np.ndarray, hand_q: np.ndarray, object_id: np.ndarray,
                           type_label: np.ndarray) -> TypeGeometry:
    """Symmetry, axes and placement of every sample from the object and hand orientations alone.

    Args:
        obj_q: (S, 4) object orientations in the (left) camera frame; hand_q: (S, 4) hand orientations in the
            object frame; object_id: (S,) object of each sample; type_label: (S,) its grasp type (e.g.
            ``category/grasp_label``, or a learned type).
    """
    oq, hq = torch.as_tensor(np.asarray(obj_q, float)), torch.as_tensor(np.asarray(hand_q, float))
    _, obj = np.unique(np.asarray(object_id).astype(str), return_inverse=True)
    types, typ = np.unique(np.asarray(type_label).astype(str), return_inverse=True)
    pairs, pair = np.unique(obj * len(types) + typ, return_inverse=True)
    pair_t = torch.as_tensor(pair)
    fit = orientation_families(hq, pair_t, len(pairs))
    pair_type = pairs % len(types)
    votes = np.zeros((len(types), 3))
    np.add.at(votes, (pair_type, fit.family.numpy()), fit.count.numpy())
    type_girdle = votes[:, GIRDLE] > votes[:, [UNIFORM, 1]].sum(1)  # girdle needs a majority of the samples
    share = np.where(type_girdle, votes[:, GIRDLE], votes.sum(1) - votes[:, GIRDLE]) / votes.sum(1).clip(1)
    u = _camera_up_in_object(oq)  # (S, 3)
    up = torch.zeros(len(pairs), 3, dtype=u.dtype).index_add_(0, pair_t, u)  # (P, 3) mean up, unnormalised
    up = up / up.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    # a symmetric type's axis per (object, type), pointing up in its images on average
    a = girdle_axis(fit.axes)  # (P, 3)
    a = a * torch.where((a * up).sum(-1) < 0, -1.0, 1.0).to(a.dtype)[:, None]
    girdle = type_girdle[typ]
    axis = torch.where(torch.as_tensor(girdle)[:, None], a[pair_t], up[pair_t]).numpy()
    place = placements(up, torch.as_tensor(pairs // len(types)), fit.count)
    return TypeGeometry(girdle, axis, place.numpy()[pair], type_girdle, share)
