"""The next context's set-up on a background thread while this context's frames are made.

A scenario run (``generate --scenario``) makes one context per iteration, and every new
randomized scene needs its own set-up: deriving the scene, its world mesh, the Embree caster
(+ the Warp BVH of the clearance queries) and the MuJoCo model (~1.3 CPU s per scene on
2 vCPUs, much of it native code that releases the GIL), then, in random mode, the poses of its
first chunk (:mod:`sim.generation.pose_prefetch` samples the later ones ahead).
:class:`Prefetch` runs that set-up for context i+1 on one set-up thread while context i casts
and renders; only what needs this thread's GL context (the renderer's ``MjrContext``) is left
to :func:`sim.generation.frames._prepare` when context i+1 starts. It runs where
:meth:`~sim.generation.plan.Plan.concurrent` says (``SIMGEN_SETUP=concurrent``; under ``auto``
only with >= 4 usable CPUs and one idle: on 2 vCPUs it did not pay). The set-up thread
builds the very objects the serial path builds (same scene from the same draws, same caster,
same model, same poses), so the frames are the same bytes either way (``tests/test_prefetch.py``);
an error of the set-up is raised when its context starts, where the serial run raises it.
"""
from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor

from .plan import Plan, _Context


def setup_off_main(ctx: _Context, backend: str, plan: Plan | None = None, chunk: list[int] = ()) -> None:
    """What :func:`~sim.generation.frames._prepare` does for ``ctx`` that needs no GL context:
    the randomized scene and rig, the world mesh, the caster (and its closest-point BVH when the
    capture rules query it) and the cameras' MuJoCo models (in :func:`compile_scene`'s cache,
    where the renderer made later on the main thread finds them); then, in random mode, the
    poses of ``chunk`` (its first chunk: job indices of ``plan``). A pose that fails to sample
    here is left unset: the main thread samples it again and raises where the serial run does."""
    if ctx.dr is not None:
        ctx.dr.prepare(ctx)
    scene = ctx.scene
    scene.world_mesh()
    raycast_cams = any(getattr(s.spec, "labels", "render") == "raycast" for s in ctx.rig.cameras)
    if ctx.caster is None and (ctx.rig.lidars or ctx.needs_caster or raycast_cams):
        from ..backends import get_raycaster

        rc = get_raycaster(scene, backend)
        if ctx.needs_point_queries:
            rc.prepare_point_queries()
        ctx.caster = rc
    if any(s.name not in ctx.renderers for s in ctx.rig.cameras):
        from ..backends.mujoco_render.mjcf import precompile_scene

        precompile_scene(scene)  # the renderers' default texture size (both label modes)
    if plan is not None and plan.sampler_for is not None and ctx.caster is not None:
        from .pose_prefetch import prefetch_enabled, sample_job

        if not prefetch_enabled():  # SIMGEN_POSE_PREFETCH=off: every pose on the main thread
            return
        try:
            for n in chunk:
                sample_job(plan, ctx, n)
        except Exception:
            pass


class Prefetch:
    """Set-up of the context after ``ctx`` while ``ctx``'s frames are made, for the chunks of a
    serial run: :meth:`start` before each context's first chunk (main thread).
    :meth:`close`: waits for any set-up still running (its error dropped: the run already failed
    or did not need it)."""

    def __init__(self, plan: Plan, chunks: list[list[int]]):
        order: list[_Context] = []
        for c in chunks:
            ctx = plan.jobs[c[0]].ctx
            if not order or order[-1] is not ctx:
                order.append(ctx)
        self.backend = plan.backend
        self.plan = plan
        self._first: dict[int, list[int]] = {}  # context -> its first chunk
        for c in chunks:
            self._first.setdefault(id(plan.jobs[c[0]].ctx), c)
        self._next = {id(a): b for a, b in zip(order, order[1:]) if b is not a}
        self._on = len(order) > 1 and any(c.dr is not None and c.dr.lazy for c in order)
        self._pool: ThreadPoolExecutor | None = None
        self._futures: dict[int, Future] = {}
        self._started: set[int] = set()

    def start(self, ctx: _Context) -> None:
        """Before ``ctx``'s first chunk (main thread): wait for its prefetched set-up (raising its
        error), finish its set-up here (:func:`~sim.generation.frames._prepare`: the renderers'
        GL contexts), then queue the next context's set-up."""
        if id(ctx) in self._started:
            return
        self._started.add(id(ctx))
        fut = self._futures.pop(id(ctx), None)
        if fut is not None:
            fut.result()  # the set-up's error, raised where the serial run raises it
        nxt = self._next.get(id(ctx))
        if not self._on or nxt is None or id(nxt) in self._started:
            return
        from .frames import _prepare

        if not self.plan.concurrent():
            return
        _prepare(ctx, self.backend)  # this context's own set-up first: the two never run at once
        if self._pool is None:
            self._pool = ThreadPoolExecutor(1, thread_name_prefix="simgen-prefetch")
        self._futures[id(nxt)] = self._pool.submit(setup_off_main, nxt, self.backend, self.plan,
                                                   list(self._first.get(id(nxt), ())))

    def close(self) -> None:
        for f in self._futures.values():
            f.cancel()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        self._futures.clear()
