"""Sliding-window hypotheses for a shape-model bank (seed §7.3.2, Table 8.1).

Each shape model gets a polynomial-kernel C-SVC on the PAS-type histograms of a grid of tiles
(:mod:`graspnet_affordance.matching.window`): positives are the windows of its training fragments,
negatives are windows of images without the target (other categories' views, background images) and
windows of its own training images away from the target (the confusers Hough voting cannot tell apart:
other parts of the same object). At test time every window of every model, on a ``window_step``-pixel grid
over the image's PAS at the scales ``window_scale_min`` to ``window_scale_max`` x the model's training
window, is scored in one batched program on a summed-area table, and each model's best windows after
non-maximum suppression seed TPS-RPM, in the form Hough voting gives them (centre, scale, score).

The classifiers are trained with scikit-learn's ``SVC`` (one problem per model); the decision function
runs in torch (:class:`~graspnet_affordance.matching.window.PolynomialSVM`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from graspnet_affordance.detection.config import DetectionConfig, WindowConfig
from graspnet_affordance.matching.hough import HoughHypotheses
from graspnet_affordance.matching.window import (
    PolynomialSVM,
    box_iou_pairs,
    integral_histogram,
    pixel_histograms,
    scan_grid,
    tiled_histograms,
    top_windows,
)
from graspnet_affordance.vision.codebook import PASCodebook, soft_assign

__all__ = ["WindowClassifiers", "train_window_classifiers", "window_seeds", "negative_windows"]

HARD_NEGATIVE_IOU = 0.3  # a window of a training image overlapping the target less than this is a negative


@dataclass(frozen=True)
class WindowClassifiers:
    """M sliding-window classifiers, one per shape model, padded.

    support (M, V, D) support vectors (padding: dual 0; D padded with zeros past a category's
    ``gx * gy * T``), dual (M, V), intercept (M,), gamma (M,), size (M, 2) the model's mean training window
    (width, height) pixels; grid, degree, coef0 shared.
    """

    support: Tensor
    dual: Tensor
    intercept: Tensor
    gamma: Tensor
    size: Tensor
    grid: tuple[int, int]
    degree: int
    coef0: float

    def __post_init__(self) -> None:
        M = len(self.intercept)
        if (self.support.dim() != 3 or self.support.shape[0] != M or self.dual.shape != self.support.shape[:2]
                or self.gamma.shape != (M,) or self.size.shape != (M, 2)):
            raise ValueError(f"WindowClassifiers: expected support (M, V, D), dual (M, V), intercept, gamma (M,), "
                             f"size (M, 2); got {tuple(self.support.shape)}, {tuple(self.dual.shape)}, "
                             f"{tuple(self.intercept.shape)}, {tuple(self.gamma.shape)}, {tuple(self.size.shape)}")

    def __len__(self) -> int:
        return len(self.intercept)

    @property
    def svm(self) -> PolynomialSVM:
        return PolynomialSVM(self.support, self.dual, self.intercept, self.gamma, self.coef0, self.degree)

    def take(self, idx: Tensor) -> WindowClassifiers:
        """The classifiers of models ``idx`` (M',), support trimmed to the widest (each row's support vectors
        first, as training stores them)."""
        dual = self.dual[idx]
        V = int((dual != 0).sum(1).max()) if len(idx) else 0
        order = torch.argsort((dual == 0).to(torch.int8), dim=1, stable=True)[:, :V]  # real support first
        return dataclasses.replace(
            self, support=self.support[idx].gather(1, order[..., None].expand(-1, -1, self.support.shape[2])),
            dual=dual.gather(1, order), intercept=self.intercept[idx], gamma=self.gamma[idx], size=self.size[idx])

    def to(self, device=None, dtype: torch.dtype | None = None) -> WindowClassifiers:
        def move(x):
            return x.to(device=device, dtype=dtype if dtype is not None else x.dtype)

        return dataclasses.replace(self, support=move(self.support), dual=move(self.dual),
                                   intercept=move(self.intercept), gamma=move(self.gamma), size=move(self.size))

    def state_dict(self) -> dict:
        return {"support": self.support.cpu(), "dual": self.dual.cpu(), "intercept": self.intercept.cpu(),
                "gamma": self.gamma.cpu(), "size": self.size.cpu(), "grid": list(self.grid),
                "degree": int(self.degree), "coef0": float(self.coef0)}

    @classmethod
    def from_state_dict(cls, state: dict) -> WindowClassifiers:
        return cls(state["support"], state["dual"], state["intercept"], state["gamma"], state["size"],
                   tuple(int(g) for g in state["grid"]), int(state["degree"]), float(state["coef0"]))


def _weights(contours, codebook: PASCodebook, dtype: torch.dtype, device: torch.device | None = None
             ) -> tuple[Tensor, Tensor]:
    """An image's PAS locations (N, 2) and soft type weights (N, T), on ``device`` (default the codebook's)."""
    pas = contours.pas
    device = codebook.types.device if device is None else device
    loc = torch.as_tensor(np.asarray(pas.location, float).reshape(-1, 2), dtype=dtype, device=device)
    if not len(loc):
        return loc, torch.zeros(0, len(codebook.types), dtype=dtype, device=device)
    return loc, soft_assign(codebook, pas.descriptor).to(dtype=dtype, device=device)


def _features(contours, codebook: PASCodebook, windows: np.ndarray, grid: tuple[int, int], label: int
              ) -> tuple[np.ndarray, np.ndarray]:
    """The histograms (n, D_c) of ``windows`` (n, 4) in an image, and their labels (n,)."""
    h, w = contours.shape
    loc, wt = _weights(contours, codebook, torch.float64)
    x = pixel_histograms(loc, wt, torch.as_tensor(np.asarray(windows, float).reshape(-1, 4)), grid, (w, h))
    return x.numpy(), np.full(len(x), label)


def negative_windows(contours, base: np.ndarray, scales: np.ndarray, n: int, rng: np.random.Generator,
                     avoid: np.ndarray | None = None) -> np.ndarray:
    """``n`` random windows (n', 4) of an image: centred near its PAS (a window without any PAS scores the same
    everywhere), of size ``base`` (2,) x one of ``scales``; with ``avoid`` (4,) only windows overlapping it
    by IoU < 0.3 (n' <= n)."""
    loc = np.asarray(contours.pas.location, float).reshape(-1, 2)
    h, w = contours.shape
    m = 4 * n if avoid is not None else n
    if len(loc):
        centre = loc[rng.integers(len(loc), size=m)] + rng.uniform(-0.25, 0.25, (m, 2)) * base
    else:
        centre = rng.uniform(0, 1, (m, 2)) * [w, h]
    half = base * rng.choice(scales, size=m)[:, None] / 2
    win = np.concatenate([centre - half, centre + half], 1)
    if avoid is not None:
        iou = box_iou_pairs(torch.as_tensor(avoid, dtype=torch.float64), torch.as_tensor(win)).numpy()
        win = win[iou < HARD_NEGATIVE_IOU]
    return win[:n]


def train_window_classifiers(bank, positives: Sequence[Sequence[tuple[object, np.ndarray]]],
                             negatives: Sequence[Sequence[object]],
                             backgrounds: Sequence[Sequence[object]] | None = None,
                             config: WindowConfig | None = None, detection: DetectionConfig | None = None,
                             seed: int = 0, step: Callable[[], None] | None = None) -> WindowClassifiers:
    """One polynomial-kernel C-SVC per model of ``bank``.

    Args:
        bank: the :class:`~graspnet_affordance.detection.ShapeModelBank` (its codebooks give the PAS types).
        positives: per model its training fragments as ``(contours, window [x0, y0, x1, y1])``; the windows'
            images also give the hard negatives (their windows away from the target).
        negatives: per model a pool of images (contours) without the target, e.g. other categories' views;
            backgrounds: per model a pool of background images (contours). ``config.negative_images`` images are
            drawn per model, ``config.background_share`` of them backgrounds (where there are any). A pool is
            read only at the positions drawn (a lazy sequence extracts only those images).
        config: the classifier settings; detection: the window scales (``window_scales``).
        seed: of the negative windows' draws; step: called once per model (progress).
    Returns:
        :class:`WindowClassifiers` for the bank's models, in its order.
    """
    from sklearn.svm import SVC  # the reference C-SVC; only learning needs it

    config, detection = config or WindowConfig(), detection or bank.detection
    M = len(bank)
    backgrounds = backgrounds if backgrounds is not None else [[] for _ in range(M)]
    if len(positives) != M or len(negatives) != M or len(backgrounds) != M:
        raise ValueError(f"train_window_classifiers: {len(positives)} positive and {len(negatives)} negative lists "
                         f"for {M} models")
    scales = detection.window_scales.numpy()
    rng = np.random.default_rng(seed)
    D = config.grid[0] * config.grid[1] * max([len(t) for t in bank.codebooks.values()] + [1])
    out: list[_Solution] = []
    for m in range(M):  # scikit-learn solves one problem at a time; models differ in their data
        if not positives[m]:
            raise ValueError(f"train_window_classifiers: model {m} ({bank.group[m]}) has no positive window")
        x, y, size = _training_windows(bank.codebook(bank.category[m]), positives[m], negatives[m], backgrounds[m],
                                       config, scales, rng)
        svc = SVC(C=config.C, kernel="poly", degree=config.degree, gamma=config.gamma, coef0=config.coef0,
                  class_weight="balanced").fit(x, y)
        out.append(_Solution(svc.support_vectors_, svc.dual_coef_[0], float(svc.intercept_[0]), size))
        if step is not None:
            step()
    return _padded(out, D, config)


class _Solution(NamedTuple):
    """One model's C-SVC: support vectors (V, D_m), dual coefficients (V,), intercept, mean window size (2,)."""

    support: np.ndarray
    dual: np.ndarray
    intercept: float
    size: np.ndarray


def _training_windows(book, positives, negatives, backgrounds, config: WindowConfig, scales: np.ndarray,
                      rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One model's training set: histograms (N, D) and labels (N,) of its fragments' windows (1), windows of its
    training images away from the target and of drawn negative and background images (0); and the mean size
    (2,) of its positive windows (the size negatives are drawn at)."""
    size = np.mean([np.asarray(b[2:], float) - np.asarray(b[:2], float) for _, b in positives], 0)
    feats = [_features(contours, book, np.asarray(box, float)[None], config.grid, 1) for contours, box in positives]
    feats += [_features(contours, book, negative_windows(contours, size, scales, config.windows_per_image, rng,
                                                         box), config.grid, 0) for contours, box in positives]
    n_bg = min(len(backgrounds), round(config.background_share * config.negative_images))
    for pool, n in ((backgrounds, n_bg), (negatives, config.negative_images - n_bg)):
        for k in rng.permutation(len(pool))[:n]:
            image = pool[int(k)]
            feats.append(_features(image, book, negative_windows(image, size, scales, config.windows_per_image, rng),
                                   config.grid, 0))
    x = np.concatenate([f[0] for f in feats])
    y = np.concatenate([f[1] for f in feats])
    if (y == 0).all():  # no negative image at all: a window is a positive only when it matches one
        x, y = np.concatenate([x, np.zeros((1, x.shape[1]))]), np.concatenate([y, [0]])
    return x, y, size


def _padded(out: list[_Solution], D: int, config: WindowConfig) -> WindowClassifiers:
    """The per-model solutions padded into one :class:`WindowClassifiers` record (D histogram bins)."""
    M = len(out)
    V = max([len(o.dual) for o in out] + [0])
    support = torch.zeros(M, V, D, dtype=torch.float64)
    dual = torch.zeros(M, V, dtype=torch.float64)
    for m, o in enumerate(out):
        support[m, : len(o.dual), : o.support.shape[1]] = torch.as_tensor(o.support)
        dual[m, : len(o.dual)] = torch.as_tensor(o.dual)
    return WindowClassifiers(support, dual, torch.tensor([o.intercept for o in out], dtype=torch.float64),
                             torch.full((M,), float(config.gamma), dtype=torch.float64),
                             torch.as_tensor(np.array([o.size for o in out]).reshape(M, 2), dtype=torch.float64),
                             tuple(config.grid), int(config.degree), float(config.coef0))


def _buckets(support: Tensor, ratio: float = 2.0) -> list[Tensor]:
    """Model indices grouped by support-vector count (M,), each group's largest at most ``ratio`` x its smallest:
    a batch is padded to its widest classifier, and the counts of one bank span 20 to 1,000."""
    order = torch.argsort(support, stable=True)
    groups, start = [], 0
    for k in range(1, len(order) + 1):  # one pass over the sorted counts
        if k == len(order) or support[order[k]] > ratio * max(int(support[order[start]]), 1):
            groups.append(order[start:k])
            start = k
    return groups


def window_seeds(bank, contours, codebook: PASCodebook, config: DetectionConfig, chunk: int = 2048
                 ) -> HoughHypotheses:
    """``config.initial_matches`` sliding-window hypotheses per model of ``bank`` in one image.

    Every window centred on a ``config.window_step`` grid over the image's PAS (the foreground, when the
    background is suppressed), at ``config.window_scales`` x each model's training window, is scored by the
    model's classifier; non-maximum suppression keeps the best. Returns centre (M, H, 2) pixels, scale (M, H)
    pixels per model unit (the window's scale x the model's training window diagonal, as Hough voting gives
    it), score (M, H) the SVM decision values, valid (M, H).
    """
    clf = bank.windows
    if clf is None:
        raise ValueError("hypotheses=window: the bank has no window classifiers (learn it with "
                         "visual_learning.detection.hypotheses=window)")
    dt, dev = config.torch_dtype, bank.device
    h, w = contours.shape
    M, H = len(bank), config.initial_matches
    loc, wt = _weights(contours, codebook, dt, dev)
    if not len(loc):
        z = torch.zeros(M, H, dtype=dt, device=dev)
        return HoughHypotheses(torch.zeros(M, H, 2, dtype=dt, device=dev), torch.ones(M, H, dtype=dt, device=dev), z,
                               z.clone(), torch.zeros(M, H, dtype=torch.bool, device=dev))
    table = integral_histogram(loc, wt, (w, h))
    extent = torch.cat([loc.amin(0), loc.amax(0)])
    windows, scale, valid = scan_grid(extent, clf.size.to(dt), config.window_scales.to(dtype=dt, device=dev),
                                      config.window_step, (w, h))
    D = clf.support.shape[-1]
    score = torch.empty(windows.shape[:2], dtype=dt, device=dev)
    n_support = (clf.dual != 0).sum(1)
    for group in _buckets(n_support):  # a few groups of similar support size, not one per model
        V = int(n_support[group].max())  # support vectors come first in each row (train_window_classifiers, take)
        svm = PolynomialSVM(clf.support[group, :V].to(dt), clf.dual[group, :V].to(dt), clf.intercept[group].to(dt),
                            clf.gamma[group].to(dt), clf.coef0, clf.degree)
        score[group] = torch.cat([  # chunks of windows bound the (M, chunk, D) features in memory
            svm.decision(torch.nn.functional.pad(tiled_histograms(table, windows[group, i:i + chunk], clf.grid),
                                                 (0, D - table.shape[-1] * clf.grid[0] * clf.grid[1])))
            for i in range(0, windows.shape[1], chunk)], 1)
    idx, found = top_windows(score, windows, valid, H, config.window_nms)
    box = windows.gather(1, idx[..., None].expand(-1, -1, 4))
    px = scale.gather(1, idx) * bank.box_diagonal.to(dt)[:, None]
    return HoughHypotheses((box[..., :2] + box[..., 2:]) / 2, px, torch.zeros_like(px), score.gather(1, idx), found)
