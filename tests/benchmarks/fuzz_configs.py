"""Long run of the config fuzz test (issue 14): many damaged configs per loader.

    python tests/benchmarks/fuzz_configs.py [--examples 500] [--loaders scene,rig] [--seed 0]

Prints a table of examples run / loaded / refused per loader and the wall time; exits 1 (with
the offending YAML) if any example raised anything other than sim.errors.ConfigError. The
bounded version runs in CI as tests/test_config_fuzz.py.
"""
from __future__ import annotations

import argparse
import sys
import time
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/ (for _config_fuzz)
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository (sim, placerec, ...)

from hypothesis import HealthCheck, given, seed as hseed, settings  # noqa: E402

from _config_fuzz import LOADERS, damaged, run_one  # noqa: E402


def fuzz(loader: str, examples: int, seed: int) -> dict:
    counts = {"run": 0, "loaded": 0, "refused": 0, "escaped": 0, "first_escape": None}

    @hseed(seed)
    @settings(max_examples=examples, deadline=None, database=None, phases=["generate"],
              suppress_health_check=list(HealthCheck))
    @given(damaged(LOADERS[loader][0]))
    def run(example):
        text, what = example
        counts["run"] += 1
        try:
            counts[run_one(loader, text)] += 1
        except Exception:  # noqa: BLE001 -- counting what escapes is the point
            counts["escaped"] += 1
            if counts["first_escape"] is None:
                counts["first_escape"] = (what, text, traceback.format_exc(limit=4))

    run()
    return counts


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--examples", type=int, default=500, help="examples per loader")
    ap.add_argument("--loaders", default=",".join(LOADERS), help=f"comma-separated ({', '.join(LOADERS)})")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    names = [n for n in a.loaders.split(",") if n]
    bad = [n for n in names if n not in LOADERS]
    if bad:
        ap.error(f"unknown loader(s) {bad}; known: {', '.join(LOADERS)}")
    print(f"{'loader':12s} {'examples':>8s} {'loaded':>8s} {'refused':>8s} {'escaped':>8s} {'seconds':>8s}")
    escapes = []
    for n in names:
        t = time.perf_counter()
        c = fuzz(n, a.examples, a.seed)
        dt = time.perf_counter() - t
        print(f"{n:12s} {c['run']:8d} {c['loaded']:8d} {c['refused']:8d} {c['escaped']:8d} {dt:8.1f}", flush=True)
        if c["first_escape"]:
            escapes.append((n, c["first_escape"]))
    for n, (what, text, tb) in escapes:
        print(f"\n{n}: an exception other than ConfigError escaped ({what}):\n{text}\n{tb}")
    return 1 if escapes else 0


if __name__ == "__main__":
    sys.exit(main())
