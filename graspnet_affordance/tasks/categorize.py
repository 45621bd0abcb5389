"""CategorizeTask (seed §5.2 to §5.4): objects categorised by how they are grasped.

1. L_ij for every ordered pair of objects (Eq. 5.1): object j's EM-training
   samples aligned to object i's proto-grasp model, all pairs and starts batched.
2. s_ij = min(L_ij, L_ji) (Eq. 5.2) on L or, with ``categorize.similarity=type``, on the per-type L~
   (``categorize.per_type``: every grasp type of an object explained, from the same alignments), the edge
   rule's weighted adjacency (``categorize.edges``), the modified HCS clustering (Algorithms 6 and 7) and,
   with ``categorize.attach_singletons``, every object left alone joined to the category it relates to one
   way.
3. Per found category one unified model (ζ = 13) and a grasp type for every sample
   (each object's samples mapped through its alignment to the category's first object).

Artefacts in ``<run>/categorize/``: ``similarity.csv`` (raw L, model i = row),
``categories.csv``, ``alignments.pt`` (+ ``alignments.json``; with the per-type statistics
``type_log_likelihood`` (n, n, K), ``type_reference`` and ``type_share`` (n, K)), ``grasp_types.csv``,
``unified_models.pt``, ``metrics.json``.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from graspnet_affordance.categorize import (
    SCREEN_SEARCH,
    Alignment,
    AlignSearch,
    EdgeRule,
    ObjectAligner,
    TypeScores,
    adjusted_rand_index,
    cluster_objects,
    edge_levels,
    edge_weights,
    grasp_type_agreement,
    pad_samples,
    pair_log_likelihood,
    pairwise_log_likelihood,
    rand_index,
    reference_log_density,
    repair_candidates,
    sample_centroids,
    stack_mixtures,
    threshold_used,
    type_scores,
    unified_category_models,
)
from graspnet_affordance.data.datamodule import GraspDataModule
from graspnet_affordance.errors import UserError
from graspnet_affordance.io import atomic_torch_save, atomic_write_json, atomic_write_text
from graspnet_affordance.mixtures import PoseMixture
from graspnet_affordance.tasks.base import RunContext, log, progress
from graspnet_affordance.tasks.protograsps import component_records, load_models

STAGE = "categorize"


def _csv(header, rows) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue()


def edge_rule(cfg) -> EdgeRule:
    """The configured edge rule (``categorize.edge_rule``, ``threshold``, ``similarity``); a bad name or threshold
    is a one-line error."""
    try:
        return EdgeRule(cfg.edge_rule, None if cfg.threshold is None else float(cfg.threshold), cfg.similarity)
    except ValueError as e:
        raise UserError(f"categorize.edge_rule / categorize.threshold / categorize.similarity: {e}") from None


def _object_level(rule: EdgeRule) -> EdgeRule:
    """The rule on Eq. 5.2's L: its edges include the per-type rule's (L~ <= L), and its levels are the ones the
    screen can decide from the self-fits."""
    return dataclasses.replace(rule, similarity="object")


def _inputs(ctx: RunContext):
    """The datamodule, object ids, proto-grasp models and each object's EM-training samples."""
    models = load_models(ctx.stage_dir("protograsps"))
    d = ctx.cfg.data
    dtype = ctx.dtype(torch.float64)  # the unified models' EM computes in the proto-grasps' dtype
    dm = GraspDataModule(ctx.dataset, fold=d.fold, n_train_folds=d.n_train_folds, n_folds=d.n_folds,
                         split_seed=d.split_seed, dtype=dtype)
    dm.setup()
    objects = [o.object_id for o in dm.objects]
    missing = [o for o in objects if o not in models]
    if missing:
        raise UserError(f"protograsps models missing for objects {missing[:5]}: rerun task=protograsps")
    if len(objects) < 2:
        raise UserError("categorize needs at least two objects")
    # §6.2: the samples matched are each object's training half.
    parts = [o.part("em_train") for o in dm.objects]
    return dm, objects, [models[o].cast(dtype) for o in objects], parts


def full_search(cfg) -> AlignSearch:
    """The full alignment search of ``categorize.*`` (its keys n_starts ... scale_bounds)."""
    try:
        return AlignSearch(n_starts=cfg.n_starts, explore_steps=cfg.explore_steps, keep=cfg.keep, steps=cfg.steps,
                           lr=cfg.lr, max_samples=cfg.max_samples, scale_bounds=tuple(cfg.scale_bounds))
    except ValueError as e:
        raise UserError(f"categorize: {e}") from None


def screen_search(cfg) -> AlignSearch:
    """The cheap search of ``categorize.screen`` (its search keys; the step size and scale bounds of the full
    search; no polish, as ``SCREEN_SEARCH``)."""
    sc = cfg.screen
    try:
        return AlignSearch(n_starts=sc.n_starts, explore_steps=sc.explore_steps, keep=sc.keep, steps=sc.steps,
                           lr=cfg.lr, max_samples=sc.max_samples, scale_bounds=tuple(cfg.scale_bounds),
                           polish_steps=SCREEN_SEARCH.polish_steps)
    except ValueError as e:
        raise UserError(f"categorize.screen: {e}") from None


def _aligner(cfg) -> ObjectAligner:
    return ObjectAligner.from_search(full_search(cfg))


def prune_enabled(cfg, n_objects: int | None) -> bool:
    """Whether the pair screen runs: ``categorize.prune`` true, false, or auto (from ``prune_from`` objects up,
    and never with edge_rule=ratio_auto, whose threshold depends on every pair). ``n_objects`` None: only
    check the settings (auto is then off)."""
    mode = str(cfg.prune).lower()
    if mode not in ("true", "false", "auto"):
        raise UserError(f"categorize.prune must be true, false or auto, got {cfg.prune!r}")
    if mode == "true" and cfg.edge_rule == "ratio_auto":
        raise UserError("categorize.prune: edge_rule=ratio_auto picks its threshold from every pair, so no pair "
                        "can be skipped; choose a rule with a fixed threshold or prune=false")
    if mode == "auto":
        return n_objects is not None and cfg.edge_rule != "ratio_auto" and n_objects >= int(cfg.prune_from)
    return mode == "true"


def _screen(cfg, n_objects: int | None = None) -> ObjectAligner | None:
    """The cheap search of ``categorize.prune`` (None: pruning off)."""
    if not prune_enabled(cfg, n_objects):
        return None
    return ObjectAligner.from_search(screen_search(cfg))


def blocks_of(n: int, block_size: int) -> list[range]:
    """The data objects of each block of the pair matrix: ``block_size`` columns per block (0: one block)."""
    b = block_size if block_size > 0 else n
    return [range(s, min(s + b, n)) for s in range(0, n, b)]


def _blocks_dir(ctx: RunContext) -> Path:
    d = ctx.cfg.categorize.blocks_dir
    return Path(d) if d else ctx.run_dir / STAGE / "blocks"


def _block_inputs(ctx: RunContext, objects: list[str]) -> dict:
    """What a block's numbers depend on: a block file written under other inputs is recomputed."""
    c = ctx.cfg.categorize
    keys = ("n_starts", "explore_steps", "keep", "steps", "lr", "max_samples", "scale_bounds", "block_size")
    inputs = {"objects": list(objects), "dataset_digest": ctx.dataset().digest, "seed": int(ctx.cfg.seed),
              "data": {k: ctx.cfg.data[k] for k in ("fold", "n_folds", "n_train_folds", "split_seed")},
              "categorize": {k: (list(c[k]) if k == "scale_bounds" else c[k]) for k in keys}}
    if prune_enabled(c, len(objects)):  # which pairs survive the screen depends on the rule and the screen
        screen = {k: c.screen[k] for k in c.screen if k != "repair_common"}  # the repair is not in blocks
        inputs["prune"] = {"edge_rule": str(_object_level(edge_rule(c))), **screen}
    return inputs


_ALIGNMENT_FIELDS = tuple(f.name for f in dataclasses.fields(Alignment))


def _alignment_state(a: Alignment) -> dict[str, Tensor]:
    return {f: getattr(a, f) for f in _ALIGNMENT_FIELDS}


@dataclass
class SearchInputs:
    """What every pair search of a run reads, on the search's device and in its dtype.

    Attributes:
        models: PoseMixture with batch shape (n,), object i's proto-grasps at i.
        p, q, mask: (n, N, 3), (n, N, 4), (n, N) each object's EM-training samples, padded.
        centroids: (n, 3) each object's sample centroid (the translation starts).
        keys: (n, N) each object's search-subset keys, drawn once per run (``ObjectAligner``).
    """

    models: PoseMixture
    p: Tensor
    q: Tensor
    mask: Tensor
    centroids: Tensor
    keys: Tensor

    def align(self, rows: Tensor, cols: Tensor, search: ObjectAligner) -> tuple[Tensor, Alignment]:
        """``pair_log_likelihood`` of the pairs (rows[p], cols[p]) with this search: L (P,), Alignment (P,)."""
        return pair_log_likelihood(self.models, self.p, self.q, rows, cols, self.mask, aligner=search,
                                   model_centroids=self.centroids, sample_keys=self.keys)


@dataclass
class PairBlock:
    """One finished block of the pair matrix, as computed or read back from its file.

    Exhaustive blocks hold every model against the data objects ``columns`` (L (n, |columns|)); the diagonal
    (``block`` -1) and the screened blocks hold the pairs (rows[p], cols[p]) (L (P,)), screened blocks also
    ``screen_L`` (P,) and ``pruned`` (P,) bool, the directions left with their screened L.
    """

    block: int
    inputs: dict
    L: Tensor
    alignment: Alignment
    columns: list[int] | None = None
    rows: Tensor | None = None
    cols: Tensor | None = None
    screen_L: Tensor | None = None
    pruned: Tensor | None = None

    def state(self) -> dict:
        """The block file's content (plain tensors and lists: ``torch.load(weights_only=True)`` reads it)."""
        out = {"block": self.block}
        if self.columns is not None:
            out["columns"] = self.columns
        if self.rows is not None:
            out.update(rows=self.rows, cols=self.cols)
        out.update(inputs=self.inputs, L=self.L)
        if self.screen_L is not None:
            out.update(screen_L=self.screen_L, pruned=self.pruned)
        out["alignment"] = _alignment_state(self.alignment)
        return _cpu(out)

    @classmethod
    def from_state(cls, saved: dict) -> PairBlock:
        return cls(block=saved["block"], inputs=saved["inputs"], L=saved["L"],
                   alignment=Alignment(**{f: saved["alignment"][f] for f in _ALIGNMENT_FIELDS}),
                   columns=saved.get("columns"), rows=saved.get("rows"), cols=saved.get("cols"),
                   screen_L=saved.get("screen_L"), pruned=saved.get("pruned"))


@dataclass
class PairMatrix:
    """Every ordered pair of a run (``_pairwise``).

    Attributes:
        L: (n, n) float64, mean log-density per sample, model i (row), data j (column).
        reference: (n,) float64, each object's reference mean log-density.
        alignment: Alignment with batch shape (n, n), entry (i, j) mapping object j into i.
        seconds: the searches' wall time.
        pruned: with ``categorize.prune``, (n, n) bool, the directions left with their screened L; None without.
        repaired: with the screen, the directions aligned in full after the screen missed both of a pair's.
    """

    L: Tensor
    reference: Tensor
    alignment: Alignment
    seconds: float
    pruned: Tensor | None = None
    repaired: int = 0


def _load_block(path: Path, inputs: dict, k: int) -> PairBlock | None:
    """Block ``k`` from its file, or None when there is none, it is unreadable or was computed under other
    inputs (then it is recomputed)."""
    from graspnet_affordance.artefacts import ArtefactError, load_torch

    if not path.is_file():
        return None
    try:
        saved = load_torch(path, STAGE)
    except ArtefactError as err:  # a damaged block is recomputed, never trusted
        log.warning("categorize: block %d unreadable (%s); recomputing it", k, err)
        return None
    if not isinstance(saved, dict) or saved.get("inputs") != inputs or saved.get("block") != k:
        log.warning("categorize: %s was computed with other inputs; recomputing it", path)
        return None
    return PairBlock.from_state(saved)


def _search_inputs(ctx: RunContext, models, parts) -> tuple[SearchInputs, Tensor]:
    """The pair searches' inputs on the run's device (float32 unless trainer.precision says otherwise) and each
    object's reference log-density (float64)."""
    # The search runs in float32 unless trainer.precision says otherwise: twice the speed of float64, and L
    # differs from it by far less than the gaps between categories.
    dtype, device = ctx.dtype(torch.float32), ctx.device
    p, q, mask = pad_samples([a.to(dtype) for a, _ in parts], [b.to(dtype) for _, b in parts])
    reference = reference_log_density(p.double(), mask)
    # Each object's search subset is drawn once (on the CPU, so on every device the same), so a pair's L does
    # not depend on its block, shard or device.
    keys = torch.rand(mask.shape, generator=torch.Generator().manual_seed(int(ctx.cfg.seed)), dtype=dtype)
    stacked = stack_mixtures(models).to(dtype).to(device)
    p, q, mask, keys = p.to(device), q.to(device), mask.to(device), keys.to(device)
    return SearchInputs(stacked, p, q, mask, sample_centroids(p, mask), keys), reference


def _pairwise(ctx: RunContext, models, parts, objects, only: set[int] | None = None) -> PairMatrix | None:
    """L for every ordered pair, each object's reference log-density and the alignments (a ``PairMatrix``;
    with ``categorize.prune`` its ``pruned`` and ``repaired``).

    The pair matrix is computed in blocks of data objects (``categorize.block_size`` columns each), every
    block seeded by its index and written atomically to ``categorize.blocks_dir`` as it finishes: an
    interrupted run resumes from the finished blocks, and the jobs of a sharded run (``categorize.shards``,
    ``categorize.shard``) compute disjoint blocks that the final run assembles. ``only``: compute just these
    blocks and return None (a shard's job)."""
    cfg = ctx.cfg.categorize
    inp, reference = _search_inputs(ctx, models, parts)
    blocks = blocks_of(len(objects), int(cfg.block_size))
    inputs = _block_inputs(ctx, objects)
    folder = _blocks_dir(ctx)
    todo = [k for k in range(len(blocks)) if only is None or k in only]
    if prune_enabled(cfg, len(objects)):
        return _pairwise_pruned(ctx, inp, reference, blocks, todo, inputs, folder, only is not None)
    t0 = time.time()

    def block(k: int) -> PairBlock:
        path = folder / f"block_{k:04d}.pt"
        saved = _load_block(path, inputs, k)
        if saved is None:
            cols = list(blocks[k])
            torch.manual_seed(int(ctx.cfg.seed) * 1_000_003 + k)
            search = _aligner(cfg)
            L, a = pairwise_log_likelihood(inp.models, inp.p[cols], inp.q[cols], inp.mask[cols], aligner=search,
                                           model_centroids=inp.centroids, sample_keys=inp.keys[cols])
            saved = PairBlock(block=k, inputs=inputs, L=L, alignment=a, columns=cols)
            state = saved.state()
            saved = PairBlock.from_state(state)
            _log_curve(ctx, f"block_{k:04d}", search.history)
            atomic_torch_save(path, state)
            log.info("categorize: pair block %d of %d (%d pairs) in %s", k + 1, len(blocks), L.numel(), path)
        return saved

    found = _run_blocks(ctx, todo, block)
    if only is not None:
        return None
    L = torch.cat([found[k].L for k in range(len(blocks))], 1)
    alignment = Alignment(*(torch.cat([getattr(found[k].alignment, f) for k in range(len(blocks))], 1)
                            for f in _ALIGNMENT_FIELDS))
    return PairMatrix(L.double(), reference, alignment, time.time() - t0)


def _run_blocks(ctx: RunContext, todo: list[int], compute: Callable[[int], PairBlock]) -> dict[int, PairBlock]:
    """``compute`` over the block indices ``todo``, in order, with one progress bar. A plain loop: the search's
    tensors are on the run's device from the start (:class:`SearchInputs`), so a Trainer would have nothing to
    move, and each block is written as it finishes (the unit of resume and of shards)."""
    bar = progress(None, "categorize: pair blocks", bool(ctx.cfg.progress), total=len(todo))
    out = {}
    for k in todo:
        out[k] = compute(k)
        bar.update(1)
    bar.close()
    return out


def _cpu(record):
    """A block's record with its tensors on the CPU (what is saved and assembled)."""
    if torch.is_tensor(record):
        return record.cpu()
    if isinstance(record, dict):
        return {k: _cpu(v) for k, v in record.items()}
    return record


def _log_curve(ctx: RunContext, name: str, curve) -> None:
    """One alignment search's curve (mean over its pairs of the best start's L per step) to TensorBoard."""
    for step, value in enumerate(curve.tolist()):
        ctx.writer.add_scalar(f"categorize_alignment/{name}", value, step)


def _pairwise_pruned(ctx, inp: SearchInputs, reference, blocks, todo, inputs, folder, shard_only: bool):
    """``_pairwise`` with the screen (``categorize.prune``).

    First the self-fits L_ii (``diagonal.pt``), which fix every pair's edge level (``edge_levels``).
    Block k then holds the unordered pairs {i, j} with j in its columns and i < j, both directions: each
    direction is screened by the cheap search, and a direction is aligned in full when its screened L
    reaches the level less ``margin`` x the self-fits' advantage (``edge_levels``), or when the other
    direction, aligned in full, beats its level. So a pair can lose an edge only where the screen misses
    BOTH directions; every other decision is the exhaustive computation's. A direction not aligned in full
    keeps its screened L and alignment (``pruned``). Blocks need only the diagonal, so the shards of a
    sharded run stay independent (each computes the diagonal or reads it)."""
    cfg = ctx.cfg.categorize
    t0 = time.time()
    diag = _self_fits(ctx, inp, inputs, folder)
    level, scale = edge_levels(diag.L.double(), reference, _object_level(edge_rule(cfg)))
    found = _screened_blocks(ctx, inp, blocks, todo, inputs, folder, level, scale, diag)
    if shard_only:
        return None
    L, pruned, alignment = _assemble(inp.p.shape[0], [diag, *(found[k] for k in range(len(blocks)))])
    repaired = _repair(cfg, inp, L, pruned, alignment, reference)
    return PairMatrix(L.double(), reference, alignment, time.time() - t0, pruned, repaired)


def _self_fits(ctx: RunContext, inp: SearchInputs, inputs: dict, folder: Path) -> PairBlock:
    """The diagonal L_ii by the full search (``diagonal.pt``, block -1), computed or read back."""
    path = folder / "diagonal.pt"
    diag = _load_block(path, inputs, -1)
    if diag is None:
        n = inp.p.shape[0]
        idx = torch.arange(n, device=inp.p.device)
        torch.manual_seed(int(ctx.cfg.seed) * 1_000_003 - 1)
        Ld, a = inp.align(idx, idx, _aligner(ctx.cfg.categorize))
        state = PairBlock(block=-1, inputs=inputs, L=Ld, alignment=a, rows=idx, cols=idx).state()
        diag = PairBlock.from_state(state)
        atomic_torch_save(path, state)
        log.info("categorize: %d self-fits in %s", n, path)
    return diag


def _screened_blocks(ctx: RunContext, inp: SearchInputs, blocks: list[range], todo: list[int], inputs: dict,
                     folder: Path, level: Tensor, scale: Tensor, diag: PairBlock) -> dict[int, PairBlock]:
    """The blocks ``todo`` of the screened pair matrix (``_screened_block``), each computed or read back."""
    cfg = ctx.cfg.categorize
    full, screen, margin = _aligner(cfg), _screen(cfg, inp.p.shape[0]), float(cfg.screen.margin)
    device = inp.p.device

    def block(k: int) -> PairBlock:
        path = folder / f"block_{k:04d}.pt"
        saved = _load_block(path, inputs, k)
        if saved is None:
            torch.manual_seed(int(ctx.cfg.seed) * 1_000_003 + k)
            screened, curves = _screened_block(inp, blocks[k], level.to(device), scale.to(device), screen, full,
                                               margin, diag.alignment)
            for name, curve in curves.items():
                _log_curve(ctx, f"{name}/block_{k:04d}", curve)
            screened.block, screened.inputs = k, inputs
            state = screened.state()
            saved = PairBlock.from_state(state)
            atomic_torch_save(path, state)
            log.info("categorize: pair block %d of %d (%d pairs screened, %d of their directions aligned in full) "
                     "in %s", k + 1, len(blocks), len(saved.L) // 2, int((~saved.pruned).sum()), path)
        return saved

    return _run_blocks(ctx, todo, block)


def _assemble(n: int, parts: list[PairBlock]) -> tuple[Tensor, Tensor, Alignment]:
    """The (n, n) matrices from the diagonal and the screened blocks: L (float32), pruned (bool, the directions
    left screened) and the alignments (CPU)."""
    L = torch.empty(n, n, dtype=torch.float32)
    pruned = torch.zeros(n, n, dtype=torch.bool)
    template = parts[0].alignment
    alignment = Alignment(*(v.new_empty((n, n) + v.shape[1:]) for v in (getattr(template, f)
                                                                        for f in _ALIGNMENT_FIELDS)))
    for part in parts:
        r, c = part.rows, part.cols
        L[r, c] = part.L
        if part.pruned is not None:
            pruned[r, c] = part.pruned
        for f in _ALIGNMENT_FIELDS:
            getattr(alignment, f)[r, c] = getattr(part.alignment, f)
    return L, pruned, alignment


def _repair(cfg, inp: SearchInputs, L: Tensor, pruned: Tensor, alignment: Alignment, reference: Tensor) -> int:
    """A pair the screen missed in both directions inside a dense group (``categorize.screen.repair_common``
    common neighbours among the edges found, ``repair_candidates``) is aligned in full, until no such pair
    is left; ``L``, ``pruned`` and ``alignment`` are updated in place. Returns the directions repaired. The
    edges found are the object-level rule's (with similarity ``type`` a superset of the rule's own)."""
    repaired, min_common = 0, int(cfg.screen.repair_common)
    full, device, rule = _aligner(cfg), inp.p.device, _object_level(edge_rule(cfg))
    while min_common > 0:
        todo = repair_candidates(edge_weights(L.double(), reference, rule) > 0, pruned, min_common)
        if not bool(todo.any()):
            break
        r, c = todo.nonzero(as_tuple=True)
        Lf, af = inp.align(r.to(device), c.to(device), full)
        L[r, c], pruned[r, c] = Lf.cpu(), False
        for f in _ALIGNMENT_FIELDS:
            getattr(alignment, f)[r, c] = getattr(af, f).cpu()
        repaired += len(r)
        log.info("categorize: %d pair directions the screen missed, with >= %d common neighbours, aligned in full",
                 len(r), min_common)
    return repaired


def _screened_block(inp: SearchInputs, columns: range, level: Tensor, scale: Tensor, screen: ObjectAligner,
                    full: ObjectAligner, margin: float, template: Alignment) -> tuple[PairBlock, dict[str, Tensor]]:
    """One block of ``_pairwise_pruned``: the pairs {i, j}, i < j, j in ``columns``, both directions
    (``template``: an alignment whose fields give an empty block its shapes). Returns the block (its ``block``
    and ``inputs`` left for the caller) and the searches' curves."""
    n, device = inp.p.shape[0], inp.p.device
    ii, jj = torch.tril_indices(n, n, -1, device=device)  # i > j: pair {j, i}; keep those whose larger index is here
    sel = (ii >= columns.start) & (ii < columns.stop)
    hi, lo = ii[sel], jj[sel]
    rows, cols = torch.cat([lo, hi]), torch.cat([hi, lo])  # both directions of every pair
    if len(rows) == 0:  # a block of the first object alone holds no pair
        empty = Alignment(*(getattr(template, f)[:0] for f in _ALIGNMENT_FIELDS))
        return PairBlock(block=-2, inputs={}, L=inp.p.new_zeros(0), alignment=empty, rows=rows, cols=cols,
                         screen_L=inp.p.new_zeros(0), pruned=torch.zeros(0, dtype=torch.bool)), {}
    L, a = inp.align(rows, cols, screen)
    screened, fields = L.clone(), {f: getattr(a, f).clone() for f in _ALIGNMENT_FIELDS}
    lev = level[rows, cols]
    reach = L.double() > lev - margin * scale[rows, cols]
    half = len(hi)
    other = torch.cat([torch.arange(half, 2 * half), torch.arange(half)]).to(device)  # the reverse direction
    done = torch.zeros_like(reach)

    def align_in_full(which: Tensor) -> None:
        if bool(which.any()):
            Lf, af = inp.align(rows[which], cols[which], full)
            L[which] = Lf
            for f in _ALIGNMENT_FIELDS:
                fields[f][which] = getattr(af, f)
            done[which] = True

    # The directions the screen lets through first; the other direction of such a pair only when the first,
    # aligned in full, beats its level: otherwise the pair is no edge whatever the other direction is.
    curves = {"screen": screen.history}
    if bool(reach.any()):
        align_in_full(reach)
        curves["full"] = full.history
    align_in_full(~reach & reach[other] & (L.double() > lev)[other])
    return PairBlock(block=-2, inputs={}, L=L, alignment=Alignment(**fields), rows=rows, cols=cols,
                     screen_L=screened, pruned=~done), curves


def _unified(ctx: RunContext, dm, models, parts, labels):
    """§5.4 per found category; (state dicts, grasp_types.csv rows, per-category type ARI)."""
    pg = ctx.cfg.protograsps
    unified = unified_category_models(
        models, [a for a, _ in parts], [b for _, b in parts], labels, zeta=ctx.cfg.categorize.unified_zeta,
        aligner=_aligner(ctx.cfg.categorize), generator=torch.Generator().manual_seed(ctx.cfg.seed),
        max_components=pg.max_components, restarts=pg.restarts, steps=pg.steps)
    states, rows, agreement = {}, [], {}
    for c, u in enumerate(unified):
        members = np.flatnonzero(labels == c)
        states[str(c)] = dict(u.model.state_dict())
        for k, i in enumerate(members):  # every sample of the member, through its alignment (§5.4)
            o = dm.objects[i]
            rows += [(sid, c, t) for sid, t in zip(dm.dataset.sample_id[o.rows], u.assign(k, o.p, o.q).tolist())]
        if all(dm.objects[i].labels is not None for i in members):
            truth = [f"{dm.objects[i].category}/{lab}" for i in members
                     for lab in dm.objects[i].labels[dm.objects[i].em_train]]
            agreement[str(c)] = grasp_type_agreement(u.grasp_type, np.array(truth))
        log.info("category %d: %d objects, %d grasp types", c, len(members), int(u.model.active().sum()))
    if ctx.cfg.protograsps.figures:  # Fig. 6.1 b: the unified model on all members' aligned samples
        from graspnet_affordance.plots import pose_mixture_figure

        names = [o.object_id for o in dm.objects]
        for c, u in enumerate(unified):
            members = [names[i] for i in np.flatnonzero(labels == c)]
            title = f"category {c} ({', '.join(members[:3])}{', ...' if len(members) > 3 else ''})"
            ctx.writer.add_figure(f"categorize_unified/{c}", pose_mixture_figure(u.model, u.p, u.q, title), 0)
    return states, rows, agreement


def _type_scores(ctx: RunContext, models, parts, alignment: Alignment) -> TypeScores:
    """The pairs' per-type statistics (``categorize.per_type``) from the alignments that gave L (no search), in
    the proto-grasps' dtype on the run's device; CPU tensors. With the screen, a direction left screened has
    its screened alignment's (its L~ stays below its level, as its L)."""
    device = ctx.device
    p, q, mask = pad_samples([a for a, _ in parts], [b for _, b in parts])
    moved = Alignment(*(getattr(alignment, f).to(device) for f in _ALIGNMENT_FIELDS))
    types = type_scores(stack_mixtures(models).to(device), p.to(device), q.to(device), moved, mask.to(device))
    return TypeScores(*(v.cpu() for v in (types.log_likelihood, types.reference, types.share)))


def _write(out, objects, L, reference, labels, alignment, unified_states, unified_rows, types: TypeScores,
           pruned=None) -> None:
    n = len(objects)
    atomic_write_text(out / "similarity.csv", _csv(["model_object", *objects],
                                                   [[objects[i], *map(float, L[i].tolist())] for i in range(n)]))
    atomic_write_text(out / "categories.csv", _csv(["object_id", "category"],
                                                   [(o, int(c)) for o, c in zip(objects, labels)]))
    atomic_write_text(out / "grasp_types.csv", _csv(["sample_id", "category", "grasp_type"], unified_rows))
    T, R, S = alignment.matrices()
    atomic_torch_save(out / "alignments.pt", {"objects": objects, "T": T, "R": R, "S": S, "L": L,
                                              "reference": reference, "rotation": alignment.rotation,
                                              "translation": alignment.translation,
                                              "scale_axes": alignment.scale_axes, "scales": alignment.scales,
                                              "pruned": torch.zeros_like(L, dtype=torch.bool)
                                              if pruned is None else pruned,
                                              "type_log_likelihood": types.log_likelihood,
                                              "type_reference": types.reference, "type_share": types.share})
    atomic_torch_save(out / "unified_models.pt", unified_states)
    atomic_write_json(out / "unified_models.json",
                      {c: component_records(PoseMixture.from_state_dict(s)) for c, s in unified_states.items()})


def check_settings(cfg) -> EdgeRule:
    """``categorize.*`` checked as the stage builds it (edge rule, both searches, the screen, shards): a bad
    setting is a :class:`~graspnet_affordance.errors.UserError` naming the key. Returns the edge rule."""
    rule = edge_rule(cfg)
    _aligner(cfg), _screen(cfg, 2**31)
    shards, shard = int(cfg.shards), cfg.shard
    if shards < 1 or (shard is not None and not 0 <= int(shard) < shards):
        raise UserError(f"categorize.shard must lie in [0, categorize.shards) and shards >= 1: got shard={shard}, "
                        f"shards={shards}")
    if int(cfg.block_size) < 0:
        raise UserError(f"categorize.block_size must be >= 0 (0: one block), got {cfg.block_size}")
    return rule


def run_categorize(ctx: RunContext) -> dict:
    started = time.time()
    rule = check_settings(ctx.cfg.categorize)  # bad settings fail before any work
    shards, shard = int(ctx.cfg.categorize.shards), ctx.cfg.categorize.shard
    dm, objects, models, parts = _inputs(ctx)
    if shard is not None:  # one job of a sharded run: its blocks only, no clustering
        n = len(blocks_of(len(objects), int(ctx.cfg.categorize.block_size)))
        mine = {k for k in range(n) if k % shards == int(shard)}
        _pairwise(ctx, models, parts, objects, only=mine)
        log.info("categorize: shard %d of %d wrote blocks %s to %s; assemble with task=categorize (no shard)",
                 int(shard), shards, sorted(mine), _blocks_dir(ctx))
        return {"shard": int(shard), "shards": shards, "blocks": sorted(mine), "blocks_dir": str(_blocks_dir(ctx))}
    pairs = _pairwise(ctx, models, parts, objects)
    L, reference, alignment, align_seconds, pruned = (pairs.L, pairs.reference, pairs.alignment, pairs.seconds,
                                                      pairs.pruned)
    t1 = time.time()
    types = _type_scores(ctx, models, parts, alignment)
    found = cluster_objects(L, reference, rule, types, attach=bool(ctx.cfg.categorize.attach_singletons))
    m, hcs, labels = found.weights, found.hcs, found.labels
    n = len(objects)
    metrics = {"objects": n, "categories_found": int(labels.max() + 1), "align_seconds": align_seconds,
               "type_seconds": time.time() - t1, "edge_rule": rule.name,
               "threshold": threshold_used(L, reference, rule, types), "similarity": rule.similarity,
               "attach_singletons": bool(ctx.cfg.categorize.attach_singletons),
               "singletons_attached": [objects[i] for i in np.flatnonzero(found.attached)],
               "pairs_aligned": n * n if pruned is None else n * n - int(pruned.sum()),
               "pairs_pruned": 0 if pruned is None else int(pruned.sum()),
               "pairs_repaired": pairs.repaired, "pruning": pruned is not None}
    truth = None
    if dm.dataset.category is not None:
        truth = np.array([o.category for o in dm.objects])
        metrics.update(rand_index=rand_index(truth, labels), adjusted_rand_index=adjusted_rand_index(truth, labels),
                       categories_true=int(len(set(truth))))
    t1 = time.time()
    unified_states, unified_rows, type_agreement = _unified(ctx, dm, models, parts, labels)
    metrics["unified_seconds"] = time.time() - t1
    if type_agreement:
        metrics["grasp_type_ari_per_category"] = type_agreement
        metrics["grasp_type_ari_mean"] = float(np.mean(list(type_agreement.values())))
    out = ctx.run_dir / STAGE
    _write(out, objects, L, reference, labels, alignment, unified_states, unified_rows, types, pruned)
    metrics["seconds"] = time.time() - started
    atomic_write_json(out / "metrics.json", metrics)
    _log(ctx, L, m, labels, objects, truth, hcs)
    for key in ("categories_found", "rand_index", "adjusted_rand_index", "grasp_type_ari_mean"):
        if key in metrics:
            ctx.writer.add_scalar(f"categorize/{key}", metrics[key], 0)
    log.info("categorize: %d categories from %d objects%s (alignment %.0f s)", metrics["categories_found"],
             len(objects), f", Rand {metrics['rand_index']:.3f}, ARI {metrics['adjusted_rand_index']:.3f}"
             if truth is not None else "", align_seconds)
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
