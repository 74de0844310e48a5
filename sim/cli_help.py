"""Help lines for CLI flags that many commands share, filled in where a parser gave none, so that
every command and flag of ``simgen`` has a help line (checked by tests/test_cli_surface.py).

``SPECIFIC`` (command path, flag) wins over ``COMMON`` (flag).
"""
from __future__ import annotations

import argparse

COMMON: dict[str, str] = {
    "--seed": "seed (integer): the same seed gives the same bytes",
    "--backend": "ray caster: auto (Warp on a GPU, else Embree), warp or embree",
    "--device": "torch device: auto, cpu, cuda or cuda:N",
    "--quiet": "no progress bars",
    "--overwrite": "replace what is at --out (atomically, when done; never a folder simgen did not write)",
    "--out": "output path",
    "dir": "a simgen dataset folder",
    "--scene": "built-in scene name or scene YAML path",
    "--capture-mode": "capture every --interval seconds (time) or metres (distance)",
    "--time-of-day": "camera lighting preset",
    "--checkpoint": "a trained model: run folder or model.pt",
    "--columns": "columns per sweep (preset option)",
    "--camera": "camera preset name (simgen sensors lists them) or camera YAML",
    "--sensor": "LiDAR preset name (simgen sensors lists them) or sensor YAML",
    "--json": "print JSON instead of a table",
    "--data": "dataset folder",
    "--sequence": "sequence name in the dataset (default: all)",
    "--lidar": "LiDAR sensor name in the rig (default: the first)",
    "--frames": "number of frames",
    "--split": "which split of the run's saved selection",
}

SPECIFIC: dict[tuple[str, str], str] = {
    ("simgen scene show", "--seed"): "scene seed (procedural scenes: layout and variation)",
    ("simgen scene export", "name"): "built-in scene name or scene YAML path",
    ("simgen scene export", "--seed"): "scene seed (procedural scenes: layout and variation)",
    ("simgen lidar", "--seed"): "scene seed and noise seed",
    ("simgen render", "--seed"): "scene seed",
    ("simgen render", "--height"): "camera height above the route for the default pose (m)",
    ("simgen dataset verify", "--max-problems"): "stop listing after this many problems",
    ("simgen dataset preview", "--max-frames"): "frames sampled into the contact sheet",
    ("simgen dataset export-kitti", "--camera"): "camera sensor name in the rig for image_2 (default: the first)",
    ("simgen dataset import-real", "--columns"): "panorama columns (with --sensor preset, or the Oxford HDL-32E)",
    ("simgen dataset import-real", "--out"): "dataset folder to write",
    ("simgen golden", "action"): "update: re-cast every golden case and rewrite tests/golden/*.npz",
    ("simgen demo", "--out"): "output folder (a normal dataset: verify/preview accept it; a rerun resumes)",
    ("simgen demo", "--frames"): "frames along the drive",
    ("simgen demo", "--columns"): "LiDAR columns per sweep",
    ("simgen demo", "--seed"): "scene and capture seed",
    ("simgen placerec embed", "--sequence"): "sequence to embed (default: every sequence)",
    ("simgen placerec embed", "--data"): "dataset folder to embed",
    ("simgen seg eval", "--split"): "which split of the run's saved selection to score",
}


def fill_missing_help(parser: argparse.ArgumentParser, path: str = "simgen") -> None:
    """Give every action without a help line the shared one (recursively through sub-commands)."""
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sp in a.choices.items():
                fill_missing_help(sp, f"{path} {name}")
            continue
        if a.help or isinstance(a, argparse._HelpAction):
            continue
        key = a.option_strings[0] if a.option_strings else a.dest
        for k in ([f"--{a.dest.replace('_', '-')}"] if a.option_strings else []) + [key]:
            text = SPECIFIC.get((path, k)) or COMMON.get(k)
            if text:
                a.help = text
                break
