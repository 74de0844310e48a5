"""``simgen demo-seg``: the whole sim:real segmentation pipeline on CPU in minutes, no real data.

The "real" domain is a STAND-IN, clearly labelled as such everywhere (log, plot title, README of
the output): the built-in ``park`` scene (other assets and layout than ``town``) with a new
seeded appearance every frame (time of day, sun, material colours, texture variants). The "sim"
domain is the ``town`` scene in the neutral appearance. Both are generated small (96x96 camera,
random poses with at least 5 % trees in view) through :func:`sim.generate.generate` and read back
through :func:`sim.dataset.open` like any simgen dataset. Then a small sweep (real 16, sim 0/16/32,
2 seeds, MobileNetV2 DeepLabV3+ from scratch) writes ``results.csv`` and ``results.png``.
"""
from __future__ import annotations

from pathlib import Path

from sim.errors import ConfigError
from sim.io.atomic import atomic_write_bytes

STAND_IN = "STAND-IN 'real' domain: simulated park scene with random appearance (not real data)"


def _rig(size: int):
    from sim.capture.rig import rig_from_dict

    return rig_from_dict({"name": "demo-seg-camera", "sensors": [
        {"name": "camera", "type": "camera", "spec": {"base": "rgb-320x240", "width": size, "height": size},
         "outputs": ["rgb", "semantic"]}]}, None)


def _rules(scene):
    from sim.generate import default_rules

    reg = default_rules(scene).region
    return {"region": {"x": list(reg.x), "y": list(reg.y)}, "height_min": 1.0, "height_max": 3.0,
            "clearance_min": 0.5, "pitch_deg": [-10, 15], "roll_deg": [-3, 3], "max_sky_fraction": 0.6,
            "target_layers": ["tree"], "min_target_fraction": 0.05}


def make_domains(out: Path, *, size: int = 96, n_real: int = 56, n_sim: int = 48, seed: int = 0,
                 progress: bool = True) -> tuple[Path, Path]:
    """Generate (or resume) the stand-in real (park, random looks) and sim (town) datasets."""
    from sim.generate import generate
    from sim.registry import load_scene

    rig = _rig(size)
    park = load_scene("park", seed + 7)
    real = generate(park, "random", rig, n_real, out / "real_standin_park", seed=seed + 101, rules=_rules(park),
                    appearance="random", progress=progress)
    sim = make_sim_domain(out / "sim_town", size=size, n=n_sim, seed=seed, progress=progress)
    return real, sim


def make_sim_domain(out: Path, *, size: int = 96, n: int = 48, seed: int = 0, scenario=None, disable=None,
                    progress: bool = True) -> Path:
    """Generate (or resume) the sim domain: the ``town`` scene, neutral appearance; with ``scenario``
    (a scenario file, mapping or built-in name such as ``dr-town``, :mod:`sim.randomize`) the same
    scene, rig, capture rules and seeds with the scenario's randomizers (``disable``: groups or
    randomizer names left out). The one switch between neutral and randomized sim."""
    from sim.generate import generate
    from sim.registry import load_scene

    town = load_scene("town", seed)
    extra = {} if scenario is None else {"scenario": scenario, "disable": disable}
    return generate(town, "random", _rig(size), n, Path(out), seed=seed + 202, rules=_rules(town),
                    progress=progress, **extra)


def _child(out, size, progress):
    make_domains(out, size=size, progress=progress)


def _make_domains_in_child(out: Path, size: int, progress: bool) -> tuple[Path, Path]:
    """Render in a separate (spawned) process: MuJoCo's GL context and torch in one process
    can crash (seen: a segfault building the model after rendering), so they never share one."""
    import multiprocessing as mp

    from sim.errors import SimgenError

    p = mp.get_context("spawn").Process(target=_child, args=(out, size, progress))
    p.start()
    p.join()
    if p.exitcode != 0:
        raise SimgenError(f"demo-seg: generating the demo datasets in {out} failed (exit code {p.exitcode}); "
                          "see the messages above")
    return out / "real_standin_park", out / "sim_town"


def run_demo(out: str | Path = "out/demo-seg", *, size: int = 96, steps: int = 60, seeds: int = 2,
             real_count: int = 16, sim_counts=(0, 16, 32), encoder: str = "mobilenet_v2", workers: int = 1,
             progress: bool = True, log=print) -> Path:
    from .sweep import run_sweep
    from .train import RunConfig

    for flag, v in (("--steps", steps), ("--seeds", seeds), ("--workers", workers)):  # before minutes of data
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ConfigError(None, flag, f"expected an integer >= 1, got {v!r}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    log(f"demo-seg: {STAND_IN}; sim domain: town scene, neutral appearance")
    real, sim = _make_domains_in_child(out / "data", size, progress)
    atomic_write_bytes(out / "README.txt", (
        "simgen demo-seg\n\n"
        f"real: {real}\n  {STAND_IN}.\n  Results here say nothing about real photographs; run `simgen sweep-mix`\n"
        "  with --real pointing at ADE20K / Cityscapes / your own images for that.\n"
        f"sim:  {sim}\n  town scene, neutral appearance.\n"
        "runs/: one training run per (real count, sim count, seed); results.csv, results.png: the sweep.\n").encode())
    cfg = RunConfig.from_dict({
        "data": {"real": str(real), "sim": str(sim), "test_count": 16, "target": ["tree"], "size": [size, size]},
        "mix": {"real": real_count, "sim": 0, "val_fraction": 0.25},
        "model": {"encoder": encoder},
        "train": {"steps": steps, "batch": 4, "lr": 0.002, "checkpoint_every": 20, "log_every": 5,
                  "precise_bn": 8},
        "seed": 0})
    run_sweep(cfg, out, [real_count], list(sim_counts), seeds, workers=workers, progress=progress, log=log,
              plot_title=f"demo-seg: tree IoU on the stand-in real test set\n({STAND_IN})")
    return out
