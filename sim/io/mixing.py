"""Sim:real mixing: seeded, *nested* training/validation selections from two domains.

Pure Python + numpy (no torch, no image I/O): the items are opaque string keys (file paths,
frame ids, ``"sequence/frame"``...) tagged with a domain, so the segmentation trainer and the
place-recognition trainer use the same implementation.

How much to take (:class:`MixSpec`, one of)::

    MixSpec(real=1000, sim=500)              # counts                    -> 1000 real + 500 sim
    MixSpec(real=1000, sim_share=0.3)        # sim share of the total    -> 1000 real + 429 sim
    MixSpec(total=1000, sim_share=0.3)       # a total and its sim share -> 700 real + 300 sim
    MixSpec(real=1000, sim_per_real=0.5)     # sim images per real image -> 1000 real + 500 sim

Counts are training counts (the reference's "size of the dataset"). The validation set is
``val_fraction`` (default 0.2) *more*, drawn from each domain in the same ratio as the training
set (the reference: "20% more was used as a validation set, chosen ... in the same ratio").

Nesting: per domain the pool's keys are sorted, then permuted by a generator seeded with
``(seed, domain)``. Training takes a prefix of the permutation, validation a prefix of the
*reversed* permutation; so for one seed every larger training (validation) set contains every
smaller one, training and validation never overlap (the mix is refused if they would), and
changing the sim amount never changes which real items are chosen.

The test set is real only and is held out before anything else: either a separate pool (e.g. the
ADE20K validation split, as in the reference) or ``test_count`` real items chosen with a fixed
``test_seed`` (independent of the mix seed, so every run of a sweep is scored on the same images).
Training and validation never draw from it.

Batches (:func:`mixed_batches`): index batches of a selection's training list in which the sim
share of every prefix of the stream stays within one item of the selection's share.

A :class:`Selection` is saved with every run (:meth:`Selection.save`: ``selection.json`` plus
``train.txt`` / ``val.txt`` / ``test.txt``, one ``domain<TAB>key`` per line) so any result can be
reproduced with :meth:`Selection.load`.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Iterable, Iterator, NamedTuple, Sequence

import numpy as np

from ..errors import ConfigError
from .atomic import atomic_write_bytes, json_bytes

__all__ = ["REAL", "SIM", "Item", "MixSpec", "Selection", "select", "domain_order", "mixed_batches",
           "sim_count_for_share", "sim_count_for_per_real", "sim_in_prefix", "holdout_test"]

REAL = "real"
SIM = "sim"
SELECTION_FORMAT = "simgen-mix-selection"


class Item(NamedTuple):
    """One selectable item: its ``domain`` ("real" / "sim") and an opaque ``key``."""

    domain: str
    key: str


# ---------------------------------------------------------------------------------------------
# ratio arithmetic
# ---------------------------------------------------------------------------------------------
def _round(x: float) -> int:
    """Round half up (not banker's rounding), robust to float noise like 2.4999999999."""
    return int(math.floor(x + 0.5 + 1e-9))


def sim_count_for_share(n_real: int, share: float) -> int:
    """Sim items to add to ``n_real`` real ones so that sim is ``share`` of the total: of the two
    integers around ``n_real * share / (1 - share)``, the one whose share is nearest (ties: fewer)."""
    if not 0.0 <= share < 1.0:
        raise ConfigError(None, "sim_share", f"with a real count the sim share must be in [0, 1), got {share!r}")
    exact = n_real * share / (1.0 - share)
    lo = int(math.floor(exact + 1e-9))
    if n_real == 0 or abs(exact - lo) <= 1e-9:
        return lo if n_real else 0
    hi = lo + 1
    err = lambda n: abs(n / (n_real + n) - share) if n_real + n else abs(share)  # noqa: E731
    return hi if err(hi) < err(lo) - 1e-12 else lo


def sim_in_prefix(k: int, share: float) -> int:
    """Sim items among the first ``k`` of a stream that keeps ``share`` (cumulative rounding:
    every prefix is within one item of the share; :func:`mixed_batches`, the place-recognition
    sampler's anchors)."""
    return _round(k * share)


def sim_count_for_per_real(n_real: int, per_real: float) -> int:
    return _round(n_real * per_real)


def _count(v, name: str, source: str | None) -> int | None:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
        raise ConfigError(source, name, f"expected a non-negative integer, got {v!r}")
    return int(v)


def _num(v, name: str, source: str | None, lo: float, hi: float, hi_open: bool = False) -> float | None:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
        raise ConfigError(source, name, f"expected a number, got {v!r}")
    v = float(v)
    if v < lo or v > hi or (hi_open and v == hi):
        raise ConfigError(source, name, f"expected a number in [{lo:g}, {hi:g}{')' if hi_open else ']'}, got {v:g}")
    return v


@dataclass(frozen=True)
class MixSpec:
    """How many training items to take from each domain (see the module docstring).

    Exactly one way: ``real`` with at most one of ``sim`` / ``sim_share`` / ``sim_per_real``
    (none: no sim), or ``total`` with ``sim_share``. ``val_fraction``: validation items per
    training item, per domain. ``source``: the config file, for error messages.
    """

    real: int | None = None
    sim: int | None = None
    sim_share: float | None = None
    sim_per_real: float | None = None
    total: int | None = None
    val_fraction: float = 0.2
    source: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        src = self.source
        _count(self.real, "mix.real", src)
        _count(self.sim, "mix.sim", src)
        _count(self.total, "mix.total", src)
        _num(self.sim_share, "mix.sim_share", src, 0.0, 1.0)
        _num(self.sim_per_real, "mix.sim_per_real", src, 0.0, 1e9)
        _num(self.val_fraction, "mix.val_fraction", src, 0.0, 10.0)
        ways = [k for k in ("sim", "sim_share", "sim_per_real") if getattr(self, k) is not None]
        if len(ways) > 1:
            raise ConfigError(src, "mix." + ways[1], f"give only one of sim, sim_share, sim_per_real (got {', '.join(ways)})")
        if self.total is not None:
            if self.real is not None or self.sim_share is None or ways != ["sim_share"]:
                raise ConfigError(src, "mix.total", "total goes with sim_share only (not with real, sim or sim_per_real)")
        elif self.real is None:
            raise ConfigError(src, "mix.real", "missing: give the real count (or total with sim_share)")
        elif self.sim_share is not None and self.sim_share >= 1.0:
            raise ConfigError(src, "mix.sim_share", "a sim share of 1 needs total (not real): no real item can be 0 % of a mix")

    @classmethod
    def from_dict(cls, d: dict | None, source: str | None = None) -> "MixSpec":
        d = dict(d or {})
        keys = {"real", "sim", "sim_share", "sim_per_real", "total", "val_fraction"}
        for k in d:
            if k not in keys:
                raise ConfigError(source, "mix." + str(k), f"unknown field (expected one of: {', '.join(sorted(keys))})")
        return cls(**d, source=source)

    def to_json(self) -> dict:
        d = asdict(self)
        d.pop("source")
        return d

    def counts(self) -> tuple[int, int]:
        """(real, sim) training counts."""
        if self.total is not None:
            n_sim = _round(self.total * self.sim_share)
            return self.total - n_sim, n_sim
        n_real = int(self.real)
        if self.sim is not None:
            return n_real, int(self.sim)
        if self.sim_share is not None:
            return n_real, sim_count_for_share(n_real, self.sim_share)
        if self.sim_per_real is not None:
            return n_real, sim_count_for_per_real(n_real, self.sim_per_real)
        return n_real, 0

    def val_counts(self) -> tuple[int, int]:
        """(real, sim) validation counts: ``val_fraction`` of each training count, rounded."""
        r, s = self.counts()
        return _round(r * self.val_fraction), _round(s * self.val_fraction)


# ---------------------------------------------------------------------------------------------
# selection
# ---------------------------------------------------------------------------------------------
def _domain_salt(domain: str) -> int:
    return int.from_bytes(domain.encode("utf-8")[:8].ljust(8, b"\0"), "little") & 0xFFFFFFFF


def domain_order(keys: Iterable[str], seed: int, domain: str) -> list[str]:
    """The fixed seeded permutation of one domain's pool (keys sorted first, so the order the
    keys were listed in does not matter)."""
    ks = sorted(set(str(k) for k in keys))
    rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, _domain_salt(domain), 0x6D6978]))
    return [ks[i] for i in rng.permutation(len(ks))]


def holdout_test(real_keys: Iterable[str], test_count: int, test_seed: int = 0) -> tuple[list[str], list[str]]:
    """(test keys, remaining keys): ``test_count`` real keys held out with ``test_seed``."""
    order = domain_order(real_keys, test_seed, "test")
    if test_count > len(order):
        raise ConfigError(None, "mix.test_count", f"{test_count} test items asked for, the real pool has {len(order)}")
    return sorted(order[:test_count]), sorted(order[test_count:])


@dataclass
class Selection:
    """What one run trains, validates and tests on (lists of :class:`Item`)."""

    train: list[Item]
    val: list[Item]
    test: list[Item]
    seed: int
    spec: dict
    pools: dict = field(default_factory=dict)  # domain -> pool size

    def keys(self, split: str, domain: str | None = None) -> list[str]:
        return [it.key for it in getattr(self, split) if domain is None or it.domain == domain]

    def count(self, split: str, domain: str) -> int:
        return sum(1 for it in getattr(self, split) if it.domain == domain)

    @property
    def sim_share(self) -> float:
        return self.count("train", SIM) / len(self.train) if self.train else 0.0

    def to_json(self) -> dict:
        return {"format": SELECTION_FORMAT, "version": 1, "seed": int(self.seed), "spec": self.spec,
                "pools": self.pools,
                "counts": {s: {d: self.count(s, d) for d in (REAL, SIM)} for s in ("train", "val", "test")},
                **{s: [[it.domain, it.key] for it in getattr(self, s)] for s in ("train", "val", "test")}}

    def save(self, folder: str | os.PathLike) -> Path:
        """``selection.json`` and ``train.txt``/``val.txt``/``test.txt`` in ``folder`` (atomic)."""
        folder = Path(folder)
        for s in ("train", "val", "test"):
            atomic_write_bytes(folder / f"{s}.txt",
                               "".join(f"{it.domain}\t{it.key}\n" for it in getattr(self, s)).encode("utf-8"))
        return atomic_write_bytes(folder / "selection.json", json_bytes(self.to_json()))

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Selection":
        p = Path(path)
        if p.is_dir():
            p = p / "selection.json"
        try:
            d = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            raise ConfigError(str(p), None, f"unreadable selection file ({e})") from None
        if d.get("format") != SELECTION_FORMAT:
            raise ConfigError(str(p), "format", f"expected {SELECTION_FORMAT!r}, got {d.get('format')!r}")
        return cls(*([Item(*x) for x in d[s]] for s in ("train", "val", "test")), seed=d["seed"], spec=d["spec"],
                   pools=d.get("pools", {}))


def select(spec: MixSpec, real: Sequence[str], sim: Sequence[str] = (), *, seed: int,
           test: Sequence[str] | None = None, test_count: int | None = None, test_seed: int = 0,
           check_disjoint: bool = True) -> Selection:
    """Draw a :class:`Selection` (see the module docstring).

    real, sim: the pools' keys. test: a separate real test pool (all of it is the test set), or
    ``test_count`` real keys held out from ``real`` with ``test_seed`` (both: error; neither: no test
    set). ``check_disjoint``: refuse a separate test pool sharing keys with ``real`` (turn off when
    the keys of the two pools are relative to different folders). Raises
    :class:`~sim.errors.ConfigError` when a pool is too small.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ConfigError(spec.source, "seed", f"expected an integer, got {seed!r}")
    real = sorted(set(map(str, real)))
    sim = sorted(set(map(str, sim)))
    if test is not None and test_count is not None:
        raise ConfigError(spec.source, "mix.test_count", "give a separate test set or test_count, not both")
    if test is not None:
        test_keys = sorted(set(map(str, test)))
        clash = set(test_keys) & set(real) if check_disjoint else set()
        if clash:
            raise ConfigError(spec.source, "test", f"{len(clash)} test item(s) are also in the real training pool "
                              f"(e.g. {sorted(clash)[0]}); the test set must be disjoint from training data")
    elif test_count:
        test_keys, real = holdout_test(real, int(test_count), test_seed)
    else:
        test_keys = []
    n_real, n_sim = spec.counts()
    v_real, v_sim = spec.val_counts()
    picked = {}
    for dom, pool, n, v in ((REAL, real, n_real, v_real), (SIM, sim, n_sim, v_sim)):
        if n + v > len(pool):
            what = "real (after the test hold-out)" if dom == REAL and test_count else dom
            raise ConfigError(spec.source, f"mix.{dom}", f"{n} training + {v} validation {dom} items asked for, "
                              f"the {what} pool has {len(pool)}")
        order = domain_order(pool, seed, dom)
        picked[dom] = (order[:n], order[::-1][:v])
    train = [Item(REAL, k) for k in picked[REAL][0]] + [Item(SIM, k) for k in picked[SIM][0]]
    val = [Item(REAL, k) for k in picked[REAL][1]] + [Item(SIM, k) for k in picked[SIM][1]]
    return Selection(train, val, [Item(REAL, k) for k in test_keys], int(seed),
                     {**spec.to_json(), "test_count": test_count, "test_seed": test_seed,
                      "separate_test": test is not None},
                     {REAL: len(real), SIM: len(sim), "test": len(test_keys)})


# ---------------------------------------------------------------------------------------------
# ratio-respecting batches
# ---------------------------------------------------------------------------------------------
def mixed_batches(items: Sequence[Item], batch_size: int, *, seed: int, epoch: int = 0,
                  drop_last: bool = True) -> Iterator[list[int]]:
    """One epoch of index batches into ``items`` whose sim share follows the items' share.

    Each domain's indices are shuffled with a generator seeded by ``(seed, epoch)``; then the
    stream interleaves them so that after any ``k`` items, ``round(k * share)`` are sim (the
    share of every batch is within one item of the overall share). ``drop_last`` drops a final
    short batch.
    """
    if isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer)) or batch_size < 1:
        raise ConfigError(None, "batch", f"expected a positive integer, got {batch_size!r}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(epoch), 0x626174]))
    sim_idx = [i for i, it in enumerate(items) if it.domain == SIM]
    real_idx = [i for i, it in enumerate(items) if it.domain != SIM]
    sim_idx = [sim_idx[j] for j in rng.permutation(len(sim_idx))]
    real_idx = [real_idx[j] for j in rng.permutation(len(real_idx))]
    n = len(items)
    share = len(sim_idx) / n if n else 0.0
    stream, si, ri = [], 0, 0
    for k in range(1, n + 1):
        if si < sim_in_prefix(k, share):
            stream.append(sim_idx[si])
            si += 1
        else:
            stream.append(real_idx[ri])
            ri += 1
    for b in range(0, n, batch_size):
        chunk = stream[b:b + batch_size]
        if len(chunk) < batch_size and drop_last:
            break
        yield chunk
