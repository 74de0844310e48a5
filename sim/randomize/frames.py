"""A scenario applied to a generation run: per-context scenes/rigs and per-frame sensor effects.

:mod:`sim.generate` gives each context (an iteration of ``frames_per_iteration`` frames in
``generate``, a traversal in ``generate-placerec``) a :class:`ContextDR`. The context's scene and
rig are derived from the base ones when it is first needed (and dropped when it closes), so any
frame can be made alone. :func:`cast_chunk` makes a chunk's frames with the per-frame hooks
(appearance, camera pose, image effects, LiDAR noise) and leaves every frame's draws in
``job.draws`` for the frame record. This module calls the context's caster and renderers; it
imports no backend.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .scenario import ScenarioRun


@dataclass
class ContextDR:
    run: ScenarioRun
    iteration: int
    traversal: int
    base_scene: Any
    base_rig: Any
    base_appearance: Any
    env: dict = field(default_factory=dict)
    record: dict = field(default_factory=dict)
    lazy: bool = True
    derived: bool = False
    frames_per_iteration: int | None = None  # generate: iteration = frame // this; placerec: None (0)

    def where(self, frame: int) -> tuple[int, int, int]:
        fpi = self.frames_per_iteration
        return (int(frame), int(frame) // fpi if fpi else 0, self.traversal)

    def prepare(self, ctx) -> None:
        """Set ``ctx.scene`` / ``ctx.rig`` to this context's randomized ones (once)."""
        if self.derived:
            return
        rec: dict = {}
        ctx.scene, ctx.rig = self.run.derive(self.base_scene, self.base_rig, (0, self.iteration, self.traversal),
                                             self.env, rec)
        self.record = {**self.record, **rec}
        self.derived = True

    def release(self, ctx) -> None:
        """The context is finished casting: its scene is dropped once enough later frames were
        made that none of its frames can still be encoding (labels read the scene)."""
        if not (self.lazy and self.derived):
            return
        held = self.run.released
        if ctx not in held:
            held.append(ctx)
        keep = max(2, -(-64 // max(1, self.frames_per_iteration or 1)) + 1)
        while len(held) > keep:
            old = held.pop(0)
            old.scene, old.rig = None, old.dr.base_rig
            old.dr.derived = False

    def appearance(self, frame: int, scene, record: dict):
        if not self.run.has("appearance"):
            return self.base_appearance
        return self.run.appearance(self.base_appearance, self.where(frame), {**self.env, "scene": scene}, record)


def with_layers(scenario, scene):
    """``scene``, or a copy with the layers the scenario's randomizers add (never changed in place)."""
    need = [n for r in scenario.randomizers for n in getattr(r, "layers", ()) if n not in scene.layers]
    if not need:
        return scene
    from .randomizers._util import copy_scene

    out = copy_scene(scene, layers=True)
    for n in need:
        out.layers.add(n)
    out._world = scene._world  # same instances, materials and layer ids: the same world mesh (read-only)
    return out


def load(scenario, disable=None):
    """The scenario less the ``disable`` groups / randomizers the user gave (``--disable``; an
    unknown one is an error naming that flag, not the scenario file's own ``disable`` field)."""
    from ..errors import ConfigError
    from .scenario import load_scenario

    sc = load_scenario(scenario)
    if not disable:
        return sc
    try:
        return sc.without(disable)
    except ConfigError as e:
        raise ConfigError(None, "--disable", e.problem) from None


def bind_generate(scenario, seed: int, scene, rig, ctx, jobs: list, appearance):
    """``generate``'s jobs with the scenario bound: one context per iteration (of
    ``frames_per_iteration`` frames) when the scenario changes the scene or rig, else the one
    context. Returns (the base scene, with any added layers; the jobs)."""
    from dataclasses import replace

    scenario.check_scene(scene)
    scene = with_layers(scenario, scene)
    if not scenario.randomizers:  # nothing varies: the plain run (same frames as no scenario)
        return scene, jobs
    run = ScenarioRun(scenario, seed)
    K = scenario.frames_per_iteration
    kinds = {s.kind for s in rig.sensors}
    per_ctx = run.has("scene", kinds) or run.has("rig", kinds)
    ctx.scene = scene
    if not per_ctx:
        ctx.dr = ContextDR(run, 0, 0, scene, rig, appearance, lazy=False, derived=True, frames_per_iteration=K)
        return scene, jobs
    ctxs: dict[int, Any] = {}
    for j in jobs:
        it = j.frame // K
        if it not in ctxs:
            ctxs[it] = replace(ctx, index=it, scene=None, renderers={}, caster=None,
                               dr=ContextDR(run, it, 0, scene, rig, appearance, frames_per_iteration=K))
        j.ctx = ctxs[it]
    first = ctxs[min(ctxs)]
    first.dr.prepare(first)  # derive the first iteration now: a placement that cannot fit fails before any write
    # ... and check every later iteration's placements (cheap: no model or BVH is built)
    run.check_placements(scene, rig, [(it * K, it, 0) for it in sorted(ctxs) if it != first.dr.iteration], {})
    return scene, jobs


def cast_chunk(ctx, jobs: list, poses: np.ndarray, motion: dict | None, effects_pool=None) -> dict[str, list]:
    """Like :func:`sim.generate._cast_chunk`'s sensor loop, with the scenario's per-frame hooks.
    ``jobs``: the chunk's jobs (consecutive frames of ``ctx``), ``poses``: their world_from_rig.
    ``effects_pool`` (an executor, or None): where a camera frame's image effects run while the
    next frame renders (each frame's effects draw from their own stream and write only that
    frame's record, all finished before the next sensor's hooks: the same frames and records)."""
    dr: ContextDR = ctx.dr
    run = dr.run
    recs = [dict(dr.record) for _ in jobs]
    apps = ([dr.appearance(j.frame, ctx.scene, r) for j, r in zip(jobs, recs)] if ctx.rig.cameras
            else [None] * len(jobs))  # a LiDAR-only rig draws no looks
    raw: dict[str, list] = {}
    for s in ctx.rig.sensors:
        P = poses @ s.rig_from_sensor
        if run.has("pose"):
            P = np.stack([run.pose(s, P[k], dr.where(j.frame), dr.env, recs[k]) for k, j in enumerate(jobs)])
        if s.kind == "lidar":
            sseed = ctx.sensor_seeds[s.name]
            # (each frame's hooks draw from that frame's own streams: the specs of all frames can
            # be drawn before any is cast, and the chunk cast as one batch)
            specs = [run.lidar_spec(s.spec, dr.where(j.frame), dr.env, recs[k]) if run.has("lidar_spec") else s.spec
                     for k, j in enumerate(jobs)]
            if motion and motion.get("enabled") and ctx.traj is not None:
                from ..capture.vehicle import cast_with_motion

                Tm = s.rig_from_sensor
                out = [cast_with_motion(ctx.caster, spec, lambda tt, T=Tm: ctx.traj.poses(tt) @ T, j.t,
                                        groups=motion.get("groups", 64),
                                        seed=int(np.random.SeedSequence([sseed, j.frame]).generate_state(1)[0]))
                       for spec, j in zip(specs, jobs)]
            else:  # noise keyed by (sensor seed, frame index), as in an undisturbed run
                out = ctx.caster.cast_frames(specs, P, seed=sseed, pose_offsets=[j.frame for j in jobs])
            if run.has("scan"):
                out = [run.scan(sc, dr.where(j.frame), dr.env, recs[k]) for k, (sc, j) in enumerate(zip(out, jobs))]
            raw[s.name] = out
        else:
            want = set(s.outputs)
            seg = bool(want & {"semantic", "instance"})
            depth = "depth" in want or (run.needs_depth and "rgb" in want)
            rend = ctx.renderers[s.name]
            fx = run if run.has("image") else None
            pool = effects_pool if fx is not None and len(jobs) > 1 else None
            out = []
            for k, j in enumerate(jobs):
                rend.set_appearance(apps[k])
                fr = rend.render(P[k:k + 1], rgb="rgb" in want, depth=depth, segmentation=seg)
                a = (fx, fr, dr.where(j.frame), {**dr.env, "appearance": apps[k]}, recs[k], "depth" in want)
                out.append(pool.submit(_effects, *a) if pool is not None else _effects(*a))
            raw[s.name] = [f.result() for f in out] if pool is not None else out
    for j, r in zip(jobs, recs):
        j.draws = _plain(r)
    return raw


def _effects(run, fr, where, env: dict, record: dict, keep_depth: bool):
    """A rendered camera frame after the scenario's image hooks (``run`` None: none)."""
    if run is not None:
        fr = run.image(fr, where, env, record)
    if not keep_depth:
        fr.depth = None
    return fr


def _plain(obj):
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float):
        return round(obj, 9)
    return obj
