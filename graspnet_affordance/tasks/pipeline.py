"""The main job: every stage in order, skipping stages already finished in the run directory."""

from __future__ import annotations

import time

from graspnet_affordance.data.format import read_dataset
from graspnet_affordance.tasks.base import RunContext, log
from graspnet_affordance.tasks.categorize import run_categorize
from graspnet_affordance.tasks.dataset import format_summary, run_describe, run_generate, summarise
from graspnet_affordance.tasks.evaluate import run_evaluate
from graspnet_affordance.tasks.protograsps import run_protograsps
from graspnet_affordance.tasks.summarize import run_summarize
from graspnet_affordance.tasks.visual_learning import run_visual_learning


def _dataset_stage(ctx: RunContext) -> dict:
    """Synthetic data: generate into the run directory; a directory data set: validate it."""
    if ctx.cfg.data.source == "synthetic":
        if not ctx.is_done("dataset"):
            run_generate(ctx)
        ctx._dataset = read_dataset(ctx.stage_dir("dataset"))
        return summarise(ctx._dataset)
    started = time.time()
    s = summarise(ctx.dataset())
    print(format_summary(s))
    ctx.mark_done("dataset", {"samples": s["samples"], "root": s["root"]}, started)
    return s


VISUAL = ("visual_learning", "evaluate")  # stages that need image triplets
# Stage name -> function; the pipeline runs them in this order.
STAGES = {
    "dataset": _dataset_stage,
    "protograsps": run_protograsps,
    "categorize": run_categorize,
    "visual_learning": run_visual_learning,
    "evaluate": run_evaluate,
}


def _has_images(ctx: RunContext) -> bool:
    if ctx.cfg.data.source == "synthetic":
        return int(ctx.cfg.data.synthetic.views_per_type) > 0
    col = ctx.dataset().images.get("img_obj_left")
    return col is not None and bool((col != "").any())


def run_pipeline(ctx: RunContext) -> dict:
    names = list(ctx.cfg.task.stages) or list(STAGES)
    unknown = [n for n in names if n not in STAGES]
    if unknown:
        from graspnet_affordance.errors import UserError

        raise UserError(f"task.stages: unknown stage(s) {unknown}; known: {', '.join(STAGES)}")
    if not ctx.cfg.task.stages and not _has_images(ctx):
        log.warning("the data set has no images: stages %s skipped", ", ".join(n for n in names if n in VISUAL))
        names = [n for n in names if n not in VISUAL]
    results = {}
    for name in names:
        if name != "dataset" and ctx.is_done(name):
            log.info("stage %s: already done in %s, skipped", name, ctx.stage_dir(name))
            continue
        log.info("stage %s", name)
        results[name] = STAGES[name](ctx)
    print(f"run directory: {ctx.run_dir}")
    return results


TASKS = {
    "pipeline": run_pipeline,
    "generate": run_generate,
    "describe": run_describe,
    "protograsps": run_protograsps,
    "categorize": run_categorize,
    "summarize": run_summarize,
    "visual_learning": run_visual_learning,
    "evaluate": run_evaluate,
}
