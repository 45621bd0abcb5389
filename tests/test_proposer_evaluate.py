"""GraspProposer and the Ch. 8 measures: hand-made cases, then the task on a tiny imaged set."""

import csv
import dataclasses
import json
import math
import time

import numpy as np
import pytest
import torch

from graspnet_affordance import geometry as G
from graspnet_affordance.evaluation.assessment import CORRECT, WRONG, girdle_axes, project_to_girdle
from graspnet_affordance.evaluation.measures import detection_measures as _measures
from graspnet_affordance.proposer import mean_orientation


def test_mean_orientation_is_sign_free_and_finds_the_girdle():
    g = torch.Generator().manual_seed(0)
    q0 = G.random_quaternion((), generator=g, dtype=torch.float64)
    noise = G.axis_angle_to_quat(0.05 * torch.randn(50, 3, generator=g, dtype=torch.float64))
    q = G.quat_multiply(noise, q0.expand(50, 4))
    q = q * torch.where(torch.rand(50, 1, generator=g) < 0.5, -1.0, 1.0).double()  # q and -q are one rotation
    mean, _ = mean_orientation(q)
    assert math.degrees(float(G.quat_angle(mean, q0))) < 2.0
    # a girdle: rotations of q0 about one axis by any angle; the two axes span it (zero projection residual)
    axis = torch.tensor([0.3, -0.5, 0.8], dtype=torch.float64)
    phi = torch.rand(40, generator=g, dtype=torch.float64) * 2 * math.pi
    about = G.axis_angle_to_quat(phi[:, None] * axis / axis.norm())
    circle = G.quat_multiply(about, q0.expand(40, 4))
    _, axes = mean_orientation(circle)
    residual = G.quat_angle(circle, project_to_girdle(circle, axes.expand(40, 2, 4)))
    assert float(residual.max()) < 1e-6
    # the same plane as the girdle through q0 about that axis
    ref = girdle_axes(q0, axis)
    overlap = torch.linalg.svdvals(axes @ ref.T)
    torch.testing.assert_close(overlap, torch.ones(2, dtype=torch.float64))
    # masked entries are ignored
    padded = torch.cat([q, torch.tensor([[0.0, 1.0, 0.0, 0.0]], dtype=torch.float64).expand(10, 4)])
    mask = torch.arange(60) < 50
    torch.testing.assert_close(mean_orientation(padded, mask)[0], mean)


def test_measures_of_a_hand_made_list():
    m = _measures([CORRECT, WRONG, None, CORRECT, None])
    assert (m["tp"], m["fp"], m["images"]) == (2, 1, 5)
    assert m["coverage"] == pytest.approx(3 / 5) and m["precision"] == pytest.approx(2 / 3)
    assert m["success"] == pytest.approx(2 / 5)  # Eq. 8.1: coverage x precision = TP / images
    none = _measures([None, None])
    assert none["coverage"] == 0 and math.isnan(none["precision"]) and none["success"] == 0


def test_validation_labels_judge_girdle_types_by_their_circle_and_balls_by_iou():
    # Step II (model filtering) labels matches against the same ground truth as evaluation. A glass-side match
    # whose training hands are the neighbour's hand turned 90 degrees about the glass axis is correct (the
    # grasp is the same); the same turn on a mug handle is wrong; a ball match is correct whatever its
    # orientation. Plain HOE against the neighbour's hand would call the glass match wrong.
    from types import SimpleNamespace

    from graspnet_affordance.detection.images import ImageDataModule
    from graspnet_affordance.evaluation.assessment import GroundTruth, assess_against, assess_matches

    g = torch.Generator().manual_seed(3)
    hand = G.random_quaternion((3,), generator=g, dtype=torch.float64)
    meta = {"objects": {
        "glass_1": {"sensor_in_canonical": {"q": [1.0, 0, 0, 0], "p": [0.0, 0, 0]},
                    "grasp_types": {"side": {"symmetric": True, "axis": [0.0, 0.0, 1.0]}}},
        "ball_1": {"sensor_in_canonical": {"q": [1.0, 0, 0, 0], "p": [0.0, 0, 0]},
                   "grasp_types": {"ball": {"symmetric": False}}},
        "mug_1": {"sensor_in_canonical": {"q": [1.0, 0, 0, 0], "p": [0.0, 0, 0]},
                  "grasp_types": {"handle": {"symmetric": False}}}}}  # fmt: skip
    obj_q = G.axis_angle_to_quat(torch.tensor([[0.3, -0.2, 0.5]] * 3, dtype=torch.float64))
    d = SimpleNamespace(meta={"synthetic": meta}, obj_q=obj_q.numpy(), hand_q=hand.numpy(),
                        object_id=np.array(["glass_1", "ball_1", "mug_1"]),
                        grasp_label=np.array(["side", "ball", "handle"]))
    dm = ImageDataModule(d)
    # what setup() estimates from the poses: the glass side type is symmetric about the object's z
    from graspnet_affordance.vision.type_geometry import TypeGeometry

    dm.geometry = TypeGeometry(np.array([True, False, False]), np.array([[0.0, 0.0, 1.0]] * 3), np.zeros(3, int),
                               np.array([True, False, False]), np.ones(3))
    dm.vocabulary = np.array(["glass/side", "ball/ball", "mug/handle"])
    boxes = np.array([[10.0, 10, 50, 50], [100, 100, 140, 140], [200, 100, 240, 140]])
    dm.gt_boxes = np.repeat(boxes[None, :, None], 2, 2)  # (1 image, 3 types, 2 cameras, 4)
    dm.gt_neighbour = np.array([[[0], [1], [2]]])
    q_cam = G.quat_multiply(obj_q, hand)  # the neighbours' hands in the camera frame
    # the glass axis in the camera frame is R(obj_q) z; turning about it by 90 degrees
    z = G.quat_rotate(obj_q[0], torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    turn = G.axis_angle_to_quat(z * math.pi / 2)
    mug_z = G.quat_rotate(obj_q[2], torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    q_est = torch.stack([G.quat_multiply(turn, q_cam[0]), G.random_quaternion((), generator=g, dtype=torch.float64),
                         G.quat_multiply(G.axis_angle_to_quat(mug_z * math.pi / 2), q_cam[2])])[:, None]
    score = np.zeros(3)
    verdict = assess_against(dm.ground_truth(0), boxes + 1.0, q_est.numpy(), np.ones((3, 1), bool))
    assert verdict.tolist() == [CORRECT, CORRECT, WRONG]
    # evaluation's thresholds pass through: a 90-degree tolerance accepts the turned mug handle
    loose = assess_against(dm.ground_truth(0), boxes + 1.0, q_est.numpy(), np.ones((3, 1), bool),
                           hoe_threshold_deg=100.0)
    assert loose.tolist() == [CORRECT, CORRECT, CORRECT]
    truth = GroundTruth(np.repeat(dm.gt_boxes[0][None, :, 0], 3, 0), np.repeat(q_cam.numpy()[None], 3, 0))
    plain = assess_matches(score, -np.inf, boxes + 1.0, q_est.numpy(), truth)
    assert plain[0] == WRONG  # what step II did before it shared evaluation's ground truth


def test_evaluate_on_a_tiny_imaged_set(tmp_path):
    from test_stage_tasks import config

    from graspnet_affordance.detection import ProposerConfig
    from graspnet_affordance.proposer import GraspProposer
    from graspnet_affordance.tasks import RunContext
    from graspnet_affordance.tasks.evaluate import run_evaluate
    from graspnet_affordance.vision.contact import read_rgb

    overrides = ["data.synthetic.categories=[mug]", "data.synthetic.objects_per_category=3",
                 "data.synthetic.views_per_type=8", "progress=false",
                 "visual_learning.filtering.max_validation_images=8", "visual_learning.learning.min_fragments=2",
                 "visual_learning.filtering.kappa_threshold=-1", "evaluate.draws=5",
                 "visual_learning.learning.part_region=0"]  # parts anywhere: this tiny set learns >= 2 (1 at 2.0)
    cfg = config(overrides)
    ctx = RunContext(cfg, tmp_path)
    import shutil

    from graspnet_affordance.tasks.dataset import run_generate

    run_generate(ctx)  # the data set in the run directory, as the pipeline has it
    ctx._dataset = None
    cfg.data.source, cfg.data.root = "directory", str(tmp_path / "dataset")
    from graspnet_affordance.tasks.pipeline import headline_metrics, log_hparams, run_stage

    run_stage(ctx, "categorize")  # runs the proto-grasps first (visual learning needs neither on a labelled set)
    metrics = run_stage(ctx, "evaluate")  # runs visual learning first

    log_hparams(ctx)
    ctx.close()
    # TensorBoard, read back with its own event reader: EM curves, Rand indices, PR curves, detections, hparams
    from tensorboard.backend.event_processing.event_multiplexer import EventMultiplexer

    mux = EventMultiplexer(size_guidance={"tensors": 0, "scalars": 0, "images": 0}).AddRunsFromDirectory(
        str(tmp_path / "tensorboard"))
    mux.Reload()
    scalars = {t for run in mux.Runs() for t in mux.Runs()[run].get("scalars", [])}
    tensors = {t for run in mux.Runs() for t in mux.Runs()[run].get("tensors", [])}
    images = {t for run in mux.Runs() for t in mux.Runs()[run].get("images", [])}
    assert any(t.startswith("protograsps_em/") for t in scalars)
    em = next(t for t in scalars if t.startswith("protograsps_em/"))
    run = next(r for r in mux.Runs() if em in mux.Runs()[r].get("scalars", []))
    curve = [e.value for e in mux.Scalars(run, em)]
    assert len(curve) == cfg.protograsps.steps + 1 and curve[-1] >= curve[0]  # EM does not lose likelihood
    assert "categorize/rand_index" in scalars and "categorize/adjusted_rand_index" in scalars
    assert any(t.startswith("visual_learning_pr/mug/") for t in tensors)
    assert "evaluate_detections/mug" in images
    # the views' outcomes averaged over the views (the run's headline scalars)
    assert list(mux.Runs()) == ["."], mux.Runs()  # one TensorBoard run: the Trainers log where the figures go
    top1 = mux.Scalars(".", "evaluate/top1_correct")
    assert len(top1) == 1
    with open(tmp_path / "evaluate" / "images.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert top1[0].value == pytest.approx(np.mean([r["top1"] == str(CORRECT) for r in rows]), abs=1e-6)
    assert mux.Scalars(".", "evaluate/top1_matched")[0].value == pytest.approx(
        np.mean([r["top1"] != "" for r in rows]), abs=1e-6)
    assert (tmp_path / "evaluate" / "detections_mug.png").is_file()
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader
    from tensorboard.plugins.hparams import plugin_data_pb2

    session = None
    for f in (tmp_path / "tensorboard").glob("events.out.tfevents.*"):
        for event in EventFileLoader(str(f)).Load():
            for v in event.summary.value:
                if v.metadata.plugin_data.plugin_name == "hparams" and v.tag == "_hparams_/session_start_info":
                    session = plugin_data_pb2.HParamsPluginData.FromString(v.metadata.plugin_data.content)
    assert session is not None, "no hparams entry"
    hparams = session.session_start_info.hparams
    assert hparams["data.synthetic.objects_per_category"].number_value == 3
    assert hparams["data.synthetic.categories"].string_value == "['mug']"
    assert not [k for k in hparams if k.startswith("_")]  # a library call: no command-line overrides
    hp = {t for t in scalars if t.startswith("hparams/")}
    expected = headline_metrics(ctx)
    assert {"hparams/categorize/categories_found", "hparams/protograsps/mean_test_log_likelihood",
            "hparams/visual_learning/models_kept", "hparams/evaluate/mean_top1_precision"} <= set(expected)
    assert set(expected) <= hp  # each headline metric is a scalar of the hparams entry
    m = metrics["categories"]["mug"]
    tp = [m[k]["tp"] for k in ("top1", "top2", "top3", "top_all")]
    assert tp == sorted(tp)  # top 1 within top 2 within top 3 within top all
    assert len({m[k]["tp"] + m[k]["fp"] for k in ("top1", "top2", "top3", "top_all")}) == 1
    with open(tmp_path / "evaluate" / "images.csv") as fh:
        assert len(list(csv.DictReader(fh))) == metrics["images"] > 0
    report = (tmp_path / "evaluate" / "report.md").read_text()
    assert "| mug |" in report and "Where the test views are lost" in report
    # the waterfall: in metrics.json, per category and pooled, its counts those of images.csv's columns
    from graspnet_affordance.evaluation.waterfall import POOLED, WATERFALL

    w = metrics["waterfall"]
    assert set(w) == {"mug", POOLED} and w[POOLED] == w["mug"] and w["mug"]["views"] == metrics["images"]
    assert w["mug"]["covered"] == sum(r["hypotheses"] != "0" for r in rows)
    assert w["mug"]["top1_correct"] == m["top1"]["tp"] and w["mug"]["correct_any"] == m["top_all"]["tp"]
    assert w["mug"]["seed_on_region"] == sum(r["seed_hit"] == "1" for r in rows) >= w["mug"]["kept_seed_on_region"]
    assert w["mug"]["location_any"] >= w["mug"]["correct_any"] and w["mug"]["top1_location"] >= w["mug"]["top1_correct"]
    waterfall_tb = mux.Scalars(".", "evaluate/waterfall")
    assert [e.step for e in waterfall_tb] == list(range(len(WATERFALL)))
    assert [e.value for e in waterfall_tb] == [w[POOLED][r] for r in WATERFALL]
    assert "evaluate/waterfall_figure" in images and "evaluate/hand_orientation_error" in images
    assert all((tmp_path / "evaluate" / f).is_file() for f in ("waterfall.png", "hand_orientation.png"))
    # the grasp types with a ground-truth box in each view and those whose box is the view's own region: at most
    # its demonstrated type, where its region was found (else a neighbour's box, or none); the others synthesised
    d = ctx.dataset()
    have = [set(filter(None, r["gt_types"].split(";"))) for r in rows]
    own = [set(filter(None, r["gt_own"].split(";"))) for r in rows]
    assert all(o <= {r["group"]} and o <= h <= {"mug/handle", "mug/top"} for r, h, o in zip(rows, have, own,
                                                                                             strict=True))
    assert any(o for o in own) and any(h - o for h, o in zip(have, own, strict=True))
    # own: the box the data set's grasp-region record gives for the view (grasp_regions.csv through format v1)
    from graspnet_affordance.detection.images import ImageDataModule

    dmr = ImageDataModule(d)
    dmr.setup()
    for r, o in zip(rows, own, strict=True):
        assert bool(o) == bool(np.isfinite(dmr.region_boxes[int(r["row"])]).all()), r
    assert json.loads((tmp_path / "evaluate" / "done.json").read_text())["images"] == metrics["images"]
    # evaluate.matches=all on the same bank (from_run): every model's match recorded, the same Top N and baselines
    cfg.from_run, cfg.evaluate.matches = str(tmp_path), "all"
    ctx_all = RunContext(cfg, tmp_path / "all")
    run_evaluate(ctx_all)
    ctx_all.close()
    with open(tmp_path / "all" / "evaluate" / "images.csv") as fh:
        rows_all = list(csv.DictReader(fh))
    same = [k for k in rows[0] if k != "seconds"]
    assert [{k: r[k] for k in same} for r in rows_all] == [{k: r[k] for k in same} for r in rows]
    with open(tmp_path / "evaluate" / "matches.csv") as fh:
        kept_only = list(csv.DictReader(fh))
    with open(tmp_path / "all" / "evaluate" / "matches.csv") as fh:
        every = list(csv.DictReader(fh))
    assert all(m["kept"] == "1" for m in kept_only) and len(kept_only) == sum(int(r["hypotheses"]) for r in rows)
    # the kept hypotheses are the kept-only run's; their ranks count the view's hypotheses below t* too (joint
    # stereo ranks by the pair's score, so one below its t* can rank first), in the same order
    kept_all = [m for m in every if m["kept"] == "1"]
    unranked = [[{k: v for k, v in m.items() if k != "rank"} for m in ms] for ms in (kept_all, kept_only)]
    assert len(every) >= len(kept_only) and unranked[0] == unranked[1]
    for view in {m["row"] for m in kept_only}:
        ranks = [[int(m["rank"]) for m in ms if m["row"] == view] for ms in (kept_all, kept_only)]
        assert ranks[1] == list(range(len(ranks[1]))) and ranks[0] == sorted(ranks[0])
    assert all((float(m["left_score"]) > float(m["threshold"])) == (m["kept"] == "1") for m in every)
    # the curve's rule (the best-ranked match above the threshold) on the margins over each model's t*, at 0, is
    # the evaluation's Top 1 (a - b > 0 exactly when a > b in IEEE arithmetic)
    from graspnet_affordance.evaluation.measures import threshold_curve

    at_t_star = threshold_curve(np.array([int(m["row"]) for m in every]), np.array([int(m["rank"]) for m in every]),
                                np.array([float(m["left_score"]) - float(m["threshold"]) for m in every]),
                                np.array([int(m["verdict"]) for m in every]), len(rows), np.array([0.0]))
    top1 = metrics["categories"]["mug"]["top1"]
    assert (int(at_t_star["tp"][0]), int(at_t_star["fp"][0])) == (top1["tp"], top1["fp"])
    # the boxes alone: correct whenever Algorithm 9 is (it adds the orientation test), never invalid otherwise
    assert all(m["location"] == "0" for m in every if m["verdict"] == "0")
    assert all((m["location"] == "2") == (m["verdict"] == "2") for m in every)
    # evaluate.models=all: every learned model matched too. With the first model marked as not kept (the bank
    # rewritten), the Top N and the kept models' records equal those of models=kept; every record carries its
    # model's kappa and kept flag
    from graspnet_affordance.detection import ShapeModelBank

    bank = ShapeModelBank.load(tmp_path / "visual_learning" / "bank.pt")
    assert len(bank) >= 2
    kept = bank.kept.clone()
    kept[0] = False
    ctx_u = RunContext(cfg, tmp_path / "unkept")  # a finished visual-learning stage with that bank
    (tmp_path / "unkept" / "visual_learning").mkdir(parents=True)
    bank.with_filters(bank.kept_energy, bank.threshold, bank.kappa, kept).save(
        tmp_path / "unkept" / "visual_learning" / "bank.pt")
    shutil.copy(tmp_path / "visual_learning" / "bank.json", tmp_path / "unkept" / "visual_learning")
    ctx_u.mark_done("visual_learning", {}, time.time())
    ctx_u.close()
    cfg.from_run = str(tmp_path / "unkept")
    out = {}
    for models in ("kept", "all"):
        cfg.evaluate.models = models
        ctx_m = RunContext(cfg, tmp_path / f"models_{models}")
        run_evaluate(ctx_m)
        ctx_m.close()
        with open(tmp_path / f"models_{models}" / "evaluate" / "images.csv") as fh:
            views = [{k: r[k] for k in same} for r in csv.DictReader(fh)]
        with open(tmp_path / f"models_{models}" / "evaluate" / "matches.csv") as fh:
            out[models] = views, list(csv.DictReader(fh))
    assert out["all"][0] == out["kept"][0]
    subset, everyone = out["kept"][1], out["all"][1]
    assert len(everyone) > len(subset) and any(m["model"] == "0" for m in everyone)
    kept_ids = torch.nonzero(kept).flatten().tolist()  # models=kept numbers its models among the kept ones
    # scores: another batch of models rounds differently in every TPS-RPM iteration (float32, BLAS blocking by
    # batch size), and the annealing amplifies it; 1e3 eps of float32 relative bounds that with room (seen: 7 eps)
    scores = ("left_score", "right_score", "score", "rotation_deg", "hoe_deg",
              *(f"{s}_{c}" for s in ("left", "right") for c in ("x0", "y0", "x1", "y1")))
    strip = lambda m: {k: v for k, v in m.items() if k not in ("rank", "model", *scores)}  # noqa: E731
    mine = [m for m in everyone if m["model_kept"] == "1"]
    assert [strip(m) for m in mine] == [strip(m) for m in subset]
    eps = float(torch.finfo(torch.float32).eps)
    for a, b in zip(mine, subset, strict=True):
        for k in scores:  # boxes in pixels: the same round-off on a few hundred
            tol = 1e3 * eps * (300 if k[-2:] in ("x0", "y0", "x1", "y1") else 1)
            assert float(a[k]) == pytest.approx(float(b[k]), rel=1e3 * eps, abs=tol, nan_ok=True)
    assert [kept_ids[int(m["model"])] for m in subset] == [int(m["model"]) for m in mine]
    for m in everyone:
        i = int(m["model"])
        assert float(m["kappa"]) == pytest.approx(float(bank.kappa[i]), nan_ok=True)
        assert (m["model_kept"] == "1") == bool(kept[i])
        assert m["kept"] == "0" or (m["model_kept"] == "1" and float(m["left_score"]) > float(m["threshold"]))
    # the view's aspect: the camera seen from the object frame, recomputed with scipy
    from scipy.spatial.transform import Rotation

    d = ctx.dataset()
    r0 = int(rows[0]["row"])
    cam = -Rotation.from_quat(d.obj_q[r0], scalar_first=True).inv().apply(d.obj_p[r0])
    cam /= np.linalg.norm(cam)
    assert float(rows[0]["view_elevation_deg"]) == pytest.approx(np.degrees(np.arcsin(cam[2])), abs=1e-3)
    assert float(rows[0]["view_azimuth_deg"]) == pytest.approx(np.degrees(np.arctan2(cam[1], cam[0])), abs=1e-3)
    # the proposer from the run: ranked, and its 3-D locations reproject onto the two box centres (independent
    # stereo: the right image matched from the left match, and only for the models above the threshold)
    proposer = GraspProposer.from_run(tmp_path, only_kept=False, config=ProposerConfig(stereo="independent"))
    d = ctx.dataset()
    r = int(np.flatnonzero(d.images["img_obj_left"] != "")[0])
    img = {s: read_rgb(d.root / d.images[f"img_{k}_{s}"][r]) for s in ("left", "right") for k in ("obj",)}
    bg = {s: read_rgb(d.root / d.images[f"img_bg_{s}"][r]) for s in ("left", "right")}
    hyps = proposer.propose(img["left"], img["right"], bg["left"], bg["right"], category="mug", threshold=-1e9)
    assert hyps and [h.score for h in hyps] == sorted((h.score for h in hyps), reverse=True)
    P = torch.as_tensor(np.stack([d.camera.P_left, d.camera.P_right]))
    located = [h for h in hyps if h.location is not None]
    assert located, "no hypothesis passed the stereo check"
    for h in hyps:
        assert abs(np.linalg.norm(h.orientation) - 1) < 1e-9
        if h.location is None:
            continue
        for k, box in enumerate((h.box_left, h.box_right)):
            px = G.project(P[k], torch.as_tensor(h.location)).numpy()
            centre = (box[:2] + box[2:]) / 2
            assert np.abs(px - centre).max() <= 6.0  # the epipolar tolerance
    # the right image is matched only for the models above the threshold (propose keeps no other)
    args = (img["left"], img["right"], bg["left"], bg["right"], "mug")
    ids, every, box_every = proposer.match(*args)[:3]
    finite = torch.sort(every[:, 0][torch.isfinite(every[:, 0])]).values
    assert len(finite) >= 1 and len(every) >= 2
    cut = float((finite[-1] + finite[-2]) / 2) if len(finite) >= 2 else float(finite[-1]) - 1.0  # between two
    _, some, box_some = proposer.match(*args, threshold=cut)[:3]
    above = every[:, 0] > cut
    assert above.any() and (~above).any()
    torch.testing.assert_close(some[:, 0], every[:, 0])
    # (a smaller batch pads less: float32 round-off, which the annealing amplifies a little; most on poor
    # matches: 1.2e-3 relative on a right-image score of -114, measured)
    torch.testing.assert_close(some[above], every[above], rtol=3e-3, atol=1e-3)
    torch.testing.assert_close(box_some[above], box_every[above], rtol=1e-3, atol=0.5)
    assert torch.isinf(some[~above, 1]).all() and torch.isnan(box_some[~above, 1]).all()
    with pytest.raises(ValueError, match="threshold"):
        proposer.match(*args, threshold="best")
    with pytest.raises(ValueError, match="no shape models"):
        proposer.propose(img["left"], img["right"], category="teapot")
    shutil.rmtree(tmp_path / "dataset")


@pytest.mark.slow
def test_learned_grasp_types_on_a_set_without_labels_or_generator_metadata(tmp_path):
    """The visual stages and the evaluation on a directory data set that has neither grasp labels nor the
    generator's block: the grasp types are the unified models' (visual_learning.grasp_types=auto)."""
    import shutil

    import yaml
    from test_stage_tasks import config

    from graspnet_affordance.tasks import RunContext
    from graspnet_affordance.tasks.dataset import run_generate

    small = ["data.synthetic.categories=[mug]", "data.synthetic.objects_per_category=3",
             "data.synthetic.views_per_type=8", "data.synthetic.samples_per_type=60", "progress=false",
             "protograsps.restarts=8", "protograsps.max_components=4", "protograsps.figures=false",
             "categorize.n_starts=8", "categorize.steps=20", "visual_learning.figures=false",
             "visual_learning.filtering.max_validation_images=4", "visual_learning.learning.min_fragments=1",
             "visual_learning.filtering.kappa_threshold=-1", "evaluate.draws=2"]
    gen = RunContext(config(small), tmp_path / "gen")
    run_generate(gen)
    gen.close()
    root = tmp_path / "own"
    shutil.copytree(tmp_path / "gen" / "dataset", root)
    meta = yaml.safe_load((root / "dataset.yaml").read_text())
    meta.pop("synthetic")
    (root / "dataset.yaml").write_text(yaml.safe_dump(meta))
    with open(root / "samples.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    with open(root / "samples.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, [k for k in rows[0] if k != "grasp_label"], lineterminator="\n", extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    ctx = RunContext(config([*small, "data=directory", f"data.root={root}"]), tmp_path / "run")
    assert ctx.dataset().grasp_label is None
    from graspnet_affordance.tasks.pipeline import run_stage

    metrics = run_stage(ctx, "evaluate")  # runs protograsps, categorize and visual learning first
    ctx.close()
    bank = json.loads((tmp_path / "run" / "visual_learning" / "bank.json").read_text())
    assert bank["grasp_types"] == "learned"
    assert bank["per_grasp_type"] and all(g.startswith("mug/type0.") for g in bank["per_grasp_type"])
    with open(tmp_path / "run" / "evaluate" / "images.csv") as fh:
        views = list(csv.DictReader(fh))
    assert len(views) == metrics["images"] > 0 and all(v["group"].startswith("mug/type0.") for v in views)
    assert "mug" in metrics["categories"]


@pytest.mark.slow
def test_sliding_window_seeds_and_joint_stereo_through_the_cli_settings(tmp_path):
    """visual_learning.detection.hypotheses=window learns one window classifier per model and step II picks
    its thresholds under those seeds; evaluate.proposer.stereo=joint matches the test views by Algorithm 8."""
    from test_stage_tasks import config

    from graspnet_affordance.detection import ProposerConfig, ShapeModelBank
    from graspnet_affordance.proposer import GraspProposer
    from graspnet_affordance.tasks import RunContext
    from graspnet_affordance.tasks.dataset import run_generate
    from graspnet_affordance.vision.contact import read_rgb

    cfg = config(["data.synthetic.categories=[mug,glass]", "data.synthetic.objects_per_category=3",
                  "data.synthetic.views_per_type=6", "progress=false", "visual_learning.figures=false",
                  "visual_learning.filtering.max_validation_images=6", "visual_learning.learning.min_fragments=2",
                  "visual_learning.filtering.kappa_threshold=-1", "evaluate.draws=2", "evaluate.max_images=6",
                  "visual_learning.learning.part_region=0", "visual_learning.detection.hypotheses=window",
                  "visual_learning.windows.negative_images=20", "evaluate.proposer.stereo=joint"])
    ctx = RunContext(cfg, tmp_path)
    run_generate(ctx)
    ctx._dataset = None
    cfg.data.source, cfg.data.root = "directory", str(tmp_path / "dataset")
    from graspnet_affordance.tasks.pipeline import run_stage

    metrics = run_stage(ctx, "evaluate")  # runs visual learning first
    ctx.close()
    assert metrics["settings"]["hypotheses"] == "window" and metrics["settings"]["proposer"]["stereo"] == "joint"
    assert metrics["images"] > 0 and metrics["seconds_per_view"] > 0
    bank = ShapeModelBank.load(tmp_path / "visual_learning" / "bank.pt")
    assert bank.detection.hypotheses == "window" and bank.windows is not None and len(bank.windows) == len(bank)
    assert bool(torch.isfinite(bank.threshold).any())  # step II ran with the window seeds
    with open(tmp_path / "evaluate" / "images.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == metrics["images"] and all(float(r["seconds"]) > 0 for r in rows)
    # the proposer ranks joint matches by the pair's score (left + right - Wepi x epipolar error)
    d = ctx.dataset()
    proposer = GraspProposer.from_run(tmp_path, only_kept=False, config=ProposerConfig(stereo="joint"))
    r = int(np.flatnonzero((d.images["img_obj_left"] != "") & (d.category == "mug"))[0])
    img = {s: read_rgb(d.root / d.images[f"img_obj_{s}"][r]) for s in ("left", "right")}
    bg = {s: read_rgb(d.root / d.images[f"img_bg_{s}"][r]) for s in ("left", "right")}
    hyps = proposer.propose(img["left"], img["right"], bg["left"], bg["right"], category="mug", threshold=-1e9)
    assert hyps and [h.score for h in hyps] == sorted((h.score for h in hyps), reverse=True)
    for h in hyps:  # the pair's score is at most the two images' (the epipolar term only subtracts)
        assert h.score <= h.left_score + h.right_score + 1e-4 * (1 + abs(h.left_score + h.right_score))
    assert any(h.box_right is not None for h in hyps)
    with pytest.raises(ValueError, match="rectified rig"):
        GraspProposer(proposer.bank, None, ProposerConfig(stereo="joint")).propose(img["left"], img["right"],
                                                                                    category="mug")
    # auto (the default): joint on a rectified rig, independent without one
    auto = GraspProposer.from_run(tmp_path, only_kept=False, config=ProposerConfig(stereo="auto"))
    again = auto.propose(img["left"], img["right"], bg["left"], bg["right"], category="mug", threshold=-1e9)
    assert [(h.group, h.score) for h in again] == [(h.group, h.score) for h in hyps]
    rigless = [GraspProposer(proposer.bank, None, ProposerConfig(stereo=m)).propose(img["left"], img["right"],
                                                                                    category="mug", threshold=-1e9)
               for m in ("auto", "independent")]
    assert [(h.group, h.score) for h in rigless[0]] == [(h.group, h.score) for h in rigless[1]]


def test_evaluate_view_matches_within_the_category_or_against_all(monkeypatch):
    from types import SimpleNamespace

    import graspnet_affordance.tasks.evaluate as ev
    from graspnet_affordance.detection import AssessmentConfig
    from graspnet_affordance.proposer import Proposals

    monkeypatch.setattr(ev, "read_view", lambda d, col, r: np.zeros((4, 4, 3), np.uint8))
    calls, backgrounds = [], []

    thresholds = []

    class Proposer:
        categories = ["mug"]
        bank = SimpleNamespace(threshold=torch.zeros(3), kept=torch.ones(3, dtype=torch.bool), kappa=torch.ones(3))
        detection = SimpleNamespace(torch_dtype=torch.float32)

        def __len__(self):
            return 3

        def proposals(self, *images, category=None, threshold=None):
            calls.append((len(images), category))
            backgrounds.append(images[2:])
            thresholds.append(threshold)
            return Proposals([], None)

    d = SimpleNamespace(category=np.array(["glass", "mug"]), sample_id=np.array(["s0", "s1"]), obj_p=None, obj_q=None)
    args = (None, None, 1, None, AssessmentConfig())
    rec = ev.evaluate_view(Proposer(), d, None, 0, *args[1:], "glass/side")
    # within its class: the glass has no models, no match
    assert calls == [] and rec.record["hypotheses"] == 0 and rec.matches == []
    ev.evaluate_view(Proposer(), d, None, 1, *args[1:], "mug/handle")
    ev.evaluate_view(Proposer(), d, None, 0, *args[1:], "glass/side", within=False)
    assert calls == [(4, "mug"), (4, None)]  # the mug's models; then every model for the glass view
    assert all(b is not None for pair in backgrounds for b in pair)
    ev.evaluate_view(Proposer(), d, None, 1, *args[1:], "mug/handle", background=False)
    assert backgrounds[-1] == (None, None)  # matched as a new scene: no background image
    ev.evaluate_view(Proposer(), d, None, 1, *args[1:], "mug/handle", matches="all")
    assert thresholds == [None, None, None, -np.inf]  # each model's t*; every match for matches=all


def test_the_detection_figure_zooms_on_the_boxes_and_survives_wild_ones():
    import warnings

    from graspnet_affordance import plots

    img = np.zeros((240, 320, 3), np.uint8)
    outline = [[152.0, 101.0], [160.0, 110.0], [np.nan, 1.0], [168.0, 118.0]]  # a NaN point is left out
    hyps = [{"box": [150.0, 100.0, 170.0, 120.0], "group": "mug/handle", "verdict": 0, "outline": outline},
            {"box": [1e30, -1e30, 2e30, 5.0], "group": "mug/top", "verdict": 1},  # a diverged match
            {"box": [np.nan, 0.0, 1.0, 1.0], "group": "mug/top", "verdict": 2}]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fig = plots.detections_figure(img, hyps, np.array([[np.nan] * 4, [155.0, 105.0, 175.0, 125.0]]), "t")
        fig.canvas.draw()
    ax = fig.axes[0]
    (dots,) = ax.collections  # the warped model points of the one hypothesis with an outline
    np.testing.assert_array_equal(dots.get_offsets(), np.array(outline)[[0, 1, 3]])
    # 40 px around the finite boxes (clipped to the image), at least 160 x 120 px
    assert ax.get_xlim() == pytest.approx((82.5, 242.5)) and ax.get_ylim() == pytest.approx((172.5, 52.5))
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_test_views_of_named_categories():
    """evaluate.categories: only those categories' test views (the rows with a ground-truth box), in the
    data set's order; an unknown name is a UserError that lists the known ones."""
    from types import SimpleNamespace

    from graspnet_affordance.errors import UserError
    from graspnet_affordance.tasks.evaluate import test_views

    nan = np.full(4, np.nan)
    d = SimpleNamespace(object_id=np.array(["b0", "m0", "b1", "m0", "b0", "g0"]))
    boxes = np.ones((6, 2, 4))
    boxes[3] = nan  # m0's second view has no ground truth
    dm = SimpleNamespace(test_rows=np.arange(6), gt_boxes=boxes[:, None])  # (views, G=1, 2, 4)
    from graspnet_affordance.data.folds import ObjectRoles, ObjectSplit

    split = ObjectSplit({c: ObjectRoles((o,), (), ()) for c, o in (("ball", "b0"), ("mug", "m0"), ("glass", "g0"))})
    assert test_views(d, dm, split, 0) == [0, 1, 4, 5]
    assert test_views(d, dm, split, 0, ["ball"]) == [0, 4]
    assert test_views(d, dm, split, 0, ["mug", "glass"]) == [1, 5]
    assert test_views(d, dm, split, 1, ["ball"]) == [0]
    with pytest.raises(UserError, match=r"\['bowl'\] not among .*'ball', 'glass', 'mug'"):
        test_views(d, dm, split, 0, ["bowl", "ball"])


@pytest.mark.parametrize("mode", ["match", "model", "mean"])
def test_proposals_turn_the_hands_by_the_matchs_in_image_rotation(monkeypatch, mode):
    """The proposer packages a match whose affine part turns the model by 25 degrees in the image: with
    ``hand_orientation=match`` its hand set and orientation are the training ones turned about the camera's z axis
    (scipy's rotations as the reference), with ``model`` they are the training ones, with ``mean`` their mean
    alone; the matches it returns carry the seeds and the affine part."""
    import sys
    from pathlib import Path

    from scipy.spatial.transform import Rotation

    import graspnet_affordance.proposer as prop
    from graspnet_affordance.detection import DetectionConfig
    from graspnet_affordance.detection.match import BankMatch
    from graspnet_affordance.proposer import GraspProposer

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from drawn_shapes import drawn_bank, drawn_model

    _, book, model = drawn_model()
    hands = G.axis_angle_to_quat(torch.tensor([[0.3, 0.2, -0.1], [0.35, 0.2, -0.05]], dtype=torch.float64))
    bank = drawn_bank([model], book)
    bank = dataclasses.replace(bank, hand_q=hands[None], hand_mask=torch.ones(1, 2, dtype=torch.bool))
    a = np.radians(25.0)
    lin = 1.3 * torch.tensor([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]], dtype=torch.float64)  # x -> x L
    affine = torch.cat([torch.tensor([[4.0, -2.0]], dtype=torch.float64), lin])[None]
    seeds = torch.tensor([[[10.0, 10, 30, 30], [50, 50, 70, 70]]], dtype=torch.float64)
    planted = BankMatch(torch.tensor([2.0], dtype=torch.float64), torch.tensor([[40.0, 40, 60, 60]]),
                        bank.points.double(), torch.tensor([[50.0, 50]]), torch.tensor([60.0]), seeds, seeds[:, 1],
                        affine)
    monkeypatch.setattr(prop, "match_bank", lambda *args, **kw: planted)
    proposer = GraspProposer(bank, detection=DetectionConfig(hand_orientation=mode))
    out = proposer.proposals(np.zeros((240, 320, 3), np.uint8), None, threshold=-1e9)
    (h,) = out.hypotheses
    torch.testing.assert_close(out.matches.seed_boxes, seeds)
    torch.testing.assert_close(out.matches.seed_box, seeds[:, 1])
    torch.testing.assert_close(out.matches.affine, affine)
    turn = Rotation.from_rotvec([0, 0, a if mode == "match" else 0.0])
    assert h.rotation_deg == pytest.approx(25.0)  # the match's rotation, whether the hands are turned by it or not
    mean = Rotation.from_quat(hands.numpy(), scalar_first=True).mean()  # the chordal mean of the two rotations
    if mode == "mean":
        (got,) = h.hand_set
        np.testing.assert_allclose(Rotation.from_quat(got, scalar_first=True).as_matrix(), mean.as_matrix(),
                                   atol=1e-6)
    else:
        for got, ref in zip(h.hand_set, hands.numpy(), strict=True):
            np.testing.assert_allclose(Rotation.from_quat(got, scalar_first=True).as_matrix(),
                                       (turn * Rotation.from_quat(ref, scalar_first=True)).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(Rotation.from_quat(h.orientation, scalar_first=True).as_matrix(),
                               (turn * mean).as_matrix(), atol=1e-6)


def test_test_images_must_be_the_same_samples_recorded_again(tmp_path):
    from dataclasses import replace

    from graspnet_affordance.data.format import read_dataset, write_dataset
    from graspnet_affordance.errors import UserError
    from graspnet_affordance.synthetic.generator import SyntheticSpec, generate
    from graspnet_affordance.tasks.evaluate import test_image_source

    a = generate(SyntheticSpec(categories=["mug"], objects_per_category=1, samples_per_type=3, views_per_type=0))
    write_dataset(a, tmp_path / "a")
    write_dataset(replace(a, obj_p=a.obj_p + 0.01), tmp_path / "b")
    d = read_dataset(tmp_path / "a")
    assert test_image_source(d, "") is d
    assert test_image_source(d, str(tmp_path / "a")).digest == d.digest
    with pytest.raises(UserError, match=r"not this data set's samples recorded again: row 2 \(mug_1/top/000\)"):
        test_image_source(d, str(tmp_path / "b"))
    with pytest.raises(UserError, match="no dataset.yaml"):
        test_image_source(d, str(tmp_path))
