"""A first run's built-in scene, built in a forked child process while this process does other set-up.

A cold ``generate`` spends ~2 CPU s building the procedural town (Python, holding the GIL) and
then ~1.5 CPU s importing Warp and MuJoCo and making textures: no thread can overlap the two, a
second process can. :func:`start` forks a child that builds the scene exactly as
:func:`sim.registry.load_scene` would and writes it to the set-up cache (:mod:`sim.cache`, atomic);
the parent goes on with the rest of its set-up, and :func:`wait` (called by ``load_scene``) joins
the child, after which ``load_scene`` reads the entry like any warm run (a child that failed, or
an entry that does not read back, leaves ``load_scene`` to build the scene itself: errors are
reported there, as without a child). Same scene, same bytes: the cached scene is what every warm
run uses (``tests/test_cache.py``: cached == built).

Only where it can pay and is safe: Linux (``os.fork``), the cache enabled and the entry missing,
a built-in scene, one thread in this process and none of Warp / MuJoCo / torch / OpenGL loaded
(nothing a forked child could trip over); the caller decides whether a second CPU is free
(:func:`sim.backends.concurrent_setup`). The child discards its stdout/stderr, never runs the
parent's atexit handlers (``os._exit``) and is reaped at exit if nobody waited for it.
"""
from __future__ import annotations

import os
import sys
from typing import Callable

_PENDING: dict[tuple[str, int], int] = {}  # (scene name, seed) -> pid of the child building it
_UNSAFE = ("warp", "mujoco", "torch", "OpenGL", "jax", "tensorflow")
_reaper = False

__all__ = ["start", "wait", "pending"]


def _forkable() -> bool:
    import threading

    return (hasattr(os, "fork") and sys.platform.startswith("linux") and threading.active_count() == 1
            and not any(m in sys.modules for m in _UNSAFE))


def start(name: str, seed: int, *, build: Callable[[], object], builtin: Callable[[], bool]) -> bool:
    """Fork a child that builds built-in scene ``name`` with ``seed`` into the set-up cache by
    calling ``build()`` (:func:`sim.registry.start_prebuild` passes ``load_scene``; this module
    imports nothing of the registry). ``builtin()`` says whether ``name`` is a built-in scene; it
    is asked only after the cheap checks (it may import the scene packages). True if a child was
    started (False: not a built-in scene, the cache is off or already holds it, or forking is
    not safe here)."""
    from . import cache

    if not isinstance(name, str) or not isinstance(seed, int) or isinstance(seed, bool):
        return False
    if (name, seed) in _PENDING or not cache.enabled() or name.endswith((".yaml", ".yml")) or "/" in name:
        return False
    from pathlib import Path

    if Path(name).is_file():  # load_scene reads it as a scene file
        return False
    if cache.entry_path("scene", name, {"scene": name, "seed": seed}).exists():
        return False  # a warm run (a damaged entry is rebuilt by load_scene); nothing imported
    if not _forkable():
        return False
    if not builtin():
        return False
    from .forking import fork_child

    def child() -> int:  # build, store, leave without running anything of the parent's
        _PENDING.clear()
        build()
        return 0 if cache.entry_path("scene", name, {"scene": name, "seed": seed}).exists() else 1

    pid = fork_child(child)
    if pid is None:
        return False
    _PENDING[(name, seed)] = pid
    global _reaper
    if not _reaper:
        import atexit

        atexit.register(_reap)
        _reaper = True
    return True


def pending(name: str, seed: int) -> bool:
    """Whether a child started by :func:`start` for (name, seed) has not been waited for."""
    return (name, seed) in _PENDING


def wait(name: str, seed: int) -> bool | None:
    """Wait for the child building (name, seed): None when there is none, else whether it
    ended having stored the scene."""
    pid = _PENDING.pop((name, seed), None)
    if pid is None:
        return None
    try:
        _, status = os.waitpid(pid, 0)
    except ChildProcessError:
        return False
    return os.waitstatus_to_exitcode(status) == 0


def _reap() -> None:
    for key in list(_PENDING):
        wait(*key)
