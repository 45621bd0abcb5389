"""Grasp-type geometry from the poses alone, scored against the generator's ground truth (used only here)."""

import copy

import numpy as np
import pytest
import torch
from sklearn.metrics import adjusted_rand_score

from graspnet_affordance import geometry as G
from graspnet_affordance.synthetic.generator import SyntheticSpec, generate
from graspnet_affordance.vision.type_geometry import estimate_type_geometry, placements


@pytest.fixture(scope="module")
def data():
    # glasses (girdle types, two placements), drills (a type on its side), mugs (handle: unidirectional)
    return generate(SyntheticSpec(categories=["glass", "hand_drill", "mug"], objects_per_category=2,
                                  samples_per_type=60, views_per_type=0, seed=3))


def _truth(d):
    meta = d.meta["synthetic"]["objects"]
    info = [meta[o]["grasp_types"][lab] for o, lab in zip(d.object_id, d.grasp_label, strict=True)]
    return meta, info


def test_families_placements_and_axes_agree_with_the_generator(data):
    d = data
    labels = np.char.add(np.char.add(d.category.astype(str), "/"), d.grasp_label.astype(str))
    geo = estimate_type_geometry(d.obj_q, d.hand_q, d.object_id, labels)
    meta, info = _truth(d)
    np.testing.assert_array_equal(geo.girdle, [i["symmetric"] for i in info])
    place = np.array([i["placement"] for i in info])
    for o in np.unique(d.object_id):  # the same partition of each object's samples into placements
        m = d.object_id == o
        assert adjusted_rand_score(place[m], geo.placement[m]) == 1.0, o
    assert len(set(geo.placement[d.object_id == "hand_drill_1"])) == 2  # upright and on its side
    # a symmetric type's axis: the generator's (canonical frame) in the object (sensor) frame, up to sign;
    # 60 samples with 7 degrees of noise pin it to about a degree
    for i in np.flatnonzero(geo.girdle)[::37]:
        o = meta[d.object_id[i]]
        frame = torch.tensor(o["sensor_in_canonical"]["q"], dtype=torch.float64)
        a = G.quat_rotate(G.quat_conjugate(frame), torch.tensor(info[i]["axis"], dtype=torch.float64)).numpy()
        cos = abs(float(a @ geo.axis[i])) / np.linalg.norm(a)
        assert np.degrees(np.arccos(min(cos, 1.0))) < 4.0
    assert (geo.type_share == 1.0).all()


def test_the_estimate_reads_no_metadata_and_ignores_object_frames(data):
    # without the generator's block, and with every object's frame turned arbitrarily, the same answers
    d = copy.copy(data)
    d.meta = {}
    labels = np.char.add(np.char.add(d.category.astype(str), "/"), d.grasp_label.astype(str))
    ref = estimate_type_geometry(data.obj_q, data.hand_q, data.object_id, labels)
    g = torch.Generator().manual_seed(0)
    objs, obj = np.unique(d.object_id, return_inverse=True)
    turn = G.random_quaternion((len(objs),), generator=g, dtype=torch.float64)[obj]
    # object frame O' = O rotated by turn: x_O = R(turn) x_O'; hand in O' and object pose in the camera follow
    hand_q = G.quat_multiply(G.quat_conjugate(turn), torch.as_tensor(d.hand_q)).numpy()
    obj_q = G.quat_multiply(torch.as_tensor(d.obj_q), turn).numpy()
    geo = estimate_type_geometry(obj_q, hand_q, d.object_id, labels)
    np.testing.assert_array_equal(geo.girdle, ref.girdle)
    assert adjusted_rand_score(ref.placement, geo.placement) == 1.0
    back = G.quat_rotate(torch.as_tensor(turn), torch.as_tensor(geo.axis)).numpy()  # into the original frames
    sym = geo.girdle
    # the same eigenvectors of rotated scatter matrices: round-off (~1e-15) over eigenvalue gaps of ~1e-2
    np.testing.assert_allclose(np.abs((back[sym] * ref.axis[sym]).sum(-1)), 1.0, rtol=0, atol=1e-9)


def test_the_image_module_gives_the_same_on_a_data_set_without_the_generator_block(tmp_path):
    import shutil

    import yaml

    from graspnet_affordance.data.format import read_dataset, write_dataset
    from graspnet_affordance.detection.images import ImageDataModule
    from graspnet_affordance.synthetic.images import add_images

    d = generate(SyntheticSpec(categories=["glass", "mug"], objects_per_category=2, samples_per_type=40, seed=2))
    d = add_images(d, tmp_path / "with", views_per_type=3, progress=False, workers=1)
    write_dataset(d, tmp_path / "with")
    shutil.copytree(tmp_path / "with", tmp_path / "without")
    spec = yaml.safe_load((tmp_path / "without" / "dataset.yaml").read_text())
    spec.pop("synthetic")
    (tmp_path / "without" / "dataset.yaml").write_text(yaml.safe_dump(spec))
    a, b = (ImageDataModule(read_dataset(tmp_path / k)) for k in ("with", "without"))
    a.setup()
    b.setup()
    assert "synthetic" not in b.data.meta
    for x, y in zip(a.geometry, b.geometry, strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.aspect_cluster, b.aspect_cluster)
    np.testing.assert_array_equal(a.gt_boxes, b.gt_boxes)
    for k in range(len(a.test_rows)):
        for x, y in zip(a.ground_truth(k), b.ground_truth(k), strict=True):
            np.testing.assert_array_equal(x, y)


def test_placements_join_close_up_directions_of_one_object_only():
    up = torch.tensor([[0, 0, 1.0], [0.1, 0, 1.0], [0, 0, -1.0], [1.0, 0, 0], [0, 0, 1.0]])
    obj = torch.tensor([0, 0, 0, 0, 1])
    count = torch.tensor([50, 40, 30, 20, 10])
    first = placements(up, obj, count).tolist()
    assert first[0] == first[1] == 0 and len({first[0], first[2], first[3], first[4]}) == 4
