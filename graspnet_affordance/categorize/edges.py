"""Edge rules: from the pairwise L of Eq. 5.1 to the weighted graph that HCS cuts (§5.3).

Every rule starts from ``s_ij = min(L_ij, L_ji)`` (Eq. 5.2), computed either on raw L or on
L relative to a structureless reference (``relative_log_likelihood``: 0 means "no better than
one Gaussian blob of the data's own size"), and returns a weighted adjacency m (n, n) in
[0, 1] with an edge exactly where m > 0, so that ``modified_hcs(m, 0)`` clusters it.

========== ============================================================ ====================
rule       weight and edge                                               threshold's unit
========== ============================================================ ====================
seed       the seed's m_ij on raw L, edge where s_ij > t                 nats per sample
relative   the seed's m_ij on relative L, edge where s_ij > t            nats per sample
ratio      m_ij = max(s_ij, 0) / max(s_ii, s_jj) on relative L (the      none (0 to 1)
           seed's own normalisation), edge where m_ij > t
gap        exp(s_ij - max(s_ii, s_jj)) on relative L, edge where the     nats per sample
           gap is under t
ratio_auto the ratio rule with t chosen from the data: the midpoint of    none (t is ignored)
           the widest gap between consecutive sorted values of {0} and
           the positive m_ij (``largest_gap_threshold``)
========== ============================================================ ====================

Every rule takes either similarity (``EdgeRule.similarity``): ``object``, Eq. 5.2's L as it is, or ``type``,
L replaced by the per-type ``L~`` of ``categorize.per_type`` (every grasp type of the data object must be
explained, not the average; ``L~ <= L``, so an edge under ``type`` is an edge under ``object`` and
``edge_levels`` stay necessary conditions for it).

``seed`` is Eq. 5.2 with the seed's threshold 0; it depends on the units of the positions (a
change of units shifts every L by one constant). ``relative`` and ``gap`` are invariant to
that shift, ``ratio`` is also free of the scale of L: t is the share of the better self-fit's
advantage over the blob that the pair must keep. That is what separates a nested category
(one whose grasp types are a subset of another's): the subset's model explains the superset's
handle grasps worse than a blob does per sample, but the superset's other grasps well enough
that s_ij stays positive; its share of the self-fit is what falls (docs/categorize.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from .hcs import HCSResult, attach_singletons, modified_hcs
from .per_type import TypeScores, type_log_likelihood
from .similarity import gap_adjacency, relative_log_likelihood, similarity_matrix, weighted_adjacency

__all__ = [
    "Categories",
    "DEFAULT_THRESHOLDS",
    "EDGE_RULES",
    "TYPE_THRESHOLDS",
    "cluster_objects",
    "SIMILARITIES",
    "EdgeRule",
    "edge_levels",
    "edge_weights",
    "one_way_weights",
    "rule_log_likelihood",
    "repair_candidates",
    "largest_gap_threshold",
    "threshold_used",
]

EDGE_RULES = ("seed", "relative", "ratio", "gap", "ratio_auto")
SIMILARITIES = ("object", "type")


# Each rule's own default threshold (the panel of docs/categorize.md): a rule chosen without a threshold never
# inherits another rule's, whose unit differs.
DEFAULT_THRESHOLDS = {"seed": 0.0, "relative": 0.0, "ratio": 0.65, "gap": 2.0, "ratio_auto": 0.0}
# With the per-type similarity (the panel's second calibration, docs/categorize.md: the middle of the widest run
# of ratio thresholds at which the most panel sets reach ARI 0.95); the others as on L.
TYPE_THRESHOLDS = {**DEFAULT_THRESHOLDS, "ratio": 0.68}


@dataclass(frozen=True)
class EdgeRule:
    """One edge rule: ``name`` in ``EDGE_RULES``, its threshold t (see the module's table; None: the rule's
    default, ``DEFAULT_THRESHOLDS``, with similarity ``type`` ``TYPE_THRESHOLDS``) and the similarity it reads,
    ``object`` (L) or ``type`` (the per-type L~, ``categorize.per_type``). The record's own default is the
    object-level ratio rule; the categorisation task's default is the config's (``categorize.similarity``)."""

    name: str = "ratio"
    threshold: float | None = None
    similarity: str = "object"

    def __post_init__(self):
        if self.name not in EDGE_RULES:
            raise ValueError(f"edge rule: expected one of {EDGE_RULES}, got {self.name!r}")
        if self.similarity not in SIMILARITIES:
            raise ValueError(f"similarity: expected one of {SIMILARITIES}, got {self.similarity!r}")
        if self.threshold is None:
            table = TYPE_THRESHOLDS if self.similarity == "type" else DEFAULT_THRESHOLDS
            object.__setattr__(self, "threshold", table[self.name])
        object.__setattr__(self, "threshold", float(self.threshold))
        if self.name == "ratio" and not 0.0 <= self.threshold < 1.0:
            raise ValueError(f"edge rule 'ratio': threshold must be in [0, 1), got {self.threshold}")
        if self.name == "gap" and self.threshold <= 0.0:
            raise ValueError(f"edge rule 'gap': threshold must be > 0 nats per sample, got {self.threshold}")

    def __str__(self) -> str:
        return f"{self.name} {self.threshold:g}" + (" per type" if self.similarity == "type" else "")


def rule_log_likelihood(L: Tensor, reference: Tensor, rule: EdgeRule, types: TypeScores | None = None) -> Tensor:
    """The L a rule reads: L itself (similarity ``object``) or the per-type L~ (``type``, from ``types``).

    Args:
        L: (n, n) mean log-density per sample, model i (row), data j (column).
        reference: (n,) each object's reference mean log-density.
        rule: the edge rule.
        types: the pairs' ``TypeScores`` (needed for similarity ``type``).
    Returns:
        (n, n) in L's dtype.
    """
    if rule.similarity == "object":
        return L
    if types is None:
        raise ValueError("edge rule with similarity 'type': needs the pairs' TypeScores (types)")
    return type_log_likelihood(L, reference, types)


def edge_weights(L: Tensor, reference: Tensor, rule: EdgeRule, types: TypeScores | None = None) -> Tensor:
    """Weighted adjacency of a rule.

    Args:
        L: (n, n) mean log-density per sample, model i (row), data j (column).
        reference: (n,) each object's reference mean log-density (``reference_log_density``).
        rule: the edge rule.
        types: the pairs' ``TypeScores``, for similarity ``type`` (ignored for ``object``).
    Returns:
        (n, n) symmetric weights in [0, 1], zero diagonal; an edge exactly where > 0.
    """
    L = rule_log_likelihood(L, reference, rule, types)
    return _weights(L, reference, rule)


def _weights(L: Tensor, reference: Tensor, rule: EdgeRule) -> Tensor:
    """``edge_weights`` on the L the rule reads."""
    if rule.name == "seed":
        return weighted_adjacency(similarity_matrix(L), rule.threshold)
    s = similarity_matrix(relative_log_likelihood(L, reference))
    if rule.name == "relative":
        return weighted_adjacency(s, rule.threshold)
    if rule.name == "gap":
        return gap_adjacency(s, rule.threshold)
    m = weighted_adjacency(s, 0.0)
    t = largest_gap_threshold(m) if rule.name == "ratio_auto" else rule.threshold
    return torch.where(m > t, m, torch.zeros_like(m))


def edge_levels(self_fit: Tensor, reference: Tensor, rule: EdgeRule) -> tuple[Tensor, Tensor]:
    """What each direction of a pair must beat for an edge, from the self-fits alone.

    For every rule but ``ratio_auto`` (whose threshold depends on all pairs), ``edge_weights`` has
    an edge (i, j) exactly when ``L_ij > level_ij`` and ``L_ji > level_ji``. The level depends only
    on the diagonal ``L_ii`` and the references, so a pair search can be skipped once either
    direction is known (or screened) to fall short.

    Args:
        self_fit: (n,) L_ii, each object's samples under its own model after alignment.
        reference: (n,) each object's reference mean log-density.
        rule: the edge rule.
    Returns:
        level: (n, n) on raw L, model i (row), data j (column); +inf where no edge is possible.
        scale: (n, n) ``max(s_ii, s_jj)`` on relative L clamped at 0: the self-fits' advantage over
            the reference blob, the unit a screen's margin is measured in.
    """
    if rule.name == "ratio_auto":
        raise ValueError("edge rule 'ratio_auto': its threshold depends on every pair, so no level is known "
                         "from the self-fits")
    d = self_fit - reference  # s_ii on relative L
    D = torch.maximum(d.unsqueeze(0), d.unsqueeze(1))  # (n, n)
    ref_col = reference.unsqueeze(0).expand_as(D)  # the data object's reference, for L_ij
    t = rule.threshold
    inf = torch.full_like(D, math.inf)
    if rule.name == "seed":  # the seed's m_ij on raw L: s_ij > t, and max(s_ii, s_jj) > t for a positive weight
        raw = torch.maximum(self_fit.unsqueeze(0), self_fit.unsqueeze(1))
        level = torch.where(raw > t, torch.full_like(D, t), inf)
    elif rule.name == "relative":
        level = torch.where(D > t, t + ref_col, inf)
    elif rule.name == "gap":
        level = D - t + ref_col
    else:  # ratio: max(s, 0) / D > t needs D > 0 and s > t D (and s > 0 at t = 0)
        level = torch.where(D > 0, t * D + ref_col, inf)
    return level, D.clamp_min(0.0)


def repair_candidates(edges: Tensor, unsure: Tensor, min_common: int) -> Tensor:
    """Pairs a screen may have lost inside a dense group: unsure pairs with many common neighbours.

    A category is a highly connected subgraph, so two of its members that are not joined share
    most of their neighbours. A pair whose edge a screen could have missed (``unsure``) and whose
    objects have at least ``min_common`` common neighbours among the known edges is worth a full
    alignment.

    Args:
        edges: (n, n) bool, symmetric, the edges known so far.
        unsure: (n, n) bool, pairs whose edge is not known (e.g. both directions only screened).
        min_common: at least this many common neighbours (>= 1).
    Returns:
        (n, n) bool, symmetric, False on the diagonal.
    """
    if min_common < 1:
        raise ValueError(f"min_common: expected >= 1, got {min_common}")
    e = edges.to(torch.float64)
    common = e @ e
    out = unsure & unsure.transpose(0, 1) & (common >= min_common)
    return out & ~torch.eye(out.shape[0], dtype=torch.bool, device=out.device)


def one_way_weights(L: Tensor, reference: Tensor, rule: EdgeRule, types: TypeScores | None = None) -> Tensor:
    """The weight each pair would get if both its directions were the one direction (model i, data j).

    ``edge_weights`` reads ``min(L_ij, L_ji)`` (Eq. 5.2); here entry (i, j) is the rule's weight of the
    symmetric pair whose both directions are L_ij, so ``edge_weights`` is the elementwise minimum of this
    matrix and its transpose (for ``ratio_auto`` with the threshold found in ``edge_weights``'s pairs).
    Entry (i, j) > 0: model i explains object j's grasps well enough for an edge, whatever object j's
    model does with object i's.

    Args:
        L, reference, rule, types: as for ``edge_weights``.
    Returns:
        (n, n) weights in [0, 1], zero diagonal, not symmetric.
    """
    L = rule_log_likelihood(L, reference, rule, types)
    if rule.name == "ratio_auto":
        rule = EdgeRule("ratio", threshold_used(L, reference, EdgeRule("ratio_auto")))
    # The rule reads L relative to the data object's reference (all but seed): the mirrored entry (j, i) gets
    # the L whose relative value is L_ij's, L_ij - ref_j + ref_i.
    ref = torch.zeros_like(reference) if rule.name == "seed" else reference
    mirrored = (L - ref.unsqueeze(0)).transpose(0, 1) + ref.unsqueeze(0)
    upper = torch.triu(torch.ones_like(L, dtype=torch.bool), 1)
    lower = upper.transpose(0, 1)
    down = torch.where(lower, mirrored, L)  # (i, j) and (j, i) both read L_ij for i < j
    up = torch.where(upper, mirrored, L)  # both read L_ij for i > j
    return torch.where(upper, _weights(down, reference, rule), _weights(up, reference, rule))


def threshold_used(L: Tensor, reference: Tensor, rule: EdgeRule, types: TypeScores | None = None) -> float:
    """The threshold the rule applies to these L: its own, or for ``ratio_auto`` the one found in the data."""
    if rule.name != "ratio_auto":
        return rule.threshold
    L = rule_log_likelihood(L, reference, rule, types)
    s = similarity_matrix(relative_log_likelihood(L, reference))
    return largest_gap_threshold(weighted_adjacency(s, 0.0))


def largest_gap_threshold(m: Tensor) -> float:
    """The midpoint of the widest gap between consecutive sorted values of {0} and the positive m_ij (i < j).

    Args:
        m: (n, n) symmetric ratio weights (``edge_weights`` with the ratio rule at t = 0).
    Returns:
        t in [0, 1); 0 when no pair has a positive weight.
    """
    n = m.shape[-1]
    iu = torch.triu_indices(n, n, 1, device=m.device)
    v = m[iu[0], iu[1]]
    v = torch.cat([v.new_zeros(1), v[v > 0].sort().values])
    if len(v) < 2:
        return 0.0
    k = int(torch.argmax(v[1:] - v[:-1]))
    return float(0.5 * (v[k] + v[k + 1]))


@dataclass
class Categories:
    """The categories a rule finds (``cluster_objects``).

    Attributes:
        labels: (n,) int category of each object, numbered by each category's smallest object index.
        weights: (n, n) the rule's edge weights (``edge_weights``).
        hcs: the modified HCS result on them (its labels before any attachment).
        attached: (n,) bool, objects HCS left alone that joined a category (``attach_singletons``).
    """

    labels: np.ndarray
    weights: Tensor
    hcs: HCSResult
    attached: np.ndarray


def cluster_objects(L: Tensor, reference: Tensor, rule: EdgeRule, types: TypeScores | None = None,
                    attach: bool = False) -> Categories:
    """Categories from the pair matrix: the rule's edge weights, modified HCS, and with ``attach`` every object
    HCS leaves alone joined to the category it relates to one way (``attach_singletons``, on the rule's
    ``one_way_weights``).

    Args:
        L: (n, n) mean log-density per sample, model i (row), data j (column).
        reference: (n,) each object's reference mean log-density.
        rule: the edge rule; types: the pairs' ``TypeScores`` (for similarity ``type``).
        attach: attach the singletons.
    Returns:
        Categories.
    """
    m = edge_weights(L, reference, rule, types)
    hcs = modified_hcs(m, 0.0)
    labels, attached = hcs.labels, np.zeros(len(hcs.labels), dtype=bool)
    if attach:
        labels, attached = attach_singletons(labels, one_way_weights(L, reference, rule, types))
    return Categories(labels, m, hcs, attached)
