"""The data a segmentation run draws from: every source opened and scanned (:class:`Pools`), and
the run's train/validation/test :class:`~sim.io.mixing.Selection` (:func:`make_selection`)."""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

from sim.errors import ConfigError
from sim.io.mixing import REAL, SIM, Item, Selection, holdout_test, select

from .config import DataConfig, RunConfig
from .data import ClassMap, SegDataset, open_source, scan

__all__ = ["Pools", "prepare_pools", "make_selection", "VAL_SEED"]


@dataclass
class Pools:
    """The scanned sources: ``sources``/``cmaps`` by domain ("real", "sim", "test"), the kept keys
    of each and the scan reports."""

    sources: dict
    cmaps: dict
    keys: dict
    reports: dict

    def dataset_for(self, items, size, cache=True) -> SegDataset:
        return SegDataset(items, self.sources, self.cmaps, size, cache=cache)


def prepare_pools(data: DataConfig, *, log: Callable[[str], None] = print, progress: bool = True,
                  source: str | None = None) -> Pools:
    """Open and scan every source (target visible, unreadable files reported and skipped)."""
    sources, cmaps, keys, reports = {}, {}, {}, {}
    opened = {}
    for dom, spec in ((REAL, data.real), (SIM, data.sim), ("test", data.test)):
        if spec is None or is_stream(spec):  # a sim stream has no pool: segmentation.stream_mix
            continue
        opened[dom] = open_source(spec, source=source, field_name=f"data.{dom}")
    _check_sim_apart(opened, source)
    for dom, src in opened.items():
        cm = ClassMap.for_source(src, data.target)
        rep = scan(src, cm, progress=progress, log=log)
        log(rep.summary())
        sources[dom], cmaps[dom], keys[dom], reports[dom] = src, cm, rep.kept, rep
    # a separate test set's items are tagged "real" by the mixer; map them to the test source
    return Pools(sources, cmaps, keys, reports)


def _check_sim_apart(opened: dict, source: str | None) -> None:
    """Refuse a sim dataset that is the real (or the test) one: its images would be drawn as real
    and as sim at once, real test images among the sim training ones (session 9: accepted)."""
    import os

    sim = opened.get(SIM)
    if sim is None:
        return
    for dom in (REAL, "test"):
        other = opened.get(dom)
        if other is None:
            continue
        try:
            same = os.path.samefile(sim.root, other.root)
        except OSError:
            same = sim.root.resolve() == other.root.resolve()
        if same:
            raise ConfigError(source, "data.sim", f"expected a dataset other than data.{dom} (its images would be "
                              f"{dom} and sim at once), got {sim.root}")


def is_stream(spec) -> bool:
    """``data.sim`` names a frame stream (``{stream: SCENARIO, ...}``), not a dataset."""
    return isinstance(spec, dict) and "stream" in spec


VAL_SEED = 0x76616C  # the fixed real validation hold-out (data.val_count), independent of the run seed


def make_selection(cfg: RunConfig, pools: Pools) -> Selection:
    """The run's :class:`~sim.io.mixing.Selection`. With ``data.val_count`` the validation split is
    that many real items held out after the test set with :data:`VAL_SEED` (real only, the same for
    every seed and mix; the mix's ``val_fraction`` split is not drawn), so real train, validation
    and test are three disjoint splits; the test and training draws are those without it."""
    if is_stream(cfg.data.sim):  # streamed sim: the selection is real only, the stream's share mixes
        from sim.io.mixing import MixSpec
        cfg = replace(cfg, mix=MixSpec(real=cfg.mix.counts()[0], val_fraction=cfg.mix.val_fraction,
                                       source=cfg.mix.source))
    test = pools.keys.get("test")
    same = test is not None and REAL in pools.sources and (
        pools.sources["test"].root.resolve() == pools.sources[REAL].root.resolve())
    test_count = cfg.data.test_count if test is None else None
    n_val = cfg.data.val_count
    if not n_val:
        return select(cfg.mix, pools.keys.get(REAL, []), pools.keys.get(SIM, []), seed=cfg.seed,
                      test=test, test_count=test_count, check_disjoint=same)
    real = sorted(set(pools.keys.get(REAL, [])))
    if test is None and test_count:
        if test_count > len(real):
            raise ConfigError(cfg.source, "data.test_count", f"{test_count} test items asked for, the real pool "
                              f"has {len(real)}")
        test_keys, real = holdout_test(real, int(test_count), 0)
    else:
        test_keys = test
    if n_val > len(real):
        raise ConfigError(cfg.source, "data.val_count", f"{n_val} validation items asked for, the real pool has "
                          f"{len(real)}{' after the test hold-out' if test_count else ''}")
    val_keys, real = holdout_test(real, int(n_val), VAL_SEED)
    sel = select(replace(cfg.mix, val_fraction=0.0), real, pools.keys.get(SIM, []), seed=cfg.seed,
                 test=test_keys, check_disjoint=same or test is None)
    sel.val = [Item(REAL, k) for k in val_keys]
    sel.spec.update({"val_fraction": None, "val_count": int(n_val), "val_seed": VAL_SEED, "test_count": test_count,
                     "separate_test": test is not None})
    sel.pools["val"] = len(val_keys)
    return sel
