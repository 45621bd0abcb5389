"""The settings of the visual half, one frozen record per concern (seed Ch. 7, Table 8.1).

These records are the single source of every default: the Hydra schema
(:mod:`graspnet_affordance.config`) is generated from them, and the library's
functions take them as arguments. Where a value differs from the seed's
Table 8.1, the field's comment says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from graspnet_affordance.detection.orientation import HAND_ORIENTATIONS
from graspnet_affordance.evaluation.assessment import AssessmentConfig
from graspnet_affordance.matching.stereo import EPIPOLAR_WEIGHT
from graspnet_affordance.matching.tps_rpm import SEEDED
from graspnet_affordance.matching.window import TILE_GRID
from graspnet_affordance.vision.codebook import CODEBOOK_THRESHOLD
from graspnet_affordance.vision.pas import PASConfig  # defined where it is read (extract_pas); re-exported here
from graspnet_affordance.vision.shape_model import FRAGMENT_CONTEXT, FRAGMENT_MIN_WINDOW, PART_REGION

__all__ = ["PASConfig", "AspectConfig", "LearningConfig", "WindowConfig", "DetectionConfig", "FilterConfig",
           "AssessmentConfig",
           "ProposerConfig"]


@dataclass(frozen=True)
class AspectConfig:
    """Aspect clustering by mean shift on the view sphere (seed §7.1)."""

    bandwidth_unidirectional: float = 0.45  # 6-D chordal bandwidth of unidirectional (Watson) types
    bandwidth_symmetric: float = 0.26  # latitude bandwidth, radians, of rotationally symmetric (girdle) types

    def __post_init__(self) -> None:
        if not (self.bandwidth_unidirectional > 0 and self.bandwidth_symmetric > 0):
            raise ValueError(f"aspect bandwidths must be > 0, got {self}")


@dataclass(frozen=True)
class LearningConfig:
    """PAS codebooks and shape-model learning (seed §7.2)."""

    codebook_threshold: float = CODEBOOK_THRESHOLD  # PAS descriptor distance at which codebook clusters stop merging
    max_types: int = 30  # PAS types per category codebook
    codebook_images: int = 0  # a codebook from at most this many training fragments, evenly spaced (0: all; seed: 10)
    min_fragments: int = 3  # an aspect cluster needs this many training images to learn a model
    part_region: float = PART_REGION  # model parts only in the grasp-region box scaled by this about its centre
    window_metres: float = 0.15  # a fragment's window: this size at the object's depth (0: from the box)
    context: float = FRAGMENT_CONTEXT  # without object poses: the grasp-region box widened by this (x size)
    min_window: float = FRAGMENT_MIN_WINDOW  # ... and at least this many pixels wide and high

    def __post_init__(self) -> None:
        if self.min_fragments < 1 or self.max_types < 1 or self.codebook_threshold <= 0 or self.part_region < 0:
            raise ValueError(f"need min_fragments, max_types >= 1, codebook_threshold > 0, part_region >= 0: {self}")
        if self.codebook_images < 0:
            raise ValueError(f"codebook_images: expected >= 0 (0: every fragment), got {self.codebook_images}")


@dataclass(frozen=True)
class WindowConfig:
    """The sliding-window classifiers (seed §7.3.2, Table 8.1): one polynomial-kernel C-SVC per shape model
    on the PAS-type histograms of a ``grid`` of tiles, trained on its fragments' windows (positives) and on
    windows of ``negative_images`` images without the target (other categories' views, backgrounds) and of
    its own training images away from the target (``windows_per_image`` windows per image)."""

    grid: tuple[int, int] = TILE_GRID  # tiles across x and y (Table 8.1: 30 tiles)
    degree: int = 10  # polynomial kernel (gamma <x, y> + coef0) ** degree on L2-normalised histograms
    gamma: float = 1.0
    coef0: float = 1.0
    C: float = 1.0
    negative_images: int = 100  # per model
    windows_per_image: int = 10  # negative windows drawn per negative image
    background_share: float = 0.1  # of the negative images: background images (the rest: other categories)

    def __post_init__(self) -> None:
        if len(self.grid) != 2 or min(self.grid) < 1 or self.degree < 1 or not self.C > 0 or not self.gamma > 0:
            raise ValueError(f"need a grid of two counts >= 1, degree >= 1, C > 0 and gamma > 0: {self}")
        if self.negative_images < 1 or self.windows_per_image < 1 or not 0 <= self.background_share <= 1:
            raise ValueError(f"need negative_images, windows_per_image >= 1 and 0 <= background_share <= 1: {self}")


@dataclass(frozen=True)
class DetectionConfig:
    """Matching a bank of shape models in one image (seed §7.3): seeds, then TPS-RPM from each.

    ``initial_matches`` seeds per model from Hough voting; each seed's scene is the image's edgel points in the
    seed's box (at most ``max_scene_points``, a random subset shared by all seeds); all (model, seed)
    problems are annealed together from ``t_init`` to ``t_final`` relative to the model's squared radius;
    with ``prune_after`` > 0 all seeds run over that fraction of the temperatures and only each model's
    ``keep_seeds`` best go on. The match's grasp region is the model's region box carried by the fit's
    affine part, at most ``max_box_shift`` x the seed's scale from where the seed put it and scaled by at most
    ``max_box_scale`` (or 1 / ``max_box_scale``).
    """

    hypotheses: str = "hough"  # hough: Hough voting of the model's PAS parts; window: its sliding-window SVM
    initial_matches: int = 10  # seeds per model and image (the seed's Table 8.1)
    scale_low: float = 0.7  # Hough scales searched, relative to the model's training window diagonal
    scale_high: float = 1.4  # (scale_low = 0: search 8 to 400 pixels, for images of unknown scale)
    max_scene_points: int = 300
    t_init: float = SEEDED.t_init  # TPS-RPM schedule: seeds place the model, so annealing starts cold
    t_final: float = SEEDED.t_final
    anneal_rate: float = SEEDED.anneal_rate
    orientation_weight: float = SEEDED.orientation_weight
    max_anisotropy: float = 0.0  # keep each match's linear part near a similarity (singular-value ratio; 0: off)
    prune_after: float = 0.2  # all seeds annealed over this fraction of the temperatures (0: no pruning) ...
    keep_seeds: int = 1  # ... then only each model's best this many to the end
    max_box_shift: float = 0.05  # a match's region box stays within this x seed scale of its seed (inf: free)
    max_box_scale: float = 1.25  # ... and its size within this factor of the seed's (the fit's sqrt |det A|)
    dtype: str = "float32"  # of the matching; about half the time of float64 for the same best matches
    window_step: float = 5.0  # sliding windows (hypotheses=window): centres every this many pixels ...
    window_scale_step: float = 1.189207115002721  # ... sizes a factor 2^(1/4) apart ...
    window_scale_min: float = 0.8  # ... from this to window_scale_max x the model's training window
    window_scale_max: float = 2.5
    window_nms: float = 0.5  # a window overlapping a better one by more IoU is no hypothesis of its own
    # The matching score's weights (matching.score): matched points, distance / r^2, affine deviation, bending / r^2
    # (seed §2.4.2: distance and bending normalised by r^2, the matched points a count; Table 8.1: Wnomp 0.1,
    # Werr 10, Waff 1, Wtps 1). matched_term: count (the seed's) or fraction (matched / K)
    matched_term: str = "fraction"
    w_matched: float = 1.0
    w_distance: float = 1.0
    w_affine: float = 1.0
    w_bending: float = 1.0
    # the hand orientations a match recommends (seed §7.4; Algorithm 11 averages its error over them): mean: their
    # sign-free mean, one orientation (§7.4: "the robot can simply select the mean orientation"; §8.3 compares it
    # with the ground truth); model: the model's training orientations, each; match: those turned about the
    # camera's viewing axis by the match's in-image rotation (detection.orientation). Step II's labels and the
    # proposer use the same. docs/detector.md measures the three.
    hand_orientation: str = "mean"

    def __post_init__(self) -> None:
        if self.hand_orientation not in HAND_ORIENTATIONS:
            raise ValueError(f"hand_orientation: one of {HAND_ORIENTATIONS}, got {self.hand_orientation!r}")
        if self.matched_term not in ("count", "fraction"):
            raise ValueError(f"matched_term: count or fraction, got {self.matched_term!r}")
        if self.hypotheses not in ("hough", "window"):
            raise ValueError(f"hypotheses: hough or window, got {self.hypotheses!r}")
        if not (self.window_step > 0 and self.window_scale_step > 1 and 0 < self.window_scale_min
                <= self.window_scale_max and 0 < self.window_nms <= 1):
            raise ValueError("need window_step > 0, window_scale_step > 1, 0 < window_scale_min <= window_scale_max "
                             f"and 0 < window_nms <= 1: {self}")
        if self.initial_matches < 1 or self.max_scene_points < 1:
            raise ValueError(f"initial_matches and max_scene_points must be >= 1, got {self.initial_matches}, "
                             f"{self.max_scene_points}")
        if not 0 <= self.prune_after < 1 or self.keep_seeds < 1:
            raise ValueError(f"need 0 <= prune_after < 1 and keep_seeds >= 1, got {self.prune_after}, "
                             f"{self.keep_seeds}")
        if not self.max_box_shift >= 0:
            raise ValueError(f"max_box_shift: expected >= 0 (a fraction of the seed scale), got {self.max_box_shift}")
        if not self.max_box_scale >= 1:
            raise ValueError(f"max_box_scale: expected >= 1 (a factor on the seed's box size; 1: the seed's size), "
                             f"got {self.max_box_scale}")
        if self.scale_low != 0 and not 0 < self.scale_low < self.scale_high:
            raise ValueError(f"need 0 < scale_low < scale_high (or scale_low = 0), got {self.scale_low}, "
                             f"{self.scale_high}")
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"dtype: float32 or float64, got {self.dtype!r}")

    @property
    def torch_dtype(self) -> torch.dtype:
        return getattr(torch, self.dtype)

    @property
    def window_scales(self) -> torch.Tensor:
        """(S,) the sliding-window sizes relative to a model's training window."""
        n = math.floor(math.log(self.window_scale_max / self.window_scale_min) / math.log(self.window_scale_step)
                       + 1e-9)
        return self.window_scale_min * self.window_scale_step ** torch.arange(n + 1, dtype=torch.float64, device="cpu")

    @property
    def scale_range(self) -> tuple[float, float] | None:
        return None if self.scale_low == 0 else (self.scale_low, self.scale_high)

    def annealing(self) -> dict:
        """The TPS-RPM keywords (:class:`~graspnet_affordance.matching.tps_rpm.TPSRPMConfig` fields)."""
        return {"t_init": self.t_init, "t_final": self.t_final, "anneal_rate": self.anneal_rate,
                "orientation_weight": self.orientation_weight, "max_anisotropy": self.max_anisotropy,
                "w_matched": self.w_matched, "w_distance": self.w_distance, "w_affine": self.w_affine,
                "w_bending": self.w_bending}


@dataclass(frozen=True)
class FilterConfig:
    """Model filtering (seed §7.2, §8.4.2): step I by mean energy, step II by kappa (or KSD) on validation."""

    max_validation_images: int = 40  # per category, evenly spread over its validation views (every type and aspect)
    measure: str = "kappa"  # kappa | ksd: step II's criterion
    kappa_threshold: float = 0.1  # step II drops models whose best criterion is below this

    def __post_init__(self) -> None:
        if self.measure not in ("kappa", "ksd"):
            raise ValueError(f"measure: kappa or ksd, got {self.measure!r}")
        if self.max_validation_images < 1:
            raise ValueError(f"max_validation_images must be >= 1, got {self.max_validation_images}")


STEREO_MODES = ("auto", "joint", "independent")


@dataclass(frozen=True)
class ProposerConfig:
    """Stereo grasp proposals (seed §7.3.1, §7.4)."""

    epipolar_tolerance: float = 6.0  # pixels: a right match must reproject with the left one within this
    depth_near: float = 0.5  # metres: the workspace's depth range, for the right image's seeds ...
    depth_far: float = 1.2
    disparity_steps: int = 5  # ... at this many disparities on the left match's epipolar line
    # independent: the left image matched alone, the right one from seeds on the left match's epipolar line,
    # ranked by the left score; joint: left and right hypotheses paired by Eq. 7.3 and each pair matched by
    # Algorithm 8, ranked by the pair's score (left + right - epipolar_weight x epipolar error); auto: joint for
    # a rectified rig (horizontal epipolar lines), independent otherwise. Joint measured better over five folds
    # (docs/detector.md)
    stereo: str = "auto"
    pair_sigma: float = 16.0  # Eq. 7.3's epipolar tolerance, squared pixels
    epipolar_weight: float = EPIPOLAR_WEIGHT  # Table 8.1's Wepi

    def __post_init__(self) -> None:
        if self.stereo not in STEREO_MODES:
            raise ValueError(f"stereo: one of {STEREO_MODES}, got {self.stereo!r}")
        if not (self.pair_sigma > 0 and self.epipolar_weight >= 0):
            raise ValueError(f"need pair_sigma > 0 and epipolar_weight >= 0, got {self}")
        if not (0 < self.depth_near < self.depth_far < math.inf) or self.disparity_steps < 1:
            raise ValueError(f"need 0 < depth_near < depth_far and disparity_steps >= 1, got {self}")
        if not self.epipolar_tolerance > 0:
            raise ValueError(f"epipolar_tolerance must be > 0, got {self.epipolar_tolerance}")
