"""Golden panoramas: every LiDAR preset, cast in fixed scenes and poses, against committed files.

Regenerate after an intended change with ``simgen golden update`` (or ``python -m sim.golden
update``). The comparison tolerances and the diff images are described in :mod:`sim.golden`.
"""
from __future__ import annotations

import numpy as np
import pytest

import sim
from sim import golden
from sim.io import read_png

CASE_NAMES = [c.name for c in golden.CASES]
MAX_GOLDEN_BYTES = 200 * 1024


# -- the case table (no ray caster needed) --------------------------------------------------
def test_case_table():
    assert len(set(CASE_NAMES)) == len(CASE_NAMES)
    covered = {c.sensor for c in golden.CASES}
    assert covered == set(sim.list_lidar_presets()), "every LiDAR preset has a golden"
    for c in golden.CASES:
        spec = golden.case_spec(c)
        assert c.name.startswith(c.sensor + "-")
        if spec.rows == 1:
            assert c.scene in ("office", "primitives"), "2D scanners: indoor scene"
        else:
            assert c.scene in ("town", "primitives")
            assert spec.columns <= 512, "reduced column counts keep goldens small"
            assert abs(abs(spec.azimuth_step_deg) * spec.columns - 360) < 1e-9
        assert spec.noise.enabled is False
        T = c.pose_matrix()
        assert T.shape == (4, 4) and np.isclose(np.linalg.det(T[:3, :3]), 1)
    for sensor in covered:
        scenes = {c.scene for c in golden.CASES if c.sensor == sensor}
        assert "primitives" in scenes and len(scenes) >= 2


def test_primitive_scene():
    s = golden.primitive_scene()
    wm = s.world_mesh()
    assert wm.n_faces > 100
    names = {s.layers[int(i)].name for i in np.unique(wm.face_layer)}
    assert {"ground", "building", "wall", "pole", "car", "tree_trunk", "tree_canopy"} <= names
    assert golden.primitive_scene().world_mesh().vertices.tobytes() == wm.vertices.tobytes()


def _fake(seed=0, shape=(16, 64)):
    rng = np.random.default_rng(seed)
    r = rng.uniform(1, 50, shape).astype(np.float32)
    r[rng.random(shape) < 0.2] = 0
    return {"range": r, "intensity": np.where(r > 0, rng.random(shape), 0).astype(np.float32),
            "label": np.where(r > 0, rng.integers(1, 20, shape), 0).astype(np.uint16),
            "instance": np.where(r > 0, rng.integers(1, 99, shape), 0).astype(np.uint32)}


def test_compare_tolerances(tmp_path):
    g = _fake()
    assert golden.compare(g, _fake(), "x").ok
    n = g["range"].size  # 1024 pixels -> 1 allowed
    new = _fake()
    new["range"] = np.where(new["range"] > 0, new["range"] + 5e-4, 0).astype(np.float32)
    new["intensity"] = np.where(new["range"] > 0, new["intensity"] + 5e-4, 0).astype(np.float32)
    assert golden.compare(g, new, "x").ok, "sub-millimetre differences pass"
    hit = np.flatnonzero(g["range"].ravel() > 0)
    one = _fake()
    one["range"].ravel()[hit[0]] += 1.0
    one["label"].ravel()[hit[1]] += 1
    assert golden.compare(g, one, "x").ok, "one stray pixel is tolerated"
    bad = _fake()
    bad["range"].ravel()[hit[:5]] += 0.01
    bad["label"].ravel()[hit[10:13]] += 1
    bad["range"].ravel()[hit[20]] = 0  # return lost
    c = golden.compare(g, bad, "case-x")
    assert not c.ok and c.counts["range"] == 5 and c.counts["hit"] == 1 and c.counts["label"] == 3
    assert "6 pixels differ in range" in c.message and "3 pixels have a different label" in c.message
    d = golden.write_diff_image(c, g, bad, tmp_path / "_diff" / "case-x.png", 50.0)
    img = read_png(d)
    assert img.ndim == 3 and img.shape[1] == 64 and img.shape[0] >= 3 * 16
    shape_bad = golden.compare(g, _fake(shape=(16, 32)), "y")
    assert not shape_bad.ok and "simgen golden update" in shape_bad.message
    assert n == 1024


def test_npz_deterministic_and_roundtrip(tmp_path):
    arr = _fake()
    arr["meta"] = np.array('{"case": "x"}')
    b1, b2 = golden.npz_bytes(arr), golden.npz_bytes(dict(reversed(list(arr.items()))))
    assert b1 == b2
    p = tmp_path / "x.npz"
    p.write_bytes(b1)
    back = golden.load_golden(p)
    assert back["meta"] == {"case": "x"}
    for k in ("range", "intensity", "label", "instance"):
        np.testing.assert_array_equal(back[k], arr[k])
        assert back[k].dtype == arr[k].dtype


def test_cli_list(capsys):
    assert golden.main(["list"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in CASE_NAMES)


@pytest.mark.parametrize("name", CASE_NAMES)
def test_golden_file_size(name):
    p = golden.golden_path(name)
    if not p.exists():
        pytest.skip(f"{p.name} not generated yet")
    assert p.stat().st_size < MAX_GOLDEN_BYTES


# -- the goldens themselves ----------------------------------------------------------------
@pytest.mark.parametrize("name", CASE_NAMES)
def test_golden(name):
    case = golden.get_case(name)
    reason = golden.unavailable_reason(case)
    if reason:
        pytest.skip(reason)
    result = golden.check_case(case, write_diff=True)
    assert result.ok, result.message


def test_mismatch_reports_diff_and_how_to_regenerate(tmp_path):
    case = golden.get_case("hdl-32e-primitives")
    reason = golden.unavailable_reason(case)
    if reason:
        pytest.skip(reason)
    src = golden.golden_path(case)
    if not src.exists():
        pytest.skip(f"{src.name} not generated yet")
    g = golden.load_golden(src)
    hit = np.flatnonzero(g["range"].ravel() > 0)[::50]
    g["range"].ravel()[hit] += 0.05  # a moved wall
    g["meta"] = np.array(__import__("json").dumps(g["meta"]))
    golden.golden_path(case, tmp_path).write_bytes(golden.npz_bytes(g))
    r = golden.check_case(case, root=tmp_path)
    assert not r.ok and r.counts["range"] == len(hit)
    assert "simgen golden update" in r.message and "python -m sim.golden update hdl-32e-primitives" in r.message
    diff = golden.diff_path(case, tmp_path)
    assert diff.is_file() and str(diff) in r.message
    img = read_png(diff)
    assert img.shape[1] == case.columns and np.any(np.all(img == [255, 0, 0], axis=-1))
    missing = golden.check_case(case, root=tmp_path / "nothing")
    assert not missing.ok and "missing" in missing.message and "simgen golden update" in missing.message
