"""Parametric object categories and their demonstrated grasp types (seed Table 4.1).

Each category draws per-object shape parameters (objects in a category share a
gross shape but differ in size and proportions) and defines its grasp types in
the object's *canonical* frame: z along the object's symmetry axis (the table
normal in the frontal view), origin at the centre of the base.

A grasp type is a hand pose template. The hand frame has its origin at the
wrist sensor, +z along the approach direction (wrist towards fingers) and +x
along the thumb. Rotationally symmetric types (girdle) are demonstrated at any
angle about a symmetry axis line; unidirectional types (Watson) at one pose.
The ``(2)`` entries of Table 4.1 become two types that differ by a half turn
about the approach axis (overhand / underhand); the superscript-1 entries are
demonstrated with the object held upside down, which flips the hand relative
to the object and changes the camera aspects; superscript 2 means the object is
rotated 90 degrees in the image plane before the aspect sweep.

The geometry (``parts``) is a list of simple solids a renderer can draw:
``revolve`` (a profile of radii at heights about an axis), ``box``,
``cylinder`` and ``tube`` (a torus arc for handles and triggers).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["GraspType", "ObjectModel", "CATEGORIES", "DEFAULT_CATEGORIES", "EXTRA_CATEGORIES", "make_object"]


@dataclass
class GraspType:
    """One demonstrated grasp type of one object, in the object's canonical frame (metres)."""

    label: str
    centre: np.ndarray  # (3,) point the hand closes on
    approach: np.ndarray  # (3,) unit, hand +z
    thumb: np.ndarray  # (3,) unit, hand +x (orthogonalised against approach)
    reach: float  # wrist-to-centre distance along the approach
    symmetric: bool = False  # girdle: demonstrated at any angle about `axis`
    axis: np.ndarray | None = None  # (3,) unit symmetry axis direction
    axis_point: np.ndarray | None = None  # (3,) a point on the symmetry axis
    placement: str = "upright"  # upright | upside_down | rotated_90

    def hand_matrix(self) -> np.ndarray:
        """(3, 3) rotation of the template hand frame in the canonical frame."""
        z = self.approach / np.linalg.norm(self.approach)
        x = self.thumb - z * (self.thumb @ z)
        x /= np.linalg.norm(x)
        return np.stack([x, np.cross(z, x), z], axis=1)

    def wrist(self) -> np.ndarray:
        """(3,) template wrist-sensor position."""
        return self.centre - self.reach * self.approach / np.linalg.norm(self.approach)


@dataclass
class ObjectModel:
    category: str
    params: dict[str, float]
    parts: list[dict]
    grasp_types: list[GraspType] = field(default_factory=list)
    colours: dict[str, list[float]] = field(default_factory=dict)

    def to_yaml(self) -> dict:
        def plain(v):
            if isinstance(v, np.ndarray):
                return [float(x) for x in v.ravel()]
            if isinstance(v, (list, tuple)):
                return [plain(x) for x in v]
            if isinstance(v, (np.floating, float)):
                return float(v)
            return v

        return {
            "category": self.category,
            "params": {k: float(v) for k, v in self.params.items()},
            "parts": [{k: plain(v) for k, v in p.items()} for p in self.parts],
            "colours": self.colours,
        }


X, Y, Z = np.eye(3)


def _u(rng, lo, hi):
    return float(rng.uniform(lo, hi))


def _pair(t: GraspType, suffix=("overhand", "underhand")) -> list[GraspType]:
    """The two hand orientations of a Table 4.1 '(2)' entry: a half turn about the approach."""
    a = GraspType(**{**t.__dict__, "label": f"{t.label}_{suffix[0]}"})
    b = GraspType(**{**t.__dict__, "label": f"{t.label}_{suffix[1]}", "thumb": -t.thumb})
    return [a, b]


def _girdle(label, centre, approach, thumb, reach, axis=Z, axis_point=None, placement="upright"):
    return GraspType(label, np.asarray(centre, float), np.asarray(approach, float), np.asarray(thumb, float), reach,
                     True, np.asarray(axis, float), np.asarray(centre if axis_point is None else axis_point, float),
                     placement)


def _watson(label, centre, approach, thumb, reach, placement="upright"):
    return GraspType(label, np.asarray(centre, float), np.asarray(approach, float), np.asarray(thumb, float), reach,
                     placement=placement)


def _mug(rng):
    r, h = _u(rng, 0.035, 0.05), _u(rng, 0.08, 0.12)
    hr = _u(rng, 0.28, 0.36) * h
    parts = [{"kind": "revolve", "radii": [r * 0.92, r, r], "heights": [0.0, 0.1 * h, h], "name": "body"},
             {"kind": "tube", "centre": [r, 0.0, 0.5 * h], "radius": hr, "tube": 0.008, "normal": [0, 1, 0],
              "arc": [-90.0, 90.0], "name": "handle"}]
    types = [_girdle("top", [0, 0, h + 0.01], -Z, X, 0.09),
             _watson("handle", [r + 0.6 * hr, 0, 0.5 * h], -X, Z, 0.075)]
    return {"radius": r, "height": h, "handle_radius": hr}, parts, types


def _glass(rng):
    r, h = _u(rng, 0.03, 0.045), _u(rng, 0.10, 0.16)
    taper = _u(rng, 0.75, 0.95)
    parts = [{"kind": "revolve", "radii": [r * taper, r], "heights": [0.0, h], "name": "body"}]
    types = [_girdle("top", [0, 0, h + 0.01], -Z, X, 0.09),
             _girdle("bottom", [0, 0, -0.01], Z, X, 0.09, placement="upside_down"),
             _girdle("side", [0, 0, 0.5 * h], -X, Z, r + 0.06),
             _girdle("side_upside_down", [0, 0, 0.5 * h], -X, -Z, r + 0.06, placement="upside_down")]
    return {"radius": r, "height": h, "taper": taper}, parts, types


def _spray_bottle(rng):
    w, d, h = _u(rng, 0.07, 0.09), _u(rng, 0.04, 0.055), _u(rng, 0.15, 0.20)
    head = _u(rng, 0.05, 0.07)
    parts = [{"kind": "box", "centre": [0, 0, 0.5 * h], "size": [w, d, h], "name": "body"},
             {"kind": "box", "centre": [0.15 * w, 0, h + 0.5 * head], "size": [0.8 * w, 0.7 * d, head], "name": "head"},
             {"kind": "cylinder", "start": [0.55 * w, 0, h + 0.7 * head], "end": [0.75 * w, 0, h + 0.7 * head],
              "radius": 0.008, "name": "nozzle"},
             {"kind": "tube", "centre": [0.55 * w, 0, h + 0.15 * head], "radius": 0.02, "tube": 0.006,
              "normal": [0, 1, 0], "arc": [180.0, 270.0], "name": "trigger"}]
    types = (_pair(_watson("nozzle", [0.15 * w, 0, h + 0.6 * head], -Z, X, 0.085))
             + [_watson("trigger", [0.1 * w, 0, h + 0.3 * head], X, Z, 0.09)]
             + _pair(_watson("side", [0, 0, 0.5 * h], -Y, Z, 0.5 * d + 0.06))
             + _pair(_watson("bottom", [0, 0, -0.01], Z, X, 0.09, placement="upside_down")))
    return {"width": w, "depth": d, "height": h, "head": head}, parts, types


def _hammer(rng):
    length, rad = _u(rng, 0.25, 0.33), _u(rng, 0.012, 0.017)
    head_len, head_w = _u(rng, 0.09, 0.12), _u(rng, 0.022, 0.03)
    zc = 0.5 * head_w
    parts = [{"kind": "cylinder", "start": [0, 0, zc], "end": [length, 0, zc], "radius": rad, "name": "handle"},
             {"kind": "box", "centre": [length, 0, zc], "size": [head_w, head_len, head_w], "name": "head"}]
    types = [_girdle("handle_precision", [0.55 * length, 0, zc], -Z, X, 0.08, axis=X),
             _girdle("handle_power", [0.2 * length, 0, zc], -Z, Y, 0.075, axis=X)]
    types += _pair(_watson("top", [length, 0, zc + 0.5 * head_w + 0.01], -Z, Y, 0.085))
    return {"length": length, "handle_radius": rad, "head_length": head_len, "head_width": head_w}, parts, types


def _hand_drill(rng):
    barrel, grip = _u(rng, 0.15, 0.2), _u(rng, 0.1, 0.13)
    rb = _u(rng, 0.025, 0.035)
    zb = grip + rb
    parts = [{"kind": "box", "centre": [0, 0, 0.5 * grip], "size": [0.04, 0.03, grip], "name": "grip"},
             {"kind": "cylinder", "start": [-0.04, 0, zb], "end": [barrel, 0, zb], "radius": rb, "name": "barrel"},
             {"kind": "tube", "centre": [0.035, 0, grip - 0.015], "radius": 0.015, "tube": 0.005,
              "normal": [0, 1, 0], "arc": [90.0, 270.0], "name": "trigger"},
             {"kind": "box", "centre": [0, 0, 0.015], "size": [0.07, 0.06, 0.03], "name": "battery"}]
    types = [_watson("handle", [0, 0, 0.5 * grip], X, Z, 0.09)]
    types += _pair(_watson("barrel", [0.5 * barrel, 0, zb + rb], -Z, X, 0.085, placement="rotated_90"))
    types += [_watson("trigger", [0.02, 0, grip - 0.01], -Y, X, 0.08)]
    return {"barrel": barrel, "grip": grip, "barrel_radius": rb}, parts, types


def _wine_bottle(rng):
    r, hb = _u(rng, 0.035, 0.045), _u(rng, 0.17, 0.22)
    rn, ln = _u(rng, 0.012, 0.016), _u(rng, 0.07, 0.1)
    shoulder = 0.04
    top = hb + shoulder + ln
    parts = [{"kind": "revolve", "radii": [r, r, rn, rn], "heights": [0.0, hb, hb + shoulder, top], "name": "body"}]
    zn = hb + shoulder + 0.5 * ln
    types = [_girdle("neck", [0, 0, zn], -X, Z, rn + 0.06),
             _girdle("neck_upside_down", [0, 0, zn], -X, -Z, rn + 0.06, placement="upside_down"),
             _girdle("side", [0, 0, 0.5 * hb], -X, Z, r + 0.06),
             _girdle("side_upside_down", [0, 0, 0.5 * hb], -X, -Z, r + 0.06, placement="upside_down"),
             _girdle("bottom", [0, 0, -0.01], Z, X, 0.09, placement="upside_down")]
    return {"radius": r, "body_height": hb, "neck_radius": rn, "neck_length": ln}, parts, types


def _detergent_bottle(rng):
    w, d, h = _u(rng, 0.10, 0.14), _u(rng, 0.06, 0.08), _u(rng, 0.20, 0.27)
    parts = [{"kind": "box", "centre": [0, 0, 0.5 * h], "size": [w, d, h], "name": "body"},
             {"kind": "cylinder", "start": [-0.25 * w, 0, h], "end": [-0.25 * w, 0, h + 0.03], "radius": 0.022,
              "name": "cap"},
             {"kind": "tube", "centre": [0.5 * w, 0, h - 0.05], "radius": 0.035, "tube": 0.01,
              "normal": [0, 1, 0], "arc": [-90.0, 90.0], "name": "handle"}]
    types = [_girdle("cap", [-0.25 * w, 0, h + 0.035], -Z, X, 0.085),
             _watson("handle", [0.5 * w + 0.02, 0, h - 0.05], -X, Z, 0.075),
             _watson("side", [0, 0, 0.45 * h], Y, Z, 0.5 * d + 0.06)]
    types += _pair(_watson("bottom", [0, 0, -0.01], Z, X, 0.09, placement="upside_down"))
    return {"width": w, "depth": d, "height": h}, parts, types


def _bowl(rng):
    r, h = _u(rng, 0.07, 0.1), _u(rng, 0.05, 0.08)
    parts = [{"kind": "revolve", "radii": [0.45 * r, 0.85 * r, r], "heights": [0.0, 0.5 * h, h], "name": "body"}]
    rim = _girdle("rim", [r, 0, h], -Z, -X, 0.08, axis=Z, axis_point=[0, 0, h])
    return {"radius": r, "height": h}, parts, _pair(rim, ("thumb_in", "thumb_out"))


def _spatula(rng):
    length, width = _u(rng, 0.15, 0.2), _u(rng, 0.02, 0.026)
    blade_l, blade_w = _u(rng, 0.08, 0.11), _u(rng, 0.06, 0.08)
    parts = [{"kind": "box", "centre": [0.5 * length, 0, 0.005], "size": [length, width, 0.01], "name": "handle"},
             {"kind": "box", "centre": [length + 0.5 * blade_l, 0, 0.002], "size": [blade_l, blade_w, 0.004],
              "name": "blade"}]
    types = _pair(_watson("handle", [0.45 * length, 0, 0.01], -Z, X, 0.075))
    return {"length": length, "width": width, "blade_length": blade_l, "blade_width": blade_w}, parts, types


def _ball(rng):
    r = _u(rng, 0.03, 0.05)
    parts = [{"kind": "revolve", "sphere": True, "radii": [r], "heights": [r], "name": "body"}]
    down = np.array([-1.0, 0.0, -1.0]) / np.sqrt(2.0)
    types = [_girdle("ball", [0, 0, r], down, [0.0, 1.0, 0.0], r + 0.06)]
    return {"radius": r}, parts, types


def _jar(rng):
    """Grasped at its top and its side: the nested category, a subset of the jug's grasp types."""
    r, h = _u(rng, 0.04, 0.055), _u(rng, 0.10, 0.15)
    parts = [{"kind": "revolve", "radii": [r, r, 0.8 * r], "heights": [0.0, 0.85 * h, h], "name": "body"}]
    types = [_girdle("top", [0, 0, h + 0.01], -Z, X, 0.09),
             _girdle("side", [0, 0, 0.45 * h], -X, Z, r + 0.06)]
    return {"radius": r, "height": h}, parts, types


def _jug(rng):
    """A jar's body and grasps, plus a handle: the superset of the jar's grasp types."""
    params, parts, types = _jar(rng)
    r, h = params["radius"], params["height"]
    hr = _u(rng, 0.3, 0.38) * h
    parts.append({"kind": "tube", "centre": [r, 0.0, 0.55 * h], "radius": hr, "tube": 0.009, "normal": [0, 1, 0],
                  "arc": [-90.0, 90.0], "name": "handle"})
    # Held from the side through the loop (approach across the radial direction): a pose no side grasp of
    # the jar takes, so the jar's model leaves these grasps unexplained.
    types.append(_watson("handle", [r + 0.8 * hr, 0, 0.55 * h], -Y, Z, 0.075))
    return {**params, "handle_radius": hr}, parts, types


def _pitcher(rng):
    """A jar's body and grasps plus a handle right beside the side grasp: the handle stands a few centimetres
    off the body at the side grasp's height and is held like the side grasp (approach towards the axis, thumb
    up), so the hand sits where a side grasp would, moved out by the handle's offset; unidirectional. The jar's
    grasp types are a subset of the pitcher's, and the one it lacks lies next to one it has."""
    params, parts, types = _jar(rng)
    r, h = params["radius"], params["height"]
    out = _u(rng, 0.025, 0.035)
    parts.append({"kind": "tube", "centre": [r, 0.0, 0.45 * h], "radius": out, "tube": 0.008, "normal": [0, 1, 0],
                  "arc": [-90.0, 90.0], "name": "handle"})
    types.append(_watson("handle", [r + out, 0, 0.45 * h], -X, Z, 0.06))
    return {**params, "handle_offset": out}, parts, types


def _kettle(rng):
    """Shares the mug's top grasp and differs in its other grasp, a bail handle over the lid."""
    r, h = _u(rng, 0.06, 0.08), _u(rng, 0.12, 0.16)
    arch = _u(rng, 0.05, 0.07)
    parts = [{"kind": "revolve", "radii": [r, r, 0.6 * r], "heights": [0.0, 0.8 * h, h], "name": "body"},
             {"kind": "tube", "centre": [0.0, 0.0, h], "radius": arch, "tube": 0.008, "normal": [0, 1, 0],
              "arc": [0.0, 180.0], "name": "handle"}]
    # The bail is held from the front with the thumb along it: neither the mug's top (from above) nor its
    # handle grasp (thumb up, at half height) takes that pose.
    types = [_girdle("top", [0, 0, h + 0.01], -Z, X, 0.09),
             _watson("bail", [0, 0, h + arch], Y, X, 0.08)]
    return {"radius": r, "height": h, "arch": arch}, parts, types


DEFAULT_CATEGORIES = ("mug", "glass", "spray_bottle", "hammer", "hand_drill", "wine_bottle", "detergent_bottle",
                      "bowl", "spatula", "ball")
# Harder category structures, off by default (data.synthetic.categories): jar's grasp types are a subset of
# jug's (nested), and of pitcher's, whose extra type lies beside the jar's side grasp; kettle shares the mug's top
# grasp and differs in the others.
EXTRA_CATEGORIES = ("jar", "jug", "kettle", "pitcher")

CATEGORIES = {
    "jar": _jar,
    "jug": _jug,
    "kettle": _kettle,
    "pitcher": _pitcher,
    "mug": _mug,
    "glass": _glass,
    "spray_bottle": _spray_bottle,
    "hammer": _hammer,
    "hand_drill": _hand_drill,
    "wine_bottle": _wine_bottle,
    "detergent_bottle": _detergent_bottle,
    "bowl": _bowl,
    "spatula": _spatula,
    "ball": _ball,
}


_LENGTHS = ("radii", "heights", "centre", "size", "start", "end", "radius", "tube")
_RATIOS = ("taper",)  # shape parameters without a unit: unchanged by scaling


def _scaled(params: dict, parts: list, types: list, s: float):
    """The object uniformly scaled by s: its parameters, solids and grasp places (hand reach included)."""
    params = {k: v if k in _RATIOS else v * s for k, v in params.items()}
    parts = [{k: (np.asarray(v, float) * s).tolist() if k in _LENGTHS else v for k, v in p.items()} for p in parts]
    types = [GraspType(**{**t.__dict__, "centre": t.centre * s, "reach": t.reach * s,
                          "axis_point": None if t.axis_point is None else t.axis_point * s}) for t in types]
    return params, parts, types


def make_object(category: str, rng: np.random.Generator, size_spread: float = 1.0) -> ObjectModel:
    """Draw one object of a category: shape parameters, solids, grasp types and colours.

    ``size_spread`` > 1 scales each object by a factor drawn log-uniformly from
    [1 / size_spread, size_spread] (1: the category's own sizes, and no draw, so the
    default data set is unchanged).
    """
    if category not in CATEGORIES:
        raise ValueError(f"unknown category {category!r}; known: {', '.join(CATEGORIES)}")
    if size_spread < 1.0:
        raise ValueError(f"size_spread must be >= 1, got {size_spread}")
    params, parts, types = CATEGORIES[category](rng)
    if size_spread > 1.0:
        s = float(np.exp(rng.uniform(-np.log(size_spread), np.log(size_spread))))
        params, parts, types = _scaled(params, parts, types, s)
        params["scale"] = s
    # Each object its own colours: a category shares shape, not appearance (seed §4.1).
    colours = {"body": rng.uniform(0.1, 0.95, 3).round(3).tolist(),
               "accent": rng.uniform(0.1, 0.95, 3).round(3).tolist(), "stripes": int(rng.integers(0, 4))}
    return ObjectModel(category, params, parts, types, colours)
