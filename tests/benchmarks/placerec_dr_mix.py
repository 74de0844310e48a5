"""Issue 15's place-recognition plot: recall@1 on the stand-in real test query against the sim
share, neutral sim vs randomized sim (``dr-town``), mean over seeds with the min-max band.

Reads the ``results.csv`` of two ``simgen placerec demo-mix`` sweeps (same real domain, config,
shares and seeds; one with ``--scenario dr-town``) and writes one CSV (every cell, both curves)
and one PNG::

    python tests/benchmarks/placerec_dr_mix.py --neutral /tmp/placerec/sweep \\
        --randomized /tmp/placerec/sweep_dr-town --out tests/benchmarks/results/placerec_dr_mix

The test query is ``q1``; ``v1`` / ``v2`` (validation) are in the CSV too and the best share of
each curve is chosen on them (``--select-on``), never on ``q1``. ``--extra LABEL=FOLDER`` (repeatable)
adds a further sweep's cells (e.g. sim-only runs with ``train.bn_stats: real-unlabeled``) as their
own curve, drawn slightly to the side of its shares so that the points stay visible. ``--bars``
draws every curve's spread as min-max bars, each curve beside the others, instead of
overlapping bands (readable with three or more curves).
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

from sim.io.atomic import atomic_save_figure, atomic_write_csv

THRESHOLDS = (25, 10, 5, 2)


def read(path: Path, curve: str) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as f:
        return [{"curve": curve, **r} for r in csv.DictReader(f)]


def per_run(rows: list[dict], queries: list[str], col: str) -> dict[float, list[float]]:
    """share -> per-seed value of ``col`` averaged over ``queries``."""
    runs: dict[tuple, list[float]] = {}
    for r in rows:
        if r["query"] in queries:
            runs.setdefault((float(r["sim_share"]), int(r["seed"])), []).append(float(r[col]))
    out: dict[float, list[float]] = {}
    for (s, _), v in sorted(runs.items()):
        out.setdefault(s, []).append(float(np.mean(v)))
    return out


def summary(rows: list[dict], queries: list[str]) -> str:
    lines = []
    for t in THRESHOLDS:
        v = per_run(rows, queries, f"r@1_{t}m")
        lines.append(f"  r@1 {t:>2} m: " + "  ".join(f"{s:.2f}: {np.mean(x):.3f} ({min(x):.3f}-{max(x):.3f}, n={len(x)})"
                                                   for s, x in v.items()))
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--neutral", required=True, type=Path, help="sweep folder (results.csv) with neutral sim")
    ap.add_argument("--randomized", required=True, type=Path, help="sweep folder with randomized sim")
    ap.add_argument("--out", required=True, type=Path, help="output path without suffix (.csv and .png)")
    ap.add_argument("--threshold", type=int, default=5, help="test threshold of the main plot (m)")
    ap.add_argument("--select-on", default="v1,v2", help="queries the best share is chosen on")
    ap.add_argument("--label", default="dr-town")
    ap.add_argument("--note", default="", help="appended to the plot title (e.g. the code state)")
    ap.add_argument("--extra", action="append", default=[], metavar="LABEL=FOLDER",
                    help="a further sweep folder drawn as its own curve (repeatable)")
    ap.add_argument("--bars", action="store_true",
                    help="min-max bars side by side per curve instead of bands (for three or more curves)")
    a = ap.parse_args(argv)
    neutral = read(a.neutral / "results.csv", "neutral")
    randomized = read(a.randomized / "results.csv", a.label)
    if not any(float(r["sim_share"]) == 0.0 for r in randomized):
        # share 0 trains on no sim frame: the same run whatever the sim pool (same real frames,
        # config and seed), so the randomized curve starts at the neutral sweep's real-only cells
        randomized = [{**r, "curve": a.label} for r in neutral if float(r["sim_share"]) == 0.0] + randomized
    curves = {"neutral sim": neutral, f"randomized sim ({a.label})": randomized}
    for e in a.extra:
        label, _, folder = e.partition("=")
        if not label or not folder:
            ap.error(f"--extra: expected LABEL=FOLDER, got {e!r}")
        curves[label] = read(Path(folder) / "results.csv", label)
    rows = [r for v in curves.values() for r in v]
    atomic_write_csv(a.out.with_suffix(".csv"), rows)
    sel = [q.strip() for q in a.select_on.split(",") if q.strip()]

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.3), dpi=120)
    for ax, t in zip(axes, (a.threshold, 2 if a.threshold != 2 else 25)):
        for c, (name, rs) in enumerate(curves.items()):
            v = per_run(rs, ["q1"], f"r@1_{t}m")
            s = np.array(sorted(v))
            mean = np.array([np.mean(v[x]) for x in s])
            dx = 0.0 if c < 2 else 0.025 * (c - 1)  # extras beside the main curves' points
            if a.bars:
                dx = 0.022 * (c - (len(curves) - 1) / 2)  # every curve beside the others
                lo, hi = [min(v[x]) for x in s], [max(v[x]) for x in s]
                ax.errorbar(s + dx, mean, yerr=[mean - lo, hi - mean], fmt="-o", color=f"C{c}", capsize=3,
                            label=name)
            elif len(s) > 1:
                ax.plot(s + dx, mean, "-o", color=f"C{c}", label=name)
                ax.fill_between(s + dx, [min(v[x]) for x in s], [max(v[x]) for x in s], color=f"C{c}", alpha=0.2, lw=0)
            else:  # a single share: mean with a min-max bar
                ax.errorbar(s + dx, mean, yerr=[mean - [min(v[x]) for x in s], [max(v[x]) for x in s] - mean],
                            fmt="D", color=f"C{c}", capsize=3, label=name)
            for x in s:
                ax.plot([x + dx] * len(v[x]), v[x], ".", color=f"C{c}", alpha=0.6, ms=4)
        ax.set_xlabel("simulated share of the training frames (0 = real only, 1 = sim only)")
        ax.set_ylabel(f"recall@1 at {t} m, stand-in real test query q1")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8 if len(curves) <= 2 else 6.5, loc="lower left")
    n = len({r["seed"] for r in rows})
    fig.suptitle(f"Place recognition, stand-in real domain (simulated town, other seed, noisy OS1-64; not real data):"
                 f"\nneutral vs randomized sim, mean of {n} seeds, {'bars' if a.bars else 'band'} min-max"
                 + (f"; {a.note}" if a.note else ""),
                 fontsize=9)
    fig.tight_layout()
    atomic_save_figure(a.out.with_suffix(".png"), fig)
    plt.close(fig)
    for name, rs in curves.items():
        print(f"{name}, test q1:\n{summary(rs, ['q1'])}")
        print(f"{name}, validation {', '.join(sel)}:\n{summary(rs, sel)}")
        v = per_run(rs, sel, f"r@1_{a.threshold}m")
        best = max(v, key=lambda s: np.mean(v[s]))
        q = per_run(rs, ["q1"], f"r@1_{a.threshold}m")[best]
        print(f"{name}: best share on validation at {a.threshold} m: {best:g} -> test q1 {np.mean(q):.3f} "
              f"({min(q):.3f}-{max(q):.3f})")
    print(f"wrote {a.out.with_suffix('.csv')} and {a.out.with_suffix('.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
