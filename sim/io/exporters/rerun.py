"""Rerun recording (``simgen dataset export-rerun DIR --out OUT``; ``rerun-sdk``): ``OUT/recording.rrd``.

Timelines ``frame`` (the frame index) and ``capture_time`` (the frame's ``timestamp_s``, as a
duration). Entities, world frame z-up (``world`` is ``RIGHT_HAND_Z_UP``):

- ``world/SEQUENCE/trajectory`` and ``.../trajectory_noisy``: the rig positions so far (line strips)
- ``world/SEQUENCE/rig``: the rig pose (Transform3D); ``.../rig/LIDAR/points``: the scan in the
  LiDAR's frame (the static rig_from_sensor transform above it), ``class_ids`` = layer ids with
  the layer table as the annotation context (names and colours)
- ``world/SEQUENCE/rig/CAMERA``: the camera in its OpenCV frame (``RDF``), Pinhole (K, resolution),
  ``.../image`` (RGB) and ``.../labels`` (SegmentationImage of layer ids)
- ``world/SEQUENCE/boxes``: the frame's 3D boxes (world centres, half sizes, rotations, class ids)

The wall-clock ``log_time``/``log_tick`` timelines are off and the recording id is the dataset's
fingerprint, so the same dataset gives the same recording *contents* (the tests compare two
exports through rerun's dataframe API). The file's bytes still differ between runs, and
rerun-sdk 0.46 offers no way around it: every row id, chunk id and the store-info message's id
is a TUID taken from the clock, and the footer's chunk manifest lists its columns in hash-map
order (random per process). Row and chunk ids can be rewritten through ``rerun.chunk`` but
the store-info id and the manifest's order cannot, short of patching the file's bytes.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ...errors import ConfigError
from . import sensors_of

NAME = "rerun"
FORMAT = "simgen-export-rerun"
REQUIRES = ("rerun",)


def check(ds, **_opts) -> None:
    if not ds.sensor_names:
        raise ConfigError(str(ds.root), "rig", "the dataset has no sensors to record")


def write(ds, tmp: Path, **_opts) -> str:
    import rerun as rr
    from scipy.spatial.transform import Rotation

    from ...labelers import read_labels
    from ...labelers._geometry import BODY_FROM_OPTICAL, rigid_rotation
    from ..atomic import read_png
    from ._points import scan_points

    def transform(T):
        return rr.Transform3D(translation=np.asarray(T[:3, 3], float),
                              mat3x3=rigid_rotation(np.asarray(T[:3, :3], float)))

    rid = str(ds.info.get("fingerprint") or ds.root.name)[:32]
    rec = rr.RecordingStream("simgen", recording_id=rid, send_properties=False)
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    path = tmp / "recording.rrd"
    rec.save(str(path))
    lt = ds.layers
    rec.log("/", rr.AnnotationContext([(l.id, l.name, tuple(l.color)) for l in lt]), static=True)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    lids, cams = sensors_of(ds, "lidar"), sensors_of(ds, "camera")
    n = 0
    for seq in ds.sequences:
        sub = ds.sequence(seq)
        base = f"world/{seq or 'sequence'}"
        for s in lids:
            rec.log(f"{base}/rig/{s}", transform(ds.extrinsic(s)), static=True)
        for c in cams:
            spec = ds.spec(c)
            rec.log(f"{base}/rig/{c}", transform(ds.extrinsic(c) @ BODY_FROM_OPTICAL), static=True)
            rec.log(f"{base}/rig/{c}", rr.Pinhole(image_from_camera=spec.K, resolution=[spec.width, spec.height],
                                                  camera_xyz=rr.ViewCoordinates.RDF), static=True)
        xyz = sub.positions()
        noisy = sub.positions(noisy=True) if any(f.pose_noisy is not None for f in sub) else None
        for k, f in enumerate(sub):
            rec.set_time("frame", sequence=f.index)
            rec.set_time("capture_time", duration=float(f.timestamp))
            rec.log(f"{base}/rig", transform(f.pose))
            rec.log(f"{base}/trajectory", rr.LineStrips3D([xyz[:k + 1]], colors=[(255, 200, 0)]))
            if noisy is not None:
                rec.log(f"{base}/trajectory_noisy", rr.LineStrips3D([noisy[:k + 1]], colors=[(255, 80, 80)]))
            for s in lids:
                p = scan_points(ds, f, s)
                rec.log(f"{base}/rig/{s}/points", rr.Points3D(p["xyz"], class_ids=p["label"], radii=0.03))
            for c in cams:
                sd = f[c]
                if "rgb.png" in sd:
                    rec.log(f"{base}/rig/{c}/image", rr.Image(read_png(sd.path("rgb.png"))))
                if "semantic.png" in sd:
                    rec.log(f"{base}/rig/{c}/labels", rr.SegmentationImage(read_png(sd.path("semantic.png"))))
            boxes = (read_labels(f) or {}).get("boxes_3d") or []
            if boxes:
                q = Rotation.from_matrix(np.array([b["world"]["rotation"] for b in boxes], float)).as_quat()
                rec.log(f"{base}/boxes", rr.Boxes3D(centers=[b["world"]["center"] for b in boxes],
                                                    half_sizes=[np.asarray(b["world"]["size"]) / 2 for b in boxes],
                                                    quaternions=[rr.Quaternion(xyzw=v) for v in q],
                                                    class_ids=[b["layer"] for b in boxes],
                                                    labels=[str(b["instance"]) for b in boxes]))
            n += 1
    rec.flush()
    rec.disconnect()
    return f"{n} frames in recording.rrd"
