"""Render the default synthetic data set's image triplets; time, disk size and region accuracy.

    python benchmarks/render_dataset.py [--views 12] [--workers 2] [--root DIR] [--agreement-objects 1]
    python benchmarks/render_dataset.py --figures-from DIR   # docs/figures from a rendered DIR
    python benchmarks/render_dataset.py --world photo --no-agreement   # the photo world (docs/world.md)

1. generate() the default spec (10 categories x 5 objects), add_images() at --views, timing it
   and measuring the size of root/images;
2. Algorithm 1 on every imaged triplet, box IoU against the renderer's exact contact masks,
   per category (reference: the exact mask's box, specks under 5 pixels dropped; images with
   fewer than 30 visible contact pixels are counted apart: there the extractor should find none);
3. ground-truth box synthesis coverage on the default set, and synthesised-vs-extracted
   agreement on a second set with two demonstrations per view (samples_per_type=240, the first
   --agreement-objects objects per category), where every image has same-type neighbours.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np

from graspnet_affordance.data.format import read_dataset, write_dataset
from graspnet_affordance.detection.images import ImageDataModule
from graspnet_affordance.synthetic.generator import SyntheticSpec, generate
from graspnet_affordance.synthetic.images import add_images
from graspnet_affordance.vision.boxes import BoxSamples, BoxSynthesis, box_from_mask, box_iou, synthesize_boxes


def _reference_box(mask):
    n, lab, st, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    keep = [k for k in range(1, n) if st[k, cv2.CC_STAT_AREA] >= 5]
    return box_from_mask(np.isin(lab, keep)) if keep else None


def _du(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def _crop(img, centre, half=(40, 50), zoom=3):
    cy, cx = int(centre[1]), int(centre[0])
    H, W = img.shape[:2]
    y0, x0 = min(max(cy - half[0], 0), H - 2 * half[0]), min(max(cx - half[1], 0), W - 2 * half[1])
    c = img[y0:y0 + 2 * half[0], x0:x0 + 2 * half[1]]
    return cv2.resize(c, None, fx=zoom, fy=zoom, interpolation=cv2.INTER_NEAREST), (x0, y0)


def make_figures(root: Path, out: Path) -> None:
    """docs/figures: triplets with extracted (green) and exact (red) regions; aspect clusters of mugs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    dm = ImageDataModule(read_dataset(root), workers=2)
    dm.setup()
    d = dm.data
    rows = []
    rng = np.random.default_rng(0)
    for cat in ("mug", "spray_bottle", "hammer", "hand_drill", "wine_bottle", "bowl"):
        cand = np.flatnonzero((d.category == cat) & np.isfinite(dm.region_boxes[:, 0]).all(-1))
        if len(cand):
            rows.append(int(rng.choice(cand)))
    tiles = []
    for i in rows:
        imgs = [cv2.imread(str(d.image_path(f"img_{k}_left", i)))[..., ::-1] for k in ("bg", "obj", "grasp")]
        box = dm.region_boxes[i, 0]
        exact = _reference_box(cv2.imread(str(root / d.extra_columns["mask_contact_left"][i]), 0) > 0)
        centre = 0.5 * (box[:2] + box[2:])
        crops = []
        for k, im in enumerate(imgs):
            c, (x0, y0) = _crop(im, centre)
            c = np.ascontiguousarray(c)
            if k == 2:
                for b, col in ((exact, (255, 0, 0)), (box, (0, 255, 0))):
                    if b is not None:
                        p0 = (int((b[0] - x0) * 3), int((b[1] - y0) * 3))
                        p1 = (int((b[2] - x0) * 3) - 1, int((b[3] - y0) * 3) - 1)
                        cv2.rectangle(c, p0, p1, col, 2)
            crops.append(c)
        tiles.append(np.concatenate(crops, 1))
    cv2.imwrite(str(out / "triplets.png"), np.concatenate(tiles, 0)[..., ::-1])

    # Fig. 7.3: aspect sphere of the five mugs (canonical frames), handle vs top grasp.
    objs = d.meta["synthetic"]["objects"]
    import torch

    from graspnet_affordance.vision.aspects import camera_in_object

    sel = np.flatnonzero((d.category == "mug") & (dm.aspect_cluster >= 0))
    fp = torch.tensor([objs[o]["sensor_in_canonical"]["p"] for o in d.object_id[sel]], dtype=torch.float64)
    fq = torch.tensor([objs[o]["sensor_in_canonical"]["q"] for o in d.object_id[sel]], dtype=torch.float64)
    u, _ = camera_in_object(torch.tensor(d.obj_p[sel]), torch.tensor(d.obj_q[sel]), fp, fq, centre=fp)
    u = u.numpy()
    fig = plt.figure(figsize=(11, 5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    frags = []
    for label, base, hi in (("handle", "red", "cyan"), ("top", "blue", "green")):
        m = d.grasp_label[sel] == label
        cl = dm.aspect_cluster[sel]
        vals, counts = np.unique(cl[m], return_counts=True)
        pick = vals[np.argmax(counts)]
        h = m & (cl == pick)
        ax.scatter(*u[m & ~h].T, c=base, s=8, label=f"{label} grasp")
        ax.scatter(*u[h].T, c=hi, s=22, label=f"{label}: one aspect cluster")
        frags.append([(sel[k]) for k in np.flatnonzero(h)][:6])
    ax.set_box_aspect((1, 1, 1))
    ax.set(xlim=(-1, 1), ylim=(-1, 1), zlim=(-1, 1), xlabel="x", ylabel="y", zlabel="z (symmetry axis)")
    ax.legend(loc="upper left", fontsize=7)
    ax.set_title("aspect sphere of the mugs (canonical frames)")
    for r, rws in enumerate(frags):
        for c, i in enumerate(rws):
            img = cv2.imread(str(d.image_path("img_obj_left", i)))[..., ::-1]
            x0, y0, x1, y1 = dm.region_boxes[i, 0].astype(int)
            pad = 4
            frag = img[max(y0 - pad, 0):y1 + pad, max(x0 - pad, 0):x1 + pad]
            a = fig.add_subplot(4, 12, 7 + 12 * r + c + (24 if r else 12))
            a.imshow(frag)
            a.axis("off")
    fig.savefig(out / "aspect_clusters.png", dpi=110, bbox_inches="tight")
    plt.close(fig)


def agreement(objects: int, views: int, workers: int, noise_free: bool, neighbours: tuple = (1,),
              world: str = "primitive") -> None:
    """Synthesised (nearest other demonstration of the same type) vs extracted boxes."""
    agree_root = Path(tempfile.mkdtemp(prefix="agree-bench-"))
    noise = {"position_noise": 0.0, "orientation_noise_deg": 0.0, "girdle_jitter_deg": 0.0} if noise_free else {}
    spec = SyntheticSpec(objects_per_category=objects, samples_per_type=240, world=world, **noise)
    a = add_images(generate(spec), agree_root, views_per_type=views, workers=workers, progress=False)
    write_dataset(a, agree_root)
    adm = ImageDataModule(read_dataset(agree_root), workers=workers)
    adm.setup()
    ad = adm.data
    _, gi = np.unique(np.char.add(np.char.add(ad.category, "/"), ad.grasp_label), return_inverse=True)
    rows = np.flatnonzero(np.isfinite(adm.region_boxes[:, 0]).all(-1))
    up = np.array([ad.meta["synthetic"]["objects"][o]["grasp_types"][g]["placement"] == "upside_down"
                   for o, g in zip(ad.object_id, ad.grasp_label, strict=True)])
    what = "noise-free demonstrations" if noise_free else "default demonstration noise"
    for k in neighbours:
        syn = synthesize_boxes(BoxSamples(adm.region_boxes, ad.object_id, gi, ad.obj_p, ad.obj_q, up),
                               np.stack([ad.camera.P_left, ad.camera.P_right]), targets=rows,
                               n_types=len(adm.vocabulary), config=BoxSynthesis(exclude_self=True, neighbours=k))
        iou = box_iou(syn.boxes[np.arange(len(rows)), gi[rows]], adm.region_boxes[rows])
        both = np.isfinite(iou)
        print(f"synthesised vs extracted ({what}; {objects} object(s) per category, 240 samples per type; "
              f"{k} neighbour(s)): {both.sum()} image boxes, median IoU {np.median(iou[both]):.3f}, "
              f"IoU>=0.5 {np.mean(iou[both] >= 0.5):.2f}")
    shutil.rmtree(agree_root, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--figures-from", type=Path, default=None)
    ap.add_argument("--figures", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "figures")
    ap.add_argument("--views", type=int, default=12)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--root", type=Path, default=None)
    ap.add_argument("--agreement-objects", type=int, default=1)
    ap.add_argument("--agreement-only", action="store_true", help="skip the default data set")
    ap.add_argument("--neighbours", type=lambda x: tuple(int(v) for v in x.split(",")), default=(1,),
                    help="synthesis neighbours to compare, e.g. 1,3,5")
    ap.add_argument("--no-agreement", action="store_true", help="skip the agreement data sets")
    ap.add_argument("--evaluate", action="store_true", help="reuse the images already rendered in --root")
    ap.add_argument("--noise", type=float, default=None, help="sensor noise std (default: add_images' default)")
    ap.add_argument("--world", default="primitive", help="the synthetic world: primitive or photo")
    args = ap.parse_args()
    if args.agreement_only:
        for noise_free in (False, True):
            agreement(args.agreement_objects, args.views, args.workers, noise_free, args.neighbours, args.world)
        return
    if args.figures_from is not None:
        make_figures(args.figures_from, args.figures)
        return
    root = args.root or Path(tempfile.mkdtemp(prefix="render-bench-"))
    if not args.evaluate:
        shutil.rmtree(root, ignore_errors=True)
        data = generate(SyntheticSpec(world=args.world))
        t0 = time.perf_counter()
        noise = {} if args.noise is None else {"noise_std": args.noise}
        data = add_images(data, root, views_per_type=args.views, workers=args.workers, **noise)
        t_render = time.perf_counter() - t0
        write_dataset(data, root)
        n_img = int((data.images["img_grasp_left"] != "").sum())
        print(f"samples {len(data)}, imaged {n_img} ({args.views} views per type), workers {args.workers}, "
              f"noise std {data.meta['vision']['noise_std']}")
        print(f"render time {t_render:.1f} s ({t_render / n_img * 1000:.0f} ms per sample, 4 images + 2 masks)")
        csv_mib = (root / "samples.csv").stat().st_size / 2**20
        print(f"disk: images {_du(root / 'images') / 2**20:.1f} MiB, samples.csv {csv_mib:.1f} MiB")

    t0 = time.perf_counter()
    dm = ImageDataModule(read_dataset(root), workers=args.workers)
    dm.setup()
    t_setup = time.perf_counter() - t0
    d = dm.data
    per_cat, none_small = defaultdict(list), []
    for i in np.flatnonzero(d.images["img_grasp_left"] != ""):
        for v, s in enumerate(("left", "right")):
            m = cv2.imread(str(root / d.extra_columns[f"mask_contact_{s}"][i]), cv2.IMREAD_GRAYSCALE) > 0
            if m.sum() < 30:
                none_small.append(bool(np.isnan(dm.region_boxes[i, v]).any()))
                continue
            iou = box_iou(dm.region_boxes[i, v], _reference_box(m))
            per_cat[str(d.category[i])].append(0.0 if np.isnan(iou) else float(iou))
    print(f"\nregion extraction + aspects + GT boxes (ImageDataModule.setup): {t_setup:.1f} s")
    print(f"{'category':18s} {'images':>6s} {'median IoU':>10s} {'IoU>=0.5':>8s}")
    allv = []
    for c, v in per_cat.items():
        allv += v
        print(f"{c:18s} {len(v):6d} {np.median(v):10.3f} {np.mean(np.array(v) >= 0.5):8.2f}")
    print(f"{'all':18s} {len(allv):6d} {np.median(allv):10.3f} {np.mean(np.array(allv) >= 0.5):8.2f}")
    print(f"images with < 30 visible contact pixels: {len(none_small)}, extractor found none in "
          f"{np.mean(none_small):.2f} of them")
    gt = dm.gt_boxes[..., 0, :]
    own = np.zeros(gt.shape[:2], bool)
    _, gidx = np.unique(np.char.add(np.char.add(d.category, "/"), d.grasp_label), return_inverse=True)
    own[np.arange(len(dm.test_rows)), gidx[dm.test_rows]] = True
    same_obj = np.array([[v.split("/")[0] == d.category[i] for v in dm.vocabulary] for i in dm.test_rows])
    other = same_obj & ~own
    print(f"GT boxes synthesised for {np.isfinite(gt[other]).all(-1).mean():.2f} of (image, other type of "
          f"its object) pairs; clusters: {len(dm.clusters)} (group, aspect) sets")

    for noise_free in () if args.no_agreement else (False, True):
        agreement(args.agreement_objects, args.views, args.workers, noise_free, args.neighbours, args.world)
    if args.root is None:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
