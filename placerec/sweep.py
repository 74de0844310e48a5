"""Place-recognition mix-ratio sweeps: sim shares x seeds, recall@1 on real queries.

Each cell is one :func:`placerec.mix.train_mixed` run in ``OUT/runs/share<S>_seed<K>``; a finished
cell (``metrics.json``) is skipped and an interrupted one resumes from its checkpoint, so the
same command continues a sweep. The real amount is fixed (``real``: that many real training
frames, sim added to reach each share: the reference's "constant real, more sim") or the total
is (``total``: sim replaces real). For one seed the selections are nested. Share 1 is sim only
(no real training frame; still scored on the real gallery and queries): with ``total`` it takes
``total`` sim frames; with a fixed real amount it takes the sim frames of the largest share
below 1 in the sweep (nested: the same sim frames, the real ones left out), or ``real`` sim frames
when the sweep has no other share above 0; a continued sweep must keep that count (other shares
that would change it are refused: :func:`check_sim_only`).

Outputs: ``OUT/results.csv`` (one row per finished cell and real query), ``OUT/results.png``
(recall@1 against the sim share, one line per test threshold, mean over seeds with a min-max
band and the single seeds as dots; the queries averaged), ``OUT/sweep.json``. Cells run in one
process or in ``workers`` spawned processes (GPUs round-robin).
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from sim.errors import ConfigError
from sim.ddp import run_spread, sweep_seeds
from sim.io.atomic import atomic_save_figure, atomic_write_csv, atomic_write_json
from sim.io.mixing import MixSpec

__all__ = ["parse_shares", "cell_spec", "sim_only_count", "check_sim_only", "run_sweep", "collect_results", "plot_results"]


def parse_shares(text: str, name: str = "--sim-share") -> list[float]:
    """``"0,0.25,0.5,0.75,1"`` -> [0.0, 0.25, 0.5, 0.75, 1.0] (each in [0, 1]; 1 = sim only)."""
    try:
        vals = sorted({float(p) for p in str(text).split(",") if p.strip()})
    except ValueError:
        raise ConfigError(None, name, f"expected comma-separated numbers in [0, 1], got '{text}'") from None
    if not vals or any(not 0.0 <= v <= 1.0 for v in vals):
        raise ConfigError(None, name, f"expected comma-separated numbers in [0, 1], got '{text}'")
    return vals


def cell_spec(share: float, *, real: int | None = None, total: int | None = None,
              sim_only: int | None = None) -> MixSpec:
    """The mix of one cell; share 1 with a fixed real amount takes ``sim_only`` sim frames
    (default ``real``; :func:`sim_only_count`)."""
    if (real is None) == (total is None):
        raise ConfigError(None, "--real-count", "give the real count or the total (one of them)")
    if total is not None:
        return MixSpec(total=total, sim_share=share, val_fraction=0.0)
    if share >= 1.0:
        return MixSpec(total=real if sim_only is None else sim_only, sim_share=1.0, val_fraction=0.0)
    return MixSpec(real=real, sim_share=share, val_fraction=0.0)


def sim_only_count(shares: Sequence[float], real: int) -> int:
    """Sim frames of the sim-only cell with a fixed real amount: those of the largest share below
    1 (module docstring), or ``real`` when there is none (share 0 has no sim frame: ``0,1`` is
    real-only against ``real`` sim frames)."""
    below = [s for s in shares if 0.0 < s < 1.0]
    return MixSpec(real=real, sim_share=max(below)).counts()[1] if below else int(real)


def _run_dir(out: Path, share: float, seed: int) -> Path:
    return out / "runs" / f"share{share:g}_seed{seed}"


def check_sim_only(out: str | os.PathLike, n_sim: int) -> None:
    """Refuse to continue a sweep whose finished sim-only cells trained on another number of sim
    frames than ``n_sim``: that count follows the sweep's shares (:func:`sim_only_count`), so
    continuing with fewer shares (say, more seeds for ``0.25,1`` only) would silently mix two
    different sim-only cells in one results table."""
    for f in sorted((Path(out) / "runs").glob("share1_seed*/metrics.json")):
        had = json.loads(f.read_text(encoding="utf-8"))["train"]["sim"]
        if had != n_sim:
            raise ConfigError(str(f), "--sim-share", f"this sweep's sim-only cells train on {had} sim frames (the "
                              f"largest share below 1 of the shares it was started with), these shares give {n_sim}; "
                              "pass the same shares, or use another --out")


def collect_results(out: str | os.PathLike) -> list[dict]:
    """One row per finished cell and real query under ``OUT/runs``."""
    rows = []
    for f in sorted((Path(out) / "runs").glob("*/metrics.json")):
        m = json.loads(f.read_text(encoding="utf-8"))
        order = [f"r@{n}_{t:g}m" for n in m["recall_n"] for t in m["thresholds_m"]]
        for q, vals in m["queries"].items():
            rows.append({"sim_share": round(m["sim_share"], 6), "seed": m["seed"], "real": m["train"]["real"],
                         "sim": m["train"]["sim"], "query": q, **{k: vals[k] for k in order if k in vals},
                         "run": f.parent.name})
    rows.sort(key=lambda r: (r["sim_share"], r["seed"], r["query"]))
    return rows


def plot_results(rows: list[dict], path: str | os.PathLike, thresholds: Sequence[float], *, title: str = "") -> Path:
    """recall@1 against the sim share per threshold (queries averaged per run), seeds' spread."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs: dict[tuple, list[dict]] = {}
    for r in rows:
        runs.setdefault((r["sim_share"], r["seed"]), []).append(r)
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    shares = sorted({k[0] for k in runs})
    for c, t in enumerate(thresholds):
        col = f"r@1_{t:g}m"
        per = [[float(np.mean([r[col] for r in runs[(s, k)]])) for (s2, k) in runs if s2 == s] for s in shares]
        if not any(per):
            continue
        mean = np.array([np.mean(v) for v in per])
        lo, hi = np.array([np.min(v) for v in per]), np.array([np.max(v) for v in per])
        ax.plot(shares, mean, "-o", color=f"C{c}", label=f"recall@1 @ {t:g} m")
        ax.fill_between(shares, lo, hi, color=f"C{c}", alpha=0.2, linewidth=0)
        for s, v in zip(shares, per):
            ax.plot([s] * len(v), v, ".", color=f"C{c}", alpha=0.5, markersize=4)
    n_seeds = max((sum(1 for k in runs if k[0] == s) for s in shares), default=0)
    ax.set_xlabel("simulated share of the training frames")
    ax.set_ylabel("recall@1 on real queries")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title or f"Place recognition vs sim share (mean of {n_seeds} seeds, band min-max)", fontsize=10)
    fig.tight_layout()
    try:
        return atomic_save_figure(path, fig)
    finally:
        plt.close(fig)


def _run_cell(job, device):
    """One cell (:func:`sim.ddp.run_spread`'s ``run``): ``device`` None = in this process."""
    from .mix import train_mixed

    pools, cfg, spec, seed, run_dir, own_device, progress = job
    return train_mixed(pools, cfg, spec, seed, run_dir, device=own_device if device is None else device,
                       progress=progress and device is None)


def run_sweep(real_dir, sim_dir, cfg, out, shares: Sequence[float], seeds: int | Sequence[int] = 3, *,
              real: int | None = None, total: int | None = None, sim_sequences=None, eval_dir=None, device=None,
              workers: int = 1, progress: bool = True, log=print, title: str = "",
              plot_queries: Sequence[str] | None = None) -> list[dict]:
    """Run (or continue) the sweep; returns the result rows (module docstring). Without ``real``
    and ``total``: every real training frame, sim added to each share. ``plot_queries``: the
    queries the plot averages (default all; the CSV always holds every query)."""
    from tqdm import tqdm

    from .mix import load_pools

    out = Path(out)
    seeds = sweep_seeds(seeds, workers)
    pools = load_pools(real_dir, sim_dir, cfg, sim_sequences=sim_sequences, eval_dir=eval_dir, progress=progress)
    if real is None and total is None:
        real = len(pools.real)
    grid = [(s, k) for k in seeds for s in sorted(set(shares))]
    n_sim_only = sim_only_count(shares, real) if total is None else None
    spec = lambda s: cell_spec(s, real=real, total=total, sim_only=n_sim_only)  # noqa: E731
    # refuse the whole grid up front when the largest cell does not fit the pools
    from .mix import mixed_train_set
    from .train import bn_stats_frames
    for s in (max(shares), min(shares)):
        bn_stats_frames(cfg, mixed_train_set(pools, spec(s), seeds[0])[1])  # train.bn_stats: real needs real frames
    if n_sim_only is not None and max(shares) >= 1.0:
        check_sim_only(out, n_sim_only)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "sweep.json", {"config": cfg.to_dict(), "real_dir": str(real_dir), "sim_dir": str(sim_dir),
                                           "eval_dir": None if eval_dir is None else str(eval_dir),
                                           "shares": sorted(set(shares)), "seeds": seeds, "real": real, "total": total,
                                           "pools": {"real": len(pools.real), "sim": len(pools.sim),
                                                     "gallery": len(pools.gallery),
                                                     "queries": {q: len(v) for q, v in pools.queries.items()}}})
    thresholds = cfg.test_thresholds()

    def finished():
        rows = collect_results(out)
        if rows:
            atomic_write_csv(out / "results.csv", rows)
            keep = [r for r in rows if plot_queries is None or r["query"] in plot_queries]
            plot_results(keep, out / "results.png", thresholds, title=title)
        return rows

    todo = [c for c in grid if not (_run_dir(out, *c) / "metrics.json").is_file()]
    log(f"sweep {out}: {len(grid)} runs ({len(grid) - len(todo)} already done); real pool {len(pools.real)}, "
        f"sim pool {len(pools.sim)} frames; evaluation on the real gallery ({len(pools.gallery)}) and "
        f"{', '.join(pools.queries)}")
    bar = tqdm(total=len(grid), initial=len(grid) - len(todo), desc="sweep", unit="run", disable=not progress)
    def done(_):
        bar.update(1)
        finished()

    run_spread(_run_cell, [(pools, cfg, spec(s), k, _run_dir(out, s, k), device, progress)
                           for s, k in todo], workers=workers, device=device, on_done=done)
    bar.close()
    rows = finished()
    log(f"results: {out / 'results.csv'}, plot: {out / 'results.png'}")
    return rows


def summary_table(rows: list[dict], thresholds: Sequence[float]) -> str:
    """Mean (min-max) recall@1 over seeds per share and threshold, queries averaged."""
    runs: dict[tuple, list[dict]] = {}
    for r in rows:
        runs.setdefault((r["sim_share"], r["seed"]), []).append(r)
    shares = sorted({k[0] for k in runs})
    head = "sim share | " + " | ".join(f"r@1 {t:g} m" for t in thresholds)
    lines = [head, "-" * len(head)]
    for s in shares:
        cells = []
        for t in thresholds:
            v = [float(np.mean([r[f"r@1_{t:g}m"] for r in runs[k]])) for k in runs if k[0] == s]
            cells.append(f"{np.mean(v):.3f} ({min(v):.3f}-{max(v):.3f})")
        lines.append(f"{s:9.2f} | " + " | ".join(cells))
    return "\n".join(lines)
