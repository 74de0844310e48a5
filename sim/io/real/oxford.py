"""Oxford Radar RobotCar velodyne_left/right folders posed from gps/ins.csv."""
from __future__ import annotations

import csv
import math
import os
import warnings
from pathlib import Path

import numpy as np

from ...errors import ConfigError
from ...sensors.spec import LidarSpec
from .folder import builtins_open
from .frames import RealFrame, RealSequence


OXFORD_BASE_TO_FIRE_M = 0.090805
"""Height (m) of the HDL-32E's firing centre above the origin of the Oxford clouds (the
robotcar-dataset-sdk's ``hdl32e_base_to_fire_height``)."""

OXFORD_INS_COLUMNS = ("timestamp", "ins_status", "latitude", "longitude", "altitude", "northing", "easting", "down",
                      "utm_zone", "velocity_north", "velocity_east", "velocity_down", "roll", "pitch", "yaw")
"""The columns of ``gps/ins.csv`` (the SDK's ``interpolate_ins_poses`` reads northing, easting,
down and roll, pitch, yaw); :func:`read_oxford_ins` needs the timestamp and those six."""

_OXFORD_RAW_ROWS = (32, 64, 2, 8)  # raw .png: intensity, range (uint16), angle (uint16), timestamp (int64) rows
_NED_TO_ENU = np.array([[0.0, 1, 0, 0], [1, 0, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]])


def _xyzrpy_matrix(v) -> np.ndarray:
    """4x4 from x, y, z (m) and roll, pitch, yaw (rad), ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (the SDK's
    ``build_se3_transform``)."""
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("ZYX", [v[5], v[4], v[3]]).as_matrix()
    T[:3, 3] = v[:3]
    return T


def read_oxford_ins(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An Oxford ``gps/ins.csv`` -> (timestamps (M,) int64 microseconds, (M, 3) northing, easting,
    down (m, UTM, NED), (M, 3) roll, pitch, yaw (rad)). Columns are found by name in the header
    (:data:`OXFORD_INS_COLUMNS`); timestamps must increase and, where there is a ``utm_zone`` column,
    every row must be in one zone."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(str(p), None, "file not found (expected the Oxford gps/ins.csv)")
    with builtins_open(p) as f:
        rows = [r for r in csv.reader(f) if r and any(c.strip() for c in r)]
    need = ("timestamp", "northing", "easting", "down", "roll", "pitch", "yaw")
    head = [h.strip().lower() for h in rows[0]] if rows else []
    col = {h: i for i, h in enumerate(head)}
    missing = [k for k in need if k not in col]
    if missing:
        raise ConfigError(str(p), "header", f"expected the INS columns {', '.join(need)}; missing {', '.join(missing)}")
    if len(rows) < 3:
        raise ConfigError(str(p), None, "expected a header row and at least two INS rows")
    t = np.zeros(len(rows) - 1, np.int64)
    v = np.zeros((len(rows) - 1, 6))
    for n, r in enumerate(rows[1:]):
        for k in need:
            s = r[col[k]].strip() if col[k] < len(r) else ""
            try:
                if k == "timestamp":
                    t[n] = int(s)
                else:
                    x = float(s)
                    if not math.isfinite(x):
                        raise ValueError
                    v[n, need.index(k) - 1] = x
            except ValueError:
                what = "an integer (microseconds)" if k == "timestamp" else "a finite number"
                raise ConfigError(str(p), f"row {n + 2}", f"column '{k}': expected {what}, got {s!r}") from None
        if n and t[n] <= t[n - 1]:
            raise ConfigError(str(p), f"row {n + 2}", f"timestamp {t[n]} does not increase (previous row {t[n - 1]})")
    if "utm_zone" in col:  # northing/easting restart at a zone boundary: one traversal, one zone
        zones = [r[col["utm_zone"]].strip() if col["utm_zone"] < len(r) else "" for r in rows[1:]]
        first = next((z for z in zones if z), "")
        for n, z in enumerate(zones):
            if z and z != first:
                raise ConfigError(str(p), f"row {n + 2}", f"column 'utm_zone': {z!r} after {first!r}; northing/easting "
                                  "are not continuous across UTM zones (split the traversal at the boundary)")
    return t, v[:, :3], v[:, 3:]


def _interpolate_ins(t_us: np.ndarray, ned: np.ndarray, rpy: np.ndarray, q_us: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """world_ENU_from_INS (K, 4, 4) at the query times (us) and (K,) bool: inside the INS span.
    Position: linear between the two bracketing rows; rotation: slerp (the shorter arc)."""
    from scipy.spatial.transform import Rotation, Slerp

    q = np.asarray(q_us, np.int64)
    inside = (q >= t_us[0]) & (q <= t_us[-1])
    qi = np.clip(q, t_us[0], t_us[-1]) - t_us[0]  # exact integer offsets before going to float
    tr = (t_us - t_us[0]).astype(np.float64)
    k = np.clip(np.searchsorted(tr, qi, side="right") - 1, 0, len(tr) - 2)
    f = (qi - tr[k]) / (tr[k + 1] - tr[k])
    T = np.tile(np.eye(4), (len(q), 1, 1))
    T[:, :3, 3] = ned[k] + f[:, None] * (ned[k + 1] - ned[k])
    T[:, :3, :3] = Slerp(tr, Rotation.from_euler("ZYX", rpy[:, ::-1]))(qi.astype(np.float64)).as_matrix()
    return _NED_TO_ENU @ T, inside


def _oxford_extrinsics(extrinsics, sensor_name: str) -> np.ndarray:
    """ins_from_velodyne (4x4) from None (identity), a 4x4, 6 numbers, a 6-number file or the
    SDK's extrinsics folder (see :func:`read_oxford_velodyne`)."""
    def from_file(f: Path) -> np.ndarray:
        if not f.is_file():
            raise ConfigError(str(f), None, "file not found (an SDK extrinsics folder holds <sensor>.txt and ins.txt)")
        line = next((ln for ln in f.read_text(encoding="utf-8").splitlines() if ln.strip()), "")
        try:
            vals = [float(x) for x in line.replace(",", " ").split()]
        except ValueError:
            vals = []
        if len(vals) != 6:
            raise ConfigError(str(f), "line 1", "expected 6 numbers: x y z (m) roll pitch yaw (rad)")
        return _xyzrpy_matrix(vals)

    if extrinsics is None:
        return np.eye(4)
    if isinstance(extrinsics, (str, os.PathLike)):
        p = Path(extrinsics)
        if p.is_dir():  # SDK layout: stereo_from_<sensor> and stereo_from_ins, as build_pointcloud combines them
            return np.linalg.solve(from_file(p / "ins.txt"), from_file(p / f"{sensor_name}.txt"))
        return from_file(p)
    a = np.asarray(extrinsics, float)
    if a.shape == (6,):
        return _xyzrpy_matrix(a)
    rigid = a.shape == (4, 4) and np.allclose(a[3], [0, 0, 0, 1]) and np.allclose(a[:3, :3].T @ a[:3, :3], np.eye(3), atol=1e-6)
    if not rigid:
        raise ConfigError(None, "extrinsics", f"expected a rigid 4x4 ins_from_velodyne, 6 numbers (x, y, z, roll, "
                          f"pitch, yaw) or a path; got an array of shape {a.shape}")
    return a


def _oxford_sensor_from_velodyne(ins_from_velodyne: np.ndarray) -> np.ndarray:
    """S_from_O (4x4): the Oxford velodyne frame O (z down) into simgen's sensor frame S (see
    :func:`read_oxford_velodyne`)."""
    flip = np.diag([1.0, -1.0, -1.0])  # Rx(pi): z up along the spin axis
    fwd = flip @ ins_from_velodyne[:3, :3].T @ np.array([1.0, 0.0, 0.0])  # vehicle forward (INS x)
    psi = math.atan2(fwd[1], fwd[0]) if math.hypot(fwd[0], fwd[1]) > 1e-9 else 0.0
    c, s = math.cos(psi), math.sin(psi)
    T = np.eye(4)
    T[:3, :3] = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]) @ flip  # Rz(-psi) Rx(pi)
    T[2, 3] = -OXFORD_BASE_TO_FIRE_M
    return T


def _read_oxford_timestamps(path: Path) -> np.ndarray:
    out = []
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines()):
        if not line.strip():
            continue
        try:
            out.append(int(line.split()[0]))
        except ValueError:
            raise ConfigError(str(path), f"line {n + 1}",
                              f"expected '<timestamp_us> <chunk>', got {line.strip()!r}") from None
    if not out:
        raise ConfigError(str(path), None, "no timestamps")
    return np.asarray(out, np.int64)


def _read_oxford_bin(f: Path) -> tuple[np.ndarray, np.ndarray]:
    """An Oxford ``<timestamp>.bin``: float32 4 x N (all x, then all y, z, intensity) -> (N, 3), (N,)."""
    n = f.stat().st_size
    if n % 16:
        raise ConfigError(str(f), None, f"{n} bytes is not a whole number of points (expected float32 4 x N: "
                          "all x, then all y, z, intensity; 16 bytes a point)")
    a = np.fromfile(f, "<f4").reshape(4, -1)
    return a[:3].T, a[3]


def _read_oxford_png(f: Path) -> tuple[np.ndarray, np.ndarray]:
    """An Oxford raw ``<timestamp>.png`` (8-bit, 106 x N: 32 rows intensity, 64 rows uint16 range in
    2 mm, 2 rows uint16 angle in 0.01 deg, 8 rows int64 time; one column a firing) -> points in
    the Oxford frame (N, 3) and raw intensity (N,), returns within 1 m dropped, as the SDK does."""
    from ...sensors import lidar_preset
    from ..atomic import read_png

    try:
        img = read_png(f)
    except Exception as e:  # PIL raises several types on a bad file
        raise ConfigError(str(f), None, f"unreadable PNG ({type(e).__name__})") from None
    if img.dtype != np.uint8 or img.ndim != 2 or img.shape[0] != sum(_OXFORD_RAW_ROWS):
        raise ConfigError(str(f), None, f"expected an 8-bit greyscale {sum(_OXFORD_RAW_ROWS)} x N raw Velodyne scan "
                          f"(32 intensity, 64 range, 2 angle, 8 timestamp rows), got {img.dtype} {img.shape}")
    inten = img[:32].astype(np.float32)
    rng = np.ascontiguousarray(img[32:96].T).view("<u2").T * 0.002  # (32, N) m
    ang = np.ascontiguousarray(img[96:98].T).view("<u2")[:, 0] * (2 * np.pi / 36000.0)  # (N,) rad
    el = -np.radians(np.asarray(lidar_preset("hdl-32e").elevation_deg))[:, None]  # z-down elevation, row 0 = top beam
    valid = rng > 1.0
    xy = np.cos(el) * rng
    pts = np.stack([np.sin(ang)[None] * xy, -np.cos(ang)[None] * xy, np.sin(el) * rng - OXFORD_BASE_TO_FIRE_M], -1)
    return pts[valid], inten[valid]


def read_oxford_velodyne(folder: str | os.PathLike, ins_csv: str | os.PathLike | None = None, *,
                         spec: LidarSpec | None = None, extrinsics=None, name: str | None = None) -> RealSequence:
    """An Oxford Radar RobotCar Velodyne folder (``velodyne_left/`` or ``velodyne_right/``).

    Scans: the timestamps (us) listed in ``<folder>.timestamps`` beside the folder (or inside it);
    each is ``<timestamp>.bin`` (float32 4 x N: all x, then all y, z, intensity) or a raw
    ``<timestamp>.png`` (decoded as the SDK's ``load_velodyne_raw``; returns within 1 m dropped).
    Listed scans without a file, and scans outside the INS time span, are skipped with a warning.
    Points are not motion-compensated; intensity = raw value / 255, clipped to [0, 1].

    Frames: the Oxford clouds are in the velodyne frame O (z down, origin at the sensor base).
    Points are returned in simgen's sensor frame S: O turned z-up about its x axis, then about
    the spin axis so that +x is the vehicle's forward direction (the INS x axis) projected on the
    sensor's horizontal plane, with the origin at the firing centre 0.0908 m up the spin axis
    (:data:`OXFORD_BASE_TO_FIRE_M`). Rows are the beams (the spin axis is kept), column W/2
    looks forward; ``spec`` defaults to the ``hdl-32e`` preset.

    Poses (``ins_csv``, default ``<folder>/../gps/ins.csv`` if it exists): northing, easting, down
    and ``R = Rz(yaw) Ry(pitch) Rx(roll)`` per INS row (UTM, NED, radians) interpolated at each
    scan time (position linear, rotation slerp), then world_from_sensor =
    ``ENU_from_NED @ world_from_INS @ ins_from_velodyne @ O_from_S``: the world is east, north,
    up (x = easting, y = northing, z = -down, UTM metres, so traversals share one frame).
    ``extrinsics`` (ins_from_velodyne; default identity): a 4x4, 6 numbers ``x y z roll pitch
    yaw`` (m, rad), a file with those 6 numbers, or the SDK's ``extrinsics/`` folder, whose
    ``<folder name>.txt`` and ``ins.txt`` (both from the vehicle frame) give
    ``inv(ins.txt) @ <sensor>.txt``.
    """
    from ...sensors import lidar_preset

    root = Path(folder)
    if not root.is_dir():
        raise ConfigError(str(root), None, "not a folder (expected an Oxford velodyne_left/ or velodyne_right/ folder)")
    cands = [root.parent / f"{root.name}.timestamps", root / f"{root.name}.timestamps"]
    tsf = next((c for c in cands if c.is_file()), None)
    if tsf is None:
        raise ConfigError(str(root), None, f"no timestamps file (expected {cands[0]})")
    stamps = _read_oxford_timestamps(tsf)
    found = [next((f for f in (root / f"{t}.bin", root / f"{t}.png") if f.is_file()), None) for t in stamps]
    keep = np.array([f is not None for f in found])
    if not keep.any():
        raise ConfigError(str(root), None, f"none of the {len(stamps)} scans listed in {tsf.name} has a "
                          "<timestamp>.bin or <timestamp>.png file")
    if not keep.all():
        warnings.warn(f"{root}: {int((~keep).sum())} of {len(stamps)} scans listed in {tsf.name} have no "
                      "<timestamp>.bin or .png file; skipped", stacklevel=2)
    spec = spec or lidar_preset("hdl-32e")
    E = _oxford_extrinsics(extrinsics, root.name)
    S_from_O = _oxford_sensor_from_velodyne(E)
    poses = None
    insp = Path(ins_csv) if ins_csv is not None else root.parent / "gps" / "ins.csv"
    if ins_csv is not None or insp.is_file():
        t_ins, ned, rpy = read_oxford_ins(insp)
        W, inside = _interpolate_ins(t_ins, ned, rpy, stamps)
        out = keep & ~inside
        if out.any():
            warnings.warn(f"{root}: {int(out.sum())} scans lie outside the INS time span of {insp} "
                          f"({t_ins[0]}..{t_ins[-1]} us); skipped", stacklevel=2)
        keep &= inside
        if not keep.any():
            raise ConfigError(str(insp), None, f"no scan of {root} lies within the INS time span")
        poses = (W @ E @ np.linalg.inv(S_from_O))[keep]
    files = [f for f, k in zip(found, keep) if k]
    stamps = stamps[keep]
    R, t = S_from_O[:3, :3], S_from_O[:3, 3]

    def load(i: int) -> RealFrame:
        f = files[i]
        pts, inten = _read_oxford_bin(f) if f.suffix == ".bin" else _read_oxford_png(f)
        p = (np.asarray(pts, np.float64) @ R.T + t).astype(np.float32)
        return RealFrame(i, f.stem, p, spec, intensity=np.clip(np.asarray(inten, np.float32) / 255.0, 0, 1),
                         meta={"file": str(f), "timestamp_us": int(stamps[i]), "format": f.suffix[1:]})

    return RealSequence(name or root.name, spec, len(files), load, poses, stamps * 1e-6, str(root))
