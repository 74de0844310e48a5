"""Sim:real mixing for place-recognition training, with the segmentation trainer's mixer.

The mixer is :mod:`sim.io.mixing` (one implementation for both trainers): the items are frames,
keyed ``"sequence/frame id"`` per domain; a :class:`~sim.io.mixing.MixSpec` (counts, sim share
or sim per real) and a seed give a seeded, *nested* selection (for one seed a larger set
contains every smaller one; changing the sim amount never changes which real frames are drawn).

- Pools: the real dataset's training traversals (``data.train``) and the simulated dataset's
  traversals (``sim_sequences``; default all of them). Evaluation is on the real dataset's
  gallery and queries only (``data.gallery``, ``data.queries``), which must be other traversals
  than the real training ones and not in the sim pool (a ``--sim`` folder that is the one evaluated
  on, with those traversals among its sequences): the mix never draws from what it is scored on
  (checked by :func:`load_pools`, before anything is loaded or written).
- Positives and negatives are mined within each domain's own poses: the two domains are
  different worlds, so a real frame is never a positive of a simulated one, and by default a
  cross-domain pair is not a negative either: no loss term pairs a real with a simulated frame
  (:func:`placerec.mining.pose_masks` with domain ids; hard negatives from the descriptor cache
  come from the anchor's own domain). The two domains meet only through the shared weights.
  ``loss.cross_domain_negatives: true`` makes every real-sim pair a negative (the rule before
  issue 15): harmful when the domains share a layout (the demo's sim town has the real town's
  roads), where the model learns a real-vs-sim direction and changed-condition real queries
  collapse onto a few gallery frames (recall@1 at 5 m 0.78 real-only, 0.08 at share 0.5).
- ``train.bn_stats: real-unlabeled`` (AdaBN, also for sim-only cells): the final batch-norm
  statistics come from the images of the whole real pool, handed to training without poses
  (:func:`placerec.train.unlabeled_frames`); ``real``: from the selected real training frames.
- Batches respect the ratio (:class:`MixedPKSampler`): P anchors per batch, the cumulative number
  of simulated anchors after b batches is ``round(b * P * share)``, each anchor with K - 1
  positives of its own domain. A share of 1 (sim only) is a selection with a total and no real
  frame; evaluation is still on the real gallery and queries.

:func:`train_mixed` trains one run (``selection.json`` etc. saved with it, so a result can be
reproduced); :mod:`placerec.sweep` runs the share x seed grid.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence

import numpy as np

from sim.errors import ConfigError
from sim.io.mixing import REAL, SIM, MixSpec, Selection, select, sim_in_prefix

from .data import PanoramaSet, check_sequence, load_panoramas, positive_lists

__all__ = ["MixPools", "load_pools", "mixed_train_set", "MixedPKSampler", "train_mixed", "frame_keys",
           "evaluated_in_training", "DOMAIN_IDS"]

DOMAIN_IDS = {REAL: 0, SIM: 1}


def frame_keys(ps: PanoramaSet) -> list[str]:
    """``"sequence/frame id"`` of every frame of a set."""
    return [f"{s}/{i}" for s, i in zip(ps.sequences, ps.ids)]


def _concat(sets: Sequence[PanoramaSet]) -> PanoramaSet:
    import torch

    return PanoramaSet(torch.cat([s.images for s in sets]), np.concatenate([s.positions for s in sets]),
                       np.concatenate([s.timestamps for s in sets]), sum((list(s.sequences) for s in sets), []),
                       sum((list(s.ids) for s in sets), []), sets[0].channels, "+".join(s.source for s in sets))


@dataclass
class MixPools:
    """Loaded panoramas: the two training pools and the real evaluation sets."""

    real: PanoramaSet                      # the real training traversals (the pool)
    sim: PanoramaSet                       # the simulated traversals (the pool)
    gallery: PanoramaSet                   # real
    queries: dict[str, PanoramaSet]        # real
    real_dir: str
    sim_dir: str
    eval_dir: str = ""                     # the dataset of gallery and queries ("": real_dir)

    def keys(self, domain: str) -> list[str]:
        return frame_keys(self.real if domain == REAL else self.sim)


def load_pools(real_dir, sim_dir, cfg, *, sim_sequences: Sequence[str] | None = None,
               eval_dir=None, progress: bool = True) -> MixPools:
    """Read both datasets (same panorama settings, ``cfg.data``) and check the evaluation split.

    ``eval_dir``: a separate real dataset holding the gallery and queries (e.g. a KITTI sequence
    imported with ``--split-revisit``), the training traversals then come from ``real_dir``."""
    import sim.dataset

    d = cfg.data
    kw = {"sensor": d.sensor, "channels": d.channels, "bits": d.bits, "height": d.height, "width": d.width,
          "progress": progress}
    rds = sim.dataset.open(real_dir)
    sds = sim.dataset.open(sim_dir)
    eds = sim.dataset.open(eval_dir) if eval_dir is not None else rds
    edir = eval_dir if eval_dir is not None else real_dir
    if not d.gallery or d.gallery not in eds.sequences:
        raise ConfigError(str(edir), "data.gallery", f"the real dataset has no gallery sequence {d.gallery!r} "
                          f"(sequences: {', '.join(eds.sequences)})")
    for k, q in enumerate(d.queries):
        check_sequence(eds, q, f"data.queries[{k}]", cfg.source)
    for k, s in enumerate(d.train):
        check_sequence(rds, s, f"data.train[{k}]", cfg.source)
    queries = d.queries or [s for s in eds.sequences if s not in ((*d.train, d.gallery) if eds is rds else (d.gallery,))]
    held = {d.gallery, *queries}
    clash = sorted(held & set(d.train)) if eds is rds else []
    if clash:
        raise ConfigError(cfg.source, "data.train", f"{', '.join(clash)} is both a training and an evaluation "
                          "traversal of the real dataset; evaluation must never see training frames")
    if not queries:
        raise ConfigError(str(edir), "data.queries", "the real dataset has no query traversal besides "
                          "the training and gallery ones")
    sims = list(sim_sequences) if sim_sequences else list(sds.sequences)
    for s in sims:
        check_sequence(sds, s, "--sim-sequences")
    _check_sim_not_evaluated(sds, eds, sims, held, sim_sequences is not None, rds=rds, train=d.train)
    real = load_panoramas(rds, d.train, **kw)
    simset = load_panoramas(sds, sims, **kw)
    if simset.images.shape[1:] != real.images.shape[1:]:
        raise ConfigError(str(sim_dir), "data.height/width", f"simulated panoramas are {tuple(simset.images.shape[2:])}"
                          f", real ones {tuple(real.images.shape[2:])}: set data.height and data.width")
    gal = load_panoramas(eds, d.gallery, **kw)
    qs = {q: load_panoramas(eds, q, **kw) for q in queries}
    return MixPools(real, simset, gal, qs, str(real_dir), str(sim_dir), str(edir))


def evaluated_in_training(pools: MixPools, train_keys: Sequence[str], domains) -> list[str]:
    """The training keys (``"sequence/frame id"`` with their domain ids) that are gallery or query
    frames: only keys of a domain whose dataset is the one evaluated on count (another dataset
    may have traversals of the same names, e.g. a sim set made with ``train, gallery, q1``)."""
    held = set(frame_keys(pools.gallery)) | {k for q in pools.queries.values() for k in frame_keys(q)}
    ev = pools.eval_dir or pools.real_dir
    same = {DOMAIN_IDS[REAL]: _same_folder(pools.real_dir, ev), DOMAIN_IDS[SIM]: _same_folder(pools.sim_dir, ev)}
    return [k for k, d in zip(train_keys, np.asarray(domains).tolist()) if same.get(int(d)) and k in held]


def _same_folder(a, b) -> bool:
    """``a`` and ``b`` name one folder (the same inode; paths that do not exist: the same path)."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return Path(a).resolve() == Path(b).resolve()


def _check_sim_not_evaluated(sds, eds, sims: list[str], held: set[str], picked: bool, *, rds=None,
                             train: Sequence[str] = ()) -> None:
    """Refuse a sim pool that holds the real gallery or a query: ``--sim`` the same folder as the
    dataset the evaluation reads (``--real``, or ``--real-eval``) with those traversals among the
    sim sequences. Checked before anything is loaded or written (it used to train a cell first).
    Also refused: a sim pool holding the real training traversals (``--sim`` the ``--real`` folder:
    the same frames would be drawn as real and as sim, two "worlds" with each other's poses). Other
    traversals of that folder stay allowed as the sim pool (``--sim-sequences``): real frames of
    routes nothing else reads, as a control for the sim data."""
    dup = [s for s in sims if s in set(train)] if rds is not None and _same_folder(sds.root, rds.root) else []
    def refuse(sequences_msg: str, sim_msg: str):  # blame --sim-sequences where the user picked them
        if picked:
            raise ConfigError(None, "--sim-sequences", sequences_msg)
        raise ConfigError(None, "--sim", sim_msg)

    if dup:
        both = ", ".join(dup)
        refuse(f"expected traversals other than the real training ones (data.train of --real; their frames "
               f"would be both real and sim), got {both}",
               f"expected a dataset other than --real (or --sim-sequences naming traversals it neither trains on "
               f"nor evaluates on), got {sds.root}, the --real dataset itself: {both} would be real and sim "
               f"training frames at once")
    if not _same_folder(sds.root, eds.root):
        return
    leak = [s for s in sims if s in held]
    if leak:
        refuse(f"expected sequences the evaluation does not read, got {', '.join(leak)} (the real gallery / "
               f"queries of {sds.root})",
               f"expected a dataset other than the one evaluated on (or --sim-sequences without its gallery and "
               f"queries), got {sds.root}, whose {', '.join(leak)} {'is' if len(leak) == 1 else 'are'} the real "
               f"gallery / queries")


def mixed_train_set(pools: MixPools, spec: MixSpec, seed: int) -> tuple[PanoramaSet, np.ndarray, Selection]:
    """(training set: the selected real frames then the selected sim frames, their domain ids
    (0 real, 1 sim), the :class:`~sim.io.mixing.Selection`)."""
    sel = select(replace(spec, val_fraction=0.0), pools.keys(REAL), pools.keys(SIM), seed=seed)
    parts, doms = [], []
    for dom, ps in ((REAL, pools.real), (SIM, pools.sim)):
        where = {k: i for i, k in enumerate(frame_keys(ps))}
        idx = [where[k] for k in sel.keys("train", dom)]
        if idx:
            parts.append(ps.subset(idx))
            doms.append(np.full(len(idx), DOMAIN_IDS[dom], np.int64))
    if not parts:
        raise ConfigError(spec.source, "mix", "the mix selects no training frame")
    return _concat(parts), np.concatenate(doms), sel


class MixedPKSampler:
    """P x K batches whose anchors follow the sim share, positives within the anchor's domain
    (plus hard negatives per anchor once :meth:`attach_cache` gave a descriptor cache).

    Called as ``sampler()`` it returns ``(indices, domain ids)`` (the trainer's ``batch_fn``).
    Seeded numpy Generator, saved with checkpoints (``state_dict``)."""

    def __init__(self, positions: np.ndarray, domains: np.ndarray, threshold: float, P: int, K: int,
                 seed: int = 0, cross_domain_negatives: bool = False):
        self.domains = np.asarray(domains, np.int64)
        self.cross_domain_negatives = bool(cross_domain_negatives)
        self.pos: list[np.ndarray] = [np.zeros(0, np.int64)] * len(self.domains)
        self.anchors: dict[int, np.ndarray] = {}
        for d in np.unique(self.domains):
            where = np.flatnonzero(self.domains == d)
            for i, v in zip(where, positive_lists(np.asarray(positions)[where], threshold)):
                self.pos[i] = where[v]
            self.anchors[int(d)] = np.array([i for i in where if len(self.pos[i])], np.int64)
        n = {d: int((self.domains == d).sum()) for d in self.anchors}
        self.share = n.get(DOMAIN_IDS[SIM], 0) / len(self.domains)
        for d, a in self.anchors.items():
            if n[d] and len(a) == 0:
                name = REAL if d == DOMAIN_IDS[REAL] else SIM
                raise ConfigError(None, "data.pos_threshold_m", f"no selected {name} frame has a positive within "
                                  f"{threshold} m: select more {name} frames")
        self.P, self.K = int(P), int(K)
        self.batch_index = 0
        self.rng = np.random.default_rng(seed)
        self.cache, self.m = None, 0

    def attach_cache(self, cache, m: int) -> None:
        """Add ``m`` hard negatives per anchor from a :class:`~placerec.mining.HardNegativeCache`:
        frames of the anchor's own domain beyond its threshold in position (any domain's with
        ``cross_domain_negatives``)."""
        self.cache, self.m = cache, int(m)

    def n_sim_anchors(self, b: int) -> int:
        """Simulated anchors in batch ``b``: the anchor stream keeps the share in every prefix."""
        return sim_in_prefix((b + 1) * self.P, self.share) - sim_in_prefix(b * self.P, self.share)

    def __call__(self) -> tuple[np.ndarray, np.ndarray]:
        ns = self.n_sim_anchors(self.batch_index)
        self.batch_index += 1
        out = []
        for d, n in ((DOMAIN_IDS[REAL], self.P - ns), (DOMAIN_IDS[SIM], ns)):
            if n == 0:
                continue
            pool = self.anchors[d]
            for i in self.rng.choice(pool, size=n, replace=len(pool) < n):
                v = self.pos[i]
                out.append(i)
                out.extend(self.rng.choice(v, size=self.K - 1, replace=len(v) < self.K - 1).tolist())
        if self.m and self.cache is not None and self.cache.desc is not None:
            anchors = np.asarray(out[::self.K], np.int64)
            dm = None if self.cross_domain_negatives else self.domains
            out.extend(self.cache.hard_negatives(anchors, self.m, dm).ravel().tolist())
        idx = np.asarray(out, np.int64)
        return idx, self.domains[idx]

    def state_dict(self) -> dict:
        return {"rng": self.rng.bit_generator.state, "batch_index": self.batch_index}

    def load_state_dict(self, s: dict) -> None:
        self.rng.bit_generator.state = s["rng"]
        self.batch_index = int(s["batch_index"])


def train_mixed(pools: MixPools, cfg, spec: MixSpec, seed: int, out: str | os.PathLike, *, device=None,
                progress: bool = True, stop_after_epoch: int | None = None) -> dict:
    """Train one mixed run in ``out`` (resumes; a finished run is not retrained) and return its
    metrics: recall@N of every real query at every test threshold, the selection's counts."""
    import json

    from sim.io.atomic import atomic_write_json

    from .train import train

    out = Path(out)
    mfile = out / "metrics.json"
    if mfile.is_file():
        return json.loads(mfile.read_text(encoding="utf-8"))
    cfg = replace(cfg, train=replace(cfg.train, seed=int(seed)))
    tr, doms, sel = mixed_train_set(pools, spec, seed)
    sel_file = out / "selection.json"
    if sel_file.is_file():
        old = Selection.load(sel_file)
        if (old.train, old.test) != (sel.train, sel.test):
            raise ConfigError(str(sel_file), None, "this folder holds a run with another selection; use another --out")
    from .train import bn_stats_frames
    bn_stats_frames(cfg, doms)  # train.bn_stats: real refuses a sim-only cell before anything is written
    init = None
    if cfg.train.init is not None and not (out / "checkpoint_last.pt").is_file():  # a resumed run never reads it
        from .init_weights import validate_init
        init = validate_init(cfg, tr.in_chans)  # train.init: file, backbone, tensor shapes, before the folder
    if evaluated_in_training(pools, frame_keys(tr), doms):  # cannot happen after load_pools' checks: the invariant
        raise ConfigError(pools.real_dir, "data", "an evaluation frame is in the training selection")
    out.mkdir(parents=True, exist_ok=True)
    from sim.ddp import world_from_env
    if world_from_env()[0] == 0:
        sel.save(out)
    sampler = MixedPKSampler(tr.positions, doms, cfg.data.pos_threshold_m, cfg.batch.P, cfg.batch.K, seed=seed,
                             cross_domain_negatives=cfg.loss.cross_domain_negatives)
    from .train import unlabeled_frames
    unl = unlabeled_frames(pools.real) if cfg.train.bn_stats == "real-unlabeled" else None  # images only
    s = train(None, cfg, out, device=device, progress=progress, stop_after_epoch=stop_after_epoch,
              sets=(tr, pools.gallery, pools.queries), batch_fn=sampler, unlabeled=unl, init_weights=init)
    if "stopped" in s or "eval" not in s:
        return {"stopped": s.get("stopped"), "rank": s.get("rank", 0)}
    thresholds = cfg.test_thresholds()
    ns = list(cfg.eval.recall_n)
    m = {"seed": int(seed), "sim_share": sel.sim_share, "train": {d: sel.count("train", d) for d in (REAL, SIM)},
         "thresholds_m": thresholds, "recall_n": ns, "queries": {}}
    for q, e in s["eval"]["queries"].items():
        m["queries"][q] = {f"r@{n}_{t:g}m": round(float(e["recall"][a, b]), 6)
                           for a, t in enumerate(thresholds) for b, n in enumerate(ns)}
    atomic_write_json(mfile, m)
    return m
