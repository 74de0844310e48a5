"""The next randomized scene's set-up in a forked worker process (sim.generation.setup_fork, issue 15
speed): the same bytes as the serial set-up, with and without the set-up thread beside it; the
work really came from the child and its result was taken up on the main thread; frame k alone
equals frame k of a forked run; an error of the child is raised where the serial run raises it;
a crashed child only costs its work; no child outlives the run or its parent. Uses
test_randomize's mini-town scenario run (3 iterations of 2 frames: 2 forked set-ups)."""
import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_dataset import make_town, tree_bytes  # noqa: E402
from _gen_spies import check_frame_alone, record_chunks  # noqa: E402
from test_randomize import GEN_RIG, GEN_SCENARIO, RULES, _gen  # noqa: E402

import sim.generation.setup_fork as SF  # noqa: E402

pytestmark = pytest.mark.skipif(not SF.forkable(), reason="needs Linux fork + memfd")
FRAMES = 6


def _forked(mp, thread: bool = False):
    """Set-up forced concurrent: the worker process, with (``thread``) or without the set-up thread."""
    from sim.generation.plan import Plan

    mp.setenv("SIMGEN_SETUP", "concurrent")
    mp.setenv("SIMGEN_SETUP_WORKER", "process")  # opt-in
    if not thread:
        mp.setattr(Plan, "concurrent", lambda self: False)


def _spy(mp):
    """Parent-side counts: derivations and model compiles run in this process, children
    spawned and collected (a child's own calls happen in its copy of the process: not counted)."""
    import sim.backends.mujoco_render.mjcf as mjcf
    import sim.generation.prefetch as P
    from sim.randomize.scenario import ScenarioRun

    seen = {"derive": [], "compile": 0, "spawned": [], "collected": [], "threads": set(), "thread_setups": []}
    real_setup = P.setup_off_main

    def setup(ctx, *a):
        seen["thread_setups"].append((ctx.index, threading.current_thread().name))
        return real_setup(ctx, *a)

    mp.setattr(P, "setup_off_main", setup)
    real_derive, real_compile = ScenarioRun.derive, mjcf._cached_compile
    real_spawn, real_collect = SF.spawn, SF.Child.collect

    def derive(self, scene, rig, where, env, record):
        seen["derive"].append(where[1])
        return real_derive(self, scene, rig, where, env, record)

    def compile_(*a):
        seen["compile"] += 1
        return real_compile(*a)

    def spawn(ctx, **kw):
        kid = real_spawn(ctx, **kw)
        seen["spawned"].append((ctx.index, None if kid is None else kid.pid))
        return kid

    def collect(self):
        ok = real_collect(self)
        seen["collected"].append((self.ctx.index, ok))
        seen["threads"].add(threading.current_thread().name)
        return ok

    mp.setattr(ScenarioRun, "derive", derive)
    mp.setattr(mjcf, "_cached_compile", compile_)
    mp.setattr(SF, "spawn", spawn)
    mp.setattr(SF.Child, "collect", collect)
    return seen


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """(serial run, {"forked": worker process alone, "forked+thread": with the set-up thread}:
    (run, parent-side counts))."""
    mp = pytest.MonkeyPatch()
    out = {}
    try:
        mp.setenv("SIMGEN_SETUP", "serial")
        serial = _gen(tmp_path_factory.mktemp("sf") / "serial", frames=FRAMES)
        for name in ("forked", "forked+thread"):
            with mp.context() as m:
                _forked(m, thread=name.endswith("thread"))
                seen = _spy(m)
                out[name] = (_gen(tmp_path_factory.mktemp("sf") / name.replace("+", "_"), frames=FRAMES), seen)
    finally:
        mp.undo()
    return serial, out


@pytest.mark.parametrize("name", ["forked", "forked+thread"])
def test_forked_setup_writes_the_serial_bytes(runs, name):
    serial, out = runs
    forked, seen = out[name]
    assert [i for i, pid in seen["spawned"]] == [1, 2] and all(pid for _, pid in seen["spawned"])
    assert seen["collected"] == [(1, True), (2, True)]  # both results taken up ...
    assert seen["threads"] == {"MainThread"}  # ... on the main thread
    assert seen["derive"] == [0]  # iterations 1 and 2 were derived in the children only ...
    assert seen["compile"] == 1  # ... and their models compiled there (iteration 0's here)
    if name == "forked+thread":  # the rest of their set-up (caster, first poses) on the set-up thread
        assert seen["thread_setups"] == [(1, "simgen-prefetch_0"), (2, "simgen-prefetch_0")]
    else:
        assert seen["thread_setups"] == []
    for _, pid in seen["spawned"]:  # every child reaped
        with pytest.raises(ChildProcessError):
            os.waitpid(pid, os.WNOHANG)
    assert tree_bytes(forked) == tree_bytes(serial)
    recs = [json.loads(l) for l in Path(forked, "frames.jsonl").read_text().splitlines()]
    trees = [r["draws"]["trees"] for r in recs]
    assert trees[0] == trees[1] != trees[2] == trees[3] != trees[4] == trees[5]  # three randomized scenes


def test_frame_alone_equals_frame_of_a_forked_run(runs):
    import copy

    from sim.capture.rig import rig_from_dict
    from sim.generate import _plan_generate

    forked = runs[1]["forked"][0]
    plan = _plan_generate(make_town(), "random", rig_from_dict(GEN_RIG), FRAMES, 2, scene_seed=0, rules=RULES,
                          route=None, vehicle=None, capture=None, laps=1.0, motion_distortion=False,
                          distortion_groups=64, appearance=None, backend="embree", batch=2,
                          scenario=copy.deepcopy(GEN_SCENARIO))
    check_frame_alone(plan, forked, 5, ("draws", "pose"))  # the last iteration's second frame: a forked set-up in the run


def test_a_child_error_is_raised_where_the_serial_run_raises_it(tmp_path, monkeypatch):
    from sim.randomize.frames import ContextDR

    real = ContextDR.prepare

    def failing(self, ctx):  # (the forked child runs this too: it fails there first)
        if self.iteration == 1 and not self.derived:
            raise RuntimeError("iteration 1 cannot be set up")
        return real(self, ctx)

    monkeypatch.setattr(ContextDR, "prepare", failing)
    made = record_chunks(monkeypatch)
    for m in ("serial", "forked", "forked+thread"):
        made.clear()
        with monkeypatch.context() as mp:
            if m == "serial":
                mp.setenv("SIMGEN_SETUP", "serial")
            else:
                _forked(mp, thread=m.endswith("thread"))
                seen = _spy(mp)
            with pytest.raises(RuntimeError, match="iteration 1 cannot be set up"):
                _gen(tmp_path / m.replace("+", "_"), frames=4)
        assert made == [[0, 1]], m  # iteration 0's frames made, iteration 1's set-up raised
        if m != "serial":
            assert seen["collected"] == [(1, False)], m  # the child failed; this process raised the error


def test_a_crashed_child_costs_only_its_work(runs, tmp_path, monkeypatch):
    serial = runs[0]
    _forked(monkeypatch)
    seen = _spy(monkeypatch)
    monkeypatch.setattr(SF, "_TEST_HOOK", lambda ctx: os.kill(os.getpid(), signal.SIGKILL))
    out = _gen(tmp_path / "crashed", frames=FRAMES)
    assert seen["collected"] == [(1, False), (2, False)]
    assert seen["derive"] == [0, 1, 2]  # set up here instead, as in the serial run
    assert tree_bytes(out) == tree_bytes(serial)


def test_a_child_not_needed_is_killed_when_the_run_fails(tmp_path, monkeypatch):
    import sim.randomize.frames as RF

    _forked(monkeypatch, thread=True)
    seen = _spy(monkeypatch)
    monkeypatch.setattr(SF, "_TEST_HOOK", lambda ctx: time.sleep(60))  # a child that would run for a minute
    real = RF.cast_chunk

    def failing(ctx, jobs, *a, **k):
        if jobs[0].frame == 0:
            raise RuntimeError("frame 0 failed")
        return real(ctx, jobs, *a, **k)

    monkeypatch.setattr(RF, "cast_chunk", failing)
    t = time.perf_counter()
    with pytest.raises(RuntimeError, match="frame 0 failed"):  # after iteration 1's child was forked
        _gen(tmp_path / "failed", frames=4)
    assert time.perf_counter() - t < 30  # nobody waited for the sleeping child
    (_, pid), = seen["spawned"]
    with pytest.raises(ChildProcessError):  # killed and reaped by the run
        os.waitpid(pid, os.WNOHANG)
    assert not Path(f"/proc/{pid}").exists() or _state(pid) in ("Z", "X")


def _state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return "X"


def test_the_child_dies_with_its_parent(tmp_path):
    """A generating process killed (SIGKILL: no clean-up runs) while its child sets up the next
    iteration: the child is killed too (PR_SET_PDEATHSIG), not left running."""
    pidfile = tmp_path / "child.pid"
    script = textwrap.dedent(f"""
        import os, sys, time
        sys.path.insert(0, {str(Path(__file__).resolve().parent)!r})
        os.environ["SIMGEN_SETUP"] = "concurrent"
        os.environ["SIMGEN_SETUP_WORKER"] = "process"
        from test_randomize import _gen
        import sim.generation.setup_fork as SF

        def hook(ctx):
            with open({str(pidfile)!r} + ".tmp", "w") as f:
                f.write(str(os.getpid()))
            os.rename({str(pidfile)!r} + ".tmp", {str(pidfile)!r})
            time.sleep(120)

        SF._TEST_HOOK = hook
        _gen({str(tmp_path / "out")!r}, frames=4)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        t = time.monotonic()
        while not pidfile.exists():
            assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
            assert time.monotonic() - t < 120, "no child started"
            time.sleep(0.1)
        pid = int(pidfile.read_text())
        assert _state(pid) not in ("Z", "X")  # the child is running (sleeping in its hook)
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
        t = time.monotonic()
        while Path(f"/proc/{pid}").exists() and _state(pid) not in ("Z", "X"):
            assert time.monotonic() - t < 10, f"child {pid} outlived its parent"
            time.sleep(0.05)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_policy(monkeypatch):
    """The worker is opt-in (SIMGEN_SETUP_WORKER=process); then concurrent forces it, serial
    never, auto with 4 usable CPUs and one idle (on 2 vCPUs the set-up thread alone, which auto
    uses there, did better); SIMGEN_SETUP_WORKER=thread leaves it all to the thread."""
    from sim import cpuload
    from sim.errors import ConfigError
    from sim.generation.plan import Plan

    def plan():
        return Plan(header={}, jobs=[], seed=0, backend="embree", batch=1, sampler_for=None, motion=None,
                    finish=lambda records: {})

    monkeypatch.delenv("SIMGEN_SETUP_WORKER", raising=False)  # default: the thread, never the worker
    monkeypatch.setenv("SIMGEN_SETUP", "concurrent")
    assert plan().forked_setup() is False and plan().concurrent() is True
    monkeypatch.setenv("SIMGEN_SETUP_WORKER", "process")
    for cpus, load, mode, want in ((2, 0.0, "auto", False), (8, 0.3, "auto", True), (8, 7.6, "auto", False),
                                   (2, 4.0, "concurrent", True), (8, 0.0, "serial", False)):
        monkeypatch.setattr(os, "sched_getaffinity", lambda pid, n=cpus: set(range(n)))
        monkeypatch.setattr(cpuload, "other_load", lambda v=load: max(0.0, v - 1.0))
        monkeypatch.setenv("SIMGEN_SETUP", mode)
        p = plan()
        assert p.forked_setup() is want, (cpus, load, mode)
        assert p.concurrent() is (want or (cpus, load, mode) == (2, 0.0, "auto"))  # the thread: 2 CPUs do
        monkeypatch.setenv("SIMGEN_SETUP", "serial" if want else "concurrent")
        assert p.forked_setup() is want  # decided once per run
    monkeypatch.setenv("SIMGEN_SETUP", "concurrent")
    monkeypatch.setenv("SIMGEN_SETUP_WORKER", "thread")
    assert plan().forked_setup() is False and plan().concurrent() is True
    monkeypatch.setenv("SIMGEN_SETUP_WORKER", "fork")
    with pytest.raises(ConfigError, match="SIMGEN_SETUP_WORKER.*expected process or thread, got 'fork'"):
        plan().forked_setup()
