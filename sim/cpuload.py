"""How many CPUs *other* processes keep busy: the input of the set-up policy
(:func:`sim.backends.concurrent_setup`).

The 1-minute load average counts this process too, and lags by about a minute: right after one
run, a second run in the same process (a demo generating two datasets, a benchmark alternating two
configurations) saw its own first run's load and turned its set-up threads off on an otherwise
idle machine. On Linux the busy time of all CPUs (``/proc/stat``) less this process's own CPU time
(``/proc/self/stat``: its threads, and the children it waited for) over the window since the
previous reading measures the others directly; elsewhere the load average less one (this process)
stands in.
"""
from __future__ import annotations

import os
import threading
import time

MIN_WINDOW_S = 0.1   # shorter windows reuse the last rate (ticks are 10 ms apart per CPU)
MAX_WINDOW_S = 60.0  # older readings are stale: measure afresh over PROBE_S
PROBE_S = 0.1

_lock = threading.Lock()
_last: dict = {}  # "sample": (monotonic s, all CPUs' busy ticks, own ticks); "rate": (monotonic s, CPUs)


def _ticks() -> tuple[int, int]:
    """(busy clock ticks of all CPUs since boot, this process's user + system ticks incl. waited-for
    children)."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:9]]  # user nice system idle iowait irq softirq steal
    with open("/proc/self/stat") as f:
        s = f.read()
    fields = s[s.rindex(")") + 2:].split()
    return sum(v) - v[3] - v[4], sum(int(x) for x in fields[11:15])  # utime stime cutime cstime


def _loadavg_others() -> float:
    try:
        return max(0.0, os.getloadavg()[0] - 1.0)
    except (OSError, AttributeError):  # pragma: no cover  (no load average on this platform)
        return 0.0


def other_load() -> float:
    """CPUs (0..CPU count) that other processes kept busy over the window since the previous call
    (or this module's import, with :mod:`sim`); a window under :data:`MIN_WINDOW_S` reuses the last
    figure (or, with none yet, waits for the rest of that window: the first decision of a command
    comes ~0.2 s after the import), one over :data:`MAX_WINDOW_S` is measured afresh over
    :data:`PROBE_S` (a short sleep). Without ``/proc``: the 1-minute load average less one."""
    try:
        hz = os.sysconf("SC_CLK_TCK")
        with _lock:
            now = time.monotonic()
            busy, own = _ticks()
            prev = _last.get("sample")
            if prev is None or now - prev[0] > MAX_WINDOW_S:
                time.sleep(PROBE_S)
                prev = (now, busy, own)
                now = time.monotonic()
                busy, own = _ticks()
            elif now - prev[0] < MIN_WINDOW_S:
                rate = _last.get("rate")
                if rate is not None and now - rate[0] <= MAX_WINDOW_S:
                    return rate[1]
                time.sleep(MIN_WINDOW_S - (now - prev[0]))  # no figure yet: wait for a window worth measuring
                now = time.monotonic()
                busy, own = _ticks()
            dt = now - prev[0]
            if dt <= 0:
                return _loadavg_others()
            others = max(0.0, ((busy - prev[1]) - (own - prev[2])) / hz / dt)
            _last["sample"] = (now, busy, own)
            _last["rate"] = (now, others)
            return others
    except (OSError, ValueError, IndexError):
        return _loadavg_others()


def _start() -> None:
    try:
        busy, own = _ticks()
    except (OSError, ValueError, IndexError):
        return
    _last["sample"] = (time.monotonic(), busy, own)


_start()
