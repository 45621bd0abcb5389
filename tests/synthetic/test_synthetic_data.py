"""The synthetic generator: determinism, caching, and that its ground truth is what it claims."""

import json
import os

import numpy as np
import pytest
import torch

from graspnet_affordance import geometry as G
from graspnet_affordance.synthetic.generator import SyntheticSpec, generate, load_or_generate, write_synthetic
from graspnet_affordance.synthetic.objects import DEFAULT_CATEGORIES as CATEGORIES
from graspnet_affordance.synthetic.objects import EXTRA_CATEGORIES, make_object

SMALL = dict(objects_per_category=2, samples_per_type=40)


@pytest.fixture(scope="module")
def data():
    return generate(SyntheticSpec(**SMALL))


def to_canonical(data, rows, obj):
    s = data.meta["synthetic"]["objects"][obj]["sensor_in_canonical"]
    p_cs, q_cs = torch.tensor(s["p"], dtype=torch.float64), torch.tensor(s["q"], dtype=torch.float64)
    p = torch.as_tensor(data.hand_p[rows])
    q = torch.as_tensor(data.hand_q[rows])
    return G.se3_compose(p_cs, q_cs, p, q)


def test_deterministic_for_a_seed():
    a = generate(SyntheticSpec(**SMALL, seed=3))
    b = generate(SyntheticSpec(**SMALL, seed=3))
    c = generate(SyntheticSpec(**SMALL, seed=4))
    np.testing.assert_array_equal(a.hand_p, b.hand_p)
    np.testing.assert_array_equal(a.obj_q, b.obj_q)
    assert (a.sample_id == b.sample_id).all()
    assert np.abs(a.hand_p - c.hand_p).max() > 1e-3


def test_counts_and_ground_truth_columns(data):
    n_types = {o: len(m["grasp_types"]) for o, m in data.meta["synthetic"]["objects"].items()}
    assert len(data.objects) == 2 * len(CATEGORIES)
    assert len(data) == 40 * sum(n_types.values())
    # Table 4.1: seven grasp types on the spray bottle, one on the ball.
    assert n_types["spray_bottle_1"] == 7 and n_types["ball_1"] == 1 and n_types["mug_1"] == 2
    for obj in data.objects:
        rows = data.rows_of(obj)
        assert len(set(data.category[rows])) == 1
        assert len(set(data.grasp_label[rows])) == n_types[obj]


def test_sensor_frames_differ_between_objects(data):
    qs = torch.tensor([m["sensor_in_canonical"]["q"] for m in data.meta["synthetic"]["objects"].values()])
    angles = G.quat_angle(qs[:, None], qs[None])
    off_diag = angles[~torch.eye(len(qs), dtype=bool)]
    assert off_diag.min() > np.radians(1.0)


@pytest.fixture(scope="module")
def extra():
    """The harder structures: nested (jar in jug), shared top (kettle, mug), objects 0.4 to 2.5 times their size."""
    return generate(SyntheticSpec(categories=[*EXTRA_CATEGORIES, "mug"], size_spread=2.5, seed=5, **SMALL))


@pytest.mark.parametrize("which", ["data", "extra"])
def test_symmetric_types_spread_about_axis_unidirectional_compact(which, request):
    data = request.getfixturevalue(which)
    checked = {"girdle": 0, "watson": 0}
    for obj in data.objects:
        meta = data.meta["synthetic"]["objects"][obj]["grasp_types"]
        rows = data.rows_of(obj)
        for label, gt in meta.items():
            sel = rows[data.grasp_label[rows] == label]
            p, q = to_canonical(data, sel, obj)
            if gt["symmetric"]:
                axis = torch.tensor(gt["axis"], dtype=p.dtype)
                d = p - torch.tensor(gt["axis_point"], dtype=p.dtype)
                radial = d - (d @ axis)[:, None] * axis
                # Wrist positions circle the axis: a spread of angles about it, ~constant radius.
                e1 = torch.linalg.svd(radial - radial.mean(0)).Vh[0]
                e2 = torch.linalg.cross(axis, e1)
                ang = torch.atan2(radial @ e2, radial @ e1)
                resultant = torch.stack([ang.cos().mean(), ang.sin().mean()]).norm()
                assert resultant < 0.5, (obj, label)
                scale = data.meta["synthetic"]["objects"][obj]["params"].get("scale", 1.0)
                assert radial.norm(dim=1).std() < 0.02 * scale, (obj, label)
                # The hand's approach axis always points at the symmetry axis (the same
                # point after the hand turns), so orientations are spread, not clustered.
                spread = G.quat_angle(q[:, None], q[None]).max()
                assert spread > np.radians(120), (obj, label)
                checked["girdle"] += 1
            else:
                scale = data.meta["synthetic"]["objects"][obj]["params"].get("scale", 1.0)
                assert (p - p.mean(0)).norm(dim=1).median() < 0.03 * max(scale, 1.0), (obj, label)
                # 7 degrees per axis-angle component: median angle to the mean about 11 degrees.
                qm, _ = G.mean_orientation(q)
                assert G.quat_angle(q, qm).median() < np.radians(20), (obj, label)
                checked["watson"] += 1
    assert checked["girdle"] > 4 and checked["watson"] > 4


def test_nested_and_shared_categories(extra):
    types = {c: set(extra.grasp_label[extra.category == c]) for c in (*EXTRA_CATEGORIES, "mug")}
    assert types["jar"] < types["jug"] and types["mug"] < types["jug"]  # nested: a proper subset
    assert types["kettle"] & types["mug"] == {"top"} and types["kettle"] - types["mug"]  # one shared type


def test_size_spread_scales_whole_objects():
    """With a spread the object is the category's own draw times one factor; without, nothing changes."""
    for cat in CATEGORIES + EXTRA_CATEGORIES:
        a = make_object(cat, np.random.default_rng(7))
        b = make_object(cat, np.random.default_rng(7), size_spread=3.0)
        s = b.params.pop("scale")
        assert 1 / 3 <= s <= 3
        for k, v in a.params.items():  # lengths scale, the glass's taper (a ratio) does not
            assert b.params[k] == pytest.approx(v if k == "taper" else s * v, rel=4 * np.finfo(float).eps)
        for ta, tb in zip(a.grasp_types, b.grasp_types, strict=True):
            np.testing.assert_allclose(tb.centre, s * ta.centre, rtol=4 * np.finfo(float).eps, atol=1e-300)
            assert tb.reach == pytest.approx(s * ta.reach) and np.array_equal(tb.approach, ta.approach)
        for pa, pb in zip(a.parts, b.parts, strict=True):
            for key in ("radii", "heights", "size", "radius", "centre", "start", "end", "tube"):
                if key in pa:
                    np.testing.assert_allclose(pb[key], s * np.asarray(pa[key]), rtol=4 * np.finfo(float).eps)
    # The default data set's digest (its cache key and name) is the one it had before the option existed.
    # the default set's cache key (poses only: as before images were part of the spec)
    assert SyntheticSpec(views_per_type=0).digest() == SyntheticSpec(size_spread=1.0, views_per_type=0).digest() \
        == "f19ab90a7996781c"
    assert SyntheticSpec(size_spread=2.0).digest() != SyntheticSpec().digest()
    with pytest.raises(ValueError, match="size_spread"):
        SyntheticSpec(size_spread=0.5).validate()


def test_grasp_centre_is_fixed_under_the_turn(data):
    # Palmer-Fagg: wrist + R(q) (0, 0, reach) is the grasp centre, the same for every sample.
    obj = "glass_1"
    meta = data.meta["synthetic"]["objects"][obj]["grasp_types"]["side"]
    rows = data.rows_of(obj)
    sel = rows[data.grasp_label[rows] == "side"]
    p, q = to_canonical(data, sel, obj)
    centre = p + G.quat_rotate(q, torch.tensor([0.0, 0.0, meta["reach"]], dtype=p.dtype))
    assert (centre - torch.tensor(meta["centre"], dtype=p.dtype)).norm(dim=1).median() < 0.025


def test_object_in_view(data):
    P = torch.as_tensor(data.camera.P_left)
    uv = G.project(P, torch.as_tensor(data.obj_p))
    w, h = data.camera.image_size
    assert (uv[:, 0] > 0).all() and (uv[:, 0] < w).all() and (uv[:, 1] > 0).all() and (uv[:, 1] < h).all()
    assert (data.obj_p[:, 2] > 0.3).all()


def test_cache_generates_once_and_detects_tampering(tmp_path):
    spec = SyntheticSpec(categories=["mug", "ball"], objects_per_category=1, samples_per_type=5, views_per_type=0)
    a = load_or_generate(spec, tmp_path)
    root = tmp_path / spec.digest()
    assert a.root == root and json.loads((root / "manifest.json").read_text())["digest"] == spec.digest()
    mtime = (root / "samples.csv").stat().st_mtime_ns
    b = load_or_generate(spec, tmp_path)
    assert (root / "samples.csv").stat().st_mtime_ns == mtime
    np.testing.assert_array_equal(a.hand_p, b.hand_p)
    other = SyntheticSpec(categories=["mug", "ball"], objects_per_category=1, samples_per_type=6, views_per_type=0)
    assert other.digest() != spec.digest()
    original = (root / "samples.csv").read_bytes()
    os.chmod(root / "samples.csv", 0o644)  # (the cache's files are read-only)
    with open(root / "samples.csv", "a") as fh:  # tampered with: the entry is generated again, whole
        fh.write("\n")
    c = load_or_generate(spec, tmp_path)
    assert (root / "samples.csv").read_bytes() == original
    np.testing.assert_array_equal(a.hand_p, c.hand_p)


def test_bad_spec():
    with pytest.raises(ValueError, match="unknown categories"):
        generate(SyntheticSpec(categories=["teapot"]))


def test_spec_with_views_renders_images_into_the_cache(tmp_path):
    plain = SyntheticSpec(categories=["mug"], objects_per_category=1, samples_per_type=5, views_per_type=0)
    # data sets without images keep the cache key they had before images were part of the spec
    assert plain.digest() == "7f94f786683dd5f7"
    spec = SyntheticSpec(categories=["mug"], objects_per_category=1, samples_per_type=5, views_per_type=2)
    assert spec.digest() != plain.digest()
    data = load_or_generate(spec, tmp_path)
    imaged = data.images["img_obj_left"] != ""
    # the samples of the two chosen protocol cells (of those this small set has), the same rows as without images
    from graspnet_affordance.synthetic.images import select_views

    assert imaged.sum() >= 1 and (imaged == select_views(generate(plain), 2, seed=0)).all()
    assert (data.hand_p == generate(plain).hand_p).all()
    for col in ("img_bg_left", "img_obj_right", "img_grasp_left"):
        for rel in data.images[col][imaged]:
            assert (data.root / rel).is_file()
    assert (data.images["img_obj_left"][~imaged] == "").all()
    with pytest.raises(ValueError, match="views_per_type"):
        SyntheticSpec(views_per_type=-1).validate()


RACER = """
import json, logging, sys, time
from pathlib import Path
logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(message)s")
from graspnet_affordance.synthetic.generator import SyntheticSpec, load_or_generate
barrier, me = Path(sys.argv[2]), sys.argv[3]
(barrier / me).touch()
while len(list(barrier.iterdir())) < 2:  # both imported: start together
    time.sleep(0.005)
spec = SyntheticSpec(categories=["mug"], objects_per_category=1, samples_per_type=10, views_per_type=2)
data = load_or_generate(spec, sys.argv[1])
print(json.dumps({"root": str(data.root), "digest": data.digest}))
"""


@pytest.mark.slow
def test_two_processes_generating_one_data_set_leave_one_intact_entry(tmp_path):
    # two jobs of a multirun asking for the same (imaged) synthetic set at the same moment
    import subprocess
    import sys

    cache, barrier = tmp_path / "cache", tmp_path / "barrier"
    barrier.mkdir()
    jobs = [subprocess.Popen([sys.executable, "-c", RACER, str(cache), str(barrier), str(k)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True) for k in range(2)]
    outs = [job.communicate(timeout=600) for job in jobs]
    for job, (_, err) in zip(jobs, outs):
        assert job.returncode == 0, err
    got = [json.loads(out.strip().splitlines()[-1]) for out, _ in outs]
    assert got[0] == got[1]
    spec = SyntheticSpec(categories=["mug"], objects_per_category=1, samples_per_type=10, views_per_type=2)
    entries = sorted(p.name for p in cache.iterdir())
    assert entries == sorted([spec.digest(), f".{spec.digest()}.lock"])  # no half-written temporary directory
    assert sum(err.count("generating synthetic data set") for _, err in outs) == 1  # the other one waited
    root = cache / spec.digest()
    stamp = (root / "samples.csv").stat().st_mtime_ns
    data = load_or_generate(spec, cache)  # intact: its manifest matches, every image is there
    assert (root / "samples.csv").stat().st_mtime_ns == stamp and data.digest == got[0]["digest"]
    for col, rels in data.images.items():
        assert all((root / r).is_file() for r in rels if r), col


def test_a_killed_generation_leaves_nothing_behind(tmp_path):
    spec = SyntheticSpec(categories=["mug"], objects_per_category=1, samples_per_type=5, views_per_type=0)
    stale = tmp_path / f".{spec.digest()}.k1ll3d"  # the temporary directory of a generation that was killed
    (stale / "images").mkdir(parents=True)
    (stale / "samples.csv").write_text("sample_id\n")
    load_or_generate(spec, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([spec.digest(), f".{spec.digest()}.lock"])


def test_views_that_no_sample_falls_in_are_a_clear_error(tmp_path):
    spec = SyntheticSpec(categories=["jar"], objects_per_category=1, samples_per_type=8, views_per_type=1, seed=3)
    with pytest.raises(ValueError, match="no sample lies in the chosen views"):
        write_synthetic(spec, tmp_path / "d", progress=False)
