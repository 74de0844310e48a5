"""AdaBN for segmentation (``simgen seg adapt-bn``, segmentation.adapt_bn): the re-estimated
batch-norm statistics equal a brute-force per-channel mean / unbiased variance over the given
images (every layer, and the first layer from an independent preprocessing + float64 conv), a
chunked pass equals the one-pass result, weights stay as trained, and the labels of the adaptation
images are never read (their mask files corrupt, every label read recorded)."""
from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

torch = pytest.importorskip("torch")
pytest.importorskip("segmentation_models_pytorch")

from sim.errors import ConfigError, SimgenError  # noqa: E402


def _images(root, n, seed, h=48, w=64):
    """n images with a green blob on a varied background (+ masks: blob = 7, else 3)."""
    rng = np.random.default_rng(seed)
    (root / "images").mkdir(parents=True)
    (root / "masks").mkdir()
    yy, xx = np.mgrid[:h, :w]
    for i in range(n):
        cy, cx, r = rng.uniform(10, h - 10), rng.uniform(10, w - 10), rng.uniform(6, 14)
        tree = (yy - cy) ** 2 + (xx - cx) ** 2 < r * r
        img = rng.uniform(60, 200, 3) + rng.normal(0, 12, (h, w, 3))
        img[tree] = np.array([40, 150, 50]) + rng.normal(0, 15, (int(tree.sum()), 3))
        Image.fromarray(np.clip(img, 0, 255).astype(np.uint8)).save(root / "images" / f"im{i:03d}.png")
        Image.fromarray(np.where(tree, 7, 3).astype(np.uint8)).save(root / "masks" / f"im{i:03d}.png")
    (root / "classes.yaml").write_text("classes: {tree: [7]}\n")
    return root


def _bn_inputs(model, x):
    """Every batch-norm layer's input in one eval-mode forward pass (float64 numpy)."""
    seen = {}
    bns = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    def keep(mod, a):
        seen.setdefault(mod, a[0].detach().double().numpy())  # returns None: the input is left as it is

    hooks = [b.register_forward_pre_hook(keep) for b in bns]
    model.eval()
    with torch.no_grad():
        model(x)
    for h in hooks:
        h.remove()
    return bns, seen


def _check_brute_force(model, x):
    bns, seen = _bn_inputs(model, x)
    assert len(seen) == len(bns) > 40
    for b in bns:
        a = seen[b]
        mean = a.mean(axis=(0, 2, 3))
        var = a.transpose(1, 0, 2, 3).reshape(a.shape[1], -1).var(axis=1, ddof=1)
        np.testing.assert_allclose(b.running_mean.numpy(), mean, rtol=2e-5, atol=2e-6)
        np.testing.assert_allclose(b.running_var.numpy(), var, rtol=2e-5, atol=2e-6)


def test_statistics_equal_brute_force_and_chunks_agree(tmp_path):
    from segmentation.adapt_bn import adapt_bn_stats, image_paths, load_images
    from segmentation.model import build_model

    root = _images(tmp_path / "imgs", 5, seed=1)
    paths = image_paths(root)  # the images/ subfolder of a folder-source layout: images only
    assert [p.name for p in paths] == [f"im{i:03d}.png" for i in range(5)]
    # an independent preprocessing (PIL resize to 32 x 48, then the ImageNet normalisation)
    ref = np.stack([((np.asarray(Image.open(p).convert("RGB").resize((48, 32), Image.BILINEAR), np.float64) / 255
                      - [0.485, 0.456, 0.406]) / [0.229, 0.224, 0.225]).transpose(2, 0, 1) for p in paths])
    x = load_images(paths, (32, 48))
    np.testing.assert_allclose(x, ref, atol=1e-5)
    model = build_model("mobilenet_v2", 2, seed=3, log=lambda s: None)
    params = {k: v.clone() for k, v in model.named_parameters()}
    n = adapt_bn_stats(model, x, chunk=64)
    assert n == sum(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules())
    assert all(torch.equal(v, params[k]) for k, v in model.named_parameters())  # weights untouched
    _check_brute_force(model, torch.from_numpy(x))
    # the first layer from scratch: float64 conv of the independently preprocessed images
    conv, bn0 = model.encoder.features[0][0], model.encoder.features[0][1]
    y = torch.nn.functional.conv2d(torch.from_numpy(ref), conv.weight.detach().double(), None, conv.stride,
                                   conv.padding).numpy()
    np.testing.assert_allclose(bn0.running_mean.numpy(), y.mean(axis=(0, 2, 3)), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(bn0.running_var.numpy(), y.transpose(1, 0, 2, 3).reshape(y.shape[1], -1).var(1, ddof=1),
                               rtol=1e-4, atol=1e-5)
    # chunks of 2 (one truncated pass per layer) give the same statistics
    m2 = build_model("mobilenet_v2", 2, seed=3, log=lambda s: None)
    adapt_bn_stats(m2, x, chunk=2)
    for a, b in zip(model.modules(), m2.modules()):
        if isinstance(a, torch.nn.BatchNorm2d):
            # float32 convolutions over other batch sizes: equal to rounding
            np.testing.assert_allclose(b.running_mean.numpy(), a.running_mean.numpy(), rtol=1e-4, atol=2e-5)
            np.testing.assert_allclose(b.running_var.numpy(), a.running_var.numpy(), rtol=1e-4, atol=2e-5)
    # encoder only: the decoder keeps its statistics
    m3 = build_model("mobilenet_v2", 2, seed=3, log=lambda s: None)
    dec = [b.running_var.clone() for b in m3.decoder.modules() if isinstance(b, torch.nn.BatchNorm2d)]
    assert adapt_bn_stats(m3, x, scope="encoder") < n
    assert all(torch.equal(b.running_var, d) for b, d in
               zip([b for b in m3.decoder.modules() if isinstance(b, torch.nn.BatchNorm2d)], dec))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny finished run on a folder source (4 steps; only its files matter here)."""
    from segmentation.train import RunConfig, train_run

    base = tmp_path_factory.mktemp("adabn")
    real = _images(base / "real", 18, seed=2)
    cfg = RunConfig.from_dict({"data": {"real": str(real), "size": [32, 48], "test_count": 4, "val_count": 4},
                               "mix": {"real": 10}, "model": {"encoder": "mobilenet_v2"},
                               "train": {"steps": 4, "batch": 2, "lr": 0.003, "checkpoint_every": 0,
                                         "precise_bn": 2, "device": "cpu"}, "seed": 0})
    train_run(cfg, base / "run", progress=False, echo=False)
    return base


def test_adapt_run_never_reads_the_adaptation_labels(trained, tmp_path, monkeypatch):
    import shutil

    import segmentation.data as sd
    from segmentation.adapt_bn import adapt_run, load_images
    from segmentation.model import build_model
    from segmentation.train import eval_run

    real = tmp_path / "real"
    shutil.copytree(trained / "real", real)
    run = tmp_path / "run"
    shutil.copytree(trained / "run", run)
    cfg = json.loads((run / "config.json").read_text())
    cfg["data"]["real"] = str(real)
    (run / "config.json").write_text(json.dumps(cfg))
    train_keys = [line.split("\t")[1] for line in (run / "train.txt").read_text().splitlines()]
    eval_keys = [line.split("\t")[1] for n in ("val.txt", "test.txt") for line in (run / n).read_text().splitlines()]
    # the adaptation images: the run's real training images, whose label files are now garbage
    for k in train_keys:
        (real / "masks" / f"{k}.png").write_bytes(b"not a png at all")
    lst = tmp_path / "unlabeled.txt"
    lst.write_text("# the 10 training images, no labels\n" + "".join(f"{real}/images/{k}.png\n" for k in train_keys))
    reads = []
    orig = sd._read_ids
    monkeypatch.setattr(sd, "_read_ids", lambda p: (reads.append(p.stem), orig(p))[1])
    m = adapt_run(run, lst, tmp_path / "adapted", log=lambda s: None)
    assert reads and set(reads) <= set(eval_keys) and not set(reads) & set(train_keys)  # only val/test labels
    assert m["adapt_bn"]["count"] == 10 and m["adapt_bn"]["layers_scope"] == "all"
    assert m["val"]["images"] == 4 and m["test"]["images"] == 4 and "val" in m["source_metrics"]
    rec = json.loads((tmp_path / "adapted" / "adapt_bn.json").read_text())
    assert [r["path"] for r in rec["images"]] == [f"{real}/images/{k}.png" for k in train_keys]
    # the written checkpoint holds the brute-force statistics of those images; seg eval reproduces the metrics
    model = build_model("mobilenet_v2", 2, log=lambda s: None)
    model.load_state_dict(torch.load(tmp_path / "adapted" / "checkpoint.pt", weights_only=False)["model"])
    _check_brute_force(model, torch.from_numpy(load_images([r["path"] for r in rec["images"]], (32, 48))))
    src = torch.load(run / "checkpoint.pt", weights_only=False)["model"]
    new = model.state_dict()
    assert all(torch.equal(src[k], new[k]) for k in src if "running" not in k and "num_batches" not in k)
    assert not all(torch.equal(src[k], new[k]) for k in src if "running_var" in k)
    assert eval_run(tmp_path / "adapted", split="val", progress=False)["iou"] == m["val"]["iou"]
    # the same command again: nothing rewritten
    stamps = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "adapted").iterdir()}
    assert adapt_run(run, lst, tmp_path / "adapted", log=lambda s: None) == m
    assert {p.name: p.stat().st_mtime_ns for p in (tmp_path / "adapted").iterdir()} == stamps
    # evaluation images are refused (one line), nothing written
    bad = tmp_path / "leak.txt"
    bad.write_text(f"{real}/images/{train_keys[0]}.png\n{real}/images/{eval_keys[0]}.png\n")
    with pytest.raises(ConfigError, match=r"--images: expected images outside the run's validation and test"):
        adapt_run(run, bad, tmp_path / "leak", log=lambda s: None)
    assert not (tmp_path / "leak").exists()


def test_simgen_dataset_images_without_labels(tmp_path):
    """A simgen dataset folder: its camera rgb.png files, with no semantic.png anywhere."""
    from segmentation.adapt_bn import image_paths
    from sim.io.atomic import png_bytes
    from sim.io.dataset import DatasetWriter
    from sim.layers import LayerTable

    w = DatasetWriter(tmp_path / "ds", {"scene": {"name": "t"}, "layers": LayerTable.builtin().to_json(),
                                         "rig": {"sensors": [{"name": "camera", "type": "camera"}]}})
    for k in range(3):
        w.write_frame(k, {"pose": np.eye(4).tolist(), "sensors": {"camera": {
            "kind": "camera", "dir": f"frames/{k:06d}/camera", "world_from_sensor": np.eye(4).tolist()}}},
            {"camera/rgb.png": png_bytes(np.full((8, 8, 3), 40 * k, np.uint8))})
    w.finish(3)
    paths = image_paths(tmp_path / "ds")
    assert [p.relative_to(tmp_path / "ds").as_posix() for p in paths] == [
        f"frames/{k:06d}/camera/rgb.png" for k in range(3)]


def test_cli_errors_are_one_line(trained, tmp_path, capsys, monkeypatch):
    from sim.cli import main

    lst = tmp_path / "l.txt"
    lst.write_text(f"{trained}/real/images/im000.png\nmissing.png\n")
    other = tmp_path / "other"
    other.mkdir()
    (other / "x.txt").write_text("not ours")
    cases = [(["--run", str(tmp_path), "--images", str(lst)], "--run: expected a finished seg train run folder"),
             (["--run", str(trained / "run"), "--images", str(lst)], f"{lst}: line 2: expected an existing image file"),
             (["--run", str(trained / "run"), "--images", str(tmp_path / "none")], "--images: expected an image list"),
             (["--run", str(trained / "run"), "--images", str(trained / "real"), "--chunk", "1"],
              "--chunk: expected an integer >= 2, got 1"),
             (["--run", str(trained / "run"), "--images", str(trained / "real"), "--out", str(other)],
              "not an output of simgen seg adapt-bn")]
    for argv, msg in cases:
        argv = ["seg", "adapt-bn", *argv] + ([] if "--out" in argv else ["--out", str(tmp_path / "o")])
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and err.startswith("simgen: error: ") and msg in err, err
    assert not (tmp_path / "o").exists() and sorted(p.name for p in other.iterdir()) == ["x.txt"]
    # every image is held in memory (float32 at data.size): estimated against the limit before
    n = len(list((trained / "real" / "images").glob("*.png")))
    h, w = json.loads((trained / "run" / "config.json").read_text())["data"]["size"]
    monkeypatch.setenv("SIMGEN_MEMORY_LIMIT", str(4 * n * 3 * h * w - 1))  # one byte short
    assert main(["seg", "adapt-bn", "--run", str(trained / "run"), "--images", str(trained / "real"),
                 "--out", str(tmp_path / "o")]) == 2
    monkeypatch.delenv("SIMGEN_MEMORY_LIMIT")
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("simgen: error: --images: expected images (float32 at the run's "
                                                   "data.size) within the memory limit of "), err
    assert f"(SIMGEN_MEMORY_LIMIT={4 * n * 3 * h * w - 1}), got {n} images of {h} x {w} px: about" in err, err
    assert not (tmp_path / "o").exists()
    with pytest.raises(SimgenError):  # the library call raises the same error
        from segmentation.adapt_bn import adapt_run
        adapt_run(tmp_path, lst, tmp_path / "o")
