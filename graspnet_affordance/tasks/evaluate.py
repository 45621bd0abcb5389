"""EvaluateTask (seed Ch. 8): the shape-model bank on the held-out test object's stereo images.

Every imaged view of the test object (leave-one-object-out, ``data.test_object``) is given to
:class:`~graspnet_affordance.proposer.GraspProposer` with its background images (the seed assumes
the foreground is known) and its category (match-within-class). Each hypothesis is assessed by
Algorithm 9 in both images against every ground-truth grasp type of the view (the synthesised
boxes and the neighbour's hand orientation; girdle ground truth by its circle, balls by IoU only):
correct when both images' boxes have IoU > 0.2 with one type's boxes and HOE < 30 degrees.

Measures per category (§8.2): Top N (N = 1, 2, 3, all) labels an image correct when one of its N
best hypotheses is; rate of coverage = (TP + FP) / images, precision = TP / (TP + FP), probability
of success = coverage x precision (Eq. 8.1). Baselines on the Top-1 hypothesis (§8.3): random
orientation (a uniform random hand orientation), random boxes (each image's box moved to a uniform
random place of the image, sizes kept), random boxes with stereo constraints (the right box on the
left box's rows, at a disparity drawn from the rig's range for the table's depths); each averaged
over ``evaluate.draws`` draws. Artefacts in ``<run>/evaluate``: ``metrics.json``, ``images.csv``,
``report.md`` and ``precision.png`` (Fig. 8.32); the same in TensorBoard.
"""

from __future__ import annotations

import csv
import io
import os
import time
from dataclasses import asdict

import numpy as np
import torch

from graspnet_affordance import geometry as G
from graspnet_affordance.assessment import CORRECT, INVALID, assess_against
from graspnet_affordance.config import EvaluateConfig
from graspnet_affordance.io import atomic_write_json, atomic_write_text
from graspnet_affordance.tasks.base import RunContext, log, progress

STAGE = "evaluate"
TOP = ("top1", "top2", "top3", "top_all")
BASELINES = ("random_orientation", "random_boxes", "random_boxes_stereo")
DEFAULTS = asdict(EvaluateConfig())


def _verdicts(boxes, q_est, q_mask, gt, opts):
    """(H,) Algorithm 9 in both images: correct only when the left and the right box both are."""
    th = {k: opts[k] for k in ("iou_threshold", "hoe_threshold_deg")}
    left = assess_against(gt, boxes[:, 0], q_est, q_mask, 0, **th)
    right = assess_against(gt, boxes[:, 1], q_est, q_mask, 1, **th)
    return np.where((left == CORRECT) & (right == CORRECT), CORRECT, np.where(left == INVALID, INVALID, 1))


def _measures(labels: list[int | None]) -> dict:
    """labels per image: CORRECT, WRONG, or None (no match). Coverage, precision, success (Eq. 8.1)."""
    n = len(labels)
    tp = sum(1 for v in labels if v == CORRECT)
    fp = sum(1 for v in labels if v is not None and v != CORRECT)
    cov = (tp + fp) / n if n else float("nan")
    prec = tp / (tp + fp) if tp + fp else float("nan")
    return {"images": n, "tp": tp, "fp": fp, "coverage": cov, "precision": prec,
            "success": cov * prec if tp + fp else 0.0}


def run_evaluate(ctx: RunContext, **overrides) -> dict:
    """Assess the bank on the test object's images; returns the metrics (also in done.json)."""
    from graspnet_affordance.data.images import ImageDataModule
    from graspnet_affordance.proposer import GraspProposer
    from graspnet_affordance.tasks.visual_learning import STAGE as VL
    from graspnet_affordance.tasks.visual_learning import object_split, run_visual_learning
    from graspnet_affordance.vision.contact import read_rgb

    started = time.time()
    opts = {**DEFAULTS, **dict(ctx.cfg.get("evaluate", {}) or {}), **overrides}
    if not ctx.is_done(VL):
        run_visual_learning(ctx)
    d = ctx.dataset()
    proposer = GraspProposer.from_run(ctx.stage_dir(VL).parent, camera=d.camera)
    dm = ImageDataModule(d, workers=min(8, os.cpu_count() or 1))
    dm.setup()
    split = object_split(d, int(ctx.cfg.data.get("test_object", 0)))
    test = {o for s in split.values() for o in s["test"]}
    index = {int(r): k for k, r in enumerate(dm.test_rows)}
    rows = [int(r) for r in dm.test_rows if d.object_id[r] in test and np.isfinite(dm.gt_boxes[index[int(r)]]).all(
        -1).any()]
    if opts["max_images"]:
        rows = rows[:: max(1, len(rows) // int(opts["max_images"]))][: int(opts["max_images"])]
    rng = np.random.default_rng(int(ctx.cfg.get("seed", 0)))
    W, H = d.camera.image_size
    f, base = float(d.camera.P_left[0, 0]), -float(d.camera.P_right[0, 3]) / float(d.camera.P_right[0, 0])
    z = d.obj_p[:, 2]
    disparity = (f * base / np.percentile(z, 95), f * base / np.percentile(z, 5))
    per_image = []
    for r in progress(rows, "evaluate: test images", bool(ctx.cfg.get("progress", True))):
        img = {s: read_rgb(d.image_path(f"img_obj_{s}", r), d.sample_id[r], s) for s in ("left", "right")}
        bg = {s: read_rgb(d.image_path(f"img_bg_{s}", r), d.sample_id[r], s) for s in ("left", "right")}
        cat = str(d.category[r])
        hyps = proposer.propose(img["left"], img["right"], bg["left"], bg["right"], category=cat) \
            if cat in proposer.books else []  # a category without models: no match
        hyps = [h for h in hyps if h.box_right is not None]
        gt = dm.ground_truth(index[r])
        rec = {"row": r, "sample_id": str(d.sample_id[r]), "category": cat, "group": f"{cat}/{d.grasp_label[r]}",
               "hypotheses": len(hyps)}
        if hyps:
            boxes = np.stack([np.stack([h.box_left, h.box_right]) for h in hyps])
            q_est = proposer.hand_q[[h.model for h in hyps]].numpy()
            q_mask = proposer.hand_mask[[h.model for h in hyps]].numpy()
            v = _verdicts(boxes, q_est, q_mask, gt, opts)
            for name, n in zip(TOP, (1, 2, 3, len(hyps)), strict=True):
                rec[name] = int(CORRECT if (v[:n] == CORRECT).any() else 1)
            rec["top1_group"] = hyps[0].group
            # baselines on the top-1 hypothesis, draws averaged
            R = int(opts["draws"])
            top = np.repeat(boxes[:1], R, 0)  # (R, 2, 4)
            rand_q = G.random_quaternion((R, 1), generator=torch.Generator().manual_seed(int(rng.integers(2**31))),
                                         dtype=torch.float64).numpy()
            size = top[:, :, 2:] - top[:, :, :2]
            x0 = rng.uniform(0, 1, (R, 2, 2)) * np.maximum(np.array([W, H]) - size, 0)
            rand_box = np.concatenate([x0, x0 + size], -1)
            stereo = rand_box.copy()
            shift = rng.uniform(*disparity, R)
            stereo[:, 1, [1, 3]] = stereo[:, 0, [1, 3]]
            stereo[:, 1, [0, 2]] = stereo[:, 0, [0, 2]] - shift[:, None]
            qe1, qm1 = np.repeat(q_est[:1], R, 0), np.repeat(q_mask[:1], R, 0)
            rec["random_orientation"] = float((_verdicts(top, rand_q, None, gt, opts) == CORRECT).mean())
            rec["random_boxes"] = float((_verdicts(rand_box, qe1, qm1, gt, opts) == CORRECT).mean())
            rec["random_boxes_stereo"] = float((_verdicts(stereo, qe1, qm1, gt, opts) == CORRECT).mean())
        per_image.append(rec)
    by_cat: dict = {}
    for rec in per_image:
        by_cat.setdefault(rec["category"], []).append(rec)
    metrics = {"split": split, "options": opts, "images": len(per_image), "categories": {}}
    for cat, recs in sorted(by_cat.items()):
        m = {name: _measures([r.get(name) for r in recs]) for name in TOP}
        matched = [r for r in recs if "top1" in r]
        for b in BASELINES:  # expected precision of the baseline over the images the model matched
            m[b] = {"precision": float(np.mean([r[b] for r in matched])) if matched else float("nan")}
        metrics["categories"][cat] = m
    out = ctx.run_dir / STAGE
    fields = ["row", "sample_id", "category", "group", "hypotheses", "top1_group", *TOP, *BASELINES]
    buf = io.StringIO()
    wr = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore")
    wr.writeheader()
    wr.writerows(per_image)
    atomic_write_text(out / "images.csv", buf.getvalue())
    atomic_write_json(out / "metrics.json", metrics)
    report, fig = _report(metrics)
    atomic_write_text(out / "report.md", report)
    from graspnet_affordance import plots

    ctx.writer.add_figure("evaluate/precision", fig, 0, close=False)
    plots.save(fig, out / "precision.png")
    for cat, m in metrics["categories"].items():
        for name in TOP:
            ctx.writer.add_scalar(f"evaluate_{name}/{cat}", m[name]["precision"] if m[name]["tp"] + m[name]["fp"]
                                  else 0.0, 0)
    ctx.writer.add_text("evaluate/report", report)
    log.info("evaluate: %d images, report %s", len(per_image), out / "report.md")
    ctx.mark_done(STAGE, {"images": len(per_image)}, started)
    return metrics


def _report(metrics: dict):
    """report.md (the headline table) and the Fig. 8.32 bar chart of precision per category."""
    from graspnet_affordance import plots

    names = [*BASELINES, *TOP]
    cats = list(metrics["categories"])
    lines = ["# Evaluation on the held-out object", "",
             f"Test objects: {', '.join(sorted(o for s in metrics['split'].values() for o in s['test']))}; "
             f"{metrics['images']} stereo views.", "",
             "| category | images | coverage (top 1) | " + " | ".join(f"precision {n}" for n in names) +
             " | success (top 1) |", "|---" * (len(names) + 4) + "|"]
    fmt = lambda v: "-" if v != v else f"{v:.2f}"  # noqa: E731
    for c in cats:
        m = metrics["categories"][c]
        lines.append(f"| {c} | {m['top1']['images']} | {fmt(m['top1']['coverage'])} | "
                     + " | ".join(fmt(m[n]["precision"]) for n in names) + f" | {fmt(m['top1']['success'])} |")
    lines += ["", "Precision = TP / (TP + FP) over the images with a match above its model threshold; the random "
              "baselines replace the top-1 match's hand orientation or boxes (seed §8.3).", ""]
    fig, ax = plots.plt.subplots(figsize=(max(6, 0.9 * len(cats)), 3.6))
    x = np.arange(len(cats))
    wdt = 0.8 / len(names)
    for k, n in enumerate(names):
        vals = [metrics["categories"][c][n]["precision"] for c in cats]
        ax.bar(x + (k - len(names) / 2 + 0.5) * wdt, np.nan_to_num(vals), wdt, label=n.replace("_", " "),
               color=plots.plt.cm.Reds(0.35 + 0.2 * k) if n in BASELINES else plots.plt.cm.Blues(0.4 + 0.15 * (k - 3)))
    ax.set_xticks(x, cats, rotation=30, fontsize=7)
    ax.set_ylabel("precision")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    return "\n".join(lines) + "\n", fig


__all__ = ["run_evaluate", "STAGE", "DEFAULTS"]
