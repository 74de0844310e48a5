"""Streamed sim under torch.distributed: each rank makes a disjoint shard of the stream (blocks
rank, rank + R, ... from the resume point; its DataLoader workers split those), the shards
interleave to the one-process stream, and :class:`sim.stream_ranks.SharedItems` hands every rank
all items in stream order, so the trainers' samplers give every rank the one-process batches.
Checked in-process on the real stream (bytes) and with a gloo process group of 2 (fake frames)."""
import os
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from _procs import spawn_two
from sim.stream import FrameStream

torch = pytest.importorskip("torch")
HERE = str(Path(__file__).resolve().parent)


class _Counted(FrameStream):
    """A stream of ``spec.n`` fake frames (no plan): frame k = {"index": k, "made_by": spec.tag,
    a (1, 2, 4) image of value k, position (k, 0, 0)}, ``transform`` applied as FrameStream does."""

    def __len__(self) -> int:
        return self.spec.n

    def frames(self, start: int, stop: int) -> list:
        out = []
        for k in range(start, stop):
            f = {"index": k, "made_by": self.spec.tag, "key": f"s/{k:06d}",
                 "image": torch.full((1, 2, 4), float(k)), "position": np.array([float(k), 0.0, 0.0])}
            out.append(self.transform(f) if self.transform is not None else f)
        return out


def _counted(tag=0, n=7, block=2, workers=0, transform=None):
    spec = SimpleNamespace(n=n, tag=tag, group=1, block=block, workers=workers, prefetch=2, backend="embree")
    return _Counted(spec, transform)


def _seg_pair(f):  # a streamed frame as a segmentation training pair (rgb uint8 (H, W, 3), label uint8)
    k = f["index"]
    return np.full((2, 4, 3), 10 * k, np.uint8), np.full((2, 4), k % 3, np.uint8)


class _RealSeg:
    def __len__(self):
        return 5

    def get(self, i, flip):
        return torch.full((3, 2, 4), -float(i)), torch.full((2, 4), 7, dtype=torch.long)


def _real_pr():
    from placerec.data import PanoramaSet

    n = 6
    return PanoramaSet(torch.zeros((n, 1, 2, 4)), np.stack([np.arange(n) * 1.0, np.zeros(n), np.zeros(n)], 1),
                       np.zeros(n), ["real"] * n, [f"r{i}" for i in range(n)])


def _sampler_runs(ctx):
    """(placerec batches, segmentation batches) of the streaming samplers over fake frames."""
    from placerec.stream_mix import StreamMixSampler
    from segmentation.stream_mix import StreamSegBatches

    tag = ctx.rank if ctx is not None else 0
    smp = StreamMixSampler(_real_pr(), _counted(tag, n=12), threshold=1.5, P=4, K=1, share=0.5, seed=3, ctx=ctx)
    pr = []
    for _ in range(3):
        idx, dom = smp()
        pr.append((idx, dom, smp.train_set.batch(idx).numpy(), smp.train_set.positions[idx].copy()))
    seg = StreamSegBatches(_RealSeg(), _counted(tag, n=12, transform=_seg_pair), batch=4, share=0.5, seed=1, ctx=ctx)
    sb = [tuple(t.numpy() for t in next(seg)) for _ in range(2)]
    return pr, smp.consumed, sb, seg.consumed


def test_rank_shards_are_disjoint_and_interleave_to_the_one_process_stream():
    sys.path.insert(0, HERE)
    from test_stream import _same, _spec  # (imported here: the spawned ranks below need none of it)

    st = FrameStream(_spec())  # 6 items, blocks of 2
    try:
        stream_frames = st.frames(0, 6)  # the one-process stream
        shards = [list(st.loader(start=1, workers=0, rank=r, world=2)) for r in (0, 1)]  # blocks [1,2] [3,4] [5]
        made = [[it[0]["index"] for it in s] for s in shards]
        assert made == [[1, 2, 5], [3, 4]]
        assert sorted(made[0] + made[1]) == list(range(1, 6)) and not set(made[0]) & set(made[1])
        assert all(_same(it[0], stream_frames[it[0]["index"]]) for s in shards for it in s)  # the bytes of the stream
    finally:
        st.close()
    with pytest.raises(ValueError, match="rank 2 outside a world of 2"):
        st.loader(rank=2, world=2)


def test_rank_and_dataloader_worker_shards_combine(monkeypatch):
    """Rank r of R with W workers: worker w makes blocks r + R w + R W k (the DataLoader deals the
    workers' blocks round-robin, so each rank's items stay in order)."""
    import torch.utils.data

    st = _counted(n=11, block=2)  # blocks [0,1] [2,3] [4,5] [6,7] [8,9] [10]
    got = {}
    for r in (0, 1):
        for w in (0, 1):
            monkeypatch.setattr(torch.utils.data, "get_worker_info", lambda w=w: SimpleNamespace(id=w, num_workers=2))
            got[r, w] = [f["index"] for blk in st.torch_dataset(0, r, 2) for it in blk for f in it]
    assert got == {(0, 0): [0, 1, 8, 9], (0, 1): [4, 5], (1, 0): [2, 3, 10], (1, 1): [6, 7]}
    monkeypatch.undo()
    # the real DataLoader (2 worker processes) gives rank 1 its blocks in stream order
    assert [it[0]["index"] for it in st.loader(start=0, workers=2, rank=1, world=2, context="fork")] == [2, 3, 6, 7, 10]


def _takes(ctx, rank):
    """Items (index, maker) of SharedItems calls on rank ``rank``: takes of 2, 0, 3, 4, 1 from item
    1 of a 7-item stream, then a run resumed at item 4 taking 10."""
    from sim.stream_ranks import SharedItems

    sh = SharedItems(_counted(rank, n=7, block=2), start=1, ctx=ctx)
    takes = [[(f["index"], f["made_by"]) for (f,) in sh.take(n)] for n in (2, 0, 3, 4, 1)]
    resumed = SharedItems(_counted(rank, n=7, block=2), start=4, ctx=ctx)  # a run that consumed 4 items
    return takes, [(f["index"], f["made_by"]) for (f,) in resumed.take(10)]


def _check_takes(takes, resumed):
    # from item 1: blocks [1,2] [3,4] [5,6] made by ranks 0, 1, 0; the stream ends after item 6
    want = [[(1, 0), (2, 0)], [], [(3, 1), (4, 1), (5, 0)], [(6, 0)], []]
    assert takes == want
    made = [{i for t in want for i, m in t if m == r} for r in (0, 1)]
    assert made[0] | made[1] == set(range(1, 7)) and not made[0] & made[1]
    assert resumed == [(4, 0), (5, 0), (6, 1)]  # resumed at item 4: blocks [4,5] [6] by ranks 0, 1


class _ThreadRanks:
    """A stand-in for :class:`sim.ddp.DistContext` of ``world`` ranks run as threads of this
    process: ``all_gather_object`` through a shared board and a barrier."""

    def __init__(self, rank, world, board, barrier):
        self.rank, self.world, self.board, self.barrier = rank, world, board, barrier
        self.enabled = world > 1

    def all_gather_object(self, obj):
        self.board[self.rank] = obj
        self.barrier.wait()
        out = list(self.board)
        self.barrier.wait()
        return out


def test_shared_items_and_the_samplers_give_every_rank_the_one_process_stream():
    import threading

    board, barrier, got = [None, None], threading.Barrier(2, timeout=60), {}

    def run(r):
        ctx = _ThreadRanks(r, 2, board, barrier)
        got[r] = (_takes(ctx, r), _sampler_runs(ctx))

    ts = [threading.Thread(target=run, args=(r,)) for r in (0, 1)]
    for t in ts:
        t.start()
    for t in ts:
        t.join(120)
    assert sorted(got) == [0, 1]
    for r in (0, 1):
        _check_takes(*got[r][0])
    # the trainers' samplers: every rank gets the one-process batches
    one_pr, one_n, one_seg, one_sn = _sampler_runs(None)
    for r in (0, 1):
        pr, n, seg, sn = got[r][1]
        assert n == one_n == 6 and sn == one_sn == 4
        for a, b in zip(pr, one_pr):
            assert all(np.array_equal(x, y) for x, y in zip(a, b))
        for a, b in zip(seg, one_seg):
            assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert one_pr[0][2][-1].max() == 1.0  # batch 0's last anchor is stream item 1 (value 1): sim frames in the batch


def _bad_frame(f):
    if f["index"] == 3:
        from sim.errors import ConfigError
        raise ConfigError("cfg.yaml", "sim.rig", "the streamed rig has no LiDAR")
    return f


def test_an_error_making_one_ranks_items_is_raised_on_every_rank():
    """Item 3 is rank 1's (blocks [1,2] [3,4] from item 1): rank 0 must not wait for it forever."""
    import threading

    from sim.errors import ConfigError
    from sim.stream_ranks import SharedItems

    board, barrier, got = [None, None], threading.Barrier(2, timeout=30), {}

    def run(r):
        sh = SharedItems(_counted(r, n=7, block=2, transform=_bad_frame), start=1, ctx=_ThreadRanks(r, 2, board, barrier))
        first = [f["index"] for (f,) in sh.take(2)]
        try:
            sh.take(2)
        except Exception as e:  # noqa: BLE001
            got[r] = (first, type(e), str(e))

    ts = [threading.Thread(target=run, args=(r,)) for r in (0, 1)]
    for t in ts:
        t.start()
    for t in ts:
        t.join(60)
    want = ([1, 2], ConfigError, "cfg.yaml: sim.rig: the streamed rig has no LiDAR")
    assert got == {0: want, 1: want}


def _gloo_worker(rank, world, port, q):
    import torch.distributed as dist

    from sim.ddp import DistContext

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    dist.init_process_group("gloo", rank=rank, world_size=world)
    try:
        q.put((rank, _takes(DistContext(rank, world, rank, "gloo"), rank)))
    finally:
        dist.destroy_process_group()


def test_two_gloo_ranks_each_make_their_shard_and_exchange_them():
    got = dict(spawn_two(_gloo_worker, 2, timeout=120))
    for r in (0, 1):
        _check_takes(*got[r])


def test_both_stream_mixers_end_through_the_one_cursor_with_one_message():
    """The place-recognition and segmentation samplers take their streamed items through
    sim.stream_ranks.StreamCursor: the same count, the same one-line refusal when the stream is
    short (their twin copies had two wordings), and a resumed sampler continues at the item count."""
    from placerec.stream_mix import StreamMixSampler
    from segmentation.stream_mix import StreamSegBatches
    from sim.errors import ConfigError
    from sim.stream_ranks import StreamCursor

    smp = StreamMixSampler(_real_pr(), _counted(n=3), threshold=1.5, P=4, K=1, share=0.5, seed=3)
    seg = StreamSegBatches(_RealSeg(), _counted(n=3, transform=_seg_pair), batch=4, share=0.5, seed=1)
    assert isinstance(smp.cursor, StreamCursor) and isinstance(seg.cursor, StreamCursor)
    smp()  # 2 sim anchors of the 3 items
    next(seg)  # 2 sim pairs of the 3 frames
    assert smp.consumed == seg.consumed == 2
    msgs = []
    for draw in (smp, lambda: next(seg)):
        with pytest.raises(ConfigError) as e:
            draw()
        msgs.append(str(e.value))
    assert msgs == ["<config>: sim.frames: expected a stream of at least 4 items of 1 frame for this many steps, "
                    "got one that ended after 3: give more frames (or laps), fewer steps or a lower share",
                    "<config>: data.sim.frames: expected a stream of at least 4 frames for this many steps, got one that "
                    "ended after 3: give more frames (or laps), fewer steps or a lower share"]
    # a checkpoint's count reopens the stream there: item 2 is the next one
    again = StreamMixSampler(_real_pr(), _counted(n=3), threshold=1.5, P=4, K=1, share=0.5, seed=3)
    st = smp.state_dict()
    st["stream_items"] = 2
    again.load_state_dict(st)
    assert again.cursor.take(1)[0][0]["index"] == 2 and again.consumed == 3
    # built for a config file, the refusal names it
    smp = StreamMixSampler(_real_pr(), _counted(n=1), threshold=1.5, P=4, K=1, share=0.5, seed=3, source="pr.yaml")
    seg = StreamSegBatches(_RealSeg(), _counted(n=1, transform=_seg_pair), batch=4, share=0.5, seed=1, source="seg.yaml")
    for draw, name in ((smp, "pr.yaml: sim.frames: "), (lambda: next(seg), "seg.yaml: data.sim.frames: ")):
        with pytest.raises(ConfigError) as e:
            draw()
        assert str(e.value).startswith(name)
