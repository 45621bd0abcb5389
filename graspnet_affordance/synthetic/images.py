"""Image triplets for a synthetic data set (seed §4.1-4.2): rendered, written as PNG, listed in format v1.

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
import os
import re
import warnings
import zlib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import cv2
import numpy as np
import torch

from graspnet_affordance import geometry as G
from graspnet_affordance.data.format import GraspDataset
from graspnet_affordance.io import atomic_write
from graspnet_affordance.progress import bar as progress_bar
from graspnet_affordance.synthetic import photo as PH
from graspnet_affordance.synthetic import render as R
from graspnet_affordance.synthetic import textures as T
from graspnet_affordance.synthetic.objects import WORLDS
from graspnet_affordance.synthetic.parts import object_in_camera
from graspnet_affordance.vision.aspects import camera_in_object, farthest_point_sampling, pad_groups
from graspnet_affordance.vision.contact import (
    fit_colour_model,
    shadow_features,
    skin_features,
)

__all__ = ["add_images", "select_views", "write_png", "CONTACT_COLUMNS"]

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
    hp, hq = G.se3_compose(t(data.obj_p[rows]), t(data.obj_q[rows]), t(data.hand_p[rows]), t(data.hand_q[rows]))
    return object_in_camera(data, rows, objects_meta), (G.quat_to_matrix(hq).numpy(), hp.numpy())


_WORKER: dict = {}


def _renderer(camera, scene, noise_std: float, world: str):
    """The world's stereo renderer (``primitive``: ``render.StereoRenderer``; ``photo``: ``photo.PhotoRenderer``)."""
    cls = PH.PhotoRenderer if world == "photo" else R.StereoRenderer
    return cls(camera.P_left, camera.P_right, tuple(camera.image_size), scene, noise_std)


def _init_worker(camera, scene, noise_std, objects_meta, world="primitive"):
    torch.set_num_threads(1)
    _WORKER["renderer"] = _renderer(camera, scene, noise_std, world)
    _WORKER["objects"] = objects_meta
    _WORKER["meshes"] = {}
    _WORKER["world"] = world


def _object_layer(object_id: str):
    cache = _WORKER["meshes"]
    if object_id not in cache:
        m = _WORKER["objects"][object_id]
        if _WORKER["world"] == "photo":
            seed = zlib.crc32(object_id.encode())
            cache[object_id] = (R.object_mesh(m["parts"], PH.PhotoLook().segments),
                                T.object_surface(m["parts"], m["colours"], seed))
        else:
            cache[object_id] = (R.object_mesh(m["parts"]), R.object_albedo(m["parts"], m["colours"]))
    return cache[object_id]


def _hand_layer(reach: float):
    key = ("hand", round(reach, 4))
    cache = _WORKER["meshes"]
    if key not in cache:
        if _WORKER["world"] == "photo":
            cache[key] = (PH.photo_hand_mesh(reach), PH.skin_surface())
        else:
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
        front = None
        if _WORKER["world"] == "photo":  # clutter may hide part of the target, never the grasp region or hand
            centre = rend.to_world((hand_pose[0] @ np.array([0.0, 0.0, reach]) + hand_pose[1])[None])[0]
            front = R.FrontPlacement(rend.scene.front_share, centre, rend.to_world(hand.vertices), PH.distractor_item)
        placed = R.place_distractors(np.random.default_rng([noise_seed, 11]), rend.to_world(obj.vertices),
                                     _distractor_pool(_WORKER["objects"][object_id].get("category")), distractors,
                                     front=front)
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


def _check_renderable(data: GraspDataset, distractors: int) -> dict:
    """The generator's object geometry (``meta["synthetic"]["objects"]``), once the data set is known renderable."""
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
    return objects_meta


def _render_jobs(data: GraspDataset, root: Path, rows: np.ndarray, objects_meta: dict, seed: int,
                 distractors: int) -> tuple[list, dict]:
    """One job per imaged row (what :func:`_render_sample` reads), and each row's image path stem."""
    obj_pose, hand_pose = _object_poses(data, rows, objects_meta)
    labels = data.grasp_label if data.grasp_label is not None else np.full(len(data), "")
    jobs, rels = [], {}
    for k, i in enumerate(rows):
        rel = f"images/{_safe_path(data.sample_id[i])}"
        rels[i] = rel
        gmeta = objects_meta[data.object_id[i]].get("grasp_types", {}).get(labels[i], {})
        jobs.append((root, rel, data.object_id[i], float(gmeta.get("reach", 0.085)),
                     (obj_pose[0][k], obj_pose[1][k]), (hand_pose[0][k], hand_pose[1][k]),
                     int(seed) * 1_000_003 + int(i), int(distractors)))
    return jobs, rels


def _run_jobs(jobs: list, init: tuple, workers: int, progress: bool) -> tuple[list, list, list]:
    """Render every job (in ``workers`` processes when there are several), with one progress bar; per job its
    skin pixels, shadow pixel pairs and error (None when it rendered)."""
    skin, shadow, errors = [], [], []
    bar = progress_bar(desc="dataset: rendering triplets", enabled=progress, total=len(jobs))
    if workers > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(workers, initializer=_init_worker, initargs=init) as pool:
            for sk, sh, e in pool.map(_render_one, jobs, chunksize=8):
                skin.append(sk)
                shadow.append(sh)
                errors.append(e)
                bar.update(1)
    else:
        _init_worker(*init)
        for job in jobs:
            sk, sh, e = _render_one(job)
            skin.append(sk)
            shadow.append(sh)
            errors.append(e)
            bar.update(1)
    bar.close()
    return skin, shadow, errors


def _with_image_columns(data: GraspDataset, rows: np.ndarray, rels: dict, distractors: int) -> GraspDataset:
    """A copy of ``data`` whose image and contact-mask columns list the rendered rows' files (empty elsewhere)."""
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
    return out


def _vision_meta(skin: list, shadow: list, views_per_type: int, seed: int, noise_std: float, distractors: int,
                 world: str = "primitive") -> dict:
    """``meta["vision"]``: how the images were made, and the skin and shadow colour models of Algorithm 1 fitted
    from the renderer's labelled pixels."""
    skin_px, shadow_px = np.concatenate(skin), np.concatenate(shadow)
    vision = {"views_per_type": int(views_per_type), "render_seed": int(seed), "noise_std": float(noise_std)}
    if distractors:
        vision["distractors"] = int(distractors)
    if world != "primitive":
        vision["world"] = world
    if len(skin_px) >= 3:
        vision["skin_model"] = fit_colour_model(skin_features(skin_px)).to_dict()
    if len(shadow_px) >= 4:
        vision["shadow_model"] = fit_colour_model(shadow_features(shadow_px[:, 0], shadow_px[:, 1])).to_dict()
    return vision


def add_images(data: GraspDataset, root: str | os.PathLike, views_per_type: int = 12, seed: int = 0,
               progress: bool = True, workers: int | None = None, noise_std: float = 0.0,
               distractors: int = 0, world: str | None = None) -> GraspDataset:
    """Render image triplets for a synthetic data set into ``root/images`` (PNG, atomic writes).

    Args:
        data: a data set from ``synthetic.generator.generate`` (needs ``meta["synthetic"]["objects"]``,
            object poses and the stereo rig).
        root: the data set directory; images go to ``root/images/...``.
        views_per_type: protocol views imaged per (object, grasp type).
        seed: background clutter and sensor-noise seed; also shifts the chosen views.
        progress: show a progress bar (stderr).
        workers: rendering processes (default: the CPU count, at most 8).
        noise_std: sensor noise std in grey levels (0 by default: sigma = 1 more than doubles the PNG size).
        distractors: objects of other categories, boxes and cylinders placed beside and behind the target in
            all three images of each triplet (``render.place_distractors``); each triplet then has its own
            background pair. 0: the shared background of the table scene alone. In the photo world some of
            them may stand in front of the target and hide part of it, never its grasp region.
        world: ``primitive`` (flat-shaded solids, ``render.StereoRenderer``) or ``photo`` (the objects' photo
            shapes shaded, textured, anti-aliased, with soft shadows, blur and sensor noise: ``photo.PhotoRenderer``);
            default: the world the data set was generated in (``meta["synthetic"]["spec"]["world"]``).
    Returns:
        A copy of ``data`` with image columns filled for the imaged samples (empty otherwise), the
        contact-mask columns, and ``meta["vision"]`` holding the fitted skin and shadow models.
    """
    root = Path(root)
    objects_meta = _check_renderable(data, distractors)
    if world is None:
        world = ((data.meta.get("synthetic") or {}).get("spec") or {}).get("world", "primitive")
    if world not in WORLDS:
        raise ValueError(f"unknown world {world!r}; known: {', '.join(WORLDS)}")
    rows = np.flatnonzero(select_views(data, views_per_type, seed))
    if not len(rows):
        raise ValueError(f"views_per_type={views_per_type}: no sample lies in the chosen views of the 10 x 12 "
                         "protocol grid (too few samples per grasp type); raise views_per_type or samples_per_type")
    jobs, rels = _render_jobs(data, root, rows, objects_meta, seed, distractors)
    scene = PH.PhotoScene(seed=seed) if world == "photo" else R.TableScene(seed=seed)
    if not distractors:
        renderer = _renderer(data.camera, scene, noise_std, world)
        for v, side in enumerate(_SIDES):
            write_png(root / f"images/background_{side}.png", renderer.background(v).rgb)
    init = (data.camera, scene, noise_std, objects_meta, world)
    skin, shadow, errors = _run_jobs(jobs, init, workers or min(8, os.cpu_count() or 1), progress)
    failed = [i for i, e in zip(rows, errors, strict=True) if e is not None]
    if failed:
        first = next(e for e in errors if e is not None)
        warnings.warn(f"{len(failed)} of {len(rows)} samples could not be rendered and have no images; "
                      f"first ({data.sample_id[failed[0]]}): {first}", stacklevel=2)
        rows = np.setdiff1d(rows, failed)
    out = _with_image_columns(data, rows, rels, distractors)
    out.meta = {**data.meta, "vision": _vision_meta(skin, shadow, views_per_type, seed, noise_std, distractors, world)}
    return out
