"""Alignment of one object's grasps to another object's affordance model (§5.2).

Eq. 5.1 of the seed scores how well the grasp model ``M1`` of object 1 explains
the grasps ``g2_j`` of object 2 after a rigid transform ``T12`` and an
anisotropic scaling ``R12^T S12 R12``:

    L12 = mean_j log p(R12^T S12 R12 . T12 . g2_j | M1).

The seed sums over j; here the MEAN per sample is used so that objects with
different sample counts give comparable scores (the sum is ``J2 * L12``).

Exactly what is applied to a grasp ``g2 = (p, q)`` of object 2 (position p in
object 2's frame, hand orientation q, unit quaternion (w, x, y, z)):

1. the rigid transform ``T12 = (q12, p12)`` in the pose convention of
   ``geometry`` (``x' = R(q12) x + p12``, which is the seed's Algorithm 5
   ``Q . Trans(p)`` with ``p12 = R(q12) p_seed``): ``p' = R(q12) p + p12`` and
   ``q' = q12 * q``;
2. the scaling, about the ORIGIN of object 1's frame and on positions only:
   ``p'' = R(r)^T diag(s) R(r) p'``, ``q'' = q'``, with ``s`` in [0.5, 2]^3.

The model is then evaluated at the full pose ``(p'', q'')``, so a model that
places its grasp centre at ``p + R(q) offset`` (Palmer-Fagg hand-frame offsets)
sees the offset rotated along with the hand, as it should.

The search (Algorithms 2 to 4) runs every start of every object pair as one
batch: a tensor of problems advanced by Adam for a fixed number of steps, the
unit-norm and box constraints of Algorithm 3 replaced by reparameterisation.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import Tensor, nn

from ..geometry import quat_conjugate, quat_multiply, quat_normalize, quat_rotate, quat_to_matrix, rotation_grid

__all__ = [
    "AlignSearch",
    "SCREEN_SEARCH",
    "Alignment",
    "ObjectAligner",
    "align_to_mixture",
    "apply_alignment",
    "mixture_log_prob_fn",
    "stack_mixtures",
]

LogProbFn = Callable[[Tensor, Tensor], Tensor]


def _check_poses(p: Tensor, q: Tensor, mask: Tensor | None) -> None:
    if p.dim() < 2 or p.shape[-1] != 3:
        raise ValueError(f"p: expected shape (..., N, 3), got {tuple(p.shape)}")
    if q.shape[:-1] != p.shape[:-1] or q.shape[-1] != 4:
        raise ValueError(f"q: expected shape {tuple(p.shape[:-1]) + (4,)} to match p, got {tuple(q.shape)}")
    if mask is not None and mask.shape != p.shape[:-1]:
        raise ValueError(f"mask: expected shape {tuple(p.shape[:-1])}, got {tuple(mask.shape)}")


def apply_alignment(
    p: Tensor, q: Tensor, rotation: Tensor, translation: Tensor, scale_axes: Tensor, scales: Tensor
) -> tuple[Tensor, Tensor]:
    """Map grasps of object 2 into object 1's frame: ``R^T S R . T12 . g`` (Eq. 5.1).

    Args:
        p: (..., N, 3) hand positions in object 2's frame.
        q: (..., N, 4) hand orientations, unit quaternions (w, x, y, z).
        rotation: (..., 4) unit quaternion q12 of T12.
        translation: (..., 3) translation p12 of T12 (``x' = R(q12) x + p12``).
        scale_axes: (..., 4) unit quaternion r of R12 (the scaling axes).
        scales: (..., 3) diagonal of S12.
    Returns:
        (p'', q''): (..., N, 3), (..., N, 4), the poses in object 1's frame.
    """
    rot, r = rotation.unsqueeze(-2), scale_axes.unsqueeze(-2)
    x = quat_rotate(rot, p) + translation.unsqueeze(-2)
    x = quat_rotate(quat_conjugate(r), scales.unsqueeze(-2) * quat_rotate(r, x))
    return x, quat_multiply(rot, q)


@dataclass
class Alignment:
    """Best alignment per problem (batch shape ``(...)``).

    Attributes:
        rotation: (..., 4) q12, unit quaternion of T12.
        translation: (..., 3) p12 of T12, metres (``x' = R(q12) x + p12``).
        scale_axes: (..., 4) r, unit quaternion of R12.
        scales: (..., 3) s, diagonal of S12, in the scale bounds.
        log_likelihood: (...) L12, mean log-density per matched sample.
    """

    rotation: Tensor
    translation: Tensor
    scale_axes: Tensor
    scales: Tensor
    log_likelihood: Tensor

    def apply(self, p: Tensor, q: Tensor) -> tuple[Tensor, Tensor]:
        """``apply_alignment`` with these parameters; p (..., N, 3), q (..., N, 4)."""
        return apply_alignment(p, q, self.rotation, self.translation, self.scale_axes, self.scales)

    def matrices(self) -> tuple[Tensor, Tensor, Tensor]:
        """Homogeneous 4x4 matrices (Algorithm 5): T12, R12, S12, each (..., 4, 4).

        ``R12^T S12 R12 T12`` applied to homogeneous hand positions gives the
        positions that ``apply`` returns.
        """

        def homogeneous(m: Tensor, t: Tensor | None = None) -> Tensor:
            out = torch.zeros(m.shape[:-2] + (4, 4), dtype=m.dtype, device=m.device)
            out[..., :3, :3] = m
            if t is not None:
                out[..., :3, 3] = t
            out[..., 3, 3] = 1.0
            return out

        T = homogeneous(quat_to_matrix(self.rotation), self.translation)
        R = homogeneous(quat_to_matrix(self.scale_axes))
        S = homogeneous(torch.diag_embed(self.scales))
        return T, R, S

    def select(self, index: Tensor, dim: int = 0) -> Alignment:
        """Gather along a batch dimension (used to pick the best start)."""
        return Alignment(*(_take(v, index, dim) for v in self.__dict__.values()))


def _take(v: Tensor, index: Tensor, dim: int) -> Tensor:
    extra = v.dim() - index.dim()
    idx = index.reshape(index.shape + (1,) * extra).expand(index.shape + v.shape[index.dim():])
    return torch.gather(v, dim, idx).squeeze(dim)


def _gather_starts(state: dict[str, Tensor], index: Tensor) -> dict[str, Tensor]:
    """The starts ``index`` (S', ...) of every problem: each state tensor (S, ..., d) -> (S', ..., d)."""
    return {k: torch.gather(v, 0, index.unsqueeze(-1).expand(index.shape + v.shape[-1:])) for k, v in state.items()}


def _mean_curve(curves: list[Tensor]) -> Tensor:
    """The search's curve: phase curves (T_k, ...) -> (sum T_k,), the mean over problems of the best start's L
    at each step (non-finite values left out)."""
    curve = torch.cat(curves).flatten(1)  # (T, problems)
    finite = torch.isfinite(curve)
    return torch.where(finite, curve, 0.0).sum(1) / finite.sum(1).clamp_min(1)


@dataclass(frozen=True)
class AlignSearch:
    """The settings of one alignment search (``ObjectAligner``), the one place their defaults live.

    The defaults are the full search of ``categorize.*`` (``config.CategorizeConfig`` repeats them as config
    keys; a test holds the two equal); ``SCREEN_SEARCH`` is the cheap search of ``categorize.screen``.

    Attributes:
        n_starts: number of grid rotations q^ (Algorithm 2's ``qs``).
        explore_steps: steps every start takes before pruning (0: no pruning, every start is refined).
        keep: starts per problem that survive pruning.
        steps: refinement steps of the kept starts.
        lr: initial step size (quaternion components and translation in units of the sample spread, the
            scale logits as they are).
        max_samples: the search sees at most this many samples per problem (a fixed random subset; None:
            all); the returned L is the mean over all samples after ``polish_steps`` steps on all of them.
        scale_bounds: (s_min, s_max), the seed's [0.5, 2]; 0 < s_min <= 1 <= s_max.
        polish_steps: Adam steps on all samples (a tenth of ``lr``) after a subsampled search (not a config
            key: the full search polishes, the screen does not).
    """

    n_starts: int = 32
    explore_steps: int = 20
    keep: int = 4
    steps: int = 80
    lr: float = 0.08
    max_samples: int | None = 64
    scale_bounds: tuple[float, float] = (0.5, 2.0)
    polish_steps: int = 10

    def __post_init__(self):
        n_starts, steps, explore, keep, polish = (self.n_starts, self.steps, self.explore_steps, self.keep,
                                                  self.polish_steps)
        if n_starts < 1 or steps < 0 or explore < 0 or keep < 1 or polish < 0:
            raise ValueError(
                f"need n_starts >= 1, keep >= 1, steps >= 0, explore_steps >= 0, polish_steps >= 0; got {n_starts}, "
                f"{keep}, {steps}, {explore}, {polish}"
            )
        lo, hi = self.scale_bounds
        if not 0.0 < lo <= 1.0 <= hi:
            raise ValueError(f"scale_bounds must satisfy 0 < s_min <= 1 <= s_max, got {self.scale_bounds}")
        object.__setattr__(self, "scale_bounds", (float(lo), float(hi)))
        if self.max_samples is not None and self.max_samples < 1:
            raise ValueError(f"max_samples must be >= 1 or None, got {self.max_samples}")


# The screen of ``categorize.prune`` (``config.ScreenConfig``): a tenth of the full search's cost, no polish; the
# step size and scale bounds are the full search's (``dataclasses.replace`` with them).
SCREEN_SEARCH = AlignSearch(n_starts=32, explore_steps=10, keep=2, steps=20, max_samples=8, polish_steps=0)
_DEFAULT = AlignSearch()


class _SearchData(NamedTuple):
    """The samples one phase of the search sees (batch ``(...)``, M samples: all N or the search subset).

    p (..., M, 3) centred on object 2's centroid; q (..., M, 4); w (..., M) 1 for real samples, 0 for
    padding; n (...) the count of real samples; spread (..., 1) RMS distance of object 2's samples from
    their centroid (the translation's unit); pivot (..., 3) the scaling pivot (object 1's centroid or 0);
    centroid (..., 3) object 2's centroid c2 (of all its real samples).
    """

    p: Tensor
    q: Tensor
    w: Tensor
    n: Tensor
    spread: Tensor
    pivot: Tensor
    centroid: Tensor


class ObjectAligner(nn.Module):
    """Batched multi-start maximisation of Eq. 5.1 (Algorithms 2 to 5).

    Parameters of one search, all unconstrained (Algorithm 3's constraints by
    reparameterisation): raw 4-vectors for q12 and r (normalised before use),
    a translation in units of the sample spread, and ``z`` with
    ``s = s_min * (s_max / s_min) ** sigmoid(z)`` (``z = 0`` is ``s = 1`` for
    the default bounds [0.5, 2], as in the seed's start ``s^ = 1``).

    Starts follow Algorithm 2: q^ runs over ``rotation_grid(n_starts)``, r^ is
    the identity, s^ = 1. The seed's p^ = 0 assumes object frames that nearly
    coincide; since the pose sensor sits anywhere on an object, the default is
    instead to place the rotated centroid of object 2's samples on the centroid
    of object 1's samples (``target_centroid``), p^ = c1 - R(q^) c2. Internally
    the scaling pivots about c1, which decouples scale from translation; the
    returned translation is converted back to the origin pivot of Eq. 5.1.

    Algorithm 2 runs every start to convergence. Here all starts first take
    ``explore_steps`` Adam steps, then only the ``keep`` best per problem are
    refined for ``steps`` more with a cosine-decayed step size: most grid starts
    sit in a poor basin after a few dozen steps, and dropping them early is what
    makes the 50 x 50 matrix affordable. Adam is elementwise, so summing the
    independent objectives of all starts and pairs advances each one exactly
    as if it were optimised alone.

    Args: the fields of :class:`AlignSearch` (its defaults; ``from_search`` builds the search from a
    record, ``search`` is the record of an instance), and
        max_elements: memory bound: starts are processed in chunks so that one
            chunk holds at most this many (start x problem x sample) poses.
    """

    def __init__(
        self,
        n_starts: int = _DEFAULT.n_starts,
        steps: int = _DEFAULT.steps,
        explore_steps: int = _DEFAULT.explore_steps,
        keep: int = _DEFAULT.keep,
        lr: float = _DEFAULT.lr,
        scale_bounds: tuple[float, float] = _DEFAULT.scale_bounds,
        max_elements: int = 2**22,
        max_samples: int | None = _DEFAULT.max_samples,
        polish_steps: int = _DEFAULT.polish_steps,
    ) -> None:
        super().__init__()
        self.search = AlignSearch(n_starts=n_starts, explore_steps=explore_steps, keep=keep, steps=steps, lr=lr,
                                  max_samples=max_samples, scale_bounds=tuple(scale_bounds), polish_steps=polish_steps)
        self.n_starts, self.steps, self.explore_steps, self.keep, self.lr = n_starts, steps, explore_steps, keep, lr
        self.scale_bounds = self.search.scale_bounds
        self.max_elements = max_elements
        self.max_samples = max_samples
        self.polish_steps = polish_steps
        self.history: Tensor | None = None  # after forward: the search's curve (see forward)

    @classmethod
    def from_search(cls, search: AlignSearch, max_elements: int = 2**22) -> ObjectAligner:
        """The search with the settings of an ``AlignSearch`` record."""
        return cls(n_starts=search.n_starts, steps=search.steps, explore_steps=search.explore_steps,
                   keep=search.keep, lr=search.lr, scale_bounds=search.scale_bounds, max_elements=max_elements,
                   max_samples=search.max_samples, polish_steps=search.polish_steps)

    def scales_from_logits(self, z: Tensor) -> Tensor:
        """Bounded scales: z (..., 3) -> s (..., 3) in [s_min, s_max]."""
        lo, hi = self.scale_bounds
        return lo * (hi / lo) ** torch.sigmoid(z)

    def _logit_of_one(self) -> float:
        lo, hi = self.scale_bounds
        if lo == hi:
            return 0.0
        u = math.log(1.0 / lo) / math.log(hi / lo)
        u = min(max(u, 1e-6), 1 - 1e-6)
        return math.log(u / (1.0 - u))

    def forward(
        self,
        log_prob_fn: LogProbFn,
        p: Tensor,
        q: Tensor,
        mask: Tensor | None = None,
        target_centroid: Tensor | None = None,
        sample_keys: Tensor | None = None,
    ) -> Alignment:
        """Align each problem's grasps of object 2 to its model of object 1.

        Args:
            log_prob_fn: log-density of object 1's model; called with poses of
                shape (S, ..., N, 3) and (S, ..., N, 4), S starts leading, and
                returning (S, ..., N), differentiable w.r.t. both (a
                PoseMixture whose batch shape broadcasts against ``(...)`` does).
            p: (..., N, 3) hand positions of object 2 (problem batch ``(...)``).
            q: (..., N, 4) hand orientations of object 2, unit quaternions.
            mask: optional (..., N) bool, True for real samples (padding False).
            target_centroid: optional (..., 3) centroid of object 1's samples;
                None starts from p^ = 0 as in the seed.
            sample_keys: optional keys broadcastable to (..., N) in [0, 1): the search's
                subset is the ``max_samples`` real samples of smallest key. Keys drawn per
                object make a pair's subset, and so its L, independent of the batch it is
                solved in; None: keys drawn for the batch's shape (generator seed 0).
        Returns:
            Alignment with batch shape ``(...)``: the best start per problem.

        After the call, ``self.history`` is the search's curve, a (T,) tensor with T =
        ``explore_steps + steps + polish_steps`` (the explore phase only when it prunes starts):
        at each step, the mean over problems of the best start's L (on the search subset; the
        polish steps on all samples), for a loss curve in TensorBoard.
        """
        data = self._prepare(p, q, mask, target_centroid)
        search = self._search_subset(data, mask, sample_keys)
        state = self._starts(data, target_centroid is not None)
        curves = []
        if self.explore_steps > 0 and self.keep < self.n_starts:
            state, L, c = self._optimise(log_prob_fn, search, state, self.explore_steps, decay=False)
            curves.append(c)
            state = _gather_starts(state, L.topk(self.keep, dim=0).indices)  # (keep, ...)
        state, L, c = self._optimise(log_prob_fn, search, state, self.steps, decay=True)
        curves.append(c)
        if search is not data:
            state, L, c = self._polish(log_prob_fn, data, state, L)
            curves.append(c)
        self.history = _mean_curve(curves)
        return self._best(state, L, data)

    def _prepare(self, p: Tensor, q: Tensor, mask: Tensor | None, target_centroid: Tensor | None) -> _SearchData:
        """Check the inputs and centre them: all samples of every problem as a ``_SearchData``.

        p (..., N, 3), q (..., N, 4), mask (..., N) or None, target_centroid (..., 3) or None. Padding is
        replaced by object 2's centroid (and the identity orientation) so that the model never sees garbage.
        """
        _check_poses(p, q, mask)
        batch = p.shape[:-2]
        if target_centroid is not None and target_centroid.shape != batch + (3,):
            expect, got = tuple(batch) + (3,), tuple(target_centroid.shape)
            raise ValueError(f"target_centroid: expected shape {expect}, got {got}")
        if mask is None:
            mask = torch.ones(p.shape[:-1], dtype=torch.bool, device=p.device)
        if not bool(mask.any(-1).all()):
            raise ValueError("mask: every problem needs at least one sample")
        w = mask.to(p.dtype)  # (..., N)
        n = w.sum(-1)  # (...)
        c2 = (p * w.unsqueeze(-1)).sum(-2) / n.unsqueeze(-1)  # (..., 3)
        p = torch.where(mask.unsqueeze(-1), p, c2.unsqueeze(-2))
        q = torch.where(mask.unsqueeze(-1), q, q.new_tensor([1.0, 0.0, 0.0, 0.0]))
        spread = (((p - c2.unsqueeze(-2)).square().sum(-1) * w).sum(-1) / n).sqrt().unsqueeze(-1)
        spread = spread.clamp_min(1e-3 * spread.max().clamp_min(torch.finfo(p.dtype).tiny))  # (..., 1)
        pivot = torch.zeros_like(c2) if target_centroid is None else target_centroid.to(p)
        return _SearchData(p - c2.unsqueeze(-2), q, w, n, spread, pivot, c2)

    def _search_subset(self, data: _SearchData, mask: Tensor | None, sample_keys: Tensor | None) -> _SearchData:
        """The samples the search sees: ``data`` itself, or per problem the ``max_samples`` real samples of
        smallest key (a fixed random subset, real samples first, padding last; see ``forward``)."""
        if self.max_samples is None or self.max_samples >= data.p.shape[-2]:
            return data
        mask = data.w > 0 if mask is None else mask
        if sample_keys is None:
            sample_keys = torch.rand(mask.shape, generator=torch.Generator(device="cpu").manual_seed(0))
        keys = sample_keys.to(data.p).expand(mask.shape) + (~mask).to(data.p.dtype)
        idx = keys.topk(self.max_samples, dim=-1, largest=False).indices  # (..., M)
        ws = torch.gather(data.w, -1, idx)
        return _SearchData(torch.gather(data.p, -2, idx.unsqueeze(-1).expand(idx.shape + (3,))),
                           torch.gather(data.q, -2, idx.unsqueeze(-1).expand(idx.shape + (4,))), ws, ws.sum(-1),
                           data.spread, data.pivot, data.centroid)

    def _starts(self, data: _SearchData, centred: bool) -> dict[str, Tensor]:
        """Algorithm 2's starts, each (S, ..., d) with S = ``n_starts``: q^ on the rotation grid, r^ = 1,
        s^ = 1 (``z``), translation offset 0 (``delta``) from ``t0``.

        ``t0`` is each start's translation t: p^ = c1 - R(q^) c2 is t = 0 (``centred``, a target centroid
        given); the seed's p^ = 0 (with pivot 0) is t = R(q^) c2.
        """
        batch = data.p.shape[:-2]
        ref = data.p
        q0 = rotation_grid(self.n_starts, dtype=ref.dtype, device=ref.device)
        q0 = q0.reshape((-1,) + (1,) * len(batch) + (4,)).expand((-1,) + batch + (4,))
        return {
            "q": q0,
            "r": ref.new_tensor([1.0, 0.0, 0.0, 0.0]).expand(q0.shape),
            "delta": ref.new_zeros(q0.shape[:-1] + (3,)),
            "z": ref.new_full(q0.shape[:-1] + (3,), self._logit_of_one()),
            "t0": ref.new_zeros(q0.shape[:-1] + (3,)) if centred else quat_rotate(q0, data.centroid),
        }

    def _polish(self, log_prob_fn, data: _SearchData, state: dict[str, Tensor], L: Tensor):
        """The best start on the subset, polished for ``polish_steps`` on all samples at a tenth of the step
        size, which removes the subset's bias. Returns ``_optimise``'s (state, L, curve) with S = 1."""
        state = _gather_starts(state, L.argmax(0, keepdim=True))  # (1, ...)
        return self._optimise(log_prob_fn, data, state, self.polish_steps, decay=True, lr=0.1 * self.lr)

    def _best(self, state: dict[str, Tensor], L: Tensor, data: _SearchData) -> Alignment:
        """The best start per problem as an ``Alignment`` of Eq. 5.1 (translation back to the origin pivot)."""
        with torch.no_grad():
            rot, r = quat_normalize(state["q"]), quat_normalize(state["r"])
            t, s = state["t0"] + data.spread * state["delta"], self.scales_from_logits(state["z"])
            # Eq. 5.1 scales about the origin: y = A (R p + p12) with p12 = t - R c2 + A^-1 c.
            a_inv_c = quat_rotate(quat_conjugate(r), quat_rotate(r, data.pivot.expand_as(t)) / s)
            found = Alignment(rot, t - quat_rotate(rot, data.centroid) + a_inv_c, r, s, L)
            return found.select(L.argmax(0, keepdim=True), dim=0)

    def _optimise(self, log_prob_fn, data, state, steps, decay, lr=None) -> tuple[dict[str, Tensor], Tensor, Tensor]:
        """Run ``steps`` Adam steps on every start, in memory-bounded chunks of starts.

        Returns the final state (each (S, ..., d)), the final L (S, ...), NaN replaced by
        -inf so that a broken start never wins, and the curve (steps, ...): the best start's
        L before each step.
        """
        p = data.p
        S = state["q"].shape[0]
        lr = self.lr if lr is None else lr
        chunk = max(1, min(S, self.max_elements // max(1, p[..., 0].numel())))
        out_states, out_L = [], []
        curve = p.new_full((steps,) + state["q"].shape[1:-1], -math.inf)
        # Chunks of starts only bound memory; each chunk is one batched search.
        for k in range(0, S, chunk):
            part = {key: v[k : k + chunk].clone() for key, v in state.items()}
            params = [part[key].requires_grad_(True) for key in ("q", "r", "delta", "z")]
            with torch.enable_grad():  # the search differentiates even under a caller's no_grad
                if steps > 0:
                    opt = torch.optim.Adam(params, lr=lr)
                    eta = lr * 0.01 if decay else lr
                    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=steps, eta_min=eta)
                    for step in range(steps):
                        opt.zero_grad(set_to_none=True)
                        L = self._mean_log_likelihood(log_prob_fn, data, part)
                        curve[step] = torch.maximum(curve[step], L.detach().nan_to_num(-math.inf).amax(0))
                        # Non-finite starts are dropped from the sum; they lose the selection anyway.
                        (-torch.where(torch.isfinite(L), L, torch.zeros_like(L)).sum()).backward()
                        opt.step()
                        sched.step()
                        with torch.no_grad():  # keep the raw quaternions at unit norm for conditioning
                            part["q"].copy_(quat_normalize(part["q"]))
                            part["r"].copy_(quat_normalize(part["r"]))
            with torch.no_grad():
                L = self._mean_log_likelihood(log_prob_fn, data, part)
            out_states.append({key: v.detach() for key, v in part.items()})
            out_L.append(torch.where(torch.isnan(L), torch.full_like(L, -math.inf), L))
        merged = {key: torch.cat([st[key] for st in out_states]) for key in state}
        return merged, torch.cat(out_L), curve

    def _mean_log_likelihood(self, log_prob_fn, data, state) -> Tensor:
        """Eq. 5.1 per start and problem: (S, ...) mean log-density of the mapped samples."""
        p, q, w, n, spread, pivot = data.p, data.q, data.w, data.n, data.spread, data.pivot
        rot, r = quat_normalize(state["q"]), quat_normalize(state["r"])
        t, s = state["t0"] + spread * state["delta"], self.scales_from_logits(state["z"])
        # p here is centred on object 2's centroid c2, and y = c + A (R (p - c2) + t) with
        # A = R(r)^T diag(s) R(r): rotation about c2 and scaling about c = pivot. Rotating
        # about the frame origin instead couples q with t by the (arbitrary) distance of
        # the samples from the origin, which Adam's diagonal steps handle badly. One
        # composed 3x3 matrix per start keeps the per-sample work to one batched matmul.
        Rr = quat_to_matrix(r)
        A = Rr.transpose(-1, -2) @ (s.unsqueeze(-1) * Rr)
        M = A @ quat_to_matrix(rot)
        b = (A @ t.unsqueeze(-1)).squeeze(-1) + pivot
        y = p @ M.transpose(-1, -2) + b.unsqueeze(-2)
        lp = log_prob_fn(y, quat_multiply(rot.unsqueeze(-2), q))  # (S, ..., N)
        if lp.shape != y.shape[:-1]:
            raise ValueError(f"log_prob_fn: expected output shape {tuple(y.shape[:-1])}, got {tuple(lp.shape)}")
        return (lp * w).sum(-1) / n


# R(q) of quat_to_matrix is I + sum_i m_i E_i over the quadratic monomials
# m = (ww, xx, yy, zz, wx, wy, wz, xy, xz, yz) of q; E_i as (row, col, coefficient).
_MONOMIAL_TERMS = (
    (), ((1, 1, -2.0), (2, 2, -2.0)), ((0, 0, -2.0), (2, 2, -2.0)), ((0, 0, -2.0), (1, 1, -2.0)),
    ((1, 2, -2.0), (2, 1, 2.0)), ((0, 2, 2.0), (2, 0, -2.0)), ((0, 1, -2.0), (1, 0, 2.0)),
    ((0, 1, 2.0), (1, 0, 2.0)), ((0, 2, 2.0), (2, 0, 2.0)), ((1, 2, 2.0), (2, 1, 2.0)),
)  # fmt: skip
_PAIRS = ((0, 0), (1, 1), (2, 2), (3, 3), (0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))


def _monomials(q: Tensor) -> Tensor:
    """(..., 4) -> (..., 10) products q_a q_b in the order of ``_PAIRS``."""
    w, x, y, z = q.unbind(-1)  # explicit products: indexing would cost an index_put in backward
    return torch.stack((w * w, x * x, y * y, z * z, w * x, w * y, w * z, x * y, x * z, y * z), dim=-1)


def mixture_log_prob_fn(model: nn.Module) -> LogProbFn:
    """A fast evaluator of ``PoseMixture.pose_log_prob`` for the alignment search.

    Every term of a component's log-density is linear in the features
    ``f = (p, 1, monomials of q)`` (14 numbers): the whitened centre
    ``L_k^-1 (p + R(q) o_k - mu_k)`` because R(q) is quadratic in q, and the
    axial statistic ``q^T (a1 a1^T + [girdle] a2 a2^T) q``. So one matmul of f
    with a per-model (14, 4K) matrix replaces the per-sample triangular solves,
    which matters when the search evaluates millions of poses per step. The
    density (convention included) is the model's own; tests hold the two equal.

    Args:
        model: PoseMixture with batch shape ``(...)`` and K components.
    Returns:
        log_prob_fn(p (..., N, 3), q (..., N, 4)) -> (..., N), batch dims
        broadcast against the model's, differentiable w.r.t. p and q.
    """
    from ..mixtures import girdle_log_normalizer, watson_log_normalizer

    mean, tril, offset = model.component_means, model.scale_tril, model.offset  # (..., K, 3), (.., K, 3, 3), (.., K, 3)
    dd = {"dtype": mean.dtype, "device": mean.device}
    eye = torch.eye(3, **dd)
    W = torch.linalg.solve_triangular(tril, eye.expand(tril.shape), upper=False)  # L_k^-1
    if not model.offsets:
        offset = torch.zeros_like(offset)
    E = torch.zeros(10, 3, 3, **dd)
    for i, terms in enumerate(_MONOMIAL_TERMS):
        for r, c, v in terms:
            E[i, r, c] = v
    # Rows of the (14, 3) block of component k: p -> W_k^T, 1 -> W_k (o_k - mu_k), m_i -> (W_k E_i o_k)^T.
    rows_p = W.transpose(-1, -2)  # (..., K, 3, 3)
    row_1 = (W @ (offset - mean).unsqueeze(-1)).transpose(-1, -2)  # (..., K, 1, 3)
    Eo = torch.einsum("irc,...kc->...kir", E, offset)  # (..., K, 10, 3)
    rows_m = Eo @ W.transpose(-1, -2)
    C = torch.cat((rows_p, row_1, rows_m), dim=-2)  # (..., K, 14, 3)
    K = C.shape[-3]
    C = C.movedim(-3, -2).reshape(C.shape[:-3] + (14, 3 * K))  # columns ordered (k, j)
    log_det = torch.log(tril.diagonal(dim1=-2, dim2=-1)).sum(-1)  # (..., K)
    const = model.log_weights - log_det - 1.5 * math.log(2.0 * math.pi)
    if model.orientation:
        a1, a2 = model.axes[..., 0], model.axes[..., 1]
        A = a1.unsqueeze(-1) * a1.unsqueeze(-2) + model.girdle[..., None, None] * a2.unsqueeze(-1) * a2.unsqueeze(-2)
        a, b = zip(*_PAIRS, strict=True)
        coef = A[..., list(a), list(b)] * A.new_tensor([1.0] * 4 + [2.0] * 6)  # (..., K, 10)
        kappa = model.kappa
        lognorm = torch.where(model.girdle, girdle_log_normalizer(kappa), watson_log_normalizer(kappa))
        const = const - lognorm
        O = torch.cat((torch.zeros(coef.shape[:-1] + (4,), **dd), coef * kappa.unsqueeze(-1)), dim=-1)
        C = torch.cat((C, O.transpose(-1, -2)), dim=-1)  # (..., 14, 4K)
    const = const.unsqueeze(-2)  # (..., 1, K), broadcast over the sample axis
    orientation = bool(model.orientation)
    fused = not (C.requires_grad or const.requires_grad)  # the fused backward gives gradients in f only

    def log_prob(p: Tensor, q: Tensor) -> Tensor:
        f = torch.cat((p, torch.ones_like(p[..., :1]), _monomials(q)), dim=-1)  # (..., N, 14)
        if fused:
            return _FeatureLogSumExp.apply(f, C, const, K, orientation)
        return _feature_log_sum_exp(f, C, const, K, orientation)[0]

    return log_prob


def _feature_log_sum_exp(f: Tensor, C: Tensor, const: Tensor, K: int, orientation: bool):
    """``logsumexp_k(const_k - |z_k|^2 / 2 [+ o_k])`` with ``(z, o) = f @ C``; also z and the softmax r.

    f (..., N, 14), C (..., 14, 3K or 4K), const (..., 1, K) -> (..., N), z (..., N, K, 3), r (..., N, K).
    """
    out = f @ C
    z = out[..., : 3 * K].unflatten(-1, (K, 3))
    val = const - 0.5 * (z * z).sum(-1)
    if orientation:
        val = val + out[..., 3 * K :]
    top = val.detach().amax(-1, keepdim=True)
    top = torch.where(torch.isfinite(top), top, torch.zeros_like(top))
    e = torch.exp(val - top)
    total = e.sum(-1, keepdim=True)
    return (top + torch.log(total)).squeeze(-1), z, e / total


class _FeatureLogSumExp(torch.autograd.Function):
    """``_feature_log_sum_exp`` with a hand-written backward in f: ``df = [-(r g) z, r g] @ C^T``.

    The search evaluates the density at millions of poses per step; autograd's graph of the
    same expression keeps and revisits a dozen (..., N, K) temporaries, this keeps z and r.
    """

    @staticmethod
    def forward(ctx, f, C, const, K, orientation):
        lse, z, r = _feature_log_sum_exp(f, C, const, K, orientation)
        ctx.save_for_backward(z, r, C)
        ctx.orientation, ctx.f_shape = orientation, f.shape
        return lse

    @staticmethod
    def backward(ctx, g):
        z, r, C = ctx.saved_tensors
        w = r * g.unsqueeze(-1)  # (..., N, K)
        d_out = -(w.unsqueeze(-1) * z).flatten(-2)
        if ctx.orientation:
            d_out = torch.cat((d_out, w), dim=-1)
        d_f = d_out @ C.transpose(-1, -2)
        return d_f.sum_to_size(ctx.f_shape), None, None, None, None


def align_to_mixture(
    model: nn.Module,
    p: Tensor,
    q: Tensor,
    mask: Tensor | None = None,
    target_centroid: Tensor | None = None,
    aligner: ObjectAligner | None = None,
) -> Alignment:
    """Align grasps to a batched ``PoseMixture`` (its density is Eq. 5.1's ``p(. | M1)``).

    Args:
        model: PoseMixture whose batch shape broadcasts against ``(...)``.
        p: (..., N, 3), q: (..., N, 4) grasps of object 2; mask (..., N) optional.
        target_centroid: optional (..., 3) centroid of object 1's samples.
        aligner: the search to run; default ``ObjectAligner()``.
    Returns:
        Alignment with batch shape ``(...)``.
    """
    aligner = aligner or ObjectAligner()
    return aligner(mixture_log_prob_fn(model), p, q, mask=mask, target_centroid=target_centroid)


def stack_mixtures(models: list) -> nn.Module:
    """Stack PoseMixtures of different K into one batch, padding with log weight -inf.

    Args:
        models: PoseMixture modules (batch shape (), K_b components) or their
            ``state_dict()``s.
    Returns:
        PoseMixture with batch shape (B,) and K = max K_b; a padded component
        has log weight -inf and harmless finite parameters (identity Cholesky
        factor, zero offset, kappa 0), so it contributes exp(-inf) = 0.
    """
    from ..mixtures import PoseMixture  # the mixtures layer sits below categorize

    if not models:
        raise ValueError("models: need at least one mixture")
    mixtures = [m if isinstance(m, nn.Module) else PoseMixture.from_state_dict(m) for m in models]
    for b, m in enumerate(mixtures):
        if m.log_weights.dim() != 1:
            raise ValueError(f"models[{b}]: expected batch shape (), got {tuple(m.log_weights.shape[:-1])}")
    flags = {(bool(m.orientation), bool(m.offsets)) for m in mixtures}
    if len(flags) != 1:
        raise ValueError("models: all mixtures must agree on the orientation and offsets flags")
    K = max(m.log_weights.shape[-1] for m in mixtures)
    ref = mixtures[0].component_means
    dd = {"dtype": ref.dtype, "device": ref.device}

    def padded(m: nn.Module) -> list[Tensor]:
        pad = K - m.log_weights.shape[-1]
        fills = (
            torch.full((pad,), -math.inf, **dd),
            torch.zeros(pad, 3, **dd),
            torch.eye(3, **dd).expand(pad, 3, 3),
            torch.zeros(pad, 3, **dd),
            torch.zeros(pad, dtype=torch.bool, device=ref.device),
            torch.eye(4, 2, **dd).expand(pad, 4, 2),
            torch.zeros(pad, **dd),
        )
        own = (m.log_weights, m.component_means, m.scale_tril, m.offset, m.girdle, m.axes, m.kappa)
        return [torch.cat((a.to(f.dtype), f)) for a, f in zip(own, fills, strict=True)]

    columns = zip(*(padded(m) for m in mixtures), strict=True)
    orientation, offsets = flags.pop()
    return PoseMixture(*(torch.stack(c) for c in columns), orientation=orientation, offsets=offsets)
