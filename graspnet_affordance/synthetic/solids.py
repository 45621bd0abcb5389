"""Smooth solids with outward vertex normals for the photo world (``SyntheticSpec.world="photo"``).

Each builder returns ``(vertices (V, 3), faces (F, 3), normals (V, 3))`` with faces wound so that their
geometric normal agrees with the vertex normals (outward): the renderer culls faces turned away from the
camera and draws the back faces into its shadow map. Normals are smooth along a surface and split at creases
(profile or outline corners sharper than ``crease_deg``), so a cylinder's side is shaded smoothly while its
rim stays a sharp edge, as in a photograph.

Kinds (the ``kind`` of a part dict, see ``synthetic.objects``):

* ``lathe``: a profile ``[[r, z], ...]`` revolved about an axis (``origin``, ``axis``; default the z axis);
  profile ends on the axis (r = 0) close the solid; a profile that goes up the outside, over a rim and down
  the inside makes a hollow vessel.
* ``torus``: a torus arc (handles, triggers, bails), ``centre``, ``radius``, ``tube``, ``normal``, ``arc``
  (degrees, the angle convention of the primitive ``tube``), optional ``tube_ratio`` (cross-section height
  over width, out of the arc's plane) and rounded end caps.
* ``slab``: an outline ``[[a, b], ...]`` (star-shaped about its mean) in the plane of ``axes`` (two 3-vectors)
  through ``origin``, extruded by ``thickness`` along their cross product (blades, hammer heads, grips).
"""

from __future__ import annotations

import numpy as np

__all__ = ["lathe", "torus", "slab", "orient_faces", "CREASE_DEG"]

CREASE_DEG = 35.0  # profile or outline corners turning by more than this are sharp edges


def _unit(v: np.ndarray, axis: int = -1) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=axis, keepdims=True), 1e-12)


def frame_along(axis) -> np.ndarray:
    """(3, 3) rotation whose third column is the unit ``axis`` (the rasteriser's ``_frame_along``)."""
    w = _unit(np.asarray(axis, float))
    u = _unit(np.cross(w, [1.0, 0, 0] if abs(w[0]) < 0.9 else [0, 1.0, 0]))
    return np.stack([u, np.cross(w, u), w], axis=1)


def orient_faces(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """``faces`` with each triangle's winding flipped where its geometric normal opposes its vertex normals."""
    t = vertices[faces]
    g = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    flip = np.einsum("fd,fd->f", g, normals[faces].sum(1)) < 0
    out = faces.copy()
    out[flip] = faces[flip][:, [0, 2, 1]]
    return out


def _grid(rows: int, cols: int, wrap: bool) -> np.ndarray:
    r, c = np.meshgrid(np.arange(rows - 1), np.arange(cols if wrap else cols - 1), indexing="ij")
    a, b = r * cols + c, r * cols + (c + 1) % cols
    return np.concatenate([np.stack([a, b, b + cols], -1).reshape(-1, 3),
                           np.stack([a, b + cols, a + cols], -1).reshape(-1, 3)])


def _runs(points: np.ndarray, closed: bool, crease_deg: float) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Split a 2-D polyline at its creases: per smooth run its points (n, 2) and vertex normals (n, 2).

    Segment normals are the tangents turned clockwise (outward for a profile running up the outside of a
    solid, and for an outline running counter-clockwise); a vertex inside a run takes the mean of its two
    segments' normals. A closed outline without creases is one run whose last point repeats its first."""
    m = len(points)
    nseg = m if closed else m - 1
    t = _unit(points[(np.arange(nseg) + 1) % m] - points[:nseg])
    seg_n = np.stack([t[:, 1], -t[:, 0]], -1)
    inner = np.arange(m) if closed else np.arange(1, m - 1)  # vertices between two segments
    cos_turn = np.einsum("sd,sd->s", t[(inner - 1) % nseg], t[inner % nseg])
    cuts = inner[cos_turn < np.cos(np.radians(crease_deg))]
    if closed and not len(cuts):
        seg = np.r_[np.arange(nseg), 0]
        vn = _unit(seg_n[seg] + seg_n[(seg - 1) % nseg])
        return [points[seg % m]], [vn]
    starts = cuts if closed else np.r_[0, cuts]
    ends = np.r_[cuts[1:], cuts[0] + m] if closed else np.r_[cuts, m - 1]
    pts, nrm = [], []
    for s0, e0 in zip(starts, ends, strict=True):
        seg = np.arange(s0, e0) % nseg
        vn = np.vstack([seg_n[seg[:1]], _unit(seg_n[seg[:-1]] + seg_n[seg[1:]]), seg_n[seg[-1:]]])
        pts.append(points[np.arange(s0, e0 + 1) % m])
        nrm.append(vn)
    return pts, nrm


def _resample(pts: np.ndarray, nrm: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """A run with every segment longer than ``step`` cut into equal pieces (points and normals interpolated),
    so that no triangle is much longer than wide (the rasteriser's cost is its bounding box)."""
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    pieces = np.maximum(np.ceil(seg / step).astype(int), 1)
    t = np.concatenate([k + np.arange(n) / n for k, n in enumerate(pieces)] + [[len(seg)]])
    k = np.minimum(np.floor(t).astype(int), len(seg) - 1)
    f = (t - k)[:, None]
    return pts[k] * (1 - f) + pts[k + 1] * f, _unit(nrm[k] * (1 - f) + nrm[k + 1] * f)


def lathe(profile, segments: int, origin=(0.0, 0.0, 0.0), axis=(0.0, 0.0, 1.0),
          crease_deg: float = CREASE_DEG, step: float = 0.01) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A profile ``[[r, z], ...]`` revolved about ``axis`` through ``origin`` (see the module docstring);
    profile segments longer than ``step`` are subdivided."""
    prof = np.asarray(profile, float)
    th = 2 * np.pi * np.arange(segments) / segments
    cs = np.stack([np.cos(th), np.sin(th)], -1)
    V, F, N, off = [], [], [], 0
    for pts, nrm in zip(*_runs(prof, False, crease_deg), strict=True):
        pts, nrm = _resample(pts, nrm, step)
        v = np.concatenate([pts[:, :1, None] * cs[None], np.broadcast_to(pts[:, None, 1:], (len(pts), segments, 1))],
                           -1).reshape(-1, 3)
        n = np.concatenate([nrm[:, :1, None] * cs[None], np.broadcast_to(nrm[:, None, 1:], (len(pts), segments, 1))],
                           -1).reshape(-1, 3)
        V.append(v)
        N.append(n)
        F.append(_grid(len(pts), segments, True) + off)
        off += len(v)
    R = frame_along(axis)
    v, n = np.concatenate(V) @ R.T + np.asarray(origin, float), np.concatenate(N) @ R.T
    return v, orient_faces(v, np.concatenate(F), n), n


def torus(centre, radius: float, tube: float, normal, arc, segments: int, tube_ratio: float = 1.0,
          caps: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A torus arc with an elliptic cross-section (width ``2 tube`` in the arc's plane, height ``2 tube
    tube_ratio`` along ``normal``) and, with ``caps``, hemispherical ends."""
    n = _unit(np.asarray(normal, float))
    e1 = np.array([1.0, 0, 0]) - n * n[0]
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.array([0, 1.0, 0]) - n * n[1]
    e1 = _unit(e1)
    e2 = np.cross(e1, n)
    rings = max(4, segments * int(abs(arc[1] - arc[0])) // 360 + 2)
    th = np.radians(np.linspace(arc[0], arc[1], rings))
    ph = 2 * np.pi * np.arange(segments // 2) / (segments // 2)
    d = np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2  # (A, 3) radial directions
    cp, sp = np.cos(ph)[None, :, None], np.sin(ph)[None, :, None]
    v = np.asarray(centre, float) + (radius + tube * cp) * d[:, None] + tube * tube_ratio * sp * n
    nrm = _unit(cp * tube_ratio * d[:, None] + sp * n)
    v, nrm = v.reshape(-1, 3), nrm.reshape(-1, 3)
    faces = [_grid(rings, segments // 2, True)]
    V, N = [v], [nrm]
    if caps:
        for angle, sign in ((th[0], -1.0), (th[-1], 1.0)):
            radial = np.cos(angle) * e1 + np.sin(angle) * e2
            cv, cf, cn = _cap(np.asarray(centre, float) + radius * radial,
                              sign * (-np.sin(angle) * e1 + np.cos(angle) * e2), radial, n, tube, tube_ratio, segments)
            faces.append(cf + sum(len(x) for x in V))
            V.append(cv)
            N.append(cn)
    v, n_all = np.concatenate(V), np.concatenate(N)
    return v, orient_faces(v, np.concatenate(faces), n_all), n_all


def _cap(centre, forward, radial, normal, tube: float, ratio: float, segments: int):
    """A half ellipsoid closing a tube end: base ring in the (radial, normal) plane, bulging along ``forward``."""
    k = max(2, segments // 8)
    al = np.linspace(0.0, 0.5 * np.pi, k + 1)[:, None, None]  # 0 at the base ring, pi/2 at the tip
    ph = 2 * np.pi * np.arange(segments // 2) / (segments // 2)
    cp, sp = np.cos(ph)[None, :, None], np.sin(ph)[None, :, None]
    v = centre + np.cos(al) * (tube * cp * radial + tube * ratio * sp * normal) + np.sin(al) * tube * forward
    n = _unit(np.cos(al) * (cp * ratio * radial + sp * normal) + np.sin(al) * ratio * forward)
    return v.reshape(-1, 3), _grid(k + 1, segments // 2, True), n.reshape(-1, 3)


def slab(outline, thickness: float, origin=(0.0, 0.0, 0.0), axes=((1.0, 0, 0), (0, 1.0, 0)),
         crease_deg: float = CREASE_DEG) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An outline ``[[a, b], ...]`` (counter-clockwise, star-shaped about its mean) extruded by ``thickness``."""
    pts = np.asarray(outline, float)
    a, b = pts - pts.mean(0), np.roll(pts, -1, axis=0) - pts.mean(0)
    if (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum() < 0:
        pts = pts[::-1]  # counter-clockwise, so that the turned tangents point outward
    u, w = np.asarray(axes[0], float), np.asarray(axes[1], float)
    nz = _unit(np.cross(u, w))
    o = np.asarray(origin, float)
    to3 = lambda p2, z: o + p2[:, :1] * u + p2[:, 1:] * w + z * nz  # noqa: E731
    V, F, N, off = [], [], [], 0
    for run, nrm in zip(*_runs(pts, True, crease_deg), strict=True):
        v = np.concatenate([to3(run, -0.5 * thickness), to3(run, 0.5 * thickness)])
        n3 = nrm[:, :1] * u + nrm[:, 1:] * w
        V.append(v)
        N.append(np.concatenate([n3, n3]))
        F.append(_strip(len(run)) + off)
        off += len(v)
    centre = pts.mean(0, keepdims=True)
    for z, s in ((-0.5 * thickness, -1.0), (0.5 * thickness, 1.0)):  # the two faces, fans about the mean
        ring = to3(np.vstack([centre, pts]), z)
        V.append(ring)
        N.append(np.broadcast_to(s * nz, ring.shape))
        k = np.arange(len(pts))
        F.append(np.stack([np.zeros_like(k), 1 + k, 1 + (k + 1) % len(pts)], -1) + off)
        off += len(ring)
    v, n = np.concatenate(V), np.concatenate(N)
    return v, orient_faces(v, np.concatenate(F), n), n


def _strip(n: int) -> np.ndarray:
    """Two triangles per segment of an open run of ``n`` points duplicated at two heights (rows 0 and 1)."""
    a = np.arange(n - 1)
    return np.concatenate([np.stack([a, a + 1, a + 1 + n], -1), np.stack([a, a + 1 + n, a + n], -1)])
