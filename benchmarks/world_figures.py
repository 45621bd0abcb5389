"""Pictures and render times of the two synthetic worlds (docs/world.md, docs/figures/world/).

    python benchmarks/world_figures.py [--out docs/figures/world] [--time-categories mug,hand_drill] [--views 2]

1. ``old_vs_new.png``: for a few categories, the left background, object and grasp images of one triplet in the
   primitive world (top of each pair of rows) and in the photo world (below), the same category, grasp type and
   protocol view (objects differ: each world draws its own shapes);
2. ``clutter.png``: photo-world triplets with 5 distractors (some in front of the target);
3. render time per triplet (CPU seconds of one process) of both worlds on the same triplets, and the ratio,
   from which the default data set's time scales (docs/world.md).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from graspnet_affordance.synthetic import images as I
from graspnet_affordance.synthetic import photo as PH
from graspnet_affordance.synthetic import render as R
from graspnet_affordance.synthetic.generator import SyntheticSpec, generate

_CATEGORIES = ("mug", "hand_drill", "wine_bottle", "spray_bottle")


def _triplets(world: str, categories, root: Path, distractors: int = 0, views: int = 1, seed: int = 0):
    data = generate(SyntheticSpec(categories=list(categories), objects_per_category=1, seed=seed, world=world))
    out = I.add_images(data, root, views_per_type=views, progress=False, workers=1, distractors=distractors)
    return out


def _row(data, root: Path, i: int) -> np.ndarray:
    ims = [cv2.imread(str(root / data.images[f"img_{k}_left"][i])) for k in ("bg", "obj", "grasp")]
    return np.concatenate(ims, 1)


def _pick(data, category: str, label: str | None = None):
    rows = np.flatnonzero((data.category == category) & (data.images["img_grasp_left"] != ""))
    if label is not None:
        rows = rows[data.grasp_label[rows] == label]
    return int(rows[0]) if len(rows) else None


def old_vs_new(out: Path, tmp: Path) -> None:
    old = _triplets("primitive", _CATEGORIES, tmp / "old")
    new = _triplets("photo", _CATEGORIES, tmp / "new")
    rows = []
    for cat in _CATEGORIES:
        i = _pick(new, cat)
        j = _pick(old, cat, str(new.grasp_label[i]))
        rows += [_row(old, tmp / "old", j), _row(new, tmp / "new", i)]
    cv2.imwrite(str(out / "old_vs_new.png"), np.concatenate(rows, 0))


def clutter(out: Path, tmp: Path) -> None:
    data = _triplets("photo", ("mug", "wine_bottle", "hammer"), tmp / "clutter", distractors=5, seed=1)
    rows = [_row(data, tmp / "clutter", i) for i in np.flatnonzero(data.images["img_grasp_left"] != "")[::2][:4]]
    cv2.imwrite(str(out / "clutter.png"), np.concatenate(rows, 0))


def render_times(categories, views: int, tmp: Path) -> dict:
    """CPU seconds per triplet (4 images, 2 masks, PNG writing) of each world, one process, warm renderer."""
    times = {}
    for world in ("primitive", "photo"):
        data = generate(SyntheticSpec(categories=list(categories), objects_per_category=1, seed=2, world=world))
        rows = np.flatnonzero(I.select_views(data, views, 0))
        om = data.meta["synthetic"]["objects"]
        jobs, _ = I._render_jobs(data, tmp / f"time_{world}", rows, om, 0, 0)
        scene = PH.PhotoScene(seed=0) if world == "photo" else R.TableScene(seed=0)
        t0 = time.process_time()
        I._init_worker(data.camera, scene, 0.0, om, world)
        init = time.process_time() - t0
        I._render_one(jobs[0])
        t0 = time.process_time()
        for job in jobs[1:]:
            I._render_one(job)
        times[world] = ((time.process_time() - t0) / (len(jobs) - 1), init, len(jobs) - 1)
    return times


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "figures" / "world")
    ap.add_argument("--time-categories", default="mug,hand_drill,spray_bottle,wine_bottle,hammer")
    ap.add_argument("--views", type=int, default=2)
    ap.add_argument("--no-figures", action="store_true")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="world-fig-") as d:
        tmp = Path(d)
        if not args.no_figures:
            old_vs_new(args.out, tmp)
            clutter(args.out, tmp)
        t = render_times(args.time_categories.split(","), args.views, tmp)
    for world, (per, init, n) in t.items():
        print(f"{world:9s} {per * 1000:6.0f} ms CPU per triplet over {n} triplets; renderer set-up {init:.1f} s")
    print(f"photo / primitive: {t['photo'][0] / t['primitive'][0]:.2f}")


if __name__ == "__main__":
    main()
