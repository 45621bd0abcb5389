"""Run artefacts under random corruption: a bad one is one line naming the file and the stage to rerun.

A run directory holds protograsps, categorize and visual_learning artefacts of the shapes those stages
write, each stage finished by ``RunContext.mark_done``. Each example damages one file (cuts it off,
overwrites it, swaps in another stage's file or another run's, replaces it by a torch file of another
kind or a pickle that ``weights_only`` refuses, deletes it) and reads the stage back the way the
tasks do (``is_done``, then the stage's loader). A changed file must give an ``ArtefactError`` (a
``UserError``: one line, the file, the stage); an untouched one must load.
"""

from __future__ import annotations

import json
import pickle
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st

from graspnet_affordance.artefacts import (
    ArtefactError,
    check_finished,
    load_alignments,
    load_bank,
    load_pose_mixtures,
    load_torch,
)
from graspnet_affordance.cli import CONF_DIR
from graspnet_affordance.config import register_configs
from graspnet_affordance.data.format import GraspDataset, write_dataset
from graspnet_affordance.io import atomic_json_and_torch, atomic_torch_save, atomic_write_text
from graspnet_affordance.mixtures import PoseMixture
from graspnet_affordance.tasks import RunContext
from graspnet_affordance.tasks.protograsps import load_models

OBJECTS = ["a1", "a2", "b1"]
F64 = torch.float64


def mixture_state(K: int, seed: int) -> dict:
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(K, 4, 2, generator=g, dtype=F64)
    m = PoseMixture(torch.full((K,), -float(np.log(K)), dtype=F64), torch.randn(K, 3, generator=g, dtype=F64),
                    0.05 * torch.eye(3, dtype=F64).expand(K, 3, 3).clone(),
                    girdle=torch.tensor([True] + [False] * (K - 1)), axes=torch.linalg.qr(q)[0],
                    kappa=torch.rand(K, generator=g, dtype=F64) * 10)
    return m.state_dict()


def models(seed: int) -> dict:
    return {o: mixture_state(1 + k % 3, seed + k) for k, o in enumerate(OBJECTS)}


def alignments(seed: int) -> dict:
    g = torch.Generator().manual_seed(seed)
    n = len(OBJECTS)
    r = lambda *s: torch.randn(n, n, *s, generator=g)  # noqa: E731
    return {"objects": list(OBJECTS), "T": r(4, 4), "R": r(4, 4), "S": r(4, 4), "L": r().double(), "rotation": r(4),
            "translation": r(3), "scale_axes": r(4), "scales": r(3)}


def bank(seed: int) -> dict:
    """A bank's state (two models of one category), as visual_learning saves it."""
    from graspnet_affordance.detection import ShapeModelBank
    from graspnet_affordance.vision.codebook import PASCodebook
    from graspnet_affordance.vision.shape_model import ShapeModel

    g = torch.Generator().manual_seed(seed)
    models = []
    for i, (K, P) in enumerate(((12, 4), (20, 6))):
        models.append(ShapeModel(
            points=torch.randn(K, 2, generator=g, dtype=F64), orientation=torch.rand(K, dtype=F64),
            part_pos=torch.randn(P, 2, dtype=F64), part_scale=torch.rand(P, dtype=F64), part_type=torch.arange(P),
            part_weight=torch.rand(P, dtype=F64), deformation_mean=torch.zeros(6 + 2 * K, dtype=F64),
            deformation_basis=torch.randn(6 + 2 * K, 3, dtype=F64), energy=torch.rand(3, dtype=F64),
            mean_energy=40.0 + i, box_diagonal=70.0, region=torch.tensor([1.0, 2.0, 30.0, 40.0], dtype=F64)))
    book = PASCodebook(torch.randn(9, 6, generator=g, dtype=F64), torch.zeros(9, dtype=torch.long),
                       torch.zeros(9, dtype=torch.long), 1.0)
    b = ShapeModelBank.from_models(models, ["cat/type0", "cat/type1"], [0, 1], [[1, 2, 3]] * 2,
                                   [torch.randn(3, 4, dtype=F64)] * 2, [False, False], {"cat": book})
    b = b.with_filters(torch.ones(2, dtype=torch.bool), torch.full((2,), -1.5), torch.full((2,), 0.4),
                       torch.tensor([False, True]))
    return b.state_dict()


def tiny_set(root: Path) -> Path:
    rng = np.random.default_rng(0)
    n = 12
    q = rng.normal(size=(n, 4))
    write_dataset(GraspDataset(root=None, name="tiny", units="metres", sample_id=np.array([f"s{i}" for i in range(n)]),
                               object_id=np.array(OBJECTS * 4), hand_p=rng.normal(0, 0.1, (n, 3)),
                               hand_q=q / np.linalg.norm(q, axis=1, keepdims=True)), root)
    return root


def config(data_root: Path):
    register_configs()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose(config_name="config", overrides=["data=directory", f"data.root={data_root}", "progress=false"])


def write_stages(ctx: RunContext, seed: int = 0) -> None:
    """protograsps, categorize and visual_learning artefacts, each stage marked done."""
    run = ctx.run_dir
    atomic_json_and_torch(run / "protograsps" / "proto_grasps.json", {"objects": OBJECTS},
                          run / "protograsps" / "models.pt", models(seed))
    ctx.mark_done("protograsps", {"objects": len(OBJECTS)}, time.time())
    cat = run / "categorize"
    for name in ("similarity.csv", "categories.csv", "grasp_types.csv"):
        atomic_write_text(cat / name, f"{name},{seed}\n")
    atomic_torch_save(cat / "alignments.pt", alignments(seed))
    atomic_torch_save(cat / "unified_models.pt", {"0": mixture_state(2, seed)})
    atomic_write_text(cat / "metrics.json", json.dumps({"objects": len(OBJECTS)}))
    ctx.mark_done("categorize", {}, time.time())
    atomic_json_and_torch(run / "visual_learning" / "bank.json", {"models_learned": 2},
                          run / "visual_learning" / "bank.pt", bank(seed))
    ctx.mark_done("visual_learning", {}, time.time())


LOADERS = {
    "protograsps": lambda d: load_models(d),
    "categorize": lambda d: (load_alignments(d / "alignments.pt"), load_pose_mixtures(d / "unified_models.pt",
                                                                                      "categorize")),
    "visual_learning": lambda d: load_bank(d),
}
TARGETS = [("protograsps", "models.pt"), ("protograsps", "proto_grasps.json"), ("protograsps", "done.json"),
           ("categorize", "alignments.pt"), ("categorize", "unified_models.pt"), ("categorize", "categories.csv"),
           ("categorize", "done.json"), ("visual_learning", "bank.pt"), ("visual_learning", "bank.json"),
           ("visual_learning", "done.json")]
# other stages' torch files, and another run's files of the same kind
FOREIGN = {"models.pt": lambda s: models(s), "alignments.pt": lambda s: alignments(s), "bank.pt": lambda s: bank(s),
           "unified_models.pt": lambda s: {"0": mixture_state(2, s)}}


# Tensors whose shape is tied to the others' (a component count K, model points K, parts P, n objects):
# growing one by a row, or adding a dimension, gives a file its stage never writes.
TIED = {"bank": ["points", "orientation", "region", "deformation_mean", "deformation_basis", "part_pos", "part_scale",
                 "part_type", "part_weight", "hand_q"],
        "alignments": ["T", "R", "S", "L", "rotation", "translation", "scale_axes", "scales"],
        "mixtures": ["log_weights", "mean", "scale_tril", "offset", "girdle", "axes", "kappa"]}


class Opaque:  # a class weights_only loading refuses to build
    pass


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """(config, a finished run, another finished run of other values on the same data set)."""
    base = tmp_path_factory.mktemp("artefacts")
    cfg = config(tiny_set(base / "set"))
    ctx = RunContext(cfg, base / "run")
    write_stages(ctx)
    for stage in LOADERS:  # the uncorrupted run is finished and loads
        assert ctx.is_done(stage)
        LOADERS[stage](ctx.stage_dir(stage))
    write_stages(RunContext(cfg, base / "other"), seed=1)
    return cfg, base / "run", base / "other"


@st.composite
def damage(draw):
    stage, name = draw(st.sampled_from(TARGETS))
    op = draw(st.sampled_from(["truncate", "bytes", "other kind", "other run", "tensor", "list", "opaque pickle",
                               "wrong shape", "delete", "directory", "json"]))
    arg = draw(st.floats(0, 0.999) if op == "truncate" else st.binary(max_size=64) if op == "bytes"
               else st.sampled_from(sorted(set(FOREIGN) - {name})) if op == "other kind"
               else st.integers(1, 10**6))  # fmt: skip
    return stage, name, op, arg


def apply(path: Path, op: str, arg, other: Path) -> None:
    if op == "truncate":
        raw = path.read_bytes()
        path.write_bytes(raw[: int(arg * len(raw))])
    elif op == "bytes":
        path.write_bytes(arg)
    elif op == "other kind":
        torch.save(FOREIGN[arg](0), path)
    elif op == "other run":  # the same file of another run
        shutil.copyfile(other / path.parent.name / path.name, path)
    elif op == "tensor":
        torch.save(torch.zeros(arg % 7), path)
    elif op == "list":
        torch.save([arg, "x"], path)
    elif op == "opaque pickle":
        path.write_bytes(pickle.dumps(Opaque()))
    elif op == "wrong shape":  # the right kind of file, one tensor of a shape its stage never writes
        if path.suffix != ".pt":
            path.write_text("[1, 2")
            return
        obj = torch.load(path, weights_only=True)
        kind = "bank" if "format" in obj else "alignments" if "objects" in obj else "mixtures"
        entry = obj if kind in ("bank", "alignments") else list(obj.values())[arg % len(obj)]
        key = TIED[kind][arg // 7 % len(TIED[kind])]
        x = entry[key]
        entry[key] = torch.zeros(*x.shape, 2, dtype=x.dtype) if arg % 2 else \
            torch.zeros(x.shape[0] + 1, *x.shape[1:], dtype=x.dtype)
        torch.save(obj, path)
    elif op == "delete":
        path.unlink()
    elif op == "directory":
        path.unlink()
        path.mkdir()
    elif op == "json":
        path.write_text(json.dumps([arg]))


SAME_KIND = {"models.pt", "unified_models.pt"}  # both hold PoseMixture states keyed by name


def outcome(cfg, run: Path, other: Path, stage: str, name: str, op: str, arg, through_marker: bool) -> None:
    with tempfile.TemporaryDirectory(dir=run.parent) as tmp:
        here = Path(tmp) / "run"
        shutil.copytree(run, here)
        path = here / stage / name
        before = path.read_bytes()
        apply(path, op, arg, other)
        changed = not path.is_file() or path.read_bytes() != before
        ctx = RunContext(cfg, here)
        try:
            if through_marker:
                done = ctx.is_done(stage)
                if name == "done.json" and op == "delete":
                    assert not done  # no marker: the stage is not finished and runs again
                    return
                assert done
                LOADERS[stage](ctx.stage_dir(stage))
            else:
                LOADERS[stage](here / stage)
        except ArtefactError as err:
            msg = str(err)
            assert "\n" not in msg, msg
            # a marker from elsewhere is caught by the first artefact it does not match
            assert str(path if name != "done.json" else here / stage) in msg, msg
            assert f"stage '{stage}'" in msg, msg
            assert changed, msg
            return
        # without the marker, a whole file of the right kind is indistinguishable from the stage's own
        readable = not through_marker and (op == "other run" or (op == "other kind" and {arg, name} <= SAME_KIND))
        assert not changed or readable, "a damaged artefact was used"


FUZZ = settings(deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow], max_examples=200)


@seed(20261217)
@FUZZ
@given(d=damage())
def test_damaged_artefact_of_a_finished_stage_names_file_and_stage(finished_run, d):
    outcome(*finished_run, *d, through_marker=True)


@seed(20261218)
@FUZZ
@given(d=damage().filter(lambda d: d[1].endswith(".pt") or d[1] == "bank.json"))
def test_loaders_alone_reject_what_their_stage_does_not_write(finished_run, d):
    # e.g. GraspProposer.from_run on a bank that was never marked done: the content checks alone
    outcome(*finished_run, *d, through_marker=False)


def test_another_data_set_stops_a_finished_stage(tmp_path):
    ctx = RunContext(config(tiny_set(tmp_path / "set")), tmp_path / "run")
    write_stages(ctx)
    other = tiny_set(tmp_path / "other")
    (other / "samples.csv").write_text((other / "samples.csv").read_text().replace("s11,", "s12,"))
    moved = RunContext(config(other), tmp_path / "run")
    with pytest.raises(ArtefactError, match=r"protograsps/done.json: the stage ran on another data set \(digest "
                                            r"[0-9a-f]{12}, this run's is [0-9a-f]{12}\); start a new run directory, "
                                            r"or delete .*/protograsps to rerun stage 'protograsps'"):
        moved.is_done("protograsps")
    # the same data set elsewhere (a copy) is the same data set: finished stages are kept
    shutil.copytree(tmp_path / "set", tmp_path / "copy")
    assert RunContext(config(tmp_path / "copy"), tmp_path / "run").is_done("protograsps")


def test_marker_lists_artefacts_and_data_set(tmp_path):
    ctx = RunContext(config(tiny_set(tmp_path / "set")), tmp_path / "run")
    write_stages(ctx)
    done = json.loads((tmp_path / "run" / "protograsps" / "done.json").read_text())
    assert done["dataset_digest"] == ctx.dataset().digest
    assert set(done["artefacts"]) == {"proto_grasps.json", "models.pt"}
    assert done["artefacts"]["models.pt"]["bytes"] == (tmp_path / "run" / "protograsps" / "models.pt").stat().st_size
    # a marker written before artefacts were listed (no sizes, no digest): its files must still exist
    legacy = tmp_path / "legacy"
    (legacy / "visual_learning").mkdir(parents=True)
    (legacy / "visual_learning" / "done.json").write_text('{"stage": "visual_learning"}')
    (legacy / "visual_learning" / "bank.json").write_text("{}")
    with pytest.raises(ArtefactError, match=r"bank.pt: missing, though done.json marks the stage finished; rerun "
                                            r"stage 'visual_learning'"):
        check_finished(legacy / "visual_learning", "visual_learning")


def test_weights_only_refuses_code(tmp_path):
    path = tmp_path / "models.pt"
    path.write_bytes(pickle.dumps(Opaque()))
    with pytest.raises(ArtefactError, match=r"models.pt: cannot be read \(cut off, or not a torch file"):
        load_torch(path, "protograsps")


def test_objects_fitted_on_another_data_set_are_not_resumed(tmp_path):
    # protograsps killed after some objects (no done.json yet), restarted on a changed data set
    from graspnet_affordance.tasks.protograsps import run_protograsps

    rng = np.random.default_rng(1)
    n = 3 * 40
    q = rng.normal(size=(n, 4))
    root = tmp_path / "set"
    write_dataset(GraspDataset(root=None, name="poses", units="metres", sample_id=np.array([f"s{i}" for i in range(n)]),
                               object_id=np.repeat(OBJECTS, 40), hand_p=rng.normal(0, 0.05, (n, 3)),
                               hand_q=q / np.linalg.norm(q, axis=1, keepdims=True)), root)
    register_configs()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=["data=directory", f"data.root={root}", "progress=false",
                                                       "protograsps.restarts=2", "protograsps.steps=3",
                                                       "protograsps.max_components=2", "protograsps.figures=false"])
    run_protograsps(RunContext(cfg, tmp_path / "run"))
    (tmp_path / "run" / "protograsps" / "done.json").unlink()
    again = run_protograsps(RunContext(cfg, tmp_path / "run"))  # same data: every object resumed
    assert again["objects"] == len(OBJECTS)
    (tmp_path / "run" / "protograsps" / "done.json").unlink()
    (root / "samples.csv").write_text((root / "samples.csv").read_text().replace("s0,", "s0b,"))
    with pytest.raises(ArtefactError, match=r"objects/a1.pt: fitted on another data set .*start a new run "
                                            r"directory, or delete .*/protograsps to rerun stage 'protograsps'"):
        run_protograsps(RunContext(cfg, tmp_path / "run"))


def test_synthetic_data_set_of_another_spec_is_not_resumed(tmp_path):
    register_configs()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=["data.synthetic.samples_per_type=7"])
    stage = tmp_path / "run" / "dataset"
    stage.mkdir(parents=True)
    (stage / "done.json").write_text(json.dumps({"stage": "dataset", "digest": "0123456789abcdef"}))
    ctx = RunContext(cfg, tmp_path / "run")
    with pytest.raises(ArtefactError, match=r"dataset/done.json: the stage holds synthetic data set 0123456789abcdef, "
                                            rf"this run's configuration gives {ctx.synthetic_spec().digest()}"):
        ctx.is_done("dataset")


@pytest.mark.parametrize("mask", [0o022, 0o027, 0o077, 0o002])
def test_atomic_artefacts_get_the_mode_open_gives_a_new_file(tmp_path, mask):
    """An artefact written through a temporary file has the permissions a plain ``open()`` gives a new file
    under the same umask (not mkstemp's private 0600), and a rewrite keeps them."""
    import os
    import stat

    from graspnet_affordance.io import atomic_torch_save, atomic_write_json, atomic_write_text

    old = os.umask(mask)
    try:
        with open(tmp_path / "plain.txt", "w") as fh:
            fh.write("x")
        want = stat.S_IMODE(os.stat(tmp_path / "plain.txt").st_mode)
        for name, write in (("a.txt", lambda p: atomic_write_text(p, "x")),
                            ("a.json", lambda p: atomic_write_json(p, {"x": 1})),
                            ("a.pt", lambda p: atomic_torch_save(p, {"x": 1}))):
            write(tmp_path / name)
            write(tmp_path / name)
            assert stat.S_IMODE(os.stat(tmp_path / name).st_mode) == want, (name, oct(want))
    finally:
        os.umask(old)
    assert want == 0o666 & ~mask
