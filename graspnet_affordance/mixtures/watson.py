"""Dimroth-Watson distribution on unit quaternions (unidirectional grasps).

``f(q) = exp(κ (uᵀq)²) / ₁F₁(½; 2; κ)`` with respect to the normalised uniform
measure on S³ (uniform density 1), antipodally symmetric (``f(q) = f(−q)``),
so that ``q`` and ``−q``, the same hand orientation, are treated alike. This is
the orientation factor of a proto-grasp with one mean hand orientation
(seed §5.1, Fig. 6.1 handle grasp).
"""

from __future__ import annotations

import torch
from torch import Tensor
from torch.distributions import Distribution, constraints

from .orientation import KAPPA_MAX, sample_axial, solve_concentration, top_axes, watson_log_normalizer

__all__ = ["DimrothWatson", "fit_watson"]


def _check_unit(x: Tensor, name: str, dim: int = -1) -> None:
    err = (x.norm(dim=dim) - 1.0).abs().max() if x.numel() else x.new_zeros(())
    if bool(err > 1e-4 if x.dtype != torch.float64 else err > 1e-8):
        raise ValueError(f"{name}: expected unit vectors along dim {dim}, max |norm - 1| = {float(err):.3g}")


class DimrothWatson(Distribution):
    """Dimroth-Watson law ``f(q) ∝ exp(κ (uᵀq)²)`` on S³, κ ≥ 0.

    Args:
        axis: (..., 4) unit quaternion ``u`` (the mean hand orientation, up to sign).
        concentration: (...) κ ≥ 0; κ = 0 is the uniform law.
    """

    arg_constraints = {"axis": constraints.real_vector, "concentration": constraints.nonnegative}
    support = constraints.real_vector  # the unit sphere S³ in R⁴
    has_rsample = False

    def __init__(self, axis: Tensor, concentration: Tensor | float, validate_args: bool | None = None):
        if axis.shape[-1:] != (4,):
            raise ValueError(f"axis: expected shape (..., 4), got {tuple(axis.shape)}")
        concentration = torch.as_tensor(concentration, dtype=axis.dtype, device=axis.device)
        batch = torch.broadcast_shapes(axis.shape[:-1], concentration.shape)
        self.axis = axis.expand(batch + (4,))
        self.concentration = concentration.expand(batch)
        if validate_args is not False:
            _check_unit(self.axis, "axis")
        super().__init__(batch_shape=batch, event_shape=torch.Size([4]), validate_args=validate_args)

    def expand(self, batch_shape, _instance=None):
        batch_shape = torch.Size(batch_shape)
        return DimrothWatson(self.axis.expand(batch_shape + (4,)), self.concentration.expand(batch_shape), False)

    def log_normalizer(self) -> Tensor:
        """(...) ``log ₁F₁(½; 2; κ)``."""
        return watson_log_normalizer(self.concentration)

    def log_prob(self, value: Tensor) -> Tensor:
        """Log density w.r.t. the normalised uniform measure on S³.

        Args:
            value: (*sample, ..., 4) unit quaternions.
        Returns:
            (*sample, ...) log densities.
        """
        if value.shape[-1:] != (4,):
            raise ValueError(f"value: expected shape (..., 4), got {tuple(value.shape)}")
        t = ((value * self.axis).sum(-1)) ** 2
        return self.concentration * t - self.log_normalizer()

    @property
    def mean_resultant(self) -> Tensor:
        """(...) ``E[(uᵀq)²]``."""
        from .orientation import watson_mean_resultant

        return watson_mean_resultant(self.concentration.to(torch.float64))[0].to(self.concentration.dtype)

    def sample(self, sample_shape=(), generator: torch.Generator | None = None) -> Tensor:
        """Exact samples (ACG rejection, see ``orientation.sample_axial``).

        Returns:
            (*sample_shape, ..., 4) unit quaternions.
        """
        shape = torch.Size(sample_shape) + self.batch_shape
        axes = torch.stack((self.axis, torch.zeros_like(self.axis)), dim=-1).expand(shape + (4, 2))
        girdle = torch.zeros(shape, dtype=torch.bool, device=self.axis.device)
        with torch.no_grad():
            return sample_axial(axes, self.concentration.expand(shape), girdle, generator)


def fit_watson(q: Tensor, weights: Tensor | None = None, start: Tensor | None = None) -> DimrothWatson:
    """Weighted maximum-likelihood Dimroth-Watson fit (the M-step in closed form).

    ``u`` is the top eigenvector of the weighted scatter ``T = Σ wᵢ qᵢqᵢᵀ / Σ wᵢ``
    and κ solves ``(a/c) M(a+1, c+1, κ) / M(a, c, κ) = uᵀTu`` with a = ½, c = 2,
    clipped to [0, KAPPA_MAX].

    Args:
        q: (..., N, 4) unit quaternions.
        weights: (..., N) non-negative weights (default 1).
        start: (..., 4, 2) optional warm start for the axes.
    Returns:
        DimrothWatson with batch shape (...).
    """
    if q.shape[-1:] != (4,) or q.dim() < 2:
        raise ValueError(f"q: expected shape (..., N, 4), got {tuple(q.shape)}")
    w = torch.ones(q.shape[:-1], dtype=q.dtype, device=q.device) if weights is None else weights
    T = torch.einsum("...n,...ni,...nj->...ij", w, q, q) / w.sum(-1)[..., None, None].clamp_min(1e-30)
    if start is None:
        start = torch.linalg.eigh(T)[1][..., [3, 2]]
    u = top_axes(T, start)[..., 0]
    r = torch.einsum("...i,...ij,...j->...", u, T, u)
    kappa = solve_concentration(r, torch.zeros_like(r, dtype=torch.bool)).clamp(0.0, KAPPA_MAX)
    return DimrothWatson(u, kappa)
