"""``lidar_noise``'s scan hook (rain/dust returns, lost beams, intensity gain) on synthetic scans:
each output pixel checked against the sensor geometry (a particle return lies on its beam, its
normal faces the sensor), the input scan is never written (the hook shares the cast's arrays when
it has nothing to add), and the draws are a function of the generator alone."""
from __future__ import annotations

import numpy as np
import pytest

import sim
from sim.randomize.randomizers.lidar import LidarNoise
from sim.scan import ScanBatch
from sim.transforms import pose_from_xyzyaw

ARRAYS = ("range", "points", "normal", "intensity", "label", "instance", "hit")


def _scan(spec, n: int, seed: int) -> ScanBatch:
    g = np.random.default_rng(seed)
    H, W = spec.shape
    hit = g.random((n, H, W)) < 0.7
    rng = np.where(hit, g.uniform(0.5, 60.0, (n, H, W)), 0).astype(np.float32)
    poses = np.stack([pose_from_xyzyaw(*g.uniform(-5, 5, 2), 1.8, g.uniform(0, 360)) for _ in range(n)])
    return ScanBatch(spec=spec, poses=poses, range=rng, points=g.normal(size=(n, H, W, 3)).astype(np.float32),
                     normal=g.normal(size=(n, H, W, 3)).astype(np.float32),
                     intensity=np.where(hit, g.random((n, H, W)), 0).astype(np.float32),
                     label=np.where(hit, g.integers(1, 9, (n, H, W)), 0).astype(np.uint16),
                     instance=np.where(hit, g.integers(1, 99, (n, H, W)), 0).astype(np.uint32), hit=hit, seed=0)


@pytest.mark.parametrize("frac,lost", [(0.0, 0), (0.0, 2), (0.02, 0), (0.02, 1)])
def test_scan_hook_against_the_beam_geometry(frac, lost):
    spec = sim.lidar_preset("os1-64", columns=512)
    H, W = spec.shape
    sb = _scan(spec, 2, 3)
    before = {a: getattr(sb, a).copy() for a in ARRAYS}
    vals = {"intensity_gain": 1.3, "particle_fraction": frac, "lost_beams": lost, "particle_max_range_m": 8.0}
    v = dict(vals)
    out = LidarNoise.scan(LidarNoise.__new__(LidarNoise), sb, v, np.random.default_rng(11), {})
    for a in ARRAYS:  # the input is never written
        assert np.array_equal(getattr(sb, a), before[a]), a
    again = LidarNoise.scan(LidarNoise.__new__(LidarNoise), sb, dict(vals), np.random.default_rng(11), {})
    for a in ARRAYS:  # the same generator gives the same scan
        assert getattr(again, a).tobytes() == getattr(out, a).tobytes(), a
    o, d = spec.ray_pattern()  # sensor-frame beam origins / unit directions (H, W, 3)
    n0 = spec.beam_origin_offset_m
    lost_rows = np.zeros(H, bool)
    lost_rows[v.get("lost_rows", [])] = True
    assert vals_rows(out, sb, lost) == v.get("lost_rows", [])  # recorded = the rows left without returns
    for i in range(2):
        live = ~lost_rows[:, None] & np.ones((H, W), bool)
        moved = live & (out.range[i] != sb.range[i])  # particle returns (a new, nearer range)
        assert (moved.sum() > 0) == (frac > 0)
        # a particle return: on its beam, in [min_range, particle_max_range_m], facing the sensor
        r = out.range[i][moved].astype(float)
        assert np.all((r >= spec.min_range) & (r <= 8.0))
        assert np.all(~sb.hit[i][moved] | (r < sb.range[i][moved]))
        np.testing.assert_allclose(out.points[i][moved], o[moved] + (r - n0)[:, None] * d[moved], atol=1e-5)
        R = sb.poses[i][:3, :3]
        np.testing.assert_allclose(out.normal[i][moved], -(d[moved] @ R.T), atol=1e-6)
        assert np.all(out.hit[i][moved]) and not out.label[i][moved].any() and not out.instance[i][moved].any()
        assert np.all((out.intensity[i][moved] >= 0) & (out.intensity[i][moved] <= 0.08))
        # every other live pixel keeps the cast's values, the intensity scaled by the gain (clipped)
        keep = live & ~moved
        for a in ("points", "normal", "label", "instance", "hit"):
            assert np.array_equal(getattr(out, a)[i][keep], getattr(sb, a)[i][keep]), a
        want = np.where(sb.hit[i], np.clip(sb.intensity[i].astype(float) * 1.3, 0, 1), 0)[keep]
        np.testing.assert_allclose(out.intensity[i][keep], want, rtol=1e-6, atol=1e-7)
        # a lost beam: its whole row reads as no return
        for a in ARRAYS:
            assert not getattr(out, a)[i][lost_rows].any(), a


def vals_rows(out, sb, lost: int) -> list[int]:
    """The rows the hook zeroed (whole rows with no return left although the input had some)."""
    rows = [h for h in range(sb.range.shape[1]) if sb.hit[:, h].any() and not out.hit[:, h].any()]
    assert len(rows) == lost
    return rows
