"""Command line: ``graspnet-affordance [task=NAME] [overrides...]`` (Hydra)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from graspnet_affordance.config import register_configs
from graspnet_affordance.errors import UserError

# The configs ship inside the package (``conf/`` at the top of a checkout links here), so an installed
# wheel finds them from any directory; GRASPNET_CONF points elsewhere.
CONF_DIR = os.environ.get("GRASPNET_CONF", str(Path(__file__).resolve().parent / "conf"))


@hydra.main(config_path=CONF_DIR, config_name="config", version_base="1.3")
def _main(cfg: DictConfig) -> float | None:
    """Run ``task.name``; returns the run's objective (``task.objective`` or the task's headline metric) for
    Hydra sweepers that optimise one (Optuna, Ax, Nevergrad)."""
    import logging
    import warnings

    from graspnet_affordance.tasks import TASKS, RunContext
    from graspnet_affordance.tasks.pipeline import check_stages, log_hparams, objective

    # Lightning's banners (GPU/TPU availability, tips) say nothing about this run.
    for name in ("pytorch_lightning", "lightning_fabric", "lightning.pytorch"):
        logging.getLogger(name).setLevel(logging.WARNING)
    warnings.filterwarnings("ignore", message=".*LeafSpec.*")
    warnings.filterwarnings("ignore", message=".*does not have many workers.*")

    from graspnet_affordance.config import check_config

    try:
        check_config(cfg)
        check_stages(cfg)
    except UserError as err:
        _forget_run_dir(Path(HydraConfig.get().runtime.output_dir))
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    ctx = RunContext(cfg, HydraConfig.get().runtime.output_dir, overrides=list(HydraConfig.get().overrides.task))
    try:
        value = objective(ctx, TASKS[cfg.task.name](ctx))
        log_hparams(ctx)
        if value is not None:
            logging.getLogger("graspnet_affordance").info("objective %s = %.6g",
                                                          cfg.task.get("objective") or "(headline)", value)
        return value
    except UserError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    finally:
        ctx.close()


def _forget_run_dir(run_dir: Path) -> None:
    """A start refused before any work leaves no run directory: remove it where it holds only what Hydra wrote
    (``.hydra/`` and the log), and its date directory once empty."""
    import logging
    import shutil

    if not run_dir.is_dir() or any(p.name not in (".hydra", f"{HydraConfig.get().job.name}.log")
                                   for p in run_dir.iterdir()):
        return
    logging.shutdown()  # the log file's handler lets go of it
    shutil.rmtree(run_dir, ignore_errors=True)
    parent = run_dir.parent
    if parent.is_dir() and not any(parent.iterdir()):
        parent.rmdir()


def main() -> None:
    register_configs()
    _main()


if __name__ == "__main__":
    main()
