"""``simgen dataset export-coco|export-rosbag|export-pcd|export-las|export-rerun|stats`` and
``export-kitti --objects`` (registered by :func:`sim.capture.cli_commands.register`)."""
from __future__ import annotations

HELP = {
    "coco": "COCO instances (boxes, RLE masks, categories from the layer table; pycocotools), --panoptic too",
    "rosbag": "ROS 2 bag per sequence: PointCloud2, Image, CameraInfo, tf, Odometry (rosbags)",
    "pcd": "PCD clouds (binary) with intensity, ring, time, label, instance fields (pypcd4)",
    "las": "LAS 1.4 clouds, point format 6: classification = layer id, instance extra dimension (laspy)",
    "rerun": "a Rerun .rrd recording: scans by layer, images, pinholes, boxes, trajectories (rerun-sdk)",
}


def cmd_export(args) -> int:
    from . import export

    opts = {}
    if getattr(args, "classes", None):
        opts["classes"] = args.classes
    if getattr(args, "camera", None):
        opts["camera"] = args.camera
    if getattr(args, "panoptic", False):
        opts["panoptic"] = True
    out, summary = export(args.exporter, args.dir, args.out, overwrite=args.overwrite, **opts)
    print(f"wrote {out}: {summary}")
    return 0


def cmd_export_kitti_objects(args) -> int:
    from . import export

    if args.out is None:
        from ...errors import ConfigError
        raise ConfigError(None, "--out", "export-kitti --objects needs --out OUT")
    out, summary = export("kitti_objects", args.dir, args.out, overwrite=args.overwrite,
                          **({"classes": args.classes} if args.classes else {}))
    print(f"wrote {out}: {summary}")
    return 0


def cmd_stats(args) -> int:
    from ..label_stats import dataset_stats, print_stats

    st, png = dataset_stats(args.dir, args.out, plot=not args.no_plot)
    print_stats(st)
    if png is not None:
        print(f"wrote {png}")
    return 0


def register(ds) -> None:
    """Add the export and stats actions to the ``simgen dataset`` subparsers ``ds``."""
    for name, help_ in HELP.items():
        q = ds.add_parser(f"export-{name}", help=help_)
        q.add_argument("dir")
        q.add_argument("--out", required=True)
        q.add_argument("--overwrite", action="store_true", help="replace an existing folder that is not this export's")
        if name == "coco":
            q.add_argument("--classes", default=None, help="comma-separated layer names to keep (default all)")
            q.add_argument("--camera", default=None, help="one camera (default every camera)")
            q.add_argument("--panoptic", action="store_true",
                           help="also COCO panoptic: annotations/panoptic_CAMERA.json + PNGs (things and stuff)")
        q.set_defaults(fn=cmd_export, exporter=name)
    q = ds.add_parser("stats", help="class histograms, box sizes, distances and visibility from the labels")
    q.add_argument("dir")
    q.add_argument("--out", default=None, help="folder for stats.png and stats.json (default DIR/stats)")
    q.add_argument("--no-plot", action="store_true", help="print only")
    q.set_defaults(fn=cmd_stats)


def add_kitti_objects(q) -> None:
    """``--objects`` and ``--classes`` on the ``export-kitti`` parser ``q`` (which has ``--overwrite``)."""
    q.add_argument("--objects", action="store_true",
                   help="the KITTI object layout (label_2, calib, velodyne, image_2) instead of odometry")
    q.add_argument("--classes", default=None, help="--objects: comma-separated layer names to keep (default all)")
