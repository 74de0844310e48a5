"""Frame sources a training config can name: the registry between trainers and the simulator.

A trainer's config names where its sim frames come from; the trainer (its CLI/train entry) asks
this module for the source and never imports the generation machinery (ray caster, renderer)
itself: :func:`open_frame_source` checks the config section and returns the source object,
whose module is imported by name only when a config asks for it.

    sim: {stream: dr-town, share: 0.5, rig: ..., seed: 3}  ->  open_frame_source(cfg["sim"], path)
                                                            ->  sim.stream.FrameStream

Registered kinds (one line to add one): ``stream`` (:class:`sim.stream.FrameStream`: frames of a
generate run made on the fly; its config is :class:`sim.stream_spec.StreamSpec`).
"""
from __future__ import annotations

import importlib
from typing import Any

from .errors import ConfigError

__all__ = ["FRAME_SOURCES", "open_frame_source", "frame_source_spec"]

# kind (the config key that names it) -> ("module:spec function", "module:source class")
FRAME_SOURCES: dict[str, tuple[str, str]] = {
    "stream": ("sim.stream_spec:stream_spec", "sim.stream:FrameStream"),
}


def _load(path: str):
    mod, _, name = path.partition(":")
    return getattr(importlib.import_module(mod), name)


def _kind(d, source: str | None, field_name: str) -> str:
    if not isinstance(d, dict):
        raise ConfigError(source, field_name, f"expected a mapping naming a frame source "
                          f"({', '.join(FRAME_SOURCES)}: ...), got {d!r}")
    kinds = [k for k in FRAME_SOURCES if k in d]
    if len(kinds) != 1:
        raise ConfigError(source, field_name, f"expected exactly one of {', '.join(FRAME_SOURCES)}, "
                          f"got {', '.join(kinds) or 'none'}")
    return kinds[0]


def frame_source_spec(d: dict, source: str | None = None, field_name: str = "sim"):
    """The checked spec of a config's frame-source section (nothing made yet)."""
    return _load(FRAME_SOURCES[_kind(d, source, field_name)][0])(d, source, field_name)


def open_frame_source(spec, source: str | None = None, field_name: str = "sim", transform=None) -> Any:
    """The frame source of a config section (a mapping, checked here) or of a checked spec.
    ``transform``: applied to every frame where it is made (see :class:`sim.stream.FrameStream`)."""
    if isinstance(spec, dict):
        kind = _kind(spec, source, field_name)
        spec = _load(FRAME_SOURCES[kind][0])(spec, source, field_name)
    else:
        kind = getattr(spec, "kind", None)
        if kind not in FRAME_SOURCES:
            raise ConfigError(source, field_name, f"expected a frame-source spec, got {type(spec).__name__}")
    return _load(FRAME_SOURCES[kind][1])(spec, transform=transform)
