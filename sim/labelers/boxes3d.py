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
from ._geometry import BODY_FROM_OPTICAL, instance_geometry, yaw_of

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

    def candidates(self, center: np.ndarray, size: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rows, columns) whose rays may meet the box (sensor frame; a conservative window).

        Azimuth: the corners' azimuth range (exact for a box whose footprint leaves out the
        z axis: the azimuth is monotonic along its edges), else every column. Elevation: the
        box's z range over its horizontal distance range [rho_min, rho_max], rho_min bounded
        below by the centre's distance less the footprint's radius."""
        half = np.asarray(size, float) / 2 + self.o_max + 1e-3
        s = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
        cor = center + (s * half) @ R.T
        rho = np.hypot(cor[:, 0], cor[:, 1])
        rho_c = float(np.hypot(center[0], center[1]))
        r_xy = float(np.hypot(cor[:, 0] - center[0], cor[:, 1] - center[1]).max())
        rho_min = max(0.0, rho_c - r_xy)
        rho_max = float(rho.max())
        zmin, zmax = float(cor[:, 2].min()), float(cor[:, 2].max())
        el_hi = np.arctan2(zmax, rho_min if zmax > 0 else rho_max)
        el_lo = np.arctan2(zmin, rho_max if zmin > 0 else rho_min)
        rows = np.flatnonzero((self.el_hi >= el_lo - 1e-3) & (self.el_lo <= el_hi + 1e-3))
        if rho_min <= 0.0:  # the footprint may hold the z axis: every azimuth
            return rows, np.arange(len(self.col_az))
        az_c = np.arctan2(center[1], center[0])
        da = _wrap_arr(np.arctan2(cor[:, 1], cor[:, 0]) - az_c)
        dc = _wrap_arr(self.col_az - az_c)
        m = self.az_dev + 1e-3
        cols = np.flatnonzero((dc >= da.min() - m) & (dc <= da.max() + m))
        return rows, cols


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
    half = np.asarray(size, float) / 2
    if len(o) == 0:
        return 0
    ol = (o - center) @ R
    dl = d @ R
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv = 1.0 / np.where(np.abs(dl) < 1e-12, 1e-12, dl)
        t1 = (-half - ol) * inv
        t2 = (half - ol) * inv
    tmin = np.minimum(t1, t2).max(1)
    tmax = np.maximum(t1, t2).min(1)
    return int(np.count_nonzero((tmax >= np.maximum(tmin, 0.0)) & (tmin <= max_range)))


def _scan_box(pat: _Pattern, pts: np.ndarray, hit: np.ndarray, center: np.ndarray, size: np.ndarray,
              R: np.ndarray, max_range: float) -> tuple[int, int]:
    """(returns inside the box, rays meeting the box) of one scan: only the rays of the box's
    window are looked at (a return inside the box lies on a ray that meets it)."""
    rows, cols = pat.candidates(center, size, R)
    if len(rows) == 0 or len(cols) == 0:
        return 0, 0
    ix = np.ix_(rows, cols)
    h = hit[ix]
    n_in = points_in_box(pts[ix][h].astype(np.float64), center, size, R)
    return n_in, rays_on_box(pat.o[ix].reshape(-1, 3), pat.d[ix].reshape(-1, 3), center, size, R, max_range)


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
    recs = []
    for iid in ids:
        c, size, R = g.center[iid], g.size[iid], g.rotation[iid]
        lay = int(g.layer[iid])
        rec = {"instance": int(iid), "layer": lay,
               "world": {"center": c, "size": size, "rotation": R, "yaw": yaw_of(R)}, "sensors": {}}
        for s in frame.cameras:
            cs, Rs = _in_frame(s.world_from_sensor, c, R)
            rec["sensors"][s.name] = {"center": cs, "rotation": Rs, "yaw": yaw_of(Rs)}
        for s, pts, hit, counts, pat in scans:
            cs, Rs = _in_frame(s.world_from_sensor, c, R)
            n_inst = int(counts[iid]) if iid < len(counts) else 0
            n_in, n_rays = _scan_box(pat, pts, hit, cs, size, Rs, float(s.spec.max_range))
            rec["sensors"][s.name] = {"center": cs, "rotation": Rs, "yaw": yaw_of(Rs), "points_in_box": n_in,
                                      "instance_points": n_inst, "rays_on_box": n_rays,
                                      "visible_share": min(1.0, n_inst / n_rays) if n_rays else 0.0}
        if world_from_cam0 is not None:
            k = kitti_box(world_from_cam0, c, size, R)
            k["type"] = lt[lay].name if lay in lt else str(lay)
            k["camera"] = kit[0]
            rec["kitti"] = k
        recs.append(rec)
    return {"boxes_3d": recs}


__all__ = ["boxes_3d", "points_in_box", "rays_on_box", "kitti_box", "BOX_TOLERANCE_M"]
