"""Categorise objects by how they are grasped (seed §5.2 to §5.4).

* ``align``: Eq. 5.1, batched multi-start alignment of one object's grasps to
  another object's affordance model (Algorithms 2 to 5).
* ``similarity``: L for all ordered pairs, s = min(L, L^T) (Eq. 5.2), the
  weighted adjacency and unit-free normalisations.
* ``per_type``: the similarity per grasp type (every proto-grasp component of an object explained).
* ``edges``: the edge rules that turn L into the graph HCS cuts (``EdgeRule``).
* ``hcs``: the modified Highly Connected Subgraphs clustering (Algorithms 6, 7).
* ``metrics``: Rand and adjusted Rand index.
* ``unified``: one model per found category, grasp types per sample (§5.4).
"""

from .align import (
    SCREEN_SEARCH,
    Alignment,
    AlignSearch,
    ObjectAligner,
    align_to_mixture,
    apply_alignment,
    mixture_log_prob_fn,
    stack_mixtures,
)
from .edges import (
    DEFAULT_THRESHOLDS,
    EDGE_RULES,
    SIMILARITIES,
    TYPE_THRESHOLDS,
    Categories,
    EdgeRule,
    cluster_objects,
    edge_levels,
    edge_weights,
    largest_gap_threshold,
    one_way_weights,
    repair_candidates,
    rule_log_likelihood,
    threshold_used,
)
from .hcs import HCSResult, HCSStep, attach_singletons, edge_connectivity, edge_cut, modified_hcs
from .metrics import adjusted_rand_index, contingency_table, rand_index
from .per_type import (
    TypeScores,
    aligned_sample_log_density,
    component_responsibilities,
    reference_sample_log_density,
    type_log_likelihood,
    type_ratios,
    type_scores,
)
from .similarity import (
    gap_adjacency,
    log_likelihood_gap,
    pad_samples,
    pair_log_likelihood,
    pairwise_log_likelihood,
    reference_log_density,
    relative_log_likelihood,
    sample_centroids,
    similarity_matrix,
    threshold_sweep,
    weighted_adjacency,
)
from .unified import UnifiedCategoryModel, grasp_type_agreement, unified_category_model, unified_category_models

__all__ = [
    "Categories",
    "cluster_objects",
    "SIMILARITIES",
    "TYPE_THRESHOLDS",
    "TypeScores",
    "aligned_sample_log_density",
    "attach_singletons",
    "component_responsibilities",
    "one_way_weights",
    "reference_sample_log_density",
    "rule_log_likelihood",
    "type_log_likelihood",
    "type_ratios",
    "type_scores",
    "AlignSearch",
    "SCREEN_SEARCH",
    "EDGE_RULES",
    "EdgeRule",
    "edge_levels",
    "edge_weights",
    "largest_gap_threshold",
    "threshold_used",
    "DEFAULT_THRESHOLDS",
    "unified_category_models",
    "Alignment",
    "HCSResult",
    "HCSStep",
    "UnifiedCategoryModel",
    "ObjectAligner",
    "adjusted_rand_index",
    "align_to_mixture",
    "apply_alignment",
    "contingency_table",
    "edge_connectivity",
    "edge_cut",
    "gap_adjacency",
    "grasp_type_agreement",
    "log_likelihood_gap",
    "mixture_log_prob_fn",
    "modified_hcs",
    "pad_samples",
    "pair_log_likelihood",
    "pairwise_log_likelihood",
    "rand_index",
    "repair_candidates",
    "reference_log_density",
    "relative_log_likelihood",
    "sample_centroids",
    "similarity_matrix",
    "stack_mixtures",
    "threshold_sweep",
    "unified_category_model",
    "weighted_adjacency",
]
