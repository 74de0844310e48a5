"""A dataset written in the old v1 (full) frame layout keeps reading (issue 17: compact frames are
the CLI default now). ``tests/data/v1_dataset`` is a frozen 2-frame v1 dataset (see
``tests/data/README.md`` for how it was made); only the reader, verify and the KITTI export touch
it, so a change of the writer cannot silently change what these tests check."""
import json
import shutil
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parent / "data" / "v1_dataset"


def _copy(tmp_path: Path) -> Path:
    dst = tmp_path / "v1"
    shutil.copytree(DATA, dst)
    return dst


def test_old_dataset_verifies_and_opens():
    import sim.dataset

    rep = sim.dataset.verify(DATA)
    assert rep.ok, rep.problems
    assert rep.frames == 2 and rep.files == 42
    ds = sim.dataset.open(DATA)
    info = json.loads((DATA / "dataset.json").read_text())
    assert "frame_format" not in info  # written before compact frames existed as a choice: v1
    assert len(ds) == 2 and ds.sensor_names == ["lidar", "cam"] and ds.sequences == ["drive"]
    recs = [json.loads(line) for line in (DATA / "frames.jsonl").read_text().splitlines()]
    np.testing.assert_array_equal(ds.poses(), np.array([r["pose"] for r in recs]))
    np.testing.assert_array_equal(ds.timestamps(), [r["timestamp_s"] for r in recs])
    # the rig pose composed with the stored extrinsic is the stored sensor pose
    for f in ds:
        np.testing.assert_allclose(f.pose @ ds.extrinsic("lidar"), f.sensor_pose("lidar"), atol=1e-9)


def test_old_lidar_files_read_and_agree_with_each_other():
    """range.npy, label.npy, points.bin / points.label / points_pixel.npy read through SensorData:
    every stored point is origin + (range - offset) x direction of its own pixel (brute force from
    the spec's ray pattern), its layer is label.npy at that pixel."""
    import sim.dataset

    ds = sim.dataset.open(DATA)
    spec = ds.spec("lidar")
    origins, dirs = spec.ray_pattern()
    origins, dirs = origins.reshape(-1, 3).astype(np.float64), dirs.reshape(-1, 3).astype(np.float64)
    for f in ds:
        L = f["lidar"]
        rng, lab = L.range, L.label
        assert rng.shape == (spec.rows, spec.columns) == (16, 64) and rng.dtype == np.float32
        assert np.array_equal(rng, np.load(L.path("range.npy")))
        pts, pix = L.points, L.points_pixel
        raw = np.fromfile(L.path("points.bin"), "<f4").reshape(-1, 4)
        assert np.array_equal(pts, raw) and pts.shape == (len(pix), 4)
        assert np.array_equal(np.sort(pix), np.flatnonzero(rng.reshape(-1) > 0))  # one point per return
        ref = origins[pix] + (rng.reshape(-1)[pix].astype(np.float64) - spec.beam_origin_offset_m)[:, None] * dirs[pix]
        assert np.abs(pts[:, :3] - ref).max() < 1e-4
        layer, instance = L.load("points.label")
        assert np.array_equal(layer, lab.reshape(-1)[pix]) and np.array_equal(instance, L.instance.reshape(-1)[pix])
        assert np.array_equal(pts[:, 3], L.intensity.reshape(-1)[pix])


def test_old_camera_files_read():
    import sim.dataset

    ds = sim.dataset.open(DATA)
    for f in ds:
        C = f["cam"]
        rgb, sem, depth = C.rgb, C.semantic, C.depth
        assert rgb.shape == (24, 32, 3) and rgb.dtype == np.uint8
        assert sem.shape == (24, 32) and depth.shape == (24, 32) and depth.dtype == np.float32
        assert np.array_equal(depth, np.load(C.path("depth.npy")))
        valid = depth > 0
        assert valid.any() and np.all(np.isfinite(depth))
        # pixels with no surface (sky) have no class: background layer 0 where depth is 0
        assert np.all(sem[~valid] == 0)


def test_old_dataset_kitti_export(tmp_path):
    import sim.dataset

    root = _copy(tmp_path)
    out = sim.dataset.export_kitti(root)
    assert sim.dataset.verify(root).ok
    ds = sim.dataset.open(root)
    for k, f in enumerate(ds):
        assert (out / "sequences" / "00" / "velodyne" / f"{k:06d}.bin").read_bytes() == \
            f["lidar"].path("points.bin").read_bytes()
        assert (out / "sequences" / "00" / "labels" / f"{k:06d}.label").read_bytes() == \
            f["lidar"].path("points.label").read_bytes()
    # poses.txt: camera-0 poses relative to the first frame; frame 0 is the identity
    first = np.array(open(out / "sequences" / "00" / "poses.txt").readline().split(), float).reshape(3, 4)
    np.testing.assert_allclose(first, np.eye(4)[:3], atol=1e-12)


def test_vis_images_made_from_arrays_equal_the_stored_ones():
    """The preview's fallback for compact frames (sim.io.preview_vis): *_vis.png made from the
    arrays equals, pixel for pixel, what the v1 writer stored."""
    import sim.dataset
    from sim.io import read_png
    from sim.io.preview_vis import vis_image

    ds = sim.dataset.open(DATA)
    for f in ds:
        for sensor, name in (("lidar", "depth_vis.png"), ("lidar", "label_vis.png"), ("cam", "semantic_vis.png")):
            stored = read_png(f[sensor].path(name))
            made = vis_image(ds, f, sensor, name, derive=True)
            assert made is not None and made.dtype == np.uint8
            np.testing.assert_array_equal(made, stored, err_msg=f"{f.id} {sensor} {name}")
        assert vis_image(ds, f, "nope", "depth_vis.png") is None
