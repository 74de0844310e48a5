"""A real scan (:class:`RealFrame`) and a lazily read sequence of them (:class:`RealSequence`)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterator, Sequence

import numpy as np

from ...sensors.spec import LidarSpec
from .projection import Panorama, project_points


@dataclass
class RealFrame:
    """One real scan: ``points`` (N, 3) float32 sensor frame (metres), ``intensity`` (N,) in
    [0, 1] or None, ``label`` (N,) uint16 layer/class ids or None, ``instance`` (N,) or None,
    ``pose`` (4x4 world_from_sensor) or None, ``timestamp`` (s) or None, and ``spec`` (the
    sensor, for :meth:`panorama`). ``meta`` holds reader-specific extras."""

    index: int
    name: str
    points: np.ndarray
    spec: LidarSpec
    intensity: np.ndarray | None = None
    label: np.ndarray | None = None
    instance: np.ndarray | None = None
    pose: np.ndarray | None = None
    timestamp: float | None = None
    meta: dict = field(default_factory=dict)

    def panorama(self, spec: LidarSpec | None = None) -> Panorama:
        """Project into ``spec``'s panorama (default: the frame's own spec)."""
        return project_points(spec or self.spec, self.points, intensity=self.intensity, label=self.label)


class RealSequence(Sequence[RealFrame]):
    """A lazily read sequence of :class:`RealFrame` (``seq[i]`` reads frame i)."""

    def __init__(self, name: str, spec: LidarSpec, n: int, load, poses: np.ndarray | None = None,
                 timestamps: np.ndarray | None = None, source: str = ""):
        self.name = name
        self.spec = spec
        self._n = int(n)
        self._load = load
        self.poses = poses
        self.timestamps = timestamps
        self.source = source
        self.pose_source: str | None = None  # the file the poses came from
        self.timestamp_source: str | None = None  # what the timestamps are (reader-specific words)
        self.notes: list[str] = []  # what a reader wants the user to know (short file, ...)

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(self._n))]
        if not -self._n <= i < self._n:
            raise IndexError(i)
        i %= self._n
        f = self._load(i)
        if f.pose is None and self.poses is not None and i < len(self.poses):
            f.pose = self.poses[i]
        if f.timestamp is None and self.timestamps is not None and i < len(self.timestamps):
            f.timestamp = float(self.timestamps[i])
        return f

    def __iter__(self) -> Iterator[RealFrame]:
        for i in range(self._n):
            yield self[i]

    def __repr__(self) -> str:
        return f"RealSequence({self.name!r}, {self._n} frames, {self.spec.name} {self.spec.rows}x{self.spec.columns})"
