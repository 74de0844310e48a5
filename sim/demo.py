"""``simgen demo``: the built-in town, a short drive, LiDAR panoramas, camera RGB/segmentation,
and one preview image that shows all of it."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .errors import ConfigError


def _drive_poses(scene, frames: int, spacing: float, height: float) -> np.ndarray:
    from .capture.route import poses_along_route

    if "loop" not in scene.routes:
        raise ConfigError(None, "scene", f"scene '{scene.name}' has no 'loop' route to drive")
    lane = float(scene.meta.get("lane_width", 3.5))
    side = -1.0 if scene.meta.get("drive_side", "right") == "right" else 1.0
    return poses_along_route(scene.routes["loop"], spacing, height, lateral_offset=side * lane / 2, count=frames)


def steady_rays_per_s(rays: int, seconds: float) -> float:
    """Rays per second of a warm cast (the caster already built): ``rays / seconds``."""
    return float(rays) / max(float(seconds), 1e-9)


TIMED_SCANS = 32  # stops cast together for the LiDAR rate the demo prints (the first ones)


def run_demo(out: Path, frames: int = 8, seed: int = 0, spacing: float = 10.0, camera: str = "rgb-640x480",
             lidar: str = "os1-128", columns: int = 1024, lidar_height: float = 1.9,
             camera_height: float = 1.6, overwrite: bool = False, progress: bool = True) -> Path:
    """Drive ``frames`` stops along the town's road loop (every ``spacing`` m, right lane), cast
    the LiDAR and render the camera at each, and write a normal simgen dataset to ``out``
    (:func:`sim.generate.generate` in ``poses`` mode: ``dataset verify`` / ``preview`` accept it,
    a rerun resumes, another config there needs ``overwrite``), plus its preview
    (``out/preview/contact_sheet.png``, ``trajectory.png``) and ``out/preview/demo.png`` (the
    drive on the map, panoramas and camera images of the first and last stop). Returns ``out``."""
    from .capture.cli_commands import preview as dataset_preview
    from .generate import generate
    from .io.dataset import open as open_dataset
    from .registry import load_scene
    from .scene import route_length
    from .sensors import lidar_preset

    if frames < 1:
        raise ConfigError(None, "--frames", f"expected >= 1, got {frames}")
    out = Path(out)
    from .io.outdir import check_out, is_dataset
    check_out(out, command="demo", own=is_dataset, overwrite=overwrite, writes_dataset=True)  # before any work
    rig = {"name": "demo", "sensors": [
        {"name": "lidar", "type": "lidar", "preset": lidar, "options": {"columns": int(columns)},
         "xyz": [0.0, 0.0, float(lidar_height)]},
        {"name": "camera", "type": "camera", "preset": camera, "xyz": [0.0, 0.0, float(camera_height)]}]}
    from .budget import check_disk, check_plan
    from .capture.rig import rig_from_dict
    check_plan(frames)  # as generate would refuse them, but before the poses and the timing casts
    done = 0 if overwrite or not (out / "frames").is_dir() else sum(1 for p in (out / "frames").iterdir() if p.is_dir())
    check_disk(rig_from_dict(rig, None), frames - done, out)
    t0 = time.perf_counter()
    scene = load_scene("town", seed)
    spec = lidar_preset(lidar, columns=columns)
    base = _drive_poses(scene, frames, spacing, 0.0)
    print(f"scene town (seed {seed}): {len(scene.instances)} objects, {scene.world_mesh().n_faces} triangles; "
          f"{frames} stops every {spacing:g} m on the {route_length(scene.routes['loop'], closed=True):.0f} m loop")
    # LiDAR speed, measured apart from the dataset: one cold scan (builds the BVH), then the steady rate
    lidar_poses = base.copy()
    lidar_poses[:, 2, 3] += lidar_height
    t1 = time.perf_counter()
    spec.cast(scene, lidar_poses[:1], seed=seed)
    t2 = time.perf_counter()
    k = min(frames, TIMED_SCANS)  # one cast of every stop held them all in memory at once
    spec.cast(scene, lidar_poses[:k], seed=seed)
    t3 = time.perf_counter()
    print(f"LiDAR {spec.name} {spec.rows}x{spec.columns}: {steady_rays_per_s(spec.n_rays * k, t3 - t2) / 1e6:.1f} "
          f"M rays/s steady ({k} scans in {t3 - t2:.2f} s; the first scan, with the BVH build: {t2 - t1:.2f} s)")
    generate(scene, "poses", rig, frames=None, out=out, seed=seed, scene_seed=seed, poses=base,
             overwrite=overwrite, progress=progress, frame_format="compact")  # the CLI's default format
    sheet, traj = dataset_preview(out)
    ds = open_dataset(out)
    demo_png = write_preview(out / "preview" / "demo.png", scene, ds, base)
    print(f"wrote {out} ({len(ds)} frames: a simgen dataset; simgen dataset verify {out}) and "
          f"{demo_png}, {sheet}, {traj} in {time.perf_counter() - t0:.1f} s")
    return out


def write_preview(path: Path, scene, ds, poses: np.ndarray) -> Path:
    """One PNG: the drive on the town map, and for the first and last stop of dataset ``ds`` the
    LiDAR depth, intensity and label panoramas with the camera's RGB, segmentation and depth."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .io.atomic import atomic_save_figure
    from .io.lidar_export import colorize, depth_to_png8, intensity_to_png8, label_colors

    palette = scene.layers.palette()
    stops = sorted({0, len(ds) - 1})
    spec = ds.spec("lidar")
    fig = plt.figure(figsize=(16, 4.2 + 4.6 * len(stops)), dpi=90)
    gs = fig.add_gridspec(1 + len(stops), 3, height_ratios=[1.1] + [1.0] * len(stops))
    ax = fig.add_subplot(gs[0, :])
    wm = scene.world_mesh()
    c = wm.vertices[wm.faces].mean(axis=1)
    top = c[:, 2] > 0.3
    ax.scatter(c[top, 0], c[top, 1], s=0.2, c=palette[wm.face_layer[top]] / 255.0, rasterized=True)
    for name, r in scene.routes.items():
        rr = np.vstack([r, r[:1]])
        ax.plot(rr[:, 0], rr[:, 1], "-", lw=0.8, color="0.5")
    ax.plot(poses[:, 0, 3], poses[:, 1, 3], "o-", color="red", ms=4, label="drive stops")
    ax.set_aspect("equal")
    ax.set_title(f"{scene.name}: {len(scene.instances)} objects, {wm.n_faces} triangles, drive of {len(poses)} stops")
    ax.legend(loc="upper right")
    for k, i in enumerate(stops):
        L, C = ds[i].lidar(), ds[i].camera()
        rng_i, hit = np.asarray(L.range), np.asarray(L.range) > 0
        sub = gs[1 + k, :].subgridspec(2, 3, height_ratios=[1, 2.2])
        scale = max(1, int(round(spec.columns / spec.rows / 6)))
        panels = [
            (colorize(depth_to_png8(rng_i, spec.max_range, hit=hit), hit, "turbo", scale), "LiDAR depth (8-bit, 255 = max range)"),
            (colorize(intensity_to_png8(np.asarray(L.intensity)), hit, "viridis", scale), "LiDAR intensity"),
            (label_colors(np.asarray(L.label), palette, scale), "LiDAR labels"),
        ]
        for j, (img, title) in enumerate(panels):
            a = fig.add_subplot(sub[0, j])
            a.imshow(img, aspect="auto", interpolation="nearest")
            a.set_title(f"stop {i}: {title}", fontsize=9)
            a.axis("off")
        a = fig.add_subplot(sub[1, 0])
        a.imshow(np.asarray(C.rgb))
        a.set_title(f"stop {i}: camera RGB", fontsize=9)
        a.axis("off")
        a = fig.add_subplot(sub[1, 1])
        a.imshow(palette[np.minimum(np.asarray(C.semantic), len(palette) - 1)])
        a.set_title("camera segmentation (same layer table)", fontsize=9)
        a.axis("off")
        a = fig.add_subplot(sub[1, 2])
        d = np.asarray(C.depth)
        a.imshow(np.where(d > 0, d, np.nan), cmap="turbo")
        a.set_title("camera depth (m along the optical axis)", fontsize=9)
        a.axis("off")
    fig.tight_layout()
    try:
        atomic_save_figure(path, fig)
    finally:
        plt.close(fig)
    return path
