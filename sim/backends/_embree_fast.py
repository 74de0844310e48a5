"""Fill an embreex scene's triangle geometry with numpy copies instead of embreex's per-element loop.

``embreex.mesh_construction.TriangleMesh`` copies the vertex and index arrays into Embree's buffers
one numpy element at a time (a Python-level index per coordinate: ~0.3 CPU s for the town's 380k
triangles, twice the BVH build itself). :func:`add_triangle_mesh` makes the same geometry through
Embree's C API (``rtcNewGeometry`` / ``rtcSetNewGeometryBuffer``, the library embreex loaded, via
ctypes) with the same buffer layout (float3 vertices at a 16-byte stride, uint3 indices at 12), so
the BVH and every hit are the same; ``tests/test_randomize_speed.py`` checks hits against
``TriangleMesh``. It reads the ``RTCScene`` handle out of the ``EmbreeScene`` object (its first C
field, checked against the object size and the public ``is_committed`` field next to it); when any
check fails it returns False and the caller uses ``TriangleMesh``. :func:`commit_scene` builds the
BVH through ``rtcCommitScene`` the same way (the GIL released while Embree builds, where embreex
commits inside its first ``run`` holding it), and :func:`build_scene` does both.
It also holds the C-level helpers the packet trace needs (:func:`committed_handle`,
:func:`scene_bounds`) and its switch, :func:`packets_enabled` (``SIMGEN_EMBREE_PACKETS``).
"""
from __future__ import annotations

import ctypes
import os
import threading

import numpy as np

from ..errors import ConfigError

_RTC_GEOMETRY_TYPE_TRIANGLE = 0
_RTC_BUFFER_TYPE_INDEX = 0
_RTC_BUFFER_TYPE_VERTEX = 1
_RTC_FORMAT_UINT3 = 0x5003
_RTC_FORMAT_FLOAT3 = 0x9003
_HEAD = ctypes.sizeof(ctypes.c_ssize_t) + ctypes.sizeof(ctypes.c_void_p)  # PyObject_HEAD
_PTR = ctypes.sizeof(ctypes.c_void_p)

_lock = threading.Lock()
_lib: ctypes.CDLL | None = None
_tried = False
enabled = True  # False: always embreex's TriangleMesh (tests compare the two)


def packets_enabled() -> bool:
    """``SIMGEN_EMBREE_PACKETS``: ``on`` / ``1`` (default: the Embree backend traces scans in
    8-ray packets, :mod:`sim.backends._embree_packets`) or ``off`` / ``0`` (embreex's one-ray loop)."""
    v = os.environ.get("SIMGEN_EMBREE_PACKETS", "").strip().lower() or "on"
    if v not in ("on", "off", "1", "0"):
        raise ConfigError(None, "SIMGEN_EMBREE_PACKETS", f"expected on, off, 1 or 0, got '{v}'")
    return v in ("on", "1")


def _library() -> ctypes.CDLL | None:
    """The Embree library embreex loaded in this process (by its path in /proc/self/maps), with
    the prototypes used here; None if it cannot be found."""
    global _lib, _tried
    with _lock:
        if _tried:
            return _lib
        _tried = True
        try:
            import embreex.rtcore_scene  # noqa: F401  (loads the library)

            path = None
            with open("/proc/self/maps") as f:
                for line in f:
                    p = line.split()[-1] if line.strip() else ""
                    name = p.rsplit("/", 1)[-1]
                    if name.startswith("libembree4") and ".so" in name:
                        path = p
                        break
            if path is None:
                return None
            lib = ctypes.CDLL(path)
            vp, u, sz = ctypes.c_void_p, ctypes.c_uint, ctypes.c_size_t
            lib.rtcGetSceneDevice.restype, lib.rtcGetSceneDevice.argtypes = vp, [vp]
            lib.rtcNewGeometry.restype, lib.rtcNewGeometry.argtypes = vp, [vp, ctypes.c_int]
            lib.rtcSetNewGeometryBuffer.restype = vp
            lib.rtcSetNewGeometryBuffer.argtypes = [vp, ctypes.c_int, u, ctypes.c_int, sz, sz]
            lib.rtcCommitGeometry.restype, lib.rtcCommitGeometry.argtypes = None, [vp]
            lib.rtcAttachGeometry.restype, lib.rtcAttachGeometry.argtypes = u, [vp, vp]
            lib.rtcReleaseGeometry.restype, lib.rtcReleaseGeometry.argtypes = None, [vp]
            lib.rtcReleaseDevice.restype, lib.rtcReleaseDevice.argtypes = None, [vp]
            lib.rtcGetDeviceError.restype, lib.rtcGetDeviceError.argtypes = ctypes.c_int, [vp]
            lib.rtcCommitScene.restype, lib.rtcCommitScene.argtypes = None, [vp]
            if hasattr(lib, "rtcGetSceneBounds"):  # (scene_bounds; optional)
                lib.rtcGetSceneBounds.restype = None
                lib.rtcGetSceneBounds.argtypes = [vp, ctypes.POINTER(_Bounds)]
            _lib = lib
        except Exception:
            _lib = None
        return _lib


def _handle_at(sc, state: int) -> int | None:
    """The ``RTCScene`` of an ``embreex.rtcore_scene.EmbreeScene`` (C fields: scene_i,
    is_committed, device) whose ``is_committed`` is ``state``: the public flag is written
    through and read back at its C offset (then restored) to prove the layout; None if the
    object does not have that layout or is in another state. For a committed scene the probe
    value is non-zero too, so a concurrent ``run`` still sees it committed."""
    if type(sc).__basicsize__ != _HEAD + 3 * _PTR or sc.is_committed != state:
        return None
    addr = id(sc)
    flag = ctypes.c_int.from_address(addr + _HEAD + _PTR)
    if flag.value != state:
        return None
    try:
        sc.is_committed = 0x5A17
        ok = flag.value == 0x5A17
    finally:
        sc.is_committed = state
    if not ok or flag.value != state:
        return None
    h = ctypes.c_void_p.from_address(addr + _HEAD).value
    return h or None


def _scene_handle(sc) -> int | None:
    """The ``RTCScene`` of an uncommitted ``EmbreeScene`` (None: another layout)."""
    return _handle_at(sc, 0)


def committed_handle(sc) -> int | None:
    """The ``RTCScene`` of a committed ``EmbreeScene`` (None: another layout, or not committed)."""
    return _handle_at(sc, 1)


class _Bounds(ctypes.Structure):
    """RTCBounds (embree4/rtcore_common.h): 16-byte aligned lower and upper corners."""
    _fields_ = [("lower_x", ctypes.c_float), ("lower_y", ctypes.c_float), ("lower_z", ctypes.c_float),
                ("align0", ctypes.c_float), ("upper_x", ctypes.c_float), ("upper_y", ctypes.c_float),
                ("upper_z", ctypes.c_float), ("align1", ctypes.c_float)]


def scene_bounds(handle: int) -> tuple[np.ndarray, np.ndarray] | None:
    """The world-space bounds (lower, upper: float64 (3,), m) of the committed ``RTCScene``
    ``handle`` (:func:`committed_handle`), or None when unavailable or not finite."""
    lib = _library()
    if lib is None or not hasattr(lib, "rtcGetSceneBounds"):
        return None
    b = _Bounds()
    lib.rtcGetSceneBounds(handle, ctypes.byref(b))
    lo = np.array([b.lower_x, b.lower_y, b.lower_z], np.float64)
    hi = np.array([b.upper_x, b.upper_y, b.upper_z], np.float64)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi >= lo)):
        return None
    return lo, hi


def add_triangle_mesh(sc, vertices: np.ndarray, faces: np.ndarray) -> bool:
    """Attach one triangle geometry, (V, 3) float32 world vertices and (F, 3) int32 faces, to the
    uncommitted embreex scene ``sc``, as ``TriangleMesh(sc, vertices, faces)`` would. False (and
    nothing attached) when the fast path is off or unavailable."""
    if not enabled:
        return False
    lib = _library()
    if lib is None:
        return False
    v = np.ascontiguousarray(vertices, np.float32).reshape(-1, 3)
    f = np.ascontiguousarray(faces, np.int32).reshape(-1, 3)
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        return False
    scene = _scene_handle(sc)
    if scene is None:
        return False
    device = lib.rtcGetSceneDevice(scene)  # a new reference
    if not device:
        return False
    try:
        lib.rtcGetDeviceError(device)  # clear an earlier error
        geom = lib.rtcNewGeometry(device, _RTC_GEOMETRY_TYPE_TRIANGLE)
        if not geom:
            return False
        try:
            vb = lib.rtcSetNewGeometryBuffer(geom, _RTC_BUFFER_TYPE_VERTEX, 0, _RTC_FORMAT_FLOAT3, 16, len(v))
            ib = lib.rtcSetNewGeometryBuffer(geom, _RTC_BUFFER_TYPE_INDEX, 0, _RTC_FORMAT_UINT3, 12, len(f))
            if (len(v) and not vb) or (len(f) and not ib) or lib.rtcGetDeviceError(device) != 0:
                return False
            if len(v):
                vbuf = np.ctypeslib.as_array((ctypes.c_float * (4 * len(v))).from_address(vb)).reshape(-1, 4)
                vbuf[:, :3] = v
                vbuf[:, 3] = 0.0
            if len(f):
                ibuf = np.ctypeslib.as_array((ctypes.c_uint32 * (3 * len(f))).from_address(ib)).reshape(-1, 3)
                ibuf[:] = f.view(np.uint32)
            lib.rtcCommitGeometry(geom)
            if lib.rtcGetDeviceError(device) != 0:
                return False
            lib.rtcAttachGeometry(scene, geom)
            if lib.rtcGetDeviceError(device) != 0:  # attached but broken: not something to fall back from
                raise RuntimeError("Embree could not attach the scene's triangle geometry")
            return True
        finally:
            lib.rtcReleaseGeometry(geom)  # the scene holds its own reference once attached
    finally:
        lib.rtcReleaseDevice(device)


def commit_scene(sc) -> bool:
    """Build the BVH of the uncommitted embreex scene ``sc`` now (``rtcCommitScene`` through
    ctypes, which releases the GIL while Embree builds: other Python threads run meanwhile,
    where embreex commits inside ``run`` holding it) and mark it committed, as its first ``run``
    would. False (nothing done) when the fast path is off or unavailable: ``run`` commits then."""
    if not enabled:
        return False
    lib = _library()
    if lib is None:
        return False
    scene = _scene_handle(sc)
    if scene is None:
        return False
    device = lib.rtcGetSceneDevice(scene)
    if not device:
        return False
    try:
        lib.rtcGetDeviceError(device)
        lib.rtcCommitScene(scene)
        if lib.rtcGetDeviceError(device) != 0:
            raise RuntimeError("Embree could not build the scene's BVH")
    finally:
        lib.rtcReleaseDevice(device)
    sc.is_committed = 1  # embreex's run commits only a scene not marked committed
    return True


def build_scene(vertices: np.ndarray, faces: np.ndarray):
    """A committed embreex scene of one triangle geometry ((V, 3) float32 vertices, (F, 3) int32
    faces; None without faces): :func:`add_triangle_mesh` and :func:`commit_scene`, else
    embreex's ``TriangleMesh`` and its commit inside a first ``run``. Imports no Warp."""
    if len(faces) == 0:
        return None
    from embreex import rtcore_scene as rtcs

    sc = rtcs.EmbreeScene()
    if not add_triangle_mesh(sc, vertices, faces):  # same geometry as TriangleMesh, numpy copies
        from embreex.mesh_construction import TriangleMesh
        TriangleMesh(sc, vertices, faces)
    if not commit_scene(sc):
        z = np.zeros((1, 3), np.float32)
        sc.run(z, z + np.float32([0, 0, 1]))  # embreex commits on its first run
    return sc
