"""Primitive generators: box, cylinder, cone, sphere, plane. Prefab frame: z-up, base at z = 0."""
from __future__ import annotations

import numpy as np
import trimesh

from ..assets import generator
from ..scene import MeshData


def _md(m: trimesh.Trimesh) -> MeshData:
    return MeshData(m.vertices, m.faces)


def box_mesh(size, center=(0.0, 0.0, 0.0)) -> MeshData:
    """Axis-aligned box of ``size`` (x, y, z) metres centred at ``center``."""
    m = trimesh.creation.box(extents=np.asarray(size, float))
    m.apply_translation(np.asarray(center, float))
    return _md(m)


@generator("box")
def box(rng: np.random.Generator, size=(1.0, 1.0, 1.0), on_ground: bool = True) -> dict[str, MeshData]:
    s = np.asarray(size, float)
    return {"main": box_mesh(s, (0, 0, s[2] / 2 if on_ground else 0.0))}


@generator("cylinder")
def cylinder(rng: np.random.Generator, radius: float = 0.5, height: float = 1.0, sections: int = 16) -> dict[str, MeshData]:
    m = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
    m.apply_translation([0, 0, height / 2])
    return {"main": _md(m)}


@generator("cone")
def cone(rng: np.random.Generator, radius: float = 0.5, height: float = 1.0, sections: int = 16) -> dict[str, MeshData]:
    return {"main": _md(trimesh.creation.cone(radius=radius, height=height, sections=sections))}


@generator("sphere")
def sphere(rng: np.random.Generator, radius: float = 0.5, subdivisions: int = 2) -> dict[str, MeshData]:
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    m.apply_translation([0, 0, radius])
    return {"main": _md(m)}


@generator("plane")
def plane(rng: np.random.Generator, size=(10.0, 10.0), z: float = 0.0) -> dict[str, MeshData]:
    sx, sy = float(size[0]) / 2, float(size[1]) / 2
    v = np.array([[-sx, -sy, z], [sx, -sy, z], [sx, sy, z], [-sx, sy, z]])
    return {"main": MeshData(v, np.array([[0, 1, 2], [0, 2, 3]]))}
