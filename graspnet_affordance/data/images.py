"""Reading a data set's image files: one decoded RGB array per (sample, image column).

Every stage that uses an image reads it here, so a missing or undecodable file is one
:class:`ImageProblem` naming the sample (its row's ``sample_id``), the column and the file.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from graspnet_affordance.data.format import GraspDataset

__all__ = ["ImageProblem", "read_rgb", "read_view"]


class ImageProblem(ValueError):
    """A sample's images cannot be used; the message names the sample, the column and why."""

    def __init__(self, sample_id: str, column: str, reason: str, kind: str):
        self.sample_id, self.column, self.reason, self.kind = sample_id, column, reason, kind
        super().__init__(f"sample {sample_id!r}, column {column!r}: {reason}")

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
