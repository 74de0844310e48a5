"""Label previews (``simgen dataset preview`` writes them next to the contact sheet).

``labels_NNNNNN.png`` per sampled frame: every camera's RGB with its 2D boxes (visible box solid,
amodal box dashed, in the class layer's colour, instance id), every multi-beam LiDAR's scan as a
bird's-eye view (returns coloured by layer, 3D box footprints, the sensor at the origin, x up
the page = forward), every single-beam scanner (SICK, 2D) as a polar plot of range over
azimuth (coloured by layer, boxes' angular extents shaded); a legend (layer name and colour) of
the layers in view on every figure.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np


def layer_legend(fig, layers, ids, *, loc: str = "lower center", ncol: int = 8) -> None:
    """A legend of layer names and colours (``ids``: the layer ids to list) on ``fig``."""
    import matplotlib.pyplot as plt

    ids = [int(i) for i in sorted(set(int(i) for i in ids)) if int(i) in layers and int(i) != 0]
    if not ids:
        return
    handles = [plt.Rectangle((0, 0), 1, 1, color=np.asarray(layers[i].color) / 255) for i in ids]
    fig.legend(handles, [layers[i].name for i in ids], loc=loc, ncol=min(ncol, len(ids)), fontsize=8,
               title="layers", title_fontsize=8, frameon=False)


def layers_in_view(ds, picks) -> set[int]:
    """Layer ids seen in the frames ``picks`` (from their labels' counts; without labels every
    layer of the table)."""
    from ..labelers import read_labels

    ids: set[int] = set()
    for k in picks:
        lab = read_labels(ds[int(k)])
        if lab is None:
            return {l.id for l in ds.layers}
        for c in (lab.get("counts") or {}).values():
            ids |= {int(i) for i in (c.get("layers") or {})}
    return ids


def _color(layers, lid: int):
    return np.asarray(layers[lid].color if lid in layers else (255, 255, 255)) / 255


def draw_boxes(ax, rgb: np.ndarray, recs: list[dict], layers) -> None:
    """An image with its 2D box records (pixel-edge coordinates) drawn on ``ax``."""
    from matplotlib.patches import Rectangle

    ax.imshow(rgb, interpolation="nearest", extent=(0, rgb.shape[1], rgb.shape[0], 0))
    for r in recs:
        c = _color(layers, r["layer"])
        x0, y0, x1, y1 = r["visible_box"]
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec=c, lw=1.5))
        a = r["amodal_box"]
        ax.add_patch(Rectangle((a[0], a[1]), a[2] - a[0], a[3] - a[1], fill=False, ec=c, lw=0.8, ls="--"))
        ax.text(x0 + 1, y0 + 1, str(r["instance"]), color="w", fontsize=6, va="top",
                bbox=dict(fc=c, ec="none", pad=0.5, alpha=0.8))
    ax.set_xlim(0, rgb.shape[1])
    ax.set_ylim(rgb.shape[0], 0)


def draw_bev(ax, xyz: np.ndarray, label: np.ndarray, boxes: list[tuple[np.ndarray, np.ndarray, int]], layers,
             extent: float) -> None:
    """Bird's-eye view of sensor-frame points (x forward = up the page, y left = left) with box
    footprints (``boxes``: (centre, rotation, size) in the sensor frame... as (c, R, size, layer))."""
    lut = layers.palette().astype(float) / 255
    keep = (np.abs(xyz[:, 0]) < extent) & (np.abs(xyz[:, 1]) < extent)
    col = lut[np.minimum(label[keep], len(lut) - 1)]
    ax.scatter(-xyz[keep, 1], xyz[keep, 0], s=0.6, c=col, linewidths=0)
    for c, R, size, lid in boxes:
        h = np.asarray(size) / 2
        loc = np.array([[h[0], h[1], 0], [h[0], -h[1], 0], [-h[0], -h[1], 0], [-h[0], h[1], 0], [h[0], h[1], 0]])
        p = np.asarray(c) + loc @ np.asarray(R).T
        ax.plot(-p[:, 1], p[:, 0], "-", color=_color(layers, lid), lw=1.0)
        front = np.asarray(c) + np.asarray(R)[:, 0] * h[0]
        ax.plot([-c[1], -front[1]], [c[0], front[0]], "-", color=_color(layers, lid), lw=0.8)
    ax.plot([0], [0], "k^", ms=6)
    ax.set_xlim(-extent, extent)
    ax.set_ylim(-extent, extent)
    ax.set_aspect("equal")
    ax.set_facecolor("0.15")
    ax.set_xlabel("-y (m, right)")
    ax.set_ylabel("x (m, forward)")


def draw_polar(ax, azimuth_rad: np.ndarray, rng: np.ndarray, label: np.ndarray, boxes, layers) -> None:
    """A 2D scan as range over azimuth (polar axes, 0 = forward, counter-clockwise = left)."""
    lut = layers.palette().astype(float) / 255
    ok = rng > 0
    ax.scatter(azimuth_rad[ok], rng[ok], s=3, c=lut[np.minimum(label[ok], len(lut) - 1)], linewidths=0)
    for c, R, size, lid in boxes:
        h = np.asarray(size) / 2
        cor = np.asarray(c) + np.array([[sx, sy, 0] for sx in (-1, 1) for sy in (-1, 1)]) * h @ np.asarray(R).T
        az = np.unwrap(np.arctan2(cor[:, 1], cor[:, 0]))
        r = np.linalg.norm(cor[:, :2], axis=1)
        ax.fill_between(np.linspace(az.min(), az.max(), 8), r.min(), r.max(), color=_color(layers, lid), alpha=0.25)
    ax.set_theta_zero_location("N")
    ax.set_facecolor("0.9")


def frame_figure(ds, f, lab: dict, path: Path, *, bev_extent: float = 40.0) -> Path:
    """The label preview of one frame (see the module docstring)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .atomic import atomic_save_figure, read_png

    layers = ds.layers
    cams = [s["name"] for s in ds.rig["sensors"] if s["type"] == "camera"]
    lids = [s["name"] for s in ds.rig["sensors"] if s["type"] == "lidar"]
    n = len(cams) + len(lids)
    fig = plt.figure(figsize=(5.2 * n, 5.4), dpi=100)
    used: set[int] = set()
    b3 = lab.get("boxes_3d") or []
    for k, c in enumerate(cams):
        ax = fig.add_subplot(1, n, k + 1)
        recs = (lab.get("boxes_2d") or {}).get(c, [])
        sd = f[c]
        img = read_png(sd.path("rgb.png")) if "rgb.png" in sd else np.zeros((ds.spec(c).height, ds.spec(c).width, 3), np.uint8)
        draw_boxes(ax, img, recs, layers)
        used |= {r["layer"] for r in recs}
        ax.set_title(f"{c}: {len(recs)} boxes (solid visible, dashed amodal)", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    for k, lid in enumerate(lids):
        from .exporters._points import scan_points

        p = scan_points(ds, f, lid)
        boxes = [(b["sensors"][lid]["center"], b["sensors"][lid]["rotation"], b["world"]["size"], b["layer"])
                 for b in b3 if lid in b["sensors"] and b["sensors"][lid].get("instance_points", 0) > 0]
        used |= set(np.unique(p["label"]).tolist()) | {b[3] for b in boxes}
        spec = ds.spec(lid)
        if spec.rows == 1:
            ax = fig.add_subplot(1, n, len(cams) + k + 1, projection="polar")
            rng = np.linalg.norm(p["xyz"], axis=1)
            draw_polar(ax, np.arctan2(p["xyz"][:, 1], p["xyz"][:, 0]), rng, p["label"], boxes, layers)
            ax.set_title(f"{lid}: 2D scan, range (m) over azimuth", fontsize=9)
        else:
            ax = fig.add_subplot(1, n, len(cams) + k + 1)
            draw_bev(ax, p["xyz"], p["label"], boxes, layers, bev_extent)
            ax.set_title(f"{lid}: bird's-eye view, {len(boxes)} boxes with returns", fontsize=9)
    layer_legend(fig, layers, used)
    fig.suptitle(f"{ds.root.name} frame {f.id} ({f.sequence}, t={f.timestamp:.2f} s)", fontsize=10)
    fig.tight_layout(rect=(0, 0.1, 1, 0.95))
    atomic_save_figure(path, fig)
    plt.close(fig)
    return path


def preview_labels(root, out=None, *, max_frames: int = 4) -> list[Path]:
    """Write ``labels_NNNNNN.png`` for up to ``max_frames`` evenly sampled labelled frames into
    ``out`` (default ``DIR/preview``); returns the paths (none for a dataset without labels)."""
    from ..labelers import read_labels
    from .dataset import open as open_dataset

    ds = open_dataset(root)
    out = Path(out) if out is not None else ds.root / "preview"
    if len(ds) == 0:
        return []
    pick = np.unique(np.linspace(0, len(ds) - 1, min(max_frames, len(ds))).round().astype(int))
    paths = []
    for k in pick:
        f = ds[int(k)]
        lab = read_labels(f)
        if lab is not None:
            paths.append(frame_figure(ds, f, lab, out / f"labels_{f.id}.png"))
    return paths
