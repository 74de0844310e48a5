"""Test helpers for multi-process tests: a free TCP port and two spawned ranks."""
from __future__ import annotations

import socket


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (for MASTER_PORT)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def spawn_two(target, n_results: int, timeout: float) -> list:
    """Run ``target(rank, 2, port, queue)`` in 2 spawned processes; the first ``n_results`` items
    they put on the queue."""
    import torch.multiprocessing as mp

    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    port = free_port()
    ps = [ctx.Process(target=target, args=(r, 2, port, q)) for r in range(2)]
    for p in ps:
        p.start()
    got = [q.get(timeout=timeout) for _ in range(n_results)]
    for p in ps:
        p.join(60)
    return got
