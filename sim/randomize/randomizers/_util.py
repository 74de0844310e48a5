"""Helpers shared by the randomizers: copying a scene, footprints, ground height, free spots."""
from __future__ import annotations

import copy
import weakref

import numpy as np

from ...scene import Instance, Scene

GROUND_LAYERS = ("ground", "sidewalk", "floor")


def copy_scene(scene: Scene, *, layers: bool = False) -> Scene:
    """A new scene holding copies of ``scene``'s instances (and its material/prefab dicts, whose
    entries are shared: randomizers replace entries, never change them). ``layers``: also copy
    the layer table (to add layers)."""
    new = Scene(scene.name, scene.seed, copy.deepcopy(scene.layers) if layers else scene.layers)
    new.materials = dict(scene.materials)
    new.prefabs = dict(scene.prefabs)
    new.routes = dict(scene.routes)
    new.ground_layers = list(scene.ground_layers)
    new.source = scene.source
    new.meta = copy.deepcopy(scene.meta)
    new.meta["one_off"] = True  # a derived scene: set-up work (MuJoCo model) is not cached on disk
    new.instances = [_copy_instance(i) for i in scene.instances]
    return new


def _copy_instance(i: Instance) -> Instance:
    """``dataclasses.replace(i, pose=copy, scale=copy, part dicts copied)`` without re-running
    ``__post_init__`` (the fields are already normalized): a scene copy per randomizer per
    iteration copies every instance."""
    c = object.__new__(type(i))  # what copy.copy does, without its reduce protocol
    c.__dict__.update(i.__dict__)
    c.pose, c.scale = i.pose.copy(), i.scale.copy()
    c.part_layers, c.part_materials = dict(i.part_layers), dict(i.part_materials)
    return c


def prefab_radius(scene: Scene, prefab: str, scale=1.0) -> float:
    """Horizontal bounding radius (m) of a prefab around its origin at ``scale``."""
    r = 0.0
    s = np.broadcast_to(np.asarray(scale, float), (3,))
    for part in scene.prefabs[prefab].parts:
        T = np.diag([*s, 1.0]) @ part.transform
        v = part.mesh.vertices @ T[:3, :3].T + T[:3, 3]
        if len(v):
            r = max(r, float(np.sqrt((v[:, :2] ** 2).sum(1)).max()))
    return r


class Surface:
    """The scene's instances as xy boxes: ground pieces (whose top face gives the height) and
    obstacles (everything else). Built once per scene; a scene that :func:`_place`-style code
    made by appending instances to a copy of another (see :func:`note_extension`) gets its
    parent's surface plus boxes for the new instances, without flattening the whole scene."""

    def __init__(self, scene: Scene, ground_layers=GROUND_LAYERS, surface_layers=("road",)):
        wm = scene.world_mesh()
        self.wm = wm
        self.world = wm  # the world mesh it was built from (stale once the scene's changes)
        gids = {scene.layers.id_of(n) for n in ground_layers if n in scene.layers}
        sids = gids | {scene.layers.id_of(n) for n in surface_layers if n in scene.layers}
        n = len(scene.instances)
        self.lo = np.zeros((n, 3))
        self.hi = np.zeros((n, 3))
        self.kind = np.zeros(n, np.int8)  # 0 obstacle, 1 allowed ground, 2 other surface (road)
        for k in range(n):
            v0, v1 = wm.instance_vertices[k]
            f0, f1 = wm.instance_faces[k]
            if v1 <= v0:
                self.kind[k] = -1
                continue
            v = wm.vertices[v0:v1]
            self.lo[k], self.hi[k] = v.min(0), v.max(0)
            lay = set(np.unique(wm.face_layer[f0:f1]).tolist())
            self.kind[k] = 1 if lay <= gids else (2 if lay <= sids else 0)
        self.obst = np.flatnonzero(self.kind == 0)
        self.surf = np.flatnonzero(self.kind >= 1)
        self.gids = gids
        self.sids = sids
        self.n = n
        self._tri: dict = {}  # surface instance k -> its triangles' barycentric set-up (height)

    def extended(self, scene: Scene, n0: int, ground_layers, surface_layers=("road",)) -> "Surface | None":
        """This surface (of a scene whose first ``n0`` instances ``scene`` copies) plus boxes for
        ``scene``'s instances from ``n0`` on, computed as :meth:`Scene.world_mesh` would place
        them (float32 world vertices). None when a new instance is ground or road (its faces
        would be needed) or the layer ids differ."""
        from ...scene import _transformed_shared

        gids = {scene.layers.id_of(n) for n in ground_layers if n in scene.layers}
        sids = gids | {scene.layers.id_of(n) for n in surface_layers if n in scene.layers}
        if gids != self.gids or sids != self.sids or n0 != self.n or len(scene.instances) < n0:
            return None
        new = scene.instances[n0:]
        lo, hi, kind = np.zeros((len(new), 3)), np.zeros((len(new), 3)), np.zeros(len(new), np.int8)
        reuse = bool(scene.meta.get("one_off"))
        for j, inst in enumerate(new):
            vs, lay = [], set()
            for part in scene.prefabs[inst.prefab].parts:
                T = inst.world_from_part(part)
                m = _transformed_shared(part.mesh, T) if reuse else part.mesh.transformed(T)
                vs.append(m.vertices)
                if m.n_faces:
                    lay.add(scene.layers.id_of(scene.part_layer(inst, part)))
            v = np.concatenate(vs).astype(np.float32) if vs else np.zeros((0, 3), np.float32)
            if len(v) == 0:
                kind[j] = -1
                continue
            lo[j], hi[j] = v.min(0), v.max(0)
            kind[j] = 1 if lay <= gids else (2 if lay <= sids else 0)
            if kind[j] != 0:
                return None
        out = Surface.__new__(Surface)
        out.wm = self.wm  # height() reads only surface instances, all of them the parent's
        out.world = None
        out.lo, out.hi = np.vstack([self.lo, lo]), np.vstack([self.hi, hi])
        out.kind = np.concatenate([self.kind, kind])
        out.obst = np.flatnonzero(out.kind == 0)
        out.surf = np.flatnonzero(out.kind >= 1)
        out.gids, out.sids, out.n = gids, sids, len(scene.instances)
        out._tri = self._tri
        return out

    def region(self, margin: float = 2.0) -> tuple[float, float, float, float]:
        """:func:`scene_region` of the scene (its world mesh's xy bounds shrunk by ``margin``)."""
        ok = self.kind >= 0
        if not ok.any():
            raise ValueError("an empty scene has no region")
        lo = self.lo[ok].min(0).astype(np.float32)  # the world mesh's float32 bounds, exactly
        hi = self.hi[ok].max(0).astype(np.float32)
        return (float(lo[0] + margin), float(lo[1] + margin), float(hi[0] - margin), float(hi[1] - margin))

    def _triangles(self, k: int):
        t = self._tri.get(k)
        if t is None:
            wm = self.wm
            f0, f1 = wm.instance_faces[k]
            tri = wm.vertices[wm.faces[f0:f1]].astype(np.float64)  # (F, 3, 3)
            a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
            d = (b[:, 1] - c[:, 1]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 1] - c[:, 1])
            t = (a, b, c, d, np.abs(d) > 1e-12, b[:, 1] - c[:, 1], c[:, 0] - b[:, 0], c[:, 1] - a[:, 1],
                 a[:, 0] - c[:, 0], int(f0))
            self._tri[k] = t
        return t

    def height(self, xy: np.ndarray) -> float | None:
        """Height (m) of the topmost surface face above point ``xy`` if it is allowed ground, else None."""
        x, y = float(xy[0]), float(xy[1])
        cand = self.surf[(self.lo[self.surf, 0] <= x) & (self.hi[self.surf, 0] >= x)
                         & (self.lo[self.surf, 1] <= y) & (self.hi[self.surf, 1] >= y)]
        best_z, best_ok = -np.inf, False
        wm = self.wm
        for k in cand:
            a, b, c, d, ok, bc1, cb0, ca1, ac0, f0 = self._triangles(int(k))
            with np.errstate(divide="ignore", invalid="ignore"):
                l1 = (bc1 * (x - c[:, 0]) + cb0 * (y - c[:, 1])) / d
                l2 = (ca1 * (x - c[:, 0]) + ac0 * (y - c[:, 1])) / d
            l3 = 1 - l1 - l2
            inside = ok & (l1 >= -1e-9) & (l2 >= -1e-9) & (l3 >= -1e-9)
            if not inside.any():
                continue
            z = (l1[inside] * a[inside, 2] + l2[inside] * b[inside, 2] + l3[inside] * c[inside, 2])
            j = int(np.argmax(z))
            if z[j] > best_z:
                best_z = float(z[j])
                best_ok = int(wm.face_layer[f0 + np.flatnonzero(inside)[j]]) in self.gids
        return best_z if best_ok else None

    def blocked(self, xy: np.ndarray, r: float, gap: float) -> bool:
        """True if a disc of radius ``r`` at ``xy`` comes within ``gap`` of an obstacle's xy box."""
        o = self.obst
        m = r + gap
        return bool(np.any((self.lo[o, 0] - m <= xy[0]) & (self.hi[o, 0] + m >= xy[0])
                           & (self.lo[o, 1] - m <= xy[1]) & (self.hi[o, 1] + m >= xy[1])))


_SURFACES: "weakref.WeakKeyDictionary[Scene, dict]" = weakref.WeakKeyDictionary()
# a scene made by appending instances to a copy of another -> (that scene, its instance count)
_EXTENDS: "weakref.WeakKeyDictionary[Scene, tuple]" = weakref.WeakKeyDictionary()


def note_extension(scene: Scene, parent: Scene, n0: int) -> None:
    """Record that ``scene`` is a copy of ``parent`` (``n0`` instances) with instances appended,
    and is not changed afterwards (randomizers never change their input), so its
    :func:`surface_of` extends the parent's."""
    _EXTENDS[scene] = (parent, int(n0))


def surface_of(scene: Scene, ground_layers=GROUND_LAYERS) -> Surface:
    """The (read-only) :class:`Surface` of a scene, kept while the scene lives: every iteration
    scatters into the same base scene, and the placement check of later iterations
    (:meth:`~sim.randomize.scenario.ScenarioRun.check_placements`) runs the same scatter again."""
    per = _SURFACES.setdefault(scene, {})
    key = tuple(ground_layers)
    s = per.get(key)
    if s is not None and (s.world is scene._world if s.world is not None
                          else scene._world is None and s.n == len(scene.instances)):
        return s
    s = None
    ext = _EXTENDS.get(scene)
    if ext is not None and scene._world is None:
        s = surface_of(ext[0], key).extended(scene, ext[1], key)
    per[key] = s if s is not None else Surface(scene, key)
    return per[key]


def route_distance(scene: Scene, xy: np.ndarray) -> float:
    """Horizontal distance (m) from ``xy`` to the nearest route polyline of the scene (inf: none)."""
    best = np.inf
    for pts in scene.routes.values():
        p = np.asarray(pts, float)[:, :2]
        if len(p) < 2:
            continue
        a, b = p[:-1], p[1:]
        ab = b - a
        t = np.clip(((xy - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0, 1)
        d = np.linalg.norm(a + t[:, None] * ab - xy, axis=1)
        best = min(best, float(d.min()))
    return best


def scene_region(scene: Scene, margin: float = 2.0) -> tuple[float, float, float, float]:
    wm = scene.world_mesh()
    lo, hi = wm.vertices.min(0), wm.vertices.max(0)
    return (float(lo[0] + margin), float(lo[1] + margin), float(hi[0] - margin), float(hi[1] - margin))


def yaw_pose(x: float, y: float, z: float, yaw_deg: float) -> np.ndarray:
    a = np.radians(yaw_deg)
    T = np.eye(4)
    T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    T[:3, 3] = (x, y, z)
    return T


def add_instances(scene: Scene, insts: list[Instance]) -> None:
    for i in insts:
        scene.add_instance(i)
