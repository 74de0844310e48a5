"""DeepLabV3+ training throughput: simgen's trainer vs a plain reference loop of the same smp model.

    python tests/benchmarks/bench_seg.py                         # CPU, small: 128x128, mobilenet_v2
    python tests/benchmarks/bench_seg.py --device cuda --size 513 --encoder resnet50 --batch 16 \\
        --steps 120 --workers 8 --json /tmp/bench_seg.json        # the H100 setting

Both sides train ``smp.DeepLabV3Plus(encoder, encoder_weights=None, classes=2)`` with AdamW and
cross-entropy (bf16 autocast on CUDA) on the same synthetic images (a generic ``images/`` +
``masks/`` folder written to a temp dir, ``--images`` of them at ``--size``).

- **trainer**: :func:`segmentation.train.train_run` end to end (mixer batches, PNG decoding and
  resizing on first use then an in-memory cache, flips, seeded dropout, checkpoint at the end);
  images/s from its ``train_log.csv`` rows after the first ``--warmup`` steps.
- **reference**: the whole batch set preloaded on the device as tensors, a bare
  ``for step: forward, loss, backward, step`` loop, synchronised timing after ``--warmup`` steps.

The ratio trainer / reference is the overhead of the trainer's data path and bookkeeping.
"""
from __future__ import annotations

import argparse
import csv
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def write_data(root: Path, n: int, size: int, seed: int = 0) -> Path:
    from PIL import Image

    rng = np.random.default_rng(seed)
    (root / "images").mkdir(parents=True)
    (root / "masks").mkdir()
    yy, xx = np.mgrid[:size, :size]
    for i in range(n):
        cy, cx, r = rng.uniform(0.2, 0.8, 2).tolist() + [rng.uniform(0.1, 0.3)]
        tree = (yy / size - cy) ** 2 + (xx / size - cx) ** 2 < r * r
        img = rng.integers(40, 220, (size, size, 3)).astype(np.uint8)
        img[tree] = (np.array([40, 150, 50]) + rng.integers(-20, 20, (int(tree.sum()), 3))).clip(0, 255)
        Image.fromarray(img).save(root / "images" / f"{i:05d}.png")
        Image.fromarray(tree.astype(np.uint8) * 7).save(root / "masks" / f"{i:05d}.png")
    (root / "classes.yaml").write_text("classes: {tree: [7]}\n")
    return root


def bench_trainer(data: Path, out: Path, a) -> float:
    from segmentation.train import RunConfig, train_run

    cfg = RunConfig.from_dict({
        "data": {"real": str(data), "size": [a.size, a.size]},
        "mix": {"real": a.images, "val_fraction": 0.0},
        "model": {"encoder": a.encoder},
        "train": {"steps": a.steps, "batch": a.batch, "lr": 1e-4, "checkpoint_every": 0, "log_every": a.warmup,
                  "precise_bn": 0, "workers": a.workers, "device": a.device, "flip": True}})
    train_run(cfg, out, progress=False, echo=False)
    with open(out / "train_log.csv") as f:
        rows = [r for r in csv.DictReader(f)][1:]  # the first row holds the warm-up steps
    # a row every ``warmup`` steps (a host sync each, not every step): its images / its time
    dts = [a.warmup * a.batch / float(r["images_per_s"]) for r in rows]
    return a.warmup * a.batch * len(dts) / sum(dts)


def bench_reference(a) -> float:
    import torch
    import torch.nn.functional as F

    from segmentation.model import encoder_name, padded_deeplab_class

    dev = torch.device(a.device if a.device != "auto" else ("cuda" if torch.cuda.is_available() else "cpu"))
    g = torch.Generator().manual_seed(0)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        # the same model class as the trainer's (smp's DeepLabV3+, padded to a multiple of 16)
        model = padded_deeplab_class()(encoder_name=encoder_name(a.encoder), encoder_weights=None, classes=2).to(dev)
    cl = dev.type == "cuda"
    if cl:
        model = model.to(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, weight_decay=1e-4)
    nb = max(1, a.images // a.batch)
    xs = torch.randn(nb, a.batch, 3, a.size, a.size, generator=g).to(dev)
    ys = (torch.rand(nb, a.batch, a.size, a.size, generator=g) < 0.3).long().to(dev)
    model.train()
    t0 = None
    for s in range(a.steps):
        if s == a.warmup:
            if cl:
                torch.cuda.synchronize()
            t0 = time.perf_counter()
        x = xs[s % nb]
        if cl:
            x = x.contiguous(memory_format=torch.channels_last)
        with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=cl):
            loss = F.cross_entropy(model(x).float(), ys[s % nb])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    if cl:
        torch.cuda.synchronize()
    return a.batch * (a.steps - a.warmup) / (time.perf_counter() - t0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="auto")
    ap.add_argument("--encoder", default="mobilenet_v2")
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--images", type=int, default=32)
    ap.add_argument("--steps", type=int, default=24)
    ap.add_argument("--warmup", type=int, default=4)
    ap.add_argument("--workers", type=int, default=0)
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    import torch

    with tempfile.TemporaryDirectory() as tmp:
        data = write_data(Path(tmp) / "data", a.images, a.size)
        ref = bench_reference(a)
        tr = bench_trainer(data, Path(tmp) / "run", a)
    dev = a.device if a.device != "auto" else ("cuda" if torch.cuda.is_available() else "cpu")
    name = torch.cuda.get_device_name() if dev.startswith("cuda") else platform.processor() or platform.machine()
    res = {"device": dev, "device_name": name, "encoder": a.encoder, "size": a.size, "batch": a.batch,
           "steps": a.steps, "warmup": a.warmup, "workers": a.workers, "torch": torch.__version__,
           "reference_images_per_s": ref, "trainer_images_per_s": tr, "trainer_over_reference": tr / ref}
    print(f"| device | encoder | size | batch | reference img/s | trainer img/s | ratio |")
    print(f"|---|---|---|---|---|---|---|")
    print(f"| {name} | {a.encoder} | {a.size} | {a.batch} | {ref:.1f} | {tr:.1f} | {tr / ref:.2f} |")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
