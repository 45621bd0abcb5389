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
matching time per stereo pair. The table comes from :mod:`graspnet_affordance.evaluation.variants`.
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

from graspnet_affordance.evaluation.figures import variants_figure
from graspnet_affordance.evaluation.variants import SEED_TABLE, finished, variant_run, variant_table, variants_markdown
from graspnet_affordance.io import atomic_write_text


def _cli(args: list[str], log: Path) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    with open(log, "w") as fh:
        done = subprocess.run([sys.executable, "-m", "graspnet_affordance.cli", *args], stdout=fh,
                              stderr=subprocess.STDOUT, env=env)
    if done.returncode:
        raise RuntimeError(f"{' '.join(args)} failed (exit {done.returncode}); see {log}")


def run_fold(data: str, out: Path, hyp: str, fold: int, extra: list[str]) -> None:
    """Learn and evaluate with ``hyp`` seeds and independent stereo, then evaluate the same bank jointly."""
    base = [f"data.root={data}", "data=directory", "progress=false", f"data.test_object={fold}",
            f"visual_learning.detection.hypotheses={hyp}", *extra]
    learned = variant_run(out, hyp, "independent", fold)
    if not finished(learned):
        learned.mkdir(parents=True, exist_ok=True)
        _cli(["task=pipeline", "task.stages=[visual_learning,evaluate]", *base, f"hydra.run.dir={learned}"],
             learned / "job.out")
    joint = variant_run(out, hyp, "joint", fold)
    if not finished(joint):
        if (joint / "visual_learning").exists():
            shutil.rmtree(joint / "visual_learning")
        joint.mkdir(parents=True, exist_ok=True)
        shutil.copytree(learned / "visual_learning", joint / "visual_learning", copy_function=os.link)
        _cli(["task=pipeline", "task.stages=[evaluate]", *base, "evaluate.proposer.stereo=joint",
              f"hydra.run.dir={joint}"], joint / "job.out")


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
    table = variant_table(out, args.folds)
    atomic_write_text(out / "table71.json", json.dumps({"variants": table, "seed_table_7_1": SEED_TABLE}, indent=1))
    atomic_write_text(out / "table71.md", variants_markdown(table))
    variants_figure(table, out / "table71.png")
    print(variants_markdown(table))


if __name__ == "__main__":
    main()
