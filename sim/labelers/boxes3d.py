"""Labeler ``boxes_3d``: the oriented 3D box of every instance in view, in several frames.

The box (see :mod:`._geometry`): ``center`` (m), ``size`` = [length, width, height] along its
own x, y, z axes (m), ``rotation`` (3x3, frame_from_box, full rotation) and ``yaw`` (rad, about
the frame's z). Written in the world frame (``world``), in every sensor's frame (``sensors``:
body convention x forward, y left, z up) and in the KITTI camera frame (``kitti``: camera 0 of
:mod:`.calib`, x right, y down, z forward): ``type`` (layer name), ``dimensions`` [h, w, l],
``location`` (the box's bottom centre), ``rotation_y`` (rad about the camera's y axis; 0 =
the box's length along camera x) and ``alpha`` = ``rotation_y - atan2(x, z)`` (observation
angle), both wrapped to (-pi, pi]. The KITTI form is exact for upright boxes seen by a level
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

from . import instances_in_view, register_labeler
from ._geometry import instance_geometry

BOX_TOLERANCE_M = 1e-3  # points within 1 mm of a face count as inside (float32 points lie on the faces)
_RAYS: dict[int, object] = {}
_RAYS_LOCK = threading.Lock()


def _wrap_arr(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def _wrap(a: float) -> float:
    a = float((a + np.pi) % (2 * np.pi) - np.pi)
    return np.pi if a == -np.pi else a


class _Pattern:
    """A LiDAR's rays, sensor frame: origins/unit directions (H, W, 3), each column's mean
    azimuth (rad), the largest deviation of a pixel's azimuth from its column's, and each row's
    elevation range (rad): enough to cut out the rays that can meet a box."""

    def __init__(self, spec):
        o, d = spec.ray_pattern()
        self.spec, self.o, self.d = spec, o, d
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


def _index(mask: np.ndarray):
    """A slice when the True entries of ``mask`` are contiguous, else their indices."""
    idx = np.flatnonzero(mask)
    if len(idx) and idx[-1] - idx[0] + 1 == len(idx):
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return idx


def _ray_pattern(spec) -> _Pattern:
    """The spec's :class:`_Pattern` (cached)."""
    with _RAYS_LOCK:
        hit = _RAYS.get(id(spec))
        if hit is None or hit.spec is not spec:
            hit = _Pattern(spec)
            _RAYS[id(spec)] = hit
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
    dl = d @ Rm
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        dl[np.abs(dl) < 1e-12] = 1e-12
        inv = 1.0 / dl
        t1 = (-half - ol) * inv
        t2 = (half - ol) * inv
    tmin = np.minimum(t1, t2).max(1)
    tmax = np.maximum(t1, t2).min(1)
    return int(np.count_nonzero((tmax >= np.maximum(tmin, 0.0)) & (tmin <= max_range)))


def _scan_boxes(pat: _Pattern, pts: np.ndarray, hit: np.ndarray, centers: np.ndarray, sizes: np.ndarray,
                     Rs: np.ndarray, max_range: float) -> tuple[np.ndarray, np.ndarray]:
    """Per box (sensor frame): (returns inside it, rays meeting it) of one scan. Only the rays
    of each box's window (:meth:`_Pattern.windows`, a rectangle of the panorama) are tested: a
    return inside a box lies on a ray that meets it. (Gathering the small windows of all boxes
    into one array and testing them together measured slower than this loop.)"""
    n = len(centers)
    n_in = np.zeros(n, np.int64)
    n_rays = np.zeros(n, np.int64)
    if n == 0:
        return n_in, n_rays
    rows, cols = pat.windows(centers, sizes, Rs)
    for k in range(n):
        if not rows[k].any() or not cols[k].any():
            continue
        r, c = _index(rows[k]), _index(cols[k])
        h = hit[r][:, c]
        n_in[k] = points_in_box(pts[r][:, c][h].astype(np.float64), centers[k], sizes[k], Rs[k])
        n_rays[k] = rays_on_box(pat.o32[r][:, c].reshape(-1, 3), pat.d32[r][:, c].reshape(-1, 3), centers[k],
                                sizes[k], Rs[k], max_range)
    return n_in, n_rays


def _in_frame(T_world_from_frame: np.ndarray, c: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    Rf = T_world_from_frame[:3, :3]
    return (c - T_world_from_frame[:3, 3]) @ Rf, Rf.T @ R


def kitti_box(world_from_cam: np.ndarray, c: np.ndarray, size: np.ndarray, R: np.ndarray) -> dict:
    """The KITTI form of a world box in the optical camera ``world_from_cam`` (x right, y down, z fwd)."""
    cc, Rc = _in_frame(world_from_cam, c, R)
    bottom = cc - Rc[:, 2] * size[2] / 2
    ry = _wrap(np.arctan2(-Rc[2, 0], Rc[0, 0]))
    return {"dimensions": [float(size[2]), float(size[1]), float(size[0])], "location": bottom,
            "rotation_y": ry, "alpha": _wrap(ry - np.arctan2(bottom[0], bottom[2])), "center": cc,
            "rotation": Rc}


@register_labeler("boxes_3d")
def boxes_3d(scene, frame) -> dict:
    """``{"boxes_3d": [records]}``, one per instance with a pixel or a return in the frame."""
    from .calib import kitti_camera

    g = instance_geometry(scene)
    ids = instances_in_view(frame)
    lt = scene.layers
    scans = []
    for s in frame.lidars:
        sb = s.data
        hit = np.asarray(sb.hit[0])
        counts = np.bincount(np.asarray(sb.instance[0])[hit], minlength=g.count + 1)
        scans.append((s, np.asarray(sb.points[0]), hit, counts, _ray_pattern(s.spec)))
    kit = kitti_camera(frame)
    world_from_cam0 = frame.world_from_rig @ kit[1] if kit is not None else None
    C, S, Rw = g.center[ids], g.size[ids], g.rotation[ids]
    frames = []  # per sensor: box centres (n, 3), rotations (n, 3, 3), yaws (n,) in its frame
    for s in frame.cameras + [sc[0] for sc in scans]:
        W = s.world_from_sensor
        Rs = np.einsum("ji,njk->nik", W[:3, :3], Rw)
        frames.append(((C - W[:3, 3]) @ W[:3, :3], Rs, np.arctan2(Rs[:, 1, 0], Rs[:, 0, 0])))
    cam_frames, lid_frames = frames[:len(frame.cameras)], frames[len(frame.cameras):]
    scan_counts = [_scan_boxes(pat, pts, hit, f[0], S, f[1], float(s.spec.max_range))
                   for (s, pts, hit, _c, pat), f in zip(scans, lid_frames)]
    yaw_w = np.arctan2(Rw[:, 1, 0], Rw[:, 0, 0])
    recs = []
    for k, iid in enumerate(ids):
        c, size, R = C[k], S[k], Rw[k]
        lay = int(g.layer[iid])
        rec = {"instance": int(iid), "layer": lay,
               "world": {"center": c, "size": size, "rotation": R, "yaw": float(yaw_w[k])}, "sensors": {}}
        for s, (cs, Rs, yw) in zip(frame.cameras, cam_frames):
            rec["sensors"][s.name] = {"center": cs[k], "rotation": Rs[k], "yaw": float(yw[k])}
        for (s, pts, hit, counts, pat), (cs, Rs, yw), (ins, rays) in zip(scans, lid_frames, scan_counts):
            n_inst = int(counts[iid]) if iid < len(counts) else 0
            n_in, n_rays = int(ins[k]), int(rays[k])
            rec["sensors"][s.name] = {"center": cs[k], "rotation": Rs[k], "yaw": float(yw[k]), "points_in_box": n_in,
                                      "instance_points": n_inst, "rays_on_box": n_rays,
                                      "visible_share": min(1.0, n_inst / n_rays) if n_rays else 0.0}
        if world_from_cam0 is not None:
            kb = kitti_box(world_from_cam0, c, size, R)
            kb["type"] = lt[lay].name if lay in lt else str(lay)
            kb["camera"] = kit[0]
            rec["kitti"] = kb
        recs.append(rec)
    return {"boxes_3d": recs}


__all__ = ["boxes_3d", "points_in_box", "rays_on_box", "kitti_box", "BOX_TOLERANCE_M"]
