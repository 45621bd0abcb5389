"""Typed configuration schema, registered with Hydra's ConfigStore.

The YAML files under ``conf/`` fill these dataclasses; a misspelt key or a
value of the wrong type fails at start with Hydra's own message.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf

from graspnet_affordance.detection import config as D
from graspnet_affordance.evaluation.settings import EvaluateSettings
from graspnet_affordance.mixtures.icl import ZETA_SINGLE, ZETA_UNIFIED
from graspnet_affordance.synthetic.generator import SyntheticSpec


def _node(record: type, extra: tuple = ()) -> type:
    """A structured-config node with the fields, types and defaults of a library record (plus ``extra``
    ``(name, type, field)`` entries that only the CLI has).

    The library's records are frozen (a setting does not change under a running computation), which
    Hydra cannot override; this copies them into a mutable dataclass, so the defaults live in one place.
    """
    hints = typing.get_type_hints(record)
    fields = []
    for f in dataclasses.fields(record):
        if f.default_factory is not dataclasses.MISSING:
            fields.append((f.name, hints[f.name], field(default_factory=f.default_factory)))
        else:
            fields.append((f.name, hints[f.name], field(default=f.default)))
    return dataclasses.make_dataclass(record.__name__ + "Node", fields + list(extra))


PASNode, AspectNode, LearningNode = _node(D.PASConfig), _node(D.AspectConfig), _node(D.LearningConfig)
DetectionNode, FilterNode = _node(D.DetectionConfig), _node(D.FilterConfig)
AssessmentNode, ProposerNode = _node(D.AssessmentConfig), _node(D.ProposerConfig)
WindowNode = _node(D.WindowConfig)


# data.synthetic: the generator's spec, where its cache lives (default $GRASPNET_CACHE or
# ~/.cache/graspnet_affordance), and how a run takes its copy: its own files (default), or hard links to the
# cache's read-only files (saves the copy; a run's dataset/ files are then shared with the cache and other runs)
SyntheticConfig = _node(SyntheticSpec, extra=(("cache_dir", Optional[str], field(default=None)),
                                              ("hardlink", bool, field(default=False))))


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
    objective: Optional[str] = None  # what a sweep optimises: stage.key (default: the task's headline metric)


@dataclass
class ProtoGraspConfig:
    max_components: int = 10
    restarts: int = 40
    steps: int = 20
    zeta: float = ZETA_SINGLE  # ICL punishment; the seed's 5 merges types in this form (docs/mixtures.md)
    kmeanspp_fraction: float = 0.5  # share of restarts seeded k-means++-style
    figures: bool = True


@dataclass
class ScreenConfig:
    """The cheap alignment of ``categorize.prune``: a direction of a pair is aligned in full when its screened L
    reaches the edge level less ``margin`` x the self-fits' advantage over the blob, or when the other
    direction beat its level in full (docs/categorize.md)."""

    n_starts: int = 32
    explore_steps: int = 10
    keep: int = 2
    steps: int = 20
    max_samples: Optional[int] = 8
    margin: float = 0.5
    # a pair screened out in both directions whose objects share at least this many neighbours among the edges
    # found is aligned in full (categories are highly connected); 0: never
    repair_common: int = 1


@dataclass
class CategorizeConfig:
    edge_rule: str = "ratio"  # seed, relative, ratio, gap, ratio_auto (categorize.edges; docs/categorize.md)
    # The rule's threshold (ratio: a share in [0, 1); seed, relative, gap: nats per sample); None: the rule's own
    # default (categorize.edges.TYPE_THRESHOLDS with similarity=type: ratio 0.68; DEFAULT_THRESHOLDS on L: ratio
    # 0.65; seed and relative 0, gap 2)
    threshold: Optional[float] = None
    # type: the rule reads the per-type L~, every grasp type (proto-grasp component) of an object explained, not
    # the average (categorize.per_type); object: Eq. 5.2's L (docs/categorize.md: chosen on the panel)
    similarity: str = "type"
    # an object HCS leaves without an edge joins the category it relates to one way (docs/categorize.md)
    attach_singletons: bool = True
    n_starts: int = 32  # rotation-grid starts per pair (Algorithm 2)
    explore_steps: int = 20
    keep: int = 4
    steps: int = 80
    lr: float = 0.08
    max_samples: Optional[int] = 64  # samples per object the alignment search sees (L uses all)
    scale_bounds: list[float] = field(default_factory=lambda: [0.5, 2.0])  # the seed's s range per scale axis
    unified_zeta: float = ZETA_UNIFIED  # the seed's 13/5 ratio over the single-object zeta
    block_size: int = 10  # data objects per block of the pair matrix (progress, resume, shards); 0: one block
    shards: int = 1  # jobs that share the blocks (block k belongs to shard k mod shards)
    shard: Optional[int] = None  # compute this shard's blocks only (no clustering); None: all missing, then HCS
    blocks_dir: Optional[str] = None  # where blocks are written and read (default <run>/categorize/blocks)
    # Screen every pair with a cheap alignment first and align in full only the pairs that may reach an edge:
    # true, false, or auto (from prune_from objects up). Never with edge_rule=ratio_auto, whose threshold depends
    # on every pair. A pruned run's similarity.csv holds screened L for the pruned pairs (alignments.pt: pruned),
    # so re-thresholding it offline (threshold_sweep) needs prune=false
    prune: Any = "auto"
    prune_from: int = 100
    screen: ScreenConfig = field(default_factory=ScreenConfig)


@dataclass
class VisualLearningConfig:
    """``visual_learning.*``: one group per concern; the defaults are the library records' (detection.config)."""

    pas: PASNode = field(default_factory=PASNode)  # image -> PAS: edge thresholds, segment lengths, foreground
    aspects: AspectNode = field(default_factory=AspectNode)  # mean-shift bandwidths of the aspect clustering
    learning: LearningNode = field(default_factory=LearningNode)  # codebooks and shape models
    detection: DetectionNode = field(default_factory=DetectionNode)  # matching in an image (step II and test time)
    filtering: FilterNode = field(default_factory=FilterNode)  # step II: validation images, criterion, threshold
    windows: WindowNode = field(default_factory=WindowNode)  # sliding-window SVMs (detection.hypotheses=window)
    # What a grasp type is for the visual stages: labels (the data set's grasp_label column), learned (the unified
    # category models' assignment, categorize/grasp_types.csv), auto (labels when the data set has them)
    grasp_types: str = "auto"
    figures: bool = True


# evaluate.*: the evaluation's record, and the proposer's stereo pairing and 3-D location
EvaluateConfig = _node(EvaluateSettings, extra=(("proposer", ProposerNode, field(default_factory=ProposerNode)),))


@dataclass
class SummarizeConfig:
    sweep_dir: Optional[str] = None  # a multirun directory to aggregate


@dataclass
class TrainerConfig:
    """``trainer``: where and in what precision the stages compute (the Lightning Trainer's settings)."""

    accelerator: str = "auto"  # auto (CUDA when torch finds a device, else the CPU), cpu, cuda (or gpu)
    devices: int = 1  # one device, one process: shard categorisation over jobs for more (categorize.shards)
    # None: each stage's own dtype (EM float64, the alignment search float32); 64-true or 32-true: EM's poses
    # and the alignment search in that dtype. Image matching keeps its own (visual_learning.detection.dtype)
    precision: Optional[str] = None


@dataclass
class Config:
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    data: DataConfig = field(default_factory=DataConfig)
    task: TaskConfig = field(default_factory=TaskConfig)
    protograsps: ProtoGraspConfig = field(default_factory=ProtoGraspConfig)
    categorize: CategorizeConfig = field(default_factory=CategorizeConfig)
    visual_learning: VisualLearningConfig = field(default_factory=VisualLearningConfig)
    evaluate: EvaluateConfig = field(default_factory=EvaluateConfig)
    assessment: AssessmentNode = field(default_factory=AssessmentNode)  # Algorithm 9 (step II and evaluation)
    summarize: SummarizeConfig = field(default_factory=SummarizeConfig)
    seed: int = 0
    from_run: Optional[str] = None  # read earlier stages' artefacts from this run directory
    progress: bool = True


def register_configs() -> None:
    cs = ConfigStore.instance()
    cs.store(name="base_config", node=Config)


def check_config(cfg) -> None:
    """Ranges of the scalar settings a user types (data, proto-grasps, categorisation, evaluation), checked
    before any work: the first one out of range is a :class:`~graspnet_affordance.errors.UserError` naming the
    key and what it may be. The visual stages' nodes are checked by their records (``to_record``)."""
    from graspnet_affordance.errors import UserError

    def get(path: str):
        node = cfg
        for k in path.split("."):
            node = node.get(k) if node is not None and hasattr(node, "get") else None
        return node

    d = cfg.get("data") or {}
    if d.get("source", "synthetic") == "synthetic":
        s = OmegaConf.to_container(d.synthetic, resolve=True)
        s.pop("cache_dir", None), s.pop("hardlink", None)
        try:
            SyntheticSpec(**s).validate()
        except (TypeError, ValueError) as err:
            raise UserError(f"data.synthetic: {err}") from None
    n_folds = get("data.n_folds")
    rules = [
        ("data.n_folds", lambda v: v >= 2, "an integer >= 2"),
        ("data.fold", lambda v: 0 <= v < n_folds, f"in [0, data.n_folds) = [0, {n_folds})"),
        ("data.n_train_folds", lambda v: 1 <= v < n_folds, f"in [1, data.n_folds - 1] = [1, {n_folds - 1}]"),
        ("data.test_object", lambda v: v >= 0, ">= 0"),
        ("protograsps.max_components", lambda v: v >= 1, ">= 1"),
        ("protograsps.restarts", lambda v: v >= 1, ">= 1"),
        ("protograsps.steps", lambda v: v >= 1, ">= 1"),
        ("protograsps.zeta", lambda v: v > 0, "> 0"),
        ("protograsps.kmeanspp_fraction", lambda v: 0 <= v <= 1, "in [0, 1]"),
        ("categorize.unified_zeta", lambda v: v > 0, "> 0"),
        ("categorize.block_size", lambda v: v >= 0, ">= 0 (0: one block)"),
        ("categorize.shards", lambda v: v >= 1, ">= 1"),
        ("categorize.screen.margin", lambda v: v >= 0, ">= 0"),
        ("categorize.prune_from", lambda v: v >= 2, ">= 2"),
        ("categorize.screen.repair_common", lambda v: v >= 0, ">= 0 (0: no repair)"),
        ("evaluate.draws", lambda v: v >= 0, ">= 0"),
        ("evaluate.max_images", lambda v: v >= 0, ">= 0 (0: all)"),
        ("seed", lambda v: v >= 0, ">= 0"),
    ]
    for key, ok, what in rules:
        v = get(key)
        if v is not None and not ok(v):
            raise UserError(f"{key}={v}: must be {what}")
    check_trainer(get("trainer"))


ACCELERATORS = ("auto", "cpu", "cuda", "gpu")
PRECISIONS = {"64-true": "float64", "64": "float64", "32-true": "float32", "32": "float32"}


def check_trainer(node) -> None:
    """``trainer.*`` checked: a known accelerator that this machine has, one device, a precision the stages
    compute in (:class:`~graspnet_affordance.errors.UserError` naming the key otherwise)."""
    import torch

    from graspnet_affordance.errors import UserError

    if node is None:
        return
    acc = str(node.get("accelerator", "auto"))
    if acc not in ACCELERATORS:
        raise UserError(f"trainer.accelerator={acc}: must be one of {', '.join(ACCELERATORS)}")
    if acc in ("cuda", "gpu") and not torch.cuda.is_available():
        raise UserError(f"trainer.accelerator={acc}, but torch finds no CUDA device on this machine (torch "
                        f"{torch.__version__}); use trainer.accelerator=auto or cpu")
    if node.get("devices", 1) != 1:
        raise UserError(f"trainer.devices={node.get('devices')}: the stages run on one device in one process; "
                        "to use more, run categorisation's shards as separate jobs (categorize.shards, "
                        "categorize.shard)")
    prec = node.get("precision")
    if prec is not None and str(prec) not in PRECISIONS:
        raise UserError(f"trainer.precision={prec}: must be null (each stage's own), 64-true or 32-true")
