"""Model selection by the Integrated Completed Likelihood (seed §5.1, Table 6.1).

With ẑᵢ the hard (MAP) component of sample i under a candidate mixture,

    ICL_ζ = −2 Σᵢ log(π_ẑᵢ f_ẑᵢ(xᵢ)) + ζ ν log N,

lower is better; ν counts the free parameters of the active components
(``PoseMixture.num_parameters``). The seed gives ζ = 5 for single objects and
ζ = 13 for unified category models but not the exact penalty form, so N is a
parameter: the validation count (default; the sum runs over the validation
samples) or the training count. ζ = 1 with the validation count is BIC's
penalty on the completed likelihood.

Defaults: ζ = 1 for single objects and ζ = 2.6 (the seed's ratio 13/5) for
unified models. In this form the seed's ζ = 5 merges distinct grasp types:
``experiments/zeta_sweep.py`` measured the share of objects whose selected
count equals their number of grasp types as 0.92 (synthetic default) and 0.96
(randomly planted mixtures of another shape) at ζ = 1, against 0.20 and 0.20
at ζ = 5; both sets stay on their plateau for ζ <= 1.5 (docs/mixtures.md).

EM runs on the training half of an object's samples, ICL on the validation
quarter picks the restart and the number of components, and the last quarter
gives a held-out log-likelihood (the 2:1:1 split of §6.2, ``split_samples``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from .em import _log_joint, initial_mixtures, pose_features, run_em
from .mixture import PoseMixture

__all__ = ["icl_score", "split_samples", "PoseMixtureFit", "fit_pose_mixture", "ZETA_SINGLE", "ZETA_UNIFIED"]

ZETA_SINGLE = 1.0
ZETA_UNIFIED = 2.6


def icl_score(complete_log_lik: Tensor, num_parameters: Tensor, n: int | float, zeta: float = ZETA_SINGLE) -> Tensor:
    """``ICL_ζ = −2 · complete_log_lik + ζ ν log n``.

    Args:
        complete_log_lik: (...) Σᵢ max_k log(π_k f_k(xᵢ)).
        num_parameters: (...) ν.
        n: the N of the penalty (validation or training count).
        zeta: punishment factor ζ (defaults: 1 single objects, 2.6 unified models).
    Returns:
        (...) ICL values, lower is better.
    """
    if n < 1:
        raise ValueError(f"n: expected >= 1, got {n}")
    return -2.0 * complete_log_lik + zeta * num_parameters * math.log(n)


def split_samples(n: int, generator: torch.Generator | None = None, device=None) -> tuple[Tensor, Tensor, Tensor]:
    """Random 2:1:1 split of ``n`` sample indices into train, validation, test (§6.2).

    Returns:
        three (n_i,) index tensors; the training part has ``n // 2`` entries,
        validation ``(n − n // 2) // 2``, test the rest.
    """
    perm = torch.randperm(n, generator=generator, device=device)
    a = n // 2
    b = a + (n - a) // 2
    return perm[:a], perm[a:b], perm[b:]


@dataclass
class PoseMixtureFit:
    """Result of ``fit_pose_mixture``.

    Attributes:
        model: the selected PoseMixture (batch shape (), active components only).
        icl: (max_components,) best ICL per candidate count over the restarts.
        n_components: selected number of active components.
        train_log_likelihood, val_log_likelihood, test_log_likelihood: sums of
            log densities [log m⁻³] (test is None without test data).
        candidates: PoseMixture with batch shape (restarts, max_components).
        val_complete_log_lik: (restarts, max_components) Σ max_k log π_k f_k on
            the validation set, cached so that ``reselect`` is arithmetic only.
        num_parameters: (restarts, max_components) ν of each candidate.
        n_train, n_val: sample counts.
        history: (steps + 1, restarts, max_components) training log-likelihoods.
    """

    model: PoseMixture
    icl: Tensor
    n_components: int
    train_log_likelihood: float
    val_log_likelihood: float
    test_log_likelihood: float | None
    candidates: PoseMixture
    val_complete_log_lik: Tensor
    num_parameters: Tensor
    n_train: int
    n_val: int
    history: Tensor

    def icl_table(self, zeta: float = ZETA_SINGLE, penalty_n: str | int = "validation") -> Tensor:
        """(restarts, max_components) ICL of every candidate for another ζ or N."""
        n = {"validation": self.n_val, "train": self.n_train}.get(penalty_n, penalty_n)
        if isinstance(n, str):
            raise ValueError(f"penalty_n: expected 'validation', 'train' or a count, got {penalty_n!r}")
        return icl_score(self.val_complete_log_lik, self.num_parameters, n, zeta)

    def reselect(self, zeta: float = ZETA_SINGLE, penalty_n: str | int = "validation") -> tuple[PoseMixture, int]:
        """Selected model and its component count for another ζ (cheap: no EM, no E-step)."""
        table = self.icl_table(zeta, penalty_n)
        flat = int(table.reshape(-1).argmin())
        r, b = divmod(flat, table.shape[1])
        model = self.candidates.select((r, b)).compact()
        return model, int(model.active().sum())


def _check_fit_inputs(p_train: Tensor, q_train: Tensor, p_val: Tensor, q_val: Tensor) -> None:
    """Raise ValueError unless p (N, 3), q (N, 4) of both sets agree, are non-empty and finite."""
    for name, x, d in (("p_train", p_train, 3), ("q_train", q_train, 4), ("p_val", p_val, 3), ("q_val", q_val, 4)):
        if x.dim() != 2 or x.shape[1] != d:
            raise ValueError(f"{name}: expected shape (N, {d}), got {tuple(x.shape)}")
    if p_train.shape[0] != q_train.shape[0] or p_val.shape[0] != q_val.shape[0]:
        raise ValueError("p and q: sample counts differ")
    if p_train.shape[0] < 1 or p_val.shape[0] < 1:
        n_tr, n_va = p_train.shape[0], p_val.shape[0]
        raise ValueError(f"need at least one training and one validation sample, got {n_tr}, {n_va}")
    for name, x in (("p_train", p_train), ("q_train", q_train), ("p_val", p_val), ("q_val", q_val)):
        if not bool(torch.isfinite(x).all()):
            raise ValueError(f"{name}: contains non-finite values")


def _complete_log_likelihood(candidates: PoseMixture, shift: Tensor, p: Tensor, q: Tensor) -> Tensor:
    """(...) ``Σᵢ max_k log(π_k f_k(xᵢ))`` of every candidate (batch (...)) on the samples p (M, 3), q (M, 4).

    Evaluated as EM does: features in float64, positions centred on ``shift`` (3,), the training mean;
    returned in float64.
    """
    features = pose_features(p.double() - shift, q.double())
    joint = _log_joint(_centred(candidates.cast(torch.float64), shift), features)  # (K, S, M)
    return joint.amax(0).sum(-1).reshape(candidates.batch_shape)


def _held_out_log_likelihoods(fit: PoseMixtureFit, p_train: Tensor, q_train: Tensor, p_val: Tensor, q_val: Tensor,
                              p_test: Tensor | None, q_test: Tensor | None) -> None:  # fmt: skip
    """Fill in the selected model's summed log densities on the training, validation and (if given) test sets."""
    fit.train_log_likelihood = float(fit.model.pose_log_prob(p_train, q_train).sum())
    fit.val_log_likelihood = float(fit.model.pose_log_prob(p_val, q_val).sum())
    if p_test is not None and q_test is not None:
        fit.test_log_likelihood = float(fit.model.pose_log_prob(p_test, q_test).sum())


def fit_pose_mixture(
    p_train: Tensor,
    q_train: Tensor,
    p_val: Tensor,
    q_val: Tensor,
    max_components: int = 10,
    restarts: int = 40,
    steps: int = 20,
    zeta: float = ZETA_SINGLE,
    generator: torch.Generator | None = None,
    *,
    p_test: Tensor | None = None,
    q_test: Tensor | None = None,
    penalty_n: str | int = "validation",
    orientation: bool = True,
    offsets: bool = True,
    seeded_fraction: float = 0.5,
    **m_step_options,
) -> PoseMixtureFit:
    """Fit the grasp affordance model of one object: batched EM x restarts x sizes, ICL selection.

    Steps: ``_check_fit_inputs``; ``initial_mixtures`` and ``run_em`` on the training set;
    ``_complete_log_likelihood`` of every candidate on the validation set; ICL selection
    (``PoseMixtureFit.reselect``); ``_held_out_log_likelihoods`` of the selected model.

    Args:
        p_train: (N, 3) wrist positions [m]; q_train: (N, 4) unit quaternions.
        p_val: (M, 3), q_val: (M, 4) validation samples (ICL is computed on them).
        max_components: B, candidates 1..B components (Table 6.1: 10).
        restarts: EM attempts per candidate (40); steps: EM steps (20).
        zeta: ICL punishment factor ζ; penalty_n: "validation", "train" or a count.
        generator: torch.Generator; the same seed gives the same fit.
        p_test, q_test: optional held-out samples for ``test_log_likelihood``.
        orientation, offsets: model the orientation / the grasp-centre offset.
        **m_step_options: passed to ``m_step`` (covariance_floor, offset_prior_scale, ...).
    Returns:
        PoseMixtureFit.
    """
    _check_fit_inputs(p_train, q_train, p_val, q_val)
    init = initial_mixtures(p_train, q_train, restarts, max_components, generator, seeded_fraction=seeded_fraction,
                            orientation=orientation, offsets=offsets, **m_step_options)  # fmt: skip
    model, history = run_em(p_train, q_train, init, steps, **m_step_options)
    complete = _complete_log_likelihood(model, p_train.double().mean(0), p_val, q_val).to(p_train.dtype)
    nu = model.num_parameters()
    fit = PoseMixtureFit(
        model=model, icl=torch.empty(0), n_components=0, train_log_likelihood=0.0, val_log_likelihood=0.0,
        test_log_likelihood=None, candidates=model, val_complete_log_lik=complete, num_parameters=nu,
        n_train=p_train.shape[0], n_val=p_val.shape[0], history=history,
    )  # fmt: skip
    fit.icl = fit.icl_table(zeta, penalty_n).amin(0)
    fit.model, fit.n_components = fit.reselect(zeta, penalty_n)
    _held_out_log_likelihoods(fit, p_train, q_train, p_val, q_val, p_test, q_test)
    return fit


def _centred(m: PoseMixture, shift: Tensor) -> PoseMixture:
    return PoseMixture._unchecked(m.log_weights, m.component_means - shift, m.scale_tril, m.offset, m.girdle, m.axes,
                                  m.kappa, orientation=m.orientation, offsets=m.offsets)  # fmt: skip
