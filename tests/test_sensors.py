"""LiDAR presets and specs: numbers match their sources, ray patterns follow the conventions."""
import json

import numpy as np
import pytest

from sim.errors import ConfigError
from sim.sensors import LidarSpec, NoiseModel, lidar_preset, list_lidar_presets, load_lidar_yaml


def test_all_presets_valid_and_conventional():
    for name in list_lidar_presets():
        spec = lidar_preset(name)
        o, d = spec.ray_pattern()
        assert o.shape == d.shape == (spec.rows, spec.columns, 3)
        assert np.allclose(np.linalg.norm(d, axis=-1), 1)
        el = np.degrees(np.arcsin(d[..., 2])).mean(axis=1)
        assert np.all(np.diff(el) < 0), f"{name}: row 0 must be the highest beam"
        az = spec.column_azimuth_deg()
        assert az.shape == (spec.columns,)
        assert spec.source


def test_360_panorama_convention():
    spec = lidar_preset("hdl-32e", columns=1800)
    o, d = spec.ray_pattern()
    r = spec.rows // 2
    W = spec.columns
    # column 0 looks behind (-x), W/4 left (+y), W/2 forward (+x), 3W/4 right (-y)
    assert d[r, 0, 0] < -0.9
    assert d[r, W // 4, 1] > 0.9
    assert d[r, W // 2, 0] > 0.9
    assert d[r, 3 * W // 4, 1] < -0.9
    assert np.isclose(spec.column_azimuth_deg()[W // 2], 0.0)


def test_hdl32e_angles():
    spec = lidar_preset("hdl-32e")
    el = np.array(spec.elevation_deg)
    assert el[0] == pytest.approx(10.67) and el[-1] == pytest.approx(-30.67)
    assert np.allclose(np.diff(el), -4 / 3, atol=0.011)
    assert (spec.min_range, spec.max_range) == (0.4, 100.0)
    assert lidar_preset("hdl-32e", columns=2048).columns == 2048


def test_presets_match_shared_metadata(shared_dir):
    m = json.loads((shared_dir / "sensors" / "ouster_os1-128_fw2.3.0.json").read_text())
    spec = lidar_preset("os1-128", columns=2048)
    assert spec.rows == 128 and spec.columns == 2048
    assert np.allclose(spec.elevation_deg, m["beam_altitude_angles"])
    assert np.allclose(spec.azimuth_offset_deg, -np.array(m["beam_azimuth_angles"]))
    assert spec.beam_origin_offset_m == pytest.approx(m["lidar_origin_to_beam_origin_mm"] / 1000)
    m64 = json.loads((shared_dir / "sensors" / "ouster_os1-64_fw2.1.2.json").read_text())
    s64 = lidar_preset("os1-64")
    assert np.allclose(s64.elevation_deg, m64["beam_intrinsics"]["beam_altitude_angles"])
    p = json.loads((shared_dir / "sensors" / "sensor_presets.json").read_text())
    assert np.allclose(sorted(p["HDL-32E"]["vert_deg_laser_order"], reverse=True), lidar_preset("hdl-32e").elevation_deg)


def ouster_reference_xyz(meta: dict, W: int, r: float) -> np.ndarray:
    """Ouster's documented lidar-frame -> sensor-frame formula (Software User Manual), for range r (m)."""
    alt = np.radians(np.array(meta["beam_altitude_angles"]))[:, None]
    az = np.radians(np.array(meta["beam_azimuth_angles"]))[:, None]
    n = meta["lidar_origin_to_beam_origin_mm"] / 1000.0
    j = np.arange(W)[None, :]
    theta_enc = 2 * np.pi * (1 - j / W)
    theta = theta_enc - az
    x = (r - n) * np.cos(theta) * np.cos(alt) + n * np.cos(theta_enc)
    y = (r - n) * np.sin(theta) * np.cos(alt) + n * np.sin(theta_enc)
    z = (r - n) * np.sin(alt) + 0 * theta
    T = np.array(meta["lidar_to_sensor_transform"], float).reshape(4, 4)
    T[:3, 3] /= 1000.0
    p = np.stack([x, y, z], -1)
    return p @ T[:3, :3].T + T[:3, 3]


def destagger(raw: np.ndarray, shifts) -> np.ndarray:
    """Ouster's destagger: row i of the raw (staggered) image rolled right by shift[i] columns."""
    return np.stack([np.roll(raw[i], s, axis=0) for i, s in enumerate(shifts)])


@pytest.mark.parametrize("W", [512, 1024, 2048])
def test_ouster_pattern_is_destaggered_ouster_formula(shared_dir, W):
    m = json.loads((shared_dir / "sensors" / "ouster_os1-128_fw2.3.0.json").read_text())
    spec = lidar_preset("os1-128", columns=W)
    shifts = [round(v * W / 1024) for v in m["data_format"]["pixel_shift_by_row"]]
    assert list(spec.column_shift) == shifts
    o, d = spec.ray_pattern()
    r = 10.0
    n = spec.beam_origin_offset_m
    ours = o + (r - n) * d
    assert np.allclose(ours, destagger(ouster_reference_xyz(m, W, r), shifts), atol=1e-9)
    # destaggered: every pixel of a column looks at (nearly) the same azimuth
    az = np.degrees(np.arctan2(d[..., 1], d[..., 0]))
    spread = np.abs((az - az[:1] + 180) % 360 - 180).max()
    assert spread < 360 / W


def test_os1_64_shifts_from_metadata(shared_dir):
    m = json.loads((shared_dir / "sensors" / "ouster_os1-64_fw2.1.2.json").read_text())
    assert list(lidar_preset("os1-64").column_shift) == m["lidar_data_format"]["pixel_shift_by_row"]


def test_sick_and_cold_patterns():
    s = lidar_preset("sick-lms1xx", resolution_deg=0.25)
    assert s.columns == 1081 and s.rows == 1
    az = s.column_azimuth_deg()
    assert az[0] == pytest.approx(135) and az[-1] == pytest.approx(-135)
    s = lidar_preset("sick-lms2xx", resolution_deg=1.0, max_range=8.0)
    assert s.columns == 181 and s.max_range == 8.0
    c = lidar_preset("cold-2d")
    assert c.columns == 361 and c.max_range == 8.0


@pytest.mark.parametrize("changes, field", [
    (dict(min_range=5.0, max_range=5.0), "max_range"),
    (dict(min_range=10.0, max_range=5.0), "max_range"),
    (dict(elevation_deg=()), "elevation_deg"),
    (dict(elevation_deg=(1.0, float("nan"))), "elevation_deg"),
    (dict(elevation_deg=(1.0, 2.0)), "elevation_deg"),
    (dict(columns=0), "columns"),
    (dict(rate_hz=-1.0), "rate_hz"),
    (dict(noise=NoiseModel(range_sigma_m=-1)), "noise.range_sigma_m"),
    (dict(noise=NoiseModel(dropout_base=2)), "noise.dropout_base"),
])
def test_impossible_specs_rejected(changes, field):
    base = lidar_preset("hdl-32e")
    with pytest.raises(ConfigError, match=f"<config>: {field}: "):
        base.with_(**changes)


def test_bad_preset_options():
    with pytest.raises(ConfigError, match="columns"):
        lidar_preset("os1-128", columns=777)
    with pytest.raises(ConfigError, match="expected a LiDAR preset"):
        lidar_preset("vlp-99")


def test_custom_yaml(tmp_path):
    p = tmp_path / "mine.yaml"
    p.write_text("name: mine\nbeams: {min_deg: -15, max_deg: 15, count: 16}\n"
                 "azimuth: {fov_deg: 360, resolution_deg: 0.5}\nmin_range: 0.5\nmax_range: 80\n"
                 "noise: {range_sigma_m: 0.02}\n")
    s = load_lidar_yaml(p)
    assert s.shape == (16, 720) and s.elevation_deg[0] == 15 and s.noise.range_sigma_m == 0.02
    p.write_text("name: mine\nelevation_deg: [-2, 5, 1]\ncolumns: 100\nmin_range: 0.5\nmax_range: 80\n")
    assert load_lidar_yaml(p).elevation_deg == (5.0, 1.0, -2.0)
    p.write_text("name: bad\nelevation_deg: [1, .nan]\ncolumns: 100\nmin_range: 0.5\nmax_range: 80\n")
    with pytest.raises(ConfigError, match=r"mine.yaml: elevation_deg\[1\]: expected a finite elevation .*, got \.nan"):
        load_lidar_yaml(p)
    p.write_text("name: bad\nelevation_deg: [1]\ncolumns: 100\nmin_range: 90\nmax_range: 80\n")
    with pytest.raises(ConfigError, match="max_range"):
        load_lidar_yaml(p)


def test_spec_json_roundtrip():
    s = lidar_preset("os1-64", noise=True)
    assert LidarSpec.from_json(json.loads(json.dumps(s.to_json()))) == s


def test_ray_pattern_is_cached_by_its_geometry_and_read_only():
    """A per-frame noise draw (dr-town's lidar_noise) makes a new spec every frame: the writers,
    the 3D-box labeler and the casters reuse one pattern, equal to the uncached formula; specs
    whose rays differ get their own."""
    from dataclasses import replace

    from sim.labelers import boxes3d

    base = lidar_preset("os1-64", columns=512)
    specs = [replace(base, noise=replace(base.noise, range_sigma_m=0.01 * k)) for k in range(40)]
    o0, d0 = specs[0].ray_pattern()
    ref_o, ref_d = specs[0]._ray_pattern()
    np.testing.assert_array_equal(o0, ref_o)
    np.testing.assert_array_equal(d0, ref_d)
    assert not o0.flags.writeable and not d0.flags.writeable
    for s in specs[1:]:
        o, d = s.ray_pattern()
        assert o is o0 and d is d0
    np.testing.assert_array_equal(specs[5].column_azimuth_deg(), base.column_azimuth_deg())
    tilted = replace(base, elevation_deg=tuple(e + 1.0 for e in base.elevation_deg))
    assert not np.array_equal(tilted.ray_pattern()[1], d0)
    np.testing.assert_array_equal(tilted.ray_pattern()[1], tilted._ray_pattern()[1])
    pats = {id(boxes3d._ray_pattern(s)) for s in specs}  # one labeler pattern, not one per frame
    assert len(pats) == 1 and len(boxes3d._RAYS) <= 8
