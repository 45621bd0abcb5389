"""Grasp-region extraction by image differencing (seed §4.2, Algorithm 1, Fig. 4.2).

From a triplet (background, object only, object grasped) the grasp region is the
part of the object occluded by the hand:

1. pixels of the object image explained by the skin or shadow colour models are
   removed (set to the background), so a supporting hand or the object's shadow
   does not count as object;
2. grasp - object, thresholded, eroded and dilated: the grasping hand and arm;
3. object - background, thresholded, eroded and dilated: the object;
4. the intersection, and its largest blob, whose bounding box is the grasp region.

Colour models are Gaussians fitted from labelled pixels; a pixel "is" skin when its
Mahalanobis distance is within a threshold, which is the seed's likelihood
threshold (a Gaussian's likelihood is monotone in it) in a unit that does not
depend on the covariance's determinant. Skin lives in normalised rg chromaticity
(brightness-free, so shading does not matter); a shadow is a darkening of what
lies under it with its chroma kept, so the shadow model lives in the per-channel
log ratio of a pixel to the same pixel without the shadow.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np

from graspnet_affordance.data.images import ImageProblem, read_rgb
from graspnet_affordance.vision.boxes import box_from_mask

__all__ = ["ContactParams", "ColourModel", "GraspRegion", "ImageProblem", "fit_colour_model", "skin_features",
           "shadow_features", "extract_grasp_region", "extract_regions", "read_rgb", "suppress_background"]


@dataclass
class ContactParams:
    """Thresholds and morphology of Algorithm 1 (per data set; grey levels are 0..255)."""

    hand_threshold: float = 12.0  # max |grasp - object| over channels for a hand pixel
    object_threshold: float = 12.0  # max |object - background| over channels for an object pixel
    skin_threshold: float = 4.0  # squared Mahalanobis distance under the skin model
    shadow_threshold: float = 9.0  # squared Mahalanobis distance under the shadow model
    remove_skin: bool = True
    remove_shadow: bool = True
    kernel_size: int = 3
    hand_erode: int = 1
    hand_dilate: int = 1
    object_erode: int = 1
    object_dilate: int = 1
    min_area: int = 12  # pixels; smaller blobs are no grasp region

    def __post_init__(self):
        for name in ("hand_threshold", "object_threshold", "skin_threshold", "shadow_threshold"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("hand_erode", "hand_dilate", "object_erode", "object_dilate", "min_area"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.kernel_size < 1 or self.kernel_size % 2 == 0:
            raise ValueError(f"kernel_size must be a positive odd number, got {self.kernel_size}")


@dataclass
class ColourModel:
    """A Gaussian colour model: ``mean`` (D,), ``cov`` (D, D) in some feature space."""

    mean: np.ndarray
    cov: np.ndarray

    def mahalanobis2(self, feats: np.ndarray) -> np.ndarray:
        """(...,) squared Mahalanobis distances of features (..., D)."""
        d = feats - self.mean
        return np.einsum("...i,ij,...j->...", d, np.linalg.inv(self.cov), d)

    def log_likelihood(self, feats: np.ndarray) -> np.ndarray:
        D = len(self.mean)
        _, logdet = np.linalg.slogdet(self.cov)
        return -0.5 * (self.mahalanobis2(feats) + logdet + D * np.log(2 * np.pi))

    def to_dict(self) -> dict:
        return {"mean": [float(v) for v in self.mean], "cov": [[float(v) for v in r] for r in self.cov]}

    @staticmethod
    def from_dict(d: dict) -> ColourModel:
        return ColourModel(np.asarray(d["mean"], float), np.asarray(d["cov"], float))


def fit_colour_model(feats: np.ndarray, ridge: float = 1e-6) -> ColourModel:
    """Maximum-likelihood Gaussian of labelled pixel features (N, D) (a small ridge keeps it invertible)."""
    feats = np.asarray(feats, float)
    if feats.ndim != 2 or len(feats) < feats.shape[1] + 1:
        raise ValueError(f"expected (N, D) features with N > D, got {feats.shape}")
    mean = feats.mean(0)
    cov = np.cov(feats, rowvar=False, bias=True).reshape(feats.shape[1], feats.shape[1])
    return ColourModel(mean, cov + ridge * np.eye(feats.shape[1]))


def skin_features(rgb: np.ndarray) -> np.ndarray:
    """(..., 2) normalised rg chromaticity of RGB (..., 3) pixels."""
    rgb = np.asarray(rgb, float)
    return rgb[..., :2] / (rgb.sum(-1, keepdims=True) + 1.0)


def shadow_features(rgb: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(..., 3) per-channel log ratio of pixels (..., 3) to the same pixels without the shadow."""
    return np.log((np.asarray(rgb, float) + 1.0) / (np.asarray(reference, float) + 1.0))


@dataclass
class GraspRegion:
    """``box`` (4,) [x0, y0, x1, y1] (x1, y1 exclusive) or None; masks (H, W) bool of the steps."""

    box: np.ndarray | None
    region: np.ndarray
    hand: np.ndarray
    object: np.ndarray


def _open(mask: np.ndarray, erode: int, dilate: int, k: int) -> np.ndarray:
    kernel = np.ones((k, k), np.uint8)
    m = mask.astype(np.uint8)
    if erode:
        m = cv2.erode(m, kernel, iterations=erode)
    if dilate:
        m = cv2.dilate(m, kernel, iterations=dilate)
    return m.astype(bool)


def _check_images(*images: np.ndarray) -> None:
    shapes = {im.shape for im in images}
    if len(shapes) != 1:
        raise ValueError(f"triplet images must share one size, got {sorted(shapes)}")
    (shape,) = shapes
    if len(shape) != 3 or shape[2] != 3:
        raise ValueError(f"expected (H, W, 3) RGB images, got {shape}")


def extract_grasp_region(background: np.ndarray, obj: np.ndarray, grasp: np.ndarray, skin: ColourModel | None = None,
                         shadow: ColourModel | None = None, params: ContactParams | None = None) -> GraspRegion:
    """Algorithm 1 (FINDGSPLOC) on one image triplet.

    Args:
        background, obj, grasp: (H, W, 3) uint8 RGB images of the same camera.
        skin: skin model on :func:`skin_features`; shadow: model on :func:`shadow_features`.
        params: thresholds and morphology.
    Returns:
        :class:`GraspRegion`; ``box`` is None when no blob of ``min_area`` pixels remains.
    """
    params = params or ContactParams()
    _check_images(background, obj, grasp)
    bg, ob, gs = (np.asarray(a, np.int16) for a in (background, obj, grasp))
    clean = ob.copy()
    if skin is not None and params.remove_skin:
        m = skin.mahalanobis2(skin_features(ob)) <= params.skin_threshold
        clean[m] = bg[m]
    if shadow is not None and params.remove_shadow:
        m = shadow.mahalanobis2(shadow_features(ob, bg)) <= params.shadow_threshold
        clean[m] = bg[m]
    # The hand is what the grasp image adds to the object image; the hand's own shadow is
    # removed with the same shadow model, now relative to the object image.
    hand = np.abs(gs - ob).max(-1) > params.hand_threshold
    if shadow is not None and params.remove_shadow:
        hand &= shadow.mahalanobis2(shadow_features(gs, ob)) > params.shadow_threshold
    hand = _open(hand, params.hand_erode, params.hand_dilate, params.kernel_size)
    objm = np.abs(clean - bg).max(-1) > params.object_threshold
    objm = _open(objm, params.object_erode, params.object_dilate, params.kernel_size)
    contact = (hand & objm).astype(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(contact, connectivity=8)
    if n <= 1:
        return GraspRegion(None, np.zeros_like(hand), hand, objm)
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if stats[k, cv2.CC_STAT_AREA] < params.min_area:
        return GraspRegion(None, np.zeros_like(hand), hand, objm)
    region = lab == k
    return GraspRegion(box_from_mask(region), region, hand, objm)


def suppress_background(image: np.ndarray, background: np.ndarray, threshold: float = 20.0, grow: int = 5,
                        fill: int = 128, shadow: ColourModel | None = None,
                        shadow_threshold: float = 9.0) -> np.ndarray:
    """The image with everything that matches the background set to a flat grey.

    Edges of the table texture and of static clutter vanish, the object's outline stays (it now
    borders the grey). Object pixels: max channel difference to the background above ``threshold``,
    opened with a 3x3 square and grown by a ``grow`` x ``grow`` square so the outline is kept whole.
    With a ``shadow`` model (on :func:`shadow_features`), pixels it explains (squared Mahalanobis
    distance at most ``shadow_threshold``) count as background too: the object's cast shadow, a
    darkening of the table with its chroma kept, goes grey with the table.

    Args:
        image, background: (H, W, 3) uint8 of one camera.
    Returns:
        (H, W, 3) uint8.
    """
    _check_images(image, background)
    fg = np.abs(image.astype(np.int16) - background.astype(np.int16)).max(-1) > threshold
    if shadow is not None:
        fg &= shadow.mahalanobis2(shadow_features(image, background)) > shadow_threshold
    fg = cv2.morphologyEx(fg.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    if grow > 1:
        fg = cv2.dilate(fg, np.ones((grow, grow), np.uint8))
    return np.where(fg[..., None] > 0, image, np.uint8(fill)).astype(np.uint8)


@dataclass
class RegionTable:
    """Extracted grasp regions of a data set: ``boxes`` (S, 2, 4) [left, right] (NaN where none),
    ``problems`` the samples skipped and why."""

    boxes: np.ndarray
    problems: list[ImageProblem] = field(default_factory=list)


def _extract_chunk(job) -> tuple[np.ndarray, list[ImageProblem]]:
    """Algorithm 1 on the rows of one chunk: boxes (R, 2, 4) and the problems met."""
    data, needed, rows, skin, shadow, params = job
    boxes = np.full((len(rows), 2, 4), np.nan)
    problems: list[ImageProblem] = []
    cache: dict = {}
    for r, i in enumerate(rows):
        sid = str(data.sample_id[i])
        try:
            imgs = {}
            for c in needed:
                rel = data.images[c][i]
                if not rel:
                    raise ImageProblem(sid, c, "image path is empty", "missing file")
                if c.startswith("img_bg") and rel in cache:
                    imgs[c] = cache[rel]
                    continue
                imgs[c] = read_rgb(data.image_path(c, i), sid, c)
                if c.startswith("img_bg") and len(cache) < 8:  # a shared background pair; not one per triplet
                    cache[rel] = imgs[c]
            for s in ("left", "right"):
                sizes = {imgs[f"img_{k}_{s}"].shape for k in ("bg", "obj", "grasp")}
                sizes |= {imgs[f"img_{k}_{'right' if s == 'left' else 'left'}"].shape for k in ("obj",)}
                if len(sizes) != 1:
                    raise ImageProblem(sid, f"img_obj_{s}", f"image sizes disagree: {sorted(sizes)}",
                                       "mismatched sizes")
                if np.array_equal(imgs[f"img_obj_{s}"], imgs[f"img_bg_{s}"]):
                    raise ImageProblem(sid, f"img_obj_{s}", "object-only image is identical to the background",
                                       "object image equals background")
            for v, s in enumerate(("left", "right")):
                reg = extract_grasp_region(imgs[f"img_bg_{s}"], imgs[f"img_obj_{s}"], imgs[f"img_grasp_{s}"], skin,
                                           shadow, params)
                if reg.box is not None:
                    boxes[r, v] = reg.box
        except ImageProblem as err:
            problems.append(err)
    return boxes, problems


def extract_regions(data, params: ContactParams | None = None, skin: ColourModel | None = None,
                    shadow: ColourModel | None = None, rows: np.ndarray | None = None,
                    warn: bool = True, workers: int = 1, step: Callable[[int], None] | None = None) -> RegionTable:
    """Algorithm 1 on every imaged sample (both cameras) of a format-v1 data set.

    The colour models default to ``data.meta["vision"]`` when present. A bad sample (a missing or
    unreadable file, stereo sizes that disagree, an object-only image identical to the
    background) is skipped, never aborting the run; one warning at the end says how many were
    skipped and why.

    Args:
        data: a :class:`GraspDataset` with a root and image columns.
        rows: (R,) rows to process (default: every row with images).
        workers: processes reading and processing images (chunks of rows each).
        step: called with the number of rows done as each chunk finishes (progress).
    Returns:
        :class:`RegionTable` with boxes (S, 2, 4) in pixels.
    """
    vision = data.meta.get("vision", {})
    if skin is None and "skin_model" in vision:
        skin = ColourModel.from_dict(vision["skin_model"])
    if shadow is None and "shadow_model" in vision:
        shadow = ColourModel.from_dict(vision["shadow_model"])
    S = len(data)
    boxes = np.full((S, 2, 4), np.nan)
    needed = [f"img_{k}_{s}" for k in ("bg", "obj", "grasp") for s in ("left", "right")]
    absent = [c for c in needed if c not in data.images]
    if absent:
        raise ValueError(f"data set has no image columns {absent}")
    if rows is None:
        rows = np.flatnonzero(data.images["img_grasp_left"] != "")
    chunks = [c for c in np.array_split(np.asarray(rows), max(1, workers) * 4) if len(c)]
    jobs = [(data, needed, c, skin, shadow, params) for c in chunks]
    problems: list[ImageProblem] = []
    results = []
    with ProcessPoolExecutor(workers) if workers > 1 and len(chunks) > 1 else contextlib.nullcontext() as pool:
        for c, res in zip(chunks, pool.map(_extract_chunk, jobs) if pool else map(_extract_chunk, jobs), strict=True):
            results.append(res)
            if step is not None:
                step(len(c))
    for c, (b, p) in zip(chunks, results, strict=True):
        boxes[c] = b
        problems += p
    if problems and warn:
        kinds: dict[str, int] = {}
        for p in problems:
            kinds[p.kind] = kinds.get(p.kind, 0) + 1
        why = ", ".join(f"{n} {k}" for k, n in sorted(kinds.items()))
        warnings.warn(f"skipped {len(problems)} of {len(rows)} samples with unusable images ({why}); "
                      f"first: {problems[0]}", stacklevel=2)
    return RegionTable(boxes, problems)
