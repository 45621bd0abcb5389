"""Per-object grasp affordance fit: batched EM x restarts x sizes vs a Python loop vs scikit-learn.

One synthetic object with about 500 training samples (four grasp types: two girdles, two Watsons
related by a half turn, with hand-frame offsets), B = 1..10 components, 40 restarts, 20 EM steps:

* batched  - ``fit_pose_mixture``: all 400 (restart, size) problems in one tensor program, ICL;
* loop     - the same module, one restart at a time in Python (40 calls of ``run_em`` over the sizes);
* sklearn  - ``GaussianMixture`` on the positions alone, n_init=40, max_iter=20, for each of 1..10.

Each method runs ``--repeats`` times after a small warm-up fit; medians and minima are printed.

Run: ``python benchmarks/em_restarts.py [--threads N] [--repeats R]``.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
import warnings

import torch
from sklearn.exceptions import ConvergenceWarning
from sklearn.mixture import GaussianMixture

from graspnet_affordance.geometry import axis_angle_to_quat, quat_multiply, quat_rotate
from graspnet_affordance.mixtures import fit_pose_mixture, initial_mixtures, run_em, split_samples


def synthetic_object(n_per: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    s = 1 / math.sqrt(2)
    side = torch.tensor([s, 0, s, 0.0], dtype=torch.float64)
    flip = quat_multiply(side, torch.tensor([0, 0, 0, 1.0], dtype=torch.float64))
    kinds = [((0, 0, 0.12), (1.0, 0, 0, 0), (0, 0, 1.0)), ((0, 0, -0.05), (0, 1.0, 0, 0), (0, 0, 1.0)),
             ((0.08, 0, 0.03), side, None), ((0.08, 0, 0.03), flip, None)]  # fmt: skip
    P, Q = [], []
    for c, q0, axis in kinds:
        q0 = torch.as_tensor(q0, dtype=torch.float64)
        spread = torch.randn(n_per, 3, generator=generator, dtype=torch.float64) * 0.07  # about 7° per sample
        q = quat_multiply(q0, axis_angle_to_quat(spread))
        if axis is not None:
            th = torch.rand(n_per, 1, generator=generator, dtype=torch.float64) * 2 * math.pi
            q = quat_multiply(axis_angle_to_quat(th * torch.tensor(axis, dtype=torch.float64)), q)
        noise = 0.01 * torch.randn(n_per, 3, generator=generator, dtype=torch.float64)
        centre = torch.tensor(c, dtype=torch.float64) + noise
        P.append(centre - quat_rotate(q, torch.tensor([0, 0, 0.08], dtype=torch.float64).expand(n_per, 3)))
        Q.append(q)
    return torch.cat(P), torch.cat(Q)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3, help="runs of each method; the median is reported")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    warnings.simplefilter("ignore", ConvergenceWarning)  # max_iter=20 is the point of the comparison
    g = torch.Generator().manual_seed(0)
    p, q = synthetic_object(250, g)  # 1000 samples: 500 train, 250 validation, 250 test
    tr, va, te = split_samples(p.shape[0], g)
    B, R, steps = 10, 40, 20

    def batched():
        return fit_pose_mixture(p[tr], q[tr], p[va], q[va], B, R, steps, 5.0, torch.Generator().manual_seed(1),
                                p_test=p[te], q_test=q[te])  # fmt: skip

    def loop():
        gl = torch.Generator().manual_seed(1)
        for _ in range(R):
            run_em(p[tr], q[tr], initial_mixtures(p[tr], q[tr], 1, B, gl), steps)

    X = p[tr].numpy()

    def sk():
        for k in range(1, B + 1):
            GaussianMixture(k, covariance_type="full", n_init=R, max_iter=steps, tol=0.0, random_state=0).fit(X)

    fit_pose_mixture(p[tr][:50], q[tr][:50], p[va][:20], q[va][:20], 3, 2, 2)  # warm-up: thread pool, kernels
    times = {}
    for name, fn in (("batched", batched), ("loop", loop), ("sklearn", sk)):
        times[name] = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            out = fn()
            times[name].append(time.perf_counter() - t0)
            if name == "batched":
                fit = out
    k1 = fit.reselect(1.0)[1]
    med = {k: statistics.median(v) for k, v in times.items()}

    print(f"samples: train {len(tr)}, validation {len(va)}, test {len(te)}; B = 1..{B}, {R} restarts, {steps} steps, "
          f"torch threads {torch.get_num_threads()}")  # fmt: skip
    print(f"selected K: zeta=5 -> {fit.n_components} (families girdle={fit.model.girdle.tolist()}), zeta=1 -> {k1}; "
          f"test log-lik {fit.test_log_likelihood:.1f}")  # fmt: skip
    print(f"{'method':<44}{'median s':>10}{'min s':>8}{'vs batched':>12}   ({args.repeats} runs each)")
    rows = (("batched PoseMixture EM + ICL (pose)", "batched"), ("same module, Python loop over restarts", "loop"),
            ("sklearn GaussianMixture (positions only)", "sklearn"))  # fmt: skip
    for label, key in rows:
        print(f"{label:<44}{med[key]:>10.2f}{min(times[key]):>8.2f}{med[key] / med['batched']:>11.1f}x")


if __name__ == "__main__":
    main()
