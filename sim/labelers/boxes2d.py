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
- ``visible_fraction`` = ``pixels / amodal_area`` (capped at 1); ``occlusion`` = 1 - it (on reading);
  ``occlusion_level`` (KITTI): 0 fully visible (>= 0.8 visible), 1 partly (>= 0.4), 2 largely.

Only instances whose class layer is a thing (:mod:`sim.layers`) get a box. Written as columns
(:mod:`._format`); :func:`sim.labelers.read_labels` gives one record per box.
"""
from __future__ import annotations

import numpy as np

from . import register_labeler
from ._format import AREA_DECIMALS, PX_DECIMALS, SHARE_DECIMALS, ints, q
from ._geometry import instance_geometry


def visible_boxes(mask: np.ndarray, counts: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ids (n,), boxes (n, 4) ``[u_min, v_min, u_max + 1, v_max + 1]``, pixel counts (n,)) of
    the instances of an (H, W) id image (id 0 left out), ids ascending (``counts``: its
    ``np.bincount`` when known). The extremes come from the image's horizontal runs of one id
    (``np.minimum/maximum.at`` over their rows and end columns): the boxes of
    ``scipy.ndimage.find_objects`` (``tests/test_ttff.py`` compares them), as fast on a rendered
    image, without importing ``scipy.ndimage`` (~0.35 CPU s in every process's first frame)."""
    m = np.asarray(mask)
    top = int(m.max()) if m.size else 0
    if top == 0:
        return np.zeros(0, np.int64), np.zeros((0, 4), np.int64), np.zeros(0, np.int64)
    counts = np.bincount(m.ravel(), minlength=top + 1) if counts is None else counts
    ids = np.flatnonzero(counts[1:]) + 1
    H, W = m.shape
    first = np.ones((H, W), bool)  # a run starts at every row's first pixel and wherever the id changes
    np.not_equal(m[:, 1:], m[:, :-1], out=first[:, 1:])
    s = np.flatnonzero(first)
    last = np.append(s[1:] - 1, H * W - 1)  # a run ends before the next starts (never in another row)
    lab = m.ravel()[s].astype(np.intp)
    keep = lab > 0
    lab, s, last = lab[keep], s[keep], last[keep]
    row = s // W
    lo = np.full((2, top + 1), max(H, W), np.int64)  # (row, column) minima and maxima per id
    hi = np.full((2, top + 1), -1, np.int64)
    np.minimum.at(lo[0], lab, row)
    np.maximum.at(hi[0], lab, row)
    np.minimum.at(lo[1], lab, s - row * W)
    np.maximum.at(hi[1], lab, last - row * W)
    boxes = np.stack([lo[1, ids], lo[0, ids], hi[1, ids] + 1, hi[0, ids] + 1], axis=1).reshape(-1, 4)
    return ids, boxes, counts[ids]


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


def occlusion_level(visible_fraction: float) -> int:
    return 0 if visible_fraction >= 0.8 else (1 if visible_fraction >= 0.4 else 2)


def occlusion_levels(visible_fraction: np.ndarray) -> np.ndarray:
    v = np.asarray(visible_fraction)
    return np.where(v >= 0.8, 0, np.where(v >= 0.4, 1, 2))


def camera_boxes(g, spec, world_from_camera: np.ndarray, mask: np.ndarray, *, things_only: bool = True,
                 counts: np.ndarray | None = None) -> dict:
    """The box columns (:mod:`._format`) of one camera image (``mask``: (H, W) instance ids), for
    its thing instances (``things_only``) or all.

    Vectorised over the instances: their vertices (:meth:`~._geometry.InstanceGeometry.outline_vertices`:
    the cached hull's, else the mesh's) go to the camera frame and the image in one array; extremes per instance by ``np.minimum/maximum.reduceat``; the projected outlines
    (convex hulls) and their areas inside the image by shapely's vectorised ``convex_hull`` /
    ``intersection`` / ``area``. Only an instance that crosses the near plane takes the
    per-instance path (:func:`camera_points`: its cached 3D hull cut at that plane)."""
    import shapely

    W, H = spec.width, spec.height
    ids, vbox, npix = visible_boxes(mask, counts)
    keep = ids <= g.count
    keep[keep] &= g.thing[ids[keep]] if things_only else True
    ids, vbox, npix = ids[keep], vbox[keep], npix[keep]
    n = len(ids)
    V, off = g.outline_vertices(ids)
    Rt = np.asarray(world_from_camera, np.float64)[:3, :3]
    p = (V - world_from_camera[:3, 3]) @ Rt
    lens = np.diff(off)
    seg = np.repeat(np.arange(n), lens)
    xmin = np.full(n, -np.inf)
    nz = lens > 0
    if len(p):
        xmin[nz] = np.minimum.reduceat(p[:, 0], off[:-1][nz])
    cross = xmin < spec.near  # partly behind the near plane (or no vertices): cut per instance
    fast = ~cross[seg]
    parts, segs = [p[fast]], [seg[fast]]
    for k in np.flatnonzero(cross):
        cut = camera_points(g, int(ids[k]), world_from_camera, spec.near)
        parts.append(cut)
        segs.append(np.full(len(cut), k))
    P, S = np.concatenate(parts), np.concatenate(segs)
    order = np.argsort(S, kind="stable")
    P, S = P[order], S[order]
    uv = project_edges(spec, P) if len(P) else np.zeros((0, 2))
    has = np.bincount(S, minlength=n) > 0
    starts = np.searchsorted(S, np.arange(n))
    lo = np.zeros((n, 2))
    hi = np.zeros((n, 2))
    if has.any():
        lo[has] = np.minimum.reduceat(uv, starts[has], axis=0)
        hi[has] = np.maximum.reduceat(uv, starts[has], axis=0)
    full = np.where(has[:, None], np.c_[lo, hi], vbox.astype(float))
    a_full = np.zeros(n)
    a_in = np.zeros(n)
    if has.any():  # pragma: no branch  (a visible instance has a vertex or edge in front of the camera)
        hulls = shapely.convex_hull(shapely.multipoints(uv, indices=np.searchsorted(np.flatnonzero(has), S)))
        a_full[has] = shapely.area(hulls)
        inside = (lo[has] >= 0).all(1) & (hi[has, 0] <= W) & (hi[has, 1] <= H)
        a_in[has] = a_full[has]
        cut = np.flatnonzero(has)[~inside]
        if len(cut):
            a_in[cut] = shapely.area(shapely.intersection(hulls[~inside], shapely.box(0.0, 0.0, W, H)))
    clipped = np.c_[np.clip(full[:, 0], 0, W), np.clip(full[:, 1], 0, H), np.clip(full[:, 2], 0, W),
                    np.clip(full[:, 3], 0, H)]
    with np.errstate(divide="ignore", invalid="ignore"):
        vis = np.where(a_in > 0, np.minimum(1.0, npix / a_in), 1.0)
        trunc = np.clip(np.where(a_full > 0, 1.0 - a_in / a_full, 0.0), 0.0, 1.0)
    return {"instance": ints(ids), "layer": ints(g.layer[ids]), "visible_box": ints(vbox), "pixels": ints(npix),
            "amodal_box": q(clipped, PX_DECIMALS), "amodal_box_unclipped": q(full, PX_DECIMALS),
            "amodal_area": q(a_in, AREA_DECIMALS), "visible_fraction": q(vis, SHARE_DECIMALS),
            "occlusion_level": ints(occlusion_levels(vis)), "truncation": q(trunc, SHARE_DECIMALS)}


@register_labeler("boxes2d")
def boxes_2d(scene, frame) -> dict:
    """``{"boxes_2d": {camera: columns}}`` for every camera that rendered instance ids (things only)."""
    g = instance_geometry(scene)
    out = {}
    for c in frame.cameras:
        if c.data.instance is None:
            continue
        out[c.name] = camera_boxes(g, c.spec, c.world_from_sensor, np.asarray(c.data.instance[0]),
                                   counts=frame.instance_counts(c))
    return {"boxes_2d": out}
