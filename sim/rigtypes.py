"""The rig type: sensors (LiDAR / camera specs) with their extrinsics in the rig frame.

It sits below :mod:`sim.io` and :mod:`sim.capture` (both use it: datasets store a rig, capture
builds one); building a rig from YAML lives in :mod:`sim.capture.rig`, which re-exports these.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import ConfigError

__all__ = ["CAMERA_OUTPUTS", "RigSensor", "Rig"]

CAMERA_OUTPUTS = ("rgb", "semantic", "depth", "instance")
@dataclass
class RigSensor:
    """One sensor of a rig: ``kind`` "lidar" (spec: LidarSpec) or "camera" (spec: CameraSpec),
    ``rig_from_sensor`` (4x4, metres), camera ``outputs``."""

    name: str
    kind: str
    spec: Any
    rig_from_sensor: np.ndarray = field(default_factory=lambda: np.eye(4))
    outputs: tuple[str, ...] = CAMERA_OUTPUTS

    def to_json(self) -> dict:
        """Calibration record: spec, extrinsic rig_from_sensor, and (cameras) the intrinsics."""
        d = {"name": self.name, "type": self.kind, "spec": self.spec.to_json(),
             "rig_from_sensor": np.asarray(self.rig_from_sensor, float).tolist(),
             "outputs": list(self.outputs) if self.kind == "camera" else None}
        if self.kind == "camera":
            fx, fy, cx, cy = self.spec.intrinsics
            d["intrinsics"] = {"fx": fx, "fy": fy, "cx": cx, "cy": cy, "width": self.spec.width,
                               "height": self.spec.height, "K": self.spec.K.tolist()}
        return d


@dataclass
class Rig:
    """Sensors in the rig frame, plus optional vehicle parameters (a mapping for
    :class:`sim.capture.vehicle.VehicleParams`)."""

    sensors: list[RigSensor]
    name: str = "rig"
    vehicle: dict = field(default_factory=dict)
    source: str | None = None

    def __post_init__(self) -> None:
        names = [s.name for s in self.sensors]
        if not names:
            raise ConfigError(self.source, "sensors", "a rig needs at least one sensor")
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ConfigError(self.source, "sensors", f"sensor names must be unique, repeated: {', '.join(dup)}")

    @property
    def lidars(self) -> list[RigSensor]:
        return [s for s in self.sensors if s.kind == "lidar"]

    @property
    def cameras(self) -> list[RigSensor]:
        return [s for s in self.sensors if s.kind == "camera"]

    def __getitem__(self, name: str) -> RigSensor:
        for s in self.sensors:
            if s.name == name:
                return s
        raise KeyError(name)

    def sensor_poses(self, world_from_rig: np.ndarray) -> dict[str, np.ndarray]:
        """world_from_sensor (N, 4, 4) of every sensor for rig poses (N, 4, 4) (or one 4x4)."""
        P = np.asarray(world_from_rig, float)
        one = P.shape == (4, 4)
        P = P.reshape(-1, 4, 4)
        out = {s.name: P @ s.rig_from_sensor for s in self.sensors}
        return {k: v[0] for k, v in out.items()} if one else out

    def with_lidar_noise(self, noise) -> "Rig":
        """A copy whose LiDARs use the :class:`~sim.sensors.spec.NoiseModel` ``noise``."""
        from dataclasses import replace
        sensors = [RigSensor(s.name, s.kind, replace(s.spec, noise=noise) if s.kind == "lidar" else s.spec,
                             s.rig_from_sensor.copy(), s.outputs) for s in self.sensors]
        return Rig(sensors, self.name, dict(self.vehicle), self.source)

    def to_json(self) -> dict:
        return {"name": self.name, "vehicle": dict(self.vehicle),
                "sensors": [s.to_json() for s in self.sensors]}

    @classmethod
    def from_json(cls, d: dict) -> "Rig":
        """Inverse of :meth:`to_json` (what ``dataset.json`` stores)."""
        from .sensors.camera import CameraSpec
        from .sensors.spec import LidarSpec

        sensors = []
        for s in d["sensors"]:
            if s["type"] == "lidar":
                spec = LidarSpec.from_json(s["spec"])
            else:
                js = {k: v for k, v in s["spec"].items() if k in CameraSpec.__dataclass_fields__}
                if js.get("fovy_deg") is not None and js.get("fx") is not None:
                    js["fovy_deg"] = None  # older files listed fovy and the explicit intrinsics
                spec = CameraSpec(**js).validate()
            sensors.append(RigSensor(s["name"], s["type"], spec, np.asarray(s["rig_from_sensor"], float),
                                     tuple(s.get("outputs") or CAMERA_OUTPUTS)))
        return cls(sensors, d.get("name", "rig"), dict(d.get("vehicle") or {}))
