"""The segmentation run config (:mod:`segmentation.train`): the ``data``/``mix``/``model``/``train``
sections as dataclasses, validated field by field (one-line :class:`~sim.errors.ConfigError` naming
the field), and the YAML loader with ``section.field`` overrides. Pure data: no torch import."""
from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from sim.errors import ConfigError
from sim.io.mixing import MixSpec
from sim.schema import Int, OneOf, Seq, Str, check, from_dataclass

__all__ = ["DataConfig", "ModelConfig", "TrainConfig", "RunConfig", "load_config"]


def _check_keys(d: dict, cls, source, prefix: str) -> None:
    names = {f.name for f in fields(cls)} - {"source"}
    for k in d:
        if k not in names:
            raise ConfigError(source, prefix + str(k), f"unknown field (expected one of: {', '.join(sorted(names))})")


def _pos_int(v, name, source, allow_none=False, allow_zero=False):
    if v is None and allow_none:
        return None
    if isinstance(v, bool) or not isinstance(v, int) or v < (0 if allow_zero else 1):
        raise ConfigError(source, name, f"expected a {'non-negative' if allow_zero else 'positive'} integer, got {v!r}")
    return v


@dataclass
class DataConfig:
    real: Any = None
    sim: Any = None
    test: Any = None
    test_count: int | None = None
    target: list = field(default_factory=lambda: ["tree"])
    size: list = field(default_factory=lambda: [513, 513])
    # a fixed real-only validation split: this many real images held out after the test set (with
    # their own fixed seed, the same for every run and mix); replaces the mix's val_fraction split
    val_count: int | None = None

    def validate(self, source=None) -> "DataConfig":
        if self.real is None and self.sim is None:
            raise ConfigError(source, "data.real", "missing: give a real and/or a sim dataset")
        if isinstance(self.sim, dict) and "stream" in self.sim:  # streamed sim (segmentation.stream_mix)
            from sim.frame_sources import frame_source_spec
            self.sim = frame_source_spec(self.sim, source, "data.sim").to_json()
            if self.real is None:  # (the stream is mixed into real batches; it was "train.batch: ... 0 items")
                raise ConfigError(source, "data.real", "missing: a streamed sim (data.sim.stream) is mixed into the "
                                  "real training images at its share; give a real dataset (or a generated sim "
                                  "dataset folder as data.sim)")
        if isinstance(self.target, str):
            self.target = [self.target]
        if not isinstance(self.target, list) or not self.target or not all(isinstance(t, str) and t for t in self.target):
            raise ConfigError(source, "data.target", f"expected a list of class names, got {self.target!r}")
        if isinstance(self.size, int) and not isinstance(self.size, bool):
            self.size = [self.size, self.size]
        if (not isinstance(self.size, (list, tuple)) or len(self.size) != 2
                or not all(isinstance(s, int) and not isinstance(s, bool) and 16 <= s <= 8192 for s in self.size)):
            raise ConfigError(source, "data.size", f"expected [height, width] in pixels (16..8192), got {self.size!r}")
        self.size = [int(s) for s in self.size]
        _pos_int(self.test_count, "data.test_count", source, allow_none=True, allow_zero=True)
        _pos_int(self.val_count, "data.val_count", source, allow_none=True, allow_zero=True)
        if self.test is not None and self.test_count:
            raise ConfigError(source, "data.test_count", "give a separate test dataset or test_count, not both")
        return self


@dataclass
class ModelConfig:
    encoder: str = "resnet50"
    weights: str | None = None
    dropout: float = 0.5           # the ASPP projection's dropout (smp's DeepLabV3+ default)
    # the whole model's initial weights from a local file (an earlier run's checkpoint.pt, or a
    # state dict of the whole DeepLabV3+, e.g. sim pretraining before real fine-tuning)
    init: str | None = None

    def validate(self, source=None) -> "ModelConfig":
        if not isinstance(self.encoder, str):
            raise ConfigError(source, "model.encoder", f"expected a name, got {self.encoder!r}")
        if isinstance(self.dropout, bool) or not isinstance(self.dropout, (int, float)) or not 0 <= self.dropout < 1:
            raise ConfigError(source, "model.dropout", f"expected a number in [0, 1), got {self.dropout!r}")
        if self.weights is not None and not isinstance(self.weights, str):
            raise ConfigError(source, "model.weights", f"expected a file path, got {self.weights!r}")
        if self.init is not None:
            if not isinstance(self.init, str) or not self.init:
                raise ConfigError(source, "model.init", f"expected a file path, got {self.init!r}")
            if self.weights is not None:
                raise ConfigError(source, "model.init", "expected model.init or model.weights (encoder only), not "
                                  f"both, got init {self.init!r} and weights {self.weights!r}")
        return self


@dataclass
class TrainConfig:
    steps: int | None = None
    epochs: int | None = None
    batch: int = 8
    lr: float = 1e-4
    weight_decay: float = 1e-4
    lr_power: float = 0.9          # poly schedule (DeepLab): lr * (1 - step/steps) ** power
    optimizer: str = "adamw"       # adamw | sgd (momentum 0.9, the DeepLab papers' choice)
    eval_every: int = 0            # 0: validation at the end only
    checkpoint_every: int = 500
    log_every: int = 10
    precise_bn: int = 16           # batches to recompute BN statistics with the final weights (0: off)
    flip: bool = True              # random horizontal flips
    amp: bool = True               # bf16 autocast on CUDA (ignored on CPU)
    workers: int = 0               # DataLoader worker processes
    device: str = "auto"           # auto | cpu | cuda | cuda:N
    tensorboard: bool = False
    eval_test: bool = True         # score the test split at the end (false while tuning on validation)

    def validate(self, source=None) -> "TrainConfig":
        _pos_int(self.steps, "train.steps", source, allow_none=True)
        _pos_int(self.epochs, "train.epochs", source, allow_none=True)
        if (self.steps is None) == (self.epochs is None):
            if self.steps is None:
                self.steps = 1000
            else:
                raise ConfigError(source, "train.epochs", "give steps or epochs, not both")
        _pos_int(self.batch, "train.batch", source)
        if self.batch < 2:
            raise ConfigError(source, "train.batch", "DeepLabV3+ has batch norm on pooled features: batch must be >= 2")
        for n in ("lr", "weight_decay", "lr_power"):
            v = getattr(self, n)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(source, f"train.{n}", f"expected a non-negative number, got {v!r}")
        for n in ("eval_every", "checkpoint_every", "log_every", "workers", "precise_bn"):
            _pos_int(getattr(self, n), f"train.{n}", source, allow_zero=True)
        for n in ("flip", "amp", "tensorboard", "eval_test"):
            if not isinstance(getattr(self, n), bool):
                raise ConfigError(source, f"train.{n}", f"expected true or false, got {getattr(self, n)!r}")
        if self.optimizer not in ("adamw", "sgd"):
            raise ConfigError(source, "train.optimizer", f"expected adamw or sgd, got {self.optimizer!r}")
        from sim.devices import check_device

        cli = source == "<command line>"
        check_device(self.device, "--device" if cli else "train.device", None if cli else source)
        return self


# declared-schema fields that accept more than their dataclass type says (sim.schema)
_SCHEMA_OVERRIDES = {"data": {"target": OneOf((Str(), Seq(Str())), what="a class name or a list of class names"),
                              "size": OneOf((Int(), Seq(Int())), what="a size in pixels or [height, width]")}}


@dataclass
class RunConfig:
    data: DataConfig
    mix: MixSpec
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    seed: int = 0
    source: str | None = None

    @classmethod
    def from_dict(cls, d: dict, source: str | None = None) -> "RunConfig":
        if not isinstance(d, dict):
            raise ConfigError(source, None, "expected a mapping with data/mix/model/train sections")
        _check_keys(d, cls, source, "")
        parts = {}
        for name, sub in (("data", DataConfig), ("model", ModelConfig), ("train", TrainConfig)):
            v = d.get(name) or {}
            if not isinstance(v, dict):
                raise ConfigError(source, name, f"expected a mapping, got {type(v).__name__}")
            _check_keys(v, sub, source, name + ".")
            check(v, from_dataclass(sub, _SCHEMA_OVERRIDES.get(name)), source, name)  # types, finiteness
            parts[name] = sub(**v).validate(source)
        mix = d.get("mix")
        if mix is None:
            mix = {"real": 0} if parts["data"].real is None else None
            if mix is None:
                raise ConfigError(source, "mix", "missing: give mix: {real: N, sim: M} (or sim_share / sim_per_real)")
        if not isinstance(mix, dict):
            raise ConfigError(source, "mix", f"expected a mapping, got {type(mix).__name__}")
        seed = d.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2 ** 63:  # 2**64 overflowed torch
            raise ConfigError(source, "seed", f"expected an integer in 0..2**63-1, got {seed!r}")
        return cls(parts["data"], MixSpec.from_dict(mix, source), parts["model"], parts["train"], seed, source)

    def to_json(self) -> dict:
        data, train, model = asdict(self.data), asdict(self.train), asdict(self.model)
        # fields added later are left out at their defaults: older runs' config.json still match
        if data["val_count"] is None:
            del data["val_count"]
        if model["init"] is None:
            del model["init"]
        if train["eval_test"]:
            del train["eval_test"]
        return {"data": data, "mix": self.mix.to_json(), "model": model, "train": train,
                "seed": self.seed}


def load_config(path: str | os.PathLike, overrides: dict | None = None) -> RunConfig:
    """A :class:`RunConfig` from a YAML file; ``overrides`` ({"train.steps": 100, ...}) replace fields."""
    from sim.yamlio import read_yaml

    d = read_yaml(path) or {}
    if not isinstance(d, dict):
        raise ConfigError(str(path), None, "expected a mapping with data/mix/model/train sections")
    for k, v in (overrides or {}).items():
        if v is None:
            continue
        cur = d
        *head, last = k.split(".")
        for h in head:
            cur = cur.setdefault(h, {})
            if not isinstance(cur, dict):
                raise ConfigError(str(path), h, "expected a mapping")
        cur[last] = v
    return RunConfig.from_dict(d, str(path))
