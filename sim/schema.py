"""Declared config schemas and the one validator every loader applies (numpy-free, no imports).

A schema is a tree of small specs: :class:`Num`, :class:`Int`, :class:`Str`, :class:`Bool`,
:class:`Seq`, :class:`Map`, :class:`OneOf`, :class:`Null` and :class:`AnyValue`. :func:`check`
walks a loaded YAML value against one and raises :class:`~sim.errors.ConfigError` on the first
field that does not fit, naming the file, the field path (``scatter[0].min_spacing``) and what
was expected::

    park.yaml: scatter[0].z: expected a finite number, got 'high'

Numbers are finite unless a spec says otherwise, booleans are never numbers, and every
mapping with declared fields refuses unknown keys. The schemas themselves live next to their
loaders (:mod:`sim.schemas` for scene, sensor, rig and capture-rules files; the trainers'
dataclasses for their configs, through :func:`from_dataclass`).
"""
from __future__ import annotations

import math
import typing
from dataclasses import dataclass, field

from .errors import ConfigError

__all__ = ["Spec", "Num", "Int", "Str", "Bool", "Seq", "Map", "OneOf", "Null", "AnyValue", "Nullable",
           "check", "show", "from_dataclass", "MAX_COORD"]

MAX_COORD = 1.0e6  # metres: the largest world coordinate a scene or pose may use (float32 keeps ~6 cm there)


def show(v) -> str:
    """A short repr of a value for messages."""
    if isinstance(v, dict):
        return "a mapping" if v else "an empty mapping"
    if isinstance(v, (list, tuple)):
        if len(v) > 6:
            return f"a list of {len(v)} items"
        return "[" + ", ".join(show(x) for x in v) + "]"
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float) and not math.isfinite(v):
        return {math.inf: ".inf", -math.inf: "-.inf"}.get(v, ".nan")
    r = repr(v)
    return r if len(r) <= 60 else r[:57] + "..."


def _fmt(x: float) -> str:
    if isinstance(x, int) and not isinstance(x, bool):
        return str(x)  # an integer bound as written (2**32 - 1, not 4.29497e+09)
    return f"{x:g}"


class Spec:
    """Base spec: ``describe()`` is the 'expected ...' text, ``validate`` raises on a bad value."""

    def describe(self) -> str:
        raise NotImplementedError

    def ok(self, v) -> bool:
        raise NotImplementedError

    def validate(self, v, src, path) -> None:
        if not self.ok(v):
            _fail(src, path, self.describe(), v)


def _fail(src, path, expected: str, v) -> None:
    hint = ""
    if isinstance(v, str):
        try:
            float(v)
            hint = (" (a string: YAML reads an exponent without a dot and a sign, like 1e-4 or 1.0e300, as text; "
                    "write 1.0e-4 or 1.0e+300)") if "e" in v.lower() else " (a string)"
        except ValueError:
            pass
    raise ConfigError(src, path or None, f"expected {expected}, got {show(v)}{hint}")


@dataclass
class Num(Spec):
    """A real number in [lo, hi] (``lo_open``/``hi_open``: exclusive), finite unless ``finite=False``."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    finite: bool = True
    what: str = "a finite number"

    def describe(self) -> str:
        rng = ""
        if self.lo is not None and self.hi is not None:
            rng = f" in {'(' if self.lo_open else '['}{_fmt(self.lo)}, {_fmt(self.hi)}{')' if self.hi_open else ']'}"
        elif self.lo is not None:
            rng = f" {'>' if self.lo_open else '>='} {_fmt(self.lo)}"
        elif self.hi is not None:
            rng = f" {'<' if self.hi_open else '<='} {_fmt(self.hi)}"
        return self.what + rng

    def ok(self, v) -> bool:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            return False
        if self.finite and isinstance(v, float) and not math.isfinite(v):
            return False
        if isinstance(v, float) and math.isnan(v):
            return False
        if self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo):
            return False
        if self.hi is not None and (v >= self.hi if self.hi_open else v > self.hi):
            return False
        return True


@dataclass
class Int(Num):
    """An integer (not a bool, not 2.0) in [lo, hi]."""

    what: str = "an integer"

    def ok(self, v) -> bool:
        return isinstance(v, int) and not isinstance(v, bool) and super().ok(v)


@dataclass
class Str(Spec):
    choices: tuple | None = None
    nonempty: bool = False

    def describe(self) -> str:
        if self.choices:
            return "one of " + ", ".join(map(str, self.choices))
        return "a non-empty string" if self.nonempty else "a string"

    def ok(self, v) -> bool:
        if not isinstance(v, str):
            return False
        return (not self.choices or v in self.choices) and (not self.nonempty or bool(v))


@dataclass
class Bool(Spec):
    def describe(self) -> str:
        return "true or false"

    def ok(self, v) -> bool:
        return isinstance(v, bool)


@dataclass
class Null(Spec):
    def describe(self) -> str:
        return "null"

    def ok(self, v) -> bool:
        return v is None


@dataclass
class AnyValue(Spec):
    """Anything (a field another loader checks in full, e.g. a sub-file's content)."""

    def describe(self) -> str:
        return "a value"

    def ok(self, v) -> bool:
        return True


@dataclass
class Seq(Spec):
    """A list of ``item``; ``length`` exact, or between ``min_len`` and ``max_len``."""

    item: Spec = field(default_factory=AnyValue)
    length: int | None = None
    min_len: int = 0
    max_len: int | None = None
    what: str | None = None

    def describe(self) -> str:
        if self.what:
            return self.what
        it = self.item.describe()
        if self.length is not None:
            return f"a list of {self.length} ({it})"
        n = f"at least {self.min_len} " if self.min_len else ""
        if self.max_len is not None:
            n = f"{self.min_len} to {self.max_len} " if self.min_len else f"at most {self.max_len} "
        return f"a list of {n}({it})"

    def ok(self, v) -> bool:
        return isinstance(v, (list, tuple))

    def validate(self, v, src, path) -> None:
        if not isinstance(v, (list, tuple)):
            _fail(src, path, self.describe(), v)
        n = len(v)
        if (self.length is not None and n != self.length) or n < self.min_len or \
                (self.max_len is not None and n > self.max_len):
            raise ConfigError(src, path or None, f"expected {self.describe()}, got {n} item{'s' if n != 1 else ''}")
        for k, x in enumerate(v):
            check(x, self.item, src, f"{path}[{k}]")


@dataclass
class Map(Spec):
    """A mapping. ``fields``: declared keys -> specs (unknown keys refused unless ``values`` is set);
    ``values``: the spec of every other key's value (a name -> thing mapping); ``required`` keys."""

    fields: dict = field(default_factory=dict)
    values: Spec | None = None
    required: tuple = ()
    what: str | None = None

    def describe(self) -> str:
        return self.what or "a mapping"

    def ok(self, v) -> bool:
        return isinstance(v, dict)

    def validate(self, v, src, path) -> None:
        if not isinstance(v, dict):
            _fail(src, path, self.describe(), v)
        for k in self.required:
            if k not in v:
                raise ConfigError(src, _join(path, k), "expected a value (required), got none")
        for k, x in v.items():
            sub = self.fields.get(k) if isinstance(k, str) else None
            if sub is None:
                if self.values is None:
                    known = ", ".join(sorted(self.fields))
                    raise ConfigError(src, _join(path, k),
                                      f"expected one of the fields {known}, got an unknown field '{k}'")
                if not isinstance(k, (str, int)) or isinstance(k, bool):
                    raise ConfigError(src, _join(path, k), f"expected a name as key, got {show(k)}")
                sub = self.values
            check(x, sub, src, _join(path, k))


@dataclass
class OneOf(Spec):
    """The first alternative whose type fits decides (so its own, precise message is reported)."""

    options: tuple = ()
    what: str | None = None

    def describe(self) -> str:
        return self.what or " or ".join(o.describe() for o in self.options)

    def ok(self, v) -> bool:
        return any(o.ok(v) for o in self.options)

    def validate(self, v, src, path) -> None:
        for o in self.options:
            if _shape_fits(o, v):
                try:
                    check(v, o, src, path)
                    return
                except ConfigError:
                    if len([p for p in self.options if _shape_fits(p, v)]) == 1:
                        raise
        _fail(src, path, self.describe(), v)


def _shape_fits(spec: Spec, v) -> bool:
    if isinstance(spec, (Seq,)):
        return isinstance(v, (list, tuple))
    if isinstance(spec, Map):
        return isinstance(v, dict)
    if isinstance(spec, Int):
        return isinstance(v, int) and not isinstance(v, bool)
    if isinstance(spec, Num):
        return isinstance(v, (int, float)) and not isinstance(v, bool)
    if isinstance(spec, OneOf):
        return any(_shape_fits(o, v) for o in spec.options)
    return spec.ok(v)


def Nullable(spec: Spec) -> OneOf:
    return OneOf((Null(), spec), what=f"{spec.describe()} or null")


def _join(path: str, k) -> str:
    return f"{path}.{k}" if path else str(k)


def check(value, spec: Spec, source: str | None = None, path: str = ""):
    """Validate ``value`` against ``spec``; returns ``value`` unchanged (raises :class:`ConfigError`)."""
    spec.validate(value, source, path)
    return value


# -- dataclass configs -------------------------------------------------------------------------
def from_dataclass(cls, overrides: dict | None = None) -> Map:
    """The :class:`Map` spec of a config dataclass from its type hints (``float`` -> finite
    :class:`Num`, ``int`` -> :class:`Int`, ``X | None`` -> nullable, ``list[X]`` -> :class:`Seq`);
    ``overrides`` replace the spec of named fields (ranges, choices)."""
    import dataclasses

    hints = typing.get_type_hints(cls)
    out = {}
    for f in dataclasses.fields(cls):
        if f.name == "source":
            continue
        out[f.name] = (overrides or {}).get(f.name) or _from_hint(hints[f.name])
    return Map(out)


def _from_hint(tp) -> Spec:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        rest = [a for a in args if a is not type(None)]
        inner = _from_hint(rest[0]) if len(rest) == 1 else AnyValue()
        return Nullable(inner) if type(None) in args else inner
    if origin is list or tp is list:
        return Seq(_from_hint(args[0]) if args else AnyValue())
    if tp is float:
        return Num()
    if tp is int:
        return Int()
    if tp is bool:
        return Bool()
    if tp is str:
        return Str()
    return AnyValue()
