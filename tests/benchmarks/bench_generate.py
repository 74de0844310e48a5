"""End-to-end generation speed: frames/s with an OS1-64 (1024 columns) and one 640x480
RGB + segmentation + depth camera, everything written to disk (dataset folder, hashes, index).

    python tests/benchmarks/bench_generate.py                    # CPU here: town, 24 frames per mode
    python tests/benchmarks/bench_generate.py --frames 400 --backend warp   # the GPU machine
    python tests/benchmarks/bench_generate.py --workers 1,2 --repeats 3      # serial vs Ray workers
    python tests/benchmarks/bench_generate.py --formats v1,compact          # v1 vs compact frames

Prints a markdown table: per mode the end-to-end rate (setup included: caster/BVH build, MuJoCo
model compile), the steady rate (after the first batch), and a per-frame breakdown measured on
the same poses (LiDAR cast, camera render, encoding to file bytes, writing + hashing).

``--workers 1,2`` (needs the ``distributed`` extra) adds a comparison on the same config: the
serial path, then distributed generation (:mod:`sim.distributed`) with each worker count, timed
round-robin ``--repeats`` times (median); a local Ray cluster is started once beforehand (its
start-up is printed, not counted); a Ray run's end-to-end time includes starting its actors and
building the plan in each. The table gives the ratio of the largest worker count to 1 worker.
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

    return rig_from_dict({"name": "bench", "sensors": [
        {"name": "lidar", "preset": "os1-64", "options": {"columns": 1024}, "xyz": [0.0, 0.0, 1.8]},
        {"name": "camera", "preset": "rgb-640x480", "xyz": [1.5, 0.0, 1.6], "outputs": ["rgb", "semantic", "depth"]},
    ]})


class _Clock:
    """Wraps DatasetWriter.write_frame to time-stamp each written frame."""

    def __init__(self):
        self.stamps: list[float] = []
        self.cpu: list[float] = []  # this process's CPU time (s, all threads) at each stamp

    def __enter__(self):
        import sim.io.dataset as D

        self._D = D
        self._real = D.DatasetWriter.write_frame
        clock = self

        def write_frame(w, index, record, files):
            r = clock._real(w, index, record, files)
            clock.stamps.append(time.perf_counter())
            clock.cpu.append(time.process_time())
            return r

        D.DatasetWriter.write_frame = write_frame
        return self

    def __exit__(self, *exc):
        self._D.DatasetWriter.write_frame = self._real


def run_mode(scene, mode: str, frames: int, backend: str, tmp: Path, batch: int, workers: int = 0,
             fmt: str = "v1") -> dict:
    """One generate() run; ``workers`` 0: the serial path, N >= 1: N Ray workers; ``fmt``: frame format."""
    from sim.generate import generate

    out = tmp / f"{mode}-{fmt}"
    shutil.rmtree(out, ignore_errors=True)
    kw = dict(capture={"mode": "time", "interval": 1.0}) if mode == "drive" else {}
    if workers:
        kw.update(workers=workers, ray_address="local")  # "local": Ray even with one worker
    t0, c0 = time.perf_counter(), time.process_time()
    with _Clock() as c:
        generate(scene, mode, _rig(), frames=frames, out=out, seed=0, backend=backend, progress=False,
                 batch=batch, frame_format=fmt, **kw)
    t1, c1 = time.perf_counter(), time.process_time()
    st = np.array(c.stamps)
    first = min(batch * max(workers, 1), len(st)) - 1  # steady: after every worker's first chunk
    steady = (len(st) - 1 - first) / (st[-1] - st[first]) if len(st) > first + 1 else float("nan")
    steady_cpu = 1e3 * (c.cpu[-1] - c.cpu[first]) / (len(st) - 1 - first) if len(st) > first + 1 else float("nan")
    size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    return {"mode": mode, "format": fmt, "cpu_ms": 1e3 * (c1 - c0) / max(len(st), 1), "frames": len(st), "total_s": t1 - t0, "fps": len(st) / (t1 - t0), "steady_fps": steady,
            "steady_cpu_ms": steady_cpu, "load": os.getloadavg()[0],
            "first_s": st[0] - t0 if len(st) else float("nan"),
            "mb_per_frame": size / 1e6 / max(len(st), 1), "out": out}


def breakdown(scene, out: Path, backend: str, n: int = 8) -> dict:
    """Per-frame cost of each stage on poses of the written dataset."""
    import sim.dataset
    from sim.backends import get_raycaster
    from sim.backends.mujoco_render import MujocoRenderer
    from sim.generate import _camera_files
    from sim.io.atomic import atomic_dir
    from sim.io.lidar_export import scan_files

    rig = _rig()
    ds = sim.dataset.open(out)
    P = ds.poses()[:n]
    lid, cam = rig["lidar"], rig["camera"]
    t = time.perf_counter()
    caster = get_raycaster(scene, backend)
    t_bvh = time.perf_counter() - t
    caster.cast(lid.spec, P[:1] @ lid.rig_from_sensor, seed=0)  # warm-up
    t = time.perf_counter()
    scans = caster.cast(lid.spec, P @ lid.rig_from_sensor, seed=0)
    t_cast = (time.perf_counter() - t) / n
    t = time.perf_counter()
    r = MujocoRenderer(scene, cam.spec)
    t_compile = time.perf_counter() - t
    r.render(P[:1] @ cam.rig_from_sensor, depth=True)
    t = time.perf_counter()
    fr = r.render(P @ cam.rig_from_sensor, rgb=True, segmentation=True, depth=True)
    t_render = (time.perf_counter() - t) / n
    r.close()
    t = time.perf_counter()
    files = []
    for k in range(n):
        f = {f"lidar/{a}": b for a, b in scan_files(scans[k], 0, scene=scene, seed=0).items()}
        f.update({f"camera/{a}": b for a, b in _camera_files(fr[k], {"rgb", "semantic", "depth"}).items()})
        files.append(f)
    t_encode = (time.perf_counter() - t) / n
    import hashlib
    tmp = out / "_bench_write"
    t = time.perf_counter()
    for k, f in enumerate(files):
        with atomic_dir(tmp / f"{k:06d}") as d:
            for name, data in f.items():
                hashlib.sha256(data).hexdigest()
                (d / name).parent.mkdir(parents=True, exist_ok=True)
                (d / name).write_bytes(data)
    t_write = (time.perf_counter() - t) / n
    shutil.rmtree(tmp, ignore_errors=True)
    return {"bvh_s": t_bvh, "compile_s": t_compile, "cast_ms": 1e3 * t_cast, "render_ms": 1e3 * t_render,
            "encode_ms": 1e3 * t_encode, "write_ms": 1e3 * t_write, "caster": repr(caster),
            "gl": getattr(r, "gl_renderer", "?")}


def compare_workers(scene, modes: list[str], frames: int, backend: str, tmp: Path, batch: int,
                    workers: list[int], repeats: int) -> tuple[list[dict], float]:
    """Serial vs Ray with each worker count, round-robin, median of ``repeats``; Ray start-up (s)."""
    import logging

    import ray

    t = time.perf_counter()
    ray.init(num_cpus=max(max(workers), os.cpu_count() or 1), include_dashboard=False,
             logging_level=logging.ERROR, log_to_driver=False)
    t_ray = time.perf_counter() - t
    try:
        runs: dict[tuple[str, int], list[dict]] = {}
        for _ in range(repeats):
            for mode in modes:
                for w in [0, *workers]:
                    runs.setdefault((mode, w), []).append(run_mode(scene, mode, frames, backend, tmp, batch, w))
    finally:
        ray.shutdown()
    rows = []
    for (mode, w), rs in runs.items():
        rows.append({"mode": mode, "workers": w, "frames": rs[0]["frames"],
                     "fps": float(np.median([r["fps"] for r in rs])),
                     "steady_fps": float(np.median([r["steady_fps"] for r in rs])), "repeats": len(rs)})
    return rows, t_ray


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="town")
    ap.add_argument("--frames", type=int, default=24, help="frames per mode")
    ap.add_argument("--backend", default="auto", choices=["auto", "warp", "embree"])
    ap.add_argument("--modes", default="drive,random")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--formats", default="v1", help="frame formats to time in turn, e.g. v1,compact")
    ap.add_argument("--out", default=None, help="work folder (default: a temp folder, deleted)")
    ap.add_argument("--workers", default=None, help="e.g. 1,2: also compare the serial path with Ray workers")
    ap.add_argument("--repeats", type=int, default=1, help="round-robin repeats of the --workers comparison")
    ap.add_argument("--rounds", type=int, default=1, help="run the modes round-robin this many times (a row each)")
    args = ap.parse_args(argv)
    workers = sorted({int(w) for w in args.workers.split(",")}) if args.workers else []

    import sim

    t = time.perf_counter()
    scene = sim.load_scene(args.scene, 0)
    n_tri = scene.world_mesh().n_faces
    t_scene = time.perf_counter() - t
    tmp = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="simgen-bench-"))
    try:
        rows = [dict(run_mode(scene, m.strip(), args.frames, args.backend, tmp, args.batch, fmt=f.strip()), round=k)
                for k in range(args.rounds) for m in args.modes.split(",") for f in args.formats.split(",")]
        bd = breakdown(scene, rows[0]["out"], args.backend)
        if workers:
            wrows, t_ray = compare_workers(scene, [m.strip() for m in args.modes.split(",")], args.frames,
                                           args.backend, tmp, args.batch, workers, args.repeats)
    finally:
        if not args.out:
            shutil.rmtree(tmp, ignore_errors=True)
    cpu = f"{os.cpu_count()} CPU threads ({platform.processor() or platform.machine()})"
    print("\n### simgen generate: OS1-64 (64x1024) + 640x480 RGB/semantic/depth camera, written to disk\n")
    print(f"scene `{args.scene}` ({n_tri:,} triangles, loaded in {t_scene:.1f} s); {cpu}; caster {bd['caster']}; "
          f"GL `{bd['gl']}`; batch {args.batch}\n")
    print(f"load average {os.getloadavg()[0]:.1f}\n")
    print("| round | mode | format | frames | end-to-end frames/s | steady frames/s | first frame after (s) | CPU ms/frame "
          "| steady CPU ms/frame | load | MB/frame |")
    print("| ---: | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for r in rows:
        print(f"| {r['round']} | {r['mode']} | {r['format']} | {r['frames']} | {r['fps']:.2f} | {r['steady_fps']:.2f} | "
              f"{r['first_s']:.1f} | {r['cpu_ms']:.0f} | {r['steady_cpu_ms']:.0f} | {r['load']:.1f} | {r['mb_per_frame']:.2f} |")
    for f in dict.fromkeys(r["format"] for r in rows):  # random vs drive of the same round and format
        by = {(r["round"], r["mode"]): r for r in rows if r["format"] == f}
        q = [by[k, "random"]["steady_fps"] / by[k, "drive"]["steady_fps"] for k in range(args.rounds)
             if (k, "random") in by and (k, "drive") in by]
        if q:
            print(f"\n{f}: random / drive steady frames/s per round: {', '.join(f'{x:.2f}' for x in q)} "
                  f"(median {float(np.median(q)):.2f})")
    print("\n(end-to-end: from the generate() call to the finished dataset, setup included; the first mode "
          "also pays the one-off imports of the ray caster and MuJoCo. steady: after the first batch; steady CPU: "
          "this process's CPU time, all threads, over those frames.)")
    print("\n| stage (per frame) | ms |")
    print("| --- | ---: |")
    for k, label in (("cast_ms", "LiDAR cast (64 x 1024 rays)"), ("render_ms", "camera render (RGB + segmentation/depth pass)"),
                     ("encode_ms", "encode (npy/PNG/KITTI bytes, meta)"), ("write_ms", "write + sha256 (atomic folder)")):
        print(f"| {label} | {bd[k]:.1f} |")
    print(f"\none-off setup: ray-caster build {bd['bvh_s']:.2f} s, MuJoCo compile + GL context {bd['compile_s']:.2f} s")
    if workers:
        import ray

        top = max(workers)
        print(f"\n### serial vs distributed (Ray {ray.__version__}, local cluster started in {t_ray:.1f} s; "
              f"median of {args.repeats}, round-robin; load average {os.getloadavg()[0]:.1f})\n")
        print("| mode | executor | frames | end-to-end frames/s | steady frames/s | end-to-end vs Ray 1 worker |")
        print("| --- | --- | ---: | ---: | ---: | ---: |")
        notes = []
        for mode in dict.fromkeys(r["mode"] for r in wrows):
            by = {r["workers"]: r for r in wrows if r["mode"] == mode}
            one = by.get(1)
            for w, r in by.items():
                name = "serial (this process)" if w == 0 else f"Ray, {w} worker{'s' if w > 1 else ''}"
                ratio = f"{r['fps'] / one['fps']:.2f}x" if one else ""
                print(f"| {mode} | {name} | {r['frames']} | {r['fps']:.2f} | {r['steady_fps']:.2f} | {ratio} |")
            if one and top > 1:
                notes.append(f"{mode}: {top}-worker / 1-worker = {by[top]['fps'] / one['fps']:.2f}x end to end, "
                             f"{by[top]['steady_fps'] / one['steady_fps']:.2f}x steady")
        print("\n(steady: after every worker's first chunk, i.e. without start-up)\n")
        print("\n".join(notes))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
