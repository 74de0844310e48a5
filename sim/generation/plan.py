"""A run before any frame is made: :class:`Plan` (the header and one job per frame), the per-sequence
:class:`_Context` (scene, rig, casters, renderers) and the per-frame :class:`_Job`."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ..capture.rig import Rig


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
    needs_point_queries: bool = False  # the rules measure clearance (the caster's closest_point)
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
    _concurrent: bool | None = field(default=None, repr=False, compare=False)
    _forked: bool | None = field(default=None, repr=False, compare=False)

    def concurrent(self) -> bool:
        """Whether the next randomized scene is set up and the image effects run beside the frames
        being made (:mod:`sim.generation.prefetch`): :func:`sim.backends.concurrent_setup`, decided
        once for the run (its ``auto``: 2 usable CPUs or more and one that other processes leave
        idle; the run's own threads, which would raise the machine's load, do not count). On 2 vCPUs it shortened a 48-frame
        dr-town run by ~9 % (4.7 -> 4.3 s median over 11 rounds on a quiet box, 2026-12-18;
        session 8 had measured no gain) and was not slower on a busy box, where ``auto`` leaves it off
        anyway (tests/benchmarks/RESULTS.md, issue 15)."""
        if self._concurrent is None:
            from ..backends import concurrent_setup

            self._concurrent = concurrent_setup(min_cpus=2)
        return self._concurrent

    def forked_setup(self) -> bool:
        """Whether the next randomized scene's GIL-bound set-up (derive, world mesh, MuJoCo model)
        runs in a forked worker process beside the frames being made
        (:func:`sim.generation.setup_fork.enabled`: under ``auto`` with 4 usable CPUs or more
        and one idle), decided once for the run."""
        if self._forked is None:
            from .setup_fork import enabled

            self._forked = enabled()
        return self._forked

    def __post_init__(self) -> None:
        from ..budget import check_batch  # --batch fits in memory (issue 14), before anything is written

        check_batch(self.batch, self.jobs[0].ctx.rig if self.jobs else None)

    def fingerprint(self) -> str:
        """sha256 of the header and of every job (frame, sequence, time, poses, state, seeds):
        two plans with the same fingerprint make the same frames."""
        import hashlib

        from ..io.dataset import jsonl_line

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

