"""The main job: every stage in order, skipping stages already finished in the run directory."""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from graspnet_affordance.data.format import read_dataset
from graspnet_affordance.data.images import decode_all
from graspnet_affordance.detection.settings import VisualSettings
from graspnet_affordance.io import atomic_write_text
from graspnet_affordance.tasks.base import RunContext, log
from graspnet_affordance.tasks.categorize import check_settings, run_categorize
from graspnet_affordance.tasks.dataset import format_summary, run_describe, run_generate, summarise
from graspnet_affordance.tasks.evaluate import evaluate_settings, run_evaluate
from graspnet_affordance.tasks.protograsps import run_protograsps
from graspnet_affordance.tasks.summarize import run_summarize
from graspnet_affordance.tasks.visual_learning import check_grasp_types, resolve_grasp_types, run_visual_learning


def _dataset_stage(ctx: RunContext) -> dict:
    """Synthetic data: generate into the run directory (from a cache entry checked against its manifest); a
    directory data set: validate it, decoding every image once."""
    if ctx.cfg.data.source == "synthetic":
        if not ctx.is_done("dataset"):
            run_generate(ctx)
        ctx._dataset = read_dataset(ctx.stage_dir("dataset"))
        s = summarise(ctx._dataset)
        ctx.writer.add_text("data/summary", "    " + format_summary(s).replace("\n", "\n    "))
        return s
    started = time.time()
    data = ctx.dataset()
    s = summarise(data)
    if data.images and not ctx.is_done("dataset"):  # the first stage that reads images decodes each once: a
        s["images_decoded"] = decode_all(data)  # damaged file stops the run here, not after minutes of work
    log.info("%s", format_summary(s))
    ctx.writer.add_text("data/summary", "    " + format_summary(s).replace("\n", "\n    "))
    ctx.mark_done("dataset", {"samples": s["samples"], "root": s["root"]}, started)
    return s


VISUAL = ("visual_learning", "evaluate")  # stages that need image triplets


def _visual_prerequisites(ctx: RunContext) -> tuple[str, ...]:
    """Visual learning needs the categorisation when its grasp types are the unified models' (learned)."""
    mode = resolve_grasp_types(ctx.dataset(), str(ctx.cfg.visual_learning.grasp_types))
    return ("categorize",) if mode == "learned" else ()


@dataclass(frozen=True)
class Stage:
    """A stage of the pipeline: what runs it, and the stages that must have finished before it (a tuple, or a
    function of the run for a prerequisite that depends on the settings)."""

    run: Callable[[RunContext], Any]
    requires: tuple[str, ...] | Callable[[RunContext], tuple[str, ...]] = ()

    def prerequisites(self, ctx: RunContext) -> tuple[str, ...]:
        return self.requires(ctx) if callable(self.requires) else self.requires


# The stages, in the order the pipeline runs them, and what each needs first: the one place that says it.
STAGES = {
    "dataset": Stage(_dataset_stage),
    "protograsps": Stage(run_protograsps),
    "categorize": Stage(run_categorize, ("protograsps",)),
    "visual_learning": Stage(run_visual_learning, _visual_prerequisites),
    "evaluate": Stage(run_evaluate, ("visual_learning",)),
}


def run_stage(ctx: RunContext, name: str):
    """Run stage ``name``, first running every prerequisite (transitively) that has not finished here or in
    ``from_run``; returns what the stage returns."""
    for req in STAGES[name].prerequisites(ctx):
        if not ctx.is_done(req):
            log.info("stage %s needs %s first", name, req)
            run_stage(ctx, req)
    return STAGES[name].run(ctx)


def _has_images(ctx: RunContext) -> bool:
    if ctx.cfg.data.source == "synthetic":
        return int(ctx.cfg.data.synthetic.views_per_type) > 0
    col = ctx.dataset().images.get("img_obj_left")
    return col is not None and bool((col != "").any())


def check_stage_names(names) -> None:
    """``task.stages``: each a stage of the pipeline (a one-line UserError naming the unknown ones)."""
    unknown = [n for n in names if n not in STAGES]
    if unknown:
        from graspnet_affordance.errors import UserError

        raise UserError(f"task.stages: unknown stage(s) {unknown}; known: {', '.join(STAGES)}")


def run_pipeline(ctx: RunContext) -> dict:
    names = list(ctx.cfg.task.stages) or list(STAGES)
    check_stage_names(names)
    if not ctx.cfg.task.stages and not _has_images(ctx):
        log.warning("the data set has no images: stages %s skipped", ", ".join(n for n in names if n in VISUAL))
        names = [n for n in names if n not in VISUAL]
    results = {}
    for name in names:
        if name != "dataset" and ctx.is_done(name):
            log.info("stage %s: already done in %s, skipped", name, ctx.stage_dir(name))
            continue
        log.info("stage %s", name)
        results[name] = run_stage(ctx, name)
    text = headline(ctx)
    if text:
        atomic_write_text(ctx.run_dir / "summary.md", text + "\n")
        log.info("%s", text)
    log.info("run directory: %s", ctx.run_dir)
    return results


def headline(ctx: RunContext) -> str:
    """The headline figures of the finished stages, as a few lines of Markdown."""
    from graspnet_affordance.artefacts import load_json

    def load(stage, name):
        path = ctx.stage_dir(stage) / name if ctx.is_done(stage) else None
        return load_json(path, stage) if path is not None and path.is_file() else None

    lines = []
    pg = load("protograsps", "done.json")
    if pg:
        lines.append(f"- proto-grasps: {pg.get('objects', '?')} objects, {pg.get('mean_components', float('nan')):.2f} "
                     "components per object")
    cm = load("categorize", "metrics.json")
    if cm and "rand_index" in cm:
        lines.append(f"- categories: {cm.get('categories_found')} found, Rand index {cm['rand_index']:.3f}, "
                     f"adjusted {cm['adjusted_rand_index']:.3f}")
    vl = load("visual_learning", "bank.json")
    if vl:
        k = vl["mean_validation_kappa"]
        kept = f"{k['after_kappa']:.2f}" if vl["after_kappa"] else "none kept"
        lines.append(f"- shape models: {vl['models_learned']} learned, {vl['after_energy']} after step I, "
                     f"{vl['after_kappa']} after step II (validation kappa {k['learned']:.2f} -> {kept})")
    ev = load("evaluate", "metrics.json")
    if ev:
        prec = {c: m["top1"]["precision"] for c, m in ev["categories"].items()}
        ok = [v for v in prec.values() if v == v]
        best = ", ".join(f"{c} {v:.2f}" for c, v in sorted(prec.items(), key=lambda kv: -np.nan_to_num(kv[1]))[:3]
                         if v == v)
        mean = np.mean(ok) if ok else float("nan")
        found = (f"top-1 precision {mean:.2f} mean over the {len(ok)} categories with matches (best: {best})"
                 if ok else "no category had a match above its model threshold")
        report = ctx.stage_dir("evaluate") / "report.md"
        lines.append(f"- evaluation: {ev['images']} test views; {found}; report {report}")
    return "## Summary\n\n" + "\n".join(lines) if lines else ""


# The number each stage reports as its result, for sweeps that optimise one (``task.objective``).
HEADLINES = {"protograsps": "mean_test_log_likelihood", "categorize": "adjusted_rand_index",
             "visual_learning": "after_kappa", "evaluate": "mean_top1_precision"}


def objective(ctx: RunContext, result) -> float | None:
    """The value a sweep optimises: ``task.objective`` (``stage.key``, or ``key`` of a one-stage task; nested keys
    dotted) looked up in what the stage returned in this run, else in its ``done.json`` / ``metrics.json``.
    Without ``task.objective``: the task's headline (``HEADLINES``; the pipeline's: that of the last finished
    stage that has one). None when there is none (a task without a headline, a data set without categories)."""
    from graspnet_affordance.artefacts import load_json
    from graspnet_affordance.errors import UserError

    name = str(ctx.cfg.task.name)
    key = ctx.cfg.task.get("objective")
    ran = dict(result) if name == "pipeline" and isinstance(result, dict) else {name: result}

    def record(stage: str) -> dict:
        if isinstance(ran.get(stage), dict):
            return ran[stage]
        out = {}
        if ctx.is_done(stage):
            for f in ("done.json", "metrics.json"):
                path = ctx.stage_dir(stage) / f
                if path.is_file():
                    out.update(load_json(path, stage))
        return out

    if key is None:
        stages = [s for s in STAGES if s in HEADLINES and (s in ran or ctx.is_done(s))] if name == "pipeline" else \
            [name] if name in HEADLINES else []
        if not stages:
            return None
        stage, path = stages[-1], [HEADLINES[stages[-1]]]
    else:
        parts = str(key).split(".")
        if parts[0] in STAGES and len(parts) > 1:
            stage, path = parts[0], parts[1:]
        elif name in STAGES:
            stage, path = name, parts
        else:
            raise UserError(f"task.objective={key}: name the stage first (e.g. protograsps.mean_test_log_likelihood)")
    value = record(stage)
    for i, k in enumerate(path):
        if not isinstance(value, dict) or k not in value:
            if key is None:
                return None
            where = ".".join([stage, *path[:i]])
            known = ", ".join(sorted(value)) if isinstance(value, dict) and value else "nothing (stage not run)"
            raise UserError(f"task.objective={key}: {where} has no {k!r}; it has {known}")
        value = value[k]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise UserError(f"task.objective={key or '.'.join([stage, *path])}: {value!r} is not a number")
    return float(value)


def headline_metrics(ctx: RunContext) -> dict[str, float]:
    """The finished stages' headline numbers, for TensorBoard's HParams tab: proto-grasp likelihood and
    components, Rand index and ARI, kept models and their mean kappa, top-1 precision per category."""
    from graspnet_affordance.artefacts import load_json

    def load(stage, name):  # (stage_dir creates the directory of a stage that has not run: ask is_done first)
        if not ctx.is_done(stage):
            return {}
        path = ctx.stage_dir(stage) / name
        return load_json(path, stage) if path.is_file() else {}

    out = {}
    pg = load("protograsps", "done.json")
    for k in ("mean_test_log_likelihood", "mean_components"):
        if k in pg:
            out[f"protograsps/{k}"] = pg[k]
    cm = load("categorize", "metrics.json")
    for k in ("categories_found", "rand_index", "adjusted_rand_index"):
        if k in cm:
            out[f"categorize/{k}"] = cm[k]
    vl = load("visual_learning", "bank.json")
    if vl:
        out["visual_learning/models_kept"] = vl["after_kappa"]
        out["visual_learning/mean_kappa_kept"] = vl["mean_validation_kappa"]["after_kappa"]
    ev = load("evaluate", "metrics.json")
    for cat, m in ev.get("categories", {}).items():
        if m["top1"]["tp"] + m["top1"]["fp"]:
            out[f"evaluate/top1_precision/{cat}"] = m["top1"]["precision"]
    if "mean_top1_precision" in ev:
        out["evaluate/mean_top1_precision"] = ev["mean_top1_precision"]
    return {f"hparams/{k}": float(v) for k, v in out.items() if isinstance(v, (int, float)) and v == v}


def log_hparams(ctx: RunContext) -> None:
    """One HParams entry for the run: its configuration (scalar leaves, dotted names) and headline metrics, so
    that the jobs of a multirun (``tensorboard --logdir SWEEP_DIR``) compare side by side."""
    from omegaconf import OmegaConf

    metrics = headline_metrics(ctx)
    if not metrics:
        return
    flat: dict = {}

    def walk(node, prefix):
        if isinstance(node, dict):
            for k, v in node.items():
                walk(v, f"{prefix}{k}.")
        elif isinstance(node, (bool, int, float, str)):
            flat[prefix[:-1]] = node
        else:  # lists, None
            flat[prefix[:-1]] = str(node)

    cfg = OmegaConf.to_container(ctx.cfg, resolve=True)
    cfg.pop("hydra", None)
    walk(cfg, "")
    # what this job was given on the command line (where a sweep's jobs differ), one column each, first in
    # TensorBoard's order: "_" + the key, with the configuration's value where the key is one of its leaves
    for item in ctx.overrides:
        key, _, value = item.lstrip("+~").partition("=")
        flat[f"_{key}"] = flat.get(key, value)
    ctx.logger.log_hyperparams(flat, metrics)  # Lightning's hparams entry: the config next to the metrics


TASKS = {
    "pipeline": run_pipeline,
    "generate": run_generate,
    "describe": run_describe,
    **{name: functools.partial(run_stage, name=name) for name in STAGES if name != "dataset"},
    "summarize": run_summarize,
}


def check_stages(cfg) -> None:
    """The task's name, ``from_run``, and every stage's settings built as the stages build them (categorisation's
    searches and edge rule, the visual records, the evaluation's), so that a bad value stops the run before any
    work, whichever stage reads it (the CLI calls it after :func:`graspnet_affordance.config.check_config`)."""
    from pathlib import Path

    from graspnet_affordance.errors import UserError

    task = cfg.get("task") or {}
    name = task.get("name")
    if name is not None and name not in TASKS:
        raise UserError(f"task.name={name}: must be one of {', '.join(TASKS)} (task=NAME picks one)")
    check_stage_names(list(task.get("stages") or []))
    from_run = cfg.get("from_run")
    if from_run and not Path(from_run).is_dir():
        raise UserError(f"from_run={from_run}: no such run directory (from_run names a run directory whose finished "
                        "stages are reused)")
    if from_run and not any(Path(from_run).glob("*/done.json")):
        raise UserError(f"from_run={from_run}: no finished stage there (no <stage>/done.json); from_run names a run "
                        "directory whose finished stages are reused")
    data = cfg.get("data") or {}
    if data.get("source") == "directory":  # the data set's directory, before a run directory is kept for it
        root = data.get("root")
        if not root:
            raise UserError("data.root must name a format-v1 directory when data=directory")
        if Path(root).exists() and not Path(root).is_dir():
            raise UserError(f"{root}: is not a directory (a format-v1 data set is a directory holding dataset.yaml "
                            "and samples.csv)")
        if not Path(root).is_dir():
            raise UserError(f"{root}: data set directory does not exist")
    if cfg.get("categorize") is not None:
        check_settings(cfg.categorize)
    if cfg.get("visual_learning") is not None:
        VisualSettings.from_config(cfg)
        check_grasp_types(cfg.visual_learning.grasp_types)
    ev = evaluate_settings(cfg)[0]
    if ev.test_images and not (Path(ev.test_images) / "dataset.yaml").is_file():
        raise UserError(f"evaluate.test_images={ev.test_images}: no data set there (no dataset.yaml); it names a "
                        "data set directory holding this data set's samples recorded again")
