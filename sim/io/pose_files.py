"""Trajectory files: the poses ``simgen generate --mode poses --poses FILE`` captures at.

Formats (detected from the content; ``fmt=`` forces one):

- ``kitti``: one pose a line, 12 numbers = the row-major 3x4 ``[R | t]`` (KITTI odometry
  ``poses/NN.txt``); no timestamps (frame k at k / rate).
- ``tum``: ``timestamp tx ty tz qx qy qz qw`` a line (TUM RGB-D benchmark), ``#`` comments.
- ``csv``: a header row; optional ``timestamp`` (s), then ``x,y,z,qx,qy,qz,qw``,
  ``x,y,z,roll_deg,pitch_deg,yaw_deg`` or ``m00 .. m23`` (see :func:`sim.io.real.read_poses_csv`).

Each pose is ``world_from_rig`` in metres. ``convention``: ``"body"`` (default) = the rig frame
is simgen's (x forward, y left, z up); ``"camera"`` = the file holds camera poses in the KITTI /
OpenCV convention (x right, y down, z forward, like KITTI ground truth): they are turned into
body poses ``B P B^-1`` with ``B = body_from_camera``, so the first frame's body axes are the world's.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ConfigError

FORMATS = ("kitti", "tum", "csv")
CONVENTIONS = ("body", "camera")
BODY_FROM_CAMERA = np.array([[0.0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1]])


@dataclass
class PoseFile:
    """``poses`` (N, 4, 4) world_from_rig; ``timestamps`` (N,) s or None; ``fmt``; ``source``."""

    poses: np.ndarray
    timestamps: np.ndarray | None
    fmt: str
    source: str
    convention: str = "body"

    def to_json(self) -> dict:
        return {"file": self.source, "format": self.fmt, "convention": self.convention, "count": len(self.poses),
                "timestamps": self.timestamps is not None}


def _rows(p: Path) -> list[tuple[int, list[str]]]:
    out = []
    for n, line in enumerate(p.read_text(encoding="utf-8").splitlines(), start=1):
        s = line.strip()
        if s and not s.startswith("#"):
            out.append((n, s.replace(",", " ").split()))
    return out


def _quat_matrix(t, q) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(q).as_matrix()  # scipy: (x, y, z, w), normalised
    T[:3, 3] = t
    return T


def detect_format(path: str | os.PathLike) -> str:
    p = Path(path)
    first = next((line for line in p.read_text(encoding="utf-8").splitlines() if line.strip()
                  and not line.lstrip().startswith("#")), "")
    if p.suffix.lower() == ".csv" or any(c.isalpha() for c in first.replace("e", "").replace("E", "")):
        return "csv"
    n = len(first.replace(",", " ").split())
    if n == 12:
        return "kitti"
    if n == 8:
        return "tum"
    raise ConfigError(str(p), "line 1", f"expected 12 numbers (KITTI 3x4), 8 (TUM: t x y z qx qy qz qw) or a CSV "
                      f"header, got {n} values")


def read_pose_file(path: str | os.PathLike, fmt: str | None = None, convention: str = "body") -> PoseFile:
    """Read a trajectory file (see the module docstring); every pose is checked to be rigid and finite."""
    from ..transforms import is_rigid

    p = Path(path)
    if not p.is_file():
        raise ConfigError("--poses", None, f"file not found: {p}")
    if convention not in CONVENTIONS:
        raise ConfigError(None, "--pose-convention", f"expected one of {', '.join(CONVENTIONS)}, got {convention!r}")
    fmt = fmt or detect_format(p)
    if fmt not in FORMATS:
        raise ConfigError(None, "--pose-format", f"expected one of {', '.join(FORMATS)}, got {fmt!r}")
    ts = None
    if fmt == "csv":
        from .real.folder import read_poses_csv
        _, ts, P = read_poses_csv(p)
    else:
        want = 12 if fmt == "kitti" else 8
        P, tl = [], []
        for n, row in _rows(p):
            try:
                v = [float(x) for x in row]
            except ValueError:
                raise ConfigError(str(p), f"line {n}", f"expected {want} numbers, got {' '.join(row)!r}") from None
            if len(v) != want:
                raise ConfigError(str(p), f"line {n}", f"expected {want} numbers ({fmt}), got {len(v)}")
            if fmt == "kitti":
                T = np.eye(4)
                T[:3] = np.reshape(v, (3, 4))
            else:
                if not np.isfinite(v).all() or np.linalg.norm(v[4:]) < 1e-9:
                    raise ConfigError(str(p), f"line {n}", f"expected a finite pose and a non-zero quaternion, got {row}")
                T = _quat_matrix(v[1:4], v[4:])
                tl.append(v[0])
            P.append(T)
        P = np.asarray(P, np.float64).reshape(-1, 4, 4)
        ts = np.asarray(tl) if fmt == "tum" else None
    if len(P) == 0:
        raise ConfigError(str(p), None, "no poses in the file")
    for k, T in enumerate(P):
        if not np.isfinite(T).all() or not is_rigid(T, tol=1e-4):
            raise ConfigError(str(p), f"pose {k + 1}", "expected a finite rigid transform (orthonormal rotation)")
    if ts is not None and (not np.isfinite(ts).all() or np.any(np.diff(ts) < 0)):
        raise ConfigError(str(p), "timestamp", "expected finite, non-decreasing timestamps")
    if convention == "camera":
        B = BODY_FROM_CAMERA
        P = B @ P @ np.linalg.inv(B)
    return PoseFile(np.ascontiguousarray(P), None if ts is None else np.asarray(ts, np.float64), fmt, str(p), convention)


def poses_arg(poses) -> PoseFile:
    """A :class:`PoseFile` from a path, a PoseFile or an (N, 4, 4) array (checked like a file)."""
    if isinstance(poses, PoseFile):
        return poses
    if isinstance(poses, (str, os.PathLike)):
        return read_pose_file(poses)
    from ..transforms import is_rigid

    P = np.asarray(poses, np.float64)
    if P.ndim == 2 and P.shape == (4, 4):
        P = P[None]
    if P.ndim != 3 or P.shape[1:] != (4, 4) or len(P) == 0:
        raise ConfigError(None, "poses", f"expected a file or an (N, 4, 4) array, got shape {P.shape}")
    for k, T in enumerate(P):
        if not np.isfinite(T).all() or not is_rigid(T, tol=1e-4):
            raise ConfigError(None, f"poses[{k}]", "expected a finite rigid transform (orthonormal rotation)")
    return PoseFile(np.ascontiguousarray(P), None, "array", "array")
