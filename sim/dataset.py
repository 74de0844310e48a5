"""The dataset reader trainers import: ``sim.dataset.open(DIR)`` -> :class:`Dataset`.

::

    import sim.dataset
    ds = sim.dataset.open("out/town")        # dataset.json + frames.jsonl; arrays load lazily
    ds.sequences                             # traversal names, e.g. ['train', 'gallery', 'q1']
    poses = ds.poses("gallery")              # (N, 4, 4) true world_from_rig (metres, z-up)
    f = ds[0]                                # Frame: index, sequence, timestamp, pose, pose_noisy
    rng = f["lidar"].range                   # (H, W) float32 panorama (sim.sensors.spec convention)
    rgb = f["camera"].rgb                    # (H, W, 3) uint8

The format and the writer live in :mod:`sim.io.dataset`.
"""
from .io.dataset import Dataset, Frame, SensorData, VerifyReport, export_kitti, open, verify

__all__ = ["open", "Dataset", "Frame", "SensorData", "verify", "VerifyReport", "export_kitti"]
