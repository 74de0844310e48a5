"""The scene model: layers, materials, prefabs (with parts), instances. Plain Python + numpy.

No backend is imported here: ray casters and renderers *read* a :class:`Scene` (usually through
:meth:`Scene.world_mesh`) and never mutate it.

Frames: the world is z-up, metres. An instance's ``pose`` is world_from_object (4x4) and its
``scale`` is applied in the object frame before the pose: ``world = pose @ S @ part.transform``.

Layer inheritance (Unity-style): a part's layer is, in order of precedence,
``instance.part_layers[part]`` > ``part.layer`` > ``instance.layer`` > ``prefab.layer``. So a layer set
on the prefab applies to all its parts and instances, an instance may override it for every part
that does not name its own layer, and a part's own layer (a tree's trunk) is kept unless the
instance overrides that part by name. Materials resolve the same way.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from .errors import ConfigError
from .layers import LayerTable


@dataclass
class MeshData:
    """A triangle mesh in its own frame: vertices (V, 3) float64 metres, faces (F, 3) int32.

    ``uv`` (V, 2) texture coordinates are optional.
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int32).reshape(-1, 3)
        if self.uv is not None:
            self.uv = np.ascontiguousarray(self.uv, dtype=np.float32).reshape(-1, 2)

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    def transformed(self, T: np.ndarray) -> "MeshData":
        v = self.vertices @ T[:3, :3].T + T[:3, 3]
        f = self.faces
        if np.linalg.det(T[:3, :3]) < 0:  # a mirroring transform flips winding
            f = f[:, ::-1]
        return MeshData(v, f, self.uv)

    @staticmethod
    def concatenate(meshes: list["MeshData"]) -> "MeshData":
        meshes = [m for m in meshes if m.n_faces]
        if not meshes:
            return MeshData(np.zeros((0, 3)), np.zeros((0, 3), np.int32))
        offs = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
        uv = None
        if all(m.uv is not None for m in meshes):
            uv = np.concatenate([m.uv for m in meshes])
        return MeshData(np.concatenate([m.vertices for m in meshes]),
                        np.concatenate([m.faces + o for m, o in zip(meshes, offs)]), uv)

    def bounds(self) -> np.ndarray:
        if len(self.vertices) == 0:
            return np.zeros((2, 3))
        return np.stack([self.vertices.min(0), self.vertices.max(0)])


@dataclass
class Material:
    """Surface appearance. ``color`` is RGBA in [0, 1]; ``reflectivity`` is the LiDAR
    reflectivity in [0, 1] (the fraction of laser power returned at normal incidence)."""

    name: str
    color: tuple[float, float, float, float] = (0.7, 0.7, 0.7, 1.0)
    reflectivity: float = 0.5
    texture: str | None = None  # path or procedural texture name (renderers decide)
    texture_scale: float = 1.0  # texture repeats per metre

    def __post_init__(self) -> None:
        c = tuple(float(v) for v in self.color)
        if len(c) == 3:
            c = c + (1.0,)
        if len(c) != 4 or not all(0.0 <= v <= 1.0 for v in c):
            raise ConfigError(None, f"materials.{self.name}.color",
                              f"expected RGB(A) values in [0, 1], got {self.color!r}")
        self.color = c
        r = float(self.reflectivity)
        if not (0.0 <= r <= 1.0) or r != r:
            raise ConfigError(None, f"materials.{self.name}.reflectivity",
                              f"expected a number in [0, 1], got {self.reflectivity!r}")
        self.reflectivity = r


@dataclass
class Part:
    """One mesh of a prefab, in the prefab frame (``transform`` is prefab_from_part)."""

    name: str
    mesh: MeshData
    transform: np.ndarray = field(default_factory=lambda: np.eye(4))
    layer: str | None = None
    material: str | None = None


@dataclass
class Prefab:
    """A reusable object: one or more parts, a default layer and material."""

    name: str
    parts: list[Part]
    layer: str | None = None
    material: str | None = None
    source: str = ""  # where it was defined (file or generator), for messages

    def part(self, name: str) -> Part:
        for p in self.parts:
            if p.name == name:
                return p
        raise KeyError(name)

    @property
    def n_faces(self) -> int:
        return sum(p.mesh.n_faces for p in self.parts)


@dataclass
class Instance:
    """A placed prefab. ``pose`` is world_from_object (4x4), ``scale`` per axis."""

    prefab: str
    pose: np.ndarray = field(default_factory=lambda: np.eye(4))
    scale: np.ndarray = field(default_factory=lambda: np.ones(3))
    layer: str | None = None
    material: str | None = None
    part_layers: dict[str, str] = field(default_factory=dict)
    part_materials: dict[str, str] = field(default_factory=dict)
    name: str = ""
    dynamic: bool = False  # dynamic instances may be moved between scans (BVH refit)

    def __post_init__(self) -> None:
        self.pose = np.asarray(self.pose, dtype=np.float64).reshape(4, 4)
        s = np.asarray(self.scale, dtype=np.float64)
        self.scale = np.full(3, float(s)) if s.ndim == 0 else s.reshape(3)

    def world_from_part(self, part: Part) -> np.ndarray:
        return self.pose @ np.diag([*self.scale, 1.0]) @ part.transform


@dataclass
class WorldMesh:
    """All instances flattened into one world-frame triangle soup, with per-face ownership.

    vertices (V, 3) float32 m; faces (F, 3) int32; face_layer (F,) uint16 layer id;
    face_instance (F,) uint32 instance id (1-based index into ``Scene.instances``, 0 = none);
    face_material (F,) uint16 index into ``materials``; ``reflectivity`` (M,) float32 per material.
    ``instance_faces[i]`` / ``instance_vertices[i]`` are the [start, stop) ranges of instance id i+1.
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_layer: np.ndarray
    face_instance: np.ndarray
    face_material: np.ndarray
    materials: list[str]
    reflectivity: np.ndarray
    instance_faces: np.ndarray
    instance_vertices: np.ndarray

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    @property
    def face_reflectivity(self) -> np.ndarray:
        return self.reflectivity[self.face_material]

    def triangles(self) -> np.ndarray:
        """(F, 3, 3) float64 triangle corners."""
        return self.vertices.astype(np.float64)[self.faces]


class Scene:
    """A scene: the layer table, materials, prefabs and instances, plus named routes.

    ``routes`` maps a name to an (N, 3) polyline in world metres (e.g. a road loop a vehicle can
    follow); ``ground_layers`` names the layers that count as ground for capture rules.
    """

    def __init__(self, name: str = "scene", seed: int = 0, layers: LayerTable | None = None):
        self.name = name
        self.seed = int(seed)
        self.layers = layers if layers is not None else LayerTable.builtin()
        self.materials: dict[str, Material] = {"default": Material("default")}
        self.prefabs: dict[str, Prefab] = {}
        self.instances: list[Instance] = []
        self.routes: dict[str, np.ndarray] = {}
        self.ground_layers: list[str] = ["ground", "road", "sidewalk", "floor"]
        self.source: str = ""
        self.meta: dict = {}
        self._world: WorldMesh | None = None

    # -- building -------------------------------------------------------------------------
    def add_material(self, material: Material) -> Material:
        self.materials[material.name] = material
        self._world = None
        return material

    def add_prefab(self, prefab: Prefab) -> Prefab:
        for what, name in [("layer", prefab.layer)] + [("layer", p.layer) for p in prefab.parts]:
            if name is not None:
                self.layers.id_of(name, source=prefab.source or None, field=f"prefabs.{prefab.name}.{what}")
        for name in [prefab.material] + [p.material for p in prefab.parts]:
            if name is not None and name not in self.materials:
                raise ConfigError(prefab.source or None, f"prefabs.{prefab.name}.material",
                                  f"expected a known material ({', '.join(sorted(self.materials))}), got unknown material '{name}'")
        self.prefabs[prefab.name] = prefab
        self._world = None
        return prefab

    def add_instance(self, inst: Instance, *, source: str | None = None, field: str = "instances") -> int:
        """Add an instance; returns its instance id (1-based)."""
        if inst.prefab not in self.prefabs:
            raise ConfigError(source, f"{field}.prefab",
                              f"expected a known prefab ({', '.join(sorted(self.prefabs))}), got unknown prefab '{inst.prefab}'")
        if not np.all(np.isfinite(inst.pose)):
            raise ConfigError(source, f"{field}.pose", "pose contains NaN or infinity")
        if not np.all(np.isfinite(inst.scale)) or np.any(inst.scale <= 0):
            raise ConfigError(source, f"{field}.scale", f"expected positive finite scale, got {inst.scale.tolist()}")
        prefab = self.prefabs[inst.prefab]
        if inst.layer is not None:
            self.layers.id_of(inst.layer, source=source, field=f"{field}.layer")
        for pname, lname in inst.part_layers.items():
            self.layers.id_of(lname, source=source, field=f"{field}.part_layers.{pname}")
        for pname in list(inst.part_layers) + list(inst.part_materials):
            if pname not in {p.name for p in prefab.parts}:
                raise ConfigError(source, f"{field}.part_layers", f"prefab '{prefab.name}' has no part '{pname}' "
                                  f"(parts: {', '.join(p.name for p in prefab.parts)})")
        for mname in [inst.material, *inst.part_materials.values()]:
            if mname is not None and mname not in self.materials:
                raise ConfigError(source, f"{field}.material", f"expected a known material ({', '.join(sorted(self.materials))}), got unknown material '{mname}'")
        self.instances.append(inst)
        if not inst.name:
            inst.name = f"{inst.prefab}_{len(self.instances)}"
        self._world = None
        return len(self.instances)

    # -- resolution -----------------------------------------------------------------------
    def part_layer(self, inst: Instance, part: Part) -> str:
        prefab = self.prefabs[inst.prefab]
        return (inst.part_layers.get(part.name) or part.layer or inst.layer or prefab.layer or "none")

    def part_material(self, inst: Instance, part: Part) -> str:
        prefab = self.prefabs[inst.prefab]
        return (inst.part_materials.get(part.name) or part.material or inst.material
                or prefab.material or "default")

    def iter_parts(self) -> Iterator[tuple[int, Instance, Part, np.ndarray]]:
        """(instance id, instance, part, world_from_part) for every part of every instance."""
        for i, inst in enumerate(self.instances):
            for part in self.prefabs[inst.prefab].parts:
                yield i + 1, inst, part, inst.world_from_part(part)

    # -- flattening -----------------------------------------------------------------------
    def world_mesh(self) -> WorldMesh:
        """The world-frame triangle mesh with per-face layer, instance and material (cached)."""
        if self._world is not None:
            return self._world
        from .budget import check_scene_faces

        check_scene_faces(sum(self.prefabs[i.prefab].n_faces for i in self.instances), self.source or None)
        mat_names = sorted(self.materials)
        mat_index = {n: k for k, n in enumerate(mat_names)}
        verts, faces, counts, p_layer, p_inst, p_mat = [], [], [], [], [], []
        inst_f = np.zeros((len(self.instances), 2), np.int64)
        inst_v = np.zeros((len(self.instances), 2), np.int64)
        nv = nf = 0
        reuse = bool(self.meta.get("one_off"))  # a derived (randomized) scene: reuse unchanged parts
        layer_id: dict[str, int] = {}
        for i, inst in enumerate(self.instances):  # = iter_parts(), with pose @ S once per instance
            iid = i + 1
            parts = self.prefabs[inst.prefab].parts
            if parts:  # (an instance without parts keeps the range (0, 0))
                inst_f[i, 0] = nf
                inst_v[i, 0] = nv
            PS = inst.pose @ np.diag([*inst.scale, 1.0])  # world_from_part = (pose @ S) @ part.transform
            for part in parts:
                T = PS @ part.transform
                m = _transformed_shared(part.mesh, T) if reuse else part.mesh.transformed(T)
                n = m.n_faces
                verts.append(m.vertices)
                faces.append(m.faces + nv)
                lname = self.part_layer(inst, part)
                if lname not in layer_id:
                    layer_id[lname] = self.layers.id_of(lname)
                counts.append(n)
                p_layer.append(layer_id[lname])
                p_inst.append(iid)
                p_mat.append(mat_index[self.part_material(inst, part)])
                nv += len(m.vertices)
                nf += n
                inst_f[i, 1] = nf
                inst_v[i, 1] = nv
        cat = (lambda xs, shape, dt: np.concatenate(xs).astype(dt) if xs else np.zeros(shape, dt))
        per_face = (lambda xs, dt: np.repeat(np.asarray(xs, dt), counts) if xs else np.zeros((0,), dt))
        wm = WorldMesh(
            vertices=cat(verts, (0, 3), np.float32),
            faces=cat(faces, (0, 3), np.int32),
            face_layer=per_face(p_layer, np.uint16),
            face_instance=per_face(p_inst, np.uint32),
            face_material=per_face(p_mat, np.uint16),
            materials=mat_names,
            reflectivity=np.array([self.materials[n].reflectivity for n in mat_names], np.float32),
            instance_faces=inst_f,
            instance_vertices=inst_v,
        )
        self._world = wm
        return wm

    def invalidate(self) -> None:
        """Call after changing instances in place (poses, overrides)."""
        self._world = None

    # -- reporting ------------------------------------------------------------------------
    def summary(self) -> dict:
        wm = self.world_mesh()
        used, counts = np.unique(wm.face_layer, return_counts=True)
        per_prefab: dict[str, int] = {}
        for inst in self.instances:
            per_prefab[inst.prefab] = per_prefab.get(inst.prefab, 0) + 1
        lo = wm.vertices.min(0) if len(wm.vertices) else np.zeros(3)
        hi = wm.vertices.max(0) if len(wm.vertices) else np.zeros(3)
        return {
            "name": self.name, "seed": self.seed,
            "objects": len(self.instances), "triangles": int(wm.n_faces),
            "bounds_min": lo.round(2).tolist(), "bounds_max": hi.round(2).tolist(),
            "layers": [{"id": l.id, "name": l.name, "color": list(l.color),
                        "triangles": int(counts[used == l.id].sum())} for l in self.layers],
            "prefabs": [{"name": n, "instances": per_prefab.get(n, 0), "parts": len(p.parts),
                         "triangles": p.n_faces} for n, p in sorted(self.prefabs.items())],
            "routes": {k: round(float(route_length(v, closed=route_looks_closed(v))), 1) for k, v in self.routes.items()},
        }


# (id(mesh), world_from_part bytes) -> (weakref to the mesh, the transformed mesh): derived
# scenes (sim.randomize) hold mostly the same parts at the same poses as the scene they came
# from, and several are flattened per iteration. Treated as read-only.
_XF: dict = {}


def _transformed_shared(mesh: MeshData, T: np.ndarray) -> MeshData:
    import weakref

    key = (id(mesh), np.ascontiguousarray(T, np.float64).tobytes())
    hit = _XF.get(key)
    if hit is not None and hit[0]() is mesh:
        return hit[1]
    m = mesh.transformed(T)
    if len(_XF) >= 30000:
        _XF.clear()
    _XF[key] = (weakref.ref(mesh), m)
    return m


def route_looks_closed(pts: np.ndarray) -> bool:
    """A loop: at least 3 waypoints and the end within max(1 m, 2 x the median segment) of the start."""
    p = np.asarray(pts, float)
    if len(p) < 3:
        return False
    seg = np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1)
    return bool(np.linalg.norm(p[0, :2] - p[-1, :2]) <= max(1.0, 2.0 * float(np.median(seg))))


def route_length(points: np.ndarray, closed: bool = False) -> float:
    p = np.asarray(points, float)
    if closed:
        p = np.vstack([p, p[:1]])
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0
