"""Headless OpenGL backend for MuJoCo rendering: pick one that works, before mujoco needs it.

MuJoCo's Python package reads ``MUJOCO_GL`` when ``mujoco`` is imported and PyOpenGL binds its
platform (``PYOPENGL_PLATFORM``) on first import, so the backend has to be decided before either
happens in this process. :func:`gl_backend` does that once:

1. a ``MUJOCO_GL`` set by the user wins (``egl``, ``osmesa`` or ``glfw``);
2. otherwise each candidate -- EGL (an NVIDIA GPU, or Mesa's llvmpipe on a CPU machine), then
   OSMesa -- is tried in a short subprocess (a failed EGL initialisation cannot be undone in this
   process) and the first that creates a MuJoCo render context is used;
3. the choice is written to ``os.environ["MUJOCO_GL"]`` (and ``PYOPENGL_PLATFORM``), so child
   processes inherit it without probing again, and to the set-up cache (:mod:`sim.cache`, keyed
   by the boot id, the interpreter and the GL-related environment variables), so later processes
   of the same boot skip the probe (a context that then fails to start clears that entry).

Before any of that, :func:`load_own_llvm_first` loads the installed libraries that carry their
own LLVM (Triton, which torch imports with its first optimizer): loaded after Mesa's software GL
(llvmpipe, whose libLLVM is global), Triton crashed the process (SIGSEGV) in its static initialisers.

If nothing works, :class:`sim.errors.SimgenError` says in one line which Debian packages to
install. :func:`create_context` makes a GL context of the chosen kind (current on return).
"""
from __future__ import annotations

import os
import subprocess
import sys

from ..errors import SimgenError

CANDIDATES = ("egl", "osmesa")
PACKAGES = {"egl": "libegl1 libgl1-mesa-dri", "osmesa": "libosmesa6", "glfw": "libglfw3 (and a display)"}
_INSTALL_HINT = ("install the Debian packages 'libegl1 libgl1-mesa-dri' (EGL, GPU or Mesa llvmpipe) or "
                 "'libosmesa6' (OSMesa), or set MUJOCO_GL")

_chosen: str | None = None
_probe_errors: dict[str, str] = {}

_PROBE = r"""
import os, sys
b = sys.argv[1]
os.environ["MUJOCO_GL"] = b
os.environ["PYOPENGL_PLATFORM"] = b
import mujoco
if b == "egl":
    from mujoco.egl import GLContext
elif b == "osmesa":
    from mujoco.osmesa import GLContext
else:
    from mujoco.glfw import GLContext
ctx = GLContext(16, 16)
ctx.make_current()
m = mujoco.MjModel.from_xml_string("<mujoco/>")
con = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_100)
from OpenGL import GL
r = GL.glGetString(GL.GL_RENDERER)
con.free()
ctx.free()
print("OK", (r or b"?").decode(errors="replace"))
"""


def _last_line(text: str) -> str:
    lines = [l.strip() for l in (text or "").strip().splitlines() if l.strip()]
    return lines[-1][:200] if lines else "no output"


def _spawn_probe(backend: str) -> subprocess.Popen:
    env = dict(os.environ)
    env.pop("PYOPENGL_PLATFORM", None)
    return subprocess.Popen([sys.executable, "-c", _PROBE, backend], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env, stdin=subprocess.DEVNULL)


def probe(backend: str, timeout: float = 60.0) -> tuple[bool, str]:
    """Try ``backend`` in a subprocess: (works, GL renderer string or why it failed); the
    subprocess :func:`start_probe` started for it, if any."""
    try:
        p = _early.pop(backend, None) or _spawn_probe(backend)
    except OSError as e:
        return False, str(e)
    try:
        stdout, stderr = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        p.communicate()
        return False, f"timed out after {timeout:.0f} s"
    out = stdout.strip().splitlines()
    if p.returncode == 0 and out and out[-1].startswith("OK"):
        return True, out[-1][3:].strip()
    return False, _last_line(stderr or stdout)


_early: dict[str, subprocess.Popen] = {}  # probes started ahead by start_probe, by backend


def start_probe() -> bool:
    """Start the first candidate's probe now, in the background, where :func:`gl_backend` will
    have to probe (no ``MUJOCO_GL``, no answer in the set-up cache): a first run builds its scene
    meanwhile (the probe is a separate process: ~1 CPU s on the other core), and ``gl_backend``
    takes its answer. A probe never collected is ended at exit. True if one was started."""
    if _chosen is not None or _early or os.environ.get("MUJOCO_GL", "").strip():
        return False
    if "OpenGL.platform" in sys.modules and os.environ.get("PYOPENGL_PLATFORM"):
        return False
    if _cached_probe() is not None:
        return False
    try:
        _early[CANDIDATES[0]] = _spawn_probe(CANDIDATES[0])
    except OSError:
        return False
    import atexit
    atexit.register(_end_early_probes)
    return True


def _end_early_probes() -> None:
    for p in _early.values():
        try:
            p.kill()
            p.communicate()
        except Exception:
            pass
    _early.clear()


# Native libraries that carry their own LLVM with exported symbols, as (package, path in it).
# Mesa's software GL (llvmpipe behind EGL, OSMesa) is dlopen()ed RTLD_GLOBAL and puts its
# libLLVM-NN.so into the process's global symbol scope; a library with its own LLVM that is loaded
# after that binds its LLVM symbols to Mesa's copy (another LLVM version) and crashes in its static
# initialisers: Triton, which torch imports with its first optimizer, segfaults in
# llvm::DebugCounter (torch training after rendering in one process). Loaded before Mesa with
# RTLD_NOW | RTLD_LOCAL it binds to itself, and Python's later import reuses that handle.
_OWN_LLVM = (("triton", ("_C", "libtriton.so")),)
_own_llvm_done = False


def _llvm_loaded() -> bool:
    """Whether a shared libLLVM (Mesa's) is already mapped into this process."""
    try:
        with open("/proc/self/maps") as f:
            return any("/libLLVM" in line for line in f)
    except OSError:
        return False


def load_own_llvm_first() -> list[str]:
    """Load the libraries of ``_OWN_LLVM`` that are installed, before Mesa can be (once per
    process; nothing when a libLLVM is already loaded: too late). Returns the paths loaded."""
    global _own_llvm_done
    if _own_llvm_done or not sys.platform.startswith("linux"):
        return []
    _own_llvm_done = True
    import ctypes
    import importlib.util

    paths = []
    for pkg, rel in _OWN_LLVM:
        try:
            spec = importlib.util.find_spec(pkg)  # finds, does not import
        except (ImportError, ValueError):
            continue
        roots = list(spec.submodule_search_locations or []) if spec else []
        paths += [p for p in (os.path.join(r, *rel) for r in roots[:1]) if os.path.isfile(p)]
    if not paths or _llvm_loaded():
        return []
    loaded = []
    for path in paths:
        try:
            ctypes.CDLL(path, mode=os.RTLD_NOW | os.RTLD_LOCAL)
            loaded.append(path)
        except OSError:
            pass
    return loaded


def gl_backend() -> str:
    """The GL backend for MuJoCo in this process (decided on the first call; see the module doc)."""
    global _chosen
    if _chosen is not None:
        return _chosen
    load_own_llvm_first()  # before mujoco / PyOpenGL can load Mesa (see _OWN_LLVM)
    user = os.environ.get("MUJOCO_GL", "").strip().lower()
    if user:
        if user not in ("egl", "osmesa", "glfw"):
            raise SimgenError(f"MUJOCO_GL={user!r} is not a headless backend simgen can use "
                              "(expected egl, osmesa or glfw)")
        _chosen = user
        return user
    if "OpenGL.platform" in sys.modules and os.environ.get("PYOPENGL_PLATFORM"):
        # PyOpenGL is already bound to a platform in this process: it decides.
        plat = os.environ["PYOPENGL_PLATFORM"].strip().lower()
        if plat in ("egl", "osmesa"):
            _chosen = plat
            os.environ["MUJOCO_GL"] = plat
            return plat
    global _from_cache, _renderer
    hit = _cached_probe()
    if hit is not None and hit[0] in CANDIDATES:
        (_chosen, _renderer), _from_cache = hit, True
        os.environ["MUJOCO_GL"] = _chosen
        os.environ.setdefault("PYOPENGL_PLATFORM", _chosen)
        return _chosen
    for b in CANDIDATES:
        ok, why = probe(b)
        if ok:
            _chosen, _renderer = b, why
            os.environ["MUJOCO_GL"] = b
            os.environ.setdefault("PYOPENGL_PLATFORM", b)
            _store_probe((b, why))
            return b
        _probe_errors[b] = why
    tried = "; ".join(f"{b}: {w}" for b, w in _probe_errors.items())
    raise SimgenError(f"no working headless OpenGL backend for MuJoCo rendering (tried {tried}); {_INSTALL_HINT}")


_from_cache = False
_renderer: str | None = None  # GL_RENDERER the probe saw (same machine, boot and environment)
_PROBE_ENV = ("DISPLAY", "WAYLAND_DISPLAY", "EGL_PLATFORM", "MUJOCO_EGL_DEVICE_ID", "CUDA_VISIBLE_DEVICES",
              "NVIDIA_VISIBLE_DEVICES", "LD_LIBRARY_PATH", "__EGL_VENDOR_LIBRARY_FILENAMES", "LIBGL_ALWAYS_SOFTWARE")


def _probe_key() -> dict:
    """What the probe's answer depends on: this boot, the interpreter and the GL-related variables."""
    try:
        with open("/proc/sys/kernel/random/boot_id") as f:
            boot = f.read().strip()
    except OSError:
        boot = ""
    return {"boot": boot, "python": os.path.realpath(sys.executable), "candidates": list(CANDIDATES),
            "env": {k: os.environ.get(k) for k in _PROBE_ENV}}


def _cached_probe() -> tuple[str, str] | None:
    """(backend, GL renderer string) a probe found earlier in this boot (sim.cache), or None."""
    from .. import cache

    hit = cache.load("gl", "probe", _probe_key())
    ok = isinstance(hit, tuple) and len(hit) == 2 and all(isinstance(x, str) for x in hit)
    return hit if ok else None


def _store_probe(value: tuple[str, str] | None) -> None:
    from .. import cache

    cache.store("gl", "probe", _probe_key(), value, cache.dist_files(("mujoco", "PyOpenGL")))


def _context_class(backend: str):
    if backend == "egl":
        os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
        from mujoco.osmesa import GLContext
    else:
        from mujoco.glfw import GLContext
    return GLContext


def create_context(width: int, height: int):
    """A MuJoCo GL context (``mujoco.egl/osmesa/glfw.GLContext``) of the chosen backend, made current."""
    backend = gl_backend()
    try:
        cls = _context_class(backend)
        ctx = cls(int(width), int(height))
        ctx.make_current()
    except SimgenError:
        raise
    except Exception as e:  # ImportError, RuntimeError, OpenGL errors: one line for the user
        if _from_cache:  # the cached probe no longer holds: the next process probes again
            _store_probe(None)
        msg = str(e).strip().splitlines()[0][:200] if str(e).strip() else type(e).__name__
        raise SimgenError(f"cannot create an OpenGL context with MUJOCO_GL={backend} ({msg}); "
                          f"install the Debian packages '{PACKAGES.get(backend, '?')}', or {_INSTALL_HINT.split(', or ')[-1]}") from None
    return ctx


# idle GL contexts of closed renderers, per (backend, width, height), main thread only: a fresh
# context makes the next MjrContext pay its driver set-up again (llvmpipe: ~0.15 CPU s of ~0.33)
_IDLE: dict[tuple, list] = {}
_IDLE_MAX = 2


def _reusable() -> bool:
    import threading
    return threading.current_thread() is threading.main_thread()


def acquire_context(width: int, height: int):
    """:func:`create_context`, or an idle context of the same backend and size that a closed
    renderer handed back with :func:`release_context` (made current either way)."""
    if _reusable():
        idle = _IDLE.get((gl_backend(), int(width), int(height)))
        while idle:
            ctx = idle.pop()
            try:
                ctx.make_current()
                return ctx
            except Exception:
                try:
                    ctx.free()
                except Exception:
                    pass
    return create_context(width, height)


def release_context(ctx, width: int, height: int) -> None:
    """Keep ``ctx`` (no render context of its own left in it) for :func:`acquire_context`, or free
    it: off the main thread, or beyond a few idle ones."""
    if _reusable():
        idle = _IDLE.setdefault((gl_backend(), int(width), int(height)), [])
        if len(idle) < _IDLE_MAX:
            idle.append(ctx)
            return
    ctx.free()


def free_idle_contexts() -> None:
    """Free every idle context (at exit, before the GL display goes)."""
    for idle in list(_IDLE.values()):
        while idle:
            try:
                idle.pop().free()
            except Exception:
                pass


def renderer_string() -> str:
    """GL_RENDERER of the current context (e.g. 'llvmpipe (LLVM 15.0.6, 256 bits)' or an NVIDIA GPU).
    When this process probed (or read the probe from the cache) it is the probe's answer: the same
    backend, machine and environment; this spares importing PyOpenGL's GL module (~0.5 s)."""
    if _renderer:
        return _renderer
    try:
        from OpenGL import GL
        r = GL.glGetString(GL.GL_RENDERER)
        return (r or b"?").decode(errors="replace")
    except Exception:
        return "?"
