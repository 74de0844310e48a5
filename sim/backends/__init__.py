"""Ray-casting backends behind one interface.

==========  ===========================================================================
``warp``    :class:`~sim.backends.warp_raycast.WarpRaycaster`: Warp BVH on CUDA or the CPU;
            all rays of all poses in one kernel launch; dynamic instances refit.
``embree``  :class:`~sim.backends.embree_raycast.EmbreeRaycaster`: Intel Embree (embreex) on
            the CPU; dynamic instances rebuild the BVH.
==========  ===========================================================================

Both implement ``cast(spec, poses, seed=0, pose_offset=0) -> ScanBatch``,
``cast_rays(origins, dirs, max_t) -> RayHits``, ``closest_point(points, max_dist)``,
``set_instance_pose(instance_id, pose)`` and ``instance_pose(instance_id)``, and share one
post-processing step (:mod:`sim.backends._post`), so a ray with the same hit gets the same range,
intensity, labels and noise whichever backend traced it.

``backend="auto"`` picks Warp on CUDA when a GPU is visible (``device`` None or ``"cuda..."``),
otherwise Embree: on the CPU a full Embree cast is ~2.5x faster than Warp's CPU BVH at the same
thread count (measured on the 374k-triangle town, 2 cores: 8.4 vs 3.3 Mrays/s; see
tests/benchmarks/README.md).

Nothing here imports Warp or Embree until a caster is made.
"""
from __future__ import annotations

import threading
import weakref

from ..errors import ConfigError
from ..scene import Scene
from ._common import RayHits, RaycasterBase

BACKENDS = ("auto", "warp", "embree")

__all__ = ["BACKENDS", "RayHits", "RaycasterBase", "get_raycaster", "cached_raycaster", "resolve_backend",
           "cuda_available"]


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


def get_raycaster(scene: Scene, backend: str = "auto", device=None, **options) -> RaycasterBase:
    """A new ray caster for ``scene`` (read once; later scene edits need a new caster).

    backend: ``"auto"`` | ``"warp"`` | ``"embree"`` (see the module docstring for auto);
    device: ``None``, ``"cpu"``, ``"cuda"``, ``"cuda:N"`` (Warp only); ``options`` go to the
    backend class (e.g. ``threads`` for Warp on the CPU, ``chunk_rays`` for Embree).
    """
    b, dev = resolve_backend(backend, device)
    if b == "warp":
        from .warp_raycast import WarpRaycaster

        return WarpRaycaster(scene, device=dev, **options)
    from .embree_raycast import EmbreeRaycaster

    return EmbreeRaycaster(scene, **options)


_cache: "weakref.WeakKeyDictionary[Scene, dict]" = weakref.WeakKeyDictionary()
_cache_lock = threading.Lock()


def cached_raycaster(scene: Scene, backend: str = "auto", device=None) -> RaycasterBase:
    """The caster :meth:`LidarSpec.cast` uses: one per (scene object, backend, device), dropped
    with the scene, and rebuilt when the scene's world mesh changed (``Scene.invalidate`` or any
    edit that resets it). Poses set with ``set_instance_pose`` on it persist between casts."""
    key = resolve_backend(backend, device)
    wm = scene.world_mesh()
    with _cache_lock:
        per_scene = _cache.setdefault(scene, {})
        rc = per_scene.get(key)
        if rc is not None and rc.world is wm:
            return rc
    rc = get_raycaster(scene, key[0], key[1])
    with _cache_lock:
        _cache.setdefault(scene, {})[key] = rc
    return rc

