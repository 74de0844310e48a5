"""The KITTI odometry layout of a simgen dataset (``simgen dataset export-kitti``, ``--kitti``)."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from .atomic import atomic_dir, json_bytes
from .dataset_index import _sha256
from .dataset_reader import open as open_dataset

__all__ = ["SENSOR_FROM_OPTICAL", "export_kitti", "own_kitti"]

# camera optical axes (x right, y down, z forward) in simgen's sensor frame (x forward, y left, z up)
SENSOR_FROM_OPTICAL = np.array([[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def _kitti_row(T: np.ndarray) -> str:
    return " ".join(f"{v:.12e}" for v in np.asarray(T, np.float64)[:3, :4].reshape(-1))


def own_kitti(path: str | os.PathLike) -> bool:
    """True if ``path`` holds a KITTI export :func:`export_kitti` wrote (only its manifest's files)."""
    from .outdir import own_tree

    def check(root: Path, rels: list[str]) -> bool:
        man = json.loads((root / "manifest.json").read_text(encoding="utf-8"))
        return man.get("format") == "kitti-odometry" and set(rels) <= set(man["files"]) | {"manifest.json"}

    return own_tree(check)(Path(path))


def export_kitti(root: str | os.PathLike, out: str | os.PathLike | None = None, *, lidar: str | None = None,
                 camera: str | None = None, noisy_poses: bool = False, overwrite: bool = False) -> Path:
    """Write the KITTI odometry layout of a dataset (default ``DIR/kitti``), one sequence per
    traversal (``sequences/00``, ``01``, ... in order; ``sequences.json`` maps them to names)::

        sequences/00/velodyne/000000.bin   (N, 4) float32 x, y, z, intensity (LiDAR frame)
        sequences/00/labels/000000.label   uint32 (instance << 16 | layer)  (SemanticKITTI)
        sequences/00/image_2/000000.png    the camera's rgb.png (if the rig has a camera)
        sequences/00/poses.txt             camera-0 poses relative to the first frame, 3x4 row-major
        sequences/00/calib.txt             P0..P3 (camera K [I|0]) and Tr (cam0_from_velodyne)
        sequences/00/times.txt             seconds since the sequence's first frame

    Camera 0 is the rig's camera (optical axes x right, y down, z forward) or, with no camera,
    the LiDAR with optical axes. So ``inv(Tr) @ P_i @ Tr`` is LiDAR frame i in LiDAR frame 0, as
    SemanticKITTI tools compute it. ``noisy_poses`` writes the noisy ground truth instead.
    The export is written atomically with a ``manifest.json`` (sizes + sha256) that
    ``simgen dataset verify`` checks. An earlier export at ``out`` is replaced; anything else
    there only with ``overwrite`` (:func:`sim.io.outdir.check_out`; never a dataset).
    """
    from .outdir import check_out, claimed

    ds = open_dataset(root)
    policy = dict(own=own_kitti, overwrite=overwrite)
    check_out(out if out is not None else ds.root / "kitti", command="dataset export-kitti", **policy)
    lidar = lidar or ds._first("lidar")
    try:
        camera = camera or ds._first("camera")
    except KeyError:
        camera = None
    out = Path(out) if out is not None else ds.root / "kitti"
    rig_from_velo = ds.extrinsic(lidar)
    if camera is not None:
        rig_from_cam0 = ds.extrinsic(camera) @ SENSOR_FROM_OPTICAL
        spec = ds.spec(camera)
        K = spec.K
    else:
        rig_from_cam0 = rig_from_velo @ SENSOR_FROM_OPTICAL
        K = np.eye(3)
    Tr = np.linalg.inv(rig_from_cam0) @ rig_from_velo  # cam0_from_velo
    P = np.hstack([K, np.zeros((3, 1))])
    calib = "".join(f"P{k}: " + " ".join(f"{v:.12e}" for v in P.reshape(-1)) + "\n" for k in range(4))
    calib += "Tr: " + _kitti_row(Tr) + "\n"
    files: dict[str, bytes] = {}
    seqs = {}
    for si, name in enumerate(ds.sequences):
        sq = f"{si:02d}"
        sub = ds.sequence(name)
        seqs[sq] = {"name": name, "frames": [f.id for f in sub]}
        W = sub.poses(noisy=noisy_poses) @ rig_from_cam0  # world_from_cam0
        rel = np.linalg.inv(W[0]) @ W
        files[f"sequences/{sq}/poses.txt"] = "".join(_kitti_row(T) + "\n" for T in rel).encode()
        t = sub.timestamps()
        files[f"sequences/{sq}/times.txt"] = "".join(f"{v:.6e}\n" for v in (t - t[0])).encode()
        files[f"sequences/{sq}/calib.txt"] = calib.encode()
        for k, f in enumerate(sub):
            L = f[lidar]
            if "points.bin" in L:
                files[f"sequences/{sq}/velodyne/{k:06d}.bin"] = L.path("points.bin").read_bytes()
            else:  # a compact frame: points derived from the range image (sim.io.compact)
                files[f"sequences/{sq}/velodyne/{k:06d}.bin"] = np.asarray(L.points, "<f4").tobytes()
            if "points.label" in L:
                files[f"sequences/{sq}/labels/{k:06d}.label"] = L.path("points.label").read_bytes()
            elif "points_layer" in L:
                from .lidar_export import pack_semantickitti_label
                files[f"sequences/{sq}/labels/{k:06d}.label"] = pack_semantickitti_label(
                    L.points_layer, L.points_instance, warn=False).astype("<u4").tobytes()
            if camera is not None and "rgb.png" in f[camera]:
                files[f"sequences/{sq}/image_2/{k:06d}.png"] = f[camera].path("rgb.png").read_bytes()
    files["sequences.json"] = json_bytes({"source": str(ds.root.name), "lidar": lidar, "camera": camera,
                                          "noisy_poses": noisy_poses, "sequences": seqs})
    manifest = {"format": "kitti-odometry", "files": {k: {"bytes": len(v), "sha256": _sha256(v)}
                                                      for k, v in sorted(files.items())}}
    with claimed(out, "dataset export-kitti", **policy), atomic_dir(out) as tmp:
        for rel, data in sorted(files.items()):
            p = tmp / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(data)
        (tmp / "manifest.json").write_bytes(json_bytes(manifest))
    return out
