"""Ground generators: flat tiled ground and gently undulating height-field terrain.

``terrain_heights`` / ``sample_grid`` expose the exact surface of the ``terrain`` generator so
scene factories can stand objects on it and drape paths over it.
"""
from __future__ import annotations

import functools

import numpy as np

from ..assets import generator
from ..scene import MeshData
from .primitives import box_between, grid_surface, merge


@generator("ground_tile")
def ground_tile(rng: np.random.Generator, size=(50.0, 50.0), cell: float = 10.0, z: float = 0.0,
                thickness: float = 0.0) -> dict[str, MeshData]:
    """A flat ground rectangle centred on the origin, split into ``cell``-sized quads (no giant
    triangles). With ``thickness`` > 0 it is a slab whose top is at ``z``."""
    sx, sy = float(size[0]), float(size[1])
    nx, ny = max(1, int(np.ceil(sx / cell))), max(1, int(np.ceil(sy / cell)))
    xs, ys = np.linspace(-sx / 2, sx / 2, nx + 1), np.linspace(-sy / 2, sy / 2, ny + 1)
    top = grid_surface(xs, ys, np.full((ny + 1, nx + 1), float(z)))
    if thickness > 0:
        sides = box_between((-sx / 2, -sy / 2, z - thickness), (sx / 2, sy / 2, z - 1e-3))
        top = merge([top, sides])
    return {"main": top}


def _terrain_fn(seed: int, amplitude: float, wavelength: float, octaves: int):
    """A smooth height function: a few random plane waves per octave (deterministic in seed)."""
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 4242])
    waves = []
    for o in range(int(octaves)):
        k = 2 * np.pi / (wavelength / (2.0 ** o))
        amp = amplitude / (2.2 ** o)
        for _ in range(3):
            th = rng.uniform(0, 2 * np.pi)
            waves.append((k * np.cos(th), k * np.sin(th), rng.uniform(0, 2 * np.pi), amp / 3 ** 0.5))

    def h(x, y):
        x, y = np.asarray(x, float), np.asarray(y, float)
        out = np.zeros(np.broadcast(x, y).shape)
        for kx, ky, ph, a in waves:
            out += a * np.sin(kx * x + ky * y + ph)
        return out
    return h


@functools.lru_cache(maxsize=32)
def terrain_grid(size=(200.0, 200.0), cell: float = 4.0, amplitude: float = 1.5,
                 wavelength: float = 80.0, octaves: int = 2, flat_border: float = 0.0,
                 seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(xs, ys, heights (ny, nx)) of the ``terrain`` generator's grid. Heights ease to 0 within
    ``flat_border`` metres of the edges (so fences/edges can sit at z = 0)."""
    sx, sy = float(size[0]), float(size[1])
    nx, ny = max(1, int(round(sx / cell))), max(1, int(round(sy / cell)))
    xs, ys = np.linspace(-sx / 2, sx / 2, nx + 1), np.linspace(-sy / 2, sy / 2, ny + 1)
    X, Y = np.meshgrid(xs, ys)
    H = _terrain_fn(seed, amplitude, wavelength, octaves)(X, Y)
    H -= H.mean()
    if flat_border > 0:
        d = np.minimum(np.minimum(X - xs[0], xs[-1] - X), np.minimum(Y - ys[0], ys[-1] - Y))
        t = np.clip(d / flat_border, 0.0, 1.0)
        H *= t * t * (3 - 2 * t)
    H.setflags(write=False)
    return xs, ys, H


def sample_grid(xs, ys, H, x, y) -> np.ndarray:
    """Exact height of :func:`~sim.procedural.primitives.grid_surface` at points (x, y)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    dx, dy = xs[1] - xs[0], ys[1] - ys[0]
    fx = np.clip((x - xs[0]) / dx, 0, len(xs) - 1 - 1e-9)
    fy = np.clip((y - ys[0]) / dy, 0, len(ys) - 1 - 1e-9)
    i, j = np.floor(fx).astype(int), np.floor(fy).astype(int)
    u, v = fx - i, fy - j
    h00, h10 = H[j, i], H[j, i + 1]
    h01, h11 = H[j + 1, i], H[j + 1, i + 1]
    lower = u >= v  # triangle (00, 10, 11); else (00, 11, 01)
    return np.where(lower, h00 + u * (h10 - h00) + v * (h11 - h10),
                    h00 + v * (h01 - h00) + u * (h11 - h01))


def terrain_surface(seed: int = 0, **params) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(xs, ys, heights) of the ``terrain`` generator's grid for the same params (incl. the
    asset ``seed``)."""
    return terrain_grid(**_norm_params(params), seed=_shape_seed(np.random.default_rng(int(seed))))


def terrain_height(x, y, seed: int = 0, **params) -> np.ndarray:
    """Height of the ``terrain`` generator's surface (same params, incl. ``seed``) at (x, y)."""
    return sample_grid(*terrain_surface(seed, **params), x, y)


def _shape_seed(rng: np.random.Generator) -> int:
    return int(rng.integers(0, 2**31))


def _norm_params(params: dict) -> dict:
    p = dict(params)
    if "size" in p:
        p["size"] = tuple(float(v) for v in p["size"])
    return p


@generator("terrain")
def terrain(rng: np.random.Generator, size=(200.0, 200.0), cell: float = 4.0, amplitude: float = 1.5,
            wavelength: float = 80.0, octaves: int = 2, flat_border: float = 0.0) -> dict[str, MeshData]:
    """Gently undulating height-field terrain centred on the origin (mean height 0); its shape
    comes from the asset ``seed``. :func:`terrain_height` samples the same surface."""
    s = _shape_seed(rng)
    xs, ys, H = terrain_grid(tuple(float(v) for v in size), float(cell), float(amplitude),
                             float(wavelength), int(octaves), float(flat_border), s)
    return {"main": grid_surface(xs, ys, H)}


def drape_polygon(polygon, xs, ys, H, offset: float = 0.04) -> MeshData:
    """Triangulate a shapely (Multi)Polygon draped over the height field (xs, ys, H) at
    ``offset`` metres above it. The polygon is cut along the terrain's cells and cell diagonals,
    so every piece lies in one terrain triangle and runs exactly parallel to it."""
    import shapely
    from shapely.geometry import Polygon

    from .primitives import polygon_surface

    dx, dy = xs[1] - xs[0], ys[1] - ys[0]
    x0, y0, x1, y1 = polygon.bounds
    i0, i1 = max(0, int((x0 - xs[0]) // dx)), min(len(xs) - 2, int((x1 - xs[0]) // dx))
    j0, j1 = max(0, int((y0 - ys[0]) // dy)), min(len(ys) - 2, int((y1 - ys[0]) // dy))
    tris = []
    for j in range(j0, j1 + 1):
        for i in range(i0, i1 + 1):
            a, b = (xs[i], ys[j]), (xs[i + 1], ys[j])
            c, d = (xs[i + 1], ys[j + 1]), (xs[i], ys[j + 1])
            tris += [Polygon([a, b, c]), Polygon([a, c, d])]
    if not tris:
        return MeshData(np.zeros((0, 3)), np.zeros((0, 3), np.int32))
    arr = np.array(tris, dtype=object)
    shapely.prepare(polygon)
    hit = shapely.intersects(polygon, arr)
    pieces = shapely.intersection(arr[hit], polygon)
    zf = lambda x, y: sample_grid(xs, ys, H, x, y) + offset
    out = []
    for p in pieces:
        for g in getattr(p, "geoms", [p]):
            if g.geom_type == "Polygon" and g.area > 1e-6:
                out.append(polygon_surface(g, zf))
    return merge(out)
