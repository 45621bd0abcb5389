"""Unified grasp affordance models of the found categories (§5.4).

Per category, every object is aligned to the first one (arbitrarily chosen, as
in the seed), its samples are mapped into the first object's frame with that
alignment (Eq. 5.1's transform), one PoseMixture is fitted to all mapped
samples with the unified ICL punishment (the seed's Table 6.1 uses 13 in its
form; ``ZETA_UNIFIED`` = 2.6 here, see ``mixtures.icl``), and each sample is
assigned to its maximum-a-posteriori component, its grasp type.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from .align import ObjectAligner, align_to_mixture
from .metrics import adjusted_rand_index

__all__ = ["UnifiedCategoryModel", "grasp_type_agreement", "unified_category_model"]


@dataclass
class UnifiedCategoryModel:
    """Result of ``unified_category_model``.

    Attributes:
        model: PoseMixture (batch shape ()) in the first member's frame.
        p: (M, 3), q: (M, 4) all members' samples in that frame.
        member: (M,) index (into ``members``) of the object each sample came from.
        grasp_type: (M,) component index of each sample (its grasp type).
        log_likelihood: (len(members),) L of each member against the first's model.
    """

    model: nn.Module
    p: Tensor
    q: Tensor
    member: Tensor
    grasp_type: Tensor
    log_likelihood: Tensor


def unified_category_model(
    models: list[nn.Module],
    p_list: list[Tensor],
    q_list: list[Tensor],
    members,
    zeta: float = 2.6,
    aligner: ObjectAligner | None = None,
    generator: torch.Generator | None = None,
    **fit_options,
) -> UnifiedCategoryModel:
    """Fit one model on all samples of a category, in its first member's frame.

    Args:
        models: per-object PoseMixtures (batch shape ()).
        p_list, q_list: per-object samples, (N_j, 3) and (N_j, 4).
        members: object indices of the category; the first is the reference.
        zeta: ICL punishment factor (``mixtures.ZETA_UNIFIED``).
        aligner: the alignment search; default ``ObjectAligner()``.
        generator: for the train/validation split and the EM restarts.
        **fit_options: passed on to ``fit_pose_mixture`` (max_components, restarts, ...).
    Returns:
        UnifiedCategoryModel.
    """
    from ..mixtures import fit_pose_mixture

    members = [int(m) for m in members]
    if not members:
        raise ValueError("members: need at least one object")
    ref = members[0]
    c1 = p_list[ref].mean(0)
    ps, qs, Ls = [], [], []
    for m in members:  # one small alignment per member (a handful of objects)
        if m == ref:
            ps.append(p_list[m])
            qs.append(q_list[m])
            Ls.append(models[ref].log_prob(p_list[m], q_list[m]).mean())
            continue
        found = align_to_mixture(models[ref], p_list[m], q_list[m], target_centroid=c1, aligner=aligner)
        y, qy = found.apply(p_list[m], q_list[m])
        ps.append(y)
        qs.append(qy)
        Ls.append(found.log_likelihood)
    p, q = torch.cat(ps), torch.cat(qs)
    member = torch.cat([torch.full((len(x),), k, dtype=torch.long) for k, x in enumerate(ps)])
    # The seed's 2:1:1 split: half for EM, the rest as validation for ICL.
    perm = torch.randperm(len(p), generator=generator)
    train, val = perm[: len(p) // 2], perm[len(p) // 2 :]
    fit = fit_pose_mixture(p[train], q[train], p[val], q[val], zeta=zeta, generator=generator, **fit_options)
    grasp_type = fit.model.log_joint(p, q).argmax(-1)
    return UnifiedCategoryModel(fit.model, p, q, member, grasp_type, torch.stack(Ls))


def grasp_type_agreement(grasp_type: Tensor, labels_true) -> float:
    """Adjusted Rand index of the assigned grasp types against true labels (M,)."""
    return adjusted_rand_index(labels_true, grasp_type)
