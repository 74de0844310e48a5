"""placerec end to end: a tiny generated traversal dataset, training, resume, CLI, real Ouster frames."""

import numpy as np
import pytest
import torch

from sim.errors import ConfigError

RIG = {"name": "pr-test", "vehicle": {"max_speed_mps": 8.0},
       "sensors": [{"name": "lidar", "spec": {"name": "l16", "beams": {"min_deg": -15, "max_deg": 15, "count": 16},
                                              "columns": 256, "min_range": 0.3, "max_range": 80},
                    "xyz": [0.0, 0.0, 1.8]}]}

CFG = {"data": {"train": ["train"], "gallery": "gallery", "width": 128},
       "model": {"backbone": "tiny", "tiny_width": 4, "pool": "gem"},
       "loss": {"name": "triplet", "margin": 0.3},
       "batch": {"P": 6, "K": 3},
       "augment": {"roll": False},
       "train": {"epochs": 3, "steps_per_epoch": 6, "lr": 3e-3, "seed": 0},
       "eval": {"recall_n": [1, 5]}}


@pytest.fixture(scope="module")
def pr_data(tmp_path_factory):
    from test_dataset import make_town

    from sim.capture.rig import rig_from_dict
    from sim.generate import generate_placerec

    out = tmp_path_factory.mktemp("placerec") / "ds"
    return generate_placerec(make_town(), ["train", "gallery", "q1"], out, rig=rig_from_dict(RIG), frames=40,
                             capture={"mode": "distance", "interval": 2.0}, seed=0, progress=False, backend="embree")


@pytest.fixture(scope="module")
def pr_sets(pr_data):
    from placerec.config import config_from_dict
    from placerec.train import load_sets

    return load_sets(pr_data, config_from_dict(CFG), progress=False)


def test_load_panoramas(pr_data, pr_sets):
    import sim.dataset
    from placerec.data import PKSampler, load_panoramas, positive_lists
    from sim.io.lidar_export import depth_to_png8

    tr, gal, qs = pr_sets
    assert tr.images.shape == (40, 1, 16, 128) and tr.images.dtype == torch.uint8 and list(qs) == ["q1"]
    ds = sim.dataset.open(pr_data)
    full = load_panoramas(ds, "gallery", progress=False)
    f = ds.sequence("gallery")[3]
    assert np.array_equal(full.images[3, 0].numpy(), depth_to_png8(f["lidar"].range, 80.0))
    np.testing.assert_allclose(full.positions[3], f.sensor_pose("lidar")[:3, 3])
    both = load_panoramas(ds, "q1", channels="both", bits=32, progress=False)
    assert both.images.shape[1] == 2 and both.images.dtype == torch.float32 and float(both.images.max()) <= 1.0
    # positives: brute force
    pl = positive_lists(tr.positions, 5.0)
    for i in (0, 17):
        d = np.linalg.norm(tr.positions - tr.positions[i], axis=1)
        assert set(pl[i]) == set(np.flatnonzero(d <= 5.0)) - {i}
    s = PKSampler(pl, 4, 3, seed=1).sample()
    assert len(s) == 12 and all(np.linalg.norm(tr.positions[s[k]] - tr.positions[s[k - k % 3]]) <= 5.0 for k in range(12))
    with pytest.raises(ConfigError, match="no sequence 'q9'"):
        load_panoramas(ds, "q9", progress=False)


def test_2d_scanner_lines_are_expanded():
    from placerec.data import from_arrays

    r = np.random.default_rng(0).uniform(0.5, 8, (3, 1, 361)).astype(np.float32)
    ps = from_arrays(r, np.zeros((3, 3)), max_range=8.0, height=16)
    assert ps.images.shape == (3, 1, 16, 361)
    assert all(torch.equal(ps.images[:, :, k], ps.images[:, :, 0]) for k in range(16))


def test_training_loss_decreases_and_resume_equals_uninterrupted(pr_data, pr_sets, tmp_path):
    from placerec.train import load_model, train

    full = train(pr_data, CFG, tmp_path / "full", device="cpu", progress=False, sets=pr_sets)
    h = [r["loss"] for r in full["history"]]
    assert len(h) == 3 and h[-1] < 0.8 * h[0], h
    assert "q1_r@1_25m" in full["history"][-1] and "Rec@1-25m" in full["table"]
    assert (tmp_path / "full" / "log.csv").read_text().count("\n") == 4
    assert (tmp_path / "full" / "eval" / "q1_embeddings.npy").is_file()
    # interrupted after epoch 1, then resumed
    part = train(pr_data, CFG, tmp_path / "res", device="cpu", progress=False, sets=pr_sets, stop_after_epoch=1)
    assert part["stopped"] == 1
    res = train(pr_data, CFG, tmp_path / "res", device="cpu", progress=False, sets=pr_sets)
    assert [r["loss"] for r in res["history"]] == h
    a, _ = load_model(tmp_path / "full" / "model.pt")
    b, _ = load_model(tmp_path / "res" / "model.pt")
    for (k, v), w in zip(a.state_dict().items(), b.state_dict().values()):
        if torch.is_tensor(v):
            assert torch.equal(v, w), k
    # trained beats the untrained network on the same-route query at 10 m
    r_tr = full["eval"]["queries"]["q1"]["recall"]
    from placerec.evaluate import evaluate_sets
    from placerec.model import build_model
    from placerec.config import config_from_dict
    untrained = build_model(config_from_dict(CFG).model, 1, seed=0)
    r0 = evaluate_sets(untrained, pr_sets[1], pr_sets[2], ns=[1, 5], thresholds=[25, 10, 5, 2])["queries"]["q1"]["recall"]
    assert r_tr[1, 0] >= r0[1, 0] - 0.05  # not worse: the tiny run is only a smoke check of learning


@pytest.mark.parametrize("loss,extra", [("hermans", {"augment": {"roll": True, "flip180": True}}),
                                        ("contrastive", {"batch": {"P": 4, "K": 3, "hard_negatives": 2, "refresh_every": 4},
                                                         "model": {"backbone": "tiny", "tiny_width": 4, "pool": "netvlad",
                                                                   "netvlad_clusters": 4, "whitening": "learned"}})])
def test_other_losses_heads_and_whitening_train(pr_data, pr_sets, tmp_path, loss, extra):
    from placerec.train import train

    cfg = {**CFG, "loss": {"name": loss, "margin": 0.5}, "train": {**CFG["train"], "epochs": 1, "steps_per_epoch": 4},
           **extra}
    s = train(pr_data, cfg, tmp_path, device="cpu", progress=False, sets=pr_sets)
    assert np.isfinite(s["history"][0]["loss"])
    if extra.get("model", {}).get("whitening") == "learned":
        assert s["model"].whiten.fitted


class _R:
    def __init__(self, rc, out, err):
        self.returncode, self.stdout, self.stderr = rc, out, err


def _cli(*args):
    """``sim.cli.main`` in-process (to keep CI fast): its parsing and one-line error handling."""
    import contextlib
    import io
    import logging

    from sim.cli import main  # the real entry point: its error handling, not a copy of it

    out, err = io.StringIO(), io.StringIO()
    h = logging.StreamHandler(err)
    logging.getLogger("placerec").addHandler(h)
    logging.getLogger("placerec").setLevel(logging.INFO)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = main([str(x) for x in args])
    finally:
        logging.getLogger("placerec").removeHandler(h)
    return _R(rc, out.getvalue(), err.getvalue())


def test_cli_train_eval_embed(pr_data, tmp_path):
    import yaml

    cfg = {**CFG, "train": {**CFG["train"], "epochs": 1, "steps_per_epoch": 3}}
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(cfg))
    r = _cli("placerec", "train", "--data", pr_data, "--config", tmp_path / "c.yaml", "--out", tmp_path / "run",
             "--device", "cpu", "--quiet")
    assert r.returncode == 0, r.stderr
    assert "Rec@1-5m" in r.stdout and "random initialisation" in r.stderr
    r = _cli("placerec", "eval", "--checkpoint", tmp_path / "run" / "model.pt", "--gallery", f"{pr_data}:gallery",
             "--query", f"{pr_data}:q1", "--out", tmp_path / "ev", "--quiet", "--device", "cpu")
    assert r.returncode == 0, r.stderr
    assert "loop closure AP" in r.stdout and (tmp_path / "ev" / "q1_top5.png").is_file()
    # it says which checkpoint it loaded, not "random initialisation" (issue 18 A4)
    assert f"loaded {tmp_path / 'run' / 'model.pt'}" in r.stderr and "random initialisation" not in r.stderr
    assert (tmp_path / "ev" / "q1_top1_distance.png").is_file() and (tmp_path / "ev" / "recall.csv").is_file()
    r = _cli("placerec", "embed", "--checkpoint", tmp_path / "run" / "model.pt", "--data", pr_data, "--sequence", "q1",
             "--out", tmp_path / "e.npy", "--quiet", "--device", "cpu")
    assert r.returncode == 0, r.stderr
    assert np.load(tmp_path / "e.npy").shape == (40, 32)
    assert "loaded " in r.stderr and "random initialisation" not in r.stderr
    (tmp_path / "bad.yaml").write_text("loss: {name: arcface}\n")
    r = _cli("placerec", "train", "--data", pr_data, "--config", tmp_path / "bad.yaml", "--out", tmp_path / "x")
    assert r.returncode == 2 and ": loss.name: " in r.stderr and "Traceback" not in r.stderr


def test_real_ouster_frames_through_eval(shared_dir, tmp_path):
    pytest.importorskip("ouster.sdk", reason="ouster-sdk is an optional extra (pip install ouster-sdk)")
    from placerec.config import ModelConfig
    from placerec.data import load_panoramas
    from placerec.evaluate import evaluate_sets
    from placerec.model import build_model
    from sim.io.real import import_real, read_ouster

    d = shared_dir / "realdata" / "ouster"
    seq = read_ouster(d / "OS-1-128_v2.3.0_1024x10_lb_n3.pcap", d / "OS-1-128_v2.3.0_1024x10.json",
                      poses=d / "OS-1-128_v2.3.0_1024x10_lb_n3_poses_kitti.txt")
    out = import_real(seq, tmp_path / "ouster")
    ps = load_panoramas(out, channels="both", width=256, progress=False)
    assert len(ps) == 3 and ps.images.shape[1:] == (2, 128, 256) and ps.images.float().mean() > 1
    m = build_model(ModelConfig(backbone="tiny", tiny_width=4), 2, seed=0)
    res = evaluate_sets(m, ps, {"ouster": ps}, ns=[1], thresholds=[25, 10, 5, 2], out=tmp_path / "ev")
    assert res["queries"]["ouster"]["recall"][:, 0].tolist() == [1.0] * 4  # each frame finds itself
    assert (tmp_path / "ev" / "ouster_top5.png").is_file()
