"""Shared MuJoCo access for the renderer modules: the lazy import and the model lock."""
from __future__ import annotations

import threading

from .. import gl

_MODEL_LOCK = threading.RLock()


def _mujoco():
    gl.gl_backend()  # decide MUJOCO_GL before mujoco is imported anywhere in this process
    import mujoco
    return mujoco

