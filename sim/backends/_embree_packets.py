"""Embree's coherent 8-ray packet queries (``rtcIntersect8``) for LiDAR scans, called from a Warp
CPU kernel instead of embreex's one-ray-per-call loop.

embreex (4.4) exposes only ``rtcIntersect1`` in a Cython loop. The ``libembree4`` it loads also
exports the packet queries; called per 16 rays through ctypes they cost more than they save (the
call overhead), so here one Warp CPU kernel (compiled by Warp's own clang, one launch per chunk,
the GIL released) loops over the packets and calls ``rtcIntersect8`` through its address
(``wp.func_native``: a C++ snippet). With ``RTC_RAY_QUERY_FLAG_COHERENT`` Embree traverses the
BVH once per packet (frustum traversal): ~2.8x less CPU than ``rtcIntersect1`` on the town's
OS1-128 scans, measured in ``tests/benchmarks/bench_raycast.py``.

Same hits, one caveat. Every ray hits or misses as with ``rtcIntersect1`` and, on the same face,
at the same distance bit for bit (the same robust triangle test); only where two faces are hit at
the same distance (coplanar overlapping faces, z-fighting, rays through a shared edge) can the
packet traversal report the other face, at that face's own distance (an ulp or so away): ~5-70
of the town's 262,144 rays per scan, mostly another instance id. So the packets of a
scan are fixed by the scan itself, not by threads or chunks: packet = 8 neighbouring columns
``8g .. 8g + 7`` of one row, and every chunk is an azimuth sector whose column bounds are
multiples of 8 (:func:`sim.backends._post.sector_chunks`). Results therefore do not depend on
the thread count or chunk size.

:func:`packet_tracer` checks, once per Embree scene, that the packet path gives the one-ray path's
distances on a probe of rays (a guard against another Embree's struct layouts or a CPU without the
8-wide kernels) and returns None, the caller keeping embreex's loop, when it does not.
``SIMGEN_EMBREE_PACKETS=0`` (or ``off``; :func:`sim.backends._embree_fast.packets_enabled`) turns the packet path off.
"""
from __future__ import annotations

import ctypes

import numpy as np
import warp as wp

from . import _embree_fast

WIDTH = 8  # rays per packet (rtcIntersect8)

# RTCRayHit8 (embree4/rtcore_ray.h): SoA ray (org, tnear, dir, time, tfar, mask, id, flags) then
# hit (Ng, u, v, primID, geomID, instID[levels] (+ instPrimID)); the hit tail is over-allocated.
# RTCIntersectArguments (embree4/rtcore_scene.h): flags, feature_mask, context, filter, intersect,
# [minWidthDistanceFactor]; NULL context = Embree's default one, as rtcInitIntersectArguments gives.
_SNIPPET = r"""
struct SimgenRayHit8 {
  float ox[8], oy[8], oz[8], tnear[8], dx[8], dy[8], dz[8], time[8], tfar[8];
  unsigned int mask[8], id[8], flags[8];
  float ngx[8], ngy[8], ngz[8], u[8], v[8];
  unsigned int primID[8], geomID[8], tail[64][8];
};
struct SimgenArgs { unsigned int flags; unsigned int feature_mask; void* context; void* filter;
                    void* intersect; float min_width; float pad[15]; };
typedef void (*simgen_isect8_t)(const int*, void*, void*, void*);
alignas(64) SimgenRayHit8 r;
alignas(64) int valid[8];
SimgenArgs a;
a.flags = 65536u;  /* RTC_RAY_QUERY_FLAG_COHERENT = 1 << 16 */
a.feature_mask = 0xFFFFFFFFu; a.context = nullptr; a.filter = nullptr;
a.intersect = nullptr; a.min_width = 0.0f;
for (int j = 0; j < 15; ++j) a.pad[j] = 0.0f;
const float* O = (const float*)o_ptr;
const float* D = (const float*)d_ptr;
float* T = (float*)t_ptr;
int* F = (int*)f_ptr;
const int row = pk / ppr;
const int c0 = (pk - row * ppr) * 8;
const int cnt = (w - c0) < 8 ? (w - c0) : 8;
const long long base = (long long)s + (long long)row * w + c0;
for (int j = 0; j < 8; ++j) {
  if (j < cnt) {
    const long long i = base + j;
    valid[j] = -1;
    r.ox[j] = O[3 * i]; r.oy[j] = O[3 * i + 1]; r.oz[j] = O[3 * i + 2];
    r.dx[j] = D[3 * i]; r.dy[j] = D[3 * i + 1]; r.dz[j] = D[3 * i + 2];
  } else {
    valid[j] = 0;
    r.ox[j] = 0.0f; r.oy[j] = 0.0f; r.oz[j] = 0.0f; r.dx[j] = 0.0f; r.dy[j] = 0.0f; r.dz[j] = 1.0f;
  }
  r.tnear[j] = 0.0f; r.time[j] = 0.0f; r.tfar[j] = tmax;
  r.mask[j] = 0xFFFFFFFFu; r.id[j] = 0u; r.flags[j] = 0u;
  r.primID[j] = 0xFFFFFFFFu; r.geomID[j] = 0xFFFFFFFFu; r.tail[0][j] = 0xFFFFFFFFu;
}
// Embree's coherent traversal misses hits in packets holding a direction component below its
// reciprocal clamp (1e-18: the clamped reciprocal loses the sign, e.g. a beam exactly along an
// axis after a 90-degree yaw); such packets are traced without the coherent flag, which gives
// rtcIntersect1's hits exactly.
for (int j = 0; j < cnt; ++j) {
  if ((r.dx[j] < 1e-18f && r.dx[j] > -1e-18f) || (r.dy[j] < 1e-18f && r.dy[j] > -1e-18f) ||
      (r.dz[j] < 1e-18f && r.dz[j] > -1e-18f)) a.flags = 0u;
}
((simgen_isect8_t)fn)(valid, (void*)scene, (void*)&r, (void*)&a);
for (int j = 0; j < cnt; ++j) {
  const long long i = base + j;
  T[i] = r.tfar[j];
  F[i] = r.geomID[j] == 0xFFFFFFFFu ? -1 : (int)r.primID[j];
}
"""


@wp.func_native(_SNIPPET)
def _trace_packet(fn: wp.uint64, scene: wp.uint64, o_ptr: wp.uint64, d_ptr: wp.uint64, t_ptr: wp.uint64,
                  f_ptr: wp.uint64, s: int, w: int, ppr: int, pk: int, tmax: float):
    ...


@wp.kernel
def _trace_packets_kernel(fn: wp.uint64, scene: wp.uint64, o_ptr: wp.uint64, d_ptr: wp.uint64, t_ptr: wp.uint64,
                          f_ptr: wp.uint64, s: int, w: int, ppr: int, tmax: float):
    """Packet ``tid`` of a chunk of ``w`` columns listed row by row from buffer position ``s``:
    rays ``s + row * w + 8g ..`` (row = tid // ppr, g = tid % ppr), hit distance and face id."""
    pk = wp.tid()
    _trace_packet(fn, scene, o_ptr, d_ptr, t_ptr, f_ptr, s, w, ppr, pk, tmax)


def _intersect8() -> int | None:
    """The address of ``rtcIntersect8`` in the Embree library embreex loaded (None if absent)."""
    lib = _embree_fast._library()
    fn = getattr(lib, "rtcIntersect8", None) if lib is not None else None
    return ctypes.cast(fn, ctypes.c_void_p).value if fn is not None else None


class PacketTracer:
    """Traces chunks of a scan's ray buffer with ``rtcIntersect8`` on one committed Embree scene
    (``handle``: its ``RTCScene``; the embreex object that owns it must outlive this)."""

    def __init__(self, fn: int, handle: int):
        self.fn = int(fn)
        self.handle = int(handle)

    def trace(self, o: np.ndarray, d: np.ndarray, t: np.ndarray, face: np.ndarray, s: int, n: int, w: int,
              max_t: float) -> None:
        """Rays ``s .. s + n`` of the (cap, 3) float32 buffers ``o`` / ``d`` (a chunk of ``w``
        columns, ``n / w`` rows listed row by row) into ``t`` (misses keep ``max_t``) and ``face``
        (-1 = none)."""
        if n == 0:
            return
        if n % w:
            raise ValueError(f"chunk of {n} rays is not whole rows of {w} columns")
        ppr = -(-w // WIDTH)
        wp.launch(_trace_packets_kernel, dim=(n // w) * ppr, device="cpu",
                  inputs=[self.fn, self.handle, o.ctypes.data, d.ctypes.data, t.ctypes.data, face.ctypes.data,
                          int(s), int(w), int(ppr), float(max_t)])


def _probe_ok(tracer: PacketTracer, escene, max_t: float = 1.0e4) -> bool:
    """True when packets give embreex's hits/misses and, on the same face, its distances bit for
    bit, on a fan of 512 rays from the centre of the scene's bounds (16 rows x 32 columns)."""
    bounds = _embree_fast.scene_bounds(tracer.handle)
    if bounds is None:
        return False
    lo, hi = bounds
    c = (lo + hi) / 2.0
    el = np.linspace(-0.6, 0.6, 16)
    az = np.linspace(-np.pi, np.pi, 32, endpoint=False)
    E, A = np.meshgrid(el, az, indexing="ij")
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.repeat(c[None].astype(np.float32), len(d), 0)
    t1 = np.full(len(d), max_t, np.float32)
    f1 = np.ascontiguousarray(escene.run(o, d, dists=t1, output=1)["primID"], np.int32)
    t8 = np.full(len(d), max_t, np.float32)
    f8 = np.empty(len(d), np.int32)
    tracer.trace(o, d, t8, f8, 0, len(d), 32, max_t)
    same = f1 == f8  # a tie (two faces at one distance) may report the other face: not a failure
    return bool(np.array_equal(f1 >= 0, f8 >= 0) and np.array_equal(t1[same].view(np.uint32), t8[same].view(np.uint32))
                and same.sum() >= len(same) - 8)


def packet_tracer(escene) -> PacketTracer | None:
    """A :class:`PacketTracer` for the committed embreex scene ``escene``, or None (packets off,
    ``rtcIntersect8`` or the scene handle not found, or the probe disagreeing with embreex)."""
    if escene is None or not _embree_fast.packets_enabled():
        return None
    fn = _intersect8()
    handle = _embree_fast.committed_handle(escene)
    if fn is None or handle is None:
        return None
    tracer = PacketTracer(fn, handle)
    try:
        ok = _probe_ok(tracer, escene)
    except Exception:  # e.g. Warp cannot compile the snippet here
        ok = False
    return tracer if ok else None
