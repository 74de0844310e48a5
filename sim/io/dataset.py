"""The simgen dataset folder: writer (atomic, resumable), verifier, KITTI export and the reader.

Layout::

    DIR/
      dataset.json        format, version, scene, seed, config, sensor calibrations (rig),
                          layer table, per-rule statistics, frame count, sha256 of the index
      frames.jsonl        one JSON object per line, one line per frame, in frame order
      frames/000000/      one folder per frame, one sub-folder per sensor:
        frame.json        this frame's index record (what frames.jsonl lists) + fingerprint
        lidar/...         LiDAR scan files (sim.io.lidar_export: range.npy, label.npy, points.bin ...)
        camera/...        camera files (sim.io.camera_export: rgb.png, semantic.png, depth.npy ...)
      kitti/              optional KITTI odometry layout (:func:`export_kitti`)

A frame record (a line of ``frames.jsonl``)::

    {"frame": 12, "id": "000012", "sequence": "train", "sequence_index": 12,
     "timestamp_s": 6.0,                       # seconds from the sequence start
     "pose": [[4x4]],                          # true world_from_rig (vehicle: rear axle, x forward, z up)
     "pose_noisy": [[4x4]] | null,             # the ground-truth-error model's pose (traversals)
     "sensors": {"lidar": {"kind": "lidar", "dir": "frames/000012/lidar",
                           "world_from_sensor": [[4x4]]}, ...},
     "files": {"frames/000012/lidar/range.npy": {"bytes": 262272, "sha256": "..."}, ...},
     "state": {...}}                           # speed/steering (drive) or sampling attempts (random)

Poses are row-major 4x4 nested lists, world frame z-up, metres. JSON is deterministic (sorted
keys, shortest float repr), so the same seed and config give byte-identical files.

Writing (:class:`DatasetWriter`): every frame folder is written atomically (temp folder +
rename) together with its ``frame.json``; a re-run with the same config skips frames whose
``frame.json`` matches and whose files all have the recorded size and sha256, regenerates the
rest, then rebuilds ``frames.jsonl`` from the ``frame.json`` files in frame order, so a resumed
run ends byte-identical to an uninterrupted one. ``dataset.json`` says ``"complete": false`` until
the last frame is written.

Reading (what trainers import, also as :mod:`sim.dataset`)::

    import sim.dataset
    ds = sim.dataset.open("out/town")
    len(ds), ds.sequences                  # frames, traversal names
    poses = ds.poses()                     # (N, 4, 4) true world_from_rig
    noisy = ds.poses(noisy=True)           # the noisy ground truth (true pose where none)
    f = ds[0]                              # a Frame
    f["lidar"].range                       # (H, W) float32, loaded lazily from range.npy
    f["camera"].rgb                        # (H, W, 3) uint8 from rgb.png
    for f in ds.sequence("gallery"): ...

Modules (every name stays importable from here):

- :mod:`sim.io.dataset_index` -- format constants, deterministic JSON (:func:`jsonl_line`,
  :func:`plain`), hashes, frame ids, the frame-record check
- :mod:`sim.io.dataset_writer` -- :class:`DatasetWriter`
- :mod:`sim.io.dataset_verify` -- :func:`verify`, :class:`VerifyReport`
- :mod:`sim.io.dataset_reader` -- :func:`open`, :class:`Dataset`, :class:`Frame`, :class:`SensorData`
- :mod:`sim.io.dataset_kitti` -- :func:`export_kitti` (the KITTI odometry layout)
"""
from __future__ import annotations

from .dataset_index import (FORMAT, FORMAT_VERSION, FRAME_DIGITS, _read_json_dict, _record_problem, _sha256,
                            _sha256_file, frame_id, jsonl_line, plain)
from .dataset_kitti import SENSOR_FROM_OPTICAL, _kitti_row, export_kitti, own_kitti
from .dataset_reader import _COMPACT_LIDAR_KEYS, Dataset, Frame, SensorData, _load_file, _load_file_raw, open
from .dataset_verify import VerifyReport, verify
from .dataset_writer import DatasetWriter

__all__ = ["FORMAT", "FORMAT_VERSION", "DatasetWriter", "Dataset", "Frame", "SensorData", "open",
           "verify", "VerifyReport", "export_kitti", "jsonl_line", "plain", "frame_id"]
