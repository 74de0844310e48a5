"""Sim streamed into training (issue 17 item 4): LiDAR panoramas/s and a training step with streamed
sim against the same step with preloaded data.

    python tests/benchmarks/bench_stream.py [--frames 96] [--workers 0,2] [--steps 12] [--models tiny@1024,tiny@256]

Part 1, panoramas/s: an OS1-64 x 1024 LiDAR-only rig (scenes/rigs/os1-64-clean.yaml) driving the
town (capture every 1 m), streamed by :class:`sim.stream.FrameStream` in this process (workers 0)
or in DataLoader workers, for three randomization scopes:

- ``neutral-town``: no randomizer, one scene for the whole stream;
- ``dr-town, fpi=inf``: every dr-town randomizer a LiDAR-only rig uses, the geometry drawn once
  for the stream (frames_per_iteration larger than the stream): per-frame LiDAR noise only;
- ``dr-town, fpi=24``: dr-town as it is, a new randomized scene (placement, shapes,
  reflectivity) every 24 frames (each costs a scene derive + a BVH build).

Rates count frames after the first one arrived (start-up, i.e. building the plan, the scene and
the first BVH, is the separate column) and are wall-clock on this machine.

Part 2, training step: placerec's trainer (:func:`placerec.train.train`; P=8, K=4, share 0.5 of
sim) on preloaded panoramas (sim frames made beforehand, :class:`placerec.mix.MixedPKSampler`)
against the same trainer with ``sim: {stream: neutral-town, share: 0.5, workers: W}``
(:mod:`placerec.stream_mix`). Step time = the second epoch's seconds / steps (the first epoch
holds start-up). ratio = preloaded step / streamed step (>= 0.9 is the issue's target).
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
RIG = str(ROOT / "scenes" / "rigs" / "os1-64-clean.yaml")
CAPTURE = {"mode": "distance", "interval": 1.0}


def _spec(scenario, frames: int, workers: int, fpi=None, seed: int = 0):
    from sim.stream_spec import stream_spec

    d = {"stream": scenario, "mode": "drive", "rig": RIG, "frames": frames, "seed": seed, "capture": CAPTURE,
         "laps": 3.0, "workers": workers, "block": 4}
    if fpi is not None:
        d["frames_per_iteration"] = fpi
    return stream_spec(d, None)


def throughput(frames: int, workers_list: list[int]) -> list[dict]:
    from sim.frame_sources import open_frame_source

    rows = []
    for name, scen, fpi in (("neutral-town", "neutral-town", None), ("dr-town, fpi=inf", "dr-town", 10 ** 6),
                            ("dr-town, fpi=24", "dr-town", None)):
        for w in workers_list:
            st = open_frame_source(_spec(scen, frames, w, fpi))
            t0 = time.perf_counter()
            t1 = c1 = None
            n = 0
            for _ in st.loader():
                n += 1
                if t1 is None:
                    t1, c1 = time.perf_counter(), time.process_time()
            t2, c2 = time.perf_counter(), time.process_time()
            st.close()
            rate = (n - 1) / (t2 - t1) if n > 1 else float("nan")
            # in-process: CPU seconds per frame (all threads), the load-independent figure
            cpu = (c2 - c1) / (n - 1) if w == 0 and n > 1 else float("nan")
            rows.append({"scope": name, "workers": w, "frames": n, "startup_s": t1 - t0, "pano_per_s": rate,
                         "cpu_ms": 1e3 * cpu})
            print(f"  {name:18s} workers {w}: {n} frames, first after {t1 - t0:.1f} s, {rate:.1f} panoramas/s"
                  + (f", {1e3 * cpu:.0f} CPU ms/frame" if w == 0 else ""), flush=True)
    return rows


def _cfg(backbone: str, width: int, steps: int, sim: dict | None) -> dict:
    d = {"data": {"train": ["train"], "gallery": None, "width": width},
         "model": {"backbone": backbone, "tiny_width": 8, "pool": "gem"}, "loss": {"name": "triplet", "margin": 0.1},
         "batch": {"P": 8, "K": 4}, "augment": {"roll": True},
         "train": {"epochs": 2, "steps_per_epoch": steps, "lr": 1e-4, "seed": 0, "eval_every": 0}}
    if sim is not None:
        d["sim"] = sim
    return d


def train_steps(steps: int, workers_list: list[int], models: list[str]) -> list[dict]:
    from placerec.config import config_from_dict
    from placerec.data import from_arrays
    from placerec.mix import MixedPKSampler
    from placerec.train import train
    from sim.frame_sources import open_frame_source

    # the "real" training set and the preloaded sim frames: panoramas made beforehand, in memory
    n_sim = 2 * steps * 4 * 4  # what 2 epochs at share 0.5 consume: P 8 x 0.5 items of K 4 frames per step
    print(f"  preloading 64 'real' and {n_sim} sim frames ...", flush=True)
    real_fr = open_frame_source(_spec("neutral-town", 64, 0, seed=11)).frames(0, 64)
    sim_fr = open_frame_source(_spec("neutral-town", n_sim, 0, seed=5)).frames(0, n_sim)

    def pset(frs, seq, width):
        lid = [f["lidar"]["lidar"] for f in frs]
        return from_arrays(np.stack([x["range"] for x in lid]), np.stack([x["world_from_sensor"][:3, 3] for x in lid]),
                           max_range=lid[0]["max_range"], sequences=[seq] * len(frs), width=width)

    import torch

    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_stream_") as tmp:
        for model in models:
            bb, _, width = model.partition("@")
            width = int(width or 1024)
            real, simset = pset(real_fr, "train", width), pset(sim_fr, "sim", width)
            both = type(real)(torch.cat([real.images, simset.images]), np.concatenate([real.positions, simset.positions]),
                              np.zeros(len(real) + len(simset)), real.sequences + simset.sequences,
                              real.ids + simset.ids, real.channels)
            doms = np.r_[np.zeros(len(real), np.int64), np.ones(len(simset), np.int64)]
            cfg = config_from_dict(_cfg(bb, width, steps, None))
            smp = MixedPKSampler(both.positions, doms, cfg.data.pos_threshold_m, 8, 4, seed=0)
            s = train(None, cfg, Path(tmp) / f"pre_{model}", sets=(both, None, {}), batch_fn=smp, progress=False)
            pre = s["history"][1]["seconds"] / steps
            print(f"  {model}: preloaded step {pre:.3f} s", flush=True)
            for w in workers_list:
                sim = {"stream": "neutral-town", "share": 0.5, "mode": "drive", "rig": RIG, "seed": 5,
                       "capture": CAPTURE, "laps": 3.0, "workers": w, "block": 1}
                cfg = config_from_dict(_cfg(bb, width, steps, sim))
                s = train(None, cfg, Path(tmp) / f"str_{model}_{w}", sets=(real, None, {}), progress=False)
                st = s["history"][1]["seconds"] / steps
                rows.append({"model": model, "workers": w, "preloaded_s": pre, "streamed_s": st, "ratio": pre / st})
                print(f"  {model}: streamed (workers {w}) step {st:.3f} s, ratio {pre / st:.2f}", flush=True)
    return rows


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=96, help="frames streamed per throughput row")
    ap.add_argument("--workers", default="0,2", help="DataLoader worker counts to measure")
    ap.add_argument("--steps", type=int, default=12, help="training steps per epoch (2 epochs)")
    ap.add_argument("--models", default="tiny@1024,tiny@256", help="backbone@panorama width, comma-separated")
    ap.add_argument("--skip-train", action="store_true")
    a = ap.parse_args(argv)
    workers = [int(x) for x in a.workers.split(",")]
    print(f"bench_stream: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}", flush=True)
    print("panoramas/s (LiDAR-only OS1-64 x 1024, town, drive):", flush=True)
    tp = throughput(a.frames, workers)
    tr = [] if a.skip_train else train_steps(a.steps, workers, a.models.split(","))
    print(f"\nload average at the end {os.getloadavg()[0]:.1f}")
    print("\n| scope | workers | frames | start-up (s) | panoramas/s (wall) | CPU ms / panorama | panoramas / CPU s |"
          "\n|---|---|---|---|---|---|---|")
    for r in tp:
        cpu = "" if r["cpu_ms"] != r["cpu_ms"] else f"{r['cpu_ms']:.0f} | {1e3 / r['cpu_ms']:.1f}"
        print(f"| {r['scope']} | {r['workers']} | {r['frames']} | {r['startup_s']:.1f} | {r['pano_per_s']:.1f} | "
              f"{cpu or '- | -'} |")
    if tr:
        print("\n| backbone@width | stream workers | preloaded step (s) | streamed step (s) | ratio |\n|---|---|---|---|---|")
        for r in tr:
            print(f"| {r['model']} | {r['workers']} | {r['preloaded_s']:.3f} | {r['streamed_s']:.3f} | {r['ratio']:.2f} |")


if __name__ == "__main__":
    main()
