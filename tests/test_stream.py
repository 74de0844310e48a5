"""Sim streamed into training (issue 17 item 4): the stream's frame k is generate's frame k, a seed
gives the same stream, workers' shards interleave back to the one-process stream, a resumed
stream continues, config errors are one line."""
import copy
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_dataset import make_town  # noqa: E402

from sim.errors import ConfigError  # noqa: E402

RIG = {"name": "l8", "sensors": [
    {"name": "lidar", "spec": {"name": "l8", "beams": {"min_deg": -15, "max_deg": 15, "count": 8}, "columns": 128,
                               "min_range": 0.3, "max_range": 80}, "xyz": [0.0, 0.0, 1.8]}]}
RULES = {"region": {"x": [-30, 30], "y": [-30, 30]}, "height_min": 1.0, "height_max": 2.5, "clearance_min": 1.0,
         "pitch_deg": [-5, 15], "max_sky_fraction": 0.8, "min_distinct_layers": 1}
# an iteration-scope scene randomizer (new trees every 2 frames) and frame-scope LiDAR noise
SCENARIO = {"name": "st", "frames_per_iteration": 2, "randomizers": {
    "trees": {"type": "scatter", "params": {"prefab": "tree", "count": 4, "region": [-40, -10, -25, 10],
                                            "route_clearance_m": 1.0, "min_spacing_m": 0.5}},
    "noise": {"type": "lidar_noise"}}}
FRAMES = 6


def _spec(seed=2, **kw):
    from sim.stream_spec import StreamSpec

    d = dict(scenario=copy.deepcopy(SCENARIO), mode="random", scene=make_town(), rig=copy.deepcopy(RIG),
             rules=copy.deepcopy(RULES), frames=FRAMES, seed=seed, backend="embree", batch=2, block=2)
    d.update(kw)
    return StreamSpec(**d)


@pytest.fixture(scope="module")
def stream_frames():
    from sim.stream import FrameStream

    st = FrameStream(_spec())
    try:
        return st.frames(0, FRAMES)
    finally:
        st.close()


def _same(a, b):
    la, lb = a["lidar"]["lidar"], b["lidar"]["lidar"]
    return a["key"] == b["key"] and all(np.array_equal(la[k], lb[k]) for k in ("range", "intensity", "label", "instance"))


def test_stream_equals_generate(stream_frames, tmp_path):
    import sim.dataset
    from sim.generate import generate

    spec = _spec()
    kw = spec.generate_kwargs()
    out = generate(out=tmp_path / "ds", progress=False, **kw)
    ds = sim.dataset.open(out)
    assert len(ds) == FRAMES == len(stream_frames)
    for k, f in enumerate(stream_frames):
        d = ds[k]
        sd = d["lidar"]
        got = f["lidar"]["lidar"]
        assert f["key"] == f"{d.sequence}/{d.id}" and f["index"] == k
        for name in ("range", "intensity", "label", "instance"):
            ref = getattr(sd, name)
            assert got[name].dtype == ref.dtype and got[name].tobytes() == ref.tobytes(), (k, name)
        assert np.array_equal(got["world_from_sensor"], d.sensor_pose("lidar"))
        assert f["draws"] == d.record["draws"]
    # the randomizers act: a new scene every 2 frames, new noise every frame
    assert stream_frames[0]["draws"]["trees"] == stream_frames[1]["draws"]["trees"] != stream_frames[2]["draws"]["trees"]


def test_same_seed_same_stream_other_seed_another(stream_frames):
    from sim.stream import FrameStream

    again = FrameStream(_spec()).frames(0, 3)
    assert all(_same(a, b) for a, b in zip(again, stream_frames))
    other = FrameStream(_spec(seed=3)).frames(0, 1)[0]
    assert not np.array_equal(other["lidar"]["lidar"]["range"], stream_frames[0]["lidar"]["lidar"]["range"])


def test_worker_shards_interleave_to_the_one_process_stream(stream_frames):
    from sim.stream import FrameStream

    st = FrameStream(_spec())
    shards = [list(st.blocks(1, w, 2)) for w in (0, 1)]  # from item 1: blocks [1,2] [3,4] [5]
    assert [len(b) for b in shards[0]] == [2, 1] and [len(b) for b in shards[1]] == [2]
    merged = [it for blk in (shards[0][0], shards[1][0], shards[0][1]) for it in blk]
    assert [it[0]["index"] for it in merged] == [1, 2, 3, 4, 5]
    assert all(_same(it[0], stream_frames[it[0]["index"]]) for it in merged)
    st.close()


def test_dataloader_workers_give_the_stream_in_order_and_resume_continues(stream_frames):
    pytest.importorskip("torch")
    from sim.stream import FrameStream

    st = FrameStream(_spec(workers=2))
    got = list(st.loader(start=1))  # two worker processes, each making its own shard
    assert [it[0]["index"] for it in got] == list(range(1, FRAMES))
    assert all(_same(it[0], stream_frames[it[0]["index"]]) for it in got)
    resumed = list(FrameStream(_spec()).loader(start=4, workers=0))  # a run that consumed 4 items
    assert [it[0]["index"] for it in resumed] == [4, 5] and _same(resumed[0][0], stream_frames[4])


def test_groups_are_consecutive_drive_frames():
    from sim.stream import FrameStream

    st = FrameStream(_spec(mode="drive", rules=None, frames=4, group=2, capture={"mode": "distance", "interval": 1.0}))
    items = list(st.iter_items())
    assert [[f["index"] for f in it] for it in items] == [[0, 1], [2, 3]]
    p = np.array([f["pose"][:3, 3] for it in items for f in it])
    assert np.allclose(np.linalg.norm(np.diff(p, axis=0), axis=1), 1.0, atol=0.05)  # 1 m apart along the route
    st.close()
    # a longer stream (a longer run) starts with the same frames: frame k does not depend on the length
    longer = FrameStream(_spec(mode="drive", rules=None, frames=10, group=2, capture={"mode": "distance", "interval": 1.0}))
    assert all(_same(a, b) and np.array_equal(a["pose"], b["pose"])
               for a, b in zip([f for it in items for f in it], longer.frames(0, 4)))


@pytest.mark.parametrize("d, frag", [
    ({"stream": "dr-twn"}, "cfg.yaml: sim.stream: expected a scenario file or a built-in scenario (dr-town, dr-town-v1, neutral-town), got 'dr-twn'"),
    ({"stream": "dr-town", "mode": "fly"}, "cfg.yaml: sim.mode: expected one of random, drive, got 'fly'"),
    ({"stream": "dr-town", "disable": ["nope"]}, "cfg.yaml: sim.disable: expected a group"),
    ({"stream": "dr-town", "rig": "no-such-rig.yaml"}, "cfg.yaml: sim.rig: expected a rig file"),
    ({"stream": "dr-town", "mode": "random", "group": 4}, "cfg.yaml: sim.group: random-mode frames"),
    ({"stream": "dr-town", "workers": -1}, "cfg.yaml: sim.workers:"),
    ({"share": 0.5}, "cfg.yaml: sim: expected exactly one of stream"),
])
def test_bad_stream_config_is_one_line(d, frag):
    from sim.frame_sources import frame_source_spec

    with pytest.raises(ConfigError) as e:
        frame_source_spec(d, "cfg.yaml")
    assert str(e.value).startswith(frag) and "\n" not in str(e.value)


# -- place-recognition training with streamed sim ----------------------------------------------
PR_RIG = {"name": "l16", "sensors": [
    {"name": "lidar", "spec": {"name": "l16", "beams": {"min_deg": -15, "max_deg": 15, "count": 16}, "columns": 128,
                               "min_range": 0.3, "max_range": 80}, "xyz": [0.0, 0.0, 1.8]}]}


@pytest.fixture(scope="module")
def pr_real(tmp_path_factory):
    from sim.capture.rig import rig_from_dict
    from sim.generate import generate_placerec

    out = tmp_path_factory.mktemp("pr") / "real"
    return generate_placerec(make_town(1), ["train", "gallery", "q1"], out, rig=rig_from_dict(PR_RIG), frames=16,
                             capture={"mode": "distance", "interval": 2.0}, seed=0, progress=False, backend="embree")


def _pr_cfg(tmp_path, **sim):
    import yaml

    from placerec.config import config_from_dict
    from sim.registry import register_scene

    register_scene("stream-test-town", "tests: the 80 m mini town")(make_town)
    (tmp_path / "rig.yaml").write_text(yaml.safe_dump(PR_RIG))
    src = tmp_path / "cfg.yaml"
    d = {"data": {"train": ["train"], "gallery": "gallery"},
         "model": {"backbone": "tiny", "tiny_width": 4, "pool": "gem"}, "loss": {"name": "triplet", "margin": 0.3},
         "batch": {"P": 4, "K": 2}, "augment": {"roll": False},
         "train": {"epochs": 2, "steps_per_epoch": 2, "lr": 3e-3, "seed": 0, "eval_every": 0}, "eval": {"recall_n": [1]},
         # frame-scope LiDAR noise only: one scene (iteration scope is covered above)
         "sim": {"stream": {"name": "pr", "randomizers": {"noise": {"type": "lidar_noise"}}}, "scene": "stream-test-town", "rig": "rig.yaml", "share": 0.5,
                 "mode": "drive", "capture": {"mode": "distance", "interval": 1.0}, "laps": 2.0, "seed": 4,
                 "backend": "embree", "block": 2, **sim}}
    return config_from_dict(d, str(src))


def test_placerec_trains_on_streamed_sim_and_resumes_to_the_same_weights(pr_real, tmp_path):
    from placerec.train import load_sets, train

    cfg = _pr_cfg(tmp_path)
    sets = load_sets(pr_real, cfg, progress=False)
    full = train(None, cfg, tmp_path / "full", sets=sets, progress=False)
    ck = torch_load(tmp_path / "full" / "checkpoint_last.pt")
    assert ck["sampler"]["stream_items"] == 8  # 2 epochs x 2 steps x P 4 x share 0.5
    part = train(None, cfg, tmp_path / "part", sets=sets, progress=False, stop_after_epoch=1)
    assert part["stopped"] == 1
    assert torch_load(tmp_path / "part" / "checkpoint_last.pt")["sampler"]["stream_items"] == 4
    again = train(None, cfg, tmp_path / "part", sets=sets, progress=False)
    a, b = full["model"].state_dict(), again["model"].state_dict()
    import torch
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a if isinstance(a[k], torch.Tensor))
    assert [r["loss"] for r in full["history"]] == [r["loss"] for r in again["history"]]


def torch_load(p):
    import torch

    return torch.load(p, map_location="cpu", weights_only=False)


def test_placerec_stream_config_errors(tmp_path):
    with pytest.raises(ConfigError, match=r"cfg.yaml: sim.stream: expected a scenario file or a built-in"):
        _pr_cfg(tmp_path, stream="dr-twn")
    with pytest.raises(ConfigError, match=r"cfg.yaml: sim.group: place recognition streams items of batch.K = 2"):
        from placerec.stream_mix import open_stream
        open_stream(_pr_cfg(tmp_path, group=3))


# -- segmentation: streamed camera frames as training pairs ------------------------------------
CAM_RIG = {"name": "cam", "sensors": [
    {"name": "cam", "spec": {"name": "tiny", "width": 48, "height": 32, "fovy_deg": 60}, "xyz": [0.0, 0.0, 1.5]}]}


def test_segmentation_pairs_from_the_stream_equal_the_on_disk_pairs_and_batches_resume(tmp_path):
    import torch

    from segmentation.data import ClassMap, SegDataset, SimgenSource, load_sample
    from segmentation.stream_mix import StreamSegBatches, stream_pair
    from sim.generate import generate
    from sim.stream import FrameStream

    spec = _spec(rig=copy.deepcopy(CAM_RIG), frames=4, scenario={"name": "c", "randomizers": {
        "light": {"type": "sun_sky"}}})
    out = generate(out=tmp_path / "ds", progress=False, **spec.generate_kwargs())
    src = SimgenSource(out)
    cmap = ClassMap.for_source(src, ["tree"])
    st = FrameStream(spec)
    ids = [st.layers.group_ids("tree")]
    assert ids == cmap.ids
    frames = st.frames(0, 4)
    for f in frames:
        rgb, lab = stream_pair(f, camera=None, ids=ids, size=(16, 24))
        r2, l2 = load_sample(src, src.sample(f["id"]), cmap, (16, 24))
        assert np.array_equal(rgb, r2) and np.array_equal(lab, l2)
    real = SegDataset([("real", s.key) for s in src.samples()], {"real": src}, {"real": cmap}, (16, 24))
    tf = FrameStream(spec, transform=lambda f: stream_pair(f, camera=None, ids=ids, size=(16, 24)))
    b = StreamSegBatches(real, tf, batch=3, share=0.5, seed=1)
    x0, y0 = next(b)
    x1, y1 = next(b)
    assert x0.shape == (3, 3, 16, 24) and [b.n_sim(0), b.n_sim(1)] == [2, 1] and b.consumed == 3
    rgb, lab = stream_pair(frames[2], camera=None, ids=ids, size=(16, 24))  # the 3rd sim image: batch 1's last
    assert torch.equal(y1[2], torch.from_numpy(lab.astype(np.int64)))
    again = StreamSegBatches(real, tf, batch=3, share=0.5, seed=1)
    again.load_state_dict({"step": 1, "stream_items": 2})  # resumed after step 1
    xa, ya = next(again)
    assert torch.equal(xa, x1) and torch.equal(ya, y1)


def test_cli_bad_scenario_in_the_training_config_is_one_line_and_writes_nothing(tmp_path):
    import subprocess

    cfg = tmp_path / "cfg.yaml"
    cfg.write_text("sim: {stream: dr-twn, share: 0.5}\n")
    r = subprocess.run([sys.executable, "-m", "sim.cli", "placerec", "train", "--data", str(tmp_path / "none"),
                        "--config", str(cfg), "--out", str(tmp_path / "run")], capture_output=True, text=True)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr == (f"simgen: error: {cfg}: sim.stream: expected a scenario file or a built-in scenario "
                        "(dr-town, dr-town-v1, neutral-town), got 'dr-twn'\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cfg.yaml"]


def test_seg_train_mixes_streamed_sim_and_resumes_the_stream(tmp_path):
    import torch
    import yaml

    from segmentation.train import RunConfig, train_run
    from sim.registry import register_scene
    from test_segmentation import make_folder

    register_scene("stream-test-town", "tests: the 80 m mini town")(make_town)
    real = make_folder(tmp_path / "real", 10, seed=5)
    (tmp_path / "cam.yaml").write_text(yaml.safe_dump(CAM_RIG))
    d = {"data": {"real": str(real), "size": [32, 48],
                  "sim": {"stream": {"name": "c", "randomizers": {"light": {"type": "sun_sky"}}},
                          "scene": "stream-test-town", "rig": str(tmp_path / "cam.yaml"), "mode": "drive",
                          "capture": {"mode": "distance", "interval": 1.0}, "share": 0.5, "backend": "embree"}},
         "mix": {"real": 8, "val_fraction": 0.0}, "model": {"encoder": "mobilenet_v2"},
         "train": {"steps": 4, "batch": 4, "lr": 0.003, "checkpoint_every": 0, "log_every": 1}, "seed": 0}
    cfg = RunConfig.from_dict(d)
    part = train_run(cfg, tmp_path / "run", progress=False, echo=False, stop_at=2)
    assert part.metrics is None and part.step == 2
    ck = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)
    assert ck["stream"] == {"step": 2, "stream_items": 4}  # 2 sim images per batch of 4
    done = train_run(cfg, tmp_path / "run", progress=False, echo=False)
    assert done.step == 4 and done.metrics["selection"]["train"] == {"real": 8, "sim": 0}
    assert torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)["stream"]["stream_items"] == 8


def test_a_plan_error_names_the_config_field_not_the_generate_flag():
    """The stream's generate run is planned from the config: a refusal there (here the plan's
    memory check on sim.frames) names the file and the config's field, not ``--frames``."""
    from sim.errors import ConfigError
    from sim.frame_sources import frame_source_spec
    from sim.stream import FrameStream

    for field_name in ("sim", "data.sim"):
        spec = frame_source_spec({"stream": "dr-town", "mode": "random", "frames": 10 ** 9}, "cfg.yaml", field_name)
        with pytest.raises(ConfigError) as e:
            FrameStream(spec).plan
        assert str(e.value).startswith(f"cfg.yaml: {field_name}.frames: expected a frame count whose plan"), str(e.value)
