"""Ground-truth boxes of an object's parts in its rendered images (the boxes the seed drew by hand, §7.3.3).

The seed's Table 7.1 learns three models from boxes drawn on mug images: the whole mug, its handle and its
top. Here the boxes come from the generator's geometry: the object's mesh (``render.object_mesh`` of its
parts, as the images were rendered) is placed by the row's pose, rasterised alone in each camera, and a
region's box is the bounding box of the pixels where that region is the nearest surface, so a part hidden
behind the object itself (a handle behind the body) has a small box or none. Distractors are not drawn:
a region they hide keeps its box.

Regions (``REGIONS``):

* ``whole``: every part of the object;
* ``handle`` (or any part name): the faces of that part;
* ``top``: the rim and the opening, the faces of the ``inside`` part and those of the ``body`` part whose
  surface lies in the top ``top_band`` (0.15) of the body's height.
"""

from __future__ import annotations

import numpy as np
import torch

from graspnet_affordance import geometry as G
from graspnet_affordance.data.format import GraspDataset
from graspnet_affordance.synthetic import photo as PH
from graspnet_affordance.synthetic import render as R

__all__ = ["REGIONS", "object_in_camera", "object_mesh_of", "region_pixels", "region_boxes", "TOP_BAND"]

REGIONS = ("whole", "handle", "top")
TOP_BAND = 0.15  # share of the body's height that counts as its top


def object_in_camera(data: GraspDataset, rows, objects: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The canonical object frame in the left camera frame for ``rows`` (N,): rotations (N, 3, 3) and
    translations (N, 3), from the row's sensor pose and the object's ``sensor_in_canonical`` (in ``objects``,
    default the data set's ``meta["synthetic"]["objects"]``)."""
    rows = np.atleast_1d(np.asarray(rows))
    objects = data.meta["synthetic"]["objects"] if objects is None else objects
    t = lambda a: torch.as_tensor(np.asarray(a, float))  # noqa: E731
    sp = t([objects[o]["sensor_in_canonical"]["p"] for o in data.object_id[rows]])
    sq = t([objects[o]["sensor_in_canonical"]["q"] for o in data.object_id[rows]])
    ip, iq = G.se3_inverse(sp, sq)
    cp, cq = G.se3_compose(t(data.obj_p[rows]), t(data.obj_q[rows]), ip, iq)
    return G.quat_to_matrix(cq).numpy(), cp.numpy()


def object_mesh_of(data: GraspDataset, object_id: str) -> R.Mesh:
    """The object's mesh in its canonical frame, tessellated as its world's renderer draws it."""
    meta = data.meta["synthetic"]["objects"][object_id]
    world = (data.meta["synthetic"].get("spec") or {}).get("world", "primitive")
    return R.object_mesh(meta["parts"], PH.PhotoLook().segments) if world == "photo" else R.object_mesh(meta["parts"])


def region_pixels(mesh: R.Mesh, parts: list[dict], rotation: np.ndarray, translation: np.ndarray, P: np.ndarray,
                  image_size: tuple[int, int], top_band: float = TOP_BAND) -> dict[str, np.ndarray]:
    """Per region of ``REGIONS`` (and per named part) the (H, W) bool mask of the pixels where it is the
    nearest surface of the object drawn alone.

    Args:
        mesh: the object's canonical mesh (:func:`object_mesh_of`), ``part`` indexing ``parts``.
        parts: the object's part list (their ``name`` fields name the regions).
        rotation, translation: (3, 3), (3,) the canonical frame in the camera frame of ``P``'s rig.
        P: (3, 4) the view's projection matrix; image_size: (width, height).
    """
    W, H = image_size
    X = mesh.vertices @ np.asarray(rotation).T + np.asarray(translation)
    h = X @ P[:, :3].T + P[:, 3]
    w = h[:, 2]
    xy = h[:, :2] / np.where(np.abs(w) < 1e-12, 1e-12, w)[:, None]
    face, bary, _ = R.rasterize(xy, w, mesh.faces, np.full((H, W), np.inf))
    hit = face >= 0
    part = np.full((H, W), -1)
    part[hit] = mesh.part[face[hit]]
    z_local = np.full((H, W), -np.inf)
    z_local[hit] = (mesh.local[mesh.faces[face[hit]], 2] * bary[hit]).sum(-1)
    names = [str(p.get("name", k)) for k, p in enumerate(parts)]
    out = {"whole": hit}
    for k, name in enumerate(names):
        out[name] = out.get(name, np.zeros((H, W), bool)) | (part == k)
    body = [k for k, n in enumerate(names) if n == "body"]
    top = np.zeros((H, W), bool)
    if body:
        zb = mesh.local[np.unique(mesh.faces[np.isin(mesh.part, body)])][:, 2]
        lo, hi = float(zb.min()), float(zb.max())
        top = np.isin(part, body) & (z_local >= hi - top_band * (hi - lo))
    out["top"] = top | out.get("inside", np.zeros((H, W), bool))
    return out


def _box(mask: np.ndarray) -> np.ndarray:
    ys, xs = np.nonzero(mask)
    if not len(xs):
        return np.full(4, np.nan)
    return np.array([xs.min(), ys.min(), xs.max() + 1.0, ys.max() + 1.0])


def region_boxes(data: GraspDataset, row: int, regions=REGIONS, top_band: float = TOP_BAND
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The boxes of ``regions`` in the row's two images: boxes (len(regions), 2, 4) ``[x0, y0, x1, y1]``
    pixels (left, right; NaN where the region is not visible) and their visible pixel counts
    (len(regions), 2)."""
    object_id = str(data.object_id[row])
    mesh = object_mesh_of(data, object_id)
    parts = data.meta["synthetic"]["objects"][object_id]["parts"]
    rot, tr = object_in_camera(data, [row])
    boxes = np.full((len(regions), 2, 4), np.nan)
    counts = np.zeros((len(regions), 2), np.int64)
    for v, P in enumerate((data.camera.P_left, data.camera.P_right)):
        masks = region_pixels(mesh, parts, rot[0], tr[0], np.asarray(P, float), tuple(data.camera.image_size),
                              top_band)
        for i, name in enumerate(regions):
            m = masks.get(name)
            if m is None:
                raise ValueError(f"region_boxes: object {object_id} has no part {name!r}; its parts: "
                                 f"{sorted(k for k in masks)}")
            boxes[i, v], counts[i, v] = _box(m), int(m.sum())
    return boxes, counts
