"""What a sim stream is: a training config's ``sim: {stream: SCENARIO, ...}`` section, checked.

Pure data (no numpy-heavy work, no backend, no torch): :func:`stream_spec` validates the mapping
against :data:`sim.schemas.STREAM` and resolves the scenario and file paths *before* anything is
made, so a bad name is one line (``simgen: error: cfg.yaml: sim.stream: expected a scenario file
or a built-in scenario (dr-town, dr-town-v1, neutral-town), got 'dr-twn'``). The fields are generate's
arguments (``simgen generate --scenario S --mode M --rig R --frames F --seed N ...``), plus how
the stream is cut and made:

    sim:
      stream: dr-town          # scenario: built-in name, file (relative to the config) or mapping
      share: 0.5               # sim share of each training batch (the trainer's mixer)
      mode: drive              # random | drive (generate's modes)
      rig: scenes/rigs/os1-64-clean.yaml   # null: generate's default rig (OS1-64 + a camera)
      frames: null             # frames of the generate run (null: what the training consumes)
      seed: 0                  # generate --seed
      scene_seed: 0
      capture: {mode: distance, interval: 1.0}   # drive mode's capture schedule
      laps: 1.0                # drive mode: laps of the route
      disable: []              # scenario groups / randomizers left out (generate --disable)
      frames_per_iteration: null   # override the scenario's (frames sharing one randomized scene)
      group: 1                 # consecutive frames per item (place recognition: K)
      block: 4                 # items a worker makes per turn
      workers: 2               # DataLoader worker processes (0: in the training process)
      prefetch: 2              # blocks each worker keeps ready
"""
from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, ClassVar

from .errors import ConfigError

__all__ = ["StreamSpec", "stream_spec"]


@dataclass(frozen=True)
class StreamSpec:
    """A checked ``sim:`` stream section (see the module docstring); ``scenario`` is a built-in
    name, an absolute file path or a mapping."""

    kind: ClassVar[str] = "stream"  # its name in sim.frame_sources

    scenario: Any
    share: float = 0.5
    mode: str = "drive"
    scene: str | None = None
    rig: str | None = None
    frames: int | None = None
    seed: int = 0
    scene_seed: int = 0
    rules: str | None = None
    route: str | None = None
    capture: dict | None = None
    laps: float = 1.0
    disable: tuple = ()
    frames_per_iteration: int | None = None
    backend: str = "auto"
    batch: int = 8
    group: int = 1
    block: int = 4
    workers: int = 0
    prefetch: int = 2
    source: str | None = field(default=None, compare=False)
    field_name: str = field(default="sim", compare=False)  # the config section, for messages

    def with_frames(self, frames: int) -> "StreamSpec":
        return replace(self, frames=int(frames))

    def scenario_arg(self):
        """The ``scenario=`` argument of generate (a mapping extending the scenario when
        ``frames_per_iteration`` is overridden)."""
        if self.frames_per_iteration is None:
            return self.scenario
        if isinstance(self.scenario, dict):
            return {**self.scenario, "frames_per_iteration": int(self.frames_per_iteration)}
        return {"extends": self.scenario, "frames_per_iteration": int(self.frames_per_iteration)}

    def generate_kwargs(self) -> dict:
        """The keyword arguments of :func:`sim.generate.generate` that make the same frames."""
        return {"scene": self.scene, "mode": self.mode, "rig": self.rig, "frames": self.frames, "seed": self.seed,
                "scene_seed": self.scene_seed, "rules": self.rules, "route": self.route, "capture": self.capture,
                "laps": self.laps, "backend": self.backend, "batch": self.batch, "scenario": self.scenario_arg(),
                "disable": list(self.disable) or None}

    def blame(self, e: ConfigError) -> ConfigError:
        """``e`` from planning the run, naming this config's field where ``e`` names a
        ``generate`` flag (``--frames`` -> ``sim.frames`` in the config file)."""
        if e.source is None and isinstance(e.field, str) and e.field.startswith("--"):
            return ConfigError(self.source, _config_field(e.field, self.field_name), e.problem)
        return e

    def plan_kwargs(self) -> dict:
        """The same, as :func:`sim.generate.build_plan`'s ``("generate", kwargs)``."""
        kw = self.generate_kwargs()
        kw.update(vehicle=None, motion_distortion=False, distortion_groups=64, appearance=None)
        return kw

    def to_json(self) -> dict:
        d = asdict(self)
        d.pop("source")
        d.pop("field_name")
        d["stream"] = d.pop("scenario")
        d["disable"] = list(self.disable)
        return d


def _path(v: str | None, source: str | None) -> str | None:
    """A file path relative to the config file's folder (when it exists there)."""
    if v is None or os.path.isabs(v) or source is None:
        return v
    p = Path(source).parent / v
    return str(p) if p.exists() else v


def _config_field(flag, field_name: str) -> str:
    """The config field standing for a ``generate`` flag (or an unnamed scenario problem):
    ``--scenario`` / None -> ``sim.stream``, ``--scene-seed`` -> ``sim.scene_seed``."""
    if flag in (None, "--scenario"):
        return f"{field_name}.stream"
    return f"{field_name}.{str(flag).lstrip('-').replace('-', '_')}"


def stream_spec(d: dict, source: str | None = None, field_name: str = "sim") -> StreamSpec:
    """Check a ``sim:`` mapping (``source``: the config file, for messages) and resolve its
    scenario (by loading it: unknown names and bad files are refused here, one line)."""
    from .schema import check
    from .schemas import STREAM

    if not isinstance(d, dict):
        raise ConfigError(source, field_name, f"expected a mapping {{stream: SCENARIO, ...}}, got {d!r}")
    check(d, STREAM, source, field_name)
    kw = dict(d)
    sc = kw.pop("stream")
    if isinstance(sc, str):
        p = _path(sc, source)
        sc = p if p != sc or sc.endswith((".yaml", ".yml")) or "/" in sc else sc
    disable = kw.pop("disable", None) or ()
    disable = (disable,) if isinstance(disable, str) else tuple(disable)
    for k in ("rig", "rules", "scene"):
        if kw.get(k) is not None and k != "scene":
            kw[k] = _path(kw[k], source)
    for k in ("rig", "rules"):
        if kw.get(k) is not None and not Path(kw[k]).is_file():
            raise ConfigError(source, f"{field_name}.{k}", f"expected a {k} file, got {d[k]!r} (not found)")
    spec = StreamSpec(scenario=sc, disable=disable, source=source, field_name=field_name, **kw)
    try:  # the scenario loads (name, file, fields, disabled groups), as generate would load it
        from .randomize.frames import load as load_scenario

        load_scenario(spec.scenario_arg(), list(disable) or None)
    except ConfigError as e:
        if e.field == "disable":  # the config's disable list, not the scenario file's
            raise ConfigError(source, f"{field_name}.disable", e.problem) from None
        if e.source is None:  # a name/flag-level problem: name the config field instead of --scenario
            raise ConfigError(source, _config_field(e.field, field_name), e.problem) from None
        raise
    if spec.mode == "random" and spec.group > 1:
        raise ConfigError(source, f"{field_name}.group", "random-mode frames are independent poses: "
                          f"group frames of one drive (mode: drive), got group {spec.group}")
    return spec
