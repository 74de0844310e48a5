"""What the labelers (sim.labelers: 2D/3D boxes, counts, calib) cost during generation.

    python tests/benchmarks/bench_labels.py                      # CPU: town drive, 12 frames, 2 repeats
    python tests/benchmarks/bench_labels.py --frames 40 --repeats 3 --backend warp

Everything on: an OS1-64 (1024 columns) and a 640x480 camera with rgb, semantic, depth and
instance outputs, every file written (dataset folder, hashes, index, labels.json, calib.txt).
Two contenders, timed round-robin ``--repeats`` times on fresh folders (median): generation with
the labelers, and the same generation with ``sim.labelers.label_files`` replaced by a no-op. Also
timed directly: the wall time of every ``label_files`` call (they run in the encoding threads,
overlapping the next batch's cast/render, so their sum is an upper bound of what they add).
Target: labelers <= 10 % of generation time.
"""
from __future__ import annotations

import argparse
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np


def _rig():
    from sim.capture.rig import rig_from_dict

    return rig_from_dict({"name": "bench-labels", "sensors": [
        {"name": "lidar", "preset": "os1-64", "options": {"columns": 1024}, "xyz": [0.0, 0.0, 1.8]},
        {"name": "camera", "preset": "rgb-640x480", "xyz": [1.5, 0.0, 1.6],
         "outputs": ["rgb", "semantic", "depth", "instance"]},
    ]})


def run(scene, frames: int, backend: str, out: Path, labels: bool, label_times: list) -> float:
    import sim.labelers as L
    from sim.generate import generate

    real = L.label_files

    def timed(*a, **k):
        t = time.perf_counter()
        r = real(*a, **k)
        label_times.append(time.perf_counter() - t)
        return r

    L.label_files = timed if labels else (lambda *a, **k: {})
    shutil.rmtree(out, ignore_errors=True)
    try:
        t0 = time.perf_counter()
        generate(scene, "drive", _rig(), frames=frames, out=out, seed=0, backend=backend, progress=False,
                 capture={"mode": "time", "interval": 1.0})
        return time.perf_counter() - t0
    finally:
        L.label_files = real


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="town")
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--backend", default="auto")
    a = ap.parse_args()

    from sim.registry import load_scene

    scene = load_scene(a.scene, 0)
    tmp = Path(tempfile.mkdtemp(prefix="bench_labels_"))
    with_t, without_t, per_call = [], [], []
    try:
        run(scene, 2, a.backend, tmp / "warm", True, [])  # warm-up: BVH, GL context, imports, geometry cache
        for _ in range(a.repeats):
            calls: list[float] = []
            with_t.append(run(scene, a.frames, a.backend, tmp / "with", True, calls))
            per_call.append(float(np.sum(calls)))
            without_t.append(run(scene, a.frames, a.backend, tmp / "without", False, []))
        lab = json_size(tmp / "with")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    w, wo, lc = float(np.median(with_t)), float(np.median(without_t)), float(np.median(per_call))
    tri = int(scene.world_mesh().n_faces)
    print(f"machine: {platform.node()} {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}; "
          f"scene {a.scene} ({len(scene.instances)} instances, {tri} triangles); {a.frames} frames; "
          f"backend {a.backend}; median of {a.repeats}")
    print("| run | s | s / frame |")
    print("|---|---:|---:|")
    print(f"| generation without labelers | {wo:.2f} | {wo / a.frames:.3f} |")
    print(f"| generation with labelers | {w:.2f} | {w / a.frames:.3f} |")
    print(f"| label_files calls (sum of wall times) | {lc:.2f} | {lc / a.frames:.3f} |")
    print(f"labelers' share of generation: {(w - wo) / w:+.1%} (difference of the two runs), "
          f"{lc / w:.1%} (their own time / generation with them); labels.json {lab:.0f} bytes/frame on average")


def json_size(root: Path) -> float:
    sizes = [p.stat().st_size for p in root.glob("frames/*/labels.json")]
    return float(np.mean(sizes)) if sizes else 0.0


if __name__ == "__main__":
    main()
