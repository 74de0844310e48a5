"""Ray casting: both backends against a float64 brute force, analytic scenes, each other, the
noise model, dynamic instances, batching and the Ouster beam-origin convention (CPU only)."""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

import sim
from sim.backends import cached_raycaster, get_raycaster, resolve_backend
from sim.procedural import primitives as prim
from sim.scene import Instance, Material, Part, Prefab, Scene
from sim.sensors.spec import LidarSpec, NoiseModel
from sim.transforms import pose_from_xyzyaw, pose_matrix

from _scenes import plane_scene as _plane_scene  # a square plane at height z (shared with test_noise_calibration)

# The Warp tests run on the CPU in CI; SIMGEN_WARP_DEVICE=cuda runs them on a GPU.
WARP_DEVICE = os.environ.get("SIMGEN_WARP_DEVICE", "cpu")

OUTPUTS = ("range", "points", "normal", "intensity", "label", "instance", "hit")


# -- helpers ---------------------------------------------------------------------------------
def custom_spec(el=(10.0, 0.0, -10.0, -25.0), columns=64, **kw) -> LidarSpec:
    d = dict(name="custom", elevation_deg=tuple(el), columns=columns, azimuth_start_deg=180.0,
             azimuth_step_deg=-360.0 / columns, min_range=0.1, max_range=100.0)
    d.update(kw)
    return LidarSpec(**d).validate()


def random_scene(seed: int, n_objects: int = 10, dynamic_box: bool = False) -> Scene:
    """A ground plane plus random boxes, balls and poles (a few hundred triangles)."""
    rng = np.random.default_rng(seed)
    s = Scene("random", seed)
    s.add_material(Material("dark", reflectivity=0.2))
    s.add_material(Material("bright", reflectivity=0.9))
    s.add_prefab(Prefab("ground", [Part("main", prim.plane(rng, size=(60.0, 60.0))["main"])], layer="ground", material="dark"))
    s.add_prefab(Prefab("box", [Part("main", prim.box(rng)["main"])], layer="building", material="bright"))
    s.add_prefab(Prefab("ball", [Part("main", prim.sphere(rng, radius=0.6, subdivisions=1)["main"])], layer="tree_canopy"))
    s.add_prefab(Prefab("pole", [Part("main", prim.cylinder(rng, radius=0.15, height=3.0, sections=8)["main"])], layer="pole"))
    s.add_instance(Instance("ground"))
    kinds = ["box", "ball", "pole"]
    for k in range(n_objects):
        x, y = rng.uniform(-12, 12, 2)
        kind = kinds[k % 3]
        scale = rng.uniform([0.5, 0.5, 0.5], [3.0, 3.0, 4.0]) if kind == "box" else rng.uniform(0.7, 1.5)
        s.add_instance(Instance(kind, pose_from_xyzyaw(x, y, rng.uniform(0, 0.5), rng.uniform(0, 360)), scale=scale,
                                layer="car" if k == 0 else None))
    if dynamic_box:
        s.add_instance(Instance("box", pose_from_xyzyaw(4.0, 0.0, 0.0, 0.0), scale=(2.0, 1.5, 1.5), layer="car",
                                dynamic=True, name="mover"))
    return s


def brute_force(tri: np.ndarray, o: np.ndarray, d: np.ndarray, eps: float):
    """Float64 Möller–Trumbore of all rays x all triangles; returns (t (M, F), inf = no hit)
    counting hits whose smallest barycentric coordinate is >= eps (eps < 0 widens triangles)."""
    v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    p = np.cross(d[:, None, :], e2[None])
    det = np.einsum("fk,mfk->mf", e1, p)
    ok = np.abs(det) > 1e-14
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tv = o[:, None, :] - v0[None]
    u = np.einsum("mfk,mfk->mf", tv, p) * inv
    q = np.cross(tv, e1[None])
    v = np.einsum("mk,mfk->mf", d, q) * inv
    t = np.einsum("fk,mfk->mf", e2, q) * inv
    hit = ok & (u >= eps) & (v >= eps) & (1 - u - v >= eps) & (t > 0)
    return np.where(hit, t, np.inf)


def robust_reference(scene: Scene, o: np.ndarray, d: np.ndarray):
    """Brute-force nearest (t, face) and a mask of rays whose answer is unambiguous: the same with
    triangles shrunk and grown by 1e-6 (barycentric), and the second-nearest hit > 1e-4 m away."""
    tri = scene.world_mesh().triangles()
    t_in = brute_force(tri, o, d, 1e-6)
    t_out = brute_force(tri, o, d, -1e-6)
    f_in, f_out = t_in.argmin(1), t_out.argmin(1)
    tmin_in, tmin_out = t_in.min(1), t_out.min(1)
    srt = np.sort(t_out, axis=1)
    with np.errstate(invalid="ignore"):
        gap = np.where(np.isfinite(srt[:, 1]), srt[:, 1] - srt[:, 0], np.inf)
    miss = np.isinf(tmin_out)
    robust = miss | ((f_in == f_out) & np.isfinite(tmin_in) & (gap > 1e-4))
    return np.where(miss, np.inf, tmin_out), np.where(miss, -1, f_out), robust


@pytest.fixture(scope="module")
def rscene():
    return random_scene(7)


@pytest.fixture(scope="module")
def casters(rscene):
    return {"warp": get_raycaster(rscene, "warp", WARP_DEVICE, threads=2),
            "embree": get_raycaster(rscene, "embree")}


# -- (a) brute force ---------------------------------------------------------------------------
@pytest.mark.parametrize("backend", ["warp", "embree"])
@pytest.mark.parametrize("seed", [1, 2])
def test_cast_rays_matches_brute_force(backend, seed):
    scene = random_scene(seed)
    wm = scene.world_mesh()
    assert 200 <= wm.n_faces <= 1000
    rng = np.random.default_rng(100 + seed)
    M = 2500
    o = np.column_stack([rng.uniform(-14, 14, (M, 2)), rng.uniform(0.2, 4.0, M)])
    d = rng.normal(size=(M, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t_ref, f_ref, robust = robust_reference(scene, o, d)
    assert robust.mean() > 0.97
    rc = get_raycaster(scene, backend, WARP_DEVICE if backend == "warp" else None)
    h = rc.cast_rays(o, d)
    hit_ref = f_ref >= 0
    assert np.array_equal(h.hit[robust], hit_ref[robust])
    both = robust & hit_ref
    assert both.sum() > 1000
    np.testing.assert_allclose(h.t[both], t_ref[both], atol=1e-4, rtol=0)
    assert np.array_equal(h.layer[both], wm.face_layer[f_ref[both]])
    assert np.array_equal(h.instance[both], wm.face_instance[f_ref[both]])
    assert np.all(np.isinf(h.t[~h.hit])) and np.all(h.face[~h.hit] == -1) and np.all(h.layer[~h.hit] == 0)
    # the low-level normal is the winding normal of the face it reports
    tri = wm.triangles()[h.face[h.hit]]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    np.testing.assert_allclose(h.normal[h.hit], n, atol=1e-5)
    # max_t limits the search
    h2 = rc.cast_rays(o, d, max_t=2.0)
    assert not np.any(h2.hit & (h.t > 2.0 + 1e-4))
    assert np.array_equal(h2.hit[robust & (t_ref < 1.99)], hit_ref[robust & (t_ref < 1.99)])


@pytest.mark.parametrize("backend", ["warp", "embree"])
def test_cast_layers_is_cast_rays_t_and_layer_bit_for_bit(backend):
    """cast_layers (the capture rules' ground queries) gives cast_rays' t and layer arrays, bit
    for bit, on float32 rays (hits, misses, max_t); no rays and bad input as cast_rays has them."""
    scene = random_scene(3)
    rc = get_raycaster(scene, backend, WARP_DEVICE if backend == "warp" else None)
    rng = np.random.default_rng(7)
    o = np.column_stack([rng.uniform(-14, 14, (900, 2)), rng.uniform(0.2, 4.0, 900)]).astype(np.float32)
    d = rng.normal(size=(900, 3))
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    d[:100] = (0.0, 0.0, -1.0)
    for max_t in (np.inf, 2.0):
        h = rc.cast_rays(o, d, max_t)
        t, lay = rc.cast_layers(o, d, max_t)
        assert t.dtype == h.t.dtype and lay.dtype == h.layer.dtype
        assert t.tobytes() == h.t.tobytes() and lay.tobytes() == h.layer.tobytes()
        assert 0 < np.isfinite(t).sum() < len(t)
    t, lay = rc.cast_layers(o[:0], d[:0])
    assert t.shape == lay.shape == (0,)
    bad = o.copy()
    bad[0, 0] = np.nan
    with pytest.raises(sim.errors.ConfigError, match="finite"):
        rc.cast_layers(bad, d)


# -- (b) analytic scenes ------------------------------------------------------------------------
def _sphere_scene(radius: float, subdivisions: int) -> Scene:
    s = Scene("sphere")
    s.add_prefab(Prefab("ball", [Part("main", prim.sphere(np.random.default_rng(0), radius=radius,
                                                          subdivisions=subdivisions)["main"])], layer="wall"))
    s.add_instance(Instance("ball"))
    return s


@pytest.mark.parametrize("backend", ["warp", "embree"])
def test_inside_icosphere(backend):
    r = 10.0
    scene = _sphere_scene(r, 5)
    wm = scene.world_mesh()
    c = np.array([0.0, 0.0, r])  # the generator puts the sphere's base at z = 0
    tri = wm.triangles()
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d_min = np.abs(np.einsum("fk,fk->f", n, tri[:, 0] - c)).min()  # closest face plane: faceting tolerance
    assert r - d_min < 0.01
    spec = custom_spec(el=tuple(np.linspace(80, -80, 33)), columns=180, max_range=50.0)
    sc = get_raycaster(scene, backend, WARP_DEVICE if backend == "warp" else None).cast(spec, pose_matrix(c))
    assert sc.hit.all()
    assert sc.range.min() >= d_min - 1e-4 and sc.range.max() <= r + 1e-4
    # points are in the sensor frame (here a pure translation), normals face the sensor (inwards)
    np.testing.assert_allclose(np.linalg.norm(sc.points[0].astype(np.float64), axis=-1), sc.range[0], atol=1e-4)
    p_unit = sc.points[0] / np.linalg.norm(sc.points[0], axis=-1, keepdims=True)
    assert np.all(np.einsum("hwk,hwk->hw", sc.normal[0], p_unit) < -0.99)
    assert np.all(sc.label == scene.layers.id_of("wall")) and np.all(sc.instance == 1)


@pytest.mark.parametrize("backend", ["warp", "embree"])
def test_plane_ranges_and_intensity(backend):
    h = 2.5
    refl, att = 0.8, 0.01
    scene = _plane_scene(reflectivity=refl)
    el = np.array([-3.0, -7.0, -15.0, -30.0, -60.0, -89.0])
    spec = custom_spec(el=tuple(el), columns=90, attenuation_per_m=att, max_range=200.0)
    sc = get_raycaster(scene, backend, WARP_DEVICE if backend == "warp" else None).cast(
        spec, pose_matrix((3.0, -2.0, h), (4.0, -6.0, 30.0)))
    # the beam's angle to the plane normal: from the world-frame ray directions
    _, d = spec.ray_pattern()
    T = pose_matrix((3.0, -2.0, h), (4.0, -6.0, 30.0))
    dw = d @ T[:3, :3].T
    cos_n = -dw[..., 2]
    expect = np.where(cos_n > 0, h / np.where(cos_n > 0, cos_n, 1), 0.0)
    xy = T[:2, 3] + expect[..., None] * dw[..., :2]
    inside = np.abs(xy).max(-1) < 100.0  # the plane is 200 m square
    expect = np.where((expect > 0) & (expect <= spec.max_range) & inside, expect, 0.0)
    clear = np.abs(np.abs(xy).max(-1) - 100.0) > 1e-2  # not grazing the plane's edge
    assert np.array_equal(sc.hit[0][clear], (expect > 0)[clear])
    m = sc.hit[0] & clear
    assert m.sum() > 300
    np.testing.assert_allclose(sc.range[0][m], expect[m], rtol=2e-6, atol=1e-4)
    np.testing.assert_allclose(sc.normal[0][m], np.broadcast_to([0, 0, 1.0], (m.sum(), 3)), atol=1e-6)
    np.testing.assert_allclose(sc.intensity[0][m], refl * cos_n[m] * np.exp(-2 * att * expect[m]), rtol=1e-4, atol=1e-6)
    pw = sc.points_world(0)
    np.testing.assert_allclose(pw[m][:, 2], 0.0, atol=1e-4)
    nohit = ~sc.hit[0]
    assert nohit.sum() > 50
    assert np.all(sc.range[0][nohit] == 0) and np.all(sc.label[0][nohit] == 0) and np.all(sc.intensity[0][nohit] == 0)


@pytest.mark.parametrize("backend", ["warp", "embree"])
def test_min_and_max_range(backend):
    scene = _plane_scene()
    spec = custom_spec(el=(-90.0 + 1e-3,), columns=8, min_range=3.0, max_range=10.0)
    rc = get_raycaster(scene, backend, WARP_DEVICE if backend == "warp" else None)
    heights = [2.0, 5.0, 12.0]
    sc = rc.cast(spec, np.stack([pose_matrix((0, 0, z)) for z in heights]))
    assert not sc.hit[0].any() and sc.hit[1].all() and not sc.hit[2].any()
    np.testing.assert_allclose(sc.range[1], 5.0, atol=1e-4)


# -- (c) backend equality -----------------------------------------------------------------------
def test_warp_equals_embree(rscene, casters):
    spec = sim.lidar_preset("os1-64", columns=512, noise=True)
    P = np.stack([pose_from_xyzyaw(0.5, 0.5, 1.8, 10.0), pose_from_xyzyaw(-6.0, 3.0, 1.2, 200.0)])
    a = casters["warp"].cast(spec, P, seed=5)
    b = casters["embree"].cast(spec, P, seed=5)
    assert a.range.shape == (2, 64, 512) and a.points.shape == (2, 64, 512, 3)
    assert a.range.dtype == np.float32 and a.label.dtype == np.uint16 and a.instance.dtype == np.uint32
    assert a.hit.dtype == bool and a.normal.dtype == np.float32 and a.intensity.dtype == np.float32
    assert (a.hit != b.hit).mean() < 1e-3
    both = a.hit & b.hit
    assert both.mean() > 0.25  # the upper beams see the sky
    np.testing.assert_allclose(a.range[both], b.range[both], atol=1e-4, rtol=0)
    np.testing.assert_allclose(a.points[both], b.points[both], atol=1e-4, rtol=0)
    assert (a.label[both] != b.label[both]).mean() < 1e-3
    assert (a.instance[both] != b.instance[both]).mean() < 1e-3
    same_face = both & (a.instance == b.instance)
    np.testing.assert_allclose(a.intensity[same_face], b.intensity[same_face], atol=1e-4)
    # rays with no return read as zeros everywhere
    for sc in (a, b):
        assert np.all(sc.range[~sc.hit] == 0) and np.all(sc.points[~sc.hit] == 0) and np.all(sc.label[~sc.hit] == 0)
        assert np.all(sc.range[sc.hit] >= spec.min_range) and np.all(sc.range[sc.hit] <= spec.max_range)
        assert np.all((sc.intensity >= 0) & (sc.intensity <= 1))


# -- (d) noise -----------------------------------------------------------------------------------
def test_noise_deterministic(rscene, casters):
    spec = sim.lidar_preset("os1-64", columns=512, noise=True)
    P = pose_from_xyzyaw(0.5, 0.5, 1.8, 10.0)
    for rc in casters.values():
        a, b, c = rc.cast(spec, P, seed=11), rc.cast(spec, P, seed=11), rc.cast(spec, P, seed=12)
        for k in OUTPUTS:
            assert np.array_equal(getattr(a, k), getattr(b, k)), k
        assert not np.array_equal(a.range, c.range) and not np.array_equal(a.hit, c.hit)
    # noise-free specs ignore the seed
    clean = sim.lidar_preset("os1-64", columns=512)
    r = casters["warp"]
    assert np.array_equal(r.cast(clean, P, seed=1).range, r.cast(clean, P, seed=2).range)


@pytest.mark.needs_embree
def test_results_independent_of_threads_and_chunks(rscene):
    spec = sim.lidar_preset("os1-64", columns=512, noise=True)
    P = np.stack([pose_from_xyzyaw(0.5, 0.5, 1.8, 10.0), pose_from_xyzyaw(2.0, -3.0, 1.5, 90.0)])
    w1 = get_raycaster(rscene, "warp", "cpu", threads=1).cast(spec, P, seed=3)
    w2 = get_raycaster(rscene, "warp", "cpu", threads=2, chunks_per_thread=7).cast(spec, P, seed=3)
    e1_rc = get_raycaster(rscene, "embree", threads=1)
    e1 = e1_rc.cast(spec, P, seed=3)
    assert e1_rc.last_stats["threads"] == 1
    e2_rc = get_raycaster(rscene, "embree", threads=2, min_parallel_rays=0, chunk_rays=3000)
    e2 = e2_rc.cast(spec, P, seed=3)
    assert e2_rc.last_stats["threads"] == 2 and e2_rc.last_stats["chunks"] == 2 * 11
    for k in OUTPUTS:
        assert np.array_equal(getattr(w1, k), getattr(w2, k)), k
        assert np.array_equal(getattr(e1, k), getattr(e2, k)), k
    # low-level queries through the pool too, and a moved instance reaches them
    rng = np.random.default_rng(1)
    o = np.column_stack([rng.uniform(-10, 10, (20000, 2)), np.full(20000, 1.5)])
    d = rng.normal(size=(20000, 3))
    for rc in (e1_rc, e2_rc):
        rc.set_instance_pose(2, pose_from_xyzyaw(0.0, 0.0, 0.0, 45.0))
    h1, h2 = e1_rc.cast_rays(o, d), e2_rc.cast_rays(o, d)
    assert np.array_equal(h1.face, h2.face) and np.array_equal(h1.t, h2.t)
    assert np.any(h2.instance == 2)
    e2_rc.close()
    assert np.array_equal(e2_rc.cast(spec, P, seed=3).hit, e2_rc.cast(spec, P, seed=3).hit)  # usable after close


@pytest.mark.parametrize("backend", ["warp", "embree"])
def test_noise_statistics(backend):
    h = 4.0
    scene = _plane_scene(reflectivity=1.0)
    sigma = 0.05
    el = tuple(np.linspace(-5.0, -85.0, 40))
    spec = custom_spec(el=el, columns=512, max_range=50.0, attenuation_per_m=0.0)
    rc = get_raycaster(scene, backend, WARP_DEVICE if backend == "warp" else None)
    P = pose_matrix((0, 0, h))
    clean = rc.cast(spec, P)
    noisy = rc.cast(spec.with_(noise=NoiseModel(range_sigma_m=sigma)), P, seed=1)
    m = clean.hit[0] & noisy.hit[0]
    assert m.mean() > 0.99 * clean.hit[0].mean()
    res = (noisy.range[0] - clean.range[0])[m]
    assert abs(res.mean()) < 4 * sigma / np.sqrt(m.sum())
    assert abs(res.std() / sigma - 1) < 0.05
    # the point moves with the noisy range, along the beam
    o, d = spec.ray_pattern()
    n = spec.beam_origin_offset_m
    np.testing.assert_allclose(noisy.points[0][m], (o + (noisy.range[0] - n)[..., None] * d)[m], atol=1e-5)
    # dropout rises with range (a flat plane: range grows as the beams flatten)
    drop = spec.with_(noise=NoiseModel(dropout_base=0.02, dropout_range=0.9))
    dr = rc.cast(drop, P, seed=2)
    rng_clean = clean.range[0]
    near = clean.hit[0] & (rng_clean < 10)
    far = clean.hit[0] & (rng_clean > 25)
    rate_near = 1 - dr.hit[0][near].mean()
    rate_far = 1 - dr.hit[0][far].mean()
    q_near = (0.02 + 0.9 * (rng_clean[near] / 50.0) ** 2).mean()
    q_far = (0.02 + 0.9 * (rng_clean[far] / 50.0) ** 2).mean()
    assert rate_far > rate_near + 0.2
    assert abs(rate_near - q_near) < 0.03 and abs(rate_far - q_far) < 0.05
    # and with low intensity: a dark plane drops more than a bright one
    dark_scene = _plane_scene(reflectivity=0.1)
    low = spec.with_(noise=NoiseModel(dropout_low_intensity=0.8))
    bright = rc.cast(low, P, seed=4)
    dark = get_raycaster(dark_scene, backend, WARP_DEVICE if backend == "warp" else None).cast(low, P, seed=4)
    assert (1 - dark.hit[0][clean.hit[0]].mean()) > (1 - bright.hit[0][clean.hit[0]].mean()) + 0.2


# -- (e) dynamic instances -------------------------------------------------------------------------
@pytest.mark.parametrize("backend", ["warp", "embree"])
def test_set_instance_pose_equals_fresh_build(backend):
    opts = {"device": WARP_DEVICE} if backend == "warp" else {}
    scene = random_scene(3, n_objects=6, dynamic_box=True)
    iid = len(scene.instances)
    assert scene.instances[iid - 1].dynamic
    assert get_raycaster(scene, backend, **opts).dynamic_instances == [iid]
    verts0 = scene.world_mesh().vertices.copy()
    pose0 = scene.instances[iid - 1].pose.copy()
    spec = custom_spec(el=tuple(np.linspace(5, -30, 16)), columns=256, max_range=60.0)
    P = pose_from_xyzyaw(0.0, 0.0, 1.5, 0.0)  # looking along +x at the mover (x = 4)
    rc = get_raycaster(scene, backend, **opts)
    before = rc.cast(spec, P)
    col = spec.columns // 2  # straight ahead
    assert np.any(before.instance[0, :, col] == iid)
    new_pose = pose_from_xyzyaw(-5.0, 6.0, 0.0, 35.0)
    rc.set_instance_pose(iid, new_pose)
    after = rc.cast(spec, P)
    assert not np.any(after.instance[0, :, col] == iid)
    assert np.any(after.instance == iid)  # seen at its new place
    np.testing.assert_array_equal(rc.instance_pose(iid), new_pose)
    # the scene is untouched
    np.testing.assert_array_equal(scene.instances[iid - 1].pose, pose0)
    np.testing.assert_array_equal(scene.world_mesh().vertices, verts0)
    # equals a caster built fresh on a scene with the instance at the new pose
    moved = random_scene(3, n_objects=6, dynamic_box=True)
    moved.instances[iid - 1].pose = new_pose
    moved.invalidate()
    fresh_rc = get_raycaster(moved, backend, **opts)
    np.testing.assert_array_equal(rc.vertices, fresh_rc.vertices)
    fresh = fresh_rc.cast(spec, P)
    assert np.array_equal(after.hit, fresh.hit)
    np.testing.assert_allclose(after.range, fresh.range, atol=1e-5)
    assert (after.instance != fresh.instance).mean() < 1e-3
    # moving back restores the first scan; closest_point follows the move too
    rc.set_instance_pose(iid, pose0)
    np.testing.assert_allclose(rc.cast(spec, P).range, before.range, atol=1e-5)
    dist, face = rc.closest_point(np.array([[4.0, 0.0, 3.0]]))
    assert scene.world_mesh().face_instance[face[0]] == iid
    with pytest.raises(sim.ConfigError):
        rc.set_instance_pose(iid + 1, pose0)


# -- (f) batching -----------------------------------------------------------------------------------
def test_batch_equals_single_casts(rscene, casters):
    spec = sim.lidar_preset("os1-64", columns=512, noise=True)
    rng = np.random.default_rng(0)
    P = np.stack([pose_from_xyzyaw(*rng.uniform(-5, 5, 2), 1.7, rng.uniform(0, 360)) for _ in range(4)])
    for rc in casters.values():
        batch = rc.cast(spec, P, seed=9)
        assert len(batch) == 4 and batch.range.shape == (4, 64, 512)
        for i in range(4):
            one = rc.cast(spec, P[i], seed=9, pose_offset=i)
            for k in OUTPUTS:
                assert np.array_equal(getattr(batch, k)[i], getattr(one, k)[0]), (rc.backend, i, k)
        np.testing.assert_array_equal(batch.poses, P)


def test_cast_frames_equals_one_cast_per_frame(rscene, casters):
    """Per-frame noise models (a scenario's lidar_noise) cast as one batch: each scan is the
    one-pose cast of its own spec at its own noise key, bit for bit, spec included; specs that
    differ in more than their noise (and one pose) take the per-frame casts."""
    from dataclasses import replace

    from sim.backends._common import same_but_noise

    base = sim.lidar_preset("os1-64", columns=512, noise=True)
    nm = base.noise
    specs = [replace(base, noise=replace(nm, range_sigma_m=nm.range_sigma_m + 0.01 * k,
                                         dropout_base=min(1.0, nm.dropout_base + 0.1 * k))) for k in range(4)]
    assert same_but_noise(specs) and not same_but_noise([specs[0], sim.lidar_preset("os1-64", columns=1024)])
    rng = np.random.default_rng(3)
    P = np.stack([pose_from_xyzyaw(*rng.uniform(-5, 5, 2), 1.7, rng.uniform(0, 360)) for _ in range(4)])
    offsets = [40, 41, 47, 100]  # (not consecutive: each frame keeps its own key)
    mixed = [specs[0], sim.lidar_preset("os1-64", columns=512), specs[2]]
    for rc in casters.values():
        got = rc.cast_frames(specs, P, seed=5, pose_offsets=offsets)
        assert len(got) == 4
        for k in range(4):
            one = rc.cast(specs[k], P[k:k + 1], seed=5, pose_offset=offsets[k])
            assert got[k].spec is specs[k] and len(got[k]) == 1
            for name in OUTPUTS:
                assert np.array_equal(getattr(got[k], name), getattr(one, name)), (rc.backend, k, name)
            np.testing.assert_array_equal(got[k].poses, P[k:k + 1])
        assert not np.array_equal(got[0].hit, got[3].hit)  # the noise models did differ
        for k, sc in enumerate(rc.cast_frames(mixed, P[:3], seed=5)):  # (default offsets 0, 1, 2)
            one = rc.cast(mixed[k], P[k:k + 1], seed=5, pose_offset=k)
            assert sc.spec is mixed[k] and np.array_equal(sc.range, one.range) and np.array_equal(sc.instance, one.instance)
        with pytest.raises(sim.ConfigError, match="pose_offsets"):
            rc.cast_frames(specs, P, pose_offsets=[1, 2])
        with pytest.raises(sim.ConfigError, match="specs"):
            rc.cast_frames(specs[:2], P)
    for backend, opts in (("warp", {"device": "cpu"}), ("embree", {})):  # an empty scene: every ray misses
        rc = get_raycaster(Scene("empty"), backend, **opts)
        got = rc.cast_frames(specs[:2], P[:2], seed=5, pose_offsets=offsets[:2])
        for k in range(2):
            one = rc.cast(specs[k], P[k:k + 1], seed=5, pose_offset=offsets[k])
            assert got[k].spec is specs[k] and not got[k].hit.any()
            for name in OUTPUTS:
                assert np.array_equal(getattr(got[k], name), getattr(one, name)), (backend, k, name)


# -- (g) Ouster beam-origin offset -------------------------------------------------------------------
@pytest.mark.parametrize("backend", ["warp", "embree"])
def test_beam_origin_offset_convention(backend):
    """A wall at x = D in front of an OS1-64: range = n + t with t from the beam origin."""
    D = 6.0
    s = Scene("wall")
    s.add_prefab(Prefab("wall", [Part("main", prim.box_mesh((0.2, 400.0, 400.0), (0.1, 0.0, 0.0)))], layer="wall"))
    s.add_instance(Instance("wall", pose_from_xyzyaw(D, 0.0, 0.0, 0.0)))
    spec = sim.lidar_preset("os1-64", columns=512)
    n = spec.beam_origin_offset_m
    assert n > 0.01
    sc = get_raycaster(s, backend, WARP_DEVICE if backend == "warp" else None).cast(spec, np.eye(4))
    o, d = spec.ray_pattern()
    front = d[..., 0] > 0.2
    t = (D - o[..., 0]) / np.where(front, d[..., 0], 1.0)
    expect = n + t
    assert sc.hit[0][front].all() and not sc.hit[0][d[..., 0] < -0.2].any()
    np.testing.assert_allclose(sc.range[0][front], expect[front], atol=1e-4)
    np.testing.assert_allclose(sc.points[0][front][:, 0], D, atol=1e-4)
    # range counts the beam origin's offset n on top of the beam length |point - beam origin|
    beam_len = np.linalg.norm(sc.points[0][front] - o[front], axis=-1)
    np.testing.assert_allclose(sc.range[0][front] - beam_len, n, atol=1e-4)


# -- API ------------------------------------------------------------------------------------------------
@pytest.mark.needs_embree
def test_lidarspec_cast_caches_per_scene():
    scene = random_scene(5, n_objects=4)
    spec = custom_spec()
    a = spec.cast(scene, pose_matrix((0, 0, 1.5)), backend="embree")
    rc = cached_raycaster(scene, "embree")
    assert cached_raycaster(scene, "embree") is rc and rc.backend == "embree"
    b = spec.cast(scene, np.stack([pose_matrix((0, 0, 1.5))]), backend="embree")
    assert np.array_equal(a.range, b.range)
    scene.instances[1].pose = pose_from_xyzyaw(100.0, 100.0, 0.0)
    scene.invalidate()
    assert cached_raycaster(scene, "embree") is not rc
    w = spec.cast(scene, pose_matrix((0, 0, 1.5)), backend="warp", device="cpu")
    assert cached_raycaster(scene, "warp", "cpu").backend == "warp" and w.range.shape == (1, 4, 64)
    assert resolve_backend("auto", "cpu") == ("embree", "cpu")
    with pytest.raises(sim.ConfigError):
        resolve_backend("optix")
    with pytest.raises(sim.ConfigError):
        get_raycaster(scene, "embree", "cuda")
    with pytest.raises(sim.ConfigError):
        spec.cast(scene, np.eye(3))


@pytest.mark.needs_embree
def test_cache_is_dropped_with_the_scene():
    import gc

    from sim import backends

    scene = random_scene(6, n_objects=3)
    custom_spec().cast(scene, np.eye(4), backend="embree")
    assert scene in backends._cache
    n = len(backends._cache)
    del scene
    gc.collect()
    assert len(backends._cache) == n - 1


@pytest.mark.needs_embree
def test_closest_point_and_empty_scene(casters):
    pts = np.array([[20.0, 20.0, 3.0], [20.0, -20.0, 0.5]])
    for rc in casters.values():
        dist, face = rc.closest_point(pts)
        np.testing.assert_allclose(dist, [3.0, 0.5], atol=1e-5)
        assert np.all(rc.face_layer[face] == 1)  # ground
        dist, face = rc.closest_point(pts, max_dist=1.0)
        assert np.isinf(dist[0]) and face[0] == -1 and face[1] >= 0
    empty = Scene("empty")
    spec = custom_spec()
    for backend, opts in (("warp", {"device": "cpu"}), ("embree", {})):
        rc = get_raycaster(empty, backend, **opts)
        sc = rc.cast(spec, np.eye(4))
        assert not sc.hit.any() and sc.range.shape == (1, 4, 64)
        assert not rc.cast_rays(np.zeros((2, 3)), np.ones((2, 3))).hit.any()


def test_import_sim_does_not_import_backends():
    code = "import sys, sim; sim.lidar_preset('os1-64'); print(any(m.split('.')[0] in ('warp', 'embreex', 'open3d') for m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
