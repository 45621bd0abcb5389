"""Format v1 under random corruption: every broken data set loads or fails with one line naming the file.

A small valid data set (4 samples, 2 objects, object poses, a camera and PNG stereo triplets for two
samples) is written by ``write_dataset``; each example corrupts one of its files and reads it back.
The only allowed outcomes are a data set that passes every check the format promises, or a
``UserError`` (``DatasetFormatError``) whose message is one line and names the corrupted file.
Corruptions that the format forbids must be rejected, and those it allows (a byte-order mark,
CRLF line ends, reordered columns, a JPEG of the right size) must load.
"""

from __future__ import annotations

import csv
import io
import os
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st

from graspnet_affordance.data.format import (
    HAND_ORIENTATION,
    HAND_POSITION,
    IMAGE_COLUMNS,
    OBJECT_ORIENTATION,
    OBJECT_POSITION,
    REQUIRED_COLUMNS,
    GraspDataset,
    read_dataset,
    write_dataset,
)
from graspnet_affordance.errors import UserError
from graspnet_affordance.synthetic.generator import stereo_rig

W, H = 16, 12  # image size of the small set (its camera says so too)
NUMERIC = HAND_POSITION + HAND_ORIENTATION + OBJECT_POSITION + OBJECT_ORIENTATION
POSE_COLUMNS = OBJECT_POSITION + OBJECT_ORIENTATION
HEADER = list(REQUIRED_COLUMNS) + ["category", "grasp_label", *POSE_COLUMNS, *IMAGE_COLUMNS, "note"]  # write_dataset's
IMAGED_ROWS = (0, 1)  # rows 2 and 3 have no images (empty cells)
FUZZ = settings(max_examples=500, deadline=None, database=None, derandomize=False,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
FUZZ_SEED = 20261217
# Text is drawn from this alphabet (CSV and YAML syntax, whitespace, controls, non-ASCII, a byte-order
# mark, an astral character) rather than all of Unicode, whose table hypothesis would build first.
ALPHABET = "abs0159.,-+eE_ :;\"'[]{}#&*!|>%@`\t\r\n\x00\x0b\x1f\u00e9\u00a0\u2028\ufeff\U0001d11e"
TRIED: dict[str, int] = {}  # corruptions tried per kind (printed by the last test with -s)


def text(max_size: int):
    return st.text(alphabet=ALPHABET, max_size=max_size)


def png(w: int = W, h: int = H, value: int = 90) -> bytes:
    return cv2.imencode(".png", np.full((h, w, 3), value, np.uint8))[1].tobytes()


def jpeg(w: int = W, h: int = H) -> bytes:
    return cv2.imencode(".jpg", np.full((h, w, 3), 120, np.uint8))[1].tobytes()


def small_set(root: Path) -> Path:
    rng = np.random.default_rng(3)
    n = 4
    q = rng.normal(size=(n, 4))
    oq = rng.normal(size=(n, 4))
    images = {}
    for col in IMAGE_COLUMNS:
        images[col] = np.array([f"images/{col}_{i}.png" if i in IMAGED_ROWS else "" for i in range(n)])
        for i in IMAGED_ROWS:
            (root / "images").mkdir(parents=True, exist_ok=True)
            (root / images[col][i]).write_bytes(png(value=20 * i + len(col)))
    data = GraspDataset(
        root=None, name="fuzz", units="metres", sample_id=np.array([f"s{i}" for i in range(n)]),
        object_id=np.array(["a", "a", "b", "b"]), hand_p=rng.normal(0, 0.1, (n, 3)),
        hand_q=q / np.linalg.norm(q, axis=1, keepdims=True), category=np.array(["x", "x", "y", "y"]),
        grasp_label=np.array(["g", "h", "g", "g"]), obj_p=rng.normal(0, 0.1, (n, 3)) + [0, 0, 0.8],
        obj_q=oq / np.linalg.norm(oq, axis=1, keepdims=True), images=images, camera=stereo_rig(W, H),
        extra_columns={"note": np.array(["n0", "", "n2", "n3"])},
    )
    write_dataset(data, root)
    return root


@pytest.fixture(scope="module")
def template(tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("fuzz")
    root = small_set(base / "template")
    read_dataset(root)  # the uncorrupted set is valid
    (base / "outside.png").write_bytes(png())  # a real image outside every data root
    return root


@dataclass
class Corruption:
    """One change to a data set directory; ``must_fail`` / ``must_load`` where the format decides."""

    file: str  # the file changed (relative to the root), named by any error
    kind: str
    apply: Callable[[Path], None]
    must_fail: bool = False
    must_load: bool = False

    def __repr__(self) -> str:
        return f"Corruption({self.file!r}, {self.kind!r}, must_fail={self.must_fail}, must_load={self.must_load})"


# --- samples.csv ------------------------------------------------------------------------------------------

def read_rows(root: Path) -> list[list[str]]:
    with open(root / "samples.csv", newline="", encoding="utf-8") as fh:
        return list(csv.reader(fh))


def write_rows(root: Path, rows, terminator: str = "\n") -> None:
    buf = io.StringIO()
    csv.writer(buf, lineterminator=terminator).writerows(rows)
    (root / "samples.csv").write_bytes(buf.getvalue().encode("utf-8"))


def rows_edit(kind: str, fn, must_fail=False, must_load=False) -> Corruption:
    return Corruption("samples.csv", kind, lambda root: write_rows(root, fn(read_rows(root))), must_fail, must_load)


NON_FINITE = st.sampled_from(["nan", "NaN", "-nan", "inf", "-inf", "Infinity", "1e309", "-1e999", "9" * 400])
ODD_NUMBERS = st.one_of(
    st.sampled_from(["1e308", "-1e308", "1e39", "-3.4e38", "1e3", "-0", "-1", "-1e-320", "1e-400", "0x1A", "1_0",
                     "\uff11", "+.5", "1e", "--1", "", " ", "1,5", "0.1.2", "\u0663", "1 2", "1e-3\t"]),
    st.floats().map(repr), st.integers(-10**30, 10**30).map(str), text(max_size=8),
)


@st.composite
def numeric_cells(draw):
    """Every numeric column: non-finite or huge values must fail, other odd values may load."""
    col = draw(st.sampled_from(NUMERIC))
    rows = draw(st.sets(st.integers(0, 3), min_size=1))
    bad = draw(st.booleans())
    value = draw(NON_FINITE if bad else ODD_NUMBERS)

    def fn(table):
        j = table[0].index(col)
        for i in rows:
            table[i + 1][j] = value
        return table

    return rows_edit(f"number {col}", fn, must_fail=bad)


@st.composite
def columns(draw):
    header = HEADER
    col = draw(st.sampled_from(header))
    op = draw(st.sampled_from(["drop", "duplicate", "rename", "reorder"]))
    if op == "drop":
        def fn(t):
            j = t[0].index(col)
            return [r[:j] + r[j + 1:] for r in t]

        return rows_edit("drop column", fn, must_fail=col in REQUIRED_COLUMNS or col in POSE_COLUMNS)
    if op == "duplicate":
        same = draw(st.booleans())
        pad = draw(st.sampled_from(["", " "]))

        def fn(t):
            j = t[0].index(col)
            return [r + ([pad + r[j]] if k == 0 else [r[j] if same else "x"]) for k, r in enumerate(t)]

        return rows_edit("duplicate column", fn, must_fail=True)
    if op == "rename":
        new = draw(text(max_size=12))

        def fn(t):
            t[0][t[0].index(col)] = new
            return t

        gone = col in REQUIRED_COLUMNS + POSE_COLUMNS and new.strip() != col
        return rows_edit("rename column", fn, must_fail=gone or (new.strip() in header and new.strip() != col))
    order = draw(st.permutations(range(len(header))))
    return rows_edit("reorder columns", lambda t: [[r[j] for j in order] for r in t], must_load=True)


@st.composite
def ragged(draw):
    row = draw(st.integers(1, 4))
    if draw(st.booleans()):
        extra = draw(st.lists(text(max_size=5), min_size=1, max_size=3))

        def fn(t):
            t[row] = t[row] + extra
            return t

        return rows_edit("row with more cells", fn, must_fail=True)
    k = draw(st.integers(1, 5))

    def fn(t):
        t[row] = t[row][:-k]
        return t

    return rows_edit("row with fewer cells", fn, must_fail=True)


@st.composite
def rows_ops(draw):
    op = draw(st.sampled_from(["duplicate row", "no rows", "no header", "blank lines", "crlf", "quoted newline",
                               "empty id", "empty pose cells"]))
    if op == "empty pose cells":  # an object pose is all seven cells or none
        row = draw(st.integers(1, 4))
        cols = draw(st.sets(st.sampled_from(POSE_COLUMNS), min_size=1))

        def fn(t):
            for c in cols:
                t[row][t[0].index(c)] = ""
            return t

        everything = len(cols) == len(POSE_COLUMNS)
        return rows_edit(op, fn, must_fail=not everything, must_load=everything)
    if op == "duplicate row":
        i = draw(st.integers(1, 4))
        return rows_edit(op, lambda t: t + [list(t[i])], must_fail=True)
    if op == "no rows":
        return rows_edit(op, lambda t: t[:1], must_fail=True)
    if op == "no header":
        return rows_edit(op, lambda t: t[1:], must_fail=True)
    if op == "blank lines":
        return rows_edit(op, lambda t: [t[0], [], *t[1:3], [], *t[3:]], must_load=True)
    if op == "crlf":
        return Corruption("samples.csv", op, lambda root: write_rows(root, read_rows(root), "\r\n"), must_load=True)
    if op == "quoted newline":
        col = draw(st.sampled_from(["sample_id", "note", "category"]))

        def fn(t):
            t[2][t[0].index(col)] += "\nmore"
            return t

        return rows_edit(op, fn, must_load=True)
    col = draw(st.sampled_from(["sample_id", "object_id"]))

    def fn(t):
        t[3][t[0].index(col)] = " "
        return t

    return rows_edit(op, fn, must_fail=True)


# --- image references -------------------------------------------------------------------------------------

def _image_ref(choice: str, col: str, row: int, both: bool) -> Corruption:
    partner = col.replace("_left", "_right") if col.endswith("_left") else col.replace("_right", "_left")

    def apply(root: Path):
        images = root / "images"
        if choice == "missing":
            rel = "images/none.png"
        elif choice == "empty reference":
            rel = ""
        elif choice == "directory":
            rel = "images"
        elif choice == "escape":
            rel = "../outside.png"
        elif choice == "absolute":
            rel = str(root.parent / "outside.png")
        elif choice == "symlink out":  # a link to a file that is not there (a link to a readable image is fine)
            os.symlink(root.parent / "outside.png", images / "link.png")
            rel = "images/link.png"
        elif choice == "nul":
            rel = "images/a\x00b.png"
        elif choice == "long name":
            rel = "images/" + "a" * 300 + ".png"
        elif choice == "text file":
            (images / "notes.png").write_text("not an image\n")
            rel = "images/notes.png"
        elif choice == "empty file":
            (images / "empty.png").write_bytes(b"")
            rel = "images/empty.png"
        elif choice == "cut-off png":
            (images / "cut.png").write_bytes(png()[:-20])
            rel = "images/cut.png"
        elif choice == "png header only":
            (images / "head.png").write_bytes(png()[:33])
            rel = "images/head.png"
        elif choice == "wrong size":
            (images / "big.png").write_bytes(png(W + 4, H))
            rel = "images/big.png"
        elif choice == "jpeg":
            (images / "photo.jpg").write_bytes(jpeg())
            rel = "images/photo.jpg"
        else:
            raise AssertionError(choice)

        def fn(t):
            for c in (col, partner) if both else (col,):
                t[row + 1][t[0].index(c)] = rel
            return t

        write_rows(root, fn(read_rows(root)))

    imaged = row in IMAGED_ROWS
    if choice == "jpeg":  # a JPEG of the camera's size is an image like any other
        return Corruption("samples.csv", f"image {choice}", apply, must_load=imaged or both,
                          must_fail=not (imaged or both))
    if choice == "empty reference":  # fine where the row has no images or both of the pair go
        return Corruption("samples.csv", f"image {choice}", apply, must_fail=imaged and not both,
                          must_load=both or not imaged)
    # a partner left empty in a row without images is also an error: the pair has one image
    return Corruption("samples.csv", f"image {choice}", apply, must_fail=True)


IMAGE_CHOICES = ["missing", "empty reference", "directory", "escape", "absolute", "symlink out", "nul", "long name",
                 "text file", "empty file", "cut-off png", "png header only", "wrong size", "jpeg"]


@st.composite
def image_refs(draw):
    return _image_ref(draw(st.sampled_from(IMAGE_CHOICES)), draw(st.sampled_from(IMAGE_COLUMNS)),
                      draw(st.integers(0, 3)), draw(st.booleans()))


# --- bytes, encodings, truncation (either file) ----------------------------------------------------------

def _bytes_edit(file: str, kind: str, fn, must_fail=False, must_load=False) -> Corruption:
    def apply(root: Path):
        path = root / file
        path.write_bytes(fn(path.read_bytes()))

    return Corruption(file, kind, apply, must_fail, must_load)


@st.composite
def raw_bytes(draw, file: str):
    op = draw(st.sampled_from(["truncate", "encoding", "bom", "binary", "insert bytes", "overwrite bytes", "nul",
                               "latin-1"]))
    if op == "truncate":
        frac = draw(st.floats(0, 1))
        return _bytes_edit(file, op, lambda b: b[: int(frac * len(b))], must_fail=frac == 0)
    if op == "encoding":
        codec = draw(st.sampled_from(["utf-16", "utf-16-le", "utf-16-be", "utf-32"]))
        return _bytes_edit(file, f"{op} {codec}", lambda b: b.decode("utf-8").encode(codec), must_fail=True)
    if op == "bom":
        return _bytes_edit(file, op, lambda b: b"\xef\xbb\xbf" + b, must_load=True)
    if op == "binary":
        junk = draw(st.binary(min_size=1, max_size=200))
        return _bytes_edit(file, op, lambda b: junk, must_fail=b"\x00" in junk)
    if op == "nul":
        at = draw(st.floats(0, 1))
        return _bytes_edit(file, op, lambda b: b[: int(at * len(b))] + b"\x00" + b[int(at * len(b)):], must_fail=True)
    if op == "latin-1":  # a non-ASCII name saved in Latin-1: not UTF-8
        return _bytes_edit(file, op, lambda b: b.replace(b"fuzz" if file == "dataset.yaml" else b"n2", b"\xe9t\xe9",
                                                          1), must_fail=True)
    junk = draw(st.binary(min_size=1, max_size=16))
    at = draw(st.floats(0, 1))
    if op == "insert bytes":
        return _bytes_edit(file, op, lambda b: b[: int(at * len(b))] + junk + b[int(at * len(b)):])
    return _bytes_edit(file, op, lambda b: b[: int(at * len(b))] + junk + b[int(at * len(b)) + len(junk):])


# --- dataset.yaml ----------------------------------------------------------------------------------------

YAML_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | text(max_size=10),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(text(max_size=5), inner, max_size=3),
    max_leaves=12,
)


def yaml_edit(kind: str, fn, must_fail=False, must_load=False) -> Corruption:
    def apply(root: Path):
        path = root / "dataset.yaml"
        meta = yaml.safe_load(path.read_text())
        path.write_text(yaml.safe_dump(fn(meta), sort_keys=False))

    return Corruption("dataset.yaml", kind, apply, must_fail, must_load)


def _text_edit(kind: str, fn, must_fail=False, must_load=False) -> Corruption:
    return _bytes_edit("dataset.yaml", kind, lambda b: fn(b.decode()).encode(), must_fail, must_load)


@st.composite
def yaml_ops(draw):
    op = draw(st.sampled_from(["drop key", "set key", "image_size", "P entry", "P shape", "top level", "tag",
                               "bad date", "deep nesting", "syntax", "duplicate key"]))
    if op == "drop key":
        key = draw(st.sampled_from(["format", "name", "units", "camera", "camera.image_size", "camera.P_left",
                                    "camera.P_right"]))

        def fn(m):
            if key.startswith("camera."):
                m["camera"].pop(key.partition(".")[2])
            else:
                m.pop(key)
            return m

        return yaml_edit(f"{op} {key}", fn, must_fail=key != "camera", must_load=key == "camera")
    if op == "set key":
        key = draw(st.sampled_from(["format", "name", "units", "camera", "extra"]))
        value = draw(YAML_VALUES)

        def fn(m):
            m[key] = value
            return m

        fail = (key == "format" and value != "graspnet-affordance/v1") or (key == "units" and value != "metres") or (
            key == "name" and (value is None or isinstance(value, (bool, list, dict)) or not str(value).strip()))
        return yaml_edit(f"{op} {key}", fn, must_fail=fail or key == "camera", must_load=key == "extra")
    if op == "image_size":
        size = draw(st.sampled_from([[0, H], [-W, H], [W * 2, H], [W], [W, H, 3], [True, H], ["16", "12"],
                                     [16.0, 12.0], [10**40, H], None, "16x12", [[W], [H]]]))
        return yaml_edit(op, lambda m: {**m, "camera": {**m["camera"], "image_size": size}}, must_fail=True)
    if op == "P entry":
        key = draw(st.sampled_from(["P_left", "P_right"]))
        i, j = draw(st.integers(0, 2)), draw(st.integers(0, 3))
        bad = draw(st.booleans())
        value = draw(st.sampled_from([float("nan"), float("inf"), -float("inf"), 10**400, "abc", None, [1, 2]]) if bad
                     else st.sampled_from([1e300, -1e300, 0.0, -5, 10**20]))

        def fn(m):
            m["camera"][key][i][j] = value
            return m

        return yaml_edit(op, fn, must_fail=bad)
    if op == "P shape":
        key = draw(st.sampled_from(["P_left", "P_right"]))
        cut = draw(st.sampled_from(["row", "cell", "extra row", "scalar"]))

        def fn(m):
            P = m["camera"][key]
            m["camera"][key] = {"row": P[:2], "cell": [P[0][:3], *P[1:]], "extra row": P + [[0, 0, 0, 1]],
                                "scalar": 1.0}[cut]
            return m

        return yaml_edit(op, fn, must_fail=True)
    if op == "top level":
        text = draw(st.sampled_from(["- a\n- b\n", "just text\n", "42\n", "", "~\n"]))
        return _text_edit(op, lambda _: text, must_fail=True)
    if op == "tag":
        tag = draw(st.sampled_from(["!!python/object/apply:os.system ['true']", "!!binary xyz", "!!int abc",
                                    "!!omap [1]", "!custom 3"]))
        return _text_edit(op, lambda t: t + f"extra: {tag}\n", must_fail=True)
    if op == "bad date":
        return _text_edit(op, lambda t: t + "recorded: 2001-02-30\n", must_fail=True)
    if op == "deep nesting":
        n = draw(st.integers(1, 20000))
        return _text_edit(op, lambda t: t + "extra: " + "[" * n + "]" * n + "\n", must_fail=n > 5000,
                          must_load=n < 50)
    if op == "syntax":
        junk = draw(st.sampled_from(["\tbad: tab\n", "a: [1, 2\n", "a: {b\n", "  - x\n", ": \n", "a: 'open\n",
                                     "*alias\n", "? [1]\n: 2\n"]))
        return _text_edit(op, lambda t: t + junk)
    return _text_edit(op, lambda t: t + "name: other\n")


def corruptions():
    return st.one_of(numeric_cells(), columns(), ragged(), rows_ops(), image_refs(), raw_bytes("samples.csv"),
                     raw_bytes("dataset.yaml"), yaml_ops())


# --- the check --------------------------------------------------------------------------------------------

def assert_valid(data: GraspDataset, root: Path) -> None:
    """What a loaded data set promises (docs/dataset-format.md)."""
    n = len(data)
    assert n >= 1 and len(set(data.sample_id.tolist())) == n and all(s.strip() for s in data.sample_id)
    assert all(o.strip() for o in data.object_id)
    assert np.isfinite(data.hand_p).all() and (np.abs(data.hand_p) <= 1e3).all()
    assert np.allclose(np.linalg.norm(data.hand_q, axis=1), 1, atol=1e-9)
    if data.obj_p is not None:
        given_p = np.isfinite(data.obj_p).all(1)
        assert (given_p == np.isfinite(data.obj_q).all(1)).all()
        assert (np.isnan(data.obj_p[~given_p]).all() and np.isnan(data.obj_q[~given_p]).all())
        assert np.allclose(np.linalg.norm(data.obj_q[given_p], axis=1), 1, atol=1e-9)
    if data.camera is not None:
        w, h = data.camera.image_size
        assert isinstance(w, int) and isinstance(h, int) and w > 0 and h > 0
        assert np.isfinite(data.camera.P_left).all() and data.camera.P_right.shape == (3, 4)
    for kind in ("bg", "obj", "grasp"):
        left, right = data.images.get(f"img_{kind}_left"), data.images.get(f"img_{kind}_right")
        if left is None or right is None:
            continue
        for a, b in zip(left, right):
            assert bool(a) == bool(b)
    for rels in data.images.values():
        for rel in rels:
            if not rel:
                continue
            path = (root / rel).resolve()
            assert path.is_relative_to(root.resolve()) and path.is_file()
            img = cv2.imread(str(path))
            assert img is not None
            if data.camera is not None:
                assert (img.shape[1], img.shape[0]) == tuple(data.camera.image_size)


def check(corruption: Corruption, template: Path) -> str:
    TRIED[corruption.kind] = TRIED.get(corruption.kind, 0) + 1
    with tempfile.TemporaryDirectory(dir=template.parent) as tmp:
        root = Path(tmp) / "set"
        shutil.copytree(template, root, symlinks=True)
        corruption.apply(root)
        try:
            data = read_dataset(root)
        except UserError as err:  # DatasetFormatError is one
            msg = str(err)
            assert "\n" not in msg and "\r" not in msg, msg
            assert corruption.file in msg, msg
            assert not corruption.must_load, msg
            return "rejected"
        assert not corruption.must_fail, "loaded"
        assert_valid(data, root)
        return "loaded"


@pytest.mark.filterwarnings("error")  # a warning on stderr is as much an escape as a traceback
@seed(FUZZ_SEED)
@FUZZ
@given(corruption=corruptions())
def test_corrupted_data_set_loads_or_fails_with_one_line(template, corruption):
    check(corruption, template)


@pytest.mark.filterwarnings("error")
@seed(FUZZ_SEED + 1)
@settings(FUZZ, max_examples=200)
@given(corruption=st.one_of(image_refs(), numeric_cells()))
def test_image_and_number_corruptions(template, corruption):
    check(corruption, template)


def test_corruptions_tried(template):
    """Every kind of corruption above was tried (the counts print with ``pytest -s``)."""
    if not TRIED:
        pytest.skip("run together with the fuzz tests")
    print(f"\n{sum(TRIED.values())} corruptions of {len(TRIED)} kinds:", dict(sorted(TRIED.items())))
    kinds = {k.split(" ")[0] for k in TRIED}
    assert {"number", "drop", "duplicate", "rename", "row", "image", "truncate", "encoding", "binary", "bom",
            "set", "image_size", "deep", "empty"} <= kinds
