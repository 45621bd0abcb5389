"""Matching a bank of shape models to one stereo pair: batched versus one model at a time.

    python benchmarks/bank_matching.py RUN_DIR [--models 200] [--threads 2] [--device cpu]

RUN_DIR: a run with a finished ``visual_learning`` stage and its data set (``RUN_DIR/dataset``, or
``--data DIR``). The bank's models of one category (the one with most models) are repeated to
``--models`` models; one imaged view of that category is the stereo pair. "batched" is what
``GraspProposer.match`` does (left: all models' Hough seeds and TPS-RPM in one call; right: seeds on the
epipolar line, one call); "loop" calls the same function once per model. PAS extraction of the two
images is timed apart (it is shared by every model). Median of ``--repeats`` runs.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from _timing import median_seconds

from graspnet_affordance.data.format import read_dataset
from graspnet_affordance.proposer import GraspProposer
from graspnet_affordance.tasks.visual_learning import match_bank, object_contours


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--models", type=int, default=200)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--loop-models", type=int, default=20, help="models timed in the loop (scaled to --models)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    bank = torch.load(args.run_dir / "visual_learning" / "bank.pt", weights_only=True)
    options = json.loads((args.run_dir / "visual_learning" / "bank.json").read_text())["options"]
    d = read_dataset(args.data or args.run_dir / "dataset")
    proposer = GraspProposer(bank, d.camera, options, only_kept=False)
    counts = {c: len(v) for c, v in proposer._by_category.items()}
    cat = max(counts, key=counts.get)
    base = [proposer.models[i] for i in proposer._by_category[cat]]
    models = [base[i % len(base)] for i in range(args.models)]
    book = proposer.books[cat]
    r = int(np.flatnonzero((d.images["img_obj_left"] != "") & (d.category == cat))[0])
    t = time.perf_counter()
    contours = [object_contours(d, f"img_obj_{s}", r, options) for s in ("left", "right")]
    t_pas = time.perf_counter() - t
    shifts = proposer._disparities()

    def stereo(ms):
        lm = match_bank(ms, contours[0], book, options["hypotheses"])
        centre = lm.seed_centre[:, None, :] - torch.stack([shifts, torch.zeros_like(shifts)], -1)[None]
        match_bank(ms, contours[1], book, seeds=(centre, lm.seed_scale[:, None].expand(-1, len(shifts))))

    t_batch = median_seconds(lambda: stereo(models), args.repeats)
    sub = models[: args.loop_models]
    t_loop = median_seconds(lambda: [stereo([m]) for m in sub], 1) * len(models) / len(sub)
    print(f"bank: {len(base)} {cat} models repeated to {len(models)}; K up to "
          f"{max(len(m['points']) for m in models)} points; {args.threads} threads")
    print(f"PAS extraction of the pair (with background suppression, PNG reads): {t_pas * 1e3:.0f} ms")
    print(f"batched: {t_batch:.2f} s for {len(models)} models ({t_batch / len(models) * 1e3:.1f} ms per model)")
    print(f"one at a time: {t_loop:.2f} s (extrapolated from {len(sub)} models); loop / batched = "
          f"{t_loop / t_batch:.1f}")


if __name__ == "__main__":
    main()
