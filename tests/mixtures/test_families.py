"""Orientation family by BIC: planted Watson, girdle and uniform samples, and the girdle's symmetry axis."""

import math

import torch

from graspnet_affordance import geometry as G
from graspnet_affordance.evaluation.assessment import girdle_axes
from graspnet_affordance.mixtures.families import GIRDLE, UNIFORM, WATSON, girdle_axis, orientation_families
from graspnet_affordance.mixtures.girdle import Girdle
from graspnet_affordance.mixtures.watson import DimrothWatson


def _planted(n=150, seed=0):
    g = torch.Generator().manual_seed(seed)
    q0 = G.random_quaternion((), generator=g, dtype=torch.float64)
    axis = torch.nn.functional.normalize(torch.randn(3, generator=g, dtype=torch.float64), dim=0)
    watson = DimrothWatson(q0, 60.0).sample((n,), generator=g)
    # a turn about ``axis`` by any angle, with a little noise: what a symmetric grasp type's hands do
    phi = torch.rand(n, generator=g, dtype=torch.float64) * 2 * math.pi
    noise = G.axis_angle_to_quat(0.08 * torch.randn(n, 3, generator=g, dtype=torch.float64))
    turned = G.quat_multiply(G.axis_angle_to_quat(phi[:, None] * axis), G.quat_multiply(q0.expand(n, 4), noise))
    uniform = G.random_quaternion((n,), generator=g, dtype=torch.float64)
    return q0, axis, watson, turned, uniform


def test_families_are_recovered_and_the_axes_with_them():
    q0, axis, watson, turned, uniform = _planted()
    q = torch.cat([watson, turned, uniform])
    group = torch.arange(3).repeat_interleave(150)
    fit = orientation_families(q, group)
    assert fit.family.tolist() == [WATSON, GIRDLE, UNIFORM]
    assert fit.count.tolist() == [150] * 3
    # Watson: the mean is q0 up to sign (the scatter's axis error is ~ 1/sqrt(n kappa) radians)
    assert math.degrees(float(G.quat_angle(fit.axes[0, 0], q0))) < 3.0
    # girdle: its plane holds q0 and the turns of q0 about the axis, and the axis is read back (up to sign)
    ref = girdle_axes(q0, axis)
    assert float(torch.linalg.svdvals(fit.axes[1] @ ref.T).min()) > 0.99
    a = girdle_axis(fit.axes[1])
    assert math.degrees(math.acos(min(1.0, abs(float(a @ axis))))) < 3.0
    # the log-likelihoods are those of the library's distributions at the fitted parameters: n (kappa s - log C)
    # from the scatter's eigenvalues against the sum over samples, each term of size ~kappa; round-off of the
    # eigenvalues (~eps |T|) and of the n-term sums, with a factor 64 to spare
    eps = torch.finfo(torch.float64).eps
    w = DimrothWatson(fit.axes[0, 0], fit.kappa[0, 0])
    bound = 64 * eps * 150 * float(fit.kappa[0, 0])
    torch.testing.assert_close(fit.log_lik[0, 1], w.log_prob(watson).sum(), rtol=0, atol=bound)
    gd = Girdle(fit.axes[1].T, fit.kappa[1, 1])
    bound = 64 * eps * 150 * float(fit.kappa[1, 1])
    torch.testing.assert_close(fit.log_lik[1, 2], gd.log_prob(turned).sum(), rtol=0, atol=bound)


def test_girdle_axis_does_not_depend_on_the_basis_of_the_plane():
    q0, axis, *_ = _planted(seed=3)
    ref = girdle_axes(q0, axis)  # (2, 4)
    for t in (0.3, 1.1, 2.5):  # any other orthonormal basis of the same plane
        c, s = math.cos(t), math.sin(t)
        other = torch.stack([c * ref[0] + s * ref[1], -s * ref[0] + c * ref[1]])
        torch.testing.assert_close(girdle_axis(other), axis, rtol=0, atol=1e3 * torch.finfo(torch.float64).eps)


def test_small_samples_prefer_the_simpler_family_and_empty_groups_are_uniform():
    # 6 samples of a tight cluster: Watson wins over the girdle's extra parameter; a group with no sample
    q0, *_ = _planted()
    g = torch.Generator().manual_seed(5)
    q = DimrothWatson(q0, 200.0).sample((6,), generator=g)
    fit = orientation_families(q, torch.zeros(6, dtype=torch.long), n_groups=2)
    assert fit.family.tolist() == [WATSON, UNIFORM] and fit.count.tolist() == [6, 0]
