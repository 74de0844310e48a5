"""Road networks: road surface, raised sidewalks with curbs, lane markings, surrounding land,
and the centreline polylines a vehicle can follow.

:func:`build_road_network` is the Python API (returns meshes *and* centrelines and the 2-D
polygons, for scene factories that place things relative to the roads); the ``road_network``
and ``road_straight`` generators return just the meshes for prefab files.

Frame: road surface at z = 0, sidewalk and land tops at z = ``curb_height``.
"""
from __future__ import annotations

import functools
import json
from dataclasses import dataclass

import numpy as np

from ..assets import generator
from ..scene import MeshData
from .primitives import merge, polygon_surface, resample_polyline, ribbon, tiled, vertical_strip


@dataclass(frozen=True)
class RoadNetwork:
    parts: dict[str, MeshData]
    centrelines: tuple[np.ndarray, ...]  # (N, 3) at road height; loops do not repeat the first point
    loops: tuple[bool, ...]
    road: object  # shapely Polygon/MultiPolygon of the carriageway
    sidewalk: object  # shapely geometry of the sidewalks
    land: object | None  # extent minus road and sidewalk (None without an extent)
    junctions: object  # shapely geometry: discs around line intersections
    road_width: float
    sidewalk_width: float
    curb_height: float
    lane_width: float


def build_road_network(lines=(), loops=(), road_width: float = 12.0, sidewalk_width: float = 3.5,
                       curb_height: float = 0.15, fillet: float = 6.0, lane_width: float = 3.5,
                       extent=None, tile: float = 25.0, markings: bool = True,
                       step: float = 2.0) -> RoadNetwork:
    """Roads along open polylines ``lines`` and closed polylines ``loops`` (lists of [x, y]).

    ``fillet`` rounds the curb at junctions; ``extent`` [xmin, ymin, xmax, ymax] adds a ``ground``
    part covering the rest of that rectangle at sidewalk height. Cached on its arguments.
    """
    key = json.dumps([np.asarray(l, float).round(6).tolist() for l in lines], sort_keys=True)
    keyl = json.dumps([np.asarray(l, float).round(6).tolist() for l in loops], sort_keys=True)
    return _build(key, keyl, float(road_width), float(sidewalk_width), float(curb_height), float(fillet),
                  float(lane_width), None if extent is None else tuple(float(v) for v in extent),
                  float(tile), bool(markings), float(step))


@functools.lru_cache(maxsize=16)
def _build(lines_json, loops_json, road_width, sidewalk_width, curb_height, fillet, lane_width,
           extent, tile, markings, step) -> RoadNetwork:
    import shapely
    from shapely.geometry import LinearRing, LineString, box
    from shapely.ops import unary_union

    lines = [np.asarray(l, float)[:, :2] for l in json.loads(lines_json)]
    loops = [np.asarray(l, float)[:, :2] for l in json.loads(loops_json)]
    geoms = [LineString(l) for l in lines] + [LinearRing(l) for l in loops]
    if not geoms:
        raise ValueError("road network needs at least one line or loop")
    hw = road_width / 2
    q = 4  # quad segments per quarter circle
    road = unary_union([g.buffer(hw, cap_style="flat", quad_segs=q) for g in geoms])
    if fillet > 0:
        road = road.buffer(fillet, quad_segs=q).buffer(-fillet, quad_segs=q)
    outer = unary_union([g.buffer(hw + sidewalk_width, cap_style="flat", quad_segs=q) for g in geoms])
    fs = max(fillet - sidewalk_width, 0.5)
    outer = unary_union([outer.buffer(fs, quad_segs=q).buffer(-fs, quad_segs=q), road])
    land = None
    if extent is not None:
        ext = box(*extent)
        road, outer = road.intersection(ext), outer.intersection(ext)
        land = ext.difference(outer)
    sidewalk = outer.difference(road)
    road, sidewalk = shapely.make_valid(road), shapely.make_valid(sidewalk)

    # surfaces, tiled so no triangle is larger than ~tile x tile
    parts: dict[str, MeshData] = {}
    parts["road"] = merge([polygon_surface(p, 0.0) for p in tiled(road, tile)])
    side = [polygon_surface(p, curb_height) for p in tiled(sidewalk, tile)]
    # curbs: vertical faces where road meets sidewalk; outer sidewalk edges drop to z = 0 when
    # there is no land next to them
    curb_lines = road.boundary.intersection(sidewalk.buffer(1e-3))
    side += [vertical_strip(np.asarray(g.coords), 0.0, curb_height, max_len=tile)
             for g in _lines_of(curb_lines)]
    if land is None:
        free = sidewalk.boundary.difference(road.buffer(1e-3))
        side += [vertical_strip(np.asarray(g.coords), 0.0, curb_height, max_len=tile) for g in _lines_of(free)]
    parts["sidewalk"] = merge(side)
    if land is not None and not land.is_empty:
        parts["ground"] = merge([polygon_surface(p, curb_height) for p in tiled(land, tile)])

    # junction zones (no markings there)
    pts = []
    for i in range(len(geoms)):
        for j in range(i + 1, len(geoms)):
            x = geoms[i].intersection(geoms[j])
            pts += [g for g in getattr(x, "geoms", [x]) if g.geom_type == "Point"]
    junctions = unary_union([p.buffer(hw + fillet + 1.0, quad_segs=q) for p in pts]) if pts else shapely.Polygon()
    if markings:
        parts["markings"] = _markings(geoms, junctions, lane_width, road.buffer(-0.2))

    cl = []
    for g, is_loop in zip(geoms, [False] * len(lines) + [True] * len(loops)):
        c = np.asarray(g.coords)[:, :2]
        if is_loop:
            c = c[:-1]
        c = resample_polyline(c, step, closed=is_loop)
        cl.append(np.column_stack([c, np.zeros(len(c))]))
    parts = {k: v for k, v in parts.items() if v.n_faces}
    return RoadNetwork(parts, tuple(cl), tuple([False] * len(lines) + [True] * len(loops)), road, sidewalk,
                       land, junctions, road_width, sidewalk_width, curb_height, lane_width)


def _lines_of(geom):
    out = []
    for g in getattr(geom, "geoms", [geom]):
        if g.is_empty:
            continue
        if g.geom_type in ("LineString", "LinearRing"):
            out.append(g)
        elif hasattr(g, "geoms"):
            out += _lines_of(g)
    # merge touching pieces so curbs are continuous strips
    from shapely.ops import linemerge
    if len(out) > 1:
        m = linemerge(out)
        out = list(getattr(m, "geoms", [m]))
    return out


def _markings(geoms, junctions, lane_width, inside) -> MeshData:
    """Dashed centre lines and solid lane-edge lines (z = 1 cm), broken at junctions."""
    from shapely.geometry import LineString, MultiLineString
    from shapely.ops import substring

    z = 0.01
    out = []
    for g in geoms:
        L = g.length
        ls = LineString(g.coords)
        dashes = [substring(ls, s, min(s + 3.0, L)) for s in np.arange(0.0, L - 0.5, 9.0)]
        dash_geom = MultiLineString([d for d in dashes if d.geom_type == "LineString" and d.length > 0.5])
        dash_geom = dash_geom.difference(junctions)
        for d in _lines_plain(dash_geom):
            out.append(ribbon(np.asarray(d.coords), 0.15, z))
        for side in (-1.0, 1.0):
            off = ls.offset_curve(side * lane_width, quad_segs=4)
            off = off.difference(junctions).intersection(inside)
            for d in _lines_plain(off):
                if d.length > 1.0:
                    c = resample_polyline(np.asarray(d.coords), 5.0)
                    out.append(ribbon(c, 0.12, z))
    return merge(out)


def _lines_plain(geom):
    return [g for g in getattr(geom, "geoms", [geom]) if g.geom_type == "LineString" and not g.is_empty]


@generator("road_network")
def road_network(rng: np.random.Generator, lines=(), loops=(), road_width: float = 12.0,
                 sidewalk_width: float = 3.5, curb_height: float = 0.15, fillet: float = 6.0,
                 lane_width: float = 3.5, extent=None, tile: float = 25.0,
                 markings: bool = True) -> dict[str, MeshData]:
    """Parts ``road``, ``sidewalk`` (with curbs), ``markings`` and, with ``extent``, ``ground``."""
    return dict(build_road_network(lines, loops, road_width, sidewalk_width, curb_height, fillet,
                                   lane_width, extent, tile, markings).parts)


@generator("road_straight")
def road_straight(rng: np.random.Generator, length: float = 40.0, road_width: float = 7.0,
                  sidewalk_width: float = 2.0, curb_height: float = 0.15, lane_width: float = 3.5,
                  markings: bool = True) -> dict[str, MeshData]:
    """A straight road piece along x, centred on the origin, with sidewalks on both sides."""
    L = float(length) / 2
    return dict(build_road_network([[[-L, 0.0], [L, 0.0]]], (), road_width, sidewalk_width, curb_height,
                                   0.0, min(lane_width, road_width / 2 - 0.3), None, 20.0, markings).parts)
