"""Capture-rule definitions for the random pose sampler (:mod:`sim.capture.rules`): the rules,
their config form and validation, their check order and messages. Rules, each a config field
(metres and degrees):

- ``region``: position limits, a box ``{x: [min, max], y: [..], z: [..]}`` or a polygon
  ``{polygon: [[x, y], ...], z: [min, max]}`` (world frame).
- ``roll_deg`` / ``pitch_deg`` / ``yaw_deg``: ``[min, max]`` of the sampled orientation,
  ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (:func:`sim.transforms.rot_rpy`; pitch > 0 looks down).
- ``height_min`` / ``height_max``: height above the ground directly below: a ray cast straight
  down from the candidate that passes through every surface whose layer is not a ground layer
  (``ground_layers``, default ``scene.ground_layers``), like a layer-masked ray cast. No ground
  below fails the rule ``no_ground``. When both are given, z is drawn as ground + U(min, max).
- ``clearance_min``: the true point-to-mesh distance (closest point on any triangle of the
  scene, ground included) must be at least this.
- view-quality filters on a cheap low-resolution label image ray cast from the pose (pinhole,
  ``view.width x view.height`` pixels, the rig camera's field of view; "sky" = no hit within
  ``view.max_distance``): ``max_sky_fraction``, ``max_layer_fraction`` (largest share of any single
  non-sky layer), ``min_distinct_layers`` (non-sky layers with at least one pixel),
  ``target_layers`` + ``min_target_fraction`` (share of pixels whose layer is one of the target
  layers or groups, e.g. ``[tree]`` = tree_trunk + tree_canopy).

Pure data: no scene or ray caster is needed to load and validate rules.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import ConfigError

__all__ = ["Region", "ViewFilter", "CaptureRules", "CaptureRulesError", "RULE_ORDER", "point_in_polygon",
           "check_region_in_scene"]

RULE_ORDER = ("region", "no_ground", "height_min", "height_max", "clearance_min", "max_sky_fraction",
              "max_layer_fraction", "min_distinct_layers", "min_target_fraction")

_RULE_TEXT = {
    "region": "position limits (region)",
    "no_ground": "no ground layer below the position",
    "height_min": "height above ground below height_min",
    "height_max": "height above ground above height_max",
    "clearance_min": "closer to a mesh than clearance_min",
    "max_sky_fraction": "too much sky in view",
    "max_layer_fraction": "one layer fills too much of the view",
    "min_distinct_layers": "too few distinct layers in view",
    "min_target_fraction": "too little of the target layers in view",
}


class CaptureRulesError(ConfigError):
    """The rules could not be met within the attempt budget; ``stats`` has the per-rule counts."""

    def __init__(self, source, field, problem, stats: dict):
        super().__init__(source, field, problem)
        self.stats = stats


def point_in_polygon(xy: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """(N,) bool: even-odd rule test of points (N, 2) against a polygon (M, 2) (world metres)."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    poly = np.asarray(poly, float)
    x, y = xy[:, 0:1], xy[:, 1:2]
    x0, y0 = poly[:, 0][None], poly[:, 1][None]
    x1, y1 = np.roll(poly[:, 0], -1)[None], np.roll(poly[:, 1], -1)[None]
    cond = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return (np.count_nonzero(cond & (x < xc), axis=1) % 2) == 1


def _pair(v, src, fld, default=None) -> tuple[float, float] | None:
    if v is None:
        return default
    try:
        a = [float(t) for t in v]
    except (TypeError, ValueError):
        raise ConfigError(src, fld, f"expected [min, max] numbers, got {v!r}") from None
    if len(a) != 2 or not all(math.isfinite(t) for t in a):
        raise ConfigError(src, fld, f"expected [min, max] finite numbers, got {v!r}")
    if a[0] > a[1]:
        raise ConfigError(src, fld, f"min ({a[0]}) is larger than max ({a[1]})")
    return (a[0], a[1])


def _opt_num(d: dict, key: str, src, prefix: str, lo: float | None = None, hi: float | None = None,
             integer: bool = False):
    if d.get(key) is None:
        return None
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(src, prefix + key, f"expected a number, got {v!r}")
    if integer and int(v) != v:
        raise ConfigError(src, prefix + key, f"expected an integer, got {v!r}")
    if lo is not None and v < lo or hi is not None and v > hi:
        rng = f"[{lo}, {hi}]" if hi is not None else f">= {lo}"
        raise ConfigError(src, prefix + key, f"expected a value in {rng}, got {v}")
    return int(v) if integer else float(v)


@dataclass(frozen=True)
class Region:
    """Position limits (world metres): box limits per axis and/or a polygon in xy."""

    x: tuple[float, float] | None = None
    y: tuple[float, float] | None = None
    z: tuple[float, float] | None = None
    polygon: tuple[tuple[float, float], ...] | None = None

    def xy_bounds(self) -> tuple[tuple[float, float], tuple[float, float]] | None:
        if self.polygon is not None:
            p = np.asarray(self.polygon, float)
            bx, by = (p[:, 0].min(), p[:, 0].max()), (p[:, 1].min(), p[:, 1].max())
            if self.x is not None:
                bx = (max(bx[0], self.x[0]), min(bx[1], self.x[1]))
            if self.y is not None:
                by = (max(by[0], self.y[0]), min(by[1], self.y[1]))
            return bx, by
        if self.x is None or self.y is None:
            return None
        return self.x, self.y

    def contains(self, p: np.ndarray) -> np.ndarray:
        """(N,) bool for world points (N, 3)."""
        p = np.asarray(p, float).reshape(-1, 3)
        ok = np.ones(len(p), bool)
        for k, lim in enumerate((self.x, self.y, self.z)):
            if lim is not None:
                ok &= (p[:, k] >= lim[0]) & (p[:, k] <= lim[1])
        if self.polygon is not None:
            ok &= point_in_polygon(p[:, :2], np.asarray(self.polygon, float))
        return ok

    @classmethod
    def from_dict(cls, d, src=None, prefix="rules.region.") -> "Region":
        if d is None:
            return cls()
        if not isinstance(d, dict):
            raise ConfigError(src, prefix.rstrip("."), "expected {x: [min, max], y: [..], z: [..]} or {polygon: [[x, y], ...], z: [..]}")
        known = {"x", "y", "z", "polygon", "box"}
        for k in d:
            if k not in known:
                raise ConfigError(src, prefix + k, f"unknown field (expected one of: {', '.join(sorted(known))})")
        x, y = _pair(d.get("x"), src, prefix + "x"), _pair(d.get("y"), src, prefix + "y")
        if d.get("box") is not None:  # [xmin, ymin, xmax, ymax] as in scene files
            b = d["box"]
            try:
                b = [float(t) for t in b]
            except (TypeError, ValueError):
                b = []
            if len(b) != 4:
                raise ConfigError(src, prefix + "box", f"expected [xmin, ymin, xmax, ymax], got {d['box']!r}")
            x, y = _pair((b[0], b[2]), src, prefix + "box"), _pair((b[1], b[3]), src, prefix + "box")
        poly = None
        if d.get("polygon") is not None:
            try:
                pa = np.asarray(d["polygon"], float)
            except (TypeError, ValueError):
                pa = np.zeros((0,))
            if pa.ndim != 2 or pa.shape[1] != 2 or len(pa) < 3 or not np.all(np.isfinite(pa)):
                raise ConfigError(src, prefix + "polygon", "expected at least 3 [x, y] vertices")
            poly = tuple(map(tuple, pa.tolist()))
        return cls(x, y, _pair(d.get("z"), src, prefix + "z"), poly)

    def to_json(self) -> dict:
        return {"x": self.x and list(self.x), "y": self.y and list(self.y), "z": self.z and list(self.z),
                "polygon": self.polygon and [list(p) for p in self.polygon]}


@dataclass(frozen=True)
class ViewFilter:
    """View-quality filters on a low-resolution ray-cast label image (fractions in [0, 1])."""

    max_sky_fraction: float | None = None
    max_layer_fraction: float | None = None
    min_distinct_layers: int | None = None
    target_layers: tuple[str, ...] = ()
    min_target_fraction: float | None = None
    width: int = 40
    height: int = 30
    fovy_deg: float | None = None  # None: the rig camera's (else 60 deg)
    max_distance: float = 1000.0

    @property
    def enabled(self) -> bool:
        return any(v is not None for v in (self.max_sky_fraction, self.max_layer_fraction,
                                           self.min_distinct_layers, self.min_target_fraction))


_VIEW_KEYS = {"max_sky_fraction", "max_layer_fraction", "min_distinct_layers", "target_layers",
              "min_target_fraction", "view"}
_RULE_KEYS = {"region", "roll_deg", "pitch_deg", "yaw_deg", "height_min", "height_max",
              "clearance_min", "ground_layers", "max_attempts", "batch"} | _VIEW_KEYS


@dataclass(frozen=True)
class CaptureRules:
    """Every rule of the random sampler (see the module docstring). Metres and degrees."""

    region: Region = field(default_factory=Region)
    roll_deg: tuple[float, float] = (0.0, 0.0)
    pitch_deg: tuple[float, float] = (0.0, 0.0)
    yaw_deg: tuple[float, float] = (-180.0, 180.0)
    height_min: float | None = None
    height_max: float | None = None
    clearance_min: float | None = None
    view: ViewFilter = field(default_factory=ViewFilter)
    ground_layers: tuple[str, ...] | None = None
    max_attempts: int = 2000
    batch: int = 64
    source: str | None = None

    @classmethod
    def from_dict(cls, d: dict | None, source: str | None = None, prefix: str = "rules.") -> "CaptureRules":
        """Rules from a config mapping (e.g. the ``rules:`` section of a capture YAML)::

            region: {x: [-50, 50], y: [-50, 50]}     # or {polygon: [[x, y], ...]}, z: [min, max]
            height_min: 1.0          height_max: 3.0      clearance_min: 0.5
            roll_deg: [-5, 5]        pitch_deg: [-10, 20] yaw_deg: [-180, 180]
            max_sky_fraction: 0.5    max_layer_fraction: 0.8   min_distinct_layers: 3
            target_layers: [tree]    min_target_fraction: 0.05
            view: {width: 40, height: 30, fovy_deg: 60, max_distance: 1000}
            ground_layers: [ground, road, sidewalk]    max_attempts: 2000
        """
        from ..schema import check
        from ..schemas import RULES

        check(d or {}, RULES, source, prefix.rstrip("."))
        d = dict(d or {})
        for k in d:
            if k not in _RULE_KEYS:
                raise ConfigError(source, prefix + k, f"unknown rule (expected one of: {', '.join(sorted(_RULE_KEYS))})")
        view = d.get("view") or {}
        if not isinstance(view, dict):
            raise ConfigError(source, prefix + "view", "expected {width, height, fovy_deg, max_distance}")
        for k in view:
            if k not in ("width", "height", "fovy_deg", "max_distance"):
                raise ConfigError(source, prefix + "view." + k, "unknown field (expected width, height, fovy_deg, max_distance)")
        tl = d.get("target_layers") or ()
        if isinstance(tl, str):
            tl = (tl,)
        if not isinstance(tl, (list, tuple)) or not all(isinstance(t, str) for t in tl):
            raise ConfigError(source, prefix + "target_layers", f"expected a list of layer or group names, got {tl!r}")
        vf = ViewFilter(
            max_sky_fraction=_opt_num(d, "max_sky_fraction", source, prefix, 0, 1),
            max_layer_fraction=_opt_num(d, "max_layer_fraction", source, prefix, 0, 1),
            min_distinct_layers=_opt_num(d, "min_distinct_layers", source, prefix, 0, None, integer=True),
            target_layers=tuple(tl),
            min_target_fraction=_opt_num(d, "min_target_fraction", source, prefix, 0, 1),
            width=_opt_num(view, "width", source, prefix + "view.", 1, 512, integer=True) or 40,
            height=_opt_num(view, "height", source, prefix + "view.", 1, 512, integer=True) or 30,
            fovy_deg=_opt_num(view, "fovy_deg", source, prefix + "view.", 1, 179),
            max_distance=_opt_num(view, "max_distance", source, prefix + "view.", 1e-3) or 1000.0,
        )
        if vf.min_target_fraction is not None and not vf.target_layers:
            raise ConfigError(source, prefix + "target_layers", "missing: min_target_fraction needs target_layers")
        gl = d.get("ground_layers")
        if gl is not None:
            if isinstance(gl, str):
                gl = [gl]
            if not isinstance(gl, (list, tuple)) or not gl or not all(isinstance(t, str) for t in gl):
                raise ConfigError(source, prefix + "ground_layers", f"expected a list of layer names, got {gl!r}")
            gl = tuple(gl)
        rules = cls(
            region=Region.from_dict(d.get("region"), source, prefix + "region."),
            roll_deg=_pair(d.get("roll_deg"), source, prefix + "roll_deg", (0.0, 0.0)),
            pitch_deg=_pair(d.get("pitch_deg"), source, prefix + "pitch_deg", (0.0, 0.0)),
            yaw_deg=_pair(d.get("yaw_deg"), source, prefix + "yaw_deg", (-180.0, 180.0)),
            height_min=_opt_num(d, "height_min", source, prefix),
            height_max=_opt_num(d, "height_max", source, prefix),
            clearance_min=_opt_num(d, "clearance_min", source, prefix, 0),
            view=vf, ground_layers=gl,
            max_attempts=_opt_num(d, "max_attempts", source, prefix, 1, None, integer=True) or 2000,
            batch=_opt_num(d, "batch", source, prefix, 1, 100000, integer=True) or 64,
            source=source,
        )
        return rules.validate(prefix)

    def validate(self, prefix: str = "rules.") -> "CaptureRules":
        src = self.source
        if self.height_min is not None and self.height_max is not None and self.height_min > self.height_max:
            raise ConfigError(src, prefix + "height_max", f"height_max ({self.height_max}) is below height_min ({self.height_min})")
        for name in ("roll_deg", "pitch_deg"):
            lo, hi = getattr(self, name)
            if lo < -180 or hi > 180:
                raise ConfigError(src, prefix + name, f"expected limits within [-180, 180] degrees, got [{lo}, {hi}]")
        if self.region.xy_bounds() is None:
            raise ConfigError(src, prefix + "region", "missing position limits: give region x and y limits (or a polygon)")
        if self.region.z is None and (self.height_min is None or self.height_max is None):
            raise ConfigError(src, prefix + "region.z", "missing: give z limits, or both height_min and height_max "
                              "(z is then drawn above the ground below)")
        return self

    def to_json(self) -> dict:
        v = self.view
        return {
            "region": self.region.to_json(), "roll_deg": list(self.roll_deg), "pitch_deg": list(self.pitch_deg),
            "yaw_deg": list(self.yaw_deg), "height_min": self.height_min, "height_max": self.height_max,
            "clearance_min": self.clearance_min, "ground_layers": None if self.ground_layers is None else list(self.ground_layers),
            "max_sky_fraction": v.max_sky_fraction, "max_layer_fraction": v.max_layer_fraction,
            "min_distinct_layers": v.min_distinct_layers, "target_layers": list(v.target_layers),
            "min_target_fraction": v.min_target_fraction,
            "view": {"width": v.width, "height": v.height, "fovy_deg": v.fovy_deg, "max_distance": v.max_distance},
            "max_attempts": self.max_attempts, "batch": self.batch,
        }


def check_region_in_scene(rules: CaptureRules, scene) -> None:
    """Refuse rules whose region's xy limits lie wholly outside the scene's geometry (world metres)."""
    wm = scene.world_mesh()
    if wm.n_faces == 0 or rules.region.xy_bounds() is None:
        return
    lo, hi = wm.vertices.min(0), wm.vertices.max(0)
    (rx0, rx1), (ry0, ry1) = rules.region.xy_bounds()
    if rx1 < lo[0] or rx0 > hi[0] or ry1 < lo[1] or ry0 > hi[1]:
        raise ConfigError(rules.source, "rules.region", f"expected a region overlapping the scene (x {lo[0]:.1f}..{hi[0]:.1f}, "
                          f"y {lo[1]:.1f}..{hi[1]:.1f} m), got x {rx0:g}..{rx1:g}, y {ry0:g}..{ry1:g} m")
