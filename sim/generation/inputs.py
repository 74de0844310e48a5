"""Argument checks and loading for a generate run: scene, rig, capture rules, seeds, executor and
frame-format arguments. Bad input raises :class:`~sim.errors.ConfigError` before anything is written."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..capture.rig import Rig, default_rig
from ..errors import ConfigError
from ..schemas import MAX_LAPS


def sensor_seed(seed: int, sensor_index: int, traversal_index: int = 0) -> int:
    """The noise seed of one sensor (32-bit); frames are told apart by the frame index."""
    return int(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(sensor_index), int(traversal_index),
                                       0x73656E73]).generate_state(1)[0])



def _scene(scene, scene_seed: int):
    if isinstance(scene, (str, Path)):
        from ..registry import load_scene
        return load_scene(scene, scene_seed)
    return scene



def early_gl_probe(rig, mode: str) -> None:
    """For a rig with cameras, start the OpenGL backend probe in the background now
    (:func:`sim.backends.gl.start_probe`: only where this boot has no cached answer), so that a
    first run's scene build and the probe overlap -- when set-up runs concurrently
    (:func:`sim.backends.concurrent_setup`, whose ``SIMGEN_SETUP`` is checked here, before
    anything is written). The rig is read again, and any error in it reported, in its usual place."""
    from ..backends import concurrent_setup

    if not concurrent_setup():
        return
    try:
        r = _rig(rig, mode)
    except Exception:
        return
    if r.cameras:
        from ..backends import gl
        gl.start_probe()


def early_scene_build(scene, scene_seed, rig, mode: str) -> bool:
    """A first run on a machine with a free CPU (:func:`sim.backends.concurrent_setup`): fork the
    built-in scene's build into the set-up cache (:func:`sim.registry.start_prebuild`) and, while it runs,
    do here the set-up of the first frame that does not need the scene: import Warp (a rig with
    LiDARs), make the procedural textures of the prefab library's materials and pick the GL
    backend / import MuJoCo (cameras). ``load_scene`` then joins the child and reads the scene
    from the cache. Nothing here changes a result, and any error is left to its usual place.
    True if the build was forked."""
    from ..backends import concurrent_setup

    if not isinstance(scene, str) or isinstance(scene_seed, bool) or not isinstance(scene_seed, int):
        return False
    if not concurrent_setup():
        return False
    try:
        r = _rig(rig, mode)
    except Exception:
        return False
    from ..registry import start_prebuild

    try:
        if not start_prebuild(scene, int(scene_seed)):
            return False
    except Exception:  # (a scene package that cannot be imported: load_scene reports it)
        return False
    try:
        if r.lidars:
            from ..backends import _post  # noqa: F401  (imports Warp: ~0.5 CPU s)
        if r.cameras:  # (MuJoCo draws every camera's RGB, ray-cast labels or not)
            from ..backends.mujoco_render.textures import IMAGE_SUFFIXES, N_TEXTURE_VARIANTS, procedural_texture

            for name in _library_textures():
                if not name.lower().endswith(IMAGE_SUFFIXES):
                    for v in range(N_TEXTURE_VARIANTS):
                        procedural_texture(name, v, 256)  # MujocoRenderer's default texture_size
            from ..backends.mujoco_render._mj import _mujoco

            _mujoco()  # the GL backend (joins an early GL probe) and the MuJoCo import
    except Exception:  # reported where the set-up does it for real
        pass
    return True


def _library_textures() -> list[str]:
    """The texture names of the built-in prefab library's materials (every built-in scene loads it)."""
    from ..scenefile import builtin_library_files
    from ..yamlio import read_yaml

    names = set()
    for f in builtin_library_files():
        for d in ((read_yaml(f) or {}).get("materials") or {}).values():
            if isinstance(d, dict) and isinstance(d.get("texture"), str):
                names.add(d["texture"])
    return sorted(names)


def _rig(rig, mode: str) -> Rig:
    if rig is None:
        return default_rig(mode)
    if isinstance(rig, Rig):
        return rig
    from ..capture.rig import load_rig, rig_from_dict
    if isinstance(rig, dict):
        return rig_from_dict(rig)
    return load_rig(rig)



def load_rules(path_or_dict, *, source: str | None = None):
    """:class:`~sim.capture.rules.CaptureRules` from a YAML file (its ``rules:`` section, or the
    whole file) or a mapping."""
    from ..capture.rules import CaptureRules

    if path_or_dict is None:
        return None
    if isinstance(path_or_dict, CaptureRules):
        return path_or_dict
    if isinstance(path_or_dict, dict):
        d = path_or_dict
    else:
        from ..yamlio import read_yaml
        source = str(path_or_dict)
        d = read_yaml(path_or_dict)
    if isinstance(d, dict) and isinstance(d.get("rules"), dict) and len(d) == 1:
        d = d["rules"]
    return CaptureRules.from_dict(d, source)



def default_rules(scene, margin: float = 2.0):
    """Rules used when none are given: inside the scene's declared ``meta["capture_region"]``
    (``{x: [lo, hi], y: [lo, hi], height: [lo, hi]}``, e.g. the office's walkable interior), else
    inside its xy bounds (less ``margin`` m) and 1-3 m above the ground below; 0.5 m from any mesh, pitch and roll within +-10 / +-3 deg,
    any yaw, at most 70 % sky and at least 2 distinct layers in view."""
    from ..capture.rules import CaptureRules

    wm = scene.world_mesh()
    if wm.n_faces == 0:
        raise ConfigError(None, "scene", "the scene is empty")
    lo, hi = wm.vertices.min(0), wm.vertices.max(0)
    m = min(margin, 0.25 * float(min(hi[0] - lo[0], hi[1] - lo[1])))
    region = {"x": [float(lo[0] + m), float(hi[0] - m)], "y": [float(lo[1] + m), float(hi[1] - m)]}
    h_lo, h_hi = 1.0, 3.0
    declared = (getattr(scene, "meta", None) or {}).get("capture_region")
    if declared:  # the scene's own default region (e.g. the office: its walkable interior)
        region = {"x": [float(v) for v in declared["x"]], "y": [float(v) for v in declared["y"]]}
        h_lo, h_hi = (float(v) for v in declared.get("height", (h_lo, h_hi)))
    return CaptureRules.from_dict({
        "region": region,
        "height_min": h_lo, "height_max": h_hi, "clearance_min": 0.5,
        "pitch_deg": [-10, 10], "roll_deg": [-3, 3], "max_sky_fraction": 0.7, "min_distinct_layers": 2,
    }, "default rules")



MAX_SEED = 2 ** 32 - 1  # capture seeds are 32-bit (SeedSequence words): 2**32 gave seed 0's poses


def _check_seed(seed, field="--seed") -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed <= MAX_SEED:
        raise ConfigError(None, field, f"expected an integer in 0..{MAX_SEED} (32-bit), got {seed!r}")
    return int(seed)


def _check_laps(laps, field="--laps") -> float:
    import math

    if isinstance(laps, bool) or not isinstance(laps, (int, float, np.integer, np.floating)) \
            or not math.isfinite(laps) or not 0 < laps <= MAX_LAPS:
        raise ConfigError(None, field, f"expected a number of laps in (0, {MAX_LAPS:g}], got {laps!r}")
    return float(laps)


def _check_frames(frames, field="--frames") -> int | None:
    if frames is None:
        return None
    if isinstance(frames, bool) or not isinstance(frames, (int, np.integer)) or frames < 1:
        raise ConfigError(None, field, f"expected a positive integer, got {frames!r}")
    return int(frames)



def _check_workers(workers, ray_address, gpus_per_worker) -> bool:
    """Validate the executor arguments; True if the run goes through Ray (then ``ray`` must import:
    ModuleNotFoundError without the ``distributed`` extra, which the CLI reports in one line)."""
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ConfigError(None, "--workers", f"expected a positive integer, got {workers!r}")
    if ray_address is not None and (not isinstance(ray_address, str) or not ray_address.strip()):
        raise ConfigError(None, "--ray-address", f"expected a Ray address such as 'auto' or 'HOST:6379', got {ray_address!r}")
    if (isinstance(gpus_per_worker, bool) or not isinstance(gpus_per_worker, (int, float, np.integer, np.floating))
            or not np.isfinite(gpus_per_worker) or gpus_per_worker < 0):
        raise ConfigError(None, "--gpus-per-worker", f"expected a number >= 0, got {gpus_per_worker!r}")
    use_ray = workers > 1 or ray_address is not None or gpus_per_worker > 0
    if use_ray:  # before anything is loaded or written: a missing extra or a dead address is a one-line error
        from ..distributed import check_address, require_ray
        require_ray()
        check_address(ray_address)
    return use_ray



def _frame_format(name: str, outputs) -> dict | None:
    """The ``dataset.json["frame_format"]`` of a run (None for v1 frames). It is part of the
    plan's recipe, so Ray workers encode the same format (the same bytes) as a serial run."""
    from ..io.lidar_export import LIDAR_EXTRAS

    outs = sorted({str(o).strip() for o in (outputs or ()) if str(o).strip()})
    if name in (None, "v1"):
        if outs:
            raise ConfigError(None, "--outputs", "goes with --format compact (v1 frames hold every product)")
        return None
    if name != "compact":
        raise ConfigError(None, "--format", f"expected 'v1' or 'compact', got {name!r}")
    bad = [o for o in outs if o not in (*LIDAR_EXTRAS, "float-depth")]
    if bad:
        raise ConfigError(None, "--outputs", f"expected some of {', '.join((*LIDAR_EXTRAS, 'float-depth'))}, "
                          f"got {', '.join(bad)}")
    return {"name": "compact", "outputs": outs}



def _scene_json(scene) -> dict:
    return {"name": scene.name, "seed": int(scene.seed), "source": str(scene.source or ""),
            "objects": len(scene.instances), "triangles": int(scene.world_mesh().n_faces)}



def _portable_scene(arg, scene):
    """What a worker needs to rebuild ``scene``: a built-in scene's name, else the loaded Scene."""
    if isinstance(arg, str) and not (arg.endswith((".yaml", ".yml")) or "/" in arg or Path(arg).is_file()):
        return arg
    return scene

