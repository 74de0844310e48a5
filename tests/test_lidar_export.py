"""LiDAR scan export: round-trips, encodings, meta.json, determinism, atomicity, conventions.

All scans here are synthetic ScanBatch objects built by hand (no ray caster needed).
"""
from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

import sim
from sim.io import (atomic_dir, atomic_save_npy, atomic_save_png, atomic_write_bytes,
                    atomic_write_json, depth_to_png8, intensity_to_png8, pack_semantickitti_label,
                    png8_to_intensity, png8_to_range, read_kitti_bin, read_png, read_scan,
                    read_semantickitti_label, unpack_semantickitti_label, write_scan, write_scans)
from sim.io.atomic import json_bytes, stale_temps
from sim.scan import ScanBatch

DATA_FILES = ["range.npy", "intensity.npy", "label.npy", "instance.npy", "depth.png", "intensity.png",
              "depth_vis.png", "intensity_vis.png", "label_vis.png", "points.bin", "points.label",
              "points_pixel.npy", "meta.json"]


def synthetic_scan(spec=None, n=2, seed=0, hit_frac=0.8, max_instance=500) -> ScanBatch:
    """A geometrically consistent fake scan: points = origin + direction * (range - offset)."""
    spec = spec or sim.lidar_preset("hdl-32e", columns=1024)
    rng = np.random.default_rng(seed)
    H, W = spec.shape
    o, d = spec.ray_pattern()
    r = rng.uniform(spec.min_range, spec.max_range, (n, H, W)).astype(np.float32)
    hit = rng.random((n, H, W)) < hit_frac
    hit[:, 0, 0] = True  # at least one return
    r = np.where(hit, r, 0).astype(np.float32)
    t = np.maximum(r.astype(np.float64) - spec.beam_origin_offset_m, 0)
    pts = (o[None] + d[None] * t[..., None]).astype(np.float32)
    pts[~hit] = 0
    inten = np.where(hit, rng.random((n, H, W)), 0).astype(np.float32)
    label = np.where(hit, rng.integers(1, 28, (n, H, W)), 0).astype(np.uint16)
    inst = np.where(hit, rng.integers(1, max_instance + 1, (n, H, W)), 0).astype(np.uint32)
    normal = np.zeros((n, H, W, 3), np.float32)
    normal[..., 2] = 1
    poses = np.stack([sim.pose_from_xyzyaw(3.0 * k, -1.0, 1.8, 10.0 * k) for k in range(n)])
    return ScanBatch(spec, poses, r, pts, normal, inten, label, inst, hit, seed=seed)


@pytest.fixture(scope="module")
def scan():
    return synthetic_scan()


@pytest.fixture()
def scene():
    from sim.golden import primitive_scene
    return primitive_scene()


# -- 8-bit encodings ------------------------------------------------------------------------
@pytest.mark.parametrize("max_range", [8.0, 100.0, 120.0])
@pytest.mark.parametrize("nr", [0, 255])
def test_depth_png8_roundtrip(max_range, nr):
    rng = np.random.default_rng(1)
    r = np.concatenate([rng.uniform(0, max_range, 100000), [max_range, 1e-6, max_range / 255 * 7.5,
                                                              max_range * 0.999999]]).astype(np.float32)
    v = depth_to_png8(r, max_range, no_return_value=nr)
    assert v.dtype == np.uint8
    assert not np.any(v == nr), "a real return must never get the no-return code"
    back = png8_to_range(v, max_range, no_return_value=nr)
    err = np.abs(back.astype(np.float64) - r)
    assert err.max() <= max_range / 255 + 1e-5
    inner = (r >= max_range / 255) & (r <= max_range * 254 / 255)
    assert err[inner].max() <= max_range / 510 + 1e-5, "round to nearest: error <= half a step"
    assert np.all(np.diff(v[np.argsort(r, kind="stable")].astype(int)) >= 0), "monotonic"
    # no return: range 0, NaN, negative
    none = depth_to_png8(np.array([0.0, np.nan, -1.0, np.inf]), max_range, no_return_value=nr)
    assert none.tolist() == [nr] * 4
    assert png8_to_range(none, max_range, no_return_value=nr).tolist() == [0.0] * 4


def test_depth_png8_matches_reference_convention():
    # thesis 2.6.2 / COLD (Fig. 4.3): black = 0 m, white = 8 m and above, linear
    v = depth_to_png8(np.array([8.0, 9.5, 4.0, 8.0 / 255, 8.0 * 100 / 255, 0.0]), 8.0)
    assert v.tolist() == [255, 255, 128, 1, 100, 0]
    # 'no return = white' variant: no return and >= max range both white; returns stay below
    w = depth_to_png8(np.array([0.0, 8.0, 4.0]), 8.0, no_return_value=255)
    assert w.tolist() == [255, 254, 128]
    hit = np.array([True, False])
    assert depth_to_png8(np.array([3.0, 3.0]), 8.0, hit=hit).tolist() == [96, 0]
    with pytest.raises(ValueError):
        depth_to_png8(np.array([1.0]), 8.0, no_return_value=7)


def test_intensity_png8_roundtrip():
    i = np.random.default_rng(2).random(50000).astype(np.float32)
    i[:3] = [0.0, 1.0, 0.5]
    v = intensity_to_png8(i)
    assert v[:3].tolist() == [0, 255, 128]
    assert np.abs(png8_to_intensity(v) - i).max() <= 1 / 510 + 1e-6
    assert intensity_to_png8(np.array([-1.0, 2.0, np.nan])).tolist() == [0, 255, 0]


def test_semantickitti_packing():
    layer = np.array([0, 1, 27, 65535], np.uint16)
    inst = np.array([0, 5, 65535, 1], np.uint32)
    lab = pack_semantickitti_label(layer, inst)
    assert lab.dtype == np.uint32
    assert lab.tolist() == [0, (5 << 16) | 1, (65535 << 16) | 27, (1 << 16) | 65535]
    l2, i2 = unpack_semantickitti_label(lab)
    assert l2.tolist() == layer.tolist() and i2.tolist() == inst.tolist()
    with pytest.warns(RuntimeWarning, match="65535"):
        wrapped = pack_semantickitti_label(np.array([3]), np.array([65536 + 7]))
    assert unpack_semantickitti_label(wrapped)[1].tolist() == [7]


# -- scan folders ---------------------------------------------------------------------------
def test_write_read_roundtrip(tmp_path, scan, scene):
    out = write_scan(scan, 1, tmp_path / "s1", scene=scene)
    assert sorted(p.name for p in out.iterdir()) == sorted(DATA_FILES)
    d = read_scan(out, vis=True)
    hit = scan.hit[1]
    np.testing.assert_array_equal(d["range"], scan.range[1])
    assert d["range"].dtype == np.float32 and d["intensity"].dtype == np.float32
    assert d["label"].dtype == np.uint16 and d["instance"].dtype == np.uint32
    np.testing.assert_array_equal(d["intensity"], scan.intensity[1])
    np.testing.assert_array_equal(d["label"], scan.label[1])
    np.testing.assert_array_equal(d["instance"], scan.instance[1])
    # 8-bit depth: within max_range / 255 (half a step away from the no-return code)
    mr = scan.spec.max_range
    assert d["depth_png"].dtype == np.uint8 and d["depth_png"].shape == scan.spec.shape
    err = np.abs(d["depth_png_range"].astype(np.float64) - scan.range[1])
    assert err.max() <= mr / 255 + 1e-5
    assert err[scan.range[1] >= mr / 255].max() <= mr / 510 + 1e-5
    assert np.all(d["depth_png"][~hit] == 0) and np.all(d["depth_png"][hit] > 0)
    assert np.abs(png8_to_intensity(d["intensity_png"]) - scan.intensity[1]).max() <= 1 / 510 + 1e-6
    # KITTI .bin: returns only, row-major pixel order, sensor frame
    pts = read_kitti_bin(out / "points.bin")
    assert pts.shape == (int(hit.sum()), 4) and pts.dtype == np.float32
    np.testing.assert_array_equal(pts[:, :3], scan.points[1][hit])
    np.testing.assert_array_equal(pts[:, 3], scan.intensity[1][hit])
    np.testing.assert_array_equal(d["points"], pts)
    pix = d["points_pixel"]
    assert pix.dtype == np.uint32 and np.all(np.diff(pix.astype(np.int64)) > 0)
    np.testing.assert_array_equal(pix, np.flatnonzero(hit.ravel()))
    np.testing.assert_allclose(np.linalg.norm(pts[:, :3], axis=1), scan.range[1].ravel()[pix], rtol=1e-5)
    # SemanticKITTI .label
    layer, inst = read_semantickitti_label(out / "points.label")
    np.testing.assert_array_equal(layer, scan.label[1][hit])
    np.testing.assert_array_equal(inst, scan.instance[1][hit])
    raw = np.fromfile(out / "points.label", "<u4")
    np.testing.assert_array_equal(raw, (scan.instance[1][hit].astype(np.uint64) << 16 | scan.label[1][hit]).astype(np.uint32))
    # vis images: RGB, vertically upscaled, black where there is no return
    H, W = scan.spec.shape
    s = d["meta"]["vis"]["vertical_scale"]
    assert s == max(1, round(W / (8 * H)))
    for k in ("depth_vis", "intensity_vis", "label_vis"):
        assert d[k].shape == (H * s, W, 3) and d[k].dtype == np.uint8
        assert np.all(d[k][::s][~hit] == 0)
    np.testing.assert_array_equal(d["label_vis"][::s], scene.layers.palette()[scan.label[1]])


def test_meta_fields(tmp_path, scan, scene):
    out = write_scan(scan, 0, tmp_path / "s", scene=scene, seed=42, extra_meta={"frame": 7})
    meta = json.loads((out / "meta.json").read_text())
    spec = scan.spec
    assert meta["sensor"] == "hdl-32e" and meta["spec"] == json.loads(json.dumps(spec.to_json()))
    assert sim.LidarSpec.from_json(meta["spec"]) == spec
    np.testing.assert_allclose(meta["world_from_sensor"], scan.poses[0])
    np.testing.assert_allclose(meta["row_elevation_deg"], spec.row_elevation_deg())
    np.testing.assert_allclose(meta["column_azimuth_deg"], spec.column_azimuth_deg())
    assert len(meta["column_azimuth_deg"]) == spec.columns and len(meta["row_elevation_deg"]) == spec.rows
    assert meta["max_range"] == spec.max_range == meta["depth_png"]["max_range_m"]
    assert meta["depth_png"]["no_return_value"] == 0 and meta["depth_png"]["bits"] == 8
    assert meta["seed"] == 42 and meta["simgen_version"] == sim.__version__ and meta["frame"] == 7
    assert meta["layers"] == scene.layers.to_json()
    assert meta["scene"] == {"name": "primitives", "seed": 0}
    assert "row 0 = the highest beam" in meta["panorama_convention"].lower()
    assert "+180" in meta["panorama_convention"] and "clockwise" in meta["panorama_convention"]
    assert meta["points"]["count"] == int(scan.hit[0].sum()) == meta["returns"]
    assert set(meta["files"]) == set(DATA_FILES)
    # without a scene; seed defaults to the scan's
    meta2 = read_scan(write_scan(scan, 0, tmp_path / "t", no_return_value=255))["meta"]
    assert meta2["layers"] is None and meta2["seed"] == scan.seed
    assert meta2["depth_png"]["no_return_value"] == 255
    with pytest.raises(ValueError, match="clash"):
        write_scan(scan, 0, tmp_path / "u", extra_meta={"seed": 1})


def test_deterministic_bytes(tmp_path, scan, scene):
    a = write_scan(scan, 0, tmp_path / "a", scene=scene)
    b = write_scan(synthetic_scan(), 0, tmp_path / "b", scene=scene)  # rebuilt from the same seed
    for name in DATA_FILES:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    before = {n: (a / n).read_bytes() for n in DATA_FILES}
    write_scan(scan, 0, a, scene=scene)  # overwrite in place
    assert {n: (a / n).read_bytes() for n in DATA_FILES} == before


def test_png_has_no_metadata_chunks(tmp_path, scan):
    out = write_scan(scan, 0, tmp_path / "s")
    for name in ("depth.png", "intensity.png", "depth_vis.png", "label_vis.png"):
        data = (out / name).read_bytes()
        for chunk in (b"tIME", b"tEXt", b"zTXt", b"iTXt", b"pHYs"):
            assert chunk not in data, (name, chunk)


def test_vis_options(tmp_path, scan):
    out = write_scan(scan, 0, tmp_path / "s", vis=False, pixel_index=False)
    names = {p.name for p in out.iterdir()}
    assert not any(n.endswith("_vis.png") for n in names) and "points_pixel.npy" not in names
    out = write_scan(scan, 0, tmp_path / "t", vis_scale=3)
    assert read_png(out / "depth_vis.png").shape == (32 * 3, 1024, 3)
    assert read_png(out / "depth.png").shape == (32, 1024), "data PNGs are never upscaled"


def test_2d_scanner_scan(tmp_path):
    s = synthetic_scan(sim.lidar_preset("cold-2d"), n=1)
    out = write_scan(s, 0, tmp_path / "cold")
    d = read_scan(out, vis=True)
    assert d["range"].shape == (1, 361) and d["depth_png"].shape == (1, 361)
    assert d["depth_vis"].shape == (45, 361, 3)
    err = np.abs(d["depth_png_range"] - s.range[0])
    assert err.max() <= 8.0 / 255 + 1e-6


def test_instance_overflow_warns_and_wraps(tmp_path):
    s = synthetic_scan(n=1, max_instance=70000, seed=3)
    with pytest.warns(RuntimeWarning, match="wrap"):
        out = write_scan(s, 0, tmp_path / "s")
    meta = read_scan(out)["meta"]
    assert meta["points"]["instance_overflow"] is True
    _, inst = read_semantickitti_label(out / "points.label")
    np.testing.assert_array_equal(inst, s.instance[0][s.hit[0]] & 0xFFFF)
    np.testing.assert_array_equal(np.load(out / "instance.npy"), s.instance[0])  # full ids kept
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        write_scan(synthetic_scan(n=1), 0, tmp_path / "ok")


def test_write_scans(tmp_path, scan):
    paths = write_scans(scan, tmp_path / "root", progress=False)
    assert [p.name for p in paths] == ["000000", "000001"]
    assert read_scan(paths[1])["meta"]["index"] == 1
    paths = write_scans(scan, tmp_path / "root2", names=["a", "b"])
    assert [p.name for p in paths] == ["a", "b"]
    with pytest.raises(ValueError):
        write_scans(scan, tmp_path / "root3", names=["a"])


# -- panorama convention --------------------------------------------------------------------
@pytest.mark.parametrize("preset", ["hdl-32e", "os1-64"])
def test_panorama_convention(tmp_path, preset):
    """Row 0 = highest beam; column 0 = behind (+-180 deg), W/4 left, W/2 forward, 3W/4 right."""
    spec = sim.lidar_preset(preset, columns=1024)
    s = synthetic_scan(spec, n=1, hit_frac=1.0)
    d = read_scan(write_scan(s, 0, tmp_path / "s"))
    H, W = spec.shape
    p = d["points"][:, :3].reshape(H, W, 3).astype(np.float64)
    az = np.degrees(np.arctan2(p[..., 1], p[..., 0]))
    el = np.degrees(np.arcsin(p[..., 2] / np.linalg.norm(p, axis=-1)))
    tol = 6.0 if preset.startswith("os1") else 0.5  # Ouster beams have per-beam azimuth offsets and an origin offset
    wrap = lambda a: (a + 180.0) % 360.0 - 180.0  # noqa: E731
    for col, want in [(0, 180.0), (W // 4, 90.0), (W // 2, 0.0), (3 * W // 4, -90.0)]:
        assert np.all(np.abs(wrap(az[:, col] - want)) < tol), (col, az[:, col])
    # azimuth decreases with column (clockwise seen from above)
    col_az = np.degrees(np.arctan2(np.sin(np.radians(az)).mean(0), np.cos(np.radians(az)).mean(0)))
    assert np.all(wrap(np.diff(col_az)) < 0)
    # meta's nominal per-column azimuth agrees
    assert np.all(np.abs(wrap(np.asarray(d["meta"]["column_azimuth_deg"]) - col_az)) < tol)
    # rows in descending elevation, row 0 the highest
    row_el = np.median(el, axis=1)
    assert np.all(np.diff(row_el) < 0) and row_el.argmax() == 0
    np.testing.assert_allclose(row_el, d["meta"]["row_elevation_deg"], atol=0.5 if preset == "hdl-32e" else 2.0)


# -- atomic writes --------------------------------------------------------------------------
def test_atomic_dir_interrupted_leaves_nothing(tmp_path):
    target = tmp_path / "scan"
    with pytest.raises(RuntimeError):
        with atomic_dir(target) as tmp:
            (tmp / "range.npy").write_bytes(b"half")
            raise RuntimeError("killed mid-export")
    assert not target.exists()
    assert list(tmp_path.iterdir()) == [], "no temp folder left behind"


def test_atomic_dir_failed_overwrite_keeps_old(tmp_path):
    target = tmp_path / "scan"
    with atomic_dir(target) as tmp:
        (tmp / "a.txt").write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_dir(target) as tmp:
            (tmp / "a.txt").write_text("new, half")
            raise KeyboardInterrupt
    assert (target / "a.txt").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scan"]
    with atomic_dir(target) as tmp:
        (tmp / "b.txt").write_text("new")
    assert sorted(p.name for p in target.iterdir()) == ["b.txt"], "the old folder is replaced, not merged"
    with pytest.raises(FileExistsError):
        with atomic_dir(target, overwrite=False):
            pass
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scan"]


def test_atomic_dir_cleans_stale_temp(tmp_path):
    target = tmp_path / "000003"
    stale = tmp_path / "000003.tmp-deadbeef"  # what a killed process leaves
    stale.mkdir()
    (stale / "range.npy").write_bytes(b"partial")
    old = tmp_path / "000003.old-cafe0000"
    old.mkdir()
    other = tmp_path / "000004.tmp-deadbeef"  # another scan's temp: untouched
    other.mkdir()
    assert stale_temps(target) == [stale, old]
    with atomic_dir(target, fsync=True) as tmp:
        (tmp / "x").write_bytes(b"1")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["000003", "000004.tmp-deadbeef"]


def test_write_scan_interrupted(tmp_path, scan, monkeypatch):
    target = tmp_path / "000000"
    write_scan(scan, 0, target)
    good = {p.name: p.read_bytes() for p in target.iterdir()}
    calls = {"n": 0}
    real = Path.write_bytes

    def flaky(self, data):
        calls["n"] += 1
        if calls["n"] == 5:
            raise OSError("disk full")
        return real(self, data)

    monkeypatch.setattr(Path, "write_bytes", flaky)
    with pytest.raises(OSError, match="disk full"):
        write_scan(scan, 1, target)
    monkeypatch.undo()
    assert {p.name: p.read_bytes() for p in target.iterdir()} == good, "old scan intact, no mix"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["000000"]
    with pytest.raises(OSError):
        monkeypatch.setattr(Path, "write_bytes", lambda self, data: (_ for _ in ()).throw(OSError("x")))
        write_scan(scan, 0, tmp_path / "new")
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["000000"], "interrupted new export leaves nothing"


def test_atomic_file_writers(tmp_path):
    a = np.arange(12, dtype=np.float32).reshape(3, 4)
    atomic_save_npy(tmp_path / "a.npy", a)
    np.testing.assert_array_equal(np.load(tmp_path / "a.npy"), a)
    # JSON: sorted keys, fixed float formatting, byte-identical
    obj = {"b": 1.0, "a": [np.float32(0.1), np.int64(3), -0.0, 1e-7], "c": {"z": None, "y": True}}
    atomic_write_json(tmp_path / "m.json", obj, fsync=True)
    text = (tmp_path / "m.json").read_text()
    assert text == '{\n  "a": [0.1, 3, 0.0, 1e-07],\n  "b": 1.0,\n  "c": {\n    "y": true,\n    "z": null\n  }\n}\n'
    assert json.loads(text)["a"][0] == 0.1
    assert json_bytes(obj) == (tmp_path / "m.json").read_bytes()
    with pytest.raises(ValueError):
        json_bytes({"x": math.nan})
    # PNG modes: L, I;16, RGB
    rng = np.random.default_rng(0)
    imgs = {"l.png": rng.integers(0, 256, (5, 7), dtype=np.uint8),
            "i16.png": rng.integers(0, 65536, (5, 7), dtype=np.uint16),
            "rgb.png": rng.integers(0, 256, (5, 7, 3), dtype=np.uint8)}
    for name, img in imgs.items():
        atomic_save_png(tmp_path / name, img)
        back = read_png(tmp_path / name)
        assert back.dtype == img.dtype and back.shape == img.shape
        np.testing.assert_array_equal(back, img)
        first = (tmp_path / name).read_bytes()
        atomic_save_png(tmp_path / name, img)
        assert (tmp_path / name).read_bytes() == first
    from PIL import Image
    with Image.open(tmp_path / "i16.png") as im:
        assert im.mode.startswith("I;16") or im.mode == "I"
    with pytest.raises(TypeError):
        atomic_save_png(tmp_path / "bad.png", np.zeros((2, 2), np.float32))
    # a failing write keeps the old file and leaves no temp file
    atomic_write_bytes(tmp_path / "f.bin", b"old")
    with pytest.raises(TypeError):
        atomic_write_bytes(tmp_path / "f.bin", "not bytes")  # type: ignore[arg-type]
    assert (tmp_path / "f.bin").read_bytes() == b"old"
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name]
