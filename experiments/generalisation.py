"""Which category's models find which category's grasps (seed Figs. 8.33-8.57), and match-against-all
against match-within-class (Figs. 8.58-8.59), from evaluation runs' per-view records.

    python experiments/generalisation.py --all RUN_ALL [--within RUN_WITHIN] --out DIR

``RUN_ALL`` is a run evaluated with ``evaluate.match=all`` (every test view matched against every model;
e.g. a run's bank re-evaluated: ``task=pipeline 'task.stages=[evaluate]' evaluate.match=all``), ``RUN_WITHIN``
the same bank evaluated within each view's category (the default). From ``evaluate/images.csv``:

* the matrix of test-view category (rows) against the category of the model ranked first (columns): the views
  in each cell and the share of them whose top-1 match is correct by Algorithm 9 (the model's box and hand
  orientation against the view's own ground truth: a mug's handle model can be right on a watering can's);
* per category, top-1 precision matched against all against matched within the class.

Writes ``generalisation.json``, ``generalisation.md`` and ``generalisation.png`` into ``--out``. The
computation is :mod:`graspnet_affordance.evaluation.generalisation`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from graspnet_affordance.errors import UserError
from graspnet_affordance.evaluation.figures import generalisation_figure
from graspnet_affordance.evaluation.generalisation import (
    category_matrix,
    generalisation_markdown,
    require_match_all,
    top1_precision,
)
from graspnet_affordance.evaluation.runs import read_views
from graspnet_affordance.io import atomic_write_text


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--all", required=True, help="a run evaluated with evaluate.match=all")
    ap.add_argument("--within", help="the same bank evaluated within each view's category")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    try:
        require_match_all(Path(args.all))
        views = read_views(Path(args.all))
        within = top1_precision(read_views(Path(args.within))) if args.within else None
    except UserError as err:
        raise SystemExit(str(err)) from None
    m = category_matrix(views)
    against_all = top1_precision(views)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    record = {"matrix": m.record(), "top1_precision_against_all": against_all, "top1_precision_within": within}
    atomic_write_text(out / "generalisation.json", json.dumps(record, indent=1))
    text = generalisation_markdown(m, against_all, within)
    atomic_write_text(out / "generalisation.md", text)
    generalisation_figure(m, out / "generalisation.png")
    print(text)


if __name__ == "__main__":
    main()
