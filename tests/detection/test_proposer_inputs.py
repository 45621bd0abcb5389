"""GraspProposer refuses bad images with a clear ValueError before any matching."""

import dataclasses

import numpy as np
import pytest
import torch
from drawn_shapes import drawn_bank, drawn_model

import graspnet_affordance.proposer as proposer_module
from graspnet_affordance.proposer import GraspProposer


@pytest.fixture(scope="module")
def proposer():
    _, book, model = drawn_model()
    bank = drawn_bank([model], book)
    bank = dataclasses.replace(bank, image_size=(64, 48), threshold=torch.zeros(1, dtype=torch.float64))
    return GraspProposer(bank, only_kept=False)


def _never(*args, **kwargs):
    raise AssertionError("a bad input reached the matching")


GOOD = np.zeros((48, 64, 3), np.uint8)
BAD = [
    (np.zeros((48, 64), np.uint8), "RGB \\(H, W, 3\\)"),  # grey
    (np.zeros((48, 64, 4), np.uint8), "RGB \\(H, W, 3\\)"),  # RGBA
    (np.zeros((48, 64, 3), np.float32), "uint8"),  # float
    (np.full((48, 64, 3), np.nan), "uint8"),  # NaN can only come as floats
    (np.zeros((0, 0, 3), np.uint8), "empty"),
    ([[0, 0, 0]], "numpy array"),
    (np.zeros((96, 128, 3), np.uint8), "learned on 64 x 48"),  # another size than the bank's
]


@pytest.mark.parametrize("left,message", BAD)
def test_bad_left_images_are_refused(proposer, monkeypatch, left, message):
    monkeypatch.setattr(proposer_module, "match_bank", _never)
    with pytest.raises(ValueError, match=message):
        proposer.propose(left, GOOD)


def test_mismatched_pairs_and_backgrounds_are_refused(proposer, monkeypatch):
    monkeypatch.setattr(proposer_module, "match_bank", _never)
    with pytest.raises(ValueError, match="right: shape"):
        proposer.propose(GOOD, np.zeros((48, 60, 3), np.uint8))
    with pytest.raises(ValueError, match="background_right: shape"):
        proposer.propose(GOOD, GOOD, GOOD, np.zeros((40, 64, 3), np.uint8))
    with pytest.raises(ValueError, match="right: expected uint8"):
        proposer.propose(GOOD, GOOD.astype(np.float64))
    with pytest.raises(TypeError, match="ShapeModelBank"):
        GraspProposer({"models": []})


def test_a_good_pair_reaches_the_matching(proposer, monkeypatch):
    calls = []
    real = proposer_module.match_bank
    monkeypatch.setattr(proposer_module, "match_bank", lambda *a, **k: calls.append(1) or real(*a, **k))
    assert proposer.propose(GOOD, GOOD) == []  # a blank image: no edges, no match
    assert calls


def test_single_image_proposals_have_left_boxes_and_no_location():
    import cv2
    from drawn_shapes import SHAPE

    _, book, model = drawn_model()
    bank = dataclasses.replace(drawn_bank([model], book), threshold=torch.full((1,), -1e9, dtype=torch.float64))
    img = np.full((240, 320, 3), 40, np.uint8)
    cv2.polylines(img, [(np.array([160.0, 120.0]) + SHAPE * 120).round().astype(np.int32)], True, (220,) * 3, 2)
    p = GraspProposer(bank, only_kept=False)
    alone = p.propose(img, None)
    pair = p.propose(img, img)
    assert alone and all(h.box_right is None and h.location is None for h in alone)
    assert [h.score for h in alone] == [h.score for h in pair]
    np.testing.assert_array_equal(alone[0].box_left, pair[0].box_left)
    # the outline: the model's points as the left match warped them (match_bank on the same PAS)
    from graspnet_affordance.detection import match_bank

    m = match_bank(bank, p.contours(img))
    np.testing.assert_array_equal(alone[0].outline_left, m.warped[0][bank.point_mask[0]].numpy())
    assert alone[0].outline_left.shape == (int(bank.point_mask[0].sum()), 2)
    assert np.isnan(alone[0].right_score) or alone[0].right_score == -np.inf
