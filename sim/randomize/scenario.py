"""Scenario files: which randomizers vary what, with which samplers, at which scope.

A scenario is YAML (or a built-in name: ``dr-town``, ``neutral-town``; files in
``scenes/scenarios/``)::

    name: my-scenario
    extends: dr-town            # optional: start from another scenario (its randomizers, settings)
    scene: town                 # optional default scene (the --scene flag wins) and its seed
    scene_seed: 0
    seed: 0                     # randomization seed, combined with the capture --seed
    frames_per_iteration: 24    # generate: frames that share one randomized scene
    disable: [lighting]         # groups or randomizer names to leave out
    randomizers:
      street_trees:             # a unique name: its random stream is keyed by it
        type: scatter           # a registered randomizer (default: the name itself)
        scope: iteration        # frame | iteration | traversal | dataset
        params:
          prefab: {categorical: [tree_oak, tree_pine], weights: [2, 1]}
          count: {int_range: [10, 30]}

A parameter not given keeps its default sampler; ``params: {x: null}`` is refused (give a
value). Scopes: ``frame`` -- a new draw every frame; ``iteration`` -- in ``generate``, every
``frames_per_iteration`` frames (a new scene: geometry, textures, camera FOV), in
``generate-placerec`` once (all traversals see one place); ``traversal`` -- once per traversal
(``generate``: once); ``dataset`` -- once. Scene and rig changes cannot have scope ``frame``.

Seeding: randomizer ``name`` at scope index ``i`` draws from
``SeedSequence(run_seed, spawn_key=(crc32(name), i))`` with ``run_seed`` from (scenario seed,
capture seed) -- see :mod:`sim.randomize.base`.
"""
from __future__ import annotations

import copy
import threading
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError
from .base import GROUPS, RANDOMIZERS, Randomizer, stream

__all__ = ["Scenario", "load_scenario", "list_scenarios", "scenarios_dir", "ScenarioRun", "show"]

_KEYS = {"name", "description", "extends", "scene", "scene_seed", "seed", "frames_per_iteration", "disable",
         "randomizers"}


def scenarios_dir() -> Path:
    from ..registry import scenes_dir
    return scenes_dir() / "scenarios"


def list_scenarios() -> list[str]:
    return sorted(p.stem for p in scenarios_dir().glob("*.yaml"))


@dataclass(frozen=True)
class Scenario:
    name: str
    randomizers: tuple[Randomizer, ...]
    description: str = ""
    scene: str | None = None
    scene_seed: int = 0
    seed: int = 0
    frames_per_iteration: int = 24
    source: str | None = None
    raw: dict = field(default_factory=dict, compare=False)

    def without(self, names) -> "Scenario":
        """This scenario less the randomizers of the given groups or names."""
        names = [n for n in ([names] if isinstance(names, str) else list(names or [])) if n]
        known = set(GROUPS) | {r.label for r in self.randomizers}
        for n in names:
            if n not in known:
                raise ConfigError(self.source, "disable", f"expected a group ({', '.join(GROUPS)}) or a randomizer "
                                  f"name of the scenario ({', '.join(r.label for r in self.randomizers)}), got {n!r}")
        keep = tuple(r for r in self.randomizers if r.group not in names and r.label not in names)
        return replace(self, randomizers=keep, raw={**self.raw, "disable": sorted(set(self.raw.get("disable", [])) | set(names))})

    def check_scene(self, scene) -> None:
        for r in self.randomizers:
            r.check_scene(scene)

    def groups(self) -> list[str]:
        return sorted({r.group for r in self.randomizers})

    def to_json(self) -> dict:
        return {"name": self.name, "description": self.description, "source": self.source, "seed": self.seed,
                "frames_per_iteration": self.frames_per_iteration, "scene": self.scene, "scene_seed": self.scene_seed,
                "randomizers": {r.label: r.to_json() for r in self.randomizers}}

    def yaml_text(self) -> str:
        """The resolved scenario (every parameter's sampler) as YAML."""
        import yaml

        d = self.to_json()
        d.pop("source")
        for v in d["randomizers"].values():
            v.pop("group")
        return yaml.safe_dump(d, sort_keys=False)


def _resolve(spec, source: str | None) -> tuple[dict, str | None]:
    from ..yamlio import read_yaml

    if isinstance(spec, dict):
        return spec, source
    s = str(spec)
    p = Path(s)
    if not (s.endswith((".yaml", ".yml")) or "/" in s or p.is_file()):
        p = scenarios_dir() / f"{s}.yaml"
        if not p.is_file():
            raise ConfigError(None, "--scenario", f"expected a scenario file or a built-in scenario "
                              f"({', '.join(list_scenarios())}), got {s!r}")
    d = read_yaml(p)
    if not isinstance(d, dict):
        raise ConfigError(str(p), None, "expected a mapping (name, randomizers, ...)")
    return d, str(p)


def _merge(base: dict, d: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in d.items():
        if k == "randomizers":
            rs = out.setdefault("randomizers", {}) or {}
            for name, rd in (v or {}).items():
                if rd is None:
                    rs.pop(name, None)
                    continue
                cur = rs.get(name) or {}
                new = {**cur, **{a: b for a, b in rd.items() if a != "params"}} if isinstance(rd, dict) else rd
                if isinstance(rd, dict) and "params" in rd:
                    new["params"] = {**(cur.get("params") or {}), **(rd["params"] or {})}
                rs[name] = new
            out["randomizers"] = rs
        elif k == "disable":
            out["disable"] = list(out.get("disable") or []) + list(v or [])
        elif k != "extends":
            out[k] = v
    return out


def load_scenario(spec, *, source: str | None = None, _depth: int = 0) -> Scenario:
    """A :class:`Scenario` from a file path, a built-in name or a mapping (a Scenario passes through)."""
    import sim.randomize.randomizers  # noqa: F401  (registers the built-in randomizers)

    if isinstance(spec, Scenario):
        return spec
    d, src = _resolve(spec, source)
    for k in d:
        if k not in _KEYS:
            raise ConfigError(src, k, f"unknown scenario field (expected one of: {', '.join(sorted(_KEYS))})")
    if d.get("extends") is not None:
        if _depth > 8:
            raise ConfigError(src, "extends", "scenarios extend each other in a loop")
        try:
            base = load_scenario(d["extends"], _depth=_depth + 1)
        except ConfigError as e:  # an unknown name here is this file's extends field, not --scenario
            if e.source is None and e.field == "--scenario":
                raise ConfigError(src, "extends", e.problem) from None
            raise
        d = _merge(base.raw, d)
    raw = copy.deepcopy(d)
    name = d.get("name") or (Path(src).stem if src else "scenario")
    for k in ("seed", "scene_seed", "frames_per_iteration"):
        v = d.get(k)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or (k == "frames_per_iteration" and v < 1)):
            raise ConfigError(src, k, f"expected {'a positive' if k == 'frames_per_iteration' else 'an'} integer, got {v!r}")
    rs = d.get("randomizers") or {}
    if not isinstance(rs, dict):
        raise ConfigError(src, "randomizers", "expected a mapping of name -> {type, scope, params}")
    out = []
    for label, rd in rs.items():
        f = f"randomizers.{label}"
        rd = {} if rd is None else rd
        if not isinstance(rd, dict):
            raise ConfigError(src, f, "expected a mapping with type, scope and params")
        for k in rd:
            if k not in ("type", "scope", "params"):
                raise ConfigError(src, f"{f}.{k}", "unknown key (expected type, scope, params)")
        typ = rd.get("type", label)
        if not isinstance(typ, str) or typ not in RANDOMIZERS:  # a list here was a TypeError (unhashable)
            raise ConfigError(src, f"{f}.type", f"unknown randomizer {typ!r} (randomizers: {', '.join(sorted(RANDOMIZERS))})")
        params = rd.get("params") or {}
        if not isinstance(params, dict):
            raise ConfigError(src, f"{f}.params", "expected a mapping of parameter -> value or sampler")
        for k, v in params.items():
            if v is None:
                raise ConfigError(src, f"{f}.params.{k}", "expected a value or a sampler, got null")
        out.append(RANDOMIZERS[typ](params, label=str(label), scope=rd.get("scope"), source=src, field=f"{f}.params"))
    sc = Scenario(name=str(name), randomizers=tuple(out), description=str(d.get("description") or ""),
                  scene=d.get("scene"), scene_seed=int(d.get("scene_seed") or 0), seed=int(d.get("seed") or 0),
                  frames_per_iteration=int(d.get("frames_per_iteration") or 24), source=src, raw=raw)
    if d.get("disable"):
        sc = sc.without(d["disable"])
    return sc


# ---------------------------------------------------------------------------------------------
# applying a scenario
# ---------------------------------------------------------------------------------------------
class ScenarioRun:
    """A scenario bound to a capture seed: every hook of every randomizer, with its stream.

    ``where`` (frame, iteration, traversal) says which scope index each randomizer uses;
    ``record`` (a dict) receives ``{name: drawn values}`` of each randomizer applied.
    """

    def __init__(self, scenario: Scenario, capture_seed: int):
        self.scenario = scenario
        self.seed = int(np.random.SeedSequence([scenario.seed & 0xFFFFFFFF, int(capture_seed) & 0xFFFFFFFF,
                                                0x64720001]).generate_state(2, np.uint64)[0])
        self.rs = scenario.randomizers
        self.released: list = []  # finished contexts whose derived scenes are still held (sim.randomize.frames)
        self._placed: dict = {}  # check_placements' results that derive takes up (a few, see there)
        self._drawn: dict = {}  # (label, scope index) -> (values, generator state after the draw): the last 64
        self._drawn_lock = threading.Lock()
        self._each_cache: dict = {}

    def __getstate__(self) -> dict:  # (picklable: the draw cache and its lock stay behind)
        return {k: v for k, v in self.__dict__.items() if k not in ("_drawn", "_drawn_lock", "_each_cache")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._drawn, self._drawn_lock = {}, threading.Lock()
        self._each_cache = {}

    def has(self, hook: str, kinds=None) -> bool:
        return bool(self._each(hook, kinds))

    @property
    def needs_depth(self) -> bool:
        return any(getattr(r, "needs_depth", False) for r in self.rs)

    @staticmethod
    def index(r: Randomizer, frame: int, iteration: int, traversal: int) -> int:
        return {"frame": frame, "iteration": iteration, "traversal": traversal, "dataset": 0}[r.scope]

    def draws(self, r: Randomizer, where: tuple[int, int, int]):
        """(values, the generator after drawing them) of ``r`` at ``where``'s scope index. A
        randomizer with several hooks of one frame (``lidar_noise``: the spec and the scan) draws
        once: the values are kept (copied out) with the generator's state after the draw, which a
        fresh stream of the same seed is set to, so every call gets the same values and stream."""
        key = (r.label, self.index(r, *where))
        rng = stream(self.seed, *key)
        with self._drawn_lock:  # (the image hooks draw on the effects thread)
            hit = self._drawn.get(key)
        if hit is not None:
            rng.bit_generator.state = hit[1]
            return _copy_values(hit[0]), rng
        vals = r.draw(rng)
        with self._drawn_lock:
            if len(self._drawn) >= 64:
                self._drawn.pop(next(iter(self._drawn)))
            self._drawn[key] = (_copy_values(vals), rng.bit_generator.state)
        return vals, rng

    def _each(self, hook: str, kinds=None):
        """The randomizers with ``hook``; with ``kinds`` (sensor kinds), only those acting on them
        (a new list; the answer is kept per hook and kinds: every frame asks the same)."""
        key = (hook, None if kinds is None else frozenset(kinds))
        hit = self._each_cache.get(key)
        if hit is None:
            hit = self._each_cache[key] = tuple(r for r in self.rs if hook in r.hooks()
                                                and (kinds is None or r.acts_on(kinds)))
        return list(hit)

    def derive(self, scene, rig, where: tuple[int, int, int], env: dict, record: dict):
        """The scene and rig of one iteration/traversal: every scene hook, then every rig hook
        (of the randomizers acting on the rig's sensor kinds)."""
        kinds = None if rig is None else {s.kind for s in rig.sensors}
        hooks = self._each("scene", kinds)
        done = self._placed_prefix(scene, rig, hooks, where, env)
        if done is not None:  # check_placements ran these hooks on the same input with the same draws
            scene, recs = done
            record.update(recs)
            hooks = hooks[len(recs):]
        for r in hooks:
            vals, rng = self.draws(r, where)
            scene, rep = r.scene(scene, vals, rng, {**env, "rig": rig})
            record[r.label] = {**vals, **({"report": rep} if rep else {})}
        for r in self._each("rig", kinds):
            vals, rng = self.draws(r, where)
            rig = r.rig(rig, vals, rng, {**env, "scene": scene})
            record[r.label] = vals
        return scene, rig

    def check_placements(self, scene, rig, wheres, env: dict) -> None:
        """Run the scene hooks up to the last placement randomizer for every ``where`` (frame,
        iteration, traversal) and drop the result: a placement that cannot fit in any of them
        raises (saying how many fitted, and in which iteration) before anything is written.
        No MuJoCo model or BVH is built; the draws are the ones :meth:`derive` makes later.
        The first ``_PLACED_MAX`` results (scene, records) are kept for :meth:`derive`, which
        would run the same hooks on the same input with the same draws."""
        from ..errors import ConfigError

        hooks = self._each("scene", None if rig is None else {s.kind for s in rig.sensors})
        last = max((k for k, r in enumerate(hooks) if r.group == "placement"), default=-1)
        for where in wheres:
            sc = scene
            recs: dict = {}
            for r in hooks[:last + 1]:
                vals, rng = self.draws(r, where)
                try:
                    sc, rep = r.scene(sc, vals, rng, {**env, "rig": rig})
                except ConfigError as e:
                    raise ConfigError(e.source, e.field, f"iteration {where[1]} (frames {where[0]}...): {e.problem}") from None
                recs[r.label] = {**vals, **({"report": rep} if rep else {})}
            if last >= 0 and len(self._placed) < self._PLACED_MAX:
                # (keyed by the inputs too: placerec's traversals share the iteration-scope indices)
                key = (tuple((r.label, self.index(r, *where)) for r in hooks[:last + 1]), id(scene), id(rig), id(env))
                self._placed[key] = (scene, rig, sc, recs, env)

    _PLACED_MAX = 4  # each kept result holds a scene (its instances; the prefabs are shared)

    def _placed_prefix(self, scene, rig, hooks, where, env):
        """(scene, records) that :meth:`check_placements` kept for the first of ``hooks`` at the
        stream indices of ``where``, from this scene, rig and ``env`` (the same objects, or no env
        either time), taken out (used once); else None."""
        if not self._placed:
            return None
        for key in list(self._placed):
            if tuple((r.label, self.index(r, *where)) for r in hooks[:len(key[0])]) == key[0]:
                hit = self._placed.get(key)
                if (hit is not None and hit[0] is scene and hit[1] is rig and (hit[4] is env or not (hit[4] or env))
                        and self._placed.pop(key, None)):
                    return hit[2], hit[3]  # (pop: taken once, also when two threads derive it)
        return None

    def drive(self, trav, where, env: dict, record: dict):
        for r in self._each("drive"):
            vals, rng = self.draws(r, where)
            trav = r.drive(trav, vals, rng, env)
            record[r.label] = vals
        return trav

    def _chain(self, hook: str, obj, where, env: dict, record: dict, *args, kinds=None):
        for r in self._each(hook, kinds):
            vals, rng = self.draws(r, where)
            obj = getattr(r, hook)(*args, obj, vals, rng, env)
            record[r.label] = {**record.get(r.label, {}), **vals}
        return obj

    def appearance(self, app, where, env, record):
        return self._chain("appearance", app, where, env, record, kinds=("camera",))

    def pose(self, sensor, T, where, env, record):
        return self._chain("pose", T, where, env, record, sensor, kinds=(sensor.kind,))

    def image(self, frames, where, env, record):
        return self._chain("image", frames, where, env, record, kinds=("camera",))

    def lidar_spec(self, spec, where, env, record):
        return self._chain("lidar_spec", spec, where, env, record, kinds=("lidar",))

    def scan(self, scans, where, env, record):
        return self._chain("scan", scans, where, env, record, kinds=("lidar",))


def _copy_values(v):
    """A copy of drawn values (dicts and lists of plain values, as ``Randomizer.draw`` returns):
    what ``copy.deepcopy`` gives them, without its memo bookkeeping (every hook of every frame
    copies them)."""
    if isinstance(v, dict):
        return {k: _copy_values(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_copy_values(x) for x in v]
    if v is None or isinstance(v, (str, int, float)):  # (immutable; bool is an int)
        return v
    return copy.deepcopy(v)


def show(scenario: Scenario, samples: int = 3, seed: int = 0) -> str:
    """Every randomizer and parameter with its sampler and ``samples`` draws (frames 0, 1, ...)."""
    run = ScenarioRun(scenario, seed)
    lines = [f"scenario {scenario.name}" + (f" ({scenario.source})" if scenario.source else ""),
             f"  {scenario.description}".rstrip(),
             f"  seed {scenario.seed}, frames_per_iteration {scenario.frames_per_iteration}, "
             f"scene {scenario.scene or '(from --scene)'}, groups: {', '.join(scenario.groups()) or 'none'}"]
    for r in scenario.randomizers:
        lines.append(f"- {r.label}: {r.type_name} (group {r.group}, scope {r.scope}, hooks {', '.join(sorted(r.hooks()))})")
        draws = [run.draws(r, (k, k, k))[0] for k in range(samples)]
        for k, p in r.params.items():
            if p.each:  # drawn per object inside the randomizer: show the sampler's own draws
                g = stream(run.seed, f"{r.label}/{k}", 0)
                vals = ", ".join(_fmt(v.item() if isinstance(v, np.generic) else v) for v in r.samplers[k].draw(g, samples))
                vals += " (per object)"
            else:
                vals = ", ".join(_fmt(d[k]) for d in draws)
            unit = f" {p.unit}" if p.unit else ""
            lines.append(f"    {k:<22} {r.samplers[k].describe():<44} draws: {vals}{unit}")
    return "\n".join(lines)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)
