"""LiDAR motion distortion: every ray cast from the sensor pose at its own firing time.

Firing times. Encoder column m of a sweep starting at t0 fires at ``t0 + m / (W * rate_hz)``
(:func:`sweep_column_times`). Within a column the beams of most sensors fire together (Ouster:
all beams of a column at once), but some fire in sequence: :data:`FIRING_TABLES` holds those
sensors' per-laser offsets, and :func:`row_firing_offsets` maps them onto the spec's rows.

- HDL-32E: the 32 lasers fire one after another, 1.152 us apart, in laser-id order, then the
  firing cycle idles (recharge 9.216 us): 32 x 1.152 + 9.216 = 46.080 us a cycle. Source:
  Velodyne HDL-32E User's Manual (63-9113), laser firing timing ("1.152 us x 32 firings + 9.216 us
  recharge time = 46.080 us full cycle"), and the HDL-32E application note "Packet Structure &
  Timing Definition" (63-9277 Rev D, p. 20). Laser ids: the ROS velodyne driver's ``32db.yaml``
  order (``sim.sensors._tables.HDL32E_VERT_DEG_LASER_ORDER``). Laser n thus fires
  ``n x 1.152 us`` after the start of its cycle (up to 35.7 us: 0.36 mm at 10 m/s; 1.07 mm at 30 m/s).
  (The ROS driver's ``buildTimings`` uses ``(n / 2) x 1.152 us`` for the 32E, copied from its VLP-16
  branch where lasers fire in pairs; the manual's table has single firings.)

:func:`cast_with_motion` casts contiguous groups of encoder columns from the pose at the
group's mid firing time; for a sensor with per-laser offsets, each group's rows are further cast
in ``row_groups`` sets of similar offset (exact when every distinct offset has its own set).
"""
from __future__ import annotations

from dataclasses import replace
from typing import Callable

import numpy as np

__all__ = ["FIRING_TABLES", "row_firing_offsets", "sweep_column_times", "sweep_pixel_times", "column_group_spec",
           "cast_with_motion"]


def _hdl32e_table() -> tuple[tuple[float, ...], float]:
    from ..sensors import _tables as T
    return tuple(float(a) for a in T.HDL32E_VERT_DEG_LASER_ORDER), 1.152e-6


# sensor (spec name) -> () -> (elevations in laser firing order (deg), time between firings (s))
FIRING_TABLES: dict[str, Callable[[], tuple[tuple[float, ...], float]]] = {"hdl-32e": _hdl32e_table}


def row_firing_offsets(spec) -> np.ndarray:
    """(H,) seconds from a column's firing time to each row's laser firing (zeros for sensors
    whose beams of a column fire together). Rows are matched to lasers by elevation (within 0.01 deg)."""
    make = FIRING_TABLES.get(str(spec.name).lower())
    if make is None:
        return np.zeros(spec.rows)
    order, dt = make()
    el = np.asarray(spec.elevation_deg, float)
    order = np.asarray(order)
    k = np.abs(el[:, None] - order[None, :]).argmin(axis=1)
    if len(order) != spec.rows or np.abs(el - order[k]).max() > 0.01 or len(set(k.tolist())) != spec.rows:
        return np.zeros(spec.rows)  # a modified beam table: the vendor timing does not apply
    return k * dt


def sweep_column_times(spec, t0: float = 0.0) -> np.ndarray:
    """(W,) firing time (s) of each *encoder* column of one sweep starting at ``t0``: encoder
    column m fires at ``t0 + m / (W * rate_hz)`` (a 360 deg sensor spends one period per sweep; a
    sensor with a smaller field of view, the fraction ``columns x |step| / 360`` of it). Pixel
    (i, j) of a destaggered panorama was fired at encoder column ``spec.encoder_columns()[i, j]``."""
    W = spec.columns
    period = 1.0 / spec.rate_hz
    frac = min(abs(spec.azimuth_step_deg) * W / 360.0, 1.0)
    return t0 + np.arange(W) * (period * frac / W)


def column_group_spec(spec, m0: int, m1: int):
    """The rays of encoder columns ``[m0, m1)`` as a spec of ``m1 - m0`` columns, in encoder
    (staggered) order: column k of it is encoder column ``m0 + k`` of ``spec`` for every row."""
    from dataclasses import replace

    return replace(spec, columns=int(m1 - m0), column_shift=None,
                   azimuth_start_deg=float(spec.azimuth_start_deg + m0 * spec.azimuth_step_deg))


def sweep_pixel_times(spec, t0: float = 0.0) -> np.ndarray:
    """(H, W) firing time (s) of every pixel of the (destaggered) panorama: its encoder column's
    time plus its row's laser offset (:func:`row_firing_offsets`)."""
    return sweep_column_times(spec, t0)[spec.encoder_columns()] + row_firing_offsets(spec)[:, None]


def _row_sets(offsets: np.ndarray, row_groups: int | None) -> list[np.ndarray]:
    """Rows split by firing offset: one set per distinct offset (``row_groups`` None), or
    ``row_groups`` sets of contiguous offset ranks."""
    uniq = np.unique(offsets)
    if row_groups is None or row_groups >= len(uniq):
        return [np.flatnonzero(offsets == u) for u in uniq]
    rank = np.searchsorted(uniq, offsets)
    bins = np.linspace(0, len(uniq), int(max(1, row_groups)) + 1).round().astype(int)
    return [np.flatnonzero((rank >= a) & (rank < b)) for a, b in zip(bins[:-1], bins[1:]) if b > a]


def _row_subset_spec(spec, rows: np.ndarray):
    return replace(spec, elevation_deg=tuple(np.asarray(spec.elevation_deg)[rows].tolist()),
                   azimuth_offset_deg=None if spec.azimuth_offset_deg is None
                   else tuple(np.asarray(spec.azimuth_offset_deg)[rows].tolist()),
                   column_shift=None if spec.column_shift is None else tuple(np.asarray(spec.column_shift)[rows].tolist()))


def cast_with_motion(raycaster, spec, pose_at: Callable[[np.ndarray], np.ndarray], t0: float, *,
                     groups: int = 64, seed: int = 0, row_groups: int | None = 4):
    """One sweep with motion distortion: the encoder columns are cast in ``groups`` contiguous
    groups, each from the sensor pose at the group's mid firing time (``pose_at(times) ->
    (K, 4, 4)`` world_from_sensor), and put back in the spec's (destaggered) panorama layout.
    Sensors whose lasers fire in sequence (:data:`FIRING_TABLES`, e.g. the HDL-32E) cast each
    group's rows in sets of similar firing offset, each from the pose at its set's mean time
    (``row_groups``: at most that many sets; default 4: HDL-32E sets span 9.2 us, within +-0.14 mm
    at 30 m/s; None = one set per distinct offset, exact, 32 casts a group).
    Points are in the sensor frame *at their own firing time*, as a real spinning LiDAR reports
    them; the returned batch's pose is the pose at ``t0`` (sweep start).

    ``groups = spec.columns`` casts every encoder column from its own pose (exact; slower).
    """
    from ..scan import ScanBatch

    W, H = spec.columns, spec.rows
    groups = int(max(1, min(groups, W)))
    edges = np.linspace(0, W, groups + 1).round().astype(int)
    tcol = sweep_column_times(spec, t0)
    tmid = np.array([0.5 * (tcol[a] + tcol[b - 1]) for a, b in zip(edges[:-1], edges[1:])])
    off = row_firing_offsets(spec)
    sets = _row_sets(off, row_groups)
    shift = np.zeros(H, int) if spec.column_shift is None else np.asarray(spec.column_shift, int)
    out = {k: None for k in ("range", "points", "normal", "intensity", "label", "instance", "hit")}
    ss = np.random.SeedSequence([int(seed), 0x6D6F74])
    gseeds = ss.generate_state(groups * len(sets), dtype=np.uint32)
    if len(sets) == 1:  # the beams of a column fire at once (Ouster, ...), or row_groups=1: one cast a group
        poses = pose_at(tmid + float(off[sets[0]].mean()))
    else:
        toff = np.array([off[r].mean() for r in sets])
        poses = pose_at((tmid[:, None] + toff[None, :]).ravel()).reshape(groups, len(sets), 4, 4)
    for g, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
        gspec = column_group_spec(spec, a, b)
        for k_set, rows in enumerate(sets):
            if len(sets) == 1:
                part = raycaster.cast(gspec, poses[g][None], seed=int(gseeds[g]))
            else:
                part = raycaster.cast(_row_subset_spec(gspec, rows), poses[g, k_set][None],
                                      seed=int(gseeds[g * len(sets) + k_set]))
            rr = rows[:, None]
            cols = (np.arange(a, b)[None, :] + shift[rows][:, None]) % W  # encoder column -> panorama column
            for k in out:
                v = getattr(part, k)[0]
                if out[k] is None:
                    out[k] = np.zeros((1, H, W) + v.shape[2:], v.dtype)
                out[k][0, rr, cols] = v
    return ScanBatch(spec=spec, poses=pose_at(np.array([t0])), seed=int(seed), **out)
