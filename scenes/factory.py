"""``factory``: a 120 x 60 x 10 m industrial hall (the setting of the reference's Publication II:
a vehicle driving loops in a factory).

A 4 m main aisle (yellow floor lines) runs around the hall; pallet racks stand back to back in
rows along the north wall, machines (CNC, presses, lathes, robot cells, tanks) along the south
wall, a conveyor line with workstations and the interior columns fill the middle, and pallets
and crates are staged at the loading doors (west) and the east end. The seed varies the rack
loads, machine choice and placement, crates and people.

``routes["loop"]`` is the closed loop along the main aisle centre (z = floor).
"""
from __future__ import annotations

import numpy as np

from sim.assets import generate
from sim.procedural.primitives import merge, ribbon, rounded_polyline
from sim.registry import register_scene
from sim.scene import Scene

from ._common import Occupancy, new_scene, place, prefab_from_parts, rng_for, variant

HX, HY, H = 60.0, 30.0, 10.0
LOOP_X, LOOP_Y, LOOP_R = 48.0, 18.0, 6.0
AISLE = 4.0
DOORS = [["west", -15.0, 4.0, 4.5], ["west", 0.0, 4.0, 4.5], ["west", 15.0, 4.0, 4.5], ["east", 0.0, 4.0, 4.5]]


def loop_route(step: float = 1.0) -> np.ndarray:
    r = rounded_polyline([(-LOOP_X, -LOOP_Y), (LOOP_X, -LOOP_Y), (LOOP_X, LOOP_Y), (-LOOP_X, LOOP_Y)],
                         LOOP_R, closed=True, step=step)
    return np.column_stack([r, np.zeros(len(r))])


@register_scene("factory", "Industrial hall 120 x 60 m: racks, machines, conveyor, crates, columns; aisle loop")
def factory(seed: int) -> Scene:
    scene = new_scene("factory", seed)
    hall = generate("industrial_hall", {"length": 2 * HX, "width": 2 * HY, "height": H, "doors": DOORS})
    prefab_from_parts(scene, "factory_hall", hall, {
        "walls": ("wall", "corrugated_metal"), "windows": ("window", "glass"), "doors": ("door", "metal_door"),
        "roof": ("roof", "roof_membrane"), "beams": ("roof", "steel_blue")})
    place(scene, "factory_hall", 0, 0, 0, name="hall")
    floor = variant(scene, "floor_concrete_20", "factory_floor", size=[2 * HX, 2 * HY], cell=5.0)
    place(scene, floor, 0, 0, 0, name="floor")
    route = loop_route()
    # aisle edge lines, 1 cm above the floor
    lines = merge([ribbon(rounded_polyline([(-LOOP_X - s * AISLE / 2, -LOOP_Y - s * AISLE / 2), (LOOP_X + s * AISLE / 2, -LOOP_Y - s * AISLE / 2),
                                            (LOOP_X + s * AISLE / 2, LOOP_Y + s * AISLE / 2), (-LOOP_X - s * AISLE / 2, LOOP_Y + s * AISLE / 2)],
                                           max(LOOP_R + s * AISLE / 2, 0.5), closed=True, step=1.0), 0.12, 0.01, closed=True)
                   for s in (-1.0, 1.0)])
    prefab_from_parts(scene, "factory_floor_lines", {"lines": lines}, {"lines": ("floor", "floor_paint_yellow")})
    place(scene, "factory_floor_lines", 0, 0, 0, name="floor_lines")
    occ = Occupancy()

    # columns: two interior rows and along the walls
    for x in (-40.0, -20.0, 0.0, 20.0, 40.0):
        for y in (-10.0, 10.0):
            place(scene, "column_steel_guarded", x, y, 0.0)
            occ.add(x, y, 0.8)
    for x in np.arange(-50.0, 51.0, 10.0):
        for y in (-HY + 0.5, HY - 0.5):
            place(scene, "column_steel", x, y, 0.0)
    for y in (-20.0, -10.0, 10.0, 20.0):
        for x in (-HX + 0.5, HX - 0.5):
            place(scene, "column_steel", x, y, 0.0)

    # north: back-to-back pallet racks in rows (racks along y), 3 m picking aisles
    rr = rng_for(seed, "racks")
    y_rack = (LOOP_Y + AISLE / 2 + 0.6 + HY - 1.4) / 2
    for k, xc in enumerate(np.arange(-45.0, 46.0, 5.4)):
        for dx in (-0.65, 0.65):
            name = variant(scene, str(rr.choice(["rack_3bay", "rack_3bay_b"])), fill=round(float(rr.uniform(0.35, 0.9)), 2),
                           seed=int(rr.integers(0, 6)))
            place(scene, name, xc + dx, y_rack, 0.0, 90.0)
    # south: machines facing the aisle
    rm = rng_for(seed, "machines")
    kinds = {"machine_cnc": (3.0, 2.0), "machine_press": (3.0, 2.2), "machine_lathe": (4.0, 1.5),
             "machine_robot": (4.0, 4.0), "machine_tank": (2.4, 2.4)}
    x = -46.0
    while True:
        kind = str(rm.choice(list(kinds)))
        w, d = kinds[kind]
        if x + w > 46.0:
            break
        yc = -LOOP_Y - AISLE / 2 - 1.2 - d / 2 - rm.uniform(0.0, 2.0)
        place(scene, kind, x + w / 2, yc, 0.0, 180.0)
        if rm.random() < 0.4:
            place(scene, str(rm.choice(["person_a", "person_b", "person_c"])), x + w / 2 + rm.uniform(-1, 1),
                  -LOOP_Y - AISLE / 2 - 0.7, 0.0, 180.0 + rm.uniform(-40, 40))
        x += w + rm.uniform(2.0, 4.0)
    # middle: conveyor line with workstations on both sides
    rc = rng_for(seed, "conveyor")
    for x in np.arange(-30.0, 31.0, 10.0):
        place(scene, "conveyor_10m", x, 0.0, 0.0, 0.0)
    for x in np.arange(-32.0, 33.0, 8.0):
        for side in (-1.0, 1.0):
            if rc.random() < 0.75:
                kind = str(rc.choice(["machine_cnc", "machine_lathe", "machine_cnc"]))
                place(scene, kind, x + rc.uniform(-0.5, 0.5), side * 5.0, 0.0, 0.0 if side > 0 else 180.0)
                occ.add(x, side * 5.0, 2.5)
            if rc.random() < 0.35:
                place(scene, str(rc.choice(["person_a", "person_b", "person_c"])), x + 2.5, side * 1.3, 0.0,
                      180.0 if side > 0 else 0.0)
    # staging: pallets and crates at the loading doors (west), the east end and inside the loop
    rs = rng_for(seed, "staging")
    goods = ["pallet_load", "pallet_load", "crate_wood", "crate_wood_small", "carton"]
    zones = [((-HX + 1.5, -HY + 2.0, -LOOP_X - AISLE / 2 - 1.0, HY - 2.0), 30),
             ((LOOP_X + AISLE / 2 + 1.0, -HY + 2.0, HX - 1.5, HY - 2.0), 18),
             ((-LOOP_X + AISLE / 2 + 1.0, -LOOP_Y + AISLE / 2 + 1.0, -36.0, LOOP_Y - AISLE / 2 - 1.0), 16),
             ((36.0, -LOOP_Y + AISLE / 2 + 1.0, LOOP_X - AISLE / 2 - 1.0, LOOP_Y - AISLE / 2 - 1.0), 16)]
    for y in (-24.0, -20.5):  # tanks at the east end
        place(scene, "machine_tank", HX - 3.0, y, 0.0, 0.0)
        occ.add(HX - 3.0, y, 2.2)
    door_lanes = [d[1] for d in DOORS]
    for (x0, y0, x1, y1), n in zones:
        placed = 0
        for _ in range(80 * n):
            if placed >= n:
                break
            p = np.array([rs.uniform(x0, x1), rs.uniform(y0, y1)])
            if abs(p[0]) > HX - 10 and any(abs(p[1] - u) < 3.5 for u in door_lanes):
                continue  # keep the door approaches free
            if not occ.take(p[0], p[1], 0.9):
                continue
            g = str(rs.choice(goods))
            yaw = float(rs.choice([0.0, 90.0])) + rs.uniform(-4, 4)
            place(scene, g, p[0], p[1], 0.0, yaw)
            if g != "pallet_load" and rs.random() < 0.35:  # stacked
                place(scene, str(rs.choice(["crate_wood_small", "carton"])), p[0], p[1], 0.9 if g == "crate_wood" else
                      (0.6 if g == "crate_wood_small" else 0.4), yaw + rs.uniform(-8, 8))
            placed += 1
    scene.routes["loop"] = route
    scene.ground_layers = ["floor"]
    scene.meta.update({"aisle_width": AISLE, "hall_size": [2 * HX, 2 * HY, H]})
    return scene
