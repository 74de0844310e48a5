"""A driven vehicle: a kinematic bicycle model with pure-pursuit steering along a route
(:mod:`sim.capture.route`), a speed profile limited by lateral acceleration, and capture schedules.
LiDAR motion distortion is in :mod:`sim.capture.motion`; both are re-exported here.

Frames. World z-up, metres. The *vehicle frame* (``world_from_vehicle``) has its origin at the
centre of the rear axle on the road surface, x forward, y left, z up (ROS ``base_link``). Sensor
extrinsics (:mod:`sim.capture.rig`) are ``vehicle_from_sensor``. Angles are radians unless a
name ends in ``_deg``.

The model is the kinematic single-track ("bicycle") model of a four-wheeled car with Ackermann
steering: the two front wheels are lumped into one virtual wheel at the axle centre (the left and
right wheel angles follow from the track width, :func:`ackermann_angles`)::

    x' = v cos(yaw)    y' = v sin(yaw)    yaw' = v tan(delta) / L

Steering is pure pursuit (Coulter 1992) on the rear axle: the target point lies ``Ld`` ahead on
the (laterally offset) route and ``delta = atan(2 L sin(alpha) / Ld)`` with alpha the target's
bearing in the vehicle frame. The target speed comes from a profile that keeps the lateral
acceleration ``v^2 |kappa|`` under ``max_lat_accel`` and respects acceleration/braking limits
(forward/backward passes over the route), so the car slows down before and in turns.

Capture schedules: a constant time interval (as the reference thesis did; the car stopping or
slowing gives more frames per metre) or a constant travelled distance.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from ..errors import ConfigError
from .route import Route, _wrap_angle, load_route

__all__ = ["Route", "VehicleParams", "CaptureSchedule", "Trajectory", "load_route", "drive",
           "capture_times", "ackermann_angles", "sweep_column_times", "cast_with_motion"]


@dataclass(frozen=True)
class VehicleParams:
    """Kinematic car and controller parameters (SI units).

    wheelbase_m / track_m: axle distance and front track (Ackermann wheel angles).
    max_steer_deg: virtual front-wheel steering limit. max_speed_mps: speed on straights.
    max_lat_accel_mps2: lateral-acceleration limit of the speed profile (slows in turns).
    max_accel_mps2 / max_decel_mps2: longitudinal limits. lookahead_s / lookahead_min_m /
    lookahead_max_m: pure-pursuit lookahead ``Ld = clip(lookahead_s * v, min, max)``.
    lane_offset_m: lateral offset from the route (+ = left). corner_radius_m: corners of the route
    are rounded to this radius before following it (0 = follow the polyline as given).
    dt_s: integration step. speed_gain: 1/s, first-order tracking of the target speed.
    """

    wheelbase_m: float = 2.7
    track_m: float = 1.6
    max_steer_deg: float = 35.0
    max_speed_mps: float = 10.0
    max_lat_accel_mps2: float = 2.0
    max_accel_mps2: float = 1.5
    max_decel_mps2: float = 3.0
    lookahead_s: float = 0.8
    lookahead_min_m: float = 3.0
    lookahead_max_m: float = 12.0
    lane_offset_m: float = 0.0
    corner_radius_m: float = 6.0
    dt_s: float = 0.01
    speed_gain: float = 2.0

    def validate(self, source: str | None = None, prefix: str = "vehicle.") -> "VehicleParams":
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise ConfigError(source, prefix + f.name, f"expected a finite number, got {v!r}")
            if f.name != "lane_offset_m" and v < 0:
                raise ConfigError(source, prefix + f.name, f"expected >= 0, got {v}")
        for name in ("wheelbase_m", "max_steer_deg", "max_speed_mps", "max_lat_accel_mps2",
                     "max_accel_mps2", "max_decel_mps2", "lookahead_min_m", "dt_s", "speed_gain"):
            if getattr(self, name) <= 0:
                raise ConfigError(source, prefix + name, f"expected > 0, got {getattr(self, name)}")
        if self.max_steer_deg >= 89:
            raise ConfigError(source, prefix + "max_steer_deg", f"expected < 89 degrees, got {self.max_steer_deg}")
        if self.lookahead_max_m < self.lookahead_min_m:
            raise ConfigError(source, prefix + "lookahead_max_m", "must be >= lookahead_min_m")
        return self

    @classmethod
    def from_dict(cls, d: dict | None, source: str | None = None, prefix: str = "vehicle.") -> "VehicleParams":
        d = dict(d or {})
        known = {f.name for f in fields(cls)}
        for k in d:
            if k not in known:
                raise ConfigError(source, prefix + k, f"unknown field (expected one of: {', '.join(sorted(known))})")
        return cls(**d).validate(source, prefix)

    def to_json(self) -> dict:
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}


def ackermann_angles(steer: np.ndarray, wheelbase: float, track: float) -> tuple[np.ndarray, np.ndarray]:
    """(left, right) front-wheel angles (rad) for a virtual bicycle angle ``steer`` (rad)."""
    steer = np.asarray(steer, float)
    with np.errstate(divide="ignore"):
        R = wheelbase / np.tan(steer)  # signed turn radius of the rear-axle centre
    left = np.where(steer == 0, 0.0, np.arctan(wheelbase / (R - track / 2)))
    right = np.where(steer == 0, 0.0, np.arctan(wheelbase / (R + track / 2)))
    return left, right


def speed_profile(route: Route, params: VehicleParams, spacing: float = 0.5,
                  end_speed: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Target speed (m/s) along the route: (s (M,), v (M,)).

    ``v = min(max_speed, sqrt(max_lat_accel / |kappa|))``, then a backward pass (braking limit,
    so the car slows *before* a turn) and a forward pass (acceleration limit). Closed routes wrap;
    open routes end at ``end_speed`` (default 0: stop at the last waypoint).
    """
    s = route.resampled(spacing)
    ds = np.diff(s, append=route.length if route.closed else s[-1] + spacing)
    kappa = np.abs(route.curvature(s, window=max(2.0 * spacing, 4.0)))
    v = np.minimum(params.max_speed_mps, np.sqrt(params.max_lat_accel_mps2 / np.maximum(kappa, 1e-9)))
    n = len(v)
    if not route.closed:
        v[-1] = min(v[-1], 0.0 if end_speed is None else end_speed)
    passes = 2 if route.closed else 1
    a_d, a_a = params.max_decel_mps2, params.max_accel_mps2
    for _ in range(passes):  # backward: v[i] <= sqrt(v[i+1]^2 + 2 a_dec ds)
        for i in range(n - 2 if not route.closed else n - 1, -1, -1):
            j = (i + 1) % n
            v[i] = min(v[i], math.sqrt(v[j] ** 2 + 2 * a_d * ds[i]))
    for _ in range(passes):  # forward
        for i in range(1, n) if not route.closed else range(n):
            j = i - 1
            v[i] = min(v[i], math.sqrt(v[j] ** 2 + 2 * a_a * ds[j]))
    return s, v


@dataclass
class Trajectory:
    """A driven trajectory sampled every ``dt`` seconds. All arrays (M,).

    t (s), x, y, z (m, rear-axle centre), yaw (rad), pitch (rad, from the route grade; roll = 0),
    v (m/s), steer (rad, virtual front wheel), s_route (m, arc length of the closest point on the
    followed route), lateral (m, signed offset from the *un-offset* route, + = left),
    dist (m, travelled distance).
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    yaw: np.ndarray
    pitch: np.ndarray
    v: np.ndarray
    steer: np.ndarray
    s_route: np.ndarray
    lateral: np.ndarray
    dist: np.ndarray
    route: Route | None = None
    params: VehicleParams = field(default_factory=VehicleParams)

    def __len__(self) -> int:
        return len(self.t)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    def sample(self, times: np.ndarray) -> dict[str, np.ndarray]:
        """Linear interpolation of every state at ``times`` (s); yaw is unwrapped first."""
        times = np.asarray(times, float)
        out = {}
        for k in ("x", "y", "z", "pitch", "v", "steer", "dist", "lateral"):
            out[k] = np.interp(times, self.t, getattr(self, k))
        out["yaw"] = _wrap_angle(np.interp(times, self.t, np.unwrap(self.yaw)))
        return out

    def poses(self, times: np.ndarray) -> np.ndarray:
        """(K, 4, 4) world_from_vehicle at ``times`` (s)."""
        st = self.sample(times)
        return _pose_batch(st["x"], st["y"], st["z"], st["yaw"], st["pitch"])


def _pose_batch(x, y, z, yaw, pitch) -> np.ndarray:
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    T = np.tile(np.eye(4), (len(x), 1, 1))
    # R = Rz(yaw) @ Ry(pitch) (roll = 0), the convention of sim.transforms.rot_rpy
    T[:, 0, 0], T[:, 0, 1], T[:, 0, 2] = cy * cp, -sy, cy * sp
    T[:, 1, 0], T[:, 1, 1], T[:, 1, 2] = sy * cp, cy, sy * sp
    T[:, 2, 0], T[:, 2, 1], T[:, 2, 2] = -sp, 0.0, cp
    T[:, 0, 3], T[:, 1, 3], T[:, 2, 3] = x, y, z
    return T


REC_CHUNK = 1 << 14  # steps of the first record block (doubled when full)
PROGRESS_MIN_STEPS = 20_000  # a drive this long (about 10-20 s of planning) shows a progress bar


def drive(route: Route, params: VehicleParams | None = None, *, laps: float = 1.0,
          distance_m: float | None = None, start_m: float = 0.0, start_from_rest: bool = False,
          max_time_s: float | None = None, until_s: float | None = None,
          until_m: float | None = None, progress: bool = False) -> Trajectory:
    """Drive ``route`` with the kinematic bicycle model and pure pursuit.

    The car starts on the (offset) route at arc length ``start_m``, heading along it, at the
    profile speed there (or at rest), and drives ``distance_m`` metres (default ``laps`` times the
    route length; an open route ends where it ends). Deterministic: no randomness.
    ``until_s`` / ``until_m`` stop early, after the first step at or past that time / distance:
    the states up to there are exactly those of the full drive (a prefix), so capturing the first
    N frames does not depend on how far the car drives after them. ``progress``: a bar of the
    metres driven when the drive is long (:data:`PROGRESS_MIN_STEPS`; ~1 ms a step in Python).
    """
    params = (params or VehicleParams()).validate()
    base = route
    follow = route.filleted(params.corner_radius_m).offset(params.lane_offset_m) \
        if params.lane_offset_m else route.filleted(params.corner_radius_m)
    # plan with 80 % of the braking and 90 % of the lateral limit: the speed loop lags the plan a
    # little, and the headroom keeps the driven car within the limits
    plan = VehicleParams(**{**params.to_json(), "max_decel_mps2": 0.8 * params.max_decel_mps2,
                            "max_lat_accel_mps2": 0.9 * params.max_lat_accel_mps2})
    prof_s, prof_v = speed_profile(follow, plan)
    total = float(distance_m) if distance_m is not None else laps * follow.length
    if not route.closed:
        total = min(total, follow.length - start_m)
    if not total > 0:
        raise ConfigError(None, "distance_m", f"nothing to drive (distance {total:.2f} m)")
    L = params.wheelbase_m
    dmax = math.radians(params.max_steer_deg)
    dt = params.dt_s
    p0 = follow.position(start_m)
    x, y = float(p0[0]), float(p0[1])
    yaw = float(follow.heading(start_m))

    period = follow.length if follow.closed else None
    fan = np.linspace(0.0, 1.0, 9)

    if period is not None:  # np.interp(..., period=period)'s tables, made once (it sorts them every call)
        xp = np.asarray(prof_s, np.float64) % period
        order = np.argsort(xp)
        xp, fp = xp[order], np.asarray(prof_v)[order]
        XP = np.concatenate((xp[-1:] - period, xp, xp[0:1] + period))
        FP = np.concatenate((fp[-1:], fp, fp[0:1]))

    def v_target(s: float, ahead: float) -> float:
        """The slowest planned speed over [s, s + ahead]."""
        ss = s + ahead * fan
        if follow.closed:
            return float(np.interp(np.mod(ss, follow.length) % period, XP, FP).min())
        return float(np.interp(np.clip(ss, 0.0, follow.length), prof_s, prof_v).min())

    lk_lo, lk_hi = params.lookahead_min_m, params.lookahead_max_m

    def lookahead(v: float) -> float:
        return float(min(max(params.lookahead_s * max(v, 0.5), lk_lo), lk_hi))  # (= np.clip for numbers)

    v = 0.0
    if not start_from_rest:  # the planned speed at the start (a fixed point of the look-ahead)
        v = v_target(start_m, lookahead(params.max_speed_mps))
        for _ in range(5):
            v = v_target(start_m, v / params.speed_gain + lookahead(v))
    if start_from_rest and not route.closed and v_target(start_m, 0.0) == 0:
        raise ConfigError(None, "route", "the route's speed profile is 0 at the start")
    limit_t = max_time_s if max_time_s is not None else 20.0 * total / max(min(prof_v.max(), params.max_speed_mps), 0.1) + 600
    n_est = int(limit_t / dt) + 2  # the most steps (a stuck car stops there)
    rec = np.empty((min(n_est, REC_CHUNK), 10))  # grown as the car drives (n_est is ~20x the expected)
    goal = min(total, until_m) if until_m is not None else total
    bar = None
    if progress and goal / max(params.max_speed_mps, 1e-3) / dt >= PROGRESS_MIN_STEPS:
        from tqdm import tqdm

        bar = tqdm(total=int(math.ceil(goal)), desc="driving", unit="m")
    s_prog = float(start_m)  # unwrapped progress along the followed route
    dist = 0.0
    t = 0.0
    i = 0
    # a local window around the current progress keeps projection O(1) and avoids jumping to
    # another part of a route that passes near itself
    while True:
        s_loc = _local_project(follow, x, y, s_prog)
        s_prog = s_loc
        Ld = lookahead(v)
        # the slowest planned speed over the stretch the car reaches within the speed loop's lag
        # (1 / speed_gain) plus the lookahead (pure pursuit starts turning that far before a turn)
        vt = v_target(s_prog, v / params.speed_gain + Ld)
        if not follow.closed and total - dist > 0.05:
            vt = max(vt, 0.5)  # creep the last metres of an open route instead of stalling before its end
        tx, ty, _ = follow.position1(s_prog + Ld)
        alpha = math.atan2(ty - y, tx - x) - yaw
        alpha = (alpha + math.pi) % (2 * math.pi) - math.pi
        ld_act = max(math.hypot(tx - x, ty - y), 1e-6)
        steer = float(min(max(math.atan2(2.0 * L * math.sin(alpha), ld_act), -dmax), dmax))
        zz = follow.position1(s_prog)[2]
        pitch = -math.atan(follow.grade1(s_prog))
        if i == len(rec):
            rec = np.concatenate([rec, np.empty((min(len(rec), n_est - len(rec)), 10))])
        rec[i] = (t, x, y, zz, yaw, pitch, v, steer, s_prog, dist)
        i += 1
        if bar is not None and i % 1024 == 0:
            bar.update(min(int(dist), bar.total) - bar.n)
        if dist >= total - 1e-9 or i >= n_est or (until_s is not None and t >= until_s) \
                or (until_m is not None and dist >= until_m):
            break
        # remaining distance: stop exactly at the end
        a = params.speed_gain * (vt - v)
        a = min(max(a, -params.max_decel_mps2), params.max_accel_mps2)
        v_new = max(v + a * dt, 0.0)
        step = 0.5 * (v + v_new) * dt
        h = dt
        if dist + step > total:  # shorten the last step to land on the end distance
            frac = (total - dist) / max(step, 1e-12)
            h = dt * frac
            v_new = v + (v_new - v) * frac
            step = total - dist
        vm = 0.5 * (v + v_new)
        # exact integration of the bicycle model over the step at constant steer and mean speed
        w = vm * math.tan(steer) / L
        if abs(w * h) < 1e-9:
            x += vm * h * math.cos(yaw)
            y += vm * h * math.sin(yaw)
        else:
            R = vm / w
            x += R * (math.sin(yaw + w * h) - math.sin(yaw))
            y += -R * (math.cos(yaw + w * h) - math.cos(yaw))
            yaw += w * h
        yaw = (yaw + math.pi) % (2 * math.pi) - math.pi
        v = v_new
        dist += step
        t += h
        if v < 1e-6 and vt < 1e-6:  # stopped for good
            break
    if bar is not None:
        bar.update(bar.total - bar.n)
        bar.close()
    rec = rec[:i]
    lat = base.project(rec[:, 1:3])[1]
    s_route = np.mod(rec[:, 8], follow.length) if follow.closed else rec[:, 8]
    return Trajectory(t=rec[:, 0], x=rec[:, 1], y=rec[:, 2], z=rec[:, 3], yaw=rec[:, 4],
                      pitch=rec[:, 5], v=rec[:, 6], steer=rec[:, 7], s_route=s_route,
                      lateral=lat, dist=rec[:, 9], route=follow, params=params)


_WINDOW_OFFSETS: dict = {}  # window -> np.linspace(-0.3 window, window, 121)
_AR41 = np.arange(41, dtype=np.float64)


def _linspace41(lo: float, hi: float) -> np.ndarray:
    """``np.linspace(lo, hi, 41)`` by NumPy's own steps (arange * step + start, the end set to
    ``hi``) without its per-call overhead; the same values."""
    step = (hi - lo) / 40
    if step == 0 or not math.isfinite(step):
        return np.linspace(lo, hi, 41)
    y = _AR41 * step
    y += lo
    y[-1] = hi
    return y


def _local_project(route: Route, x: float, y: float, s_prog: float, window: float = 15.0) -> float:
    """Progress (unwrapped arc length) of the closest point within ``s_prog +- window``."""
    off = _WINDOW_OFFSETS.get(window)
    if off is None:
        off = _WINDOW_OFFSETS[window] = np.linspace(-window * 0.3, window, 121)
    ss = s_prog + off
    if not route.closed:
        ss = np.clip(ss, 0.0, route.length)
    pts = route.position(ss)
    d2 = (pts[:, 0] - x) ** 2 + (pts[:, 1] - y) ** 2
    k = int(np.argmin(d2))
    # refine on the segment between neighbours
    lo, hi = ss[max(k - 1, 0)], ss[min(k + 1, len(ss) - 1)]
    fine = _linspace41(lo, hi)
    pts = route.position(fine)
    d2 = (pts[:, 0] - x) ** 2 + (pts[:, 1] - y) ** 2
    return float(max(fine[int(np.argmin(d2))], s_prog - window * 0.3))


# ---------------------------------------------------------------------------------------------
# capture schedule
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CaptureSchedule:
    """When frames are captured: ``mode`` "time" (every ``interval`` seconds) or "distance"
    (every ``interval`` metres travelled), starting at ``offset`` (s or m)."""

    mode: str = "time"
    interval: float = 0.5
    offset: float = 0.0

    def validate(self, source: str | None = None) -> "CaptureSchedule":
        if self.mode not in ("time", "distance"):
            raise ConfigError(source, "capture.mode", f"expected 'time' or 'distance', got {self.mode!r}")
        if not (isinstance(self.interval, (int, float)) and math.isfinite(self.interval) and self.interval > 0):
            raise ConfigError(source, "capture.interval", f"expected a positive number, got {self.interval!r}")
        if not (isinstance(self.offset, (int, float)) and math.isfinite(self.offset) and self.offset >= 0):
            raise ConfigError(source, "capture.offset", f"expected a number >= 0, got {self.offset!r}")
        return self

    def to_json(self) -> dict:
        return {"mode": self.mode, "interval": float(self.interval), "offset": float(self.offset)}


def capture_times(traj: Trajectory, schedule: CaptureSchedule, max_frames: int | None = None) -> np.ndarray:
    """Capture timestamps (s) along ``traj``.

    time: ``offset + k * interval`` within the trajectory's duration. distance: the times at
    which the travelled distance reaches ``offset + k * interval`` (linear interpolation within
    an integration step, exact to the step's constant speed).
    """
    schedule.validate()
    if schedule.mode == "time":
        n = int(math.floor((traj.t[-1] - traj.t[0] - schedule.offset) / schedule.interval + 1e-9)) + 1
        times = traj.t[0] + schedule.offset + schedule.interval * np.arange(max(n, 0))
    else:
        d = traj.dist
        n = int(math.floor((d[-1] - schedule.offset) / schedule.interval + 1e-9)) + 1
        marks = schedule.offset + schedule.interval * np.arange(max(n, 0))
        # dist is non-decreasing; interpolate time at each mark (strictly increasing part only)
        keep = np.concatenate([[True], np.diff(d) > 0])
        times = np.interp(marks, d[keep], traj.t[keep])
    if max_frames is not None:
        times = times[:max_frames]
    return times


# LiDAR motion distortion lives in sim.capture.motion (re-exported here for old imports)
from .motion import cast_with_motion, column_group_spec, sweep_column_times  # noqa: E402,F401
