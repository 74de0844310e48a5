"""The calibrated OS1 noise model (issue 18 A9) and the intensity-dependent dropout of the LiDAR
noise randomizer (issue 15): estimator, near-ground return rate, detection term, randomizer."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import sim
from sim.procedural import primitives as prim
from sim.scene import Instance, Material, Part, Prefab, Scene
from sim.sensors.noise_stats import binned, panorama_from_real, plane_residuals, robust_sigma
from sim.sensors.presets import LIDAR_PRESETS
from sim.sensors.spec import LidarSpec, NoiseModel

from _scenes import plane_scene  # a square ground plane (shared with tests/test_raycast.py)

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "ouster"
# measured by tests/benchmarks/noise_calibration.py on the three real OS1-128 frames (front 270
# deg, beams <= -6 deg): 0.994; the [ASSUMED] preset gave 0.683 in the comparable scene
REAL_NEAR_GROUND_RATE = 0.994


def _spec(el, columns=256, **kw) -> LidarSpec:
    return LidarSpec(name="t", elevation_deg=tuple(el), columns=columns, azimuth_start_deg=180.0,
                     azimuth_step_deg=-360.0 / columns, min_range=0.3, max_range=120.0, **kw).validate()


def _caster(scene):
    from sim.backends import get_raycaster

    return get_raycaster(scene, "embree")


def test_plane_fit_estimator_recovers_injected_sigma():
    """A wall 10 m ahead and a known Gaussian range noise added along the beams by numpy: the
    estimator's robust sigma is the injected one (the plane fit inflates it by ~sqrt(1 + 1/24))."""
    spec = _spec(np.linspace(10.0, -10.0, 48), columns=1024)
    o, d = spec.ray_pattern()
    # a vertical plane x = 10 m, seen only by rays pointing forward
    t = np.where(d[..., 0] > 0.3, (10.0 - o[..., 0]) / np.maximum(d[..., 0], 1e-9), 0.0)
    valid = t > 0
    rng = np.random.default_rng(3)
    for sigma in (0.01, 0.03):
        tn = t + rng.normal(0.0, sigma, t.shape)
        pts = np.where(valid[..., None], o + tn[..., None] * d, 0.0)
        pr = plane_residuals(pts, valid, o, d)
        assert pr.ok.sum() > 5000
        est = robust_sigma(pr.residual[pr.ok])
        assert abs(est / sigma - 1.0) < 0.06, (sigma, est)
        # incidence: the angle to the plane normal (1, 0, 0), from the geometry
        inc_true = np.degrees(np.arccos(np.abs(d[..., 0])))
        assert np.median(np.abs(pr.incidence_deg[pr.ok] - inc_true[pr.ok])) < 150 * sigma  # deg; noisier, wider
    # binned() agrees with the direct statistic per bin
    s, c = binned(pr.residual[pr.ok], pr.range_m[pr.ok], [0, 10.5, 20])
    m = pr.ok & (pr.range_m < 10.5)
    assert c[0] == m.sum() and s[0] == pytest.approx(robust_sigma(pr.residual[m]))


def test_calibrated_preset_near_ground_return_rate():
    """On flat dark ground (asphalt-like 0.2 reflectivity) seen from 2 m, the beams at or below -6
    deg kept ~68 % of their returns with the [ASSUMED] preset; the calibrated one keeps within
    2 points of the real frames' 0.994 (the real frames' own number: REAL_NEAR_GROUND_RATE)."""
    spec = sim.lidar_preset("os1-128", columns=512, noise=True)
    assert "[ASSUMED]" not in LIDAR_PRESETS["os1-128"].source.split("noise")[-1]
    rc = _caster(plane_scene(reflectivity=0.2, size=120.0))
    P = np.eye(4)
    P[2, 3] = 2.0
    ng = spec.row_elevation_deg() <= -6.0
    clean = rc.cast(spec.with_(noise=NoiseModel()), P)
    assert clean.hit[0][ng].all()
    new = rc.cast(spec, P, seed=1).hit[0][ng].mean()
    old = rc.cast(spec.with_(noise=NoiseModel(range_sigma_m=0.03, dropout_base=0.002, dropout_range=0.08,
                                              dropout_low_intensity=0.4)), P, seed=1).hit[0][ng].mean()
    assert old < 0.75
    assert abs(new - REAL_NEAR_GROUND_RATE) < 0.02, new
    for name in ("os1-64", "os1-128"):
        assert LIDAR_PRESETS[name].realistic_noise.detection_range_m > 0


def test_detection_term_matches_formula():
    """The kernel's detection-threshold dropout equals 1 / (1 + (I D^2 / r^2)^k) per beam, and the
    range sigma grows with range as sqrt(s0^2 + (a r)^2) (normal incidence: no footprint term)."""
    el = tuple(np.linspace(-3.0, -60.0, 24))
    spec = _spec(el, columns=2048, attenuation_per_m=0.0)
    rc = _caster(plane_scene(reflectivity=0.3, size=200.0))
    P = np.eye(4)
    P[2, 3] = 2.0
    clean = rc.cast(spec, P)
    nm = NoiseModel(detection_range_m=60.0, detection_steepness=3.0)
    sc = rc.cast(spec.with_(noise=nm), P, seed=7)
    r, inten = clean.range[0].astype(float), clean.intensity[0].astype(float)
    p_keep = 1.0 - 1.0 / (1.0 + (inten * 60.0 ** 2 / r ** 2) ** 3.0)
    got, want = sc.hit[0].mean(axis=1), np.where(clean.hit[0], p_keep, 0).mean(axis=1)
    n = spec.columns
    assert np.all(np.abs(got - want) <= 4 * np.sqrt(want * (1 - want) / n) + 2e-3)
    assert want.min() < 0.2 and want.max() > 0.99  # the test spans the threshold
    # range sigma growth, on a wall met at normal incidence
    wall = Scene("wall")
    wall.add_material(Material("m", reflectivity=0.9))
    wall.add_prefab(Prefab("w", [Part("main", prim.box_between((30.0, -60.0, -30.0), (31.0, 60.0, 30.0)))], layer="wall",
                           material="m"))
    wall.add_instance(Instance("w"))
    spec0 = _spec((0.5, 0.0, -0.5), columns=4096, attenuation_per_m=0.0)
    rcw = _caster(wall)
    a = rcw.cast(spec0, np.eye(4))
    b = rcw.cast(spec0.with_(noise=NoiseModel(range_sigma_m=0.005, range_sigma_per_m=0.002)), np.eye(4), seed=2)
    m = a.hit[0] & b.hit[0] & (np.abs(spec0.column_azimuth_deg()) < 5)[None, :]
    assert m.sum() > 200
    res = (b.range[0] - a.range[0])[m]
    assert np.std(res) == pytest.approx(np.hypot(0.005, 0.002 * 30.0), rel=0.12)


def test_noise_json_roundtrip_and_old_bytes():
    nm = NoiseModel(range_sigma_m=0.01, detection_range_m=200.0, detection_steepness=2.5)
    spec = sim.lidar_preset("os1-64", columns=512).with_(noise=nm)
    assert LidarSpec.from_json(spec.to_json()) == spec
    assert set(NoiseModel(range_sigma_m=0.02).to_json()) == {"range_sigma_m", "dropout_base", "dropout_range",
                                                           "dropout_low_intensity"}
    from sim.errors import ConfigError

    with pytest.raises(ConfigError, match="detection_steepness"):
        NoiseModel(detection_range_m=100.0, detection_steepness=0.0).validate()
    with pytest.raises(ConfigError, match="range_sigma_per_m"):
        NoiseModel(range_sigma_per_m=-1.0).validate()


def test_randomizer_intensity_dependent_dropout():
    """lidar_noise's ``dropout_low_intensity`` drops more returns of a dark plane than of a bright
    one (the spec itself noise-free), is recorded with the draws and leaves the other
    parameters' values and the scan hook's stream unchanged."""
    import sim.randomize.randomizers  # noqa: F401  (registers them)
    from sim.randomize.base import RANDOMIZERS, stream

    cls = RANDOMIZERS["lidar_noise"]
    r_on = cls({"dropout_low_intensity": {"uniform": [0.5, 0.9]}, "intensity_gain": 1.0, "range_sigma_m": 0.0,
                "dropout": 0.0, "dropout_range": 0.0})
    vals = r_on.draw(stream(5, "lidar_noise", 3))
    assert 0.5 <= vals["dropout_low_intensity"] <= 0.9
    r_off = cls({"intensity_gain": 1.0, "range_sigma_m": 0.0, "dropout": 0.0, "dropout_range": 0.0})
    g1, g2 = stream(5, "lidar_noise", 3), stream(5, "lidar_noise", 3)
    v_on, v_off = r_on.draw(g1), r_off.draw(g2)
    assert {k: v for k, v in v_on.items() if k != "dropout_low_intensity"} == \
        {k: v for k, v in v_off.items() if k != "dropout_low_intensity"}
    assert g1.random() == g2.random()  # the scan hook's draws do not move
    spec = _spec(np.linspace(-10.0, -40.0, 16), columns=512)
    P = np.eye(4)
    P[2, 3] = 2.0
    drop = {}
    for refl in (0.1, 0.9):
        rc = _caster(plane_scene(reflectivity=refl, size=120.0))
        clean = rc.cast(spec, P)
        noisy = rc.cast(r_on.lidar_spec(spec, v_on, None, {}), P, seed=1)
        drop[refl] = 1.0 - noisy.hit[0][clean.hit[0]].mean()
        off = rc.cast(r_off.lidar_spec(spec, v_off, None, {}), P, seed=1)
        assert np.array_equal(off.hit, clean.hit)  # without it: nothing drops
    assert drop[0.1] > drop[0.9] + 0.3, drop
    with pytest.raises(sim.errors.ConfigError, match="dropout_low_intensity"):
        cls({"dropout_low_intensity": {"uniform": [0.0, 1.5]}})


@pytest.mark.skipif(not (REAL / "OS-1-128_v2.3.0_1024x10_lb_n3.pcap").is_file(),
                    reason="../shared/realdata/ouster (the real OS1-128 frames) is absent")
def test_real_frames_near_ground_rate_and_noise():
    """The real frames' statistics the calibration rests on: near-ground return rate and the
    wall range noise at 8-12 m (the largest bin), re-measured from the pcap."""
    import warnings

    from sim.io.real import read_ouster

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        seq = read_ouster(REAL / "OS-1-128_v2.3.0_1024x10_lb_n3.pcap", REAL / "OS-1-128_v2.3.0_1024x10.json")
    f = seq[0]
    spec = seq.spec
    v, p, _ = panorama_from_real(f)
    assert v.sum() == f.meta["valid_returns"]
    front = (np.abs(spec.column_azimuth_deg()) <= 135.0)[None, :] & (spec.row_elevation_deg() <= -6.0)[:, None]
    assert abs((v & front).sum() / front.sum() - REAL_NEAR_GROUND_RATE) < 0.01
    o, d = spec.ray_pattern()
    pr = plane_residuals(p, v, o, d)
    m = pr.ok & (pr.incidence_deg < 45) & (pr.range_m >= 8) & (pr.range_m < 12)
    assert 0.008 < robust_sigma(pr.residual[m]) < 0.02


def test_rig_noise_mapping_and_pinned_standin_target():
    """A rig's ``noise:`` may be an explicit NoiseModel mapping; the place-recognition demo's
    stand-in real rig pins the model its recorded results (issues 9, 15) were measured with,
    so the preset's calibration does not move that target."""
    from pathlib import Path

    from sim.capture.rig import load_rig, rig_from_dict
    from sim.sensors.presets import lidar_preset
    from sim.sensors.spec import NoiseModel

    r = rig_from_dict({"sensors": [{"name": "lidar", "preset": "os1-64", "noise": {"range_sigma_m": 0.05}}]})
    assert r.sensors[0].spec.noise == NoiseModel(range_sigma_m=0.05)
    standin = load_rig(Path(__file__).resolve().parents[1] / "scenes" / "rigs" / "os1-64-standin-real.yaml")
    assert standin.sensors[0].spec.noise == NoiseModel(range_sigma_m=0.03, dropout_base=0.002, dropout_range=0.08,
                                                       dropout_low_intensity=0.4)
    assert standin.sensors[0].spec.noise != lidar_preset("os1-64", noise=True).noise
