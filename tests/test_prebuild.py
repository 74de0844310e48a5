"""sim.prebuild: a first run's scene built in a forked child is the scene built in process (its
pickle, byte for byte), a failed child leaves load_scene to build it, the fork is refused where it
is unsafe or useless, and a cold `simgen generate` with it writes the bytes of the serial set-up."""
from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _py(code: str, env: dict, timeout: float = 120) -> dict:
    """Run ``code`` in a fresh interpreter (one thread, nothing imported: a CLI process's state);
    its last stdout line is JSON."""
    e = {k: v for k, v in os.environ.items() if k not in ("SIMGEN_NO_CACHE", "SIMGEN_CACHE", "SIMGEN_SETUP")}
    e.update(env)
    e["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in e.get("PYTHONPATH", "").split(os.pathsep) if p])
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=e, timeout=timeout, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


_BUILD = r"""
import hashlib, json, os, pickle, sys
import sim.prebuild as P, sim.registry as R
from sim import cache
name, seed = sys.argv[1], int(sys.argv[2])
entry = cache.entry_path("scene", name, {"scene": name, "seed": seed})
started = R.start_prebuild(name, seed)
pending = P.pending(name, seed)
again = R.start_prebuild(name, seed)                 # one child per scene
child_ok = P.wait(name, seed)               # (what load_scene does first)
stored = entry.is_file()
s = R.load_scene(name, seed)
os.environ["SIMGEN_NO_CACHE"] = "1"
fresh = R.load_scene(name, seed)            # built in this process
same = pickle.dumps(s, protocol=5) == pickle.dumps(fresh, protocol=5)
del os.environ["SIMGEN_NO_CACHE"]
print(json.dumps({"started": started, "pending": pending, "again": again, "child_ok": child_ok,
                  "stored": stored, "same": same, "refused_when_stored": not R.start_prebuild(name, seed),
                  "mods": [m for m in ("warp", "mujoco", "trimesh") if m in sys.modules]}))
"""


def test_forked_build_is_the_in_process_build(tmp_path):
    out = _py(_BUILD.replace("sys.argv[1], int(sys.argv[2])", "'town', 5"), {"SIMGEN_CACHE": str(tmp_path / "c")})
    assert out == {"started": True, "pending": True, "again": False, "child_ok": True, "stored": True,
                   "same": True, "refused_when_stored": True, "mods": []}


def test_failed_child_leaves_the_build_to_load_scene(tmp_path):
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("x")  # the cache folder cannot be made: the child cannot store its scene
    out = _py(_BUILD.replace("sys.argv[1], int(sys.argv[2])", "'yard', 1"), {"SIMGEN_CACHE": str(blocker)})
    assert out["started"] and out["child_ok"] is False and not out["stored"] and out["same"]


def test_fork_refused_where_unsafe_or_useless(tmp_path):
    code = r"""
import json, os, sys, threading, types
import sim.prebuild as P, sim.registry as R
r = {}
r["path"] = R.start_prebuild("scenes/yard.yaml", 0)
r["unknown"] = R.start_prebuild("no-such-scene", 0)
r["seed_type"] = R.start_prebuild("yard", "0")
os.environ["SIMGEN_NO_CACHE"] = "1"; r["no_cache"] = R.start_prebuild("yard", 0); del os.environ["SIMGEN_NO_CACHE"]
ev = threading.Event(); t = threading.Thread(target=ev.wait); t.start()
r["thread"] = R.start_prebuild("yard", 0); ev.set(); t.join()
sys.modules["warp"] = types.ModuleType("warp"); r["warp"] = R.start_prebuild("yard", 0); del sys.modules["warp"]
from sim.registry import register_scene
import sim
@register_scene("user-scene-x")
def user(seed):
    return sim.load_scene("yard", seed)
r["user"] = R.start_prebuild("user-scene-x", 0)
r["ok"] = R.start_prebuild("yard", 0); P.wait("yard", 0)
print(json.dumps(r))
"""
    out = _py(code, {"SIMGEN_CACHE": str(tmp_path / "c")})
    assert out == {"path": False, "unknown": False, "seed_type": False, "no_cache": False, "thread": False,
                   "warp": False, "user": False, "ok": True}


_CLI = r"""
import json, sys, time
import sim.prebuild as P
import sim.generation.inputs as I
forks = []
_start = P.start
P.start = lambda *a, **k: forks.append(_start(*a, **k)) or forks[-1]
import sim.cli
try:
    sim.cli.main(sys.argv[1:])
except SystemExit as e:
    assert not e.code, e.code
print(json.dumps({"forks": forks, "pending": dict((k[0], v) for k, v in P._PENDING.items())}))
"""


def _tree_hash(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(q for q in root.rglob("*") if q.is_file()):
        h.update(str(p.relative_to(root)).encode() + b"\0" + hashlib.sha256(p.read_bytes()).digest())
    return h.hexdigest()


@pytest.mark.needs_embree
@pytest.mark.parametrize("command", ["generate", "generate-placerec"])
def test_cold_generate_with_forked_build_writes_the_serial_bytes(tmp_path, gl_ok, command):
    hashes = {}
    for mode in ("serial", "concurrent"):
        out = tmp_path / mode
        args = [command, "--scene", "yard", "--frames", "1", "--seed", "2", "--quiet", "--out", str(out)]
        code = _CLI.replace("sys.argv[1:]", repr(args))
        res = _py(code, {"SIMGEN_CACHE": str(tmp_path / f"cache-{mode}"), "SIMGEN_SETUP": mode})
        assert res["forks"] == ([] if mode == "serial" else [True]) and res["pending"] == {}
        hashes[mode] = _tree_hash(out)
    assert hashes["serial"] == hashes["concurrent"]


def test_background_store_is_a_snapshot_written_before_exit(tmp_path, monkeypatch, capfd):
    from sim import cache

    monkeypatch.setenv("SIMGEN_CACHE", str(tmp_path / "c"))
    monkeypatch.delenv("SIMGEN_NO_CACHE", raising=False)
    obj = {"a": list(range(100000))}
    p = cache.store("test", "bg", {"k": 1}, obj, [Path(__file__)], background=True)
    obj["a"].append(-1)  # after the store: not in the entry
    assert cache.load("test", "bg", {"k": 1}) == {"a": list(range(100000))}  # load waits for the writer
    cache.flush()
    assert p.is_file() and not cache._WRITERS
    # a write that cannot happen leaves no entry and prints nothing (no thread traceback)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    monkeypatch.setenv("SIMGEN_CACHE", str(blocker))
    cache.store("test", "bg", {"k": 2}, obj, background=True)
    cache.flush()
    assert cache.load("test", "bg", {"k": 2}) is None
    assert capfd.readouterr().err == ""
    # a process that exits right after a background store still leaves the whole entry
    code = ("import sys; from sim import cache\n"
            "cache.store('test', 'exit', {'k': 3}, b'x' * 50_000_000, background=True)\n")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT,
                   env={**os.environ, "SIMGEN_CACHE": str(tmp_path / "c")})
    assert cache.load("test", "exit", {"k": 3}) is None  # (other env: SIMGEN_CACHE is the blocker here)
    monkeypatch.setenv("SIMGEN_CACHE", str(tmp_path / "c"))
    assert cache.load("test", "exit", {"k": 3}) == b"x" * 50_000_000
