"""Stereo-constrained matching (seed §7.3.1, Eq. 7.3, Algorithm 8).

Two steps: pair the left and right Hough (or sliding-window) hypotheses by the
cost of Eq. 7.3 and keep the k cheapest pairs; then run TPS-RPM on both images
of every pair at once, pulling the two TPS toward each other after every update
with a strength that decays with the temperature. The pair's score is the two
single-image scores minus a weighted epipolar error of the matched model points.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import NamedTuple

import torch
from torch import Tensor, nn

from .tps_rpm import MatchProblem, TPSRPMConfig, TPSRPMResult, anneal_problem, match_problem

__all__ = [
    "EPIPOLAR_WEIGHT",
    "stereo_pair_cost",
    "stereo_candidate_pairs",
    "epipolar_error",
    "StereoResult",
    "stereo_problem",
    "split_views",
    "stereo_tps_rpm",
    "StereoTPSRPM",
]

# For rectified cameras (a horizontal baseline) x_l^T F x_r = y_r - y_l: Eq. 7.2.
RECTIFIED_F = ((0.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0))

# Wepi, the weight of the epipolar error in a stereo pair's score (Table 8.1 of the seed). The error is the
# root of the summed squared residuals of all model points in image units (pixels), the single-image scores
# are O(1): hence a small weight.
EPIPOLAR_WEIGHT = 0.01


def stereo_pair_cost(left_centre: Tensor, left_scale: Tensor, right_centre: Tensor, right_scale: Tensor,
                     sigma: float = 1.0) -> Tensor:
    """Log of Eq. 7.3, ``(y_i - y_j)^2 / (2 sigma) + |log(s_i / s_j)|``, for every pair.

    Args:
        left_centre: (..., L, 2) hypothesis centres (x, y); left_scale: (..., L) > 0.
        right_centre: (..., R, 2); right_scale: (..., R) > 0.
        sigma: epipolar tolerance (squared image units, as in Eq. 7.3).
    Returns:
        (..., L, R) log costs (log is monotone, so the order is Eq. 7.3's, without overflow).
    """
    if left_centre.shape[-1] != 2 or right_centre.shape[-1] != 2:
        raise ValueError(f"centres: expected (..., P, 2), got {tuple(left_centre.shape)}, {tuple(right_centre.shape)}")
    if left_scale.shape != left_centre.shape[:-1] or right_scale.shape != right_centre.shape[:-1]:
        raise ValueError("scales: expected (..., P) matching the centres")
    if bool((left_scale <= 0).any()) or bool((right_scale <= 0).any()) or sigma <= 0:
        raise ValueError("scales and sigma must be > 0")
    dy = left_centre[..., :, None, 1] - right_centre[..., None, :, 1]
    return dy.square() / (2 * sigma) + (left_scale.log()[..., :, None] - right_scale.log()[..., None, :]).abs()


def stereo_candidate_pairs(left_centre: Tensor, left_scale: Tensor, right_centre: Tensor, right_scale: Tensor,
                           k: int, sigma: float = 1.0) -> tuple[Tensor, Tensor, Tensor]:
    """The k left/right hypothesis pairs of lowest Eq. 7.3 cost.

    Args:
        as :func:`stereo_pair_cost`; k: number of pairs (capped at L * R).
    Returns:
        left_index (..., k), right_index (..., k) (long), cost (..., k): Eq. 7.3 itself,
        ascending (may be ``inf`` when it overflows; the order is still exact).
    """
    log_cost = stereo_pair_cost(left_centre, left_scale, right_centre, right_scale, sigma)
    R = log_cost.shape[-1]
    k = min(int(k), log_cost.shape[-2] * R)
    best, flat = torch.topk(log_cost.flatten(-2), k, dim=-1, largest=False)
    return flat // R, flat % R, best.exp()


def epipolar_error(
    left: Tensor, right: Tensor, fundamental: Tensor | None = None, mask: Tensor | None = None
) -> Tensor:
    """``sqrt(sum_a (x_l,a^T F x_r,a)^2)`` over corresponding matched model points (seed §7.3.1).

    Args:
        left, right: (B, K, 2) the model mapped into each image (point a <-> point a).
        fundamental: (3, 3) or (B, 3, 3); default the rectified ``F`` (so the term is the y error).
        mask: (B, K) bool.
    Returns:
        (B,) errors.
    """
    if left.shape != right.shape or left.dim() != 3 or left.shape[-1] != 2:
        raise ValueError(f"left/right: expected equal (B, K, 2), got {tuple(left.shape)}, {tuple(right.shape)}")
    F = torch.tensor(RECTIFIED_F, dtype=left.dtype, device=left.device) if fundamental is None else fundamental
    hl = torch.cat([left, torch.ones_like(left[..., :1])], -1)
    hr = torch.cat([right, torch.ones_like(right[..., :1])], -1)
    res = (hl @ F * hr).sum(-1)  # (B, K)
    if mask is not None:
        res = res * mask.to(res.dtype)
    # sqrt is not differentiable at 0; a perfect stereo match has a defined (zero) gradient here.
    sq = res.square().sum(-1)
    return torch.where(sq > 0, sq.clamp_min(torch.finfo(sq.dtype).tiny).sqrt(), 0.0)


class StereoResult(NamedTuple):
    """left, right: :class:`TPSRPMResult` of each image; epipolar: (B,); score: (B,) overall."""

    left: TPSRPMResult
    right: TPSRPMResult
    epipolar: Tensor
    score: Tensor


def _pad_points(x: Tensor, n: int) -> Tensor:
    """(B, P, ...) -> (B, n, ...) with zeros (False) appended along dim 1."""
    widths = (0, 0) * (x.dim() - 2) + (0, n - x.shape[1])
    return torch.nn.functional.pad(x, widths)


def stereo_problem(
    model: Tensor,
    scene_left: Tensor,
    scene_right: Tensor,
    init_left: tuple[Tensor, Tensor] | None = None,
    init_right: tuple[Tensor, Tensor] | None = None,
    model_mask: Tensor | None = None,
    scene_left_mask: Tensor | None = None,
    scene_right_mask: Tensor | None = None,
    deformation: tuple[Tensor, Tensor] | None = None,
) -> MatchProblem:
    """Both views of B stereo pairs as one batch of 2B problems, the B left ones first (Algorithm 8).

    Args:
        as :func:`stereo_tps_rpm`: model (B, K, 2), scenes (B, Nl, 2) and (B, Nr, 2), inits
        ``(centre (B, 2), scale (B,))`` placing the model in each view, masks (B, K), (B, Nl), (B, Nr).
    Returns:
        :class:`~graspnet_affordance.matching.tps_rpm.MatchProblem` of 2B problems; the shorter scene is
        padded with masked points to N = max(Nl, Nr), and a per-problem deformation model is repeated.
    """
    left = match_problem(model, scene_left, model_mask, scene_left_mask, init_left)
    right = match_problem(model, scene_right, model_mask, scene_right_mask, init_right)
    N = max(scene_left.shape[1], scene_right.shape[1])
    scene = torch.cat([_pad_points(scene_left, N), _pad_points(scene_right, N)], 0)
    smask = torch.cat([_pad_points(left.scene_mask, N), _pad_points(right.scene_mask, N)], 0)
    if deformation is not None:
        mean, basis = deformation
        deformation = (torch.cat([mean, mean], 0) if mean.dim() == 2 else mean,
                       torch.cat([basis, basis], 0) if basis.dim() == 3 else basis)
    return MatchProblem(torch.cat([left.control, right.control], 0), scene,
                        torch.cat([left.model_mask, left.model_mask], 0), smask, deformation=deformation)


def split_views(res: TPSRPMResult, B: int, N_left: int, N_right: int) -> tuple[TPSRPMResult, TPSRPMResult]:
    """The left and right :class:`TPSRPMResult` of a 2B-problem stereo batch, each scene's padding dropped."""

    def half(x, sl, n=None):
        x = x[sl]
        return x[..., :n] if n is not None else x

    out = []
    for sl, n in ((slice(0, B), N_left), (slice(B, 2 * B), N_right)):
        fields = {k: half(v, sl) for k, v in res._asdict().items() if k not in ("assignment", "terms", "state")}
        fields["assignment"] = res.assignment[sl][..., :n]
        fields["terms"] = {k: v[sl] for k, v in res.terms.items()}
        st = res.state.select(sl)
        fields["state"] = st._replace(g=st.g[..., :n])
        out.append(TPSRPMResult(**fields))
    return out[0], out[1]


def stereo_tps_rpm(
    model: Tensor,
    scene_left: Tensor,
    scene_right: Tensor,
    init_left: tuple[Tensor, Tensor] | None = None,
    init_right: tuple[Tensor, Tensor] | None = None,
    model_mask: Tensor | None = None,
    scene_left_mask: Tensor | None = None,
    scene_right_mask: Tensor | None = None,
    *,
    fundamental: Tensor | None = None,
    epipolar_weight: float = EPIPOLAR_WEIGHT,
    deformation: tuple[Tensor, Tensor] | None = None,
    **config: float,
) -> StereoResult:
    """Algorithm 8: TPS-RPM on B stereo candidate pairs, both images annealed together.

    Args:
        model: (B, K, 2) the shape model (placed per image by ``init_left``/``init_right``,
            each ``(centre (B, 2), scale (B,))``).
        scene_left: (B, Nl, 2), scene_right: (B, Nr, 2) image points; masks (B, K), (B, Nl), (B, Nr).
        fundamental: (3, 3) or (B, 3, 3), default rectified; epipolar_weight: weight of the term (Wepi,
            default :data:`EPIPOLAR_WEIGHT`).
        deformation: as in :func:`~graspnet_affordance.matching.tps_rpm`.
        **config: :class:`~graspnet_affordance.matching.TPSRPMConfig` fields (``stereo_coupling``
            is the pull strength at the first temperature; it decays as Γ / Γ_init).
    Returns:
        :class:`StereoResult`; ``score = left.score + right.score - epipolar_weight * epipolar``.
    """
    cfg = TPSRPMConfig(**config)
    B = model.shape[0]
    problem = stereo_problem(model, scene_left, scene_right, init_left, init_right, model_mask, scene_left_mask,
                             scene_right_mask, deformation)
    res = anneal_problem(problem, cfg, stereo=True)
    left, right = split_views(res, B, scene_left.shape[1], scene_right.shape[1])
    epi = epipolar_error(left.warped, right.warped, fundamental, problem.model_mask[:B])
    return StereoResult(left, right, epi, left.score + right.score - epipolar_weight * epi)


class StereoTPSRPM(nn.Module):
    """Module form of :func:`stereo_tps_rpm`; plain-number constructor (config fields + epipolar_weight)."""

    def __init__(self, epipolar_weight: float = EPIPOLAR_WEIGHT, **config: float) -> None:
        super().__init__()
        self.epipolar_weight = float(epipolar_weight)
        self.config = TPSRPMConfig(**config)

    def forward(self, model, scene_left, scene_right, init_left=None, init_right=None, model_mask=None,
                scene_left_mask=None, scene_right_mask=None, **extra) -> StereoResult:
        return stereo_tps_rpm(model, scene_left, scene_right, init_left, init_right, model_mask, scene_left_mask,
                              scene_right_mask, epipolar_weight=self.epipolar_weight, **extra,
                              **asdict(self.config))
