"""Drive-mode jobs: the route, vehicle and capture schedule of a run, the drive and its capture
times as one :class:`~sim.generation.plan._Job` per frame, and the per-sequence drive statistics."""
from __future__ import annotations

from ..capture.rig import Rig
from ..errors import ConfigError
from .plan import _Context, _Job


def _drive_setup(scene, rig: Rig, route, vehicle, capture):
    from ..capture.vehicle import CaptureSchedule, Route, VehicleParams, load_route

    if route is None:
        if not scene.routes:
            raise ConfigError(None, "--route", f"scene '{scene.name}' has no routes; give --route FILE")
        route = "loop" if "loop" in scene.routes else sorted(scene.routes)[0]
    r = route if isinstance(route, Route) else load_route(route, scene)  # a Route: a plan's recipe
    vp = {**(rig.vehicle or {}), **(vehicle or {})} if not isinstance(vehicle, VehicleParams) else vehicle.to_json()
    params = VehicleParams.from_dict(vp)
    if capture is None:
        capture = CaptureSchedule()
    elif isinstance(capture, dict):
        capture = CaptureSchedule(**capture)
    capture.validate()
    return r, params, capture



STEP_BYTES = 400  # a drive's memory per simulation step: the record, the trajectory's arrays, interpolation copies


def check_drive(route, params, capture, frames, laps: float, speed_scales=(1.0,)) -> None:
    """Refuse, before driving, one drive per ``speed_scales`` entry, each of ``laps`` laps (at most
    ``frames`` captures), whose plan or trajectory would not fit the memory limit
    (:mod:`sim.budget`), from lower estimates: the car at its top speed all the way (``params``'
    times the drive's speed scale, as its traversal drives it)."""
    from ..budget import check_memory, check_plan

    scales = [float(x) for x in speed_scales]
    total = laps * route.length if route.closed else min(laps, 1.0) * route.length
    n_all = 0
    steps = 0.0
    for sc in scales:
        vmax = max(params.max_speed_mps * sc, 1e-3)
        duration = total / vmax
        if capture.mode == "time":
            n = int(max(0.0, duration - capture.offset) // capture.interval) + 1
        else:
            n = int(max(0.0, total - capture.offset) // capture.interval) + 1
        if frames is not None and n > frames:  # the drive stops after the last requested capture
            n = frames
            end = capture.offset + (frames - 1) * capture.interval + 1.0
            duration = min(duration, end if capture.mode == "time" else end / vmax)
        n_all += n
        steps += duration / params.dt_s
    drives = len(scales)
    what = f"{laps:g} laps of route '{route.name}' ({route.length:.0f} m)" + (f" x {drives} traversals" if drives > 1 else "")
    check_plan(n_all, f"{what}: about {n_all:,} frames", field="--laps")
    check_memory(steps * STEP_BYTES, None, "--laps", "a drive whose trajectory fits",
                 f"{what}: {steps:,.0f} simulation steps of {params.dt_s:g} s")


def _drive_jobs(ctx: _Context, route, params, capture, frames, *, first_frame: int, laps: float,
                pose_error=None, pose_error_seed: int = 0, start_m: float = 0.0, progress: bool = False) -> list[_Job]:
    from ..capture.vehicle import capture_times, drive

    until = {}
    if frames is not None:  # drive only as far as the last requested capture (plus a margin)
        end = capture.offset + (frames - 1) * capture.interval
        until = {"until_s": end + 1.0} if capture.mode == "time" else {"until_m": end + 2.0}
    traj = drive(route, params, laps=laps, start_m=start_m, progress=progress, **until)
    ctx.traj = traj
    times = capture_times(traj, capture, max_frames=frames)
    if len(times) == 0:
        raise ConfigError(None, "capture.interval", "the interval is longer than the drive: no frame captured")
    poses = traj.poses(times)
    st = traj.sample(times)
    noisy = pose_error.apply(poses, times, pose_error_seed) if pose_error is not None and pose_error.enabled else None
    jobs = []
    for k, t in enumerate(times):
        jobs.append(_Job(frame=first_frame + k, ctx=ctx, seq_index=k, t=float(t), pose=poses[k],
                         pose_noisy=None if noisy is None else noisy[k],
                         state={"speed_mps": float(st["v"][k]), "steer_rad": float(st["steer"][k]),
                                "distance_m": float(st["dist"][k]), "lateral_m": float(st["lateral"][k])}))
    return jobs



def _drive_stats(records: list[dict]) -> dict:
    per: dict[str, dict] = {}
    for r in records:
        s = per.setdefault(r["sequence"], {"frames": 0, "duration_s": 0.0, "distance_m": 0.0})
        s["frames"] += 1
        s["duration_s"] = max(s["duration_s"], float(r["timestamp_s"]))
        s["distance_m"] = max(s["distance_m"], float(r["state"].get("distance_m", 0.0)))
    return {"frames": len(records), "sequences": per}

