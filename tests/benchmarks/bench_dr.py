"""Generation speed with every randomizer of ``dr-town`` on vs the neutral town, in one run.

``python tests/benchmarks/bench_dr.py [--frames 48] [--size 96] [--frames-per-iteration K]``: the
segmentation demo's capture (town, random poses under the demo's rules, a SIZE x SIZE RGB +
semantic camera) generated with ``scenario=None`` and with ``scenario="dr-town"``,
alternating, each into a fresh folder; prints seconds, frames/s and the ratio (target >= 0.8x), of wall time and of the process's CPU
time (user + system, all threads, plus the forked set-up workers it waited for: the
load-independent figure on a shared box) and of the main
thread's CPU time (the critical path where set-up and effects run on other threads: on an idle
machine with a core to spare the run takes about this long).
The scene load is outside the timing (both share it); the BVH / MuJoCo builds are inside.
The heavy imports (MuJoCo, Warp, the backends) and the process's first GL context (the driver's
one-off set-up) are done before any timing, and the in-memory
compiled-model cache and the idle GL contexts are emptied before each run, so every run pays what
a fresh process pays (neutral: the town's model from the on-disk cache; dr-town: a new model per
randomized scene, its first renderer on a new GL context).

``--rounds N``: N neutral / dr pairs, back to back; the table is the best of each, then each
pair's ratio and their median (on a shared box the pairs spread by +-0.05-0.08).

``--frame-format compact``: both runs write compact frames (:mod:`sim.io.compact`) instead of v1.

``--task placerec``: the place-recognition demo's sim capture instead (``placerec demo-mix``'s
sim side: town seed 0, traversals sim_a..sim_d driven with the noise-free OS1-64 at 512
columns, a scan every 2 m, ``--frames`` per traversal, default 60); there each traversal is a
randomized scene (scope ``traversal``) and the neutral run derives one per traversal too (its
conditions' object changes), and there is no camera.

``--keep-models``: an upper bound, not a user's run: the randomized scenes' MuJoCo models are
kept in memory from round to round (rounds 2+ of the scenario compile none; it still derives its
scenes and builds their casters and render contexts), so it pays no more model set-up than
neutral's disk-cached town.

``--task cli``: what ``simgen generate --scene town [--scenario dr-town] --frames N`` makes with the
CLI's defaults: random mode under the scene-derived rules, the default rig (OS1-64 + a 640x480
RGB / semantic / depth / instance camera), compact frames, every labeler; capture seed 0.
"""
from __future__ import annotations

import argparse
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path


def _children_cpu() -> float:
    """CPU seconds (user + system) of this process's children that were waited for (the forked
    set-up workers of :mod:`sim.generation.setup_fork`)."""
    t = os.times()
    return t.children_user + t.children_system


def _keep_randomized_models(mjcf) -> None:
    """--keep-models: randomized (``one_off``) scenes' compiled models kept by content fingerprint."""
    real, kept = mjcf._cached_compile, {}

    def cached(scene, fingerprint, texture_size):
        if not scene.meta.get("one_off"):
            return real(scene, fingerprint, texture_size)
        key = (fingerprint, texture_size)
        if key not in kept:
            kept[key] = real(scene, fingerprint, texture_size)
        return kept[key]
    mjcf._cached_compile = cached


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", choices=("seg", "placerec", "cli"), default="seg")
    ap.add_argument("--frames", type=int, default=None, help="seg: frames (48); placerec: per traversal (60)")
    ap.add_argument("--size", type=int, default=96)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--scenario", default="dr-town")
    ap.add_argument("--frames-per-iteration", type=int, default=None, help="override the scenario's")
    ap.add_argument("--frame-format", choices=("v1", "compact"), default=None,
                    help="both runs' frame format (default v1; --task cli: compact, as the CLI)")
    ap.add_argument("--keep-models", action="store_true",
                    help="upper bound: keep the randomized scenes' MuJoCo models from round to round")
    a = ap.parse_args()
    if a.frame_format is None:
        a.frame_format = "compact" if a.task == "cli" else "v1"
    if a.frames is None:
        a.frames = 48 if a.task == "seg" else 60
    scenario = a.scenario if a.frames_per_iteration is None else {"extends": a.scenario,
                                                                  "frames_per_iteration": a.frames_per_iteration}
    from segmentation.demo import _rig, _rules
    from sim.generate import generate
    from sim.registry import load_scene

    town = load_scene("town", 0)
    rig = _rig(a.size)
    if a.task == "placerec":
        from placerec.demo import INTERVAL_M, SIM_TRAVERSALS
        from placerec.demo import _rig as _pr_rig
        from sim.capture.rig import rig_from_dict
        from sim.generate import generate_placerec

        pr_rig = rig_from_dict(_pr_rig(False, 512))

        def run(out, sc):
            generate_placerec("town", list(SIM_TRAVERSALS), out, rig=pr_rig, scenario=sc, frames=a.frames,
                              capture={"mode": "distance", "interval": INTERVAL_M}, seed=22, scene_seed=0,
                              progress=False, frame_format=a.frame_format)
        what = f"placerec: {len(SIM_TRAVERSALS)} traversals x {a.frames} frames, OS1-64 x 512"
        n_frames = len(SIM_TRAVERSALS) * a.frames
    elif a.task == "cli":
        from sim.capture.rig import default_rig

        cli_rig = default_rig("random")

        def run(out, sc):
            generate(town, "random", cli_rig, a.frames, out, seed=0, scenario=sc, progress=False,
                     frame_format=a.frame_format)
        what = f"cli: {a.frames} frames, the default rig (OS1-64 + 640x480 camera), scene-derived rules"
        n_frames = a.frames
    else:
        def run(out, sc):
            generate(town, "random", rig, a.frames, out, seed=202, rules=_rules(town), scenario=sc, progress=False,
                     frame_format=a.frame_format)
        what = f"seg: {a.frames} frames, {a.size}x{a.size} camera"
        n_frames = a.frames
    import sim.backends.mujoco_render.mjcf as mjcf
    if a.keep_models:
        _keep_randomized_models(mjcf)
    from sim.backends import get_raycaster, gl, resolve_backend
    from sim.backends.mujoco_render import MujocoRenderer  # (imports outside the timing)

    from sim.backends.mujoco_render._mj import _mujoco

    _mujoco()  # shared by both runs (the neutral one would otherwise pay the import)
    resolve_backend("auto")
    get_raycaster(town, "auto")
    MujocoRenderer(town, rig.cameras[0].spec).close()  # the process's first GL context: driver set-up, once
    tmp = Path(tempfile.mkdtemp(prefix="bench_dr_"))
    times: dict[str, list[float]] = {"neutral": [], a.scenario: []}
    cpu: dict[str, list[float]] = {"neutral": [], a.scenario: []}
    main: dict[str, list[float]] = {"neutral": [], a.scenario: []}
    try:
        for r in range(a.rounds):
            for name, sc in (("neutral", None), (a.scenario, scenario)):
                out = tmp / f"{name}_{r}"
                mjcf._CACHE.clear()  # as in a fresh process
                getattr(gl, "free_idle_contexts", lambda: None)()  # ... which has no GL context to reuse
                t, c, m, k = time.perf_counter(), time.process_time(), time.thread_time(), _children_cpu()
                run(out, sc)
                times[name].append(time.perf_counter() - t)
                cpu[name].append(time.process_time() - c + _children_cpu() - k)  # + forked set-up workers'

                main[name].append(time.thread_time() - m)
                shutil.rmtree(out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    fpi = f", frames_per_iteration {a.frames_per_iteration or 'as in the scenario'}" if a.task == "seg" else ""
    fmt = "" if a.frame_format == "v1" else f", {a.frame_format} frames"
    fmt += ", randomized models kept across rounds (an upper bound)" if a.keep_models else ""
    print(f"load average {os.getloadavg()[0]:.2f}; {what}{fpi}{fmt}")
    best = {k: min(v) for k, v in times.items()}
    best_cpu = {k: min(v) for k, v in cpu.items()}
    best_main = {k: min(v) for k, v in main.items()}
    for k, v in best.items():
        print(f"{k:>12}: {v:7.1f} s  {n_frames / v:6.2f} frames/s  (CPU {best_cpu[k]:.1f} s, main thread {best_main[k]:.2f} s)")
    print(f"speed ratio {a.scenario} / neutral: {best['neutral'] / best[a.scenario]:.2f}x wall, "
          f"{best_cpu['neutral'] / best_cpu[a.scenario]:.2f}x CPU (target >= 0.8x)")
    if a.rounds > 1:  # each round's neutral / dr pair ran back to back: its ratio, and their spread
        pw = sorted(n / d for n, d in zip(times["neutral"], times[a.scenario]))
        pc = sorted(n / d for n, d in zip(cpu["neutral"], cpu[a.scenario]))
        print(f"per round: wall {', '.join(f'{r:.2f}' for r in pw)} (median {statistics.median(pw):.2f}x), "
              f"CPU {', '.join(f'{r:.2f}' for r in pc)} (median {statistics.median(pc):.2f}x)")


if __name__ == "__main__":
    main()
