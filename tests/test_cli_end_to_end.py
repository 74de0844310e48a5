"""Issue 18 D6: commands run end to end through ``sim.cli.main`` with their results checked
against independent references: ``golden update`` / ``golden check`` in a temporary golden
folder, ``dataset export-kitti`` read back with numpy and compared with the panoramas' points,
and a successful ``seg eval`` whose IoU equals one computed here from the checkpoint's own
predictions. (``--version``, ``scenes``, ``scene show --json``, ``render``, Ctrl-C and a broken
pipe: tests/test_cli_surface.py.)"""
from __future__ import annotations

import json

import numpy as np
import pytest

from sim.cli import main


# --------------------------------------------------------------------------------------------- golden
def test_golden_update_then_check_in_a_temporary_folder(tmp_path, capsys):
    from sim import golden

    name = "hdl-32e-primitives"
    reason = golden.unavailable_reason(golden.get_case(name))
    if reason:
        pytest.skip(reason)
    committed = golden.golden_path(name)
    stamp = committed.stat().st_mtime_ns if committed.exists() else None
    root = tmp_path / "golden"
    assert main(["golden", "update", name, "--root", str(root), "--backend", "embree"]) == 0
    fresh = root / f"{name}.npz"
    assert str(fresh) in capsys.readouterr().out
    assert sorted(p.name for p in root.iterdir()) == [f"{name}.npz"]      # that case only, nowhere else
    first = fresh.read_bytes()
    assert main(["golden", "update", name, "--root", str(root), "--backend", "embree"]) == 0
    assert fresh.read_bytes() == first                                      # deterministic bytes
    g = golden.load_golden(fresh)
    if committed.exists():  # the committed golden, made earlier, agrees with the fresh cast
        assert golden.compare(golden.load_golden(committed), g, name).ok
        assert committed.stat().st_mtime_ns == stamp                       # and is left alone
    hits = np.flatnonzero(g["range"].ravel() > 0)
    assert len(hits) > 1000 and g["meta"]["case"] == name
    capsys.readouterr()
    assert main(["golden", "check", name, "--root", str(root), "--backend", "embree"]) == 0
    # a perturbed golden (a moved wall: 40 returns 5 cm further) fails, names the count and the fix
    moved = hits[:: len(hits) // 40][:40]
    g["range"].ravel()[moved] += 0.05
    g["meta"] = np.array(json.dumps(g["meta"]))
    fresh.write_bytes(golden.npz_bytes(g))
    capsys.readouterr()
    assert main(["golden", "check", name, "--root", str(root), "--backend", "embree"]) == 1
    out = capsys.readouterr().out
    assert f"{len(moved)} pixels differ in range" in out and "simgen golden update" in out
    assert (root / "_diff" / f"{name}.png").is_file()
    # a missing golden fails too; an unknown case is a one-line user error
    assert main(["golden", "check", name, "--root", str(tmp_path / "none"), "--backend", "embree"]) == 1
    assert "missing" in capsys.readouterr().out
    assert main(["golden", "check", "no-such-case", "--root", str(root)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("simgen: error: ") and "no-such-case" in err and "\n" not in err


# --------------------------------------------------------------------------------------------- export-kitti
LIDAR_RIG = {"name": "kitti-rig", "vehicle": {"max_speed_mps": 8.0},
             "sensors": [{"name": "lidar", "spec": {"name": "l16", "beams": {"min_deg": -15, "max_deg": 15, "count": 16},
                                                    "columns": 128, "min_range": 0.3, "max_range": 80},
                          "xyz": [0.0, 0.0, 1.8]}]}


def test_export_kitti_through_the_cli_reads_back_the_panoramas_points(tmp_path, capsys):
    from scipy.spatial import cKDTree
    from test_dataset import make_town

    import sim.dataset
    from sim.capture.rig import rig_from_dict
    from sim.generate import generate

    root = tmp_path / "ds"
    generate(make_town(), "drive", rig_from_dict(LIDAR_RIG), frames=3, out=root, seed=2, progress=False,
             backend="embree", capture={"mode": "distance", "interval": 5.0})
    out = tmp_path / "kitti"
    assert main(["dataset", "export-kitti", str(root), "--out", str(out)]) == 0
    capsys.readouterr()
    ds = sim.dataset.open(root)
    spec = ds.spec("lidar")
    # the plain spherical model applies: no per-row azimuth offsets, destagger or beam offset
    assert spec.column_shift is None and spec.azimuth_offset_deg is None and spec.beam_origin_offset_m == 0
    assert np.allclose(spec.lidar_to_sensor_matrix, np.eye(4))
    el = np.deg2rad(np.asarray(spec.elevation_deg))[:, None]
    az = np.deg2rad(spec.azimuth_start_deg + np.arange(spec.columns) * spec.azimuth_step_deg)[None, :]
    seq = out / "sequences" / "00"
    assert len(list((seq / "velodyne").glob("*.bin"))) == len(ds) == 3
    for i, f in enumerate(ds):
        r = np.asarray(f["lidar"].range, np.float64)
        ok = r > 0
        want = np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el) + 0 * az], -1)[ok]
        pts = np.fromfile(seq / "velodyne" / f"{i:06d}.bin", "<f4").reshape(-1, 4)
        assert len(pts) == int(ok.sum()) > 500
        np.testing.assert_allclose(pts[:, :3], want, atol=2e-3)          # same points, panorama row-major order
        d, _ = cKDTree(want).query(pts[:, :3])
        assert d.max() < 2e-3
        np.testing.assert_allclose(pts[:, 3], np.asarray(f["lidar"].intensity)[ok], atol=1e-6)
        lab = np.fromfile(seq / "labels" / f"{i:06d}.label", "<u4")
        assert np.array_equal(lab & 0xFFFF, np.asarray(f["lidar"].label)[ok])
        assert np.array_equal(lab >> 16, np.asarray(f["lidar"].instance)[ok] & 0xFFFF)
    # poses: 3x4 rows, relative to the first frame; Tr maps the LiDAR into camera 0 (here: the LiDAR, optical axes)
    P = np.loadtxt(seq / "poses.txt").reshape(-1, 3, 4)
    calib = {ln.split(":")[0]: np.array(ln.split(":")[1].split(), float) for ln in (seq / "calib.txt").read_text().splitlines()}
    Tr = np.vstack([calib["Tr"].reshape(3, 4), [0, 0, 0, 1]])
    W = ds.poses(sensor="lidar")
    for i in range(len(ds)):
        Pi = np.vstack([P[i], [0, 0, 0, 1]])
        np.testing.assert_allclose(np.linalg.inv(Tr) @ Pi @ Tr, np.linalg.inv(W[0]) @ W[i], atol=1e-6)
    # a second export over the first is fine; a folder that is not an export is refused (one line)
    assert main(["dataset", "export-kitti", str(root), "--out", str(out)]) == 0
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "keep.txt").write_text("mine")
    capsys.readouterr()
    assert main(["dataset", "export-kitti", str(root), "--out", str(tmp_path / "other")]) == 2
    assert capsys.readouterr().err.count("\n") == 1 and (tmp_path / "other" / "keep.txt").read_text() == "mine"


# --------------------------------------------------------------------------------------------- seg eval
def test_seg_train_then_eval_through_the_cli_equals_an_independent_iou(tmp_path, capsys):
    torch = pytest.importorskip("torch")
    pytest.importorskip("segmentation_models_pytorch")
    import yaml
    from PIL import Image
    from test_segmentation import make_folder

    from segmentation.model import build_model
    from sim.io.mixing import Selection

    real = make_folder(tmp_path / "real", 8, seed=3)
    cfg = {"data": {"real": str(real), "size": [48, 64], "test_count": 3},   # one image has no tree: 7 kept
           "mix": {"real": 4, "val_fraction": 0.0}, "model": {"encoder": "mobilenet_v2"},
           "train": {"steps": 1, "batch": 2, "lr": 0.003, "checkpoint_every": 0, "log_every": 1, "device": "cpu",
                     "eval_test": False},
           "seed": 0}
    (tmp_path / "seg.yaml").write_text(yaml.safe_dump(cfg))
    run = tmp_path / "run"
    assert main(["seg", "train", "--config", str(tmp_path / "seg.yaml"), "--out", str(run), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["seg", "eval", "--run", str(run), "--split", "test", "--json"]) == 0
    cap = capsys.readouterr()
    m = json.loads(cap.out)
    assert f"loaded {run / 'checkpoint.pt'}" in cap.err and len(m["classes"]) == 2 and m["classes"][1] == "tree"
    # independent: the test images read with PIL, normalised with the ImageNet mean/std, the
    # checkpoint's predictions, and IoU = TP / (TP + FP + FN) per class from those pixels
    sel = Selection.load(run)
    keys = [it.key for it in sel.test]
    assert len(keys) == m["images"] == 3
    model = build_model("mobilenet_v2", 2, log=lambda s: None)
    model.load_state_dict(torch.load(run / "checkpoint.pt", weights_only=False)["model"])
    model.eval()
    mean, std = np.array([0.485, 0.456, 0.406]), np.array([0.229, 0.224, 0.225])
    preds, truths = [], []
    for k in keys:
        img = np.asarray(Image.open(real / "images" / f"{k}.png").convert("RGB"), np.float64) / 255.0
        x = torch.from_numpy(((img - mean) / std).transpose(2, 0, 1)[None].astype(np.float32))
        with torch.no_grad():
            preds.append(model(x).argmax(1)[0].numpy())
        truths.append((np.asarray(Image.open(real / "masks" / f"{k}.png")) == 7).astype(int))  # classes.yaml: tree = 7
    p, t = np.stack(preds), np.stack(truths)
    iou = [np.sum((p == c) & (t == c)) / np.sum((p == c) | (t == c)) for c in (0, 1)]
    assert m["iou"] == pytest.approx(iou, abs=1e-9)
    assert m["miou"] == pytest.approx(np.mean(iou), abs=1e-9)
    assert m["pixel_accuracy"] == pytest.approx(np.mean(p == t), abs=1e-9)
    # a folder that is not a run is one line
    assert main(["seg", "eval", "--run", str(tmp_path)]) == 2
    assert capsys.readouterr().err.count("\n") == 1


# --------------------------------------------------------------------------------------------- placerec demo
def test_placerec_demo_flags_reach_the_sweep_and_its_result_files(tmp_path, capsys, monkeypatch):
    """``simgen placerec demo`` at tiny settings. Its generation step (9 OS1-64 traversals of the
    town: minutes) is replaced by small datasets with the demo's traversal names made here; the
    flags must reach it and the sweep, and results.csv must equal the runs' metrics, which equal
    recall@1 recomputed by brute force from each run's saved embeddings."""
    import csv

    from scipy.spatial.distance import cdist
    from test_dataset import make_town
    from test_placerec_train import RIG

    import placerec.demo as demo
    import sim.dataset
    from sim.capture.rig import rig_from_dict
    from sim.generate import generate_placerec

    kw = {"rig": rig_from_dict(RIG), "frames": 4, "capture": {"mode": "distance", "interval": 2.0},
          "progress": False, "backend": "embree"}
    data = tmp_path / "demo" / "data"
    real = generate_placerec(make_town(1), list(demo.REAL_TRAVERSALS), data / "real_standin_val", seed=1, **kw)
    simd = generate_placerec(make_town(0), ["sim_a", "sim_b"], data / "sim", seed=2, **kw)
    seen = {}

    def made_here(out, **k):
        seen.update(out=out, **k)
        return real, simd

    monkeypatch.setattr(demo, "make_mix_domains_in_child", made_here)
    argv = ["placerec", "demo", "--out", str(tmp_path / "demo"), "--sim-share", "0.5,1", "--seeds", "1",
            "--columns", "1024", "--frames", "4", "--epochs", "1", "--steps", "1", "--width", "64",
            "--tiny-width", "2", "--device", "cpu", "--quiet"]
    assert main(argv) == 0
    assert seen == {"out": data, "columns": 1024, "frames": 4, "progress": False}
    sweep = tmp_path / "demo" / "sweep"
    assert f"results: {sweep / 'results.csv'}" in capsys.readouterr().out
    assert (sweep / "results.png").read_bytes()[:4] == b"\x89PNG"
    rows = list(csv.DictReader(open(sweep / "results.csv")))
    assert {(r["sim_share"], r["real"], r["sim"]) for r in rows} == {("0.5", "4", "4"), ("1.0", "0", "4")}
    assert {r["query"] for r in rows} == {"q1", "v1", "v2"}
    ds = sim.dataset.open(real)
    gal = ds.sequence("gallery")
    gpos = np.stack([f.sensor_pose("lidar")[:3, 3] for f in gal])
    for r in rows:
        m = json.loads((sweep / "runs" / r["run"] / "metrics.json").read_text())
        assert m["queries"][r["query"]]["r@1_5m"] == pytest.approx(float(r["r@1_5m"]), abs=1e-6)
        ev = sweep / "runs" / r["run"] / "eval"
        G, Q = np.load(ev / "gallery_embeddings.npy"), np.load(ev / f"{r['query']}_embeddings.npy")
        qpos = np.stack([f.sensor_pose("lidar")[:3, 3] for f in ds.sequence(r["query"])])
        np.testing.assert_allclose(np.load(ev / "gallery_positions.npy"), gpos, atol=1e-9)
        geo = np.linalg.norm(gpos[np.argmin(cdist(Q, G), axis=1)] - qpos, axis=1)
        for t in m["thresholds_m"]:
            assert m["queries"][r["query"]][f"r@1_{t:g}m"] == pytest.approx(np.mean(geo <= t), abs=1e-6)
    # the images the net saw: 64 columns wide (--width), the tiny backbone 2 channels wide (--tiny-width)
    ck = __import__("torch").load(sweep / "runs" / rows[0]["run"] / "model.pt", weights_only=False)
    assert ck["config"]["data"]["width"] == 64 and ck["config"]["model"]["tiny_width"] == 2
    assert ck["config"]["train"]["epochs"] == 1 and ck["config"]["train"]["steps_per_epoch"] == 1


# --------------------------------------------------------------------------------------------- broken pipe
def test_a_real_broken_pipe_is_quiet(tmp_path):
    """``simgen sensors --sources | head -0`` in a subprocess: the reader is gone before the first
    write; exit 0, nothing on stderr (test_cli_surface checks the handler itself)."""
    import subprocess
    import sys

    p = subprocess.Popen([sys.executable, "-m", "sim.cli", "sensors", "--sources"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, cwd=tmp_path)
    p.stdout.close()  # before the interpreter has even imported sim
    err = p.stderr.read().decode()
    assert p.wait(timeout=120) == 0 and err == ""
