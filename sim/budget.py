"""Memory estimates and the memory limit: refuse a scene, cast or frame that would not fit.

The limit is ``SIMGEN_MEMORY_LIMIT`` (bytes, or a number with K/M/G/T, e.g. ``8G``) or, unset,
half of this machine's physical memory. Estimates are made from the config alone, before
anything is allocated, so a refusal is instant and costs no memory.
"""
from __future__ import annotations

import os

from .errors import ConfigError

__all__ = ["memory_limit", "check_memory", "fmt_bytes", "BYTES_PER_RAY", "BYTES_PER_PIXEL",
           "BYTES_PER_INSTANCE", "BYTES_PER_FACE", "BYTES_PER_JOB", "check_plan", "disk_bytes", "check_disk"]

ENV = "SIMGEN_MEMORY_LIMIT"
# bytes per unit, measured on the numpy/embree paths (rounded up): a LiDAR ray of one frame
# (ray pattern in float64, caster buffers, range/label/intensity/points outputs and the export
# copies), a camera pixel (render buffers plus rgb/depth/semantic/instance outputs), a scene
# instance (the Python object, its pose and name), a world-mesh face (float32 soup, ids, the
# float64 transform temporaries and the BVH).
BYTES_PER_RAY = 240
BYTES_PER_PIXEL = 48
BYTES_PER_INSTANCE = 1600
BYTES_PER_FACE = 220
# a planned frame: a run's plan holds one record per frame before the first one is made
# (sim.generation.plan._Job and its list slot: 272 B measured; 10**8 frames planned for minutes
# in silence and needed ~27 GB before the first frame)
BYTES_PER_JOB = 320
# a frame's size on disk, from below: compact frames measured on town (2026-12-18) took 0.74-1.7 B
# per LiDAR ray (OS1-64), 0.65-1.4 B per camera pixel (rgb, depth, semantic, instance) and ~20 KB of
# JSON; these are about a third of the least of them, so a run refused for disk could not have fit
DISK_BYTES_PER_RAY = 0.25
DISK_BYTES_PER_PIXEL = 0.25
DISK_BYTES_PER_SENSOR = 3000  # its meta.json
DISK_BYTES_PER_FRAME = 3000   # frame.json, calib.txt


def fmt_bytes(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB", "TB", "PB"):
        if abs(n) < 1024 or unit == "PB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} PB"


def _parse(text: str) -> int:
    t = text.strip().upper().removesuffix("B")
    mult = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}.get(t[-1:], 1)
    num = t[:-1] if t[-1:] in "KMGT" and t else t
    try:
        v = float(num) * mult
    except ValueError:
        v = -1.0
    if not v > 0 or v != v or v == float("inf"):
        raise ConfigError(None, ENV, f"expected a positive size such as 8G or 500M, got '{text}'")
    return int(v)


def memory_limit() -> int:
    """The memory limit in bytes (``SIMGEN_MEMORY_LIMIT`` or half of the physical memory)."""
    env = os.environ.get(ENV)
    if env:
        return _parse(env)
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        total = 8 << 30
    return int(total // 2)


def check_memory(estimate: float, source: str | None, field: str | None, expected: str, got: str) -> None:
    """Raise a :class:`ConfigError` when ``estimate`` (bytes) is above :func:`memory_limit`."""
    limit = memory_limit()
    if estimate > limit:
        how = f"{ENV}={os.environ[ENV]}" if os.environ.get(ENV) else f"half of this machine's memory; set {ENV} to change"
        raise ConfigError(source, field, f"expected {expected} within the memory limit of {fmt_bytes(limit)} ({how}), "
                          f"got {got}: about {fmt_bytes(estimate)}")


def frame_bytes(rig) -> int:
    """Estimated bytes of one frame of every sensor of a :class:`~sim.capture.rig.Rig`."""
    n = 0
    for s in rig.sensors:
        if s.kind == "lidar":
            n += s.spec.n_rays * BYTES_PER_RAY
        else:
            n += s.spec.width * s.spec.height * BYTES_PER_PIXEL
    return n


def check_batch(batch, rig=None) -> None:
    """``--batch``: a positive integer whose frames (cast and rendered together) fit the limit."""
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise ConfigError(None, "--batch", f"expected an integer >= 1, got {batch!r}")
    if rig is not None:
        per = frame_bytes(rig)
        check_memory(float(batch) * per, None, "--batch", "frames per batch whose casts and renders fit",
                     f"{batch} frames of {fmt_bytes(per)} each")


def check_scene_faces(faces: int, source: str | None) -> None:
    """Refuse to flatten a scene whose world mesh (``faces`` triangles) would not fit the limit."""
    check_memory(float(faces) * BYTES_PER_FACE, source, "instances", "a scene whose triangles fit",
                 f"{faces:,} triangles")


def check_plan(frames: int, what: str | None = None, field: str = "--frames") -> None:
    """Refuse a run of ``frames`` frames whose plan (:data:`BYTES_PER_JOB` each, made before the
    first frame) would not fit the memory limit; ``what`` describes the count in the message."""
    check_memory(float(frames) * BYTES_PER_JOB, None, field, "a frame count whose plan (made before the first "
                 "frame) fits", what or f"{frames} frames")


def disk_bytes(rig, frames: int) -> float:
    """A lower estimate of the bytes ``frames`` frames of ``rig`` take on disk (compact format)."""
    per = DISK_BYTES_PER_FRAME
    for s in rig.sensors:
        per += DISK_BYTES_PER_SENSOR
        if s.kind == "lidar":
            per += s.spec.n_rays * DISK_BYTES_PER_RAY
        else:
            per += s.spec.width * s.spec.height * DISK_BYTES_PER_PIXEL
    return float(frames) * per


def free_bytes(path) -> tuple[int, str]:
    """(free bytes, the folder measured) of the file system ``path`` is (or will be) on."""
    import shutil
    from pathlib import Path

    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return int(shutil.disk_usage(p).free), str(p)


def check_disk(rig, frames: int, out, field: str = "--frames") -> None:
    """Refuse ``frames`` more frames of ``rig`` into ``out`` when even the lower estimate
    (:func:`disk_bytes`) is above the free space there: the run could not finish."""
    if frames <= 0:
        return
    est = disk_bytes(rig, frames)
    free, where = free_bytes(out)
    if est > free:
        raise ConfigError(None, field, f"expected a frame count whose dataset fits the free space at {where} "
                          f"({fmt_bytes(free)}), got {frames} frames still to write: at least about {fmt_bytes(est)}")
