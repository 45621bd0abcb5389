"""Format v1: round trip and every validation the spec lists."""

import csv
import shutil

import cv2
import numpy as np
import pytest
import yaml

from graspnet_affordance.data.format import DatasetFormatError, GraspDataset, read_dataset, write_dataset
from graspnet_affordance.synthetic.generator import stereo_rig


def small_dataset(n=6, seed=0) -> GraspDataset:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return GraspDataset(
        root=None, name="tiny", units="metres",
        sample_id=np.array([f"s{i}" for i in range(n)]), object_id=np.array(["a", "a", "a", "b", "b", "b"][:n]),
        hand_p=rng.normal(size=(n, 3)), hand_q=q, category=np.array(["x"] * n), grasp_label=np.array(["g"] * n),
        camera=stereo_rig(), extra_columns={"note": np.array([f"n{i}" for i in range(n)])},
    )


@pytest.fixture
def written(tmp_path):
    root = tmp_path / "set"
    write_dataset(small_dataset(), root)
    return root


def edit_csv(root, fn):
    path = root / "samples.csv"
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    rows = fn(rows)
    with open(path, "w", newline="") as fh:
        csv.writer(fh).writerows(rows)


def set_cell(root, row, column, value):
    def fn(rows):
        rows[row + 1][rows[0].index(column)] = value
        return rows

    edit_csv(root, fn)


def test_round_trip_is_exact(written):
    ref = small_dataset()
    got = read_dataset(written)
    assert (got.sample_id == ref.sample_id).all() and (got.object_id == ref.object_id).all()
    np.testing.assert_array_equal(got.hand_p, ref.hand_p)
    np.testing.assert_allclose(got.hand_q, ref.hand_q, rtol=0, atol=1e-15)
    assert (got.category == ref.category).all() and (got.grasp_label == ref.grasp_label).all()
    np.testing.assert_array_equal(got.camera.P_right, ref.camera.P_right)
    assert got.camera.image_size == (320, 240)
    assert (got.extra_columns["note"] == ref.extra_columns["note"]).all()
    assert got.obj_p is None and got.images == {}
    assert got.objects == ["a", "b"]


def test_column_order_free_and_optional_absent(written):
    def fn(rows):
        keep = [i for i, c in enumerate(rows[0]) if c not in ("category", "grasp_label", "note")]
        rows = [[r[i] for i in keep] for r in rows]
        return [list(reversed(r)) for r in rows]

    edit_csv(written, fn)
    got = read_dataset(written)
    assert got.category is None and got.grasp_label is None
    np.testing.assert_array_equal(got.hand_p, small_dataset().hand_p)


def test_quaternion_renormalised_within_tolerance(written):
    q = small_dataset().hand_q[2] * (1 + 5e-4)
    for c, v in zip(("hand_qw", "hand_qx", "hand_qy", "hand_qz"), q):
        set_cell(written, 2, c, repr(float(v)))
    got = read_dataset(written)
    assert abs(np.linalg.norm(got.hand_q[2]) - 1) < 1e-12


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda r: set_cell(r, 1, "hand_px", "abc"), r"row sample_id='s1', column 'hand_px': not a number"),
        (lambda r: set_cell(r, 3, "hand_qy", "nan"), r"row sample_id='s3', column 'hand_qy': not a finite"),
        (lambda r: set_cell(r, 0, "hand_pz", "inf"), r"column 'hand_pz': not a finite"),
        (lambda r: set_cell(r, 4, "hand_pz", ""), r"row sample_id='s4', column 'hand_pz': empty cell"),
        (lambda r: set_cell(r, 2, "hand_qw", "7"), r"row sample_id='s2'.*quaternion norm"),
        (lambda r: set_cell(r, 5, "sample_id", "s1"), r"row sample_id='s1', column 'sample_id': duplicate"),
        (lambda r: set_cell(r, 5, "object_id", ""), r"row sample_id='s5', column 'object_id'"),
    ],
)
def test_cell_errors_name_file_row_column(written, mutate, match):
    mutate(written)
    with pytest.raises(DatasetFormatError, match=match) as err:
        read_dataset(written)
    assert "samples.csv" in str(err.value)


@pytest.mark.parametrize("column", ["sample_id", "object_id", "hand_px", "hand_qz"])
def test_missing_required_column(written, column):
    def fn(rows):
        i = rows[0].index(column)
        return [r[:i] + r[i + 1:] for r in rows]

    edit_csv(written, fn)
    with pytest.raises(DatasetFormatError, match=f"column '{column}': missing required column"):
        read_dataset(written)


@pytest.mark.parametrize(
    "change, match",
    [
        ({"format": "graspnet-affordance/v2"}, "format must be"),
        ({"units": "millimetres"}, "units must be 'metres'"),
        ({"camera": {"image_size": [320, 240], "P_left": [[1, 0, 0]], "P_right": [[1]]}}, "3x4"),
    ],
)
def test_yaml_errors(written, change, match):
    meta = yaml.safe_load((written / "dataset.yaml").read_text())
    meta.update(change)
    (written / "dataset.yaml").write_text(yaml.safe_dump(meta))
    with pytest.raises(DatasetFormatError, match=match):
        read_dataset(written)


def test_missing_files(tmp_path, written):
    with pytest.raises(DatasetFormatError, match="does not exist"):
        read_dataset(tmp_path / "nowhere")
    (written / "samples.csv").unlink()
    with pytest.raises(DatasetFormatError, match="samples.csv: file not found"):
        read_dataset(written)
    shutil.rmtree(written)
    written.mkdir()
    with pytest.raises(DatasetFormatError, match="dataset.yaml: file not found"):
        read_dataset(written)


def with_images(root, left_size=(320, 240), right_size=(320, 240), right_path=None):
    (root / "images").mkdir(exist_ok=True)
    cv2.imwrite(str(root / "images" / "l.png"), np.zeros(left_size[::-1] + (3,), np.uint8))
    cv2.imwrite(str(root / "images" / "r.png"), np.zeros(right_size[::-1] + (3,), np.uint8))

    def fn(rows):
        rows[0] += ["img_obj_left", "img_obj_right"]
        for r in rows[1:]:
            r += ["images/l.png", right_path or "images/r.png"]
        return rows

    edit_csv(root, fn)


def test_images_valid(written):
    with_images(written)
    got = read_dataset(written)
    assert got.images["img_obj_left"][0] == "images/l.png"
    assert got.image_path("img_obj_right", 0).is_file()


def test_image_missing(written):
    with_images(written, right_path="images/none.png")
    with pytest.raises(DatasetFormatError, match="column 'img_obj_right': image file does not exist"):
        read_dataset(written)


def test_image_escape_rejected(written, tmp_path):
    cv2.imwrite(str(tmp_path / "outside.png"), np.zeros((24, 32, 3), np.uint8))
    with_images(written, right_path="../outside.png")
    with pytest.raises(DatasetFormatError, match="escapes the data root"):
        read_dataset(written)


def test_a_linked_image_folder_is_that_folder(written, tmp_path):
    """A symbolic link inside the root may point anywhere (a large image folder linked in), as long as it resolves
    to readable files; a path that climbs out with .. or is absolute stays refused, and so does a dangling link."""
    import os
    import shutil

    with_images(written)
    shutil.move(written / "images", tmp_path / "elsewhere")
    os.symlink(tmp_path / "elsewhere", written / "images")
    got = read_dataset(written)
    assert got.image_path("img_obj_right", 0).resolve() == (tmp_path / "elsewhere" / "r.png").resolve()
    os.symlink(tmp_path / "gone.png", tmp_path / "elsewhere" / "dangling.png")
    edit_csv(written, lambda rows: [rows[0]] + [r[:-1] + ["images/dangling.png"] for r in rows[1:]])
    with pytest.raises(DatasetFormatError, match="image file does not exist: 'images/dangling.png'"):
        read_dataset(written)
    for bad in ("images/../../elsewhere/r.png", str(tmp_path / "elsewhere" / "r.png")):
        edit_csv(written, lambda rows, bad=bad: [rows[0]] + [r[:-1] + [bad] for r in rows[1:]])
        with pytest.raises(DatasetFormatError, match="escapes the data root|must be relative"):
            read_dataset(written)


def test_a_file_as_the_data_root_is_not_a_directory(tmp_path):
    (tmp_path / "file").write_text("x\n")
    with pytest.raises(DatasetFormatError, match="is not a directory"):
        read_dataset(tmp_path / "file")


def test_stereo_sizes_disagree(written):
    with_images(written, right_size=(400, 240))
    with pytest.raises(DatasetFormatError, match=r"row sample_id='s0', column 'img_obj_right': stereo pair sizes"):
        read_dataset(written)


# Inputs that once escaped as tracebacks or loaded wrongly; each now fails with one line naming the file.
def _replace_bytes(root, name, fn):
    (root / name).write_bytes(fn((root / name).read_bytes()))


@pytest.mark.parametrize(
    "name, fn, match",
    [
        ("samples.csv", lambda b: b[:40] + b"\xff\xfe" + b[40:], r"samples.csv: not UTF-8 text: byte 0xff at offset 4"),
        ("samples.csv", lambda b: b.decode().encode("utf-16"), r"samples.csv: not a text file: NUL .*UTF-16"),
        ("samples.csv", lambda b: b[:60] + b"\x00" + b[60:], r"samples.csv: not a text file: NUL byte at offset 60"),
        ("dataset.yaml", lambda b: b.replace(b"tiny", b"t\xe9"), r"dataset.yaml: not UTF-8 text"),
        ("dataset.yaml", lambda b: b + b"when: 2001-02-30\n", r"dataset.yaml: not valid YAML: day is out of range"),
        ("dataset.yaml", lambda b: b + b"extra: !!int abc\n", r"dataset.yaml: not valid YAML"),
        ("dataset.yaml", lambda b: b + b"extra: " + b"[" * 20000 + b"]" * 20000 + b"\n", r"nested too deeply"),
        ("dataset.yaml", lambda b: b.replace(b"name: tiny", b"name:"), r"column 'name': name must be a non-empty"),
        ("samples.csv", lambda b: b.replace(b"n3", b"n" * 200_000), r"samples.csv: not valid CSV near line 5"),
    ],
)
def test_undecodable_files(written, name, fn, match):
    _replace_bytes(written, name, fn)
    with pytest.raises(DatasetFormatError, match=match) as err:
        read_dataset(written)
    assert "\n" not in str(err.value)


def test_byte_order_mark_and_crlf_are_read(written):
    _replace_bytes(written, "samples.csv", lambda b: b"\xef\xbb\xbf" + b.replace(b"\n", b"\r\n"))
    _replace_bytes(written, "dataset.yaml", lambda b: b"\xef\xbb\xbf" + b)
    got = read_dataset(written)
    np.testing.assert_array_equal(got.hand_p, small_dataset().hand_p)
    assert got.name == "tiny"


@pytest.mark.parametrize("extra, match", [(1, r"line 3 has more cells \(13\) than the header \(12\)"),
                                          (-1, r"line 3 has fewer cells \(11\)")])
def test_ragged_rows(written, extra, match):
    edit_csv(written, lambda rows: [r + ["x"] * extra if k == 2 and extra > 0 else (r[:extra] if k == 2 else r)
                                    for k, r in enumerate(rows)])
    with pytest.raises(DatasetFormatError, match=r"row sample_id='s1'.*" + match):
        read_dataset(written)


def test_positions_beyond_a_kilometre_rejected(written):
    set_cell(written, 2, "hand_py", "1e39")  # finite in float64, inf in float32
    with pytest.raises(DatasetFormatError, match=r"row sample_id='s2', column 'hand_py': '1e39' is out of range"):
        read_dataset(written)


def test_huge_quaternion_rejected_without_warnings(written, recwarn):
    set_cell(written, 1, "hand_qw", "1e300")
    with pytest.raises(DatasetFormatError, match="quaternion norm inf"):
        read_dataset(written)
    assert not recwarn.list


def test_camera_matrix_entry_beyond_float_range(written):
    meta = yaml.safe_load((written / "dataset.yaml").read_text())
    meta["camera"]["P_left"][0][0] = 10**400
    (written / "dataset.yaml").write_text(yaml.safe_dump(meta))
    with pytest.raises(DatasetFormatError, match=r"column 'camera.P_left': must be a 3x4 matrix of numbers"):
        read_dataset(written)


def test_object_position_partly_given(written):
    def fn(rows):
        add = ["obj_px", "obj_py", "obj_pz", "obj_qw", "obj_qx", "obj_qy", "obj_qz"]
        rows[0] += add
        for r in rows[1:]:
            r += ["0.1", "0.2", "0.8", "1", "0", "0", "0"]
        rows[3][rows[0].index("obj_pz")] = ""
        for c in add[3:]:
            rows[3][rows[0].index(c)] = ""
        return rows

    edit_csv(written, fn)
    with pytest.raises(DatasetFormatError, match=r"row sample_id='s2', column 'obj_pz': object position partly"):
        read_dataset(written)


@pytest.mark.parametrize("rel, match", [("images/a\x00b.png", r"samples.csv: not a text file: NUL byte"),
                                        ("images/" + "a" * 300 + ".png",
                                         r"column 'img_obj_right': image path cannot be resolved")])
def test_image_paths_the_system_cannot_open(written, rel, match):
    with_images(written, right_path=rel)
    with pytest.raises(DatasetFormatError, match=match):
        read_dataset(written)


def test_cut_off_png_rejected(written):
    with_images(written)
    png = (written / "images" / "r.png").read_bytes()
    (written / "images" / "r.png").write_bytes(png[: len(png) // 2])
    with pytest.raises(DatasetFormatError, match=r"column 'img_obj_right': image cannot be decoded"):
        read_dataset(written)


def test_images_of_another_size_than_the_camera(written):
    with_images(written, left_size=(32, 24), right_size=(32, 24))
    with pytest.raises(DatasetFormatError, match=r"images are 32x24 pixels but dataset.yaml's camera.image_size is "
                                                 r"320x240"):
        read_dataset(written)


def test_digest_follows_the_content(written, tmp_path):
    a = read_dataset(written).digest
    shutil.copytree(written, tmp_path / "copy")
    assert read_dataset(tmp_path / "copy").digest == a and len(a) == 64
    set_cell(written, 0, "note", "changed")
    assert read_dataset(written).digest != a


def test_sample_mismatch_accepts_the_same_samples_and_names_the_first_difference():
    from dataclasses import replace

    from graspnet_affordance.data.format import sample_mismatch
    from graspnet_affordance.synthetic.generator import SyntheticSpec, generate

    a = generate(SyntheticSpec(categories=["mug"], objects_per_category=2, samples_per_type=3, views_per_type=0))
    flipped = replace(a, obj_q=-a.obj_q, extra_columns={}, meta={})  # q and -q: one rotation; other columns free
    assert sample_mismatch(a, flipped) is None
    moved = a.obj_p.copy()
    moved[4, 2] += 1e-6
    assert sample_mismatch(a, replace(a, obj_p=moved)) == f"row 6 ({a.sample_id[4]}): another object pose in the camera"
    ids = a.sample_id.copy()
    ids[2] = "other"
    assert sample_mismatch(a, replace(a, sample_id=ids)).startswith("row 4: sample_id 'other'")
    assert sample_mismatch(a, replace(a, camera=stereo_rig(640, 480))) == "another camera"
    assert sample_mismatch(a, replace(a, sample_id=a.sample_id[:-1])).endswith(f"not {len(a)}")
