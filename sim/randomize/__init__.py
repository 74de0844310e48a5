"""Domain randomization: samplers, declared parameters, registered randomizers and scenarios.

A :class:`~sim.randomize.scenario.Scenario` (YAML, or a built-in name such as ``dr-town``)
lists randomizers with their parameters' samplers and scopes; ``sim.generate.generate(...,
scenario=...)`` and ``generate_placerec(..., scenario=...)`` apply it. See
:mod:`sim.randomize.scenario` for the file format and :mod:`sim.randomize.base` for the seeding.
"""
from __future__ import annotations

from .base import GROUPS, RANDOMIZERS, SCOPES, Randomizer, register, stream
from .samplers import (Categorical, Constant, IntRange, LogUniform, Normal, Sampler, TruncatedNormal, Uniform,
                       sampler_from_spec)

__all__ = ["GROUPS", "RANDOMIZERS", "SCOPES", "Randomizer", "register", "stream", "Sampler", "Constant", "Uniform",
           "Normal", "TruncatedNormal", "LogUniform", "IntRange", "Categorical", "sampler_from_spec",
           "load_scenario", "list_scenarios", "textures_available"]


def textures_available() -> tuple[str, ...]:
    """The renderer's procedural texture names."""
    from ..backends.mujoco_render.textures import TEXTURE_NAMES
    return TEXTURE_NAMES


def load_scenario(spec, **kw):
    from .scenario import load_scenario as _load
    return _load(spec, **kw)


def list_scenarios() -> list[str]:
    from .scenario import list_scenarios as _list
    return _list()
