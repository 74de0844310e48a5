"""``simgen generate --mode poses --poses FILE``: frames captured at exactly the given poses,
from KITTI 3x4 rows, TUM or CSV files (issue 18 B6)."""
import numpy as np
import pytest

from sim.errors import ConfigError
from sim.io.pose_files import BODY_FROM_CAMERA, detect_format, read_pose_file
from sim.transforms import pose_matrix

RIG = {"name": "t", "sensors": [{"name": "lidar", "type": "lidar", "preset": "os1-64", "options": {"columns": 512},
                                 "noise": False}]}


def _poses():
    return np.stack([pose_matrix((2.0 + k, -1.0 + 0.5 * k, 1.7), (0, 0, 30 * k)) for k in range(3)])


def _write_all(tmp_path, P):
    from scipy.spatial.transform import Rotation

    k = tmp_path / "p.txt"
    k.write_text("".join(" ".join(f"{v:.17g}" for v in T[:3].ravel()) + "\n" for T in P))
    q = Rotation.from_matrix(P[:, :3, :3]).as_quat()
    t = tmp_path / "p.tum"
    t.write_text("# timestamp tx ty tz qx qy qz qw\n" + "".join(
        f"{0.5 * i:.3f} " + " ".join(f"{v:.17g}" for v in [*P[i, :3, 3], *q[i]]) + "\n" for i in range(len(P))))
    c = tmp_path / "p.csv"
    c.write_text("timestamp,x,y,z,qx,qy,qz,qw\n" + "".join(
        f"{0.5 * i}," + ",".join(f"{v:.17g}" for v in [*P[i, :3, 3], *q[i]]) + "\n" for i in range(len(P))))
    return k, t, c


def test_pose_file_formats_agree(tmp_path):
    P = _poses()
    k, t, c = _write_all(tmp_path, P)
    assert [detect_format(f) for f in (k, t, c)] == ["kitti", "tum", "csv"]
    for f in (k, t, c):
        pf = read_pose_file(f)
        assert np.allclose(pf.poses, P, atol=1e-12), f
    assert read_pose_file(k).timestamps is None and np.allclose(read_pose_file(t).timestamps, [0, 0.5, 1.0])
    # KITTI/OpenCV camera poses -> body poses: a camera moving along its z (forward) moves the body along x
    cam = np.tile(np.eye(4), (2, 1, 1))
    cam[1, 2, 3] = 4.0
    (tmp_path / "cam.txt").write_text("".join(" ".join(map(str, T[:3].ravel())) + "\n" for T in cam))
    body = read_pose_file(tmp_path / "cam.txt", convention="camera").poses
    assert np.allclose(body[1][:3, 3], [4, 0, 0]) and np.allclose(body[1][:3, :3], np.eye(3))
    assert np.allclose(BODY_FROM_CAMERA[:3, :3] @ [0, 0, 1], [1, 0, 0])
    (tmp_path / "bad.txt").write_text("1 0 0 0 0 1 0 0 0 0 2 0\n")
    with pytest.raises(ConfigError, match="pose 1: expected a finite rigid transform"):
        read_pose_file(tmp_path / "bad.txt")
    (tmp_path / "short.txt").write_text("1 2 3\n")
    with pytest.raises(ConfigError, match="got 3 values"):
        read_pose_file(tmp_path / "short.txt")


def test_generate_at_given_poses(tmp_path):
    import sim.dataset
    from sim.generate import generate
    from sim.registry import load_scene
    from sim.sensors import lidar_preset

    P = _poses()
    k, t, _ = _write_all(tmp_path, P)
    out = generate("town", "poses", RIG, frames=None, out=tmp_path / "ds", poses=t, progress=False)
    ds = sim.dataset.open(out)
    assert len(ds) == 3 and np.allclose(ds.poses(sensor="lidar"), P, atol=1e-12)
    assert np.allclose(ds.timestamps(), [0, 0.5, 1.0])
    # independent: cast the same spec at the same poses directly
    spec = lidar_preset("os1-64", columns=512)
    ref = spec.cast(load_scene("town", 0), P, seed=0)
    for i, fr in enumerate(ds):
        assert np.allclose(fr["lidar"].range, ref.range[i], atol=1e-4)
    # --frames takes the first N; more than the file has is refused before anything is written
    out2 = generate("town", "poses", RIG, frames=2, out=tmp_path / "ds2", poses=k, progress=False)
    assert len(sim.dataset.open(out2)) == 2
    with pytest.raises(ConfigError, match="has 3 poses, got --frames 5"):
        generate("town", "poses", RIG, frames=5, out=tmp_path / "ds3", poses=k, progress=False)
    assert not (tmp_path / "ds3").exists()
    with pytest.raises(ConfigError, match="--mode poses needs --poses"):
        generate("town", "poses", RIG, frames=None, out=tmp_path / "ds4", progress=False)


def test_cli_generate_mode_poses(tmp_path, capsys):
    import yaml

    import sim.dataset
    from sim.cli import main

    P = _poses()
    k, _, _ = _write_all(tmp_path, P)
    (tmp_path / "rig.yaml").write_text(yaml.safe_dump(RIG))
    rc = main(["generate", "--scene", "town", "--mode", "poses", "--poses", str(k), "--rig", str(tmp_path / "rig.yaml"),
               "--out", str(tmp_path / "ds"), "--quiet"])
    assert rc == 0 and np.allclose(sim.dataset.open(tmp_path / "ds").poses(sensor="lidar"), P, atol=1e-12)
    capsys.readouterr()
    rc = main(["generate", "--scene", "town", "--poses", str(k), "--out", str(tmp_path / "x"), "--quiet"])
    assert rc == 2 and "--poses goes with --mode poses" in capsys.readouterr().err
