"""Random mode: the next chunk's poses sampled on a background thread while this chunk is cast,
rendered and encoded.

In random mode every frame's pose comes from the capture rules' rejection sampler
(:meth:`~sim.capture.rules.PoseSampler.sample`: candidate poses, ground and clearance queries, a
low-resolution view cast per surviving candidate). Sampled in :func:`~sim.generation.frames._cast_chunk`
on the main thread it runs before the chunk's LiDAR cast and camera render, so nothing else of
the main thread's path overlaps it. :class:`PosePrefetch` samples chunk i+1 on one thread while the
main thread casts and renders chunk i (the renderer and Embree release the GIL). A pose depends only
on (seed, frame, rules, scene), never on which thread or in which order it is sampled, so the frames
are the same bytes with or without it (``tests/test_pose_prefetch.py``).

Only chunks of one context are sampled ahead (the next context's scene and caster are made when it
starts, :mod:`sim.generation.prefetch`). An error of a background sample is not raised there: the
frame keeps no pose and :func:`~sim.generation.frames._cast_chunk` samples it again on the main thread,
where the serial run raises it. ``SIMGEN_POSE_PREFETCH=off`` turns it off (default ``on``).
"""
from __future__ import annotations

import os
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Callable

from ..errors import ConfigError
from .plan import Plan, _Context


def prefetch_enabled() -> bool:
    """``SIMGEN_POSE_PREFETCH``: ``on`` (default) or ``off``."""
    v = os.environ.get("SIMGEN_POSE_PREFETCH", "").strip().lower() or "on"
    if v not in ("on", "off"):
        raise ConfigError(None, "SIMGEN_POSE_PREFETCH", f"expected on or off, got '{v}'")
    return v == "on"


def sample_job(plan: Plan, ctx: _Context, n: int) -> None:
    """Set job ``n``'s pose (4x4 world_from_rig) and rule statistics from the context's sampler,
    if it has no pose yet (what :func:`~sim.generation.frames._cast_chunk` does per frame)."""
    job = plan.jobs[n]
    if job.pose is None:
        smp = plan.sampler_for(ctx).sample(plan.seed, job.frame)
        job.state = {"attempts": smp.attempts, "rejected": smp.rejected}
        job.pose = smp.pose  # set last: a pose means the job is sampled


def sample_ahead(plan: Plan, ctx: _Context, chunk: list[int]) -> None:
    """:func:`sample_job` for the jobs of ``chunk`` in frame order, as the main thread would, on a
    background thread: at the first failure it stops (that frame and the later ones keep no pose:
    the main thread samples them again and raises where the serial run does)."""
    for n in chunk:
        try:
            sample_job(plan, ctx, n)
        except Exception:
            return


class PosePrefetch:
    """For the chunks of a serial run (main thread): :meth:`start` before each chunk's
    :func:`~sim.generation.frames.run_chunk` waits for that chunk's poses sampled ahead and queues
    the next chunk's; :meth:`close` waits for a sample still running."""

    def __init__(self, plan: Plan, chunks: list[list[int]], prepare: Callable[[_Context, str], None]):
        """``prepare``: :func:`sim.generation.frames._prepare` (passed in: frames imports this module)."""
        self.plan = plan
        self._prepare = prepare
        self.chunks = chunks
        self._on = plan.sampler_for is not None and len(chunks) > 1 and prefetch_enabled()
        self._pos = {c[0]: i for i, c in enumerate(chunks)}
        self._pool: ThreadPoolExecutor | None = None
        self._future: Future | None = None

    def start(self, chunk: list[int]) -> None:
        """Before ``chunk`` is cast: its poses sampled ahead are in its jobs once this returns
        (a frame whose background sample failed has none: it is sampled again by the caller);
        then the next chunk of the same context is queued."""
        if not self._on:
            return
        self._wait()
        i = self._pos.get(chunk[0])
        if i is None or i + 1 >= len(self.chunks):
            return
        jobs = self.plan.jobs
        nxt = self.chunks[i + 1]
        ctx = jobs[chunk[0]].ctx
        if jobs[nxt[0]].ctx is not ctx or all(jobs[n].pose is not None for n in nxt):
            return
        self._prepare(ctx, self.plan.backend)  # what run_chunk does first anyway: the sampler needs the caster
        self.plan.sampler_for(ctx)  # made here, once, not by two threads at the same time
        if self._pool is None:
            self._pool = ThreadPoolExecutor(1, thread_name_prefix="simgen-poses")
        self._future = self._pool.submit(sample_ahead, self.plan, ctx, list(nxt))

    def _wait(self) -> None:
        f, self._future = self._future, None
        if f is not None:
            f.result()

    def close(self) -> None:
        if self._future is not None:
            self._future.cancel()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        self._future = None
