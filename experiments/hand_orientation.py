"""Why the hand orientation of well-placed hypotheses fails Algorithm 9's 30 degree test, and what predicts it better.

For every kept hypothesis whose boxes are right in both images (``matches.csv``'s ``location`` correct) of the
evaluation runs given (the folds of a sweep), against the ground-truth grasp types it is right on (balls, judged by
IoU alone, left out), Algorithm 11's error (the smallest over those types) of several hand-orientation sets:

* ``model``: the model's training orientations (the seed's §7.4, ``detection.hand_orientation=model``);
* ``match``: those turned about the viewing axis by the match's in-image rotation (``hand_orientation=match``);
* ``model_mean`` / ``match_mean``: their mean alone (one orientation, no average of errors);
* ``oracle``: the training sample nearest the ground truth (a bound, not a predictor);

and the causes: ``spread`` (Algorithm 11 of the training set against its own mean: the aspect cluster's spread,
which averages into every error), the ground truth's ``twist`` about the viewing axis and ``swing`` out of the image
plane relative to the training mean, and whether the hypothesis's or the ground truth's type is symmetric.

    python experiments/hand_orientation.py SWEEP_DIR --data DATASET --out docs/figures/detector

writes ``hand_orientation.json``, ``hand_orientation.md`` and ``hand_orientation_error.png`` (the ``model`` errors'
histogram per category and grasp type).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
from pathlib import Path

import numpy as np
import torch

from graspnet_affordance import geometry as G
from graspnet_affordance.artefacts import load_bank
from graspnet_affordance.data.format import read_dataset
from graspnet_affordance.detection.images import ImageDataModule
from graspnet_affordance.detection.orientation import turn_about_view_axis
from graspnet_affordance.evaluation.assessment import CORRECT, box_iou, hand_orientation_error
from graspnet_affordance.evaluation.hand_errors import HOE_BINS, hoe_figure, hoe_histogram, twist_swing
from graspnet_affordance.evaluation.runs import read_csv
from graspnet_affordance.io import atomic_write_json, atomic_write_text
from graspnet_affordance.plots import save
from graspnet_affordance.proposer import run_chain

VARIANTS = ("model", "match", "model_mean", "match_mean", "oracle")


def stage_of(run: Path, stage: str) -> Path:
    """The run's finished ``stage`` directory, or that of the run it took the stage from (``from_run``)."""
    return next((r / stage for r in run_chain(run) if (r / stage / "done.json").is_file()), run / stage)


def groups_of(run: Path, d) -> np.ndarray | None:
    """The visual stages' grasp type per sample: the labels (None) or the run's learned types."""
    bank = json.loads((stage_of(run, "visual_learning") / "bank.json").read_text())
    if bank.get("grasp_types", "labels") == "labels":
        return None
    with open(stage_of(run, "categorize") / "grasp_types.csv", newline="") as fh:
        found = {r["sample_id"]: (r["category"], r["grasp_type"]) for r in csv.DictReader(fh)}
    return np.array([f"{c}/type{found[str(s)][0]}.{found[str(s)][1]}" for c, s in zip(d.category, d.sample_id,
                                                                                      strict=True)])


def rows_of(run: Path) -> list[dict]:
    """The kept hypotheses right by location, with ``top1`` (the view's first kept one)."""
    _, rows = read_csv(run / "evaluate" / "matches.csv")
    kept = sorted((r for r in rows if r["kept"] == "1"), key=lambda r: (int(r["row"]), int(r["rank"])))
    seen, out = set(), []
    for r in kept:
        r["top1"] = int(r["row"]) not in seen
        seen.add(int(r["row"]))
        if int(r["location"]) == CORRECT:
            out.append(r)
    return out


def _type_errors(sets: torch.Tensor, mask: torch.Tensor, gt, ok: np.ndarray) -> np.ndarray:
    """(N, G) degrees: Algorithm 11 of each hypothesis's set (N, S, 4) against each ground-truth type, inf where the
    type is not location-right (``ok`` (N, G))."""
    q, girdle, axes = (torch.as_tensor(np.asarray(x)) for x in gt)
    e = np.degrees(hand_orientation_error(sets[:, None], q, girdle, axes, mask[:, None]).numpy())
    return np.where(ok, e, np.inf)


def _errors(sets: torch.Tensor, mask: torch.Tensor, gt, ok: np.ndarray) -> np.ndarray:
    """(N,) degrees: the smallest of :func:`_type_errors` over the location-right types."""
    return _type_errors(sets, mask, gt, ok).min(1)


def analyse_fold(run: Path, dm, index: dict) -> list[dict]:
    """One fold's location-right hypotheses with every variant's error and the causes."""
    bank, _ = load_bank(stage_of(run, "visual_learning"))
    bank = bank.select(kept=True)
    rows = rows_of(run)
    if not rows:
        return []
    model = torch.tensor([int(r["model"]) for r in rows])
    hand, mask = bank.hand_q[model].double(), bank.hand_mask[model]
    angle = torch.as_tensor([np.radians(float(r["rotation_deg"])) for r in rows], dtype=torch.float64)
    truths = [dm.ground_truth(index[int(r["row"])]) for r in rows]
    box = np.array([[[float(r[f"{s}_{c}"]) for c in ("x0", "y0", "x1", "y1")] for s in ("left", "right")]
                    for r in rows])
    gt_box = np.stack([t.box for t in truths])  # (N, G, 2, 4)
    ok = (np.nan_to_num(box_iou(box[:, None], gt_box), nan=0.0) > 0.2).all(-1) & ~np.stack([t.orientation_free
                                                                                             for t in truths])
    gt = (np.stack([t.q for t in truths]), np.stack([t.girdle for t in truths]), np.stack([t.axes for t in truths]))
    # hypotheses right only on a type judged by IoU alone (balls) are dropped below
    mean, _ = G.mean_orientation(hand, mask)
    one = torch.ones(len(rows), 1, dtype=torch.bool)
    sets = {"model": (hand, mask), "match": (turn_about_view_axis(hand, angle), mask),
            "model_mean": (mean[:, None], one), "match_mean": (turn_about_view_axis(mean[:, None], angle), one)}
    err = {k: _errors(s, m, gt, ok) for k, (s, m) in sets.items()}
    per_sample = np.stack([_errors(hand[:, j:j + 1], mask[:, j:j + 1], gt, ok)
                           for j in range(hand.shape[1])], 1)
    err["oracle"] = np.where(mask.numpy(), per_sample, np.inf).min(1)
    spread = np.degrees(hand_orientation_error(hand, mean, mask=mask).numpy())
    g = _type_errors(mean[:, None], one, gt, ok).argmin(1)  # the location-right type the mean is nearest
    twist, swing = twist_swing(mean, torch.as_tensor(gt[0][np.arange(len(rows)), g]))
    out = []
    for k, r in enumerate(rows):
        if not ok[k].any():
            continue
        out.append({"fold": run.name, "row": int(r["row"]), "group": r["model_group"], "top1": r["top1"],
                    **{v: float(err[v][k]) for v in VARIANTS}, "spread": float(spread[k]),
                    "rotation": float(r["rotation_deg"]), "twist": float(np.degrees(twist[k])),
                    "swing": float(np.degrees(swing[k])), "model_girdle": bool(bank.girdle[model[k]]),
                    "gt_girdle": bool(gt[1][k, g[k]])})
    return out


def summary(rows: list[dict]) -> dict:
    """Per model grasp type and pooled: how many, each variant's pass rate (< 30 degrees) for all and for the
    top-1 hypotheses, and the medians of the causes."""
    def stats(rs):
        top = [r for r in rs if r["top1"]]
        return {"hypotheses": len(rs), "top1": len(top),
                **{f"pass_{v}": int(sum(r[v] < 30 for r in rs)) for v in VARIANTS},
                **{f"top1_pass_{v}": int(sum(r[v] < 30 for r in top)) for v in VARIANTS},
                **{f"median_{k}": float(np.median([abs(r[k]) for r in rs])) for k in
                   ("model", "match", "spread", "rotation", "twist", "swing")}}
    out = {g: stats([r for r in rows if r["group"] == g]) for g in sorted({r["group"] for r in rows})}
    out["all"] = stats(rows)
    return out


def markdown(s: dict) -> str:
    lines = ["Location-right kept hypotheses (top 1 in brackets): how many pass 30 degrees with each hand-orientation "
             "set, and the medians (degrees) of the model set's error, the training spread, the match's in-image "
             "rotation and the ground truth's twist and swing from the training mean", "",
             "| grasp type | hypotheses (top 1) | " + " | ".join(VARIANTS) + " | HOE | spread | rotation | twist | "
             "swing |", "|---" * (len(VARIANTS) + 7) + "|"]
    for g, v in s.items():
        cells = [f"{v[f'pass_{k}']} ({v[f'top1_pass_{k}']})" for k in VARIANTS]
        med = [f"{v[f'median_{k}']:.0f}" for k in ("model", "spread", "rotation", "twist", "swing")]
        lines.append(f"| {g} | {v['hypotheses']} ({v['top1']}) | " + " | ".join(cells + med) + " |")
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("sweep", help="a sweep directory (its */evaluate runs) or one run")
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    sweep = Path(args.sweep)
    runs = sorted(p.parent for p in sweep.glob("*/evaluate")) or [sweep]
    d = read_dataset(args.data)
    st = json.loads((stage_of(runs[0], "visual_learning") / "bank.json").read_text())["settings"]
    dm = ImageDataModule(d, groups=groups_of(runs[0], d), workers=min(8, os.cpu_count() or 1),
                         bandwidth_unidirectional=st["aspects"]["bandwidth_unidirectional"],
                         bandwidth_symmetric=st["aspects"]["bandwidth_symmetric"],
                         orientation_free=tuple(st["assessment"]["orientation_free"]))
    dm.setup()  # the ground truth does not depend on the fold
    index = {int(r): k for k, r in enumerate(dm.test_rows)}
    rows = [x for run in runs for x in analyse_fold(run, dm, index)]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    s = summary(rows)
    atomic_write_json(out / "hand_orientation.json", {"runs": [str(r) for r in runs], "summary": s, "rows": rows})
    atomic_write_text(out / "hand_orientation.md", markdown(s) + "\n")
    hist = hoe_histogram([r["model"] for r in rows], [r["group"] for r in rows])
    save(hoe_figure(hist, HOE_BINS, 30.0, "Algorithm 11's error of the location-right hypotheses (model set)"),
         out / "hand_orientation_error.png")
    print(markdown(s))


if __name__ == "__main__":
    main()
