"""Dataset generation: the library functions behind ``simgen generate`` and ``generate-placerec``.

- :func:`generate` -- ``mode="random"``: every frame's rig pose drawn under capture rules
  (:mod:`sim.capture.rules`); ``mode="drive"``: a vehicle drives a route and captures at a
  constant time or distance interval (:mod:`sim.capture.vehicle`).
- :func:`generate_placerec` -- N traversals of one route under changed conditions
  (:mod:`sim.capture.traversals`), one dataset with one sequence per traversal.

Both write the dataset folder of :mod:`sim.io.dataset` (resumable: re-running the same call skips
finished frames). Randomness: each frame's pose sample and sensor noise depend only on
``(seed, frame index)`` (LiDAR noise is keyed by the sensor seed and the frame index through the
caster's ``pose_offset``), so frames may be produced in any order or in shards, and a resumed
run is byte-identical to an uninterrupted one.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .capture.rig import Rig, RigSensor, default_rig
from .errors import ConfigError

__all__ = ["generate", "generate_placerec", "default_rules", "sensor_seed", "load_rules"]


def sensor_seed(seed: int, sensor_index: int, traversal_index: int = 0) -> int:
    """The noise seed of one sensor (32-bit); frames are told apart by the frame index."""
    return int(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(sensor_index), int(traversal_index),
                                       0x73656E73]).generate_state(1)[0])


def _scene(scene, scene_seed: int):
    if isinstance(scene, (str, Path)):
        from .registry import load_scene
        return load_scene(scene, scene_seed)
    return scene


def _rig(rig, mode: str) -> Rig:
    if rig is None:
        return default_rig(mode)
    if isinstance(rig, Rig):
        return rig
    from .capture.rig import load_rig, rig_from_dict
    if isinstance(rig, dict):
        return rig_from_dict(rig)
    return load_rig(rig)


def load_rules(path_or_dict, *, source: str | None = None):
    """:class:`~sim.capture.rules.CaptureRules` from a YAML file (its ``rules:`` section, or the
    whole file) or a mapping."""
    from .capture.rules import CaptureRules

    if path_or_dict is None:
        return None
    if isinstance(path_or_dict, CaptureRules):
        return path_or_dict
    if isinstance(path_or_dict, dict):
        d = path_or_dict
    else:
        from .yamlio import read_yaml
        source = str(path_or_dict)
        d = read_yaml(path_or_dict)
    if isinstance(d, dict) and isinstance(d.get("rules"), dict) and len(d) == 1:
        d = d["rules"]
    return CaptureRules.from_dict(d, source)


def default_rules(scene, margin: float = 2.0):
    """Rules used when none are given: inside the scene's xy bounds (less ``margin`` m),
    1-3 m above the ground below, 0.5 m from any mesh, pitch and roll within +-10 / +-3 deg,
    any yaw, at most 70 % sky and at least 2 distinct layers in view."""
    from .capture.rules import CaptureRules

    wm = scene.world_mesh()
    if wm.n_faces == 0:
        raise ConfigError(None, "scene", "the scene is empty")
    lo, hi = wm.vertices.min(0), wm.vertices.max(0)
    m = min(margin, 0.25 * float(min(hi[0] - lo[0], hi[1] - lo[1])))
    return CaptureRules.from_dict({
        "region": {"x": [float(lo[0] + m), float(hi[0] - m)], "y": [float(lo[1] + m), float(hi[1] - m)]},
        "height_min": 1.0, "height_max": 3.0, "clearance_min": 0.5,
        "pitch_deg": [-10, 10], "roll_deg": [-3, 3], "max_sky_fraction": 0.7, "min_distinct_layers": 2,
    }, "default rules")


# ---------------------------------------------------------------------------------------------
# the per-frame plan
# ---------------------------------------------------------------------------------------------
@dataclass
class _Context:
    """What frames of one sequence share: scene, rig, appearance, trajectory, seeds."""

    name: str
    index: int
    scene: Any
    rig: Rig
    appearance: Any
    traj: Any = None
    sensor_seeds: dict = field(default_factory=dict)
    appearance_for: Callable | None = None  # frame index -> Appearance (per-frame variation)
    needs_caster: bool = False  # random mode: the rules ray-cast even for a camera-only rig
    caster: Any = None
    renderers: dict = field(default_factory=dict)

    def close(self) -> None:
        for r in self.renderers.values():
            try:
                r.close()
            except Exception:  # pragma: no cover
                pass
        self.renderers.clear()
        if self.caster is not None and hasattr(self.caster, "close"):
            self.caster.close()
        self.caster = None


@dataclass
class _Job:
    frame: int
    ctx: _Context
    seq_index: int
    t: float
    pose: np.ndarray | None  # None: random mode, sampled when needed
    pose_noisy: np.ndarray | None = None
    state: dict = field(default_factory=dict)


def _camera_files(frames, outputs) -> dict[str, bytes]:
    from .io import camera_export as ce

    fn = getattr(ce, "frame_files", None) or ce._frame_files
    if "instance" not in outputs:
        frames = replace(frames, instance=None)
    if "semantic" not in outputs and "instance" not in outputs:
        frames = replace(frames, semantic=None)
    ce.check_exportable(frames)
    try:
        return fn(frames, 0, None, 1)
    except TypeError:
        return fn(frames, 0)


def encode_workers() -> int:
    """Threads that encode and write frames: ``SIMGEN_ENCODE_WORKERS`` or min(8, CPUs)."""
    import os

    v = os.environ.get("SIMGEN_ENCODE_WORKERS")
    if v:
        try:
            n = int(v)
        except ValueError:
            raise ConfigError(None, "SIMGEN_ENCODE_WORKERS", f"expected a positive integer, got '{v}'") from None
        if n < 1:
            raise ConfigError(None, "SIMGEN_ENCODE_WORKERS", f"expected a positive integer, got '{v}'")
        return n
    return max(1, min(8, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)))


def _run(out, header: dict, jobs: list[_Job], *, seed: int, backend: str, overwrite: bool, progress: bool,
         sampler_for: Callable | None, motion: dict | None, batch: int, finish_extra: Callable[[list], dict]) -> Path:
    """Write every job's frame (skipping finished ones) and finish the dataset."""
    from .io.dataset import DatasetWriter
    from .io.lidar_export import scan_files

    cfg = dict(header["config"])
    cfg.pop("frames", None)
    writer = DatasetWriter(out, header, fingerprint_of={**header, "config": cfg}, overwrite=overwrite)
    records: list[dict | None] = [None] * len(jobs)
    todo = []
    for n, job in enumerate(jobs):
        key = {"sequence": job.ctx.name, "sequence_index": job.seq_index}
        rec = writer.existing(job.frame, key)
        if rec is not None:
            records[n] = rec
        else:
            todo.append(n)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc="generating", unit="frame")
    left: dict[int, int] = {}  # frames still to do per context: free its caster/renderers after the last
    for n in todo:
        left[id(jobs[n].ctx)] = left.get(id(jobs[n].ctx), 0) + 1

    def encode_write(n: int, j: int, ctx: _Context, raw: dict) -> None:
        """Bytes of every file of frame ``n`` (``j``-th of its batch), then its atomic frame folder.

        Runs in a worker thread: PNG/zlib encoding and sha256 release the GIL, so frames encode
        in parallel; each frame has its own folder and the index is rebuilt in frame order."""
        job = jobs[n]
        files: dict[str, bytes] = {}
        sens: dict[str, dict] = {}
        for s in ctx.rig.sensors:
            d = f"frames/{job.frame:06d}/{s.name}"
            if s.kind == "lidar":
                scan = raw[s.name][j]
                fl = scan_files(scan, 0, scene=ctx.scene, seed=ctx.sensor_seeds[s.name],
                                extra_meta={"frame": job.frame, "sequence": ctx.name})
                sens[s.name] = {"kind": "lidar", "dir": d, "world_from_sensor": np.asarray(scan.poses[0]).tolist(),
                                "returns": int(np.count_nonzero(scan.hit[0]))}
            else:
                fr = raw[s.name][j]
                fl = _camera_files(fr, set(s.outputs))
                sens[s.name] = {"kind": "camera", "dir": d, "world_from_sensor": np.asarray(fr.poses[0]).tolist()}
            files.update({f"{s.name}/{name}": data for name, data in fl.items()})
        rec = {"sequence": ctx.name, "sequence_index": job.seq_index, "timestamp_s": float(job.t),
               "pose": job.pose.tolist(),
               "pose_noisy": None if job.pose_noisy is None else job.pose_noisy.tolist(),
               "sensors": sens, "state": job.state}
        records[n] = writer.write_frame(job.frame, rec, files)
        if bar is not None:
            bar.update(1)

    from concurrent.futures import ThreadPoolExecutor

    workers = encode_workers()
    pool = ThreadPoolExecutor(workers, thread_name_prefix="simgen-write")  # encoding + writing overlap the next batch
    pending: list = []
    try:
        k = 0
        while k < len(todo):
            # a batch: consecutive frames of one context
            ctx = jobs[todo[k]].ctx
            chunk = [todo[k]]
            while (len(chunk) < batch and k + len(chunk) < len(todo) and jobs[todo[k + len(chunk)]].ctx is ctx
                   and todo[k + len(chunk)] == chunk[-1] + 1):
                chunk.append(todo[k + len(chunk)])
            k += len(chunk)
            _prepare(ctx, backend)
            for n in chunk:  # random mode: sample the poses now
                job = jobs[n]
                if job.pose is None:
                    smp = sampler_for(ctx).sample(seed, job.frame)
                    job.pose = smp.pose
                    job.state = {"attempts": smp.attempts, "rejected": smp.rejected}
            poses = np.stack([jobs[n].pose for n in chunk])
            raw: dict[str, list] = {}
            for s in ctx.rig.sensors:
                P = poses @ s.rig_from_sensor
                if s.kind == "lidar":
                    sseed = ctx.sensor_seeds[s.name]
                    if motion and motion.get("enabled") and ctx.traj is not None:
                        from .capture.vehicle import cast_with_motion
                        raw[s.name] = [
                            cast_with_motion(ctx.caster, s.spec, lambda tt, T=s.rig_from_sensor: ctx.traj.poses(tt) @ T,
                                             jobs[n].t, groups=motion.get("groups", 64),
                                             seed=int(np.random.SeedSequence([sseed, jobs[n].frame]).generate_state(1)[0]))
                            for n in chunk]
                    else:  # noise is keyed by (sensor seed, frame index): batching does not change it
                        sb = ctx.caster.cast(s.spec, P, seed=sseed, pose_offset=jobs[chunk[0]].frame)
                        raw[s.name] = [sb[j] for j in range(len(chunk))]  # one-scan batches: meta "index" 0
                else:
                    want = set(s.outputs)
                    kw = dict(rgb="rgb" in want, depth="depth" in want, segmentation=bool(want & {"semantic", "instance"}))
                    rend = ctx.renderers[s.name]
                    if ctx.appearance_for is None:
                        fr = rend.render(P, **kw)
                        raw[s.name] = [fr[j] for j in range(len(chunk))]
                    else:  # a new look every frame: lighting, sky, colours (labels unaffected)
                        raw[s.name] = []
                        for j, n in enumerate(chunk):
                            rend.set_appearance(ctx.appearance_for(jobs[n].frame))
                            raw[s.name].append(rend.render(P[j:j + 1], **kw))
            while len(pending) > 2 * max(workers, batch):
                pending.pop(0).result()
            pending.extend(pool.submit(encode_write, n, j, ctx, raw) for j, n in enumerate(chunk))
            left[id(ctx)] -= len(chunk)
            if left[id(ctx)] == 0 and ctx is not jobs[-1].ctx:
                ctx.close()  # a finished traversal: free its BVH and GL context
        for f in pending:
            f.result()
    finally:
        for f in pending:
            f.cancel()
        pool.shutdown(wait=True)
        if bar is not None:
            bar.close()
        for c in {id(j.ctx): j.ctx for j in jobs}.values():
            c.close()
    writer.finish(len(jobs), stats=finish_extra(records))
    return Path(out)


def _prepare(ctx: _Context, backend: str) -> None:
    if ctx.caster is None and (ctx.rig.lidars or ctx.needs_caster):
        from .backends import get_raycaster
        ctx.caster = get_raycaster(ctx.scene, backend)
    for s in ctx.rig.cameras:
        if s.name not in ctx.renderers:
            from .backends.mujoco_render import MujocoRenderer
            ctx.renderers[s.name] = MujocoRenderer(ctx.scene, s.spec, ctx.appearance)


def _scene_json(scene) -> dict:
    return {"name": scene.name, "seed": int(scene.seed), "source": str(scene.source or ""),
            "objects": len(scene.instances), "triangles": int(scene.world_mesh().n_faces)}


def _check_frames(frames, field="--frames") -> int | None:
    if frames is None:
        return None
    if isinstance(frames, bool) or not isinstance(frames, (int, np.integer)) or frames < 1:
        raise ConfigError(None, field, f"expected a positive integer, got {frames!r}")
    return int(frames)


def _drive_setup(scene, rig: Rig, route, vehicle, capture):
    from .capture.vehicle import CaptureSchedule, VehicleParams, load_route

    if route is None:
        if not scene.routes:
            raise ConfigError(None, "--route", f"scene '{scene.name}' has no routes; give --route FILE")
        route = "loop" if "loop" in scene.routes else sorted(scene.routes)[0]
    r = load_route(route, scene)
    vp = {**(rig.vehicle or {}), **(vehicle or {})} if not isinstance(vehicle, VehicleParams) else vehicle.to_json()
    params = VehicleParams.from_dict(vp)
    if capture is None:
        capture = CaptureSchedule()
    elif isinstance(capture, dict):
        capture = CaptureSchedule(**capture)
    capture.validate()
    return r, params, capture


def _drive_jobs(ctx: _Context, route, params, capture, frames, *, first_frame: int, laps: float,
                pose_error=None, pose_error_seed: int = 0, start_m: float = 0.0) -> list[_Job]:
    from .capture.vehicle import capture_times, drive

    until = {}
    if frames is not None:  # drive only as far as the last requested capture (plus a margin)
        end = capture.offset + (frames - 1) * capture.interval
        until = {"until_s": end + 1.0} if capture.mode == "time" else {"until_m": end + 2.0}
    traj = drive(route, params, laps=laps, start_m=start_m, **until)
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


# ---------------------------------------------------------------------------------------------
# public API
# ---------------------------------------------------------------------------------------------
def generate(scene, mode: str = "random", rig=None, frames: int | None = 10, out: str | Path = "out/dataset",
             seed: int = 0, *, scene_seed: int = 0, rules=None, route=None, vehicle: dict | None = None,
             capture=None, laps: float = 1.0, motion_distortion: bool = False, distortion_groups: int = 64,
             appearance=None, backend: str = "auto", overwrite: bool = False, progress: bool = True,
             kitti: bool = False, batch: int = 8) -> Path:
    """Generate a dataset (see the module docstring) and return its folder.

    scene: a :class:`~sim.scene.Scene`, a built-in scene name or a scene YAML (loaded with
    ``scene_seed``). rig: a :class:`~sim.capture.rig.Rig`, a rig YAML path or mapping (default:
    OS1-64 + a 640x480 camera, :func:`~sim.capture.rig.default_rig`). frames: frames to write
    (drive: the first N captures; None = the whole drive). seed: the capture seed (poses, noise).
    random mode: ``rules`` (:class:`~sim.capture.rules.CaptureRules`, YAML path or mapping;
    default :func:`default_rules`). drive mode: ``route`` (a scene route name or a waypoint file;
    default the scene's ``loop``), ``vehicle`` (:class:`~sim.capture.vehicle.VehicleParams`
    fields, over the rig's), ``capture`` (:class:`~sim.capture.vehicle.CaptureSchedule` or
    ``{mode, interval, offset}``), ``laps``, ``motion_distortion`` (LiDAR columns cast from
    their own timestamps, in ``distortion_groups`` groups). ``appearance``: a camera
    :class:`~sim.sensors.camera.Appearance` (default neutral), or ``"random"``: a new seeded look
    every frame (time of day, sun, colours; from ``(seed, frame)``). ``kitti``: also write the KITTI
    odometry layout into ``out/kitti``. ``batch``: frames cast/rendered together.
    """
    from .sensors.camera import Appearance

    if mode not in ("random", "drive"):
        raise ConfigError(None, "--mode", f"expected 'random' or 'drive', got {mode!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ConfigError(None, "--seed", f"expected an integer, got {seed!r}")
    frames = _check_frames(frames)
    scene = _scene(scene, scene_seed)
    rig = _rig(rig, mode)
    vary = isinstance(appearance, str) and appearance == "random"
    if isinstance(appearance, str) and not vary:
        raise ConfigError(None, "appearance", f"expected an Appearance or 'random', got {appearance!r}")
    app = appearance if (appearance is not None and not vary) else Appearance.default()
    ctx = _Context(name=mode if mode == "random" else "drive", index=0, scene=scene, rig=rig, appearance=app)
    if vary:
        ctx.appearance_for = lambda frame: Appearance.from_seed(
            int(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(frame), 0x61707065]).generate_state(1)[0]))
    ctx.sensor_seeds = {s.name: sensor_seed(seed, i) for i, s in enumerate(rig.sensors)}
    config: dict[str, Any] = {"mode": mode, "frames": frames, "seed": int(seed)}
    if mode == "random":
        if frames is None:
            raise ConfigError(None, "--frames", "random mode needs a frame count")
        from .capture.rules import PoseSampler, add_stats, new_stats
        rules = load_rules(rules) if rules is not None else default_rules(scene)
        config["rules"] = rules.to_json()
        cams = rig.cameras
        samplers: dict[int, PoseSampler] = {}

        def sampler_for(c: _Context) -> PoseSampler:
            if id(c) not in samplers:
                samplers[id(c)] = PoseSampler(c.scene, rules, view_camera=cams[0].spec if cams else None,
                                              rig_from_view=cams[0].rig_from_sensor if cams else None,
                                              raycaster=c.caster, backend=backend)
            return samplers[id(c)]

        jobs = [_Job(frame=k, ctx=ctx, seq_index=k, t=float(k), pose=None) for k in range(frames)]

        def finish(records):
            st = new_stats()
            for r in records:
                add_stats(st, r["state"])
            return {"rules": st}
    else:
        r, params, capture = _drive_setup(scene, rig, route, vehicle, capture)
        config.update({"route": {"name": r.name, "source": r.source, "closed": r.closed,
                                 "length_m": r.length, "points": r.points.tolist()},
                       "vehicle": params.to_json(), "capture": capture.to_json(), "laps": float(laps),
                       "motion_distortion": {"enabled": bool(motion_distortion), "groups": int(distortion_groups)}})
        jobs = _drive_jobs(ctx, r, params, capture, frames, first_frame=0, laps=laps)
        finish = _drive_stats
        sampler_for = None
    config["appearance"] = "random per frame (Appearance.from_seed of (seed, frame))" if vary else app.to_json()
    header = {"scene": _scene_json(scene), "seed": int(seed), "mode": mode, "config": config,
              "rig": rig.to_json(), "layers": scene.layers.to_json()}
    ctx.needs_caster = mode == "random"
    out = _run(out, header, jobs, seed=seed, backend=backend, overwrite=overwrite, progress=progress,
               sampler_for=sampler_for, motion=config.get("motion_distortion"), batch=batch, finish_extra=finish)
    if kitti:
        from .io.dataset import export_kitti
        export_kitti(out)
    return out


def generate_placerec(scene, traversals=("train", "gallery", "q1", "q2", "q3"), out: str | Path = "out/placerec",
                      *, rig=None, route=None, vehicle: dict | None = None, capture=None,
                      frames: int | None = None, seed: int = 0, scene_seed: int = 0, laps: float = 1.0,
                      pose_error=None, motion_distortion: bool = False, distortion_groups: int = 64,
                      backend: str = "auto", overwrite: bool = False, progress: bool = True,
                      kitti: bool = False, batch: int = 8) -> Path:
    """A place-recognition dataset: one sequence per traversal of the same route.

    traversals: names (conditions from :func:`~sim.capture.traversals.default_traversals`), a list
    of :class:`~sim.capture.traversals.Traversal`, or mappings/a YAML path with ``traversals:``.
    frames: the most frames per traversal (None = the whole drive). pose_error: a
    :class:`~sim.capture.traversals.PoseErrorModel` (or mapping) applied to every traversal after
    the first when traversals are given by name. Other arguments as :func:`generate` (drive mode).
    """
    from .capture.traversals import (PoseErrorModel, Traversal, apply_object_changes, default_traversals,
                                     traversal_seed, traversals_from_config)
    from .capture.vehicle import VehicleParams

    frames = _check_frames(frames)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ConfigError(None, "--seed", f"expected an integer, got {seed!r}")
    if isinstance(pose_error, dict):
        pose_error = PoseErrorModel.from_dict(pose_error)
    if isinstance(traversals, (str, Path)) and str(traversals).endswith((".yaml", ".yml")):
        from .yamlio import read_yaml
        d = read_yaml(traversals)
        travs = traversals_from_config(d.get("traversals") if isinstance(d, dict) else d, str(traversals))
    elif isinstance(traversals, str):
        travs = default_traversals([t.strip() for t in traversals.split(",") if t.strip()], seed, pose_error=pose_error)
    elif all(isinstance(t, str) for t in traversals):
        travs = default_traversals(list(traversals), seed, pose_error=pose_error)
    elif all(isinstance(t, Traversal) for t in traversals):
        travs = list(traversals)
    else:
        travs = traversals_from_config(list(traversals))
    travs = [t if t.seed is not None else replace(t, seed=traversal_seed(seed, i)) for i, t in enumerate(travs)]
    scene = _scene(scene, scene_seed)
    rig = _rig(rig, "drive")
    r, params, capture = _drive_setup(scene, rig, route, vehicle, capture)
    jobs: list[_Job] = []
    reports = []
    for i, tr in enumerate(travs):
        sc, rep = (apply_object_changes(scene, tr.objects, tr.seed, r) if tr.objects.enabled else (scene, {}))
        reports.append(rep)
        sensors = [RigSensor(s.name, s.kind, replace(s.spec, noise=tr.noise_for(s.spec.noise)) if s.kind == "lidar"
                             else s.spec, s.rig_from_sensor, s.outputs) for s in rig.sensors]
        rig_i = Rig(sensors, rig.name, dict(rig.vehicle), rig.source)
        ctx = _Context(name=tr.name, index=i, scene=sc, rig=rig_i, appearance=tr.appearance())
        ctx.sensor_seeds = {s.name: sensor_seed(seed, k, i) for k, s in enumerate(rig_i.sensors)}
        p_i = VehicleParams(**{**params.to_json(), "lane_offset_m": params.lane_offset_m + tr.lane_offset_m,
                               "max_speed_mps": params.max_speed_mps * tr.speed_scale,
                               "max_lat_accel_mps2": params.max_lat_accel_mps2 * tr.speed_scale ** 2}).validate()
        jobs += _drive_jobs(ctx, r, p_i, capture, frames, first_frame=len(jobs), laps=laps,
                            pose_error=tr.pose_error, pose_error_seed=tr.seed, start_m=tr.start_m)
    config = {"mode": "placerec", "frames": frames, "seed": int(seed),
              "route": {"name": r.name, "source": r.source, "closed": r.closed, "length_m": r.length,
                        "points": r.points.tolist()},
              "vehicle": params.to_json(), "capture": capture.to_json(), "laps": float(laps),
              "motion_distortion": {"enabled": bool(motion_distortion), "groups": int(distortion_groups)}}
    header = {"scene": _scene_json(scene), "seed": int(seed), "mode": "placerec", "config": config,
              "rig": rig.to_json(), "layers": scene.layers.to_json(),
              "traversals": [{**t.to_json(), "appearance": t.appearance().to_json(), "objects_changed": rep}
                             for t, rep in zip(travs, reports)]}
    out = _run(out, header, jobs, seed=seed, backend=backend, overwrite=overwrite, progress=progress,
               sampler_for=None, motion=config["motion_distortion"], batch=batch, finish_extra=_drive_stats)
    if kitti:
        from .io.dataset import export_kitti
        export_kitti(out)
    return out
