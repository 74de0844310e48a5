"""Per-scene instance geometry the labelers share (numpy only; cached per world mesh).

For every instance (id = 1-based index into ``Scene.instances``): its world-frame mesh vertices
and faces (from :meth:`~sim.scene.Scene.world_mesh`), its class layer and its oriented 3D box.

The **oriented box** of an instance is the tightest box aligned with the instance's own axes:
``R`` = the rotation of its pose (the rigid part of ``world_from_object``: polar decomposition,
so a sheared or mirrored pose still gives a proper rotation), ``size`` = the extent of its
world vertices along R's columns, ``center`` = the middle of that extent (world, metres). Box
axes: x = length (the object's forward), y = width, z = height (up for an upright object).
``yaw`` = ``atan2(R[1, 0], R[0, 0])`` (rad, about world z).

The **class layer** of an instance: the instance's layer override, else its prefab's layer, else
the layer most of its faces carry (ties: the lowest id). ``thing``: whether that layer is a thing
(:mod:`sim.layers`; only things get boxes).

The **hull** of an instance (cached on first sight): the convex hull of its world vertices and
its edges. Its projection has the same extremes and the same convex outline as the mesh's; the
2D labels cut it at a camera's near plane when an instance crosses that plane.
"""
from __future__ import annotations

import hashlib
import threading
from dataclasses import dataclass, field

import numpy as np

# camera optical axes (x right, y down, z forward) in simgen's body frame (x forward, y left, z up)
BODY_FROM_OPTICAL = np.array([[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0],
                              [0.0, 0.0, 0.0, 1.0]])


@dataclass
class InstanceGeometry:
    """All instances of one scene. Arrays are indexed by instance id (row 0 unused).

    vertices/faces: the world mesh; ``vrange``/``frange`` (n+1, 2) [start, stop) per instance.
    center (n+1, 3) m, size (n+1, 3) m, rotation (n+1, 3, 3) world_from_box, layer (n+1,) class
    layer id, thing (n+1,) bool (the class layer is a thing); names, prefabs: per instance (index 0 = "").
    """

    vertices: np.ndarray
    faces: np.ndarray
    vrange: np.ndarray
    frange: np.ndarray
    center: np.ndarray
    size: np.ndarray
    rotation: np.ndarray
    layer: np.ndarray
    names: list[str]
    prefabs: list[str]
    thing: np.ndarray = None
    prefab_parts: dict = field(default_factory=dict, repr=False)  # prefab name -> its parts (for the hulls)
    _hulls: dict = field(default_factory=dict, repr=False)
    _prefab_hulls: dict = field(default_factory=dict, repr=False)

    @property
    def count(self) -> int:
        return len(self.names) - 1

    def instance_vertices(self, iid: int) -> np.ndarray:
        a, b = self.vrange[iid]
        return self.vertices[a:b]

    def hull(self, iid: int) -> tuple[np.ndarray, np.ndarray]:
        """(vertices (K, 3), edges (E, 2) indices into them) of the convex hull of the instance's
        mesh (cached; a flat or degenerate mesh: its own vertices and triangle edges). The hull
        projects to the same silhouette hull and box extremes as the whole mesh, and clipped at a
        plane it keeps the same vertices, so the 2D labels can use it instead of the mesh.

        Computed once per prefab mesh: an instance's mesh is its prefab's mesh (the parts under
        their transforms, in the prefab's frame) under the affine map ``pose @ scale`` (same
        vertices in the same order), and an affine map takes the hull's vertices to the hull's
        vertices, so the indices found on the prefab's own vertices serve every instance, in
        every scene with that prefab mesh (cached by its content: a randomized scene per
        iteration shares most prefabs with the last one)."""
        got = self._hulls.get(iid)
        if got is None:
            a, b = self.vrange[iid]
            key = (self.prefabs[iid], int(b - a), int(self.frange[iid, 1] - self.frange[iid, 0]))
            rel = self._prefab_hulls.get(key)
            if rel is None:
                canon = _prefab_vertices(self.prefab_parts.get(self.prefabs[iid]))
                if canon is not None and len(canon) == b - a:
                    rel = _cached_hull(canon)
                else:  # (no parts known: the instance's own vertices)
                    rel = _hull_indices(self.vertices[a:b])
                self._prefab_hulls[key] = rel
            if rel[0] is None:  # flat or degenerate: the mesh itself
                got = (self.vertices[a:b], self.instance_edges(iid) - a)
            else:
                got = (self.vertices[a + rel[0]], rel[1])
            self._hulls[iid] = got
        return got

    def outline_vertices(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vertices whose projection has each instance's projected extremes and convex outline
        (its hull's, :meth:`hull`), stacked: (vertices (N, 3), start offsets (len(ids) + 1,))."""
        vs = [self.hull(int(i))[0] for i in ids]
        off = np.zeros(len(vs) + 1, np.int64)
        off[1:] = np.cumsum([len(v) for v in vs])
        return (np.concatenate(vs) if vs else np.zeros((0, 3))), off

    def instance_edges(self, iid: int) -> np.ndarray:
        """(E, 2) vertex index pairs (into :attr:`vertices`) of the instance's triangle edges."""
        a, b = self.frange[iid]
        f = self.faces[a:b]
        return np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])

    def corners(self, iid: int) -> np.ndarray:
        """(8, 3) world corners of the box of instance ``iid``."""
        s = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
        return self.center[iid] + (s * self.size[iid] / 2) @ self.rotation[iid].T


_HULL_CACHE: dict = {}  # blake2b of a prefab's vertices -> _hull_indices of them
_HULL_CACHE_MAX = 4096


def _prefab_vertices(parts) -> np.ndarray | None:
    """(N, 3) float64 vertices of a prefab in its own frame: each part's under its transform, in
    the order :meth:`~sim.scene.Scene.world_mesh` lists an instance's (None without parts)."""
    if not parts:
        return None
    vs = [p.mesh.vertices @ p.transform[:3, :3].T + p.transform[:3, 3] for p in parts]
    return np.ascontiguousarray(np.concatenate(vs), np.float64)


def _cached_hull(v: np.ndarray):
    key = hashlib.blake2b(v.tobytes(), digest_size=16).digest()
    got = _HULL_CACHE.get(key)
    if got is None:
        got = _hull_indices(v)
        for a in got:
            if a is not None:
                a.setflags(write=False)  # shared by every scene with this prefab mesh
        if len(_HULL_CACHE) >= _HULL_CACHE_MAX:
            _HULL_CACHE.clear()
        got = _HULL_CACHE.setdefault(key, got)
    return got


def _hull_indices(v: np.ndarray):
    """(kept vertex indices (K,), edges (E, 2) into the kept ones) of the convex hull of points
    ``v`` (N, 3), or (None, None) when they are flat or degenerate."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        h = ConvexHull(v)
    except (QhullError, ValueError):
        return None, None
    keep = np.unique(h.simplices)
    remap = np.full(len(v), -1, np.int64)
    remap[keep] = np.arange(len(keep))
    f = remap[h.simplices]
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    return keep, np.unique(np.sort(e, axis=1), axis=0)


def rigid_rotation(M: np.ndarray) -> np.ndarray:
    """The proper rotation nearest ``M`` (3x3): polar decomposition via SVD, det +1."""
    U, _, Vt = np.linalg.svd(np.asarray(M, float))
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    return R


_LOCK = threading.Lock()


def instance_geometry(scene) -> InstanceGeometry:
    """The :class:`InstanceGeometry` of ``scene`` (computed once per world mesh, thread-safe)."""
    wm = scene.world_mesh()
    with _LOCK:  # kept on the world mesh itself: rebuilt when the scene's mesh is
        g = getattr(wm, "_label_geometry", None)
        if g is None:
            g = _build(scene, wm)
            wm._label_geometry = g
    return g


def _build(scene, wm) -> InstanceGeometry:
    n = len(scene.instances)
    V = wm.vertices.astype(np.float64)
    vr = np.zeros((n + 1, 2), np.int64)
    fr = np.zeros((n + 1, 2), np.int64)
    vr[1:] = wm.instance_vertices
    fr[1:] = wm.instance_faces
    center = np.zeros((n + 1, 3))
    size = np.zeros((n + 1, 3))
    rot = np.tile(np.eye(3), (n + 1, 1, 1))
    layer = np.zeros(n + 1, np.int64)
    names, prefabs = [""], [""]
    for iid, inst in enumerate(scene.instances, start=1):
        names.append(inst.name)
        prefabs.append(inst.prefab)
        R = rigid_rotation(inst.pose[:3, :3])
        a, b = vr[iid]
        v = V[a:b]
        if len(v):
            loc = (v - inst.pose[:3, 3]) @ R
            lo, hi = loc.min(0), loc.max(0)
            center[iid] = inst.pose[:3, 3] + R @ ((lo + hi) / 2)
            size[iid] = hi - lo
        rot[iid] = R
        explicit = inst.layer or scene.prefabs[inst.prefab].layer
        if explicit is not None:
            layer[iid] = scene.layers.id_of(explicit)
        else:
            fa, fb = fr[iid]
            fl = wm.face_layer[fa:fb]
            layer[iid] = int(np.argmax(np.bincount(fl))) if len(fl) else 0
    thing_ids = np.array(sorted(scene.layers.thing_ids()), np.int64)
    return InstanceGeometry(V, wm.faces, vr, fr, center, size, rot, layer, names, prefabs,
                            thing=np.isin(layer, thing_ids) & (np.arange(n + 1) > 0),
                            prefab_parts={name: pf.parts for name, pf in scene.prefabs.items()})


def yaw_of(R: np.ndarray) -> float:
    """Heading (rad) of a box rotation about the frame's z axis."""
    return float(np.arctan2(R[1, 0], R[0, 0]))
