"""Real LiDAR readers and the shared projection: real Ouster frames (pcap via ouster-sdk), KITTI
sequences (round trip through our own KITTI export), generic folders, import as a dataset."""
import sys
from pathlib import Path

import numpy as np
import pytest

from sim.errors import ConfigError
from sim.io.real import (import_real, project_points, read_folder, read_kitti_poses, read_kitti_sequence,
                         read_ouster, spec_from_ouster_metadata, to_scan_batch)
from sim.sensors import lidar_preset

HERE = Path(__file__).resolve().parent
OUSTER = "realdata/ouster"
PCAP = "OS-1-128_v2.3.0_1024x10_lb_n3.pcap"
META = "OS-1-128_v2.3.0_1024x10.json"
POSES = "OS-1-128_v2.3.0_1024x10_lb_n3_poses_kitti.txt"


@pytest.fixture(scope="module")
def ouster_dir():
    d = HERE / "data" / OUSTER  # copied from ../shared (tests/data/README.md)
    pytest.importorskip("ouster.sdk", reason="ouster-sdk is an optional extra (pip install ouster-sdk)")
    return d


def test_ouster_frames_project_to_full_panoramas(ouster_dir):
    from ouster.sdk import core, open_source

    seq = read_ouster(ouster_dir / PCAP, ouster_dir / META, poses=ouster_dir / POSES)
    assert len(seq) == 3 and seq.spec.shape == (128, 1024)
    # independently: the valid returns (RANGE > 0) straight from the pcap
    src = open_source(str(ouster_dir / PCAP), meta=[str(ouster_dir / META)])
    info = src.sensor_info[0]
    ranges = [fs[0].field(core.ChanField.RANGE).astype(np.float64) / 1000.0 for fs in src]
    src.close()
    kitti = read_kitti_poses(ouster_dir / POSES)
    for f, rng_m in zip(seq, ranges):
        valid = rng_m > 0
        assert f.meta["valid_returns"] == int(valid.sum()) > 100_000
        pan = f.panorama()
        assert pan.range.shape == (128, 1024)
        assert pan.n_valid == int(valid.sum())  # every return gets its own pixel
        # ... the pixel of its beam (row) and measurement column, destaggered as ouster-sdk does it
        dest_valid = core.destagger(info, valid)
        dest_range = core.destagger(info, rng_m)
        assert np.array_equal(pan.valid, dest_valid)
        r, c = np.nonzero(valid)  # the points come in staggered row-major order
        shift = np.asarray(info.format.pixel_shift_by_row)
        assert np.array_equal(pan.row, r) and np.array_equal(pan.col, (c + shift[r]) % 1024)
        assert np.all(pan.kept)
        # recomputed ranges match the sensor's (mm resolution)
        assert np.abs(pan.range[dest_valid] - dest_range[dest_valid]).max() < 2e-3
        assert np.allclose(f.pose, kitti[f.index])
        assert 1.0 < pan.range[pan.valid].min() and pan.range.max() < 260
        assert f.timestamp is not None and 0 <= f.intensity.min() and f.intensity.max() <= 1


def test_ouster_metadata_spec_matches_preset(ouster_dir):
    spec = spec_from_ouster_metadata(ouster_dir / META)
    ref = lidar_preset("os1-128")
    assert spec.shape == ref.shape and spec.column_shift == ref.column_shift
    assert np.allclose(spec.elevation_deg, ref.elevation_deg) and np.allclose(spec.azimuth_offset_deg, ref.azimuth_offset_deg)
    assert spec.beam_origin_offset_m == pytest.approx(ref.beam_origin_offset_m)
    assert np.allclose(spec.lidar_to_sensor, ref.lidar_to_sensor)
    o1, d1 = spec.ray_pattern()
    o2, d2 = ref.ray_pattern()
    assert np.allclose(d1, d2) and np.allclose(o1, o2)


@pytest.mark.parametrize("name,opts", [("os1-64", {"columns": 512}), ("os1-128", {}), ("hdl-32e", {}),
                                       ("sick-lms1xx", {}), ("cold-2d", {})])
def test_projection_inverts_the_ray_pattern(name, opts):
    """A point on ray (i, j) of a spec projects back to pixel (i, j) with range n + t."""
    spec = lidar_preset(name, **opts)
    o, d = spec.ray_pattern()
    rng = np.random.default_rng(0)
    t = rng.uniform(0.5, spec.max_range * 0.9, spec.shape)
    p = o + t[..., None] * d
    pan = project_points(spec, p.reshape(-1, 3))
    H, W = spec.shape
    rows, cols = np.divmod(np.arange(H * W), W)
    if name == "cold-2d":  # first and last column are both 180 deg: one pixel for the two rays
        cols = np.where(cols == W - 1, 0, cols)
    assert np.array_equal(pan.row, rows) and np.array_equal(pan.col, cols)
    assert np.allclose(pan.range.ravel()[: W - 1], (spec.beam_origin_offset_m + t).ravel()[: W - 1], atol=1e-4)


def test_nearest_return_wins_and_outside_points_are_dropped():
    spec = lidar_preset("hdl-32e")
    o, d = spec.ray_pattern()
    pts = np.stack([d[5, 100] * 10, d[5, 100] * 4, d[5, 100] * 7, d[6, 100] * 3, np.array([0, 0, 50.0]), np.zeros(3)])
    pan = project_points(spec, pts, intensity=np.arange(6) / 10, label=np.arange(6, dtype=np.uint16))
    assert pan.range[5, 100] == pytest.approx(4.0) and pan.index[5, 100] == 1 and pan.label[5, 100] == 1
    assert pan.intensity[5, 100] == pytest.approx(0.1)
    assert list(pan.kept) == [False, True, False, True, False, False]
    assert pan.row[4] == -1 and pan.row[5] == -1  # straight up (outside the beams) and the origin
    assert pan.n_valid == 2


@pytest.fixture(scope="module")
def kitti_export(tmp_path_factory):
    sys.path.insert(0, str(HERE))
    from test_dataset import RIG, make_town

    from sim.capture.rig import rig_from_dict
    from sim.generate import generate
    from sim.io.dataset import export_kitti

    rig = {**RIG, "sensors": [{"name": "lidar", "preset": "os1-64", "options": {"columns": 512}, "xyz": [0, 0, 1.8],
                               "rpy_deg": [0, 0, 5]}]}
    root = tmp_path_factory.mktemp("kit") / "ds"
    generate(make_town(), "drive", rig_from_dict(rig), frames=4, out=root, seed=2,
             capture={"mode": "distance", "interval": 5.0}, progress=False, backend="embree")
    return root, export_kitti(root)


def test_kitti_sequence_round_trip(kitti_export):
    """Our KITTI export read back as real data: same points, LiDAR poses, and the panorama of the
    points equals the simulated range image (the projection inverts the ray pattern exactly)."""
    import sim.dataset

    root, k = kitti_export
    ds = sim.dataset.open(root)
    spec = ds.spec("lidar")
    seq = read_kitti_sequence(k / "sequences" / "00", spec)
    assert len(seq) == 4
    W = ds.poses(sensor="lidar")
    for f, fr in zip(seq, ds):
        L = fr["lidar"]
        assert np.array_equal(f.points, L.points[:, :3])
        assert np.allclose(f.pose, np.linalg.inv(W[0]) @ W[f.index], atol=1e-9)
        pan = f.panorama()
        hit = L.range > 0
        assert np.array_equal(pan.valid, hit)
        assert np.abs(pan.range[hit] - L.range[hit]).max() < 2e-4
        assert np.array_equal(pan.label, L.label)
    assert np.allclose(seq.timestamps, ds.timestamps() - ds.timestamps()[0], atol=1e-6)


def test_generic_folder_and_poses_csv(tmp_path):
    from sim.transforms import pose_matrix

    spec = lidar_preset("hdl-32e", columns=1024)
    o, d = spec.ray_pattern()
    pts = (o + 12.0 * d)[::3, ::7].reshape(-1, 3)
    np.save(tmp_path / "a.npy", np.hstack([pts, np.full((len(pts), 1), 0.5)]).astype(np.float32))
    np.hstack([pts, np.zeros((len(pts), 1))]).astype("<f4").tofile(tmp_path / "b.bin")
    T1 = pose_matrix((1, 2, 3), (0, 0, 90))
    (tmp_path / "poses.csv").write_text("file,timestamp,x,y,z,qx,qy,qz,qw\n"
                                        f"b.bin,0.2,1,2,3,0,0,{np.sin(np.pi / 4)},{np.cos(np.pi / 4)}\n"
                                        "a.npy,0.1,0,0,0,0,0,0,1\n")
    seq = read_folder(tmp_path, spec)
    assert [f.name for f in seq] == ["a", "b"]
    assert np.allclose(seq[1].pose, T1) and np.allclose(seq[0].pose, np.eye(4))
    assert seq[0].timestamp == pytest.approx(0.1) and seq[0].intensity[0] == pytest.approx(0.5)
    assert seq[1].panorama().n_valid == len(pts)
    (tmp_path / "p2.csv").write_text("x,y,z,roll_deg,pitch_deg,yaw_deg\n0,0,0,0,0,0\n1,2,3,0,0,90\n")
    assert np.allclose(read_folder(tmp_path, spec, poses_csv=tmp_path / "p2.csv")[1].pose, T1)
    (tmp_path / "bad.csv").write_text("x,y,z,roll_deg,pitch_deg,yaw_deg\n0,0,0,0,0,0\n1,2,oops,0,0,90\n")
    with pytest.raises(ConfigError, match="bad.csv: row 3: "):
        read_folder(tmp_path, spec, poses_csv=tmp_path / "bad.csv")
    (tmp_path / "bad.txt").write_text("1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(ConfigError, match="bad.txt: line 1: .*12 numbers"):
        read_kitti_poses(tmp_path / "bad.txt")


def test_import_real_as_dataset(tmp_path, kitti_export):
    import sim.dataset
    from sim.io.dataset import verify

    root, k = kitti_export
    spec = sim.dataset.open(root).spec("lidar")
    seq = read_kitti_sequence(k / "sequences" / "00", spec)
    out = import_real(seq, tmp_path / "real", progress=False)
    ds = sim.dataset.open(out)
    assert len(ds) == 4 and ds.info["mode"] == "real" and verify(out).ok
    sb = to_scan_batch([seq[2]])
    assert np.array_equal(ds[2]["lidar"].range, sb.range[0])
    assert np.allclose(ds.poses(), seq.poses)
    import_real(seq, tmp_path / "real", progress=False)  # resumes: nothing to do, same bytes
    assert verify(out).ok
