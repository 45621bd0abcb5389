"""Categorisation's cost against the number of objects, exhaustive and with the pair screen (categorize.prune).

For each size (``data.synthetic.objects_per_category`` x 10 categories, poses only) the script runs the
CLI as a user would: proto-grasps once, then ``task=categorize`` from it exhaustively
(``categorize.prune=false``) and with ``categorize.prune=true``. Each job is its own process, so its peak
resident memory is its own (``os.wait4``). It records wall time (the categorize job alone; the proto-grasps
job separately), the alignment seconds, the pair directions aligned in full, peak memory, the adjusted Rand
index, and whether the pruned run has the exhaustive run's edges and categories. Runs are kept under
``--work`` and a finished run is not repeated (its figures are read back), so an interrupted measurement resumes.

    python benchmarks/categorize_scale.py --sizes 3 5 10 20 --work outputs/categorize_scale

Writes ``scale.json``, ``scale.csv`` and ``scale.png`` into ``--work``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from graspnet_affordance.categorize import EdgeRule, adjusted_rand_index, edge_weights


def run_job(args: list[str], run_dir: Path) -> dict:
    """One CLI job in its own process: wall seconds and peak resident memory (MiB), or the earlier record."""
    record = run_dir / "job.json"
    if record.is_file():
        return json.loads(record.read_text())
    run_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    with open(run_dir / "job.log", "w") as log:
        proc = subprocess.Popen([sys.executable, "-m", "graspnet_affordance.cli", *args, f"hydra.run.dir={run_dir}",
                                 "progress=false"], stdout=log, stderr=subprocess.STDOUT)
        _, status, usage = os.wait4(proc.pid, 0)
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"job failed ({run_dir / 'job.log'}): {' '.join(args)}")
    out = {"seconds": time.time() - t0, "peak_mib": usage.ru_maxrss / 1024.0}
    record.write_text(json.dumps(out))
    return out


def categories(run: Path) -> np.ndarray:
    with open(run / "categorize" / "categories.csv") as fh:
        return np.array([int(r["category"]) for r in csv.DictReader(fh)])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[3, 5, 10, 20], help="objects per category")
    ap.add_argument("--work", type=Path, default=Path("outputs/categorize_scale"))
    ap.add_argument("--no-exhaustive-above", type=int, default=10**9,
                    help="skip the exhaustive run above this many objects per category")
    args = ap.parse_args()
    rows = []
    for k in args.sizes:
        data = ["data.synthetic.views_per_type=0", f"data.synthetic.objects_per_category={k}"]
        pose = args.work / f"opc{k}" / "protograsps"
        proto = run_job(["task=protograsps", *data], pose)
        runs = {"pruned": ["categorize.prune=true"]}
        if k <= args.no_exhaustive_above:
            runs = {"exhaustive": ["categorize.prune=false"], **runs}
        found = {}
        for name, extra in runs.items():
            run = args.work / f"opc{k}" / name
            job = run_job(["task=categorize", *data, f"from_run={pose}", *extra], run)
            metrics = json.loads((run / "categorize" / "metrics.json").read_text())
            align = torch.load(run / "categorize" / "alignments.pt", weights_only=True)
            found[name] = (categories(run), edge_weights(align["L"], align["reference"], EdgeRule()) > 0)
            row = {"objects": metrics["objects"], "run": name, "categorize_seconds": round(job["seconds"], 1),
                   "align_seconds": round(metrics["align_seconds"], 1),
                   "protograsps_seconds": round(proto["seconds"], 1), "pairs_aligned": metrics["pairs_aligned"],
                   "pairs_pruned": metrics["pairs_pruned"], "peak_mib": round(job["peak_mib"]),
                   "ari": round(metrics["adjusted_rand_index"], 4), "categories": metrics["categories_found"]}
            rows.append(row)
            print(json.dumps(row), flush=True)
        if "exhaustive" in found:
            (ce, ee), (cp, ep) = found["exhaustive"], found["pruned"]
            iu = np.triu_indices(len(ce), 1)
            rows[-1].update(edges_exhaustive=int(ee.numpy()[iu].sum()), edges_pruned=int(ep.numpy()[iu].sum()),
                            edges_differing=int((ee != ep).numpy()[iu].sum()),
                            ari_pruned_vs_exhaustive=round(adjusted_rand_index(ce, cp), 4))
            print(json.dumps(rows[-1]), flush=True)
    args.work.mkdir(parents=True, exist_ok=True)
    (args.work / "scale.json").write_text(json.dumps(rows, indent=1))
    keys = sorted({k for r in rows for k in r}, key=lambda k: list(rows[-1]).index(k) if k in rows[-1] else 99)
    with open(args.work / "scale.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    figure(rows, args.work / "scale.png")


def figure(rows: list[dict], path: Path) -> None:
    from graspnet_affordance.plots import plt, save

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for name, style in (("exhaustive", "o-"), ("pruned", "s-")):
        part = [r for r in rows if r["run"] == name]
        if not part:
            continue
        n = [r["objects"] for r in part]
        axes[0].plot(n, [r["categorize_seconds"] / 60 for r in part], style, label=name)
        axes[1].plot(n, [r["pairs_aligned"] for r in part], style, label=name)
        axes[2].plot(n, [r["peak_mib"] / 1024 for r in part], style, label=name)
    axes[0].axhline(15, color="grey", lw=0.8, ls="--")
    for ax, ylabel in zip(axes, ("task=categorize wall time (min)", "pair directions aligned in full",
                                 "peak resident memory (GiB)"), strict=True):
        ax.set_xlabel("objects")
        ax.set_ylabel(ylabel)
        ax.legend()
        ax.grid(alpha=0.3)
    axes[1].set_yscale("log")
    fig.suptitle("Categorisation cost (10 categories, poses only; proto-grasps not included)")
    save(fig, path)


if __name__ == "__main__":
    main()
