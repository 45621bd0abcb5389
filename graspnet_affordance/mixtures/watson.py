"""Dimroth-Watson distribution on unit quaternions (unidirectional grasps).

``f(q) = exp(κ (uᵀq)²) / ₁F₁(½; 2; κ)`` with respect to the normalised uniform
measure on S³ (uniform density 1), antipodally symmetric (``f(q) = f(−q)``),
so that ``q`` and ``−q``, the same hand orientation, are treated alike. This is
the orientation factor of a proto-grasp with one mean hand orientation
(seed §5.1, Fig. 6.1 handle grasp).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor
from torch.distributions import Distribution, constraints

from .constraints import unit_quaternion
from .orientation import (
    KAPPA_MAX,
    canonical_sign,
    sample_axial,
    solve_concentration,
    top_axes,
    watson_log_normalizer,
)

__all__ = ["DimrothWatson", "fit_watson"]


def _promoted(value: Tensor, dtype: torch.dtype) -> Tensor:
    """``value`` in ``torch.promote_types(value.dtype, dtype)`` (a float32 value on a float64 law is promoted)."""
    return value.to(torch.promote_types(value.dtype, dtype))


class DimrothWatson(Distribution):
    """Dimroth-Watson law ``f(q) ∝ exp(κ (uᵀq)²)`` on S³, κ ≥ 0.

    A ``torch.distributions.Distribution`` with ``event_shape (4,)``: ``support`` is
    ``constraints.unit_quaternion`` (unit norm within 64 float32 eps, see ``mixtures.constraints``);
    with ``validate_args`` the parameters are checked at construction and values in ``log_prob``
    (ValueError outside the support). A value of lower precision is promoted to the law's dtype.
    ``mean`` and ``mode`` are the axis (``canonical_sign``), NaN for κ = 0 (uniform: none);
    the Euclidean ``E[q]`` is 0 by antipodal symmetry. Batched laws work as components of
    ``MixtureSameFamily`` for ``log_prob`` and ``sample``; that class's ``mean`` averages the
    component axes as vectors, which is not an axial mean (``PoseMixture.mean`` gives one).

    Args:
        axis: (..., 4) unit quaternion ``u`` (the mean hand orientation, up to sign).
        concentration: (...) κ ≥ 0; κ = 0 is the uniform law.
        validate_args: as ``torch.distributions.Distribution`` (None: torch's default).
    """

    arg_constraints = {"axis": unit_quaternion, "concentration": constraints.nonnegative}
    support = unit_quaternion
    has_rsample = False

    def __init__(self, axis: Tensor, concentration: Tensor | float, validate_args: bool | None = None):
        if axis.shape[-1:] != (4,):
            raise ValueError(f"axis: expected shape (..., 4), got {tuple(axis.shape)}")
        concentration = torch.as_tensor(concentration, dtype=axis.dtype, device=axis.device)
        batch = torch.broadcast_shapes(axis.shape[:-1], concentration.shape)
        self.axis = axis.expand(batch + (4,))
        self.concentration = concentration.expand(batch)
        super().__init__(batch_shape=batch, event_shape=torch.Size([4]), validate_args=validate_args)

    def expand(self, batch_shape, _instance=None):
        """The law broadcast to ``batch_shape`` (views; keeps the validation setting, does not recheck)."""
        batch_shape = torch.Size(batch_shape)
        new = DimrothWatson(self.axis.expand(batch_shape + (4,)), self.concentration.expand(batch_shape), False)
        new._validate_args = self._validate_args
        return new

    def log_normalizer(self) -> Tensor:
        """(...) ``log ₁F₁(½; 2; κ)``."""
        return watson_log_normalizer(self.concentration)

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
        value = _promoted(value, self.axis.dtype)
        t = ((value * self.axis).sum(-1)) ** 2
        return self.concentration * t - self.log_normalizer()

    @property
    def mean_resultant(self) -> Tensor:
        """(...) ``E[(uᵀq)²]``."""
        from .orientation import watson_mean_resultant

        return watson_mean_resultant(self.concentration.to(torch.float64))[0].to(self.concentration.dtype)

    @property
    def mean(self) -> Tensor:
        """(..., 4) the axial mean (the principal eigenvector of ``E[q qᵀ]``): the axis with
        ``canonical_sign``; NaN where κ = 0 (the uniform law has no mean axis)."""
        return self._axis_where_concentrated()

    @property
    def mode(self) -> Tensor:
        """(..., 4) the axis with ``canonical_sign`` (±u are both modes: one hand orientation); NaN where
        κ = 0 (the uniform law: every orientation is a mode)."""
        return self._axis_where_concentrated()

    def _axis_where_concentrated(self) -> Tensor:
        u = canonical_sign(self.axis)
        return torch.where((self.concentration > 0)[..., None], u, torch.full_like(u, math.nan))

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
