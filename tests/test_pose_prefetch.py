"""Random mode's poses sampled one chunk ahead on a background thread (sim.generation.pose_prefetch,
issue 17 item 6): the same bytes as sampling on the main thread (also with SIMGEN_SETUP=serial),
the poses really are sampled off the main thread, frame k alone equals frame k of the run, and a
failing sample is raised where the serial run raises it."""
import json
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _gen_spies import check_frame_alone, record_chunks, record_sample_threads  # noqa: E402
from test_dataset import RIG, make_town, tree_bytes  # noqa: E402

from sim.capture.rules import CaptureRulesError, PoseSampler  # noqa: E402
from sim.errors import ConfigError  # noqa: E402

FRAMES, BATCH, SEED = 7, 2, 4  # chunks [0,1] [2,3] [4,5] [6]: three sampled ahead
RULES = {"region": {"x": [-30, 30], "y": [-30, 30]}, "height_min": 1.0, "height_max": 2.5, "clearance_min": 1.0,
         "pitch_deg": [-5, 15], "max_sky_fraction": 0.5, "min_distinct_layers": 2}


def _gen(out: Path, scene=None):
    from sim.capture.rig import rig_from_dict
    from sim.generate import generate

    return generate(scene or make_town(), "random", rig_from_dict(RIG), frames=FRAMES, out=out, seed=SEED,
                    rules=RULES, progress=False, backend="embree", batch=BATCH, frame_format="compact")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """{variant: (dataset folder, {frame: thread that sampled it})} for prefetch off / on /
    on with SIMGEN_SETUP=serial."""
    mp = pytest.MonkeyPatch()
    seen = record_sample_threads(mp)
    scene = make_town()
    out = {}
    try:
        for name, env in (("off", {"SIMGEN_POSE_PREFETCH": "off"}), ("on", {"SIMGEN_POSE_PREFETCH": "on"}),
                          ("on-serial", {"SIMGEN_POSE_PREFETCH": "on", "SIMGEN_SETUP": "serial"})):
            for k, v in env.items():
                mp.setenv(k, v)
            seen.clear()
            out[name] = (_gen(tmp_path_factory.mktemp("pp") / name, scene), dict(seen))
    finally:
        mp.undo()
    return out


def test_poses_sampled_ahead_write_the_same_bytes(runs):
    off, on, on_serial = runs["off"], runs["on"], runs["on-serial"]
    assert off[1] == {k: "MainThread" for k in range(FRAMES)}
    ahead = {k: "MainThread" if k < BATCH else "simgen-poses_0" for k in range(FRAMES)}
    assert on[1] == ahead and on_serial[1] == ahead  # chunk 0 on the main thread, every later chunk ahead
    ref = tree_bytes(off[0])
    assert len(ref) > 5 * FRAMES
    assert tree_bytes(on[0]) == ref
    assert tree_bytes(on_serial[0]) == ref
    recs = [json.loads(l) for l in Path(on[0], "frames.jsonl").read_text().splitlines()]
    assert len({tuple(np.round(r["pose"], 6).ravel()) for r in recs}) == FRAMES  # distinct sampled poses


def test_frame_alone_equals_frame_of_a_prefetched_run(runs):
    from sim.capture.rig import rig_from_dict
    from sim.generate import _plan_generate
    from sim.generation.inputs import _frame_format, load_rules

    out = runs["on"][0]
    plan = _plan_generate(make_town(), "random", rig_from_dict(RIG), FRAMES, SEED, scene_seed=0, rules=RULES,
                          route=None, vehicle=None, capture=None, laps=1.0, motion_distortion=False,
                          distortion_groups=64, appearance=None, backend="embree", batch=BATCH,
                          frame_format=_frame_format("compact", ()))
    full = check_frame_alone(plan, out, 5, ("pose", "state"))  # sampled ahead in the run, on the main thread here
    # the reference: the sampler alone, on its own caster
    smp = PoseSampler(make_town(), load_rules(RULES), backend="embree").sample(SEED, 5)
    assert np.array_equal(np.asarray(full["pose"]), smp.pose)


def test_a_failing_sample_is_raised_where_the_serial_run_raises_it(tmp_path, monkeypatch):
    real = PoseSampler.sample
    tried: list = []

    def failing(self, seed, frame=0):
        tried.append((frame, threading.current_thread().name))
        if frame == 3:
            raise CaptureRulesError(None, "rules.region", f"no pose for frame {frame}", {})
        return real(self, seed, frame)

    monkeypatch.setattr(PoseSampler, "sample", failing)
    made = record_chunks(monkeypatch)
    for v in ("off", "on"):
        made.clear()
        tried.clear()
        monkeypatch.setenv("SIMGEN_POSE_PREFETCH", v)
        with pytest.raises(CaptureRulesError, match="no pose for frame 3"):
            _gen(tmp_path / v)
        assert made == [[0, 1]], v  # chunk [2, 3] raised on the main thread in both
        assert (3, "MainThread") in tried
        if v == "on":  # tried ahead first (frame 2 kept), then again on the main thread
            assert tried.index((3, "simgen-poses_0")) < tried.index((3, "MainThread"))
            assert (2, "MainThread") not in tried


def test_bad_env_value_is_a_config_error(monkeypatch):
    from sim.generation.pose_prefetch import prefetch_enabled

    monkeypatch.setenv("SIMGEN_POSE_PREFETCH", "maybe")
    with pytest.raises(ConfigError, match="SIMGEN_POSE_PREFETCH.*on or off, got 'maybe'"):
        prefetch_enabled()
    monkeypatch.setenv("SIMGEN_POSE_PREFETCH", "OFF")
    assert prefetch_enabled() is False
    monkeypatch.delenv("SIMGEN_POSE_PREFETCH")
    assert prefetch_enabled() is True


def test_scenario_random_mode_same_bytes_with_poses_ahead(tmp_path, monkeypatch):
    """A scenario run (a randomized scene per iteration of 2 frames), one frame per chunk: the
    second frame of each iteration is sampled ahead, on the iteration's own randomized scene."""
    import copy

    from test_randomize import GEN_RIG, GEN_SCENARIO
    from test_randomize import RULES as DR_RULES

    from sim.capture.rig import rig_from_dict
    from sim.generate import generate

    seen = record_sample_threads(monkeypatch)
    trees = {}
    for v in ("off", "on"):
        monkeypatch.setenv("SIMGEN_POSE_PREFETCH", v)
        monkeypatch.setenv("SIMGEN_SETUP", "serial")  # (the next scene's set-up: tests/test_prefetch.py)
        seen.clear()
        out = generate(make_town(), "random", rig_from_dict(GEN_RIG), 4, tmp_path / v, seed=2, rules=DR_RULES,
                       scenario=copy.deepcopy(GEN_SCENARIO), progress=False, backend="embree", batch=1)
        trees[v] = tree_bytes(out)
        assert seen == ({k: "MainThread" for k in range(4)} if v == "off" else
                        {0: "MainThread", 1: "simgen-poses_0", 2: "MainThread", 3: "simgen-poses_0"}), v
    assert trees["on"] == trees["off"]
    recs = [json.loads(l) for l in Path(tmp_path / "on", "frames.jsonl").read_text().splitlines()]
    assert recs[0]["draws"]["trees"] == recs[1]["draws"]["trees"] != recs[2]["draws"]["trees"]  # two scenes
