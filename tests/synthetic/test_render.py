"""Rasteriser and scene: coverage, depth and silhouettes against closed forms and brute force."""

import numpy as np
import pytest

from graspnet_affordance.synthetic import render as R
from graspnet_affordance.synthetic.generator import stereo_rig


def _inside_brute(tri, H, W):
    """Pixel centres inside a triangle by the sign of the three cross products (either winding)."""
    ys, xs = np.mgrid[0:H, 0:W] + 0.5
    s = []
    for k in range(3):
        a, b = tri[k], tri[(k + 1) % 3]
        s.append((b[0] - a[0]) * (ys - a[1]) - (b[1] - a[1]) * (xs - a[0]))
    s = np.stack(s)
    return (s >= 0).all(0) | (s <= 0).all(0)


@pytest.mark.parametrize("seed", range(5))
def test_triangle_coverage_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    H, W = 40, 50
    xy = rng.uniform(-5, 55, (3, 2))
    face, _, _ = R.rasterize(xy, np.ones(3), np.array([[0, 1, 2]]), np.full((H, W), np.inf))
    ref = _inside_brute(xy, H, W)
    # Pixel centres exactly on an edge may go either way; random vertices make that measure zero.
    assert ((face == 0) == ref).mean() > 0.999


def test_perspective_depth_is_the_plane_depth_and_nearest_wins():
    f, cx, cy = 100.0, 32.0, 24.0
    P = np.array([[f, 0, cx, 0], [0, f, cy, 0], [0, 0, 1, 0]])
    # A tilted plane z = 1 + 0.3 x, covered by two big triangles; a second plane behind it.
    X = np.array([[-1, -1, 0.7], [1, -1, 1.3], [1, 1, 1.3], [-1, 1, 0.7]], float)
    back = X + [0, 0, 0.5]
    V = np.concatenate([X, back])
    h = V @ P[:, :3].T
    xy, w = h[:, :2] / h[:, 2:], h[:, 2]
    faces = np.array([[4, 5, 6], [4, 6, 7], [0, 1, 2], [0, 2, 3]])
    face, _, z = R.rasterize(xy, w, faces, np.full((48, 64), np.inf))
    hit = face >= 0
    assert hit.all() and (face >= 2).all()
    ys, xs = np.mgrid[0:48, 0:64] + 0.5
    # Ray through pixel (u, v): X = Z (u - cx) / f; intersect with z = 1 + 0.3 x.
    a = (xs - cx) / f
    ref = 1.0 / (1.0 - 0.3 * a)
    assert np.allclose(z, ref, rtol=1e-9)


def test_sphere_silhouette_area_matches_projection():
    cam = stereo_rig(320, 240)
    rend = R.StereoRenderer(cam.P_left, cam.P_right, (320, 240), R.TableScene(clutter=0), noise_std=0.0)
    r, depth = 0.05, 0.6
    mesh = R.object_mesh([{"kind": "revolve", "sphere": True, "radii": [r], "heights": [0.0]}], segments=64)
    mesh = mesh.transformed(np.eye(3), np.array([0.0, 0.0, depth]))
    albedo = lambda part, xyz: np.full((len(part), 3), 0.5)  # noqa: E731
    fr = rend.render([(mesh, albedo, R.LABEL_OBJECT)], 0)
    f = cam.P_left[0, 0]
    # Silhouette of a sphere on the optical axis: a disc of radius f r / sqrt(d^2 - r^2).
    ref = np.pi * (f * r / np.sqrt(depth**2 - r**2)) ** 2
    assert abs((fr.label == R.LABEL_OBJECT).sum() / ref - 1) < 0.03


def test_tessellated_solids_lie_on_their_surfaces():
    m = R.object_mesh([{"kind": "cylinder", "start": [0, 0, 0], "end": [0.3, 0, 0], "radius": 0.02}])
    v = m.vertices
    ring = (v[:, 0] > 1e-9) & (v[:, 0] < 0.3 - 1e-9) | (np.hypot(v[:, 1], v[:, 2]) > 1e-9)
    assert np.allclose(np.hypot(v[ring, 1], v[ring, 2]), 0.02)
    t = R.object_mesh([{"kind": "tube", "centre": [0.1, 0, 0.05], "radius": 0.03, "tube": 0.008, "normal": [0, 1, 0],
                        "arc": [-90, 90]}]).vertices
    # Distance from the torus core circle equals the tube radius.
    rel = t - [0.1, 0, 0.05]
    core = np.hypot(rel[:, 0], rel[:, 2]) - 0.03
    assert np.allclose(np.hypot(core, rel[:, 1]), 0.008)
    assert (rel[:, 0] > -1e-3).all()  # the [-90, 90] arc lies on the +x side


def test_render_is_deterministic_and_the_stereo_pair_is_shifted():
    cam = stereo_rig(160, 120)
    a = R.StereoRenderer(cam.P_left, cam.P_right, (160, 120))
    b = R.StereoRenderer(cam.P_left, cam.P_right, (160, 120))
    mesh = R.object_mesh([{"kind": "box", "centre": [0, 0, 0], "size": [0.1, 0.1, 0.1]}])
    mesh = mesh.transformed(np.eye(3), np.array([0.0, 0.0, 0.7]))
    albedo = lambda part, xyz: np.full((len(part), 3), 0.8)  # noqa: E731
    fa = a.render([(mesh, albedo, R.LABEL_OBJECT)], 0, noise_seed=3)
    fb = b.render([(mesh, albedo, R.LABEL_OBJECT)], 0, noise_seed=3)
    assert np.array_equal(fa.rgb, fb.rgb)
    fr = a.render([(mesh, albedo, R.LABEL_OBJECT)], 1, noise_seed=3)
    cols_l = np.flatnonzero((fa.label == R.LABEL_OBJECT).any(0))
    cols_r = np.flatnonzero((fr.label == R.LABEL_OBJECT).any(0))
    # Disparity f b / Z of the front face at Z = 0.65 m (baseline 0.1 m).
    disparity = cam.P_left[0, 0] * 0.1 / 0.65
    assert abs((cols_l.mean() - cols_r.mean()) - disparity) < 2.0


def test_bad_projection_matrix_is_rejected():
    with pytest.raises(ValueError, match="3x4"):
        R.StereoRenderer(np.eye(3), np.eye(3), (10, 10))


def test_a_sample_that_cannot_be_rendered_is_skipped_with_a_warning(tmp_path):
    import copy

    from graspnet_affordance.synthetic.generator import SyntheticSpec, generate
    from graspnet_affordance.synthetic.images import add_images

    data = generate(SyntheticSpec(categories=["glass", "mug"], objects_per_category=1))
    data.meta = copy.deepcopy(data.meta)
    data.meta["synthetic"]["objects"]["mug_1"]["parts"][0]["kind"] = "blob"
    with pytest.warns(UserWarning, match="2 of 6 samples could not be rendered") as rec:
        out = add_images(data, tmp_path, views_per_type=1, progress=False, workers=1)
    assert "unknown solid kind 'blob'" in str(rec[0].message)
    imaged = out.images["img_grasp_left"] != ""
    assert imaged.sum() == 4 and (out.category[imaged] == "glass").all()
    assert all((tmp_path / p).is_file() for p in out.images["img_grasp_left"][imaged])


def test_distractors_stand_beside_and_behind_and_never_cover_the_target():
    """place_distractors: on the table, never nearer to the camera than the target's front, no two overlapping;
    drawn, they leave every target pixel as it is without them (the target occludes them, not the reverse)."""
    cam = stereo_rig(160, 120)
    rend = R.StereoRenderer(cam.P_left, cam.P_right, (160, 120))
    albedo = lambda part, xyz: np.full((len(part), 3), 0.8)  # noqa: E731
    target = R.object_mesh([{"kind": "box", "centre": [0, 0, 0], "size": [0.08, 0.08, 0.12]}])
    target = rend.to_camera(target.transformed(np.eye(3), np.array([0.02, 0.05, 0.15])))
    world = rend.to_world(target.vertices)
    assert np.allclose(world.mean(0), [0.02, 0.05, 0.15], atol=1e-9)  # to_world inverts to_camera
    cup, _ = R.standing_mesh(R.object_mesh([{"kind": "revolve", "radii": [0.03, 0.03], "heights": [0.0, 0.1]}]))
    pool = [(cup, albedo)]
    bare = rend.render([(target, albedo, R.LABEL_OBJECT)], 0)
    seen = 0
    for seed in range(8):
        placed = R.place_distractors(np.random.default_rng(seed), world, pool, 6)
        assert 1 <= len(placed) <= 6
        feet = []
        for mesh, _ in placed:
            v = mesh.vertices
            assert abs(v[:, 2].min()) < 1e-9  # stands on the table
            centre = 0.5 * (v[:, :2].min(0) + v[:, :2].max(0))
            feet.append((centre, np.linalg.norm(v[:, :2] - centre, axis=1).max()))
            assert v[:, 1].min() >= world[:, 1].min() - 1e-9  # never in front of the target
        for i in range(len(feet)):
            for j in range(i):
                assert np.linalg.norm(feet[i][0] - feet[j][0]) > feet[i][1] + feet[j][1]
        scene = [(rend.to_camera(m), a, R.LABEL_CLUTTER) for m, a in placed]
        bg = rend.render(scene, 0)
        cluttered = rend.render([(target, albedo, R.LABEL_OBJECT)], 0, over=bg)
        on = bare.label == R.LABEL_OBJECT
        assert np.array_equal(cluttered.label == R.LABEL_OBJECT, on)
        assert np.array_equal(cluttered.rgb[on], bare.rgb[on])
        clutter = cluttered.label == R.LABEL_CLUTTER
        assert np.array_equal(cluttered.rgb[clutter], bg.rgb[clutter])  # the triplet shows one scene
        seen += int(clutter.sum() > 0)
    assert seen >= 6  # distractors are in view, not placed out of the image


def test_cluttered_triplets_have_their_own_backgrounds_showing_the_distractors(tmp_path):
    from graspnet_affordance.synthetic.generator import SyntheticSpec, generate
    from graspnet_affordance.synthetic.images import add_images
    from graspnet_affordance.vision.contact import read_rgb

    spec = SyntheticSpec(categories=["glass", "mug"], objects_per_category=1)
    assert SyntheticSpec(distractors=4).digest() != SyntheticSpec().digest()
    with pytest.raises(ValueError, match="distractors"):
        SyntheticSpec(distractors=-1).validate()
    data = generate(spec)
    plain = add_images(data, tmp_path / "plain", views_per_type=1, progress=False, workers=1)
    clut = add_images(data, tmp_path / "clut", views_per_type=1, progress=False, workers=1, distractors=4)
    rows = np.flatnonzero(clut.images["img_obj_left"] != "")
    assert len(rows) == 6 and clut.meta["vision"]["distractors"] == 4
    assert len(set(clut.images["img_bg_left"][rows])) == len(rows)  # one background pair per triplet
    assert set(plain.images["img_bg_left"][rows]) == {"images/background_left.png"}
    for r in rows:
        for s in ("left", "right"):
            bg_plain = read_rgb(tmp_path / "plain" / plain.images[f"img_bg_{s}"][r])
            bg = read_rgb(tmp_path / "clut" / clut.images[f"img_bg_{s}"][r])
            obj_plain = read_rgb(tmp_path / "plain" / plain.images[f"img_obj_{s}"][r])
            obj = read_rgb(tmp_path / "clut" / clut.images[f"img_obj_{s}"][r])
            changed = (bg != bg_plain).any(-1)
            assert changed.mean() > 0.01  # the distractors are in the background image
            # the object image is the triplet's background where the plain object image is the plain background
            same = ~(obj_plain != bg_plain).any(-1) & changed
            assert same.any() and np.array_equal(obj[same], bg[same])
            # and the object where it is: its pixels (and its shadow) differ from the background as before
            target = (obj_plain != bg_plain).any(-1) & ~changed
            assert np.array_equal(obj[target], obj_plain[target])
