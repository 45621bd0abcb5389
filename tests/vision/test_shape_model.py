"""Shape-model learning on drawn fragments with a planted common shape (seed §7.2, FJS10 §4)."""

import dataclasses
import itertools
import math

import cv2
import numpy as np
import pytest
import torch
from drawn_shapes import SHAPE, drawn_bank, drawn_model, fragments, polyline_distance

from graspnet_affordance.detection import DetectionConfig, match_bank
from graspnet_affordance.matching.tps import tps_fit
from graspnet_affordance.vision.codebook import learn_codebook
from graspnet_affordance.vision.pas import PASConfig, extract_pas
from graspnet_affordance.vision.shape_model import (
    ShapeModelParams,
    _cell_counts,
    _cell_grid,
    _deformation_model,
    _initial_points,
    _occurrences,
    _Parts,
    _PASPool,
    _peaks,
    _repeat_needed,
    _strongest_per_model,
    _suppress_duplicates,
    deformation_at_scale,
    fragment_from_contours,
    fragment_window,
    learn_shape_models,
    match_onto,
)

# a fragment framed by its grasp-region box itself (the library's default widens it: LearningConfig.context)
TIGHT = dict(context=0.0, min_window=0.0)

# The drawn outlines span 100-150 px: the tests that learn their own models extract them with kAS's settings
# (sigma 1, hysteresis 0.04 / 0.1, segments over 10 px, links from chains of 30 edgels), which suit that size
# (PASConfig's defaults suit objects of 40-80 px), and let parts lie anywhere in the box (part_region 0).
KAS = PASConfig(sigma=1.0, low=0.04, high=0.1, min_length=10.0, min_link_edgels=30)
ANYWHERE = ShapeModelParams(part_region=0.0)


def test_model_points_lie_on_the_planted_shape():
    frags = []
    for img, box in fragments(12, 0):
        frags.append(fragment_from_contours(extract_pas(img, KAS), box, **TIGHT))
    desc = torch.cat([f.pas_descriptor for f in frags])
    book = learn_codebook(desc, torch.cat([f.pas_strength for f in frags]), threshold=1.0, max_types=30)
    (model,) = learn_shape_models([frags], book, ANYWHERE)
    assert model is not None
    pts = model.points.numpy()
    # the box unit is the diagonal, the planted shape was drawn in those units about the box centre
    d = polyline_distance(pts, SHAPE)
    assert len(pts) >= 20
    assert np.mean(d < 0.03) > 0.9, np.sort(d)[-10:]
    # the model covers much of the planted outline, not just one corner
    probe = np.concatenate([SHAPE[i] + np.linspace(0, 1, 20)[:, None] * (SHAPE[(i + 1) % 8] - SHAPE[i])
                            for i in range(8)])
    covered = np.linalg.norm(probe[:, None] - pts[None], axis=-1).min(1)
    assert np.mean(covered < 0.05) > 0.5
    # deformation model: mean and basis in the form tps_rpm expects (P = 6 + 2K)
    K = len(pts)
    assert model.deformation_mean.shape == (6 + 2 * K,)
    assert model.deformation_basis.shape[0] == 6 + 2 * K
    assert model.mean_energy >= 0 and len(model.energy) == 12


def _clutter(n, seed):
    """Fragments with the clutter strokes of :func:`_fragments` but no planted shape."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        img = np.full((160, 200), 40, np.uint8)
        for _ in range(4):
            a = rng.uniform([0, 0], [200, 160])
            b = a + rng.normal(0, 25, 2)
            cv2.line(img, tuple(a.astype(int)), tuple(b.astype(int)), int(rng.integers(120, 255)), 2)
        out.append((img, np.array([50.0, 44.0, 150.0, 116.0])))
    return out


def test_a_shape_in_few_fragments_gets_a_model_only_through_the_fallback():
    # The planted shape in 5 of 24 fragments (21 %, under min_repeat = 30 %), clutter in the rest: the plain
    # rule learns nothing; the fallback (best cell >= 15 %) learns the planted shape, not the clutter.
    data = fragments(5, 3) + _clutter(19, 4)
    frags = [fragment_from_contours(extract_pas(img, KAS), box, **TIGHT) for img, box in data]
    book = learn_codebook(torch.cat([f.pas_descriptor for f in frags]), torch.cat([f.pas_strength for f in frags]),
                          threshold=1.0, max_types=30)
    no_fallback = dataclasses.replace(ANYWHERE, fallback_repeat=1.0)
    (none,) = learn_shape_models([frags], book, no_fallback)
    assert none is None
    (model,) = learn_shape_models([frags], book, ANYWHERE)
    assert model is not None
    d = polyline_distance(model.points.numpy(), SHAPE)
    assert np.mean(d < 0.03) > 0.8, np.sort(d)[-10:]
    # a model that reaches min_repeat is learnt as before (the fallback does not apply)
    full = [fragment_from_contours(extract_pas(img, KAS), box, **TIGHT) for img, box in fragments(12, 0)]
    book12 = learn_codebook(torch.cat([f.pas_descriptor for f in full]), torch.cat([f.pas_strength for f in full]),
                            threshold=1.0, max_types=30)
    (a,) = learn_shape_models([full], book12, ANYWHERE)
    (b,) = learn_shape_models([full], book12, no_fallback)
    torch.testing.assert_close(a.points, b.points)


def test_part_region_keeps_the_model_on_the_grasp_region():
    # The grasp region is the cup's top edge; the window (fixed size) holds the whole cup. Without the
    # bound the parts spread over the outline; with part_region=1 every part lies in the region box and
    # the model's points follow the top edge.
    frags = []
    for img, box in fragments(12, 0):
        diag = float(np.hypot(*(box[2:] - box[:2])))
        mid = (box[:2] + box[2:]) / 2 + np.array([0.0, 0.22 * diag])  # the top edge (SHAPE y = 0.22)
        half = np.array([0.3, 0.08]) * diag
        frags.append(fragment_from_contours(extract_pas(img, KAS), np.concatenate([mid - half, mid + half]),
                                            window=diag))
    book = learn_codebook(torch.cat([f.pas_descriptor for f in frags]), torch.cat([f.pas_strength for f in frags]),
                          threshold=1.0, max_types=30)
    region = torch.stack([f.region for f in frags]).mean(0)  # centred on the frame's origin
    (free,) = learn_shape_models([frags], book, ANYWHERE)
    (bound,) = learn_shape_models([frags], book, ShapeModelParams(part_region=1.0))
    assert free is not None and bound is not None

    def in_region(xy, scale):
        return ((xy.abs() <= region[2:] * scale).all(1)).to(torch.float64).mean().item()

    assert in_region(free.part_pos, 1.0) < 0.7  # the free model has parts elsewhere on the cup
    assert in_region(bound.part_pos, 1.0) == 1.0
    # its points stay near the top edge (a part's PAS lies in the box, its two segments may run down the sides):
    # measured 0.71 against 0.38 for the free model
    assert in_region(bound.points, 1.5) > 0.6
    assert in_region(bound.points, 1.5) > in_region(free.points, 1.5) + 0.2


def test_deformation_at_scale_keeps_the_warp_consistent():
    # The interpolating TPS of a scaled problem (points and targets times s) has the same linear part and
    # warp coefficients divided by s: what deformation_at_scale does to a unit-frame deformation model.
    g = torch.Generator().manual_seed(0)
    model = torch.rand(1, 15, 2, generator=g, dtype=torch.float64) - 0.5
    target = model + 0.03 * torch.randn(1, 15, 2, generator=g, dtype=torch.float64)
    affine, warp = tps_fit(model, target)
    s = 80.0
    affine_s, warp_s = tps_fit(model * s, target * s)
    theta = torch.cat([affine.flatten(1), warp.flatten(1)], -1)[0]
    mean, basis = deformation_at_scale(theta, torch.eye(36, 3, dtype=torch.float64), torch.tensor([s]))
    torch.testing.assert_close(mean[0, 6:], warp_s.flatten(), rtol=1e-6, atol=1e-9)
    torch.testing.assert_close(mean[0, 2:6], affine_s[0, 1:].flatten(), rtol=1e-6, atol=1e-9)
    assert basis.shape == (1, 36, 3)


def test_learned_model_finds_the_shape_in_a_new_image():
    # Learn from drawn fragments, then detect in images where the shape sits elsewhere (Hough seeds + TPS-RPM):
    # the predicted grasp-region box follows the planted shape.
    from graspnet_affordance.vision.boxes import box_iou

    frags, book, model = drawn_model()
    rng = np.random.default_rng(5)
    ious = []
    for _ in range(4):
        img = np.full((240, 320), 40, np.uint8)
        diag = 120.0
        centre = rng.uniform([90, 80], [230, 160])
        pts = (centre + SHAPE * diag).round().astype(np.int32)
        cv2.polylines(img, [pts], True, 220, 2)
        cv2.line(img, (10, 10), (60, 40), 180, 2)
        size = np.array([0.8, 0.6]) * diag / np.hypot(0.8, 0.6)
        truth = np.concatenate([centre - size / 2, centre + size / 2])
        score, box, *_ = match_bank(drawn_bank([model], book), extract_pas(img))
        assert torch.isfinite(score).all()
        ious.append(float(box_iou(box[0].numpy(), truth)))
    assert min(ious) > 0.5, ious


def test_seed_pruning_finishes_the_best_seeds_of_each_model():
    # Pruned: every seed annealed over the first temperatures, only each model's best to the end. The result
    # must be that seed's full match (match_bank from that seed alone), for each model of a batch.
    frags, book, model = drawn_model()
    shifted = dataclasses.replace(model, points=model.points * 1.1, region=model.region * 1.1)
    img = np.full((240, 320), 40, np.uint8)
    cv2.polylines(img, [(np.array([160.0, 120.0]) + SHAPE * 120).round().astype(np.int32)], True, 220, 2)
    cv2.line(img, (10, 10), (60, 40), 180, 2)
    c = extract_pas(img)
    two = drawn_bank([model, shifted], book)
    pruned = match_bank(two, c, DetectionConfig(initial_matches=5, prune_after=0.3, keep_seeds=1))
    full = match_bank(two, c, DetectionConfig(initial_matches=5, prune_after=0.0))
    alone = match_bank(two, c, DetectionConfig(prune_after=0.0),
                       seeds=(pruned.seed_centre[:, None], pruned.seed_scale[:, None]))
    torch.testing.assert_close(pruned.score, alone.score, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(pruned.box, alone.box, rtol=1e-4, atol=1e-3)
    assert (pruned.score <= full.score + 1e-4).all()  # a subset of the seeds finished
    with pytest.raises(ValueError, match="prune_after"):
        DetectionConfig(prune_after=1.0)


def test_region_box_moves_at_most_max_box_shift_from_its_seed():
    # A seed off the planted shape: the fit pulls the model onto the shape, and the region box follows it
    # (inf), or follows it along the same direction but at most max_box_shift x scale (0.1), or stays
    # where the seed put it (0; then it is the seed's box), its size unchanged.
    frags, book, model = drawn_model()
    img = np.full((240, 320), 40, np.uint8)
    cv2.polylines(img, [(np.array([160.0, 120.0]) + SHAPE * 120).round().astype(np.int32)], True, 220, 2)
    c = extract_pas(img)
    scale = 120.0
    one = drawn_bank([model], book)
    seeds = (torch.tensor([[[160.0 + 0.25 * scale, 120.0]]]), torch.tensor([[scale]]))
    free, capped, fixed = (match_bank(one, c, DetectionConfig(prune_after=0.0, max_box_shift=x), seeds=seeds)
                           for x in (float("inf"), 0.1, 0.0))
    seed_mid = (free.seed_boxes[0, 0, :2] + free.seed_boxes[0, 0, 2:]) / 2
    mid = {k: (m.box[0, :2] + m.box[0, 2:]) / 2 for k, m in (("free", free), ("capped", capped), ("fixed", fixed))}
    move = mid["free"] - seed_mid
    assert float(move.norm()) > 0.15 * scale  # the fit moved the box towards the shape
    assert float(move[0]) < 0
    close = {"rtol": 1e-5, "atol": 1e-4}  # float32 matching
    torch.testing.assert_close((mid["capped"] - seed_mid).norm(), torch.tensor(0.1 * scale, dtype=torch.float64),
                               **close)
    torch.testing.assert_close((mid["capped"] - seed_mid) / (0.1 * scale), move / move.norm(), **close)
    half = (free.box[0, 2:] - free.box[0, :2]) / 2
    torch.testing.assert_close(fixed.box[0], torch.cat([seed_mid - half, seed_mid + half]), **close)
    torch.testing.assert_close(capped.score, free.score)
    with pytest.raises(ValueError, match="max_box_shift"):
        DetectionConfig(max_box_shift=-1.0)


def test_fragment_window_fixes_the_frame_whatever_the_box():
    img = np.full((160, 200), 40, np.uint8)
    cv2.rectangle(img, (70, 50), (130, 110), 220, 2)
    c = extract_pas(img, KAS)
    small = fragment_from_contours(c, np.array([95.0, 75, 105, 85]), window=60.0)
    large = fragment_from_contours(c, np.array([85.0, 65, 115, 95]), window=60.0)
    # same window centre and size: the same points in the same frame; only the recorded region differs
    torch.testing.assert_close(small.points, large.points)
    assert small.diagonal == large.diagonal == pytest.approx(60 * np.sqrt(2))
    torch.testing.assert_close(small.region, torch.tensor([-5.0, -5, 5, 5], dtype=torch.float64) / small.diagonal)
    torch.testing.assert_close(large.region, 3 * small.region)
    # without a window the frame is the box's (context 0) or the widened box's
    box = fragment_from_contours(c, np.array([85.0, 65, 115, 95]), **TIGHT)
    assert box.diagonal == pytest.approx(30 * np.sqrt(2))
    wide = fragment_from_contours(c, np.array([95.0, 75, 105, 85]), context=1.0, min_window=48.0)
    assert wide.diagonal == pytest.approx(48 * np.sqrt(2))
    # fragment_window gives the frame (the figures draw models with it): its diagonal is the fragment's
    for f, args in ((small, (0.0, 0.0, 60.0)), (box, (0.0, 0.0)), (wide, ())):  # wide: the defaults
        b = np.array([95.0, 75, 105, 85]) if f is not box else np.array([85.0, 65, 115, 95])
        assert np.hypot(*fragment_window(b, *args)) == pytest.approx(f.diagonal)
    # ... and maps the frame back to pixels: the points lie on the drawn rectangle's outline
    px = np.array([100.0, 80]) + small.diagonal * small.points.numpy()
    on_edge = np.minimum(np.abs(px[:, 0:1] - [70, 130]).min(1), np.abs(px[:, 1:2] - [50, 110]).min(1))
    assert len(px) > 20 and on_edge.max() < 2.5
    with pytest.raises(ValueError):
        fragment_from_contours(c, np.array([10.0, 10, 10, 20]), **TIGHT)


def test_a_models_match_does_not_depend_on_the_rest_of_the_batch_nor_on_missing_peaks():
    # match_bank anneals only the seeds of Hough peaks that exist (a model with fewer peaks than asked for
    # gets invalid seeds, score -inf) on the scene columns the batch uses: a model's match must be the same
    # alone, beside a model with larger seeds (wider scenes, so the batch runs on more columns), with more
    # seeds asked for than it has peaks, and when pruning carries invalid seeds into the second phase.
    # float64 so that the comparisons across batch shapes are tight.
    frags, book, model = drawn_model()
    big = dataclasses.replace(model, part_scale=model.part_scale / 1.5)  # its seeds are 1.5x larger
    img = np.full((240, 320), 40, np.uint8)
    cv2.polylines(img, [(np.array([160.0, 120.0]) + SHAPE * 120).round().astype(np.int32)], True, 220, 2)
    for a, b in (((95, 60), (95, 180)), ((225, 60), (225, 180)), ((100, 68), (220, 68)), ((100, 172), (220, 172))):
        cv2.line(img, a, b, 180, 2)  # a frame the larger model's seed boxes take in, the model's do not
    c = extract_pas(img)
    f64 = {"dtype": "float64"}
    both, alone_bank = drawn_bank([model, big], book), drawn_bank([model], book)
    many = match_bank(both, c, DetectionConfig(initial_matches=60, prune_after=0.0, **f64))
    valid = torch.isfinite(many.seed_boxes[..., 0])
    peaks = int(valid[0].sum())
    assert 0 < peaks < 60  # some seeds of the first model are invalid
    size = (many.seed_boxes[..., 2] - many.seed_boxes[..., 0]).nan_to_num(0.0)
    assert float(size[1].max()) > 1.1 * float(size[0].max())  # the larger model's seeds reach further
    alone = match_bank(alone_bank, c, DetectionConfig(initial_matches=peaks, prune_after=0.0, **f64))
    assert torch.isfinite(alone.seed_boxes).all()
    close = {"rtol": 1e-7, "atol": 1e-7}
    torch.testing.assert_close(many.score[:1], alone.score, **close)
    torch.testing.assert_close(many.box[:1], alone.box, **close)
    torch.testing.assert_close(many.warped[:1, : len(model.points)], alone.warped, **close)
    # Pruning to 59 of 60 seeds keeps every valid seed of both models and some invalid ones: their matches
    # are the unpruned ones (the second phase continues the live problems' states, skips the others).
    assert int(valid.sum(1).max()) <= 59
    pruned = match_bank(both, c, DetectionConfig(initial_matches=60, prune_after=0.3, keep_seeds=59, **f64))
    torch.testing.assert_close(pruned.score, many.score, **close)
    torch.testing.assert_close(pruned.box, many.box, **close)


@pytest.mark.parametrize("factor", [0.4, 2.5])
def test_a_models_match_does_not_depend_on_the_scales_of_the_other_models(factor):
    # Hough seeds search each model's own scales (scale_range x its training window diagonal) on scale bins
    # that do not move with the bank: beside a model trained on smaller or larger windows (which widens the
    # bank's scale range down or up) a model's seeds and matches are those it gets alone.
    _, book, model = drawn_model()
    wide = dataclasses.replace(model, box_diagonal=factor * model.box_diagonal)
    img = np.full((240, 320), 40, np.uint8)
    cv2.polylines(img, [(np.array([160.0, 120.0]) + SHAPE * 120).round().astype(np.int32)], True, 220, 2)
    c = extract_pas(img)
    config = DetectionConfig(initial_matches=8, dtype="float64")
    assert config.scale_range is not None
    both = match_bank(drawn_bank([model, wide], book), c, config)
    alone = match_bank(drawn_bank([model], book), c, config)
    assert bool(torch.isfinite(alone.score).all()) and bool(torch.isfinite(alone.seed_boxes).any())
    close = {"rtol": 1e-7, "atol": 1e-7}
    torch.testing.assert_close(both.seed_boxes[:1], alone.seed_boxes, equal_nan=True, **close)  # NaN: no peak
    torch.testing.assert_close(both.score[:1], alone.score, **close)
    torch.testing.assert_close(both.box[:1], alone.box, **close)


def test_light_contours_give_the_same_fragments_and_matches():
    # The task caches ImageContours.light() (segments, PAS, size): fragments and matches must be those of the
    # full contours, at a fraction of the memory (no edge map, no chains).
    import dataclasses
    import pickle

    data = fragments(12, 0)
    full = [extract_pas(img, KAS) for img, _ in data]
    light = [c.light() for c in full]
    for c, lc, (img, box) in zip(full, light, data, strict=True):
        assert lc.shape == img.shape[:2]
        a, b = fragment_from_contours(c, box, **TIGHT), fragment_from_contours(lc, box, **TIGHT)
        for x, y in zip(dataclasses.astuple(a), dataclasses.astuple(b), strict=True):
            if isinstance(x, torch.Tensor):
                torch.testing.assert_close(x, y, rtol=0, atol=0)
            else:
                assert x == y
    frags = [fragment_from_contours(c, box, **TIGHT) for c, (_, box) in zip(full, data, strict=True)]
    book = learn_codebook(torch.cat([f.pas_descriptor for f in frags]), torch.cat([f.pas_strength for f in frags]),
                          threshold=1.0, max_types=30)
    (model,) = learn_shape_models([frags], book, ANYWHERE)
    bank = drawn_bank([model], book)
    m_full, m_light = match_bank(bank, full[3]), match_bank(bank, light[3])
    for x, y in zip(m_full, m_light, strict=True):
        torch.testing.assert_close(x, y, rtol=0, atol=0, equal_nan=True)
    assert len(pickle.dumps(light[3])) < 0.2 * len(pickle.dumps(full[3]))


def test_match_onto_puts_the_model_on_the_fragments_edges():
    # The figures draw each model matched onto a training fragment: on a fragment whose shape is stretched
    # and moved against its box, the matched points lie on the drawn outline, the model's own do not.
    frags, book, model = drawn_model()
    img = np.full((160, 200), 40, np.uint8)
    diag, centre = 120.0, np.array([100.0, 80.0])
    drawn = SHAPE * [1.2, 0.9] + [0.06, -0.04]  # in box units about the box centre
    cv2.polylines(img, [(centre + drawn * diag).round().astype(np.int32)], True, 220, 2)
    size = np.array([0.8, 0.6]) * diag / np.hypot(0.8, 0.6)
    frag = fragment_from_contours(extract_pas(img), np.concatenate([centre - size / 2, centre + size / 2]), **TIGHT)
    (warped,) = match_onto([model.points], [model.orientation], [frag])
    assert warped.shape == model.points.shape
    before = polyline_distance(model.points.numpy(), drawn)
    after = polyline_distance(warped.numpy(), drawn)
    # (the 2 px line's edgels lie about 1 px = 0.008 units off its centre line)
    assert np.median(after) < 0.015 and np.median(after) < 0.4 * np.median(before), (np.median(after),
                                                                                      np.median(before))
    assert match_onto([], [], []) == []
    with pytest.raises(ValueError, match="match_onto"):
        match_onto([model.points], [], [frag])


def test_codebook_from_at_most_codebook_images_fragments_evenly_spaced():
    """learn_models: the category's codebook from every fragment of its clusters, or with codebook_images=k
    from k of them evenly spaced in cluster order (learn_codebook on those fragments' PAS); each cluster still
    learns its model from all its own fragments."""
    from graspnet_affordance.detection.config import LearningConfig
    from graspnet_affordance.detection.learning import learn_models

    frags = [fragment_from_contours(extract_pas(img, KAS), box, **TIGHT) for img, box in fragments(10, 3)]
    clusters, groups = [frags[:6], frags[6:]], ["thing/a", "thing/b"]

    def book(pool):
        return learn_codebook(torch.cat([f.pas_descriptor for f in pool]), torch.cat([f.pas_strength for f in pool]),
                              threshold=1.0, max_types=30)

    every = learn_models(clusters, groups, LearningConfig(codebook_threshold=1.0, part_region=0))
    some = learn_models(clusters, groups, LearningConfig(codebook_threshold=1.0, part_region=0, codebook_images=4))
    for got, pool in ((every, frags), (some, [frags[i] for i in (0, 3, 6, 9)])):
        ref = book(pool)
        torch.testing.assert_close(got.codebooks["thing"].types, ref.types, rtol=0, atol=0)
        torch.testing.assert_close(got.codebooks["thing"].size, ref.size, rtol=0, atol=0)
    assert int(some.codebooks["thing"].size.sum()) < int(every.codebooks["thing"].size.sum())
    assert len(some.models) == 2 and [len(m.energy) for m in some.models] == [6, 4]
    with pytest.raises(ValueError, match="codebook_images"):
        LearningConfig(codebook_images=-1)


def _pool(rng, n=40, n_frags=6, T=3, grid=None):
    """A PAS pool of n PAS over n_frags fragments, T types (some weights 0), cells inside the grid."""
    grid = grid or _cell_grid(ShapeModelParams(), torch.float64)
    hi = grid.shape.to(torch.float64) - 1e-6
    cell = torch.tensor(rng.uniform(0, 1, (n, 3))) * torch.tensor([4.0, 4.0, 3.0]) + (hi / 2 - 2).clamp_min(0)
    weight = torch.tensor(rng.uniform(0, 1, (n, T)) * (rng.uniform(0, 1, (n, T)) < 0.5))
    strength = torch.tensor(rng.uniform(0.1, 1.0, n))
    strength[0] = 0.0  # votes nothing
    frag = torch.tensor(rng.integers(0, n_frags, n))
    return grid, _PASPool(cell, strength, frag, weight, torch.zeros(n, 12, 2), torch.zeros(n, 12))


def test_cell_counts_count_the_fragments_voting_in_each_cell_block():
    rng = np.random.default_rng(0)
    grid, pool = _pool(rng)
    owner = torch.tensor([0, 0, 1, 1, 1, 0])
    counts = _cell_counts(pool, owner, 2, grid)
    shape = grid.shape.tolist()
    voters = {}
    for i in range(len(pool.frag)):
        for t in range(pool.weight.shape[1]):
            if pool.weight[i, t] * pool.strength[i] <= 0:
                continue
            base = np.floor(pool.cell[i].numpy()).astype(int)
            for off in itertools.product((0, 1), repeat=3):  # the cell and those one bin above it
                c = tuple(min(max(b + o, 0), s - 1) for b, o, s in zip(base, off, shape, strict=True))
                voters.setdefault((int(owner[pool.frag[i]]), t, *c), set()).add(int(pool.frag[i]))
    ref = torch.zeros_like(counts)
    for key, frags in voters.items():
        ref[key] = len(frags)
    assert torch.equal(counts, ref) and counts.max() >= 2


def test_repeat_needed_falls_back_to_the_best_cell_or_to_no_part():
    p = ShapeModelParams(min_repeat=0.3, fallback_repeat=0.15, relative_repeat=0.8)
    counts = torch.zeros(3, 1, 1, 1, 2, dtype=torch.float64)
    counts[0, 0, 0, 0, 1], counts[1, 0, 0, 0, 0], counts[2, 0, 0, 0, 0] = 5, 2, 1
    need = _repeat_needed(counts, torch.tensor([10.0, 10.0, 10.0], dtype=torch.float64), p)
    assert need.tolist() == [0.3, pytest.approx(0.16), math.inf]


def test_peaks_are_local_maxima_that_recur_often_enough():
    grid = _cell_grid(ShapeModelParams(), torch.float64)
    counts = torch.zeros(1, 2, 5, 5, 3, dtype=torch.float64)
    counts[0, 0, 2, 2, 1], counts[0, 0, 2, 3, 1] = 6, 5  # a maximum and its lower neighbour
    counts[0, 1, 0, 0, 0], counts[0, 1, 4, 4, 2], counts[0, 1, 2, 2, 2] = 3, 1, 2  # enough; under 2; under need
    parts = _peaks(counts, torch.tensor([0.3], dtype=torch.float64), torch.tensor([10.0], dtype=torch.float64), grid)
    assert parts.model.tolist() == [0, 0] and parts.pas_type.tolist() == [0, 1]
    assert parts.height.tolist() == [0.6, 0.3]
    torch.testing.assert_close(parts.centre, grid.lo + (torch.tensor([[2, 2, 1], [0, 0, 0]]) + 0.5) * grid.bins)


def test_occurrences_are_each_fragments_nearest_pas_of_the_type_within_a_bin():
    rng = np.random.default_rng(1)
    grid, pool = _pool(rng, n=60)
    owner = torch.tensor([0, 0, 1, 1, 1, 0])
    centre = grid.lo + torch.tensor(rng.uniform(0, 1, (5, 3))) * 4 * grid.bins + (grid.shape / 2 - 2) * grid.bins
    parts = _Parts(torch.tensor([0, 1, 0, 1, 1]), torch.tensor([0, 1, 2, 0, 2]), centre, torch.ones(5))
    chosen, cost = _occurrences(parts, pool, owner, grid, 6)
    for q in range(5):
        at = ((centre[q] - grid.lo) / grid.bins).numpy()
        for f in range(6):
            cand = [i for i in range(60) if pool.frag[i] == f and owner[f] == parts.model[q]
                    and pool.weight[i, parts.pas_type[q]] > 0 and np.abs(pool.cell[i].numpy() - at).max() <= 1]
            d = {i: np.abs(pool.cell[i].numpy() - at).max() for i in cand}
            ref = {i for i in cand if d[i] == min(d.values())}
            assert {int(i) for i in torch.nonzero(chosen[q] & (pool.frag == f)).flatten()} == ref
    assert chosen.any()


def test_duplicate_suppression_is_the_greedy_visit_strongest_first():
    rng = np.random.default_rng(2)
    Q = 14
    chosen = torch.tensor(rng.uniform(0, 1, (Q, 30)) < 0.3)
    chosen[1::3] = chosen[0::3][: len(chosen[1::3])]  # some parts share their occurrences
    height = torch.tensor(rng.integers(1, 5, Q) / 10.0)  # ties
    model = torch.tensor(rng.integers(0, 2, Q))
    n_frag = torch.tensor([8.0, 10.0], dtype=torch.float64)
    keep = _suppress_duplicates(chosen, height, model, n_frag, 0.5)
    c = chosen.numpy().astype(float)
    kept = []
    for i in sorted(range(Q), key=lambda i: (-height[i].item(), i)):
        share = [(c[i] @ c[j]) / n_frag[model[i]].item() for j in kept if model[j] == model[i]]
        if not any(s > 0.5 for s in share):
            kept.append(i)
    assert sorted(kept) == torch.nonzero(keep).flatten().tolist() and 0 < len(kept) < Q


def test_strongest_parts_per_model_in_order_at_most_max_parts():
    height = torch.tensor([0.5, 0.9, 0.5, 0.7, 0.3, 0.9, 0.6])
    keep = torch.tensor([True, True, True, True, True, False, True])
    model = torch.tensor([1, 0, 1, 1, 0, 1, 0])
    assert _strongest_per_model(height, keep, model, 2).tolist() == [1, 6, 3, 0]
    assert _strongest_per_model(height, keep, model, 5).tolist() == [1, 6, 4, 3, 0, 2]


def test_initial_points_merge_near_duplicates_and_leave_out_flat_models():
    seg = torch.tensor([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0]])
    up = torch.tensor([[0.0, 0.05], [0.0, 0.15], [0.0, 0.25]])
    along = seg + torch.tensor([0.3, 0.0])
    # model 0: two parts, an L each, 0.003 apart (one grid cell of 0.02); model 1: one straight line
    points = torch.stack([torch.cat([seg, up]), torch.cat([seg + 0.003, up]), torch.cat([seg, along])]).double()
    orient = torch.tensor([[0.0] * 3 + [math.pi / 2] * 3] * 2 + [[0.0] * 6], dtype=torch.float64)
    parts = _Parts(torch.tensor([0, 0, 1]), torch.zeros(3, dtype=torch.long), torch.zeros(3, 3), torch.ones(3),
                   points, orient)
    got = _initial_points(parts, ShapeModelParams(point_spacing=0.02, min_spread=0.01))
    assert got.model.tolist() == [0]  # model 1 has no shape
    assert int(got.mask[0].sum()) == 6  # the two Ls merged point by point, at their means
    torch.testing.assert_close(got.points[0][got.mask[0]].sort(0).values,
                               torch.cat([seg + 0.0015, up]).double().sort(0).values)
    torch.testing.assert_close(got.orientation[0][got.mask[0]].sort().values, orient[0].sort().values)


def test_deformation_model_is_the_principal_subspace_of_the_warps():
    rng = np.random.default_rng(3)
    F, k2 = 12, 8
    modes = np.linalg.qr(rng.normal(size=(k2, k2)))[0]
    warp = rng.normal(size=(F, k2)) * [3.0, 1.5, 0.3, 0.1, 0.01, 0.0, 0.0, 0.0] @ modes.T + rng.normal(size=k2)
    theta = torch.tensor(np.concatenate([rng.normal(size=(F, 6)), warp], 1))
    p = ShapeModelParams(variance_kept=0.95, relaxation=3.0)
    mean, basis = _deformation_model(theta, p)
    torch.testing.assert_close(mean, theta.mean(0))
    lam, vec = np.linalg.eigh(np.cov(warp.T))
    lam, vec = lam[::-1], vec[:, ::-1]
    q = int(np.searchsorted(np.cumsum(lam) / lam.sum(), 0.95) + 1)
    assert basis.shape == (6 + k2, 6 + q) and 1 <= q < k2
    assert torch.equal(basis[:6, :6], torch.eye(6, dtype=torch.float64)) and not basis[:6, 6:].any()
    ref = vec[:, :q] * (3.0 * np.sqrt(lam[:q]))
    np.testing.assert_allclose(basis[6:, 6:].numpy() @ basis[6:, 6:].numpy().T, ref @ ref.T, atol=1e-9)
    _, one = _deformation_model(theta[:1], p)  # one fit: no variance, the affine part only
    assert one.shape == (6 + k2, 6)


def test_part_region_has_one_default_and_back_matching_its_own_scene_cap():
    from graspnet_affordance.detection import LearningConfig
    from graspnet_affordance.vision.shape_model import PART_REGION, Fragment, back_match

    assert ShapeModelParams().part_region == LearningConfig().part_region == PART_REGION == 2.0
    # back-matching caps each training fragment's edgels (a setting of learning, 400), not a test image's
    # seed scene (DetectionConfig.max_scene_points, 300)
    assert ShapeModelParams().back_match_scene_points == 400 and DetectionConfig().max_scene_points == 300
    g = torch.Generator().manual_seed(0)
    z = torch.zeros(0, dtype=torch.float64)
    frags = [Fragment(torch.rand(n, 2, generator=g, dtype=torch.float64) - 0.5, torch.zeros(n, dtype=torch.float64),
                      z.view(0, 2), z, z, z.view(0, 6), z.view(0, 12, 2), z.view(0, 12), 100.0) for n in (30, 90)]
    model = torch.rand(1, 10, 2, generator=g, dtype=torch.float64) - 0.5
    match = back_match(model, torch.zeros(1, 10, dtype=torch.float64), torch.ones(1, 10, dtype=torch.bool),
                       torch.tensor([0, 0]), frags, ShapeModelParams(back_match_scene_points=50))
    assert match.scene.shape[:2] == (2, 50) and match.scene_mask.sum(1).tolist() == [30, 50]
    assert match.result.warped.shape == (2, 10, 2)
    # the subset is the fragment's own points
    assert (match.scene[1][match.scene_mask[1]][:, None] == frags[1].points[None]).all(-1).any(1).all()
