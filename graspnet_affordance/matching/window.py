"""Sliding-window hypotheses from an SVM on spatial PAS-type histograms (seed §7.3.2, Table 8.1; Ferrari et al. 2008).

A window is split into a ``gx x gy`` grid of tiles; each tile holds the histogram of
the (soft) types of the PAS located in it; the tile histograms are concatenated and
L2-normalised. A linear SVM separates the windows of the target shape (the training
boxes) from negative windows (background and other grasp types). Scanning an image
over positions and scales gives hypotheses for TPS-RPM in the form Hough voting
gives them: centre, scale (window size relative to the mean training box) and score.

Two classifiers: a linear SVM trained in torch, full batch, by L-BFGS on the
L2-regularised squared hinge loss ``1/2 |w|^2 + C sum_i max(0, 1 - y_i (w.x_i + b))^2``
(scikit-learn's ``LinearSVC`` default objective, whose intercept is also regularised
through a constant feature; here it is not), and the seed's polynomial-kernel C-SVC
(:class:`PolynomialSVM`: the decision function of a trained dual, e.g. scikit-learn's
``SVC(kernel="poly")``, batched over models and windows).

Scanning a whole image reads the histograms off a summed-area table of the PAS
types (:func:`integral_histogram`, :func:`tiled_histograms`): four look-ups per tile
corner and window, one tensor program for all windows of all models
(:func:`scan_grid`, :func:`top_windows`).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

__all__ = ["TILE_GRID", "window_histograms", "LinearSVM", "train_linear_svm", "scan_windows", "WindowHypotheses",
           "window_hypotheses", "integral_histogram", "tiled_histograms", "PolynomialSVM", "scan_grid",
           "top_windows", "box_iou_pairs", "pixel_histograms"]

# Tiles across x and y of a window's spatial histogram: Table 8.1 of the seed, 30 tiles (6 x 5).
TILE_GRID: tuple[int, int] = (6, 5)


def window_histograms(location: Tensor, weight: Tensor, windows: Tensor, grid: tuple[int, int] = TILE_GRID) -> Tensor:
    """Spatial PAS-type histograms of windows.

    Args:
        location: (N, 2) PAS locations (x, y); weight: (N, T) soft type weights.
        windows: (W, 4) [x0, y0, x1, y1].
        grid: tiles across x and y.
    Returns:
        (W, gx * gy * T) histograms, each L2-normalised (zero where a window holds no PAS).
    """
    if location.dim() != 2 or location.shape[-1] != 2 or weight.dim() != 2 or weight.shape[0] != location.shape[0]:
        raise ValueError(f"expected location (N, 2) and weight (N, T), got {tuple(location.shape)}, "
                         f"{tuple(weight.shape)}")
    if windows.dim() != 2 or windows.shape[-1] != 4:
        raise ValueError(f"windows: expected (W, 4), got {tuple(windows.shape)}")
    gx, gy = grid
    T = weight.shape[1]
    size = (windows[:, 2:] - windows[:, :2]).clamp_min(1e-9)  # (W, 2)
    rel = (location[None, :, :] - windows[:, None, :2]) / size[:, None, :]  # (W, N, 2) in [0, 1) inside
    inside = ((rel >= 0) & (rel < 1)).all(-1)
    tile = (rel[..., 0] * gx).floor().clamp(0, gx - 1).long() * gy + (rel[..., 1] * gy).floor().clamp(0, gy - 1).long()
    onehot = torch.nn.functional.one_hot(tile, gx * gy).to(weight.dtype) * inside[..., None].to(weight.dtype)
    hist = torch.einsum("wnc,nt->wct", onehot, weight).reshape(len(windows), gx * gy * T)
    return hist / hist.norm(dim=-1, keepdim=True).clamp_min(1e-12)


class LinearSVM(NamedTuple):
    """w: (D,) weights, b: () bias; ``decision(x) = x @ w + b``."""

    w: Tensor
    b: Tensor

    def decision(self, x: Tensor) -> Tensor:
        """(..., D) -> (...) signed distances (unnormalised)."""
        return x @ self.w + self.b


def train_linear_svm(x: Tensor, y: Tensor, C: float = 1.0, max_iter: int = 200) -> LinearSVM:
    """Full-batch L-BFGS on the squared hinge loss with L2 regularisation.

    Args:
        x: (n, D) features; y: (n,) labels in {-1, +1} (or {0, 1}); C: loss weight.
    Returns:
        :class:`LinearSVM`.
    """
    if x.dim() != 2 or y.shape != x.shape[:1]:
        raise ValueError(f"expected x (n, D) and y (n,), got {tuple(x.shape)}, {tuple(y.shape)}")
    if C <= 0:
        raise ValueError(f"C must be positive, got {C}")
    y = torch.where(y > 0, 1.0, -1.0).to(x.dtype)
    if bool((y > 0).all()) or bool((y < 0).all()):
        raise ValueError("need positive and negative examples")
    w = torch.zeros(x.shape[1], dtype=x.dtype, requires_grad=True)
    b = torch.zeros((), dtype=x.dtype, requires_grad=True)
    opt = torch.optim.LBFGS([w, b], lr=1.0, max_iter=max_iter, tolerance_grad=1e-10, tolerance_change=1e-12,
                            line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        margin = (1 - y * (x @ w + b)).clamp_min(0)
        loss = 0.5 * w.square().sum() + C * margin.square().sum()
        loss.backward()
        return loss

    with torch.enable_grad():
        opt.step(closure)
    return LinearSVM(w.detach(), b.detach())


def scan_windows(width: float, height: float, base: tuple[float, float], scales: Tensor | list[float],
                 stride: float = 0.25, dtype=torch.float64) -> tuple[Tensor, Tensor]:
    """All windows of size ``scale x base`` on a grid with step ``stride x`` window size.

    Returns:
        windows (W, 4) inside the image, and their scales (W,).
    """
    out, sc = [], []
    for s in torch.as_tensor(scales, dtype=dtype).tolist():  # a handful of scales; positions are one tensor op
        w, h = base[0] * s, base[1] * s
        if w > width or h > height:
            continue
        xs = torch.arange(0, width - w + 1e-9, max(stride * w, 1.0), dtype=dtype)
        ys = torch.arange(0, height - h + 1e-9, max(stride * h, 1.0), dtype=dtype)
        gx, gy = torch.meshgrid(xs, ys, indexing="ij")
        x0, y0 = gx.flatten(), gy.flatten()
        out.append(torch.stack([x0, y0, x0 + w, y0 + h], -1))
        sc.append(torch.full_like(x0, s))
    if not out:
        return torch.zeros(0, 4, dtype=dtype), torch.zeros(0, dtype=dtype)
    return torch.cat(out), torch.cat(sc)


class WindowHypotheses(NamedTuple):
    """H hypotheses: centre (H, 2), scale (H,), score (H,), box (H, 4)."""

    centre: Tensor
    scale: Tensor
    score: Tensor
    box: Tensor


def window_hypotheses(svm: LinearSVM, location: Tensor, weight: Tensor, windows: Tensor, scales: Tensor,
                      grid: tuple[int, int] = TILE_GRID, top_k: int = 10, nms_iou: float = 0.5) -> WindowHypotheses:
    """Score every window with the SVM and keep the top ones after greedy non-maximum suppression.

    Args:
        location: (N, 2), weight: (N, T) image PAS; windows: (W, 4) and scales: (W,) from :func:`scan_windows`.
    Returns:
        :class:`WindowHypotheses` with H <= top_k, best first.
    """
    score = svm.decision(window_histograms(location, weight, windows, grid))
    order = torch.sort(score, descending=True).indices
    boxes = windows[order]
    iw = (torch.minimum(boxes[:, None, 2], boxes[None, :, 2]) - torch.maximum(boxes[:, None, 0], boxes[None, :, 0]))
    ih = (torch.minimum(boxes[:, None, 3], boxes[None, :, 3]) - torch.maximum(boxes[:, None, 1], boxes[None, :, 1]))
    inter = iw.clamp_min(0) * ih.clamp_min(0)
    area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    iou = inter / (area[:, None] + area[None, :] - inter).clamp_min(1e-12)
    # Greedy NMS as a fixed point: a window survives unless a higher-scoring survivor overlaps it.
    over = (iou > nms_iou) & torch.ones_like(iou, dtype=torch.bool).triu(1).T
    keep = torch.ones(len(boxes), dtype=torch.bool)
    for _ in range(len(boxes) + 1):  # converges in a few rounds; bounded by the chain length
        new = ~(over & keep[None, :]).any(1)
        if bool((new == keep).all()):
            break
        keep = new
    sel = order[keep][:top_k]
    box = windows[sel]
    return WindowHypotheses((box[:, :2] + box[:, 2:]) / 2, scales[sel], score[sel], box)


def integral_histogram(location: Tensor, weight: Tensor, size: tuple[int, int]) -> Tensor:
    """Summed-area table of PAS-type weights on the pixel grid.

    Args:
        location: (N, 2) PAS locations (x, y) pixels; weight: (N, T) soft type weights.
        size: (width, height) of the image; locations outside are clamped to its border pixels.
    Returns:
        (H + 1, W + 1, T) table ``I`` with ``I[y, x] = sum of the weights of PAS in pixels [0, x) x [0, y)``
        (a PAS lies in the pixel ``floor(location)``).
    """
    if location.dim() != 2 or location.shape[-1] != 2 or weight.dim() != 2 or weight.shape[0] != location.shape[0]:
        raise ValueError(f"expected location (N, 2) and weight (N, T), got {tuple(location.shape)}, "
                         f"{tuple(weight.shape)}")
    W, H = int(size[0]), int(size[1])
    if W < 1 or H < 1:
        raise ValueError(f"size: expected (width, height) >= 1, got {size}")
    ix = location[:, 0].floor().clamp(0, W - 1).long()
    iy = location[:, 1].floor().clamp(0, H - 1).long()
    table = weight.new_zeros(H + 1, W + 1, weight.shape[1])
    table.index_put_((iy + 1, ix + 1), weight, accumulate=True)
    return table.cumsum(0).cumsum(1)


def tiled_histograms(table: Tensor, windows: Tensor, grid: tuple[int, int] = TILE_GRID) -> Tensor:
    """The spatial PAS-type histograms of :func:`window_histograms`, read off a summed-area table.

    Tile borders are rounded to whole pixels (clamped to the image): for windows whose tile borders are
    whole pixels this is :func:`window_histograms` of the PAS the table was built from (to round-off; a tile
    whose sum is below 16 eps x its type's image total counts as empty).

    Args:
        table: (H + 1, W + 1, T) from :func:`integral_histogram`.
        windows: (..., 4) [x0, y0, x1, y1] pixels.
        grid: tiles across x and y.
    Returns:
        (..., gx * gy * T), tile ``i * gy + j`` (column i, row j) first, each vector L2-normalised (zero
        where a window holds no PAS).
    """
    if table.dim() != 3 or windows.shape[-1] != 4:
        raise ValueError(f"expected table (H + 1, W + 1, T) and windows (..., 4), got {tuple(table.shape)}, "
                         f"{tuple(windows.shape)}")
    gx, gy = int(grid[0]), int(grid[1])
    H1, W1, T = table.shape
    xs, ys = _tile_borders(windows.to(table.dtype), grid, (W1 - 1, H1 - 1))  # (..., gx + 1), (..., gy + 1)
    corner = table.reshape(-1, T)[ys[..., :, None] * W1 + xs[..., None, :]]  # (..., gy + 1, gx + 1, T)
    tiles = corner[..., 1:, 1:, :] - corner[..., :-1, 1:, :] - corner[..., 1:, :-1, :] + corner[..., :-1, :-1, :]
    # Differences of prefix sums cancel: an empty tile holds round-off of the order eps x the type's total,
    # which normalising an otherwise empty window would blow up. Below 16 eps x total a tile is empty.
    tol = 16 * torch.finfo(table.dtype).eps * table[-1, -1].abs()
    tiles = torch.where(tiles > tol, tiles, 0.0)
    hist = tiles.transpose(-3, -2).reshape(*windows.shape[:-1], gx * gy * T)
    return hist / hist.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def _tile_borders(windows: Tensor, grid: tuple[int, int], size: tuple[int, int]) -> tuple[Tensor, Tensor]:
    """Whole-pixel tile borders (..., gx + 1) and (..., gy + 1) of windows (..., 4), clamped to the image."""
    gx, gy = int(grid[0]), int(grid[1])
    x0, y0, x1, y1 = windows.unbind(-1)
    fx = torch.arange(gx + 1, dtype=windows.dtype, device=windows.device) / gx
    fy = torch.arange(gy + 1, dtype=windows.dtype, device=windows.device) / gy
    xs = (x0[..., None] + (x1 - x0)[..., None] * fx).round().clamp(0, int(size[0])).long()
    ys = (y0[..., None] + (y1 - y0)[..., None] * fy).round().clamp(0, int(size[1])).long()
    return xs, ys


def pixel_histograms(location: Tensor, weight: Tensor, windows: Tensor, grid: tuple[int, int],
                     size: tuple[int, int]) -> Tensor:
    """:func:`tiled_histograms` computed directly from the PAS, for a few windows (no table).

    Args:
        location: (N, 2); weight: (N, T); windows: (W, 4); grid: (gx, gy); size: (width, height).
    Returns:
        (W, gx * gy * T), equal to ``tiled_histograms(integral_histogram(location, weight, size), windows, grid)``.
    """
    if windows.dim() != 2 or windows.shape[-1] != 4:
        raise ValueError(f"windows: expected (W, 4), got {tuple(windows.shape)}")
    W, H = int(size[0]), int(size[1])
    ix = location[:, 0].floor().clamp(0, W - 1).long()
    iy = location[:, 1].floor().clamp(0, H - 1).long()
    xs, ys = _tile_borders(windows.to(weight.dtype), grid, size)
    in_x = (xs[:, None, :-1] <= ix[None, :, None]) & (ix[None, :, None] < xs[:, None, 1:])  # (W, N, gx)
    in_y = (ys[:, None, :-1] <= iy[None, :, None]) & (iy[None, :, None] < ys[:, None, 1:])  # (W, N, gy)
    member = (in_x[..., :, None] & in_y[..., None, :]).flatten(2).to(weight.dtype)  # (W, N, gx * gy)
    hist = torch.einsum("wnc,nt->wct", member, weight).reshape(len(windows), -1)
    return hist / hist.norm(dim=-1, keepdim=True).clamp_min(1e-12)


class PolynomialSVM(NamedTuple):
    """The decision function of a trained polynomial-kernel C-SVC, for a batch of classifiers.

    ``decision(x) = sum_v dual_v (gamma <support_v, x> + coef0) ** degree + intercept`` (scikit-learn's
    ``SVC(kernel="poly").decision_function``, its ``dual_coef_`` being ``y_v alpha_v``).

    support: (..., V, D) support vectors (padding rows: dual 0); dual: (..., V); intercept: (...);
    gamma: (...); coef0, degree: shared numbers.
    """

    support: Tensor
    dual: Tensor
    intercept: Tensor
    gamma: Tensor
    coef0: float
    degree: int

    def decision(self, x: Tensor) -> Tensor:
        """(..., W, D) -> (..., W) for the batch's classifiers (leading dims broadcast)."""
        dot = x @ self.support.transpose(-1, -2)  # (..., W, V)
        kernel = (self.gamma[..., None, None] * dot + self.coef0).pow(self.degree)
        return (kernel @ self.dual[..., :, None]).squeeze(-1) + self.intercept[..., None]


def scan_grid(extent: Tensor, base: Tensor, scales: Tensor, step: float, image_size: tuple[int, int]
              ) -> tuple[Tensor, Tensor, Tensor]:
    """Windows centred on a ``step``-pixel grid over ``extent``, at every scale of every model's base size.

    Args:
        extent: (4,) [x0, y0, x1, y1] where window centres go (e.g. the image's PAS); base: (M, 2) window
            (width, height) per model; scales: (S,) factors; image_size: (width, height).
    Returns:
        windows (M, S * P, 4), their scales (M, S * P), and valid (M, S * P): the window fits in the image
        (the seed's largest window: ``min(model size x max scale, image size)``).
    """
    if base.dim() != 2 or base.shape[-1] != 2 or scales.dim() != 1 or extent.shape != (4,):
        raise ValueError(f"expected extent (4,), base (M, 2), scales (S,), got {tuple(extent.shape)}, "
                         f"{tuple(base.shape)}, {tuple(scales.shape)}")
    if not step > 0:
        raise ValueError(f"step must be > 0, got {step}")
    dt = base.dtype
    xs = torch.arange(float(extent[0]), float(extent[2]) + 1e-9, step, dtype=dt, device=base.device)
    ys = torch.arange(float(extent[1]), float(extent[3]) + 1e-9, step, dtype=dt, device=base.device)
    cx, cy = torch.meshgrid(xs, ys, indexing="ij")
    centre = torch.stack([cx.flatten(), cy.flatten()], -1)  # (P, 2)
    half = base[:, None, :] * scales.to(dt)[None, :, None] / 2  # (M, S, 2)
    lo = centre[None, None] - half[:, :, None]  # (M, S, P, 2)
    windows = torch.cat([lo, centre[None, None] + half[:, :, None]], -1).flatten(1, 2)
    size = torch.tensor([float(image_size[0]), float(image_size[1])], dtype=dt, device=base.device)
    fits = (2 * half <= size + 1e-9).all(-1)  # (M, S)
    P = len(centre)
    return windows, scales.to(dt).repeat_interleave(P)[None].expand(len(base), -1), \
        fits.repeat_interleave(P, dim=1)


def box_iou_pairs(a: Tensor, b: Tensor) -> Tensor:
    """IoU of boxes (..., 4) with boxes (..., W, 4): (..., W)."""
    iw = (torch.minimum(a[..., None, 2], b[..., 2]) - torch.maximum(a[..., None, 0], b[..., 0])).clamp_min(0)
    ih = (torch.minimum(a[..., None, 3], b[..., 3]) - torch.maximum(a[..., None, 1], b[..., 1])).clamp_min(0)
    inter = iw * ih
    area = lambda x: (x[..., 2] - x[..., 0]) * (x[..., 3] - x[..., 1])  # noqa: E731
    return inter / (area(a)[..., None] + area(b) - inter).clamp_min(1e-12)


def top_windows(score: Tensor, windows: Tensor, valid: Tensor, k: int, nms_iou: float = 0.5
                ) -> tuple[Tensor, Tensor]:
    """Greedy non-maximum suppression to each model's ``k`` best windows.

    Args:
        score: (M, W); windows: (M, W, 4); valid: (M, W) bool.
    Returns:
        index (M, k) long into the windows, best first, and found (M, k) bool (False: fewer than k valid
        windows survive).
    """
    s = score.masked_fill(~valid, -torch.inf)
    rows = torch.arange(len(s), device=s.device)
    index, found = [], []
    for _ in range(int(k)):  # k picks (the seed's 10); each pick is one op over all models and windows
        best = s.argmax(1)
        found.append(torch.isfinite(s[rows, best]))
        index.append(best)
        s = s.masked_fill(box_iou_pairs(windows[rows, best], windows) > nms_iou, -torch.inf)
    return torch.stack(index, 1), torch.stack(found, 1)
