"""Girdle distribution on unit quaternions (rotationally symmetric grasps).

``f(q) = exp(κ ((u₁ᵀq)² + (u₂ᵀq)²)) / ((e^κ − 1) / κ)`` with respect to the
normalised uniform measure on S³. The great circle spanned by the orthonormal
``u₁, u₂`` is the set of hand orientations ``cos(θ/2) u₁ + sin(θ/2) u₂``
obtained by turning about the grasp's symmetry axis (seed §5.1: top grasps on
a mug, Fig. 6.1); the density is uniform along it.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor
from torch.distributions import Distribution, constraints

from .constraints import orthonormal_columns, unit_quaternion
from .orientation import KAPPA_MAX, girdle_log_normalizer, sample_axial, solve_concentration, top_axes

__all__ = ["Girdle", "fit_girdle"]


class Girdle(Distribution):
    """Girdle law ``f(q) ∝ exp(κ |Uᵀq|²)`` on S³ with ``U = [u₁ u₂]`` orthonormal, κ ≥ 0.

    A ``torch.distributions.Distribution`` with ``event_shape (4,)``: ``support`` is
    ``constraints.unit_quaternion`` (unit norm within 64 float32 eps, see ``mixtures.constraints``),
    the axes are constrained to orthonormal columns; with ``validate_args`` both are checked
    (ValueError). A value of lower precision is promoted to the law's dtype.

    ``mode`` and ``mean`` are not unique: the density is largest on the whole great circle
    ``span(u₁, u₂) ∩ S³`` (the turns about the symmetry axis), and the top eigenvalue of
    ``E[q qᵀ]`` is double, so both are NaN (torch's convention for a mode that is not unique,
    as ``Uniform.mode``); ``axes`` spans the set of modes.

    Args:
        axes: (..., 4, 2) orthonormal columns ``u₁, u₂``.
        concentration: (...) κ ≥ 0.
        validate_args: as ``torch.distributions.Distribution`` (None: torch's default).
    """

    arg_constraints = {"axes": orthonormal_columns, "concentration": constraints.nonnegative}
    support = unit_quaternion
    has_rsample = False

    def __init__(self, axes: Tensor, concentration: Tensor | float, validate_args: bool | None = None):
        if axes.shape[-2:] != (4, 2):
            raise ValueError(f"axes: expected shape (..., 4, 2), got {tuple(axes.shape)}")
        concentration = torch.as_tensor(concentration, dtype=axes.dtype, device=axes.device)
        batch = torch.broadcast_shapes(axes.shape[:-2], concentration.shape)
        self.axes = axes.expand(batch + (4, 2))
        self.concentration = concentration.expand(batch)
        super().__init__(batch_shape=batch, event_shape=torch.Size([4]), validate_args=validate_args)

    def expand(self, batch_shape, _instance=None):
        """The law broadcast to ``batch_shape`` (views; keeps the validation setting, does not recheck)."""
        batch_shape = torch.Size(batch_shape)
        new = Girdle(self.axes.expand(batch_shape + (4, 2)), self.concentration.expand(batch_shape), False)
        new._validate_args = self._validate_args
        return new

    def log_normalizer(self) -> Tensor:
        """(...) ``log((e^κ − 1)/κ)``."""
        return girdle_log_normalizer(self.concentration)

    def log_prob(self, value: Tensor) -> Tensor:
        """Log density w.r.t. the normalised uniform measure on S³.

        Args:
            value: (*sample, ..., 4) unit quaternions (batch dims broadcast).
        Returns:
            (*sample, ...) log densities, in the promoted dtype of value and law.
        """
        if value.shape[-1:] != (4,):
            raise ValueError(f"value: expected shape (..., 4), got {tuple(value.shape)}")
        if self._validate_args:
            self._validate_sample(value)
        dtype = torch.promote_types(value.dtype, self.axes.dtype)
        s = ((value.to(dtype)[..., None, :] @ self.axes.to(dtype))[..., 0, :] ** 2).sum(-1)
        return self.concentration * s - self.log_normalizer()

    @property
    def mean(self) -> Tensor:
        """(..., 4) NaN: the axial mean is not unique (any unit vector of ``span(u₁, u₂)``; see the class)."""
        return torch.full(self.batch_shape + (4,), math.nan, dtype=self.axes.dtype, device=self.axes.device)

    @property
    def mode(self) -> Tensor:
        """(..., 4) NaN: the modes are the great circle ``span(u₁, u₂) ∩ S³``, not one point (see the class)."""
        return torch.full(self.batch_shape + (4,), math.nan, dtype=self.axes.dtype, device=self.axes.device)

    def sample(self, sample_shape=(), generator: torch.Generator | None = None) -> Tensor:
        """Exact samples (ACG rejection, see ``orientation.sample_axial``).

        Returns:
            (*sample_shape, ..., 4) unit quaternions.
        """
        shape = torch.Size(sample_shape) + self.batch_shape
        girdle = torch.ones(shape, dtype=torch.bool, device=self.axes.device)
        with torch.no_grad():
            return sample_axial(self.axes.expand(shape + (4, 2)), self.concentration.expand(shape), girdle, generator)


def fit_girdle(q: Tensor, weights: Tensor | None = None, start: Tensor | None = None) -> Girdle:
    """Weighted maximum-likelihood girdle fit (the M-step in closed form).

    ``u₁, u₂`` span the top-2 eigenspace of the weighted scatter ``T`` and κ
    solves ``1/(1 − e^{−κ}) − 1/κ = λ₁ + λ₂`` on [0, KAPPA_MAX].

    Args:
        q: (..., N, 4) unit quaternions.
        weights: (..., N) non-negative weights (default 1).
        start: (..., 4, 2) optional warm start for the axes.
    Returns:
        Girdle with batch shape (...).
    """
    if q.shape[-1:] != (4,) or q.dim() < 2:
        raise ValueError(f"q: expected shape (..., N, 4), got {tuple(q.shape)}")
    w = torch.ones(q.shape[:-1], dtype=q.dtype, device=q.device) if weights is None else weights
    T = torch.einsum("...n,...ni,...nj->...ij", w, q, q) / w.sum(-1)[..., None, None].clamp_min(1e-30)
    if start is None:
        start = torch.linalg.eigh(T)[1][..., [3, 2]]
    U = top_axes(T, start)
    r = torch.einsum("...ik,...ij,...jk->...", U, T, U)
    kappa = solve_concentration(r, torch.ones_like(r, dtype=torch.bool)).clamp(0.0, KAPPA_MAX)
    return Girdle(U, kappa)
