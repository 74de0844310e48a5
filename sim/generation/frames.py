"""Make frames: cast/render a chunk of jobs together (:func:`run_chunk`), then encode each frame's
index record and file bytes (:func:`encode_frame`). The serial executor and the Ray workers
(:mod:`sim.distributed`) both make frames with these, so both give the same bytes."""
from __future__ import annotations

from dataclasses import replace
from typing import Callable

import numpy as np

from ..errors import ConfigError
from .plan import Plan, _Context


def _camera_files(frames, outputs, *, compact: bool = False, float_depth: bool = False,
                  vis: bool = False) -> dict[str, bytes]:
    from ..io import camera_export as ce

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
    from ..backends import usable_cpus

    return max(1, min(8, usable_cpus()))



_EFFECTS: list = []


def _effects_pool():
    """One thread for a scenario's image effects (numpy, PIL: mostly GIL-free) beside the next
    frame's render (OpenGL, GIL released); used where set-up runs concurrently (:meth:`Plan.concurrent`)."""
    if not _EFFECTS:
        import os
        from concurrent.futures import ThreadPoolExecutor
        _EFFECTS.append(ThreadPoolExecutor(1, thread_name_prefix="simgen-effects"))
        if hasattr(os, "register_at_fork") and len(_EFFECTS) == 1:
            os.register_at_fork(after_in_child=_EFFECTS.clear)  # a forked child has no such thread
    return _EFFECTS[0]


def _cast_chunk(plan: Plan, chunk: list[int]) -> dict[str, list]:
    """Cast/render the frames of ``chunk`` (job indices: consecutive frames of one context):
    sensor name -> one scan/frame per job. Random mode samples the poses first (those not
    already sampled ahead: :mod:`sim.generation.pose_prefetch`)."""
    jobs = plan.jobs
    ctx = jobs[chunk[0]].ctx
    _prepare(ctx, plan.backend)
    from .pose_prefetch import sample_job  # (random mode; poses sampled ahead are kept)
    for n in chunk:
        sample_job(plan, ctx, n)
    poses = np.stack([jobs[n].pose for n in chunk])
    motion = plan.motion
    if ctx.dr is not None:  # a scenario: per-frame looks, pose jitter, image and LiDAR effects
        from ..randomize.frames import cast_chunk
        return cast_chunk(ctx, [jobs[n] for n in chunk], poses, motion,
                          effects_pool=_effects_pool() if len(chunk) > 1 and plan.concurrent() else None)
    raw: dict[str, list] = {}
    for s in ctx.rig.sensors:
        P = poses @ s.rig_from_sensor
        if s.kind == "lidar":
            sseed = ctx.sensor_seeds[s.name]
            if motion and motion.get("enabled") and ctx.traj is not None:
                from ..capture.vehicle import cast_with_motion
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
    from ..io.lidar_export import scan_files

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
    from .. import labelers  # boxes, counts, calib: labels.json + calib.txt (sim.labelers)
    files.update(labelers.label_files(ctx.scene, ctx.rig, {s.name: raw[s.name][j] for s in ctx.rig.sensors},
                                      job.pose, job.frame, plan.header.get("labelers")))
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



def _prepare(ctx: _Context, backend: str) -> None:
    if ctx.dr is not None:
        ctx.dr.prepare(ctx)  # the context's randomized scene and rig
    raycast_cams = any(getattr(s.spec, "labels", "render") == "raycast" for s in ctx.rig.cameras)
    need_caster = ctx.caster is None and bool(ctx.rig.lidars or ctx.needs_caster or raycast_cams)
    cams = [s for s in ctx.rig.cameras if s.name not in ctx.renderers]
    from ..backends import concurrent_setup, get_raycaster_staged  # (SIMGEN_SETUP)

    if need_caster and cams and not raycast_cams and concurrent_setup():
        _prepare_concurrent(ctx, backend, cams)
        return
    if need_caster:  # (staged: the BVH beside the Warp import, where set-up runs concurrently)
        ctx.caster = get_raycaster_staged(ctx.scene, backend)
    for s in ctx.rig.cameras:
        if s.name not in ctx.renderers:  # labels: raycast cameras share the LiDAR's caster (same BVH and tables)
            from ..backends.cameras import get_camera_renderer
            ctx.renderers[s.name] = get_camera_renderer(ctx.scene, s.spec, ctx.appearance, caster=ctx.caster)


def _prepare_concurrent(ctx: _Context, backend: str, cams: list) -> None:
    """:func:`_prepare` on two threads: a set-up thread builds the caster's GIL-free part first
    (:func:`~sim.backends.prepare_caster`: vertex copy, face normals, Embree BVH) while this
    thread imports Warp (:func:`~sim.backends.resolve_backend`: Python, holding the GIL), then
    makes the caster around them and its closest-point BVH (when the capture rules query it:
    ``ctx.needs_point_queries``; Warp builds it with the GIL released) while this thread makes
    the camera renderers (MuJoCo model, GL context: it stays current on, and pooled by, this
    thread). The caster and renderers are the serial ones, so are the frames
    (``tests/test_ttff.py``). A caster error wins over a renderer error, as in the serial order."""
    from concurrent.futures import ThreadPoolExecutor

    from ..backends import get_raycaster, prepare_caster, resolve_backend
    from ..backends.cameras import get_camera_renderer

    scene = ctx.scene
    scene.world_mesh()  # built (or read) here once, before two threads read it

    def build_caster(pre, b, dev):
        rc = get_raycaster(scene, b, dev, prepared=pre.result())
        if ctx.needs_point_queries:
            rc.prepare_point_queries()
        return rc

    err = None
    with ThreadPoolExecutor(1, thread_name_prefix="simgen-setup") as pool:  # one worker: its tasks run in turn
        pre = pool.submit(prepare_caster, scene, backend)
        b, dev = resolve_backend(backend)  # imports Warp here meanwhile; a bad backend fails before any renderer
        fut = pool.submit(build_caster, pre, b, dev)
        try:
            for s in cams:  # render-label cameras: they take no caster
                ctx.renderers[s.name] = get_camera_renderer(scene, s.spec, ctx.appearance)
        except BaseException as e:  # re-raised once the caster thread is done
            err = e
        ctx.caster = fut.result()
    if err is not None:
        raise err
