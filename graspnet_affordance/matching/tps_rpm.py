"""TPS-RPM (Chui and Rangarajan, 2003; seed §2.4.2, Eq. 2.1), all problems annealed together.

A model point set V (B, K, 2) is matched to a scene S (B, N, 2) by alternating

1. the soft-assign ``m_ai ∝ (1/Γ) exp(-(|s_i - f(v_a)|^2 + orientation + strength) / (2Γ))``
   (Eq. 2.1), with an outlier row and column of constant entries, normalised
   by Sinkhorn so that model rows and scene columns sum to one;
2. a TPS fit of V onto ``u_a = sum_i m_ai s_i / sum_i m_ai`` with
   ``lambda1 = lambda1_rel K Γ`` and ``lambda2 = lambda2_rel K Γ``,

while the temperature Γ decays geometrically (deterministic annealing).

Scale: temperatures are given relative to ``r0^2``, the mean squared radius of
the model once placed in the scene, so one configuration serves edgels in
pixels and points in unit boxes alike. The defaults are Chui's demo settings
(T 0.5 -> 0.001 in ``exp(-d^2 / T)``, rate 0.93, lambda1 = K T,
lambda2 = 0.01 K T) translated to Γ = T / 2 on his fish (``r0^2 = 0.055``),
with 3 instead of 5 iterations per temperature and 2 warm-started Sinkhorn
sweeps (Chui: up to 10 from scratch), which cost nothing in accuracy on his
synthetic tests and save 40% of the time, and with half his warp
regularisation (``lambda1 = 1``, i.e. K T / 2): of 0.5, 1, 2 and 4, the value 1
gave the lower 100-trial mean error on 31 of the 32 levels of his fish and
Chinese-character tests against 2 (BENCHMARKS.md), 0.5 gains further on
deformation and outliers but loses on noise.

Sinkhorn runs on log-domain potentials (f, g) that are carried from one
iteration to the next: each iteration forms the kernel ``exp(log k + f + g)``
once, which is then close to balanced, and a few multiplicative sweeps on it
are absorbed back into (f, g). That keeps the numerics of log-space Sinkhorn
(no under- or overflow at small Γ) at the price of one ``exp`` per iteration
instead of one per sweep. The log kernel itself is a single batched product of
per-point features, because ``|s - v|^2``, the orientation term
``sin^2(θ_a - θ_i) = 1 - (n_a . n_i)^2`` and the strength term are all
bilinear in them.

The annealing (:func:`anneal_problem`) is a short sequence of named steps on a
:class:`MatchProblem` (:func:`match_problem`: checked, model placed):
:func:`centre_problem` (the fixed terms, in the frame centred on the placed
model), per temperature :func:`temperature`, per iteration :func:`soft_assign`
(log kernel, warm-started Sinkhorn with the outlier row and column, weighted
means), :func:`tps_update` (the regularised fit, the deformation model, the
anisotropy limit) and, for stereo pairs, :func:`couple_views`; finally
:func:`match_result` (the match in the scene's frame and its score).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import NamedTuple

import torch
from torch import Tensor, nn

from .score import ScoreWeights, matching_score
from .tps import ThinPlateSystem, thin_matmul, tps_solve, tps_system

__all__ = ["TPSRPMConfig", "SEEDED", "BACK_MATCH", "TPSRPMResult", "AnnealState", "TPSRPM", "tps_rpm", "anneal",
           "MatchProblem", "match_problem", "CentredProblem", "centre_problem", "Temperature", "temperature",
           "SoftAssign", "soft_assign", "tps_update", "coupling_strength", "couple_views", "match_result",
           "anneal_problem"]


@dataclass(frozen=True)
class TPSRPMConfig:
    """Plain-number settings of TPS-RPM (temperatures relative to the model's ``r0^2``)."""

    t_init: float = 4.5
    t_final: float = 0.009
    anneal_rate: float = 0.93
    iters_per_temperature: int = 3
    sinkhorn_iters: int = 2
    lambda1: float = 1.0
    lambda2: float = 0.02
    outlier_temperature: float = 4.5
    orientation_weight: float = 0.0
    strength_weight: float = 0.0
    deformation_strength: float = 1.0
    stereo_coupling: float = 0.5
    max_anisotropy: float = 0.0
    w_matched: float = 1.0
    w_distance: float = 1.0
    w_affine: float = 1.0
    w_bending: float = 1.0

    def __post_init__(self) -> None:
        if not (self.t_init > self.t_final > 0):
            raise ValueError(f"need t_init > t_final > 0, got {self.t_init}, {self.t_final}")
        if not 0 < self.anneal_rate < 1:
            raise ValueError(f"anneal_rate must be in (0, 1), got {self.anneal_rate}")
        if self.iters_per_temperature < 1 or self.sinkhorn_iters < 1:
            raise ValueError("iters_per_temperature and sinkhorn_iters must be >= 1")
        if self.lambda1 <= 0 or self.lambda2 < 0 or self.outlier_temperature <= 0:
            raise ValueError("need lambda1 > 0 (duplicate points break the fit otherwise), lambda2 >= 0, "
                             "outlier_temperature > 0")
        if self.max_anisotropy != 0 and self.max_anisotropy < 1:
            raise ValueError(f"max_anisotropy must be 0 (off) or >= 1, got {self.max_anisotropy}")
        if not 0 <= self.deformation_strength <= 1 or not 0 <= self.stereo_coupling <= 0.5:
            raise ValueError("deformation_strength must be in [0, 1] and stereo_coupling in [0, 0.5]")

    @property
    def temperatures(self) -> list[float]:
        n = math.ceil(math.log(self.t_final / self.t_init) / math.log(self.anneal_rate))
        return [self.t_init * self.anneal_rate**k for k in range(max(n, 1))]

    @property
    def score_weights(self) -> ScoreWeights:
        return ScoreWeights(self.w_matched, self.w_distance, self.w_affine, self.w_bending)


# Named schedules, one per use; ``dataclasses.replace(SEEDED, ...)`` changes single fields. The class's own
# defaults are Chui's generic schedule for an unplaced model: it may lie anywhere in the scene, so the
# annealing starts hot (at t_init = 4.5 the kernel's width sqrt(Γ) is twice the model's radius: every model
# point sees the whole scene). Where something has already placed the model, starting that hot would only
# let it slide off onto clutter; these start cold.

#: Seeded matching in images (detection): a Hough vote or a sliding window places the model at its centre
#: and scale, so the annealing starts cold (sqrt(Γ) about a fifth of the model's radius at t_init = 0.05)
#: and runs the shorter range at a faster rate; image edgels have orientations, so their term is on.
SEEDED = TPSRPMConfig(t_init=0.05, t_final=0.002, anneal_rate=0.85, orientation_weight=1.0)

#: Matching a shape model back onto its own training fragments (learning): the fragment's box places the
#: model, in the box frame, closer than a seed does, so the annealing starts colder still and ends finer.
BACK_MATCH = TPSRPMConfig(t_init=0.02, t_final=0.001, anneal_rate=0.85, orientation_weight=1.0)


class AnnealState(NamedTuple):
    """Where the annealing of B problems stands, to continue it (``tps_rpm(..., steps=slice(k, None),
    state=res.state)``), e.g. on a subset of the problems (:meth:`select`).

    f: (B, K), g: (B, N) the Sinkhorn log-potentials; warped: (B, K, 2) the model points under the
    current TPS; affine: (B, 3, 2), warp: (B, K, 2) that TPS. All in the frame centred on the placed
    model's centroid (the one :attr:`TPSRPMResult.parameters` lives in).
    """

    f: Tensor
    g: Tensor
    warped: Tensor
    affine: Tensor
    warp: Tensor

    def select(self, index: Tensor) -> AnnealState:
        """The state of problems ``index`` (a (B',) long tensor or a (B,) bool mask)."""
        return AnnealState(*(x[index] for x in self))


class TPSRPMResult(NamedTuple):
    """Output of TPS-RPM for B problems (K model points, N scene points).

    warped: (B, K, 2) model points mapped by the final TPS.
    assignment: (B, K, N) soft-assign ``m_ai`` (outlier row/column dropped).
    outlier: (B, K) mass of each model point in the outlier column.
    target: (B, K, 2) ``u_a``, the assignment-weighted scene points.
    control: (B, K, 2) the model placed by the initial similarity (TPS control points).
    affine: (B, 3, 2), warp: (B, K, 2): the TPS, ``tps_warp(x, control, affine, warp)``.
    parameters: (B, 6 + 2K) ``[affine, warp]`` in the frame centred on the placed
        model's centroid (translation-free; what a deformation model is learned on).
    score: (B,) matching score; terms: its terms, each (B,).
    state: :class:`AnnealState` after the last temperature (to continue the annealing).
    """

    warped: Tensor
    assignment: Tensor
    outlier: Tensor
    target: Tensor
    control: Tensor
    affine: Tensor
    warp: Tensor
    parameters: Tensor
    score: Tensor
    terms: dict[str, Tensor]
    state: AnnealState


def _check(x: Tensor | None, shape: tuple[int, ...], name: str) -> None:
    if x is not None and tuple(x.shape) != shape:
        raise ValueError(f"{name}: expected {shape}, got {tuple(x.shape)}")


def _place(model: Tensor, mask: Tensor, init: tuple[Tensor, Tensor] | None) -> Tensor:
    """Superimpose the model on the scene: ``l + s (v - centroid)`` (seed §2.4.2)."""
    if init is None:
        return model
    centre, scale = init
    B = model.shape[0]
    _check(centre, (B, 2), "init centre")
    scale = scale.reshape(-1)
    _check(scale, (B,), "init scale")
    m = mask.unsqueeze(-1).to(model.dtype)
    centroid = (model * m).sum(1, keepdim=True) / m.sum(1, keepdim=True)
    return centre.unsqueeze(1) + scale[:, None, None] * (model - centroid)


def _unit_pairs(theta: Tensor) -> Tensor:
    """(..., P) angles -> (..., P, 3) ``(c^2, sqrt(2) cs, s^2)``: ``(n_a . n_i)^2`` is their dot product.

    ``(c_a c_i + s_a s_i)^2 = c_a^2 c_i^2 + 2 c_a s_a c_i s_i + s_a^2 s_i^2``, so the cross term carries
    ``sqrt(2)`` on each side.
    """
    return _direction_pairs(torch.cos(theta), torch.sin(theta))


def _direction_pairs(c: Tensor, s: Tensor) -> Tensor:
    """:func:`_unit_pairs` from the components ``(c, s)`` of unit directions, each (..., P)."""
    return torch.stack([c * c, math.sqrt(2.0) * c * s, s * s], dim=-1)


def _project(
    theta: Tensor, kernel_warp: Tensor, deform: tuple[Tensor, ...], strength: float
) -> tuple[Tensor, Tensor]:
    """Move (B, P) TPS parameters ``strength`` of the way onto the affine subspace ``mean + span(basis)``.

    ``deform = (mean (B, P), basis (B, P, q), pinv (B, q, P), kernel_mean (B, K, 2), kernel_basis
    (B, 2K, q))``, the last two the displacements ``Phi w`` of the mean's and the basis vectors' warps.
    The projection is two thin products (forming the (B, P, P) projector instead reads P/q times more
    memory per iteration), and ``Phi w`` (B, K, 2) of the result follows from ``kernel_warp`` = ``Phi w``
    of ``theta`` without a (K x K) product. Returns the projected parameters and their ``Phi w``.
    """
    mean, basis, pinv, kernel_mean, kernel_basis = deform
    coords = thin_matmul(pinv, (theta - mean).unsqueeze(-1))  # (B, q, 1)
    proj = mean + thin_matmul(basis, coords).squeeze(-1)
    kernel_proj = kernel_mean + thin_matmul(kernel_basis, coords).reshape(kernel_warp.shape)
    return theta + strength * (proj - theta), kernel_warp + strength * (kernel_proj - kernel_warp)


class MatchProblem(NamedTuple):
    """B TPS-RPM problems as the annealing takes them (:func:`match_problem` checks and places them).

    control: (B, K, 2) the model placed in the scene (the TPS control points); scene: (B, N, 2);
    model_mask: (B, K) bool; scene_mask: (B, N) bool; model_orientation: (B, K) and scene_orientation:
    (B, N) edgel orientations in radians (mod pi) or None; scene_strength: (B, N) edgel strengths or None;
    deformation: ``(mean (P,) or (B, P), basis (P, q) or (B, P, q))``, P = 6 + 2K, or None.
    """

    control: Tensor
    scene: Tensor
    model_mask: Tensor
    scene_mask: Tensor
    model_orientation: Tensor | None = None
    scene_orientation: Tensor | None = None
    scene_strength: Tensor | None = None
    deformation: tuple[Tensor, Tensor] | None = None

    @property
    def needs_grad(self) -> bool:
        """Whether autograd must see the annealing (then the kernel is not formed in place)."""
        inputs = (self.control, self.scene, self.model_orientation, self.scene_orientation, self.scene_strength,
                  *(self.deformation or ()))
        return torch.is_grad_enabled() and any(x is not None and x.requires_grad for x in inputs)


def match_problem(
    model: Tensor,
    scene: Tensor,
    model_mask: Tensor | None = None,
    scene_mask: Tensor | None = None,
    init: tuple[Tensor, Tensor] | None = None,
    *,
    model_orientation: Tensor | None = None,
    scene_orientation: Tensor | None = None,
    scene_strength: Tensor | None = None,
    deformation: tuple[Tensor, Tensor] | None = None,
) -> MatchProblem:
    """Check B problems' shapes and place each model by its initial similarity.

    Args:
        as :func:`tps_rpm` (model (B, K, 2), scene (B, N, 2), masks (B, K) and (B, N), init
        ``(centre (B, 2), scale (B,))``, orientations (B, K) and (B, N), strength (B, N)).
    Returns:
        :class:`MatchProblem` with boolean masks (all True where none was given).
    Raises:
        ValueError: naming the first argument of a wrong shape or dtype.
    """
    mm, sm = _prepare(model, scene, model_mask, scene_mask, model_orientation, scene_orientation, scene_strength)
    return MatchProblem(_place(model, mm, init), scene, mm, sm, model_orientation, scene_orientation, scene_strength,
                        deformation)


class CentredProblem(NamedTuple):
    """What the annealing of B problems reads at every iteration and that no iteration changes.

    All in the frame centred on each placed model's centroid: TPS is translation-covariant, and the expanded
    ``|v|^2 + |s|^2 - 2 v.s`` of the kernel then loses no precision to the origin.

    centre: (B, 1, 2) the placed model's centroid; model: (B, K, 2) and scene: (B, N, 2) about it, 0 on
    padding; model_mask: (B, K), scene_mask: (B, N) bool, and model_weight, scene_weight the same in the
    points' dtype; n_model: (B,) real model points; r0_sq: (B,) the placed model's mean squared radius (the
    unit of the temperatures); system: the model's :class:`ThinPlateSystem`; log_outlier: (B,) log of the
    outlier row's and column's entries; neg_col: (B, N) ``-(|s_i|^2 + strength cost_i)``, the scene's part of
    the log kernel before the ``1 / 2Γ``; model_dir: (B, K, 2) unit model edgel directions and scene_pairs:
    (B, N, 3) :func:`_unit_pairs` of the scene's (both None without the orientation term); deform: the
    subspace terms of :func:`_project` and normal_lu: the LU factors of ``X^T X`` (both None without a
    deformation model); ones_model: (B, K, 1) and ones_scene: (B, N, 1), the log kernel's constant features
    (formed once: small allocations per iteration add up on small batches).
    """

    centre: Tensor
    model: Tensor
    scene: Tensor
    model_mask: Tensor
    scene_mask: Tensor
    model_weight: Tensor
    scene_weight: Tensor
    n_model: Tensor
    r0_sq: Tensor
    system: ThinPlateSystem
    log_outlier: Tensor
    neg_col: Tensor
    model_dir: Tensor | None
    scene_pairs: Tensor | None
    deform: tuple[Tensor, ...] | None
    normal_lu: tuple[Tensor, Tensor] | None
    ones_model: Tensor
    ones_scene: Tensor

    def warp_model(self, affine: Tensor, kernel_warp: Tensor) -> Tensor:
        """(B, K, 2) the model points under the TPS ``(affine (B, 3, 2), Phi w = kernel_warp (B, K, 2))``."""
        return (affine[:, :1] + self.model @ affine[:, 1:] + kernel_warp) * self.model_weight.unsqueeze(-1)

    def initial_state(self) -> AnnealState:
        """The state before the first temperature: zero potentials, the identity TPS."""
        B = self.model.shape[0]
        affine = torch.eye(3, dtype=self.model.dtype, device=self.model.device)[:, 1:].expand(B, 3, 2)
        return AnnealState(torch.zeros_like(self.model_weight), torch.zeros_like(self.scene_weight), self.model,
                           affine, torch.zeros_like(self.model))


def centre_problem(problem: MatchProblem, cfg: TPSRPMConfig, system: ThinPlateSystem | None = None
                   ) -> CentredProblem:
    """The fixed terms of the annealing (:class:`CentredProblem`) of B problems.

    Args:
        problem: :class:`MatchProblem`; cfg: its settings (outlier temperature, strength and orientation
            weights are read).
        system: the :class:`ThinPlateSystem` of the placed model about its centroid, if the caller has it.
    Raises:
        ValueError: a ``system`` of other points, or a deformation model of the wrong shape.
    """
    control, scene, model_mask, scene_mask = problem[:4]
    B, K, _ = control.shape
    dtype = control.dtype
    rm = model_mask.to(dtype)  # (B, K)
    cm = scene_mask.to(dtype)  # (B, N)
    n_model = rm.sum(-1)
    centre = ((control * rm.unsqueeze(-1)).sum(1) / n_model.unsqueeze(-1)).unsqueeze(1)  # (B, 1, 2)
    v0 = (control - centre) * rm.unsqueeze(-1)
    s = (scene - centre) * cm.unsqueeze(-1)
    r0_sq = v0.square().sum((-2, -1)) / n_model  # (B,)
    if system is None:
        system = tps_system(v0, model_mask)
    elif tuple(system.control.shape) != (B, K, 2) or not torch.allclose(
            system.control * rm.unsqueeze(-1), v0, rtol=1e-4, atol=1e-4 * float(v0.abs().max())):
        raise ValueError("system: not the TPS system of the placed model points about their centroid")
    log_out = -torch.log(cfg.outlier_temperature * r0_sq) - 1.0  # (B,) outlier entries, kept fixed

    s_sq = s.square().sum(-1)  # (B, N)
    col_static = torch.zeros_like(s_sq)
    if problem.scene_strength is not None:
        # A cost inversely proportional to edgel strength (seed §2.4.2, term 4).
        col_static = cfg.strength_weight * r0_sq[:, None] / problem.scene_strength.clamp_min(torch.finfo(dtype).eps)
    model_dir = scene_pairs = None
    if problem.model_orientation is not None and problem.scene_orientation is not None and cfg.orientation_weight > 0:
        model_dir = torch.stack([torch.cos(problem.model_orientation), torch.sin(problem.model_orientation)], -1)
        scene_pairs = _unit_pairs(problem.scene_orientation)  # (B, N, 3)
    deform = normal_lu = None
    if problem.deformation is not None:
        deform, normal_lu = _deformation_terms(problem.deformation, system, dtype)
    return CentredProblem(centre, v0, s, model_mask, scene_mask, rm, cm, n_model, r0_sq, system, log_out,
                          -(s_sq + col_static), model_dir, scene_pairs, deform, normal_lu,
                          torch.ones_like(rm).unsqueeze(-1), torch.ones_like(cm).unsqueeze(-1))


def _deformation_terms(deformation: tuple[Tensor, Tensor], system: ThinPlateSystem, dtype: torch.dtype
                       ) -> tuple[tuple[Tensor, ...], tuple[Tensor, Tensor]]:
    """The subspace terms :func:`_project` reads, and the LU factors of the affine refit's normal matrix."""
    B, K, _ = system.control.shape
    mean, basis = deformation
    P = 6 + 2 * K
    mean = mean.expand(B, P) if mean.dim() == 1 else mean
    basis = basis.expand(B, *basis.shape[-2:]) if basis.dim() == 2 else basis
    _check(mean, (B, P), "deformation mean")
    if basis.shape[:2] != (B, P):
        raise ValueError(f"deformation basis: expected (P={P}, q) or (B, P, q), got {tuple(basis.shape)}")
    q = basis.shape[-1]
    # Only the span matters: unit columns, so that pinv's cut-off (relative to the largest singular
    # value, times max(P, q)) does not drop small-magnitude directions (warp coefficients in pixels
    # are ~1e-5 of the affine ones), nor does it depend on how far the batch pads K.
    basis = basis / basis.norm(dim=-2, keepdim=True).clamp_min(torch.finfo(dtype).tiny)
    deform = (mean, basis, torch.linalg.pinv(basis), system.kernel @ mean[:, 6:].reshape(B, K, 2),
              (system.kernel @ basis[:, 6:].reshape(B, K, 2 * q)).reshape(B, 2 * K, q))
    # The normal matrix of the affine refit in :func:`_constrain`, factorised once.
    normal_lu = torch.linalg.lu_factor(system.hom.transpose(1, 2) @ system.hom
                                       + 1e-9 * torch.eye(3, dtype=dtype, device=system.hom.device))
    return deform, normal_lu


class Temperature(NamedTuple):
    """The terms of one temperature of B problems.

    t: the temperature relative to ``r0^2``; gamma: (B,) Γ = t r0²; inv2g: (B,) ``1 / 2Γ``; lambda1,
    lambda2: (B,) the TPS weights ``lambda_rel K Γ``; row_offset: (B, 1) the model rows' constant of the log
    kernel (``-log Γ``, less the orientation weight); orient: (B, 1, 1) the orientation cost's weight
    ``c_o = w_o r0² / 2Γ`` on ``sin^2`` (None without the orientation term).
    """

    t: float
    gamma: Tensor
    inv2g: Tensor
    lambda1: Tensor
    lambda2: Tensor
    row_offset: Tensor
    orient: Tensor | None


def temperature(frame: CentredProblem, cfg: TPSRPMConfig, t: float) -> Temperature:
    """The :class:`Temperature` terms at relative temperature ``t`` (Chui: ``lambda ∝ K Γ``)."""
    gamma = t * frame.r0_sq  # (B,)
    inv2g = 0.5 / gamma
    lam1 = cfg.lambda1 * frame.n_model * gamma
    lam2 = cfg.lambda2 * frame.n_model * gamma
    row_offset = (-torch.log(gamma))[:, None]  # (B, 1)
    c_o = None
    if frame.model_dir is not None:
        c_o = (cfg.orientation_weight * frame.r0_sq * inv2g)[:, None, None]  # sin^2 = 1 - (n_a . n_i)^2
        row_offset = row_offset - c_o[:, :, 0]
    return Temperature(t, gamma, inv2g, lam1, lam2, row_offset, c_o)


class SoftAssign(NamedTuple):
    """One soft-assign of B problems (K model rows, N scene columns, plus the outlier row and column).

    kernel: (B, K, N) ``exp(log k + f + g)`` with the potentials the sweeps started from; row_scale: (B, K) u
    and col_scale: (B, N) v, the sweeps' scalings, so that ``m_ai = u_a kernel_ai v_i``; outlier: (B, K) each
    model row's outlier-column entry before its scaling ``u_a`` (the outlier row's entries of the columns are
    ``exp(log_outlier + g_i)`` likewise); target: (B, K, 2) ``u_a``, the assignment-weighted means of the
    scene points; f: (B, K), g: (B, N) the potentials with the sweeps absorbed (``log u``, ``log v`` added).
    """

    kernel: Tensor
    row_scale: Tensor
    col_scale: Tensor
    outlier: Tensor
    target: Tensor
    f: Tensor
    g: Tensor

    @property
    def assignment(self) -> Tensor:
        """(B, K, N) ``m_ai`` without the outlier row and column."""
        return self.row_scale.unsqueeze(-1) * self.kernel * self.col_scale.unsqueeze(1)


def _log_kernel_factors(frame: CentredProblem, temp: Temperature, state: AnnealState) -> tuple[Tensor, Tensor]:
    """(B, K, D) rows and (B, D, N) columns whose product is ``log k_ai + f_a + g_i`` (Eq. 2.1 expanded).

    ``-|s_i - f(v_a)|^2 / 2Γ`` is bilinear in ``[f(v_a), |f(v_a)|^2, 1]`` and ``[s_i, 1, |s_i|^2]``, and the
    orientation cost ``c_o sin^2 = c_o (1 - (n_a . n_i)^2)`` in the features of :func:`_direction_pairs`.
    """
    inv2g = temp.inv2g
    warped = state.warped
    row_const = -warped.square().sum(-1) * inv2g[:, None] + temp.row_offset + state.f
    row = [2 * inv2g[:, None, None] * warped, row_const.unsqueeze(-1), frame.ones_model]
    col = [frame.scene, frame.ones_scene, (frame.neg_col * inv2g[:, None] + state.g).unsqueeze(-1)]
    if temp.orient is not None:
        # Model edgel directions follow the current linear part of the TPS.
        n_a = frame.model_dir @ state.affine[:, 1:]
        n_a = n_a / n_a.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(n_a.dtype).tiny)
        row.append(temp.orient * _direction_pairs(n_a[..., 0], n_a[..., 1]))
        col.append(frame.scene_pairs)
    return torch.cat(row, -1), torch.cat(col, -1).transpose(1, 2)


def _sinkhorn(kernel: Tensor, kern_t: Tensor, out_row: Tensor, out_col: Tensor, row_mass: Tensor, col_mass: Tensor,
              iters: int) -> tuple[Tensor, Tensor]:
    """``iters`` alternate scalings of the model rows (u (B, K)) and scene columns (v (B, N)) of ``kernel``
    (B, K, N) with an outlier column ``out_row`` (B, K) and an outlier row ``out_col`` (B, N) left unscaled, so
    that rows sum to ``row_mass`` and, after the last sweep exactly, columns to ``col_mass`` (0 on padding).

    ``kern_t`` is ``kernel.transpose(1, 2)``: row sums as (1 x N) @ (N x K) on the transposed view are the
    same products as kernel @ v, about 3x faster on CPU (a row vector times a matrix streams the kernel once);
    likewise the column sums and the weighted means, which share the view.
    """
    v = col_mass
    for _ in range(iters):
        u = row_mass / (torch.bmm(v.unsqueeze(1), kern_t).squeeze(1) + out_row)
        v = col_mass / (torch.bmm(u.unsqueeze(1), kernel).squeeze(1) + out_col)
    return u, v


# The weight of a row's current position in its target (:func:`_weighted_means`): a row that sent all its
# mass to the outlier then stays where it is instead of dividing 0 by 0.
_EMPTY_ROW = 1e-6


def _weighted_means(kern_t: Tensor, u: Tensor, v: Tensor, scene: Tensor, warped: Tensor) -> Tensor:
    """(B, K, 2) ``u_a = sum_i m_ai s_i / sum_i m_ai`` for ``m_ai = u_a kernel_ai v_i`` (``kern_t`` (B, N, K)
    the kernel's transposed view); a row whose mass is (nearly) all in the outlier column keeps its current
    position ``warped``."""
    lhs = torch.cat([(v.unsqueeze(-1) * scene).transpose(1, 2), v.unsqueeze(1)], 1)  # (B, 3, N)
    sums = torch.bmm(lhs, kern_t).transpose(1, 2)  # (B, K, 3): sum_i k_ai v_i [s_i, 1]
    mass = u * sums[..., 2]
    return (u.unsqueeze(-1) * sums[..., :2] + _EMPTY_ROW * warped) / (mass + _EMPTY_ROW).unsqueeze(-1)


def soft_assign(frame: CentredProblem, temp: Temperature, state: AnnealState, sinkhorn_iters: int,
                buffer: Tensor | None = None) -> SoftAssign:
    """The soft-assign step: the kernel of Eq. 2.1 with outlier row and column, balanced by warm-started
    Sinkhorn, and the weighted means the TPS is fitted to.

    The kernel is formed once, as ``exp(log k + f + g)`` with the potentials of ``state`` (close to balanced
    after the first iterations), then ``sinkhorn_iters`` multiplicative sweeps on it are absorbed back into
    ``(f, g)``: log-space numerics (no under- or overflow at small Γ) at one ``exp`` per call.

    Args:
        frame: :func:`centre_problem`; temp: :func:`temperature`; state: potentials, warped points (B, K, 2)
            and affine part (B, 3, 2) so far; sinkhorn_iters: sweeps (>= 1).
        buffer: (B, K, N) memory the kernel is formed in, in place (no autograd); None: a new tensor.
    Returns:
        :class:`SoftAssign`.
    """
    rows, cols = _log_kernel_factors(frame, temp, state)
    # Entries below exp(floor) are clamped there: they are 1e-35 of the outlier entry or less,
    # and subnormal floats would make every product with the kernel several times slower.
    tiny = torch.finfo(rows.dtype).tiny
    floor = 0.9 * math.log(tiny)
    if buffer is None:
        kern = torch.exp((rows @ cols).clamp_min(floor))  # (B, K, N)
    else:  # in place into one buffer: a fresh (B, K, N) array per iteration costs more than the product
        kern = torch.bmm(rows, cols, out=buffer).clamp_min_(floor).exp_()
    out_row = torch.exp(frame.log_outlier[:, None] + state.f)  # outlier-column entry of each model row
    out_col = torch.exp(frame.log_outlier[:, None] + state.g)  # outlier-row entry of each scene column
    kern_t = kern.transpose(1, 2)
    u, v = _sinkhorn(kern, kern_t, out_row, out_col, frame.model_weight, frame.scene_weight, sinkhorn_iters)
    target = _weighted_means(kern_t, u, v, frame.scene, state.warped)
    f = torch.where(frame.model_mask, state.f + torch.log(u.clamp_min(tiny)), 0.0)
    g = torch.where(frame.scene_mask, state.g + torch.log(v.clamp_min(tiny)), 0.0)
    return SoftAssign(kern, u, v, out_row, target, f, g)


def tps_update(frame: CentredProblem, target: Tensor, temp: Temperature, cfg: TPSRPMConfig
               ) -> tuple[Tensor, Tensor, Tensor]:
    """The TPS step: the model fitted onto the weighted means with the temperature's ``lambda1, lambda2``,
    then held to the deformation model (:func:`_constrain`, if any) and the anisotropy limit
    (:func:`_near_similarity`, ``cfg.max_anisotropy`` > 0).

    Args:
        frame: :func:`centre_problem`; target: (B, K, 2) weighted means; temp: :func:`temperature`.
    Returns:
        affine (B, 3, 2), warp (B, K, 2) and ``Phi w`` (B, K, 2), in the centred frame.
    """
    affine, warp, kernel_warp = tps_solve(frame.system, target, temp.lambda1, temp.lambda2, with_kernel_warp=True)
    if frame.deform is not None:
        affine, warp, kernel_warp = _constrain(frame, target, affine, warp, kernel_warp, cfg.deformation_strength)
    if cfg.max_anisotropy:
        affine = torch.cat([affine[:, :1], _near_similarity(affine[:, 1:], cfg.max_anisotropy)], 1)
    return affine, warp, kernel_warp


def _constrain(frame: CentredProblem, target: Tensor, affine: Tensor, warp: Tensor, kernel_warp: Tensor,
               strength: float) -> tuple[Tensor, Tensor, Tensor]:
    """The TPS moved ``strength`` of the way into the deformation subspace, its affine part refit in between."""
    B, K, _ = warp.shape
    theta, kernel_warp = _project(torch.cat([affine.flatten(1), warp.flatten(1)], -1), kernel_warp, frame.deform,
                                  strength)
    # The joint solve's affine part fits the targets together with the unconstrained warp; once
    # the warp is constrained it no longer does (a rigid shape with the warp removed drifts away,
    # measured). Refit the affine to the targets given the constrained warp, then project again.
    warp = theta[:, 6:].reshape(B, K, 2)
    resid = (target - kernel_warp) * frame.model_weight.unsqueeze(-1)
    affine = torch.linalg.lu_solve(*frame.normal_lu, frame.system.hom.transpose(1, 2) @ resid)
    theta, kernel_warp = _project(torch.cat([affine.flatten(1), warp.flatten(1)], -1), kernel_warp, frame.deform,
                                  strength)
    return theta[:, :6].reshape(B, 3, 2), theta[:, 6:].reshape(B, K, 2), kernel_warp


def _near_similarity(linear: Tensor, ratio: float) -> Tensor:
    """The nearest (B, 2, 2) linear map without reflection whose singular values lie within ``ratio`` of
    their mean: keeps a match from collapsing (det -> 0) or mirroring the model. A zero map becomes I."""
    U, S, Vh = torch.linalg.svd(linear)
    flip = torch.linalg.det(U @ Vh) < 0  # a reflection: turn the weaker direction around
    sign = torch.ones_like(S)
    sign[:, 1] = torch.where(flip, -1.0, 1.0)
    mean = S.mean(-1, keepdim=True)
    S = torch.where(mean > 0, torch.minimum(torch.maximum(S, mean / ratio), mean * ratio), torch.ones_like(S))
    return U @ torch.diag_embed(S * sign) @ Vh


def coupling_strength(cfg: TPSRPMConfig, t: float) -> float:
    """Algorithm 8's pull at relative temperature ``t``: Γ as a pull strength must live in [0, 1/2], so
    ``stereo_coupling · t / t_init`` (at most ``stereo_coupling`` <= 1/2, decaying with the temperature)."""
    return cfg.stereo_coupling * t / cfg.t_init


def couple_views(frame: CentredProblem, affine: Tensor, warp: Tensor, rho: float) -> tuple[Tensor, Tensor, Tensor]:
    """The stereo step (Algorithm 8, lines 20-23) on a batch of B/2 left then B/2 right problems.

    Args:
        frame: :func:`centre_problem` of the 2-view batch; affine: (B, 3, 2), warp: (B, K, 2) each view's
            TPS; rho: the pull (:func:`coupling_strength`), in [0, 1/2].
    Returns:
        affine (B, 3, 2), warp (B, K, 2) of :func:`_couple`, and their ``Phi w`` (B, K, 2).
    """
    affine, warp = _couple(affine, warp, rho)
    return affine, warp, thin_matmul(frame.system.kernel, warp)  # the pair's warps mixed: the other view's


def _couple(affine: Tensor, warp: Tensor, rho: float) -> tuple[Tensor, Tensor]:
    """Pull left (first half) and right (second half) TPS toward each other.

    The translation stays free: the horizontal disparity between the views lives there.
    """
    B = affine.shape[0] // 2
    lin_l, lin_r = affine[:B, 1:], affine[B:, 1:]
    w_l, w_r = warp[:B], warp[B:]
    lin = torch.cat([lin_l + rho * (lin_r - lin_l), lin_r + rho * (lin_l - lin_r)], 0)
    warp = torch.cat([w_l + rho * (w_r - w_l), w_r + rho * (w_l - w_r)], 0)
    return torch.cat([affine[:, :1], lin], 1), warp


def match_result(problem: MatchProblem, frame: CentredProblem, assign: SoftAssign, kernel_warp: Tensor,
                 state: AnnealState, cfg: TPSRPMConfig) -> TPSRPMResult:
    """The score step: the last iteration's match in the scene's frame, scored by :func:`matching_score`.

    Args:
        problem, frame: the problems; assign: the last :func:`soft_assign`; kernel_warp: (B, K, 2) ``Phi w``
            of the last TPS; state: the state after it (its TPS, warped points and potentials).
    Returns:
        :class:`TPSRPMResult`.
    """
    rm = frame.model_weight.unsqueeze(-1)
    affine, warp = state.affine, state.warp
    c = frame.centre.squeeze(1)
    # x -> a0 + x A about the centroid c is x -> (a0 + c - c A) + x A in the scene's frame.
    affine_abs = torch.cat([affine[:, :1] + c.unsqueeze(1) - c.unsqueeze(1) @ affine[:, 1:], affine[:, 1:]], 1)
    warped_abs = (state.warped + frame.centre) * rm
    target_abs = (assign.target + frame.centre) * rm
    assignment = assign.assignment
    score, terms = matching_score(
        assignment, warped_abs, target_abs, affine_abs, warp, frame.system.control, problem.model_mask,
        problem.scene_mask, cfg.score_weights, kernel_warp,
    )
    return TPSRPMResult(
        warped_abs, assignment, assign.row_scale * assign.outlier, target_abs, problem.control, affine_abs, warp,
        torch.cat([affine.flatten(1), warp.flatten(1)], -1), score, terms, state,
    )


def _checked_state(state: AnnealState, frame: CentredProblem) -> AnnealState:
    B, K, _ = frame.model.shape
    for x, shape, name in zip(state, ((B, K), tuple(frame.scene_weight.shape), (B, K, 2), (B, 3, 2), (B, K, 2)),
                              AnnealState._fields, strict=True):
        _check(x, shape, f"state.{name}")
    return state


def anneal_problem(
    problem: MatchProblem,
    cfg: TPSRPMConfig,
    *,
    stereo: bool = False,
    steps: slice | None = None,
    state: AnnealState | None = None,
    system: ThinPlateSystem | None = None,
) -> TPSRPMResult:
    """The annealing loop on placed problems; see :func:`tps_rpm` for ``steps``, ``state`` and ``system``.

    Per temperature (:func:`temperature`) and iteration: :func:`soft_assign`, :func:`tps_update`, with
    ``stereo=True`` (the batch holds left problems then right problems, 2B in all) :func:`couple_views`;
    then :func:`match_result` scores the last iteration.
    """
    temperatures = cfg.temperatures[steps or slice(None)]
    if not temperatures:
        raise ValueError(f"steps {steps} selects none of the {len(cfg.temperatures)} temperatures")
    frame = centre_problem(problem, cfg, system)
    state = frame.initial_state() if state is None else _checked_state(state, frame)
    B, K, N = *frame.model.shape[:2], frame.scene.shape[1]
    buffer = None if problem.needs_grad else problem.control.new_empty(B, K, N)
    for t in temperatures:
        temp = temperature(frame, cfg, t)
        for _ in range(cfg.iters_per_temperature):
            assign = soft_assign(frame, temp, state, cfg.sinkhorn_iters, buffer)
            affine, warp, kernel_warp = tps_update(frame, assign.target, temp, cfg)
            if stereo:
                affine, warp, kernel_warp = couple_views(frame, affine, warp, coupling_strength(cfg, t))
            state = AnnealState(assign.f, assign.g, frame.warp_model(affine, kernel_warp), affine, warp)
    return match_result(problem, frame, assign, kernel_warp, state, cfg)


def anneal(
    control: Tensor,
    scene: Tensor,
    model_mask: Tensor,
    scene_mask: Tensor,
    cfg: TPSRPMConfig,
    model_orientation: Tensor | None = None,
    scene_orientation: Tensor | None = None,
    scene_strength: Tensor | None = None,
    deformation: tuple[Tensor, Tensor] | None = None,
    stereo: bool = False,
    steps: slice | None = None,
    state: AnnealState | None = None,
    system: ThinPlateSystem | None = None,
) -> TPSRPMResult:
    """:func:`anneal_problem` with the :class:`MatchProblem` given field by field (``control``: the placed
    model (B, K, 2); masks bool)."""
    problem = MatchProblem(control, scene, model_mask, scene_mask, model_orientation, scene_orientation,
                           scene_strength, deformation)
    return anneal_problem(problem, cfg, stereo=stereo, steps=steps, state=state, system=system)


def _prepare(model, scene, model_mask, scene_mask, model_orientation, scene_orientation, scene_strength):
    for x, name in ((model, "model"), (scene, "scene")):
        if x.dim() != 3 or x.shape[-1] != 2 or not x.is_floating_point():
            raise ValueError(f"{name}: expected floating (B, P, 2), got {tuple(x.shape)} {x.dtype}")
    B, K, _ = model.shape
    N = scene.shape[1]
    if scene.shape[0] != B:
        raise ValueError(f"scene: batch {scene.shape[0]} != model batch {B}")
    _check(model_mask, (B, K), "model_mask")
    _check(scene_mask, (B, N), "scene_mask")
    _check(model_orientation, (B, K), "model_orientation")
    _check(scene_orientation, (B, N), "scene_orientation")
    _check(scene_strength, (B, N), "scene_strength")
    mm = torch.ones(B, K, dtype=torch.bool, device=model.device) if model_mask is None else model_mask.bool()
    sm = torch.ones(B, N, dtype=torch.bool, device=model.device) if scene_mask is None else scene_mask.bool()
    return mm, sm


def tps_rpm(
    model: Tensor,
    scene: Tensor,
    model_mask: Tensor | None = None,
    scene_mask: Tensor | None = None,
    init: tuple[Tensor, Tensor] | None = None,
    *,
    model_orientation: Tensor | None = None,
    scene_orientation: Tensor | None = None,
    scene_strength: Tensor | None = None,
    deformation: tuple[Tensor, Tensor] | None = None,
    steps: slice | None = None,
    state: AnnealState | None = None,
    system: ThinPlateSystem | None = None,
    stereo: bool = False,
    **config: float,
) -> TPSRPMResult:
    """Match B model point sets to B scenes with TPS-RPM.

    Args:
        model: (B, K, 2) model points (e.g. shape-model edgels).
        scene: (B, N, 2) scene points (image edgels, outliers allowed).
        model_mask: (B, K) bool, True for real points (padding otherwise).
        scene_mask: (B, N) bool; a fully masked scene gives the identity match.
        init: optional ``(centre (B, 2), scale (B,))`` hypothesis (Hough or
            sliding window): the model is placed at ``centre + scale (v - centroid)``.
        model_orientation: (B, K) edgel orientations in radians (mod pi).
        scene_orientation: (B, N) likewise; both are needed for the orientation term.
        scene_strength: (B, N) edgel strengths > 0 for the strength term.
        deformation: ``(mean (P,) or (B, P), basis (P, q) or (B, P, q))``, P = 6 + 2K, a
            subspace of :attr:`TPSRPMResult.parameters` the TPS is projected into.
        steps: the temperatures to run, a slice of :attr:`TPSRPMConfig.temperatures` (default all).
        state: :attr:`TPSRPMResult.state` of a run over the temperatures before ``steps`` (same
            problems and ``init``, or :meth:`AnnealState.select` of them): continues that run, so
            ``steps=slice(0, k)`` then ``slice(k, None)`` gives the same match as one run, and the
            problems worth finishing can be picked in between (coarse-to-fine seed pruning).
        system: the :class:`~graspnet_affordance.matching.tps.ThinPlateSystem` of the placed model
            points about their centroid, if the caller has it (e.g. from
            :func:`~graspnet_affordance.matching.tps.scaled_system`: many placements of one model share
            one eigendecomposition); computed otherwise.
        stereo: the batch is B / 2 left problems then their B / 2 right problems, annealed together by
            Algorithm 8 (after every update each pair's TPS are pulled toward each other; see
            :func:`~graspnet_affordance.matching.stereo.stereo_tps_rpm`).
        **config: fields of :class:`TPSRPMConfig`.
    Returns:
        :class:`TPSRPMResult`.

    Example:
        >>> res = tps_rpm(model, scene, t_final=0.01)
        >>> res.warped.shape, res.assignment.shape, res.score.shape
    """
    cfg = TPSRPMConfig(**config)
    problem = match_problem(model, scene, model_mask, scene_mask, init, model_orientation=model_orientation,
                            scene_orientation=scene_orientation, scene_strength=scene_strength, deformation=deformation)
    if stereo and model.shape[0] % 2:
        raise ValueError(f"stereo: expected left then right problems (an even batch), got {model.shape[0]}")
    return anneal_problem(problem, cfg, stereo=stereo, steps=steps, state=state, system=system)


class TPSRPM(nn.Module):
    """TPS-RPM as a module; the constructor takes the plain numbers of :class:`TPSRPMConfig`.

    ``TPSRPM(**config)(model, scene, model_mask, scene_mask, init, ...)`` is :func:`tps_rpm`.
    """

    def __init__(self, **config: float) -> None:
        super().__init__()
        self.config = TPSRPMConfig(**config)

    def extra_repr(self) -> str:
        return ", ".join(f"{k}={v}" for k, v in asdict(self.config).items())

    def forward(
        self,
        model: Tensor,
        scene: Tensor,
        model_mask: Tensor | None = None,
        scene_mask: Tensor | None = None,
        init: tuple[Tensor, Tensor] | None = None,
        **extra: Tensor,
    ) -> TPSRPMResult:
        return tps_rpm(model, scene, model_mask, scene_mask, init, **extra, **asdict(self.config))
