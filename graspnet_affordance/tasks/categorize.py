"""CategorizeTask (seed §5.2 to §5.4): objects categorised by how they are grasped.

1. L_ij for every ordered pair of objects (Eq. 5.1): object j's EM-training
   samples aligned to object i's proto-grasp model, all pairs and starts batched.
2. s_ij = min(L_ij, L_ji) (Eq. 5.2) on a unit-free scale (``normalisation``),
   the weighted adjacency, the modified HCS clustering (Algorithms 6 and 7).
3. Per found category one unified model (ζ = 13) and a grasp type per sample.

Artefacts in ``<run>/categorize/``: ``similarity.csv`` (raw L, model i = row),
``categories.csv``, ``alignments.pt`` (+ ``alignments.json``), ``grasp_types.csv``,
``unified_models.pt``, ``metrics.json``.
"""

from __future__ import annotations

import csv
import io
import time

import numpy as np
import torch

from graspnet_affordance.categorize import (
    ObjectAligner,
    adjusted_rand_index,
    gap_adjacency,
    grasp_type_agreement,
    modified_hcs,
    pad_samples,
    pairwise_log_likelihood,
    rand_index,
    reference_log_density,
    relative_log_likelihood,
    similarity_matrix,
    stack_mixtures,
    unified_category_model,
    weighted_adjacency,
)
from graspnet_affordance.data.datamodule import GraspDataModule
from graspnet_affordance.errors import UserError
from graspnet_affordance.io import atomic_torch_save, atomic_write_json, atomic_write_text
from graspnet_affordance.mixtures import PoseMixture
from graspnet_affordance.tasks.base import RunContext, log
from graspnet_affordance.tasks.protograsps import component_records, load_models, run_protograsps

STAGE = "categorize"
NORMALISATIONS = ("relative", "raw", "gap")


def adjacency(L: torch.Tensor, reference: torch.Tensor, normalisation: str, threshold: float) -> torch.Tensor:
    """Weighted adjacency from raw L (n, n) and the per-object reference log-density (n,).

    ``relative``: the seed's m_ij on L minus each data object's reference log-density (a
    single Gaussian on its positions, uniform orientation), so threshold 0 means "no better
    than a structureless blob" whatever the units; ``raw``: the seed's m_ij on L itself;
    ``gap``: exp(s_ij - max(s_ii, s_jj)) for gaps under ``threshold`` nats per sample.
    """
    if normalisation == "relative":
        return weighted_adjacency(similarity_matrix(relative_log_likelihood(L, reference)), threshold)
    if normalisation == "raw":
        return weighted_adjacency(similarity_matrix(L), threshold)
    if normalisation == "gap":
        return gap_adjacency(similarity_matrix(L), threshold)
    raise UserError(f"categorize.normalisation must be one of {NORMALISATIONS}, got {normalisation!r}")


def _csv(header, rows) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue()


def run_categorize(ctx: RunContext) -> dict:
    started = time.time()
    cfg = ctx.cfg.categorize
    if not ctx.is_done("protograsps"):
        run_protograsps(ctx)
    models = load_models(ctx.stage_dir("protograsps"))
    d = ctx.cfg.data
    dm = GraspDataModule(ctx.dataset, fold=d.fold, n_train_folds=d.n_train_folds, n_folds=d.n_folds,
                         split_seed=d.split_seed)
    dm.setup()
    objects = [o.object_id for o in dm.objects]
    missing = [o for o in objects if o not in models]
    if missing:
        raise UserError(f"protograsps models missing for objects {missing[:5]}: rerun task=protograsps")
    if len(objects) < 2:
        raise UserError("categorize needs at least two objects")
    # §6.2: the samples matched are each object's training half.
    parts = [o.part("em_train") for o in dm.objects]
    # The search runs in float32: twice the speed, and L differs from float64 by far less
    # than the gaps between categories.
    p, q, mask = pad_samples([a.float() for a, _ in parts], [b.float() for _, b in parts])
    stacked = stack_mixtures([models[o] for o in objects]).to(torch.float32)
    aligner = ObjectAligner(n_starts=cfg.n_starts, steps=cfg.steps, explore_steps=cfg.explore_steps, keep=cfg.keep,
                            lr=cfg.lr, max_samples=cfg.max_samples)
    t0 = time.time()
    torch.manual_seed(ctx.cfg.seed)
    L, alignment = pairwise_log_likelihood(stacked, p, q, mask, aligner=aligner)
    align_seconds = time.time() - t0
    L = L.double()
    reference = reference_log_density(p.double(), mask)
    m = adjacency(L, reference, cfg.normalisation, cfg.threshold)
    hcs = modified_hcs(m, 0.0)
    labels = hcs.labels
    out = ctx.run_dir / STAGE
    metrics = {"objects": len(objects), "categories_found": int(labels.max() + 1), "align_seconds": align_seconds,
               "normalisation": cfg.normalisation, "threshold": cfg.threshold}
    truth = None
    if dm.dataset.category is not None:
        truth = np.array([o.category for o in dm.objects])
        metrics["rand_index"] = rand_index(truth, labels)
        metrics["adjusted_rand_index"] = adjusted_rand_index(truth, labels)
        metrics["categories_true"] = int(len(set(truth)))

    # Unified category models (§5.4): every found category, aligned to its first object.
    t1 = time.time()
    g = torch.Generator().manual_seed(ctx.cfg.seed)
    unified_rows, unified_states, type_agreement = [], {}, {}
    for c in range(int(labels.max()) + 1):
        members = [int(i) for i in np.flatnonzero(labels == c)]
        u = unified_category_model([models[o] for o in objects], [a for a, _ in parts],
                                   [b for _, b in parts], members, zeta=cfg.unified_zeta, aligner=aligner,
                                   generator=g, max_components=ctx.cfg.protograsps.max_components,
                                   restarts=ctx.cfg.protograsps.restarts, steps=ctx.cfg.protograsps.steps)
        unified_states[str(c)] = {k: v for k, v in u.model.state_dict().items()}
        offsets = np.cumsum([0] + [len(parts[i][0]) for i in members])
        gt = u.grasp_type.numpy()
        labels_true = []
        for k, i in enumerate(members):
            o = dm.objects[i]
            ids = dm.dataset.sample_id[o.rows[o.em_train]]
            for sid, t in zip(ids, gt[offsets[k]:offsets[k + 1]]):
                unified_rows.append((sid, c, int(t)))
            if o.labels is not None:
                labels_true += [f"{o.category}/{lab}" for lab in o.labels[o.em_train]]
        if labels_true:
            type_agreement[str(c)] = grasp_type_agreement(u.grasp_type, np.array(labels_true))
        log.info("category %d: %d objects, %d grasp types", c, len(members), int(u.model.active().sum()))
        if ctx.cfg.protograsps.figures:  # Fig. 6.1 b: the unified model on all members' aligned samples
            from graspnet_affordance.plots import pose_mixture_figure

            title = f"category {c} ({', '.join(objects[i] for i in members[:3])}{', ...' if len(members) > 3 else ''})"
            ctx.writer.add_figure(f"categorize_unified/{c}", pose_mixture_figure(u.model, u.p, u.q, title), 0)
    metrics["unified_seconds"] = time.time() - t1
    if type_agreement:
        metrics["grasp_type_ari_per_category"] = type_agreement
        metrics["grasp_type_ari_mean"] = float(np.mean(list(type_agreement.values())))

    n = len(objects)
    atomic_write_text(out / "similarity.csv", _csv(["model_object", *objects],
                                                   [[objects[i], *map(float, L[i].tolist())] for i in range(n)]))
    atomic_write_text(out / "categories.csv", _csv(["object_id", "category"],
                                                   [(o, int(c)) for o, c in zip(objects, labels)]))
    atomic_write_text(out / "grasp_types.csv", _csv(["sample_id", "category", "grasp_type"], unified_rows))
    T, R, S = alignment.matrices()
    atomic_torch_save(out / "alignments.pt", {"objects": objects, "T": T, "R": R, "S": S, "L": L,
                                              "rotation": alignment.rotation, "translation": alignment.translation,
                                              "scale_axes": alignment.scale_axes, "scales": alignment.scales})
    atomic_torch_save(out / "unified_models.pt", unified_states)
    atomic_write_json(out / "unified_models.json",
                      {c: component_records(PoseMixture.from_state_dict(s)) for c, s in unified_states.items()})
    metrics["seconds"] = time.time() - started
    atomic_write_json(out / "metrics.json", metrics)
    _log(ctx, L, m, labels, objects, truth, hcs)
    print(f"categorize: {metrics['categories_found']} categories from {n} objects"
          + (f", Rand {metrics['rand_index']:.3f}, ARI {metrics['adjusted_rand_index']:.3f}" if truth is not None
             else "") + f" (alignment {align_seconds:.0f} s)")
    ctx.mark_done(STAGE, metrics, started)
    return metrics


def _log(ctx, L, m, labels, objects, truth, hcs) -> None:
    from graspnet_affordance.plots import adjacency_figure, hcs_graph_figure

    w = ctx.writer
    w.add_figure("categorize/adjacency", adjacency_figure(m.numpy(), objects, truth if truth is not None else labels),
                 0)
    # Fig. 6.11 to 6.14: the graph before, during (a few of the cuts) and after HCS.
    steps = hcs.history
    picks = sorted(set(np.linspace(0, len(steps) - 1, min(len(steps), 6)).round().astype(int).tolist()))
    for k in picks:
        w.add_figure("categorize/hcs_graph", hcs_graph_figure(m.numpy(), steps[k], labels, objects), k)
