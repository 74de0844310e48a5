"""The next context's set-up on a background thread while this context's frames are made.

A scenario run makes one context per iteration (``generate --scenario``) or per traversal
(``generate-placerec --scenario``), and every new randomized scene needs its own set-up:
deriving the scene, its world mesh, the Embree caster (+ the Warp BVH of the clearance queries)
and the MuJoCo model (~1.3 CPU s per scene on 2 vCPUs, much of it native code that releases the
GIL), then, in random mode, the poses of its first chunk (:mod:`sim.generation.pose_prefetch` samples the later ones ahead).
:class:`Prefetch` runs that set-up for context i+1 on one set-up thread while context i casts
and renders; only what needs this thread's GL context (the renderer's ``MjrContext``) is left
to :func:`sim.generation.frames._prepare` when context i+1 starts. It runs where
:meth:`~sim.generation.plan.Plan.concurrent` says (``SIMGEN_SETUP=concurrent``; under ``auto``
when a CPU is idle: on 2 vCPUs it shortened dr-town runs by ~9 %). The set-up thread
builds the very objects the serial path builds (same scene from the same draws, same caster,
same model, same poses), so the frames are the same bytes either way (``tests/test_prefetch.py``);
an error of the set-up is raised when its context starts, where the serial run raises it.
Where :meth:`~sim.generation.plan.Plan.forked_setup` says, the GIL-bound part (deriving the
scene, its world mesh, the MuJoCo model) runs in a forked worker process instead
(:mod:`sim.generation.setup_fork`); its result is taken up on the main thread between chunks,
and the set-up thread then makes the rest (caster, first poses).
"""
from __future__ import annotations

import threading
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
        from .pose_prefetch import prefetch_enabled, sample_ahead

        if prefetch_enabled():  # SIMGEN_POSE_PREFETCH=off: every pose on the main thread
            sample_ahead(plan, ctx, chunk)


class Prefetch:
    """Set-up of the context after ``ctx`` while ``ctx``'s frames are made, for the chunks of a
    serial run: :meth:`start` before each chunk (main thread). :meth:`close`: kills a forked
    set-up still running and waits for any set-up thread's work (its error dropped: the run
    already failed or did not need it)."""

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
        self._next = {id(a): b for a, b in zip(order, order[1:])}  # (order has no context twice in a row)
        self._on = len(order) > 1 and any(c.dr is not None and c.dr.lazy for c in order)
        self._pool: ThreadPoolExecutor | None = None
        self._futures: dict[int, Future] = {}
        self._children: dict = {}  # context -> its forked set-up (sim.generation.setup_fork.Child)
        self._gates: dict[int, _Gate] = {}  # context -> opened once its child's result is taken up
        self._started: set[int] = set()

    def start(self, ctx: _Context) -> None:
        """Before each chunk of ``ctx`` (main thread). Before its first chunk: wait for its
        prefetched set-up (raising its error), finish its set-up here
        (:func:`~sim.generation.frames._prepare`: the renderers' GL contexts), then queue the next
        context's set-up: its GIL-bound part in a forked worker (:mod:`sim.generation.setup_fork`,
        where :meth:`Plan.forked_setup`), the rest on the set-up thread (where
        :meth:`Plan.concurrent`; after the worker's result is taken up: :meth:`_poll`)."""
        self._poll()
        if id(ctx) in self._started:
            return
        self._started.add(id(ctx))
        kid = self._children.pop(id(ctx), None)
        if kid is not None:  # not finished before this context's first chunk: wait for it
            self._take(id(ctx), kid)
        fut = self._futures.pop(id(ctx), None)
        if fut is not None:
            fut.result()  # the set-up's error, raised where the serial run raises it
        nxt = self._next.get(id(ctx))
        if not self._on or nxt is None or id(nxt) in self._started:
            return
        from .frames import _prepare

        forked, threaded = self.plan.forked_setup(), self.plan.concurrent()
        if not (forked or threaded):
            return
        _prepare(ctx, self.backend)  # this context's own set-up first: the two never run at once
        kid = None
        if forked:  # derive + world mesh + model in a child, beside this context's frames
            from .setup_fork import spawn

            kid = spawn(nxt, compile_model=any(s.name not in nxt.renderers for s in nxt.rig.cameras))
        gate = None
        if kid is not None:
            self._children[id(nxt)] = kid  # collected by _poll or when nxt starts, killed by close()
            gate = self._gates[id(nxt)] = _Gate()  # the thread's part waits for the child's result
        if not threaded:
            return
        if self._pool is None:
            self._pool = ThreadPoolExecutor(1, thread_name_prefix="simgen-prefetch")
        self._futures[id(nxt)] = self._pool.submit(_setup_after, gate, nxt, self.backend, self.plan,
                                                   list(self._first.get(id(nxt), ())))

    def _take(self, key: int, kid) -> None:
        kid.collect()  # False: the child failed; the set-up thread or _prepare does the work (and raises)
        gate = self._gates.pop(key, None)
        if gate is not None:
            gate.set()

    def _poll(self) -> None:
        """Between chunks (main thread): take up a forked set-up that has finished, which lets
        the set-up thread make the rest of that context's set-up. The worker's results are only
        ever taken up, and the worker only ever killed, on this thread."""
        for key, kid in list(self._children.items()):
            if kid.poll():
                del self._children[key]
                self._take(key, kid)

    def close(self) -> None:
        for kid in self._children.values():  # not needed (the run ended or failed): no orphan
            kid.kill()
        self._children.clear()
        for gate in self._gates.values():
            gate.cancel()
        self._gates.clear()
        for f in self._futures.values():
            f.cancel()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        self._futures.clear()


class _Gate(threading.Event):
    """Opened (``set``) when a forked set-up's result was taken up on the main thread, or
    cancelled (the run ended): then the set-up thread's part is skipped."""

    cancelled = False

    def cancel(self) -> None:
        self.cancelled = True
        self.set()


def _setup_after(gate: _Gate | None, ctx: _Context, backend: str, plan: Plan, chunk: list[int]) -> None:
    """The set-up thread's part (:func:`setup_off_main`), after the context's forked set-up (if
    any) was taken up: what the child made is in ``ctx``; what it could not (or a failed child's
    work) is made here."""
    if gate is not None:
        gate.wait()
        if gate.cancelled:
            return
    setup_off_main(ctx, backend, plan, chunk)
