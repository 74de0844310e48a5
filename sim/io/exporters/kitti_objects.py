"""KITTI object-detection layout (``simgen dataset export-kitti DIR --objects --out OUT``).

Layout (frames numbered 000000.. over the whole dataset; ``frames.json`` maps each number to
its simgen frame id and sequence)::

    OUT/training/image_2/000000.png     camera 0's rgb.png
    OUT/training/velodyne/000000.bin    (N, 4) float32 x, y, z, intensity, LiDAR frame
    OUT/training/calib/000000.txt       P0..P3, R0_rect, Tr_velo_to_cam, Tr_imu_to_cam (the frame's calib.txt)
    OUT/training/label_2/000000.txt     one object per line (below)

Label line (the KITTI devkit's 15 fields): ``type truncated occluded alpha x1 y1 x2 y2 h w l
x y z rotation_y``. ``type``: the instance's class layer (``car`` -> ``Car``, ``person`` ->
``Pedestrian``, any other layer its name capitalised); ``truncated`` (0..1) and ``occluded``
(0 fully visible, 1 partly, 2 largely occluded) from the camera's 2D labels; ``bbox``: the
visible box in pixel coordinates (left, top, right, bottom: the mask's extreme pixel indices);
``h w l`` (m), ``x y z`` (the box's bottom centre in camera 0, m) and ``rotation_y``/``alpha``
(rad) from the labels' ``boxes_3d[].kitti`` (camera 0 = the rig's first camera, see
:mod:`sim.labelers.calib`). An object is listed when it has pixels in camera 0 and its centre
lies in front of the camera. ``classes``: only these layer names (default all).
"""
from __future__ import annotations

import json
from pathlib import Path

from ...errors import ConfigError
from . import need_labels, sensors_of

NAME = "kitti_objects"
FORMAT = "kitti-object"
REQUIRES: tuple[str, ...] = ()
KITTI_TYPES = {"car": "Car", "person": "Pedestrian"}


def check(ds, classes=None, **_opts) -> None:
    if not sensors_of(ds, "camera"):
        raise ConfigError(str(ds.root), "rig", "the KITTI object layout needs a camera (image_2, P2), and the "
                          "dataset has none")
    if not sensors_of(ds, "lidar"):
        raise ConfigError(str(ds.root), "rig", "the KITTI object layout needs a LiDAR (velodyne), and the "
                          "dataset has none")
    need_labels(ds, "3D boxes", labeler=("boxes2d", "boxes3d", "calib"))
    from .coco import _class_ids
    _class_ids(ds, classes)


def kitti_type(layer_name: str) -> str:
    return KITTI_TYPES.get(layer_name, layer_name[:1].upper() + layer_name[1:])


def label_lines(lab: dict, camera: str, keep: set[int] | None = None) -> list[str]:
    """The label_2 lines of one frame's labels."""
    b2 = {r["instance"]: r for r in (lab.get("boxes_2d") or {}).get(camera, [])}
    names = lab.get("instances") or {}
    lines = []
    for b in lab.get("boxes_3d") or []:
        k = b.get("kitti")
        r = b2.get(b["instance"])
        if k is None or r is None or k.get("camera") != camera or k["center"][2] <= 0:  # things only
            continue
        if keep is not None and b["layer"] not in keep:
            continue
        x0, y0, x1, y1 = r["visible_box"]
        h, w, l = k["dimensions"]
        x, y, z = k["location"]
        typ = kitti_type(names.get(str(b["instance"]), {}).get("layer_name", k["type"]))
        vals = [r["truncation"], r["occlusion_level"], k["alpha"], x0, y0, x1 - 1, y1 - 1, h, w, l, x, y, z,
                k["rotation_y"]]
        lines.append(f"{typ} {vals[0]:.2f} {int(vals[1])} " + " ".join(f"{v:.2f}" for v in vals[2:]))
    return lines


def write(ds, tmp: Path, classes=None, **_opts) -> str:
    import shutil

    from ...labelers import read_labels
    from .coco import _class_ids

    keep = _class_ids(ds, classes)
    cam = sensors_of(ds, "camera")[0]
    lid = sensors_of(ds, "lidar")[0]
    root = tmp / "training"
    for sub in ("image_2", "velodyne", "calib", "label_2"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    index, n_obj = {}, 0
    for k, f in enumerate(ds):
        name = f"{k:06d}"
        lab = read_labels(f) or {}
        lines = label_lines(lab, cam, keep)
        n_obj += len(lines)
        (root / "label_2" / f"{name}.txt").write_text("".join(l + "\n" for l in lines))
        shutil.copyfile(ds.root / "frames" / f.id / "calib.txt", root / "calib" / f"{name}.txt")
        if "points.bin" in f[lid]:
            shutil.copyfile(f[lid].path("points.bin"), root / "velodyne" / f"{name}.bin")
        else:  # a compact frame: the points derived from its range image (sim.io.compact)
            import numpy as np
            (root / "velodyne" / f"{name}.bin").write_bytes(np.asarray(f[lid].points, "<f4").tobytes())
        if "rgb.png" in f[cam]:
            shutil.copyfile(f[cam].path("rgb.png"), root / "image_2" / f"{name}.png")
        index[name] = {"frame": f.id, "sequence": f.sequence, "timestamp_s": f.timestamp}
    (tmp / "frames.json").write_text(json.dumps({"camera": cam, "lidar": lid, "frames": index}, sort_keys=True,
                                                indent=1) + "\n")
    return f"{len(ds)} frames, {n_obj} objects"
