"""The seed's detector on drawn images: sliding-window SVM seeds (§7.3.2) and joint stereo matching (§7.3.1)."""

import numpy as np
import pytest
import torch
from drawn_shapes import drawn_bank, drawn_model, fragments, scene

from graspnet_affordance.detection import (
    DetectionConfig,
    ShapeModelBank,
    WindowConfig,
    match_bank,
    match_bank_stereo,
    train_window_classifiers,
)
from graspnet_affordance.detection.match import stereo_pairs
from graspnet_affordance.detection.windows import window_seeds
from graspnet_affordance.matching.hough import HoughHypotheses
from graspnet_affordance.matching.stereo import epipolar_error
from graspnet_affordance.matching.window import box_iou_pairs, pixel_histograms
from graspnet_affordance.vision.codebook import soft_assign
from graspnet_affordance.vision.pas import extract_pas


@pytest.fixture(scope="module")
def window_bank():
    _, book, model = drawn_model()
    bank = drawn_bank([model], book, hypotheses="window")
    positives = [[(extract_pas(img), box) for img, box in fragments(12, 0)]]
    negatives = [[extract_pas(scene((0, 0), 100 + k, shape=False)[0]) for k in range(30)]]
    clf = train_window_classifiers(bank, positives, negatives, config=WindowConfig(negative_images=30))
    return bank.with_windows(clf)


def test_window_seeds_find_the_planted_shape_and_score_as_the_classifier_does(window_bank):
    bank = window_bank
    assert len(bank.windows) == 1 and bool((bank.windows.dual != 0).any())
    config = bank.detection
    for k, centre in enumerate(((200.0, 120.0), (120.0, 140.0))):
        img, truth = scene(centre, k)
        c = extract_pas(img)
        hyp = window_seeds(bank, c, bank.codebook("drawn"), config)
        assert hyp.valid[0, 0] and bool((hyp.score[0, :-1] >= hyp.score[0, 1:]).all())
        # the best window: on the planted shape (PASCAL's IoU >= 1/2), its centre within two grid steps
        side = float(hyp.scale[0, 0]) / float(bank.box_diagonal[0]) * bank.windows.size[0]
        best = torch.cat([hyp.centre[0, 0] - side / 2, hyp.centre[0, 0] + side / 2]).double()
        assert float(box_iou_pairs(best, torch.as_tensor(truth)[None])[0]) >= 0.5
        assert float((hyp.centre[0, 0].double() - torch.tensor(centre)).norm()) <= 2 * config.window_step
        # its score is the classifier's decision on that window's histogram, computed directly (float64)
        loc = torch.as_tensor(c.pas.location, dtype=torch.float64)
        x = pixel_histograms(loc, soft_assign(bank.codebook("drawn"), c.pas.descriptor).double(), best[None],
                             bank.windows.grid, (320, 240))
        ref = bank.windows.svm.decision(torch.nn.functional.pad(x, (0, bank.windows.support.shape[-1] - x.shape[1])))
        # float32 scanning: kernel values up to 2^10 with 10 eps relative error each, over |dual| <= C per vector
        eps = torch.finfo(torch.float32).eps
        tol = 4 * 10 * eps * (float(bank.windows.dual.abs().sum()) * 2**10 + float(bank.windows.intercept.abs()))
        assert abs(float(hyp.score[0, 0]) - float(ref[0])) <= tol
    # a view without the shape scores below the views with it
    empty = window_seeds(bank, extract_pas(scene((0, 0), 7, shape=False)[0]), bank.codebook("drawn"), config)
    assert float(empty.score[0, 0]) < float(hyp.score[0, 0])
    # and the seeds drive TPS-RPM to the shape
    m = match_bank(bank, c)
    assert float(box_iou_pairs(m.box[0], torch.as_tensor(truth)[None])[0]) > 0.3


def test_window_classifiers_survive_save_load_and_select(window_bank, tmp_path):
    bank = window_bank
    two = ShapeModelBank(**{**{k: getattr(bank, k) for k in bank.__dataclass_fields__ if k != "windows"}}).select(
        [0, 0])
    assert two.windows is None
    path = bank.save(tmp_path / "bank.pt")
    back = ShapeModelBank.load(path)  # weights_only
    for name in ("support", "dual", "intercept", "gamma", "size"):
        torch.testing.assert_close(getattr(back.windows, name), getattr(bank.windows, name), rtol=0, atol=0)
    assert (back.windows.grid, back.windows.degree, back.windows.coef0) == (bank.windows.grid, bank.windows.degree,
                                                                            bank.windows.coef0)
    sub = back.select([0])
    x = torch.rand(7, bank.windows.support.shape[-1], dtype=torch.float64)
    torch.testing.assert_close(sub.windows.svm.decision(x[None]), bank.windows.svm.decision(x[None]))
    with pytest.raises(ValueError, match="no window classifiers"):
        window_seeds(drawn_bank([drawn_model()[2]], bank.codebook("drawn")), extract_pas(scene((150, 120), 0)[0]),
                     bank.codebook("drawn"), DetectionConfig(hypotheses="window"))
    with pytest.raises(ValueError, match="hypotheses"):
        DetectionConfig(hypotheses="sliding")


def test_stereo_pairs_are_the_cheapest_admissible_pairs():
    g = torch.Generator().manual_seed(0)
    M, H, H2, k = 3, 5, 4, 6
    mk = lambda n: HoughHypotheses(torch.rand(M, n, 2, generator=g, dtype=torch.float64) * 100,  # noqa: E731
                                   20 + 10 * torch.rand(M, n, generator=g, dtype=torch.float64),
                                   torch.zeros(M, n, dtype=torch.float64), torch.zeros(M, n, dtype=torch.float64),
                                   torch.rand(M, n, generator=g) > 0.2)
    left, right = mk(H), mk(H2)
    sigma, disparity = 9.0, (-20.0, 40.0)
    pl, pr = stereo_pairs(left, right, k, sigma, disparity)
    for m in range(M):
        costs = []
        for i in range(H):
            for j in range(H2):
                (xl, yl), (xr, yr) = left.centre[m, i].tolist(), right.centre[m, j].tolist()
                if left.valid[m, i] and right.valid[m, j] and disparity[0] <= xl - xr <= disparity[1]:
                    cost = (yl - yr) ** 2 / (2 * sigma) + abs(np.log(float(left.scale[m, i] / right.scale[m, j])))
                    costs.append((cost, i, j))
        costs.sort()
        n = min(k, len(costs))
        assert pl.valid[m].tolist() == [q < n for q in range(k)] and pr.valid[m].tolist() == pl.valid[m].tolist()
        for q in range(n):
            _, i, j = costs[q]
            torch.testing.assert_close(pl.centre[m, q], left.centre[m, i], rtol=0, atol=0)
            torch.testing.assert_close(pr.centre[m, q], right.centre[m, j], rtol=0, atol=0)
            torch.testing.assert_close(pr.scale[m, q], right.scale[m, j], rtol=0, atol=0)


@pytest.mark.parametrize("hypotheses", ["hough", "window"])
def test_joint_stereo_match_finds_the_planted_pair(window_bank, hypotheses):
    # The shape at (170, 120) in the left image and 30 pixels to the left in the right image (a rectified rig).
    if hypotheses == "window":
        bank = window_bank
    else:
        _, book, model = drawn_model()
        bank = drawn_bank([model], book)
    disparity = 30.0
    left, truth_l = scene((170.0, 120.0), 11)
    right, truth_r = scene((170.0 - disparity, 120.0), 12)
    cl, cr = extract_pas(left), extract_pas(right)
    sm = match_bank_stereo(bank, cl, cr, disparity=(20.0, 40.0), pair_sigma=16.0, epipolar_weight=0.01)
    assert torch.isfinite(sm.score).all()
    for m, truth in ((sm.left, truth_l), (sm.right, truth_r)):
        assert float(box_iou_pairs(m.box[0], torch.as_tensor(truth)[None])[0]) > 0.3
    # the pair's parts agree with each other: the score is left + right - Wepi x the epipolar error of the
    # two warped models, which for a rectified rig is the y disparity of corresponding points
    mask = bank.point_mask
    epi = epipolar_error(sm.left.warped, sm.right.warped, mask=mask)
    torch.testing.assert_close(sm.epipolar, epi, rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(sm.score, sm.left.score + sm.right.score - 0.01 * sm.epipolar, rtol=1e-5, atol=1e-5)
    dy = (sm.left.warped[0, mask[0], 1] - sm.right.warped[0, mask[0], 1]).abs()
    assert float(dy.median()) < 3.0  # pixels: both fits lie on one epipolar band
    dx = (sm.left.box[0, 0] + sm.left.box[0, 2] - sm.right.box[0, 0] - sm.right.box[0, 2]) / 2
    assert abs(float(dx) - disparity) < 8.0


def test_support_buckets_partition_the_models_within_a_factor_two():
    from graspnet_affordance.detection.windows import _buckets

    counts = torch.tensor([21, 1038, 134, 60, 30, 0, 500, 134, 250])
    groups = _buckets(counts)
    seen = torch.cat(groups).sort().values
    assert seen.tolist() == list(range(len(counts)))  # every model once
    for g in groups:
        c = counts[g]
        assert int(c.max()) <= 2 * max(int(c.min()), 1)
    assert len(groups) <= 1 + int(np.ceil(np.log2(1038 / 1)))


def test_a_bank_scans_each_model_as_it_would_alone(window_bank):
    # Two models whose classifiers differ in support size (different negatives): the batched scan of the
    # bank, grouped by support size, gives each model the seeds it gets on its own.
    from graspnet_affordance.detection.windows import WindowClassifiers

    _, book, model = drawn_model()
    small = train_window_classifiers(drawn_bank([model], book, hypotheses="window"),
                                     [[(extract_pas(img), box) for img, box in fragments(4, 1)]],
                                     [[extract_pas(scene((0, 0), 200 + k, shape=False)[0]) for k in range(5)]],
                                     config=WindowConfig(negative_images=5, windows_per_image=3))
    big = window_bank.windows
    V = max(big.support.shape[1], small.support.shape[1])
    pad = lambda x: torch.nn.functional.pad(x, (0, 0) * (x.dim() - 2) + (0, V - x.shape[1]))  # noqa: E731
    both = WindowClassifiers(torch.cat([pad(big.support), pad(small.support)]), torch.cat([pad(big.dual),
                                                                                              pad(small.dual)]),
                             torch.cat([big.intercept, small.intercept]), torch.cat([big.gamma, small.gamma]),
                             torch.cat([big.size, small.size]), big.grid, big.degree, big.coef0)
    n = (both.dual != 0).sum(1)
    assert int(n.max()) > 2 * int(n.min())  # two groups
    bank = drawn_bank([model, model], book, hypotheses="window").with_windows(both)
    c = extract_pas(scene((170.0, 120.0), 3)[0])
    together = window_seeds(bank, c, book, bank.detection)
    for m in range(2):
        alone = window_seeds(bank.select([m]), c, book, bank.detection)
        for a, b in zip(together, alone, strict=True):
            torch.testing.assert_close(a[m], b[0], rtol=1e-6, atol=1e-5)
