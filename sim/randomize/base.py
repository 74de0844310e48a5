"""The :class:`Randomizer` base class, the registry and the per-randomizer random streams.

A randomizer is a small class with declared :class:`~sim.randomize.parameters.Param` s and one or
more *hooks*, each returning a new object (never changing its input):

- ``scene(scene, values, rng, env) -> (Scene, report)`` -- geometry, materials (per iteration);
- ``rig(rig, values, rng, env) -> Rig`` -- camera intrinsics, sensor mounts (per iteration);
- ``drive(traversal, values, rng, env) -> Traversal`` -- lane, speed, pose error (placerec);
- ``appearance(app, values, rng, env) -> Appearance`` -- lighting, sky, colours (any scope);
- ``pose(sensor, world_from_sensor, values, rng, env) -> 4x4`` -- a sensor's pose this frame;
- ``image(frames, values, rng, env) -> Frames`` -- camera pixel effects; labels and depth are
  never touched (any scope);
- ``lidar_spec(spec, values, rng, env) -> LidarSpec`` and ``scan(scans, values, rng, env) ->
  ScanBatch`` -- LiDAR noise before/after casting (any scope).

A randomizer may declare ``sensor_kinds`` (``("camera",)``, ``("lidar",)``): on a rig without
such a sensor it is skipped and records no draws (its stream is its own, so the others' draws
do not change).

Random streams: every randomizer of a scenario has a unique ``label`` (its name in the scenario)
and draws from ``np.random.default_rng(SeedSequence(seed, spawn_key=(crc32(label), index)))``,
where ``index`` is the frame, iteration or traversal its scope is tied to. So a frame's draws
depend on nothing but (seed, index, label): not on other frames, workers, order, or on which
other randomizers the scenario holds.
"""
from __future__ import annotations

import zlib
from typing import Any, ClassVar

import numpy as np

from ..errors import ConfigError
from .parameters import Param
from .samplers import Sampler

__all__ = ["Randomizer", "register", "RANDOMIZERS", "GROUPS", "SCOPES", "stream", "CONTEXT_HOOKS",
           "FRAME_HOOKS"]

RANDOMIZERS: dict[str, type["Randomizer"]] = {}
GROUPS = ("placement", "shape", "appearance", "lighting", "camera", "lidar", "traversal")
SCOPES = ("frame", "iteration", "traversal", "dataset")
CONTEXT_HOOKS = ("scene", "rig", "drive")  # change what a whole iteration/traversal shares
FRAME_HOOKS = ("appearance", "pose", "image", "lidar_spec", "scan")


def register(cls: type["Randomizer"]) -> type["Randomizer"]:
    """Class decorator: add a randomizer class to :data:`RANDOMIZERS` under ``cls.type_name``."""
    if cls.group not in GROUPS:
        raise ValueError(f"randomizer {cls.type_name}: unknown group {cls.group!r}")
    RANDOMIZERS[cls.type_name] = cls
    return cls


def label_key(label: str) -> int:
    return zlib.crc32(label.encode("utf-8")) & 0xFFFFFFFF


def stream(seed: int, label: str, index: int) -> np.random.Generator:
    """The generator of randomizer ``label`` at scope index ``index`` (frame, iteration,
    traversal or 0 for the dataset) for randomization seed ``seed``."""
    ss = np.random.SeedSequence(int(seed) & 0xFFFFFFFFFFFFFFFF, spawn_key=(label_key(label), int(index)))
    return np.random.default_rng(ss)


class Randomizer:
    """Base class. Subclasses set ``type_name``, ``group``, ``params`` (ordered: values are drawn
    in that order) and override hooks (see the module docstring)."""

    type_name: ClassVar[str] = ""
    group: ClassVar[str] = ""
    params: ClassVar[dict[str, Param]] = {}
    default_scope: ClassVar[str] = "frame"
    doc: ClassVar[str] = ""
    # the sensor kinds ("camera", "lidar") it acts on; () = any. A randomizer whose kinds the rig
    # lacks is skipped (no draws recorded); a per-sensor hook (pose, image, lidar_spec, scan) runs
    # only for sensors of these kinds.
    sensor_kinds: ClassVar[tuple[str, ...]] = ()

    def acts_on(self, kinds) -> bool:
        """Whether it acts on a rig (or sensor) with these sensor kinds."""
        return not self.sensor_kinds or bool(set(self.sensor_kinds) & set(kinds))

    def __init__(self, settings: dict | None = None, *, label: str | None = None, scope: str | None = None,
                 source: str | None = None, field: str | None = None):
        settings = dict(settings or {})
        self.label = label or self.type_name
        self.source = source
        self.field = field or self.label
        unknown = [k for k in settings if k not in self.params]
        if unknown:
            raise ConfigError(source, f"{self.field}.{unknown[0]}",
                              f"unknown parameter of randomizer '{self.type_name}' "
                              f"(parameters: {', '.join(self.params) or 'none'})")
        self.samplers: dict[str, Sampler] = {
            k: p.sampler(settings.get(k), source, f"{self.field}.{k}") for k, p in self.params.items()}
        self.settings = settings
        self.scope = scope or self.default_scope
        if self.scope not in SCOPES:
            raise ConfigError(source, f"{self.field}.scope", f"expected one of {', '.join(SCOPES)}, got {self.scope!r}")
        if self.scope == "frame" and self.hooks() & set(CONTEXT_HOOKS):
            raise ConfigError(source, f"{self.field}.scope",
                              f"randomizer '{self.type_name}' changes the scene/rig, which is shared by the frames "
                              "of an iteration: use scope 'iteration' (and frames_per_iteration: 1 for a new one "
                              "every frame), 'traversal' or 'dataset'")
        self.validate()

    # -- to override --------------------------------------------------------------------------
    def validate(self) -> None:
        """Cross-parameter checks (after each sampler was checked on its own)."""

    def check_scene(self, scene) -> None:
        """Checks that need the base scene (prefab, material, texture names exist)."""

    # -- machinery ----------------------------------------------------------------------------
    @classmethod
    def hooks(cls) -> set[str]:
        return {h for h in CONTEXT_HOOKS + FRAME_HOOKS if getattr(cls, h) is not getattr(Randomizer, h)}

    def draw(self, rng: np.random.Generator) -> dict[str, Any]:
        """One value of every declared parameter (in declaration order) from ``rng``."""
        return {k: self.params[k].cast(s.sample(rng)) for k, s in self.samplers.items() if not self.params[k].each}

    def draw_many(self, name: str, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` values of parameter ``name`` (per object draws)."""
        return self.samplers[name].draw(rng, n)

    def to_json(self) -> dict:
        return {"type": self.type_name, "group": self.group, "scope": self.scope,
                "params": {k: s.to_json() for k, s in self.samplers.items()}}

    def error(self, param: str | None, problem: str) -> ConfigError:
        return ConfigError(self.source, f"{self.field}.{param}" if param else self.field, problem)

    # hooks: defaults are the identity; `hooks()` lists the overridden ones
    def scene(self, scene, values: dict, rng: np.random.Generator, env: dict):
        return scene, {}

    def rig(self, rig, values: dict, rng: np.random.Generator, env: dict):
        return rig

    def drive(self, traversal, values: dict, rng: np.random.Generator, env: dict):
        return traversal

    def appearance(self, app, values: dict, rng: np.random.Generator, env: dict):
        return app

    def pose(self, sensor, T: np.ndarray, values: dict, rng: np.random.Generator, env: dict) -> np.ndarray:
        return T

    def image(self, frames, values: dict, rng: np.random.Generator, env: dict):
        return frames

    def lidar_spec(self, spec, values: dict, rng: np.random.Generator, env: dict):
        return spec

    def scan(self, scans, values: dict, rng: np.random.Generator, env: dict):
        return scans


def summarize(a) -> Any:
    """A compact record of per-object draws: the list if short, else n/mean/min/max."""
    a = np.asarray(a, float).ravel()
    if a.size <= 16:
        return [round(float(v), 6) for v in a]
    return {"n": int(a.size), "mean": round(float(a.mean()), 6), "min": round(float(a.min()), 6),
            "max": round(float(a.max()), 6)}
