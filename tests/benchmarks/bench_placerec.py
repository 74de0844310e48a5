"""Training throughput (images/s) of placerec's train step vs a plain reference loop of the same
model (same batch, forward, triplet loss, Adam; no sampler, augmentation or PML).

    python tests/benchmarks/bench_placerec.py [--backbone resnet50] [--height 64] [--width 512]
        [--batch 32] [--steps 20] [--device auto]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--backbone", default="resnet50")
    ap.add_argument("--height", type=int, default=64)
    ap.add_argument("--width", type=int, default=512)
    ap.add_argument("--P", type=int, default=8)
    ap.add_argument("--K", type=int, default=4)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--device", default="auto")
    a = ap.parse_args(argv)
    from placerec.augment import Augment
    from placerec.config import config_from_dict
    from placerec.data import PKSampler, from_arrays, positive_lists
    from placerec.losses import make_loss
    from placerec.model import build_model
    from placerec.train import pick_device

    dev = pick_device(a.device)
    amp = dev.type == "cuda"
    cfg = config_from_dict({"model": {"backbone": a.backbone}, "batch": {"P": a.P, "K": a.K}})
    rng = np.random.default_rng(0)
    n = 400
    pos = np.c_[np.cumsum(rng.uniform(0.5, 1.5, n)), np.zeros(n), np.zeros(n)]
    ps = from_arrays(rng.uniform(0, 80, (n, a.height, a.width)).astype(np.float32), pos, max_range=80.0)
    B = a.P * a.K

    def run(plain: bool) -> float:
        model = build_model(cfg.model, 1, seed=0).to(dev)
        opt = torch.optim.Adam(model.parameters(), 1e-4)
        scaler = torch.amp.GradScaler("cuda", enabled=amp)
        loss_fn = make_loss(cfg.loss, 5.0)
        sampler = PKSampler(positive_lists(pos, 5.0), a.P, a.K, seed=0)
        aug = Augment(cfg.augment, torch.Generator().manual_seed(0))
        xs = ps.batch(np.arange(B), dev)
        for k in range(a.steps + 3):
            if k == 3:
                if dev.type == "cuda":
                    torch.cuda.synchronize()
                t0 = time.perf_counter()
            if plain:  # fixed triplets (anchor k, positive k+1, negative k + B/2) of one fixed batch
                with torch.autocast(dev.type, enabled=amp):
                    e = model(xs, whiten=False).float()
                i = torch.arange(B // 2, device=dev)
                loss = torch.relu((e[i] - e[i + 1 - (i == B // 2 - 1).long() * 2]).pow(2).sum(1)
                                  - (e[i] - e[i + B // 2]).pow(2).sum(1) + 0.1).mean()
            else:
                idx = sampler.sample()
                x = aug(ps.batch(idx, dev))
                with torch.autocast(dev.type, enabled=amp):
                    e = model(x, whiten=False)
                loss = loss_fn(e.float(), torch.from_numpy(pos[idx]))
            opt.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            scaler.step(opt)
            scaler.update()
        if dev.type == "cuda":
            torch.cuda.synchronize()
        return a.steps * B / (time.perf_counter() - t0)

    ref = run(True)
    ours = run(False)
    print(f"device {dev}, {a.backbone}, batch {B} x 1 x {a.height} x {a.width}, AMP {amp}")
    print(f"plain reference loop: {ref:9.1f} images/s")
    print(f"placerec train step:  {ours:9.1f} images/s  ({ours / ref:.2f}x)")


if __name__ == "__main__":
    main()
