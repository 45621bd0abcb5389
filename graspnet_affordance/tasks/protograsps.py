"""ProtoGraspTask (seed §5.1, Table 6.1): one pose mixture per object, EM x restarts x sizes, ICL.

Run by a Lightning ``Trainer.predict`` over the GraspDataModule (``trainer.*``: the
accelerator the poses are moved to, ``trainer.precision`` their dtype): one object per
step, so the Trainer's progress bar counts objects. Each object's fit is written
to ``protograsps/objects/<object_id>.pt`` as soon as it is done, with the digest of
the data set it was fitted on, so an interrupted stage resumes with the objects it
had finished (and stops, naming the file, if the data set has changed since).
"""

from __future__ import annotations

import time
import zlib
from pathlib import Path

import numpy as np
import pytorch_lightning as pl
import torch

from graspnet_affordance.artefacts import check_pose_mixtures, inputs_changed, load_pose_mixtures, load_torch
from graspnet_affordance.data.datamodule import GraspDataModule
from graspnet_affordance.io import atomic_json_and_torch, atomic_torch_save
from graspnet_affordance.mixtures import PoseMixture, fit_pose_mixture
from graspnet_affordance.mixtures.icl import ZETA_SINGLE
from graspnet_affordance.tasks.base import RunContext, log

STAGE = "protograsps"


def component_records(model: PoseMixture) -> list[dict]:
    """Per active component: weight, family, kappa, axes, centre mean and covariance, offset."""
    out = []
    cov = model.scale_tril @ model.scale_tril.transpose(-1, -2)
    for k in range(model.num_components):
        if not bool(torch.isfinite(model.log_weights[k])):
            continue
        out.append({
            "weight": float(model.log_weights[k].exp()),
            "family": "girdle" if bool(model.girdle[k]) else "watson",
            "kappa": float(model.kappa[k]),
            "axes": model.axes[k].T.tolist() if bool(model.girdle[k]) else [model.axes[k, :, 0].tolist()],
            "mean": model.component_means[k].tolist(),
            "covariance": cov[k].tolist(),
            "offset": model.offset[k].tolist(),
        })
    return out


class ProtoGraspTask(pl.LightningModule):
    """Fits the proto-grasp mixture of each object the datamodule serves.

    Args:
        out_dir: the stage directory (per-object results land in ``out_dir/objects``).
        max_components, restarts, steps, zeta, seeded_fraction: Table 6.1 and the
            k-means++ share of restarts.
        seed: base seed; each object's generator is seeded by (seed, object id).
        writer: optional TensorBoard SummaryWriter for curves and figures.
        dataset_digest: the data set's digest, stored with each object's fit and checked on resume.
    """

    def __init__(self, out_dir: Path, max_components=10, restarts=40, steps=20, zeta=ZETA_SINGLE, seeded_fraction=0.5,
                 seed=0, writer=None, figures=True, dataset_digest: str | None = None):
        super().__init__()
        self.out_dir = Path(out_dir)
        self.options = dict(max_components=max_components, restarts=restarts, steps=steps, zeta=zeta,
                            seeded_fraction=seeded_fraction)
        self.seed, self.writer, self.figures = seed, writer, figures
        self.dataset_digest = dataset_digest

    def _path(self, object_id: str) -> Path:
        return self.out_dir / "objects" / f"{object_id.replace('/', '_')}.pt"

    def _resume(self, path: Path, object_id: str):
        """An earlier fit of this object: checked to be one, of this object, on this data set."""

        def check(saved):
            if not isinstance(saved, dict) or not isinstance(saved.get("record"), dict):
                raise KeyError("no fit record")
            if saved["record"].get("object_id") != object_id:
                raise ValueError(f"the fit of object {saved['record'].get('object_id')!r}, not {object_id!r}")
            check_pose_mixtures({object_id: saved.get("model")})

        saved = load_torch(path, STAGE, check)
        found = saved.get("dataset_digest")
        if self.dataset_digest is not None and found is not None and found != self.dataset_digest:
            raise inputs_changed(path, STAGE, f"fitted on another data set (digest {found[:12]}, this run's is "
                                 f"{self.dataset_digest[:12]})", self.out_dir)
        return saved["record"], saved["model"]

    def predict_step(self, batch, batch_idx):
        object_id = batch["object_id"]
        path = self._path(object_id)
        if path.is_file():
            return self._resume(path, object_id)
        started = time.perf_counter()
        g = torch.Generator().manual_seed((self.seed * 1_000_003 + zlib.crc32(object_id.encode())) % 2**63)
        with torch.no_grad():
            fit = fit_pose_mixture(batch["p_em_train"], batch["q_em_train"], batch["p_em_val"], batch["q_em_val"],
                                   generator=g, p_test=batch["p_em_test"], q_test=batch["q_em_test"], **self.options)
        n_test = max(len(batch["p_em_test"]), 1)
        # EM's training log-likelihood per step of the candidate ICL selected (restart r, size b)
        r, b = divmod(int(fit.icl_table(self.options["zeta"]).reshape(-1).argmin()), fit.history.shape[-1])
        curve = (fit.history[:, r, b] / len(batch["p_em_train"])).tolist()
        record = {
            "object_id": object_id,
            "n_components": fit.n_components,
            "icl": fit.icl.tolist(),
            "train_log_likelihood": fit.train_log_likelihood / len(batch["p_em_train"]),
            "val_log_likelihood": fit.val_log_likelihood / len(batch["p_em_val"]),
            "test_log_likelihood": (fit.test_log_likelihood or 0.0) / n_test,
            "n_train": len(batch["p_em_train"]), "n_val": len(batch["p_em_val"]), "n_test": len(batch["p_em_test"]),
            "seconds": time.perf_counter() - started,
            "components": component_records(fit.model),
            "em_curve": curve,
        }
        model = {k: v.detach().cpu().clone() if torch.is_tensor(v) else v for k, v in fit.model.state_dict().items()}
        atomic_torch_save(path, {"record": record, "model": model, "dataset_digest": self.dataset_digest})
        self._log(batch_idx, record, fit.model.to("cpu"),
                  {k: v.cpu() if torch.is_tensor(v) else v for k, v in batch.items()})
        return record, model

    def _log(self, index: int, record, model, batch):
        """TensorBoard: the object's ICL against the number of components and its EM curve (one chart each), and
        its log-likelihoods and component count as points of one chart per quantity (step: the object's index in
        the data set's order, ``protograsps/objects`` names them)."""
        if self.writer is None:
            return
        obj = record["object_id"]
        for k, v in enumerate(record["icl"], start=1):
            self.writer.add_scalar(f"protograsps_icl/{obj}", v, k)
        for key in ("train_log_likelihood", "val_log_likelihood", "test_log_likelihood", "n_components"):
            self.writer.add_scalar(f"protograsps/{key}", record[key], index)
        for step, v in enumerate(record.get("em_curve", [])):  # EM's log-likelihood per sample, per step
            self.writer.add_scalar(f"protograsps_em/{obj}", v, step)
        if self.figures:
            from graspnet_affordance.plots import pose_mixture_figure

            title = f"{obj}: {record['n_components']} proto-grasps"
            fig = pose_mixture_figure(model, batch["p_em_train"], batch["q_em_train"],
                                      title)
            self.writer.add_figure(f"protograsps_model/{obj}", fig, 0)


def run_protograsps(ctx: RunContext) -> dict:
    started = time.time()
    cfg, d = ctx.cfg.protograsps, ctx.cfg.data
    out = ctx.run_dir / STAGE
    dm = GraspDataModule(ctx.dataset, fold=d.fold, n_train_folds=d.n_train_folds, n_folds=d.n_folds,
                         split_seed=d.split_seed, dtype=ctx.dtype(torch.float64))
    task = ProtoGraspTask(out, cfg.max_components, cfg.restarts, cfg.steps, cfg.zeta, cfg.kmeanspp_fraction,
                          seed=ctx.cfg.seed, writer=ctx.writer, figures=cfg.figures,
                          dataset_digest=ctx.dataset().digest)
    # the Trainer moves each object's poses to the device
    results = ctx.trainer("protograsps: objects").predict(task, datamodule=dm)
    records = [r for r, _ in results]
    models = {r["object_id"]: m for r, m in results}
    ctx.writer.add_text("protograsps/objects", "\n".join(f"    {k}: {r['object_id']}" for k, r in enumerate(records)))
    summary = {"objects": len(records), "mean_components": float(np.mean([r["n_components"] for r in records])),
               "mean_test_log_likelihood": float(np.mean([r["test_log_likelihood"] for r in records]))}
    data = dm.dataset
    if data.grasp_label is not None:
        right = [r["n_components"] == len(set(data.grasp_label[data.rows_of(r["object_id"])])) for r in records]
        summary["share_components_equal_grasp_labels"] = float(np.mean(right))
        summary["objects_with_other_count"] = {r["object_id"]: r["n_components"] for r, ok in zip(records, right)
                                               if not ok}
    atomic_json_and_torch(out / "proto_grasps.json", {"config": dict(cfg), "summary": summary, "objects": records},
                          out / "models.pt", models)
    log.info("proto-grasps: %s", summary)
    share = summary.get("share_components_equal_grasp_labels")
    log.info("proto-grasps: %d objects, mean %.2f components%s", len(records), summary["mean_components"],
             "" if share is None else f", {100 * share:.0f}% with as many components as grasp labels")
    ctx.mark_done(STAGE, summary, started)
    return summary


def load_models(stage_dir: Path) -> dict[str, PoseMixture]:
    """The per-object PoseMixtures written by the stage (``torch.load(weights_only=True)``, checked: a missing,
    cut-off or foreign ``models.pt`` is an :class:`~graspnet_affordance.artefacts.ArtefactError`)."""
    return load_pose_mixtures(Path(stage_dir) / "models.pt", STAGE)


__all__ = ["ProtoGraspTask", "run_protograsps", "load_models", "component_records"]
