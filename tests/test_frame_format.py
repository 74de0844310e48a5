"""The compact frame format (sim.io.compact): round trip within the stated precision against the
caster's float output, points derived on read against the stored points, the same reader for
old (v1) and compact datasets, and damaged containers reported by path and frame."""
from __future__ import annotations

import numpy as np
import pytest

import sim
from sim.errors import SimgenError
from sim.io import compact as cz
from sim.io import lidar_export as le

STEP = cz.RANGE_STEP_M


@pytest.fixture(scope="module")
def scan():
    scene = sim.load_scene("yard", 0)
    spec = sim.lidar_preset("os1-64", columns=512)
    poses = np.stack([sim.pose_from_xyzyaw(0.5, -3.0, 1.6, 20.0), sim.pose_from_xyzyaw(-4.0, 2.0, 1.2, 200.0)])
    s = spec.cast(scene, poses, seed=0)
    assert s.hit.mean() > 0.3  # the test needs returns
    return scene, s


def _write(folder, files):
    folder.mkdir(parents=True, exist_ok=True)
    for k, v in files.items():
        (folder / k).write_bytes(v)
    return folder


def test_round_trip_within_stated_precision(tmp_path, scan):
    scene, s = scan
    for i in range(len(s)):
        files = le.scan_files(s, i, scene=scene, compact=True)
        assert set(files) == {"panorama.zst", "meta.json"}
        got = le.read_scan(_write(tmp_path / f"c{i}", files))
        hit = s.hit[i]
        assert np.array_equal(got["range"] > 0, hit)
        err = np.abs(got["range"].astype(np.float64) - np.where(hit, s.range[i], 0))
        assert err.max() <= STEP / 2 + 1e-5  # 0.5 mm (+ float32 rounding of the decoded metres)
        assert np.abs(got["intensity"] - np.where(hit, s.intensity[i], 0)).max() <= 0.5 / 65535 + 1e-7
        assert np.array_equal(got["label"], s.label[i]) and np.array_equal(got["instance"], s.instance[i])
        enc = got["meta"]["encoding"]
        assert enc["range"]["meters_per_step"] == STEP and enc["range"]["max_error_m"] == STEP / 2
    # deterministic bytes
    assert le.scan_files(s, 1, scene=scene, compact=True) == le.scan_files(s, 1, scene=scene, compact=True)


def test_derived_points_equal_stored_points(tmp_path, scan):
    """Points derived from the 1 mm range and the spec's ray pattern vs the caster's own points
    (v1 points.bin): the same pixels, each within the range precision along its beam."""
    scene, s = scan
    for i in range(len(s)):
        v1 = le.read_scan(_write(tmp_path / f"v{i}", le.scan_files(s, i, scene=scene)))
        c = le.read_scan(_write(tmp_path / f"c{i}", le.scan_files(s, i, scene=scene, compact=True)))
        assert np.array_equal(c["points_pixel"], v1["points_pixel"])
        d = np.linalg.norm(c["points"][:, :3].astype(np.float64) - v1["points"][:, :3], axis=1)
        assert d.max() <= STEP / 2 + 2e-5
        assert np.abs(c["points"][:, 3] - v1["points"][:, 3]).max() <= 0.5 / 65535 + 1e-7
        assert np.array_equal(c["points_layer"], v1["points_layer"])
        assert np.array_equal(c["points_instance"], v1["points_instance"])
        # brute-force reference: every point is range - n along its own beam from its own origin
        o, dirs = s.spec.ray_pattern()
        k = v1["points_pixel"]
        ref = o.reshape(-1, 3)[k] + (s.range[i].reshape(-1)[k] - s.spec.beam_origin_offset_m)[:, None] * dirs.reshape(-1, 3)[k]
        assert np.abs(c["points"][:, :3] - ref).max() <= STEP / 2 + 1e-4


def test_extras_on_request_and_bytes(tmp_path, scan):
    scene, s = scan
    full = le.scan_files(s, 0, scene=scene)
    comp = le.scan_files(s, 0, scene=scene, compact=True)
    extra = le.scan_files(s, 0, scene=scene, compact=True, outputs=["points", "float"])
    assert {"points.bin", "points.label", "points_pixel.npy", "range.npy"} <= set(extra)
    assert extra["points.bin"] == full["points.bin"] and extra["range.npy"] == full["range.npy"]
    assert sum(map(len, comp.values())) * 5 < sum(map(len, full.values()))
    with pytest.raises(ValueError):
        le.scan_files(s, 0, compact=True, outputs=["bogus"])


def test_container_codec_is_lossless():
    rng = np.random.default_rng(0)
    arrays = {"a": rng.integers(0, 2 ** 32, (7, 33), dtype=np.uint32), "b": rng.integers(0, 2 ** 16, 50, dtype=np.uint16),
              "c": np.zeros((3, 0), np.uint16), "d": rng.integers(0, 9, (4, 5), dtype=np.uint16)}
    got = cz.unpack(cz.pack(arrays, delta=("a", "b", "c")))
    assert set(got) == set(arrays)
    for k in arrays:
        assert got[k].dtype == arrays[k].dtype and np.array_equal(got[k], arrays[k])


def _dataset(root, scan, compact: bool):
    from sim.io.dataset import DatasetWriter

    scene, s = scan
    w = DatasetWriter(root, {"scene": {"name": "yard"}, "layers": scene.layers.to_json(),
                             "rig": {"sensors": [{"name": "lidar", "type": "lidar", "spec": s.spec.to_json(),
                                                  "rig_from_sensor": np.eye(4).tolist()}]}})
    for k in range(len(s)):
        files = {f"lidar/{n}": b for n, b in le.scan_files(s, k, scene=scene, compact=compact).items()}
        w.write_frame(k, {"pose": s.poses[k].tolist(), "sensors": {"lidar": {
            "kind": "lidar", "dir": f"frames/{k:06d}/lidar", "world_from_sensor": s.poses[k].tolist()}}}, files)
    w.finish(len(s))
    w.close()
    return root


def test_old_and_compact_datasets_read_alike(tmp_path, scan):
    """The reader (what trainers and exporters use) gives the same arrays for a v1 dataset made
    by today's writer and a compact one; KITTI export works from both."""
    import sim.dataset
    from sim.io.dataset import export_kitti

    old = sim.dataset.open(_dataset(tmp_path / "old", scan, compact=False))
    new = sim.dataset.open(_dataset(tmp_path / "new", scan, compact=True))
    for fo, fn in zip(old, new):
        a, b = fo["lidar"], fn["lidar"]
        for key in ("range", "intensity", "label", "instance", "points"):
            assert key in a and key in b
        assert np.abs(a.range - b.range).max() <= STEP / 2 + 1e-5
        assert np.array_equal(a.label, b.label)
        assert np.abs(a.points - b.points).max() <= STEP / 2 + 2e-5
    ko, kn = export_kitti(old.root), export_kitti(new.root)
    vo = np.fromfile(ko / "sequences/00/velodyne/000001.bin", "<f4").reshape(-1, 4)
    vn = np.fromfile(kn / "sequences/00/velodyne/000001.bin", "<f4").reshape(-1, 4)
    assert vo.shape == vn.shape and np.abs(vo - vn).max() <= STEP / 2 + 2e-5
    assert (ko / "sequences/00/labels/000001.label").read_bytes() == (kn / "sequences/00/labels/000001.label").read_bytes()


@pytest.mark.parametrize("damage", ["truncate", "flip"])
def test_damaged_container_is_named(tmp_path, scan, damage):
    import sim.dataset
    from sim.io.dataset import verify

    root = _dataset(tmp_path / "ds", scan, compact=True)
    f = root / "frames" / "000001" / "lidar" / "panorama.zst"
    data = bytearray(f.read_bytes())
    if damage == "truncate":
        data = data[: len(data) // 2]
    else:
        data[len(data) // 2] ^= 0x5A
    f.write_bytes(bytes(data))
    rep = verify(root)
    assert not rep.ok and any("frames/000001/lidar/panorama.zst" in p for p in rep.problems), rep.problems
    ds = sim.dataset.open(root)
    assert ds[0]["lidar"].range.shape == scan[1].spec.shape  # the intact frame still reads
    with pytest.raises(SimgenError) as e:
        ds[1]["lidar"].range
    msg = str(e.value)
    assert "frame 000001" in msg and "panorama.zst" in msg and "damaged or truncated" in msg


def test_camera_depth_round_trip(tmp_path):
    from sim.io import camera_export as ce
    from sim.sensors.camera import Frames, camera_preset

    spec = camera_preset("rgb-640x480")
    rng = np.random.default_rng(1)
    H, W = spec.height, spec.width
    depth = rng.uniform(0.2, float(spec.far), (1, H, W)).astype(np.float32)
    depth[0, :10] = 0  # nothing within far
    fr = Frames(spec=spec, poses=np.eye(4)[None], rgb=rng.integers(0, 255, (1, H, W, 3), dtype=np.uint8),
                depth=depth, semantic=None, instance=None)
    files = ce.frame_files(fr, 0, compact=True)
    assert "depth.zst" in files and "depth.npy" not in files
    got = ce.read_depth(_write(tmp_path / "cam", files))
    assert np.array_equal(got == 0, depth[0] == 0)
    assert np.abs(got - depth[0]).max() <= STEP / 2 + 1e-5
    assert "depth.npy" in ce.frame_files(fr, 0, compact=True, float_depth=True)
    # ... and through the dataset reader (what trainers and exporters use)
    import sim.dataset
    from sim.io.dataset import DatasetWriter

    w = DatasetWriter(tmp_path / "ds", {"scene": {"name": "t"}, "rig": {"sensors": [{"name": "camera", "type": "camera"}]}})
    w.write_frame(0, {"pose": np.eye(4).tolist(), "sensors": {"camera": {
        "kind": "camera", "dir": "frames/000000/camera", "world_from_sensor": np.eye(4).tolist()}}},
        {f"camera/{k}": v for k, v in files.items()})
    w.finish(1)
    w.close()
    sd = sim.dataset.open(tmp_path / "ds")[0]["camera"]
    assert "depth" in sd and np.array_equal(sd.depth, got)


def test_generate_format_flags_are_checked(tmp_path):
    from sim.cli import main

    out = tmp_path / "ds"
    assert main(["generate", "--scene", "yard", "--frames", "1", "--format", "v1", "--outputs", "points",
                 "--out", str(out)]) == 2
    assert main(["generate", "--scene", "yard", "--frames", "1", "--format", "compact", "--outputs", "nope",
                 "--out", str(out)]) == 2
    assert not out.exists()
