"""``simgen placerec demo-mix``: the place-recognition sim:real sweep end to end, no real data.

The "real" domain is a STAND-IN, labelled as such in the log and the plot: the town built with
another seed (other object placement and looks) scanned by an OS1-64 with the preset's
realistic noise model (``scenes/rigs/os1-64-standin-real.yaml``), traversals ``train``,
``gallery``, ``q1`` (changed conditions: the test query) and ``v1``, ``v2`` (changed conditions
too: the validation queries, for choosing epochs and randomizer ranges; ``split="val"``). The
validation traversals come after the others, so ``train``, ``gallery`` and ``q1`` are the bytes
they were before they existed (traversal seeds go by index). The "sim" domain is the town of
seed 0 scanned by a noise-free OS1-64 (``scenes/rigs/os1-64-clean.yaml``), traversals
``sim_a`` .. ``sim_d``; with ``scenario`` (a scenario file or a built-in name such as
``dr-town``) its traversals are randomized by that scenario (``simgen generate-placerec
--scenario``). Both are generated (in a spawned process: this package never imports the ray
caster) and read back through :func:`sim.dataset.open`. Then :func:`placerec.sweep.run_sweep`
over the sim shares (1 = sim only), scored on the real gallery and the split's queries.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

STAND_IN = "STAND-IN 'real' domain: simulated town (other seed, noisy OS1-64), not real data"
REAL_TRAVERSALS = ("train", "gallery", "q1", "v1", "v2")
SIM_TRAVERSALS = ("sim_a", "sim_b", "sim_c", "sim_d")
INTERVAL_M = 2.0  # a frame every 2 m of the drive
QUERIES = {"test": ["q1", "v1", "v2"], "val": ["v1", "v2"]}  # test runs also report v1, v2 (best share on val)


def _rig(noise: bool, columns: int) -> dict:
    """The demo's rig file (``scenes/rigs/os1-64-standin-real.yaml`` or ``os1-64-clean.yaml``) with
    ``columns`` columns. The ``scenes`` package is located, not imported (no scene factories)."""
    import importlib.util

    from sim.yamlio import read_yaml

    root = Path(importlib.util.find_spec("scenes").submodule_search_locations[0])
    d = read_yaml(root / "rigs" / ("os1-64-standin-real.yaml" if noise else "os1-64-clean.yaml"))
    d["sensors"][0].setdefault("options", {})["columns"] = int(columns)
    return d


def check_demo_args(*, columns: int, frames: int | None, seeds: int, width: int | None, height: int | None,
                    device=None, scenario: str | None = None, disable: Sequence[str] | None = None,
                    epochs: int = 1, steps: int = 1, tiny_width: int = 1, data: str | Path | None = None) -> None:
    """Refuse the demo's flags before anything is generated or written (a :class:`ConfigError`
    naming the flag): ``columns`` must be a column mode of the OS1-64 preset (both domains' rigs
    are built from it); the panorama ``width`` (default ``min(256, columns)``) and ``height``
    (default the 64 scanned rows) at least the tiny backbone's smallest input
    (:attr:`placerec.backbones.TinyNet.min_input` pixels); ``frames``, ``seeds``, ``epochs``,
    ``steps`` and ``tiny_width`` >= 1;
    ``device``, ``scenario`` and ``disable`` as the later steps would check them; ``frames`` at most
    one lap's and, with ``data`` (the datasets' folder), the frames still to generate within the
    free disk space there (:func:`_check_demo_size`): a huge ``--frames`` is one line, not a long
    silent start."""
    from sim.capture.rig import rig_from_dict
    from sim.errors import ConfigError

    from .backbones import TinyNet

    for noise in (True, False):
        try:
            rig_from_dict(_rig(noise, columns))
        except ConfigError as e:
            raise ConfigError("--columns", f"options.{e.field}" if e.field else None, e.problem) from None
    for flag, v in (("--frames", frames), ("--seeds", seeds), ("--epochs", epochs), ("--steps", steps),
                    ("--tiny-width", tiny_width)):
        if v is not None and v < 1:
            raise ConfigError(None, flag, f"expected an integer >= 1, got {v}")
    if frames is not None and frames >= 1:
        _check_demo_size(columns, frames, data, scenario, disable)
    small = TinyNet.min_input
    for flag, v, default in (("--width", width, min(256, columns)), ("--height", height, 64)):
        if (v if v is not None else default) < small:
            what = f"the panorama {flag[2:]} (default {default})" if v is None else f"a panorama {flag[2:]}"
            raise ConfigError(None, flag, f"expected {what} >= {small} (the tiny backbone pools 4 times), "
                              f"got {v if v is not None else default}")
    if device is not None:
        from sim.devices import check_device
        check_device(device, "--device")
    if scenario is not None:
        from sim.randomize import load_scenario
        sc = load_scenario(scenario)
        if disable:
            try:
                sc.without(disable)
            except ConfigError as e:
                raise ConfigError(None, "--disable", e.problem) from None
    elif disable:
        raise ConfigError(None, "--disable", f"expected --scenario with it (neutral sim has no randomizers), "
                          f"got {','.join(disable)}")


def _check_demo_size(columns: int, frames: int, data, scenario=None, disable=None) -> None:
    """The demo's two generate-placerec runs (``frames`` per traversal): at most the frames of one
    lap (what a traversal can hold), and (``data`` given) the frames not yet in ``data`` within
    its free disk space (:func:`sim.budget.disk_bytes`, a lower estimate)."""
    from sim.budget import disk_bytes, fmt_bytes, free_bytes
    from sim.capture.rig import rig_from_dict
    from sim.errors import ConfigError

    from sim.registry import load_scene  # pure data (no ray caster); the generation reuses the cached build
    from sim.scene import route_length

    length = route_length(load_scene("town", 1).routes["loop"], closed=True)
    most = int(length // INTERVAL_M) + 1  # a traversal is one lap: generate-placerec stops there
    if frames > most:  # 10**8 silently became the whole lap (740 frames, 12 x the default) after a long start
        raise ConfigError(None, "--frames", f"expected at most {most} (frames per traversal: one lap of the "
                          f"{length:.0f} m town loop, one every {INTERVAL_M:g} m), got {frames}")
    n_real, n_sim = len(REAL_TRAVERSALS), len(SIM_TRAVERSALS)
    if data is None:
        return
    need = 0.0
    for noise, name, n in ((True, "real_standin_val", n_real), (False, sim_dir_name(scenario, disable), n_sim)):
        f = Path(data) / name / "frames"
        done = sum(1 for p in f.iterdir() if p.is_dir()) if f.is_dir() else 0
        need += disk_bytes(rig_from_dict(_rig(noise, columns)), max(0, n * frames - done))
    free, where = free_bytes(data)
    if need > free:
        raise ConfigError(None, "--frames", f"expected a frame count whose datasets fit the free space at {where} "
                          f"({fmt_bytes(free)}), got {frames} frames per traversal ({n_real} + {n_sim} traversals): "
                          f"at least about {fmt_bytes(need)}")


def sim_dir_name(scenario: str | None, disable: Sequence[str] | None = None) -> str:
    """``sim`` (neutral) or ``sim_<scenario name>[_no-<group>...]`` (one folder per setting)."""
    if scenario is None:
        return "sim"
    name = "sim_" + "".join(c if c.isalnum() or c in "-_" else "_" for c in Path(str(scenario)).stem)
    return name + "".join(f"_no-{g}" for g in sorted(disable or ()))


def make_mix_domains(out: str | Path, *, columns: int = 512, frames: int | None = 60, interval_m: float = INTERVAL_M,
                     seed: int = 0, backend: str = "auto", progress: bool = True,
                     scenario: str | None = None, disable: Sequence[str] | None = None) -> tuple[Path, Path]:
    """Generate (or resume) the stand-in real and the sim place-recognition datasets
    (``out/real_standin_val``, ``out/`` :func:`sim_dir_name`); ``disable``: randomizer groups
    or names of the scenario left out (leave-one-group-out ablations)."""
    from sim.capture.rig import rig_from_dict
    from sim.generate import generate_placerec

    out = Path(out)
    cap = {"mode": "distance", "interval": float(interval_m)}
    real = generate_placerec("town", list(REAL_TRAVERSALS), out / "real_standin_val",
                             rig=rig_from_dict(_rig(True, columns)),
                             capture=cap, frames=frames, seed=seed + 11, scene_seed=seed + 1, backend=backend,
                             progress=progress)
    kw = {} if scenario is None else {"scenario": scenario, "disable": list(disable) if disable else None}
    sim = generate_placerec("town", list(SIM_TRAVERSALS), out / sim_dir_name(scenario, disable),
                            rig=rig_from_dict(_rig(False, columns)),
                            capture=cap, frames=frames, seed=seed + 22, scene_seed=seed, backend=backend,
                            progress=progress, **kw)
    return Path(real), Path(sim)


def _child(out, kw):
    import sys

    from sim.errors import SimgenError
    try:
        make_mix_domains(out, **kw)
    except SimgenError as e:  # one line, as the CLI would print it
        print(f"simgen: error: {e}", file=sys.stderr)
        sys.exit(2)


def make_mix_domains_in_child(out: str | Path, **kw) -> tuple[Path, Path]:
    """:func:`make_mix_domains` in a spawned process (keeps the ray caster out of this one)."""
    import multiprocessing as mp

    from sim.errors import SimgenError

    p = mp.get_context("spawn").Process(target=_child, args=(Path(out), kw))
    p.start()
    p.join()
    if p.exitcode != 0:
        raise SimgenError(f"placerec demo-mix: generating the demo datasets in {out} failed (exit code {p.exitcode})")
    return Path(out) / "real_standin_val", Path(out) / sim_dir_name(kw.get("scenario"), kw.get("disable"))


def demo_config(width: int = 256, epochs: int = 2, steps: int = 30, backbone: str = "tiny", split: str = "test",
                height: int | None = None, tiny_width: int = 8):
    """The demo's training config: panoramas resized to ``height`` (None: as scanned, 64) x
    ``width``; ``split``: ``test``: evaluated once at the end on the test query ``q1`` (and the
    validation queries, so a sweep's best share can be chosen on them), or ``val``: the
    validation queries ``v1``, ``v2`` only, evaluated every epoch (``log.csv``)."""
    from sim.errors import ConfigError

    from .config import config_from_dict

    if split not in QUERIES:
        raise ConfigError(None, "--split", f"expected one of {', '.join(QUERIES)}, got {split!r}")
    return config_from_dict({
        "data": {"train": ["train"], "gallery": "gallery", "queries": QUERIES[split], "width": int(width),
                 "height": None if height is None else int(height)},
        "model": {"backbone": backbone, "tiny_width": int(tiny_width), "pool": "gem"},
        "loss": {"name": "triplet", "margin": 0.3},
        "batch": {"P": 8, "K": 3},
        "augment": {"roll": True},
        "train": {"epochs": int(epochs), "steps_per_epoch": int(steps), "lr": 3e-3,
                  "eval_every": 1 if split == "val" else int(epochs)},
        "eval": {"recall_n": [1, 5]}})


def run_demo_mix(out: str | Path = "out/demo-placerec-mix", *, shares=(0.0, 0.25, 0.5, 0.75), seeds: int = 2,
                 columns: int = 512, frames: int | None = 60, epochs: int = 2, steps: int = 30, device=None,
                 progress: bool = True, log=print, split: str = "test", scenario: str | None = None,
                 disable: Sequence[str] | None = None, width: int | None = None, height: int | None = None,
                 tiny_width: int = 8) -> Path:
    """Generate the domains and run the sweep in ``out/sweep[_<scenario>[_no-<group>]][_val]``."""
    from .sweep import run_sweep, summary_table

    out = Path(out)
    check_demo_args(columns=columns, frames=frames, seeds=seeds, width=width, height=height, device=device,
                    scenario=scenario, disable=disable, epochs=epochs, steps=steps, tiny_width=tiny_width,
                    data=out / "data")
    cfg = demo_config(width=width or min(256, columns), epochs=epochs, steps=steps, split=split, height=height,
                      tiny_width=tiny_width)
    log(f"placerec demo-mix: {STAND_IN}")
    kw = {} if scenario is None else {"scenario": scenario, "disable": list(disable) if disable else None}
    real, sim = make_mix_domains_in_child(out / "data", columns=columns, frames=frames, progress=progress, **kw)
    name = "sweep" + ("" if scenario is None else sim_dir_name(scenario, disable)[3:]) + ("_val" if split == "val" else "")
    # a fixed real amount (the train traversal, all of it), sim added to reach each share
    what = "neutral sim" if scenario is None else f"sim randomized by {scenario}" + (
        f" without {', '.join(disable)}" if disable else "")
    scored = ["q1"] if split == "test" else QUERIES["val"]
    rows = run_sweep(real, sim, cfg, out / name, shares, seeds, device=device, progress=progress, log=log,
                     title=f"recall@1 on {', '.join(scored)} vs sim share ({what}; mean and min-max over seeds)\n"
                     + STAND_IN, plot_queries=scored)
    log(f"{', '.join(scored)}:\n" + summary_table([r for r in rows if r["query"] in scored], cfg.test_thresholds()))
    return out / name
