"""``torch.distributions`` constraints of the orientation and pose distributions.

``unit_quaternion`` is the support of :class:`DimrothWatson` and :class:`Girdle` (and the
constraint on the Watson axis), ``orthonormal_columns`` the constraint on girdle and mixture
axes, ``pose`` the support of :class:`PoseMixture` (a 7-vector ``[p, q]``: position real,
quaternion unit).

Tolerance: a unit vector is accepted when ``|‖x‖ − 1| ≤ UNIT_FACTOR · ε``, with ε the machine
epsilon of the value's dtype but never below float32's (so ``64 · 2⁻²³ ≈ 7.6e-6`` for float32
and float64). The float32 floor is deliberate: quaternions and axes often pass through float32
(data files, GPU models) before they meet a float64 distribution, and a float32 normalisation
leaves ``|‖x‖ − 1|`` of a few float32 eps (about 5e-8) that survives the cast to float64; a
float64 tolerance would refuse those. 64 eps is a margin of ten over that round-off while a
quaternion that was never normalised is off by far more. Columns are orthonormal when every
entry of ``UᵀU − I`` is within the same tolerance.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torch.distributions.constraints import Constraint

__all__ = ["UNIT_FACTOR", "unit_tolerance", "unit_quaternion", "orthonormal_columns", "pose"]

UNIT_FACTOR = 64  # times max(eps(dtype), eps(float32)): float32 round-off survives a cast to float64 (above)


def unit_tolerance(dtype: torch.dtype) -> float:
    """``UNIT_FACTOR · max(eps(dtype), eps(float32))``: the accepted ``|‖x‖ − 1|`` (see the module docstring)."""
    eps = torch.finfo(dtype).eps if dtype.is_floating_point else 0.0
    return UNIT_FACTOR * max(eps, torch.finfo(torch.float32).eps)


def _tolerance(value: Tensor) -> float:
    return unit_tolerance(value.dtype if value.is_floating_point() else torch.get_default_dtype())


class _UnitNorm(Constraint):
    """Unit vectors along the last dimension (event_dim 1); NaN is outside."""

    event_dim = 1

    def check(self, value: Tensor) -> Tensor:
        """(..., n) -> (...) bool."""
        x = value if value.is_floating_point() else value.to(torch.get_default_dtype())
        return (x.square().sum(-1).sqrt() - 1.0).abs() <= _tolerance(value)

    def __repr__(self) -> str:
        return f"UnitQuaternion(unit norm within {UNIT_FACTOR} eps, float32 eps at least)"


class _OrthonormalColumns(Constraint):
    """Matrices (..., n, m) with orthonormal columns (event_dim 2); NaN is outside."""

    event_dim = 2

    def check(self, value: Tensor) -> Tensor:
        """(..., n, m) -> (...) bool."""
        x = value if value.is_floating_point() else value.to(torch.get_default_dtype())
        gram = x.mT @ x
        err = (gram - torch.eye(x.shape[-1], dtype=x.dtype, device=x.device)).abs()
        return (err <= _tolerance(value)).flatten(-2).all(-1)

    def __repr__(self) -> str:
        return f"OrthonormalColumns(orthonormal columns, |UᵀU − I| within {UNIT_FACTOR} eps, float32 eps at least)"


class _Pose(Constraint):
    """Poses ``[p, q]`` (..., 7): a real (non-NaN) position and a unit quaternion (event_dim 1)."""

    event_dim = 1

    def check(self, value: Tensor) -> Tensor:
        """(..., 7) -> (...) bool; a value of another length is outside."""
        if value.shape[-1:] != (7,):
            return torch.zeros(value.shape[:-1], dtype=torch.bool, device=value.device)
        p = value[..., :3]
        return (p == p).all(-1) & unit_quaternion.check(value[..., 3:])

    def __repr__(self) -> str:
        return "Pose(position real, quaternion of unit norm)"


unit_quaternion = _UnitNorm()
orthonormal_columns = _OrthonormalColumns()
pose = _Pose()
