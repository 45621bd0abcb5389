"""Rotations, rigid transforms and stereo geometry in torch.

Conventions (the same as the on-disk format v1):

* Quaternions are Hamilton, scalar first: ``q = (w, x, y, z)``. ``q`` and
  ``-q`` are the same rotation; nothing here assumes a sign.
* A pose ``(p, q)`` of frame B in frame A maps B-coordinates to A-coordinates:
  ``x_A = R(q) x_B + p``.
* Cameras follow the pinhole model with 3x4 projection matrices ``P`` acting on
  homogeneous points in the left camera frame (x right, y down, z forward).

Every function accepts arbitrary leading batch dimensions, broadcasts them
where two arguments are combined, works on any device and on float32 and
float64. Pure torch: no file I/O, no framework imports.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = [
    "quat_normalize",
    "quat_canonical",
    "quat_conjugate",
    "quat_multiply",
    "quat_rotate",
    "quat_to_matrix",
    "matrix_to_quat",
    "axis_angle_to_quat",
    "quat_to_axis_angle",
    "random_quaternion",
    "quat_angle",
    "quat_abs_dot",
    "se3_compose",
    "se3_inverse",
    "se3_apply",
    "project",
    "triangulate",
]


def _check_last(x: Tensor, n: int, name: str) -> None:
    if x.shape[-1:] != (n,):
        raise ValueError(f"{name}: expected shape (..., {n}), got {tuple(x.shape)}")


def quat_normalize(q: Tensor, eps: float = 1e-12) -> Tensor:
    """Scale quaternions to unit norm.

    Args:
        q: (..., 4) quaternions (w, x, y, z), any non-zero norm.
    Returns:
        (..., 4) unit quaternions.
    """
    _check_last(q, 4, "q")
    return q / q.norm(dim=-1, keepdim=True).clamp_min(eps)


def quat_canonical(q: Tensor) -> Tensor:
    """Pick the representative with ``w >= 0`` of each rotation (q ~ -q).

    Args:
        q: (..., 4) unit quaternions.
    Returns:
        (..., 4) the same rotations with non-negative scalar part.
    """
    _check_last(q, 4, "q")
    sign = torch.where(q[..., :1] < 0, -1.0, 1.0).to(q.dtype)
    return q * sign


def quat_conjugate(q: Tensor) -> Tensor:
    """Conjugate (the inverse of a unit quaternion).

    Args:
        q: (..., 4) quaternions.
    Returns:
        (..., 4) ``(w, -x, -y, -z)``.
    """
    _check_last(q, 4, "q")
    return q * q.new_tensor([1.0, -1.0, -1.0, -1.0])


def quat_multiply(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product ``a * b`` (rotation b first, then a).

    Args:
        a: (..., 4) quaternions.
        b: (..., 4) quaternions; leading dims broadcast against ``a``.
    Returns:
        (..., 4) product.
    """
    _check_last(a, 4, "a")
    _check_last(b, 4, "b")
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ),
        dim=-1,
    )


def quat_rotate(q: Tensor, v: Tensor) -> Tensor:
    """Rotate vectors by unit quaternions: ``R(q) v``.

    Args:
        q: (..., 4) unit quaternions.
        v: (..., 3) vectors; leading dims broadcast against ``q``.
    Returns:
        (..., 3) rotated vectors.
    """
    _check_last(q, 4, "q")
    _check_last(v, 3, "v")
    shape = torch.broadcast_shapes(q.shape[:-1], v.shape[:-1])
    q = q.expand(shape + (4,))
    v = v.expand(shape + (3,))
    w = q[..., :1]
    u = q[..., 1:]
    # v' = v + 2 w (u x v) + 2 u x (u x v), the expanded form of q v q*.
    uv = torch.linalg.cross(u, v, dim=-1)
    uuv = torch.linalg.cross(u, uv, dim=-1)
    return v + 2.0 * (w * uv + uuv)


def quat_to_matrix(q: Tensor) -> Tensor:
    """Rotation matrices of unit quaternions.

    Args:
        q: (..., 4) unit quaternions.
    Returns:
        (..., 3, 3) rotation matrices.
    """
    _check_last(q, 4, "q")
    w, x, y, z = q.unbind(-1)
    rows = (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )
    return torch.stack(rows, dim=-1).reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(R: Tensor) -> Tensor:
    """Unit quaternions (w >= 0) of rotation matrices.

    Uses the eigenvector of the symmetric 4x4 matrix of Bar-Itzhack (2000),
    which is exact for rotations and the least-squares nearest quaternion for
    slightly non-orthogonal input, and has no branch per element.

    Args:
        R: (..., 3, 3) rotation matrices.
    Returns:
        (..., 4) unit quaternions with non-negative scalar part.
    """
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"R: expected shape (..., 3, 3), got {tuple(R.shape)}")
    m = R
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # K is symmetric; its top eigenvector is (x, y, z, w) of the rotation.
    K = torch.stack(
        (
            m00 - m11 - m22, m01 + m10, m02 + m20, m21 - m12,
            m01 + m10, m11 - m00 - m22, m12 + m21, m02 - m20,
            m02 + m20, m12 + m21, m22 - m00 - m11, m10 - m01,
            m21 - m12, m02 - m20, m10 - m01, m00 + m11 + m22,
        ),
        dim=-1,
    ).reshape(R.shape[:-2] + (4, 4)) / 3.0
    _, vecs = torch.linalg.eigh(K)
    v = vecs[..., :, -1]
    q = torch.cat((v[..., 3:], v[..., :3]), dim=-1)
    return quat_canonical(quat_normalize(q))


def axis_angle_to_quat(axis_angle: Tensor) -> Tensor:
    """Quaternions of rotation vectors (axis times angle in radians).

    Args:
        axis_angle: (..., 3) rotation vectors.
    Returns:
        (..., 4) unit quaternions.
    """
    _check_last(axis_angle, 3, "axis_angle")
    angle = axis_angle.norm(dim=-1, keepdim=True)
    half = 0.5 * angle
    # sin(half)/angle -> 1/2 as angle -> 0; the Taylor form keeps it smooth.
    small = angle < 1e-6
    safe = torch.where(small, torch.ones_like(angle), angle)
    k = torch.where(small, 0.5 - angle**2 / 48.0, torch.sin(half) / safe)
    return torch.cat((torch.cos(half), axis_angle * k), dim=-1)


def quat_to_axis_angle(q: Tensor) -> Tensor:
    """Rotation vectors (angle in [0, pi]) of unit quaternions.

    Args:
        q: (..., 4) unit quaternions.
    Returns:
        (..., 3) rotation vectors.
    """
    q = quat_canonical(q)
    v = q[..., 1:]
    s = v.norm(dim=-1, keepdim=True)
    angle = 2.0 * torch.atan2(s, q[..., :1])
    small = s < 1e-8
    safe = torch.where(small, torch.ones_like(s), s)
    k = torch.where(small, 2.0 / q[..., :1].clamp_min(1e-12), angle / safe)
    return v * k


def random_quaternion(
    shape: tuple[int, ...] | int,
    generator: torch.Generator | None = None,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> Tensor:
    """Rotations drawn uniformly from SO(3) (Haar measure).

    A normalised standard normal 4-vector is uniform on S^3.

    Args:
        shape: leading batch shape of the result.
        generator: optional torch.Generator for reproducibility.
    Returns:
        (*shape, 4) unit quaternions.
    """
    if isinstance(shape, int):
        shape = (shape,)
    g = torch.randn(*shape, 4, generator=generator, dtype=dtype or torch.get_default_dtype(), device=device)
    return quat_normalize(g)


def quat_abs_dot(a: Tensor, b: Tensor) -> Tensor:
    """``|a . b|``, the cosine of half the angle between two rotations.

    Args:
        a, b: (..., 4) unit quaternions; leading dims broadcast.
    Returns:
        (...) values in [0, 1].
    """
    return (a * b).sum(-1).abs().clamp(max=1.0)


def quat_angle(a: Tensor, b: Tensor) -> Tensor:
    """Angle in radians of the relative rotation ``a^-1 b``, in [0, pi].

    Sign-invariant: ``quat_angle(q, -q) == 0``. Computed with atan2 of the
    norms of ``a - b`` and ``a + b`` (after aligning signs) so that it is
    accurate for tiny and for near-pi angles alike.

    Args:
        a, b: (..., 4) unit quaternions; leading dims broadcast.
    Returns:
        (...) angles in radians.
    """
    _check_last(a, 4, "a")
    _check_last(b, 4, "b")
    sign = torch.where((a * b).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(b.dtype)
    b = b * sign
    return 4.0 * torch.atan2((a - b).norm(dim=-1), (a + b).norm(dim=-1))


def se3_compose(p1: Tensor, q1: Tensor, p2: Tensor, q2: Tensor) -> tuple[Tensor, Tensor]:
    """Compose poses: (p1, q1) of B in A and (p2, q2) of C in B give C in A.

    Args:
        p1: (..., 3), q1: (..., 4) pose of B in A.
        p2: (..., 3), q2: (..., 4) pose of C in B.
    Returns:
        (p, q): (..., 3), (..., 4) pose of C in A, ``x_A = R(q) x_C + p``.
    """
    return quat_rotate(q1, p2) + p1, quat_multiply(q1, q2)


def se3_inverse(p: Tensor, q: Tensor) -> tuple[Tensor, Tensor]:
    """Inverse pose: (p, q) of B in A gives the pose of A in B.

    Args:
        p: (..., 3), q: (..., 4).
    Returns:
        (p_inv, q_inv): (..., 3), (..., 4).
    """
    qi = quat_conjugate(q)
    return -quat_rotate(qi, p), qi


def se3_apply(p: Tensor, q: Tensor, x: Tensor) -> Tensor:
    """Map points by a pose: ``R(q) x + p``.

    Args:
        p: (..., 3), q: (..., 4) pose.
        x: (..., 3) points; leading dims broadcast.
    Returns:
        (..., 3) mapped points.
    """
    return quat_rotate(q, x) + p


def project(P: Tensor, X: Tensor) -> Tensor:
    """Pinhole projection of 3-D points to pixels.

    Args:
        P: (..., 3, 4) projection matrices.
        X: (..., 3) points in the frame P expects; leading dims broadcast.
    Returns:
        (..., 2) pixel coordinates (u, v).
    """
    if P.shape[-2:] != (3, 4):
        raise ValueError(f"P: expected shape (..., 3, 4), got {tuple(P.shape)}")
    _check_last(X, 3, "X")
    h = torch.cat((X, torch.ones_like(X[..., :1])), dim=-1)
    x = (P @ h.unsqueeze(-1)).squeeze(-1)
    return x[..., :2] / x[..., 2:3]


def triangulate(P_left: Tensor, P_right: Tensor, x_left: Tensor, x_right: Tensor) -> Tensor:
    """Linear (DLT) stereo triangulation of corresponding pixels.

    Each view contributes two rows ``u P_3 - P_1`` and ``v P_3 - P_2``; the
    point is the right singular vector of the smallest singular value of the
    4x4 system (Hartley and Zisserman, Sec. 12.2), exact for noise-free input.

    Args:
        P_left, P_right: (..., 3, 4) projection matrices.
        x_left, x_right: (..., 2) pixels in the two images; dims broadcast.
    Returns:
        (..., 3) points in the frame the P matrices expect.
    """
    _check_last(x_left, 2, "x_left")
    _check_last(x_right, 2, "x_right")
    rows = []
    for P, x in ((P_left, x_left), (P_right, x_right)):
        rows.append(x[..., 0:1] * P[..., 2, :] - P[..., 0, :])
        rows.append(x[..., 1:2] * P[..., 2, :] - P[..., 1, :])
    rows = torch.broadcast_tensors(*rows)
    A = torch.stack(rows, dim=-2)  # (..., 4, 4)
    # Scale each row so the SVD is well conditioned for pixel-sized numbers.
    A = A / A.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(A.dtype).tiny)
    _, _, Vh = torch.linalg.svd(A)
    h = Vh[..., -1, :]
    return h[..., :3] / h[..., 3:4]


def mean_orientation(q: Tensor, mask: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Sign-free mean of unit quaternions and the plane of the best girdle through them.

    Args:
        q: (..., S, 4); mask: (..., S) bool (default all real).
    Returns:
        mean (..., 4): principal eigenvector of ``sum q q^T`` (canonical sign);
        axes (..., 2, 4): the two leading eigenvectors (u1 = mean, u2), spanning the girdle.
    """
    w = torch.ones(q.shape[:-1], dtype=q.dtype, device=q.device) if mask is None else mask.to(q.dtype)
    scatter = (q.unsqueeze(-1) * q.unsqueeze(-2) * w[..., None, None]).sum(-3)
    _, vec = torch.linalg.eigh(scatter)
    u1, u2 = quat_canonical(vec[..., :, -1]), vec[..., :, -2]
    return u1, torch.stack([u1, u2], -2)


def rectified_disparity(P_left: Tensor, P_right: Tensor, depth: Tensor) -> Tensor | None:
    """Horizontal disparity ``x_left - x_right`` (pixels) of points at ``depth`` for a rectified rig.

    A rig is rectified with a horizontal baseline when both cameras share ``K R`` (the first three
    columns of P) and the right camera is shifted along x only: ``P_right = P_left - [0 | f b e_x]``,
    so a point at depth Z appears ``f b / Z`` pixels further left in the right image.

    Args:
        P_left, P_right: (3, 4) projection matrices; depth: (...) depths in the rig's units.
    Returns:
        (...) disparities, or None when the rig is not rectified that way (then use the epipolar geometry).
    """
    dev = depth.device if isinstance(depth, Tensor) else None
    P_left, P_right = (torch.as_tensor(P, dtype=torch.float64, device=dev) for P in (P_left, P_right))
    if P_left.shape != (3, 4) or P_right.shape != (3, 4):
        raise ValueError(f"expected (3, 4) projection matrices, got {tuple(P_left.shape)}, {tuple(P_right.shape)}")
    if not torch.allclose(P_right[:, :3], P_left[:, :3]) or not torch.allclose(P_right[1:, 3], P_left[1:, 3],
                                                                                  atol=1e-9):
        return None
    fb = -P_right[0, 3] + P_left[0, 3]  # f x baseline
    return fb / torch.as_tensor(depth, dtype=torch.float64, device=dev)


def rotation_grid(n: int, dtype: torch.dtype | None = None, device=None) -> Tensor:
    """Deterministic, roughly uniform set of ``n`` rotations.

    Super-Fibonacci spiral on S^3 (Alexa, 2022): a low-discrepancy sequence of
    unit quaternions that covers SO(3) evenly for any ``n``, used as the
    regular grid of starting rotations for alignment searches.

    Args:
        n: number of rotations.
    Returns:
        (n, 4) unit quaternions.
    """
    dtype = dtype or torch.get_default_dtype()
    phi = math.sqrt(2.0)
    psi = 1.533751168755204288118041  # root of x^4 = x + 4
    i = torch.arange(n, dtype=torch.float64, device=device) + 0.5
    s = i / n
    r = s.sqrt()
    R = (1.0 - s).sqrt()
    alpha = 2.0 * math.pi * i / phi
    beta = 2.0 * math.pi * i / psi
    q = torch.stack((r * torch.sin(alpha), r * torch.cos(alpha), R * torch.sin(beta), R * torch.cos(beta)), dim=-1)
    return quat_normalize(q).to(dtype)


__all__ += ["mean_orientation", "rectified_disparity", "rotation_grid"]
