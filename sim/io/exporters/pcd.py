"""PCD export (``simgen dataset export-pcd DIR --out OUT``; ``pypcd4``, binary encoding).

``OUT/LIDAR/000012.pcd``: one cloud per frame and LiDAR, the returns in the LiDAR's sensor frame
(x forward, y left, z up; metres) with fields ``x y z intensity`` (float32), ``ring`` (uint16:
the panorama row, 0 = the highest beam), ``time`` (float32 s from the sweep start), ``label``
(uint16 layer id, ``OUT/layers.json``) and ``instance`` (uint32). ``OUT/poses.json``: every
cloud's world_from_sensor (4x4) and capture time.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ...errors import ConfigError
from . import sensors_of

NAME = "pcd"
FORMAT = "simgen-export-pcd"
REQUIRES = ("pypcd4",)
FIELDS = ("x", "y", "z", "intensity", "ring", "time", "label", "instance")
TYPES = (np.float32, np.float32, np.float32, np.float32, np.uint16, np.float32, np.uint16, np.uint32)


def check(ds, **_opts) -> None:
    if not sensors_of(ds, "lidar"):
        raise ConfigError(str(ds.root), "rig", "PCD export needs a LiDAR, and the dataset has none")


def write(ds, tmp: Path, **_opts) -> str:
    from pypcd4 import Encoding, PointCloud

    from ._points import scan_points

    poses, n = {}, 0
    for lid in sensors_of(ds, "lidar"):
        (tmp / lid).mkdir(parents=True, exist_ok=True)
        for f in ds:
            p = scan_points(ds, f, lid)
            cols = [p["xyz"][:, 0], p["xyz"][:, 1], p["xyz"][:, 2], p["intensity"], p["ring"], p["time"],
                    p["label"], p["instance"]]
            pc = PointCloud.from_points(cols, FIELDS, TYPES)
            with open(tmp / lid / f"{f.id}.pcd", "wb") as fh:
                pc.save(fh, encoding=Encoding.BINARY)
            poses[f"{lid}/{f.id}.pcd"] = {"world_from_sensor": f.sensor_pose(lid).tolist(),
                                         "timestamp_s": f.timestamp, "sequence": f.sequence}
            n += 1
    (tmp / "poses.json").write_text(json.dumps(poses, sort_keys=True, indent=1) + "\n")
    (tmp / "layers.json").write_text(json.dumps(ds.info.get("layers") or [], sort_keys=True, indent=1) + "\n")
    return f"{n} clouds"
