"""Statistics that compare a LiDAR's noise in real and simulated scans (numpy only).

Used to calibrate :class:`~sim.sensors.spec.NoiseModel` (``tests/benchmarks/noise_calibration.py``)
and by its tests. Everything works on one scan in panorama layout (see :mod:`sim.sensors.spec`):
``valid`` (H, W) bool, ``points`` (H, W, 3) sensor frame (m), ``intensity`` (H, W) in [0, 1].

Range noise is estimated by **local plane fits along the beam**: for every pixel with enough
returns at a similar range among its ``(2 * half + 1)**2 - 1`` panorama neighbours, a plane is
fitted to those neighbours (the pixel itself left out) by PCA, the pixel's beam is intersected with that plane
and the residual is ``measured range - predicted range``. On a plane with i.i.d. Gaussian range
noise sigma its spread is ``sigma * sqrt(1 + ~1/k)`` (the plane fit's own error, k neighbours);
surface roughness and curvature add to it, which is why a calibration compares the *same*
estimator on real and simulated scans. The spread of a bin is the robust ``1.4826 * MAD``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PlaneResiduals", "plane_residuals", "robust_sigma", "binned", "panorama_from_real",
           "return_rate_by_row"]

MAD_TO_SIGMA = 1.4826  # 1 / Phi^-1(3/4): MAD of a normal sample -> its sigma


@dataclass
class PlaneResiduals:
    """Per-pixel results of :func:`plane_residuals`, all (H, W); ``ok`` marks pixels with a fit.

    residual: measured - plane-predicted range along the beam (m); range_m: measured range;
    incidence_deg: angle between the beam and the fitted plane's normal; planarity: smallest /
    middle eigenvalue of the neighbours' covariance (0 = a perfect plane)."""

    ok: np.ndarray
    residual: np.ndarray
    range_m: np.ndarray
    incidence_deg: np.ndarray
    planarity: np.ndarray


def _neighbours(a: np.ndarray, half: int, fill) -> np.ndarray:
    """(H, W, K, ...) stack of the (2*half+1)**2 - 1 panorama neighbours of every pixel: rows
    padded with ``fill``, columns wrapped (a 360-degree scan)."""
    H = a.shape[0]
    pad = np.full((half, *a.shape[1:]), fill, dtype=a.dtype)
    ap = np.concatenate([pad, a, pad], axis=0)
    out = []
    for di in range(-half, half + 1):
        for dj in range(-half, half + 1):
            if di == 0 and dj == 0:
                continue
            out.append(np.roll(ap[half + di:half + di + H], -dj, axis=1))
    return np.stack(out, axis=2)


def plane_residuals(points: np.ndarray, valid: np.ndarray, ray_o: np.ndarray, ray_d: np.ndarray, *,
                    half: int = 2, max_rel_jump: float = 0.25, min_neighbours: float = 0.5,
                    max_planarity: float | None = None) -> PlaneResiduals:
    """Along-beam residuals of local plane fits (see the module docstring).

    points (H, W, 3) sensor frame (m); valid (H, W); ray_o / ray_d (H, W, 3): each pixel's beam
    origin and unit direction in the sensor frame (``LidarSpec.ray_pattern()``). The fit uses the
    neighbours that are returns within ``max_rel_jump * range`` of the pixel's range (no depth
    edge); a pixel gets a fit if at least a fraction ``min_neighbours`` of them qualify
    and (if given) their covariance has planarity <= ``max_planarity``. A planarity cut depends on
    the noise itself (noisier patches look less planar), so comparisons leave it off and rely on
    the robust sigma."""
    P = np.asarray(points, np.float64)
    v = np.asarray(valid, bool)
    o = np.asarray(ray_o, np.float64)
    d = np.asarray(ray_d, np.float64)
    t_meas = np.where(v, np.einsum("hwk,hwk->hw", P - o, d), 0.0)
    r = np.where(v, np.linalg.norm(P, axis=-1), 0.0)
    nb = _neighbours(np.where(v[..., None], P, np.nan), half, np.nan)  # (H, W, K, 3)
    rn = np.linalg.norm(nb, axis=-1)
    with np.errstate(invalid="ignore"):
        use = np.isfinite(rn) & (np.abs(rn - r[..., None]) <= max_rel_jump * np.maximum(r[..., None], 1e-6))
    k = use.sum(axis=2)
    ok = v & (k >= min_neighbours * nb.shape[2])
    wgt = (use & ok[..., None]).astype(np.float64)
    kk = np.maximum(wgt.sum(axis=2), 1.0)
    nb = np.where(wgt[..., None] > 0, nb, 0.0)
    mu = nb.sum(axis=2) / kk[..., None]
    X = (nb - mu[:, :, None]) * wgt[..., None]
    C = np.einsum("hwki,hwkj->hwij", X, X) / kk[..., None, None]
    C[~ok] = np.eye(3)
    w, V = np.linalg.eigh(C)
    n = V[..., :, 0]
    planarity = w[..., 0] / np.maximum(w[..., 1], 1e-30)
    cn = np.einsum("hwk,hwk->hw", n, d)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_pred = np.einsum("hwk,hwk->hw", n, mu - o) / cn
        inc = np.degrees(np.arccos(np.clip(np.abs(cn), 0.0, 1.0)))
    ok &= np.abs(cn) > 1e-3
    if max_planarity is not None:
        ok &= planarity <= max_planarity
    res = np.where(ok, t_meas - t_pred, 0.0)
    return PlaneResiduals(ok, res, r, np.where(ok, inc, 0.0), np.where(ok, planarity, np.inf))


def robust_sigma(x: np.ndarray) -> float:
    """``1.4826 * median(|x - median(x)|)``: the sigma of a normal sample, insensitive to outliers
    (NaN for an empty sample)."""
    x = np.asarray(x, np.float64).ravel()
    if x.size == 0:
        return float("nan")
    return float(MAD_TO_SIGMA * np.median(np.abs(x - np.median(x))))


def binned(values: np.ndarray, key: np.ndarray, edges, stat=robust_sigma, min_count: int = 30):
    """``stat`` of ``values`` per bin of ``key`` (``edges``: bin edges) -> (stats, counts); bins
    with fewer than ``min_count`` samples give NaN."""
    values = np.asarray(values).ravel()
    key = np.asarray(key).ravel()
    idx = np.digitize(key, edges) - 1
    out, cnt = [], []
    for b in range(len(edges) - 1):
        sel = values[idx == b]
        cnt.append(int(sel.size))
        out.append(stat(sel) if sel.size >= min_count else float("nan"))
    return np.asarray(out), np.asarray(cnt)


def panorama_from_real(frame, spec=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(valid (H, W), points (H, W, 3), intensity (H, W)) of an Ouster :class:`~sim.io.real.RealFrame`
    in the destaggered panorama of ``spec`` (default the frame's), from the reader's
    ``meta["staggered_pixel"]`` (pixel index ``row * W + encoder column`` of every point):
    panorama column ``j = (m + column_shift[row]) mod W``, exactly, without re-projecting."""
    spec = spec or frame.spec
    H, W = spec.shape
    st = np.asarray(frame.meta["staggered_pixel"], np.int64)
    i, m = st // W, st % W
    sh = np.zeros(H, np.int64) if spec.column_shift is None else np.asarray(spec.column_shift, np.int64)
    j = (m + sh[i]) % W
    valid = np.zeros((H, W), bool)
    pts = np.zeros((H, W, 3), np.float32)
    inten = np.zeros((H, W), np.float32)
    valid[i, j] = True
    pts[i, j] = frame.points
    if frame.intensity is not None:
        inten[i, j] = frame.intensity
    return valid, pts, inten


def return_rate_by_row(valid: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """(H,) fraction of returns per panorama row among the pixels in ``mask`` (default all)."""
    v = np.asarray(valid, bool)
    m = np.ones_like(v) if mask is None else np.asarray(mask, bool)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (v & m).sum(axis=1) / m.sum(axis=1)
