"""EvaluateTask (seed Ch. 8): the shape-model bank on the held-out test object's stereo images.

Every imaged view of the test object (leave-one-object-out, ``data.test_object``) is given to
:class:`~graspnet_affordance.proposer.GraspProposer` with its background images (the seed assumes
the foreground is known) and its category (match-within-class); ``evaluate.proposer.stereo`` picks
independent or joint stereo matching, the bank's ``detection.hypotheses`` Hough or sliding-window
seeds. Each hypothesis is assessed by
Algorithm 9 in both images against every ground-truth grasp type of the view (the synthesised
boxes and the neighbour's hand orientation; girdle ground truth by its circle, balls by IoU only):
correct when both images' boxes have IoU > 0.2 with one type's boxes and HOE < 30 degrees.

Measures per category (§8.2): Top N (N = 1, 2, 3, all), rate of coverage, precision and probability
of success (Eq. 8.1), and the random baselines of the Top-1 hypothesis (§8.3), each averaged over
``evaluate.draws`` draws (:mod:`graspnet_affordance.evaluation.measures`). Artefacts in
``<run>/evaluate``: ``metrics.json``, ``images.csv``, ``report.md`` and ``precision.png`` (Fig. 8.32);
the same in TensorBoard.
"""

from __future__ import annotations

import csv
import io
import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch

from graspnet_affordance import geometry as G
from graspnet_affordance.artefacts import load_json
from graspnet_affordance.data.folds import ObjectSplit
from graspnet_affordance.data.format import read_dataset, sample_mismatch
from graspnet_affordance.data.images import read_view
from graspnet_affordance.detection import AssessmentConfig, ProposerConfig
from graspnet_affordance.errors import UserError
from graspnet_affordance.evaluation.assessment import CORRECT
from graspnet_affordance.evaluation.boxes import box_hits
from graspnet_affordance.evaluation.hand_errors import HOE_BINS, hoe_figure, hoe_histogram, location_hoe
from graspnet_affordance.evaluation.measures import (
    BASELINES,
    detection_measures,
    location_verdicts,
    random_baselines,
    stereo_verdicts,
    top_n,
)
from graspnet_affordance.evaluation.settings import EvaluateSettings
from graspnet_affordance.evaluation.waterfall import log_waterfall, waterfall, waterfall_figure, waterfall_markdown
from graspnet_affordance.io import atomic_write_json, atomic_write_text
from graspnet_affordance.records import plain, record_or_error
from graspnet_affordance.tasks.base import RunContext, log, progress

STAGE = "evaluate"
TOP = ("top1", "top2", "top3", "top_all")


def test_views(d, dm, split: ObjectSplit, max_images: int, categories: Sequence[str] = ()) -> list[int]:
    """The test objects' imaged views that have ground truth, of the ``categories`` named (empty: every category
    of ``split``), evenly thinned to ``max_images`` (0: all)."""
    unknown = sorted(set(categories) - set(split))
    if unknown:
        raise UserError(f"evaluate.categories: {unknown} not among the data set's categories {sorted(split)}")
    test = {o for c, s in split.items() if not categories or c in categories for o in s.test}
    index = {int(r): k for k, r in enumerate(dm.test_rows)}
    rows = [int(r) for r in dm.test_rows
            if d.object_id[r] in test and np.isfinite(dm.gt_boxes[index[int(r)]]).all(-1).any()]
    if max_images:
        rows = rows[:: max(1, len(rows) // int(max_images))][: int(max_images)]
    return rows


def stereo_disparity_range(d) -> tuple[float, float] | None:
    """The rig's disparities over the objects' depths (5th to 95th percentile), for the stereo baseline."""
    z = d.obj_p[:, 2]
    disp = G.rectified_disparity(d.camera.P_left, d.camera.P_right,
                                 torch.tensor([np.percentile(z, 95), np.percentile(z, 5)]))
    return None if disp is None else (float(disp[0]), float(disp[1]))


def view_direction(d, r: int) -> dict:
    """Where the camera looks at the object from in view ``r`` (the aspect of Figs. 8.17-8.31): the elevation
    (degrees above the object's xy plane) and azimuth (degrees about its z axis, from x) of the camera seen from
    the object's frame; {} where the data set has no object poses."""
    if d.obj_p is None or d.obj_q is None or not np.isfinite(d.obj_p[r]).all():
        return {}
    from graspnet_affordance.vision.aspects import camera_in_object

    u, _ = camera_in_object(torch.as_tensor(d.obj_p[r], dtype=torch.float64),
                            torch.as_tensor(d.obj_q[r], dtype=torch.float64))
    return {"view_elevation_deg": round(float(torch.rad2deg(torch.asin(u[2].clamp(-1, 1)))), 3),
            "view_azimuth_deg": round(float(torch.rad2deg(torch.atan2(u[1], u[0]))), 3)}


@dataclass(frozen=True)
class MatchRecord:
    """One hypothesis of a test view, a row of ``matches.csv``: its model, scores (left, right, the ranking
    score), the model's t*, whether it was kept (above t*, a kept model), Algorithm 9's verdict in both images,
    the verdict of the boxes alone (``location``), the model's step II state, the hand-orientation error where the
    boxes are right, the in-image rotation, whether its seed was on a grasp region, and its boxes."""

    row: int
    rank: int
    model: int
    model_group: str
    left_score: float
    right_score: float
    score: float
    threshold: float
    kept: int
    verdict: int
    location: int
    model_kept: int
    kappa: float
    hoe_deg: float = float("nan")  # Algorithm 11 against the types its boxes get right (NaN: none, or balls only)
    rotation_deg: float = 0.0  # the left match's in-image rotation (hands turned by it: hand_orientation=match)
    seed_hit: int = 0  # the seed the left match came from put the model's region box on a grasp region
    left_x0: float = float("nan")  # the boxes, pixels
    left_y0: float = float("nan")
    left_x1: float = float("nan")
    left_y1: float = float("nan")
    right_x0: float = float("nan")
    right_y0: float = float("nan")
    right_x1: float = float("nan")
    right_y1: float = float("nan")


@dataclass(frozen=True)
class Detection:
    """One of a view's best kept hypotheses as the detection figures draw it: its left box [x0, y0, x1, y1],
    grasp type, verdict and the model's points as TPS-RPM warped them (pixels; None without)."""

    box: list
    group: str
    verdict: int
    outline: list | None


@dataclass
class ViewOutcome:
    """What one test view gave: its ``images.csv`` row (``record``: the view, Top N, baselines), every
    hypothesis assessed (``matches``) and its best five kept ones (``top``, for the figures)."""

    record: dict
    matches: list[MatchRecord] = field(default_factory=list)
    top: list[Detection] = field(default_factory=list)


def _hypotheses(proposer, d, r: int, within: bool, background: bool, matches: str):
    """The stereo hypotheses of view ``r`` with a right box (the proposer's order), the matches they came from
    (:class:`~graspnet_affordance.proposer.ModelMatches`; None without a model to match) and the seconds they
    took."""
    img = {s: read_view(d, f"img_obj_{s}", r) for s in ("left", "right")}
    bg = {s: read_view(d, f"img_bg_{s}", r) if background else None for s in ("left", "right")}
    cat = str(d.category[r])
    threshold = -np.inf if matches == "all" else None  # None: each model's own t*
    started = time.perf_counter()
    found = None
    if not within and len(proposer):
        found = proposer.proposals(img["left"], img["right"], bg["left"], bg["right"], threshold=threshold)
    elif within and cat in proposer.categories:  # a category without models: no match
        found = proposer.proposals(img["left"], img["right"], bg["left"], bg["right"], category=cat,
                                   threshold=threshold)
    seconds = time.perf_counter() - started
    if found is None:
        return [], None, seconds
    return [h for h in found.hypotheses if h.box_right is not None], found.matches, seconds


def seed_hits(proposer, matches, gt) -> dict:
    """Whether some seed of the view's kept models put its region box on a ground-truth grasp region in the left
    image (``seed_hit``), and whether some model's match came from such a seed (``kept_seed_hit``); 0/1 each."""
    if matches is None or not len(matches.ids):
        return {"seed_hit": 0, "kept_seed_hit": 0}
    truth = np.asarray(gt.box, float)[:, 0]  # (G, 4) left boxes
    truth = truth[np.isfinite(truth).all(-1)]
    kept = proposer.bank.kept.cpu().numpy()[matches.ids.numpy()]
    if not len(truth) or not kept.any():
        return {"seed_hit": 0, "kept_seed_hit": 0}
    every = box_hits(matches.seed_boxes.numpy()[kept], truth)  # (M, H)
    chosen = box_hits(matches.seed_box.numpy()[kept], truth)  # (M,)
    return {"seed_hit": int(every.any()), "kept_seed_hit": int(chosen.any())}


def _hand_sets(proposer, hyps: list) -> tuple[np.ndarray, np.ndarray]:
    """(H, S, 4) the hand orientations each hypothesis recommends, padded, with their mask (H, S)."""
    S = max([len(h.hand_set) for h in hyps] + [1])
    q = np.zeros((len(hyps), S, 4))
    mask = np.zeros((len(hyps), S), bool)
    for k, h in enumerate(hyps):  # ragged sets into one padded array
        q[k, : len(h.hand_set)], mask[k, : len(h.hand_set)] = h.hand_set, True
    return q, mask


def _assessed(proposer, hyps: list, r: int, gt, assessment: AssessmentConfig, seed_hit: np.ndarray):
    """Every hypothesis of view ``r`` assessed: the match records, which are kept, their verdicts, boxes (H, 2, 4),
    the hand orientations they recommend (H, S, 4) with their mask (H, S), and the verdicts of their boxes alone;
    ``seed_hit`` (H,) whether each one's seed was on a grasp region."""
    # t* as the proposer compares it: in the matching's dtype
    t_star = proposer.bank.threshold.to(proposer.detection.torch_dtype).double().cpu().numpy()
    model_kept, kappa = proposer.bank.kept.cpu().numpy(), proposer.bank.kappa.double().cpu().numpy()
    kept = np.array([h.left_score > t_star[h.model] and model_kept[h.model] for h in hyps], bool)
    boxes = np.stack([np.stack([h.box_left, h.box_right]) for h in hyps])
    q_est, q_mask = _hand_sets(proposer, hyps)
    verdicts = stereo_verdicts(boxes, q_est, q_mask, gt, assessment)
    location = location_verdicts(boxes, q_est, q_mask, gt, assessment)
    hoe = location_hoe(boxes, q_est, q_mask, gt, assessment)
    records = [MatchRecord(r, k, h.model, h.group, h.left_score, h.right_score, h.score, float(t_star[h.model]),
                           int(kp), int(x), int(loc), int(model_kept[h.model]), float(kappa[h.model]), float(e),
                           float(h.rotation_deg), int(sh), *map(float, b.reshape(-1)))
               for k, (h, kp, x, loc, e, sh, b) in enumerate(zip(hyps, kept, verdicts, location, hoe, seed_hit, boxes,
                                                                 strict=True))]
    return records, kept, verdicts, boxes, (q_est, q_mask), location


def evaluate_view(proposer, d, gt, r: int, rng, draws: int, disparity, assessment: AssessmentConfig,
                  group: str, within: bool = True, background: bool = True, matches: str = "kept",
                  images=None) -> ViewOutcome:
    """One test view: its ranked stereo hypotheses assessed (Top N), and the random baselines of its top 1;
    ``group`` is the view's grasp type as the bank names them (``category/label`` or a learned type);
    ``within``: only the view's category's models (match-within-class), else every model (match-against-all,
    seed Figs. 8.58-8.59); ``background``: grey out what the triplet's background images explain, else match the
    view as a robot facing a new scene sees it (no background image); ``matches``: ``kept`` ranks and records
    the hypotheses of the models whose score passes their t* (the seed's evaluation), ``all`` also matches and
    records, assessed, those below it (:attr:`ViewOutcome.matches`: every hypothesis with its scores, t*, kept
    flag and verdict), so that curves over a uniform threshold come from the records alone; the Top N of both
    are the same (the same models are matched in the same batches). With a proposer of every learned model
    (``GraspProposer(only_kept=False)``) the Top N still ranks only the models that passed both filters; the
    records hold the others too, with each model's kappa and ``model_kept``. That Top N can differ from the
    kept-only run's on a rare view: a model's Hough seeds do not depend on the models beside it, but float32
    rounds differently in another batch (1 of 408 views of the main job's fold 0). ``images``: the data set
    the view's images are read from (default ``d``; see :func:`test_image_source`)."""
    hyps, found, seconds = _hypotheses(proposer, d if images is None else images, r, within, background, matches)
    out = ViewOutcome({"row": r, "sample_id": str(d.sample_id[r]), "category": str(d.category[r]), "group": group,
                       "hypotheses": 0, "seconds": round(seconds, 4), **view_direction(d, r),
                       **seed_hits(proposer, found, gt)})
    if not hyps:
        return out
    out.matches, kept, verdicts, boxes, (q_est, q_mask), location = _assessed(
        proposer, hyps, r, gt, assessment, _hypothesis_seed_hits(found, hyps, gt))
    out.record["hypotheses"] = int(kept.sum())
    hyps, v, loc = [h for h, kp in zip(hyps, kept, strict=True) if kp], verdicts[kept], location[kept]
    if not hyps:
        return out
    for name, n in zip(TOP, (1, 2, 3, len(hyps)), strict=True):
        out.record[name] = top_n(v, n)
    out.record["location_any"], out.record["top1_location"] = int((loc == CORRECT).any()), int(loc[0] == CORRECT)
    out.top = [Detection(h.box_left.tolist(), h.group, int(x), None if h.outline_left is None
                         else h.outline_left.tolist()) for h, x in zip(hyps[:5], v[:5], strict=True)]
    out.record["top1_group"] = hyps[0].group
    W, H = d.camera.image_size
    out.record.update(random_baselines(boxes[kept][0], (q_est[kept], q_mask[kept]), gt, (W, H), disparity, draws,
                                       rng, assessment))
    return out


def _hypothesis_seed_hits(found, hyps: list, gt) -> np.ndarray:
    """(H,) whether the seed each hypothesis's left match came from put its region box on a grasp region."""
    truth = np.asarray(gt.box, float)[:, 0]
    truth = truth[np.isfinite(truth).all(-1)]
    if found is None or not len(truth) or not hyps:
        return np.zeros(len(hyps), bool)
    row = {int(i): k for k, i in enumerate(found.ids.tolist())}
    return box_hits(found.seed_box.numpy()[[row[h.model] for h in hyps]], truth)


def log_outcomes(writer, outcomes: list[ViewOutcome]) -> dict[str, float]:
    """The views' outcomes averaged over the views, as the run's headline scalars (``evaluate/top1_correct``,
    ``evaluate/top1_matched`` (the views with a hypothesis), ``evaluate/hypotheses``, ``evaluate/seconds_per_view``);
    returns them."""
    recs = [o.record for o in outcomes]
    means = {"top1_correct": float(np.mean([r.get("top1") == CORRECT for r in recs])),
             "top1_matched": float(np.mean(["top1" in r for r in recs])),
             "hypotheses": float(np.mean([r["hypotheses"] for r in recs])),
             "seconds_per_view": float(np.mean([r["seconds"] for r in recs]))} if recs else {}
    for name, value in means.items():
        writer.add_scalar(f"evaluate/{name}", value, 0)
    return means


def category_metrics(per_image: list[dict]) -> dict:
    """Per category: the measures of each Top N, and each baseline's expected precision over the matched views."""
    by_cat: dict = {}
    for rec in per_image:
        by_cat.setdefault(rec["category"], []).append(rec)
    out = {}
    for cat, recs in sorted(by_cat.items()):
        m = {name: detection_measures([r.get(name) for r in recs]) for name in TOP}
        matched = [r for r in recs if "top1" in r]
        for b in BASELINES:
            vals = [r[b] for r in matched if r.get(b) == r.get(b)]
            m[b] = {"precision": float(np.mean(vals)) if vals else float("nan")}
        out[cat] = m
    return out


def evaluate_settings(cfg) -> tuple[EvaluateSettings, AssessmentConfig, ProposerConfig]:
    """``evaluate.*``, ``evaluate.proposer.*`` and ``assessment.*`` as their records; a bad value is one
    :class:`~graspnet_affordance.errors.UserError` naming the key."""
    node = plain(cfg.get("evaluate") or {})
    proposer = node.pop("proposer", None)
    return (record_or_error(EvaluateSettings, node, "evaluate"),
            record_or_error(AssessmentConfig, cfg.get("assessment"), "assessment"),
            record_or_error(ProposerConfig, proposer, "evaluate.proposer"))


def box_sources(dm, k: int, row: int) -> dict:
    """Where test view ``k``'s ground-truth boxes (data-set row ``row``) come from: ``gt_types`` the grasp types
    with a box in both images (``;``-joined), ``gt_own`` those whose box is the view's own grasp region (its
    demonstrated grasp, extracted from its images); the others are synthesised from an aspect neighbour
    (seed §4.3; Fig. 8.60 compares the two)."""
    box = np.asarray(dm.gt_boxes[k])  # (G, 2, 4)
    has = np.isfinite(box).all(-1).all(-1)
    own = np.asarray(dm.region_boxes[row], float)  # (2, 4), NaN where the view's region was not found
    mine = has & np.isfinite(own).all() & (box == own[None]).all(-1).all(-1)
    names = [str(v) for v in dm.vocabulary]
    return {"gt_types": ";".join(v for v, h in zip(names, has, strict=True) if h),
            "gt_own": ";".join(v for v, h in zip(names, mine, strict=True) if h)}


def test_image_source(d, test_images: str):
    """The data set the test views' images are read from: ``d``, or with ``evaluate.test_images`` that directory's
    data set, which must hold ``d``'s samples (:func:`~graspnet_affordance.data.format.sample_mismatch`)."""
    if not test_images:
        return d
    root = Path(test_images)
    if not (root / "dataset.yaml").is_file():
        raise UserError(f"evaluate.test_images={test_images}: no data set there (no dataset.yaml)")
    other = read_dataset(root)
    why = sample_mismatch(d, other)
    if why is not None:
        raise UserError(f"evaluate.test_images={test_images}: not this data set's samples recorded again: {why}")
    return other


def run_evaluate(ctx: RunContext) -> dict:
    """Assess the bank on the test object's images; returns the metrics (also in done.json)."""
    from graspnet_affordance.detection.images import ImageDataModule
    from graspnet_affordance.proposer import GraspProposer
    from graspnet_affordance.tasks.visual_learning import STAGE as VL
    from graspnet_affordance.tasks.visual_learning import grasp_groups, object_split

    started = time.time()
    ev, assessment, proposer_config = evaluate_settings(ctx.cfg)
    d = ctx.dataset()
    images = test_image_source(d, ev.test_images)
    split = object_split(d, int(ctx.cfg.data.test_object))
    proposer = GraspProposer.from_run(ctx.stage_dir(VL).parent, camera=d.camera, config=proposer_config,
                                      device=ctx.device, only_kept=ev.models == "kept", detection=ev.detection)
    # The grasp types the bank was learned with (older banks: the data set's labels).
    mode = load_json(ctx.stage_dir(VL) / "bank.json", VL).get("grasp_types", "labels")
    groups, _ = grasp_groups(ctx, d, mode)
    dm = ImageDataModule(d, groups=groups, workers=min(8, os.cpu_count() or 1),
                         orientation_free=assessment.orientation_free, progress=bool(ctx.cfg.progress))
    dm.setup()
    index = {int(r): k for k, r in enumerate(dm.test_rows)}
    rng = np.random.default_rng(int(ctx.cfg.seed))
    disparity = stereo_disparity_range(d)
    if disparity is None:
        if proposer.config.stereo == "joint":
            raise UserError("evaluate.proposer.stereo=joint pairs hypotheses along horizontal epipolar lines: the "
                            "data set's rig is not rectified (use evaluate.proposer.stereo=independent)")
        log.warning("evaluate: the rig is not rectified; no random-boxes-with-stereo baseline")
    names = dm.vocabulary[dm.group_index]

    def view(r: int) -> ViewOutcome:
        out = evaluate_view(proposer, d, dm.ground_truth(index[r]), r, rng, ev.draws, disparity, assessment,
                            str(names[r]), ev.match == "within", ev.background, ev.matches, images)
        out.record.update(box_sources(dm, index[r], r))
        return out

    views = test_views(d, dm, split, ev.max_images, ev.categories)
    bar = progress(None, "evaluate: test views", bool(ctx.cfg.progress), total=len(views))
    outcomes = []
    for r in views:  # in order: the baselines' draws come from one generator
        outcomes.append(view(r))
        bar.update(1)
    bar.close()
    log_outcomes(ctx.writer, outcomes)
    per_image = [o.record for o in outcomes]
    metrics = {"split": split.to_dict(), "settings": {"evaluate": {**asdict(ev), "categories": list(ev.categories)},
                                            "assessment": asdict(assessment), "proposer": asdict(proposer.config),
                                            "hypotheses": proposer.detection.hypotheses},
               "images": len(per_image), "categories": category_metrics(per_image),
               "seconds_per_view": float(np.mean([r["seconds"] for r in per_image])) if per_image else float("nan")}
    matched = [m["top1"]["precision"] for m in metrics["categories"].values() if m["top1"]["tp"] + m["top1"]["fp"]]
    metrics["mean_top1_precision"] = float(np.mean(matched)) if matched else float("nan")
    metrics["waterfall"] = waterfall(per_image)
    metrics["hand_orientation"] = hand_orientation_record(outcomes)
    _write(ctx, metrics, outcomes)
    _detection_figures(ctx, images, dm, index, outcomes)
    log.info("evaluate: %d images, report %s", len(per_image), ctx.run_dir / STAGE / "report.md")
    ctx.mark_done(STAGE, {"images": len(per_image), "mean_top1_precision": metrics["mean_top1_precision"]}, started)
    return metrics


def _write(ctx: RunContext, metrics: dict, outcomes: list[ViewOutcome]) -> None:
    from graspnet_affordance import plots

    out = ctx.run_dir / STAGE
    columns = ["row", "sample_id", "category", "group", "hypotheses", "top1_group", *TOP, *BASELINES, "seconds",
               "view_elevation_deg", "view_azimuth_deg", "gt_types", "gt_own", "seed_hit", "kept_seed_hit",
               "location_any", "top1_location"]
    atomic_write_text(out / "images.csv", _csv_text(columns, [o.record for o in outcomes]))
    atomic_write_text(out / "matches.csv", _csv_text(MATCH_FIELDS, [asdict(m) for o in outcomes for m in o.matches]))
    atomic_write_json(out / "metrics.json", metrics)
    report = _report(metrics)
    atomic_write_text(out / "report.md", report)
    fig = plots.precision_figure(metrics["categories"], [*BASELINES, *TOP], BASELINES)
    ctx.writer.add_figure("evaluate/precision", fig, 0, close=False)
    plots.save(fig, out / "precision.png")
    # one chart per measure, a point per category (step: its index in metrics.json's order, named below)
    for k, m in enumerate(metrics["categories"].values()):
        for name in TOP:
            if m[name]["tp"] + m[name]["fp"]:
                ctx.writer.add_scalar(f"evaluate_precision/{name}", m[name]["precision"], k)
        ctx.writer.add_scalar("evaluate_coverage/top1", m["top1"]["coverage"], k)
    ctx.writer.add_text("evaluate/categories", "\n".join(f"    {k}: {c}" for k, c in enumerate(metrics["categories"])))
    ctx.writer.add_text("evaluate/report", report)
    log_waterfall(ctx.writer, metrics["waterfall"])
    plots.save(waterfall_figure(metrics["waterfall"]), out / "waterfall.png")
    hist = metrics["hand_orientation"]
    fig = hoe_figure(hist["kept"], np.asarray(hist["bins"]), metrics["settings"]["assessment"]["hoe_threshold_deg"])
    ctx.writer.add_figure("evaluate/hand_orientation_error", fig, 0, close=False)
    plots.save(fig, out / "hand_orientation.png")


MATCH_FIELDS = [f.name for f in fields(MatchRecord)]


def _csv_text(fields: list[str], rows: list[dict]) -> str:
    buf = io.StringIO()
    wr = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore")
    wr.writeheader()
    wr.writerows(rows)
    return buf.getvalue()


def _detection_figures(ctx: RunContext, d, dm, index: dict, outcomes: list[ViewOutcome]) -> None:
    """Per category, the first test view with matches drawn with its five best (``detections_<category>.png``
    and TensorBoard's images)."""
    from graspnet_affordance import plots

    seen = set()
    for outcome in outcomes:
        rec = outcome.record
        if not outcome.top or rec["category"] in seen:
            continue
        seen.add(rec["category"])
        r = int(rec["row"])
        gt = dm.ground_truth(index[r]).box
        gt = gt[..., 0, :] if gt.ndim == 3 else gt  # the left boxes
        verdict = "top 1 correct" if rec.get("top1") == 0 else "top 1 wrong"
        fig = plots.detections_figure(read_view(d, "img_obj_left", r), [asdict(h) for h in outcome.top], gt,
                                      f"{rec['sample_id']} ({rec['group']}): {verdict}")
        ctx.writer.add_figure(f"evaluate_detections/{rec['category']}", fig, 0, close=False)
        plots.save(fig, ctx.run_dir / STAGE / f"detections_{rec['category']}.png")


def hand_orientation_record(outcomes: list[ViewOutcome]) -> dict:
    """metrics.json's ``hand_orientation``: the hand-orientation errors (degrees) of the kept hypotheses whose boxes
    are right, binned per model grasp type (``kept``; ``top1`` the top-1 ones), and per grasp type the share of
    the top-1 hypotheses right by location that Algorithm 9 also calls right (the orientation test passed)."""
    rows = [m for o in outcomes for m in o.matches if m.kept]
    top = [next(m for m in o.matches if m.kept) for o in outcomes if any(m.kept for m in o.matches)]
    share: dict = {}
    for m in top:
        if m.location == CORRECT:
            n, k = share.get(m.model_group, (0, 0))
            share[m.model_group] = (n + 1, k + int(m.verdict == CORRECT))
    return {"bins": HOE_BINS.tolist(), "kept": hoe_histogram([m.hoe_deg for m in rows], [m.model_group for m in rows]),
            "top1": hoe_histogram([m.hoe_deg for m in top], [m.model_group for m in top]),
            "top1_location_right": {g: {"views": n, "orientation_right": k} for g, (n, k) in sorted(share.items())}}


def _report(metrics: dict) -> str:
    """report.md: the headline table, the waterfall and the orientation test on the top-1 hypotheses placed right."""
    names = [*BASELINES, *TOP]
    lines = ["# Evaluation on the held-out object", "",
             f"Test objects: {', '.join(sorted(o for s in metrics['split'].values() for o in s['test']))}; "
             f"{metrics['images']} stereo views.", "",
             "| category | images | coverage (top 1) | " + " | ".join(f"precision {n}" for n in names) +
             " | success (top 1) |", "|---" * (len(names) + 4) + "|"]
    fmt = lambda v: "-" if v != v else f"{v:.2f}"  # noqa: E731
    for c, m in metrics["categories"].items():
        lines.append(f"| {c} | {m['top1']['images']} | {fmt(m['top1']['coverage'])} | "
                     + " | ".join(fmt(m[n]["precision"]) for n in names) + f" | {fmt(m['top1']['success'])} |")
    lines += ["", "Precision = TP / (TP + FP) over the images with a match above its model threshold; the random "
              "baselines replace the top-1 match's hand orientation or boxes (seed §8.3).", "",
              waterfall_markdown(metrics["waterfall"]), ""]
    right = metrics["hand_orientation"]["top1_location_right"]
    n, k = sum(v["views"] for v in right.values()), sum(v["orientation_right"] for v in right.values())
    lines += [f"Top-1 hypotheses right by location whose hand orientation passes too: {k} of {n}"
              + (f" ({100 * k / n:.0f} %)" if n else "") + "; per model grasp type: "
              + ", ".join(f"{g} {v['orientation_right']}/{v['views']}" for g, v in right.items()), ""]
    return "\n".join(lines) + "\n"


__all__ = ["run_evaluate", "evaluate_view", "category_metrics", "test_views", "STAGE", "TOP", "BASELINES"]
