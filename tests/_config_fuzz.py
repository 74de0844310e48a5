"""Shared machinery of the config fuzz test (tests/test_config_fuzz.py) and its long run
(tests/benchmarks/fuzz_configs.py): a valid base config per loader, hypothesis strategies that
damage it (type swaps, NaN/inf/negative/huge values, dropped and duplicated keys), and a runner
that feeds the result to the real file loader and classifies the outcome.

Every example must either load or raise :class:`sim.errors.ConfigError`; anything else escaping
(TypeError, ValueError, KeyError, OverflowError, MemoryError, ...) is a bug.
"""
from __future__ import annotations

import copy
import math
import tempfile
from pathlib import Path

import yaml
from hypothesis import strategies as st

from sim.errors import ConfigError

SCENE = {
    "name": "fuzz", "seed": 3, "library": "none",
    "layers": [{"name": "puddle", "color": [40, 40, 200], "id": 90, "group": None}],
    "materials": {"steel": {"color": [0.6, 0.6, 0.65], "reflectivity": 0.8, "texture_scale": 1.0}},
    "prefabs": {
        "crate": {"generator": "box", "params": {"size": [1.0, 1.0, 1.0]}, "layer": "crate", "material": "steel"},
        "lamp": {"layer": "pole", "parts": {
            "post": {"generator": "cylinder", "params": {"radius": 0.1, "height": 3.0, "sections": 8}},
            "light": {"generator": "box", "params": {"size": [0.4, 0.4, 0.2]}, "position": [0, 0, 3], "layer": "sign"}}},
    },
    "instances": [
        {"prefab": "crate", "position": [1.0, 2.0, 0.0], "rpy_deg": [0, 0, 30], "scale": 1.5, "name": "c1"},
        {"prefab": "lamp", "matrix": [[1, 0, 0, 5], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "layer": "puddle"},
    ],
    "scatter": [{"prefabs": {"crate": 2, "lamp": 1}, "count": 4, "region": {"box": [-20, -20, 20, 20]},
                 "exclude": [{"box": [-2, -2, 2, 2]}], "min_spacing": 2.0, "yaw_deg": [0, 360],
                 "scale": [0.8, 1.2], "z": 0.0, "seed": 7}],
    "routes": {"loop": [[0, 0], [10, 0], [10, 10]]},
    "ground_layers": ["ground", "road"],
}
LIDAR = {
    "name": "fuzz", "beams": {"min_deg": -15.0, "max_deg": 15.0, "count": 8},
    "azimuth": {"fov_deg": 360.0, "resolution_deg": 2.0, "start_deg": 180.0},
    "min_range": 0.3, "max_range": 80.0, "rate_hz": 10.0, "attenuation_per_m": 0.002,
    "noise": {"range_sigma_m": 0.02, "dropout_base": 0.01},
}
LIDAR_LIST = {
    "name": "fuzz2", "elevation_deg": [2.0, 0.0, -2.0, -4.0], "columns": 64, "azimuth_offset_deg": [0.0, 0.1, 0.0, -0.1],
    "column_shift": [0, 1, 0, 1], "min_range": 0.1, "max_range": 50.0,
    "lidar_to_sensor": [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0.03, 0, 0, 0, 1],
}
RIG = {
    "name": "car", "vehicle": {"wheelbase_m": 2.7, "max_speed_mps": 10},
    "sensors": [
        {"name": "lidar", "preset": "os1-64", "options": {"columns": 512}, "noise": True, "xyz": [0, 0, 1.8],
         "rpy_deg": [0, 0, 0]},
        {"name": "cam", "spec": {"width": 64, "height": 48, "fovy_deg": 60.0, "near": 0.1, "far": 200.0},
         "outputs": ["rgb", "depth"], "xyz": [1.5, 0, 1.6]},
        {"name": "cam2", "type": "camera", "spec": {"base": "rgb-320x240", "fx": 200.0, "fy": 200.0}},
    ],
}
RULES = {
    "region": {"x": [-50, 50], "y": [-50, 50], "z": [1.0, 3.0]},
    "roll_deg": [-5, 5], "pitch_deg": [-10, 20], "yaw_deg": [-180, 180], "height_min": 1.0, "height_max": 3.0,
    "clearance_min": 0.5, "max_sky_fraction": 0.5, "max_layer_fraction": 0.8, "min_distinct_layers": 2,
    "target_layers": ["tree"], "min_target_fraction": 0.05,
    "view": {"width": 40, "height": 30, "fovy_deg": 60, "max_distance": 1000}, "ground_layers": ["ground", "road"],
    "max_attempts": 500, "batch": 32,
}
PLACEREC = {
    "data": {"channels": "depth", "bits": 8, "height": 32, "width": 256, "environment": "outdoor", "train": ["train"],
             "gallery": "gallery", "queries": [], "pos_threshold_m": 5.0, "neg_threshold_m": 10.0},
    "model": {"backbone": "resnet18", "pool": "gem", "gem_p": 3.0, "gem_learnable": True, "netvlad_clusters": 16},
    "loss": {"name": "triplet", "margin": 0.1},
    "batch": {"P": 8, "K": 4, "hard_negatives": 0, "refresh_every": 100},
    "augment": {"roll": True, "flip180": False},
    "train": {"epochs": 2, "steps_per_epoch": 10, "lr": 1.0e-4, "weight_decay": 1.0e-4, "seed": 0, "amp": True,
              "eval_every": 1, "batch_size_eval": 32, "optimizer": "adam"},
    "eval": {"recall_n": [1, 5], "thresholds_m": [25.0, 10.0]},
}
SEG = {
    "data": {"sim": "simdir", "target": ["tree"], "size": [64, 64], "test_count": 10},
    "mix": {"real": 0, "val_fraction": 0.2},
    "model": {"encoder": "resnet50", "dropout": 0.5},
    "train": {"steps": 10, "batch": 4, "lr": 1.0e-4, "weight_decay": 1.0e-4, "lr_power": 0.9, "optimizer": "adamw",
              "eval_every": 0, "checkpoint_every": 500, "log_every": 10, "precise_bn": 0, "flip": True,
              "amp": False, "workers": 0, "device": "cpu"},
    "seed": 0,
}
SCENARIO = {  # every sampler kind, each scope; loaded and drawn from (scenario show's draws)
    "name": "fuzz", "description": "d", "scene": "town", "seed": 3, "frames_per_iteration": 8,
    "randomizers": {
        "extra_trees": {"type": "scatter", "scope": "iteration", "params": {
            "prefab": {"categorical": ["tree_oak", "bush"], "weights": [2, 1]}, "count": {"int_range": [2, 6]},
            "min_spacing_m": 1.5, "scale": {"uniform": [0.7, 1.3]}, "route_clearance_m": 3.0}},
        "distractors": {"scope": "iteration", "params": {"size_m": {"log_uniform": [0.3, 1.5]}}},
        "sun_sky": {"scope": "frame", "params": {"sun_elevation_frac": {"uniform": [0.1, 0.9]}}},
        "camera_pose": {"scope": "frame", "params": {"roll_deg": {"truncated_normal": [0, 1, -2, 2]}}},
        "fog": {"scope": "frame"}, "lidar_noise": {"scope": "frame", "params": {"dropout": {"uniform": [0, 0.1]}}},
        "object_changes": {"scope": "traversal"},
    },
}


def _load_scene(p: Path):
    from sim.scenefile import load_scene_file
    return load_scene_file(p)


def _load_lidar(p: Path):
    from sim.sensors.spec import load_lidar_yaml
    return load_lidar_yaml(p)


def _load_rig(p: Path):
    from sim.capture.rig import load_rig
    return load_rig(p)


def _load_rules(p: Path):
    from sim.generate import load_rules
    return load_rules(p)


def _load_placerec(p: Path):
    from placerec.config import load_config
    return load_config(p)


def _load_seg(p: Path):
    from segmentation.train import load_config
    return load_config(p)


def _load_scenario(p: Path):
    from sim.randomize.scenario import load_scenario, show
    return show(load_scenario(p), samples=2, seed=1)  # the samplers draw, too


LOADERS = {
    "scene": (SCENE, _load_scene), "lidar": (LIDAR, _load_lidar), "lidar-list": (LIDAR_LIST, _load_lidar),
    "rig": (RIG, _load_rig), "rules": (RULES, _load_rules), "placerec": (PLACEREC, _load_placerec),
    "seg": (SEG, _load_seg), "scenario": (SCENARIO, _load_scenario),
}

# -- mutations ---------------------------------------------------------------------------------
BAD_VALUES = [math.nan, math.inf, -math.inf, -1, -1.0e9, 0, 0.0, 1.0e300, 10 ** 12, 2 ** 63, 1e-300, 5e-324, "abc", "1e-4", "",
              True, None, [], [1, 2], {}, {"x": 1}, [[math.nan]], 1.5, "1.5"]
OPS = ("value", "value", "value", "drop", "dup", "wrap", "empty")


def paths(obj, prefix=()):
    """Every path (tuple of keys / indices) into a nested dict/list, the root excluded."""
    out = []
    if isinstance(obj, dict):
        for k, v in obj.items():
            out.append(prefix + (k,))
            out += paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out.append(prefix + (i,))
            out += paths(v, prefix + (i,))
    return out


def _get(obj, path):
    for k in path:
        obj = obj[k]
    return obj


@st.composite
def damaged(draw, base: dict):
    """(YAML text, description) of ``base`` with 1-3 random damages."""
    d = copy.deepcopy(base)
    dup_line = None
    what = []
    for _ in range(draw(st.integers(1, 3))):
        ps = paths(d)
        if not ps:
            break
        path = draw(st.sampled_from(ps))
        op = draw(st.sampled_from(OPS))
        parent = _get(d, path[:-1])
        key = path[-1]
        if op == "value":
            v = draw(st.sampled_from(BAD_VALUES))
            parent[key] = copy.deepcopy(v)
        elif op == "drop":
            del parent[key]
        elif op == "wrap":
            parent[key] = [parent[key]]
        elif op == "empty":
            parent[key] = type(parent[key])() if isinstance(parent[key], (list, dict, str)) else None
        elif op == "dup" and len(path) == 1 and isinstance(d, dict):
            dup_line = {key: copy.deepcopy(draw(st.sampled_from(BAD_VALUES)))}
        what.append(f"{op} {'.'.join(map(str, path))}")
    text = yaml.safe_dump(d, sort_keys=False)
    if dup_line is not None:
        text += yaml.safe_dump(dup_line)
    return text, "; ".join(what)


def run_one(loader: str, text: str) -> str:
    """'loaded' or 'refused'; any other exception propagates (the test fails)."""
    fn = LOADERS[loader][1]
    with tempfile.TemporaryDirectory(prefix="simgen-fuzz-") as tmp:
        p = Path(tmp) / "config.yaml"
        p.write_text(text)
        try:
            fn(p)
        except ConfigError as e:
            msg = str(e)
            assert "\n" not in msg, f"a multi-line message: {msg!r}"
            return "refused"
    return "loaded"
