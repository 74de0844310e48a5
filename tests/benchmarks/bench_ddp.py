"""Place-recognition training images/s with torch.distributed: 1 vs K processes, same global batch.

    python tests/benchmarks/bench_ddp.py --procs 1,2 [--device cpu|cuda] [--backbone resnet18]
        [--P 16 --K 4] [--width 512] [--steps 60]

Each K launches ``torchrun --nproc_per_node K`` on this script (``--worker``), which trains
:func:`placerec.train.train` for one epoch of ``--steps`` steps on a synthetic in-memory panorama
set (seeded; every rank builds the same one), then times a second epoch (``log.csv`` seconds,
warm caches, cuDNN autotuned). Every rank hashes its final weights; rank 0 reports whether the
hashes agree (DDP keeps the replicas identical). Printed: images/s per K, the speed-up over K = 1,
and the agreement. On GPUs one process per GPU (NCCL, ``NCCL_NVLS_ENABLE=0``); on CPU gloo with
``OMP_NUM_THREADS = cores / K`` so every K uses the same cores.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path


def worker(a) -> None:
    import numpy as np
    import torch

    from placerec.config import config_from_dict
    from placerec.data import from_arrays
    from placerec.train import train
    from sim.ddp import init_distributed

    ctx, dev = init_distributed(a.device)
    dev = dev or torch.device(a.device)
    rng = np.random.default_rng(0)
    n = 600
    pos = np.c_[np.cumsum(rng.uniform(0.5, 1.5, n)), np.zeros(n), np.zeros(n)]
    rngs = rng.uniform(1, 80, (n, a.height, a.width)).astype(np.float32)
    tr = from_arrays(rngs, pos, max_range=80.0, sequences=["train"] * n)
    cfg = config_from_dict({"data": {"train": ["train"], "gallery": None},
                            "model": {"backbone": a.backbone, "pool": "gem"}, "loss": {"name": "triplet"},
                            "batch": {"P": a.P, "K": a.K}, "augment": {"roll": True},
                            "train": {"epochs": 2, "steps_per_epoch": a.steps, "lr": 1e-4, "seed": 0,
                                      "amp": dev.type == "cuda"}})
    out = Path(a.out)
    s = train(None, cfg, out, device=str(dev), progress=False, sets=(tr, None, {}))
    h = hashlib.sha256()
    for k, v in s["model"].state_dict().items():
        if torch.is_tensor(v):
            h.update(k.encode() + v.detach().cpu().contiguous().numpy().tobytes())
    if ctx.enabled:
        import torch.distributed as dist
        box = [None] * ctx.world
        dist.all_gather_object(box, h.hexdigest())
        hashes = box
    else:
        hashes = [h.hexdigest()]
    if ctx.is_main:
        import csv
        rows = list(csv.DictReader(open(out / "log.csv")))
        sec = float(rows[-1]["seconds"])
        B = a.P * a.K
        (out / "bench.json").write_text(json.dumps({"procs": ctx.world, "images_per_s": a.steps * B / sec,
                                                    "seconds": sec, "equal_weights": len(set(hashes)) == 1,
                                                    "device": str(dev)}))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--procs", default="1,2")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--backbone", default="resnet18")
    ap.add_argument("--P", type=int, default=16)
    ap.add_argument("--K", type=int, default=4)
    ap.add_argument("--height", type=int, default=64)
    ap.add_argument("--width", type=int, default=512)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--out", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        worker(a)
        return 0
    import torch
    cuda = a.device.startswith("cuda") or (a.device == "auto" and torch.cuda.is_available())
    cores = len(os.sched_getaffinity(0))
    res = []
    for k in [int(p) for p in a.procs.split(",")]:
        with tempfile.TemporaryDirectory() as d:
            env = {**os.environ, "NCCL_NVLS_ENABLE": "0", "PYTHONUNBUFFERED": "1"}
            if not cuda:
                env["OMP_NUM_THREADS"] = str(max(1, cores // k))
            cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", str(k),
                   __file__, "--worker", "--out", d, "--device", "cuda" if cuda else "cpu",
                   "--backbone", a.backbone, "--P", str(a.P), "--K", str(a.K), "--height", str(a.height),
                   "--width", str(a.width), "--steps", str(a.steps)]
            r = subprocess.run(cmd, capture_output=True, text=True, env=env)
            if r.returncode != 0:
                print(r.stdout[-2000:], r.stderr[-4000:])
                return 1
            res.append(json.loads((Path(d) / "bench.json").read_text()))
    base = res[0]["images_per_s"]
    print(f"placerec train, {a.backbone}, global batch {a.P * a.K} x 1 x {a.height} x {a.width}, "
          f"{'CUDA/NCCL' if cuda else f'CPU/gloo ({cores} cores)'}")
    print(f"{'procs':>5} | {'images/s':>9} | {'speed-up':>8} | weights equal across ranks")
    for r in res:
        print(f"{r['procs']:>5} | {r['images_per_s']:9.1f} | {r['images_per_s'] / base:7.2f}x | {r['equal_weights']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
