"""Samplers: the distributions a randomizer parameter is drawn from (numpy only).

Every sampler has ``draw(rng, n) -> (n,) array`` (``rng`` a :class:`numpy.random.Generator`; no
global state), ``support() -> (lo, hi)`` (for numeric samplers; used to check a parameter's
range where the scenario is loaded), ``to_json()`` and a short ``describe()``.

In scenario YAML a sampler is written as

- a plain value (number, string, list): :class:`Constant`;
- ``{uniform: [min, max]}``, ``{log_uniform: [min, max]}`` (both > 0),
  ``{int_range: [min, max]}`` (inclusive), ``{normal: [mean, std]}``,
  ``{truncated_normal: [mean, std, min, max]}``, ``{constant: value}``;
- ``{categorical: [v1, v2, ...], weights: [w1, w2, ...]}`` (weights optional, >= 0 with a
  positive sum; the values may be numbers, strings -- prefab, material, texture or mesh names --
  or lists).

Bad samplers (min > max, std < 0, weights that do not sum to a positive number, ...) raise
:class:`~sim.errors.ConfigError` naming the file and field.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any

import numpy as np

from ..errors import ConfigError

__all__ = ["Sampler", "Constant", "Uniform", "Normal", "TruncatedNormal", "LogUniform", "IntRange",
           "Categorical", "sampler_from_spec", "SAMPLER_KINDS"]


def _num(v, source, field, what="a finite number") -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
        raise ConfigError(source, field, f"expected {what}, got {v!r}")
    return float(v)


class Sampler:
    """Base class: ``draw(rng, n)`` returns an (n,) array (object dtype for non-numeric values)."""

    kind = "sampler"
    numeric = True

    def draw(self, rng: np.random.Generator, n: int = 1) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def sample(self, rng: np.random.Generator) -> Any:
        """One plain Python value (float, int, str, list)."""
        v = self.draw(rng, 1)[0]
        return v.item() if isinstance(v, np.generic) else v

    def support(self) -> tuple[float, float]:
        return (-math.inf, math.inf)

    def values(self) -> list | None:
        """The possible values of a discrete sampler (None for continuous ones)."""
        return None

    def to_json(self) -> dict:  # pragma: no cover - abstract
        raise NotImplementedError

    def describe(self) -> str:
        d = self.to_json()
        k = next(iter(d))
        return f"{k}({d[k]})" if len(d) == 1 else f"{k}({d[k]}, weights={d.get('weights')})"


@dataclass(frozen=True)
class Constant(Sampler):
    value: Any
    kind = "constant"

    @property
    def numeric(self) -> bool:  # type: ignore[override]
        return isinstance(self.value, (int, float)) and not isinstance(self.value, bool)

    def draw(self, rng, n=1):
        if self.numeric:
            return np.full(n, self.value, dtype=np.float64 if isinstance(self.value, float) else np.int64)
        out = np.empty(n, dtype=object)
        for i in range(n):
            out[i] = self.value
        return out

    def support(self):
        return (float(self.value), float(self.value)) if self.numeric else (-math.inf, math.inf)

    def values(self):
        return [self.value]

    def to_json(self):
        return {"constant": self.value}


@dataclass(frozen=True)
class Uniform(Sampler):
    min: float
    max: float
    kind = "uniform"

    def draw(self, rng, n=1):
        return rng.uniform(self.min, self.max, n)

    def support(self):
        return (self.min, self.max)

    def to_json(self):
        return {"uniform": [self.min, self.max]}


@dataclass(frozen=True)
class LogUniform(Sampler):
    """``exp(uniform(log min, log max))`` (scipy's ``loguniform``); min > 0."""

    min: float
    max: float
    kind = "log_uniform"

    def draw(self, rng, n=1):
        return np.exp(rng.uniform(math.log(self.min), math.log(self.max), n))

    def support(self):
        return (self.min, self.max)

    def to_json(self):
        return {"log_uniform": [self.min, self.max]}


@dataclass(frozen=True)
class Normal(Sampler):
    mean: float
    std: float
    kind = "normal"

    def draw(self, rng, n=1):
        return rng.normal(self.mean, self.std, n)

    def support(self):
        return (-math.inf, math.inf) if self.std > 0 else (self.mean, self.mean)

    def to_json(self):
        return {"normal": [self.mean, self.std]}


@dataclass(frozen=True)
class TruncatedNormal(Sampler):
    """A normal restricted to [min, max] (scipy's ``truncnorm``), drawn by inverting the CDF
    (the standard library's ``NormalDist.inv_cdf``: no scipy import, whose ~0.2-0.4 CPU s a
    randomized run would pay once; an interval above the mean is drawn as the mirror of the one
    below it, where the CDF keeps its precision)."""

    mean: float
    std: float
    min: float
    max: float
    kind = "truncated_normal"

    def draw(self, rng, n=1):
        if self.std == 0:
            return np.full(n, min(max(self.mean, self.min), self.max))
        a, b = (self.min - self.mean) / self.std, (self.max - self.mean) / self.std
        flip = a > 0
        if flip:
            a, b = -b, -a
        pa, pb = _ndtr(a), _ndtr(b)
        u = rng.uniform(0.0, 1.0, n)
        z = _ndtri_many(pa + u * (pb - pa))
        x = self.mean + self.std * (-z if flip else z)
        return np.clip(x, self.min, self.max)

    def support(self):
        return (self.min, self.max)

    def to_json(self):
        return {"truncated_normal": [self.mean, self.std, self.min, self.max]}


def _ndtr(x: float) -> float:
    """The standard normal CDF (by ``erfc``: accurate far into the lower tail)."""
    return 0.5 * math.erfc(-x / math.sqrt(2.0))


_STD_NORMAL = NormalDist()


def _ndtri(p: float) -> float:
    """The standard normal quantile; -inf / inf at p <= 0 / p >= 1 (as scipy's ``ndtri``)."""
    if p <= 0.0:
        return -math.inf
    if p >= 1.0:
        return math.inf
    return _STD_NORMAL.inv_cdf(p)


try:  # the function NormalDist.inv_cdf returns (C where CPython has its accelerator)
    from statistics import _normal_dist_inv_cdf as _INV_CDF
except ImportError:  # pragma: no cover (another Python: the method, element by element)
    _INV_CDF = None


def _ndtri_many(p: np.ndarray) -> np.ndarray:
    """:func:`_ndtri` of every element of a float64 array: the same values, without the method's
    per-call checks (~2x faster for the 1,000 instance factors a frame draws)."""
    p = np.asarray(p, np.float64)
    if _INV_CDF is None:
        return np.array([_ndtri(x) for x in p.tolist()], float)
    out = np.where(p <= 0.0, -math.inf, math.inf)
    inside = ~((p <= 0.0) | (p >= 1.0))
    mu, sigma = _STD_NORMAL._mu, _STD_NORMAL._sigma
    out[inside] = [_INV_CDF(x, mu, sigma) for x in p[inside].tolist()]
    return out


@dataclass(frozen=True)
class IntRange(Sampler):
    """Integers min..max inclusive, equally likely."""

    min: int
    max: int
    kind = "int_range"

    def draw(self, rng, n=1):
        return rng.integers(self.min, self.max + 1, n)

    def support(self):
        return (float(self.min), float(self.max))

    def values(self):
        return list(range(self.min, self.max + 1))

    def to_json(self):
        return {"int_range": [self.min, self.max]}


@dataclass(frozen=True)
class Categorical(Sampler):
    """One of ``choices`` with probabilities proportional to ``weights``."""

    choices: tuple
    weights: tuple
    kind = "categorical"

    @property
    def numeric(self) -> bool:  # type: ignore[override]
        return all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in self.choices)

    @property
    def probs(self) -> np.ndarray:
        w = np.asarray(self.weights, float)
        return w / w.sum()

    def draw(self, rng, n=1):
        k = rng.choice(len(self.choices), size=n, p=self.probs)
        if self.numeric:
            return np.asarray(self.choices, float)[k]
        out = np.empty(n, dtype=object)
        for i, j in enumerate(k):
            out[i] = self.choices[int(j)]
        return out

    def support(self):
        if self.numeric:
            return (float(min(self.choices)), float(max(self.choices)))
        return (-math.inf, math.inf)

    def values(self):
        return list(self.choices)

    def to_json(self):
        return {"categorical": list(self.choices), "weights": list(self.weights)}


def _pair(v, source, field, n=2) -> list[float]:
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise ConfigError(source, field, f"expected a list of {n} numbers, got {v!r}")
    return [_num(x, source, f"{field}[{i}]") for i, x in enumerate(v)]


def _ordered(lo, hi, source, field):
    if lo > hi:
        raise ConfigError(source, field, f"expected min <= max, got min {lo} > max {hi}")


def _uniform(v, s, f):
    lo, hi = _pair(v, s, f)
    _ordered(lo, hi, s, f)
    return Uniform(lo, hi)


def _log_uniform(v, s, f):
    lo, hi = _pair(v, s, f)
    _ordered(lo, hi, s, f)
    if lo <= 0:
        raise ConfigError(s, f, f"expected min > 0 for a log-uniform sampler, got {lo}")
    return LogUniform(lo, hi)


def _normal(v, s, f):
    m, sd = _pair(v, s, f)
    if sd < 0:
        raise ConfigError(s, f, f"expected std >= 0, got {sd}")
    return Normal(m, sd)


def _truncnorm(v, s, f):
    m, sd, lo, hi = _pair(v, s, f, 4)
    if sd < 0:
        raise ConfigError(s, f, f"expected std >= 0, got {sd}")
    _ordered(lo, hi, s, f)
    return TruncatedNormal(m, sd, lo, hi)


def _int_range(v, s, f):
    if (not isinstance(v, (list, tuple)) or len(v) != 2
            or not all(isinstance(x, (int, np.integer)) and not isinstance(x, bool) for x in v)):
        raise ConfigError(s, f, f"expected [min, max] integers, got {v!r}")
    _ordered(v[0], v[1], s, f)
    return IntRange(int(v[0]), int(v[1]))


SAMPLER_KINDS = {"uniform": _uniform, "log_uniform": _log_uniform, "normal": _normal,
                 "truncated_normal": _truncnorm, "int_range": _int_range}


def sampler_from_spec(spec: Any, source: str | None = None, field: str | None = None) -> Sampler:
    """A sampler from its YAML form (see the module docstring); a :class:`Sampler` passes through."""
    if isinstance(spec, Sampler):
        return spec
    if isinstance(spec, dict):
        if "categorical" in spec:
            extra = set(spec) - {"categorical", "weights"}
            if extra:
                raise ConfigError(source, f"{field}.{sorted(extra)[0]}", "unknown key (a categorical sampler has "
                                  "'categorical' and optional 'weights')")
            ch = spec["categorical"]
            if not isinstance(ch, (list, tuple)) or not ch:
                raise ConfigError(source, f"{field}.categorical", f"expected a non-empty list of values, got {ch!r}")
            w = spec.get("weights")
            if w is None:
                w = [1.0] * len(ch)
            if not isinstance(w, (list, tuple)) or len(w) != len(ch):
                raise ConfigError(source, f"{field}.weights", f"expected {len(ch)} weights (one per value), got {w!r}")
            w = [_num(x, source, f"{field}.weights[{i}]") for i, x in enumerate(w)]
            if any(x < 0 for x in w) or not sum(w) > 0:
                raise ConfigError(source, f"{field}.weights", f"expected weights >= 0 with a positive sum, got {w}")
            return Categorical(tuple(tuple(c) if isinstance(c, list) else c for c in ch), tuple(w))
        if len(spec) == 1:
            (k, v), = spec.items()
            if k == "constant":
                return Constant(v)
            if k in SAMPLER_KINDS:
                return SAMPLER_KINDS[k](v, source, f"{field}.{k}")
        keys = ", ".join(["constant", "categorical", *SAMPLER_KINDS])
        raise ConfigError(source, field, f"expected a value or a sampler ({keys}), got {spec!r}")
    if isinstance(spec, float) and not math.isfinite(spec):
        raise ConfigError(source, field, f"expected a finite number, got {spec!r}")
    return Constant(tuple(spec) if isinstance(spec, list) else spec)
