"""Scene and mesh builders shared by test files (the plane: tests/test_raycast.py and
tests/test_noise_calibration.py; the box: tests/test_render.py and tests/test_camera_raycast.py)."""
from __future__ import annotations

import numpy as np

from sim.procedural import primitives as prim
from sim.scene import Instance, Material, MeshData, Part, Prefab, Scene


def plane_scene(z: float = 0.0, reflectivity: float = 0.8, size: float = 200.0) -> Scene:
    """A horizontal square plane (``size`` m a side, centred on the origin) at height ``z`` m, layer
    ``road``, one material of ``reflectivity``. Kept moderate: float32 hit precision scales with
    the triangle's coordinates (a 2 km triangle gives ~1e-4 m errors)."""
    s = Scene("plane")
    s.add_material(Material("paint", reflectivity=reflectivity))
    s.add_prefab(Prefab("floor", [Part("main", prim.plane(np.random.default_rng(0), size=(size, size), z=z)["main"])],
                        layer="road", material="paint"))
    s.add_instance(Instance("floor"))
    return s


def box_mesh(size, center=(0, 0, 0)) -> MeshData:
    """An axis-aligned box of ``size`` (x, y, z) m centred on ``center``: 8 vertices, 12 outward triangles."""
    s = np.asarray(size, float) / 2
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * s + center
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return MeshData(v, f)
