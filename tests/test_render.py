"""MuJoCo camera rendering: labels and depth agree with a ray cast through every pixel centre,
geometry lands where the scene puts it, outputs are deterministic, appearance never touches
labels, and bad input fails with one line. CPU only (EGL/llvmpipe or OSMesa); the whole GL part
is skipped, with the reason, when no headless GL backend works."""
from __future__ import annotations

import json

import numpy as np
import pytest

from sim.errors import ConfigError, SimgenError
from sim.scene import Instance, Material, MeshData, Part, Prefab, Scene
from sim.sensors.camera import (Appearance, CameraSpec, Frames, camera_preset, check_poses,
                                list_camera_presets)
from sim.transforms import pose_matrix

from _scenes import box_mesh as _box


# -- fixtures ---------------------------------------------------------------------------------
def _sphere(radius, n=12, center=(0, 0, 0)) -> MeshData:
    th = np.linspace(0, np.pi, n + 1)
    ph = np.linspace(0, 2 * np.pi, 2 * n, endpoint=False)
    v = [[0, 0, radius]]
    for t in th[1:-1]:
        for p in ph:
            v.append([radius * np.sin(t) * np.cos(p), radius * np.sin(t) * np.sin(p), radius * np.cos(t)])
    v.append([0, 0, -radius])
    v = np.array(v) + center
    m = 2 * n
    f = [[0, 1 + (j + 1) % m, 1 + j] for j in range(m)]
    for i in range(n - 2):
        a, b = 1 + i * m, 1 + (i + 1) * m
        for j in range(m):
            f += [[a + j, a + (j + 1) % m, b + j], [a + (j + 1) % m, b + (j + 1) % m, b + j]]
    last = len(v) - 1
    a = 1 + (n - 2) * m
    f += [[a + j, a + (j + 1) % m, last] for j in range(m)]
    return MeshData(v, np.array(f))


def _cylinder(radius, height, n=16) -> MeshData:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([radius * np.cos(a), radius * np.sin(a)], 1)
    v = np.vstack([np.c_[ring, np.zeros(n)], np.c_[ring, np.full(n, height)], [[0, 0, 0], [0, 0, height]]])
    f = []
    for j in range(n):
        k = (j + 1) % n
        f += [[j, k, n + k], [j, n + k, n + j], [2 * n, k, j], [2 * n + 1, n + j, n + k]]
    return MeshData(v, np.array(f))


def make_scene() -> Scene:
    """Ground plane, houses (yawed), trees (two parts, two layers, scaled), cars (non-uniform
    scale, one tilted in roll and pitch), a post given by a non-rigid pose, textured materials."""
    s = Scene("render-test", 0)
    s.add_material(Material("grass", (0.3, 0.6, 0.25, 1), texture="grass", texture_scale=0.5))
    s.add_material(Material("brick", (0.7, 0.35, 0.25, 1), texture="brick", texture_scale=0.5))
    s.add_material(Material("bark", (0.4, 0.3, 0.2, 1)))
    s.add_material(Material("leaf", (0.2, 0.5, 0.2, 1), texture="leaves"))
    s.add_material(Material("paint", (0.1, 0.2, 0.8, 1), texture="checker"))
    s.add_material(Material("glass", (0.6, 0.8, 0.9, 0.4)))
    plane = MeshData(np.array([[-40, -40, 0], [40, -40, 0], [40, 40, 0], [-40, 40, 0]], float),
                     np.array([[0, 1, 2], [0, 2, 3]]))
    s.add_prefab(Prefab("ground", [Part("main", plane)], layer="ground", material="grass"))
    s.add_prefab(Prefab("house", [Part("main", _box((4, 6, 3), (0, 0, 1.5)))], layer="building", material="brick"))
    s.add_prefab(Prefab("tree", [Part("trunk", _cylinder(0.2, 2.0), layer="tree_trunk", material="bark"),
                                 Part("canopy", _sphere(1.2), transform=pose_matrix((0, 0, 2.6)),
                                      layer="tree_canopy", material="leaf")]))
    s.add_prefab(Prefab("car", [Part("body", _box((1, 1, 1), (0, 0, 0.5)), material="paint"),
                                Part("window", _box((0.5, 0.9, 0.3), (0.1, 0, 1.1)), layer="window",
                                     material="glass")], layer="car"))
    s.add_instance(Instance("ground"))
    s.add_instance(Instance("house", pose_matrix((12, 3, 0), (0, 0, 20))))
    s.add_instance(Instance("house", pose_matrix((15, -6, 0), (0, 0, -10))))
    for k, (x, y) in enumerate([(8, -2), (9, 1.5), (20, 8), (6, 4)]):
        s.add_instance(Instance("tree", pose_matrix((x, y, 0), (0, 0, 30 * k)), scale=1 + 0.1 * k))
    s.add_instance(Instance("car", pose_matrix((7, 0, 0), (0, 0, 5)), scale=(4, 1.8, 1.4)))
    s.add_instance(Instance("car", pose_matrix((10, -3, 0.8), (10, 20, 45))))
    sheared = pose_matrix((5, -3, 0), (0, 0, 15))
    sheared[:3, :3] = sheared[:3, :3] @ np.array([[1, 0.3, 0], [0, 1, 0], [0, 0, 1.0]])
    s.add_instance(Instance("house", sheared, scale=(0.2, 0.2, 1.0)))
    return s


CAMERA = CameraSpec("test-160x120", 160, 120, fovy_deg=60.0, near=0.05, far=200.0)
# an off-centre, non-square-pixel pinhole: checks the frustum maths
CAMERA_ODD = CameraSpec("odd", 150, 100, fx=110.0, fy=95.0, cx=70.0, cy=55.5, near=0.1, far=150.0)
POSES = np.stack([pose_matrix((0, 0, 1.6), (0, 5, 0)),
                  pose_matrix((0, -2, 1.6), (0, 10, 10)),
                  pose_matrix((14, 12, 6), (0, 25, -80)),
                  pose_matrix((3, -1, 1.0), (4, -2, -20))])



@pytest.fixture(scope="module")
def scene():
    return make_scene()


@pytest.fixture(scope="module")
def renderer(gl_ok, scene):
    from sim.backends.mujoco_render import MujocoRenderer

    r = MujocoRenderer(scene, CAMERA)
    yield r
    r.close()


@pytest.fixture(scope="module")
def frames(renderer):
    return renderer.render(POSES)


# -- the reference: a ray cast through every pixel centre ------------------------------------
def _moller_trumbore(tri: np.ndarray, o: np.ndarray, d: np.ndarray, max_t: float, chunk: int = 256):
    """Brute force closest hit (t, face) of rays against all triangles, numpy, double-sided."""
    v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    T = np.full(len(o), np.inf)
    F = np.full(len(o), -1)
    for s in range(0, len(o), chunk):
        oo, dd = o[s:s + chunk, None, :], d[s:s + chunk, None, :]
        p = np.cross(dd, e2[None])
        det = np.einsum("ijk,jk->ij", p, e1)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        tv = oo - v0[None]
        u = np.einsum("ijk,ijk->ij", tv, p) * inv
        q = np.cross(tv, e1[None])
        v = np.einsum("ijk,ijk->ij", dd, q) * inv
        t = np.einsum("ijk,jk->ij", q, e2) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9) & (t < max_t)
        t = np.where(hit, t, np.inf)
        j = np.argmin(t, axis=1)
        T[s:s + chunk] = t[np.arange(len(j)), j]
        F[s:s + chunk] = np.where(np.isfinite(T[s:s + chunk]), j, -1)
    return T, F


def raycast_pixels(scene: Scene, spec: CameraSpec, pose: np.ndarray, backend: str = "auto"):
    """(layer, instance, z-depth) images of rays through the pixel centres; z-depth 0 = no hit.

    backend "embree"/"warp": the project's LiDAR ray caster; "numpy": brute force; "auto":
    Embree if it is installed, else brute force."""
    d_cam = spec.ray_directions().reshape(-1, 3)
    norm = np.linalg.norm(d_cam, axis=1)
    dirs = (d_cam / norm[:, None]) @ pose[:3, :3].T
    origins = np.broadcast_to(pose[:3, 3], dirs.shape).copy()
    wm = scene.world_mesh()
    if backend in ("auto", "embree", "warp"):
        try:
            from sim.backends import get_raycaster

            rc = get_raycaster(scene, backend="embree" if backend == "auto" else backend)
            h = rc.cast_rays(origins, dirs, spec.far)
            t = np.asarray(h.t, np.float64)
            layer, inst = np.asarray(h.layer), np.asarray(h.instance)
            hit = np.asarray(h.face) >= 0
            backend = "done"
        except ImportError:
            if backend != "auto":
                raise
    if backend != "done":
        t, face = _moller_trumbore(wm.triangles(), origins, dirs, spec.far)
        hit = face >= 0
        layer = np.where(hit, wm.face_layer[np.maximum(face, 0)], 0)
        inst = np.where(hit, wm.face_instance[np.maximum(face, 0)], 0)
    z = np.where(hit, t / norm, 0.0)
    H, W = spec.height, spec.width
    return layer.reshape(H, W), inst.reshape(H, W), z.reshape(H, W)


def _has_other_neighbour(ref: np.ndarray) -> np.ndarray:
    """True where a pixel's 8-neighbourhood in ``ref`` holds a different value (a silhouette edge)."""
    H, W = ref.shape
    p = np.pad(ref, 1, mode="edge")
    out = np.zeros((H, W), bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            out |= p[1 + dy:1 + dy + H, 1 + dx:1 + dx + W] != ref
    return out


def _check_consistent(frames: Frames, scene: Scene, backend: str = "auto") -> None:
    for i, pose in enumerate(frames.poses):
        lay, inst, z = raycast_pixels(scene, frames.spec, pose, backend)
        for name, img, ref in (("semantic", frames.semantic[i], lay), ("instance", frames.instance[i], inst)):
            bad = img != ref
            frac = bad.mean()
            assert frac <= 0.005, f"frame {i}: {name} disagrees with the ray cast on {100 * frac:.2f}% of pixels"
            edge = _has_other_neighbour(ref) | _has_other_neighbour(img.astype(ref.dtype))
            assert np.all(edge[bad]), (f"frame {i}: {name} mismatches off silhouette edges at "
                                       f"{np.argwhere(bad & ~edge)[:5].tolist()}")
        both = (frames.depth[i] > 0) & (z > 0) & (frames.instance[i] == inst)
        assert both.mean() > 0.3
        rel = np.abs(frames.depth[i][both] - z[both]) / z[both]
        assert rel.max() < 0.01, f"frame {i}: depth differs from the ray cast by up to {100 * rel.max():.3f}%"
        assert np.median(rel) < 1e-4
        sky = (frames.semantic[i] == 0)
        assert np.all(frames.depth[i][sky] == 0) and np.all(frames.instance[i][sky] == 0)


# -- camera spec, presets, poses (no GL) ------------------------------------------------------
def test_presets_and_intrinsics():
    assert {"rgb-960x540", "rgb-640x480", "rgb-320x240"} <= set(list_camera_presets())
    c = camera_preset("rgb-960x540")
    assert (c.width, c.height) == (960, 540) and "[THESIS]" in c.source
    fx, fy, cx, cy = c.intrinsics
    assert fx == fy == pytest.approx(270 / np.tan(np.radians(30)))
    assert (cx, cy) == (479.5, 269.5)
    assert c.fovy == pytest.approx(60.0)
    # a pixel-centre ray projects back to its pixel
    d = c.ray_directions()
    uv = c.project(d[[0, 100, 539], [0, 500, 959]])
    np.testing.assert_allclose(uv, [[0, 0], [500, 100], [959, 539]], atol=1e-9)
    assert camera_preset("rgb-640x480", far=50.0).far == 50.0
    odd = camera_preset("rgb-320x240", fx=300.0, fy=280.0)
    assert odd.fovy_deg is None and odd.intrinsics[:2] == (300.0, 280.0)


@pytest.mark.parametrize("kw, field", [
    (dict(width=0), "width"), (dict(width=10.5), "width"), (dict(height=100000), "height"),
    (dict(fovy_deg=0.0), "fovy_deg"), (dict(fovy_deg=180.0), "fovy_deg"), (dict(fovy_deg=float("nan")), "fovy_deg"),
    (dict(near=0.0), "near"), (dict(far=0.01), "far"), (dict(fovy_deg=None), "fovy_deg"),
    (dict(fovy_deg=None, fx=-1.0, fy=100.0), "fx"), (dict(fovy_deg=None, fx=100.0, fy=100.0, cx=500.0), "cx"),
    (dict(fx=100.0, fy=100.0), "fovy_deg"),
])
def test_bad_camera_spec_one_line(kw, field):
    base = dict(name="c", width=64, height=48, fovy_deg=60.0)
    base.update(kw)
    with pytest.raises(ConfigError) as e:
        CameraSpec(**base).validate()
    assert e.value.field == field and "\n" not in str(e.value)
    with pytest.raises(ConfigError):
        camera_preset("no-such-camera")


def test_bad_poses_one_line():
    P = np.repeat(np.eye(4)[None], 3, 0)
    P[1, 0, 3] = np.nan
    with pytest.raises(ConfigError, match=r"poses\[1\].*NaN") as e:
        check_poses(P)
    assert "\n" not in str(e.value)
    with pytest.raises(ConfigError, match="rigid"):
        check_poses(np.diag([2.0, 1, 1, 1]))
    with pytest.raises(ConfigError, match="shape"):
        check_poses(np.zeros((3, 3)))


def test_appearance_seeded():
    a, b = Appearance.from_seed(7), Appearance.from_seed(7)
    assert a == b and a != Appearance.from_seed(8)
    assert Appearance.from_seed(1, "night").time_of_day == "night"
    assert {Appearance.from_seed(s).time_of_day for s in range(40)} == {"dawn", "noon", "dusk", "night"}
    with pytest.raises(ConfigError, match="time_of_day"):
        Appearance(time_of_day="teatime")
    np.testing.assert_array_equal(Appearance.default().material_factor("x"), 1.0)


# -- model compilation (no GL context) --------------------------------------------------------
def test_model_geometry_matches_world_mesh(gl_ok, scene):
    """Every geom's vertices, as MuJoCo holds them (after its re-centring to the inertial frame),
    are the scene's world-mesh vertices of that part; mesh assets are shared between instances."""
    from scipy.spatial import cKDTree

    from sim.backends.mujoco_render import compile_scene

    cs = compile_scene(scene)
    assert compile_scene(scene) is cs  # cached
    wm = scene.world_mesh()
    parts = [(iid, part) for iid, inst, part, T in scene.iter_parts() if part.mesh.n_faces]
    assert cs.ngeom == len(parts)
    start = {}
    for iid, inst, part, T in scene.iter_parts():
        start.setdefault(iid, wm.instance_vertices[iid - 1, 0])
    off = dict(start)
    for g, (iid, part) in enumerate(parts):
        n = len(part.mesh.vertices)
        ref = wm.vertices[off[iid]:off[iid] + n].astype(np.float64)
        off[iid] += n
        got = cs.world_vertices(g)
        d1, _ = cKDTree(ref).query(got)
        d2, _ = cKDTree(got).query(ref)
        assert max(d1.max(), d2.max()) < 1e-4, f"geom {g} is off by {max(d1.max(), d2.max())} m"
        assert cs.geom_instance[g] == iid
        assert cs.geom_layer[g] == scene.layers.id_of(scene.part_layer(scene.instances[iid - 1], part))
    # houses 1 and 2 share one asset; the scaled trees and the sheared house do not
    assert cs.model.geom_dataid[parts.index((2, scene.prefabs["house"].parts[0]))] == \
        cs.model.geom_dataid[parts.index((3, scene.prefabs["house"].parts[0]))]
    assert cs.n_meshes < cs.ngeom
    assert np.all(cs.model.geom_contype == 0) and np.all(cs.model.geom_conaffinity == 0)
    assert cs.model.vis.quality.offsamples == 0


def test_compile_does_not_mutate_scene_and_recompiles_on_change(gl_ok):
    from sim.backends.mujoco_render import compile_scene, scene_fingerprint

    s = make_scene()
    before = scene_fingerprint(s)
    poses = [i.pose.copy() for i in s.instances]
    cs = compile_scene(s)
    assert scene_fingerprint(s) == before
    assert all(np.array_equal(a, i.pose) for a, i in zip(poses, s.instances))
    s.add_instance(Instance("tree", pose_matrix((3, 3, 0))))
    cs2 = compile_scene(s)
    assert cs2 is not cs and cs2.ngeom == cs.ngeom + 2


# -- rendering --------------------------------------------------------------------------------
def test_labels_and_depth_match_raycast(frames, scene):
    assert frames.rgb.shape == (len(POSES), 120, 160, 3) and frames.rgb.dtype == np.uint8
    assert frames.semantic.dtype == np.uint16 and frames.instance.dtype == np.uint32
    assert frames.depth.dtype == np.float32
    _check_consistent(frames, scene, "auto")


def test_consistency_independent_of_lidar_backend(frames, scene):
    """The numpy brute-force ray cast (the slow, obvious twin) agrees too, on one frame."""
    _check_consistent(frames[0], scene, "numpy")


def test_layer_ids_are_the_lidar_table(frames, scene):
    """Camera segmentation and LiDAR labels use the same scene.layers ids."""
    from sim.sensors import lidar_preset

    ids = set(np.unique(frames.semantic).tolist()) - {0}
    names = {scene.layers[i].name for i in ids}
    assert {"ground", "building", "tree_trunk", "tree_canopy", "car"} <= names
    try:
        spec = lidar_preset("hdl-32e", columns=1024)
        scan = spec.cast(scene, frames.poses[:1], seed=0) if hasattr(spec, "cast") else None
    except ImportError:
        scan = None
    if scan is not None:
        lidar_ids = set(np.unique(scan.label).tolist()) - {0}
        assert lidar_ids <= {l.id for l in scene.layers}
        assert {scene.layers[i].name for i in lidar_ids & ids} >= {"ground", "building"}


def test_lookup_mode_for_large_layer_ids(gl_ok):
    """Layer ids above 255 cannot ride in one colour byte: the renderer falls back to geom ids
    and a numpy lookup, with the same results."""
    from sim.backends.mujoco_render import MujocoRenderer

    s = make_scene()
    s.layers.add("exotic", id=300)
    s.instances[1].layer = "exotic"
    s.invalidate()
    with MujocoRenderer(s, CAMERA) as r:
        assert not r.compiled.direct_codes
        f = r.render(POSES[:2])
    assert 300 in f.semantic
    _check_consistent(f, s)


def test_off_centre_intrinsics(gl_ok, scene):
    from sim.backends.mujoco_render import MujocoRenderer

    with MujocoRenderer(scene, CAMERA_ODD) as r:
        f = r.render(POSES[[0, 3]])
    _check_consistent(f, scene)


def test_box_appears_where_expected(gl_ok):
    """A box at a known pose covers exactly the pixels its corners project to; a wall at a known
    distance has a constant z-depth (along the optical axis, not the ray length)."""
    from sim.backends.mujoco_render import MujocoRenderer

    s = Scene("placement", 0)
    s.add_prefab(Prefab("box", [Part("main", _box((1, 2, 1), (0, 0, 0.5)))], layer="crate"))
    s.add_prefab(Prefab("wall", [Part("main", _box((0.1, 100, 100)))], layer="wall"))
    box_pose = pose_matrix((10.0, 1.0, 0.0), (0, 0, 30))
    s.add_instance(Instance("box", box_pose))
    s.add_instance(Instance("wall", pose_matrix((25.05, 0, 0))))
    cam_pose = pose_matrix((0, 0, 0.5), (0, 0, 0))
    with MujocoRenderer(s, CAMERA, skybox=False) as r:
        f = r.render(cam_pose)
    corners = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-1, 1) for z in (0, 1)], float)
    w = corners @ box_pose[:3, :3].T + box_pose[:3, 3]
    cam = (w - cam_pose[:3, 3]) @ cam_pose[:3, :3]
    uv = CAMERA.project(cam)
    rows, cols = np.nonzero(f.instance[0] == 1)
    assert abs(cols.min() - uv[:, 0].min()) <= 1.0 and abs(cols.max() - uv[:, 0].max()) <= 1.0
    assert abs(rows.min() - uv[:, 1].min()) <= 1.0 and abs(rows.max() - uv[:, 1].max()) <= 1.0
    wall = f.instance[0] == 2
    assert wall.mean() > 0.5 and np.all(f.semantic[0][wall] == s.layers.id_of("wall"))
    np.testing.assert_allclose(f.depth[0][wall], 25.0, rtol=1e-4)
    # the lit RGB pass draws the same geometry: black (no sky) exactly where nothing was hit
    lit = f.rgb[0].max(axis=-1) > 0
    empty = f.instance[0] == 0
    assert np.mean(lit == ~empty) > 0.995


def test_appearance_changes_rgb_not_labels(gl_ok, scene, frames):
    from sim.backends.mujoco_render import MujocoRenderer

    outs = []
    for seed in (1, 2):
        with MujocoRenderer(scene, CAMERA, Appearance.from_seed(seed, ("dawn", "noon")[seed - 1])) as r:
            outs.append(r.render(POSES[:2]))
    a, b = outs
    assert np.abs(a.rgb.astype(int) - b.rgb.astype(int)).mean() > 5
    for f in (a, b):
        np.testing.assert_array_equal(f.semantic, frames.semantic[:2])
        np.testing.assert_array_equal(f.instance, frames.instance[:2])
        np.testing.assert_array_equal(f.depth, frames.depth[:2])
    assert a.seed == 1 and a.appearance.time_of_day == "dawn"


def test_deterministic_png_bytes(gl_ok, scene, tmp_path):
    from sim.backends.mujoco_render import MujocoRenderer
    from sim.io.camera_export import write_frames

    digests = []
    for k in range(2):
        with MujocoRenderer(scene, CAMERA, Appearance.from_seed(5)) as r:
            f = r.render(POSES[:2])
        out = write_frames(tmp_path / f"run{k}", f)
        digests.append({p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()})
    assert digests[0].keys() == digests[1].keys() and len(digests[0]) == 2 * 6
    for name in digests[0]:
        assert digests[0][name] == digests[1][name], f"{name} differs between two identical renders"


def test_tiled_rendering_matches(gl_ok, scene, frames):
    from sim.backends.mujoco_render import MujocoRenderer

    with MujocoRenderer(scene, CAMERA, tiles=3) as r:
        f = r.render(POSES)
    for name in ("semantic", "instance"):
        np.testing.assert_array_equal(getattr(f, name), getattr(frames, name), err_msg=name)
    np.testing.assert_allclose(f.depth, frames.depth, rtol=1e-5)
    diff = np.abs(f.rgb.astype(int) - frames.rgb.astype(int))  # the rasteriser may round a pixel differently
    assert diff.max() <= 2 and (diff > 0).mean() < 1e-3


def test_renderer_pool_matches(gl_ok, scene, frames):
    from sim.backends.mujoco_render import RendererPool

    with RendererPool(scene, CAMERA, workers=2) as pool:
        f = pool.render(POSES)
        g = pool.render(POSES[:1], rgb=False)
    for name in ("semantic", "instance", "depth", "rgb"):
        np.testing.assert_array_equal(getattr(f, name), getattr(frames, name), err_msg=name)
    assert g.rgb is None and g.semantic.shape == (1, 120, 160)


def test_outputs_selectable_and_bad_pose(renderer):
    f = renderer.render(POSES[0], rgb=False, depth=False)
    assert f.rgb is None and f.depth is None and f.semantic.shape == (1, 120, 160)
    bad = POSES[:2].copy()
    bad[1, 2, 2] = np.nan
    with pytest.raises(ConfigError, match=r"poses\[1\]") as e:
        renderer.render(bad)
    assert "\n" not in str(e.value)


def test_close_is_clean(gl_ok, scene):
    """Renderers close idempotently, refuse work afterwards, and a process that leaves one open
    exits without noise."""
    import subprocess
    import sys
    from pathlib import Path

    from sim.backends.mujoco_render import MujocoRenderer

    r = MujocoRenderer(scene, CAMERA)
    r.close()
    r.close()
    with pytest.raises(SimgenError, match="closed"):
        r.render(POSES[0])
    root = Path(__file__).resolve().parent.parent
    code = ("import sys; sys.path[:0] = [%r, %r]; import numpy as np; from test_render import make_scene, CAMERA, POSES; "
            "from sim.backends.mujoco_render import MujocoRenderer; r = MujocoRenderer(make_scene(), CAMERA); "
            "f = r.render(POSES[:1]); r2 = MujocoRenderer(make_scene(), CAMERA); print(int(f.semantic.max()))"
            % (str(root), str(root / "tests")))
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stderr.strip() == "", p.stderr
    assert p.stdout.strip().isdigit()


def test_gl_backend_choice(monkeypatch):
    """A user's MUJOCO_GL wins without probing; with nothing working, one line names the packages."""
    from sim.backends import gl

    monkeypatch.setenv("SIMGEN_NO_CACHE", "1")  # the probe itself, not its cached answer (sim.cache)
    monkeypatch.setattr(gl, "_renderer", None)
    monkeypatch.setattr(gl, "_chosen", None)
    monkeypatch.setattr(gl, "probe", lambda b, timeout=60.0: (_ for _ in ()).throw(AssertionError("probed")))
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    assert gl.gl_backend() == "osmesa"
    monkeypatch.setattr(gl, "_chosen", None)
    monkeypatch.setenv("MUJOCO_GL", "wgl")
    with pytest.raises(SimgenError, match="not a headless backend"):
        gl.gl_backend()
    monkeypatch.setattr(gl, "_chosen", None)
    monkeypatch.delenv("MUJOCO_GL")
    monkeypatch.delitem(__import__("sys").modules, "OpenGL.platform", raising=False)
    monkeypatch.setattr(gl, "probe", lambda b, timeout=60.0: (False, f"lib{b} missing"))
    with pytest.raises(SimgenError) as e:
        gl.gl_backend()
    msg = str(e.value)
    assert "\n" not in msg and "libegl1 libgl1-mesa-dri" in msg and "libosmesa6" in msg and "libegl missing" in msg
    monkeypatch.setattr(gl, "probe", lambda b, timeout=60.0: (b == "osmesa", "ok"))
    monkeypatch.setattr(gl, "_chosen", None)
    assert gl.gl_backend() == "osmesa"
    import os
    assert os.environ["MUJOCO_GL"] == "osmesa"


def test_gl_probe_real():
    """The real probe of the backend in use succeeds and names a GL renderer."""
    from sim.backends import gl

    try:
        b = gl.gl_backend()
    except SimgenError as e:
        pytest.skip(f"no headless GL backend: {e}")
    ok, why = gl.probe(b)
    assert ok, why


# -- exports ----------------------------------------------------------------------------------
def test_export_files_and_meta(frames, scene, tmp_path):
    from sim.io.atomic import read_png
    from sim.io.camera_export import read_frame, write_frames

    out = write_frames(tmp_path / "cam", frames[:2])
    d = out / "000000"
    assert sorted(p.name for p in d.iterdir()) == ["depth.npy", "instance.png", "meta.json", "rgb.png",
                                                    "semantic.png", "semantic_vis.png"]
    assert not [p for p in out.rglob("*") if ".tmp-" in p.name]
    np.testing.assert_array_equal(read_png(d / "rgb.png"), frames.rgb[0])
    np.testing.assert_array_equal(read_png(d / "semantic.png"), frames.semantic[0])
    assert read_png(d / "semantic.png").dtype == np.uint8
    assert read_png(d / "instance.png").dtype == np.uint16
    np.testing.assert_array_equal(read_png(d / "instance.png"), frames.instance[0])
    np.testing.assert_array_equal(np.load(d / "depth.npy"), frames.depth[0])
    vis = read_png(d / "semantic_vis.png")
    np.testing.assert_array_equal(vis, scene.layers.palette()[frames.semantic[0]])
    meta = json.loads((d / "meta.json").read_text())
    fx, fy, cx, cy = frames.spec.intrinsics
    assert meta["intrinsics"]["fx"] == pytest.approx(fx) and meta["intrinsics"]["width"] == 160
    np.testing.assert_allclose(meta["world_from_camera"], frames.poses[0])
    assert "optical axis" in meta["depth_convention"]
    assert meta["layers"] == json.loads(json.dumps(scene.layers.to_json()))
    import sim
    assert meta["simgen_version"] == sim.__version__
    back = read_frame(d)
    np.testing.assert_array_equal(back.semantic[0], frames.semantic[0])
    np.testing.assert_allclose(back.poses[0], frames.poses[0])


def test_export_binary_class(frames, scene, tmp_path):
    from sim.io.atomic import read_png
    from sim.io.camera_export import write_frames

    out = write_frames(tmp_path / "tree", frames[:1], binary_class="tree")
    sem = read_png(out / "000000" / "semantic.png")
    tree_ids = scene.layers.group_ids("tree")
    np.testing.assert_array_equal(sem, np.isin(frames.semantic[0], tree_ids).astype(np.uint8))
    assert set(np.unique(sem).tolist()) == {0, 1}
    meta = json.loads((out / "000000" / "meta.json").read_text())
    assert meta["binary_class"]["name"] == "tree" and meta["binary_class"]["layer_ids"] == tree_ids
    out = write_frames(tmp_path / "tree255", frames[:1], binary_class="tree", binary_value=255)
    assert set(np.unique(read_png(out / "000000" / "semantic.png")).tolist()) == {0, 255}
    with pytest.raises(ConfigError, match="unknown layer"):
        write_frames(tmp_path / "x", frames[:1], binary_class="unicorn")


def test_export_refuses_ids_that_do_not_fit(tmp_path):
    from sim.io.camera_export import write_frames
    from sim.layers import LayerTable

    layers = LayerTable.builtin()
    layers.add("exotic", id=300)
    spec = CameraSpec("c", 8, 6, fovy_deg=60.0)
    sem = np.zeros((1, 6, 8), np.uint16)
    sem[0, 2, 3] = 300
    f = Frames(spec, np.eye(4)[None], rgb=np.zeros((1, 6, 8, 3), np.uint8), depth=np.zeros((1, 6, 8), np.float32),
               semantic=sem, instance=np.zeros((1, 6, 8), np.uint32), layers=layers)
    with pytest.raises(ConfigError, match="exotic.*300.*255") as e:
        write_frames(tmp_path / "a", f)
    assert "\n" not in str(e.value) and not (tmp_path / "a" / "000000").exists()
    sem[0, 2, 3] = 0
    inst = np.zeros((1, 6, 8), np.uint32)
    inst[0, 0, 0] = 70000
    f.instance = inst
    with pytest.raises(ConfigError, match="instance id 70000"):
        write_frames(tmp_path / "b", f)


def _mujoco_sky(zenith, horizon, size: int) -> bytes:
    """MuJoCo's own skybox gradient builtin (a one-texture model compiled): the reference."""
    import mujoco

    spec = mujoco.MjSpec()
    t = spec.add_texture()
    t.name = "sky"
    t.type = mujoco.mjtTexture.mjTEXTURE_SKYBOX
    t.builtin = mujoco.mjtBuiltin.mjBUILTIN_GRADIENT
    t.rgb1 = list(zenith)
    t.rgb2 = list(horizon)
    t.width = t.height = size
    m = spec.compile()
    return bytes(m.tex_data[: int(m.tex_width[0]) * int(m.tex_height[0]) * int(m.tex_nchannel[0])])


def test_sky_texture_is_mujocos_gradient_builtin_byte_for_byte():
    """The per-frame sky (every appearance draws new colours) is computed without compiling a
    model: the same bytes as MuJoCo's builtin for random colours, colours on the byte grid
    (k / 255, where a sum like alpha + (1 - alpha) rounding below 1 would show), equal, black,
    white and the renderer's sizes."""
    from sim.backends.mujoco_render.mjcf import _sky_data

    rng = np.random.default_rng(11)
    pairs = [((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)), ((1.0, 1.0, 1.0), (0.0, 0.0, 0.0)),
             ((1.0, 1.0, 1.0), (1.0, 1.0, 1.0)), ((0.5, 0.5, 0.5), (0.5, 0.5, 0.5)), ((0.0,) * 3, (0.0,) * 3)]
    pairs += [(tuple(rng.random(3)), tuple(rng.random(3))) for _ in range(150)]
    pairs += [(tuple(rng.integers(0, 256, 3) / 255), tuple(rng.integers(0, 256, 3) / 255)) for _ in range(150)]
    c = tuple(rng.random(3))
    pairs.append((c, c))
    for size in (64, 8, 5):
        for z, h in pairs if size == 64 else pairs[:40]:
            z, h = tuple(float(v) for v in z), tuple(float(v) for v in h)
            assert _sky_data.__wrapped__(z, h, size) == _mujoco_sky(z, h, size), (size, z, h)
