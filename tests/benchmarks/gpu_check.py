"""GPU correctness run (not a CI test: CI has no GPU). Checks, on the built-in town:

1. Warp on CUDA gives the same scans as Warp on the CPU (ranges, labels, instances).
2. MuJoCo (EGL on the GPU) segmentation and depth agree with a Warp-CUDA ray cast through every
   pixel centre (labels >= 99.5 %, depth within 1 % where both hit).

Usage: ``python tests/benchmarks/gpu_check.py [--json PATH]``. Prints a table; exit 1 on failure.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", default=None)
    ap.add_argument("--scene", default="town")
    args = ap.parse_args()

    import sim
    from sim.backends import get_raycaster
    from sim.capture.route import poses_along_route

    scene = sim.load_scene(args.scene, 0)
    route = next(iter(scene.routes.values()))
    poses = poses_along_route(route, 25.0, 1.8, count=8)
    spec = sim.lidar_preset("os1-128", columns=2048)
    rows = []
    ok = True

    gpu = get_raycaster(scene, "warp", "cuda")
    cpu = get_raycaster(scene, "warp", "cpu")
    a = gpu.cast(spec, poses, seed=0)
    b = cpu.cast(spec, poses, seed=0)
    both = a.hit & b.hit
    range_ok = float((np.abs(a.range - b.range)[both] < 1e-3).mean())
    hit_same = float((a.hit == b.hit).mean())
    label_same = float((a.label == b.label).mean())
    inst_same = float((a.instance == b.instance).mean())
    rows.append(("warp cuda vs cpu: same return flag", hit_same, 0.999))
    rows.append(("warp cuda vs cpu: range within 1 mm", range_ok, 0.999))
    rows.append(("warp cuda vs cpu: same label", label_same, 0.999))
    rows.append(("warp cuda vs cpu: same instance", inst_same, 0.999))

    from sim.backends.mujoco_render import MujocoRenderer

    cam = sim.camera_preset("rgb-640x480")
    cam_poses = poses_along_route(route, 25.0, 1.6, count=8)
    with MujocoRenderer(scene, cam) as r:
        t0 = time.perf_counter()
        fr = r.render(cam_poses)
        dt = time.perf_counter() - t0
    d_cam = cam.ray_directions()
    lab_fr, dep_fr = [], []
    for i, T in enumerate(cam_poses):
        d = d_cam.reshape(-1, 3) @ T[:3, :3].T
        n = np.linalg.norm(d, axis=1)
        hits = gpu.cast_rays(np.broadcast_to(T[:3, 3], d.shape).copy(), d / n[:, None], cam.far)
        lab = hits.layer.reshape(cam.height, cam.width)
        inst = hits.instance.reshape(cam.height, cam.width)
        depth_rc = np.where(np.isfinite(hits.t), hits.t / n, 0).reshape(cam.height, cam.width)
        lab_fr.append(float(((lab == fr.semantic[i]) & (inst == fr.instance[i])).mean()))
        both = (depth_rc > 0) & (fr.depth[i] > 0)
        dep_fr.append(float((np.abs(fr.depth[i][both] - depth_rc[both]) <= 0.01 * depth_rc[both]).mean()))
    rows.append(("mujoco-egl vs warp-cuda rays: same layer+instance (worst frame)", min(lab_fr), 0.995))
    rows.append(("mujoco-egl vs warp-cuda rays: depth within 1% (worst frame)", min(dep_fr), 0.99))

    print(f"device: {gpu.device}, scene {scene.name}: {scene.world_mesh().n_faces} triangles; "
          f"render of {len(cam_poses)} frames took {dt:.3f} s")
    print("| check | value | required |")
    print("|---|---|---|")
    for name, v, req in rows:
        flag = "" if v >= req else "  FAIL"
        ok &= v >= req
        print(f"| {name} | {v:.5f} | >= {req} |{flag}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"rows": rows, "ok": ok}, f, indent=1)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
