"""Categorisation on a panel of harder generated data sets, for every edge rule (docs/categorize.md).

The default data set cannot tell edge rules apart (every rule gives ARI 1.000 there). The panel's
data sets are generated with the options that make categorisation hard (``data.synthetic.*``):
nested categories (jar's grasp types are a subset of jug's, mug's of jug's), categories that share
one grasp type (mug and kettle: the top), sizes beyond the alignment's scale range, 30 demonstrations
per type, more pose noise, more objects per category. Each is categorised once by the CLI
(``task=categorize``, poses only, fold 0, 9 training folds); every edge rule then reclusters the same
L (HCS only), so the rules compare on identical alignments:

    python experiments/categorize_panel.py --out outputs/panel            # runs what is not finished yet
    python experiments/categorize_panel.py --out outputs/panel --default outputs/DATE/TIME

``--default`` adds a finished run on the default data set as a row (``--sets default`` generates and
runs one instead). Prints a Markdown table (ARI per data set and rule) and writes ``panel.json`` and
``panel.png`` (ARI against the ratio threshold).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from graspnet_affordance.artefacts import load_torch
from graspnet_affordance.categorize import (
    EdgeRule,
    adjusted_rand_index,
    edge_weights,
    modified_hcs,
    pad_samples,
    rand_index,
    reference_log_density,
)
from graspnet_affordance.data.datamodule import GraspDataModule
from graspnet_affordance.data.format import read_dataset
from graspnet_affordance.io import atomic_write_json

PANEL = {
    # The default data set itself (no options): Fig. 6.17's own curve beside the harder sets.
    "default": {},
    "nested": {"categories": "[jar,jug,mug,glass,bowl]", "seed": 11},
    "shared": {"categories": "[mug,kettle,spatula,hammer,ball,jar]", "seed": 12},
    "sizes": {"categories": "[jar,jug,mug,glass,wine_bottle]", "size_spread": 2.5, "seed": 13},
    # The same data set, the alignment allowed scales in [0.2, 5] (pairwise size ratios reach 6.25 there).
    # Keys with a leading "+" are other CLI keys (not data.synthetic.*).
    "sizes_wide": {"categories": "[jar,jug,mug,glass,wine_bottle]", "size_spread": 2.5, "seed": 13,
                   "+categorize.scale_bounds": "[0.2,5.0]"},
    "sparse": {"categories": "[jar,jug,kettle,mug,glass]", "samples_per_type": 30, "seed": 14},
    "noisy": {"categories": "[jar,jug,kettle,mug,spray_bottle]", "samples_per_type": 60, "position_noise": 0.016,
              "orientation_noise_deg": 14.0, "seed": 15},
    "many": {"categories": "[jar,jug,kettle,mug,detergent_bottle,glass]", "objects_per_category": 10, "seed": 16},
}
RATIO_GRID = np.round(np.arange(0.0, 0.91, 0.05), 2)
RULES = ([EdgeRule("seed", 0.0), EdgeRule("relative", 0.0)] + [EdgeRule("ratio", float(t)) for t in RATIO_GRID[1:]]
         + [EdgeRule("gap", t) for t in (1.0, 2.0, 4.0)] + [EdgeRule("ratio_auto", 0.0)])


def run_set(name: str, options: dict, out: Path, train_folds: int = 9) -> Path:
    """Categorise one panel data set with the CLI (skipped when its run is finished)."""
    run = out / (name if train_folds == 9 else f"{name}_train{train_folds}")
    if train_folds != 9:
        options = {**options, "+data.n_train_folds": train_folds}
    if (run / "categorize" / "done.json").exists():
        return run
    args = [sys.executable, "-m", "graspnet_affordance.cli", "task=categorize", "progress=false",
            "protograsps.figures=false", "data.synthetic.views_per_type=0", f"hydra.run.dir={run}"]
    args += [f"{k[1:]}={v}" if k.startswith("+") else f"data.synthetic.{k}={v}" for k, v in options.items()]
    print(f"{name}: {' '.join(args[3:])}", flush=True)
    subprocess.run(args, check=True, env={**os.environ, "HYDRA_FULL_ERROR": "1"})
    return run


def rule_scores(run: Path) -> dict:
    """ARI and cluster count of every rule on one finished run's L."""
    saved = load_torch(run / "categorize" / "alignments.pt", "categorize")
    data = read_dataset(run / "dataset") if (run / "dataset" / "samples.csv").exists() else None
    if data is None:
        source = json.loads((run / "dataset" / "source.json").read_text())
        data = read_dataset(source["root"])
    first = {o: c for o, c in zip(data.object_id[::-1], data.category[::-1])}
    truth = np.array([first[o] for o in saved["objects"]])
    if "reference" not in saved:  # runs from before the reference was stored: recomputed (default split)
        dm = GraspDataModule(lambda: data)
        dm.setup()
        assert [o.object_id for o in dm.objects] == list(saved["objects"])
        parts = [o.part("em_train") for o in dm.objects]
        p, _, mask = pad_samples([a for a, _ in parts], [b for _, b in parts])
        saved["reference"] = reference_log_density(p.double(), mask)
    scores = {}
    for rule in RULES:
        labels = modified_hcs(edge_weights(saved["L"], saved["reference"], rule), 0.0).labels
        scores[str(rule)] = {"ari": adjusted_rand_index(truth, labels), "rand": rand_index(truth, labels),
                             "clusters": int(labels.max() + 1)}
    return {"objects": len(truth), "categories": len(set(truth)), "rules": scores}


def _figure(results: dict, path: Path) -> None:
    from graspnet_affordance.plots import plt, save

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for name, r in results.items():
        ax.plot(RATIO_GRID[1:], [r["rules"][f"ratio {t:g}"]["ari"] for t in RATIO_GRID[1:]], marker="o", ms=3,
                label=f"{name} ({r['objects']} objects)")
    ax.axvline(EdgeRule().threshold, color="k", lw=0.8, ls="--", label=f"default ({EdgeRule()})")
    ax.set(xlabel="ratio threshold t  (edge where m_ij > t)", ylabel="adjusted Rand index", ylim=(0.0, 1.02))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save(fig, path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("outputs/panel"))
    ap.add_argument("--sets", nargs="*", default=list(PANEL), choices=list(PANEL))
    ap.add_argument("--default", type=Path, help="a finished run (categorize stage) on the default data set")
    ap.add_argument("--train-folds", nargs="*", type=int, default=[],
                    help="Fig. 6.17 on the panel: also categorise with these numbers of training folds (1 to 8)")
    a = ap.parse_args()
    results = {name: rule_scores(run_set(name, PANEL[name], a.out)) for name in a.sets}
    if a.default:
        results["default (given run)"] = rule_scores(a.default)
    shown = ["seed 0", "relative 0", "ratio 0.5", "ratio 0.55", "ratio 0.6", "ratio 0.65", "ratio 0.7", "ratio 0.75",
             "gap 1", "gap 2", "ratio_auto 0"]
    print("| data set | objects | categories | " + " | ".join(shown) + " |")
    print("|---|---|---|" + "---|" * len(shown))
    for name, r in results.items():
        cells = [f"{r['rules'][k]['ari']:.3f} ({r['rules'][k]['clusters']})" for k in shown]
        print(f"| {name} | {r['objects']} | {r['categories']} | " + " | ".join(cells) + " |")
    atomic_write_json(a.out / "panel.json", results)
    _figure(results, a.out / "panel.png")
    print(f"wrote {a.out / 'panel.json'} and {a.out / 'panel.png'}")
    if a.train_folds:
        _folds(a, results)


def _folds(a, results: dict) -> None:
    """Rand index and ARI of the default rule against the number of training folds, per panel set."""
    from graspnet_affordance.plots import plt, save

    rule = str(EdgeRule())
    counts = sorted(set(a.train_folds) | {9})
    curves = {name: {n: results[name]["rules"][rule] if n == 9 else
                     rule_scores(run_set(name, PANEL[name], a.out, n))["rules"][rule] for n in counts}
              for name in a.sets}
    print(f"\n| data set ({rule}) | " + " | ".join(f"{n} folds" for n in counts) + " |")
    print("|---|" + "---|" * len(counts))
    for name, c in curves.items():
        print(f"| {name} | " + " | ".join(f"{c[n]['ari']:.3f} / {c[n]['rand']:.3f}" for n in counts) + " |")
    atomic_write_json(a.out / "panel_folds.json", curves)
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for name, c in curves.items():
        ax.plot(counts, [c[n]["ari"] for n in counts], marker="o", ms=3, label=name)
    ax.set(xlabel="training folds", ylabel=f"adjusted Rand index ({rule})", ylim=(0.0, 1.02))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save(fig, a.out / "panel_folds.png")
    print(f"wrote {a.out / 'panel_folds.json'} and {a.out / 'panel_folds.png'}")


if __name__ == "__main__":
    main()
