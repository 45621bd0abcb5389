"""Seconds per stereo pair of ``GraspProposer.propose`` on a fold's test views: within the view's category and for a
robot that does not know it (the whole kept bank against the view).

    python benchmarks/propose_views.py RUN_DIR --data DATASET [--views 60] [--threads 2] [--out FILE.json]

RUN_DIR: a leave-one-object-out run with a finished ``visual_learning`` stage. ``--views`` of the imaged views of
the fold's test objects, spread evenly over them;
each timed once per mode after one warm-up call, from the RGB images and their background images to the ranked
hypotheses (PAS extraction, matching, triangulation, packaging), as a robot calls it. Prints one line per view
and the median and worst case per mode; ``--out`` writes them as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch

from graspnet_affordance.data.format import read_dataset
from graspnet_affordance.data.images import read_view
from graspnet_affordance.proposer import GraspProposer


def test_rows(run: Path, d) -> np.ndarray:
    """The imaged views of the run's test objects, in the data set's order."""
    split = json.loads((run / "visual_learning" / "bank.json").read_text())["split"]
    test = {o for s in split.values() for o in s["test"]}
    return np.flatnonzero((d.images["img_obj_left"] != "") & np.isin(d.object_id, list(test)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--views", type=int, default=60)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    d = read_dataset(args.data)
    prop = GraspProposer.from_run(args.run_dir, camera=d.camera)
    rows = test_rows(args.run_dir, d)
    pick = rows[np.linspace(0, len(rows) - 1, min(args.views, len(rows))).round().astype(int)]
    print(f"{len(prop)} kept models of {len(prop.categories)} categories; {len(pick)} of {len(rows)} test views; "
          f"{args.threads} threads; load average before: {os.getloadavg()[0]:.1f}")
    times: dict[str, list[float]] = {"within": [], "any": []}
    print("| row | sample | within s | hypotheses | any category s | hypotheses |\n|---|---|---|---|---|---|")
    for k, r in enumerate(pick.tolist()):
        img = [read_view(d, f"img_{kind}_{s}", r) for kind in ("obj", "bg") for s in ("left", "right")]
        cells = []
        for mode, cat in (("within", str(d.category[r])), ("any", None)):
            if k == 0:  # warm-up
                prop.propose(*img, category=cat)
            t = time.perf_counter()
            hyps = prop.propose(*img, category=cat) if cat is None or cat in prop.categories else []
            times[mode].append(time.perf_counter() - t)
            cells += [f"{times[mode][-1]:.2f}", str(len(hyps))]
        print(f"| {r} | {d.sample_id[r]} | " + " | ".join(cells) + " |", flush=True)
    out = {m: {"views": len(v), "median_s": float(np.median(v)), "max_s": float(np.max(v)),
               "mean_s": float(np.mean(v)), "under_2s": int((np.asarray(v) < 2).sum())} for m, v in times.items()}
    out["load_average_after"] = os.getloadavg()[0]
    for m in ("within", "any"):
        print(f"{m}: median {out[m]['median_s']:.2f} s, worst {out[m]['max_s']:.2f} s, under 2 s "
              f"{out[m]['under_2s']} of {out[m]['views']}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.out.with_suffix(".tmp")
        tmp.write_text(json.dumps({"run": str(args.run_dir), "threads": args.threads, "seconds": times, **out},
                                  indent=1))
        os.replace(tmp, args.out)


if __name__ == "__main__":
    main()
