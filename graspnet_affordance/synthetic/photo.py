"""The photo world's renderer (``SyntheticSpec.world="photo"``): closer to photographs than the primitive one.

The scene is drawn into a supersampled G-buffer (``PhotoLook.supersample`` samples per pixel and axis): per
sample the surface label, depth, world position, the ambient and the direct light terms, and the light's
visibility. Shading is Blinn-Phong with one directional light (a diffuse and a specular term, smooth vertex
normals) and a hemisphere ambient; shadows come from a shadow map of every drawn layer (objects, hands,
distractors; back faces drawn from the light) filtered percentage-closer with a penumbra that widens with
the distance to the occluder (a light of ``light_radius_deg``), so shadows are soft and harden at contact.
The G-buffer is box-filtered to the image size (anti-aliasing), blurred slightly (optics) and given
signal-dependent sensor noise (read noise plus shot noise), deterministic per image seed.

A frame keeps its G-buffer, so a later layer (the hand) is drawn over it exactly as the primitive renderer
draws the grasp image over the object image: both images agree wherever the hand and its shadow do not
reach, up to noise. The shadow map's texels lie on one fixed lattice in light space, so adding an occluder
changes the visibility only where its own shadow can fall.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from graspnet_affordance.synthetic import render as R
from graspnet_affordance.synthetic import solids as S
from graspnet_affordance.synthetic import textures as T

__all__ = ["PhotoLook", "PhotoScene", "PhotoRenderer", "GBuffer", "photo_hand_mesh", "flat_normals", "distractor_item",
           "skin_surface"]


@dataclass(frozen=True)
class PhotoLook:
    """The photo world's rendering settings."""

    supersample: int = 2  # samples per pixel along each axis (box-filtered: anti-aliasing)
    ambient: float = 0.3  # share of the light that is ambient
    sky: float = 0.45  # how much darker the ambient is on surfaces facing down than up (hemisphere light)
    light_colour: tuple[float, float, float] = (1.0, 0.97, 0.92)
    light_radius_deg: float = 2.5  # angular radius of the light: penumbra width per metre to the occluder
    shadow_texel: float = 0.0015  # metres, the shadow map's lattice spacing
    shadow_search: float = 0.012  # metres, the widest penumbra (blocker search radius)
    shadow_taps: int = 10  # samples of the blocker search and of the filter each
    shadow_bias: float = 0.0015  # metres
    shadow_label: float = 0.5  # a table sample whose visibility is below this is labelled shadow
    blur_sigma: float = 0.55  # pixels, the lens's blur
    read_noise: float = 1.0  # grey levels, sensor read noise std
    shot_noise: float = 0.02  # grey levels of variance per grey level of signal
    segments: int = 40  # tessellation of the solids of revolution


@dataclass
class GBuffer:
    """Supersampled buffers (Hs, Ws): ``ambient``, ``direct`` (.., 3) light terms, ``vis`` the light's
    visibility, ``kind`` the surface label (LABEL_*), ``depth``, ``light`` (.., 3) light-space coordinates
    (u, v, depth from the light) of the surface point, and the world-frame ``occluders`` drawn so far
    (meshes with normals) that cast shadows."""

    ambient: np.ndarray
    direct: np.ndarray
    vis: np.ndarray
    kind: np.ndarray
    depth: np.ndarray
    light: np.ndarray
    occluders: list = field(default_factory=list)

    def copy(self) -> GBuffer:
        return GBuffer(self.ambient.copy(), self.direct.copy(), self.vis.copy(), self.kind.copy(), self.depth.copy(),
                       self.light.copy(), list(self.occluders))


def flat_normals(mesh: R.Mesh) -> R.Mesh:
    """A mesh without normals (a primitive solid) with one vertex per face corner and its face's normal,
    turned away from its part's centroid (outward for the convex primitives)."""
    f = mesh.faces
    v = mesh.vertices[f].reshape(-1, 3)
    g = np.cross(v[1::3] - v[0::3], v[2::3] - v[0::3])
    g /= np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
    centroid = np.zeros((mesh.part.max() + 1, 3))
    np.add.at(centroid, mesh.part, mesh.vertices[f].mean(1))
    centroid /= np.maximum(np.bincount(mesh.part, minlength=len(centroid)), 1)[:, None]
    out = np.einsum("fd,fd->f", g, v[0::3] - centroid[mesh.part]) >= 0
    g = np.where(out[:, None], g, -g)
    faces = np.arange(len(v)).reshape(-1, 3)
    n = np.repeat(g, 3, axis=0)
    return R.Mesh(v, S.orient_faces(v, faces, n), mesh.part, mesh.local[f].reshape(-1, 3), n)


def _capsule(start, end, r0: float, r1: float, segments: int):
    """A rounded rod from ``start`` to ``end`` (radius r0 to r1), a lathe with hemispherical ends."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    length = float(np.linalg.norm(end - start))
    a = np.linspace(0.0, 0.5 * np.pi, 5)
    prof = np.concatenate([np.stack([r0 * np.sin(a), r0 * (1 - np.cos(a))], -1),
                           np.stack([r1 * np.cos(a), length - r1 * (1 - np.sin(a))], -1)])
    prof[0, 0] = prof[-1, 0] = 0.0
    return S.lathe(prof, segments, start, end - start, crease_deg=80.0)


def photo_hand_mesh(reach: float, segments: int = 16) -> R.Mesh:
    """The hand of :func:`render.hand_mesh` (same frame, layout and part indices) with rounded, smooth solids:
    a rounded palm, capsule fingers and thumb, a tapered forearm."""
    palm_end, tip = 0.055, reach + 0.03
    a = np.linspace(0, 2 * np.pi, 17)[:-1]
    outline = np.stack([0.045 * np.sign(np.cos(a)) * np.abs(np.cos(a)) ** 0.4,
                        0.5 * palm_end * np.sign(np.sin(a)) * np.abs(np.sin(a)) ** 0.4 + 0.5 * palm_end], -1)
    solids = [S.slab(outline, 0.03, (0, 0, 0), ((0, 1.0, 0), (0, 0, 1.0)), crease_deg=80.0)]
    for y in (-0.033, -0.011, 0.011, 0.033):
        solids.append(_capsule([-0.01, y, palm_end - 0.005], [-0.05, 0.8 * y, tip], 0.0105, 0.0095, segments))
    solids.append(_capsule([0.012, -0.04, 0.02], [0.05, -0.01, reach + 0.015], 0.0125, 0.011, segments))
    solids.append(_capsule([0, 0, 0.012], [0, 0, -0.26], 0.028, 0.034, segments))
    meshes = [R.Mesh(v, f, np.full(len(f), k), v.copy(), n) for k, (v, f, n) in enumerate(solids)]
    return R.Mesh.concat(meshes)


@dataclass
class PhotoScene(R.TableScene):
    """The photo world's room: a wooden table with a gingham cloth under the object, a painted wall with a
    skirting board, and clutter (printed boxes, labelled cans) at the sides and the back. The camera
    placement and the light are those of :class:`render.TableScene`."""

    cloth: tuple[float, float, float, float] = (-0.24, -0.16, 0.26, 0.3)  # x0, y0, x1, y1 on the table
    front_share: float = 0.35  # share of a triplet's distractors placed in front of the target (FrontPlacement)

    def meshes(self) -> tuple[list[R.Mesh], list[Callable]]:
        rng = np.random.default_rng(self.seed)
        quad = lambda c, k: R.Mesh(np.asarray(c, float), np.array([[0, 1, 2], [0, 2, 3]]),  # noqa: E731
                                   np.full(2, k), np.asarray(c, float), None)
        x0, y0, x1, y1 = self.cloth
        room = [quad([[-1.5, -0.6, 0], [1.5, -0.6, 0], [1.5, 1.0, 0], [-1.5, 1.0, 0]], 0),
                quad([[x0, y0, 4e-4], [x1, y0, 4e-4], [x1, y1, 4e-4], [x0, y1, 4e-4]], 1),
                quad([[-1.5, 1.0, 0], [1.5, 1.0, 0], [1.5, 1.0, 1.2], [-1.5, 1.0, 1.2]], 2),
                quad([[-1.5, 0.99, 0], [1.5, 0.99, 0], [1.5, 0.99, 0.07], [-1.5, 0.99, 0.07]], 3)]
        room = [replace(m, normals=np.broadcast_to(n, (4, 3)).copy())
                for m, n in zip(room, ([0, 0, 1.0], [0, 0, 1.0], [0, -1.0, 0], [0, -1.0, 0]), strict=True)]
        seed = self.seed
        wall = np.asarray(self.wall_colour)

        def room_surface(part, xyz):
            alb = np.empty((len(part), 3))
            for k, fn in enumerate((lambda p: T.wood(p[:, 0], p[:, 1], seed),
                                    lambda p: T.fabric(p[:, 0], p[:, 1], seed),
                                    lambda p: T.plaster(p[:, 0], p[:, 2], seed, wall),
                                    lambda p: np.broadcast_to([0.85, 0.84, 0.8], (len(p), 3)))):
                sel = part == k
                if sel.any():
                    alb[sel] = fn(xyz[sel])
            gl = np.where((part == 0)[:, None], [T.MATERIALS["varnish"].specular, T.MATERIALS["varnish"].shininess],
                          [T.MATERIALS["paper"].specular, T.MATERIALS["paper"].shininess])
            return alb, gl

        meshes, surfaces = [R.Mesh.concat(room)], [room_surface]
        for _ in range(self.clutter):
            m, s, _ = distractor_item(rng)
            side = rng.choice([-1.0, 1.0])
            a = rng.uniform(0, 2 * np.pi)
            rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
            meshes.append(m.transformed(rot, np.array([side * rng.uniform(0.35, 0.65), rng.uniform(0.1, 0.6), 0.0])))
            surfaces.append(s)
        return meshes, surfaces


def distractor_item(rng: np.random.Generator, max_height: float | None = None) -> tuple[R.Mesh, Callable, float]:
    """A printed box (a book, a carton) or a labelled can standing on z = 0 at the origin, at most
    ``max_height`` tall: (mesh, surface, footprint radius)."""
    colours = {"body": rng.uniform(0.15, 0.9, 3).tolist(), "accent": rng.uniform(0.1, 0.9, 3).tolist()}
    seed = int(rng.integers(2**31))
    top = 0.22 if max_height is None else min(0.22, max_height)
    if rng.random() < 0.5:
        w, d, h = rng.uniform(0.05, 0.14), rng.uniform(0.04, 0.1), rng.uniform(min(0.04, 0.5 * top), top)
        part = {"kind": "slab", "outline": [[-w / 2, 0], [w / 2, 0], [w / 2, h], [-w / 2, h]], "thickness": d,
                "axes": ((1.0, 0, 0), (0, 0, 1.0)), "material": "paper", "print": "label",
                "print_span": (0.1, h - 0.01)}
        radius = 0.5 * float(np.hypot(w, d))
    else:
        r, h = rng.uniform(0.025, 0.045), rng.uniform(min(0.04, 0.5 * top), min(top, 0.16))
        part = {"kind": "lathe", "profile": [[0, 0], [r * 0.94, 0], [r, 0.006], [r, h - 0.006], [r * 0.94, h], [0, h]],
                "material": "metal", "colour": (0.7, 0.7, 0.72), "print": "label", "print_span": (0.1 * h, 0.9 * h)}
        radius = r
    v, f, n = R._smooth_solid(part, 24)
    mesh = R.Mesh(v, f, np.zeros(len(f), np.int64), v.copy(), n)
    return mesh, T.object_surface([part], {**colours, "paper": colours["body"]}, seed), radius


def skin_surface() -> Callable:
    """The hand's surface: the skin colour of the primitive world with a faint sheen."""
    return T.plain_surface(R.SKIN_ALBEDO, "skin")


def _interleaved(idx: np.ndarray, width: int) -> np.ndarray:
    """A per-sample rotation angle in [0, 2 pi) (interleaved gradient noise of the sample's position)."""
    x, y = idx % width, idx // width
    return 2 * np.pi * np.mod(52.9829189 * np.mod(0.06711056 * x + 0.00583715 * y, 1.0), 1.0)


_GOLDEN = np.pi * (3.0 - np.sqrt(5.0))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


@dataclass
class PhotoRenderer:
    """The photo world's :class:`render.StereoRenderer`: the same calls (``background``, ``render``,
    ``to_camera``, ``to_world``) and frames, drawn as the module docstring says.

    Args:
        P_left, P_right: (3, 4) projection matrices of points in the left camera frame.
        image_size: (width, height).
        scene: the room; its camera placement defines where the table is.
        noise_std: extra read noise (grey levels) on top of ``look.read_noise``.
        look: the rendering settings.
    """

    P_left: np.ndarray
    P_right: np.ndarray
    image_size: tuple[int, int]
    scene: PhotoScene = field(default_factory=PhotoScene)
    noise_std: float = 0.0
    look: PhotoLook = field(default_factory=PhotoLook)

    def __post_init__(self):
        s = self.look.supersample
        self.P = [np.asarray(self.P_left, float), np.asarray(self.P_right, float)]
        for P in self.P:
            if P.shape != (3, 4):
                raise ValueError(f"projection matrices must be 3x4, got {P.shape}")
        self.P_hi = [np.diag([s, s, 1.0]) @ P for P in self.P]
        self.centres = [-np.linalg.solve(P[:, :3], P[:, 3]) for P in self.P]
        W, H = self.image_size
        self.hi = (H * s, W * s)
        self.R_wc, self.p_wc = R._look_at(self.scene.camera_position, self.scene.camera_target)
        light = _unit(np.asarray(self.scene.light, float))
        a = _unit(np.cross(light, [0.0, 0.0, 1.0] if abs(light[2]) < 0.99 else [1.0, 0, 0]))
        self.light_world = light
        self.light_basis = np.stack([a, np.cross(light, a), -light], axis=1)  # world -> (u, v, depth from light)
        self.light_cam, self.up_cam = self.R_wc.T @ light, self.R_wc.T @ np.array([0.0, 0.0, 1.0])
        self._map_cache: dict = {}
        meshes, surfaces = self.scene.meshes()
        self._bg = [self._room(meshes, surfaces, view) for view in (0, 1)]
        self._bg_frames = [self._finish(gb, (self.scene.seed, 7, view)) for view, gb in enumerate(self._bg)]

    def to_camera(self, mesh: R.Mesh) -> R.Mesh:
        """A world-frame mesh (table at z = 0) in the left camera's frame."""
        return mesh.transformed(self.R_wc.T, -self.R_wc.T @ self.p_wc)

    def to_world(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) left-camera-frame points in the world frame."""
        return points @ self.R_wc.T + self.p_wc

    def _empty(self) -> GBuffer:
        Hs, Ws = self.hi
        return GBuffer(np.zeros((Hs, Ws, 3), np.float32), np.zeros((Hs, Ws, 3), np.float32),
                       np.ones((Hs, Ws), np.float32), np.zeros((Hs, Ws), np.uint8), np.full((Hs, Ws), np.inf),
                       np.zeros((Hs, Ws, 3), np.float32))

    def _room(self, meshes, surfaces, view) -> GBuffer:
        """The static background: the room (casts no shadow) and its clutter (does)."""
        gb = self._empty()
        cam = [self.to_camera(m) for m in meshes]
        new = self._draw(gb, cam, surfaces, [R.LABEL_BACKGROUND] * len(cam), view)
        gb.occluders = [_with_normals(m) for m in meshes[1:]]
        self._shadows(gb, gb.occluders, new)
        return gb

    def background(self, view: int) -> R.Frame:
        return self._bg_frames[view]

    def render(self, layers: list[tuple[R.Mesh, Callable, int]], view: int, noise_seed=None,
               over: R.Frame | None = None) -> R.Frame:
        """Draw camera-frame ``layers`` [(mesh, surface, LABEL_*)] with their shadows for ``view`` (0 left,
        1 right) over the background or over an earlier frame ``over`` of the same view. A surface may also be
        a primitive albedo function (its points get the plastic material)."""
        gb = (self._bg[view] if over is None else over.gbuffer).copy()
        if layers:
            meshes = [_with_normals(m) for m, _, _ in layers]
            new = self._draw(gb, meshes, [s for _, s, _ in layers], [lv for _, _, lv in layers], view)
            world = [m.transformed(self.R_wc, self.p_wc) for m in meshes]
            gb.occluders = gb.occluders + world
            self._shadows(gb, world, new)
        return self._finish(gb, noise_seed)

    def _draw(self, gb: GBuffer, meshes: list[R.Mesh], surfaces: list[Callable], labels: list[int], view: int):
        """Rasterise camera-frame meshes into ``gb`` (in place); returns the (Hs * Ws,) mask of drawn samples."""
        mesh = R.Mesh.concat([_with_normals(m) for m in meshes])
        tri = mesh.vertices[mesh.faces]
        g = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        keep = np.flatnonzero(np.einsum("fd,fd->f", g, tri.mean(1) - self.centres[view]) < 0)  # front faces
        h = mesh.vertices @ self.P_hi[view][:, :3].T + self.P_hi[view][:, 3]
        w = h[:, 2]
        xy = h[:, :2] / np.where(np.abs(w) < 1e-12, 1e-12, w)[:, None]
        drawn = np.zeros(gb.depth.size, bool)
        frag = R.fragments(xy, w, mesh.faces[keep], gb.depth)
        if frag is None or not len(frag[0]):
            return drawn
        hit, f, b, z = frag
        f = keep[f]
        drawn[hit] = True
        corners = mesh.faces[f]
        which = np.searchsorted(np.cumsum([0] + [len(m.faces) for m in meshes]), f, side="right") - 1
        xyz = np.einsum("nk,nkd->nd", b, mesh.local[corners])
        albedo, gloss = np.zeros((len(f), 3)), np.zeros((len(f), 2))
        for k, fn in enumerate(surfaces):
            sel = which == k
            if sel.any():
                albedo[sel], gloss[sel] = _surface(fn, mesh.part[f[sel]], xyz[sel])
        p = np.einsum("nk,nkd->nd", b, mesh.vertices[corners])
        n = _unit(np.einsum("nk,nkd->nd", b, mesh.normals[corners]))
        amb, direct = self._shade(p, n, albedo, gloss, view)
        gb.ambient.reshape(-1, 3)[hit] = amb
        gb.direct.reshape(-1, 3)[hit] = direct
        gb.vis.reshape(-1)[hit] = 1.0
        gb.kind.reshape(-1)[hit] = np.asarray(labels, np.uint8)[which]
        gb.depth.reshape(-1)[hit] = z
        gb.light.reshape(-1, 3)[hit] = self.to_world(p) @ self.light_basis
        return drawn

    def _shade(self, p, n, albedo, gloss, view):
        """Per sample: the ambient (hemisphere) and the direct (Lambert + Blinn-Phong) terms, (N, 3) each."""
        lk = self.look
        v = _unit(self.centres[view] - p)
        n = np.where((np.einsum("nd,nd->n", n, v) < 0)[:, None], _unit(n - 2 * np.einsum("nd,nd->n", n, v)[:, None]
                                                                       * v), n)  # no normal turned from the eye
        ndl = np.clip(n @ self.light_cam, 0.0, 1.0)
        nh = np.clip(np.einsum("nd,nd->n", n, _unit(v + self.light_cam)), 0.0, 1.0)
        spec = gloss[:, 0] * nh ** gloss[:, 1] * np.clip(4.0 * ndl, 0.0, 1.0)
        sky = 1.0 - 0.5 * lk.sky * (1.0 - n @ self.up_cam)
        light = np.asarray(lk.light_colour)
        amb = lk.ambient * albedo * sky[:, None]
        direct = ((1 - lk.ambient) * albedo * ndl[:, None] + spec[:, None]) * light
        return amb, direct

    def _shadows(self, gb: GBuffer, new_occluders: list[R.Mesh], new: np.ndarray) -> None:
        """Recompute the light's visibility (in place) of the samples just drawn and of those the new
        occluders' shadows can reach: within the widest penumbra of a texel they cover. Every such sample
        lies within the new occluders' light-space box grown by that penumbra, so one shadow map over that
        box serves them all, and both views (it is cached)."""
        if not gb.occluders or not new_occluders:
            return
        lk = self.look
        luv = gb.light.reshape(-1, 3)
        dmap, i0, reach, coarse = self._maps(new_occluders, gb.occluders)
        lo = i0 * lk.shadow_texel
        hi = lo + np.array(dmap.shape[::-1]) * lk.shadow_texel
        u, v = luv[:, 0], luv[:, 1]
        near = np.flatnonzero((u >= lo[0]) & (u < hi[0]) & (v >= lo[1]) & (v < hi[1]))
        cell = np.floor(luv[near, :2] / (coarse * lk.shadow_texel)).astype(np.int64) - i0 // coarse
        cell = np.minimum(np.maximum(cell, 0), np.array(reach.shape[::-1]) - 1)
        region = new.copy()
        region[near[reach[cell[:, 1], cell[:, 0]] > 0]] = True
        idx = np.flatnonzero(region)
        idx = idx[np.isfinite(gb.depth.reshape(-1)[idx]) & (gb.direct.reshape(-1, 3)[idx].max(1) > 0)]
        if len(idx):
            gb.vis.reshape(-1)[idx] = self._visibility(luv[idx].astype(float), dmap, i0, idx)

    def _maps(self, new_occluders: list[R.Mesh], occluders: list[R.Mesh]):
        """(shadow map of all ``occluders`` over the new ones' light-space box grown by the widest penumbra, its
        first texel's lattice index, the coarse cells within that penumbra of the new occluders, the coarse
        cell size in texels); the last few results are kept for the other view."""
        key = hashlib.blake2b(b"".join(np.ascontiguousarray(m.vertices).tobytes() for m in occluders)
                              + str(len(new_occluders)).encode(), digest_size=16).digest()
        if key in self._map_cache:
            return self._map_cache[key]
        lk = self.look
        coarse = _COARSE
        ov = np.concatenate([m.vertices for m in new_occluders]) @ self.light_basis
        span = lk.shadow_search + coarse * lk.shadow_texel
        lo, hi = ov[:, :2].min(0) - span, ov[:, :2].max(0) + span
        c0 = np.floor(lo / (coarse * lk.shadow_texel)).astype(np.int64)
        lo = c0 * coarse * lk.shadow_texel  # the window starts on a coarse cell
        dmap, i0 = self._shadow_map(lo, hi, occluders, lk.shadow_texel)
        cover, _ = self._shadow_map(lo, hi, new_occluders, coarse * lk.shadow_texel)
        grow = int(np.ceil(lk.shadow_search / (coarse * lk.shadow_texel))) + 1
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow + 1, 2 * grow + 1))
        reach = cv2.dilate(np.isfinite(cover).astype(np.uint8), disc)
        if len(self._map_cache) >= _MAP_CACHE:
            self._map_cache.pop(next(iter(self._map_cache)))
        self._map_cache[key] = (dmap, i0, reach, coarse)
        return self._map_cache[key]

    def _shadow_map(self, lo_uv: np.ndarray, hi_uv: np.ndarray, occluders: list[R.Mesh], texel: float):
        """Depth from the light of the occluders' back faces on the lattice of spacing ``texel`` over
        [lo_uv, hi_uv]: (map (nv, nu), lattice index of its first texel (2,))."""
        i0 = np.floor(lo_uv / texel + 1e-9).astype(np.int64)
        i1 = np.ceil(hi_uv / texel).astype(np.int64) + 1
        occ = R.Mesh.concat(occluders)
        tri = occ.vertices[occ.faces]
        g = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        back = occ.faces[g @ self.light_world < 0]
        lv = occ.vertices @ self.light_basis
        depth = np.full((i1[1] - i0[1], i1[0] - i0[0]), np.inf)
        frag = R.fragments(lv[:, :2] / texel - i0, lv[:, 2] + _LIGHT_OFFSET, back, depth)
        if frag is not None:
            depth.reshape(-1)[frag[0]] = frag[3] - _LIGHT_OFFSET
        return depth, i0

    def _visibility(self, luvd: np.ndarray, dmap: np.ndarray, i0: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """(N,) fraction of the light seen from receivers at light coordinates ``luvd`` (N, 3): a blocker
        search over the widest penumbra, then percentage-closer filtering over the penumbra that the mean
        blocker distance gives (``light_radius_deg``); taps on a golden-angle spiral turned per sample."""
        lk = self.look
        uv, d = luvd[:, :2], luvd[:, 2]
        k = np.arange(lk.shadow_taps)
        r, a = np.sqrt((k + 0.5) / lk.shadow_taps), k * _GOLDEN
        phi = _interleaved(idx, self.hi[1])[:, None] + a[None]
        offs = np.stack([np.cos(phi), np.sin(phi)], -1) * r[None, :, None]  # (N, K, 2)

        def lookup(radius):  # a tap beyond the map sees no occluder
            pos = np.floor((uv[:, None] + radius[:, None, None] * offs) / lk.shadow_texel).astype(np.int64) - i0
            out = (pos < 0).any(-1) | (pos[..., 0] >= dmap.shape[1]) | (pos[..., 1] >= dmap.shape[0])
            return np.where(out, np.inf, dmap.take(pos[..., 1] * dmap.shape[1] + pos[..., 0], mode="clip"))

        near = lookup(np.full(len(d), lk.shadow_search))
        blocked = near < d[:, None] - lk.shadow_bias
        count = blocked.sum(1)
        vis = np.ones(len(d))
        has = count > 0
        if has.any():
            mean = np.where(blocked[has], near[has], 0.0).sum(1) / count[has]
            width = np.clip((d[has] - mean) * np.tan(np.radians(lk.light_radius_deg)), lk.shadow_texel,
                            lk.shadow_search)
            offs = offs[has]
            uv, d = uv[has], d[has]
            vis[has] = (lookup(width) >= d[:, None] - lk.shadow_bias).mean(1)
        return vis

    def _finish(self, gb: GBuffer, noise_seed) -> R.Frame:
        """Box-filter the G-buffer to the image size, label by majority, blur, add sensor noise."""
        lk, (W, H), s = self.look, self.image_size, self.look.supersample
        colour = gb.ambient + gb.vis[..., None] * gb.direct
        rgb = cv2.resize(colour, (W, H), interpolation=cv2.INTER_AREA).astype(np.float64)  # the s x s box mean
        kind = np.where((gb.kind == R.LABEL_BACKGROUND) & (gb.vis < lk.shadow_label), R.LABEL_SHADOW, gb.kind)
        share = np.stack([cv2.resize((kind == k).astype(np.float32), (W, H), interpolation=cv2.INTER_AREA)
                          for k in range(5)], -1)
        label = share.argmax(-1).astype(np.uint8)
        depth = np.minimum.reduce([gb.depth[i::s, j::s] for i in range(s) for j in range(s)])
        if lk.blur_sigma > 0:
            rgb = cv2.GaussianBlur(rgb, (0, 0), lk.blur_sigma, borderType=cv2.BORDER_REFLECT)
        noisy = rgb
        if noise_seed is not None:
            var = lk.read_noise**2 + self.noise_std**2 + lk.shot_noise * 255.0 * np.clip(rgb, 0.0, 1.0)
            noise = np.random.default_rng(noise_seed).standard_normal(rgb.shape)
            noisy = rgb + noise * np.sqrt(var) / 255.0
        return R.Frame(R._to_uint8(noisy), label, depth, rgb, gb)


_MAP_CACHE = 4  # shadow maps kept: a triplet's object and grasp layers, both views
_COARSE = 4  # texels per cell of the map that finds the samples a new occluder's shadow can reach
_LIGHT_OFFSET = 100.0  # metres added to light-space depth, so that every occluder lies in front of the "camera"


def _with_normals(mesh: R.Mesh) -> R.Mesh:
    return mesh if mesh.normals is not None else flat_normals(mesh)


def _surface(fn: Callable, part: np.ndarray, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A surface's (albedo, gloss), or a primitive albedo function's albedo with the plastic material."""
    out = fn(part, xyz)
    if isinstance(out, tuple):
        return out
    m = T.MATERIALS["plastic"]
    return out, np.broadcast_to([m.specular, m.shininess], (len(part), 2))
