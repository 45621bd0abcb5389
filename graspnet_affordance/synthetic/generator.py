"""Synthetic grasp demonstrations in format v1, modelled on the OUGD collection (seed §4.1).

For every object of every category, and every grasp type of the object, the
collection protocol is replayed: the object starts in its frontal view (upright,
upside down or rotated 90 degrees, as the grasp type needs), is tilted towards
and away from the camera about every 20 degrees from top to bottom view and, at
each tilt, turned about its z axis about every 30 degrees; at each view the
demonstrator grasps it. Hand poses are recorded relative to a pose sensor fixed
anywhere on the object (a random rotation and a few cm of translation per
object), so no two objects' frames correspond.

For rotationally symmetric grasp types the demonstrator's hand keeps roughly
its pose relative to the camera while the object turns, so the hand turns about
the symmetry axis in the object frame by minus the turntable angle (plus
jitter); unidirectional types are grasped at the same place every time. Noise:
isotropic Gaussian on the wrist position and a random rotation with Gaussian
axis-angle components on the hand orientation.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import math
import os
import shutil
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from graspnet_affordance import geometry as G
from graspnet_affordance.data.format import Camera, GraspDataset, read_dataset, write_dataset
from graspnet_affordance.synthetic.cache import CacheMismatch, seal_entry, verify_entry
from graspnet_affordance.synthetic.objects import CATEGORIES, DEFAULT_CATEGORIES, WORLDS, ObjectModel, make_object

GENERATOR_VERSION = 1
log = logging.getLogger("graspnet_affordance")

__all__ = ["SyntheticSpec", "generate", "load_or_generate", "stereo_rig", "GENERATOR_VERSION"]


@dataclass
class SyntheticSpec:
    """Everything that determines the synthetic data set's content (hashed for the cache)."""

    categories: list[str] = field(default_factory=lambda: list(DEFAULT_CATEGORIES))
    objects_per_category: int = 5
    samples_per_type: int = 120
    position_noise: float = 0.008  # metres, std of the wrist position
    orientation_noise_deg: float = 7.0  # degrees, std per axis-angle component
    girdle_jitter_deg: float = 10.0  # degrees, hand angle about the axis beyond the turntable angle
    sensor_offset: float = 0.04  # metres, half-width of the sensor's random placement
    image_width: int = 320
    image_height: int = 240
    seed: int = 0
    views_per_type: int = 12  # image triplets rendered per (object, grasp type); 0: no images (no visual stages)
    image_noise: float = 0.0  # sensor noise std of the rendered images, grey levels
    size_spread: float = 1.0  # >1: each object scaled by a log-uniform factor in [1/size_spread, size_spread]
    distractors: int = 0  # objects, boxes and cylinders beside and behind the target in every imaged triplet
    world: str = "primitive"  # primitive: flat-shaded solids; photo: real shapes, shading, textures (docs/world.md)

    def validate(self) -> None:
        unknown = [c for c in self.categories if c not in CATEGORIES]
        if unknown:
            raise ValueError(f"unknown categories {unknown}; known: {', '.join(CATEGORIES)}")
        if self.objects_per_category < 1 or self.samples_per_type < 1:
            raise ValueError("objects_per_category and samples_per_type must be >= 1")
        if self.position_noise < 0 or self.orientation_noise_deg < 0:
            raise ValueError("noise levels must be >= 0")
        if self.views_per_type < 0 or self.image_noise < 0:
            raise ValueError("views_per_type and image_noise must be >= 0")
        if self.distractors < 0:
            raise ValueError(f"distractors must be >= 0, got {self.distractors}")
        if self.size_spread < 1:
            raise ValueError(f"size_spread must be >= 1, got {self.size_spread}")
        if self.world not in WORLDS:
            raise ValueError(f"unknown world {self.world!r}; known: {', '.join(WORLDS)}")

    def digest(self) -> str:
        fields = asdict(self)
        if not self.views_per_type:  # data sets without images keep the digest they had before images existed
            fields.pop("views_per_type")
            fields.pop("image_noise")
        if self.size_spread == 1.0:  # options added later keep the digests of data sets that do not use them
            fields.pop("size_spread")
        if not self.distractors:
            fields.pop("distractors")
        if self.world == "primitive":
            fields.pop("world")
        payload = json.dumps({"version": GENERATOR_VERSION, **fields}, sort_keys=True)
        return hashlib.sha256(payload.encode()).hexdigest()[:16]


def stereo_rig(width: int = 320, height: int = 240, baseline: float = 0.1) -> Camera:
    """A rectified stereo pair with a ~60 degree horizontal field of view."""
    f = 0.5 * width / math.tan(math.radians(30.0))
    K = np.array([[f, 0, 0.5 * width], [0, f, 0.5 * height], [0, 0, 1.0]])
    P_left = np.hstack([K, np.zeros((3, 1))])
    P_right = np.hstack([K, K @ np.array([[-baseline], [0.0], [0.0]])])
    return Camera((width, height), P_left, P_right)


def _t(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x), dtype=torch.float64)


def _axis_quat(axis, angle) -> torch.Tensor:
    """(N, 4) rotations by `angle` (N,) radians about a fixed unit axis (3,)."""
    axis = _t(axis) / np.linalg.norm(axis)
    return G.axis_angle_to_quat(axis * _t(angle)[:, None])


# The camera stands in front of the table looking slightly down at the object.
_CAMERA_POSITION = np.array([0.0, -0.75, 0.35])
_CAMERA_TARGET = np.array([0.0, 0.0, 0.12])


def _camera_in_world() -> tuple[torch.Tensor, torch.Tensor]:
    z = _CAMERA_TARGET - _CAMERA_POSITION
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1)
    return _t(_CAMERA_POSITION), G.matrix_to_quat(_t(R))


_PLACEMENT = {
    "upright": np.eye(3),
    "upside_down": np.diag([1.0, -1.0, -1.0]),
    # 90 degrees counter-clockwise in the image: about the viewing direction (world y).
    "rotated_90": np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]),
}


def _views(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Tilt and turntable angles (radians) of n views following the collection protocol."""
    tilts = np.radians(np.arange(-90.0, 90.1, 20.0))  # 10 tilts, top to bottom view
    turns = np.radians(np.arange(0.0, 360.0, 30.0))  # 12 turns
    grid = np.array([(a, b) for a in tilts for b in turns])
    reps = -(-n // len(grid))
    idx = np.concatenate([rng.permutation(len(grid)) for _ in range(reps)])[:n]
    jitter = np.radians(rng.normal(0.0, 3.0, (n, 2)))
    return grid[idx, 0] + jitter[:, 0], grid[idx, 1] + jitter[:, 1]


def _object_samples(obj: ObjectModel, spec: SyntheticSpec, rng: np.random.Generator, sensor_p, sensor_q):
    """Hand poses in the sensor frame and sensor poses in the left camera frame, per grasp type."""
    n = spec.samples_per_type
    cam_p, cam_q = _camera_in_world()
    out = []
    for gt in obj.grasp_types:
        tilt, turn = _views(n, rng)
        R0 = _t(gt.hand_matrix())
        q_hand = G.matrix_to_quat(R0).expand(n, 4)
        p_wrist = _t(gt.wrist()).expand(n, 3)
        if gt.symmetric:
            # The hand keeps its pose relative to the camera while the object turns.
            phi = -turn + np.radians(rng.normal(0.0, spec.girdle_jitter_deg, n))
            r = _axis_quat(gt.axis, phi)
            c = _t(gt.axis_point)
            p_wrist = G.quat_rotate(r, p_wrist - c) + c
            q_hand = G.quat_multiply(r, q_hand)
        noise = _t(rng.normal(0.0, math.radians(spec.orientation_noise_deg), (n, 3)))
        q_hand = G.quat_multiply(q_hand, G.axis_angle_to_quat(noise))
        p_wrist = p_wrist + _t(rng.normal(0.0, spec.position_noise, (n, 3)))
        # Canonical -> sensor frame: x_S = R_CS^T (x_C - p_CS).
        inv_p, inv_q = G.se3_inverse(sensor_p, sensor_q)
        hp, hq = G.se3_compose(inv_p, inv_q, p_wrist, q_hand)
        # Object (canonical) pose in the world: placement, turn about z, tilt about world x,
        # rotating about the object's centre, which sits 15 cm above the table.
        centre = _t(_object_centre(obj))
        q_c = G.quat_multiply(_axis_quat([1.0, 0, 0], tilt), G.quat_multiply(
            _axis_quat([0, 0, 1.0], turn), G.matrix_to_quat(_t(_PLACEMENT[gt.placement])).expand(n, 4)))
        p_c = -G.quat_rotate(q_c, centre) + _t([0.0, 0.0, 0.15])
        wp, wq = G.se3_compose(p_c, q_c, sensor_p.expand(n, 3), sensor_q.expand(n, 4))
        ip, iq = G.se3_inverse(cam_p, cam_q)
        op, oq = G.se3_compose(ip.expand(n, 3), iq.expand(n, 4), wp, wq)
        out.append((gt, hp.numpy(), G.quat_canonical(hq).numpy(), op.numpy(), G.quat_canonical(oq).numpy(),
                    np.degrees(tilt), np.degrees(turn)))
    return out


def _grasp_type_meta(g) -> dict:
    """The ground truth of a grasp type, in the canonical frame (for tests and renderers)."""
    meta = {"symmetric": g.symmetric, "placement": g.placement, "centre": [float(v) for v in g.centre],
            "reach": float(g.reach)}
    if g.symmetric:
        meta["axis"] = [float(v) for v in g.axis]
        meta["axis_point"] = [float(v) for v in g.axis_point]
    return meta


def _object_centre(obj: ObjectModel) -> np.ndarray:
    pts = np.array([g.centre for g in obj.grasp_types])
    return 0.5 * (pts.min(0) + pts.max(0))


def generate(spec: SyntheticSpec) -> GraspDataset:
    """Generate the data set in memory (deterministic for ``spec.seed``)."""
    spec.validate()
    rng = np.random.default_rng(spec.seed)
    cols = {k: [] for k in ("sid", "obj", "cat", "label", "hp", "hq", "op", "oq", "tilt", "turn")}
    objects_meta = {}
    for cat in spec.categories:
        for k in range(spec.objects_per_category):
            obj = make_object(cat, rng, spec.size_spread, spec.world)
            object_id = f"{cat}_{k + 1}"
            sensor_q = G.random_quaternion((), generator=torch.Generator().manual_seed(int(rng.integers(2**31))),
                                           dtype=torch.float64)
            sensor_p = _t(_object_centre(obj) + rng.uniform(-spec.sensor_offset, spec.sensor_offset, 3))
            meta = obj.to_yaml()
            meta["sensor_in_canonical"] = {"p": sensor_p.tolist(), "q": sensor_q.tolist()}
            meta["grasp_types"] = {g.label: _grasp_type_meta(g) for g in obj.grasp_types}
            objects_meta[object_id] = meta
            for gt, hp, hq, op, oq, tilt, turn in _object_samples(obj, spec, rng, sensor_p, sensor_q):
                n = len(hp)
                cols["sid"] += [f"{object_id}/{gt.label}/{i:03d}" for i in range(n)]
                cols["obj"] += [object_id] * n
                cols["cat"] += [cat] * n
                cols["label"] += [gt.label] * n
                for key, v in (("hp", hp), ("hq", hq), ("op", op), ("oq", oq), ("tilt", tilt), ("turn", turn)):
                    cols[key].append(v)
    cat = {k: np.concatenate(v) if k in ("hp", "hq", "op", "oq", "tilt", "turn") else np.array(v)
           for k, v in cols.items()}
    return GraspDataset(
        root=None, name=f"synthetic-ougd-{spec.digest()}", units="metres", sample_id=cat["sid"],
        object_id=cat["obj"], hand_p=cat["hp"], hand_q=cat["hq"], category=cat["cat"], grasp_label=cat["label"],
        obj_p=cat["op"], obj_q=cat["oq"], camera=stereo_rig(spec.image_width, spec.image_height),
        extra_columns={"view_tilt_deg": np.round(cat["tilt"], 3).astype(str),
                       "view_turn_deg": np.round(cat["turn"], 3).astype(str)},
        meta={"synthetic": {"generator_version": GENERATOR_VERSION, "spec": asdict(spec), "objects": objects_meta}},
    )


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def write_synthetic(spec: SyntheticSpec, root: str | os.PathLike, progress: bool = True) -> Path:
    """Generate and write the data set to ``root`` (with a manifest of its content hash).

    With ``spec.views_per_type > 0`` the image triplets are rendered too (``synthetic.images.add_images``).
    """
    root = Path(root)
    data = generate(spec)
    if spec.views_per_type:
        from graspnet_affordance.synthetic.images import add_images

        data = add_images(data, root, views_per_type=spec.views_per_type, seed=spec.seed,
                          noise_std=spec.image_noise, progress=progress, distractors=spec.distractors,
                          world=spec.world)
    write_dataset(data, root)
    manifest = {"spec": asdict(spec), "generator_version": GENERATOR_VERSION, "digest": spec.digest(),
                "samples_sha256": _sha256(root / "samples.csv")}
    (root / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return root


def default_cache_dir() -> Path:
    return Path(os.environ.get("GRASPNET_CACHE", Path.home() / ".cache" / "graspnet_affordance")) / "synthetic"


def load_or_generate(spec: SyntheticSpec, cache_dir: str | os.PathLike | None = None, verify: str = "sample",
                     progress: bool = True) -> GraspDataset:
    """The data set for ``spec``: read from the cache, or generated into it on first use.

    The cache directory is named by the spec's hash. It is generated into a temporary directory
    that is renamed into place when whole, by one process at a time (a lock file beside it), so
    that jobs of a multirun asking for the same data set at once generate it once and all read
    the same copy; a generation that was killed leaves a temporary directory that the next one
    removes. The entry's files are read-only and listed with their sizes and sha256 in its manifest; each use
    checks it (:func:`~graspnet_affordance.synthetic.cache.verify_entry` at ``verify`` depth: ``sample`` or
    ``full``), and an entry that differs is generated again, with one warning that names the file.
    """
    spec.validate()
    base = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    root = base / spec.digest()
    if not _usable(root, verify):
        base.mkdir(parents=True, exist_ok=True)
        with _exclusive(base / f".{spec.digest()}.lock"):
            if not _usable(root, verify, warn=True):  # not (re)written by another process while this one waited
                _generate_into(spec, base, root, progress)
    return read_dataset(root)


def _usable(root: Path, depth: str, warn: bool = False) -> bool:
    """Whether the cache entry at ``root`` exists and matches its manifest (``warn``: say which file does not)."""
    if not root.exists():
        return False
    try:
        verify_entry(root, depth)
        return True
    except CacheMismatch as err:
        if warn:
            log.warning("synthetic data set cache %s: %s: %s; generating it again", root, err.path.relative_to(root)
                        if err.path.is_relative_to(root) else err.path, err.reason)
        return False


def _generate_into(spec: SyntheticSpec, base: Path, root: Path, progress: bool = True) -> None:
    prefix = f".{spec.digest()}."
    for stale in base.glob(prefix + "*"):  # left by a generation that was killed (the lock is ours)
        if stale.is_dir():
            shutil.rmtree(stale, ignore_errors=True)
    if root.exists():  # a damaged entry: set aside whole, then removed
        aside = Path(tempfile.mkdtemp(dir=base, prefix=prefix))
        os.replace(root, aside / "damaged")
        shutil.rmtree(aside, ignore_errors=True)
    log.info("generating synthetic data set %s into %s", spec.digest(), base)
    tmp = Path(tempfile.mkdtemp(dir=base, prefix=prefix))
    try:
        write_synthetic(spec, tmp, progress=progress)
        seal_entry(tmp, json.loads((tmp / "manifest.json").read_text()))
        os.replace(tmp, root)
    except OSError:
        shutil.rmtree(tmp, ignore_errors=True)
        if not root.exists():
            raise
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


@contextlib.contextmanager
def _exclusive(lock_path: Path):
    """Hold an exclusive lock on ``lock_path`` (``flock``: released when the process dies, so a killed
    holder never blocks the others). Without ``fcntl`` or file locks the atomic rename alone keeps the
    cache whole (two processes may then both generate)."""
    try:
        import fcntl
    except ImportError:
        yield
        return
    with open(lock_path, "a") as fh:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        except OSError:  # a file system without locks (some network mounts): the rename still keeps it whole
            yield
            return
        try:
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
