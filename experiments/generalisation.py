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

Writes ``generalisation.json``, ``generalisation.md`` and ``generalisation.png`` into ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
from pathlib import Path

import numpy as np

CORRECT = 0  # assessment.CORRECT


def read_views(run: Path) -> list[dict]:
    path = run / "evaluate" / "images.csv"
    if not path.is_file():
        raise SystemExit(f"{path}: not found (an evaluation run's directory?)")
    with open(path) as fh:
        return list(csv.DictReader(fh))


def matrix(views: list[dict]) -> dict:
    """Counts and correct top-1 matches per (view category, top-1 model category)."""
    rows = sorted({v["category"] for v in views})
    cols = sorted({v["top1_group"].split("/")[0] for v in views if v["top1_group"]} | set(rows))
    n = np.zeros((len(rows), len(cols)), int)
    ok = np.zeros_like(n)
    for v in views:
        if not v["top1_group"]:
            continue
        i, j = rows.index(v["category"]), cols.index(v["top1_group"].split("/")[0])
        n[i, j] += 1
        ok[i, j] += int(v["top1"]) == CORRECT
    return {"view_categories": rows, "model_categories": cols, "views": n.tolist(), "correct": ok.tolist()}


def precision(views: list[dict]) -> dict[str, float]:
    """Top-1 precision per category: correct / views with a match."""
    out = {}
    for cat in sorted({v["category"] for v in views}):
        matched = [v for v in views if v["category"] == cat and v["top1"] != ""]
        out[cat] = float(np.mean([int(v["top1"]) == CORRECT for v in matched])) if matched else float("nan")
    return out


def figure(m: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n, ok = np.array(m["views"]), np.array(m["correct"])
    share = np.where(n > 0, ok / np.maximum(n, 1), np.nan)
    fig, ax = plt.subplots(figsize=(1.0 + 0.6 * n.shape[1], 1.0 + 0.5 * n.shape[0]))
    im = ax.imshow(share, vmin=0, vmax=1, cmap="viridis")
    for i in range(n.shape[0]):
        for j in range(n.shape[1]):
            if n[i, j]:
                ax.text(j, i, f"{ok[i, j]}/{n[i, j]}", ha="center", va="center", fontsize=6,
                        color="white" if share[i, j] < 0.5 else "black")
    ax.set_xticks(range(n.shape[1]), [c.replace("_", " ") for c in m["model_categories"]], rotation=40, ha="right",
                  fontsize=7)
    ax.set_yticks(range(n.shape[0]), [c.replace("_", " ") for c in m["view_categories"]], fontsize=7)
    ax.set_xlabel("category of the top-1 model")
    ax.set_ylabel("category of the test view")
    ax.set_title("Matched against all models: correct top 1 / views", fontsize=8)
    fig.colorbar(im, ax=ax, label="share correct", shrink=0.8)
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=130)
    os.replace(tmp, path)
    plt.close(fig)


def markdown(m: dict, against_all: dict, within: dict | None) -> str:
    cols = m["model_categories"]
    lines = ["Views whose top-1 model is of each category (columns), correct / views:", "",
             "| view \\ model | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for i, r in enumerate(m["view_categories"]):
        cells = [f"{m['correct'][i][j]}/{m['views'][i][j]}" if m["views"][i][j] else "" for j in range(len(cols))]
        lines.append(f"| {r} | " + " | ".join(cells) + " |")
    lines += ["", "| category | top-1 precision, against all | within its class |", "|---|---|---|"]
    fmt = lambda v: "-" if v != v else f"{v:.2f}"  # noqa: E731
    for c, v in against_all.items():
        lines.append(f"| {c} | {fmt(v)} | {fmt(within.get(c, float('nan'))) if within else '-'} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--all", required=True, help="a run evaluated with evaluate.match=all")
    ap.add_argument("--within", help="the same bank evaluated within each view's category")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    run_all = Path(args.all)
    settings = json.loads((run_all / "evaluate" / "metrics.json").read_text())["settings"]["evaluate"]
    if settings.get("match") != "all":
        raise SystemExit(f"{run_all}: evaluated with evaluate.match={settings.get('match')}, not all")
    views = read_views(run_all)
    m = matrix(views)
    against_all = precision(views)
    within = precision(read_views(Path(args.within))) if args.within else None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    record = {"matrix": m, "top1_precision_against_all": against_all, "top1_precision_within": within}
    tmp = out / "generalisation.json.tmp"
    tmp.write_text(json.dumps(record, indent=1))
    os.replace(tmp, out / "generalisation.json")
    text = markdown(m, against_all, within)
    (out / "generalisation.md").write_text(text)
    figure(m, out / "generalisation.png")
    print(text)


if __name__ == "__main__":
    main()
