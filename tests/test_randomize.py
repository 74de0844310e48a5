"""Domain randomization (issue 15): samplers against scipy.stats, the per-randomizer streams,
scenarios, and what each randomizer may and may not change. Uses test_dataset's mini town."""
import copy
import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_dataset import make_town, tree_bytes  # noqa: E402

from sim.errors import ConfigError  # noqa: E402
from sim.randomize import samplers as S  # noqa: E402
from sim.randomize.scenario import ScenarioRun, load_scenario, show  # noqa: E402

N = 4000


def _rng():
    return np.random.default_rng(12345)


# -- samplers vs scipy ------------------------------------------------------------------------
@pytest.mark.parametrize("spec,dist", [
    ({"uniform": [-2.0, 5.0]}, stats.uniform(-2.0, 7.0)),
    ({"normal": [1.5, 0.7]}, stats.norm(1.5, 0.7)),
    ({"truncated_normal": [1.0, 2.0, 0.0, 2.5]}, stats.truncnorm((0.0 - 1.0) / 2.0, (2.5 - 1.0) / 2.0, 1.0, 2.0)),
    ({"truncated_normal": [0.0, 1.0, 1.0, 3.0]}, stats.truncnorm(1.0, 3.0, 0.0, 1.0)),  # tail-only truncation
    ({"truncated_normal": [2.0, 0.5, 0.0, 1.2]}, stats.truncnorm(-4.0, -1.6, 2.0, 0.5)),  # below the mean only
    ({"truncated_normal": [0.0, 1.0, 7.0, 9.0]}, stats.truncnorm(7.0, 9.0, 0.0, 1.0)),  # far upper tail (mirrored)
    ({"log_uniform": [0.1, 20.0]}, stats.loguniform(0.1, 20.0)),
])
def test_continuous_samplers_match_scipy(spec, dist):
    x = S.sampler_from_spec(spec).draw(_rng(), N)
    assert stats.kstest(x, dist.cdf).pvalue > 1e-3
    lo, hi = S.sampler_from_spec(spec).support()
    assert x.min() >= lo and x.max() <= hi


def test_normal_quantiles_of_an_array_are_the_per_element_ones():
    """The truncated normal's quantiles, drawn for a whole array at once: bit for bit the
    standard library's ``NormalDist().inv_cdf`` element by element (the values the sampler gave
    before), -inf / inf at p <= 0 / p >= 1, and within 1e-12 of scipy's ``ndtri``."""
    from statistics import NormalDist

    from scipy import special

    rng = np.random.default_rng(4)
    p = np.concatenate([rng.random(20000), rng.random(500) * 1e-10, 1 - rng.random(500) * 1e-10,
                        [0.0, 1.0, -0.5, 1.5, 0.5, 5e-324, np.nextafter(1.0, 0.0), 0.425, 0.575, 0.075]])
    got = S._ndtri_many(p)
    inside = (p > 0) & (p < 1)
    want = np.array([NormalDist().inv_cdf(x) if 0 < x < 1 else (-np.inf if x <= 0 else np.inf) for x in p.tolist()])
    assert np.array_equal(got.view(np.int64), want.view(np.int64))
    np.testing.assert_allclose(got[inside], special.ndtri(p[inside]), rtol=1e-12, atol=1e-14)
    assert S._ndtri_many(np.zeros(0)).shape == (0,)


def test_discrete_samplers_chi_square():
    x = S.sampler_from_spec({"int_range": [3, 9]}).draw(_rng(), N)
    obs = np.bincount(x - 3, minlength=7)
    assert x.min() >= 3 and x.max() <= 9
    assert stats.chisquare(obs, np.full(7, N / 7)).pvalue > 1e-3
    c = S.sampler_from_spec({"categorical": ["a", "b", "c"], "weights": [1, 3, 6]})
    y = c.draw(_rng(), N)
    obs = np.array([(y == v).sum() for v in "abc"])
    assert stats.chisquare(obs, N * np.array([0.1, 0.3, 0.6])).pvalue > 1e-3
    assert S.sampler_from_spec(4.5).draw(_rng(), 3).tolist() == [4.5] * 3


@pytest.mark.parametrize("spec,frag", [
    ({"uniform": [3, 1]}, "min <= max"),
    ({"normal": [0, -1]}, "std >= 0"),
    ({"truncated_normal": [0, 1, 2, 1]}, "min <= max"),
    ({"log_uniform": [0, 1]}, "min > 0"),
    ({"categorical": ["a", "b"], "weights": [0, 0]}, "positive sum"),
    ({"categorical": ["a", "b"], "weights": [1]}, "one per value"),
    ({"int_range": [1.5, 3]}, "integers"),
    ({"gamma": [1, 2]}, "expected a value or a sampler"),
])
def test_bad_samplers(spec, frag):
    with pytest.raises(ConfigError, match=frag) as e:
        S.sampler_from_spec(spec, "f.yaml", "randomizers.x.params.p")
    assert e.value.source == "f.yaml" and e.value.field.startswith("randomizers.x.params.p")


# -- scenarios and streams --------------------------------------------------------------------
def _scenario(extra=None, drop=()):
    rs = {"light": {"type": "sun_sky"},
          "fx": {"type": "camera_effects", "params": {"jpeg_quality": 100}},
          "trees": {"type": "scatter", "params": {"prefab": {"categorical": ["tree", "person"]}, "count": 3,
                                                  "region": [-40, -10, -25, 10], "route_clearance_m": 1.0}},
          "noise": {"type": "lidar_noise"}}
    rs.update(extra or {})
    for d in drop:
        rs.pop(d)
    return load_scenario({"name": "t", "frames_per_iteration": 2, "randomizers": rs})


def test_streams_independent_of_other_randomizers():
    a = ScenarioRun(_scenario(), 7)
    b = ScenarioRun(_scenario(extra={"zz": {"type": "fog"}, "aa": {"type": "camera_pose"}}, drop=["fx"]), 7)
    for lab in ("light", "trees", "noise"):
        ra = next(r for r in a.rs if r.label == lab)
        rb = next(r for r in b.rs if r.label == lab)
        for where in [(0, 0, 0), (5, 2, 1), (11, 5, 0)]:
            assert a.draws(ra, where)[0] == b.draws(rb, where)[0]
    r = a.rs[0]
    assert a.draws(r, (0, 0, 0))[0] != a.draws(r, (1, 0, 0))[0]  # frame scope: a new draw each frame
    assert ScenarioRun(_scenario(), 8).draws(r, (0, 0, 0))[0] != a.draws(r, (0, 0, 0))[0]


def test_builtin_scenarios_and_show():
    dr = load_scenario("dr-town")
    assert set(dr.groups()) == {"placement", "shape", "appearance", "lighting", "camera", "lidar", "traversal"}
    assert load_scenario("neutral-town").randomizers == ()
    txt = show(dr)
    for r in dr.randomizers:
        assert r.label in txt
        for k in r.params:
            assert k in txt
    assert "lighting" not in dr.without(["lighting"]).groups()


def test_builtin_dr_town_is_v1_plus_the_two_validated_ranges():
    """dr-town = dr-town-v1 with night in sun_sky and LiDAR dropout 0.1-0.35 (issue 15's validation
    choices, RESULTS.md), every other randomizer, scope and sampler unchanged."""
    def table(s):
        return {r.label: (type(r).__name__, r.scope, {k: v.to_json() for k, v in r.samplers.items()})
                for r in s.randomizers}
    v2, v1 = table(load_scenario("dr-town")), table(load_scenario("dr-town-v1"))
    assert v2.keys() == v1.keys()
    changed = {(label, k) for label in v1 for k in v1[label][2] if v1[label][2][k] != v2[label][2][k]}
    assert changed == {("sun_sky", "time_of_day"), ("lidar_noise", "dropout")}
    assert all(v1[label][:2] == v2[label][:2] for label in v1)
    assert v2["sun_sky"][2]["time_of_day"] == {"categorical": ["dawn", "noon", "dusk", "night"],
                                               "weights": [1.0, 3.0, 1.0, 1.6667]}
    assert v2["lidar_noise"][2]["dropout"] == {"uniform": [0.1, 0.35]}
    assert "night" not in json.dumps(v1["sun_sky"][2]["time_of_day"])
    lo, hi = v1["lidar_noise"][2]["dropout"]["uniform"]
    assert hi < 0.1  # v1's dropout range is below the validated one


def test_extends_override_and_disable(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text("extends: dr-town\nframes_per_iteration: 5\ndisable: [camera]\nrandomizers:\n"
                 "  extra_trees: {params: {count: 7}}\n  fog: null\n")
    s = load_scenario(str(f))
    labels = {r.label for r in s.randomizers}
    assert "fog" not in labels and "camera_pose" not in labels and "sun_sky" in labels
    tr = next(r for r in s.randomizers if r.label == "extra_trees")
    assert tr.samplers["count"].to_json() == {"constant": 7} and s.frames_per_iteration == 5
    assert tr.samplers["prefab"].values()[0] == "tree_oak"  # the rest of the base's parameters kept


@pytest.mark.parametrize("d,frag", [
    ({"randomizers": {"a": {"type": "nope"}}}, "unknown randomizer 'nope'"),
    ({"randomizers": {"a": {"type": "fog", "params": {"dens": 1}}}}, "unknown parameter"),
    ({"randomizers": {"a": {"type": "fog", "params": {"density": {"normal": [0, 1]}}}}}, "truncated_normal"),
    ({"randomizers": {"a": {"type": "scatter", "scope": "frame"}}}, "scope"),
    ({"randomizers": {"a": {"type": "sun_sky", "params": {"time_of_day": "teatime"}}}}, "expected one of"),
    ({"bogus": 1}, "unknown scenario field"),
])
def test_bad_scenarios(d, frag):
    with pytest.raises(ConfigError, match=frag):
        load_scenario(d)


# -- scene randomizers ------------------------------------------------------------------------
def scene_hash(sc) -> str:
    h = hashlib.sha256()
    for i in sc.instances:
        h.update(repr((i.prefab, i.name, i.layer, i.material, sorted(i.part_layers.items()))).encode())
        h.update(i.pose.tobytes() + i.scale.tobytes())
    for n in sorted(sc.materials):
        m = sc.materials[n]
        h.update(repr((n, m.color, m.reflectivity, m.texture, m.texture_scale)).encode())
    h.update(repr(sorted(sc.prefabs)).encode() + repr([l.name for l in sc.layers]).encode())
    return h.hexdigest()


def _mini_with_library_tree():
    from sim.randomize.randomizers.shape import library_specs
    from sim.scene import Instance
    from sim.scenefile import load_builtin_library, parse_prefab
    from sim.transforms import pose_matrix

    sc = make_town()
    load_builtin_library(sc)  # materials of the library prefabs
    spec, path = library_specs()["tree_oak"]
    sc.add_prefab(parse_prefab("tree_oak", spec, path.parent, str(path)))
    sc.add_instance(Instance("tree_oak", pose_matrix((-30, -5, 0), (0, 0, 0))))
    return sc


ALL_SCENE = {"trees": {"type": "scatter", "params": {"prefab": "tree", "count": 4, "region": [-40, -10, -25, 10],
                                                     "route_clearance_m": 1.0, "min_spacing_m": 0.5}},
             "dis": {"type": "distractors", "params": {"count": 3, "region": [-40, -10, -25, 10],
                                                       "route_clearance_m": 1.0, "min_spacing_m": 0.5}},
             "ts": {"type": "tree_shape"}, "bs": {"type": "building_shape"}, "vs": {"type": "vehicle_shape"},
             "tex": {"type": "texture", "params": {"probability": 1.0}}, "refl": {"type": "reflectivity"},
             "oc": {"type": "object_changes"}, "fov": {"type": "camera_fov"}, "mount": {"type": "lidar_mount"}}


def test_scene_randomizers_never_touch_the_base_scene():
    from sim.capture.rig import rig_from_dict
    from test_dataset import RIG

    base = _mini_with_library_tree()
    rig = rig_from_dict(RIG)
    before, rig_before = scene_hash(base), json.dumps(rig.to_json(), sort_keys=True)
    run = ScenarioRun(load_scenario({"randomizers": copy.deepcopy(ALL_SCENE)}), 3)
    rec: dict = {}
    sc, rg = run.derive(base, rig, (0, 0, 0), {}, rec)
    assert scene_hash(base) == before and json.dumps(rig.to_json(), sort_keys=True) == rig_before
    assert scene_hash(sc) != before
    # what each claims
    new = [i for i in sc.instances if i.name.startswith("trees_")]
    assert len(new) == 4 and rec["trees"]["report"]["placed"] == 4
    xy = np.array([i.pose[:2, 3] for i in new])
    assert np.all((xy[:, 0] >= -40) & (xy[:, 0] <= -25) & (np.abs(xy[:, 1]) <= 10))
    assert np.allclose([i.pose[2, 3] for i in new], 0.0, atol=1e-6)  # on the ground box's top face
    assert "distractor" in sc.layers and sum(i.prefab.startswith("dis_") for i in sc.instances) == 3
    assert any("~ts" in i.prefab for i in sc.instances)  # the library tree got a new variant
    assert all(m.texture for n, m in sc.materials.items() if n != "default")
    bld = [i for i in sc.instances if i.prefab == "bld"]
    assert bld and all(i.scale[0] <= 1.0 and 0.7 - 1e-9 <= i.scale[2] <= 1.4 + 1e-9 for i in bld)
    cam0, cam1 = rig["cam"].spec, rg["cam"].spec
    assert cam1.fovy_deg == pytest.approx(cam0.fovy_deg * rec["fov"]["fov_scale"])
    assert rg["lidar"].rig_from_sensor[2, 3] == pytest.approx(rig["lidar"].rig_from_sensor[2, 3] + rec["mount"]["height_m"])


def test_placement_that_cannot_fit_says_how_many_fitted():
    run = ScenarioRun(load_scenario({"randomizers": {"t": {"type": "scatter", "params": {
        "prefab": "tree", "count": 500, "region": [-40, -10, -25, 10], "min_spacing_m": 3.0, "max_attempts": 300}}}}), 0)
    with pytest.raises(ConfigError, match=r"placed only \d+ of 500"):
        run.derive(make_town(), None, (0, 0, 0), {}, {})


def test_unknown_prefab_and_texture():
    sc = make_town()
    s = load_scenario({"randomizers": {"t": {"type": "scatter", "params": {"prefab": "unicorn"}}}})
    with pytest.raises(ConfigError, match="unknown prefab or category 'unicorn'"):
        s.check_scene(sc)
    s = load_scenario({"randomizers": {"t": {"type": "texture", "params": {"texture": {"categorical": ["lava"]}}}}})
    with pytest.raises(ConfigError, match="unknown texture 'lava'"):
        s.check_scene(sc)


# -- frame-level randomizers: pixels only -----------------------------------------------------
def test_lighting_and_camera_effects_change_pixels_not_labels_or_depth():
    from sim.backends.mujoco_render import MujocoRenderer
    from sim.sensors.camera import Appearance, CameraSpec
    from sim.transforms import pose_matrix

    sc = make_town()
    spec = CameraSpec("t", 64, 48, fovy_deg=60)
    P = pose_matrix((-20, -20, 1.7), (0, 5, 45))[None]
    run = ScenarioRun(load_scenario({"randomizers": {
        "light": {"type": "sun_sky"}, "col": {"type": "material_color"}, "ic": {"type": "instance_color"},
        "fog": {"type": "fog", "params": {"density": 0.05}},
        "fx": {"type": "camera_effects", "params": {"blur_px": 3, "noise_std": 4.0, "jpeg_quality": 50}}}}), 1)
    with MujocoRenderer(sc, spec, Appearance.default()) as r:
        f0 = r.render(P, rgb=True, depth=True, segmentation=True)
        rec: dict = {}
        app = run.appearance(Appearance.default(), (3, 0, 0), {"scene": sc}, rec)
        r.set_appearance(app)
        f1 = r.render(P, rgb=True, depth=True, segmentation=True)
    f2 = run.image(f1, (3, 0, 0), {"appearance": app}, rec)
    for f in (f1, f2):
        assert np.array_equal(f.semantic, f0.semantic) and np.array_equal(f.instance, f0.instance)
        assert np.array_equal(f.depth, f0.depth)
    assert not np.array_equal(f1.rgb, f0.rgb) and not np.array_equal(f2.rgb, f1.rgb)
    assert set(rec) == {"light", "col", "ic", "fog", "fx"}


# -- generation -------------------------------------------------------------------------------
GEN_RIG = {"name": "dr-rig", "sensors": [
    {"name": "lidar", "spec": {"name": "l8", "beams": {"min_deg": -15, "max_deg": 15, "count": 8}, "columns": 128,
                               "min_range": 0.3, "max_range": 80}, "xyz": [0.0, 0.0, 1.8]},
    {"name": "cam", "spec": {"name": "tiny", "width": 48, "height": 32, "fovy_deg": 60}, "xyz": [1.5, 0, 1.5]}]}
RULES = {"region": {"x": [-30, 30], "y": [-30, 30]}, "height_min": 1.0, "height_max": 2.5, "clearance_min": 1.0,
         "pitch_deg": [-5, 15], "max_sky_fraction": 0.8, "min_distinct_layers": 1}
GEN_SCENARIO = {"name": "gen", "frames_per_iteration": 2, "randomizers": {
    "trees": ALL_SCENE["trees"], "bs": {"type": "building_shape"}, "light": {"type": "sun_sky"},
    "fx": {"type": "camera_effects"}, "pose": {"type": "camera_pose"}, "noise": {"type": "lidar_noise"}}}


def _gen(out, scenario=GEN_SCENARIO, frames=4, **kw):
    from sim.capture.rig import rig_from_dict
    from sim.generate import generate

    return generate(make_town(), "random", rig_from_dict(GEN_RIG), frames, out, seed=2, rules=RULES,
                    scenario=copy.deepcopy(scenario) if isinstance(scenario, dict) else scenario, progress=False,
                    backend="embree", batch=2, **kw)


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    return _gen(tmp_path_factory.mktemp("dr") / "full")


def _records(root):
    return [json.loads(l) for l in Path(root, "frames.jsonl").read_text().splitlines()]


def test_generate_deterministic_records_draws_and_scenario(full_run, tmp_path):
    again = _gen(tmp_path / "again")
    assert tree_bytes(again) == tree_bytes(full_run)
    recs = _records(full_run)
    assert all(set(r["draws"]) == set(GEN_SCENARIO["randomizers"]) for r in recs)
    assert recs[0]["draws"]["trees"] == recs[1]["draws"]["trees"] != recs[2]["draws"]["trees"]  # per iteration
    assert recs[0]["draws"]["light"] != recs[1]["draws"]["light"]  # per frame
    assert "trees" in Path(full_run, "scenario.yaml").read_text()
    info = json.loads(Path(full_run, "dataset.json").read_text())
    assert info["config"]["scenario"]["randomizers"]["noise"]["type"] == "lidar_noise"


def test_frame_alone_equals_frame_of_full_run(full_run):
    from sim.capture.rig import rig_from_dict
    from sim.generate import _plan_generate, run_chunk

    plan = _plan_generate(make_town(), "random", rig_from_dict(GEN_RIG), 4, 2, scene_seed=0, rules=RULES, route=None,
                          vehicle=None, capture=None, laps=1.0, motion_distortion=False, distortion_groups=64,
                          appearance=None, backend="embree", batch=2, scenario=copy.deepcopy(GEN_SCENARIO))
    try:
        (rec, files), = run_chunk(plan, [3])
    finally:
        plan.close()
    full = _records(full_run)[3]
    assert rec["draws"] == full["draws"]
    for name, data in files.items():
        assert Path(full_run, "frames/000003", name).read_bytes() == data, name


def test_adding_a_randomizer_keeps_the_others_recorded_draws(full_run, tmp_path):
    more = copy.deepcopy(GEN_SCENARIO)
    more["randomizers"] = {"aa_fog": {"type": "fog"}, **more["randomizers"]}
    recs = _records(_gen(tmp_path / "more", more, frames=2))
    base = _records(full_run)[:2]
    for a, b in zip(base, recs):
        assert {k: v for k, v in b["draws"].items() if k != "aa_fog"} == a["draws"]


def test_lidar_randomizer_never_changes_the_camera(tmp_path):
    sc = {"name": "l", "randomizers": {"noise": {"type": "lidar_noise", "params": {
        "particle_fraction": 0.05, "lost_beams": 1, "range_sigma_m": 0.05}}}}
    a, b = _gen(tmp_path / "a", None, frames=2), _gen(tmp_path / "b", sc, frames=2)
    ta, tb = tree_bytes(a), tree_bytes(b)
    cam = [k for k in ta if "/cam/" in k]
    lid = [k for k in ta if "/lidar/range.npy" in k]
    assert cam and all(ta[k] == tb[k] for k in cam)
    assert lid and all(ta[k] != tb[k] for k in lid)


def test_placerec_with_scenario(tmp_path):
    from sim.capture.rig import rig_from_dict
    from sim.generate import generate_placerec

    sc = {"name": "p", "randomizers": {"oc": {"type": "object_changes"}, "drive": {"type": "traversal_drive"},
                                       "trees": ALL_SCENE["trees"], "noise": {"type": "lidar_noise"}}}
    rig = rig_from_dict({"name": "l", "sensors": [GEN_RIG["sensors"][0]]})
    out = generate_placerec(make_town(), ["train", "q1"], tmp_path / "p", rig=rig, frames=2, seed=4,
                            capture={"mode": "distance", "interval": 6.0}, scenario=sc, progress=False, backend="embree")
    recs = _records(out)
    t0 = [r for r in recs if r["sequence"] == "train"]
    t1 = [r for r in recs if r["sequence"] == "q1"]
    assert t0[0]["draws"]["trees"] == t1[0]["draws"]["trees"]  # iteration scope: one place for all traversals
    assert t0[0]["draws"]["drive"] != t1[0]["draws"]["drive"]  # traversal scope
    assert t0[0]["draws"]["drive"] == t0[1]["draws"]["drive"]


def test_preview_histograms_of_the_draws(full_run, tmp_path):
    from sim.io.preview_draws import collect_draws, preview_draws

    d = collect_draws(_records(full_run))
    assert len(d["light.sun_azimuth_deg"]) == 4  # frame scope: one draw per frame
    assert len(d["fx.gamma"]) == 4 and "trees.count" not in d  # constants are left out
    p = preview_draws(full_run, tmp_path)
    assert p.is_file() and p.stat().st_size > 1000


def test_scatter_by_category():
    run = ScenarioRun(load_scenario({"randomizers": {"t": {"type": "scatter", "params": {
        "prefab": "tree_canopy", "count": 3, "region": [-40, -10, -25, 10], "route_clearance_m": 1.0}}}}), 0)
    sc, _ = run.derive(make_town(), None, (0, 0, 0), {}, {})
    assert [i.prefab for i in sc.instances if i.name.startswith("t_")] == ["tree"] * 3


# -- sensors a rig lacks, later iterations' placements, objects kept off the road --------------
def test_randomizers_for_sensors_the_rig_lacks_are_skipped():
    from sim.capture.rig import rig_from_dict
    from test_dataset import RIG

    base = _mini_with_library_tree()
    full = rig_from_dict(RIG)
    lidar_only = rig_from_dict({"name": "l", "sensors": [RIG["sensors"][0]]})
    cam_only = rig_from_dict({"name": "c", "sensors": [RIG["sensors"][1]]})
    sc = load_scenario({"randomizers": {**copy.deepcopy(ALL_SCENE), "pose": {"type": "camera_pose"}}})
    recs = {}
    for name, rig in (("full", full), ("lidar", lidar_only), ("cam", cam_only)):
        run = ScenarioRun(sc, 3)
        rec: dict = {}
        _, rg = run.derive(base, rig, (0, 0, 0), {}, rec)
        T = np.eye(4)
        for s in rg.sensors:
            T2 = run.pose(s, T, (0, 0, 0), {}, rec)
            if s.kind == "lidar":
                assert np.array_equal(T2, T)
        recs[name] = rec
    camera_only = {"fov", "tex", "pose"}
    lidar_only_r = {"mount", "refl"}
    assert camera_only | lidar_only_r <= set(recs["full"])
    assert not camera_only & set(recs["lidar"]) and lidar_only_r <= set(recs["lidar"])
    assert not lidar_only_r & set(recs["cam"]) and camera_only <= set(recs["cam"])
    for name in ("lidar", "cam"):  # the draws kept are the full rig's (own streams)
        for k, v in recs[name].items():
            if k not in ("oc",):
                assert v == recs["full"][k], k


def _fail_later_scenario():
    return {"name": "f", "frames_per_iteration": 1, "randomizers": {"t": {"type": "scatter", "params": {
        "prefab": "tree", "count": {"categorical": [1, 500]}, "region": [-40, -10, -25, 10], "min_spacing_m": 3.0,
        "max_attempts": 300, "route_clearance_m": 1.0}}}}


def test_a_later_iteration_that_cannot_fit_fails_before_anything_is_written(tmp_path):
    from sim.capture.rig import rig_from_dict
    from sim.generate import generate

    sc = load_scenario(_fail_later_scenario())
    r = sc.randomizers[0]
    rig = rig_from_dict({"name": "c", "sensors": [GEN_RIG["sensors"][1]]})
    for seed in range(40):  # a capture seed whose iteration 0 fits (count 1) and a later one cannot (500)
        run = ScenarioRun(sc, seed)
        counts = [run.draws(r, (it, it, 0))[0]["count"] for it in range(6)]
        if counts[0] == 1 and 500 in counts:
            break
    else:
        pytest.skip("no such seed")
    bad = counts.index(500)
    with pytest.raises(ConfigError, match=rf"iteration {bad} .*placed only \d+ of 500"):
        generate(make_town(), "random", rig, bad + 1, tmp_path / "o", seed=seed, rules=RULES,
                 scenario=_fail_later_scenario(), progress=False, backend="embree")
    assert not (tmp_path / "o").exists()


def test_object_changes_in_generate_keep_moved_objects_off_the_road():
    from sim.capture.traversals import ObjectChanges, apply_object_changes
    from sim.randomize.randomizers._util import route_distance

    base = make_town()
    params = {"move_fraction": 1.0, "remove_fraction": 0.0, "add": 0, "move_m": 10.0, "turn_deg": 0.0}
    sc = load_scenario({"randomizers": {"oc": {"type": "object_changes", "params": params}}})
    r = sc.randomizers[0]
    clear = ObjectChanges().clearance_m
    unguarded_hits = moved = 0
    for seed in range(8):
        run = ScenarioRun(sc, seed)
        out, _ = run.derive(base, None, (0, 0, 0), {}, {})  # generate: no driven route in env
        _, rng = run.draws(r, (0, 0, 0))
        raw, _ = apply_object_changes(base, ObjectChanges(**params), int(rng.integers(2 ** 31)), None)
        for a, b, c in zip(base.instances, out.instances, raw.instances):
            d0 = route_distance(base, a.pose[:2, 3])
            if not np.array_equal(a.pose, b.pose):
                moved += 1
                assert route_distance(base, b.pose[:2, 3]) >= min(clear, d0) - 1e-6
            if route_distance(base, c.pose[:2, 3]) < min(clear, d0) - 1e-6:
                unguarded_hits += 1
    assert moved > 0 and unguarded_hits > 0  # without the scene's routes some would land on the road


def test_random_appearance_json_is_the_base_appearance_fields():
    """A frame's recorded appearance: the base Appearance fields as ``asdict`` gives them (the
    drawn per-material / per-instance factors are in the frame's draws, not repeated here)."""
    import json
    from dataclasses import asdict, fields, replace

    from sim.randomize.randomizers.appearance import RandomAppearance, as_random
    from sim.sensors.camera import Appearance

    base = replace(Appearance.default(), sky_zenith=(0.1, 0.2, 0.3), sun_intensity=0.7, seed=5)
    a = replace(as_random(base), rgb_factors=(("brick", (1.0, 0.5, 0.25)),), inst_factors=tuple(np.linspace(0.5, 1.5, 1001)))
    assert isinstance(a, RandomAppearance)
    want = {f.name: asdict(a)[f.name] for f in fields(Appearance)}
    assert json.dumps(a.to_json(), sort_keys=True) == json.dumps(want, sort_keys=True)
    assert a.to_json() == base.to_json()


def test_material_factors_are_material_factor_of_each_name():
    """The renderer's per-frame table of material factors: each row is ``material_factor`` of its
    name (drawn factors, the first of a name winning as the linear search's; else the seeded jitter)."""
    from dataclasses import replace

    from sim.randomize.randomizers.appearance import as_random
    from sim.sensors.camera import Appearance

    base = replace(Appearance.default(), seed=7, material_jitter=0.2)
    a = replace(as_random(base), rgb_factors=(("brick", (1.0, 0.5, 0.25)), ("leaf", (0.9, 1.1, 1.2)),
                                              ("brick", (2.0, 2.0, 2.0))))
    names = ["leaf", "asphalt", "brick", "zz-unknown", "brick"]
    for app in (a, base, Appearance.default()):
        got = app.material_factors(names)
        assert got.shape == (5, 3) and got.dtype == np.float64
        assert np.array_equal(got, np.stack([app.material_factor(n) for n in names]))
    assert a.material_factors(["brick"]).tolist() == [[1.0, 0.5, 0.25]]
    assert a.material_factors([]).shape == (0, 3)


def test_placerec_traversals_are_derived_when_they_start_with_the_same_bytes(tmp_path, monkeypatch):
    """generate-placerec derives the first traversal's randomized scene at plan time, checks every
    later one's placements then (before anything is written), and derives the later ones when
    they start: on the set-up thread beside the frames where set-up runs concurrently. Serial and
    concurrent runs write the same bytes."""
    import hashlib
    import threading

    from sim.capture.rig import rig_from_dict
    from sim.errors import ConfigError
    from sim.generate import generate_placerec
    from sim.randomize.frames import ContextDR
    from sim.randomize.scenario import ScenarioRun

    trees = {**ALL_SCENE["trees"], "scope": "traversal"}
    sc = {"name": "p", "randomizers": {"oc": {"type": "object_changes"}, "trees": trees, "noise": {"type": "lidar_noise"}}}
    rig = rig_from_dict({"name": "l", "sensors": [GEN_RIG["sensors"][0]]})
    where: list = []
    real = ContextDR.prepare

    def spy(self, ctx):
        if not self.derived:
            where.append((self.traversal, threading.current_thread().name))
        return real(self, ctx)
    monkeypatch.setattr(ContextDR, "prepare", spy)

    def run(mode):
        monkeypatch.setenv("SIMGEN_SETUP", mode)
        where.clear()
        out = generate_placerec(make_town(), ["train", "q1", "q2"], tmp_path / mode, rig=rig, frames=3, seed=4,
                                capture={"mode": "distance", "interval": 6.0}, scenario=sc, progress=False,
                                backend="embree")
        files = sorted(p for p in out.rglob("*") if p.is_file())
        return {str(p.relative_to(out)): hashlib.sha256(p.read_bytes()).hexdigest() for p in files}, list(where)
    serial, w_serial = run("serial")
    conc, w_conc = run("concurrent")
    assert serial == conc
    assert [t for t, _ in w_serial] == [0, 1, 2] and {n for _, n in w_serial} == {"MainThread"}
    assert w_conc[0] == (0, "MainThread") and {n for t, n in w_conc if t > 0} == {"simgen-prefetch_0"}
    checked = []
    real_check = ScenarioRun.check_placements

    def failing(self, scene, rig, wheres, env):
        checked.extend(w[2] for w in wheres)
        if any(w[2] == 2 for w in wheres):
            raise ConfigError(None, "scenario", "trees: fitted 0 of 4 (traversal 2)")
        return real_check(self, scene, rig, wheres, env)
    monkeypatch.setattr(ScenarioRun, "check_placements", failing)
    with pytest.raises(ConfigError, match="traversal 2"):
        generate_placerec(make_town(), ["train", "q1", "q2"], tmp_path / "fail", rig=rig, frames=3, seed=4,
                          capture={"mode": "distance", "interval": 6.0}, scenario=sc, progress=False, backend="embree")
    assert checked == [1, 2] and not (tmp_path / "fail").exists()


def test_a_randomizer_with_two_hooks_of_a_frame_draws_once_and_gives_both_the_same_stream(monkeypatch):
    """lidar_noise acts on the spec and on the scan of each frame: its values are drawn once per
    frame, and both hooks get the values and the generator (state after the draw, same seed
    sequence) a fresh draw would give; the run still pickles."""
    import pickle

    from sim.randomize.base import stream
    from sim.randomize.scenario import ScenarioRun, load_scenario

    run = ScenarioRun(load_scenario({"name": "n", "randomizers": {"noise": {"type": "lidar_noise"}}}), 3)
    r = run.rs[0]
    calls = []
    real = type(r).draw
    monkeypatch.setattr(type(r), "draw", lambda self, rng: calls.append(1) or real(self, rng))
    for frame in (0, 1, 0, 5):
        v1, g1 = run.draws(r, (frame, 0, 0))
        v1["lost_rows"] = [1]  # a hook adds to its values: not to the kept ones
        v2, g2 = run.draws(r, (frame, 0, 0))
        fresh = stream(run.seed, r.label, frame)
        want = real(r, fresh)
        assert {k: v for k, v in v1.items() if k != "lost_rows"} == v2 == want
        assert g2.random(4).tolist() == fresh.random(4).tolist()
        assert g2.bit_generator.seed_seq.spawn_key == fresh.bit_generator.seed_seq.spawn_key
    assert len(calls) == 3  # frames 0, 1, 5 (frame 0 again: kept)
    again = pickle.loads(pickle.dumps(run))
    assert again.draws(again.rs[0], (2, 0, 0))[0] == real(r, stream(run.seed, r.label, 2))
