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

A run is a :class:`Plan` (header, one job per frame, pose sampler, motion distortion, the
statistics function; built deterministically from the arguments) and an executor: in this
process (casting/rendering a chunk of frames while a thread pool encodes and writes the last
one), or, with ``workers > 1``, Ray actors (:mod:`sim.distributed`) that each build the same
plan, make chunks with the same :func:`run_chunk` and send the encoded bytes back to this
process, the one writer. Both give the same bytes.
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
    """Rules used when none are given: inside the scene's declared ``meta["capture_region"]``
    (``{x: [lo, hi], y: [lo, hi], height: [lo, hi]}``, e.g. the office's walkable interior), else
    inside its xy bounds (less ``margin`` m) and 1-3 m above the ground below; 0.5 m from any mesh, pitch and roll within +-10 / +-3 deg,
    any yaw, at most 70 % sky and at least 2 distinct layers in view."""
    from .capture.rules import CaptureRules

    wm = scene.world_mesh()
    if wm.n_faces == 0:
        raise ConfigError(None, "scene", "the scene is empty")
    lo, hi = wm.vertices.min(0), wm.vertices.max(0)
    m = min(margin, 0.25 * float(min(hi[0] - lo[0], hi[1] - lo[1])))
    region = {"x": [float(lo[0] + m), float(hi[0] - m)], "y": [float(lo[1] + m), float(hi[1] - m)]}
    h_lo, h_hi = 1.0, 3.0
    declared = (getattr(scene, "meta", None) or {}).get("capture_region")
    if declared:  # the scene's own default region (e.g. the office: its walkable interior)
        region = {"x": [float(v) for v in declared["x"]], "y": [float(v) for v in declared["y"]]}
        h_lo, h_hi = (float(v) for v in declared.get("height", (h_lo, h_hi)))
    return CaptureRules.from_dict({
        "region": region,
        "height_min": h_lo, "height_max": h_hi, "clearance_min": 0.5,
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
    dr: Any = None  # a scenario's per-context state (sim.randomize.frames.ContextDR) or None
    pose_sampler: Any = None  # random mode: this context's PoseSampler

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
        self.pose_sampler = None
        if self.dr is not None:
            self.dr.release(self)  # a randomized scene is derived again if needed


@dataclass
class _Job:
    frame: int
    ctx: _Context
    seq_index: int
    t: float
    pose: np.ndarray | None  # None: random mode, sampled when needed
    pose_noisy: np.ndarray | None = None
    state: dict = field(default_factory=dict)
    draws: dict | None = None  # a scenario's drawn values for this frame (set when cast)


def _camera_files(frames, outputs, *, compact: bool = False, float_depth: bool = False,
                  vis: bool = False) -> dict[str, bytes]:
    from .io import camera_export as ce

    fn = getattr(ce, "frame_files", None) or ce._frame_files
    if "instance" not in outputs:
        frames = replace(frames, instance=None)
    if "semantic" not in outputs and "instance" not in outputs:
        frames = replace(frames, semantic=None)
    ce.check_exportable(frames)
    if compact:
        return ce.frame_files(frames, 0, None, 1, compact=True, float_depth=float_depth, vis=vis)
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


@dataclass
class Plan:
    """A run before any frame is made, built deterministically from the generate arguments.

    header: the ``dataset.json`` content; jobs: one per frame, in frame order; seed: the capture
    seed; backend: the ray-casting backend; batch: frames cast/rendered together; sampler_for:
    context -> random-mode pose sampler (None in drive modes); motion: LiDAR motion distortion
    (``{"enabled", "groups"}`` or None); finish: index records -> dataset.json ``stats``.
    recipe: ``(builder, kwargs)`` with every input already loaded (no file paths), so that
    :func:`build_plan` makes the same plan in another process or on another machine.
    """

    header: dict
    jobs: list[_Job]
    seed: int
    backend: str
    batch: int
    sampler_for: Callable | None
    motion: dict | None
    finish: Callable[[list], dict]
    recipe: tuple[str, dict] | None = None

    def __post_init__(self) -> None:
        from .budget import check_batch  # --batch fits in memory (issue 14), before anything is written

        check_batch(self.batch, self.jobs[0].ctx.rig if self.jobs else None)

    def fingerprint(self) -> str:
        """sha256 of the header and of every job (frame, sequence, time, poses, state, seeds):
        two plans with the same fingerprint make the same frames."""
        import hashlib

        from .io.dataset import jsonl_line

        h = hashlib.sha256(jsonl_line(self.header))
        for j in self.jobs:
            h.update(jsonl_line({"frame": j.frame, "sequence": j.ctx.name, "index": j.seq_index, "t": j.t,
                                 "state": j.state, "seeds": j.ctx.sensor_seeds}))
            for P in (j.pose, j.pose_noisy):
                h.update(b"-" if P is None else np.ascontiguousarray(P, np.float64).tobytes())
        return h.hexdigest()

    def chunks(self, todo: list[int]) -> list[list[int]]:
        """``todo`` (job indices, ascending) cut into chunks: consecutive frames of one context,
        at most ``batch`` each."""
        out: list[list[int]] = []
        for n in todo:
            c = out[-1] if out else None
            if c is not None and len(c) < self.batch and n == c[-1] + 1 and self.jobs[n].ctx is self.jobs[c[-1]].ctx:
                c.append(n)
            else:
                out.append([n])
        return out

    def contexts(self) -> list[_Context]:
        return list({id(j.ctx): j.ctx for j in self.jobs}.values())

    def close(self) -> None:
        """Free every context's caster and renderers."""
        for c in self.contexts():
            c.close()


def build_plan(recipe: tuple[str, dict]) -> Plan:
    """The plan a :attr:`Plan.recipe` describes (what a Ray worker calls)."""
    kind, kw = recipe
    if kind == "generate":
        return _plan_generate(**kw)
    if kind == "placerec":
        return _plan_placerec(**kw)
    raise ValueError(f"unknown plan kind {kind!r}")


def _cast_chunk(plan: Plan, chunk: list[int]) -> dict[str, list]:
    """Cast/render the frames of ``chunk`` (job indices: consecutive frames of one context):
    sensor name -> one scan/frame per job. Random mode samples the poses first."""
    jobs = plan.jobs
    ctx = jobs[chunk[0]].ctx
    _prepare(ctx, plan.backend)
    for n in chunk:
        job = jobs[n]
        if job.pose is None:
            smp = plan.sampler_for(ctx).sample(plan.seed, job.frame)
            job.pose = smp.pose
            job.state = {"attempts": smp.attempts, "rejected": smp.rejected}
    poses = np.stack([jobs[n].pose for n in chunk])
    motion = plan.motion
    if ctx.dr is not None:  # a scenario: per-frame looks, pose jitter, image and LiDAR effects
        from .randomize.frames import cast_chunk
        return cast_chunk(ctx, [jobs[n] for n in chunk], poses, motion)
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
    return raw


def encode_frame(plan: Plan, n: int, j: int, raw: dict[str, list]) -> tuple[dict, dict[str, bytes]]:
    """Job ``n`` (the ``j``-th of its chunk, cast/rendered in ``raw``) as its index record and
    the bytes of every file (paths relative to the frame folder), ready for
    :meth:`~sim.io.dataset.DatasetWriter.write_frame`. Thread-safe: PNG/zlib encoding releases
    the GIL, so frames encode in parallel."""
    from .io.lidar_export import scan_files

    job = plan.jobs[n]
    ctx = job.ctx
    fmt = plan.header.get("frame_format") or {}
    compact = fmt.get("name") == "compact"
    files: dict[str, bytes] = {}
    sens: dict[str, dict] = {}
    for s in ctx.rig.sensors:
        d = f"frames/{job.frame:06d}/{s.name}"
        if s.kind == "lidar":
            scan = raw[s.name][j]
            fl = scan_files(scan, 0, scene=ctx.scene, seed=ctx.sensor_seeds[s.name],
                            extra_meta={"frame": job.frame, "sequence": ctx.name}, compact=compact,
                            outputs=[o for o in fmt.get("outputs", ()) if o != "float-depth"])
            sens[s.name] = {"kind": "lidar", "dir": d, "world_from_sensor": np.asarray(scan.poses[0]).tolist(),
                            "returns": int(np.count_nonzero(scan.hit[0]))}
        else:
            fr = raw[s.name][j]
            fl = _camera_files(fr, set(s.outputs), compact=compact, float_depth="float-depth" in fmt.get("outputs", ()),
                               vis="vis" in fmt.get("outputs", ()))
            sens[s.name] = {"kind": "camera", "dir": d, "world_from_sensor": np.asarray(fr.poses[0]).tolist()}
        files.update({f"{s.name}/{name}": data for name, data in fl.items()})
    from . import labelers  # boxes, counts, calib: labels.json + calib.txt (sim.labelers)
    files.update(labelers.label_files(ctx.scene, ctx.rig, {s.name: raw[s.name][j] for s in ctx.rig.sensors},
                                      job.pose, job.frame))
    rec = {"sequence": ctx.name, "sequence_index": job.seq_index, "timestamp_s": float(job.t),
           "pose": job.pose.tolist(),
           "pose_noisy": None if job.pose_noisy is None else job.pose_noisy.tolist(),
           "sensors": sens, "state": job.state}
    if job.draws is not None:
        rec["draws"] = job.draws
    return rec, files


def run_chunk(plan: Plan, chunk: list[int], submit: Callable | None = None) -> list:
    """Make the frames of one chunk (job indices: consecutive frames of one context): cast and
    render them together, then encode each with :func:`encode_frame`, called as
    ``submit(encode_frame, plan, n, j, raw)`` (e.g. a thread pool's ``submit``; default: called
    at once). Returns what ``submit`` returned, one per frame. The serial path and the Ray
    workers (:mod:`sim.distributed`) both make frames with this."""
    raw = _cast_chunk(plan, chunk)
    if submit is None:
        return [encode_frame(plan, n, j, raw) for j, n in enumerate(chunk)]
    return [submit(encode_frame, plan, n, j, raw) for j, n in enumerate(chunk)]


def _run_serial(plan: Plan, chunks: list[list[int]], write: Callable[[int, dict, dict], None]) -> None:
    """Make ``chunks`` in this process; ``write(n, record, files)`` runs in the encoding threads,
    which overlap casting/rendering of the next chunk."""
    from concurrent.futures import ThreadPoolExecutor

    jobs = plan.jobs
    left: dict[int, int] = {}  # frames still to do per context: free its caster/renderers after the last
    for c in chunks:
        left[id(jobs[c[0]].ctx)] = left.get(id(jobs[c[0]].ctx), 0) + len(c)
    workers = encode_workers()
    limit = 2 * max(workers, plan.batch)
    pool = ThreadPoolExecutor(workers, thread_name_prefix="simgen-write")  # encoding + writing overlap the next batch
    pending: list = []

    def encode_write(fn, plan: Plan, n: int, j: int, raw: dict) -> None:
        write(n, *fn(plan, n, j, raw))

    def submit(fn, plan: Plan, n: int, j: int, raw: dict):
        if j == 0:  # bound the frames waiting to be encoded
            while len(pending) > limit:
                pending.pop(0).result()
        f = pool.submit(encode_write, fn, plan, n, j, raw)
        pending.append(f)
        return f

    try:
        for chunk in chunks:
            ctx = jobs[chunk[0]].ctx
            run_chunk(plan, chunk, submit)
            left[id(ctx)] -= len(chunk)
            if left[id(ctx)] == 0 and ctx is not jobs[-1].ctx:
                ctx.close()  # a finished traversal: free its BVH and GL context
        for f in pending:
            f.result()
    finally:
        for f in pending:
            f.cancel()
        pool.shutdown(wait=True)


def _check_workers(workers, ray_address, gpus_per_worker) -> bool:
    """Validate the executor arguments; True if the run goes through Ray (then ``ray`` must import:
    ModuleNotFoundError without the ``distributed`` extra, which the CLI reports in one line)."""
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ConfigError(None, "--workers", f"expected a positive integer, got {workers!r}")
    if ray_address is not None and (not isinstance(ray_address, str) or not ray_address.strip()):
        raise ConfigError(None, "--ray-address", f"expected a Ray address such as 'auto' or 'HOST:6379', got {ray_address!r}")
    if (isinstance(gpus_per_worker, bool) or not isinstance(gpus_per_worker, (int, float, np.integer, np.floating))
            or not np.isfinite(gpus_per_worker) or gpus_per_worker < 0):
        raise ConfigError(None, "--gpus-per-worker", f"expected a number >= 0, got {gpus_per_worker!r}")
    use_ray = workers > 1 or ray_address is not None or gpus_per_worker > 0
    if use_ray:  # before anything is loaded or written: a missing extra or a dead address is a one-line error
        from .distributed import check_address, require_ray
        require_ray()
        check_address(ray_address)
    return use_ray


def _execute(plan: Plan, out, *, overwrite: bool, progress: bool, workers: int = 1, ray_address: str | None = None,
             gpus_per_worker: float = 0.0) -> Path:
    """Write every job's frame (skipping finished ones) and finish the dataset: in this process,
    or on Ray workers (:mod:`sim.distributed`) as :func:`_check_workers` (called before the plan
    was built) decided. Either way this process is the one writer."""
    from .io.dataset import DatasetWriter

    use_ray = workers > 1 or ray_address is not None or gpus_per_worker > 0  # checked by _check_workers
    header = plan.header
    cfg = dict(header["config"])
    cfg.pop("frames", None)
    writer = DatasetWriter(out, header, fingerprint_of={**header, "config": cfg}, overwrite=overwrite,
                           frames=len(plan.jobs))  # takes the writer lock on out (sim.io.outdir)
    try:
        return _write_jobs(plan, writer, out, progress, use_ray, workers, ray_address, gpus_per_worker)
    finally:
        writer.close()


def _write_jobs(plan: Plan, writer, out, progress: bool, use_ray: bool, workers, ray_address,
                gpus_per_worker) -> Path:
    jobs = plan.jobs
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

    def write(n: int, rec: dict, files: dict[str, bytes]) -> None:
        if records[n] is not None:  # pragma: no cover  (a bug, never a user error)
            raise RuntimeError(f"frame {jobs[n].frame} would be written twice")
        records[n] = writer.write_frame(jobs[n].frame, rec, files)
        if bar is not None:
            bar.update(1)

    chunks = plan.chunks(todo)
    try:
        if use_ray:
            from .distributed import run_distributed
            run_distributed(plan, chunks, write, workers=int(workers), address=ray_address,
                            gpus_per_worker=float(gpus_per_worker),
                            runtime={"build_plan": build_plan, "encode_workers": encode_workers, "run_chunk": run_chunk})
        else:
            _run_serial(plan, chunks, write)
    finally:
        if bar is not None:
            bar.close()
        plan.close()
    writer.finish(len(jobs), stats=plan.finish(records))
    return Path(out)


def _prepare(ctx: _Context, backend: str) -> None:
    if ctx.dr is not None:
        ctx.dr.prepare(ctx)  # the context's randomized scene and rig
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
    from .capture.vehicle import CaptureSchedule, Route, VehicleParams, load_route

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


def _portable_scene(arg, scene):
    """What a worker needs to rebuild ``scene``: a built-in scene's name, else the loaded Scene."""
    if isinstance(arg, str) and not (arg.endswith((".yaml", ".yml")) or "/" in arg or Path(arg).is_file()):
        return arg
    return scene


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
             kitti: bool = False, batch: int = 8, workers: int = 1, ray_address: str | None = None,
             gpus_per_worker: float = 0.0, scenario=None, disable=None, poses=None,
             frame_format: str = "v1", outputs=()) -> Path:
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
    ``workers``: Ray worker processes (more than 1, or any ``ray_address`` / ``gpus_per_worker``:
    the run goes through :mod:`sim.distributed`, the ``distributed`` extra; the files are the
    same bytes as a serial run's). ``ray_address``: an existing Ray cluster (default: a local one
    started for the run; ``"local"`` likewise). ``gpus_per_worker``: GPUs Ray gives each worker.
    ``scenario``: domain randomization (:mod:`sim.randomize`): a scenario file, a built-in name
    (``dr-town``, ``neutral-town``), a mapping or a :class:`~sim.randomize.scenario.Scenario`;
    ``disable``: groups or randomizer names to leave out. Every frame record gets its ``draws``
    and the resolved scenario is written to ``out/scenario.yaml``.
    poses mode: ``poses`` = a trajectory file (:func:`sim.io.pose_files.read_pose_file`: KITTI
    3x4 rows, TUM or CSV), a :class:`~sim.io.pose_files.PoseFile` or an (N, 4, 4) array of
    world_from_rig poses; frame k is captured at pose k exactly (``frames``: the first N).
    ``frame_format``: ``"v1"`` (float .npy panoramas, points.bin, previews) or ``"compact"``
    (:mod:`sim.io.compact`: quantised zstd containers, points derived on read) with the extra
    products in ``outputs`` (LiDAR: points, float, images, vis; camera: float-depth).
    """
    _check_workers(workers, ray_address, gpus_per_worker)
    fmt = _frame_format(frame_format, outputs, workers > 1 or ray_address is not None or gpus_per_worker > 0)
    plan = _plan_generate(scene, mode, rig, frames, seed, scene_seed=scene_seed, rules=rules, route=route,
                          vehicle=vehicle, capture=capture, laps=laps, motion_distortion=motion_distortion,
                          distortion_groups=distortion_groups, appearance=appearance, backend=backend, batch=batch,
                          scenario=scenario, disable=disable, poses=poses)
    if fmt is not None:  # in the header, so in the dataset's fingerprint (no mixed-format resume)
        plan.header["frame_format"] = fmt
    out = _execute(plan, out, overwrite=overwrite, progress=progress, workers=workers, ray_address=ray_address,
                   gpus_per_worker=gpus_per_worker)
    _write_scenario(plan, out)
    if kitti:
        from .io.dataset import export_kitti
        export_kitti(out)
    return out


def _frame_format(name: str, outputs, distributed: bool) -> dict | None:
    """The ``dataset.json["frame_format"]`` of a run (None for the default v1 frames)."""
    from .io.lidar_export import LIDAR_EXTRAS

    outs = sorted({str(o).strip() for o in (outputs or ()) if str(o).strip()})
    if name in (None, "v1"):
        if outs:
            raise ConfigError(None, "--outputs", "goes with --format compact (v1 frames hold every product)")
        return None
    if name != "compact":
        raise ConfigError(None, "--format", f"expected 'v1' or 'compact', got {name!r}")
    bad = [o for o in outs if o not in (*LIDAR_EXTRAS, "float-depth")]
    if bad:
        raise ConfigError(None, "--outputs", f"expected some of {', '.join((*LIDAR_EXTRAS, 'float-depth'))}, "
                          f"got {', '.join(bad)}")
    if distributed:
        raise ConfigError(None, "--format", "compact frames are not yet made by Ray workers; use --workers 1")
    return {"name": "compact", "outputs": outs}


def _plan_generate(scene, mode: str, rig, frames: int | None, seed: int, *, scene_seed: int, rules, route,
                   vehicle, capture, laps: float, motion_distortion: bool, distortion_groups: int, appearance,
                   backend: str, batch: int, scenario=None, disable=None, poses=None) -> Plan:
    """The :class:`Plan` of :func:`generate` (same arguments)."""
    from .sensors.camera import Appearance

    scene_arg = scene
    if mode not in ("random", "drive", "poses"):
        raise ConfigError(None, "--mode", f"expected 'random', 'drive' or 'poses', got {mode!r}")
    if (mode == "poses") != (poses is not None):
        raise ConfigError(None, "--poses", "--mode poses needs --poses FILE" if mode == "poses"
                          else f"--poses goes with --mode poses (not {mode})")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ConfigError(None, "--seed", f"expected an integer, got {seed!r}")
    frames = _check_frames(frames)
    if scenario is not None:
        from .randomize.frames import load as _load_scenario
        scenario = _load_scenario(scenario, disable)
        if scene is None:  # the scenario's scene (the scene argument / --scene wins)
            scene_arg = scene = scenario.scene or "town"
    scene = _scene(scene, scene_seed)
    rig = _rig(rig, mode)
    vary = isinstance(appearance, str) and appearance == "random"
    if isinstance(appearance, str) and not vary:
        raise ConfigError(None, "appearance", f"expected an Appearance or 'random', got {appearance!r}")
    app = appearance if (appearance is not None and not vary) else Appearance.default()
    ctx = _Context(name=mode if mode in ("random", "poses") else "drive", index=0, scene=scene, rig=rig, appearance=app)
    if vary:
        ctx.appearance_for = lambda frame: Appearance.from_seed(
            int(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(frame), 0x61707065]).generate_state(1)[0]))
    ctx.sensor_seeds = {s.name: sensor_seed(seed, i) for i, s in enumerate(rig.sensors)}
    config: dict[str, Any] = {"mode": mode, "frames": frames, "seed": int(seed)}
    if mode == "random":
        if frames is None:
            raise ConfigError(None, "--frames", "random mode needs a frame count")
        from .capture.rules import PoseSampler, add_stats, check_region_in_scene, new_stats
        rules = load_rules(rules) if rules is not None else default_rules(scene)
        check_region_in_scene(rules, scene)  # before anything is written
        config["rules"] = rules.to_json()
        cams = rig.cameras
        samplers: dict[int, PoseSampler] = {}

        def sampler_for(c: _Context) -> PoseSampler:
            if c.pose_sampler is None:
                c.pose_sampler = PoseSampler(c.scene, rules, view_camera=cams[0].spec if cams else None,
                                             rig_from_view=cams[0].rig_from_sensor if cams else None,
                                             raycaster=c.caster, backend=backend)
            return c.pose_sampler

        jobs = [_Job(frame=k, ctx=ctx, seq_index=k, t=float(k), pose=None) for k in range(frames)]

        def finish(records):
            st = new_stats()
            for r in records:
                add_stats(st, r["state"])
            return {"rules": st}
    elif mode == "poses":
        from .io.pose_files import poses_arg
        pf = poses_arg(poses)
        if frames is not None and frames > len(pf.poses):
            raise ConfigError(None, "--frames", f"{pf.source} has {len(pf.poses)} poses, got --frames {frames}")
        P = pf.poses if frames is None else pf.poses[:frames]
        config["poses"] = pf.to_json()
        jobs = [_Job(frame=k, ctx=ctx, seq_index=k, t=float(pf.timestamps[k]) if pf.timestamps is not None else float(k),
                     pose=np.array(P[k])) for k in range(len(P))]
        poses = pf

        def finish(records):
            return {"poses": {"source": pf.source, "format": pf.fmt, "frames": len(records)}}
        sampler_for = None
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
    if scenario is not None:
        from .randomize.frames import bind_generate
        scene, jobs = bind_generate(scenario, seed, scene, rig, ctx, jobs, app)
        config["scenario"] = scenario.to_json()
    header = {"scene": _scene_json(scene), "seed": int(seed), "mode": mode, "config": config,
              "rig": rig.to_json(), "layers": scene.layers.to_json()}
    ctx.needs_caster = mode == "random"
    recipe = ("generate", dict(scene=_portable_scene(scene_arg, scene), mode=mode, rig=rig, frames=frames, seed=seed,
                               scene_seed=scene_seed, rules=rules if mode == "random" else None,
                               route=r if mode == "drive" else None, vehicle=vehicle,
                               capture=capture if mode == "drive" else None, laps=laps,
                               motion_distortion=motion_distortion, distortion_groups=distortion_groups,
                               appearance=appearance, backend=backend, batch=batch, scenario=scenario,
                               **({"poses": poses} if mode == "poses" else {})))
    return Plan(header, jobs, int(seed), backend, int(batch), sampler_for, config.get("motion_distortion"), finish,
                recipe)


def _write_scenario(plan: Plan, out) -> None:
    """The resolved scenario of a run, beside its dataset (``scenario.yaml``)."""
    sc = (plan.recipe[1] if plan.recipe else {}).get("scenario")
    if sc is not None:
        from .io.atomic import atomic_write_bytes
        atomic_write_bytes(Path(out) / "scenario.yaml", sc.yaml_text().encode("utf-8"))


def generate_placerec(scene, traversals=("train", "gallery", "q1", "q2", "q3"), out: str | Path = "out/placerec",
                      *, rig=None, route=None, vehicle: dict | None = None, capture=None,
                      frames: int | None = None, seed: int = 0, scene_seed: int = 0, laps: float = 1.0,
                      pose_error=None, motion_distortion: bool = False, distortion_groups: int = 64,
                      backend: str = "auto", overwrite: bool = False, progress: bool = True,
                      kitti: bool = False, batch: int = 8, workers: int = 1, ray_address: str | None = None,
                      gpus_per_worker: float = 0.0, scenario=None, disable=None, frame_format: str = "v1",
                      outputs=()) -> Path:
    """A place-recognition dataset: one sequence per traversal of the same route.

    traversals: names (conditions from :func:`~sim.capture.traversals.default_traversals`), a list
    of :class:`~sim.capture.traversals.Traversal`, or mappings/a YAML path with ``traversals:``.
    frames: the most frames per traversal (None = the whole drive). pose_error: a
    :class:`~sim.capture.traversals.PoseErrorModel` (or mapping) applied to every traversal after
    the first when traversals are given by name. Other arguments as :func:`generate` (drive mode;
    ``workers``, ``ray_address``, ``gpus_per_worker``: distributed generation). ``scenario`` /
    ``disable``: domain randomization as in :func:`generate`; scope ``traversal`` draws once per
    traversal (on top of its own conditions), ``iteration``/``dataset`` once for all traversals.
    ``frame_format`` / ``outputs``: as :func:`generate`.
    """
    _check_workers(workers, ray_address, gpus_per_worker)
    fmt = _frame_format(frame_format, outputs, workers > 1 or ray_address is not None or gpus_per_worker > 0)
    plan = _plan_placerec(scene, traversals, rig=rig, route=route, vehicle=vehicle, capture=capture, frames=frames,
                          seed=seed, scene_seed=scene_seed, laps=laps, pose_error=pose_error,
                          motion_distortion=motion_distortion, distortion_groups=distortion_groups, backend=backend,
                          batch=batch, scenario=scenario, disable=disable)
    if fmt is not None:
        plan.header["frame_format"] = fmt
    out = _execute(plan, out, overwrite=overwrite, progress=progress, workers=workers, ray_address=ray_address,
                   gpus_per_worker=gpus_per_worker)
    _write_scenario(plan, out)
    if kitti:
        from .io.dataset import export_kitti
        export_kitti(out)
    return out


def _plan_placerec(scene, traversals, *, rig, route, vehicle, capture, frames: int | None, seed: int,
                   scene_seed: int, laps: float, pose_error, motion_distortion: bool, distortion_groups: int,
                   backend: str, batch: int, scenario=None, disable=None) -> Plan:
    """The :class:`Plan` of :func:`generate_placerec` (same arguments)."""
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
    scene_arg = scene
    run = None
    if scenario is not None:
        from .randomize.frames import ContextDR, load as _load_scenario, with_layers
        from .randomize.scenario import ScenarioRun
        scenario = _load_scenario(scenario, disable)
        if scene is None:
            scene_arg = scene = scenario.scene or "town"
    scene = _scene(scene, scene_seed)
    if scenario is not None:
        scenario.check_scene(scene)
        scene = with_layers(scenario, scene)
        run = ScenarioRun(scenario, seed) if scenario.randomizers else None
    rig = _rig(rig, "drive")
    r, params, capture = _drive_setup(scene, rig, route, vehicle, capture)
    jobs: list[_Job] = []
    reports = []
    travs_given = list(travs)  # the recipe's (a worker applies the scenario itself)
    for i, tr in enumerate(travs):
        dr_rec: dict = {}
        if run is not None:  # the scenario's lane / speed / pose-error draws for this traversal
            tr = travs[i] = run.drive(tr, (0, 0, i), {"route": r}, dr_rec)
        sc, rep = (apply_object_changes(scene, tr.objects, tr.seed, r) if tr.objects.enabled else (scene, {}))
        reports.append(rep)
        sensors = [RigSensor(s.name, s.kind, replace(s.spec, noise=tr.noise_for(s.spec.noise)) if s.kind == "lidar"
                             else s.spec, s.rig_from_sensor, s.outputs) for s in rig.sensors]
        rig_i = Rig(sensors, rig.name, dict(rig.vehicle), rig.source)
        dr = None
        if run is not None:  # its scene and rig (a scene copy shares the prefabs: cheap)
            sc, rig_i = run.derive(sc, rig_i, (0, 0, i), {"route": r}, dr_rec)
            dr = ContextDR(run, 0, i, sc, rig_i, tr.appearance(), env={"route": r}, record=dr_rec, lazy=False,
                           derived=True)
        ctx = _Context(name=tr.name, index=i, scene=sc, rig=rig_i, appearance=tr.appearance(), dr=dr)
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
    if scenario is not None:
        config["scenario"] = scenario.to_json()
    header = {"scene": _scene_json(scene), "seed": int(seed), "mode": "placerec", "config": config,
              "rig": rig.to_json(), "layers": scene.layers.to_json(),
              "traversals": [{**t.to_json(), "appearance": t.appearance().to_json(), "objects_changed": rep}
                             for t, rep in zip(travs, reports)]}
    recipe = ("placerec", dict(scene=_portable_scene(scene_arg, scene), traversals=travs_given, rig=rig, route=r,
                               vehicle=vehicle, capture=capture, frames=frames, seed=seed, scene_seed=scene_seed,
                               laps=laps, pose_error=None, motion_distortion=motion_distortion,
                               distortion_groups=distortion_groups, backend=backend, batch=batch,
                               scenario=scenario))
    return Plan(header, jobs, int(seed), backend, int(batch), None, config["motion_distortion"], _drive_stats, recipe)
