"""Ray-cast LiDAR results (pure numpy containers)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .sensors.spec import LidarSpec


@dataclass
class ScanBatch:
    """N scans of one LiDAR, batched over poses. Panorama layout: see :mod:`sim.sensors.spec`.

    poses: (N, 4, 4) float64 world_from_sensor.
    range: (N, H, W) float32 metres from the lidar origin, 0 = no return.
    points: (N, H, W, 3) float32 hit points in the *sensor* frame (x-forward, z-up), 0 = no return.
    normal: (N, H, W, 3) float32 unit surface normals in the world frame, facing the sensor.
    intensity: (N, H, W) float32 in [0, 1] (0 = no return).
    label: (N, H, W) uint16 semantic layer id (0 = none); instance: (N, H, W) uint32 (0 = none).
    hit: (N, H, W) bool return flag.
    """

    spec: LidarSpec
    poses: np.ndarray
    range: np.ndarray
    points: np.ndarray
    normal: np.ndarray
    intensity: np.ndarray
    label: np.ndarray
    instance: np.ndarray
    hit: np.ndarray
    seed: int = 0

    def __len__(self) -> int:
        return len(self.poses)

    def __getitem__(self, i: int) -> "ScanBatch":
        sl = slice(i, i + 1) if isinstance(i, (int, np.integer)) else i
        return ScanBatch(self.spec, self.poses[sl], self.range[sl], self.points[sl], self.normal[sl],
                         self.intensity[sl], self.label[sl], self.instance[sl], self.hit[sl], self.seed)

    def points_world(self, i: int = 0) -> np.ndarray:
        """(H, W, 3) hit points of scan i in the world frame (float64; rays without a return are NaN)."""
        T = self.poses[i]
        p = self.points[i].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
        p[~self.hit[i]] = np.nan
        return p
