"""Kill and resume: a pipeline killed with SIGKILL twice and restarted ends where an uninterrupted one does.

The pipeline runs as a subprocess on a small imaged synthetic set (2 categories x 3 objects, 4 views per
grasp type) up to ``visual_learning``. It is killed once inside ``protograsps``, as soon as some (not
all) objects' fits are on disk, and once inside ``visual_learning``, as soon as it reports matching
its validation images (after its models are learned); each time it is started again in the same run
directory. The kill points are observed progress, not sleeps, so a slow machine only makes the test
slower. A reference run of the same configuration runs alongside, uninterrupted.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from graspnet_affordance.artefacts import load_alignments, load_bank
from graspnet_affordance.cli import CONF_DIR
from graspnet_affordance.config import register_configs
from graspnet_affordance.synthetic.generator import load_or_generate
from graspnet_affordance.tasks import RunContext

SMALL = ["task.stages=[dataset,protograsps,categorize,visual_learning]", "data.synthetic.categories=[mug,hammer]",
         "data.synthetic.objects_per_category=3", "data.synthetic.samples_per_type=40",
         "data.synthetic.views_per_type=4", "protograsps.restarts=6", "protograsps.max_components=3",
         "protograsps.figures=false", "categorize.n_starts=8", "categorize.steps=20",
         "visual_learning.filtering.max_validation_images=4", "visual_learning.learning.min_fragments=1",
         "visual_learning.figures=false",
         "progress=true"]
OBJECTS = 6
VALIDATING = "visual_learning: validation images"  # its progress bar, shown once the models are learned


def start(run: Path, env, log: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "graspnet_affordance.cli", f"hydra.run.dir={run}", *SMALL],
                            stdout=open(log.with_suffix(".out"), "w"), stderr=open(log, "w"), env=env,
                            cwd=run.parent)


def kill_when(job: subprocess.Popen, seen, what: str, timeout: float = 600) -> None:
    """SIGKILL ``job`` as soon as ``seen()`` holds; fail if it ends first."""
    end = time.monotonic() + timeout
    while not seen():
        assert job.poll() is None, f"the run ended (rc {job.returncode}) before {what}"
        assert time.monotonic() < end, f"no {what} after {timeout} s"
        time.sleep(0.02)
    job.send_signal(signal.SIGKILL)
    assert job.wait(60) == -signal.SIGKILL


def finished_objects(run: Path) -> dict[str, tuple[int, int]]:
    return {p.name: (p.stat().st_mtime_ns, p.stat().st_size)
            for p in (run / "protograsps" / "objects").glob("*.pt")} if (run / "protograsps" / "objects").is_dir() \
        else {}


def proto_grasps(run: Path) -> dict:
    """proto_grasps.json without its timings (the seconds each fit took)."""
    doc = json.loads((run / "protograsps" / "proto_grasps.json").read_text())
    for record in doc["objects"]:
        record.pop("seconds")
    return doc


def same(a, b, where: str = "bank") -> None:
    """Exact equality of nested dicts / lists / tensors (torch.equal), with the path of the first difference."""
    assert type(a) is type(b), where
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            same(x, y, f"{where}[{i}]")
    elif torch.is_tensor(a):
        assert a.dtype == b.dtype and a.shape == b.shape, where
        assert bool(((a == b) | (a.isnan() & b.isnan()) if a.is_floating_point() else a == b).all()), where
    else:
        assert a == b or (a != a and b != b), where  # NaN thresholds are equal here


@pytest.mark.slow
def test_killed_twice_and_resumed_equals_an_uninterrupted_run(tmp_path, cli_env):
    env = {**cli_env, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}  # the same arithmetic in every process
    register_configs()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=SMALL)
    load_or_generate(RunContext(cfg, tmp_path / "gen").synthetic_spec())  # into the session cache: no race on it

    reference = start(tmp_path / "reference", env, tmp_path / "reference.log")
    run = tmp_path / "run"

    # 1. killed inside protograsps, after some objects
    job = start(run, env, tmp_path / "first.log")
    kill_when(job, lambda: len(finished_objects(run)) >= 2, "two objects fitted")
    kept = finished_objects(run)
    assert 2 <= len(kept) < OBJECTS and not (run / "protograsps" / "done.json").exists()

    # 2. resumed: the fitted objects are kept, the others fitted; killed inside visual_learning
    log = tmp_path / "second.log"
    job = start(run, env, log)
    kill_when(job, lambda: VALIDATING in log.read_text(errors="replace"), "visual_learning validating")
    assert {k: v for k, v in finished_objects(run).items() if k in kept} == kept  # not refitted, not rewritten
    assert len(finished_objects(run)) == OBJECTS
    assert (run / "categorize" / "done.json").is_file() and not (run / "visual_learning" / "done.json").exists()
    markers = {s: (run / s / "done.json").stat().st_mtime_ns for s in ("dataset", "protograsps", "categorize")}

    # 3. resumed again: the finished stages are skipped, visual_learning runs to the end
    log = tmp_path / "third.log"
    job = start(run, env, log)
    assert job.wait(600) == 0, log.read_text()
    out = log.with_suffix(".out").read_text() + log.read_text()
    for stage in ("protograsps", "categorize"):
        assert f"stage {stage}: already done" in out
    assert {s: (run / s / "done.json").stat().st_mtime_ns for s in markers} == markers

    assert reference.wait(600) == 0, (tmp_path / "reference.log").read_text()
    ref = tmp_path / "reference"
    assert proto_grasps(run) == proto_grasps(ref)
    for name in ("categories.csv", "similarity.csv", "grasp_types.csv"):
        assert (run / "categorize" / name).read_bytes() == (ref / "categorize" / name).read_bytes(), name
    with open(run / "categorize" / "categories.csv") as fh:
        assert len(list(csv.DictReader(fh))) == OBJECTS
    bank, summary = load_bank(run / "visual_learning")  # the real artefacts pass the content checks
    ref_bank, ref_summary = load_bank(ref / "visual_learning")
    assert len(bank) >= 2, "too few shape models learned for the comparison to say much"
    same(bank.state_dict(), ref_bank.state_dict())
    assert summary == ref_summary
    same(load_alignments(run / "categorize" / "alignments.pt"), load_alignments(ref / "categorize" / "alignments.pt"),
         "alignments")
    same(torch.load(run / "protograsps" / "models.pt", weights_only=True),
         torch.load(ref / "protograsps" / "models.pt", weights_only=True), "models")
    assert sorted(os.listdir(run / "visual_learning")) == sorted(os.listdir(ref / "visual_learning"))
