"""PAS codebook learning: blocked ``learn_codebook`` vs the same clustering on the whole N x N matrix.

The codebook of a category clusters every PAS of its training fragments (tens of thousands at 40 views
per grasp type). ``dense`` is the same algorithm (leader pass, 3 medoid rounds) written on the full
dissimilarity matrix, as ``learn_codebook`` was before it worked in blocks: kept here as the peer.
Each (method, N) runs in a fresh process, which reports its wall time and peak resident memory
(``ru_maxrss``, including the ~0.4 GB of the interpreter and torch); both must give the same types.

Descriptors: the PAS of drawn scenes (``pas_extraction.drawn_scene``), the first N of them.

Run: ``python benchmarks/codebook.py [--sizes 2000 5000 10000 20000] [--dense-max 10000]``.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from graspnet_affordance.vision.codebook import _medoids_from_cost, learn_codebook
from graspnet_affordance.vision.pas import extract_pas, pas_distance

THRESHOLD, MAX_TYPES = 1.0, 30  # the visual-learning defaults


def descriptors(n: int) -> tuple[torch.Tensor, torch.Tensor]:
    sys.path.insert(0, str(Path(__file__).parent))
    from pas_extraction import drawn_scene

    d, s, seed = [], [], 0
    while sum(len(x) for x in d) < n:
        c = extract_pas(drawn_scene(seed))
        d.append(c.pas.descriptor)
        s.append(c.pas.strength)
        seed += 1
    return torch.tensor(np.concatenate(d)[:n]), torch.tensor(np.concatenate(s)[:n])


def dense_codebook(d: torch.Tensor, strength: torch.Tensor, threshold: float, max_types: int, iterations: int = 3):
    """The clustering of ``learn_codebook`` on the whole (N, N) matrix: (medoid, size) of the kept types."""
    n = d.shape[0]
    order = torch.sort(-strength, stable=True).indices
    dist = pas_distance(d, d)
    close = dist < threshold
    labels, taken, leaders = torch.full((n,), -1), torch.zeros(n, dtype=torch.bool), []
    while not bool(taken.all()):
        i = int(order[~taken[order]][0])
        members = close[i] & ~taken
        members[i] = True
        labels[members] = len(leaders)
        taken |= members
        leaders.append(i)
    k = len(leaders)
    medoid = torch.tensor(leaders)
    for _ in range(iterations):
        nearest, lab = dist[:, medoid].min(1)
        labels = torch.where(nearest < threshold, lab, torch.full_like(lab, -1))
        labels[medoid] = torch.arange(k)
        same = (labels[:, None] == labels[None]) & (labels[:, None] >= 0)
        medoid = _medoids_from_cost(torch.where(same, dist, torch.zeros_like(dist)).sum(1), labels, k)
    size = torch.bincount(labels[labels >= 0], minlength=k)
    keep = torch.nonzero(size >= 2).flatten()
    keep = keep[torch.sort(-size[keep], stable=True).indices][:max_types]
    return medoid[keep], size[keep]


def child(method: str, n: int) -> None:
    torch.set_num_threads(1)
    d, s = descriptors(n)
    t = time.perf_counter()
    if method == "blocked":
        book = learn_codebook(d, s, threshold=THRESHOLD, max_types=MAX_TYPES)
        medoid, size = book.medoid, book.size
    else:
        medoid, size = dense_codebook(d, s, THRESHOLD, MAX_TYPES)
    seconds = time.perf_counter() - t
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # KiB -> GiB
    print(json.dumps({"seconds": seconds, "peak_gib": peak, "medoid": medoid.tolist(), "size": size.tolist()}))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[2000, 5000, 10000, 20000])
    ap.add_argument("--dense-max", type=int, default=10000, help="largest N for the dense peer (memory)")
    ap.add_argument("--child", nargs=2, metavar=("METHOD", "N"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child(args.child[0], int(args.child[1]))
    print(f"threshold {THRESHOLD}, max_types {MAX_TYPES}, 1 torch thread, one process per run")
    print("| N | blocked s | blocked peak GiB | dense s | dense peak GiB | dense / blocked time | same types |")
    print("|---|---|---|---|---|---|---|")
    for n in args.sizes:
        res = {}
        for method in ("blocked", "dense") if n <= args.dense_max else ("blocked",):
            out = subprocess.run([sys.executable, __file__, "--child", method, str(n)], capture_output=True, text=True)
            res[method] = json.loads(out.stdout.strip().splitlines()[-1]) if out.returncode == 0 else None
        b, dn = res["blocked"], res.get("dense")
        if dn:
            same = dn["medoid"] == b["medoid"] and dn["size"] == b["size"]
            print(f"| {n} | {b['seconds']:.2f} | {b['peak_gib']:.2f} | {dn['seconds']:.2f} | {dn['peak_gib']:.2f} | "
                  f"{dn['seconds'] / b['seconds']:.2f} | {same} |")
        else:
            print(f"| {n} | {b['seconds']:.2f} | {b['peak_gib']:.2f} | - | - | - | - |")


if __name__ == "__main__":
    main()
