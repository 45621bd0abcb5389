"""Ground-truth part boxes (synthetic.parts): silhouettes of convex solids, self-occlusion, the frames."""

import numpy as np
import pytest
import torch

from graspnet_affordance import geometry as G
from graspnet_affordance.synthetic import render as R
from graspnet_affordance.synthetic.generator import SyntheticSpec, generate
from graspnet_affordance.synthetic.objects import make_object
from graspnet_affordance.synthetic.parts import object_in_camera, object_mesh_of, region_boxes, region_pixels

SIZE = (320, 240)
F = 0.5 * SIZE[0] / np.tan(np.radians(30.0))
P = np.array([[F, 0, SIZE[0] / 2, 0], [0, F, SIZE[1] / 2, 0], [0, 0, 1.0, 0]])


def _box_of(mask):
    ys, xs = np.nonzero(mask)
    return np.array([xs.min(), ys.min(), xs.max() + 1.0, ys.max() + 1.0])


def test_a_convex_solid_covers_the_hull_of_its_projected_corners():
    # A box off the optical axis shows two sides; its silhouette is the convex hull of its 8 projected corners,
    # so the visible pixels' box is the corners' box up to the pixel grid (centres sampled at +0.5).
    parts = [{"kind": "box", "centre": [0.0, 0.0, 0.0], "size": [0.1, 0.06, 0.08], "name": "body"}]
    mesh = R.object_mesh(parts)
    rot = G.quat_to_matrix(G.axis_angle_to_quat(torch.tensor([0.2, 0.5, 0.1], dtype=torch.float64))).numpy()
    t = np.array([0.07, -0.04, 0.7])
    masks = region_pixels(mesh, parts, rot, t, P, SIZE)
    corners = np.array([[x, y, z] for x in (-0.05, 0.05) for y in (-0.03, 0.03) for z in (-0.04, 0.04)])
    h = (corners @ rot.T + t) @ P[:, :3].T
    xy = h[:, :2] / h[:, 2:]
    expect = np.concatenate([xy.min(0), xy.max(0)])
    np.testing.assert_allclose(_box_of(masks["whole"]), expect, atol=1.0)
    assert (masks["body"] == masks["whole"]).all()


def _mug_pose(handle_to):
    """The photo mug upright before the camera (canonical z up = camera -y), its handle (+x) towards camera
    +x (the side) or +z (away, behind the body)."""
    cols = {"side": ([1, 0, 0], [0, 0, 1], [0, -1, 0]), "away": ([0, 0, 1], [-1, 0, 0], [0, -1, 0])}[handle_to]
    return np.array(cols, float).T, np.array([0.0, 0.04, 0.6])


def test_the_handle_is_boxed_where_seen_and_hidden_behind_the_body():
    obj = make_object("mug", np.random.default_rng(3), world="photo")
    mesh = R.object_mesh(obj.parts, 48)
    seen = region_pixels(mesh, obj.parts, *_mug_pose("side"), P, SIZE)
    hidden = region_pixels(mesh, obj.parts, *_mug_pose("away"), P, SIZE)
    assert seen["handle"].sum() > 150
    assert hidden["handle"].sum() < 0.1 * seen["handle"].sum()
    # seen from the side the handle sticks out right of the body; the whole box holds the parts' boxes
    whole, handle, body = (_box_of(seen[k]) for k in ("whole", "handle", "body"))
    assert handle[2] == whole[2] and handle[0] > body[0] + 0.5 * (body[2] - body[0])
    # seen from the rim's height, the top region is the rim band: as wide as the body, a thin band at its top
    top = _box_of(seen["top"])
    assert top[1] == pytest.approx(whole[1], abs=1.0)
    assert top[3] - top[1] < 0.3 * (whole[3] - whole[1])
    assert top[2] - top[0] == pytest.approx(body[2] - body[0], abs=2.0)


def test_object_frames_agree_with_the_recorded_hand_poses():
    # The wrist in the camera two ways: the row's sensor pose times the hand pose in the sensor frame, and the
    # canonical frame (object_in_camera) times the wrist in the canonical frame (sensor_in_canonical x hand).
    d = generate(SyntheticSpec(categories=["mug"], objects_per_category=2, samples_per_type=4, views_per_type=0))
    rows = np.arange(len(d))
    cam = G.se3_compose(torch.as_tensor(d.obj_p), torch.as_tensor(d.obj_q), torch.as_tensor(d.hand_p),
                        torch.as_tensor(d.hand_q))[0].numpy()
    objects = d.meta["synthetic"]["objects"]
    sp = torch.tensor([objects[o]["sensor_in_canonical"]["p"] for o in d.object_id], dtype=torch.float64)
    sq = torch.tensor([objects[o]["sensor_in_canonical"]["q"] for o in d.object_id], dtype=torch.float64)
    canon = G.se3_compose(sp, sq, torch.as_tensor(d.hand_p), torch.as_tensor(d.hand_q))[0].numpy()
    rot, t = object_in_camera(d, rows)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", rot, canon) + t, cam, atol=1e-12)


def test_region_boxes_of_a_data_set_row_and_an_unknown_part():
    d = generate(SyntheticSpec(categories=["mug"], objects_per_category=1, samples_per_type=2, views_per_type=0,
                               world="photo"))
    assert len(object_mesh_of(d, "mug_1").faces) > len(R.object_mesh(d.meta["synthetic"]["objects"]["mug_1"]
                                                                       ["parts"]).faces)  # the photo tessellation
    boxes, counts = region_boxes(d, 0)
    assert boxes.shape == (3, 2, 4) and counts.shape == (3, 2)
    ok = counts > 0
    assert ok[0].all()  # the whole mug is in both images
    assert (boxes[0, :, 2] > boxes[0, :, 0]).all()
    with pytest.raises(ValueError, match="no part 'spout'"):
        region_boxes(d, 0, regions=("whole", "spout"))
