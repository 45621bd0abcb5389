"""Algorithm 1: planted triplets, colour models against scipy, rendered triplets against exact masks."""

import shutil
import warnings

import cv2
import numpy as np
import pytest
from scipy.spatial.distance import mahalanobis

from graspnet_affordance.data.format import read_dataset, write_dataset
from graspnet_affordance.synthetic.generator import SyntheticSpec, generate
from graspnet_affordance.synthetic.images import add_images
from graspnet_affordance.vision.boxes import box_from_mask, box_iou
from graspnet_affordance.vision.contact import (
    ColourModel,
    ContactParams,
    extract_grasp_region,
    extract_regions,
    fit_colour_model,
    skin_features,
    suppress_background,
)

SKIN = np.array([220, 160, 128])


def _planted(rng, with_supporting_hand=False):
    H, W = 120, 160
    bg = np.clip(rng.normal(90, 3, (H, W, 3)), 0, 255).astype(np.uint8)
    obj = bg.copy()
    obj[30:90, 40:100] = (40, 90, 200)  # the object
    if with_supporting_hand:
        obj[80:100, 95:130] = SKIN  # a supporting hand, skin coloured, touching the object
    grasp = obj.copy()
    grasp[20:55, 85:150] = SKIN  # the grasping hand covers the object's corner x 85..100, y 30..55
    noise = lambda a: np.clip(a.astype(int) + rng.integers(-2, 3, a.shape), 0, 255).astype(np.uint8)  # noqa: E731
    return bg, noise(obj), noise(grasp)


def test_suppress_background_keeps_the_object_and_flattens_the_rest():
    rng = np.random.default_rng(0)
    H, W = 120, 160
    stripes = (60 + 40 * (np.arange(W) // 6 % 2))[None, :, None].repeat(H, 0).repeat(3, 2).astype(np.uint8)
    img = stripes.copy()
    img[30:90, 40:100] = (40, 90, 200)
    img = np.clip(img.astype(int) + rng.integers(-2, 3, img.shape), 0, 255).astype(np.uint8)
    out = suppress_background(img, stripes)
    assert (out[30:90, 40:100] == img[30:90, 40:100]).all()  # the object untouched
    far = np.ones((H, W), bool)
    far[25:95, 35:105] = False  # beyond the grown border
    assert (out[far] == 128).all()
    # the texture's edges are gone, the object's outline is kept
    grad = lambda a: np.abs(np.diff(a[..., 0].astype(int), axis=1))  # noqa: E731
    assert grad(out)[far[:, 1:]].max() == 0 and grad(out)[60, 35:45].max() > 50
    with pytest.raises(ValueError):
        suppress_background(img, stripes[:, :10])


def test_shadow_model_greys_out_the_cast_shadow():
    # A dark object and its cast shadow (the striped table at 55 % brightness, chroma kept): with the shadow
    # model the shadow goes grey with the table and its outline edges vanish; the object stays whole.
    from graspnet_affordance.vision.contact import shadow_features

    rng = np.random.default_rng(3)
    H, W = 120, 160
    stripes = np.zeros((H, W, 3), np.uint8)
    stripes[:] = (120, 90, 60)
    stripes[:, (np.arange(W) // 6 % 2) == 1] = (150, 110, 75)
    img = stripes.copy()
    img[20:70, 40:80] = (40, 40, 160)  # the object
    shadow = (slice(70, 100), slice(30, 110))
    img[shadow] = (stripes[shadow] * 0.55).astype(np.uint8)
    img = np.clip(img.astype(int) + rng.integers(-2, 3, img.shape), 0, 255).astype(np.uint8)
    train = stripes[::3, ::3].reshape(-1, 3)  # labelled shadow pixels: darkened 40-50 %, with the image noise
    dark = (train * rng.uniform(0.5, 0.6, (len(train), 1))).astype(int) + rng.integers(-2, 3, train.shape)
    model = fit_colour_model(shadow_features(dark, train))
    plain, cleaned = suppress_background(img, stripes), suppress_background(img, stripes, shadow=model)
    inner = (slice(74, 96), slice(34, 106))  # the shadow beyond the grown border
    assert (plain[inner] != 128).all(-1).mean() > 0.95  # without the model the shadow is kept as object
    assert (cleaned[inner] == 128).all()
    assert (cleaned[20:70, 40:80] == img[20:70, 40:80]).all()
    grad = np.abs(np.diff(cleaned[..., 0].astype(int), axis=0))
    assert grad[97:102, 34:106].max() == 0  # the shadow's lower edge is gone


def test_planted_overlap_is_found():
    rng = np.random.default_rng(0)
    bg, obj, grasp = _planted(rng)
    reg = extract_grasp_region(bg, obj, grasp)
    assert box_iou(reg.box, np.array([85, 30, 100, 55])) > 0.8


def test_skin_model_removes_the_supporting_hand():
    rng = np.random.default_rng(1)
    bg, obj, grasp = _planted(rng, with_supporting_hand=True)
    skin = fit_colour_model(skin_features(SKIN + rng.normal(0, 4, (200, 3))))
    params = ContactParams(min_area=5)
    with_model = extract_grasp_region(bg, obj, grasp, skin=skin, params=params)
    assert not with_model.object[85:100, 105:130].any()  # the supporting hand is not object
    assert with_model.object[40:80, 50:90].all()
    without = extract_grasp_region(bg, obj, grasp, params=params)
    assert without.object[85:100, 105:130].all()


def test_colour_model_matches_numpy_and_scipy():
    rng = np.random.default_rng(2)
    X = rng.normal([0.4, 0.3], [0.02, 0.01], (500, 2))
    m = fit_colour_model(X, ridge=0.0)
    assert np.allclose(m.mean, X.mean(0))
    assert np.allclose(m.cov, np.cov(X.T, bias=True))
    y = rng.normal(0.4, 0.05, (5, 2))
    ref = [mahalanobis(v, m.mean, np.linalg.inv(m.cov)) ** 2 for v in y]
    assert np.allclose(m.mahalanobis2(y), ref)
    back = ColourModel.from_dict(m.to_dict())
    assert np.allclose(back.mahalanobis2(y), ref)


def test_bad_inputs_raise():
    a = np.zeros((10, 10, 3), np.uint8)
    with pytest.raises(ValueError, match="share one size"):
        extract_grasp_region(a, a, np.zeros((10, 11, 3), np.uint8))
    with pytest.raises(ValueError, match="kernel_size"):
        ContactParams(kernel_size=2)
    with pytest.raises(ValueError, match="hand_threshold"):
        ContactParams(hand_threshold=0)


@pytest.fixture(scope="module")
def imaged(tmp_path_factory):
    root = tmp_path_factory.mktemp("imaged")
    data = generate(SyntheticSpec(categories=["glass", "spray_bottle", "mug"], objects_per_category=1, seed=3))
    # Six views: with fewer, farthest-point selection picks mostly the top and bottom views.
    data = add_images(data, root, views_per_type=6, progress=False, workers=1, noise_std=1.0)
    write_dataset(data, root)
    return root


def test_round_trip_and_columns(imaged):
    d = read_dataset(imaged)
    rows = np.flatnonzero(d.images["img_grasp_left"] != "")
    assert len(rows) == (4 + 7 + 2) * 6  # glass 4 types, spray bottle 7, mug 2, six views each
    assert (d.images["img_obj_left"][rows] != "").all() and (d.images["img_obj_left"] == "").sum() == len(d) - len(rows)
    assert "skin_model" in d.meta["vision"] and "shadow_model" in d.meta["vision"]
    assert (d.extra_columns["mask_contact_left"][rows] != "").all()


def _exact_box(mask):
    """Box of the exact contact mask without aliasing specks (components under 5 pixels)."""
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    keep = [k for k in range(1, n) if stats[k, cv2.CC_STAT_AREA] >= 5]
    return box_from_mask(np.isin(lab, keep))


def test_extracted_regions_match_exact_contact_masks(imaged):
    d = read_dataset(imaged)
    table = extract_regions(d)
    ious = []
    for i in np.flatnonzero(d.images["img_grasp_left"] != ""):
        for v, s in enumerate(("left", "right")):
            m = cv2.imread(str(imaged / d.extra_columns[f"mask_contact_{s}"][i]), cv2.IMREAD_GRAYSCALE) > 0
            if m.sum() < 30:  # no visible grasp region to speak of
                continue
            iou = box_iou(table.boxes[i, v], _exact_box(m))
            ious.append(0.0 if np.isnan(iou) else float(iou))
    assert len(ious) >= 40
    assert np.median(ious) >= 0.7


def test_bad_samples_are_skipped_with_one_warning(imaged, tmp_path):
    root = tmp_path / "bad"
    shutil.copytree(imaged, root)
    d = read_dataset(root)
    rows = np.flatnonzero(d.images["img_grasp_left"] != "")
    (root / d.images["img_obj_left"][rows[0]]).unlink()  # missing file
    (root / d.images["img_grasp_right"][rows[1]]).write_bytes(b"not a png")  # unreadable
    small = cv2.imread(str(root / d.images["img_obj_right"][rows[2]]))[:100]
    cv2.imwrite(str(root / d.images["img_obj_right"][rows[2]]), small)  # stereo sizes disagree
    shutil.copy(root / d.images["img_bg_left"][rows[3]], root / d.images["img_obj_left"][rows[3]])  # no object
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        table = extract_regions(d, rows=rows[:8])
    msgs = [str(w.message) for w in caught]
    assert len(msgs) == 1 and "skipped 4 of 8" in msgs[0]
    for kind in ("missing file", "unreadable", "mismatched sizes", "object image equals background"):
        assert kind in msgs[0]
    assert {p.sample_id for p in table.problems} == {str(d.sample_id[r]) for r in rows[:4]}
    assert np.isnan(table.boxes[rows[:4]]).all()
    assert np.isfinite(table.boxes[rows[4:8]]).any()
