"""The README's cross-validation recipes, run as written (read from README.md) on a small configuration.

Each recipe line is taken from the README, its fold range shortened and a small data set appended; the
rest (the parallel launcher, the stages, the summarize step) is the README's own text, so a recipe that
breaks after the README's install breaks here.
"""

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
POSES = ["data.synthetic.categories=[mug,hammer]", "data.synthetic.objects_per_category=3",
         "data.synthetic.samples_per_type=40", "protograsps.restarts=6", "protograsps.max_components=3",
         "protograsps.figures=false", "categorize.n_starts=8", "categorize.steps=20", "progress=false"]
IMAGED = ["visual_learning.filtering.max_validation_images=4", "visual_learning.learning.min_fragments=1",
          "visual_learning.figures=false", "evaluate.draws=2", "progress=false"]


def recipe(pattern: str) -> list[list[str]]:
    """The README's shell lines that match, as argument lists (the CLI's own arguments only)."""
    lines = [ln.strip() for ln in README.read_text(encoding="utf-8").splitlines()]
    found = [shlex.split(ln) for ln in lines if re.search(pattern, ln) and "graspnet-affordance" in ln]
    assert found, f"README.md has no command matching {pattern!r}"
    return [args[args.index("graspnet-affordance") + 1:] for args in found]


def run(args: list[str], cwd: Path, env: dict) -> subprocess.CompletedProcess:
    r = subprocess.run([sys.executable, "-m", "graspnet_affordance.cli", *args], cwd=cwd, env=env,
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    return r


def shorten(args: list[str], sweep: Path, folds: str) -> list[str]:
    out = []
    for a in args:
        if a.startswith(("data.fold=", "data.test_object=")):
            a = a.split("=")[0] + "=" + folds
        if a.startswith("hydra.sweep.dir="):
            a = f"hydra.sweep.dir={sweep}"
        out.append(a)
    return out


@pytest.fixture
def env(tmp_path):
    import os

    return {**os.environ, "OMP_NUM_THREADS": "1", "GRASPNET_CACHE": str(tmp_path / "cache"), "HYDRA_FULL_ERROR": "1"}


@pytest.mark.slow
def test_categorisation_cross_validation_recipe(tmp_path, env):
    sweep_line, summarize_line = recipe(r"-m .*data\.n_train_folds=9\b")[0], recipe(r"summarize.*train9")[0]
    sweep = tmp_path / "cv"
    run(shorten(sweep_line, sweep, "0,1") + POSES + ["data.synthetic.views_per_type=0"], tmp_path, env)
    jobs = sorted(p for p in sweep.iterdir() if (p / "categorize" / "done.json").exists())
    assert len(jobs) == 2
    run([a if not a.startswith("summarize.sweep_dir=") else f"summarize.sweep_dir={sweep}" for a in summarize_line]
        + [f"hydra.run.dir={tmp_path / 'summary'}"], tmp_path, env)
    summary = json.loads((sweep / "summary.json").read_text())["groups"]
    assert summary["9"]["folds"] == [0, 1] and 0.0 <= summary["9"]["adjusted_rand_index"]["mean"] <= 1.0


@pytest.mark.slow
def test_leave_one_object_out_recipe(tmp_path, env):
    loo_line = recipe(r"task\.stages=\[visual_learning,evaluate\]")[0]
    summarize_line = recipe(r"summarize.*outputs/loo")[0]
    gen = tmp_path / "gen"
    run(["task=generate", f"hydra.run.dir={gen}", "data.synthetic.views_per_type=4", *POSES], tmp_path, env)
    args = [f"data.root={gen / 'dataset'}" if a == "data.root=DATASET" else a for a in loo_line]
    assert f"data.root={gen / 'dataset'}" in args
    sweep = tmp_path / "loo"
    run(shorten(args, sweep, "0,1") + IMAGED + POSES[3:], tmp_path, env)
    jobs = sorted(p for p in sweep.iterdir() if (p / "evaluate" / "done.json").exists())
    assert len(jobs) == 2
    for job in jobs:  # every job has a bank and a camera: its proposer runs from the run alone
        from graspnet_affordance.proposer import GraspProposer

        assert GraspProposer.from_run(job).camera is not None
    run([a if not a.startswith("summarize.sweep_dir=") else f"summarize.sweep_dir={sweep}" for a in summarize_line]
        + [f"hydra.run.dir={tmp_path / 'summary'}"], tmp_path, env)
    evaluation = json.loads((sweep / "evaluation.json").read_text())
    assert (sweep / "evaluation.md").is_file() and evaluation["folds"] == 2
    assert set(evaluation["precision"]) == {"mug", "hammer"}
    # the cluttered condition: the same samples rendered with distractors, the folds' banks (from_run per fold),
    # the test views' images from the cluttered set, no background images
    clutter_line = recipe(r"task\.stages=\[dataset\].*distractors")[0]
    clutter = tmp_path / "clutter"
    run([f"hydra.run.dir={clutter}" if a.startswith("hydra.run.dir=") else a for a in clutter_line]
        + ["data.synthetic.views_per_type=4", *POSES], tmp_path, env)
    eval_line = recipe(r"evaluate\.test_images=")[0]
    swap = {"data.root=DATASET": f"data.root={gen / 'dataset'}",
            "evaluate.test_images=outputs/clutter/dataset": f"evaluate.test_images={clutter / 'dataset'}",
            "from_run=outputs/loo/${data.test_object}": f"from_run={sweep}/${{data.test_object}}"}
    args = [swap.get(a, a) for a in eval_line]
    assert all(v in args for v in swap.values())
    cluttered = tmp_path / "loo_clutter"
    run(shorten(args, cluttered, "0,1") + IMAGED + POSES[3:], tmp_path, env)
    for k in (0, 1):
        job = cluttered / str(k)
        assert not (job / "visual_learning").exists()  # the fold's bank, not a new one
        metrics = json.loads((job / "evaluate" / "metrics.json").read_text())
        plain = json.loads((sweep / str(k) / "evaluate" / "metrics.json").read_text())
        assert metrics["settings"]["evaluate"]["test_images"] == str(clutter / "dataset")
        assert metrics["settings"]["evaluate"]["background"] is False
        assert metrics["images"] == plain["images"] and metrics["split"] == plain["split"]
