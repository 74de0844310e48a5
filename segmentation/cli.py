"""Segmentation commands: ``simgen seg train|eval|adapt-bn|sweep-mix|demo`` (old spellings ``simgen sweep-mix``
and ``simgen demo-seg`` still work and name the new one).

``register(sub)`` adds them to the ``simgen`` argument parser (``sub``: its sub-parsers). Every
command takes a short YAML config (:mod:`segmentation.train`) plus a few overrides; user errors
are :class:`~sim.errors.SimgenError` (one line, no traceback, from ``simgen``'s main).

    simgen seg train --config seg.yaml --real 1000 --sim 500 --out runs/a
    simgen seg train --config seg.yaml --real /data/ADE20K/training --sim-share 0.3 --steps 30000
    simgen seg eval  --run runs/a --split test
    simgen seg adapt-bn --run runs/sim-only --images real_unlabeled/ --out runs/sim-only-adabn
    simgen seg sweep-mix --config seg.yaml --real /data/ade --sim out/town --real-counts 100,1000 \\
                         --sim-counts 0,20,...,2000 --seeds 5 --out sweeps/ade
    simgen seg demo  --out out/demo-seg

``--real`` / ``--sim`` of ``seg train`` take a count (``--real 1000``) or a dataset folder (an
existing folder wins).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from sim.errors import ConfigError


def _count_or_path(v: str | None):
    if v is None:
        return None, None
    if v.isdigit() and not Path(v).is_dir():
        return int(v), None
    return None, v


def _config(args, overrides: dict):
    from .train import RunConfig, load_config

    if getattr(args, "device", None) is not None:
        from sim.devices import check_device
        check_device(args.device, "--device")

    if args.config:
        return load_config(args.config, overrides)
    d: dict = {}
    for k, v in overrides.items():
        if v is None:
            continue
        cur = d
        *head, last = k.split(".")
        for h in head:
            cur = cur.setdefault(h, {})
        cur[last] = v
    return RunConfig.from_dict(d, "<command line>")


def _common(p, sweep=False):
    p.add_argument("--config", help="YAML config (data/mix/model/train sections; see segmentation.train)")
    p.add_argument("--out", help="output folder")
    p.add_argument("--steps", type=int, help="training steps (overrides train.steps)")
    p.add_argument("--encoder", help="resnet50 | mobilenet_v2 | xception65 (overrides model.encoder)")
    p.add_argument("--weights", help="local encoder weights file (nothing is downloaded; default: from scratch)")
    p.add_argument("--init", help="local file with the whole model's initial weights (a run's checkpoint.pt or a "
                   "state dict of the whole model; overrides model.init): e.g. sim pretraining, then fine-tuning")
    p.add_argument("--size", type=int, help="square training size in pixels (overrides data.size)")
    p.add_argument("--device", help="auto | cpu | cuda | cuda:N")
    p.add_argument("--overwrite", action="store_true",
                   help="replace what is at --out (a new run is trained beside it and swapped in when it ends)")


def _overrides(args) -> dict:
    o = {"train.steps": args.steps, "model.encoder": args.encoder, "model.weights": args.weights,
         "model.init": args.init,
         "data.size": [args.size, args.size] if args.size else None, "train.device": args.device}
    return o


def cmd_train(args) -> int:
    from .train import train_run

    n_real, real_dir = _count_or_path(args.real)
    n_sim, sim_dir = _count_or_path(args.sim)
    o = _overrides(args)
    o.update({"data.real": real_dir, "data.sim": sim_dir, "seed": args.seed})
    cfg = _config(args, o)
    mix = cfg.mix.to_json()
    if any(v is not None for v in (n_real, n_sim, args.sim_share, args.sim_per_real)):
        from sim.io.mixing import MixSpec
        if n_real is not None:
            mix["real"] = n_real
        if n_sim is not None or args.sim_share is not None or args.sim_per_real is not None:
            mix.update(sim=n_sim, sim_share=args.sim_share, sim_per_real=args.sim_per_real)
        from dataclasses import replace
        cfg = replace(cfg, mix=MixSpec(**mix, source="<command line>"))
    out = Path(args.out or "out/seg-run")
    from sim.ddp import world_from_env
    from sim.io.outdir import run_folder

    rank0 = world_from_env()[0] == 0
    with run_folder(out, "seg train", own=_own_run, overwrite=args.overwrite, lock=rank0) as where:
        res = train_run(cfg, where, progress=not args.quiet, echo=not args.quiet)
    if not rank0:  # torchrun: rank 0 reports
        return 0
    if res.metrics:
        for split in ("val", "test"):
            m = res.metrics.get(split)
            if m:
                print(f"{split}: mIoU {m['miou']:.4f} " + " ".join(
                    f"{n}={v:.4f}" for n, v in zip(res.metrics["classes"], m["iou"]) if v is not None))
    print(f"run: {out}")
    return 0


def _own_run(p: Path) -> bool:
    """A seg run folder (resumable): it has the run's config.json."""
    return (p / "config.json").is_file()


def _own_sweep(p: Path) -> bool:
    return (p / "sweep.json").is_file()


def cmd_eval(args) -> int:
    from .train import eval_run

    m = eval_run(args.run, split=args.split, progress=not args.quiet)
    c = m.get("checkpoint") or {}
    if not args.quiet:
        print(f"loaded {c.get('path')}: {c.get('encoder')} encoder, step {c.get('step')}", file=sys.stderr)
    if args.json:
        print(json.dumps({k: v for k, v in m.items() if k != "confusion"}, indent=1))
    else:
        print(f"{args.split} ({m['images']} images): mIoU {m['miou']:.4f} " + " ".join(
            f"{n}={v:.4f}" for n, v in zip(m["classes"], m["iou"]) if v is not None))
    return 0


def cmd_adapt_bn(args) -> int:
    from .adapt_bn import adapt_run

    m = adapt_run(args.run, args.images, args.out, chunk=args.chunk, scope=args.layers, eval_test=not args.no_test,
                  device=args.device, overwrite=args.overwrite, progress=not args.quiet,
                  log=(lambda line: None) if args.quiet else (lambda line: print(line, file=sys.stderr)))
    for split in ("val", "test"):
        r = m.get(split)
        if r:
            print(f"{split}: mIoU {r['miou']:.4f} " + " ".join(
                f"{n}={v:.4f}" for n, v in zip(m["classes"], r["iou"]) if v is not None))
    print(f"run: {args.out}")
    return 0


def cmd_sweep(args) -> int:
    from sim.yamlio import read_yaml

    from .sweep import parse_counts, run_sweep
    from .train import RunConfig

    d = (read_yaml(args.config) or {}) if args.config else {}
    if not isinstance(d, dict):
        raise ConfigError(args.config, None, "expected a mapping with data/mix/model/train sections")
    mix = d.get("mix") if isinstance(d.get("mix"), dict) else {}
    d["mix"] = {"real": 0, "val_fraction": mix.get("val_fraction", 0.2)}  # the grid sets the counts
    o = _overrides(args)
    o.update({"data.real": args.real, "data.sim": args.sim, "data.test_count": args.test_count,
              "data.val_count": args.val_count})
    for k, v in o.items():
        if v is not None:
            sec, key = k.split(".")
            d.setdefault(sec, {})[key] = v
    cfg = RunConfig.from_dict(d, args.config or "<command line>")
    real = parse_counts(args.real_counts, "--real-counts")
    sim = parse_counts(args.sim_counts, "--sim-counts")
    if args.seeds < 1:
        raise ConfigError(None, "--seeds", f"expected a positive integer, got {args.seeds}")
    from sim.io.outdir import run_folder

    with run_folder(Path(args.out or "out/sweep-mix"), "seg sweep-mix", own=_own_sweep, overwrite=args.overwrite) as where:
        run_sweep(cfg, where, real, sim, args.seeds, workers=args.workers)
    return 0


def cmd_demo(args) -> int:
    from .demo import run_demo

    out = run_demo(args.out, steps=args.steps, seeds=args.seeds, workers=args.workers)  # it checks them
    print(f"demo-seg: {out}/results.csv, {out}/results.png (the 'real' domain is a simulated stand-in)")
    return 0


def register(sub) -> None:
    """Add ``seg train|eval|sweep-mix|demo`` (and the old ``sweep-mix``, ``demo-seg``) to ``simgen``'s sub-parsers."""
    p = sub.add_parser("seg", help="DeepLabV3+ segmentation training on sim:real mixes")
    ss = p.add_subparsers(dest="seg_cmd", required=True)
    q = ss.add_parser("train", help="train one run (resumes an interrupted one in the same --out)")
    _common(q)
    from sim.config_doc import print_config_action

    from .config_doc import default_config_yaml
    q.add_argument("--print-config", action=print_config_action(default_config_yaml))
    q.add_argument("--real", help="real dataset folder, or the real training count")
    q.add_argument("--sim", help="simgen dataset folder, or the sim training count")
    q.add_argument("--sim-share", type=float, help="sim share of the training total (0..1)")
    q.add_argument("--sim-per-real", type=float, help="sim images per real image")
    q.add_argument("--seed", type=int, help="selection/initialisation seed (overrides seed)")
    q.add_argument("--quiet", action="store_true", help="no progress bars or log echo")
    q.set_defaults(fn=cmd_train)
    q = ss.add_parser("eval", help="evaluate a run's checkpoint on its saved selection")
    q.add_argument("--run", required=True, help="a run folder (seg train --out)")
    q.add_argument("--split", choices=("test", "val", "train"), default="test")
    q.add_argument("--json", action="store_true")
    q.add_argument("--quiet", action="store_true", help="no progress bar or 'loaded' line: only the result")
    q.set_defaults(fn=cmd_eval)

    q = ss.add_parser("adapt-bn", help="AdaBN: a finished run's batch-norm statistics re-estimated on unlabeled "
                      "target-domain images (no label is read); a new run folder")
    q.add_argument("--run", required=True, help="a finished run folder (seg train --out)")
    q.add_argument("--images", required=True, help="unlabeled images: a list file (one path a line), a simgen "
                   "dataset (its camera rgb.png), a folder with images/, or a folder of image files")
    q.add_argument("--out", required=True, help="the new run folder (written atomically)")
    q.add_argument("--layers", choices=("all", "encoder"), default="all",
                   help="batch-norm layers re-estimated: all (AdaBN) or the encoder's only")
    q.add_argument("--chunk", type=int, default=64, help="images per forward pass (more: one pass per layer)")
    q.add_argument("--no-test", action="store_true", help="score the validation split only (tuning)")
    q.add_argument("--device", help="auto | cpu | cuda | cuda:N (default: the run's train.device)")
    q.add_argument("--overwrite", action="store_true", help="replace what is at --out")
    q.add_argument("--quiet", action="store_true", help="only the result lines")
    q.set_defaults(fn=cmd_adapt_bn)

    _sweep_parser(ss.add_parser("sweep-mix", help="grid of real counts x sim counts x seeds: results.csv + IoU plot"),
                  cmd_sweep)
    _demo_parser(ss.add_parser("demo", help="the segmentation pipeline end to end on a stand-in real domain "
                                            "(CPU, minutes)"), cmd_demo)
    # the old spellings, kept: they say the new one
    _sweep_parser(sub.add_parser("sweep-mix", help="old spelling of 'seg sweep-mix'"),
                  alias(cmd_sweep, "simgen sweep-mix", "simgen seg sweep-mix"))
    _demo_parser(sub.add_parser("demo-seg", help="old spelling of 'seg demo'"),
                 alias(cmd_demo, "simgen demo-seg", "simgen seg demo"))


def alias(fn, old: str, new: str):
    """``fn`` behind an old command spelling: one note on stderr naming the new one, then ``fn``."""
    def run(args):
        print(f"simgen: note: '{old}' is now '{new}' (the old spelling still works)", file=sys.stderr)
        return fn(args)
    return run


def _sweep_parser(p, fn) -> None:
    _common(p, sweep=True)
    p.add_argument("--real", help="real dataset folder (overrides data.real)")
    p.add_argument("--sim", help="simgen dataset folder (overrides data.sim)")
    p.add_argument("--real-counts", required=True, help="e.g. 100,1000")
    p.add_argument("--sim-counts", required=True, help="e.g. 0,20,...,2000")
    p.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 (default 5)")
    p.add_argument("--test-count", type=int, default=None,
                   help="real test images held out (without a config; default: none, validation IoU plotted)")
    p.add_argument("--val-count", type=int, default=None,
                   help="a fixed real-only validation split of this many images (held out after the test set)")
    p.add_argument("--workers", type=int, default=1, help="parallel processes (GPUs round-robin)")
    p.set_defaults(fn=fn)


def _demo_parser(p, fn) -> None:
    p.add_argument("--out", default="out/demo-seg", help="output folder (results.csv, results.png, runs)")
    p.add_argument("--steps", type=int, default=60, help="training steps per run")
    p.add_argument("--seeds", type=int, default=2, help="seeds per mix (0..N-1)")
    p.add_argument("--workers", type=int, default=1, help="parallel processes")
    p.set_defaults(fn=fn)
