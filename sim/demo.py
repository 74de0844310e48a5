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


def own_demo(path: Path) -> bool:
    """True if ``path`` holds only what :func:`run_demo` writes (preview.png, frames/NNNNNN/{lidar,camera})."""
    from .io.camera_export import own_frame
    from .io.lidar_export import own_scan

    p = Path(path)
    top = {e.name for e in p.iterdir()}
    if not top or not top <= {"preview.png", "frames"}:
        return False
    fdir = p / "frames"
    for f in (fdir.iterdir() if fdir.is_dir() else []):
        if not f.is_dir() or not {e.name for e in f.iterdir()} <= {"lidar", "camera"}:
            return False
        if (f / "lidar").exists() and not own_scan(f / "lidar") or (f / "camera").exists() and not own_frame(f / "camera"):
            return False
    return (p / "preview.png").is_file() or fdir.is_dir()


def run_demo(out: Path, frames: int = 8, seed: int = 0, spacing: float = 10.0, camera: str = "rgb-640x480",
             lidar: str = "os1-128", columns: int = 1024, lidar_height: float = 1.9,
             camera_height: float = 1.6, overwrite: bool = False) -> Path:
    """Drive ``frames`` stops along the town's road loop (every ``spacing`` m, right lane), cast
    the LiDAR and render the camera at each, and write ``out/frames/NNNNNN/{lidar,camera}/`` plus
    ``out/preview.png`` (the whole folder atomically; an earlier demo there is replaced, anything
    else only with ``overwrite``: :mod:`sim.io.outdir`). Returns ``out``."""
    from tqdm import tqdm

    from .io.camera_export import write_frame
    from .io.lidar_export import write_scan
    from .registry import load_scene
    from .scene import route_length
    from .sensors import lidar_preset
    from .sensors.camera import camera_preset

    from .io.atomic import atomic_dir
    from .io.outdir import check_out, claimed

    if frames < 1:
        raise ConfigError(None, "--frames", f"expected >= 1, got {frames}")
    out = Path(out)
    policy = dict(own=own_demo, overwrite=overwrite)
    check_out(out, command="demo", **policy)
    t0 = time.perf_counter()
    scene = load_scene("town", seed)
    spec = lidar_preset(lidar, columns=columns)
    cam = camera_preset(camera)
    base = _drive_poses(scene, frames, spacing, 0.0)
    lidar_poses = base.copy()
    lidar_poses[:, 2, 3] += lidar_height
    cam_poses = base.copy()
    cam_poses[:, 2, 3] += camera_height
    print(f"scene town (seed {seed}): {len(scene.instances)} objects, {scene.world_mesh().n_faces} triangles; "
          f"{frames} stops every {spacing:g} m on the {route_length(scene.routes['loop'], closed=True):.0f} m loop")

    t1 = time.perf_counter()
    scans = spec.cast(scene, lidar_poses[:1], seed=seed)  # cold: builds the BVH (cached for the scene)
    t2 = time.perf_counter()
    scans = spec.cast(scene, lidar_poses, seed=seed)  # steady: the cached caster
    t3 = time.perf_counter()
    print(f"LiDAR {spec.name} {spec.rows}x{spec.columns}: {frames} scans in {t3 - t2:.2f} s, "
          f"{steady_rays_per_s(spec.n_rays * frames, t3 - t2) / 1e6:.1f} M rays/s steady "
          f"(first scan, with the BVH build: {t2 - t1:.2f} s)")

    from .backends.mujoco_render import MujocoRenderer

    with MujocoRenderer(scene, cam) as renderer:
        t3 = time.perf_counter()
        shots = renderer.render(cam_poses)
        t4 = time.perf_counter()
    print(f"camera {cam.name}: {frames} RGB+segmentation+depth frames in {t4 - t3:.2f} s")

    with claimed(out, "demo", **policy), atomic_dir(out) as tmp:
        for i in tqdm(range(frames), desc="writing frames", unit="frame"):
            d = tmp / "frames" / f"{i:06d}"
            write_scan(scans, i, d / "lidar", scene=scene, seed=seed)
            write_frame(d / "camera", shots, i)
        write_preview(tmp / "preview.png", scene, scans, shots, base)
    preview = out / "preview.png"
    print(f"wrote {out}/frames/ ({frames} frames) and {preview} in {time.perf_counter() - t0:.1f} s")
    return out


def write_preview(path: Path, scene, scans, shots, poses: np.ndarray) -> Path:
    """One PNG: the drive on the town map, and for the first and last stop the LiDAR depth,
    intensity and label panoramas with the camera's RGB and segmentation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .io.atomic import atomic_save_figure
    from .io.lidar_export import colorize, depth_to_png8, intensity_to_png8, label_colors

    palette = scene.layers.palette()
    stops = sorted({0, len(scans) - 1})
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
    spec = scans.spec
    for k, i in enumerate(stops):
        hit = scans.hit[i]
        sub = gs[1 + k, :].subgridspec(2, 3, height_ratios=[1, 2.2])
        scale = max(1, int(round(spec.columns / spec.rows / 6)))
        panels = [
            (colorize(depth_to_png8(scans.range[i], spec.max_range, hit=hit), hit, "turbo", scale), "LiDAR depth (8-bit, 255 = max range)"),
            (colorize(intensity_to_png8(scans.intensity[i]), hit, "viridis", scale), "LiDAR intensity"),
            (label_colors(scans.label[i], palette, scale), "LiDAR labels"),
        ]
        for j, (img, title) in enumerate(panels):
            a = fig.add_subplot(sub[0, j])
            a.imshow(img, aspect="auto", interpolation="nearest")
            a.set_title(f"stop {i}: {title}", fontsize=9)
            a.axis("off")
        a = fig.add_subplot(sub[1, 0])
        a.imshow(shots.rgb[i])
        a.set_title(f"stop {i}: camera RGB", fontsize=9)
        a.axis("off")
        a = fig.add_subplot(sub[1, 1])
        a.imshow(palette[np.minimum(shots.semantic[i], len(palette) - 1)])
        a.set_title("camera segmentation (same layer table)", fontsize=9)
        a.axis("off")
        a = fig.add_subplot(sub[1, 2])
        d = shots.depth[i]
        a.imshow(np.where(d > 0, d, np.nan), cmap="turbo")
        a.set_title("camera depth (m along the optical axis)", fontsize=9)
        a.axis("off")
    fig.tight_layout()
    try:
        atomic_save_figure(path, fig)
    finally:
        plt.close(fig)
    return path
