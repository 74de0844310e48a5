"""The CLI leaves a torch.distributed group cleanly: a barrier, then destroy, after a command that
succeeded on gloo; destroy alone after one that failed (a barrier could hang ranks waiting elsewhere).
A stand-in ``torch.distributed`` module records the calls (no torch, no processes)."""
from __future__ import annotations

import sys
import types

import pytest

from sim import cli


class FakeDist(types.ModuleType):
    def __init__(self, barrier_error: Exception | None = None, backend: str = "gloo", rank: int = 0):
        super().__init__("torch.distributed")
        self.rank = rank
        self.calls: list[str] = []
        self.up = True
        self.barrier_error = barrier_error
        self.backend = backend

    def get_backend(self):
        return self.backend

    def get_rank(self):
        return self.rank

    def is_available(self):
        return True

    def is_initialized(self):
        return self.up

    def barrier(self):
        self.calls.append("barrier")
        if self.barrier_error is not None:
            raise self.barrier_error

    def destroy_process_group(self):
        self.calls.append("destroy")
        self.up = False


@pytest.fixture
def fake(monkeypatch):
    def make(**kw):
        d = FakeDist(**kw)
        monkeypatch.setitem(sys.modules, "torch.distributed", d)
        return d
    return make


def test_success_waits_for_every_rank_then_destroys(fake):
    d = fake()
    cli._close_process_group(True)
    assert d.calls == ["barrier", "destroy"]
    cli._close_process_group(True)  # nothing joined any more: nothing to do
    assert d.calls == ["barrier", "destroy"]


def test_nccl_destroys_without_a_barrier(fake):
    d = fake(backend="nccl")  # (its watchdog would abort a rank waiting out rank 0's evaluation)
    cli._close_process_group(True)
    assert d.calls == ["destroy"]


def test_failure_destroys_without_a_barrier(fake):
    d = fake()
    cli._close_process_group(False)
    assert d.calls == ["destroy"]


def test_a_barrier_whose_peer_left_still_destroys(fake):
    d = fake(barrier_error=RuntimeError("Connection closed by peer"))
    cli._close_process_group(True)
    assert d.calls == ["barrier", "destroy"]


def test_main_passes_the_outcome(fake, capsys, tmp_path):
    d = fake()
    assert cli.main(["scenes"]) == 0
    assert d.calls == ["barrier", "destroy"]
    d = fake()
    assert cli.main(["generate", "--scene", "no-such-scene", "--frames", "1", "--out", str(tmp_path / "o")]) == 2
    assert "simgen: error:" in capsys.readouterr().err
    assert d.calls == ["destroy"]


def test_a_finished_rank_other_than_0_exits_without_finalization(fake, monkeypatch):
    """Rank 1 of a command that succeeded leaves through os._exit(0) after the destroy (flushed
    streams, the set-up cache's writes and the atexit handlers first); rank 0, and any rank of a
    failed command, returns normally."""
    import atexit
    import os

    ran, exits = [], []
    monkeypatch.setattr(atexit, "_run_exitfuncs", lambda: ran.append("atexit"))
    monkeypatch.setattr(os, "_exit", lambda code: exits.append(code))
    d = fake(rank=1)
    cli._close_process_group(True)
    assert d.calls == ["barrier", "destroy"] and ran == ["atexit"] and exits == [0]
    for rank, ok in ((0, True), (1, False)):
        ran.clear(), exits.clear()
        d = fake(rank=rank)
        cli._close_process_group(ok)
        assert d.calls[-1] == "destroy" and ran == [] and exits == []
