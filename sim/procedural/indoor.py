"""Indoor generators: wall plans with openings, doors, desks, chairs, shelves, potted plants.

Frame: z-up, floor at z = 0. Furniture "front" (where a person stands or sits) faces -y.
"""
from __future__ import annotations

import numpy as np

from ..assets import generator
from ..scene import MeshData
from .primitives import box_between, boxes, cylinders, merge, rot_z, spheres, wall_mesh


@generator("wall_plan")
def wall_plan(rng: np.random.Generator, segments=(), height: float = 3.0, thickness: float = 0.15,
              openings=(), z0: float = 0.0) -> dict[str, MeshData]:
    """Walls along straight segments [[x0, y0, x1, y1] or [x0, y0, x1, y1, thickness], ...] with
    openings [[segment_index, u_centre, width, height, sill], ...] (u from the segment start).
    Parts ``walls`` and, for openings with a sill > 0, glass ``windows``."""
    walls, panes = [], []
    ops: dict[int, list] = {}
    for o in openings:
        ops.setdefault(int(o[0]), []).append(tuple(float(v) for v in o[1:5]))
    for k, s in enumerate(segments):
        t = float(s[4]) if len(s) > 4 else float(thickness)
        w, p = wall_mesh(s[0:2], s[2:4], height, t, ops.get(k, ()), z0=z0)
        walls.append(w)
        panes.append(p)
    out = {"walls": merge(walls)}
    pm = merge(panes)
    if pm.n_faces:
        out["windows"] = pm
    return out


@generator("door")
def door(rng: np.random.Generator, width: float = 0.9, height: float = 2.1, thickness: float = 0.045,
         frame_depth: float = 0.16, open_deg: float = 0.0, style: str = "panel") -> dict[str, MeshData]:
    """A door in the x-z plane centred on x = 0: ``leaf`` (hinged at x = -width/2, swinging
    towards +y by ``open_deg``) and ``frame`` (jambs and head). Style ``roller`` is a ribbed
    roller shutter (no swing) with its guide rails and coil box."""
    w, h, t, fd = float(width), float(height), float(thickness), float(frame_depth)
    if style == "roller":
        n = max(3, int(h / 0.25))
        zs = (np.arange(n) + 0.5) * h / n
        leaf = [boxes(np.column_stack([np.zeros(n), np.where(np.arange(n) % 2 == 0, 0.0, 0.015), zs]),
                      (w, t, h / n))]
        frame = [boxes([(-w / 2 - 0.06, 0, h / 2), (w / 2 + 0.06, 0, h / 2)], (0.12, fd, h)),
                 box_between((-w / 2 - 0.15, -fd / 2 - 0.25, h), (w / 2 + 0.15, fd / 2, h + 0.55))]
        return {"leaf": merge(leaf), "frame": merge(frame)}
    leaf = [box_between((-w / 2 + 0.005, -t / 2, 0.01), (w / 2 - 0.005, t / 2, h - 0.005))]
    if style == "glass":
        leaf = [box_between((-w / 2 + 0.005, -t / 2, 0.01), (w / 2 - 0.005, t / 2, 0.15)),
                box_between((-w / 2 + 0.005, -t / 2, h - 0.15), (w / 2 - 0.005, t / 2, h - 0.005)),
                boxes([(-w / 2 + 0.05, 0, h / 2), (w / 2 - 0.05, 0, h / 2)], (0.09, t, h - 0.3)),
                box_between((-w / 2 + 0.1, -0.008, 0.15), (w / 2 - 0.1, 0.008, h - 0.15))]
    hx = w / 2 - 0.08
    leaf.append(boxes([(hx, -t / 2 - 0.03, 1.0), (hx, t / 2 + 0.03, 1.0)], (0.14, 0.02, 0.03)))
    lm = merge(leaf)
    a = np.deg2rad(float(open_deg))
    if a:
        hinge = np.array([-w / 2, 0.0, 0.0])
        v = (lm.vertices - hinge) @ rot_z(a).T + hinge
        lm = MeshData(v, lm.faces)
    frame = boxes([(-w / 2 - 0.03, 0, (h + 0.05) / 2), (w / 2 + 0.03, 0, (h + 0.05) / 2), (0, 0, h + 0.025)],
                  [(0.06, fd, h + 0.05), (0.06, fd, h + 0.05), (w + 0.12, fd, 0.05)])
    return {"leaf": lm, "frame": frame}


@generator("desk")
def desk(rng: np.random.Generator, width: float = 1.6, depth: float = 0.8, height: float = 0.75,
         monitor: bool = True, pedestal: bool = True, legs: str = "panel") -> dict[str, MeshData]:
    """Desk or table, user side at -y: part ``main`` (top, legs or side panels, drawer pedestal,
    modesty panel, keyboard) and, with ``monitor``, ``monitor`` (screen on a stand near +y)."""
    w, d, h = float(width), float(depth), float(height)
    top = box_between((-w / 2, -d / 2, h - 0.03), (w / 2, d / 2, h))
    parts = [top]
    if legs == "panel":
        parts.append(boxes([(-w / 2 + 0.02, 0, (h - 0.03) / 2), (w / 2 - 0.02, 0, (h - 0.03) / 2)],
                           (0.03, d - 0.04, h - 0.03)))
        parts.append(box_between((-w / 2 + 0.04, d / 2 - 0.06, 0.3), (w / 2 - 0.04, d / 2 - 0.04, h - 0.03)))
    else:
        lx, ly = w / 2 - 0.05, d / 2 - 0.05
        parts.append(boxes([(x, y, (h - 0.03) / 2) for x in (-lx, lx) for y in (-ly, ly)], (0.05, 0.05, h - 0.03)))
    if pedestal:
        px = w / 2 - 0.25
        parts.append(box_between((px - 0.2, -d / 2 + 0.08, 0.02), (px + 0.2, d / 2 - 0.1, h - 0.05)))
    out = {}
    if monitor:
        mx = rng.uniform(-0.15, 0.15) * w
        parts.append(box_between((mx - 0.22, -d / 2 + 0.12, h), (mx + 0.22, -d / 2 + 0.27, h + 0.02)))  # keyboard
        mon = [box_between((mx - 0.1, d / 2 - 0.3, h), (mx + 0.1, d / 2 - 0.14, h + 0.02)),
               box_between((mx - 0.025, d / 2 - 0.24, h), (mx + 0.025, d / 2 - 0.2, h + 0.3)),
               box_between((mx - 0.3, d / 2 - 0.27, h + 0.12), (mx + 0.3, d / 2 - 0.24, h + 0.48))]
        out["monitor"] = merge(mon)
    return {"main": merge(parts), **out}


@generator("chair")
def chair(rng: np.random.Generator, style: str = "office", seat_height: float = 0.46) -> dict[str, MeshData]:
    """Chair facing -y (backrest at +y), part ``main``. Styles: office (5-star base on casters,
    gas lift), simple (4 legs)."""
    zs = float(seat_height)
    parts = []
    if style == "office":
        a = np.deg2rad(72.0) * np.arange(5) + rng.uniform(0, 1.2)
        tips = np.column_stack([0.3 * np.cos(a), 0.3 * np.sin(a), np.full(5, 0.08)])
        parts.append(cylinders(np.tile([0.0, 0.0, 0.1], (5, 1)), tips, 0.025, 0.02, 5))
        parts.append(boxes(tips - [0, 0, 0.045], (0.05, 0.05, 0.05)))
        parts.append(cylinders([(0, 0, 0.08)], [(0, 0, zs - 0.04)], 0.03, None, 8))
        parts.append(box_between((-0.25, -0.24, zs - 0.04), (0.25, 0.24, zs + 0.04)))
        parts.append(box_between((-0.22, 0.2, zs + 0.12), (0.22, 0.27, zs + 0.6)))
        parts.append(box_between((-0.04, 0.2, zs), (0.04, 0.25, zs + 0.14)))
        parts.append(boxes([(-0.26, 0.0, zs + 0.2), (0.26, 0.0, zs + 0.2)], (0.04, 0.3, 0.04)))
    elif style == "simple":
        lx = 0.2
        parts.append(boxes([(x, y, zs / 2) for x in (-lx, lx) for y in (-lx, lx)], (0.035, 0.035, zs)))
        parts.append(box_between((-0.23, -0.23, zs - 0.03), (0.23, 0.23, zs + 0.01)))
        parts.append(boxes([(-lx, lx, zs + 0.22), (lx, lx, zs + 0.22)], (0.035, 0.035, 0.44)))
        parts.append(box_between((-0.23, 0.19, zs + 0.25), (0.23, 0.23, zs + 0.45)))
    else:
        raise TypeError(f"unknown chair style {style!r} (office, simple)")
    return {"main": merge(parts)}


@generator("shelf")
def shelf(rng: np.random.Generator, width: float = 1.0, depth: float = 0.35, height: float = 2.0,
          levels: int = 5, items: bool = True, fill: float = 0.75) -> dict[str, MeshData]:
    """Bookshelf open to -y: ``frame`` (sides, shelves, back) and, with ``items``, ``items``
    (books/boxes of random widths and heights)."""
    w, d, h, n = float(width), float(depth), float(height), int(levels)
    t = 0.02
    frame = [boxes([(-w / 2 + t / 2, 0, h / 2), (w / 2 - t / 2, 0, h / 2)], (t, d, h)),
             box_between((-w / 2, d / 2 - 0.01, 0), (w / 2, d / 2, h))]
    zs = np.linspace(0.05, h - t, n + 1)
    frame.append(boxes(np.column_stack([np.zeros(n + 1), np.zeros(n + 1), zs]), (w - 2 * t, d - 0.01, t)))
    out = {"frame": merge(frame)}
    if items:
        cs, ss = [], []
        gap = zs[1] - zs[0] - t
        for z in zs[:-1]:
            x = -w / 2 + t + rng.uniform(0, 0.1)
            while x < w / 2 - t - 0.05:
                bw = rng.uniform(0.02, 0.06) if rng.random() < 0.75 else rng.uniform(0.15, 0.3)
                if x + bw > w / 2 - t:
                    break
                if rng.random() < fill:
                    bh = min(gap - 0.02, rng.uniform(0.5, 0.95) * gap)
                    bd = rng.uniform(0.6, 0.9) * (d - 0.02)
                    cs.append((x + bw / 2, d / 2 - 0.01 - bd / 2, z + t / 2 + bh / 2))
                    ss.append((bw, bd, bh))
                x += bw + (0.002 if rng.random() < 0.85 else rng.uniform(0.05, 0.2))
        if cs:
            out["items"] = boxes(cs, ss)
    return out


@generator("potted_plant")
def potted_plant(rng: np.random.Generator, height: float = 1.2, pot_radius: float = 0.22) -> dict[str, MeshData]:
    """A plant in a pot: parts ``pot`` and ``foliage``."""
    h, r = float(height), float(pot_radius)
    pot = cylinders([(0, 0, 0)], [(0, 0, 0.4 * h)], r * 0.8, r, 12)
    n = 4
    c = np.column_stack([rng.normal(0, 0.08, n), rng.normal(0, 0.08, n), rng.uniform(0.6, 0.85, n) * h])
    fol = spheres(c, np.column_stack([np.full(n, 1.3 * r), np.full(n, 1.3 * r), np.full(n, 0.25 * h)]), 1, rng, 0.2)
    stem = cylinders([(0, 0, 0.35 * h)], [(0, 0, 0.65 * h)], 0.02, None, 5)
    return {"pot": merge([pot, stem]), "foliage": fol}
