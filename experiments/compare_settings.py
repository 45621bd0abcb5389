"""Two settings of the visual stages compared on the same folds: is B's top 1 better than A's?

    python experiments/compare_settings.py --a RUN_A0 RUN_A1 ... --b RUN_B0 RUN_B1 ... --out OUT

``--a`` and ``--b`` are evaluation run directories (``<run>/evaluate/images.csv``), one per fold, in the same
fold order: the k-th run of each must have evaluated the same test views (checked by ``sample_id``). Used for
Table 8.1's rows (the seed's parameter value against this project's), e.g. the codebook threshold:

    for f in 0 1 2 3 4; do graspnet-affordance task=pipeline 'task.stages=[visual_learning,evaluate]' \\
        data=directory data.root=DATASET data.test_object=$f \\
        visual_learning.learning.codebook_threshold=4.0 hydra.run.dir=outputs/cb4/$f; done

Writes ``OUT/compare.json`` and ``OUT/compare.md`` and prints the latter:

* per category, pooled over the folds: views whose top 1 is correct / views with a top 1, for A and B, and the
  mean over the folds of the top-1 precision (the README's measure);
* per view, paired: the views only A gets right against those only B gets right, with the exact two-sided
  McNemar test (a binomial test of one count given their sum), pooled and per category;
* per category-fold, paired: B's top-1 precision minus A's, over the category-folds where both have a
  top 1, with a two-sided paired t-test.

The computation is :func:`graspnet_affordance.evaluation.compare.compare_runs`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from graspnet_affordance.errors import UserError
from graspnet_affordance.evaluation.compare import compare_markdown, compare_runs
from graspnet_affordance.io import atomic_write_json, atomic_write_text


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--a", nargs="+", type=Path, required=True, help="evaluation runs of setting A, one per fold")
    ap.add_argument("--b", nargs="+", type=Path, required=True, help="evaluation runs of setting B, same folds")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    try:
        res = compare_runs(args.a, args.b)
    except UserError as err:
        raise SystemExit(str(err)) from None
    args.out.mkdir(parents=True, exist_ok=True)
    text = compare_markdown(res)
    atomic_write_json(args.out / "compare.json", res)
    atomic_write_text(args.out / "compare.md", text)
    print(text)


if __name__ == "__main__":
    main()
