"""Image triplets for a synthetic data set, and the ImageDataModule that serves them (seed §4.1-4.3, §7.1).

:func:`add_images` renders, for a chosen subset of samples, the stereo pairs of the
object alone and of the object grasped by the hand (the background pair is shared
by the whole data set), writes them as PNG under ``root/images`` and fills the
format-v1 image columns. Only ``views_per_type`` views per (object, grasp type)
are imaged: the same protocol views (tilt x turn cells) for every type of every
object, spread over the aspect sphere by farthest-point selection, so that every
imaged sample has imaged neighbours of the other types at the same aspect, which
is what ground-truth box synthesis (§4.3) needs.

For tests the renderer's exact contact masks (object pixels of the object-only
image that are hand pixels in the grasp image) go to the extra columns
``mask_contact_left`` / ``mask_contact_right``; the skin and shadow colour
models of Algorithm 1 are fitted from the renderer's known skin and shadow
pixels (the seed's "manually selected pixels") and kept in ``meta["vision"]``.
"""

from __future__ import annotations

import copy
import math
import os
import re
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import cv2
import numpy as np
import pytorch_lightning as pl
import torch

from graspnet_affordance import geometry as G
from graspnet_affordance.data.format import GraspDataset
from graspnet_affordance.io import atomic_write
from graspnet_affordance.vision import render as R
from graspnet_affordance.vision.aspects import camera_in_object, cluster_aspects, farthest_point_sampling, pad_groups
from graspnet_affordance.vision.boxes import BoxSamples, BoxSynthesis, shared_partners, synthesize_boxes
from graspnet_affordance.vision.contact import (
    ContactParams,
    extract_regions,
    fit_colour_model,
    read_rgb,
    shadow_features,
    skin_features,
)
from graspnet_affordance.vision.type_geometry import estimate_type_geometry

__all__ = ["add_images", "select_views", "write_png", "read_view", "view_contours", "ImageDataModule",
           "CONTACT_COLUMNS"]

CONTACT_COLUMNS = ("mask_contact_left", "mask_contact_right")
_SIDES = ("left", "right")


def write_png(path: Path, image: np.ndarray, durable: bool = False) -> None:
    """Write an RGB (H, W, 3) or grey (H, W) uint8 image as PNG, atomically (temporary file, rename).

    ``durable`` also fsyncs (survives power loss); thousands of small images skip it, since an
    interrupted run leaves no partial PNG either way.
    """
    img = image[..., ::-1] if image.ndim == 3 else image
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img))
    if not ok:
        raise OSError(f"PNG encoding failed for {path}")
    if durable:
        atomic_write(path, lambda fh: fh.write(buf.tobytes()))
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_bytes(buf.tobytes())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def read_view(data: GraspDataset, column: str, row: int) -> np.ndarray:
    """The RGB (H, W, 3) uint8 image ``column`` (e.g. ``img_obj_left``) of sample ``row``."""
    return read_rgb(data.image_path(column, row), data.sample_id[row], column)


def view_contours(data: GraspDataset, column: str, row: int, pas=None, shadow=None):
    """The PAS of the object image ``column`` (``img_obj_left|right``) of sample ``row``, with its triplet's
    background (and, given a ``shadow`` colour model, the cast shadow) greyed out as ``pas``
    (:class:`~graspnet_affordance.detection.PASConfig`) says."""
    from graspnet_affordance.detection import PASConfig, image_pas

    pas = pas or PASConfig()
    bg = column.replace("img_obj_", "img_bg_")
    background = read_view(data, bg, row) if pas.suppress_background else None
    return image_pas(read_view(data, column, row), background, pas, shadow)


def _protocol_cells(tilt_deg: np.ndarray, turn_deg: np.ndarray) -> np.ndarray:
    """(S,) index of each sample's protocol cell: tilts every 20 deg from -90, turns every 30 deg."""
    ti = np.clip(np.rint((tilt_deg + 90.0) / 20.0), 0, 9).astype(int)
    tu = np.rint(np.mod(turn_deg, 360.0) / 30.0).astype(int) % 12
    return ti * 12 + tu


def select_views(data: GraspDataset, views_per_type: int, seed: int = 0) -> np.ndarray:
    """(S,) bool: the samples to image.

    With the protocol columns (``view_tilt_deg``, ``view_turn_deg``) the same ``views_per_type``
    cells of the tilt x turn grid are chosen for all (object, grasp type) groups, spread by
    farthest-point selection of the cells' view directions; every sample in a chosen cell is
    imaged. Without them, views are spread within each group by farthest-point selection of
    the camera directions in the object frame.
    """
    S = len(data)
    if views_per_type < 1:
        raise ValueError(f"views_per_type must be >= 1, got {views_per_type}")
    if data.obj_p is None or data.obj_q is None:
        raise ValueError("imaging needs object poses in the camera frame (obj_* columns)")
    extra = data.extra_columns
    if "view_tilt_deg" in extra and "view_turn_deg" in extra:
        cells = _protocol_cells(extra["view_tilt_deg"].astype(float), extra["view_turn_deg"].astype(float))
        tilt = np.radians(np.arange(10) * 20.0 - 90.0).repeat(12)
        turn = np.radians(np.tile(np.arange(12) * 30.0, 10))
        u = np.stack([np.cos(tilt) * np.sin(turn), -np.cos(tilt) * np.cos(turn), np.sin(tilt)], -1)
        start = torch.tensor([(5 * 12 + seed) % 120])  # the frontal view, shifted by the seed
        chosen = farthest_point_sampling(torch.tensor(u)[None], min(views_per_type, 120), start=start)[0]
        return np.isin(cells, chosen.numpy())
    d, _ = camera_in_object(torch.as_tensor(data.obj_p), torch.as_tensor(data.obj_q))
    labels = data.grasp_label if data.grasp_label is not None else np.zeros(S, str)
    _, group = np.unique(np.char.add(data.object_id.astype(str), "\x00" + labels.astype(str)), return_inverse=True)
    _, row, col, mask = pad_groups(torch.as_tensor(group))
    padded = torch.zeros(*mask.shape, 3, dtype=d.dtype)
    padded[row, col] = d
    idx = farthest_point_sampling(padded, views_per_type, mask)
    slot = torch.full(mask.shape, -1, dtype=torch.long)
    slot[row, col] = torch.arange(S)
    picked = slot.gather(1, idx.clamp_min(0))[idx >= 0]
    out = np.zeros(S, bool)
    out[picked.numpy()] = True
    return out


def _safe_path(sample_id: str) -> str:
    return "/".join(re.sub(r"[^A-Za-z0-9_.-]", "_", s) or "_" for s in str(sample_id).split("/"))


def _object_poses(data: GraspDataset, rows: np.ndarray, objects_meta: dict):
    """Per row: canonical-object pose and hand pose in the left camera frame, as (R, t) arrays."""
    t = lambda a: torch.as_tensor(np.asarray(a, float))  # noqa: E731
    sp = t([objects_meta[o]["sensor_in_canonical"]["p"] for o in data.object_id[rows]])
    sq = t([objects_meta[o]["sensor_in_canonical"]["q"] for o in data.object_id[rows]])
    op, oq = t(data.obj_p[rows]), t(data.obj_q[rows])
    ip, iq = G.se3_inverse(sp, sq)  # canonical in sensor
    cp, cq = G.se3_compose(op, oq, ip, iq)
    hp, hq = G.se3_compose(op, oq, t(data.hand_p[rows]), t(data.hand_q[rows]))
    return (G.quat_to_matrix(cq).numpy(), cp.numpy()), (G.quat_to_matrix(hq).numpy(), hp.numpy())


_WORKER: dict = {}


def _init_worker(camera, scene, noise_std, objects_meta):
    torch.set_num_threads(1)
    _WORKER["renderer"] = R.StereoRenderer(camera.P_left, camera.P_right, tuple(camera.image_size), scene, noise_std)
    _WORKER["objects"] = objects_meta
    _WORKER["meshes"] = {}


def _object_layer(object_id: str):
    cache = _WORKER["meshes"]
    if object_id not in cache:
        m = _WORKER["objects"][object_id]
        cache[object_id] = (R.object_mesh(m["parts"]), R.object_albedo(m["parts"], m["colours"]))
    return cache[object_id]


def _hand_layer(reach: float):
    key = ("hand", round(reach, 4))
    cache = _WORKER["meshes"]
    if key not in cache:
        cache[key] = (R.hand_mesh(reach), lambda part, xyz: np.broadcast_to(R.SKIN_ALBEDO, (len(part), 3)))
    return cache[key]


def _render_one(job):
    """Render and write one sample's images; (skin pixels, shadow pixels, None) or (.., .., error)."""
    try:
        return (*_render_sample(job), None)
    except (ValueError, OSError, np.linalg.LinAlgError) as err:  # one bad sample never aborts the run
        return np.zeros((0, 3), np.uint8), np.zeros((0, 2, 3), np.uint8), f"{type(err).__name__}: {err}"


def _distractor_pool(category: str) -> list:
    """Standing meshes and albedos of the objects of every other category (cached per worker)."""
    key = ("pool", category)
    cache = _WORKER["meshes"]
    if key not in cache:
        cache[key] = [(R.standing_mesh(_object_layer(o)[0])[0], _object_layer(o)[1])
                      for o, m in sorted(_WORKER["objects"].items()) if m.get("category") != category]
    return cache[key]


def _render_sample(job):
    """Render and write one sample's images and two contact masks; returns colour-model pixels.

    Without distractors the background pair is the data set's shared one; with them each triplet gets its
    own background pair showing the distractors (the three images of a triplet show the same scene)."""
    root, rel, object_id, reach, obj_pose, hand_pose, noise_seed, distractors = job
    rend = _WORKER["renderer"]
    om, oa = _object_layer(object_id)
    hm, ha = _hand_layer(reach)
    obj = om.transformed(*obj_pose)
    hand = hm.transformed(*hand_pose)
    rng = np.random.default_rng(noise_seed)
    scene = []
    if distractors:
        placed = R.place_distractors(np.random.default_rng([noise_seed, 11]), rend.to_world(obj.vertices),
                                     _distractor_pool(_WORKER["objects"][object_id].get("category")), distractors)
        scene = [(rend.to_camera(m), a, R.LABEL_CLUTTER) for m, a in placed]
    skin, shadow = [], []
    for v, side in enumerate(_SIDES):
        if scene:
            fb = rend.render(scene, v, noise_seed=(noise_seed, 5, v))
            write_png(root / f"{rel}_bg_{side}.png", fb.rgb)
        else:
            fb = rend.background(v)
        fo = rend.render([(obj, oa, R.LABEL_OBJECT)], v, noise_seed=noise_seed * 4 + v, over=fb if scene else None)
        fg = rend.render([(hand, ha, R.LABEL_HAND)], v, noise_seed=noise_seed * 4 + 2 + v, over=fo)
        contact = (fo.label == R.LABEL_OBJECT) & (fg.label == R.LABEL_HAND)
        write_png(root / f"{rel}_obj_{side}.png", fo.rgb)
        write_png(root / f"{rel}_grasp_{side}.png", fg.rgb)
        write_png(root / f"{rel}_contact_{side}.png", contact.astype(np.uint8) * 255)
        # A few labelled pixels per image for the colour models (the "manually selected" pixels).
        hand_px = fg.rgb[fg.label == R.LABEL_HAND]
        if len(hand_px):
            skin.append(hand_px[rng.integers(0, len(hand_px), min(40, len(hand_px)))])
        sh = (fo.label == R.LABEL_SHADOW) & (fb.label != R.LABEL_SHADOW)  # the object's shadow, not a distractor's
        if sh.any():
            k = rng.integers(0, int(sh.sum()), min(40, int(sh.sum())))
            shadow.append(np.stack([fo.rgb[sh][k], fb.rgb[sh][k]], 1))
    return (np.concatenate(skin) if skin else np.zeros((0, 3), np.uint8),
            np.concatenate(shadow) if shadow else np.zeros((0, 2, 3), np.uint8))


def add_images(data: GraspDataset, root: str | os.PathLike, views_per_type: int = 12, seed: int = 0,
               progress: bool = True, workers: int | None = None, noise_std: float = 0.0,
               distractors: int = 0) -> GraspDataset:
    """Render image triplets for a synthetic data set into ``root/images`` (PNG, atomic writes).

    Args:
        data: a data set from ``data.synthetic.generate`` (needs ``meta["synthetic"]["objects"]``,
            object poses and the stereo rig).
        root: the data set directory; images go to ``root/images/...``.
        views_per_type: protocol views imaged per (object, grasp type).
        seed: background clutter and sensor-noise seed; also shifts the chosen views.
        progress: print a progress line to stderr.
        workers: rendering processes (default: the CPU count, at most 8).
        noise_std: sensor noise std in grey levels (0 by default: sigma = 1 more than doubles the PNG size).
        distractors: objects of other categories, boxes and cylinders placed beside and behind the target in
            all three images of each triplet (``render.place_distractors``); each triplet then has its own
            background pair. 0: the shared background of the table scene alone.
    Returns:
        A copy of ``data`` with image columns filled for the imaged samples (empty otherwise), the
        contact-mask columns, and ``meta["vision"]`` holding the fitted skin and shadow models.
    """
    root = Path(root)
    objects_meta = (data.meta.get("synthetic") or {}).get("objects")
    if not objects_meta:
        raise ValueError("add_images renders synthetic data sets only: meta['synthetic']['objects'] is missing")
    if data.camera is None:
        raise ValueError("add_images needs the stereo rig (data.camera)")
    missing = sorted(set(data.object_id) - set(objects_meta))
    if missing:
        raise ValueError(f"no geometry in meta['synthetic']['objects'] for objects {missing[:5]}")
    if distractors < 0:
        raise ValueError(f"distractors must be >= 0, got {distractors}")
    imaged = select_views(data, views_per_type, seed)
    rows = np.flatnonzero(imaged)
    if not len(rows):
        raise ValueError(f"views_per_type={views_per_type}: no sample lies in the chosen views of the 10 x 12 "
                         "protocol grid (too few samples per grasp type); raise views_per_type or samples_per_type")
    obj_pose, hand_pose = _object_poses(data, rows, objects_meta)
    scene = R.TableScene(seed=seed)
    labels = data.grasp_label if data.grasp_label is not None else np.full(len(data), "")
    jobs = []
    rels = {}
    for k, i in enumerate(rows):
        rel = f"images/{_safe_path(data.sample_id[i])}"
        rels[i] = rel
        gmeta = objects_meta[data.object_id[i]].get("grasp_types", {}).get(labels[i], {})
        jobs.append((root, rel, data.object_id[i], float(gmeta.get("reach", 0.085)),
                     (obj_pose[0][k], obj_pose[1][k]), (hand_pose[0][k], hand_pose[1][k]),
                     int(seed) * 1_000_003 + int(i), int(distractors)))
    renderer = R.StereoRenderer(data.camera.P_left, data.camera.P_right, tuple(data.camera.image_size), scene,
                                noise_std)
    if not distractors:
        for v, side in enumerate(_SIDES):
            write_png(root / f"images/background_{side}.png", renderer.background(v).rgb)
    workers = workers or min(8, os.cpu_count() or 1)
    skin, shadow, errors = [], [], []
    t0 = time.perf_counter()
    init = (data.camera, scene, noise_std, objects_meta)
    if workers > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(workers, initializer=_init_worker, initargs=init) as pool:
            results = pool.map(_render_one, jobs, chunksize=8)
            for n, (s, h, e) in enumerate(results, 1):
                skin.append(s)
                shadow.append(h)
                errors.append(e)
                _progress(progress, n, len(jobs), t0)
    else:
        _init_worker(*init)
        for n, job in enumerate(jobs, 1):
            s, h, e = _render_one(job)
            skin.append(s)
            shadow.append(h)
            errors.append(e)
            _progress(progress, n, len(jobs), t0)
    failed = [i for i, e in zip(rows, errors, strict=True) if e is not None]
    if failed:
        first = next(e for e in errors if e is not None)
        warnings.warn(f"{len(failed)} of {len(rows)} samples could not be rendered and have no images; "
                      f"first ({data.sample_id[failed[0]]}): {first}", stacklevel=2)
        rows = np.setdiff1d(rows, failed)
    out = copy.copy(data)
    out.images = dict(data.images)
    out.extra_columns = dict(data.extra_columns)
    S = len(data)
    for kind in ("bg", "obj", "grasp"):
        for side in _SIDES:
            col = np.full(S, "", dtype=object)
            for i in rows:
                shared = kind == "bg" and not distractors
                col[i] = f"images/background_{side}.png" if shared else f"{rels[i]}_{kind}_{side}.png"
            out.images[f"img_{kind}_{side}"] = col.astype(str)
    for side, name in zip(_SIDES, CONTACT_COLUMNS, strict=True):
        col = np.full(S, "", dtype=object)
        for i in rows:
            col[i] = f"{rels[i]}_contact_{side}.png"
        out.extra_columns[name] = col.astype(str)
    skin_px = np.concatenate(skin)
    shadow_px = np.concatenate(shadow)
    vision = {"views_per_type": int(views_per_type), "render_seed": int(seed), "noise_std": float(noise_std)}
    if distractors:
        vision["distractors"] = int(distractors)
    if len(skin_px) >= 3:
        vision["skin_model"] = fit_colour_model(skin_features(skin_px)).to_dict()
    if len(shadow_px) >= 4:
        vision["shadow_model"] = fit_colour_model(shadow_features(shadow_px[:, 0], shadow_px[:, 1])).to_dict()
    out.meta = {**data.meta, "vision": vision}
    return out


def _progress(enabled: bool, n: int, total: int, t0: float) -> None:
    if enabled and (n == total or n % max(1, total // 20) == 0):
        rate = n / max(time.perf_counter() - t0, 1e-9)
        eta = (total - n) / max(rate, 1e-9)
        print(f"\rrendering {n}/{total} samples ({rate:.1f}/s, {math.ceil(eta)} s left)", end="" if n < total else "\n",
              file=sys.stderr, flush=True)


class _Fragments(torch.utils.data.Dataset):
    """One item per (group, aspect cluster): the grasp-region crops of its object-only images."""

    def __init__(self, module: ImageDataModule):
        self.m = module

    def __len__(self):
        return len(self.m.clusters)

    def __getitem__(self, k):
        c = self.m.clusters[k]
        crops = []
        for i, box in zip(c["rows"], c["boxes"], strict=True):
            img = read_rgb(self.m.data.image_path("img_obj_left", i), self.m.data.sample_id[i], "img_obj_left")
            x0, y0, x1, y1 = box.astype(int)
            crops.append(img[y0:y1, x0:x1])
        return {**c, "fragments": crops}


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
        workers: processes for grasp-region extraction.
        orientation_free: categories whose grasps are judged by IoU only (the seed's balls).
    """

    def __init__(self, data: GraspDataset, groups: np.ndarray | None = None, symmetric: np.ndarray | None = None,
                 axis: np.ndarray | None = None, test_rows: np.ndarray | None = None, params=None,
                 alpha_deg: float = 10.0, beta_deg: float = 25.0, bandwidth_unidirectional: float = 0.45,
                 bandwidth_symmetric: float = 0.26, workers: int = 1, orientation_free: tuple[str, ...] = ("ball",)):
        super().__init__()
        self.workers = workers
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
        table = extract_regions(d, self.params, workers=self.workers)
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
        self.clusters = []
        for k in np.unique(key):
            r = rows[key == k]
            self.clusters.append({"group": str(self.vocabulary[gidx[r[0]]]), "cluster": int(self.aspect_cluster[r[0]]),
                                  "rows": r, "boxes": self.region_boxes[r, 0]})
        imaged = np.flatnonzero(d.images["img_obj_left"] != "")
        self.test_rows = imaged if self._test_rows is None else np.asarray(self._test_rows)
        cats = np.array([v.partition("/")[0] for v in self.vocabulary])
        labs = np.array([v.partition("/")[2] for v in self.vocabulary])
        P = np.stack([d.camera.P_left, d.camera.P_right])
        syn = synthesize_boxes(BoxSamples(self.region_boxes, d.object_id, gidx, d.obj_p, d.obj_q,
                                          self.geometry.placement), P,
                               targets=self.test_rows, n_types=len(self.vocabulary),
                               partners=shared_partners(cats, labs, list(self.vocabulary)),
                               config=BoxSynthesis(alpha_deg=self.alpha_deg, beta_deg=self.beta_deg))
        self.gt_boxes, self.gt_neighbour = syn.boxes, syn.neighbour

    def ground_truth(self, k: int):
        """Ground truth of test image ``k`` (an index into ``test_rows``) per grasp type of the vocabulary (G):
        boxes (G, 2, 4) in both images (NaN where the type has no neighbour), the neighbour's camera-frame hand
        orientation (G, 4), girdle flag (G,) with the girdle's axes (G, 2, 4) for rotationally symmetric types
        (their symmetry axis in the left camera frame), and an orientation-free flag (G,) (balls: IoU only).
        What Algorithm 9 compares a match with, in validation (model filtering) and in evaluation alike."""
        from graspnet_affordance.assessment import GroundTruth, girdle_axes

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
