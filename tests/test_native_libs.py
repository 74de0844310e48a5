"""Native libraries in one process: rendering (Mesa's software GL) and then training (torch, Triton).

Mesa's llvmpipe (behind EGL and OSMesa) is loaded RTLD_GLOBAL with its libLLVM; Triton (imported
by torch with the first optimizer) carries another LLVM whose static initialisers crashed (SIGSEGV
in llvm::DebugCounter) when Mesa's copy was already global: ``pytest tests/test_dataset.py
tests/test_placerec_mix.py`` segfaulted. :func:`sim.backends.gl.load_own_llvm_first` loads
Triton's library before Mesa can be. These run the crashing sequence in a fresh interpreter.
"""
import importlib.util
import signal
import subprocess
import sys

import pytest

_SEQUENCE = r"""
import sys
from sim.backends import gl
if sys.argv[1] == "without-preload":
    gl.load_own_llvm_first = lambda: []
ctx = gl.create_context(16, 16)
import mujoco
m = mujoco.MjModel.from_xml_string("<mujoco/>")
con = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_100)
con.free()
if sys.argv[1] == "without-preload":  # the crash in short: Triton's library after Mesa's
    import triton
else:
    import torch
    torch.optim.Adam([torch.zeros(1, requires_grad=True)])  # imports torch._dynamo, which imports triton
print("OK", "triton" in sys.modules, flush=True)
ctx.free()
"""


def _run(mode: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", _SEQUENCE, mode], capture_output=True, text=True, timeout=120,
                          stdin=subprocess.DEVNULL)


def test_torch_optimizer_after_a_gl_context_in_one_process(gl_ok):
    """A GL context, then torch's first optimizer (Triton's LLVM) in the same process: no crash."""
    pytest.importorskip("torch")
    r = _run("with-preload")
    assert r.returncode == 0, f"rc {r.returncode}: {r.stderr[-2000:]}"
    has_triton = importlib.util.find_spec("triton") is not None
    assert r.stdout.split() == ["OK", str(has_triton)], r.stdout


def test_the_sequence_crashes_without_the_preload(gl_ok):
    """The control: without the preload the same sequence dies of SIGSEGV where Mesa's renderer
    is llvmpipe and Triton is installed (so the test above exercises the crash)."""
    pytest.importorskip("torch")
    if importlib.util.find_spec("triton") is None:
        pytest.skip("triton is not installed: nothing carries a second LLVM")
    from sim.backends import gl

    if "llvmpipe" not in gl.renderer_string():
        pytest.skip(f"the GL renderer is {gl.renderer_string()!r}, not Mesa's llvmpipe")
    r = _run("without-preload")
    assert r.returncode == -signal.SIGSEGV, (r.returncode, r.stdout, r.stderr[-500:])
