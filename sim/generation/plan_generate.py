"""The :class:`~sim.generation.plan.Plan` of :func:`sim.generate.generate`: random (capture rules),
drive (route + vehicle) and poses (a trajectory file) modes."""
from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import ConfigError
from .drive import _drive_jobs, _drive_setup, _drive_stats, check_drive
from .inputs import (_check_frames, _check_laps, _check_seed, _portable_scene, _rig, _scene, _scene_json, default_rules,
                     early_gl_probe, early_scene_build, load_rules, sensor_seed)
from .plan import Plan, _Context, _Job


def _plan_generate(scene, mode: str, rig, frames: int | None, seed: int, *, scene_seed: int, rules, route,
                   vehicle, capture, laps: float, motion_distortion: bool, distortion_groups: int, appearance,
                   backend: str, batch: int, scenario=None, disable=None, poses=None,
                   frame_format: dict | None = None, labelers: list[str] | None = None, progress: bool = False) -> Plan:
    """The :class:`Plan` of :func:`generate` (same arguments; ``frame_format``: the checked
    ``dataset.json["frame_format"]`` of :func:`~sim.generation.inputs._frame_format`, None for v1;
    ``labelers``: the checked :func:`sim.labelers.parse_labelers` list, None = all; ``progress``:
    a progress bar for a long drive, :func:`sim.capture.vehicle.drive`)."""
    from ..sensors.camera import Appearance

    scene_arg = scene
    if mode not in ("random", "drive", "poses"):
        raise ConfigError(None, "--mode", f"expected 'random', 'drive' or 'poses', got {mode!r}")
    if (mode == "poses") != (poses is not None):
        raise ConfigError(None, "--poses", "--mode poses needs --poses FILE" if mode == "poses"
                          else f"--poses goes with --mode poses (not {mode})")
    seed = _check_seed(seed)
    frames = _check_frames(frames)
    if mode == "drive":
        laps = _check_laps(laps)
    if frames is not None and mode == "random":  # exactly this many (drive: at most; poses: the file's)
        from ..budget import check_plan  # the plan fits in memory (10**8 frames: minutes of silence, ~27 GB)
        check_plan(frames)
    if scenario is not None:
        from ..randomize.frames import load as _load_scenario
        scenario = _load_scenario(scenario, disable)
        if scene is None:  # the scenario's scene (the scene argument / --scene wins)
            scene_arg = scene = scenario.scene or "town"
    from .frames import encode_workers
    encode_workers()  # SIMGEN_ENCODE_WORKERS checked before anything is written (was after dataset.json)
    from ..backends._embree_fast import packets_enabled
    packets_enabled()  # SIMGEN_EMBREE_PACKETS too
    if scenario is not None:
        from .setup_fork import worker
        worker()  # SIMGEN_SETUP_WORKER too
    early_gl_probe(rig, mode)  # a first run: the GL probe runs while the scene is built
    early_scene_build(scene, scene_seed, rig, mode)  # ... in a forked child, with other set-up meanwhile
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
        from ..capture.rules import PoseSampler, add_stats, check_region_in_scene, new_stats
        rules = load_rules(rules) if rules is not None else default_rules(scene)
        check_region_in_scene(rules, scene)  # before anything is written
        from .pose_prefetch import prefetch_enabled
        prefetch_enabled()  # SIMGEN_POSE_PREFETCH checked before anything is written too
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
        from ..io.pose_files import poses_arg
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
        check_drive(r, params, capture, frames, laps)
        config.update({"route": {"name": r.name, "source": r.source, "closed": r.closed,
                                 "length_m": r.length, "points": r.points.tolist()},
                       "vehicle": params.to_json(), "capture": capture.to_json(), "laps": float(laps),
                       "motion_distortion": {"enabled": bool(motion_distortion), "groups": int(distortion_groups)}})
        jobs = _drive_jobs(ctx, r, params, capture, frames, first_frame=0, laps=laps, progress=progress)
        finish = _drive_stats
        sampler_for = None
    config["appearance"] = "random per frame (Appearance.from_seed of (seed, frame))" if vary else app.to_json()
    ctx.needs_caster = mode == "random"  # (before bind_generate copies ctx for each iteration)
    ctx.needs_point_queries = mode == "random" and bool(rules.clearance_min)
    if scenario is not None:
        from ..randomize.frames import bind_generate
        scene, jobs = bind_generate(scenario, seed, scene, rig, ctx, jobs, app)
        config["scenario"] = scenario.to_json()
    header = {"scene": _scene_json(scene), "seed": int(seed), "mode": mode, "config": config,
              "rig": rig.to_json(), "layers": scene.layers.to_json()}
    if frame_format is not None:  # in the header, so in the dataset's fingerprint (no mixed-format resume)
        header["frame_format"] = frame_format
    from ..labelers import parse_labelers
    header["labelers"] = parse_labelers(labelers)  # recorded (and in the fingerprint: no mixed resume)
    recipe = ("generate", dict(scene=_portable_scene(scene_arg, scene), mode=mode, rig=rig, frames=frames, seed=seed,
                               scene_seed=scene_seed, rules=rules if mode == "random" else None,
                               route=r if mode == "drive" else None, vehicle=vehicle,
                               capture=capture if mode == "drive" else None, laps=laps,
                               motion_distortion=motion_distortion, distortion_groups=distortion_groups,
                               appearance=appearance, backend=backend, batch=batch, scenario=scenario,
                               frame_format=frame_format, labelers=header["labelers"],
                               **({"poses": poses} if mode == "poses" else {})))
    return Plan(header, jobs, int(seed), backend, int(batch), sampler_for, config.get("motion_distortion"), finish,
                recipe)

