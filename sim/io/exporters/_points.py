"""Per-point arrays of a dataset LiDAR frame, shared by the point-cloud exporters."""
from __future__ import annotations

import numpy as np


def scan_points(ds, frame, lidar: str) -> dict[str, np.ndarray]:
    """The returns of one scan, in ``points.bin`` order: ``xyz`` (N, 3) float32 sensor frame,
    ``intensity`` (N,) float32 [0, 1], ``ring`` (N,) uint16 (the panorama row: 0 = the highest
    beam), ``column`` (N,) uint32, ``time`` (N,) float32 s from the sweep start (encoder column /
    columns / rate), ``label`` (N,) uint16 layer id, ``instance`` (N,) uint32."""
    sd = frame[lidar]
    pts = sd.load("points")
    pix = sd.load("points_pixel").astype(np.int64)
    spec = ds.spec(lidar)
    H, W = spec.shape
    row, col = pix // W, pix % W
    enc = spec.encoder_columns()[row, col]
    lab = sd.load("label").ravel()[pix] if "label" in sd else np.zeros(len(pix), np.uint16)
    ins = sd.load("instance").ravel()[pix] if "instance" in sd else np.zeros(len(pix), np.uint32)
    return {"xyz": np.ascontiguousarray(pts[:, :3], np.float32), "intensity": pts[:, 3].astype(np.float32),
            "ring": row.astype(np.uint16), "column": col.astype(np.uint32),
            "time": (enc / float(spec.columns) / float(spec.rate_hz)).astype(np.float32),
            "label": lab.astype(np.uint16), "instance": ins.astype(np.uint32)}
