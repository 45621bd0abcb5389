"""A run directory records the data set it read, so a proposer built from any run has its camera."""

import json
import time

import numpy as np
import pytest
import torch
from drawn_shapes import drawn_bank, drawn_model
from hydra import compose, initialize_config_dir

from graspnet_affordance.cli import CONF_DIR
from graspnet_affordance.config import register_configs
from graspnet_affordance.data.format import write_dataset
from graspnet_affordance.io import atomic_write_json
from graspnet_affordance.proposer import GraspProposer, run_chain
from graspnet_affordance.synthetic.generator import SyntheticSpec, generate
from graspnet_affordance.tasks import RunContext


def _config(overrides):
    register_configs()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose(config_name="config", overrides=["progress=false", *overrides])


@pytest.fixture(scope="module")
def bank():
    _, book, model = drawn_model()
    return drawn_bank([model], book)


def _finish_visual_learning(ctx, bank):
    out = ctx.run_dir / "visual_learning"
    bank.save(out / "bank.pt")
    atomic_write_json(out / "bank.json", {"models_learned": len(bank)})
    ctx.mark_done("visual_learning", {}, time.time())


def test_directory_and_chained_runs_give_the_proposer_its_camera(tmp_path, bank):
    data = generate(SyntheticSpec(categories=["mug"], objects_per_category=1, samples_per_type=20, views_per_type=0))
    root = tmp_path / "my-set"
    write_dataset(data, root)
    # a stages-only run on a directory data set: no copy of the data set, only the record
    ctx = RunContext(_config(["data=directory", f"data.root={root}"]), tmp_path / "run1")
    d = ctx.dataset()
    record = json.loads((tmp_path / "run1" / "dataset" / "source.json").read_text())
    assert record["root"] == str(root) and record["digest"] == d.digest and record["from_run"] is None
    assert not (tmp_path / "run1" / "dataset" / "dataset.yaml").exists()
    _finish_visual_learning(ctx, bank)
    p = GraspProposer.from_run(tmp_path / "run1", only_kept=False)
    assert p.camera is not None
    np.testing.assert_array_equal(p.camera.P_right, data.camera.P_right)
    assert tuple(p.camera.image_size) == tuple(data.camera.image_size)
    # a run that takes its finished stages from run1: the proposer follows the chain to run1's bank
    ctx2 = RunContext(_config(["data=directory", f"data.root={root}", f"from_run={tmp_path / 'run1'}"]),
                      tmp_path / "run2")
    assert ctx2.is_done("visual_learning") and ctx2.dataset().digest == d.digest
    assert run_chain(tmp_path / "run2") == [tmp_path / "run2", tmp_path / "run1"]
    p2 = GraspProposer.from_run(tmp_path / "run2", only_kept=False)
    np.testing.assert_array_equal(p2.camera.P_left, data.camera.P_left)
    torch.testing.assert_close(p2.bank.points, bank.points, rtol=0, atol=0)
    # a run taking its stages from run2 finds visual learning two links up (run2 recorded run1), and learns nothing
    ctx2.dataset()
    ctx3 = RunContext(_config(["data=directory", f"data.root={root}", f"from_run={tmp_path / 'run2'}"]),
                      tmp_path / "run3")
    assert ctx3.is_done("visual_learning")
    assert ctx3.stage_dir("visual_learning") == tmp_path / "run1" / "visual_learning"
    assert not (tmp_path / "run3" / "visual_learning").exists()


def test_a_synthetic_run_without_its_own_copy_records_the_cached_set(tmp_path, bank):
    small = ["data.synthetic.categories=[mug]", "data.synthetic.objects_per_category=1",
             "data.synthetic.samples_per_type=20", "data.synthetic.views_per_type=0"]
    ctx = RunContext(_config(small), tmp_path / "run")
    d = ctx.dataset()  # from the cache: task=visual_learning alone reads the data set so
    record = json.loads((tmp_path / "run" / "dataset" / "source.json").read_text())
    assert record["digest"] == d.digest and record["camera"]["P_left"] == d.camera.to_yaml()["P_left"]
    _finish_visual_learning(ctx, bank)
    assert GraspProposer.from_run(tmp_path / "run", only_kept=False).camera is not None
    # a damaged record is refused by name, not half used
    (tmp_path / "run" / "dataset" / "source.json").write_text(json.dumps({**record, "camera": {"P_left": [1]}}))
    from graspnet_affordance.data.format import DatasetFormatError

    with pytest.raises(DatasetFormatError, match="source.json"):
        GraspProposer.from_run(tmp_path / "run", only_kept=False)
