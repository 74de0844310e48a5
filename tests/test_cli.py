"""CLI: bad input exits 2 with one clear line naming the file/field, no traceback."""
import subprocess
import sys
import textwrap


def simgen(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "sim.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=300)


def assert_one_line_error(r, *needles):
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    err = r.stderr.strip()
    assert "Traceback" not in r.stderr
    assert len(err.splitlines()) == 1, err
    assert err.startswith("simgen: error: "), err
    for n in needles:
        assert n in err, (n, err)


def scene_file(tmp_path, body):
    p = tmp_path / "s.yaml"
    p.write_text(textwrap.dedent(body))
    return p


def test_unknown_layer(tmp_path):
    p = scene_file(tmp_path, """
        library: none
        prefabs: {a: {generator: box, layer: lava}}
    """)
    assert_one_line_error(simgen("scene", "show", p), str(p), "prefabs.a.layer", "unknown layer 'lava'")


def test_missing_mesh_file(tmp_path):
    p = scene_file(tmp_path, """
        library: none
        prefabs: {a: {mesh: meshes/gone.obj}}
    """)
    assert_one_line_error(simgen("scene", "show", p), str(p), "prefabs.a.mesh", "gone.obj")


def test_malformed_yaml(tmp_path):
    p = scene_file(tmp_path, "library: none\nprefabs: {a: [1, 2\n")
    assert_one_line_error(simgen("scene", "show", p), str(p), "malformed YAML", "line")


def test_nan_pose_in_scene_file(tmp_path):
    p = scene_file(tmp_path, """
        library: none
        prefabs: {a: {generator: box}}
        instances: [{prefab: a, position: [0, .nan, 0]}]
    """)
    assert_one_line_error(simgen("scene", "show", p), str(p), "instances[0].position[1]: expected a finite", "got .nan")


def test_nan_pose_argument():
    assert_one_line_error(simgen("lidar", "--scene", "town", "--pose", "0,nan,1,0", "--out", "/tmp/x"), "--pose", "NaN")


def test_impossible_sensor_spec(tmp_path):
    p = tmp_path / "lidar.yaml"
    p.write_text("name: broken\nelevation_deg: [2, 1]\ncolumns: 64\nmin_range: 50\nmax_range: 10\n")
    assert_one_line_error(simgen("lidar", "--scene", "town", "--sensor", p, "--out", tmp_path / "o"),
                          str(p), "max_range")
    p.write_text("name: broken\nelevation_deg: []\ncolumns: 64\nmin_range: 0.1\nmax_range: 10\n")
    assert_one_line_error(simgen("lidar", "--scene", "town", "--sensor", p, "--out", tmp_path / "o"),
                          str(p), "elevation_deg")


def test_unknown_scene_and_sensor():
    assert_one_line_error(simgen("scene", "show", "atlantis"), "expected a built-in scene")
    assert_one_line_error(simgen("lidar", "--sensor", "vlp-999", "--out", "/tmp/x"), "expected a LiDAR preset")


def test_scenes_and_sensors_list():
    r = simgen("sensors", "--sources")
    assert r.returncode == 0 and "os1-128" in r.stdout and "OUSTER128" in r.stdout


def tree_bytes(root):
    from pathlib import Path

    root = Path(root)
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_lidar_export_byte_identical_twice(tmp_path):
    args = ["lidar", "--scene", "yard", "--sensor", "os1-64", "--columns", "512", "--noise", "--seed", "3"]
    for name in ("a", "b"):
        r = simgen(*args, "--out", tmp_path / name)
        assert r.returncode == 0, r.stderr
    a, b = tree_bytes(tmp_path / "a"), tree_bytes(tmp_path / "b")
    assert {"range.npy", "depth.png", "points.bin", "points.label", "meta.json", "label.npy"} <= set(a)
    assert a == b
    r = simgen(*args[:-1], "4", "--out", tmp_path / "c")
    assert r.returncode == 0 and tree_bytes(tmp_path / "c")["range.npy"] != a["range.npy"]


def test_scene_show_and_export(tmp_path):
    r = simgen("scene", "show", "yard")
    assert r.returncode == 0 and "triangles" in r.stdout and "prefabs:" in r.stdout
    out = tmp_path / "yard.ply"
    r = simgen("scene", "export", "yard", "--out", out)
    assert r.returncode == 0, r.stderr
    import trimesh

    m = trimesh.load(out, process=False)
    assert len(m.faces) > 1000
    assert_one_line_error(simgen("scene", "export", "yard", "--out", tmp_path / "x.fbx"), "x.fbx")


def test_demo_runs_end_to_end(tmp_path):
    r = simgen("demo", "--out", tmp_path / "demo", "--frames", "2", "--columns", "512", "--camera", "rgb-320x240")
    assert r.returncode == 0, r.stderr[-3000:]
    assert "M rays/s steady" in r.stdout  # the warm rate, the cold first scan reported apart (issue 18 A10)
    d = tmp_path / "demo"
    assert (d / "preview" / "demo.png").stat().st_size > 10000
    assert (d / "preview" / "contact_sheet.png").is_file() and (d / "preview" / "trajectory.png").is_file()
    # a normal dataset (issue 18 A2): verify and preview accept it, the frames hold LiDAR and camera
    import sim.dataset

    ds = sim.dataset.open(d)
    assert len(ds) == 2 and ds[0].lidar().range.shape == (128, 512) and ds[1].camera().rgb.shape == (240, 320, 3)
    v = simgen("dataset", "verify", d)
    assert v.returncode == 0 and "OK" in v.stdout, v.stdout + v.stderr
    assert simgen("dataset", "preview", d).returncode == 0
    # a rerun resumes: no frame file is written again
    frames = sorted(p for p in (d / "frames").rglob("*") if p.is_file())
    stamps = [p.stat().st_mtime_ns for p in frames]
    r2 = simgen("demo", "--out", d, "--frames", "2", "--columns", "512", "--camera", "rgb-320x240")
    assert r2.returncode == 0, r2.stderr[-3000:]
    assert [p.stat().st_mtime_ns for p in frames] == stamps


def test_error_message_over_several_lines_is_printed_as_one(monkeypatch, capsys):
    """A SimgenError whose text spans lines (e.g. a library's message quoted in it) still gives
    exactly one 'simgen: error:' line."""
    import sim.registry
    from sim.cli import main
    from sim.errors import SimgenError

    def boom():
        raise SimgenError("weights.pt: cannot read (UnpicklingError: first line\n\n  second line\nthird)")

    monkeypatch.setattr(sim.registry, "list_scenes", boom)
    assert main(["scenes"]) == 2
    err = capsys.readouterr().err
    assert err == "simgen: error: weights.pt: cannot read (UnpicklingError: first line second line third)\n"


def test_dotted_config_field_is_not_taken_for_a_flag():
    """ConfigError(None, 'data.pos_threshold_m') under `placerec train --data DIR` was printed as
    '--data.pos-threshold-m: ...' (a flag that does not exist); a bare argument name still is one."""
    import argparse

    from sim.cli import _as_flag
    from sim.errors import ConfigError

    ns = argparse.Namespace(data="DIR", sim="SIM", seed=1)
    assert _as_flag(ConfigError(None, "data.pos_threshold_m", "no positive"), ns) == "<config>: data.pos_threshold_m: no positive"
    assert _as_flag(ConfigError(None, "sim.rig", "no LiDAR"), ns) == "<config>: sim.rig: no LiDAR"
    assert _as_flag(ConfigError(None, "seed", "expected an integer"), ns) == "--seed: expected an integer"
