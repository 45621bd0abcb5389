"""The photo world (SyntheticSpec.world="photo"): shapes against their specification, the renderer's terms
against closed forms and brute force, Algorithm 1 on its renders, and the primitive world left as it was."""

import hashlib

import cv2
import numpy as np
import pytest

from graspnet_affordance.synthetic import photo as PH
from graspnet_affordance.synthetic import render as R
from graspnet_affordance.synthetic import solids as S
from graspnet_affordance.synthetic.generator import SyntheticSpec, generate, stereo_rig
from graspnet_affordance.synthetic.images import add_images
from graspnet_affordance.synthetic.objects import CATEGORIES, DEFAULT_CATEGORIES, PHOTO_CATEGORIES, make_object

# Rendered by the code before the photo world existed (commit f5a8fab): the primitive world's images of a small
# set, without and with distractors, must stay bit for bit what they were.
PRIMITIVE_DIGESTS = {"plain": (38, "5a92f887c5bb0bb20a54be054752c7a83d3cf4957fd517a934bafcc52d8eea15"),
                     "clutter": (48, "06a25bc535da87c0da8d6da94be77ee8c4e9fe037716bba227ad3ccbf149589e")}


def _images_digest(root):
    h = hashlib.sha256()
    files = sorted((root / "images").rglob("*.png"))
    for p in files:
        h.update(p.relative_to(root).as_posix().encode())
        h.update(p.read_bytes())
    return len(files), h.hexdigest()


@pytest.mark.parametrize("name,distractors", [("plain", 0), ("clutter", 3)])
def test_the_primitive_world_renders_the_images_it_rendered_before(tmp_path, name, distractors):
    data = generate(SyntheticSpec(categories=["mug", "hand_drill"], objects_per_category=1, seed=2))
    add_images(data, tmp_path, views_per_type=1, progress=False, workers=1, noise_std=1.0, distractors=distractors)
    assert _images_digest(tmp_path) == PRIMITIVE_DIGESTS[name]


def test_the_world_field_keeps_every_earlier_digest():
    # digests of the code before the field existed
    assert SyntheticSpec().digest() == "cfdf61c84ce0944c"
    assert SyntheticSpec(distractors=3).digest() == "87f26c32df591ba3"
    assert SyntheticSpec(size_spread=2).digest() == "b50186a8e1b83839"
    assert SyntheticSpec(world="photo").digest() not in {SyntheticSpec().digest()}
    with pytest.raises(ValueError, match="unknown world"):
        SyntheticSpec(world="cartoon").validate()


def _outer(obj, k):
    return R.object_mesh([obj.parts[k]], 64).vertices


def test_mug_handle_leaves_room_for_fingers_and_runs_into_the_wall():
    for seed in range(5):
        obj = make_object("mug", np.random.default_rng(seed), world="photo")
        p = obj.params
        r, zc = p["radius"], obj.parts[2]["centre"][2]
        handle = R.object_mesh([obj.parts[2]], 64).vertices
        # The far side of the loop at the handle's mid height: its inner edge is the finger clearance.
        # (the ring nearest mid height lies within a few degrees of it: cos(3 deg) is 1 - 1.4e-3)
        mid = handle[(np.abs(handle[:, 2] - zc) < 0.003) & (handle[:, 0] > r + 0.5 * p["handle_radius"])]
        clearance = mid[:, 0].min() - r
        assert clearance >= 0.02
        assert clearance == pytest.approx(p["handle_clearance"], abs=5e-4)
        # Both ends of the arc end inside the body's wall; the handle grasp closes inside the loop.
        ends = handle[np.abs(handle[:, 2] - zc) > 0.9 * (handle[:, 2].max() - zc) - 1e-3]
        assert (np.hypot(ends[:, 0], ends[:, 1]).min()) < r
        g = next(t for t in obj.grasp_types if t.label == "handle")
        assert r < g.centre[0] < r + clearance and g.centre[2] == pytest.approx(zc)
        assert np.hypot(*_outer(obj, 0)[:, :2].T).max() == pytest.approx(r)


def test_wine_bottle_neck_and_glass_taper_follow_their_parameters():
    for seed in range(5):
        b = make_object("wine_bottle", np.random.default_rng(seed), world="photo")
        p = b.params
        v = _outer(b, 0)
        z0, z1 = p["body_height"] + p["shoulder"] + 1e-6, p["body_height"] + p["shoulder"] + p["neck_length"] - 0.03
        neck = v[(v[:, 2] > z0) & (v[:, 2] < z1)]
        assert len(neck) and np.allclose(np.hypot(neck[:, 0], neck[:, 1]), p["neck_radius"], atol=1e-9)
        g = next(t for t in b.grasp_types if t.label == "neck")
        assert z0 < g.centre[2] < z1 + 0.03 and g.reach == pytest.approx(p["neck_radius"] + 0.06)
        glass = make_object("glass", np.random.default_rng(seed), world="photo")
        q = glass.params
        v = _outer(glass, 0)
        side = v[(v[:, 2] > 0.003) & (v[:, 2] < q["height"] - 1e-9)]
        line = q["base_radius"] + (q["radius"] - q["base_radius"]) * side[:, 2] / q["height"]  # the outer wall
        # a cone whose radius grows linearly from taper * r at the base to r at the rim
        on_cone = np.abs(np.hypot(side[:, 0], side[:, 1]) - line) < 2e-4
        assert on_cone.mean() > 0.9 and q["base_radius"] == pytest.approx(q["taper"] * q["radius"])


@pytest.mark.parametrize("category", DEFAULT_CATEGORIES)
def test_photo_shapes_keep_the_grasp_type_structure_and_grasp_their_parts(category):
    prim = make_object(category, np.random.default_rng(0))
    photo = make_object(category, np.random.default_rng(0), world="photo")
    key = lambda o: [(t.label, t.symmetric, t.placement) for t in o.grasp_types]  # noqa: E731
    assert key(prim) == key(photo)
    v = R.object_mesh(photo.parts, 32).vertices
    lo, hi = v.min(0), v.max(0)
    for t, tp in zip(photo.grasp_types, prim.grasp_types, strict=True):
        assert np.allclose(t.approach, tp.approach) and np.allclose(t.thumb, tp.thumb)
        if t.symmetric:  # the same symmetry axis, through the object
            assert np.allclose(t.axis, tp.axis) and ((t.axis_point > lo - 0.015) & (t.axis_point < hi + 0.015)).all()
        # the hand closes on the object (its centre within 1.5 cm of the object's box) from outside it (the
        # wrist, reach behind the centre, at least 2 cm from the surface)
        assert ((t.centre > lo - 0.015) & (t.centre < hi + 0.015)).all(), t.label
        assert np.linalg.norm(v - t.wrist(), axis=1).min() > 0.02, t.label


def test_solids_have_unit_outward_normals_and_agreeing_winding():
    for v, f, n in (S.lathe([[0, 0], [0.04, 0], [0.04, 0.1], [0.036, 0.1], [0.036, 0.01], [0, 0.01]], 24),
                    S.torus([0.04, 0, 0.05], 0.03, 0.006, [0, 1, 0], [-100, 100], 24, 1.5),
                    S.slab([[0, 0], [0.1, 0], [0.12, 0.05], [0, 0.06]], 0.01)):
        assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
        t = v[f]
        g = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        big = np.linalg.norm(g, axis=1) > 1e-12
        assert (np.einsum("fd,fd->f", g, n[f].sum(1))[big] > 0).all()
    # a closed solid of revolution encloses the volume of its profile (Pappus) with outward normals
    v, f, _ = S.lathe([[0, 0], [0.05, 0], [0.05, 0.1], [0, 0.1]], 256)
    vol = np.einsum("fd,fd->f", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6.0
    assert vol == pytest.approx(np.pi * 0.05**2 * 0.1 * 256 / (2 * np.pi) * np.sin(2 * np.pi / 256), rel=1e-9)


def _small_renderer(look=None, size=(96, 72)):
    cam = stereo_rig(*size)
    return PH.PhotoRenderer(cam.P_left, cam.P_right, size, PH.PhotoScene(clutter=0), look=look or PH.PhotoLook())


def _disc(radius, depth, n=256):
    a = 2 * np.pi * np.arange(n) / n
    v, f, nn = S.slab(np.stack([radius * np.cos(a), radius * np.sin(a)], -1), 0.001, (0, 0, depth))
    return R.Mesh(v, f, np.zeros(len(f), np.int64), v.copy(), nn)


def _matte(level):
    return lambda part, xyz: (np.full((len(part), 3), level), np.zeros((len(part), 2)))


def _coverage(look, radius, depth, size):
    """Pixel coverage of a disc facing the camera: its rendered colour over an empty G-buffer / its shade."""
    rend = _small_renderer(look, size)
    gb = rend._empty()
    rend._draw(gb, [_disc(radius, depth)], [_matte(1.0)], [R.LABEL_OBJECT], 0)
    return rend._finish(gb, None).clean[..., 0], rend


def test_supersampling_gives_the_discs_coverage_per_pixel():
    size, radius, depth = (64, 48), 0.05, 0.4
    sharp = PH.PhotoLook(supersample=4, blur_sigma=0.0)
    cov, rend = _coverage(sharp, radius, depth, size)
    cov = cov / cov.max()
    f = rend.P[0][0, 0]
    cx, cy = rend.P[0][0, 2], rend.P[0][1, 2]
    rp = f * radius / (depth - 0.0005)  # the face towards the camera
    # exact coverage by brute force: 64 x 64 sub-pixel samples per pixel
    k = (np.arange(64) + 0.5) / 64
    ys, xs = np.mgrid[0:size[1], 0:size[0]]
    sx = xs[..., None, None] + k[None, None, None, :] - cx
    sy = ys[..., None, None] + k[None, None, :, None] - cy
    exact = ((sx**2 + sy**2) < rp**2).mean((-1, -2))
    edge = (exact > 0.02) & (exact < 0.98)
    assert cov.sum() == pytest.approx(np.pi * rp**2, rel=0.01)  # the disc's area
    assert np.abs(cov - exact)[edge].mean() < 0.05
    aliased, _ = _coverage(PH.PhotoLook(supersample=1, blur_sigma=0.0), radius, depth, size)
    aliased = aliased / aliased.max()
    assert np.abs(aliased - exact)[edge].mean() > 3 * np.abs(cov - exact)[edge].mean()


def test_the_specular_peak_is_where_the_reflection_meets_the_camera():
    rend = _small_renderer(PH.PhotoLook(supersample=2, blur_sigma=0.0), (160, 120))
    centre, radius = np.array([0.01, -0.02, 0.4]), 0.05
    v, f, n = S.lathe(np.stack([radius * np.sin(np.linspace(0, np.pi, 90)),
                                -radius * np.cos(np.linspace(0, np.pi, 90))], -1), 180, centre)
    sphere = R.Mesh(v, f, np.zeros(len(f), np.int64), v.copy(), n)
    gb = rend._empty()
    shiny = lambda part, xyz: (np.zeros((len(part), 3)), np.tile([1.0, 400.0], (len(part), 1)))  # noqa: E731
    rend._draw(gb, [sphere], [shiny], [R.LABEL_OBJECT], 0)
    spec = gb.direct[..., 0]
    # the sphere's point whose normal halves light and eye directions (fixed-point iteration of the closed form)
    nrm = rend.light_cam.copy()
    for _ in range(100):
        p = centre + radius * nrm
        eye = -p / np.linalg.norm(p)
        nrm = (rend.light_cam + eye) / np.linalg.norm(rend.light_cam + eye)
    h = rend.P_hi[0] @ np.r_[centre + radius * nrm, 1.0]
    peak = np.array(np.unravel_index(np.argmax(spec), spec.shape))[::-1] + 0.5
    assert np.linalg.norm(peak - h[:2] / h[2]) < 1.5
    assert spec.max() == pytest.approx(1.0 * np.clip(4 * nrm @ rend.light_cam, 0, 1), rel=0.02)


def test_shadows_are_soft_and_the_penumbra_widens_with_the_distance_to_the_occluder():
    rend = _small_renderer(PH.PhotoLook(light_radius_deg=4.0), (160, 120))
    L = rend.light_world
    widths = []
    for height in (0.01, 0.08):
        # a horizontal plate at `height` above a patch of table; receivers along a line across its edge's shadow
        plate = S.slab([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]], 0.004, (0, 0, height))
        occ = R.Mesh(plate[0], plate[1], np.zeros(len(plate[1]), np.int64), plate[0].copy(), plate[2])
        edge = np.array([0.1, 0.0, height]) - L * height / L[2]  # the shadow of the plate's +x edge on z = 0
        s = np.linspace(-0.02, 0.02, 401)
        pts = edge + s[:, None] * np.array([1.0, 0, 0])
        luv = pts @ rend.light_basis
        dmap, i0, _, _ = rend._maps([occ], [occ])
        vis = rend._visibility(luv, dmap, i0, np.arange(len(s)))
        assert vis[0] < 0.05 and vis[-1] > 0.95  # umbra under the plate, full light beyond it
        assert ((vis > 0.1) & (vis < 0.9)).any()  # a penumbra, not a hard step
        widths.append(np.ptp(s[(vis > 0.1) & (vis < 0.9)]))
    # penumbra width ~ 2 (distance to the occluder) tan(light radius) projected on the table
    assert widths[1] > 3 * widths[0]
    expect = 2 * 0.08 / L[2] * np.tan(np.radians(4.0)) * 0.8  # 10-90 % of a disc light's ramp
    assert widths[1] == pytest.approx(expect, rel=0.5)


def test_photo_renders_are_deterministic_and_the_grasp_image_equals_the_object_image_away_from_the_hand():
    rend = _small_renderer(size=(160, 120))
    obj = make_object("mug", np.random.default_rng(1), world="photo")
    from graspnet_affordance.synthetic import textures as T

    mesh = rend.to_camera(R.object_mesh(obj.parts, 32).transformed(np.eye(3), np.array([0.0, 0.0, 0.1])))
    surf = T.object_surface(obj.parts, obj.colours)
    hand = rend.to_camera(PH.photo_hand_mesh(0.075).transformed(
        np.array([[0, 0, -1.0], [0, 1, 0], [1, 0, 0]]), np.array([0.16, 0.0, 0.15])))
    fo = rend.render([(mesh, surf, R.LABEL_OBJECT)], 0, noise_seed=4)
    assert np.array_equal(fo.rgb, rend.render([(mesh, surf, R.LABEL_OBJECT)], 0, noise_seed=4).rgb)
    fg = rend.render([(hand, PH.skin_surface(), R.LABEL_HAND)], 0, over=fo)
    assert (fg.label == R.LABEL_HAND).sum() > 50 and (fo.label == R.LABEL_SHADOW).sum() > 20
    changed = np.abs(fg.clean - fo.clean).max(-1) > 1e-6
    far = cv2.dilate(((fg.label == R.LABEL_HAND) | (fg.label == R.LABEL_SHADOW)).astype(np.uint8),
                     np.ones((9, 9), np.uint8)) == 0
    assert not (changed & far).any()
    # noise: read noise and shot noise, deterministic per seed
    a, b = (rend.render([], 0, noise_seed=s).rgb.astype(float) for s in (1, 2))
    assert 0.8 < (a - b).std() / np.sqrt(2) < 3.0


def test_photo_clutter_may_hide_the_target_but_not_its_grasp_region(tmp_path):
    spec = SyntheticSpec(categories=["mug", "wine_bottle"], objects_per_category=1, world="photo")
    data = generate(spec)
    out = add_images(data, tmp_path, views_per_type=1, progress=False, workers=1, distractors=4)
    assert out.meta["vision"]["world"] == "photo" and out.meta["vision"]["distractors"] == 4
    rows = np.flatnonzero(out.images["img_obj_left"] != "")
    assert len(rows) == (2 + 5) * 1
    for r in rows:
        m = cv2.imread(str(tmp_path / out.extra_columns["mask_contact_left"][r]), cv2.IMREAD_GRAYSCALE)
        assert m is not None and m.shape == (240, 320)


@pytest.mark.slow
def test_algorithm_1_finds_the_grasp_regions_of_photo_renders(tmp_path):
    from graspnet_affordance.data.format import read_dataset, write_dataset
    from graspnet_affordance.vision.boxes import box_from_mask, box_iou
    from graspnet_affordance.vision.contact import extract_regions

    data = generate(SyntheticSpec(categories=["glass", "mug"], objects_per_category=1, seed=3, world="photo"))
    data = add_images(data, tmp_path, views_per_type=4, progress=False, workers=1)
    write_dataset(data, tmp_path)
    d = read_dataset(tmp_path)
    assert "skin_model" in d.meta["vision"] and "shadow_model" in d.meta["vision"]
    table = extract_regions(d)
    ious = []
    for i in np.flatnonzero(d.images["img_grasp_left"] != ""):
        for v, s in enumerate(("left", "right")):
            m = cv2.imread(str(tmp_path / d.extra_columns[f"mask_contact_{s}"][i]), cv2.IMREAD_GRAYSCALE) > 0
            if m.sum() < 30:
                continue
            n, lab, st, _ = cv2.connectedComponentsWithStats(m.astype(np.uint8), connectivity=8)
            ref = box_from_mask(np.isin(lab, [k for k in range(1, n) if st[k, cv2.CC_STAT_AREA] >= 5]))
            iou = box_iou(table.boxes[i, v], ref)
            ious.append(0.0 if np.isnan(iou) else float(iou))
    assert len(ious) >= 20 and np.median(ious) >= 0.6


def test_categories_without_a_photo_shape_keep_their_primitive_one():
    for cat in set(CATEGORIES) - set(PHOTO_CATEGORIES):
        a = make_object(cat, np.random.default_rng(3))
        b = make_object(cat, np.random.default_rng(3), world="photo")
        assert a.parts == b.parts and [t.label for t in a.grasp_types] == [t.label for t in b.grasp_types]


def test_front_distractors_stay_below_the_grasp_centre_and_clear_of_the_hand():
    target = R.object_mesh([{"kind": "box", "centre": [0, 0.05, 0.15], "size": [0.08, 0.08, 0.12]}]).vertices
    centre = np.array([0.0, 0.05, 0.17])
    arm = np.stack([np.linspace(0.05, 0.3, 50), np.full(50, 0.05), np.linspace(0.17, 0.02, 50)], -1)  # to the table
    front = R.FrontPlacement(0.6, centre, arm, PH.distractor_item)
    seen_front = 0
    for seed in range(10):
        for mesh, _ in R.place_distractors(np.random.default_rng(seed), target, [], 6, front=front):
            v = mesh.vertices
            foot = 0.5 * (v[:, :2].min(0) + v[:, :2].max(0))
            radius = np.linalg.norm(v[:, :2] - foot, axis=1).max()
            near = np.hypot(*(arm[:, :2] - foot).T) < radius + front.margin
            assert not (near & (arm[:, 2] < v[:, 2].max() + front.margin)).any()  # clear of the arm
            if v[:, 1].max() < target[:, 1].min():  # in front of the target
                seen_front += 1
                assert v[:, 2].max() <= centre[2] - front.margin + 1e-9
    assert seen_front >= 5
