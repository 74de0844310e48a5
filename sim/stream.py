"""Sim frames streamed into training: frame k of a stream is frame k of ``simgen generate``.

A :class:`FrameStream` is the generate run ``generate(scene, mode, rig, frames, seed=seed,
scenario=..., ...)`` without the disk: it builds the same :class:`~sim.generation.plan.Plan`
(:func:`sim.generate.build_plan`) and casts/renders its frames with the same per-chunk function
(:func:`sim.generate._cast_chunk`), then hands out the arrays a trainer consumes instead of
encoding files. So frame k of the stream has the bytes of frame k of the dataset that ``simgen
generate --scenario S --seed N --frames F ...`` writes (range / intensity float32 with no-returns
zeroed, label uint16, instance uint32, the LiDAR pose; camera rgb / semantic / instance / depth),
tested in ``tests/test_stream.py``.

Order and sharding. The stream is a sequence of *items* of ``group`` consecutive frames (item i =
frames ``[i * group, (i + 1) * group)``; ``group`` > 1 gives place recognition K frames of one
drive that are positives of each other). Items are made in *blocks* of ``block`` items; with W
DataLoader workers, worker w makes blocks w, w + W, w + 2W, ... of the stream from ``start`` on,
and torch's DataLoader hands blocks out round-robin in worker order, so the consumer sees items
``start, start + 1, ...`` whatever W is (:meth:`FrameStream.loader`). Each worker process builds
the plan itself (seconds: the scene, then one BVH per randomized scene). Under torch.distributed
rank r of R makes only blocks r, r + R, ... (its workers share those out the same way), so the
ranks' shards are disjoint and interleave to the one-process stream; a trainer whose ranks all
need the global batch exchanges them (:class:`sim.stream_ranks.SharedItems`).

Reproducible: the stream is a function of its :class:`~sim.stream_spec.StreamSpec` (scenario,
seed, rig, mode, frames, ...). Resuming: the consumer saves how many items it consumed (a
trainer keeps it in its checkpoint) and reopens the loader with ``start=`` that count.

Cost (one CPU core, LiDAR only): scenario randomizers at ``iteration`` scope derive a new scene
every ``frames_per_iteration`` frames (scene copy + BVH, seconds each); frame-scope ones (LiDAR
noise, mount) cost per frame; ``tests/benchmarks/bench_stream.py`` measures both.

This module imports the generation machinery (and through it the ray caster) only when a
stream's first frame is made; torch only in :meth:`FrameStream.torch_dataset` /
:meth:`FrameStream.loader`. Trainers reach it through :mod:`sim.frame_sources`, never directly.
"""
from __future__ import annotations

import os
from typing import Any, Callable, Iterator

import numpy as np

from .errors import ConfigError
from .io.lidar_export import scan_arrays
from .stream_spec import StreamSpec

__all__ = ["FrameStream", "lidar_arrays", "camera_arrays"]


def lidar_arrays(scan, i: int = 0) -> dict[str, Any]:
    """The arrays of scan ``i`` of a :class:`~sim.scan.ScanBatch` exactly as a dataset stores them
    (:func:`sim.io.lidar_export.scan_files`): range / intensity float32 (0 where no return),
    label uint16, instance uint32, world_from_sensor (4, 4) float64, max_range (m)."""
    a = scan_arrays(scan, i)
    del a["hit"]
    return {**a, "world_from_sensor": np.array(scan.poses[i], np.float64), "max_range": float(scan.spec.max_range)}


def camera_arrays(fr, i: int = 0) -> dict[str, Any]:
    """The arrays of camera frame ``i`` of a :class:`~sim.sensors.camera.Frames` (those it has):
    rgb uint8 (H, W, 3), semantic uint16 layer ids, instance, depth float32 m, world_from_sensor."""
    out: dict[str, Any] = {"world_from_sensor": np.array(fr.poses[i], np.float64)}
    for k in ("rgb", "semantic", "instance", "depth"):
        a = getattr(fr, k, None)
        if a is not None:
            out[k] = np.array(a[i])
    return out


class FrameStream:
    """The frames of one generate run, made on demand (see the module docstring).

    ``transform``: an optional picklable callable applied to every frame dict in the process that
    makes it (a DataLoader worker), e.g. a trainer's panorama encoding.
    """

    def __init__(self, spec: StreamSpec, transform: Callable[[dict], Any] | None = None):
        self.spec = spec
        self.transform = transform
        self._plan = None
        self._pid = None
        self._open_ctx = None

    # -- the plan (one per process) ---------------------------------------------------------
    def __getstate__(self) -> dict:  # a DataLoader worker gets the spec, builds its own plan
        return {"spec": self.spec, "transform": self.transform}

    def __setstate__(self, s: dict) -> None:
        self.__init__(s["spec"], s["transform"])

    @property
    def plan(self):
        if self._plan is None or self._pid != os.getpid():
            from .generate import build_plan

            try:
                self._plan = build_plan(("generate", self.spec.plan_kwargs()))
            except ConfigError as e:  # e.g. --frames: the config's sim.frames
                raise self.spec.blame(e) from None
            self._pid = os.getpid()
            self._open_ctx = None
        return self._plan

    def __len__(self) -> int:
        """Frames in the stream (drive mode: the captures of the drive, at most ``frames``)."""
        return len(self.plan.jobs)

    @property
    def layers(self):
        """The stream's :class:`~sim.layers.LayerTable` (the ids in ``label`` / ``semantic``)."""
        from .layers import LayerTable

        return LayerTable.from_json(self.plan.header["layers"])

    @property
    def items(self) -> int:
        """Whole items (``group`` frames each) in the stream."""
        return len(self) // self.spec.group

    def close(self) -> None:
        if self._plan is not None and self._pid == os.getpid():
            self._plan.close()
        self._plan, self._open_ctx = None, None

    # -- frames -------------------------------------------------------------------------------
    def frames(self, start: int, stop: int) -> list:
        """Frames ``start .. stop - 1`` (each a dict, or ``transform(dict)``), made in chunks of
        consecutive frames of one context (as generate makes them)."""
        from .generate import _cast_chunk

        plan = self.plan
        n = len(plan.jobs)
        if not 0 <= start <= stop <= n:
            raise IndexError(f"frames {start}..{stop - 1} asked for, the stream has {n} (0..{n - 1})")
        out = []
        for chunk in plan.chunks(list(range(start, stop))):
            ctx = plan.jobs[chunk[0]].ctx
            if self._open_ctx is not None and self._open_ctx is not ctx:
                self._open_ctx.close()  # a finished iteration: free its BVH (and randomized scene)
            self._open_ctx = ctx
            raw = _cast_chunk(plan, chunk)
            for j, k in enumerate(chunk):
                f = self._frame_dict(plan, k, j, raw)
                out.append(self.transform(f) if self.transform is not None else f)
        return out

    def frame(self, k: int):
        return self.frames(k, k + 1)[0]

    @staticmethod
    def _frame_dict(plan, k: int, j: int, raw: dict) -> dict:
        job = plan.jobs[k]
        ctx = job.ctx
        lidar, camera = {}, {}
        for s in ctx.rig.sensors:
            if s.kind == "lidar":
                lidar[s.name] = lidar_arrays(raw[s.name][j], 0)
            else:
                camera[s.name] = camera_arrays(raw[s.name][j], 0)
        return {"index": int(job.frame), "id": f"{job.frame:06d}", "sequence": ctx.name,
                "key": f"{ctx.name}/{job.frame:06d}", "timestamp_s": float(job.t),
                "pose": np.array(job.pose, np.float64), "lidar": lidar, "camera": camera,
                "draws": job.draws}

    def item(self, i: int) -> list:
        g = self.spec.group
        return self.frames(i * g, (i + 1) * g)

    # -- iteration ----------------------------------------------------------------------------
    def blocks(self, start: int = 0, worker: int = 0, workers: int = 1) -> Iterator[list]:
        """Blocks of items (each block a list of ``block`` items, an item a list of ``group``
        frames) of this worker's shard: blocks ``worker, worker + workers, ...`` counted from item
        ``start``. The last block may be short; items past the stream's end are not made."""
        g, b = self.spec.group, self.spec.block
        stop_item = self.items
        k = worker
        while True:
            first = start + k * b
            if first >= stop_item:
                return
            last = min(first + b, stop_item)
            fr = self.frames(first * g, last * g)
            yield [fr[i * g:(i + 1) * g] for i in range(last - first)]
            k += workers

    def iter_items(self, start: int = 0, rank: int = 0, world: int = 1) -> Iterator[list]:
        """Items of rank ``rank``'s shard from ``start`` (all items ``start, start + 1, ...`` for
        one process), made in this process."""
        for blk in self.blocks(start, rank, world):
            yield from blk

    def torch_dataset(self, start: int = 0, rank: int = 0, world: int = 1):
        """A ``torch.utils.data.IterableDataset`` of rank ``rank``'s blocks from item ``start``
        (blocks rank, rank + world, ...), sharded over its DataLoader workers (worker w of W:
        the rank's blocks w, w + W, ...)."""
        return _torch_class()(self, start, rank, world)

    def loader(self, start: int = 0, workers: int | None = None, context: str | None = None,
               rank: int = 0, world: int = 1) -> Iterator[list]:
        """Items ``start, start + 1, ...`` in order: made in ``workers`` DataLoader worker
        processes (default ``spec.workers``; 0 = in this process). ``context``: the workers'
        multiprocessing start method (default: ``spawn`` when the cast may run on CUDA, which a
        forked child of a CUDA process cannot use; else the platform's default, ``fork``).
        ``rank`` of ``world`` (torch.distributed): only that rank's shard, blocks rank, rank +
        world, ... counted from ``start`` (in order); the ranks' shards are disjoint and
        interleave to the one-process stream (:class:`sim.stream_ranks.SharedItems` hands every
        rank all items)."""
        rank, world = int(rank), int(world)
        if world < 1 or not 0 <= rank < world:
            raise ValueError(f"rank {rank} outside a world of {world}")
        w = self.spec.workers if workers is None else int(workers)
        if w <= 0:
            return self.iter_items(start, rank, world)
        import torch
        import torch.utils.data

        if context is None and (self.spec.backend == "warp" or
                                (self.spec.backend == "auto" and torch.cuda.is_available())):
            context = "spawn"
        dl = torch.utils.data.DataLoader(self.torch_dataset(start, rank, world), batch_size=None, num_workers=w,
                                         collate_fn=_identity, prefetch_factor=self.spec.prefetch,
                                         multiprocessing_context=context)
        return (it for blk in dl for it in blk)


def _identity(x):
    return x


_TORCH_CLASS = None


def _torch_class():
    """The IterableDataset subclass, made on first use (``import sim.stream`` stays torch-free)."""
    global _TORCH_CLASS
    if _TORCH_CLASS is None:
        import torch.utils.data

        class StreamDataset(torch.utils.data.IterableDataset):
            """Blocks of a :class:`FrameStream` from item ``start``, this worker's shard of rank
            ``rank``'s blocks (rank r of R, worker w of W: blocks r + R * w + R * W * k)."""

            def __init__(self, stream: FrameStream, start: int = 0, rank: int = 0, world: int = 1):
                super().__init__()
                self.stream, self.start, self.rank, self.world = stream, int(start), int(rank), int(world)

            def __iter__(self):
                info = torch.utils.data.get_worker_info()
                w, n = (0, 1) if info is None else (info.id, info.num_workers)
                return self.stream.blocks(self.start, self.rank + self.world * w, self.world * n)

        StreamDataset.__module__, StreamDataset.__qualname__ = __name__, "StreamDataset"  # picklable (spawn)
        _TORCH_CLASS = StreamDataset
    return _TORCH_CLASS


def __getattr__(name: str):
    if name == "StreamDataset":  # made on first use; a spawned worker unpickling one gets it here
        return _torch_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
