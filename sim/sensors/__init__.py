"""Sensor specifications (pure data): LiDAR specs, presets and ray patterns."""
from .spec import LidarSpec, NoiseModel, load_lidar_yaml
from .presets import LIDAR_PRESETS, lidar_preset, list_lidar_presets

__all__ = ["LidarSpec", "NoiseModel", "load_lidar_yaml", "LIDAR_PRESETS", "lidar_preset", "list_lidar_presets"]
