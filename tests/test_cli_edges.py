"""The CLI at its edges: bad starts leave nothing behind, one progress system on stderr, TensorBoard as a user
reads it."""

import re
import subprocess
import sys

import numpy as np
import pytest
import yaml

from graspnet_affordance.data.images import ImageProblem

TINY_IMAGED = ["data.synthetic.categories=[mug]", "data.synthetic.objects_per_category=3",
               "data.synthetic.samples_per_type=40", "data.synthetic.views_per_type=4", "protograsps.restarts=4",
               "protograsps.max_components=3", "categorize.n_starts=4", "categorize.steps=10",
               "visual_learning.learning.min_fragments=2", "visual_learning.filtering.max_validation_images=4",
               "visual_learning.figures=false", "evaluate.max_images=4", "evaluate.draws=2"]
BAR = re.compile(r"\d+%\||\d+it \[|it/s\]")


def run_cli(args, env, cwd):
    return subprocess.run([sys.executable, "-m", "graspnet_affordance.cli", *args], capture_output=True, text=True,
                          env=env, cwd=cwd, timeout=900)


@pytest.mark.parametrize("args, named", [
    (["from_run={empty}"], "no finished stage there"),
    (["data=directory", "data.root={file}"], "is not a directory"),
    (["visual_learning.detection.prune_after=2"], "visual_learning.detection"),
    (["evaluate.test_images={empty}"], "evaluate.test_images"),
])
def test_a_refused_start_is_one_line_and_leaves_no_run_directory(tmp_path, cli_env, args, named):
    (tmp_path / "empty").mkdir()
    (tmp_path / "file").write_text("not a data set\n")
    args = [a.format(empty=tmp_path / "empty", file=tmp_path / "file") for a in args]
    r = run_cli(["task=describe", *args], cli_env, tmp_path)
    assert r.returncode == 2 and r.stderr.strip().splitlines()[-1].startswith("error: "), r.stderr
    assert named in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "outputs").exists() or not any((tmp_path / "outputs").rglob("*")), \
        list((tmp_path / "outputs").rglob("*"))


def test_image_problems_print_plain_names():
    err = ImageProblem(np.str_("mug_1/top/003"), np.str_("img_obj_left"), "image file not found: x.png", "missing")
    assert "np.str_" not in str(err) and "'mug_1/top/003'" in str(err) and err.sample_id == "mug_1/top/003"


def _single_point_tags(run):
    from tensorboard.backend.event_processing.event_multiplexer import EventMultiplexer

    mux = EventMultiplexer().AddRunsFromDirectory(str(run / "tensorboard"))
    mux.Reload()
    counts = {}
    for name in mux.Runs():
        for tag in mux.Runs()[name].get("scalars", []):
            counts[tag] = counts.get(tag, 0) + len(mux.Scalars(name, tag))
    return counts


# The run's headline numbers: the scalars that are one value per run.
HEADLINES = re.compile(r"^(categorize/(rand_index|adjusted_rand_index|categories_found|grasp_type_ari_mean)"
                       r"|evaluate/(top1_correct|top1_matched|hypotheses|seconds_per_view)|evaluate_(precision|coverage)/.*"
                       r"|hparams/.*)$")


@pytest.mark.slow
def test_one_progress_bar_per_long_step_on_stderr_and_tensorboard_as_users_read_it(tmp_path, cli_env):
    shown = run_cli(["task=pipeline", *TINY_IMAGED, f"hydra.run.dir={tmp_path / 'shown'}"], cli_env, tmp_path)
    assert shown.returncode == 0, shown.stderr[-3000:]
    for label in ("dataset: rendering triplets", "protograsps: objects", "categorize: pair blocks",
                  "grasp regions", "visual_learning: training fragments", "visual_learning: codebooks",
                  "visual_learning: validation images", "evaluate: test views"):
        assert label in shown.stderr, label
    assert not BAR.search(shown.stdout), shown.stdout[-2000:]  # no bar on stdout
    assert "DataLoader 0" not in shown.stderr + shown.stdout and "More than 20 figures" not in shown.stderr
    assert (tmp_path / "shown" / "graspnet-affordance.log").is_file()  # the job's name, not "cli"
    hidden = run_cli(["task=pipeline", *TINY_IMAGED, "progress=false", f"hydra.run.dir={tmp_path / 'hidden'}"],
                     cli_env, tmp_path)
    assert hidden.returncode == 0, hidden.stderr[-3000:]
    assert not BAR.search(hidden.stderr + hidden.stdout), (hidden.stderr + hidden.stdout)[-2000:]
    run = tmp_path / "shown"
    hparams = yaml.safe_load((run / "tensorboard" / "hparams.yaml").read_text())
    assert hparams["data"]["synthetic"]["categories"] == ["mug"] and hparams["protograsps"]["restarts"] == 4
    single = sorted(t for t, n in _single_point_tags(run).items() if n == 1 and not HEADLINES.match(t))
    assert not single, single
