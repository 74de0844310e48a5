"""Real-data readers on files they were not developed on (issue 18 B1-B3, issue 14 section 6):
Ouster timestamps for the revisit split, truncated pcaps and metadata that does not match the
packets, per-model Ouster range limits, and KITTI odometry in its standard layout with --poses."""
import json
from pathlib import Path

import numpy as np
import pytest

from sim.errors import ConfigError, SimgenError
from sim.io.real import (OUSTER_RANGE_LIMITS, find_kitti_sequence, ouster_range_limits, read_kitti_sequence,
                         read_ouster, revisit_split, spec_from_ouster_metadata)
from sim.io.real.pcap import scan_pcap

DATA = Path(__file__).resolve().parent / "data"
OUSTER = DATA / "realdata" / "ouster"
PCAP = OUSTER / "OS-1-128_v2.3.0_1024x10_lb_n3.pcap"
META = OUSTER / "OS-1-128_v2.3.0_1024x10.json"
POSES = OUSTER / "OS-1-128_v2.3.0_1024x10_lb_n3_poses_kitti.txt"
META64 = DATA / "sensors" / "ouster_os1-64_fw2.1.2.json"


@pytest.fixture(scope="module")
def sdk():
    return pytest.importorskip("ouster.sdk", reason="ouster-sdk is an optional extra (pip install ouster-sdk)")


def _sdk_frames():
    from ouster.sdk import open_source
    src = open_source(str(PCAP), meta=[str(META)])
    out = [fs[0] for fs in src]
    src.close()
    return out


def test_ouster_timestamps_column_and_packet_feed_the_revisit_split(sdk):
    scans = _sdk_frames()
    col = np.array([np.asarray(s.timestamp)[np.asarray(s.timestamp) > 0][0] * 1e-9 for s in scans])
    pkt = np.array([np.asarray(s.packet_timestamp)[np.asarray(s.packet_timestamp) > 0][0] * 1e-9 for s in scans])
    seq = read_ouster(PCAP, META, poses=POSES)
    assert seq.timestamp_source.startswith("column") and np.allclose(seq.timestamps, col, rtol=0, atol=1e-9)
    assert [f.timestamp for f in seq] == pytest.approx(col.tolist(), abs=1e-9)
    assert np.allclose(np.diff(seq.timestamps), 0.1, atol=2e-3)  # 10 Hz
    pseq = read_ouster(PCAP, META, poses=POSES, timestamps="packet")
    assert pseq.timestamp_source.startswith("packet") and np.allclose(pseq.timestamps, pkt, rtol=0, atol=1e-6)
    assert pkt[0] > 1.6e9  # UNIX time of the capture (2022), not the sensor clock (~991 s since boot)
    # the split that used to fail on None timestamps: frame 2 (0.2 s) revisits frame 0 within 50 m
    p = np.asarray(seq.poses)[:, :3, 3]
    assert np.linalg.norm(p[2] - p[0]) < 50
    sp = revisit_split(seq, gap_s=0.15, revisit_m=50.0)
    assert sp.gallery.tolist() == [0, 1] and sp.query.tolist() == [2]
    with pytest.raises(ConfigError, match="--timestamps"):
        read_ouster(PCAP, META, timestamps="gps")


def test_cli_import_ouster_with_split_revisit(sdk, tmp_path, capsys):
    import sim.dataset
    from sim.cli import main

    out = tmp_path / "ds"
    rc = main(["dataset", "import-real", "--ouster", str(PCAP), "--meta", str(META), "--poses", str(POSES),
               "--split-revisit", "0.15", "--revisit-m", "50", "--out", str(out), "--quiet"])
    o = capsys.readouterr().out
    assert rc == 0 and "timestamps: column" in o and "gallery 2, query 1" in o
    ds = sim.dataset.open(out)
    assert len(ds) == 3


def test_truncated_pcap_says_packets_and_frames(sdk, tmp_path, capsys):
    cut = tmp_path / "cut.pcap"
    cut.write_bytes(PCAP.read_bytes()[:900_000])
    full, short = scan_pcap(PCAP), scan_pcap(cut)
    # independent count: 64 lidar packets (16 columns each) a 1024-column frame, 3 frames
    assert full.udp[(7502, 8448)] == 192 and not full.truncated
    assert short.truncated and short.packets < full.packets
    with pytest.warns(UserWarning, match=r"ended early .* read 121 complete packets, 2 frames \(1 of them incomplete\)"):
        seq = read_ouster(cut, META)
    assert len(seq) == 2 and seq[0].meta["complete"] and not seq[1].meta["complete"]
    assert 0 < seq[1].meta["columns_received"] < 1024
    from sim.cli import main
    rc = main(["dataset", "import-real", "--ouster", str(cut), "--meta", str(META), "--out", str(tmp_path / "o"),
               "--quiet"])
    err = capsys.readouterr().err
    assert rc == 0 and err.count("simgen: warning:") == 1 and "the file ended early" in err


def test_metadata_that_does_not_match_the_packets(sdk, tmp_path, capsys):
    with pytest.raises(SimgenError) as e:
        read_ouster(PCAP, META64)
    msg = str(e.value)
    # OS1-64 legacy: 16 columns x (16 + 12 x 64 + 4) bytes = 12608; the pcap has the OS1-128's 8448
    assert "disagree" in msg and "OS-1-64 (64 beams" in msg and "12608-byte" in msg and "192 x 8448 bytes on port 7502" in msg
    from sim.cli import main
    rc = main(["dataset", "import-real", "--ouster", str(PCAP), "--meta", str(META64), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "disagree" in err and not (tmp_path / "o").exists()


def test_ouster_range_limits_per_model(sdk):
    m = json.loads(META.read_text())
    assert ouster_range_limits(m)[:2] == (0.3, 120.0)
    os2 = dict(m, prod_line="OS-2-128")
    lo, hi, src = ouster_range_limits(os2)
    assert hi >= 330 and "ISSUE18" in src
    spec = spec_from_ouster_metadata(os2)
    assert spec.max_range == hi and "OS-2" in spec.source
    assert ouster_range_limits(dict(m, prod_line="OS0-64"))[1] == OUSTER_RANGE_LIMITS["OS-0"][1]
    fw3 = dict(m, config_params=dict(m.get("config_params", {}), min_range_threshold_cm=50))
    assert ouster_range_limits(fw3)[0] == 0.5
    assert spec_from_ouster_metadata(m, max_range=80.0).max_range == 80.0
    # the real OS1-128 frames: every return survives projection, whatever the range limit says
    f = read_ouster(PCAP, META)[0]
    assert f.panorama().n_valid == f.meta["valid_returns"]


def _kitti_standard(tmp_path, seq="07", n=3):
    """dataset/sequences/NN/{velodyne,calib.txt,times.txt} and dataset/poses/NN.txt."""
    rng = np.random.default_rng(0)
    root = tmp_path / "dataset"
    sd = root / "sequences" / seq
    (sd / "velodyne").mkdir(parents=True)
    (root / "poses").mkdir()
    for i in range(n):
        pts = np.hstack([rng.uniform(-20, 20, (50, 3)), rng.uniform(0, 1, (50, 1))]).astype("<f4")
        pts.tofile(sd / "velodyne" / f"{i:06d}.bin")
    Tr = np.eye(4)
    Tr[:3, :3] = [[0, -1, 0], [0, 0, -1], [1, 0, 0]]  # velodyne -> camera 0 axes
    Tr[:3, 3] = [0.1, -0.2, 0.3]
    (sd / "calib.txt").write_text("P0: " + " ".join(["0"] * 12) + "\nTr: " + " ".join(map(str, Tr[:3].ravel())) + "\n")
    (sd / "times.txt").write_text("".join(f"{0.1 * i:.6e}\n" for i in range(n)))
    P = np.tile(np.eye(4), (n, 1, 1))
    P[:, 2, 3] = np.arange(n) * 1.5  # camera z forward: 1.5 m a frame
    (root / "poses" / f"{seq}.txt").write_text("".join(" ".join(map(str, p[:3].ravel())) + "\n" for p in P))
    return root, sd, Tr, P


def test_kitti_standard_layout_and_poses_flag(tmp_path, capsys):
    root, sd, Tr, P = _kitti_standard(tmp_path)
    for arg, kw in ((sd, {}), (root, {}), (root / "sequences", {}), (root, {"sequence": "07"})):
        seq = read_kitti_sequence(arg, **kw)
        assert len(seq) == 3 and seq.pose_source == str(root / "poses" / "07.txt")
        L = np.linalg.inv(Tr) @ P @ Tr
        assert np.allclose(seq.poses, L) and np.allclose(seq[2].pose[:3, 3], [1.5 * 2, 0, 0], atol=1e-9)
    assert np.allclose(seq.timestamps, [0, 0.1, 0.2])
    # --poses replaces the layout's poses
    P2 = P.copy()
    P2[:, 0, 3] = [0, 5, 10]
    alt = tmp_path / "gt.txt"
    alt.write_text("".join(" ".join(map(str, p[:3].ravel())) + "\n" for p in P2))
    seq = read_kitti_sequence(sd, poses=alt)
    assert seq.pose_source == str(alt) and np.allclose(seq.poses, np.linalg.inv(Tr) @ P2 @ Tr)
    # two sequences: the dataset root needs --sequence
    (root / "sequences" / "08" / "velodyne").mkdir(parents=True)
    with pytest.raises(ConfigError, match="sequences 07, 08: pick one"):
        find_kitti_sequence(root)
    with pytest.raises(ConfigError, match="expected one of 07, 08, got '09'"):
        find_kitti_sequence(root, "09")
    import sim.dataset
    from sim.cli import main
    out = tmp_path / "ds"
    assert main(["dataset", "import-real", "--kitti", str(root), "--sequence", "07", "--poses", str(alt),
                 "--out", str(out), "--quiet"]) == 0
    ds = sim.dataset.open(out)
    W = ds.poses(sensor="lidar")
    assert np.allclose(W, np.linalg.inv(Tr) @ P2 @ Tr, atol=1e-9)
    capsys.readouterr()
    assert main(["dataset", "import-real", "--folder", str(sd / "velodyne"), "--sequence", "07", "--sensor", "hdl-32e",
                 "--out", str(tmp_path / "x")]) == 2
    assert "--sequence goes with --kitti" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["hdl-32e", "os1-64", "os1-128", "sick-lms1xx"])
def test_panorama_convention_text_is_the_sensors_own(name, tmp_path):
    """meta.json's panorama_convention states this sensor's column azimuths (from its rays) and no
    fixed '+4 deg'; the numbers are checked against the ray directions (brute force)."""
    import re

    from sim.io.lidar_export import panorama_convention
    from sim.sensors import lidar_preset

    spec = lidar_preset(name)
    text = panorama_convention(spec)
    assert "+4 deg" not in text
    _, d = spec.ray_pattern()
    W = spec.columns
    for j, deg in re.findall(r"column (\d+) looks at ([+-]\d+\.\d+) deg", text):
        ref = np.degrees(np.angle(np.exp(1j * np.arctan2(d[:, int(j), 1], d[:, int(j), 0])).mean()))
        assert abs((float(deg) - ref + 180) % 360 - 180) < 0.006, (j, deg, ref)
    assert f"{spec.rows} x {W} panorama" in text and f"{spec.elevation_deg[0]:+.2f} deg" in text
    assert ("Destaggered" in text) == (spec.column_shift is not None)
