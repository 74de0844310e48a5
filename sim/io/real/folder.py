"""A folder of point clouds (.npy/.bin) with a poses CSV."""
from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import numpy as np

from ...errors import ConfigError, SimgenError
from ...sensors.spec import LidarSpec
from .frames import RealFrame, RealSequence


def read_poses_csv(path: str | os.PathLike) -> tuple[list[str] | None, np.ndarray | None, np.ndarray]:
    """A poses CSV with a header row -> (file stems or None, timestamps or None, (N, 4, 4)).

    Columns: optional ``file`` (or ``frame``), optional ``timestamp`` (s), then one of
    ``x,y,z,qx,qy,qz,qw`` (unit quaternion), ``x,y,z,roll_deg,pitch_deg,yaw_deg`` (R = Rz Ry Rx)
    or the 12 entries ``m00 .. m23`` of the row-major 3x4 world_from_sensor.
    """
    from ...transforms import pose_matrix

    p = Path(path)
    if not p.is_file():
        raise ConfigError(str(p), None, "file not found")
    with builtins_open(p) as f:
        rows = [r for r in csv.reader(f) if r and not r[0].lstrip().startswith("#")]
    if len(rows) < 2:
        raise ConfigError(str(p), None, "expected a header row and at least one pose")
    head = [h.strip().lower() for h in rows[0]]
    col = {h: i for i, h in enumerate(head)}
    key = "file" if "file" in col else ("frame" if "frame" in col else None)
    names = [] if key else None
    ts = [] if "timestamp" in col else None
    out = []
    quat = all(k in col for k in ("x", "y", "z", "qx", "qy", "qz", "qw"))
    rpy = all(k in col for k in ("x", "y", "z", "roll_deg", "pitch_deg", "yaw_deg"))
    mat = all(f"m{r}{c}" in col for r in range(3) for c in range(4))
    if not (quat or rpy or mat):
        raise ConfigError(str(p), "header", "expected columns x,y,z,qx,qy,qz,qw or x,y,z,roll_deg,pitch_deg,yaw_deg "
                          "or m00..m23")
    for n, r in enumerate(rows[1:]):
        try:
            g = (lambda k: float(r[col[k]]))
            if mat:
                T = np.eye(4)
                T[:3, :4] = np.array([[g(f"m{a}{b}") for b in range(4)] for a in range(3)])
            elif quat:
                qx, qy, qz, qw = g("qx"), g("qy"), g("qz"), g("qw")
                nq = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
                if not 0.9 < nq < 1.1:
                    raise ConfigError(str(p), f"row {n + 2}", f"quaternion norm {nq:.3f} is not 1")
                qx, qy, qz, qw = qx / nq, qy / nq, qz / nq, qw / nq
                T = np.eye(4)
                T[:3, :3] = np.array([
                    [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
                    [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
                    [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)]])
                T[:3, 3] = (g("x"), g("y"), g("z"))
            else:
                T = pose_matrix((g("x"), g("y"), g("z")), (g("roll_deg"), g("pitch_deg"), g("yaw_deg")))
            if ts is not None:
                ts.append(g("timestamp"))
        except (ValueError, IndexError):
            raise ConfigError(str(p), f"row {n + 2}", f"expected numbers, got {r!r}") from None
        if names is not None:
            names.append(Path(r[col[key]].strip()).stem)
        out.append(T)
    return names, (None if ts is None else np.asarray(ts)), np.asarray(out)


def builtins_open(p: Path):
    import builtins
    return builtins.open(p, newline="", encoding="utf-8")


def read_folder(path: str | os.PathLike, spec: LidarSpec, *, poses_csv: str | os.PathLike | None = None,
                name: str | None = None) -> RealSequence:
    """A folder of point clouds (sorted by name): ``.npy`` (N, 3) or (N, >= 4: x, y, z,
    intensity in [0, 1]) or ``.bin`` (float32 N x 4), in the sensor frame (metres); poses from
    ``poses_csv`` (default ``poses.csv`` in the folder, if present; :func:`read_poses_csv`),
    matched by file stem when it has a ``file`` column, else by order."""
    root = Path(path)
    if not root.is_dir():
        raise ConfigError(str(root), None, "not a folder")
    files = sorted([f for f in root.iterdir() if f.suffix in (".npy", ".bin")])
    if not files:
        raise ConfigError(str(root), None, "no .npy or .bin point clouds")
    poses = times = None
    csvp = Path(poses_csv) if poses_csv is not None else (root / "poses.csv" if (root / "poses.csv").is_file() else None)
    if csvp is not None:
        names, ts, P = read_poses_csv(csvp)
        if names is not None:
            by = {n: k for k, n in enumerate(names)}
            missing = [f.name for f in files if f.stem not in by]
            if missing:
                raise ConfigError(str(csvp), "file", f"no pose for {missing[0]} ({len(missing)} clouds without a pose)")
            sel = [by[f.stem] for f in files]
            poses = P[sel]
            times = None if ts is None else ts[sel]
        else:
            if len(P) != len(files):
                raise ConfigError(str(csvp), None, f"{len(P)} poses for {len(files)} clouds")
            poses, times = P, ts

    def load(i: int) -> RealFrame:
        f = files[i]
        if f.suffix == ".npy":
            a = np.load(f, allow_pickle=False)
        else:
            a = np.fromfile(f, "<f4")
            if a.size % 4:
                raise SimgenError(f"{f}: size is not a multiple of 16 bytes (expected float32 x, y, z, intensity)")
            a = a.reshape(-1, 4)
        if a.ndim != 2 or a.shape[1] < 3:
            raise SimgenError(f"{f}: expected an (N, 3) or (N, 4) array, got shape {a.shape}")
        return RealFrame(i, f.stem, a[:, :3].astype(np.float32), spec,
                         intensity=a[:, 3].astype(np.float32) if a.shape[1] > 3 else None, meta={"file": str(f)})

    return RealSequence(name or root.name, spec, len(files), load, poses, times, str(root))
