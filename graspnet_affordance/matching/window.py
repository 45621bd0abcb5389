"""Sliding-window hypotheses from a linear SVM on spatial PAS-type histograms (seed §7.3.2; Ferrari et al. 2008).

A window is split into a ``gx x gy`` grid of tiles; each tile holds the histogram of
the (soft) types of the PAS located in it; the tile histograms are concatenated and
L2-normalised. A linear SVM separates the windows of the target shape (the training
boxes) from negative windows (background and other grasp types). Scanning an image
over positions and scales gives hypotheses for TPS-RPM in the form Hough voting
gives them: centre, scale (window size relative to the mean training box) and score.

The SVM is trained in torch, full batch, by L-BFGS on the L2-regularised squared
hinge loss ``1/2 |w|^2 + C sum_i max(0, 1 - y_i (w.x_i + b))^2`` (scikit-learn's
``LinearSVC`` default objective, whose intercept is also regularised through a
constant feature; here it is not).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

__all__ = ["window_histograms", "LinearSVM", "train_linear_svm", "scan_windows", "WindowHypotheses",
           "window_hypotheses"]


def window_histograms(location: Tensor, weight: Tensor, windows: Tensor, grid: tuple[int, int] = (3, 3)) -> Tensor:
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
                      grid: tuple[int, int] = (3, 3), top_k: int = 10, nms_iou: float = 0.5) -> WindowHypotheses:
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
