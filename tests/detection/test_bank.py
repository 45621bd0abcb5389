"""ShapeModelBank: padding, selection, files and devices, against the models it was built from."""

import math

import pytest
import torch

from graspnet_affordance.detection import DetectionConfig, PASConfig, ShapeModelBank
from graspnet_affordance.vision.codebook import PASCodebook
from graspnet_affordance.vision.shape_model import ShapeModel


def _model(K, Q, q, F, g):
    r = lambda *s: torch.rand(*s, generator=g, dtype=torch.float64)  # noqa: E731
    return ShapeModel(points=r(K, 2) - 0.5, orientation=r(K) * math.pi, part_pos=r(Q, 2) - 0.5,
                      part_scale=r(Q) + 0.1, part_type=torch.randint(0, 7, (Q,), generator=g),
                      part_weight=r(Q), deformation_mean=r(6 + 2 * K), deformation_basis=r(6 + 2 * K, 6 + q),
                      energy=r(F), mean_energy=float(r(1)), box_diagonal=float(40 + 20 * r(1)),
                      region=torch.tensor([-0.1, -0.1, 0.1, 0.1], dtype=torch.float64))


def _bank(g=None):
    g = g or torch.Generator().manual_seed(0)
    sizes = [(12, 3, 1, 4, "mug/top"), (20, 5, 0, 6, "mug/handle"), (9, 2, 3, 5, "glass/side"), (15, 4, 2, 3,
                                                                                                   "mug/top")]
    models = [_model(K, Q, q, F, g) for K, Q, q, F, _ in sizes]
    groups = [s[4] for s in sizes]
    hands = [torch.nn.functional.normalize(torch.randn(n, 4, generator=g, dtype=torch.float64), dim=-1)
             for n in (3, 7, 2, 5)]
    books = {c: PASCodebook(torch.rand(7, 6, generator=g, dtype=torch.float64), torch.zeros(7, dtype=torch.long),
                            torch.zeros(7, dtype=torch.long), 1.0) for c in ("mug", "glass")}
    bank = ShapeModelBank.from_models(models, groups, [0, 1, 0, 2], [[1, 2, 3], list(range(7)), [5, 6], [8] * 5],
                                      hands, [False, False, True, False], books, pas=PASConfig(low=0.03),
                                      detection=DetectionConfig(initial_matches=4), image_size=(320, 240))
    return bank, models, hands


def test_padding_holds_each_model_and_nothing_else():
    bank, models, hands = _bank()
    assert len(bank) == 4 and bank.points.shape == (4, 20, 2) and bank.deformation_basis.shape == (4, 46, 9)
    for i, (m, q) in enumerate(zip(models, hands, strict=True)):
        K, Q, D = len(m.points), len(m.part_pos), m.deformation_basis.shape[1]
        assert int(bank.point_mask[i].sum()) == K and bool(bank.point_mask[i, :K].all())
        torch.testing.assert_close(bank.points[i, :K], m.points, rtol=0, atol=0)
        torch.testing.assert_close(bank.part_type[i, :Q], m.part_type, rtol=0, atol=0)
        torch.testing.assert_close(bank.deformation_mean[i, : 6 + 2 * K], m.deformation_mean, rtol=0, atol=0)
        torch.testing.assert_close(bank.deformation_basis[i, : 6 + 2 * K, :D], m.deformation_basis, rtol=0, atol=0)
        assert float(bank.deformation_mean[i, 6 + 2 * K:].abs().sum()) == 0
        assert float(bank.deformation_basis[i, :, D:].abs().sum()) == 0
        assert float(bank.part_weight[i, Q:].abs().sum()) == 0 and bool((bank.part_scale[i, Q:] == 1).all())
        torch.testing.assert_close(bank.hand_q[i, : len(q)], q, rtol=0, atol=0)
        assert int(bank.hand_mask[i].sum()) == len(q)
    assert bank.categories == ["glass", "mug"] and bank.category == ("mug", "mug", "glass", "mug")
    assert torch.isnan(bank.threshold).all() and bank.kept.all()


def test_select_equals_a_bank_built_from_the_selected_models():
    bank, models, hands = _bank()
    idx = [3, 0]
    sub = bank.select(idx)
    direct = ShapeModelBank.from_models([models[i] for i in idx], [bank.group[i] for i in idx],
                                        [bank.cluster[i] for i in idx], [list(bank.rows[i]) for i in idx],
                                        [hands[i] for i in idx], [bool(bank.girdle[i]) for i in idx],
                                        {"mug": bank.codebook("mug")}, pas=bank.pas, detection=bank.detection,
                                        image_size=bank.image_size)
    a, b = sub.state_dict(), direct.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        if torch.is_tensor(a[k]):
            assert a[k].shape == b[k].shape, k  # trimmed to the widest selected model
            torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, equal_nan=True)
        elif k != "codebooks":
            assert a[k] == b[k], k
    torch.testing.assert_close(a["codebooks"]["mug"], b["codebooks"]["mug"])
    assert set(a["codebooks"]) == {"mug"}
    # by category, by filter flag, by mask
    assert bank.select(category="mug").group == ("mug/top", "mug/handle", "mug/top")
    filtered = bank.with_filters(torch.tensor([True, True, False, True]), torch.arange(4.0), torch.ones(4),
                                 torch.tensor([True, False, False, True]))
    assert filtered.select(kept=True).cluster == (0, 2) and filtered.select(kept=False).cluster == (1, 0)
    assert bank.select(torch.tensor([False, True, True, False])).group == ("mug/handle", "glass/side")
    assert len(bank.select(category="teapot")) == 0
    with pytest.raises(ValueError, match="mask"):
        bank.select(torch.tensor([True, False]))


def test_save_and_load_round_trip_with_weights_only(tmp_path):
    bank, _, _ = _bank()
    bank = bank.with_filters(torch.ones(4, dtype=torch.bool), torch.tensor([0.5, -1.0, 2.0, float("nan")]),
                             torch.tensor([0.2, 0.0, 0.4, float("nan")]), torch.tensor([True, False, True, False]))
    path = bank.save(tmp_path / "bank.pt")
    state = torch.load(path, weights_only=True)  # plain containers only
    back = ShapeModelBank.load(path)
    assert state["format"] == "graspnet_affordance.ShapeModelBank/1"
    for k, v in bank.state_dict().items():
        if torch.is_tensor(v):
            torch.testing.assert_close(getattr(back, k), v, rtol=0, atol=0, equal_nan=True)
    assert back.pas == bank.pas and back.detection == bank.detection and back.image_size == (320, 240)
    assert back.rows == bank.rows and back.group == bank.group and back.codebook_threshold == 1.0


def test_foreign_and_damaged_files_are_refused_by_name(tmp_path):
    bank, _, _ = _bank()
    torch.save({"models": []}, tmp_path / "old.pt")
    with pytest.raises(ValueError, match="old.pt: not a shape-model bank"):
        ShapeModelBank.load(tmp_path / "old.pt")
    path = bank.save(tmp_path / "bank.pt")
    (tmp_path / "cut.pt").write_bytes(path.read_bytes()[:500])
    with pytest.raises(ValueError, match="cut.pt: not a readable shape-model bank"):
        ShapeModelBank.load(tmp_path / "cut.pt")
    state = bank.state_dict()
    state.pop("hand_q")
    with pytest.raises(ValueError, match="damaged"):
        ShapeModelBank.from_state_dict(state, "x")
    with pytest.raises(ValueError, match=r"kept: shape \(3,\) does not fit the other fields \(M = 4\)"):
        ShapeModelBank(**{**{k: getattr(bank, k) for k in bank.__dataclass_fields__},
                          "kept": torch.ones(3, dtype=torch.bool)})
    with pytest.raises(ValueError, match=r"hand_q: expected a 3-d floating tensor"):
        ShapeModelBank(**{**{k: getattr(bank, k) for k in bank.__dataclass_fields__}, "hand_q": bank.hand_q[..., None]})
    with pytest.raises(ValueError, match=r"deformation_basis: shape .* \(P = 46\)"):
        ShapeModelBank(**{**{k: getattr(bank, k) for k in bank.__dataclass_fields__},
                          "deformation_basis": bank.deformation_basis[:, 1:]})


def test_to_converts_floating_tensors_and_keeps_the_rest():
    bank, _, _ = _bank()
    f32 = bank.to(dtype=torch.float32)
    assert f32.points.dtype == torch.float32 and f32.part_type.dtype == torch.long
    assert f32.hand_q.dtype == torch.float64 and f32.point_mask.dtype == torch.bool
    torch.testing.assert_close(f32.points.double(), bank.points, rtol=0, atol=float(torch.finfo(torch.float32).eps))
    assert f32.device == torch.device("cpu")
    if torch.cuda.is_available():
        assert bank.to("cuda").points.is_cuda


def test_an_empty_bank_has_its_shapes_and_round_trips(tmp_path):
    """No model learned (a tiny data set): the bank is empty, not malformed, and saves and loads."""
    empty = ShapeModelBank.from_models([], [], [], [], [], [], {})
    assert len(empty) == 0 and empty.points.shape == (0, 0, 2) and empty.hand_q.shape == (0, 0, 4)
    empty.save(tmp_path / "bank.pt")
    assert len(ShapeModelBank.load(tmp_path / "bank.pt")) == 0


def test_a_bank_saved_before_the_box_size_bound_keeps_the_rule_it_was_learned_under():
    import dataclasses

    bank, _, _ = _bank()
    state = bank.state_dict()
    del state["detection"]["max_box_scale"]  # as written before the field existed: the size factor in [0.5, 2]
    assert ShapeModelBank.from_state_dict(state, "old").detection.max_box_scale == 2.0
    assert bank.detection.max_box_scale == DetectionConfig().max_box_scale  # a new bank: today's default
    assert ShapeModelBank.from_state_dict(bank.state_dict(), "new").detection == bank.detection

    from graspnet_affordance.evaluation.settings import EvaluateSettings

    assert EvaluateSettings().detection(bank.detection) is bank.detection  # None: the bank's own rule
    other = EvaluateSettings(max_box_shift=0.2, max_box_scale=3.0).detection(bank.detection)
    assert other == dataclasses.replace(bank.detection, max_box_shift=0.2, max_box_scale=3.0)
