"""Vegetation generators: broadleaf (oak), conifer (pine), birch/poplar trees, bushes, hedges.

Trees return parts ``trunk`` (trunk and branches) and ``canopy``; the seed varies the lean,
branch directions and the canopy blobs, so different seeds give visibly different trees.
"""
from __future__ import annotations

import numpy as np

from ..assets import generator
from ..scene import MeshData
from .primitives import cones, cylinders, merge, spheres


def _lean_dir(rng, lean_deg):
    phi = rng.uniform(0, 2 * np.pi)
    a = np.deg2rad(rng.uniform(0, lean_deg))
    return np.array([np.sin(a) * np.cos(phi), np.sin(a) * np.sin(phi), np.cos(a)])


def _trunk_path(rng, top_z, lean, wobble, n=3):
    """Points from the ground up to height top_z, leaning along ``lean`` with a little wobble."""
    zs = np.linspace(0.0, top_z, n + 1)
    pts = np.outer(zs / max(lean[2], 1e-6), lean)
    pts[1:, :2] += rng.normal(0, wobble, size=(n, 2)) * (zs[1:, None] / top_z)
    pts[:, 2] = zs
    return pts


def _segments(pts, r_bottom, r_top, sections=8):
    n = len(pts) - 1
    r = np.linspace(r_bottom, r_top, n + 1)
    # extend each segment a little into the next so joints have no gaps
    p1 = pts[1:] + np.vstack([(pts[2:] - pts[1:-1]) * 0.08, np.zeros((1, 3))])
    return cylinders(pts[:-1], p1, r[:-1], r[1:], sections)


@generator("tree_oak")
def tree_oak(rng: np.random.Generator, height: float = 9.0, trunk_radius: float = 0.28,
             crown_radius: float = 3.2, lean_deg: float = 7.0, blobs: int = 7, branches: int = 4,
             detail: int = 1) -> dict[str, MeshData]:
    """Broadleaf tree: leaning, tapering trunk that forks into branches under a lumpy
    multi-blob crown."""
    h = float(height) * rng.uniform(0.92, 1.08)
    cr = float(crown_radius) * rng.uniform(0.88, 1.12)
    tr = float(trunk_radius)
    lean = _lean_dir(rng, lean_deg)
    cz = h - 0.85 * cr
    fork_z = max(0.3 * h, cz - 0.75 * cr)
    path = _trunk_path(rng, fork_z, lean, 0.06 * tr * 4)
    trunk = [_segments(path, tr * 1.2, tr * 0.8, 7)]
    fork = path[-1]
    c = np.array([fork[0] + lean[0] * (cz - fork_z), fork[1] + lean[1] * (cz - fork_z), cz])
    # crown blobs: one core + satellites biased upward and outward
    nb = int(blobs)
    th = rng.uniform(0, 2 * np.pi, nb)
    el = rng.uniform(-0.35, 0.85, nb)
    dist = rng.uniform(0.45, 0.7, nb) * cr
    off = np.column_stack([np.cos(th) * np.cos(el), np.sin(th) * np.cos(el), 0.75 * np.sin(el)]) * dist[:, None]
    rad = rng.uniform(0.38, 0.56, nb) * cr
    centers = np.vstack([c, c + off])
    radii = np.vstack([[0.72 * cr, 0.72 * cr, 0.6 * cr], np.column_stack([rad, rad, 0.82 * rad])])
    canopy = spheres(centers, radii, int(detail), rng, jitter=0.13)
    # branches from the fork towards the lowest satellites (ending inside them)
    order = np.argsort(off[:, 2])[: int(branches)]
    tips = c + off[order] * 0.8
    trunk.append(cylinders(np.repeat(fork[None], len(tips), 0), tips, tr * 0.5, tr * 0.16, 6))
    trunk.append(cylinders([fork], [c + [0, 0, 0.3 * cr]], tr * 0.6, tr * 0.2, 6))  # leader
    return {"trunk": merge(trunk), "canopy": canopy}


@generator("tree_pine")
def tree_pine(rng: np.random.Generator, height: float = 14.0, trunk_radius: float = 0.22,
              crown_radius: float = 2.4, tiers: int = 7, lean_deg: float = 3.0,
              sections: int = 12) -> dict[str, MeshData]:
    """Conifer: straight trunk with a stack of jittered, overlapping cones narrowing to the top."""
    h = float(height) * rng.uniform(0.9, 1.1)
    cr = float(crown_radius) * rng.uniform(0.9, 1.1)
    lean = _lean_dir(rng, lean_deg)
    path = _trunk_path(rng, 0.97 * h, lean, 0.03)
    trunk = _segments(path, float(trunk_radius) * 1.1, float(trunk_radius) * 0.25)
    n = int(tiers)
    z0 = rng.uniform(0.18, 0.32) * h
    span = h - z0
    axis = lambda z: np.array([lean[0] / lean[2] * z, lean[1] / lean[2] * z, z])
    cone_parts = []
    for k in range(n):
        f = k / n
        zb = z0 + f * span * 0.88
        ht = span / n * rng.uniform(1.9, 2.4) if k < n - 1 else h - zb
        ht = min(ht, h - zb)
        r = (cr * (1 - f) ** 0.85 + 0.35) * rng.uniform(0.88, 1.1)
        b, a = axis(zb), axis(zb + ht)
        a[:2] += rng.normal(0, 0.08, 2)
        m = cones([b], [a], r, int(sections))
        v = m.vertices
        ring = np.abs(v[:, 2] - b[2]) < 1e-6 * max(1.0, h)
        rel = v[:, :2] - b[:2]
        noise = 1 + 0.12 * rng.uniform(-1, 1, len(v))
        rel_len = np.linalg.norm(rel, axis=1)
        v[:, :2] = b[:2] + rel * np.where(rel_len > 1e-6, noise, 1.0)[:, None]
        v[:, 2] = np.where(ring & (rel_len > 1e-6), v[:, 2] + rng.uniform(-0.25, 0.1, len(v)) * r * 0.4, v[:, 2])
        cone_parts.append(MeshData(v, m.faces))
    return {"trunk": trunk, "canopy": merge(cone_parts)}


@generator("tree_birch")
def tree_birch(rng: np.random.Generator, height: float = 11.0, trunk_radius: float = 0.14,
               crown_radius: float = 1.8, stems: int = 1, blobs: int = 6, lean_deg: float = 6.0,
               detail: int = 1) -> dict[str, MeshData]:
    """Birch / poplar: slender (multi-)stem trunk and a tall, narrow crown of elongated blobs."""
    h = float(height) * rng.uniform(0.92, 1.08)
    cr = float(crown_radius) * rng.uniform(0.88, 1.12)
    tr = float(trunk_radius)
    trunk, canopy = [], []
    for s in range(max(1, int(stems))):
        lean = _lean_dir(rng, lean_deg + 4.0 * s)
        base = np.array([0.0, 0.0, 0.0]) if s == 0 else np.append(rng.normal(0, 0.15, 2), 0.0)
        top = 0.9 * h * (1.0 if s == 0 else rng.uniform(0.8, 0.92))
        path = _trunk_path(rng, top, lean, 0.08) + base
        trunk.append(_segments(path, tr * (1.0 if s == 0 else 0.8), tr * 0.3))
        nb = int(blobs) if s == 0 else max(3, int(blobs) // 2)
        zc = (np.linspace(0.45, 0.86, nb) + rng.uniform(-0.03, 0.03, nb)) * top
        taper = 1.0 - 0.55 * ((zc / top - 0.42) / 0.46) ** 1.5
        ax = path[0] + np.outer(zc / lean[2], lean)
        ax[:, 2] = zc
        off = np.column_stack([rng.normal(0, 0.28 * cr, (nb, 2)), np.zeros(nb)])
        rh = rng.uniform(0.55, 0.8, nb) * cr * taper
        centers = ax + off
        canopy.append(spheres(centers, np.column_stack([rh, rh, 1.6 * rh]), int(detail), rng, jitter=0.15))
        # a few thin branches from the stem out into the crown
        k = min(3, nb)
        pick = rng.choice(nb, size=k, replace=False)
        starts = ax[pick] - np.array([0, 0, 0.8]) * rh[pick, None]
        trunk.append(cylinders(starts, centers[pick], tr * 0.3, tr * 0.1, 5))
    return {"trunk": merge(trunk), "canopy": merge(canopy)}


@generator("bush")
def bush(rng: np.random.Generator, radius: float = 0.9, height: float = 1.1, blobs: int = 4,
         detail: int = 1) -> dict[str, MeshData]:
    """A bush: a cluster of squashed, lumpy blobs sitting on the ground (part ``foliage``)."""
    r, h = float(radius), float(height)
    nb = int(blobs)
    th = rng.uniform(0, 2 * np.pi, nb)
    d = np.sqrt(rng.uniform(0, 1, nb)) * 0.45 * r
    rh = rng.uniform(0.5, 0.7, nb) * r
    rv = rng.uniform(0.42, 0.55, nb) * h
    centers = np.column_stack([np.cos(th) * d, np.sin(th) * d, rv * 0.85])
    centers[0] = [0, 0, 0.5 * h]
    rh[0], rv[0] = 0.65 * r, 0.5 * h
    return {"foliage": spheres(centers, np.column_stack([rh, rh, rv]), int(detail), rng, jitter=0.14)}


@generator("hedge")
def hedge(rng: np.random.Generator, length: float = 4.0, width: float = 0.8, height: float = 1.2) -> dict[str, MeshData]:
    """A hedge along x centred on the origin: a row of overlapping lumpy blobs (part ``foliage``)."""
    L, w, h = float(length), float(width), float(height)
    n = max(2, int(np.ceil(L / (0.8 * w))))
    xs = np.linspace(-L / 2 + w / 2, L / 2 - w / 2, n)
    centers = np.column_stack([xs, rng.normal(0, 0.03, n), np.full(n, h / 2)])
    radii = np.column_stack([np.full(n, 0.65 * w), np.full(n, w / 2), np.full(n, h / 2)])
    radii *= rng.uniform(0.92, 1.08, (n, 1))
    return {"foliage": spheres(centers, radii, 1, rng, jitter=0.1)}
