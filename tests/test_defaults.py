"""One default per setting: the settings records, the Hydra schema and YAML, and every public function's keyword
defaults agree.

The records are the dataclasses named ``*Config``, ``*Settings``, ``*Spec``, ``*Params``, ``*Synthesis`` or
``*Search`` anywhere in the package. A public function's keyword parameter that is named like a field of a
record (or listed in ``ALIASES``) must default to that field's default (or to None, "from the record"), unless
``DISTINCT`` says why it is another setting that shares the name.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import pkgutil
import re

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

import graspnet_affordance
from graspnet_affordance.cli import CONF_DIR
from graspnet_affordance.config import Config, register_configs

RECORD_NAME = re.compile(r"(Config|Settings|Spec|Params|Synthesis|Search)$")
MODULES = [importlib.import_module(m.name)
           for m in pkgutil.walk_packages(graspnet_affordance.__path__, "graspnet_affordance.")]

# (function, parameter) -> (record, field): the same setting under another name.
ALIASES = {
    ("graspnet_affordance.vision.codebook.learn_codebook", "threshold"): ("LearningConfig", "codebook_threshold"),
    ("graspnet_affordance.vision.codebook.learn_codebook", "max_types"): ("LearningConfig", "max_types"),
    ("graspnet_affordance.mixtures.icl.fit_pose_mixture", "seeded_fraction"): ("ProtoGraspConfig", "kmeanspp_fraction"),
    ("graspnet_affordance.categorize.unified.unified_category_model", "zeta"): ("CategorizeConfig", "unified_zeta"),
    ("graspnet_affordance.categorize.unified.unified_category_models", "zeta"): ("CategorizeConfig", "unified_zeta"),
}

# (function, parameter) -> why it is not the record field of the same name.
DISTINCT = {
    ("graspnet_affordance.data.format.camera_from_yaml", "source"): "the file an error names, not data.source",
    ("graspnet_affordance.matching.stereo.stereo_pair_cost", "sigma"): "Eq. 7.3's epipolar tolerance (the proposer "
                                                                        "passes ProposerConfig.pair_sigma)",
    ("graspnet_affordance.matching.stereo.stereo_candidate_pairs", "sigma"): "as stereo_pair_cost",
    ("graspnet_affordance.matching.tps.tps_solve", "lambda1"): "a plain TPS fit's absolute regulariser (TPS-RPM's "
                                                               "lambdas are relative to K x temperature)",
    ("graspnet_affordance.matching.tps.tps_solve", "lambda2"): "as lambda1",
    ("graspnet_affordance.matching.tps.tps_fit", "lambda1"): "as tps_solve",
    ("graspnet_affordance.matching.tps.tps_fit", "lambda2"): "as tps_solve",
    ("graspnet_affordance.detection.bank.ShapeModelBank.from_state_dict", "source"): "the name an error gives the "
                                                                                      "state, not data.source",
    ("graspnet_affordance.matching.hough.HoughGrid.covering", "bin_xy"): "Hough bins in pixels; the model "
                                                                          "learning's are box diagonals",
    ("graspnet_affordance.matching.hough.HoughGrid.covering", "bin_log_scale"): "as bin_xy",
    ("graspnet_affordance.evaluation.curves.smoothed_map", "grid"): "an aspect map's resolution (elevation x azimuth)",
    ("graspnet_affordance.vision.aspects.mean_shift", "tol"): "mean shift's convergence tolerance",
    ("graspnet_affordance.vision.shape_model.fragment_from_contours", "margin"): "the fragment crop's margin, not "
                                                                                 "the pair screen's",
}


def _records() -> dict[str, type]:
    out = {}
    for mod in MODULES:
        for name, obj in vars(mod).items():
            if (inspect.isclass(obj) and dataclasses.is_dataclass(obj) and obj.__module__ == mod.__name__
                    and RECORD_NAME.search(name) and obj is not Config):
                out[name] = obj
    return out


def _field_defaults(record: type) -> dict:
    out = {}
    for f in dataclasses.fields(record):
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            out[f.name] = f.default_factory()
    return out


def _public_functions():
    for mod in MODULES:
        for name, obj in vars(mod).items():
            if name.startswith("_") or getattr(obj, "__module__", None) != mod.__name__:
                continue
            if inspect.isfunction(obj):
                yield f"{mod.__name__}.{name}", obj
            elif inspect.isclass(obj):
                for mname, m in vars(obj).items():
                    fn = m.__func__ if isinstance(m, (classmethod, staticmethod)) else m
                    if inspect.isfunction(fn) and (not mname.startswith("_") or mname == "__init__") \
                            and not (dataclasses.is_dataclass(obj) and mname == "__init__"):
                        yield f"{mod.__name__}.{name}.{mname}", fn


def _same(a, b) -> bool:
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return list(a) == list(b)
    return type(a) is type(b) and a == b or (isinstance(a, (int, float)) and not isinstance(a, bool)
                                             and isinstance(b, (int, float)) and not isinstance(b, bool) and a == b)


def test_every_public_keyword_default_is_its_records():
    records = _records()
    by_name: dict[str, dict[str, object]] = {}
    for rname, record in records.items():
        for fname, value in _field_defaults(record).items():
            if value is not None and not dataclasses.is_dataclass(value):
                by_name.setdefault(fname, {})[rname] = value
    found = []
    for qual, fn in _public_functions():
        for p in inspect.signature(fn).parameters.values():
            if p.default is inspect.Parameter.empty or p.default is None or (qual, p.name) in DISTINCT:
                continue
            if (qual, p.name) in ALIASES:
                rname, fname = ALIASES[(qual, p.name)]
                want = {rname: _field_defaults(records[rname])[fname]}
            elif p.name in by_name:
                # a name shared by records of other kinds (a str mode against a bool flag) is another setting
                want = {r: v for r, v in by_name[p.name].items() if type(v) is type(p.default)
                        or isinstance(v, (int, float)) and isinstance(p.default, (int, float))}
                if not want:
                    continue
            else:
                continue
            if not any(_same(p.default, v) for v in want.values()):
                found.append(f"{qual}({p.name}={p.default!r}), but {want}")
    assert not found, "keyword defaults that disagree with their records:\n" + "\n".join(found)


def test_the_aliases_and_exemptions_name_real_parameters():
    functions = dict(_public_functions())
    for qual, param in [*ALIASES, *DISTINCT]:
        assert qual in functions and param in inspect.signature(functions[qual]).parameters, (qual, param)


def _compose(overrides=()):
    register_configs()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose(config_name="config", overrides=list(overrides))


def test_the_yaml_sets_no_default_of_its_own():
    """The composed main job's configuration is the schema's defaults: the YAML files only pick groups."""
    cfg = OmegaConf.to_container(_compose(), resolve=True)
    schema = OmegaConf.to_container(OmegaConf.structured(Config), resolve=True)
    cfg["task"].pop("name"), schema["task"].pop("name")
    assert cfg == schema


@pytest.mark.parametrize("group", ["data=directory", "task=categorize", "trainer=cpu"])
def test_a_group_changes_only_what_it_names(group):
    key, _, value = group.partition("=")
    cfg = OmegaConf.to_container(_compose([group, "data.root=/x"] if value == "directory" else [group]),
                                 resolve=False)
    base = OmegaConf.to_container(_compose(), resolve=False)
    changed = {k for k in cfg if cfg[k] != base[k]}
    assert changed <= {key}, changed


def test_schema_nodes_are_their_records():
    """Each config node generated from a record has the record's fields and defaults."""
    from graspnet_affordance.detection import config as D
    from graspnet_affordance.evaluation.settings import EvaluateSettings
    from graspnet_affordance.synthetic.generator import SyntheticSpec

    cfg = _compose()
    nodes = {"visual_learning.pas": D.PASConfig, "visual_learning.aspects": D.AspectConfig,
             "visual_learning.learning": D.LearningConfig, "visual_learning.detection": D.DetectionConfig,
             "visual_learning.filtering": D.FilterConfig, "visual_learning.windows": D.WindowConfig,
             "evaluate.proposer": D.ProposerConfig, "assessment": D.AssessmentConfig,
             "evaluate": EvaluateSettings, "data.synthetic": SyntheticSpec}
    for path, record in nodes.items():
        node = OmegaConf.to_container(OmegaConf.select(cfg, path), resolve=True)
        want = {k: list(v) if isinstance(v, tuple) else v for k, v in _field_defaults(record).items()}
        assert {k: node[k] for k in want} == want, path
