"""What every task shares: the run directory, TensorBoard, data loading, stage bookkeeping.

A stage writes its artefacts into ``<run_dir>/<stage>/`` and, last of all, a
``done.json`` marker (atomically). A run that is started again in the same
directory (``hydra.run.dir=...``) skips the stages whose marker exists, so an
interrupted pipeline resumes where it stopped; ``from_run=PATH`` reads finished
stages from another run directory instead of recomputing them.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from graspnet_affordance.data.format import GraspDataset, read_dataset
from graspnet_affordance.data.synthetic import SyntheticSpec, load_or_generate
from graspnet_affordance.errors import UserError
from graspnet_affordance.io import atomic_write_json

log = logging.getLogger("graspnet_affordance")


class RunContext:
    """The state a task runs in: config, run directory, TensorBoard writer."""

    def __init__(self, cfg: DictConfig, run_dir: str | Path):
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.from_run = Path(cfg.from_run) if cfg.get("from_run") else None
        self._writer = None
        self._dataset: GraspDataset | None = None

    # --- TensorBoard -------------------------------------------------------------------
    @property
    def writer(self):
        if self._writer is None:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(log_dir=str(self.run_dir / "tensorboard"))
        return self._writer

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()

    # --- stages ------------------------------------------------------------------------
    def stage_dir(self, stage: str) -> Path:
        """Where a finished stage's artefacts are: this run, else ``from_run``; else a new dir here."""
        here = self.run_dir / stage
        if (here / "done.json").is_file():
            return here
        if self.from_run is not None and (self.from_run / stage / "done.json").is_file():
            return self.from_run / stage
        here.mkdir(parents=True, exist_ok=True)
        return here

    def is_done(self, stage: str) -> bool:
        """Whether the stage has finished here or in ``from_run`` (creates nothing)."""
        dirs = [self.run_dir] + ([self.from_run] if self.from_run is not None else [])
        return any((d / stage / "done.json").is_file() for d in dirs)

    def mark_done(self, stage: str, summary: dict[str, Any], started: float) -> None:
        summary = {"stage": stage, "seconds": round(time.time() - started, 3), **summary}
        atomic_write_json(self.run_dir / stage / "done.json", summary)

    # --- data --------------------------------------------------------------------------
    def synthetic_spec(self) -> SyntheticSpec:
        s = OmegaConf.to_container(self.cfg.data.synthetic, resolve=True)
        s.pop("cache_dir", None)
        return SyntheticSpec(**s)

    def dataset(self) -> GraspDataset:
        """The configured data set, read through format v1 (cached synthetic or a directory)."""
        if self._dataset is None:
            d = self.cfg.data
            if d.source == "synthetic":
                self._dataset = load_or_generate(self.synthetic_spec(), d.synthetic.cache_dir)
            elif d.source == "directory":
                if not d.root:
                    raise UserError("data.root must name a format-v1 directory when data=directory")
                self._dataset = read_dataset(d.root)
            else:
                raise UserError(f"data.source must be 'synthetic' or 'directory', got {d.source!r}")
        return self._dataset


def progress(iterable, desc: str, enabled: bool = True, total: int | None = None):
    """A tqdm progress bar on stderr (off when not enabled)."""
    from tqdm import tqdm

    return tqdm(iterable, desc=desc, total=total, disable=not enabled, file=sys.stderr, dynamic_ncols=True,
                leave=False)


def write_summary(path: Path, summary: dict) -> None:
    atomic_write_json(path, summary)
    log.debug("wrote %s", path)


def dumps(obj) -> str:
    return json.dumps(obj, indent=2)
