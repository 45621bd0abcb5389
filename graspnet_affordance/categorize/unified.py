"""Unified grasp affordance models of the found categories (§5.4).

Per category, every object is aligned to the first one (arbitrarily chosen, as
in the seed), its samples are mapped into the first object's frame with that
alignment (Eq. 5.1's transform), one PoseMixture is fitted to all mapped
samples with the unified ICL punishment (the seed's Table 6.1 uses 13 in its
form; ``ZETA_UNIFIED`` = 2.6 here, see ``mixtures.icl``), and each sample is
assigned to its maximum-a-posteriori component, its grasp type.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor, nn

from ..mixtures.icl import ZETA_UNIFIED
from .align import Alignment, ObjectAligner, align_to_mixture
from .metrics import adjusted_rand_index
from .similarity import pad_samples

__all__ = ["UnifiedCategoryModel", "grasp_type_agreement", "unified_category_model", "unified_category_models"]


@dataclass
class UnifiedCategoryModel:
    """Result of ``unified_category_model``.

    Attributes:
        model: PoseMixture (batch shape ()) in the first member's frame.
        p: (M, 3), q: (M, 4) all members' samples in that frame.
        member: (M,) index (into ``members``) of the object each sample came from.
        grasp_type: (M,) component index of each sample (its grasp type).
        log_likelihood: (len(members),) L of each member against the first's model.
        alignments: per member the Alignment (batch shape ()) that maps its frame into the
            first member's; None for the first member itself.
    """

    model: nn.Module
    p: Tensor
    q: Tensor
    member: Tensor
    grasp_type: Tensor
    log_likelihood: Tensor
    alignments: list[Alignment | None] = field(default_factory=list)

    def assign(self, k: int, p: Tensor, q: Tensor) -> Tensor:
        """Grasp types of any samples of member k, given in that object's own frame.

        Args:
            k: index into ``members``; p: (N, 3), q: (N, 4) in member k's frame.
        Returns:
            (N,) the unified model's maximum-a-posteriori component of each sample.
        """
        a = self.alignments[k]
        if a is not None:
            p, q = a.apply(p.to(a.translation), q.to(a.translation))
        return self.model.log_joint(p.to(self.p), q.to(self.q)).argmax(-1)


def unified_category_model(
    models: list[nn.Module],
    p_list: list[Tensor],
    q_list: list[Tensor],
    members,
    zeta: float = ZETA_UNIFIED,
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
    others = [m for m in members if m != ref]
    found = None
    if others:  # every member against the first in one batched search
        p_pad, q_pad, mask = pad_samples([p_list[m] for m in others], [q_list[m] for m in others])
        found = align_to_mixture(models[ref], p_pad, q_pad, mask=mask, target_centroid=c1.expand(len(others), 3),
                                 aligner=aligner)
    ps, qs, Ls, found_all = [], [], [], []
    for m in members:  # the mapped samples of each member (ragged: one list entry each)
        if m == ref:
            ps.append(p_list[m])
            qs.append(q_list[m])
            Ls.append(models[ref].pose_log_prob(p_list[m], q_list[m]).mean())
            found_all.append(None)
            continue
        k = others.index(m)
        a = Alignment(*(v[k] for v in found.__dict__.values()))
        y, qy = a.apply(p_list[m], q_list[m])
        ps.append(y)
        qs.append(qy)
        Ls.append(a.log_likelihood)
        found_all.append(a)
    p, q = torch.cat(ps), torch.cat(qs)
    member = torch.cat([torch.full((len(x),), k, dtype=torch.long) for k, x in enumerate(ps)])
    # The seed's 2:1:1 split: half for EM, the rest as validation for ICL.
    perm = torch.randperm(len(p), generator=generator)
    train, val = perm[: len(p) // 2], perm[len(p) // 2 :]
    fit = fit_pose_mixture(p[train], q[train], p[val], q[val], zeta=zeta, generator=generator, **fit_options)
    grasp_type = fit.model.log_joint(p, q).argmax(-1)
    return UnifiedCategoryModel(fit.model, p, q, member, grasp_type, torch.stack(Ls), found_all)


def unified_category_models(
    models: list[nn.Module],
    p_list: list[Tensor],
    q_list: list[Tensor],
    labels,
    zeta: float = ZETA_UNIFIED,
    aligner: ObjectAligner | None = None,
    generator: torch.Generator | None = None,
    **fit_options,
) -> list[UnifiedCategoryModel]:
    """``unified_category_model`` for every found category, in the order of the labels 0, 1, ...

    Args:
        models, p_list, q_list: per object, as for ``unified_category_model``.
        labels: (n,) category index of each object (``modified_hcs(...).labels``).
        zeta, aligner, generator, **fit_options: as for ``unified_category_model``;
            one generator runs through all categories.
    Returns:
        one UnifiedCategoryModel per category; its ``member`` indexes the category's objects
        in increasing object order.
    """
    labels = torch.as_tensor(labels)
    if labels.shape != (len(models),):
        raise ValueError(f"labels: expected shape ({len(models)},), got {tuple(labels.shape)}")
    out = []
    for c in range(int(labels.max()) + 1):  # one EM fit per category: each its own sample count
        members = torch.nonzero(labels == c).flatten().tolist()
        out.append(unified_category_model(models, p_list, q_list, members, zeta=zeta, aligner=aligner,
                                          generator=generator, **fit_options))
    return out


def grasp_type_agreement(grasp_type: Tensor, labels_true) -> float:
    """Adjusted Rand index of the assigned grasp types against true labels (M,)."""
    return adjusted_rand_index(labels_true, grasp_type)
