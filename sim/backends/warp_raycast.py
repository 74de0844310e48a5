"""Warp ray casting on the GPU (CUDA) or the CPU: one BVH (``wp.Mesh``) per scene, refit when a
dynamic instance moves, and every ray of every pose of a :meth:`WarpRaycaster.cast` in one fused
kernel (trace + :func:`sim.backends._post.finish_ray`).

On CUDA a cast is a single launch over ``N * n_rays`` threads. On the CPU Warp runs a launch on one
thread but releases the GIL, so the flat ray range is cut into contiguous chunks launched from a
thread pool (``threads``, default: the CPU count). Results do not depend on the chunking.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

import warp as wp

from ..scan import ScanBatch
from ..scene import Scene
from ..sensors.spec import LidarSpec
from . import _post
from ._common import FLOAT32_MAX, RaycasterBase, check_poses
from ._post import FaceData, ScanOut, ScanParams, closest_kernel, finish_ray

wp.set_module_options({"enable_backward": False})


@wp.kernel
def scan_kernel(
    mesh: wp.uint64,
    start: int,
    max_t: float,
    n_rays: int,
    poses: wp.array(dtype=wp.mat44),
    ray_o: wp.array(dtype=wp.vec3),
    ray_d: wp.array(dtype=wp.vec3),
    faces: FaceData,
    prms: wp.array(dtype=ScanParams),
    per_pose: int,
    out: ScanOut,
):
    """Flat ray ``i = start + tid`` = ray ``r`` of pose ``p``: transform the sensor-frame beam by
    the pose, trace it to ``max_t`` (m from the beam origin) and finish it with ``prms[0]``, or
    with the pose's own ``prms[p]`` where ``per_pose`` (the frames of one LiDAR whose noise model
    changes from frame to frame)."""
    i = start + wp.tid()
    p = i // n_rays
    r = i - p * n_rays
    T = poses[p]
    o = wp.transform_point(T, ray_o[r])
    d = wp.normalize(wp.transform_vector(T, ray_d[r]))
    t = float(-1.0)
    face = int(-1)
    q = wp.mesh_query_ray(mesh, o, d, max_t)
    if q.result:
        t = q.t
        face = q.face
    k = int(0)
    if per_pose != 0:
        k = p
    finish_ray(i, p, r, t, face, d, ray_o, ray_d, faces, prms[k], out)


@wp.kernel
def rays_kernel(
    mesh: wp.uint64,
    start: int,
    max_t: float,
    origins: wp.array(dtype=wp.vec3),
    dirs: wp.array(dtype=wp.vec3),
    out_t: wp.array(dtype=wp.float32),
    out_face: wp.array(dtype=wp.int32),
):
    """Closest hit of world ray ``start + tid`` (unit dir): t in metres, -1 / face -1 if none."""
    i = start + wp.tid()
    q = wp.mesh_query_ray(mesh, origins[i], dirs[i], max_t)
    if q.result:
        out_t[i] = q.t
        out_face[i] = q.face
    else:
        out_t[i] = -1.0
        out_face[i] = -1


def _cpu_threads(threads: int | None) -> int:
    if threads is not None:
        return max(1, int(threads))
    from . import usable_cpus

    return max(1, usable_cpus())


class WarpRaycaster(RaycasterBase):
    """Ray caster on a Warp BVH.

    scene: read once (``scene.world_mesh()``); device: ``"cuda"``, ``"cuda:1"``, ``"cpu"`` or None
    (CUDA if available, else CPU); threads: CPU launch threads (default: CPU count; ignored on
    CUDA); bvh: Warp BVH constructor (``"sah"`` default, ``"median"``, ``"lbvh"``);
    chunks_per_thread: CPU work pieces per thread (smaller pieces balance uneven ray costs).
    """

    backend = "warp"

    def __init__(self, scene: Scene, device=None, threads: int | None = None, bvh: str = "sah",
                 chunks_per_thread: int = 4):
        super().__init__(scene)
        _post.init_warp()
        self.device = wp.get_device(device if device is not None else _post.default_device())
        self.is_cuda = self.device.is_cuda
        self.threads = 1 if self.is_cuda else _cpu_threads(threads)
        self.chunks_per_thread = max(1, int(chunks_per_thread))
        self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="simgen-warp") if self.threads > 1 else None
        self.bvh = bvh
        self.mesh = None
        if self.n_faces:
            self._points = wp.array(self.vertices, dtype=wp.vec3, device=self.device)
            self._indices = wp.array(self.faces.reshape(-1), dtype=wp.int32, device=self.device)
            self.mesh = wp.Mesh(points=self._points, indices=self._indices, bvh_constructor=bvh)
            self._faces = _post.face_data(self.face_normal_refl, self.face_layer, self.face_instance, self.device)

    # -- dynamic instances ---------------------------------------------------------------
    def _geometry_changed(self, v0: int, v1: int, f0: int, f1: int) -> None:
        if self.mesh is None or v1 <= v0:
            return
        self._points[v0:v1].assign(self.vertices[v0:v1])
        if f1 > f0 and self.is_cuda:  # on the CPU the table is a zero-copy view
            self._faces.normal_refl[f0:f1].assign(self.face_normal_refl[f0:f1])
        self.mesh.refit()

    # -- launching -----------------------------------------------------------------------
    def _launch(self, kernel, total: int, args_for) -> None:
        """Launch ``kernel`` over ``total`` flat items; ``args_for(start)`` gives its inputs.
        CPU: contiguous chunks from the thread pool; CUDA: one launch."""
        if total == 0:
            return
        if self._pool is None or total < 4096:
            wp.launch(kernel, dim=total, inputs=args_for(0), device=self.device)
        else:
            pieces = _post.chunks(total, self.threads * self.chunks_per_thread)
            futs = [self._pool.submit(wp.launch, kernel, dim=n, inputs=args_for(s), device=self.device)
                    for s, n in pieces]
            for f in futs:
                f.result()

    def cast_arrays(self, spec: LidarSpec, poses, seed: int = 0, pose_offset: int = 0,
                    synchronize: bool = True, out: "_post.ScanArrays | None" = None) -> "_post.ScanArrays":
        """:meth:`cast` without the host copy: flat Warp arrays (index ``pose * n_rays + ray``)
        on this caster's device. ``poses`` may be a numpy (N, 4, 4) array or a Warp ``mat44``
        array on the device; ``out`` reuses preallocated outputs (e.g. for timing the kernel)."""
        if isinstance(poses, wp.array):
            Pw = poses
            n_poses = len(poses)
        else:
            P = check_poses(poses)
            Pw = _post.poses_array(P, self.device)
            n_poses = len(P)
        out = self._scan(spec, Pw, n_poses, [_post.scan_params(spec, seed, pose_offset)], out)
        if synchronize:
            wp.synchronize_device(self.device)
        return out

    def _scan(self, spec: LidarSpec, Pw: wp.array, n_poses: int, prms: list, out=None) -> "_post.ScanArrays":
        """Launch the scans of ``spec`` from the ``n_poses`` poses ``Pw``, finished with
        ``prms[0]`` (one :class:`~sim.backends._post.ScanParams`) or pose ``p`` with ``prms[p]``."""
        total = n_poses * spec.n_rays
        if out is None:
            out = _post.ScanArrays.empty(total, self.device)
        elif len(out.range) != total:
            raise ValueError(f"out holds {len(out.range)} rays, the cast needs {total}")
        per_pose = len(prms) > 1
        pat = _post.pattern(spec, self.device)
        if self.mesh is None:  # empty scene: every ray misses
            face = wp.full(spec.n_rays, -1, dtype=wp.int32, device=self.device)
            t = wp.full(spec.n_rays, -1.0, dtype=wp.float32, device=self.device)
            order, _ = _post.sector_chunks(spec, spec.n_rays, self.device)  # identity order
            for p in range(n_poses):
                wp.launch(_post.finish_kernel, dim=spec.n_rays, device=self.device,
                          inputs=[p, 0, Pw, pat.origins, pat.directions, order, t, face,
                                  _empty_faces(self.device), prms[p if per_pose else 0], out.struct])
        else:
            max_t = _post.max_ray_t(spec)
            pa = wp.array(prms, dtype=ScanParams, device=self.device)
            self._launch(scan_kernel, total, lambda s: [self.mesh.id, s, max_t, spec.n_rays, Pw, pat.origins,
                                                         pat.directions, self._faces, pa, int(per_pose), out.struct])
        return out

    def cast(self, spec: LidarSpec, poses, seed: int = 0, pose_offset: int = 0) -> ScanBatch:
        P = check_poses(poses)
        return self.cast_arrays(spec, P, seed, pose_offset).to_scan_batch(spec, P, seed)

    def _cast_per_pose(self, spec: LidarSpec, P: np.ndarray, seed: int, prms: list) -> ScanBatch:
        """One launch: :func:`scan_kernel` with ``per_pose`` (see :meth:`RaycasterBase._cast_per_pose`)."""
        out = self._scan(spec, _post.poses_array(P, self.device), len(P), prms)
        wp.synchronize_device(self.device)
        return out.to_scan_batch(spec, P, seed)

    def trace(self, origins: np.ndarray, dirs: np.ndarray, max_t: float) -> tuple[np.ndarray, np.ndarray]:
        M = len(origins)
        o = wp.array(origins, dtype=wp.vec3, device=self.device)
        d = wp.array(dirs, dtype=wp.vec3, device=self.device)
        t = wp.empty(M, dtype=wp.float32, device=self.device)
        f = wp.empty(M, dtype=wp.int32, device=self.device)
        self._launch(rays_kernel, M, lambda s: [self.mesh.id, s, float(min(max_t, FLOAT32_MAX)), o, d, t, f])
        return t.numpy(), f.numpy()

    def closest_point(self, points, max_dist: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
        x = np.ascontiguousarray(np.asarray(points, np.float64).reshape(-1, 3), np.float32)
        M = len(x)
        if M == 0 or self.mesh is None:
            return np.full(M, np.inf, np.float32), np.full(M, -1, np.int32)
        xa = wp.array(x, dtype=wp.vec3, device=self.device)
        dist = wp.empty(M, dtype=wp.float32, device=self.device)
        face = wp.empty(M, dtype=wp.int32, device=self.device)
        md = float(min(max_dist, FLOAT32_MAX))
        self._launch(closest_kernel, M, lambda s: [self.mesh.id, s, md, xa, dist, face])
        return dist.numpy(), face.numpy()



def _empty_faces(device) -> FaceData:
    return _post.face_data(np.zeros((1, 4), np.float32), np.zeros(1, np.uint16), np.zeros(1, np.uint32), device)
