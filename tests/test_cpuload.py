"""sim.cpuload: the CPUs other processes keep busy, this process's own load left out."""
from __future__ import annotations

import subprocess
import sys
import time

import pytest

from sim import cpuload


class _Clock:
    def __init__(self):
        self.t = 1000.0

    def monotonic(self):
        return self.t

    def sleep(self, s):
        self.t += s


@pytest.fixture
def fake(monkeypatch):
    """A fake clock and tick counters: ``advance(dt, others=CPUs, own=CPUs)``."""
    import os

    clock = _Clock()
    hz = os.sysconf("SC_CLK_TCK")
    ticks = {"busy": 10_000, "own": 500}
    monkeypatch.setattr(cpuload, "time", clock)
    monkeypatch.setattr(cpuload, "_ticks", lambda: (ticks["busy"], ticks["own"]))
    monkeypatch.setattr(cpuload, "_last", {})

    def advance(dt, others=0.0, own=0.0):
        clock.t += dt
        ticks["own"] += round(own * dt * hz)
        ticks["busy"] += round((others + own) * dt * hz)
    cpuload._start()
    return advance


def test_own_load_does_not_count(fake):
    fake(5.0, others=0.0, own=1.8)  # an earlier run of this process kept ~2 CPUs busy
    assert cpuload.other_load() == pytest.approx(0.0, abs=0.01)
    fake(3.0, others=1.2, own=0.9)
    assert cpuload.other_load() == pytest.approx(1.2, abs=0.01)


def test_short_window_reuses_the_last_figure_and_a_stale_one_is_measured_afresh(fake):
    fake(2.0, others=0.7)
    assert cpuload.other_load() == pytest.approx(0.7, abs=0.01)
    fake(0.05, others=2.0)  # too short to measure: the last figure
    assert cpuload.other_load() == pytest.approx(0.7, abs=0.01)
    fake(120.0, others=1.5)  # the reading is older than a minute: a fresh PROBE_S window
    assert cpuload.other_load() == pytest.approx(0.0, abs=0.01)  # (nothing ran during the fake sleep)


def test_no_proc_falls_back_to_the_load_average_less_this_process(monkeypatch):
    import os

    def broken():
        raise OSError("no /proc")
    monkeypatch.setattr(cpuload, "_ticks", broken)
    monkeypatch.setattr(os, "getloadavg", lambda: (3.25, 1.0, 1.0))
    assert cpuload.other_load() == pytest.approx(2.25)
    monkeypatch.setattr(os, "getloadavg", lambda: (0.4, 1.0, 1.0))
    assert cpuload.other_load() == 0.0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_busy_process_beside_this_one_is_seen_and_this_one_is_not():
    cpuload.other_load()
    t = time.perf_counter()
    n = 0
    while time.perf_counter() - t < 0.4:  # this process busy: not another process's load
        n += 1
    quiet = cpuload.other_load()
    child = subprocess.Popen([sys.executable, "-c", "import time\nt = time.time()\nwhile time.time() - t < 1.5: pass"])
    try:
        time.sleep(0.8)
        busy = cpuload.other_load()  # read while the child spins (not waited for: not this process's)
    finally:
        child.kill()
        child.wait()
    assert busy >= 0.5, busy
    assert busy > quiet - 0.5, (quiet, busy)


def test_a_first_reading_too_soon_waits_for_a_window_worth_measuring(fake):
    slept = []
    real_sleep = cpuload.time.sleep

    def sleep(s):
        slept.append(s)
        real_sleep(s)
        fake(0.0, others=0.0)  # (the fake clock moved by the sleep itself)
    cpuload.time.sleep = sleep
    try:
        fake(0.05, others=1.0)
        got = cpuload.other_load()
    finally:
        cpuload.time.sleep = real_sleep
    assert slept and slept[0] == pytest.approx(cpuload.MIN_WINDOW_S - 0.05)
    assert got == pytest.approx(1.0 * 0.05 / cpuload.MIN_WINDOW_S, abs=0.02)  # the whole window's figure
