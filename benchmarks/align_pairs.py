"""Full 50 x 50 similarity matrix: batched ObjectAligner vs a per-start scipy loop.

50 planted objects (10 categories x 5): each category has a prototype
PoseMixture; each object is a randomly rotated, translated and scaled copy of
its prototype (means, covariances and orientation axes mapped), and its 60
samples are drawn from its own model. The batched aligner computes L for all
2,500 ordered pairs with all starts in one batch; the baseline runs the seed's
fmincon-style search (scipy SLSQP with the unit-norm equality constraints and
the scale bounds, exact gradients from autograd) start by start on a subset of
pairs, and is extrapolated per alignment. Then HCS on the resulting graph.

    python benchmarks/align_pairs.py [--pairs 6] [--starts 32]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from scipy.optimize import minimize

from graspnet_affordance.categorize import (
    ObjectAligner,
    adjusted_rand_index,
    mixture_log_prob_fn,
    modified_hcs,
    pairwise_log_likelihood,
    reference_log_density,
    relative_log_likelihood,
    sample_centroids,
    similarity_matrix,
    stack_mixtures,
    threshold_sweep,
    weighted_adjacency,
)
from graspnet_affordance.geometry import (
    quat_conjugate,
    quat_multiply,
    quat_normalize,
    quat_to_matrix,
    random_quaternion,
    rotation_grid,
)
from graspnet_affordance.mixtures import PoseMixture


def prototype(K: int, gen: torch.Generator) -> PoseMixture:
    g = lambda *s: torch.randn(*s, generator=gen)  # noqa: E731
    L = torch.linalg.cholesky(torch.eye(3) * 6e-5 + 4e-5 * (lambda m: m @ m.mT)(g(K, 3, 3)))
    return PoseMixture(
        torch.log_softmax(0.3 * g(K), -1), 0.06 * g(K, 3), L, 0.03 * g(K, 3),
        torch.rand(K, generator=gen) < 0.3, torch.linalg.qr(g(K, 4, 2))[0], 10 + 30 * torch.rand(K, generator=gen),
    )  # fmt: skip


def transformed_copy(m: PoseMixture, gen: torch.Generator) -> PoseMixture:
    """The prototype seen from an object frame: x_obj = R^T (A^-1 x - t), q_obj = conj(rq) q."""
    rq = random_quaternion((), generator=gen)
    R = quat_to_matrix(rq)
    t = 0.1 * torch.randn(3, generator=gen)
    Rr = quat_to_matrix(random_quaternion((), generator=gen))
    s = 0.8 + 0.45 * torch.rand(3, generator=gen)
    A_inv = Rr.T @ torch.diag(1.0 / s) @ Rr
    mean = ((A_inv @ m.component_means.unsqueeze(-1)).squeeze(-1) - t) @ R
    tril = torch.linalg.cholesky((R.T @ A_inv @ m.scale_tril) @ (R.T @ A_inv @ m.scale_tril).mT)
    axes = quat_multiply(quat_conjugate(rq), m.axes.transpose(-1, -2)).transpose(-1, -2)
    return PoseMixture(m.log_weights, mean, tril, m.offset, m.girdle, axes, m.kappa)


def scipy_align(log_prob, p2, q2, c1, starts, maxiter=100):
    """Algorithm 2 with an fmincon-like inner search, one start at a time (float64)."""
    p2, q2 = p2.double(), q2.double()
    c2 = p2.mean(0)

    def target(x):
        xt = torch.tensor(x, requires_grad=True)
        q, p, s, r = quat_normalize(xt[:4]), xt[4:7], xt[7:10], quat_normalize(xt[10:])
        Rr = quat_to_matrix(r)
        A = Rr.T @ torch.diag(s) @ Rr
        y = (p2 @ quat_to_matrix(q).T + p) @ A.T
        L = log_prob(y, quat_multiply(q, q2)).mean()
        (-L).backward()
        return -float(L.detach()), xt.grad.numpy().copy()

    cons = [{"type": "eq", "fun": lambda x: x[:4] @ x[:4] - 1.0, "jac": lambda x: np.r_[2 * x[:4], np.zeros(10)]},
            {"type": "eq", "fun": lambda x: x[10:] @ x[10:] - 1.0, "jac": lambda x: np.r_[np.zeros(10), 2 * x[10:]]}]
    bounds = [(None, None)] * 7 + [(0.5, 2.0)] * 3 + [(None, None)] * 4
    best = -np.inf
    for q0 in starts:  # the seed's loop over start rotations
        p0 = c1 - quat_to_matrix(q0) @ c2
        x0 = np.r_[q0.numpy(), p0.numpy(), np.ones(3), 1.0, 0.0, 0.0, 0.0]
        res = minimize(target, x0, jac=True, method="SLSQP", bounds=bounds, constraints=cons,
                       options={"maxiter": maxiter})  # fmt: skip
        best = max(best, -float(res.fun))
    return best


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", type=int, default=6, help="pairs for the scipy baseline")
    ap.add_argument("--starts", type=int, default=32)
    ap.add_argument("--steps", type=int, default=80)
    ap.add_argument("--explore", type=int, default=20)
    ap.add_argument("--keep", type=int, default=4)
    ap.add_argument("--lr", type=float, default=0.08)
    args = ap.parse_args()
    torch.set_num_threads(2)
    gen = torch.Generator().manual_seed(0)
    protos = [prototype(int(k), gen) for k in torch.randint(2, 6, (10,), generator=gen)]
    objects = [transformed_copy(protos[c], gen) for c in range(10) for _ in range(5)]
    truth = np.repeat(np.arange(10), 5)
    models = stack_mixtures(objects)  # batch (50,)
    p, q = models.sample_poses(60, generator=gen)  # (50, 60, 3), (50, 60, 4)

    aligner = ObjectAligner(n_starts=args.starts, steps=args.steps, explore_steps=args.explore, keep=args.keep,
                            lr=args.lr)
    t0 = time.perf_counter()
    L, _ = pairwise_log_likelihood(models, p, q, aligner=aligner)
    t_batched = time.perf_counter() - t0
    per_batched = t_batched / L.numel()

    rng = np.random.default_rng(0)
    pairs = [(int(i), int(j)) for i, j in rng.integers(0, 50, (args.pairs, 2))]
    cent = sample_centroids(p).double()
    starts = rotation_grid(args.starts, dtype=torch.float64)
    t0 = time.perf_counter()
    L_scipy = []
    for i, j in pairs:  # one pair at a time, each with its own start loop
        fn = mixture_log_prob_fn(models.select(i).double())
        L_scipy.append(scipy_align(fn, p[j], q[j], cent[i], starts))
    per_scipy = (time.perf_counter() - t0) / len(pairs)
    L_b = np.array([float(L[i, j]) for i, j in pairs])
    L_s = np.array(L_scipy)

    print(f"machine: {torch.get_num_threads()} torch threads, float32 batched, float64 scipy")
    print(f"aligner: {args.starts} starts, {args.explore} explore steps, keep {args.keep}, {args.steps} refine steps, "
          f"lr {args.lr}")
    print()
    print("| method | alignments | wall [s] | per alignment [ms] | ratio |")
    print("|---|---|---|---|---|")
    print(f"| batched ObjectAligner (all 50 x 50) | {L.numel()} | {t_batched:.1f} | {1e3 * per_batched:.1f} | 1.0 |")
    print(f"| scipy SLSQP per start (subset) | {len(pairs)} | {per_scipy * len(pairs):.1f} | {1e3 * per_scipy:.0f} "
          f"| {per_scipy / per_batched:.0f}x slower |")  # fmt: skip
    print(f"| scipy extrapolated to 2,500 | 2500 | {2500 * per_scipy:.0f} | | |")
    print()
    print("| pair (model i, data j) | L batched | L scipy | batched - scipy |")
    print("|---|---|---|---|")
    for (i, j), a, b in zip(pairs, L_b, L_s, strict=True):
        print(f"| ({i}, {j}) | {a:.3f} | {b:.3f} | {a - b:+.3f} |")
    print(f"batched >= scipy - 0.01 on {(L_b >= L_s - 0.01).sum()}/{len(pairs)} pairs; "
          f"mean difference {np.mean(L_b - L_s):+.3f} nats/sample")  # fmt: skip

    s = similarity_matrix(L.double())
    rel = similarity_matrix(relative_log_likelihood(L.double(), reference_log_density(p.double())))
    diag_ok = (s.diagonal().unsqueeze(0) >= s - 1e-3).float().mean()
    print()
    print(f"s_ii >= s_ij for {100 * float(diag_ok):.1f}% of entries")
    print("| normalisation | threshold | edges | clusters | ARI |")
    print("|---|---|---|---|---|")
    for name, mat, ts, mode in (("raw L (seed)", s, [0.0], "seed"), ("L - reference", rel, [0.0, 1.0, 2.0], "seed"),
                                ("gap exp(s_ij - max s_ii)", s, [1.0, 2.0, 4.0], "gap")):  # fmt: skip
        for row in threshold_sweep(mat, ts, truth, mode=mode):
            print(f"| {name} | {row['threshold']:g} | {row['edges']} | {row['clusters']} | {row['ari']:.3f} |")
    m = weighted_adjacency(s)
    print(f"seed graph: ARI {adjusted_rand_index(truth, modified_hcs(m).labels):.3f}")


if __name__ == "__main__":
    main()
