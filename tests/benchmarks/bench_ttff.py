"""Time to first frame: whole `simgen` processes, warm set-up cache against cold, code variants A B A B.

    python tests/benchmarks/bench_ttff.py                              # this checkout, 4 rounds
    python tests/benchmarks/bench_ttff.py --variant base=/tmp/old_tree --variant new=. --rounds 5
    python tests/benchmarks/bench_ttff.py --variant conc=.:SIMGEN_SETUP=concurrent --variant serial=.:SIMGEN_SETUP=serial
    python tests/benchmarks/bench_ttff.py --commands generate --modes warm

Each run is a fresh process (``python -c`` with a small runner that calls ``sim.cli.main``; a
variant's tree goes first on ``PYTHONPATH``, so another copy of the sources can be timed with the
same interpreter). Marks, as wall seconds from just before the process was spawned and as the
process's CPU seconds (user + system, all threads) at that moment:

- ``first frame``: the set-up is done and the first frame's own work starts: for ``generate``
  when :func:`sim.generation.frames._prepare` of the first chunk returns (caster, renderers),
  for ``lidar`` when the caster's ``cast`` is entered; ``scene show`` has none;
- ``main thread CPU``: the CPU seconds of the main thread alone at the first frame (a concurrent
  set-up's critical path: on an otherwise idle machine the wall time to the first frame is about
  this plus waits, while the process CPU counts the set-up thread too);
- ``frame written`` (``generate``): the first frame's files are on disk (``write_frame`` returned);
- ``exit``: the process has ended (``os.wait4``: its total CPU).

warm: the variant's own ``SIMGEN_CACHE`` folder, filled by one untimed run first; cold: an emptied
folder before every run (a first run, which also writes the entries). Warp's kernel cache
(``~/.cache/warp``) stays warm in both. Rounds run every (variant, mode, command) in turn, so a
change of load hits all alike; the table gives medians and the load average seen. For
``generate`` the sha256 of every dataset file is compared across all runs (``--seed`` fixed):
the bench fails if any variant or mode wrote other bytes.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

COMMANDS = {
    "generate": ["generate", "--scene", "town", "--frames", "1", "--seed", "3", "--quiet", "--out", "{out}"],
    "lidar": ["lidar", "--scene", "town", "--sensor", "os1-64", "--out", "{out}"],
    "scene-show": ["scene", "show", "town"],
}

# the runner: marks the first frame (see the module docstring) into $BENCH_TTFF_MARKS as JSON
_RUNNER = r"""
import json, os, resource, sys, time
marks = {}
def _mark(name):
    if name not in marks:
        r = resource.getrusage(resource.RUSAGE_SELF)
        marks[name] = [time.time(), r.ru_utime + r.ru_stime, time.thread_time()]
cmd = sys.argv[1]
if cmd == "generate":
    import sim.generation.frames as F
    _prep = F._prepare
    def _prepare(*a, **k):
        out = _prep(*a, **k)
        _mark("first_frame")
        return out
    F._prepare = _prepare
    import sim.io.dataset_writer as W
    _write = W.DatasetWriter.write_frame
    def write_frame(*a, **k):
        out = _write(*a, **k)
        _mark("first_written")
        return out
    W.DatasetWriter.write_frame = write_frame
elif cmd == "lidar":
    import sim.backends as B
    _get = B.get_raycaster
    def get_raycaster(*a, **k):
        rc = _get(*a, **k)
        cast = rc.cast
        def marked_cast(*a2, **k2):
            _mark("first_frame")
            return cast(*a2, **k2)
        rc.cast = marked_cast
        return rc
    B.get_raycaster = get_raycaster
import sim.cli
try:
    code = sim.cli.main(sys.argv[2:])
finally:
    with open(os.environ["BENCH_TTFF_MARKS"], "w") as f:
        json.dump(marks, f)
sys.exit(code)
"""


def _variant(text: str) -> tuple[str, Path, dict]:
    """``NAME=TREE[:ENV=VAL[,ENV=VAL...]]``."""
    name, _, rest = text.partition("=")
    tree, _, envs = rest.partition(":")
    env = dict(kv.split("=", 1) for kv in envs.split(",") if kv)
    return name, Path(tree or ".").resolve(), env


def _tree_hash(out: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(q for q in out.rglob("*") if q.is_file()):
        h.update(str(p.relative_to(out)).encode() + b"\0" + hashlib.sha256(p.read_bytes()).digest())
    return h.hexdigest()


def run_once(command: str, tree: Path, env_extra: dict, cache: Path, work: Path) -> dict:
    out = work / "out"
    shutil.rmtree(out, ignore_errors=True)
    marks_file = work / "marks.json"
    marks_file.unlink(missing_ok=True)
    args = [a.replace("{out}", str(out)) for a in COMMANDS[command]]
    env = {**os.environ, **env_extra, "SIMGEN_CACHE": str(cache), "BENCH_TTFF_MARKS": str(marks_file),
           "PYTHONPATH": os.pathsep.join([str(tree)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])}
    load0 = os.getloadavg()[0]
    t0 = time.time()
    p = subprocess.Popen([sys.executable, "-c", _RUNNER, command, *args], env=env, cwd=work,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, ru = os.wait4(p.pid, 0)
    t1 = time.time()
    err = p.stderr.read().decode(errors="replace")
    p.stderr.close()
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode != 0:
        raise SystemExit(f"{command} in {tree} failed ({p.returncode}):\n{err[-2000:]}")
    marks = json.loads(marks_file.read_text()) if marks_file.exists() else {}
    rec = {"exit_wall": t1 - t0, "exit_cpu": ru.ru_utime + ru.ru_stime, "load": load0}
    if "first_frame" in marks:
        rec["first_wall"] = marks["first_frame"][0] - t0
        rec["first_cpu"] = marks["first_frame"][1]
        rec["first_main_cpu"] = marks["first_frame"][2]  # the marks are made on the main thread
    if "first_written" in marks:
        rec["written_wall"] = marks["first_written"][0] - t0
    if command == "generate":
        rec["bytes"] = _tree_hash(out)
    return rec


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--variant", action="append", default=[],
                    help="NAME=TREE[:ENV=VAL,...] (default: now=. , this checkout)")
    ap.add_argument("--commands", default="generate,lidar,scene-show")
    ap.add_argument("--modes", default="warm,cold")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--json", default=None, help="write every run's record here")
    a = ap.parse_args(argv)
    variants = [_variant(v) for v in (a.variant or [f"now={ROOT}"])]
    commands = [c for c in a.commands.split(",") if c]
    modes = [m for m in a.modes.split(",") if m]
    for c in commands:
        if c not in COMMANDS:
            raise SystemExit(f"unknown command {c!r} (expected one of {', '.join(COMMANDS)})")
    base = Path(tempfile.mkdtemp(prefix="bench_ttff_"))
    runs: dict[tuple, list] = {}
    try:
        for name, tree, env in variants:  # untimed warm-up: fills each variant's warm cache
            for c in commands:
                run_once(c, tree, env, base / f"cache-{name}", base)
        for r in range(a.rounds):
            for c in commands:
                for m in modes:
                    for name, tree, env in (variants if r % 2 == 0 else variants[::-1]):
                        cache = base / f"cache-{name}"
                        if m == "cold":
                            cache = base / "cache-cold"
                            shutil.rmtree(cache, ignore_errors=True)
                        runs.setdefault((c, m, name), []).append(run_once(c, tree, env, cache, base))
    finally:
        shutil.rmtree(base, ignore_errors=True)

    med = lambda xs: statistics.median(xs) if xs else float("nan")  # noqa: E731
    loads = [x["load"] for v in runs.values() for x in v]
    print(f"\nmachine: {os.cpu_count()} CPUs, load average {min(loads):.1f}-{max(loads):.1f} during the runs; "
          f"{a.rounds} rounds; medians (min-max)\n")
    print("| command | cache | variant | first frame wall s | first frame CPU s | main thread CPU s | frame written wall s "
          "| exit wall s | exit CPU s |")
    print("|---|---|---|---:|---:|---:|---:|---:|---:|")

    def cell(xs):
        return f"{med(xs):.2f} ({min(xs):.2f}-{max(xs):.2f})" if xs else "-"
    for (c, m, name), v in runs.items():
        print(f"| `{c}` | {m} | {name} | {cell([x['first_wall'] for x in v if 'first_wall' in x])} | "
              f"{cell([x['first_cpu'] for x in v if 'first_cpu' in x])} | "
              f"{cell([x['first_main_cpu'] for x in v if 'first_main_cpu' in x])} | "
              f"{cell([x['written_wall'] for x in v if 'written_wall' in x])} | {cell([x['exit_wall'] for x in v])} | "
              f"{cell([x['exit_cpu'] for x in v])} |")
    hashes = {x["bytes"] for v in runs.values() for x in v if "bytes" in x}
    if hashes:
        print(f"\ngenerate: {len(hashes)} distinct dataset hash(es) over every variant, mode and round"
              + ("" if len(hashes) == 1 else "  ** BYTES DIFFER **"))
    if a.json:
        Path(a.json).write_text(json.dumps({"|".join(k): v for k, v in runs.items()}, indent=1))
    return 0 if len(hashes) <= 1 else 1


if __name__ == "__main__":
    sys.exit(main())
