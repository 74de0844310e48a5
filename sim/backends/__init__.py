"""Ray-casting backends behind one interface.

==========  ===========================================================================
``warp``    :class:`~sim.backends.warp_raycast.WarpRaycaster`: Warp BVH on CUDA or the CPU;
            all rays of all poses in one kernel launch; dynamic instances refit.
``embree``  :class:`~sim.backends.embree_raycast.EmbreeRaycaster`: Intel Embree (embreex) on
            the CPU; dynamic instances rebuild the BVH.
==========  ===========================================================================

Both implement ``cast(spec, poses, seed=0, pose_offset=0) -> ScanBatch``,
``cast_rays(origins, dirs, max_t) -> RayHits`` (and its ``t`` and ``layer`` alone:
``cast_layers``), ``closest_point(points, max_dist)``,
``set_instance_pose(instance_id, pose)`` and ``instance_pose(instance_id)``, and share one
post-processing step (:mod:`sim.backends._post`), so a ray with the same hit gets the same range,
intensity, labels and noise whichever backend traced it.

``backend="auto"`` picks Warp on CUDA when a GPU is visible (``device`` None or ``"cuda..."``),
otherwise Embree: on the CPU a full Embree cast is ~2.5x faster than Warp's CPU BVH at the same
thread count (measured on the 374k-triangle town, 2 cores: 8.4 vs 3.3 Mrays/s; see
tests/benchmarks/README.md).

Nothing here imports Warp or Embree until a caster is made (or :func:`prepare_caster` builds an
Embree BVH ahead of one).
"""
from __future__ import annotations

import threading
import weakref

import numpy as np

from ..errors import ConfigError
from ..scene import Scene
from ._common import RayHits, RaycasterBase

BACKENDS = ("auto", "warp", "embree")

__all__ = ["BACKENDS", "RayHits", "RaycasterBase", "get_raycaster", "get_raycaster_staged", "prepare_caster",
           "cached_raycaster", "concurrent_setup", "resolve_backend", "cuda_available", "usable_cpus"]


def cuda_available() -> bool:
    """True if Warp sees a CUDA device (imports and initialises Warp)."""
    from . import _post

    return _post.default_device() == "cuda"


def resolve_backend(backend: str = "auto", device=None) -> tuple[str, str | None]:
    """The concrete ``(backend, device)`` that :func:`get_raycaster` would use."""
    if not isinstance(backend, str) or backend.lower() not in BACKENDS:
        raise ConfigError(None, "backend", f"unknown ray-casting backend {backend!r} (expected one of {', '.join(BACKENDS)})")
    b = backend.lower()
    dev = None if device is None else str(device)
    if b == "auto":
        if dev is None:
            return ("warp", "cuda") if cuda_available() else ("embree", "cpu")
        if dev.startswith("cuda"):
            return "warp", dev
        if dev == "cpu":
            return "embree", "cpu"
        raise ConfigError(None, "device", f"unknown device {device!r} (expected 'cpu', 'cuda' or 'cuda:N')")
    if b == "embree":
        if dev not in (None, "cpu"):
            raise ConfigError(None, "device", f"the embree backend runs on the CPU only, got device {device!r}")
        return "embree", "cpu"
    return "warp", dev


def get_raycaster(scene: Scene, backend: str = "auto", device=None, *, prepared=None, **options) -> RaycasterBase:
    """A new ray caster for ``scene`` (read once; later scene edits need a new caster).

    backend: ``"auto"`` | ``"warp"`` | ``"embree"`` (see the module docstring for auto);
    device: ``None``, ``"cpu"``, ``"cuda"``, ``"cuda:N"`` (Warp only); ``options`` go to the
    backend class (e.g. ``threads`` for Warp on the CPU, ``chunk_rays`` for Embree);
    ``prepared``: :func:`prepare_caster`'s arrays and BVH for an Embree caster (adopted: one caster
    per ``prepared``; ignored by Warp).
    """
    b, dev = resolve_backend(backend, device)
    if b == "warp":
        from .warp_raycast import WarpRaycaster

        return WarpRaycaster(scene, device=dev, **options)
    from .embree_raycast import EmbreeRaycaster

    return EmbreeRaycaster(scene, prepared=prepared, **options)


def _no_gpu_node() -> bool:
    """No NVIDIA device node: Warp can see no CUDA device, so ``auto`` will pick Embree."""
    import os

    return not any(os.path.exists(p) for p in ("/dev/nvidiactl", "/dev/nvidia0", "/dev/dxg"))


def prepare_caster(scene: Scene, backend: str = "auto", device=None):
    """What an Embree caster of ``scene`` computes first -- its vertex copy, face normals and BVH
    (:func:`~sim.backends._common.prepare_geometry`, :func:`~sim.backends._embree_fast.build_scene`:
    numpy and Embree, which release the GIL) -- made without importing Warp, for
    :func:`get_raycaster` ``(prepared=)``; None where the caster will not be Embree's (a backend
    other than ``embree``/``auto``, a device, or ``auto`` on a machine with an NVIDIA device node,
    where Warp may pick CUDA). A set-up thread runs it while another imports Warp (~0.45 CPU s of
    Python holding the GIL), so the two overlap."""
    b = backend.lower() if isinstance(backend, str) else None
    if device not in (None, "cpu") or not (b == "embree" or (b == "auto" and device is None and _no_gpu_node())):
        return None
    try:
        from . import _embree_fast
        from ._common import prepare_geometry
    except ImportError:  # pragma: no cover  (no embreex: get_raycaster reports what is missing)
        return None
    pre = prepare_geometry(scene)
    pre.escene = _embree_fast.build_scene(pre.vertices, np.ascontiguousarray(pre.world.faces, np.int32))
    return pre


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity mask where the platform has one)."""
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def concurrent_setup(min_cpus: int = 2) -> bool:
    """Whether set-up work runs beside other set-up work (an Embree caster's BVH on a set-up thread
    while Warp is imported: :func:`get_raycaster_staged`; in ``generate`` also while the camera
    renderers are made, a first run's GL probe while its scene is built, and a first run's
    built-in scene in a forked child while Warp and MuJoCo are imported: :mod:`sim.prebuild`).
    ``SIMGEN_SETUP=concurrent`` or ``serial``, or ``auto`` (the default): concurrent when there
    are at least ``min_cpus`` usable CPUs and a second one is idle: other processes keep fewer
    than the usable CPU count minus 1.5 busy (:func:`sim.cpuload.other_load`; this process's own
    load, e.g. an earlier run of it, does not count). On a busy machine the second thread finds
    no free CPU and only adds GIL hand-offs (measured on 2 CPUs at load average 4: serial reached
    the first frame ~0.5 s sooner). The results are the same either way."""
    import os

    v = os.environ.get("SIMGEN_SETUP", "").strip().lower() or "auto"
    if v not in ("auto", "serial", "concurrent"):
        raise ConfigError(None, "SIMGEN_SETUP", f"expected auto, serial or concurrent, got '{v}'")
    if v != "auto":
        return v == "concurrent"
    n = usable_cpus()
    if n < max(2, min_cpus):
        return False
    from .. import cpuload

    return cpuload.other_load() < n - 1.5


def get_raycaster_staged(scene: Scene, backend: str = "auto", device=None) -> RaycasterBase:
    """:func:`get_raycaster`; where Warp is not imported yet and set-up runs concurrently
    (:func:`concurrent_setup`), :func:`prepare_caster` (the GIL-free BVH build) runs on a set-up
    thread while this thread imports Warp. The same caster either way."""
    import sys

    if "warp" in sys.modules or not concurrent_setup():
        return get_raycaster(scene, backend, device)
    from concurrent.futures import ThreadPoolExecutor

    scene.world_mesh()  # built (or read) here, before the set-up thread reads it
    with ThreadPoolExecutor(1, thread_name_prefix="simgen-setup") as pool:
        pre = pool.submit(prepare_caster, scene, backend, device)
        resolve_backend(backend, device)  # imports Warp meanwhile (an error here waits for the thread)
        prepared = pre.result()
    return get_raycaster(scene, backend, device, prepared=prepared)


_cache: "weakref.WeakKeyDictionary[Scene, dict]" = weakref.WeakKeyDictionary()
_cache_lock = threading.Lock()


def cached_raycaster(scene: Scene, backend: str = "auto", device=None) -> RaycasterBase:
    """The caster :meth:`LidarSpec.cast` uses: one per (scene object, backend, device), dropped
    with the scene, and rebuilt when the scene's world mesh changed (``Scene.invalidate`` or any
    edit that resets it). Poses set with ``set_instance_pose`` on it persist between casts. Made by
    :func:`get_raycaster_staged` (a process's first one: its BVH beside the Warp import)."""
    import sys

    if "warp" in sys.modules:  # else no caster was made in this process yet: none is cached
        key = resolve_backend(backend, device)
        wm = scene.world_mesh()
        with _cache_lock:
            rc = _cache.get(scene, {}).get(key)
        if rc is not None and rc.world is wm:
            return rc
    rc = get_raycaster_staged(scene, backend, device)
    key = resolve_backend(backend, device)  # (Warp is imported now)
    with _cache_lock:
        _cache.setdefault(scene, {})[key] = rc
    return rc

