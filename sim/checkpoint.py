"""Loading a trainer's checkpoint (both trainers): a damaged or foreign file is one line naming it."""
from __future__ import annotations

from pathlib import Path

from .errors import ConfigError


def load_checkpoint(path: str | Path, *, required: str, not_ours: str, restart: str) -> dict:
    """``torch.load`` of ``path`` (on the CPU) as a dict holding the key ``required``.

    A truncated or damaged file raises :class:`ConfigError` saying so and ``restart`` (what
    deleting it does); a readable file of another kind raises ``not_ours``."""
    import torch

    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # noqa: BLE001  (truncated or damaged: torch raises several types)
        raise ConfigError(str(path), None, f"damaged or truncated checkpoint ({type(e).__name__}: {e}); "
                          f"delete it to {restart}") from None
    if not isinstance(state, dict) or required not in state:
        raise ConfigError(str(path), None, not_ours)
    return state
