"""Polygon triangulation and extrusion without importing trimesh (~1.1 CPU s with scipy.spatial).

:func:`triangulate_polygon` and :func:`extrude_polygon` give the vertices and faces that
``trimesh.creation.triangulate_polygon(p, engine="earcut")`` and
``trimesh.creation.extrude_polygon(p, height)`` (trimesh 5.2, earcut engine, the constructor's
``process=True`` vertex merge) give, bit for bit (tests/test_procedural_earcut.py checks them
against trimesh itself on many polygons): the same ``mapbox_earcut`` call, the same numpy
operations in the same order. A case that path does not cover (an empty or degenerate
triangulation, a near-zero height, non-finite coordinates) goes to trimesh itself, so behaviour
and errors stay trimesh's. Frames: the polygon's xy plane, extruded along +z from z = 0.
"""
from __future__ import annotations

import numpy as np

_MERGE_TOL = 1e-8       # trimesh.constants.tol.merge
_MERGE_DIGITS = 8       # trimesh.util.decimal_to_digits(tol.merge)


def triangulate_polygon(polygon) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (n, 2) float64, faces (m, 3) int64) of a shapely Polygon by earcut, as
    ``trimesh.creation.triangulate_polygon(polygon, engine="earcut")`` (ring-closing points kept)."""
    from mapbox_earcut import triangulate_float64

    if polygon is None or polygon.is_empty:
        return np.zeros((0, 2)), np.zeros((0, 3), np.int64)
    rings = [np.array(polygon.exterior.coords)]
    rings.extend(np.array(i.coords) for i in polygon.interiors)
    ends = np.cumsum([len(v) for v in rings])
    vertices = np.vstack(rings)
    faces = triangulate_float64(vertices, ends).reshape((-1, 3)).astype(np.int64).reshape((-1, 3))
    return vertices, faces


def _trimesh_extrude(polygon, height: float) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    m = trimesh.creation.extrude_polygon(polygon, float(height))
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


def _first_occurrence_unique(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(index of each distinct row's first occurrence, in that order; inverse) of int64 rows:
    trimesh.grouping.unique_rows(rows, keep_order=True) (its row hash is one-to-one)."""
    rows = np.ascontiguousarray(rows, np.int64)
    key = rows.view(np.dtype((np.void, rows.dtype.itemsize * rows.shape[1]))).reshape(-1)
    _, index, inverse = np.unique(key, return_index=True, return_inverse=True)
    order = index.argsort()
    return index[order], order.argsort()[inverse.reshape(-1)]


def extrude_polygon(polygon, height: float) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (n, 3) float64, faces (m, 3) int64) of a shapely Polygon extruded from z = 0 to
    ``height``: ``trimesh.creation.extrude_polygon(polygon, height)``'s vertices and faces."""
    height = float(height)
    vertices, faces = triangulate_polygon(polygon)
    vertices = np.asanyarray(vertices, dtype=np.float64)
    if (len(faces) == 0 or abs(height) < _MERGE_TOL or vertices.ndim != 2 or vertices.shape[1] != 2
            or not np.isfinite(vertices).all()):
        return _trimesh_extrude(polygon, height)  # the cases trimesh handles (or refuses) its own way
    faces = np.asanyarray(faces, dtype=np.int64)
    # trimesh.creation.extrude_triangulation, step by step
    a = vertices[faces[:10, :2].T]
    b = vertices[faces[:10, 1:].T]
    d0, d1 = np.subtract(*a), np.subtract(*b)
    signs = d0[:, 0] * d1[:, 1] - d0[:, 1] * d1[:, 0]
    if len(signs) > 0 and np.sign(signs.mean()) != np.sign(height):
        faces = np.fliplr(faces)
    edges = faces[:, [0, 1, 1, 2, 2, 0]].reshape((-1, 2))
    edges_sorted = np.sort(edges, axis=1)
    boundary_idx = _single_rows(edges_sorted)
    boundary = vertices[edges[boundary_idx]]
    vertical = np.tile(boundary.reshape((-1, 2)), 2).reshape((-1, 2))
    vertical = np.column_stack((vertical, np.tile([0, height, 0, height], len(boundary))))
    vertical_faces = np.tile([3, 1, 2, 2, 1, 0], (len(boundary), 1))
    vertical_faces += np.arange(len(boundary)).reshape((-1, 1)) * 4
    vertical_faces = vertical_faces.reshape((-1, 3))
    v3 = np.column_stack((vertices, np.zeros(len(vertices))))
    vseq = [v3, v3.copy() + [0.0, 0, height], vertical]
    fseq = [faces[:, ::-1], faces.copy(), vertical_faces]
    offs = np.append(0, np.cumsum(np.array([len(v) for v in vseq], dtype=np.int64))[:-1])
    V = np.vstack(vseq)
    F = np.vstack([f + o for f, o in zip(fseq, offs) if len(f)])
    V = np.asanyarray(V, order="C", dtype=np.float64)
    F = np.asanyarray(F, dtype=np.int64)
    # Trimesh(process=True): drop non-finite vertices (none here), merge vertices equal to 1e-8
    referenced = np.zeros(len(V), dtype=bool)
    referenced[F] = True
    stacked = np.column_stack([V * (10 ** _MERGE_DIGITS)]).round().astype(np.int64)
    u, i = _first_occurrence_unique(stacked[referenced])
    inverse = np.zeros(len(V), dtype=np.int64)
    inverse[referenced] = i
    mask = np.nonzero(referenced)[0][u]
    if len(mask) == 0:
        return V, F
    F = inverse[F.reshape(-1)].reshape((-1, 3))
    return V[mask], F


def _single_rows(rows: np.ndarray) -> np.ndarray:
    """trimesh.grouping.group_rows(rows, require_count=1) for (n, 2) int64 rows: the indices of
    the rows that occur once, ordered by trimesh's row hash."""
    h = _hashable_rows(rows)
    order = h.argsort()
    h = h[order]
    dupe = h[1:] != h[:-1]
    dupe_idx = np.append(0, np.nonzero(dupe)[0] + 1)
    start_ok = np.diff(np.concatenate((dupe_idx, [len(h)]))) == 1
    groups = np.tile(dupe_idx[start_ok].reshape((-1, 1)), 1) + np.arange(1)
    return order[groups].reshape(-1)


def _hashable_rows(rows: np.ndarray) -> np.ndarray:
    """trimesh.grouping.hashable_rows of an (n, m <= 4) int64 array (its sort order matters)."""
    as_int = np.asanyarray(rows)
    if as_int.dtype != np.int64:
        as_int = as_int.astype(np.int64)
    if len(as_int) == 0:
        return np.array([], dtype=np.uint64)
    precision = int(np.floor(64 / as_int.shape[1]))
    d_min, d_max = as_int.min(), as_int.max()
    threshold = (2 ** (precision - 1)) - 1
    if d_max < threshold and d_min > -threshold:
        hashable = np.zeros(len(as_int), dtype=np.uint64)
        bitbang = (as_int.T + (threshold + 1)).astype(np.uint64)
        for offset, column in enumerate(bitbang):
            np.bitwise_xor(hashable, column << (offset * precision), out=hashable)
        return hashable
    dtype = np.dtype((np.void, as_int.dtype.itemsize * as_int.shape[1]))
    return np.ascontiguousarray(as_int).view(dtype).reshape(-1)
