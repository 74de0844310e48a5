"""KITTI odometry: poses, calib, the HDL-64E spec and the sequence reader."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ...errors import ConfigError, SimgenError
from ...sensors.spec import LidarSpec
from .frames import RealFrame, RealSequence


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
    from ...sensors.spec import spec_from_dict
    return spec_from_dict({"name": "kitti-hdl64", "beams": {"min_deg": -25.0, "max_deg": 3.0, "count": 64},
                           "columns": int(columns), "min_range": 0.9, "max_range": 120.0,
                           "source": "RangeNet++ projection convention (fov_up 3, fov_down -25)"}, "kitti-hdl64")


def find_kitti_sequence(path: str | os.PathLike, sequence: str | None = None) -> Path:
    """The sequence folder (the one holding ``velodyne/``) for ``path``: a sequence folder itself,
    or the odometry dataset root (``dataset/`` or ``dataset/sequences/``) with ``sequence`` (``"00"``;
    may be left out when there is only one)."""
    root = Path(path)
    if (root / "velodyne").is_dir():
        if sequence is not None and root.name != sequence:
            raise ConfigError(str(root), None, f"--sequence {sequence} given, but this is sequence folder {root.name}")
        return root
    seqs = root / "sequences" if (root / "sequences").is_dir() else root
    found = sorted(d.name for d in seqs.iterdir() if (d / "velodyne").is_dir()) if seqs.is_dir() else []
    if not found:
        raise ConfigError(str(root), None, "not a KITTI sequence folder (no velodyne/) nor a KITTI odometry dataset "
                          "(no sequences/NN/velodyne/)")
    if sequence is None:
        if len(found) > 1:
            raise ConfigError(str(root), "--sequence", f"the dataset has sequences {', '.join(found)}: pick one")
        sequence = found[0]
    if sequence not in found:
        raise ConfigError(str(root), "--sequence", f"expected one of {', '.join(found)}, got {sequence!r}")
    return seqs / sequence


def kitti_pose_file(seq_dir: Path) -> Path | None:
    """The poses of a KITTI sequence folder: ``SEQ/poses.txt``, else the standard odometry layout's
    ``dataset/poses/NN.txt`` (``SEQ`` = ``dataset/sequences/NN``)."""
    for f in (seq_dir / "poses.txt", seq_dir.parent.parent / "poses" / f"{seq_dir.name}.txt"):
        if f.is_file():
            return f
    return None


def read_kitti_sequence(path: str | os.PathLike, spec: LidarSpec | None = None, *, name: str | None = None,
                        poses: str | os.PathLike | None = None, sequence: str | None = None) -> RealSequence:
    """A KITTI odometry sequence (:func:`find_kitti_sequence`: ``.../sequences/00`` or the dataset
    root with ``sequence``).

    Points: ``velodyne/NNNNNN.bin`` (x, y, z, reflectance; sensor frame). Labels (SemanticKITTI):
    ``labels/NNNNNN.label`` (lower 16 bits). Poses: ``poses`` if given, else :func:`kitti_pose_file`
    (``poses.txt`` or ``dataset/poses/NN.txt``): camera 0, in camera-0 of the first frame, turned
    into LiDAR poses ``inv(Tr) @ P @ Tr`` with ``calib.txt``'s ``Tr`` (LiDAR poses in the first
    LiDAR frame); ``seq.pose_source`` names the file. Times: ``times.txt`` (s). ``spec``: the
    panorama to project into (default :func:`kitti_hdl64_spec`).
    """
    from ..lidar_export import read_kitti_bin, read_semantickitti_label

    root = find_kitti_sequence(path, sequence)
    vdir = root / "velodyne"
    files = sorted(vdir.glob("*.bin"))
    if not files:
        raise ConfigError(str(vdir), None, "no .bin scans")
    spec = spec or kitti_hdl64_spec()
    pose_file = Path(poses) if poses is not None else kitti_pose_file(root)
    if poses is not None and not pose_file.is_file():
        raise ConfigError("--poses", None, f"file not found: {pose_file}")
    P = None
    if pose_file is not None:
        P = read_kitti_poses(pose_file)
        if len(P) != len(files):
            raise ConfigError(str(pose_file), None, f"{len(P)} poses for {len(files)} scans")
        calib = read_kitti_calib(root / "calib.txt") if (root / "calib.txt").is_file() else {}
        if "Tr" in calib:
            Tr = calib["Tr"]
            P = np.linalg.inv(Tr) @ P @ Tr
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

    seq = RealSequence(name or root.name, spec, len(files), load, P, times, str(root))
    seq.pose_source = None if pose_file is None else str(pose_file)
    if times is not None:
        seq.timestamp_source = f"{root / 'times.txt'} (s)"
    return seq
