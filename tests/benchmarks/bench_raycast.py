"""Ray-casting throughput: simgen's backends against Open3D's RaycastingScene (CPU) and Warp on
CUDA over batches of poses (GPU). See tests/benchmarks/README.md.

    python tests/benchmarks/bench_raycast.py                       # CPU, town (or a stand-in)
    python tests/benchmarks/bench_raycast.py --device cuda --poses 1,16,64 --triangles 1000000
    python tests/benchmarks/bench_raycast.py --json results.json

Every number is measured here, on this machine, now: median wall time of ``--repeats`` runs after
one warm-up, the contenders interleaved round-robin so that a change in machine load hits them
alike. rays/s = rays cast per second of wall time (for simgen's ``cast`` that includes building
the world rays, post-processing and the ScanBatch; Open3D's ``cast_rays`` only traces).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import sim  # noqa: E402
from sim.procedural import primitives as prim  # noqa: E402
from sim.scene import Instance, Material, MeshData, Part, Prefab, Scene  # noqa: E402
from sim.transforms import pose_from_xyzyaw  # noqa: E402


# -- scenes ---------------------------------------------------------------------------------------
def synthetic_scene(n_triangles: int, seed: int = 0, canopy_subdivisions: int = 3) -> Scene:
    """A town-like stand-in: a 200 m ground grid, ~120 box buildings (rotated, 4-30 m tall) and
    trees (16-sided trunk + icosphere canopy) added until ``n_triangles`` is reached."""
    rng = np.random.default_rng(seed)
    s = Scene("synthetic-town", seed)
    s.add_material(Material("asphalt", reflectivity=0.1))
    s.add_material(Material("concrete", reflectivity=0.4))
    s.add_material(Material("foliage", reflectivity=0.6))
    n = 100
    xs = np.linspace(-100.0, 100.0, n + 1)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    V = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    s.add_prefab(Prefab("ground", [Part("main", MeshData(V, F))], layer="road", material="asphalt"))
    s.add_instance(Instance("ground"))
    s.add_prefab(Prefab("building", [Part("main", prim.box(rng)["main"])], layer="building", material="concrete"))
    trunk = prim.cylinder(rng, radius=0.2, height=3.0, sections=16)["main"]
    canopy = prim.sphere(rng, radius=1.5, subdivisions=canopy_subdivisions)["main"]
    s.add_prefab(Prefab("tree", [Part("trunk", trunk, layer="tree_trunk"),
                                 Part("canopy", canopy, pose_from_xyzyaw(0, 0, 2.5), layer="tree_canopy",
                                      material="foliage")]))
    for _ in range(120):
        x, y = rng.uniform(-90, 90, 2)
        if abs(x) < 8 and abs(y) < 8:
            continue
        s.add_instance(Instance("building", pose_from_xyzyaw(x, y, 0, rng.uniform(0, 90)),
                                scale=rng.uniform([5, 5, 4], [20, 20, 30])))
    per_tree = trunk.n_faces + canopy.n_faces
    n_trees = max(0, (n_triangles - s.world_mesh().n_faces) // per_tree + 1)
    for _ in range(n_trees):
        x, y = rng.uniform(-95, 95, 2)
        s.add_instance(Instance("tree", pose_from_xyzyaw(x, y, 0, rng.uniform(0, 360)), scale=rng.uniform(0.7, 1.4)))
    return s


def add_trees(scene: Scene, n_triangles: int, seed: int = 1, canopy_subdivisions: int = 3) -> int:
    """Add synthetic trees (16-sided trunk + icosphere canopy) at random places within the
    scene's xy bounds until it has ``n_triangles``; returns how many were added."""
    rng = np.random.default_rng(seed)
    if "bench_foliage" not in scene.materials:
        scene.add_material(Material("bench_foliage", reflectivity=0.6))
    trunk = prim.cylinder(rng, radius=0.2, height=3.0, sections=16)["main"]
    canopy = prim.sphere(rng, radius=1.5, subdivisions=canopy_subdivisions)["main"]
    scene.add_prefab(Prefab("bench_tree", [Part("trunk", trunk, layer="tree_trunk"),
                                           Part("canopy", canopy, pose_from_xyzyaw(0, 0, 2.5), layer="tree_canopy",
                                                material="bench_foliage")]))
    have = scene.world_mesh().n_faces
    lo, hi = scene.world_mesh().vertices[:, :2].min(0), scene.world_mesh().vertices[:, :2].max(0)
    n = max(0, -(-(n_triangles - have) // (trunk.n_faces + canopy.n_faces)))
    for _ in range(n):
        x, y = rng.uniform(lo, hi)
        scene.add_instance(Instance("bench_tree", pose_from_xyzyaw(x, y, 0, rng.uniform(0, 360)),
                                    scale=rng.uniform(0.7, 1.4)))
    return n


def load_bench_scene(name: str, min_triangles: int, canopy_subdivisions: int = 3) -> tuple[Scene, str]:
    """``sim.load_scene(name, 0)``, topped up with synthetic trees to ``min_triangles`` if asked;
    falls back to :func:`synthetic_scene` when the scene cannot be loaded (and says so)."""
    try:
        scene = sim.load_scene(name, 0)
        note = f"scene '{name}' (seed 0)"
    except Exception as e:  # the built-in town may not exist yet
        scene = synthetic_scene(min_triangles, canopy_subdivisions=canopy_subdivisions)
        return scene, (f"scene '{name}' not available ({type(e).__name__}: {e}); "
                       f"using a synthetic stand-in (ground grid, boxes, trees)")
    if scene.world_mesh().n_faces < min_triangles:
        n = add_trees(scene, min_triangles, canopy_subdivisions=canopy_subdivisions)
        note += f" + {n} synthetic trees to reach {min_triangles} triangles"
    return scene, note


def sensor_poses(scene: Scene, n: int, seed: int = 0) -> np.ndarray:
    """n world_from_sensor poses 1.8 m up: along the scene's first route if it has one (heading
    along the route), else near the origin."""
    rng = np.random.default_rng(seed)
    if scene.routes:
        route = np.asarray(next(iter(scene.routes.values())), float)
        k = rng.integers(0, len(route) - 1, n)
        seg = route[k + 1] - route[k]
        yaw = np.degrees(np.arctan2(seg[:, 1], seg[:, 0]))
        return np.stack([pose_from_xyzyaw(route[i, 0], route[i, 1], route[i, 2] + 1.8, y) for i, y in zip(k, yaw)])
    return np.stack([pose_from_xyzyaw(*rng.uniform(-6, 6, 2), 1.8, rng.uniform(0, 360)) for _ in range(n)])


def world_rays(spec, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    o, d = spec.ray_pattern()
    o = o.reshape(-1, 3) @ pose[:3, :3].T + pose[:3, 3]
    d = d.reshape(-1, 3) @ pose[:3, :3].T
    return np.ascontiguousarray(o, np.float32), np.ascontiguousarray(d, np.float32)


# -- timing -------------------------------------------------------------------------------------------
def interleaved(fns: dict, repeats: int, cpu: dict | None = None) -> dict[str, list[float]]:
    """Warm each up once, then time them round-robin ``repeats`` times (seconds of wall time;
    ``cpu``, if given, gets each call's process CPU time, all threads, in seconds)."""
    for f in fns.values():
        f()
    times = {k: [] for k in fns}
    if cpu is not None:
        cpu.update({k: [] for k in fns})
    for _ in range(repeats):
        for k, f in fns.items():
            c0 = time.process_time()
            t0 = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t0)
            if cpu is not None:
                cpu[k].append(time.process_time() - c0)
    return times


def markdown_table(rows: list[dict], cols: list[tuple[str, str]]) -> str:
    head = "| " + " | ".join(c[1] for c in cols) + " |"
    sep = "|" + "|".join("---" for _ in cols) + "|"
    body = ["| " + " | ".join(str(r.get(c[0], "")) for c in cols) + " |" for r in rows]
    return "\n".join([head, sep, *body])


def machine_info() -> dict:
    info = {"python": platform.python_version(), "platform": platform.platform(), "cpu_count": os.cpu_count()}
    try:
        info["usable_cpus"] = len(os.sched_getaffinity(0))
        info["loadavg_1m"] = round(os.getloadavg()[0], 2)
    except (AttributeError, OSError):
        pass
    try:
        with open("/proc/cpuinfo") as f:
            info["cpu_model"] = next(l.split(":", 1)[1].strip() for l in f if l.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return info


# -- CPU ------------------------------------------------------------------------------------------------
def bench_cpu(args) -> dict:
    from sim.backends.embree_raycast import EmbreeRaycaster
    from sim.backends.warp_raycast import WarpRaycaster

    scene, note = load_bench_scene(args.scene, args.triangles or 300_000)
    wm = scene.world_mesh()
    spec = sim.lidar_preset("os1-128", columns=2048)
    pose = sensor_poses(scene, 1)[0]
    n_rays = spec.n_rays
    print(f"# CPU ray casting: {note}")
    print(f"# {wm.n_faces} triangles, {spec.name} x {spec.columns} = {n_rays} rays per scan, "
          f"{args.repeats} repeats (median), machine: {machine_info()}")

    t0 = time.perf_counter()
    w1 = WarpRaycaster(scene, "cpu", threads=1)
    t_warp_build = time.perf_counter() - t0
    w2 = WarpRaycaster(scene, "cpu", threads=2)
    t0 = time.perf_counter()
    e1 = EmbreeRaycaster(scene, threads=1)
    t_embree_build = time.perf_counter() - t0
    et = EmbreeRaycaster(scene)  # default: one thread per usable CPU (the auto CPU path)
    e1x = EmbreeRaycaster(scene, threads=1, packets=False)  # embreex's one-ray loop (before packets)
    o, d = world_rays(spec, pose)
    max_t = spec.max_range - spec.beam_origin_offset_m
    nt = et.threads

    fns = {
        "simgen warp-cpu, 1 thread: cast": lambda: w1.cast(spec, pose),
        "simgen warp-cpu, 2 threads: cast": lambda: w2.cast(spec, pose),
        "simgen embree, 1 thread: cast": lambda: e1.cast(spec, pose),
        f"simgen embree, {nt} threads: cast (auto CPU path)": lambda: et.cast(spec, pose),
        "simgen embree, 1 thread: cast, one-ray trace (packets off)": lambda: e1x.cast(spec, pose),
        "simgen embree, 1 thread: trace only": lambda: e1.trace(o, d, max_t),
        f"simgen embree, {nt} threads: trace only": lambda: et.trace(o, d, max_t),
    }
    o3d_note = None
    try:
        import open3d as o3d

        rs = o3d.t.geometry.RaycastingScene()
        rs.add_triangles(o3d.core.Tensor(wm.vertices), o3d.core.Tensor(wm.faces.astype(np.uint32)))
        rays = o3d.core.Tensor(np.concatenate([o, d], 1))
        fns["Open3D RaycastingScene.cast_rays (peer)"] = lambda: rs.cast_rays(rays)
        fns["Open3D cast_rays, 1 thread"] = lambda: rs.cast_rays(rays, nthreads=1)
    except Exception as e:  # pragma: no cover (optional)
        o3d_note = f"Open3D unavailable: {type(e).__name__}: {e}"
        print("#", o3d_note)

    # sanity: the contenders see the same scene
    ref = e1.cast(spec, pose)
    check = {"warp vs embree hit agreement": float((w2.cast(spec, pose).hit == ref.hit).mean())}
    if o3d_note is None:
        t_o3d = rs.cast_rays(rays)["t_hit"].numpy().reshape(spec.shape)
        both = np.isfinite(t_o3d) & ref.hit[0]
        check["open3d vs embree max |dt| (m) on common hits"] = float(np.abs(t_o3d[both] + spec.beam_origin_offset_m
                                                                              - ref.range[0][both]).max())

    cpu: dict = {}
    times = interleaved(fns, args.repeats, cpu)
    peer = "Open3D RaycastingScene.cast_rays (peer)"
    peer_rate = n_rays / np.median(times[peer]) if peer in times else None
    # CPU time (process, all threads) against Open3D at the same thread count: 1-thread rows
    # against Open3D with nthreads=1, the others against Open3D's automatic thread count
    peer1 = "Open3D cast_rays, 1 thread"
    rows = []
    for k, ts in times.items():
        med = float(np.median(ts))
        rate = n_rays / med
        c = float(np.median(cpu[k]))
        ref = peer1 if ("1 thread" in k and peer1 in cpu) else peer
        rows.append({"method": k, "ms": f"{med * 1e3:.1f}", "Mrays/s": f"{rate / 1e6:.2f}",
                     "vs Open3D": f"{rate / peer_rate:.2f}x" if peer_rate else "n/a",
                     "cpu_ms": f"{c * 1e3:.1f}",
                     "vs Open3D (CPU)": f"{np.median(cpu[ref]) / c:.2f}x vs {'1 thread' if ref == peer1 else 'auto'}"
                     if ref in cpu else "n/a",
                     "median_s": med, "rays_per_s": rate, "all_s": [round(t, 5) for t in ts],
                     "cpu_median_s": c, "cpu_all_s": [round(t, 5) for t in cpu[k]]})
    # dynamic instance update cost: refit (warp) vs rebuild (embree)
    iid = 2 if len(scene.instances) >= 2 else 1
    p_iid = w1.instance_pose(iid)
    t0 = time.perf_counter()
    w1.set_instance_pose(iid, p_iid)
    t_refit = time.perf_counter() - t0
    e1.set_instance_pose(iid, p_iid)
    t0 = time.perf_counter()
    e1._build()
    t_rebuild = time.perf_counter() - t0
    extra = {"warp_bvh_build_s": t_warp_build, "embree_build_s": t_embree_build,
             "warp_refit_one_instance_s": t_refit, "embree_rebuild_s": t_rebuild,
             "embree_last_cast_stats_ms": {k: round(v * 1e3, 2) if isinstance(v, float) else v
                                           for k, v in et.last_stats.items()}}
    print(f"# build: warp BVH {t_warp_build:.3f} s, embree {t_embree_build:.3f} s; set_instance_pose: "
          f"warp refit {t_refit * 1e3:.1f} ms, embree rebuild {t_rebuild * 1e3:.1f} ms")
    print(f"# checks: {check}")
    print(f"# embree {nt} threads, last cast (ms; trace summed over chunks): {extra['embree_last_cast_stats_ms']}")
    print(f"# load average after: {machine_info().get('loadavg_1m')}")
    print()
    print(markdown_table(rows, [("method", "method"), ("ms", "ms / scan"), ("Mrays/s", "Mrays/s"),
                                ("vs Open3D", "vs Open3D"), ("cpu_ms", "CPU ms / scan"),
                                ("vs Open3D (CPU)", "vs Open3D, CPU time, same threads")]))
    for r in (w1, w2, e1, et):
        r.close()
    return {"mode": "cpu", "note": note, "triangles": int(wm.n_faces), "rays_per_scan": n_rays,
            "repeats": args.repeats, "machine": machine_info(), "open3d": o3d_note or "ok",
            "checks": check, "extra": extra, "results": rows}


# -- GPU --------------------------------------------------------------------------------------------------
def bench_cuda(args) -> dict:
    import warp as wp

    from sim.backends import _post
    from sim.backends.warp_raycast import WarpRaycaster

    _post.init_warp()
    if not wp.is_cuda_available():
        raise SystemExit("--device cuda: Warp sees no CUDA device")
    dev = wp.get_device(args.device)
    target = args.triangles or 1_000_000
    scene, note = load_bench_scene(args.scene, target, canopy_subdivisions=4)
    wm = scene.world_mesh()
    spec = sim.lidar_preset("os1-128", columns=2048)
    n_rays = spec.n_rays
    print(f"# CUDA ray casting on {dev} ({dev.name}): {note}")
    print(f"# {wm.n_faces} triangles, {spec.name} x {spec.columns} = {n_rays} rays per scan, "
          f"{args.repeats} repeats (median), machine: {machine_info()}")
    rows = []
    builds = {}
    for bvh in args.bvh:
        t0 = time.perf_counter()
        rc = WarpRaycaster(scene, dev, bvh=bvh)
        wp.synchronize_device(dev)
        builds[bvh] = time.perf_counter() - t0
        rows += _cuda_rows(rc, scene, spec, args, bvh)
    print(f"# BVH build (s): {builds}; set_instance_pose (refit) {_refit_time(rc, scene) * 1e3:.2f} ms; "
          "target: kernel >= 1e9 rays/s")
    print("# kernel = one fused launch (trace + post) into preallocated device arrays, wp.synchronize() around it;")
    print("# end-to-end = LidarSpec-style cast: poses upload, output allocation, kernel, device->host copies, ScanBatch")
    print()
    print(markdown_table(rows, [("bvh", "BVH"), ("poses", "poses / launch"), ("rays", "rays"), ("kernel_ms", "kernel ms"),
                                ("kernel Grays/s", "kernel Grays/s"), ("e2e_ms", "end-to-end ms"),
                                ("e2e Grays/s", "end-to-end Grays/s")]))
    return {"mode": "cuda", "device": str(dev), "device_name": dev.name, "note": note, "triangles": int(wm.n_faces),
            "rays_per_scan": n_rays, "repeats": args.repeats, "build_s": builds,
            "machine": machine_info(), "results": rows}


def _refit_time(rc, scene) -> float:
    import warp as wp

    iid = 2 if len(scene.instances) >= 2 else 1
    p_iid = rc.instance_pose(iid)
    t0 = time.perf_counter()
    rc.set_instance_pose(iid, p_iid)
    wp.synchronize_device(rc.device)
    return time.perf_counter() - t0


def _cuda_rows(rc, rc_scene, spec, args, bvh: str) -> list[dict]:
    import warp as wp

    from sim.backends import _post

    dev = rc.device
    n_rays = spec.n_rays
    rows = []
    for n_poses in args.poses:
        P = sensor_poses(rc_scene, n_poses, seed=n_poses)
        Pw = _post.poses_array(P, dev)
        out = _post.ScanArrays.empty(n_poses * n_rays, dev)
        rays = n_poses * n_rays

        def kernel_only():
            wp.synchronize_device(dev)
            rc.cast_arrays(spec, Pw, out=out, synchronize=True)

        def end_to_end():
            rc.cast(spec, P)

        times = interleaved({"kernel": kernel_only, "e2e": end_to_end}, args.repeats)
        tk, te = float(np.median(times["kernel"])), float(np.median(times["e2e"]))
        rows.append({"bvh": bvh, "poses": n_poses, "rays": rays, "kernel_ms": f"{tk * 1e3:.3f}", "e2e_ms": f"{te * 1e3:.1f}",
                     "kernel Grays/s": f"{rays / tk / 1e9:.2f}", "e2e Grays/s": f"{rays / te / 1e9:.3f}",
                     "kernel_s": tk, "e2e_s": te, "kernel_rays_per_s": rays / tk, "e2e_rays_per_s": rays / te,
                     "meets_1e9": rays / tk >= 1e9})
        del out
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--device", default="cpu", help="cpu (default) or cuda / cuda:N")
    ap.add_argument("--scene", default="town", help="built-in scene name or YAML path (default town)")
    ap.add_argument("--poses", default="1,16,64", help="CUDA: poses per launch, comma-separated (default 1,16,64)")
    ap.add_argument("--triangles", type=int, default=None,
                    help="minimum triangle count (CPU default 300000 for the stand-in; CUDA default 1000000, "
                         "topping up the scene with synthetic geometry)")
    ap.add_argument("--repeats", type=int, default=None, help="timed repeats after warm-up (CPU 7, CUDA 20)")
    ap.add_argument("--bvh", default="sah", help="CUDA: Warp BVH constructors to compare, comma-separated "
                    "(sah, lbvh, median, cubql; default sah)")
    ap.add_argument("--json", default=None, help="write the results to this JSON file")
    args = ap.parse_args(argv)
    args.poses = [int(x) for x in str(args.poses).split(",") if x.strip()]
    args.bvh = [x.strip() for x in str(args.bvh).split(",") if x.strip()]
    cuda = args.device.startswith("cuda")
    if args.repeats is None:
        args.repeats = 20 if cuda else 7
    res = bench_cuda(args) if cuda else bench_cpu(args)
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2, default=str))
        print(f"\n# wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
