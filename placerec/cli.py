"""``simgen placerec train | eval | embed``: a short YAML config plus a few arguments.

    simgen placerec train --data DIR --config cfg.yaml [--out DIR] [--device cuda]
    simgen placerec eval --checkpoint OUT/model.pt --gallery DIR --query DIR [--query DIR2 ...]
    simgen placerec embed --checkpoint OUT/model.pt --data DIR --out emb.npy [--sequence NAME]
    simgen placerec sweep-mix --real DIR --sim DIR --sim-share 0,0.25,0.5,0.75 --seeds 3 [--config cfg.yaml]
    simgen placerec demo [--scenario dr-town] [--split val]   # the sweep on a stand-in real domain, CPU

``--gallery`` / ``--query`` take a dataset folder, optionally ``DIR:SEQUENCE`` to pick one
traversal of it (e.g. ``out/town:gallery``). Errors are :class:`sim.errors.ConfigError` lines.
"""
from __future__ import annotations

import contextlib
import logging
import math
from pathlib import Path

from sim.errors import ConfigError

__all__ = ["register", "parse_set"]


def parse_set(spec: str):
    """``DIR`` or ``DIR:SEQUENCE`` -> (dir, sequence or None)."""
    p = Path(spec)
    if p.is_dir() or ":" not in spec:
        return spec, None
    d, s = spec.rsplit(":", 1)
    return d, s or None


def _log():
    logging.basicConfig(level=logging.INFO, format="placerec: %(message)s")
    logging.getLogger("faiss").setLevel(logging.WARNING)  # its "Loading faiss with AVX2" lines


def cmd_train(a):
    from .config import load_config
    from .train import train

    _log()
    cfg = load_config(a.config)
    from sim.devices import check_device

    check_device(a.device, "--device")
    if a.weights:
        cfg.model.weights = a.weights
    if a.epochs is not None:  # 0 and negatives refused (not "if a.epochs:", which ignored a 0)
        if a.epochs < 1:
            raise ConfigError(None, "--epochs", f"expected an integer >= 1, got {a.epochs}")
        cfg.train.epochs = a.epochs
    from sim.ddp import world_from_env
    from sim.io.outdir import check_out, run_folder

    rank0 = world_from_env()[0] == 0
    check_out(a.out, command="placerec train", own=_own_run, overwrite=a.overwrite)  # the cheap check first
    init = None
    if cfg.train.init is not None and not (Path(a.out) / "checkpoint_last.pt").is_file():  # resuming never reads it
        from .init_weights import validate_init
        init = validate_init(cfg, cfg.data.in_chans)  # train.init: the file, its backbone and tensor shapes
    size = _check_size(a.data, cfg)  # sequences and panorama size, before the run folder is made
    with run_folder(a.out, "placerec train", own=_own_run, overwrite=a.overwrite, lock=rank0) as where:
        s = train(a.data, cfg, where, device=a.device, progress=not a.quiet, eval_figures=True, size_checked=size,
                  init_weights=init)
    if s.get("rank", 0) != 0:  # torchrun: rank 0 reports
        return 0
    if "table" in s:
        print(s["table"])
    print(f"model: {Path(a.out) / 'model.pt'}")
    return 0


def _numbers(text: str, flag: str, conv, ok, expected: str) -> list:
    """The comma-separated values of ``flag`` (``conv``: int or float), each passing ``ok``; else
    one :class:`ConfigError` line naming the flag."""
    try:
        vals = [conv(p) for p in str(text).split(",") if p.strip()]
    except ValueError:
        vals = []
    if not vals or not all(ok(v) for v in vals):
        raise ConfigError(None, flag, f"expected {expected}, got {text!r}")
    return vals


def _check_size(data, cfg) -> tuple:
    """Refuse sequence names the dataset does not hold and, from the first training frame, a
    panorama size the backbone cannot take; returns the checked (C, H, W) (``train`` skips it)."""
    import sim.dataset

    from .data import load_panoramas
    from .model import check_panoramas
    from .train import check_sequences

    ds = sim.dataset.open(data)
    check_sequences(ds, cfg)
    c = cfg.data
    one = load_panoramas(ds, c.train, sensor=c.sensor, channels=c.channels, bits=c.bits, height=c.height,
                         width=c.width, progress=False, limit=1)
    check_panoramas(cfg, one.images.shape)
    return tuple(one.images.shape[1:])


def _own_run(p: Path) -> bool:
    """A placerec run folder (resumable): a checkpoint or the final model is there."""
    return (p / "checkpoint_last.pt").is_file() or (p / "model.pt").is_file()


def _own_eval(p: Path) -> bool:
    return (p / "recall.csv").is_file() or (p / "gallery_embeddings.npy").is_file()


def _own_sweep(p: Path) -> bool:
    return (p / "sweep.json").is_file()


def _load(spec, cfg, progress, checkpoint=None):
    """The panoramas of ``spec`` as the checkpoint's config reads them (its backbone must take them)."""
    from .data import load_panoramas
    d, s = parse_set(spec)
    from .model import check_panoramas

    c = cfg.data
    ps = load_panoramas(d, s, sensor=c.sensor, channels=c.channels, bits=c.bits, height=c.height, width=c.width,
                        progress=progress)
    check_panoramas(cfg, ps.images.shape, source=checkpoint)
    return ps


def cmd_eval(a):
    from .evaluate import evaluate_sets, recall_table
    from .train import load_model, pick_device

    from sim.io.outdir import check_out, run_folder

    _log()
    thr = _numbers(a.thresholds, "--thresholds", float, lambda t: math.isfinite(t) and t > 0,
                   "comma-separated distances > 0 m") if a.thresholds else None
    ns = _numbers(a.n, "--n", int, lambda n: n >= 1, "comma-separated integers >= 1") if a.n else None
    if a.loop_radius is not None and not (math.isfinite(a.loop_radius) and a.loop_radius > 0):
        raise ConfigError(None, "--loop-radius", f"expected a distance > 0 m, got {a.loop_radius}")
    if a.min_gap_s is not None and not (math.isfinite(a.min_gap_s) and a.min_gap_s >= 0):
        raise ConfigError(None, "--min-gap-s", f"expected a time >= 0 s, got {a.min_gap_s}")
    if a.out is not None:
        check_out(a.out, command="placerec eval", own=_own_eval, overwrite=a.overwrite)
    dev = pick_device(a.device)
    model, cfg = load_model(a.checkpoint, dev)
    thr = thr or cfg.test_thresholds()
    ns = ns or cfg.eval.recall_n
    gal = _load(a.gallery, cfg, not a.quiet, a.checkpoint)
    qs = {}
    for q in a.query:
        d, s = parse_set(q)
        qs[s or Path(d).name] = _load(q, cfg, not a.quiet, a.checkpoint)
    with (run_folder(a.out, "placerec eval", own=_own_eval, overwrite=a.overwrite) if a.out is not None
          else contextlib.nullcontext()) as where:
        res = evaluate_sets(model, gal, qs, ns=ns, thresholds=thr, device=dev, approximate=a.approximate,
                            out=where, figures=a.out is not None, progress=not a.quiet,
                            min_gap_s=a.min_gap_s, loop_radius=a.loop_radius)
    for b, n in enumerate(ns):
        rows = [(q, Path(a.checkpoint).parent.name or "model", e["recall"][:, b]) for q, e in res["queries"].items()]
        print(recall_table(rows, thr, n))
    for q, e in res["queries"].items():
        L = e["loop"]
        print(f"{q}: loop closure AP {L['ap']:.3f}, F1max {L['f1max']:.3f} at feature distance "
              f"{L['f1max_threshold']:.3f} ({L['loops']} loop queries of {len(e['top1_distance'])})")
    return 0


def cmd_embed(a):
    import numpy as np

    from .evaluate import embed
    from .train import load_model, pick_device

    from sim.io.atomic import atomic_save_npy
    from sim.io.outdir import check_out, claimed

    out = Path(a.out)
    if out.suffix != ".npy":
        out = out.with_name(out.name + ".npy")  # as np.save names it
    pos = out.with_name(out.stem + "_positions.npy")
    for p in (out, pos):
        check_out(p, command="placerec embed", kind="file", overwrite=a.overwrite)
    dev = pick_device(a.device)
    model, cfg = load_model(a.checkpoint, dev)
    ps = _load(a.data if a.sequence is None else f"{a.data}:{a.sequence}", cfg, not a.quiet, a.checkpoint)
    e = embed(model, ps, device=dev, progress=not a.quiet)
    with claimed(out, "placerec embed", kind="file", overwrite=a.overwrite):
        atomic_save_npy(out, e)
        atomic_save_npy(pos, ps.positions)
    print(f"{out}: {e.shape[0]} x {e.shape[1]} embeddings")
    return 0


def cmd_sweep_mix(a):
    from .config import load_config
    from .sweep import parse_shares, run_sweep, summary_table

    _log()
    cfg = load_config(a.config)
    if a.epochs is not None:  # 0 and negatives refused (not "if a.epochs:", which ignored a 0)
        if a.epochs < 1:
            raise ConfigError(None, "--epochs", f"expected an integer >= 1, got {a.epochs}")
        cfg.train.epochs = a.epochs
    if a.real_count is not None and a.total is not None:
        raise ConfigError(None, "--total", "give --real-count or --total, not both")
    sims = [s.strip() for s in a.sim_sequences.split(",") if s.strip()] if a.sim_sequences else None
    from sim.io.outdir import run_folder

    shares = parse_shares(a.sim_share)
    with run_folder(a.out, "placerec sweep-mix", own=_own_sweep, overwrite=a.overwrite) as where:
        rows = run_sweep(a.real, a.sim, cfg, where, shares, a.seeds, real=a.real_count,
                         total=a.total, sim_sequences=sims, eval_dir=a.real_eval, device=a.device,
                         workers=a.workers, progress=not a.quiet)
    print(summary_table(rows, cfg.test_thresholds()))
    return 0


def cmd_demo_mix(a):
    from .demo import run_demo_mix
    from .sweep import parse_shares

    _log()
    out = run_demo_mix(a.out, shares=parse_shares(a.sim_share), seeds=a.seeds, columns=a.columns, frames=a.frames,
                       epochs=a.epochs, steps=a.steps, device=a.device, progress=not a.quiet, split=a.split,
                       scenario=a.scenario, disable=[g.strip() for g in a.disable.split(",") if g.strip()]
                       if a.disable else None, width=a.width, height=a.height, tiny_width=a.tiny_width)
    print(f"results: {out / 'results.csv'}, plot: {out / 'results.png'}")
    return 0


def register(sub) -> None:
    """Add ``placerec`` (train / eval / embed) to simgen's subparsers."""
    p = sub.add_parser("placerec", help="LiDAR place recognition: train, evaluate (recall@N, loop closure), embed")
    ps = p.add_subparsers(dest="placerec_cmd", required=True, metavar="ACTION")
    q = ps.add_parser("train", help="train on a traversal dataset (YAML config)")
    q.add_argument("--data", required=True, help="dataset folder (generate-placerec output)")
    q.add_argument("--config", default=None, help="YAML config (default: all defaults; see --print-config)")
    from sim.config_doc import print_config_action

    from .config_doc import default_config_yaml
    q.add_argument("--print-config", action=print_config_action(default_config_yaml))
    q.add_argument("--out", default="out/placerec", help="run folder: checkpoints, log.csv, model.pt, eval/")
    q.add_argument("--device", default="auto")
    q.add_argument("--weights", default=None, help="local pretrained backbone weights (nothing is downloaded)")
    q.add_argument("--epochs", type=int, default=None, help="override train.epochs")
    q.add_argument("--quiet", action="store_true")
    q.add_argument("--overwrite", action="store_true", help="replace what is at --out (atomically, when done)")
    q.set_defaults(fn=cmd_train)
    q = ps.add_parser("eval", help="recall@N table and loop-closure metrics of a trained model")
    q.add_argument("--checkpoint", required=True)
    q.add_argument("--gallery", required=True, help="DIR or DIR:SEQUENCE")
    q.add_argument("--query", required=True, action="append", help="DIR or DIR:SEQUENCE (repeatable)")
    q.add_argument("--n", default=None, help="comma-separated N values (default: the config's)")
    q.add_argument("--thresholds", default=None, help="comma-separated test distances in m (default: the config's)")
    q.add_argument("--approximate", action="store_true", help="approximate search (faiss HNSW)")
    q.add_argument("--loop-radius", type=float, default=None, help="loop-zone radius (m; default the smallest threshold)")
    q.add_argument("--min-gap-s", type=float, default=None, help="loop zones: revisits at least this much later")
    q.add_argument("--out", default=None, help="write embeddings (.npy), recall.csv and figures here")
    q.add_argument("--device", default="auto")
    q.add_argument("--quiet", action="store_true")
    q.add_argument("--overwrite", action="store_true", help="replace what is at --out (atomically, when done)")
    q.set_defaults(fn=cmd_eval)
    q = ps.add_parser("embed", help="export embeddings of a dataset (.npy)")
    q.add_argument("--checkpoint", required=True)
    q.add_argument("--data", required=True)
    q.add_argument("--sequence", default=None)
    q.add_argument("--out", required=True, help="output .npy")
    q.add_argument("--device", default="auto")
    q.add_argument("--quiet", action="store_true")
    q.add_argument("--overwrite", action="store_true", help="replace what is at --out (atomically, when done)")
    q.set_defaults(fn=cmd_embed)
    q = ps.add_parser("sweep-mix", help="sim:real mix sweep: recall@1 on real queries against the sim share")
    q.add_argument("--real", required=True, help="real traversal dataset (train + gallery + query sequences)")
    q.add_argument("--sim", required=True, help="simulated traversal dataset (all sequences are the sim pool)")
    q.add_argument("--real-eval", default=None, help="another real dataset holding the gallery and queries "
                   "(e.g. import-real --split-revisit); then --real gives only the training traversals")
    q.add_argument("--sim-share", default="0,0.25,0.5,0.75", help="comma-separated sim shares in [0, 1] "
                   "(1 = sim only, still scored on the real queries)")
    q.add_argument("--seeds", type=int, default=3, help="seeds 0..N-1 (selection, initialisation, batches)")
    q.add_argument("--real-count", type=int, default=None, help="real training frames (default: all; sim is added)")
    q.add_argument("--total", type=int, default=None, help="fixed total instead: sim replaces real")
    q.add_argument("--sim-sequences", default=None, help="comma-separated sim sequences (default: all)")
    q.add_argument("--config", default=None, help="YAML config (data.train / gallery / queries name the real ones)")
    q.add_argument("--epochs", type=int, default=None, help="override train.epochs")
    q.add_argument("--out", default="out/placerec-sweep")
    q.add_argument("--workers", type=int, default=1, help="parallel processes (GPUs round-robin)")
    q.add_argument("--device", default="auto")
    q.add_argument("--quiet", action="store_true")
    q.add_argument("--overwrite", action="store_true", help="replace what is at --out (atomically, when done)")
    q.set_defaults(fn=cmd_sweep_mix)
    _demo_parser(ps.add_parser("demo", help="the mix sweep end to end on a stand-in real domain (CPU, minutes)"),
                 cmd_demo_mix)
    _demo_parser(ps.add_parser("demo-mix", help="old spelling of 'placerec demo'"),
                 _alias(cmd_demo_mix, "simgen placerec demo-mix", "simgen placerec demo"))


def _alias(fn, old: str, new: str):
    """``fn`` behind an old command spelling: one note on stderr naming the new one, then ``fn``."""
    import sys

    def run(args):
        print(f"simgen: note: '{old}' is now '{new}' (the old spelling still works)", file=sys.stderr)
        return fn(args)
    return run


def _demo_parser(q, fn) -> None:
    q.add_argument("--out", default="out/demo-placerec-mix", help="output folder (results.csv, results.png, runs)")
    q.add_argument("--sim-share", default="0,0.25,0.5,0.75", help="comma-separated sim shares in [0, 1] (1 = sim only)")
    q.add_argument("--split", default="test", choices=["test", "val"],
                   help="test: evaluate once at the end on the test query q1 (and v1, v2, for choosing on them); "
                   "val: only the validation queries v1, v2, every epoch (log.csv)")
    q.add_argument("--scenario", default=None, help="randomize the sim traversals with this scenario "
                   "(a file or a built-in name such as dr-town); default: neutral sim")
    q.add_argument("--disable", default=None, help="with --scenario: comma-separated randomizer groups or names "
                   "left out (e.g. lidar)")
    q.add_argument("--seeds", type=int, default=2, help="seeds per sim share (0..N-1)")
    q.add_argument("--columns", type=int, default=512, help="OS1-64 columns")
    q.add_argument("--frames", type=int, default=60, help="frames per traversal (every 2 m)")
    q.add_argument("--epochs", type=int, default=2, help="training epochs per run")
    q.add_argument("--steps", type=int, default=30, help="steps per epoch")
    q.add_argument("--width", type=int, default=None, help="panorama width fed to the net (default min(256, columns))")
    q.add_argument("--height", type=int, default=None, help="panorama height fed to the net (default as scanned, 64)")
    q.add_argument("--tiny-width", type=int, default=8, help="channels of the tiny backbone's first stage")
    q.add_argument("--device", default="auto", help="cpu, cuda, cuda:N or auto")
    q.add_argument("--quiet", action="store_true", help="no progress bars")
    q.set_defaults(fn=fn)
