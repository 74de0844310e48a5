"""Shape randomizers: the procedural generators' parameters (trees, bushes), building and car
proportions -- so a scene holds many variants of a prefab, not one.

- ``tree_shape``: for every prefab built by a tree/bush generator (``tree_oak``, ``tree_pine``,
  ``tree_birch``, ``bush``: see ``assets/prefabs/vegetation.yaml``) that has instances, build
  ``variants`` new prefabs with the generator's height, crown radius, trunk radius and lean drawn
  (scales of the prefab's own values, a new generator seed), and give every instance one of them.
- ``building_shape`` / ``vehicle_shape``: per-instance scale of buildings (footprint, height)
  and cars (length, width, height), quantized to ``step`` so instances share mesh assets.
Footprint scales stay <= 1 by default so a building never grows into its neighbours.
"""
from __future__ import annotations

import functools
import inspect
import re
from pathlib import Path

import numpy as np

from ..base import Randomizer, register, summarize
from ..parameters import Param
from ._util import copy_scene

_TREE_KEYS = {"tree_oak": ("height", "crown_radius", "trunk_radius"), "tree_pine": ("height", "crown_radius", "trunk_radius"),
              "tree_birch": ("height", "crown_radius", "trunk_radius"), "bush": ("height", "radius", None)}


@functools.lru_cache(maxsize=1)
def library_specs() -> dict[str, tuple[dict, Path]]:
    """Library prefab name -> (its YAML spec, file)."""
    from ...scenefile import builtin_library_files
    from ...yamlio import read_yaml

    out = {}
    for f in builtin_library_files():
        for name, spec in ((read_yaml(f) or {}).get("prefabs") or {}).items():
            out[name] = (spec, f)
    return out


def template_of(prefab: str) -> str | None:
    """The library prefab a scene prefab was built from (itself, or ``NAME_v<hex>`` variants)."""
    specs = library_specs()
    if prefab in specs:
        return prefab
    m = re.fullmatch(r"(.+)_v[0-9a-f]{8}", prefab)
    return m.group(1) if m and m.group(1) in specs else None


def _defaults(generator: str) -> dict:
    from ...procedural import vegetation

    fn = getattr(vegetation, generator)
    return {k: p.default for k, p in inspect.signature(fn).parameters.items() if p.default is not inspect._empty}


@register
class TreeShape(Randomizer):
    type_name = "tree_shape"
    group = "shape"
    default_scope = "iteration"
    params = {"variants": Param("variants", "int", 2, 1, 64, doc="new variants per tree prefab"),
              "height_scale": Param("height_scale", "float", {"uniform": [0.7, 1.35]}, 0.05, 20, each=True, doc="per variant"),
              "crown_scale": Param("crown_scale", "float", {"uniform": [0.7, 1.35]}, 0.05, 20, each=True, doc="per variant"),
              "trunk_scale": Param("trunk_scale", "float", {"uniform": [0.75, 1.3]}, 0.05, 20, each=True, doc="per variant"),
              "lean_deg": Param("lean_deg", "float", {"uniform": [0, 12]}, 0, 45, unit="deg", each=True, doc="per variant"),
              "generators": Param("generators", "any", ["tree_oak", "tree_pine", "tree_birch", "bush"])}

    def validate(self):
        for g in self.samplers["generators"].values()[0]:
            if g not in _TREE_KEYS:
                raise self.error("generators", f"expected generators among {', '.join(_TREE_KEYS)}, got {g!r}")

    def scene(self, scene, values, rng, env):
        from ...scenefile import parse_prefab

        gens = set(values["generators"])
        used = sorted({i.prefab for i in scene.instances})
        targets = {}
        for p in used:
            t = template_of(p)
            if t is not None and library_specs()[t][0].get("generator") in gens:
                targets[p] = t
        out = copy_scene(scene)
        nvar = int(values["variants"])
        hs, cs, ts = [], [], []
        variants: dict[str, list[str]] = {}
        for p, t in targets.items():
            spec, path = library_specs()[t]
            gen = spec["generator"]
            base = {**_defaults(gen), **(spec.get("params") or {})}
            kh, kc, kt = _TREE_KEYS[gen]
            names = []
            for k in range(nvar):
                h, c, tr, lean = (float(self.draw_many(n, rng, 1)[0])
                                  for n in ("height_scale", "crown_scale", "trunk_scale", "lean_deg"))
                prm = dict(base)
                prm[kh] = float(base[kh]) * h
                prm[kc] = float(base[kc]) * c
                if kt is not None:
                    prm[kt] = float(base[kt]) * tr
                if "lean_deg" in prm:
                    prm["lean_deg"] = lean
                prm["seed"] = int(rng.integers(2 ** 31))
                name = f"{p}~{self.label}{k}"
                d = {**spec, "params": prm}
                pf = parse_prefab(name, d, path.parent, str(path))
                out.add_prefab(pf)
                names.append(name)
                hs.append(h), cs.append(c), ts.append(tr)
            variants[p] = names
        n = 0
        for inst in out.instances:
            if inst.prefab in variants:
                v = variants[inst.prefab]
                inst.prefab = v[int(rng.integers(len(v)))]
                n += 1
        out.invalidate()
        return out, {"prefabs": len(targets), "instances": n, "height_scale": summarize(hs),
                     "crown_scale": summarize(cs), "trunk_scale": summarize(ts)}


def _has_layer(scene, inst, names: set[str], group: str | None = None) -> bool:
    for p in scene.prefabs[inst.prefab].parts:
        lay = scene.part_layer(inst, p)
        if lay in names or (group is not None and scene.layers[lay].group == group):
            return True
    return False


class _ScaleRandomizer(Randomizer):
    default_scope = "iteration"
    axes: tuple[str, str, str] = ("", "", "")
    layer_names: set[str] = set()
    layer_group: str | None = None

    def scene(self, scene, values, rng, env):
        out = copy_scene(scene)
        step = float(values["step"])
        picked = [i for i in out.instances if _has_layer(out, i, self.layer_names, self.layer_group)]
        n = len(picked)
        draws = [self.draw_many(a, rng, n) for a in self.axes]
        if step > 0:
            draws = [np.maximum(np.round(d / step) * step, step) for d in draws]
        for k, inst in enumerate(picked):
            inst.scale = inst.scale * np.array([draws[0][k], draws[1][k], draws[2][k]])
        out.invalidate()
        return out, {"instances": n, **{a: summarize(d) for a, d in zip(self.axes, draws)}}


@register
class BuildingShape(_ScaleRandomizer):
    """Buildings: footprint (x, y: <= 1 keeps them inside their plot) and height scales."""

    type_name = "building_shape"
    group = "shape"
    axes = ("width_scale", "depth_scale", "height_scale")
    layer_names = {"building"}
    params = {"width_scale": Param("width_scale", "float", {"uniform": [0.85, 1.0]}, 0.05, 10, each=True, doc="per instance"),
              "depth_scale": Param("depth_scale", "float", {"uniform": [0.85, 1.0]}, 0.05, 10, each=True, doc="per instance"),
              "height_scale": Param("height_scale", "float", {"uniform": [0.7, 1.4]}, 0.05, 10, each=True, doc="per instance"),
              "step": Param("step", "float", 0.05, 0, 1, doc="quantization of the scales (0 = none)")}


@register
class VehicleShape(_ScaleRandomizer):
    """Cars and other vehicles: length (x), width (y) and height (z) scales."""

    type_name = "vehicle_shape"
    group = "shape"
    axes = ("length_scale", "width_scale", "height_scale")
    layer_group = "vehicle"
    params = {"length_scale": Param("length_scale", "float", {"uniform": [0.88, 1.12]}, 0.05, 10, each=True, doc="per instance"),
              "width_scale": Param("width_scale", "float", {"uniform": [0.92, 1.08]}, 0.05, 10, each=True, doc="per instance"),
              "height_scale": Param("height_scale", "float", {"uniform": [0.9, 1.15]}, 0.05, 10, each=True, doc="per instance"),
              "step": Param("step", "float", 0.025, 0, 1, doc="quantization of the scales (0 = none)")}
