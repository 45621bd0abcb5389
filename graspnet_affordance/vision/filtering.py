"""Model filtering (seed §7.2, §8.4.2): mean-energy top-k, then a per-model threshold by Cohen's kappa or KSD.

Step I ranks the models of each grasp type by their mean matching energy on their
own training fragments (low is good) and keeps

    k = min(m, max(0.8 m, 10))   for unidirectional (Dimroth-Watson) types,
    k = min(m, max(0.8 m, 5))    for rotationally symmetric (girdle) types,

m the number of models of the type. "At least 80 percent" is read as ceil(0.8 m).

Step II matches every surviving model to validation images; each match is labelled
correct / wrong / unknown by the Appendix B assessment (``vision`` and ``assessment``
modules do that), unknowns are left out, and the model threshold t_i is swept.
An image is "detected" when the match score exceeds t_i (Algorithm 9's ``>``).
With the correct matches as positives and the wrong ones as negatives,

    kappa = (p_o - p_e) / (1 - p_e)                                          (Eq. 7.1)

with observed agreement p_o = (TP + TN) / n and chance agreement
p_e = ((TP + FP)(TP + FN) + (FN + TN)(FP + TN)) / n^2. t*_i maximises kappa and
models with kappa_max < kappa_th (0.1) are dropped. The alternative of §8.4.2 is
the Kolmogorov-Smirnov distance KSD = max_t (TPR - FPR). Where p_e = 1 (one class
only, or everything on one side) kappa is 0: no better than a fixed strategy.

Candidate thresholds are ``-inf`` (everything detected) and every finite score of
the model; the sweep for all models is one (M, V, T) comparison. Ties of the
maximum go to the lowest threshold (the most permissive model).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

__all__ = ["keep_count", "energy_filter", "ThresholdSweep", "confusion_counts", "cohen_kappa", "ks_distance",
           "sweep_thresholds"]


def keep_count(m: Tensor, girdle: Tensor) -> Tensor:
    """Step I's k per grasp type: ``min(m, max(ceil(0.8 m), 10 if Watson else 5))``.

    Args:
        m: (...,) int models per type; girdle: (...,) bool rotationally symmetric type.
    Returns:
        (...,) int k.
    """
    m = torch.as_tensor(m)
    floor = torch.where(torch.as_tensor(girdle, dtype=torch.bool), 5, 10)
    eighty = torch.ceil(0.8 * m.to(torch.float64) - 1e-9).to(m.dtype)
    return torch.minimum(m, torch.maximum(eighty, floor.to(m.dtype)))


def energy_filter(mean_energy: Tensor, group: Tensor, girdle: Tensor) -> Tensor:
    """Step I: keep the k lowest-energy models of every grasp type.

    Args:
        mean_energy: (M,) mean matching energy of each model on its training fragments.
        group: (M,) int grasp-type index of each model.
        girdle: (M,) bool, the model's type is rotationally symmetric (constant within a group).
    Returns:
        (M,) bool kept.
    """
    e = torch.as_tensor(mean_energy, dtype=torch.float64)
    group = torch.as_tensor(group, dtype=torch.long)
    girdle = torch.as_tensor(girdle, dtype=torch.bool)
    if e.dim() != 1 or group.shape != e.shape or girdle.shape != e.shape:
        raise ValueError(f"expected (M,) energies, groups and girdle flags, got {tuple(e.shape)}, "
                         f"{tuple(group.shape)}, {tuple(girdle.shape)}")
    M = e.shape[0]
    if M == 0:
        return torch.zeros(0, dtype=torch.bool)
    e = torch.nan_to_num(e, nan=math.inf)
    # Rank within group: sort by energy, then stably by group, and count the position inside each group.
    order = torch.sort(e, stable=True).indices
    order = order[torch.sort(group[order], stable=True).indices]
    g_sorted = group[order]
    first = torch.searchsorted(g_sorted, g_sorted, right=False)
    rank = torch.empty(M, dtype=torch.long)
    rank[order] = torch.arange(M) - first
    m = torch.bincount(group, minlength=int(group.max()) + 1)
    g_girdle = torch.zeros_like(m, dtype=torch.bool).scatter_(0, group, girdle)
    k = keep_count(m, g_girdle)
    return rank < k[group]


class ThresholdSweep(NamedTuple):
    """Per model: thresholds (M, T), kappa (M, T), ksd (M, T); the chosen ``best`` (M,) index, ``threshold``
    (M,) t*, ``value`` (M,) the maximised measure, and counts (M, T) tp, fp, fn, tn."""

    thresholds: Tensor
    kappa: Tensor
    ksd: Tensor
    best: Tensor
    threshold: Tensor
    value: Tensor
    tp: Tensor
    fp: Tensor
    fn: Tensor
    tn: Tensor


def confusion_counts(score: Tensor, label: Tensor, thresholds: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """TP, FP, FN, TN of "detected = score > t" against labels, for every threshold.

    Args:
        score: (M, V) match scores (``-inf`` for no match); label: (M, V) int, 1 correct, 0 wrong, -1 unknown.
        thresholds: (M, T).
    Returns:
        four (M, T) float64 counts.
    """
    det = score.unsqueeze(-1) > thresholds.unsqueeze(-2)  # (M, V, T)
    pos = (label == 1).unsqueeze(-1)
    neg = (label == 0).unsqueeze(-1)
    f = torch.float64
    tp = (det & pos).sum(-2).to(f)
    fp = (det & neg).sum(-2).to(f)
    fn = (~det & pos).sum(-2).to(f)
    tn = (~det & neg).sum(-2).to(f)
    return tp, fp, fn, tn


def cohen_kappa(tp: Tensor, fp: Tensor, fn: Tensor, tn: Tensor) -> Tensor:
    """Eq. 7.1 from confusion counts (any shape); 0 where the chance agreement is 1 or n = 0."""
    n = tp + fp + fn + tn
    nn = n.clamp_min(1)
    po = (tp + tn) / nn
    pe = ((tp + fp) * (tp + fn) + (fn + tn) * (fp + tn)) / nn.square()
    ok = (n > 0) & (pe < 1 - 1e-12)
    return torch.where(ok, (po - pe) / (1 - pe).clamp_min(1e-12), torch.zeros_like(po))


def ks_distance(tp: Tensor, fp: Tensor, fn: Tensor, tn: Tensor) -> Tensor:
    """TPR - FPR (§8.4.2); a rate with an empty denominator counts as 0."""
    tpr = tp / (tp + fn).clamp_min(1)
    fpr = fp / (fp + tn).clamp_min(1)
    return tpr - fpr


def sweep_thresholds(score: Tensor, label: Tensor, measure: str = "kappa") -> ThresholdSweep:
    """Sweep each model's threshold over its own scores and pick t* maximising kappa or KSD.

    Args:
        score: (M, V) validation match scores, ``-inf`` (or NaN) where the model found no match.
        label: (M, V) int: 1 correct, 0 wrong, -1 unknown (left out).
        measure: "kappa" (§7.2) or "ksd" (§8.4.2).
    Returns:
        :class:`ThresholdSweep`; T = V + 1 candidates per model (``-inf``, then the sorted scores; ``-inf``
        padding repeats the first candidate).
    """
    if measure not in ("kappa", "ksd"):
        raise ValueError(f"measure must be 'kappa' or 'ksd', got {measure!r}")
    score = torch.as_tensor(score, dtype=torch.float64)
    label = torch.as_tensor(label, dtype=torch.long)
    if score.dim() != 2 or label.shape != score.shape:
        raise ValueError(f"expected score and label (M, V), got {tuple(score.shape)}, {tuple(label.shape)}")
    score = torch.nan_to_num(score, nan=-math.inf)
    M = score.shape[0]
    cand = torch.cat([torch.full((M, 1), -math.inf, dtype=score.dtype), torch.sort(score, -1).values], -1)
    tp, fp, fn, tn = confusion_counts(score, label, cand)
    kappa = cohen_kappa(tp, fp, fn, tn)
    ksd = ks_distance(tp, fp, fn, tn)
    value = kappa if measure == "kappa" else ksd
    best_value = value.max(-1, keepdim=True).values
    # Lowest threshold among the maxima: the first maximum in ascending order of candidates.
    best = (value >= best_value - 1e-12).to(torch.int8).argmax(-1)
    rows = torch.arange(M)
    return ThresholdSweep(cand, kappa, ksd, best, cand[rows, best], value[rows, best], tp, fp, fn, tn)
