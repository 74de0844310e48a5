"""Issue 15's place-recognition pretraining plot: recall@1 on the stand-in real test query per
cell (real-only, sim pretraining then real fine-tuning, a mix for reference), one dot per seed,
same-seed dots joined by a grey line, the mean as a bar.

Each ``--cell LABEL=FOLDER@SHARE`` reads the rows of ``FOLDER/results.csv`` (a sweep or
``placerec.mix.train_mixed`` cells, ``placerec.sweep.collect_results``) at that sim share; the
cells must hold the same seeds. Writes ``OUT.csv`` (every cell, seed, query's r@1 at each
threshold) and ``OUT.png``::

    python tests/benchmarks/placerec_pretrain_plot.py --cell real-only=/tmp/placerec-seeds/sweep_neutral@0 \\
        --cell "neutral -> ft=/tmp/placerec-ft/ft_neutral_e10@0" --out tests/benchmarks/results/placerec_pretrain
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

from sim.io.atomic import atomic_save_figure, atomic_write_csv

THRESHOLDS = (25, 10, 5, 2)


def cell_values(folder: Path, share: float, queries: list[str], col: str) -> dict[int, float]:
    """seed -> ``col`` averaged over ``queries`` for the cells of ``folder`` at ``share``."""
    with open(folder / "results.csv", newline="", encoding="utf-8") as f:
        rows = [r for r in csv.DictReader(f) if abs(float(r["sim_share"]) - share) < 1e-9]
    out: dict[int, list[float]] = {}
    for r in rows:
        if r["query"] in queries:
            out.setdefault(int(r["seed"]), []).append(float(r[col]))
    assert all(len(v) == len(queries) for v in out.values()), (folder, share)
    return {s: float(np.mean(v)) for s, v in sorted(out.items())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cell", action="append", required=True, help="LABEL=FOLDER@SHARE (repeatable, in plot order)")
    ap.add_argument("--query", default="q1", help="comma-separated queries averaged (default the test query q1)")
    ap.add_argument("--threshold", type=float, default=5.0, help="recall@1 threshold plotted (m)")
    ap.add_argument("--title", default="place recognition: sim pretraining, then real fine-tuning")
    ap.add_argument("--out", type=Path, required=True, help="output prefix (.csv and .png are added)")
    a = ap.parse_args(argv)
    queries = [q for q in a.query.split(",") if q]
    cells = []
    for spec in a.cell:
        label, rest = spec.split("=", 1)
        folder, share = rest.rsplit("@", 1)
        cells.append((label, Path(folder), float(share)))
    rows, vals = [], {}
    for label, folder, share in cells:
        for t in THRESHOLDS:
            v = cell_values(folder, share, queries, f"r@1_{t:g}m")
            for s, x in v.items():
                rows.append({"cell": label, "seed": s, "queries": "+".join(queries), "threshold_m": t,
                             "r@1": round(x, 6), "folder": str(folder), "sim_share": share})
            if t == a.threshold:
                vals[label] = v
    seeds = sorted(next(iter(vals.values())))
    assert all(sorted(v) == seeds for v in vals.values()), "the cells must hold the same seeds"
    a.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_csv(a.out.with_suffix(".csv"), rows)

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(1.6 + 1.5 * len(cells), 4.2), dpi=110)
    xs = np.arange(len(cells))
    m = np.array([[vals[c[0]][s] for c in cells] for s in seeds])  # seeds x cells
    jitter = np.linspace(-0.15, 0.15, len(seeds))  # seed k at the same offset in every cell
    for j, row in enumerate(m):
        ax.plot(xs + jitter[j], row, color="0.75", lw=0.7, zorder=1)
    ax.bar(xs, m.mean(0), width=0.55, color="#c6dbef", edgecolor="#3182bd", zorder=0)
    for k in range(len(cells)):
        ax.scatter(xs[k] + jitter, m[:, k], s=16, color="#08519c", zorder=2)
        ax.text(xs[k], 0.03, f"mean {m[:, k].mean():.3f}\nsd {m[:, k].std(ddof=1):.3f}\n"
                f"{m[:, k].min():.3f}-{m[:, k].max():.3f}", ha="center", va="bottom", fontsize=7.5)
    ax.set_xticks(xs, [c[0] for c in cells], fontsize=8)
    ax.set_ylabel(f"recall@1 at {a.threshold:g} m, {'+'.join(queries)}")
    ax.set_ylim(0, 1.05)
    ax.set_title(f"{a.title}\n{len(seeds)} seeds: dots per seed (grey lines join a seed), bars = mean", fontsize=9)
    fig.tight_layout()
    atomic_save_figure(a.out.with_suffix(".png"), fig)
    plt.close(fig)
    print(f"{a.out.with_suffix('.png')}, {a.out.with_suffix('.csv')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
