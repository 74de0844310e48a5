"""What the labelers (sim.labelers: 2D/3D boxes, counts, calib) cost during generation.

    python tests/benchmarks/bench_labels.py                      # CPU: town drive, 12 frames, 2 repeats
    python tests/benchmarks/bench_labels.py --frames 40 --repeats 3 --backend warp
    python tests/benchmarks/bench_labels.py --format compact      # the frames `simgen generate` writes by default

Everything on: an OS1-64 (1024 columns) and a 640x480 camera with rgb, semantic, depth and
instance outputs, every file written (dataset folder, hashes, index, labels.json, calib.txt).
Two contenders, timed round-robin ``--repeats`` times on fresh folders (median): generation with
the labelers, and the same generation with ``sim.labelers.label_files`` replaced by a no-op. Also
timed directly: the CPU time of every ``label_files`` call (they run in the encoding threads,
overlapping the next batch's cast/render): their threads' CPU time, against the whole process's
CPU time (every thread: casting, rendering, encoding), a ratio the machine's load does not move.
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


def run(scene, frames: int, backend: str, out: Path, labels: bool, label_times: list,
        frame_format: str = "v1") -> tuple[float, float]:
    """(wall s, process CPU s) of one generation."""
    import sim.labelers as L
    from sim.generate import generate

    real = L.label_files

    def timed(*a, **k):  # CPU time of this thread: what the labelers themselves cost, whatever the load
        t = time.thread_time()
        r = real(*a, **k)
        label_times.append(time.thread_time() - t)
        return r

    L.label_files = timed if labels else (lambda *a, **k: {})
    shutil.rmtree(out, ignore_errors=True)
    try:
        t0, c0 = time.perf_counter(), time.process_time()
        generate(scene, "drive", _rig(), frames=frames, out=out, seed=0, backend=backend, progress=False,
                 capture={"mode": "time", "interval": 1.0}, frame_format=frame_format)
        return time.perf_counter() - t0, time.process_time() - c0
    finally:
        L.label_files = real


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="town")
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--backend", default="auto")
    ap.add_argument("--format", default="v1", choices=["v1", "compact"],
                    help="frame files: v1 (the library's default) or compact (the CLI's default; cheaper to encode)")
    a = ap.parse_args()

    from sim.registry import load_scene

    scene = load_scene(a.scene, 0)
    tmp = Path(tempfile.mkdtemp(prefix="bench_labels_"))
    with_t, without_t, per_call, with_c, without_c = [], [], [], [], []
    try:
        run(scene, 2, a.backend, tmp / "warm", True, [], a.format)  # warm-up: BVH, GL context, imports, geometry cache
        for _ in range(a.repeats):
            calls: list[float] = []
            w, c = run(scene, a.frames, a.backend, tmp / "with", True, calls, a.format)
            with_t.append(w)
            with_c.append(c)
            per_call.append(float(np.sum(calls)))
            w, c = run(scene, a.frames, a.backend, tmp / "without", False, [], a.format)
            without_t.append(w)
            without_c.append(c)
        lab = json_size(tmp / "with")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    w, wo, lc = float(np.median(with_t)), float(np.median(without_t)), float(np.median(per_call))
    wc, woc = float(np.median(with_c)), float(np.median(without_c))
    tri = int(scene.world_mesh().n_faces)
    print(f"machine: {platform.node()} {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}; "
          f"scene {a.scene} ({len(scene.instances)} instances, {tri} triangles); {a.frames} frames; "
          f"backend {a.backend}; {a.format} frames; median of {a.repeats}")
    print("| run | wall s | wall s / frame | CPU s | CPU s / frame |")
    print("|---|---:|---:|---:|---:|")
    print(f"| generation without labelers | {wo:.2f} | {wo / a.frames:.3f} | {woc:.2f} | {woc / a.frames:.3f} |")
    print(f"| generation with labelers | {w:.2f} | {w / a.frames:.3f} | {wc:.2f} | {wc / a.frames:.3f} |")
    print(f"| label_files calls (their thread CPU time) | | | {lc:.2f} | {lc / a.frames:.3f} |")
    print(f"labelers' share of generation: {lc / wc:.1%} of its CPU time (their own CPU time / the process's); "
          f"wall time with/without {w / wo - 1:+.1%}, CPU time {wc / woc - 1:+.1%}; "
          f"labels.json {lab:.0f} bytes/frame on average")


def json_size(root: Path) -> float:
    sizes = [p.stat().st_size for p in root.glob("frames/*/labels.json")]
    return float(np.mean(sizes)) if sizes else 0.0


if __name__ == "__main__":
    main()
