"""Does a shape model learned on some mugs find the rim of a held-out mug?

    python experiments/heldout_rim.py RUN_DIR [--group mug/top] [--out docs/figures/heldout_rim.json]

RUN_DIR is a run with a finished ``visual_learning`` stage (its data set and ``data.test_object``
are read from the run's ``.hydra/config.yaml`` or given with --data). For every image of the
held-out (test) object whose grasp type is ``--group`` and that has an extracted grasp region,
every model of that grasp type learned in the run (before filtering) is matched in the left image
(Hough seeds + TPS-RPM, as in validation); the match box is compared with the image's grasp-region
box (Algorithm 10). Chance: the same box sizes placed uniformly at random inside the object's
foreground box (background subtraction), 200 draws per match. Prints and writes the rates of
IoU > 0.2 for the best-scoring model per image and for all (model, image) matches, with a one-sided
binomial test against the chance rate. It also measures the seeding step on its own: the rate of
(model, image) pairs where any of the model's Hough seeds, before TPS-RPM, places the model's region box
with IoU > 0.2 (``seed_recall``), against the same number of random boxes of the seeds' sizes.
``--objects train`` runs on the models' own training objects instead of the held-out one.
``--max-box-shift X`` overrides the bank's ``max_box_shift`` (``inf``: the box follows the fit).
The hits and chance rates are :class:`graspnet_affordance.evaluation.boxes.HitTally`'s.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
from pathlib import Path

import numpy as np
import torch

from graspnet_affordance.data.format import read_dataset
from graspnet_affordance.data.images import read_view
from graspnet_affordance.detection import ShapeModelBank, match_bank
from graspnet_affordance.detection.images import ImageDataModule, view_contours
from graspnet_affordance.evaluation.boxes import HitTally
from graspnet_affordance.vision.boxes import box_from_mask


def _args() -> argparse.Namespace:
    ap = argparse.ArgumentParser()
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--data", type=Path, default=None, help="the data set (default: RUN_DIR/dataset)")
    ap.add_argument("--group", default="mug/top")
    ap.add_argument("--test-object", type=int, default=None)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--draws", type=int, default=200)
    ap.add_argument("--objects", choices=("test", "train"), default="test", help="whose images to match")
    ap.add_argument("--max-box-shift", type=float, default=None, help="override the run's max_box_shift")
    return ap.parse_args()


def main() -> None:
    args = _args()
    bank = ShapeModelBank.load(args.run_dir / "visual_learning" / "bank.pt")
    summary = json.loads((args.run_dir / "visual_learning" / "bank.json").read_text())
    d = read_dataset(args.data or args.run_dir / "dataset")
    cat = args.group.partition("/")[0]
    models = bank.select(torch.tensor([g == args.group for g in bank.group], dtype=torch.bool))
    if not len(models):
        raise SystemExit(f"no model of {args.group} in the bank")
    test = set(summary["split"][cat][args.objects])
    det = bank.detection
    if args.max_box_shift is not None:
        det = dataclasses.replace(det, max_box_shift=args.max_box_shift)
    shadow = bank.colour_shadow()
    dm = ImageDataModule(d, workers=min(8, os.cpu_count() or 1))
    dm.setup()
    groups = np.char.add(np.char.add(d.category.astype(str), "/"), d.grasp_label.astype(str))
    rows = [r for r in np.flatnonzero((groups == args.group) & np.isin(d.object_id, sorted(test)))
            if np.isfinite(dm.region_boxes[r, 0]).all()]
    rng = np.random.default_rng(0)
    tally = HitTally(args.draws)
    for r in rows:
        img, bg = read_view(d, "img_obj_left", r), read_view(d, "img_bg_left", r)
        fbox = box_from_mask(np.abs(img.astype(np.int16) - bg).max(-1) > 20)  # the object's foreground box
        match = match_bank(models, view_contours(d, "img_obj_left", r, bank.pas, shadow), det)
        truth = dm.region_boxes[r, 0]
        for k in range(len(models)):  # the seeds alone: any of the H seed boxes on the region?
            sb = match.seed_boxes[k].numpy()
            tally.add_seeds(sb[np.isfinite(sb).all(1)], truth, fbox, rng)
        # chance: boxes of the predicted sizes at uniform places inside the object's foreground box
        tally.add_matches(match.score.numpy(), match.box.numpy(), truth, fbox, rng)
    h = tally.summary()
    res = {"group": args.group, "test_objects": sorted(test), "models": len(models), "images": h.images,
           "best_model_hit_rate": h.best_model_hit_rate, "best_model_chance_rate": h.best_model_chance_rate,
           "all_matches": h.all_matches, "all_matches_hit_rate": h.all_matches_hit_rate,
           "all_matches_chance_rate": h.all_matches_chance_rate, "best_model_median_iou": h.best_model_median_iou,
           "objects": args.objects, "seed_pairs": h.seed_pairs, "seed_recall": h.seed_recall,
           "seed_chance": h.seed_chance}
    if h.images:
        res["p_best_vs_chance"], res["p_all_vs_chance"] = h.p_best_vs_chance, h.p_all_vs_chance
    print(json.dumps(res, indent=2))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(res, indent=2) + "\n")


if __name__ == "__main__":
    main()
