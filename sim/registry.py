"""Registry of built-in scenes: factory functions taking an explicit seed (dm_control style).

Factories live in the top-level ``scenes`` package (``scenes/*.py``); scene YAML files in that
folder register themselves by file stem. ``load_scene`` also accepts a path to any scene YAML.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from .errors import ConfigError
from .scene import Scene

SceneFactory = Callable[[int], Scene]


@dataclass(frozen=True)
class SceneEntry:
    name: str
    factory: SceneFactory
    description: str


_SCENES: dict[str, SceneEntry] = {}


def register_scene(name: str, description: str = "") -> Callable[[SceneFactory], SceneFactory]:
    """Decorator: register ``fn(seed) -> Scene`` as a built-in scene."""
    def deco(fn: SceneFactory) -> SceneFactory:
        _SCENES[name] = SceneEntry(name, fn, description or (fn.__doc__ or "").strip().split("\n")[0])
        return fn
    return deco


def scenes_dir() -> Path:
    here = Path(__file__).resolve().parent.parent / "scenes"
    if here.is_dir():
        return here
    import importlib.resources
    return Path(str(importlib.resources.files("scenes")))


def _discover() -> dict[str, SceneEntry]:
    import scenes  # noqa: F401  (registers the factories)
    from .scenefile import load_scene_file

    for f in sorted(scenes_dir().glob("*.yaml")):
        if f.stem not in _SCENES:
            _SCENES[f.stem] = SceneEntry(f.stem, (lambda seed, f=f: load_scene_file(f, seed)),
                                         f"scene file {f.name}")
    return _SCENES


def list_scenes() -> dict[str, str]:
    """Built-in scene names -> one-line descriptions."""
    return {k: v.description for k, v in sorted(_discover().items())}


def start_prebuild(name: str, seed: int) -> bool:
    """Fork the build of built-in scene ``name`` (``seed``) into the set-up cache while this
    process does other set-up (:func:`sim.prebuild.start`; :func:`load_scene` joins it). True if
    a child was started."""
    from . import prebuild

    def builtin() -> bool:
        entry = _SCENES.get(name) or _discover().get(name)
        return entry is not None and _is_builtin(entry)

    return prebuild.start(name, seed, build=lambda: load_scene(name, seed), builtin=builtin)


def load_scene(name_or_path: str | Path, seed: int = 0) -> Scene:
    """A built-in scene by name (``town``, ``office``, ``factory``, ``park``, ...) or a scene YAML path."""
    if not isinstance(seed, int) or isinstance(seed, bool):
        raise ConfigError(None, "seed", f"expected an integer, got {seed!r}")
    if not 0 <= seed <= 2 ** 32 - 1:  # scene seeds are 32-bit words (scenes._common.rng_for): no silent wrap
        raise ConfigError(None, "seed", f"expected an integer in 0..4294967295 (32-bit), got {seed}")
    s = str(name_or_path)
    if s.endswith((".yaml", ".yml")) or "/" in s or Path(s).is_file():
        from .scenefile import load_scene_file
        return load_scene_file(s, seed)
    from . import cache

    entry = _SCENES.get(s)
    if entry is None or _is_builtin(entry):
        # a built-in scene is a pure function of (name, seed, code): read it from the cache
        # (sim.cache; the key includes the hash of simgen's and the scenes' source files), once
        # a child building it there (sim.prebuild, a first run's concurrent set-up) has ended
        from . import prebuild

        prebuild.wait(s, seed)
        hit = cache.load("scene", s, {"scene": s, "seed": seed})
        if isinstance(hit, Scene):
            return hit
    reg = _discover()
    if s not in reg:
        raise ConfigError(None, "scene", f"expected a built-in scene ({', '.join(sorted(reg))}) or a scene .yaml path, got '{s}'")
    scene = reg[s].factory(seed)
    scene.seed = seed
    if _is_builtin(reg[s]):
        scene.world_mesh()  # stored with the scene: the flattening is part of the set-up
        cache.store("scene", s, {"scene": s, "seed": seed}, scene, scene_sources())
    return scene


_SCENE_MODULES = ("scenes", "sim.scene", "sim.layers", "sim.registry", "sim.scenefile", "sim.assets",
                  "sim.procedural", "sim.transforms", "sim.yamlio", "sim.errors")


# the libraries whose code makes a built-in scene's bytes: shapely (footprints, roads, terrain),
# mapbox_earcut (polygon triangulation, sim.procedural.earcut), PyYAML (scene and asset files).
# trimesh only where it was imported: the primitives come from sim/procedural/templates.npz and
# earcut replaced its extrusion, so it builds a scene only for a primitive the file lacks or a mesh
# asset file (sim.assets). scipy (a scatter region's hull area: an estimate for a refusal, not the
# scene) and manifold3d (no longer used) do not affect the build.
_SCENE_LIBS = ("shapely", "PyYAML", "mapbox_earcut")
_SCENE_LIBS_IF_IMPORTED = {"trimesh": "trimesh"}  # distribution: module


def scene_sources() -> list[Path]:
    """The source files a built-in scene is made from (for the scene cache's staleness check):
    the imported modules of the scene packages (``scenes``, ``sim.procedural``, the scene model
    and file parser) and their data files (``templates.npz``), the scene files in ``scenes/``,
    every file under ``assets/`` and the ``METADATA`` of the libraries that build it
    (:data:`_SCENE_LIBS`; trimesh when this process imported it)."""
    import sys

    from .cache import dist_files, module_files, tree_files

    root = Path(__file__).resolve().parent.parent
    scene_files = sorted(p.resolve() for p in scenes_dir().glob("*.y*ml"))
    libs = _SCENE_LIBS + tuple(d for d, m in _SCENE_LIBS_IF_IMPORTED.items() if m in sys.modules)
    return (module_files(_SCENE_MODULES) + tree_files(root / "sim" / "procedural", (".npz",)) + scene_files
            + tree_files(root / "assets") + dist_files(libs))


def _is_builtin(entry: SceneEntry) -> bool:
    """A factory of the ``scenes`` package or a scene file of its folder (covered by the cache's
    code hash), not one registered by user code."""
    mod = getattr(entry.factory, "__module__", "") or ""
    return mod == "scenes" or mod.startswith("scenes.") or mod == __name__
