"""Poses along a route polyline at a fixed spacing (the demo's short drive; the vehicle model in
:mod:`sim.capture.vehicle` drives the same :class:`~sim.capture.vehicle.Route` with dynamics)."""
from __future__ import annotations

import numpy as np

from ..errors import ConfigError


def resample_route(points: np.ndarray, spacing: float, closed: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``spacing`` metres of horizontal arc length along a polyline and the unit
    horizontal tangent at each: ((M, 3) positions, (M, 3) tangents). ``closed`` joins the last
    point to the first."""
    from .vehicle import Route

    if not spacing > 0:
        raise ConfigError(None, "spacing", f"expected > 0, got {spacing}")
    route = Route(points, closed=closed)
    s = np.arange(0.0, route.length - (1e-9 if closed else -1e-9), spacing)
    return route.position(s), route.tangent(s)


def poses_along_route(points: np.ndarray, spacing: float, height: float, *, closed: bool = True,
                      lateral_offset: float = 0.0, start: float = 0.0, count: int | None = None) -> np.ndarray:
    """(M, 4, 4) world_from_sensor poses every ``spacing`` m along a route, x along the tangent,
    z up, ``height`` m above the route and ``lateral_offset`` m to the left (negative = right)."""
    pos, tan = resample_route(points, spacing, closed)
    if start:
        shift = int(round(start / spacing))
        pos, tan = np.roll(pos, -shift, axis=0), np.roll(tan, -shift, axis=0)
    if count is not None:
        pos, tan = pos[:count], tan[:count]
    yaw = np.arctan2(tan[:, 1], tan[:, 0])
    T = np.tile(np.eye(4), (len(pos), 1, 1))
    c, s = np.cos(yaw), np.sin(yaw)
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
    T[:, :3, 3] = pos
    T[:, 0, 3] += -s * lateral_offset
    T[:, 1, 3] += c * lateral_offset
    T[:, 2, 3] += height
    return T
