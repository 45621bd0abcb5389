"""Aspect clustering of the default synthetic data set: torch batched mean shift vs scikit-learn.

    python benchmarks/mean_shift.py [--threads 1]

Every sample of the default spec (10 categories x 5 objects, 120 samples per grasp type) is
put on the aspect sphere of its object's canonical frame; each (category, grasp type) group is
clustered: 6-D (direction, X direction) for unidirectional types, 1-D latitude for symmetric
ones. scikit-learn's MeanShift (flat kernel, one group after another) is the reference; the
torch version runs all groups of a kind in one batched call, with the flat kernel (for the
agreement check) and with the seed's Gaussian kernel.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from sklearn.cluster import MeanShift
from sklearn.metrics import adjusted_rand_score

from graspnet_affordance.synthetic.generator import SyntheticSpec, generate
from graspnet_affordance.vision.aspects import aspect_vectors, camera_in_object, latitude, mean_shift, pad_groups

BW = {False: 0.45, True: 0.26}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    d = generate(SyntheticSpec())
    objs = d.meta["synthetic"]["objects"]
    fp = torch.tensor([objs[o]["sensor_in_canonical"]["p"] for o in d.object_id], dtype=torch.float64)
    fq = torch.tensor([objs[o]["sensor_in_canonical"]["q"] for o in d.object_id], dtype=torch.float64)
    gmeta = [objs[o]["grasp_types"][g] for o, g in zip(d.object_id, d.grasp_label, strict=True)]
    sym = np.array([g["symmetric"] for g in gmeta])
    axis = torch.tensor([g.get("axis", [0.0, 0.0, 1.0]) for g in gmeta], dtype=torch.float64)
    direction, xdir = camera_in_object(torch.tensor(d.obj_p), torch.tensor(d.obj_q), fp, fq, centre=fp)
    _, group = np.unique(np.char.add(np.char.add(d.category, "/"), d.grasp_label), return_inverse=True)
    print(f"{len(d)} samples, {group.max() + 1} groups ({int(sym.sum())} samples of symmetric types)")
    print(f"{'kind':15s} {'groups':>6s} {'sklearn s':>9s} {'torch flat s':>12s} {'ratio':>6s} {'torch gauss s':>13s} "
          f"{'ARI min':>7s} {'ARI mean':>8s} {'clusters sk/flat/gauss':>22s}")
    for s in (False, True):
        sel = np.flatnonzero(sym == s)
        feats = latitude(direction[sel], axis[sel]) if s else aspect_vectors(direction[sel], xdir[sel])
        ids, row, col, mask = pad_groups(torch.as_tensor(group[sel]))
        padded = torch.zeros(*mask.shape, feats.shape[-1], dtype=feats.dtype)
        padded[row, col] = feats
        t0 = time.perf_counter()
        sk = {}
        for g in range(len(ids)):
            X = padded[g, mask[g]].numpy()
            sk[g] = MeanShift(bandwidth=BW[s]).fit(X).labels_
        t_sk = time.perf_counter() - t0
        t0 = time.perf_counter()
        flat = mean_shift(padded, BW[s], mask, kernel="flat")
        t_flat = time.perf_counter() - t0
        t0 = time.perf_counter()
        gauss = mean_shift(padded, BW[s], mask, kernel="gaussian")
        t_gauss = time.perf_counter() - t0
        ari = [adjusted_rand_score(sk[g], flat.labels[g, mask[g]].numpy()) for g in range(len(ids))]
        n_sk = sum(len(np.unique(v)) for v in sk.values())
        counts = f"{n_sk}/{int(flat.n_clusters.sum())}/{int(gauss.n_clusters.sum())}"
        kind = "symmetric 1-D" if s else "unidir. 6-D"
        print(f"{kind:15s} {len(ids):6d} {t_sk:9.2f} {t_flat:12.2f} {t_sk / t_flat:6.1f} {t_gauss:13.2f} "
              f"{min(ari):7.3f} {np.mean(ari):8.3f} {counts:>22s}")


if __name__ == "__main__":
    main()
