"""HDL-32E firing-time offsets within a column in motion distortion (issue 18 B8): laser n fires
n x 1.152 us into its cycle (Velodyne HDL-32E manual, 46.080 us cycle = 32 x 1.152 + 9.216 us)."""
import numpy as np
import pytest

from sim.capture.motion import cast_with_motion, row_firing_offsets, sweep_column_times, sweep_pixel_times
from sim.sensors import lidar_preset

# the ROS velodyne driver's 32db.yaml, laser-id order (independent copy of the table)
LASER_ORDER_DEG = [-30.67, -9.33, -29.33, -8.0, -28.0, -6.67, -26.67, -5.33, -25.33, -4.0, -24.0, -2.67, -22.67,
                   -1.33, -21.33, 0.0, -20.0, 1.33, -18.67, 2.67, -17.33, 4.0, -16.0, 5.33, -14.67, 6.67, -13.33,
                   8.0, -12.0, 9.33, -10.67, 10.67]


def test_hdl32e_row_offsets_follow_the_manual():
    spec = lidar_preset("hdl-32e")
    off = row_firing_offsets(spec)
    for i, el in enumerate(spec.elevation_deg):
        assert off[i] == pytest.approx(LASER_ORDER_DEG.index(round(el, 2)) * 1.152e-6, abs=1e-15)
    assert off.max() == pytest.approx(31 * 1.152e-6) and off[-1] == 0.0  # laser 0 = -30.67 deg, the lowest row
    assert 32 * 1.152e-6 + 9.216e-6 == pytest.approx(46.080e-6)
    assert not row_firing_offsets(lidar_preset("os1-64")).any()  # Ouster: a column's beams fire at once
    t = sweep_pixel_times(spec, 1.0)
    assert np.allclose(t, sweep_column_times(spec, 1.0)[None, :] + off[:, None])


@pytest.mark.needs_embree
def test_motion_distortion_uses_each_lasers_firing_time():
    from sim.backends import get_raycaster
    from sim.procedural.primitives import box_between
    from sim.scene import Instance, MeshData, Part, Prefab, Scene

    sc = Scene("wall")
    w = box_between((24.5, -60, -5), (25.5, 60, 8))
    sc.add_prefab(Prefab("wall", [Part("m", MeshData(w.vertices, w.faces))], layer="wall"))
    sc.add_instance(Instance("wall", np.eye(4)))
    spec = lidar_preset("hdl-32e", columns=1024)
    caster = get_raycaster(sc, "embree")
    v = 300.0  # m/s along +x: 35.7 us of laser offsets move the sensor by up to 10.7 mm

    def pose_at(t):
        T = np.tile(np.eye(4), (len(np.atleast_1d(t)), 1, 1))
        T[:, 0, 3] = v * np.atleast_1d(t)
        return T

    groups = 8
    scan = cast_with_motion(caster, spec, pose_at, 0.0, groups=groups, seed=0, row_groups=None)  # exact
    # analytic: pixel (i, j) cast from x = v * (group mid time + laser offset) towards the x = 24.5 face
    tcol = sweep_column_times(spec, 0.0)
    edges = np.linspace(0, 1024, groups + 1).round().astype(int)
    g = np.searchsorted(edges, spec.encoder_columns(), side="right") - 1
    tmid = np.array([0.5 * (tcol[a] + tcol[b - 1]) for a, b in zip(edges[:-1], edges[1:])])
    t = tmid[g] + row_firing_offsets(spec)[:, None]
    _, d = spec.ray_pattern()
    ahead = d[..., 0] > 0.5
    ref = (24.5 - v * t) / np.where(ahead, d[..., 0], 1)
    z = ref * d[..., 2]
    ahead &= (z > -4.5) & (z < 7.5)  # rays that meet the wall's face (not over or under it)
    got = scan.range[0]
    assert ahead.sum() > 5000 and (got[ahead] > 0).all()
    assert np.abs(got[ahead] - ref[ahead]).max() < 2e-4
    # without the offsets (all beams at the column time) the top rows would be off by up to ~1 cm
    ref0 = (24.5 - v * tmid[g]) / np.where(ahead, d[..., 0], 1)
    assert np.abs(got[ahead] - ref0[ahead]).max() > 5e-3
    # the default, 4 sets of 8 lasers: within half a set's spread (4.6 us x 300 m/s = 1.4 mm)
    four = cast_with_motion(caster, spec, pose_at, 0.0, groups=groups, seed=0)
    err4 = np.abs(four.range[0][ahead] - ref[ahead]).max()
    assert 1e-4 < err4 < 4 * 1.152e-6 * v / 0.5 + 2e-4
    # row_groups=1 casts all rows from one pose (the mean offset): the old model up to that shift
    one = cast_with_motion(caster, spec, pose_at, 0.0, groups=groups, seed=0, row_groups=1)
    tm = tmid[g] + row_firing_offsets(spec).mean()
    assert np.abs(one.range[0][ahead] - ((24.5 - v * tm) / np.where(ahead, d[..., 0], 1))[ahead]).max() < 2e-4
