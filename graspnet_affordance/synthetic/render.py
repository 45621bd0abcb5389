"""A small z-buffered triangle rasteriser for the synthetic image triplets (seed §4.1, Fig. 4.2).

Every grasp sample of the OUGD comes with three stereo pairs: the background,
the object alone and the object grasped by the hand. This module draws them
from the calibrated rig of a data set: the category geometry of
``synthetic.objects`` tessellated into triangle meshes with per-object colours and
texture (stripes, a label), a table with clutter as background, and a
skin-coloured hand and forearm at the sample's hand pose. Shading is
Lambertian with one directional light; object and hand cast shadows on the
table (the reason Algorithm 1 needs a shadow colour model).

The rasteriser is vectorised over triangles and pixels: every triangle's
bounding box is expanded into candidate fragments at once, barycentric tests
and perspective-correct depth are array operations, and the nearest fragment
per pixel is found by one sort. Texture is evaluated per pixel from
perspective-correct interpolated mesh coordinates.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Mesh", "Frame", "TableScene", "StereoRenderer", "object_mesh", "hand_mesh", "rasterize", "fragments",
           "standing_mesh", "place_distractors", "FrontPlacement", "LABEL_BACKGROUND", "LABEL_OBJECT", "LABEL_HAND",
           "LABEL_SHADOW", "LABEL_CLUTTER", "SKIN_ALBEDO"]

LABEL_BACKGROUND, LABEL_OBJECT, LABEL_HAND, LABEL_SHADOW, LABEL_CLUTTER = 0, 1, 2, 3, 4
SKIN_ALBEDO = np.array([0.86, 0.63, 0.50])
_NEAR = 0.05  # metres; triangles closer to a camera than this are dropped


@dataclass
class Mesh:
    """A triangle mesh: ``vertices`` (V, 3), ``faces`` (F, 3) int, ``part`` (F,) int part index,
    ``local`` (V, 3) coordinates in the mesh's own frame (texture is a function of them), and optionally
    ``normals`` (V, 3) outward unit vertex normals with faces wound to agree (the photo world's solids,
    ``synthetic.solids``; the primitive world's meshes have none)."""

    vertices: np.ndarray
    faces: np.ndarray
    part: np.ndarray
    local: np.ndarray
    normals: np.ndarray | None = None

    @staticmethod
    def concat(meshes: list[Mesh]) -> Mesh:
        offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
        normals = (np.concatenate([m.normals for m in meshes]) if all(m.normals is not None for m in meshes)
                   else None)
        return Mesh(np.concatenate([m.vertices for m in meshes]),
                    np.concatenate([m.faces + o for m, o in zip(meshes, offsets, strict=True)]),
                    np.concatenate([m.part for m in meshes]), np.concatenate([m.local for m in meshes]), normals)

    def transformed(self, R: np.ndarray, t: np.ndarray) -> Mesh:
        """The mesh with vertices x -> R x + t (``local`` kept, so texture sticks to the surface)."""
        return Mesh(self.vertices @ R.T + t, self.faces, self.part, self.local,
                    None if self.normals is None else self.normals @ R.T)


def _grid_faces(rows: int, cols: int, wrap: bool = True) -> np.ndarray:
    """Two triangles per quad of a rows x cols vertex grid (columns wrap around for solids of revolution)."""
    r, c = np.meshgrid(np.arange(rows - 1), np.arange(cols if wrap else cols - 1), indexing="ij")
    a, b = r * cols + c, r * cols + (c + 1) % cols
    d, e = a + cols, b + cols
    return np.concatenate([np.stack([a, b, e], -1).reshape(-1, 3), np.stack([a, e, d], -1).reshape(-1, 3)])


def _fan(centre: int, ring: np.ndarray) -> np.ndarray:
    return np.stack([np.full(len(ring), centre), ring, np.roll(ring, -1)], -1)


def _revolve(radii, heights, seg: int) -> tuple[np.ndarray, np.ndarray]:
    radii, heights = np.asarray(radii, float), np.asarray(heights, float)
    th = 2 * np.pi * np.arange(seg) / seg
    v = np.stack([radii[:, None] * np.cos(th), radii[:, None] * np.sin(th),
                  np.broadcast_to(heights[:, None], (len(radii), seg))], -1).reshape(-1, 3)
    f = [_grid_faces(len(radii), seg)]
    n = len(v)
    v = np.concatenate([v, [[0, 0, heights[0]], [0, 0, heights[-1]]]])  # caps close the solid
    f += [_fan(n, np.arange(seg)), _fan(n + 1, (len(radii) - 1) * seg + np.arange(seg))]
    return v, np.concatenate(f)


def _sphere(radius: float, centre_z: float, seg: int) -> tuple[np.ndarray, np.ndarray]:
    phi = np.linspace(-0.5 * np.pi, 0.5 * np.pi, seg // 2 + 1)[1:-1]
    v, f = _revolve(radius * np.cos(phi), centre_z + radius * np.sin(phi), seg)
    v[-2:, 2] = centre_z - radius, centre_z + radius  # fan centres become the poles
    return v, f


def _frame_along(axis: np.ndarray) -> np.ndarray:
    """(3, 3) rotation whose third column is the unit ``axis``."""
    w = axis / np.linalg.norm(axis)
    u = np.cross(w, [1.0, 0, 0] if abs(w[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(w, u), w], axis=1)


def _cylinder(start, end, radius: float, seg: int, end_radius: float | None = None):
    start, end = np.asarray(start, float), np.asarray(end, float)
    length = np.linalg.norm(end - start)
    v, f = _revolve([radius, radius if end_radius is None else end_radius], [0.0, length], seg)
    return v @ _frame_along(end - start).T + start, f


def _box(centre, size) -> tuple[np.ndarray, np.ndarray]:
    corners = (np.array(np.meshgrid([-.5, .5], [-.5, .5], [-.5, .5], indexing="ij")).reshape(3, -1).T
               * np.asarray(size, float) + np.asarray(centre, float))
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    f = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    return corners, f


def _tube(centre, radius: float, tube: float, normal, arc, seg: int):
    """A torus arc: the handle of a mug, a trigger. Angle 0 points along the in-plane direction
    closest to +x and angles grow towards ``e1 x normal`` (so a y-normal arc [-90, 90] spans -z..+z)."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    e1 = np.array([1.0, 0, 0]) - n * n[0]
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.array([0, 1.0, 0]) - n * n[1]
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(e1, n)
    th = np.radians(np.linspace(arc[0], arc[1], max(4, seg * int(abs(arc[1] - arc[0])) // 360 + 2)))
    ph = 2 * np.pi * np.arange(seg // 2) / (seg // 2)
    d = np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2  # (A, 3) ring directions
    v = (np.asarray(centre, float) + (radius + tube * np.cos(ph))[None, :, None] * d[:, None]
         + tube * np.sin(ph)[None, :, None] * n).reshape(-1, 3)
    return v, _grid_faces(len(th), len(ph))


def object_mesh(parts: list[dict], segments: int = 32) -> Mesh:
    """Tessellate an object's solids (canonical frame, see ``synthetic.objects``) into one mesh.

    Returns a :class:`Mesh` with ``part`` the index of each face's solid in ``parts``
    and ``local`` the canonical coordinates.
    """
    meshes = []
    for k, p in enumerate(parts):
        kind = p["kind"]
        if kind == "revolve" and p.get("sphere"):
            v, f = _sphere(p["radii"][0], p["heights"][0], segments)
        elif kind == "revolve":
            v, f = _revolve(p["radii"], p["heights"], segments)
        elif kind == "box":
            v, f = _box(p["centre"], p["size"])
        elif kind == "cylinder":
            v, f = _cylinder(p["start"], p["end"], p["radius"], segments)
        elif kind == "tube":
            v, f = _tube(p["centre"], p["radius"], p["tube"], p["normal"], p["arc"], segments)
        elif kind in _SMOOTH_KINDS:
            v, f, n = _smooth_solid(p, segments)
            meshes.append(Mesh(v, f, np.full(len(f), k), v.copy(), n))
            continue
        else:
            raise ValueError(f"unknown solid kind {kind!r} in part {k}")
        meshes.append(Mesh(v, f, np.full(len(f), k), v.copy()))
    return Mesh.concat(meshes)


_SMOOTH_KINDS = ("lathe", "torus", "slab")


def _smooth_solid(p: dict, segments: int):
    """The photo world's solids with normals (``synthetic.solids``)."""
    from graspnet_affordance.synthetic import solids

    if p["kind"] == "lathe":
        return solids.lathe(p["profile"], segments, p.get("origin", (0.0, 0.0, 0.0)), p.get("axis", (0.0, 0.0, 1.0)))
    if p["kind"] == "torus":
        return solids.torus(p["centre"], p["radius"], p["tube"], p["normal"], p["arc"], segments,
                            p.get("tube_ratio", 1.0), p.get("caps", True))
    return solids.slab(p["outline"], p["thickness"], p.get("origin", (0.0, 0.0, 0.0)),
                       p.get("axes", ((1.0, 0, 0), (0, 1.0, 0))))


def hand_mesh(reach: float, segments: int = 12) -> Mesh:
    """A hand and forearm in the hand frame (origin at the wrist sensor, +z approach, +x thumb).

    Palm box, four fingers closing in towards the grasp centre ``(0, 0, reach)`` from the side
    opposite the thumb, the thumb from the +x side, and a forearm going back from the wrist.
    Part indices: 0 palm, 1-4 fingers, 5 thumb, 6 forearm.
    """
    palm_end = 0.055
    tip = reach + 0.03
    solids = [_box([0, 0, 0.5 * palm_end], [0.03, 0.09, palm_end])]
    # Fingers and thumb open wide enough to pass outside the objects' grasped parts (radii up to
    # about 5 cm), so the hand wraps the part from both sides instead of vanishing inside it.
    for y in (-0.033, -0.011, 0.011, 0.033):
        solids.append(_cylinder([-0.01, y, palm_end - 0.005], [-0.05, 0.8 * y, tip], 0.01, segments))
    solids.append(_cylinder([0.012, -0.04, 0.02], [0.05, -0.01, reach + 0.015], 0.012, segments))
    solids.append(_cylinder([0, 0, 0.01], [0, 0, -0.26], 0.028, segments, end_radius=0.034))
    return Mesh.concat([Mesh(v, f, np.full(len(f), k), v.copy()) for k, (v, f) in enumerate(solids)])


def rasterize(xy: np.ndarray, depth: np.ndarray, faces: np.ndarray, zbuffer: np.ndarray):
    """Nearest visible triangle per pixel.

    Args:
        xy: (V, 2) pixel coordinates of the vertices (pixel centres at integer + 0.5).
        depth: (V,) depth of the vertices along the optical axis (> 0 in front of the camera).
        faces: (F, 3) vertex indices.
        zbuffer: (H, W) depth already drawn; only nearer fragments are kept.
    Returns:
        face (H, W) int (-1 where nothing nearer was drawn), bary (H, W, 3) perspective-correct
        barycentric weights, depth (H, W) updated depth buffer.
    """
    H, W = zbuffer.shape
    face_out = np.full((H, W), -1, np.int64)
    bary_out = np.zeros((H, W, 3))
    z_out = zbuffer.copy()
    frag = fragments(xy, depth, faces, zbuffer)
    if frag is None:
        return face_out, bary_out, z_out
    pix, fid, bary, z = frag
    face_out.reshape(-1)[pix] = fid
    bary_out.reshape(-1, 3)[pix] = bary
    z_out.reshape(-1)[pix] = z
    return face_out, bary_out, z_out


def fragments(xy: np.ndarray, depth: np.ndarray, faces: np.ndarray, zbuffer: np.ndarray):
    """The visible fragments of :func:`rasterize` without its full-image buffers: (pix (N,) flat pixel index,
    face (N,), bary (N, 3), depth (N,)) of every pixel a triangle wins, or None where none does."""
    H, W = zbuffer.shape
    tz = depth[faces]
    keep = (tz > _NEAR).all(1)
    tri = xy[faces]  # (F, 3, 2)
    x0 = np.clip(np.floor(tri[..., 0].min(1) - 0.5), 0, W).astype(np.int64)
    x1 = np.clip(np.ceil(tri[..., 0].max(1) - 0.5), -1, W - 1).astype(np.int64)
    y0 = np.clip(np.floor(tri[..., 1].min(1) - 0.5), 0, H).astype(np.int64)
    y1 = np.clip(np.ceil(tri[..., 1].max(1) - 0.5), -1, H - 1).astype(np.int64)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    keep &= np.abs(area) > 1e-12
    bw, bh = np.maximum(x1 - x0 + 1, 0), np.maximum(y1 - y0 + 1, 0)
    count = np.where(keep, bw * bh, 0)
    total = int(count.sum())
    if total == 0:
        return None
    fid = np.repeat(np.arange(len(faces)), count)  # (N,) fragment -> face
    local = np.arange(total) - np.repeat(np.cumsum(count) - count, count)
    px = x0[fid] + local % bw[fid]
    py = y0[fid] + local // bw[fid]
    sx, sy = px + 0.5, py + 0.5
    # Edge functions: screen-space barycentrics, signed by the triangle's orientation.
    inv = 1.0 / area[fid]
    A, B, C = a[fid], b[fid], c[fid]
    l0 = ((B[:, 0] - sx) * (C[:, 1] - sy) - (B[:, 1] - sy) * (C[:, 0] - sx)) * inv
    l1 = ((C[:, 0] - sx) * (A[:, 1] - sy) - (C[:, 1] - sy) * (A[:, 0] - sx)) * inv
    l2 = 1.0 - l0 - l1
    eps = -1e-9  # pixel centres on a shared edge must not fall through both triangles
    inside = (l0 >= eps) & (l1 >= eps) & (l2 >= eps)
    lam = np.stack([l0, l1, l2], -1)[inside]
    fid, px, py = fid[inside], px[inside], py[inside]
    # Perspective-correct depth: 1/z is affine in screen space.
    w = lam / tz[fid]
    z = 1.0 / w.sum(1)
    pix = py * W + px
    front = z < zbuffer.reshape(-1)[pix]
    fid, pix, z, w = fid[front], pix[front], z[front], w[front]
    order = np.lexsort((z, pix))
    first = order[np.r_[True, pix[order][1:] != pix[order][:-1]]] if len(order) else order
    return pix[first], fid[first], w[first] * z[first, None], z[first]


def _look_at(position, target) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and position of a camera (x right, y down, z forward) in a z-up world."""
    z = np.asarray(target, float) - np.asarray(position, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1), np.asarray(position, float)


@dataclass
class TableScene:
    """The static background: a textured table (world z = 0), a wall behind it and clutter.

    The camera placement relative to the table is the one of the synthetic collection rig
    (camera 0.75 m in front of and 0.35 m above the table centre, looking at a point 0.12 m
    above it), so objects held about 0.15 m above the table appear above its surface.
    """

    camera_position: tuple[float, float, float] = (0.0, -0.75, 0.35)
    camera_target: tuple[float, float, float] = (0.0, 0.0, 0.12)
    light: tuple[float, float, float] = (0.35, -0.45, 1.0)  # towards the light, world frame
    table_colour: tuple[float, float, float] = (0.55, 0.42, 0.30)
    wall_colour: tuple[float, float, float] = (0.72, 0.74, 0.70)
    clutter: int = 6
    seed: int = 0
    ambient: float = 0.35

    def meshes(self) -> tuple[list[Mesh], list[Callable]]:
        """World-frame meshes of the background and their albedo functions (part, local) -> (N, 3)."""
        rng = np.random.default_rng(self.seed)
        table = Mesh(np.array([[-1.5, -0.6, 0], [1.5, -0.6, 0], [1.5, 1.0, 0], [-1.5, 1.0, 0]]),
                     np.array([[0, 1, 2], [0, 2, 3]]), np.zeros(2, np.int64), np.zeros((4, 3)))
        table.local = table.vertices.copy()
        wall = Mesh(np.array([[-1.5, 1.0, 0], [1.5, 1.0, 0], [1.5, 1.0, 1.2], [-1.5, 1.0, 1.2]]),
                    np.array([[0, 1, 2], [0, 2, 3]]), np.ones(2, np.int64), np.zeros((4, 3)))
        wall.local = wall.vertices.copy()
        tc, wc = np.asarray(self.table_colour), np.asarray(self.wall_colour)

        def room_albedo(part, xyz):
            # Wood grain on the table, a faint vertical gradient on the wall.
            grain = 0.88 + 0.12 * np.sin(70 * xyz[:, 0] + 4 * np.sin(9 * xyz[:, 1]))
            return np.where((part == 0)[:, None], tc * grain[:, None], wc * (0.9 + 0.1 * xyz[:, 2:3] / 1.2))

        meshes, albedos = [table, wall], [room_albedo, room_albedo]
        # Clutter stands at the sides and the back, never between camera and the held object.
        colours = rng.uniform(0.15, 0.9, (self.clutter, 3))
        for k in range(self.clutter):
            side = rng.choice([-1.0, 1.0])
            x, y = side * rng.uniform(0.3, 0.6), rng.uniform(0.05, 0.6)
            h = rng.uniform(0.05, 0.2)
            if rng.random() < 0.5:
                v, f = _box([x, y, 0.5 * h], [rng.uniform(0.05, 0.12), rng.uniform(0.05, 0.12), h])
            else:
                v, f = _cylinder([x, y, 0.0], [x, y, h], rng.uniform(0.025, 0.05), 20)
            meshes.append(Mesh(v, f, np.zeros(len(f), np.int64), v.copy()))
            albedos.append(lambda part, xyz, c=colours[k]: np.broadcast_to(c, (len(part), 3)))
        return meshes, albedos


def standing_mesh(mesh: Mesh) -> tuple[Mesh, float]:
    """``mesh`` moved to stand on z = 0 with its footprint centred on the z axis, and the footprint's radius."""
    lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
    centre = np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), lo[2]])
    moved = mesh.transformed(np.eye(3), -centre)
    return moved, float(np.linalg.norm(moved.vertices[:, :2], axis=1).max())


def _solid(vertices: np.ndarray, faces: np.ndarray) -> Mesh:
    return Mesh(vertices, faces, np.zeros(len(faces), np.int64), vertices.copy())


@dataclass(frozen=True)
class FrontPlacement:
    """Distractors allowed in front of the target (the photo world's clutter): each one with probability
    ``share`` stands between the camera and the target, overlapping its footprint's width, no taller than
    ``margin`` below the grasp centre ``centre`` (world (3,)): every line of sight from the cameras (above
    the table, looking down) to the grasp centre passes above it, so the grasp region stays visible while
    the target's lower part may be hidden. No distractor, in front or not, comes within ``margin`` of a
    point of ``avoid`` (world (N, 3): the hand and forearm). ``item(rng, max_height)`` makes a generic
    distractor: (standing mesh, surface, footprint radius)."""

    share: float
    centre: np.ndarray
    avoid: np.ndarray
    item: Callable
    margin: float = 0.03


def _generic_distractor(rng: np.random.Generator):
    """A box or a cylinder of a random colour standing on z = 0: (mesh, albedo, footprint radius)."""
    h, colour = rng.uniform(0.05, 0.2), rng.uniform(0.15, 0.9, 3)
    if rng.random() < 0.5:
        sx, sy = rng.uniform(0.04, 0.12, 2)
        mesh, radius = _solid(*_box([0, 0, 0.5 * h], [sx, sy, h])), 0.5 * float(np.hypot(sx, sy))
    else:
        radius = rng.uniform(0.02, 0.05)
        mesh = _solid(*_cylinder([0, 0, 0], [0, 0, h], radius, 20))

    def albedo(part, xyz, c=colour):
        return np.broadcast_to(c, (len(part), 3))

    return mesh, albedo, radius


def _clear_of(avoid: np.ndarray | None, x: float, y: float, radius: float, height: float, margin: float) -> bool:
    """Whether no point of ``avoid`` lies in the cylinder of the footprint (x, y, radius) up to ``height``,
    grown by ``margin``."""
    if avoid is None or not len(avoid):
        return True
    near = np.hypot(avoid[:, 0] - x, avoid[:, 1] - y) < radius + margin
    return not (near & (avoid[:, 2] < height + margin)).any()


def place_distractors(rng: np.random.Generator, target_world: np.ndarray, pool: list[tuple[Mesh, Callable]],
                      count: int, object_share: float = 0.5, tries: int = 20,
                      front: FrontPlacement | None = None) -> list[tuple[Mesh, Callable]]:
    """``count`` distractors standing on the table (world z = 0) beside and behind a target.

    Each distractor is, with probability ``object_share``, one of ``pool`` (meshes from
    :func:`standing_mesh` with their albedo: other categories' objects), else a box or a cylinder of a
    random colour. It stands beside the target (left or right of its footprint, up to 0.3 m behind its
    front) or behind it, never nearer to the camera (world -y) than the target's front, so it may be
    occluded by the target but never covers it; distractors do not overlap each other. With ``front``
    (:class:`FrontPlacement`) some stand in front of the target and hide part of it, and none touches the hand.

    Args:
        rng: the random source (one per triplet: the three images show the same scene).
        target_world: (V, 3) the target's vertices in the world frame (the camera looks along +y).
        pool: [(mesh, albedo)] candidate objects, each standing on z = 0 centred on the z axis.
        count: distractors to place (fewer when ``tries`` placements of one all collide).
    Returns:
        [(world-frame mesh, albedo)].
    """
    lo, hi = target_world.min(0), target_world.max(0)
    placed: list[tuple[float, float, float]] = []
    out = []
    for _ in range(count):
        cap = None if front is None else float(front.centre[2]) - front.margin
        in_front = front is not None and rng.random() < front.share and cap > 0.03
        if in_front:
            mesh, albedo, radius = front.item(rng, cap)
        elif pool and rng.random() < object_share:
            mesh, albedo = pool[rng.integers(len(pool))]
            radius = float(np.linalg.norm(mesh.vertices[:, :2], axis=1).max())
        else:
            mesh, albedo, radius = _generic_distractor(rng) if front is None else front.item(rng, None)
        height = float(mesh.vertices[:, 2].max())
        for _ in range(tries):
            x, y = _distractor_spot(rng, lo, hi, radius, in_front)
            if (all(np.hypot(x - px, y - py) > radius + pr + 0.01 for px, py, pr in placed)
                    and (front is None or _clear_of(front.avoid, x, y, radius, height, front.margin))):
                break
        else:
            continue
        placed.append((x, y, radius))
        a = rng.uniform(0, 2 * np.pi)
        R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
        out.append((mesh.transformed(R, np.array([x, y, 0.0])), albedo))
    return out


def _distractor_spot(rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray, radius: float,
                     in_front: bool) -> tuple[float, float]:
    """A footprint centre beside, behind or (``in_front``) in front of the target's box [lo, hi]."""
    cx, cy = 0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])
    half_x, half_y = 0.5 * (hi[0] - lo[0]), 0.5 * (hi[1] - lo[1])
    if in_front:
        return cx + rng.uniform(-1.0, 1.0) * half_x, lo[1] - radius - rng.uniform(0.02, 0.15)
    if rng.random() < 0.6:  # beside
        side = rng.choice([-1.0, 1.0])
        return cx + side * (half_x + radius + rng.uniform(0.01, 0.25)), cy + rng.uniform(-half_y + radius, 0.3)
    return cx + rng.uniform(-0.25, 0.25), cy + half_y + radius + rng.uniform(0.02, 0.3)  # behind


def object_albedo(parts: list[dict], colours: dict) -> Callable:
    """Per-pixel albedo of an object: body colour with accent stripes and a light label on the
    body solids, accent colour on the other solids (handles, caps, triggers, heads)."""
    body, accent = np.asarray(colours["body"], float), np.asarray(colours["accent"], float)
    stripes = int(colours.get("stripes", 0))
    label = np.array([0.93, 0.92, 0.86])
    info = []
    for p in parts:
        v = object_mesh([p], 16).vertices
        lo, hi = v.min(0), v.max(0)
        ax = int(np.argmax(hi - lo))  # stripes run across the solid's longest extent
        info.append((p.get("name") == "body" or len(parts) == 1 or p["kind"] == "revolve", lo, hi, ax))

    def albedo(part, xyz):
        out = np.broadcast_to(accent, (len(part), 3)).copy()
        for k, (is_body, lo, hi, ax) in enumerate(info):
            sel = part == k
            if not sel.any() or not is_body:
                continue
            p = xyz[sel]
            t = (p[:, ax] - lo[ax]) / max(hi[ax] - lo[ax], 1e-9)
            c = np.broadcast_to(body, (len(p), 3)).copy()
            if stripes:
                band = np.floor(t * (2 * stripes + 1)).astype(int) % 2 == 1
                c[band] = accent
            # A label patch around the middle, on the side facing canonical -y.
            o1, o2 = [i for i in range(3) if i != ax]
            mid = 0.5 * (lo + hi)
            ang = np.arctan2(p[:, o2] - mid[o2], p[:, o1] - mid[o1])
            on = (np.abs(t - 0.5) < 0.16) & (np.abs(np.sin(ang) + 1.0) < 0.45)
            c[on] = label
            text = on & (np.floor(t * 60).astype(int) % 4 == 0)  # dark "print" lines on the label
            c[text] = 0.25
            out[sel] = c
        return out

    return albedo


@dataclass
class Frame:
    """One rendered image: ``rgb`` (H, W, 3) uint8, ``label`` (H, W) uint8 (LABEL_*), ``depth`` (H, W),
    ``clean`` (H, W, 3) float noiseless colours in [0, 1], ``gbuffer`` the photo world's supersampled buffers
    (``synthetic.photo.GBuffer``) that a later layer is drawn over."""

    rgb: np.ndarray
    label: np.ndarray
    depth: np.ndarray
    clean: np.ndarray | None = None
    gbuffer: object | None = None


@dataclass
class StereoRenderer:
    """Renders background, object-only and grasp images for the rig's two cameras.

    Args:
        P_left, P_right: (3, 4) projection matrices of points in the left camera frame.
        image_size: (width, height).
        scene: the background; its camera placement defines where the table is.
        noise_std: std of additive sensor noise in grey levels (deterministic per image seed).
    """

    P_left: np.ndarray
    P_right: np.ndarray
    image_size: tuple[int, int]
    scene: TableScene = field(default_factory=TableScene)
    noise_std: float = 1.0
    shadow: float = 0.55  # fraction of the direct light a shadowed table point loses

    def __post_init__(self):
        self.P = [np.asarray(self.P_left, float), np.asarray(self.P_right, float)]
        W, H = self.image_size
        for P in self.P:
            if P.shape != (3, 4):
                raise ValueError(f"projection matrices must be 3x4, got {P.shape}")
        R_wc, p_wc = _look_at(self.scene.camera_position, self.scene.camera_target)
        self.R_wc, self.p_wc = R_wc, p_wc  # camera (left) in world
        light = np.asarray(self.scene.light, float)
        self.light_world = light / np.linalg.norm(light)
        self.light_cam = R_wc.T @ self.light_world
        meshes, albedos = self.scene.meshes()
        cam = [m.transformed(R_wc.T, -R_wc.T @ p_wc) for m in meshes]
        self._bg = [self._draw(cam, albedos, np.full((H, W), np.inf), np.zeros((H, W, 3)), np.zeros((H, W), np.uint8),
                               LABEL_BACKGROUND, view) for view in (0, 1)]

    def _project(self, X: np.ndarray, view: int) -> tuple[np.ndarray, np.ndarray]:
        h = X @ self.P[view][:, :3].T + self.P[view][:, 3]
        w = h[:, 2]
        return h[:, :2] / np.where(np.abs(w) < 1e-12, 1e-12, w)[:, None], w

    def _draw(self, meshes, albedos, zbuf, rgb, label, label_value, view, shade=True):
        """Rasterise camera-frame meshes over (rgb, label, zbuf); returns the updated triple."""
        mesh = Mesh.concat(meshes)
        xy, w = self._project(mesh.vertices, view)
        face, bary, z = rasterize(xy, w, mesh.faces, zbuf)
        hit = face >= 0
        if not hit.any():
            return rgb, label, z
        f = face[hit]
        offsets = np.cumsum([0] + [len(m.faces) for m in meshes])
        which = np.searchsorted(offsets, f, side="right") - 1
        xyz = np.einsum("nk,nkd->nd", bary[hit], mesh.local[mesh.faces[f]])
        alb = np.zeros((len(f), 3))
        for k, fn in enumerate(albedos):
            sel = which == k
            if sel.any():
                alb[sel] = fn(mesh.part[f[sel]], xyz[sel])
        tri = mesh.vertices[mesh.faces[f]]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
        # Two-sided Lambertian: meshes are not guaranteed consistently wound.
        lam = np.abs(n @ self.light_cam) if shade else 1.0
        rgb, label = rgb.copy(), label.copy()
        rgb[hit] = alb * (self.scene.ambient + (1 - self.scene.ambient) * np.atleast_1d(lam)[:, None])
        label[hit] = np.asarray(label_value)[which] if np.ndim(label_value) else label_value
        return rgb, label, z

    def background(self, view: int) -> Frame:
        rgb, label, z = self._bg[view]
        return Frame(_to_uint8(rgb), label, z, rgb)

    def to_camera(self, mesh: Mesh) -> Mesh:
        """A world-frame mesh (table at z = 0) in the left camera's frame."""
        return mesh.transformed(self.R_wc.T, -self.R_wc.T @ self.p_wc)

    def to_world(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) left-camera-frame points in the world frame."""
        return points @ self.R_wc.T + self.p_wc

    def render(self, layers: list[tuple[Mesh, Callable, int]], view: int, noise_seed: int | None = None,
               over: Frame | None = None) -> Frame:
        """Draw camera-frame ``layers`` [(mesh, albedo, LABEL_*)] and their table shadows for ``view``
        (0 left, 1 right), over the background or over an earlier noiseless frame ``over`` of the same
        view (the grasp image is the object image with the hand drawn over it)."""
        if over is None:
            rgb, label, z = self._bg[view]
        else:
            rgb, label, z = over.clean, over.label, over.depth
        if layers:
            meshes = [m for m, _, _ in layers]
            rgb, label = self._shadows(meshes, view, rgb, label, z)
            rgb, label, z = self._draw(meshes, [a for _, a, _ in layers], z, rgb, label,
                                       np.array([lv for _, _, lv in layers]), view)
        noisy = rgb
        if self.noise_std > 0 and noise_seed is not None:
            noise = np.random.default_rng(noise_seed).standard_normal(rgb.shape, dtype=np.float32)
            noisy = rgb + noise * np.float32(self.noise_std / 255.0)
        return Frame(_to_uint8(noisy), label, z, rgb)

    def _shadows(self, meshes, view, rgb, label, bg_z):
        """Darken table pixels that the meshes shadow: vertices projected along the light onto z = 0."""
        mesh = Mesh.concat(meshes)
        world = mesh.vertices @ self.R_wc.T + self.p_wc
        lz = self.light_world[2]
        flat = world - self.light_world * (world[:, 2:3] / lz)
        flat[:, 2] = 1e-4  # just above the table so it wins the depth test there
        cam = (flat - self.p_wc) @ self.R_wc
        xy, w = self._project(cam, view)
        face, _, z = rasterize(xy, w, mesh.faces, np.full(bg_z.shape, np.inf))
        on_table = (face >= 0) & (z <= bg_z * (1 + 1e-3)) & (label == LABEL_BACKGROUND)
        rgb = rgb.copy()
        table_lit = self.scene.ambient + (1 - self.scene.ambient) * abs(self.light_world[2])
        rgb[on_table] *= (table_lit - self.shadow * (1 - self.scene.ambient) * abs(self.light_world[2])) / table_lit
        label = label.copy()
        label[on_table] = LABEL_SHADOW
        return rgb, label


def _to_uint8(rgb: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8)
