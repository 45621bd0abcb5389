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

__all__ = ["GraspType", "ObjectModel", "CATEGORIES", "DEFAULT_CATEGORIES", "EXTRA_CATEGORIES", "PHOTO_CATEGORIES",
           "WORLDS", "make_object"]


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


# --- The photo world (SyntheticSpec.world = "photo"): the same categories and grasp types with real proportions
# and parts (synthetic.solids: lathe, torus, slab), materials and prints (synthetic.textures). Grasp centres,
# approach directions and symmetry axes follow the new geometry; labels, girdle/Watson and placements are those
# of the primitive builders above.


def _arc(cr: float, cz: float, radius: float, a0: float, a1: float, n: int) -> list[list[float]]:
    """Profile points on a circle about (cr, cz), angles a0 -> a1 in degrees (0 along +r, 90 along +z)."""
    a = np.radians(np.linspace(a0, a1, n))
    return np.stack([cr + radius * np.cos(a), cz + radius * np.sin(a)], -1).tolist()


def _vessel(outer: list, wall: float, floor: float) -> tuple[dict, dict]:
    """A hollow vessel of revolution: its outside (``outer`` from the bottom centre up to the rim, the rim
    included) and its inside, a wall ``wall`` thick down to a floor at height ``floor``. Two parts, so that
    the inside has its own colour."""
    rim_r, rim_z = outer[-1]
    out = {"kind": "lathe", "profile": [*outer, [rim_r - wall, rim_z]]}
    inner = {"kind": "lathe", "profile": [[rim_r - wall, rim_z], *_inner_wall(outer, wall, floor), [0.0, floor]]}
    return out, inner


def _inner_wall(outer: list, wall: float, floor: float) -> list[list[float]]:
    """The outer profile moved ``wall`` inward, from the rim down to ``floor`` (top to bottom)."""
    pts = np.asarray(outer, float)[::-1]
    pts = pts[pts[:, 1] > floor]
    pts[:, 0] = np.maximum(pts[:, 0] - wall, 0.0)
    return [*pts[1:].tolist(), [float(pts[-1, 0]), floor]]


def _photo_mug(rng):
    """A ceramic mug with a D handle of real size: a torus arc whose inside leaves >= 2 cm for the fingers."""
    r, h = _u(rng, 0.038, 0.045), _u(rng, 0.085, 0.105)
    hr, tube, gap = _u(rng, 0.026, 0.032), 0.0055, 0.004  # handle arc radius, half thickness, centre off the wall
    zc = 0.52 * h
    outer = [[0.0, 0.0], [r - 0.004, 0.0], *_arc(r - 0.004, 0.004, 0.004, -90, 0, 4)[1:], [r, h]]
    out, inner = _vessel(outer, 0.0045, 0.009)
    ends = float(np.degrees(np.arccos(-gap / hr))) + 4.0  # the arc's ends run into the wall
    parts = [{**out, "name": "body", "material": "ceramic", "print": "pattern", "print_span": [0.2 * h, 0.85 * h]},
             {**inner, "name": "inside", "material": "ceramic", "colour": "inside"},
             {"kind": "torus", "centre": [r + gap, 0.0, zc], "radius": hr, "tube": tube, "tube_ratio": 1.5,
              "normal": [0, 1, 0], "arc": [-ends, ends], "caps": False, "name": "handle", "material": "ceramic"}]
    types = [_girdle("top", [0, 0, h + 0.01], -Z, X, 0.09),
             _watson("handle", [r + gap + 0.7 * hr, 0, zc], -X, Z, 0.075)]
    params = {"radius": r, "height": h, "handle_radius": hr, "handle_tube": tube, "handle_offset": gap,
              "handle_clearance": gap + hr - tube}
    return params, parts, types


def _photo_glass(rng):
    """A tapered tumbler with a thick base (tinted glass: glossy, darker than its colour)."""
    r, h = _u(rng, 0.033, 0.042), _u(rng, 0.11, 0.15)
    taper = _u(rng, 0.72, 0.88)
    rb = r * taper
    outer = [[0.0, 0.0], [rb - 0.002, 0.0], [rb, 0.002], [r, h]]
    out, inner = _vessel(outer, 0.0028, 0.012)
    parts = [{**out, "name": "body", "material": "glass"}, {**inner, "name": "inside", "material": "glass"}]
    side_reach = 0.5 * (rb + r) + 0.06
    types = [_girdle("top", [0, 0, h + 0.01], -Z, X, 0.09),
             _girdle("bottom", [0, 0, -0.01], Z, X, 0.09, placement="upside_down"),
             _girdle("side", [0, 0, 0.5 * h], -X, Z, side_reach),
             _girdle("side_upside_down", [0, 0, 0.5 * h], -X, -Z, side_reach, placement="upside_down")]
    return {"radius": r, "height": h, "taper": taper, "base_radius": rb}, parts, types


def _photo_wine_bottle(rng):
    """A bottle with a rounded shoulder, a neck, a lip, a foil capsule and a paper label."""
    r, hb = _u(rng, 0.036, 0.042), _u(rng, 0.17, 0.21)
    rn, ln, sh = _u(rng, 0.0125, 0.015), _u(rng, 0.07, 0.09), _u(rng, 0.045, 0.06)
    top = hb + sh + ln
    a = np.linspace(0.0, 1.0, 9)[1:]
    shoulder = np.stack([rn + (r - rn) * 0.5 * (1 + np.cos(np.pi * a)), hb + sh * a], -1).tolist()
    body = [[0.0, 0.0], [r - 0.004, 0.0], [r, 0.004], [r, hb], *shoulder, [rn, top - 0.03]]
    foil = [[rn, top - 0.03], [rn, top - 0.008], [rn + 0.0022, top - 0.008], [rn + 0.0022, top], [0.0, top]]
    parts = [{"kind": "lathe", "profile": body, "name": "body", "material": "glass", "print": "label",
              "print_span": [0.3 * hb, 0.8 * hb]},
             {"kind": "lathe", "profile": foil, "name": "capsule", "material": "metal", "colour": "accent"}]
    zn = hb + sh + 0.5 * ln
    types = [_girdle("neck", [0, 0, zn], -X, Z, rn + 0.06),
             _girdle("neck_upside_down", [0, 0, zn], -X, -Z, rn + 0.06, placement="upside_down"),
             _girdle("side", [0, 0, 0.5 * hb], -X, Z, r + 0.06),
             _girdle("side_upside_down", [0, 0, 0.5 * hb], -X, -Z, r + 0.06, placement="upside_down"),
             _girdle("bottom", [0, 0, -0.01], Z, X, 0.09, placement="upside_down")]
    params = {"radius": r, "body_height": hb, "neck_radius": rn, "neck_length": ln, "shoulder": sh}
    return params, parts, types


def _photo_spray_bottle(rng):
    """A round bottle with a shoulder and a collar, a trigger sprayer head (hood, nozzle, trigger lever)."""
    r, hb, head = _u(rng, 0.035, 0.045), _u(rng, 0.13, 0.17), _u(rng, 0.05, 0.065)
    hc = hb + 0.035  # top of the collar, bottom of the head
    a = np.linspace(0.0, 1.0, 6)[1:]
    shoulder = np.stack([0.016 + (r - 0.016) * 0.5 * (1 + np.cos(np.pi * a)), hb + 0.02 * a], -1).tolist()
    body = [[0.0, 0.0], [r - 0.003, 0.0], [r, 0.003], [r, hb], *shoulder, [0.016, hc - 0.012]]
    collar = [[0.0, hc - 0.012], [0.019, hc - 0.012], [0.019, hc], [0.0, hc]]
    hood = [[-0.022, 0.0], [0.03, 0.0], [0.048, 0.55 * head], [0.045, 0.85 * head], [0.015, head],
            [-0.018, head], [-0.024, 0.6 * head]]
    lever = [[0.02, -0.004], [0.034, -0.004], [0.03, -0.038], [0.022, -0.036]]
    parts = [{"kind": "lathe", "profile": body, "name": "body", "material": "plastic", "print": "label",
              "print_span": [0.25 * hb, 0.8 * hb]},
             {"kind": "lathe", "profile": collar, "name": "collar", "material": "plastic", "colour": "accent"},
             {"kind": "slab", "outline": hood, "thickness": 0.032, "origin": [0, 0, hc], "axes": [[1, 0, 0], [0, 0, 1]],
              "name": "head", "material": "plastic", "colour": "accent"},
             {"kind": "lathe", "profile": [[0.0, 0.0], [0.007, 0.0], [0.007, 0.014], [0.0, 0.014]],
              "origin": [0.046, 0, hc + 0.7 * head], "axis": [1, 0, 0], "name": "nozzle", "material": "plastic",
              "colour": "ink"},
             {"kind": "slab", "outline": lever, "thickness": 0.014, "origin": [0, 0, hc],
              "axes": [[1, 0, 0], [0, 0, 1]], "name": "trigger", "material": "plastic", "colour": "accent"}]
    types = (_pair(_watson("nozzle", [0.01, 0, hc + 0.6 * head], -Z, X, 0.085))
             + [_watson("trigger", [0.01, 0, hc - 0.015], X, Z, 0.09)]
             + _pair(_watson("side", [0, 0, 0.5 * hb], -Y, Z, r + 0.06))
             + _pair(_watson("bottom", [0, 0, -0.01], Z, X, 0.09, placement="upside_down")))
    return {"radius": r, "body_height": hb, "head": head}, parts, types


def _rounded_rect(x0: float, y0: float, x1: float, y1: float, radius: float, n: int = 4) -> list[list[float]]:
    """A counter-clockwise rectangle outline with rounded corners."""
    pts = []
    for cx, cy, a0 in ((x1 - radius, y0 + radius, -90), (x1 - radius, y1 - radius, 0), (x0 + radius, y1 - radius, 90),
                       (x0 + radius, y0 + radius, 180)):
        a = np.radians(np.linspace(a0, a0 + 90, n))
        pts += np.stack([cx + radius * np.cos(a), cy + radius * np.sin(a)], -1).tolist()
    return pts


def _photo_hammer(rng):
    """A claw hammer lying on its side: a wooden handle along x with a rubber grip, a steel head across it
    (a round striking face on -y, the claw curving down on +y)."""
    length, rad = _u(rng, 0.26, 0.32), _u(rng, 0.013, 0.016)
    head_len, head_h = _u(rng, 0.1, 0.12), _u(rng, 0.026, 0.032)
    zc = 0.5 * head_h
    handle = [[0.0, -0.006], [rad * 1.1, -0.006], [rad * 1.15, 0.0], [rad, 0.3 * length], [0.8 * rad, 0.85 * length],
              [0.85 * rad, length], [0.0, length]]
    grip = [[0.0, -0.008], [rad * 1.2, -0.008], [rad * 1.25, 0.0], [rad * 1.1, 0.33 * length], [0.0, 0.33 * length]]
    hy = 0.5 * head_len
    claw = [[-hy, -0.5 * head_h], [-0.2 * hy, -0.42 * head_h], [0.25 * hy, -0.3 * head_h], [hy, -0.9 * head_h],
            [0.95 * hy, -0.6 * head_h], [0.4 * hy, 0.5 * head_h], [-hy, 0.5 * head_h]]
    parts = [{"kind": "lathe", "profile": handle, "origin": [0, 0, zc], "axis": [1, 0, 0], "name": "handle",
              "material": "wood", "colour": "wood", "print": "grain"},
             {"kind": "lathe", "profile": grip, "origin": [0, 0, zc], "axis": [1, 0, 0], "name": "grip",
              "material": "rubber", "colour": "accent"},
             {"kind": "slab", "outline": claw, "thickness": 0.022, "origin": [length, 0, zc],
              "axes": [[0, 1, 0], [0, 0, 1]], "name": "head", "material": "metal", "colour": "steel"},
             {"kind": "lathe", "profile": [[0.0, 0.0], [0.5 * head_h, 0.0], [0.56 * head_h, 0.012],
                                           [0.5 * head_h, 0.02], [0.0, 0.02]],
              "origin": [length, -hy - 0.012, zc], "axis": [0, 1, 0],
              "name": "face", "material": "metal", "colour": "steel"}]
    types = [_girdle("handle_precision", [0.55 * length, 0, zc], -Z, X, 0.08, axis=X),
             _girdle("handle_power", [0.2 * length, 0, zc], -Z, Y, 0.075, axis=X)]
    types += _pair(_watson("top", [length, 0, zc + 0.5 * head_h + 0.01], -Z, Y, 0.085))
    return {"length": length, "handle_radius": rad, "head_length": head_len, "head_height": head_h}, parts, types


def _photo_hand_drill(rng):
    """A cordless drill: a motor barrel with a chuck, a slanted rubber grip, a trigger and a battery pack."""
    barrel, grip = _u(rng, 0.16, 0.2), _u(rng, 0.1, 0.125)
    rb = _u(rng, 0.026, 0.032)
    bat = 0.035  # battery height
    zb = bat + grip + rb
    grip_out = [[-0.022, bat - 0.002], [0.02, bat - 0.002], [0.03, bat + grip + 0.004], [-0.008, bat + grip + 0.004]]
    chuck = [[0.0, 0.0], [0.017, 0.0], [0.015, 0.03], [0.011, 0.04], [0.0, 0.04]]
    housing = [[0.0, -0.045], [0.6 * rb, -0.045], *_arc(0.6 * rb, -0.045 + 0.4 * rb, 0.4 * rb, -90, 0, 4)[1:],
               [rb, barrel - 0.04], [0.75 * rb, barrel - 0.03], [0.0, barrel - 0.03]]
    parts = [{"kind": "slab", "outline": grip_out, "thickness": 0.034, "axes": [[1, 0, 0], [0, 0, 1]], "name": "grip",
              "material": "rubber", "colour": "ink"},
             {"kind": "lathe", "profile": housing, "origin": [0, 0, zb], "axis": [1, 0, 0], "name": "barrel",
              "material": "plastic", "print": "band", "print_span": [0.02, 0.06]},
             {"kind": "lathe", "profile": chuck, "origin": [barrel - 0.03, 0, zb], "axis": [1, 0, 0], "name": "chuck",
              "material": "metal", "colour": "steel"},
             {"kind": "slab", "outline": [[0.024, bat + grip - 0.035], [0.036, bat + grip - 0.032],
                                          [0.038, bat + grip - 0.006], [0.027, bat + grip - 0.004]],
              "thickness": 0.012, "axes": [[1, 0, 0], [0, 0, 1]], "name": "trigger", "material": "plastic",
              "colour": "accent"},
             {"kind": "slab", "outline": _rounded_rect(-0.045, -0.035, 0.045, 0.035, 0.008), "thickness": bat,
              "origin": [0.0, 0.0, 0.5 * bat], "name": "battery", "material": "plastic", "colour": "ink"}]
    types = [_watson("handle", [0.004, 0, bat + 0.5 * grip], X, Z, 0.09)]
    types += _pair(_watson("barrel", [0.5 * barrel, 0, zb + rb], -Z, X, 0.085, placement="rotated_90"))
    types += [_watson("trigger", [0.026, 0, bat + grip - 0.02], -Y, X, 0.08)]
    return {"barrel": barrel, "grip": grip, "barrel_radius": rb, "battery": bat}, parts, types


def _photo_detergent_bottle(rng):
    """A flat jug-shaped bottle: rounded side outline with a sloping shoulder up to the cap, an integral loop
    handle at the back, a front label."""
    w, d, h = _u(rng, 0.10, 0.13), _u(rng, 0.065, 0.08), _u(rng, 0.2, 0.26)
    xc = -0.25 * w  # the cap's axis
    outline = [*_rounded_rect(-0.5 * w, 0.0, 0.5 * w, 0.78 * h, 0.018)[:8], [0.32 * w, 0.9 * h],
               [xc + 0.03, h], [xc - 0.03, h], [-0.5 * w, 0.88 * h], *_rounded_rect(-0.5 * w, 0.0, 0.5 * w, 0.78 * h,
                                                                                   0.018)[12:]]
    hr = _u(rng, 0.034, 0.04)
    zh = 0.8 * h - hr
    parts = [{"kind": "slab", "outline": outline, "thickness": d, "axes": [[1, 0, 0], [0, 0, 1]], "name": "body",
              "material": "plastic", "print": "label", "print_span": [0.15 * h, 0.65 * h]},
             {"kind": "lathe", "profile": [[0.0, h - 0.004], [0.022, h - 0.004], [0.023, h + 0.026], [0.021, h + 0.03],
                                           [0.0, h + 0.03]], "origin": [xc, 0, 0], "name": "cap",
              "material": "plastic", "colour": "accent"},
             {"kind": "torus", "centre": [0.5 * w - 0.012, 0.0, zh + 0.5 * hr], "radius": hr, "tube": 0.011,
              "tube_ratio": 1.3, "normal": [0, 1, 0], "arc": [-95.0, 95.0], "caps": False, "name": "handle",
              "material": "plastic"}]
    types = [_girdle("cap", [xc, 0, h + 0.035], -Z, X, 0.085),
             _watson("handle", [0.5 * w - 0.012 + 0.75 * hr, 0, zh + 0.5 * hr], -X, Z, 0.075),
             _watson("side", [0, 0, 0.45 * h], Y, Z, 0.5 * d + 0.06)]
    types += _pair(_watson("bottom", [0, 0, -0.01], Z, X, 0.09, placement="upside_down"))
    return {"width": w, "depth": d, "height": h, "handle_radius": hr}, parts, types


def _photo_bowl(rng):
    """A ceramic bowl on a foot ring, hollow, glazed inside in its own colour."""
    r, h = _u(rng, 0.07, 0.1), _u(rng, 0.05, 0.075)
    rf = 0.42 * r
    a = np.linspace(0.0, 1.0, 10)[1:]
    wall = np.stack([rf + (r - rf) * np.sin(0.5 * np.pi * a), 0.008 + (h - 0.008) * a ** 1.4], -1).tolist()
    outer = [[0.0, 0.002], [rf - 0.004, 0.002], [rf - 0.004, 0.0], [rf, 0.0], [rf, 0.008], *wall]
    out, inner = _vessel(outer, 0.005, 0.014)
    parts = [{**out, "name": "body", "material": "ceramic", "print": "band", "print_span": [0.55 * h, 0.95 * h]},
             {**inner, "name": "inside", "material": "ceramic", "colour": "inside"}]
    rim = _girdle("rim", [r, 0, h], -Z, -X, 0.08, axis=Z, axis_point=[0, 0, h])
    return {"radius": r, "height": h, "foot_radius": rf}, parts, _pair(rim, ("thumb_in", "thumb_out"))


def _photo_spatula(rng):
    """A turner: a rounded handle, a thin neck and a thin blade with rounded front corners, lying flat."""
    length, width = _u(rng, 0.15, 0.19), _u(rng, 0.022, 0.028)
    blade_l, blade_w = _u(rng, 0.08, 0.1), _u(rng, 0.06, 0.075)
    t = 0.012
    handle = [[0.0, -0.4 * width], [0.75 * length, -0.5 * width], [length, -0.18 * width], [length, 0.18 * width],
              [0.75 * length, 0.5 * width], [0.0, 0.4 * width], [-0.006, 0.0]]
    x0 = length + 0.02
    blade = _rounded_rect(x0, -0.5 * blade_w, x0 + blade_l, 0.5 * blade_w, 0.012)
    parts = [{"kind": "slab", "outline": handle, "thickness": t, "origin": [0, 0, 0.5 * t], "name": "handle",
              "material": "wood", "colour": "wood", "print": "grain"},
             {"kind": "slab", "outline": [[length - 0.01, -0.006], [x0 + 0.005, -0.012], [x0 + 0.005, 0.012],
                                          [length - 0.01, 0.006]], "thickness": 0.004, "origin": [0, 0, 0.004],
              "name": "neck", "material": "metal", "colour": "steel"},
             {"kind": "slab", "outline": blade, "thickness": 0.003, "origin": [0, 0, 0.0015], "name": "blade",
              "material": "metal", "colour": "steel"}]
    types = _pair(_watson("handle", [0.45 * length, 0, t], -Z, X, 0.075))
    return {"length": length, "width": width, "blade_length": blade_l, "blade_width": blade_w}, parts, types


def _photo_ball(rng):
    """A ball with six coloured panels and dark seams."""
    r = _u(rng, 0.03, 0.05)
    prof = _arc(0.0, r, r, -90, 90, 25)
    prof[0][0] = prof[-1][0] = 0.0
    parts = [{"kind": "lathe", "profile": prof, "name": "body", "material": "rubber", "print": "panels",
              "origin": [0, 0, 0]}]
    down = np.array([-1.0, 0.0, -1.0]) / np.sqrt(2.0)
    return {"radius": r}, parts, [_girdle("ball", [0, 0, r], down, [0.0, 1.0, 0.0], r + 0.06)]


PHOTO_CATEGORIES = {
    "mug": _photo_mug,
    "glass": _photo_glass,
    "spray_bottle": _photo_spray_bottle,
    "hammer": _photo_hammer,
    "hand_drill": _photo_hand_drill,
    "wine_bottle": _photo_wine_bottle,
    "detergent_bottle": _photo_detergent_bottle,
    "bowl": _photo_bowl,
    "spatula": _photo_spatula,
    "ball": _photo_ball,
}
WORLDS = ("primitive", "photo")


_LENGTHS = ("radii", "heights", "centre", "size", "start", "end", "radius", "tube", "profile", "outline", "thickness",
            "origin", "print_span")
_RATIOS = ("taper",)  # shape parameters without a unit: unchanged by scaling


def _scaled(params: dict, parts: list, types: list, s: float):
    """The object uniformly scaled by s: its parameters, solids and grasp places (hand reach included)."""
    params = {k: v if k in _RATIOS else v * s for k, v in params.items()}
    parts = [{k: (np.asarray(v, float) * s).tolist() if k in _LENGTHS else v for k, v in p.items()} for p in parts]
    types = [GraspType(**{**t.__dict__, "centre": t.centre * s, "reach": t.reach * s,
                          "axis_point": None if t.axis_point is None else t.axis_point * s}) for t in types]
    return params, parts, types


def make_object(category: str, rng: np.random.Generator, size_spread: float = 1.0,
                world: str = "primitive") -> ObjectModel:
    """Draw one object of a category: shape parameters, solids, grasp types and colours.

    ``size_spread`` > 1 scales each object by a factor drawn log-uniformly from
    [1 / size_spread, size_spread] (1: the category's own sizes, and no draw, so the
    default data set is unchanged). ``world="photo"`` draws the category's photo-world shape
    (``PHOTO_CATEGORIES``; a category without one keeps its primitive shape) and its materials' colours.
    """
    if category not in CATEGORIES:
        raise ValueError(f"unknown category {category!r}; known: {', '.join(CATEGORIES)}")
    if size_spread < 1.0:
        raise ValueError(f"size_spread must be >= 1, got {size_spread}")
    if world not in WORLDS:
        raise ValueError(f"unknown world {world!r}; known: {', '.join(WORLDS)}")
    build = PHOTO_CATEGORIES.get(category, CATEGORIES[category]) if world == "photo" else CATEGORIES[category]
    params, parts, types = build(rng)
    if size_spread > 1.0:
        s = float(np.exp(rng.uniform(-np.log(size_spread), np.log(size_spread))))
        params, parts, types = _scaled(params, parts, types, s)
        params["scale"] = s
    # Each object its own colours: a category shares shape, not appearance (seed §4.1).
    colours = {"body": rng.uniform(0.1, 0.95, 3).round(3).tolist(),
               "accent": rng.uniform(0.1, 0.95, 3).round(3).tolist(), "stripes": int(rng.integers(0, 4))}
    if world == "photo":
        colours.update(_photo_colours(rng))
    return ObjectModel(category, params, parts, types, colours)


def _photo_colours(rng: np.random.Generator) -> dict:
    """The photo world's further colours of an object: its inside glaze, print ink, label paper, wood, steel
    and the pattern printed on a mug."""
    return {"inside": [0.92, 0.91, 0.88] if rng.random() < 0.6 else rng.uniform(0.1, 0.95, 3).round(3).tolist(),
            "ink": rng.uniform(0.03, 0.3, 3).round(3).tolist(), "paper": rng.uniform(0.8, 0.97, 3).round(3).tolist(),
            "wood": (np.array([0.55, 0.38, 0.22]) * rng.uniform(0.75, 1.15)).round(3).tolist(),
            "steel": (np.array([0.62, 0.63, 0.65]) * rng.uniform(0.85, 1.1)).round(3).tolist(),
            "pattern": str(rng.choice(["band", "dots", "stripes", "label", "plain"]))}
