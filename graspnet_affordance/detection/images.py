"""The visual stages' view of an imaged data set (seed §4.2-4.3, §7.1): the ImageDataModule and PAS per view.

:class:`ImageDataModule` extracts every triplet's grasp region (Algorithm 1), clusters the views of each
grasp type by aspect (mean shift on the view sphere), synthesises the ground-truth boxes of the other
grasp types from aspect neighbours (§4.3), and serves the training fragments per (grasp type, aspect
cluster) and the test images with their ground truth (what Algorithm 9 compares a match with).
:func:`view_contours` is the PAS of one object image with its background greyed out.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np
import pytorch_lightning as pl
import torch

from graspnet_affordance import geometry as G
from graspnet_affordance.data.format import GraspDataset
from graspnet_affordance.data.images import read_rgb, read_view
from graspnet_affordance.detection.config import PASConfig
from graspnet_affordance.detection.match import image_pas
from graspnet_affordance.evaluation.assessment import GroundTruth, girdle_axes
from graspnet_affordance.progress import bar as progress_bar
from graspnet_affordance.vision.aspects import camera_in_object, cluster_aspects, pad_groups
from graspnet_affordance.vision.boxes import BoxSamples, BoxSynthesis, shared_partners, synthesize_boxes
from graspnet_affordance.vision.contact import ContactParams, extract_regions
from graspnet_affordance.vision.type_geometry import estimate_type_geometry

__all__ = ["ImageDataModule", "AspectCluster", "view_contours"]

_SIDES = ("left", "right")


def view_contours(data: GraspDataset, column: str, row: int, pas=None, shadow=None):
    """The PAS of the object image ``column`` (``img_obj_left|right``) of sample ``row``, with its triplet's
    background (and, given a ``shadow`` colour model, the cast shadow) greyed out as ``pas``
    (:class:`~graspnet_affordance.detection.PASConfig`) says."""
    pas = pas or PASConfig()
    bg = column.replace("img_obj_", "img_bg_")
    background = read_view(data, bg, row) if pas.suppress_background else None
    return image_pas(read_view(data, column, row), background, pas, shadow)


@dataclass(frozen=True)
class AspectCluster:
    """The views of one grasp type in one aspect cluster: the type (``category/label``), the cluster's index
    within the type, its data-set rows (R,) and their left grasp-region boxes (R, 4)."""

    group: str
    cluster: int
    rows: np.ndarray
    boxes: np.ndarray


class _Fragments(torch.utils.data.Dataset):
    """One item per (group, aspect cluster): the grasp-region crops of its object-only images."""

    def __init__(self, module: ImageDataModule):
        self.m = module

    def __len__(self):
        return len(self.m.clusters)

    def __getitem__(self, k):
        c = self.m.clusters[k]
        crops = []
        for i, box in zip(c.rows, c.boxes, strict=True):
            img = read_rgb(self.m.data.image_path("img_obj_left", i), self.m.data.sample_id[i], "img_obj_left")
            x0, y0, x1, y1 = box.astype(int)
            crops.append(img[y0:y1, x0:x1])
        return {**dataclasses.asdict(c), "fragments": crops}


class _TestImages(torch.utils.data.Dataset):
    """One item per test image: the object-only stereo pair, its foreground, all ground-truth boxes."""

    def __init__(self, module: ImageDataModule):
        self.m = module

    def __len__(self):
        return len(self.m.test_rows)

    def __getitem__(self, k):
        m, i = self.m, int(self.m.test_rows[k])
        d = m.data
        out = {"row": i, "sample_id": str(d.sample_id[i]), "vocabulary": m.vocabulary}
        for s in _SIDES:
            obj = read_rgb(d.image_path(f"img_obj_{s}", i), d.sample_id[i], f"img_obj_{s}")
            bg = read_rgb(d.image_path(f"img_bg_{s}", i), d.sample_id[i], f"img_bg_{s}")
            out[f"image_{s}"] = obj
            fg = np.abs(obj.astype(np.int16) - bg).max(-1) > m.params.object_threshold
            fg = cv2.morphologyEx(fg.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
            out[f"foreground_{s}"] = fg > 0
        out["boxes"] = m.gt_boxes[k]  # (G, 2, 4)
        nb = m.gt_neighbour[k, :, 0]
        q = np.full((len(m.vocabulary), 4), np.nan)
        q[nb >= 0] = d.hand_q[nb[nb >= 0]]
        out["hand_q"] = q  # (G, 4) hand orientation (object frame) of each box's source sample
        return out


def _first(batch):
    return batch[0]


def _aspect_frames(hand_q: np.ndarray, object_id: np.ndarray, groups: np.ndarray, symmetric: np.ndarray) -> np.ndarray:
    """(S, 4) per sample the rotation from its object's frame into the frame aspects are measured in: the
    sign-free mean hand orientation of its (object, type) for unidirectional types (conjugated), the identity
    for symmetric ones."""
    _, pair = np.unique(np.char.add(np.asarray(object_id).astype(str), "\x00" + np.asarray(groups).astype(str)),
                        return_inverse=True)
    _, row, col, mask = pad_groups(torch.as_tensor(pair))
    q = torch.zeros(*mask.shape, 4, dtype=torch.float64)
    q[row, col] = torch.as_tensor(np.asarray(hand_q, float))
    mean, _ = G.mean_orientation(q, mask)  # (P, 4)
    frame = G.quat_conjugate(mean)[torch.as_tensor(pair)]
    return np.where(np.asarray(symmetric, bool)[:, None], np.array([1.0, 0.0, 0.0, 0.0]), frame.numpy())


class ImageDataModule(pl.LightningDataModule):
    """Grasp-region fragments per (group, aspect cluster) and test images with all their boxes.

    Args:
        data: an imaged data set (``add_images`` output, written and read back).
        groups: (S,) grouping labels (default ``category/grasp_label``; learned grasp types may be passed).
        symmetric: (S,) bool rotationally symmetric type per sample, and axis: (S, 3) its symmetry axis in the
            object frame (default: estimated from the hand and object poses, :mod:`~graspnet_affordance.vision.
            type_geometry`; the synthetic generator's metadata is never read).
        test_rows: rows served as test images (default every imaged row).
        params: Algorithm 1 parameters; alpha_deg, beta_deg: §4.3 thresholds;
        bandwidth_unidirectional, bandwidth_symmetric: mean-shift bandwidths (§7.1).
        workers: processes for grasp-region extraction; progress: show its progress bar (stderr).
        orientation_free: categories whose grasps are judged by IoU only (the seed's balls).
    """

    def __init__(self, data: GraspDataset, groups: np.ndarray | None = None, symmetric: np.ndarray | None = None,
                 axis: np.ndarray | None = None, test_rows: np.ndarray | None = None, params=None,
                 alpha_deg: float = 10.0, beta_deg: float = 25.0, bandwidth_unidirectional: float = 0.45,
                 bandwidth_symmetric: float = 0.26, workers: int = 1, orientation_free: tuple[str, ...] = ("ball",),
                 progress: bool = False):
        super().__init__()
        self.workers, self.progress = workers, progress
        self.data, self.params = data, params or ContactParams()
        self._groups, self._symmetric, self._axis, self._test_rows = groups, symmetric, axis, test_rows
        self.alpha_deg, self.beta_deg = alpha_deg, beta_deg
        self.bandwidths = (bandwidth_unidirectional, bandwidth_symmetric)
        self.orientation_free = tuple(orientation_free)

    def setup(self, stage: str | None = None) -> None:
        if getattr(self, "clusters", None) is not None:
            return
        d = self.data
        S = len(d)
        groups = self._groups
        if groups is None:
            if d.category is None or d.grasp_label is None:
                raise ValueError("pass groups: the data set has no category / grasp_label columns")
            groups = np.char.add(np.char.add(d.category.astype(str), "/"), d.grasp_label.astype(str))
        groups = np.asarray(groups).astype(str)
        if groups.shape != (S,):
            raise ValueError(f"groups must have shape ({S},), got {groups.shape}")
        if d.obj_q is None or d.hand_q is None:
            raise ValueError("the visual stages need object poses in the camera frame (obj_* columns)")
        self.geometry = estimate_type_geometry(d.obj_q, d.hand_q, d.object_id, groups)
        sym = self.geometry.girdle if self._symmetric is None else np.asarray(self._symmetric, bool)
        axis = self.geometry.axis if self._axis is None else np.asarray(self._axis, float)
        frame_q = _aspect_frames(d.hand_q, d.object_id, groups, sym)
        bar = progress_bar(desc="grasp regions (Algorithm 1)", enabled=self.progress,
                           total=int((d.images["img_grasp_left"] != "").sum()))
        table = extract_regions(d, self.params, workers=self.workers, step=bar.update)
        bar.close()
        self.region_boxes = table.boxes  # (S, 2, 4)
        self.problems = table.problems
        have = np.isfinite(table.boxes[:, 0]).all(-1)
        rows = np.flatnonzero(have)
        # Aspect frame: the camera's position and X direction seen from the object frame's origin, turned into
        # the type's mean hand frame on that object for unidirectional types (it aligns the objects of a
        # category: the hand grasps the same part alike), kept in the object frame for symmetric ones (only
        # the latitude about their axis counts).
        fq = torch.as_tensor(frame_q[rows])
        direction, x_dir = camera_in_object(torch.as_tensor(d.obj_p[rows]), torch.as_tensor(d.obj_q[rows]),
                                            torch.zeros(len(rows), 3, dtype=fq.dtype), fq)
        self.vocabulary, gidx = np.unique(groups, return_inverse=True)
        self.group_index = gidx  # (S,) each sample's entry of the vocabulary
        cl = cluster_aspects(direction, x_dir, torch.as_tensor(gidx[rows]), torch.as_tensor(sym[rows]),
                             torch.as_tensor(axis[rows]), *self.bandwidths).numpy()
        self.aspect_cluster = np.full(S, -1)
        self.aspect_cluster[rows] = cl
        key = gidx[rows] * (S + 1) + cl
        self.clusters: list[AspectCluster] = []
        for k in np.unique(key):
            r = rows[key == k]
            self.clusters.append(AspectCluster(str(self.vocabulary[gidx[r[0]]]), int(self.aspect_cluster[r[0]]), r,
                                               self.region_boxes[r, 0]))
        self.test_rows = self._readable_test_rows(table.problems)
        cats = np.array([v.partition("/")[0] for v in self.vocabulary])
        labs = np.array([v.partition("/")[2] for v in self.vocabulary])
        P = np.stack([d.camera.P_left, d.camera.P_right])
        syn = synthesize_boxes(BoxSamples(self.region_boxes, d.object_id, gidx, d.obj_p, d.obj_q,
                                          self.geometry.placement), P,
                               targets=self.test_rows, n_types=len(self.vocabulary),
                               partners=shared_partners(cats, labs, list(self.vocabulary)),
                               config=BoxSynthesis(alpha_deg=self.alpha_deg, beta_deg=self.beta_deg))
        self.gt_boxes, self.gt_neighbour = syn.boxes, syn.neighbour

    def _readable_test_rows(self, problems) -> np.ndarray:
        """The test rows (every imaged row by default) less those whose images cannot be read: one policy for such
        an image, region extraction skipped its sample with a warning that counts them, and no validation or test
        view is taken from it either."""
        d = self.data
        imaged = np.flatnonzero(d.images["img_obj_left"] != "")
        test = imaged if self._test_rows is None else np.asarray(self._test_rows)
        unreadable = {p.sample_id for p in problems if p.kind in ("missing file", "unreadable")}
        return test[~np.isin(d.sample_id[test].astype(str), list(unreadable))] if unreadable else test

    def ground_truth(self, k: int):
        """Ground truth of test image ``k`` (an index into ``test_rows``) per grasp type of the vocabulary (G):
        boxes (G, 2, 4) in both images (NaN where the type has no neighbour), the neighbour's camera-frame hand
        orientation (G, 4), girdle flag (G,) with the girdle's axes (G, 2, 4) for rotationally symmetric types
        (their symmetry axis in the left camera frame), and an orientation-free flag (G,) (balls: IoU only).
        What Algorithm 9 compares a match with, in validation (model filtering) and in evaluation alike."""
        d = self.data
        nb = self.gt_neighbour[k, :, 0]
        Gn = len(self.vocabulary)
        q = np.zeros((Gn, 4))
        girdle = np.zeros(Gn, bool)
        free = np.array([str(v).partition("/")[0] in self.orientation_free for v in self.vocabulary])
        axes = np.zeros((Gn, 2, 4))
        for g in np.flatnonzero(nb >= 0):
            j = int(nb[g])
            q_cam = G.quat_multiply(torch.as_tensor(d.obj_q[j]), torch.as_tensor(d.hand_q[j]))
            q[g] = q_cam.numpy()
            if self.geometry.girdle[j]:  # the neighbour's symmetry axis: object frame -> left camera frame
                axis = G.quat_rotate(torch.as_tensor(d.obj_q[j]), torch.as_tensor(self.geometry.axis[j]))
                girdle[g] = True
                axes[g] = girdle_axes(q_cam, axis).numpy()
        return GroundTruth(self.gt_boxes[k], q, girdle, axes, free)

    def train_dataloader(self):
        return torch.utils.data.DataLoader(_Fragments(self), batch_size=1, shuffle=False, collate_fn=_first)

    def test_dataloader(self):
        return torch.utils.data.DataLoader(_TestImages(self), batch_size=1, shuffle=False, collate_fn=_first)
