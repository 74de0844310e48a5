"""Rigid transforms. Frames are right-handed, metres; angles in the API say their unit.

Rotation from roll/pitch/yaw follows the ROS/aerospace convention: R = Rz(yaw) @ Ry(pitch) @ Rx(roll).
"""
from __future__ import annotations

import numpy as np


def rot_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """3x3 rotation from roll, pitch, yaw in radians (R = Rz @ Ry @ Rx)."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def pose_matrix(xyz=(0.0, 0.0, 0.0), rpy_deg=(0.0, 0.0, 0.0)) -> np.ndarray:
    """4x4 pose from a position (m) and roll/pitch/yaw (degrees)."""
    T = np.eye(4)
    T[:3, :3] = rot_rpy(*np.deg2rad(np.asarray(rpy_deg, float)))
    T[:3, 3] = np.asarray(xyz, float)
    return T


def pose_from_xyzyaw(x: float, y: float, z: float, yaw_deg: float = 0.0) -> np.ndarray:
    return pose_matrix((x, y, z), (0.0, 0.0, yaw_deg))


def rpy_from_matrix(R: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) in radians from a 3x3 rotation (inverse of :func:`rot_rpy`)."""
    pitch = -np.arcsin(np.clip(R[2, 0], -1.0, 1.0))
    roll = np.arctan2(R[2, 1], R[2, 2])
    yaw = np.arctan2(R[1, 0], R[0, 0])
    return np.array([roll, pitch, yaw])


def transform_points(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (..., 3) points."""
    return p @ T[:3, :3].T + T[:3, 3]


def is_rigid(T: np.ndarray, tol: float = 1e-5) -> bool:
    T = np.asarray(T, float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    return (np.allclose(R @ R.T, np.eye(3), atol=tol) and abs(np.linalg.det(R) - 1) < tol
            and np.allclose(T[3], [0, 0, 0, 1], atol=tol))
