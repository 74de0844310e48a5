"""Appearance randomizers: material and instance colours (HSV), textures from a pool, LiDAR
reflectivity.

Colours go through the camera :class:`~sim.sensors.camera.Appearance` the renderer already
reads (a per-material RGB factor and a per-instance brightness factor), so no renderer change
and no recompilation is needed per frame; labels never change. Textures and reflectivity are
scene materials (a new scene per iteration).
"""
from __future__ import annotations

import colorsys
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np

from ...scene import Material
from ...sensors.camera import Appearance
from ..base import Randomizer, register, summarize
from ..parameters import Param
from ._util import copy_scene

SKIP_MATERIALS = ("default",)


@dataclass(frozen=True)
class RandomAppearance(Appearance):
    """An :class:`Appearance` with explicit per-material RGB factors and per-instance brightness
    factors (drawn by the appearance randomizers) in place of the seeded jitter."""

    rgb_factors: tuple = ()          # ((material name, (r, g, b)), ...)
    inst_factors: tuple | None = None  # (n + 1,) brightness per instance id

    def material_factor(self, name: str) -> np.ndarray:
        for n, f in self.rgb_factors:
            if n == name:
                return np.asarray(f, float)
        return super().material_factor(name)

    def material_factors(self, names) -> np.ndarray:
        """:meth:`material_factor` of every name, with one lookup table (the first factor given
        for a name wins, as the linear search's)."""
        table: dict = {}
        for n, f in self.rgb_factors:
            table.setdefault(n, f)
        out = [np.asarray(table[nm], float) if nm in table else super(RandomAppearance, self).material_factor(nm)
               for nm in names]
        return np.array(out, float).reshape(-1, 3)

    def instance_factors(self, n: int) -> np.ndarray:
        if self.inst_factors is not None and len(self.inst_factors) == n + 1:
            return np.asarray(self.inst_factors, float)
        return super().instance_factors(n)

    def to_json(self) -> dict:
        """:meth:`Appearance.to_json` of the base fields (the drawn factors are in the frame's
        draws; ``asdict`` of the whole object deep-copied ~1,000 of them per frame, ~6 ms)."""
        return Appearance.to_json(Appearance(**{f.name: getattr(self, f.name) for f in fields(Appearance)}))


def as_random(app: Appearance) -> RandomAppearance:
    if isinstance(app, RandomAppearance):
        return app
    return RandomAppearance(**{f.name: getattr(app, f.name) for f in fields(Appearance)})


def check_textures(r: Randomizer, param: str, scene) -> None:
    """Every texture a sampler can draw is a procedural texture name or an existing image file."""
    from .. import textures_available

    names = textures_available()
    for v in r.samplers[param].values() or []:
        if v in names:
            continue
        p = Path(v)
        if p.suffix.lower() in (".png", ".jpg", ".jpeg") and (p.is_file() or (Path(scene.source or ".").parent / p).is_file()):
            continue
        raise r.error(param, f"unknown texture '{v}' (procedural textures: {', '.join(sorted(names))}; "
                      "or an existing .png/.jpg file)")


def _materials(scene, only) -> list[str]:
    names = sorted(scene.materials)
    if only:
        return [n for n in names if n in set(only)]
    return [n for n in names if n not in SKIP_MATERIALS]


@register
class MaterialColor(Randomizer):
    """Per-material HSV change: hue shift (turns), saturation and value scales, drawn per material."""

    type_name = "material_color"
    group = "appearance"
    sensor_kinds = ("camera",)
    params = {"hue_shift": Param("hue_shift", "float", {"uniform": [-0.04, 0.04]}, -1, 1, each=True, doc="per material, turns"),
              "saturation_scale": Param("saturation_scale", "float", {"uniform": [0.75, 1.25]}, 0, 10, each=True, doc="per material"),
              "value_scale": Param("value_scale", "float", {"uniform": [0.75, 1.25]}, 0, 10, each=True, doc="per material"),
              "materials": Param("materials", "any", None, doc="material names (default: all)")}

    def check_scene(self, scene) -> None:
        only = self.samplers["materials"].values()[0]
        for n in only or []:
            if n not in scene.materials:
                raise self.error("materials", f"unknown material '{n}' (materials: {', '.join(sorted(scene.materials))})")

    def appearance(self, app, values, rng, env):
        names = _materials(env["scene"], values["materials"])
        n = len(names)
        h, s, v = (self.draw_many(p, rng, n) for p in ("hue_shift", "saturation_scale", "value_scale"))
        mats = env["scene"].materials
        c = np.array([mats[nm].color[:3] for nm in names], float).reshape(n, 3)
        new = np.empty_like(c)
        for k, (hk, sk, vk) in enumerate(zip(h.tolist(), s.tolist(), v.tolist())):  # Python floats: colorsys' arithmetic
            hh, ss, vv = colorsys.rgb_to_hsv(*c[k].tolist())
            new[k] = colorsys.hsv_to_rgb((hh + hk) % 1.0, min(ss * sk, 1.0), min(vv * vk, 1.0))
        with np.errstate(divide="ignore", invalid="ignore"):  # elementwise, as per material before
            f = np.clip(np.where(c > 1e-3, new / np.maximum(c, 1e-3), 1.0 + (new - c)), 0.0, 3.0)
        out = [(nm, tuple(f[k].tolist())) for k, nm in enumerate(names)]
        a = as_random(app)
        values["per_object"] = {"hue_shift": summarize(h), "saturation_scale": summarize(s), "value_scale": summarize(v)}
        return replace(a, rgb_factors=tuple(dict(a.rgb_factors, **dict(out)).items()))


@register
class InstanceColor(Randomizer):
    """Per-instance brightness (value) factor: the same prefab looks different instance to instance."""

    type_name = "instance_color"
    group = "appearance"
    sensor_kinds = ("camera",)
    params = {"value_scale": Param("value_scale", "float", {"truncated_normal": [1.0, 0.12, 0.6, 1.4]}, 0, 10,
                                   each=True, doc="per instance")}

    def appearance(self, app, values, rng, env):
        n = len(env["scene"].instances)
        f = np.concatenate([[1.0], self.draw_many("value_scale", rng, n)])
        values["per_object"] = {"value_scale": summarize(f[1:])}
        return replace(as_random(app), inst_factors=tuple(f.tolist()))


@register
class Texture(Randomizer):
    """Each material (of ``materials``, default all) takes a texture drawn from ``texture`` with
    probability ``probability``, at a drawn ``texture_scale`` (repeats per metre)."""

    type_name = "texture"
    group = "appearance"
    sensor_kinds = ("camera",)
    default_scope = "iteration"
    params = {"texture": Param("texture", "str", {"categorical": ["noise", "checker", "brick", "stripes", "concrete"]}, each=True),
              "probability": Param("probability", "float", 0.3, 0, 1),
              "texture_scale": Param("texture_scale", "float", {"log_uniform": [0.3, 3.0]}, 1e-3, 1000, each=True),
              "materials": Param("materials", "any", None, doc="material names (default: all)")}

    def check_scene(self, scene) -> None:
        check_textures(self, "texture", scene)
        MaterialColor.check_scene(self, scene)  # same 'materials' check

    def scene(self, scene, values, rng, env):
        out = copy_scene(scene)
        names = _materials(scene, values["materials"])
        u = rng.random(len(names))
        tex = self.draw_many("texture", rng, len(names))
        scl = self.draw_many("texture_scale", rng, len(names))
        changed = []
        for k, nm in enumerate(names):
            if u[k] < float(values["probability"]):
                m = scene.materials[nm]
                out.materials[nm] = Material(m.name, m.color, m.reflectivity, str(tex[k]), float(scl[k]))
                changed.append(f"{nm}:{tex[k]}")
        out.invalidate()
        return out, {"changed": len(changed), "textures": changed[:16]}


@register
class Reflectivity(Randomizer):
    """LiDAR reflectivity per material: the material's value times a drawn factor, clipped to [0, 1]."""

    type_name = "reflectivity"
    group = "appearance"
    sensor_kinds = ("lidar",)
    default_scope = "iteration"
    params = {"scale": Param("scale", "float", {"truncated_normal": [1.0, 0.2, 0.5, 1.5]}, 0, 10, each=True, doc="per material"),
              "materials": Param("materials", "any", None, doc="material names (default: all)")}

    def check_scene(self, scene) -> None:
        MaterialColor.check_scene(self, scene)

    def scene(self, scene, values, rng, env):
        out = copy_scene(scene)
        names = _materials(scene, values["materials"])
        f = self.draw_many("scale", rng, len(names))
        for k, nm in enumerate(names):
            m = scene.materials[nm]
            out.materials[nm] = Material(m.name, m.color, float(np.clip(m.reflectivity * f[k], 0, 1)), m.texture,
                                         m.texture_scale)
        out.invalidate()
        return out, {"materials": len(names), "scale": summarize(f)}
