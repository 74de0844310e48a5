"""Training loop: P x K batches from pose distances, augmentation, PML loss, Adam; AMP on GPU;
an atomic checkpoint per epoch (``checkpoint_last.pt``; a re-run resumes from it and, on CPU,
ends bit-identical to an uninterrupted run: model, optimiser, sampler and augmentation RNG
states are all saved, and the CPU thread count, which a resume uses again); ``log.csv`` (one row
per epoch: loss, recall@1 per query and threshold);
evaluation every ``eval_every`` epochs; optional whitening/PCA learned on the training
descriptors at the end; ``model.pt`` = the final model with its config. Before that, the
batch-norm running statistics are recomputed on the training set (:func:`recompute_bn_stats`,
"precise BN"): after a short run the momentum-averaged ones lag the weights, and the eval-mode
network then scored below the untrained one for half of the seeds (issue 18 D3). The per-epoch
evaluations in ``log.csv`` use the running statistics as they are. ``train.bn_stats`` picks the
frames: ``all`` (default) the whole training set; ``real`` only the real frames of a sim:real mix
(domain id 0 of the ``batch_fn``; the test domain's statistics, AdaBN-style, but from labelled
training frames), the same as ``all`` without a mix, refused for a sim-only run (no real training
frame); ``real-unlabeled`` the images of the real dataset's training frames handed in as
``unlabeled`` (AdaBN for sim-only runs: poses removed before training sees them,
:func:`unlabeled_frames`). Only the final statistics differ: the weights are those of ``all``
bit for bit.

Distributed (``torchrun --nproc_per_node K simgen placerec train ...``, :mod:`sim.ddp`): every
rank draws the same global P x K batch (and augmentation parameters) and embeds its contiguous
share; the embeddings of all ranks are gathered with autograd and the loss is computed on the
whole global batch on every rank, so the all-reduced gradient is the single-process one (batch
norm is synchronised). The global batch must split evenly over the ranks. Rank 0 evaluates,
writes the log, checkpoints and ``model.pt``.
"""
from __future__ import annotations

import contextlib
import logging
import time
from pathlib import Path

import numpy as np
import torch

from sim.errors import ConfigError
from sim.io.atomic import atomic_write_csv

from .augment import Augment
from .config import Config, config_from_dict
from .data import PanoramaSet, PKSampler, check_sequence, load_panoramas, positive_lists
from .evaluate import embed, evaluate_sets, recall_table
from .losses import make_loss
from .mining import HardNegativeCache
from .model import PlaceRecNet, build_model, check_panoramas, learn_pca, learn_whitening

__all__ = ["train", "load_model", "pick_device", "load_sets", "check_sequences", "fit_whitening",
           "recompute_bn_stats", "bn_chunks", "bn_stats_frames", "unlabeled_frames"]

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


def check_sequences(ds, cfg: Config) -> list[str]:
    """Refuse a ``data.train`` / ``data.gallery`` / ``data.queries`` name that the dataset ``ds``
    does not hold, before anything is trained (a misspelt gallery used to train a whole run and
    then skip evaluation); ``data.gallery: null`` (or "") trains without evaluation. Returns the
    query names (default: every sequence neither trained on nor the gallery; none without one)."""
    d = cfg.data
    for k, s in enumerate(d.train):
        check_sequence(ds, s, f"data.train[{k}]", cfg.source)
    for k, q in enumerate(d.queries):
        check_sequence(ds, q, f"data.queries[{k}]", cfg.source)
    if not d.gallery:
        return []
    check_sequence(ds, d.gallery, "data.gallery", cfg.source, or_else="null (train without evaluation)")
    return list(d.queries) or [s for s in ds.sequences if s not in (*d.train, d.gallery)]


def load_sets(data_dir, cfg: Config, progress: bool = True):
    """(train set, gallery set or None, {query name: set}) of a traversal dataset."""
    import sim.dataset

    ds = sim.dataset.open(data_dir)
    names = check_sequences(ds, cfg)
    kw = _data_kw(cfg)
    tr = load_panoramas(ds, cfg.data.train, progress=progress, **kw)
    gal, qs = None, {}
    if cfg.data.gallery:
        gal = load_panoramas(ds, cfg.data.gallery, progress=progress, **kw)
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


def _timeless(history: list[dict]) -> list[dict]:
    """The history as stored in checkpoints and ``model.pt``: without the wall-clock ``seconds``
    (they live in ``log.csv``), so the same seed and config give the same file bytes."""
    from sim.torch_io import untimed

    return untimed(history, ("seconds",))


def _save_atomic(obj, path: Path) -> None:
    from sim.io.atomic import atomic_write_bytes
    from sim.torch_io import torch_bytes

    # the whole file in memory, then temp file + rename: a full disk leaves no half file
    atomic_write_bytes(path, torch_bytes(obj))


def load_model(path, device="cpu") -> tuple[PlaceRecNet, Config]:
    """A trained model (``model.pt`` or a ``checkpoint_*.pt``) and its config."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(str(p), None, "checkpoint not found")
    try:
        ck = torch.load(p, map_location="cpu", weights_only=False)
        cfg = config_from_dict(ck["config"], str(p))
        from .backbones import held_back
        with held_back():  # the backbone's "random initialisation" line: its weights come next
            model = build_model(cfg.model, cfg.data.in_chans, seed=cfg.train.seed, weights=None)
        model.load_state_dict(ck["model"])
    except ConfigError:
        raise
    except Exception as e:  # noqa: BLE001
        first = (str(e).strip().splitlines() or [""])[0][:200]
        raise ConfigError(str(p), None, f"not a placerec checkpoint ({type(e).__name__}: {first})") from None
    hist = ck.get("history") or []
    last = hist[-1] if hist else {}
    log.info("loaded %s: %s backbone, %s pooling, trained %s epochs (%s steps), %d parameters", p,
             cfg.model.backbone, cfg.model.pool, last.get("epoch", ck.get("epoch", "?")),
             last.get("step", ck.get("step", "?")), sum(int(v.numel()) for v in model.parameters()))
    return model.to(device).eval(), cfg


def _init_netvlad(model, tr, dev, seed, n_images=64, source=None):
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(tr), min(n_images, len(tr)), replace=False)
    with torch.no_grad():
        model.eval()
        f = model.forward_features(tr.batch(idx, dev))
        local = f.permute(0, 2, 3, 1).reshape(-1, f.shape[1]).float().cpu().numpy()
        model.train()
    if len(local) > 50000:
        local = local[rng.choice(len(local), 50000, replace=False)]
    if len(local) < model.pool.clusters:  # before anything is written (k-means needs a point per centre)
        raise ConfigError(source, "model.netvlad_clusters", f"expected at most {len(local)} (the local features of "
                          f"the {len(idx)} training images k-means starts from), got {model.pool.clusters}")
    model.pool.init_from_features(local, seed=seed)


def bn_chunks(n: int, batch: int, seed: int = 0, max_batches: int = 200, min_size: int = 1) -> list[np.ndarray]:
    """The precise-BN batches over ``n`` frames: a seeded permutation split into
    ``ceil(n / batch)`` chunks of nearly equal size (sizes differ by at most one, each <= ``batch``),
    so every frame is used once. At most ``max_batches`` chunks (beyond ``max_batches * batch``
    frames the first ones of the permutation are used) and, with ``min_size`` (the world size
    under torchrun: every rank gets a frame of every chunk; ``batch`` is raised to it) at most
    ``n // min_size`` chunks; none when ``n < min_size``."""
    min_size, n = max(1, int(min_size)), int(n)
    batch = max(int(batch), min_size)
    k = min(-(-n // batch), int(max_batches), n // min_size)
    if k <= 0:
        return []
    order = np.random.default_rng(seed).permutation(n)[:min(n, k * batch)]
    return np.array_split(order, k)


def _rank_share(n: int, ctx) -> slice:
    """This rank's contiguous share of ``n`` items, the shares differing by at most one (sync BN
    weighs each rank by its count, so an uneven split gives the one-process statistics)."""
    lo, hi = (ctx.rank * n) // ctx.world, ((ctx.rank + 1) * n) // ctx.world
    return slice(lo, hi)


@torch.no_grad()
def recompute_bn_stats(model, pset, batch: int, device, ctx=None, seed: int = 0, max_batches: int = 200) -> int:
    """Precise BN: reset every batch-norm layer's running mean/var and set them to the average
    (each batch weighted equally: ``momentum=None``) over the batches of :func:`bn_chunks` (every
    frame of ``pset`` once, seeded order, no augmentation, batches of nearly equal size <= ``batch``),
    forwarded in train mode. Under torchrun each rank forwards its share of every batch (shares
    differ by at most one frame; synchronised BN: the statistics of one process, the same batches
    as in one process). Returns the number of batches used."""
    bns = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    world = ctx.world if ctx is not None and ctx.enabled else 1
    chunks = bn_chunks(len(pset), batch, seed, max_batches, min_size=world)
    if not bns or not chunks:
        return 0
    momenta, was = [m.momentum for m in bns], model.training
    for m in bns:
        m.reset_running_stats()
        m.momentum = None  # cumulative average
    model.train()
    try:
        for c in chunks:
            sl = _rank_share(len(c), ctx) if world > 1 else slice(None)
            model(pset.batch(c[sl], device), whiten=False)
    finally:
        for m, mom in zip(bns, momenta):
            m.momentum = mom
        model.train(was)
    return len(chunks)


def bn_stats_frames(cfg: Config, domains) -> np.ndarray | None:
    """Indices of the training frames the final BN statistics come from (``train.bn_stats``):
    None for all of them (``all``, or no mix: ``domains`` None) and for ``real-unlabeled`` (those
    come from outside the training set: :func:`unlabeled_frames`); ``real``: the frames of domain
    id 0 (:data:`placerec.mix.DOMAIN_IDS`). Refuses ``real`` when no training frame is real."""
    if cfg.train.bn_stats in ("all", "real-unlabeled") or domains is None:
        return None
    real = np.flatnonzero(np.asarray(domains) == 0)
    if len(real) == 0:
        raise ConfigError(cfg.source, "train.bn_stats", "expected all or real-unlabeled for a sim-only run (no "
                          "real training frame; real-unlabeled takes the real frames' images only), got 'real'")
    return real


def unlabeled_frames(ps: PanoramaSet) -> PanoramaSet:
    """The frames of ``ps`` without their labels, for ``train.bn_stats: real-unlabeled`` (AdaBN):
    the images (shared, not copied), sequence names and ids; positions and timestamps NaN. The
    poses of ``ps`` are never read, so nothing downstream can use them."""
    n = len(ps.images)
    return PanoramaSet(ps.images, np.full((n, 3), np.nan), np.full(n, np.nan), list(ps.sequences), list(ps.ids),
                       ps.channels, ps.source)


def train(data, cfg: Config | dict | None = None, out="out/placerec_train", *, device=None, progress=True,
          stop_after_epoch: int | None = None, sets=None, eval_figures: bool = False, batch_fn=None,
          unlabeled: PanoramaSet | None = None, size_checked: tuple | None = None, init_weights=None) -> dict:
    """Train on ``data`` (a traversal dataset folder) with ``cfg``; returns a summary dict.

    ``stop_after_epoch`` stops after that epoch (as if interrupted; a re-run resumes).
    ``sets``: pre-loaded (train, gallery, queries) to skip reading the dataset.
    ``batch_fn``: a callable ``() -> (indices, domain ids or None)`` drawing each global batch
    instead of the P x K sampler (sim:real mixing, :mod:`placerec.mix`); it must have
    ``state_dict`` / ``load_state_dict``. ``unlabeled``: real frames whose images alone give the
    final BN statistics (``train.bn_stats: real-unlabeled``; :func:`unlabeled_frames`), required
    by that option and used by no other. ``size_checked``: the (C, H, W) panorama size the caller
    has already checked against the backbone (:func:`placerec.model.check_panoramas`, e.g. the
    CLI before making the run folder): not built again for that size. ``init_weights``: the
    ``train.init`` file as the caller already read and checked it
    (:func:`placerec.init_weights.validate_init`): not read again. Under torchrun the run is
    distributed (module docstring). A resumed run uses the CPU thread count its checkpoint recorded
    (:func:`sim.checkpoint.resume_threads`); the caller's count is given back on return.
    """
    from sim.checkpoint import kept_threads

    with kept_threads():
        return _train(data, cfg, out, device=device, progress=progress, stop_after_epoch=stop_after_epoch, sets=sets,
                      eval_figures=eval_figures, batch_fn=batch_fn, unlabeled=unlabeled, size_checked=size_checked,
                      init_weights=init_weights)


def _train(data, cfg, out, *, device, progress, stop_after_epoch, sets, eval_figures, batch_fn, unlabeled,
           size_checked, init_weights) -> dict:
    from sim.checkpoint import THREADS_KEY, cpu_threads, resume_threads
    from sim.ddp import init_distributed, wrap_model

    cfg = cfg if isinstance(cfg, Config) else config_from_dict(cfg)
    out = Path(out)  # made only once everything is checked (a refused run leaves no folder)
    ctx, dev = init_distributed("auto" if device is None else str(device))
    dev = dev or pick_device(device)
    main = ctx.is_main
    progress = progress and main
    tc = cfg.train
    if cfg.train.bn_stats == "real-unlabeled" and unlabeled is None:
        raise ConfigError(cfg.source, "train.bn_stats", "expected all or real: real-unlabeled takes the real "
                          "dataset's training frames of a sim:real mix (placerec sweep-mix, demo-mix), this run has "
                          "none, got 'real-unlabeled'")
    tr, gal, qs = sets if sets is not None else load_sets(data, cfg, progress)
    if cfg.sim is not None and batch_fn is None:  # streamed sim frames in every batch (placerec.stream_mix)
        from .stream_mix import streaming_sampler
        tr, batch_fn = streaming_sampler(tr, cfg, ctx)  # each rank makes its shard of the stream
    domains = getattr(batch_fn, "domains", None)  # None without a mix: every frame counts as real
    if batch_fn is not None and domains is None and cfg.train.bn_stats == "real":
        raise ConfigError(cfg.source, "train.bn_stats", f"expected all: this batch sampler gives no domain ids, "
                          f"got {cfg.train.bn_stats!r}")
    bn_idx = bn_stats_frames(cfg, domains)  # checked before anything is written
    if size_checked is None or tuple(size_checked) != tuple(tr.images.shape[1:]):
        check_panoramas(cfg, tr.images.shape)  # a size the backbone can take (one line, not a pooling traceback)
    if batch_fn is None and cfg.batch.K > len(tr):  # K frames per place: 10**9 drew 10**9 positives per anchor
        raise ConfigError(cfg.source, "batch.K", f"expected at most {len(tr)} (the training frames), got {cfg.batch.K}")
    pos_thr, neg_thr = cfg.data.pos_threshold_m, cfg.data.neg_threshold_m
    from .backbones import held_back
    with held_back() if cfg.train.init is not None else contextlib.nullcontext():  # the init file's weights next
        model = build_model(cfg.model, tr.in_chans, seed=tc.seed, source=cfg.source).to(dev)
    if cfg.model.weights is None and cfg.train.init is None:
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
                            hard_negatives=cfg.batch.hard_negatives, cache=cache, source=cfg.source)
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
        if cfg.train.init is not None and cfg.train.init_sha256 is None:  # the init file's sha256 this run recorded
            from .init_weights import with_init_sha
            cfg = with_init_sha(cfg, (ck["config"].get("train") or {}).get("init_sha256"))
        if ck["config"] != cfg.to_dict():
            raise ConfigError(str(ck_path), None, "this folder holds a run with another config; use another --out")
        resume_threads(ck, ck_path, log.info)  # the CPU thread count the run started with (results depend on it)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        scaler.load_state_dict(ck["scaler"])
        sampler.load_state_dict(ck["sampler"])
        aug.g.set_state(ck["augment_rng"])
        if cache is not None and ck.get("cache"):
            cache.load_state_dict(ck["cache"])
        from sim.torch_io import with_logged

        start_epoch, step = ck["epoch"], ck["step"]
        history = with_logged(ck["history"], out / "log.csv", "epoch", ("seconds",))  # times live in the log
        log.info("resumed from %s at epoch %d", ck_path, start_epoch)
    elif cfg.train.init is not None:  # another run's weights (train.init); optimizer, step, sampler start fresh
        from .init_weights import apply_init, check_init, read_init, with_init_sha
        same = init_weights is not None and init_weights.path == str(Path(cfg.train.init))
        init = init_weights if same else read_init(cfg)  # (the caller's read, when it read this file)
        check_init(init, model, cfg)  # before the run folder is made
        apply_init(init, model)
        cfg = with_init_sha(cfg, init.sha256)  # recorded in every checkpoint and model.pt
    elif cfg.model.pool == "netvlad":
        _init_netvlad(model, tr, dev, tc.seed, source=cfg.source)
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
                      "history": _timeless(history), "config": cfg.to_dict(), THREADS_KEY: cpu_threads()}, ck_path)
        log.info("epoch %d: loss %.4f", epoch + 1, row["loss"])
        if stop_after_epoch is not None and epoch + 1 >= stop_after_epoch and epoch + 1 < tc.epochs:
            return {"stopped": epoch + 1, "history": history, "out": out}
    if cfg.train.bn_stats == "real-unlabeled":  # AdaBN: real images, never their poses
        bn_set = unlabeled
    else:
        bn_set = tr if bn_idx is None else tr.subset(bn_idx.tolist())  # train.bn_stats
    recompute_bn_stats(model, bn_set, cfg.batch.P * cfg.batch.K, dev, ctx, tc.seed)  # every rank: sync BN
    if not main:
        ctx.barrier()  # rank 0 has written model.pt
        return {"history": history, "out": out, "model": model, "rank": ctx.rank}
    if cfg.model.whitening != "none":
        desc = embed(model, tr, tc.batch_size_eval, dev, amp=amp)
        fit_whitening(model, desc, tr.positions, cfg.model.whitening, cfg.model.whitening_dim, pos_thr, neg_thr, tc.seed)
    _save_atomic({"model": model.state_dict(), "config": cfg.to_dict(), "history": _timeless(history)},
                 out / "model.pt")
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
