"""``town``: a 4 x 3 grid of urban blocks on a ring road, with a 1.5 km drivable loop.

Layout (fixed): road centrelines at x = -200, -100, 0, 100, 200 and y = -135, -45, 45, 135; the
outer ring has rounded corners. Roads are 12 m wide (two 3.5 m lanes plus 2.5 m parking strips),
sidewalks 3.5 m with 0.15 m curbs. The two central blocks are downtown (towers and blocks), the
east and west columns are residential (houses with gardens and fences), one of the four middle
edge blocks is a plaza, the rest are mixed blocks. The seed varies the buildings, street trees,
parked cars, signs, lamps, people and gardens.

``routes["loop"]`` is a closed 1.5 km centreline loop (counter-clockwise seen from above, z = road
surface) that runs along the outer ring and dips into the town along x = +-100 and y = 45, so a
vehicle revisits places (loop closure) and passes downtown.
"""
from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import Polygon

from sim.procedural.primitives import rounded_polyline
from sim.procedural.roads import build_road_network
from sim.registry import register_scene
from sim.scene import Scene

from ._common import (Occupancy, new_scene, place, prefab_from_parts, rng_for, sample_along, variant,
                      yaw_facing)

X = (-200.0, -100.0, 0.0, 100.0, 200.0)
Y = (-135.0, -45.0, 45.0, 135.0)
ROAD_W, SIDEWALK_W, CURB, FILLET, LANE_W = 12.0, 3.5, 0.15, 7.0, 3.5
CORNER_R = 12.0
PARK_OFF = ROAD_W / 2 - 1.25
MARGIN = 40.0
LOOP_CORNERS = [(X[0], Y[0]), (X[4], Y[0]), (X[4], Y[3]), (X[3], Y[3]), (X[3], Y[2]), (X[1], Y[2]),
                (X[1], Y[3]), (X[0], Y[3])]
PAINTS = ["car_paint_red", "car_paint_blue", "car_paint_white", "car_paint_silver", "car_paint_black",
          "car_paint_green", "car_paint_white", "car_paint_silver", "car_paint_black"]
CARS = ["car_sedan", "car_sedan", "car_hatchback", "car_suv", "car_van"]
OAKS = ["tree_oak", "tree_oak_2", "tree_oak_3", "tree_oak_4"]
BIRCHES = ["tree_birch", "tree_birch_2", "tree_birch_3", "tree_birch_4"]
PINES = ["tree_pine", "tree_pine_2", "tree_pine_3", "tree_pine_4"]
BUSHES = ["bush", "bush_2", "bush_3"]


def network():
    """The town's road network (cached by :func:`build_road_network`)."""
    ring = rounded_polyline([(X[0], Y[0]), (X[-1], Y[0]), (X[-1], Y[-1]), (X[0], Y[-1])], CORNER_R, step=2.0)
    lines = [[[x, Y[0]], [x, Y[-1]]] for x in X[1:-1]] + [[[X[0], y], [X[-1], y]] for y in Y[1:-1]]
    return build_road_network(lines, [ring.tolist()], ROAD_W, SIDEWALK_W, CURB, FILLET, LANE_W,
                              extent=(X[0] - MARGIN, Y[0] - MARGIN, X[-1] + MARGIN, Y[-1] + MARGIN), tile=25.0)


def loop_route() -> np.ndarray:
    r = rounded_polyline(LOOP_CORNERS, CORNER_R, closed=True, step=2.0)
    return np.column_stack([r, np.zeros(len(r))])


# -- buildings ----------------------------------------------------------------------------------
_SIDES = {  # block side: direction along it, inward normal, yaw turning a -y front to face the street
    "S": ((1.0, 0.0), (0.0, 1.0), 0.0),
    "E": ((0.0, 1.0), (-1.0, 0.0), 90.0),
    "N": ((-1.0, 0.0), (0.0, -1.0), 180.0),
    "W": ((0.0, -1.0), (1.0, 0.0), -90.0),
}


def _q(v, step=0.5):
    return float(np.round(v / step) * step)


def _pick_building(rng, zone):
    """(template, params, width, depth, setback, gap)."""
    if zone == "residential":
        t = str(rng.choice(["house_a", "house_b", "house_c"]))
        w, d = _q(rng.uniform(8, 12.5)), _q(rng.uniform(7, 9.5))
        p = {"width": w, "depth": d, "floors": 1 if t == "house_b" else int(rng.integers(1, 3)),
             "roof_pitch_deg": float(rng.choice([30, 35, 40])), "seed": int(rng.integers(0, 4))}
        return t, p, w, d, _q(rng.uniform(5, 7)), rng.uniform(4, 9)
    if zone == "downtown" and rng.random() < 0.6:
        t = str(rng.choice(["tower_a", "tower_b"]))
        w, d = _q(rng.uniform(20, 30), 1.0), _q(rng.uniform(18, 24), 1.0)
        p = {"width": w, "depth": d, "floors": int(rng.integers(8, 21)), "seed": int(rng.integers(0, 3))}
        return t, p, w, d, 3.0, rng.uniform(5, 10)
    t = str(rng.choice(["building_block_a", "building_block_b", "building_block_c"]))
    w, d = _q(rng.uniform(16, 30), 1.0), _q(rng.uniform(12, 16), 1.0)
    p = {"width": w, "depth": d, "floors": int(rng.integers(3, 7)), "seed": int(rng.integers(0, 3))}
    return t, p, w, d, 1.5, (0.5 if rng.random() < 0.4 else rng.uniform(2, 6))


def _rect(cx, cy, w, d, along, inward):
    a, n = np.asarray(along), np.asarray(inward)
    c = np.array([cx, cy])
    pts = [c + a * sa * w / 2 + n * sn * d / 2 for sa, sn in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    return Polygon(pts)


def _fence_run(scene, p0, p1, prefab, piece=5.0):
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    L = float(np.linalg.norm(p1 - p0))
    if L < 1.0:
        return
    n = max(1, int(np.ceil(L / piece)))
    d = (p1 - p0) / L
    yaw = np.degrees(np.arctan2(d[1], d[0]))
    for k in range(n):
        c = p0 + d * (L / n) * (k + 0.5)
        place(scene, prefab, c[0], c[1], CURB, yaw, scale=[(L / n) / piece, 1.0, 1.0])


def _buildings(scene, rng, block, zone, footprints, fences: bool):
    x0, y0, x1, y1 = block
    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    inner = Polygon(corners).buffer(-0.5)
    fbounds = [f.bounds for f in footprints]  # (xmin, ymin, xmax, ymax) of each, read once
    for side, (along, inward, yaw) in _SIDES.items():
        start = np.array({"S": (x0, y0), "E": (x1, y0), "N": (x1, y1), "W": (x0, y1)}[side])
        L = (x1 - x0) if side in "SN" else (y1 - y0)
        t = rng.uniform(1.0, 4.0)
        fence_from = -np.inf  # fences of neighbouring plots must not overlap (coplanar faces)
        while t < L - 6.0:
            tpl, params, w, d, setback, gap = _pick_building(rng, zone)
            if t + w > L - 1.0:
                break
            c = start + np.asarray(along) * (t + w / 2) + np.asarray(inward) * (setback + d / 2)
            fp = _rect(c[0], c[1], w, d, along, inward)
            lo, hi = np.min(fp.exterior.coords, 0) - 0.6, np.max(fp.exterior.coords, 0) + 0.6
            if not inner.contains(fp) or any(
                    lo[0] < b[2] and b[0] < hi[0] and lo[1] < b[3] and b[1] < hi[1] for b in fbounds):
                t += 3.0
                continue
            name = variant(scene, tpl, **params)
            place(scene, name, c[0], c[1], CURB, yaw)
            footprints.append(fp)
            fbounds.append(fp.bounds)
            if fences:
                a, n = np.asarray(along), np.asarray(inward)
                f0 = start + a * max(t - 0.5, fence_from) + n * 0.8
                f1 = start + a * (t + w + 0.5) + n * 0.8
                fence_from = t + w + 0.5
                mid = (f0 + f1) / 2
                fence = "fence_rail_5m"
                _fence_run(scene, f0, mid - a * 0.8, fence)
                _fence_run(scene, mid + a * 0.8, f1, fence)
            t += w + gap


# -- street furniture ---------------------------------------------------------------------------
def _street_lines(rn):
    return [(c[:, :2], loop) for c, loop in zip(rn.centrelines, rn.loops)]


def _junction_pts(rn):
    g = rn.junctions
    return np.array([[p.centroid.x, p.centroid.y] for p in getattr(g, "geoms", [g]) if not p.is_empty])


def _near(pts, xy, r):
    if not len(pts):
        return np.zeros(len(xy), bool)
    d = np.min(np.linalg.norm(xy[:, None, :] - pts[None], axis=2), axis=1)
    return d < r


def _curvy(line, loop, xy, t, span=8.0):
    """True where the line bends (ring corners) near each sample."""
    out = np.zeros(len(xy), bool)
    for k, (p, tt) in enumerate(zip(xy, t)):
        d = np.linalg.norm(line - p, axis=1)
        near = line[d < span]
        if len(near) > 2:
            dd = np.diff(near, axis=0)
            ang = np.arctan2(dd[:, 1], dd[:, 0])
            out[k] = np.ptp(np.unwrap(ang)) > np.deg2rad(8)
    return out


@register_scene("town", "Urban blocks, towers, houses, street trees, parked cars and a 1.5 km road loop")
def town(seed: int) -> Scene:
    scene = new_scene("town", seed)
    rn = network()
    prefab_from_parts(scene, "town_roads", rn.parts, {
        "road": ("road", "asphalt"), "sidewalk": ("sidewalk", "paving"),
        "markings": ("road", "road_paint"), "ground": ("ground", "grass")}, source="scenes/town.py")
    place(scene, "town_roads", 0.0, 0.0, 0.0, name="roads")
    scene.routes["loop"] = loop_route()
    scene.ground_layers = ["ground", "road", "sidewalk"]
    scene.meta.update({"lane_width": LANE_W, "lanes": 2, "road_width": ROAD_W, "curb_height": CURB,
                       "drive_side": "right", "parking_offset": PARK_OFF})

    sidewalk = rn.sidewalk
    shapely.prepare(sidewalk)
    junc = _junction_pts(rn)
    occ = Occupancy()
    lines = _street_lines(rn)
    hw = ROAD_W / 2

    # blocks and zoning
    rz = rng_for(seed, "zoning")
    plaza = [(1, 0), (2, 0), (1, 2), (2, 2)][int(rz.integers(0, 4))]
    inset = hw + SIDEWALK_W
    blocks = {}
    for i in range(4):
        for j in range(3):
            zone = ("plaza" if (i, j) == plaza else "downtown" if (j == 1 and i in (1, 2))
                    else "residential" if i in (0, 3) else "mixed")
            blocks[(i, j)] = ((X[i] + inset, Y[j] + inset, X[i + 1] - inset, Y[j + 1] - inset), zone)

    # lamps: every ~32 m, alternating sides, arm over the road
    for li, (line, loop) in enumerate(lines):
        xy, t = sample_along(line, loop, 32.0, start=8.0)
        nrm = np.column_stack([-t[:, 1], t[:, 0]])
        for k in range(len(xy)):
            side = 1.0 if k % 2 == 0 else -1.0
            p = xy[k] + nrm[k] * side * (hw + 0.5)
            if _near(junc, p[None], hw + FILLET + 2.0)[0] or not sidewalk.contains(shapely.Point(*p)):
                continue
            if occ.take(p[0], p[1], 1.0):
                d = -nrm[k] * side
                place(scene, "street_lamp", p[0], p[1], CURB, np.degrees(np.arctan2(d[1], d[0])))

    # signs and traffic lights at the junctions, facing approaching traffic
    rs = rng_for(seed, "signs")
    geoms = [shapely.LineString(np.vstack([l, l[:1]]) if lp else l) for l, lp in lines]
    for J in junc:
        downtown = abs(J[1]) < 50 and abs(J[0]) < 50
        for g in geoms:
            if g.distance(shapely.Point(*J)) > 0.5:
                continue
            s0 = g.project(shapely.Point(*J))
            for sgn in (-1.0, 1.0):
                s1 = s0 + sgn * (hw + FILLET + 2.0)
                if g.is_ring:
                    s1 %= g.length
                elif not (0 <= s1 <= g.length):
                    continue
                a = np.asarray(g.interpolate(s1).coords[0])
                dirv = (J - a) / max(np.linalg.norm(J - a), 1e-9)  # travel direction towards J
                right = np.array([dirv[1], -dirv[0]])
                p = a + right * (hw + 0.8)
                if not sidewalk.contains(shapely.Point(*p)) or not occ.take(p[0], p[1], 0.8):
                    continue
                yaw = yaw_facing(-dirv[0], -dirv[1])
                if downtown:
                    place(scene, "traffic_light", p[0], p[1], CURB, yaw)
                else:
                    kind = ["sign_stop", "sign_yield", "sign_priority", "sign_street_name", None][int(rs.integers(0, 5))]
                    if kind:
                        place(scene, kind, p[0], p[1], CURB, yaw)
    for line, loop in lines[-1:]:  # speed limit signs along the ring
        xy, t = sample_along(line, loop, 150.0, start=60.0)
        for k in range(len(xy)):
            right = np.array([t[k, 1], -t[k, 0]])
            p = xy[k] + right * (hw + 0.8)
            if sidewalk.contains(shapely.Point(*p)) and occ.take(p[0], p[1], 0.8):
                place(scene, "sign_speed", p[0], p[1], CURB, yaw_facing(-t[k, 0], -t[k, 1]))

    # buildings (before trees, so gardens avoid them)
    rb = rng_for(seed, "buildings")
    footprints: list = []
    for (i, j), (rect, zone) in sorted(blocks.items()):
        if zone != "plaza":
            _buildings(scene, rb, rect, zone, footprints, fences=(zone == "residential"))

    # street trees: most streets are tree-lined, one species family per street
    rt = rng_for(seed, "street_trees")
    for line, loop in lines:
        if rt.random() < 0.25:
            continue
        fam = [OAKS, BIRCHES, OAKS + BIRCHES][int(rt.integers(0, 3))]
        xy, t = sample_along(line, loop, rt.uniform(18.0, 24.0), start=rt.uniform(0, 8))
        nrm = np.column_stack([-t[:, 1], t[:, 0]])
        for side in (1.0, -1.0):
            for k in range(len(xy)):
                p = xy[k] + nrm[k] * side * (hw + 1.4) + t[k] * rt.uniform(-1.0, 1.0)
                if _near(junc, p[None], hw + FILLET + 3.0)[0] or not sidewalk.contains(shapely.Point(*p)):
                    continue
                if rt.random() < 0.2 or not occ.take(p[0], p[1], 1.6):
                    continue
                place(scene, str(rt.choice(fam)), p[0], p[1], CURB - 0.05, rt.uniform(0, 360))

    # parked cars in the parking strips (straight stretches only)
    rc = rng_for(seed, "cars")
    for line, loop in lines:
        xy, t = sample_along(line, loop, 6.5, start=rc.uniform(0, 6.5))
        bad = _near(junc, xy, hw + FILLET + 8.0) | _curvy(line, loop, xy, t)
        nrm = np.column_stack([-t[:, 1], t[:, 0]])
        for side in (1.0, -1.0):
            for k in np.nonzero(~bad)[0]:
                if rc.random() > 0.2:
                    continue
                p = xy[k] + nrm[k] * side * (PARK_OFF + rc.uniform(-0.15, 0.15))
                head = t[k] if side < 0 else -t[k]  # parked with the traffic of that side
                yaw = np.degrees(np.arctan2(head[1], head[0])) + rc.uniform(-2, 2)
                place(scene, str(rc.choice(CARS)), p[0], p[1], 0.0, yaw,
                      part_materials={"body": str(rc.choice(PAINTS))})

    # people and benches on the sidewalks
    rp = rng_for(seed, "people")
    people = ["person_a", "person_b", "person_c"]
    n_people = 0
    for _ in range(400):
        if n_people >= 30:
            break
        line, loop = lines[int(rp.integers(0, len(lines)))]
        xy, t = sample_along(line, loop, 1.0, start=rp.uniform(0, 1))
        k = int(rp.integers(0, len(xy)))
        side = rp.choice([-1.0, 1.0])
        nrm = np.array([-t[k, 1], t[k, 0]])
        p = xy[k] + nrm * side * (hw + rp.uniform(1.8, 3.0))
        if not sidewalk.contains(shapely.Point(*p)) or not occ.take(p[0], p[1], 0.6):
            continue
        d = t[k] * rp.choice([-1.0, 1.0])
        place(scene, str(rp.choice(people)), p[0], p[1], CURB, yaw_facing(d[0], d[1]))
        n_people += 1

    # plaza: paved square, a ring of trees, benches facing the centre, lamps, people
    (px0, py0, px1, py1), _ = blocks[plaza]
    pc = np.array([(px0 + px1) / 2, (py0 + py1) / 2])
    sq = variant(scene, "ground_gravel_20", "plaza_square", size=[44.0, 34.0], cell=5.0)
    place(scene, sq, pc[0], pc[1], CURB + 0.02)
    rq = rng_for(seed, "plaza")
    for a in np.arange(0, 360, 18.0) + rq.uniform(0, 18):
        p = pc + np.array([np.cos(np.radians(a)) * 31, np.sin(np.radians(a)) * 27])
        if occ.take(p[0], p[1], 2.0):
            place(scene, str(rq.choice(OAKS)), p[0], p[1], CURB - 0.05, rq.uniform(0, 360))
    for a in np.arange(0, 360, 45.0):
        p = pc + np.array([np.cos(np.radians(a)) * 14, np.sin(np.radians(a)) * 11])
        place(scene, "bench", p[0], p[1], CURB + 0.02, yaw_facing(*(pc - p)))
        q = pc + np.array([np.cos(np.radians(a + 22.5)) * 19, np.sin(np.radians(a + 22.5)) * 15])
        place(scene, "park_lamp", q[0], q[1], CURB + 0.02, rq.uniform(0, 360))
    for _ in range(8):
        p = pc + rq.uniform(-18, 18, 2) * [1, 0.8]
        if occ.take(p[0], p[1], 0.8):
            place(scene, str(rq.choice(people)), p[0], p[1], CURB + 0.02, rq.uniform(0, 360))
    for _ in range(10):
        p = np.array([rq.uniform(px0 + 2, px1 - 2), rq.uniform(py0 + 2, py1 - 2)])
        if abs(p[0] - pc[0]) > 23 or abs(p[1] - pc[1]) > 18:
            if occ.take(p[0], p[1], 1.5):
                place(scene, str(rq.choice(BUSHES)), p[0], p[1], CURB - 0.05, rq.uniform(0, 360))

    # gardens and courtyards: trees and bushes behind and between the buildings
    rg = rng_for(seed, "gardens")
    fp_union = shapely.union_all([f.buffer(2.5) for f in footprints]) if footprints else shapely.Polygon()
    shapely.prepare(fp_union)
    counts = {"residential": (5, 8), "mixed": (4, 4), "downtown": (2, 3)}
    for (i, j), ((x0, y0, x1, y1), zone) in sorted(blocks.items()):
        if zone == "plaza":
            continue
        n_tree, n_bush = counts[zone]
        fam = OAKS + BIRCHES + (PINES if zone == "residential" else [])
        for n, names, r, sink in ((n_tree, fam, 2.5, 0.05), (n_bush, BUSHES + ["hedge_4m"], 1.2, 0.05)):
            placed = 0
            for _ in range(60 * n):
                if placed >= n:
                    break
                p = np.array([rg.uniform(x0 + 3, x1 - 3), rg.uniform(y0 + 3, y1 - 3)])
                if fp_union.contains(shapely.Point(*p)) or not occ.take(p[0], p[1], r):
                    continue
                place(scene, str(rg.choice(names)), p[0], p[1], CURB - sink, rg.uniform(0, 360))
                placed += 1

    # the green belt outside the ring: rows of pines and birches
    rw = rng_for(seed, "belt")
    outer = shapely.box(X[0] - MARGIN + 4, Y[0] - MARGIN + 4, X[-1] + MARGIN - 4, Y[-1] + MARGIN - 4)
    keep_out = shapely.box(X[0] - inset - 4, Y[0] - inset - 4, X[-1] + inset + 4, Y[-1] + inset + 4)
    belt = outer.difference(keep_out)
    shapely.prepare(belt)
    bx0, by0, bx1, by1 = belt.bounds
    placed = 0
    for _ in range(3000):
        if placed >= 60:
            break
        p = np.array([rw.uniform(bx0, bx1), rw.uniform(by0, by1)])
        if not belt.contains(shapely.Point(*p)) or not occ.take(p[0], p[1], 3.5):
            continue
        place(scene, str(rw.choice(PINES + BIRCHES[:2])), p[0], p[1], CURB - 0.05, rw.uniform(0, 360))
        placed += 1
    return scene
