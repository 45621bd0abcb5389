"""What every task shares: the run directory, TensorBoard, data loading, stage bookkeeping.

A stage writes its artefacts into ``<run_dir>/<stage>/`` and, last of all, a
``done.json`` marker (atomically) that lists them with their sizes and sha256
and holds the digest of the data set they were computed from. A run that is
started again in the same directory (``hydra.run.dir=...``) skips the stages
whose marker exists, so an interrupted pipeline resumes where it stopped;
``from_run=PATH`` reads finished stages from another run directory instead of
recomputing them. A marker whose artefacts are missing or changed, or whose data
set is not this run's, stops the run with one line naming the file and the stage
to rerun (:func:`graspnet_affordance.artefacts.check_finished`): a finished stage
is never silently reused on other data, nor silently recomputed.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from graspnet_affordance.artefacts import check_finished, run_chain, stage_record
from graspnet_affordance.data.format import GraspDataset, read_dataset
from graspnet_affordance.errors import UserError
from graspnet_affordance.io import atomic_write_json
from graspnet_affordance.synthetic.generator import SyntheticSpec, load_or_generate

log = logging.getLogger("graspnet_affordance")


class RunContext:
    """The state a task runs in: config, run directory, TensorBoard logger, device.

    One Lightning ``TensorBoardLogger`` writes the run's events to ``<run_dir>/tensorboard``: the stages' Trainers
    log through it (``self.log``), and :attr:`writer` (its SummaryWriter) takes figures, curves and text, so a
    run is one TensorBoard run with one HParams entry."""

    def __init__(self, cfg: DictConfig, run_dir: str | Path, overrides: list[str] | None = None):
        self.cfg = cfg
        self.overrides = list(overrides or [])  # the job's command-line overrides (the CLI passes Hydra's)
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.from_run = Path(cfg.from_run) if cfg.get("from_run") else None
        # from_run and the runs it took its own finished stages from, nearest first
        self.sources = run_chain(self.from_run) if self.from_run is not None else []
        self._logger = None
        self._dataset: GraspDataset | None = None

    # --- TensorBoard -------------------------------------------------------------------
    @property
    def logger(self):
        """The run's ``pytorch_lightning.loggers.TensorBoardLogger`` (``<run_dir>/tensorboard``)."""
        if self._logger is None:
            from pytorch_lightning.loggers import TensorBoardLogger

            self._logger = TensorBoardLogger(save_dir=str(self.run_dir), name="tensorboard", version="",
                                             default_hp_metric=False)
            # the resolved configuration from the start, so the first Trainer's hparams.yaml holds it (the
            # HParams entry with the headline metrics follows at the end: pipeline.log_hparams)
            config = OmegaConf.to_container(self.cfg, resolve=True) if OmegaConf.is_config(self.cfg) else {}
            config.pop("hydra", None)
            self._logger.log_hyperparams(config)
        return self._logger

    @property
    def writer(self):
        """The logger's ``SummaryWriter``, for figures, images, text and curves."""
        return self.logger.experiment

    def close(self) -> None:
        if self._logger is not None:
            self._logger.finalize("success")

    # --- where and how to compute --------------------------------------------------------
    @property
    def device(self):
        """The torch device of ``trainer.accelerator`` (auto: CUDA when torch finds one, else the CPU)."""
        import torch

        acc = str(self.cfg.trainer.accelerator)
        # cuda/gpu without a CUDA device is refused at start (config.check_trainer)
        return torch.device("cuda" if acc in ("cuda", "gpu") or (acc == "auto" and torch.cuda.is_available())
                            else "cpu")

    def dtype(self, default):
        """The dtype ``trainer.precision`` sets (64-true: float64, 32-true: float32), else the stage's ``default``."""
        import torch

        from graspnet_affordance.config import PRECISIONS

        prec = self.cfg.trainer.precision
        return default if prec is None else getattr(torch, PRECISIONS[str(prec)])

    def trainer(self, label: str = ""):
        """A Lightning ``Trainer`` for one stage: the configured accelerator, one device, the run's logger,
        no checkpoints (the stages write their own artefacts as they go), and, unless ``progress=false``, one
        progress bar on stderr labelled ``label`` (:func:`graspnet_affordance.progress.lightning_bar`).
        The stages run without gradients of their own (EM and matching are closed-form) except where a module
        enables them (the alignment search), so ``inference_mode`` is off."""
        import pytorch_lightning as pl

        from graspnet_affordance.progress import lightning_bar

        show = bool(self.cfg.progress)
        return pl.Trainer(accelerator=self.device.type, devices=1, logger=self.logger, enable_checkpointing=False,
                          enable_model_summary=False, enable_progress_bar=show,
                          callbacks=[lightning_bar(label)] if show else None, inference_mode=False)

    # --- stages ------------------------------------------------------------------------
    def stage_dir(self, stage: str) -> Path:
        """Where a finished stage's artefacts are: this run, else ``from_run`` or a run it took finished stages
        from (nearest first); else a new dir here."""
        here = self.run_dir / stage
        if self.is_done_in(here, stage):
            return here
        for source in self.sources:
            if self.is_done_in(source / stage, stage):
                return source / stage
        here.mkdir(parents=True, exist_ok=True)
        return here

    def is_done(self, stage: str) -> bool:
        """Whether the stage has finished here or in ``from_run`` (creates nothing).

        Raises :class:`~graspnet_affordance.artefacts.ArtefactError` where a marker is found whose
        artefacts are missing or changed, or whose data set is not this run's.
        """
        return any(self.is_done_in(d / stage, stage) for d in [self.run_dir, *self.sources])

    def is_done_in(self, stage_dir: Path, stage: str) -> bool:
        """Whether ``stage_dir`` holds the stage finished (checked as for :meth:`is_done`)."""
        if not (stage_dir / "done.json").exists():
            return False
        if stage == "dataset" and self.cfg.data.source == "synthetic":  # known by its spec, before it is read
            want = self.synthetic_spec().digest()
            return check_finished(stage_dir, stage, expect=lambda done: None if done.get("digest") == want else (
                f"the stage holds synthetic data set {done.get('digest')}, this run's configuration gives {want}"))
        return check_finished(stage_dir, stage, self.dataset().digest) is not None

    def mark_done(self, stage: str, summary: dict[str, Any], started: float) -> None:
        """Write ``<stage>/done.json``: the summary, the seconds taken, the data set's digest and the size and
        sha256 of every artefact in the stage directory."""
        summary = {"stage": stage, "seconds": round(time.time() - started, 3), **summary,
                   "dataset_digest": self.dataset().digest, "artefacts": stage_record(self.run_dir / stage)}
        atomic_write_json(self.run_dir / stage / "done.json", summary)

    # --- data --------------------------------------------------------------------------
    def synthetic_spec(self) -> SyntheticSpec:
        s = OmegaConf.to_container(self.cfg.data.synthetic, resolve=True)
        for extra in ("cache_dir", "hardlink"):  # where the cache is and how a run copies it: not the content
            s.pop(extra, None)
        return SyntheticSpec(**s)

    def dataset(self) -> GraspDataset:
        """The configured data set, read through format v1 (the run's own copy of the synthetic data set, else
        the cached one; or a directory)."""
        if self._dataset is None:
            d = self.cfg.data
            if d.source == "synthetic":
                # a run that has written its data set reads it from there, not from the cache
                here = self.run_dir / "dataset"
                if self.is_done_in(here, "dataset"):
                    self._dataset = read_dataset(here)
                else:
                    self._dataset = load_or_generate(self.synthetic_spec(), d.synthetic.cache_dir,
                                                     progress=bool(self.cfg.progress))
            elif d.source == "directory":
                if not d.root:
                    raise UserError("data.root must name a format-v1 directory when data=directory")
                self._dataset = read_dataset(d.root)
            else:
                raise UserError(f"data.source must be 'synthetic' or 'directory', got {d.source!r}")
            self.record_dataset(self._dataset)
        return self._dataset

    def record_dataset(self, data: GraspDataset) -> None:
        """``<run>/dataset/source.json``: the data set this run reads (root, name, digest, camera) and the run it
        takes finished stages from, so that a run directory says what it was computed from (a proposer built from
        it finds its camera). A run holding its own copy of the data set (``<run>/dataset/done.json``) needs none."""
        here = self.run_dir / "dataset"
        if (here / "done.json").exists():
            return
        record = {"root": str(data.root) if data.root is not None else None, "name": data.name,
                  "digest": data.digest, "camera": data.camera.to_yaml() if data.camera is not None else None,
                  "from_run": str(self.from_run) if self.from_run is not None else None}
        path = here / "source.json"
        try:
            if json.loads(path.read_text()) == record:
                return
        except (OSError, ValueError):
            pass
        atomic_write_json(path, record)


def progress(iterable, desc: str, enabled: bool = True, total: int | None = None):
    """A progress bar on stderr (off when not enabled): :func:`graspnet_affordance.progress.bar`."""
    from graspnet_affordance.progress import bar

    return bar(iterable, desc, enabled, total)


def write_summary(path: Path, summary: dict) -> None:
    atomic_write_json(path, summary)
    log.debug("wrote %s", path)


def dumps(obj) -> str:
    return json.dumps(obj, indent=2)
