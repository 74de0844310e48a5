"""The dataset index's building blocks: format constants, deterministic JSON, hashes, record checks.

What :mod:`sim.io.dataset_writer` writes and :mod:`sim.io.dataset_reader` /
:mod:`sim.io.dataset_verify` read back: ``dataset.json`` and ``frames.jsonl`` are deterministic
JSON (sorted keys, shortest float repr), so the same seed and config give byte-identical files.
The layout is described in :mod:`sim.io.dataset`.
"""
from __future__ import annotations

import builtins
import hashlib
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "simgen-dataset"
FORMAT_VERSION = 1
FRAME_DIGITS = 6


def plain(obj: Any) -> Any:
    """``obj`` with numpy scalars/arrays, tuples and paths turned into JSON types."""
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return plain(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        if not math.isfinite(x):
            raise ValueError(f"cannot write a non-finite number ({x!r}) to the dataset index")
        return 0.0 if x == 0.0 else x
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    return obj


def jsonl_line(obj: Any) -> bytes:
    """One compact, deterministic JSON line (sorted keys, shortest float repr, trailing newline)."""
    return (json.dumps(plain(obj), sort_keys=True, separators=(",", ":"), ensure_ascii=False,
                       allow_nan=False) + "\n").encode("utf-8")


def _read_json_dict(path: Path) -> dict:
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError):
        return {}
    return d if isinstance(d, dict) else {}


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    """The sha256 hex digest of the file at ``path``, read in ``chunk``-byte blocks."""
    h = hashlib.sha256()
    with builtins.open(path, "rb") as f:
        while True:
            b = f.read(chunk)
            if not b:
                break
            h.update(b)
    return h.hexdigest()


_sha256_file = sha256_file  # the name sim.io.dataset and its writer / verifier import


def frame_id(index: int) -> str:
    return f"{int(index):0{FRAME_DIGITS}d}"



def _record_problem(r: Any) -> str | None:
    """What is wrong with a frames.jsonl record (None: it has what the reader needs)."""
    if not isinstance(r, dict):
        return f"expected a JSON object (a frame record), got {type(r).__name__}"
    for k, typ in (("frame", int), ("id", str), ("pose", list), ("sensors", dict), ("files", dict)):
        if not isinstance(r.get(k), typ) or isinstance(r.get(k), bool):
            return f"frame record field '{k}' is missing or not a{'n' if typ is int else ''} {typ.__name__}"
    return None
