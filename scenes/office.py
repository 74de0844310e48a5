"""``office``: one office floor (48 x 30 m, 3 m ceiling) with a ring corridor and a cross corridor.

Rooms line the facade (offices with desks, chairs and shelves; a lobby with the glazed main
entrance on the south side) and fill the core (meeting rooms with a table and chairs). Every
room opens onto a corridor through a door opening (door leaves open, ajar or closed from the
seed); corner rooms open into their neighbour. The facade has a band of windows.

``routes["corridor"]`` is the closed loop along the middle of the ring corridor (z = floor).
"""
from __future__ import annotations

import numpy as np

from sim.assets import generate
from sim.procedural.primitives import rounded_polyline
from sim.registry import register_scene
from sim.scene import Scene

from ._common import Occupancy, new_scene, place, prefab_from_parts, rng_for, variant

HX, HY, H = 24.0, 15.0, 3.0          # half extents, ceiling height
EXT_T, INT_T = 0.3, 0.12              # wall thicknesses
BAND = 6.0                            # depth of the facade rooms
CW = 2.4                              # corridor width
OX, OY = HX - BAND, HY - BAND         # corridor outer walls x = +-18, y = +-9
KX, KY = OX - CW, OY - CW             # core walls x = +-15.6, y = +-6.6
XC = CW / 2                           # cross corridor walls x = +-1.2
# door openings are 1 cm lower than the door frames' heads (2.1 m leaf + 5 cm head), so the head
# sits in the lintel instead of sharing its face (no label flicker between door and wall)
DOOR_W, DOOR_H = 1.0, 2.14


class _Plan:
    def __init__(self):
        self.segments: list[list[float]] = []
        self.openings: list[list[float]] = []
        self.doors: list[tuple[float, float, float]] = []  # x, y, yaw (leaf swings into the room)

    def wall(self, p0, p1, t=INT_T):
        self.segments.append([float(p0[0]), float(p0[1]), float(p1[0]), float(p1[1]), float(t)])

    def opening(self, x, y, width, height, sill=0.0):
        for k, (x0, y0, x1, y1, _) in enumerate(self.segments):
            if abs(x0 - x1) < 1e-9 and abs(x - x0) < 1e-6 and min(y0, y1) < y < max(y0, y1):
                self.openings.append([k, abs(y - y0), width, height, sill])
                return
            if abs(y0 - y1) < 1e-9 and abs(y - y0) < 1e-6 and min(x0, x1) < x < max(x0, x1):
                self.openings.append([k, abs(x - x0), width, height, sill])
                return
        raise ValueError(f"no wall through ({x}, {y})")

    def door(self, x, y, into):
        """A door opening at (x, y) whose leaf swings in direction ``into`` (dx, dy)."""
        self.opening(x, y, DOOR_W, DOOR_H)
        self.doors.append((x, y, float(np.degrees(np.arctan2(-into[0], into[1])))))


def _plan() -> tuple[_Plan, list[dict]]:
    p = _Plan()
    # facade
    corners = [(-HX, -HY), (HX, -HY), (HX, HY), (-HX, HY)]
    for a, b in zip(corners, corners[1:] + corners[:1]):
        p.wall(a, b, EXT_T)
    # corridor outer walls (full length across the bands), core walls, cross corridor
    p.wall((-HX, -OY), (HX, -OY)); p.wall((-HX, OY), (HX, OY))
    p.wall((-OX, -OY), (-OX, OY)); p.wall((OX, -OY), (OX, OY))
    for sy in (-KY, KY):
        p.wall((-KX, sy), (-XC, sy)); p.wall((XC, sy), (KX, sy))
    p.wall((-KX, -KY), (-KX, KY)); p.wall((KX, -KY), (KX, KY))
    p.wall((-XC, -KY), (-XC, KY)); p.wall((XC, -KY), (XC, KY))
    # core partitions
    p.wall((-KX, 0), (-XC, 0)); p.wall((XC, 0), (KX, 0))
    p.wall((-8.4, -KY), (-8.4, KY)); p.wall((8.4, -KY), (8.4, KY))
    rooms: list[dict] = []
    # south band: corner | 6 | 8 | lobby 8 | 8 | 6 | corner
    south = [-HX, -OX, -12.0, -4.0, 4.0, 12.0, OX, HX]
    north = [-HX, -OX, -12.0, -6.0, 0.0, 6.0, 12.0, OX, HX]
    for xs, y0, y1, ext in ((south, -HY, -OY, (0, -1)), (north, OY, HY, (0, 1))):
        for x in xs[1:-1]:
            p.wall((x, y0), (x, y1))
        into = ext
        for k in range(len(xs) - 1):
            r = dict(rect=(xs[k], y0, xs[k + 1], y1), ext=ext, kind="office")
            cx = (xs[k] + xs[k + 1]) / 2
            cy_wall = -OY if ext[1] < 0 else OY
            if k == 0 or k == len(xs) - 2:  # corner room: door into the neighbour room
                wx = xs[1] if k == 0 else xs[-2]
                p.door(wx, (y0 + y1) / 2, (-1, 0) if k == 0 else (1, 0))
            elif ext[1] < 0 and xs[k] == -4.0:
                r["kind"] = "lobby"
                p.opening(0.0, cy_wall, 2.4, 2.6)  # open archway to the cross corridor
            else:
                p.door(cx, cy_wall, into)
            rooms.append(r)
    # west / east bands: three rooms each
    for sx in (-1, 1):
        ys = [-OY, -3.0, 3.0, OY]
        for y in ys[1:-1]:
            p.wall((sx * HX, y), (sx * OX, y))
        for k in range(3):
            x0, x1 = sorted((sx * HX, sx * OX))
            p.door(sx * OX, (ys[k] + ys[k + 1]) / 2, (sx, 0))
            rooms.append(dict(rect=(x0, ys[k], x1, ys[k + 1]), ext=(sx, 0), kind="office"))
    # core: eight meeting rooms, doors on the core ring walls
    for x0, x1 in ((-KX, -8.4), (-8.4, -XC), (XC, 8.4), (8.4, KX)):
        for y0, y1, wy, into in ((0.0, KY, KY, (0, -1)), (-KY, 0.0, -KY, (0, 1))):
            p.door((x0 + x1) / 2 + 1.5, wy, into)
            rooms.append(dict(rect=(x0, y0, x1, y1), ext=None, kind="meeting", door_side=np.sign(wy)))
    # windows along the facade (the main entrance on the south side at x = 0)
    for k in range(4):
        x0, y0, x1, y1, _ = p.segments[k]
        L = float(np.hypot(x1 - x0, y1 - y0))
        for u in np.arange(1.5, L - 1.0, 3.0):
            x, y = x0 + (x1 - x0) * u / L, y0 + (y1 - y0) * u / L
            if k == 0 and abs(x) < 2.5:
                continue
            if any(abs(x - w) < 0.9 or abs(y - w) < 0.9 for w in (-OX, OX, -OY, OY, -3.0, 3.0, -12.0, 12.0, -4.0, 4.0, -6.0, 0.0, 6.0)):
                continue  # keep partition joints solid
            p.opening(x, y, 1.6, 1.5, 0.9)
    p.opening(0.0, -HY, 2.1, 2.24)  # the glass doors' jambs (x = +-1.0 .. 1.06) and head (2.25) reach into the wall
    return p, rooms


def _clear(doors, x, y, r=1.6):
    return all(np.hypot(x - dx, y - dy) > r for dx, dy, _ in doors)


def _furnish(scene, rng, room, doors):
    x0, y0, x1, y1 = room["rect"]
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    kind = room["kind"]
    if kind == "office":
        ex, ey = room["ext"]
        # desks face the window wall; chairs in front of them
        if ey:
            L, wall_c = x1 - x0, (y0 if ey < 0 else y1) - ey * EXT_T / 2
            n = max(1, int((L - 1.2) // 1.9))
            xs = cx + (np.arange(n) - (n - 1) / 2) * 1.9
            dy = wall_c - ey * (0.35 + 0.4)
            for x in xs:
                yaw = 0.0 if ey > 0 else 180.0
                place(scene, str(rng.choice(["desk_office", "desk_wood"])), x, dy, 0.0, yaw)
                place(scene, "chair_office", x + rng.uniform(-0.2, 0.2), dy - ey * 0.95, 0.0,
                      (180.0 if ey > 0 else 0.0) + rng.uniform(-30, 30))
            # a shelf against a side wall (one without a door), near the window
            cand = [x0 + EXT_T / 2 + 0.2, x1 - EXT_T / 2 - 0.2]
            if rng.random() < 0.5:
                cand.reverse()
            for sx in cand:
                if _clear(doors, sx, cy + ey * 0.6, 1.8):
                    place(scene, str(rng.choice(["bookshelf", "shelf_low"])), sx, cy + ey * 0.6, 0.0,
                          90.0 if sx < cx else -90.0)
                    break
        else:
            L, wall_c = y1 - y0, (x0 if ex < 0 else x1) - ex * EXT_T / 2
            n = max(1, int((L - 1.2) // 1.9))
            ys = cy + (np.arange(n) - (n - 1) / 2) * 1.9
            dx = wall_c - ex * 0.75
            for y in ys:
                place(scene, str(rng.choice(["desk_office", "desk_wood"])), dx, y, 0.0, -90.0 * ex)
                place(scene, "chair_office", dx - ex * 0.95, y + rng.uniform(-0.2, 0.2), 0.0,
                      90.0 * ex + rng.uniform(-30, 30))
            sy = y1 - EXT_T / 2 - 0.2
            place(scene, "bookshelf", cx + ex * 1.2, sy, 0.0, 0.0)
        if rng.random() < 0.6:  # a plant in a corner away from the window wall and the doors
            corners = [(x0 + 0.5, y0 + 0.5), (x1 - 0.5, y0 + 0.5), (x1 - 0.5, y1 - 0.5), (x0 + 0.5, y1 - 0.5)]
            corners = [c for c in corners if (c[0] - cx) * ex + (c[1] - cy) * ey < 0 and _clear(doors, *c, 1.4)]
            if corners:
                c = corners[int(rng.integers(0, len(corners)))]
                place(scene, "potted_plant", c[0], c[1], 0.0)
    elif kind == "meeting":
        place(scene, "meeting_table", cx, cy, 0.0, 0.0)
        for sxx in (-1.0, 0.0, 1.0):
            for side in (-1.0, 1.0):
                if rng.random() < 0.85:
                    place(scene, "chair_simple" if rng.random() < 0.5 else "chair_office",
                          cx + sxx * 1.0 + rng.uniform(-0.1, 0.1), cy + side * (0.6 + 0.45), 0.0,
                          (180.0 if side < 0 else 0.0) + rng.uniform(-20, 20))
        wy = room["door_side"]
        place(scene, "shelf_low", cx - 1.6, cy - wy * (3.3 - INT_T / 2 - 0.25), 0.0, 180.0 if wy > 0 else 0.0)
    elif kind == "lobby":
        place(scene, "desk_wood", cx + 2.0, cy + 0.5, 0.0, 180.0)
        place(scene, "chair_office", cx + 2.0, cy + 1.3, 0.0, 180.0)
        for x in (cx - 2.5, cx - 0.2):
            place(scene, "bench_backless", x - 0.8, cy - 1.2, 0.0, 0.0, scale=[0.8, 1, 1])
        for x in (x0 + 0.6, x1 - 0.6):
            place(scene, "potted_plant", x, y0 + 0.6, 0.0)


@register_scene("office", "Office floor: ring corridor, offices with desks/chairs/shelves, meeting rooms")
def office(seed: int) -> Scene:
    scene = new_scene("office", seed)
    plan, rooms = _plan()
    parts = generate("wall_plan", {"segments": plan.segments, "openings": plan.openings, "height": H})
    prefab_from_parts(scene, "office_walls", parts, {"walls": ("wall", "drywall"), "windows": ("window", "glass")})
    place(scene, "office_walls", 0, 0, 0, name="walls")
    floor = variant(scene, "floor_concrete_20", "office_floor", material="floor_tiles",
                    size=[2 * HX + 0.6, 2 * HY + 0.6], cell=3.0)
    place(scene, floor, 0, 0, 0.0, name="floor")
    ceil = variant(scene, "floor_concrete_20", "office_ceiling", layer="ceiling", material="ceiling_tiles",
                   size=[2 * HX + 0.6, 2 * HY + 0.6], cell=3.0)
    place(scene, ceil, 0, 0, H, rpy_deg=(180.0, 0.0, 0.0), name="ceiling")
    outside = variant(scene, "ground_grass_50", "office_grounds", size=[120.0, 90.0], cell=10.0)
    place(scene, outside, 0, 0, -0.02, name="grounds")

    rng = rng_for(seed, "office")
    # carpets in the rooms (a few mm above the floor tiles)
    for k, r in enumerate(rooms):
        if r["kind"] == "lobby":
            continue
        x0, y0, x1, y1 = r["rect"]
        size = [round(x1 - x0 - 0.2, 2), round(y1 - y0 - 0.2, 2)]
        name = variant(scene, "floor_concrete_20", f"carpet_{size[0]}x{size[1]}", material="carpet", size=size, cell=3.0)
        place(scene, name, (x0 + x1) / 2, (y0 + y1) / 2, 0.005)
    # doors: open, ajar or closed
    for x, y, yaw in plan.doors:
        u = rng.random()
        kind = "door_interior_open" if u < 0.5 else "door_interior_ajar" if u < 0.7 else "door_interior"
        place(scene, kind, x, y, 0.0, yaw)
    place(scene, "door_glass", -0.5, -HY, 0.0, 0.0)
    place(scene, "door_glass", 0.5, -HY, 0.0, 180.0)
    for r in rooms:
        _furnish(scene, rng, r, plan.doors)
    # ceiling lights: along the corridors and two per room
    route = rounded_polyline([(-OX + CW / 2, -OY + CW / 2), (OX - CW / 2, -OY + CW / 2),
                              (OX - CW / 2, OY - CW / 2), (-OX + CW / 2, OY - CW / 2)], 1.0, step=0.5)
    for k in range(0, len(route), 8):
        place(scene, "ceiling_light", route[k, 0], route[k, 1], H - 0.04, 0.0)
    for r in rooms:
        x0, y0, x1, y1 = r["rect"]
        for f in (0.33, 0.67):
            place(scene, "ceiling_light", x0 + f * (x1 - x0), (y0 + y1) / 2, H - 0.04, 90.0)
    # a few trees and cars outside, seen through the windows
    ro = rng_for(seed, "outside")
    occ = Occupancy()
    for k in range(6):
        occ.add(-12.0 + 3.0 * k, -HY - 9.0, 2.5)
        place(scene, str(ro.choice(["car_sedan", "car_suv", "car_hatchback"])), -12.0 + 3.0 * k + ro.uniform(-0.3, 0.3),
              -HY - 9.0, -0.02, 90.0 + ro.choice([0.0, 180.0]),
              part_materials={"body": str(ro.choice(["car_paint_red", "car_paint_silver", "car_paint_black", "car_paint_white"]))})
    trees = ["tree_oak", "tree_oak_2", "tree_birch", "tree_birch_3", "tree_pine_3"]
    n = 0
    for _ in range(500):
        if n >= 14:
            break
        side = ro.integers(0, 4)
        t = ro.uniform(-1, 1)
        x, y = [(t * 50, -HY - ro.uniform(6, 25)), (t * 50, HY + ro.uniform(6, 25)),
                (-HX - ro.uniform(6, 25), t * 35), (HX + ro.uniform(6, 25), t * 35)][side]
        if occ.take(x, y, 3.5):
            place(scene, str(ro.choice(trees)), x, y, -0.05, ro.uniform(0, 360))
            n += 1
    scene.routes["corridor"] = np.column_stack([route, np.zeros(len(route))])
    scene.ground_layers = ["floor", "ground"]
    # the default capture region (random mode without --rules): the walkable interior, inside the
    # facade walls (not the garden around the building)
    inner = HX - EXT_T - 0.3, HY - EXT_T - 0.3
    scene.meta.update({"ceiling_height": H, "corridor_width": CW,
                       "capture_region": {"x": [-inner[0], inner[0]], "y": [-inner[1], inner[1]],
                                          "height": [1.0, H - 0.8]}})
    return scene
