"""Real place-recognition data through the real-LiDAR readers: a KITTI sequence split into
gallery/query by revisits (written as one dataset with two sequences), Oxford Radar RobotCar
Velodyne folders (.bin and raw .png scans) posed from gps/ins.csv. All data is synthetic, written
here in the datasets' own file formats."""
import math

import numpy as np
import pytest

from sim.errors import ConfigError
from sim.io.real import (OXFORD_BASE_TO_FIRE_M, OXFORD_INS_COLUMNS, import_real, kitti_hdl64_spec,
                         read_kitti_sequence, read_oxford_ins, read_oxford_velodyne, revisit_split)
from sim.sensors import lidar_preset

H_FIRE = OXFORD_BASE_TO_FIRE_M
ENU_FROM_NED = np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]])


# -- independent geometry helpers -------------------------------------------------------------
def rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def se3(R, t):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def xyzrpy(x, y, z, roll, pitch, yaw):
    return se3(rz(yaw) @ ry(pitch) @ rx(roll), (x, y, z))


def expected_column(az_deg, W):
    """simgen's panorama: column 0 = azimuth +180 deg, azimuth decreasing with the column."""
    return np.mod(np.rint((180.0 - np.asarray(az_deg)) / (360.0 / W)), W).astype(int)


# -- KITTI: a drive that loops back to its start ------------------------------------------------
TR = se3(np.array([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]]) @ rz(0.01), (0.02, -0.08, -0.27))  # velodyne -> camera 0
WALL_R, GROUND_Z = 60.0, -1.73


def cast_wall_and_ground(pose, dirs):
    """World hits of rays ``dirs`` (sensor frame, unit) from ``pose``: a vertical cylinder of
    radius WALL_R around the origin and the ground plane z = GROUND_Z (whichever is nearer)."""
    o, d = pose[:3, 3], dirs @ pose[:3, :3].T
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (o[0] * d[:, 0] + o[1] * d[:, 1])
    c = o[0] ** 2 + o[1] ** 2 - WALL_R ** 2
    s_wall = (-b + np.sqrt(b * b - 4 * a * c)) / (2 * a)
    with np.errstate(divide="ignore"):
        s_ground = np.where(d[:, 2] < 0, (GROUND_Z - o[2]) / d[:, 2], np.inf)
    return np.minimum(s_wall, s_ground)


@pytest.fixture(scope="module")
def kitti_loop(tmp_path_factory):
    """40 frames, 2 s apart (jittered), on a 20 m circle (a lap is 50 s) for 1.6 laps, the second
    lap 1.2 m further out; every frame's points cast from its known pose on a subset of the
    kitti-hdl64 (64 x 512) rays."""
    rng = np.random.default_rng(7)
    root = tmp_path_factory.mktemp("kitti") / "sequences" / "00"
    (root / "velodyne").mkdir(parents=True)
    spec = kitti_hdl64_spec(columns=512)
    _, d = spec.ray_pattern()
    rows, cols = np.meshgrid(np.arange(0, 64, 4), np.arange(3, 512, 8), indexing="ij")
    rows, cols = rows.ravel(), cols.ravel()
    dirs = d[rows, cols]
    n = 40
    t = 2.0 * np.arange(n) + rng.uniform(-0.05, 0.05, n)
    th = 2 * np.pi * t / 50.0
    radius = np.where(t < 50.0, 20.0, 21.2)
    L = np.array([xyzrpy(radius[k] * math.cos(th[k]), radius[k] * math.sin(th[k]), 0.1 * math.sin(th[k]),
                         0.0, 0.01 * math.cos(th[k]), th[k] + math.pi / 2) for k in range(n)])
    ranges = []
    for k in range(n):
        s = cast_wall_and_ground(L[k], dirs)
        pts = s[:, None] * dirs  # sensor frame
        inten = rng.uniform(0, 1, len(pts))
        np.hstack([pts, inten[:, None]]).astype("<f4").tofile(root / "velodyne" / f"{k:06d}.bin")
        ranges.append(s)
    P = TR @ L @ np.linalg.inv(TR)  # camera-0 poses, as KITTI stores them
    (root / "poses.txt").write_text("".join(" ".join(f"{v:.17g}" for v in p[:3].ravel()) + "\n" for p in P))
    (root / "calib.txt").write_text("P0: " + " ".join(["0"] * 12) + "\nTr: " + " ".join(f"{v:.17g}" for v in TR[:3].ravel()) + "\n")
    (root / "times.txt").write_text("".join(f"{v:.9e}\n" for v in t))
    return {"root": root, "spec": spec, "L": L, "t": t, "rows": rows, "cols": cols, "ranges": np.array(ranges)}


def brute_force_split(p, t, gap_s, revisit_m):
    D = np.linalg.norm(p[:, None] - p[None], axis=-1)
    dt = t[:, None] - t[None]  # t_i - t_j
    rev = ((D <= revisit_m) & (dt >= gap_s)).any(axis=1)
    t0 = t[rev].min()
    gal = np.flatnonzero(t < t0)
    later = np.flatnonzero(t >= t0)
    sub = (D[np.ix_(later, gal)] <= revisit_m) & (dt[np.ix_(later, gal)] >= gap_s)
    return gal, later[sub.any(axis=1)]


@pytest.mark.parametrize("gap_s,revisit_m", [(30.0, 5.0), (30.0, 2.0), (45.0, 10.0)])
def test_revisit_split_matches_brute_force(kitti_loop, gap_s, revisit_m):
    seq = read_kitti_sequence(kitti_loop["root"])
    assert np.allclose(seq.poses, kitti_loop["L"], atol=1e-9)  # poses.txt turned back into LiDAR poses
    sp = revisit_split(seq, gap_s=gap_s, revisit_m=revisit_m)
    p, t = kitti_loop["L"][:, :3, 3], kitti_loop["t"]
    gal, qry = brute_force_split(p, t, gap_s, revisit_m)
    assert np.array_equal(sp.gallery, gal) and np.array_equal(sp.query, qry)
    assert len(gal) > 10 and len(qry) > 3
    assert not set(sp.gallery.tolist()) & set(sp.query.tolist())
    assert sp.left_out == len(t) - len(gal) - len(qry) and sp.first_revisit_s == pytest.approx(t[qry[0]])
    for i in sp.query:  # every query has a gallery frame within revisit_m, gap_s earlier
        D = np.linalg.norm(p[sp.gallery] - p[i], axis=1)
        assert ((D <= revisit_m) & (t[sp.gallery] <= t[i] - gap_s)).any()


def test_split_dataset_opens_and_panoramas_hold_the_cast_points(kitti_loop, tmp_path):
    torch = pytest.importorskip("torch")  # placerec reads the panoramas into torch tensors
    import sim.dataset
    from placerec.data import load_panoramas
    from sim.io.dataset import verify

    seq = read_kitti_sequence(kitti_loop["root"])
    assert seq.spec == kitti_hdl64_spec()  # the reader's default panorama
    seq = read_kitti_sequence(kitti_loop["root"], kitti_loop["spec"])
    sp = revisit_split(seq)
    out = import_real(seq, tmp_path / "pr", split=sp, progress=False)
    ds = sim.dataset.open(out)
    assert ds.sequences == ["gallery", "query"] and verify(out).ok
    assert ds.info["config"]["split"] == sp.to_json()
    L, t = kitti_loop["L"], kitti_loop["t"]
    rows, cols, R = kitti_loop["rows"], kitti_loop["cols"], kitti_loop["ranges"]
    for name, idx in (("gallery", sp.gallery), ("query", sp.query)):
        sub = ds.sequence(name)
        assert [f.record["source_index"] for f in sub] == idx.tolist()
        assert [f.record["sequence_index"] for f in sub] == list(range(len(idx)))
        assert np.allclose(ds.poses(name, sensor="lidar"), L[idx], atol=1e-9)
        assert np.allclose(ds.timestamps(name), t[idx])
        ps = load_panoramas(ds, [name], progress=False)
        assert tuple(ps.images.shape) == (len(idx), 1, 64, 512) and ps.images.dtype == torch.uint8
        assert np.allclose(ps.positions, L[idx, :3, 3]) and ps.sequences == [name] * len(idx)
        for m, k in enumerate(idx):
            rng_img = sub[m]["lidar"].range
            expect = np.zeros((64, 512), np.float32)
            expect[rows, cols] = R[k]
            assert np.array_equal(rng_img > 0, expect > 0)  # every cast point in its own ray's pixel
            assert np.abs(rng_img - expect).max() < 1e-3
            png8 = np.zeros((64, 512), np.uint8)
            png8[rows, cols] = np.floor(R[k] / 120.0 * 255 + 0.5).astype(np.uint8)
            assert np.array_equal(ps.images[m, 0].numpy(), png8)
    # the queries really are revisits: each query position near some gallery position
    gp, qp = ds.positions("gallery"), ds.positions("query")
    assert (np.linalg.norm(qp[:, None] - gp[None], axis=-1).min(axis=1) <= 5.0).all()
    import_real(seq, tmp_path / "pr", split=sp, progress=False)  # resumes: nothing to redo
    assert verify(out).ok
    with pytest.raises(ConfigError, match="another scene, seed or config"):  # another split, same folder
        import_real(seq, tmp_path / "pr", split=revisit_split(seq, revisit_m=2.0), progress=False)


def test_split_errors(kitti_loop, tmp_path):
    seq = read_kitti_sequence(kitti_loop["root"])
    with pytest.raises(ConfigError, match="no revisit: no frame lies within 5 m of a frame recorded at least 100 s"):
        revisit_split(seq, gap_s=100.0)
    with pytest.raises(ConfigError, match="--split-revisit"):
        revisit_split(seq, gap_s=0.0)
    with pytest.raises(ConfigError, match="--revisit-m"):
        revisit_split(seq, revisit_m=-1.0)
    with pytest.raises(ConfigError, match="frame 3 is in more than one sequence"):
        import_real(seq, tmp_path / "x", split={"gallery": [0, 3], "query": [3]}, progress=False)
    bare = tmp_path / "bare"
    (bare / "velodyne").mkdir(parents=True)
    (bare / "velodyne" / "000000.bin").write_bytes((kitti_loop["root"] / "velodyne" / "000000.bin").read_bytes())
    with pytest.raises(ConfigError, match="needs a pose per frame"):
        revisit_split(read_kitti_sequence(bare))
    (bare / "poses.txt").write_text(" ".join(["1", "0", "0", "0", "0", "1", "0", "0", "0", "0", "1", "0"]) + "\n")
    with pytest.raises(ConfigError, match="needs a time per frame"):
        revisit_split(read_kitti_sequence(bare))
    (bare / "times.txt").write_text("0.0\n0.1\n")
    with pytest.raises(ConfigError, match=r"times.txt: 2 times for 1 scans"):
        read_kitti_sequence(bare)
    (bare / "times.txt").write_text("0.0\n")
    (bare / "velodyne" / "000000.bin").write_bytes(b"\0" * 20)
    with pytest.raises(ConfigError, match=r"000000.bin: 20 bytes is not a whole number of points"):
        read_kitti_sequence(bare)[0]


# -- Oxford Radar RobotCar -----------------------------------------------------------------------
T0 = 1547131046353776  # us
SCANS = T0 + np.array([0, 50_013, 100_020, 149_990, 200_004])
INS_T = T0 - 90_000 + np.cumsum([0, 40_000, 55_000, 38_000, 61_000, 47_000, 52_000, 45_000, 60_000])
ROLL, PITCH = 0.021, -0.034


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def ins_rows():
    k = np.arange(len(INS_T))
    north = 5735000.0 + 1.9 * k + 0.05 * k ** 2
    east = 620000.0 - 0.7 * k
    down = -110.0 + 0.02 * k
    yaw = wrap(3.02 + 0.03 * k)  # crosses +-pi
    return north, east, down, yaw


def write_ins(path, rows=None):
    north, east, down, yaw = ins_rows()
    lines = [",".join(OXFORD_INS_COLUMNS)]
    for i, t in enumerate(INS_T):
        v = {"timestamp": t, "ins_status": "INS_SOLUTION_GOOD", "latitude": 51.76, "longitude": -1.26,
             "altitude": 110.0, "northing": f"{north[i]:.6f}", "easting": f"{east[i]:.6f}", "down": f"{down[i]:.6f}",
             "utm_zone": "30U", "velocity_north": 1.0, "velocity_east": 0.0, "velocity_down": 0.0,
             "roll": ROLL, "pitch": PITCH, "yaw": f"{yaw[i]:.9f}"}
        lines.append(",".join(str(v[c]) for c in OXFORD_INS_COLUMNS))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(rows if rows is not None else lines) + "\n")
    return lines


def expected_world_from_ins(t_us):
    """Linear position and (constant roll/pitch) short-arc yaw between the bracketing INS rows."""
    north, east, down, yaw = ins_rows()
    k = np.searchsorted(INS_T, t_us, side="right") - 1
    f = (t_us - INS_T[k]) / (INS_T[k + 1] - INS_T[k])
    pos = np.array([north[k], east[k], down[k]]) * (1 - f) + np.array([north[k + 1], east[k + 1], down[k + 1]]) * f
    y = yaw[k] + f * wrap(yaw[k + 1] - yaw[k])
    T = se3(ENU_FROM_NED, (0, 0, 0)) @ se3(rz(y) @ ry(PITCH) @ rx(ROLL), pos)
    return T


# ins_from_velodyne like the SDK's left Velodyne (turned round: yaw = pi), no tilt, so the
# sensor frame S is x forward, y left, z up and p_O = (-x_S, y_S, -z_S - h)
E_TURNED = xyzrpy(-0.60, -0.34, -0.27, 0.0, 0.0, math.pi)
O_FROM_S = se3(np.diag([-1.0, 1, -1]), (0, 0, -H_FIRE))


def write_bin(path, p_o, inten):
    np.stack([p_o[:, 0], p_o[:, 1], p_o[:, 2], inten]).astype("<f4").tofile(path)  # 4 x N: all x, all y, ...


@pytest.fixture()
def oxford(tmp_path):
    """A traversal folder: velodyne_left/<ts>.bin, velodyne_left.timestamps, gps/ins.csv."""
    rng = np.random.default_rng(3)
    root = tmp_path / "2019-01-10-11-46-21-radar-oxford-10k"
    vdir = root / "velodyne_left"
    vdir.mkdir(parents=True)
    spec = lidar_preset("hdl-32e")
    o, d = spec.ray_pattern()
    pix = rng.choice(spec.n_rays, 400, replace=False)
    i, j = np.divmod(pix, spec.columns)
    scans = {}
    for ts in SCANS:
        s = rng.uniform(2.0, 90.0, len(pix))
        p_s = o[i, j] + s[:, None] * d[i, j]
        p_o = (O_FROM_S @ np.hstack([p_s, np.ones((len(p_s), 1))]).T).T[:, :3]
        inten = rng.integers(0, 256, len(pix)).astype(np.float32)
        write_bin(vdir / f"{ts}.bin", p_o, inten)
        scans[int(ts)] = (p_s, s, inten)
    (root / "velodyne_left.timestamps").write_text("".join(f"{ts} 1\n" for ts in SCANS))
    write_ins(root / "gps" / "ins.csv")
    return {"root": root, "vdir": vdir, "spec": spec, "i": i, "j": j, "scans": scans}


def test_oxford_bin_points_poses_and_projection(oxford):
    seq = read_oxford_velodyne(oxford["vdir"], extrinsics=E_TURNED)  # ins.csv found at ../gps/ins.csv
    assert len(seq) == len(SCANS) and seq.spec == lidar_preset("hdl-32e")
    assert np.allclose(seq.timestamps, SCANS * 1e-6, rtol=0, atol=1e-7)
    for f, ts in zip(seq, SCANS):
        assert f.name == str(ts) and f.meta["timestamp_us"] == ts
        p_s, s, inten = oxford["scans"][int(ts)]
        assert np.abs(f.points - p_s).max() < 1e-4
        assert np.allclose(f.intensity, inten / 255.0)
        # the pose: INS interpolated at the scan time, then the extrinsics, then O_from_S
        want = expected_world_from_ins(int(ts)) @ E_TURNED @ O_FROM_S
        assert np.allclose(f.pose[:3, :3], want[:3, :3], atol=1e-9)
        assert np.allclose(f.pose[:3, 3], want[:3, 3], atol=1e-6, rtol=0)
        pan = f.panorama()
        assert np.array_equal(pan.row, oxford["i"]) and np.array_equal(pan.col, oxford["j"])
        assert np.all(pan.kept) and np.allclose(pan.range[oxford["i"], oxford["j"]], s, atol=1e-4)


def test_oxford_interpolation_hits_the_ins_rows_and_the_middle(oxford):
    """Scan times on an INS row give that row's pose; in between, the midpoint of position and yaw."""
    vdir = oxford["vdir"]
    north, east, down, yaw = ins_rows()
    mid = (INS_T[4] + INS_T[5]) // 2
    stamps = [INS_T[1], mid, INS_T[-1]]
    for ts in stamps:
        write_bin(vdir / f"{ts}.bin", np.array([[1.0, 2.0, 3.0]]), np.array([9.0]))
    (oxford["root"] / "velodyne_left.timestamps").write_text("".join(f"{ts} 1\n" for ts in stamps))
    seq = read_oxford_velodyne(vdir, oxford["root"] / "gps" / "ins.csv")  # identity extrinsics
    W = seq.poses @ np.linalg.inv(_identity_o_from_s())  # world_from_INS
    assert np.allclose(W[0, :3, 3], [east[1], north[1], -down[1]], atol=1e-6)
    assert np.allclose(W[2, :3, 3], [east[-1], north[-1], -down[-1]], atol=1e-6)
    assert np.allclose(W[1, :3, 3], [(east[4] + east[5]) / 2, (north[4] + north[5]) / 2, -(down[4] + down[5]) / 2],
                       atol=1e-6)
    y_mid = yaw[4] + 0.5 * wrap(yaw[5] - yaw[4])  # the rows straddle +-pi: the short way round
    assert abs(wrap(yaw[5] - yaw[4])) < 0.1 and np.sign(yaw[4]) != np.sign(yaw[5])
    want = ENU_FROM_NED @ rz(y_mid) @ ry(PITCH) @ rx(ROLL)
    assert np.allclose(W[1, :3, :3], want, atol=1e-9)
    assert np.allclose(W[0, :3, :3], ENU_FROM_NED @ rz(yaw[1]) @ ry(PITCH) @ rx(ROLL), atol=1e-9)


def _identity_o_from_s():
    """With ins_from_velodyne = identity the INS x axis is O's x: S = O turned about x, then up h."""
    return se3(np.diag([1.0, -1, -1]), (0, 0, -H_FIRE))


def test_oxford_forward_is_the_middle_column_and_tilted_extrinsics(oxford, tmp_path):
    vdir, spec = oxford["vdir"], oxford["spec"]
    W = spec.columns
    ts = int(SCANS[0])
    # in the INS frame (x forward, y right, z down): 20 m ahead of and 20 m left of the firing centre
    for E in (E_TURNED, xyzrpy(-0.60072, -0.34077, -0.26837, -0.0053948, -0.041998, -3.1337)):
        c_ins = E @ np.array([0, 0, -H_FIRE, 1.0])
        up = E[:3, :3] @ np.array([0, 0, -1.0])  # the spin axis (O's -z) in the INS frame
        fwd = np.array([1.0, 0, 0]) - up * up[0]  # vehicle forward in the sensor's horizontal plane
        fwd /= np.linalg.norm(fwd)
        left = np.cross(up, fwd)
        q = np.stack([c_ins[:3] + 20 * fwd, c_ins[:3] + 20 * left, c_ins[:3] - 20 * fwd])
        p_o = (np.linalg.inv(E) @ np.hstack([q, np.ones((3, 1))]).T).T[:, :3]
        write_bin(vdir / f"{ts}.bin", p_o, np.zeros(3))
        f = read_oxford_velodyne(vdir, extrinsics=E)[0]
        pan = f.panorama()
        row0 = list(spec.elevation_deg).index(0.0)
        assert list(pan.row) == [row0] * 3 and list(pan.col) == [W // 2, W // 4, 0]
        assert np.allclose(pan.range[row0, [W // 2, W // 4, 0]], 20.0, atol=1e-4)
        # the pose maps the points back to where the INS chain puts them, z along the spin axis
        WI = expected_world_from_ins(ts)
        got = (f.pose @ np.hstack([f.points.astype(float), np.ones((3, 1))]).T).T[:, :3]
        assert np.allclose(got, (WI @ np.hstack([q, np.ones((3, 1))]).T).T[:, :3], atol=1e-4)
        assert np.allclose(f.pose[:3, 2], WI[:3, :3] @ up, atol=1e-9)
        assert np.allclose(f.pose[:3, 3], (WI @ c_ins)[:3], atol=1e-6)
    # the SDK's extrinsics folder: inv(ins.txt) @ velodyne_left.txt
    ext = tmp_path / "extrinsics"
    ext.mkdir()
    (ext / "velodyne_left.txt").write_text("-0.60072 -0.34077 -0.26837 -0.0053948 -0.041998 -3.1337\n")
    (ext / "ins.txt").write_text("-1.7132 0.1181 1.1948 -0.0125 0.0400 0.0050\n")
    A, B = xyzrpy(-0.60072, -0.34077, -0.26837, -0.0053948, -0.041998, -3.1337), xyzrpy(-1.7132, 0.1181, 1.1948, -0.0125, 0.0400, 0.0050)
    s1 = read_oxford_velodyne(vdir, extrinsics=ext)
    s2 = read_oxford_velodyne(vdir, extrinsics=np.linalg.inv(B) @ A)
    assert np.allclose(s1.poses, s2.poses) and np.allclose(s1[0].points, s2[0].points)


def raw_png_bytes(ranges_m, inten, angles_cdeg, stamps):
    """An Oxford raw Velodyne .png: 32 intensity rows, 64 rows of uint16 range (2 mm), 2 rows of
    uint16 angle (0.01 deg), 8 rows of int64 time; one column a firing (little-endian bytes)."""
    from sim.io.atomic import png_bytes

    r = np.rint(ranges_m / 0.002).astype("<u2")
    blocks = [inten.astype(np.uint8),
              np.ascontiguousarray(r.T).view(np.uint8).T,
              np.ascontiguousarray(angles_cdeg.astype("<u2")[:, None]).view(np.uint8).T,
              np.ascontiguousarray(stamps.astype("<i8")[:, None]).view(np.uint8).T]
    return png_bytes(np.ascontiguousarray(np.vstack(blocks)))


def test_oxford_raw_png_scans(oxford):
    rng = np.random.default_rng(5)
    vdir, spec = oxford["vdir"], oxford["spec"]
    n = 90
    ang = 1000 + 20 * 7 * np.arange(n)  # 0.01 deg, multiples of 0.2 deg: exact columns
    rngs = rng.uniform(1.5, 80.0, (32, n))
    rngs[3, 5] = 0.0
    rngs[7, 9] = 0.8  # within 1 m: dropped, as the SDK does
    inten = rng.integers(0, 256, (32, n))
    ts = int(SCANS[2])
    (vdir / f"{ts}.bin").unlink()
    (vdir / f"{ts}.png").write_bytes(raw_png_bytes(rngs, inten, ang, ts + np.arange(n) * 46))
    f = read_oxford_velodyne(vdir, extrinsics=E_TURNED)[2]
    assert f.meta["format"] == "png" and len(f.points) == 32 * n - 2
    pan = f.panorama()
    q = np.rint(rngs / 0.002) * 0.002
    valid = q > 1.0
    # row k of the raw scan is the beam at the SDK's z-down elevation -el_k: simgen row k
    a = np.radians(ang / 100.0)
    az_s = np.degrees(np.arctan2(-np.cos(a), -np.sin(a)))  # O: x = sin(a) c, y = -cos(a) c; S: x = -x_O, y = y_O
    cols = expected_column(az_s, spec.columns)
    k, m = np.nonzero(valid)
    assert np.array_equal(pan.row, k) and np.array_equal(pan.col, cols[m])
    assert np.allclose(pan.range[k, cols[m]], q[k, m], atol=2e-4)
    assert np.allclose(pan.intensity[k, cols[m]], inten[k, m] / 255.0)


def test_oxford_import_as_dataset_and_cli(oxford, tmp_path, capsys):
    import sim.dataset
    from sim.cli import main

    seq = read_oxford_velodyne(oxford["vdir"], extrinsics=E_TURNED)
    out = import_real(seq, tmp_path / "ox", progress=False)
    ds = sim.dataset.open(out)
    assert ds.sequences == ["velodyne_left"] and len(ds) == len(SCANS)
    assert np.allclose(ds.poses(sensor="lidar"), seq.poses)
    f = seq[1]
    assert np.allclose(ds[1]["lidar"].range[oxford["i"], oxford["j"]], f.panorama().range[oxford["i"], oxford["j"]])
    ext = tmp_path / "e.txt"
    ext.write_text("-0.60 -0.34 -0.27 0 0 3.141592653589793\n")
    rc = main(["dataset", "import-real", "--oxford", str(oxford["vdir"]), "--extrinsics", str(ext), "--columns", "1024",
               "--out", str(tmp_path / "cli"), "--quiet"])
    assert rc == 0 and "5 frames of hdl-32e 32x1024" in capsys.readouterr().out
    ds2 = sim.dataset.open(tmp_path / "cli")
    assert np.allclose(ds2.poses(sensor="lidar"), seq.poses, atol=1e-6)


def test_cli_kitti_split(kitti_loop, tmp_path, capsys):
    import sim.dataset
    from sim.cli import main

    rc = main(["dataset", "import-real", "--kitti", str(kitti_loop["root"]), "--columns", "512",
               "--split-revisit", "30", "--revisit-m", "5", "--out", str(tmp_path / "k"), "--quiet"])
    assert rc == 0, capsys.readouterr().err
    text = capsys.readouterr().out
    sp = revisit_split(read_kitti_sequence(kitti_loop["root"]))
    assert f"gallery {len(sp.gallery)}, query {len(sp.query)}" in text
    ds = sim.dataset.open(tmp_path / "k")
    assert ds.sequences == ["gallery", "query"] and len(ds.sequence("query")) == len(sp.query)
    for argv, needle in [(["--kitti", str(kitti_loop["root"]), "--revisit-m", "5"], "--revisit-m goes with --split-revisit"),
                         (["--kitti", str(kitti_loop["root"]), "--ins", "x.csv"], "--ins goes with --oxford"),
                         (["--kitti", str(kitti_loop["root"]), "--split-revisit", "500"], "no revisit"),
                         (["--oxford", str(tmp_path / "nowhere")], "not a folder")]:
        assert main(["dataset", "import-real", *argv, "--out", str(tmp_path / "bad"), "--quiet"]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and err.startswith("simgen: error: ") and needle in err, err


def test_oxford_bad_inputs(oxford, tmp_path):
    vdir, root = oxford["vdir"], oxford["root"]
    ins = root / "gps" / "ins.csv"
    # a truncated cloud: one line naming the file and the layout
    ts = int(SCANS[1])
    (vdir / f"{ts}.bin").write_bytes((vdir / f"{ts}.bin").read_bytes()[:-6])
    seq = read_oxford_velodyne(vdir)
    with pytest.raises(ConfigError, match=rf"{ts}.bin: .* bytes is not a whole number of points \(expected float32 4 x N"):
        seq[1]
    # a raw scan of the wrong shape
    (vdir / f"{ts}.bin").unlink()
    from sim.io.atomic import png_bytes
    (vdir / f"{ts}.png").write_bytes(png_bytes(np.zeros((40, 10), np.uint8)))
    with pytest.raises(ConfigError, match=rf"{ts}.png: expected an 8-bit greyscale 106 x N raw Velodyne scan"):
        read_oxford_velodyne(vdir)[1]
    (vdir / f"{ts}.png").unlink()
    # a listed scan without a file, and one outside the INS span: reported and skipped
    with pytest.warns(UserWarning, match=r"1 of 5 scans listed in velodyne_left.timestamps have no"):
        seq = read_oxford_velodyne(vdir)
    assert len(seq) == 4 and [f.name for f in seq] == [str(t) for t in SCANS if t != ts]
    late = int(INS_T[-1]) + 10
    write_bin(vdir / f"{late}.bin", np.ones((1, 3)), np.zeros(1))
    (root / "velodyne_left.timestamps").write_text("".join(f"{t} 1\n" for t in [*SCANS, late] if t != ts))
    with pytest.warns(UserWarning, match=r"1 scans lie outside the INS time span"):
        seq = read_oxford_velodyne(vdir)
    assert len(seq) == 4 and len(seq.poses) == 4
    # timestamps: missing, unparsable
    (root / "velodyne_left.timestamps").write_text(f"{SCANS[0]} 1\nsoon 1\n")
    with pytest.raises(ConfigError, match=r"velodyne_left.timestamps: line 2: expected '<timestamp_us> <chunk>'"):
        read_oxford_velodyne(vdir)
    (root / "velodyne_left.timestamps").unlink()
    with pytest.raises(ConfigError, match=r"no timestamps file \(expected .*velodyne_left.timestamps\)"):
        read_oxford_velodyne(vdir)
    (root / "velodyne_left.timestamps").write_text(f"{SCANS[0]} 1\n")
    # ins.csv: a bad number, missing columns, time going back, missing file
    lines = write_ins(ins)
    bad = lines[:3] + [lines[3].rsplit(",", 1)[0] + ",north-ish"] + lines[4:]
    write_ins(ins, bad)
    with pytest.raises(ConfigError, match=r"ins.csv: row 4: column 'yaw': expected a finite number, got 'north-ish'"):
        read_oxford_velodyne(vdir)
    write_ins(ins, [lines[0].replace("northing", "north")] + lines[1:])
    with pytest.raises(ConfigError, match=r"ins.csv: header: expected the INS columns .*; missing northing"):
        read_oxford_ins(ins)
    write_ins(ins, [lines[0], lines[2], lines[1]] + lines[3:])
    with pytest.raises(ConfigError, match=r"ins.csv: row 3: timestamp .* does not increase"):
        read_oxford_ins(ins)
    zone = OXFORD_INS_COLUMNS.index("utm_zone")
    crossed = lines[:5] + [",".join(c if i != zone else "31U" for i, c in enumerate(r.split(","))) for r in lines[5:]]
    write_ins(ins, crossed)
    with pytest.raises(ConfigError, match=r"ins.csv: row 6: column 'utm_zone': '31U' after '30U'"):
        read_oxford_ins(ins)
    write_ins(ins)
    with pytest.raises(ConfigError, match=r"gone.csv: file not found"):
        read_oxford_velodyne(vdir, tmp_path / "gone.csv")
    with pytest.raises(ConfigError, match=r"extrinsics.*expected a rigid 4x4"):
        read_oxford_velodyne(vdir, extrinsics=np.ones((3, 3)))
    (tmp_path / "ext.txt").write_text("1 2 3\n")
    with pytest.raises(ConfigError, match=r"ext.txt: line 1: expected 6 numbers"):
        read_oxford_velodyne(vdir, extrinsics=tmp_path / "ext.txt")
