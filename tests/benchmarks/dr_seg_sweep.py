"""Issue 15, segmentation: does randomized sim (``dr-town``) help when mixed with real data?

One command, resumable (every training run is a :func:`segmentation.train.train_run` folder under
``--out``; finished runs are skipped, interrupted ones resume from their checkpoint)::

    python tests/benchmarks/dr_seg_sweep.py --out /tmp/segdr all

Phases (``all`` = data, sweep, plot; ``converge``, ``tune``, ``ablate`` and ``pretrain`` are run on their own):

- ``data``: the stand-in real domain exactly as :func:`segmentation.demo.make_domains` makes it
  (park scene, random appearance, seed 0) with a larger pool, the neutral town sim domain and the
  randomized one (:func:`segmentation.demo.make_sim_domain` with ``--scenario``), all at
  ``--render-size`` px (the demo's 96; the loader resizes to ``--size``), rendered in a spawned
  child process (MuJoCo and torch never share one).
- real splits: ``--test`` real images held out (fixed seed), then ``--val`` (fixed seed,
  ``data.val_count``), training draws the rest; all three disjoint, the same for every run.
- ``converge``: real-only for increasing steps, validation only (``train.eval_test: false``).
- ``tune``: randomized-sim variants (``--disable`` groups / scenario files) sim-only, validation only.
- ``sweep``: real-only, sim-only and real + sim at several shares for neutral and randomized sim,
  ``--seeds`` seeds, at ``--steps``; the test split is scored once per run (final settings only).
- ``ablate``: randomized sim at one share with one randomizer group left out at a time (``--disable``).
- ``pretrain``: sim-only pretraining (``--pretrain-steps``, or an earlier sweep's sim-only runs with
  ``--pretrain-from``), then real fine-tuning from those weights (``model.init``) for each of
  ``--finetune-steps``, validation only; ``--score-test`` scores the test split once for the budget
  chosen on validation and pairs it per seed with the real-only runs in ``--baseline``.
- ``plot``: ``--results``/seg_dr_mix.csv and .png (test tree IoU vs sim share, both sim kinds,
  mean over seeds with the min-max band and the single seeds).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

GROUPS = ("placement", "shape", "appearance", "lighting", "camera")
# the columns that name one run of a phase's CSV: a re-run replaces that row, other rows are kept
# (a call with other variants / steps / groups adds to the file instead of overwriting it)
_RUN = ("real", "sim", "seed", "steps")
ROW_KEY = {"tune": ("variant", *_RUN), "converge": _RUN, "ablate": ("left_out", *_RUN)}


def _gen_child(out: str, size: int, n_real: int, n_sim: int, n_dr: int, scenario, disable) -> None:
    from segmentation.demo import make_domains, make_sim_domain

    out = Path(out)
    make_domains(out, size=size, n_real=n_real, n_sim=n_sim, seed=0, progress=False)
    if n_dr and scenario:
        make_sim_domain(out / sim_folder(scenario, disable), size=size, n=n_dr, seed=0, scenario=scenario,
                        disable=list(disable) if disable else None, progress=False)


def sim_folder(scenario, disable=()) -> str:
    """The randomized sim dataset's folder name (under ``OUT/data``)."""
    name = Path(str(scenario)).stem if scenario else "town"
    return f"sim_{name}" + "".join(f"_no-{d}" for d in sorted(disable or ()))


def generate_data(args, scenario=None, disable=(), n_dr: int | None = None) -> None:
    import multiprocessing as mp

    p = mp.get_context("spawn").Process(target=_gen_child, args=(
        str(args.out / "data"), args.render_size, args.real_pool, args.sim_pool,
        args.sim_pool if n_dr is None else n_dr, scenario, tuple(disable)))
    p.start()
    p.join()
    if p.exitcode != 0:
        raise SystemExit(f"data generation failed (exit code {p.exitcode})")


def base_cfg(args, sim: str | None, steps: int, eval_test: bool, init: str | None = None):
    from segmentation.train import RunConfig

    data = {"real": str(args.out / "data" / "real_standin_park"), "test_count": args.test, "val_count": args.val,
            "target": ["tree"], "size": [args.size, args.size]}
    if sim:
        data["sim"] = str(args.out / "data" / sim)
    return RunConfig.from_dict({
        "data": data, "mix": {"real": 0, "val_fraction": 0.0},
        "model": {"encoder": "mobilenet_v2", **({"init": init} if init else {})},
        "train": {"steps": steps, "batch": args.batch, "lr": args.lr, "checkpoint_every": 50, "log_every": 10,
                  "precise_bn": 8, "device": args.device, "eval_test": eval_test},
        "seed": 0})


def run_cells(args, folder: str, sim: str | None, cells, steps: int, eval_test: bool, seeds,
              init: str | None = None) -> list[dict]:
    """Train (or skip) every (real, sim, seed) cell in ``OUT/folder``; the sweep machinery's rows
    (``init``: every cell starts from this whole-model file, ``model.init``)."""
    from segmentation.sweep import collect_results, run_sweep

    if args.phase == "plot":  # finished runs only, nothing trained
        return [x for x in collect_results(args.out / folder) if (x["real"], x["sim"]) in set(cells)
                and x["seed"] in seeds and x["steps"] == steps]
    cfg = base_cfg(args, sim, steps, eval_test, init)
    rows = []
    for r, s in cells:
        rows += [x for x in run_sweep(cfg, args.out / folder, [r], [s], list(seeds), progress=False,
                                      log=lambda m: None, plot_title=folder)
                 if (x["real"], x["sim"]) == (r, s) and x["seed"] in seeds]
    return rows


def _table(rows, key="val_iou_tree", by=("real", "sim")):
    out = {}
    for r in rows:
        out.setdefault(tuple(r[b] for b in by), []).append(r[key])
    return {k: (float(np.mean(v)), float(np.min(v)), float(np.max(v)), len(v)) for k, v in sorted(out.items())}


def converge(args) -> None:
    rows = []
    for steps in args.converge_steps:
        for row in run_cells(args, f"converge/steps{steps}", None, [(args.real, 0)], steps, False,
                             range(args.converge_seeds)):
            rows.append({"steps": steps, **row})
        m = _table([r for r in rows if r["steps"] == steps])[(args.real, 0)]
        print(f"real-only {args.real} real, {steps} steps: validation tree IoU {m[0]:.4f} ({m[1]:.4f}-{m[2]:.4f}, "
              f"{m[3]} seeds)", flush=True)
    from sim.io.atomic import atomic_merge_csv
    atomic_merge_csv(args.out / "converge.csv", rows, ROW_KEY["converge"])


def sweep_plan(args):
    """[(kind, folder, sim dataset, [(real, sim), ...])] of the final sweep."""
    dr = sim_folder(args.scenario)
    mix = [(args.real, s) for s in args.sim_counts]
    plan = [("real-only", "sweep/real", None, [(args.real, 0)])]
    for kind, ds in (("neutral", "sim_town"), ("randomized", dr)):
        folder = f"sweep/{kind}" if ds in ("sim_town", "sim_dr-town") else f"sweep/{kind}-{ds[4:]}"
        plan.append((kind, folder, ds, mix + ([] if args.no_sim_only else [(0, args.sim_only)])))
    return plan


def _complete(args, ds: str) -> bool:
    """The sim dataset ``OUT/data/ds`` is finished (``dataset.json`` exists from a run's start;
    ``complete`` turns true at its end; an interrupted one is regenerated, which resumes)."""
    import json

    f = args.out / "data" / ds / "dataset.json"
    try:
        return bool(json.loads(f.read_text()).get("complete"))
    except (OSError, ValueError, AttributeError):
        return False


def sweep(args, on_seed=None) -> list[dict]:
    """Every cell of :func:`sweep_plan` for seed 0, then seed 1, ... (``on_seed(rows)`` after each)."""
    rows = []
    for seed in range(args.first_seed, args.seeds):
        for kind, folder, ds, cells in sweep_plan(args):
            if ds and not _complete(args, ds):
                print(f"skipping {kind}: no dataset {ds} yet", flush=True)
                continue
            for row in run_cells(args, folder, ds, cells, args.steps, True, [seed]):
                rows.append({"sim_kind": kind if row["sim"] else "real-only", **row})
        print(f"seed {seed}: done", flush=True)
        if on_seed:
            on_seed(rows)
    return rows


def tune(args) -> None:
    """Sim-only on randomized variants, validation only (1..n seeds): picks the scenario settings."""
    rows = []
    for spec in args.variants:
        disable = [d for d in spec.split("+") if d and d != "all"]
        ds = sim_folder(args.scenario, disable)
        if not _complete(args, ds):
            generate_data(args, args.scenario, disable, n_dr=args.sim_only)
        cells = [(0, args.sim_only)] + ([(args.real, args.tune_sim)] if args.tune_sim else [])
        for row in run_cells(args, f"tune/{ds}", ds, cells, args.steps, False, range(args.tune_seeds)):
            rows.append({"variant": ds, **row})
    for (v, r, s), m in _table(rows, by=("variant", "real", "sim")).items():
        print(f"{v:40s} real {r:3d} sim {s:3d}: validation tree IoU {m[0]:.4f} ({m[1]:.4f}-{m[2]:.4f}, {m[3]})")
    from sim.io.atomic import atomic_merge_csv
    atomic_merge_csv(args.out / "tune.csv", rows, ROW_KEY["tune"])  # earlier calls' variants are kept


def ablate(args) -> None:
    rows = []
    for g in GROUPS:
        ds = sim_folder(args.scenario, [g])
        if not _complete(args, ds):
            generate_data(args, args.scenario, [g], n_dr=max(args.ablate_sim, args.sim_only))
        cells = [(args.real, args.ablate_sim)] + ([(0, args.sim_only)] if args.ablate_sim_only else [])
        for row in run_cells(args, f"ablate/{ds}", ds, cells, args.steps, True, range(args.ablate_seeds)):
            rows.append({"left_out": g, **row})
        for (r, s), m in _table([x for x in rows if x["left_out"] == g], key="test_iou_tree").items():
            print(f"without {g:10s} real {r} sim {s}: test tree IoU {m[0]:.4f} ({m[1]:.4f}-{m[2]:.4f}, {m[3]})",
                  flush=True)
    from sim.io.atomic import atomic_merge_csv
    atomic_merge_csv(args.out / "ablate.csv", rows, ROW_KEY["ablate"])


def _sweep_dir(kind: str, ds: str) -> str:
    return f"sweep/{kind}" if ds in ("sim_town", "sim_dr-town") else f"sweep/{kind}-{ds[4:]}"


def _finished(run: Path, steps: int) -> dict:
    import json

    f = run / "metrics.json"
    if not f.is_file():
        raise SystemExit(f"{run}: not a finished run (no metrics.json)")
    m = json.loads(f.read_text())
    if m.get("step") != steps:
        raise SystemExit(f"{run}: trained {m.get('step')} steps, expected {steps} (--pretrain-steps)")
    return m


def score_test_once(run: Path) -> float:
    """The test tree IoU of a finished validation-only run (``train.eval_test: false``), scored from
    its final checkpoint once and kept in ``RUN/test_once.json`` (later calls read that file)."""
    import json

    from segmentation.train import eval_run
    from sim.io.atomic import atomic_write_json

    f = run / "test_once.json"
    if not f.is_file():
        m = eval_run(run, split="test", progress=False)
        atomic_write_json(f, {"test": {"miou": m["miou"], "iou": m["iou"], "images": m["images"]},
                              "classes": m["classes"], "checkpoint": m["checkpoint"]})
    m = json.loads(f.read_text())
    return m["test"]["iou"][m["classes"].index("tree")]


def pretrain(args) -> list[dict]:
    """Sim pretraining, then real fine-tuning: per seed and sim kind, a sim-only run (``--sim-only``
    images, ``--pretrain-steps``; trained here under ``OUT/pretrain``, or taken from an earlier
    sweep's finished sim-only runs with ``--pretrain-from ROOT``), then ``--real`` real images from
    its final weights (``model.init``) for each of ``--finetune-steps``, validation only. The
    fine-tuning budget is chosen per kind on validation (mean over the seeds run); with
    ``--score-test`` the chosen runs' test split is scored once (``test_once.json``) and compared
    paired per seed with the real-only runs under ``--baseline`` (``real<R>_sim0_seed<K>``)."""
    import json

    kinds = [("randomized", sim_folder(args.scenario)), ("neutral", "sim_town")]
    kinds = [k for k in kinds if k[0] in args.kinds]
    rows = []
    for seed in range(args.first_seed, args.seeds):
        for kind, ds in kinds:
            cell = f"real0_sim{args.sim_only}_seed{seed}"
            if args.pretrain_from:
                pre = args.pretrain_from / _sweep_dir(kind, ds) / "runs" / cell
                _finished(pre, args.pretrain_steps)
            else:
                folder = f"pretrain/{kind}_sim{args.sim_only}_steps{args.pretrain_steps}"
                run_cells(args, folder, ds, [(0, args.sim_only)], args.pretrain_steps, False, [seed])
                pre = args.out / folder / "runs" / cell
            pm = json.loads((pre / "metrics.json").read_text())
            for ft in args.finetune_steps:
                folder = f"pretrain/{kind}_sim{args.sim_only}_steps{args.pretrain_steps}_ft{ft}"
                for r in run_cells(args, folder, None, [(args.real, 0)], ft, False, [seed],
                                   init=str(pre / "checkpoint.pt")):
                    rows.append({"sim_kind": kind, "pretrain": str(pre), "pretrain_steps": args.pretrain_steps,
                                 "pretrain_val_iou_tree": pm["val"]["iou"][pm["classes"].index("tree")],
                                 "finetune_steps": ft, **r, "run": str(args.out / folder / "runs" / r["run"])})
                print(f"{kind} seed {seed} pretrain {args.pretrain_steps} + fine-tune {ft}: validation tree IoU "
                      f"{rows[-1]['val_iou_tree']:.4f}", flush=True)
    chosen = {}
    for (kind, ft), m in _table(rows, by=("sim_kind", "finetune_steps")).items():
        print(f"{kind:10s} pretrain {args.pretrain_steps} + fine-tune {ft:4d}: validation tree IoU {m[0]:.4f} "
              f"({m[1]:.4f}-{m[2]:.4f}, {m[3]} seeds)")
        if kind not in chosen or m[0] > chosen[kind][1]:
            chosen[kind] = (ft, m[0])
    for kind, (ft, v) in chosen.items():
        print(f"{kind}: fine-tuning budget chosen on validation: {ft} steps (validation {v:.4f})")
    if args.score_test:
        for r in rows:
            if r["finetune_steps"] == chosen[r["sim_kind"]][0]:
                r["test_iou_tree"] = score_test_once(Path(r["run"]))
                base = args.baseline / f"real{args.real}_sim0_seed{r['seed']}" if args.baseline else None
                if base is not None and (base / "metrics.json").is_file():
                    bm = json.loads((base / "metrics.json").read_text())
                    r["baseline_test_iou_tree"] = bm["test"]["iou"][bm["classes"].index("tree")]
                    r["paired_diff"] = r["test_iou_tree"] - r["baseline_test_iou_tree"]
        for kind, (ft, _) in chosen.items():
            sub = [r for r in rows if r["sim_kind"] == kind and r["finetune_steps"] == ft]
            t = [r["test_iou_tree"] for r in sub]
            d = [r["paired_diff"] for r in sub if "paired_diff" in r]
            print(f"{kind}: pretrain {args.pretrain_steps} + fine-tune {ft}, test tree IoU {np.mean(t):.4f} "
                  f"({min(t):.4f}-{max(t):.4f}, {len(t)} seeds)" + (
                      f"; paired diff. to real-only {np.mean(d):+.4f} ({min(d):+.4f}..{max(d):+.4f})" if d else ""))
    from sim.io.atomic import atomic_write_csv
    atomic_write_csv(args.out / f"pretrain_steps{args.pretrain_steps}.csv", rows)
    if args.score_test:
        plot_pretrain(args, [r for r in rows if r["finetune_steps"] == chosen[r["sim_kind"]][0]])
    return rows


def plot_pretrain(args, rows: list[dict]) -> None:
    """``--results``/seg_dr_pretrain.{csv,png}: test tree IoU per seed of real-only, sim-only
    (the pretraining runs, as scored when they were trained) and pretrain + fine-tune, per sim kind."""
    import json

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sim.io.atomic import atomic_save_figure, atomic_write_csv

    def tree(run):
        m = json.loads((Path(run) / "metrics.json").read_text())
        return m["test"]["iou"][m["classes"].index("tree")] if m.get("test") else None

    out = []
    for r in rows:
        out += [{"setting": "real only", "sim_kind": "", "seed": r["seed"], "test_iou_tree": r.get("baseline_test_iou_tree")},
                {"setting": "sim only (pretraining)", "sim_kind": r["sim_kind"], "seed": r["seed"],
                 "test_iou_tree": tree(r["pretrain"])},
                {"setting": "pretrain + fine-tune", "sim_kind": r["sim_kind"], "seed": r["seed"],
                 "test_iou_tree": r["test_iou_tree"], "paired_diff": r.get("paired_diff")}]
    seen, uniq = set(), []
    for r in out:  # the real-only row once per seed
        key = (r["setting"], r["sim_kind"], r["seed"])
        if key not in seen and r["test_iou_tree"] is not None:
            seen.add(key)
            uniq.append(r)
    args.results.mkdir(parents=True, exist_ok=True)
    atomic_write_csv(args.results / "seg_dr_pretrain.csv", uniq,
                     ["setting", "sim_kind", "seed", "test_iou_tree", "paired_diff"])
    cols = [("real only", ""), ("sim only (pretraining)", "neutral"), ("pretrain + fine-tune", "neutral"),
            ("sim only (pretraining)", "randomized"), ("pretrain + fine-tune", "randomized")]
    cols = [c for c in cols if any((r["setting"], r["sim_kind"]) == c for r in uniq)]
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=120)
    seeds = sorted({r["seed"] for r in uniq})
    for j, (setting, kind) in enumerate(cols):
        v = {r["seed"]: r["test_iou_tree"] for r in uniq if (r["setting"], r["sim_kind"]) == (setting, kind)}
        c = "gray" if not kind else ("C0" if kind == "neutral" else "C1")
        ys = [v[k] for k in seeds if k in v]
        ax.bar(j, np.mean(ys), color=c, alpha=0.35, width=0.6)
        ax.errorbar(j, np.mean(ys), yerr=[[np.mean(ys) - min(ys)], [max(ys) - np.mean(ys)]], color=c, capsize=4)
        ax.plot([j] * len(ys), ys, "o", color=c, markersize=4)
    base = {r["seed"]: r["test_iou_tree"] for r in uniq if r["setting"] == "real only"}
    if base:
        ax.axhline(np.mean(list(base.values())), color="gray", ls="--", lw=0.8)
        ax.axhline(0.9 * np.mean(list(base.values())), color="gray", ls=":", lw=0.8, label="0.9x real only")
    ax.set_xticks(range(len(cols)))
    ax.set_xticklabels([f"{s}\n{k or str(args.real) + ' real'}" for s, k in cols], fontsize=7)
    ax.set_ylabel("test tree IoU (stand-in real, 100 images)")
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(alpha=0.3, axis="y")
    ft = sorted({r["finetune_steps"] for r in rows})
    ax.set_title(f"segmentation: sim pretraining ({args.sim_only} sim, {args.pretrain_steps} steps) then {args.real} "
                 f"real ({'/'.join(map(str, ft))} steps), {len(seeds)} seeds\n(MobileNetV2 DeepLabV3+ from scratch, "
                 f"{args.size}px; bar = mean, whisker = min-max, dots = seeds)", fontsize=9)
    fig.tight_layout()
    atomic_save_figure(args.results / "seg_dr_pretrain.png", fig)
    plt.close(fig)


def plot(args, rows: list[dict]) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sim.io.atomic import atomic_save_figure, atomic_write_csv

    args.results.mkdir(parents=True, exist_ok=True)
    cols = ["sim_kind", "real", "sim", "sim_share", "seed", "steps", "val_iou_tree", "test_iou_tree", "val_miou",
            "test_miou", "final_loss", "run"]
    atomic_write_csv(args.results / "seg_dr_mix.csv", [{c: r.get(c) for c in cols} for r in rows], cols)
    base = [r for r in rows if r["sim_kind"] == "real-only"]
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    for k, kind in enumerate(("neutral", "randomized")):
        sub = base + [r for r in rows if r["sim_kind"] == kind]
        if len(sub) == len(base):
            continue
        xs = sorted({r["sim_share"] for r in sub})
        vals = [[r["test_iou_tree"] for r in sub if r["sim_share"] == x] for x in xs]
        mean = np.array([np.mean(v) for v in vals])
        c = f"C{k}"
        ax.plot(xs, mean, "-o", color=c, label=f"{kind} town sim (mean of {max(map(len, vals))} seeds)")
        ax.fill_between(xs, [min(v) for v in vals], [max(v) for v in vals], color=c, alpha=0.2, linewidth=0)
        for x, v in zip(xs, vals):
            ax.plot([x] * len(v), v, ".", color=c, alpha=0.6, markersize=4)
    if base:
        m = np.mean([r["test_iou_tree"] for r in base])
        ax.axhline(m, color="gray", ls="--", lw=0.8, label=f"real only ({args.real} real)")
    ax.set_xlabel(f"sim share of training images ({args.real} real + sim added; 1 = {args.sim_only} sim only)")
    ax.set_ylabel("test tree IoU (stand-in real)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"segmentation: neutral vs randomized sim, MobileNetV2 from scratch, {args.size}px, "
                 f"{args.steps} steps\n(STAND-IN real: simulated park, random appearance; band: min-max over seeds)",
                 fontsize=9)
    fig.tight_layout()
    atomic_save_figure(args.results / "seg_dr_mix.png", fig)
    plt.close(fig)
    for (kind, s), m in _table(rows, key="test_iou_tree", by=("sim_kind", "sim")).items():
        share = next(r["sim_share"] for r in rows if r["sim_kind"] == kind and r["sim"] == s)
        print(f"{kind:10s} sim {s:3d} (share {share:.2f}): test tree IoU {m[0]:.4f} ({m[1]:.4f}-{m[2]:.4f}, {m[3]} seeds)")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("phase", choices=("data", "converge", "tune", "sweep", "ablate", "pretrain", "plot", "all"))
    p.add_argument("--out", type=Path, default=Path("/tmp/segdr"))
    p.add_argument("--results", type=Path, default=ROOT / "tests" / "benchmarks" / "results")
    p.add_argument("--render-size", type=int, default=96, help="rendered px (the demo's 96)")
    p.add_argument("--size", type=int, default=64, help="training px (the loader resizes)")
    p.add_argument("--real-pool", type=int, default=96, help="stand-in real images generated")
    p.add_argument("--sim-pool", type=int, default=80, help="sim images generated per sim kind")
    p.add_argument("--test", type=int, default=40, help="real test images (fixed hold-out)")
    p.add_argument("--val", type=int, default=24, help="real validation images (fixed hold-out)")
    p.add_argument("--real", type=int, default=20, help="real training images")
    p.add_argument("--sim-counts", type=lambda t: [int(x) for x in t.split(",")], default=[20])
    p.add_argument("--sim-only", type=int, default=60, help="sim images of the sim-only runs")
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--lr", type=float, default=0.002)
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--device", default="cpu", help="training device: cpu | cuda (the GPU script)")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--no-sim-only", action="store_true", help="sweep: leave out the sim-only cells")
    p.add_argument("--first-seed", type=int, default=0,
                   help="sweep: train seeds first-seed..seeds-1 only (parallel processes, one seed each)")
    p.add_argument("--scenario", default="dr-town", help="the randomized sim's scenario (file or built-in name)")
    p.add_argument("--converge-steps", type=lambda t: [int(x) for x in t.split(",")], default=[100, 200, 400, 800])
    p.add_argument("--converge-seeds", type=int, default=2)
    p.add_argument("--variants", type=lambda t: t.split(","), default=["all"],
                   help="tune: comma-separated variants, each 'all' or groups to disable joined by '+'")
    p.add_argument("--tune-seeds", type=int, default=1)
    p.add_argument("--tune-sim", type=int, default=0, help="tune: also a mixed cell with this many sim (0: sim-only)")
    p.add_argument("--ablate-sim", type=int, default=20)
    p.add_argument("--ablate-seeds", type=int, default=1)
    p.add_argument("--ablate-sim-only", action="store_true")
    p.add_argument("--pretrain-steps", type=int, default=100, help="pretrain: sim-only steps")
    p.add_argument("--pretrain-from", type=Path, default=None,
                   help="pretrain: an earlier sweep's --out whose finished sim-only runs are the pretraining")
    p.add_argument("--finetune-steps", type=lambda t: [int(x) for x in t.split(",")], default=[300, 600])
    p.add_argument("--kinds", type=lambda t: t.split(","), default=["randomized", "neutral"])
    p.add_argument("--score-test", action="store_true",
                   help="pretrain: score the test split once for the validation-chosen fine-tuning budget")
    p.add_argument("--baseline", type=Path, default=None,
                   help="pretrain: real-only run folders (real<R>_sim0_seed<K>) for the paired comparison")
    args = p.parse_args(argv)
    args.out = args.out.resolve()
    if args.phase in ("data", "all"):
        generate_data(args)
        generate_data(args, args.scenario)
    if args.phase == "converge":
        converge(args)
    if args.phase == "tune":
        tune(args)
    if args.phase == "ablate":
        ablate(args)
    if args.phase == "pretrain":
        pretrain(args)
    if args.phase in ("sweep", "plot", "all"):
        rows = sweep(args, on_seed=lambda rows: plot(args, rows) if args.phase != "plot" else None)
        plot(args, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
