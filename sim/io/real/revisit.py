"""Place recognition: a gallery/query split of a sequence by revisits (loop closures)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ...errors import ConfigError
from .frames import RealSequence


@dataclass
class RevisitSplit:
    """A gallery/query split of a sequence by :func:`revisit_split`: ``gallery`` and ``query``
    are frame indices of the sequence (ascending), disjoint; ``first_revisit_s`` is the time (s)
    of the first revisit; frames after it that revisit no gallery frame are in neither."""

    gallery: np.ndarray
    query: np.ndarray
    gap_s: float
    revisit_m: float
    first_revisit_s: float
    n_frames: int

    @property
    def left_out(self) -> int:
        """Frames in neither set (recorded after the first revisit, but no revisit of the gallery)."""
        return self.n_frames - len(self.gallery) - len(self.query)

    def sequences(self) -> dict[str, np.ndarray]:
        return {"gallery": self.gallery, "query": self.query}

    def to_json(self) -> dict:
        return {"method": "revisit", "gap_s": float(self.gap_s), "revisit_m": float(self.revisit_m),
                "first_revisit_s": float(self.first_revisit_s), "gallery": len(self.gallery),
                "query": len(self.query), "left_out": self.left_out}


def revisit_split(seq: RealSequence, *, gap_s: float = 30.0, revisit_m: float = 5.0) -> RevisitSplit:
    """Split a posed, timed sequence into gallery and query by revisits (loop closures).

    With sensor positions p (m, the poses' translations, 3D distance) and times t (s): frame i
    *revisits* when some frame j has ``t_j <= t_i - gap_s`` and ``|p_i - p_j| <= revisit_m``.
    With t0 the time of the first revisiting frame, the gallery is every frame with ``t < t0``
    and the queries are the frames with ``t >= t0`` that revisit a gallery frame (so each query
    has a gallery frame within ``revisit_m`` recorded at least ``gap_s`` earlier). Defaults: 30 s
    (no frame of one pass matches itself) and 5 m (a common KITTI loop-closure positive).
    """
    from scipy.spatial import cKDTree

    if not (math.isfinite(gap_s) and gap_s > 0):
        raise ConfigError(None, "--split-revisit", f"the time gap must be a number of seconds > 0, got {gap_s}")
    if not (math.isfinite(revisit_m) and revisit_m > 0):
        raise ConfigError(None, "--revisit-m", f"the revisit distance must be a number of metres > 0, got {revisit_m}")
    if seq.poses is None or len(seq.poses) != len(seq):
        raise ConfigError(seq.source or seq.name, None,
                          "a revisit split needs a pose per frame (KITTI poses.txt, Oxford ins.csv)")
    if seq.timestamps is None or len(seq.timestamps) != len(seq):
        raise ConfigError(seq.source or seq.name, None, "a revisit split needs a time per frame (KITTI times.txt)")
    p = np.asarray(seq.poses, np.float64)[:, :3, 3]
    t = np.asarray(seq.timestamps, np.float64)

    def earliest(tree: cKDTree, times: np.ndarray, idx: np.ndarray) -> np.ndarray:
        nb = tree.query_ball_point(p[idx], r=revisit_m)
        return np.array([times[v].min() if len(v) else np.inf for v in nb])

    all_idx = np.arange(len(seq))
    rev = earliest(cKDTree(p), t, all_idx) <= t - gap_s
    if not rev.any():
        raise ConfigError(seq.source or seq.name, None, f"no revisit: no frame lies within {revisit_m:g} m of a frame "
                          f"recorded at least {gap_s:g} s earlier")
    t0 = float(t[rev].min())
    gallery = np.flatnonzero(t < t0)
    later = np.flatnonzero(t >= t0)
    hit = earliest(cKDTree(p[gallery]), t[gallery], later) <= t[later] - gap_s
    return RevisitSplit(gallery, later[hit], float(gap_s), float(revisit_m), t0, len(seq))
