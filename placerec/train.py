"""Training loop: P x K batches from pose distances, augmentation, PML loss, Adam; AMP on GPU;
an atomic checkpoint per epoch (``checkpoint_last.pt``; a re-run resumes from it and, on CPU,
ends bit-identical to an uninterrupted run: model, optimiser, sampler and augmentation RNG
states are all saved); ``log.csv`` (one row per epoch: loss, recall@1 per query and threshold);
evaluation every ``eval_every`` epochs; optional whitening/PCA learned on the training
descriptors at the end; ``model.pt`` = the final model with its config. Before that, the
batch-norm running statistics are recomputed on the training set (:func:`recompute_bn_stats`,
"precise BN"): after a short run the momentum-averaged ones lag the weights, and the eval-mode
network then scored below the untrained one for half of the seeds (issue 18 D3). The per-epoch
evaluations in ``log.csv`` use the running statistics as they are. ``train.bn_stats`` picks the
frames: ``all`` (default) the whole training set; ``real`` only the real frames of a sim:real mix
(domain id 0 of the ``batch_fn``; the test domain's statistics, AdaBN-style, but from labelled
training frames), the same as ``all`` without a mix; a sim-only run (no real training frame) is
refused rather than shown unlabeled real frames. Only the final statistics differ: the weights
are those of ``all`` bit for bit.

Distributed (``torchrun --nproc_per_node K simgen placerec train ...``, :mod:`sim.ddp`): every
rank draws the same global P x K batch (and augmentation parameters) and embeds its contiguous
share; the embeddings of all ranks are gathered with autograd and the loss is computed on the
whole global batch on every rank, so the all-reduced gradient is the single-process one (batch
norm is synchronised). The global batch must split evenly over the ranks. Rank 0 evaluates,
writes the log, checkpoints and ``model.pt``.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
import torch

from sim.errors import ConfigError
from sim.io.atomic import atomic_write_csv

from .augment import Augment
from .config import Config, config_from_dict
from .data import PKSampler, load_panoramas, positive_lists
from .evaluate import embed, evaluate_sets, recall_table
from .losses import make_loss
from .mining import HardNegativeCache
from .model import PlaceRecNet, build_model, learn_pca, learn_whitening

__all__ = ["train", "load_model", "pick_device", "load_sets", "fit_whitening", "recompute_bn_stats",
           "bn_stats_frames"]

log = logging.getLogger("placerec")


def pick_device(device) -> torch.device:
    if isinstance(device, torch.device):
        return device
    if device in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    from sim.devices import check_device

    return torch.device(check_device(device, "--device"))


def _data_kw(cfg: Config) -> dict:
    d = cfg.data
    return {"sensor": d.sensor, "channels": d.channels, "bits": d.bits, "height": d.height, "width": d.width}


def load_sets(data_dir, cfg: Config, progress: bool = True):
    """(train set, gallery set or None, {query name: set}) of a traversal dataset."""
    import sim.dataset

    ds = sim.dataset.open(data_dir)
    kw = _data_kw(cfg)
    tr = load_panoramas(ds, cfg.data.train, progress=progress, **kw)
    gal, qs = None, {}
    if cfg.data.gallery and cfg.data.gallery in ds.sequences:
        gal = load_panoramas(ds, cfg.data.gallery, progress=progress, **kw)
        names = cfg.data.queries or [s for s in ds.sequences if s not in (*cfg.data.train, cfg.data.gallery)]
        for n in names:
            qs[n] = load_panoramas(ds, n, progress=progress, **kw)
    return tr, gal, qs


def _pairs_for_whitening(positions, pos_thr, neg_thr, rng, max_pairs=20000):
    pl = positive_lists(positions, pos_thr)
    pos = np.array([(i, j) for i, v in enumerate(pl) for j in v if j > i], np.int64).reshape(-1, 2)
    if len(pos) > max_pairs:
        pos = pos[rng.choice(len(pos), max_pairs, replace=False)]
    n = len(positions)
    a = rng.integers(0, n, 4 * max(len(pos), 1000))
    b = rng.integers(0, n, len(a))
    keep = np.linalg.norm(positions[a] - positions[b], axis=1) > neg_thr
    neg = np.stack([a[keep], b[keep]], 1)[:max_pairs]
    return pos, neg


def fit_whitening(model: PlaceRecNet, desc: np.ndarray, positions: np.ndarray, kind: str, dim=None,
                  pos_thr=5.0, neg_thr=5.0, seed=0) -> None:
    if kind == "pca":
        mu, P = learn_pca(desc, dim)
    else:
        pos, neg = _pairs_for_whitening(positions, pos_thr, neg_thr, np.random.default_rng(seed))
        if len(pos) == 0 or len(neg) == 0:
            raise ConfigError(None, "model.whitening", "no matching or non-matching training pairs to learn whitening")
        # the matching-pair differences span at most min(pairs, frames - 1) dimensions: with fewer
        # than the descriptor's, a tiny shrinkage would scale the unseen directions by ~1/sqrt(1e-6)
        span = min(len(pos), len(desc) - 1)
        mu, P = learn_whitening(desc, pos, neg, dim, eps=1e-6 if span > desc.shape[1] else 1e-2)
    model.whiten.set(mu, P, kind)


def _save_atomic(obj, path: Path) -> None:
    import io

    from sim.io.atomic import atomic_write_bytes

    buf = io.BytesIO()  # the whole file in memory, then temp file + rename: a full disk leaves no half file
    torch.save(obj, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_model(path, device="cpu") -> tuple[PlaceRecNet, Config]:
    """A trained model (``model.pt`` or a ``checkpoint_*.pt``) and its config."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(str(p), None, "checkpoint not found")
    try:
        ck = torch.load(p, map_location="cpu", weights_only=False)
        cfg = config_from_dict(ck["config"], str(p))
        bb_log = logging.getLogger("placerec")
        level = bb_log.level
        bb_log.setLevel(logging.WARNING)  # the backbone's "random initialisation" line: its weights come next
        try:
            model = build_model(cfg.model, cfg.data.in_chans, seed=cfg.train.seed, weights=None)
        finally:
            bb_log.setLevel(level)
        model.load_state_dict(ck["model"])
    except ConfigError:
        raise
    except Exception as e:  # noqa: BLE001
        raise ConfigError(str(p), None, f"not a placerec checkpoint ({type(e).__name__}: {e})") from None
    hist = ck.get("history") or []
    last = hist[-1] if hist else {}
    log.info("loaded %s: %s backbone, %s pooling, trained %s epochs (%s steps), %d parameters", p,
             cfg.model.backbone, cfg.model.pool, last.get("epoch", ck.get("epoch", "?")),
             last.get("step", ck.get("step", "?")), sum(int(v.numel()) for v in model.parameters()))
    return model.to(device).eval(), cfg


def _init_netvlad(model, tr, dev, seed, n_images=64):
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(tr), min(n_images, len(tr)), replace=False)
    with torch.no_grad():
        model.eval()
        f = model.forward_features(tr.batch(idx, dev))
        local = f.permute(0, 2, 3, 1).reshape(-1, f.shape[1]).float().cpu().numpy()
        model.train()
    if len(local) > 50000:
        local = local[rng.choice(len(local), 50000, replace=False)]
    model.pool.init_from_features(local, seed=seed)


@torch.no_grad()
def recompute_bn_stats(model, pset, batch: int, device, ctx=None, seed: int = 0, max_batches: int = 200) -> int:
    """Precise BN: reset every batch-norm layer's running mean/var and set them to the average
    over global batches of ``batch`` frames of ``pset`` (seeded order, no augmentation, at most
    ``max_batches``), forwarded in train mode. Under torchrun each rank forwards its share of every
    batch (synchronised BN: the statistics of one process). Returns the number of batches used."""
    bns = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    world = ctx.world if ctx is not None and ctx.enabled else 1
    b = min(max(world, int(batch) - int(batch) % world), len(pset) - len(pset) % world)
    if not bns or b < world or b == 0:
        return 0
    order = np.random.default_rng(seed).permutation(len(pset))
    chunks = [order[i:i + b] for i in range(0, len(pset) - b + 1, b)][:max_batches]
    momenta, was = [m.momentum for m in bns], model.training
    for m in bns:
        m.reset_running_stats()
        m.momentum = None  # cumulative average
    model.train()
    try:
        for c in chunks:
            sl = ctx.shard(len(c), "batch (precise BN)") if world > 1 else slice(None)
            model(pset.batch(c[sl], device), whiten=False)
    finally:
        for m, mom in zip(bns, momenta):
            m.momentum = mom
        model.train(was)
    return len(chunks)


def bn_stats_frames(cfg: Config, domains) -> np.ndarray | None:
    """Indices of the training frames the final BN statistics come from (``train.bn_stats``):
    None for all of them (``all``, or no mix: ``domains`` None); ``real``: the frames of domain
    id 0 (:data:`placerec.mix.DOMAIN_IDS`). Refuses ``real`` when no training frame is real."""
    if cfg.train.bn_stats == "all" or domains is None:
        return None
    real = np.flatnonzero(np.asarray(domains) == 0)
    if len(real) == 0:
        raise ConfigError(cfg.source, "train.bn_stats", "expected all for a sim-only run (no real training "
                          "frame: real statistics would need unlabeled real frames), got 'real'")
    return real


def train(data, cfg: Config | dict | None = None, out="out/placerec_train", *, device=None, progress=True,
          stop_after_epoch: int | None = None, sets=None, eval_figures: bool = False, batch_fn=None) -> dict:
    """Train on ``data`` (a traversal dataset folder) with ``cfg``; returns a summary dict.

    ``stop_after_epoch`` stops after that epoch (as if interrupted; a re-run resumes).
    ``sets``: pre-loaded (train, gallery, queries) to skip reading the dataset.
    ``batch_fn``: a callable ``() -> (indices, domain ids or None)`` drawing each global batch
    instead of the P x K sampler (sim:real mixing, :mod:`placerec.mix`); it must have
    ``state_dict`` / ``load_state_dict``. Under torchrun the run is distributed (module docstring).
    """
    from sim.ddp import init_distributed, wrap_model

    cfg = cfg if isinstance(cfg, Config) else config_from_dict(cfg)
    out = Path(out)  # made only once everything is checked (a refused run leaves no folder)
    ctx, dev = init_distributed("auto" if device is None else str(device))
    dev = dev or pick_device(device)
    main = ctx.is_main
    progress = progress and main
    tc = cfg.train
    tr, gal, qs = sets if sets is not None else load_sets(data, cfg, progress)
    if cfg.sim is not None and batch_fn is None:  # streamed sim frames in every batch (placerec.stream_mix)
        from .stream_mix import streaming_sampler
        tr, batch_fn = streaming_sampler(tr, cfg, ctx)  # each rank makes its shard of the stream
    domains = getattr(batch_fn, "domains", None)  # None without a mix: every frame counts as real
    if batch_fn is not None and domains is None and cfg.train.bn_stats != "all":
        raise ConfigError(cfg.source, "train.bn_stats", f"expected all: this batch sampler gives no domain ids, "
                          f"got {cfg.train.bn_stats!r}")
    bn_idx = bn_stats_frames(cfg, domains)  # checked before anything is written
    pos_thr, neg_thr = cfg.data.pos_threshold_m, cfg.data.neg_threshold_m
    model = build_model(cfg.model, tr.in_chans, seed=tc.seed, source=cfg.source).to(dev)
    if cfg.model.weights is None:
        log.info("training from random initialisation")
    if tc.optimizer == "sgd":
        opt = torch.optim.SGD(model.parameters(), lr=tc.lr, momentum=0.9, weight_decay=tc.weight_decay)
    else:
        opt = torch.optim.Adam(model.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
    amp = bool(tc.amp and dev.type == "cuda")
    scaler = torch.amp.GradScaler("cuda", enabled=amp)
    loss_fn = make_loss(cfg.loss, pos_thr, neg_thr)
    cache = HardNegativeCache(tr.positions, neg_thr, cfg.batch.refresh_every) if cfg.batch.hard_negatives else None
    if batch_fn is None:
        sampler = PKSampler(positive_lists(tr.positions, pos_thr), cfg.batch.P, cfg.batch.K, seed=tc.seed,
                            hard_negatives=cfg.batch.hard_negatives, cache=cache)
        draw = lambda: (sampler.sample(), None)  # noqa: E731
    else:
        sampler, draw = batch_fn, batch_fn
        if cache is not None:
            if not hasattr(batch_fn, "attach_cache"):
                raise ConfigError(cfg.source, "batch.hard_negatives", "this batch sampler takes no hard negatives")
            batch_fn.attach_cache(cache, cfg.batch.hard_negatives)
    aug = Augment(cfg.augment, torch.Generator().manual_seed(tc.seed + 1))
    ck_path = out / "checkpoint_last.pt"
    start_epoch, step, history = 0, 0, []
    if ck_path.is_file():
        from sim.checkpoint import load_checkpoint

        ck = load_checkpoint(ck_path, required="config", restart="restart the run from its start",
                             not_ours="not a placerec checkpoint; delete it or use another --out")
        if ck["config"] != cfg.to_dict():
            raise ConfigError(str(ck_path), None, "this folder holds a run with another config; use another --out")
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        scaler.load_state_dict(ck["scaler"])
        sampler.load_state_dict(ck["sampler"])
        aug.g.set_state(ck["augment_rng"])
        if cache is not None and ck.get("cache"):
            cache.load_state_dict(ck["cache"])
        start_epoch, step, history = ck["epoch"], ck["step"], ck["history"]
        log.info("resumed from %s at epoch %d", ck_path, start_epoch)
    elif cfg.model.pool == "netvlad":
        _init_netvlad(model, tr, dev, tc.seed)
    if main:
        out.mkdir(parents=True, exist_ok=True)
    # = model in one process; DDP with SyncBN under torchrun (same Parameter objects: opt still holds them)
    net = wrap_model(model, ctx, dev)
    thresholds = cfg.test_thresholds()
    fields = ["epoch", "step", "loss", "seconds"] + [f"{q}_r@1_{t:g}m" for q in qs for t in thresholds]
    for epoch in range(start_epoch, tc.epochs):
        t0 = time.time()
        net.train()
        losses = []
        it = range(tc.steps_per_epoch)
        if progress:
            from tqdm import tqdm
            it = tqdm(it, desc=f"epoch {epoch + 1}/{tc.epochs}", unit="step", leave=False)
        for _ in it:
            if cache is not None and cache.due(step):
                cache.refresh(embed(model, tr, tc.batch_size_eval, dev, amp=amp), step)
                model.train()
            idx, dom = draw()
            sl = ctx.shard(len(idx), "batch (P x K + hard negatives)") if ctx.enabled else slice(None)
            x = tr.batch(idx[sl], dev)
            if aug.enabled:
                x = aug.apply(x, aug.draw(len(idx), *x.shape[-2:])[sl])
            with torch.autocast(dev.type, enabled=amp):
                emb = ctx.gather_cat(net(x, whiten=False).float())
            pos_t = torch.from_numpy(tr.positions[idx])
            loss = loss_fn(emb, pos_t) if dom is None else loss_fn(emb, pos_t, domains=torch.as_tensor(dom))
            opt.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            scaler.step(opt)
            scaler.update()
            losses.append(float(loss.detach()))
            step += 1
            if progress:
                it.set_postfix(loss=f"{np.mean(losses[-20:]):.4f}")
        row = {"epoch": epoch + 1, "step": step, "loss": float(np.mean(losses)), "seconds": round(time.time() - t0, 2)}
        if not main:  # rank 0 evaluates, logs and checkpoints
            history.append(row)
            if stop_after_epoch is not None and epoch + 1 >= stop_after_epoch and epoch + 1 < tc.epochs:
                return {"stopped": epoch + 1, "history": history, "out": out, "rank": ctx.rank}
            continue
        if gal is not None and qs and ((tc.eval_every and (epoch + 1) % tc.eval_every == 0) or epoch + 1 == tc.epochs):
            res = evaluate_sets(model, gal, qs, ns=[1], thresholds=thresholds, batch_size=tc.batch_size_eval,
                                device=dev)
            for q, e in res["queries"].items():
                for a, t in enumerate(thresholds):
                    row[f"{q}_r@1_{t:g}m"] = round(float(e["recall"][a, 0]), 4)
            model.train()
        history.append(row)
        atomic_write_csv(out / "log.csv", history, fields)
        _save_atomic({"model": model.state_dict(), "optimizer": opt.state_dict(), "scaler": scaler.state_dict(),
                      "sampler": sampler.state_dict(), "augment_rng": aug.g.get_state(),
                      "cache": cache.state_dict() if cache is not None else None, "epoch": epoch + 1, "step": step,
                      "history": history, "config": cfg.to_dict()}, ck_path)
        log.info("epoch %d: loss %.4f", epoch + 1, row["loss"])
        if stop_after_epoch is not None and epoch + 1 >= stop_after_epoch and epoch + 1 < tc.epochs:
            return {"stopped": epoch + 1, "history": history, "out": out}
    bn_set = tr if bn_idx is None else tr.subset(bn_idx.tolist())  # train.bn_stats
    recompute_bn_stats(model, bn_set, cfg.batch.P * cfg.batch.K, dev, ctx, tc.seed)  # every rank: sync BN
    if not main:
        ctx.barrier()  # rank 0 has written model.pt
        return {"history": history, "out": out, "model": model, "rank": ctx.rank}
    if cfg.model.whitening != "none":
        desc = embed(model, tr, tc.batch_size_eval, dev, amp=amp)
        fit_whitening(model, desc, tr.positions, cfg.model.whitening, cfg.model.whitening_dim, pos_thr, neg_thr, tc.seed)
    _save_atomic({"model": model.state_dict(), "config": cfg.to_dict(), "history": history}, out / "model.pt")
    summary = {"history": history, "out": out, "model": model}
    ctx.barrier()
    if gal is not None and qs:
        res = evaluate_sets(model, gal, qs, ns=cfg.eval.recall_n, thresholds=thresholds,
                            batch_size=tc.batch_size_eval, device=dev, approximate=cfg.eval.approximate,
                            out=out / "eval", figures=eval_figures)
        summary["eval"] = res
        rows = [(q, "trained", e["recall"][:, 0]) for q, e in res["queries"].items()]
        summary["table"] = recall_table(rows, thresholds)
    return summary
