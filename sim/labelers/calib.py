"""Labeler ``calib``: camera poses and intrinsics in the OpenCV convention, and a KITTI calib.

simgen's sensor frames are body frames (x forward, y left, z up). The **OpenCV camera frame**
has x right, y down, z forward (``world_from_camera_opencv = world_from_camera @
BODY_FROM_OPTICAL``); with ``K`` and no distortion a camera-frame point ``p`` lands on pixel
``(u, v) = (K @ p)[:2] / p[2]`` (pixel centres at integers, as :mod:`sim.sensors.camera`).

**KITTI calib** (object-detection layout, one per frame, ``calib.txt``): camera 0 = the rig's
first camera in its OpenCV frame (no camera: the first LiDAR with optical axes and ``K = I``);
``P0..P3 = K [I | 0]``, ``R0_rect = I``, ``Tr_velo_to_cam`` = cam0_from_lidar (the first
LiDAR's sensor frame, x forward), ``Tr_imu_to_cam`` = cam0_from_rig. A LiDAR point ``x``
(homogeneous) lands on pixel ``P2 @ R0_rect @ Tr_velo_to_cam @ x``.
"""
from __future__ import annotations

import numpy as np

from . import register_labeler
from ._geometry import BODY_FROM_OPTICAL

DISTORTION = [0.0, 0.0, 0.0, 0.0, 0.0]  # plumb_bob k1 k2 p1 p2 k3: none


def kitti_camera(frame):
    """(name, rig_from_cam0 (OpenCV axes), K (3x3)) of the frame's KITTI camera 0, or None."""
    if frame.cameras:
        c = frame.cameras[0]
        return c.name, c.rig_from_sensor @ BODY_FROM_OPTICAL, c.spec.K
    if frame.lidars:
        s = frame.lidars[0]
        return s.name, s.rig_from_sensor @ BODY_FROM_OPTICAL, np.eye(3)
    return None


@register_labeler("calib")
def calib(scene, frame) -> dict:
    """OpenCV camera models of every camera and the frame's KITTI calibration."""
    cams = {}
    for c in frame.cameras:
        W = c.world_from_sensor
        cams[c.name] = {"K": c.spec.K, "distortion": DISTORTION, "distortion_model": "plumb_bob",
                        "width": c.spec.width, "height": c.spec.height,
                        "world_from_camera_opencv": W @ BODY_FROM_OPTICAL,
                        "rig_from_camera_opencv": c.rig_from_sensor @ BODY_FROM_OPTICAL}
    out: dict = {"cameras_opencv": cams}
    k = kitti_camera(frame)
    if k is not None:
        name, rig_from_cam0, K = k
        cam0_from_rig = np.linalg.inv(rig_from_cam0)
        P = np.hstack([K, np.zeros((3, 1))])
        kit = {"camera": name, "P0": P, "P1": P, "P2": P, "P3": P, "R0_rect": np.eye(3),
               "Tr_imu_to_cam": cam0_from_rig[:3, :4]}
        if frame.lidars:
            kit["lidar"] = frame.lidars[0].name
            kit["Tr_velo_to_cam"] = (cam0_from_rig @ frame.lidars[0].rig_from_sensor)[:3, :4]
        out["kitti"] = kit
    return {"calib": out}


def kitti_calib_text(kit: dict) -> str:
    """The ``calib.txt`` lines (KITTI object layout) of a ``calib.kitti`` record."""
    lines = []
    for key in ("P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam", "Tr_imu_to_cam"):
        if key in kit:
            v = np.asarray(kit[key], np.float64).reshape(-1)
            lines.append(f"{key}: " + " ".join(f"{x:.12e}" for x in v))
    return "\n".join(lines) + "\n"


def parse_kitti_calib(text: str) -> dict[str, np.ndarray]:
    """``calib.txt`` -> name -> matrix (P: 3x4, R0_rect: 3x3, Tr_*: 3x4)."""
    out = {}
    for line in text.splitlines():
        if ":" not in line:
            continue
        k, v = line.split(":", 1)
        a = np.array([float(x) for x in v.split()])
        out[k.strip()] = a.reshape(3, 3) if a.size == 9 else a.reshape(3, 4)
    return out
