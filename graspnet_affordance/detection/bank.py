"""ShapeModelBank: the learned shape models of a run, as one typed, padded record (seed §7.2).

Every per-model quantity is a tensor with the models along the first dimension, ragged ones padded
with a mask, so that matching reads a bank (or a :meth:`ShapeModelBank.select`-ion of it) directly:

=====================  ==================  ===========================================================
field                  shape               what
=====================  ==================  ===========================================================
points, orientation    (M, K, 2), (M, K)   model edgel points (box units) and orientations (mod pi)
point_mask             (M, K) bool         real points
part_pos, part_scale   (M, Q, 2), (M, Q)   PAS parts voting for the model's centre and scale
part_type, part_weight (M, Q) long, (M, Q) codebook type and repeatability of each part
part_mask              (M, Q) bool         real parts
deformation_mean       (M, 6 + 2K)         TPS parameters ``[affine (6), warp (K, 2)]``, padded points' 0
deformation_basis      (M, 6 + 2K, D)      their subspace (columns beyond ``deformation_rank`` are 0)
deformation_rank       (M,) long           columns of each model's basis
region                 (M, 4)              mean grasp-region box in the model frame
box_diagonal           (M,)                mean training window diagonal, pixels
energy, mean_energy    (M, F), (M,)        matching energy per training fragment (NaN padded), its mean
threshold, kappa       (M,), (M,)          step II's t* and its criterion (NaN before step II)
kept_energy, kept      (M,) bool           passed step I; passed both steps
hand_q, hand_mask      (M, S, 4), (M, S)   camera-frame hand orientations of the training samples
girdle                 (M,) bool           rotationally symmetric (girdle) grasp type
=====================  ==================  ===========================================================

and per model ``group`` (``category/grasp type``), ``category``, ``cluster`` (aspect) and ``rows``
(training samples); per category a PAS codebook (``codebooks``: (T, 6) types). The bank also records
how its images were turned into PAS (``pas``, ``shadow_model``) and the detection settings its
thresholds were chosen under (``detection``), so that a proposer built from it sees test images
as the filters saw the validation images.
"""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from torch import Tensor

from graspnet_affordance.detection.config import DetectionConfig, PASConfig
from graspnet_affordance.detection.windows import WindowClassifiers
from graspnet_affordance.io import atomic_torch_save
from graspnet_affordance.vision.codebook import CODEBOOK_THRESHOLD, PASCodebook
from graspnet_affordance.vision.contact import ColourModel
from graspnet_affordance.vision.shape_model import ShapeModel

__all__ = ["ShapeModelBank", "BANK_FORMAT"]

BANK_FORMAT = "graspnet_affordance.ShapeModelBank/1"
# Detection settings a bank saved before they were fields holds their value of that time, not today's default
# (the rule its thresholds were chosen under): the region box's size factor was limited to [0.5, 2].
_BEFORE_FIELDS = {"max_box_scale": 2.0}

# Per-model tensors, and the padded dimension of each one that select() trims: (dimension, what sets it).
_PADDED = {
    "points": {1: "K"}, "orientation": {1: "K"}, "point_mask": {1: "K"},
    "part_pos": {1: "Q"}, "part_scale": {1: "Q"}, "part_type": {1: "Q"}, "part_weight": {1: "Q"}, "part_mask": {1: "Q"},
    "deformation_mean": {1: "P"}, "deformation_basis": {1: "P", 2: "D"}, "deformation_rank": {},
    "region": {}, "box_diagonal": {}, "energy": {1: "F"}, "mean_energy": {}, "threshold": {}, "kappa": {},
    "kept_energy": {}, "kept": {}, "hand_q": {1: "S"}, "hand_mask": {1: "S"}, "girdle": {},
}
_LISTS = ("group", "category", "cluster", "rows")
_FLOAT, _BOOL, _LONG = torch.Tensor.is_floating_point, lambda x: x.dtype == torch.bool, lambda x: x.dtype == torch.long
_KIND_NAMES = {_FLOAT: "floating", _BOOL: "bool", _LONG: "long"}
# Every per-model tensor's dimensions (M models, K points, Q parts, P = 6 + 2K parameters, D basis columns,
# F fragments, S training samples) and kind.
_SHAPES = {
    "points": (("M", "K", "2"), _FLOAT), "orientation": (("M", "K"), _FLOAT), "point_mask": (("M", "K"), _BOOL),
    "part_pos": (("M", "Q", "2"), _FLOAT), "part_scale": (("M", "Q"), _FLOAT), "part_type": (("M", "Q"), _LONG),
    "part_weight": (("M", "Q"), _FLOAT), "part_mask": (("M", "Q"), _BOOL),
    "deformation_mean": (("M", "P"), _FLOAT), "deformation_basis": (("M", "P", "D"), _FLOAT),
    "deformation_rank": (("M",), _LONG), "region": (("M", "4"), _FLOAT), "box_diagonal": (("M",), _FLOAT),
    "energy": (("M", "F"), _FLOAT), "mean_energy": (("M",), _FLOAT), "threshold": (("M",), _FLOAT),
    "kappa": (("M",), _FLOAT), "kept_energy": (("M",), _BOOL), "kept": (("M",), _BOOL),
    "hand_q": (("M", "S", "4"), _FLOAT), "hand_mask": (("M", "S"), _BOOL), "girdle": (("M",), _BOOL),
}


def _pad(seqs: list[Tensor], dtype: torch.dtype, fill: float = 0.0, tail: tuple = ()) -> tuple[Tensor, Tensor]:
    """Ragged (n_i, *tail) -> (M, max n, *tail) and mask (M, max n); ``tail`` gives the shape when M = 0."""
    n = max([len(s) for s in seqs] + [0])
    tail = seqs[0].shape[1:] if seqs else tail
    out = torch.full((len(seqs), n, *tail), fill, dtype=dtype)
    mask = torch.zeros(len(seqs), n, dtype=torch.bool)
    for i, s in enumerate(seqs):  # copying ragged records once into the padded layout
        out[i, : len(s)] = s.to(dtype)
        mask[i, : len(s)] = True
    return out, mask


@dataclass(frozen=True)
class ShapeModelBank:
    """M shape models as padded tensors; see the module docstring for every field's shape."""

    points: Tensor
    orientation: Tensor
    point_mask: Tensor
    part_pos: Tensor
    part_scale: Tensor
    part_type: Tensor
    part_weight: Tensor
    part_mask: Tensor
    deformation_mean: Tensor
    deformation_basis: Tensor
    deformation_rank: Tensor
    region: Tensor
    box_diagonal: Tensor
    energy: Tensor
    mean_energy: Tensor
    threshold: Tensor
    kappa: Tensor
    kept_energy: Tensor
    kept: Tensor
    hand_q: Tensor
    hand_mask: Tensor
    girdle: Tensor
    group: tuple[str, ...]
    category: tuple[str, ...]
    cluster: tuple[int, ...]
    rows: tuple[tuple[int, ...], ...]
    codebooks: dict[str, Tensor]
    codebook_threshold: float
    pas: PASConfig = field(default_factory=PASConfig)
    shadow_model: dict | None = None
    detection: DetectionConfig = field(default_factory=DetectionConfig)
    image_size: tuple[int, int] | None = None  # (width, height) of the training images
    windows: WindowClassifiers | None = None  # sliding-window classifiers (detection.hypotheses=window)

    def __post_init__(self) -> None:
        M = len(self.group)
        if self.windows is not None and len(self.windows) != M:
            raise ValueError(f"ShapeModelBank.windows: {len(self.windows)} classifiers for {M} models")
        for name in _LISTS:
            if not isinstance(getattr(self, name), tuple) or len(getattr(self, name)) != M:
                raise ValueError(f"ShapeModelBank.{name}: not {M} entries (one per model)")
        size: dict = {"M": M}
        for name, (dims, kind) in _SHAPES.items():
            x = getattr(self, name)
            if not torch.is_tensor(x) or x.dim() != len(dims) or not kind(x):
                raise ValueError(f"ShapeModelBank.{name}: expected a {len(dims)}-d {_KIND_NAMES[kind]} tensor "
                                 f"({', '.join(dims)}), got {tuple(x.shape) if torch.is_tensor(x) else type(x)}")
            for d, n in zip(dims, x.shape, strict=True):
                if d.isdigit():
                    want = int(d)
                elif d == "P":  # points come first: K is known
                    want = 6 + 2 * size["K"]
                else:
                    want = size.setdefault(d, n)
                if n != want:
                    raise ValueError(f"ShapeModelBank.{name}: shape {tuple(x.shape)} does not fit the other fields "
                                     f"({d} = {want})")
        if any(not torch.is_tensor(t) or t.dim() != 2 or t.shape[1] != 6 for t in self.codebooks.values()):
            raise ValueError("ShapeModelBank.codebooks: expected (T, 6) type tensors per category")
        missing = sorted(set(self.category) - set(self.codebooks))
        if missing:
            raise ValueError(f"ShapeModelBank: no codebook for categories {missing}")

    # --- construction -------------------------------------------------------------------------------------
    @classmethod
    def from_models(cls, models: list[ShapeModel], group: list[str], cluster: list[int], rows: list[list[int]],
                    hand_q: list[Tensor], girdle: list[bool], codebooks: dict[str, PASCodebook],
                    dtype: torch.dtype = torch.float64, **settings) -> ShapeModelBank:
        """A bank from learned models and what each was learned from.

        Args:
            models: M :class:`~graspnet_affordance.vision.shape_model.ShapeModel`.
            group: M ``category/grasp type``; cluster: M aspect clusters; rows: M lists of training samples.
            hand_q: M (S_i, 4) camera-frame hand orientations of the training samples.
            girdle: M rotationally symmetric flags; codebooks: per category.
            settings: ``pas``, ``shadow_model``, ``detection``, ``image_size`` (see the fields).
        Thresholds start NaN and the filter flags True (:meth:`with_filters` sets them).
        """
        M = len(models)
        if not all(len(x) == M for x in (group, cluster, rows, hand_q, girdle)):
            raise ValueError("from_models: one group, cluster, rows, hand_q and girdle entry per model")
        pts, pmask = _pad([m.points for m in models], dtype, tail=(2,))
        ori, _ = _pad([m.orientation for m in models], dtype)
        ppos, qmask = _pad([m.part_pos for m in models], dtype, tail=(2,))
        K = pts.shape[1]
        rank = torch.tensor([m.deformation_basis.shape[1] for m in models], dtype=torch.long)
        dmean = torch.zeros(M, 6 + 2 * K, dtype=dtype)
        dbasis = torch.zeros(M, 6 + 2 * K, int(rank.max()) if M else 0, dtype=dtype)
        for i, m in enumerate(models):  # [affine, warp]: a model's 6 + 2k parameters lead, padding follows
            n = 6 + 2 * len(m.points)
            dmean[i, :n] = m.deformation_mean.to(dtype)
            dbasis[i, :n, : m.deformation_basis.shape[1]] = m.deformation_basis.to(dtype)
        energy, _ = _pad([m.energy for m in models], dtype, float("nan"))
        q, qm = _pad(list(hand_q), torch.float64, tail=(4,))
        vec = lambda xs, dt=dtype: torch.tensor(xs, dtype=dt)  # noqa: E731
        ones = torch.ones(M, dtype=torch.bool)
        return cls(
            points=pts, orientation=ori, point_mask=pmask, part_pos=ppos,
            part_scale=_pad([m.part_scale for m in models], dtype, 1.0)[0],  # padded parts: scale 1, weight 0
            part_type=_pad([m.part_type for m in models], torch.long)[0],
            part_weight=_pad([m.part_weight for m in models], dtype)[0], part_mask=qmask,
            deformation_mean=dmean, deformation_basis=dbasis, deformation_rank=rank,
            region=torch.stack([m.region.to(dtype) for m in models]) if M else torch.zeros(0, 4, dtype=dtype),
            box_diagonal=vec([m.box_diagonal for m in models]), energy=energy,
            mean_energy=vec([m.mean_energy for m in models]), threshold=torch.full((M,), float("nan"), dtype=dtype),
            kappa=torch.full((M,), float("nan"), dtype=dtype), kept_energy=ones, kept=ones.clone(), hand_q=q,
            hand_mask=qm, girdle=vec(list(girdle), torch.bool), group=tuple(group),
            category=tuple(g.partition("/")[0] for g in group), cluster=tuple(int(c) for c in cluster),
            rows=tuple(tuple(int(r) for r in rs) for rs in rows),
            codebooks={c: b.types for c, b in codebooks.items()},
            codebook_threshold=float(next(iter(codebooks.values())).threshold) if codebooks else CODEBOOK_THRESHOLD,
            **settings)

    def with_filters(self, kept_energy: Tensor, threshold: Tensor, kappa: Tensor, kept: Tensor) -> ShapeModelBank:
        """The bank with step I's and step II's results, each (M,)."""
        dt = self.threshold.dtype
        return dataclasses.replace(self, kept_energy=kept_energy.bool(), threshold=threshold.to(dt),
                                   kappa=kappa.to(dt), kept=kept.bool())

    def with_windows(self, windows: WindowClassifiers | None) -> ShapeModelBank:
        """The bank with sliding-window classifiers, one per model."""
        return dataclasses.replace(self, windows=windows)

    # --- access --------------------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.group)

    @property
    def categories(self) -> list[str]:
        """The categories with models, sorted."""
        return sorted(set(self.category))

    def codebook(self, category: str) -> PASCodebook:
        """The PAS codebook of ``category``."""
        if category not in self.codebooks:
            raise KeyError(f"no codebook for category {category!r}; the bank has {sorted(self.codebooks)}")
        t = self.codebooks[category]
        zero = torch.zeros(len(t), dtype=torch.long)
        return PASCodebook(t, zero, zero.clone(), self.codebook_threshold)

    def colour_shadow(self) -> ColourModel | None:
        """The shadow colour model test images are suppressed with (None without one, or when off)."""
        if not self.pas.suppress_shadow or not self.shadow_model:
            return None
        return ColourModel.from_dict(self.shadow_model)

    def select(self, index: Tensor | list[int] | None = None, *, category: str | None = None,
               kept: bool | None = None) -> ShapeModelBank:
        """A sub-bank, models in their order here, padding trimmed to its widest member.

        Args:
            index: (M',) model indices or an (M,) bool mask (default all).
            category: only this category's models; kept: only models that passed both filters (True) or not.
        """
        dev = self.device
        if index is None:
            idx = torch.arange(len(self), device=dev)
        else:
            index = torch.as_tensor(index, device=dev)
            if index.dtype == torch.bool:
                if index.shape != (len(self),):
                    raise ValueError(f"select: a mask needs shape ({len(self)},), got {tuple(index.shape)}")
                idx = torch.nonzero(index).flatten()
            else:
                idx = index.long().reshape(-1)
        keep = torch.ones(len(idx), dtype=torch.bool, device=dev)
        if category is not None:
            keep &= torch.tensor([self.category[i] == category for i in idx.tolist()], dtype=torch.bool, device=dev)
        if kept is not None:
            keep &= self.kept[idx] if kept else ~self.kept[idx]
        idx = idx[keep]
        return self._take(idx)

    def _take(self, idx: Tensor) -> ShapeModelBank:
        il = idx.tolist()
        width = {"K": self.point_mask[idx].sum(1), "Q": self.part_mask[idx].sum(1), "D": self.deformation_rank[idx],
                 "S": self.hand_mask[idx].sum(1), "F": torch.isfinite(self.energy[idx]).sum(1)}
        size = {k: int(v.max()) if len(v) else 0 for k, v in width.items()}
        size["P"] = 6 + 2 * size["K"]
        out = {}
        for name, dims in _PADDED.items():
            x = getattr(self, name)[idx]
            for dim, key in dims.items():
                x = x.narrow(dim, 0, size[key])
            out[name] = x
        lists = {name: tuple(getattr(self, name)[i] for i in il) for name in _LISTS}
        books = {c: t for c, t in self.codebooks.items() if c in set(lists["category"])}
        windows = None if self.windows is None else self.windows.take(idx)
        return dataclasses.replace(self, **out, **lists, codebooks=books, windows=windows)

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> ShapeModelBank:
        """The bank on ``device``; ``dtype`` converts its floating tensors except the hand orientations."""
        def move(name, x):
            if dtype is not None and x.is_floating_point() and name not in ("hand_q",):
                x = x.to(dtype)
            return x.to(device) if device is not None else x

        out = {name: move(name, getattr(self, name)) for name in _PADDED}
        books = {c: move("codebooks", t) for c, t in self.codebooks.items()}
        windows = None if self.windows is None else self.windows.to(device, dtype)
        return dataclasses.replace(self, **out, codebooks=books, windows=windows)

    @property
    def device(self) -> torch.device:
        return self.points.device

    # --- files ---------------------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Plain tensors, lists, numbers and strings (loadable with ``torch.load(weights_only=True)``)."""
        return {"format": BANK_FORMAT, **{name: getattr(self, name).cpu() for name in _PADDED},
                **{name: [list(r) for r in self.rows] if name == "rows" else list(getattr(self, name))
                   for name in _LISTS},
                "codebooks": {c: t.cpu() for c, t in self.codebooks.items()},
                "codebook_threshold": self.codebook_threshold, "pas": asdict(self.pas),
                "shadow_model": self.shadow_model, "detection": asdict(self.detection),
                "image_size": None if self.image_size is None else list(self.image_size),
                "windows": None if self.windows is None else self.windows.state_dict()}

    @classmethod
    def from_state_dict(cls, state: dict, source: str = "state") -> ShapeModelBank:
        """The inverse of :meth:`state_dict`; ``ValueError`` naming ``source`` on anything else."""
        if not isinstance(state, dict) or state.get("format") != BANK_FORMAT:
            found = state.get("format") if isinstance(state, dict) else type(state).__name__
            raise ValueError(f"{source}: not a shape-model bank (format {found!r}, expected {BANK_FORMAT!r})")
        try:
            return cls(**{name: state[name] for name in _PADDED}, group=tuple(state["group"]),
                       category=tuple(state["category"]), cluster=tuple(int(c) for c in state["cluster"]),
                       rows=tuple(tuple(int(r) for r in rs) for rs in state["rows"]),
                       codebooks=dict(state["codebooks"]), codebook_threshold=float(state["codebook_threshold"]),
                       pas=PASConfig(**state["pas"]), shadow_model=state["shadow_model"],
                       detection=DetectionConfig(**{**_BEFORE_FIELDS, **state["detection"]}),
                       image_size=None if state.get("image_size") is None else tuple(state["image_size"]),
                       windows=None if state.get("windows") is None
                       else WindowClassifiers.from_state_dict(state["windows"]))
        except (KeyError, TypeError, AttributeError) as err:
            raise ValueError(f"{source}: a damaged shape-model bank ({type(err).__name__}: {err})") from err
        except ValueError as err:
            raise ValueError(f"{source}: {err}") from err

    def save(self, path: str | Path) -> Path:
        """Write the bank atomically (temporary file, rename)."""
        return atomic_torch_save(path, self.state_dict())

    @classmethod
    def load(cls, path: str | Path, map_location: str | torch.device | None = None) -> ShapeModelBank:
        """Read a bank written by :meth:`save` (``weights_only=True``: no code is unpickled)."""
        path = Path(path)
        try:
            state = torch.load(path, map_location=map_location, weights_only=True)
        except FileNotFoundError:
            raise
        except Exception as err:  # truncated, foreign or not a torch file at all
            raise ValueError(f"{path}: not a readable shape-model bank ({type(err).__name__})") from err
        return cls.from_state_dict(state, str(path))
