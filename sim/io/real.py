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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from ..errors import ConfigError, SimgenError
from ..sensors.spec import LidarSpec

__all__ = ["Panorama", "project_points", "RealFrame", "RealSequence", "read_kitti_poses", "read_kitti_calib",
           "read_kitti_sequence", "kitti_hdl64_spec", "spec_from_ouster_metadata", "read_ouster", "read_folder",
           "read_poses_csv", "to_scan_batch", "import_real"]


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
        times = np.array([float(x) for x in (root / "times.txt").read_text().split()])
    ldir = root / "labels"

    def load(i: int) -> RealFrame:
        f = files[i]
        pts = read_kitti_bin(f)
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
                progress: bool = True) -> Path:
    """Write a real sequence as a simgen dataset folder (one sequence, one LiDAR ``sensor``), so
    ``sim.dataset.open`` and the trainers read it like simulated data. Frames without a pose get
    the identity; the dataset's ``config.real`` records the source. Resumable like generation."""
    from ..capture.rig import Rig, RigSensor
    from ..layers import LayerTable
    from .dataset import DatasetWriter
    from .lidar_export import scan_files

    spec = seq.spec
    rig = Rig([RigSensor(sensor, "lidar", spec, np.eye(4), ())], name="real")
    header = {"scene": {"name": f"real:{seq.name}", "seed": 0, "source": seq.source},
              "seed": 0, "mode": "real", "config": {"mode": "real", "source": seq.source, "frames": len(seq)},
              "rig": rig.to_json(), "layers": LayerTable.builtin().to_json()}
    cfg = dict(header["config"])
    cfg.pop("frames")
    w = DatasetWriter(out, header, fingerprint_of={**header, "config": cfg}, overwrite=overwrite)
    it = range(len(seq))
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc="importing", unit="frame")
    for k in it:
        key = {"sequence": seq.name, "sequence_index": k}
        if w.existing(k, key) is not None:
            continue
        f = seq[k]
        sb = to_scan_batch([f], spec)
        files = {f"{sensor}/{n}": b for n, b in scan_files(sb, 0, seed=0, extra_meta={"real": {
            "source": f.meta.get("file", seq.source), "points_in": int(len(f.points))}}).items()}
        pose = sb.poses[0]
        w.write_frame(k, {**key, "timestamp_s": float(f.timestamp if f.timestamp is not None else k),
                          "pose": pose.tolist(), "pose_noisy": None,
                          "sensors": {sensor: {"kind": "lidar", "dir": f"frames/{k:06d}/{sensor}",
                                               "world_from_sensor": pose.tolist(), "returns": int(sb.hit[0].sum())}},
                          "state": {}}, files)
    w.finish(len(seq), stats={"frames": len(seq)})
    return Path(out)
