"""Reader and writer of the on-disk grasp data set format, version 1.

The format (``docs/dataset-format.md``) is the contract between every task and
any grasp data set, real or synthetic::

    <root>/dataset.yaml   format, name, units, optional camera rig
    <root>/samples.csv    one row per grasp example
    <root>/images/...     optional, paths listed in samples.csv

:func:`read_dataset` validates everything the spec lists and raises
:class:`DatasetFormatError` naming the file, the row (sample_id) and the column
of the first problem, so a command-line user sees one clear line.
"""

from __future__ import annotations

import csv
import hashlib
import io
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from graspnet_affordance.errors import UserError
from graspnet_affordance.io import atomic_write_text

FORMAT_ID = "graspnet-affordance/v1"

HAND_POSITION = ("hand_px", "hand_py", "hand_pz")
HAND_ORIENTATION = ("hand_qw", "hand_qx", "hand_qy", "hand_qz")
OBJECT_POSITION = ("obj_px", "obj_py", "obj_pz")
OBJECT_ORIENTATION = ("obj_qw", "obj_qx", "obj_qy", "obj_qz")
IMAGE_COLUMNS = (
    "img_bg_left",
    "img_bg_right",
    "img_obj_left",
    "img_obj_right",
    "img_grasp_left",
    "img_grasp_right",
)
REQUIRED_COLUMNS = ("sample_id", "object_id") + HAND_POSITION + HAND_ORIENTATION
OPTIONAL_LABELS = ("category", "grasp_label")
QUAT_NORM_TOLERANCE = 1e-3
# Positions are metres: a value beyond a kilometre is a unit or export error, and would overflow
# float32 (which the categorisation runs in) when squared.
MAX_ABS_POSITION = 1e3
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_END = b"\x00\x00\x00\x00IEND\xaeB`\x82"


class DatasetFormatError(UserError, ValueError):
    """A data set does not follow format v1; the message names file, row and column."""

    def __init__(self, file: str | os.PathLike, message: str, row: str | None = None, column: str | None = None):
        self.file = str(file)
        row = None if row is None else str(row)
        self.row = row
        self.column = column
        where = self.file
        if row is not None:
            where += f", row sample_id={row!r}"
        if column is not None:
            where += f", column {column!r}"
        super().__init__(f"{where}: {message}")


@dataclass
class Camera:
    """Calibrated stereo rig: pixel size and the two 3x4 projection matrices (left camera frame)."""

    image_size: tuple[int, int]
    P_left: np.ndarray
    P_right: np.ndarray

    def to_yaml(self) -> dict:
        return {
            "image_size": [int(v) for v in self.image_size],
            "P_left": np.asarray(self.P_left, dtype=float).tolist(),
            "P_right": np.asarray(self.P_right, dtype=float).tolist(),
        }


@dataclass
class GraspDataset:
    """A loaded, validated format-v1 data set.

    Arrays are row-aligned with ``sample_id``. Orientations are renormalised
    unit quaternions (w, x, y, z). Optional columns absent from the file are
    ``None``; optional cells left empty are ``""`` (labels) or NaN (poses).
    """

    root: Path | None
    name: str
    units: str
    sample_id: np.ndarray  # (S,) str
    object_id: np.ndarray  # (S,) str
    hand_p: np.ndarray  # (S, 3) metres, object frame
    hand_q: np.ndarray  # (S, 4)
    category: np.ndarray | None = None  # (S,) str
    grasp_label: np.ndarray | None = None  # (S,) str
    obj_p: np.ndarray | None = None  # (S, 3) object in left camera frame
    obj_q: np.ndarray | None = None  # (S, 4)
    images: dict[str, np.ndarray] = field(default_factory=dict)  # column -> (S,) relative paths
    camera: Camera | None = None
    extra_columns: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)  # other keys of dataset.yaml, kept verbatim
    digest: str | None = None  # sha256 of dataset.yaml and samples.csv as read (None: built in memory)

    def __len__(self) -> int:
        return len(self.sample_id)

    @property
    def objects(self) -> list[str]:
        """Object ids in order of first appearance."""
        _, first = np.unique(self.object_id, return_index=True)
        return [str(self.object_id[i]) for i in sorted(first)]

    def rows_of(self, object_id: str) -> np.ndarray:
        """Row indices of one object's samples, in file order."""
        return np.flatnonzero(self.object_id == object_id)

    def image_path(self, column: str, row: int) -> Path:
        if self.root is None:
            raise ValueError("data set has no root directory")
        return self.root / self.images[column][row]


def _fail(file, message, row=None, column=None):
    raise DatasetFormatError(file, message, row=row, column=column)


def _show(value, limit: int = 60) -> str:
    """``repr`` of a value for an error message: one line, at most ``limit`` characters."""
    text = repr(str(value)) if isinstance(value, str) else repr(value)  # numpy's str_ prints as np.str_('...')
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _read_text(path: Path) -> tuple[str, bytes]:
    """The text of a UTF-8 file (a leading byte-order mark is allowed) and its bytes."""
    try:
        raw = path.read_bytes()
    except OSError as err:
        _fail(path, f"cannot be read: {err.strerror or err}")
    nul = raw.find(b"\x00")
    if nul >= 0:
        wide = raw[:2] in (b"\xff\xfe", b"\xfe\xff") or raw[1:2] == b"\x00" or raw[:1] == b"\x00"
        hint = " (UTF-16 or UTF-32? save it as UTF-8)" if wide else ""
        _fail(path, f"not a text file: NUL byte at offset {nul}{hint}")
    try:
        return raw.decode("utf-8-sig"), raw
    except UnicodeDecodeError as err:
        _fail(path, f"not UTF-8 text: byte 0x{raw[err.start]:02x} at offset {err.start}")


def _read_yaml(root: Path) -> tuple[dict, bytes]:
    path = root / "dataset.yaml"
    if not path.is_file():
        _fail(path, "file not found (every format-v1 data set has one)")
    text, raw = _read_text(path)
    try:
        meta = yaml.safe_load(text)
    except yaml.YAMLError as err:
        _fail(path, f"not valid YAML: {str(err).splitlines()[0]}")
    except RecursionError:
        _fail(path, "not valid YAML: nested too deeply")
    except (ValueError, OverflowError) as err:  # a scalar of an impossible value, e.g. the date 2001-02-30
        _fail(path, f"not valid YAML: {str(err).splitlines()[0] if str(err) else type(err).__name__}")
    if not isinstance(meta, dict):
        _fail(path, "expected a mapping at the top level")
    for key in ("format", "name", "units"):
        if key not in meta:
            _fail(path, f"missing required key {key!r}", column=key)
    if meta["format"] != FORMAT_ID:
        _fail(path, f"format must be {FORMAT_ID!r}, got {_show(meta['format'])}", column="format")
    name = meta["name"]
    if isinstance(name, bool) or not isinstance(name, (str, int, float)) or not str(name).strip():
        _fail(path, f"name must be a non-empty string, got {_show(name)}", column="name")
    if meta["units"] != "metres":
        _fail(path, f"units must be 'metres', got {_show(meta['units'])}", column="units")
    return meta, raw


def _read_camera(path: Path, spec) -> Camera:
    if not isinstance(spec, dict):
        _fail(path, "camera must be a mapping", column="camera")
    for key in ("image_size", "P_left", "P_right"):
        if key not in spec:
            _fail(path, f"camera is missing {key!r}", column=f"camera.{key}")
    size = spec["image_size"]
    if not (isinstance(size, list) and len(size) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) and 0 < v < 2**31 for v in size)):
        _fail(path, f"image_size must be [width, height] positive integers, got {_show(size)}",
              column="camera.image_size")
    mats = {}
    for key in ("P_left", "P_right"):
        try:
            m = np.asarray(spec[key], dtype=float)
        except (TypeError, ValueError, OverflowError):
            _fail(path, "must be a 3x4 matrix of numbers", column=f"camera.{key}")
        if m.shape != (3, 4) or not np.isfinite(m).all():
            _fail(path, f"must be a finite 3x4 matrix, got shape {m.shape}", column=f"camera.{key}")
        mats[key] = m
    return Camera(tuple(size), mats["P_left"], mats["P_right"])


def _parse_floats(path, rows, ids, columns, optional: bool, limit: float | None = None) -> np.ndarray:
    out = np.full((len(rows), len(columns)), np.nan)
    for i, row in enumerate(rows):
        for j, col in enumerate(columns):
            cell = (row.get(col) or "").strip()
            if cell == "":
                if optional:
                    continue
                _fail(path, "empty cell in a required column", row=ids[i], column=col)
            try:
                value = float(cell)
            except ValueError:
                _fail(path, f"not a number: {_show(cell)}", row=ids[i], column=col)
            if not math.isfinite(value):
                _fail(path, f"not a finite number: {_show(cell)}", row=ids[i], column=col)
            if limit is not None and abs(value) > limit:
                _fail(path, f"{_show(cell)} is out of range (|value| <= {limit:g} metres)", row=ids[i], column=col)
            out[i, j] = value
    return out


def _check_quaternions(path, q: np.ndarray, ids, columns, allow_missing: bool) -> np.ndarray:
    missing = np.isnan(q)
    partial = missing.any(1) & ~missing.all(1)
    if partial.any():
        i = int(np.flatnonzero(partial)[0])
        col = columns[int(np.flatnonzero(missing[i])[0])]
        _fail(path, "quaternion partly given (all four cells or none)", row=ids[i], column=col)
    present = ~missing.any(1)
    if not allow_missing and not present.all():
        _fail(path, "missing quaternion", row=ids[int(np.flatnonzero(~present)[0])], column=columns[0])
    with np.errstate(over="ignore"):  # a norm of huge components overflows to inf: rejected below
        norm = np.linalg.norm(np.where(present[:, None], q, 1.0), axis=1)
    bad = present & (np.abs(norm - 1.0) > QUAT_NORM_TOLERANCE)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        _fail(path, f"quaternion norm {norm[i]:.6g} is not 1 (tolerance {QUAT_NORM_TOLERANCE})", row=ids[i],
              column="/".join(columns))
    return np.where(present[:, None], q / norm[:, None], np.nan)


def _check_image_path(root: Path, path, rel: str, sample: str, column: str) -> None:
    """An image path is relative and stays inside the data root as written (no ``..`` that climbs out); a
    symbolic link inside the root may point anywhere (large image folders are often linked in), as long as it
    resolves to a readable file."""
    if os.path.isabs(rel):
        _fail(path, f"image path must be relative to the data root, got {_show(rel)}", row=sample, column=column)
    if os.path.normpath(rel).split(os.sep)[0] == os.pardir:
        _fail(path, f"image path escapes the data root: {_show(rel)}", row=sample, column=column)
    try:
        exists = (root / rel).resolve().is_file()
    except (OSError, RuntimeError) as err:  # a name too long, a symlink loop
        _fail(path, f"image path cannot be resolved ({type(err).__name__}): {_show(rel)}", row=sample, column=column)
    if not exists:
        _fail(path, f"image file does not exist: {_show(rel)}", row=sample, column=column)
    if not os.access(root / rel, os.R_OK):
        _fail(path, f"image file is not readable (permissions): {_show(rel)}", row=sample, column=column)


def _image_size(file: Path) -> tuple[int, int] | None:
    """(width, height) of an image, from the header of a whole PNG, else by decoding; None if unreadable.

    A PNG is read no further than its header and its last 12 bytes (the IEND chunk that a cut-off
    file lacks), so thousands of images are checked in well under a second.
    """
    try:
        with open(file, "rb") as fh:
            head = fh.read(24)
            if head[:8] == _PNG_SIGNATURE:
                fh.seek(0, os.SEEK_END)
                if len(head) < 24 or head[12:16] != b"IHDR" or fh.tell() < 45:
                    return None
                fh.seek(-12, os.SEEK_END)
                if fh.read(12) != _PNG_END:
                    return None
                return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
        import cv2  # only for other formats

        img = cv2.imdecode(np.fromfile(file, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    except (OSError, ValueError):
        return None
    except Exception as err:  # cv2.error from a corrupt header
        if type(err).__name__ != "error":
            raise
        return None
    return None if img is None else (img.shape[1], img.shape[0])


def read_camera(root: str | os.PathLike) -> Camera | None:
    """The stereo rig of a format-v1 data set (``dataset.yaml`` alone, validated), None without one."""
    meta, _ = _read_yaml(Path(root))
    return _read_camera(Path(root) / "dataset.yaml", meta["camera"]) if "camera" in meta else None


def camera_from_yaml(spec: dict, source: str | os.PathLike = "camera") -> Camera:
    """A :class:`Camera` from its :meth:`Camera.to_yaml` form, validated as ``dataset.yaml``'s camera is."""
    return _read_camera(Path(source), spec)


def _read_rows(path: Path) -> tuple[list[str], list[dict], bytes]:
    """``samples.csv``: its header (stripped), rows as dicts, and the file's bytes; the structural checks
    (a header with the required columns, once each; rows as long as the header)."""
    if not path.is_file():
        _fail(path, "file not found (every format-v1 data set has one)")
    text, csv_bytes = _read_text(path)
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        lines = [(reader.line_num, cells) for cells in reader if cells]
    except csv.Error as err:
        _fail(path, f"not valid CSV near line {reader.line_num}: {err}")
    if not lines:
        _fail(path, "empty file: a header row is required")
    header = [h.strip() for h in lines[0][1]]
    for col in REQUIRED_COLUMNS:
        if col not in header:
            _fail(path, "missing required column", column=col)
    if len(set(header)) != len(header):
        dup = next(h for h in header if header.count(h) > 1)
        _fail(path, "duplicate column in the header", column=dup)
    if len(lines) == 1:
        _fail(path, "no samples: the file has a header but no rows")
    rows = []
    for line, cells in lines[1:]:
        if len(cells) != len(header):
            sid = cells[header.index("sample_id")].strip() if header.index("sample_id") < len(cells) else None
            more = "more" if len(cells) > len(header) else "fewer"
            _fail(path, f"line {line} has {more} cells ({len(cells)}) than the header ({len(header)})", row=sid or None)
        rows.append(dict(zip(header, cells)))
    return header, rows, csv_bytes


def _sample_ids(path: Path, rows: list[dict]) -> tuple[list[str], list[str]]:
    """The rows' sample ids (non-empty, unique) and object ids (non-empty)."""
    ids = [(row.get("sample_id") or "").strip() for row in rows]
    for i, sid in enumerate(ids):
        if sid == "":
            _fail(path, f"empty sample_id on line {i + 2}", column="sample_id")
    seen: dict[str, int] = {}
    for i, sid in enumerate(ids):
        if sid in seen:
            _fail(path, f"duplicate sample_id (lines {seen[sid] + 2} and {i + 2})", row=sid, column="sample_id")
        seen[sid] = i
    objects = [(row.get("object_id") or "").strip() for row in rows]
    for sid, obj in zip(ids, objects):
        if obj == "":
            _fail(path, "empty cell in a required column", row=sid, column="object_id")
    return ids, objects


def _read_object_poses(path: Path, header: list[str], rows: list[dict], ids: list[str], data: GraspDataset) -> None:
    """The optional object pose in the camera (all seven columns or none; per row all cells or none) into
    ``data.obj_p`` / ``data.obj_q``."""
    if all(c in header for c in OBJECT_POSITION + OBJECT_ORIENTATION):
        data.obj_p = _parse_floats(path, rows, ids, OBJECT_POSITION, optional=True, limit=MAX_ABS_POSITION)
        data.obj_q = _check_quaternions(path, _parse_floats(path, rows, ids, OBJECT_ORIENTATION, optional=True), ids,
                                        OBJECT_ORIENTATION, allow_missing=True)
        missing = np.isnan(data.obj_p)
        partial = missing.any(1) & ~missing.all(1)
        if partial.any():
            i = int(np.flatnonzero(partial)[0])
            _fail(path, "object position partly given (all three cells or none)", row=ids[i],
                  column=OBJECT_POSITION[int(np.flatnonzero(missing[i])[0])])
        partial = missing.any(1) != np.isnan(data.obj_q).any(1)
        if partial.any():
            _fail(path, "object pose partly given (position and orientation go together)",
                  row=ids[int(np.flatnonzero(partial)[0])], column="obj_px")
    elif any(c in header for c in OBJECT_POSITION + OBJECT_ORIENTATION):
        missing = next(c for c in OBJECT_POSITION + OBJECT_ORIENTATION if c not in header)
        _fail(path, "object pose columns come as a set of seven", column=missing)


def _read_text_columns(header: list[str], rows: list[dict], data: GraspDataset) -> None:
    """The label, image and extra columns into ``data`` (cells stripped, except the extra columns')."""
    for col in OPTIONAL_LABELS:
        if col in header:
            setattr(data, col, np.array([(row.get(col) or "").strip() for row in rows]))
    for col in IMAGE_COLUMNS:
        if col in header:
            data.images[col] = np.array([(row.get(col) or "").strip() for row in rows])
    known = (set(REQUIRED_COLUMNS) | set(OPTIONAL_LABELS) | set(OBJECT_POSITION + OBJECT_ORIENTATION)
             | set(IMAGE_COLUMNS))
    for col in header:
        if col not in known:
            data.extra_columns[col] = np.array([row.get(col) or "" for row in rows])


def read_dataset(root: str | os.PathLike, check_images: bool = True) -> GraspDataset:
    """Load and validate a format-v1 data set.

    Args:
        root: the data set directory (holding dataset.yaml and samples.csv).
        check_images: check that every listed image exists inside the root and
            that the two images of each stereo pair have the same size.
    Raises:
        DatasetFormatError: on the first violation, naming file, row and column.
    """
    root = Path(root)
    if root.exists() and not root.is_dir():
        _fail(root, "is not a directory (a format-v1 data set is a directory holding dataset.yaml and samples.csv)")
    if not root.is_dir():
        _fail(root, "data set directory does not exist")
    meta, yaml_bytes = _read_yaml(root)
    camera = _read_camera(root / "dataset.yaml", meta["camera"]) if "camera" in meta else None
    path = root / "samples.csv"
    header, rows, csv_bytes = _read_rows(path)
    ids, objects = _sample_ids(path, rows)
    hand_p = _parse_floats(path, rows, ids, HAND_POSITION, optional=False, limit=MAX_ABS_POSITION)
    hand_q = _check_quaternions(path, _parse_floats(path, rows, ids, HAND_ORIENTATION, optional=False), ids,
                                HAND_ORIENTATION, allow_missing=False)
    data = GraspDataset(
        root=root, name=str(meta["name"]), units=meta["units"], sample_id=np.array(ids), object_id=np.array(objects),
        hand_p=hand_p, hand_q=hand_q, camera=camera,
        meta={k: v for k, v in meta.items() if k not in ("format", "name", "units", "camera")},
        digest=hashlib.sha256(hashlib.sha256(yaml_bytes).digest() + hashlib.sha256(csv_bytes).digest()).hexdigest(),
    )
    _read_object_poses(path, header, rows, ids, data)
    _read_text_columns(header, rows, data)
    if check_images and data.images:
        _validate_images(data, path)
    return data


def _validate_images(data: GraspDataset, path: Path) -> None:
    root = data.root
    for col, rels in data.images.items():
        for sid, rel in zip(data.sample_id, rels):
            if rel:
                _check_image_path(root, path, rel, sid, col)
    expected = tuple(data.camera.image_size) if data.camera is not None else None
    for kind in ("bg", "obj", "grasp"):
        left, right = f"img_{kind}_left", f"img_{kind}_right"
        if left not in data.images or right not in data.images:
            continue
        for sid, a, b in zip(data.sample_id, data.images[left], data.images[right]):
            if bool(a) != bool(b):
                _fail(path, "stereo pair has only one image", row=sid, column=right if a else left)
            if a and b:
                sa, sb = _image_size(root / a), _image_size(root / b)
                if sa is None or sb is None:
                    what = a if sa is None else b
                    _fail(path, f"image cannot be decoded (not an image, or cut off): {_show(what)}", row=sid,
                          column=left if sa is None else right)
                if sa != sb:
                    _fail(path, f"stereo pair sizes disagree: {sa} vs {sb}", row=sid, column=right)
                if expected is not None and sa != expected:
                    _fail(path, f"images are {sa[0]}x{sa[1]} pixels but dataset.yaml's camera.image_size is "
                          f"{expected[0]}x{expected[1]}", row=sid, column=left)
    if expected is None:
        return
    for col, rels in data.images.items():  # images outside a complete pair: their size against the camera
        kind = col.rsplit("_", 1)[0]
        if f"{kind}_left" in data.images and f"{kind}_right" in data.images:
            continue
        for sid, rel in zip(data.sample_id, rels):
            if rel:
                size = _image_size(root / rel)
                if size is None:
                    _fail(path, f"image cannot be decoded (not an image, or cut off): {_show(rel)}", row=sid,
                          column=col)
                if size != expected:
                    _fail(path, f"image is {size[0]}x{size[1]} pixels but dataset.yaml's camera.image_size is "
                          f"{expected[0]}x{expected[1]}", row=sid, column=col)


def sample_mismatch(a: GraspDataset, b: GraspDataset) -> str | None:
    """Why ``b`` is not ``a``'s samples recorded again (None where it is): the same sample ids and objects in
    the same order, the same object poses in the camera (1e-9 m and 1e-9 in the quaternion, up to sign) and
    the same rig; images, extra columns and metadata may differ (e.g. the same views rendered with clutter)."""
    if len(a) != len(b):
        return f"{len(b)} samples, not {len(a)}"
    for name in ("sample_id", "object_id"):
        diff = np.flatnonzero(np.asarray(getattr(a, name)) != np.asarray(getattr(b, name)))
        if len(diff):
            r = int(diff[0])
            return f"row {r + 2}: {name} {str(getattr(b, name)[r])!r}, not {str(getattr(a, name)[r])!r}"
    if (a.obj_p is None) != (b.obj_p is None):
        return "object poses in one data set only"
    if a.obj_p is not None:
        both = np.isfinite(a.obj_p).all(1) & np.isfinite(b.obj_p).all(1)
        dq = np.minimum(np.abs(a.obj_q - b.obj_q).max(1), np.abs(a.obj_q + b.obj_q).max(1))
        far = np.flatnonzero(both & ((np.abs(a.obj_p - b.obj_p).max(1) > 1e-9) | (dq > 1e-9)))
        if len(far):
            return f"row {int(far[0]) + 2} ({a.sample_id[far[0]]}): another object pose in the camera"
    if (a.camera is None) != (b.camera is None) or (a.camera is not None and not (
            tuple(a.camera.image_size) == tuple(b.camera.image_size)
            and np.allclose(a.camera.P_left, b.camera.P_left) and np.allclose(a.camera.P_right, b.camera.P_right))):
        return "another camera"
    return None


def _fmt(v: float) -> str:
    return "" if not np.isfinite(v) else repr(float(v))


def write_dataset(data: GraspDataset, root: str | os.PathLike) -> Path:
    """Write a data set in format v1 (dataset.yaml and samples.csv, each atomically).

    Images are not copied: their paths are written as they are, relative to ``root``.
    Floats are written with full precision so a round trip is exact.
    """
    import io

    root = Path(root)
    meta = {"format": FORMAT_ID, "name": data.name, "units": "metres"}
    if data.camera is not None:
        meta["camera"] = data.camera.to_yaml()
    meta.update(data.meta)
    columns = list(REQUIRED_COLUMNS)
    for col in OPTIONAL_LABELS:
        if getattr(data, col) is not None:
            columns.append(col)
    if data.obj_p is not None:
        columns += list(OBJECT_POSITION + OBJECT_ORIENTATION)
    columns += [c for c in IMAGE_COLUMNS if c in data.images]
    columns += list(data.extra_columns)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for i in range(len(data)):
        row = [data.sample_id[i], data.object_id[i]]
        row += [_fmt(v) for v in data.hand_p[i]] + [_fmt(v) for v in data.hand_q[i]]
        for col in OPTIONAL_LABELS:
            if getattr(data, col) is not None:
                row.append(getattr(data, col)[i])
        if data.obj_p is not None:
            row += [_fmt(v) for v in data.obj_p[i]] + [_fmt(v) for v in data.obj_q[i]]
        row += [data.images[c][i] for c in IMAGE_COLUMNS if c in data.images]
        row += [data.extra_columns[c][i] for c in data.extra_columns]
        writer.writerow(row)
    atomic_write_text(root / "samples.csv", buf.getvalue())
    atomic_write_text(root / "dataset.yaml", yaml.safe_dump(meta, sort_keys=False))
    return root
