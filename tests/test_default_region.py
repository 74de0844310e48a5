"""The default capture region is the scene's walkable interior where the scene declares one
(issue 18 A1): random office frames are taken indoors, inside the facade walls."""
import numpy as np


def test_office_default_region_is_indoors():
    from sim.generate import default_rules
    from sim.registry import load_scene

    office = load_scene("office", 0)
    wm = office.world_mesh()
    lo, hi = wm.vertices.min(0), wm.vertices.max(0)
    r = default_rules(office).to_json()["region"]
    # inside the building (24 x 15 m half extents, 0.3 m facade), well inside the scene's bounds (garden)
    assert -24.0 < r["x"][0] and r["x"][1] < 24.0 and -15.0 < r["y"][0] and r["y"][1] < 15.0
    assert lo[0] < -24.5 and hi[0] > 24.5  # the scene reaches beyond the building: the old default was outdoors
    town = load_scene("town", 0)
    rt = default_rules(town).to_json()["region"]  # scenes without a declared region: their xy bounds
    tw = town.world_mesh().vertices
    assert rt["x"][0] >= tw[:, 0].min() and rt["x"][1] <= tw[:, 0].max()


def test_random_office_frames_are_indoors(tmp_path):
    import sim.dataset
    from sim.generate import generate

    rig = {"name": "t", "sensors": [{"name": "lidar", "type": "lidar", "preset": "cold-2d", "noise": False}]}
    out = generate("office", "random", rig, frames=3, out=tmp_path / "ds", seed=1, progress=False)
    P = sim.dataset.open(out).poses(sensor="lidar")
    assert len(P) == 3
    assert np.all(np.abs(P[:, 0, 3]) < 24.0 - 0.3) and np.all(np.abs(P[:, 1, 3]) < 15.0 - 0.3)
    assert np.all((P[:, 2, 3] > 0.5) & (P[:, 2, 3] < 3.0))  # under the 3 m ceiling
