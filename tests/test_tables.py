"""Every generated table in README.md, BENCHMARKS.md and docs/ is what its committed artefact gives."""

import json
from pathlib import Path

import pytest

from graspnet_affordance.tables import BLOCK, TABLES, marked_files, render, sync

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("path", marked_files(ROOT), ids=lambda p: p.name)
def test_a_generated_table_is_its_artefacts(path):
    assert sync(path, ROOT, write=False) == [], f"{path}: run python -m graspnet_affordance.tables --write"


def test_every_table_renders_and_the_markers_name_known_tables(tmp_path):
    for name in TABLES:
        assert render(name, ROOT).startswith("| ")
    for path in marked_files(ROOT):
        assert all(m["name"] in TABLES for m in BLOCK.finditer(path.read_text())), path


def test_a_stale_table_is_found_and_rewritten(tmp_path):
    doc = tmp_path / "doc.md"
    doc.write_text("text\n<!-- table: scale -->\n| typed by hand |\n<!-- end table -->\nmore\n")
    assert sync(doc, ROOT, write=False) == ["scale"]
    assert sync(doc, ROOT, write=True) == ["scale"] and sync(doc, ROOT, write=False) == []
    assert doc.read_text().startswith("text\n<!-- table: scale -->\n| objects |") and doc.read_text().endswith("more\n")


# Each renderer against a small planted record: the expected cells are computed here from the planted values.

def _plant(root: Path, rel: str, data) -> None:
    path = root / "docs" / "figures" / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))


def _cells(md: str) -> tuple[list[str], list[list[str]]]:
    """A rendered table as its header and body rows of cells."""
    lines = md.strip().splitlines()
    split = [[c.strip() for c in ln.strip().strip("|").split("|")] for ln in lines]
    assert set(lines[1].replace("|", "")) == {"-"}
    return split[0], split[2:]


def test_the_protograsps_table_counts_the_objects_whose_components_match_their_grasp_types(tmp_path):
    fits = {"mug": {"components": [2, 3, 2], "grasp_labels": [2, 2, 2]},
            "hand_drill": {"components": [1, 4], "grasp_labels": [4, 4]},
            "ball": {"components": [1], "grasp_labels": [1]}}
    _plant(tmp_path, "categorize_panel.json", {"sets": {"default": {"fits": fits}}})
    header, rows = _cells(render("protograsps", tmp_path))
    assert header == ["per object", "mug", "hand drill", "ball", "all"] and len(rows) == 3

    def once(values):  # every object alike: the value once
        return str(values[0]) if len(set(values)) == 1 else ", ".join(map(str, values))

    for k, (c, v) in enumerate(fits.items(), start=1):
        same = sum(a == b for a, b in zip(v["components"], v["grasp_labels"]))
        assert header[k] == c.replace("_", " ")
        assert [rows[0][k], rows[1][k], rows[2][k]] == [once(v["grasp_labels"]), once(v["components"]),
                                                         f"{same} of {len(v['components'])}"]
    agree = sum(a == b for v in fits.values() for a, b in zip(v["components"], v["grasp_labels"]))
    assert rows[2][-1] == f"{agree} of {sum(len(v['components']) for v in fits.values())}" == "4 of 6"
    assert rows[1][1:3] == ["2, 3, 2", "1, 4"] and rows[0][1:3] == ["2", "4"]


def test_the_training_folds_table_shows_the_default_rule_on_the_default_set(tmp_path):
    rule, other = "ratio 0.7 per type", "ratio 0.5"
    curve = {str(n): {"ari": 0.1 * n, "rand": 0.5 + 0.05 * n, "clusters": 10 + n} for n in (9, 1, 3)}
    curves = {"default": {rule: curve, other: {n: {"ari": 0.123456, "rand": 0.123456, "clusters": 99} for n in curve}},
              "hard": {rule: {"1": {"ari": 0.987654, "rand": 0.5, "clusters": 98}}}}
    _plant(tmp_path, "categorize_panel.json", {"default_rule": rule, "sets": {"default": {"categories": 7}}})
    _plant(tmp_path, "categorize_panel_folds.json", {"curves": curves})
    md = render("categorize-training-folds", tmp_path)
    header, rows = _cells(md)
    counts = sorted(curve, key=int)
    assert header == ["training folds"] + counts == ["training folds", "1", "3", "9"]
    assert rows[0] == ["adjusted Rand index"] + [f"{curve[n]['ari']:.3f}" for n in counts]
    assert rows[1] == ["Rand index"] + [f"{curve[n]['rand']:.3f}" for n in counts]
    assert rows[2] == ["clusters found (7 categories)"] + [str(curve[n]["clusters"]) for n in counts]
    assert "0.123" not in md and "0.988" not in md and "98" not in md  # neither the other rule nor another set


def _sweep(views: int, seed: int, folds: int = 5) -> dict:
    from graspnet_affordance.evaluation.waterfall import POOLED, WATERFALL

    pooled = {r: max(views - 7 * i - seed, 0) if i else views for i, r in enumerate(WATERFALL)}
    cats = {"mug": {"top1_precision": 0.1 + 0.01 * seed, "top1_precision_sd": 0.02, "coverage": 0.4,
                    "top1_above_baselines": {"random_orientation": True, "random_boxes": True}},
            "ball": {"top1_precision": 0.5, "top1_precision_sd": 0.1, "coverage": 0.6,
                     "top1_above_baselines": {"random_orientation": False, "random_boxes": True}},
            "glass": {"top1_precision": 0.3, "top1_precision_sd": 0.2, "coverage": 0.25,
                      "top1_above_baselines": {"random_orientation": True, "random_boxes": False}}}
    prec = [v["top1_precision"] for v in cats.values()]
    return {"folds": folds, "waterfall": {POOLED: pooled, "mug": {"views": views - 3}},
            "orientation_of_location_right_top1": {POOLED: {"views": 40 + seed, "orientation_right": 10 + seed,
                                                            "share": (10 + seed) / (40 + seed)}},
            "mean_top1_precision": sum(prec) / len(prec), "categories": cats}


def test_the_detector_waterfall_sets_the_baseline_beside_one_other_sweep(tmp_path):
    from graspnet_affordance.evaluation.waterfall import LABELS, POOLED, WATERFALL

    def expect(rows, col, rec):
        pooled = rec["waterfall"][POOLED]
        for r, row in zip(WATERFALL, rows):
            n = pooled[r]
            assert row[0] == LABELS[r]
            assert row[col] == (f"{n:,}" if r == "views" else f"{n:,} ({n / pooled['views']:.2f})")
        o = rec["orientation_of_location_right_top1"][POOLED]
        assert rows[len(WATERFALL)][col] == f"{o['orientation_right']} of {o['views']} ({o['share']:.2f})"
        prec = [v["top1_precision"] for v in rec["categories"].values()]
        assert rows[len(WATERFALL) + 1][col] == f"{sum(prec) / len(prec):.2f}"

    sweeps = {"old": _sweep(1200, 1), "new": _sweep(1200, 4, folds=4)}
    _plant(tmp_path, "detector/loo_detector.json", {"baseline": "old", "sweeps": {"old": sweeps["old"]}})
    header, rows = _cells(render("detector-waterfall", tmp_path))  # the baseline alone
    assert header[1:] == ["`old` (baseline, 5 folds)"] and len(rows) == len(WATERFALL) + 2
    expect(rows, 1, sweeps["old"])
    assert rows[0][1] == "1,200"

    _plant(tmp_path, "detector/loo_detector.json", {"baseline": "old", "sweeps": sweeps})
    header, rows = _cells(render("detector-waterfall", tmp_path))
    assert header[1:] == ["`old` (baseline, 5 folds)", "`new` (4 folds)"]
    expect(rows, 1, sweeps["old"])
    expect(rows, 2, sweeps["new"])

    three = {"old": sweeps["old"], "other": _sweep(900, 2), "new": sweeps["new"]}
    _plant(tmp_path, "detector/loo_detector.json", {"baseline": "old", "default": "new", "sweeps": three})
    header, rows = _cells(render("detector-waterfall", tmp_path))  # `default` names the sweep beside the baseline
    assert header[1:] == ["`old` (baseline, 5 folds)", "`new` (4 folds)"]
    expect(rows, 2, three["new"])

    # `clutter` names a third column: the default banks on cluttered test views without background images
    _plant(tmp_path, "detector/loo_detector.json", {"baseline": "old", "default": "new", "clutter": "other",
                                                    "sweeps": three})
    header, rows = _cells(render("detector-waterfall", tmp_path))
    assert header[1:] == ["`old` (baseline, 5 folds)", "`new` (4 folds)",
                          "`other` (cluttered, no background images, 5 folds)"]
    expect(rows, 3, three["other"])
    _plant(tmp_path, "detector/loo_detector.json", {"baseline": "old", "clutter": "gone", "sweeps": three})
    with pytest.raises(KeyError, match="clutter sweep 'gone'"):
        render("detector-waterfall", tmp_path)


def test_the_detector_categories_rank_by_top1_precision_and_count_those_above_every_baseline(tmp_path):
    def expect(name, rec):
        header, rows = _cells(render("detector-categories", tmp_path))
        assert header[0] == f"category (`{name}`, {rec['folds']} folds)"
        cats = rec["categories"]
        order = sorted(cats, key=lambda c: -cats[c]["top1_precision"])
        assert [r[0] for r in rows[:-1]] == order
        for c, row in zip(order, rows):
            v, tests = cats[c], cats[c]["top1_above_baselines"]
            failed = [b.replace("_", " ") for b in tests if not tests[b]]
            views = rec["waterfall"].get(c, {}).get("views")
            assert row[1] == ("-" if views is None else f"{views:,}")
            assert row[2] == f"{v['top1_precision']:.2f} ± {v['top1_precision_sd']:.2f}"
            assert row[3] == f"{v['coverage']:.2f}"
            assert row[4] == ("yes" if not failed else f"no ({', '.join(failed)})")
        above = sum(all(v["top1_above_baselines"].values()) for v in cats.values())
        prec = [v["top1_precision"] for v in cats.values()]
        assert rows[-1] == ["mean over the categories", "", f"{sum(prec) / len(prec):.2f}", "",
                            f"{above} of {len(cats)}"]
        return rows

    base, new = _sweep(1000, 1), _sweep(1000, 50, folds=3)
    _plant(tmp_path, "detector/loo_detector.json", {"baseline": "base", "sweeps": {"base": base, "new": new}})
    rows = expect("base", base)  # no `default`: the baseline
    assert [r[0] for r in rows[:3]] == ["ball", "glass", "mug"] and rows[-1][-1] == "1 of 3"
    _plant(tmp_path, "detector/loo_detector.json",
           {"baseline": "base", "default": "new", "sweeps": {"base": base, "new": new}})
    rows = expect("new", new)
    assert rows[0][0] == "mug"  # 0.60 now leads


def test_the_detector_sweeps_table_has_a_row_per_sweep_with_its_comparison_to_the_baseline(tmp_path):
    from graspnet_affordance.evaluation.waterfall import POOLED

    base, new = _sweep(1000, 1), _sweep(1000, 7, folds=4)
    base.update(seconds_per_view_median=0.25, seconds_per_view_max=3.5)
    new["against_baseline"] = {"all": {"only_a": 11, "only_b": 42, "mcnemar_p": 2.2e-5}}
    _plant(tmp_path, "detector/loo_detector.json",
           {"baseline": "base", "default": "new", "sweeps": {"base": base, "new": new}})
    header, rows = _cells(render("detector-sweeps", tmp_path))
    assert len(header) == 7 and [r[0] for r in rows] == ["`base`", "`new`"]
    for row, rec, folds in zip(rows, (base, new), ("5", "4")):
        w = rec["waterfall"][POOLED]
        o = rec["orientation_of_location_right_top1"][POOLED]
        prec = [v["top1_precision"] for v in rec["categories"].values()]
        assert row[1] == folds
        assert row[2] == f"{w['top1_correct']:,} ({w['top1_correct'] / w['views']:.2f})"
        assert row[3] == f"{sum(prec) / len(prec):.2f}"
        assert row[4] == f"{o['orientation_right']} of {o['views']} ({o['share']:.2f})"
    assert rows[0][5] == "0.25, 3.50" and rows[1][5] == "-, -"  # a record without the per-view seconds
    assert rows[0][6] == "(baseline)" and rows[1][6] == "42 / 11 (p = 2.2e-05)"


def test_table71_seed_sets_each_variant_beside_the_seeds(tmp_path):
    def entry(share, seeded):
        return {"right": round(82 * share), "images": 82, "share": share, "seed_right": seeded}

    variants = {f"{h}_{m}": {model: entry(0.1 * (i + 1) + 0.01 * j + (0.3 if h == "window" else 0), 10 * i + j)
                             for i, model in enumerate(("mug", "handle", "top"))}
                for h in ("hough", "window") for j, m in enumerate(("single", "stereo"))}
    seed = {"hough": {"mug": [0.78, 0.8], "handle": [0.28, 0.22], "top": [0.11, 0.24]},
            "window": {"mug": [0.73, 0.76], "handle": [0.4, 0.7], "top": [0.48, 0.74]}}
    _plant(tmp_path, "world/table71_seed.json", {"variants": variants, "seed_table_7_1": seed, "test_images": 82,
                                                 "models": ["mug", "handle", "top"]})
    header, rows = _cells(render("table71-seed", tmp_path))
    assert header[2] == "single (of 82 images)" and len(rows) == 6
    for row in rows:
        h = "hough" if row[0] == "Hough" else "window"
        a, b = variants[f"{h}_single"][row[1]], variants[f"{h}_stereo"][row[1]]
        assert row[2:] == [f"{a['share']:.2f} ({a['right']})", f"{b['share']:.2f} ({b['right']})",
                           f"{seed[h][row[1]][0]:.2f}", f"{seed[h][row[1]][1]:.2f}",
                           f"{a['seed_right']} / {b['seed_right']}"]
    assert [r[1] for r in rows] == ["mug", "handle", "top"] * 2


def test_the_resolution_curve_has_one_row_per_size_and_condition(tmp_path):
    def rec(w, h, px, bg, base):
        variants = {f"hough_{m}": {**{model: {"share": base + 0.1 * k + (0.05 if m == "stereo" else 0)}
                                      for k, model in enumerate(("mug", "handle", "top"))},
                                   "seconds_per_pair": w / 1000 + (0.5 if m == "stereo" else 0)}
                    for m in ("single", "stereo")}
        return {"spec": {"image_width": w, "image_height": h}, "mug_height_px_median": px,
                "test_background_images": bg, "variants": variants, "models": ["mug", "handle", "top"]}

    planted = {"table71_seed_hough_1280x960": rec(1280, 960, 170.0, False, 0.3),
               "table71_seed_hough": rec(640, 480, 85.0, False, 0.2),
               "table71_seed_background_hough_320x240": rec(320, 240, 42.0, True, 0.1)}
    for name, r in planted.items():
        _plant(tmp_path, f"world/{name}.json", r)
    _plant(tmp_path, "world/table71_seed.json", rec(640, 480, 85.0, False, 0.9))  # not a curve file
    header, rows = _cells(render("table71-resolution", tmp_path))
    assert header[:3] == ["image size", "mug height (px, median)", "background images"]
    assert [r[:3] for r in rows] == [["640 x 480", "85", "no"], ["1280 x 960", "170", "no"], ["320 x 240", "42", "yes"]]
    assert rows[1][3:] == ["0.30 / 0.35", "0.40 / 0.45", "0.50 / 0.55", "1.28 / 1.78"]
    assert "0.90" not in " ".join(c for r in rows for c in r)


def test_the_box_rule_table_sets_the_earlier_rule_beside_the_current_one(tmp_path):
    models = ["mug", "handle", "top"]
    keys = [f"{h}_{m}" for h in ("hough", "window") for m in ("single", "stereo")]

    def rec(offset):  # every (variant, model) its own count: offset + 10 x variant + model
        return {"test_images": 82, "models": models,
                "variants": {k: {m: {"right": offset + 10 * i + j, "share": (offset + 10 * i + j) / 82}
                                 for j, m in enumerate(models)} for i, k in enumerate(keys)}}

    files = {"world/box_rule_2026_12_24/table71_seed.json": 0, "world/table71_seed.json": 1,
             "world/box_rule_2026_12_24/table71_seed_background.json": 2, "world/table71_seed_background.json": 3}
    for rel, offset in files.items():
        _plant(tmp_path, rel, rec(offset))
    header, rows = _cells(render("table71-box-rule", tmp_path))
    assert header[2] == "earlier rule, clutter (of 82)" and len(rows) == 12
    assert rows[0][:2] == ["Hough, single", "mug"] and rows[-1][:2] == ["sliding window, stereo", "top"]
    for i, row in enumerate(rows):
        base = 10 * (i // 3) + i % 3
        assert row[2:] == [f"{base + o} ({(base + o) / 82:.2f})" for o in range(4)]
