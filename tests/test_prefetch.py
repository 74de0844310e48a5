"""The next randomized scene's set-up on a background thread (sim.generation.prefetch, issue 15
speed) and the image effects on another (sim.generation.frames._effects_pool): the same bytes as
the serial set-up, frame k alone equals frame k of a prefetched run, the work really runs off the
main thread, and a set-up error comes where the serial run raises it. Uses test_randomize's
mini-town scenario run (2 Ray workers: test_distributed_generate)."""
import json
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_dataset import make_town, tree_bytes  # noqa: E402
from _gen_spies import check_frame_alone, record_chunks, record_sample_threads  # noqa: E402
from test_randomize import GEN_RIG, GEN_SCENARIO, RULES, _gen  # noqa: E402

import sim.generation.prefetch as P  # noqa: E402

FRAMES = 6  # 3 iterations of 2 frames: 2 prefetched scenes


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """(serial run, prefetched run, the threads that compiled MuJoCo models in the prefetched run,
    setup_off_main calls per mode, the threads that ran the image effects and sampled each frame's
    pose in the prefetched run)."""
    import sim.backends.mujoco_render.mjcf as mjcf

    mp = pytest.MonkeyPatch()
    calls = {"serial": 0, "concurrent": 0}
    threads: list[str] = []
    real_setup, real_compile = P.setup_off_main, mjcf._cached_compile
    mode = {"now": None}

    def counting_setup(*a):
        calls[mode["now"]] += 1
        return real_setup(*a)

    def noting_compile(*a):
        if mode["now"] == "concurrent":
            threads.append(threading.current_thread().name)
        return real_compile(*a)

    import sim.randomize.frames as RF

    real_fx = RF._effects
    fx_threads: list[str] = []

    def noting_effects(*a):
        if mode["now"] == "concurrent":
            fx_threads.append(threading.current_thread().name)
        return real_fx(*a)

    mp.setattr(RF, "_effects", noting_effects)
    pose_threads = record_sample_threads(mp, when=lambda: mode["now"] == "concurrent")
    mp.setattr(P, "setup_off_main", counting_setup)
    mp.setattr(mjcf, "_cached_compile", noting_compile)
    out = {}
    mp.setenv("SIMGEN_SETUP_WORKER", "thread")  # the set-up thread alone (the worker process: test_setup_fork)
    try:
        for m in ("serial", "concurrent"):
            mode["now"] = m
            mp.setenv("SIMGEN_SETUP", m)
            out[m] = _gen(tmp_path_factory.mktemp("pf") / m, frames=FRAMES)
    finally:
        mp.undo()
    return out["serial"], out["concurrent"], threads, calls, fx_threads, pose_threads


def test_prefetched_setup_writes_the_serial_bytes(runs):
    serial, conc, threads, calls, fx_threads, pose_threads = runs
    # the later iterations' poses (one chunk each) sampled with their set-up, off the main thread
    assert pose_threads == {0: "MainThread", 1: "MainThread", **{f: "simgen-prefetch_0" for f in range(2, FRAMES)}}
    assert fx_threads == ["simgen-effects_0"] * FRAMES  # each frame's effects beside the next render
    assert calls == {"serial": 0, "concurrent": 2}  # iterations 1 and 2 were set up ahead, never in a serial run
    assert threads[0] == "MainThread" and threads[1:] == ["simgen-prefetch_0"] * 2  # the models: off the main thread
    assert tree_bytes(conc) == tree_bytes(serial)
    recs = [json.loads(l) for l in Path(conc, "frames.jsonl").read_text().splitlines()]
    trees = [r["draws"]["trees"] for r in recs]
    assert trees[0] == trees[1] != trees[2] == trees[3] != trees[4] == trees[5]  # three randomized scenes


def test_frame_alone_equals_frame_of_a_prefetched_run(runs):
    import copy

    from sim.capture.rig import rig_from_dict
    from sim.generate import _plan_generate

    conc = runs[1]
    plan = _plan_generate(make_town(), "random", rig_from_dict(GEN_RIG), FRAMES, 2, scene_seed=0, rules=RULES,
                          route=None, vehicle=None, capture=None, laps=1.0, motion_distortion=False,
                          distortion_groups=64, appearance=None, backend="embree", batch=2,
                          scenario=copy.deepcopy(GEN_SCENARIO))
    check_frame_alone(plan, conc, 5, ("draws", "pose"))  # the last iteration's second frame: a prefetched scene in the run


def test_precompiled_model_is_the_one_compile_scene_makes():
    import sim.backends.mujoco_render.mjcf as mjcf
    from sim.randomize.frames import with_layers
    from sim.randomize.scenario import ScenarioRun, load_scenario

    sc = load_scenario(GEN_SCENARIO)
    run = ScenarioRun(sc, 2)
    base = with_layers(sc, make_town())
    a = run.derive(base, None, (0, 1, 0), {}, {})[0]
    b = run.derive(base, None, (0, 1, 0), {}, {})[0]  # the same scene again, another object
    mjcf.precompile_scene(a)
    pre = mjcf._CACHE[a][256]
    assert mjcf.compile_scene(a) is pre  # served, not compiled again
    ref = mjcf.compile_scene(b)
    assert ref is not pre and ref.fingerprint == pre.fingerprint
    arrays = [n for n in dir(ref.model) if not n.startswith("_") and isinstance(getattr(ref.model, n), np.ndarray)]
    assert len(arrays) > 50
    for name in arrays:
        assert np.array_equal(getattr(pre.model, name), getattr(ref.model, name)), name
    assert np.array_equal(pre.geom_instance, ref.geom_instance) and np.array_equal(pre.geom_layer, ref.geom_layer)


def test_a_prefetched_setup_error_is_raised_where_the_serial_run_raises_it(tmp_path, monkeypatch):
    from sim.randomize.frames import ContextDR

    real = ContextDR.prepare

    def failing(self, ctx):
        if self.iteration == 1 and not self.derived:
            raise RuntimeError("iteration 1 cannot be set up")
        return real(self, ctx)

    monkeypatch.setattr(ContextDR, "prepare", failing)
    made = record_chunks(monkeypatch)
    for m in ("serial", "concurrent"):
        made.clear()
        monkeypatch.setenv("SIMGEN_SETUP", m)
        with pytest.raises(RuntimeError, match="iteration 1 cannot be set up"):
            _gen(tmp_path / m, frames=4)
        assert made == [[0, 1]], m  # iteration 0's frames made, iteration 1's set-up raised


def test_policy_concurrent_serial_and_auto_by_cpu_count(monkeypatch):
    import os

    from sim import cpuload
    from sim.generation.plan import Plan

    def plan():
        return Plan(header={}, jobs=[], seed=0, backend="embree", batch=1, sampler_for=None, motion=None,
                    finish=lambda records: {})

    monkeypatch.setattr(cpuload, "other_load", lambda: 0.0)  # an idle machine
    for cpus, mode, want in ((2, "concurrent", True), (2, "serial", False), (2, "auto", True),  # 2 idle vCPUs: on
                             (1, "auto", False), (8, "auto", True), (8, "serial", False)):
        monkeypatch.setattr(os, "sched_getaffinity", lambda pid, n=cpus: set(range(n)))
        monkeypatch.setenv("SIMGEN_SETUP", mode)
        p = plan()
        assert p.concurrent() is want, (cpus, mode)
        monkeypatch.setenv("SIMGEN_SETUP", "serial" if want else "concurrent")
        assert p.concurrent() is want  # decided once per run
    monkeypatch.setattr(cpuload, "other_load", lambda: 6.5)  # 8 CPUs, none idle
    monkeypatch.setenv("SIMGEN_SETUP", "auto")
    assert plan().concurrent() is False
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    monkeypatch.setattr(cpuload, "other_load", lambda: 0.6)  # 2 CPUs, none idle
    assert plan().concurrent() is False
