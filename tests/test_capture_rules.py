"""Random poses under capture rules: every accepted pose satisfies every rule, checked by
independent computations (brute-force vertical line / triangle intersection for the height,
trimesh's exact point-triangle distance for the clearance, brute-force Moller-Trumbore ray
casting for the view filters, shapely for the polygon)."""
import argparse

import numpy as np
import pytest
import trimesh

from sim.errors import ConfigError
from sim.procedural.primitives import box_mesh
from sim.scene import Instance, MeshData, Part, Prefab, Scene
from sim.transforms import pose_matrix, rpy_from_matrix


def make_scene(seed: int = 0) -> Scene:
    """60 x 60 m: ground (two layers, one a raised 1 m terrace), buildings, trees, cars and a
    floating non-ground slab (roof layer) over the ground."""
    sc = Scene("rules-test", seed)
    sc.add_prefab(Prefab("ground", [Part("main", box_mesh((60, 60, 0.2), (0, 0, -0.1)))], layer="ground"))
    sc.add_prefab(Prefab("terrace", [Part("main", box_mesh((14, 14, 1.0), (0, 0, 0.5)))], layer="sidewalk"))
    sc.add_prefab(Prefab("slab", [Part("main", box_mesh((8, 8, 0.3), (0, 0, 0)))], layer="roof"))
    sc.add_prefab(Prefab("bld", [Part("main", box_mesh((6, 6, 8), (0, 0, 4)))], layer="building"))
    sc.add_prefab(Prefab("car", [Part("main", box_mesh((4, 2, 1.5), (0, 0, 0.75)))], layer="car"))
    trunk = trimesh.creation.cylinder(radius=0.25, height=3, sections=10)
    trunk.apply_translation([0, 0, 1.5])
    canopy = trimesh.creation.icosphere(subdivisions=1, radius=1.8)
    canopy.apply_translation([0, 0, 4.2])
    sc.add_prefab(Prefab("tree", [Part("trunk", MeshData(trunk.vertices, trunk.faces), layer="tree_trunk"),
                                  Part("canopy", MeshData(canopy.vertices, canopy.faces), layer="tree_canopy")]))
    sc.add_instance(Instance("ground"))
    sc.add_instance(Instance("terrace", pose_matrix((15, 15, 0))))
    sc.add_instance(Instance("slab", pose_matrix((-15, 15, 2.5))))
    rng = np.random.default_rng(seed)
    for _ in range(6):
        sc.add_instance(Instance("bld", pose_matrix((rng.uniform(-25, 25), rng.uniform(-25, 0), 0), (0, 0, rng.uniform(0, 90)))))
    for _ in range(8):
        sc.add_instance(Instance("tree", pose_matrix((rng.uniform(-25, 25), rng.uniform(-25, 25), 0))))
    for _ in range(5):
        sc.add_instance(Instance("car", pose_matrix((rng.uniform(-25, 25), rng.uniform(-25, 25), 0), (0, 0, rng.uniform(0, 180)))))
    return sc


RULES = {
    "region": {"x": [-28, 28], "y": [-28, 28]},
    "height_min": 0.5, "height_max": 4.0, "clearance_min": 1.0,
    "roll_deg": [-5, 5], "pitch_deg": [-15, 20], "yaw_deg": [-90, 90],
    "max_sky_fraction": 0.6, "max_layer_fraction": 0.9, "min_distinct_layers": 3,
    "target_layers": ["tree"], "min_target_fraction": 0.02,
    "view": {"width": 32, "height": 24, "fovy_deg": 60},
}


# -- independent reference computations -----------------------------------------------------------
def brute_ground_height(scene: Scene, p: np.ndarray) -> float:
    """Height of p above the highest ground-layer surface directly below it (inf if none)."""
    wm = scene.world_mesh()
    gid = [scene.layers.id_of(n) for n in scene.ground_layers if n in scene.layers]
    tri = wm.vertices.astype(np.float64)[wm.faces[np.isin(wm.face_layer, gid)]]
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    # barycentric coordinates of (x, y) in each triangle's xy projection
    v0, v1 = b[:, :2] - a[:, :2], c[:, :2] - a[:, :2]
    v2 = p[:2] - a[:, :2]
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    ok = np.abs(den) > 1e-12  # vertical triangles have no xy area
    den = np.where(ok, den, 1.0)
    u = np.where(ok, (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den, -1.0)
    v = np.where(ok, (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den, -1.0)
    inside = ok & (u >= -1e-9) & (v >= -1e-9) & (u + v <= 1 + 1e-9)
    z = a[:, 2] + u * (b[:, 2] - a[:, 2]) + v * (c[:, 2] - a[:, 2])
    below = inside & (z <= p[2] + 1e-9)
    return float(p[2] - z[below].max()) if below.any() else float("inf")


def brute_clearance(scene: Scene, p: np.ndarray) -> float:
    tri = scene.world_mesh().triangles()
    q = trimesh.triangles.closest_point(tri, np.repeat(p[None], len(tri), axis=0))
    return float(np.linalg.norm(q - p, axis=1).min())


def brute_labels(scene: Scene, origin: np.ndarray, dirs: np.ndarray, max_t: float = 1000.0) -> np.ndarray:
    """Layer of the closest triangle hit by each ray (Moller-Trumbore over all triangles), 0 = none."""
    wm = scene.world_mesh()
    tri = wm.triangles()
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    out = np.zeros(len(dirs), np.uint16)
    for k, d in enumerate(dirs):
        pv = np.cross(d, e2)
        det = (e1 * pv).sum(1)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        tv = origin - tri[:, 0]
        u = (tv * pv).sum(1) * inv
        qv = np.cross(tv, e1)
        v = (qv @ d) * inv
        t = (qv * e2).sum(1) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-6) & (t <= max_t)
        if hit.any():
            out[k] = wm.face_layer[np.flatnonzero(hit)[np.argmin(t[hit])]]
    return out


def view_dirs(pose: np.ndarray, width: int, height: int, fovy_deg: float) -> np.ndarray:
    """World ray directions through the pixel centres of a pinhole camera (x forward, z up)."""
    from sim.sensors.camera import CameraSpec

    d = CameraSpec("v", width, height, fovy_deg=fovy_deg).ray_directions().reshape(-1, 3)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d @ pose[:3, :3].T


@pytest.fixture(scope="module")
def scene():
    return make_scene(0)


@pytest.fixture(scope="module")
def sampled(scene):
    from sim.capture.rules import CaptureRules, PoseSampler

    rules = CaptureRules.from_dict(RULES, "test-rules")
    s = PoseSampler(scene, rules, backend="embree")
    poses, stats = s.sample_many(12, seed=7)
    return rules, s, poses, stats


def test_every_sampled_pose_satisfies_every_rule(scene, sampled):
    rules, sampler, poses, stats = sampled
    tree_ids = [l.id for l in scene.layers if l.group == "tree"]
    for T in poses:
        p = T[:3, 3]
        assert -28 <= p[0] <= 28 and -28 <= p[1] <= 28
        h = brute_ground_height(scene, p)
        assert rules.height_min - 1e-3 <= h <= rules.height_max + 1e-3, h
        assert brute_clearance(scene, p) >= rules.clearance_min - 1e-3
        roll, pitch, yaw = np.degrees(rpy_from_matrix(T[:3, :3]))
        assert -5 - 1e-6 <= roll <= 5 + 1e-6 and -15 - 1e-6 <= pitch <= 20 + 1e-6 and -90 - 1e-6 <= yaw <= 90 + 1e-6
        lab = brute_labels(scene, p, view_dirs(T, 32, 24, 60.0))
        mine = sampler.view_labels(T[None]).reshape(-1)
        assert (lab == mine).mean() >= 0.99  # edge-grazing rays may differ
        n, tol = lab.size, 2.0 / lab.size
        assert (lab == 0).mean() <= 0.6 + tol
        counts = np.bincount(lab, minlength=2)[1:]
        assert counts.max() / n <= 0.9 + tol
        assert (counts > 0).sum() >= 3 - (1 if (counts == 1).any() else 0)
        assert np.isin(lab, tree_ids).mean() >= 0.02 - tol
    assert stats["accepted"] == 12
    assert stats["attempts"] == 12 + sum(stats["rejected"].values())
    assert len({tuple(np.round(T[:3, 3], 6)) for T in poses}) == 12


def test_height_is_measured_to_the_ground_below_through_non_ground(scene, sampled):
    _, sampler, _, _ = sampled
    # under the floating roof slab (top at 2.65 m) the ground is still 5 m below a point at z = 5
    h = sampler.ground_below(np.array([[-15.0, 15.0, 5.0], [15.0, 15.0, 5.0], [0.0, 40.0, 5.0]]))
    assert h[0] == pytest.approx(5.0, abs=1e-3)
    assert h[1] == pytest.approx(4.0, abs=1e-3)  # on the 1 m terrace (sidewalk = ground layer)
    assert np.isinf(h[2])  # outside the ground
    for p, want in zip([(-15.0, 15.0, 5.0), (15.0, 15.0, 5.0)], h[:2]):
        assert brute_ground_height(scene, np.array(p)) == pytest.approx(want, abs=1e-3)


def test_sampling_is_deterministic_per_frame(scene, sampled):
    rules, sampler, poses, _ = sampled
    from sim.capture.rules import PoseSampler

    other = PoseSampler(scene, rules, backend="embree")
    assert np.array_equal(other.sample(7, 5).pose, poses[5])  # frame 5 alone, out of order
    assert not np.allclose(other.sample(8, 5).pose, poses[5])


def test_impossible_rules_fail_naming_the_rule(scene):
    from sim.capture.rules import CaptureRules, CaptureRulesError, PoseSampler

    bad = CaptureRules.from_dict({**RULES, "clearance_min": 40.0, "max_attempts": 300}, "bad.yaml")
    with pytest.raises(CaptureRulesError) as e:
        PoseSampler(scene, bad, backend="embree").sample(0, 0)
    msg = str(e.value)
    assert msg.startswith("bad.yaml: rules.clearance_min: ")
    assert "rejected most candidates" in msg and "300 of 300" in msg
    assert e.value.stats["rejected"]["clearance_min"] == 300
    sky = CaptureRules.from_dict({**RULES, "clearance_min": None, "max_sky_fraction": 0.0, "pitch_deg": [-60, -45],
                                  "max_attempts": 200}, "sky.yaml")
    with pytest.raises(CaptureRulesError, match="max_sky_fraction"):
        PoseSampler(scene, sky, backend="embree").sample(0, 0)


def test_polygon_region_and_z_limits(scene):
    from shapely.geometry import Point, Polygon

    from sim.capture.rules import CaptureRules, PoseSampler

    poly = [[-20, -20], [20, -20], [0, 25]]
    rules = CaptureRules.from_dict({"region": {"polygon": poly, "z": [6.0, 9.0]}, "pitch_deg": [10, 30]}, None)
    poses, st = PoseSampler(scene, rules, backend="embree").sample_many(20, seed=1)
    P = Polygon(poly)
    for T in poses:
        assert P.contains(Point(T[0, 3], T[1, 3])) and 6.0 <= T[2, 3] <= 9.0
        assert 10 - 1e-6 <= np.degrees(rpy_from_matrix(T[:3, :3]))[1] <= 30 + 1e-6
    assert st["rejected"]["region"] > 0  # the triangle fills half its bounding box


def test_rule_config_errors():
    from sim.capture.rules import CaptureRules

    with pytest.raises(ConfigError, match="rules.max_sky: expected one of the fields .*, got an unknown field 'max_sky'"):
        CaptureRules.from_dict({**RULES, "max_sky": 0.3}, "r.yaml")
    with pytest.raises(ConfigError, match="height_max"):
        CaptureRules.from_dict({**RULES, "height_min": 3, "height_max": 1}, "r.yaml")
    with pytest.raises(ConfigError, match="region.z"):
        CaptureRules.from_dict({"region": {"x": [0, 1], "y": [0, 1]}}, "r.yaml")
    with pytest.raises(ConfigError, match="max_sky_fraction.*\\[0, 1\\]"):
        CaptureRules.from_dict({**RULES, "max_sky_fraction": 1.5}, "r.yaml")


def run_cli(argv: list[str]) -> int:
    import sim.cli

    return sim.cli.main(argv)


def test_cli_impossible_rules_one_line(tmp_path, capsys):
    """``simgen generate --mode random`` with impossible rules: one line, no traceback."""

    scene = tmp_path / "s.yaml"
    scene.write_text("name: tiny\nlibrary: none\nlayers: []\nprefabs:\n  g: {generator: plane, params: {size: [20, 20]}, layer: ground}\n"
                     "  b: {generator: box, params: {size: [2, 2, 3]}, layer: building}\n"
                     "instances:\n  - {prefab: g}\n  - {prefab: b, position: [3, 3, 0]}\n")
    rules = tmp_path / "rules.yaml"
    rules.write_text("rules:\n  region: {x: [-9, 9], y: [-9, 9]}\n  height_min: 1\n  height_max: 2\n"
                     "  clearance_min: 50\n  max_attempts: 100\n")
    rig = tmp_path / "rig.yaml"
    rig.write_text("sensors:\n  - {name: lidar, preset: cold-2d}\n")
    rc = run_cli(["generate", "--mode", "random", "--scene", str(scene), "--rig", str(rig), "--rules", str(rules),
                  "--frames", "2", "--out", str(tmp_path / "ds"), "--quiet", "--backend", "embree"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("simgen: error: ") and "Traceback" not in err
    assert "rules.yaml: rules.clearance_min: " in err and "rejected most candidates" in err


def test_office_default_region_is_its_interior():
    """Issue 18 A1: without --rules the office is captured inside its facade walls, not in the
    garden around it (the scene declares meta['capture_region'])."""
    import numpy as np

    from sim.generate import default_rules
    from sim.registry import load_scene

    scene = load_scene("office", 0)
    region = default_rules(scene).region
    declared = scene.meta["capture_region"]
    assert region.x == tuple(declared["x"]) and region.y == tuple(declared["y"])
    wm = scene.world_mesh()
    walls = wm.face_layer == scene.layers.id_of("wall")
    wall_v = wm.vertices[np.unique(wm.faces[walls])]
    lo, hi = wall_v.min(0), wall_v.max(0)
    assert lo[0] < region.x[0] < region.x[1] < hi[0] and lo[1] < region.y[0] < region.y[1] < hi[1]
    full_lo, full_hi = wm.vertices.min(0), wm.vertices.max(0)
    area = (region.x[1] - region.x[0]) * (region.y[1] - region.y[0])
    assert area < 0.5 * (full_hi[0] - full_lo[0]) * (full_hi[1] - full_lo[1])
