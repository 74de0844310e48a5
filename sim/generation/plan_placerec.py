"""The :class:`~sim.generation.plan.Plan` of :func:`sim.generate.generate_placerec`: N traversals
of one route under changed conditions, one sequence (and context) per traversal."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from ..capture.rig import Rig, RigSensor
from ..errors import ConfigError
from .drive import _drive_jobs, _drive_setup, _drive_stats, check_drive
from .inputs import (_check_frames, _check_laps, _check_seed, _portable_scene, _rig, _scene, _scene_json, early_gl_probe,
                     early_scene_build, sensor_seed)
from .plan import Plan, _Context, _Job


def _plan_placerec(scene, traversals, *, rig, route, vehicle, capture, frames: int | None, seed: int,
                   scene_seed: int, laps: float, pose_error, motion_distortion: bool, distortion_groups: int,
                   backend: str, batch: int, scenario=None, disable=None, frame_format: dict | None = None,
                   labelers: list[str] | None = None, progress: bool = False) -> Plan:
    """The :class:`Plan` of :func:`generate_placerec` (same arguments; ``frame_format``,
    ``labelers`` and ``progress`` (long drives) as :func:`~sim.generation.plan_generate._plan_generate`)."""
    from ..capture.traversals import (PoseErrorModel, Traversal, apply_object_changes, default_traversals,
                                     traversal_seed, traversals_from_config)
    from ..capture.vehicle import VehicleParams

    frames = _check_frames(frames)
    seed = _check_seed(seed)
    laps = _check_laps(laps)
    if isinstance(pose_error, dict):
        pose_error = PoseErrorModel.from_dict(pose_error)
    if isinstance(traversals, (str, Path)) and str(traversals).endswith((".yaml", ".yml")):
        from ..yamlio import read_yaml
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
        from ..randomize.frames import ContextDR, load as _load_scenario, with_layers
        from ..randomize.scenario import ScenarioRun
        scenario = _load_scenario(scenario, disable)
        if scene is None:
            scene_arg = scene = scenario.scene or "town"
    from .frames import encode_workers
    encode_workers()  # SIMGEN_ENCODE_WORKERS checked before anything is written (was after dataset.json)
    from ..backends._embree_fast import packets_enabled
    packets_enabled()  # SIMGEN_EMBREE_PACKETS too
    early_gl_probe(rig, "drive")  # a first run: the GL probe runs while the scene is built
    early_scene_build(scene, scene_seed, rig, "drive")  # ... in a forked child, with other set-up meanwhile
    scene = _scene(scene, scene_seed)
    if scenario is not None:
        scenario.check_scene(scene)
        scene = with_layers(scenario, scene)
        run = ScenarioRun(scenario, seed) if scenario.randomizers else None
    rig = _rig(rig, "drive")
    r, params, capture = _drive_setup(scene, rig, route, vehicle, capture)
    travs_given = list(travs)  # the recipe's (a worker applies the scenario itself)
    dr_recs: list[dict] = [{} for _ in travs]
    if run is not None:  # the scenario's lane / speed / pose-error draws for each traversal
        travs = [run.drive(tr, (0, 0, i), {"route": r}, dr_recs[i]) for i, tr in enumerate(travs)]
    check_drive(r, params, capture, frames, laps, [tr.speed_scale for tr in travs])
    jobs: list[_Job] = []
    reports = []
    for i, tr in enumerate(travs):
        dr_rec = dr_recs[i]
        sc, rep = (apply_object_changes(scene, tr.objects, tr.seed, r) if tr.objects.enabled else (scene, {}))
        reports.append(rep)
        sensors = [RigSensor(s.name, s.kind, replace(s.spec, noise=tr.noise_for(s.spec.noise)) if s.kind == "lidar"
                             else s.spec, s.rig_from_sensor, s.outputs) for s in rig.sensors]
        rig_i = Rig(sensors, rig.name, dict(rig.vehicle), rig.source)
        dr = None
        if run is not None:  # its scene and rig: derived when the traversal starts (the next one on the
            env = {"route": r}  # set-up thread, sim.generation.prefetch); the first one now
            dr = ContextDR(run, 0, i, sc, rig_i, tr.appearance(), env=env, record=dr_rec)
            if i > 0:  # ... and every later one's placements now: one that cannot fit fails before any write
                run.check_placements(sc, rig_i, [(0, 0, i)], env)
        ctx = _Context(name=tr.name, index=i, scene=sc, rig=rig_i, appearance=tr.appearance(), dr=dr)
        if dr is not None and i == 0:
            dr.prepare(ctx)
        ctx.sensor_seeds = {s.name: sensor_seed(seed, k, i) for k, s in enumerate(rig_i.sensors)}
        p_i = VehicleParams(**{**params.to_json(), "lane_offset_m": params.lane_offset_m + tr.lane_offset_m,
                               "max_speed_mps": params.max_speed_mps * tr.speed_scale,
                               "max_lat_accel_mps2": params.max_lat_accel_mps2 * tr.speed_scale ** 2}).validate()
        jobs += _drive_jobs(ctx, r, p_i, capture, frames, first_frame=len(jobs), laps=laps,
                            pose_error=tr.pose_error, pose_error_seed=tr.seed, start_m=tr.start_m, progress=progress)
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
    if frame_format is not None:
        header["frame_format"] = frame_format
    from ..labelers import parse_labelers
    header["labelers"] = parse_labelers(labelers)
    recipe = ("placerec", dict(scene=_portable_scene(scene_arg, scene), traversals=travs_given, rig=rig, route=r,
                               vehicle=vehicle, capture=capture, frames=frames, seed=seed, scene_seed=scene_seed,
                               laps=laps, pose_error=None, motion_distortion=motion_distortion,
                               distortion_groups=distortion_groups, backend=backend, batch=batch,
                               scenario=scenario, frame_format=frame_format, labelers=header["labelers"]))
    return Plan(header, jobs, int(seed), backend, int(batch), None, config["motion_distortion"], _drive_stats, recipe)

