"""The one post-processing step every ray-casting backend shares: ranges, points, normals,
intensity, labels and seeded noise, written as a Warp function run on the device of the results.

Backends differ only in how they find the closest hit ``(t, face)`` of a world-frame ray. From
there on, :func:`finish_ray` turns a hit into the exported values; the Warp backend calls it inline
in its fused scan kernel, the Embree backend runs :data:`finish_kernel` on the CPU over the hits
Embree found. Same code, so a ray with the same hit gets the same outputs (bit-identical on the
CPU), and the noise is keyed only by ``(seed, pose index, ray index)``: independent of how rays are
chunked, ordered, threaded or which backend traced them.

Conventions (see :mod:`sim.sensors.spec` and :class:`sim.scan.ScanBatch`):

* ``ray_o``/``ray_d``: per-ray beam origin (m) and unit direction in the *sensor* frame, the
  flattened ``LidarSpec.ray_pattern()`` (index ``r = row * W + col``).
* ``poses``: world_from_sensor (4x4) per scan; flat output index ``i = p * n_rays + r``.
* ``t``: distance (m) from the beam origin to the hit along the unit ray, ``< 0`` = no hit;
  ``range = beam_origin_offset_m + t`` (the Ouster convention).
* A return is kept if ``min_range <= range <= max_range``; its point is
  ``ray_o + (range - n) * ray_d`` in the sensor frame (with noise: the noisy range, so the point
  stays on the beam), its normal the unit world-frame face normal flipped to face the sensor.
* Intensity: ``I = clip(reflectivity[face] * |cos(incidence)| * exp(-2 * attenuation_per_m * range), 0, 1)``
  with the noise-free range.
* Noise (:class:`sim.sensors.spec.NoiseModel`), only when enabled: per ray one Gaussian draw
  ``g`` and one uniform ``u`` from Warp's PCG stream ``rand_init(randu(rand_init(seed, pose)), ray)``
  (pose = ``pose_offset`` + index in the batch, ray = ``row * W + col``).
  The return is dropped when ``u < p_dropout(range, I)``; otherwise ``range += sigma(range,
  incidence) * g`` (noise-free range; see :class:`~sim.sensors.spec.NoiseModel`) and it
  is dropped if the noisy range leaves ``[max(min_range, n), max_range]``. Dropped rays read as no
  return (all outputs 0 / False).

Warp is imported by this module and the two backend modules (the Embree backend runs this step
with Warp on the CPU); :mod:`sim.backends` loads them only when a caster is made, so ``import sim``
never imports Warp.
"""
from __future__ import annotations

import ctypes
import os
import threading
from dataclasses import dataclass

import numpy as np

import warp as wp

from ..scan import ScanBatch
from ..sensors.spec import LidarSpec

wp.config.log_level = wp.LOG_WARNING
wp.set_module_options({"enable_backward": False})

_init_lock = threading.Lock()


def init_warp() -> None:
    """Initialise Warp quietly (once). On a machine without a CUDA driver Warp's native library
    prints a warning on the C-level stderr; we silence exactly that call."""
    with _init_lock:
        if getattr(init_warp, "_done", False):
            return
        try:
            ctypes.CDLL("libcuda.so.1")
            have_driver = True
        except OSError:
            have_driver = os.name != "posix"
        if have_driver:
            wp.init()
        else:
            fd = os.dup(2)
            try:
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, 2)
                os.close(devnull)
                wp.init()
            finally:
                os.dup2(fd, 2)
                os.close(fd)
        init_warp._done = True


def default_device() -> str:
    """``"cuda"`` if Warp sees a GPU, else ``"cpu"``."""
    init_warp()
    return "cuda" if wp.is_cuda_available() else "cpu"


# -- device-side data --------------------------------------------------------------------------
@wp.struct
class FaceData:
    """Per-face tables the post step reads: ``normal_refl`` (F,) vec4 = unit world-frame face
    normal from the winding (x, y, z) and LiDAR reflectivity in [0, 1] (w); layer id; instance id."""

    normal_refl: wp.array(dtype=wp.vec4)
    layer: wp.array(dtype=wp.uint16)
    instance: wp.array(dtype=wp.uint32)


@wp.struct
class FaceRec:
    """One face's post-processing inputs packed together (24 bytes, one cache line): the
    :class:`FaceData` columns of a face side by side, so a hit reads one record, not three
    scattered arrays (the CPU post step is bound by these random reads)."""

    nr: wp.vec4
    layer: wp.uint32
    instance: wp.uint32


@wp.struct
class ScanParams:
    """Per-cast scalars (metres, 1/m). ``noise`` is 0 or 1; ``pose_offset`` is added to the pose
    index of the batch to key the noise (so a batch split in pieces reproduces the whole)."""

    n_rays: wp.int32
    beam_offset: wp.float32
    min_range: wp.float32
    max_range: wp.float32
    attenuation: wp.float32
    noise: wp.int32
    range_sigma: wp.float32
    dropout_base: wp.float32
    dropout_range: wp.float32
    dropout_low_intensity: wp.float32
    sigma_per_m: wp.float32
    sigma_footprint: wp.float32
    detection_range: wp.float32
    detection_steepness: wp.float32
    seed: wp.int32
    pose_offset: wp.int32


@wp.struct
class ScanOut:
    """Flat (N * n_rays) outputs, index ``p * n_rays + r``; see :class:`sim.scan.ScanBatch`."""

    range: wp.array(dtype=wp.float32)
    points: wp.array(dtype=wp.vec3)
    normal: wp.array(dtype=wp.vec3)
    intensity: wp.array(dtype=wp.float32)
    label: wp.array(dtype=wp.uint16)
    instance: wp.array(dtype=wp.uint32)
    hit: wp.array(dtype=wp.bool)


@wp.func
def write_no_return(i: int, out: ScanOut):
    out.range[i] = 0.0
    out.points[i] = wp.vec3(0.0, 0.0, 0.0)
    out.normal[i] = wp.vec3(0.0, 0.0, 0.0)
    out.intensity[i] = 0.0
    out.label[i] = wp.uint16(0)
    out.instance[i] = wp.uint32(0)
    out.hit[i] = False


@wp.func
def finish_ray(
    i: int,
    p: int,
    r: int,
    t: float,
    face: int,
    d_world: wp.vec3,
    ray_o: wp.array(dtype=wp.vec3),
    ray_d: wp.array(dtype=wp.vec3),
    faces: FaceData,
    prm: ScanParams,
    out: ScanOut,
):
    """Write output ``i`` for ray ``r`` of pose ``p`` whose closest hit is ``(t, face)``
    (``t < 0`` = none); ``d_world`` is the unit ray direction in the world frame."""
    rng = prm.beam_offset + t
    if t < 0.0 or face < 0 or rng < prm.min_range or rng > prm.max_range:
        write_no_return(i, out)
        return
    finish_hit(i, p, r, rng, faces.normal_refl[face], faces.layer[face], faces.instance[face], d_world,
               ray_o, ray_d, prm, out)


@wp.func
def finish_hit(
    i: int,
    p: int,
    r: int,
    rng: float,
    nr: wp.vec4,
    layer: wp.uint16,
    instance: wp.uint32,
    d_world: wp.vec3,
    ray_o: wp.array(dtype=wp.vec3),
    ray_d: wp.array(dtype=wp.vec3),
    prm: ScanParams,
    out: ScanOut,
):
    """The rest of :func:`finish_ray` for a return at range ``rng`` (within the limits) on a
    face with normal + reflectivity ``nr`` and ids ``layer`` / ``instance``."""
    n = wp.vec3(nr[0], nr[1], nr[2])
    c = wp.dot(n, d_world)
    if c > 0.0:
        n = -n
    cos_inc = wp.min(wp.abs(c), 1.0)
    intensity = wp.clamp(nr[3] * cos_inc * wp.exp(-2.0 * prm.attenuation * rng), 0.0, 1.0)
    if prm.noise != 0:
        state = wp.rand_init(prm.seed, prm.pose_offset + p)
        state = wp.rand_init(int(wp.randu(state)), r)
        g = wp.randn(state)
        u = wp.randf(state)
        q = rng / prm.max_range
        lo = 1.0 - intensity
        p_det = float(0.0)
        if prm.detection_range > 0.0:
            s = intensity * prm.detection_range * prm.detection_range / (rng * rng)
            p_det = 1.0 / (1.0 + wp.pow(s, prm.detection_steepness))
        p_drop = wp.clamp(prm.dropout_base + prm.dropout_range * q * q + prm.dropout_low_intensity * lo * lo * lo * lo
                          + p_det, 0.0, 1.0)
        sigma = float(prm.range_sigma)
        if prm.sigma_per_m > 0.0 or prm.sigma_footprint > 0.0:
            tan_inc = wp.min(wp.sqrt(wp.max(1.0 - cos_inc * cos_inc, 0.0)) / wp.max(cos_inc, 1.0e-6), 10.0)
            a = prm.sigma_per_m * rng
            b = prm.sigma_footprint * rng * tan_inc
            sigma = wp.sqrt(prm.range_sigma * prm.range_sigma + a * a + b * b)
        rng = rng + sigma * g
        if u < p_drop or rng < wp.max(prm.min_range, prm.beam_offset) or rng > prm.max_range:
            write_no_return(i, out)
            return
    out.range[i] = rng
    out.points[i] = ray_o[r] + (rng - prm.beam_offset) * ray_d[r]
    out.normal[i] = n
    out.intensity[i] = intensity
    out.label[i] = layer
    out.instance[i] = instance
    out.hit[i] = True


@wp.kernel
def world_rays_kernel(
    p: int,
    k0: int,
    poses: wp.array(dtype=wp.mat44),
    ray_o: wp.array(dtype=wp.vec3),
    ray_d: wp.array(dtype=wp.vec3),
    order: wp.array(dtype=wp.int32),
    out_o: wp.array(dtype=wp.vec3),
    out_d: wp.array(dtype=wp.vec3),
):
    """World-frame origin / unit direction of ray ``order[k0 + tid]`` of pose ``p`` (written at
    ``tid``). ``order`` is the tracing order of a scan's rays (see :class:`Pattern`)."""
    k = wp.tid()
    r = order[k0 + k]
    T = poses[p]
    out_o[k] = wp.transform_point(T, ray_o[r])
    out_d[k] = wp.normalize(wp.transform_vector(T, ray_d[r]))


@wp.kernel
def finish_kernel(
    p: int,
    k0: int,
    poses: wp.array(dtype=wp.mat44),
    ray_o: wp.array(dtype=wp.vec3),
    ray_d: wp.array(dtype=wp.vec3),
    order: wp.array(dtype=wp.int32),
    hit_t: wp.array(dtype=wp.float32),
    hit_face: wp.array(dtype=wp.int32),
    faces: FaceData,
    prm: ScanParams,
    out: ScanOut,
):
    """:func:`finish_ray` for rays ``order[k0 + tid]`` of pose ``p`` whose hits were found
    elsewhere; ``hit_t``/``hit_face`` are indexed by ``tid``, outputs by ``p * n_rays + ray``.
    (A launch covers part of one pose: no integer division per ray.)"""
    k = wp.tid()
    r = order[k0 + k]
    d_world = wp.normalize(wp.transform_vector(poses[p], ray_d[r]))
    finish_ray(p * prm.n_rays + r, p, r, hit_t[k], hit_face[k], d_world, ray_o, ray_d, faces, prm, out)


@wp.kernel
def finish_records_kernel(
    p: int,
    k0: int,
    ray_o: wp.array(dtype=wp.vec3),
    ray_d: wp.array(dtype=wp.vec3),
    order: wp.array(dtype=wp.int32),
    hit_t: wp.array(dtype=wp.float32),
    hit_face: wp.array(dtype=wp.int32),
    d_world: wp.array(dtype=wp.vec3),
    recs: wp.array(dtype=FaceRec),
    prm: ScanParams,
    out: ScanOut,
):
    """:data:`finish_kernel` with packed face records and the world directions that
    :data:`world_rays_kernel` already wrote (``d_world``, indexed like ``hit_t``) instead of
    recomputing them: the same expressions on the same inputs, so the same bits."""
    k = wp.tid()
    r = order[k0 + k]
    i = p * prm.n_rays + r
    t = hit_t[k]
    face = hit_face[k]
    rng = prm.beam_offset + t
    if t < 0.0 or face < 0 or rng < prm.min_range or rng > prm.max_range:
        write_no_return(i, out)
        return
    fr = recs[face]
    finish_hit(i, p, r, rng, fr.nr, wp.uint16(fr.layer), fr.instance, d_world[k], ray_o, ray_d, prm, out)


# -- host-side helpers -------------------------------------------------------------------------
def _as_i32(v: int) -> int:
    v = int(v) & 0xFFFFFFFF
    return v - (1 << 32) if v >= 1 << 31 else v


def scan_params(spec: LidarSpec, seed: int, pose_offset: int = 0) -> ScanParams:
    """The :class:`ScanParams` of one cast; ``seed`` is taken modulo 2**32."""
    nm = spec.noise
    prm = ScanParams()
    prm.n_rays = spec.n_rays
    prm.beam_offset = float(spec.beam_origin_offset_m)
    prm.min_range = float(spec.min_range)
    prm.max_range = float(spec.max_range)
    prm.attenuation = float(spec.attenuation_per_m)
    prm.noise = 1 if nm.enabled else 0
    prm.range_sigma = float(nm.range_sigma_m)
    prm.dropout_base = float(nm.dropout_base)
    prm.dropout_range = float(nm.dropout_range)
    prm.dropout_low_intensity = float(nm.dropout_low_intensity)
    prm.sigma_per_m = float(nm.range_sigma_per_m)
    prm.sigma_footprint = float(nm.range_sigma_footprint_rad)
    prm.detection_range = float(nm.detection_range_m)
    prm.detection_steepness = float(nm.detection_steepness)
    prm.seed = _as_i32(seed)
    prm.pose_offset = int(pose_offset)
    return prm


def frame_params(specs: list[LidarSpec], seed: int, pose_offsets: list[int]) -> list[ScanParams]:
    """The :class:`ScanParams` of each pose of a batch whose pose ``k`` is a frame of its own:
    ``specs[k]``'s parameters, noise keyed by ``pose_offsets[k]`` (the kernels key pose ``p`` by
    ``pose_offset + p``, so each holds ``pose_offsets[k] - k``)."""
    return [scan_params(sp, seed, o - k) for k, (sp, o) in enumerate(zip(specs, pose_offsets))]


def max_ray_t(spec: LidarSpec) -> float:
    """Longest beam-origin-to-hit distance worth tracing (m)."""
    return float(spec.max_range - spec.beam_origin_offset_m)


@dataclass
class Pattern:
    """A spec's sensor-frame ray pattern on one device (flat, ``r = row * W + col``)."""

    origins: wp.array
    directions: wp.array


_pattern_cache: dict = {}
_pattern_lock = threading.Lock()


def pattern(spec: LidarSpec, device) -> Pattern:
    """The flattened ``spec.ray_pattern()`` as float32 Warp arrays on ``device`` (cached by the
    fields the pattern depends on: a per-frame noise draw, a new spec each frame, reuses it)."""
    key = (spec.pattern_key(), str(device))
    with _pattern_lock:
        pat = _pattern_cache.get(key)
        if pat is None:
            o, d = spec.ray_pattern()
            pat = Pattern(wp.array(o.reshape(-1, 3).astype(np.float32), dtype=wp.vec3, device=device),
                          wp.array(d.reshape(-1, 3).astype(np.float32), dtype=wp.vec3, device=device))
            if len(_pattern_cache) > 16:
                _pattern_cache.clear()
            _pattern_cache[key] = pat
    return pat


def poses_array(poses: np.ndarray, device) -> wp.array:
    P = np.ascontiguousarray(np.asarray(poses, np.float64).reshape(-1, 4, 4), dtype=np.float32)
    return wp.array(P, dtype=wp.mat44, device=device)


@dataclass
class ScanArrays:
    """Warp output arrays of a cast (flat) and the :class:`ScanOut` struct pointing at them."""

    range: wp.array
    points: wp.array
    normal: wp.array
    intensity: wp.array
    label: wp.array
    instance: wp.array
    hit: wp.array
    struct: ScanOut

    @classmethod
    def empty(cls, n: int, device) -> "ScanArrays":
        """Uninitialised outputs for ``n`` rays (the kernels write every element). On the CPU they
        are numpy arrays wrapped zero-copy: numpy asks the kernel for huge pages, which makes the
        first touch of ~40 B/ray of fresh memory much cheaper than malloc'd 4 KiB pages."""
        types = dict(range=(wp.float32, np.float32, ()), points=(wp.vec3, np.float32, (3,)),
                     normal=(wp.vec3, np.float32, (3,)), intensity=(wp.float32, np.float32, ()),
                     label=(wp.uint16, np.uint16, ()), instance=(wp.uint32, np.uint32, ()),
                     hit=(wp.bool, np.bool_, ()))
        if wp.get_device(device).is_cpu:
            arrs = {k: wp.array(np.empty((n, *shape), npt), dtype=wt, device=device, copy=False)
                    for k, (wt, npt, shape) in types.items()}
        else:
            arrs = {k: wp.empty(n, dtype=wt, device=device) for k, (wt, _, _) in types.items()}
        s = ScanOut()
        for k, v in arrs.items():
            setattr(s, k, v)
        return cls(**arrs, struct=s)

    def to_scan_batch(self, spec: LidarSpec, poses: np.ndarray, seed: int) -> ScanBatch:
        """Copy to host (if needed) and reshape to ``(N, H, W, ...)``."""
        N = len(poses)
        H, W = spec.shape
        return ScanBatch(
            spec=spec, poses=np.asarray(poses, np.float64).reshape(N, 4, 4).copy(),
            range=self.range.numpy().reshape(N, H, W),
            points=self.points.numpy().reshape(N, H, W, 3),
            normal=self.normal.numpy().reshape(N, H, W, 3),
            intensity=self.intensity.numpy().reshape(N, H, W),
            label=self.label.numpy().reshape(N, H, W),
            instance=self.instance.numpy().reshape(N, H, W),
            hit=self.hit.numpy().reshape(N, H, W),
            seed=int(seed),
        )


def face_data(normal_refl: np.ndarray, layer: np.ndarray, instance: np.ndarray, device) -> FaceData:
    """A :class:`FaceData` on ``device`` from (F, 4) float32 normal+reflectivity and (F,) ids.
    On the CPU the arrays are zero-copy views, so later in-place updates of ``normal_refl`` show."""
    copy = not wp.get_device(device).is_cpu
    fd = FaceData()
    fd.normal_refl = wp.array(normal_refl, dtype=wp.vec4, device=device, copy=copy)
    fd.layer = wp.array(np.ascontiguousarray(layer, np.uint16), dtype=wp.uint16, device=device, copy=copy)
    fd.instance = wp.array(np.ascontiguousarray(instance, np.uint32), dtype=wp.uint32, device=device, copy=copy)
    return fd


def face_records(normal_refl: np.ndarray, layer: np.ndarray, instance: np.ndarray) -> tuple[np.ndarray, wp.array]:
    """(F,) :class:`FaceRec` records on the CPU from (F, 4) float32 normal+reflectivity and (F,)
    ids: the numpy structured array and its zero-copy Warp view (update the numpy side in place)."""
    rec = np.empty(len(normal_refl), dtype=FaceRec.numpy_dtype())
    rec["nr"] = normal_refl
    rec["layer"] = np.asarray(layer, np.uint16)
    rec["instance"] = np.asarray(instance, np.uint32)
    return rec, wp.array(rec, dtype=FaceRec, device="cpu", copy=False)


def chunks(total: int, n_chunks: int) -> list[tuple[int, int]]:
    """``n_chunks`` contiguous ``(start, count)`` pieces of ``range(total)`` (no empty ones)."""
    n_chunks = max(1, min(int(n_chunks), total))
    b = np.linspace(0, total, n_chunks + 1).round().astype(np.int64)
    return [(int(b[k]), int(b[k + 1] - b[k])) for k in range(n_chunks) if b[k + 1] > b[k]]


_sector_cache: dict = {}


def sector_chunks(spec: LidarSpec, chunk_rays: int, device) -> tuple[wp.array, list[tuple[int, int]]]:
    """A tracing order of one scan's rays and its chunks ``(first position, count)``: the scan is
    cut into ``ceil(n_rays / chunk_rays)`` azimuth sectors (all beams, a range of columns), each
    listed row by row. Sectors cost about the same (unlike bands of rows: sky vs ground), rays stay
    coherent and consecutive rays map to consecutive outputs (cache-friendly writes). Sector
    bounds are multiples of 8 columns, so the Embree backend's 8-ray packets (8 neighbouring
    columns of one row, :mod:`sim.backends._embree_packets`) are the same for every chunk count."""
    H, W = spec.shape
    groups = -(-W // 8)
    k = max(1, min(groups, -(-spec.n_rays // max(1, int(chunk_rays)))))
    key = (spec.shape, k, str(device))
    hit = _sector_cache.get(key)
    if hit is None:
        cols = np.minimum(np.linspace(0, groups, k + 1).round().astype(np.int64) * 8, W)
        idx = np.arange(H * W, dtype=np.int32).reshape(H, W)
        order = np.concatenate([idx[:, a:b].ravel() for a, b in zip(cols[:-1], cols[1:]) if b > a])
        sizes = [H * int(b - a) for a, b in zip(cols[:-1], cols[1:]) if b > a]
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(int)
        hit = (wp.array(order, dtype=wp.int32, device=device), [(int(s0), n) for s0, n in zip(starts, sizes)])
        if len(_sector_cache) > 16:
            _sector_cache.clear()
        _sector_cache[key] = hit
    return hit


# point-to-mesh distance, used by both backends (Embree has no point query)
@wp.kernel
def closest_kernel(
    mesh: wp.uint64,
    start: int,
    max_dist: float,
    points: wp.array(dtype=wp.vec3),
    out_dist: wp.array(dtype=wp.float32),
    out_face: wp.array(dtype=wp.int32),
):
    """Unsigned distance (m) from world point ``start + tid`` to the mesh and the closest face."""
    i = start + wp.tid()
    x = points[i]
    q = wp.mesh_query_point_no_sign(mesh, x, max_dist)
    if q.result:
        out_dist[i] = wp.length(x - wp.mesh_eval_position(mesh, q.face, q.u, q.v))
        out_face[i] = q.face
    else:
        out_dist[i] = wp.inf
        out_face[i] = -1
