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

Each term is a function of its own (:func:`matched_points`, :func:`radius_sq`,
:func:`distance_term`, :func:`affine_deviation`, :func:`bending_term`);
:func:`matching_score` weighs them.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from .tps import bending_energy

__all__ = ["ScoreWeights", "matching_score", "matched_points", "radius_sq", "distance_term", "affine_deviation",
           "bending_term"]


class ScoreWeights(NamedTuple):
    matched: float = 1.0
    distance: float = 1.0
    affine: float = 1.0
    bending: float = 1.0


def matched_points(assignment: Tensor, model_mask: Tensor | None = None, scene_mask: Tensor | None = None) -> Tensor:
    """Chui and Rangarajan's test for a model point that found a partner: ``max_i m_ai > 1/N``.

    Args:
        assignment: (B, K, N) soft-assign without outlier row/column.
        model_mask: (B, K) bool; scene_mask: (B, N) bool (N counts only real points).
    Returns:
        (B, K) bool, False on padding and wherever the scene holds no real point.
    """
    B, K, N = assignment.shape
    dtype = assignment.dtype
    mm = _mask(model_mask, (B, K), assignment.device)
    sm = _mask(scene_mask, (B, N), assignment.device)
    n_scene = sm.sum(-1).to(dtype)  # (B,)
    best = assignment.amax(-1) if N > 0 else torch.zeros(B, K, dtype=dtype, device=assignment.device)
    return mm & (n_scene[:, None] > 0) & (best > 1.0 / n_scene.clamp_min(1)[:, None])


def radius_sq(warped: Tensor, model_mask: Tensor | None = None) -> Tensor:
    """(B,) ``r^2``, the mean squared distance of the warped model points (B, K, 2) from their centroid
    (at least the dtype's smallest normal number, so the terms divided by it stay finite)."""
    B, K, _ = warped.shape
    dtype = warped.dtype
    mm = _mask(model_mask, (B, K), warped.device)
    n_model = mm.sum(-1).to(dtype).clamp_min(1)
    m = mm.unsqueeze(-1).to(dtype)
    centroid = (warped * m).sum(1, keepdim=True) / n_model[:, None, None]
    r2 = ((warped - centroid).square() * m).sum((-2, -1)) / n_model
    return r2.clamp_min(torch.finfo(dtype).tiny)


def distance_term(warped: Tensor, target: Tensor, matched: Tensor, r2: Tensor) -> Tensor:
    """(B,) ``sum_{a matched} |f(v_a) - u_a|^2 / r^2`` for warped, target (B, K, 2), matched (B, K) bool and
    r2 (B,) from :func:`radius_sq`."""
    return ((warped - target).square().sum(-1) * matched.to(warped.dtype)).sum(-1) / r2


def affine_deviation(affine: Tensor) -> Tensor:
    """(B,) ``sum_ij (I - A / sqrt(|det A|))^2`` on the 2x2 linear part A of affine (B, 3, 2): zero for a
    rotation at any scale (the normalisation removes the scale; a singular A counts as det = tiny)."""
    lin = affine[:, 1:]
    dtype = affine.dtype
    det = torch.linalg.det(lin).abs().clamp_min(torch.finfo(dtype).tiny)
    eye = torch.eye(2, dtype=dtype, device=affine.device)
    return (eye - lin / det.sqrt()[:, None, None]).square().sum((-2, -1))


def bending_term(control: Tensor, warp: Tensor, r2: Tensor, model_mask: Tensor | None = None,
                 kernel_warp: Tensor | None = None) -> Tensor:
    """(B,) ``trace(w^T Phi w) / r^2`` for control, warp (B, K, 2) and r2 (B,) from :func:`radius_sq`.

    ``kernel_warp``: (B, K, 2) ``Phi w`` where the caller has it (the (K x K) kernel is then not formed).
    """
    B, K, _ = control.shape
    mm = _mask(model_mask, (B, K), warp.device)
    if kernel_warp is None:
        bending = bending_energy(control, warp, mm)
    else:
        bending = (warp * kernel_warp * mm.unsqueeze(-1).to(warp.dtype)).sum((-2, -1))
    return bending / r2


def _mask(mask: Tensor | None, shape: tuple[int, int], device: torch.device) -> Tensor:
    return torch.ones(shape, dtype=torch.bool, device=device) if mask is None else mask.bool()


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
    good = matched_points(assignment, model_mask, scene_mask)  # (B, K)
    matched = good.sum(-1).to(dtype)
    n_model = _mask(model_mask, (B, K), warped.device).sum(-1).to(dtype).clamp_min(1)
    r2 = radius_sq(warped, model_mask)
    distance = distance_term(warped, target, good, r2)
    affine_dev = affine_deviation(affine)
    bending = bending_term(control, warp, r2, model_mask, kernel_warp)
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
        "radius": r2.sqrt(),
    }
    return score, terms
