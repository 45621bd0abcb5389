"""Table 7.1 as the seed ran it (§7.3.3): three mug models from 12 boxed single images, 41 cluttered test pairs.

The seed learned three shape models, the whole mug, its handle and its top, from 12 single-view training
images of different mugs with hand-drawn boxes and 2 negative images, and tested them on 41 stereo pairs
of novel mugs in a cluttered scene: Hough or sliding-window seeds, each image alone (single) or the pair
under the stereo constraint (stereo), the share of the 82 images whose best match is right.

Here: the generator's photo world, 53 mugs (``SPEC``: 640x480, 5 distractors per scene, one protocol view per
grasp type, the frontal one: tilt about 10 degrees, handle to the side), the handle grasp type's object
image of each; mugs 1-12 train (left image, background suppressed as every training view is), mugs 13-53 test
(both images, no background image: the clutter stays). The boxes are the generator's ground truth
(``synthetic.parts.region_boxes``: visible pixels of the whole mug, of its handle part, of its rim band and
opening), standing in for the hand-drawn ones; the 2 negative images are two training scenes' background
images (clutter, no mug). A match is right where its box has IoU > 0.5 with the region's box in that image.

    python experiments/table71_seed.py --out outputs/table71_seed

Writes ``table71_seed.json`` (per variant and model the images right of 82, the share, seconds per pair; the
seed's table beside it), ``table71_seed.md`` and ``table71_seed.png`` (one test pair's best matches for each
variant). ``--data DIR`` reads the mug set from DIR (written by an earlier run's ``--out``/mugs); ``--background``
tests with the background images (the clutter greyed out), a diagnosis: ``table71_seed_background.*``;
``--size WxH`` renders and tests at another image size (the resolution curve; files named ``_WxH``), and
``--hypotheses hough`` runs the Hough variants only (files named ``_hough``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from graspnet_affordance.data.format import read_dataset
from graspnet_affordance.data.images import read_view
from graspnet_affordance.detection import DetectionConfig, LearningConfig, PASConfig, ProposerConfig, WindowConfig
from graspnet_affordance.detection.boxed import BoxedImage, best_boxes, learn_boxed_bank, with_boxed_windows
from graspnet_affordance.detection.match import image_pas
from graspnet_affordance.evaluation.variants import SEED_TABLE
from graspnet_affordance.io import atomic_write_text
from graspnet_affordance.proposer import workspace_disparity
from graspnet_affordance.synthetic.generator import SyntheticSpec, write_synthetic
from graspnet_affordance.synthetic.parts import REGIONS, region_boxes
from graspnet_affordance.vision.boxes import box_iou

SPEC = SyntheticSpec(categories=["mug"], objects_per_category=53, views_per_type=1, world="photo", distractors=5,
                     image_width=640, image_height=480, seed=120)
N_TRAIN, N_NEGATIVE, IOU = 12, 2, 0.5
MODELS = {"whole": "mug", "handle": "handle", "top": "top"}  # region -> the seed's model name
VARIANTS = [(h, m) for h in ("hough", "window") for m in ("single", "stereo")]


def mug_set(out: Path, data: str | None, spec: SyntheticSpec = SPEC):
    """The mug data set: ``data`` if given (its manifest must be ``spec``'s), else written once into ``out/mugs``
    (``out/mugs_WxH`` at another image size than SPEC's)."""
    size = (spec.image_width, spec.image_height)
    default = size == (SPEC.image_width, SPEC.image_height)
    root = Path(data) if data else out / ("mugs" if default else f"mugs_{size[0]}x{size[1]}")
    if not (root / "manifest.json").is_file():
        write_synthetic(spec, root, progress=True)
    manifest = json.loads((root / "manifest.json").read_text())
    if manifest["digest"] != spec.digest():
        raise SystemExit(f"{root}: another synthetic spec ({manifest['digest']}, want {spec.digest()})")
    return read_dataset(root)


def chosen_rows(d) -> tuple[list[int], list[int]]:
    """Per mug its handle grasp type's imaged row; the first N_TRAIN mugs train, the rest test."""
    rows = {}
    for r in np.flatnonzero(d.images["img_obj_left"] != ""):
        if str(d.grasp_label[r]) == "handle":
            rows.setdefault(str(d.object_id[r]), int(r))
    order = sorted(rows, key=lambda o: int(o.rsplit("_", 1)[1]))
    return [rows[o] for o in order[:N_TRAIN]], [rows[o] for o in order[N_TRAIN:]]


def disparity_range(d) -> tuple[float, float]:
    """The workspace's disparities (the proposer's depth range) widened by a pixel."""
    lo, hi = workspace_disparity(d.camera, ProposerConfig())
    return lo - 1.0, hi + 1.0


def learn(d, train: list[int], boxes: dict, pas: PASConfig, learning: LearningConfig, windows: bool = True):
    """The three-model bank with (``windows``) its window classifiers, from the training mugs' left images."""
    contours = {r: image_pas(read_view(d, "img_obj_left", r), read_view(d, "img_bg_left", r), pas) for r in train}
    training = {name: [BoxedImage(contours[r], boxes[r][k, 0]) for r in train if np.isfinite(boxes[r][k, 0]).all()]
                for k, name in enumerate(REGIONS)}
    bank = learn_boxed_bank(training, "mug", learning, DetectionConfig(), pas, tuple(d.camera.image_size))
    if not windows:
        return bank, training
    noclip = PASConfig(**{**asdict(pas), "suppress_background": False, "suppress_shadow": False})
    negatives = [image_pas(read_view(d, "img_bg_left", r), None, noclip) for r in train[:N_NEGATIVE]]
    return with_boxed_windows(bank, training, negatives, learning, WindowConfig()), training


def run(d, bank, test: list[int], boxes: dict, pas: PASConfig, background: bool = False,
        variants=VARIANTS) -> tuple[dict, dict]:
    """Per variant and model the right images (of 2 x len(test)) and seconds per pair; and each variant's
    boxes (M, T, 2, 4) for the figure. ``background``: the test views' background images grey out the clutter."""
    disparity = disparity_range(d)
    bg = (lambda s, r: read_view(d, f"img_bg_{s}", r)) if background else (lambda s, r: None)
    test_pas = {r: [image_pas(read_view(d, f"img_obj_{s}", r), bg(s, r), pas) for s in ("left", "right")]
                for r in test}
    names = [g.partition("/")[2] for g in bank.group]
    table, found = {}, {}
    for hyp, mode in variants:
        right = np.zeros((len(names), len(test), 2), bool)
        seeded = np.zeros_like(right)  # some seed's box already right (IoU > 0.5)
        got = np.full((len(names), len(test), 2, 4), np.nan)
        started = time.perf_counter()
        for t, r in enumerate(test):
            match = best_boxes(bank, *test_pas[r], mode, hyp, disparity)
            got[:, t] = match.box.numpy()
            truth = boxes[r][[REGIONS.index(n) for n in names]]  # (M, 2, 4)
            with np.errstate(invalid="ignore"):
                right[:, t] = np.nan_to_num(box_iou(got[:, t], truth), nan=0.0) > IOU
                seeded[:, t] = (np.nan_to_num(box_iou(match.seed_boxes.numpy(), truth[:, :, None]), nan=0.0)
                                > IOU).any(-1)
        seconds = (time.perf_counter() - started) / len(test)
        key = f"{hyp}_{mode}"
        table[key] = {MODELS[n]: {"right": int(right[m].sum()), "images": int(right[m].size),
                                  "share": float(right[m].mean()), "seed_right": int(seeded[m].sum())}
                      for m, n in enumerate(names)}
        table[key]["seconds_per_pair"] = round(seconds, 3)
        found[key] = got
        print(key, {MODELS[n]: table[key][MODELS[n]]["share"] for n in names}, f"{seconds:.2f} s/pair", flush=True)
    return table, found


def markdown(table: dict, n_images: int) -> str:
    lines = ["| seeds | model | single | stereo | the seed's single | the seed's stereo | images with a seed box "
             "right (single / stereo) |", "|---|---|---|---|---|---|---|"]
    for hyp in [h for h in ("hough", "window") if f"{h}_single" in table]:
        for model in MODELS.values():
            s, st = table[f"{hyp}_single"][model], table[f"{hyp}_stereo"][model]
            seed = SEED_TABLE[hyp][model]
            lines.append(f"| {'Hough' if hyp == 'hough' else 'sliding window'} | {model} | {s['share']:.2f} "
                         f"({s['right']} of {n_images}) | {st['share']:.2f} ({st['right']} of {n_images}) | "
                         f"{seed[0]:.2f} | {seed[1]:.2f} | {s['seed_right']} / {st['seed_right']} |")
    return "\n".join(lines) + "\n"


def figure(d, test: list[int], boxes: dict, found: dict, names: list[str], path: Path) -> None:
    """The first test pair's left image per variant with every model's best box (solid) and the truth (dashed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from graspnet_affordance import plots

    r = test[0]
    img = read_view(d, "img_obj_left", r)
    fig, axes = plt.subplots(1, len(found), figsize=(4.2 * len(found), 3.4))
    colours = {"whole": "tab:blue", "handle": "tab:orange", "top": "tab:green"}
    for ax, (key, got) in zip(np.atleast_1d(axes), found.items(), strict=True):
        ax.imshow(img)
        for m, name in enumerate(names):
            for b, style in ((got[m, 0, 0], "-"), (boxes[r][REGIONS.index(name), 0], "--")):
                if np.isfinite(b).all():
                    ax.add_patch(plt.Rectangle(b[:2], *(b[2:] - b[:2]), fill=False, ls=style, lw=1.5,
                                               color=colours[name]))
        ax.set_title(key.replace("_", ", "), fontsize=9)
        ax.axis("off")
    fig.suptitle(f"{d.sample_id[r]}: best match per model (solid), truth (dashed); blue mug, orange handle, "
                 "green top", fontsize=9)
    plots.save(fig, path)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--data", help="the mug data set written by an earlier run (default: OUT/mugs)")
    ap.add_argument("--background", action="store_true", help="test with the views' background images (the clutter "
                    "greyed out; a diagnosis, not the seed's protocol): writes table71_seed_background.*")
    ap.add_argument("--size", default=f"{SPEC.image_width}x{SPEC.image_height}",
                    help="image size WxH (the resolution curve; another size than 640x480 names its files _WxH)")
    ap.add_argument("--hypotheses", nargs="+", default=["hough", "window"], choices=["hough", "window"])
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(0)
    w, h = (int(v) for v in args.size.lower().split("x"))
    spec = dataclasses.replace(SPEC, image_width=w, image_height=h)
    d = mug_set(out, args.data, spec)
    train, test = chosen_rows(d)
    boxes = {r: region_boxes(d, r)[0] for r in train + test}
    pas, learning = PASConfig(), LearningConfig()
    bank, training = learn(d, train, boxes, pas, learning, "window" in args.hypotheses)
    table, found = run(d, bank, test, boxes, pas, args.background, [v for v in VARIANTS if v[0] in args.hypotheses])
    n_images = 2 * len(test)
    mug_px = np.array([boxes[r][REGIONS.index("whole"), 0, 3] - boxes[r][REGIONS.index("whole"), 0, 1] for r in test])
    record = {"variants": table, "seed_table_7_1": SEED_TABLE, "spec": asdict(spec), "train_rows": train,
              "mug_height_px_median": float(np.nanmedian(mug_px)),
              "test_rows": test, "training_images": {MODELS[k]: len(v) for k, v in training.items()},
              "negative_images": N_NEGATIVE, "test_images": n_images, "criterion": f"box IoU > {IOU} with the "
              "region's ground-truth box in the image (synthetic.parts.region_boxes)",
              "models": [MODELS[g.partition("/")[2]] for g in bank.group], "test_background_images": args.background}
    name = "table71_seed_background" if args.background else "table71_seed"
    name += "" if set(args.hypotheses) == {"hough", "window"} else "_" + "_".join(sorted(set(args.hypotheses)))
    name += "" if (w, h) == (SPEC.image_width, SPEC.image_height) else f"_{w}x{h}"
    atomic_write_text(out / f"{name}.json", json.dumps(record, indent=1) + "\n")
    atomic_write_text(out / f"{name}.md", markdown(table, n_images))
    if len(found) == len(VARIANTS):
        figure(d, test, boxes, found, [g.partition("/")[2] for g in bank.group], out / f"{name}.png")
    print(markdown(table, n_images))


if __name__ == "__main__":
    main()
