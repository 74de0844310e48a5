"""Scene builders shared by the LiDAR test files (tests/test_raycast.py, tests/test_noise_calibration.py)."""
from __future__ import annotations

import numpy as np

from sim.procedural import primitives as prim
from sim.scene import Instance, Material, Part, Prefab, Scene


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
