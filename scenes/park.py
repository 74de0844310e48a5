"""``park``: a 224 x 224 m park on gently rolling terrain.

A winding gravel loop path (~480 m) with two cross paths meeting at a paved central plaza;
groves of pines and birches, solitary oaks on the lawns, bushes along the paths, benches,
lamps, info boards, a few people, and a rail fence around the edge. The seed changes the
terrain relief, the path shapes and all placement.

``routes["path"]`` is the closed loop path centreline (z = path surface).
"""
from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import LinearRing, LineString, Point

from sim.procedural.primitives import rounded_polyline
from sim.procedural.terrain import drape_polygon, terrain_height, terrain_surface
from sim.registry import register_scene
from sim.scene import Scene

from ._common import Occupancy, new_scene, place, prefab_from_parts, rng_for, sample_along, variant, yaw_facing

SIZE = 224.0
TERRAIN = dict(size=[SIZE, SIZE], cell=4.0, amplitude=1.6, wavelength=80.0, octaves=2, flat_border=16.0)
PATH_W, CROSS_W, PLAZA_R = 3.0, 2.2, 9.0
FENCE = SIZE / 2 - 4.0
OAKS = ["tree_oak", "tree_oak_2", "tree_oak_3", "tree_oak_4"]
BIRCHES = ["tree_birch", "tree_birch_2", "tree_birch_3", "tree_birch_4"]
PINES = ["tree_pine", "tree_pine_2", "tree_pine_3", "tree_pine_4"]
BUSHES = ["bush", "bush_2", "bush_3"]


def _loop(rng) -> np.ndarray:
    th = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    r = np.ones_like(th)
    for k in (2, 3, 4):
        r += rng.uniform(0.03, 0.07) * np.cos(k * th + rng.uniform(0, 2 * np.pi))
    R0 = 72.0
    pts = np.column_stack([1.08 * R0 * r * np.cos(th), 0.95 * R0 * r * np.sin(th)])
    ring = LinearRing(pts)
    n = int(ring.length // 1.0)
    return np.array([ring.interpolate(s).coords[0] for s in np.linspace(0, ring.length, n, endpoint=False)])


@register_scene("park", "Park on rolling terrain: loop path, plaza, groves of oak/pine/birch, benches, lamps")
def park(seed: int) -> Scene:
    scene = new_scene("park", seed)
    rng = rng_for(seed, "layout")
    tname = variant(scene, "terrain_hills_100", "park_terrain", **TERRAIN, seed=int(seed))
    place(scene, tname, 0, 0, 0, name="terrain")
    xs, ys, H = terrain_surface(int(seed), **TERRAIN)
    h = lambda x, y: terrain_height(x, y, seed=int(seed), **TERRAIN)

    # paths: the loop, two cross paths through the central plaza
    loop = _loop(rng)
    ring = LinearRing(loop)
    crosses = []
    a0 = rng.uniform(0, np.pi)
    for a in (a0, a0 + np.pi / 2 + rng.uniform(-0.3, 0.3)):
        ends = []
        for ang in (a, a + np.pi):
            ray = LineString([(0, 0), (300 * np.cos(ang), 300 * np.sin(ang))])
            hit = ray.intersection(ring)
            pts = [g for g in getattr(hit, "geoms", [hit])]
            ends.append(min(pts, key=lambda p: p.distance(Point(0, 0))).coords[0])
        mid = np.array(rng.normal(0, 5, 2))
        q1 = (np.asarray(ends[0]) + mid) / 2 + rng.normal(0, 6, 2)
        q2 = (np.asarray(ends[1]) + mid) / 2 + rng.normal(0, 6, 2)
        crosses.append(rounded_polyline([ends[0], q1, mid * 0, q2, ends[1]], 25.0, closed=False, step=1.0))
    plaza = Point(0, 0).buffer(PLAZA_R, quad_segs=8)
    paths = shapely.union_all([ring.buffer(PATH_W / 2, quad_segs=4)] +
                              [LineString(c).buffer(CROSS_W / 2, cap_style="flat", quad_segs=4) for c in crosses])
    paths = paths.difference(plaza)
    prefab_from_parts(scene, "park_paths", {"paths": drape_polygon(paths, xs, ys, H, 0.04),
                                            "plaza": drape_polygon(plaza, xs, ys, H, 0.05)},
                      {"paths": ("sidewalk", "gravel"), "plaza": ("sidewalk", "paving")})
    place(scene, "park_paths", 0, 0, 0, name="paths")
    route = np.column_stack([loop, h(loop[:, 0], loop[:, 1]) + 0.04])
    scene.routes["path"] = route
    scene.ground_layers = ["ground", "sidewalk"]
    scene.meta.update({"path_width": PATH_W, "terrain": dict(TERRAIN, seed=int(seed))})

    occ = Occupancy()
    walk = shapely.union_all([paths, plaza])
    near_path = walk.buffer(2.2)
    shapely.prepare(near_path)

    def z_at(x, y, sink=0.0):
        return float(h(x, y)) - sink

    # plaza: benches facing the centre, lamps, an info board
    for a in np.arange(0, 360, 60.0) + rng.uniform(0, 60):
        p = np.array([np.cos(np.radians(a)), np.sin(np.radians(a))]) * (PLAZA_R - 1.0)
        place(scene, "bench", p[0], p[1], z_at(*p) + 0.05, yaw_facing(-p[0], -p[1]))
        occ.add(p[0], p[1], 1.0)
    for a in np.arange(30, 390, 120.0):
        p = np.array([np.cos(np.radians(a)), np.sin(np.radians(a))]) * (PLAZA_R + 0.8)
        place(scene, "park_lamp", p[0], p[1], z_at(*p), rng.uniform(0, 360))
        occ.add(p[0], p[1], 0.8)
    # along the loop: lamps, benches facing the path, info boards at the cross-path junctions
    xy, t = sample_along(loop, True, 26.0, start=rng.uniform(0, 26))
    for k in range(len(xy)):
        nrm = np.array([-t[k, 1], t[k, 0]])
        side = 1.0 if k % 2 else -1.0
        p = xy[k] + nrm * side * (PATH_W / 2 + 0.7)
        if occ.take(p[0], p[1], 1.0) and not _near_any(p, crosses, 4.0):
            place(scene, "park_lamp", p[0], p[1], z_at(*p), rng.uniform(0, 360))
    xy, t = sample_along(loop, True, 37.0, start=rng.uniform(0, 37))
    for k in range(len(xy)):
        nrm = np.array([-t[k, 1], t[k, 0]])
        side = rng.choice([-1.0, 1.0])
        p = xy[k] + nrm * side * (PATH_W / 2 + 1.0)
        if not _near_any(p, crosses, 5.0) and occ.take(p[0], p[1], 1.2):
            f = -nrm * side
            place(scene, "bench", p[0], p[1], z_at(*p), yaw_facing(f[0], f[1]))
    for c in crosses:
        for end, nxt in ((c[0], c[3]), (c[-1], c[-4])):
            d = (nxt - end) / np.linalg.norm(nxt - end)
            p = end + d * 4.0 + np.array([-d[1], d[0]]) * (CROSS_W / 2 + 1.0)
            if occ.take(p[0], p[1], 1.0):
                place(scene, "sign_info_board", p[0], p[1], z_at(*p), yaw_facing(-d[1], d[0]))
    for c in crosses:  # lamps along the cross paths
        xy, t = sample_along(c, False, 24.0, start=12.0)
        for k in range(len(xy)):
            p = xy[k] + np.array([-t[k, 1], t[k, 0]]) * (CROSS_W / 2 + 0.6) * (1 if k % 2 else -1)
            if np.hypot(*p) > PLAZA_R + 3 and occ.take(p[0], p[1], 1.0):
                place(scene, "park_lamp", p[0], p[1], z_at(*p), rng.uniform(0, 360))

    # trees: conifer and birch groves, oaks on the lawns; none on or next to the paths
    rt = rng_for(seed, "trees")
    lim = FENCE - 4.0
    groves = [(PINES, 30, 14.0, 4.0), (PINES, 22, 10.0, 4.0), (BIRCHES, 24, 11.0, 3.5), (BIRCHES, 18, 9.0, 3.5),
              (OAKS + BIRCHES, 16, 12.0, 5.0)]
    for names, n, sigma, spacing in groves:
        c = rt.uniform(-lim + 15, lim - 15, 2)
        placed = 0
        for _ in range(40 * n):
            if placed >= n:
                break
            p = c + rt.normal(0, sigma, 2)
            if np.any(np.abs(p) > lim) or near_path.contains(Point(*p)) or np.hypot(*p) < PLAZA_R + 4:
                continue
            if occ.take(p[0], p[1], spacing / 2):
                place(scene, str(rt.choice(names)), p[0], p[1], z_at(*p, 0.1), rt.uniform(0, 360))
                placed += 1
    placed = 0
    for _ in range(3000):
        if placed >= 45:
            break
        p = rt.uniform(-lim, lim, 2)
        if near_path.contains(Point(*p)) or np.hypot(*p) < PLAZA_R + 5:
            continue
        if occ.take(p[0], p[1], 4.0):
            place(scene, str(rt.choice(OAKS + OAKS + PINES + BIRCHES)), p[0], p[1], z_at(*p, 0.1), rt.uniform(0, 360))
            placed += 1
    # bushes along the paths and around the plaza
    rb = rng_for(seed, "bushes")
    edge = walk.buffer(3.2).exterior if walk.buffer(3.2).geom_type == "Polygon" else None
    lines = [np.asarray(edge.coords)] if edge is not None else []
    lines += [np.asarray(r.coords) for r in walk.buffer(3.2).interiors] if edge is not None else []
    for ln in lines:
        xy, _ = sample_along(ln, False, 9.0, start=rb.uniform(0, 9))
        for p in xy:
            if rb.random() < 0.45 and np.all(np.abs(p) < lim) and occ.take(p[0], p[1], 1.2):
                place(scene, str(rb.choice(BUSHES)), p[0], p[1], z_at(*p, 0.05), rb.uniform(0, 360))
    # people on the lawns and at the plaza (not on the loop)
    rp = rng_for(seed, "people")
    placed = 0
    for _ in range(500):
        if placed >= 10:
            break
        p = rp.uniform(-60, 60, 2)
        if ring.distance(Point(*p)) < PATH_W or not occ.take(p[0], p[1], 0.8):
            continue
        place(scene, str(rp.choice(["person_a", "person_b", "person_c"])), p[0], p[1], z_at(*p), rp.uniform(0, 360))
        placed += 1
    # a rail fence around the park (the terrain is flat at its edges)
    for (x0, y0), (x1, y1) in (((-FENCE, -FENCE), (FENCE, -FENCE)), ((FENCE, -FENCE), (FENCE, FENCE)),
                               ((FENCE, FENCE), (-FENCE, FENCE)), ((-FENCE, FENCE), (-FENCE, -FENCE))):
        L = np.hypot(x1 - x0, y1 - y0)
        n = int(np.ceil(L / 5.0))
        for k in range(n):
            f = (k + 0.5) / n
            place(scene, "fence_rail_5m", x0 + (x1 - x0) * f, y0 + (y1 - y0) * f, 0.0,
                  np.degrees(np.arctan2(y1 - y0, x1 - x0)), scale=[L / n / 5.0, 1.0, 1.0])
    return scene


def _near_any(p, lines, r) -> bool:
    return any(np.min(np.linalg.norm(c - p, axis=1)) < r for c in lines)
