"""The detection's matching score: the matched points as a fraction of the model (the default) or as a count
(the seed's §2.4.2, Table 8.1's Wnomp weighs a count)."""

import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from graspnet_affordance.detection import DetectionConfig
from graspnet_affordance.detection.match import match_bank
from graspnet_affordance.vision.pas import extract_pas

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from drawn_shapes import SHAPE, drawn_bank, drawn_model  # noqa: E402


def test_the_count_score_adds_the_matched_points_times_the_weight():
    _, book, model = drawn_model()
    img = np.full((240, 320), 40, np.uint8)
    cv2.polylines(img, [(np.array([160.0, 120.0]) + SHAPE * 120).round().astype(np.int32)], True, 220, 2)
    c = extract_pas(img)
    K = len(model.points)
    seeds = (torch.tensor([[[160.0, 120.0], [150.0, 125.0]]]), torch.full((1, 2), float(model.box_diagonal)))
    out = {}
    for term in ("fraction", "count"):
        for w in (0.1, 1.0):
            cfg = DetectionConfig(matched_term=term, w_matched=w, w_distance=10.0, prune_after=0.0)
            out[term, w] = match_bank(drawn_bank([model], book), c, cfg, seeds=seeds)
    for w in (0.1, 1.0):
        a, b = out["fraction", w], out["count", w]
        torch.testing.assert_close(a.box, b.box)  # the same match (no pruning: the score only ranks seeds)
        n = float(b.score - a.score) / w / (1 - 1 / K)  # count - count / K = n (1 - 1/K)
        assert n == pytest.approx(round(n), abs=1e-3) and K / 2 < round(n) <= K  # most points matched
    with pytest.raises(ValueError, match="matched_term"):
        DetectionConfig(matched_term="share")


def test_a_bank_of_two_categories_matches_as_each_category_alone():
    # Two categories with their own codebooks (another clustering threshold: other PAS types) in one call: each
    # model's seeds come from its category's codebook, and its match is the one it has when its category is
    # matched alone (up to float32 round-off of another batch).
    from graspnet_affordance.detection import ShapeModelBank
    from graspnet_affordance.vision.codebook import learn_codebook

    frags, book, model = drawn_model()
    other = learn_codebook(torch.cat([f.pas_descriptor for f in frags]), torch.cat([f.pas_strength for f in frags]),
                           threshold=2.5, max_types=12)
    hand = [torch.tensor([[1.0, 0, 0, 0]], dtype=torch.float64)] * 2
    bank = ShapeModelBank.from_models([model, model], ["a/cup", "b/cup"], [0, 0], [[0], [0]], hand, [False] * 2,
                                      {"a": book, "b": other}, detection=DetectionConfig())
    img = np.full((240, 320), 40, np.uint8)
    cv2.polylines(img, [(np.array([150.0, 110.0]) + SHAPE * 120).round().astype(np.int32)], True, 220, 2)
    cv2.line(img, (10, 10), (60, 40), 180, 2)
    c = extract_pas(img)
    both = match_bank(bank, c)
    for k, cat in enumerate(("a", "b")):
        alone = match_bank(bank.select(category=cat), c)
        torch.testing.assert_close(both.seed_boxes[k:k + 1], alone.seed_boxes, equal_nan=True)
        torch.testing.assert_close(both.score[k:k + 1], alone.score, rtol=1e-3, atol=1e-3)
        torch.testing.assert_close(both.box[k:k + 1], alone.box, rtol=1e-3, atol=0.05)
    assert not torch.equal(both.seed_boxes[0], both.seed_boxes[1])  # the codebooks differ, so do the seeds
