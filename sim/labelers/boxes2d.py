"""Labeler ``boxes_2d``: per camera, one 2D box record per instance with visible pixels.

Box coordinates are **pixel edges** ``[x0, y0, x1, y1]`` (COCO/KITTI style): pixel (column u,
row v) covers ``[u, u + 1] x [v, v + 1]``, the image ``[0, W] x [0, H]``. (An OpenCV pixel
coordinate -- centres at integers -- is the edge coordinate minus 0.5.)

- ``visible_box``: the extremes of the instance's mask in ``instance.png``:
  ``[u_min, v_min, u_max + 1, v_max + 1]``; ``pixels``: its pixel count.
- ``amodal_box``: the extremes of the instance's *whole* mesh projected through the pinhole
  (its convex hull's vertices in front of the near plane, plus the points where the hull's edges
  cross it: the same extremes as the mesh's), clipped to the image; ``amodal_box_unclipped``: before clipping (may reach far outside the image).
- ``amodal_area``: the area (pixels) inside the image of the convex hull of that projection --
  what the instance would cover unoccluded (exact for convex meshes, an upper bound otherwise).
- ``truncation``: the share of that hull outside the image (0..1).
- ``visible_fraction`` = ``pixels / amodal_area`` (capped at 1); ``occlusion`` = 1 - it;
  ``occlusion_level`` (KITTI): 0 fully visible (>= 0.8 visible), 1 partly (>= 0.4), 2 largely.
"""
from __future__ import annotations

import numpy as np

from . import register_labeler
from ._geometry import instance_geometry


def visible_boxes(mask: np.ndarray) -> dict[int, tuple[list[int], int]]:
    """Instance id -> (``[u_min, v_min, u_max + 1, v_max + 1]``, pixel count) of an (H, W) id image."""
    from scipy import ndimage

    m = np.asarray(mask)
    top = int(m.max()) if m.size else 0
    if top == 0:
        return {}
    counts = np.bincount(m.ravel(), minlength=top + 1)
    slices = ndimage.find_objects(m.astype(np.int32, copy=False), max_label=top)
    out = {}
    for i, sl in enumerate(slices, start=1):
        if sl is None or counts[i] == 0:
            continue
        out[i] = ([int(sl[1].start), int(sl[0].start), int(sl[1].stop), int(sl[0].stop)], int(counts[i]))
    return out


def camera_points(g, iid: int, world_from_camera: np.ndarray, near: float) -> np.ndarray:
    """(N, 3) camera-frame (x forward) points of instance ``iid``'s mesh in front of the near
    plane: the vertices of its convex hull there, plus where the hull's edges cross the plane
    (the clipped hull's vertices: its projection has the same extremes and convex hull as the
    clipped mesh's)."""
    V, E = g.hull(iid)
    Rt = world_from_camera[:3, :3]
    p = (V - world_from_camera[:3, 3]) @ Rt
    front = p[:, 0] >= near
    if front.all() or not front.any():
        return p[front]
    fa, fb = front[E[:, 0]], front[E[:, 1]]
    cross = fa != fb
    pa, pb = p[E[cross, 0]], p[E[cross, 1]]
    t = (near - pa[:, 0]) / (pb[:, 0] - pa[:, 0])
    q = pa + t[:, None] * (pb - pa)
    return np.concatenate([p[front], q])


def project_edges(spec, p: np.ndarray) -> np.ndarray:
    """Camera-frame points (x forward, x > 0) -> (N, 2) pixel-edge coordinates (u + 0.5, v + 0.5)."""
    fx, fy, cx, cy = spec.intrinsics
    return np.stack([cx + 0.5 - fx * p[:, 1] / p[:, 0], cy + 0.5 - fy * p[:, 2] / p[:, 0]], axis=1)


def _hull(uv: np.ndarray) -> np.ndarray | None:
    """Counter-clockwise convex hull polygon (K, 2) of 2D points, or None if degenerate."""
    from scipy.spatial import ConvexHull, QhullError

    if len(uv) < 3:
        return None
    try:
        h = ConvexHull(uv)
    except (QhullError, ValueError):
        return None
    return uv[h.vertices]


def polygon_area(poly: np.ndarray | None) -> float:
    """Shoelace area of a simple polygon (K, 2)."""
    if poly is None or len(poly) < 3:
        return 0.0
    x, y = poly[:, 0], poly[:, 1]
    return float(abs(np.dot(x[:-1], y[1:]) - np.dot(y[:-1], x[1:]) + x[-1] * y[0] - y[-1] * x[0]) / 2)


def clip_polygon(poly: np.ndarray, W: float, H: float) -> np.ndarray:
    """Sutherland-Hodgman: a convex polygon clipped to the rectangle [0, W] x [0, H]."""
    out = [tuple(p) for p in poly]
    for axis, bound, keep_lo in ((0, 0.0, True), (0, W, False), (1, 0.0, True), (1, H, False)):
        src, out = out, []
        if not src:
            break
        inside = (lambda p: p[axis] >= bound) if keep_lo else (lambda p: p[axis] <= bound)
        for k in range(len(src)):
            cur, prev = src[k], src[k - 1]
            if inside(cur):
                if not inside(prev):
                    out.append(_cut(prev, cur, axis, bound))
                out.append(cur)
            elif inside(prev):
                out.append(_cut(prev, cur, axis, bound))
    return np.array(out, float).reshape(-1, 2)


def _cut(a, b, axis: int, bound: float):
    t = (bound - a[axis]) / (b[axis] - a[axis])
    return (a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]))


def occlusion_level(visible_fraction: float) -> int:
    return 0 if visible_fraction >= 0.8 else (1 if visible_fraction >= 0.4 else 2)


def camera_boxes(g, spec, world_from_camera: np.ndarray, mask: np.ndarray) -> list[dict]:
    """The box records of one camera image (``mask``: (H, W) instance ids)."""
    W, H = spec.width, spec.height
    recs = []
    for iid, (vbox, npix) in sorted(visible_boxes(mask).items()):
        if iid > g.count:
            continue
        p = camera_points(g, iid, world_from_camera, spec.near)
        if len(p):
            uv = project_edges(spec, p)
            lo, hi = uv.min(0), uv.max(0)
            full = [float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])]
            hull = _hull(uv)
            a_full = polygon_area(hull)
            inside = lo[0] >= 0 and lo[1] >= 0 and hi[0] <= W and hi[1] <= H
            a_in = a_full if inside else (polygon_area(clip_polygon(hull, W, H)) if hull is not None else 0.0)
        else:  # pragma: no cover  (a visible instance has a vertex or edge in front of the camera)
            full, a_full, a_in = [float(v) for v in vbox], 0.0, 0.0
        clipped = [min(max(full[0], 0.0), W), min(max(full[1], 0.0), H), min(max(full[2], 0.0), W),
                   min(max(full[3], 0.0), H)]
        vis = min(1.0, npix / a_in) if a_in > 0 else 1.0
        trunc = 1.0 - a_in / a_full if a_full > 0 else 0.0
        recs.append({"instance": int(iid), "layer": int(g.layer[iid]), "visible_box": vbox, "pixels": npix,
                     "amodal_box": clipped, "amodal_box_unclipped": full, "amodal_area": a_in,
                     "visible_fraction": vis, "occlusion": 1.0 - vis, "occlusion_level": occlusion_level(vis),
                     "truncation": min(1.0, max(0.0, trunc))})
    return recs


@register_labeler("boxes_2d")
def boxes_2d(scene, frame) -> dict:
    """``{"boxes_2d": {camera: [records]}}`` for every camera that rendered instance ids."""
    g = instance_geometry(scene)
    out = {}
    for c in frame.cameras:
        if c.data.instance is None:
            continue
        out[c.name] = camera_boxes(g, c.spec, c.world_from_sensor, np.asarray(c.data.instance[0]))
    return {"boxes_2d": out}
