"""simgen: simulated LiDAR and camera data with perfect ground truth.

The public API. Importing :mod:`sim` pulls in no heavy backend (warp, mujoco, torch)::

    scene = sim.load_scene("town", seed=0)
    lidar = sim.lidar_preset("os1-128", columns=2048)
    scans = lidar.cast(scene, poses)        # poses: (N, 4, 4) world_from_sensor
    scans.range.shape == (N, 128, 2048)
"""
from __future__ import annotations

__version__ = "0.1.0"

from . import cpuload as _cpuload  # (its first reading: the set-up policy measures other processes' load from here)
from .errors import ConfigError, SimgenError
from .layers import Layer, LayerTable
from .registry import list_scenes, load_scene, register_scene
from .scene import Instance, Material, MeshData, Part, Prefab, Scene, WorldMesh
from .sensors import LidarSpec, NoiseModel, lidar_preset, list_lidar_presets, load_lidar_yaml
from .sensors.camera import Appearance, CameraSpec, camera_preset, list_camera_presets
from .transforms import pose_from_xyzyaw, pose_matrix



def render(scene, camera, poses, appearance=None, **kw):
    """Render RGB, segmentation and depth of ``scene`` from (N, 4, 4) world_from_camera poses
    with MuJoCo (imported only here); ``camera`` is a :class:`CameraSpec` or a preset name."""
    from .backends.mujoco_render import render as _render

    spec = camera_preset(camera) if isinstance(camera, str) else camera
    return _render(scene, spec, poses, appearance, **kw)


__all__ = [
    "ConfigError", "SimgenError", "Layer", "LayerTable", "list_scenes", "load_scene", "register_scene",
    "Instance", "Material", "MeshData", "Part", "Prefab", "Scene", "WorldMesh", "LidarSpec",
    "NoiseModel", "lidar_preset", "list_lidar_presets", "load_lidar_yaml", "pose_from_xyzyaw",
    "pose_matrix", "__version__", "Appearance", "CameraSpec", "camera_preset", "list_camera_presets",
    "render",
]
