"""The next randomized context's GIL-bound set-up in a forked worker process.

A scenario run (``generate --scenario``) makes one context per iteration; each new randomized
scene is derived (Python: placement, shapes, textures), gets its world mesh and its MuJoCo model
(the mesh arrays handed to MjSpec, ``spec.compile``): ~1 CPU s per dr-town scene, nearly all of
it holding the GIL, so a set-up *thread* (:mod:`sim.generation.prefetch`) only moves it off the
main thread without running it beside the frames on 2 CPUs. :func:`spawn` forks a child that
does exactly that work for context i+1 while context i's frames are made in this process; when
context i+1 starts, :meth:`Child.collect` takes the child's result (the derived scene with its
world mesh, the rig, the draws' record and the compiled model) and puts it where the serial set-up
would have put it (``ctx.scene`` / ``ctx.rig`` / ``ctx.dr``, :func:`compile_scene`'s in-memory
cache). What cannot travel (the Embree / Warp BVHs, the GL context and ``MjrContext``) is built
here as in the serial run.

Same bytes: the child runs the serial code on a copy of this process's memory (same base scene,
same draws, same caches), the scene comes back by pickle (numpy arrays bit for bit; the objects
of the base scene and rig it shares by identity travel as references to this process's own,
:func:`_shared`), the model as MuJoCo's binary model file (every ``MjModel`` array).
``tests/test_setup_fork.py`` checks serial == forked.

Safety: the child never touches GL, Embree, Warp, the set-up cache's writers or any lock another
thread of the parent could have held at the fork (it calls the compile below
:func:`precompile_scene`'s locks); its stdout/stderr go to /dev/null, its garbage collector is
frozen (no finaliser of a parent object runs in it), it leaves by ``os._exit`` (no atexit handler of
the parent), and it is killed when the parent dies (``PR_SET_PDEATHSIG``) or when the run ends
(:meth:`Child.kill`). Any failure of the child (an error in the derivation or compile, a crash, a
result that does not read back) makes :meth:`Child.collect` return False: the context is then set
up in this process as in the serial run, which raises the same error at the same place.

Where it runs: only when asked for, ``SIMGEN_SETUP_WORKER=process`` (the default, ``thread``,
leaves all of it to the set-up thread: on 2 vCPUs the worker did not pay and it is unmeasured on
more); then :func:`enabled` (``SIMGEN_SETUP``: ``concurrent`` forces it, ``serial`` never,
``auto`` with >= 4 usable CPUs and one idle; Linux only: elsewhere, the thread). With the set-up thread on too, the thread makes the rest of the next context's set-up
(caster, first poses) once the worker's result is taken up (:class:`~sim.generation.prefetch.Prefetch`).
"""
from __future__ import annotations

import os
import sys
from typing import Any

from ..errors import ConfigError

_MAGIC = b"simgen-setup-fork-1\n"
_TEXTURE_SIZE = 256  # the renderers' default (what setup_off_main precompiles)


def worker() -> str:
    """``SIMGEN_SETUP_WORKER``: ``thread`` (default) or ``process`` (opt-in: it did not pay on
    2 vCPUs and is unmeasured on more, see :func:`enabled`)."""
    v = os.environ.get("SIMGEN_SETUP_WORKER", "").strip().lower() or "thread"
    if v not in ("process", "thread"):
        raise ConfigError(None, "SIMGEN_SETUP_WORKER", f"expected process or thread, got '{v}'")
    return v


def forkable() -> bool:
    """Whether this platform can run the worker: Linux with ``os.fork`` and ``os.memfd_create``."""
    return sys.platform.startswith("linux") and hasattr(os, "fork") and hasattr(os, "memfd_create")


def enabled() -> bool:
    """Whether a run's next randomized contexts are set up in a forked worker: the worker is
    ``process`` (``SIMGEN_SETUP_WORKER=process``, opt-in), the platform :func:`forkable` and set-up concurrent (``SIMGEN_SETUP=concurrent``;
    under ``auto`` at least 4 usable CPUs and other processes keeping fewer than their count minus
    1.5 busy; the set-up thread, :meth:`~sim.generation.plan.Plan.concurrent`, needs 2). On 2 vCPUs
    the worker took ~0.3 CPU s per forked scene off the main thread but cost ~0.3-0.7 CPU s more
    in all (the fork's copy-on-write page faults in the child, pickling, taking the result up)
    and shortened the run by ~4 % at best (the set-up thread alone: ~9 %): the renders already
    keep both CPUs busy (tests/benchmarks/RESULTS.md, issue 15), so there the run stays serial."""
    if worker() != "process" or not forkable():
        return False
    from ..backends import concurrent_setup

    return concurrent_setup(min_cpus=4)


def _shared(ctx) -> dict[int, Any]:
    """id -> object for what the derived scene and rig may share with the base ones (the base
    scene and rig, their prefabs, parts, meshes, materials, instances, routes, layers, sensors):
    the child writes these as references, so they come back as this process's own objects."""
    dr = ctx.dr
    base, rig = dr.base_scene, dr.base_rig
    objs: list = [base, rig, base.layers, base.materials, base.prefabs, base.instances, base.routes, base.meta]
    for pf in base.prefabs.values():
        objs.append(pf)
        for p in pf.parts:
            objs += [p, p.mesh, p.transform]
    objs += list(base.materials.values()) + list(base.instances)
    objs += list(base.routes.values()) if isinstance(base.routes, dict) else list(base.routes or ())
    if rig is not None:
        objs += list(rig.sensors) + [s.spec for s in rig.sensors]
    return {id(o): o for o in objs}


class Child:
    """A forked worker setting up one context (:func:`spawn`)."""

    def __init__(self, pid: int, fd_data: int, fd_model: int, ctx, table: dict):
        self.pid, self.fd_data, self.fd_model, self.ctx, self.table = pid, fd_data, fd_model, ctx, table
        self.code: int | None = None  # the child's exit code once reaped

    def _reap(self, flags: int = 0) -> bool:
        """waitpid (``flags`` 0: block); True once the child is reaped (``self.code`` set)."""
        if self.pid is None:
            return True
        try:
            pid, status = os.waitpid(self.pid, flags)
        except ChildProcessError:
            pid, status = self.pid, -1
        if pid == 0:
            return False
        self.pid = None
        self.code = os.waitstatus_to_exitcode(status) if status != -1 else -1
        return True

    def poll(self) -> bool:
        """Whether the child has ended (without waiting)."""
        return self._reap(os.WNOHANG)

    def collect(self) -> bool:
        """Wait for the child and install its result in its context (the main thread, before
        the context's :func:`~sim.generation.frames._prepare`). False (nothing changed) when the
        child failed: the caller's serial set-up then does the work and raises any error."""
        try:
            self._reap()
            if self.code != 0 or self.fd_data is None:
                return False
            return self._install()
        except Exception:
            return False
        finally:
            self._close_fds()

    def _install(self) -> bool:
        import io
        import mmap
        import pickle

        size = os.fstat(self.fd_data).st_size
        if size <= len(_MAGIC):
            return False
        with mmap.mmap(self.fd_data, size, access=mmap.ACCESS_READ) as mm:
            if mm[:len(_MAGIC)] != _MAGIC:
                return False
            u = pickle.Unpickler(io.BytesIO(mm[len(_MAGIC):]))
            table = self.table
            u.persistent_load = lambda k: table[k]
            scene, rig, record, tables = u.load()
        ctx = self.ctx
        dr = ctx.dr
        if dr.derived:  # derived here meanwhile (cannot happen in a serial run's order): keep it
            return False
        model = None
        if tables is not None:
            from ..backends.mujoco_render._mj import _mujoco

            model = _mujoco().MjModel.from_binary_path(f"/proc/self/fd/{self.fd_model}")
        hooks = dr.run._each("scene", None if dr.base_rig is None else {s.kind for s in dr.base_rig.sensors})
        dr.run._placed_prefix(dr.base_scene, dr.base_rig, hooks, (0, dr.iteration, dr.traversal), dr.env)  # taken
        ctx.scene, ctx.rig = scene, rig
        dr.record = record
        dr.derived = True
        if model is not None:
            from ..backends.mujoco_render import mjcf
            from ..backends.mujoco_render._mj import _MODEL_LOCK
            from ..backends.mujoco_render.tables import CompiledScene

            cs = CompiledScene(model=model, **tables)
            with _MODEL_LOCK:
                mjcf._CACHE.setdefault(scene, {})[cs.texture_size] = cs
        return True

    def kill(self) -> None:
        """End the child if it still runs (the run ended or failed without needing it); same
        thread as :meth:`collect` (the pid is signalled only before it is reaped)."""
        if self.pid is not None:
            try:
                os.kill(self.pid, 9)
            except ProcessLookupError:
                pass
            self._reap()
        self._close_fds()

    def _close_fds(self) -> None:
        for name in ("fd_data", "fd_model"):
            fd = getattr(self, name)
            if fd is not None:
                setattr(self, name, None)
                try:
                    os.close(fd)
                except OSError:
                    pass


def spawn(ctx, *, compile_model: bool) -> Child | None:
    """Fork a child that derives ``ctx``'s randomized scene and rig (``ctx.dr.prepare``), makes
    its world mesh and, with ``compile_model``, its MuJoCo model at the renderers' default texture
    size (main thread, between chunks; None when it cannot fork)."""
    if ctx.dr is None or ctx.dr.derived:
        return None
    table = _shared(ctx)
    fds: list[int] = []
    try:
        for name in ("simgen-setup", "simgen-setup.mjb"):
            fds.append(os.memfd_create(name, os.MFD_CLOEXEC))  # (one by one: the first is closed if the second fails)
    except OSError:
        for fd in fds:
            os.close(fd)
        return None
    from ..forking import fork_child

    parent = os.getpid()
    pid = fork_child(lambda: _child(ctx, fds[0], fds[1], table, parent, compile_model))
    if pid is None:
        for fd in fds:
            os.close(fd)
        return None
    return Child(pid, fds[0], fds[1], ctx, table)


def _die_with_parent(parent: int) -> None:
    """PR_SET_PDEATHSIG fires when the forking *thread* ends: :func:`spawn` is called on the
    main thread only (:class:`~sim.generation.prefetch.Prefetch`), which lives as long as the run."""
    import ctypes
    import signal

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG: killed when the parent dies
    except Exception:
        pass
    if os.getppid() != parent:  # the parent died before prctl took effect
        os._exit(1)


def _child(ctx, fd_data: int, fd_model: int, table: dict, parent: int, compile_model: bool) -> int:  # pragma: no cover
    import gc
    import pickle
    import signal

    _die_with_parent(parent)
    gc.freeze()  # the parent's objects are never collected here: none of their finalisers (GL) runs
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    from .. import cache

    cache.store = lambda *a, **k: None  # the parent's cache writers are not ours to race
    if _TEST_HOOK is not None:
        _TEST_HOOK(ctx)
    ctx.dr.prepare(ctx)
    scene = ctx.scene
    scene.world_mesh()
    tables = None
    if compile_model:
        import numpy as np

        from ..backends.mujoco_render import mjcf
        from ..backends.mujoco_render._mj import _mujoco

        cs = mjcf._cached_compile(scene, mjcf.scene_fingerprint(scene), _TEXTURE_SIZE)  # no lock of the parent's
        tables = {k: v for k, v in cs.__dict__.items() if k != "model"}
        mj = _mujoco()
        buf = np.empty(mj.mj_sizeModel(cs.model), np.uint8)  # the MJB file (tables.model_bytes, no copy)
        mj.mj_saveModel(cs.model, None, buf)
        with os.fdopen(os.dup(fd_model), "wb") as f:
            f.write(memoryview(buf))
    ids = table.keys()
    with os.fdopen(os.dup(fd_data), "wb") as f:
        f.write(_MAGIC)
        p = pickle.Pickler(f, protocol=pickle.HIGHEST_PROTOCOL)
        p.persistent_id = lambda o: id(o) if id(o) in ids else None
        p.dump((scene, ctx.rig, ctx.dr.record, tables))
    return 0


_TEST_HOOK = None  # tests: called in the child before the set-up (e.g. to raise, or to wait)
