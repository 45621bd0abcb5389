"""One default per setting: the alignment-search records against the config schema, and the task's records
built from a config node."""

import dataclasses

import pytest
from omegaconf import OmegaConf

from graspnet_affordance.categorize import SCREEN_SEARCH, AlignSearch, ObjectAligner
from graspnet_affordance.config import CategorizeConfig, ScreenConfig
from graspnet_affordance.errors import UserError
from graspnet_affordance.tasks.categorize import full_search, screen_search

SEARCH_KEYS = ("n_starts", "explore_steps", "keep", "steps", "lr", "max_samples", "scale_bounds")
SCREEN_KEYS = ("n_starts", "explore_steps", "keep", "steps", "max_samples")


def test_the_records_defaults_are_the_config_schemas():
    """config.py repeats the records' defaults as config keys (CategorizeConfig is not generated from them); a
    default changed on one side only fails here."""
    full, cfg = AlignSearch(), CategorizeConfig()
    for k in SEARCH_KEYS:
        expect = tuple(getattr(cfg, k)) if k == "scale_bounds" else getattr(cfg, k)
        assert getattr(full, k) == expect, k
    screen = ScreenConfig()
    for k in SCREEN_KEYS:
        assert getattr(SCREEN_SEARCH, k) == getattr(screen, k), k
    assert SCREEN_SEARCH.polish_steps == 0 and full.polish_steps == 10
    # ObjectAligner's keyword defaults are the record's.
    assert ObjectAligner().search == full


def test_the_task_builds_its_records_from_the_node():
    node = OmegaConf.structured(CategorizeConfig)
    assert full_search(node) == AlignSearch()
    assert screen_search(node) == dataclasses.replace(SCREEN_SEARCH, lr=node.lr, scale_bounds=(0.5, 2.0))
    node.lr, node.scale_bounds, node.screen.keep = 0.25, [0.2, 5.0], 3
    assert full_search(node) == AlignSearch(lr=0.25, scale_bounds=(0.2, 5.0))
    # The screen takes the full search's step size and bounds, its own starts and steps.
    assert screen_search(node) == dataclasses.replace(SCREEN_SEARCH, lr=0.25, scale_bounds=(0.2, 5.0), keep=3)
    a = ObjectAligner.from_search(screen_search(node))
    assert (a.n_starts, a.keep, a.lr, a.scale_bounds, a.polish_steps, a.max_samples) == (32, 3, 0.25, (0.2, 5.0), 0, 8)


@pytest.mark.parametrize("key, value, named", [("n_starts", 0, "categorize: need n_starts >= 1"),
                                               ("scale_bounds", [1.5, 2.0], "categorize: scale_bounds"),
                                               ("max_samples", 0, "categorize: max_samples")])
def test_a_bad_search_setting_is_a_user_error_naming_it(key, value, named):
    node = OmegaConf.structured(CategorizeConfig)
    node[key] = value
    with pytest.raises(UserError, match=named):
        full_search(node)
    node = OmegaConf.structured(CategorizeConfig)
    if key in SCREEN_KEYS:
        node.screen[key] = value
        with pytest.raises(UserError, match=f"categorize.screen: {named.split(': ')[1]}"):
            screen_search(node)
    with pytest.raises(ValueError):
        AlignSearch(**{key: tuple(value) if isinstance(value, list) else value})


def test_the_default_rule_is_the_one_the_committed_panel_chose():
    """categorize.similarity, attach_singletons and the ratio rule's per-type threshold are the panel's choice
    (docs/figures/categorize_panel.json, written by experiments/categorize_panel.py): rerunning the panel to a
    different choice fails here until the defaults follow it."""
    import json
    from pathlib import Path

    from graspnet_affordance.categorize import TYPE_THRESHOLDS, EdgeRule
    from graspnet_affordance.tasks.categorize import edge_rule

    panel = json.loads((Path(__file__).parents[2] / "docs" / "figures" / "categorize_panel.json").read_text())
    chosen = panel["selection"]["per type +attach"]
    cfg = OmegaConf.structured(CategorizeConfig)
    assert edge_rule(cfg) == EdgeRule("ratio", chosen["threshold"], "type") and cfg.attach_singletons
    assert TYPE_THRESHOLDS["ratio"] == chosen["threshold"]
    assert panel["default_rule"] == f"ratio {chosen['threshold']:g} per type +attach"
    # The family chosen reaches the goal on more panel sets than any other at its threshold.
    assert chosen["sets_at_goal"] == max(c["sets_at_goal"] for c in panel["selection"].values())
