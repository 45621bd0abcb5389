r"""``PoseMixture``: the grasp affordance model of one object (seed §5.1).

Each component (a proto-grasp) is a 3-D Gaussian on the grasp centre times an
antipodally symmetric orientation law (Dimroth-Watson or girdle, a flag per
component). After Palmer and Fagg (2009) the Gaussian is not on the wrist
sensor position ``p`` but on the grasp centre ``p + R(q) o_k``, with ``o_k`` a
per-component offset in the hand frame: the wrist positions of a grasp that
turns about an axis lie on a circle, their centres on one point (Fig. 6.1).

Density convention: orientation densities w.r.t. the normalised uniform
measure on S³ (uniform density 1); positions in metres with an ordinary
Gaussian density in m⁻³. So ``log_prob`` is in log(m⁻³) and comparable
across objects.

A ``PoseMixture`` is both an ``nn.Module`` (buffers move with ``.to()``, persist
with ``state_dict()``) and a ``torch.distributions.Distribution`` with
``event_shape (7,)``: a pose is ``x = [p, q]``, the wrist position and the unit
quaternion concatenated. ``log_prob(x)`` and ``sample(sample_shape)`` follow the
``Distribution`` conventions; ``pose_log_prob(p, q)`` and ``sample_poses(n)`` are
the two-tensor forms with the samples on the second-last dimension. Its tensors
are buffers; :class:`TrainablePoseMixture` holds them as unconstrained
``nn.Parameter``\ s for fine-tuning or for use as a learned prior.
"""

from __future__ import annotations

import math
import warnings

import torch
from torch import Tensor, nn
from torch.distributions import Distribution, constraints, transform_to

from ..geometry import quat_to_matrix
from .constraints import orthonormal_columns, pose
from .orientation import axial_log_normalizer, axial_mean, axial_second_moment, sample_axial

__all__ = ["PoseMixture", "TrainablePoseMixture"]

_LOG_2PI = math.log(2.0 * math.pi)
# Free parameters per component: mean 3, covariance 6, offset 3, Watson axis
# (a unit 4-vector up to sign) 3 + κ, girdle plane (Grassmannian G(2, 4)) 4 + κ.
_GAUSS, _OFFSET, _WATSON, _GIRDLE = 9, 3, 4, 5
_BUFFERS = ("log_weights", "mean", "scale_tril", "offset", "girdle", "axes", "kappa")


def _buffer_view(name: str, doc: str) -> property:
    """A class-level read view of buffer ``name``: ``Distribution.__init__`` looks its ``arg_constraints`` up on
    the class. Assignment still goes to the buffer (``nn.Module.__setattr__`` handles names in ``_buffers``)."""
    return property(lambda self: self._buffers[name], doc=doc)


def _expected_rotation(second_moment: Tensor) -> Tensor:
    """(..., 4, 4) ``E[q qᵀ]`` (trace 1) -> (..., 3, 3) ``E[R(q)]``: ``R(q)`` (``geometry.quat_to_matrix``) is a
    quadratic form in q, so its mean is the same form in the second moments."""
    M = second_moment
    w, x, y, z = 0, 1, 2, 3
    rows = (
        1 - 2 * (M[..., y, y] + M[..., z, z]), 2 * (M[..., x, y] - M[..., w, z]), 2 * (M[..., x, z] + M[..., w, y]),
        2 * (M[..., x, y] + M[..., w, z]), 1 - 2 * (M[..., x, x] + M[..., z, z]), 2 * (M[..., y, z] - M[..., w, x]),
        2 * (M[..., x, z] - M[..., w, y]), 2 * (M[..., y, z] + M[..., w, x]), 1 - 2 * (M[..., x, x] + M[..., y, y]),
    )  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(M.shape[:-2] + (3, 3))


class PoseMixture(nn.Module, Distribution):
    """Mixture of (Gaussian on the grasp centre) x (Watson or girdle orientation).

    As a ``Distribution``: ``batch_shape (...)``, ``event_shape (7,)`` (position [m] then the unit
    quaternion (w, x, y, z)); not reparameterisable (the component is discrete). ``support`` is
    ``constraints.pose`` (position real, quaternion of unit norm within 64 float32 eps); with
    ``validate_args`` the tensors' shapes and ``arg_constraints`` are checked at construction and
    values in ``log_prob`` (ValueError). Values and mixture are evaluated in their promoted dtype
    (a float32 value on a float64 mixture is promoted). ``mean`` is the (..., 7) mean pose (see
    there); the components' centre means are ``component_means``.

    Buffers, with a common leading batch shape ``(...)`` and ``K`` components (``state_dict`` keys in
    brackets where they differ):
        log_weights: (..., K) log mixing weights, ``-inf`` for unused / padded components.
        component_means ["mean"]: (..., K, 3) grasp-centre means [m].
        scale_tril: (..., K, 3, 3) lower Cholesky factors of the centre covariances [m].
        offset: (..., K, 3) grasp centre in the hand frame, relative to the wrist sensor [m].
        girdle: (..., K) bool, True for a girdle, False for Dimroth-Watson.
        axes: (..., K, 4, 2) orthonormal axes (Watson uses ``axes[..., 0]``).
        kappa: (..., K) concentrations ≥ 0.

    Flags (kept in the state dict as extra state): ``orientation`` (False: the
    orientation factor is the uniform density 1 and is not counted in the
    parameters) and ``offsets`` (False: offsets are fixed at 0, not counted).
    """

    arg_constraints = {
        "log_weights": constraints.real,
        "component_means": constraints.real_vector,
        "scale_tril": constraints.lower_cholesky,
        "offset": constraints.real_vector,
        "girdle": constraints.boolean,
        "axes": orthonormal_columns,
        "kappa": constraints.nonnegative,
    }
    support = pose  # R³ x S³ within R⁷
    has_rsample = False

    log_weights = _buffer_view("log_weights", "(..., K) log mixing weights (``-inf``: unused).")
    component_means = _buffer_view("mean", "(..., K, 3) the components' grasp-centre means [m] (buffer ``mean``).")
    scale_tril = _buffer_view("scale_tril", "(..., K, 3, 3) lower Cholesky factors of the centre covariances [m].")
    offset = _buffer_view("offset", "(..., K, 3) grasp centres in the hand frame, from the wrist sensor [m].")
    girdle = _buffer_view("girdle", "(..., K) bool family flags (True: girdle).")
    axes = _buffer_view("axes", "(..., K, 4, 2) orthonormal orientation axes.")
    kappa = _buffer_view("kappa", "(..., K) concentrations ≥ 0.")

    def __init__(
        self,
        log_weights: Tensor,
        mean: Tensor,
        scale_tril: Tensor,
        offset: Tensor | None = None,
        girdle: Tensor | None = None,
        axes: Tensor | None = None,
        kappa: Tensor | None = None,
        *,
        orientation: bool = True,
        offsets: bool = True,
        validate_args: bool | None = None,
        validate: bool | None = None,
    ):
        """``mean`` is the (..., K, 3) component centre means (``component_means``). ``validate_args`` as
        ``torch.distributions`` (None: torch's default); ``validate`` is its deprecated former name."""
        if validate is not None:
            warnings.warn("PoseMixture(validate=...) is deprecated; use validate_args=...", DeprecationWarning,
                          stacklevel=2)  # fmt: skip
            validate_args = validate if validate_args is None else validate_args
        checking = Distribution._validate_args if validate_args is None else validate_args
        nn.Module.__init__(self)
        K = log_weights.shape[-1:]
        batch = log_weights.shape[:-1]
        dd = {"dtype": mean.dtype, "device": mean.device}
        if offset is None:
            offset = torch.zeros(batch + K + (3,), **dd)
        if girdle is None:
            girdle = torch.zeros(batch + K, dtype=torch.bool, device=mean.device)
        if axes is None:
            axes = torch.eye(4, 2, **dd).expand(batch + K + (4, 2)).clone()
        if kappa is None:
            kappa = torch.zeros(batch + K, **dd)
        if checking:
            expect = {
                "mean": (mean, batch + K + (3,)),
                "scale_tril": (scale_tril, batch + K + (3, 3)),
                "offset": (offset, batch + K + (3,)),
                "girdle": (girdle, batch + K),
                "axes": (axes, batch + K + (4, 2)),
                "kappa": (kappa, batch + K),
            }
            for name, (x, shape) in expect.items():
                if tuple(x.shape) != tuple(shape):
                    raise ValueError(f"{name}: expected shape {tuple(shape)} (from log_weights), got {tuple(x.shape)}")
        # Buffers go into _buffers directly: register_buffer refuses names the class defines (the views above).
        values = (log_weights, mean, scale_tril, offset, girdle.to(torch.bool), axes, kappa)
        for name, value in zip(_BUFFERS, values):
            self._buffers[name] = value
        self.orientation = orientation
        self.offsets = offsets
        Distribution.__init__(self, batch, torch.Size([7]), validate_args=validate_args)

    def _fields(self) -> list[Tensor]:
        """The buffers in constructor order (``_BUFFERS``)."""
        return [self._buffers[n] for n in _BUFFERS]

    @classmethod
    def _unchecked(cls, *fields: Tensor, orientation: bool, offsets: bool, validate_args: bool | None = None):
        """A mixture of tensors known to be valid, built without the construction checks; ``validate_args``
        is the setting its ``log_prob`` follows (None: torch's default, as for a mixture built without it)."""
        new = cls(*fields, orientation=orientation, offsets=offsets, validate_args=False)
        if validate_args is None:
            del new.__dict__["_validate_args"]  # back to the class attribute: torch's default
        else:
            new._validate_args = validate_args
        return new

    def _derived(self, fields: list[Tensor]) -> PoseMixture:
        """A mixture of ``fields`` with these flags and validation setting (its arguments are not rechecked)."""
        return PoseMixture._unchecked(*fields, orientation=self.orientation, offsets=self.offsets,
                                      validate_args=self.__dict__.get("_validate_args"))  # fmt: skip

    @property
    def mean(self) -> Tensor:
        """(..., 7) the mean pose ``[E[p], axial mean of q]`` of the mixture's law (the one ``sample`` draws from,
        weights ``softmax(log_weights)``).

        Position: the wrist position is ``p = c − R(q) o_k`` with the centre ``c ~ N(μ_k, Σ_k)``, so
        ``E[p] = Σ_k π_k (μ_k − E_k[R(q)] o_k)`` (``E_k[R]`` in closed form from ``E_k[q qᵀ]``); without
        offsets, the weighted mean of the component means. Quaternion: ``E[q] = 0`` by the antipodal
        symmetry, so the mean orientation is the axial mean, the principal eigenvector of the mixture's
        second-moment matrix ``Σ_k π_k E_k[q qᵀ]`` (closed form, ``orientation.axial_second_moment``), with
        ``orientation.canonical_sign``; NaN where that eigenvalue is not simple (a single girdle, uniform
        orientations: ``orientation=False``). Differentiable w.r.t. the buffers.
        """
        live = self.active()
        w = torch.softmax(self.log_weights, dim=-1)
        dt = self.log_weights.dtype
        if self.orientation:
            moments = axial_second_moment(self.axes, self.kappa, self.girdle)  # (..., K, 4, 4)
        else:
            eye = torch.eye(4, dtype=dt, device=self.log_weights.device)
            moments = (0.25 * eye).expand(self.log_weights.shape + (4, 4))
        moments = torch.where(live[..., None, None], moments, torch.zeros_like(moments))
        q = axial_mean((w[..., None, None] * moments).sum(-3))
        wrist = self.component_means
        if self.offsets:
            wrist = wrist - (_expected_rotation(moments) @ self.offset[..., None])[..., 0]
        wrist = torch.where(live[..., None], wrist, torch.zeros_like(wrist))
        return torch.cat(((w[..., None] * wrist).sum(-2), q), -1)

    # --- persistence -----------------------------------------------------------------
    def get_extra_state(self) -> dict:
        return {"orientation": bool(self.orientation), "offsets": bool(self.offsets)}

    def set_extra_state(self, state: dict) -> None:
        self.orientation = bool(state["orientation"])
        self.offsets = bool(state["offsets"])

    @classmethod
    def from_state_dict(cls, state: dict) -> PoseMixture:
        """Rebuild a mixture of any shape from ``state_dict()`` (e.g. after ``torch.load(weights_only=True)``)."""
        extra = state.get("_extra_state", {"orientation": True, "offsets": True})
        return cls(*(state[n] for n in _BUFFERS), orientation=extra["orientation"], offsets=extra["offsets"])

    # --- shapes ---------------------------------------------------------------------
    @property
    def batch_shape(self) -> torch.Size:
        return self.log_weights.shape[:-1]

    @property
    def event_shape(self) -> torch.Size:
        return torch.Size([7])

    def expand(self, batch_shape, _instance=None) -> PoseMixture:
        """The mixture broadcast to ``batch_shape`` (views of the buffers, as ``Distribution.expand``)."""
        batch = torch.Size(batch_shape)
        return self._derived([x.expand(batch + x.shape[len(self.batch_shape):]) for x in self._fields()])

    @property
    def num_components(self) -> int:
        """K, padded components included."""
        return self.log_weights.shape[-1]

    def active(self) -> Tensor:
        """(..., K) bool, components with a finite log weight."""
        return torch.isfinite(self.log_weights)

    def select(self, index) -> PoseMixture:
        """Index into the batch dimensions (``index`` as for ``log_weights[index]``)."""
        return self._derived([x[index] for x in self._fields()])

    def cast(self, dtype: torch.dtype) -> PoseMixture:
        """A copy with floating buffers in ``dtype`` (unlike ``nn.Module.to``, ``self`` is untouched)."""
        return self._derived([x if x.dtype == torch.bool else x.to(dtype) for x in self._fields()])

    def detach(self) -> PoseMixture:
        """A copy whose tensors are detached from any autograd graph (e.g. from :class:`TrainablePoseMixture`)."""
        return self._derived([x.detach() for x in self._fields()])

    def compact(self) -> PoseMixture:
        """Drop the inactive components of a mixture with batch shape ()."""
        if self.log_weights.dim() != 1:
            raise ValueError("compact: only for a mixture with batch shape ()")
        keep = self.active()
        return self._derived([x[keep] for x in self._fields()])

    # --- densities ------------------------------------------------------------------
    def _check_points(self, p: Tensor, q: Tensor) -> None:
        if p.shape[-1:] != (3,) or p.dim() < 2:
            raise ValueError(f"p: expected shape (..., N, 3), got {tuple(p.shape)}")
        if q.shape[-1:] != (4,) or q.dim() < 2:
            raise ValueError(f"q: expected shape (..., N, 4), got {tuple(q.shape)}")
        if p.shape[-2] != q.shape[-2]:
            raise ValueError(f"p and q: sample counts differ ({p.shape[-2]} vs {q.shape[-2]})")

    def component_log_prob(self, p: Tensor, q: Tensor) -> Tensor:
        """Per-component log densities ``log f_k(p, q)`` (without the weights).

        Args:
            p: (..., N, 3) wrist-sensor positions [m].
            q: (..., N, 4) unit hand orientations (w, x, y, z); q and −q alike.
        Returns:
            (..., N, K) log densities [log m⁻³], batch dims broadcast against the mixture's, in the promoted
            dtype of p, q and the mixture.
        """
        self._check_points(p, q)
        dt = torch.promote_types(torch.promote_types(p.dtype, q.dtype), self.log_weights.dtype)
        p, q = p.to(dt), q.to(dt)
        mean, tril, offset = self.component_means.to(dt), self.scale_tril.to(dt), self.offset.to(dt)
        R = quat_to_matrix(q)  # (..., N, 3, 3)
        centre = p[..., :, None, :]
        if self.offsets:
            centre = centre + (R[..., :, None, :, :] @ offset[..., None, :, :, None])[..., 0]  # (..., N, K, 3)
        d = centre - mean[..., None, :, :]
        L = tril[..., None, :, :, :]
        L, d = torch.broadcast_tensors(L, d[..., None])
        z = torch.linalg.solve_triangular(L, d, upper=False)[..., 0]
        log_det = torch.log(tril.diagonal(dim1=-2, dim2=-1)).sum(-1)[..., None, :]
        out = -0.5 * (z * z).sum(-1) - log_det - 1.5 * _LOG_2PI
        if self.orientation:
            axes, kappa = self.axes.to(dt), self.kappa.to(dt)
            dots = (q[..., :, None, None, :] @ axes[..., None, :, :, :])[..., 0, :]  # (..., N, K, 2)
            s = dots[..., 0] ** 2 + self.girdle[..., None, :] * dots[..., 1] ** 2
            log_c = axial_log_normalizer(kappa, self.girdle)[..., None, :]
            out = out + kappa[..., None, :] * s - log_c
        return out

    def log_joint(self, p: Tensor, q: Tensor) -> Tensor:
        """(..., N, K) ``log π_k + log f_k(p, q)`` (see ``component_log_prob``)."""
        return self.log_weights[..., None, :] + self.component_log_prob(p, q)

    def pose_log_prob(self, p: Tensor, q: Tensor) -> Tensor:
        """Mixture log density of wrist poses, differentiable w.r.t. ``p``, ``q`` and the buffers.

        Args:
            p: (..., N, 3) positions [m]; q: (..., N, 4) unit quaternions.
        Returns:
            (..., N) log densities [log m⁻³].
        """
        return torch.logsumexp(self.log_joint(p, q), dim=-1)

    def log_prob(self, value: Tensor, *rest) -> Tensor:
        """``Distribution.log_prob``: log density of poses ``value = [p, q]``.

        Args:
            value: (*sample_shape, *batch_shape, 7) (batch dims may broadcast); with ``validate_args``,
                ValueError unless the quaternions have unit norm (``constraints.pose``).
        Returns:
            (*sample_shape, *batch_shape) log densities [log m⁻³], differentiable, in the promoted dtype.
        """
        if rest:
            raise TypeError("PoseMixture.log_prob takes one tensor [p, q] of shape (..., 7); "
                            "pose_log_prob(p, q) takes positions and quaternions apart")
        if value.shape[-1:] != (7,):
            raise ValueError(f"value: expected shape (..., 7) = [p, q], got {tuple(value.shape)}")
        if self._validate_args:
            self._validate_sample(value)
        batch = self.batch_shape
        shape = torch.broadcast_shapes(value.shape, batch + (7,))
        sample = shape[: len(shape) - 1 - len(batch)]
        x = value.expand(shape).reshape((-1,) + batch + (7,))  # (S, *batch, 7)
        x = x.movedim(0, -2)  # (*batch, S, 7)
        out = self.pose_log_prob(x[..., :3], x[..., 3:])  # (*batch, S)
        return out.movedim(-1, 0).reshape(sample + batch)

    def responsibilities(self, p: Tensor, q: Tensor) -> Tensor:
        """(..., N, K) posterior component probabilities (0 for inactive components)."""
        return torch.softmax(self.log_joint(p, q), dim=-1)

    # --- sampling and counting --------------------------------------------------------
    def sample(self, sample_shape=(), generator: torch.Generator | None = None) -> Tensor:
        """``Distribution.sample``: poses ``[p, q]`` of shape (*sample_shape, *batch_shape, 7), no gradient."""
        shape = torch.Size([sample_shape]) if isinstance(sample_shape, int) else torch.Size(sample_shape)
        n = shape.numel()
        p, q = self.sample_poses(n, generator)
        x = torch.cat([p, q], -1).movedim(-2, 0)  # (n, *batch, 7)
        return x.reshape(shape + self.batch_shape + (7,))

    def sample_poses(self, n: int, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """Draw ``n`` wrist poses per batch element.

        Returns:
            p: (..., n, 3) wrist positions; q: (..., n, 4) unit quaternions.
        """
        batch, K = self.batch_shape, self.num_components
        with torch.no_grad():
            w = torch.softmax(self.log_weights.reshape(-1, K), dim=-1)
            k = torch.multinomial(w, n, replacement=True, generator=generator).reshape(batch + (n,))

            def pick(x: Tensor) -> Tensor:  # (..., K, *e) -> (..., n, *e)
                extra = x.shape[len(batch) + 1 :]
                idx = k.reshape(batch + (n,) + (1,) * len(extra)).expand(batch + (n,) + extra)
                return torch.gather(x, len(batch), idx)

            dd = {"dtype": self.component_means.dtype, "device": self.component_means.device}
            if self.orientation:
                q = sample_axial(pick(self.axes), pick(self.kappa), pick(self.girdle), generator)
            else:
                g = torch.randn(batch + (n, 4), generator=generator, **dd)
                q = g / g.norm(dim=-1, keepdim=True)
            z = torch.randn(batch + (n, 3), generator=generator, **dd)
            centre = pick(self.component_means) + (pick(self.scale_tril) @ z[..., None])[..., 0]
            p = centre - (quat_to_matrix(q) @ pick(self.offset)[..., None])[..., 0]
        return p, q

    def num_parameters(self) -> Tensor:
        """(...) number ν of free parameters, counting active components only.

        Per component: mean 3 + covariance 6, offset 3 (if estimated), Watson 4 or
        girdle 5 (if orientation is modelled); plus K_active − 1 weights.
        """
        active = self.active()
        per = torch.full(active.shape, float(_GAUSS), dtype=self.log_weights.dtype, device=self.log_weights.device)
        if self.offsets:
            per = per + _OFFSET
        if self.orientation:
            per = per + torch.where(self.girdle, float(_GIRDLE), float(_WATSON)).to(per.dtype)
        n_active = active.sum(-1).to(per.dtype)
        return (per * active).sum(-1) + n_active - 1.0

    def extra_repr(self) -> str:
        return (
            f"batch_shape={tuple(self.batch_shape)}, K={self.num_components}, "
            f"orientation={self.orientation}, offsets={self.offsets}"
        )


def _unconstrained(constraint, value: Tensor) -> nn.Parameter:
    return nn.Parameter(transform_to(constraint).inv(value).detach().clone())


class TrainablePoseMixture(nn.Module):
    r"""A :class:`PoseMixture` whose parameters are ``nn.Parameter``\ s, for gradient-based fine-tuning,
    or for a learned grasp prior inside a larger model.

    The parameters are unconstrained; the mixture is rebuilt from them by ``torch.distributions``'
    bijections on each call of :meth:`mixture`: weights from logits (softmax), Cholesky factors by
    ``transform_to(constraints.lower_cholesky)``, concentrations by ``transform_to(constraints.positive)``,
    orientation axes orthonormalised by QR (the densities depend on the axes' span only). Means and
    offsets are free. The family flags (girdle or Watson), inactive components and the ``orientation``
    and ``offsets`` switches are fixed.

    Example::

        trainable = TrainablePoseMixture(fitted)          # fitted: a PoseMixture
        opt = torch.optim.Adam(trainable.parameters(), lr=1e-2)
        for _ in range(200):
            opt.zero_grad()
            loss = -trainable.mixture().log_prob(x).mean()  # x: (N, 7) poses [p, q]
            loss.backward()
            opt.step()
        tuned = trainable.mixture().detach()               # a plain PoseMixture again
    """

    def __init__(self, mixture: PoseMixture):
        super().__init__()
        active = mixture.active()
        self.register_buffer("active", active)
        self.register_buffer("girdle", mixture.girdle.clone())
        self.orientation, self.offsets = mixture.orientation, mixture.offsets
        lw = mixture.log_weights
        self.logits = nn.Parameter(torch.where(active, lw, torch.zeros_like(lw)).detach().clone())
        self.mean = nn.Parameter(mixture.component_means.detach().clone())  # the component centre means
        self.raw_scale_tril = _unconstrained(constraints.lower_cholesky, mixture.scale_tril)
        self.offset = nn.Parameter(mixture.offset.detach().clone(), requires_grad=mixture.offsets)
        self.raw_axes = nn.Parameter(mixture.axes.detach().clone(), requires_grad=mixture.orientation)
        kappa = mixture.kappa.clamp_min(torch.finfo(mixture.kappa.dtype).tiny)
        self.raw_kappa = _unconstrained(constraints.positive, kappa)
        self.raw_kappa.requires_grad_(mixture.orientation)

    def mixture(self) -> PoseMixture:
        """The current :class:`PoseMixture`, differentiable w.r.t. the parameters."""
        low = torch.full_like(self.logits, torch.finfo(self.logits.dtype).min)
        log_weights = torch.log_softmax(torch.where(self.active, self.logits, low), dim=-1)
        log_weights = torch.where(self.active, log_weights, torch.full_like(low, -torch.inf))
        axes = torch.linalg.qr(self.raw_axes).Q
        tril = transform_to(constraints.lower_cholesky)(self.raw_scale_tril)
        kappa = transform_to(constraints.positive)(self.raw_kappa)
        return PoseMixture._unchecked(log_weights, self.mean, tril, self.offset, self.girdle, axes, kappa,
                                      orientation=self.orientation, offsets=self.offsets)  # fmt: skip

    def forward(self, value: Tensor) -> Tensor:
        """``mixture().log_prob(value)``: (*sample_shape, *batch_shape, 7) -> (*sample_shape, *batch_shape)."""
        return self.mixture().log_prob(value)
