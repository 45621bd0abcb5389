"""Matching score of a TPS-RPM match (seed §2.4.2, the four terms after Eq. 2.1).

Higher is better:

    score = w_matched * matched / K - w_distance * distance - w_affine * affine - w_bending * bending

* ``matched``: number of model points a with ``max_i m_ai > 1/N`` (Chui and
  Rangarajan's test for a point that found a partner). The score uses the
  fraction ``matched / K`` so models of different sizes share one threshold.
* ``distance``: ``sum_{a in P} |f(v_a) - u_a|^2 / r^2`` over those points.
* ``affine``: ``sum_ij (I - A / sqrt(|det A|))^2`` on the 2x2 linear part A. The
  seed writes the sum over the 3x3 homogeneous matrix; its extra entries are
  the translation, which depends on the image origin, and ``1 - 1/sqrt(det)``,
  which would penalise the scale change that the normalisation is meant to ignore.
* ``bending``: ``trace(w^T Phi w) / r^2``.

``r`` is the size of the matched model: the root-mean-square distance of the
warped model points from their centroid.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from .tps import bending_energy

__all__ = ["ScoreWeights", "matching_score"]


class ScoreWeights(NamedTuple):
    matched: float = 1.0
    distance: float = 1.0
    affine: float = 1.0
    bending: float = 1.0


def matching_score(
    assignment: Tensor,
    warped: Tensor,
    target: Tensor,
    affine: Tensor,
    warp: Tensor,
    control: Tensor,
    model_mask: Tensor | None = None,
    scene_mask: Tensor | None = None,
    weights: ScoreWeights | None = None,
    kernel_warp: Tensor | None = None,
) -> tuple[Tensor, dict[str, Tensor]]:
    """The seed's four-term matching score, and each term on its own.

    Args:
        assignment: (B, K, N) soft-assign without outlier row/column.
        warped: (B, K, 2) TPS-mapped model points ``f(v_a)``.
        target: (B, K, 2) their corresponding scene points ``u_a``.
        affine: (B, 3, 2) TPS affine part; warp: (B, K, 2); control: (B, K, 2).
        model_mask: (B, K) bool; scene_mask: (B, N) bool (N counts only real points).
        weights: :class:`ScoreWeights` (default all ones).
        kernel_warp: (B, K, 2) ``Phi w`` where the caller has it (the bending energy is then
            ``trace(w^T Phi w)`` without forming the (K x K) kernel again).
    Returns:
        score (B,), and a dict of (B,) tensors ``matched`` (count), ``matched_fraction``,
        ``distance``, ``affine``, ``bending``, ``radius``.
    """
    weights = ScoreWeights() if weights is None else weights
    B, K, N = assignment.shape
    if warped.shape != (B, K, 2) or target.shape != (B, K, 2) or affine.shape != (B, 3, 2):
        raise ValueError(
            f"expected warped/target (B, K, 2) and affine (B, 3, 2) for B={B}, K={K}; got "
            f"{tuple(warped.shape)}, {tuple(target.shape)}, {tuple(affine.shape)}"
        )
    dtype = warped.dtype
    mm = torch.ones(B, K, dtype=torch.bool, device=warped.device) if model_mask is None else model_mask.bool()
    sm = torch.ones(B, N, dtype=torch.bool, device=warped.device) if scene_mask is None else scene_mask.bool()
    n_scene = sm.sum(-1).to(dtype)  # (B,)
    n_model = mm.sum(-1).to(dtype).clamp_min(1)
    best = assignment.amax(-1) if N > 0 else torch.zeros(B, K, dtype=dtype, device=warped.device)
    good = mm & (n_scene[:, None] > 0) & (best > 1.0 / n_scene.clamp_min(1)[:, None])  # (B, K)
    matched = good.sum(-1).to(dtype)

    m = mm.unsqueeze(-1).to(dtype)
    centroid = (warped * m).sum(1, keepdim=True) / n_model[:, None, None]
    radius_sq = ((warped - centroid).square() * m).sum((-2, -1)) / n_model
    radius_sq = radius_sq.clamp_min(torch.finfo(dtype).tiny)

    distance = ((warped - target).square().sum(-1) * good.to(dtype)).sum(-1) / radius_sq
    lin = affine[:, 1:]
    det = torch.linalg.det(lin).abs().clamp_min(torch.finfo(dtype).tiny)
    eye = torch.eye(2, dtype=dtype, device=warped.device)
    affine_dev = (eye - lin / det.sqrt()[:, None, None]).square().sum((-2, -1))
    if kernel_warp is None:
        bending = bending_energy(control, warp, mm)
    else:
        bending = (warp * kernel_warp * m).sum((-2, -1))
    bending = bending / radius_sq

    score = (
        weights.matched * matched / n_model
        - weights.distance * distance
        - weights.affine * affine_dev
        - weights.bending * bending
    )
    terms = {
        "matched": matched,
        "matched_fraction": matched / n_model,
        "distance": distance,
        "affine": affine_dev,
        "bending": bending,
        "radius": radius_sq.sqrt(),
    }
    return score, terms
