"""Table 7.1 on a data set: the four detectors (Hough or sliding-window seeds x independent or joint stereo).

For every leave-one-object-out fold, a bank is learned with each kind of seed (``visual_learning.detection.
hypotheses=hough|window``: step II chooses its thresholds under the seeds it will be matched with) and
evaluated on the held-out objects' views with independent stereo matching; the same bank is then
evaluated again with joint stereo matching (``evaluate.proposer.stereo=joint``, the bank's directory
hard-linked into the joint run). Runs already finished are kept (the script resumes).

    python experiments/detector_variants.py --data DATASET --out outputs/table71 --folds 0 1 2 3 4 --jobs 2

``DATASET`` is the ``dataset/`` directory of a run of the main job. Writes ``table71.json``, ``table71.md``
and ``table71.png`` into ``--out``: per variant the share of test views whose top-1 match is correct by
Algorithm 9, the top-1 precision per category (mean and std over the folds with a match) and the
matching time per stereo pair.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

VARIANTS = [("hough", "independent"), ("hough", "joint"), ("window", "independent"), ("window", "joint")]
SEED_TABLE = {  # seed Table 7.1, single / stereo, share of correct matches on 82 images of novel mugs
    "hough": {"mug": (0.78, 0.80), "handle": (0.28, 0.22), "top": (0.11, 0.24)},
    "window": {"mug": (0.73, 0.76), "handle": (0.40, 0.70), "top": (0.48, 0.74)},
}


def _name(h: str, s: str) -> str:
    return f"{h}_{s}"


def _cli(args: list[str], log: Path) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    with open(log, "w") as fh:
        done = subprocess.run([sys.executable, "-m", "graspnet_affordance.cli", *args], stdout=fh,
                              stderr=subprocess.STDOUT, env=env)
    if done.returncode:
        raise RuntimeError(f"{' '.join(args)} failed (exit {done.returncode}); see {log}")


def _finished(run: Path) -> bool:
    return (run / "evaluate" / "done.json").is_file()


def run_fold(data: str, out: Path, hyp: str, fold: int, extra: list[str]) -> None:
    """Learn and evaluate with ``hyp`` seeds and independent stereo, then evaluate the same bank jointly."""
    base = [f"data.root={data}", "data=directory", "progress=false", f"data.test_object={fold}",
            f"visual_learning.detection.hypotheses={hyp}", *extra]
    learned = out / _name(hyp, "independent") / str(fold)
    if not _finished(learned):
        learned.mkdir(parents=True, exist_ok=True)
        _cli(["task=pipeline", "task.stages=[visual_learning,evaluate]", *base, f"hydra.run.dir={learned}"],
             learned / "job.out")
    joint = out / _name(hyp, "joint") / str(fold)
    if not _finished(joint):
        if (joint / "visual_learning").exists():
            shutil.rmtree(joint / "visual_learning")
        joint.mkdir(parents=True, exist_ok=True)
        shutil.copytree(learned / "visual_learning", joint / "visual_learning", copy_function=os.link)
        _cli(["task=pipeline", "task.stages=[evaluate]", *base, "evaluate.proposer.stereo=joint",
              f"hydra.run.dir={joint}"], joint / "job.out")


def gather(out: Path, folds: list[int]) -> dict:
    """Per variant: share of views with a correct top 1, top-1 precision per category, seconds per stereo pair."""
    table = {}
    for h, s in VARIANTS:
        runs = [out / _name(h, s) / str(f) for f in folds if _finished(out / _name(h, s) / str(f))]
        if not runs:
            continue
        metrics = [json.loads((r / "evaluate" / "metrics.json").read_text()) for r in runs]
        tp = sum(c["top1"]["tp"] for m in metrics for c in m["categories"].values())
        views = sum(c["top1"]["images"] for m in metrics for c in m["categories"].values())
        per_cat: dict = {}
        for m in metrics:
            for cat, c in m["categories"].items():
                if c["top1"]["tp"] + c["top1"]["fp"]:
                    per_cat.setdefault(cat, []).append(c["top1"]["precision"])
        table[_name(h, s)] = {
            "folds": [int(r.name) for r in runs], "views": views, "top1_correct": tp,
            "share_correct_top1": tp / views if views else float("nan"),
            "precision_top1": {c: {"mean": float(np.mean(v)), "std": float(np.std(v)), "folds": len(v)}
                               for c, v in sorted(per_cat.items())},
            "seconds_per_stereo_pair": float(np.mean([m["seconds_per_view"] for m in metrics])),
        }
    return table


def markdown(table: dict) -> str:
    cats = sorted({c for v in table.values() for c in v["precision_top1"]})
    lines = ["| variant | folds | views | top 1 correct (share of views) | s per stereo pair | "
             + " | ".join(cats) + " |", "|---" * (5 + len(cats)) + "|"]
    for name, v in table.items():
        cells = [f"{v['precision_top1'][c]['mean']:.2f} ± {v['precision_top1'][c]['std']:.2f}"
                 if c in v["precision_top1"] else "-" for c in cats]
        lines.append(f"| {name.replace('_', ', ')} | {len(v['folds'])} | {v['views']} | {v['top1_correct']} "
                     f"({v['share_correct_top1']:.3f}) | {v['seconds_per_stereo_pair']:.2f} | " + " | ".join(cells)
                     + " |")
    return "\n".join(lines) + "\n"


def figure(table: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cats = sorted({c for v in table.values() for c in v["precision_top1"]})
    fig, ax = plt.subplots(figsize=(max(6.0, 0.9 * len(cats) + 2), 3.6))
    width = 0.8 / max(len(table), 1)
    for k, (name, v) in enumerate(table.items()):
        mean = [v["precision_top1"].get(c, {}).get("mean", np.nan) for c in cats]
        std = [v["precision_top1"].get(c, {}).get("std", 0.0) for c in cats]
        ax.bar(np.arange(len(cats)) + (k - (len(table) - 1) / 2) * width, mean, width, yerr=std, capsize=2,
               label=f"{name.replace('_', ', ')} ({v['share_correct_top1']:.2f} of views)")
    ax.set_xticks(np.arange(len(cats)), [c.replace("_", " ") for c in cats], rotation=30, ha="right")
    ax.set_ylabel("top-1 precision")
    ax.set_title("Detector variants (seed Table 7.1), mean ± std over the folds")
    ax.legend(fontsize=7)
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=120)
    os.replace(tmp, path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="a data set directory (format v1) with images")
    ap.add_argument("--out", required=True)
    ap.add_argument("--folds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--jobs", type=int, default=2, help="folds run at a time")
    ap.add_argument("--hypotheses", nargs="+", default=["hough", "window"], choices=["hough", "window"])
    ap.add_argument("overrides", nargs="*", help="extra Hydra overrides for every run (e.g. evaluate.max_images=8)")
    args = ap.parse_args(argv)
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(h, f) for f in args.folds for h in args.hypotheses]
    with ThreadPoolExecutor(max(1, args.jobs)) as pool:
        for done in [pool.submit(run_fold, str(Path(args.data).resolve()), out, h, f, args.overrides)
                     for h, f in jobs]:
            done.result()
    table = gather(out, args.folds)
    tmp = out / "table71.json.tmp"
    tmp.write_text(json.dumps({"variants": table, "seed_table_7_1": SEED_TABLE}, indent=1))
    os.replace(tmp, out / "table71.json")
    (out / "table71.md").write_text(markdown(table))
    figure(table, out / "table71.png")
    print(markdown(table))


if __name__ == "__main__":
    main()
