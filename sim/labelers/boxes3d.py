"""Labeler ``boxes_3d``: the oriented 3D box of every thing instance in view, in several frames
(stuff -- ground, road, building ... (:mod:`sim.layers`) -- gets counts only).

The box (see :mod:`._geometry`): ``center`` (m), ``size`` = [length, width, height] along its
own x, y, z axes (m), ``rotation`` (3x3, frame_from_box, full rotation) and ``yaw`` (rad, about
the frame's z). Written in the world frame (``world``), in every sensor's frame (``sensors``:
body convention x forward, y left, z up) and in the KITTI camera frame (``kitti``: camera 0 of
:mod:`.calib`, x right, y down, z forward): ``type`` (layer name), ``dimensions`` [h, w, l],
``location`` (the box's bottom centre), ``rotation_y`` (rad about the camera's y axis; 0 =
the box's length along camera x) and ``alpha`` = ``rotation_y - atan2(x, z)`` (observation
angle), both wrapped to (-pi, pi] (the box's centre and rotation in that frame follow from the
camera's sensor record: :func:`sim.labelers._format.expand` adds them on reading). The KITTI form is exact for upright boxes seen by a level
camera (KITTI boxes have no roll or pitch); ``rotation`` holds the full orientation.

Per LiDAR scan (``sensors[LIDAR]``): ``points_in_box`` = returns geometrically inside the box
(whatever they hit; faces included, within 1 mm; range noise moves points off the faces), ``instance_points`` = returns on the instance itself, ``rays_on_box`` =
beams whose ray meets the box within the sensor's max range, and ``visible_share`` =
``instance_points / rays_on_box`` (capped at 1): the share of the box's silhouette the scan
actually saw (occlusion and dropout lower it). Motion-distorted scans use the scan's pose.
"""
from __future__ import annotations

import threading

import numpy as np

from . import register_labeler, things_in_view
from ._format import M_DECIMALS, ROT_DECIMALS, SHARE_DECIMALS, ints, q
from ._geometry import instance_geometry

BOX_TOLERANCE_M = 1e-3  # points within 1 mm of a face count as inside (float32 points lie on the faces)
_RAYS: dict[tuple, object] = {}
_RAYS_LOCK = threading.Lock()


def _wrap_arr(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


class _Pattern:
    """A LiDAR's rays, sensor frame: origins/unit directions (H, W, 3), each column's mean
    azimuth (rad), the largest deviation of a pixel's azimuth from its column's, and each row's
    elevation range (rad): enough to cut out the rays that can meet a box."""

    def __init__(self, spec):
        o, d = spec.ray_pattern()
        self.o, self.d = o, d
        az = np.arctan2(d[..., 1], d[..., 0])
        self.col_az = np.angle(np.exp(1j * az).mean(axis=0))
        self.az_dev = float(np.abs(np.angle(np.exp(1j * (az - self.col_az[None])))).max())
        el = np.arcsin(np.clip(d[..., 2], -1, 1))
        self.el_lo, self.el_hi = el.min(1), el.max(1)
        self.o_max = float(np.linalg.norm(o, axis=-1).max())
        self.o32, self.d32 = o.astype(np.float32), d.astype(np.float32)  # the slab test in float32

    def windows(self, centers: np.ndarray, sizes: np.ndarray, Rs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rows (n, H) bool, columns (n, W) bool) whose rays may meet each of n boxes (sensor
        frame; a conservative window).

        Azimuth: the corners' azimuth range (exact for a box whose footprint leaves out the
        z axis: the azimuth is monotonic along its edges), else every column. Elevation: the
        box's z range over its horizontal distance range [rho_min, rho_max], rho_min bounded
        below by the centre's distance less the footprint's radius."""
        half = np.asarray(sizes, float) / 2 + self.o_max + 1e-3
        cor = centers[:, None, :] + np.einsum("nkj,nij->nki", _SIGNS[None] * half[:, None, :], Rs)
        rho = np.hypot(cor[..., 0], cor[..., 1])
        rho_c = np.hypot(centers[:, 0], centers[:, 1])
        r_xy = np.hypot(cor[..., 0] - centers[:, None, 0], cor[..., 1] - centers[:, None, 1]).max(1)
        rho_min = np.maximum(0.0, rho_c - r_xy)
        rho_max = rho.max(1)
        zmin, zmax = cor[..., 2].min(1), cor[..., 2].max(1)
        el_hi = np.arctan2(zmax, np.where(zmax > 0, rho_min, rho_max))
        el_lo = np.arctan2(zmin, np.where(zmin > 0, rho_max, rho_min))
        rows = (self.el_hi[None] >= el_lo[:, None] - 1e-3) & (self.el_lo[None] <= el_hi[:, None] + 1e-3)
        az_c = np.arctan2(centers[:, 1], centers[:, 0])
        da = _wrap_arr(np.arctan2(cor[..., 1], cor[..., 0]) - az_c[:, None])
        dc = _wrap_arr(self.col_az[None] - az_c[:, None])
        m = self.az_dev + 1e-3
        cols = (dc >= da.min(1)[:, None] - m) & (dc <= da.max(1)[:, None] + m)
        cols[rho_min <= 0.0] = True  # the footprint may hold the z axis: every azimuth
        return rows, cols


_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)


def _ray_pattern(spec) -> _Pattern:
    """The spec's :class:`_Pattern`, cached by ``spec.pattern_key()`` (a few entries, ~2.4 MB each
    for an OS1-64 x 512: specs with the same rays share one, and none is kept alive by the cache)."""
    key = spec.pattern_key()
    with _RAYS_LOCK:
        hit = _RAYS.get(key)
        if hit is None:
            if len(_RAYS) >= 8:
                _RAYS.clear()
            hit = _RAYS[key] = _Pattern(spec)
    return hit


def points_in_box(points: np.ndarray, center: np.ndarray, size: np.ndarray, R: np.ndarray,
                  tol: float | None = None) -> int:
    """Number of (N, 3) ``points`` inside the oriented box (all in one frame) grown by ``tol``
    metres on every side (default :data:`BOX_TOLERANCE_M`: points on the faces count)."""
    half = np.asarray(size, float) / 2 + (BOX_TOLERANCE_M if tol is None else float(tol))
    if len(points) == 0:
        return 0
    loc = np.abs((points - center) @ R)
    return int(np.count_nonzero((loc[:, 0] <= half[0]) & (loc[:, 1] <= half[1]) & (loc[:, 2] <= half[2])))


def rays_on_box(o: np.ndarray, d: np.ndarray, center: np.ndarray, size: np.ndarray, R: np.ndarray,
                max_range: float) -> int:
    """How many rays (origins ``o``, unit directions ``d``, (N, 3); one frame) meet the oriented
    box at a distance in [0, max_range] (slab test)."""
    if len(o) == 0:
        return 0
    dt = np.float32 if o.dtype == np.float32 else np.float64
    half = (np.asarray(size, np.float64) / 2).astype(dt)
    Rm = np.asarray(R, dt)
    ol = (o - np.asarray(center, dt)) @ Rm
    return int(np.count_nonzero(_slab_meets(ol, d @ Rm, half, max_range)))


def _slab_meets(ol: np.ndarray, dl: np.ndarray, half: np.ndarray, max_range: float) -> np.ndarray:
    """Per ray (origins ``ol`` and directions ``dl`` in the box frame, (N, 3); ``half`` the box's
    half sizes, (3,) or (N, 3)): does it meet the box at a distance in [0, max_range]? ``dl`` is
    changed in place (near-zero components clamped)."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        dl[np.abs(dl) < 1e-12] = 1e-12
        inv = 1.0 / dl
        t1 = (-half - ol) * inv
        t2 = (half - ol) * inv
    tmin = np.minimum(t1, t2).max(1)
    tmax = np.maximum(t1, t2).min(1)
    return (tmax >= np.maximum(tmin, 0.0)) & (tmin <= max_range)


def _rowmul(v: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Row-wise ``v[k] @ R[k]`` ((n, 3) by (n, 3, 3)): three multiply-adds (einsum is slower here)."""
    return v[:, 0, None] * R[:, 0, :] + v[:, 1, None] * R[:, 1, :] + v[:, 2, None] * R[:, 2, :]


def _scan_boxes(pat: _Pattern, pts: np.ndarray, hit: np.ndarray, centers: np.ndarray, sizes: np.ndarray,
                Rs: np.ndarray, max_range: float) -> tuple[np.ndarray, np.ndarray]:
    """Per box (sensor frame): (returns inside it, rays meeting it) of one scan. Only the rays
    of each box's window (:meth:`_Pattern.windows`, a rectangle of the panorama) are tested: a
    return inside a box lies on a ray that meets it. The windows of all boxes are gathered into
    one array (ray index, box index) and tested together -- the same arithmetic as
    :func:`rays_on_box` and :func:`points_in_box` (float32 slab test, float64 points), counted
    per box with ``np.bincount``. (With stuff boxes -- the ground's window is the whole panorama
    -- a per-box loop measured faster; things' windows are small.)"""
    n = len(centers)
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    rows, cols = pat.windows(centers, sizes, Rs)
    W = cols.shape[1]
    flat = []
    for k in range(n):
        ri, ci = np.flatnonzero(rows[k]), np.flatnonzero(cols[k])
        flat.append((ri[:, None] * W + ci[None, :]).ravel())
    lens = np.array([len(f) for f in flat])
    idx = np.concatenate(flat)
    box = np.repeat(np.arange(n), lens)
    # rays meeting each box (slab test in the box frame, float32 like rays_on_box)
    R32 = Rs.astype(np.float32)[box]
    ol = _rowmul(pat.o32.reshape(-1, 3)[idx] - centers.astype(np.float32)[box], R32)
    dl = _rowmul(pat.d32.reshape(-1, 3)[idx], R32)
    half = (np.asarray(sizes, np.float64) / 2).astype(np.float32)[box]
    meets = _slab_meets(ol, dl, half, max_range)
    n_rays = np.bincount(box[meets], minlength=n)
    # returns inside each box (grown by BOX_TOLERANCE_M), float64 like points_in_box
    h = np.asarray(hit).reshape(-1)[idx]
    pb = box[h]
    P = np.asarray(pts).reshape(-1, 3)[idx[h]].astype(np.float64)
    loc = np.abs(_rowmul(P - centers[pb], Rs[pb]))
    inside = (loc <= np.asarray(sizes, float)[pb] / 2 + BOX_TOLERANCE_M).all(1)
    n_in = np.bincount(pb[inside], minlength=n)
    return n_in, n_rays


def _in_frame(T_world_from_frame: np.ndarray, c: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    Rf = T_world_from_frame[:3, :3]
    return (c - T_world_from_frame[:3, 3]) @ Rf, Rf.T @ R


def kitti_box(world_from_cam: np.ndarray, c: np.ndarray, size: np.ndarray, R: np.ndarray) -> dict:
    """The KITTI form of a world box in the optical camera ``world_from_cam`` (x right, y down, z fwd)."""
    k = kitti_boxes(world_from_cam, np.asarray(c, float)[None], np.asarray(size, float)[None],
                    np.asarray(R, float)[None])
    return {key: (v[0] if np.ndim(v[0]) else float(v[0])) for key, v in k.items()}


def kitti_boxes(world_from_cam: np.ndarray, C: np.ndarray, S: np.ndarray, Rw: np.ndarray) -> dict:
    """:func:`kitti_box` of n boxes at once: ``dimensions`` (n, 3) [h, w, l], ``location`` (n, 3)
    (bottom centre), ``rotation_y`` and ``alpha`` (n,), ``center`` (n, 3), ``rotation`` (n, 3, 3)."""
    Rf = world_from_cam[:3, :3]
    cc = (C - world_from_cam[:3, 3]) @ Rf
    Rc = np.einsum("ji,njk->nik", Rf, Rw)
    bottom = cc - Rc[:, :, 2] * S[:, 2:3] / 2
    ry = _wrap_pi(np.arctan2(-Rc[:, 2, 0], Rc[:, 0, 0]))
    alpha = _wrap_pi(ry - np.arctan2(bottom[:, 0], bottom[:, 2]))
    return {"dimensions": S[:, [2, 1, 0]], "location": bottom, "rotation_y": ry, "alpha": alpha, "center": cc,
            "rotation": Rc}


def _wrap_pi(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to (-pi, pi]."""
    w = _wrap_arr(np.asarray(a, float))
    return np.where(w == -np.pi, np.pi, w)


@register_labeler("boxes3d")
def boxes_3d(scene, frame) -> dict:
    """``{"boxes_3d": columns}``: one box per thing instance with a pixel or a return in the frame."""
    from .calib import kitti_camera

    g = instance_geometry(scene)
    ids = things_in_view(scene, frame)
    scans = []
    for s in frame.lidars:
        sb = s.data
        hit = np.asarray(sb.hit[0])
        c = frame.instance_counts(s)[: g.count + 1]
        counts = np.pad(c, (0, g.count + 1 - len(c)))
        scans.append((s, np.asarray(sb.points[0]), hit, counts, _ray_pattern(s.spec)))
    kit = kitti_camera(frame)
    C, S, Rw = g.center[ids], g.size[ids], g.rotation[ids]
    sensors = {}
    for s in frame.cameras + [sc[0] for sc in scans]:
        W = s.world_from_sensor
        Rs = np.einsum("ji,njk->nik", W[:3, :3], Rw)
        cs = (C - W[:3, 3]) @ W[:3, :3]
        sensors[s.name] = {"center": q(cs, M_DECIMALS), "rotation": q(Rs, ROT_DECIMALS),
                           "yaw": q(np.arctan2(Rs[:, 1, 0], Rs[:, 0, 0]), ROT_DECIMALS)}
        if s.kind == "lidar":
            _s, pts, hit, counts, pat = next(sc for sc in scans if sc[0] is s)
            n_in, n_rays = _scan_boxes(pat, pts, hit, cs, S, Rs, float(s.spec.max_range))
            n_inst = counts[ids]
            with np.errstate(divide="ignore", invalid="ignore"):
                share = np.where(n_rays > 0, np.minimum(1.0, n_inst / np.maximum(n_rays, 1)), 0.0)
            sensors[s.name].update({"points_in_box": ints(n_in), "instance_points": ints(n_inst),
                                    "rays_on_box": ints(n_rays), "visible_share": q(share, SHARE_DECIMALS)})
    out = {"instance": ints(ids), "layer": ints(g.layer[ids]),
           "world": {"center": q(C, M_DECIMALS), "size": q(S, M_DECIMALS), "rotation": q(Rw, ROT_DECIMALS),
                     "yaw": q(np.arctan2(Rw[:, 1, 0], Rw[:, 0, 0]), ROT_DECIMALS)},
           "sensors": sensors}
    if kit is not None:
        k = kitti_boxes(frame.world_from_rig @ kit[1], C, S, Rw)
        out["kitti"] = {"dimensions": q(k["dimensions"], M_DECIMALS), "location": q(k["location"], M_DECIMALS),
                        "rotation_y": q(k["rotation_y"], ROT_DECIMALS), "alpha": q(k["alpha"], ROT_DECIMALS)}
    return {"boxes_3d": out}


__all__ = ["boxes_3d", "points_in_box", "rays_on_box", "kitti_box", "BOX_TOLERANCE_M"]
