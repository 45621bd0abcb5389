"""The records one run of the visual stages uses, together (seed Ch. 7, Table 8.1)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from graspnet_affordance.detection.config import (
    AspectConfig,
    AssessmentConfig,
    DetectionConfig,
    FilterConfig,
    LearningConfig,
    PASConfig,
    WindowConfig,
)
from graspnet_affordance.records import record_or_error

__all__ = ["VisualSettings"]


@dataclass(frozen=True)
class VisualSettings:
    """PAS extraction, aspect clustering, model learning, matching, filtering, Algorithm 9's thresholds and the
    sliding-window classifiers: the settings of visual learning and of the evaluation's matching."""

    pas: PASConfig = PASConfig()
    aspects: AspectConfig = AspectConfig()
    learning: LearningConfig = LearningConfig()
    detection: DetectionConfig = DetectionConfig()
    filtering: FilterConfig = FilterConfig()
    assessment: AssessmentConfig = AssessmentConfig()
    windows: WindowConfig = WindowConfig()

    @classmethod
    def from_config(cls, cfg: Mapping) -> VisualSettings:
        """From a configuration with ``visual_learning.{pas, aspects, learning, detection, filtering, windows}``
        and ``assessment`` (any of them may be missing: the records' defaults); a bad value is one
        :class:`~graspnet_affordance.errors.UserError` naming its key."""
        vl = cfg.get("visual_learning") or {}
        nodes = {name: record_or_error(type(getattr(cls, name)), vl.get(name), f"visual_learning.{name}")
                 for name in ("pas", "aspects", "learning", "detection", "filtering", "windows")}
        return cls(**nodes, assessment=record_or_error(AssessmentConfig, cfg.get("assessment"), "assessment"))
