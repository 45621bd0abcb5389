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


def _read_yaml(root: Path) -> dict:
    path = root / "dataset.yaml"
    if not path.is_file():
        _fail(path, "file not found (every format-v1 data set has one)")
    try:
        meta = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        _fail(path, f"not valid YAML: {str(err).splitlines()[0]}")
    if not isinstance(meta, dict):
        _fail(path, "expected a mapping at the top level")
    for key in ("format", "name", "units"):
        if key not in meta:
            _fail(path, f"missing required key {key!r}", column=key)
    if meta["format"] != FORMAT_ID:
        _fail(path, f"format must be {FORMAT_ID!r}, got {meta['format']!r}", column="format")
    if meta["units"] != "metres":
        _fail(path, f"units must be 'metres', got {meta['units']!r}", column="units")
    return meta


def _read_camera(path: Path, spec) -> Camera:
    if not isinstance(spec, dict):
        _fail(path, "camera must be a mapping", column="camera")
    for key in ("image_size", "P_left", "P_right"):
        if key not in spec:
            _fail(path, f"camera is missing {key!r}", column=f"camera.{key}")
    size = spec["image_size"]
    if not (isinstance(size, list) and len(size) == 2 and all(isinstance(v, int) and v > 0 for v in size)):
        _fail(path, f"image_size must be [width, height] positive integers, got {size!r}", column="camera.image_size")
    mats = {}
    for key in ("P_left", "P_right"):
        try:
            m = np.asarray(spec[key], dtype=float)
        except (TypeError, ValueError):
            _fail(path, "must be a 3x4 matrix of numbers", column=f"camera.{key}")
        if m.shape != (3, 4) or not np.isfinite(m).all():
            _fail(path, f"must be a finite 3x4 matrix, got shape {m.shape}", column=f"camera.{key}")
        mats[key] = m
    return Camera(tuple(size), mats["P_left"], mats["P_right"])


def _parse_floats(path, rows, ids, columns, optional: bool) -> np.ndarray:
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
                _fail(path, f"not a number: {cell!r}", row=ids[i], column=col)
            if not math.isfinite(value):
                _fail(path, f"not a finite number: {cell!r}", row=ids[i], column=col)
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
    norm = np.linalg.norm(np.where(present[:, None], q, 1.0), axis=1)
    bad = present & (np.abs(norm - 1.0) > QUAT_NORM_TOLERANCE)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        _fail(path, f"quaternion norm {norm[i]:.6g} is not 1 (tolerance {QUAT_NORM_TOLERANCE})", row=ids[i],
              column="/".join(columns))
    return np.where(present[:, None], q / norm[:, None], np.nan)


def _check_image_path(root: Path, path, rel: str, sample: str, column: str) -> None:
    if os.path.isabs(rel):
        _fail(path, f"image path must be relative to the data root, got {rel!r}", row=sample, column=column)
    resolved = (root / rel).resolve()
    if not resolved.is_relative_to(root.resolve()):
        _fail(path, f"image path escapes the data root: {rel!r}", row=sample, column=column)
    if not resolved.is_file():
        _fail(path, f"image file does not exist: {rel!r}", row=sample, column=column)


def _image_size(file: Path) -> tuple[int, int] | None:
    """(width, height) from the header of PNG files; None for other formats (checked on decode)."""
    with open(file, "rb") as fh:
        head = fh.read(24)
    if head[:8] == b"\x89PNG\r\n\x1a\n" and len(head) >= 24:
        return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    return None


def _stereo_size(root: Path, rel: str) -> tuple[int, int] | None:
    size = _image_size(root / rel)
    if size is None:
        import cv2  # only for non-PNG images

        img = cv2.imread(str(root / rel), cv2.IMREAD_UNCHANGED)
        size = None if img is None else (img.shape[1], img.shape[0])
    return size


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
    if not root.is_dir():
        _fail(root, "data set directory does not exist")
    meta = _read_yaml(root)
    camera = _read_camera(root / "dataset.yaml", meta["camera"]) if "camera" in meta else None
    path = root / "samples.csv"
    if not path.is_file():
        _fail(path, "file not found (every format-v1 data set has one)")
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        header = reader.fieldnames
        if not header:
            _fail(path, "empty file: a header row is required")
        rows = list(reader)
    header = [h.strip() for h in header]
    for col in REQUIRED_COLUMNS:
        if col not in header:
            _fail(path, "missing required column", column=col)
    if len(set(header)) != len(header):
        dup = next(h for h in header if header.count(h) > 1)
        _fail(path, "duplicate column in the header", column=dup)
    rows = [{(k or "").strip(): v for k, v in row.items()} for row in rows]
    if not rows:
        _fail(path, "no samples: the file has a header but no rows")
    for line, row in enumerate(rows, start=2):
        if None in row:
            _fail(path, f"line {line} has more cells than the header", row=row.get("sample_id"))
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

    hand_p = _parse_floats(path, rows, ids, HAND_POSITION, optional=False)
    hand_q = _check_quaternions(path, _parse_floats(path, rows, ids, HAND_ORIENTATION, optional=False), ids,
                                HAND_ORIENTATION, allow_missing=False)
    data = GraspDataset(
        root=root, name=str(meta["name"]), units=meta["units"], sample_id=np.array(ids), object_id=np.array(objects),
        hand_p=hand_p, hand_q=hand_q, camera=camera,
        meta={k: v for k, v in meta.items() if k not in ("format", "name", "units", "camera")},
    )
    for col in OPTIONAL_LABELS:
        if col in header:
            setattr(data, col, np.array([(row.get(col) or "").strip() for row in rows]))
    if all(c in header for c in OBJECT_POSITION + OBJECT_ORIENTATION):
        data.obj_p = _parse_floats(path, rows, ids, OBJECT_POSITION, optional=True)
        data.obj_q = _check_quaternions(path, _parse_floats(path, rows, ids, OBJECT_ORIENTATION, optional=True), ids,
                                        OBJECT_ORIENTATION, allow_missing=True)
        partial = np.isnan(data.obj_p).any(1) != np.isnan(data.obj_q).any(1)
        if partial.any():
            _fail(path, "object pose partly given (position and orientation go together)",
                  row=ids[int(np.flatnonzero(partial)[0])], column="obj_px")
    elif any(c in header for c in OBJECT_POSITION + OBJECT_ORIENTATION):
        missing = next(c for c in OBJECT_POSITION + OBJECT_ORIENTATION if c not in header)
        _fail(path, "object pose columns come as a set of seven", column=missing)
    for col in IMAGE_COLUMNS:
        if col in header:
            data.images[col] = np.array([(row.get(col) or "").strip() for row in rows])
    known = (set(REQUIRED_COLUMNS) | set(OPTIONAL_LABELS) | set(OBJECT_POSITION + OBJECT_ORIENTATION)
             | set(IMAGE_COLUMNS))
    for col in header:
        if col not in known:
            data.extra_columns[col] = np.array([row.get(col) or "" for row in rows])
    if check_images and data.images:
        _validate_images(data, path)
    return data


def _validate_images(data: GraspDataset, path: Path) -> None:
    root = data.root
    for col, rels in data.images.items():
        for sid, rel in zip(data.sample_id, rels):
            if rel:
                _check_image_path(root, path, rel, sid, col)
    for kind in ("bg", "obj", "grasp"):
        left, right = f"img_{kind}_left", f"img_{kind}_right"
        if left not in data.images or right not in data.images:
            continue
        for sid, a, b in zip(data.sample_id, data.images[left], data.images[right]):
            if bool(a) != bool(b):
                _fail(path, "stereo pair has only one image", row=sid, column=right if a else left)
            if a and b:
                sa, sb = _stereo_size(root, a), _stereo_size(root, b)
                if sa is None or sb is None:
                    _fail(path, "image cannot be decoded", row=sid, column=left if sa is None else right)
                if sa != sb:
                    _fail(path, f"stereo pair sizes disagree: {sa} vs {sb}", row=sid, column=right)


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
