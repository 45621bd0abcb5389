"""Categorisation on a panel of harder generated data sets, for every edge rule and similarity (docs/categorize.md).

The default data set cannot tell edge rules apart (every rule gives ARI 1.000 there). The panel's
data sets are generated with the options that make categorisation hard (``data.synthetic.*``):
nested categories (jar's grasp types are a subset of jug's, mug's of jug's), categories that share
one grasp type (mug and kettle: the top), sizes beyond the alignment's scale range, 30 demonstrations
per type, more pose noise, more objects per category; and sets built to break a similarity per grasp type:
a subset whose missing type lies beside one of its own (jar and pitcher), the superset's extra type at a
tenth of its samples, the adjacent pair with more noise, and one object per category that differs from the
rest by a type the demonstrator skipped or showed on it alone. Each is categorised once by the CLI
(``task=categorize``, poses only, fold 0, 9 training folds); every edge rule then reclusters the same
L (HCS only), so the rules compare on identical alignments:

    python experiments/categorize_panel.py --out outputs/panel            # runs what is not finished yet
    python experiments/categorize_panel.py --out outputs/panel --default outputs/DATE/TIME
    python experiments/categorize_panel.py --out outputs/panel --train-folds 1 3 6 \
        --fold-sets default:1,2,3,4,5,6,7,8 adjacent:1,2,3,4,5,6,7,8 nested few noisy_types skip
    python experiments/categorize_panel.py --report docs/figures/categorize_panel.json \
        docs/figures/categorize_panel_folds.json                           # tables and figures of the records

``--default`` adds a finished run on the default data set as a row (``--sets default`` generates and
runs one instead). Writes ``panel.json`` (every rule variant's ARI per set, the threshold each rule family
chooses and each set's margin, ``selection``) and ``panel.png`` (ARI against the ratio threshold per set);
with ``--train-folds`` also ``panel_folds.json`` and ``panel_folds.png`` (Fig. 6.17: the old and the new
default rule against the number of training folds, and the choice over every case). ``--report`` prints the
Markdown tables of finished records and writes their figures beside them.

Each rule variant reclusters the same L: the per-type similarity comes from the same alignments (saved by
the run, or computed from its ``alignments.pt``, proto-grasps and samples), so no variant searches again.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch

from graspnet_affordance.artefacts import load_torch
from graspnet_affordance.categorize import (
    SIMILARITIES,
    Alignment,
    EdgeRule,
    TypeScores,
    adjusted_rand_index,
    cluster_objects,
    pad_samples,
    rand_index,
    reference_log_density,
    stack_mixtures,
    type_scores,
)
from graspnet_affordance.config import CategorizeConfig
from graspnet_affordance.data.datamodule import GraspDataModule
from graspnet_affordance.data.format import read_dataset
from graspnet_affordance.io import atomic_write_text
from graspnet_affordance.tasks.protograsps import load_models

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
    # Sets built to break a similarity per grasp type. "thin" post-processes the generated data set: on every
    # object whose id matches the pattern (fnmatch), each named grasp type keeps this share of the object's
    # samples (0: the type is dropped, as if the demonstrator had skipped it); the result is categorised as a
    # format-v1 directory.
    # The pitcher's handle grasp is the jar's side grasp moved 2.5 to 3.5 cm out: the type the jar lacks lies
    # right beside one it has.
    "adjacent": {"categories": "[jar,pitcher,mug,glass,bowl]", "seed": 21},
    # The jug's handle thinned to 10 % of each jug's samples: the type the jar lacks is a small share.
    "few": {"categories": "[jar,jug,mug,glass,bowl]", "seed": 22, "thin": {"jug_*": {"handle": 0.10}}},
    # The adjacent set with 1.5 times the default pose noise (12 mm, 10.5 deg): types blur into each other.
    "noisy_types": {"categories": "[jar,pitcher,mug,glass,bowl]", "position_noise": 0.012,
                    "orientation_noise_deg": 10.5, "seed": 23},
    # The opposite error: in four categories one object differs from the rest by one grasp type, the
    # demonstrator having skipped it there (glass, wine bottle, spray bottle) or shown it on that object only
    # (the detergent bottle's handle); the mugs are untouched. None of these may split its category.
    "skip": {"categories": "[glass,wine_bottle,spray_bottle,detergent_bottle,mug]", "seed": 24,
             "thin": {"glass_2": {"bottom": 0.0}, "wine_bottle_3": {"side_upside_down": 0.0},
                      "spray_bottle_4": {"trigger": 0.0}, "detergent_bottle_[2-5]": {"handle": 0.0}}},
}
RATIO_GRID = np.round(np.concatenate([np.arange(0.0, 0.3, 0.05), np.arange(0.3, 0.951, 0.01)]), 2)
RULES = ([EdgeRule("seed", 0.0), EdgeRule("relative", 0.0)] + [EdgeRule("ratio", float(t)) for t in RATIO_GRID[1:]]
         + [EdgeRule("gap", t) for t in (1.0, 2.0, 4.0)] + [EdgeRule("ratio_auto", 0.0)])
GOAL = 0.95  # the ARI every panel set should reach
# The default rule (name, threshold, similarity, attach): config.CategorizeConfig's edge_rule, threshold,
# similarity and attach_singletons.
_C = CategorizeConfig()
DEFAULT_RULE = (_C.edge_rule, EdgeRule(_C.edge_rule, _C.threshold, _C.similarity).threshold, _C.similarity,
                _C.attach_singletons)


def _write_json(path: Path, record: dict) -> None:
    """A record as compact JSON (one line: the panel's records hold thousands of numbers)."""
    atomic_write_text(path, json.dumps(record, separators=(",", ":")) + "\n")


def thinned(options: dict, folder: Path) -> Path:
    """The data set of a panel entry with a ``thin`` key: generated (``data.synthetic.*`` options, no images),
    thinned per object and grasp type, written to ``folder`` in format v1 (once; its path is returned)."""
    from fnmatch import fnmatch

    from graspnet_affordance.data.synthetic import SyntheticSpec, load_or_generate

    from graspnet_affordance.data.format import write_dataset

    if (folder / "samples.csv").is_file():
        return folder
    spec = {k: v for k, v in options.items() if not k.startswith("+") and k != "thin"}
    if "categories" in spec:
        spec["categories"] = spec["categories"].strip("[]").split(",")
    data = load_or_generate(SyntheticSpec(**spec, views_per_type=0))
    keep = np.ones(len(data), dtype=bool)
    rng = np.random.default_rng(int(spec.get("seed", 0)))
    for obj in data.objects:
        rows = data.rows_of(obj)
        for pattern, types in options["thin"].items():
            if not fnmatch(obj, pattern):
                continue
            for label, share in types.items():
                mine = rows[data.grasp_label[rows] == label]
                others = int(keep[rows].sum()) - int(keep[mine].sum())
                n = min(len(mine), round(share / (1.0 - share) * others))
                drop = rng.permutation(mine)[n:]
                keep[drop] = False
    fields = {f: getattr(data, f) for f in ("sample_id", "object_id", "hand_p", "hand_q", "category", "grasp_label",
                                             "obj_p", "obj_q")}
    extra = {k: v[keep] for k, v in data.extra_columns.items()}
    meta = {**data.meta, "thin": options["thin"]}
    out = type(data)(root=None, name=f"{data.name}-thinned", units=data.units, camera=data.camera,
                     extra_columns=extra, meta=meta, **{k: None if v is None else v[keep] for k, v in fields.items()})
    folder.mkdir(parents=True, exist_ok=True)
    write_dataset(out, folder)
    return folder


def run_set(name: str, options: dict, out: Path, train_folds: int = 9) -> Path:
    """Categorise one panel data set with the CLI (skipped when its run is finished)."""
    run = out / (name if train_folds == 9 else f"{name}_train{train_folds}")
    if train_folds != 9:
        options = {**options, "+data.n_train_folds": train_folds}
    if (run / "categorize" / "done.json").exists():
        return run
    args = [sys.executable, "-m", "graspnet_affordance.cli", "task=categorize", "progress=false",
            "protograsps.figures=false", f"hydra.run.dir={run}"]
    if "thin" in options:
        args += ["data=directory", f"data.root={thinned(options, out / 'data' / name)}"]
        options = {k: v for k, v in options.items() if k.startswith("+")}
    else:
        args.append("data.synthetic.views_per_type=0")
    args += [f"{k[1:]}={v}" if k.startswith("+") else f"data.synthetic.{k}={v}" for k, v in options.items()]
    print(f"{name}: {' '.join(args[3:])}", flush=True)
    subprocess.run(args, check=True, env={**os.environ, "HYDRA_FULL_ERROR": "1"})
    return run


def run_inputs(run: Path):
    """A finished run's pair matrix and what the per-type similarity needs: the saved alignments
    (``alignments.pt``), the true categories, and the pairs' TypeScores (saved by the run, or computed from its
    alignments, proto-grasps and EM-training samples: the same alignments, no search)."""
    from omegaconf import OmegaConf

    saved = load_torch(run / "categorize" / "alignments.pt", "categorize")
    data = read_dataset(run / "dataset") if (run / "dataset" / "samples.csv").exists() else None
    if data is None:
        source = json.loads((run / "dataset" / "source.json").read_text())
        data = read_dataset(source["root"])
    first = {o: c for o, c in zip(data.object_id[::-1], data.category[::-1])}
    truth = np.array([first[o] for o in saved["objects"]])
    d = OmegaConf.load(run / ".hydra" / "config.yaml").data
    dm = GraspDataModule(lambda: data, fold=d.fold, n_train_folds=d.n_train_folds, n_folds=d.n_folds,
                         split_seed=d.split_seed, dtype=torch.float64)
    dm.setup()
    assert [o.object_id for o in dm.objects] == list(saved["objects"])
    parts = [o.part("em_train") for o in dm.objects]
    p, q, mask = pad_samples([a for a, _ in parts], [b for _, b in parts])
    if "reference" not in saved:  # runs from before the reference was stored
        saved["reference"] = reference_log_density(p.double(), mask)
    labels = {o: len(set(data.grasp_label[data.object_id == o])) for o in saved["objects"]}
    saved["grasp_labels"] = [labels[o] for o in saved["objects"]]
    if "type_log_likelihood" in saved:
        types = TypeScores(saved["type_log_likelihood"], saved["type_reference"], saved["type_share"])
    else:
        models = load_models(run / "protograsps")
        stacked = stack_mixtures([models[o].cast(torch.float64) for o in saved["objects"]])
        alignment = Alignment(saved["rotation"], saved["translation"], saved["scale_axes"], saved["scales"],
                              saved["L"])
        types = type_scores(stacked, p, q, alignment, mask)
    return saved, truth, types


# The rule families compared on the ratio grid: (similarity, attach, strict). "strict": the per-type minimum
# without the share weight (every component's shortfall counted in full), scored by giving every component
# of an object the share 1 (then min(1, K_j pi_jk) = 1).
FAMILIES = (("object", False, False), ("object", True, False), ("type", False, False), ("type", True, False),
            ("type", True, True))


def variants() -> list[tuple[str, EdgeRule, bool, bool]]:
    """(key, rule, attach, strict) of every rule scored: each rule of ``RULES`` on either similarity, with and
    without the singleton attachment; the ratio rules per type also strict, with the attachment."""
    out = []
    for sim in SIMILARITIES:
        for rule in RULES:
            r = EdgeRule(rule.name, rule.threshold, sim)
            for attach in (False, True):
                out.append((str(r) + (" +attach" if attach else ""), r, attach, False))
            if sim == "type" and rule.name == "ratio":
                out.append((str(r) + " strict +attach", r, True, True))
    return out


def rule_scores(run: Path) -> dict:
    """ARI, Rand index and cluster count of every rule variant on one finished run's L (HCS only), and each
    category's proto-grasp components and grasp labels per object."""
    saved, truth, types = run_inputs(run)
    strict = TypeScores(types.log_likelihood, types.reference, (types.share > 0).to(types.share.dtype))
    scores = {}
    for key, rule, attach, harsh in variants():
        labels = cluster_objects(saved["L"], saved["reference"], rule, strict if harsh else types, attach).labels
        scores[key] = {"ari": adjusted_rand_index(truth, labels), "rand": rand_index(truth, labels),
                       "clusters": int(labels.max() + 1)}
    components = (types.share > 0).sum(-1).tolist()
    fits = {c: {"components": [components[i] for i in np.flatnonzero(truth == c)],
                "grasp_labels": [saved["grasp_labels"][i] for i in np.flatnonzero(truth == c)]}
            for c in dict.fromkeys(truth.tolist())}
    return {"objects": len(truth), "categories": len(set(truth)), "rules": scores, "fits": fits}


def family(similarity: str, attach: bool, strict: bool = False) -> str:
    return ("per type" if similarity == "type" else "object") + (" strict" if strict else "") + \
        (" +attach" if attach else "")


def _key(t: float, similarity: str, attach: bool, strict: bool = False) -> str:
    return str(EdgeRule("ratio", float(t), similarity)) + (" strict" if strict else "") + (" +attach" if attach else "")


def selection(results: dict, goal: float = GOAL) -> dict:
    """The ratio threshold of each rule family, by the margin from the nearest failure.

    Per family: the grid thresholds where the most sets reach ``goal``; of those, the middle of the widest run
    of neighbouring ones (the threshold farthest from the nearest one where a set that reaches the goal there
    falls below it). Sets below the goal at every threshold of the family (the alignment or the fits fail
    there, whatever the threshold) do not choose it; its worst case over all sets is reported beside it.
    Each set's margin: the distance from the chosen t to the nearest grid threshold on either side where the
    set's ARI falls below ``goal`` (None: none on the grid; a set below ``goal`` at t has margins 0)."""
    out = {}
    grid = RATIO_GRID[RATIO_GRID > 0]
    for sim, attach, strict in FAMILIES:
        table = np.array([[r["rules"][_key(t, sim, attach, strict)]["ari"] for r in results.values()]
                          for t in grid])
        passed = (table >= goal).sum(1)
        best = np.flatnonzero(passed == passed.max())
        runs = np.split(best, np.flatnonzero(np.diff(best) > 1) + 1)
        widest = max(runs, key=len)
        k = int(widest[(len(widest) - 1) // 2])
        t = float(grid[k])
        margins = {}
        for col, name in enumerate(results):
            ari = float(table[k, col])
            fail = grid[table[:, col] < goal]
            below, above = fail[fail < t], fail[fail > t]
            low = round(t - float(below.max()), 4) if len(below) else None
            high = round(float(above.min()) - t, 4) if len(above) else None
            margins[name] = {"ari": ari, "below": 0.0 if ari < goal else low, "above": 0.0 if ari < goal else high}
        out[family(sim, attach, strict)] = {
            "threshold": t, "worst_ari": float(table[k].min()), "worst_set": list(results)[int(table[k].argmin())],
            "sets_at_goal": int(passed[k]), "margins": margins,
            "worst_by_threshold": dict(zip(map(float, grid), map(float, table.min(1))))}
    return out


def windows(results: dict, goal: float = GOAL) -> dict:
    """Per family and set, the grid thresholds where ARI >= ``goal``: [lowest, highest] and their count."""
    grid = RATIO_GRID[RATIO_GRID > 0]
    out = {}
    for sim, attach, strict in FAMILIES:
        fam = out.setdefault(family(sim, attach, strict), {})
        for name, r in results.items():
            ok = [float(t) for t in grid if r["rules"][_key(t, sim, attach, strict)]["ari"] >= goal]
            fam[name] = {"from": min(ok) if ok else None, "to": max(ok) if ok else None, "count": len(ok)}
    return out


def _figure(results: dict, path: Path) -> None:
    """ARI against the ratio threshold, one panel per data set: the old default's family (object-level, no
    attachment; its threshold 0.65 dashed) and the new default's (per type with the attachment; its threshold
    solid), the other families dotted."""
    from graspnet_affordance.plots import plt, save

    grid = RATIO_GRID[RATIO_GRID > 0]
    names = list(results)
    cols = 4
    rows = -(-len(names) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.4 * rows), sharex=True, sharey=True, squeeze=False)
    styles = {("object", False, False): dict(color="C0", lw=1.6), ("type", True, False): dict(color="C3", lw=1.6),
              ("object", True, False): dict(color="C0", lw=0.9, ls=":"), ("type", False, False):
              dict(color="C3", lw=0.9, ls=":"), ("type", True, True): dict(color="C2", lw=0.9, ls=":")}
    for ax, name in zip(axes.flat, names, strict=False):
        r = results[name]
        for fam in FAMILIES:
            ax.plot(grid, [r["rules"][_key(t, *fam)]["ari"] for t in grid], label=family(*fam), **styles[fam])
        ax.axvline(0.65, color="C0", lw=0.7, ls="--")
        ax.axvline(DEFAULT_RULE[1], color="C3", lw=0.7)
        ax.axhline(GOAL, color="grey", lw=0.6, ls=":")
        ax.set_title(f"{name} ({r['objects']} objects)", fontsize=8)
        ax.grid(alpha=0.3)
        ax.set_ylim(0.0, 1.03)
    for ax in axes.flat[len(names):]:
        ax.axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("ratio threshold t", fontsize=8)
    for ax in axes[:, 0]:
        ax.set_ylabel("ARI", fontsize=8)
    axes.flat[0].legend(fontsize=6, loc="lower left")
    fig.tight_layout()
    save(fig, path)


SHOWN = ["seed 0", "relative 0", "ratio 0.65", "ratio 0.82 +attach", "gap 2", "ratio_auto 0", "ratio 0.68 per type",
         "ratio 0.68 per type strict +attach", "ratio 0.68 per type +attach", "relative 0 per type +attach",
         "gap 2 per type +attach"]


def report(panel: dict, figure: Path | None = None) -> None:
    """The Markdown tables of a panel record (``panel.json``): ARI per set and rule, the worst-case choice
    per rule family with each set's margin, each family's window at the goal; and its figure."""
    results, chosen = panel["sets"], panel["selection"]
    print("| data set | objects | categories | " + " | ".join(SHOWN) + " |")
    print("|---|---|---|" + "---|" * len(SHOWN))
    for name, r in results.items():
        cells = [f"{r['rules'][k]['ari']:.3f} ({r['rules'][k]['clusters']})" for k in SHOWN]
        print(f"| {name} | {r['objects']} | {r['categories']} | " + " | ".join(cells) + " |")
    print(f"\nARI at each family's threshold (``selection``), margin below / above it to the nearest threshold "
          f"with ARI < {panel['goal']}; 'fails': below it there:\n")
    print("| rule family | t | worst ARI (set) | sets >= goal | " + " | ".join(results) + " |")
    print("|---|---|---|---|" + "---|" * len(results))
    for fam, c in chosen.items():
        cells = []
        for name in results:
            m = c["margins"][name]
            if m["ari"] < panel["goal"]:
                cells.append(f"{m['ari']:.3f} fails")
                continue
            lo = "-" if m["below"] is None else f"{m['below']:.2f}"
            hi = "-" if m["above"] is None else f"{m['above']:.2f}"
            cells.append(f"{m['ari']:.3f} ({lo} / {hi})")
        print(f"| {fam} | {c['threshold']:.2f} | {c['worst_ari']:.3f} ({c['worst_set']}) | "
              f"{c['sets_at_goal']} of {len(results)} | "
              + " | ".join(cells) + " |")
    print(f"\nThresholds with ARI >= {panel['goal']} (grid 0.05 to 0.3 by 0.05, then by 0.01 to 0.95):\n")
    print("| rule family | " + " | ".join(results) + " |")
    print("|---|" + "---|" * len(results))
    for fam, w in panel["windows"].items():
        cells = ["none" if w[n]["from"] is None else f"{w[n]['from']:.2f}-{w[n]['to']:.2f}" for n in results]
        print(f"| {fam} | " + " | ".join(cells) + " |")
    print("\nProto-grasp fits with fewer or more components than the object has grasp labels (components per "
          "object, in object order; labels):\n")
    for name, r in results.items():
        odd = [f"{c} {','.join(map(str, f['components']))} ({','.join(map(str, f['grasp_labels']))})"
               for c, f in r["fits"].items() if f["components"] != f["grasp_labels"]]
        print(f"* {name}: " + ("; ".join(odd) if odd else "every fit has one component per grasp label"))
    if figure is not None:
        _figure(results, figure)
        print(f"\nwrote {figure}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("outputs/panel"))
    ap.add_argument("--sets", nargs="*", default=list(PANEL), choices=list(PANEL))
    ap.add_argument("--default", type=Path, help="a finished run (categorize stage) on the default data set")
    ap.add_argument("--train-folds", nargs="*", type=int, default=[],
                    help="Fig. 6.17 on the panel: also categorise with these numbers of training folds (1 to 8)")
    ap.add_argument("--fold-sets", nargs="*",
                    help="the sets of --train-folds (default: --sets); NAME:N,N,... gives a set its own counts")
    ap.add_argument("--report", nargs="+", type=Path, metavar="JSON",
                    help="only print the tables of finished records (panel.json, panel_folds.json) and write their "
                         "figures beside them (same name, .png): no runs")
    a = ap.parse_args()
    if a.report:
        for path in a.report:
            record = json.loads(path.read_text())
            (report if "sets" in record else folds_report)(record, path.with_suffix(".png"))
        return
    results = {name: rule_scores(run_set(name, PANEL[name], a.out)) for name in a.sets}
    if a.default:
        results["default (given run)"] = rule_scores(a.default)
    panel = {"sets": results, "selection": selection(results), "windows": windows(results),
             "default_rule": _key(*DEFAULT_RULE[1:]), "goal": GOAL}
    _write_json(a.out / "panel.json", panel)
    report(panel, a.out / "panel.png")
    if a.train_folds:
        _folds(a, results)


def _folds(a, results: dict) -> None:
    """Rand index and ARI of the old and the new default rule against the number of training folds, per set."""
    old, new = "ratio 0.65", _key(*DEFAULT_RULE[1:])
    wanted = {}
    for entry in a.fold_sets or a.sets:  # NAME, or NAME:N,N,... for its own counts
        name, _, own = entry.partition(":")
        wanted[name] = sorted({int(n) for n in own.split(",")} if own else set(a.train_folds)) + [9]
    counts = sorted({n for ns in wanted.values() for n in ns})
    scores = {name: {n: (results[name] if n == 9 and name in results else
                         rule_scores(run_set(name, PANEL[name], a.out, n)))["rules"] for n in ns}
              for name, ns in wanted.items()}
    curves = {name: {rule: {str(n): c[n][rule] for n in c} for rule in (old, new)} for name, c in scores.items()}
    # Every case (set and count of training folds): each ratio family's ARI on the grid, for the choice over all.
    grid = [float(t) for t in RATIO_GRID[RATIO_GRID > 0]]
    cases = {f"{name} {n}": {family(*fam): [c[n][_key(t, *fam)]["ari"] for t in grid] for fam in FAMILIES}
             for name, c in scores.items() for n in c}
    record = {"counts": counts, "rules": [old, new], "curves": curves, "grid": grid, "cases": cases}
    _write_json(a.out / "panel_folds.json", record)
    folds_report(record, a.out / "panel_folds.png")


def folds_report(record: dict, figure: Path | None = None) -> None:
    """The tables (ARI / Rand index per set and count of training folds, per rule) and the figure of a
    ``panel_folds.json`` record."""
    counts, rules, curves = record["counts"], record["rules"], record["curves"]
    for rule in rules:
        print(f"\n| data set ({rule}) | " + " | ".join(f"{n} folds" for n in counts) + " |")
        print("|---|" + "---|" * len(counts))
        for name, c in curves.items():
            cells = [f"{c[rule][str(n)]['ari']:.3f} / {c[rule][str(n)]['rand']:.3f}" if str(n) in c[rule] else "-"
                     for n in counts]
            print(f"| {name} | " + " | ".join(cells) + " |")
    cases = {case: {"rules": {_key(t, *fam): {"ari": ari} for fam in FAMILIES
                              for t, ari in zip(record["grid"], c[family(*fam)], strict=True)}}
             for case, c in record["cases"].items()}
    chosen = selection(cases)
    print(f"\nEvery case ({len(cases)}: set and training folds), each family at its threshold by the same choice "
          f"(the most cases at ARI >= {GOAL}, then the widest run):\n")
    print("| rule family | t | cases >= goal | worst ARI (case) |")
    print("|---|---|---|---|")
    for fam, c in chosen.items():
        print(f"| {fam} | {c['threshold']:.2f} | {c['sets_at_goal']} of {len(cases)} | {c['worst_ari']:.3f} "
              f"({c['worst_set']}) |")
    for rule in rules:
        at = [k for k in record["cases"] if curves[k.rsplit(" ", 1)[0]][rule][k.rsplit(" ", 1)[1]]["ari"] >= GOAL]
        print(f"\n{rule}: {len(at)} of {len(cases)} cases at ARI >= {GOAL}")
    if figure is None:
        return
    from graspnet_affordance.plots import plt, save

    fig, axes = plt.subplots(1, len(rules), figsize=(4.8 * len(rules), 3.6), sharey=True, squeeze=False)
    for ax, rule in zip(axes[0], rules, strict=True):
        for name, c in curves.items():
            ns = [n for n in counts if str(n) in c[rule]]
            ax.plot(ns, [c[rule][str(n)]["ari"] for n in ns], marker="o", ms=3, label=name)
        ax.set(xlabel="training folds", title=rule, ylim=(0.0, 1.03))
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("adjusted Rand index")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    save(fig, figure)
    print(f"\nwrote {figure}")


if __name__ == "__main__":
    main()
