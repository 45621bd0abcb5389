"""How the edge threshold separates categories, for each normalisation of the similarity.

Reads finished categorize jobs (a Hydra multirun directory, or single run directories):
each job's ``categorize/similarity.csv`` (raw L) and its data set and split, and
reclusters from the same L for a range of thresholds (HCS only, no new alignment):

* ``raw``: the seed's m_ij = max(s_ij, 0) / max(s_ii, s_jj) on L itself, edge if s_ij > t;
* ``relative``: the same on L minus the data object's reference log-density (one Gaussian
  on its positions, uniform orientation), so t = 0 means "better than a structureless blob";
* ``gap``: exp(s_ij - max(s_ii, s_jj)), edge if the gap is under tau nats per sample.

Plots the adjusted Rand index against the threshold (mean and range over the jobs) and
writes the numbers next to it:

    python experiments/threshold_sensitivity.py outputs/cv/train9 --out docs/figures/threshold_sensitivity.png
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np
import torch
import yaml

from graspnet_affordance.categorize import pad_samples, reference_log_density, relative_log_likelihood
from graspnet_affordance.categorize.similarity import similarity_matrix, threshold_sweep
from graspnet_affordance.data.datamodule import GraspDataModule
from graspnet_affordance.data.format import read_dataset

GRIDS = {
    "raw": np.linspace(-20.0, 20.0, 41),
    "relative": np.linspace(-10.0, 10.0, 41),
    "gap": np.linspace(0.25, 10.0, 40),
}


def load_job(job: Path) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """(objects, L (n, n), reference (n,), true category index (n,)) of one finished job."""
    with open(job / "categorize" / "similarity.csv") as f:
        rows = list(csv.reader(f))
    objects = rows[0][1:]
    L = np.array([[float(x) for x in r[1:]] for r in rows[1:]])
    cfg = yaml.safe_load((job / ".hydra" / "config.yaml").read_text())["data"]
    ds = read_dataset(job / "dataset", check_images=False)
    dm = GraspDataModule(lambda: ds, fold=cfg["fold"], n_train_folds=cfg["n_train_folds"], n_folds=cfg["n_folds"],
                         split_seed=cfg["split_seed"])
    dm.setup()
    by_id = {o.object_id: o for o in dm.objects}
    parts = [by_id[o].part("em_train") for o in objects]
    p, _, mask = pad_samples([a for a, _ in parts], [b for _, b in parts])
    reference = reference_log_density(p.double(), mask).numpy()
    cats = [by_id[o].category for o in objects]
    names = sorted(set(cats))
    return objects, L, reference, np.array([names.index(c) for c in cats])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+", type=Path, help="multirun directories or run directories")
    ap.add_argument("--out", type=Path, default=Path("docs/figures/threshold_sensitivity.png"))
    args = ap.parse_args()
    jobs = []
    for r in args.runs:
        jobs += [r] if (r / "categorize" / "similarity.csv").is_file() else sorted(
            j for j in r.iterdir() if (j / "categorize" / "similarity.csv").is_file())
    if not jobs:
        raise SystemExit(f"no categorize/similarity.csv under {args.runs}")
    results: dict[str, list[list[float]]] = {k: [] for k in GRIDS}
    for job in jobs:
        _, L, ref, truth = load_job(job)
        Lt = torch.from_numpy(L)
        raw = similarity_matrix(Lt)
        s = {"raw": raw, "relative": similarity_matrix(relative_log_likelihood(Lt, torch.from_numpy(ref))), "gap": raw}
        for k, grid in GRIDS.items():
            rows = threshold_sweep(s[k], grid, truth, mode="gap" if k == "gap" else "seed")
            results[k].append([r["ari"] for r in rows])
        at0 = {k: results[k][-1][int(np.argmin(np.abs(GRIDS[k])))] for k in ("raw", "relative")}
        print(f"{job}: ARI raw@0 {at0['raw']:.3f}, relative@0 {at0['relative']:.3f}")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6), sharey=True)
    titles = {"raw": "raw L (seed), edge if s > t [nats/sample]",
              "relative": "L - reference, edge if s > t [nats/sample]",
              "gap": "gap, edge if s_ii - s_ij < tau [nats/sample]"}  # fmt: skip
    summary = {"jobs": [str(j) for j in jobs]}
    for ax, (k, grid) in zip(axes, GRIDS.items(), strict=True):
        a = np.array(results[k])
        ax.plot(grid, a.mean(0), "o-", ms=3, label="mean over jobs")
        ax.fill_between(grid, a.min(0), a.max(0), alpha=0.25, label="min to max")
        ax.set_title(titles[k], fontsize=9)
        ax.set_xlabel("threshold")
        ax.grid(alpha=0.3)
        summary[k] = {"thresholds": grid.tolist(), "ari_mean": a.mean(0).tolist(), "ari_min": a.min(0).tolist()}
    axes[0].set_ylabel("adjusted Rand index")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"categorisation vs edge threshold ({len(jobs)} jobs)")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    args.out.with_suffix(".json").write_text(json.dumps(summary, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
