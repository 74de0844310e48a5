"""LiDAR specification and its ray pattern (numpy only).

Frames. The *sensor frame* is x-forward, y-left, z-up (metres). A spec's angles live in its
*lidar frame*, mapped to the sensor frame by ``lidar_to_sensor`` (identity for most sensors; for
Ouster it is the metadata's ``lidar_to_sensor_transform``: 180 deg about z and 36.18 mm up).

Panorama convention (every simgen export): an H x W image, **row 0 = the highest beam** (rows in
descending elevation), **column 0 = azimuth +180 deg in the sensor frame (straight behind)**, and
azimuth *decreases* with the column index (clockwise seen from above): column W/4 looks left
(+y), W/2 forward (+x), 3W/4 right (-y). This is Ouster's destaggered image layout and the usual
range-image projection (RangeNet++/SemanticKITTI).

Ouster sensors fire their beams at different azimuth offsets (``beam_azimuth_angles``); their raw
("staggered") image is aligned by shifting row i by ``pixel_shift_by_row[i]`` columns. simgen
panoramas are the *destaggered* image: pixel (i, j) holds the shot of beam i fired at encoder
column ``m = (j - column_shift[i]) mod W`` (``column_shift`` = Ouster's pixel_shift_by_row scaled to
W columns), so every pixel of a column looks at nearly the same azimuth and vertical edges are
straight, exactly as in Ouster's own destaggered images of real scans.

Range. ``range`` is the distance from the lidar-frame origin, as Ouster reports it: for a beam
whose origin sits ``beam_origin_offset_m`` (n) off the rotation axis, ``range = n + t`` where t is
the distance from the beam origin to the hit. For sensors with n = 0 it is the plain ray length.
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import ConfigError

_PATTERNS: dict = {}  # LidarSpec.pattern_key() -> (origins, directions), read-only
_AZIMUTHS: dict = {}  # LidarSpec.pattern_key() -> column azimuths (deg), read-only
_CACHE_LOCK = threading.Lock()


def _cached(table: dict, key: tuple, make):
    """``table[key]``, made by ``make()`` (read-only arrays) the first time; the table holds the
    last 16 ray patterns' entries."""
    got = table.get(key)
    if got is None:
        got = make()
        for a in (got if isinstance(got, tuple) else (got,)):
            a.setflags(write=False)
        with _CACHE_LOCK:
            if len(table) >= 16:
                table.clear()
            got = table.setdefault(key, got)
    return got


@dataclass(frozen=True)
class NoiseModel:
    """Seeded per-ray noise. All zero = a perfect sensor.

    Range noise: ``range += N(0, sigma)`` with
    ``sigma = sqrt(range_sigma_m**2 + (range_sigma_per_m * r)**2
    + (range_sigma_footprint_rad * r * min(tan(incidence), 10))**2)`` (m): a constant part, one
    growing with range r (m) and the beam footprint's spread along the beam on a surface seen at
    ``incidence`` (the angle between the beam and the face normal); with only ``range_sigma_m``
    set it is exactly ``range_sigma_m``.
    Dropout probability of a return with range r and intensity I in [0, 1]:
    ``p = dropout_base + dropout_range * (r / max_range)**2 + dropout_low_intensity * (1 - I)**4
    + p_detect``, clipped to [0, 1]; dropped rays report no return (range 0, label 0).
    ``p_detect = 1 / (1 + (I * detection_range_m**2 / r**2)**detection_steepness)`` models the
    receiver's detection threshold (a return's signal ~ I / r**2): 50 % at ``r = detection_range_m
    * sqrt(I)``, steeper for a larger steepness; ``detection_range_m = 0`` turns it off.
    """

    range_sigma_m: float = 0.0
    dropout_base: float = 0.0
    dropout_range: float = 0.0
    dropout_low_intensity: float = 0.0
    range_sigma_per_m: float = 0.0
    range_sigma_footprint_rad: float = 0.0
    detection_range_m: float = 0.0
    detection_steepness: float = 4.0

    _NONNEG = ("range_sigma_m", "dropout_base", "dropout_range", "dropout_low_intensity", "range_sigma_per_m",
               "range_sigma_footprint_rad", "detection_range_m", "detection_steepness")

    def to_json(self) -> dict:
        """The four original fields always, the later ones only where not at their default (so
        the metadata bytes of a spec without them stay what they were)."""
        d = {k: getattr(self, k) for k in ("range_sigma_m", "dropout_base", "dropout_range", "dropout_low_intensity")}
        for k, f in NoiseModel.__dataclass_fields__.items():
            if k not in d and getattr(self, k) != f.default:
                d[k] = getattr(self, k)
        return d

    @property
    def enabled(self) -> bool:
        return any(v > 0 for v in (self.range_sigma_m, self.dropout_base, self.dropout_range,
                                   self.dropout_low_intensity, self.range_sigma_per_m,
                                   self.range_sigma_footprint_rad, self.detection_range_m))

    def validate(self, source: str | None = None) -> None:
        for name in self._NONNEG:
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v < 0:
                raise ConfigError(source, f"noise.{name}", f"expected a finite number >= 0, got {v!r}")
        for name in ("dropout_base", "dropout_range", "dropout_low_intensity"):
            if getattr(self, name) > 1:
                raise ConfigError(source, f"noise.{name}", f"expected a probability in [0, 1], got {getattr(self, name)}")
        if self.detection_range_m > 0 and not 0.1 <= self.detection_steepness <= 50:
            raise ConfigError(source, "noise.detection_steepness",
                              f"expected a number in [0.1, 50] (with detection_range_m > 0), got {self.detection_steepness}")


@dataclass(frozen=True)
class LidarSpec:
    """A scanning LiDAR: one beam per row, ``columns`` firings per sweep.

    elevation_deg: per row, degrees above the lidar-frame xy-plane, strictly descending.
    azimuth_offset_deg: per row, added to every column's azimuth (Ouster: minus beam_azimuth_angles).
    column_shift: per row, destagger shift in columns (pixel (i, j) = encoder column j - shift[i]);
    None = no shift.
    azimuth_start_deg / azimuth_step_deg: lidar-frame azimuth of column j is
    ``start + j * step`` (degrees, counter-clockwise positive; step < 0 sweeps clockwise).
    Intensity model: ``I = clip(reflectivity * |cos(incidence)| * exp(-2 * attenuation_per_m * r), 0, 1)``
    with the hit face's material reflectivity, the angle between the beam and the face normal, and
    the noise-free range r (m); attenuation_per_m is the one-way amplitude loss (1/m).
    Casting (:meth:`cast`): a beam is traced from its origin up to ``max_range - beam_origin_offset_m``;
    ``range = beam_origin_offset_m + t`` and returns with ``range < min_range`` (or no hit) read as
    no return. Noise and its seeding: :class:`NoiseModel` and :mod:`sim.backends._post`.
    """

    name: str
    elevation_deg: tuple[float, ...]
    columns: int
    min_range: float
    max_range: float
    azimuth_start_deg: float = 180.0
    azimuth_step_deg: float = -360.0 / 1024
    azimuth_offset_deg: tuple[float, ...] | None = None
    column_shift: tuple[int, ...] | None = None
    rate_hz: float = 10.0
    beam_origin_offset_m: float = 0.0
    lidar_to_sensor: tuple[float, ...] = tuple(np.eye(4).ravel().tolist())
    attenuation_per_m: float = 0.002
    noise: NoiseModel = field(default_factory=NoiseModel)
    source: str = ""

    # -- derived ------------------------------------------------------------------------------
    @property
    def rows(self) -> int:
        return len(self.elevation_deg)

    @property
    def shape(self) -> tuple[int, int]:
        return (self.rows, self.columns)

    @property
    def n_rays(self) -> int:
        return self.rows * self.columns

    @property
    def lidar_to_sensor_matrix(self) -> np.ndarray:
        return np.asarray(self.lidar_to_sensor, float).reshape(4, 4)

    def encoder_columns(self) -> np.ndarray:
        """(H, W) int: the encoder column (firing time slot) of each panorama pixel."""
        j = np.arange(self.columns)[None, :]
        if self.column_shift is None:
            return np.broadcast_to(j, self.shape).copy()
        return (j - np.asarray(self.column_shift, int)[:, None]) % self.columns

    def column_azimuth_deg(self) -> np.ndarray:
        """(W,) azimuth of each column in the *sensor* frame (mean over its rows), degrees in (-180, 180]."""
        return _cached(_AZIMUTHS, self.pattern_key(), self._column_azimuth_deg).copy()

    def _column_azimuth_deg(self) -> np.ndarray:
        _, d = self.ray_pattern()
        z = np.exp(1j * np.arctan2(d[..., 1], d[..., 0])).mean(axis=0)
        a = np.degrees(np.angle(z))
        a = np.where(np.isclose(a, -180.0), 180.0, a)
        return np.round(a, 9) + 0.0

    def row_elevation_deg(self) -> np.ndarray:
        return np.asarray(self.elevation_deg, float)

    def pattern_key(self) -> tuple:
        """The fields :meth:`ray_pattern` depends on (a hashable tuple): specs that differ only in
        other fields (noise, range limits, name) share one pattern."""
        return (tuple(self.elevation_deg), self.columns, self.azimuth_start_deg, self.azimuth_step_deg,
                None if self.azimuth_offset_deg is None else tuple(self.azimuth_offset_deg),
                None if self.column_shift is None else tuple(self.column_shift), self.beam_origin_offset_m,
                tuple(self.lidar_to_sensor))

    def ray_pattern(self) -> tuple[np.ndarray, np.ndarray]:
        """Ray origins and unit directions in the sensor frame, each (H, W, 3) float64, read-only:
        cached by :meth:`pattern_key` (a per-frame noise draw makes a new spec each frame; writers,
        labelers and casters read the same pattern)."""
        return _cached(_PATTERNS, self.pattern_key(), self._ray_pattern)

    def _ray_pattern(self) -> tuple[np.ndarray, np.ndarray]:
        el = np.deg2rad(np.asarray(self.elevation_deg, float))[:, None]
        enc = np.deg2rad(self.azimuth_start_deg + self.encoder_columns() * self.azimuth_step_deg)
        off = np.zeros((self.rows, 1)) if self.azimuth_offset_deg is None else \
            np.deg2rad(np.asarray(self.azimuth_offset_deg, float))[:, None]
        az = enc + off
        d = np.stack([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el),
                      np.broadcast_to(np.sin(el), az.shape)], axis=-1)
        n = self.beam_origin_offset_m
        o = np.stack([n * np.cos(enc), n * np.sin(enc), np.zeros_like(enc)], axis=-1)
        o = np.broadcast_to(o, d.shape)
        T = self.lidar_to_sensor_matrix
        d = d @ T[:3, :3].T
        o = o @ T[:3, :3].T + T[:3, 3]
        return np.ascontiguousarray(o), np.ascontiguousarray(d / np.linalg.norm(d, axis=-1, keepdims=True))

    def cast(self, scene, poses, seed: int = 0, backend: str = "auto", device=None, pose_offset: int = 0):
        """Scan ``scene`` from each world_from_sensor pose ((N, 4, 4) or one (4, 4)) -> ScanBatch.

        The ray caster is built on first use and cached per scene object (see
        :func:`sim.backends.cached_raycaster`); ``backend``: ``"auto"`` (Warp on CUDA if a GPU is
        visible, else Embree), ``"warp"`` or ``"embree"``. ``seed`` and the pose index
        ``pose_offset + i`` key the noise model. The backend is imported only here.
        """
        from ..backends import cached_raycaster

        return cached_raycaster(scene, backend, device).cast(self, poses, seed=seed, pose_offset=pose_offset)

    def with_(self, **changes) -> "LidarSpec":
        spec = replace(self, **changes)
        spec.validate()
        return spec

    # -- validation -----------------------------------------------------------------------
    def validate(self, source: str | None = None) -> "LidarSpec":
        el = np.asarray(self.elevation_deg, float)
        if el.ndim != 1 or el.size == 0:
            raise ConfigError(source, "elevation_deg", "expected a non-empty list of beam elevations (degrees)")
        if not np.all(np.isfinite(el)):
            raise ConfigError(source, "elevation_deg", f"expected finite beam elevations, got {list(self.elevation_deg)[:6]}")
        if np.any(np.abs(el) > 90):
            raise ConfigError(source, "elevation_deg", f"expected beam elevations in [-90, 90] degrees, got {float(el[np.argmax(np.abs(el))]):g}")
        if el.size > 1 and not np.all(np.diff(el) < 0):
            raise ConfigError(source, "elevation_deg", "expected strictly descending beam elevations (row 0 = highest beam), got a repeated or rising one")
        if self.azimuth_offset_deg is not None:
            off = np.asarray(self.azimuth_offset_deg, float)
            if off.shape != el.shape:
                raise ConfigError(source, "azimuth_offset_deg", f"expected {el.size} values (one per beam), got {off.size}")
            if not np.all(np.isfinite(off)):
                raise ConfigError(source, "azimuth_offset_deg", "expected finite offsets, got NaN or infinity")
        if self.column_shift is not None:
            sh = np.asarray(self.column_shift)
            if sh.shape != el.shape or not np.issubdtype(sh.dtype, np.integer):
                raise ConfigError(source, "column_shift", f"expected {el.size} integers (one per beam)")
        if not isinstance(self.columns, (int, np.integer)) or self.columns < 1:
            raise ConfigError(source, "columns", f"expected a positive integer, got {self.columns!r}")
        for name in ("azimuth_start_deg", "azimuth_step_deg", "rate_hz", "min_range", "max_range",
                     "beam_origin_offset_m", "attenuation_per_m"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(source, name, f"expected a finite number, got {v!r}")
        if self.azimuth_step_deg == 0 and self.columns > 1:
            raise ConfigError(source, "azimuth_step_deg", "expected a non-zero step, got 0")
        if abs(self.azimuth_step_deg) * (self.columns - 1) > 360 + 1e-6:
            raise ConfigError(source, "columns", f"expected columns x azimuth step within 360 degrees, got "
                              f"{self.columns} x {abs(self.azimuth_step_deg):g} deg")
        if self.min_range < 0:
            raise ConfigError(source, "min_range", f"expected >= 0, got {self.min_range}")
        if self.min_range >= self.max_range:
            raise ConfigError(source, "max_range",
                              f"expected a max_range larger than min_range ({self.min_range}), got {self.max_range}")
        if self.rate_hz <= 0:
            raise ConfigError(source, "rate_hz", f"expected > 0, got {self.rate_hz}")
        if self.attenuation_per_m < 0:
            raise ConfigError(source, "attenuation_per_m", f"expected >= 0, got {self.attenuation_per_m}")
        T = np.asarray(self.lidar_to_sensor, float)
        if T.size != 16 or not np.all(np.isfinite(T)):
            raise ConfigError(source, "lidar_to_sensor", "expected 16 finite numbers (row-major 4x4)")
        self.noise.validate(source)
        check_cast_memory(self.rows, int(self.columns), source)
        return self

    def to_json(self) -> dict:
        return {
            "name": self.name, "rows": self.rows, "columns": self.columns,
            "elevation_deg": list(map(float, self.elevation_deg)),
            "azimuth_offset_deg": None if self.azimuth_offset_deg is None else list(map(float, self.azimuth_offset_deg)),
            "column_shift": None if self.column_shift is None else [int(v) for v in self.column_shift],
            "azimuth_start_deg": self.azimuth_start_deg, "azimuth_step_deg": self.azimuth_step_deg,
            "min_range": self.min_range, "max_range": self.max_range, "rate_hz": self.rate_hz,
            "beam_origin_offset_m": self.beam_origin_offset_m,
            "lidar_to_sensor": list(map(float, self.lidar_to_sensor)),
            "attenuation_per_m": self.attenuation_per_m,
            "noise": self.noise.to_json(),
            "source": self.source,
        }

    @classmethod
    def from_json(cls, d: dict) -> "LidarSpec":
        d = dict(d)
        d.pop("rows", None)
        d["elevation_deg"] = tuple(d["elevation_deg"])
        if d.get("azimuth_offset_deg") is not None:
            d["azimuth_offset_deg"] = tuple(d["azimuth_offset_deg"])
        d["lidar_to_sensor"] = tuple(d["lidar_to_sensor"])
        if d.get("column_shift") is not None:
            d["column_shift"] = tuple(int(v) for v in d["column_shift"])
        d["noise"] = NoiseModel(**d.get("noise", {}))
        return cls(**d).validate()


def check_cast_memory(rows: int, columns: int, source: str | None, field: str | None = None) -> None:
    """Refuse a sensor whose one-frame cast would not fit the memory limit (:mod:`sim.budget`)."""
    from ..budget import BYTES_PER_RAY, check_memory

    if field is None:
        field = "columns" if columns >= rows else "elevation_deg"
    check_memory(float(rows) * float(columns) * BYTES_PER_RAY, source, field,
                 "beams x columns whose one-frame cast fits",
                 f"{rows} x {columns} = {rows * columns:,} rays")


def _num_list(v, source, field) -> tuple[float, ...]:
    if not isinstance(v, (list, tuple)):
        raise ConfigError(source, field, f"expected a list of numbers, got {type(v).__name__}")
    out = []
    for k, x in enumerate(v):
        try:
            out.append(float(x))
        except (TypeError, ValueError):
            raise ConfigError(source, f"{field}[{k}]", f"expected a number, got {x!r}") from None
    return tuple(out)


def _num(d: dict, key: str, source, default=None, prefix="") -> float:
    if key not in d:
        if default is None:
            raise ConfigError(source, prefix + key, "expected a value (required), got none")
        return default
    try:
        v = float(d[key])
    except (TypeError, ValueError):
        raise ConfigError(source, prefix + key, f"expected a number, got {d[key]!r}") from None
    return v


def spec_from_dict(d: dict, source: str | None = None) -> LidarSpec:
    """A custom LiDAR from a mapping (see :func:`load_lidar_yaml` for the fields)."""
    from ..schema import check
    from ..schemas import LIDAR

    if not isinstance(d, dict):
        raise ConfigError(source, None, f"expected a mapping of sensor fields, got {type(d).__name__}")
    check(d, LIDAR, source)
    known = {"name", "elevation_deg", "beams", "azimuth_offset_deg", "columns", "azimuth",
             "min_range", "max_range", "rate_hz", "beam_origin_offset_m", "lidar_to_sensor",
             "attenuation_per_m", "noise", "source", "base", "column_shift"}
    for k in d:
        if k not in known:
            raise ConfigError(source, k, f"unknown field (expected one of: {', '.join(sorted(known))})")
    if "elevation_deg" in d:
        el = _num_list(d["elevation_deg"], source, "elevation_deg")
        order = np.argsort(-np.asarray(el), kind="stable")
        el = tuple(np.asarray(el)[order].tolist()) if el else el
    elif "beams" in d:
        b = d["beams"]
        if not isinstance(b, dict):
            raise ConfigError(source, "beams", "expected {min_deg, max_deg, count}")
        count = int(_num(b, "count", source, prefix="beams."))
        if count < 1:
            raise ConfigError(source, "beams.count", f"expected >= 1, got {count}")
        cols = int(d["columns"]) if isinstance(d.get("columns"), int) else 1
        check_cast_memory(count, cols, source, "columns" if cols >= count else "beams.count")
        lo, hi = _num(b, "min_deg", source, prefix="beams."), _num(b, "max_deg", source, prefix="beams.")
        el = (float(hi),) if count == 1 else tuple(np.linspace(hi, lo, count).tolist())
        order = None
    else:
        raise ConfigError(source, "elevation_deg", "expected elevation_deg (a list) or beams {min_deg, max_deg, count}, got neither")
    off = None
    if d.get("azimuth_offset_deg") is not None:
        off = _num_list(d["azimuth_offset_deg"], source, "azimuth_offset_deg")
        if order is not None and len(off) == len(order):
            off = tuple(np.asarray(off)[order].tolist())
    az = d.get("azimuth", {}) or {}
    if not isinstance(az, dict):
        raise ConfigError(source, "azimuth", "expected {fov_deg, resolution_deg | columns, start_deg}")
    fov = _num(az, "fov_deg", source, 360.0, "azimuth.")
    if "columns" in d:
        columns = d["columns"]
        if not isinstance(columns, int) or isinstance(columns, bool):
            raise ConfigError(source, "columns", f"expected a positive integer, got {columns!r}")
    elif "resolution_deg" in az:
        res = _num(az, "resolution_deg", source, prefix="azimuth.")
        if not res > 0:
            raise ConfigError(source, "azimuth.resolution_deg", f"expected > 0, got {res}")
        columns = int(round(fov / res)) + (0 if fov >= 360 else 1)
    else:
        raise ConfigError(source, "columns", "expected columns or azimuth.resolution_deg, got neither")
    if fov >= 360:
        step = -360.0 / max(columns, 1)
        start = _num(az, "start_deg", source, 180.0, "azimuth.")
    else:
        step = -fov / max(columns - 1, 1)
        start = _num(az, "start_deg", source, fov / 2.0, "azimuth.")
    noise = d.get("noise") or {}
    if not isinstance(noise, dict):
        raise ConfigError(source, "noise", "expected a mapping")
    try:
        noise_model = NoiseModel(**noise)
    except TypeError:
        raise ConfigError(source, "noise", f"unknown noise field; expected {', '.join(NoiseModel.__dataclass_fields__)}") from None
    T = d.get("lidar_to_sensor")
    spec = LidarSpec(
        name=str(d.get("name", Path(source).stem if source else "custom")),
        elevation_deg=el, azimuth_offset_deg=off, columns=columns,
        azimuth_start_deg=start, azimuth_step_deg=step,
        min_range=_num(d, "min_range", source), max_range=_num(d, "max_range", source),
        rate_hz=_num(d, "rate_hz", source, 10.0),
        beam_origin_offset_m=_num(d, "beam_origin_offset_m", source, 0.0),
        lidar_to_sensor=tuple(np.eye(4).ravel()) if T is None else _num_list(T, source, "lidar_to_sensor"),
        attenuation_per_m=_num(d, "attenuation_per_m", source, 0.002),
        column_shift=None if d.get("column_shift") is None else tuple(int(v) for v in d["column_shift"]),
        noise=noise_model, source=str(d.get("source", source or "custom")),
    )
    return spec.validate(source)


def load_lidar_yaml(path: str | Path) -> LidarSpec:
    """Load a custom LiDAR from YAML.

    Fields: ``name``; beams as ``elevation_deg: [..]`` (any order; sorted to descending) or
    ``beams: {min_deg, max_deg, count}``; optional ``azimuth_offset_deg`` (per beam);
    columns as ``columns: N`` or ``azimuth: {fov_deg: 360, resolution_deg: 0.2, start_deg}``;
    ``min_range``, ``max_range`` (m); optional ``rate_hz``, ``beam_origin_offset_m``,
    ``lidar_to_sensor`` (16 numbers), ``attenuation_per_m``, ``noise: {range_sigma_m, ...}``.
    """
    from ..yamlio import read_yaml

    return spec_from_dict(read_yaml(path), str(path))
