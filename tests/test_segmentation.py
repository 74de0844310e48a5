"""Segmentation: IoU against independent computations, dataset adapters on tiny synthetic folders
(ADE20K, Cityscapes, generic, simgen), corrupt files reported and skipped, a tiny training run that
learns, and resume == uninterrupted."""
from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

torch = pytest.importorskip("torch")
pytest.importorskip("segmentation_models_pytorch")

from sim.errors import ConfigError  # noqa: E402
from segmentation.data import (ClassMap, FolderSource, ade20k_decode, open_source, scan,  # noqa: E402
                               write_prepared)
from segmentation.train import (RunConfig, confusion_matrix, evaluate, iou_from_confusion,  # noqa: E402
                                train_run)


# ---------------------------------------------------------------------------------------------
# synthetic data
# ---------------------------------------------------------------------------------------------
def _scene(rng, h=48, w=64):
    """An image with a 'tree' blob (greenish, textured) on a varied background; its mask."""
    yy, xx = np.mgrid[:h, :w]
    cy, cx, r = rng.uniform(10, h - 10), rng.uniform(10, w - 10), rng.uniform(6, 14)
    tree = (yy - cy) ** 2 + (xx - cx) ** 2 < r * r
    bg = rng.uniform(60, 200, 3)
    img = np.empty((h, w, 3), np.float64)
    img[:] = bg + rng.normal(0, 12, (h, w, 3))
    img[tree] = np.array([40, 150, 50]) + rng.normal(0, 15, (int(tree.sum()), 3))
    return np.clip(img, 0, 255).astype(np.uint8), tree


def make_folder(root, n, seed=0, tree_id=7, other_id=3, corrupt=False, empty=1):
    rng = np.random.default_rng(seed)
    (root / "images").mkdir(parents=True)
    (root / "masks").mkdir()
    for i in range(n):
        img, tree = _scene(rng)
        m = np.full(tree.shape, other_id, np.uint8)
        if i >= empty:
            m[tree] = tree_id
        else:  # no tree visible: dropped by the post-processing
            img, _ = _scene(rng)
        Image.fromarray(img).save(root / "images" / f"im{i:03d}.png")
        Image.fromarray(m).save(root / "masks" / f"im{i:03d}.png")
    if corrupt:
        (root / "images" / "bad.png").write_bytes(b"\x89PNG\r\n\x1a\nnot really a png")
        Image.fromarray(np.zeros((48, 64), np.uint8)).save(root / "masks" / "bad.png")
    (root / "classes.yaml").write_text(f"classes: {{tree: [{tree_id}]}}\nignore: [255]\n")
    return root


def test_iou_against_numpy_and_torchmetrics():
    from torchmetrics.classification import MulticlassJaccardIndex

    rng = np.random.default_rng(0)
    C = 4
    pred = rng.integers(0, C, (3, 20, 30))
    gt = rng.integers(0, C, (3, 20, 30))
    gt[0, :5] = 255  # ignored
    cm = confusion_matrix(torch.from_numpy(pred), torch.from_numpy(gt), C).numpy()
    iou = iou_from_confusion(cm)
    ok = gt != 255
    ref = []  # independent: set counting per class
    for c in range(C):
        p, g = (pred == c) & ok, (gt == c) & ok
        ref.append((p & g).sum() / (p | g).sum())
    np.testing.assert_allclose(iou, ref, rtol=1e-12)
    tm = MulticlassJaccardIndex(num_classes=C, average=None, ignore_index=255)
    np.testing.assert_allclose(iou, tm(torch.from_numpy(pred), torch.from_numpy(gt)).numpy(), rtol=1e-6)
    # a class absent from truth and prediction is NaN, not 0 or 1
    assert np.isnan(iou_from_confusion(np.array([[5, 0], [0, 0]]))[1])


def test_ade20k_decode_and_adapter(tmp_path):
    ids = np.array([[0, 1, 255, 256], [2978, 3687, 12, 300]])
    rgb = np.zeros(ids.shape + (3,), np.uint8)
    rgb[..., 0] = (ids // 256) * 10
    rgb[..., 1] = ids % 256
    np.testing.assert_array_equal(ade20k_decode(rgb), ids)
    rng = np.random.default_rng(1)
    d = tmp_path / "ade" / "images" / "training" / "a" / "forest"
    d.mkdir(parents=True)
    for i in range(3):
        img, tree = _scene(rng)
        cls = np.where(tree, 2978, 12) if i else np.full(tree.shape, 12)
        seg = np.zeros(tree.shape + (3,), np.uint8)
        seg[..., 0], seg[..., 1] = (cls // 256) * 10, cls % 256
        Image.fromarray(img).save(d / f"ADE_train_{i:08d}.jpg")
        Image.fromarray(seg).save(d / f"ADE_train_{i:08d}_seg.png")
        Image.fromarray(seg).save(d / f"ADE_train_{i:08d}_parts_1.png")  # ignored
    (tmp_path / "ade" / "objects.txt").write_text("Idx\tName\n2978\ttree\n12\tperson, individual\n")
    src = open_source(str(tmp_path / "ade"))
    assert src.kind == "ade20k" and len(src.samples()) == 3
    cm = ClassMap.for_source(src, ["tree"])
    assert cm.ids == [[2978]] and cm.names == ["not-tree", "tree"]
    rep = scan(src, cm)
    assert len(rep.kept) == 2 and len(rep.no_target) == 1 and not rep.problems
    with pytest.raises(ConfigError, match="no class 'car'"):
        ClassMap.for_source(src, ["car"])


def test_cityscapes_adapter(tmp_path):
    rng = np.random.default_rng(2)
    for split, n in (("train", 3), ("val", 2)):
        for i in range(n):
            img, tree = _scene(rng)
            a = tmp_path / "leftImg8bit" / split / "aachen"
            g = tmp_path / "gtFine" / split / "aachen"
            a.mkdir(parents=True, exist_ok=True)
            g.mkdir(parents=True, exist_ok=True)
            Image.fromarray(img).save(a / f"aachen_{i:06d}_000019_leftImg8bit.png")
            Image.fromarray(np.where(tree, 21, 7).astype(np.uint8)).save(g / f"aachen_{i:06d}_000019_gtFine_labelIds.png")
    src = open_source({"path": str(tmp_path), "split": "val"})
    assert src.kind == "cityscapes" and len(src.samples()) == 2
    cm = ClassMap.for_source(src, ["tree"])  # tree = vegetation (21)
    rgb, lab = src.read(src.samples()[0])
    assert rgb.shape == (48, 64, 3) and set(np.unique(cm.apply(lab))) <= {0, 1}
    assert len(scan(src, cm).kept) == 2
    with pytest.raises(ConfigError, match="data.split"):
        open_source({"path": str(tmp_path), "split": "test"})


def test_folder_adapter_corrupt_file_reported_and_prepared(tmp_path):
    root = make_folder(tmp_path / "f", 5, corrupt=True)
    src = open_source(str(root))
    assert isinstance(src, FolderSource) and len(src.samples()) == 6
    cm = ClassMap.for_source(src, ["tree"])
    logged = []
    rep = scan(src, cm, log=logged.append)
    assert len(rep.kept) == 4 and rep.no_target == ["im000"]
    assert len(rep.problems) == 1 and str(root / "images" / "bad.png") in rep.problems[0]
    assert logged and "bad.png" in logged[0]
    # the reference's format: binary 8-bit greyscale masks at the training size
    out = write_prepared(src, rep.kept, cm, tmp_path / "prep", size=(32, 40))
    m = np.asarray(Image.open(out / "masks" / "im001.png"))
    assert m.dtype == np.uint8 and m.shape == (32, 40) and set(np.unique(m)) <= {0, 255}
    again = open_source(str(out))
    assert len(scan(again, ClassMap.for_source(again, ["tree"])).kept) == 4


def test_bad_source_config_is_one_line(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        open_source(str(tmp_path / "nope"))
    (tmp_path / "x").mkdir()
    with pytest.raises(ConfigError, match="cannot tell the dataset kind"):
        open_source(str(tmp_path / "x"))
    root = make_folder(tmp_path / "f", 2)
    with pytest.raises(ConfigError, match="unknown field"):
        open_source({"path": str(root), "colour": 1})
    with pytest.raises(ConfigError, match="train.batch"):
        RunConfig.from_dict({"data": {"real": str(root)}, "mix": {"real": 2}, "train": {"batch": 1}})


def test_simgen_adapter(tmp_path):
    """A simgen camera dataset through sim.dataset (layer groups as targets)."""
    from sim.io.dataset import DatasetWriter
    from sim.io.atomic import png_bytes
    from sim.layers import LayerTable

    lt = LayerTable.builtin()
    tree_ids = lt.group_ids("tree")
    w = DatasetWriter(tmp_path / "ds", {"scene": {"name": "t"}, "layers": lt.to_json(),
                                         "rig": {"sensors": [{"name": "camera", "type": "camera"}]}})
    rng = np.random.default_rng(3)
    for k in range(3):
        img, tree = _scene(rng)
        sem = np.where(tree, tree_ids[k % len(tree_ids)], 0).astype(np.uint8) if k else np.zeros(tree.shape, np.uint8)
        w.write_frame(k, {"pose": np.eye(4).tolist(), "sensors": {"camera": {"kind": "camera", "dir": f"frames/{k:06d}/camera",
                                                                              "world_from_sensor": np.eye(4).tolist()}}},
                      {"camera/rgb.png": png_bytes(img), "camera/semantic.png": png_bytes(sem)})
    w.finish(3)
    src = open_source(str(tmp_path / "ds"))
    assert src.kind == "simgen" and [s.key for s in src.samples()] == ["000000", "000001", "000002"]
    cm = ClassMap.for_source(src, ["tree"])
    assert cm.ids == [sorted(tree_ids)]
    assert scan(src, cm).kept == ["000001", "000002"]


# ---------------------------------------------------------------------------------------------
# training
# ---------------------------------------------------------------------------------------------
def _cfg(root, sim_root=None, steps=40, **train):
    d = {"data": {"real": str(root), "size": [48, 64], "test_count": 4},
         "mix": {"real": 16, "val_fraction": 0.25},
         "model": {"encoder": "mobilenet_v2"},
         "train": {"steps": steps, "batch": 4, "lr": 0.003, "checkpoint_every": 0, "log_every": 5, **train},
         "seed": 0}
    if sim_root is not None:
        d["data"]["sim"] = str(sim_root)
        d["mix"]["sim"] = 4
    return RunConfig.from_dict(d)


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    return make_folder(tmp_path_factory.mktemp("seg") / "real", 26, seed=5, corrupt=True)


def test_tiny_training_learns(data_root, tmp_path):
    cfg = _cfg(data_root)
    res = train_run(cfg, tmp_path / "run", progress=False, echo=False)
    rows = [json.loads(json.dumps(r)) for r in _rows(tmp_path / "run" / "train_log.csv")]
    assert float(rows[-1]["loss"]) < 0.7 * float(rows[0]["loss"])
    # IoU on its own training images beats the best trivial predictor (everything "tree")
    from segmentation.train import prepare_pools
    from sim.io.mixing import Selection

    pools = prepare_pools(cfg.data, log=lambda s: None, progress=False)
    sel = Selection.load(tmp_path / "run")
    ds = pools.dataset_for(sel.train, cfg.data.size)
    from segmentation.model import build_model
    model = build_model("mobilenet_v2", 2, log=lambda s: None)
    model.load_state_dict(torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)["model"])
    m = evaluate(model, ds, 2)
    labels = np.stack([ds.arrays(i)[1] for i in range(len(ds))])
    trivial = (labels == 1).mean()  # IoU of predicting "tree" everywhere
    assert m["iou"][1] > trivial + 0.15, (m["iou"], trivial)
    assert res.metrics["test"]["images"] == 4 and res.metrics["selection"]["train"]["real"] == 16
    log = (tmp_path / "run" / "train.log").read_text()
    assert "from scratch" in log and "bad.png" in log
    # a finished run is not retrained: no training step runs (the loss would raise) and no file is rewritten
    import segmentation.train as st
    files = sorted(p for p in (tmp_path / "run").rglob("*") if p.is_file())
    stamps = {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in files}

    def no_training(*a, **k):
        raise AssertionError("a finished run was trained again")

    orig = st.pixel_loss
    st.pixel_loss = no_training
    try:
        again = train_run(cfg, tmp_path / "run", progress=False, echo=False)
    finally:
        st.pixel_loss = orig
    assert again.metrics == res.metrics
    assert sorted(p for p in (tmp_path / "run").rglob("*") if p.is_file()) == files
    assert all((p.stat().st_mtime_ns, p.read_bytes()) == stamps[p] for p in files)
    # another config in the same folder is refused
    with pytest.raises(ConfigError, match="another config"):
        train_run(_cfg(data_root, steps=41), tmp_path / "run", progress=False, echo=False)


def _rows(path):
    import csv
    with open(path) as f:
        return list(csv.DictReader(f))


def test_resume_equals_uninterrupted(data_root, tmp_path):
    cfg = _cfg(data_root, steps=8, flip=True, log_every=1)
    full = train_run(cfg, tmp_path / "a", progress=False, echo=False)
    part = train_run(cfg, tmp_path / "b", progress=False, echo=False, stop_at=5)
    assert part.metrics is None and part.step == 5
    done = train_run(cfg, tmp_path / "b", progress=False, echo=False)
    a = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=False)["model"]
    b = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=False)["model"]
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert full.metrics["test"] == done.metrics["test"]
    la, lb = _rows(tmp_path / "a" / "train_log.csv"), _rows(tmp_path / "b" / "train_log.csv")
    assert [r["loss"] for r in la] == [r["loss"] for r in lb]
    assert (tmp_path / "a" / "selection.json").read_bytes() == (tmp_path / "b" / "selection.json").read_bytes()
    # the same checkpoint bytes (the wall-clock images/s only in train_log.csv, read back on resume)
    assert (tmp_path / "a" / "checkpoint.pt").read_bytes() == (tmp_path / "b" / "checkpoint.pt").read_bytes()
    assert all(r["images_per_s"] not in ("", None) for r in lb)


def test_resume_under_another_cpu_thread_count_equals_uninterrupted(data_root, tmp_path):
    """torch's CPU reductions depend on its thread count: a run started with 2 threads and resumed
    with 1 (OMP_NUM_THREADS=1) ended with other bytes; here one started with 1 (fast on a loaded
    box) resumes in a process with 2. The checkpoint records the count, the resume uses it again
    (and says so), and the caller's count is given back afterwards."""
    from sim.checkpoint import THREADS_KEY

    cfg = _cfg(data_root, steps=4, log_every=1, precise_bn=2, eval_test=False)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        train_run(cfg, tmp_path / "a", progress=False, echo=False)
        train_run(cfg, tmp_path / "b", progress=False, echo=False, stop_at=2)
        assert torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=False)[THREADS_KEY] == 1
        torch.set_num_threads(2)
        train_run(cfg, tmp_path / "b", progress=False, echo=False)
        assert torch.get_num_threads() == 2  # the caller's count, not the run's
    finally:
        torch.set_num_threads(before)
    assert (tmp_path / "a" / "checkpoint.pt").read_bytes() == (tmp_path / "b" / "checkpoint.pt").read_bytes()
    assert (tmp_path / "a" / "metrics.json").read_bytes() == (tmp_path / "b" / "metrics.json").read_bytes()
    log = (tmp_path / "b" / "train.log").read_text()
    assert "CPU threads: 1" in log and "resuming with the 1 CPU thread this run started with (this process had 2" in log


def test_sim_dataset_that_is_the_real_or_test_one_is_refused(data_root, tmp_path):
    """data.sim the data.real folder (session 9: accepted; the same images drawn as real and as sim,
    real test images among the sim training ones), or the data.test folder: refused before a scan."""
    from segmentation.train import prepare_pools

    cfg = _cfg(data_root, data_root)
    with pytest.raises(ConfigError, match=r"^<config>: data.sim: expected a dataset other than data.real \(its images "
                       r"would be real and sim at once\), got "):
        prepare_pools(cfg.data, log=lambda s: None, progress=False)
    link = tmp_path / "same"
    link.symlink_to(data_root)  # another path to the same folder
    cfg = _cfg(data_root, link)
    with pytest.raises(ConfigError, match="data.sim: expected a dataset other than data.real"):
        prepare_pools(cfg.data, log=lambda s: None, progress=False)


def test_resume_threads_old_checkpoint_and_refusal(monkeypatch):
    from sim.checkpoint import THREADS_KEY, resume_threads

    lines = []
    now = torch.get_num_threads()
    resume_threads({}, "ck.pt", lines.append)  # written before the count was recorded: kept, and said
    assert torch.get_num_threads() == now and "does not record its CPU thread count" in lines[0]
    resume_threads({THREADS_KEY: now}, "ck.pt", lines.append)  # the same count: nothing to say
    assert len(lines) == 1
    monkeypatch.setattr(torch, "set_num_threads", lambda n: None)  # a torch that does not take the count
    with pytest.raises(ConfigError, match=rf"ck.pt: cpu_threads: expected torch to take the {now + 1} CPU "
                       r"thread\(s\) this run started with"):
        resume_threads({THREADS_KEY: now + 1}, "ck.pt", lines.append)


def test_local_weights_only(data_root, tmp_path):
    from segmentation.model import build_model

    m = build_model("mobilenet_v2", 2, seed=1, log=lambda s: None)
    torch.save(m.encoder.state_dict(), tmp_path / "enc.pt")
    msgs = []
    m2 = build_model("mobilenet_v2", 2, weights=tmp_path / "enc.pt", seed=2, log=msgs.append)
    assert "loaded from" in msgs[0]
    for k, v in m.encoder.state_dict().items():
        assert torch.equal(v, m2.encoder.state_dict()[k])
    torch.save({"x": torch.zeros(3)}, tmp_path / "junk.pt")
    with pytest.raises(ConfigError, match="tensors match"):
        build_model("mobilenet_v2", 2, weights=tmp_path / "junk.pt", log=lambda s: None)
    with pytest.raises(ConfigError, match="file not found"):
        build_model("mobilenet_v2", 2, weights=tmp_path / "none.pt", log=lambda s: None)


# ---------------------------------------------------------------------------------------------
# sweep + CLI
# ---------------------------------------------------------------------------------------------
def test_parse_counts():
    from segmentation.sweep import parse_counts

    assert parse_counts("0,20,...,100") == [0, 20, 40, 60, 80, 100]
    assert parse_counts("100,1000") == [100, 1000]
    for bad in ("0,20,...,90", "a,b", "", "-1"):
        with pytest.raises(ConfigError):
            parse_counts(bad)


def test_sweep_resumable(data_root, tmp_path):
    from segmentation.sweep import run_sweep

    sim_root = make_folder(tmp_path / "simf", 10, seed=9)
    cfg = _cfg(data_root, sim_root, steps=2, precise_bn=1, batch=2)
    rows = run_sweep(cfg, tmp_path / "sw", [6], [0, 3], 1, progress=False, log=lambda s: None)
    assert [(r["real"], r["sim"], r["seed"]) for r in rows] == [(6, 0, 0), (6, 3, 0)]
    assert (tmp_path / "sw" / "results.png").read_bytes()[:4] == b"\x89PNG"
    csv_rows = _rows(tmp_path / "sw" / "results.csv")
    assert len(csv_rows) == 2 and csv_rows[1]["sim_share"] == "0.333333" and "test_iou_tree" in csv_rows[0]
    # nested: the sim-3 run trains on the sim-0 run's real images
    from sim.io.mixing import Selection
    a = Selection.load(tmp_path / "sw" / "runs" / "real6_sim0_seed0")
    b = Selection.load(tmp_path / "sw" / "runs" / "real6_sim3_seed0")
    assert a.keys("train", "real") == b.keys("train", "real") and a.test == b.test
    # a second call does no work
    mtime = (tmp_path / "sw" / "runs" / "real6_sim3_seed0" / "metrics.json").stat().st_mtime_ns
    run_sweep(cfg, tmp_path / "sw", [6], [0, 3], 1, progress=False, log=lambda s: None)
    assert (tmp_path / "sw" / "runs" / "real6_sim3_seed0" / "metrics.json").stat().st_mtime_ns == mtime
    with pytest.raises(ConfigError, match="pool has"):
        run_sweep(cfg, tmp_path / "sw2", [6], [100], 1, progress=False, log=lambda s: None)


def test_cli_errors_are_one_line(tmp_path, capsys):
    import argparse

    from segmentation.cli import register
    from sim.errors import SimgenError

    ap = argparse.ArgumentParser(prog="simgen")
    register(ap.add_subparsers(dest="cmd", required=True))
    for argv in (["sweep-mix", "--real", str(tmp_path / "none"), "--real-counts", "1", "--sim-counts", "0"],
                 ["sweep-mix", "--real", str(tmp_path), "--real-counts", "1", "--sim-counts", "0,5,...,7"],
                 ["seg", "eval", "--run", str(tmp_path)]):
        args = ap.parse_args(argv)
        with pytest.raises(SimgenError) as e:
            args.fn(args)
        assert "\n" not in str(e.value)


def test_model_takes_the_reference_513_size():
    """The reference trained at 513 x 513; smp needs multiples of 16, our model pads and crops."""
    import torch

    from segmentation.model import build_model

    m = build_model("mobilenet_v2", 2, log=lambda s: None).eval()
    x = torch.rand(1, 3, 49, 37)
    with torch.no_grad():
        y = m(x)
        assert y.shape == (1, 2, 49, 37)
        # the padded part does not leak into the kept part more than through the receptive field:
        # an input already a multiple of 16 runs unpadded and gives exactly smp's output
        x16 = torch.rand(1, 3, 48, 32)
        import segmentation_models_pytorch as smp
        assert torch.equal(m(x16), smp.DeepLabV3Plus.forward(m, x16))


def test_fixed_real_validation_split(data_root, tmp_path):
    """data.val_count: real train, validation and test are disjoint; validation is real only and
    the same for every seed and mix; test and the pools are those without it; eval_test: false
    scores validation only."""
    from segmentation.train import Pools, make_selection
    from sim.io.mixing import holdout_test

    real = [f"r{i:03d}" for i in range(60)]
    sim = [f"s{i:03d}" for i in range(30)]
    pools = Pools({}, {}, {"real": real, "sim": sim}, {})

    def cfg(r, s, seed, val_count=12, **data):
        return RunConfig.from_dict({"data": {"real": "x", "test_count": 20, "val_count": val_count, **data},
                                    "mix": {"real": r, "sim": s, "val_fraction": 0.25}, "seed": seed})

    base = make_selection(cfg(20, 0, 0, val_count=None), pools)
    ref_test, rest = holdout_test(real, 20, 0)  # the hold-out without val_count
    vals = []
    for r, s, seed in ((20, 0, 0), (20, 10, 0), (0, 30, 1), (28, 5, 2)):
        sel = make_selection(cfg(r, s, seed), pools)
        tr, va, te = (set(sel.keys(x)) for x in ("train", "val", "test"))
        assert not (tr & va or tr & te or va & te)
        assert {it.domain for it in sel.val} == {"real"} and len(va) == 12
        assert sorted(te) == ref_test == sorted(base.keys("test"))
        assert set(sel.keys("train", "real")) <= set(rest) - va
        assert sel.count("train", "real") == r and sel.count("train", "sim") == s
        vals.append(sorted(va))
    assert all(v == vals[0] for v in vals)
    # nested as before: more sim keeps the real training images
    a, b = make_selection(cfg(20, 0, 0), pools), make_selection(cfg(20, 10, 0), pools)
    assert a.keys("train", "real") == b.keys("train", "real")
    with pytest.raises(ConfigError, match="data.val_count"):
        make_selection(cfg(20, 0, 0, val_count=41), pools)
    # defaults leave old configs' JSON unchanged
    j = cfg(20, 0, 0, val_count=None).to_json()
    assert "val_count" not in j["data"] and "eval_test" not in j["train"]
    # a run with the fixed split and the test split unscored
    c = RunConfig.from_dict({"data": {"real": str(data_root), "size": [48, 64], "test_count": 4, "val_count": 4},
                             "mix": {"real": 12}, "model": {"encoder": "mobilenet_v2"},
                             "train": {"steps": 2, "batch": 4, "checkpoint_every": 0, "precise_bn": 1,
                                       "eval_test": False}})
    m = train_run(c, tmp_path / "run", progress=False, echo=False).metrics
    assert "test" not in m and m["val"]["images"] == 4 and m["selection"]["val"] == {"real": 4, "sim": 0}
    assert m["selection"]["test"]["real"] == 4


# ---------------------------------------------------------------------------------------------
# model.init: whole-model initialisation (sim pretraining, then real fine-tuning)
# ---------------------------------------------------------------------------------------------
def test_model_init_copies_every_tensor(tmp_path):
    import hashlib

    from segmentation.model import build_model, load_model_init

    src = build_model("mobilenet_v2", 2, seed=1, log=lambda s: None)
    with torch.no_grad():  # running BN statistics too, not only parameters
        for m in src.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-1, 1)
    ref = {k: v.clone() for k, v in src.state_dict().items()}
    files = {"plain.pt": ref, "ddp.pt": {"module." + k: v for k, v in ref.items()},
             "checkpoint.pt": {"model": ref, "step": 7, "rows": [{"step": 7, "loss": 0.5}]}}
    for name, obj in files.items():
        torch.save(obj, tmp_path / name)
        dst = build_model("mobilenet_v2", 2, seed=2, log=lambda s: None)
        assert not torch.equal(dst.state_dict()["segmentation_head.0.weight"], ref["segmentation_head.0.weight"])
        info = load_model_init(dst, tmp_path / name)
        got = dst.state_dict()
        assert set(got) == set(ref) and info["tensors"] == len(ref)
        for k in ref:
            assert torch.equal(got[k], ref[k]), (name, k)
        assert info["sha256"] == hashlib.sha256((tmp_path / name).read_bytes()).hexdigest()


def test_model_init_bad_files_one_line_error_via_cli(data_root, tmp_path, capsys):
    from segmentation.model import build_model
    from sim.cli import main

    torch.save(build_model("mobilenet_v2", 3, seed=0, log=lambda s: None).state_dict(), tmp_path / "3cls.pt")
    torch.save(build_model("mobilenet_v2", 2, seed=0, log=lambda s: None).encoder.state_dict(), tmp_path / "enc.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a torch file at all")
    cfg = tmp_path / "seg.yaml"
    cfg.write_text(f"data: {{real: {data_root}, size: [48, 64], test_count: 4}}\nmix: {{real: 16}}\n"
                   "model: {encoder: mobilenet_v2}\ntrain: {steps: 2, batch: 4}\n")
    cases = {"none.pt": "expected an existing file", "junk.pt": "expected a torch state dict file",
             "3cls.pt": "of another shape", "enc.pt": "missing"}
    for name, why in cases.items():
        out = tmp_path / f"out_{name}"
        rc = main(["seg", "train", "--config", str(cfg), "--init", str(tmp_path / name), "--out", str(out), "--quiet"])
        err = capsys.readouterr().err
        assert rc == 2, (name, err)
        assert err.count("\n") == 1 and err.startswith(f"simgen: error: {cfg}: model.init: expected "), err
        assert why in err and f"got " in err and "Traceback" not in err, err
        assert not out.exists() or not any(out.rglob("*")), sorted(out.rglob("*"))
    both = tmp_path / "both.yaml"
    both.write_text(cfg.read_text().replace("encoder: mobilenet_v2", f"encoder: mobilenet_v2, init: {tmp_path / 'enc.pt'}, "
                                            f"weights: {tmp_path / 'enc.pt'}"))
    assert main(["seg", "train", "--config", str(both), "--out", str(tmp_path / "o2"), "--quiet"]) == 2
    assert "model.init: expected model.init or model.weights" in capsys.readouterr().err


def test_fine_tuned_run_starts_from_the_source_and_is_deterministic(data_root, tmp_path):
    from dataclasses import replace

    from segmentation.model import build_model

    from segmentation.train import prepare_pools

    base = _cfg(data_root, steps=3, precise_bn=1)
    pools = prepare_pools(base.data, log=lambda s: None, progress=False)  # shared by the runs (same data)
    src = train_run(base, tmp_path / "pre", pools=pools, progress=False, echo=False)
    ck = str(tmp_path / "pre" / "checkpoint.pt")
    ft = replace(base, model=replace(base.model, init=ck), train=replace(base.train, steps=3, lr=0.01))
    # stopped before its first step: the saved model is exactly the source's final model
    train_run(ft, tmp_path / "start", pools=pools, progress=False, echo=False, stop_at=0)
    a0 = torch.load(ck, weights_only=False)["model"]
    b0 = torch.load(tmp_path / "start" / "checkpoint.pt", weights_only=False)["model"]
    assert all(torch.equal(a0[k], b0[k]) for k in a0)
    runs = [train_run(ft, tmp_path / d, pools=pools, progress=False, echo=False) for d in ("ft1", "ft2")]
    w1, w2 = (torch.load(tmp_path / d / "checkpoint.pt", weights_only=False)["model"] for d in ("ft1", "ft2"))
    assert all(torch.equal(w1[k], w2[k]) for k in w1)
    assert runs[0].metrics == runs[1].metrics and runs[0].metrics["init"]["path"] == ck
    assert (tmp_path / "ft1" / "metrics.json").read_bytes() == (tmp_path / "ft2" / "metrics.json").read_bytes()
    ft_log = (tmp_path / "ft1" / "train.log").read_text()
    assert "model initialised from " + ck in ft_log and "trained from scratch" not in ft_log
    assert json.loads((tmp_path / "ft1" / "config.json").read_text())["model"]["init"] == ck
    # the source differs from a fresh init of the same seed (so the equality above is the init's doing);
    # a run without init keeps the config.json of older runs (no init key) and records no init
    fresh = build_model("mobilenet_v2", 2, seed=base.seed, log=lambda s: None).state_dict()
    assert not all(torch.equal(fresh[k], a0[k]) for k in a0)
    assert "init" not in json.loads((tmp_path / "pre" / "config.json").read_text())["model"]
    assert "init" not in src.metrics


def test_seg_eval_quiet_prints_only_the_result(data_root, tmp_path, capsys):
    """``seg eval --quiet`` (as the other commands' --quiet): no progress bar, no 'loaded' line,
    only the result (the same numbers as without it)."""
    from sim.cli import main

    cfg = _cfg(data_root, steps=1, batch=2, eval_test=False, precise_bn=0)
    import dataclasses
    cfg.mix = dataclasses.replace(cfg.mix, val_fraction=0.0)  # no validation pass: a fast run
    train_run(cfg, tmp_path / "run", progress=False, echo=False)
    capsys.readouterr()
    assert main(["seg", "eval", "--run", str(tmp_path / "run")]) == 0
    loud = capsys.readouterr()
    assert "loaded " in loud.err and "test: " in loud.err  # the 'loaded' line and the progress bar
    assert loud.out.startswith("test (4 images): mIoU ")
    assert main(["seg", "eval", "--run", str(tmp_path / "run"), "--quiet"]) == 0
    quiet = capsys.readouterr()
    assert quiet.err == "" and quiet.out == loud.out and quiet.out.count("\n") == 1


def test_demo_refuses_bad_counts_before_making_data(tmp_path, capsys):
    """seg demo --steps/--seeds/--workers 0: one line before the demo data is generated (--steps 0
    ran the full 60-step demo; --seeds 0 and --workers 0 were refused only after the data)."""
    from sim.cli import main

    for flag in ("--steps", "--seeds", "--workers"):
        out = tmp_path / flag.strip("-")
        assert main(["seg", "demo", flag, "0", "--out", str(out)]) == 2
        assert capsys.readouterr().err == f"simgen: error: {flag}: expected an integer >= 1, got 0\n"
        assert not out.exists()


def test_run_seed_out_of_range_is_refused():
    """A seed torch cannot take (2**64: 'Overflow when unpacking long long' from the first
    generator, a traceback) or a negative one is one ConfigError line; the bounds load."""
    from segmentation.config import RunConfig

    base = {"data": {"real": "r", "size": [64, 64]}, "mix": {"real": 4}}
    for bad in (-1, 2 ** 63, 2 ** 70):
        with pytest.raises(ConfigError, match=rf"^c\.yaml: seed: expected an integer in 0\.\.2\*\*63-1, got {bad}$"):
            RunConfig.from_dict({**base, "seed": bad}, "c.yaml")
    assert RunConfig.from_dict({**base, "seed": 2 ** 63 - 1}, "c.yaml").seed == 2 ** 63 - 1
