"""Camera rendering throughput: frames/s for RGB, segmentation, depth, RGB+segmentation.

    python tests/benchmarks/bench_render.py [--scene town] [--sizes 640x480 960x540]
        [--frames 16] [--repeats 5] [--warmup 2] [--json PATH]

Scene: ``sim.load_scene(--scene, 0)`` if that scene exists, else a synthetic town built here
with numpy only (a street grid of buildings with windows, trees, cars, poles on a tessellated
ground; ``--synthetic-blocks`` sets its size). Poses: a drive along the streets at 1.6 m height.
Each row is the median over ``--repeats`` timed batches of ``--frames`` poses, after
``--warmup`` untimed batches; a batch is one ``MujocoRenderer.render(poses, ...)`` call, so the
numbers include reading the pixels back and decoding labels/depth with numpy. The last lines are
a markdown table. Runs anywhere MuJoCo renders headless (``MUJOCO_GL=egl`` on a GPU; EGL/llvmpipe
or OSMesa on a CPU; unset = auto-detect) and needs only numpy, mujoco and PyOpenGL besides simgen.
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
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from sim.procedural.primitives import box_mesh as box  # noqa: E402
from sim.scene import Instance, Material, MeshData, Part, Prefab, Scene  # noqa: E402
from sim.transforms import pose_matrix  # noqa: E402

TARGETS = {"cpu": {"rgb+seg@640x480": 20.0}, "gpu": {"rgb+seg@640x480": 500.0}}


# -- a synthetic town (numpy only) ------------------------------------------------------------
def uv_sphere(radius, n=10, center=(0, 0, 0)) -> MeshData:
    th = np.linspace(0, np.pi, n + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, 2 * n, endpoint=False)
    m = 2 * n
    ring = np.stack([np.outer(np.sin(th), np.cos(ph)), np.outer(np.sin(th), np.sin(ph)),
                     np.repeat(np.cos(th)[:, None], m, 1)], -1).reshape(-1, 3)
    v = np.vstack([[0, 0, 1], ring, [0, 0, -1]]) * radius + center
    f = [[0, 1 + (j + 1) % m, 1 + j] for j in range(m)]
    for i in range(n - 2):
        a, b = 1 + i * m, 1 + (i + 1) * m
        for j in range(m):
            f += [[a + j, a + (j + 1) % m, b + j], [a + (j + 1) % m, b + (j + 1) % m, b + j]]
    a, last = 1 + (n - 2) * m, len(v) - 1
    f += [[a + j, a + (j + 1) % m, last] for j in range(m)]
    return MeshData(v, np.array(f))


def cylinder(radius, height, n=12, center=(0, 0, 0), axis="z") -> MeshData:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([radius * np.cos(a), radius * np.sin(a)], 1)
    v = np.vstack([np.c_[ring, np.zeros(n)], np.c_[ring, np.full(n, height)], [[0, 0, 0], [0, 0, height]]])
    f = []
    for j in range(n):
        k = (j + 1) % n
        f += [[j, k, n + k], [j, n + k, n + j], [2 * n, k, j], [2 * n + 1, n + j, n + k]]
    if axis == "y":
        v = v[:, [0, 2, 1]] - [0, height / 2, 0]
        f = [r[::-1] for r in f]
    return MeshData(v + center, np.array(f))


def grid_plane(size, n) -> MeshData:
    xs = np.linspace(-size / 2, size / 2, n + 1)
    X, Y = np.meshgrid(xs, xs)
    v = np.c_[X.ravel(), Y.ravel(), np.zeros(X.size)]
    i = np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]
    i = i.ravel()
    f = np.concatenate([np.c_[i, i + 1, i + n + 2], np.c_[i, i + n + 2, i + n + 1]])
    return MeshData(v, f)


def synthetic_town(seed: int = 0, blocks: int = 6) -> Scene:
    rng = np.random.default_rng(seed)
    s = Scene(f"synthetic-town-{blocks}", seed)
    for name, col, tex in [("grass", (0.32, 0.55, 0.25), "grass"), ("asphalt", (0.25, 0.25, 0.27), "asphalt"),
                           ("facade", (0.75, 0.7, 0.62), "concrete"), ("brick", (0.65, 0.3, 0.22), "brick"),
                           ("glass", (0.35, 0.5, 0.6), None), ("roof", (0.4, 0.15, 0.12), "tiles"),
                           ("bark", (0.35, 0.25, 0.15), "wood"), ("leaves", (0.2, 0.45, 0.18), "leaves"),
                           ("paint", (0.6, 0.1, 0.1), None), ("rubber", (0.05, 0.05, 0.05), None),
                           ("metal", (0.5, 0.5, 0.52), "metal")]:
        s.add_material(Material(name, (*col, 1.0), texture=tex, texture_scale=0.5))
    pitch, street = 40.0, 12.0  # street k runs along x = k * pitch and y = k * pitch
    size = blocks * pitch + 2 * street
    s.add_prefab(Prefab("ground", [Part("main", grid_plane(size, 64))], layer="ground", material="grass"))
    s.add_instance(Instance("ground", pose_matrix((blocks * pitch / 2, blocks * pitch / 2, 0))))
    road_long = box((size, street, 0.02), (0, 0, 0.01))
    s.add_prefab(Prefab("road", [Part("main", road_long)], layer="road", material="asphalt"))
    for k in range(blocks + 1):
        s.add_instance(Instance("road", pose_matrix((blocks * pitch / 2, k * pitch, 0))))
        s.add_instance(Instance("road", pose_matrix((k * pitch, blocks * pitch / 2, 0.001), (0, 0, 90))))
    # building prefabs: body + windows (one part) + roof
    for b in range(6):
        w, d, h = rng.uniform(8, 14), rng.uniform(8, 14), rng.uniform(6, 24)
        wins = []
        for z in np.arange(2.0, h - 1.0, 3.0):
            for x in np.arange(-w / 2 + 1.5, w / 2 - 1.0, 2.5):
                wins += [box((1.2, 0.1, 1.4), (x, -d / 2 - 0.05, z)), box((1.2, 0.1, 1.4), (x, d / 2 + 0.05, z))]
        s.add_prefab(Prefab(f"building{b}", [
            Part("body", box((w, d, h), (0, 0, h / 2)), material=("facade", "brick")[b % 2]),
            Part("windows", MeshData.concatenate(wins), layer="window", material="glass"),
            Part("roof", box((w + 0.4, d + 0.4, 0.4), (0, 0, h + 0.2)), layer="roof", material="roof")],
            layer="building"))
    s.add_prefab(Prefab("tree", [Part("trunk", cylinder(0.25, 3.0), layer="tree_trunk", material="bark"),
                                 Part("canopy", uv_sphere(1.8, 10, (0, 0, 4.2)), layer="tree_canopy", material="leaves")]))
    wheels = MeshData.concatenate([cylinder(0.35, 0.25, 12, (x, y, 0.35), "y") for x in (-1.3, 1.3) for y in (-0.85, 0.85)])
    s.add_prefab(Prefab("car", [Part("body", MeshData.concatenate([box((4.2, 1.7, 0.8), (0, 0, 0.75)),
                                                                   box((2.2, 1.5, 0.6), (-0.2, 0, 1.45))]), material="paint"),
                                Part("wheels", wheels, layer="wheel", material="rubber")], layer="car"))
    s.add_prefab(Prefab("pole", [Part("main", cylinder(0.08, 6.0, 8), material="metal")], layer="pole"))
    for bx in range(blocks):
        for by in range(blocks):
            x0, y0 = bx * pitch + street / 2, by * pitch + street / 2
            inner = pitch - street
            for q in range(4):
                px = x0 + inner * (0.27 + 0.46 * (q % 2))
                py = y0 + inner * (0.27 + 0.46 * (q // 2))
                s.add_instance(Instance(f"building{int(rng.integers(6))}", pose_matrix((px, py, 0), (0, 0, 90 * int(rng.integers(4))))))
            for t in range(6):
                s.add_instance(Instance("tree", pose_matrix((x0 + rng.uniform(0, inner), y0 - 2.0, 0), (0, 0, rng.uniform(0, 360))),
                                        scale=float(rng.choice([0.8, 1.0, 1.2]))))
            for c in range(3):
                s.add_instance(Instance("car", pose_matrix((x0 + rng.uniform(2, inner - 2), y0 - street / 2 + 2.5, 0),
                                                           (0, 0, rng.choice([0.0, 180.0])))))
            s.add_instance(Instance("pole", pose_matrix((x0 - 1.0, y0 - 1.0, 0))))
    e = blocks * pitch
    s.routes["main"] = np.array([[0, -2.0, 0], [e, -2.0, 0], [e + 2.0, e, 0], [0, e + 2.0, 0]], float)
    return s


def drive_poses(scene: Scene, n: int, height: float = 1.6) -> np.ndarray:
    """n camera poses along the scene's first route (or around its centre), looking ahead."""
    if scene.routes:
        route = np.asarray(next(iter(scene.routes.values())), float)
        route = np.vstack([route, route[:1]])
        seg = np.linalg.norm(np.diff(route[:, :2], axis=0), axis=1)
        s = np.linspace(0, seg.sum(), n, endpoint=False) + 3.0
        idx = np.minimum(np.searchsorted(np.cumsum(seg), s % seg.sum()), len(seg) - 1)
        start = np.concatenate([[0], np.cumsum(seg)])[idx]
        a = ((s % seg.sum()) - start) / np.maximum(seg[idx], 1e-9)
        p = route[idx] + a[:, None] * (route[idx + 1] - route[idx])
        d = route[idx + 1] - route[idx]
        yaw = np.degrees(np.arctan2(d[:, 1], d[:, 0])) + np.linspace(-20, 20, n)
    else:
        wm = scene.world_mesh()
        c = (wm.vertices.min(0) + wm.vertices.max(0)) / 2
        ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
        p = c + np.c_[10 * np.cos(ang), 10 * np.sin(ang), np.zeros(n)]
        yaw = np.degrees(ang) + 90
    return np.stack([pose_matrix((x, y, (z if scene.routes else 0) + height), (0, 3, w)) for (x, y, z), w in zip(p, yaw)])


MODES = {
    "rgb": dict(rgb=True, segmentation=False, depth=False),
    "segmentation": dict(rgb=False, segmentation=True, depth=False),
    "depth": dict(rgb=False, segmentation=False, depth=True),
    "rgb+seg": dict(rgb=True, segmentation=True, depth=False),
    "rgb+seg+depth": dict(rgb=True, segmentation=True, depth=True),
}


def time_mode(r, poses, kw, warmup: int, repeats: int) -> list[float]:
    for _ in range(warmup):
        r.render(poses, **kw)
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        r.render(poses, **kw)
        out.append(len(poses) / (time.perf_counter() - t))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="town", help="a built-in scene or YAML path; 'synthetic' = the numpy town here")
    ap.add_argument("--synthetic-blocks", type=int, default=6)
    ap.add_argument("--sizes", nargs="+", default=["640x480", "960x540"])
    ap.add_argument("--frames", type=int, default=16, help="poses per render() call")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--modes", nargs="+", default=list(MODES), choices=list(MODES))
    ap.add_argument("--variants", nargs="*", default=["shadows", "noskybox", "tex64", "nocull", "tiles4", "pool2", "pool4"],
                    help="extra rgb/rgb+seg rows: shadows (sun shadow map on, view culling off), noskybox, tex64 (64 px "
                         "textures), nocull (view culling off), tiles4 (4 poses per readback), pool2/pool4 "
                         "(2/4 renderers in 2/4 threads, one GL context each)")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)

    import sim
    from sim.backends import gl
    from sim.backends.mujoco_render import MujocoRenderer, RendererPool, compile_scene
    from sim.sensors.camera import CameraSpec

    t0 = time.perf_counter()
    try:
        if a.scene == "synthetic":
            raise LookupError("asked for")
        scene = sim.load_scene(a.scene, 0)
        scene_src = a.scene
    except Exception as e:  # not built in yet, or its generators need packages missing here
        print(f"scene '{a.scene}' unavailable ({str(e)[:120]}); using the synthetic town")
        scene = synthetic_town(0, a.synthetic_blocks)
        scene_src = scene.name
    load_s = time.perf_counter() - t0
    backend = gl.gl_backend()
    import mujoco

    t0 = time.perf_counter()
    cs = compile_scene(scene)
    compile_s = time.perf_counter() - t0
    poses = drive_poses(scene, a.frames)
    env = {
        "python": platform.python_version(), "mujoco": mujoco.__version__, "MUJOCO_GL": backend,
        "cpus": os.cpu_count(), "machine": platform.machine(), "simgen": sim.__version__,
        "loadavg_start": [round(v, 2) for v in os.getloadavg()] if hasattr(os, "getloadavg") else None,
    }
    info = {"scene": scene_src, "instances": len(scene.instances), "geoms": cs.ngeom, "mesh_assets": cs.n_meshes,
            "asset_triangles": cs.n_faces, "drawn_triangles": int(sum(
                int(cs.model.mesh_facenum[cs.model.geom_dataid[g]]) for g in range(cs.ngeom))),
            "scene_load_s": round(load_s, 3), "compile_s": round(compile_s, 3),
            "mjspec_build_s": round(cs.build_s, 3), "mujoco_compile_s": round(cs.compile_s, 3)}
    rows = []
    gl_renderer = "?"
    for size in a.sizes:
        W, H = (int(v) for v in size.lower().split("x"))
        spec = CameraSpec(f"bench-{size}", W, H, fovy_deg=60.0, near=0.1, far=500.0)
        t0 = time.perf_counter()
        r = MujocoRenderer(scene, spec)
        ctx_s = time.perf_counter() - t0
        gl_renderer = r.gl_renderer
        for mode in a.modes:
            fps = time_mode(r, poses, MODES[mode], a.warmup, a.repeats)
            rows.append({"size": size, "mode": mode, "variant": "default", "fps": statistics.median(fps),
                         "fps_all": [round(v, 2) for v in fps], "context_s": round(ctx_s, 3)})
            print(f"{size} {mode:14s} default   {statistics.median(fps):8.1f} fps", flush=True)
        r.close()
        for var in a.variants:
            kw = {"shadows": dict(shadows=True), "tiles4": dict(tiles=4), "noskybox": dict(skybox=False),
                  "tex64": dict(texture_size=64), "nocull": dict(cull=False), "pool2": dict(workers=2),
                  "pool4": dict(workers=4)}[var]
            cls = RendererPool if "workers" in kw else MujocoRenderer
            with cls(scene, spec, **kw) as r:
                for mode in [m for m in a.modes if m in ("rgb", "rgb+seg", "rgb+seg+depth")]:
                    fps = time_mode(r, poses, MODES[mode], a.warmup, a.repeats)
                    rows.append({"size": size, "mode": mode, "variant": var, "fps": statistics.median(fps),
                                 "fps_all": [round(v, 2) for v in fps]})
                    print(f"{size} {mode:14s} {var:9s} {statistics.median(fps):8.1f} fps", flush=True)
    # CPU-side cost of decoding one frame's labels and depth (numpy), for reference
    W, H = (int(v) for v in a.sizes[0].lower().split("x"))
    seg = np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)
    sem, inst = np.empty((H, W), np.uint16), np.empty((H, W), np.uint32)
    t = time.perf_counter()
    for _ in range(50):
        np.copyto(sem, seg[::-1, :, 2])
        np.left_shift(seg[::-1, :, 1], 8, out=inst, dtype=np.uint32)
        np.bitwise_or(inst, seg[::-1, :, 0], out=inst)
    decode_ms = (time.perf_counter() - t) / 50 * 1000

    env["loadavg_end"] = [round(v, 2) for v in os.getloadavg()] if hasattr(os, "getloadavg") else None
    result = {"env": {**env, "gl_renderer": gl_renderer}, "scene": info, "frames_per_call": a.frames,
              "repeats": a.repeats, "label_decode_ms": round(decode_ms, 3), "rows": rows}
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(result, indent=2) + "\n")
    print()
    print(f"GL: {gl_renderer} (MUJOCO_GL={backend}); Python {env['python']}, MuJoCo {env['mujoco']}, {env['cpus']} CPUs; "
          f"load average {env['loadavg_start']} -> {env['loadavg_end']}")
    print(f"scene: {info['scene']}: {info['instances']} instances, {info['geoms']} geoms, {info['mesh_assets']} mesh assets, "
          f"{info['drawn_triangles']} triangles drawn; compiled in {info['compile_s']} s; label decode {decode_ms:.2f} ms/frame")
    print()
    print("| size | mode | variant | fps (median) | ms/frame |")
    print("|---|---|---|---:|---:|")
    for row in rows:
        print(f"| {row['size']} | {row['mode']} | {row['variant']} | {row['fps']:.1f} | {1000 / row['fps']:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
