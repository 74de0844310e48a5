"""Routes: a polyline in world metres parametrised by horizontal arc length (:class:`Route`:
position, tangent, curvature, projection, lateral offsets, rounded corners), loading one from a
scene or a file (:func:`load_route`: CSV, YAML, KITTI poses), and poses at a fixed spacing along
it (the demo's short drive). The vehicle model in :mod:`sim.capture.vehicle` drives a
:class:`Route` with dynamics. Frames: world z-up, metres; angles in radians.
"""
from __future__ import annotations

import bisect
import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..scene import route_looks_closed

__all__ = ["Route", "load_route", "resample_route", "poses_along_route"]

_PROJECT_RUN = 64    # Route.project: points measured together against their candidate segments
_PROJECT_FIRST = 8   # ... after the run's bound from the segments nearest the run's box


@dataclass
class Route:
    """A polyline route in world metres: ``points`` (N, 3); ``closed`` joins the end to the start.

    Arc length ``s`` (m) parametrises it: :meth:`position`, :meth:`tangent`, :meth:`heading`,
    :meth:`project` (closest point), :meth:`offset` (a lateral copy, + = left of travel).
    """

    points: np.ndarray
    closed: bool = True
    name: str = "route"
    source: str = ""

    def __post_init__(self) -> None:
        p = np.asarray(self.points, float)
        if p.ndim != 2 or p.shape[1] not in (2, 3):
            raise ConfigError(self.source or None, "route", f"expected (N, 2|3) waypoints, got shape {p.shape}")
        if p.shape[1] == 2:
            p = np.hstack([p, np.zeros((len(p), 1))])
        if not np.all(np.isfinite(p)):
            raise ConfigError(self.source or None, "route", "waypoints contain NaN or infinity")
        # drop repeated points
        keep = np.ones(len(p), bool)
        keep[1:] = np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-9
        p = p[keep]
        if self.closed and len(p) > 2 and np.linalg.norm(p[-1] - p[0]) < 1e-9:
            p = p[:-1]
        if len(p) < 2:
            raise ConfigError(self.source or None, "route", "a route needs at least 2 distinct waypoints")
        self.points = p
        q = np.vstack([p, p[:1]]) if self.closed else p
        self._verts = q
        seg = np.diff(q, axis=0)
        self._seg = seg
        self._seglen = np.linalg.norm(seg[:, :2], axis=1)  # horizontal length drives s
        self._seglen = np.maximum(self._seglen, 1e-12)
        self._s = np.concatenate([[0.0], np.cumsum(self._seglen)])
        self._boxes = None  # the segments' horizontal bounding boxes (project), made on first use

    @property
    def length(self) -> float:
        """Horizontal length in metres (including the closing segment of a closed route)."""
        return float(self._s[-1])

    def _wrap(self, s):
        s = np.asarray(s, float)  # (np.minimum/maximum: np.clip's values, without its per-call checks)
        return np.mod(s, self.length) if self.closed else np.minimum(np.maximum(s, 0.0), self.length)

    def _locate(self, s):
        s = self._wrap(s)
        k = np.minimum(np.maximum(np.searchsorted(self._s, s, side="right") - 1, 0), len(self._seg) - 1)
        f = (s - self._s[k]) / self._seglen[k]
        return k, f

    def locate1(self, s: float) -> tuple[int, float]:
        """(segment, fraction along it) of one arc length ``s`` (m): :meth:`_locate` for a Python
        float, with the same float operations (``%`` is NumPy's ``mod`` for floats, ``bisect``
        its ``searchsorted``) at a fraction of its per-call cost (the vehicle model calls it a few
        times per 10 ms step)."""
        tab = self.__dict__.get("_tab1")
        if tab is None:
            tab = self._tab1 = (self._s.tolist(), self._seglen.tolist(), self._verts.tolist(), self._seg.tolist())
        S, lens = tab[0], tab[1]
        s = float(s)
        L = S[-1]
        s = s % L if self.closed else min(max(s, 0.0), L)
        k = min(max(bisect.bisect_right(S, s) - 1, 0), len(lens) - 1)
        return k, (s - S[k]) / lens[k]

    def position1(self, s: float) -> tuple[float, float, float]:
        """:meth:`position` of one arc length, as Python floats (the same values)."""
        k, f = self.locate1(s)
        v, d = self._tab1[2][k], self._tab1[3][k]
        return v[0] + f * d[0], v[1] + f * d[1], v[2] + f * d[2]

    def grade1(self, s: float) -> float:
        """:meth:`grade` of one arc length (the same value)."""
        k, _ = self.locate1(s)
        return self._tab1[3][k][2] / self._tab1[1][k]

    def position(self, s) -> np.ndarray:
        """(..., 3) world position at arc length ``s`` (m)."""
        k, f = self._locate(s)
        return self._verts[k] + f[..., None] * self._seg[k]

    def tangent(self, s) -> np.ndarray:
        """(..., 3) unit horizontal tangent (z = 0) at ``s``."""
        k, _ = self._locate(s)
        t = self._seg[k].copy()
        t[..., 2] = 0.0
        return t / np.linalg.norm(t, axis=-1, keepdims=True)

    def heading(self, s) -> np.ndarray:
        """Yaw of the tangent (rad) at ``s``."""
        t = self.tangent(s)
        return np.arctan2(t[..., 1], t[..., 0])

    def grade(self, s) -> np.ndarray:
        """dz/ds (unitless) at ``s``."""
        k, _ = self._locate(s)
        return self._seg[k][..., 2] / self._seglen[k]

    def project(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closest route point to each of ``xy`` (..., 2): (arc length s, signed lateral distance
        d, + = left of the direction of travel), measured horizontally. The first closest segment
        wins a tie. Points go in runs of :data:`_PROJECT_RUN` (a trajectory's are near each other):
        each run is measured only against the segments whose bounding box can hold its closest
        point, with the same arithmetic as against all of them (:meth:`project_all`), so the
        answer is the same to the bit."""
        xy = np.asarray(xy, float)
        shp = xy.shape[:-1]
        P = xy.reshape(-1, 2)
        M = len(self._seg)
        if len(P) * M <= 4 * _PROJECT_RUN * _PROJECT_FIRST or not np.isfinite(P).all():
            return self.project_all(xy)
        if self._boxes is None:
            A, B = self._verts[:-1, :2], self._verts[1:, :2]
            self._boxes = (np.minimum(A, B), np.maximum(A, B))
        lo, hi = self._boxes
        best_s = np.empty(len(P))
        best_d = np.empty(len(P))
        for a in range(0, len(P), _PROJECT_RUN):
            Q = P[a:a + _PROJECT_RUN]
            q0, q1 = Q.min(0), Q.max(0)
            # squared distance from the run's box to each segment's box: at most the distance of
            # any point of the run to any point of the segment
            gap = np.maximum(np.maximum(lo - q1, q0 - hi), 0.0)
            lb = (gap * gap).sum(1)
            first = np.argpartition(lb, _PROJECT_FIRST - 1)[:_PROJECT_FIRST] if M > _PROJECT_FIRST else np.arange(M)
            _, _, d2 = self._nearest(Q, np.sort(first))
            bound = float(d2.max())  # every point of the run has a segment this close
            # (margins far above rounding: a segment left out is farther from every point than this)
            cand = np.flatnonzero(lb <= bound * (1 + 1e-6) + 1e-9)
            k, f, d2 = self._nearest(Q, cand)
            best_s[a:a + len(Q)] = self._s[k] + f * self._seglen[k]
            best_d[a:a + len(Q)] = self._side(Q, k, f, d2) * np.sqrt(d2)
        return best_s.reshape(shp), best_d.reshape(shp)

    def _nearest(self, Q: np.ndarray, ks: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per point of Q (n, 2): (index of the first closest of the segments ``ks`` (ascending),
        its clamped fraction, the squared distance), each term as :meth:`project_all` computes it."""
        A = self._verts[ks, :2]
        D = self._seg[ks, :2]
        L2 = self._seglen[ks] ** 2
        rel = Q[:, None, :] - A[None]
        f = np.clip((rel * D[None]).sum(-1) / L2[None], 0.0, 1.0)
        c = A[None] + f[..., None] * D[None]
        dist2 = ((Q[:, None, :] - c) ** 2).sum(-1)
        j = np.argmin(dist2, axis=1)
        r = np.arange(len(Q))
        return ks[j], f[r, j], dist2[r, j]

    def _side(self, Q: np.ndarray, k: np.ndarray, f: np.ndarray, d2: np.ndarray) -> np.ndarray:
        """+1 / -1: left / right of segment k of each point of Q; 0 on the route. A point off
        the route but on the line of its closest segment (past that segment's end: the closest
        point is a vertex) takes its side of the segment beyond that vertex, else left."""
        rel = Q - self._verts[k, :2]
        D = self._seg[k, :2]
        side = np.sign(D[:, 0] * rel[:, 1] - D[:, 1] * rel[:, 0])
        odd = np.flatnonzero((side == 0) & (d2 > 0))
        if odd.size:
            n = len(self._seg)
            nb = np.where(f[odd] >= 1.0, k[odd] + 1, k[odd] - 1)  # the segment on the far side of the vertex
            ok = (nb >= 0) & (nb < n) if not self.closed else np.ones(len(nb), bool)
            nb %= n
            r2 = Q[odd] - self._verts[nb, :2]
            D2 = self._seg[nb, :2]
            s2 = np.where(ok, np.sign(D2[:, 0] * r2[:, 1] - D2[:, 1] * r2[:, 0]), 0.0)
            side[odd] = np.where(s2 == 0, 1.0, s2)
        return side

    def project_all(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`project` measured against every segment (O(points x segments)): the reference
        its candidate pruning is tested against."""
        xy = np.asarray(xy, float)
        shp = xy.shape[:-1]
        P = xy.reshape(-1, 2)
        every = np.arange(len(self._seg))
        best_s = np.empty(len(P))
        best_d = np.empty(len(P))
        for a in range(0, len(P), 4096):  # chunk: (chunk, segments) matrices
            Q = P[a:a + 4096]
            k, f, d2 = self._nearest(Q, every)
            best_s[a:a + 4096] = self._s[k] + f * self._seglen[k]
            best_d[a:a + 4096] = self._side(Q, k, f, d2) * np.sqrt(d2)
        return best_s.reshape(shp), best_d.reshape(shp)

    def resampled(self, spacing: float) -> np.ndarray:
        """Arc lengths every ``spacing`` m over the route (excluding the end of a closed one)."""
        n = max(2, int(math.ceil(self.length / spacing)) + (0 if self.closed else 1))
        return np.linspace(0.0, self.length, n, endpoint=not self.closed)

    def curvature(self, s, window: float = 4.0) -> np.ndarray:
        """Signed curvature (1/m, + = turning left) at ``s``: the heading change over
        ``[s - window/2, s + window/2]`` divided by ``window`` (a polyline's corners are spread
        over the window, which is what a car following it experiences)."""
        s = np.asarray(s, float)
        h0 = self.heading(s - window / 2) if self.closed else self.heading(np.maximum(s - window / 2, 0))
        h1 = self.heading(s + window / 2) if self.closed else self.heading(np.minimum(s + window / 2, self.length - 1e-9))
        return _wrap_angle(h1 - h0) / window

    def offset(self, d: float) -> "Route":
        """A copy shifted ``d`` metres to the left (negative: right) of the direction of travel.

        Each vertex moves along the bisector of its two segment normals (mitre join, limited to
        4x ``|d|`` at sharp corners)."""
        if d == 0:
            return self
        p = self.points
        n = len(p)
        seg = np.diff(np.vstack([p, p[:1]]) if self.closed else p, axis=0)
        t = seg[:, :2] / np.maximum(np.linalg.norm(seg[:, :2], axis=1, keepdims=True), 1e-12)
        nrm = np.stack([-t[:, 1], t[:, 0]], -1)  # left normals per segment
        out = p.copy()
        for i in range(n):
            if self.closed:
                n_in, n_out = nrm[i - 1], nrm[i % len(nrm)]
            else:
                n_in = nrm[max(i - 1, 0)]
                n_out = nrm[min(i, len(nrm) - 1)]
            b = n_in + n_out
            nb = np.linalg.norm(b)
            if nb < 1e-9:
                b = n_out
            else:
                b = b / nb
                cos_half = max(float(b @ n_out), 0.25)
                b = b / cos_half
            out[i, :2] += d * b
        return Route(out, self.closed, f"{self.name}+{d:g}m", self.source)

    def filleted(self, radius: float) -> "Route":
        """A copy with every corner replaced by a circular arc of ``radius`` m (or the largest
        radius that fits between neighbouring corners), sampled every ~0.5 m."""
        if radius <= 0 or len(self.points) < 3:
            return self
        p = self.points
        n = len(p)
        idx = range(n) if self.closed else range(1, n - 1)
        out: list[np.ndarray] = [] if self.closed else [p[0]]
        for i in idx:
            a, b, c = p[i - 1], p[i], p[(i + 1) % n]
            u = a[:2] - b[:2]
            w = c[:2] - b[:2]
            lu, lw = np.linalg.norm(u), np.linalg.norm(w)
            u, w = u / lu, w / lw
            cosang = float(np.clip(u @ w, -1, 1))
            theta = math.acos(cosang)  # interior angle
            if theta > math.pi - 1e-3:  # straight
                out.append(b)
                continue
            tlen = radius / math.tan(theta / 2)
            tlen = min(tlen, 0.5 * lu, 0.5 * lw)
            r = tlen * math.tan(theta / 2)
            p0 = b[:2] + u * tlen
            p1 = b[:2] + w * tlen
            bis = (u + w) / np.linalg.norm(u + w)
            centre = b[:2] + bis * (r / math.sin(theta / 2))
            a0 = math.atan2(p0[1] - centre[1], p0[0] - centre[0])
            a1 = math.atan2(p1[1] - centre[1], p1[0] - centre[0])
            da = _wrap_angle(a1 - a0)
            m = max(2, int(math.ceil(abs(da) * r / 0.5)) + 1)
            za = b[2] + (a[2] - b[2]) * tlen / lu
            zc = b[2] + (c[2] - b[2]) * tlen / lw
            for k in range(m):
                f = k / (m - 1)
                ang = a0 + f * da
                out.append(np.array([centre[0] + r * math.cos(ang), centre[1] + r * math.sin(ang),
                                     za + f * (zc - za)]))
        if not self.closed:
            out.append(p[-1])
        return Route(np.array(out), self.closed, self.name, self.source)


def _wrap_angle(a):
    return (np.asarray(a, float) + np.pi) % (2 * np.pi) - np.pi


def load_route(spec: str | Path | np.ndarray, scene=None, *, closed: bool | None = None) -> Route:
    """A route from ``scene.routes[name]``, an (N, 2|3) array, or a file.

    Files: ``.csv`` (columns ``x,y[,z]`` with or without a header row), ``.yaml``/``.yml``
    (``[[x, y, z], ...]`` or ``{points: [...], closed: bool}``), or a KITTI pose file (``.txt``,
    12 numbers per line = a row-major 3x4 pose; the translations are the waypoints). KITTI poses
    are in camera axes (x right, y down, z forward): they are turned to z-up as
    ``(x, y, z)_world = (z, -x, -y)_camera`` unless a ``calib.txt`` beside the file gives ``Tr``
    (then the LiDAR positions ``inv(Tr) @ P @ Tr`` are used). ``closed`` (a loop) defaults, for
    scene routes (loops by convention), to "at least 3 waypoints and the last within max(1 m,
    2 x the median segment) of the first", for files to "ends within 1 m of its start"; a YAML
    file may say ``closed:`` explicitly.
    """
    if isinstance(spec, np.ndarray):
        return Route(spec, True if closed is None else closed)
    s = str(spec)
    if scene is not None and s in getattr(scene, "routes", {}):
        pts = np.asarray(scene.routes[s], float)
        return Route(pts, route_looks_closed(pts) if closed is None else closed, s, f"scene {scene.name} route {s}")
    p = Path(s)
    if not p.is_file():
        known = ", ".join(sorted(getattr(scene, "routes", {}) or {})) if scene is not None else ""
        raise ConfigError(None, "route", f"'{s}' is neither a route of the scene"
                          + (f" (routes: {known})" if known else " (the scene has no routes)")
                          + " nor a file")
    src = str(p)
    suffix = p.suffix.lower()
    if suffix in (".yaml", ".yml"):
        from ..yamlio import read_yaml
        data = read_yaml(p)
        if isinstance(data, dict):
            if "points" not in data:
                raise ConfigError(src, "points", "missing: expected points: [[x, y, z], ...]")
            if closed is None and "closed" in data:
                closed = bool(data["closed"])
            data = data["points"]
        pts = _points_array(data, src, "points")
    elif suffix == ".csv":
        pts = _read_csv_points(p)
    else:
        pts = _read_kitti_route(p)
    if closed is None:  # files: a loop only if it ends where it starts
        closed = bool(len(pts) > 2 and np.linalg.norm(pts[0, :2] - pts[-1, :2]) < 1.0)
    return Route(pts, closed, p.stem, src)


def _points_array(data, src, field) -> np.ndarray:
    try:
        a = np.asarray(data, float)
    except (TypeError, ValueError):
        raise ConfigError(src, field, "expected a list of [x, y] or [x, y, z] numbers") from None
    if a.ndim != 2 or a.shape[1] not in (2, 3) or len(a) < 2:
        raise ConfigError(src, field, f"expected at least 2 waypoints of 2 or 3 numbers, got shape {a.shape}")
    if a.shape[1] == 2:
        a = np.hstack([a, np.zeros((len(a), 1))])
    return a


def _read_csv_points(p: Path) -> np.ndarray:
    src = str(p)
    with open(p, newline="", encoding="utf-8") as f:
        rows = [r for r in csv.reader(f) if r and not r[0].lstrip().startswith("#")]
    if not rows:
        raise ConfigError(src, None, "empty route file")
    cols = None
    try:
        [float(v) for v in rows[0]]
    except ValueError:
        header = [h.strip().lower() for h in rows[0]]
        rows = rows[1:]
        if "x" not in header or "y" not in header:
            raise ConfigError(src, "header", f"expected columns x, y[, z]; got {', '.join(header)}")
        cols = [header.index("x"), header.index("y")] + ([header.index("z")] if "z" in header else [])
    out = []
    for n, r in enumerate(rows):
        try:
            vals = [float(r[c]) for c in cols] if cols else [float(v) for v in r[:3]]
        except (ValueError, IndexError):
            raise ConfigError(src, f"row {n + 1}", f"expected numbers, got {r!r}") from None
        out.append(vals)
    return _points_array(out, src, "rows")


def _read_kitti_route(p: Path) -> np.ndarray:
    from ..io.real import read_kitti_poses, read_kitti_calib

    poses = read_kitti_poses(p)
    calib = p.parent / "calib.txt"
    if calib.is_file():
        Tr = read_kitti_calib(calib).get("Tr")
        if Tr is not None:
            poses = np.linalg.inv(Tr) @ poses @ Tr
            return poses[:, :3, 3].copy()
    t = poses[:, :3, 3]
    return np.stack([t[:, 2], -t[:, 0], -t[:, 1]], -1)


def resample_route(points: np.ndarray, spacing: float, closed: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``spacing`` metres of horizontal arc length along a polyline and the unit
    horizontal tangent at each: ((M, 3) positions, (M, 3) tangents). ``closed`` joins the last
    point to the first."""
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
