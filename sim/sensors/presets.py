"""Every LiDAR preset in one table, each number with its source.

Sources (files under the project's ``shared/sensors`` folder, copied from public data):
- [OUSTER128] ouster-sdk 1.0.1 sdist ``sdk/tests/pcaps/OS-1-128_v2.3.0_1024x10.json`` (a real
  OS1-128, fw 2.3.0, serial 122201000998).
- [OUSTER64] ouster-sdk 1.0.1 sdist ``sdk/tests/metadata/2_1_2_os1-991913000010-64.json`` (a real
  OS1-64, fw 2.1.2, serial 991913000010).
- [VLP32DB] ROS velodyne driver ``velodyne_pointcloud/params/32db.yaml`` (HDL-32E vertical angles
  in laser-id order; sorted: -30.67 .. +10.67 deg in 4/3 deg steps); packet rate 694,272 points/s,
  600 rpm default.
- [SICKXD] SICK sick_scan_xd launch files: LMS1xx (LMS111/151) 270 deg, 0.25 or 0.5 deg, 25/50 Hz.
- [SICKTB] ros-drivers sicktoolbox ``SickLMS2xx.hh``: LMS2xx 100/180 deg, 0.25/0.5/1 deg,
  measuring-range modes 8/16/32/80 m.
- [COLD] the reference thesis, section 4.5 / Publication III: COLD's 360-degree line of 361
  samples, 8 m maximum range.
- [ISSUE2] simgen issue 2 (range limits HDL-32E 0.4-100 m, Ouster 0.3-120 m; Ouster modes
  512/1024/2048 columns; LMS1xx 50 m).
- [ASSUMED] no datasheet at hand; a stated, documented assumption (noise magnitudes, minimum
  ranges of the SICK scanners).
- [REAL128] the noise model fitted to the three real OS1-128 frames of ``shared/realdata/ouster``
  (ouster-sdk 1.0.1 test data ``OS-1-128_v2.3.0_1024x10_lb_n3.pcap``, a street crossing) by
  ``tests/benchmarks/noise_calibration.py --fit``: range sigma from local plane-fit residuals
  (walls by range, the ground <= 12 m for the footprint term), the dropout's detection term from
  the near-ground return rate per beam and the lowest reflectivity returned per range; the
  comparison is in ``tests/benchmarks/RESULTS.md`` ("LiDAR noise calibration"). The OS1-64
  (same OS1 family, no real OS1-64 frames at hand) takes the same numbers.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

from ..errors import ConfigError
from . import _tables as T
from .spec import LidarSpec, NoiseModel

_MM = 1e-3


def _ouster_l2s(t: tuple[float, ...]) -> tuple[float, ...]:
    """Ouster's lidar_to_sensor_transform has its translation in mm; ours is in metres."""
    m = list(t)
    for k in (3, 7, 11):
        m[k] *= _MM
    return tuple(m)


@dataclass(frozen=True)
class Preset:
    name: str
    description: str
    make: Callable[..., LidarSpec]
    options: dict  # option name -> allowed values (first = default)
    realistic_noise: NoiseModel
    source: str


def _hdl32e(columns: int) -> LidarSpec:
    el = tuple(sorted(T.HDL32E_VERT_DEG_LASER_ORDER, reverse=True))
    return LidarSpec(
        name="hdl-32e", elevation_deg=el, columns=columns,
        azimuth_start_deg=180.0, azimuth_step_deg=-360.0 / columns,
        min_range=0.4, max_range=100.0, rate_hz=10.0,  # [ISSUE2], 600 rpm [VLP32DB]
        source="[VLP32DB] angles, 10 Hz; [ISSUE2] range 0.4-100 m",
    )


def _ouster(name: str, alt, az, shift_1024, origin_mm, l2s, src: str) -> Callable[..., LidarSpec]:
    def make(columns: int) -> LidarSpec:
        # Ouster: theta = theta_encoder - beam_azimuth; encoder angle 2*pi*(1 - j/W) in the lidar
        # frame, i.e. start 0 (= 360) deg and sweep clockwise.
        return LidarSpec(
            name=name, elevation_deg=tuple(alt), azimuth_offset_deg=tuple(-a for a in az),
            column_shift=tuple(int(round(v * columns / 1024)) for v in shift_1024),
            columns=columns, azimuth_start_deg=0.0, azimuth_step_deg=-360.0 / columns,
            min_range=0.3, max_range=120.0, rate_hz=10.0,
            beam_origin_offset_m=origin_mm * _MM, lidar_to_sensor=_ouster_l2s(l2s),
            source=f"{src} beam angles, pixel shifts (destagger), beam origin, lidar_to_sensor; [ISSUE2] range 0.3-120 m",
        )
    return make


def ouster_pixel_shift(beam_azimuth_deg, columns: int) -> tuple[int, ...]:
    """Ouster's ``pixel_shift_by_row`` for ``columns``: each beam's azimuth lead over the
    last-firing beam, in columns (reproduces the metadata's [24, 16, 8, 0, ...] at 1024)."""
    az = [float(a) for a in beam_azimuth_deg]
    lo = min(az)
    return tuple(int(round((a - lo) * columns / 360.0)) for a in az)


def _sick(name: str, fov: float, max_range: float, min_range: float, rate: float, src: str):
    def make(resolution_deg: float, max_range: float = max_range) -> LidarSpec:
        n = int(round(fov / resolution_deg)) + 1
        return LidarSpec(
            name=name, elevation_deg=(0.0,), columns=n,
            azimuth_start_deg=fov / 2.0, azimuth_step_deg=-resolution_deg,
            min_range=min_range, max_range=float(max_range), rate_hz=rate, source=src,
        )
    return make


def _cold(columns: int = 361) -> LidarSpec:
    # 361 samples over the full circle: 1 deg apart, first and last both at 180 deg.
    return LidarSpec(
        name="cold-2d", elevation_deg=(0.0,), columns=columns,
        azimuth_start_deg=180.0, azimuth_step_deg=-360.0 / (columns - 1),
        min_range=0.05, max_range=8.0, rate_hz=10.0,
        source="[COLD] 360 deg, 361 samples, 8 m; [ASSUMED] min range 0.05 m, 10 Hz",
    )


# [REAL128]: sigma = sqrt(2.3 mm^2 + (1.15 mm/m * r)^2 + (0.83 mrad * r * tan(incidence))^2) (2.3 mm:
# the recording's 8 mm range step); dropout = 0.38 % + a detection threshold, 50 % at r = 254 m *
# sqrt(I), steepness 2.3. The [ASSUMED] model before (sigma 3 cm, 0.4 * (1 - I)**4, ...) dropped
# 32 % of the near-ground returns, where the real sensor drops 0.6 %.
OS1_NOISE = NoiseModel(range_sigma_m=0.0023, range_sigma_per_m=0.00115, range_sigma_footprint_rad=0.00083,
                       dropout_base=0.0038, detection_range_m=254.0, detection_steepness=2.3)

LIDAR_PRESETS: dict[str, Preset] = {p.name: p for p in [
    Preset("hdl-32e", "Velodyne HDL-32E, 32 beams, -30.67..+10.67 deg", _hdl32e,
           {"columns": (1800, 2048, 1024, 2170)},
           NoiseModel(range_sigma_m=0.02, dropout_base=0.002, dropout_range=0.05, dropout_low_intensity=0.3),
           "[VLP32DB] [ISSUE2]; noise [ASSUMED] (2 cm accuracy class)"),
    Preset("os1-64", "Ouster OS1-64 (fw 2.1.2 calibration)",
           _ouster("os1-64", T.OS1_64_ALTITUDE_DEG, T.OS1_64_AZIMUTH_DEG, T.OS1_64_PIXEL_SHIFT_1024, T.OS1_64_BEAM_ORIGIN_MM,
                   T.OS1_64_LIDAR_TO_SENSOR, "[OUSTER64]"),
           {"columns": (1024, 512, 2048)},
           OS1_NOISE, "[OUSTER64] [ISSUE2]; noise [REAL128] (the OS1-128 calibration, same family)"),
    Preset("os1-128", "Ouster OS1-128 (fw 2.3.0 calibration)",
           _ouster("os1-128", T.OS1_128_ALTITUDE_DEG, T.OS1_128_AZIMUTH_DEG, T.OS1_128_PIXEL_SHIFT_1024, T.OS1_128_BEAM_ORIGIN_MM,
                   T.OS1_128_LIDAR_TO_SENSOR, "[OUSTER128]"),
           {"columns": (1024, 512, 2048)},
           OS1_NOISE, "[OUSTER128] [ISSUE2]; noise [REAL128]"),
    Preset("sick-lms1xx", "SICK LMS1xx 2D, 270 deg, 50 m",
           _sick("sick-lms1xx", 270.0, 50.0, 0.5, 50.0,
                 "[SICKXD] 270 deg, 0.25/0.5 deg, 50 Hz; [ISSUE2] 50 m; [ASSUMED] min range 0.5 m"),
           {"resolution_deg": (0.5, 0.25)},
           NoiseModel(range_sigma_m=0.012, dropout_base=0.001),
           "[SICKXD]; noise [ASSUMED]"),
    Preset("sick-lms2xx", "SICK LMS2xx 2D, 180 deg, 8 or 80 m mode",
           _sick("sick-lms2xx", 180.0, 80.0, 0.1, 37.5,
                 "[SICKTB] 180 deg, 0.5/1 deg, 8/80 m modes; [ASSUMED] min range 0.1 m, 37.5 Hz"),
           {"resolution_deg": (0.5, 1.0, 0.25), "max_range": (80.0, 8.0, 16.0, 32.0)},
           NoiseModel(range_sigma_m=0.015, dropout_base=0.001),
           "[SICKTB]; noise [ASSUMED]"),
    Preset("cold-2d", "360 deg single-line scanner, 361 samples, 8 m (the reference's COLD setup)",
           _cold, {"columns": (361,)}, NoiseModel(range_sigma_m=0.01), "[COLD]; noise [ASSUMED]"),
]}


def list_lidar_presets() -> list[str]:
    return list(LIDAR_PRESETS)


def lidar_preset(name: str, *, noise: bool | NoiseModel = False, **options) -> LidarSpec:
    """A LiDAR spec from the preset table.

    Options per preset (see ``LIDAR_PRESETS[name].options``): ``columns`` for the 3D sensors,
    ``resolution_deg`` (and ``max_range`` mode for LMS2xx) for the 2D ones. ``noise=True`` turns on
    the preset's realistic noise model; a :class:`NoiseModel` sets one explicitly.
    Any other keyword replaces that :class:`LidarSpec` field (e.g. ``max_range=50``).
    """
    key = name.lower()
    if key not in LIDAR_PRESETS:
        raise ConfigError(None, "sensor", f"expected a LiDAR preset ({', '.join(LIDAR_PRESETS)}) or a sensor "
                          f".yaml file, got '{name}'")
    p = LIDAR_PRESETS[key]
    make_args = {}
    for opt, allowed in p.options.items():
        v = options.pop(opt, None)
        if v is None:
            v = allowed[0]
        elif v not in allowed:
            raise ConfigError(None, opt, f"expected one of {list(allowed)} (preset '{key}'), got {v!r}")
        make_args[opt] = v
    spec = p.make(**make_args)
    if noise is True:
        spec = replace(spec, noise=p.realistic_noise)
    elif isinstance(noise, NoiseModel):
        spec = replace(spec, noise=noise)
    if options:
        bad = [k for k in options if k not in LidarSpec.__dataclass_fields__]
        if bad:
            raise ConfigError(None, bad[0], f"not an option of preset '{key}' nor a LidarSpec field")
        spec = replace(spec, **options)
    return spec.validate()
