"""Real LiDAR data into simgen's panorama/frame format, with the same projection code.

Readers (each returns a :class:`RealSequence` of :class:`RealFrame`):

- :func:`read_kitti_sequence`: a KITTI odometry sequence folder (``velodyne/*.bin``, optional
  ``labels/*.label``, ``poses.txt``, ``calib.txt``, ``times.txt``); poses are turned from
  camera-0 into LiDAR poses with ``Tr``.
- :func:`read_ouster`: an Ouster pcap or OSF recording through ``ouster-sdk`` (optional extra:
  ``pip install ouster-sdk``), its metadata JSON giving the :class:`~sim.sensors.spec.LidarSpec`
  (:func:`spec_from_ouster_metadata`); optional KITTI-format poses.
- :func:`read_folder`: a folder of ``.npy`` (N, 3|4) or ``.bin`` (float32 N x 4) clouds and a
  poses CSV.
- :func:`read_oxford_velodyne`: an Oxford Radar RobotCar ``velodyne_left/`` or ``velodyne_right/``
  folder (``<timestamp_us>.bin`` clouds or raw ``.png`` scans, ``velodyne_left.timestamps``), posed
  from ``gps/ins.csv`` (:func:`read_oxford_ins`) interpolated at the scan times.

Place recognition (:func:`revisit_split`): a sequence that revisits places is split into a
``gallery`` (the frames before the first revisit) and ``query`` (the revisits) by the loop-closure
rule "within ``revisit_m`` metres of a frame at least ``gap_s`` seconds earlier";
:func:`import_real` with ``split=`` writes the two as sequences of one dataset.

Projection (:func:`project_points`): sensor-frame points -> (row, column) of the spec's
panorama (:mod:`sim.sensors.spec`: row 0 = highest beam, column 0 = azimuth +180 deg, clockwise),
by inverting the spec's ray model: the point is moved into the lidar frame, the beam origin
offset is removed at the column's encoder angle, the row is the beam with the nearest elevation
and the column follows from the encoder angle (the azimuth plus the beam's azimuth offset),
shifted by the row's ``column_shift`` for destaggered (Ouster) panoramas;
a few fixed-point iterations settle the coupling of origin offset and encoder angle. A point cast
by simgen along ray (i, j) lands exactly in pixel (i, j), and a real Ouster return in the pixel
of the beam and measurement that produced it. Several points in one pixel: the nearest return
wins. :func:`to_scan_batch` turns projected frames into a :class:`~sim.scan.ScanBatch`, so the
LiDAR exporters and :func:`import_real` (a simgen dataset folder) work on real data unchanged.
"""
from __future__ import annotations

import csv
import json
import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Mapping, Sequence

import numpy as np

from ..errors import ConfigError, SimgenError
from ..sensors.spec import LidarSpec

__all__ = ["Panorama", "project_points", "RealFrame", "RealSequence", "read_kitti_poses", "read_kitti_calib",
           "read_kitti_sequence", "kitti_hdl64_spec", "spec_from_ouster_metadata", "read_ouster", "read_folder",
           "read_poses_csv", "read_oxford_ins", "read_oxford_velodyne", "RevisitSplit", "revisit_split",
           "to_scan_batch", "import_real"]


# ---------------------------------------------------------------------------------------------
# projection
# ---------------------------------------------------------------------------------------------
@dataclass
class Panorama:
    """A projected cloud in the spec's panorama layout.

    range (H, W) float32 metres from the lidar origin (0 = empty); index (H, W) int64 index of
    the point kept in each pixel (-1 = empty); xyz (H, W, 3) float32 sensor-frame points;
    intensity / label (H, W) when given; row / col (N,) pixel of every input point (-1 = outside
    the spec's field of view); kept (N,) bool, True for the point that won its pixel.
    """

    range: np.ndarray
    index: np.ndarray
    xyz: np.ndarray
    row: np.ndarray
    col: np.ndarray
    kept: np.ndarray
    intensity: np.ndarray | None = None
    label: np.ndarray | None = None

    @property
    def valid(self) -> np.ndarray:
        return self.index >= 0

    @property
    def n_valid(self) -> int:
        return int(np.count_nonzero(self.index >= 0))


def _row_lookup(el_deg: np.ndarray):
    """Nearest-beam lookup for descending elevations; returns (row, |error|) per elevation."""
    el = np.asarray(el_deg, float)
    asc = el[::-1]

    def find(e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = np.clip(np.searchsorted(asc, e), 1, len(asc) - 1) if len(asc) > 1 else np.zeros(len(e), int)
        if len(asc) > 1:
            lo, hi = asc[k - 1], asc[k]
            k = np.where(np.abs(e - lo) <= np.abs(e - hi), k - 1, k)
        r = len(el) - 1 - k
        return r, np.abs(e - el[r])
    return find


def project_points(spec: LidarSpec, points: np.ndarray, *, intensity: np.ndarray | None = None,
                   label: np.ndarray | None = None, iterations: int = 4,
                   max_elevation_error_deg: float | None = None) -> Panorama:
    """Project sensor-frame points (N, 3) (x forward, y left, z up, metres) into ``spec``'s
    panorama; the nearest return per pixel is kept (see the module docstring).

    Points farther than ``max_elevation_error_deg`` from the nearest beam's elevation (default:
    half the largest gap between neighbouring beams, 1 deg for single-beam sensors) or outside the
    azimuth field of view are left out (row = col = -1). Zero/NaN points are ignored. Ranges are
    recomputed from the points as the spec defines them (distance from the lidar origin,
    ``beam_origin_offset + distance from the beam origin``).
    """
    p = np.asarray(points, np.float64).reshape(-1, 3)
    N = len(p)
    H, W = spec.shape
    el = np.asarray(spec.elevation_deg, float)
    off = np.zeros(H) if spec.azimuth_offset_deg is None else np.asarray(spec.azimuth_offset_deg, float)
    T = spec.lidar_to_sensor_matrix
    R, t = T[:3, :3], T[:3, 3]
    q = (p - t) @ R  # lidar frame: R^T (p - t)
    n = float(spec.beam_origin_offset_m)
    ok = np.all(np.isfinite(p), axis=1) & (np.linalg.norm(p, axis=1) > 0)
    find = _row_lookup(el)
    if max_elevation_error_deg is None:
        max_elevation_error_deg = 0.5 * float(np.abs(np.diff(el)).max()) + 1e-6 if H > 1 else 1.0
    enc = np.arctan2(q[:, 1], q[:, 0])
    row = np.zeros(N, int)
    v = q
    for _ in range(max(1, iterations)):
        o = np.stack([n * np.cos(enc), n * np.sin(enc), np.zeros(N)], -1)
        v = q - o
        e = np.degrees(np.arctan2(v[:, 2], np.hypot(v[:, 0], v[:, 1])))
        row, err = find(e)
        az = np.arctan2(v[:, 1], v[:, 0])
        enc = az - np.radians(off[row])
    o = np.stack([n * np.cos(enc), n * np.sin(enc), np.zeros(N)], -1)
    v = q - o
    e = np.degrees(np.arctan2(v[:, 2], np.hypot(v[:, 0], v[:, 1])))
    row, err = find(e)
    rng = n + np.linalg.norm(v, axis=1)
    # column from the encoder angle: enc = start + j * step (degrees, lidar frame)
    jf = (np.degrees(enc) - spec.azimuth_start_deg) / spec.azimuth_step_deg
    period = 360.0 / abs(spec.azimuth_step_deg)  # columns per full turn
    if W >= period - 1e-6:  # a full sweep (columns beyond one turn repeat the first ones and stay empty)
        col = np.mod(np.rint(jf), round(period)).astype(int)
    else:  # a partial field of view: wrap into [-(gap / 2), W + gap / 2) before rounding
        gap = period - W
        col = np.rint(np.mod(jf + 0.5 * gap, period) - 0.5 * gap).astype(int)
    inside = (col >= 0) & (col < W)
    if spec.column_shift is not None:  # destaggered panorama: pixel j holds encoder column j - shift
        col = np.where(inside, (col + np.asarray(spec.column_shift, int)[row]) % W, col)
    use = ok & inside & (err <= max_elevation_error_deg)
    row = np.where(use, row, -1)
    col = np.where(use, col, -1)
    idx = np.flatnonzero(use)
    flat = row[idx] * W + col[idx]
    order = np.lexsort((idx, rng[idx], flat))  # by pixel, then range, then input order
    flat_s, idx_s = flat[order], idx[order]
    first = np.ones(len(flat_s), bool)
    first[1:] = flat_s[1:] != flat_s[:-1]
    win_flat, win = flat_s[first], idx_s[first]
    index = np.full(H * W, -1, np.int64)
    index[win_flat] = win
    rimg = np.zeros(H * W, np.float32)
    rimg[win_flat] = rng[win]
    xyz = np.zeros((H * W, 3), np.float32)
    xyz[win_flat] = p[win]
    kept = np.zeros(N, bool)
    kept[win] = True
    out = Panorama(range=rimg.reshape(H, W), index=index.reshape(H, W), xyz=xyz.reshape(H, W, 3),
                   row=row, col=col, kept=kept)
    if intensity is not None:
        ii = np.zeros(H * W, np.float32)
        ii[win_flat] = np.asarray(intensity, np.float32).reshape(-1)[win]
        out.intensity = ii.reshape(H, W)
    if label is not None:
        lab = np.asarray(label).reshape(-1)
        ll = np.zeros(H * W, lab.dtype)
        ll[win_flat] = lab[win]
        out.label = ll.reshape(H, W)
    return out


# ---------------------------------------------------------------------------------------------
# frames and sequences
# ---------------------------------------------------------------------------------------------
@dataclass
class RealFrame:
    """One real scan: ``points`` (N, 3) float32 sensor frame (metres), ``intensity`` (N,) in
    [0, 1] or None, ``label`` (N,) uint16 layer/class ids or None, ``instance`` (N,) or None,
    ``pose`` (4x4 world_from_sensor) or None, ``timestamp`` (s) or None, and ``spec`` (the
    sensor, for :meth:`panorama`). ``meta`` holds reader-specific extras."""

    index: int
    name: str
    points: np.ndarray
    spec: LidarSpec
    intensity: np.ndarray | None = None
    label: np.ndarray | None = None
    instance: np.ndarray | None = None
    pose: np.ndarray | None = None
    timestamp: float | None = None
    meta: dict = field(default_factory=dict)

    def panorama(self, spec: LidarSpec | None = None) -> Panorama:
        """Project into ``spec``'s panorama (default: the frame's own spec)."""
        return project_points(spec or self.spec, self.points, intensity=self.intensity, label=self.label)


class RealSequence(Sequence[RealFrame]):
    """A lazily read sequence of :class:`RealFrame` (``seq[i]`` reads frame i)."""

    def __init__(self, name: str, spec: LidarSpec, n: int, load, poses: np.ndarray | None = None,
                 timestamps: np.ndarray | None = None, source: str = ""):
        self.name = name
        self.spec = spec
        self._n = int(n)
        self._load = load
        self.poses = poses
        self.timestamps = timestamps
        self.source = source

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(self._n))]
        if not -self._n <= i < self._n:
            raise IndexError(i)
        i %= self._n
        f = self._load(i)
        if f.pose is None and self.poses is not None and i < len(self.poses):
            f.pose = self.poses[i]
        if f.timestamp is None and self.timestamps is not None and i < len(self.timestamps):
            f.timestamp = float(self.timestamps[i])
        return f

    def __iter__(self) -> Iterator[RealFrame]:
        for i in range(self._n):
            yield self[i]

    def __repr__(self) -> str:
        return f"RealSequence({self.name!r}, {self._n} frames, {self.spec.name} {self.spec.rows}x{self.spec.columns})"


# ---------------------------------------------------------------------------------------------
# KITTI
# ---------------------------------------------------------------------------------------------
def read_kitti_poses(path: str | os.PathLike) -> np.ndarray:
    """A KITTI pose file: 12 numbers per line (row-major 3x4) -> (N, 4, 4) float64."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(str(p), None, "file not found")
    rows = []
    for n, line in enumerate(p.read_text(encoding="utf-8").splitlines()):
        if not line.strip():
            continue
        try:
            v = [float(x) for x in line.split()]
        except ValueError:
            raise ConfigError(str(p), f"line {n + 1}", "expected 12 numbers") from None
        if len(v) != 12:
            raise ConfigError(str(p), f"line {n + 1}", f"expected 12 numbers (a 3x4 pose), got {len(v)}")
        rows.append(v)
    if not rows:
        raise ConfigError(str(p), None, "no poses")
    P = np.tile(np.eye(4), (len(rows), 1, 1))
    P[:, :3, :4] = np.asarray(rows).reshape(-1, 3, 4)
    return P


def read_kitti_calib(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """A KITTI ``calib.txt``: ``P0``..``P3`` as (3, 4), ``Tr`` (and other 12-number keys) as 4x4."""
    p = Path(path)
    out: dict[str, np.ndarray] = {}
    for n, line in enumerate(p.read_text(encoding="utf-8").splitlines()):
        if ":" not in line:
            continue
        k, v = line.split(":", 1)
        try:
            vals = np.array([float(x) for x in v.split()])
        except ValueError:
            raise ConfigError(str(p), f"line {n + 1}", "expected numbers") from None
        if vals.size != 12:
            continue
        M = vals.reshape(3, 4)
        if k.strip().startswith("P"):
            out[k.strip()] = M
        else:
            T = np.eye(4)
            T[:3] = M
            out[k.strip()] = T
    return out


def kitti_hdl64_spec(columns: int = 2048) -> LidarSpec:
    """A nominal Velodyne HDL-64E panorama for KITTI: 64 rows evenly from +3 to -25 deg, the
    RangeNet++/SemanticKITTI range-image convention (fov_up 3, fov_down -25, 64 x 2048), 0.9-120 m.
    The real beams are not exactly evenly spaced: a few points share a pixel (nearest kept)."""
    from ..sensors.spec import spec_from_dict
    return spec_from_dict({"name": "kitti-hdl64", "beams": {"min_deg": -25.0, "max_deg": 3.0, "count": 64},
                           "columns": int(columns), "min_range": 0.9, "max_range": 120.0,
                           "source": "RangeNet++ projection convention (fov_up 3, fov_down -25)"}, "kitti-hdl64")


def read_kitti_sequence(path: str | os.PathLike, spec: LidarSpec | None = None, *, name: str | None = None
                        ) -> RealSequence:
    """A KITTI odometry sequence folder (``.../sequences/00``).

    Points: ``velodyne/NNNNNN.bin`` (x, y, z, reflectance; sensor frame). Labels (SemanticKITTI):
    ``labels/NNNNNN.label`` (lower 16 bits). Poses: ``poses.txt`` (camera 0, in camera-0 of the
    first frame) turned into LiDAR poses ``inv(Tr) @ P @ Tr`` with ``calib.txt``'s ``Tr``
    (LiDAR poses in the first LiDAR frame); times: ``times.txt`` (s). ``spec``: the panorama to
    project into (default :func:`kitti_hdl64_spec`).
    """
    from .lidar_export import read_kitti_bin, read_semantickitti_label

    root = Path(path)
    vdir = root / "velodyne"
    if not vdir.is_dir():
        raise ConfigError(str(root), None, "not a KITTI sequence folder (no velodyne/)")
    files = sorted(vdir.glob("*.bin"))
    if not files:
        raise ConfigError(str(vdir), None, "no .bin scans")
    spec = spec or kitti_hdl64_spec()
    poses = None
    if (root / "poses.txt").is_file():
        poses = read_kitti_poses(root / "poses.txt")
        if len(poses) != len(files):
            raise ConfigError(str(root / "poses.txt"), None, f"{len(poses)} poses for {len(files)} scans")
        calib = read_kitti_calib(root / "calib.txt") if (root / "calib.txt").is_file() else {}
        if "Tr" in calib:
            Tr = calib["Tr"]
            poses = np.linalg.inv(Tr) @ poses @ Tr
    times = None
    if (root / "times.txt").is_file():
        try:
            times = np.array([float(x) for x in (root / "times.txt").read_text().split()])
        except ValueError:
            raise ConfigError(str(root / "times.txt"), None, "expected one time (s) per line") from None
        if len(times) != len(files):
            raise ConfigError(str(root / "times.txt"), None, f"{len(times)} times for {len(files)} scans")
    ldir = root / "labels"

    def load(i: int) -> RealFrame:
        f = files[i]
        try:
            pts = read_kitti_bin(f)
        except ValueError:
            raise ConfigError(str(f), None, f"{f.stat().st_size} bytes is not a whole number of points "
                              "(expected float32 x, y, z, reflectance: 16 bytes a point)") from None
        lab = None
        lf = ldir / (f.stem + ".label")
        inst = None
        if lf.is_file():
            lab, inst = read_semantickitti_label(lf)
            if len(lab) != len(pts):
                raise SimgenError(f"{lf}: {len(lab)} labels for {len(pts)} points")
        return RealFrame(i, f.stem, pts[:, :3].copy(), spec, intensity=pts[:, 3].copy(), label=lab, instance=inst,
                         meta={"file": str(f)})

    return RealSequence(name or root.name, spec, len(files), load, poses, times, str(root))


# ---------------------------------------------------------------------------------------------
# Ouster
# ---------------------------------------------------------------------------------------------
def _ouster_meta_dict(meta) -> dict:
    if isinstance(meta, (str, os.PathLike)):
        p = Path(meta)
        if not p.is_file():
            raise ConfigError(str(p), None, "file not found")
        try:
            return json.loads(p.read_text(encoding="utf-8"))
        except ValueError as e:
            raise ConfigError(str(p), None, f"unreadable JSON ({e})") from None
    if isinstance(meta, dict):
        return meta
    # an ouster.sdk SensorInfo
    return json.loads(meta.to_json_string()) if hasattr(meta, "to_json_string") else json.loads(meta.updated_metadata_string())


def spec_from_ouster_metadata(meta, *, min_range: float = 0.3, max_range: float = 120.0) -> LidarSpec:
    """A :class:`LidarSpec` from Ouster sensor metadata (a JSON path, its dict, or an
    ``ouster.sdk`` SensorInfo): beam altitude/azimuth angles, beam origin offset (mm -> m),
    lidar_to_sensor_transform (mm -> m), columns per frame and frame rate. Both the flat (fw 2.x)
    and the nested (``beam_intrinsics``, ``lidar_data_format``, ``config_params``) layouts work."""
    d = _ouster_meta_dict(meta)
    bi = d.get("beam_intrinsics", d)
    try:
        alt = [float(a) for a in bi["beam_altitude_angles"]]
        az = [float(a) for a in bi["beam_azimuth_angles"]]
    except (KeyError, TypeError, ValueError):
        raise ConfigError(None, "beam_intrinsics", "Ouster metadata without beam_altitude_angles / beam_azimuth_angles") from None
    n_mm = float(bi.get("lidar_origin_to_beam_origin_mm", d.get("lidar_origin_to_beam_origin_mm", 0.0)))
    l2s = bi.get("lidar_to_sensor_transform") or d.get("lidar_to_sensor_transform") \
        or (d.get("lidar_intrinsics") or {}).get("lidar_to_sensor_transform")
    T = np.eye(4) if l2s is None else np.asarray(l2s, float).reshape(4, 4).copy()
    T[:3, 3] *= 1e-3
    fmt = d.get("lidar_data_format") or d.get("data_format") or {}
    cols = fmt.get("columns_per_frame")
    mode = d.get("lidar_mode") or (d.get("config_params") or {}).get("lidar_mode") or ""
    if cols is None and "x" in str(mode):
        cols = int(str(mode).split("x")[0])
    if cols is None:
        raise ConfigError(None, "lidar_mode", "Ouster metadata without columns_per_frame / lidar_mode")
    rate = float(str(mode).split("x")[1]) if "x" in str(mode) else 10.0
    order = np.argsort(-np.asarray(alt), kind="stable")
    prod = str(d.get("prod_line") or (d.get("sensor_info") or {}).get("prod_line") or "ouster").lower()
    if not np.all(order == np.arange(len(alt))):
        raise ConfigError(None, "beam_altitude_angles", "expected beams in descending elevation (Ouster order)")
    shift = fmt.get("pixel_shift_by_row")
    if shift is None or len(shift) != len(alt):  # older metadata: derive it as Ouster does
        from ..sensors.presets import ouster_pixel_shift
        shift = ouster_pixel_shift(az, int(cols))
    return LidarSpec(name=prod.replace(" ", "-"), elevation_deg=tuple(alt), azimuth_offset_deg=tuple(-a for a in az),
                     column_shift=tuple(int(v) for v in shift), columns=int(cols), azimuth_start_deg=0.0, azimuth_step_deg=-360.0 / int(cols),
                     min_range=min_range, max_range=max_range, rate_hz=rate,
                     beam_origin_offset_m=n_mm * 1e-3, lidar_to_sensor=tuple(T.ravel().tolist()),
                     source="Ouster metadata").validate()


def _ouster_sdk():
    try:
        from ouster.sdk import core, open_source
    except ImportError:
        raise SimgenError("reading Ouster recordings needs ouster-sdk: pip install ouster-sdk") from None
    return core, open_source


def read_ouster(recording: str | os.PathLike, meta: str | os.PathLike | None = None, *,
                poses: str | os.PathLike | np.ndarray | None = None, spec: LidarSpec | None = None,
                name: str | None = None) -> RealSequence:
    """An Ouster pcap/OSF recording via ouster-sdk (frames are read once, on first access).

    Points: ouster-sdk's ``XYZLut`` (sensor frame, metres) of every pixel with ``RANGE > 0``;
    intensity: ``REFLECTIVITY / 255`` (or ``SIGNAL`` scaled, if no reflectivity); timestamp: the
    first valid column's (s); ``meta["valid_returns"]``: the number of pixels with RANGE > 0.
    ``poses``: KITTI-format pose file (or (N, 4, 4)) for the frames. ``spec`` defaults to
    :func:`spec_from_ouster_metadata` of the recording's metadata.
    """
    core, open_source = _ouster_sdk()
    rec = Path(recording)
    if not rec.is_file():
        raise ConfigError(str(rec), None, "file not found")
    kw = {"meta": [str(meta)]} if meta is not None else {}
    try:
        src = open_source(str(rec), **kw)
    except Exception as e:  # ouster-sdk raises many types on bad files
        raise SimgenError(f"{rec}: cannot open with ouster-sdk ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})") from None
    info = src.sensor_info[0] if hasattr(src, "sensor_info") else src.metadata
    if spec is None:
        spec = spec_from_ouster_metadata(meta if meta is not None else info)
    lut = core.XYZLut(info)
    frames: list[RealFrame] = []
    for k, scans in enumerate(src):
        # ouster-sdk >= 0.14 yields a FrameSet/list per frame (one scan per sensor), older a LidarScan
        scan = scans[0] if (isinstance(scans, (list, tuple)) or type(scans).__name__ == "FrameSet") else scans
        if scan is None:
            continue
        fields = list(scan.fields)
        rng_mm = scan.field(core.ChanField.RANGE)
        valid = rng_mm > 0
        xyz = lut(scan)
        inten = None
        if "REFLECTIVITY" in fields:
            inten = scan.field(core.ChanField.REFLECTIVITY).astype(np.float32) / 255.0
        elif "SIGNAL" in fields:
            s = scan.field(core.ChanField.SIGNAL).astype(np.float32)
            inten = np.clip(s / max(float(s.max()), 1.0), 0, 1)
        ts = np.asarray(scan.timestamp)
        tv = ts[ts > 0]
        frames.append(RealFrame(len(frames), f"{len(frames):06d}", xyz[valid].astype(np.float32), spec,
                                intensity=None if inten is None else inten[valid],
                                timestamp=float(tv[0]) * 1e-9 if tv.size else None,
                                meta={"valid_returns": int(np.count_nonzero(valid)), "frame_id": int(scan.frame_id),
                                      "staggered_pixel": np.flatnonzero(valid.ravel()).astype(np.int64),
                                      "source": str(rec)}))
    if hasattr(src, "close"):
        src.close()
    P = None
    if poses is not None:
        P = read_kitti_poses(poses) if isinstance(poses, (str, os.PathLike)) else np.asarray(poses, float)
        if len(P) < len(frames):
            raise ConfigError(str(poses), None, f"{len(P)} poses for {len(frames)} frames")
    return RealSequence(name or rec.stem, spec, len(frames), lambda i: frames[i], P, None, str(rec))


# ---------------------------------------------------------------------------------------------
# generic folder
# ---------------------------------------------------------------------------------------------
def read_poses_csv(path: str | os.PathLike) -> tuple[list[str] | None, np.ndarray | None, np.ndarray]:
    """A poses CSV with a header row -> (file stems or None, timestamps or None, (N, 4, 4)).

    Columns: optional ``file`` (or ``frame``), optional ``timestamp`` (s), then one of
    ``x,y,z,qx,qy,qz,qw`` (unit quaternion), ``x,y,z,roll_deg,pitch_deg,yaw_deg`` (R = Rz Ry Rx)
    or the 12 entries ``m00 .. m23`` of the row-major 3x4 world_from_sensor.
    """
    from ..transforms import pose_matrix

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


# ---------------------------------------------------------------------------------------------
# Oxford Radar RobotCar
# ---------------------------------------------------------------------------------------------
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
    from ..sensors import lidar_preset
    from .atomic import read_png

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
    from ..sensors import lidar_preset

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


# ---------------------------------------------------------------------------------------------
# place recognition: gallery / query by revisits
# ---------------------------------------------------------------------------------------------
@dataclass
class RevisitSplit:
    """A gallery/query split of a sequence by :func:`revisit_split`: ``gallery`` and ``query``
    are frame indices of the sequence (ascending), disjoint; ``first_revisit_s`` is the time (s)
    of the first revisit; frames after it that revisit no gallery frame are in neither."""

    gallery: np.ndarray
    query: np.ndarray
    gap_s: float
    revisit_m: float
    first_revisit_s: float
    n_frames: int

    @property
    def left_out(self) -> int:
        """Frames in neither set (recorded after the first revisit, but no revisit of the gallery)."""
        return self.n_frames - len(self.gallery) - len(self.query)

    def sequences(self) -> dict[str, np.ndarray]:
        return {"gallery": self.gallery, "query": self.query}

    def to_json(self) -> dict:
        return {"method": "revisit", "gap_s": float(self.gap_s), "revisit_m": float(self.revisit_m),
                "first_revisit_s": float(self.first_revisit_s), "gallery": len(self.gallery),
                "query": len(self.query), "left_out": self.left_out}


def revisit_split(seq: RealSequence, *, gap_s: float = 30.0, revisit_m: float = 5.0) -> RevisitSplit:
    """Split a posed, timed sequence into gallery and query by revisits (loop closures).

    With sensor positions p (m, the poses' translations, 3D distance) and times t (s): frame i
    *revisits* when some frame j has ``t_j <= t_i - gap_s`` and ``|p_i - p_j| <= revisit_m``.
    With t0 the time of the first revisiting frame, the gallery is every frame with ``t < t0``
    and the queries are the frames with ``t >= t0`` that revisit a gallery frame (so each query
    has a gallery frame within ``revisit_m`` recorded at least ``gap_s`` earlier). Defaults: 30 s
    (no frame of one pass matches itself) and 5 m (a common KITTI loop-closure positive).
    """
    from scipy.spatial import cKDTree

    if not (math.isfinite(gap_s) and gap_s > 0):
        raise ConfigError(None, "--split-revisit", f"the time gap must be a number of seconds > 0, got {gap_s}")
    if not (math.isfinite(revisit_m) and revisit_m > 0):
        raise ConfigError(None, "--revisit-m", f"the revisit distance must be a number of metres > 0, got {revisit_m}")
    if seq.poses is None or len(seq.poses) != len(seq):
        raise ConfigError(seq.source or seq.name, None,
                          "a revisit split needs a pose per frame (KITTI poses.txt, Oxford ins.csv)")
    if seq.timestamps is None or len(seq.timestamps) != len(seq):
        raise ConfigError(seq.source or seq.name, None, "a revisit split needs a time per frame (KITTI times.txt)")
    p = np.asarray(seq.poses, np.float64)[:, :3, 3]
    t = np.asarray(seq.timestamps, np.float64)

    def earliest(tree: cKDTree, times: np.ndarray, idx: np.ndarray) -> np.ndarray:
        nb = tree.query_ball_point(p[idx], r=revisit_m)
        return np.array([times[v].min() if len(v) else np.inf for v in nb])

    all_idx = np.arange(len(seq))
    rev = earliest(cKDTree(p), t, all_idx) <= t - gap_s
    if not rev.any():
        raise ConfigError(seq.source or seq.name, None, f"no revisit: no frame lies within {revisit_m:g} m of a frame "
                          f"recorded at least {gap_s:g} s earlier")
    t0 = float(t[rev].min())
    gallery = np.flatnonzero(t < t0)
    later = np.flatnonzero(t >= t0)
    hit = earliest(cKDTree(p[gallery]), t[gallery], later) <= t[later] - gap_s
    return RevisitSplit(gallery, later[hit], float(gap_s), float(revisit_m), t0, len(seq))


# ---------------------------------------------------------------------------------------------
# into simgen formats
# ---------------------------------------------------------------------------------------------
def to_scan_batch(frames: Sequence[RealFrame], spec: LidarSpec | None = None):
    """Project frames into one :class:`~sim.scan.ScanBatch` (poses: the frames' or identity;
    normals 0; instance 0 unless the frames carry instances)."""
    from ..scan import ScanBatch

    frames = list(frames)
    if not frames:
        raise ConfigError(None, "frames", "no frames")
    spec = spec or frames[0].spec
    H, W = spec.shape
    N = len(frames)
    rng = np.zeros((N, H, W), np.float32)
    pts = np.zeros((N, H, W, 3), np.float32)
    inten = np.zeros((N, H, W), np.float32)
    lab = np.zeros((N, H, W), np.uint16)
    inst = np.zeros((N, H, W), np.uint32)
    poses = np.tile(np.eye(4), (N, 1, 1))
    for k, f in enumerate(frames):
        pan = project_points(spec, f.points, intensity=f.intensity, label=f.label)
        rng[k], pts[k] = pan.range, pan.xyz
        if pan.intensity is not None:
            inten[k] = np.clip(pan.intensity, 0, 1)
        if pan.label is not None:
            lab[k] = pan.label.astype(np.uint16)
        if f.instance is not None:
            ii = np.zeros(H * W, np.uint32)
            v = pan.index.ravel() >= 0
            ii[v] = np.asarray(f.instance).reshape(-1)[pan.index.ravel()[v]]
            inst[k] = ii.reshape(H, W)
        if f.pose is not None:
            poses[k] = f.pose
    return ScanBatch(spec=spec, poses=poses, range=rng, points=pts, normal=np.zeros_like(pts), intensity=inten,
                     label=lab, instance=inst, hit=rng > 0, seed=0)


def import_real(seq: RealSequence, out: str | os.PathLike, *, sensor: str = "lidar", overwrite: bool = False,
                progress: bool = True, split: RevisitSplit | Mapping[str, Sequence[int]] | None = None) -> Path:
    """Write a real sequence as a simgen dataset folder (one LiDAR ``sensor``), so
    ``sim.dataset.open`` and the trainers read it like simulated data. Frames without a pose get
    the identity; the dataset's ``config.real`` records the source. Resumable like generation.

    ``split``: a :class:`RevisitSplit` (sequences ``gallery`` and ``query``) or a mapping of
    sequence name -> frame indices of ``seq`` (disjoint) writes those sequences, in that order,
    each frame recording its ``source_index``; default: all frames as one sequence ``seq.name``.
    """
    from ..capture.rig import Rig, RigSensor
    from ..layers import LayerTable
    from .dataset import DatasetWriter
    from .lidar_export import scan_files

    if split is None:
        plan = [(seq.name, k, k) for k in range(len(seq))]
    else:
        groups = split.sequences() if isinstance(split, RevisitSplit) else split
        plan, seen = [], set()
        for sname, idx in groups.items():
            for j, k in enumerate(np.asarray(idx, np.int64).reshape(-1).tolist()):
                if not 0 <= k < len(seq):
                    raise ConfigError(None, f"split.{sname}", f"frame {k} is not in the sequence ({len(seq)} frames)")
                if k in seen:
                    raise ConfigError(None, f"split.{sname}", f"frame {k} is in more than one sequence")
                seen.add(k)
                plan.append((str(sname), j, k))
        if not plan:
            raise ConfigError(None, "split", "no frames selected")
    spec = seq.spec
    rig = Rig([RigSensor(sensor, "lidar", spec, np.eye(4), ())], name="real")
    config = {"mode": "real", "source": seq.source, "frames": len(plan)}
    if split is not None:
        config["split"] = split.to_json() if isinstance(split, RevisitSplit) else \
            {"method": "given", "sequences": {str(n): len(v) for n, v in groups.items()}}
    header = {"scene": {"name": f"real:{seq.name}", "seed": 0, "source": seq.source},
              "seed": 0, "mode": "real", "config": config,
              "rig": rig.to_json(), "layers": LayerTable.builtin().to_json()}
    cfg = dict(header["config"])
    cfg.pop("frames")
    w = DatasetWriter(out, header, fingerprint_of={**header, "config": cfg}, overwrite=overwrite)
    it = range(len(plan))
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc="importing", unit="frame")
    for n in it:
        sname, j, k = plan[n]
        key = {"sequence": sname, "sequence_index": j}
        if split is not None:
            key["source_index"] = k
        if w.existing(n, key) is not None:
            continue
        f = seq[k]
        sb = to_scan_batch([f], spec)
        files = {f"{sensor}/{m}": b for m, b in scan_files(sb, 0, seed=0, extra_meta={"real": {
            "source": f.meta.get("file", seq.source), "points_in": int(len(f.points))}}).items()}
        pose = sb.poses[0]
        w.write_frame(n, {**key, "timestamp_s": float(f.timestamp if f.timestamp is not None else k),
                          "pose": pose.tolist(), "pose_noisy": None,
                          "sensors": {sensor: {"kind": "lidar", "dir": f"frames/{n:06d}/{sensor}",
                                               "world_from_sensor": pose.tolist(), "returns": int(sb.hit[0].sum())}},
                          "state": {}}, files)
    stats = {"frames": len(plan)}
    if split is not None:
        names = [q[0] for q in plan]
        stats["sequences"] = {sname: names.count(sname) for sname in dict.fromkeys(names)}
    w.finish(len(plan), stats=stats)
    return Path(out)
