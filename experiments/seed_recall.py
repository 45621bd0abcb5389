"""How often the seeds of TPS-RPM land on a grasp region: Hough voting against sliding windows (seed §7.3.2).

For the validation views of a fold (those step II reads), each shape model of the view's own grasp type is
seeded in the view (``initial_matches`` seeds, no matching), and each seed's placement of the model's
grasp-region box is compared with the view's ground truth (Algorithm 10: IoU > 0.2 with any grasp type's
box). Reported per seeding: the share of (view, model) pairs whose best seed hits (``hit@1``) and whose
seeds hit at all (``hit@H``), and the seeding time per image. Sliding-window classifiers are trained for
each ``--grids`` entry on the fold's training views, as ``visual_learning.detection.hypotheses=window``
does (the bank's models and codebooks are the run's).

    python experiments/seed_recall.py RUN --data DATASET --grids 3x3 5x5 6x5 --views 20

``RUN`` is a run with a finished visual_learning stage; writes ``seed_recall.json`` into ``--out``
(default ``RUN/seed_recall``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch

from graspnet_affordance.data.format import read_dataset
from graspnet_affordance.detection import ShapeModelBank
from graspnet_affordance.detection.images import ImageDataModule
from graspnet_affordance.detection.match import seed_hypotheses
from graspnet_affordance.detection.settings import VisualSettings
from graspnet_affordance.evaluation.boxes import seed_hits
from graspnet_affordance.tasks.visual_learning import ViewSource, learn_windows


def seed_boxes(bank: ShapeModelBank, hyp) -> np.ndarray:
    """(M, H, 4) the models' grasp-region boxes at every seed's placement (NaN for invalid seeds)."""
    region = bank.region.double()[:, None]  # (M, 1, 4)
    c, s = hyp.centre.double(), hyp.scale.double()[..., None]
    mid = c + s * (region[..., :2] + region[..., 2:]) / 2
    half = s * (region[..., 2:] - region[..., :2]) / 2
    box = torch.cat([mid - half, mid + half], -1)
    return torch.where(hyp.valid[..., None], box, torch.full_like(box, float("nan"))).numpy()


def recall(bank: ShapeModelBank, views: ViewSource, rows: list[int], dm, index, detection) -> dict:
    hits1, hitsH, seconds = [], [], []
    for r in rows:
        cat, group = str(views.d.category[r]), str(dm.vocabulary[dm.group_index[r]])
        own = [i for i in range(len(bank)) if bank.group[i] == group]
        if not own:
            continue
        sub = bank.select(own)
        contours = views.contours("img_obj_left", r)
        t = time.perf_counter()
        hyp = seed_hypotheses(sub, contours, sub.codebook(cat), detection)
        seconds.append(time.perf_counter() - t)
        gt = dm.ground_truth(index[r]).box[:, 0]  # (G, 4) left boxes
        hit1, hitH = seed_hits(seed_boxes(sub, hyp), gt[np.isfinite(gt).all(-1)])  # (M,) each
        hits1 += list(hit1)
        hitsH += list(hitH)
    return {"pairs": len(hits1), "hit@1": float(np.mean(hits1)), "hit@H": float(np.mean(hitsH)),
            "seconds_per_image": float(np.mean(seconds))}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run")
    ap.add_argument("--data", required=True)
    ap.add_argument("--grids", nargs="+", default=["3x3", "5x5", "6x5"])
    ap.add_argument("--views", type=int, default=20, help="validation views per category (0: all)")
    ap.add_argument("--categories", nargs="+", default=None, help="only these categories' models (default all)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    run = Path(args.run)
    summary = json.loads((run / "visual_learning" / "bank.json").read_text())
    st = summary["settings"]  # the run's records, as bank.json keeps them
    s = VisualSettings.from_config({"visual_learning": st, "assessment": st["assessment"]})
    d = read_dataset(args.data)
    bank = ShapeModelBank.load(run / "visual_learning" / "bank.pt")
    if args.categories:
        bank = bank.select([i for i, c in enumerate(bank.category) if c in set(args.categories)])
    dm = ImageDataModule(d, workers=min(8, os.cpu_count() or 1),
                         bandwidth_unidirectional=s.aspects.bandwidth_unidirectional,
                         bandwidth_symmetric=s.aspects.bandwidth_symmetric,
                         orientation_free=s.assessment.orientation_free)
    dm.setup()
    views = ViewSource(d, dm.region_boxes, s, bank.shadow_model)
    split = summary["split"]
    val = split.objects("val")
    train = split.objects("train")
    index = {int(r): k for k, r in enumerate(dm.test_rows)}
    rows = []
    for cat in bank.categories:
        rs = [int(r) for r in dm.test_rows if d.object_id[r] in val and str(d.category[r]) == cat
              and np.isfinite(dm.gt_boxes[index[int(r)]]).all(-1).any()]
        rows += rs[: args.views] if args.views else rs
    result = {"views": len(rows), "initial_matches": s.detection.initial_matches, "categories": bank.categories,
              "models": len(bank)}
    result["hough"] = recall(bank, views, rows, dm, index, dataclasses.replace(s.detection, hypotheses="hough"))
    print("hough", result["hough"], flush=True)
    ctx = SimpleNamespace(cfg=SimpleNamespace(progress=False, seed=0))  # what learn_windows reads of a run
    for g in args.grids:
        gx, gy = (int(v) for v in g.split("x"))
        wc = dataclasses.replace(s.windows, grid=(gx, gy))
        t = time.perf_counter()
        wbank = learn_windows(ctx, views, bank, train, dataclasses.replace(s, windows=wc))
        window = dataclasses.replace(s.detection, hypotheses="window")
        result[f"window {g}"] = {**recall(wbank, views, rows, dm, index, window),
                                 "training_seconds": time.perf_counter() - t}
        print(f"window {g}", result[f"window {g}"], flush=True)
    out = Path(args.out) if args.out else run / "seed_recall"
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / "seed_recall.json.tmp"
    tmp.write_text(json.dumps(result, indent=1))
    os.replace(tmp, out / "seed_recall.json")


if __name__ == "__main__":
    main()
