"""Typed configuration schema, registered with Hydra's ConfigStore.

The YAML files under ``conf/`` fill these dataclasses; a misspelt key or a
value of the wrong type fails at start with Hydra's own message.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

from hydra.core.config_store import ConfigStore

from graspnet_affordance.data.objects import CATEGORIES


@dataclass
class SyntheticConfig:
    categories: list[str] = field(default_factory=lambda: list(CATEGORIES))
    objects_per_category: int = 5
    samples_per_type: int = 120
    position_noise: float = 0.008
    orientation_noise_deg: float = 7.0
    girdle_jitter_deg: float = 10.0
    sensor_offset: float = 0.04
    image_width: int = 320
    image_height: int = 240
    seed: int = 0
    views_per_type: int = 12  # image triplets per (object, grasp type); 0: no images (no visual stages)
    image_noise: float = 0.0
    cache_dir: Optional[str] = None  # default: $GRASPNET_CACHE or ~/.cache/graspnet_affordance


@dataclass
class DataConfig:
    source: str = "synthetic"  # synthetic | directory
    root: Optional[str] = None  # format-v1 directory when source=directory
    synthetic: SyntheticConfig = field(default_factory=SyntheticConfig)
    fold: int = 0  # held-out fold of the per-object 10-fold cross-validation
    n_folds: int = 10
    n_train_folds: int = 9
    test_object: int = 0  # leave-one-object-out experiment (Ch. 8)
    split_seed: int = 0


@dataclass
class TaskConfig:
    name: str = "pipeline"
    stages: list[str] = field(default_factory=list)  # for name=pipeline: the stages, in order


@dataclass
class ProtoGraspConfig:
    max_components: int = 10
    restarts: int = 40
    steps: int = 20
    zeta: float = 1.0  # ICL punishment; the seed's 5 merges types in this form (docs/mixtures.md)
    kmeanspp_fraction: float = 0.5  # share of restarts seeded k-means++-style
    figures: bool = True


@dataclass
class CategorizeConfig:
    normalisation: str = "relative"  # relative | raw | gap (see tasks/categorize.py)
    threshold: float = 0.0  # on the normalised similarity (nats per sample)
    n_starts: int = 32  # rotation-grid starts per pair (Algorithm 2)
    explore_steps: int = 20
    keep: int = 4
    steps: int = 80
    lr: float = 0.08
    max_samples: Optional[int] = 64  # samples per object the alignment search sees (L uses all)
    unified_zeta: float = 2.6  # the seed's 13/5 ratio over the single-object zeta


@dataclass
class VisualLearningConfig:
    codebook_threshold: float = 1.0  # PAS descriptor distance at which codebook clusters stop merging
    max_types: int = 30  # PAS types per category codebook
    min_fragments: int = 3  # an aspect cluster needs this many training images to learn a model
    bandwidth_unidirectional: float = 0.45  # aspect clustering (mean shift, §7.1): 6-D chordal bandwidth,
    bandwidth_symmetric: float = 0.26  # and latitude bandwidth [rad] of rotationally symmetric types
    part_region: float = 2.0  # model parts only in the grasp-region box scaled by this about its centre (0: anywhere)
    window_metres: float = 0.15  # a fragment's window: this size at the object's depth (0: from the box)
    context: float = 1.0  # without object poses: the grasp-region box widened by this (x size)
    min_window: float = 48.0  # and at least this many pixels wide and high
    suppress_background: bool = True  # PAS from the object image with the triplet's background greyed out
    suppress_shadow: bool = True  # ... and the object's cast shadow (the data set's shadow colour model, if any)
    low: float = 0.02  # edge thresholds, smoothing and segment lengths of PAS extraction (320 x 240 images)
    high: float = 0.05
    sigma: float = 0.8
    min_length: float = 6.0
    min_link_edgels: int = 8
    hypotheses: int = 5  # Hough seeds matched per model and validation image
    max_anisotropy: float = 0.0  # detection: keep each match's linear part near a similarity (ratio; 0: off)
    prune_after: float = 0.2  # detection: all seeds annealed over this fraction of the temperatures (0: off),
    keep_seeds: int = 1  # then only each model's best seeds (this many) to the end
    max_box_shift: float = 0.1  # detection: a match's region box stays within this x seed scale of its seed
    max_validation_images: int = 40  # per category
    measure: str = "kappa"  # kappa | ksd (step II's threshold criterion, seed §8.4.2)
    kappa_threshold: float = 0.1  # step II drops models whose best criterion is below this
    figures: bool = True


@dataclass
class EvaluateConfig:
    iou_threshold: float = 0.2  # Algorithm 9: a match box is correct above this IoU (both images)
    hoe_threshold_deg: float = 30.0  # and a hand-orientation error below this
    draws: int = 20  # random draws per image for the random baselines
    max_images: int = 0  # evaluate at most this many test views (0: all)


@dataclass
class SummarizeConfig:
    sweep_dir: Optional[str] = None  # a multirun directory to aggregate


@dataclass
class Config:
    data: DataConfig = field(default_factory=DataConfig)
    task: TaskConfig = field(default_factory=TaskConfig)
    protograsps: ProtoGraspConfig = field(default_factory=ProtoGraspConfig)
    categorize: CategorizeConfig = field(default_factory=CategorizeConfig)
    visual_learning: VisualLearningConfig = field(default_factory=VisualLearningConfig)
    evaluate: EvaluateConfig = field(default_factory=EvaluateConfig)
    summarize: SummarizeConfig = field(default_factory=SummarizeConfig)
    seed: int = 0
    from_run: Optional[str] = None  # read earlier stages' artefacts from this run directory
    progress: bool = True


def register_configs() -> None:
    cs = ConfigStore.instance()
    cs.store(name="base_config", node=Config)
