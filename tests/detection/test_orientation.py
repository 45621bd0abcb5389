"""The hand orientations a match recommends: the in-image rotation of its affine part, applied about the camera's
viewing axis; checked against scipy's polar decomposition and rotation matrices, and on a drawn model matched in
a rotated view whose hand orientation is known."""

import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from scipy.linalg import polar
from scipy.spatial.transform import Rotation

from graspnet_affordance import geometry as G
from graspnet_affordance.detection.match import match_bank
from graspnet_affordance.detection.orientation import (
    in_image_rotation,
    match_hand_orientations,
    turn_about_view_axis,
)
from graspnet_affordance.evaluation.assessment import hand_orientation_error
from graspnet_affordance.vision.pas import extract_pas

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from drawn_shapes import SHAPE, drawn_bank, drawn_model  # noqa: E402


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_in_image_rotation_is_the_angle_of_the_polar_factor(dtype):
    rng = np.random.default_rng(0)
    L = rng.normal(size=(64, 2, 2))
    L[np.linalg.det(L) < 0, :, 0] *= -1  # proper maps: the polar factor is a rotation
    affine = np.concatenate([rng.normal(size=(64, 1, 2)) * 50, L], 1)
    got = in_image_rotation(torch.as_tensor(affine, dtype=dtype)).double().numpy()
    for a, lin in zip(got, L, strict=True):
        U, _ = polar(lin.T)  # the column-vector map x -> L^T x
        assert a == pytest.approx(np.arctan2(U[1, 0], U[0, 0]), abs=1e-5)
    # a scaled rotation gives its angle exactly, and the identity 0
    t = torch.tensor([0.3, -2.0, 3.0], dtype=torch.float64)
    R = torch.stack([torch.stack([t.cos(), t.sin()], -1), torch.stack([-t.sin(), t.cos()], -1)], -2)  # rows: x R
    aff = torch.cat([torch.zeros(3, 1, 2, dtype=torch.float64), 1.7 * R], 1)
    torch.testing.assert_close(in_image_rotation(aff), t)
    with pytest.raises(ValueError, match="affine"):
        in_image_rotation(torch.zeros(3, 2, 2))


def test_turn_about_view_axis_is_a_rotation_about_the_camera_z_axis():
    q = G.random_quaternion((5, 3), generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    a = torch.tensor([0.1, -0.5, 1.0, 2.5, -3.0], dtype=torch.float64)
    got = turn_about_view_axis(q, a)
    for i in range(5):
        for s in range(3):
            ref = Rotation.from_rotvec([0, 0, float(a[i])]) * Rotation.from_quat(q[i, s].numpy(), scalar_first=True)
            np.testing.assert_allclose(Rotation.from_quat(got[i, s].numpy(), scalar_first=True).as_matrix(),
                                       ref.as_matrix(), atol=1e-12)
    # image x (u) goes to the image direction at angle a from u toward v (y down): the camera's x axis likewise
    x = G.quat_rotate(turn_about_view_axis(torch.tensor([[[1.0, 0, 0, 0]]], dtype=torch.float64),
                                           torch.tensor([0.4], dtype=torch.float64))[0, 0],
                      torch.tensor([1.0, 0, 0], dtype=torch.float64))
    torch.testing.assert_close(x, torch.tensor([np.cos(0.4), np.sin(0.4), 0.0], dtype=torch.float64))


def _rotated_view(deg: float) -> np.ndarray:
    a = np.radians(deg)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])  # in (u, v), v down: from u toward v
    img = np.full((240, 320), 40, np.uint8)
    cv2.polylines(img, [(np.array([160.0, 120.0]) + SHAPE @ R.T * 120).round().astype(np.int32)], True, 220, 2)
    cv2.line(img, (10, 10), (60, 40), 180, 2)
    return img


def test_a_model_matched_in_a_rotated_view_turns_its_hands_with_the_view():
    # A model learned from views whose hands are known (three orientations about q0); a new view shows the shape
    # turned by 20 degrees in the image, so its hand is q0 turned by 20 degrees about the viewing axis. The match
    # (seeded at the shape: PAS are not rotation invariant, seed Appendix A) recovers the turn, and the hands it
    # recommends are within a few degrees of the truth; the model's own hands are about 20 degrees off.
    frags, book, model = drawn_model()
    q0 = G.axis_angle_to_quat(torch.tensor([0.4, -0.9, 0.3], dtype=torch.float64))
    spread = G.axis_angle_to_quat(torch.tensor([[0.0, 0, 0], [0.05, 0, 0], [0, 0.05, 0]], dtype=torch.float64))
    hands = G.quat_multiply(q0.expand(3, 4), spread)  # (3, 4) the training samples' hands
    bank = drawn_bank([model], book)
    seeds = (torch.tensor([[[160.0, 120.0]]]), torch.tensor([[float(model.box_diagonal)]]))
    for deg in (-20.0, 20.0):
        m = match_bank(bank, extract_pas(_rotated_view(deg)), seeds=seeds)
        assert torch.isfinite(m.score).all()
        assert np.degrees(float(in_image_rotation(m.affine)[0])) == pytest.approx(deg, abs=6.0)
        truth = turn_about_view_axis(q0[None, None], torch.tensor([np.radians(deg)], dtype=torch.float64))[0]
        turned = match_hand_orientations(hands[None], m.affine, "match")
        kept = match_hand_orientations(hands[None], m.affine, "model")
        torch.testing.assert_close(kept, hands[None])
        err_turned = np.degrees(float(hand_orientation_error(turned, truth)))
        err_kept = np.degrees(float(hand_orientation_error(kept, truth)))
        assert err_turned < 8.0 and err_kept > 17.0, (deg, err_turned, err_kept)
    with pytest.raises(ValueError, match="hand orientation"):
        match_hand_orientations(hands[None], m.affine, "nearest")


def test_the_mean_mode_recommends_the_sign_free_mean_of_the_real_samples():
    # scipy's chordal mean of the real samples (the padded one, far off, is left out), whatever their signs
    g = torch.Generator().manual_seed(3)
    q = G.random_quaternion((2, 4), generator=g, dtype=torch.float64)
    q = G.quat_multiply(q[:, :1], G.axis_angle_to_quat(0.2 * torch.randn(2, 4, 3, generator=g, dtype=torch.float64)))
    q = q * torch.tensor([1.0, -1.0, 1.0, -1.0], dtype=torch.float64)[None, :, None]  # signs: the same rotations
    mask = torch.tensor([[True, True, True, False], [True, True, True, True]])
    got = match_hand_orientations(q, torch.zeros(2, 3, 2, dtype=torch.float64), "mean", mask)
    assert got.shape == q.shape
    for i in range(2):
        ref = Rotation.from_quat(q[i][mask[i]].numpy(), scalar_first=True).mean().as_matrix()
        for s in range(4):
            np.testing.assert_allclose(Rotation.from_quat(got[i, s].numpy(), scalar_first=True).as_matrix(), ref,
                                       atol=1e-9)
