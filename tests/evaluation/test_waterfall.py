"""The loss waterfall: planted views whose counts are known, through the records and through evaluate_view."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from graspnet_affordance import geometry as G
from graspnet_affordance.detection import AssessmentConfig
from graspnet_affordance.evaluation.assessment import CORRECT, WRONG, GroundTruth
from graspnet_affordance.evaluation.waterfall import (
    POOLED,
    WATERFALL,
    add_waterfalls,
    log_waterfall,
    view_stages,
    waterfall,
    waterfall_markdown,
)


def _rec(cat, seed=0, kept_seed=0, hyps=0, loc_any=0, top_all=None, top1_loc=0, top1=None):
    r = {"category": cat, "seed_hit": seed, "kept_seed_hit": kept_seed, "hypotheses": hyps}
    if hyps:
        r.update(location_any=loc_any, top_all=top_all, top1_location=top1_loc, top1=top1)
    return r


def test_waterfall_counts_planted_records():
    recs = [_rec("mug"),  # nothing
            _rec("mug", seed=1),  # a seed on the region, lost by pruning, no hypothesis
            _rec("mug", seed=1, kept_seed=1, hyps=2, loc_any=1, top_all=WRONG, top1_loc=1, top1=WRONG),
            _rec("mug", seed=1, kept_seed=1, hyps=1, loc_any=1, top_all=CORRECT, top1_loc=1, top1=CORRECT),
            _rec("ball", hyps=3, loc_any=1, top_all=CORRECT, top1_loc=0, top1=WRONG),  # right at rank 2
            {"category": "ball", "seed_hit": "1", "kept_seed_hit": "", "hypotheses": "0", "top1": ""}]  # CSV cells
    w = waterfall(recs)
    assert list(w) == ["ball", "mug", POOLED]
    assert [w["mug"][r] for r in WATERFALL] == [4, 3, 2, 2, 2, 1, 2, 1]
    assert [w["ball"][r] for r in WATERFALL] == [2, 1, 0, 1, 1, 1, 0, 0]
    assert [w[POOLED][r] for r in WATERFALL] == [6, 4, 2, 3, 3, 2, 2, 1]
    # a verdict cell without a hypothesis counts nowhere (as images.csv leaves it empty)
    assert view_stages({"category": "x", "hypotheses": 0, "top1": CORRECT, "location_any": 1})[3:] == (False,) * 5
    two = add_waterfalls([w, waterfall(recs[:1] + [_rec("glass", seed=1)])])
    assert two["mug"]["views"] == 5 and two["glass"] == {r: int(r in ("views", "seed_on_region")) for r in WATERFALL}
    assert two[POOLED]["views"] == 8 and two[POOLED]["seed_on_region"] == 5
    text = waterfall_markdown(w)
    assert "| top 1 right by Algorithm 9 | 0 | 1 | 1 (17 %) |" in text


def test_the_waterfall_is_one_tensorboard_chart():
    calls = []

    class Writer:
        def add_scalar(self, tag, value, step):
            calls.append((tag, value, step))

        def add_figure(self, tag, fig, step):
            calls.append((tag, "figure", step))

        def add_text(self, tag, text):
            calls.append((tag, "text", 0))

    w = waterfall([_rec("mug", seed=1, kept_seed=1, hyps=1, loc_any=1, top_all=CORRECT, top1_loc=1, top1=CORRECT),
                   _rec("mug")])
    log_waterfall(Writer(), w)
    scalars = [c for c in calls if c[1] not in ("figure", "text")]
    assert {c[0] for c in scalars} == {"evaluate/waterfall"}
    assert [(s, v) for _, v, s in scalars] == list(enumerate([2, 1, 1, 1, 1, 1, 1, 1]))


def _view(seed_boxes, seed_box, hyps):
    """A planted proposer output for one view: one kept model's seeds and its hypotheses."""
    from graspnet_affordance.proposer import ModelMatches, Proposals

    n = len(seed_box)
    matches = ModelMatches(torch.arange(n), torch.zeros(n, 3, dtype=torch.float64), torch.zeros(n, 2, 4),
                           torch.as_tensor(seed_boxes, dtype=torch.float64),
                           torch.as_tensor(seed_box, dtype=torch.float64), torch.zeros(n, 3, 2))
    return Proposals(hyps, matches)


def _hyp(model, box_left, box_right, q):
    return SimpleNamespace(model=model, group="mug/top", left_score=1.0, right_score=1.0, score=1.0,
                           box_left=np.asarray(box_left, float), box_right=np.asarray(box_right, float),
                           hand_set=np.asarray(q, float)[None], rotation_deg=0.0, outline_left=None)


def test_evaluate_view_records_each_stage_of_planted_views(monkeypatch):
    import graspnet_affordance.tasks.evaluate as ev

    monkeypatch.setattr(ev, "read_view", lambda d, col, r: np.zeros((240, 320, 3), np.uint8))
    q = torch.tensor([1.0, 0, 0, 0], dtype=torch.float64)
    off = G.quat_multiply(G.axis_angle_to_quat(torch.tensor([0.0, 0.0, np.radians(50.0)], dtype=torch.float64)), q)
    region = [100, 100, 120, 120]
    gt = GroundTruth(np.array([[region, [90, 100, 110, 120]]], float), q[None].numpy(), np.zeros(1, bool),
                     np.zeros((1, 2, 4)), np.zeros(1, bool))
    on, away = [101, 99, 121, 119], [10, 10, 30, 30]
    nan = [np.nan] * 4
    right_ok, right_bad = [90, 100, 110, 120], [200, 100, 220, 120]
    views = [
        _view([[away, nan]], [away], []),  # no seed on the region, no hypothesis
        _view([[away, on]], [away], []),  # a seed on it, not the one kept
        _view([[on, away]], [on], [_hyp(0, on, right_bad, q)]),  # covered, wrong right box
        _view([[on, away], [away, away]], [on, away],
              [_hyp(1, away, right_ok, q), _hyp(0, on, right_ok, off)]),  # location right at rank 2, HOE 50
        _view([[on, away]], [on], [_hyp(0, on, right_ok, q)]),  # all right
    ]
    outputs = iter(views)

    class Proposer:
        categories = ["mug"]
        bank = SimpleNamespace(threshold=torch.zeros(2), kept=torch.ones(2, dtype=torch.bool), kappa=torch.ones(2))
        detection = SimpleNamespace(torch_dtype=torch.float64)

        def __len__(self):
            return 2

        def proposals(self, *images, category=None, threshold=None):
            return next(outputs)

    d = SimpleNamespace(category=np.array(["mug"]), sample_id=np.array(["s0"]), obj_p=None, obj_q=None,
                        camera=SimpleNamespace(image_size=(320, 240)))
    rng = np.random.default_rng(0)
    out = [ev.evaluate_view(Proposer(), d, gt, 0, rng, 2, (5.0, 15.0), AssessmentConfig(), "mug/top")
           for _ in views]
    w = waterfall([o.record for o in out])
    assert [w["mug"][r] for r in WATERFALL] == [5, 4, 3, 3, 2, 1, 1, 1]
    # the hypotheses' records: the orientation error where the boxes are right, the seed's hit, the boxes
    (wrong,), (far, turned), (good,) = out[2].matches, out[3].matches, out[4].matches
    assert np.isnan(wrong.hoe_deg) and wrong.seed_hit == 1 and wrong.verdict == WRONG
    assert np.isnan(far.hoe_deg) and far.seed_hit == 0
    assert turned.hoe_deg == pytest.approx(50.0) and turned.location == CORRECT and turned.verdict == WRONG
    assert good.hoe_deg == pytest.approx(0.0, abs=1e-6) and good.verdict == CORRECT
    assert (good.left_x0, good.right_x1) == (101.0, 110.0)


def test_summarize_adds_the_folds_waterfalls(tmp_path):
    import json

    from graspnet_affordance.tasks.summarize import summarise_evaluation

    folds = [waterfall([_rec("mug", seed=1, kept_seed=1, hyps=1, loc_any=1, top_all=CORRECT, top1_loc=1, top1=CORRECT),
                        _rec("ball")]),
             waterfall([_rec("mug", seed=1, hyps=2, loc_any=1, top_all=WRONG, top1_loc=0, top1=WRONG)])]
    shares = [{"mug/top": {"views": 1, "orientation_right": 1}}, {"mug/top": {"views": 2, "orientation_right": 0},
                                                                 "ball/ball": {"views": 1, "orientation_right": 1}}]
    for k, (w, share) in enumerate(zip(folds, shares, strict=True)):
        d = tmp_path / str(k) / "evaluate"
        d.mkdir(parents=True)
        cats = {c: {n: {"precision": 0.5, "tp": 1, "fp": 1} for n in ("top1", "top2", "top3", "top_all")}
                for c in w if c != POOLED}
        (d / "metrics.json").write_text(json.dumps({"categories": cats, "waterfall": w,
                                                    "hand_orientation": {"top1_location_right": share}}))
    out = summarise_evaluation(tmp_path)
    assert out["waterfall_folds"] == 2
    assert [out["waterfall"]["mug"][r] for r in WATERFALL] == [2, 2, 1, 2, 2, 1, 1, 1]
    assert out["waterfall"][POOLED]["views"] == 3 and out["waterfall"]["ball"]["covered"] == 0
    assert out["orientation_of_location_right_top1"]["all"] == {"views": 4, "orientation_right": 2, "share": 0.5}
    assert json.loads((tmp_path / "evaluation.json").read_text())["waterfall"] == out["waterfall"]
    assert "Where the test views are lost, 2 folds" in (tmp_path / "evaluation.md").read_text()
    assert (tmp_path / "waterfall.png").is_file()
