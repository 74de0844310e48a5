"""torch.distributed (sim.ddp): CPU sync batch norm against BatchNorm on the whole batch, and
2-process gloo training (torchrun) against one process on the same global batch, for both trainers."""
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
import yaml

from _procs import spawn_two as _spawn_two
from sim.ddp import DistContext, world_from_env


def test_context_shards_and_env(monkeypatch):
    from sim.errors import ConfigError

    c = DistContext(rank=1, world=2)
    assert c.shard(18) == slice(9, 18) and not c.is_main and c.enabled
    with pytest.raises(ConfigError, match="does not split evenly over 2"):
        c.shard(17)
    monkeypatch.setenv("WORLD_SIZE", "4")
    monkeypatch.setenv("RANK", "2")
    monkeypatch.delenv("LOCAL_RANK", raising=False)
    assert world_from_env() == (2, 4, 2)
    monkeypatch.setenv("RANK", "x")
    with pytest.raises(ConfigError, match="RANK"):
        world_from_env()


def _syncbn_worker(rank, world, port, q):
    import torch.distributed as dist

    from sim.ddp import cpu_sync_batchnorm_class

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    dist.init_process_group("gloo", rank=rank, world_size=world)
    try:
        x = torch.randn(8, 3, 5, 4, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
        bn = cpu_sync_batchnorm_class()(3).double()
        with torch.no_grad():
            bn.weight.copy_(torch.tensor([1.0, 2.0, 0.5]))
            bn.bias.copy_(torch.tensor([0.1, -0.2, 0.3]))
        xl = x[rank * 4:(rank + 1) * 4].clone().requires_grad_(True)
        y = bn(xl)
        (y * torch.arange(1, 5, dtype=torch.float64).reshape(4, 1, 1, 1) * (rank + 1)).sum().backward()
        dist.all_reduce(bn.weight.grad)
        q.put((rank, y.detach().numpy(), xl.grad.numpy(), bn.weight.grad.numpy(), bn.running_mean.numpy(),
               bn.running_var.numpy()))
    finally:
        dist.destroy_process_group()


def test_cpu_sync_batchnorm_equals_batchnorm_on_the_global_batch():
    res = dict((r[0], r[1:]) for r in _spawn_two(_syncbn_worker, 2, timeout=120))
    # reference: one BatchNorm over all 8 samples, the same weights and upstream gradient
    x = torch.randn(8, 3, 5, 4, generator=torch.Generator().manual_seed(0), dtype=torch.float64).requires_grad_(True)
    bn = torch.nn.BatchNorm2d(3).double()
    with torch.no_grad():
        bn.weight.copy_(torch.tensor([1.0, 2.0, 0.5]))
        bn.bias.copy_(torch.tensor([0.1, -0.2, 0.3]))
    y = bn(x)
    w = torch.cat([torch.arange(1, 5, dtype=torch.float64) * (r + 1) for r in range(2)]).reshape(8, 1, 1, 1)
    (y * w).sum().backward()
    np.testing.assert_allclose(np.concatenate([res[0][0], res[1][0]]), y.detach().numpy(), atol=1e-12)
    np.testing.assert_allclose(np.concatenate([res[0][1], res[1][1]]), x.grad.numpy(), atol=1e-12)
    np.testing.assert_allclose(res[0][2], bn.weight.grad.numpy(), atol=1e-12)
    for r in range(2):
        np.testing.assert_allclose(res[r][3], bn.running_mean.numpy(), atol=1e-12)
        np.testing.assert_allclose(res[r][4], bn.running_var.numpy(), atol=1e-12)


def _torchrun(args, tmp_path, n=2, timeout=300):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    # --standalone: torchrun picks a free rendezvous port itself (no window for another process to take it)
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", str(n),
           "-m", "sim.cli", *args]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env, cwd=tmp_path)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r


def _single(args, tmp_path, timeout=300):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    r = subprocess.run([sys.executable, "-m", "sim.cli", *args], capture_output=True, text=True, timeout=timeout,
                       env=env, cwd=tmp_path)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r


def _compare_weights(a, b, atol):
    worst = 0.0
    for k in a:
        if not torch.is_tensor(a[k]):
            assert a[k] == b[k], k
        elif a[k].is_floating_point() and a[k].numel():
            worst = max(worst, float((a[k].double() - b[k].double()).abs().max()))
        else:
            assert torch.equal(a[k], b[k]), k
    assert worst <= atol, worst
    return worst


@pytest.mark.slow
def test_placerec_two_process_step_equals_one_process(tmp_path):
    from test_placerec_train import CFG, RIG  # noqa: F401  (the same tiny data recipe)

    from sim.capture.rig import rig_from_dict
    from sim.generate import generate_placerec
    from test_dataset import make_town

    data = generate_placerec(make_town(), ["train", "gallery", "q1"], tmp_path / "ds", rig=rig_from_dict(RIG),
                             frames=30, capture={"mode": "distance", "interval": 2.0}, seed=0, progress=False,
                             backend="embree")
    cfg = {**CFG, "augment": {"roll": True, "erase": True},
           "train": {"epochs": 1, "steps_per_epoch": 3, "lr": 0.05, "seed": 0, "amp": False,
                     "optimizer": "sgd"}}
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg))
    base = ["placerec", "train", "--data", str(data), "--config", str(tmp_path / "cfg.yaml"), "--device", "cpu",
            "--quiet"]
    _single(base + ["--out", str(tmp_path / "one")], tmp_path)
    _torchrun(base + ["--out", str(tmp_path / "two")], tmp_path)
    a = torch.load(tmp_path / "one" / "model.pt", weights_only=False)["model"]
    b = torch.load(tmp_path / "two" / "model.pt", weights_only=False)["model"]
    from placerec.config import config_from_dict
    from placerec.model import build_model
    init = build_model(config_from_dict(cfg).model, 1, seed=0).state_dict()
    moved = max(float((a[k].double() - init[k].double()).abs().max()) for k in a
                if torch.is_tensor(a[k]) and a[k].is_floating_point() and a[k].numel())
    assert moved > 1e-3  # it trained
    _compare_weights(a, b, atol=1e-5)
    la = (tmp_path / "one" / "log.csv").read_text().splitlines()[1].split(",")
    lb = (tmp_path / "two" / "log.csv").read_text().splitlines()[1].split(",")
    assert abs(float(la[2]) - float(lb[2])) < 1e-5  # the same mean loss


def _seg_grad_worker(rank, world, port, q):
    import torch.distributed as dist

    from segmentation.model import build_model
    from segmentation.train import pixel_loss
    from sim.ddp import DistContext, wrap_model

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    dist.init_process_group("gloo", rank=rank, world_size=world)
    try:
        ctx = DistContext(rank, world, rank, "gloo")
        x, y = _seg_batch()
        m = build_model("mobilenet_v2", 2, seed=0, log=lambda s: None, dropout=0.0).double().train()
        net = wrap_model(m, ctx, torch.device("cpu"))
        sl = ctx.shard(len(x))
        pixel_loss(net(x[sl]), y[sl], ctx).backward()
        if rank == 0:
            q.put({k: p.grad.numpy().copy() for k, p in m.named_parameters()})
    finally:
        dist.destroy_process_group()


def _seg_batch():
    g = torch.Generator().manual_seed(3)
    x = torch.randn(4, 3, 64, 64, generator=g, dtype=torch.float64)
    y = (torch.rand(4, 64, 64, generator=g) > 0.5).long()
    y[1, :10] = 255  # unlabelled pixels, unevenly over the ranks
    y[3, :, :40] = 255
    return x, y


def test_segmentation_ddp_gradient_equals_one_process_float64():
    """DDP + sync BN + the sharded pixel loss: the gradient of one process on the whole batch
    (float64: in float32 a from-scratch MobileNetV2's gradient is itself only good to ~1 %)."""
    from segmentation.model import build_model
    from segmentation.train import pixel_loss

    got = _spawn_two(_seg_grad_worker, 1, timeout=420)[0]
    x, y = _seg_batch()
    m = build_model("mobilenet_v2", 2, seed=0, log=lambda s: None, dropout=0.0).double().train()
    pixel_loss(m(x), y).backward()
    scale = max(float(p.grad.abs().max()) for p in m.parameters())
    for k, p in m.named_parameters():
        np.testing.assert_allclose(got[k], p.grad.numpy(), atol=1e-9 * scale, rtol=1e-6, err_msg=k)


@pytest.mark.slow
def test_segmentation_two_process_step_equals_one_process(tmp_path):
    from test_segmentation import make_folder

    root = make_folder(tmp_path / "real", 14, seed=5)
    cfg = {"data": {"real": str(root), "size": [64, 64], "test_count": 2},
           "mix": {"real": 8, "val_fraction": 0.25},
           "model": {"encoder": "mobilenet_v2", "dropout": 0.0},
           "train": {"steps": 1, "batch": 4, "lr": 0.01, "optimizer": "sgd", "checkpoint_every": 0, "log_every": 1, "precise_bn": 0,
                     "flip": True, "device": "cpu"},
           "seed": 0}
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg))
    base = ["seg", "train", "--config", str(tmp_path / "cfg.yaml"), "--quiet"]
    _single(base + ["--out", str(tmp_path / "one")], tmp_path)
    _torchrun(base + ["--out", str(tmp_path / "two")], tmp_path)
    a = torch.load(tmp_path / "one" / "checkpoint.pt", weights_only=False)["model"]
    b = torch.load(tmp_path / "two" / "checkpoint.pt", weights_only=False)["model"]
    from segmentation.model import build_model
    init = build_model("mobilenet_v2", 2, seed=0, log=lambda s: None).state_dict()
    # one SGD step: the same update (float32 gradients of this net agree to ~1 %, see the float64 test)
    keys = [k for k in init if init[k].is_floating_point() and "running" not in k]
    da = torch.cat([(a[k] - init[k]).double().reshape(-1) for k in keys])
    db = torch.cat([(b[k] - init[k]).double().reshape(-1) for k in keys])
    assert float(da.norm()) > 1e-4
    cos = float(da @ db / (da.norm() * db.norm()))
    assert cos > 0.995 and abs(float(db.norm() / da.norm()) - 1) < 0.02, (cos, float(db.norm() / da.norm()))
    import csv
    ra = list(csv.DictReader(open(tmp_path / "one" / "train_log.csv")))
    rb = list(csv.DictReader(open(tmp_path / "two" / "train_log.csv")))
    assert len(ra) == len(rb) == 1 and abs(float(ra[0]["loss"]) - float(rb[0]["loss"])) < 1e-5
    assert (tmp_path / "one" / "selection.json").read_bytes() == (tmp_path / "two" / "selection.json").read_bytes()
    assert (tmp_path / "two" / "metrics.json").is_file() and "x 2 processes (gloo)" in (tmp_path / "two" / "train.log").read_text()
