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

from .export import import_real, to_scan_batch
from .folder import read_folder, read_poses_csv
from .frames import RealFrame, RealSequence
from .kitti import find_kitti_sequence, kitti_hdl64_spec, kitti_pose_file, read_kitti_calib, read_kitti_poses, \
    read_kitti_sequence
from .ouster import OUSTER_RANGE_LIMITS, ouster_range_limits, read_ouster, spec_from_ouster_metadata
from .oxford import OXFORD_BASE_TO_FIRE_M, OXFORD_INS_COLUMNS, read_oxford_ins, read_oxford_velodyne
from .projection import Panorama, project_points
from .revisit import RevisitSplit, revisit_split

__all__ = ["Panorama", "project_points", "RealFrame", "RealSequence", "read_kitti_poses", "read_kitti_calib",
           "read_kitti_sequence", "kitti_hdl64_spec", "spec_from_ouster_metadata", "read_ouster", "read_folder",
           "read_poses_csv", "read_oxford_ins", "read_oxford_velodyne", "RevisitSplit", "revisit_split",
           "to_scan_batch", "import_real", "OXFORD_BASE_TO_FIRE_M", "OXFORD_INS_COLUMNS",
           "find_kitti_sequence", "kitti_pose_file", "OUSTER_RANGE_LIMITS", "ouster_range_limits"]
