"""Embree ray casting on the CPU (through ``embreex``), with the same interface and outputs as
:class:`sim.backends.warp_raycast.WarpRaycaster`.

embreex releases the GIL while it traces a batch (measured: two threads tracing halves of a scan
run 1.7-1.9x faster than one, at 1.9 CPU-seconds per second), and Warp releases it while a CPU
kernel runs. So a cast cuts its rays into pose-aligned chunks of ``chunk_rays`` and a thread pool
runs, per chunk (an azimuth sector of one pose, see :func:`sim.backends._post.sector_chunks`):
world rays (Warp kernel), trace (Embree's coherent 8-ray packets, :mod:`sim.backends._embree_packets`,
else embreex's one-ray loop), post-processing (the shared
:func:`sim.backends._post.finish_hit`, through :data:`~sim.backends._post.finish_records_kernel`:
packed face records and the world directions of the first kernel reused). Large ``cast_rays`` batches are split the same way.
Results do not depend on the thread count or the chunking. (Chunks much smaller than ~16k rays
lose parallel efficiency to the per-call work embreex does with the GIL held.) A cast with fewer
chunks than threads (one pose of <= ``chunk_rays`` rays: a streamed frame with its own noise
spec) is cut into one sector per thread; a scenario's chunk of frames whose specs differ in
their noise alone is one batch (:meth:`~sim.backends.RaycasterBase.cast_frames`: each pose
finished with its own noise parameters and key). The trace hands embreex the chunk's slice of the ``t``
buffer as ``dists``, which embreex writes in place; only its face ids are copied.

What embreex (4.4) offers and does not (so the scans' trace goes around it, see _embree_packets): ``EmbreeScene.run`` loops ``rtcIntersect1`` over the
rays with the GIL released; no packet/stream queries (``rtcIntersect4/8/16/1M``), no output
arrays of the caller's (``output=1`` allocates u, v, Ng, primID, geomID per call), no build
quality; ``robust=False`` traces ~14 % faster but moves the hit distance of ~7 % of the town's
returns by an ulp or more (and 0.001 % of rays hit another face), so the default (robust) stays.

embreex exposes no geometry update, so :meth:`set_instance_pose` marks the BVH stale and the next
query rebuilds it: a full rebuild, not a refit (~0.3 s for the 374k-triangle town here).
"""
from __future__ import annotations

import math
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import warp as wp
from embreex import rtcore_scene as rtcs  # noqa: F401  (without embreex this module fails to import)

from ..scan import ScanBatch
from ..scene import Scene
from ..sensors.spec import LidarSpec
from . import _embree_fast, _embree_packets, _post, usable_cpus
from ._common import FLOAT32_MAX, PreparedGeometry, RaycasterBase, check_poses


class _RayBuffer:
    """World origins / unit dirs (cap, 3) float32 and hits t (cap,) float32, face (cap,) int32,
    with zero-copy Warp views (reused between casts)."""

    def __init__(self, cap: int):
        self.cap = cap
        self.o = np.empty((cap, 3), np.float32)
        self.d = np.empty((cap, 3), np.float32)
        self.t = np.empty(cap, np.float32)
        self.face = np.empty(cap, np.int32)
        self.wo = wp.array(self.o, dtype=wp.vec3, device="cpu", copy=False)
        self.wd = wp.array(self.d, dtype=wp.vec3, device="cpu", copy=False)
        self.wt = wp.array(self.t, dtype=wp.float32, device="cpu", copy=False)
        self.wf = wp.array(self.face, dtype=wp.int32, device="cpu", copy=False)


class EmbreeRaycaster(RaycasterBase):
    """Ray caster on an Embree BVH (CPU only).

    scene: read once (``scene.world_mesh()``); threads: pool size for large casts and
    ``cast_rays`` batches (default: the usable CPU count; 1 = everything on the calling thread);
    chunk_rays: rays per work chunk (a chunk never spans two poses); min_parallel_rays: smaller
    batches run on the calling thread; packets: trace scans in Embree's 8-ray packets where
    available (False: embreex's one-ray loop; see :mod:`sim.backends._embree_packets`).
    """

    backend = "embree"
    device = "cpu"

    def __init__(self, scene: Scene, threads: int | None = None, chunk_rays: int = 65536,
                 min_parallel_rays: int = 65536, prepared: PreparedGeometry | None = None,
                 packets: bool = True):
        super().__init__(scene, prepared)
        self.threads = max(1, usable_cpus()) if threads is None else max(1, int(threads))
        self.chunk_rays = max(1024, int(chunk_rays))
        self.min_parallel_rays = int(min_parallel_rays)
        self._lock = threading.RLock()
        self._stats_lock = threading.Lock()
        self._pool: ThreadPoolExecutor | None = None
        self._escene = None
        self._packets: _embree_packets.PacketTracer | None = None  # rtcIntersect8 on _escene (or None)
        self._packets_for = None  # the embreex scene _packets was made for
        self._use_packets = bool(packets)  # False: scans traced by embreex's one-ray loop
        self._version = 0
        self._built_version = -1
        self._buf: _RayBuffer | None = None
        self._wmesh = None  # Warp mesh for closest_point, built on first use
        self._wmesh_version = -1
        self.last_stats: dict = {}  # the last cast's timings (s): prep / trace / finish summed over chunks, wall
        _post.init_warp()
        self._cpu = wp.get_device("cpu")
        # zero-copy Warp views of this caster's arrays (the post step and closest_point read them)
        self._points = wp.array(self.vertices, dtype=wp.vec3, device=self._cpu, copy=False)
        self._indices = wp.array(self.faces.reshape(-1), dtype=wp.int32, device=self._cpu, copy=False)
        # packed per-face records for the post step (refreshed by _geometry_changed)
        self._rec, self._recs = _post.face_records(self.face_normal_refl, self.face_layer, self.face_instance)
        if prepared is not None and prepared.world is self.world and prepared.vertices is self.vertices:
            self._escene = prepared.escene  # built ahead from these very arrays (prepare_geometry)
            self._built_version = self._version
        self._build()

    # -- BVH ---------------------------------------------------------------------------
    def _build(self) -> None:
        with self._lock:
            if self._built_version == self._version:
                return
            # built now (through ctypes: the GIL is released meanwhile), not inside the first cast
            self._escene = _embree_fast.build_scene(self.vertices, self.faces)
            self._built_version = self._version

    def _packet_tracer(self) -> _embree_packets.PacketTracer | None:
        """The packet tracer of the current BVH (made and probed once per built scene; caller
        holds the lock and has built it)."""
        if self._packets_for is not self._escene:
            self._packets = _embree_packets.packet_tracer(self._escene) if self._use_packets else None
            self._packets_for = self._escene
        return self._packets

    def set_instance_pose(self, instance_id: int, pose: np.ndarray) -> None:
        with self._lock:
            super().set_instance_pose(instance_id, pose)

    def _geometry_changed(self, v0: int, v1: int, f0: int, f1: int) -> None:
        self._rec["nr"][f0:f1] = self.face_normal_refl[f0:f1]
        self._version += 1  # rebuilt lazily by the next query

    def _thread_pool(self) -> ThreadPoolExecutor | None:
        if self._pool is None and self.threads > 1:
            self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="simgen-embree")
        return self._pool

    def _buffer(self, n: int) -> _RayBuffer:
        if self._buf is None or self._buf.cap < n:
            self._buf = _RayBuffer(max(n, 1024))
        return self._buf

    # -- queries ---------------------------------------------------------------------------
    def trace(self, origins: np.ndarray, dirs: np.ndarray, max_t: float) -> tuple[np.ndarray, np.ndarray]:
        """Closest hits of float32 world rays (unit dirs) to ``max_t`` m: ``(t, face)``, -1 = none.
        Batches of at least ``min_parallel_rays`` are split over the thread pool."""
        n = len(origins)
        origins = np.ascontiguousarray(origins, np.float32)
        dirs = np.ascontiguousarray(dirs, np.float32)
        with self._lock:
            self._build()
            pool = self._thread_pool() if n >= self.min_parallel_rays else None
            if pool is None:
                return self._trace_built(origins, dirs, max_t)
            t = np.empty(n, np.float32)
            face = np.empty(n, np.int32)

            def work(piece: tuple[int, int]) -> None:
                s, c = piece
                t[s:s + c], face[s:s + c] = self._trace_built(origins[s:s + c], dirs[s:s + c], max_t)

            list(pool.map(work, _post.chunks(n, math.ceil(n / self.chunk_rays))))
            return t, face

    def _trace_built(self, origins: np.ndarray, dirs: np.ndarray, max_t: float) -> tuple[np.ndarray, np.ndarray]:
        """Trace contiguous float32 rays on the current BVH (no lock: the caller built it)."""
        n = len(origins)
        if self._escene is None or n == 0:
            return np.full(n, -1.0, np.float32), np.full(n, -1, np.int32)
        r = self._escene.run(origins, dirs, dists=float(min(max_t, FLOAT32_MAX)), output=1)
        face = np.ascontiguousarray(r["primID"], np.int32)
        t = np.where(face >= 0, r["tfar"], np.float32(-1.0)).astype(np.float32)
        return t, face

    def _trace_into(self, buf: _RayBuffer, s: int, n: int, max_t: float, w: int = 0,
                    packets: _embree_packets.PacketTracer | None = None) -> None:
        """Trace ``buf``'s rays ``s .. s + n`` into ``buf.face`` (-1 = none) and ``buf.t`` (misses
        keep ``max_t``; the post step reads a miss from ``face < 0``). With ``packets``: a chunk of
        ``w`` columns listed row by row, traced in 8-ray packets. Else embreex writes the hit
        distances into the ``dists`` array it is given, so only the face ids are copied."""
        if self._escene is None:
            buf.t[s:s + n], buf.face[s:s + n] = -1.0, -1
            return
        t = buf.t[s:s + n]
        t.fill(min(max_t, FLOAT32_MAX))
        if packets is not None:
            packets.trace(buf.o, buf.d, buf.t, buf.face, s, n, w, min(max_t, FLOAT32_MAX))
            return
        buf.face[s:s + n] = self._escene.run(buf.o[s:s + n], buf.d[s:s + n], dists=t, output=1)["primID"]

    def cast(self, spec: LidarSpec, poses, seed: int = 0, pose_offset: int = 0) -> ScanBatch:
        P = check_poses(poses)
        return self._cast_per_pose(spec, P, seed, [_post.scan_params(spec, seed, pose_offset)] * len(P))

    def _cast_per_pose(self, spec: LidarSpec, P: np.ndarray, seed: int, prms: list) -> ScanBatch:
        """The scans of ``spec``'s rays from poses ``P``, pose ``p`` finished with ``prms[p]``
        (its :class:`~sim.backends._post.ScanParams`: range limits, noise model and key); a
        scenario's chunk of frames is one batch of chunks over the thread pool (results do not
        depend on the chunking)."""
        R = spec.n_rays
        total = len(P) * R
        cpu = self._cpu
        with self._lock:
            self._build()
            t_start = time.perf_counter()
            out = _post.ScanArrays.empty(total, cpu)
            pat = _post.pattern(spec, cpu)
            Pw = _post.poses_array(P, cpu)
            max_t = _post.max_ray_t(spec)
            buf = self._buffer(total)
            pool = self._thread_pool() if total >= self.min_parallel_rays else None
            chunk = self.chunk_rays
            if pool is not None and len(P) * -(-R // chunk) < self.threads:  # e.g. one pose, one chunk:
                chunk = max(1024, -(-R // max(1, self.threads // len(P))))  # cut it so every thread has work
            order, sectors = _post.sector_chunks(spec, chunk, cpu)
            packets = self._packet_tracer()
            H = spec.shape[0]
            parts = [(p, k0, n) for p in range(len(P)) for k0, n in sectors]
            stats = {"prep_s": 0.0, "trace_s": 0.0, "finish_s": 0.0, "chunks": len(parts), "packets": packets is not None,
                     "threads": self.threads if pool is not None else 1}

            def work(part: tuple[int, int, int]) -> None:
                p, k0, n = part  # pose, first position in the tracing order, count
                s = p * R + k0  # this chunk's slice of the ray buffers
                t0 = time.perf_counter()
                wp.launch(_post.world_rays_kernel, dim=n, device=cpu,
                          inputs=[p, k0, Pw, pat.origins, pat.directions, order, buf.wo[s:s + n], buf.wd[s:s + n]])
                t1 = time.perf_counter()
                self._trace_into(buf, s, n, max_t, n // H, packets)
                t2 = time.perf_counter()
                wp.launch(_post.finish_records_kernel, dim=n, device=cpu,
                          inputs=[p, k0, pat.origins, pat.directions, order, buf.wt[s:s + n],
                                  buf.wf[s:s + n], buf.wd[s:s + n], self._recs, prms[p], out.struct])
                t3 = time.perf_counter()
                with self._stats_lock:
                    stats["prep_s"] += t1 - t0
                    stats["trace_s"] += t2 - t1
                    stats["finish_s"] += t3 - t2

            if pool is None:
                for part in parts:
                    work(part)
            else:
                list(pool.map(work, parts))
            stats["wall_s"] = time.perf_counter() - t_start
            self.last_stats = stats
        return out.to_scan_batch(spec, P, seed)

    def _point_mesh(self) -> None:
        """The Warp CPU mesh (BVH) of :meth:`closest_point`: built on first use, refit after a
        geometry change (caller holds the lock)."""
        if self._wmesh is None:
            self._wmesh = wp.Mesh(points=self._points, indices=self._indices)
        elif self._wmesh_version != self._version:
            self._wmesh.refit()
        self._wmesh_version = self._version

    def prepare_point_queries(self) -> None:
        """Build the Warp mesh of :meth:`closest_point` now (~0.2 CPU s for the town; Warp
        releases the GIL while it builds), not inside the first query."""
        if self.n_faces:
            with self._lock:
                self._point_mesh()

    def closest_point(self, points, max_dist: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
        """Point-to-mesh distance via a Warp CPU BVH over the same vertices (embreex has no
        point query); see :meth:`RaycasterBase.closest_point`."""
        from ._post import closest_kernel

        x = np.ascontiguousarray(np.asarray(points, np.float64).reshape(-1, 3), np.float32)
        M = len(x)
        if M == 0 or self.n_faces == 0:
            return np.full(M, np.inf, np.float32), np.full(M, -1, np.int32)
        with self._lock:
            self._point_mesh()
            dist = wp.empty(M, dtype=wp.float32, device=self._cpu)
            face = wp.empty(M, dtype=wp.int32, device=self._cpu)
            wp.launch(closest_kernel, dim=M, device=self._cpu,
                      inputs=[self._wmesh.id, 0, float(min(max_dist, FLOAT32_MAX)),
                              wp.array(x, dtype=wp.vec3, device=self._cpu), dist, face])
        return dist.numpy(), face.numpy()
