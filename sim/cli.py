"""The ``simgen`` command line: parse arguments, call a library function, print a short result.

User errors (bad files, fields, arguments) exit with status 2 and one line on stderr,
``simgen: error: ...``, never a traceback.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .errors import ConfigError, SimgenError


def _pose_arg(text: str):
    """``x,y,z,yaw_deg`` -> 4x4 world_from_sensor."""
    import numpy as np

    from .transforms import pose_matrix

    from .schema import MAX_COORD

    try:
        v = [float(t) for t in text.split(",")]
    except ValueError:
        raise ConfigError(None, "--pose", f"expected x,y,z[,yaw_deg] numbers, got '{text}'") from None
    if len(v) not in (3, 4, 6):
        raise ConfigError(None, "--pose", f"expected x,y,z[,yaw_deg] or x,y,z,roll,pitch,yaw (deg), got '{text}'")
    if not all(np.isfinite(v)):
        raise ConfigError(None, "--pose", f"expected finite numbers, got NaN or infinity in '{text}'")
    if max(abs(t) for t in v[:3]) > MAX_COORD or max((abs(t) for t in v[3:]), default=0.0) > 36000:
        raise ConfigError(None, "--pose", f"expected x, y, z within +-{MAX_COORD:g} m and angles within "
                          f"+-36000 deg, got '{text}'")
    rpy = (0.0, 0.0, v[3]) if len(v) == 4 else (tuple(v[3:6]) if len(v) == 6 else (0.0, 0.0, 0.0))
    return pose_matrix(v[:3], rpy)


from .cli_args import lidar_spec_arg as _lidar_spec  # noqa: E402  (kept: the name older code imports)


def default_sensor_pose(scene, height: float = 1.8):
    """A pose on the scene's first route (or the origin), heading along it."""
    import numpy as np

    from .capture.route import poses_along_route

    if scene.routes:
        route = next(iter(scene.routes.values()))
        return poses_along_route(route, 1.0, height, count=1)[0]
    T = np.eye(4)
    T[2, 3] = height
    return T


# -- commands -----------------------------------------------------------------------------------
def cmd_scenes(args) -> int:
    from .registry import list_scenes

    for name, desc in list_scenes().items():
        print(f"{name:12s} {desc}")
    return 0


def cmd_scene_show(args) -> int:
    from .registry import load_scene

    scene = load_scene(args.name, args.seed)
    s = scene.summary()
    if args.json:
        print(json.dumps(s, indent=1))
        return 0
    print(f"scene {s['name']} (seed {s['seed']}): {s['objects']} objects, {s['triangles']} triangles")
    print(f"bounds: {s['bounds_min']} .. {s['bounds_max']} m")
    for k, v in s["routes"].items():
        print(f"route {k}: {v} m")
    print("layers:")
    for l in s["layers"]:
        if l["triangles"] or args.all_layers:
            print(f"  {l['id']:3d} {l['name']:14s} rgb{tuple(l['color'])}  {l['triangles']} triangles")
    print("prefabs:")
    for p in s["prefabs"]:
        if p["instances"] or args.all_prefabs:
            print(f"  {p['name']:22s} {p['instances']:5d} instances  {p['parts']} parts  {p['triangles']} triangles each")
    return 0


def cmd_scene_export(args) -> int:
    from .io.mesh_export import check_mesh_path, export_scene_mesh
    from .io.outdir import check_out, claimed

    check_out(args.out, command="scene export", kind="file", overwrite=args.overwrite)
    check_mesh_path(args.out)
    from .registry import load_scene

    scene = load_scene(args.name, args.seed)
    with claimed(args.out, "scene export", kind="file", overwrite=args.overwrite):
        export_scene_mesh(scene, args.out)
    print(f"wrote {args.out} ({scene.world_mesh().n_faces} triangles)")
    return 0


def cmd_sensors(args) -> int:
    from .sensors.presets import LIDAR_PRESETS

    for name, p in LIDAR_PRESETS.items():
        spec = p.make(**{k: v[0] for k, v in p.options.items()})
        opts = ", ".join(f"{k} in {list(v)}" for k, v in p.options.items())
        print(f"{name:12s} {spec.rows:3d} x {spec.columns:<5d} {spec.min_range}-{spec.max_range} m  "
              f"{p.description}  [{opts}]")
        if args.sources:
            print(f"{'':12s} source: {spec.source}")
    try:
        from .sensors.camera import CAMERA_PRESETS
    except ImportError:
        return 0
    import math

    for name, cp in CAMERA_PRESETS.items():
        c = cp.make()
        fx, fy, _, _ = c.intrinsics
        hfov, vfov = (math.degrees(2 * math.atan(c.width / 2 / fx)), math.degrees(2 * math.atan(c.height / 2 / fy)))
        print(f"{name:12s} camera {c.width} x {c.height} px, fov {hfov:.1f} x {vfov:.1f} deg (h x v)  {cp.description}")
        if args.sources:
            print(f"{'':12s} source: {cp.source}")
    if args.sources:
        from .sensors import camera, presets
        print("\nsource tags (the [TAG]s above):")
        tags = source_tags(presets.__doc__)
        for tag, text in source_tags(camera.__doc__).items():
            tags[tag] = f"{tags[tag]}; cameras: {text}" if tag in tags and tags[tag] != text else text
        for tag, text in sorted(tags.items()):
            print(f"  [{tag}] {text}")
    return 0


def source_tags(doc: str | None) -> dict[str, str]:
    """``- [TAG] text`` entries (continuation lines joined) of a module docstring's source list."""
    import re

    out: dict[str, str] = {}
    cur = None
    for line in (doc or "").splitlines():
        m = re.match(r"^\s*-\s*\[([A-Z0-9_]+)\]\s*(.*)$", line)
        if m:
            cur = m.group(1)
            out[cur] = m.group(2).strip()
        elif cur and line.startswith("  ") and line.strip() and not line.strip().startswith("-"):
            out[cur] += " " + line.strip()
        else:
            cur = None
    return out


def cmd_lidar(args) -> int:
    from .registry import load_scene

    from .io.lidar_export import own_scan, write_scan
    from .io.outdir import check_out, claimed

    spec = _lidar_spec(args)
    pose = _pose_arg(args.pose) if args.pose is not None else None
    out = Path(args.out)
    policy = dict(own=own_scan, overwrite=args.overwrite)
    check_out(out, command="lidar", **policy)  # before any work: a refused --out costs nothing
    scene = load_scene(args.scene, args.seed)
    if pose is None:
        pose = default_sensor_pose(scene, args.height)
    scans = spec.cast(scene, pose[None], seed=args.seed, backend=args.backend)
    with claimed(out, "lidar", **policy):
        write_scan(scans, 0, out, scene=scene, seed=args.seed)
    hits = float(scans.hit[0].mean())
    if hits == 0:
        print(f"simgen: warning: no ray of the {spec.rows}x{spec.columns} scan returned (0%): is the sensor "
              f"inside a solid, above everything with all beams up, or farther than {spec.max_range:g} m from "
              "any surface? (--pose x,y,z,yaw_deg)", file=sys.stderr)
    print(f"wrote {out}: {spec.name} {spec.rows}x{spec.columns}, {hits:.1%} returns, "
          f"range {float(scans.range[0][scans.hit[0]].min()) if hits else 0:.2f}-"
          f"{float(scans.range[0].max()):.2f} m")
    return 0


def cmd_golden(args) -> int:
    from .golden import check_goldens, update_goldens

    root = Path(args.root) if args.root else None
    if args.action == "update":
        update_goldens(args.cases or None, backend=args.backend, root=root)
        return 0
    return 1 if check_goldens(args.cases or None, backend=args.backend, root=root) else 0


def cmd_render(args) -> int:
    from .registry import load_scene
    from .sensors.camera import Appearance, camera_preset

    from .io.camera_export import own_frame
    from .io.outdir import check_out, claimed

    spec = camera_preset(args.camera)
    if getattr(args, "labels", None) is not None:
        spec = spec.with_(labels=args.labels)
    pose = _pose_arg(args.pose) if args.pose is not None else None
    policy = dict(own=own_frame, overwrite=args.overwrite)
    check_out(args.out, command="render", **policy)
    scene = load_scene(args.scene, args.seed)
    if pose is None:
        pose = default_sensor_pose(scene, args.height)
    appearance = Appearance.from_seed(args.appearance_seed) if args.appearance_seed is not None else None
    from .backends.cameras import get_camera_renderer
    from .io.camera_export import write_frame

    with get_camera_renderer(scene, spec, appearance, backend=args.backend) as renderer:
        frames = renderer.render(pose[None])
    frames.seed = args.seed
    with claimed(args.out, "render", **policy):
        out = write_frame(Path(args.out), frames, 0, binary_class=args.binary_class)
    sem = frames.semantic[0]
    print(f"wrote {out}: {spec.name} {spec.width}x{spec.height}, {len(set(sem.ravel().tolist()) - {0})} layers visible")
    return 0


def cmd_demo(args) -> int:
    from .demo import run_demo

    run_demo(out=Path(args.out), frames=args.frames, seed=args.seed, spacing=args.spacing,
             camera=args.camera, lidar=args.sensor, columns=args.columns, overwrite=args.overwrite)
    return 0


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    ap = argparse.ArgumentParser(prog="simgen", description="Simulated LiDAR and camera data with perfect ground truth.")
    ap.add_argument("--version", action="version", version=f"simgen {__version__}")
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="COMMAND")

    p = sub.add_parser("scenes", help="list built-in scenes")
    p.set_defaults(fn=cmd_scenes)

    p = sub.add_parser("scene", help="inspect or export a scene")
    ss = p.add_subparsers(dest="scene_cmd", required=True, metavar="ACTION")
    q = ss.add_parser("show", help="layers, prefabs, object and triangle counts")
    q.add_argument("name", help="built-in scene name or scene YAML path")
    q.add_argument("--seed", type=int, default=0)
    q.add_argument("--json", action="store_true", help="print the summary as JSON")
    q.add_argument("--all-layers", action="store_true", help="also list layers with no triangles")
    q.add_argument("--all-prefabs", action="store_true", help="also list prefabs with no instances")
    q.set_defaults(fn=cmd_scene_show)
    q = ss.add_parser("export", help="write the world-frame mesh with per-face layer and instance ids")
    q.add_argument("name")
    q.add_argument("--seed", type=int, default=0)
    q.add_argument("--out", required=True, help="FILE.ply | FILE.obj | FILE.glb")
    q.add_argument("--overwrite", action="store_true", help="replace an existing file at --out")
    q.set_defaults(fn=cmd_scene_export)

    p = sub.add_parser("sensors", help="list sensor presets")
    p.add_argument("--sources", action="store_true", help="print the source of every preset's numbers")
    p.set_defaults(fn=cmd_sensors)

    p = sub.add_parser("lidar", help="cast one LiDAR scan and export panoramas and point clouds")
    p.add_argument("--scene", default="town")
    p.add_argument("--sensor", default="os1-128", help="preset name or custom sensor YAML")
    p.add_argument("--columns", type=int, help="columns per sweep (preset option)")
    p.add_argument("--resolution", type=float, help="angular resolution in degrees (2D scanners)")
    p.add_argument("--pose", help="x,y,z,yaw_deg in the world frame (default: on the scene's route)")
    p.add_argument("--height", type=float, default=1.8, help="sensor height above the route for the default pose (m)")
    p.add_argument("--noise", action="store_true", help="enable the preset's realistic noise model")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--backend", default="auto", choices=["auto", "warp", "embree"])
    p.add_argument("--out", required=True, help="scan folder (a new one, or an earlier scan's: it is replaced)")
    p.add_argument("--overwrite", action="store_true", help="replace whatever else is at --out (atomically)")
    p.set_defaults(fn=cmd_lidar)

    p = sub.add_parser("render", help="render camera RGB, segmentation and depth with MuJoCo")
    p.add_argument("--scene", default="town")
    p.add_argument("--camera", default="rgb-960x540")
    p.add_argument("--pose", help="x,y,z,yaw_deg (default: on the scene's route)")
    p.add_argument("--height", type=float, default=1.5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--appearance-seed", type=int, default=None, help="lighting/colour variation seed")
    p.add_argument("--binary-class", default=None, help="also write a binary mask for this layer/group (e.g. tree)")
    p.add_argument("--labels", default=None, choices=["render", "raycast"],
                   help="segmentation/instance/depth from MuJoCo's label pass (render) or from one ray per pixel on "
                        "the LiDAR's ray caster (raycast; RGB stays MuJoCo's); default: the camera spec's")
    p.add_argument("--backend", default="auto", choices=["auto", "warp", "embree"], help="ray caster for --labels raycast")
    p.add_argument("--out", required=True, help="frame folder (a new one, or an earlier frame's: it is replaced)")
    p.add_argument("--overwrite", action="store_true", help="replace whatever else is at --out (atomically)")
    p.set_defaults(fn=cmd_render)

    from .capture.cli_commands import register as register_capture

    register_capture(sub)
    from .randomize.cli import register as register_scenario

    register_scenario(sub)  # simgen scenario list|show
    from placerec.cli import register as register_placerec

    register_placerec(sub)  # the trainers import torch (the "train" extra) only when they run
    from segmentation.cli import register as register_segmentation

    register_segmentation(sub)

    p = sub.add_parser("golden", help="golden panoramas for the regression tests")
    p.add_argument("action", choices=["update", "check"], help="update: re-cast and rewrite; check: compare "
                   "(exit 1 on a mismatch)")
    p.add_argument("cases", nargs="*", help="case names (default: all; python -m sim.golden list)")
    p.add_argument("--root", default=None, help="golden folder (default: tests/golden of the checkout)")
    p.add_argument("--backend", default="auto", choices=["auto", "warp", "embree"], help="ray-casting backend")
    p.set_defaults(fn=cmd_golden)

    p = sub.add_parser("demo", help="the built-in town, a short drive: LiDAR panoramas, camera RGB/segmentation, a preview")
    p.add_argument("--out", default="out/demo")
    p.add_argument("--frames", type=int, default=8)
    p.add_argument("--spacing", type=float, default=10.0, help="metres between frames")
    p.add_argument("--sensor", default="os1-128")
    p.add_argument("--columns", type=int, default=1024)
    p.add_argument("--camera", default="rgb-640x480")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--overwrite", action="store_true", help="replace whatever else is at --out (atomically)")
    p.set_defaults(fn=cmd_demo)
    from .cli_help import fill_missing_help

    fill_missing_help(ap)  # shared help lines for flags a parser left without one
    return ap


_OPTIONAL_MODULES = {"torch": "train", "torchvision": "train", "timm": "train", "segmentation_models_pytorch": "train",
                     "pytorch_metric_learning": "train", "faiss": "train", "torchmetrics": "train",
                     "ouster": "ouster", "open3d": "bench", "ray": "distributed",
                     "pycocotools": "exports", "rosbags": "exports", "pypcd4": "exports", "laspy": "exports",
                     "rerun": "exports"}


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    ok = False
    try:
        _check_seed_flags(args)
        rc = int(args.fn(args) or 0)
        ok = rc == 0
        return rc
    except SimgenError as e:
        line = " ".join(p.strip() for p in _as_flag(e, args).splitlines() if p.strip())  # one line, always
        print(f"simgen: error: {line}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as e:
        extra = _OPTIONAL_MODULES.get((e.name or "").split(".")[0])
        if extra is None:
            raise
        print(f"simgen: error: this command needs the optional '{extra}' extra (missing module '{e.name}'): "
              f"pip install 'simgen[{extra}]'", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("simgen: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except OSError as e:  # a full disk, a read-only or unwritable folder: one line (writes are atomic)
        from .io.outdir import USER_ERRNOS, os_error_line
        if e.errno not in USER_ERRNOS:
            raise
        print(f"simgen: error: {os_error_line(e)}", file=sys.stderr)
        return 2
    finally:
        _close_process_group(ok)


def _check_seed_flags(args) -> None:
    """Every ``--...seed`` flag (``--seed``, ``--scene-seed``, ``--appearance-seed``, ...) in
    0..2**32-1 before any work: seeds are 32-bit words, so a larger or negative one would
    silently give another seed's output."""
    from .generation.inputs import MAX_SEED

    for name, v in sorted(vars(args).items()):
        if name.endswith("seed") and isinstance(v, int) and not isinstance(v, bool) and not 0 <= v <= MAX_SEED:
            flag = "--" + name.replace("_", "-")
            raise ConfigError(None, flag, f"expected an integer in 0..{MAX_SEED} (32-bit), got {v}")


def _as_flag(e: SimgenError, args) -> str:
    """A ConfigError about an argument (no file, field = the argument's name) names the flag:
    ``--scene: ...`` rather than ``<config>: scene: ...``. A dotted field (``data.pos_threshold_m``)
    is a config field even where its section shares a flag's name (``--data``, ``--sim``)."""
    if (isinstance(e, ConfigError) and e.source is None and e.field and not str(e.field).startswith("-")
            and "." not in str(e.field)):
        head = str(e.field).split("[")[0]
        if head and head != "fn" and getattr(args, head, None) is not None:
            return f"--{str(e.field).replace('_', '-')}: {e.problem}"
        if head == "scene" and getattr(args, "name", None) is not None:  # scene show|export NAME
            return f"NAME: {e.problem}"
    return str(e)


def _close_process_group(ok: bool = False) -> None:
    """Leave a torch.distributed group a trainer joined under torchrun (:mod:`sim.ddp`). After a
    command that succeeded on gloo (CPU ranks), first a barrier: no rank tears its group down (its
    worker threads, its connections) while another still has a collective or a send to it in
    flight (PyTorch's advice for a clean exit). After a failure there is none: the other ranks
    may be waiting in another collective, and a barrier would hang them; a barrier whose peer has
    already left is ignored. Not on NCCL, whose watchdog aborts a rank whose barrier outlasts its
    timeout (10 min), e.g. while rank 0 alone evaluates after training."""
    dist = sys.modules.get("torch.distributed")
    if dist is None or not dist.is_available() or not dist.is_initialized():
        return
    rank = dist.get_rank()
    if ok and dist.get_backend() == "gloo":
        try:
            dist.barrier()
        except Exception:  # (a rank that failed has left: nothing to wait for)
            pass
    dist.destroy_process_group()
    if ok and rank > 0:
        _exit_now(0)


def _exit_now(code: int) -> None:
    """End a rank other than 0 that finished its command: standard streams flushed, the set-up
    cache's background writes finished, the atexit handlers run, then ``os._exit`` -- no
    interpreter finalization. There, now and then (in 1 of 5 full test runs on this 2-core box, 1
    of 3 the day before; never in ~20 runs of the test alone), a gloo rank 1 aborted with
    ``terminate called without an active exception``: a native thread still joinable when a C++
    object holding it was destroyed, after the rank had done all its work (torchrun then failed
    the run). Such a rank writes no files (rank 0 writes every output), so nothing is left
    unwritten."""
    import atexit
    import os

    for f in (sys.stdout, sys.stderr):
        try:
            f.flush()
        except Exception:
            pass
    cache = sys.modules.get("sim.cache")
    if cache is not None:
        cache.flush()
    atexit._run_exitfuncs()
    os._exit(code)


if __name__ == "__main__":
    sys.exit(main())
