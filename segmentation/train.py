"""Training and evaluation of DeepLabV3+ on a sim:real mix (the reference's Publication I setup).

A run is one folder::

    RUN/config.json        the validated config (a resumed run must have the same one)
    RUN/selection.json     the mixer's file lists (+ train.txt, val.txt, test.txt)
    RUN/checkpoint.pt      model, optimiser, scaler, step, log rows, CPU thread count (atomic; written every
                           ``checkpoint_every`` steps and at the end)
    RUN/train_log.csv      step, epoch, loss, lr, images_per_s (every ``log_every`` steps)
    RUN/eval.csv           step, split, mIoU, per-class IoU (validation every ``eval_every`` steps,
                           validation + test at the end)
    RUN/metrics.json       the final metrics; its presence marks the run as finished
    RUN/train.log          what happened (encoder from scratch or from weights, skipped files...)

Config YAML (:mod:`segmentation.config`; all sections optional but ``data``)::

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
    # model.init: RUN/checkpoint.pt (or a whole-model state dict): every tensor from that file
    # (e.g. sim pretraining, then real fine-tuning); model.weights loads the encoder only
    train: {steps: 30000, batch: 8, lr: 0.0001, eval_every: 1000, checkpoint_every: 1000}
    seed: 0

Determinism: the initial weights depend on ``seed``; the batch order and flips of epoch ``e`` on
``(seed, e)`` (:func:`sim.io.mixing.mixed_batches`, so every batch keeps the mix ratio); dropout on
``(seed, step)`` through a forked torch RNG (the global generator is never seeded). On CPU a
resumed run ends with the same weights and metrics as an uninterrupted one: the checkpoint records
the CPU thread count (torch's reductions depend on it) and a resume runs with that count again.

Distributed (``torchrun --nproc_per_node K simgen seg train ...``, :mod:`sim.ddp`): every rank
builds the same global batches and loads its contiguous share of each (``train.batch`` is the
global batch and must split evenly); DDP with synchronised batch norm; the loss is the pixel sum
over the rank's share divided by the global count of labelled pixels (times K, undoing DDP's
gradient average), so the gradient is the single-process one on the global batch. Dropout masks
are drawn per rank (seeded by seed, step and rank): with ``model.dropout: 0`` K processes reach the
weights of one process (to float tolerance). Rank 0 writes every file and evaluates.
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim.checkpoint import THREADS_KEY, cpu_threads, resume_threads
from sim.errors import ConfigError
from sim.io.atomic import atomic_write_bytes, atomic_write_csv, atomic_write_json, json_bytes
from sim.io.mixing import REAL, SIM, Selection, mixed_batches
from sim.torch_io import torch_bytes, untimed, with_logged

from .config import DataConfig, ModelConfig, RunConfig, TrainConfig, load_config
from .data import IGNORE, ClassMap, SegDataset
from .metrics import confusion_matrix, evaluate, iou_from_confusion
from .pools import VAL_SEED, Pools, is_stream, make_selection, prepare_pools
from .run_files import RunLog as _Log
from .run_files import eval_row as _eval_row
from .run_files import load_run_checkpoint as _load_checkpoint
from .run_files import plain as _plain

# the config (segmentation.config), pools and selection (segmentation.pools) and metrics
# (segmentation.metrics) live in their own modules; their names stay importable from here
__all__ = ["DataConfig", "ModelConfig", "TrainConfig", "RunConfig", "load_config", "Pools", "prepare_pools",
           "train_run", "evaluate", "confusion_matrix", "iou_from_confusion", "RunResult", "pixel_loss",
           "make_selection", "VAL_SEED", "eval_run"]


def _device(name: str):
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    from sim.devices import check_device

    return torch.device(check_device(name, "train.device"))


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


def train_run(cfg: RunConfig, out: str | os.PathLike, *, pools: Pools | None = None, progress: bool = True,
              echo: bool = True, stop_at: int | None = None) -> RunResult:
    """Train (or resume, or skip when finished) one run in ``out``; see the module docstring.
    ``stop_at``: stop after this many steps as if interrupted (tests, time-sliced jobs). A resumed
    run uses the CPU thread count its checkpoint recorded (:func:`sim.checkpoint.resume_threads`);
    the caller's count is given back on return."""
    from sim.checkpoint import kept_threads

    with kept_threads():
        return _train_run(cfg, out, pools=pools, progress=progress, echo=echo, stop_at=stop_at)


def _train_run(cfg: RunConfig, out: Path, *, pools: Pools | None, progress: bool, echo: bool,
               stop_at: int | None) -> RunResult:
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
    names = ClassMap(cfg.data.target, [[0]] * len(cfg.data.target)).names
    C = len(names)
    model_log: list[str] = []  # the model is built (and model.init checked) before anything is written
    model = build_model(cfg.model.encoder, C, weights=cfg.model.weights, seed=cfg.seed, dropout=cfg.model.dropout,
                        log=model_log.append if cfg.model.init is None else (lambda line: None))  # not "from scratch"
    init = None
    if cfg.model.init is not None:
        from .model import load_model_init
        init = load_model_init(model, cfg.model.init, cfg.source,
                               what=f"a DeepLabV3+ {cfg.model.encoder} with {C} classes")
        model_log.append(f"model initialised from {init['path']} (all {init['tensors']} tensors; sha256 "
                         f"{init['sha256'][:16]}...): fine-tuning these weights")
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

    device = dist_dev or _device(cfg.train.device)
    shard = ctx.shard(cfg.train.batch, "train.batch") if ctx.enabled else slice(None)
    amp = cfg.train.amp and device.type == "cuda"
    per_epoch = len(selection.train) // cfg.train.batch
    total = cfg.train.steps if cfg.train.steps is not None else cfg.train.epochs * per_epoch
    sim_batches = None
    if is_stream(cfg.data.sim):  # fresh simulated frames in every batch (segmentation.stream_mix)
        from .stream_mix import StreamSegBatches, open_seg_stream
        sim_batches = StreamSegBatches.for_run(train_ds, cfg, total, open_seg_stream, ctx)  # each rank: its shard
    log(f"run {out}: {selection.count('train', REAL)} real + {selection.count('train', SIM)} sim training, "
        f"{selection.count('val', REAL)} + {selection.count('val', SIM)} validation, {len(selection.test)} test "
        f"images; {total} steps of batch {cfg.train.batch} at {size[0]}x{size[1]} on {device}"
        f"{f', CPU threads: {cpu_threads()}' if device.type == 'cpu' else ''}"
        f"{f' x {ctx.world} processes ({ctx.backend})' if ctx.enabled else ''}"
        f"{' (bf16 autocast)' if amp else ''}")
    for line in model_log:
        log(line)
    model = model.to(device)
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
        resume_threads(state, ck, log)  # the CPU thread count the run started with (results depend on it)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        step, rows, eval_rows = state["step"], state["rows"], state["eval_rows"]
        rows = with_logged(rows, out / "train_log.csv", "step", ("images_per_s",))  # times live in the log
        if sim_batches is not None:
            sim_batches.load_state_dict(state["stream"])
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
        atomic_write_bytes(ck, torch_bytes({  # contents-only bytes: the wall-clock rate stays in the CSV log
            "model": model.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
            "step": step, "rows": untimed(rows, ("images_per_s",)), "eval_rows": eval_rows, THREADS_KEY: cpu_threads(),
            **({"stream": sim_batches.state_dict()} if sim_batches is not None else {})}))
        atomic_write_csv(out / "train_log.csv", rows, ["step", "epoch", "loss", "lr", "images_per_s"])
        cols = ["step", "split", "images", "miou"] + [f"iou_{n}" for n in names]
        atomic_write_csv(out / "eval.csv", eval_rows, cols)

    plan = _plan(len(selection.train), selection, cfg.train.batch, cfg.seed, cfg.train.flip, step, total)
    if ctx.enabled:
        plan = (b[shard] for b in plan)
    if cfg.train.workers and sim_batches is None:
        from torch.utils.data import DataLoader
        batches = iter(DataLoader(train_ds, batch_sampler=list(plan), num_workers=cfg.train.workers,
                                  pin_memory=device.type == "cuda", persistent_workers=False))
    else:
        def _stacked(b):
            pairs = [train_ds.get(i, f) for i, f in b]
            return torch.stack([p[0] for p in pairs]), torch.stack([p[1] for p in pairs])

        batches = (_stacked(b) for b in plan)
    if sim_batches is not None:  # the stream's batches (its workers make the sim frames)
        batches = ((x[shard], y[shard]) for x, y in sim_batches)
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
               "weights": cfg.model.weights, "final_loss": rows[-1]["loss"] if rows else None,
               **({"init": init} if init else {})}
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
