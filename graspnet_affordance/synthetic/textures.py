"""Procedural textures and materials of the photo world: wood, fabric, plaster, printed labels, ceramics.

A *surface* is a function ``(part (N,) int, xyz (N, 3) local coordinates) -> (albedo (N, 3), gloss (N, 2))``
with ``gloss`` the specular strength and the Blinn-Phong exponent per point. Every pattern is a closed-form
function of the point (a hashed value-noise lattice, bands, rectangles), evaluated per sample of the
supersampled image: no image files, and seeds make every texture reproducible.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["MATERIALS", "Material", "value_noise", "fbm", "wood", "fabric", "plaster", "printed_label",
           "object_surface", "plain_surface"]


@dataclass(frozen=True)
class Material:
    """How a surface reflects: ``specular`` strength (white highlight) and Blinn-Phong ``shininess``."""

    specular: float
    shininess: float
    tint: float = 1.0  # albedo scale: tinted glass reflects little diffuse light


MATERIALS = {
    "ceramic": Material(0.45, 60.0),
    "glass": Material(0.9, 140.0, 0.7),
    "plastic": Material(0.3, 32.0),
    "rubber": Material(0.05, 8.0),
    "metal": Material(0.75, 45.0),
    "wood": Material(0.12, 14.0),
    "paper": Material(0.06, 10.0),
    "skin": Material(0.12, 12.0),
    "varnish": Material(0.18, 22.0),
}


def _hash(i: np.ndarray, j: np.ndarray, seed: int) -> np.ndarray:
    """Uniform [0, 1) per integer lattice point (an integer hash, vectorised)."""
    h = (i.astype(np.int64) * 374761393 + j.astype(np.int64) * 668265263 + int(seed) * 1442695041) & 0xFFFFFFFF
    h = ((h ^ (h >> 13)) * 1274126177) & 0xFFFFFFFF
    return ((h ^ (h >> 16)) & 0xFFFFFF) / float(0x1000000)


def value_noise(x: np.ndarray, y: np.ndarray, seed: int = 0) -> np.ndarray:
    """Smooth value noise in [0, 1) with unit lattice spacing (smoothstep-interpolated hashed corners)."""
    xi, yi = np.floor(x), np.floor(y)
    fx, fy = x - xi, y - yi
    sx, sy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    a, b = _hash(xi, yi, seed), _hash(xi + 1, yi, seed)
    c, d = _hash(xi, yi + 1, seed), _hash(xi + 1, yi + 1, seed)
    return (a + (b - a) * sx) + ((c + (d - c) * sx) - (a + (b - a) * sx)) * sy


def fbm(x: np.ndarray, y: np.ndarray, seed: int = 0, octaves: int = 3) -> np.ndarray:
    """Fractal sum of ``octaves`` value noises (each twice the frequency, half the weight), in [0, 1)."""
    out, w, tot = np.zeros_like(x, dtype=float), 1.0, 0.0
    for k in range(octaves):
        out += w * value_noise(x * 2**k, y * 2**k, seed + 17 * k)
        tot += w
        w *= 0.5
    return out / tot


def wood(u: np.ndarray, v: np.ndarray, seed: int, base=(0.52, 0.36, 0.22), board: float = 0.14) -> np.ndarray:
    """(N, 3) boards along ``u`` of width ``board`` (metres): growth rings warped by noise, pores, dark seams."""
    k = np.floor(v / board)
    shade = 0.85 + 0.3 * _hash(k, np.zeros_like(k), seed)  # each board its own tone
    off = 3.0 * _hash(k, np.ones_like(k), seed)
    warp = 0.012 * fbm(u * 6.0, v * 30.0 + off, seed + 1, 2)
    ring = np.sin(2 * np.pi * ((v - k * board + warp + off * 0.05) * 38.0 + 0.6 * value_noise(u * 2.0, k, seed + 2)))
    grain = 0.78 + 0.16 * ring + 0.1 * fbm(u * 220.0, v * 9.0, seed + 3, 2)
    seam = np.clip(np.abs(v / board - np.round(v / board)) * board / 0.0015, 0.0, 1.0)
    level = shade * grain * (0.35 + 0.65 * seam)
    return np.asarray(base)[None] * level[:, None]


def fabric(u: np.ndarray, v: np.ndarray, seed: int, colour=(0.5, 0.58, 0.68), check: float = 0.02) -> np.ndarray:
    """(N, 3) a gingham tablecloth: threads dyed in bands of width ``check`` across both directions, so a
    square is white, half or full colour; a faint weave and slub noise on top."""
    a = (np.floor(u / check) % 2).astype(float)
    b = (np.floor(v / check) % 2).astype(float)
    dye = 0.5 * (a + b)  # 0 white, 0.5 mixed, 1 dyed
    white = np.array([0.86, 0.84, 0.78])
    col = white[None] + dye[:, None] * (np.asarray(colour)[None] - white[None])
    weave = 0.94 + 0.06 * fbm(u * 400.0, v * 400.0, seed + 5, 1) - 0.04 * fbm(u * 8.0, v * 8.0, seed + 6, 2)
    return col * weave[:, None]


def plaster(u: np.ndarray, v: np.ndarray, seed: int, colour=(0.76, 0.75, 0.7)) -> np.ndarray:
    """(N, 3) a painted wall: low-contrast mottling."""
    return np.asarray(colour)[None] * (0.93 + 0.07 * fbm(u * 12.0, v * 12.0, seed + 7, 3))[:, None]


def printed_label(s: np.ndarray, t: np.ndarray, seed: int, paper, ink, accent) -> np.ndarray:
    """(N, 3) a printed label over (s, t) in [0, 1)^2 (s across, t up): a coloured band at the top, a logo
    disc, a title block and rows of text of random word lengths at the bottom."""
    col = np.broadcast_to(np.asarray(paper, float), (len(s), 3)).copy()
    band = (t > 0.78) & (t < 0.92)
    col[band] = accent
    logo = (s - 0.22) ** 2 + ((t - 0.55) * 1.6) ** 2 < 0.012
    col[logo] = ink
    title = (t > 0.5) & (t < 0.64) & (s > 0.38) & (s < 0.86)
    col[title] = ink
    row = np.floor((0.42 - t) / 0.07)
    in_row = (t < 0.42) & (t > 0.08) & ((0.42 - t) / 0.07 - row < 0.55)
    word = np.floor(s * 14.0 + 3.0 * _hash(row, np.zeros_like(row), seed))
    gap = _hash(row, word, seed + 1) < 0.3
    col[in_row & ~gap & (s > 0.12) & (s < 0.9)] = np.asarray(ink) * 0.6 + np.asarray(paper) * 0.4
    return col


def _cyl(xyz: np.ndarray, origin, axis) -> tuple[np.ndarray, np.ndarray]:
    """Angle about and height along a part's axis (for prints on solids of revolution)."""
    from graspnet_affordance.synthetic.solids import frame_along

    q = (xyz - np.asarray(origin, float)) @ frame_along(axis)
    return np.arctan2(q[:, 1], q[:, 0]), q[:, 2]


def _slab_coords(p: dict, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A slab part's outline-plane coordinates (a, b) and the offset c along its thickness."""
    u, w = (np.asarray(x, float) for x in p.get("axes", ((1.0, 0, 0), (0, 1.0, 0))))
    q = xyz - np.asarray(p.get("origin", (0.0, 0.0, 0.0)), float)
    return q @ u, q @ w, q @ np.cross(u, w)


def _print_on(p: dict, xyz: np.ndarray, base: np.ndarray, colours: dict, seed: int) -> np.ndarray:
    """``base`` with the part's print (``p["print"]``; ``"pattern"``: the object's ``colours["pattern"]``)."""
    kind = p.get("print")
    if kind == "pattern":
        kind = colours.get("pattern", "band")
    accent, ink = np.asarray(colours["accent"], float), np.asarray(colours.get("ink", (0.08, 0.08, 0.1)), float)
    paper = colours.get("paper", (0.94, 0.93, 0.88))
    out = base.copy()
    if kind in ("label", "band", "dots", "stripes") and p["kind"] == "slab":
        a, b, c = _slab_coords(p, xyz)
        z0, z1 = p.get("print_span", (0.3, 0.7))
        lo, hi = np.min(np.asarray(p["outline"])[:, 0]), np.max(np.asarray(p["outline"])[:, 0])
        s, t = (a - lo) / (hi - lo) * 1.25 - 0.125, (b - z0) / max(z1 - z0, 1e-9)
        on = (np.abs(c) > 0.5 * p["thickness"] - 1e-4) & (t >= 0) & (t < 1) & (s >= 0) & (s < 1)
        out[on] = printed_label(s[on], t[on], seed, paper, ink, accent)
    elif kind in ("label", "band", "dots", "stripes"):
        ang, z = _cyl(xyz, p.get("origin", (0.0, 0.0, 0.0)), p.get("axis", (0.0, 0.0, 1.0)))
        z0, z1 = p.get("print_span", (0.3, 0.7))
        t, s = (z - z0) / max(z1 - z0, 1e-9), (ang + np.pi) / (2 * np.pi)
        on = (t >= 0) & (t < 1)
        if kind == "label":
            front = on & (np.abs(np.sin(0.5 * (ang + 0.5 * np.pi))) < 0.8)  # a wrap-around label facing -y
            out[front] = printed_label(s[front] * 2.5 % 1.0, t[front], seed, paper, ink, accent)
        elif kind == "band":
            out[on & ((t < 0.22) | (t > 0.78))] = accent
        elif kind == "dots":
            out[on & ((s * 14 % 1 - 0.5) ** 2 + (t * 4 % 1 - 0.5) ** 2 < 0.08)] = accent
        else:
            out[on & (np.floor(s * 24) % 2 == 1)] = accent
    elif kind == "grain":
        ax = np.asarray(p.get("axis", (1.0, 0, 0)), float)
        ax = ax / np.linalg.norm(ax)
        along = xyz @ ax
        across = np.linalg.norm(xyz - np.outer(along, ax), axis=1)
        out = wood(along, across * 4.0, seed, base=tuple(base[0]) if len(base) else (0.5, 0.35, 0.2), board=1.0)
    elif kind == "panels":
        ang, _ = _cyl(xyz, p.get("origin", (0.0, 0.0, 0.0)), (0.0, 0.0, 1.0))
        out[np.floor((ang + np.pi) / (np.pi / 3)) % 2 == 1] = accent
        out[np.abs(np.sin(3 * ang)) < 0.06] *= 0.35
    return out


def object_surface(parts: list[dict], colours: dict, seed: int = 0) -> Callable:
    """The surface of an object of the photo world: per part its ``material`` (``MATERIALS``; default
    plastic), colour (``colour``: a key of ``colours`` or an RGB triple; default the body colour) and print."""
    base, gloss = [], []
    for p in parts:
        c = p.get("colour", "body")
        m = MATERIALS[p.get("material", "plastic")]
        base.append(m.tint * np.asarray(colours[c] if isinstance(c, str) else c, float))
        gloss.append((m.specular, m.shininess))

    def surface(part, xyz):
        alb = np.zeros((len(part), 3))
        gl = np.zeros((len(part), 2))
        for k, p in enumerate(parts):
            sel = part == k
            if sel.any():
                b = np.broadcast_to(base[k], (int(sel.sum()), 3)).copy()
                alb[sel] = _print_on(p, xyz[sel], b, colours, seed + 31 * k)
                gl[sel] = gloss[k]
        return alb, gl

    return surface


def plain_surface(colour, material: str = "plastic") -> Callable:
    """One colour and one material everywhere."""
    c, m = np.asarray(colour, float), MATERIALS[material]

    def surface(part, xyz):
        return np.broadcast_to(c, (len(part), 3)), np.broadcast_to([m.specular, m.shininess], (len(part), 2))

    return surface
