"""The ray-traced camera path (issue 17 item 2) against today's render path, in one run.

    python tests/benchmarks/bench_camera_raycast.py [--scenes town office] [--size 640x480]
        [--agree-frames 24] [--frames 8] [--repeats 5] [--backend auto] [--json PATH]

1. Agreement: for each scene, ``--agree-frames`` poses along its route (``bench_render.drive_poses``),
   the MuJoCo segmentation (``labels: render``) against the ray-cast one (``labels: raycast``)
   of the same camera (the ``rgb-640x480`` preset at ``--size``): the share of pixels whose
   layer / instance agree, the share of the disagreeing pixels that lie on a silhouette edge
   (a pixel with a different label in its 8-neighbourhood in either image), and the depth
   difference where both see the same instance.
2. Throughput: frames/s of RGB + segmentation + depth, ``MujocoRenderer.render`` (two OpenGL
   passes) vs ``RaycastCamera.render`` (one RGB pass + one ray cast), ``--frames`` poses per
   call, the two paths alternated (A B A B ...) ``--repeats`` times after a warm-up; median
   wall fps and process CPU ms per frame (all threads; on a shared machine the CPU time is the
   load-independent figure). Also the ray cast alone and the RGB pass alone.

The GPU target (>= 800 fps at 640x480 on an H100) needs ``--backend warp`` on a CUDA machine
(Warp CUDA + MuJoCo EGL); this script prints the device it ran on.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
for p in (ROOT, ROOT / "tests" / "benchmarks"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

from bench_render import drive_poses  # noqa: E402


def edge_mask(img: np.ndarray) -> np.ndarray:
    """True where a pixel's 8-neighbourhood holds a different value."""
    H, W = img.shape
    p = np.pad(img, 1, mode="edge")
    out = np.zeros((H, W), bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            out |= p[1 + dy:1 + dy + H, 1 + dx:1 + dx + W] != img
    return out


def agreement(fr, fc) -> dict:
    """Agreement of render-path frames ``fr`` and ray-cast frames ``fc`` (same poses)."""
    n_pix = fr.semantic.size
    res = {}
    for name in ("semantic", "instance"):
        a, b = getattr(fr, name), getattr(fc, name)
        bad = a != b
        edge = np.stack([edge_mask(x) | edge_mask(y) for x, y in zip(a, b)])
        res[f"{name}_agree"] = float(1 - bad.sum() / n_pix)
        res[f"{name}_bad_at_edges"] = float(edge[bad].mean()) if bad.any() else 1.0
        res[f"{name}_worst_frame_agree"] = float(1 - bad.reshape(len(a), -1).mean(1).max())
    both = (fr.depth > 0) & (fc.depth > 0) & (fr.instance == fc.instance)
    rel = np.abs(fr.depth[both] - fc.depth[both]) / fc.depth[both]
    res["depth_rel_median"] = float(np.median(rel))
    res["depth_within_1pct"] = float((rel < 0.01).mean())
    res["sky_agree"] = float(((fr.depth == 0) == (fc.depth == 0)).mean())
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", nargs="+", default=["town", "office"])
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--agree-frames", type=int, default=24)
    ap.add_argument("--frames", type=int, default=8, help="poses per render() call in the timing")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--backend", default="auto", help="ray caster: auto | embree | warp")
    ap.add_argument("--no-timing", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)

    import mujoco

    import sim
    from sim.backends import gl, resolve_backend
    from sim.backends.camera_raycast import RaycastCamera
    from sim.backends.mujoco_render import MujocoRenderer
    from sim.sensors.camera import camera_preset

    W, H = (int(v) for v in a.size.lower().split("x"))
    spec = camera_preset("rgb-640x480", width=W, height=H)
    backend, device = resolve_backend(a.backend)
    env = {"python": platform.python_version(), "mujoco": mujoco.__version__, "MUJOCO_GL": gl.gl_backend(),
           "cpus": os.cpu_count(), "machine": platform.machine(), "processor": platform.processor(),
           "caster": f"{backend}/{device or 'default'}", "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
           "loadavg_start": [round(v, 2) for v in os.getloadavg()]}
    out = {"env": env, "size": a.size, "scenes": {}}
    for name in a.scenes:
        scene = sim.load_scene(name, 0)
        rec: dict = {"triangles": int(scene.world_mesh().n_faces), "instances": len(scene.instances)}
        with MujocoRenderer(scene, spec) as rend, RaycastCamera(scene, spec, backend=a.backend) as cam:
            env["gl_renderer"] = rend.gl_renderer
            P = drive_poses(scene, a.agree_frames)
            fr = rend.render(P)
            fc = cam.render(P)
            rec["agreement"] = agreement(fr, fc)
            rec["rgb_identical"] = bool(np.array_equal(fr.rgb, fc.rgb))
            ag = rec["agreement"]
            print(f"{name}: semantic {100 * ag['semantic_agree']:.3f} % agree ({100 * ag['semantic_bad_at_edges']:.1f} % "
                  f"of the rest on edges; worst frame {100 * ag['semantic_worst_frame_agree']:.3f} %), instance "
                  f"{100 * ag['instance_agree']:.3f} % ({100 * ag['instance_bad_at_edges']:.1f} % on edges); depth "
                  f"median rel {ag['depth_rel_median']:.2e}, {100 * ag['depth_within_1pct']:.2f} % within 1 %; "
                  f"RGB identical: {rec['rgb_identical']}", flush=True)
            if not a.no_timing:
                Pt = drive_poses(scene, a.frames)
                paths = {"render": lambda: rend.render(Pt),
                         "raycast": lambda: cam.render(Pt),
                         "raycast: cast only": lambda: cam.cameracaster.cast(Pt),
                         "rgb pass only": lambda: rend.render(Pt, segmentation=False, depth=False)}
                for f in paths.values():  # warm-up
                    f()
                wall: dict = {k: [] for k in paths}
                cpu: dict = {k: [] for k in paths}
                for _ in range(a.repeats):
                    for k, f in paths.items():
                        t, c = time.perf_counter(), time.process_time()
                        f()
                        wall[k].append(len(Pt) / (time.perf_counter() - t))
                        cpu[k].append((time.process_time() - c) / len(Pt) * 1000)
                rec["timing"] = {k: {"fps": statistics.median(wall[k]), "fps_all": [round(v, 2) for v in wall[k]],
                                     "cpu_ms_per_frame": statistics.median(cpu[k])} for k in paths}
                ratio = [x / y for x, y in zip(wall["raycast"], wall["render"])]
                rec["raycast_over_render_fps"] = statistics.median(ratio)
                rec["render_over_raycast_cpu"] = statistics.median(
                    [y / x for x, y in zip(cpu["raycast"], cpu["render"])])
                for k, v in rec["timing"].items():
                    print(f"  {k:20s} {v['fps']:7.1f} fps  {v['cpu_ms_per_frame']:7.1f} CPU ms/frame", flush=True)
                print(f"  raycast / render: {rec['raycast_over_render_fps']:.2f}x fps, CPU per frame "
                      f"{1 / rec['render_over_raycast_cpu']:.2f}x", flush=True)
        out["scenes"][name] = rec
    env["loadavg_end"] = [round(v, 2) for v in os.getloadavg()]
    print(f"\n{env}")
    print("GPU target (>= 800 fps RGB+seg+depth 640x480 on an H100): run with --backend warp on a CUDA machine")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
