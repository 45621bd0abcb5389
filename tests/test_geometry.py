"""Geometry against scipy's Rotation and closed forms, on random batched inputs."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from graspnet_affordance import geometry as G

DTYPES = [torch.float32, torch.float64]


def tol(dtype):
    return 1e-5 if dtype == torch.float32 else 1e-11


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
    np.testing.assert_allclose(R.double().numpy(), ref, atol=tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_matrix_to_quat_round_trip(dtype, gen):
    ref = Rotation.random(200, random_state=3)
    R = torch.as_tensor(ref.as_matrix(), dtype=dtype)
    q = G.matrix_to_quat(R)
    assert (q[:, 0] >= 0).all()
    # Same rotation up to sign.
    dots = (q.double() * to_wxyz(ref)).sum(-1).abs()
    np.testing.assert_allclose(dots.numpy(), 1.0, atol=10 * tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_multiply_matches_scipy_composition(dtype, gen):
    a = G.random_quaternion(50, generator=gen, dtype=dtype)
    b = G.random_quaternion(50, generator=gen, dtype=dtype)
    ab = G.quat_multiply(a, b)
    ref = to_wxyz(scipy_rot(a) * scipy_rot(b))
    np.testing.assert_allclose((ab.double() * ref).sum(-1).abs().numpy(), 1.0, atol=10 * tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_rotate_and_broadcast(dtype, gen):
    q = G.random_quaternion((4, 1), generator=gen, dtype=dtype)
    v = torch.randn(1, 6, 3, generator=gen, dtype=dtype)
    out = G.quat_rotate(q, v)
    assert out.shape == (4, 6, 3)
    ref = np.stack([scipy_rot(q[i]).apply(v[0].double().numpy()) for i in range(4)])
    np.testing.assert_allclose(out.double().numpy(), ref, atol=10 * tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_conjugate_is_inverse(dtype, gen):
    q = G.random_quaternion(20, generator=gen, dtype=dtype)
    ident = G.quat_multiply(q, G.quat_conjugate(q))
    np.testing.assert_allclose(ident.abs().double().numpy(), np.tile([1.0, 0, 0, 0], (20, 1)), atol=tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_angle_matches_scipy_and_ignores_sign(dtype, gen):
    a = G.random_quaternion(100, generator=gen, dtype=dtype)
    b = G.random_quaternion(100, generator=gen, dtype=dtype)
    ang = G.quat_angle(a, b)
    ref = (scipy_rot(a).inv() * scipy_rot(b)).magnitude()
    np.testing.assert_allclose(ang.double().numpy(), ref, atol=1e-4 if dtype == torch.float32 else 1e-10)
    np.testing.assert_allclose(G.quat_angle(a, -b).numpy(), ang.numpy(), atol=1e-6)
    assert G.quat_angle(a, -a).abs().max() < 1e-3


def test_angle_small_and_large():
    q0 = torch.tensor([1.0, 0, 0, 0], dtype=torch.float64)
    for angle in (1e-7, 1e-3, 1.0, math.pi - 1e-6):
        q = G.axis_angle_to_quat(torch.tensor([0.0, 0.0, angle], dtype=torch.float64))
        assert abs(G.quat_angle(q0, q).item() - angle) < 1e-9


@pytest.mark.parametrize("dtype", DTYPES)
def test_axis_angle_matches_scipy(dtype, gen):
    rv = torch.randn(30, 3, generator=gen, dtype=dtype)
    q = G.axis_angle_to_quat(rv)
    ref = to_wxyz(Rotation.from_rotvec(rv.double().numpy()))
    np.testing.assert_allclose((q.double() * ref).sum(-1).abs().numpy(), 1.0, atol=10 * tol(dtype))
    back = G.quat_to_axis_angle(q)
    ref_rv = Rotation.from_rotvec(rv.double().numpy()).as_rotvec()
    np.testing.assert_allclose(back.double().numpy(), ref_rv, atol=1e-4 if dtype == torch.float32 else 1e-9)
    zero = G.axis_angle_to_quat(torch.zeros(3, dtype=dtype))
    np.testing.assert_allclose(zero.numpy(), [1, 0, 0, 0])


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
    np.testing.assert_allclose(G.se3_apply(p, q, x).numpy(), G.se3_apply(p1, q1, G.se3_apply(p2, q2, x)).numpy(),
                               atol=10 * tol(dtype))
    ip, iq = G.se3_inverse(p1, q1)
    np.testing.assert_allclose(G.se3_apply(ip, iq, G.se3_apply(p1, q1, x)).numpy(), x.numpy(), atol=10 * tol(dtype))
    # Against 4x4 homogeneous matrices.
    T = np.tile(np.eye(4), (10, 1, 1))
    T[:, :3, :3] = scipy_rot(q1).as_matrix()
    T[:, :3, 3] = p1.double().numpy()
    Ti = np.linalg.inv(T)
    np.testing.assert_allclose(ip.double().numpy(), Ti[:, :3, 3], atol=10 * tol(dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_project_and_triangulate(dtype, gen):
    f, cx, cy, b = 280.0, 160.0, 120.0, 0.1
    K = torch.tensor([[f, 0, cx], [0, f, cy], [0, 0, 1]], dtype=dtype)
    P_l = torch.cat([K, torch.zeros(3, 1, dtype=dtype)], 1)
    P_r = torch.cat([K, K @ torch.tensor([[-b], [0.0], [0.0]], dtype=dtype)], 1)
    X = torch.randn(25, 3, generator=gen, dtype=dtype) * 0.1 + torch.tensor([0, 0, 0.8], dtype=dtype)
    xl, xr = G.project(P_l, X), G.project(P_r, X)
    # Closed form of a rectified pair: u = f x / z + cx, disparity f b / z.
    np.testing.assert_allclose(xl[:, 0].numpy(), (f * X[:, 0] / X[:, 2] + cx).numpy(), rtol=1e-5)
    np.testing.assert_allclose((xl[:, 0] - xr[:, 0]).numpy(), (f * b / X[:, 2]).numpy(), rtol=1e-4)
    Xt = G.triangulate(P_l, P_r, xl, xr)
    np.testing.assert_allclose(Xt.numpy(), X.numpy(), atol=1e-3 if dtype == torch.float32 else 1e-9)


def test_shape_errors():
    with pytest.raises(ValueError, match=r"\(\.\.\., 4\)"):
        G.quat_multiply(torch.zeros(3), torch.zeros(4))
    with pytest.raises(ValueError, match="3, 4"):
        G.project(torch.zeros(3, 3), torch.zeros(3))
