"""Models from boxed single images and their best matches (detection.boxed, the seed's Table 7.1 set-up)."""

import numpy as np
import pytest
from drawn_shapes import fragments, scene

from graspnet_affordance.detection import DetectionConfig, LearningConfig, PASConfig, WindowConfig
from graspnet_affordance.detection.boxed import (
    BoxedImage,
    best_boxes,
    learn_boxed_bank,
    window_box,
    with_boxed_windows,
)
from graspnet_affordance.vision.boxes import box_iou
from graspnet_affordance.vision.pas import extract_pas
from graspnet_affordance.vision.shape_model import fragment_window

LEARNING = LearningConfig(context=0.0, min_window=0.0)  # fragments framed by their boxes


@pytest.fixture(scope="module")
def boxed():
    training = {"cup": [BoxedImage(extract_pas(img), box) for img, box in fragments(12, 0)]}
    bank = learn_boxed_bank(training, "drawn", LEARNING, DetectionConfig(), PASConfig(), (320, 240))
    negatives = [extract_pas(scene((0, 0), 50 + k, shape=False)[0]) for k in range(6)]
    return with_boxed_windows(bank, training, negatives, LEARNING, WindowConfig(negative_images=6))


def test_a_bank_of_one_model_per_region(boxed):
    assert boxed.group == ("drawn/cup",) and boxed.windows is not None and len(boxed.windows) == 1
    box = np.array([10.0, 20.0, 50.0, 40.0])
    loose = LearningConfig()
    w = window_box(box, loose)
    np.testing.assert_allclose(w[2:] - w[:2], fragment_window(box, loose.context, loose.min_window))
    np.testing.assert_allclose((w[:2] + w[2:]) / 2, (box[:2] + box[2:]) / 2)


@pytest.mark.parametrize("hypotheses", ["hough", "window"])
@pytest.mark.parametrize("mode", ["single", "stereo"])
def test_best_boxes_find_the_planted_pair(boxed, hypotheses, mode):
    # the shape at (170, 120) in the left image and 30 pixels to the left in the right (a rectified rig)
    left, truth_l = scene((170.0, 120.0), 11)
    right, truth_r = scene((140.0, 120.0), 12)
    box, score, seeds = best_boxes(boxed, extract_pas(left), extract_pas(right), mode, hypotheses,
                                   disparity=(20.0, 40.0))
    assert box.shape == (1, 2, 4) and score.shape == (1, 2) and np.isfinite(score.numpy()).all()
    assert seeds.shape[:2] == (1, 2) and seeds.shape[3] == 4
    for v, truth in enumerate((truth_l, truth_r)):
        assert float(box_iou(box[0, v].numpy(), truth)) > 0.5
        assert np.nanmax(box_iou(seeds[0, v].numpy(), truth)) > 0.3  # some seed near the shape


def test_bad_inputs_are_refused(boxed):
    with pytest.raises(ValueError, match="mode one of"):
        best_boxes(boxed, None, None, "triple", "hough")
    with pytest.raises(ValueError, match="every region needs boxed images"):
        learn_boxed_bank({"cup": []}, "drawn", LEARNING, DetectionConfig(), PASConfig(), (320, 240))
