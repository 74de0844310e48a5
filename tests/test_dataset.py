"""Datasets: generation end to end (drive, random, traversals), resume after a kill (byte-identical
to an uninterrupted run), verify, the reader API, KITTI export, preview."""
import hashlib
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from sim.errors import ConfigError

HERE = Path(__file__).resolve().parent


def make_town(seed: int = 0):
    """A 80 x 80 m block: a road loop (route ``loop``), buildings outside it, parked cars along
    it, people and trees."""
    import trimesh

    from sim.procedural.primitives import box_mesh
    from sim.scene import Instance, MeshData, Part, Prefab, Scene
    from sim.transforms import pose_matrix

    sc = Scene("mini-town", seed)
    sc.add_prefab(Prefab("ground", [Part("m", box_mesh((90, 90, 0.2), (0, 0, -0.1)))], layer="ground"))
    sc.add_prefab(Prefab("road", [Part("m", box_mesh((50, 7, 0.05), (0, 0, 0.025)))], layer="road"))
    sc.add_prefab(Prefab("bld", [Part("m", box_mesh((8, 8, 10), (0, 0, 5)))], layer="building"))
    sc.add_prefab(Prefab("car", [Part("body", box_mesh((4.2, 1.8, 1.4), (0, 0, 0.7)), layer="car")]))
    person = trimesh.creation.cylinder(radius=0.3, height=1.8, sections=8)
    person.apply_translation([0, 0, 0.9])
    sc.add_prefab(Prefab("person", [Part("m", MeshData(person.vertices, person.faces))], layer="person"))
    trunk = trimesh.creation.cylinder(radius=0.3, height=3, sections=8)
    trunk.apply_translation([0, 0, 1.5])
    crown = trimesh.creation.icosphere(subdivisions=1, radius=2.0)
    crown.apply_translation([0, 0, 4.5])
    sc.add_prefab(Prefab("tree", [Part("trunk", MeshData(trunk.vertices, trunk.faces), layer="tree_trunk"),
                                  Part("crown", MeshData(crown.vertices, crown.faces), layer="tree_canopy")]))
    sc.add_instance(Instance("ground"))
    for x, y, yaw in [(0, -20, 0), (0, 20, 0), (-20, 0, 90), (20, 0, 90)]:
        sc.add_instance(Instance("road", pose_matrix((x, y, 0), (0, 0, yaw))))
    rng = np.random.default_rng(seed)
    for x in (-32, -12, 12, 32):
        for y in (-32, 32):
            sc.add_instance(Instance("bld", pose_matrix((x, y, 0), (0, 0, rng.uniform(-10, 10)))))
    for k, x in enumerate((-12.0, -4.0, 6.0, 14.0)):  # parked along the south and north roads
        sc.add_instance(Instance("car", pose_matrix((x, -16.5, 0))))
        sc.add_instance(Instance("car", pose_matrix((x + 3, 16.5, 0), (0, 0, 180))))
    for x in (-8.0, 2.0, 10.0):
        sc.add_instance(Instance("person", pose_matrix((x, -25.0, 0))))
    for p in [(-5, 0), (5, 5), (0, -8), (-10, 8)]:
        sc.add_instance(Instance("tree", pose_matrix((*p, 0))))
    sc.routes["loop"] = np.array([[-20, -20, 0], [20, -20, 0], [20, 20, 0], [-20, 20, 0]], float)
    return sc


RIG = {"name": "test-rig", "vehicle": {"max_speed_mps": 8.0},
       "sensors": [
           {"name": "lidar", "spec": {"name": "l16", "beams": {"min_deg": -15, "max_deg": 15, "count": 16},
                                      "columns": 256, "min_range": 0.3, "max_range": 80,
                                      "noise": {"range_sigma_m": 0.02, "dropout_base": 0.05}},
            "xyz": [0.0, 0.0, 1.8]},
           {"name": "cam", "spec": {"name": "tiny", "width": 96, "height": 64, "fovy_deg": 60}, "xyz": [1.5, 0, 1.5]},
       ]}


def tree_bytes(root: Path) -> dict[str, str]:
    """Relative path -> sha256 of every file under root (temp/stale folders included)."""
    out = {}
    for dirpath, _dirs, files in os.walk(root):
        for f in files:
            p = Path(dirpath) / f
            out[str(p.relative_to(root))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def gen_drive(out, **kw):
    from sim.capture.rig import rig_from_dict
    from sim.generate import generate

    args = dict(frames=8, seed=5, capture={"mode": "distance", "interval": 4.0}, progress=False, backend="embree",
                batch=3)
    args.update(kw)
    return generate(make_town(), "drive", rig_from_dict(RIG), out=out, **args)


@pytest.fixture(scope="module")
def drive_ds(tmp_path_factory):
    root = tmp_path_factory.mktemp("drive") / "ds"
    gen_drive(root)
    return root


KILLER = textwrap.dedent("""
    import os, signal, sys
    sys.path.insert(0, {here!r})
    import sim.io.dataset as D
    from test_dataset import gen_drive
    real = D.DatasetWriter.write_frame
    calls = [0]
    def write_frame(self, index, record, files):
        calls[0] += 1
        if calls[0] > {k}:
            # die in the middle of writing this frame: a partial temp folder is left behind
            tmp = self.frame_dir(index).with_name(self.frame_dir(index).name + ".tmp-deadbeef")
            (tmp / "lidar").mkdir(parents=True)
            (tmp / "lidar" / "range.npy").write_bytes(b"partial")
            os.kill(os.getpid(), signal.SIGKILL)
        return real(self, index, record, files)
    D.DatasetWriter.write_frame = write_frame
    gen_drive({out!r})
""")


def test_resume_after_kill_with_parallel_writers(tmp_path, drive_ds):
    out = tmp_path / "ds"
    script = KILLER.format(here=str(HERE), k=5, out=str(out))
    env = {**os.environ, "SIMGEN_ENCODE_WORKERS": "3"}
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == -9, r.stderr[-2000:]
    done = [p for p in (out / "frames").iterdir() if ".tmp-" not in p.name]
    assert 1 <= len(done) <= 5  # frames in flight in other writer threads die with the process
    gen_drive(out)
    assert tree_bytes(out) == tree_bytes(drive_ds)


def test_resume_after_kill_is_byte_identical(tmp_path, drive_ds):
    out = tmp_path / "ds"
    script = KILLER.format(here=str(HERE), k=5, out=str(out))
    env = {**os.environ, "SIMGEN_ENCODE_WORKERS": "1"}  # one writer: exactly k frames finish
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == -9, r.stderr[-2000:]
    info = json.loads((out / "dataset.json").read_text())
    assert info["complete"] is False and not (out / "frames.jsonl").exists()
    assert len([p for p in (out / "frames").iterdir() if ".tmp-" not in p.name]) == 5
    # corrupt one finished frame too: resume must redo it, not trust it
    victim = out / "frames" / "000002" / "cam" / "rgb.png"
    victim.write_bytes(victim.read_bytes()[:-10] + b"0123456789")
    gen_drive(out)
    assert tree_bytes(out) == tree_bytes(drive_ds)
    # a second re-run over a complete dataset changes nothing
    gen_drive(out)
    assert tree_bytes(out) == tree_bytes(drive_ds)


def test_same_seed_same_bytes_and_seed_changes_frames(tmp_path, drive_ds):
    from sim.io.dataset import open as open_ds

    gen_drive(tmp_path / "b", batch=8)  # batching does not change the bytes
    assert tree_bytes(tmp_path / "b") == tree_bytes(drive_ds)
    gen_drive(tmp_path / "c", seed=6)
    a, c = open_ds(drive_ds), open_ds(tmp_path / "c")
    assert np.allclose(a.poses(), c.poses())  # the drive itself has no randomness
    assert not np.array_equal(a[0]["lidar"].range, c[0]["lidar"].range)  # noise does


def test_other_config_in_folder_is_refused(tmp_path, drive_ds):
    gen_drive(tmp_path / "x", frames=3)
    with pytest.raises(ConfigError, match="dataset.json.*another scene, seed or config.*--overwrite"):
        gen_drive(tmp_path / "x", frames=3, seed=99)
    gen_drive(tmp_path / "x", frames=3, seed=99, overwrite=True)
    gen_drive(tmp_path / "x", frames=4, seed=99)  # more frames of the same config: extends it
    from sim.io.dataset import open as open_ds
    assert len(open_ds(tmp_path / "x")) == 4


def test_verify_catches_truncated_and_corrupted_files(tmp_path, drive_ds):
    import shutil

    from sim.io.dataset import verify

    d = tmp_path / "ds"
    shutil.copytree(drive_ds, d)
    rep = verify(d)
    assert rep.ok and rep.frames == 8 and rep.files > 8 * 10, rep.problems
    f = d / "frames" / "000003" / "lidar" / "points.bin"
    f.write_bytes(f.read_bytes()[:-7])
    g = d / "frames" / "000005" / "cam" / "depth.npy"
    b = bytearray(g.read_bytes())
    b[-1] ^= 0xFF
    g.write_bytes(bytes(b))
    (d / "frames" / "000006" / "lidar" / "label.npy").unlink()
    rep = verify(d)
    assert not rep.ok
    text = "\n".join(rep.problems)
    assert "frames/000003/lidar/points.bin" in text and "truncated" in text
    assert "frames/000005/cam/depth.npy: sha256 mismatch" in text
    assert "frames/000006/lidar/label.npy: missing" in text
    assert len(rep.problems) == 3
    idx = d / "frames.jsonl"
    idx.write_bytes(idx.read_bytes().replace(b'"sequence":"drive"', b'"sequence":"drivX"', 1))
    assert any("frames.jsonl: sha256" in p for p in verify(d).problems)
    from test_capture_rules import run_cli
    assert run_cli(["dataset", "verify", str(d), "--quiet"]) == 1
    assert run_cli(["dataset", "verify", str(drive_ds), "--quiet"]) == 0


def test_reader_api(drive_ds):
    import sim.dataset

    ds = sim.dataset.open(drive_ds)
    assert len(ds) == 8 and ds.sequences == ["drive"] and ds.sensor_names == ["lidar", "cam"]
    recs = [json.loads(l) for l in (drive_ds / "frames.jsonl").read_text().splitlines()]
    assert np.allclose(ds.poses(), np.array([r["pose"] for r in recs]))
    f = ds[3]
    assert f.id == "000003" and f.sequence_index == 3 and f.pose_noisy is None
    L, C = f["lidar"], f.camera()
    assert L.range.shape == (16, 256) and L.range.dtype == np.float32 and L.label.dtype == np.uint16
    assert C.rgb.shape == (64, 96, 3) and C.depth.shape == (64, 96) and C.semantic.shape == (64, 96)
    pts = L.points
    assert pts.shape == (int((L.range > 0).sum()), 4)
    ext = ds.extrinsic("lidar")
    assert np.allclose(ds.poses(sensor="lidar"), ds.poses() @ ext) and ext[2, 3] == pytest.approx(1.8)
    assert np.allclose(L.pose, f.pose @ ext)
    assert ds.spec("lidar").shape == (16, 256) and ds.spec("cam").width == 96
    assert ds.layers.id_of("car") == 11
    # distance capture every 4 m: the recorded travelled distances
    d = np.array([fr.state["distance_m"] for fr in ds])
    assert np.allclose(np.diff(d), 4.0, atol=1e-6)
    assert np.all(np.diff(ds.timestamps()) > 0)
    lab = L.label
    assert set(np.unique(lab)) - {0} <= {l.id for l in ds.layers}
    with pytest.raises(KeyError, match="no sensor 'radar'"):
        f["radar"]
    with pytest.raises(ConfigError, match="not a simgen dataset"):
        sim.dataset.open(drive_ds / "frames")


def test_kitti_export(tmp_path, drive_ds):
    import shutil

    from sim.io.dataset import export_kitti, open as open_ds, verify
    from sim.io.real import read_kitti_calib, read_kitti_poses

    d = tmp_path / "ds"
    shutil.copytree(drive_ds, d)
    k = export_kitti(d)
    s = k / "sequences" / "00"
    assert sorted(p.name for p in s.iterdir()) == ["calib.txt", "image_2", "labels", "poses.txt", "times.txt", "velodyne"]
    ds = open_ds(d)
    assert len(list((s / "velodyne").glob("*.bin"))) == 8
    assert (s / "velodyne" / "000004.bin").read_bytes() == ds[4]["lidar"].path("points.bin").read_bytes()
    Tr = read_kitti_calib(s / "calib.txt")["Tr"]
    P = read_kitti_poses(s / "poses.txt")
    velo = np.linalg.inv(Tr) @ P @ Tr  # SemanticKITTI's LiDAR poses
    W = ds.poses(sensor="lidar")
    assert np.allclose(velo, np.linalg.inv(W[0]) @ W, atol=1e-9)
    t = np.array([float(x) for x in (s / "times.txt").read_text().split()])
    assert np.allclose(t, ds.timestamps() - ds.timestamps()[0], atol=1e-6)
    lab = np.fromfile(s / "labels" / "000004.label", "<u4")
    assert np.array_equal(lab & 0xFFFF, ds[4]["lidar"].label[ds[4]["lidar"].range > 0])
    assert verify(d).ok and verify(d).files > verify(drive_ds).files
    (s / "times.txt").write_text("garbage\n")
    assert any("kitti/sequences/00/times.txt" in p for p in verify(d).problems)


def test_random_mode_dataset_has_rule_stats(tmp_path):
    from sim.capture.rig import rig_from_dict
    from sim.generate import generate
    from sim.io.dataset import open as open_ds

    rules = {"region": {"x": [-30, 30], "y": [-30, 30]}, "height_min": 1.0, "height_max": 2.5, "clearance_min": 1.0,
             "pitch_deg": [-5, 15], "max_sky_fraction": 0.5, "min_distinct_layers": 2}
    out = generate(make_town(), "random", rig_from_dict(RIG), frames=5, out=tmp_path / "r", seed=1, rules=rules,
                   progress=False, backend="embree")
    ds = open_ds(out)
    st = ds.info["stats"]["rules"]
    assert st["accepted"] == 5 and st["attempts"] == 5 + sum(st["rejected"].values())
    assert st["attempts"] == sum(f.state["attempts"] for f in ds)
    assert ds.info["config"]["rules"]["clearance_min"] == 1.0
    # the camera sits at the rig extrinsic of the sampled pose
    assert np.allclose(ds[0]["cam"].pose, ds[0].pose @ ds.extrinsic("cam"))


def test_pose_error_model_statistics():
    from sim.capture.traversals import PoseErrorModel

    m = PoseErrorModel(sigma_xy_m=0.8, sigma_z_m=0.1, sigma_yaw_deg=0.5, tau_s=20.0)
    t = np.arange(0, 20000, 1.0)
    e = m.errors(t, seed=3)
    assert e[:, 0].std() == pytest.approx(0.8, rel=0.1) and e[:, 2].std() == pytest.approx(0.1, rel=0.1)
    assert np.degrees(e[:, 3].std()) == pytest.approx(0.5, rel=0.1)
    lag1 = np.corrcoef(e[:-1, 0], e[1:, 0])[0, 1]
    assert lag1 == pytest.approx(np.exp(-1 / 20.0), abs=0.02)
    P = np.tile(np.eye(4), (len(t[:50]), 1, 1))
    N = m.apply(P, t[:50], seed=3)
    assert np.allclose(N[:, :3, 3], e[:50, :3]) and np.allclose(np.arctan2(N[:, 1, 0], N[:, 0, 0]), e[:50, 3])
    assert np.array_equal(m.errors(t[:50], 3), e[:50]) and not np.array_equal(m.errors(t[:50], 4), e[:50])
    rw = PoseErrorModel(random_walk_xy_m_per_sqrt_s=0.1).errors(np.arange(0, 400.0), 0)
    assert not PoseErrorModel().enabled
    assert np.abs(rw[-1, :2]).max() > 0 and np.allclose(rw[:, 2:], 0)


def test_object_changes_are_deterministic_and_off_the_road():
    from sim.capture.traversals import ObjectChanges, apply_object_changes
    from sim.capture.vehicle import Route

    sc = make_town()
    route = Route(sc.routes["loop"])
    ch = ObjectChanges(move_fraction=0.5, remove_fraction=0.25, add=3)
    a, ra = apply_object_changes(sc, ch, seed=11, route=route)
    b, rb = apply_object_changes(sc, ch, seed=11, route=route)
    c, _ = apply_object_changes(sc, ch, seed=12, route=route)
    assert ra == rb and [i.name for i in a.instances] == [i.name for i in b.instances]
    assert all(np.array_equal(x.pose, y.pose) for x, y in zip(a.instances, b.instances))
    assert [i.name for i in a.instances] != [i.name for i in c.instances] or ra != _
    assert ra["movable"] == 11 and len(ra["added"]) == 3 and ra["removed"] and ra["moved"]
    assert len(a.instances) == len(sc.instances) - len(ra["removed"]) + 3
    static = [i for i in sc.instances if i.prefab in ("bld", "tree", "road", "ground")]
    kept = {i.name: i for i in a.instances}
    assert all(np.array_equal(kept[i.name].pose, i.pose) for i in static)  # the town itself is untouched
    for inst in a.instances:
        if inst.prefab in ("car", "person") and (inst.name in ra["moved"] or inst.name in ra["added"]):
            _, dlat = route.project(inst.pose[None, :2, 3])
            assert abs(dlat[0]) > 2.0  # still beside the road
    assert len(sc.instances) == 28  # the input scene is not modified


def test_object_changes_never_overlap_a_changed_object():
    """Every moved or added object keeps clear of every other kept movable object (brute force
    over all pairs with scipy's cdist, radii from the meshes), in crowded changes too."""
    from scipy.spatial.distance import cdist

    from sim.capture.traversals import ObjectChanges, _radius, apply_object_changes

    sc = make_town()
    for seed in range(6):
        ch = ObjectChanges(move_fraction=1.0, move_m=8.0, add=30, add_gap_m=0.0, add_spread_m=2.0)
        a, rep = apply_object_changes(sc, ch, seed=seed, route=None)
        mov = [i for i in a.instances if i.prefab in ("car", "person")]
        xy = np.array([i.pose[:2, 3] for i in mov])
        r = np.array([_radius(a, i) for i in mov])
        gap = cdist(xy, xy) - (r[:, None] + r[None])
        changed = np.array([i.name in rep["moved"] or i.name in rep["added"] for i in mov])
        np.fill_diagonal(gap, np.inf)
        assert rep["moved"] and rep["added"]
        assert (gap[changed] >= -1e-9).all(), seed


def test_placerec_traversals(tmp_path):
    from sim.capture.rig import rig_from_dict
    from sim.capture.traversals import PoseErrorModel, default_traversals
    from sim.generate import generate_placerec
    from sim.io.dataset import open as open_ds

    trs = default_traversals(["train", "gallery", "q1"], seed=4, pose_error=PoseErrorModel(sigma_xy_m=1.0))
    out = generate_placerec(make_town(), trs, tmp_path / "pr", rig=rig_from_dict(RIG), frames=5,
                            capture={"mode": "distance", "interval": 6.0}, seed=4, progress=False, backend="embree")
    ds = open_ds(out)
    assert ds.sequences == ["train", "gallery", "q1"] and len(ds) == 15
    assert [f.sequence_index for f in ds.sequence("q1")] == list(range(5))
    tr, ga, q1 = (ds.sequence(n) for n in ds.sequences)
    assert all(f.pose_noisy is None for f in tr) and all(f.pose_noisy is not None for f in q1)
    err = np.linalg.norm(q1.positions(noisy=True) - q1.positions(), axis=1)
    assert 0.05 < err.mean() < 4.0
    lat = [np.median([f.state["lateral_m"] for f in s]) for s in (tr, ga, q1)]
    assert abs(lat[0]) < 0.05 and abs(lat[1] - trs[1].lane_offset_m) < 0.1 and abs(lat[2] - trs[2].lane_offset_m) < 0.1
    info = ds.info["traversals"]
    assert info[0]["objects_changed"] == {} and len(info[1]["objects_changed"]["added"]) == 3
    assert info[1]["appearance"]["time_of_day"] == "noon" and info[2]["appearance"]["time_of_day"] == "dusk"
    # each traversal's camera look differs; its labels come from its own (changed) scene
    assert not np.array_equal(tr[0]["cam"].rgb, ga[0]["cam"].rgb)
    assert ds.verify().ok


def test_preview(tmp_path, drive_ds):
    import shutil

    from PIL import Image

    from test_capture_rules import run_cli

    d = tmp_path / "ds"
    shutil.copytree(drive_ds, d)
    assert run_cli(["dataset", "preview", str(d), "--max-frames", "4"]) == 0
    for name in ("contact_sheet.png", "trajectory.png"):
        with Image.open(d / "preview" / name) as im:
            assert im.size[0] > 300 and im.size[1] > 300
    from sim.io.dataset import verify
    assert verify(d).ok  # previews are not part of the index


def test_cli_placerec_from_files(tmp_path, capsys):
    """generate-placerec with a scene YAML, a rig YAML and a traversals YAML; then export-kitti."""
    from test_capture_rules import run_cli

    from sim.io.dataset import open as open_ds

    (tmp_path / "scene.yaml").write_text(
        "name: strip\nlibrary: none\nlayers: []\nprefabs:\n"
        "  g: {generator: plane, params: {size: [120, 40]}, layer: road}\n"
        "  b: {generator: box, params: {size: [6, 6, 8]}, layer: building}\n"
        "  car: {generator: box, params: {size: [4, 1.8, 1.4]}, layer: car}\n"
        "instances:\n  - {prefab: g}\n  - {prefab: b, position: [0, 12, 0]}\n  - {prefab: b, position: [20, -12, 0]}\n"
        "  - {prefab: car, position: [-10, 4, 0]}\n  - {prefab: car, position: [10, -4, 0]}\n"
        "routes: {main: [[-50, 0, 0], [50, 0, 0]]}\n")
    (tmp_path / "rig.yaml").write_text("sensors:\n  - {name: scan, preset: cold-2d, xyz: [0, 0, 1.0]}\n")
    (tmp_path / "trav.yaml").write_text(
        "traversals:\n  - {name: ref}\n"
        "  - {name: rainy, lane_offset_m: 1.0, rain: 1.0, objects: {move_fraction: 1.0, move_m: 2.0},\n"
        "     pose_error: {sigma_xy_m: 0.5, tau_s: 5}}\n")
    out = tmp_path / "pr"
    argv = ["generate-placerec", "--scene", str(tmp_path / "scene.yaml"), "--rig", str(tmp_path / "rig.yaml"),
            "--traversals", str(tmp_path / "trav.yaml"), "--route", "main", "--capture-mode", "distance",
            "--interval", "10", "--out", str(out), "--quiet", "--backend", "embree", "--kitti"]
    assert run_cli(argv) == 0
    assert "sequences ref (" in capsys.readouterr().out
    ds = open_ds(out)
    assert ds.sequences == ["ref", "rainy"] and len(ds.sequence("ref")) == 11  # 0, 10, .. 100 m: an open route
    assert ds.info["traversals"][1]["objects_changed"]["moved"]
    assert all(f.pose_noisy is not None for f in ds.sequence("rainy"))
    assert (out / "kitti" / "sequences" / "01" / "poses.txt").is_file()
    (tmp_path / "bad.yaml").write_text("traversals:\n  - {name: a, rian: 0.5}\n")
    argv[argv.index(str(tmp_path / "trav.yaml"))] = str(tmp_path / "bad.yaml")
    argv[argv.index(str(out))] = str(tmp_path / "pr2")
    assert run_cli(argv) == 2
    assert "bad.yaml: traversals[0].rian: unknown field" in capsys.readouterr().err
