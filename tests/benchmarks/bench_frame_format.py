"""Frame footprint and encode cost: today's (v1) frame files against the compact format
(sim.io.compact), on the demo's frames (town, OS1-128 x 1024 + a 640x480 camera, the same
stops as ``simgen demo``). See tests/benchmarks/README.md.

    python tests/benchmarks/bench_frame_format.py [--frames 4] [--repeats 5] [--json out.json]

Bytes = the files of one frame folder (lidar/ + camera/), as ``simgen demo`` / ``generate``
write them. Encode = CPU seconds (process time, all threads) to turn the cast/rendered arrays
into those bytes plus their sha256 (what the dataset writer adds), median of ``--repeats``
after one warm-up, the two formats interleaved round-robin on the same frames.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import sim  # noqa: E402
from sim.demo import _drive_poses  # noqa: E402
from sim.io import camera_export as ce  # noqa: E402
from sim.io import lidar_export as le  # noqa: E402


def frame_bytes(scans, shots, scene, i: int, compact: bool) -> dict[str, bytes]:
    files = {f"lidar/{k}": v for k, v in le.scan_files(scans, i, scene=scene, compact=compact).items()}
    files.update({f"camera/{k}": v for k, v in ce.frame_files(shots, i, compact=compact).items()})
    for v in files.values():
        hashlib.sha256(v).hexdigest()
    return files


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    from sim.backends.mujoco_render import MujocoRenderer

    scene = sim.load_scene("town", 0)
    spec = sim.lidar_preset("os1-128", columns=1024)
    cam = sim.camera_preset("rgb-640x480")
    base = _drive_poses(scene, args.frames, 10.0, 0.0)
    lp, cp = base.copy(), base.copy()
    lp[:, 2, 3] += 1.9
    cp[:, 2, 3] += 1.6
    scans = spec.cast(scene, lp, seed=0)
    with MujocoRenderer(scene, cam) as r:
        shots = r.render(cp)
    sizes = {False: [], True: []}
    for i in range(args.frames):
        for c in (False, True):
            sizes[c].append(sum(len(v) for v in frame_bytes(scans, shots, scene, i, c).values()))
    per = {}
    for c in (False, True):  # warm-up
        frame_bytes(scans, shots, scene, 0, c)
    times = {False: [], True: []}
    for _ in range(args.repeats):
        for c in (False, True):
            t0 = time.process_time()
            for i in range(args.frames):
                frame_bytes(scans, shots, scene, i, c)
            times[c].append((time.process_time() - t0) / args.frames)
    for c, name in ((False, "v1 (today)"), (True, "compact")):
        per[name] = {"bytes_per_frame_median": float(np.median(sizes[c])), "bytes_per_frame_max": int(max(sizes[c])),
                     "encode_cpu_ms_median": float(np.median(times[c]) * 1e3)}
    v1, cz = per["v1 (today)"], per["compact"]
    print(f"# {args.frames} demo frames (town, {spec.name} x {spec.columns} + {cam.name}), "
          f"{args.repeats} repeats, encode = CPU time incl. sha256")
    print("| format | MB / frame (median) | MB / frame (max) | encode CPU ms / frame |")
    print("|---|---:|---:|---:|")
    for name, r in per.items():
        print(f"| {name} | {r['bytes_per_frame_median'] / 1e6:.3f} | {r['bytes_per_frame_max'] / 1e6:.3f} | "
              f"{r['encode_cpu_ms_median']:.1f} |")
    print(f"| ratio v1 / compact | {v1['bytes_per_frame_median'] / cz['bytes_per_frame_median']:.1f}x | | "
          f"{v1['encode_cpu_ms_median'] / cz['encode_cpu_ms_median']:.1f}x |")
    if args.json:
        Path(args.json).write_text(json.dumps(per, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
