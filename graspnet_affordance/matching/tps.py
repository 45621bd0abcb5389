"""Thin-plate splines in 2-D, batched over problems with padding masks.

A TPS maps a point ``x`` (row vector) to

    f(x) = [1, x] d + sum_a w_a phi(|x - c_a|),      phi(r) = r^2 log r,

with control points ``c_a`` (the model points), an affine part ``d`` (3, 2)
whose first row is the translation, and a non-rigid warp ``w`` (K, 2) with
``[1, c]^T w = 0``. The fit minimises (Chui and Rangarajan, 2003)

    |Y - X d - Phi w|^2 + lambda1 tr(w^T Phi w) + lambda2 |A - I|^2,

``X = [1, c]`` (K, 3), ``A = d[1:]`` the linear part. ``w`` has the QR closed
form ``w = Q2 (Q2^T Phi Q2 + lambda1 I)^-1 Q2^T Y`` (``Q2`` spans the null space
of ``X^T``), which is exactly scipy's ``RBFInterpolator`` with ``smoothing =
lambda1``. ``lambda2`` then ridges the affine part toward the identity, as in
Chui's code; we leave the translation unpenalised so the fit does not depend
on where the coordinate origin is.

TPS-RPM solves this system hundreds of times for the same control points and a
changing ``lambda1``, so :func:`tps_system` diagonalises ``Q2^T Phi Q2`` once and
:func:`tps_solve` is then a few matrix products. The eigendecomposition is
taken without autograd (its backward is undefined for repeated eigenvalues,
e.g. grid-like models); exact first derivatives are restored by the identity
``d(M^-1) b = -M^-1 (dM) M^-1 b`` applied to a differentiable ``M``.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

__all__ = ["thin_matmul", "ThinPlateSystem", "tps_kernel", "tps_system", "scaled_system", "tps_solve", "tps_fit",
           "tps_warp", "bending_energy"]


def thin_matmul(a: Tensor, b: Tensor) -> Tensor:
    """``a @ b`` for (..., m, n) ``a`` and a (..., n, c) ``b`` of few columns, computed as ``(bᵀ aᵀ)ᵀ``.

    The same products, summed in another order. On CPU a batched matrix times a few columns (MKL's
    batched GEMM with a thin right operand) is 2-4x slower than a few contiguous rows times the transposed
    matrix, in float32 and float64 alike (BENCHMARKS.md, bank matching); the result is a transposed view.
    """
    return (b.transpose(-1, -2).contiguous() @ a.transpose(-1, -2)).transpose(-1, -2)


def _check_points(x: Tensor, name: str) -> None:
    if x.dim() != 3 or x.shape[-1] != 2:
        raise ValueError(f"{name}: expected (B, K, 2), got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise ValueError(f"{name}: expected a floating dtype, got {x.dtype}")


def _check_mask(mask: Tensor | None, x: Tensor, name: str) -> Tensor:
    if mask is None:
        return torch.ones(x.shape[:2], dtype=torch.bool, device=x.device)
    if mask.shape != x.shape[:2]:
        raise ValueError(f"{name}: expected {tuple(x.shape[:2])}, got {tuple(mask.shape)}")
    return mask.to(torch.bool)


def tps_kernel(a: Tensor, b: Tensor) -> Tensor:
    """TPS radial basis ``phi(r) = r^2 log r = 0.5 r^2 log r^2`` between two point sets.

    Args:
        a: (B, P, 2) points.
        b: (B, K, 2) control points.
    Returns:
        (B, P, K) kernel values, 0 where the points coincide (the limit).
    """
    r2 = (a.unsqueeze(-2) - b.unsqueeze(-3)).square().sum(-1)
    # log of a safe argument keeps the gradient finite at r = 0, where phi -> 0.
    positive = r2 > torch.finfo(r2.dtype).tiny
    return torch.where(positive, 0.5 * r2 * torch.log(torch.where(positive, r2, torch.ones_like(r2))), 0.0)


def _homogeneous(x: Tensor, mask: Tensor) -> Tensor:
    ones = torch.ones_like(x[..., :1])
    return torch.cat([ones, x], dim=-1) * mask.unsqueeze(-1).to(x.dtype)


class ThinPlateSystem(NamedTuple):
    """Everything about a TPS that depends on its control points only.

    Shapes (B problems, K control points, padded entries decoupled):
        control: (B, K, 2); mask: (B, K) bool; hom: (B, K, 3) ``[1, c]`` (0 on padding);
        kernel: (B, K, K) ``Phi`` (padding rows/cols 0, diagonal 1);
        basis: (B, K, K-3) ``Q2``; reduced: (B, K-3, K-3) ``Q2^T Phi Q2``;
        gram: (B, K-3, K-3) ``Q2^T Q2`` (identity in value, kept for gradients);
        eigval: (B, K-3), eigvec: (B, K-3, K-3) of ``reduced`` (no autograd);
        modes: (B, K, K-3) ``Q2 V`` and kernel_modes: (B, K, K-3) ``Phi Q2 V``, so that a
        solve is three thin products.
    """

    control: Tensor
    mask: Tensor
    hom: Tensor
    kernel: Tensor
    basis: Tensor
    reduced: Tensor
    gram: Tensor
    eigval: Tensor
    eigvec: Tensor
    modes: Tensor
    kernel_modes: Tensor


def tps_system(control: Tensor, mask: Tensor | None = None) -> ThinPlateSystem:
    """Precompute the TPS system of a batch of control-point sets.

    Args:
        control: (B, K, 2) control points (the model points).
        mask: (B, K) bool, True for real points; padded points are ignored.
    Returns:
        A :class:`ThinPlateSystem`.
    Raises:
        ValueError: on bad shapes, fewer than 3 real points, or collinear points
            (the affine part is then undetermined).
    """
    _check_points(control, "control")
    mask = _check_mask(mask, control, "mask")
    n = mask.sum(-1)
    if control.shape[1] < 4 or bool((n < 3).any()):
        raise ValueError(f"control: every problem needs at least 3 points (and K >= 4), got counts {n.tolist()}")
    m = mask.unsqueeze(-1).to(control.dtype)
    control = control * m  # padded coordinates may hold anything; make them inert
    centred = (control - (control.sum(1, keepdim=True) / n[:, None, None])) * m
    cov = centred.transpose(1, 2) @ centred
    ev = torch.linalg.eigvalsh(cov.detach())
    info = torch.finfo(control.dtype)
    if bool((ev[:, 0] <= 1e3 * info.eps * ev[:, 1].clamp_min(info.tiny)).any()):
        raise ValueError("control: collinear (or coincident) control points; the affine part is undetermined")

    hom = _homogeneous(control, mask)
    pad = (~mask).to(control.dtype)
    eye = torch.eye(control.shape[1], dtype=control.dtype, device=control.device)
    kernel = tps_kernel(control, control) * (m * m.transpose(1, 2)) + eye * pad.unsqueeze(-1)
    # Q2 from a complete QR is not differentiable, but P Q2 (P the projector onto
    # null(X^T), differentiable) has the same value and follows X to first order.
    q_full, _ = torch.linalg.qr(hom.detach(), mode="complete")
    q2 = q_full[..., 3:]
    xtx = hom.transpose(1, 2) @ hom
    basis = q2 - hom @ torch.linalg.solve(xtx, hom.transpose(1, 2) @ q2)
    reduced = basis.transpose(1, 2) @ kernel @ basis
    gram = basis.transpose(1, 2) @ basis
    with torch.no_grad():
        sym = 0.5 * (reduced + reduced.transpose(1, 2))
        eigval, eigvec = torch.linalg.eigh(sym)
    modes = basis @ eigvec
    return ThinPlateSystem(control, mask, hom, kernel, basis, reduced, gram, eigval, eigvec, modes, kernel @ modes)


def scaled_system(system: ThinPlateSystem, index: Tensor, scale: Tensor) -> ThinPlateSystem:
    """The systems of ``scale[b] * system.control[index[b]]`` without a new eigendecomposition.

    Under ``c -> s c`` the kernel becomes ``s^2 Phi + s^2 log(s) D`` (D the squared distances). The
    constrained subspace is unchanged (``span [1, s c] = span [1, c]``, so Q2 is the same), and on it
    ``Q2^T D Q2 = 0`` and ``D Q2 = 1 (|c|^2)^T Q2``: the reduced kernel and its eigenvalues scale by
    ``s^2``, the eigenvectors stay, and ``Phi Q2 V`` gains a rank-one term. Equal to :func:`tps_system`
    of the scaled points up to round-off, for any solve (padded modes keep their decoupling; their
    eigenvalues scale too, which no solve sees). Many placements of one model then share one
    eigendecomposition (detection: every seed of a model). No autograd through the result.

    Args:
        system: M systems (:func:`tps_system`), control (M, K, 2).
        index: (B,) long, the system each output copies; scale: (B,) > 0.
    Returns:
        :class:`ThinPlateSystem` of B problems.
    """
    scale = torch.as_tensor(scale, dtype=system.control.dtype, device=system.control.device).reshape(-1)
    if index.shape != scale.shape:
        raise ValueError(f"index {tuple(index.shape)} and scale {tuple(scale.shape)} must both be (B,)")
    if bool((scale <= 0).any()):
        raise ValueError("scale must be > 0")
    with torch.no_grad():
        c, mask = system.control[index], system.mask[index]
        m = mask.unsqueeze(-1).to(c.dtype)
        s2 = scale.square()[:, None, None]
        s2log = (s2 * torch.log(scale)[:, None, None])
        c0, m0 = system.control, system.mask.unsqueeze(-1).to(c.dtype)  # per system, then copied: B >> M
        dist = ((c0.unsqueeze(-2) - c0.unsqueeze(-3)).square().sum(-1) * (m0 * m0.transpose(1, 2)))[index]
        pad = 1.0 - m.squeeze(-1)  # (B, K) padded diagonal entries stay 1
        kernel = s2 * (system.kernel[index] - torch.diag_embed(pad)) + s2log * dist + torch.diag_embed(pad)
        modes = system.modes[index]
        norms = (c.square().sum(-1) * mask.to(c.dtype)).unsqueeze(1)  # (B, 1, K) |c|^2
        kernel_modes = s2 * system.kernel_modes[index] + s2log * m * (norms @ modes)
        control = c * scale[:, None, None]
        hom = torch.cat([torch.ones_like(control[..., :1]), control], -1) * m
        return ThinPlateSystem(control, mask, hom, kernel, system.basis[index], s2 * system.reduced[index],
                               system.gram[index], scale.square()[:, None] * system.eigval[index],
                               system.eigvec[index], modes, kernel_modes)


def _as_batch(value: float | Tensor, like: Tensor) -> Tensor:
    v = torch.as_tensor(value, dtype=like.dtype, device=like.device)
    return v.expand(like.shape[0]) if v.dim() == 0 else v


def tps_solve(
    system: ThinPlateSystem,
    target: Tensor,
    lambda1: float | Tensor = 0.0,
    lambda2: float | Tensor = 0.0,
    with_kernel_warp: bool = False,
) -> tuple[Tensor, ...]:
    """Regularised TPS from the control points of ``system`` to ``target``.

    Args:
        system: from :func:`tps_system`, B problems of K control points.
        target: (B, K, 2) where each control point should go (padding ignored).
        lambda1: float or (B,) weight of the bending energy (scipy's ``smoothing``).
        lambda2: float or (B,) weight pulling the linear part of ``d`` to identity.
        with_kernel_warp: also return ``Phi w`` (B, K, 2), the warp's displacement of the control
            points (computed anyway, from ``Phi Q2 V``; rows of padded points are not meaningful).
    Returns:
        affine: (B, 3, 2) ``d`` (row 0 translation, rows 1-2 the linear part).
        warp: (B, K, 2) ``w``, zero on padding.
    """
    if target.shape != system.control.shape:
        raise ValueError(f"target: expected {tuple(system.control.shape)}, got {tuple(target.shape)}")
    lam1 = _as_batch(lambda1, target)
    lam2 = _as_batch(lambda2, target)
    target = target * system.mask.unsqueeze(-1).to(target.dtype)
    inv_diag = (1.0 / (system.eigval + lam1.detach()[:, None])).unsqueeze(-1)
    # In the eigenbasis of Q2^T Phi Q2: coefficients z = (diag + lambda1)^-1 (Q2 V)^T Y.
    z = inv_diag * thin_matmul(system.modes.transpose(1, 2), target)  # (B, K-3, 2) = (Q2 V)^T Y
    if torch.is_grad_enabled() and (system.reduced.requires_grad or lam1.requires_grad):
        # First-order correction: zero in value, exact derivative of the inverse.
        vec = system.eigvec
        matrix = system.reduced + lam1[:, None, None] * system.gram
        z = z - inv_diag * (vec.transpose(1, 2) @ ((matrix - matrix.detach()) @ (vec @ z)))
    warp = thin_matmul(system.modes, z)
    kernel_warp = thin_matmul(system.kernel_modes, z)
    residual = target - kernel_warp
    xtx = system.hom.transpose(1, 2) @ system.hom
    select = torch.diag(torch.tensor([0.0, 1.0, 1.0], dtype=target.dtype, device=target.device))
    identity = torch.eye(3, dtype=target.dtype, device=target.device)[:, 1:]  # (3, 2): zero translation, I
    lhs = xtx + lam2[:, None, None] * select
    affine = torch.linalg.solve(lhs, system.hom.transpose(1, 2) @ residual + lam2[:, None, None] * identity)
    warp = warp * system.mask.unsqueeze(-1).to(warp.dtype)
    return (affine, warp, kernel_warp) if with_kernel_warp else (affine, warp)


def tps_fit(
    control: Tensor,
    target: Tensor,
    lambda1: float | Tensor = 0.0,
    lambda2: float | Tensor = 0.0,
    mask: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """Fit a TPS taking ``control`` onto ``target`` (see :func:`tps_solve`).

    Args:
        control: (B, K, 2) control points; target: (B, K, 2); mask: (B, K) bool.
        lambda1, lambda2: floats or (B,) tensors, >= 0.
    Returns:
        affine (B, 3, 2), warp (B, K, 2).
    Raises:
        ValueError: duplicate control points with ``lambda1 == 0`` (no interpolant exists).
    """
    _check_points(target, "target")
    system = tps_system(control, mask)
    lam1 = _as_batch(lambda1, control)
    if bool((lam1 < 0).any()) or bool((_as_batch(lambda2, control) < 0).any()):
        raise ValueError("lambda1 and lambda2 must be >= 0")
    smallest = (system.eigval + lam1.detach()[:, None]).min(-1).values
    if bool((smallest <= 1e3 * torch.finfo(control.dtype).eps * system.eigval.abs().amax(-1)).any()):
        raise ValueError("control: duplicate control points make the kernel singular; use lambda1 > 0")
    return tps_solve(system, target, lam1, lambda2)


def tps_warp(points: Tensor, control: Tensor, affine: Tensor, warp: Tensor) -> Tensor:
    """Apply a TPS to arbitrary points.

    Args:
        points: (B, P, 2) points to map; control: (B, K, 2) control points;
        affine: (B, 3, 2); warp: (B, K, 2) (zero rows for padded control points).
    Returns:
        (B, P, 2) mapped points.
    """
    _check_points(points, "points")
    _check_points(control, "control")
    if affine.shape != (points.shape[0], 3, 2) or warp.shape != control.shape:
        raise ValueError(f"affine/warp: expected (B, 3, 2)/(B, K, 2), got {tuple(affine.shape)}/{tuple(warp.shape)}")
    return affine[:, :1] + points @ affine[:, 1:] + tps_kernel(points, control) @ warp


def bending_energy(control: Tensor, warp: Tensor, mask: Tensor | None = None) -> Tensor:
    """Bending energy ``trace(w^T Phi w)`` of a TPS (zero exactly for affine maps).

    Args:
        control: (B, K, 2) control points; warp: (B, K, 2); mask: (B, K) bool.
    Returns:
        (B,) energies (>= 0 for warps with ``[1, c]^T w = 0``).
    """
    _check_points(control, "control")
    mask = _check_mask(mask, control, "mask")
    w = warp * mask.unsqueeze(-1).to(warp.dtype)
    return (w * (tps_kernel(control, control) @ w)).sum((-2, -1))
