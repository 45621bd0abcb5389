"""Matching a bank of shape models to one stereo pair: batched versus one model at a time.

    python benchmarks/bank_matching.py RUN_DIR [--models 200] [--threads 2] [--all-models] [--device cuda]

RUN_DIR: a run with a finished ``visual_learning`` stage and its data set (``RUN_DIR/dataset``, or
``--data DIR``). The kept models (both filters passed; ``--all-models``: every learned model) of the
category with most of them are repeated to ``--models`` models, each with its own threshold t*; one imaged
view of that category (``--view``) is the stereo pair. Every variant is ``GraspProposer.match_contours``
on the pair's PAS (extracted once, timed apart), so they differ only in the matching:

* ``full``: no seed pruning, every model matched in both images;
* ``pruned``: the bank's seed pruning (``prune_after``, ``keep_seeds``), every model in both images;
* ``propose``: seed pruning, and the right image only for models above their t* (what ``propose`` does);
* ``loop``: ``propose``'s matching called once per model (extrapolated from ``--loop-models``).

Median of ``--repeats`` runs after a warm-up, all variants in one process. ``--device``: where the
variants match (``GraspProposer(device=)``); on another device than the CPU, ``propose_cpu`` is
``propose`` on the CPU in the same process, for the ratio.

``--sweep N``: ``propose`` alone on N views spread evenly over the category's imaged views (median of
``--repeats`` per view), a line per view (edgels, models above t*, seconds) and the distribution: how the
time depends on the view.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
import torch
from _timing import median_seconds

from graspnet_affordance.data.format import read_dataset
from graspnet_affordance.detection import ShapeModelBank
from graspnet_affordance.detection.images import view_contours
from graspnet_affordance.proposer import GraspProposer


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--models", type=int, default=200)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--loop-models", type=int, default=20, help="models timed in the loop (scaled to --models)")
    ap.add_argument("--all-models", action="store_true", help="every learned model, not only the kept ones")
    ap.add_argument("--view", type=int, default=0, help="which imaged view of the category (0: the first)")
    ap.add_argument("--sweep", type=int, default=0, help="time propose on this many views instead")
    ap.add_argument("--device", default="cpu", help="where the models are matched (cpu, cuda)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    bank = ShapeModelBank.load(args.run_dir / "visual_learning" / "bank.pt")
    d = read_dataset(args.data or args.run_dir / "dataset")
    pool = bank if args.all_models else bank.select(kept=True)
    cat = max(pool.categories, key=pool.category.count)
    base = pool.select(category=cat)
    rep = base.select([i % len(base) for i in range(args.models)])
    det = bank.detection
    views = np.flatnonzero((d.images["img_obj_left"] != "") & (d.category == cat))
    if args.sweep:
        sweep(args, d, rep, cat, views)
        return
    r = int(views[args.view])
    shadow = bank.colour_shadow()
    t_pas = median_seconds(lambda: [view_contours(d, f"img_obj_{s}", r, bank.pas, shadow) for s in ("left", "right")],
                           args.repeats)
    left, right = (view_contours(d, f"img_obj_{s}", r, bank.pas, shadow) for s in ("left", "right"))

    def proposer(bank_, device=args.device, **opts):
        return GraspProposer(bank_, d.camera, detection=dataclasses.replace(det, **opts), only_kept=False,
                             device=device)

    full, pruned = proposer(rep, prune_after=0.0), proposer(rep)
    times = {"full": median_seconds(lambda: full.match_contours(left, right, cat), args.repeats),
             "pruned": median_seconds(lambda: pruned.match_contours(left, right, cat), args.repeats),
             "propose": median_seconds(lambda: pruned.match_contours(left, right, cat, "model"), args.repeats)}
    singles = [proposer(rep.select([i])) for i in range(min(args.loop_models, len(rep)))]
    times["loop"] = median_seconds(lambda: [p.match_contours(left, right, cat, "model") for p in singles], 1) \
        * args.models / len(singles)
    if torch.device(args.device).type != "cpu":  # results come back to the CPU, so the timings are synchronised
        on_cpu = proposer(rep, device="cpu")
        times["propose_cpu"] = median_seconds(lambda: on_cpu.match_contours(left, right, cat, "model"), args.repeats)
    s_full = full.match_contours(left, right, cat).score
    s_prop = pruned.match_contours(left, right, cat, "model").score
    t_star = rep.threshold
    print(f"bank: {len(base)} {'' if args.all_models else 'kept '}{cat} models repeated to {args.models}; K up to "
          f"{base.points.shape[1]} points; {det.initial_matches} seeds per model; pruning after "
          f"{det.prune_after:.0%} of the temperatures to {det.keep_seeds} seed(s); {args.threads} threads; "
          f"device {args.device}")
    print(f"view: row {r} ({d.sample_id[r]}); models above t*: {int((s_prop[:, 0] > t_star).sum())} (unpruned: "
          f"{int((s_full[:, 0] > t_star).sum())}), matched in the right image by propose: "
          f"{int(torch.isfinite(s_prop[:, 1]).sum())}")
    print(f"PAS extraction of the pair (background suppression, PNG reads): {t_pas * 1e3:.0f} ms")
    for k, v in times.items():
        print(f"{k:8s} {v:6.2f} s ({v / args.models * 1e3:5.1f} ms per model)  full / {k} = {times['full'] / v:.2f}")


def sweep(args, d, rep, cat, views) -> None:
    pick = views[np.linspace(0, len(views) - 1, args.sweep).round().astype(int)]
    prop = GraspProposer(rep, d.camera, only_kept=False, device=args.device)
    t_star = rep.threshold
    shadow = rep.colour_shadow()
    print(f"bank: kept {cat} models repeated to {args.models}; propose (pruned seeds, right image above t*); "
          f"{args.threads} threads; {len(pick)} views of {len(views)}")
    print("| view | sample | edgels (left) | above t* | seconds |")
    print("|---|---|---|---|---|")
    times = []
    for r in pick.tolist():
        left, right = (view_contours(d, f"img_obj_{s}", r, rep.pas, shadow) for s in ("left", "right"))
        t = median_seconds(lambda left=left, right=right: prop.match_contours(left, right, cat, "model"),
                           args.repeats)
        sc = prop.match_contours(left, right, cat, "model").score
        times.append(t)
        print(f"| {r} | {d.sample_id[r]} | {len(left.segments.back) * 4} | {int((sc[:, 0] > t_star).sum())} | "
              f"{t:.2f} |", flush=True)
    ts = np.array(times)
    print(f"seconds: median {np.median(ts):.2f}, mean {ts.mean():.2f}, max {ts.max():.2f}; under 2 s: "
          f"{int((ts < 2).sum())} of {len(ts)}")


if __name__ == "__main__":
    main()
