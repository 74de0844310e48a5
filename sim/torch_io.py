"""Checkpoint bytes that depend only on their contents (torch imported on first use).

:func:`torch_bytes` is :func:`torch.save` into memory with pickle's memo off
(``Pickler.fast``): pickle refers back to an object it has already written by identity, so the
same data shared differently (an interned string in a fresh run, separate objects after a
resume) would otherwise give other bytes. Tensor storages are still written once each (torch's
persistent ids); the saved objects must hold no reference cycles. Wall-clock columns belong in
the CSV logs, not in checkpoints: :func:`untimed` drops them before saving and
:func:`with_logged` reads them back from the log when a run resumes.
"""
from __future__ import annotations

import csv
import io
import pickle
from pathlib import Path

__all__ = ["torch_bytes", "untimed", "with_logged"]


class _Pickler(pickle.Pickler):
    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.fast = True  # no memo: the bytes do not depend on object identity


class _pickle_no_memo:
    """The ``pickle_module`` torch.save is given: the standard module with :class:`_Pickler`."""

    Pickler = _Pickler
    Unpickler, load, loads, dump, dumps = pickle.Unpickler, pickle.load, pickle.loads, pickle.dump, pickle.dumps
    HIGHEST_PROTOCOL, DEFAULT_PROTOCOL = pickle.HIGHEST_PROTOCOL, pickle.DEFAULT_PROTOCOL
    __name__ = "pickle"


def torch_bytes(obj) -> bytes:
    """``obj`` as :func:`torch.save` writes it (readable by :func:`torch.load`), contents-only bytes."""
    import torch

    buf = io.BytesIO()
    torch.save(obj, buf, pickle_module=_pickle_no_memo)
    return buf.getvalue()


def untimed(rows: list[dict], keys: tuple[str, ...]) -> list[dict]:
    """``rows`` without the wall-clock ``keys`` (e.g. seconds, images/s), as stored in a checkpoint."""
    return [{k: v for k, v in r.items() if k not in keys} for r in rows]


def with_logged(rows: list[dict], log_csv: str | Path, key: str, keys: tuple[str, ...]) -> list[dict]:
    """A resumed run's ``rows`` with the wall-clock ``keys`` read back from its CSV log, matched
    on column ``key`` (blank where the log has no value)."""
    logged: dict[str, dict] = {}
    p = Path(log_csv)
    if p.is_file():
        with open(p, newline="") as f:
            logged = {r.get(key, ""): r for r in csv.DictReader(f)}
    out = []
    for r in rows:
        got = logged.get(str(r.get(key)), {})
        extra: dict = {}
        for k in keys:
            if k in r:
                continue
            try:
                extra[k] = float(got.get(k, ""))
            except (TypeError, ValueError):
                extra[k] = None
        out.append({**r, **extra})
    return out
