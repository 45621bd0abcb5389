"""Top-1 hypotheses pooled over the folds of a leave-one-object-out sweep.

    python experiments/pooled_top1.py SWEEP_DIR [SWEEP_DIR ...]

Per category: views whose top-1 hypothesis is correct / views with a hypothesis, summed over the folds'
``evaluate/metrics.json`` (``tp`` and ``tp + fp`` of ``top1``), one column per sweep directory
(:func:`graspnet_affordance.evaluation.summary.pooled_top1`).
"""

from __future__ import annotations

import sys
from pathlib import Path

from graspnet_affordance.evaluation.runs import read_fold_metrics
from graspnet_affordance.evaluation.summary import pooled_top1, pooled_top1_markdown


def main() -> None:
    sweeps = [Path(a) for a in sys.argv[1:]]
    if not sweeps:
        raise SystemExit(__doc__)
    tables = [pooled_top1(read_fold_metrics(s)) for s in sweeps]
    print("\n".join(pooled_top1_markdown([str(s) for s in sweeps], tables)))


if __name__ == "__main__":
    main()
