"""Writers and readers: atomic files, LiDAR scan folders (panoramas, KITTI, SemanticKITTI), meshes.

Importing this package pulls in numpy only (Pillow, matplotlib, tqdm are imported when used).
"""
from __future__ import annotations

from .atomic import (atomic_dir, atomic_save_npy, atomic_save_png, atomic_write_bytes,
                     atomic_write_json, json_bytes, npy_bytes, png_bytes, read_png)
from .lidar_export import (PANORAMA_CONVENTION, depth_to_png8, intensity_to_png8,
                           pack_semantickitti_label, png8_to_intensity, png8_to_range,
                           read_kitti_bin, read_scan, read_semantickitti_label, spec_from_meta,
                           unpack_semantickitti_label, write_scan, write_scans)
from .mesh_export import export_scene_mesh

__all__ = [
    "atomic_dir", "atomic_save_npy", "atomic_save_png", "atomic_write_bytes", "atomic_write_json",
    "json_bytes", "npy_bytes", "png_bytes", "read_png", "PANORAMA_CONVENTION", "depth_to_png8",
    "intensity_to_png8", "pack_semantickitti_label", "png8_to_intensity", "png8_to_range",
    "read_kitti_bin", "read_scan", "read_semantickitti_label", "spec_from_meta",
    "unpack_semantickitti_label", "write_scan", "write_scans", "export_scene_mesh",
]
