"""Declared randomizer parameters: a name, a type, a range and a default sampler.

A :class:`Param` checks the sampler a scenario gives it where the scenario is loaded: a numeric
parameter's sampler must stay inside ``[lo, hi]`` (its whole support: an unbounded ``normal`` for
a bounded parameter is refused, ``truncated_normal`` is the bounded one), an integer parameter
needs an integer sampler, a choice parameter's values must be among ``choices``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ..errors import ConfigError
from .samplers import Categorical, Constant, IntRange, Sampler, sampler_from_spec

__all__ = ["Param"]


@dataclass(frozen=True)
class Param:
    """kind: ``float``, ``int``, ``str`` (a name: prefab, material, texture, time of day ...),
    ``bool`` or ``any``; ``lo``/``hi``: the allowed numeric range (inclusive); ``choices``: the
    allowed values of a ``str`` parameter (None = any, checked by the randomizer against the
    scene); ``default``: the sampler spec used when the scenario does not set the parameter;
    ``unit``/``doc``: for ``simgen scenario show``; ``each``: drawn once per object (tree, material,
    instance) inside the randomizer, so not part of the once-per-draw values."""

    name: str
    kind: str = "float"
    default: Any = 0.0
    lo: float = -math.inf
    hi: float = math.inf
    choices: tuple | None = None
    unit: str = ""
    doc: str = ""
    each: bool = False  # drawn per object by the randomizer (recorded in its report), not once


    def sampler(self, spec: Any = None, source: str | None = None, field: str | None = None) -> Sampler:
        """The validated sampler for ``spec`` (None = this parameter's default)."""
        s = sampler_from_spec(self.default if spec is None else spec, source, field)
        rng = f"[{self.lo:g}, {self.hi:g}]"
        if self.kind in ("float", "int"):
            if isinstance(s, (Constant, Categorical)) and not s.numeric:
                raise ConfigError(source, field, f"expected a number or a numeric sampler, got {s.to_json()}")
            if self.kind == "int" and not (isinstance(s, IntRange) or all(
                    isinstance(v, int) or (isinstance(v, float) and v.is_integer()) for v in (s.values() or [0.5]))):
                raise ConfigError(source, field, f"expected an integer or int_range sampler, got {s.to_json()}")
            lo, hi = s.support()
            if lo < self.lo or hi > self.hi:
                hint = " (use truncated_normal for a bounded normal)" if math.isinf(lo) or math.isinf(hi) else ""
                raise ConfigError(source, field, f"expected values in {rng} {self.unit}".rstrip()
                                  + f", got a sampler spanning [{lo:g}, {hi:g}]{hint}")
        elif self.kind == "bool":
            vals = s.values()
            if vals is None or not all(isinstance(v, bool) for v in vals):
                raise ConfigError(source, field, f"expected true/false or a categorical of them, got {s.to_json()}")
        elif self.kind == "str":
            vals = s.values()
            if vals is None or not all(isinstance(v, str) for v in vals):
                raise ConfigError(source, field, f"expected a name or a categorical of names, got {s.to_json()}")
            if self.choices is not None:
                bad = [v for v in vals if v not in self.choices]
                if bad:
                    raise ConfigError(source, field, f"expected one of {', '.join(map(str, self.choices))}, got {bad[0]!r}")
        return s

    def cast(self, v: Any) -> Any:
        """A drawn value as the plain Python type of this parameter."""
        if self.kind == "int":
            return int(round(float(v)))
        if self.kind == "float":
            return float(v)
        if self.kind == "bool":
            return bool(v)
        return list(v) if isinstance(v, tuple) else v
