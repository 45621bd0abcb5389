"""The match's region box (detection.match.region_boxes): the seed's box carried by the fit's affine part, its
move bounded by ``max_box_shift`` x the seed scale and its size factor by ``max_box_scale``."""

import math
from types import SimpleNamespace

import pytest
import torch

from graspnet_affordance.detection import DetectionConfig
from graspnet_affordance.detection.match import _Annealed, region_boxes
from graspnet_affordance.matching.hough import HoughHypotheses
from graspnet_affordance.matching.tps_rpm import AnnealState

F64 = torch.float64


def _case(affine_scale: float, shift: tuple[float, float]):
    """One model (region box [-0.25, -0.1, 0.25, 0.3] in model units), two seeds; the second scores best. Its
    fit scales by ``affine_scale`` about the image origin and then moves by ``shift`` pixels."""
    bank = SimpleNamespace(region=torch.tensor([[-0.25, -0.1, 0.25, 0.3]], dtype=F64))
    hyp = HoughHypotheses(torch.tensor([[[50.0, 40.0], [120.0, 90.0]]], dtype=F64),
                          torch.tensor([[40.0, 80.0]], dtype=F64),
                          torch.zeros(1, 2, dtype=F64), torch.ones(1, 2, dtype=F64), torch.ones(1, 2, dtype=torch.bool))
    A = torch.zeros(2, 3, 2, dtype=F64)
    A[:, 1:] = torch.eye(2, dtype=F64)
    A[1, 1:] *= affine_scale
    A[1, 0] = torch.tensor(shift, dtype=F64)
    z = torch.zeros(2, 4, 2, dtype=F64)
    res = _Annealed(torch.tensor([0.1, 0.7], dtype=F64), A, z, AnnealState(z[..., 0], z[..., 0], z, A, z))
    return bank, hyp, res, torch.arange(2).view(1, 2)


def _expected(affine_scale, shift, max_shift, max_scale):
    """The closed form for the second seed: seed box centre (120, 90 + 0.1 x 80), half size (20, 16)."""
    cx, cy, hx, hy = 120.0, 98.0, 20.0, 16.0
    mx, my = affine_scale * cx + shift[0] - cx, affine_scale * cy + shift[1] - cy
    n = math.hypot(mx, my)
    k = min(1.0, max_shift * 80.0 / n) if n > 0 else 1.0
    f = min(max(affine_scale, 1 / max_scale), max_scale)
    x, y = cx + k * mx, cy + k * my
    return [x - f * hx, y - f * hy, x + f * hx, y + f * hy]


@pytest.mark.parametrize("affine_scale,shift,max_shift,max_scale", [
    (1.0, (3.0, -2.0), 0.05, 1.25),  # within the shift bound: the box follows the fit
    (1.0, (30.0, 40.0), 0.05, 1.25),  # moved 50 px, bounded to 4 px along the move
    (1.8, (0.0, 0.0), math.inf, 1.25),  # grown 1.8x, bounded to 1.25x
    (0.5, (60.0, 49.0), math.inf, 1.25),  # shrunk 0.5x, bounded to 0.8x; free move
    (1.8, (0.0, 0.0), math.inf, 2.0),  # the earlier rule: 1.8x kept
])
def test_region_box_follows_the_fit_within_both_bounds(affine_scale, shift, max_shift, max_scale):
    bank, hyp, res, kept = _case(affine_scale, shift)
    config = DetectionConfig(max_box_shift=max_shift, max_box_scale=max_scale, dtype="float64")
    box = region_boxes(bank, hyp, res, kept, config).box
    eps = torch.finfo(F64).eps
    torch.testing.assert_close(box[0], torch.tensor(_expected(affine_scale, shift, max_shift, max_scale), dtype=F64),
                               rtol=0, atol=256 * eps * 200)


def test_box_scale_below_one_is_refused():
    with pytest.raises(ValueError, match="max_box_scale"):
        DetectionConfig(max_box_scale=0.9)
