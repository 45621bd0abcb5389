"""The results tables of README.md and docs/, written from committed artefacts, never typed by hand.

A Markdown file marks each generated table with an opening comment naming it and a closing one:

    <!-- table: scale -->
    | ... the table ... |
    <!-- end table -->

:data:`TABLES` maps each name to the function that renders it from the JSON artefacts under ``docs/figures``
(each written by the command its section documents). ``python -m graspnet_affordance.tables --write``
rewrites every marked table in place; ``--check`` (and ``tests/test_tables.py``) fails when a file's table is
not what its artefact gives.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from collections.abc import Callable
from pathlib import Path

__all__ = ["TABLES", "render", "sync", "marked_files", "main"]

BLOCK = re.compile(r"(<!-- table: (?P<name>[\w.-]+) -->\n)(?P<body>.*?)(<!-- end table -->)", re.S)


def _load(root: Path, rel: str):
    path = root / "docs" / "figures" / rel
    if not path.is_file():
        raise FileNotFoundError(f"{path}: the artefact of a generated table is missing (see the section's command)")
    return json.loads(path.read_text())


def _f(v, digits: int = 2) -> str:
    """A number as the tables print it: fixed digits, '-' for a missing or non-finite one."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{digits}f}" if isinstance(v, float) else str(v)


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows]) + "\n"


def scale_table(root: Path) -> str:
    """Categorisation's cost against the number of objects, exhaustive and screened (``docs/figures/scale``)."""
    runs = _load(root, "scale/scale.json")
    rows = []
    for r in runs:
        rows.append([str(r["objects"]), r["run"], _f(r["categorize_seconds"], 1), _f(r.get("protograsps_seconds"), 1),
                     f"{r['pairs_aligned']:,} of {r['pairs_aligned'] + r['pairs_pruned']:,}",
                     str(r.get("peak_mib", "-")), _f(r["ari"], 3),
                     "-" if "edges_differing" not in r else str(r["edges_differing"])])
    return _table(["objects", "run", "categorisation s", "proto-grasps s", "pair directions aligned in full",
                   "peak MiB", "ARI", "edges differing from exhaustive"], rows)


def folds_table(root: Path) -> str:
    """Fig. 6.17 at fold 0: ARI against the number of training folds, per data set
    (``docs/figures/categorize_folds_1to9.json``)."""
    data = _load(root, "categorize_folds_1to9.json")
    sets = list(data)
    counts = sorted({int(k) for s in sets for k in data[s]})
    rows = [[str(n)] + [_f(data[s].get(str(n), {}).get("ari"), 3) for s in sets] for n in counts]
    return _table(["training folds"] + [f"ARI, {s}" for s in sets], rows)


def _objects(values: list) -> str:
    """One value per object: the value once where every object has it, else each object's."""
    return str(values[0]) if len(set(values)) == 1 else ", ".join(str(v) for v in values)


def protograsps_table(root: Path) -> str:
    """Proto-grasps on the synthetic default, one column per category: the grasp types demonstrated on each object,
    the mixture components ICL chose for it, and on how many objects the two agree; the last column sums the
    agreement (``docs/figures/categorize_panel.json``: ``sets.default.fits``, one fit per object)."""
    fits = _load(root, "categorize_panel.json")["sets"]["default"]["fits"]
    same = {c: sum(a == b for a, b in zip(v["components"], v["grasp_labels"])) for c, v in fits.items()}
    total = sum(len(v["components"]) for v in fits.values())
    rows = [["grasp types demonstrated"] + [_objects(v["grasp_labels"]) for v in fits.values()] + [""],
            ["components chosen"] + [_objects(v["components"]) for v in fits.values()] + [""],
            ["objects where they agree"] + [f"{same[c]} of {len(v['components'])}" for c, v in fits.items()]
            + [f"{sum(same.values())} of {total}"]]
    return _table(["per object"] + [c.replace("_", " ") for c in fits] + ["all"], rows)


def training_folds_table(root: Path) -> str:
    """Categorisation of the synthetic default against the number of training folds (Fig. 6.17's axis, fold 0) with
    the default edge rule: adjusted Rand index, Rand index and clusters found, one column per count. The rule is the
    panel's choice (``categorize_panel.json``: ``default_rule``), the curve ``categorize_panel_folds.json``:
    ``curves.default.<rule>``; the panel's harder sets are in docs/categorize.md."""
    panel = _load(root, "categorize_panel.json")
    rule = panel["default_rule"]
    curve = _load(root, "categorize_panel_folds.json")["curves"]["default"].get(rule)
    if curve is None:
        raise KeyError(f"categorize_panel_folds.json has no curve of the default rule {rule!r} on the default set")
    counts = sorted(curve, key=int)
    cats = panel["sets"]["default"].get("categories", "-")
    rows = [["adjusted Rand index"] + [_f(curve[n]["ari"], 3) for n in counts],
            ["Rand index"] + [_f(curve[n]["rand"], 3) for n in counts],
            [f"clusters found ({cats} categories)"] + [str(curve[n]["clusters"]) for n in counts]]
    return _table(["training folds"] + counts, rows)


DETECTOR = "detector/loo_detector.json"


def _detector_sweeps(data: dict) -> tuple[str, str | None]:
    """The baseline sweep's name and the one set beside it: the record's ``default`` where that names another
    sweep, else the first sweep after the baseline, else None (a record of the baseline alone)."""
    base = data["baseline"]
    if base not in data["sweeps"]:
        raise KeyError(f"{DETECTOR}: the baseline {base!r} is not among its sweeps {list(data['sweeps'])}")
    other = data.get("default")
    if other not in data["sweeps"] or other == base:
        other = next((n for n in data["sweeps"] if n != base), None)
    return base, other


def _count(n: int, of: int) -> str:
    return f"{n:,} ({_f(n / of) if of else '-'})"


def detector_waterfall_table(root: Path) -> str:
    """Where the test views are lost, pooled over the categories and summed over the folds, for the baseline sweep,
    the one beside it (:func:`_detector_sweeps`) and the record's ``clutter`` sweep where it names one (the default
    banks on the cluttered test views without background images): each stage's views (share of the test views),
    the location-right top-1 hypotheses whose hand orientation passes too, and the mean top-1 precision over the
    categories
    (``docs/figures/detector/loo_detector.json``, written by ``experiments/detector_report.py``)."""
    from graspnet_affordance.evaluation.waterfall import LABELS, POOLED, WATERFALL

    data = _load(root, DETECTOR)
    base, other = _detector_sweeps(data)
    names = [base] + ([other] if other else [])
    clutter = data.get("clutter")
    if clutter is not None and clutter not in data["sweeps"]:
        raise KeyError(f"{DETECTOR}: the clutter sweep {clutter!r} is not among its sweeps {list(data['sweeps'])}")
    names += [clutter] if clutter and clutter not in names else []
    recs = [data["sweeps"][n] for n in names]
    rows = []
    for r in WATERFALL:
        rows.append([LABELS[r]] + [f"{x['waterfall'][POOLED][r]:,}" if r == "views" else
                                   _count(x["waterfall"][POOLED][r], x["waterfall"][POOLED]["views"]) for x in recs])
    share = []
    for x in recs:
        o = x.get("orientation_of_location_right_top1", {}).get(POOLED)
        share.append("-" if not o else f"{o['orientation_right']:,} of {o['views']:,} ({_f(o['share'])})")
    rows.append(["top 1 right by location whose hand orientation passes too"] + share)
    rows.append(["mean top-1 precision over the categories"] + [_f(x["mean_top1_precision"]) for x in recs])
    header = [f"`{n}` ({'baseline, ' if n == base else 'cluttered, no background images, ' if n == clutter else ''}"
              f"{x['folds']} folds)" for n, x in zip(names, recs)]
    return _table(["views that reach the stage"] + header, rows)


def detector_categories_table(root: Path) -> str:
    """Per category, for one sweep (the record's ``default`` where it names a sweep, else its baseline): test views,
    top-1 precision (mean ± SD over the folds), rate of coverage (mean over the folds), and whether top 1 is above
    all of the random baselines (paired one-sided t-test over the folds, Bonferroni over the category's
    comparisons, the seed's §8.3.2); the last row has the mean top-1 precision over the categories and how many
    are above all baselines. Rows by top-1 precision, highest first (``docs/figures/detector/loo_detector.json``)."""
    data = _load(root, DETECTOR)
    name = data.get("default") if data.get("default") in data["sweeps"] else data["baseline"]
    rec = data["sweeps"][name]
    cats = rec["categories"]

    def key(c):
        p = cats[c]["top1_precision"]
        return (p != p, -p if p == p else 0.0)

    rows, above = [], 0
    for c in sorted(cats, key=key):
        v = cats[c]
        tests = v.get("top1_above_baselines", {})
        failed = [b.replace("_", " ") for b, ok in tests.items() if not ok]
        if not tests:
            verdict = "-"
        elif failed:
            verdict = "no (" + ", ".join(failed) + ")"
        else:
            verdict, above = "yes", above + 1
        views = rec.get("waterfall", {}).get(c, {}).get("views")
        rows.append([c.replace("_", " "), "-" if views is None else f"{views:,}",
                     f"{_f(v['top1_precision'])} ± {_f(v['top1_precision_sd'])}", _f(v["coverage"]), verdict])
    rows.append(["mean over the categories", "", _f(rec["mean_top1_precision"]), "", f"{above} of {len(cats)}"])
    return _table([f"category (`{name}`, {rec['folds']} folds)", "test views", "top-1 precision", "coverage",
                   "top 1 above all random baselines (those it is not above)"], rows)


def detector_sweeps_table(root: Path) -> str:
    """Every sweep of the detector record, one row each: folds, views whose top 1 is right (of the test views),
    the mean top-1 precision over the categories, the location-right top 1 whose orientation passes, the
    evaluation's matching seconds per view (median, worst), and against the baseline the views only one of
    the two gets right with the exact McNemar p (``docs/figures/detector/loo_detector.json``)."""
    from graspnet_affordance.evaluation.waterfall import POOLED

    data = _load(root, DETECTOR)
    base = data["baseline"]
    rows = []
    for name, rec in data["sweeps"].items():
        w = rec["waterfall"][POOLED]
        o = rec.get("orientation_of_location_right_top1", {}).get(POOLED)
        cmp = rec.get("against_baseline", {}).get("all")
        versus = "(baseline)" if name == base else "-" if not cmp else \
            f"{cmp['only_b']} / {cmp['only_a']} (p = {cmp['mcnemar_p']:.2g})"
        label = f"`{name}`"
        rows.append([label, str(rec["folds"]), _count(w["top1_correct"], w["views"]), _f(rec["mean_top1_precision"]),
                     "-" if not o else f"{o['orientation_right']:,} of {o['views']:,} ({_f(o['share'])})",
                     f"{_f(rec.get('seconds_per_view_median'))}, {_f(rec.get('seconds_per_view_max'))}", versus])
    return _table(["sweep", "folds", "top 1 right (views)", "mean top-1 precision", "location-right top 1 whose "
                   "orientation passes", "seconds per view (median, worst)", "views right only here / only in the "
                   "baseline (McNemar)"], rows)


TABLE71 = "world/table71_seed.json"
TABLE71_BACKGROUND = "world/table71_seed_background.json"


def table71_seed_table(root: Path, rel: str = TABLE71) -> str:
    """The seed's Table 7.1 as it ran it: per seeding (Hough, sliding window) and model (mug, handle, top) the share
    of the test images whose best match is right, single image and stereo, this project's beside the seed's, and
    the images where some seed's box was already right (``docs/figures/world/table71_seed.json``, written by
    ``experiments/table71_seed.py``; ``table71_seed_background.json`` by its ``--background``)."""
    data = _load(root, rel)
    var, seed, n = data["variants"], data["seed_table_7_1"], data["test_images"]
    rows = []
    for hyp, label in (("hough", "Hough"), ("window", "sliding window")):
        for model in data["models"]:
            a, b = var[f"{hyp}_single"][model], var[f"{hyp}_stereo"][model]
            rows.append([label, model, f"{_f(a['share'])} ({a['right']})", f"{_f(b['share'])} ({b['right']})",
                         _f(float(seed[hyp][model][0])), _f(float(seed[hyp][model][1])),
                         f"{a['seed_right']} / {b['seed_right']}"])
    return _table(["seeds", "model", f"single (of {n} images)", "stereo", "seed's single", "seed's stereo",
                   "images with a seed box right (single / stereo)"], rows)


def table71_resolution_table(root: Path) -> str:
    """The resolution curve on Table 7.1's set-up: per image size (and with or without the test views' background
    images) the mug's median height in pixels, the Hough variants' share of the test images right per model, and
    the matching seconds per pair (``docs/figures/world/table71_seed_hough*.json``, written by
    ``experiments/table71_seed.py --hypotheses hough [--size WxH] [--background]``)."""
    files = sorted((root / "docs" / "figures" / "world").glob("table71_seed*_hough*.json"))
    if not files:
        raise FileNotFoundError(f"{root / 'docs/figures/world'}: no table71_seed*_hough*.json (see the section's "
                                "command)")
    recs = [json.loads(f.read_text()) for f in files]
    recs.sort(key=lambda r: (r["test_background_images"], r["spec"]["image_width"]))
    rows = []
    for r in recs:
        v = r["variants"]
        rows.append([f"{r['spec']['image_width']} x {r['spec']['image_height']}", _f(r["mug_height_px_median"], 0),
                     "yes" if r["test_background_images"] else "no",
                     *[" / ".join(_f(v[f"hough_{m}"][model]["share"]) for m in ("single", "stereo"))
                       for model in r["models"]],
                     " / ".join(_f(v[f"hough_{m}"]["seconds_per_pair"]) for m in ("single", "stereo"))])
    models = recs[0]["models"]
    return _table(["image size", "mug height (px, median)", "background images", *[f"{m} (single / stereo)"
                                                                                 for m in models],
                   "seconds per pair (single / stereo)"], rows)


BOX_RULE_EARLIER = "world/box_rule_2026_12_24"


def table71_box_rule_table(root: Path) -> str:
    """Table 7.1 as the seed ran it under the earlier region-box rule (the box's centre within 0.1 x the seed
    scale, its size factor in [0.5, 2]; ``docs/figures/world/box_rule_2026_12_24/``) and the current one
    (``detection.DetectionConfig``'s ``max_box_shift``, ``max_box_scale``; ``docs/figures/world/``): images right
    of the test images per variant and model, without and with the test views' background images."""
    recs = [_load(root, f"{d}/{f}") for f in ("table71_seed.json", "table71_seed_background.json")
            for d in (BOX_RULE_EARLIER, "world")]
    n = recs[0]["test_images"]
    rows = []
    for key in recs[0]["variants"]:
        hyp, _, mode = key.partition("_")
        for model in recs[0]["models"]:
            rows.append([f"{'Hough' if hyp == 'hough' else 'sliding window'}, {mode}", model,
                         *[f"{r['variants'][key][model]['right']} ({_f(r['variants'][key][model]['share'])})"
                           for r in recs]])
    return _table(["seeds, images", "model", f"earlier rule, clutter (of {n})", "current rule, clutter",
                   "earlier rule, background images", "current rule, background images"], rows)


TABLES: dict[str, Callable[[Path], str]] = {
    "table71-box-rule": table71_box_rule_table,
    "table71-resolution": table71_resolution_table,
    "table71-seed": table71_seed_table,
    "table71-seed-background": lambda root: table71_seed_table(root, TABLE71_BACKGROUND),
    "scale": scale_table,
    "categorize-folds": folds_table,
    "protograsps": protograsps_table,
    "categorize-training-folds": training_folds_table,
    "detector-waterfall": detector_waterfall_table,
    "detector-categories": detector_categories_table,
    "detector-sweeps": detector_sweeps_table,
}


def render(name: str, root: Path) -> str:
    """Table ``name`` as Markdown, from the artefacts under ``root``."""
    if name not in TABLES:
        raise KeyError(f"no generated table {name!r}; known: {', '.join(TABLES)}")
    return TABLES[name](Path(root))


def sync(path: Path, root: Path, write: bool) -> list[str]:
    """The names of the tables in ``path`` that differ from their artefacts (rewritten there when ``write``)."""
    text = Path(path).read_text()
    stale = []

    def fill(m: re.Match) -> str:
        body = render(m["name"], root)
        if body != m["body"]:
            stale.append(m["name"])
        return m.group(1) + body + m.group(4)

    new = BLOCK.sub(fill, text)
    if write and new != text:
        Path(path).write_text(new)
    return stale


def marked_files(root: Path) -> list[Path]:
    """README.md, BENCHMARKS.md and docs/*.md that hold a generated table."""
    candidates = [root / "README.md", root / "BENCHMARKS.md", *sorted((root / "docs").glob("*.md"))]
    return [p for p in candidates if p.is_file() and BLOCK.search(p.read_text())]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Write or check the generated tables of README.md and docs/")
    ap.add_argument("--root", type=Path, default=Path("."))
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--write", action="store_true", help="rewrite the tables in place")
    mode.add_argument("--check", action="store_true", help="only check them (the default)")
    args = ap.parse_args(argv)
    bad = {str(p): s for p in marked_files(args.root) if (s := sync(p, args.root, args.write))}
    for path, names in bad.items():
        print(f"{path}: {'rewrote' if args.write else 'stale'}: {', '.join(names)}", file=sys.stderr)
    return 0 if args.write or not bad else 1


if __name__ == "__main__":
    sys.exit(main())
