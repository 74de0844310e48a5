"""Distributed generation on Ray (sim.distributed): 2 local workers make the same bytes as a serial
run (drive, random and traversal modes), a worker killed mid-run is restarted without duplicates,
an interrupted distributed run resumes, and the CLI's --workers. Ray starts once for the module."""
import importlib.util
import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_dataset import RIG as DATASET_RIG  # noqa: E402
from test_dataset import make_town, tree_bytes  # noqa: E402

HAVE_RAY = importlib.util.find_spec("ray") is not None
needs_ray = pytest.mark.skipif(not HAVE_RAY, reason="ray is not installed (the optional 'distributed' extra)")

# test_dataset's noisy 16-beam LiDAR, with a 160 x 120 camera
RIG = {"name": "dist-rig", "vehicle": {"max_speed_mps": 8.0},
       "sensors": [DATASET_RIG["sensors"][0],
                   {"name": "cam", "spec": {"name": "cam160", "width": 160, "height": 120, "fovy_deg": 60},
                    "xyz": [1.5, 0, 1.5]}]}
DRIVE = dict(frames=8, seed=5, capture={"mode": "distance", "interval": 4.0}, progress=False, backend="embree",
             batch=2)
RULES = {"region": {"x": [-30, 30], "y": [-30, 30]}, "height_min": 1.0, "height_max": 2.5, "clearance_min": 1.0,
         "pitch_deg": [-5, 15], "max_sky_fraction": 0.5, "min_distinct_layers": 2}


@pytest.fixture(scope="module")
def ray_local():
    if not HAVE_RAY:
        pytest.skip("ray is not installed (the optional 'distributed' extra)")
    import logging

    import ray

    ray.init(num_cpus=2, include_dashboard=False, logging_level=logging.ERROR, log_to_driver=False)
    yield ray
    ray.shutdown()


def gen_drive(out, **kw):
    from sim.capture.rig import rig_from_dict
    from sim.generate import generate

    return generate(make_town(), "drive", rig_from_dict(RIG), out=out, **{**DRIVE, **kw})


@pytest.fixture(scope="module")
def serial_drive(tmp_path_factory):
    root = tmp_path_factory.mktemp("serial") / "ds"
    gen_drive(root)
    return root


@pytest.fixture
def count_writes(monkeypatch):
    """frame index -> how many times the driver's DatasetWriter wrote it."""
    import sim.io.dataset as D

    counts: dict[int, int] = {}
    real = D.DatasetWriter.write_frame

    def write_frame(self, index, record, files):
        counts[index] = counts.get(index, 0) + 1
        return real(self, index, record, files)

    monkeypatch.setattr(D.DatasetWriter, "write_frame", write_frame)
    return counts


@needs_ray
def test_two_workers_same_bytes_as_serial(ray_local, serial_drive, tmp_path, count_writes):
    gen_drive(tmp_path / "ds", workers=2)
    assert tree_bytes(tmp_path / "ds") == tree_bytes(serial_drive)  # every file, dataset.json and frames.jsonl too
    assert count_writes == {k: 1 for k in range(8)}


@needs_ray
def test_random_and_traversal_modes_same_bytes(ray_local, tmp_path):
    from sim.capture.rig import rig_from_dict
    from sim.generate import generate, generate_placerec

    rig = rig_from_dict(RIG)
    kw = dict(frames=4, seed=1, rules=RULES, progress=False, backend="embree", batch=2)
    a = generate(make_town(), "random", rig, out=tmp_path / "r1", **kw)
    b = generate(make_town(), "random", rig, out=tmp_path / "r2", workers=2, **kw)
    assert tree_bytes(a) == tree_bytes(b)
    lidar_only = rig_from_dict({**RIG, "sensors": RIG["sensors"][:1]})
    kw = dict(rig=lidar_only, frames=3, capture={"mode": "distance", "interval": 6.0}, seed=4, progress=False,
              backend="embree", batch=2)
    a = generate_placerec(make_town(), ["train", "q1"], tmp_path / "p1", **kw)
    b = generate_placerec(make_town(), ["train", "q1"], tmp_path / "p2", workers=2, **kw)
    assert tree_bytes(a) == tree_bytes(b)


@needs_ray
def test_compact_frames_two_workers_same_bytes_as_serial(ray_local, tmp_path):
    """--format compact on Ray workers (issue 17): the workers encode compact frames too (the format is in
    the plan's recipe), byte-identical to a serial compact run, in drive and traversal modes."""
    from sim.capture.rig import rig_from_dict
    from sim.generate import generate_placerec

    kw = dict(frames=4, frame_format="compact", outputs=["points"])
    a = gen_drive(tmp_path / "c1", **kw)
    b = gen_drive(tmp_path / "c2", workers=2, **kw)
    ta, tb = tree_bytes(a), tree_bytes(b)
    assert ta == tb
    assert json.loads((Path(a) / "dataset.json").read_text())["frame_format"] == {"name": "compact", "outputs": ["points"]}
    names = {Path(k).name for k in ta}
    assert {"panorama.zst", "depth.zst", "points.bin"} <= names and "range.npy" not in names  # compact, not v1
    lidar_only = rig_from_dict({**RIG, "sensors": RIG["sensors"][:1]})
    kw = dict(rig=lidar_only, frames=2, capture={"mode": "distance", "interval": 6.0}, seed=4, progress=False,
              backend="embree", batch=2, frame_format="compact")
    a = generate_placerec(make_town(), ["train", "q1"], tmp_path / "p1", **kw)
    b = generate_placerec(make_town(), ["train", "q1"], tmp_path / "p2", workers=2, **kw)
    assert tree_bytes(a) == tree_bytes(b) and "panorama.zst" in {Path(k).name for k in tree_bytes(a)}


@needs_ray
def test_killed_worker_is_restarted_without_duplicates(ray_local, serial_drive, tmp_path, monkeypatch, count_writes):
    marker = tmp_path / "fault-fired"
    monkeypatch.setenv("SIMGEN_FAULT_EXIT_FRAME", "3")  # the worker that makes frame 3 dies once (os._exit)
    monkeypatch.setenv("SIMGEN_FAULT_MARKER", str(marker))
    gen_drive(tmp_path / "ds", workers=2)
    assert marker.is_file()  # the fault did fire
    assert count_writes == {k: 1 for k in range(8)}
    assert tree_bytes(tmp_path / "ds") == tree_bytes(serial_drive)


@needs_ray
def test_interrupted_distributed_run_resumes(ray_local, serial_drive, tmp_path, monkeypatch):
    import sim.io.dataset as D

    out = tmp_path / "ds"
    real = D.DatasetWriter.write_frame
    calls = [0]

    def crash_after_3(self, index, record, files):
        calls[0] += 1
        if calls[0] > 3:  # the driver dies while writing: a partial temp folder is left behind
            tmp = self.frame_dir(index).with_name(self.frame_dir(index).name + ".tmp-deadbeef")
            (tmp / "lidar").mkdir(parents=True)
            (tmp / "lidar" / "range.npy").write_bytes(b"partial")
            raise KeyboardInterrupt
        return real(self, index, record, files)

    monkeypatch.setattr(D.DatasetWriter, "write_frame", crash_after_3)
    with pytest.raises(KeyboardInterrupt):
        gen_drive(out, workers=2)
    monkeypatch.setattr(D.DatasetWriter, "write_frame", real)
    assert json.loads((out / "dataset.json").read_text())["complete"] is False
    done = {int(p.name) for p in (out / "frames").iterdir() if ".tmp-" not in p.name}
    assert len(done) == 3
    written = []
    monkeypatch.setattr(D.DatasetWriter, "write_frame",
                        lambda self, index, record, files: written.append(index) or real(self, index, record, files))
    gen_drive(out, workers=2)
    assert sorted(written) == sorted(set(range(8)) - done)  # only the missing frames, each once
    assert tree_bytes(out) == tree_bytes(serial_drive)


@needs_ray
def test_cli_generate_workers(ray_local, tmp_path, capsys):
    from test_capture_rules import run_cli

    (tmp_path / "rig.yaml").write_text(
        "sensors:\n  - {name: lidar, xyz: [0, 0, 1.8], spec: {name: l16, beams: {min_deg: -15, max_deg: 15, count: 16},"
        " columns: 256, min_range: 0.3, max_range: 60, noise: {range_sigma_m: 0.02}}}\n")
    argv = ["generate", "--scene", "yard", "--mode", "drive", "--rig", str(tmp_path / "rig.yaml"), "--frames", "5",
            "--capture-mode", "distance", "--interval", "4", "--batch", "2", "--backend", "embree", "--quiet"]
    assert run_cli(argv + ["--out", str(tmp_path / "serial")]) == 0
    assert run_cli(argv + ["--out", str(tmp_path / "dist"), "--workers", "2"]) == 0
    assert "wrote " in capsys.readouterr().out
    assert tree_bytes(tmp_path / "dist") == tree_bytes(tmp_path / "serial")


@needs_ray
def test_dead_ray_address_is_one_line(tmp_path, capsys):
    from test_capture_rules import run_cli

    out = tmp_path / "ds"
    assert run_cli(["generate", "--scene", "yard", "--frames", "2", "--workers", "2", "--ray-address", "127.0.0.1:1",
                    "--out", str(out), "--quiet"]) == 2
    assert "simgen: error: --ray-address: no Ray cluster answers at '127.0.0.1:1'" in capsys.readouterr().err
    assert not out.exists()


def test_missing_ray_is_one_line(tmp_path, monkeypatch, capsys):
    from test_capture_rules import run_cli

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ModuleNotFoundError, as without the extra
    out = tmp_path / "ds"
    assert run_cli(["generate", "--scene", "yard", "--mode", "drive", "--frames", "2", "--workers", "2",
                    "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "needs the optional 'distributed' extra" in err and "simgen[distributed]" in err
    assert not out.exists()  # refused before anything was written


def test_bad_workers_is_one_line(tmp_path, capsys):
    from test_capture_rules import run_cli

    assert run_cli(["generate", "--scene", "yard", "--frames", "2", "--workers", "0", "--out", str(tmp_path / "x"),
                    "--quiet"]) == 2
    assert "simgen: error: --workers: expected a positive integer, got 0" in capsys.readouterr().err
    assert run_cli(["generate", "--scene", "yard", "--frames", "2", "--gpus-per-worker", "-1",
                    "--out", str(tmp_path / "x"), "--quiet"]) == 2
    assert "simgen: error: --gpus-per-worker: " in capsys.readouterr().err


@needs_ray
def test_scenario_two_workers_same_bytes_as_serial(ray_local, tmp_path):
    """Domain randomization (issue 15): per-iteration scenes and per-frame draws made on 2 workers."""
    from test_randomize import _gen

    assert tree_bytes(_gen(tmp_path / "dist", workers=2)) == tree_bytes(_gen(tmp_path / "serial"))


@needs_ray
def test_scenario_two_workers_same_bytes_as_a_prefetched_serial_run(ray_local, tmp_path, monkeypatch):
    """The serial run with the next iterations' scenes set up on a background thread
    (sim.generation.prefetch, SIMGEN_SETUP=concurrent) and their derivation + MuJoCo model in a
    forked worker process (sim.generation.setup_fork, where the platform forks) equals 2 workers."""
    import sim.generation.prefetch as P
    import sim.generation.setup_fork as SF
    from test_randomize import _gen

    calls, taken = [], []
    real, real_collect = P.setup_off_main, SF.Child.collect
    monkeypatch.setattr(P, "setup_off_main", lambda *a: calls.append(1) or real(*a))
    monkeypatch.setattr(SF.Child, "collect", lambda self: taken.append(real_collect(self)) or taken[-1])
    monkeypatch.setenv("SIMGEN_SETUP", "concurrent")
    monkeypatch.setenv("SIMGEN_SETUP_WORKER", "process")  # opt-in
    serial = _gen(tmp_path / "serial", frames=6)
    assert len(calls) == 2
    assert taken == ([True, True] if SF.forkable() else [])  # iterations 1 and 2 from the children
    assert tree_bytes(_gen(tmp_path / "dist", frames=6, workers=2)) == tree_bytes(serial)
