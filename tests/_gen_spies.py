"""Spies and checks on the generation path, shared by the prefetch tests (tests/test_prefetch.py,
tests/test_pose_prefetch.py, tests/test_setup_fork.py): which thread sampled each frame's pose,
which chunks were made, and frame k made alone against frame k of a whole run."""
from __future__ import annotations

import threading
from pathlib import Path
from typing import Callable


def record_sample_threads(mp, when: Callable[[], bool] = lambda: True) -> dict[int, str]:
    """Patch ``PoseSampler.sample`` (``mp``: a pytest MonkeyPatch) to note, while ``when()``,
    the name of the thread that sampled each frame; returns that {frame: thread} dict (clear it
    between runs)."""
    from sim.capture.rules import PoseSampler

    real = PoseSampler.sample
    seen: dict[int, str] = {}

    def noting(self, seed, frame=0, *a, **k):
        if when():
            seen[int(frame)] = threading.current_thread().name
        return real(self, seed, frame, *a, **k)

    mp.setattr(PoseSampler, "sample", noting)
    return seen


def record_chunks(mp) -> list[list[int]]:
    """Patch the serial runner's ``run_chunk`` to note each chunk it finished; returns that list."""
    import sim.generation.execute as E

    real = E.run_chunk
    made: list[list[int]] = []

    def chunk_made(plan, chunk, submit=None):
        out = real(plan, chunk, submit)
        made.append(list(chunk))
        return out

    mp.setattr(E, "run_chunk", chunk_made)
    return made


def check_frame_alone(plan, run: str | Path, k: int, keys: tuple[str, ...]) -> dict:
    """Make frame ``k`` of ``plan`` alone (``run_chunk(plan, [k])``, the plan closed after) and
    check it against frame ``k`` of the dataset ``run``: the frame records' ``keys`` and every
    file's bytes. Returns that frame's record in ``run``."""
    import json

    from sim.generate import run_chunk

    try:
        (rec, files), = run_chunk(plan, [k])
    finally:
        plan.close()
    full = [json.loads(line) for line in Path(run, "frames.jsonl").read_text().splitlines()][k]
    for key in keys:
        assert rec[key] == full[key], key
    for name, data in files.items():
        assert Path(run, f"frames/{k:06d}", name).read_bytes() == data, name
    return full
