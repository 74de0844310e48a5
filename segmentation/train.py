"""Training and evaluation of DeepLabV3+ on a sim:real mix (the reference's Publication I setup).

A run is one folder::

    RUN/config.json        the validated config (a resumed run must have the same one)
    RUN/selection.json     the mixer's file lists (+ train.txt, val.txt, test.txt)
    RUN/checkpoint.pt      model, optimiser, scaler, step, log rows (atomic; written every
                           ``checkpoint_every`` steps and at the end)
    RUN/train_log.csv      step, epoch, loss, lr, images_per_s (every ``log_every`` steps)
    RUN/eval.csv           step, split, mIoU, per-class IoU (validation every ``eval_every`` steps,
                           validation + test at the end)
    RUN/metrics.json       the final metrics; its presence marks the run as finished
    RUN/train.log          what happened (encoder from scratch or from weights, skipped files...)

Config YAML (all sections optional but ``data``)::

    data:
      real: {path: /data/ADE20K/training, kind: ade20k, classes: {tree: [2978]}}   # or a path
      sim: out/town                          # a simgen dataset (kind detected)
      test: {path: /data/ADE20K/validation, kind: ade20k, classes: {tree: [2978]}}  # real only
      test_count: 200                        # ... or hold this many real images out (no test:)
      val_count: 50                          # a fixed real-only validation split (optional, below)
      target: [tree]                         # training classes (+ background)
      size: [513, 513]                       # height, width the images are squashed to
    mix: {real: 1000, sim: 500, val_fraction: 0.2}   # or sim_share / sim_per_real (sim.io.mixing)
    model: {encoder: resnet50, weights: null}        # resnet50 | mobilenet_v2 | xception65
    train: {steps: 30000, batch: 8, lr: 0.0001, eval_every: 1000, checkpoint_every: 1000}
    seed: 0

Determinism: the initial weights depend on ``seed``; the batch order and flips of epoch ``e`` on
``(seed, e)`` (:func:`sim.io.mixing.mixed_batches`, so every batch keeps the mix ratio); dropout on
``(seed, step)`` through a forked torch RNG (the global generator is never seeded). On CPU a
resumed run ends with the same weights and metrics as an uninterrupted one.

Distributed (``torchrun --nproc_per_node K simgen seg train ...``, :mod:`sim.ddp`): every rank
builds the same global batches and loads its contiguous share of each (``train.batch`` is the
global batch and must split evenly); DDP with synchronised batch norm; the loss is the pixel sum
over the rank's share divided by the global count of labelled pixels (times K, undoing DDP's
gradient average), so the gradient is the single-process one on the global batch. Dropout masks
are drawn per rank (seeded by seed, step and rank): with ``model.dropout: 0`` K processes reach the
weights of one process (to float tolerance). Rank 0 writes every file and evaluates.
"""
from __future__ import annotations

import io
import json
import math
import os
import time
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from sim.errors import ConfigError
from sim.schema import Int, OneOf, Seq, Str, check, from_dataclass
from sim.io.atomic import atomic_write_bytes, atomic_write_csv, atomic_write_json, json_bytes
from sim.io.mixing import REAL, SIM, Item, MixSpec, Selection, holdout_test, mixed_batches, select

from .data import IGNORE, ClassMap, SegDataset, open_source, scan

__all__ = ["DataConfig", "ModelConfig", "TrainConfig", "RunConfig", "load_config", "Pools", "prepare_pools",
           "train_run", "evaluate", "confusion_matrix", "iou_from_confusion", "RunResult", "pixel_loss"]


# ---------------------------------------------------------------------------------------------
# config
# ---------------------------------------------------------------------------------------------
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

    def validate(self, source=None) -> "ModelConfig":
        if not isinstance(self.encoder, str):
            raise ConfigError(source, "model.encoder", f"expected a name, got {self.encoder!r}")
        if isinstance(self.dropout, bool) or not isinstance(self.dropout, (int, float)) or not 0 <= self.dropout < 1:
            raise ConfigError(source, "model.dropout", f"expected a number in [0, 1), got {self.dropout!r}")
        if self.weights is not None and not isinstance(self.weights, str):
            raise ConfigError(source, "model.weights", f"expected a file path, got {self.weights!r}")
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
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise ConfigError(source, "seed", f"expected an integer, got {seed!r}")
        return cls(parts["data"], MixSpec.from_dict(mix, source), parts["model"], parts["train"], seed, source)

    def to_json(self) -> dict:
        data, train = asdict(self.data), asdict(self.train)
        # fields added later are left out at their defaults: older runs' config.json still match
        if data["val_count"] is None:
            del data["val_count"]
        if train["eval_test"]:
            del train["eval_test"]
        return {"data": data, "mix": self.mix.to_json(), "model": asdict(self.model), "train": train,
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


# ---------------------------------------------------------------------------------------------
# data pools
# ---------------------------------------------------------------------------------------------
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
    for dom, spec in ((REAL, data.real), (SIM, data.sim), ("test", data.test)):
        if spec is None:
            continue
        src = open_source(spec, source=source, field_name=f"data.{dom}")
        cm = ClassMap.for_source(src, data.target)
        rep = scan(src, cm, progress=progress, log=log)
        log(rep.summary())
        sources[dom], cmaps[dom], keys[dom], reports[dom] = src, cm, rep.kept, rep
    # a separate test set's items are tagged "real" by the mixer; map them to the test source
    return Pools(sources, cmaps, keys, reports)


# ---------------------------------------------------------------------------------------------
# metrics
# ---------------------------------------------------------------------------------------------
def confusion_matrix(pred, target, num_classes: int, ignore_index: int = IGNORE):
    """(C, C) int64 torch confusion matrix, rows = true class, columns = prediction."""
    import torch

    pred = pred.reshape(-1)
    target = target.reshape(-1)
    ok = target != ignore_index
    idx = target[ok].to(torch.int64) * num_classes + pred[ok].to(torch.int64)
    return torch.bincount(idx, minlength=num_classes * num_classes).reshape(num_classes, num_classes)


def iou_from_confusion(cm) -> np.ndarray:
    """Per-class IoU = TP / (TP + FP + FN); NaN for a class absent from both truth and prediction."""
    cm = np.asarray(cm, np.float64)
    tp = np.diag(cm)
    denom = cm.sum(0) + cm.sum(1) - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(denom > 0, tp / np.where(denom > 0, denom, 1), np.nan)


def _device(name: str):
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    from sim.devices import check_device

    return torch.device(check_device(name, "train.device"))


def evaluate(model, ds: SegDataset, num_classes: int, *, batch: int = 8, device=None, amp: bool = True,
             progress: bool = False, desc: str = "eval") -> dict:
    """Per-class IoU and mIoU of ``model`` on ``ds`` (one confusion matrix over all pixels)."""
    import torch

    device = device or next(model.parameters()).device
    was = model.training
    model.eval()
    cm = torch.zeros(num_classes, num_classes, dtype=torch.int64)
    idx = range(0, len(ds), batch)
    if progress:
        from tqdm import tqdm
        idx = tqdm(idx, desc=desc, unit="batch", leave=False)
    with torch.no_grad():
        for b in idx:
            xs, ys = zip(*(ds.get(i) for i in range(b, min(b + batch, len(ds)))))
            x = torch.stack(xs).to(device)
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp and device.type == "cuda"):
                out = model(x)
            cm += confusion_matrix(out.argmax(1).cpu(), torch.stack(ys), num_classes)
    model.train(was)
    iou = iou_from_confusion(cm.numpy())
    return {"iou": [None if np.isnan(v) else float(v) for v in iou],
            "miou": float(np.nanmean(iou)) if np.any(~np.isnan(iou)) else None,
            "pixel_accuracy": float(np.trace(cm.numpy()) / max(1, cm.sum().item())), "images": len(ds),
            "confusion": cm.tolist()}


# ---------------------------------------------------------------------------------------------
# training
# ---------------------------------------------------------------------------------------------
@dataclass
class RunResult:
    out: Path
    metrics: dict | None      # None when stopped early (``stop_at``)
    step: int


def pixel_loss(logits, y, ctx=None):
    """Cross-entropy over labelled pixels (``IGNORE`` skipped), the mean over the global batch.

    One process: ``F.cross_entropy``'s mean. Distributed (``ctx.enabled``): this rank's pixel sum
    divided by the labelled-pixel count of all ranks, times the world size, so that DDP's gradient
    average gives the single-process gradient on the global batch."""
    import torch
    import torch.nn.functional as F

    if ctx is None or not ctx.enabled:
        return F.cross_entropy(logits.float() if logits.dtype != torch.float64 else logits, y, ignore_index=IGNORE)
    n_lab = ctx.all_reduce_sum((y != IGNORE).sum().to(logits.dtype if logits.dtype == torch.float64 else torch.float32))
    return F.cross_entropy(logits if logits.dtype == torch.float64 else logits.float(), y, ignore_index=IGNORE,
                           reduction="sum") / n_lab.clamp_min(1.0) * ctx.world


def _seed_state(*parts: int) -> int:
    return int(np.random.SeedSequence([int(p) & 0xFFFFFFFF for p in parts]).generate_state(1)[0])


def _plan(n_train_items, selection: Selection, batch: int, seed: int, flip: bool, start: int, total: int):
    """[(index, flip), ...] per step from ``start`` to ``total`` (epoch-wise seeded)."""
    per_epoch = n_train_items // batch
    step = start
    epoch = start // per_epoch
    while step < total:
        batches = list(mixed_batches(selection.train, batch, seed=seed, epoch=epoch))
        rng = np.random.default_rng(_seed_state(seed, epoch, 0x666C6970))
        flips = rng.random((len(batches), batch)) < 0.5 if flip else np.zeros((len(batches), batch), bool)
        for b in range(step - epoch * per_epoch, len(batches)):
            if step >= total:
                return
            yield [(i, bool(f)) for i, f in zip(batches[b], flips[b])]
            step += 1
        epoch += 1


class _Log:
    """train.log; lines logged before :meth:`start` (while the run is still being checked) are
    kept in memory, so a refused run writes nothing."""

    def __init__(self, path: Path, echo: bool):
        self.path = path
        self.echo = echo
        self._held: list[str] | None = []

    def start(self) -> None:
        held, self._held = self._held or [], None
        if held:
            with open(self.path, "a", encoding="utf-8") as f:
                f.writelines(held)

    def __call__(self, line: str) -> None:
        text = line.rstrip("\n") + "\n"
        if self._held is not None:
            self._held.append(text)
        else:
            with open(self.path, "a", encoding="utf-8") as f:
                f.write(text)
        if self.echo:
            from tqdm import tqdm
            tqdm.write(line)


def _load_checkpoint(path: Path) -> dict:
    """checkpoint.pt as a dict; a truncated or damaged file is a one-line error naming it."""
    from sim.checkpoint import load_checkpoint

    return load_checkpoint(path, required="model", restart="restart the run from step 0",
                           not_ours="not a simgen segmentation checkpoint (no 'model' state)")


def _eval_row(step: int, split: str, m: dict, names: list[str]) -> dict:
    r = {"step": step, "split": split, "images": m["images"], "miou": m["miou"]}
    for n, v in zip(names, m["iou"]):
        r[f"iou_{n}"] = v
    return r


VAL_SEED = 0x76616C  # the fixed real validation hold-out (data.val_count), independent of the run seed


def make_selection(cfg: RunConfig, pools: Pools) -> Selection:
    """The run's :class:`~sim.io.mixing.Selection`. With ``data.val_count`` the validation split is
    that many real items held out after the test set with :data:`VAL_SEED` (real only, the same for
    every seed and mix; the mix's ``val_fraction`` split is not drawn), so real train, validation
    and test are three disjoint splits; the test and training draws are those without it."""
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


def train_run(cfg: RunConfig, out: str | os.PathLike, *, pools: Pools | None = None, progress: bool = True,
              echo: bool = True, stop_at: int | None = None) -> RunResult:
    """Train (or resume, or skip when finished) one run in ``out``; see the module docstring.
    ``stop_at``: stop after this many steps as if interrupted (tests, time-sliced jobs)."""
    import torch

    from .model import build_model

    from sim.ddp import init_distributed, unwrap, wrap_model

    from .model import encoder_name

    out = Path(out)
    ctx, dist_dev = init_distributed(cfg.train.device)
    main = ctx.is_main
    encoder_name(cfg.model.encoder)  # names, files and the device are checked before anything is written
    if cfg.model.weights is not None and not Path(cfg.model.weights).is_file():
        raise ConfigError(cfg.source, "model.weights", f"expected an existing weights file, got {cfg.model.weights!r}")
    dist_dev = dist_dev or _device(cfg.train.device)
    log = _Log(out / "train.log", echo) if main else (lambda line: None)
    progress = progress and main
    cfg_json = cfg.to_json()
    cj = out / "config.json"
    if cj.is_file():
        old = json.loads(cj.read_text(encoding="utf-8"))
        if old != json.loads(json_bytes(cfg_json)):
            raise ConfigError(str(cj), None, f"{out} holds a run with another config; use another --out folder")
    if (out / "metrics.json").is_file():
        m = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
        return RunResult(out, m, m.get("step", 0))
    if pools is None:
        pools = prepare_pools(cfg.data, log=log, progress=progress, source=cfg.source)
    selection = make_selection(cfg, pools)
    sel_file = out / "selection.json"
    if sel_file.is_file():
        old = Selection.load(sel_file)
        if (old.train, old.val, old.test) != (selection.train, selection.val, selection.test):
            raise ConfigError(str(sel_file), None, "the data changed since this run started (another selection); "
                              "use another --out folder")
    if len(selection.train) < cfg.train.batch:
        raise ConfigError(cfg.source, "train.batch", f"batch {cfg.train.batch} is larger than the training set "
                          f"({len(selection.train)} items)")
    if main:
        out.mkdir(parents=True, exist_ok=True)
        log.start()
        selection.save(out)
        atomic_write_json(cj, cfg_json)  # only once the run can start: a refused config leaves no trace
    srcs = dict(pools.sources)
    cmaps = dict(pools.cmaps)
    test_dom = "test" if "test" in pools.sources else REAL
    size = cfg.data.size
    train_ds = SegDataset(selection.train, srcs, cmaps, size)
    val_ds = SegDataset(selection.val, srcs, cmaps, size)
    test_ds = SegDataset([(test_dom, it.key) for it in selection.test], srcs, cmaps, size)
    names = ClassMap(cfg.data.target, [[0]] * len(cfg.data.target)).names
    C = len(names)

    device = dist_dev or _device(cfg.train.device)
    shard = ctx.shard(cfg.train.batch, "train.batch") if ctx.enabled else slice(None)
    amp = cfg.train.amp and device.type == "cuda"
    per_epoch = len(selection.train) // cfg.train.batch
    total = cfg.train.steps if cfg.train.steps is not None else cfg.train.epochs * per_epoch
    log(f"run {out}: {selection.count('train', REAL)} real + {selection.count('train', SIM)} sim training, "
        f"{selection.count('val', REAL)} + {selection.count('val', SIM)} validation, {len(selection.test)} test "
        f"images; {total} steps of batch {cfg.train.batch} at {size[0]}x{size[1]} on {device}"
        f"{f' x {ctx.world} processes ({ctx.backend})' if ctx.enabled else ''}"
        f"{' (bf16 autocast)' if amp else ''}")
    model = build_model(cfg.model.encoder, C, weights=cfg.model.weights, seed=cfg.seed, log=log,
                        dropout=cfg.model.dropout).to(device)
    if device.type == "cuda":
        model = model.to(memory_format=torch.channels_last)
    if cfg.train.optimizer == "sgd":
        opt = torch.optim.SGD(model.parameters(), lr=cfg.train.lr, momentum=0.9, weight_decay=cfg.train.weight_decay)
    else:
        opt = torch.optim.AdamW(model.parameters(), lr=cfg.train.lr, weight_decay=cfg.train.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: max(0.0, 1.0 - s / total) ** cfg.train.lr_power)
    step, rows, eval_rows = 0, [], []
    ck = out / "checkpoint.pt"
    if ck.is_file():
        state = _load_checkpoint(ck)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        step, rows, eval_rows = state["step"], state["rows"], state["eval_rows"]
        log(f"resumed from {ck} at step {step}")
    net = wrap_model(model, ctx, device)  # DDP + SyncBN under torchrun; the same Parameter objects
    writer = None
    if cfg.train.tensorboard and main:
        try:
            from torch.utils.tensorboard import SummaryWriter
            writer = SummaryWriter(str(out / "tb"))
        except ImportError:
            log("tensorboard is not installed: CSV logs only")

    def save_checkpoint():
        if not main:
            return
        buf = io.BytesIO()
        torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                    "step": step, "rows": rows, "eval_rows": eval_rows}, buf)
        atomic_write_bytes(ck, buf.getvalue())
        atomic_write_csv(out / "train_log.csv", rows, ["step", "epoch", "loss", "lr", "images_per_s"])
        cols = ["step", "split", "images", "miou"] + [f"iou_{n}" for n in names]
        atomic_write_csv(out / "eval.csv", eval_rows, cols)

    plan = _plan(len(selection.train), selection, cfg.train.batch, cfg.seed, cfg.train.flip, step, total)
    if ctx.enabled:
        plan = (b[shard] for b in plan)
    if cfg.train.workers:
        from torch.utils.data import DataLoader
        batches = iter(DataLoader(train_ds, batch_sampler=list(plan), num_workers=cfg.train.workers,
                                  pin_memory=device.type == "cuda", persistent_workers=False))
    else:
        def _stacked(b):
            pairs = [train_ds.get(i, f) for i, f in b]
            return torch.stack([p[0] for p in pairs]), torch.stack([p[1] for p in pairs])

        batches = (_stacked(b) for b in plan)
    end = total if stop_at is None else min(total, stop_at)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=end, initial=step, desc="training", unit="step", leave=False)
    net.train()
    acc_loss, acc_n, t0, n_img = 0.0, 0, time.perf_counter(), 0
    while step < end:
        x, y = next(batches)  # both paths give collated (images, masks)
        x = x.to(device, non_blocking=True)
        y = y.to(device, non_blocking=True)
        if device.type == "cuda":
            x = x.contiguous(memory_format=torch.channels_last)
        with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
            torch.manual_seed(_seed_state(cfg.seed, step, 0x64726F70, *((ctx.rank,) if ctx.enabled else ())))
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp):
                logits = net(x)
                loss = pixel_loss(logits, y, ctx)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        step += 1
        # stays on the device: no host sync per step (under DDP: this rank's part of the global mean)
        acc_loss = acc_loss + (loss.detach() / ctx.world if ctx.enabled else loss.detach())
        acc_n += 1
        n_img += x.shape[0] * ctx.world
        if bar is not None:
            bar.update(1)
        if cfg.train.log_every and (step % cfg.train.log_every == 0 or step == total):
            dt = time.perf_counter() - t0
            if ctx.enabled:
                acc_loss = ctx.all_reduce_sum(torch.as_tensor(acc_loss, dtype=torch.float32, device=device))
            acc_loss = float(acc_loss)
            rows.append({"step": step, "epoch": (step - 1) // per_epoch, "loss": acc_loss / acc_n,
                         "lr": sched.get_last_lr()[0], "images_per_s": n_img / dt if dt > 0 else None})
            if writer:
                writer.add_scalar("train/loss", acc_loss / acc_n, step)
            acc_loss, acc_n, t0, n_img = 0.0, 0, time.perf_counter(), 0
        if main and cfg.train.eval_every and step % cfg.train.eval_every == 0 and step < total and len(val_ds):
            m = evaluate(model, val_ds, C, batch=cfg.train.batch, device=device, amp=amp)
            eval_rows.append(_eval_row(step, "val", m, names))
            log(f"step {step}: validation mIoU {m['miou']:.4f}")
            if writer:
                writer.add_scalar("val/miou", m["miou"], step)
        if step == total or (cfg.train.checkpoint_every and step % cfg.train.checkpoint_every == 0):
            save_checkpoint()
    if bar is not None:
        bar.close()
    if step < total:
        save_checkpoint()
        log(f"stopped at step {step} of {total}; run again to resume")
        ctx.barrier()
        return RunResult(out, None, step)
    if cfg.train.precise_bn:  # every rank: the same batches through SyncBN
        _precise_bn(unwrap(net), train_ds, selection, cfg, device, amp)
        log(f"batch-norm statistics recomputed over {cfg.train.precise_bn} training batches (precise BN)")
    if not main:
        metrics = ctx.broadcast_object(None)
        return RunResult(out, metrics, step)
    metrics = {"step": step, "classes": names, "selection": {s: {d: selection.count(s, d) for d in (REAL, SIM)}
                                                             for s in ("train", "val", "test")},
               "sim_share": selection.sim_share, "seed": cfg.seed, "encoder": cfg.model.encoder,
               "weights": cfg.model.weights, "final_loss": rows[-1]["loss"] if rows else None}
    for split, ds in (("val", val_ds), ("test", test_ds)):
        if len(ds) and (split == "val" or cfg.train.eval_test):
            m = evaluate(model, ds, C, batch=cfg.train.batch, device=device, amp=amp, progress=progress, desc=split)
            metrics[split] = m
            if not any(r["step"] == step and r["split"] == split for r in eval_rows):
                eval_rows.append(_eval_row(step, split, m, names))
            log(f"{split}: mIoU {m['miou']:.4f}, " + ", ".join(f"{n} IoU {v if v is None else round(v, 4)}"
                                                                 for n, v in zip(names, m["iou"])))
    save_checkpoint()
    if writer:
        writer.close()
    atomic_write_json(out / "metrics.json", _plain(metrics))
    ctx.broadcast_object(_plain(metrics))
    return RunResult(out, metrics, step)


def _precise_bn(model, train_ds, selection, cfg: RunConfig, device, amp: bool) -> None:
    """Precise BN: replace the running BN statistics (an EMA over weights that kept changing) by
    the plain average over ``precise_bn`` training batches seen with the final weights (seeded
    batches of a fresh epoch, no flips, no gradients). From-scratch models trained briefly with
    small batches otherwise collapse in eval mode."""
    import torch

    bns = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    if not bns:
        return
    saved = [b.momentum for b in bns]
    for b in bns:
        b.reset_running_stats()
        b.momentum = None  # cumulative average
    model.train()
    batches = mixed_batches(selection.train, cfg.train.batch, seed=_seed_state(cfg.seed, 0x70626E), epoch=0)
    with torch.no_grad(), torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        torch.manual_seed(_seed_state(cfg.seed, 0x70626E))
        for k, b in zip(range(cfg.train.precise_bn), batches):
            x = torch.stack([train_ds.get(i)[0] for i in b]).to(device)
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp):
                model(x)
    for b, m in zip(bns, saved):
        b.momentum = m


def _plain(o):
    if isinstance(o, dict):
        return {k: _plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_plain(v) for v in o]
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


def eval_run(run: str | os.PathLike, *, split: str = "test", data: DataConfig | None = None, progress=True) -> dict:
    """Re-evaluate a finished (or checkpointed) run on its saved selection's split."""
    import torch

    from .model import build_model

    run = Path(run)
    cj = run / "config.json"
    if not cj.is_file():
        raise ConfigError(str(run), None, "not a training run folder (no config.json)")
    cfg = RunConfig.from_dict(json.loads(cj.read_text(encoding="utf-8")), str(cj))
    if data is not None:
        cfg.data = data
    sel = Selection.load(run)
    pools = prepare_pools(cfg.data, log=lambda s: None, progress=False)
    test_dom = "test" if "test" in pools.sources else REAL
    items = [(test_dom if split == "test" else it.domain, it.key) for it in getattr(sel, split)]
    ds = SegDataset(items, pools.sources, pools.cmaps, cfg.data.size)
    names = ClassMap(cfg.data.target, [[0]]).names if len(cfg.data.target) == 1 else ["background"] + cfg.data.target
    device = _device(cfg.train.device)
    model = build_model(cfg.model.encoder, len(names), seed=cfg.seed, log=lambda s: None).to(device)
    ck = run / "checkpoint.pt"
    if not ck.is_file():
        raise ConfigError(str(run), None, "no checkpoint.pt to evaluate")
    state = _load_checkpoint(ck)
    model.load_state_dict(state["model"])
    m = evaluate(model, ds, len(names), batch=cfg.train.batch, device=device, progress=progress, desc=split)
    m["classes"] = names
    m["checkpoint"] = {"path": str(ck), "step": state.get("step"), "encoder": cfg.model.encoder}
    return m
