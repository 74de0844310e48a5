"""The one way simgen forks a set-up child: :mod:`sim.prebuild` (a first run's scene build) and
:mod:`sim.generation.setup_fork` (the next randomized scene) both use :func:`fork_child`."""
from __future__ import annotations

import os
import sys
import warnings
from typing import Callable


def fork_child(work: Callable[[], int]) -> int | None:
    """Fork; the child runs ``work()`` with its stdout/stderr on /dev/null and leaves with the
    code it returns (1 on any exception) through ``os._exit``, so nothing of the parent's (atexit
    handlers, buffered output, finalisers) runs there. The parent's buffered stdout/stderr are
    flushed first. Returns the child's pid in the parent, None when the fork fails."""
    for f in (sys.stdout, sys.stderr):
        try:
            f.flush()
        except Exception:
            pass
    try:
        with warnings.catch_warnings():  # (3.12+ warns about forking a process with threads)
            warnings.simplefilter("ignore", DeprecationWarning)
            pid = os.fork()
    except OSError:
        return None
    if pid == 0:  # pragma: no cover  (the child: runs in another process)
        code = 1
        try:
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, 1)
            os.dup2(null, 2)
            code = int(work())
        except BaseException:
            code = 1
        finally:
            os._exit(code)
    return pid
