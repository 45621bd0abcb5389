"""§4.3 box synthesis: IoU by pixel counting, the alpha/beta rule, upside-down exclusion, planted geometry."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from graspnet_affordance.data.format import read_dataset, write_dataset
from graspnet_affordance.detection.images import ImageDataModule
from graspnet_affordance.synthetic.generator import SyntheticSpec, generate, stereo_rig
from graspnet_affordance.synthetic.images import add_images
from graspnet_affordance.vision.boxes import (
    BoxSamples,
    BoxSynthesis,
    _borrow_from_partners,
    _move_boxes,
    _nearest_of_each_type,
    _project_origins,
    _sample_views,
    box_from_mask,
    box_iou,
    in_plane_rotation,
    shared_partners,
    synthesize_boxes,
)

CAM = stereo_rig(320, 240)
P = np.stack([CAM.P_left, CAM.P_right])


def _wxyz(rot):
    x, y, z, w = rot.as_quat().T
    return np.stack([w, x, y, z], -1)


@pytest.mark.parametrize("seed", range(4))
def test_iou_matches_pixel_counting(seed):
    rng = np.random.default_rng(seed)
    a, b = np.sort(rng.integers(0, 30, (2, 2, 2)), axis=1)
    A, B = np.zeros((30, 30), bool), np.zeros((30, 30), bool)
    A[a[1, 0]:a[1, 1], a[0, 0]:a[0, 1]] = True
    B[b[1, 0]:b[1, 1], b[0, 0]:b[0, 1]] = True
    union = (A | B).sum()
    ref = (A & B).sum() / union if union else 0.0
    ba = np.array([a[0, 0], a[1, 0], a[0, 1], a[1, 1]])
    bb = np.array([b[0, 0], b[1, 0], b[0, 1], b[1, 1]])
    assert np.isclose(box_iou(ba, bb), ref)
    if A.any():
        assert np.array_equal(box_from_mask(A), ba)


def _synthesize(kw, targets=None, n_types=None, partners=None, **rule):
    """synthesize_boxes on a dict of the sample arrays and P (as _two_views gives them)."""
    samples = BoxSamples(kw["boxes"], kw["object_id"], kw["type_index"], kw["obj_p"], kw["obj_q"], kw["upside_down"])
    return synthesize_boxes(samples, kw["P"], targets, n_types, partners, BoxSynthesis(**rule))


def _two_views(view_deg=0.0, roll_deg=0.0, upside=(False, False), shift=(0.0, 0.0, 0.0)):
    """Sample 0 (type 0) is the target; sample 1 (type 1) its neighbour, seen `view_deg` away
    (a turn about the object's vertical) and rolled `roll_deg` about the optical axis."""
    base = Rotation.from_euler("x", -100, degrees=True)
    r0 = base
    r1 = Rotation.from_euler("z", roll_deg, degrees=True) * base * Rotation.from_euler("z", view_deg, degrees=True)
    q = np.stack([_wxyz(r0), _wxyz(r1)])
    p = np.array([[0.0, 0.0, 0.8], np.add([0.0, 0.0, 0.8], shift)])
    boxes = np.full((2, 2, 4), np.nan)
    boxes[1] = [150, 100, 170, 130]
    return dict(boxes=boxes, object_id=np.array(["a", "a"]), type_index=np.array([0, 1]), obj_p=p, obj_q=q, P=P,
                upside_down=np.array(upside))


@pytest.mark.parametrize("view,roll,ok", [(9.0, 0.0, True), (11.0, 0.0, False), (0.0, 24.0, True),
                                          (0.0, 26.0, False), (5.0, -20.0, True)])
def test_alpha_beta_rule(view, roll, ok):
    out = _synthesize(_two_views(view, roll), np.array([0]))
    assert np.isfinite(out.boxes[0, 1]).all() == ok
    assert (out.neighbour[0, 1] == 1).all() == ok


def test_in_plane_rotation_is_the_roll_about_the_optical_axis():
    base = Rotation.random(random_state=0)
    for roll in (0.0, 10.0, 90.0, 170.0):
        qa = _wxyz(base)
        qb = _wxyz(Rotation.from_euler("z", roll, degrees=True) * base)
        got = in_plane_rotation(torch.tensor(qa), torch.tensor(qb))
        assert np.isclose(np.degrees(float(got)), roll, atol=1e-6)


def test_upside_down_samples_are_never_neighbours_of_upright_ones():
    out = _synthesize(_two_views(upside=(False, True)), np.array([0]))
    assert np.isnan(out.boxes[0, 1]).all()
    out = _synthesize(_two_views(upside=(True, True)), np.array([0]))
    assert np.isfinite(out.boxes[0, 1]).all()


def test_translation_and_depth_scaling_match_projection():
    # A fronto-parallel patch at the sensor's depth: 2B = p2 + (Z1/Z2)(1B - p1) is exact for it.
    kw = _two_views(shift=(0.05, -0.03, 0.2))
    corners = np.array([[-0.02, -0.03, 0.0], [0.03, 0.02, 0.0]])
    proj = lambda p: (corners + p) @ CAM.P_left[:, :3].T  # noqa: E731
    h1 = proj(kw["obj_p"][1])
    kw["boxes"][1, 0] = np.concatenate(h1[:, :2] / h1[:, 2:]).reshape(2, 2).ravel()
    kw["boxes"][0, 0] = kw["boxes"][1, 0]
    h0 = proj(kw["obj_p"][0])
    ref = np.concatenate(h0[:, :2] / h0[:, 2:]).reshape(2, 2).ravel()
    out = _synthesize(kw, np.array([0]), exclude_self=True)
    assert np.allclose(out.boxes[0, 1, 0], ref)


def test_several_neighbours_give_the_median_of_their_boxes():
    # Target 0 (type 0); four type-1 samples at the target's position: views 1, 2, 3 degrees away and one 4
    # degrees away and rolled 40 degrees (fails beta). neighbours=1: the nearest's box; 4: the median of the
    # three that pass.
    base = Rotation.from_euler("x", -100, degrees=True)
    rots = [base] + [base * Rotation.from_euler("z", v, degrees=True) for v in (1.0, 2.0, 3.0)]
    rots.append(Rotation.from_euler("z", 40, degrees=True) * base * Rotation.from_euler("z", 4.0, degrees=True))
    kw = dict(object_id=np.array(["a"] * 5), type_index=np.array([0, 1, 1, 1, 1]),
              obj_p=np.tile([0.0, 0.0, 0.8], (5, 1)), obj_q=np.stack([_wxyz(r) for r in rots]), P=P,
              upside_down=np.zeros(5, bool))
    boxes = np.full((5, 2, 4), np.nan)
    boxes[1:, :] = np.array([[150, 100, 170, 130], [154, 96, 170, 128], [140, 104, 176, 134],
                             [0, 0, 300, 200]], float)[:, None]
    kw["boxes"] = boxes
    one = _synthesize(kw, np.array([0]))
    many = _synthesize(kw, np.array([0]), neighbours=4)
    # same sensor pose: the boxes move by nothing (views differ by a turn about the sensor origin)
    assert np.allclose(one.boxes[0, 1], [150, 100, 170, 130])
    assert np.allclose(many.boxes[0, 1], [150, 100, 170, 130])  # the median of the three: 150, 100, 170, 130
    boxes[1, :] = [146, 92, 160, 120]
    many = _synthesize(kw, np.array([0]), neighbours=4)
    assert np.allclose(many.boxes[0, 1], [146, 96, 170, 128])
    assert (many.neighbour[0, 1] == 1).all()  # the nearest that passed
    with pytest.raises(ValueError, match="neighbours"):
        BoxSynthesis(neighbours=0)


def test_shared_regions_lend_missing_boxes():
    vocab = ["spatula/handle_overhand", "spatula/handle_underhand", "mug/top", "hammer/top_overhand",
             "hand_drill/barrel_overhand", "hand_drill/barrel_underhand", "hammer/top_underhand"]
    partners = shared_partners(None, None, vocab)
    assert list(partners) == [1, 0, -1, 6, -1, -1, 3]  # the drill's barrel pair is not in the seed's list
    kw = _two_views(view_deg=30.0)  # too far: no box of its own
    kw["type_index"] = np.array([0, 1])
    kw["boxes"][0] = [10, 10, 20, 20]
    out = _synthesize(kw, np.array([0]), n_types=2, partners=partners[:2])
    assert np.allclose(out.boxes[0, 1], [10, 10, 20, 20])  # borrowed from its own handle_overhand box


def test_rendered_synthesis_agrees_with_extraction(tmp_path):
    # Two demonstrations per protocol view, so every image has a same-type neighbour at its aspect.
    data = generate(SyntheticSpec(categories=["mug"], objects_per_category=1, samples_per_type=240, seed=1))
    data = add_images(data, tmp_path, views_per_type=3, progress=False, workers=1)
    write_dataset(data, tmp_path)
    dm = ImageDataModule(read_dataset(tmp_path))
    dm.setup()
    d = dm.data
    _, gidx = np.unique(np.char.add(np.char.add(d.category, "/"), d.grasp_label), return_inverse=True)
    rows = np.flatnonzero(np.isfinite(dm.region_boxes[:, 0]).all(-1))
    upside = np.zeros(len(d), bool)
    syn = synthesize_boxes(BoxSamples(dm.region_boxes, d.object_id, gidx, d.obj_p, d.obj_q, upside), P, targets=rows,
                           n_types=len(dm.vocabulary), config=BoxSynthesis(exclude_self=True))
    own = syn.boxes[np.arange(len(rows)), gidx[rows]]  # (R, 2, 4)
    iou = box_iou(own, dm.region_boxes[rows])
    both = np.isfinite(iou)
    assert both.sum() >= 8
    # Two demonstrations differ by the generator's pose noise (8 mm, 7 deg, 10 deg about the axis),
    # which moves regions of 10-20 pixels by several pixels: agreement is partial, not exact.
    assert np.median(iou[both]) >= 0.2
    centre = lambda b: 0.5 * (b[..., :2] + b[..., 2:])  # noqa: E731
    size = np.linalg.norm(dm.region_boxes[rows][..., 2:] - dm.region_boxes[rows][..., :2], axis=-1)
    assert np.median((np.linalg.norm(centre(own) - centre(dm.region_boxes[rows]), axis=-1) / size)[both]) < 1.0
    # The data module serves every test image with a box slot per type and fragments per aspect cluster.
    item = next(iter(dm.test_dataloader()))
    assert item["boxes"].shape == (len(dm.vocabulary), 2, 4) and item["foreground_left"].any()
    frag = next(iter(dm.train_dataloader()))
    assert len(frag["fragments"]) == len(frag["rows"]) and frag["fragments"][0].ndim == 3


def test_projected_origins_are_the_homogeneous_projections():
    rng = np.random.default_rng(0)
    p = rng.normal([0, 0, 0.8], 0.1, (5, 3))
    pix, depth = _project_origins(P, p)
    for s in range(5):
        for v in range(2):
            h = P[v] @ np.append(p[s], 1.0)
            assert np.allclose(pix[s, v], h[:2] / h[2]) and np.isclose(depth[s, v], h[2])


def test_nearest_of_each_type_is_the_brute_force_search():
    rng = np.random.default_rng(1)
    S, G, k = 40, 4, 3
    rot = Rotation.random(S, random_state=2)
    samples = BoxSamples(np.zeros((S, 2, 4)), rng.integers(0, 2, S), rng.integers(0, G - 1, S),  # type 3 empty
                         np.tile([0.0, 0.0, 0.8], (S, 1)), _wxyz(rot), np.zeros(S, bool))
    views = _sample_views(samples, P, G)
    rows = torch.arange(0, S, 4)
    cos = (views.direction[rows] @ views.direction.T).clamp(-1.0, 1.0)
    ok = torch.as_tensor(rng.random((len(rows), S)) < 0.7)
    j, found = _nearest_of_each_type(cos, ok, views, k)
    for r in range(len(rows)):
        for g in range(G):
            cand = [s for s in range(S) if samples.type_index[s] == g and ok[r, s]]
            ref = sorted(cand, key=lambda s: (1.0 - float(cos[r, s]), s))[:k]
            assert j[r, g][found[r, g]].tolist() == ref
            assert found[r, g].tolist() == [True] * len(ref) + [False] * (k - len(ref))


def test_moved_boxes_follow_the_depth_ratio_rule_and_take_the_median():
    boxes = np.array([[0.0, 0.0, 0.0, 0.0], [10.0, 20.0, 30.0, 60.0], [12.0, 22.0, 34.0, 64.0], [0, 0, 0, 0]])
    pix = np.array([[100.0, 100.0], [20.0, 40.0], [22.0, 42.0], [0.0, 0.0]])
    depth = np.array([1.0, 2.0, 4.0, 1.0])
    rows = np.array([0])
    # one neighbour: 2B = p2 + s (1B - p1) with s = Z1 / Z2 = 2
    box, has, source = _move_boxes(boxes, pix, depth, rows, np.array([[[1], [3]]]), np.array([[[True], [False]]]))
    assert np.allclose(box[0, 0], [100 + 2 * (10 - 20), 100 + 2 * (20 - 40), 100 + 2 * (30 - 20),
                                   100 + 2 * (60 - 40)])
    assert has.tolist() == [[True, False]] and source[0, 0] == 1 and np.isnan(box[0, 1]).all()
    # three candidates, the nearest fails: the median of the two that pass, the source the nearest that passes
    box, has, source = _move_boxes(boxes, pix, depth, rows, np.array([[[3, 1, 2]]]), np.array([[[False, True, True]]]))
    one = 100 + 2 * (boxes[1] - np.tile(pix[1], 2))
    two = 100 + 4 * (boxes[2] - np.tile(pix[2], 2))
    assert np.allclose(box[0, 0], (one + two) / 2) and source[0, 0] == 1 and has.all()


def test_partners_lend_their_boxes_only_where_one_is_missing():
    out = np.full((1, 3, 2, 4), np.nan)
    out[0, 0, 0] = [1, 2, 3, 4]
    out[0, 1, 1] = [5, 6, 7, 8]
    out[0, 2] = [[9, 9, 9, 9], [0, 0, 1, 1]]
    nb = np.array([[[10, -1], [-1, 11], [12, 13]]])
    _borrow_from_partners(out, nb, np.array([1, 0, 0]))
    assert out[0, 0].tolist() == [[1, 2, 3, 4], [5, 6, 7, 8]]  # its right box borrowed from type 1
    assert out[0, 1].tolist() == [[1, 2, 3, 4], [5, 6, 7, 8]]  # and type 1's left from type 0
    assert out[0, 2].tolist() == [[9, 9, 9, 9], [0, 0, 1, 1]]  # had both: unchanged
    assert nb.tolist() == [[[10, 11], [10, 11], [12, 13]]]
