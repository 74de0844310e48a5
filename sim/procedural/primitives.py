"""Primitive generators: box, cylinder, cone, sphere, plane. Prefab frame: z-up, base at z = 0.

The unit meshes come from :mod:`sim.procedural.templates` (trimesh's own output, stored), so
making primitives does not import trimesh; each generator equals its ``trimesh.creation``
counterpart byte for byte (tests/test_procedural_templates.py). Extrusions and polygon
triangulations go through :mod:`sim.procedural.earcut` (trimesh's earcut path, bit for bit,
without importing trimesh: tests/test_procedural_earcut.py).
"""
from __future__ import annotations

import numpy as np

from ..assets import generator
from ..scene import MeshData
from . import earcut as _earcut
from . import templates as _tpl


def box_mesh(size, center=(0.0, 0.0, 0.0)) -> MeshData:
    """Axis-aligned box of ``size`` (x, y, z) metres centred at ``center``."""
    V, F = _box_template()
    return MeshData(V * np.asarray(size, float) + np.asarray(center, float), F)


@generator("box")
def box(rng: np.random.Generator, size=(1.0, 1.0, 1.0), on_ground: bool = True) -> dict[str, MeshData]:
    s = np.asarray(size, float)
    return {"main": box_mesh(s, (0, 0, s[2] / 2 if on_ground else 0.0))}


@generator("cylinder")
def cylinder(rng: np.random.Generator, radius: float = 0.5, height: float = 1.0, sections: int = 16) -> dict[str, MeshData]:
    V, F = _cylinder_template(int(sections))  # z in [0, 1]
    return {"main": MeshData(V * np.array([radius, radius, height], float), F)}


@generator("cone")
def cone(rng: np.random.Generator, radius: float = 0.5, height: float = 1.0, sections: int = 16) -> dict[str, MeshData]:
    V, F = _cone_template(int(sections))
    return {"main": MeshData(V * np.array([radius, radius, height], float), F)}


@generator("sphere")
def sphere(rng: np.random.Generator, radius: float = 0.5, subdivisions: int = 2) -> dict[str, MeshData]:
    v, f = _tpl.icosphere(int(subdivisions), float(radius))
    return {"main": MeshData(v + np.array([0.0, 0.0, float(radius)]), f)}


@generator("plane")
def plane(rng: np.random.Generator, size=(10.0, 10.0), z: float = 0.0) -> dict[str, MeshData]:
    sx, sy = float(size[0]) / 2, float(size[1]) / 2
    v = np.array([[-sx, -sy, z], [sx, -sy, z], [sx, sy, z], [-sx, sy, z]])
    return {"main": MeshData(v, np.array([[0, 1, 2], [0, 2, 3]]))}


# -- shared geometry helpers for the procedural generators ------------------------------------
# Templates are trimesh.creation's unit meshes (sim.procedural.templates); the helpers below broadcast them over many
# instances with numpy, so a building's hundred windows cost one array op, not a hundred
# Trimesh objects.
import functools  # noqa: E402


@functools.lru_cache(maxsize=None)
def _box_template() -> tuple[np.ndarray, np.ndarray]:
    return _tpl.arrays("box")


@functools.lru_cache(maxsize=None)
def _cylinder_template(sections: int) -> tuple[np.ndarray, np.ndarray]:
    v, f = _tpl.arrays(f"cylinder/{int(sections)}")
    v = np.array(v)
    v[:, 2] += 0.5  # z in [0, 1]
    return v, f


@functools.lru_cache(maxsize=None)
def _cone_template(sections: int) -> tuple[np.ndarray, np.ndarray]:
    return _tpl.arrays(f"cone/{int(sections)}")


@functools.lru_cache(maxsize=None)
def _sphere_template(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    return _tpl.arrays(f"icosphere/{int(subdivisions)}")


EMPTY = MeshData(np.zeros((0, 3)), np.zeros((0, 3), np.int32))


def merge(meshes) -> MeshData:
    """Concatenate MeshData (ignoring None and empties)."""
    return MeshData.concatenate([m for m in meshes if m is not None])


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def tmat(R=None, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = t
    return T


def moved(m: MeshData, R=None, t=(0.0, 0.0, 0.0)) -> MeshData:
    return m.transformed(tmat(R, t))


def _instanced(V, F, local: np.ndarray, R: np.ndarray | None, t: np.ndarray) -> MeshData:
    """local (N, nv, 3) template vertices per copy -> rotate (N, 3, 3) and translate (N, 3)."""
    n = len(local)
    if R is not None:
        local = np.einsum("nij,nkj->nki", R, local)
    v = local + t[:, None, :]
    f = F[None] + (len(V) * np.arange(n))[:, None, None]
    return MeshData(v.reshape(-1, 3), f.reshape(-1, 3))


def _yaw_mats(yaw, n) -> np.ndarray | None:
    if yaw is None:
        return None
    y = np.broadcast_to(np.asarray(yaw, float), (n,))
    c, s = np.cos(y), np.sin(y)
    R = np.zeros((n, 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    return R


def boxes(centers, sizes, yaw=None, R=None) -> MeshData:
    """Many boxes at once: centres (N, 3), sizes (N, 3) or (3,), optional yaw (N,) radians about
    each box centre, or full rotations R (N, 3, 3)."""
    c = np.asarray(centers, float).reshape(-1, 3)
    if len(c) == 0:
        return EMPTY
    s = np.broadcast_to(np.asarray(sizes, float), c.shape)
    V, F = _box_template()
    Rs = R if R is not None else _yaw_mats(yaw, len(c))
    return _instanced(V, F, V[None] * s[:, None, :], None if Rs is None else np.asarray(Rs, float), c)


def box_between(lo, hi) -> MeshData:
    """Axis-aligned box from its min and max corners."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return boxes([(lo + hi) / 2], [hi - lo])


def _frames(d: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations whose z column is the unit direction d (N, 3)."""
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    a = np.where(np.abs(d[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    u = np.cross(a, d)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    w = np.cross(d, u)
    return np.stack([u, w, d], axis=2)


def cylinders(p0, p1, r0, r1=None, sections: int = 8) -> MeshData:
    """Capped (tapered) cylinders from points p0 (N, 3) to p1 (N, 3), radii r0 -> r1 (> 0)."""
    p0 = np.asarray(p0, float).reshape(-1, 3)
    p1 = np.asarray(p1, float).reshape(-1, 3)
    if len(p0) == 0:
        return EMPTY
    n = len(p0)
    r0 = np.broadcast_to(np.asarray(r0, float), (n,))
    r1 = r0 if r1 is None else np.broadcast_to(np.asarray(r1, float), (n,))
    V, F = _cylinder_template(sections)
    d = p1 - p0
    L = np.linalg.norm(d, axis=1)
    rad = r0[:, None] + (r1 - r0)[:, None] * V[None, :, 2]
    local = np.stack([V[None, :, 0] * rad, V[None, :, 1] * rad, V[None, :, 2] * L[:, None]], axis=2)
    return _instanced(V, F, local, _frames(d), p0)


def cones(base, apex, radius, sections: int = 8) -> MeshData:
    """Capped cones from base centres (N, 3) to apexes (N, 3)."""
    b = np.asarray(base, float).reshape(-1, 3)
    a = np.asarray(apex, float).reshape(-1, 3)
    if len(b) == 0:
        return EMPTY
    r = np.broadcast_to(np.asarray(radius, float), (len(b),))
    V, F = _cone_template(sections)
    d = a - b
    L = np.linalg.norm(d, axis=1)
    local = V[None] * np.stack([r, r, L], axis=1)[:, None, :]
    return _instanced(V, F, local, _frames(d), b)


def spheres(centers, radii, subdivisions: int = 1, rng: np.random.Generator | None = None,
            jitter: float = 0.0, R=None) -> MeshData:
    """Icospheres / ellipsoids: centres (N, 3), radii (N,) or (N, 3); optional radial vertex
    jitter (fraction of the radius, drawn from ``rng``) for lumpy foliage."""
    c = np.asarray(centers, float).reshape(-1, 3)
    if len(c) == 0:
        return EMPTY
    r = np.asarray(radii, float)
    r = np.broadcast_to(r.reshape(-1, 1) if r.ndim <= 1 else r, (len(c), 3))
    V, F = _sphere_template(subdivisions)
    local = V[None] * r[:, None, :]
    if jitter and rng is not None:
        local = local * (1.0 + jitter * rng.uniform(-1.0, 1.0, size=(len(c), len(V), 1)))
    return _instanced(V, F, local, None if R is None else np.asarray(R, float), c)


def _translated_z(v: np.ndarray, z0: float) -> np.ndarray:
    """``Trimesh.apply_translation([0, 0, z0])``'s vertex arithmetic (its identity shortcut and
    homogeneous ``np.dot``), so :func:`extrude` keeps trimesh's bits."""
    T = np.eye(4)
    T[2, 3] = z0
    if float(np.ptp(T - np.eye(4))) < 1e-8 or len(v) == 0:
        return v
    return np.dot(T, np.column_stack((v, np.ones(len(v)))).T).T[:, :3]


def extrude(polygon, height: float, z0: float = 0.0) -> MeshData:
    """Extrude a shapely polygon (or MultiPolygon) in the xy plane from z0 to z0 + height."""
    geoms = getattr(polygon, "geoms", [polygon])
    out = []
    for g in geoms:
        if g.is_empty or g.area <= 1e-9:
            continue
        v, f = _earcut.extrude_polygon(g, float(height))
        out.append(MeshData(_translated_z(v, float(z0)), f))
    return merge(out)


def extrude_xz(points_xz, width: float, y0: float | None = None) -> MeshData:
    """Extrude a side profile polygon given in (x, z) along y over ``width`` (centred on y = 0,
    or spanning [y0, y0 + width])."""
    from shapely.geometry import Polygon

    md = MeshData(*_earcut.extrude_polygon(Polygon(points_xz), float(width)))
    md = md.transformed(tmat(rot_x(np.pi / 2)))  # (x, y, z) -> (x, -z, y)
    shift = width / 2 if y0 is None else y0 + width
    return moved(md, t=(0.0, shift, 0.0))


def extrude_yz(points_yz, length: float, x0: float | None = None) -> MeshData:
    """Extrude a profile polygon given in (y, z) along x over ``length`` (centred on x = 0)."""
    from shapely.geometry import Polygon

    md = MeshData(*_earcut.extrude_polygon(Polygon(points_yz), float(length)))
    P = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # (a, b, c) -> (c, a, b)
    md = md.transformed(tmat(P))
    return moved(md, t=(-length / 2 if x0 is None else x0, 0.0, 0.0))


def polygon_surface(polygon, z=0.0) -> MeshData:
    """Flat up-facing triangulation of a shapely (Multi)Polygon at height z (a float or a
    function (x, y) -> z applied per vertex)."""
    geoms = getattr(polygon, "geoms", [polygon])
    out = []
    for g in geoms:
        if g.is_empty or g.geom_type != "Polygon" or g.area <= 1e-9:
            continue
        v2, f = _earcut.triangulate_polygon(g)
        v2, f = np.asarray(v2, float), np.asarray(f, np.int64)
        if len(f) == 0:
            continue
        a, b, c = v2[f[:, 0]], v2[f[:, 1]], v2[f[:, 2]]
        cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
        keep = np.abs(cross) > 1e-10
        f = f[keep]
        neg = cross[keep] < 0
        f[neg] = f[neg][:, ::-1]
        zz = z(v2[:, 0], v2[:, 1]) if callable(z) else np.full(len(v2), float(z))
        out.append(MeshData(np.column_stack([v2, zz]), f))
    return merge(out)


def tiled(polygon, tile: float):
    """Split a shapely polygon into pieces no larger than ``tile`` x ``tile`` (grid-aligned), so
    flat surfaces are not triangulated into huge slivers (bad for ray-casting BVHs)."""
    import shapely
    from shapely.geometry import box as sbox

    if polygon.is_empty:
        return []
    x0, y0, x1, y1 = polygon.bounds
    xs = np.arange(np.floor(x0 / tile) * tile, x1, tile)
    ys = np.arange(np.floor(y0 / tile) * tile, y1, tile)
    cells = [sbox(x, y, x + tile, y + tile) for x in xs for y in ys]
    shapely.prepare(polygon)
    cells = [c for c in cells if polygon.intersects(c)]
    pieces = shapely.intersection(np.array(cells, dtype=object), polygon) if cells else []
    out = []
    for p in pieces:
        for g in getattr(p, "geoms", [p]):
            if g.geom_type == "Polygon" and g.area > 1e-6:
                out.append(g)
    return out


def grid_surface(xs, ys, heights) -> MeshData:
    """Height-field mesh over grid coordinates xs (nx,), ys (ny,), heights (ny, nx). Each cell is
    split along its (i, j)-(i+1, j+1) diagonal (see :func:`sim.procedural.terrain.sample_grid`)."""
    xs, ys = np.asarray(xs, float), np.asarray(ys, float)
    X, Y = np.meshgrid(xs, ys)
    v = np.column_stack([X.ravel(), Y.ravel(), np.asarray(heights, float).ravel()])
    nx = len(xs)
    j, i = np.meshgrid(np.arange(len(ys) - 1), np.arange(nx - 1), indexing="ij")
    a = (j * nx + i).ravel()
    b, c, d = a + 1, a + nx + 1, a + nx
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return MeshData(v, f)


def ribbon(points, width: float, z=0.0, closed: bool = False) -> MeshData:
    """Flat strip of ``width`` along an (N, 2) polyline at height z (float or fn(x, y))."""
    p = np.asarray(points, float)[:, :2]
    if closed:
        p = np.vstack([p, p[:1]])
    if len(p) < 2:
        return EMPTY
    d = np.diff(p, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    t = np.vstack([d[:1], d[:-1] + d[1:], d[-1:]])
    if closed:
        t[0] = t[-1] = d[0] + d[-1]
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    nrm = np.column_stack([-t[:, 1], t[:, 0]]) * (width / 2)
    left, right = p + nrm, p - nrm
    v2 = np.vstack([right, left])
    zz = z(v2[:, 0], v2[:, 1]) if callable(z) else np.full(len(v2), float(z))
    n = len(p)
    k = np.arange(n - 1)
    f = np.concatenate([np.stack([k, k + 1, n + k + 1], 1), np.stack([k, n + k + 1, n + k], 1)])
    return MeshData(np.column_stack([v2, zz]), f)


def vertical_strip(points, z0, z1, closed: bool = False, max_len: float = 0.0) -> MeshData:
    """Vertical quads standing on an (N, 2) polyline from height z0 to z1 (curbs, skirts)."""
    p = np.asarray(points, float)[:, :2]
    if closed:
        p = np.vstack([p, p[:1]])
    if max_len > 0:
        p = resample_polyline(p, max_len)
    n = len(p)
    if n < 2:
        return EMPTY
    v = np.vstack([np.column_stack([p, np.full(n, z0)]), np.column_stack([p, np.full(n, z1)])])
    k = np.arange(n - 1)
    f = np.concatenate([np.stack([k, k + 1, n + k + 1], 1), np.stack([k, n + k + 1, n + k], 1)])
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    good = np.concatenate([seg, seg]) > 1e-6
    return MeshData(v, f[good])


def resample_polyline(points, spacing: float, closed: bool = False) -> np.ndarray:
    """Points along a polyline (N, D) with segments no longer than ``spacing`` (keeps vertices)."""
    p = np.asarray(points, float)
    if closed:
        p = np.vstack([p, p[:1]])
    out = [p[:1]]
    for a, b in zip(p[:-1], p[1:]):
        L = float(np.linalg.norm(b - a))
        k = max(1, int(np.ceil(L / spacing - 1e-9)))
        t = np.arange(1, k + 1)[:, None] / k
        out.append(a + (b - a) * t)
    q = np.vstack(out)
    return q[:-1] if closed else q


def rounded_polyline(corners, radius: float, closed: bool = True, step: float = 1.0) -> np.ndarray:
    """A polyline through (N, 2) corners with each interior corner replaced by a circular arc of
    ``radius`` (clamped to fit), sampled every ~``step`` metres. Closed loops do not repeat the
    first point."""
    c = np.asarray(corners, float)[:, :2]
    n = len(c)
    idx = range(n) if closed else range(1, n - 1)
    pts: list[np.ndarray] = [] if closed else [c[:1]]
    for i in idx:
        a, b, d = c[i - 1], c[i], c[(i + 1) % n]
        u, w = a - b, d - b
        lu, lw = np.linalg.norm(u), np.linalg.norm(w)
        u, w = u / lu, w / lw
        cosang = float(np.clip(u @ w, -1.0, 1.0))
        half = np.arccos(cosang) / 2  # half the interior angle
        if half > np.pi / 2 - 1e-6 or radius <= 0:
            pts.append(b[None])
            continue
        tlen = min(radius / np.tan(half), 0.49 * lu, 0.49 * lw)
        r = tlen * np.tan(half)
        p0, p1 = b + u * tlen, b + w * tlen
        bis = (u + w) / np.linalg.norm(u + w)
        ctr = b + bis * (r / np.sin(half))
        a0 = np.arctan2(*(p0 - ctr)[::-1])
        a1 = np.arctan2(*(p1 - ctr)[::-1])
        da = (a1 - a0 + np.pi) % (2 * np.pi) - np.pi
        k = max(2, int(np.ceil(abs(da) * r / step)) + 1)
        ang = a0 + da * np.linspace(0, 1, k)
        pts.append(ctr + r * np.column_stack([np.cos(ang), np.sin(ang)]))
    if not closed:
        pts.append(c[-1:])
    out = resample_polyline(np.vstack(pts), step, closed=closed)
    keep = np.ones(len(out), bool)
    seg = np.linalg.norm(np.diff(np.vstack([out, out[:1]]) if closed else out, axis=0), axis=1)
    keep[1:] = seg[: len(out) - 1] > 1e-6
    return out[keep]


def wall_mesh(p0, p1, height: float, thickness: float, openings=(), z0: float = 0.0,
              extend: bool = True) -> tuple[MeshData, MeshData]:
    """A straight wall from p0 to p1 (xy) as boxes, with rectangular openings given as
    (u_centre, width, height, sill) with u measured from p0 along the wall. Returns (wall, panes)
    where panes are thin glass boxes filling the openings whose sill > 0 (windows); door
    openings (sill 0) stay open. ``extend`` lengthens the wall by half its thickness at both
    ends so walls meeting at corners close up."""
    p0, p1 = np.asarray(p0, float)[:2], np.asarray(p1, float)[:2]
    d = p1 - p0
    L = float(np.linalg.norm(d))
    if L < 1e-9:
        return EMPTY, EMPTY
    d = d / L
    H, t = float(height), float(thickness)
    e = t / 2 if extend else 0.0
    pieces, panes = [], []
    cur = -e
    for uc, w, h, s in sorted((float(o[0]), float(o[1]), float(o[2]), float(o[3])) for o in openings):
        a, b = max(uc - w / 2, cur), min(uc + w / 2, L + e)
        if b <= a:
            continue
        if a > cur + 1e-6:
            pieces.append((cur, a, 0.0, H))
        if s > 1e-6:
            pieces.append((a, b, 0.0, s))
            panes.append((a, b, s, min(s + h, H)))
        if s + h < H - 1e-6:
            pieces.append((a, b, s + h, H))
        cur = b
    if cur < L + e - 1e-6:
        pieces.append((cur, L + e, 0.0, H))

    def place(rows, thick):
        if not rows:
            return EMPTY
        r = np.asarray(rows, float)
        uc = (r[:, 0] + r[:, 1]) / 2
        c = np.column_stack([p0[0] + d[0] * uc, p0[1] + d[1] * uc, z0 + (r[:, 2] + r[:, 3]) / 2])
        s = np.column_stack([r[:, 1] - r[:, 0], np.full(len(r), thick), r[:, 3] - r[:, 2]])
        return boxes(c, s, yaw=np.full(len(r), np.arctan2(d[1], d[0])))
    return place(pieces, t), place(panes, min(0.03, t / 3))
