"""Embree's 8-ray packet trace of LiDAR scans (sim/backends/_embree_packets.py) against embreex's
one-ray ``rtcIntersect1`` loop and a float64 brute force of the reported faces (CPU only)."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("embreex")

import sim  # noqa: E402
from sim.backends import _embree_fast, _embree_packets  # noqa: E402
from sim.backends.embree_raycast import EmbreeRaycaster  # noqa: E402
from sim.transforms import pose_from_xyzyaw  # noqa: E402


@pytest.fixture(scope="module")
def town_caster():
    caster = EmbreeRaycaster(sim.load_scene("town", 0), threads=1)
    if caster._packet_tracer() is None:
        pytest.skip("Embree packet queries unavailable here (rtcIntersect8 / scene handle / probe)")
    return caster


def _spec(name: str, columns: int):
    s = sim.lidar_preset(name)
    return s.with_(columns=columns, azimuth_step_deg=360.0 / columns * (1 if s.azimuth_step_deg > 0 else -1))


def _poses() -> np.ndarray:
    """Two spots of the road loop at axis-aligned and diagonal headings (a yaw of 90 degrees
    puts a beam column exactly along an axis: direction components of ~1e-24) and random ones."""
    P = [pose_from_xyzyaw(x, y, 1.8, float(yaw)) for x, y in ((200.0, -20.0), (0.0, 45.0))
         for yaw in (0, 45, 90, 180, 270)]
    rng = np.random.default_rng(7)
    P += [pose_from_xyzyaw(*rng.uniform(-150, 150, 2), 1.8, float(rng.uniform(-180, 180))) for _ in range(3)]
    return np.stack(P)


def _world_rays(spec, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(H * W, 3) float32 world origins and unit directions, row by row."""
    o, d = spec.ray_pattern()
    o = o.reshape(-1, 3) @ pose[:3, :3].T + pose[:3, 3]
    d = d.reshape(-1, 3) @ pose[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.ascontiguousarray(o, np.float32), np.ascontiguousarray(d, np.float32)


def _ray_triangle_t(tri: np.ndarray, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Float64 Möller–Trumbore distance of ray k to triangle k (nan: no hit)."""
    tri, o, d = tri.astype(np.float64), o.astype(np.float64), d.astype(np.float64)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    p = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, p)
    s = o - tri[:, 0]
    u = np.einsum("ij,ij->i", s, p) / det
    q = np.cross(s, e1)
    v = np.einsum("ij,ij->i", d, q) / det
    t = np.einsum("ij,ij->i", e2, q) / det
    tol = 1e-5
    ok = (np.abs(det) > 1e-15) & (u >= -tol) & (v >= -tol) & (u + v <= 1 + tol)
    return np.where(ok, t, np.nan)


@pytest.mark.parametrize("sensor,columns", [("hdl-32e", 512), ("os1-64", 512)])
def test_packets_give_the_one_ray_distances_and_equally_hit_faces(town_caster, sensor, columns):
    """Per ray: the same hit/miss as rtcIntersect1 and, on the same face, the same distance bit
    for bit; a face differs only where the other face is hit at that distance too (coplanar
    overlaps, shared edges: checked by a float64 ray-triangle test; its own float32 distance
    within a few ulp), and rarely."""
    spec = _spec(sensor, columns)
    rc = town_caster
    tracer = rc._packet_tracer()
    H, W = spec.shape
    max_t = np.float32(spec.max_range - spec.beam_origin_offset_m)
    other = total = 0
    for pose in _poses():
        o, d = _world_rays(spec, pose)
        t1 = np.full(len(o), max_t, np.float32)
        f1 = np.ascontiguousarray(rc._escene.run(o, d, dists=t1, output=1)["primID"], np.int32)
        t8 = np.full(len(o), max_t, np.float32)
        f8 = np.empty(len(o), np.int32)
        for c0, c1 in ((0, 64), (64, W)):  # two sectors (each listed row by row), as a cast chunks them
            s = H * c0
            oc = np.ascontiguousarray(o.reshape(H, W, 3)[:, c0:c1].reshape(-1, 3))
            dc = np.ascontiguousarray(d.reshape(H, W, 3)[:, c0:c1].reshape(-1, 3))
            tc, fc = np.empty(len(oc), np.float32), np.empty(len(oc), np.int32)
            tc.fill(max_t)
            tracer.trace(oc, dc, tc, fc, 0, len(oc), c1 - c0, float(max_t))
            t8.reshape(H, W)[:, c0:c1] = tc.reshape(H, -1)
            f8.reshape(H, W)[:, c0:c1] = fc.reshape(H, -1)
            assert s >= 0
        np.testing.assert_array_equal(f8 >= 0, f1 >= 0)
        same = f8 == f1
        np.testing.assert_array_equal(t8[same].view(np.uint32), t1[same].view(np.uint32))
        k = np.flatnonzero(~same)
        if k.size:  # the other face of a tie: its own intersection, an ulp or two away at most
            assert np.abs(t8[k].view(np.int32).astype(np.int64) - t1[k].view(np.int32)).max() <= 4
            tri = rc.vertices[rc.faces[f8[k]]]
            t_other = _ray_triangle_t(tri, o[k], d[k])
            np.testing.assert_allclose(t_other, t1[k].astype(np.float64), rtol=1e-5, atol=1e-5)
        other += k.size
        total += int((f1 >= 0).sum())
    assert other <= 1e-3 * total, (other, total)


def test_cast_bytes_do_not_depend_on_threads_or_chunks():
    """Packets are fixed by the scan (8 columns of one row, sectors on multiples of 8 columns),
    so 1 thread, 2 threads and other chunk sizes give the same bytes."""
    scene = sim.load_scene("town", 0)
    spec = _spec("hdl-32e", 1800)  # 1800 = 225 packets per row
    P = _poses()[:4]
    ref = None
    for threads, chunk in ((1, 65536), (2, 65536), (2, 1024), (3, 5000)):
        rc = EmbreeRaycaster(scene, threads=threads, chunk_rays=chunk, min_parallel_rays=1)
        b = rc.cast(spec, P, seed=5)
        if rc._packet_tracer() is None:
            pytest.skip("Embree packet queries unavailable here")
        arrays = [np.asarray(getattr(b, f)).tobytes() for f in ("range", "points", "intensity", "label", "instance")]
        if ref is None:
            ref = arrays
        else:
            assert arrays == ref, (threads, chunk)


def test_a_tracer_that_disagrees_with_embree_is_not_used(town_caster, monkeypatch):
    """The probe compares packets with rtcIntersect1: the 4-ray query fed 8-ray packets
    (another struct layout) fails it, and the caster keeps embreex's loop."""
    lib = _embree_fast._library()
    import ctypes

    bad = ctypes.cast(lib.rtcIntersect4, ctypes.c_void_p).value
    monkeypatch.setattr(_embree_packets, "_intersect8", lambda: bad)
    assert _embree_packets.packet_tracer(town_caster._escene) is None
    monkeypatch.setenv("SIMGEN_EMBREE_PACKETS", "0")
    monkeypatch.setattr(_embree_packets, "_intersect8", lambda: None)
    rc = EmbreeRaycaster(sim.load_scene("office", 0), threads=1)
    rc.cast(sim.lidar_preset("os1-64"), np.eye(4)[None])
    assert rc.last_stats["packets"] is False
