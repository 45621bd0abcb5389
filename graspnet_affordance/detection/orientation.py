"""The hand orientations a match recommends (seed §7.4): the model's training orientations, turned by how the
match sits in the image.

A shape model is learned from views at one aspect, and its training samples' hand orientations are expressed
in the camera frame. A match of the model in a new image is placed by TPS-RPM, whose affine part may turn the
model in the image plane. The seed (§7.4) notes that then "the estimated hand orientation should be adjusted by
the rotation of the best matched shape model in the image plane". :func:`in_image_rotation` is that rotation
(the rotation nearest to the affine part's linear map), :func:`turn_about_view_axis` applies it to the
orientations about the camera's viewing axis, and :func:`match_hand_orientations` gives what a bank's matches
recommend (``DetectionConfig.hand_orientation``: ``mean`` the training orientations' mean, the seed's §7.4
choice; ``model`` the learned ones, each; ``match`` those turned by the in-image rotation).

Image coordinates are (u right, v down) and the camera frame (x right, y down, z forward), so an image rotation
by ``a`` from u toward v is the rotation by ``a`` about the camera's z axis. Pure torch, batched over leading
dimensions.
"""

from __future__ import annotations

import torch
from torch import Tensor

from graspnet_affordance.geometry import mean_orientation

__all__ = ["HAND_ORIENTATIONS", "in_image_rotation", "turn_about_view_axis", "match_hand_orientations"]

HAND_ORIENTATIONS = ("mean", "model", "match")


def in_image_rotation(affine: Tensor) -> Tensor:
    """The angle (radians, from u toward v) of the rotation nearest to the linear part of an affine map.

    Args:
        affine: (..., 3, 2) maps ``x -> affine[0] + x affine[1:]`` of row vectors x (TPS-RPM's affine part).
    Returns:
        (...,) angles in (-pi, pi]: for a linear part ``s R(a)`` (any scale s > 0) exactly ``a``; in general the
        rotation maximising ``tr(R^T L)`` (its nearest rotation in the Frobenius norm).
    """
    if affine.shape[-2:] != (3, 2):
        raise ValueError(f"affine: expected (..., 3, 2), got {tuple(affine.shape)}")
    L = affine[..., 1:, :]  # x' = x L: the column-vector map is L^T
    return torch.atan2(L[..., 0, 1] - L[..., 1, 0], L[..., 0, 0] + L[..., 1, 1])


def turn_about_view_axis(q: Tensor, angle: Tensor) -> Tensor:
    """Hand orientations turned by ``angle`` about the camera's viewing (z) axis: ``r(angle) q``.

    Args:
        q: (..., S, 4) unit quaternions (w, x, y, z) in the camera frame; angle: (...,) radians (broadcast).
    Returns:
        (..., S, 4) the turned orientations.
    """
    if q.shape[-1] != 4 or q.dim() < 2:
        raise ValueError(f"q: expected (..., S, 4), got {tuple(q.shape)}")
    half = angle.to(q.dtype).unsqueeze(-1) / 2  # (..., 1)
    c, s = torch.cos(half), torch.sin(half)
    w, x, y, z = q.unbind(-1)
    # (c, 0, 0, s) (x) (w, x, y, z)
    return torch.stack([c * w - s * z, c * x - s * y, c * y + s * x, c * z + s * w], -1)


def match_hand_orientations(hand_q: Tensor, affine: Tensor, mode: str, mask: Tensor | None = None) -> Tensor:
    """The hand orientations each of M matches recommends.

    Args:
        hand_q: (M, S, 4) the models' training hand orientations (camera frame); affine: (M, 3, 2) each match's
            affine part in image coordinates (:attr:`~graspnet_affordance.detection.match.BankMatch.affine`).
        mode: ``mean``: their sign-free mean in every slot (the one orientation the seed's §7.4 recommends, which
            its §8.3 compares with the ground truth); ``model``: as learned (Algorithm 11 then averages the error
            over them); ``match``: turned by the match's in-image rotation.
        mask: (M, S) the real samples (default all), for the mean.
    Returns:
        (M, S, 4), in ``hand_q``'s dtype and device.
    """
    if mode not in HAND_ORIENTATIONS:
        raise ValueError(f"hand orientation: one of {HAND_ORIENTATIONS}, got {mode!r}")
    if mode == "model":
        return hand_q
    if mode == "mean":
        return mean_orientation(hand_q, mask)[0].unsqueeze(-2).expand_as(hand_q)
    return turn_about_view_axis(hand_q, in_image_rotation(affine.to(hand_q)))
