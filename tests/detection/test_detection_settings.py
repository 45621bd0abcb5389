"""One default per setting: the Hydra schema is the library's records, field for field."""

import dataclasses

import pytest
import torch
from hydra import compose, initialize_config_dir

from graspnet_affordance import geometry as G
from graspnet_affordance.cli import CONF_DIR
from graspnet_affordance.config import register_configs
from graspnet_affordance.detection import config as D
from graspnet_affordance.detection.settings import VisualSettings
from graspnet_affordance.records import to_record

NODES = {"visual_learning.pas": D.PASConfig, "visual_learning.aspects": D.AspectConfig,
         "visual_learning.learning": D.LearningConfig, "visual_learning.detection": D.DetectionConfig,
         "visual_learning.filtering": D.FilterConfig, "evaluate.proposer": D.ProposerConfig,
         "assessment": D.AssessmentConfig}


def _compose(overrides=()):
    register_configs()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose(config_name="config", overrides=list(overrides))


def test_every_record_field_is_a_config_key_with_the_same_default():
    cfg = _compose()
    for path, record in NODES.items():
        node = cfg
        for part in path.split("."):
            node = node[part]
        defaults = {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(record()).items()}
        assert dict(node) == defaults, path
        assert to_record(record, node) == record()


def test_overrides_reach_the_records_and_bad_values_are_refused():
    cfg = _compose(["visual_learning.detection.initial_matches=7", "assessment.hoe_threshold_deg=45",
                    "visual_learning.pas.suppress_shadow=false"])
    s = VisualSettings.from_config(cfg)
    assert s.detection.initial_matches == 7 and s.assessment.hoe_threshold_deg == 45 and not s.pas.suppress_shadow
    from graspnet_affordance.errors import UserError

    with pytest.raises(UserError, match="prune_after"):
        VisualSettings.from_config(_compose(["visual_learning.detection.prune_after=1.5"]))
    with pytest.raises(Exception, match="initial_match"):  # a misspelt key fails at composition
        _compose(["visual_learning.detection.initial_match=7"])


def test_rectified_disparity_is_what_the_two_cameras_see():
    from graspnet_affordance.synthetic.generator import stereo_rig

    cam = stereo_rig(320, 240)
    P = torch.as_tensor(cam.P_left), torch.as_tensor(cam.P_right)
    X = torch.tensor([[0.05, -0.02, 0.6], [-0.1, 0.03, 1.1]], dtype=torch.float64)
    xl, xr = G.project(P[0], X), G.project(P[1], X)
    torch.testing.assert_close(xl[:, 1], xr[:, 1])  # rows agree
    eps = torch.finfo(torch.float64).eps
    torch.testing.assert_close(G.rectified_disparity(*P, X[:, 2]), xl[:, 0] - xr[:, 0], rtol=64 * eps, atol=0)
    turned = P[1].clone()
    turned[:, :3] = turned[:, :3] @ G.quat_to_matrix(G.axis_angle_to_quat(torch.tensor([0.0, 0.1, 0.0],
                                                                                         dtype=torch.float64)))
    assert G.rectified_disparity(P[0], turned, X[:, 2]) is None


def test_workspace_disparity_is_the_projected_far_and_near_ends():
    import dataclasses as dc

    from graspnet_affordance.proposer import workspace_disparity
    from graspnet_affordance.synthetic.generator import stereo_rig

    cam = stereo_rig(320, 240)
    config = D.ProposerConfig(depth_near=0.4, depth_far=1.5)
    P = torch.as_tensor(cam.P_left), torch.as_tensor(cam.P_right)
    X = torch.tensor([[0.0, 0.0, 1.5], [0.0, 0.0, 0.4]], dtype=torch.float64)  # far, then near
    shift = G.project(P[0], X)[:, 0] - G.project(P[1], X)[:, 0]
    lo, hi = workspace_disparity(cam, config)
    eps = torch.finfo(torch.float64).eps
    assert lo < hi
    torch.testing.assert_close(torch.tensor([lo, hi], dtype=torch.float64), shift, rtol=64 * eps, atol=0)
    assert workspace_disparity(None, config) is None
    turned = cam.P_right.copy()
    turned[0, 1] += 1e-3 * abs(turned[0, 0])  # no longer the left camera's K R
    assert workspace_disparity(dc.replace(cam, P_right=turned), config) is None


def test_evaluate_box_rule_overrides_reach_the_settings_and_bad_values_are_refused():
    from graspnet_affordance.errors import UserError
    from graspnet_affordance.tasks.evaluate import evaluate_settings

    ev = evaluate_settings(_compose(["evaluate.max_box_shift=0.05", "evaluate.max_box_scale=1.5"]))[0]
    bank_rule = D.DetectionConfig(max_box_shift=0.1, max_box_scale=2.0)
    assert ev.detection(bank_rule) == dataclasses.replace(bank_rule, max_box_shift=0.05, max_box_scale=1.5)
    assert evaluate_settings(_compose())[0].detection(bank_rule) is bank_rule  # unset: the bank's own rule
    with pytest.raises(UserError, match="evaluate.max_box_scale"):
        evaluate_settings(_compose(["evaluate.max_box_scale=0.5"]))
