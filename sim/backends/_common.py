"""What every ray caster shares: its own copy of the world mesh, per-face tables, dynamic
instance poses, input checks and the :class:`RayHits` result of low-level queries (numpy only).
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from ..errors import ConfigError
from ..scan import ScanBatch
from ..scene import Scene
from ..sensors.spec import LidarSpec

FLOAT32_MAX = float(np.finfo(np.float32).max)


@dataclass
class RayHits:
    """Closest hits of M world-frame rays (all arrays length M; world frame, metres).

    t: (M,) float32 distance from the ray origin along the unit direction, ``inf`` = no hit.
    face: (M,) int32 index into ``WorldMesh.faces``, -1 = no hit.
    normal: (M, 3) float32 unit face normal from the winding (counter-clockwise = front side;
    *not* flipped towards the ray), 0 = no hit.
    layer: (M,) uint16 semantic layer id, 0 = none; instance: (M,) uint32 instance id, 0 = none.

    Supports ``hits["t"]`` as well as ``hits.t``.
    """

    t: np.ndarray
    face: np.ndarray
    normal: np.ndarray
    layer: np.ndarray
    instance: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        """(M,) bool."""
        return self.face >= 0

    def __getitem__(self, key: str) -> np.ndarray:
        return getattr(self, key)

    def __len__(self) -> int:
        return len(self.t)

    def points(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """(M, 3) float64 world hit points ``origin + t * unit(dir)``; NaN where nothing was hit."""
        d = np.asarray(dirs, np.float64)
        d = d / np.linalg.norm(d, axis=-1, keepdims=True)
        p = np.asarray(origins, np.float64) + np.where(self.hit, self.t, np.nan)[:, None] * d
        return p


def check_rays(origins, dirs) -> tuple[np.ndarray, np.ndarray]:
    """(M, 3) float32 contiguous origins and unit directions; raises ConfigError on bad input."""
    o = np.asarray(origins, np.float64)
    d = np.asarray(dirs, np.float64)
    if o.ndim != 2 or o.shape[1] != 3 or d.shape != o.shape:
        raise ConfigError(None, "rays", f"expected origins and dirs of shape (M, 3), got {o.shape} and {d.shape}")
    n = np.linalg.norm(d, axis=1, keepdims=True)
    if not (np.all(np.isfinite(o)) and np.all(np.isfinite(d)) and np.all(n > 0)):
        raise ConfigError(None, "rays", "origins/dirs must be finite and dirs non-zero")
    return (np.ascontiguousarray(o, np.float32), np.ascontiguousarray(d / n, np.float32))


def frame_offsets(pose_offsets, n: int) -> list[int]:
    """:meth:`RaycasterBase.cast_frames`' noise offsets as ints (default ``0 .. n - 1``)."""
    if pose_offsets is None:
        return list(range(n))
    offs = [int(o) for o in pose_offsets]
    if len(offs) != n:
        raise ConfigError(None, "pose_offsets", f"expected one offset per pose ({n}), got {len(offs)}")
    return offs


def same_but_noise(specs: list[LidarSpec]) -> bool:
    """Whether every spec is the first one with another noise model alone (the other fields
    the very same objects, as ``dataclasses.replace(spec, noise=...)`` leaves them)."""
    s0 = specs[0]
    names = [f.name for f in fields(s0) if f.name != "noise"]
    return all(type(s) is type(s0) and all(getattr(s, n) is getattr(s0, n) for n in names) for s in specs[1:])


def check_poses(poses) -> np.ndarray:
    """(N, 4, 4) float64 world_from_sensor poses (a single (4, 4) pose becomes N = 1)."""
    P = np.asarray(poses, np.float64)
    if P.shape == (4, 4):
        P = P[None]
    if P.ndim != 3 or P.shape[1:] != (4, 4) or len(P) == 0:
        raise ConfigError(None, "poses", f"expected (N, 4, 4) world_from_sensor poses, got shape {P.shape}")
    if not np.all(np.isfinite(P)):
        raise ConfigError(None, "poses", "poses contain NaN or infinity")
    return P


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) float32 unit normals ``normalize(cross(b - a, c - a))`` (0 for degenerate faces)."""
    # (the products, differences and sums of np.cross / np.linalg.norm, in their order: same bits,
    # ~2x faster than gathering (F, 3, 3) and calling them)
    v = np.asarray(vertices).astype(np.float64)
    f = np.asarray(faces)
    a = v[f[:, 0]]
    e1 = v[f[:, 1]] - a
    e2 = v[f[:, 2]] - a
    n = np.empty_like(e1)
    n[:, 0] = e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1]
    n[:, 1] = e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2]
    n[:, 2] = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    ln = np.sqrt(n[:, 0] * n[:, 0] + n[:, 1] * n[:, 1] + n[:, 2] * n[:, 2])[:, None]
    ok = ln > 0
    return np.where(ok, n / np.where(ok, ln, 1.0), 0.0).astype(np.float32)


@dataclass
class PreparedGeometry:
    """A caster's own world-mesh arrays made ahead, with numpy alone (no backend imported):
    ``world`` (the :class:`~sim.scene.WorldMesh` they were made from), ``vertices`` ((V, 3)
    float32, the caster's copy), ``normals`` ((F, 3) float32 :func:`face_normals`), ``escene``
    (a committed Embree BVH of them, or None). Handed to one caster, which adopts the arrays."""

    world: object
    vertices: np.ndarray
    normals: np.ndarray
    escene: object = None


def prepare_geometry(scene: Scene) -> PreparedGeometry:
    """:class:`PreparedGeometry` of ``scene``: what :class:`RaycasterBase` computes first."""
    wm = scene.world_mesh()
    v = np.ascontiguousarray(wm.vertices, np.float32).copy()
    return PreparedGeometry(wm, v, face_normals(v, np.ascontiguousarray(wm.faces, np.int32)))


class RaycasterBase:
    """Common state of a ray caster built from ``scene.world_mesh()`` (the scene is never
    mutated and not referenced afterwards, so a cache keyed weakly by scene can drop it).

    Attributes: ``world`` (the :class:`~sim.scene.WorldMesh` it was built from), ``vertices``
    ((V, 3) float32 world metres, this caster's own copy, changed by :meth:`set_instance_pose`),
    ``faces`` ((F, 3) int32), ``face_layer``, ``face_instance``, ``face_reflectivity`` (F,),
    ``face_normal_refl`` ((F, 4) float32: unit winding normal, reflectivity).
    """

    backend = "base"
    device = "cpu"

    def __init__(self, scene: Scene, prepared: PreparedGeometry | None = None):
        wm = scene.world_mesh()
        self.world = wm
        pre = prepared if prepared is not None and prepared.world is wm else None  # same arrays, made ahead
        self.vertices = pre.vertices if pre is not None else np.ascontiguousarray(wm.vertices, np.float32).copy()
        self.faces = np.ascontiguousarray(wm.faces, np.int32)
        self.face_layer = np.ascontiguousarray(wm.face_layer, np.uint16)
        self.face_instance = np.ascontiguousarray(wm.face_instance, np.uint32)
        self.face_reflectivity = np.ascontiguousarray(wm.face_reflectivity, np.float32)
        self._inst_vrange = np.asarray(wm.instance_vertices, np.int64).copy()
        self._inst_frange = np.asarray(wm.instance_faces, np.int64).copy()
        # (F, 4) float32: unit face normal (winding) and reflectivity, read by the post step
        self.face_normal_refl = np.empty((self.n_faces, 4), np.float32)
        self.face_normal_refl[:, :3] = pre.normals if pre is not None else face_normals(self.vertices, self.faces)
        self.face_normal_refl[:, 3] = self.face_reflectivity
        self._inst_pose = np.stack([i.pose for i in scene.instances]).astype(np.float64) if scene.instances \
            else np.zeros((0, 4, 4))
        # object-frame geometry per instance, to recompute a moved block exactly as Scene.world_mesh does
        self._inst_parts = [(inst.scale.copy(), [(p.mesh.vertices, p.transform) for p in scene.prefabs[inst.prefab].parts])
                            for inst in scene.instances]
        self._inst_dynamic = np.array([bool(i.dynamic) for i in scene.instances], bool)

    _pool = None  # a ThreadPoolExecutor of the backend's CPU threads, if it uses one

    def close(self) -> None:
        """Stop the CPU thread pool (the caster stays usable; a backend restarts it on demand)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __del__(self):
        pool = getattr(self, "_pool", None)
        if pool is not None:
            pool.shutdown(wait=False)

    # -- geometry ------------------------------------------------------------------------
    @property
    def n_faces(self) -> int:
        return len(self.faces)

    @property
    def n_instances(self) -> int:
        return len(self._inst_pose)

    @property
    def dynamic_instances(self) -> list[int]:
        """Ids (1-based) of the instances flagged ``dynamic`` in the scene."""
        return [k + 1 for k in np.flatnonzero(self._inst_dynamic)]

    def instance_pose(self, instance_id: int) -> np.ndarray:
        """Current world_from_object pose (4x4) of an instance (1-based id) in this caster."""
        self._check_instance(instance_id)
        return self._inst_pose[instance_id - 1].copy()

    def _check_instance(self, instance_id: int) -> None:
        if not isinstance(instance_id, (int, np.integer)) or not 1 <= instance_id <= self.n_instances:
            raise ConfigError(None, "instance_id", f"expected an instance id in 1..{self.n_instances}, got {instance_id!r}")

    def instance_vertices_at(self, instance_id: int, pose: np.ndarray) -> np.ndarray:
        """The world vertices (float32) of an instance placed at ``pose``, computed exactly as
        :meth:`Scene.world_mesh` does (so a moved caster equals a fresh one bit for bit)."""
        scale, parts = self._inst_parts[instance_id - 1]
        S = np.diag([*scale, 1.0])
        blocks = []
        for verts, part_T in parts:
            T = pose @ S @ part_T
            blocks.append(verts @ T[:3, :3].T + T[:3, 3])
        return np.concatenate(blocks).astype(np.float32) if blocks else np.zeros((0, 3), np.float32)

    def set_instance_pose(self, instance_id: int, pose: np.ndarray) -> None:
        """Move one instance (1-based id) to a new world_from_object pose (4x4).

        Updates this caster's vertex block of that instance and refits (Warp) or marks for rebuild
        (Embree) the acceleration structure; the scene itself is left untouched. Meant for
        instances flagged ``dynamic`` but allowed for any. The pose should be rigid (a mirroring
        pose would flip the winding, i.e. the sign of :attr:`RayHits.normal`).
        """
        self._check_instance(instance_id)
        T = np.asarray(pose, np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ConfigError(None, "pose", f"expected a finite 4x4 pose, got shape {T.shape}")
        v0, v1 = (int(x) for x in self._inst_vrange[instance_id - 1])
        block = self.instance_vertices_at(instance_id, T)
        assert len(block) == v1 - v0, "instance vertex block does not match the world mesh"
        f0, f1 = (int(x) for x in self._inst_frange[instance_id - 1])
        self.vertices[v0:v1] = block
        self.face_normal_refl[f0:f1, :3] = face_normals(self.vertices, self.faces[f0:f1])
        self._inst_pose[instance_id - 1] = T
        self._geometry_changed(v0, v1, f0, f1)

    def _geometry_changed(self, v0: int, v1: int, f0: int, f1: int) -> None:
        """Backend hook: vertices [v0, v1) and face normals [f0, f1) were rewritten."""
        raise NotImplementedError

    # -- queries (backends implement) ---------------------------------------------------
    def trace(self, origins: np.ndarray, dirs: np.ndarray, max_t: float) -> tuple[np.ndarray, np.ndarray]:
        """Closest hit of float32 world rays (unit dirs): ``(t, face)``, t = -1 / face = -1 for none."""
        raise NotImplementedError

    def cast_rays(self, origins, dirs, max_t: float = np.inf) -> RayHits:
        """Closest hits of arbitrary world-frame rays.

        origins: (M, 3) world metres; dirs: (M, 3) world directions (normalised here);
        max_t: longest distance considered (m). Returns :class:`RayHits`.
        """
        o, d = check_rays(origins, dirs)
        max_t = float(min(max_t, FLOAT32_MAX))
        if len(o) == 0 or self.n_faces == 0:
            t = np.full(len(o), -1.0, np.float32)
            face = np.full(len(o), -1, np.int32)
        else:
            t, face = self.trace(o, d, max_t)
        return self.hits_from(t, face)

    def cast_layers(self, origins: np.ndarray, dirs: np.ndarray, max_t: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`cast_rays`' ``t`` (float32, inf = no hit) and ``layer`` (uint16, 0 = none) alone,
        the same values, for float32 (M, 3) origins and unit directions (many small batches: the
        capture rules' ground queries skip the normals, instances and float64 checks)."""
        o = np.ascontiguousarray(origins, np.float32)
        d = np.ascontiguousarray(dirs, np.float32)
        if o.ndim != 2 or o.shape[1] != 3 or d.shape != o.shape or not (np.isfinite(o).all() and np.isfinite(d).all()):
            h = self.cast_rays(origins, dirs, max_t)  # (its checks raise the error)
            return h.t, h.layer
        lab = np.zeros(len(o), np.uint16)
        if len(o) == 0 or self.n_faces == 0:
            return np.full(len(o), np.inf, np.float32), lab
        t, face = self.trace(o, d, float(min(max_t, FLOAT32_MAX)))
        hit = face >= 0
        lab[hit] = self.face_layer[face[hit]]
        return np.where(hit, t, np.inf).astype(np.float32), lab

    def hits_from(self, t: np.ndarray, face: np.ndarray) -> RayHits:
        hit = face >= 0
        f = np.where(hit, face, 0)
        n = np.zeros((len(face), 3), np.float32)
        lab = np.zeros(len(face), np.uint16)
        ins = np.zeros(len(face), np.uint32)
        if self.n_faces:
            n[hit] = self.face_normal_refl[f[hit], :3]
            lab[hit] = self.face_layer[f[hit]]
            ins[hit] = self.face_instance[f[hit]]
        return RayHits(t=np.where(hit, t, np.inf).astype(np.float32), face=np.where(hit, face, -1).astype(np.int32),
                       normal=n, layer=lab, instance=ins)

    def cast(self, spec: LidarSpec, poses, seed: int = 0, pose_offset: int = 0) -> ScanBatch:
        """Scan with ``spec`` from each world_from_sensor pose; see :class:`sim.scan.ScanBatch`.

        ``seed`` and the pose index ``pose_offset + i`` key the noise (so casting a batch in
        pieces with matching offsets reproduces the whole batch).
        """
        raise NotImplementedError

    def cast_frames(self, specs: list[LidarSpec], poses, seed: int = 0, pose_offsets=None) -> list[ScanBatch]:
        """One scan per pose, each with its own spec (one LiDAR whose noise model changes from
        frame to frame, e.g. under a scenario's ``lidar_noise``): scan ``k`` is the one-scan batch
        ``cast(specs[k], poses[k:k + 1], seed, pose_offsets[k])`` returns, bit for bit (default
        offsets: ``0 .. len(poses) - 1``). Specs that differ in their noise models alone are
        traced as one batch where the backend can (:meth:`_cast_per_pose`), else frame by frame."""
        P = check_poses(poses)
        offs = frame_offsets(pose_offsets, len(P))
        if len(specs) != len(P):
            raise ConfigError(None, "specs", f"expected one spec per pose ({len(P)}), got {len(specs)}")
        if len(P) > 1 and same_but_noise(specs):
            from . import _post

            sb = self._cast_per_pose(specs[0], P, seed, _post.frame_params(specs, seed, offs))
            if sb is not None:
                return [replace(sb[k], spec=sp) for k, sp in enumerate(specs)]
        return [self.cast(sp, P[k:k + 1], seed=seed, pose_offset=offs[k])[0] for k, sp in enumerate(specs)]

    def _cast_per_pose(self, spec: LidarSpec, P: np.ndarray, seed: int, prms: list) -> ScanBatch | None:
        """The scans of ``spec``'s rays from poses ``P`` (checked), pose ``p`` finished with
        ``prms[p]`` (its :class:`~sim.backends._post.ScanParams`); None where the backend has no
        such cast (:meth:`cast_frames` then casts frame by frame)."""
        return None

    def closest_point(self, points, max_dist: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
        """Distance (m, float32; inf if none within ``max_dist``) from each world point (M, 3)
        to the mesh, and the closest face (int32, -1 = none)."""
        raise NotImplementedError

    def prepare_point_queries(self) -> None:
        """Build now whatever :meth:`closest_point` builds on its first call (the same structure
        it would build then; default: nothing), e.g. on a set-up thread while other set-up runs."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}(faces={self.n_faces}, instances={self.n_instances}, device={self.device!s})"
