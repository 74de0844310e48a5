"""Building generators: flat-roofed block, gabled house, office tower.

Parts: ``walls``, ``roof``, ``windows``, ``doors`` (windows and doors are thin panels standing
slightly proud of the facade so a LiDAR sees them as separate surfaces). Frame: footprint
centred on the origin, ``width`` along x, ``depth`` along y, the front (main entrance) facade
facing -y, base at z = 0.
"""
from __future__ import annotations

import numpy as np

from ..assets import generator
from ..scene import MeshData
from .primitives import EMPTY, box_between, boxes, cylinders, extrude_yz, merge

_FACADES = ("front", "back", "left", "right")


def _slots(length: float, spacing: float, margin: float) -> np.ndarray:
    """Centres (along the facade, from its middle) of evenly spaced bays."""
    usable = length - 2 * margin
    n = max(1, int(usable // spacing))
    s = usable / n
    return -usable / 2 + s * (np.arange(n) + 0.5)


_DOOR_PROUD = 0.11  # m in front of the facade: clear of plinths (0.08 m), never coplanar with a wall face


def _facade_panels(W: float, D: float, facade: str, u, zc, w, h, proud: float = 0.06,
                   depth: float = 0.14) -> MeshData:
    """Panels (windows/doors) of width w and height h centred at facade coordinates u (from the
    facade middle, left to right seen from outside) and heights zc, ``proud`` m in front of it."""
    cs = _facade_boxes(W, D, facade, u, zc, w, h, proud, depth)
    return EMPTY if cs is None else boxes(*cs)


class _Panels:
    """Facade panels collected over a building and made as one :func:`boxes` call: the same
    vertices and faces as one :func:`_facade_panels` call per group, merged in order (boxes are
    made element by element), for a fraction of the Python calls."""

    def __init__(self) -> None:
        self.c: list[np.ndarray] = []
        self.s: list[np.ndarray] = []

    def add(self, W: float, D: float, facade: str, u, zc, w, h, proud: float = 0.06, depth: float = 0.14) -> None:
        cs = _facade_boxes(W, D, facade, u, zc, w, h, proud, depth)
        if cs is not None:
            self.c.append(cs[0])
            self.s.append(cs[1])

    def mesh(self) -> MeshData:
        return boxes(np.concatenate(self.c), np.concatenate(self.s)) if self.c else merge([])


def _facade_boxes(W, D, facade, u, zc, w, h, proud, depth):
    """(centres, sizes) of :func:`_facade_panels`' boxes, or None for no panel."""
    u = np.atleast_1d(np.asarray(u, float))
    zc = np.broadcast_to(np.asarray(zc, float), u.shape)
    if u.size == 0:
        return None
    w = np.broadcast_to(np.asarray(w, float), u.shape)
    h = np.broadcast_to(np.asarray(h, float), u.shape)
    off = proud - depth / 2
    if facade == "front":
        c = np.column_stack([u, np.full_like(u, -D / 2 - off), zc]); s = np.column_stack([w, np.full_like(u, depth), h])
    elif facade == "back":
        c = np.column_stack([-u, np.full_like(u, D / 2 + off), zc]); s = np.column_stack([w, np.full_like(u, depth), h])
    elif facade == "left":
        c = np.column_stack([np.full_like(u, -W / 2 - off), -u, zc]); s = np.column_stack([np.full_like(u, depth), w, h])
    else:
        c = np.column_stack([np.full_like(u, W / 2 + off), u, zc]); s = np.column_stack([np.full_like(u, depth), w, h])
    return c, s


def _facade_len(W, D, facade):
    return W if facade in ("front", "back") else D


def _rooftop(rng, W, D, z, n_units: int) -> list[MeshData]:
    out = []
    for _ in range(int(n_units)):
        sx, sy, sz = rng.uniform(1.2, min(3.5, W / 3)), rng.uniform(1.0, min(3.0, D / 3)), rng.uniform(0.8, 2.2)
        x = rng.uniform(-W / 2 + sx / 2 + 1.0, W / 2 - sx / 2 - 1.0)
        y = rng.uniform(-D / 2 + sy / 2 + 1.0, D / 2 - sy / 2 - 1.0)
        out.append(box_between((x - sx / 2, y - sy / 2, z), (x + sx / 2, y + sy / 2, z + sz)))
    return out


def _parapet(W, D, z, h, t=0.25) -> MeshData:
    return boxes([(0, -D / 2 + t / 2, z + h / 2), (0, D / 2 - t / 2, z + h / 2),
                  (-W / 2 + t / 2, 0, z + h / 2), (W / 2 - t / 2, 0, z + h / 2)],
                 [(W, t, h), (W, t, h), (t, D - 2 * t, h), (t, D - 2 * t, h)])


@generator("building_block")
def building_block(rng: np.random.Generator, width: float = 20.0, depth: float = 14.0, floors: int = 4,
                   floor_height: float = 3.2, window_width: float = 1.4, window_height: float = 1.6,
                   window_spacing: float = 3.2, parapet: float = 0.9, doors: int = 1,
                   shop_front: bool = False, rooftop_units: int = 2) -> dict[str, MeshData]:
    """Flat-roofed apartment/commercial block with a window grid, parapet and rooftop plant."""
    W, D, fh = float(width), float(depth), float(floor_height)
    H = int(floors) * fh
    walls = [box_between((-W / 2, -D / 2, 0), (W / 2, D / 2, H)),
             box_between((-W / 2 - 0.08, -D / 2 - 0.08, 0), (W / 2 + 0.08, D / 2 + 0.08, 0.45)),  # plinth
             box_between((-W / 2 - 0.2, -D / 2 - 0.2, H - 0.35), (W / 2 + 0.2, D / 2 + 0.2, H - 0.05))]  # cornice
    roof = [box_between((-W / 2, -D / 2, H - 0.05), (W / 2, D / 2, H + 0.12)), _parapet(W, D, H, parapet)]
    roof += _rooftop(rng, W, D, H + 0.12, rooftop_units)
    win, door = _Panels(), []
    front_slots = _slots(W, window_spacing, 1.0)
    door_slots = [front_slots[len(front_slots) // 2]]
    if int(doors) > 1 and len(front_slots) > 2:
        door_slots.append(front_slots[0])
    for fac in _FACADES:
        L = _facade_len(W, D, fac)
        u = _slots(L, window_spacing, 1.0)
        for k in range(int(floors)):
            uu = u
            if k == 0 and fac == "front":
                uu = np.array([x for x in u if min(abs(x - d) for d in door_slots) > 0.5])
                if shop_front:
                    sw = window_spacing - 0.6
                    win.add(W, D, fac, uu, 1.55, sw, 2.3)
                    continue
            win.add(W, D, fac, uu, k * fh + 0.9 + window_height / 2, window_width, window_height)
    # doors stand 0.11 m proud: 3 cm in front of the 0.08 m plinth, so no door face is coplanar with it
    door.append(_facade_panels(W, D, "front", door_slots, 1.2, 1.7, 2.4, proud=_DOOR_PROUD))
    if int(doors) > 1:
        door.append(_facade_panels(W, D, "back", [0.0], 1.05, 1.0, 2.1, proud=_DOOR_PROUD))
    return {"walls": merge(walls), "roof": merge(roof), "windows": win.mesh(), "doors": merge(door)}


@generator("building_house")
def building_house(rng: np.random.Generator, width: float = 10.0, depth: float = 8.0, floors: int = 2,
                   floor_height: float = 2.8, roof_pitch_deg: float = 35.0, overhang: float = 0.4,
                   chimney: bool = True, window_width: float = 1.2, window_height: float = 1.3,
                   window_spacing: float = 2.6) -> dict[str, MeshData]:
    """Gabled house (ridge along x) with windows on all sides, a front door and a chimney."""
    W, D, fh = float(width), float(depth), float(floor_height)
    H = int(floors) * fh
    tp = np.tan(np.deg2rad(roof_pitch_deg))
    rise = D / 2 * tp
    walls = [extrude_yz([(-D / 2, 0), (D / 2, 0), (D / 2, H), (0, H + rise), (-D / 2, H)], W),
             box_between((-W / 2 - 0.06, -D / 2 - 0.06, 0), (W / 2 + 0.06, D / 2 + 0.06, 0.35))]
    o, t = float(overhang), 0.18
    lift = 0.06
    tt = t / np.cos(np.arctan(tp))
    ze = H + lift - o * tp
    roof = [extrude_yz([(-D / 2 - o, ze), (0, H + rise + lift), (D / 2 + o, ze), (D / 2 + o, ze - tt),
                        (0, H + rise + lift - tt), (-D / 2 - o, ze - tt)], W + 2 * o)]
    if chimney:
        cx = rng.choice([-1, 1]) * rng.uniform(0.15, 0.35) * W
        cy = rng.uniform(0.1, 0.3) * D * rng.choice([-1, 1])
        roof.append(box_between((cx - 0.3, cy - 0.3, H), (cx + 0.3, cy + 0.3, H + rise + 0.9)))
    win = _Panels()
    u_front = _slots(W, window_spacing, 0.9)
    door_u = float(rng.choice(u_front)) if len(u_front) > 1 else 0.0
    for fac in ("front", "back"):
        for k in range(int(floors)):
            uu = u_front if not (k == 0 and fac == "front") else np.array([x for x in u_front if abs(x - door_u) > 0.3])
            win.add(W, D, fac, uu, k * fh + 0.9 + window_height / 2, window_width, window_height)
    for fac in ("left", "right"):
        u = _slots(D, window_spacing * 1.3, 1.0)
        for k in range(int(floors)):
            win.add(W, D, fac, u, k * fh + 0.9 + window_height / 2, window_width, window_height)
        if rise > 1.6:
            win.add(W, D, fac, [0.0], H + rise * 0.4, 0.7, 0.8)
    door = [_facade_panels(W, D, "front", [door_u], 1.05, 1.0, 2.1, proud=_DOOR_PROUD),
            _facade_panels(W, D, "front", [door_u], 2.3, 1.6, 0.12, proud=0.5, depth=0.9)]  # door canopy
    return {"walls": merge(walls + [door[1]]), "roof": merge(roof), "windows": win.mesh(), "doors": door[0]}


def _tower_tier(W, D, z0, floors, fh, bay, fins, win: _Panels) -> list:
    walls = []
    H = floors * fh
    walls.append(box_between((-W / 2 + 0.3, -D / 2 + 0.3, z0), (W / 2 - 0.3, D / 2 - 0.3, z0 + H)))
    zs = z0 + fh * np.arange(floors)
    walls.append(boxes(np.column_stack([np.zeros(floors), np.zeros(floors), zs + 0.45]), (W, D, 0.9)))  # spandrels
    for fac in _FACADES:
        L = _facade_len(W, D, fac)
        # one glass ribbon per floor per facade, set 0.12 m behind the spandrel face
        win.add(W, D, fac, np.zeros(floors), zs + 0.9 + (fh - 0.9) / 2, L - 0.3, fh - 0.9, proud=-0.12, depth=0.06)
        if fins:
            n = max(2, int(round(L / bay)) + 1)
            u = np.linspace(-L / 2 + 0.15, L / 2 - 0.15, n)
            walls.append(_facade_panels(W, D, fac, u, z0 + H / 2, 0.25, H, proud=0.3, depth=0.4))
    return walls


@generator("building_tower")
def building_tower(rng: np.random.Generator, width: float = 24.0, depth: float = 20.0, floors: int = 12,
                   floor_height: float = 3.6, bay: float = 3.0, tiers: int = 1, setback: float = 3.0,
                   fins: bool = True, antenna: bool = True) -> dict[str, MeshData]:
    """Office tower: glass ribbons between spandrel bands, vertical fins, entrance doors under a
    canopy, mechanical penthouse on the roof; ``tiers`` = 2 sets back the top third."""
    W, D, fh = float(width), float(depth), float(floor_height)
    floors = int(floors)
    walls, win = [], _Panels()
    n_lo = floors if int(tiers) < 2 else max(1, int(round(floors * 0.65)))
    walls += _tower_tier(W, D, 0.0, n_lo, fh, bay, fins, win)
    Wt, Dt, ztop = W, D, n_lo * fh
    roof = []
    if n_lo < floors:
        roof.append(box_between((-W / 2, -D / 2, ztop - 0.05), (W / 2, D / 2, ztop + 0.15)))
        roof.append(_parapet(W, D, ztop, 1.0))
        Wt, Dt = W - 2 * setback, D - 2 * setback
        walls += _tower_tier(Wt, Dt, ztop, floors - n_lo, fh, bay, fins, win)
        ztop = floors * fh
    roof.append(box_between((-Wt / 2, -Dt / 2, ztop - 0.05), (Wt / 2, Dt / 2, ztop + 0.15)))
    roof.append(_parapet(Wt, Dt, ztop, 1.1))
    pw, pd = Wt * rng.uniform(0.3, 0.45), Dt * rng.uniform(0.3, 0.45)
    px, py = rng.uniform(-0.15, 0.15) * Wt, rng.uniform(-0.15, 0.15) * Dt
    roof.append(box_between((px - pw / 2, py - pd / 2, ztop), (px + pw / 2, py + pd / 2, ztop + 3.5)))
    roof += _rooftop(rng, Wt, Dt, ztop + 0.15, 2)
    if antenna:
        roof.append(cylinders([(px, py, ztop + 3.5)], [(px, py, ztop + 3.5 + rng.uniform(4, 9))], 0.12, 0.05, 6))
    # entrance: two glass double doors under a canopy on the front facade
    du = np.array([-1.6, 1.6]) if W > 8 else np.array([0.0])
    doors = _facade_panels(W, D, "front", du, 1.25, 2.0, 2.5, proud=_DOOR_PROUD, depth=0.2)
    walls.append(_facade_panels(W, D, "front", [0.0], 3.3, min(W * 0.5, 10.0), 0.25, proud=2.5, depth=2.5))
    return {"walls": merge(walls), "roof": merge(roof), "windows": win.mesh(), "doors": doors}
