"""KITTI odometry layout (``simgen dataset export-kitti DIR``): wraps
:func:`sim.io.dataset.export_kitti` (velodyne, SemanticKITTI labels, image_2, poses, calib,
times). ``export-kitti --objects`` is the object-detection layout, :mod:`.kitti_objects`."""
from __future__ import annotations

from pathlib import Path

NAME = "kitti"
FORMAT = "kitti-odometry"
REQUIRES: tuple[str, ...] = ()


def check(ds, **_opts) -> None:
    from ...errors import ConfigError
    from . import sensors_of

    if not sensors_of(ds, "lidar"):
        raise ConfigError(str(ds.root), "rig", "the KITTI odometry layout needs a LiDAR, and the dataset has none")


def write(ds, tmp: Path, lidar=None, camera=None, noisy_poses: bool = False) -> str:
    """Writes the odometry layout into ``tmp`` (its own manifest.json is replaced by the export's)."""
    from ..dataset import export_kitti

    export_kitti(ds.root, tmp / "_kitti", lidar=lidar, camera=camera, noisy_poses=noisy_poses)
    for p in sorted((tmp / "_kitti").iterdir()):
        p.rename(tmp / p.name)
    (tmp / "_kitti").rmdir()
    (tmp / "manifest.json").unlink(missing_ok=True)
    return f"{len(ds)} frames, {len(ds.sequences)} sequences"
