"""Distributed dataset generation on Ray (the optional ``distributed`` extra: ``pip install 'simgen[distributed]'``).

``simgen generate ... --workers N [--ray-address ADDR] [--gpus-per-worker G]`` (and the same for
``generate-placerec``, or ``workers=`` of :func:`sim.generate.generate`) runs the frames of a
:class:`~sim.generate.Plan` on N Ray actors:

- a local Ray cluster is started for the run (``ray.init(num_cpus=max(N, CPUs))``, no dashboard,
  quiet logs) unless ``ADDR`` names an existing cluster or this process is already connected to
  one (then that connection is used and left open);
- each actor builds the same plan once from its recipe (scene, rig, jobs; every input already
  loaded by the driver, so no input files are needed on other machines; a built-in scene goes
  by name) and keeps it, with its ray caster and renderers, across tasks; a plan whose
  fingerprint differs from the driver's is refused;
- the driver hands out chunks (consecutive frames of one context, up to ``batch``) dynamically,
  :data:`IN_FLIGHT` per actor; an actor casts/renders a chunk with :func:`sim.generate.run_chunk`
  on its one cast thread, encodes the frames on a thread pool meanwhile rendering the next
  chunk, and returns each frame's index record and file bytes;
- the driver writes every frame through its one :class:`~sim.io.dataset.DatasetWriter` (atomic
  frame folders; frames already written and intact were skipped when the plan was cut into
  chunks), so resuming works as in serial runs and no shared filesystem is needed;
- actors are created with ``max_restarts`` / ``max_task_retries``: a worker that dies mid-run is
  restarted and its chunks run again; each chunk's result reaches the driver once;
- ``--gpus-per-worker G`` sets each actor's ``num_gpus`` (``1``: one worker per GPU). Ray sets
  the actor's ``CUDA_VISIBLE_DEVICES``, so Warp's ``cuda`` (device 0) and MuJoCo's EGL device
  are the GPU Ray assigned.

A frame's content depends only on the plan and its frame index (seeds per frame), so the
dataset is byte-identical to a serial run's whichever worker made which frame -- given the same
ray-casting backend: ``backend="auto"`` resolves in each worker (Warp on a GPU it sees, else
Embree), so give ``--backend`` explicitly when mixing machines.

Fault injection (tests only; inert unless both are set): ``SIMGEN_FAULT_EXIT_FRAME=K`` and
``SIMGEN_FAULT_MARKER=PATH`` in the driver's environment make the actor that has just made the
chunk holding frame K exit (``os._exit(1)``) before returning it, once: it first creates PATH,
and does nothing if PATH exists, so the retried chunk succeeds.

Ray is imported only inside these functions, never when :mod:`sim.generate` is imported.
"""
from __future__ import annotations

import os
from typing import Any, Callable

from .errors import ConfigError, SimgenError

__all__ = ["require_ray", "check_address", "run_distributed", "MAX_RESTARTS", "IN_FLIGHT"]

MAX_RESTARTS = 4  # times a dead worker is restarted (and its chunks retried) before the run fails
IN_FLIGHT = 3  # chunks given to a worker at once: one rendered, one encoded, one waiting while a result travels


def require_ray():
    """The ``ray`` module; ModuleNotFoundError (name ``ray``) without the ``distributed`` extra."""
    import ray

    return ray


def check_address(address: str | None, timeout_s: float = 5.0) -> None:
    """Fail fast (ConfigError) if a ``HOST:PORT`` or ``ray://HOST:PORT`` address does not accept
    a TCP connection within ``timeout_s`` seconds: Ray itself retries for minutes. ``None``,
    ``"local"`` and ``"auto"`` are not checked."""
    if address is None or address in ("local", "auto"):
        return
    import socket

    hostport = address.split("://", 1)[-1].rstrip("/")
    host, sep, port = hostport.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ConfigError(None, "--ray-address", f"expected 'auto', 'local', HOST:PORT or ray://HOST:PORT, got '{address}'")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise ConfigError(None, "--ray-address", f"no Ray cluster answers at '{address}' ({e.strerror or e})") from None


def _fault_from_env() -> dict | None:
    """The fault-injection hook's settings (see the module docstring), or None."""
    frame, marker = os.environ.get("SIMGEN_FAULT_EXIT_FRAME"), os.environ.get("SIMGEN_FAULT_MARKER")
    if not frame or not marker:
        return None
    return {"frame": int(frame), "marker": marker}


class _Worker:
    """A Ray actor's state: one plan, its contexts (caster, renderers), one cast thread and an
    encoding pool.

    The actor runs up to :data:`IN_FLIGHT` calls at once (a threaded actor), but every chunk is
    cast and rendered on the one cast thread (a GL context is current on one thread), which
    hands the frames to the encoding pool: chunk k+1 is rendered while chunk k is encoded, as in
    the serial path. The plan is built once, by the first call (the driver's ``fingerprint``
    call right after creation; after a restart, the first retried chunk). Every call carries the
    recipe as ``[ref]`` -- a nested ref Ray does not resolve -- rather than the constructor: Ray
    cannot reliably restart an actor whose constructor arguments live in the object store (ray
    issue 53727) and says so at ERROR level for every such actor."""

    def __init__(self, fault: dict | None = None, runtime: dict | None = None):
        import threading

        self.plan = None
        self.fault = fault
        self.runtime = runtime  # build_plan / encode_workers / run_chunk of sim.generate (passed in: no import back)
        self.pool = self.caster = None
        self.ctx = None  # the context of the last chunk: the only one kept prepared
        self._fingerprint = ""
        self._lock = threading.Lock()

    def _setup(self, recipe_ref: list):
        with self._lock:
            if self.plan is None:
                from concurrent.futures import ThreadPoolExecutor

                import ray

                build_plan, encode_workers = self.runtime["build_plan"], self.runtime["encode_workers"]

                plan = build_plan(ray.get(recipe_ref[0]))
                self._fingerprint = plan.fingerprint()  # before any chunk fills in random-mode poses
                self.plan = plan
                self.pool = ThreadPoolExecutor(encode_workers(), thread_name_prefix="simgen-encode")
                self.caster = ThreadPoolExecutor(1, thread_name_prefix="simgen-cast")
        return self.plan

    def fingerprint(self, recipe_ref: list) -> str:
        """The plan's :meth:`~sim.generate.Plan.fingerprint`, as built (the driver compares it)."""
        self._setup(recipe_ref)
        return self._fingerprint

    def _start(self, chunk: list[int]) -> list:
        """On the cast thread: cast/render ``chunk``, queue its frames for encoding (futures)."""
        run_chunk = self.runtime["run_chunk"]

        ctx = self.plan.jobs[chunk[0]].ctx
        if self.ctx is not None and self.ctx is not ctx:
            self.ctx.close()  # chunks come in frame order: an earlier traversal is done (a retry re-prepares it)
        self.ctx = ctx
        return run_chunk(self.plan, chunk, self.pool.submit)

    def run(self, recipe_ref: list, chunk: list[int]) -> list[tuple[int, dict, dict[str, bytes]]]:
        """Make the frames of ``chunk`` (job indices): ``(job index, record, files)`` each."""
        self._setup(recipe_ref)
        futs = self.caster.submit(self._start, chunk).result()
        out = [(n, *f.result()) for n, f in zip(chunk, futs)]
        f = self.fault
        if f is not None and any(self.plan.jobs[n].frame == f["frame"] for n in chunk):
            try:
                fd = os.open(f["marker"], os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                pass
            else:
                os.close(fd)
                os._exit(1)  # die with the chunk made but not returned
        return out


def _connect(ray, address: str | None, workers: int) -> bool:
    """Connect to Ray; True if this call started it (and the run should shut it down)."""
    if ray.is_initialized():
        return False
    import logging

    quiet: dict[str, Any] = dict(logging_level=logging.ERROR, log_to_driver=False)
    if address is None or address == "local":
        ray.init(address="local", num_cpus=max(workers, os.cpu_count() or 1), include_dashboard=False, **quiet)
    else:
        try:
            ray.init(address=address, **quiet)
        except ConnectionError as e:
            raise ConfigError(None, "--ray-address", f"cannot connect to the Ray cluster at '{address}' ({e})") from None
    return True


def _check_resources(ray, workers: int, gpus_per_worker: float) -> None:
    """Refuse a run whose actors could never all be placed (the driver would wait forever)."""
    res = ray.cluster_resources()
    cpus, gpus = float(res.get("CPU", 0)), float(res.get("GPU", 0))
    if cpus < workers:
        raise ConfigError(None, "--workers", f"{workers} workers need {workers} CPUs; the Ray cluster has {cpus:g}")
    if gpus_per_worker > 0 and gpus < workers * gpus_per_worker:
        raise ConfigError(None, "--gpus-per-worker", f"{workers} workers x {gpus_per_worker:g} GPUs need "
                          f"{workers * gpus_per_worker:g} GPUs; the Ray cluster has {gpus:g}")


def _result(ray, ref, chunk: list[int], plan) -> list:
    """``ray.get`` of a chunk's result, with Ray's errors as one-line simgen errors."""
    from ray.exceptions import RayActorError, RayTaskError

    try:
        return ray.get(ref)
    except RayTaskError as e:
        cause = getattr(e, "cause", None)
        if isinstance(cause, SimgenError):
            raise cause from None
        raise
    except RayActorError as e:
        a, b = plan.jobs[chunk[0]].frame, plan.jobs[chunk[-1]].frame
        first = (str(e).strip().splitlines() or ["?"])[0][:200]
        raise SimgenError(f"a Ray worker failed on frames {a}-{b} and was restarted {MAX_RESTARTS} times "
                          f"({first}); re-run the same command to resume") from None


def run_distributed(plan, chunks: list[list[int]], write: Callable[[int, dict, dict], None], *, workers: int,
                    address: str | None = None, gpus_per_worker: float = 0.0, runtime: dict | None = None) -> None:
    """Make ``chunks`` of ``plan`` on ``workers`` Ray actors; ``write(n, record, files)`` runs in
    this process (the caller's one DatasetWriter) as each chunk comes back, in completion order.
    ``runtime``: ``{"build_plan", "encode_workers", "run_chunk"}``, the plan functions the actors
    call (:mod:`sim.generate` passes its own; Ray pickles them by reference)."""
    if runtime is None:
        raise ValueError("run_distributed needs runtime={'build_plan', 'encode_workers', 'run_chunk'}")
    if not chunks:
        return
    ray = require_ray()
    from ray.exceptions import RayActorError, RayTaskError

    started = _connect(ray, address, workers)
    actors: list = []
    try:
        _check_resources(ray, workers, gpus_per_worker)
        if plan.recipe is None:  # pragma: no cover
            raise ValueError("the plan has no recipe")
        recipe = ray.put(plan.recipe)
        cls = ray.remote(_Worker).options(num_cpus=1, num_gpus=gpus_per_worker, max_restarts=MAX_RESTARTS,
                                          max_task_retries=MAX_RESTARTS, max_concurrency=IN_FLIGHT)
        fault = _fault_from_env()
        n_actors = min(workers, len(chunks))
        actors = [cls.remote(fault, runtime) for _ in range(n_actors)]
        fps = [a.fingerprint.remote([recipe]) for a in actors]
        queue = list(reversed(chunks))  # pop() gives them in frame order
        inflight: dict[Any, tuple[int, list[int]]] = {}
        busy = [0] * n_actors

        def feed(k: int) -> None:
            while busy[k] < IN_FLIGHT and queue:
                chunk = queue.pop()
                inflight[actors[k].run.remote([recipe], chunk)] = (k, chunk)
                busy[k] += 1

        for k in range(n_actors):
            feed(k)
        want = plan.fingerprint()
        for fp in fps:
            try:
                got = ray.get(fp)
            except (RayActorError, RayTaskError) as e:
                first = (str(e).strip().splitlines() or ["?"])[0][:300]
                raise SimgenError(f"a Ray worker could not build the plan: {first}") from None
            if got != want:
                raise SimgenError("a Ray worker built another plan than this process (do the scene, rig or "
                                  "simgen versions differ between machines?)")
        while inflight:
            done, _ = ray.wait(list(inflight), num_returns=1)
            ref = done[0]
            k, chunk = inflight.pop(ref)
            busy[k] -= 1
            feed(k)  # keep the worker busy while this chunk is written
            frames = _result(ray, ref, chunk, plan)
            del ref
            if [n for n, _, _ in frames] != chunk:  # pragma: no cover
                raise RuntimeError(f"a Ray worker returned frames {[n for n, _, _ in frames]} for chunk {chunk}")
            for n, rec, files in frames:
                write(n, rec, files)
            del frames
    finally:
        for a in actors:
            try:
                ray.kill(a, no_restart=True)
            except Exception:  # pragma: no cover
                pass
        if started:
            ray.shutdown()
