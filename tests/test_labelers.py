"""Labelers (sim.labelers) against independent references: 2D visible boxes = the instance
mask's extremes; amodal boxes = the projection of the instance's mesh (built from the scene's
parts and cut at the near plane by trimesh) through the OpenCV camera model; 3D boxes contain
their instance's vertices and their point counts equal a brute-force half-space count in the
world frame; KITTI boxes rebuilt with the devkit's corner formula; LiDAR points projected into
the image with the body-frame model and with the KITTI calib land on pixels of their instance."""

import numpy as np
import pytest

from test_dataset import make_town

RIG = {"name": "label-rig", "vehicle": {"max_speed_mps": 8.0},
       "sensors": [
           {"name": "lidar", "spec": {"name": "l16", "beams": {"min_deg": -15, "max_deg": 15, "count": 16},
                                      "columns": 256, "min_range": 0.3, "max_range": 80}, "xyz": [0.0, 0.0, 1.8]},
           {"name": "cam", "spec": {"name": "tiny", "width": 120, "height": 80, "fovy_deg": 60}, "xyz": [1.5, 0, 1.5]},
       ]}


def _town():
    """test_dataset's town with the north-south roads 1 cm higher: no coplanar overlapping faces
    at the corners (where the ray caster and the renderer may pick different instances)."""
    sc = make_town()
    for iid in (4, 5):
        sc.instances[iid - 1].pose[2, 3] += 0.01
    sc.invalidate()
    return sc


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    from sim.capture.rig import rig_from_dict
    from sim.generate import generate
    from sim.io.dataset import open as open_dataset

    root = tmp_path_factory.mktemp("labels") / "ds"
    scene = _town()
    generate(scene, "drive", rig_from_dict(RIG), frames=3, out=root, seed=3, progress=False, backend="embree",
             capture={"mode": "distance", "interval": 6.0})
    return open_dataset(root), _town()


def _labels(f):
    from sim.labelers import read_labels
    lab = read_labels(f)
    assert lab is not None and lab["format"] == "simgen-labels"
    return lab


def test_labels_file_is_indexed_and_small(ds):
    d, _ = ds
    for f in d:
        rel = f"frames/{f.id}/labels.json"
        assert rel in f.record["files"] and f"frames/{f.id}/calib.txt" in f.record["files"]
        assert (d.root / rel).stat().st_size < 200_000
    assert d.verify().ok


STUFF_PREFABS = ("ground", "road", "bld")  # make_town's ground, road and building layers: stuff (sim.layers)


def _things(scene) -> set[int]:
    """Instance ids whose class layer is a thing, from the prefab names (independent of the labelers)."""
    return {i for i, inst in enumerate(scene.instances, start=1) if inst.prefab not in STUFF_PREFABS}


def test_visible_boxes_are_mask_extremes(ds):
    d, scene = ds
    n = stuff_seen = 0
    for f in d:
        lab = _labels(f)
        inst = f["cam"].instance
        recs = {r["instance"]: r for r in lab["boxes_2d"]["cam"]}
        seen = set(np.unique(inst).tolist()) - {0}
        ids = seen & _things(scene)
        assert ids == set(recs)  # things get boxes, stuff (ground, road, buildings) does not ...
        stuff = seen - ids
        assert {int(k) for k in lab["counts"]["cam"]["instances"]} == seen  # ... but is counted
        assert {b["instance"] for b in lab["boxes_3d"]} <= _things(scene)
        stuff_seen += len(stuff)
        for i in ids:
            rows, cols = np.nonzero(inst == i)
            assert recs[i]["visible_box"] == [cols.min(), rows.min(), cols.max() + 1, rows.max() + 1]
            assert recs[i]["pixels"] == len(rows)
            n += 1
        # counts: pixels per layer equal the semantic image's histogram
        sem = f["cam"].semantic
        cnt = lab["counts"]["cam"]["layers"]
        assert {int(k): v for k, v in cnt.items()} == {int(k): int(v) for k, v in zip(*np.unique(sem, return_counts=True))}
    assert n >= 10 and stuff_seen >= 3


def _instance_mesh(scene, iid):
    """The instance's world mesh, built from its parts independently of Scene.world_mesh."""
    import trimesh

    inst = scene.instances[iid - 1]
    parts = []
    for part in scene.prefabs[inst.prefab].parts:
        T = inst.pose @ np.diag([*inst.scale, 1.0]) @ part.transform
        m = trimesh.Trimesh(part.mesh.vertices, part.mesh.faces, process=False)
        m.apply_transform(T)
        parts.append(m)
    return trimesh.util.concatenate(parts)


def test_amodal_boxes_are_the_projected_mesh(ds):
    d, scene = ds
    meta_k = None
    n = 0
    for f in d:
        lab = _labels(f)
        meta = f["cam"].meta
        K = np.asarray(meta["intrinsics"]["K"])
        W, H = meta["intrinsics"]["width"], meta["intrinsics"]["height"]
        cam_from_world = np.linalg.inv(np.asarray(meta["world_from_camera_opencv"]))
        near = meta["camera"]["near"]
        for r in lab["boxes_2d"]["cam"]:
            m = _instance_mesh(scene, r["instance"])
            m.apply_transform(cam_from_world)  # OpenCV camera frame: z forward
            v = m.vertices
            if (v[:, 2] < near).any():
                m = m.slice_plane([0, 0, near], [0, 0, 1])  # keep z >= near; crossing edges cut
                v = m.vertices
            uv = (v @ K.T)[:, :2] / v[:, 2:3] + 0.5  # OpenCV pixel centres -> pixel edges
            lo, hi = uv.min(0), uv.max(0)
            want = [np.clip(lo[0], 0, W), np.clip(lo[1], 0, H), np.clip(hi[0], 0, W), np.clip(hi[1], 0, H)]
            np.testing.assert_allclose(r["amodal_box"], want, atol=6e-3)  # written at 0.01 px
            vb = r["visible_box"]  # every visible pixel centre lies inside the amodal box
            assert r["amodal_box"][0] <= vb[0] + 0.5 and vb[2] - 0.5 <= r["amodal_box"][2]
            assert r["amodal_box"][1] <= vb[1] + 0.5 and vb[3] - 0.5 <= r["amodal_box"][3]
            assert 0 <= r["truncation"] <= 1 and 0 < r["visible_fraction"] <= 1
            n += 1
        meta_k = K
    assert n >= 10 and meta_k is not None


def test_truncation_and_visibility_of_a_lone_box():
    """A cube straddling the image's right edge, alone: truncation = the share of its projected
    square outside the image, visible fraction 1; a wall in front halves what is visible."""
    from sim.backends.mujoco_render import MujocoRenderer
    from sim.labelers.boxes2d import camera_boxes
    from sim.labelers._geometry import instance_geometry
    from sim.procedural.primitives import box_mesh
    from sim.scene import Instance, Part, Prefab, Scene
    from sim.sensors.camera import CameraSpec
    from sim.transforms import pose_matrix

    spec = CameraSpec("t", 100, 100, fx=100.0, fy=100.0, near=0.05, far=100.0)
    sc = Scene("lone", 0)
    sc.add_prefab(Prefab("cube", [Part("m", box_mesh((0.01, 2.0, 2.0), (0, 0, 0)))], layer="crate"))
    # a thin square 2 x 2 m facing the camera at 10 m: 20 x 20 px, centred 55 px right of the axis
    sc.add_instance(Instance("cube", pose_matrix((10.0, -5.5, 0.0))))
    pose = np.eye(4)
    with MujocoRenderer(sc, spec) as r:
        fr = r.render(pose[None], rgb=False, depth=False, segmentation=True)
    g = instance_geometry(sc)
    rec = _rows(camera_boxes(g, spec, pose, fr.instance[0]))[0]
    # the square spans u_edge = 49.5 + 0.5 + [45, 65] = [95, 115]: 5 of its 20 px columns inside
    np.testing.assert_allclose(rec["amodal_box_unclipped"], [95.0, 40.0, 115.0, 60.0], atol=0.05)
    assert rec["truncation"] == pytest.approx(0.75, abs=0.01)
    assert rec["visible_fraction"] == pytest.approx(1.0, abs=0.06)
    sc.add_prefab(Prefab("wall", [Part("m", box_mesh((0.01, 20.0, 1.0), (0, 0, 0)))], layer="wall"))
    sc.add_instance(Instance("wall", pose_matrix((5.0, 0.0, 0.5))))  # z 0..1 m at 5 m: rows 30..50, the square's top half
    with MujocoRenderer(sc, spec) as r:
        fr = r.render(pose[None], rgb=False, depth=False, segmentation=True)
    rec = [x for x in _rows(camera_boxes(instance_geometry(sc), spec, pose, fr.instance[0])) if x["instance"] == 1][0]
    assert rec["visible_fraction"] == pytest.approx(0.5, abs=0.06) and rec["occlusion_level"] == 1


def _rows(cols: dict) -> list[dict]:
    """Columnar box fields (labels.json v2) -> one dict per box."""
    return [{k: v[i] for k, v in cols.items()} for i in range(len(cols["instance"]))]


def _world_points(f, name="lidar"):
    P = f[name].points[:, :3].astype(np.float64)
    T = f.sensor_pose(name)
    return P @ T[:3, :3].T + T[:3, 3]


def _inside_hull(p: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Brute force, independent of the labeler's box maths: a point is inside if it falls in a
    simplex of the Delaunay tetrahedralisation of the box's 8 corners (scipy / Qhull)."""
    from scipy.spatial import Delaunay

    return Delaunay(corners).find_simplex(p) >= 0


def test_3d_boxes_hold_their_mesh_and_count_points_by_brute_force(ds):
    from sim.labelers.boxes3d import BOX_TOLERANCE_M

    d, scene = ds
    checked = with_points = 0
    for f in d:
        lab = _labels(f)
        pw = _world_points(f)
        layer, inst = f["lidar"].load("points.label")
        for b in lab["boxes_3d"]:
            w = b["world"]
            c, size, R = np.asarray(w["center"]), np.asarray(w["size"]), np.asarray(w["rotation"])
            np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-5)
            assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-5)
            v = _instance_mesh(scene, b["instance"]).vertices
            loc = (v - c) @ R  # the mesh lies in the box and touches every face
            assert np.all(np.abs(loc) <= size / 2 + 1e-4)
            np.testing.assert_allclose(np.abs(loc).max(0), size / 2, atol=1e-4)
            s = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
            corners = c + (s * (size / 2 + BOX_TOLERANCE_M)) @ R.T  # the box grown by the documented 1 mm
            rec = b["sensors"]["lidar"]
            assert rec["points_in_box"] == int(_inside_hull(pw, corners).sum())
            assert rec["instance_points"] == int(np.count_nonzero(inst == b["instance"]))
            assert rec["instance_points"] <= rec["rays_on_box"] or rec["rays_on_box"] == 0
            assert 0 <= rec["visible_share"] <= 1
            # the box in the sensor frame is the world box moved by the sensor pose
            T = f.sensor_pose("lidar")
            np.testing.assert_allclose(T[:3, :3] @ np.asarray(rec["center"]) + T[:3, 3], c, atol=2e-4)  # 0.1 mm steps
            checked += 1
            with_points += rec["points_in_box"] > 0
    assert checked >= 10 and with_points >= 5


def test_kitti_boxes_rebuild_the_world_box(ds):
    """The KITTI devkit's corner formula (roty, x = +-l/2, y = 0..-h, z = +-w/2, + location) in
    camera 0 (the OpenCV pose of meta.json) gives back the world box's corners."""
    d, _ = ds
    n = 0
    for f in d:
        lab = _labels(f)
        Wcv = np.asarray(f["cam"].meta["world_from_camera_opencv"])
        for b in lab["boxes_3d"]:
            k = b["kitti"]
            h, w, l = k["dimensions"]
            ry = k["rotation_y"]
            Ry = np.array([[np.cos(ry), 0, np.sin(ry)], [0, 1, 0], [-np.sin(ry), 0, np.cos(ry)]])
            x = [l / 2, l / 2, -l / 2, -l / 2, l / 2, l / 2, -l / 2, -l / 2]
            y = [0, 0, 0, 0, -h, -h, -h, -h]
            z = [w / 2, -w / 2, -w / 2, w / 2, w / 2, -w / 2, -w / 2, w / 2]
            cc = (Ry @ np.array([x, y, z])).T + np.asarray(k["location"])
            cw = cc @ Wcv[:3, :3].T + Wcv[:3, 3]
            ww = b["world"]
            s = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
            ref = np.asarray(ww["center"]) + (s * np.asarray(ww["size"]) / 2) @ np.asarray(ww["rotation"]).T
            dist = np.linalg.norm(cw[:, None] - ref[None], axis=2)
            assert dist.min(1).max() < 1e-3
            xz = np.asarray(k["location"])
            a = (ry - np.arctan2(xz[0], xz[2]) + np.pi) % (2 * np.pi) - np.pi
            assert abs((k["alpha"] - a + np.pi) % (2 * np.pi) - np.pi) < 5e-5  # angles at 1e-5 rad, location 0.1 mm
            n += 1
    assert n >= 10


def test_projection_into_the_image_body_frame_and_kitti_calib_agree(ds):
    from sim.labelers.calib import parse_kitti_calib

    d, _ = ds
    agree = total = 0
    for f in d:
        calib = parse_kitti_calib((d.root / "frames" / f.id / "calib.txt").read_text())
        P2, R0, Tr = calib["P2"], calib["R0_rect"], calib["Tr_velo_to_cam"]
        pts = f["lidar"].points[:, :3].astype(np.float64)
        inst_pts = f["lidar"].load("points.label")[1]
        # (a) simgen's body-frame pinhole: u = cx - fx y / x, v = cy - fy z / x
        meta = f["cam"].meta
        fx, fy, cx, cy = (meta["intrinsics"][k] for k in ("fx", "fy", "cx", "cy"))
        Wc = np.asarray(meta["world_from_camera"])
        pw = _world_points(f)
        pc = (pw - Wc[:3, 3]) @ Wc[:3, :3]
        front = pc[:, 0] > 0.5
        ua = cx - fx * pc[:, 1] / pc[:, 0]
        va = cy - fy * pc[:, 2] / pc[:, 0]
        # (b) KITTI: P2 R0_rect Tr_velo_to_cam x
        X = np.c_[pts, np.ones(len(pts))]
        q = P2 @ np.vstack([R0 @ (Tr @ X.T), np.ones(len(pts))])
        ub, vb = q[0] / q[2], q[1] / q[2]
        np.testing.assert_allclose(ua[front], ub[front], atol=1e-6 * (1 + np.abs(ua[front]).max()))
        np.testing.assert_allclose(va[front], vb[front], atol=1e-6 * (1 + np.abs(va[front]).max()))
        inst_img = f["cam"].instance
        depth = f["cam"].depth
        H, W = inst_img.shape
        col, row = np.round(ub).astype(int), np.round(vb).astype(int)
        ok = front & (col >= 0) & (col < W) & (row >= 0) & (row < H)
        ok[ok] &= np.abs(depth[row[ok], col[ok]] - pc[ok, 0]) < 0.05  # seen by the camera too
        from scipy import ndimage
        interior = ndimage.maximum_filter(inst_img, 3) == ndimage.minimum_filter(inst_img, 3)
        ok[ok] &= interior[row[ok], col[ok]]  # not on an instance's outline (a pixel's rounding decides there)
        total += int(ok.sum())
        agree += int(np.count_nonzero(inst_img[row[ok], col[ok]] == inst_pts[ok]))
    assert total > 100
    assert agree / total > 0.99, (agree, total)


def test_rays_on_box_match_trimesh_ray_casts(ds):
    """The rays meeting each box (the labeler casts only the box's window of the panorama) equal
    a ray cast of all the LiDAR's rays against the box as a trimesh mesh (Embree via trimesh)."""
    import trimesh

    d, _ = ds
    spec = d.spec("lidar")
    o, dirs = spec.ray_pattern()
    o, dirs = o.reshape(-1, 3), dirs.reshape(-1, 3)
    f = d[0]
    checked = 0
    for b in _labels(f)["boxes_3d"]:
        rec = b["sensors"]["lidar"]
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = np.asarray(rec["rotation"]), np.asarray(rec["center"])
        box = trimesh.creation.box(extents=b["world"]["size"], transform=T)
        loc, idx, _ = box.ray.intersects_location(o, dirs, multiple_hits=False)
        dist = np.linalg.norm(loc - o[idx], axis=1)
        inside = np.all(np.abs((o - T[:3, 3]) @ T[:3, :3]) <= np.asarray(b["world"]["size"]) / 2, axis=1)
        want = len(set(idx[dist <= spec.max_range].tolist()) | set(np.flatnonzero(inside).tolist()))
        assert abs(rec["rays_on_box"] - want) <= max(2, 0.01 * want), (b["instance"], rec["rays_on_box"], want)
        checked += want > 0
    assert checked >= 5


def test_thing_and_stuff_layers(tmp_path):
    """The layer table's thing flag (defaults: the built-in stuff layers; a new layer is a thing
    unless its scene row says thing: false) decides which instances get boxes."""
    from sim.labelers._geometry import instance_geometry
    from sim.labelers.boxes2d import camera_boxes
    from sim.layers import LayerTable
    from sim.procedural.primitives import box_mesh
    from sim.scene import Instance, Part, Prefab, Scene
    from sim.scenefile import load_scene_file
    from sim.sensors.camera import CameraSpec
    from sim.transforms import pose_matrix

    lt = LayerTable.builtin()
    assert not lt["road"].thing and not lt["building"].thing and lt["car"].thing and lt["tree_canopy"].thing
    assert all("thing" not in r for r in lt.to_json())  # defaults are not written: tables keep their bytes
    p = tmp_path / "s.yaml"
    p.write_text("name: s\nlibrary: none\nlayers: [{name: puddle, thing: false}, {name: drone}]\n"
                 "prefabs: {a: {generator: box, params: {size: [1, 1, 1]}, layer: puddle},"
                 " b: {generator: box, params: {size: [1, 1, 1]}, layer: drone}}\n"
                 "instances: [{prefab: a, position: [5, 0, 0]}, {prefab: b, position: [5, 2, 0]}]\n")
    sc = load_scene_file(p)
    assert not sc.layers["puddle"].thing and sc.layers["drone"].thing
    back = LayerTable.from_json(sc.layers.to_json())
    assert not back["puddle"].thing and back["drone"].thing
    assert instance_geometry(sc).thing.tolist() == [False, False, True]
    mask = np.zeros((20, 20), np.uint16)
    mask[5:8, 5:8], mask[10:12, 10:14] = 1, 2
    spec = CameraSpec("t", 20, 20, fx=10.0, fy=10.0, near=0.05, far=100.0)
    cols = camera_boxes(instance_geometry(sc), spec, np.eye(4), mask)
    assert cols["instance"] == [2] and cols["visible_box"] == [[10, 10, 14, 12]] and cols["pixels"] == [8]
    assert camera_boxes(instance_geometry(sc), spec, np.eye(4), mask, things_only=False)["instance"] == [1, 2]


def test_hulls_come_from_the_prefab_mesh_and_are_shared_across_scenes(monkeypatch):
    """Each instance's hull (the 2D labels' outline) has the volume and the projected extremes of
    scipy's hull of that instance's own world vertices; it is computed once per prefab mesh and
    reused by a later randomized scene with the same prefab meshes, with the same result as a
    cold cache."""
    from scipy.spatial import ConvexHull

    from sim.labelers import _geometry as G
    from sim.randomize.scenario import ScenarioRun, load_scenario

    from sim.registry import load_scene

    town = load_scene("town", 0)
    run = ScenarioRun(load_scenario("dr-town").without(["shape"]), 7)  # new placements, same prefab meshes
    from segmentation.demo import _rig

    derived = [run.derive(town, _rig(32), (it, it, 0), {}, {})[0] for it in (0, 1)]
    calls = []
    real = G._hull_indices
    monkeypatch.setattr(G, "_hull_indices", lambda v: calls.append(len(v)) or real(v))
    monkeypatch.setattr(G, "_HULL_CACHE", {})

    def hulls(scene):
        g = G.instance_geometry(scene)
        return g, {iid: g.hull(iid) for iid in range(1, g.count + 1) if g.vrange[iid, 1] > g.vrange[iid, 0]}

    g0, h0 = hulls(derived[0])
    first = len(calls)
    g1, h1 = hulls(derived[1])
    assert first > 0 and len(calls) - first < first / 4  # the second scene reused the first one's prefab hulls
    rng = np.random.default_rng(0)
    for g, h in ((g0, h0), (g1, h1)):
        for iid in rng.choice(sorted(h), min(60, len(h)), replace=False):
            v = g.instance_vertices(iid)
            hv, edges = h[iid]
            try:
                ref = ConvexHull(v)
            except Exception:  # flat: the mesh itself stands in
                assert len(hv) == len(v)
                continue
            assert ConvexHull(hv).volume == pytest.approx(ref.volume, rel=1e-5, abs=1e-9)
            for axis in range(3):  # the same extremes along every axis (the box labels)
                assert hv[:, axis].min() == v[:, axis].min() and hv[:, axis].max() == v[:, axis].max()
            assert edges.min() >= 0 and edges.max() < len(hv)
    monkeypatch.setattr(G, "_HULL_CACHE", {})  # cold: the same hulls
    derived[1].world_mesh()._label_geometry = None
    _, cold = hulls(derived[1])
    assert cold.keys() == h1.keys()
    for iid in h1:
        np.testing.assert_array_equal(cold[iid][0], h1[iid][0])
        np.testing.assert_array_equal(cold[iid][1], h1[iid][1])
