"""Sim:real mixing for place recognition: exact ratios and nesting, per-domain positives, ratio
batches, evaluation never on training frames, and the sweep end to end (resumable)."""
import json

import numpy as np
import pytest
import torch

from sim.errors import ConfigError
from sim.io.mixing import REAL, SIM, MixSpec


def _set(n, seq, offset=0.0, seed=0, shape=(4, 16), scale=50.0):
    from placerec.data import from_arrays

    rng = np.random.default_rng(seed)
    pos = np.stack([np.arange(n) * 1.5 + offset, np.zeros(n), np.zeros(n)], 1)  # a line, 1.5 m apart
    return from_arrays(rng.uniform(1, scale, (n, *shape)).astype(np.float32), pos, max_range=80.0,
                       sequences=[seq] * n, ids=[f"{k:06d}" for k in range(n)])


def _big(n, seq, seed, scale):  # 16 x 64 panoramas (the tiny backbone's pooling needs > 4 rows)
    return _set(n, seq, seed=seed, shape=(16, 64), scale=scale)


_BN_BASE = {"model": {"backbone": "tiny", "tiny_width": 4}, "batch": {"P": 8, "K": 3},  # the bn_stats tests
            "train": {"epochs": 1, "steps_per_epoch": 2, "lr": 3e-2}, "eval": {"recall_n": [1]}}


def _pools(n_real=40, n_sim=120):
    from placerec.mix import MixPools

    return MixPools(_set(n_real, "train"), _set(n_sim, "sim_a", seed=1), _set(10, "gallery"),
                    {"q1": _set(10, "q1")}, "real", "sim")


@pytest.mark.parametrize("share", [0.0, 0.2, 0.25, 0.5, 0.75])
def test_mixed_set_counts_and_nesting(share):
    from placerec.mix import frame_keys, mixed_train_set

    pools = _pools()
    tr, dom, sel = mixed_train_set(pools, MixSpec(real=40, sim_share=share), seed=3)
    n_sim = int(round(40 * share / (1 - share)))
    assert (dom == 0).sum() == 40 and (dom == 1).sum() == n_sim == sel.count("train", SIM)
    assert abs(sel.sim_share - share) <= 1 / 80
    keys = frame_keys(tr)
    assert keys[:40] == sel.keys("train", REAL) and keys[40:] == sel.keys("train", SIM)
    # nested: the next share keeps every frame of this one
    bigger = mixed_train_set(pools, MixSpec(real=40, sim_share=min(0.75, share + 0.25)), seed=3)[2]
    assert set(sel.keys("train", SIM)) <= set(bigger.keys("train", SIM))
    assert sel.keys("train", REAL) == bigger.keys("train", REAL)
    # a fixed total: sim replaces real, both still nested
    t1 = mixed_train_set(pools, MixSpec(total=40, sim_share=0.25), seed=3)[2]
    t2 = mixed_train_set(pools, MixSpec(total=40, sim_share=0.5), seed=3)[2]
    assert (t1.count("train", REAL), t1.count("train", SIM)) == (30, 10)
    assert set(t2.keys("train", REAL)) <= set(t1.keys("train", REAL))
    assert set(t1.keys("train", SIM)) <= set(t2.keys("train", SIM))
    # images follow their keys
    where = {k: i for i, k in enumerate(frame_keys(pools.sim))}
    for j, k in enumerate(keys[40:][:5]):
        assert torch.equal(tr.images[40 + j], pools.sim.images[where[k]])


def test_sim_only_cell_is_nested_in_the_largest_share():
    from placerec.mix import MixedPKSampler, mixed_train_set
    from placerec.sweep import cell_spec, parse_shares, sim_only_count

    pools = _pools()
    shares = parse_shares("0,0.5,0.75,1")
    assert shares == [0.0, 0.5, 0.75, 1.0] and sim_only_count(shares, 40) == 120 and sim_only_count([1.0], 40) == 40
    tr, dom, sel = mixed_train_set(pools, cell_spec(1.0, real=40, sim_only=120), seed=3)
    big = mixed_train_set(pools, cell_spec(0.75, real=40), seed=3)[2]
    assert (dom == 1).all() and len(dom) == 120 and sel.count("train", REAL) == 0 and sel.sim_share == 1.0
    assert sel.keys("train", SIM) == big.keys("train", SIM)   # the same sim frames, real ones left out
    s = MixedPKSampler(tr.positions, dom, 2.0, 4, 3, seed=0)
    idx, d = s()
    assert len(idx) == 12 and (d == 1).all()
    with pytest.raises(ConfigError, match="--sim-share"):
        parse_shares("0,1.5")


def test_sim_only_count_skips_share_0_and_a_continued_sweep_keeps_it(tmp_path):
    from placerec.sweep import check_sim_only, sim_only_count

    # share 0 has no sim frame: "0,1" is real-only against `real` sim frames (it gave 0 frames,
    # so the sim-only cell was refused as "selects no training frame")
    assert sim_only_count([0.0, 1.0], 40) == 40 and sim_only_count([0.0, 0.25, 1.0], 60) == 20
    run = tmp_path / "runs" / "share1_seed0"
    run.mkdir(parents=True)
    (run / "metrics.json").write_text(json.dumps({"train": {"real": 0, "sim": 180}}))
    check_sim_only(tmp_path, 180)  # the same cell: fine
    check_sim_only(tmp_path / "new", 60)  # a new sweep: nothing to keep
    # continuing with fewer shares (0.25, 0.5, 1 -> 60 sim frames) would mix two sim-only cells
    with pytest.raises(ConfigError, match="train on 180 sim frames.*give 60"):
        check_sim_only(tmp_path, sim_only_count([0.25, 0.5, 1.0], 60))


def test_pool_too_small_is_one_line():
    from placerec.mix import mixed_train_set

    with pytest.raises(ConfigError, match="sim pool has 120"):
        mixed_train_set(_pools(), MixSpec(real=40, sim_share=0.9), seed=0)


def test_no_cross_domain_positives():
    from placerec.mining import pose_masks

    pos = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [0.0, 0, 0], [30.0, 0, 0]])
    dom = torch.tensor([0, 0, 1, 1])
    p, n = pose_masks(pos, 5.0, 5.0, dom)
    assert p.tolist() == [[False, True, False, False], [True, False, False, False],
                          [False, False, False, False], [False, False, False, False]]
    # a cross-domain pair is neither a positive nor a negative, whatever the positions
    assert n.tolist() == [[False, False, False, False], [False, False, False, False],
                          [False, False, False, True], [False, False, True, False]]
    # the explicit option: every cross-domain pair a negative (the rule before issue 15)
    p2, n2 = pose_masks(pos, 5.0, 5.0, dom, cross_domain_negatives=True)
    assert torch.equal(p2, p) and n2[0, 2] and n2[2, 0] and n2[1, 2] and n2[0, 3] and not n2[0, 1]
    from placerec.losses import PlaceRecLoss

    L = PlaceRecLoss("contrastive", 0.5, 5.0)
    t = L.tuples(torch.zeros(4, 3), pos, dom)
    assert all(dom[a] == dom[b] for a, b in zip(t[0].tolist(), t[1].tolist()))
    assert all(dom[a] == dom[b] for a, b in zip(t[2].tolist(), t[3].tolist()))


def _rotation(theta: torch.Tensor, dim: int, seed: int) -> torch.Tensor:
    """exp(theta * A) for a fixed random skew-symmetric A: an orthogonal map, differentiable in theta."""
    g = torch.Generator().manual_seed(seed)
    a = torch.randn(dim, dim, generator=g, dtype=torch.float64)
    return torch.linalg.matrix_exp(theta * (a - a.T))


@pytest.mark.parametrize("name", ["contrastive", "triplet", "hermans", "hermans_lg", "lifted"])
def test_mixed_loss_does_not_push_real_and_sim_apart(name):
    """A mixed batch: 6 real frames and 6 sim frames at the same positions, each sim frame embedded
    near its real twin (what a domain-invariant model gives). Rotating the whole sim block changes
    every real-sim distance and no within-domain one, so a loss without real-sim terms is constant
    along that path: its derivative (the gradient along the cross-domain distances) is 0. With
    cross-domain negatives (the old rule) it is not: that loss pushes the twins apart."""
    from placerec.losses import PlaceRecLoss

    g = torch.Generator().manual_seed(7)
    pos = torch.tensor([[0.0, 0, 0], [2.0, 0, 0], [4.0, 0, 0], [30.0, 0, 0], [32.0, 0, 0], [60.0, 0, 0]])
    pos = torch.cat([pos, pos])
    dom = torch.tensor([0] * 6 + [1] * 6)
    real = torch.nn.functional.normalize(torch.randn(6, 8, generator=g, dtype=torch.float64), dim=1)
    sim = torch.nn.functional.normalize(real + 0.05 * torch.randn(6, 8, generator=g, dtype=torch.float64), dim=1)

    def loss_and_slope(cross, seed, at=0.0):
        theta = torch.tensor(at, dtype=torch.float64, requires_grad=True)
        emb = torch.cat([real, sim @ _rotation(theta, 8, seed).T])
        loss = PlaceRecLoss(name, 0.5, 5.0, 10.0, cross_domain_negatives=cross)(emb, pos, dom)
        (slope,) = torch.autograd.grad(loss, theta)
        return float(loss.detach()), float(slope)

    for seed in range(3):
        base, slope = loss_and_slope(False, seed)
        assert base > 0 and abs(slope) < 1e-5, (seed, base, slope)
        # the same value and a zero slope after a finite rotation (not just a flat point)
        turned, slope2 = loss_and_slope(False, seed, 0.7)
        assert turned == pytest.approx(base, rel=1e-5) and abs(slope2) < 1e-5
        # the old rule (cross-domain negatives): the real-sim terms move the loss
        old_base, _ = loss_and_slope(True, seed)
        old_turned, _ = loss_and_slope(True, seed, 0.7)
        assert abs(old_turned - old_base) > 1e-3 * abs(old_base), (seed, old_base, old_turned)
    L = PlaceRecLoss(name, 0.5, 5.0, 10.0)
    # every mined tuple stays within one domain
    t = L.tuples(torch.cat([real, sim]).float(), pos, dom)
    pairs = [(t[0], t[1]), (t[0], t[2])] if len(t) == 3 else [(t[0], t[1]), (t[2], t[3])]
    assert len(t[0]) and all(torch.equal(dom[i], dom[j]) for i, j in pairs)


def test_sampler_respects_the_ratio_and_domains():
    from placerec.mix import MixedPKSampler, mixed_train_set

    pools = _pools()
    tr, dom, sel = mixed_train_set(pools, MixSpec(real=40, sim_share=0.3), seed=0)
    P, K = 7, 3
    s = MixedPKSampler(tr.positions, dom, 2.0, P, K, seed=5)
    share = (dom == 1).mean()
    total_sim = 0
    for b in range(50):
        idx, d = s()
        assert len(idx) == P * K and np.array_equal(d, dom[idx])
        anchors = idx[::K]
        total_sim += int((dom[anchors] == 1).sum())
        assert total_sim == int(np.floor((b + 1) * P * share + 0.5 + 1e-9))  # cumulative rounding
        for a in range(P):
            grp = idx[a * K:(a + 1) * K]
            assert len(set(dom[grp])) == 1  # positives from the anchor's own domain
            assert np.all(np.linalg.norm(tr.positions[grp] - tr.positions[grp[0]], axis=1) <= 2.0)
    # hard negatives: m per anchor from the descriptor cache, never within its threshold in position
    from placerec.mining import HardNegativeCache
    cache = HardNegativeCache(tr.positions, 3.0)
    cache.refresh(np.random.default_rng(0).normal(size=(len(tr), 8)).astype(np.float32), 0)
    s.attach_cache(cache, 2)
    idx, d = s()
    assert len(idx) == P * K + 2 * P
    for a, negs in zip(idx[:P * K:K], idx[P * K:].reshape(P, 2)):
        assert np.all(np.linalg.norm(tr.positions[negs] - tr.positions[a], axis=1) > 3.0)
        assert np.all(dom[negs] == dom[a])  # hard negatives from the anchor's own domain
    # with cross-domain negatives: the nearest descriptors of any domain (brute force)
    s_x = MixedPKSampler(tr.positions, dom, 2.0, P, K, seed=5, cross_domain_negatives=True)
    s_x.attach_cache(cache, 2)
    idx_x = s_x()[0]
    for a, negs in zip(idx_x[:P * K:K], idx_x[P * K:].reshape(P, 2)):
        far = np.flatnonzero(np.linalg.norm(tr.positions - tr.positions[a], axis=1) > 3.0)
        dist = np.linalg.norm(cache.desc[far] - cache.desc[a], axis=1)
        assert set(negs.tolist()) == set(far[np.argsort(dist, kind="stable")[:2]].tolist())
    s.attach_cache(None, 0)
    st = s.state_dict()
    nxt = s()
    s2 = MixedPKSampler(tr.positions, dom, 2.0, P, K, seed=99)
    s2.load_state_dict(st)
    assert np.array_equal(s2()[0], nxt[0])


def test_eval_never_sees_training_frames(tmp_path):
    from placerec.config import config_from_dict
    from placerec.mix import load_pools

    ds = _tiny_datasets(tmp_path)
    cfg = config_from_dict({"data": {"train": ["train", "gallery"], "gallery": "gallery", "width": 64}})
    with pytest.raises(ConfigError, match="both a training and an evaluation traversal"):
        load_pools(ds["real"], ds["sim"], cfg, progress=False)
    cfg = config_from_dict({"data": {"train": ["train"], "gallery": "gallery", "width": 64}})
    pools = load_pools(ds["real"], ds["sim"], cfg, progress=False)
    from placerec.mix import frame_keys
    train = set(frame_keys(pools.real))
    held = set(frame_keys(pools.gallery)) | set(frame_keys(pools.queries["q1"]))
    assert not train & held and set(pools.queries) == {"q1"}
    assert set(pools.sim.sequences) == {"sim_a"}
    # gallery and queries from a separate real dataset (--real-eval), training traversals from --real
    cfg = config_from_dict({"data": {"train": ["sim_a"], "gallery": "gallery", "width": 64}})
    import shutil
    copy = shutil.copytree(ds["sim"], tmp_path / "sim_copy")  # --sim the --real folder itself is refused (below)
    other = load_pools(copy, ds["sim"], cfg, eval_dir=ds["real"], progress=False)
    assert set(other.real.sequences) == {"sim_a"} and set(other.gallery.sequences) == {"gallery"}
    assert set(other.queries) == {"train", "q1"}  # every other sequence of the evaluation dataset


def test_a_sim_pool_holding_the_evaluated_traversals_is_refused_before_anything_is_written(tmp_path):
    """--sim the same folder as the real (or --real-eval) dataset: its gallery and queries would be
    sim training frames. Refused up front (it used to write sweep.json, train a cell, then refuse)."""
    from placerec.config import config_from_dict
    from placerec.mix import load_pools
    from placerec.sweep import run_sweep

    ds = _tiny_datasets(tmp_path)
    cfg = config_from_dict({"data": {"train": ["train"], "gallery": "gallery", "width": 64},
                            "model": {"backbone": "tiny", "tiny_width": 4}, "batch": {"P": 4, "K": 3},
                            "train": {"epochs": 1, "steps_per_epoch": 1}, "eval": {"recall_n": [1]}})
    with pytest.raises(ConfigError, match=r"^--sim-sequences: expected sequences the evaluation does not read, got "
                       r"q1 \(the real gallery"):
        load_pools(ds["real"], ds["real"], cfg, sim_sequences=["q1"], progress=False)
    # session 9: --sim the --real folder itself (the same frames as real and as sim) was accepted with
    # --sim-sequences train, and refused without it only for the evaluated traversals
    with pytest.raises(ConfigError, match=r"^--sim: expected a dataset other than --real .*, the --real dataset "
                       r"itself: train would be real and sim training frames at once$"):
        run_sweep(ds["real"], ds["real"], cfg, tmp_path / "sw", [0.0, 0.5], 1, progress=False, log=lambda s: None)
    assert not (tmp_path / "sw").exists()
    with pytest.raises(ConfigError, match=r"^--sim-sequences: expected traversals other than the real training ones "
                       r"\(data.train of --real; their frames would be both real and sim\), got train$"):
        run_sweep(ds["real"], ds["real"], cfg, tmp_path / "sw", [0.0, 0.5], 1, sim_sequences=["train", "q1"],
                  progress=False, log=lambda s: None)
    assert not (tmp_path / "sw").exists()
    # --real-eval is the folder evaluated on: --sim the same folder, --real another one
    cfg2 = config_from_dict({"data": {"train": ["sim_a"], "gallery": "gallery", "queries": ["train"], "width": 64}})
    with pytest.raises(ConfigError, match=r"^--sim: .*whose train, gallery are the real gallery / queries$"):
        load_pools(ds["sim"], ds["real"], cfg2, eval_dir=ds["real"], progress=False)
    assert set(load_pools(ds["sim"], ds["real"], cfg2, sim_sequences=["q1"], eval_dir=ds["real"],
                          progress=False).sim.sequences) == {"q1"}  # a traversal nothing evaluates on is fine


def test_same_named_traversals_of_another_dataset_are_not_evaluation_frames():
    """The evaluation-frame invariant compares keys only within the dataset evaluated on: a sim
    set made with the real one's traversal names ('q1/000003' in both) is not a leak."""
    from placerec.mix import MixPools, evaluated_in_training, frame_keys

    sim_q1 = _set(10, "q1", seed=1)
    keys = frame_keys(_set(5, "train")) + frame_keys(sim_q1)
    doms = [0] * 5 + [1] * 10
    for sim_dir, leaks in (("sim", []), ("real", frame_keys(sim_q1))):
        pools = MixPools(_set(5, "train"), sim_q1, _set(10, "gallery"), {"q1": _set(10, "q1")}, "real", sim_dir)
        assert evaluated_in_training(pools, keys, doms) == leaks
    pools = MixPools(_set(5, "gallery"), sim_q1, _set(10, "gallery"), {"q1": _set(10, "q1")}, "real", "sim")
    assert evaluated_in_training(pools, frame_keys(pools.real), [0] * 5) == frame_keys(pools.real)


_DS = {}


def _tiny_datasets(tmp_path):
    if _DS:
        return _DS
    from test_dataset import make_town
    from test_placerec_train import RIG

    from sim.capture.rig import rig_from_dict
    from sim.generate import generate_placerec

    root = tmp_path.parent / "pr_mix_data"
    cap = {"mode": "distance", "interval": 2.0}
    noisy = {**RIG, "sensors": [{**RIG["sensors"][0], "spec": {**RIG["sensors"][0]["spec"],
                                                                "noise": {"range_sigma_m": 0.03, "dropout_base": 0.01}}}]}
    _DS["real"] = generate_placerec(make_town(1), ["train", "gallery", "q1"], root / "real", rig=rig_from_dict(noisy),
                                    frames=30, capture=cap, seed=1, progress=False, backend="embree")
    _DS["sim"] = generate_placerec(make_town(0), ["sim_a"], root / "sim", rig=rig_from_dict(RIG), frames=60,
                                   capture=cap, seed=2, progress=False, backend="embree")
    return _DS


def test_appended_validation_traversals_keep_the_earlier_bytes(tmp_path):
    """demo-mix adds its validation queries after train/gallery/q1: those stay as they were."""
    import sim.dataset
    from test_dataset import make_town
    from test_placerec_train import RIG

    from placerec.demo import QUERIES, REAL_TRAVERSALS, demo_config, sim_dir_name
    from sim.capture.rig import rig_from_dict
    from sim.generate import generate_placerec

    assert REAL_TRAVERSALS[:3] == ("train", "gallery", "q1") and set(QUERIES["val"]) == set(REAL_TRAVERSALS[3:])
    assert demo_config(split="val").data.queries == ["v1", "v2"] and "q1" not in demo_config(split="val").data.queries
    assert sim_dir_name(None) == "sim" and sim_dir_name("dr-town", ["shape", "lidar"]) == "sim_dr-town_no-lidar_no-shape"
    noisy = {**RIG, "sensors": [{**RIG["sensors"][0], "spec": {**RIG["sensors"][0]["spec"],
                                                                "noise": {"range_sigma_m": 0.03, "dropout_base": 0.01}}}]}
    kw = {"rig": rig_from_dict(noisy), "frames": 3, "capture": {"mode": "distance", "interval": 2.0}, "seed": 11,
          "progress": False, "backend": "embree"}
    old = sim.dataset.open(generate_placerec(make_town(1), ["train", "gallery", "q1"], tmp_path / "a", **kw))
    new = sim.dataset.open(generate_placerec(make_town(1), list(REAL_TRAVERSALS), tmp_path / "b", **kw))
    assert new.sequences == list(REAL_TRAVERSALS)
    for q in old.sequences:
        fa, fb = old.sequence(q).frames, new.sequence(q).frames
        assert len(fa) == len(fb) == 3
        for x, y in zip(fa, fb):
            assert np.array_equal(x["lidar"].range, y["lidar"].range, equal_nan=True)
            assert np.array_equal(x.sensor_pose("lidar"), y.sensor_pose("lidar"))


@pytest.mark.slow
def test_sweep_end_to_end_and_resumable(tmp_path, capsys):
    from placerec.config import config_from_dict
    from placerec.sweep import run_sweep
    from sim.cli import main

    ds = _tiny_datasets(tmp_path)
    cfg = config_from_dict({"data": {"train": ["train"], "gallery": "gallery", "width": 64},
                            "model": {"backbone": "tiny", "tiny_width": 4}, "batch": {"P": 4, "K": 3},
                            "train": {"epochs": 1, "steps_per_epoch": 3, "lr": 3e-3}, "eval": {"recall_n": [1]}})
    out = tmp_path / "sweep"
    rows = run_sweep(ds["real"], ds["sim"], cfg, out, [0.0, 0.5, 1.0], 2, progress=False, log=lambda s: None)
    assert len(rows) == 6 and {r["sim_share"] for r in rows} == {0.0, 0.5, 1.0}
    assert {(r["real"], r["sim"]) for r in rows} == {(30, 0), (30, 30), (0, 30)} and {r["query"] for r in rows} == {"q1"}
    assert (out / "results.png").stat().st_size > 10_000
    text = (out / "results.csv").read_text()
    assert text.splitlines()[0].startswith("sim_share,seed,real,sim,query,r@1_25m")
    m = json.loads((out / "runs" / "share0.5_seed1" / "metrics.json").read_text())
    assert m["train"] == {"real": 30, "sim": 30}
    # every recall in metrics.json equals one recomputed by brute force from the run's saved
    # embeddings (themselves the saved model's forward pass) and the frames' positions
    from scipy.spatial.distance import cdist

    from placerec.evaluate import embed
    from placerec.mix import load_pools
    from placerec.train import load_model

    run = out / "runs" / "share0.5_seed1"
    G, Q = np.load(run / "eval" / "gallery_embeddings.npy"), np.load(run / "eval" / "q1_embeddings.npy")
    pools = load_pools(ds["real"], ds["sim"], cfg, progress=False)
    model, _ = load_model(run / "model.pt")
    np.testing.assert_allclose(G, embed(model, pools.gallery), atol=1e-5)
    np.testing.assert_allclose(Q, embed(model, pools.queries["q1"]), atol=1e-5)
    top1 = np.argmin(cdist(Q, G), axis=1)
    geo = np.linalg.norm(pools.gallery.positions[top1] - pools.queries["q1"].positions, axis=1)
    for t in cfg.test_thresholds():
        assert m["queries"]["q1"][f"r@1_{t:g}m"] == pytest.approx(np.mean(geo <= t), abs=1e-6), t
    sel = json.loads((out / "runs" / "share0.5_seed1" / "selection.json").read_text())
    assert all(k.startswith("train/") for d, k in sel["train"] if d == "real")
    # resumable: a finished sweep is not retrained; a removed cell is redone identically
    stamp = (out / "runs" / "share0_seed0" / "metrics.json").stat().st_mtime_ns
    gone = (out / "runs" / "share0.5_seed0" / "metrics.json")
    before = json.loads(gone.read_text())
    gone.unlink()
    (out / "runs" / "share0.5_seed0" / "checkpoint_last.pt").unlink()
    (out / "runs" / "share0.5_seed0" / "model.pt").unlink()
    rows2 = run_sweep(ds["real"], ds["sim"], cfg, out, [0.0, 0.5, 1.0], 2, progress=False, log=lambda s: None)
    assert (out / "runs" / "share0_seed0" / "metrics.json").stat().st_mtime_ns == stamp
    assert json.loads(gone.read_text()) == before and rows2 == rows
    # continuing with other shares that change the sim-only cell (10 sim frames, not 30) is refused
    # before anything is trained or written
    sweep_json = (out / "sweep.json").read_bytes()
    with pytest.raises(ConfigError, match="sim-only"):
        run_sweep(ds["real"], ds["sim"], cfg, out, [0.25, 1.0], [2], progress=False, log=lambda s: None)
    assert not (out / "runs" / "share0.25_seed2").exists() and (out / "sweep.json").read_bytes() == sweep_json
    # train.bn_stats: real with a sim-only cell in the grid: refused up front, nothing written
    from dataclasses import replace
    with pytest.raises(ConfigError, match=r"train\.bn_stats: expected all or real-unlabeled for a sim-only run"):
        run_sweep(ds["real"], ds["sim"], replace(cfg, train=replace(cfg.train, bn_stats="real")), tmp_path / "bn",
                  [0.5, 1.0], 1, progress=False, log=lambda s: None)
    assert not (tmp_path / "bn").exists()
    # CLI: bad share is one line
    assert main(["placerec", "sweep-mix", "--real", str(ds["real"]), "--sim", str(ds["sim"]), "--sim-share", "0,1.5"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--sim-share" in err


def test_mixed_training_with_hard_negatives(tmp_path):
    from placerec.config import config_from_dict
    from placerec.mix import load_pools, train_mixed

    ds = _tiny_datasets(tmp_path)
    cfg = config_from_dict({"data": {"train": ["train"], "gallery": "gallery", "width": 64},
                            "model": {"backbone": "tiny", "tiny_width": 4}, "batch": {"P": 4, "K": 3,
                                                                                     "hard_negatives": 1, "refresh_every": 2},
                            "train": {"epochs": 1, "steps_per_epoch": 3, "lr": 3e-3}, "eval": {"recall_n": [1]}})
    pools = load_pools(ds["real"], ds["sim"], cfg, progress=False)
    m = train_mixed(pools, cfg, MixSpec(real=30, sim_share=0.5), 0, tmp_path / "run", progress=False)
    assert m["train"] == {"real": 30, "sim": 30} and "q1" in m["queries"]


def test_demo_bad_columns_is_one_line_before_anything_is_written(tmp_path, capsys, monkeypatch):
    """``placerec demo --columns 64``: the OS1-64 preset scans 512, 1024 or 2048 columns (the tiny
    backbone would take 64), refused up front: one line, exit 2, nothing written."""
    import placerec.demo as demo
    from sim.cli import main

    monkeypatch.setattr(demo, "make_mix_domains_in_child", None)  # (generating would fail the test)
    assert main(["placerec", "demo", "--columns", "64", "--out", str(tmp_path / "demo"), "--quiet"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err == ("simgen: error: --columns: options.columns: expected one of [1024, 512, 2048] "
                                 "(preset 'os1-64'), got 64\n")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("kw, msg", [
    ({"width": 15}, "--width: expected a panorama width >= 16 (the tiny backbone pools 4 times), got 15"),
    ({"height": 8}, "--height: expected a panorama height >= 16 (the tiny backbone pools 4 times), got 8"),
    ({"frames": 0}, "--frames: expected an integer >= 1, got 0"),
    ({"seeds": 0}, "--seeds: expected an integer >= 1, got 0"),
    ({"epochs": 0}, "--epochs: expected an integer >= 1, got 0"),
    ({"steps": 0}, "--steps: expected an integer >= 1, got 0"),
    ({"tiny_width": 0}, "--tiny-width: expected an integer >= 1, got 0"),
    ({"device": "cuda:7"}, "--device: expected auto or a device of this machine"),
    ({"scenario": "dr-twn"}, "--scenario: expected a scenario file or a built-in scenario"),
    ({"scenario": "dr-town", "disable": ["nope"]}, "--disable: expected a group"),
    ({"disable": ["lidar"]}, "--disable: expected --scenario with it"),
])
def test_demo_sibling_flags_are_refused_before_generating(tmp_path, monkeypatch, kw, msg):
    import placerec.demo as demo

    def never(*a, **k):
        raise AssertionError("the demo started generating")

    monkeypatch.setattr(demo, "make_mix_domains_in_child", never)
    with pytest.raises(ConfigError) as e:
        demo.run_demo_mix(tmp_path / "demo", progress=False, log=never, **kw)
    assert str(e.value).startswith(msg) and "\n" not in str(e.value)
    assert list(tmp_path.iterdir()) == []
    demo.check_demo_args(columns=512, frames=60, seeds=2, width=16, height=16, device="cpu", scenario="dr-town",
                         disable=["lidar"])  # the smallest accepted values pass


def test_bn_stats_real_uses_only_the_real_frames_and_sim_only_is_refused(tmp_path, capsys):
    """``train.bn_stats: real``: the final batch-norm running mean / unbiased variance of every layer
    equal those of its input over the REAL training frames only (brute force: hooks on a train-mode
    forward of just those frames through the same weights; one batch, P x K = every frame), while
    ``all`` equals the same over every training frame; the weights are identical; a sim-only cell and
    a bad value are one-line errors before anything is written; ``all`` leaves the config as before."""
    from dataclasses import replace

    from _bn import assert_bn_stats, assert_same_weights_but_bn_stats, bn_input_stats

    from placerec.config import config_from_dict
    from placerec.mix import MixPools, mixed_train_set, train_mixed
    from placerec.sweep import cell_spec
    from placerec.train import load_model
    from sim.cli import main

    # sim ranges drawn from another interval than the real ones: their BN statistics differ
    pools = MixPools(_big(20, "train", 0, 60), _big(30, "sim_a", 1, 20), _big(6, "gallery", 2, 60),
                     {"q1": _big(6, "q1", 3, 60)}, "real", "sim")
    base = _BN_BASE
    cfg_all = config_from_dict(base)
    assert "bn_stats" not in cfg_all.to_dict()["train"]  # the default: configs / checkpoints as before
    cfg_real = config_from_dict({**base, "train": {**base["train"], "bn_stats": "real"}})
    spec = MixSpec(real=12, sim_share=0.5)  # 12 real + 12 sim = 24 = P x K: one precise-BN batch
    tr, doms, _ = mixed_train_set(pools, spec, 0)
    models = {}
    for name, cfg in (("all", cfg_all), ("real", cfg_real)):
        train_mixed(pools, cfg, spec, 0, tmp_path / name, progress=False)
        models[name] = load_model(tmp_path / name / "model.pt")[0]
    assert_same_weights_but_bn_stats(models["all"], models["real"])  # same training
    ref_real = bn_input_stats(models["all"], lambda net: net(tr.batch(np.flatnonzero(doms == 0)), whiten=False))
    ref_all = bn_input_stats(models["all"], lambda net: net(tr.batch(np.arange(len(tr))), whiten=False))
    assert_bn_stats(models["real"], ref_real)
    assert_bn_stats(models["all"], ref_all)
    assert not np.allclose(ref_real[0][0], ref_all[0][0], rtol=1e-3)  # the two options do differ here
    # sim-only: no real training frame -> refused before the run folder exists
    with pytest.raises(ConfigError, match=r"train\.bn_stats: expected all or real-unlabeled for a sim-only run"):
        train_mixed(pools, cfg_real, cell_spec(1.0, real=12, sim_only=24), 0, tmp_path / "simonly", progress=False)
    assert not (tmp_path / "simonly").exists()
    assert replace(cfg_real.train, bn_stats="all") == cfg_all.train
    # CLI: a bad value is one line, exit 2, nothing written
    bad = tmp_path / "bad.yaml"
    bad.write_text("train: {bn_stats: sim}\n")
    assert main(["placerec", "train", "--data", str(tmp_path / "none"), "--config", str(bad),
                 "--out", str(tmp_path / "bad_out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"{bad}: train.bn_stats: expected one of all, real, real-unlabeled, got 'sim'" in err, err
    assert not (tmp_path / "bad_out").exists()


class _NoPoses:
    """Stands in for a set's positions / timestamps: any read fails the test."""

    def _read(self, *a, **k):
        raise AssertionError("a real frame's pose or timestamp was read")

    __getitem__ = __array__ = __len__ = __iter__ = _read

    def __getattr__(self, name):
        raise AssertionError(f"a real frame's pose or timestamp was read ({name})")


def test_bn_stats_real_unlabeled_takes_the_real_images_and_never_their_poses(tmp_path):
    """AdaBN for sim-only runs (``train.bn_stats: real-unlabeled``): a sim-only cell whose real pool's
    positions and timestamps fail the test when read trains; its final batch-norm running mean /
    unbiased variance equal the statistics of the 20 real pool images (brute force: hooks on a
    train-mode forward of those images through the same weights, one batch since P x K = 24), while
    ``all`` gives those of the 24 sim training frames; the weights are identical to the ``all`` run;
    training without a mix refuses the option (one line naming the file and field, nothing written)."""
    import yaml

    from _bn import assert_bn_stats, assert_same_weights_but_bn_stats, bn_input_stats

    from placerec.config import config_from_dict
    from placerec.mix import MixPools, mixed_train_set, train_mixed
    from placerec.sweep import cell_spec
    from placerec.config import load_config
    from placerec.train import load_model, train

    real = _big(20, "train", 0, 60)
    real_images = real.images.clone()
    real.positions, real.timestamps = _NoPoses(), _NoPoses()  # the labels: never to be read
    pools = MixPools(real, _big(30, "sim_a", 1, 20), _big(6, "gallery", 2, 60), {"q1": _big(6, "q1", 3, 60)},
                     "real", "sim")
    base = _BN_BASE
    spec = cell_spec(1.0, real=12, sim_only=24)  # sim only: 24 sim frames, no real one
    tr, doms, _ = mixed_train_set(pools, spec, 0)
    assert len(tr) == 24 and (doms == 1).all()
    models = {}
    for name in ("all", "real-unlabeled"):
        cfg = config_from_dict({**base, "train": {**base["train"], "bn_stats": name}})
        m = train_mixed(pools, cfg, spec, 0, tmp_path / name, progress=False)
        assert m["train"] == {REAL: 0, SIM: 24}
        models[name] = load_model(tmp_path / name / "model.pt")[0]
    assert_same_weights_but_bn_stats(models["all"], models["real-unlabeled"])  # same training
    assert real_images.dtype == torch.uint8
    ref = {name: bn_input_stats(models["all"], lambda net, x=x: net(x.float() / 255.0, whiten=False))
           for name, x in (("real-unlabeled", real_images), ("all", tr.images))}
    for name, r in ref.items():
        assert_bn_stats(models[name], r)
    assert not np.allclose(ref["real-unlabeled"][0][0], ref["all"][0][0], rtol=1e-3)  # the options differ here
    # without a mix (placerec train) there are no real frames to take: refused before anything is
    # read or written, naming the config file and the field
    cfg_file = tmp_path / "adabn.yaml"
    cfg_file.write_text(yaml.safe_dump({**base, "train": {**base["train"], "bn_stats": "real-unlabeled"}}))
    with pytest.raises(ConfigError) as e:
        train(tmp_path / "none", load_config(cfg_file), tmp_path / "plain", progress=False)
    assert str(e.value).startswith(f"{cfg_file}: train.bn_stats: expected all or real: real-unlabeled")
    assert "\n" not in str(e.value) and not (tmp_path / "plain").exists()
