"""Placement randomizers: scatter prefabs on the ground, and distractor primitives.

Objects are placed by rejection sampling inside ``region`` ([xmin, ymin, xmax, ymax] m, default
the scene bounds): on allowed ground (the topmost face under the spot belongs to a layer of
``on_layers``; its height is the object's z), at least ``min_spacing_m`` from other objects'
xy boxes and from each other, and ``route_clearance_m`` plus the object's radius from every
route (a driven vehicle never meets them). Random-mode captures additionally keep the capture
rules' clearance, since poses are sampled in the randomized scene.
"""
from __future__ import annotations

import numpy as np

from ...scene import Instance, Material, Part, Prefab
from ..base import Randomizer, register, summarize
from ..parameters import Param
from ._util import copy_scene, note_extension, surface_of, prefab_radius, route_distance, yaw_pose

_COMMON = {
    "count": Param("count", "int", {"int_range": [10, 40]}, 0, 10000, doc="objects to place"),
    "min_spacing_m": Param("min_spacing_m", "float", 1.5, 0, 1000, unit="m", doc="gap to other objects"),
    "yaw_deg": Param("yaw_deg", "float", {"uniform": [0, 360]}, -3600, 3600, unit="deg", each=True, doc="per object"),
    "scale": Param("scale", "float", {"uniform": [0.8, 1.2]}, 1e-3, 100, each=True, doc="per object, uniform"),
    "route_clearance_m": Param("route_clearance_m", "float", 3.0, 0, 1000, unit="m"),
    "region": Param("region", "any", None, doc="[xmin, ymin, xmax, ymax] m (default: scene bounds)"),
    "on_layers": Param("on_layers", "any", ["ground", "sidewalk"], doc="layers objects may stand on"),
    "max_attempts": Param("max_attempts", "int", 4000, 1, 10 ** 7),
}


def _place(r: Randomizer, scene, values, rng, make, label: str, out=None):
    """Place ``values['count']`` objects; ``make(k, rng) -> (prefab, scale, radius m, accept)``
    (``accept()`` is called when the object is placed). Returns (new scene, report)."""
    on = values.get("on_layers") or ["ground", "sidewalk"]
    env_surface = surface_of(scene, tuple(on))
    reg = values.get("region")
    if reg is None:
        reg = env_surface.region()  # = scene_region(scene), without flattening a derived scene
    reg = np.asarray(reg, float)
    count = int(values["count"])
    gap = float(values["min_spacing_m"])
    clear = float(values["route_clearance_m"])
    placed: list[tuple[np.ndarray, float]] = []
    new: list[Instance] = []
    yaws, scales = [], []
    attempts = 0
    while len(new) < count and attempts < int(values["max_attempts"]):
        attempts += 1
        xy = rng.uniform(reg[:2], reg[2:])
        prefab, scale, rad, accept = make(len(new), rng)
        yaw = float(r.draw_many("yaw_deg", rng, 1)[0])
        if env_surface.blocked(xy, rad, gap):
            continue
        if any(np.linalg.norm(xy - q) < rad + rq + gap for q, rq in placed):
            continue
        if route_distance(scene, xy) < rad + clear:
            continue
        z = env_surface.height(xy)
        if z is None:
            continue
        placed.append((xy, rad))
        if accept is not None:
            accept()
        new.append(Instance(prefab, yaw_pose(xy[0], xy[1], z, yaw), scale=scale,
                            name=f"{label}_{len(new)}"))
        yaws.append(yaw)
        scales.append(float(np.mean(scale)))
    if len(new) < count:
        raise r.error("count", f"placed only {len(new)} of {count} objects in {attempts} attempts "
                      f"(region {reg.tolist()}, min_spacing_m {gap}, route_clearance_m {clear}): "
                      "lower count or spacing, or widen the region")
    out = copy_scene(scene) if out is None else out
    n0 = len(out.instances)
    for inst in new:
        out.add_instance(inst)
    if n0 == len(scene.instances):
        note_extension(out, scene, n0)  # the next placement's surface extends this one's
    return out, {"placed": len(new), "attempts": attempts, "yaw_deg": summarize(yaws), "scale": summarize(scales)}


def category(scene, name: str) -> list[str]:
    """The prefabs of a category: those with instances in ``scene`` whose parts resolve to layer
    ``name`` or to a layer of group ``name`` (e.g. ``tree``, ``vehicle``), sorted."""
    if name not in scene.layers and not any(l.group == name for l in scene.layers):
        return []
    out = set()
    for inst in scene.instances:
        if inst.prefab in out:
            continue
        for part in scene.prefabs[inst.prefab].parts:
            lay = scene.part_layer(inst, part)
            if lay == name or scene.layers[lay].group == name:
                out.add(inst.prefab)
                break
    return sorted(out)


@register
class Scatter(Randomizer):
    """Scatter prefabs drawn from ``prefab`` (a categorical over prefab names, or categories: a
    layer or layer-group name such as ``tree`` stands for every prefab of it placed in the scene)
    on the ground."""

    type_name = "scatter"
    group = "placement"
    default_scope = "iteration"
    params = {"prefab": Param("prefab", "str", {"categorical": ["tree_oak", "tree_pine", "tree_birch"]},
                              each=True, doc="per object"), **_COMMON}

    def check_scene(self, scene) -> None:
        for v in self.samplers["prefab"].values() or []:
            if v not in scene.prefabs and not category(scene, v):
                raise self.error("prefab", f"unknown prefab or category '{v}' in scene '{scene.name}' "
                                 f"(prefabs: {', '.join(sorted(scene.prefabs)[:30])} ...; or a layer/group "
                                 "name with placed prefabs, e.g. tree)")

    def scene(self, scene, values, rng, env):
        radii: dict = {}

        def make(k, g):
            p, sc = str(self.draw_many("prefab", g, 1)[0]), float(self.draw_many("scale", g, 1)[0])
            if p not in scene.prefabs:  # a category: one of its placed prefabs, equally likely
                c = category(scene, p)
                p = c[int(g.integers(len(c)))]
            if p not in radii:
                radii[p] = prefab_radius(scene, p)
            return p, sc, radii[p] * sc, None

        return _place(self, scene, values, rng, make, self.label)


_SHAPES = ("box", "cylinder", "sphere", "cone")


@register
class Distractors(Randomizer):
    """Random primitives (box, cylinder, sphere, cone) with random sizes, colours and textures, in
    their own layer ``distractor`` (added to the scene's layer table)."""

    type_name = "distractors"
    group = "placement"
    default_scope = "iteration"
    layers = ("distractor",)
    params = {"shape": Param("shape", "str", {"categorical": list(_SHAPES)}, choices=_SHAPES, each=True),
              "size_m": Param("size_m", "float", {"log_uniform": [0.3, 2.0]}, 1e-3, 100, unit="m", each=True),
              "texture": Param("texture", "str", {"categorical": ["noise", "checker", "brick", "stripes"]}, each=True),
              "hue": Param("hue", "float", {"uniform": [0, 1]}, 0, 1, each=True),
              "saturation": Param("saturation", "float", {"uniform": [0.2, 0.9]}, 0, 1, each=True),
              "value": Param("value", "float", {"uniform": [0.3, 0.95]}, 0, 1, each=True),
              **{**_COMMON, "count": Param("count", "int", {"int_range": [5, 20]}, 0, 10000),
                 "scale": Param("scale", "float", 1.0, 1e-3, 100)}}

    def check_scene(self, scene) -> None:
        from .appearance import check_textures
        check_textures(self, "texture", scene)

    def scene(self, scene, values, rng, env):
        import colorsys

        from ...procedural.primitives import box, cone, cylinder, sphere

        out = copy_scene(scene, layers=True)
        if "distractor" not in out.layers:
            out.layers.add("distractor")
        sizes: list[float] = []

        def make(k, g):
            shape = str(self.draw_many("shape", g, 1)[0])
            size = float(self.draw_many("size_m", g, 1)[0])
            tex = str(self.draw_many("texture", g, 1)[0])
            h, s, v = (float(self.draw_many(p, g, 1)[0]) for p in ("hue", "saturation", "value"))
            a, b = g.uniform(0.5, 1.5, 2)
            if shape == "box":
                mesh = box(g, size=(size, size * a, size * b))["main"]
            elif shape == "cylinder":
                mesh = cylinder(g, radius=size / 2, height=size * 2 * a)["main"]
            elif shape == "sphere":
                mesh = sphere(g, radius=size / 2)["main"]
            else:
                mesh = cone(g, radius=size / 2, height=size * 2 * a)["main"]
            name = f"{self.label}_{k}"

            def accept():
                out.add_material(Material(name, (*colorsys.hsv_to_rgb(h, s, v), 1.0), reflectivity=float(0.2 + 0.6 * v),
                                          texture=tex, texture_scale=1.0))
                out.add_prefab(Prefab(name, [Part("body", mesh)], layer="distractor", material=name,
                                      source=f"randomizer {self.label}"))
                sizes.append(size)
            r = float(np.sqrt((mesh.vertices[:, :2] ** 2).sum(1)).max())
            return name, 1.0, r, accept

        res, rep = _place(self, scene, values, rng, make, self.label, out=out)
        rep["size_m"] = summarize(sizes)
        return res, rep
