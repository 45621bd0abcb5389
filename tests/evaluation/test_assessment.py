"""Appendix B assessment: IoU, HOE with the girdle projection, the verdict table (Algorithms 9-11)."""

import math

import numpy as np
import pytest
import torch

from graspnet_affordance import geometry as G
from graspnet_affordance.evaluation.assessment import (
    CORRECT,
    INVALID,
    NOT_FOUND,
    WRONG,
    GroundTruth,
    assess_matches,
    box_iou,
    girdle_axes,
    hand_orientation_error,
    project_to_girdle,
)


def axis_angle(axis, angle, dtype=torch.float64):
    a = torch.as_tensor(axis, dtype=dtype)
    a = a / a.norm()
    angle = torch.as_tensor(angle, dtype=dtype)
    return torch.cat([torch.cos(angle / 2)[..., None], torch.sin(angle / 2)[..., None] * a], -1)


def test_iou_of_hand_made_boxes():
    a = np.array([[0, 0, 2, 2], [0, 0, 2, 2], [0, 0, 1, 1], [0, 0, 4, 2]], float)
    b = np.array([[1, 1, 3, 3], [0, 0, 2, 2], [2, 2, 3, 3], [1, 0, 3, 2]], float)
    # overlap 1 / union 7; identical; disjoint; 4 / (8 + 4 - 4)
    np.testing.assert_allclose(box_iou(a, b), [1 / 7, 1.0, 0.0, 0.5])


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_hoe_of_known_rotations_is_their_mean_angle(dtype):
    q0 = G.random_quaternion(1, generator=torch.Generator().manual_seed(0)).to(dtype)[0]
    angles = torch.tensor([0.1, 0.4, 0.7], dtype=dtype)
    q_est = G.quat_multiply(axis_angle([1.0, 2.0, -1.0], angles, dtype), q0.expand(3, 4))
    hoe = hand_orientation_error(q_est, q0)
    assert hoe.dtype == dtype
    assert float(hoe) == pytest.approx(float(angles.mean()), abs=1e-5)
    # sign of a quaternion does not matter
    assert float(hand_orientation_error(-q_est, q0)) == pytest.approx(float(angles.mean()), abs=1e-5)
    # masked samples are ignored
    mask = torch.tensor([True, False, True])
    assert float(hand_orientation_error(q_est, q0, mask=mask)) == pytest.approx(0.4, abs=1e-5)


def test_girdle_projection_is_the_nearest_member_by_brute_force():
    g = torch.Generator().manual_seed(1)
    q_gt = G.random_quaternion(5, generator=g)
    axis = torch.randn(5, 3, generator=g, dtype=torch.float64)
    axes = girdle_axes(q_gt, axis)
    # axes are orthonormal quaternions
    gram = axes @ axes.transpose(-1, -2)
    torch.testing.assert_close(gram, torch.eye(2, dtype=torch.float64).expand(5, 2, 2))
    q = G.random_quaternion(5, generator=g)
    proj = project_to_girdle(q, axes)
    # brute force: every member of the girdle, rotations by phi about the axis applied to q_gt
    phi = torch.linspace(0, 4 * math.pi, 4001, dtype=torch.float64)
    unit = axis / axis.norm(dim=-1, keepdim=True)
    turn = torch.cat([torch.cos(phi / 2)[None, :, None].expand(5, -1, 1),
                      torch.sin(phi / 2)[None, :, None] * unit[:, None, :]], -1)  # (5, F, 4)
    members = G.quat_multiply(turn, q_gt[:, None, :].expand(5, len(phi), 4))
    brute = G.quat_angle(q[:, None, :], members).min(-1).values
    torch.testing.assert_close(G.quat_angle(q, proj), brute, atol=2e-3, rtol=0)


def test_girdle_hoe_ignores_rotation_about_the_axis_but_not_tilt():
    q0 = G.random_quaternion(1, generator=torch.Generator().manual_seed(2))[0]
    z = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    axes = girdle_axes(q0, z)
    turned = G.quat_multiply(axis_angle(z, torch.tensor([0.3, 2.0, -2.5])), q0.expand(3, 4))
    hoe = hand_orientation_error(turned, q0, girdle=torch.tensor(True), axes=axes)
    assert float(hoe) < 1e-6
    # a tilt psi about a perpendicular axis after the turn is the distance to the girdle
    tilted = G.quat_multiply(axis_angle([1.0, 0.0, 0.0], torch.tensor(0.4)).expand(3, 4), turned)
    assert float(hand_orientation_error(tilted, q0, girdle=torch.tensor(True), axes=axes)) == pytest.approx(0.4,
                                                                                                        abs=1e-6)
    # the same samples against a unidirectional ground truth count the turn
    plain = hand_orientation_error(turned, q0)
    assert float(plain) == pytest.approx((0.3 + 2.0 + 2.5) / 3, abs=1e-6)


def test_verdict_table():
    q0 = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)
    near = axis_angle([0, 0, 1.0], torch.tensor(math.radians(10)))
    far = axis_angle([0, 0, 1.0], torch.tensor(math.radians(50)))
    nan = [np.nan] * 4
    box = [0, 0, 10, 10]
    half = [5, 0, 15, 10]  # IoU 1/3 with box
    off = [20, 20, 30, 30]  # IoU 0
    cases = [
        # score, threshold, match box, model orientation, gt boxes (2 types), gt q, orientation_free, expected
        (1.0, 0.5, box, near, [box, nan], [q0, q0], [False, False], CORRECT),
        (1.0, 0.5, half, near, [nan, box], [q0, q0], [False, False], CORRECT),  # IoU 1/3 > 0.2, second type
        (1.0, 0.5, box, far, [box, nan], [q0, q0], [False, False], WRONG),  # HOE 50 deg
        (1.0, 0.5, off, near, [box, nan], [q0, q0], [False, False], WRONG),  # no overlap
        (1.0, 0.5, box, far, [box, nan], [q0, q0], [True, False], CORRECT),  # ball: IoU only
        (1.0, 0.5, box, far, [box, box], [q0, far], [False, False], CORRECT),  # shared region, other type agrees
        (1.0, 0.5, box, near, [nan, nan], [q0, q0], [False, False], INVALID),
        (0.4, 0.5, box, near, [box, nan], [q0, q0], [False, False], NOT_FOUND),
        (0.5, 0.5, box, near, [box, nan], [q0, q0], [False, False], NOT_FOUND),  # score must exceed t*
    ]
    score = [c[0] for c in cases]
    thr = [c[1] for c in cases]
    mbox = np.array([c[2] for c in cases], float)
    q_est = torch.stack([c[3] for c in cases])[:, None, :]
    gt_box = np.array([c[4] for c in cases], float)
    gt_q = torch.stack([torch.stack(list(c[5])) for c in cases]).numpy()
    free = np.array([c[6] for c in cases])
    got = assess_matches(score, thr, mbox, q_est.numpy(), GroundTruth(gt_box, gt_q, orientation_free=free))
    np.testing.assert_array_equal(got, [c[7] for c in cases])
    # the thresholds are parameters: a stricter IoU turns the half-overlap case wrong
    got = assess_matches(score, thr, mbox, q_est.numpy(), GroundTruth(gt_box, gt_q, orientation_free=free),
                         iou_threshold=0.5)
    assert got[1] == WRONG
    got = assess_matches(score, thr, mbox, q_est.numpy(), GroundTruth(gt_box, gt_q, orientation_free=free),
                         hoe_threshold_deg=60.0)
    assert got[2] == CORRECT


def test_bad_shapes_raise():
    with pytest.raises(ValueError):
        assess_matches([1.0], 0.0, np.zeros((1, 3)), np.zeros((1, 1, 4)),
                       GroundTruth(np.zeros((1, 1, 4)), np.zeros((1, 1, 4))))
    with pytest.raises(ValueError):
        hand_orientation_error(torch.zeros(4), torch.zeros(4))
