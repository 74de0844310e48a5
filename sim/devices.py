"""Compute-device names for the trainers: ``auto``, ``cpu``, ``cuda`` or ``cuda:N``.

:func:`check_device` validates a name against the devices this machine has (torch is imported
only to count CUDA devices, and only when a CUDA device is asked for or a name is wrong).
"""
from __future__ import annotations

import re

from .errors import ConfigError

__all__ = ["check_device", "available_devices"]

_SYNTAX = re.compile(r"^(auto|cpu|cuda(:\d+)?)$")


def available_devices() -> list[str]:
    """``cpu`` plus ``cuda:0 .. cuda:N-1`` for the CUDA devices torch sees (none without torch)."""
    try:
        import torch
        n = torch.cuda.device_count() if torch.cuda.is_available() else 0
    except (ImportError, RuntimeError):
        n = 0
    return ["cpu"] + [f"cuda:{i}" for i in range(n)]


def check_device(name, field: str = "--device", source: str | None = None) -> str:
    """``name`` if it names a device of this machine (``auto``: always), else a :class:`ConfigError`
    that lists the devices here."""
    if name is None or name == "auto":
        return "auto"
    ok_syntax = isinstance(name, str) and bool(_SYNTAX.match(name))
    if ok_syntax and name == "cpu":
        return name
    have = available_devices()
    if ok_syntax:
        if name == "cuda" and len(have) > 1:
            return name
        if name in have:
            return name
    raise ConfigError(source, field, f"expected auto or a device of this machine ({', '.join(have)}"
                      f"{'' if len(have) > 1 else '; no CUDA device is visible'}), got {name!r}")
