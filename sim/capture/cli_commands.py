"""CLI subcommands for capture and datasets: ``generate``, ``generate-placerec``, ``dataset ...``.

``register(sub)`` adds them to simgen's argparse subparsers (called from :func:`sim.cli.build_parser`).
Each command parses arguments, calls a library function and prints a short result; user errors
are :class:`~sim.errors.SimgenError` (the CLI prints ``simgen: error: ...``).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import ConfigError

__all__ = ["register", "preview"]


def _capture(args):
    if args.interval is None and args.capture_mode is None:
        return None
    mode = args.capture_mode or "time"
    return {"mode": mode, "interval": args.interval if args.interval is not None else (0.5 if mode == "time" else 2.0)}


def _vehicle(args) -> dict:
    v = {}
    if getattr(args, "speed", None) is not None:
        v["max_speed_mps"] = args.speed
    if getattr(args, "lane_offset", None) is not None:
        v["lane_offset_m"] = args.lane_offset
    return v


def _appearance(args):
    from ..sensors.camera import Appearance

    if args.vary_appearance:
        return "random"
    if args.appearance_seed is None and args.time_of_day is None:
        return None
    return Appearance.from_seed(args.appearance_seed or 0, args.time_of_day)


def _check_dataset_out(args, command: str) -> None:
    """Refuse an --out that holds something other than a dataset before any work (sim.io.outdir)."""
    from ..io.outdir import check_out, is_dataset

    check_out(args.out, command=command, own=is_dataset, overwrite=args.overwrite, writes_dataset=True)


def cmd_generate(args) -> int:
    from ..generate import generate

    _check_dataset_out(args, "generate")

    out = generate(_scene_arg(args), args.mode, args.rig, frames=args.frames, out=args.out, seed=args.seed,
                   scene_seed=args.scene_seed, rules=args.rules, route=args.route, vehicle=_vehicle(args),
                   capture=_capture(args), laps=args.laps, motion_distortion=args.motion_distortion,
                   distortion_groups=args.distortion_groups, backend=args.backend, overwrite=args.overwrite,
                   progress=not args.quiet, kitti=args.kitti, batch=args.batch, appearance=_appearance(args),
                   workers=args.workers, ray_address=args.ray_address, gpus_per_worker=args.gpus_per_worker,
                   scenario=args.scenario, disable=_disable(args), poses=_poses(args),
                   frame_format=args.format, outputs=_outputs(args), labelers=args.labelers)
    _print_done(out)
    return 0


def _outputs(args) -> list[str]:
    """--outputs LIST as names (checked by generate)."""
    return [o.strip() for o in (getattr(args, "outputs", None) or "").split(",") if o.strip()]


def _poses(args):
    """--poses read now (a bad file fails before anything is written), or None."""
    if getattr(args, "poses", None) is None:
        if getattr(args, "pose_convention", "body") != "body":
            raise ConfigError(None, "--pose-convention", "goes with --mode poses --poses FILE")
        return None
    from ..io.pose_files import read_pose_file
    return read_pose_file(args.poses, convention=args.pose_convention)


def _scene_arg(args):
    """--scene, else the scenario's scene (None), else town."""
    return args.scene if args.scene is not None else (None if args.scenario else "town")


def _disable(args):
    if not args.disable:
        return None
    if not args.scenario:
        raise ConfigError(None, "--disable", "needs --scenario (groups or randomizers of the scenario to leave out)")
    return [x.strip() for x in args.disable.split(",") if x.strip()]


def cmd_generate_placerec(args) -> int:
    from ..generate import generate_placerec

    _check_dataset_out(args, "generate-placerec")
    pe = None
    if args.pose_error is not None:
        pe = {"sigma_xy_m": args.pose_error, "sigma_z_m": args.pose_error / 4, "sigma_yaw_deg": args.pose_error,
              "tau_s": args.pose_error_tau}
    out = generate_placerec(_scene_arg(args), args.traversals, args.out, rig=args.rig, route=args.route,
                            vehicle=_vehicle(args), capture=_capture(args), frames=args.frames, seed=args.seed,
                            scene_seed=args.scene_seed, laps=args.laps, pose_error=pe,
                            motion_distortion=args.motion_distortion, distortion_groups=args.distortion_groups,
                            backend=args.backend, overwrite=args.overwrite, progress=not args.quiet,
                            kitti=args.kitti, batch=args.batch, workers=args.workers, ray_address=args.ray_address,
                            gpus_per_worker=args.gpus_per_worker, scenario=args.scenario, disable=_disable(args),
                            frame_format=args.format, outputs=_outputs(args), labelers=args.labelers)
    _print_done(out)
    return 0


def _print_done(out) -> None:
    from ..io.dataset import open as open_dataset

    ds = open_dataset(out)
    seqs = ", ".join(f"{s} ({len(ds.sequence(s))})" for s in ds.sequences)
    print(f"wrote {out}: {len(ds)} frames, sequences {seqs}; sensors {', '.join(ds.sensor_names)}")
    st = (ds.info.get("stats") or {}).get("rules")
    if st:
        rej = ", ".join(f"{k} {v}" for k, v in st["rejected"].items() if v) or "none"
        print(f"capture rules: {st['accepted']} poses accepted of {st['attempts']} candidates; rejections: {rej}")


def cmd_verify(args) -> int:
    from ..io.dataset import verify

    rep = verify(args.dir, hashes=not args.no_hashes, progress=not args.quiet)
    print(rep.summary())
    for p in rep.problems[: args.max_problems]:
        print(f"  {p}")
    if len(rep.problems) > args.max_problems:
        print(f"  ... and {len(rep.problems) - args.max_problems} more")
    for n in rep.notes:
        print(f"  note: {n}")
    return 0 if rep.ok else 1


def cmd_export_kitti(args) -> int:
    from ..io.dataset import export_kitti

    if getattr(args, "objects", False):  # the object-detection layout: sim.io.exporters.kitti_objects
        from ..io.exporters.cli import cmd_export_kitti_objects
        return cmd_export_kitti_objects(args)

    out = export_kitti(args.dir, args.out, lidar=args.lidar, camera=args.camera, noisy_poses=args.noisy_poses,
                       overwrite=args.overwrite)
    print(f"wrote {out}")
    return 0


def cmd_import_real(args) -> int:
    from ..io import real

    if sum(x is not None for x in (args.kitti, args.ouster, args.folder, args.oxford)) != 1:
        raise ConfigError(None, "import-real", "give exactly one of --kitti SEQ_DIR, --ouster RECORDING, --folder DIR, "
                          "--oxford VELODYNE_DIR")
    if args.ins is not None and args.oxford is None:
        raise ConfigError(None, "--ins", "--ins goes with --oxford")
    if args.extrinsics is not None and args.oxford is None:
        raise ConfigError(None, "--extrinsics", "--extrinsics goes with --oxford")
    if getattr(args, "sequence", None) is not None and args.kitti is None:
        raise ConfigError(None, "--sequence", "--sequence goes with --kitti")
    if args.revisit_m is not None and args.split_revisit is None:
        raise ConfigError(None, "--revisit-m", "--revisit-m goes with --split-revisit GAP_S")
    _check_dataset_out(args, "dataset import-real")
    spec = None
    if args.sensor:
        from ..cli_args import lidar_spec_arg
        spec = lidar_spec_arg(argparse.Namespace(sensor=args.sensor, columns=args.columns, resolution=None, noise=False))
    if args.kitti:
        seq = real.read_kitti_sequence(args.kitti, spec, poses=args.poses, sequence=args.sequence)
    elif args.ouster:
        import warnings
        with warnings.catch_warnings():  # its notes are printed below, as one line each
            warnings.simplefilter("ignore")
            seq = real.read_ouster(args.ouster, args.meta, poses=args.poses, spec=spec, timestamps=args.timestamps)
    elif args.oxford:
        if spec is None and args.columns is not None:
            from ..sensors import lidar_preset
            spec = lidar_preset("hdl-32e", columns=args.columns)
        seq = real.read_oxford_velodyne(args.oxford, args.ins, spec=spec, extrinsics=args.extrinsics)
    else:
        if spec is None:
            raise ConfigError(None, "--sensor", "a folder of clouds needs --sensor (preset or YAML) for the panorama")
        seq = real.read_folder(args.folder, spec, poses_csv=args.poses)
    for note in getattr(seq, "notes", []):
        print(f"simgen: warning: {note}", file=sys.stderr)
    split = None
    if args.split_revisit is not None:
        if getattr(seq, "timestamp_source", None):
            print(f"timestamps: {seq.timestamp_source}")
        split = real.revisit_split(seq, gap_s=args.split_revisit,
                                   revisit_m=args.revisit_m if args.revisit_m is not None else 5.0)
    out = real.import_real(seq, args.out, overwrite=args.overwrite, progress=not args.quiet, split=split)
    n = len(seq) if split is None else len(split.gallery) + len(split.query)
    print(f"wrote {out}: {n} frames of {seq.spec.name} {seq.spec.rows}x{seq.spec.columns}")
    if split is not None:
        print(f"revisit split (gap {split.gap_s:g} s, {split.revisit_m:g} m): gallery {len(split.gallery)}, "
              f"query {len(split.query)}, first revisit at {split.first_revisit_s:.1f} s, "
              f"{split.left_out} later frames in neither")
    return 0


# ---------------------------------------------------------------------------------------------
# preview
# ---------------------------------------------------------------------------------------------
def preview(root: str | Path, out: str | Path | None = None, *, max_frames: int = 12) -> tuple[Path, Path]:
    """Write ``contact_sheet.png`` (sampled frames: camera RGB and segmentation, LiDAR depth and
    labels) and ``trajectory.png`` (rig positions, one colour per traversal; noisy ground truth
    dashed) into ``out`` (default ``DIR/preview``). Returns both paths."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from ..io.atomic import atomic_save_figure
    from ..io.dataset import open as open_dataset
    from ..io.preview_vis import vis_image  # stored *_vis.png, or made from a compact frame's arrays

    ds = open_dataset(root)
    out = Path(out) if out is not None else ds.root / "preview"
    n = len(ds)
    if n == 0:
        raise ConfigError(str(root), None, "the dataset has no frames")
    pick = np.unique(np.linspace(0, n - 1, min(max_frames, n)).round().astype(int))
    cams = [s["name"] for s in ds.rig["sensors"] if s["type"] == "camera"]
    lids = [s["name"] for s in ds.rig["sensors"] if s["type"] == "lidar"]
    panels = [(c, "rgb.png", f"{c} RGB") for c in cams[:1]] + [(c, "semantic_vis.png", f"{c} layers") for c in cams[:1]]
    panels += [(l, "depth_vis.png", f"{l} depth") for l in lids[:1]] + [(l, "label_vis.png", f"{l} layers") for l in lids[:1]]
    widths = []
    for s, fname, _ in panels:
        img = vis_image(ds, ds[int(pick[0])], s, fname)
        if img is None:
            widths.append(1.0)
            continue
        widths.append(min(img.shape[1] / img.shape[0], 4.0))  # wide panoramas shown at 4:1
    if not panels:
        raise ConfigError(str(root), None, "nothing to preview (no camera or LiDAR images)")
    fig, axes = plt.subplots(len(pick), len(panels), figsize=(2.2 * sum(widths) + 0.5, 2.2 * len(pick) + 0.6),
                             gridspec_kw={"width_ratios": widths}, squeeze=False, dpi=100)
    for r, k in enumerate(pick):
        f = ds[int(k)]
        for c, (s, fname, title) in enumerate(panels):
            ax = axes[r][c]
            ax.set_xticks([])
            ax.set_yticks([])
            img = vis_image(ds, f, s, fname)
            if img is not None:
                ax.imshow(img, interpolation="nearest", aspect="auto")
            if r == 0:
                ax.set_title(title, fontsize=9)
            if c == 0:
                ax.set_ylabel(f"{f.id}\n{f.sequence}\nt={f.timestamp:.1f}s", fontsize=8)
    fig.suptitle(f"{ds.root.name}: scene {ds.scene}, {n} frames ({len(pick)} shown)", fontsize=10)
    from ..io.preview_labels import layer_legend, layers_in_view
    layer_legend(fig, ds.layers, layers_in_view(ds, pick))  # names and colours of the layer images
    fig.tight_layout(rect=(0, 0.7 / fig.get_figheight(), 1, 1 - 0.35 / fig.get_figheight()))
    sheet = out / "contact_sheet.png"
    atomic_save_figure(sheet, fig)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 7), dpi=100)
    cmap = plt.get_cmap("tab10")
    for i, name in enumerate(ds.sequences):
        sub = ds.sequence(name)
        xy = sub.positions()[:, :2]
        col = cmap(i % 10)
        ax.plot(xy[:, 0], xy[:, 1], "-", color=col, lw=1.2, label=f"{name} ({len(sub)})")
        ax.plot(xy[:, 0], xy[:, 1], ".", color=col, ms=3)
        ax.plot(xy[:1, 0], xy[:1, 1], "o", color=col, ms=7, mfc="none")
        if any(fr.pose_noisy is not None for fr in sub):
            nxy = sub.positions(noisy=True)[:, :2]
            ax.plot(nxy[:, 0], nxy[:, 1], "--", color=col, lw=0.8, alpha=0.7)
    route = (ds.info.get("config") or {}).get("route")
    if route and route.get("points"):
        p = np.asarray(route["points"], float)
        if route.get("closed"):
            p = np.vstack([p, p[:1]])
        ax.plot(p[:, 0], p[:, 1], "-", color="0.75", lw=3, zorder=0, label="route")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    ax.set_title(f"{ds.root.name}: rig positions by traversal (o = start, dashed = noisy ground truth)", fontsize=9)
    fig.tight_layout()
    traj = out / "trajectory.png"
    atomic_save_figure(traj, fig)
    plt.close(fig)
    return sheet, traj


def cmd_preview(args) -> int:
    sheet, traj = preview(args.dir, args.out, max_frames=args.max_frames)
    print(f"wrote {sheet} and {traj}")
    from ..io.preview_labels import preview_labels  # boxes on images, BEV / polar scans, layer legends
    extra = preview_labels(args.dir, args.out, max_frames=min(args.max_frames, 4))
    if extra:
        print(f"wrote {len(extra)} label previews: {', '.join(p.name for p in extra)}")
    from ..io.preview_draws import preview_draws  # histograms of a randomized dataset's draws (sim.randomize)
    dp = preview_draws(args.dir, args.out)
    if dp is not None:
        print(f"wrote {dp}")
    return 0


# ---------------------------------------------------------------------------------------------
# registration
# ---------------------------------------------------------------------------------------------
def _common(p, mode_default: str | None) -> None:
    p.add_argument("--scene", default=None, help="built-in scene name or scene YAML (default: the scenario's, else town)")
    p.add_argument("--scenario", default=None,
                   help="domain randomization: a scenario YAML or a built-in name (dr-town, dr-town-v1, neutral-town)")
    p.add_argument("--disable", default=None, help="comma-separated randomizer groups or names of the scenario to leave out")
    p.add_argument("--scene-seed", type=int, default=0, help="seed of the scene's procedural content")
    p.add_argument("--rig", default=None, help="rig YAML (default: OS1-64 + 640x480 camera)")
    p.add_argument("--out", required=True, help="dataset folder (re-running resumes)")
    p.add_argument("--seed", type=int, default=0, help="capture seed (poses, noise, conditions)")
    p.add_argument("--route", default=None, help="scene route name or waypoint file (.csv/.yaml/KITTI poses)")
    p.add_argument("--capture-mode", choices=["time", "distance"], default=None)
    p.add_argument("--interval", type=float, default=None, help="capture interval: seconds (time) or metres (distance)")
    p.add_argument("--laps", type=float, default=1.0, help="laps of a closed route")
    p.add_argument("--speed", type=float, default=None, help="vehicle max speed (m/s)")
    p.add_argument("--lane-offset", type=float, default=None, help="lateral offset from the route (m, + = left)")
    p.add_argument("--motion-distortion", action="store_true", help="cast each LiDAR column from its own timestamp")
    p.add_argument("--distortion-groups", type=int, default=64, help="column groups per sweep for motion distortion")
    p.add_argument("--backend", default="auto", choices=["auto", "warp", "embree"])
    p.add_argument("--format", choices=["compact", "v1"], default="compact",
                   help="frame files: compact (default: quantised zstd containers, 1 mm range, points derived on "
                        "read; sim/io/compact.py) or v1 (the old full layout: float .npy panoramas, points.bin, "
                        "previews, float depth; what the library's generate() writes by default)")
    p.add_argument("--outputs", default=None, metavar="LIST",
                   help="compact format: extra products, comma-separated: points, float, images, vis, float-depth")
    p.add_argument("--labelers", default=None, metavar="LIST|none",
                   help="labelers to run, comma-separated: boxes2d, boxes3d, counts, calib (default all; none: "
                        "no labels.json)")
    p.add_argument("--batch", type=int, default=8, help="frames cast/rendered together")
    p.add_argument("--workers", type=int, default=1,
                   help="Ray worker processes (more than 1: distributed generation; the 'distributed' extra)")
    p.add_argument("--ray-address", default=None, help="an existing Ray cluster (default: a local one for this run)")
    p.add_argument("--gpus-per-worker", type=float, default=0.0,
                   help="GPUs per Ray worker (1: one worker per GPU; each uses the GPU Ray assigns)")
    p.add_argument("--kitti", action="store_true", help="also write the KITTI odometry layout to OUT/kitti")
    p.add_argument("--overwrite", action="store_true", help="replace a dataset made with another config")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def register(sub) -> None:
    """Add ``generate``, ``generate-placerec`` and ``dataset`` to simgen's subparsers."""
    p = sub.add_parser("generate", help="generate a dataset: random poses under rules, or a driven vehicle")
    p.add_argument("--mode", choices=["random", "drive", "poses"], default="random",
                   help="random: poses drawn under capture rules; drive: a vehicle on a route; poses: exactly the "
                        "poses of --poses FILE")
    p.add_argument("--poses", default=None, metavar="FILE",
                   help="poses mode: world_from_rig poses, KITTI 3x4 rows, TUM (t x y z qx qy qz qw) or CSV")
    p.add_argument("--pose-convention", choices=["body", "camera"], default="body",
                   help="poses mode: body = rig frame x forward, y left, z up (default); camera = KITTI/OpenCV "
                        "camera poses (x right, y down, z forward), turned into body poses")
    p.add_argument("--frames", type=int, default=None, help="frames to write (drive: default the whole drive; random: required)")
    p.add_argument("--rules", default=None, help="capture-rules YAML (random mode; default: scene-derived rules)")
    p.add_argument("--appearance-seed", type=int, default=None, help="camera lighting/colour variation seed")
    p.add_argument("--time-of-day", choices=["dawn", "noon", "dusk", "night"], default=None)
    p.add_argument("--vary-appearance", action="store_true", help="a new seeded camera look every frame")
    _common(p, "random")
    p.set_defaults(fn=cmd_generate)

    p = sub.add_parser("generate-placerec", help="N traversals of one route under changed conditions")
    p.add_argument("--traversals", default="train,gallery,q1,q2,q3",
                   help="comma-separated names (conditions derived from --seed) or a traversals YAML")
    p.add_argument("--frames", type=int, default=None, help="most frames per traversal (default: the whole drive)")
    p.add_argument("--pose-error", type=float, default=None,
                   help="ground-truth error magnitude (m; GPS/INS-like drift on every traversal but the first)")
    p.add_argument("--pose-error-tau", type=float, default=30.0, help="correlation time of the pose error (s)")
    _common(p, "drive")
    p.set_defaults(fn=cmd_generate_placerec)

    p = sub.add_parser("dataset", help="verify, preview, export or import datasets")
    ds = p.add_subparsers(dest="dataset_cmd", required=True, metavar="ACTION")
    q = ds.add_parser("verify", help="check every file listed in the index (size and sha256)")
    q.add_argument("dir")
    q.add_argument("--no-hashes", action="store_true", help="check sizes only (faster)")
    q.add_argument("--max-problems", type=int, default=20)
    q.add_argument("--quiet", action="store_true")
    q.set_defaults(fn=cmd_verify)
    q = ds.add_parser("preview", help="contact sheet PNG and trajectory plot")
    q.add_argument("dir")
    q.add_argument("--out", default=None, help="folder for the PNGs (default DIR/preview)")
    q.add_argument("--max-frames", type=int, default=12)
    q.set_defaults(fn=cmd_preview)
    q = ds.add_parser("export-kitti", help="write the KITTI odometry layout (velodyne, labels, poses, calib, times)")
    q.add_argument("dir")
    q.add_argument("--out", default=None, help="default DIR/kitti")
    q.add_argument("--lidar", default=None)
    q.add_argument("--camera", default=None)
    q.add_argument("--noisy-poses", action="store_true", help="write the noisy ground truth")
    q.add_argument("--overwrite", action="store_true", help="replace whatever else is at --out (never a dataset)")
    from ..io.exporters.cli import add_kitti_objects, register as register_exports
    add_kitti_objects(q)
    q.set_defaults(fn=cmd_export_kitti)
    register_exports(ds)  # export-coco, -rosbag, -pcd, -las, -rerun, stats
    q = ds.add_parser("import-real", help="real LiDAR scans (KITTI, Ouster, Oxford, folder) as a simgen dataset")
    q.add_argument("--kitti", default=None, help="KITTI odometry sequence folder")
    q.add_argument("--ouster", default=None, help="Ouster pcap/OSF (needs ouster-sdk)")
    q.add_argument("--meta", default=None, help="Ouster metadata JSON")
    q.add_argument("--folder", default=None, help="folder of .npy/.bin clouds")
    q.add_argument("--oxford", default=None, metavar="DIR",
                   help="Oxford Radar RobotCar velodyne_left/ or velodyne_right/ folder")
    q.add_argument("--ins", default=None, metavar="FILE", help="Oxford INS CSV (default DIR/../gps/ins.csv)")
    q.add_argument("--extrinsics", default=None,
                   help="Oxford ins_from_velodyne: the SDK's extrinsics/ folder or a file 'x y z roll pitch yaw'")
    q.add_argument("--poses", default=None,
                   help="poses: KITTI 3x4 file (KITTI: replaces poses.txt / dataset/poses/NN.txt; Ouster) or CSV (folder)")
    q.add_argument("--sequence", default=None, metavar="NN",
                   help="KITTI odometry: the sequence when --kitti is the dataset root (dataset/sequences/NN)")
    q.add_argument("--timestamps", default="auto", choices=("auto", "column", "packet"),
                   help="Ouster frame times: column = first valid column's sensor timestamp, packet = capture "
                        "time of the first packet; auto = column when every frame has one (default)")
    q.add_argument("--sensor", default=None, help="panorama spec: LiDAR preset or YAML")
    q.add_argument("--columns", type=int, default=None)
    q.add_argument("--split-revisit", type=float, default=None, metavar="GAP_S",
                   help="write sequences gallery (before the first revisit) and query (revisits): a revisit lies "
                        "within --revisit-m of a frame at least GAP_S seconds earlier (30 is usual)")
    q.add_argument("--revisit-m", type=float, default=None, help="revisit distance (m, default 5)")
    q.add_argument("--out", required=True)
    q.add_argument("--overwrite", action="store_true")
    q.add_argument("--quiet", action="store_true")
    q.set_defaults(fn=cmd_import_real)
