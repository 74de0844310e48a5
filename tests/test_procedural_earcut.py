"""sim.procedural.earcut == trimesh.creation (earcut engine) bit for bit, and the procedural
builders no longer import trimesh."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from shapely.geometry import Polygon

trimesh = pytest.importorskip("trimesh")
# the port replays trimesh 5.2's extrude_polygon step by step; other trimesh versions may order
# faces differently (the watertight/volume test below holds for any version)
same_trimesh = pytest.mark.skipif(not trimesh.__version__.startswith("5.2."),
                                  reason=f"bit-for-bit against trimesh 5.2.x, installed {trimesh.__version__}")

from sim.procedural import earcut  # noqa: E402


def _star(rng, n, r0=1.0, r1=3.0, center=(0.0, 0.0), ccw=True):
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    rad = rng.uniform(r0, r1, n)
    pts = np.column_stack([center[0] + rad * np.cos(ang), center[1] + rad * np.sin(ang)])
    return pts if ccw else pts[::-1]


def _polygons():
    rng = np.random.default_rng(20261217)
    out = []
    for k in range(120):  # star-shaped (concave) polygons, both windings, a range of scales/offsets
        scale = 10.0 ** rng.uniform(-2, 2.5)
        c = rng.uniform(-300, 300, 2)
        out.append(Polygon(_star(rng, int(rng.integers(3, 24)), center=(0, 0), ccw=bool(k % 2)) * scale + c))
    for k in range(40):  # with one or two holes
        shell = _star(rng, 16, 4.0, 6.0)
        holes = [_star(rng, int(rng.integers(3, 9)), 0.3, 1.0, center=(-1.2, 0.0), ccw=bool(k % 2))]
        if k % 3 == 0:
            holes.append(_star(rng, 5, 0.3, 0.9, center=(1.5, 0.5)))
        out.append(Polygon(shell, holes))
    # the builders' own kinds of profile: gable walls and roofs (y, z), car bodies (x, z)
    for D, H, rise in ((8.0, 3.0, 2.0), (9.5, 5.6, 2.7), (7.0, 2.8, 4.1)):
        out.append(Polygon([(-D / 2, 0), (D / 2, 0), (D / 2, H), (0, H + rise), (-D / 2, H)]))
        out.append(Polygon([(-D / 2 - 0.3, H), (0, H + rise + 0.1), (D / 2 + 0.3, H), (D / 2 + 0.3, H - 0.12),
                            (0, H + rise - 0.02), (-D / 2 - 0.3, H - 0.12)]))
    out.append(Polygon([(0, 0), (1, 0), (2, 0), (2, 1), (1, 1), (0, 1)]))  # collinear boundary points
    out.append(Polygon([(0, 0), (4, 0), (4, 3), (2, 1), (0, 3)]))           # a reflex vertex
    out.append(Polygon([(1e-3, 0), (2e-3, 0), (2e-3, 1e-3)]))               # millimetre scale
    return out


def _ref(poly, h):
    m = trimesh.creation.extrude_polygon(poly, h)
    return np.asarray(m.vertices), np.asarray(m.faces)


@same_trimesh
@pytest.mark.parametrize("height", [0.02, 1.0, 3.7, -2.5])
def test_extrude_equals_trimesh_bit_for_bit(height):
    for poly in _polygons():
        v, f = earcut.extrude_polygon(poly, height)
        rv, rf = _ref(poly, height)
        assert v.dtype == np.float64 and f.dtype == np.int64
        assert v.shape == rv.shape and f.shape == rf.shape
        assert v.tobytes() == rv.tobytes(), poly.wkt[:80]
        assert np.array_equal(f, rf), poly.wkt[:80]


@same_trimesh
def test_triangulate_equals_trimesh():
    for poly in _polygons():
        v, f = earcut.triangulate_polygon(poly)
        rv, rf = trimesh.creation.triangulate_polygon(poly, engine="earcut")
        assert np.asarray(v).tobytes() == np.asarray(rv, float).tobytes()
        assert np.array_equal(f, rf)


def test_merge_is_exercised_and_watertight():
    # collinear/duplicate ring points make the vertex merge drop vertices: the result must still
    # be trimesh's, and a closed solid of the polygon's area x height
    poly = Polygon([(0, 0), (1, 0), (2, 0), (2, 1), (1, 1), (0, 1), (0, 0.5)])
    v, f = earcut.extrude_polygon(poly, 2.0)
    m = trimesh.Trimesh(v, f, process=False)
    assert m.is_watertight
    assert m.volume == pytest.approx(poly.area * 2.0, rel=1e-12)
    raw = len(np.asarray(poly.exterior.coords)) * 2 + 4 * 3 * len(np.asarray(poly.exterior.coords))
    assert len(v) < raw  # vertices were merged


@same_trimesh
def test_fallback_cases_match_trimesh():
    # a zero height: trimesh refuses (ValueError), so must we
    poly = Polygon([(0, 0), (1, 0), (0, 1)])
    with pytest.raises(ValueError):
        earcut.extrude_polygon(poly, 0.0)
    with pytest.raises(ValueError):
        trimesh.creation.extrude_polygon(poly, 0.0)
    # a degenerate (zero-area) polygon: earcut makes no triangle; both paths agree
    flat = Polygon([(0, 0), (1, 0), (2, 0)])
    try:
        ref = _ref(flat, 1.0)
    except Exception as e:  # noqa: BLE001 - whatever trimesh raises, we raise the same type
        with pytest.raises(type(e)):
            earcut.extrude_polygon(flat, 1.0)
    else:
        v, f = earcut.extrude_polygon(flat, 1.0)
        assert v.tobytes() == ref[0].tobytes() and np.array_equal(f, ref[1])


def test_building_a_scene_does_not_import_trimesh():
    code = ("import os, sys; os.environ['SIMGEN_NO_CACHE'] = '1'\n"
            "import numpy as np\n"
            "import sim.registry as R\n"
            "from sim import assets\n"
            "R.load_scene('yard', 0).world_mesh()\n"
            "ran = 0\n"
            "for name, g in sorted(assets.generators().items()):\n"
            "    try:\n"
            "        g(np.random.default_rng(0)); ran += 1\n"
            "    except (TypeError, ValueError):\n"  # a generator with required parameters
            "        pass\n"
            "print(ran > 25, 'trimesh' in sys.modules, 'scipy.spatial' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["True", "False", "False"], out.stdout + out.stderr
