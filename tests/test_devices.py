"""The torch cores on an accelerator: EM and the pair alignment on CUDA give the CPU's results.

Each test compares a run on the device with the same run on the CPU, so on a machine without CUDA
there is nothing to compare and the tests are skipped (not failed); the same file checks the GPU path
wherever a GPU is present. Add a device to ``DEVICES`` to check it the same way.
"""

import pytest
import torch

from graspnet_affordance.categorize import ObjectAligner, pair_log_likelihood, sample_centroids, stack_mixtures
from graspnet_affordance.mixtures import PoseMixture, initial_mixtures, run_em

DEVICES = [pytest.param("cuda", marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA"))]


def mixture(K, gen):
    g = lambda *s: torch.randn(*s, generator=gen, dtype=torch.float64)  # noqa: E731
    return PoseMixture(torch.log_softmax(g(K), -1), 0.06 * g(K, 3),
                       0.01 * torch.eye(3, dtype=torch.float64).expand(K, 3, 3).clone(), 0.02 * g(K, 3),
                       torch.rand(K, generator=gen) < 0.5, torch.linalg.qr(g(K, 4, 2))[0],
                       10 + 20 * torch.rand(K, generator=gen, dtype=torch.float64))  # fmt: skip


@pytest.mark.parametrize("device", DEVICES)
def test_em_on_the_device_gives_the_cpu_fit(device):
    """run_em from the same initial mixtures: the same log-likelihood history in float64. EM runs its
    sums in float64 on either device; reductions in another order differ by a few eps per term, and 10
    steps of a contraction keep that at the level of 1e3 eps x N (N = 240 samples, log-densities ~10)."""
    gen = torch.Generator().manual_seed(0)
    p, q = stack_mixtures([mixture(3, gen)]).select(0).sample_poses(240, generator=gen)
    init = initial_mixtures(p, q, restarts=3, max_components=4, generator=gen)
    ref, hist = run_em(p, q, init, steps=10)
    fit, hist_d = run_em(p.to(device), q.to(device), init.to(device), steps=10)
    assert hist_d.device.type == device and fit.log_weights.device.type == device
    eps = torch.finfo(torch.float64).eps
    torch.testing.assert_close(hist_d.cpu(), hist, rtol=0, atol=1e3 * eps * 240 * (1 + float(hist.abs().max())))


@pytest.mark.parametrize("device", DEVICES)
def test_pair_alignment_on_the_device_gives_the_cpu_alignment(device):
    """pair_log_likelihood in float64 on the device: the CPU's L within the bound of
    test_pair_log_likelihood_is_the_matrix_at_the_pairs_asked_for (round-off carried by Adam's normalised
    steps: (lr / 100)^2 ~ 1e-6 nats per sample)."""
    gen = torch.Generator().manual_seed(1)
    models = stack_mixtures([mixture(3, gen) for _ in range(3)])
    p, q = models.sample_poses(50, generator=gen)
    keys = torch.rand(p.shape[:2], generator=gen, dtype=torch.float64)
    rows, cols = torch.tensor([0, 1, 2, 0]), torch.tensor([0, 2, 1, 1])
    al = ObjectAligner(n_starts=8, explore_steps=5, keep=2, steps=20, max_samples=32)
    L, _ = pair_log_likelihood(models, p, q, rows, cols, aligner=al, model_centroids=sample_centroids(p),
                               sample_keys=keys)
    d = torch.device(device)
    Ld, a = pair_log_likelihood(models.to(d), p.to(d), q.to(d), rows.to(d), cols.to(d), aligner=al,
                                model_centroids=sample_centroids(p.to(d)), sample_keys=keys.to(d))
    assert Ld.device.type == device and a.rotation.device.type == device
    torch.testing.assert_close(Ld.cpu(), L, rtol=0, atol=1e-6)
