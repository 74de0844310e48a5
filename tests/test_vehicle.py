"""The driven vehicle: route following, speed profile, capture spacing, rigs, motion distortion.

Independent checks: shapely distances to the route polyline, finite-difference kinematics, path
lengths summed from the dense trajectory, and single-pose casts for each distorted column group.
"""
import numpy as np
import pytest
from shapely.geometry import LineString, Point

from sim.capture.vehicle import (CaptureSchedule, Route, VehicleParams, ackermann_angles, capture_times,
                                 cast_with_motion, column_group_spec, drive, load_route, sweep_column_times)
from sim.errors import ConfigError

RECT = np.array([[0, 0, 0], [100, 0, 0], [100, 60, 0], [0, 60, 0]], float)


@pytest.fixture(scope="module")
def traj():
    return drive(Route(RECT, closed=True), VehicleParams())


def test_vehicle_stays_on_route(traj):
    P = VehicleParams()
    line = LineString(np.vstack([RECT, RECT[:1]])[:, :2])
    xy = np.stack([traj.x, traj.y], -1)
    d_raw = np.array([line.distance(Point(p)) for p in xy[::5]])
    fillet = traj.route  # the corner-rounded route actually followed
    fl = LineString(np.vstack([fillet.points, fillet.points[:1]])[:, :2])
    d_fol = np.array([fl.distance(Point(p)) for p in xy[::5]])
    assert d_fol.max() < 0.3, d_fol.max()
    # corners are rounded with a 6 m radius: at most r (sqrt 2 - 1) from the polygon corner
    assert d_raw.max() < P.corner_radius_m * (np.sqrt(2) - 1) + 0.3
    # a full lap, back at the start
    assert traj.dist[-1] == pytest.approx(fillet.length, rel=1e-9)
    assert np.hypot(traj.x[-1] - traj.x[0], traj.y[-1] - traj.y[0]) < 0.5


def test_lane_offset():
    tr = drive(Route(RECT, closed=True), VehicleParams(lane_offset_m=-1.5))
    line = LineString(np.vstack([RECT, RECT[:1]])[:, :2])
    straight = (tr.x > 15) & (tr.x < 85) & (tr.y < 30)  # the bottom edge, driven +x: right = -y
    d = np.array([line.distance(Point(x, y)) for x, y in zip(tr.x[straight], tr.y[straight])])
    assert np.allclose(d, 1.5, atol=0.05)
    assert np.all(tr.y[straight] < 0)
    assert np.median(tr.lateral) == pytest.approx(-1.5, abs=0.05)


def test_speed_profile_slows_in_turns(traj):
    P = traj.params
    kappa = np.tan(traj.steer) / P.wheelbase_m
    lat = traj.v ** 2 * np.abs(kappa)
    assert lat.max() <= P.max_lat_accel_mps2 * 1.02
    assert traj.v.max() == pytest.approx(P.max_speed_mps, rel=0.01)  # reached on the straights
    in_turn = np.abs(kappa) > 0.8 / P.corner_radius_m
    assert in_turn.any() and traj.v[in_turn].max() < 0.5 * P.max_speed_mps
    a = np.diff(traj.v) / np.diff(traj.t)
    assert a.max() <= P.max_accel_mps2 + 1e-6 and a.min() >= -P.max_decel_mps2 - 1e-6


def test_kinematic_bicycle_model(traj):
    """Finite differences of the recorded states obey x' = v cos(yaw), yaw' = v tan(delta) / L."""
    dt = np.diff(traj.t)
    vm = 0.5 * (traj.v[1:] + traj.v[:-1])
    yawrate = np.diff(np.unwrap(traj.yaw)) / dt
    assert np.allclose(yawrate, vm * np.tan(traj.steer[:-1]) / traj.params.wheelbase_m, atol=1e-6)
    step = np.hypot(np.diff(traj.x), np.diff(traj.y))
    assert np.allclose(step, vm * dt, rtol=1e-3, atol=1e-6)  # chord of an arc ~ its length
    assert np.abs(traj.steer).max() <= np.radians(traj.params.max_steer_deg) + 1e-12
    left, right = ackermann_angles(np.array([0.3, -0.3]), 2.7, 1.6)
    R = 2.7 / np.tan(0.3)
    assert np.tan(left[0]) == pytest.approx(2.7 / (R - 0.8)) and np.tan(right[0]) == pytest.approx(2.7 / (R + 0.8))
    assert abs(left[0]) > 0.3 > abs(right[0])  # the inner wheel steers more


def test_capture_at_constant_time_interval(traj):
    times = capture_times(traj, CaptureSchedule("time", 0.5))
    assert np.allclose(np.diff(times), 0.5, atol=1e-12)
    assert len(times) == int(np.floor(traj.duration / 0.5 + 1e-9)) + 1
    P = traj.poses(times)
    gap = np.linalg.norm(np.diff(P[:, :2, 3], axis=0), axis=1)
    # the distance between frames is what the car travelled in 0.5 s: more frames per metre when slow
    dense = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(traj.x), np.diff(traj.y)))])
    travelled = np.diff(np.interp(times, traj.t, dense))
    assert np.allclose(gap, travelled, rtol=0.01, atol=1e-3)
    assert gap.max() / gap.min() > 2.0


def test_capture_at_constant_distance(traj):
    times = capture_times(traj, CaptureSchedule("distance", 2.0, offset=1.0), max_frames=100)
    assert len(times) == 100
    dense = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(traj.x), np.diff(traj.y)))])
    s = np.interp(times, traj.t, dense)
    assert s[0] == pytest.approx(1.0, abs=2e-3)
    assert np.allclose(np.diff(s), 2.0, atol=2e-3)
    chord = np.linalg.norm(np.diff(traj.poses(times)[:, :2, 3], axis=0), axis=1)
    assert np.all(chord <= 2.0 + 2e-3) and np.all(chord > 1.9)


def test_route_files(tmp_path):
    (tmp_path / "r.csv").write_text("x,y,z\n0,0,0\n10,0,0\n10,10,0\n0,10,0\n0,0.5,0\n")
    r = load_route(tmp_path / "r.csv")
    assert r.closed and r.length == pytest.approx(40.0, abs=0.6)
    (tmp_path / "n.csv").write_text("0,0\n5,0\n5,5\n")
    assert not load_route(tmp_path / "n.csv").closed
    (tmp_path / "r.yaml").write_text("points: [[0, 0, 0], [20, 0, 1]]\nclosed: false\n")
    ry = load_route(tmp_path / "r.yaml")
    assert ry.length == pytest.approx(20.0) and ry.position(10.0)[2] == pytest.approx(0.5)
    # KITTI camera-axes poses: camera z forward -> world x
    lines = [f"1 0 0 {-0.0} 0 1 0 0 0 0 1 {float(z)}" for z in range(0, 30, 5)]
    (tmp_path / "poses.txt").write_text("\n".join(lines) + "\n")
    rk = load_route(tmp_path / "poses.txt")
    assert np.allclose(rk.points[:, 0], np.arange(0, 30, 5)) and np.allclose(rk.points[:, 1:], 0)
    with pytest.raises(ConfigError, match="r.bad.csv.*row 2"):
        (tmp_path / "r.bad.csv").write_text("x,y\n0,0\n1,nope\n")
        load_route(tmp_path / "r.bad.csv")
    with pytest.raises(ConfigError, match="neither a route of the scene"):
        load_route("nope")


def test_rig_yaml_and_sensor_poses(tmp_path):
    from sim.capture.rig import load_rig
    from sim.transforms import pose_matrix

    (tmp_path / "rig.yaml").write_text(
        "name: car\nvehicle: {max_speed_mps: 8}\nsensors:\n"
        "  - {name: top, preset: os1-64, options: {columns: 512}, xyz: [0.2, 0, 1.9], rpy_deg: [0, 0, 90]}\n"
        "  - {name: front, preset: rgb-320x240, xyz: [1.5, 0, 1.4], rpy_deg: [0, 10, 0], outputs: [rgb, semantic]}\n"
        "  - name: line\n    spec: {elevation_deg: [0], columns: 360, min_range: 0.1, max_range: 20}\n")
    rig = load_rig(tmp_path / "rig.yaml")
    assert [s.kind for s in rig.sensors] == ["lidar", "camera", "lidar"]
    assert rig["top"].spec.columns == 512 and rig["front"].spec.width == 320
    W = pose_matrix((10, 5, 0), (0, 0, 30))
    poses = rig.sensor_poses(W)
    assert np.allclose(poses["top"], W @ pose_matrix((0.2, 0, 1.9), (0, 0, 90)))
    assert poses["top"][2, 3] == pytest.approx(1.9)
    assert rig.vehicle == {"max_speed_mps": 8}
    (tmp_path / "bad.yaml").write_text("sensors:\n  - {name: a, preset: os9}\n")
    with pytest.raises(ConfigError, match="bad.yaml: sensors.a.type: "):
        load_rig(tmp_path / "bad.yaml")
    (tmp_path / "dup.yaml").write_text("sensors:\n  - {name: a, preset: os1-64}\n  - {name: a, preset: os1-64}\n")
    with pytest.raises(ConfigError, match="unique"):
        load_rig(tmp_path / "dup.yaml")
    (tmp_path / "bx.yaml").write_text("sensors:\n  - {name: a, preset: os1-64, xyz: [1, 2]}\n")
    with pytest.raises(ConfigError, match="sensors.a.xyz"):
        load_rig(tmp_path / "bx.yaml")


def test_motion_distortion_casts_each_group_from_its_own_pose():
    from sim.backends import get_raycaster
    from sim.procedural.primitives import box_mesh
    from sim.scene import Instance, Part, Prefab, Scene
    from sim.sensors import lidar_preset

    sc = Scene("walls")
    sc.add_prefab(Prefab("ground", [Part("m", box_mesh((200, 200, 0.2), (0, 0, -0.1)))], layer="ground"))
    sc.add_prefab(Prefab("wall", [Part("m", box_mesh((1, 60, 6), (0, 0, 3)))], layer="wall"))
    sc.add_instance(Instance("ground"))
    for x in (-25.0, 25.0):
        sc.add_instance(Instance("wall", np.array([[1, 0, 0, x], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])))
    spec = lidar_preset("os1-64", columns=512)
    caster = get_raycaster(sc, "embree")
    v = 20.0  # m/s along +x: 2 m during one 0.1 s sweep

    def pose_at(t):
        T = np.tile(np.eye(4), (len(np.atleast_1d(t)), 1, 1))
        T[:, 0, 3] = v * np.atleast_1d(t)
        T[:, 2, 3] = 1.8
        return T

    tcol = sweep_column_times(spec, 0.0)
    assert tcol[-1] == pytest.approx(0.1 * 511 / 512) and np.allclose(np.diff(tcol), 0.1 / 512)
    scan = cast_with_motion(caster, spec, pose_at, 0.0, groups=16, seed=0)
    edges = np.linspace(0, 512, 17).round().astype(int)
    enc = spec.encoder_columns()  # destaggered panorama: pixel -> firing (encoder) column
    assert spec.column_shift is not None and not np.array_equal(enc, np.broadcast_to(np.arange(512), enc.shape))
    for g, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
        tm = 0.5 * (tcol[a] + tcol[b - 1])
        ref = caster.cast(spec, pose_at(tm), seed=0)  # the whole sweep from the group's pose
        m = (enc >= a) & (enc < b)
        assert m.sum() == 64 * (b - a)
        assert np.allclose(scan.range[0][m], ref.range[0][m], atol=1e-5)
        assert np.array_equal(scan.label[0][m], ref.label[0][m])
        assert np.allclose(scan.points[0][m], ref.points[0][m], atol=1e-4)
    static = caster.cast(spec, pose_at(0.0), seed=0)
    assert np.allclose(scan.poses[0], static.poses[0])
    # the distortion is real: the wall ahead (+x) is hit 2 m * (fraction of sweep) closer
    assert np.abs(scan.range[0] - static.range[0]).max() > 0.5
    frozen = cast_with_motion(caster, spec, lambda t: pose_at(np.zeros_like(np.atleast_1d(t))), 0.0, groups=16)
    assert np.allclose(frozen.range, static.range, atol=1e-5)
    sub = column_group_spec(spec, 100, 140)
    o1, d1 = sub.ray_pattern()
    o0, d0 = spec.ray_pattern()
    cols = (np.arange(100, 140)[None, :] + np.asarray(spec.column_shift)[:, None]) % 512
    r = np.arange(64)[:, None]
    assert np.allclose(d1, d0[r, cols]) and np.allclose(o1, o0[r, cols])


def test_a_long_drive_grows_its_record_and_shows_progress_with_the_same_states(monkeypatch, capsys):
    """The step record starts small and grows (a preallocation of ~20x the expected steps made a
    100,000-lap request fail inside NumPy); a long drive shows a bar of the metres driven. Neither
    changes a state."""
    import sim.capture.vehicle as V

    route = Route(RECT, closed=True)
    ref = drive(route, VehicleParams(), laps=1.5)
    monkeypatch.setattr(V, "REC_CHUNK", 100)  # grown many times
    monkeypatch.setattr(V, "PROGRESS_MIN_STEPS", 10)
    got = drive(route, VehicleParams(), laps=1.5, progress=True)
    assert len(ref.t) > 1000 and "driving" in capsys.readouterr().err
    for k in ("t", "x", "y", "z", "yaw", "pitch", "v", "steer", "s_route", "lateral", "dist"):
        np.testing.assert_array_equal(getattr(got, k), getattr(ref, k))
    drive(route, VehicleParams(), laps=1.5)  # no bar unless asked for
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("closed", [True, False])
def test_scalar_route_lookups_and_the_fast_linspace_equal_numpy_bit_for_bit(closed):
    """The vehicle model's per-step helpers (Route.position1 / grade1, vehicle._linspace41, the
    periodic interpolation tables) give exactly NumPy's values: the drive's states do not move."""
    import sim.capture.vehicle as V

    rng = np.random.default_rng(3)
    pts = np.c_[rng.uniform(0, 80, (12, 2)), rng.uniform(0, 3, 12)]
    r = Route(pts, closed=closed)
    L = r.length
    s = np.concatenate([rng.uniform(-2 * L, 3 * L, 4000), r._s, r._s + 1e-12, [0.0, -0.0, L, -L, 1e-300, -1e-17]])
    want_p, want_g = r.position(s), r.grade(s)
    for k, v in enumerate(s):
        assert r.position1(v) == tuple(want_p[k]) and r.grade1(v) == want_g[k], v
    for lo, hi in rng.uniform(-1e3, 1e3, (2000, 2)).tolist() + [(5.0, 5.0), (0.1, 0.1 + 1e-15), (-0.0, 0.0)]:
        np.testing.assert_array_equal(V._linspace41(lo, hi), np.linspace(lo, hi, 41))
    xp = np.sort(rng.uniform(0, L, 50))
    fp = rng.uniform(0, 10, 50)
    x = rng.uniform(-L, 2 * L, 500)
    xs = xp % L
    order = np.argsort(xs)
    XP = np.concatenate((xs[order][-1:] - L, xs[order], xs[order][:1] + L))
    FP = np.concatenate((fp[order][-1:], fp[order], fp[order][:1]))
    np.testing.assert_array_equal(np.interp(np.mod(x, L) % L, XP, FP), np.interp(np.mod(x, L), xp, fp, period=L))


@pytest.mark.parametrize("closed", [True, False])
def test_projection_of_point_runs_equals_every_segment_bit_for_bit_and_shapely(closed):
    """Route.project measures runs of points against candidate segments only: the same arc
    lengths and offsets, to the bit, as project_all (every segment), for routes of random shape,
    trajectory-like runs, scattered points, points on vertices and exact ties (integer grids: a
    point equidistant from two segments gets the first, as argmin over all does); and shapely's
    distance to the polyline as the independent reference of |offset|."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    @settings(max_examples=60, deadline=None)
    @given(st.integers(0, 2**32 - 1), st.integers(2, 60), st.booleans())
    def check(seed, n, grid):
        g = np.random.default_rng(seed)
        if grid:  # integer vertices and points: many exact ties
            pts = g.integers(-6, 7, (n, 2)).astype(float)
        else:
            pts = np.cumsum(g.normal(0, 5, (n, 2)), axis=0)
        if np.linalg.norm(np.diff(pts, axis=0), axis=1).max(initial=0) < 1e-6:
            return
        try:
            r = Route(pts, closed=closed)
        except ConfigError:
            return
        walk = np.cumsum(g.normal(0, 0.4, (300, 2)), axis=0) + pts[0]
        scat = g.uniform(pts.min(0) - 10, pts.max(0) + 10, (200, 2))
        on = r.points[:, :2]
        Q = np.concatenate([walk, scat, on, np.round(scat)])
        a, b = r.project(Q), r.project_all(Q)
        assert a[0].tobytes() == b[0].tobytes() and a[1].tobytes() == b[1].tobytes()
        line = LineString(np.vstack([r.points[:, :2], r.points[:1, :2]]) if closed else r.points[:, :2])
        ref = np.array([line.distance(Point(p)) for p in Q[::7]])
        assert np.allclose(np.abs(a[1][::7]), ref, atol=1e-9)

    check()
    town_like = Route(np.c_[np.linspace(0, 300, 744), 20 * np.sin(np.linspace(0, 9, 744))], closed=closed)
    Q = np.cumsum(np.random.default_rng(1).normal(0, 0.3, (1600, 2)), axis=0)
    a, b = town_like.project(Q), town_like.project_all(Q)
    assert a[0].tobytes() == b[0].tobytes() and a[1].tobytes() == b[1].tobytes()


def test_a_point_past_a_corner_on_a_segments_line_gets_its_side_of_the_next_segment():
    """Exactly on the line of its closest segment, past that segment's end (the closest route
    point is the corner): its offset is the distance to the corner with the side of the segment
    after the corner (it used to be 0: the cross product with its own segment is 0)."""
    r = Route(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]), closed=False)
    for f in (r.project, r.project_all):
        s, d = f(np.array([[12.0, 0.0], [8.0, 0.0], [10.0, 12.0], [5.0, 1.0]]))
        assert s.tolist() == [10.0, 8.0, 20.0, 5.0]
        assert d.tolist() == [-2.0, 0.0, 2.0, 1.0]  # right of the segment after the corner; on; past the end: left


def test_drive_budget_counts_each_traversals_own_top_speed(monkeypatch):
    """check_drive's lower estimate drives each traversal at its own top speed (the vehicle's
    times the traversal's speed scale, as generate-placerec drives it): steps and time-mode frames
    scale with 1 / speed_scale, distance-mode frames do not."""
    import sim.budget as B
    from sim.generation.drive import STEP_BYTES, check_drive

    got = {}
    monkeypatch.setattr(B, "check_memory", lambda nbytes, *a, **k: got.__setitem__("bytes", nbytes))
    monkeypatch.setattr(B, "check_plan", lambda n, *a, **k: got.__setitem__("frames", n))
    r = Route(np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 100.0], [0.0, 100.0]]), closed=True)  # 400 m
    p = VehicleParams(max_speed_mps=10.0, dt_s=0.05)
    dist = CaptureSchedule(mode="distance", interval=2.0)
    check_drive(r, p, dist, None, 1.0, [1.0, 2.0])
    assert got["frames"] == 2 * 201
    assert got["bytes"] == pytest.approx((40.0 + 20.0) / 0.05 * STEP_BYTES)
    check_drive(r, p, dist, None, 1.0, [1.0, 1.0])  # both at the vehicle's own speed
    assert got["bytes"] == pytest.approx(2 * 40.0 / 0.05 * STEP_BYTES)
    check_drive(r, p, CaptureSchedule(mode="time", interval=1.0), None, 1.0, [1.0, 2.0])
    assert got["frames"] == 41 + 21
