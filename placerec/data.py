"""Panoramas with poses for place recognition, read through :func:`sim.dataset.open`.

:func:`load_panoramas` stacks the LiDAR panoramas of chosen sequences (traversals) into a
:class:`PanoramaSet`: ``images`` (N, C, H, W) (uint8 for the reference's 8-bit images, float32
otherwise; :meth:`PanoramaSet.batch` gives float in [0, 1]), ``positions`` (N, 3) sensor
positions, ``timestamps``, ``sequences``. Channels: ``depth`` (range / max_range, 8-bit as
:func:`sim.io.lidar_export.depth_to_png8`: 0 = no return), ``intensity``, or ``both``. A 2D
scanner's single line (H = 1) is expanded vertically to ``height`` rows (default 16), as the
reference did for COLD. ``height`` / ``width`` otherwise resize (area averaging).

Positives: :func:`positive_lists` pre-builds per frame the frames within the training distance
threshold (cKDTree ball query, the frame itself excluded). :class:`PKSampler` draws P anchors
and K - 1 of each anchor's positives per batch (Hermans et al.'s P x K batches, places defined by
distance, not labels), plus optional hard negatives from a :class:`~placerec.mining.HardNegativeCache`.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F

from sim.errors import ConfigError

__all__ = ["PanoramaSet", "load_panoramas", "panorama_channels", "positive_lists", "PKSampler", "from_arrays",
           "check_sequence"]


@dataclass
class PanoramaSet:
    images: torch.Tensor                 # (N, C, H, W) uint8 or float32
    positions: np.ndarray                # (N, 3) metres
    timestamps: np.ndarray               # (N,) s
    sequences: list[str]                 # (N,) sequence name of each frame
    ids: list[str] = field(default_factory=list)
    channels: str = "depth"
    source: str = ""

    def __len__(self) -> int:
        return len(self.images)

    @property
    def in_chans(self) -> int:
        return self.images.shape[1]

    def batch(self, idx, device=None) -> torch.Tensor:
        x = self.images[torch.as_tensor(np.asarray(idx), dtype=torch.long)]
        if device is not None:
            x = x.to(device, non_blocking=True)
        return x.float() / 255.0 if x.dtype == torch.uint8 else x.float()

    def subset(self, idx) -> "PanoramaSet":
        idx = np.asarray(idx, np.int64)
        return PanoramaSet(self.images[torch.from_numpy(idx)], self.positions[idx], self.timestamps[idx],
                           [self.sequences[i] for i in idx], [self.ids[i] for i in idx] if self.ids else [],
                           self.channels, self.source)


def panorama_channels(rng: np.ndarray, intensity: np.ndarray | None, max_range: float, channels: str = "depth",
                      bits: int = 8) -> np.ndarray:
    """(C, H, W) uint8 (bits 8) or float32 in [0, 1] from one range/intensity panorama."""
    from sim.io.lidar_export import depth_to_png8, intensity_to_png8

    out = []
    if channels in ("depth", "both"):
        out.append(depth_to_png8(rng, max_range) if bits == 8 else
                   np.clip(np.nan_to_num(rng, nan=0.0) / max_range, 0, 1).astype(np.float32))
    if channels in ("intensity", "both"):
        if intensity is None:
            raise ConfigError(None, "data.channels", "the scans have no intensity")
        out.append(intensity_to_png8(intensity) if bits == 8 else np.clip(intensity, 0, 1).astype(np.float32))
    return np.stack(out)


def _resize(x: torch.Tensor, height: int | None, width: int | None) -> torch.Tensor:
    H, W = x.shape[-2:]
    h = height or H
    w = width or W
    if H == 1 and h > 1:  # a 2D scanner's line, expanded vertically
        x = x.expand(*x.shape[:-2], h, W)
        H = h
    if (h, w) == (H, W):
        return x
    dt = x.dtype
    y = F.interpolate(x.float(), size=(h, w), mode="area")
    return y.round().clamp(0, 255).to(dt) if dt == torch.uint8 else y


def from_arrays(ranges, positions, *, max_range: float, intensity=None, timestamps=None, sequences=None,
                channels="depth", bits=8, height=None, width=None, ids=None) -> PanoramaSet:
    """A :class:`PanoramaSet` from (N, H, W) ranges (and intensities) already in memory."""
    imgs = [panorama_channels(r, None if intensity is None else intensity[k], max_range, channels, bits)
            for k, r in enumerate(ranges)]
    x = _resize(torch.from_numpy(np.stack(imgs)), height, width)
    n = len(x)
    return PanoramaSet(x.contiguous(), np.asarray(positions, np.float64).reshape(n, -1)[:, :3],
                       np.zeros(n) if timestamps is None else np.asarray(timestamps, np.float64),
                       list(sequences) if sequences is not None else [""] * n,
                       list(ids) if ids is not None else [str(k) for k in range(n)], channels)


def check_sequence(ds, name: str, field: str, source: str | None = None, *, or_else: str = "") -> None:
    """Refuse a sequence (traversal) name that the dataset ``ds`` (a :class:`sim.dataset.Dataset`)
    does not hold: one line naming ``field`` of ``source``, the name and the sequences there
    (``or_else``: the other accepted value, e.g. ``null (no evaluation)``)."""
    if name not in ds.sequences:
        alt = f" or {or_else}" if or_else else ""
        raise ConfigError(source, field, f"expected a sequence of {ds.root} ({', '.join(ds.sequences)}){alt}, "
                          f"got {name!r}")


def load_panoramas(dataset, sequences: Sequence[str] | str | None = None, *, sensor: str | None = None,
                   channels: str = "depth", bits: int = 8, height: int | None = None, width: int | None = None,
                   progress: bool = True, limit: int | None = None) -> PanoramaSet:
    """Panoramas of ``sequences`` (all when None) of a dataset folder or :class:`sim.dataset.Dataset`
    (only the first ``limit`` frames when given: e.g. 1, to check the size before a run)."""
    import sim.dataset

    ds = dataset if not isinstance(dataset, (str, os.PathLike)) else sim.dataset.open(dataset)
    if isinstance(sequences, str):
        sequences = [sequences]
    try:
        sensor = sensor or ds._first("lidar")
    except KeyError:
        raise ConfigError(str(ds.root), "data.sensor", "the dataset has no LiDAR") from None
    if sensor not in ds.sensor_names:
        raise ConfigError(str(ds.root), "data.sensor", f"no sensor {sensor!r} (sensors: {', '.join(ds.sensor_names)})")
    if sequences is None:
        frames = list(ds)
    else:
        frames = []
        for s in sequences:
            if s not in ds.sequences:
                raise ConfigError(str(ds.root), "data", f"no sequence {s!r} (sequences: {', '.join(ds.sequences)})")
            frames += ds.sequence(s).frames
    max_range = float(ds.sensor_info(sensor)["spec"]["max_range"])
    it = frames = frames if limit is None else frames[:limit]
    if progress:
        from tqdm import tqdm
        it = tqdm(frames, desc=f"loading {Path(ds.root).name}", unit="scan", leave=False)
    imgs = []
    for f in it:
        sd = f[sensor]
        inten = sd.intensity if channels != "depth" and "intensity" in sd else None
        img = torch.from_numpy(panorama_channels(sd.range, inten, max_range, channels, bits))
        imgs.append(_resize(img[None], height, width)[0])
    if not imgs:
        raise ConfigError(str(ds.root), "data", "no frames selected")
    pos = np.array([f.sensor_pose(sensor)[:3, 3] for f in frames], np.float64)
    return PanoramaSet(torch.stack(imgs).contiguous(), pos, np.array([f.timestamp for f in frames]),
                       [f.sequence for f in frames], [f.id for f in frames], channels, str(ds.root))


def positive_lists(positions: np.ndarray, threshold: float) -> list[np.ndarray]:
    """Per frame, the indices of the other frames within ``threshold`` metres (cKDTree)."""
    from scipy.spatial import cKDTree

    p = np.asarray(positions, np.float64)
    lists = cKDTree(p).query_ball_point(p, r=threshold)
    return [np.array(sorted(set(v) - {i}), np.int64) for i, v in enumerate(lists)]


class PKSampler:
    """Batches of P anchors x K frames (the anchor and K - 1 of its positives, with replacement
    when it has fewer), plus ``hard_negatives`` per anchor from a cache. Seeded numpy Generator;
    its state is saved with checkpoints (``state_dict``)."""

    def __init__(self, pos_lists: list[np.ndarray], P: int, K: int, seed: int = 0, hard_negatives: int = 0,
                 cache=None, source: str | None = None):
        self.pos = pos_lists
        self.anchors = np.array([i for i, v in enumerate(pos_lists) if len(v)], np.int64)
        if len(self.anchors) == 0:  # source: the config file the threshold came from
            raise ConfigError(source, "data.pos_threshold_m", "no training frame has a positive within the threshold")
        self.P, self.K, self.m = int(P), int(K), int(hard_negatives)
        self.cache = cache
        self.rng = np.random.default_rng(seed)

    def sample(self) -> np.ndarray:
        a = self.rng.choice(self.anchors, size=min(self.P, len(self.anchors)), replace=False)
        out = []
        for i in a:
            v = self.pos[i]
            out.append(i)
            out.extend(self.rng.choice(v, size=self.K - 1, replace=len(v) < self.K - 1).tolist())
        if self.m and self.cache is not None and self.cache.desc is not None:
            out.extend(self.cache.hard_negatives(a, self.m).ravel().tolist())
        return np.asarray(out, np.int64)

    def state_dict(self) -> dict:
        return {"rng": self.rng.bit_generator.state}

    def load_state_dict(self, s: dict) -> None:
        self.rng.bit_generator.state = s["rng"]
