"""Protograsps and categorize stages end to end on small data, and the multirun summary."""

import csv
import dataclasses
import json

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from graspnet_affordance.cli import CONF_DIR
from graspnet_affordance.config import register_configs
from graspnet_affordance.errors import UserError
from graspnet_affordance.mixtures import PoseMixture
from graspnet_affordance.tasks import RunContext
from graspnet_affordance.tasks.pipeline import run_stage
from graspnet_affordance.tasks.protograsps import load_models, run_protograsps
from graspnet_affordance.tasks.summarize import run_summarize
from graspnet_affordance.tasks.visual_learning import grasp_groups

SMALL = ["data.synthetic.categories=[mug,hammer]", "data.synthetic.objects_per_category=3",
         "data.synthetic.samples_per_type=60", "protograsps.restarts=12", "protograsps.max_components=5",
         "protograsps.figures=false", "categorize.n_starts=12", "categorize.steps=40", "progress=false",
         "data.synthetic.views_per_type=0"]


def run_categorize(ctx):  # the stage with its prerequisites (the proto-grasps), as task=categorize runs it
    return run_stage(ctx, "categorize")


def run_visual_learning(ctx):
    return run_stage(ctx, "visual_learning")


def config(overrides):
    register_configs()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose(config_name="config", overrides=overrides)


@pytest.mark.slow
def test_protograsps_then_categorize(tmp_path):
    ctx = RunContext(config(SMALL), tmp_path)
    summary = run_protograsps(ctx)
    assert summary["objects"] == 6
    out = tmp_path / "protograsps"
    records = json.loads((out / "proto_grasps.json").read_text())["objects"]
    for r in records:
        assert len(r["icl"]) == 5 and len(r["components"]) == r["n_components"]
        assert abs(sum(c["weight"] for c in r["components"]) - 1) < 1e-6
        assert all(np.isfinite(r[k]) for k in ("train_log_likelihood", "val_log_likelihood", "test_log_likelihood"))
    # Mugs have a rotationally symmetric top grasp and a unidirectional handle grasp.
    mug = next(r for r in records if r["object_id"] == "mug_1")
    assert sorted(c["family"] for c in mug["components"]) == ["girdle", "watson"]
    models = load_models(out)
    assert isinstance(models["mug_1"], PoseMixture)
    state = torch.load(out / "models.pt", weights_only=True)
    assert set(state) == {f"{c}_{k}" for c in ("mug", "hammer") for k in (1, 2, 3)}

    # A second call resumes from the per-object files: same results, nothing refitted.
    stamp = {p.name: p.stat().st_mtime_ns for p in (out / "objects").iterdir()}
    again = run_protograsps(RunContext(config(SMALL), tmp_path))
    assert again["mean_components"] == summary["mean_components"]
    assert {p.name: p.stat().st_mtime_ns for p in (out / "objects").iterdir()} == stamp

    metrics = run_categorize(ctx)
    ctx.close()
    out = tmp_path / "categorize"
    assert metrics["rand_index"] == 1.0 and metrics["categories_found"] == 2
    with open(out / "categories.csv") as fh:
        rows = list(csv.DictReader(fh))
    found = {r["object_id"]: r["category"] for r in rows}
    assert len({found[f"mug_{k}"] for k in (1, 2, 3)}) == 1 and found["mug_1"] != found["hammer_1"]
    with open(out / "similarity.csv") as fh:
        sim = list(csv.reader(fh))
    assert len(sim) == 7 and len(sim[0]) == 7
    L = np.array([[float(v) for v in row[1:]] for row in sim[1:]])
    assert np.isfinite(L).all()
    align = torch.load(out / "alignments.pt", weights_only=True)
    assert align["T"].shape == (6, 6, 4, 4) and align["S"].shape == (6, 6, 4, 4)
    with open(out / "grasp_types.csv") as fh:
        types = list(csv.DictReader(fh))
    # Every sample of the data set has a learned grasp type, and they agree with the demonstrated labels.
    d = ctx.dataset()
    assert sorted(r["sample_id"] for r in types) == sorted(map(str, d.sample_id))
    groups, mode = grasp_groups(ctx, d, "learned")
    assert mode == "learned" and groups.shape == (len(d),)
    from sklearn.metrics import adjusted_rand_score

    truth = np.char.add(np.char.add(d.category.astype(str), "/"), d.grasp_label.astype(str))
    assert adjusted_rand_score(truth, groups) > 0.9
    assert grasp_groups(ctx, d, "auto") == (None, "labels")
    unlabelled = dataclasses.replace(d, grasp_label=None)
    auto, mode = grasp_groups(ctx, unlabelled, "auto")
    assert mode == "learned" and np.array_equal(auto, groups)
    with pytest.raises(UserError, match="no grasp_label column"):
        grasp_groups(ctx, unlabelled, "labels")
    assert (out / "metrics.json").is_file() and list((tmp_path / "tensorboard").glob("events.*"))


def test_summarize_aggregates_jobs(tmp_path):
    for job, (n, fold, ari) in enumerate([(3, 0, 0.7), (3, 1, 0.9), (9, 0, 1.0), (9, 1, 1.0)]):
        d = tmp_path / "sweep" / str(job)
        (d / "categorize").mkdir(parents=True)
        (d / ".hydra").mkdir()
        (d / ".hydra" / "config.yaml").write_text(f"data:\n  fold: {fold}\n  n_train_folds: {n}\n")
        (d / "categorize" / "metrics.json").write_text(json.dumps({"rand_index": ari, "adjusted_rand_index": ari}))
    ctx = RunContext(config([f"summarize.sweep_dir={tmp_path / 'sweep'}", "task=summarize"]), tmp_path / "run")
    summary = run_summarize(ctx)
    ctx.close()
    assert summary["3"]["adjusted_rand_index"]["mean"] == pytest.approx(0.8)
    assert summary["3"]["adjusted_rand_index"]["std"] == pytest.approx(0.1)
    assert summary["9"]["rand_index"]["mean"] == 1.0 and summary["9"]["folds"] == [0, 1]
    assert (tmp_path / "sweep" / "summary.png").is_file() and (tmp_path / "sweep" / "summary.md").is_file()


def test_summarize_tests_top1_against_the_baselines(tmp_path):
    from scipy import stats

    from graspnet_affordance.tasks.evaluate import BASELINES, TOP

    rng = np.random.default_rng(0)
    top1 = rng.uniform(0.5, 0.8, 5)
    base = {b: rng.uniform(0.1, 0.6, 5) for b in BASELINES}
    deeper = {n: top1 + rng.uniform(0.0, 0.2, 5) for n in TOP[1:]}  # Top N at least Top 1
    for k in range(5):
        d = tmp_path / "sweep" / str(k)
        (d / "evaluate").mkdir(parents=True)
        (d / ".hydra").mkdir()
        (d / ".hydra" / "config.yaml").write_text(f"data:\n  test_object: {k}\n")
        cat = {"top1": {"precision": float(top1[k])}} | {n: {"precision": float(v[k])} for n, v in deeper.items()} \
            | {b: {"precision": float(v[k])} for b, v in base.items()}
        other = {n: {"precision": float("nan")} for n in (*TOP, *BASELINES)}  # a category never matched
        (d / "evaluate" / "metrics.json").write_text(json.dumps({"categories": {"mug": cat, "ball": other}}))
    ctx = RunContext(config([f"summarize.sweep_dir={tmp_path / 'sweep'}", "task=summarize"]), tmp_path / "run")
    out = run_summarize(ctx)["evaluation"]
    ctx.close()
    assert out["precision"]["mug"]["top1"]["mean"] == pytest.approx(top1.mean())
    tests = {(t["category"], t["baseline"]): t for t in out["tests"]}
    for b, v in base.items():
        p = stats.ttest_rel(top1, v, alternative="greater").pvalue
        assert tests[("mug", b)]["p"] == pytest.approx(p)
        assert tests[("mug", b)]["p_bonferroni"] == pytest.approx(min(1.0, 3 * p))  # 3 finite tests
        assert np.isnan(tests[("ball", b)]["p"])
    # top 1 lower than top 2, 3, all (one-sided, x 3 per category) and top 3 lower than top all (unadjusted), per
    # category (mug; the ball has no finite pair) and pooled over the categories' folds (here the mug's alone)
    rank = {(t["category"], t["lower"], t["higher"]): t for t in out["rank_tests"]}
    for lo, hi in (("top1", "top2"), ("top1", "top3"), ("top1", "top_all"), ("top3", "top_all")):
        x = top1 if lo == "top1" else deeper[lo]
        p = stats.ttest_rel(x, deeper[hi], alternative="less").pvalue
        assert rank[("mug", lo, hi)]["p"] == pytest.approx(p) and rank[("(all)", lo, hi)]["p"] == pytest.approx(p)
        assert rank[("mug", lo, hi)]["p_bonferroni"] == pytest.approx(min(1.0, 3 * p) if lo == "top1" else p)
        assert rank[("mug", lo, hi)]["mean_difference"] == pytest.approx(float(np.mean(x - deeper[hi])))
        assert np.isnan(rank[("ball", lo, hi)]["p"]) and rank[("(all)", lo, hi)]["pairs"] == 5
    assert "Top 1 lower than top 2, 3, all" in (tmp_path / "sweep" / "evaluation.md").read_text()


@pytest.mark.slow
def test_figures_reach_tensorboard(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tiny = ["data.synthetic.categories=[mug]", "data.synthetic.objects_per_category=2",
            "data.synthetic.samples_per_type=40", "protograsps.restarts=6", "protograsps.max_components=3",
            "categorize.n_starts=8", "categorize.steps=20", "progress=false", "data.synthetic.views_per_type=0"]
    ctx = RunContext(config(tiny), tmp_path)
    run_categorize(ctx)  # runs protograsps first
    ctx.close()
    acc = EventAccumulator(str(tmp_path / "tensorboard"), size_guidance={"images": 0})
    acc.Reload()
    tags = set(acc.Tags()["images"])
    assert {"protograsps_model/mug_1", "protograsps_model/mug_2", "categorize/adjacency",
            "categorize_unified/0"} <= tags, tags
    assert any(t.startswith("categorize/hcs_graph") for t in tags)
    # the alignment search's curve: one value per step (20 explore + 20 refine; 40 samples per object, fewer
    # than the 64-sample subset, so no polish), rising as the search climbs
    curve = [e.value for e in acc.Scalars("categorize_alignment/block_0000")]
    assert len(curve) == 40 and curve[-1] > curve[0]


def test_visual_learning_learns_filters_and_saves_a_bank(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from graspnet_affordance.detection import ShapeModelBank

    overrides = ["data.synthetic.categories=[mug]", "data.synthetic.objects_per_category=3",
                 "data.synthetic.views_per_type=8", "progress=false",
                 "visual_learning.filtering.max_validation_images=8", "visual_learning.learning.min_fragments=2"]
    ctx = RunContext(config(overrides), tmp_path)
    summary = run_visual_learning(ctx)
    ctx.close()
    assert summary["models_learned"] >= summary["after_energy"] >= summary["after_kappa"]
    assert summary["models_learned"] >= 1
    split = summary["split"]["mug"]
    assert len(split["train"]) == 1 and len(split["val"]) == 1 and len(split["test"]) == 1
    assert torch.load(tmp_path / "visual_learning" / "bank.pt", weights_only=True)["format"].startswith(
        "graspnet_affordance.ShapeModelBank")
    bank = ShapeModelBank.load(tmp_path / "visual_learning" / "bank.pt")
    data = ctx.dataset()
    assert bank.image_size == tuple(data.camera.image_size) and bank.categories == ["mug"]
    for i in range(len(bank)):
        K = int(bank.point_mask[i].sum())
        assert K >= 3 and bool(bank.point_mask[i, :K].all())  # real points lead, padding follows
        assert float(bank.deformation_mean[i, 6 + 2 * K:].abs().sum()) == 0
        assert int(bank.hand_mask[i].sum()) == len(bank.rows[i])
        # learned from training objects only; kept = passed both filters
        assert set(data.object_id[list(bank.rows[i])]) <= set(split["train"])
        assert bool(bank.kept[i]) == (bool(bank.kept_energy[i]) and float(bank.kappa[i]) >= 0.1)
    figures = tmp_path / "visual_learning" / "figures"
    assert (figures / "models_mug.png").is_file() and (figures / "model_counts.png").is_file()
    acc = EventAccumulator(str(tmp_path / "tensorboard"), size_guidance={"images": 0})
    acc.Reload()
    assert {"visual_learning_models/mug", "visual_learning/model_counts"} <= set(acc.Tags()["images"])
    done = json.loads((tmp_path / "visual_learning" / "done.json").read_text())
    kept = int(bank.kept.sum())
    assert (done["models_learned"], done["after_kappa"]) == (len(bank), kept)


def test_visual_learning_with_shadow_suppression_saves_the_model_for_the_proposer(tmp_path, caplog):
    # suppress_shadow: the data set's shadow model travels with the bank, and the proposer built from the run
    # greys out test images with it; a data set without one gets a warning and no model.
    from graspnet_affordance.detection import ShapeModelBank
    from graspnet_affordance.proposer import GraspProposer
    from graspnet_affordance.vision.contact import ColourModel

    overrides = ["data.synthetic.categories=[mug]", "data.synthetic.objects_per_category=3",
                 "data.synthetic.views_per_type=8", "progress=false", "visual_learning.figures=false",
                 "visual_learning.filtering.max_validation_images=4", "visual_learning.learning.min_fragments=2",
                 "visual_learning.pas.suppress_shadow=true"]
    ctx = RunContext(config(overrides), tmp_path / "run")
    run_visual_learning(ctx)
    data = ctx.dataset()
    ctx.close()
    bank = ShapeModelBank.load(tmp_path / "run" / "visual_learning" / "bank.pt")
    assert bank.shadow_model == data.meta["vision"]["shadow_model"]
    model = GraspProposer.from_run(tmp_path / "run", camera=data.camera, only_kept=False)._shadow
    assert isinstance(model, ColourModel)
    np.testing.assert_allclose(model.mean, data.meta["vision"]["shadow_model"]["mean"])
    off = dataclasses.replace(bank, pas=dataclasses.replace(bank.pas, suppress_shadow=False))
    assert off.colour_shadow() is None
    ctx = RunContext(config(overrides), tmp_path / "bare")
    ctx.dataset().meta["vision"].pop("shadow_model")
    with caplog.at_level("WARNING", logger="graspnet_affordance"):
        run_visual_learning(ctx)
    ctx.close()
    assert "no vision.shadow_model" in caplog.text
    bare = ShapeModelBank.load(tmp_path / "bare" / "visual_learning" / "bank.pt")
    assert bare.shadow_model is None and bare.colour_shadow() is None


NESTED = ["data.synthetic.categories=[jar,jug]", "data.synthetic.objects_per_category=3",
          "data.synthetic.samples_per_type=60", "protograsps.restarts=20", "protograsps.max_components=5",
          "protograsps.figures=false", "progress=false", "data.synthetic.views_per_type=0", "data.synthetic.seed=3"]


@pytest.mark.slow
def test_nested_category_comes_out_as_its_own_cluster(tmp_path):
    """Jars are grasped at the top and side, jugs at the top, side and handle: the jar's grasps are a subset of
    the jug's. The default edge rule separates them; the earlier default (threshold 0 on relative L) merged them."""
    from graspnet_affordance.artefacts import load_torch
    from graspnet_affordance.categorize import EdgeRule, edge_weights, modified_hcs

    ctx = RunContext(config(NESTED), tmp_path)
    metrics = run_categorize(ctx)
    ctx.close()
    assert metrics["adjusted_rand_index"] == 1.0 and metrics["categories_found"] == 2
    saved = load_torch(tmp_path / "categorize" / "alignments.pt", "categorize")
    merged = modified_hcs(edge_weights(saved["L"], saved["reference"], EdgeRule("relative", 0.0)), 0.0).labels
    assert len(set(merged.tolist())) == 1


# Poses only, three objects per category: the screen's tests.
THREE_PER_CATEGORY = ["data.synthetic.objects_per_category=3", "data.synthetic.samples_per_type=40",
                      "protograsps.restarts=8", "protograsps.max_components=4", "protograsps.figures=false",
                      "categorize.n_starts=12", "categorize.steps=40", "progress=false",
                      "data.synthetic.views_per_type=0"]

@pytest.mark.slow
def test_pruned_categorisation_keeps_the_exhaustive_edges_and_categories(tmp_path):
    """categorize.prune on a small set of three categories: the same edges and categories as the exhaustive
    run from the same proto-grasps; directions aligned in full carry the exhaustive L (each object's search
    subset is drawn once, so a pair's L does not depend on its batch; what is left is float32 round-off
    carried by Adam's normalised steps, bounded as in test_pair_log_likelihood...: (lr / 100)^2 x the largest
    |L| per sample); every pruned direction is justified by the rule's level; a sharded pruned run gives
    the unsharded pruned run's files byte for byte."""
    import dataclasses

    from graspnet_affordance.categorize import edge_levels, edge_weights
    from graspnet_affordance.tasks.categorize import edge_rule

    small = ["data.synthetic.categories=[mug,hammer,ball]", *THREE_PER_CATEGORY, "categorize.block_size=3"]
    run_protograsps(RunContext(config(small), tmp_path / "pose"))
    base = [*small, f"from_run={tmp_path / 'pose'}"]
    whole = run_categorize(RunContext(config(base), tmp_path / "whole"))
    pruned = run_categorize(RunContext(config([*base, "categorize.prune=true"]), tmp_path / "pruned"))
    assert whole["pairs_pruned"] == 0 and whole["pairs_aligned"] == 81
    assert pruned["pairs_pruned"] > 0 and pruned["pairs_aligned"] + pruned["pairs_pruned"] == 81
    a = torch.load(tmp_path / "whole" / "categorize" / "alignments.pt", weights_only=True)
    b = torch.load(tmp_path / "pruned" / "categorize" / "alignments.pt", weights_only=True)
    # the screen's rule: the configured one on Eq. 5.2's L (a per-type edge needs the object-level one)
    rule = dataclasses.replace(edge_rule(config(base).categorize), similarity="object")
    edges = edge_weights(a["L"], a["reference"], rule) > 0
    assert torch.equal(edges, edge_weights(b["L"], b["reference"], rule) > 0) and edges.sum() > 0
    for name in ("categories.csv", "grasp_types.csv"):
        assert (tmp_path / "whole" / "categorize" / name).read_text() == \
            (tmp_path / "pruned" / "categorize" / name).read_text()
    full = ~b["pruned"]
    bound = (0.08 / 100) ** 2 * float(a["L"].abs().max())
    torch.testing.assert_close(b["L"][full], a["L"][full], rtol=0, atol=bound)
    level, scale = edge_levels(b["L"].diagonal(), b["reference"], rule)
    screened_low = b["L"] <= level - 0.5 * scale  # the default margin
    for i, j in b["pruned"].nonzero().tolist():  # no edge: the screen missed both, or the other failed in full
        if b["pruned"][j, i]:
            assert screened_low[i, j] and screened_low[j, i]
        else:
            assert b["L"][j, i] <= level[j, i]
    blocks = tmp_path / "blocks"
    for shard in (0, 1):
        run_categorize(RunContext(config([*base, "categorize.prune=true", "categorize.shards=2",
                                          f"categorize.shard={shard}", f"categorize.blocks_dir={blocks}"]),
                                  tmp_path / f"shard{shard}"))
    assert sorted(p.name for p in blocks.iterdir()) == ["block_0000.pt", "block_0001.pt", "block_0002.pt",
                                                        "diagonal.pt"]
    run_categorize(RunContext(config([*base, "categorize.prune=true", f"categorize.blocks_dir={blocks}"]),
                              tmp_path / "assembled"))
    for name in ("similarity.csv", "categories.csv"):
        assert (tmp_path / "assembled" / "categorize" / name).read_bytes() == \
            (tmp_path / "pruned" / "categorize" / name).read_bytes()
    with pytest.raises(UserError, match="ratio_auto"):
        run_categorize(RunContext(config([*base, "categorize.prune=true", "categorize.edge_rule=ratio_auto"]),
                                  tmp_path / "auto"))


@pytest.mark.slow
def test_a_pair_the_screen_misses_inside_a_category_is_repaired(tmp_path, monkeypatch):
    """The screen is made to miss one within-category pair in both directions (its screened L set to -1e9);
    the pair's objects share the category's third object as a neighbour, so the repair aligns it in full and
    the edges are the exhaustive run's again (repair_common=1, the default). Without the repair
    (repair_common=0), or asking for two common neighbours, which a category of three cannot give, the edge
    is lost."""
    import dataclasses

    import graspnet_affordance.tasks.categorize as task
    from graspnet_affordance.categorize import edge_weights
    from graspnet_affordance.tasks.categorize import edge_rule

    small = ["data.synthetic.categories=[mug,hammer]", *THREE_PER_CATEGORY, "categorize.block_size=0"]
    run_protograsps(RunContext(config(small), tmp_path / "pose"))
    base = [*small, f"from_run={tmp_path / 'pose'}"]
    run_categorize(RunContext(config(base), tmp_path / "whole"))
    a = torch.load(tmp_path / "whole" / "categorize" / "alignments.pt", weights_only=True)
    # the screen's rule: the configured one on Eq. 5.2's L (a per-type edge needs the object-level one)
    rule = dataclasses.replace(edge_rule(config(base).categorize), similarity="object")
    edges = edge_weights(a["L"], a["reference"], rule) > 0
    with open(tmp_path / "whole" / "categorize" / "categories.csv") as fh:
        names = [r["object_id"] for r in csv.DictReader(fh)]
    i, j, k = names.index("mug_1"), names.index("mug_2"), names.index("mug_3")
    assert edges[i, j] and edges[i, k] and edges[j, k]  # an edge, with mug_3 the pair's common neighbour
    real = task.pair_log_likelihood

    def screen_misses_the_pair(model, p, q, rows, cols, *args, aligner=None, **kw):
        L, found = real(model, p, q, rows, cols, *args, aligner=aligner, **kw)
        if aligner is not None and aligner.polish_steps == 0:  # the screen
            miss = ((rows == i) & (cols == j)) | ((rows == j) & (cols == i))
            L = torch.where(miss, torch.full_like(L, -1e9), L)
        return L, found

    monkeypatch.setattr(task, "pair_log_likelihood", screen_misses_the_pair)
    for repair, expect_equal in ((2, False), (1, True), (0, False)):
        out = tmp_path / f"repair{repair}"
        settings = [*base, "categorize.prune=true", f"categorize.screen.repair_common={repair}",
                    f"categorize.blocks_dir={tmp_path / 'blocks'}"]  # the blocks are shared: the repair is not in them
        m = run_categorize(RunContext(config(settings), out))
        b = torch.load(out / "categorize" / "alignments.pt", weights_only=True)
        same = torch.equal(edges, edge_weights(b["L"], b["reference"], rule) > 0)
        assert same == expect_equal and (m["pairs_repaired"] == 2) == expect_equal, (repair, m)


def test_prune_auto_screens_from_prune_from_objects_up():
    from graspnet_affordance.tasks.categorize import prune_enabled

    c = config([]).categorize
    assert c.prune == "auto" and c.prune_from == 100
    assert not prune_enabled(c, 50) and not prune_enabled(c, 99) and prune_enabled(c, 100)
    assert not prune_enabled(c, None)  # settings check only
    assert prune_enabled(config(["categorize.prune=true"]).categorize, 6)
    assert not prune_enabled(config(["categorize.prune=false"]).categorize, 500)
    assert not prune_enabled(config(["categorize.edge_rule=ratio_auto"]).categorize, 500)  # auto gives way
    with pytest.raises(UserError, match="ratio_auto"):
        prune_enabled(config(["categorize.prune=true", "categorize.edge_rule=ratio_auto"]).categorize, 500)
    with pytest.raises(UserError, match="true, false or auto"):
        prune_enabled(config(["categorize.prune=sometimes"]).categorize, 500)


@pytest.mark.parametrize("precision, dtype", [("64-true", torch.float64), ("32-true", torch.float32)])
def test_trainer_precision_sets_the_dtype_em_and_the_alignment_compute_in(tmp_path, precision, dtype):
    """``trainer.precision`` reaches the Trainer-driven stages: the proto-grasp fits (the datamodule's poses) and
    the pair search (its alignments); the default keeps EM in float64 and the search in float32."""
    tiny = ["data.synthetic.categories=[mug]", "data.synthetic.objects_per_category=2",
            "data.synthetic.samples_per_type=40", "protograsps.restarts=6", "protograsps.max_components=3",
            "protograsps.figures=false", "categorize.n_starts=8", "categorize.steps=60", "progress=false",
            "data.synthetic.views_per_type=0", f"trainer.precision={precision}"]
    # 60 steps: the two mugs' worst-explained grasp type keeps about 0.73 of its self-fit advantage, clear of the
    # per-type edge ratio 0.68 in either precision (at 20 steps it is 0.69, and float32 round-off decides)
    ctx = RunContext(config(tiny), tmp_path)
    metrics = run_categorize(ctx)  # runs protograsps first
    ctx.close()
    assert metrics["categories_found"] == 1
    models = torch.load(tmp_path / "protograsps" / "models.pt", weights_only=True)
    assert {v.dtype for m in models.values() for v in m.values() if torch.is_tensor(v) and v.is_floating_point()} \
        == {dtype}
    saved = torch.load(tmp_path / "categorize" / "alignments.pt", weights_only=True)
    assert saved["rotation"].dtype == dtype and saved["L"].dtype == torch.float64
