"""Streamed sim in place-recognition training: ``sim: {stream: SCENARIO, share: S, ...}``.

The config's ``sim:`` section names a frame source (:mod:`sim.frame_sources`; this module never
imports the simulator: the source's module is loaded by name there). Each training batch mixes
the real training traversals with *fresh* simulated frames, by the rule of the on-disk mixer
(:mod:`sim.io.mixing`, :class:`placerec.mix.MixedPKSampler`): after b batches of P anchors,
``round(b * P * share)`` anchors were simulated (:func:`~sim.io.mixing.sim_in_prefix`). A real
anchor comes with K - 1 of its positives (pose distance, real frames only); a simulated anchor is
one stream item, K consecutive frames of one drive (``group`` = K; with the capture interval
below ``pos_threshold_m / (K - 1)`` they are positives of each other). Positives and negatives
are mined within each domain, as in the on-disk mix (domain ids 0 real, 1 sim).

The streamed frames are written into slots appended to the real training set (the trainer indexes
one :class:`~placerec.data.PanoramaSet`), so the training loop is the on-disk one. Every
simulated frame is used once. The sampler's state (its generator and the stream position, items
consumed) goes into the checkpoint; a resumed run reopens the stream at that item. Under
torchrun every rank draws the same global batch; each rank makes only its shard of the streamed
items and the ranks exchange them (:class:`sim.stream_ranks.SharedItems`).
"""
from __future__ import annotations

import math
from dataclasses import replace
from functools import partial

import numpy as np
import torch

from sim.errors import ConfigError
from sim.io.mixing import sim_in_prefix

from .data import PanoramaSet, _resize, panorama_channels, positive_lists

__all__ = ["StreamMixSampler", "stream_panorama", "open_stream"]


def stream_panorama(frame: dict, *, sensor: str | None, channels: str, bits: int, height, width) -> dict:
    """A streamed frame as the trainer stores a panorama (the on-disk path's encoding,
    :func:`placerec.data.panorama_channels` + resize): {"image": (C, H, W) tensor, "position":
    (3,) sensor position, "key"}. Runs in the stream's worker process."""
    lidars = frame["lidar"]
    if not lidars:
        raise ConfigError(None, "sim.rig", "the streamed rig has no LiDAR")
    name = sensor if sensor in lidars else next(iter(lidars))
    s = lidars[name]
    img = torch.from_numpy(panorama_channels(s["range"], s["intensity"] if channels != "depth" else None,
                                             s["max_range"], channels, bits))
    return {"image": _resize(img[None], height, width)[0].contiguous(),
            "position": np.asarray(s["world_from_sensor"], np.float64)[:3, 3].copy(), "key": frame["key"]}


def open_stream(cfg, frames: int | None = None):
    """The config's frame source (``cfg.sim``), items of K frames, encoded as the trainer's
    panoramas in the worker that makes them."""
    from sim.frame_sources import frame_source_spec, open_frame_source

    spec = frame_source_spec(cfg.sim, cfg.source)
    K = cfg.batch.K
    if spec.group not in (1, K):
        raise ConfigError(cfg.source, "sim.group", f"place recognition streams items of batch.K = {K} frames, "
                          f"got group {spec.group}")
    spec = replace(spec, group=K, **({"frames": int(frames)} if spec.frames is None and frames else {}))
    d = cfg.data
    tf = partial(stream_panorama, sensor=d.sensor, channels=d.channels, bits=d.bits, height=d.height, width=d.width)
    return open_frame_source(spec, cfg.source, transform=tf)


class StreamMixSampler:
    """The trainer's ``batch_fn`` for streamed sim (module docstring): ``sampler()`` returns
    (indices into :attr:`train_set`, domain ids). ``stream``: a :class:`sim.stream.FrameStream`
    of K-frame items (:func:`open_stream`). ``ctx``: the run's :class:`sim.ddp.DistContext`
    (None: one process); every rank draws the same global batch, each rank makes only its shard
    of the streamed items and they are exchanged (:class:`sim.stream_ranks.SharedItems`)."""

    def __init__(self, real: PanoramaSet, stream, threshold: float, P: int, K: int, share: float, seed: int = 0,
                 ctx=None, source: str | None = None):
        self.P, self.K, self.share = int(P), int(K), float(share)
        self.stream, self.ctx = stream, ctx
        self.pos = positive_lists(real.positions, threshold)
        self.anchors = np.array([i for i, v in enumerate(self.pos) if len(v)], np.int64)
        if self.share < 1.0 and len(self.anchors) == 0:
            raise ConfigError(None, "data.pos_threshold_m", f"no real training frame has a positive within {threshold} m")
        self.n_real = len(real)
        n_slots = min(self.P, math.ceil(self.P * self.share) + 1) * self.K  # most sim anchors in a batch
        shape = real.images.shape[1:]
        self.train_set = PanoramaSet(torch.cat([real.images, torch.zeros((n_slots, *shape), dtype=real.images.dtype)]),
                                     np.concatenate([real.positions, np.zeros((n_slots, 3))]),
                                     np.concatenate([real.timestamps, np.zeros(n_slots)]),
                                     list(real.sequences) + ["sim-stream"] * n_slots,
                                     list(real.ids) + [""] * n_slots, real.channels, real.source + "+stream")
        self.domains = np.concatenate([np.zeros(self.n_real, np.int64), np.ones(n_slots, np.int64)])
        self.rng = np.random.default_rng(seed)
        self.batch_index = 0
        from sim.stream_ranks import StreamCursor
        self.cursor = StreamCursor(stream, ctx, field="sim.frames",
                                   unit=f"items of {self.K} frame{'s' * (self.K != 1)}", source=source)

    @property
    def consumed(self) -> int:
        """Stream items used so far."""
        return self.cursor.consumed

    def n_sim_anchors(self, b: int) -> int:
        """Simulated anchors (stream items) in batch ``b``: the on-disk mixer's prefix rule."""
        return sim_in_prefix((b + 1) * self.P, self.share) - sim_in_prefix(b * self.P, self.share)

    @staticmethod
    def items_for(steps: int, P: int, share: float) -> int:
        """Stream items ``steps`` batches consume."""
        return sim_in_prefix(int(steps) * int(P), float(share))

    def __call__(self) -> tuple[np.ndarray, np.ndarray]:
        ns = self.n_sim_anchors(self.batch_index)
        self.batch_index += 1
        out = []
        for i in self.rng.choice(self.anchors, size=self.P - ns, replace=len(self.anchors) < self.P - ns) \
                if self.P - ns else ():
            v = self.pos[i]
            out.append(int(i))
            out.extend(self.rng.choice(v, size=self.K - 1, replace=len(v) < self.K - 1).tolist())
        ts = self.train_set
        slot = self.n_real
        for item in self.cursor.take(ns):  # a collective under torch.distributed
            for f in item:
                if tuple(f["image"].shape) != tuple(ts.images.shape[1:]):
                    raise ConfigError(None, "data.height/width", f"streamed panoramas are {tuple(f['image'].shape[1:])}, "
                                      f"real ones {tuple(ts.images.shape[2:])}: set data.height and data.width")
                ts.images[slot] = f["image"]
                ts.positions[slot] = f["position"]
                ts.ids[slot] = f["key"]
                out.append(slot)
                slot += 1
        idx = np.asarray(out, np.int64)
        return idx, self.domains[idx]

    def state_dict(self) -> dict:
        return {"rng": self.rng.bit_generator.state, "batch_index": self.batch_index, "stream_items": self.consumed}

    def load_state_dict(self, s: dict) -> None:
        self.rng.bit_generator.state = s["rng"]
        self.batch_index = int(s["batch_index"])
        self.cursor.seek(s["stream_items"])  # reopened at the saved position


def streaming_sampler(real: PanoramaSet, cfg, ctx=None) -> tuple[PanoramaSet, StreamMixSampler]:
    """(training set with the stream's slots, its sampler) for a config with ``sim:`` (what
    :func:`placerec.train.train` calls; ``ctx``: its :class:`sim.ddp.DistContext`). The stream
    holds as many frames as the run consumes (unless ``sim.frames`` says more); a drive too short
    for them is refused before training."""
    from sim.frame_sources import frame_source_spec

    spec = frame_source_spec(cfg.sim, cfg.source)
    tc, b = cfg.train, cfg.batch
    need = StreamMixSampler.items_for(tc.epochs * tc.steps_per_epoch, b.P, spec.share)
    stream = open_stream(cfg, frames=need * b.K)
    if need:
        have = stream.items  # builds the plan here once (a drive's length is known only then)
        if spec.workers:
            stream.close()  # the workers build their own
        if have < need:
            raise ConfigError(cfg.source, "sim.laps" if spec.mode == "drive" else "sim.frames",
                              f"the stream has {have} items of {b.K} frames, the run consumes {need}: "
                              "drive more laps, give more frames or lower the share")
    smp = StreamMixSampler(real, stream, cfg.data.pos_threshold_m, b.P, b.K, spec.share, seed=tc.seed, ctx=ctx,
                           source=cfg.source)  # (a short stream's refusal names the config file)
    return smp.train_set, smp
