"""Which orientation family a set of hand orientations follows: uniform, Dimroth-Watson or girdle (seed §5.1).

A grasp type whose hand orientations cluster about one orientation is unidirectional (Dimroth-Watson);
one whose hands turn about a symmetry axis of the object (a glass grasped at its side from any angle)
spreads them over a great circle of S³ (girdle). Both are fitted by maximum likelihood from the
scatter matrix ``T = (1/n) sum q qᵀ`` (the axes are its leading eigenvectors, the concentration solves
the mean-resultant equation of :func:`~graspnet_affordance.mixtures.orientation.solve_concentration`),
and the family is chosen by BIC with the parameter counts the pose mixtures use (Watson 4, girdle 5,
uniform 0), as ICL chooses a mixture's components. Everything is batched over groups.

For a girdle spanned by ``u1, u2`` the turn about axis ``a`` (applied on the left, in the frame the
quaternions are in) is ``cos(φ/2) u1 + sin(φ/2) (0, a) u1``, so ``u2 u1* = (0, a)``: the symmetry axis
is read off the fitted plane (:func:`girdle_axis`), whatever orthonormal basis of it the fit returns.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from graspnet_affordance import geometry as G
from graspnet_affordance.mixtures.orientation import axial_log_normalizer, solve_concentration

__all__ = ["UNIFORM", "WATSON", "GIRDLE", "FamilyFit", "orientation_families", "girdle_axis"]

UNIFORM, WATSON, GIRDLE = 0, 1, 2
_PARAMETERS = torch.tensor([0.0, 4.0, 5.0])  # as PoseMixture.num_parameters counts them


class FamilyFit(NamedTuple):
    """Per group (G,): ``family`` (UNIFORM, WATSON or GIRDLE) chosen by BIC; ``axes`` (G, 2, 4) the scatter's two
    leading eigenvectors (the Watson mean is ``axes[:, 0]``, the girdle plane both); ``kappa`` (G, 2) the ML
    concentrations of Watson and girdle; ``log_lik`` (G, 3) total log-likelihoods (uniform, Watson, girdle,
    w.r.t. the normalised uniform measure, so uniform is 0); ``count`` (G,) samples."""

    family: Tensor
    axes: Tensor
    kappa: Tensor
    log_lik: Tensor
    count: Tensor


def orientation_families(q: Tensor, group: Tensor, n_groups: int | None = None) -> FamilyFit:
    """Fit Watson and girdle to every group's unit quaternions and choose the family by BIC.

    Args:
        q: (S, 4) unit quaternions (sign-free: q and -q are one orientation).
        group: (S,) long group of each sample, in [0, G).
        n_groups: G (default ``group.max() + 1``).
    Returns:
        :class:`FamilyFit`; a group without samples is UNIFORM with zero axes.
    """
    if q.dim() != 2 or q.shape[-1] != 4 or group.shape != q.shape[:1]:
        raise ValueError(f"expected q (S, 4) and group (S,), got {tuple(q.shape)}, {tuple(group.shape)}")
    G_ = int(n_groups if n_groups is not None else (int(group.max()) + 1 if len(group) else 0))
    dt = q.dtype
    outer = (q.unsqueeze(-1) * q.unsqueeze(-2)).reshape(-1, 16)
    T = torch.zeros(G_, 16, dtype=dt, device=q.device).index_add_(0, group, outer).view(G_, 4, 4)
    n = torch.bincount(group, minlength=G_).to(dt)
    T = T / n.clamp_min(1)[:, None, None]
    lam, vec = torch.linalg.eigh(T)  # ascending
    axes = vec[..., [3, 2]].transpose(-1, -2)  # (G, 2, 4)
    stat = torch.stack([lam[:, 3], lam[:, 3] + lam[:, 2]], -1)  # mean resultants of Watson, girdle
    girdle = torch.tensor([False, True], device=q.device).expand(G_, 2)
    kappa = solve_concentration(stat, girdle)
    ll = n[:, None] * (kappa * stat - axial_log_normalizer(kappa, girdle))
    log_lik = torch.cat([torch.zeros(G_, 1, dtype=dt, device=q.device), ll], -1)
    bic = log_lik - 0.5 * _PARAMETERS.to(dt).to(q.device) * torch.log(n.clamp_min(1))[:, None]
    family = torch.where(n > 0, bic.argmax(-1), torch.full_like(n, UNIFORM, dtype=torch.long))
    return FamilyFit(family, axes, kappa, log_lik, n.long())


def girdle_axis(axes: Tensor) -> Tensor:
    """(..., 2, 4) an orthonormal basis of a girdle's plane -> (..., 3) its unit symmetry axis (sign: that of
    ``u2 u1*``; the caller fixes it, e.g. pointing up in the images)."""
    if axes.shape[-2:] != (2, 4):
        raise ValueError(f"expected (..., 2, 4) girdle axes, got {tuple(axes.shape)}")
    v = G.quat_multiply(axes[..., 1, :], G.quat_conjugate(axes[..., 0, :]))[..., 1:]
    return v / v.norm(dim=-1, keepdim=True).clamp_min(math.sqrt(torch.finfo(v.dtype).tiny))
