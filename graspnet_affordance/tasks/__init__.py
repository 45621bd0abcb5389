"""Hydra-facing tasks: each takes a RunContext, writes artefacts into the run directory."""

from graspnet_affordance.tasks.base import RunContext
from graspnet_affordance.tasks.dataset import run_describe, run_generate
from graspnet_affordance.tasks.pipeline import STAGES, TASKS, run_pipeline

__all__ = ["RunContext", "run_describe", "run_generate", "run_pipeline", "STAGES", "TASKS"]
