"""Mix-ratio sweeps (the reference's Figs. 7-10): a grid of real counts x sim counts x seeds.

Each cell is one training run (:func:`segmentation.train.train_run`) in
``OUT/runs/real<R>_sim<S>_seed<K>``; a finished cell (``metrics.json``) is skipped, an
interrupted one resumes from its checkpoint, so re-running the same command continues a sweep.
For one seed the selections are nested (:mod:`sim.io.mixing`): the cell with more sim images
trains on the same real images plus more sim ones. Every cell is scored on the same real test set.

Outputs: ``OUT/results.csv`` (one row per finished cell, rewritten atomically as cells finish),
``OUT/results.png`` (test IoU of the target class against the sim amount, one line per real
count: mean over seeds with a min-max band and the single seeds as dots), ``OUT/sweep.json``.
Cells run sequentially or in ``workers`` processes (GPUs assigned round-robin).
"""
from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path
from typing import Sequence

import numpy as np

from sim.errors import ConfigError
from sim.ddp import run_spread, sweep_seeds
from sim.io.atomic import atomic_save_figure, atomic_write_csv, atomic_write_json
from sim.io.mixing import MixSpec

from .train import Pools, RunConfig, prepare_pools, train_run

__all__ = ["parse_counts", "cells", "run_sweep", "collect_results", "plot_results"]


def parse_counts(text: str, name: str = "--sim-counts") -> list[int]:
    """``"0,20,...,100"`` -> [0, 20, 40, 60, 80, 100]; ``"100,1000"`` -> [100, 1000]."""
    parts = [p.strip() for p in str(text).split(",") if p.strip()]
    out: list[int] = []
    try:
        for i, p in enumerate(parts):
            if p == "...":
                if len(out) < 2 or i + 1 >= len(parts):
                    raise ConfigError(None, name, f"'...' needs two numbers before it and one after: '{text}'")
                step = out[-1] - out[-2]
                end = int(parts[i + 1])
                if step <= 0 or (end - out[-1]) % step:
                    raise ConfigError(None, name, f"'{text}': {end} is not reached in steps of {step}")
                out += list(range(out[-1] + step, end, step))
            else:
                out.append(int(p))
    except ValueError:
        raise ConfigError(None, name, f"expected comma-separated integers (a,b,...,c for a range), got '{text}'") from None
    if not out or any(v < 0 for v in out):
        raise ConfigError(None, name, f"expected non-negative integers, got '{text}'")
    return sorted(set(out))


def cells(real_counts: Sequence[int], sim_counts: Sequence[int], seeds: Sequence[int]) -> list[tuple[int, int, int]]:
    return [(r, s, k) for k in seeds for r in real_counts for s in sim_counts]


def _cell_cfg(cfg: RunConfig, r: int, s: int, seed: int, device: str | None = None) -> RunConfig:
    mix = MixSpec(real=r, sim=s, val_fraction=cfg.mix.val_fraction, source=cfg.mix.source)
    train = replace(cfg.train, device=device) if device else cfg.train
    return replace(cfg, mix=mix, seed=seed, train=train)


def _run_dir(out: Path, r: int, s: int, seed: int) -> Path:
    return out / "runs" / f"real{r}_sim{s}_seed{seed}"


def _run_cell(job, device):
    """One cell (:func:`sim.ddp.run_spread`'s ``run``): ``device`` None = in this process."""
    cfg, out, cell, pools, progress = job
    r, s, k = cell
    res = train_run(_cell_cfg(cfg, r, s, k, device), _run_dir(out, r, s, k), pools=pools,
                    progress=progress and device is None, echo=False)
    return cell, res.metrics


def collect_results(out: str | os.PathLike, target: str | None = None) -> list[dict]:
    """One row per finished run under ``OUT/runs``."""
    out = Path(out)
    rows = []
    for m_file in sorted((out / "runs").glob("*/metrics.json")):
        m = json.loads(m_file.read_text(encoding="utf-8"))
        sel = m["selection"]["train"]
        row = {"real": sel["real"], "sim": sel["sim"], "seed": m["seed"], "sim_share": round(m["sim_share"], 6),
               "steps": m["step"], "final_loss": m.get("final_loss"), "run": m_file.parent.name}
        for split in ("test", "val"):
            sm = m.get(split) or {}
            row[f"{split}_miou"] = sm.get("miou")
            for n, v in zip(m["classes"], sm.get("iou") or []):
                row[f"{split}_iou_{n}"] = v
        rows.append(row)
    rows.sort(key=lambda r: (r["real"], r["sim"], r["seed"]))
    return rows


def plot_results(rows: list[dict], path: str | os.PathLike, *, metric: str, title: str = "") -> Path:
    """IoU against the sim amount: per real count the mean over seeds, a min-max band, the seeds."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    for k, real in enumerate(sorted({r["real"] for r in rows})):
        sub = [r for r in rows if r["real"] == real and r.get(metric) is not None]
        xs = sorted({r["sim"] for r in sub})
        if not xs:
            continue
        vals = [[r[metric] for r in sub if r["sim"] == x] for x in xs]
        mean = np.array([np.mean(v) for v in vals])
        lo, hi = np.array([np.min(v) for v in vals]), np.array([np.max(v) for v in vals])
        c = f"C{k}"
        n_seeds = max(len(v) for v in vals)
        ax.plot(xs, mean, "-o", color=c, label=f"{real} real (mean of {n_seeds} seed{'s' * (n_seeds > 1)})")
        ax.fill_between(xs, lo, hi, color=c, alpha=0.2, linewidth=0)
        for x, v in zip(xs, vals):
            ax.plot([x] * len(v), v, ".", color=c, alpha=0.5, markersize=4)
    ax.set_xlabel("simulated training images added")
    ax.set_ylabel(metric.replace("_", " "))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title or "IoU vs amount of simulated data (band: min-max over seeds)", fontsize=10)
    fig.tight_layout()
    try:
        return atomic_save_figure(path, fig)
    finally:
        plt.close(fig)


def run_sweep(cfg: RunConfig, out: str | os.PathLike, real_counts: Sequence[int], sim_counts: Sequence[int],
              seeds: int | Sequence[int] = 5, *, workers: int = 1, progress: bool = True, log=print,
              pools: Pools | None = None, plot_title: str = "") -> list[dict]:
    """Run (or continue) the sweep; returns the result rows (see the module docstring)."""
    out = Path(out)
    seeds = sweep_seeds(seeds, workers)
    grid = cells(sorted(set(real_counts)), sorted(set(sim_counts)), seeds)
    if pools is None:
        pools = prepare_pools(cfg.data, log=log, progress=progress, source=cfg.source)
    # refuse the whole grid up front if the biggest cell does not fit the pools
    for r, s in ((max(real_counts), max(sim_counts)),):
        from .train import make_selection
        make_selection(_cell_cfg(cfg, r, s, seeds[0]), pools)
    out.mkdir(parents=True, exist_ok=True)  # only now that the grid is checked: a refused sweep writes nothing
    atomic_write_json(out / "sweep.json", {"config": cfg.to_json(), "real_counts": sorted(set(real_counts)),
                                           "sim_counts": sorted(set(sim_counts)), "seeds": seeds})
    metric = f"test_iou_{cfg.data.target[0]}" if len(cfg.data.target) == 1 else "test_miou"
    if not pools.keys.get("test") and not cfg.data.test_count:
        metric = metric.replace("test_", "val_")
        log("no test set (data.test or data.test_count): plotting validation IoU")
    elif not cfg.train.eval_test:
        metric = metric.replace("test_", "val_")
        log("train.eval_test is false (tuning on validation): the test split is not scored; plotting validation IoU")

    def finished(rows_done=None):
        rows = collect_results(out)
        if rows:
            atomic_write_csv(out / "results.csv", rows)
            plot_results(rows, out / "results.png", metric=metric, title=plot_title)
        return rows

    todo = [c for c in grid if not (_run_dir(out, *c) / "metrics.json").is_file()]
    log(f"sweep {out}: {len(grid)} runs ({len(grid) - len(todo)} already done), {workers} worker(s)")
    from tqdm import tqdm
    bar = tqdm(total=len(grid), initial=len(grid) - len(todo), desc="sweep", unit="run", disable=not progress)
    def done(_):
        bar.update(1)
        finished()

    run_spread(_run_cell, [(cfg, out, c, pools, progress) for c in todo], workers=workers,
               device=cfg.train.device, on_done=done)
    bar.close()
    rows = finished()
    log(f"results: {out / 'results.csv'}, plot: {out / 'results.png'}")
    return rows
