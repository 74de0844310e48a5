"""Sensor-frame points -> the spec's panorama (row, column), inverting the spec's ray model."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...sensors.spec import LidarSpec


@dataclass
class Panorama:
    """A projected cloud in the spec's panorama layout.

    range (H, W) float32 metres from the lidar origin (0 = empty); index (H, W) int64 index of
    the point kept in each pixel (-1 = empty); xyz (H, W, 3) float32 sensor-frame points;
    intensity / label (H, W) when given; row / col (N,) pixel of every input point (-1 = outside
    the spec's field of view); kept (N,) bool, True for the point that won its pixel.
    """

    range: np.ndarray
    index: np.ndarray
    xyz: np.ndarray
    row: np.ndarray
    col: np.ndarray
    kept: np.ndarray
    intensity: np.ndarray | None = None
    label: np.ndarray | None = None

    @property
    def valid(self) -> np.ndarray:
        return self.index >= 0

    @property
    def n_valid(self) -> int:
        return int(np.count_nonzero(self.index >= 0))


def _row_lookup(el_deg: np.ndarray):
    """Nearest-beam lookup for descending elevations; returns (row, |error|) per elevation."""
    el = np.asarray(el_deg, float)
    asc = el[::-1]

    def find(e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = np.clip(np.searchsorted(asc, e), 1, len(asc) - 1) if len(asc) > 1 else np.zeros(len(e), int)
        if len(asc) > 1:
            lo, hi = asc[k - 1], asc[k]
            k = np.where(np.abs(e - lo) <= np.abs(e - hi), k - 1, k)
        r = len(el) - 1 - k
        return r, np.abs(e - el[r])
    return find


def project_points(spec: LidarSpec, points: np.ndarray, *, intensity: np.ndarray | None = None,
                   label: np.ndarray | None = None, iterations: int = 4,
                   max_elevation_error_deg: float | None = None) -> Panorama:
    """Project sensor-frame points (N, 3) (x forward, y left, z up, metres) into ``spec``'s
    panorama; the nearest return per pixel is kept (see the module docstring).

    Points farther than ``max_elevation_error_deg`` from the nearest beam's elevation (default:
    half the largest gap between neighbouring beams, 1 deg for single-beam sensors) or outside the
    azimuth field of view are left out (row = col = -1). Zero/NaN points are ignored. Ranges are
    recomputed from the points as the spec defines them (distance from the lidar origin,
    ``beam_origin_offset + distance from the beam origin``).
    """
    p = np.asarray(points, np.float64).reshape(-1, 3)
    N = len(p)
    H, W = spec.shape
    el = np.asarray(spec.elevation_deg, float)
    off = np.zeros(H) if spec.azimuth_offset_deg is None else np.asarray(spec.azimuth_offset_deg, float)
    T = spec.lidar_to_sensor_matrix
    R, t = T[:3, :3], T[:3, 3]
    q = (p - t) @ R  # lidar frame: R^T (p - t)
    n = float(spec.beam_origin_offset_m)
    ok = np.all(np.isfinite(p), axis=1) & (np.linalg.norm(p, axis=1) > 0)
    find = _row_lookup(el)
    if max_elevation_error_deg is None:
        max_elevation_error_deg = 0.5 * float(np.abs(np.diff(el)).max()) + 1e-6 if H > 1 else 1.0
    enc = np.arctan2(q[:, 1], q[:, 0])
    row = np.zeros(N, int)
    v = q
    for _ in range(max(1, iterations)):
        o = np.stack([n * np.cos(enc), n * np.sin(enc), np.zeros(N)], -1)
        v = q - o
        e = np.degrees(np.arctan2(v[:, 2], np.hypot(v[:, 0], v[:, 1])))
        row, err = find(e)
        az = np.arctan2(v[:, 1], v[:, 0])
        enc = az - np.radians(off[row])
    o = np.stack([n * np.cos(enc), n * np.sin(enc), np.zeros(N)], -1)
    v = q - o
    e = np.degrees(np.arctan2(v[:, 2], np.hypot(v[:, 0], v[:, 1])))
    row, err = find(e)
    rng = n + np.linalg.norm(v, axis=1)
    # column from the encoder angle: enc = start + j * step (degrees, lidar frame)
    jf = (np.degrees(enc) - spec.azimuth_start_deg) / spec.azimuth_step_deg
    period = 360.0 / abs(spec.azimuth_step_deg)  # columns per full turn
    if W >= period - 1e-6:  # a full sweep (columns beyond one turn repeat the first ones and stay empty)
        col = np.mod(np.rint(jf), round(period)).astype(int)
    else:  # a partial field of view: wrap into [-(gap / 2), W + gap / 2) before rounding
        gap = period - W
        col = np.rint(np.mod(jf + 0.5 * gap, period) - 0.5 * gap).astype(int)
    inside = (col >= 0) & (col < W)
    if spec.column_shift is not None:  # destaggered panorama: pixel j holds encoder column j - shift
        col = np.where(inside, (col + np.asarray(spec.column_shift, int)[row]) % W, col)
    use = ok & inside & (err <= max_elevation_error_deg)
    row = np.where(use, row, -1)
    col = np.where(use, col, -1)
    idx = np.flatnonzero(use)
    flat = row[idx] * W + col[idx]
    order = np.lexsort((idx, rng[idx], flat))  # by pixel, then range, then input order
    flat_s, idx_s = flat[order], idx[order]
    first = np.ones(len(flat_s), bool)
    first[1:] = flat_s[1:] != flat_s[:-1]
    win_flat, win = flat_s[first], idx_s[first]
    index = np.full(H * W, -1, np.int64)
    index[win_flat] = win
    rimg = np.zeros(H * W, np.float32)
    rimg[win_flat] = rng[win]
    xyz = np.zeros((H * W, 3), np.float32)
    xyz[win_flat] = p[win]
    kept = np.zeros(N, bool)
    kept[win] = True
    out = Panorama(range=rimg.reshape(H, W), index=index.reshape(H, W), xyz=xyz.reshape(H, W, 3),
                   row=row, col=col, kept=kept)
    if intensity is not None:
        ii = np.zeros(H * W, np.float32)
        ii[win_flat] = np.asarray(intensity, np.float32).reshape(-1)[win]
        out.intensity = ii.reshape(H, W)
    if label is not None:
        lab = np.asarray(label).reshape(-1)
        ll = np.zeros(H * W, lab.dtype)
        ll[win_flat] = lab[win]
        out.label = ll.reshape(H, W)
    return out
