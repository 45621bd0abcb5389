"""Geometry against scipy's Rotation and closed forms, on random batched inputs."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from graspnet_affordance import geometry as G

DTYPES = [torch.float32, torch.float64]


def tol(dtype, k=64, scale=1.0):
    """``k`` units of round-off of ``dtype`` on values of size ``scale``.

    The closed forms checked here take at most about 16 roundings (each at most eps/2) from the
    inputs to a compared value, which are themselves rounded to ``dtype`` (the scipy reference
    sees them exactly); k = 64 leaves a margin of about 4 on that count. A wrong formula (a sign,
    a swapped component, a missing factor) is wrong by O(scale).
    """
    return k * torch.finfo(dtype).eps * scale


def same_sign(q, ref):
    """``q`` with each quaternion's sign chosen to match ``ref`` (q and -q are one rotation)."""
    return q.double() * torch.where((q.double() * ref).sum(-1, keepdim=True) < 0, -1.0, 1.0)


def scipy_rot(q: torch.Tensor) -> Rotation:
    q = q.detach().double().reshape(-1, 4).numpy()
    return Rotation.from_quat(q[:, [1, 2, 3, 0]])  # scipy is scalar-last


def to_wxyz(r: Rotation) -> torch.Tensor:
    return torch.as_tensor(r.as_quat()[:, [3, 0, 1, 2]])


@pytest.fixture
def gen():
    return torch.Generator().manual_seed(1234)


@pytest.mark.parametrize("dtype", DTYPES)
def test_matrix_matches_scipy(dtype, gen):
    q = G.random_quaternion((3, 5), generator=gen, dtype=dtype)
    R = G.quat_to_matrix(q)
    assert R.shape == (3, 5, 3, 3) and R.dtype == dtype
    ref = scipy_rot(q).as_matrix().reshape(3, 5, 3, 3)
    np.testing.assert_allclose(R.double().numpy(), ref, rtol=0, atol=tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_matrix_to_quat_round_trip(dtype, gen):
    ref = Rotation.random(200, random_state=3)
    R = torch.as_tensor(ref.as_matrix(), dtype=dtype)
    q = G.matrix_to_quat(R)
    assert (q[:, 0] >= 0).all()
    # Same rotation up to sign, component by component (R is rounded to dtype, so not exactly
    # orthogonal: a few eps more than the conversion itself).
    np.testing.assert_allclose(same_sign(q, to_wxyz(ref)).numpy(), to_wxyz(ref).numpy(), rtol=0, atol=tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_multiply_matches_scipy_composition(dtype, gen):
    a = G.random_quaternion(50, generator=gen, dtype=dtype)
    b = G.random_quaternion(50, generator=gen, dtype=dtype)
    ab = G.quat_multiply(a, b)
    ref = to_wxyz(scipy_rot(a) * scipy_rot(b))
    np.testing.assert_allclose(same_sign(ab, ref).numpy(), ref.numpy(), rtol=0, atol=tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_rotate_and_broadcast(dtype, gen):
    q = G.random_quaternion((4, 1), generator=gen, dtype=dtype)
    v = torch.randn(1, 6, 3, generator=gen, dtype=dtype)
    out = G.quat_rotate(q, v)
    assert out.shape == (4, 6, 3)
    ref = np.stack([scipy_rot(q[i]).apply(v[0].double().numpy()) for i in range(4)])
    np.testing.assert_allclose(out.double().numpy(), ref, rtol=0, atol=tol(dtype, scale=float(v.abs().max())))


@pytest.mark.parametrize("dtype", DTYPES)
def test_conjugate_is_inverse(dtype, gen):
    q = G.random_quaternion(20, generator=gen, dtype=dtype)
    ident = G.quat_multiply(q, G.quat_conjugate(q))
    np.testing.assert_allclose(ident.abs().double().numpy(), np.tile([1.0, 0, 0, 0], (20, 1)), rtol=0,
                               atol=tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_angle_matches_scipy_and_ignores_sign(dtype, gen):
    a = G.random_quaternion(100, generator=gen, dtype=dtype)
    b = G.random_quaternion(100, generator=gen, dtype=dtype)
    ang = G.quat_angle(a, b)
    ref = (scipy_rot(a).inv() * scipy_rot(b)).magnitude()
    # atan2 of two norms: absolute round-off of a few eps on angles up to pi.
    np.testing.assert_allclose(ang.double().numpy(), ref, rtol=0, atol=tol(dtype, scale=math.pi))
    # Flipping the sign of b flips the sign test and every product exactly: the same numbers.
    assert torch.equal(G.quat_angle(a, -b), ang)
    # The same rotation: a - (-a)(-1) is exactly 0 (an acos of the dot would give ~sqrt(eps) here).
    assert G.quat_angle(a, -a).abs().max() <= tol(dtype)


def test_angle_small_and_large():
    q0 = torch.tensor([1.0, 0, 0, 0], dtype=torch.float64)
    for angle in (1e-7, 1e-3, 1.0, math.pi - 1e-6):
        q = G.axis_angle_to_quat(torch.tensor([0.0, 0.0, angle], dtype=torch.float64))
        # Relative accuracy at every size (from 1e-7 to near pi), as the atan2 form promises.
        assert abs(G.quat_angle(q0, q).item() - angle) <= tol(torch.float64, scale=angle)


@pytest.mark.parametrize("dtype", DTYPES)
def test_axis_angle_matches_scipy(dtype, gen):
    rv = torch.randn(30, 3, generator=gen, dtype=dtype)
    q = G.axis_angle_to_quat(rv)
    ref = to_wxyz(Rotation.from_rotvec(rv.double().numpy()))
    np.testing.assert_allclose(same_sign(q, ref).numpy(), ref.numpy(), rtol=0, atol=tol(dtype))
    back = G.quat_to_axis_angle(q)
    ref_rv = Rotation.from_rotvec(rv.double().numpy()).as_rotvec()
    # Rotation vectors of angle up to pi (none of these is within 1e-3 of pi, where the axis flips).
    assert float(np.abs(np.linalg.norm(ref_rv, axis=-1) - math.pi).min()) > 1e-3
    np.testing.assert_allclose(back.double().numpy(), ref_rv, rtol=0, atol=tol(dtype, scale=math.pi))
    zero = G.axis_angle_to_quat(torch.zeros(3, dtype=dtype))
    np.testing.assert_array_equal(zero.numpy(), [1, 0, 0, 0])  # the series branch: exact


def test_random_quaternion_is_uniform():
    # For Haar-uniform rotations, (u . q)^2 ~ Beta(1/2, 3/2) for any fixed unit u.
    from scipy import stats

    q = G.random_quaternion(20000, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    u = torch.tensor([0.5, 0.5, 0.5, 0.5], dtype=torch.float64)
    t = ((q @ u) ** 2).numpy()
    assert stats.kstest(t, stats.beta(0.5, 1.5).cdf).pvalue > 1e-3


def test_rotation_grid_covers_so3():
    grid = G.rotation_grid(72, dtype=torch.float64)
    assert grid.shape == (72, 4)
    probe = G.random_quaternion(2000, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    nearest = G.quat_angle(probe[:, None], grid[None]).min(1).values
    # 72 rotations evenly spread leave no rotation much further than ~60 degrees away.
    assert nearest.max() < math.radians(65)
    assert G.quat_angle(grid[:, None], grid[None]).fill_diagonal_(10).min() > math.radians(10)


@pytest.mark.parametrize("dtype", DTYPES)
def test_se3_compose_inverse_apply(dtype, gen):
    p1, q1 = torch.randn(10, 3, generator=gen, dtype=dtype), G.random_quaternion(10, generator=gen, dtype=dtype)
    p2, q2 = torch.randn(10, 3, generator=gen, dtype=dtype), G.random_quaternion(10, generator=gen, dtype=dtype)
    x = torch.randn(10, 3, generator=gen, dtype=dtype)
    p, q = G.se3_compose(p1, q1, p2, q2)
    # Two rotations and translations of points of size |x| + |p1| + |p2|: round-off relative to that.
    scale = float((x.norm(dim=-1) + p1.norm(dim=-1) + p2.norm(dim=-1)).max())
    np.testing.assert_allclose(G.se3_apply(p, q, x).numpy(), G.se3_apply(p1, q1, G.se3_apply(p2, q2, x)).numpy(),
                               rtol=0, atol=tol(dtype, scale=scale))
    ip, iq = G.se3_inverse(p1, q1)
    np.testing.assert_allclose(G.se3_apply(ip, iq, G.se3_apply(p1, q1, x)).numpy(), x.numpy(), rtol=0,
                               atol=tol(dtype, scale=scale))
    # Against 4x4 homogeneous matrices.
    T = np.tile(np.eye(4), (10, 1, 1))
    T[:, :3, :3] = scipy_rot(q1).as_matrix()
    T[:, :3, 3] = p1.double().numpy()
    Ti = np.linalg.inv(T)
    np.testing.assert_allclose(ip.double().numpy(), Ti[:, :3, 3], rtol=0,
                               atol=tol(dtype, scale=float(p1.norm(dim=-1).max())))


@pytest.mark.parametrize("dtype", DTYPES)
def test_project_and_triangulate(dtype, gen):
    f, cx, cy, b = 280.0, 160.0, 120.0, 0.1
    K = torch.tensor([[f, 0, cx], [0, f, cy], [0, 0, 1]], dtype=dtype)
    P_l = torch.cat([K, torch.zeros(3, 1, dtype=dtype)], 1)
    P_r = torch.cat([K, K @ torch.tensor([[-b], [0.0], [0.0]], dtype=dtype)], 1)
    X = torch.randn(25, 3, generator=gen, dtype=dtype) * 0.1 + torch.tensor([0, 0, 0.8], dtype=dtype)
    xl, xr = G.project(P_l, X), G.project(P_r, X)
    # Closed form of a rectified pair: u = f x / z + cx, disparity f b / z. Both sides are rounded in
    # dtype, relative to the pixel coordinates (~160); the disparity (~35) is a difference of two of them.
    px = float(xl.abs().max())
    np.testing.assert_allclose(xl[:, 0].numpy(), (f * X[:, 0] / X[:, 2] + cx).numpy(), rtol=0,
                               atol=tol(dtype, scale=px))
    np.testing.assert_allclose((xl[:, 0] - xr[:, 0]).numpy(), (f * b / X[:, 2]).numpy(), rtol=0,
                               atol=tol(dtype, scale=px))
    Xt = G.triangulate(P_l, P_r, xl, xr)
    # The pixels are rounded to dtype, so X is exact only up to the conditioning of the DLT system: its
    # null vector moves by (round-off of A) / sigma_3, and X = h[:3] / h[3] adds a factor (1 + |X|)^2.
    A = torch.stack([torch.stack([u[:, j:j + 1].double() * P[2].double() - P[j].double() for j in (0, 1)], 1)
                     for P, u in ((P_l, xl), (P_r, xr))], 1).reshape(-1, 4, 4)
    A = A / A.norm(dim=-1, keepdim=True)
    sv = torch.linalg.svdvals(A)
    amplification = float((sv[:, 0] / sv[:, 2] * (1 + X.double().norm(dim=-1)) ** 2).max())
    assert amplification < 1e4  # a well-posed pair (the baseline is 1/8 of the depth)
    np.testing.assert_allclose(Xt.numpy(), X.numpy(), rtol=0, atol=tol(dtype, scale=amplification))


def test_shape_errors():
    with pytest.raises(ValueError, match=r"\(\.\.\., 4\)"):
        G.quat_multiply(torch.zeros(3), torch.zeros(4))
    with pytest.raises(ValueError, match="3, 4"):
        G.project(torch.zeros(3, 3), torch.zeros(3))
