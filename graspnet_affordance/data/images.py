"""Reading a data set's image files: one decoded RGB array per (sample, image column).

Every stage that uses an image reads it here, so a missing or undecodable file is one
:class:`ImageProblem` naming the sample (its row's ``sample_id``), the column and the file.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from graspnet_affordance.data.format import DatasetFormatError, GraspDataset
from graspnet_affordance.errors import UserError

__all__ = ["ImageProblem", "read_rgb", "read_view", "decode_all"]


class ImageProblem(UserError, ValueError):
    """A sample's images cannot be used; the message names the sample, the column and why."""

    def __init__(self, sample_id: str, column: str, reason: str, kind: str):
        # plain str: numpy's str_ would print as np.str_('...')
        self.sample_id, self.column, self.reason, self.kind = str(sample_id), str(column), reason, kind
        super().__init__(f"sample {self.sample_id!r}, column {self.column!r}: {reason}")

    def __reduce__(self):
        return ImageProblem, (self.sample_id, self.column, self.reason, self.kind)


def read_rgb(path: Path, sample_id: str = "?", column: str = "?") -> np.ndarray:
    """(H, W, 3) uint8 RGB image, or :class:`ImageProblem` when missing or unreadable."""
    path = Path(path)
    if not path.is_file():
        raise ImageProblem(sample_id, column, f"image file not found: {path}", "missing file")
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ImageProblem(sample_id, column, f"image cannot be decoded: {path}", "unreadable")
    return img[..., ::-1]


def read_view(data: GraspDataset, column: str, row: int) -> np.ndarray:
    """The RGB (H, W, 3) uint8 image ``column`` (e.g. ``img_obj_left``) of sample ``row``."""
    return read_rgb(data.image_path(column, row), data.sample_id[row], column)


def _decodes(path: Path) -> bool:
    try:
        return cv2.imread(str(path), cv2.IMREAD_UNCHANGED) is not None
    except cv2.error:
        return False


def decode_all(data: GraspDataset, workers: int | None = None) -> int:
    """Decode every image file the data set lists, once each (threads: OpenCV decodes without the GIL), so that a
    file that is damaged inside (a flipped byte a size check cannot see) is found before any stage uses it.

    Returns the number of files decoded.

    Raises:
        DatasetFormatError: for the first file (in row order) that does not decode, naming its row's
            ``sample_id`` and its column, as the other format-v1 errors do.
    """
    first: dict[str, tuple[str, str]] = {}  # file -> (sample, column) of the first row that lists it
    for column, rels in data.images.items():
        for sid, rel in zip(data.sample_id, rels):
            if rel and rel not in first:
                first[rel] = (str(sid), column)
    files = list(first)
    with ThreadPoolExecutor(workers or min(8, os.cpu_count() or 1)) as pool:
        ok = list(pool.map(lambda rel: _decodes(data.root / rel), files))
    bad = [rel for rel, good in zip(files, ok) if not good]
    if bad:
        order = {(str(sid), c): i for c in data.images for i, sid in enumerate(data.sample_id)}
        rel = min(bad, key=lambda r: order[first[r]])
        sid, column = first[rel]
        raise DatasetFormatError(data.root / "samples.csv", f"image cannot be decoded (damaged or not an image): "
                                 f"{rel} ({len(bad)} of {len(files)} image files do not decode)", row=sid,
                                 column=column)
    return len(files)
