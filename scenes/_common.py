"""Helpers shared by the built-in scene factories (not a public API)."""
from __future__ import annotations

import copy
import functools
import zlib
from pathlib import Path

import numpy as np

from sim.scene import Instance, Part, Prefab, Scene
from sim.scenefile import builtin_library_files, load_builtin_library, parse_prefab
from sim.transforms import pose_matrix
from sim.yamlio import read_yaml


def rng_for(seed: int, tag: str) -> np.random.Generator:
    """An independent generator per (scene seed, purpose): changing how many numbers one stage
    draws does not shift the others."""
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, zlib.crc32(tag.encode())])


def new_scene(name: str, seed: int) -> Scene:
    scene = Scene(name, seed)
    load_builtin_library(scene)
    scene.source = f"scenes/{name}.py"
    return scene


@functools.lru_cache(maxsize=1)
def _library_specs() -> dict[str, tuple[dict, Path]]:
    out = {}
    for f in builtin_library_files():
        for name, spec in ((read_yaml(f) or {}).get("prefabs") or {}).items():
            out[name] = (spec, f)
    return out


def variant(scene: Scene, template: str, name: str | None = None, *, layer: str | None = None,
            material: str | None = None, **params) -> str:
    """Add (once) a prefab built like library prefab ``template`` (same generator, layers and
    materials) with some generator params overridden; ``layer`` / ``material`` replace the
    prefab-wide and every part's layer / material. Returns the prefab's name."""
    key = ",".join(f"{k}={params[k]}" for k in sorted(params))
    name = name or f"{template}_v{zlib.crc32(key.encode()):08x}"
    if name in scene.prefabs:
        return name
    spec, path = _library_specs()[template]
    spec = copy.deepcopy(spec)
    spec["params"] = {**(spec.get("params") or {}), **params}
    for key, value in (("layer", layer), ("material", material)):
        if value is not None:
            spec[key] = value
            for part in (spec.get("parts") or {}).values():
                if isinstance(part, dict):
                    part.pop(key, None)
    scene.add_prefab(parse_prefab(name, spec, path.parent, str(path)))
    return name


def prefab_from_parts(scene: Scene, name: str, parts: dict, spec: dict[str, tuple[str, str]],
                      source: str = "") -> str:
    """Add a prefab from generated MeshData parts; ``spec`` maps part name -> (layer, material)."""
    ps = [Part(k, m, layer=spec[k][0], material=spec[k][1]) for k, m in parts.items() if m.n_faces]
    scene.add_prefab(Prefab(name, ps, source=source or scene.source))
    return name


def place(scene: Scene, prefab: str, x: float, y: float, z: float = 0.0, yaw_deg: float = 0.0,
          name: str = "", scale=1.0, rpy_deg=None, **kw) -> int:
    rpy = (0.0, 0.0, float(yaw_deg)) if rpy_deg is None else tuple(rpy_deg)
    return scene.add_instance(Instance(prefab, pose_matrix((x, y, z), rpy), scale=scale, name=name, **kw))


class Occupancy:
    """Footprint discs already used (x, y, radius) for spacing checks."""

    def __init__(self):
        self.xy = np.zeros((0, 2))
        self.r = np.zeros(0)

    def free(self, x, y, r) -> bool:
        if not len(self.r):
            return True
        d = np.hypot(self.xy[:, 0] - x, self.xy[:, 1] - y)
        return bool(np.all(d >= self.r + r))

    def add(self, x, y, r) -> None:
        self.xy = np.vstack([self.xy, [[x, y]]])
        self.r = np.append(self.r, r)

    def take(self, x, y, r) -> bool:
        if self.free(x, y, r):
            self.add(x, y, r)
            return True
        return False


def yaw_facing(dx: float, dy: float) -> float:
    """Yaw (degrees) that turns a prefab whose front faces -y to face direction (dx, dy)."""
    return float(np.degrees(np.arctan2(-dx, dy)))


def polyline_frames(points: np.ndarray, closed: bool):
    """Arc length s, unit tangents and left normals at each point of a polyline."""
    p = np.asarray(points, float)[:, :2]
    nxt = np.roll(p, -1, 0) if closed else np.vstack([p[1:], 2 * p[-1] - p[-2]])
    prv = np.roll(p, 1, 0) if closed else np.vstack([2 * p[0] - p[1], p[:-1]])
    t = nxt - prv
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    n = np.column_stack([-t[:, 1], t[:, 0]])
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    return s, t, n


def sample_along(points: np.ndarray, closed: bool, spacing: float, start: float = 0.0):
    """(xy, tangent) every ``spacing`` metres along a polyline."""
    p = np.asarray(points, float)[:, :2]
    if closed:
        p = np.vstack([p, p[:1]])
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    q = np.arange(start, s[-1], spacing)
    i = np.clip(np.searchsorted(s, q, side="right") - 1, 0, len(seg) - 1)
    f = ((q - s[i]) / np.maximum(seg[i], 1e-12))[:, None]
    xy = p[i] + (p[i + 1] - p[i]) * f
    t = (p[i + 1] - p[i]) / np.maximum(seg[i], 1e-12)[:, None]
    return xy, t
