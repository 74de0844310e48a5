"""Street furniture and vehicles: cars, street lamps, signs, traffic lights, benches, people,
fences, garden walls, bollards. Frame: z-up, base on z = 0; front faces -y unless noted (cars
point along +x)."""
from __future__ import annotations

import numpy as np

from ..assets import generator
from ..scene import MeshData
from .primitives import box_between, boxes, cylinders, extrude_xz, merge, rot_x, rot_y, spheres, wall_mesh

# Side profiles per car style: z fractions of the height (beltline, hood front, rear deck), x
# fractions of the length (windshield base, roof front, roof rear, rear window base).
_CAR_STYLES = {
    "sedan": dict(belt=0.62, hood=0.52, deck=0.62, ws=0.20, rf=0.02, rr=-0.22, rb=-0.34),
    "hatchback": dict(belt=0.6, hood=0.5, deck=0.62, ws=0.22, rf=0.05, rr=-0.38, rb=-0.47),
    "suv": dict(belt=0.6, hood=0.55, deck=0.6, ws=0.26, rf=0.12, rr=-0.44, rb=-0.48),
    "van": dict(belt=0.48, hood=0.45, deck=0.5, ws=0.40, rf=0.30, rr=-0.49, rb=-0.5),
}


def _slanted_panel(a, b, width, inset=0.05, thick=0.02, out=0.012) -> MeshData:
    """A thin panel lying on the (x, z) segment a -> b (front-to-back along a car's top)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = np.array([b[0] - a[0], 0.0, b[1] - a[1]])
    L = np.linalg.norm(d)
    d /= L
    n = np.array([d[2], 0.0, -d[0]])
    if n[2] < 0:
        n = -n
    R = np.column_stack([d, np.cross(n, d), n])
    mid = np.array([(a[0] + b[0]) / 2, 0.0, (a[1] + b[1]) / 2]) + n * (out - thick / 2 + 0.005)
    return boxes([mid], [(L - 2 * inset, width, thick)], R=[R])


@generator("car")
def car(rng: np.random.Generator, length: float = 4.5, width: float = 1.8, height: float = 1.45,
        style: str = "sedan", wheel_radius: float = 0.32, wheel_width: float = 0.22,
        clearance: float = 0.16) -> dict[str, MeshData]:
    """A car pointing along +x: parts ``body`` (with wheel arches, mirrors, lights),
    ``windows`` (windshield, rear and side glass) and ``wheels``."""
    from shapely.geometry import Point, Polygon

    if style not in _CAR_STYLES:
        raise TypeError(f"unknown car style {style!r} (expected one of {', '.join(_CAR_STYLES)})")
    s = _CAR_STYLES[style]
    L, W, H, r, c = float(length), float(width), float(height), float(wheel_radius), float(clearance)
    xr, xf = -L / 2, L / 2
    belt, hood, deck = s["belt"] * H, s["hood"] * H, s["deck"] * H
    xws, xrf, xrr, xrb = s["ws"] * L, s["rf"] * L, s["rr"] * L, s["rb"] * L
    wx = 0.31 * L if style != "van" else 0.33 * L
    prof = [(xr + 0.08, c), (xf - 0.15, c), (xf, c + 0.18), (xf, hood - 0.08), (xf - 0.1, hood),
            (xws, belt)]
    if xrb > xr + 0.15:
        prof += [(xrb, belt), (xr + 0.06, deck), (xr, deck - 0.1)]
    else:
        prof += [(xr, belt)]
    prof += [(xr, c + 0.12)]
    lower = Polygon(prof).buffer(0)
    for x in (-wx, wx):
        lower = lower.difference(Point(x, r).buffer(r + 0.05, quad_segs=4))
    Wc = W * 0.86
    body = [extrude_xz(list(lower.exterior.coords)[:-1], W)]
    cabin = [(xws, belt - 0.02), (xrf, H), (xrr, H), (xrb, belt - 0.02)]
    body.append(extrude_xz(cabin, Wc))
    # mirrors and lamps
    my = W / 2 + 0.08
    body.append(boxes([(xws - 0.05, my, belt + 0.08), (xws - 0.05, -my, belt + 0.08)], (0.12, 0.16, 0.1)))
    ly = W / 2 - 0.25
    body.append(boxes([(xf - 0.01, ly, hood - 0.18), (xf - 0.01, -ly, hood - 0.18),
                       (xr + 0.01, ly, deck - 0.2), (xr + 0.01, -ly, deck - 0.2)], (0.04, 0.35, 0.12)))
    # windows: windshield, rear glass, side windows split by the B pillar
    win = [_slanted_panel((xws, belt), (xrf, H), Wc - 0.12),
           _slanted_panel((xrr, H), (xrb, belt), Wc - 0.12)]
    side = Polygon(cabin).buffer(-0.06, join_style="mitre")
    bp = (xrf + xrr) / 2
    from shapely.geometry import box as sbox
    for piece in (side.intersection(sbox(-L, -1, bp - 0.06, 10)), side.intersection(sbox(bp + 0.06, -1, L, 10))):
        for g in getattr(piece, "geoms", [piece]):
            if g.geom_type == "Polygon" and g.area > 0.02:
                pts = list(g.exterior.coords)[:-1]
                win.append(extrude_xz(pts, 0.02, y0=Wc / 2 - 0.005))
                win.append(extrude_xz(pts, 0.02, y0=-Wc / 2 - 0.015))
    wy = W / 2 - wheel_width / 2 - 0.02
    cen = np.array([(x, y, r) for x in (-wx, wx) for y in (-wy, wy)])
    half = np.array([0.0, wheel_width / 2, 0.0])
    wheels = cylinders(cen - half, cen + half, r, None, 12)
    return {"body": merge(body), "windows": merge(win), "wheels": wheels}


@generator("street_lamp")
def street_lamp(rng: np.random.Generator, height: float = 6.0, arm: float = 1.4, heads: int = 1,
                pole_radius: float = 0.09) -> dict[str, MeshData]:
    """Street lamp: tapered pole on a base, arm(s) along +x (and -x for ``heads`` = 2), lamp heads."""
    h = float(height)
    pole = [cylinders([(0, 0, 0)], [(0, 0, 0.6)], pole_radius * 1.7, pole_radius * 1.5, 10),
            cylinders([(0, 0, 0.5)], [(0, 0, h)], pole_radius, pole_radius * 0.6, 10)]
    lamp = []
    for sgn in ([1.0] if int(heads) < 2 else [1.0, -1.0]):
        tip = (sgn * arm, 0.0, h + 0.15)
        pole.append(cylinders([(0, 0, h - 0.35)], [tip], 0.04, 0.035, 6))
        lamp.append(box_between((sgn * arm - 0.35 + sgn * 0.1, -0.14, h + 0.02), (sgn * arm + 0.25 + sgn * 0.1, 0.14, h + 0.16)))
        lamp.append(box_between((sgn * arm - 0.3 + sgn * 0.1, -0.11, h - 0.01), (sgn * arm + 0.2 + sgn * 0.1, 0.11, h + 0.03)))
    return {"pole": merge(pole), "lamp": merge(lamp)}


@generator("sign")
def sign(rng: np.random.Generator, shape: str = "rect", size=(0.6, 0.6), pole_height: float = 2.2,
         pole_radius: float = 0.035, thickness: float = 0.03) -> dict[str, MeshData]:
    """Road/info sign: parts ``pole`` and ``panel`` (facing -y). Shapes: rect, circle, triangle,
    octagon, diamond; ``size`` is (width, height) of the panel."""
    sz = np.broadcast_to(np.asarray(size, float), (2,))
    w, hh = float(sz[0]), float(sz[1])
    zc = float(pole_height) + hh / 2
    yc = -pole_radius - thickness / 2 - 0.005
    if shape == "rect":
        panel = boxes([(0, yc, zc)], [(w, thickness, hh)])
    elif shape == "diamond":
        panel = boxes([(0, yc, zc)], [(w / 2 ** 0.5, thickness, hh / 2 ** 0.5)], R=[rot_y(np.pi / 4)])
    elif shape in ("circle", "octagon"):
        n = 20 if shape == "circle" else 8
        m = cylinders([(0, yc - thickness / 2, zc)], [(0, yc + thickness / 2, zc)], w / 2, None, n)
        if shape == "octagon":
            v = m.vertices - [0, yc, zc]
            v = v @ rot_y(np.pi / 8).T
            m = MeshData(v + [0, yc, zc], m.faces)
        panel = m
    elif shape == "triangle":
        tri = [(-w / 2, zc - hh / 2), (w / 2, zc - hh / 2), (0.0, zc + hh / 2)]
        panel = extrude_xz(tri, thickness, y0=yc - thickness / 2)
    else:
        raise TypeError(f"unknown sign shape {shape!r} (rect, circle, triangle, octagon, diamond)")
    top = zc + hh / 2 - 0.02 if shape != "triangle" else zc
    pole = cylinders([(0, 0, 0)], [(0, 0, top)], pole_radius, None, 8)
    return {"pole": pole, "panel": panel}


@generator("traffic_light")
def traffic_light(rng: np.random.Generator, pole_height: float = 3.2, arm: float = 0.0) -> dict[str, MeshData]:
    """Traffic light: ``pole`` and a ``head`` housing with three lamp visors facing -y."""
    ph = float(pole_height)
    hx = float(arm)
    pole = [cylinders([(0, 0, 0)], [(0, 0, ph + (0.3 if hx else 0))], 0.07, 0.06, 10)]
    if hx:
        pole.append(cylinders([(0, 0, ph + 0.2)], [(hx, 0, ph + 0.2)], 0.05, 0.04, 6))
    x0, z0 = hx, ph - 0.5 if not hx else ph - 0.8
    head = [box_between((x0 - 0.17, -0.25, z0), (x0 + 0.17, -0.05, z0 + 0.95))]
    zs = z0 + np.array([0.17, 0.47, 0.77])
    head.append(cylinders(np.column_stack([np.full(3, x0), np.full(3, -0.25), zs]),
                          np.column_stack([np.full(3, x0), np.full(3, -0.33), zs]), 0.12, None, 10))
    return {"pole": merge(pole), "head": merge(head)}


@generator("bench")
def bench(rng: np.random.Generator, length: float = 1.8, seat_height: float = 0.45, back: bool = True) -> dict[str, MeshData]:
    """Park bench facing -y: wooden ``seat`` slats (and backrest) on a metal ``frame``."""
    L, zs = float(length), float(seat_height)
    ys = np.array([-0.16, -0.05, 0.06, 0.17])
    seat = [boxes(np.column_stack([np.zeros(4), ys, np.full(4, zs)]), (L, 0.095, 0.035))]
    fx = L / 2 - 0.18
    frame = [boxes([(x, y, zs / 2) for x in (-fx, fx) for y in (-0.17, 0.15)], (0.05, 0.05, zs)),
             boxes([(x, 0.0, zs - 0.03) for x in (-fx, fx)], (0.05, 0.44, 0.04))]
    if back:
        R = rot_x(np.deg2rad(-14))
        c = [(0.0, 0.27 + 0.08 * k, zs + 0.2 + 0.16 * k) for k in range(2)]
        seat.append(boxes(c, (L, 0.035, 0.11), R=[R, R]))
        frame.append(boxes([(x, 0.27, zs + 0.24) for x in (-fx, fx)], (0.05, 0.04, 0.5), R=[R, R]))
        frame.append(boxes([(x, 0.0, zs + 0.22) for x in (-L / 2 + 0.05, L / 2 - 0.05)], (0.05, 0.45, 0.04)))
    return {"seat": merge(seat), "frame": merge(frame)}


@generator("person")
def person(rng: np.random.Generator, height: float = 1.75, stride: float = 0.3, build: float = 1.0) -> dict[str, MeshData]:
    """A simple standing/walking person facing -y (part ``body``): legs, torso, arms, head."""
    h, b = float(height), float(build)
    st = float(stride) * rng.uniform(0.0, 1.0)
    hip = 0.52 * h
    legs = cylinders([(-0.1 * b, 0, hip), (0.1 * b, 0, hip)],
                     [(-0.1 * b, -st / 2, 0.06), (0.1 * b, st / 2, 0.06)], 0.075 * b, 0.05 * b, 8)
    feet = boxes([(-0.1 * b, -st / 2 - 0.06, 0.04), (0.1 * b, st / 2 - 0.06, 0.04)], (0.1, 0.24, 0.08))
    torso = cylinders([(0, 0, hip - 0.05)], [(0, 0, 0.82 * h)], 0.16 * b, 0.19 * b, 10)
    torso = MeshData(torso.vertices * [1.0, 0.62, 1.0], torso.faces)
    sh = 0.8 * h
    arms = cylinders([(-0.22 * b, 0, sh), (0.22 * b, 0, sh)],
                     [(-0.25 * b, st / 2, 0.47 * h), (0.25 * b, -st / 2, 0.47 * h)], 0.05 * b, 0.04 * b, 6)
    neck = cylinders([(0, 0, 0.81 * h)], [(0, 0, 0.87 * h)], 0.05, None, 6)
    head = spheres([(0, -0.01, 0.93 * h)], [(0.095, 0.11, 0.12)], 1)
    return {"body": merge([legs, feet, torso, arms, neck, head])}


@generator("fence")
def fence(rng: np.random.Generator, length: float = 5.0, height: float = 1.2, style: str = "rail",
          post_spacing: float = 2.5) -> dict[str, MeshData]:
    """A straight fence along x centred on the origin (part ``main``): styles rail, picket, mesh."""
    L, h = float(length), float(height)
    n = max(2, int(np.ceil(L / post_spacing)) + 1)
    xs = np.linspace(-L / 2, L / 2, n)
    parts = [boxes(np.column_stack([xs, np.zeros(n), np.full(n, h / 2)]), (0.08, 0.08, h))]
    if style == "rail":
        zs = [0.35 * h, 0.65 * h, 0.92 * h]
        parts.append(boxes([(0, 0.0, z) for z in zs], (L, 0.04, 0.09)))
    elif style == "picket":
        parts.append(boxes([(0, 0.05, z) for z in (0.25 * h, 0.75 * h)], (L, 0.02, 0.08)))
        m = max(2, int(L / 0.13))
        px = np.linspace(-L / 2 + 0.05, L / 2 - 0.05, m)
        parts.append(boxes(np.column_stack([px, np.full(m, 0.07), np.full(m, 0.46 * h)]), (0.07, 0.02, 0.92 * h)))
    elif style == "mesh":
        parts.append(boxes([(0, 0, h / 2 + 0.05)], (L, 0.01, h - 0.1)))
        parts.append(boxes([(0, 0, h - 0.02)], (L, 0.04, 0.04)))
    else:
        raise TypeError(f"unknown fence style {style!r} (rail, picket, mesh)")
    return {"main": merge(parts)}


@generator("wall")
def wall(rng: np.random.Generator, length: float = 5.0, height: float = 2.0, thickness: float = 0.25,
         openings=(), coping: bool = True) -> dict[str, MeshData]:
    """A straight wall along x centred on the origin (part ``main``), with optional rectangular
    openings [u_centre_from_middle, width, height, sill] (window openings get a ``glass`` part)."""
    L, h, t = float(length), float(height), float(thickness)
    ops = [(float(o[0]) + L / 2, float(o[1]), float(o[2]), float(o[3])) for o in openings]
    m, panes = wall_mesh((-L / 2, 0), (L / 2, 0), h, t, ops, extend=False)
    parts = [m]
    if coping:
        parts.append(box_between((-L / 2 - 0.03, -t / 2 - 0.04, h), (L / 2 + 0.03, t / 2 + 0.04, h + 0.06)))
    out = {"main": merge(parts)}
    if panes.n_faces:
        out["glass"] = panes
    return out


@generator("bollard")
def bollard(rng: np.random.Generator, height: float = 0.9, radius: float = 0.1) -> dict[str, MeshData]:
    h, r = float(height), float(radius)
    return {"main": merge([cylinders([(0, 0, 0)], [(0, 0, h - r * 0.5)], r, None, 10),
                           spheres([(0, 0, h - r * 0.5)], [(r, r, r * 0.5)], 1)])}
