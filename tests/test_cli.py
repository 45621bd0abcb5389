"""The command line: typed configs, clear errors, every task on data it did not generate."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from graspnet_affordance.cli import CONF_DIR
from graspnet_affordance.config import register_configs
from graspnet_affordance.data.format import GraspDataset, read_dataset, write_dataset

TINY = ["data.synthetic.categories=[mug,ball]", "data.synthetic.objects_per_category=2",
        "data.synthetic.samples_per_type=20"]


def run_cli(args, env, cwd):
    return subprocess.run([sys.executable, "-m", "graspnet_affordance.cli", *args], capture_output=True, text=True,
                          env=env, cwd=cwd, timeout=600)


def foreign_dataset(root):
    """A data set no generator of ours wrote: other categories, labels, sizes and units of spread."""
    rng = np.random.default_rng(7)
    ids, objs, cats, labels, ps, qs = [], [], [], [], [], []
    for cat, n_obj, n_types in (("pliers", 3, 3), ("kettle", 2, 2)):
        for k in range(n_obj):
            for t in range(n_types):
                n = 30 + 7 * t
                centre = rng.normal(0, 0.1, 3)
                q0 = rng.normal(size=4)
                q = q0 + rng.normal(0, 0.05, (n, 4))
                ids += [f"{cat}{k}-{t}-{i}" for i in range(n)]
                objs += [f"{cat}-{k}"] * n
                cats += [cat] * n
                labels += [f"type{t}"] * n
                ps.append(centre + rng.normal(0, 0.02, (n, 3)))
                qs.append(q / np.linalg.norm(q, axis=1, keepdims=True))
    data = GraspDataset(root=None, name="foreign", units="metres", sample_id=np.array(ids), object_id=np.array(objs),
                        hand_p=np.concatenate(ps), hand_q=np.concatenate(qs), category=np.array(cats),
                        grasp_label=np.array(labels))
    write_dataset(data, root)
    return root


def test_configs_compose_with_types():
    register_configs()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="config")
        assert cfg.task.name == "pipeline" and cfg.data.source == "synthetic" and cfg.data.n_train_folds == 9
        for task in ("generate", "describe", "pipeline"):
            assert compose(config_name="config", overrides=[f"task={task}"]).task.name == task
        cfg = compose(config_name="config", overrides=["data=directory", "data.root=/x"])
        assert cfg.data.root == "/x"
        with pytest.raises(Exception, match="fodl"):
            compose(config_name="config", overrides=["data.fodl=3"])
        with pytest.raises(Exception, match="fold"):
            compose(config_name="config", overrides=["data.fold=abc"])


@pytest.mark.slow
def test_generate_then_describe_the_written_set(tmp_path, cli_env):
    run = tmp_path / "run"
    r = run_cli(["task=generate", f"hydra.run.dir={run}", *TINY], cli_env, tmp_path)
    assert r.returncode == 0, r.stderr
    assert "4 objects" in r.stdout and "2 categories" in r.stdout
    data = read_dataset(run / "dataset")
    assert len(data) == 2 * 20 * (2 + 1)
    r = run_cli(["task=describe", "data=directory", f"data.root={run / 'dataset'}", f"hydra.run.dir={tmp_path / 'd'}"],
                cli_env, tmp_path)
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "d" / "describe" / "summary.json").read_text())
    assert summary["objects"] == 4 and summary["categories"]["mug"] == ["mug_1", "mug_2"]
    assert list((tmp_path / "d" / "tensorboard").glob("events.*"))


@pytest.mark.slow
def test_broken_data_set_one_line_no_traceback(tmp_path, cli_env):
    root = foreign_dataset(tmp_path / "set")
    text = (root / "samples.csv").read_text().splitlines()
    cells = text[3].split(",")
    cells[text[0].split(",").index("hand_qx")] = "oops"
    text[3] = ",".join(cells)
    (root / "samples.csv").write_text("\n".join(text) + "\n")
    r = run_cli(["task=describe", "data=directory", f"data.root={root}", f"hydra.run.dir={tmp_path / 'r'}"],
                cli_env, tmp_path)
    assert r.returncode != 0
    assert "Traceback" not in r.stderr
    errors = [line for line in r.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "samples.csv" in errors[0] and "hand_qx" in errors[0] and "pliers0-0-2" in errors[0]


@pytest.mark.slow
def test_pipeline_runs_on_foreign_data(tmp_path, cli_env):
    root = foreign_dataset(tmp_path / "set")
    r = run_cli(["data=directory", f"data.root={root}", f"hydra.run.dir={tmp_path / 'r'}"], cli_env, tmp_path)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "r" / "dataset" / "done.json").is_file()
    assert "5 objects" in r.stdout
    # no images: the visual stages are skipped with a warning, the headline summary names the pose stages
    assert "stages visual_learning, evaluate skipped" in r.stdout + r.stderr
    assert not (tmp_path / "r" / "visual_learning").exists()
    summary = (tmp_path / "r" / "summary.md").read_text()
    assert "proto-grasps: 5 objects" in summary and "categories:" in summary and "## Summary" in r.stdout


@pytest.mark.slow
@pytest.mark.parametrize("launcher", ["local", "parallel"])
def test_multirun_sweep(tmp_path, cli_env, launcher):
    r = run_cli(["-m", f"hydra/launcher={launcher}", "task=describe", "data.fold=0,1", *TINY,
                 f"hydra.sweep.dir={tmp_path / 'm'}"], cli_env, tmp_path)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (tmp_path / "m").iterdir() if p.is_dir()) == ["0", "1"]
    assert (tmp_path / "m" / "1" / "describe" / "summary.json").is_file()


def test_slurm_launcher_config_composes():
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    register_configs()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=["hydra/launcher=slurm"], return_hydra_config=True)
        assert cfg.hydra.launcher._target_.endswith("SlurmLauncher") and cfg.hydra.launcher.cpus_per_task == 2


def one_error_line(r) -> str:
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    errors = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(errors) == 1 and errors[0].startswith("error: "), r.stderr
    return errors[0]


@pytest.mark.slow
def test_binary_samples_csv_one_line(tmp_path, cli_env):
    root = foreign_dataset(tmp_path / "set")
    raw = (root / "samples.csv").read_bytes()
    (root / "samples.csv").write_bytes(raw[:500] + bytes(range(128, 256)) + raw[500:])
    r = run_cli(["task=describe", "data=directory", f"data.root={root}", f"hydra.run.dir={tmp_path / 'r'}"],
                cli_env, tmp_path)
    assert "samples.csv: not UTF-8 text: byte 0x80 at offset 500" in one_error_line(r)


@pytest.mark.slow
def test_damaged_or_outdated_stage_one_line_naming_file_and_stage(tmp_path, cli_env):
    from graspnet_affordance.tasks import RunContext
    from graspnet_affordance.tasks.protograsps import run_protograsps

    root = foreign_dataset(tmp_path / "set")
    args = ["task=categorize", "data=directory", f"data.root={root}", f"hydra.run.dir={tmp_path / 'run'}"]
    register_configs()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=args[1:3] + ["protograsps.restarts=2", "protograsps.steps=4",
                                                                   "protograsps.max_components=2", "progress=false",
                                                                   "protograsps.figures=false"])
    ctx = RunContext(cfg, tmp_path / "run")
    run_protograsps(ctx)
    ctx.close()
    models = tmp_path / "run" / "protograsps" / "models.pt"
    intact = models.read_bytes()
    models.write_bytes(intact[: len(intact) // 2])
    line = one_error_line(run_cli(args, cli_env, tmp_path))
    assert f"{models}: " in line and "rerun stage 'protograsps'" in line, line
    # intact again, but the data set changed since the stage ran: not reused
    models.write_bytes(intact)
    (root / "samples.csv").write_text((root / "samples.csv").read_text().replace("pliers0-0-0,", "pliers0-0-0b,"))
    line = one_error_line(run_cli(args, cli_env, tmp_path))
    assert "protograsps/done.json: the stage ran on another data set" in line and "rerun stage 'protograsps'" in line


@pytest.mark.parametrize("override, named", [("visual_learning.detection.hypotheses=sliding", "hypotheses"),
                                             ("evaluate.proposer.stereo=both", "stereo"),
                                             ("evaluate.match=any", "evaluate.match")])
def test_a_detector_option_of_the_wrong_name_is_one_line(tmp_path, cli_env, override, named):
    task = "task=evaluate" if override.startswith("evaluate") else "task=visual_learning"
    line = one_error_line(run_cli([task, override, *TINY, f"hydra.run.dir={tmp_path / 'r'}"], cli_env, tmp_path))
    assert named in line, line


def test_the_cli_returns_the_objective_a_sweep_optimises(tmp_path, cli_env):
    """cli._main returns task.objective (default: the task's headline); a wrong key is one line."""
    from graspnet_affordance.cli import _main

    register_configs()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=["task=protograsps", *TINY, "data.synthetic.views_per_type=0",
                                                       "protograsps.restarts=4", "progress=false",
                                                       "protograsps.figures=false"], return_hydra_config=True)
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import open_dict

    with open_dict(cfg):
        cfg.hydra.runtime.output_dir = str(tmp_path / "r")
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        del cfg["hydra"]
    import os

    old = os.environ.get("GRASPNET_CACHE")
    os.environ["GRASPNET_CACHE"] = cli_env["GRASPNET_CACHE"]
    try:
        value = _main(cfg)
        done = json.loads((tmp_path / "r" / "protograsps" / "done.json").read_text())
        assert value == done["mean_test_log_likelihood"]  # the headline of the proto-grasp stage
        # the HParams entry leads with the job's overrides, each a column with the configuration's value
        from tensorboard.backend.event_processing.event_file_loader import EventFileLoader
        from tensorboard.plugins.hparams import plugin_data_pb2

        hp = {}
        for f in (tmp_path / "r" / "tensorboard").glob("events.out.tfevents.*"):
            for event in EventFileLoader(str(f)).Load():
                for v in event.summary.value:
                    if v.tag == "_hparams_/session_start_info":
                        hp = plugin_data_pb2.HParamsPluginData.FromString(
                            v.metadata.plugin_data.content).session_start_info.hparams
        assert hp["_data.synthetic.objects_per_category"].number_value == 2
        assert hp["_task"].string_value == "protograsps"
        assert hp["_data.synthetic.categories"].string_value == "['mug', 'ball']"
        cfg.task.objective = "protograsps.mean_components"
        assert _main(cfg) == done["mean_components"]  # the stage is done: read back from done.json
    finally:
        if old is None:
            os.environ.pop("GRASPNET_CACHE", None)
        else:
            os.environ["GRASPNET_CACHE"] = old
    r = run_cli(["task=protograsps", *TINY, "data.synthetic.views_per_type=0", "task.objective=protograsps.nope",
                 "progress=false", f"hydra.run.dir={tmp_path / 'r'}"], cli_env, tmp_path)
    assert "task.objective=protograsps.nope: protograsps has no 'nope'; it has " in one_error_line(r)


@pytest.mark.slow
def test_an_optuna_sweep_of_zeta_maximises_the_proto_grasp_likelihood(tmp_path, cli_env):
    """The README's sweep recipe: Hydra's Optuna sweeper over protograsps.zeta; its best value is the best of
    the trials' own done.json records."""
    pytest.importorskip("hydra_plugins.hydra_optuna_sweeper")
    import yaml

    sweep = tmp_path / "s"
    r = run_cli(["-m", "hydra/sweeper=optuna", "hydra.sweeper.n_trials=3", "hydra.sweeper.direction=maximize",
                 "hydra.sweeper.sampler.seed=0", "protograsps.zeta=interval(1.0,8.0)", "task=protograsps", *TINY,
                 "data.synthetic.views_per_type=0", "protograsps.restarts=4", "protograsps.figures=false",
                 "progress=false", f"hydra.sweep.dir={sweep}"], cli_env, tmp_path)
    assert r.returncode == 0, r.stderr
    trials = [json.loads((d / "protograsps" / "done.json").read_text())["mean_test_log_likelihood"]
              for d in sorted(sweep.iterdir()) if (d / "protograsps" / "done.json").is_file()]
    assert len(trials) == 3
    best = yaml.safe_load((sweep / "optimization_results.yaml").read_text())
    assert best["best_value"] == pytest.approx(max(trials), rel=1e-12)
    assert 1.0 <= best["best_params"]["protograsps.zeta"] <= 8.0


@pytest.mark.slow
def test_a_sharded_categorisation_gives_the_unsharded_similarities_and_categories(tmp_path, cli_env):
    """The README's sharding recipe on a small set: proto-grasps once, two shard jobs through the joblib
    launcher writing disjoint pair blocks into one folder, a final run assembling them (computing none);
    its similarity.csv and categories.csv are the unsharded run's, byte for byte."""
    small = ["data.synthetic.categories=[mug,ball,glass]", "data.synthetic.objects_per_category=2",
             "data.synthetic.samples_per_type=30", "data.synthetic.views_per_type=0", "progress=false",
             "protograsps.restarts=4", "protograsps.figures=false", "categorize.n_starts=8", "categorize.steps=20",
             "categorize.block_size=2"]
    pose = tmp_path / "pose"
    r = run_cli(["task=protograsps", *small, f"hydra.run.dir={pose}"], cli_env, tmp_path)
    assert r.returncode == 0, r.stderr
    blocks = tmp_path / "blocks"
    common = [*small, f"from_run={pose}", f"categorize.blocks_dir={blocks}"]
    r = run_cli(["-m", "hydra/launcher=parallel", "hydra.launcher.n_jobs=2", "task=categorize", *common,
                 "categorize.shards=2", "categorize.shard=0,1", f"hydra.sweep.dir={tmp_path / 'shards'}"],
                cli_env, tmp_path)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in blocks.iterdir()) == [f"block_{k:04d}.pt" for k in range(3)]  # 6 objects / 2
    assert not (tmp_path / "shards" / "0" / "categorize" / "done.json").exists()  # a shard does not cluster
    r = run_cli(["task=categorize", *common, f"hydra.run.dir={tmp_path / 'final'}"], cli_env, tmp_path)
    assert r.returncode == 0, r.stderr
    assert "pair block" not in (tmp_path / "final" / "graspnet-affordance.log").read_text()  # nothing left to compute
    r = run_cli(["task=categorize", *small, f"from_run={pose}", f"hydra.run.dir={tmp_path / 'whole'}"], cli_env,
                tmp_path)
    assert r.returncode == 0, r.stderr
    for name in ("similarity.csv", "categories.csv"):
        assert (tmp_path / "final" / "categorize" / name).read_bytes() == \
            (tmp_path / "whole" / "categorize" / name).read_bytes()
    r = run_cli(["task=categorize", *small, f"from_run={pose}", "categorize.shards=2", "categorize.shard=2",
                 f"hydra.run.dir={tmp_path / 'bad'}"], cli_env, tmp_path)
    assert "categorize.shard must lie in [0, categorize.shards)" in one_error_line(r)


@pytest.mark.parametrize("override, named", [
    ("data.synthetic.distractors=-1", "data.synthetic: distractors must be >= 0"),
    ("data.synthetic.objects_per_category=0", "data.synthetic: objects_per_category and samples_per_type"),
    ("data.synthetic.categories=[teapot]", "data.synthetic: unknown categories ['teapot']"),
    ("data.fold=12", "data.fold=12: must be in [0, data.n_folds) = [0, 10)"),
    ("data.n_train_folds=0", "data.n_train_folds=0: must be in [1, data.n_folds - 1]"),
    ("data.n_folds=1", "data.n_folds=1: must be an integer >= 2"),
    ("protograsps.max_components=0", "protograsps.max_components=0: must be >= 1"),
    ("protograsps.restarts=0", "protograsps.restarts=0: must be >= 1"),
    ("protograsps.zeta=-1", "protograsps.zeta=-1.0: must be > 0"),
    ("categorize.block_size=-2", "categorize.block_size=-2: must be >= 0"),
    ("categorize.screen.margin=-1", "categorize.screen.margin=-1.0: must be >= 0"),
    ("categorize.screen.repair_common=-1", "categorize.screen.repair_common=-1: must be >= 0"),
    ("evaluate.draws=-1", "evaluate.draws=-1: must be >= 0"),
    ("trainer.accelerator=tpu", "trainer.accelerator=tpu: must be one of auto, cpu, cuda, gpu"),
    ("trainer.devices=2", "trainer.devices=2: the stages run on one device"),
    ("trainer.precision=16-mixed", "trainer.precision=16-mixed: must be null"),
    pytest.param("trainer.accelerator=cuda", "trainer.accelerator=cuda, but torch finds no CUDA device",
                 marks=pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")),
])
def test_a_setting_out_of_range_is_one_line_before_any_work(override, named):
    from graspnet_affordance.config import check_config
    from graspnet_affordance.errors import UserError

    register_configs()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=[override])
        check_config(compose(config_name="config"))  # the defaults pass
    with pytest.raises(UserError) as err:
        check_config(cfg)
    assert str(err.value).startswith(named)


@pytest.mark.parametrize("override, named", [("data.synthetic.categories=[teapot]", "data.synthetic: unknown"),
                                             ("protograsps.restarts=0", "protograsps.restarts=0")])
def test_a_setting_out_of_range_through_the_cli(tmp_path, cli_env, override, named):
    r = run_cli(["task=protograsps", *TINY, override, f"hydra.run.dir={tmp_path / 'r'}"], cli_env, tmp_path)
    assert one_error_line(r).startswith(f"error: {named}") and not (tmp_path / "r" / "protograsps").exists()


@pytest.mark.parametrize("args, named", [
    (["task.name=fit"], "error: task.name=fit: must be one of pipeline"),
    (["task.stages=[protograsps,clustering]"], "error: task.stages: unknown stage(s) ['clustering']"),
    (["from_run=/no/such/run"], "error: from_run=/no/such/run: no such run directory"),
    (["data=directory", "data.root=/no/such/set"], "error: /no/such/set: data set directory does not exist"),
    (["categorize.n_starts=0"], "error: categorize: "),
    (["categorize.prune=sometimes"], "error: categorize.prune must be true, false or auto"),
    (["visual_learning.detection.dtype=float16"], "error: visual_learning.detection.dtype: float32 or float64"),
    (["visual_learning.grasp_types=mine"], "error: visual_learning.grasp_types must be one of"),
    (["assessment.iou_threshold=2"], "error: assessment: need 0 <= iou_threshold < 1"),
    (["evaluate.proposer.disparity_steps=0"], "error: evaluate.proposer: "),
    (["trainer.accelerator=tpu"], "error: trainer.accelerator=tpu"),
])
def test_each_class_of_bad_setting_is_one_line_and_exit_2_before_any_work(tmp_path, cli_env, args, named):
    """Whichever stage reads a setting, a bad one stops the main job at start: one line naming the key, exit
    code 2, no traceback, and nothing computed (no stage directory in the run)."""
    run = tmp_path / "r"
    line = one_error_line(run_cli([*args, *TINY, f"hydra.run.dir={run}"], cli_env, tmp_path))
    assert line.startswith(named), line
    made = [p.name for p in run.iterdir() if p.is_dir()] if run.exists() else []
    assert set(made) <= {".hydra"}, made
