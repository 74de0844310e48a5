"""placerec end to end: a tiny generated traversal dataset, training, resume, CLI, real Ouster frames."""

import csv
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
    # the same bytes: a second run, and the resumed one (wall-clock seconds only in log.csv)
    again = train(pr_data, CFG, tmp_path / "again", device="cpu", progress=False, sets=pr_sets)
    assert [r["loss"] for r in again["history"]] == h
    for name in ("model.pt", "checkpoint_last.pt"):
        ref = (tmp_path / "full" / name).read_bytes()
        assert (tmp_path / "again" / name).read_bytes() == ref, name
        assert (tmp_path / "res" / name).read_bytes() == ref, name
    logged = [r["seconds"] for r in csv.DictReader(open(tmp_path / "res" / "log.csv"))]
    assert len(logged) == 3 and all(float(x) >= 0 for x in logged)  # epoch 1's time read back on resume
    # trained beats the untrained network (same seed) on frames it never saw: how well the gallery
    # traversal's descriptors order places -- the share of (anchor, positive within 5 m, negative
    # beyond 10 m) triples whose positive is nearer in descriptor space. Measured over training
    # seeds 0-5 (2-core box, 2026-12-17): trained 0.859-0.967, untrained 0.756-0.874, gain +0.083
    # to +0.208 (before the trainer recomputed batch-norm statistics, 3 of 6 seeds scored below
    # the untrained net). recall@1 on q1 (rain, 1 m lane offset) does not improve in this
    # 18-step run for most seeds, so it is not asserted.
    from placerec.config import config_from_dict
    from placerec.model import build_model

    untrained = build_model(config_from_dict(CFG).model, 1, seed=0)
    gain = _place_ordering(full["model"], pr_sets[1]) - _place_ordering(untrained, pr_sets[1])
    assert gain >= 0.05, gain


def _place_ordering(model, ps, pos_m=5.0, neg_m=10.0) -> float:
    """Mean over anchors of the share of (positive, negative) pairs ranked right (brute force)."""
    from scipy.spatial.distance import cdist

    from placerec.evaluate import embed

    e = embed(model, ps)
    D, G = cdist(e, e), cdist(ps.positions, ps.positions)
    acc = []
    for i in range(len(ps)):
        p, n = (G[i] <= pos_m) & (np.arange(len(ps)) != i), G[i] > neg_m
        if p.any() and n.any():
            acc.append(np.mean(D[i, p][:, None] < D[i, n][None, :]))
    return float(np.mean(acc))


class _FixedBatches:
    """Batches given in advance (``train``'s ``batch_fn``), so a step's loss can be recomputed."""

    def __init__(self, batches):
        self.batches, self.i = batches, 0

    def __call__(self):
        b = self.batches[self.i % len(self.batches)]
        self.i += 1
        return np.asarray(b, np.int64), None

    def state_dict(self):
        return {"i": self.i}

    def load_state_dict(self, s):
        self.i = int(s["i"])


def test_resume_under_another_cpu_thread_count_equals_uninterrupted(pr_data, pr_sets, tmp_path, caplog):
    """A run started with 2 CPU threads and resumed with 1 (OMP_NUM_THREADS=1) ended with other
    bytes (torch's CPU reductions split by thread count); here one started with 1 resumes in a
    process with 2: the checkpoint records the count and the resume uses it again, says so, and
    gives the caller's count back."""
    import logging

    from placerec.train import train
    from sim.checkpoint import THREADS_KEY

    cfg = {**CFG, "data": {**CFG["data"], "gallery": None},
           "train": {**CFG["train"], "epochs": 2, "steps_per_epoch": 3}}
    sets = (pr_sets[0], None, {})  # training frames only: no evaluation
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        train(pr_data, cfg, tmp_path / "full", device="cpu", progress=False, sets=sets)
        train(pr_data, cfg, tmp_path / "res", device="cpu", progress=False, sets=sets, stop_after_epoch=1)
        assert torch.load(tmp_path / "res" / "checkpoint_last.pt", weights_only=False)[THREADS_KEY] == 1
        torch.set_num_threads(2)
        with caplog.at_level(logging.INFO, logger="placerec"):
            train(pr_data, cfg, tmp_path / "res", device="cpu", progress=False, sets=sets)
        assert torch.get_num_threads() == 2  # the caller's count, not the run's
    finally:
        torch.set_num_threads(before)
    for name in ("model.pt", "checkpoint_last.pt"):
        assert (tmp_path / "res" / name).read_bytes() == (tmp_path / "full" / name).read_bytes(), name
    assert "resuming with the 1 CPU thread this run started with (this process had 2" in caplog.text


def test_hermans_step_with_roll_and_flip_equals_a_hand_computed_loss(pr_data, pr_sets, tmp_path):
    """One training step: the logged loss is the batch-hard soft-margin loss, computed here by
    direct loops, of the untrained network's embeddings (train mode) of the batch rolled and
    flipped by 180 degrees as the augmentation generator (train seed + 1) draws them."""
    import math

    from placerec.augment import Augment
    from placerec.config import config_from_dict
    from placerec.model import build_model
    from placerec.train import train

    tr = pr_sets[0]
    cfg = {**CFG, "loss": {"name": "hermans", "margin": 0.5}, "augment": {"roll": True, "flip180": True},
           "train": {**CFG["train"], "epochs": 1, "steps_per_epoch": 1}}
    batch = [0, 1, 2, 12, 13, 14, 25, 26, 27, 37, 38, 39]
    s = train(pr_data, cfg, tmp_path, device="cpu", progress=False, sets=pr_sets, batch_fn=_FixedBatches([batch]))
    c = config_from_dict(cfg)
    net = build_model(c.model, 1, seed=c.train.seed).train()
    aug = Augment(c.augment, torch.Generator().manual_seed(c.train.seed + 1))
    x = tr.batch(batch)
    params = aug.draw(len(batch), *x.shape[-2:])
    assert any(p["roll"] for p in params) and any(p.get("flip180") for p in params)
    with torch.no_grad():
        e = net(Augment.apply(x, params), whiten=False).double()
    geo = np.linalg.norm(tr.positions[batch][:, None] - tr.positions[batch][None], axis=-1)
    terms = []
    for a in range(len(batch)):
        d = [float(torch.linalg.norm(e[a] - e[j])) for j in range(len(batch))]
        dp = [d[j] for j in range(len(batch)) if j != a and geo[a, j] <= c.data.pos_threshold_m]
        dn = [d[j] for j in range(len(batch)) if geo[a, j] > c.data.neg_threshold_m]
        if dp and dn:
            terms.append(math.log1p(math.exp(max(dp) - min(dn))))
    assert len(terms) == len(batch)
    assert s["history"][0]["loss"] == pytest.approx(float(np.mean(terms)), rel=1e-5)


def test_contrastive_netvlad_and_learned_whitening_train(pr_data, pr_sets, tmp_path):
    """A run with hard negatives, NetVLAD and learned whitening, its model checked against numpy:
    NetVLAD was k-means initialised (alpha set, centres near unit length) and its output is the
    soft-assigned residual sum of the trained weights; the whitening makes the matching-pair
    differences of the training descriptors (every pair within the positive threshold) have
    identity covariance, and the final descriptor is normalise((v - mu) P)."""
    from scipy.spatial.distance import pdist, squareform

    from placerec.config import config_from_dict
    from placerec.train import train

    cfg = {**CFG, "loss": {"name": "contrastive", "margin": 0.5},
           "train": {**CFG["train"], "epochs": 1, "steps_per_epoch": 4},
           "batch": {"P": 4, "K": 3, "hard_negatives": 2, "refresh_every": 4},
           "model": {"backbone": "tiny", "tiny_width": 2, "pool": "netvlad", "netvlad_clusters": 2,
                     "whitening": "learned"}}   # 32-d: fewer than the 40 frames and the 77 matching pairs
    s = train(pr_data, cfg, tmp_path, device="cpu", progress=False, sets=pr_sets)
    h = s["history"][0]["loss"]
    assert np.isfinite(h) and h > 0
    m = s["model"].eval()
    nv = m.pool
    assert nv.alpha != 100.0                                   # set by the k-means initialisation
    assert float(nv.centroids.detach().norm(dim=1).max()) < 1.1         # means of unit local features (+ 4 steps)
    tr = pr_sets[0]
    x = tr.batch(np.arange(len(tr)))
    with torch.no_grad():
        f = m.forward_features(x).double().numpy()
        pooled = nv(torch.from_numpy(f).float()).double().numpy()
        y = m(x).double().numpy()
    Wc = nv.conv.weight.detach().double().numpy()[:, :, 0, 0]
    bc = nv.conv.bias.detach().double().numpy()
    cen = nv.centroids.detach().double().numpy()
    for b in (0, 17, len(tr) - 1):
        X = f[b].reshape(f.shape[1], -1).T
        X = X / np.maximum(np.linalg.norm(X, axis=1, keepdims=True), 1e-12)
        lg = X @ Wc.T + bc
        A = np.exp(lg - lg.max(1, keepdims=True))
        A /= A.sum(1, keepdims=True)
        V = A.T @ X - cen * A.sum(0)[:, None]
        V /= np.linalg.norm(V, axis=1, keepdims=True)
        np.testing.assert_allclose(pooled[b], V.reshape(-1), rtol=1e-4, atol=1e-5)
    v = pooled / np.linalg.norm(pooled, axis=1, keepdims=True)  # what the whitening was learned on
    assert m.whiten.fitted and m.whiten.kind == "learned"
    mu, P = m.whiten.mu.double().numpy(), m.whiten.P.double().numpy()
    np.testing.assert_allclose(mu, v.mean(0), atol=1e-5)
    G = squareform(pdist(tr.positions)) <= config_from_dict(cfg).data.pos_threshold_m
    i, j = np.nonzero(np.triu(G, 1))
    assert len(i) > v.shape[1] and np.linalg.matrix_rank(v[i] - v[j]) == v.shape[1] == 32
    dS = (v[i] - v[j]) @ P
    np.testing.assert_allclose(dS.T @ dS / len(dS), np.eye(P.shape[1]), atol=2e-3)
    w = (v - mu) @ P
    np.testing.assert_allclose(y, w / np.linalg.norm(w, axis=1, keepdims=True), atol=1e-4)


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
    # gallery and query disjoint (frames 0, 2 / frame 1): faiss's answer against a direct forward
    # pass and numpy/scipy distances, and recall from the poses
    from scipy.spatial.distance import cdist

    gal, qry = ps.subset([0, 2]), ps.subset([1])
    res = evaluate_sets(m, gal, {"ouster": qry}, ns=[1, 2], thresholds=[25, 10, 5, 2, 0.01], out=tmp_path / "ev")
    with torch.no_grad():
        G = torch.nn.functional.normalize(m.eval()(gal.batch([0, 1])), dim=1).numpy()
        Q = torch.nn.functional.normalize(m(qry.batch([0])), dim=1).numpy()
    np.testing.assert_allclose(np.load(tmp_path / "ev" / "gallery_embeddings.npy"), G, atol=1e-5)
    np.testing.assert_allclose(np.load(tmp_path / "ev" / "ouster_embeddings.npy"), Q, atol=1e-5)
    D = cdist(Q, G)[0]
    e = res["queries"]["ouster"]
    assert e["top1_index"].tolist() == [int(np.argmin(D))] and e["top1_distance"][0] == pytest.approx(D.min(), abs=1e-5)
    geo = np.linalg.norm(gal.positions - qry.positions[0], axis=1)
    want = [[float(geo[np.argmin(D)] <= t), float(geo.min() <= t)] for t in [25, 10, 5, 2, 0.01]]
    np.testing.assert_allclose(e["recall"], want)
    assert geo.min() > 0.01 and e["recall"][-1].tolist() == [0.0, 0.0]   # not the query frame itself
    assert (tmp_path / "ev" / "ouster_top5.png").is_file()


@pytest.mark.parametrize("name", ["tiny", "vgg16", "resnet18"])
def test_backbone_input_size_check_against_real_forward_passes(name):
    """check_input_size's smallest height / width (meta-device shapes) against real CPU forward
    passes: the minimum runs and gives a non-empty map, one pixel less raises in torch."""
    import re

    from placerec.backbones import _network, check_input_size

    net = _network(name, 1, 4).eval()

    def real_ok(h, w):
        try:
            with torch.no_grad():
                return min(net(torch.zeros(1, 1, h, w)).shape[-2:]) >= 1
        except (RuntimeError, ValueError):
            return False

    for field, shape in (("height", lambda n: (n, 64)), ("width", lambda n: (64, n))):
        try:
            check_input_size(name, 1, *shape(1), tiny_width=4, source="c.yaml")
            lo = 1
        except ConfigError as e:
            m = re.fullmatch(rf"c\.yaml: data\.{field}: expected >= (\d+) \w+ for the {name} backbone .*, got 1", str(e))
            assert m, str(e)
            lo = int(m.group(1))
        assert real_ok(*shape(lo)) and (lo == 1 or not real_ok(*shape(lo - 1))), (field, lo)
        check_input_size(name, 1, *shape(lo), tiny_width=4)  # the minimum itself passes
    assert {"tiny": lo == 16, "vgg16": lo == 32, "resnet18": lo == 1}[name]


def test_cli_refuses_a_panorama_too_small_for_the_backbone(pr_data, tmp_path):
    """train (config height), train (stored size, height null) and embed (a checkpoint's config):
    one line naming the file and field, exit 2, nothing written."""
    import yaml

    from placerec.config import config_from_dict
    from placerec.model import build_model

    cfg = {**CFG, "data": {**CFG["data"], "height": 8}}
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(cfg))
    r = _cli("placerec", "train", "--data", pr_data, "--config", tmp_path / "c.yaml", "--out", tmp_path / "run",
             "--device", "cpu", "--quiet")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines()[-1] == (f"simgen: error: {tmp_path / 'c.yaml'}: data.height: expected >= 16 "
                                                 "rows for the tiny backbone (its downsampling leaves no feature map "
                                                 "of fewer), got 8")
    assert not (tmp_path / "run").exists()
    (tmp_path / "v.yaml").write_text(yaml.safe_dump({"model": {"backbone": "vgg16"}}))  # 16 rows as scanned
    r = _cli("placerec", "train", "--data", pr_data, "--config", tmp_path / "v.yaml", "--out", tmp_path / "run",
             "--device", "cpu", "--quiet")
    assert r.returncode == 2 and "data.height: expected >= 32 rows for the vgg16 backbone" in r.stderr
    assert "got null (the panoramas' 16 rows as stored)" in r.stderr and not (tmp_path / "run").exists()
    c = config_from_dict(cfg)
    torch.save({"model": build_model(c.model, 1).state_dict(), "config": c.to_dict()}, tmp_path / "ck.pt")
    r = _cli("placerec", "embed", "--checkpoint", tmp_path / "ck.pt", "--data", pr_data, "--out", tmp_path / "e.npy",
             "--quiet", "--device", "cpu")
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert f"{tmp_path / 'ck.pt'}: data.height: expected >= 16 rows for the tiny backbone" in r.stderr
    assert not (tmp_path / "e.npy").exists()


def test_cli_bad_flags_are_one_line_errors(pr_data, tmp_path):
    """eval's --n / --thresholds / --loop-radius / --min-gap-s, train's --epochs 0 and an unreadable
    --weights file: exit 2 and one 'simgen: error: FLAG: ...' line (were tracebacks, silently
    accepted values, or a torch message over many lines)."""
    from placerec.config import config_from_dict
    from placerec.model import build_model

    c = config_from_dict(CFG)
    torch.save({"model": build_model(c.model, 1).state_dict(), "config": c.to_dict()}, tmp_path / "ck.pt")
    ev = ["placerec", "eval", "--checkpoint", tmp_path / "ck.pt", "--gallery", f"{pr_data}:gallery",
          "--query", f"{pr_data}:q1", "--quiet", "--device", "cpu", "--out", tmp_path / "ev"]
    cases = {("--n", "a,b"): "--n: expected comma-separated integers >= 1, got 'a,b'",
             ("--n", "0"): "--n: expected comma-separated integers >= 1, got '0'",
             ("--thresholds", "x"): "--thresholds: expected comma-separated distances > 0 m, got 'x'",
             ("--thresholds", "10,-5"): "--thresholds: expected comma-separated distances > 0 m, got '10,-5'",
             ("--thresholds", "nan"): "--thresholds: expected comma-separated distances > 0 m, got 'nan'",
             ("--loop-radius", "-1"): "--loop-radius: expected a distance > 0 m, got -1.0",
             ("--min-gap-s", "-3"): "--min-gap-s: expected a time >= 0 s, got -3.0"}
    for args, line in cases.items():
        r = _cli(*ev, *args)
        assert r.returncode == 2 and r.stderr.strip() == f"simgen: error: {line}", (args, r.stderr)
        assert not (tmp_path / "ev").exists()
    r = _cli(*ev, "--n", "1,2", "--thresholds", "10,5", "--loop-radius", "5", "--min-gap-s", "0")
    assert r.returncode == 0, r.stderr
    tr = ["placerec", "train", "--data", pr_data, "--out", tmp_path / "run", "--device", "cpu", "--quiet"]
    r = _cli(*tr, "--epochs", "0")
    assert r.returncode == 2 and r.stderr.strip() == "simgen: error: --epochs: expected an integer >= 1, got 0"
    r = _cli("placerec", "sweep-mix", "--real", pr_data, "--sim", pr_data, "--epochs", "-2", "--out", tmp_path / "sw")
    assert r.returncode == 2 and r.stderr.strip() == "simgen: error: --epochs: expected an integer >= 1, got -2"
    assert not (tmp_path / "sw").exists()
    (tmp_path / "t.yaml").write_text("data: {pos_threshold_m: 1.0e-6, width: 128}\nmodel: {backbone: tiny}\n")
    r = _cli(*tr, "--config", tmp_path / "t.yaml")  # was '--data.pos-threshold-m: ...', a flag that does not exist
    assert r.returncode == 2 and r.stderr.strip().splitlines()[-1] == (
        f"simgen: error: {tmp_path / 't.yaml'}: data.pos_threshold_m: no training frame has a positive within the threshold")
    (tmp_path / "junk.pt").write_bytes(b"not a torch file")
    r = _cli(*tr, "--weights", tmp_path / "junk.pt")
    last = r.stderr.strip().splitlines()[-1]
    assert r.returncode == 2 and last.startswith(f"simgen: error: {tmp_path / 'junk.pt'}: cannot read weights ("), last
    assert last.endswith(")") and "Traceback" not in r.stderr


def test_config_values_that_crashed_training_are_refused(pr_data, pr_sets, tmp_path):
    """Values the loader took and training then died on (a traceback): a panorama side of 10**12
    (torch asked for 256 TB), tiny_width 10**6 (36 TB), GeM p / lr / weight decay 1e300 (float32
    overflow), seeds numpy or torch refuse (-1, 2**70), more NetVLAD clusters than local
    features for k-means (40 frames x a 1 x 8 tiny feature map = 320), a batch.K above the training
    frames; refused naming the field, before the run folder is made."""
    from placerec.config import config_from_dict
    from placerec.train import train

    for sec, f, v, want in (("data", "height", 10 ** 12, "expected an integer in 1..16384 (pixels) or null, got 1000000000000"),
                            ("data", "width", 2 ** 63, "expected an integer in 1..16384 (pixels) or null"),
                            ("model", "gem_p", 1e300, "expected a number in (0, 100], got 1e+300"),
                            ("model", "tiny_width", 10 ** 6, "expected an integer in 1..256, got 1000000"),
                            ("train", "lr", 1e300, "expected a number in (0, 1000], got 1e+300"),
                            ("train", "weight_decay", 1e300, "expected a number in [0, 1000], got 1e+300"),
                            ("train", "seed", -1, "expected an integer in 0..2**63-1, got -1"),
                            ("train", "seed", 2 ** 70, "expected an integer in 0..2**63-1, got 1180591620717411303424"),
                            ("loss", "margin", 1e300, "expected a number in [0, 4] (descriptor distances are in "
                             "[0, 2], squared in [0, 4]), got 1e+300"),
                            ("loss", "margin", 4.5, "expected a number in [0, 4]")):
        with pytest.raises(ConfigError) as e:
            config_from_dict({sec: {f: v}})
        assert str(e.value).startswith(f"<config>: {sec}.{f}: {want}"), str(e.value)
    config_from_dict({"data": {"height": 16384}, "model": {"gem_p": 100, "tiny_width": 256},  # the bounds load
                      "train": {"lr": 1000, "weight_decay": 1000, "seed": 2 ** 63 - 1}, "loss": {"margin": 4}})
    from placerec.losses import LOSSES, PlaceRecLoss  # every loss is finite, with gradients, at the margin bound
    emb = torch.randn(12, 8, generator=torch.Generator().manual_seed(0), requires_grad=True)
    pos = torch.tensor([[3.0 * (i // 3), 0.0, 0.0] for i in range(12)])  # 4 places of 3 frames
    for name in LOSSES:
        loss = PlaceRecLoss(name, 4.0, 1.0, 1.0)(emb, pos)
        (g,) = torch.autograd.grad(loss, emb)
        assert torch.isfinite(loss) and float(loss.detach()) > 0 and torch.isfinite(g).all(), name
    cfg = {**CFG, "model": {**CFG["model"], "pool": "netvlad", "netvlad_clusters": 321}}
    with pytest.raises(ConfigError, match=r"^<config>: model\.netvlad_clusters: expected at most 320 \(the local "
                       r"features of the 40 training images k-means starts from\), got 321$"):
        train(pr_data, cfg, tmp_path / "run", device="cpu", progress=False, sets=pr_sets)
    cfg = {**CFG, "batch": {"P": 6, "K": 41}}  # 40 training frames; 10**9 drew 10**9 positives per anchor
    with pytest.raises(ConfigError, match=r"^<config>: batch\.K: expected at most 40 \(the training frames\), got 41$"):
        train(pr_data, cfg, tmp_path / "run", device="cpu", progress=False, sets=pr_sets)
    assert not (tmp_path / "run").exists()


def test_cli_train_builds_the_size_check_network_once_and_the_api_still_checks(pr_data, tmp_path, monkeypatch):
    """The panorama size is checked against the backbone (a meta-device network build) once per
    ``placerec train``: the CLI's check before the run folder is made, which ``train`` then skips
    for that size (it was built twice); ``train`` called from Python still checks (once)."""
    import yaml

    import placerec.backbones as bb
    import placerec.train as pt
    from placerec.config import config_from_dict

    class Stop(Exception):
        pass

    meta, real_network = [], bb._network

    def counting(*a, **k):
        if torch.get_default_device().type == "meta":
            meta.append(a)
        return real_network(*a, **k)

    def stop(*a, **k):  # the real model comes after every check: stop there, nothing trained
        raise Stop

    monkeypatch.setattr(bb, "_network", counting)
    monkeypatch.setattr(pt, "build_model", stop)
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(CFG))
    with pytest.raises(Stop):
        _cli("placerec", "train", "--data", pr_data, "--config", tmp_path / "c.yaml", "--out", tmp_path / "run",
             "--device", "cpu", "--quiet")
    assert meta == [("tiny", 1, 4)] and not (tmp_path / "run").exists()
    meta.clear()
    with pytest.raises(Stop):
        pt.train(pr_data, config_from_dict(CFG), tmp_path / "api", device="cpu", progress=False)
    assert meta == [("tiny", 1, 4)] and not (tmp_path / "api").exists()
    # a size other than the one the caller checked is checked again (the too-small one refused)
    meta.clear()
    small = config_from_dict({**CFG, "data": {**CFG["data"], "height": 8}})
    with pytest.raises(ConfigError, match="data.height: expected >= 16 rows for the tiny backbone"):
        pt.train(pr_data, small, tmp_path / "api", device="cpu", progress=False, size_checked=(1, 16, 128))
    assert len(meta) >= 1 and not (tmp_path / "api").exists()


def test_unknown_gallery_query_or_train_sequence_is_refused_before_training(pr_data, tmp_path):
    """A data.gallery / queries / train name the dataset does not hold: one line naming the field,
    the name and the sequences there, before anything is trained or written (a misspelt gallery
    trained a whole run and then skipped evaluation). gallery null still trains without one."""
    from placerec.config import config_from_dict
    from placerec.train import load_sets, train

    seqs = f"expected a sequence of {pr_data} (train, gallery, q1)"
    for data, line in (({"gallery": "galery"}, f"data.gallery: {seqs} or null (train without evaluation), got 'galery'"),
                       ({"queries": ["q1", "q2"]}, f"data.queries[1]: {seqs}, got 'q2'"),
                       ({"train": ["train", "trian"]}, f"data.train[1]: {seqs}, got 'trian'")):
        cfg = config_from_dict({**CFG, "data": {**CFG["data"], **data}}, "c.yaml")
        with pytest.raises(ConfigError) as e:
            train(pr_data, cfg, tmp_path / "run", device="cpu", progress=False)
        assert str(e.value) == f"c.yaml: {line}" and not (tmp_path / "run").exists()
    tr, gal, qs = load_sets(pr_data, config_from_dict({**CFG, "data": {**CFG["data"], "gallery": None,
                                                                       "queries": ["q1"]}}), progress=False)
    assert len(tr) == 40 and gal is None and qs == {}
