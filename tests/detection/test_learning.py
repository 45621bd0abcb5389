"""Step II on drawn validation images: labels from planted ground truth, then the threshold sweep."""

import cv2
import numpy as np
import torch
from drawn_shapes import SHAPE, drawn_bank, drawn_model

from graspnet_affordance.detection import FilterConfig, match_bank
from graspnet_affordance.detection.learning import label_verdicts, step_one, step_two, validation_matches
from graspnet_affordance.evaluation.assessment import CORRECT, INVALID, NOT_FOUND, WRONG, GroundTruth
from graspnet_affordance.vision.filtering import energy_filter, sweep_thresholds
from graspnet_affordance.vision.pas import extract_pas


def test_label_verdicts_map_algorithm_9_to_step_two_labels():
    got = label_verdicts(np.array([CORRECT, WRONG, INVALID, NOT_FOUND]))
    assert got.tolist() == [1, 0, -1, -1]


def _view(centre, diag=120.0):
    img = np.full((240, 320, 3), 40, np.uint8)
    cv2.polylines(img, [(np.asarray(centre) + SHAPE * diag).round().astype(np.int32)], True, (220, 220, 220), 2)
    cv2.line(img, (10, 10), (60, 40), (180, 180, 180), 2)
    size = np.array([0.8, 0.6]) * diag / np.hypot(0.8, 0.6)
    return img, np.concatenate([np.asarray(centre) - size / 2, np.asarray(centre) + size / 2])


def test_validation_labels_come_from_the_planted_ground_truth():
    # Three views with the shape at known places. The truth of view 0 is the shape's own box (its match is
    # correct), of view 1 a box elsewhere (wrong), of view 2 none (left out). The hands match the truth's.
    _, book, model = drawn_model()
    bank = drawn_bank([model, model], book)
    q = torch.tensor([1.0, 0, 0, 0], dtype=torch.float64)
    views = [_view((150, 120)), _view((170, 110)), _view((140, 125))]
    truths = []
    for k, (_, box) in enumerate(views):
        b = box if k == 0 else (box + np.array([200, 150, 200, 150]) if k == 1 else np.full(4, np.nan))
        truths.append(GroundTruth(np.array([[b, b]]), q[None].numpy(), np.zeros(1, bool), np.zeros((1, 2, 4)),
                                  np.zeros(1, bool)))
    contours = {k: extract_pas(img) for k, (img, _) in enumerate(views)}
    calls = []
    candidates = torch.tensor([True, False])  # the second model did not survive step I: not matched
    got = validation_matches(bank, candidates, {"drawn": [0, 1, 2]}, contours.__getitem__, truths.__getitem__,
                             step=lambda: calls.append(1))
    assert len(calls) == 3 and got.score.shape == (2, 3) and got.label.shape == (2, 3)
    assert got.label[0].tolist() == [1, 0, -1]
    assert torch.isinf(got.score[1]).all() and got.label[1].tolist() == [-1, -1, -1]
    for k in range(3):  # the scores are the bank's match of the candidate alone
        assert float(got.score[0, k]) == float(match_bank(bank.select([0]), contours[k]).score[0])
    sweep, keep = step_two(got, candidates, FilterConfig(kappa_threshold=-1.0))
    ref = sweep_thresholds(got.score, got.label, "kappa")
    torch.testing.assert_close(sweep.threshold, ref.threshold)
    assert keep.tolist() == [True, False]  # non-candidates stay dropped whatever their criterion


def test_step_one_is_the_energy_filter_per_grasp_type():
    _, book, model = drawn_model()
    bank = drawn_bank([model] * 12, book)
    bank = bank.__class__(**{**{k: getattr(bank, k) for k in bank.__dataclass_fields__},
                             "mean_energy": torch.arange(12, dtype=torch.float64).flip(0)})
    keep = step_one(bank)
    ref = energy_filter(bank.mean_energy, torch.zeros(12, dtype=torch.long), bank.girdle)
    assert keep.tolist() == ref.tolist() and int(keep.sum()) == 10  # k = min(12, max(ceil(9.6), 10))
    assert not bool(keep[:2].any())  # the two highest energies go


def test_validation_rows_are_spread_over_every_grasp_type():
    # The validation object's views come type after type (12 each); step II's 40 must include every type's views,
    # about evenly, not the first 40 (three types and a third).
    from graspnet_affordance.detection.learning import validation_rows

    types = np.repeat(np.arange(7), 12)  # 84 views of 7 types
    rows = list(range(1000, 1084))
    got = validation_rows(rows, 40)
    assert len(got) == 40 == len(set(got)) and got == sorted(got) and set(got) <= set(rows)
    per_type = np.bincount(types[np.array(got) - 1000], minlength=7)
    assert per_type.min() >= 5 and per_type.max() <= 6
    assert validation_rows(rows[:30], 40) == rows[:30] and validation_rows(rows, 0) == rows
