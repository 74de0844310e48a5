"""Sensor rigs: any number of LiDARs and cameras with extrinsics relative to the rig/vehicle.

A rig YAML::

    name: car
    vehicle: {wheelbase_m: 2.7, max_speed_mps: 10}     # optional VehicleParams for drive mode
    sensors:
      - name: lidar                  # folder name in datasets: letters, digits, '_', '-'
        type: lidar                  # lidar | camera (default: from the preset name)
        preset: os1-64               # a LiDAR or camera preset ...
        options: {columns: 1024}     # ... with its options (LiDAR presets)
        noise: false                 # LiDAR: true = the preset's realistic noise model, or a
                                     # mapping of sim.sensors.spec.NoiseModel fields
        # spec: {...}                # ... or a custom spec (LiDAR: sim.sensors.spec_from_dict
        # file: my_lidar.yaml        #     fields; camera: CameraSpec fields or {base: preset, ...})
        xyz: [0.0, 0.0, 1.8]         # metres, in the rig frame (vehicle: rear axle on the ground,
        rpy_deg: [0, 0, 0]           #  x forward, y left, z up); R = Rz(yaw) Ry(pitch) Rx(roll)
      - name: cam_front
        preset: rgb-640x480
        outputs: [rgb, semantic, depth]   # camera outputs to write (default: all)
        labels: render               # camera labels/depth: render (MuJoCo pass) | raycast (per-pixel rays
                                     #  on the LiDAR's ray caster, sim.backends.camera_raycast)
        xyz: [1.5, 0.0, 1.6]

Every sensor's pose is ``world_from_sensor = world_from_rig @ rig_from_sensor`` in the sensor's
own convention (x forward, y left, z up; LiDAR: the spec's sensor frame; camera: the optical
axis along x, :mod:`sim.sensors.camera`).
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..rigtypes import CAMERA_OUTPUTS, Rig, RigSensor
from ..transforms import pose_matrix

__all__ = ["RigSensor", "Rig", "load_rig", "rig_from_dict", "default_rig", "CAMERA_OUTPUTS"]

_NAME = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
_SENSOR_KEYS = {"name", "type", "preset", "options", "noise", "spec", "file", "xyz", "rpy_deg",
                "matrix", "outputs", "motion_distortion", "labels"}


def _lidar_presets():
    from ..sensors.presets import LIDAR_PRESETS
    return LIDAR_PRESETS


def _camera_presets():
    from ..sensors.camera import CAMERA_PRESETS
    return CAMERA_PRESETS


def _extrinsic(d: dict, src, fld) -> np.ndarray:
    if d.get("matrix") is not None:
        try:
            T = np.asarray(d["matrix"], float)
        except (TypeError, ValueError):
            raise ConfigError(src, fld + ".matrix", "expected a 4x4 matrix of numbers") from None
        from ..transforms import is_rigid
        if T.shape != (4, 4) or not is_rigid(T):
            raise ConfigError(src, fld + ".matrix", "expected a rigid 4x4 matrix (orthonormal rotation, last row 0 0 0 1)")
        return T
    vals = {}
    for key in ("xyz", "rpy_deg"):
        v = d.get(key, [0.0, 0.0, 0.0])
        try:
            a = np.asarray(v, float).reshape(-1)
        except (TypeError, ValueError):
            a = np.zeros(0)
        if a.size != 3 or not np.all(np.isfinite(a)):
            raise ConfigError(src, f"{fld}.{key}", f"expected 3 finite numbers, got {v!r}")
        vals[key] = a
    return pose_matrix(vals["xyz"], vals["rpy_deg"])


def _sensor_from_dict(d: dict, k: int, src: str | None, base_dir: Path | None) -> RigSensor:
    fld = f"sensors[{k}]"
    if not isinstance(d, dict):
        raise ConfigError(src, fld, "expected a mapping with name, preset|spec|file, xyz, rpy_deg")
    for key in d:
        if key not in _SENSOR_KEYS:
            raise ConfigError(src, f"{fld}.{key}", f"unknown field (expected one of: {', '.join(sorted(_SENSOR_KEYS))})")
    name = d.get("name")
    if not isinstance(name, str) or not _NAME.match(name):
        raise ConfigError(src, f"{fld}.name", f"expected a name of letters, digits, '_' or '-', got {name!r}")
    fld = f"sensors.{name}"
    from ..schema import check
    from ..schemas import RIG_SENSOR

    check(d, RIG_SENSOR, src, fld)
    preset = d.get("preset")
    kind = d.get("type")
    if kind is None:
        if preset is not None and str(preset).lower() in _lidar_presets():
            kind = "lidar"
        elif preset is not None and str(preset).lower() in _camera_presets():
            kind = "camera"
        elif isinstance(d.get("spec"), dict) and ({"elevation_deg", "beams"} & set(d["spec"])):
            kind = "lidar"
        elif isinstance(d.get("spec"), dict) and ({"width", "height", "base"} & set(d["spec"])):
            kind = "camera"
        else:
            raise ConfigError(src, f"{fld}.type", "missing: give type lidar or camera (or a known preset)")
    if kind not in ("lidar", "camera"):
        raise ConfigError(src, f"{fld}.type", f"expected 'lidar' or 'camera', got {kind!r}")
    given = [x for x in ("preset", "spec", "file") if d.get(x) is not None]
    if len(given) != 1:
        raise ConfigError(src, fld, f"give exactly one of preset, spec, file (got {', '.join(given) or 'none'})")
    opts = d.get("options") or {}
    if not isinstance(opts, dict):
        raise ConfigError(src, f"{fld}.options", "expected a mapping of preset options")
    try:
        if kind == "lidar":
            from ..sensors.spec import NoiseModel, load_lidar_yaml, spec_from_dict
            from ..sensors.presets import lidar_preset

            if preset is not None:
                noise = d.get("noise", False)
                if isinstance(noise, dict):  # an explicit model (fields of sensors.spec.NoiseModel)
                    noise = NoiseModel(**noise)
                spec = lidar_preset(str(preset), noise=noise if isinstance(noise, NoiseModel) else bool(noise),
                                    **opts)
            elif d.get("spec") is not None:
                spec = _inline(spec_from_dict, d["spec"], src, f"{fld}.spec")
            else:
                f = Path(d["file"])
                spec = load_lidar_yaml(f if f.is_absolute() or base_dir is None else base_dir / f)
            if d.get("noise") and preset is None:
                raise ConfigError(src, f"{fld}.noise", "noise: true needs a preset (a custom spec sets its own noise)")
        else:
            from ..sensors.camera import camera_from_dict, camera_preset

            if preset is not None:
                spec = camera_preset(str(preset), **opts)
            elif d.get("spec") is not None:
                spec = _inline(camera_from_dict, d["spec"], src, f"{fld}.spec")
            else:
                from ..yamlio import read_yaml
                f = Path(d["file"])
                f = f if f.is_absolute() or base_dir is None else base_dir / f
                spec = camera_from_dict(read_yaml(f), str(f))
    except ConfigError as e:
        if e.source is None and src is not None:  # add the rig file and sensor to the message
            raise ConfigError(src, f"{fld}.{e.field}" if e.field else fld, e.problem) from None
        raise
    if d.get("labels") is not None:  # camera: "render" | "raycast" (CameraSpec.labels)
        if kind != "camera":
            raise ConfigError(src, f"{fld}.labels", "labels is a camera field")
        from dataclasses import replace
        spec = replace(spec, labels=d["labels"]).validate(src)
    outputs = d.get("outputs")
    if kind == "camera":
        outputs = tuple(outputs) if outputs is not None else CAMERA_OUTPUTS
        bad = [o for o in outputs if o not in CAMERA_OUTPUTS]
        if bad or not outputs:
            raise ConfigError(src, f"{fld}.outputs", f"expected a non-empty subset of {list(CAMERA_OUTPUTS)}, got {list(outputs)}")
    else:
        if outputs is not None:
            raise ConfigError(src, f"{fld}.outputs", "outputs is a camera field")
        outputs = ()
    return RigSensor(name, kind, spec, _extrinsic(d, src, fld), tuple(outputs))


def _inline(parse, spec: dict, src, prefix: str):
    """Parse a sensor spec given inside the rig file; its errors name the rig field path."""
    try:
        return parse(spec, src)
    except ConfigError as e:
        if e.source != src:
            raise
        raise e.rerooted(src, prefix) from None


def rig_from_dict(d: dict, source: str | None = None, base_dir: Path | None = None) -> Rig:
    """A :class:`Rig` from a mapping (the rig YAML's content)."""
    from ..schema import check
    from ..schemas import RIG

    if not isinstance(d, dict):
        raise ConfigError(source, None, f"expected a mapping with sensors: [...], got {type(d).__name__}")
    check(d, RIG, source)
    for k in d:
        if k not in ("name", "sensors", "vehicle", "description"):
            raise ConfigError(source, k, "unknown field (expected one of: description, name, sensors, vehicle)")
    sensors = d.get("sensors")
    if not isinstance(sensors, list) or not sensors:
        raise ConfigError(source, "sensors", "expected a non-empty list of sensors")
    veh = d.get("vehicle") or {}
    if not isinstance(veh, dict):
        raise ConfigError(source, "vehicle", "expected a mapping of vehicle parameters")
    if veh:
        from .vehicle import VehicleParams
        VehicleParams.from_dict(veh, source)  # validate now, with the file in the message
    return Rig([_sensor_from_dict(s, k, source, base_dir) for k, s in enumerate(sensors)],
               str(d.get("name", Path(source).stem if source else "rig")), dict(veh), source)


def load_rig(path: str | Path) -> Rig:
    """Load a rig YAML (see the module docstring)."""
    from ..yamlio import read_yaml

    p = Path(path)
    return rig_from_dict(read_yaml(p), str(p), p.parent)


def default_rig(mode: str = "drive", *, lidar: str | None = "os1-64", camera: str | None = "rgb-640x480",
                lidar_options: dict | None = None, lidar_height: float = 1.8, camera_height: float = 1.6) -> Rig:
    """The built-in rig: an OS1-64 on the roof and a front RGB camera (drive mode: the camera
    1.5 m ahead of the rear axle; random mode: both at the rig origin, so the sampled pose is
    the camera's and the LiDAR's)."""
    d: dict = {"name": f"default-{mode}", "sensors": []}
    if lidar is not None:
        d["sensors"].append({"name": "lidar", "preset": lidar, "options": dict(lidar_options or {}),
                             "xyz": [0.0, 0.0, lidar_height if mode == "drive" else 0.0]})
    if camera is not None:
        d["sensors"].append({"name": "camera", "preset": camera,
                             "xyz": [1.5, 0.0, camera_height] if mode == "drive" else [0.0, 0.0, 0.0]})
    return rig_from_dict(d, None)
