"""A streamed-sim frame source consumed by all ranks of a torch.distributed job in lockstep.

The distributed trainers (:mod:`sim.ddp`) give every rank the same global batch. With a
:class:`sim.stream.FrameStream` in the batch, making every streamed item on every rank costs R
times the cast of one process; :class:`SharedItems` has each rank make only its shard (the
stream's blocks ``rank, rank + R, ...`` counted from ``start``, :meth:`FrameStream.loader`) and
hands every rank the items of all shards, exchanged with ``all_gather_object``, in stream order.
So every rank sees the items of the one-process stream, ``start, start + 1, ...``, and a run
resumed with ``start`` = the items consumed (the same count on every rank) continues there. An
error while a rank makes its items is raised on every rank (a user error as the same one line),
so no rank is left waiting in the exchange.
One process (no context or a world of 1): the stream's loader as it is, nothing exchanged.
"""
from __future__ import annotations

from typing import Any

__all__ = ["SharedItems", "StreamCursor"]

_END = object()


class SharedItems:
    """Items ``start, start + 1, ...`` of ``stream``, the same on every rank of ``ctx`` (a
    :class:`sim.ddp.DistContext`; None: one process). :meth:`take` is a collective when the
    world has several ranks: every rank calls it with the same ``n``."""

    def __init__(self, stream, start: int = 0, ctx: Any = None):
        self.stream, self.start = stream, int(start)
        self.rank, self.world = (ctx.rank, ctx.world) if ctx is not None and ctx.enabled else (0, 1)
        self.ctx = ctx
        self.block = int(stream.spec.block)
        self.next = self.start  # the next item to hand out
        self._it = None

    def owner(self, i: int) -> int:
        """The rank that makes item ``i`` (block ``(i - start) // block`` goes to rank block % world)."""
        return ((int(i) - self.start) // self.block) % self.world

    def _pull(self):
        if self._it is None:
            self._it = iter(self.stream.loader(start=self.start, rank=self.rank, world=self.world))
        return next(self._it, _END)

    def take(self, n: int) -> list:
        """The next ``n`` items in stream order (fewer, on every rank alike, when the stream ends)."""
        lo, hi = self.next, self.next + int(n)
        if hi <= lo:
            return []
        mine, err = [], None
        try:
            for i in range(lo, hi):
                if self.owner(i) == self.rank:
                    it = self._pull()
                    if it is _END:
                        break
                    mine.append(it)
        except Exception as e:  # noqa: BLE001 - re-raised below, on every rank (no rank left waiting)
            if self.world == 1:
                raise
            err = e
        if self.world == 1:
            out = mine
        else:
            got = self.ctx.all_gather_object((mine, None if err is None else _portable(err)))
            if err is not None:
                raise err
            for r, (_, e) in enumerate(got):
                if e is not None:
                    raise _rebuilt(e, r)
            shares = [m for m, _ in got]
            used, out = [0] * self.world, []
            for i in range(lo, hi):  # the stream order; an item missing marks the stream's end
                r = self.owner(i)
                if used[r] >= len(shares[r]):
                    break
                out.append(shares[r][used[r]])
                used[r] += 1
        self.next = lo + len(out)
        return out


class StreamCursor:
    """A trainer sampler's position in its stream: :meth:`take` hands out exactly ``n`` more items
    (through :class:`SharedItems`, opened lazily at :attr:`consumed`) or refuses with one line when
    the stream ended; :meth:`seek` (a resumed run) reopens it at a checkpoint's count. ``field``:
    the config field that sizes the stream (``sim.frames``, ``data.sim.frames``), ``unit``: what an
    item is (e.g. ``items of 4 frames``, ``frames``), ``source``: the config file the refusal names
    (None: ``<config>``). The one helper of both trainers' stream mixers."""

    def __init__(self, stream, ctx: Any = None, *, field: str, unit: str = "items", consumed: int = 0,
                 source: str | None = None):
        self.stream, self.ctx, self.field, self.unit, self.source = stream, ctx, field, unit, source
        self.consumed = int(consumed)  # items handed out so far (checkpointed by the sampler)
        self._it: SharedItems | None = None

    def take(self, n: int) -> list:
        """The next ``n`` items (a collective under torch.distributed: every rank the same ``n``)."""
        if self._it is None:
            self._it = SharedItems(self.stream, self.consumed, self.ctx)
        items = self._it.take(n)
        self.consumed += len(items)
        if len(items) < n:
            from .errors import ConfigError
            need = self.consumed - len(items) + n
            raise ConfigError(self.source, self.field, f"expected a stream of at least {need} {self.unit} for this "
                              f"many steps, got one that ended after {self.consumed}: give more frames (or laps), "
                              "fewer steps or a lower share")
        return items

    def seek(self, consumed: int) -> None:
        """Continue at item ``consumed`` (the stream is reopened there on the next :meth:`take`)."""
        self.consumed, self._it = int(consumed), None


def _portable(e: BaseException) -> tuple:
    """An exception as plain data (a ConfigError does not unpickle as it is)."""
    from .errors import ConfigError, SimgenError

    if isinstance(e, ConfigError):
        return ("config", e.source, e.field, e.problem)
    return ("simgen" if isinstance(e, SimgenError) else "other", type(e).__name__, str(e))


def _rebuilt(d: tuple, rank: int) -> Exception:
    """The error another rank raised while making its items (the same one line for a user error)."""
    from .errors import ConfigError, SimgenError

    if d[0] == "config":
        return ConfigError(*d[1:])
    if d[0] == "simgen":
        return SimgenError(d[2])
    return RuntimeError(f"rank {rank} failed making its stream items: {d[1]}: {d[2]}")
