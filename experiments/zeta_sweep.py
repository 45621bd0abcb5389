"""ICL punishment factor sensitivity: share of objects whose selected component count equals
their number of demonstrated grasp types, as a function of zeta, on two data sets:

* the synthetic default (10 categories x 5 objects, the generator's grasp types), and
* a planted set of a different shape: mixtures drawn at random (1 to 6 components, random
  families, spreads and weights, other sample counts) and sampled by PoseMixture.sample_poses.

Each object is fitted once (EM x restarts x 1..B on the 2:1:1 split of its training folds);
ICL is then re-evaluated for every zeta without refitting (PoseMixtureFit.reselect).

    python experiments/zeta_sweep.py [--objects N] [--out docs/figures/zeta_sweep.png]
"""

from __future__ import annotations

import argparse
import json
import time
import zlib

import numpy as np
import torch

from graspnet_affordance import geometry as G
from graspnet_affordance.data.datamodule import GraspDataModule
from graspnet_affordance.mixtures import PoseMixture, fit_pose_mixture
from graspnet_affordance.synthetic.generator import SyntheticSpec, load_or_generate

ZETAS = [0.25, 0.5, 1, 1.5, 2, 3, 4, 5, 7, 10, 13]


def planted_objects(n_objects: int, seed: int = 1):
    """Random mixtures with well-separated components, sampled; returns [(p, q, n_types), ...]."""
    g = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_objects):
        K = int(rng.integers(1, 7))
        girdle = torch.as_tensor(rng.random(K) < 0.4)
        axes = torch.linalg.qr(torch.randn(K, 4, 2, generator=g, dtype=torch.float64)).Q
        kappa = torch.as_tensor(rng.uniform(40, 150, K))  # ~5 to 9 degrees of spread
        mean = torch.as_tensor(rng.normal(0, 0.08, (K, 3)))
        sd = rng.uniform(0.005, 0.02, (K, 3))
        scale_tril = torch.diag_embed(torch.as_tensor(sd))
        offset = torch.as_tensor(rng.normal(0, 0.05, (K, 3)))
        w = rng.dirichlet(np.full(K, 5.0))
        m = PoseMixture(torch.as_tensor(np.log(w)), mean, scale_tril, offset, girdle, axes, kappa)
        n = int(rng.integers(60, 121)) * K  # 60 to 120 samples per type
        p, q = m.sample_poses(n, generator=g)
        out.append((p, G.quat_normalize(q), K))
    return out


def split(n, key, seed=0):
    rng = np.random.default_rng([seed, zlib.crc32(key.encode())])
    perm = rng.permutation(n)
    train = perm[: int(0.9 * n)]  # 9 of 10 folds
    a, b = len(train) // 2, len(train) // 2 + len(train) // 4
    return train[:a], train[a:b], train[b:]


def fit_all(objects, restarts, label):
    fits = []
    t0 = time.perf_counter()
    for i, (name, p, q, k) in enumerate(objects):
        a, b, c = split(len(p), name)
        g = torch.Generator().manual_seed(zlib.crc32(name.encode()))
        fit = fit_pose_mixture(p[a], q[a], p[b], q[b], restarts=restarts, generator=g, p_test=p[c], q_test=q[c])
        fits.append((name, fit, k))
        print(f"  [{label}] {i + 1}/{len(objects)} {name}: {fit.n_components} components (truth {k})", flush=True)
    print(f"  [{label}] {len(objects)} objects fitted in {time.perf_counter() - t0:.1f} s")
    return fits


def shares(fits, penalty_n="validation"):
    return [float(np.mean([f.reselect(z, penalty_n)[1] == k for _, f, k in fits])) for z in ZETAS]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--restarts", type=int, default=40)
    ap.add_argument("--planted", type=int, default=50)
    ap.add_argument("--out", default="docs/figures/zeta_sweep.png")
    args = ap.parse_args()
    torch.set_default_dtype(torch.float64)

    data = load_or_generate(SyntheticSpec(views_per_type=0))
    dm = GraspDataModule(lambda: data)
    dm.setup()
    synth = [(o.object_id, o.p, o.q, len(set(o.labels))) for o in dm.objects]
    planted = [(f"planted_{i}", p, q, k) for i, (p, q, k) in enumerate(planted_objects(args.planted))]
    results = {}
    for label, objs in (("synthetic default", synth), ("planted mixtures", planted)):
        fits = fit_all(objs, args.restarts, label)
        results[label] = {"validation": shares(fits, "validation"), "train": shares(fits, "train")}
        # Objects whose count differs, as [selected, true], at the project default and the seed's value.
        for z in (1.0, 5.0):
            results[label][f"wrong_at_zeta_{z:g}"] = {
                n: [f.reselect(z)[1], k] for n, f, k in fits if f.reselect(z)[1] != k}
    print("\nshare of objects with #components == #grasp types")
    print("zeta      " + " ".join(f"{z:>6}" for z in ZETAS))
    for label, r in results.items():
        for pen in ("validation", "train"):
            print(f"{label[:9]:9} N={pen[:5]:5} " + " ".join(f"{v:6.2f}" for v in r[pen]))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    for label, r in results.items():
        for pen, style in (("validation", "-o"), ("train", "--s")):
            ax.plot(ZETAS, r[pen], style, label=f"{label}, log N of {pen}")
    ax.set_xscale("log")
    ax.set_xlabel("ICL punishment factor ζ")
    ax.set_ylabel("share with K = #grasp types")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    with open(args.out.replace(".png", ".json"), "w") as fh:
        json.dump({"zetas": ZETAS, **results}, fh, indent=1)
    for label, r in results.items():
        for z in ("1", "5"):
            print(f"{label}, zeta={z}: differ {r[f'wrong_at_zeta_{z}']}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
