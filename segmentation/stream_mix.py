"""Streamed sim in segmentation training: ``data: {sim: {stream: SCENARIO, share: S, ...}}``.

The ``sim`` source names a frame source (:mod:`sim.frame_sources`; this module never imports the
simulator). Batches mix the run's real training items (the mixer's selection, shuffled per epoch
with a generator seeded by ``(seed, epoch)``) with fresh simulated camera frames by the on-disk
mixer's rule (:func:`sim.io.mixing.sim_in_prefix`: after k images, ``round(k * share)`` were
simulated). A streamed frame becomes a training pair exactly as a simgen dataset's frame does
(:class:`segmentation.data.SimgenSource` + :func:`~segmentation.data.load_sample`): its camera's
RGB and semantic layer ids, the layer-group class map (``tree`` = tree_trunk + tree_canopy),
the squash to the training size, then the same normalisation; in the stream's worker process.

State (:meth:`StreamSegBatches.state_dict`: the step and the stream items consumed) goes into the
checkpoint; :meth:`load_state_dict` continues both. Under torchrun every rank builds the same
global batches; each rank makes only its shard of the streamed frames and the ranks exchange them
(:class:`sim.stream_ranks.SharedItems`).
"""
from __future__ import annotations

from functools import partial

import numpy as np

from sim.errors import ConfigError
from sim.io.mixing import sim_in_prefix

from .data import MEAN, STD, ClassMap, resize_pair

__all__ = ["stream_pair", "open_seg_stream", "StreamSegBatches"]


def stream_pair(frame: dict, *, camera: str | None, ids: list[list[int]], size) -> tuple[np.ndarray, np.ndarray]:
    """(rgb uint8 (H, W, 3), training label uint8 (H, W)) of a streamed frame's camera: the
    on-disk path's class map and resize (``ids``: the source ids of each target class)."""
    cams = frame["camera"]
    if not cams:
        raise ConfigError(None, "data.sim.rig", "the streamed rig has no camera")
    c = cams[camera] if camera in cams else next(iter(cams.values()))
    if "rgb" not in c or "semantic" not in c:
        raise ConfigError(None, "data.sim.rig", "the streamed camera needs rgb and semantic outputs")
    lab = ClassMap([str(k) for k in range(len(ids))], ids).apply(c["semantic"].astype(np.int32))
    return resize_pair(np.ascontiguousarray(c["rgb"]), lab, size)


def open_seg_stream(spec, targets, size, source: str | None = None, camera: str | None = None):
    """The frame source of ``data.sim`` (a mapping or a checked spec) with frames turned into
    training pairs in its workers."""
    from sim.frame_sources import frame_source_spec, open_frame_source

    fs = frame_source_spec(spec, source, "data.sim") if isinstance(spec, dict) else spec
    probe = open_frame_source(fs, source, "data.sim")
    layers = probe.layers  # builds the plan once here: the class ids of the targets
    probe.close()
    ids = []
    for t in targets:
        try:
            ids.append(layers.group_ids(t))
        except (ConfigError, KeyError):
            raise ConfigError(source, "data.target", f"the streamed scene has no layer or group {t!r}") from None
    tf = partial(stream_pair, camera=camera, ids=ids, size=tuple(size) if size is not None else None)
    return open_frame_source(fs, source, "data.sim", transform=tf)


class StreamSegBatches:
    """Collated training batches (images float32 (B, 3, H, W) normalised, labels int64 (B, H, W)):
    real items of ``real_ds`` (a :class:`~segmentation.data.SegDataset`) and streamed sim pairs,
    ``share`` of them simulated (module docstring). ``flip``: random horizontal flips from a
    generator seeded per step (both domains). ``ctx``: the run's :class:`sim.ddp.DistContext`
    (None: one process)."""

    def __init__(self, real_ds, stream, batch: int, share: float, seed: int, flip: bool = False, ctx=None,
                 source: str | None = None):
        self.real_ds, self.stream, self.ctx = real_ds, stream, ctx
        self.batch, self.share, self.seed, self.flip = int(batch), float(share), int(seed), bool(flip)
        if self.share < 1.0 and len(real_ds) == 0:
            raise ConfigError(None, "mix.real", "a sim share below 1 needs real training items")
        self.step = 0
        from sim.stream_ranks import StreamCursor
        self.cursor = StreamCursor(stream, ctx, field="data.sim.frames", unit="frames", source=source)

    @property
    def consumed(self) -> int:
        """Streamed frames used so far."""
        return self.cursor.consumed

    @classmethod
    def for_run(cls, real_ds, cfg, total_steps: int, opener, ctx=None) -> "StreamSegBatches":
        """The batches of a run (:func:`segmentation.train.train_run`): ``cfg.data.sim`` the stream
        (as many frames as ``total_steps`` consume unless it says more), ``cfg.train`` batch and
        flip, ``cfg.seed``; ``opener``: :func:`open_seg_stream`; ``ctx``: the run's DistContext."""
        from sim.frame_sources import frame_source_spec

        fs = frame_source_spec(cfg.data.sim, cfg.source, "data.sim")
        if fs.frames is None:
            fs = fs.with_frames(max(1, sim_in_prefix(int(total_steps) * cfg.train.batch, fs.share)))
        stream = opener(fs, cfg.data.target, cfg.data.size, cfg.source)
        # (source: a short stream's refusal names the config file)
        return cls(real_ds, stream, cfg.train.batch, fs.share, cfg.seed, cfg.train.flip, ctx, source=cfg.source)

    def n_sim(self, step: int) -> int:
        B = self.batch
        return sim_in_prefix((step + 1) * B, self.share) - sim_in_prefix(step * B, self.share)

    def _real_indices(self, step: int, n: int) -> list[int]:
        """The real items of ``step``: the next ``n`` of the epoch-wise permutations' stream."""
        N = len(self.real_ds)
        first = step * self.batch - sim_in_prefix(step * self.batch, self.share)
        out = []
        for k in range(first, first + n):
            epoch, j = divmod(k, N)
            out.append(int(self._perm(epoch)[j]))
        return out

    def _perm(self, epoch: int) -> np.ndarray:
        cache = getattr(self, "_perm_cache", None)
        if cache is None or cache[0] != epoch:
            rng = np.random.default_rng(np.random.SeedSequence([self.seed & 0xFFFFFFFF, int(epoch), 0x73747265]))
            self._perm_cache = cache = (epoch, rng.permutation(len(self.real_ds)))
        return cache[1]

    def _next_pairs(self, n: int) -> list:
        """The next ``n`` streamed pairs (a collective under torch.distributed)."""
        return [pair for (pair,) in self.cursor.take(n)]  # one frame per item

    def __iter__(self):
        return self

    def __next__(self):
        import torch

        ns = self.n_sim(self.step)
        flips = np.random.default_rng(np.random.SeedSequence([self.seed & 0xFFFFFFFF, self.step, 0x666C70])) \
            .random(self.batch) < 0.5 if self.flip else np.zeros(self.batch, bool)
        xs, ys = [], []
        for k, i in enumerate(self._real_indices(self.step, self.batch - ns)):
            x, y = self.real_ds.get(i, bool(flips[k]))
            xs.append(x)
            ys.append(y)
        for k, (rgb, lab) in zip(range(self.batch - ns, self.batch), self._next_pairs(ns)):
            if flips[k]:
                rgb, lab = rgb[:, ::-1], lab[:, ::-1]
            x = (rgb.astype(np.float32) / 255.0 - MEAN) / STD
            xs.append(torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1))))
            ys.append(torch.from_numpy(np.ascontiguousarray(lab).astype(np.int64)))
        self.step += 1
        return torch.stack(xs), torch.stack(ys)

    def state_dict(self) -> dict:
        return {"step": self.step, "stream_items": self.consumed}

    def load_state_dict(self, s: dict) -> None:
        self.step = int(s["step"])
        self.cursor.seek(s["stream_items"])
