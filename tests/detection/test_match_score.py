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
