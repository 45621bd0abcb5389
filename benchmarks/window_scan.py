"""Sliding-window seeds in one image: the batched scan on a summed-area table against a loop over windows.

    python benchmarks/window_scan.py RUN_DIR [--data DIR] [--threads 1] [--loop-windows 300]

RUN_DIR: a run whose bank has window classifiers (``visual_learning.detection.hypotheses=window``). The
category with most models is scanned in its first imaged view: ``batched`` is
:func:`~graspnet_affordance.detection.windows.window_seeds` (every window of every model: tiles read off
the table, one kernel product per chunk); ``loop`` computes each window's histogram directly from the
PAS (``pixel_histograms``) and its decision one window at a time, timed on ``--loop-windows`` windows and
scaled to all. Both score the same windows; the largest difference of their scores is printed.
Median of ``--repeats`` runs after a warm-up.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
from _timing import median_seconds

from graspnet_affordance.data.format import read_dataset
from graspnet_affordance.detection import ShapeModelBank
from graspnet_affordance.detection.images import view_contours
from graspnet_affordance.detection.windows import window_seeds
from graspnet_affordance.matching.window import integral_histogram, pixel_histograms, scan_grid, tiled_histograms
from graspnet_affordance.vision.codebook import soft_assign
from graspnet_affordance.vision.contact import ColourModel


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--loop-windows", type=int, default=300)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    bank = ShapeModelBank.load(args.run_dir / "visual_learning" / "bank.pt")
    if bank.windows is None:
        raise SystemExit(f"{args.run_dir}: the bank has no window classifiers (hypotheses=window)")
    d = read_dataset(args.data or args.run_dir / "dataset")
    cat = max(bank.categories, key=bank.category.count)
    sub = bank.select(category=cat)
    r = int(np.flatnonzero((d.images["img_obj_left"] != "") & (d.category == cat))[0])
    shadow = ColourModel.from_dict(bank.shadow_model) if bank.shadow_model else None
    c = view_contours(d, "img_obj_left", r, bank.pas, shadow).light()
    book, det = sub.codebook(cat), sub.detection
    h, w = c.shape
    batched = median_seconds(lambda: window_seeds(sub, c, book, det), args.repeats)
    # the same windows, scored one at a time in float64
    loc = torch.as_tensor(c.pas.location, dtype=torch.float64)
    wt = soft_assign(book, c.pas.descriptor).double()
    clf = sub.windows
    windows, _, valid = scan_grid(torch.cat([loc.amin(0), loc.amax(0)]), clf.size, det.window_scales,
                                  det.window_step, (w, h))
    M, W = valid.shape
    D = clf.support.shape[-1]
    pick = torch.randperm(M * W, generator=torch.Generator().manual_seed(0))[: args.loop_windows]
    svm = clf.svm
    t = time.perf_counter()
    loop_scores = []
    for k in pick.tolist():  # the reference: one window at a time
        m, i = divmod(k, W)
        x = pixel_histograms(loc, wt, windows[m, i][None], clf.grid, (w, h))
        x = torch.nn.functional.pad(x, (0, D - x.shape[1]))
        loop_scores.append(float((svm.support[m] @ x[0] * svm.gamma[m] + svm.coef0).pow(svm.degree) @ svm.dual[m]
                                 + svm.intercept[m]))
    loop = (time.perf_counter() - t) / len(pick) * M * W
    table = integral_histogram(loc, wt, (w, h))
    feats = torch.nn.functional.pad(tiled_histograms(table, windows.reshape(-1, 4)[pick], clf.grid),
                                    (0, D - table.shape[-1] * clf.grid[0] * clf.grid[1]))
    m_of = pick // W
    batch_scores = ((feats[:, None, :] @ svm.support[m_of].transpose(1, 2)).squeeze(1) * svm.gamma[m_of, None]
                    + svm.coef0).pow(svm.degree)
    batch_scores = (batch_scores * svm.dual[m_of]).sum(1) + svm.intercept[m_of]
    diff = float(np.abs(np.array(loop_scores) - batch_scores.numpy()).max())
    scale = float(np.abs(np.array(loop_scores)).max())
    print(f"category {cat}: {M} models x {W} windows ({int(valid.sum())} fitting the image), "
          f"{int((clf.dual != 0).sum(1).max())} support vectors at most, threads {args.threads}")
    print(f"batched (window_seeds, float32) {batched * 1e3:.1f} ms; loop (float64, per window) "
          f"{loop * 1e3:.0f} ms; ratio {loop / batched:.0f}x")
    print(f"largest score difference table vs direct, float64: {diff:.2e} (scores up to {scale:.2e})")


if __name__ == "__main__":
    main()
