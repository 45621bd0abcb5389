"""Matplotlib figures of the models (Agg backend; returned as Figure objects for TensorBoard/PNG)."""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from graspnet_affordance import geometry as G  # noqa: E402

_COLOURS = plt.cm.tab10.colors


def pose_mixture_figure(model, p: torch.Tensor, q: torch.Tensor, title: str = ""):
    """Fig. 6.1-style view of one object's model in its frame.

    Samples' wrist positions (dots) and grasp centres (wrist + R(q) offset, crosses)
    coloured by MAP component; per component its 2-sigma centre ellipsoid, and the
    approach directions of its orientation model: one arrow along the Watson axis,
    or a fan of arrows around the girdle's great circle.
    """
    model = model.compact() if hasattr(model, "compact") else model
    fig = plt.figure(figsize=(6.4, 5.2))
    ax = fig.add_subplot(111, projection="3d")
    with torch.no_grad():
        z = model.responsibilities(p, q).argmax(-1).numpy()
        centres = (p + G.quat_rotate(q, model.offset[z])).numpy()
    pn = p.numpy()
    for k in range(model.num_components):
        c = _COLOURS[k % 10]
        sel = z == k
        ax.scatter(*pn[sel].T, s=4, color=c, alpha=0.35, depthshade=False)  # depth shading: a third of the draw
        ax.scatter(*centres[sel].T, s=6, color=c, marker="x", alpha=0.5, depthshade=False)
        mu = model.component_means[k].numpy()
        L = model.scale_tril[k].numpy()
        u, v = np.mgrid[0:2 * np.pi:16j, 0:np.pi:9j]
        sphere = np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)], -1)
        ell = mu + 2.0 * sphere @ L.T
        ax.plot_wireframe(ell[..., 0], ell[..., 1], ell[..., 2], color=c, linewidth=0.5, alpha=0.6)
        if bool(model.girdle[k]):
            t = torch.linspace(0, np.pi, 12, dtype=model.axes.dtype)
            qs = torch.cos(t)[:, None] * model.axes[k, :, 0] + torch.sin(t)[:, None] * model.axes[k, :, 1]
        else:
            qs = model.axes[k, :, 0][None]
        approach = G.quat_rotate(qs, torch.tensor([0.0, 0.0, 1.0], dtype=qs.dtype)).numpy()
        length = 0.05
        base = np.broadcast_to(mu, approach.shape)
        ax.quiver(*base.T, *(approach * length).T, color=c, linewidth=1.0, arrow_length_ratio=0.2)
        family = "girdle" if bool(model.girdle[k]) else "Watson"
        ax.text(*mu, f"{k}: {family} κ={float(model.kappa[k]):.0f}", fontsize=7, color=c)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):  # few ticks: each costs in every draw of 3-D axes
        axis.set_major_locator(MaxNLocator(4))
    ax.set_title(title, fontsize=9)
    # A fixed layout: tight_layout on 3-D axes lays the ticks out twice (half the figure's cost, measured)
    fig.subplots_adjust(left=0.0, right=0.96, bottom=0.03, top=0.94)
    return fig


def line_figure(x, ys: dict, xlabel: str, ylabel: str, title: str = "", marker="o", vline=None):
    fig, ax = plt.subplots(figsize=(5, 3.4))
    for name, y in ys.items():
        ax.plot(x, y, marker=marker, label=name)
    if vline is not None:
        ax.axvline(vline, color="grey", linestyle="--", linewidth=1)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=9)
    if len(ys) > 1:
        ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def save(fig, path) -> None:
    """Write a figure as PNG atomically, then close it."""
    import io

    from graspnet_affordance.io import atomic_write

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write(path, lambda fh: fh.write(buf.getvalue()))


def adjacency_figure(m: np.ndarray, names: list[str], groups):
    """Fig. 5.1: the weighted adjacency as an image, objects ordered and ticked by group."""
    groups = np.asarray(groups).astype(str)
    order = np.lexsort((np.asarray(names), groups))
    fig, ax = plt.subplots(figsize=(6, 5.4))
    im = ax.imshow(m[np.ix_(order, order)], cmap="viridis", vmin=0, vmax=max(float(m.max()), 1e-9))
    g = groups[order]
    starts = [0] + [i for i in range(1, len(g)) if g[i] != g[i - 1]]
    ends = starts[1:] + [len(g)]
    centres = [(a + b - 1) / 2 for a, b in zip(starts, ends)]
    ax.set_xticks(centres)
    ax.set_xticklabels([g[a] for a in starts], rotation=60, ha="right", fontsize=7)
    ax.set_yticks(centres)
    ax.set_yticklabels([g[a] for a in starts], fontsize=7)
    for a in starts[1:]:
        ax.axhline(a - 0.5, color="w", linewidth=0.5)
        ax.axvline(a - 0.5, color="w", linewidth=0.5)
    fig.colorbar(im, ax=ax, fraction=0.046)
    ax.set_title("weighted adjacency m_ij", fontsize=9)
    fig.tight_layout()
    return fig


def hcs_graph_figure(m: np.ndarray, step, labels, names: list[str]):
    """Fig. 6.11 to 6.14: the similarity graph of one HCS step on a circle, nodes coloured by final cluster."""
    n = len(names)
    ang = 2 * np.pi * np.arange(n) / n
    order = np.argsort(labels, kind="stable")
    pos = np.zeros((n, 2))
    pos[order] = np.stack([np.cos(ang), np.sin(ang)], 1)
    fig, ax = plt.subplots(figsize=(5.2, 5.2))
    for i, j in np.asarray(step.edges).reshape(-1, 2):
        ax.plot(*pos[[i, j]].T, color="grey", linewidth=0.3 + 1.5 * float(m[i, j]), alpha=0.6)
    ax.scatter(*pos.T, c=[_COLOURS[int(c) % 10] for c in labels], s=30, zorder=3)
    for i in range(n):
        ax.text(*(pos[i] * 1.08), names[i], fontsize=5, ha="center", va="center")
    ax.set_title(f"HCS: {step.event} ({len(step.edges)} edges)", fontsize=9)
    ax.set_axis_off()
    ax.set_aspect("equal")
    fig.tight_layout()
    return fig


def errorbar_figure(x, series: dict, xlabel: str, ylabel: str, title: str = ""):
    """Lines with error bars: series name -> (means, stds)."""
    fig, ax = plt.subplots(figsize=(5, 3.4))
    for name, (m, s) in series.items():
        ax.errorbar(x, m, yerr=s, marker="o", capsize=3, label=name)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def shape_model_montage(panels: list[dict], columns: int = 4, title: str = ""):
    """Shape models drawn over training images (Fig. 7.4): one panel per model.

    Each panel: ``image`` (H, W, 3) uint8, ``box`` (4,) [x0, y0, x1, y1] of the grasp region,
    ``points`` (K, 2) and ``orientation`` (K,) of the model in its frame (origin = box centre,
    ``unit`` pixels per frame unit, default the box diagonal), ``label`` (text above the panel).
    The view is cropped around the box.
    """
    n = max(len(panels), 1)
    cols = min(columns, n)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.4 * cols, 2.4 * rows + 0.3), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for ax, p in zip(axes.flat, panels):
        img, box = p["image"], np.asarray(p["box"], float)
        centre = (box[:2] + box[2:]) / 2
        diag = float(p.get("unit", np.hypot(*(box[2:] - box[:2]))))
        pts = centre + diag * np.asarray(p["points"], float)
        o = np.asarray(p["orientation"], float)
        half = 0.75 * diag
        x0, y0 = max(centre[0] - half, 0), max(centre[1] - half, 0)
        x1, y1 = min(centre[0] + half, img.shape[1]), min(centre[1] + half, img.shape[0])
        ax.imshow(img)
        ax.add_patch(plt.Rectangle(box[:2], *(box[2:] - box[:2]), fill=False, color="yellow", lw=0.8, ls="--"))
        d = 0.012 * diag * np.stack([np.cos(o), np.sin(o)], -1)
        ax.plot(np.stack([pts[:, 0] - d[:, 0], pts[:, 0] + d[:, 0]]), np.stack([pts[:, 1] - d[:, 1],
                                                                               pts[:, 1] + d[:, 1]]),
                color="lime", lw=1.6)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y1, y0)
        ax.set_title(p.get("label", ""), fontsize=7)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return fig


def kappa_figure(thresholds: np.ndarray, values: dict, chosen: dict, ylabel: str = "Cohen's kappa"):
    """Fig. 7.5: criterion against the model threshold, one curve per model, the chosen t* marked."""
    fig, ax = plt.subplots(figsize=(5, 3.4))
    for name, y in values.items():
        t = np.asarray(thresholds[name], float)
        ok = np.isfinite(t)
        line = ax.plot(t[ok], np.asarray(y, float)[ok], marker=".", lw=1, label=name)[0]
        if name in chosen and np.isfinite(chosen[name][0]):
            ax.plot([chosen[name][0]], [chosen[name][1]], "o", mfc="none", color=line.get_color(), ms=9)
    ax.axhline(0, color="grey", lw=0.8)
    ax.set_xlabel("model threshold t (match score)")
    ax.set_ylabel(ylabel)
    if 1 < len(values) <= 10:
        ax.legend(fontsize=6)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def threshold_figures(sweep, groups: list[str], gidx, candidates, cluster, measure: str = "kappa"):
    """Fig. 7.5 per grasp type: step II's criterion against each model's threshold (``sweep``: a
    :class:`~graspnet_affordance.vision.filtering.ThresholdSweep` of M models; ``gidx`` (M,) their type
    among ``groups``; ``candidates`` (M,) bool the step-I survivors; ``cluster`` (M,) their aspects).
    Yields ``(grasp type, figure)`` one at a time, so the caller saves and closes each before the next."""
    label = "Cohen's kappa" if measure == "kappa" else "KSD"
    curve = sweep.kappa if measure == "kappa" else sweep.ksd
    for n, g in enumerate(groups):
        ids = [i for i in range(len(gidx)) if int(gidx[i]) == n and bool(candidates[i])]
        if not ids:
            continue
        names = [f"a{cluster[i]}" for i in ids]
        yield g, kappa_figure({k: sweep.thresholds[i].numpy() for k, i in zip(names, ids)},
                              {k: curve[i].numpy() for k, i in zip(names, ids)},
                              {k: (float(sweep.threshold[i]), float(sweep.value[i])) for k, i in zip(names, ids)},
                              label)


def model_counts_figure(groups: list[str], gidx, kept_energy, kept):
    """Shape models per grasp type as learned, after step I and after step II (bars)."""
    gidx = torch.as_tensor(gidx)
    steps = {"learned": torch.ones(len(gidx), dtype=torch.bool), "after step I": torch.as_tensor(kept_energy),
             "after step II": torch.as_tensor(kept)}
    x = np.arange(len(groups))
    fig, ax = plt.subplots(figsize=(max(6, 0.3 * len(groups)), 3.6))
    for k, (name, keep) in enumerate(steps.items()):
        ax.bar(x + (k - 1) * 0.28, [int((keep & (gidx == n)).sum()) for n in range(len(groups))], 0.28, label=name)
    ax.set_xticks(x, groups, rotation=75, fontsize=6)
    ax.set_ylabel("shape models")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def precision_figure(categories: dict, names: list[str], baselines: tuple[str, ...]):
    """Fig. 8.32: precision per category of each measure in ``names`` (``categories``: per category a dict
    of measures, each with a ``precision``); the random ``baselines`` in reds, the Top N in blues."""
    cats = list(categories)
    fig, ax = plt.subplots(figsize=(max(6, 0.9 * len(cats)), 3.6))
    x = np.arange(len(cats))
    wdt = 0.8 / len(names)
    for k, n in enumerate(names):
        vals = [categories[c][n]["precision"] for c in cats]
        ax.bar(x + (k - len(names) / 2 + 0.5) * wdt, np.nan_to_num(vals), wdt, label=n.replace("_", " "),
               color=plt.cm.Reds(0.35 + 0.2 * k) if n in baselines else plt.cm.Blues(0.4 + 0.15 * (k - 3)))
    ax.set_xticks(x, cats, rotation=30, fontsize=7)
    ax.set_ylabel("precision")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    return fig


def _in_image(box, W: int, H: int) -> bool:
    b = np.asarray(box, float)
    return bool(np.isfinite(b).all() and b[0] < W and b[1] < H and b[2] > 0 and b[3] > 0)


def detections_figure(image: np.ndarray, hypotheses: list[dict], gt_boxes: np.ndarray | None = None, title: str = ""):
    """A view with its ranked matches: each hypothesis's left box, numbered by rank and coloured by its verdict
    (green correct, red wrong, grey invalid), its model's points as TPS-RPM warped them onto the image (dots,
    where the hypothesis has an ``outline``), and the ground-truth boxes dashed (Figs. 8.1-8.16)."""
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    colours = {0: "#1a9850", 1: "#d73027"}
    fig, ax = plt.subplots(figsize=(5.0, 3.9))
    H, W = image.shape[:2]
    ax.imshow(image)
    for box in [] if gt_boxes is None else gt_boxes:
        if np.isfinite(box).all():
            ax.add_patch(Rectangle(box[:2], box[2] - box[0], box[3] - box[1], fill=False, ls="--", lw=1.2,
                                   ec="white"))
    for rank, h in reversed(list(enumerate(hypotheses, 1))):
        b = np.asarray(h["box"], float)
        if not _in_image(b, W, H):
            continue  # a diverged match outside the image
        b = np.clip(b, 0, [W, H, W, H])
        c = colours.get(int(h["verdict"]), "#999999")
        pts = np.asarray(h.get("outline") or np.zeros((0, 2)), float).reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(1)]
        if len(pts):
            ax.scatter(pts[:, 0], pts[:, 1], s=12 if rank == 1 else 5, color=c, alpha=1.0 if rank == 1 else 0.6,
                       edgecolors="k", linewidths=0.3)
        ax.add_patch(Rectangle(b[:2], b[2] - b[0], b[3] - b[1], fill=False, lw=2.2 if rank == 1 else 1.2, ec=c))
        ax.text(b[0], b[1] - 2, f"{rank} {h['group'].split('/')[-1]}", color=c, fontsize=7, va="bottom",
                bbox={"facecolor": "black", "alpha": 0.4, "pad": 0.5, "lw": 0})
    boxes = [np.clip(b, 0, [W, H, W, H]) for b in
             [np.asarray(h["box"], float) for h in hypotheses] + list([] if gt_boxes is None else gt_boxes)
             if _in_image(b, W, H)]
    if boxes:  # zoom onto the matches and the ground truth, 40 px around them, at least 160 x 120 px
        lo, hi = np.min([b[:2] for b in boxes], 0) - 40, np.max([b[2:] for b in boxes], 0) + 40
        centre, half = (lo + hi) / 2, np.maximum((hi - lo) / 2, [80, 60])
        ax.set_xlim(max(centre[0] - half[0], 0), min(centre[0] + half[0], W))
        ax.set_ylim(min(centre[1] + half[1], H), max(centre[1] - half[1], 0))
    ax.set_axis_off()
    ax.set_title(title, fontsize=8)
    fig.tight_layout()
    return fig
