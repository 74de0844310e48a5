"""The stored primitive templates (sim/procedural/templates.npz) are trimesh's output byte for
byte, the primitives built from them equal trimesh.creation's, and making them imports no trimesh."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import trimesh

from sim.procedural import primitives as P
from sim.procedural import templates as T


def _same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.tobytes() == b.tobytes()


def test_stored_arrays_are_trimesh_output():
    assert T._stored(), "templates.npz missing: python -m sim.procedural.templates"
    for key in T.all_keys():
        got, want = T.arrays(key), T._trimesh_arrays(key)
        assert len(got) == len(want), key
        for g, w in zip(got, want):
            assert g.dtype == w.dtype and _same(g, w), key


def test_a_parameter_not_stored_falls_back_to_trimesh():
    v, f = T.arrays("cylinder/40")
    m = trimesh.creation.cylinder(radius=1.0, height=1.0, sections=40)
    assert _same(v, m.vertices) and _same(f, m.faces)


@pytest.mark.parametrize("seed", [0, 1])
def test_primitives_equal_trimesh_creation(seed):
    rng = np.random.default_rng(seed)
    for _ in range(60):
        s = np.exp(rng.uniform(-3, 3, 3))
        r, h = float(np.exp(rng.uniform(-3, 2))), float(np.exp(rng.uniform(-3, 3)))
        sec = int(rng.integers(3, 33))
        c = rng.normal(0, 10, 3)
        m = trimesh.creation.box(extents=s)
        m.apply_translation(c)
        got = P.box_mesh(s, c)
        assert _same(got.vertices, m.vertices) and _same(got.faces, np.asarray(m.faces, np.int32))
        m = trimesh.creation.cylinder(radius=r, height=h, sections=sec)
        m.apply_translation([0, 0, h / 2])
        got = P.cylinder(rng, radius=r, height=h, sections=sec)["main"]
        assert _same(got.vertices, m.vertices) and _same(got.faces, np.asarray(m.faces, np.int32))
        m = trimesh.creation.cone(radius=r, height=h, sections=sec)
        got = P.cone(rng, radius=r, height=h, sections=sec)["main"]
        assert _same(got.vertices, m.vertices) and _same(got.faces, np.asarray(m.faces, np.int32))
        n = int(rng.integers(0, 4))
        m = trimesh.creation.icosphere(subdivisions=n, radius=r)
        m.apply_translation([0, 0, r])
        got = P.sphere(rng, radius=r, subdivisions=n)["main"]
        assert _same(got.vertices, m.vertices) and _same(got.faces, np.asarray(m.faces, np.int32))


def test_making_primitives_imports_no_trimesh():
    code = ("import sys, numpy as np; from sim.procedural import primitives as P, vegetation as V; "
            "g = np.random.default_rng(0); P.box(g); P.cylinder(g); P.cone(g); P.sphere(g); "
            "V.tree_oak(g); V.tree_pine(g); V.bush(g); print('trimesh' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
