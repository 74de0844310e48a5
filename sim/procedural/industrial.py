"""Industrial generators: pallet racks, machines, crates and pallets, columns, conveyors and
the shell of an industrial hall. Frame: z-up, floor at z = 0."""
from __future__ import annotations

import numpy as np

from ..assets import generator
from ..scene import MeshData
from .primitives import (box_between, boxes, cylinders, grid_surface, merge, rot_x, spheres,
                         vertical_strip, wall_mesh)


def _pallet(x, y, z, sx=1.2, sy=1.0) -> list:
    """A pallet (three bearers under a deck), centre of its footprint at (x, y), floor z."""
    b = boxes([(x, y + dy, z + 0.05) for dy in (-sy / 2 + 0.05, 0.0, sy / 2 - 0.05)], (sx, 0.1, 0.1))
    deck = box_between((x - sx / 2, y - sy / 2, z + 0.1), (x + sx / 2, y + sy / 2, z + 0.14))
    return [b, deck]


@generator("rack")
def rack(rng: np.random.Generator, bays: int = 2, bay_width: float = 2.7, depth: float = 1.1,
         height: float = 6.0, levels: int = 4, fill: float = 0.7, load_height: float = 1.1) -> dict[str, MeshData]:
    """Pallet racking along x: ``frame`` (uprights, bracing, beams) and ``load`` (pallets and
    goods on the floor and on each beam level, present with probability ``fill``)."""
    nb, bw, d, h, nl = int(bays), float(bay_width), float(depth), float(height), int(levels)
    L = nb * bw
    xs = -L / 2 + bw * np.arange(nb + 1)
    frame = [boxes([(x, y, h / 2) for x in xs for y in (-d / 2, d / 2)], (0.09, 0.07, h))]
    # diagonal bracing in each end frame
    nbr = max(2, int(h / 1.2))
    zb = np.linspace(0.2, h - 0.3, nbr + 1)
    for x in xs:
        c, R = [], []
        for k in range(nbr):
            z0, z1 = zb[k], zb[k + 1]
            y0, y1 = (-d / 2, d / 2) if k % 2 == 0 else (d / 2, -d / 2)
            L2 = np.hypot(y1 - y0, z1 - z0)
            ang = np.arctan2(z1 - z0, y1 - y0)
            c.append((x, (y0 + y1) / 2, (z0 + z1) / 2))
            R.append(rot_x(ang))
        frame.append(boxes(c, (0.03, L2, 0.03), R=R))
    zl = 0.15 + (h - 0.4) / nl * np.arange(1, nl)
    bx = (xs[:-1] + xs[1:]) / 2
    frame.append(boxes([(x, y, z) for x in bx for y in (-d / 2, d / 2) for z in zl], (bw - 0.09, 0.05, 0.12)))
    load = []
    floors = np.concatenate([[0.0], zl + 0.06])
    gap = np.diff(np.concatenate([floors, [h]]))
    for x in bx:
        for z, g in zip(floors, gap):
            for px in (x - bw / 4, x + bw / 4):
                if rng.random() < fill:
                    load += _pallet(px, 0.0, z, 1.0, min(1.2, d + 0.1))
                    lh = min(g - 0.3, rng.uniform(0.5, 1.0) * load_height)
                    if lh > 0.2:
                        load.append(box_between((px - 0.48, -d / 2 + 0.02, z + 0.14), (px + 0.48, d / 2 - 0.02, z + 0.14 + lh)))
    out = {"frame": merge(frame)}
    if load:
        out["load"] = merge(load)
    return out


@generator("machine")
def machine(rng: np.random.Generator, kind: str = "cnc", width: float = 3.0, depth: float = 2.0,
            height: float = 2.4) -> dict[str, MeshData]:
    """A machine: kinds cnc, press, lathe, robot (arm in a fenced cell: part ``guard``), tank.
    Part ``main``; the seed varies proportions and fittings."""
    W, D, H = float(width), float(depth), float(height)
    m = []
    out = {}
    if kind == "cnc":
        m.append(box_between((-W / 2, -D / 2, 0), (W / 2, D / 2, 0.25)))
        m.append(box_between((-W / 2 + 0.05, -D / 2 + 0.05, 0.25), (W / 2 - 0.05, D / 2 - 0.05, H * 0.85)))
        m.append(box_between((-W / 4, -D / 2 - 0.03, H * 0.35), (W / 4, -D / 2 + 0.05, H * 0.75)))  # window
        m.append(box_between((-W * 0.3, -D * 0.3, H * 0.85), (W * 0.3, D * 0.3, H)))
        cx = W / 2 + 0.25
        m.append(box_between((cx - 0.2, -D / 2, 0), (cx + 0.25, -D / 2 + 0.6, 2.0)))  # control cabinet
        m.append(box_between((cx - 0.3, -D / 2 - 0.25, 1.2), (cx + 0.1, -D / 2 - 0.15, 1.7)))  # panel
        m.append(box_between((-W / 2 + 0.3, D / 2, 0), (-W / 2 + 0.9, D / 2 + 1.2 * rng.uniform(0.6, 1.0), 0.9)))
        m.append(cylinders([(W / 2 - 0.2, D / 2 - 0.2, H)], [(W / 2 - 0.2, D / 2 - 0.2, H + 0.5)], 0.04, None, 6))
    elif kind == "press":
        m.append(box_between((-W / 2, -D / 2, 0), (W / 2, D / 2, 0.8)))
        for sx in (-1, 1):
            m.append(box_between((sx * W / 2 - sx * 0.5 - 0.25, -D / 2 + 0.1, 0.8), (sx * W / 2 - sx * 0.5 + 0.25, D / 2 - 0.1, H - 0.8)))
        m.append(box_between((-W / 2, -D / 2, H - 0.8), (W / 2, D / 2, H)))
        zr = rng.uniform(0.45, 0.6) * H
        m.append(box_between((-W / 2 + 0.8, -D / 2 + 0.2, zr), (W / 2 - 0.8, D / 2 - 0.2, H - 0.8)))
        m.append(cylinders([(0, 0, H)], [(0, 0, H + 0.6)], min(W, D) * 0.18, None, 12))
    elif kind == "lathe":
        m.append(boxes([(-W / 2 + 0.3, 0, 0.4), (W / 2 - 0.3, 0, 0.4)], (0.4, D * 0.6, 0.8)))
        m.append(box_between((-W / 2, -D * 0.3, 0.8), (W / 2, D * 0.3, 1.05)))
        m.append(box_between((-W / 2, -D * 0.35, 1.05), (-W / 2 + 0.8, D * 0.35, 1.7)))
        m.append(cylinders([(-W / 2 + 0.8, 0, 1.35)], [(-W / 2 + 0.95, 0, 1.35)], 0.22, None, 12))
        tx = rng.uniform(0.0, 0.3) * W
        m.append(box_between((tx, -0.2, 1.05), (tx + 0.4, 0.2, 1.5)))
        m.append(box_between((-W / 2 + 1.0, -D * 0.35, 1.05), (W / 2 - 0.2, -D * 0.3, 1.9)))  # guard
    elif kind == "robot":
        m.append(cylinders([(0, 0, 0)], [(0, 0, 0.5)], 0.35, 0.3, 12))
        a = rng.uniform(0, 2 * np.pi)
        dirv = np.array([np.cos(a), np.sin(a), 0.0])
        j1 = np.array([0, 0, 0.9])
        e1, e2 = np.deg2rad(rng.uniform(30, 75)), np.deg2rad(rng.uniform(-40, 10))
        j2 = j1 + 1.0 * (np.cos(e1) * dirv + [0, 0, np.sin(e1)])
        j3 = j2 + 0.9 * (np.cos(e2) * dirv + [0, 0, np.sin(e2)])
        m.append(cylinders([(0, 0, 0.5)], [j1], 0.25, 0.22, 10))
        m.append(cylinders([j1, j2], [j2, j3], [0.16, 0.12], [0.13, 0.08], 8))
        m.append(spheres([j1, j2], [0.2, 0.15], 1))
        m.append(cylinders([j3], [j3 - [0, 0, 0.25]], 0.07, 0.05, 6))
        # a work table and a guard fence around the cell (3 sides, open at -y)
        tx = j3[:2]
        m.append(box_between((tx[0] - 0.4, tx[1] - 0.4, 0), (tx[0] + 0.4, tx[1] + 0.4, max(0.4, j3[2] - 0.5))))
        g = []
        hw, hd = W / 2, D / 2
        for p0, p1 in (((-hw, -hd), (-hw, hd)), ((-hw, hd), (hw, hd)), ((hw, hd), (hw, -hd))):
            w, _ = wall_mesh(p0, p1, 2.0, 0.03, (), z0=0.0, extend=False)
            g.append(w)
        g.append(boxes([(x, y, 1.0) for x in (-hw, hw) for y in (-hd, hd)], (0.06, 0.06, 2.0)))
        out["guard"] = merge(g)
    elif kind == "tank":
        r = min(W, D) / 2
        m.append(cylinders([(0, 0, 0.6)], [(0, 0, H - r * 0.4)], r, None, 16))
        m.append(spheres([(0, 0, H - r * 0.4)], [(r, r, r * 0.4)], 2))
        m.append(boxes([(x, y, 0.35) for x in (-r * 0.6, r * 0.6) for y in (-r * 0.6, r * 0.6)], (0.12, 0.12, 0.7)))
        m.append(cylinders([(r * 0.9, 0, 1.0)], [(r + 0.8, 0, 1.0)], 0.08, None, 8))
        m.append(cylinders([(r + 0.8, 0, 1.0)], [(r + 0.8, 0, 0.0)], 0.08, None, 8))
    else:
        raise TypeError(f"unknown machine kind {kind!r} (cnc, press, lathe, robot, tank)")
    return {"main": merge(m), **out}


@generator("crate")
def crate(rng: np.random.Generator, size=(1.2, 1.0, 0.9), style: str = "wood") -> dict[str, MeshData]:
    """Crate (part ``main``): ``wood`` (boards with edge battens), ``box`` (carton), or
    ``pallet`` (cartons stacked on a pallet)."""
    sx, sy, sz = (float(v) for v in size)
    if style == "box":
        return {"main": box_between((-sx / 2, -sy / 2, 0), (sx / 2, sy / 2, sz))}
    if style == "pallet":
        parts = _pallet(0.0, 0.0, 0.0, sx, sy)
        nx, ny = max(1, int(sx / 0.4)), max(1, int(sy / 0.35))
        nz = max(1, int((sz - 0.14) / 0.3))
        cw, cd, ch = sx / nx, sy / ny, (sz - 0.14) / nz
        cs = []
        for k in range(nz):
            for i in range(nx):
                for j in range(ny):
                    if k == nz - 1 and rng.random() < 0.3:
                        continue
                    cs.append((-sx / 2 + cw * (i + 0.5), -sy / 2 + cd * (j + 0.5), 0.14 + ch * (k + 0.5)))
        parts.append(boxes(cs, (cw - 0.01, cd - 0.01, ch - 0.005)))
        return {"main": merge(parts)}
    if style != "wood":
        raise TypeError(f"unknown crate style {style!r} (wood, box, pallet)")
    e = 0.04
    parts = [box_between((-sx / 2 + 0.01, -sy / 2 + 0.01, 0.0), (sx / 2 - 0.01, sy / 2 - 0.01, sz - 0.01))]
    b = 0.07
    for z in (b / 2, sz - b / 2):
        parts.append(boxes([(0, -sy / 2 + e / 2, z), (0, sy / 2 - e / 2, z)], (sx, e, b)))
        parts.append(boxes([(-sx / 2 + e / 2, 0, z), (sx / 2 - e / 2, 0, z)], (e, sy, b)))
    parts.append(boxes([(x, y, sz / 2) for x in (-sx / 2 + e / 2, sx / 2 - e / 2) for y in (-sy / 2 + e / 2, sy / 2 - e / 2)],
                       (b, b, sz)))
    parts.append(boxes([(0, -sy / 2 + e / 2 - 0.005, sz / 2), (0, sy / 2 - e / 2 + 0.005, sz / 2)], (sx - 0.05, e, b)))
    return {"main": merge(parts)}


@generator("column")
def column(rng: np.random.Generator, shape: str = "ibeam", size: float = 0.4, height: float = 10.0,
           guard: bool = False) -> dict[str, MeshData]:
    """Structural column (part ``main``): ``ibeam`` (steel H section with base plate), ``square``
    or ``round`` (concrete). ``guard`` adds a low impact protector around the base (part ``guard``)."""
    s, h = float(size), float(height)
    if shape == "ibeam":
        tf, tw = 0.03, 0.02
        parts = [boxes([(0, -s / 2 + tf / 2, h / 2), (0, s / 2 - tf / 2, h / 2), (0, 0, h / 2)],
                       [(s, tf, h), (s, tf, h), (tw, s - 2 * tf, h)]),
                 box_between((-s / 2 - 0.08, -s / 2 - 0.08, 0), (s / 2 + 0.08, s / 2 + 0.08, 0.03))]
    elif shape == "square":
        parts = [box_between((-s / 2, -s / 2, 0), (s / 2, s / 2, h))]
    elif shape == "round":
        parts = [cylinders([(0, 0, 0)], [(0, 0, h)], s / 2, None, 16)]
    else:
        raise TypeError(f"unknown column shape {shape!r} (ibeam, square, round)")
    out = {"main": merge(parts)}
    if guard:
        g = s / 2 + 0.15
        out["guard"] = boxes([(0, -g, 0.4), (0, g, 0.4), (-g, 0, 0.4), (g, 0, 0.4)],
                             [(2 * g + 0.1, 0.1, 0.8), (2 * g + 0.1, 0.1, 0.8), (0.1, 2 * g, 0.8), (0.1, 2 * g, 0.8)])
    return out


@generator("conveyor")
def conveyor(rng: np.random.Generator, length: float = 10.0, width: float = 0.8, height: float = 0.9,
             leg_spacing: float = 2.5, load: int = 0) -> dict[str, MeshData]:
    """Belt conveyor along x: ``frame`` (side rails, legs, cross members), ``belt`` and, with
    ``load`` > 0, that many cartons on the belt (``load``)."""
    L, w, h = float(length), float(width), float(height)
    frame = [boxes([(0, -w / 2 - 0.03, h - 0.08), (0, w / 2 + 0.03, h - 0.08)], (L, 0.06, 0.18))]
    n = max(2, int(np.ceil(L / leg_spacing)) + 1)
    xs = np.linspace(-L / 2 + 0.1, L / 2 - 0.1, n)
    frame.append(boxes([(x, y, (h - 0.17) / 2) for x in xs for y in (-w / 2, w / 2)], (0.06, 0.06, h - 0.17)))
    frame.append(boxes([(x, 0, 0.25) for x in xs], (0.05, w, 0.05)))
    frame.append(cylinders([(x, -w / 2, h - 0.06) for x in (-L / 2, L / 2)],
                           [(x, w / 2, h - 0.06) for x in (-L / 2, L / 2)], 0.06, None, 10))
    belt = box_between((-L / 2, -w / 2 + 0.01, h - 0.12), (L / 2, w / 2 - 0.01, h))
    out = {"frame": merge(frame), "belt": belt}
    if int(load) > 0:
        xs = np.sort(rng.uniform(-L / 2 + 0.4, L / 2 - 0.4, int(load)))
        keep = np.concatenate([[True], np.diff(xs) > 0.7])
        xs = xs[keep]
        sz = rng.uniform(0.3, 0.55, (len(xs), 3)) * [1, 1, 0.8]
        out["load"] = boxes(np.column_stack([xs, rng.uniform(-0.1, 0.1, len(xs)), h + sz[:, 2] / 2]), sz)
    return out


@generator("industrial_hall")
def industrial_hall(rng: np.random.Generator, length: float = 120.0, width: float = 60.0,
                    height: float = 10.0, wall_thickness: float = 0.3, doors=(),
                    window_band=(6.0, 8.0), window_width: float = 4.0, window_spacing: float = 8.0,
                    beam_spacing: float = 10.0, purlin_spacing: float = 5.0) -> dict[str, MeshData]:
    """Shell of a hall centred on the origin (``length`` along x): ``walls`` with a band of
    ``windows`` and door openings, closed roller ``doors`` in them, a flat ``roof`` and roof
    ``beams`` (primary beams along y, purlins along x). ``doors`` = [[side, u, width, height], ...]
    with side in south (-y), north (+y), west (-x), east (+x) and u from the side's middle."""
    Lx, Wy, H, t = float(length), float(width), float(height), float(wall_thickness)
    hx, hy = Lx / 2, Wy / 2
    sides = {"south": ((-hx, -hy), (hx, -hy)), "north": ((hx, hy), (-hx, hy)),
             "west": ((-hx, hy), (-hx, -hy)), "east": ((hx, -hy), (hx, hy))}
    z0, z1 = (float(v) for v in window_band)
    walls, panes, leafs = [], [], []
    for name, (p0, p1) in sides.items():
        L = float(np.hypot(p1[0] - p0[0], p1[1] - p0[1]))
        ops = []
        dd = [(float(d[1]) + L / 2, float(d[2]), float(d[3])) for d in doors if d[0] == name]
        for u, w, h in dd:
            ops.append((u, w, h, 0.0))
        nwin = int((L - window_spacing) // window_spacing)
        for k in range(nwin):
            u = window_spacing * (k + 1) + (L - window_spacing * (nwin + 1)) / 2
            ops.append((u, window_width, z1 - z0, z0))
        w, p = wall_mesh(p0, p1, H, t, ops)
        walls.append(w)
        panes.append(p)
        d = (np.asarray(p1) - np.asarray(p0)) / L
        for u, wd, h in dd:  # roller shutters, slatted, closed
            n = max(3, int(h / 0.3))
            zs = (np.arange(n) + 0.5) * h / n
            c = np.column_stack([np.full(n, p0[0] + d[0] * u), np.full(n, p0[1] + d[1] * u), zs])
            # slats 2 cm wider than the opening each side: their ends sit in the jambs, not on the reveals
            leafs.append(boxes(c, (wd + 0.04, 0.06, h / n - 0.01), yaw=np.full(n, np.arctan2(d[1], d[0]))))
    # roof slab as two 10 m grids (underside facing down, top facing up) plus its edges
    nx, ny = max(1, int(np.ceil(Lx / 10.0))), max(1, int(np.ceil(Wy / 10.0)))
    gx, gy = np.linspace(-hx - 0.3, hx + 0.3, nx + 1), np.linspace(-hy - 0.3, hy + 0.3, ny + 1)
    under = grid_surface(gx, gy, np.full((ny + 1, nx + 1), H))
    under = MeshData(under.vertices, under.faces[:, ::-1])
    top = grid_surface(gx, gy, np.full((ny + 1, nx + 1), H + 0.25))
    edges = [vertical_strip(np.array(ring), H, H + 0.25, max_len=10.0) for ring in
             ([(-hx - 0.3, -hy - 0.3), (hx + 0.3, -hy - 0.3), (hx + 0.3, hy + 0.3), (-hx - 0.3, hy + 0.3), (-hx - 0.3, -hy - 0.3)],)]
    roof = merge([under, top] + edges)
    xs = np.arange(-hx + beam_spacing, hx - 1e-6, beam_spacing)
    beams = [boxes(np.column_stack([xs, np.zeros(len(xs)), np.full(len(xs), H - 0.45)]), (0.3, Wy - 2 * t, 0.9))]
    ys = np.arange(-hy + purlin_spacing, hy - 1e-6, purlin_spacing)
    beams.append(boxes(np.column_stack([np.zeros(len(ys)), ys, np.full(len(ys), H - 0.1)]), (Lx - 2 * t, 0.12, 0.2)))
    out = {"walls": merge(walls), "roof": roof, "beams": merge(beams)}
    if merge(panes).n_faces:
        out["windows"] = merge(panes)
    if leafs:
        out["doors"] = merge(leafs)
    return out
