"""The YAML training config: short, dataclass-validated, errors name the file and field.

Example (every section and field optional; these are the defaults)::

    data:
      sensor: null            # the dataset's first LiDAR
      channels: depth         # depth | intensity | both
      bits: 8                 # 8: the reference's 8-bit images; 32: float range / max_range
      height: null            # resize panoramas (null = as stored); 2D scanners: rows to expand to
      width: null
      environment: outdoor    # outdoor: 5 m train / 25,10,5,2 m test thresholds; indoor: 1 m / 1,.5,.25,.1 m
      train: [train]          # sequences (traversals) to train on
      gallery: gallery
      queries: []             # empty: every other sequence
      pos_threshold_m: null   # null: the environment's default
      neg_threshold_m: null   # null: = pos_threshold_m
    model: {backbone: resnet50, pool: gem, gem_p: 3.0, gem_learnable: true, gem_per_channel: false,
            netvlad_clusters: 64, whitening: none, whitening_dim: null, weights: null, tiny_width: 8}
    loss: {name: triplet, margin: 0.1}      # contrastive | triplet | hermans | hermans_lg | lifted
    # loss.cross_domain_negatives: false  (sim:real mixing: true makes every real-sim pair a
    #   negative; harmful when the domains share a layout, see placerec.mining)
    batch: {P: 8, K: 4, hard_negatives: 0, refresh_every: 100}
    augment: {roll: true, flip180: false, erase: false, crop: false, hflip: false}
    train: {epochs: 10, steps_per_epoch: 100, lr: 1.0e-4, weight_decay: 1.0e-4, seed: 0, amp: true,
            eval_every: 1, batch_size_eval: 32, optimizer: adam}   # optimizer: adam | sgd (momentum 0.9)
    # train.bn_stats: all  (the frames the final batch-norm statistics are recomputed on: all | real |
    #   real-unlabeled; real = the real training frames of a sim:real mix, refused for sim-only runs;
    #   real-unlabeled = the real pool's images without poses (AdaBN, sim-only too); see placerec.train)
    # train.init: null  (a local model.pt / checkpoint_*.pt of a placerec run to start from: its weights and
    #   batch-norm statistics, optimizer / step / sampler fresh, whitening not taken; relative to this file;
    #   train.init_sha256: filled in by the run (the file's sha256), given: the file must match; placerec.init_weights)
    eval: {recall_n: [1, 5, 10], thresholds_m: null, approximate: false}
    sim: null   # streamed sim mixed into every batch, e.g. {stream: dr-town, share: 0.5, rig: RIG.yaml,
                #   capture: {mode: distance, interval: 1.0}, laps: 20, workers: 2} (sim.stream_spec, placerec.stream_mix)
"""
from __future__ import annotations

import dataclasses
import math
import os
import typing
from dataclasses import dataclass, field
from pathlib import Path

from sim.errors import ConfigError
from sim.schema import Bool, Int, Num, Str, check

__all__ = ["DataConfig", "ModelConfig", "LossConfig", "BatchConfig", "AugmentConfig", "TrainConfig",
           "EvalConfig", "Config", "load_config", "config_from_dict", "DEFAULT_THRESHOLDS"]

BN_STATS = ("all", "real", "real-unlabeled")  # train.bn_stats choices
MAX_MARGIN = 4.0  # loss.margin bound: the largest squared distance between unit descriptors
MAX_SIDE = 16384  # data.height / width bound: larger asked torch for terabytes (a traceback)
DEFAULT_THRESHOLDS = {"outdoor": {"train": 5.0, "test": (25.0, 10.0, 5.0, 2.0)},
                      "indoor": {"train": 1.0, "test": (1.0, 0.5, 0.25, 0.1)}}


@dataclass
class DataConfig:
    sensor: str | None = None
    channels: str = "depth"
    bits: int = 8
    height: int | None = None
    width: int | None = None
    environment: str = "outdoor"
    train: list[str] = field(default_factory=lambda: ["train"])
    gallery: str | None = "gallery"
    queries: list[str] = field(default_factory=list)
    pos_threshold_m: float | None = None
    neg_threshold_m: float | None = None

    def check(self, src):
        _choice(src, "data.channels", self.channels, ("depth", "intensity", "both"))
        _choice(src, "data.bits", self.bits, (8, 32))
        _choice(src, "data.environment", self.environment, ("outdoor", "indoor"))
        for n in ("height", "width"):
            v = getattr(self, n)
            if v is not None and (not isinstance(v, int) or not 1 <= v <= MAX_SIDE):
                raise ConfigError(src, f"data.{n}", f"expected an integer in 1..{MAX_SIDE} (pixels) or null, got {v!r}")
        if self.pos_threshold_m is None:
            self.pos_threshold_m = DEFAULT_THRESHOLDS[self.environment]["train"]
        if self.neg_threshold_m is None:
            self.neg_threshold_m = self.pos_threshold_m
        _pos(src, "data.pos_threshold_m", self.pos_threshold_m)
        if self.neg_threshold_m < self.pos_threshold_m:
            raise ConfigError(src, "data.neg_threshold_m", f"must be >= pos_threshold_m ({self.pos_threshold_m}), "
                              f"got {self.neg_threshold_m}")
        if not self.train:
            raise ConfigError(src, "data.train", "expected at least one training sequence")

    @property
    def in_chans(self) -> int:
        return 2 if self.channels == "both" else 1


@dataclass
class ModelConfig:
    backbone: str = "resnet50"
    pool: str = "gem"
    gem_p: float = 3.0
    gem_learnable: bool = True
    gem_per_channel: bool = False
    netvlad_clusters: int = 64
    whitening: str = "none"
    whitening_dim: int | None = None
    weights: str | None = None
    tiny_width: int = 8

    def check(self, src):
        from .backbones import BACKBONES
        from .pooling import POOLS
        _choice(src, "model.backbone", self.backbone, tuple(BACKBONES))
        _choice(src, "model.pool", self.pool, POOLS)
        _choice(src, "model.whitening", self.whitening, ("none", "learned", "pca"))
        _pos(src, "model.gem_p", self.gem_p)
        if self.tiny_width > 256:  # channels width..8*width: 10**6 asked for 36 TB (a traceback)
            raise ConfigError(src, "model.tiny_width", f"expected an integer in 1..256, got {self.tiny_width!r}")
        if self.gem_p > 100:  # GeM is max pooling long before; a float32 parameter overflowed (traceback)
            raise ConfigError(src, "model.gem_p", f"expected a number in (0, 100], got {self.gem_p!r}")
        for n in ("netvlad_clusters", "tiny_width", "whitening_dim"):
            v = getattr(self, n)
            if v is not None and v < 1:
                raise ConfigError(src, f"model.{n}", f"expected an integer >= 1, got {v!r}")
        if self.weights is not None and src and not os.path.isabs(self.weights):
            self.weights = str(Path(src).parent / self.weights)


@dataclass
class LossConfig:
    name: str = "triplet"
    margin: float = 0.1
    cross_domain_negatives: bool = False

    def check(self, src):
        from .losses import LOSSES
        _choice(src, "loss.name", self.name, LOSSES)
        # distances between the unit descriptors lie in [0, 2] (the triplet loss's squared ones in
        # [0, 4]): a larger margin makes every tuple active, and 1e300 trained to an inf loss
        if not (isinstance(self.margin, (int, float)) and math.isfinite(self.margin)
                and 0 <= self.margin <= MAX_MARGIN):
            raise ConfigError(src, "loss.margin", f"expected a number in [0, {MAX_MARGIN:g}] (descriptor distances "
                              f"are in [0, 2], squared in [0, 4]), got {self.margin!r}")


@dataclass
class BatchConfig:
    P: int = 8
    K: int = 4
    hard_negatives: int = 0
    refresh_every: int = 100

    def check(self, src):
        for n, lo in (("P", 1), ("K", 2), ("hard_negatives", 0), ("refresh_every", 1)):
            v = getattr(self, n)
            if not isinstance(v, int) or isinstance(v, bool) or v < lo:
                raise ConfigError(src, f"batch.{n}", f"expected an integer >= {lo}, got {v!r}")


@dataclass
class AugmentConfig:
    roll: bool = True
    flip180: bool = False
    erase: bool = False
    crop: bool = False
    hflip: bool = False

    def check(self, src):
        pass


@dataclass
class TrainConfig:
    epochs: int = 10
    steps_per_epoch: int = 100
    lr: float = 1e-4
    weight_decay: float = 1e-4
    seed: int = 0
    amp: bool = True
    eval_every: int = 1
    batch_size_eval: int = 32
    optimizer: str = "adam"
    bn_stats: str = "all"  # all | real | real-unlabeled: the frames precise BN recomputes the statistics on
    init: str | None = None  # a placerec model.pt / checkpoint to start from (placerec.init_weights)
    init_sha256: str | None = None  # the init file's sha256: recorded by the run; given, it pins the file

    def check(self, src):
        _choice(src, "train.optimizer", self.optimizer, ("adam", "sgd"))
        _choice(src, "train.bn_stats", self.bn_stats, BN_STATS)
        if self.init is not None:
            if not self.init.strip():
                raise ConfigError(src, "train.init", f"expected a model.pt or checkpoint path or null, "
                                  f"got {self.init!r}")
            if src and not os.path.isabs(self.init):  # relative to the config file, like model.weights
                self.init = str(Path(src).parent / self.init)
        if self.init_sha256 is not None and (self.init is None or len(self.init_sha256) != 64
                                             or any(c not in "0123456789abcdef" for c in self.init_sha256)):
            raise ConfigError(src, "train.init_sha256", "expected 64 lowercase hex digits (the sha256 of train.init) "
                              f"with train.init set, or null, got {self.init_sha256!r}")
        for n in ("epochs", "steps_per_epoch", "batch_size_eval"):
            v = getattr(self, n)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ConfigError(src, f"train.{n}", f"expected an integer >= 1, got {v!r}")
        _pos(src, "train.lr", self.lr)
        # upper bounds: larger overflowed torch's float32 optimizer state (a traceback, not a run)
        if self.lr > 1e3:
            raise ConfigError(src, "train.lr", f"expected a number in (0, 1000], got {self.lr!r}")
        if not 0 <= self.weight_decay <= 1e3:
            raise ConfigError(src, "train.weight_decay", f"expected a number in [0, 1000], got {self.weight_decay!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed < 2 ** 63:
            raise ConfigError(src, "train.seed", f"expected an integer in 0..2**63-1, got {self.seed!r}")
        if not isinstance(self.eval_every, int) or self.eval_every < 0:
            raise ConfigError(src, "train.eval_every", f"expected an integer >= 0, got {self.eval_every!r}")


@dataclass
class EvalConfig:
    recall_n: list[int] = field(default_factory=lambda: [1, 5, 10])
    thresholds_m: list[float] | None = None
    approximate: bool = False

    def check(self, src):
        if not self.recall_n or any(not isinstance(n, int) or n < 1 for n in self.recall_n):
            raise ConfigError(src, "eval.recall_n", f"expected a list of integers >= 1, got {self.recall_n!r}")
        for k, t in enumerate(self.thresholds_m or []):
            if t <= 0:
                raise ConfigError(src, f"eval.thresholds_m[{k}]", f"expected a distance > 0 m, got {t!r}")


@dataclass
class Config:
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    batch: BatchConfig = field(default_factory=BatchConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    sim: dict | None = None  # streamed sim (sim.stream_spec), checked by sim.frame_sources; None: real only
    source: str | None = None

    def test_thresholds(self) -> list[float]:
        return list(self.eval.thresholds_m or DEFAULT_THRESHOLDS[self.data.environment]["test"])

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("source")
        if d.get("sim") is None:  # real-only runs: the config (and checkpoints) as before streaming existed
            d.pop("sim")
        if d["train"]["bn_stats"] == "all":  # the default: configs and checkpoints as before the option existed
            d["train"].pop("bn_stats")
        for k in ("init", "init_sha256"):  # unset: configs and checkpoints as before the option existed
            if d["train"][k] is None:
                d["train"].pop(k)
        return d


def _choice(src, name, v, allowed):
    if v not in allowed:
        raise ConfigError(src, name, f"expected one of {', '.join(map(str, allowed))}, got {v!r}")


def _pos(src, name, v):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
        raise ConfigError(src, name, f"expected a number > 0, got {v!r}")


def _typecheck(src, name, v, tp):
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        if v is None and type(None) in args:
            return v
        tp = next(a for a in args if a is not type(None))
        origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is list:
        if isinstance(v, (str, int, float)) and not isinstance(v, bool):
            v = [v]
        if not isinstance(v, list):
            raise ConfigError(src, name, f"expected a list, got {v!r}")
        return [_typecheck(src, f"{name}[{i}]", x, args[0]) for i, x in enumerate(v)]
    spec = {float: Num(), int: Int(), bool: Bool(), str: Str()}.get(tp)
    if spec is not None:  # the one validator (sim.schema): types, finiteness
        check(v, spec, src, name)
        return float(v) if tp is float else v
    return v


def config_from_dict(d: dict | None, source: str | None = None) -> Config:
    d = d or {}
    if not isinstance(d, dict):
        raise ConfigError(source, None, "expected a mapping of sections (data, model, loss, batch, augment, train, eval)")
    sections = {f.name: f for f in dataclasses.fields(Config) if f.name not in ("source", "sim")}
    out = {}
    hints_cache = {}
    for k, v in d.items():
        if k == "sim":  # streamed sim frames: checked (scenario, rig, ...) by the frame-source registry
            if v is not None:
                from sim.frame_sources import frame_source_spec
                out["sim"] = frame_source_spec(v, source, "sim").to_json()
            continue
        if k not in sections:
            raise ConfigError(source, k, f"unknown section (expected one of: {', '.join([*sections, 'sim'])})")
        cls = sections[k].default_factory
        if v is None:
            v = {}
        if not isinstance(v, dict):
            raise ConfigError(source, k, "expected a mapping")
        hints = hints_cache.setdefault(cls, typing.get_type_hints(cls))
        known = {f.name for f in dataclasses.fields(cls)}
        kw = {}
        for fk, fv in v.items():
            if fk not in known:
                raise ConfigError(source, f"{k}.{fk}", f"unknown field (expected one of: {', '.join(sorted(known))})")
            kw[fk] = _typecheck(source, f"{k}.{fk}", fv, hints[fk])
        out[k] = cls(**kw)
    cfg = Config(**out, source=source)
    for k in sections:
        getattr(cfg, k).check(source)
    return cfg


def load_config(path: str | os.PathLike | None) -> Config:
    if path is None:
        return config_from_dict({})
    p = Path(path)
    if not p.is_file():
        raise ConfigError(str(p), None, "config file not found")
    from sim.yamlio import read_yaml

    return config_from_dict(read_yaml(p), str(p))
