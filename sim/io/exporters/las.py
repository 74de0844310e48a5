"""LAS 1.4 export (``simgen dataset export-las DIR --out OUT``; ``laspy``, point format 6).

``OUT/LIDAR/000012.las``: one file per frame and LiDAR, the returns in the **world** frame
(metres, scale 0.1 mm, offset = the cloud's floor(min)); ``classification`` = the layer id
(LAS 1.4 point format 6 holds 0..255; ids of the layer table, ``OUT/layers.json``),
``intensity`` = round(I * 65535), ``gps_time`` = the capture time (s), ``user_data`` = the ring
(panorama row, clipped to 255) and the extra dimension ``instance`` (uint32).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ...errors import ConfigError
from . import sensors_of

NAME = "las"
FORMAT = "simgen-export-las"
REQUIRES = ("laspy",)


def check(ds, **_opts) -> None:
    if not sensors_of(ds, "lidar"):
        raise ConfigError(str(ds.root), "rig", "LAS export needs a LiDAR, and the dataset has none")
    big = [l for l in ds.layers if l.id > 255]
    if big:
        raise ConfigError(str(ds.root), "layers", f"LAS classification is 8-bit (0..255), got layer '{big[0].name}' "
                          f"with id {big[0].id}")


def write(ds, tmp: Path, **_opts) -> str:
    import datetime

    import laspy

    from ._points import scan_points

    n = 0
    for lid in sensors_of(ds, "lidar"):
        (tmp / lid).mkdir(parents=True, exist_ok=True)
        for f in ds:
            p = scan_points(ds, f, lid)
            T = f.sensor_pose(lid)
            xyz = p["xyz"].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
            hdr = laspy.LasHeader(point_format=6, version="1.4")
            hdr.creation_date = datetime.date(2000, 1, 1)  # fixed: the same dataset gives the same bytes
            hdr.generating_software = "simgen"
            hdr.add_extra_dim(laspy.ExtraBytesParams(name="instance", type=np.uint32,
                                                     description="simgen instance id"))
            hdr.scales = np.array([1e-4, 1e-4, 1e-4])
            hdr.offsets = np.floor(xyz.min(0)) if len(xyz) else np.zeros(3)
            las = laspy.LasData(hdr)
            las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
            las.classification = p["label"].astype(np.uint8)
            las.intensity = np.round(np.clip(p["intensity"], 0, 1) * 65535).astype(np.uint16)
            las.gps_time = np.full(len(xyz), f.timestamp, np.float64)
            las.user_data = np.minimum(p["ring"], 255).astype(np.uint8)
            las.instance = p["instance"]
            las.write(str(tmp / lid / f"{f.id}.las"))
            n += 1
    (tmp / "layers.json").write_text(json.dumps(ds.info.get("layers") or [], sort_keys=True, indent=1) + "\n")
    return f"{n} LAS files"
