"""End to end on a traversal dataset: train, then recall@1 at 25/10/5/2 m per query beside the
untrained (random-init, ImageNet-free) baseline, in the layout of the reference's Table I.

    # H100 run (dataset from `simgen generate-placerec --scene town --traversals train,gallery,q1,q2,q3`)
    python tests/benchmarks/placerec_town.py --data out/town_pr --out out/placerec_town [--config cfg.yaml]
    # CPU smoke check: generates a tiny dataset and trains a tiny model for a few steps
    python tests/benchmarks/placerec_town.py --smoke --out /tmp/placerec_smoke
"""
from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

GPU_CFG = {"data": {"train": ["train"], "gallery": "gallery", "width": 512},
           "model": {"backbone": "resnet50", "pool": "gem"},
           "loss": {"name": "triplet", "margin": 0.1},
           "batch": {"P": 16, "K": 4, "hard_negatives": 2, "refresh_every": 200},
           "augment": {"roll": False, "erase": True},
           "train": {"epochs": 15, "steps_per_epoch": 200, "lr": 1e-4, "seed": 0}}

SMOKE_CFG = {"data": {"train": ["train"], "gallery": "gallery", "width": 128},
             "model": {"backbone": "tiny", "tiny_width": 4},
             "loss": {"name": "triplet", "margin": 0.3}, "batch": {"P": 6, "K": 3}, "augment": {"roll": False},
             "train": {"epochs": 2, "steps_per_epoch": 5, "lr": 3e-3}}


def _smoke_data(out: Path) -> Path:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from test_dataset import make_town
    from test_placerec_train import RIG

    from sim.capture.rig import rig_from_dict
    from sim.generate import generate_placerec

    return generate_placerec(make_town(), ["train", "gallery", "q1", "q2"], out / "data", rig=rig_from_dict(RIG),
                             frames=30, capture={"mode": "distance", "interval": 2.0}, seed=0, progress=True,
                             backend="embree", overwrite=True)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--data")
    ap.add_argument("--config", default=None)
    ap.add_argument("--out", default="out/placerec_town")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--smoke", action="store_true")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="placerec: %(message)s")
    from placerec.config import config_from_dict, load_config
    from placerec.evaluate import evaluate_sets, recall_table
    from placerec.model import build_model
    from placerec.train import load_sets, pick_device, train

    out = Path(a.out)
    data = _smoke_data(out) if a.smoke else a.data
    if data is None:
        ap.error("--data DIR (or --smoke)")
    cfg = load_config(a.config) if a.config else config_from_dict(SMOKE_CFG if a.smoke else GPU_CFG)
    dev = pick_device(a.device)
    sets = load_sets(data, cfg)
    thr = cfg.test_thresholds()
    base = build_model(cfg.model, sets[0].in_chans, seed=cfg.train.seed).to(dev)
    r0 = evaluate_sets(base, sets[1], sets[2], ns=[1], thresholds=thr, device=dev)["queries"]
    t0 = time.time()
    s = train(data, cfg, out / "run", device=dev, sets=sets, eval_figures=True)
    dt = time.time() - t0
    rows = []
    for q, e in s["eval"]["queries"].items():
        rows.append((q, f"{cfg.model.pool.upper()} {cfg.model.backbone} (no train, random init)", r0[q]["recall"][:, 0]))
        rows.append((q, f"{cfg.model.pool.upper()} {cfg.model.backbone} (trained)", e["recall"][:, 0]))
    print(f"\n{data}: trained {cfg.train.epochs} epochs x {cfg.train.steps_per_epoch} steps in {dt:.0f} s on {dev}")
    print(recall_table(rows, thr, 1))


if __name__ == "__main__":
    main()
