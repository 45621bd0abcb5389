"""PAS extraction per 320x240 image and Hough voting per model, on one CPU thread.

Run: python benchmarks/pas_extraction.py [--images DIR]

``--images DIR``: also time the visual-learning path on 20 object images of an imaged data set
(format v1 directory, e.g. a synthetic set with ``views_per_type > 0``): background suppression with
the triplet's background, then ``extract_pas`` with the visual-learning settings (``PAS_OPTIONS``).

Images: synthetic "rendered-looking" scenes (filled ellipses, polygons and striped
rectangles on a noisy background, drawn with OpenCV), plus the background frames of
``graspnet_affordance.synthetic.render`` when that renderer runs here. Hough voting:
M models of K = 40 PAS against the PAS of one image soft-assigned to 30 types, in
one batched call versus a loop of single-model calls, in 3-D and 4-D.
"""

from __future__ import annotations

import math
import time

import cv2
import numpy as np
import torch
from _timing import median_seconds

from graspnet_affordance.matching.hough import HoughGrid, ImagePAS, ModelPAS, hough_hypotheses
from graspnet_affordance.vision.codebook import learn_codebook, soft_assign
from graspnet_affordance.vision.edges import chain_edgels, chain_segments, edge_map
from graspnet_affordance.vision.pas import describe_pas, segment_network

W, H = 320, 240


def drawn_scene(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.full((H, W, 3), 0, np.uint8)
    img[:] = rng.integers(60, 140, 3)
    img = cv2.add(img, rng.integers(0, 12, img.shape, dtype=np.uint8))
    for _ in range(8):
        col = tuple(int(c) for c in rng.integers(0, 255, 3))
        cx, cy = int(rng.integers(30, W - 30)), int(rng.integers(30, H - 30))
        kind = rng.integers(3)
        if kind == 0:
            axes = (int(rng.integers(15, 60)), int(rng.integers(10, 40)))
            cv2.ellipse(img, (cx, cy), axes, float(rng.uniform(0, 180)), 0, 360, col, -1, cv2.LINE_AA)
        elif kind == 1:
            pts = (rng.uniform(-50, 50, (int(rng.integers(3, 7)), 2)) + [cx, cy]).astype(np.int32)
            cv2.fillPoly(img, [cv2.convexHull(pts)], col, cv2.LINE_AA)
        else:
            w, h = (int(v) for v in rng.integers(20, 80, 2))
            cv2.rectangle(img, (cx, cy), (cx + w, cy + h), col, -1)
            dark = tuple(int(0.7 * c) for c in col)
            for x in range(cx, cx + w, 8):  # texture: stripes
                cv2.line(img, (x, cy), (x, cy + h), dark, 2)
    return cv2.GaussianBlur(img, (3, 3), 0.7)


def renderer_frames() -> list[np.ndarray]:
    try:
        from graspnet_affordance.synthetic.render import StereoRenderer, TableScene

        K = np.array([[300.0, 0, W / 2], [0, 300.0, H / 2], [0, 0, 1]])
        left = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
        right = K @ np.hstack([np.eye(3), [[-0.06], [0], [0]]])
        frames = []
        for seed in range(2):
            r = StereoRenderer(left, right, (W, H), scene=TableScene(seed=seed))
            frames += [r.background(0).rgb, r.background(1).rgb]
        return frames
    except Exception as exc:  # the renderer is another module's; the benchmark does not depend on it
        print(f"renderer frames skipped: {type(exc).__name__}: {exc}")
        return []


def time_extraction(images, repeats=3):
    stages = ["edges", "chains", "segments", "network", "describe"]
    rows = []
    for img in images:
        best = None
        for _ in range(repeats):
            t = [time.perf_counter()]
            em = edge_map(img)
            t.append(time.perf_counter())
            ch = chain_edgels(em)
            t.append(time.perf_counter())
            seg = chain_segments(ch, em.strength)
            t.append(time.perf_counter())
            net = segment_network(ch, seg)
            t.append(time.perf_counter())
            pas = describe_pas(seg, net)
            t.append(time.perf_counter())
            ms = np.diff(t) * 1e3
            best = ms if best is None or ms.sum() < best.sum() else best
        describe_pas(seg, net, rotation_invariant=True)
        rows.append((int(em.mask.sum()), len(ch), len(seg), len(pas), best, pas))
    return stages, rows


def time_object_images(root, n=20, repeats=3):
    """Per object image: suppression + extract_pas with the visual-learning settings, best of ``repeats``."""
    from graspnet_affordance.data.format import read_dataset
    from graspnet_affordance.detection import PASConfig
    from graspnet_affordance.detection.images import view_contours

    d = read_dataset(root)
    rows = np.flatnonzero(d.images["img_obj_left"] != "")
    rows = rows[np.linspace(0, len(rows) - 1, n).astype(int)]
    ms, segs, pas = [], [], []
    for r in rows:
        best = math.inf
        for _ in range(repeats):
            t = time.perf_counter()
            c = view_contours(d, "img_obj_left", int(r), PASConfig())  # reads the two PNGs too
            best = min(best, time.perf_counter() - t)
        ms.append(best * 1e3)
        segs.append(len(c.segments.back))
        pas.append(len(c.pas))
    print(f"object images ({root}), visual-learning settings, incl. reading 2 PNGs: n {len(rows)}, "
          f"segments {np.mean(segs):.0f}, PAS {np.mean(pas):.0f}, mean {np.mean(ms):.2f} ms, max {np.max(ms):.2f} ms")


def main():
    import argparse

    ap = argparse.ArgumentParser()
    ap.add_argument("--images", default=None, help="an imaged format-v1 data set directory")
    args = ap.parse_args()
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    if args.images:
        time_object_images(args.images)
    drawn = [drawn_scene(s) for s in range(20)]
    rendered = renderer_frames()
    stages, rows = time_extraction(drawn + rendered)

    print(f"PAS extraction, {W}x{H}, 1 thread (best of 3 per image)")
    print(f"{'images':<10}{'n':>4}{'edgels':>8}{'segs':>6}{'PAS':>6}" + "".join(f"{s:>10}" for s in stages)
          + f"{'total ms':>10}{'max ms':>8}")
    groups = [("drawn", rows[: len(drawn)]), ("rendered", rows[len(drawn):])]
    for name, g in groups:
        if not g:
            continue
        ms = np.stack([r[4] for r in g])
        tot = ms.sum(1)
        print(f"{name:<10}{len(g):>4}{np.mean([r[0] for r in g]):>8.0f}{np.mean([r[2] for r in g]):>6.0f}"
              f"{np.mean([r[3] for r in g]):>6.0f}" + "".join(f"{v:>10.2f}" for v in ms.mean(0))
              + f"{tot.mean():>10.2f}{tot.max():>8.2f}")

    # Hough voting: a codebook from the drawn images' PAS, image = one scene's PAS.
    all_desc = np.concatenate([r[5].descriptor for r in rows[: len(drawn)]])
    book = learn_codebook(all_desc, threshold=1.5, max_types=30)
    image = rows[0][5]
    for i in range(1, len(drawn)):  # the richest drawn image
        if len(rows[i][5]) > len(image):
            image = rows[i][5]
    f32 = torch.float32  # voting in single precision, as on a GPU
    match = soft_assign(book, image.descriptor).to(f32)
    i_pos = torch.as_tensor(image.location, dtype=f32)
    i_scale = torch.as_tensor(image.scale, dtype=f32)
    i_angle = torch.as_tensor(image.angle, dtype=f32)
    i_strength = torch.as_tensor(image.strength, dtype=f32)
    print(f"\ncodebook: {len(book)} types from {len(all_desc)} PAS; image: {len(image)} PAS, "
          f"{(match > 0).sum(1).float().mean():.2f} types per PAS")
    g = torch.Generator().manual_seed(0)
    k = 40
    print(f"\nHough voting, K={k} model PAS, float32, 1 thread (median of 5)")
    print(f"{'variant':<8}{'M':>4}{'batched ms':>12}{'per model':>11}{'loop ms':>10}{'loop/batched':>14}")
    for rot_bins in (1, 12):
        grid = HoughGrid(W, H, bin_xy=8.0, rotation_bins=rot_bins)
        for m in (1, 8, 32):
            pos = (torch.rand(m, k, 2, generator=g, dtype=f32) - 0.5) * 120
            scale = torch.rand(m, k, generator=g, dtype=f32) * 40 + 10
            types = torch.randint(0, len(book), (m, k), generator=g)
            angle = torch.rand(m, k, generator=g, dtype=f32) * 2 * math.pi
            image = ImagePAS(i_pos, i_scale, match, i_strength, i_angle if rot_bins > 1 else None)

            def batched(pos=pos, scale=scale, types=types, angle=angle, grid=grid, rot_bins=rot_bins, image=image):
                model = ModelPAS(pos, scale, types, angle=angle if rot_bins > 1 else None)
                return hough_hypotheses(model, image, grid)

            def loop(pos=pos, scale=scale, types=types, angle=angle, grid=grid, rot_bins=rot_bins, m=m, image=image):
                for j in range(m):
                    a = angle[j : j + 1] if rot_bins > 1 else None
                    hough_hypotheses(ModelPAS(pos[j : j + 1], scale[j : j + 1], types[j : j + 1], angle=a), image,
                                     grid)

            tb, tl = median_seconds(batched) * 1e3, median_seconds(loop) * 1e3
            name = "3-D" if rot_bins == 1 else f"4-D/{rot_bins}"
            print(f"{name:<8}{m:>4}{tb:>12.2f}{tb / m:>11.2f}{tl:>10.2f}{tl / tb:>14.2f}")


if __name__ == "__main__":
    main()
