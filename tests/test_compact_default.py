"""`simgen generate` writes compact frames by default (issue 17); `--format v1` keeps the old full
layout; both read alike, and the preview draws compact frames from their arrays."""
import json
from pathlib import Path

import numpy as np
import pytest

RIG = ("sensors:\n"
       "  - {name: lidar, xyz: [0, 0, 1.8], spec: {name: l16, beams: {min_deg: -15, max_deg: 15, count: 16},"
       " columns: 128, min_range: 0.3, max_range: 60}}\n"
       "  - {name: cam, xyz: [0, 0, 1.6], spec: {name: cam48, width: 48, height: 32, fovy_deg: 60}}\n")


def _gen(tmp_path: Path, name: str, *extra: str) -> Path:
    from sim.cli import main

    (tmp_path / "rig.yaml").write_text(RIG)
    out = tmp_path / name
    argv = ["generate", "--scene", "yard", "--mode", "drive", "--rig", str(tmp_path / "rig.yaml"), "--frames", "2",
            "--capture-mode", "distance", "--interval", "5", "--backend", "embree", "--quiet", "--out", str(out)]
    assert main(argv + list(extra)) == 0
    return out


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """The same 2-frame drive written by `simgen generate` with the default format and with --format v1."""
    tmp = tmp_path_factory.mktemp("fmt")
    return _gen(tmp, "default"), _gen(tmp, "v1", "--format", "v1")


def test_cli_default_is_compact_and_v1_stays_available(pair):
    import sim.dataset

    c, v = pair
    assert json.loads((c / "dataset.json").read_text())["frame_format"] == {"name": "compact", "outputs": []}
    assert "frame_format" not in json.loads((v / "dataset.json").read_text())
    names_c = {Path(k).name for f in sim.dataset.open(c) for k in f.record["files"]}
    names_v = {Path(k).name for f in sim.dataset.open(v) for k in f.record["files"]}
    assert {"panorama.zst", "depth.zst", "rgb.png"} <= names_c and not names_c & {"range.npy", "points.bin", "depth.npy"}
    assert {"range.npy", "points.bin", "depth.npy", "rgb.png"} <= names_v and "panorama.zst" not in names_v
    size = lambda root: sum(p.stat().st_size for p in (root / "frames").rglob("*") if p.is_file())  # noqa: E731
    assert size(c) * 3 < size(v)
    dc, dv = sim.dataset.open(c), sim.dataset.open(v)
    assert len(dc) == len(dv) == 2
    for fc, fv in zip(dc, dv):  # the same frames, read through the same API
        np.testing.assert_array_equal(fc.pose, fv.pose)
        assert np.abs(fc["lidar"].range - fv["lidar"].range).max() <= 0.0005 + 1e-5  # 1 mm steps
        assert np.array_equal(fc["lidar"].label, fv["lidar"].label)
        assert np.array_equal(fc["cam"].rgb, fv["cam"].rgb) and np.array_equal(fc["cam"].semantic, fv["cam"].semantic)
        assert np.abs(fc["cam"].depth - fv["cam"].depth).max() <= 0.0005 + 1e-5


def test_preview_of_compact_frames_draws_every_panel(pair, tmp_path):
    """Compact frames hold no *_vis.png: the contact sheet makes them from the arrays (the same
    layer colours as the v1 files, exactly: labels are lossless)."""
    import sim.dataset
    from sim.cli import main
    from sim.io import read_png
    from sim.io.preview_vis import vis_image

    c, v = pair
    assert main(["dataset", "preview", str(c), "--out", str(tmp_path / "pv")]) == 0
    assert read_png(tmp_path / "pv" / "contact_sheet.png").shape[0] > 100
    dc, dv = sim.dataset.open(c), sim.dataset.open(v)
    for fc, fv in zip(dc, dv):
        for sensor, name in (("lidar", "label_vis.png"), ("cam", "semantic_vis.png")):
            assert name not in fc[sensor]
            np.testing.assert_array_equal(vis_image(dc, fc, sensor, name), read_png(fv[sensor].path(name)))
        d_c = vis_image(dc, fc, "lidar", "depth_vis.png")
        d_v = read_png(fv["lidar"].path("depth_vis.png"))
        assert d_c.shape == d_v.shape and np.mean(np.all(d_c == d_v, axis=-1)) > 0.99  # 1 mm vs float range


def test_disk_estimate_is_below_compact_frames_and_refuses_a_run_that_cannot_fit(pair, tmp_path, monkeypatch, capsys):
    """sim.budget.disk_bytes is a lower estimate (below these measured compact frames); a run whose
    frames still to write exceed the free space even by it is one line before anything is written
    (session 9: generate/demo started huge runs without a word), and a finished run re-run (nothing
    left to write) is not refused."""
    import sim.budget
    from sim.capture.rig import load_rig
    from sim.cli import main

    c, _ = pair
    measured = sum(p.stat().st_size for p in (c / "frames").rglob("*") if p.is_file())
    rig = c.parent / "rig.yaml"  # the pair's own (written by _gen)
    est = sim.budget.disk_bytes(load_rig(str(rig)), 2)
    assert 0.2 * measured < est < measured, (est, measured)
    monkeypatch.setattr(sim.budget, "free_bytes", lambda path: (int(est) - 1, "/somewhere"))
    argv = ["generate", "--scene", "yard", "--mode", "drive", "--rig", str(rig), "--frames", "2",
            "--capture-mode", "distance", "--interval", "5", "--backend", "embree", "--quiet"]
    capsys.readouterr()
    assert main(argv + ["--out", str(tmp_path / "new")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("simgen: error: --frames: expected a frame count whose dataset fits the free space at "
                          "/somewhere (") and err.count("\n") == 1
    assert "got 2 frames still to write: at least about" in err
    assert not (tmp_path / "new").exists()
    monkeypatch.setattr(sim.budget, "free_bytes", lambda path: (0, "/somewhere"))
    assert main(argv + ["--out", str(c)]) == 0  # both frames are there: nothing left to write
