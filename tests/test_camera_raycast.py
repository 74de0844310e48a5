"""The ray-traced camera path (sim.backends.camera_raycast): a camera pixel ray and a LiDAR beam
with the same origin and direction give identical layer/instance/range on the same caster; depth
on analytic planes is the analytic z-depth (near-plane clipping as OpenGL's); the labels agree
with MuJoCo's segmentation pass; results are deterministic and independent of threading; the
path is selectable (``labels: raycast|render``)."""
from __future__ import annotations

import numpy as np
import pytest

from sim.errors import ConfigError
from sim.scene import Instance, Material, MeshData, Part, Prefab, Scene
from sim.sensors.camera import CameraSpec, camera_from_dict, camera_preset
from sim.sensors.spec import LidarSpec
from sim.transforms import pose_matrix

from _scenes import box_mesh as _box

BACKENDS = ["warp", pytest.param("embree", marks=pytest.mark.skipif(
    __import__("importlib").util.find_spec("embreex") is None, reason="embreex not installed"))]


def _quad(half: float) -> MeshData:
    """A square in the object's xy-plane, normal +z."""
    v = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]], float)
    return MeshData(v, np.array([[0, 1, 2], [0, 2, 3]]))


def make_scene() -> Scene:
    """Ground, houses, cars (two parts, two layers), posts: several layers and instances."""
    s = Scene("camray-test", 0)
    s.add_material(Material("grass", (0.3, 0.6, 0.25, 1), texture="grass", texture_scale=0.5))
    s.add_material(Material("brick", (0.7, 0.35, 0.25, 1), texture="brick", texture_scale=0.5))
    s.add_material(Material("paint", (0.1, 0.2, 0.8, 1)))
    s.add_material(Material("glass", (0.6, 0.8, 0.9, 1)))
    s.add_prefab(Prefab("ground", [Part("main", _quad(60.0))], layer="ground", material="grass"))
    s.add_prefab(Prefab("house", [Part("main", _box((4, 6, 3), (0, 0, 1.5)))], layer="building", material="brick"))
    s.add_prefab(Prefab("car", [Part("body", _box((1, 1, 1), (0, 0, 0.5)), material="paint"),
                                Part("window", _box((0.5, 0.9, 0.3), (0.1, 0, 1.1)), layer="window",
                                     material="glass")], layer="car"))
    s.add_prefab(Prefab("post", [Part("main", _box((0.15, 0.15, 2.5), (0, 0, 1.25)))], layer="pole", material="paint"))
    s.add_instance(Instance("ground"))
    for xy, yaw in (((12, 3), 20), ((15, -6), -10), ((-10, 8), 45), ((-3, -14), 0)):
        s.add_instance(Instance("house", pose_matrix((*xy, 0), (0, 0, yaw))))
    for xy, yaw in (((7, 0), 5), ((9, -3), 40), ((-6, -4), 90)):
        s.add_instance(Instance("car", pose_matrix((*xy, 0), (0, 0, yaw)), scale=(4, 1.8, 1.4)))
    for x in range(-8, 9, 4):
        s.add_instance(Instance("post", pose_matrix((x, 5.0, 0))))
    return s


@pytest.fixture(scope="module")
def scene() -> Scene:
    return make_scene()


def _caster(scene, backend, **kw):
    from sim.backends import get_raycaster

    return get_raycaster(scene, backend, "cpu", **kw) if backend == "warp" else get_raycaster(scene, backend, **kw)


def _frame_with_axis(x_axis: np.ndarray, origin) -> np.ndarray:
    """A rigid world_from_camera pose whose optical axis (column 0) is exactly ``x_axis``."""
    x = np.asarray(x_axis, np.float64)
    up = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    y = np.cross(up, x)
    y /= np.linalg.norm(y)
    z = np.cross(x / np.linalg.norm(x), y)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, origin
    return T


# -- shared rays: a LiDAR beam and a camera pixel ray --------------------------------------------
@pytest.mark.parametrize("backend", BACKENDS)
def test_lidar_beam_and_pixel_ray_are_identical(scene, backend):
    """Each LiDAR beam becomes the centre-pixel ray of a camera whose optical axis is the beam's
    float32 direction, at the LiDAR's origin: layer, instance and range must be bit-identical."""
    from sim.backends import _post
    from sim.backends.camera_raycast import CameraCaster

    rc = _caster(scene, backend)
    lidar = LidarSpec("t16", tuple(np.linspace(15.0, -25.0, 16)), 90, min_range=0.0, max_range=60.0,
                      azimuth_step_deg=-4.0).validate()
    origin = np.array([0.5, -1.0, 1.7])
    scan = rc.cast(lidar, pose_matrix(origin), seed=0)
    dirs = _post.pattern(lidar, "cpu").directions.numpy()  # the float32 beams the kernels trace
    pick = np.random.default_rng(0).choice(lidar.n_rays, 200, replace=False)
    cam = CameraSpec("probe", 5, 5, fx=4.0, fy=4.0, cx=2.0, cy=2.0, near=1e-3, far=60.0)
    poses = np.stack([_frame_with_axis(dirs[r].astype(np.float64), origin) for r in pick])
    depth, layer, inst = CameraCaster(rc, cam).cast(poses)
    rng_l = scan.range[0].reshape(-1)[pick]
    assert (rng_l > 0).sum() > 100 and (rng_l == 0).sum() > 10  # hits on several objects and misses
    assert len(np.unique(scan.instance[0].reshape(-1)[pick])) >= 4
    np.testing.assert_array_equal(layer[:, 2, 2], scan.label[0].reshape(-1)[pick])
    np.testing.assert_array_equal(inst[:, 2, 2], scan.instance[0].reshape(-1)[pick])
    np.testing.assert_array_equal(depth[:, 2, 2], rng_l)  # centre pixel: z-depth = ray length


@pytest.mark.parametrize("backend", BACKENDS)
def test_whole_image_matches_cast_rays(scene, backend):
    """Every pixel: the caster's generic ``cast_rays`` on float64 pixel rays gives the same labels
    (off silhouette edges: the float32 directions may differ in the last bit) and z-depth."""
    from sim.backends.camera_raycast import CameraCaster

    rc = _caster(scene, backend)
    spec = CameraSpec("c", 96, 64, fx=70.0, fy=75.0, cx=40.3, cy=35.0, near=0.05, far=80.0)
    T = pose_matrix((-1.0, 1.0, 1.5), (0, 8, -15))
    depth, layer, inst = CameraCaster(rc, spec).cast(T)
    d_cam = spec.ray_directions().reshape(-1, 3)
    n = np.linalg.norm(d_cam, axis=1)
    h = rc.cast_rays(np.broadcast_to(T[:3, 3], d_cam.shape), (d_cam / n[:, None]) @ T[:3, :3].T, 200.0)
    z = np.where(h.hit, h.t / n, 0.0)
    z = np.where(z <= spec.far, z, 0.0)
    assert (inst[0].reshape(-1) == np.where(z > 0, h.instance, 0)).mean() > 0.999
    same = (inst[0].reshape(-1) == h.instance) & (z > 0)
    np.testing.assert_allclose(depth[0].reshape(-1)[same], z[same], rtol=2e-5)


# -- analytic depth --------------------------------------------------------------------------------
def _plane_scene(pose: np.ndarray, near_pose: np.ndarray | None = None) -> Scene:
    s = Scene("plane", 0)
    s.add_material(Material("m", (0.5, 0.5, 0.5, 1)))
    s.add_prefab(Prefab("plane", [Part("main", _quad(40.0))], layer="wall", material="m"))
    s.add_prefab(Prefab("film", [Part("main", _quad(1.0))], layer="window", material="m"))
    s.add_instance(Instance("plane", pose))
    if near_pose is not None:
        s.add_instance(Instance("film", near_pose))
    return s


@pytest.mark.parametrize("backend", BACKENDS)
def test_depth_on_a_plane_is_the_analytic_z_depth(backend):
    """A tilted plane n.x = c: pixel (u, v) sees z = (c - n.o) / (n.R d), d = (1, -(u-cx)/fx,
    -(v-cy)/fy); pixels whose z is negative or beyond far see nothing."""
    from sim.backends.camera_raycast import CameraCaster

    P = pose_matrix((3.0, 1.0, -0.5), (6, -8, 25))  # a sloping ground plane, rolled and yawed
    s = _plane_scene(P)
    spec = CameraSpec("c", 120, 90, fx=80.0, fy=78.0, cx=61.5, cy=40.0, near=0.05, far=25.0)
    T = pose_matrix((0.0, 0.0, 1.5), (0, 5, 10))
    depth, layer, inst = CameraCaster(_caster(s, backend), spec).cast(T)
    nrm, c = P[:3, 2], P[:3, 2] @ P[:3, 3]
    d_world = spec.ray_directions() @ T[:3, :3].T
    with np.errstate(divide="ignore"):
        z = (c - nrm @ T[:3, 3]) / (d_world @ nrm)
    p = T[:3, 3] + z[..., None] * d_world  # in the square's extent too
    local = (p - P[:3, 3]) @ P[:3, :3]
    inside = (z > 0) & (z <= spec.far) & (np.abs(local[..., :2]).max(-1) < 40.0)
    assert 0.2 < inside.mean() < 0.95  # the far plane cuts the image
    margin = np.abs(z - spec.far) > 1e-3 * spec.far  # pixels right at far may go either way
    np.testing.assert_array_equal((depth[0] > 0)[margin], inside[margin])
    np.testing.assert_allclose(depth[0][inside], z[inside], rtol=1e-5)
    assert np.all(layer[0][inside & margin] == s.layers.id_of("wall"))
    assert np.all(inst[0][~inside & margin] == 0) and np.all(layer[0][~inside & margin] == 0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_near_plane_clips_like_opengl(backend):
    """A film closer than ``near`` is clipped (the wall behind shows); farther than near it is seen."""
    from sim.backends.camera_raycast import CameraCaster

    wall = pose_matrix((6.0, 0.0, 1.0), (0, -90, 0))  # facing the camera, 6 m ahead
    spec = CameraSpec("c", 40, 30, fovy_deg=50.0, near=0.2, far=50.0)
    T = pose_matrix((0.0, 0.0, 1.0))
    for dist, seen in ((0.1, "wall"), (0.3, "window")):
        s = _plane_scene(wall, pose_matrix((dist, 0.0, 1.0), (0, -90, 0)))
        depth, layer, _ = CameraCaster(_caster(s, backend), spec).cast(T)
        assert np.all(layer[0] == s.layers.id_of(seen)), dist
        np.testing.assert_allclose(depth[0], 6.0 if seen == "wall" else dist, rtol=1e-5)


# -- MuJoCo agreement, determinism, selection -----------------------------------------------------

def _edges(img: np.ndarray) -> np.ndarray:
    H, W = img.shape
    p = np.pad(img, 1, mode="edge")
    return np.any([p[1 + dy:1 + dy + H, 1 + dx:1 + dx + W] != img for dy in (-1, 0, 1) for dx in (-1, 0, 1)], axis=0)


POSES = np.stack([pose_matrix((0, 0, 1.6), (0, 5, 0)), pose_matrix((0, -2, 1.6), (0, 10, 40)),
                  pose_matrix((14, 12, 6), (0, 25, -80)), pose_matrix((2, 2, 1.0), (4, -2, 160))])


def test_agrees_with_mujoco_segmentation(gl_ok, scene):
    from sim.backends.cameras import get_camera_renderer
    from sim.backends.mujoco_render import MujocoRenderer

    spec = CameraSpec("c", 160, 120, fovy_deg=60.0, near=0.05, far=200.0)
    with MujocoRenderer(scene, spec) as r:
        fr = r.render(POSES)
    with get_camera_renderer(scene, spec.with_(labels="raycast"), caster=_caster(scene, "warp")) as cam:
        fc = cam.render(POSES)
    np.testing.assert_array_equal(fc.rgb, fr.rgb)  # RGB is MuJoCo's own pass
    for name in ("semantic", "instance"):
        a, b = getattr(fr, name), getattr(fc, name)
        bad = a != b
        assert bad.mean() <= 0.005, f"{name}: {100 * bad.mean():.2f} % of pixels disagree"
        edge = np.stack([_edges(x) | _edges(y) for x, y in zip(a, b)])
        assert np.all(edge[bad]), f"{name}: mismatches off silhouette edges"
    both = (fr.depth > 0) & (fc.depth > 0) & (fr.instance == fc.instance)
    assert both.mean() > 0.3
    rel = np.abs(fr.depth[both] - fc.depth[both]) / fc.depth[both]
    assert np.median(rel) < 1e-4 and rel.max() < 0.01
    assert np.array_equal(fc.depth == 0, fc.semantic == 0)  # sky: no label, no depth
    assert ((fr.depth == 0) != (fc.depth == 0)).mean() <= 0.005


def test_deterministic_and_independent_of_threads(scene):
    from sim.backends.camera_raycast import CameraCaster

    spec = CameraSpec("c", 200, 150, fovy_deg=70.0, near=0.05, far=200.0)
    runs = []
    for backend, kw in (("warp", dict(threads=1)), ("warp", dict(threads=2, chunks_per_thread=7))):
        runs.append(CameraCaster(_caster(scene, backend, **kw), spec).cast(POSES))
    try:
        import embreex  # noqa: F401
        for kw in (dict(threads=1), dict(threads=2, chunk_rays=5000, min_parallel_rays=0)):
            runs.append(CameraCaster(_caster(scene, "embree", **kw), spec).cast(POSES))
    except ImportError:
        pass
    for a, b in zip(runs[0], runs[1]):
        assert a.tobytes() == b.tobytes()
    if len(runs) > 2:
        for a, b in zip(runs[2], runs[3]):
            assert a.tobytes() == b.tobytes()
        assert (runs[0][2] == runs[2][2]).mean() > 0.999  # Warp vs Embree BVH: edges may differ


def test_labels_option_is_selectable_and_checked(scene):
    from sim.backends.cameras import get_camera_renderer
    from sim.backends.camera_raycast import RaycastCamera
    from sim.capture.rig import rig_from_dict

    spec = camera_preset("rgb-320x240")
    assert spec.labels == "render" and "labels" not in spec.to_json()  # old dataset files unchanged
    rc = camera_preset("rgb-320x240", labels="raycast")
    assert rc.to_json()["labels"] == "raycast" and CameraSpec(**rc.to_json()) == rc
    assert camera_from_dict({"base": "rgb-320x240", "labels": "raycast"}).labels == "raycast"
    rig = rig_from_dict({"sensors": [{"name": "cam", "preset": "rgb-320x240", "labels": "raycast"},
                                     {"name": "cam2", "preset": "rgb-320x240", "options": {"labels": "raycast"}}]})
    assert [s.spec.labels for s in rig.sensors] == ["raycast", "raycast"]
    with pytest.raises(ConfigError, match="labels"):
        rig_from_dict({"sensors": [{"name": "cam", "preset": "rgb-320x240", "labels": "rays"}]}, "rig.yaml")
    with pytest.raises(ConfigError, match="labels"):
        camera_preset("rgb-320x240", labels="maybe")
    with pytest.raises(ConfigError, match="labels"):
        rig_from_dict({"sensors": [{"name": "l", "preset": "os1-64", "labels": "raycast"}]})
    cam = get_camera_renderer(scene, rc, caster=_caster(scene, "warp"))
    assert isinstance(cam, RaycastCamera)
    f = cam.render(POSES[:2], rgb=False, depth=False)  # no RGB asked: MuJoCo is never started
    assert f.rgb is None and f.depth is None and f.semantic.shape == (2, 240, 320) and cam._rgb is None
    cam.close()


def test_generate_with_a_raycast_camera(gl_ok, tmp_path):
    """``labels: raycast`` in a rig reaches generation (a camera-only rig gets a caster): the
    written labels and depth are the ray cast of the written pose, RGB is MuJoCo's."""
    import json

    from PIL import Image

    import sim
    from sim.backends import get_raycaster
    from sim.backends.camera_raycast import CameraCaster
    from sim.backends.mujoco_render import MujocoRenderer
    from sim.generate import generate

    rig = {"sensors": [{"name": "cam", "preset": "rgb-320x240", "labels": "raycast", "xyz": [1.5, 0, 1.6]}]}
    out = generate("yard", "drive", rig=rig, frames=1, out=tmp_path / "ds", progress=False)
    d = out / "frames" / "000000" / "cam"
    meta = json.loads((d / "meta.json").read_text())
    assert meta["camera"]["labels"] == "raycast"
    T = np.asarray(meta["world_from_camera"], float)
    scene = sim.load_scene("yard", 0)
    spec = camera_preset("rgb-320x240", labels="raycast")
    depth, layer, inst = CameraCaster(get_raycaster(scene), spec).cast(T)
    np.testing.assert_array_equal(np.asarray(Image.open(d / "semantic.png")), layer[0])
    np.testing.assert_array_equal(np.asarray(Image.open(d / "instance.png")), inst[0])
    np.testing.assert_array_equal(np.load(d / "depth.npy"), depth[0])
    with MujocoRenderer(scene, spec) as r:
        rgb = r.render(T, segmentation=False, depth=False).rgb[0]
    np.testing.assert_array_equal(np.asarray(Image.open(d / "rgb.png")), rgb)
