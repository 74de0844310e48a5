"""The CLI surface a new user meets (issue 18 A5, A8, D5, D6): a help line on every command and
flag, --print-config of both trainers, the symmetric seg/placerec commands with the old spellings
kept, --version, scenes, scene show --json, Ctrl-C and a broken pipe -- all through sim.cli.main."""
import argparse
import json

import pytest
import yaml

from sim.cli import build_parser, main


def _walk(p, path="simgen"):
    miss = []
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            helps = {c.dest: c.help for c in a._choices_actions}
            for name, sp in a.choices.items():
                if not helps.get(name):
                    miss.append(f"{path} {name}")
                miss += _walk(sp, f"{path} {name}")
        elif not isinstance(a, argparse._HelpAction) and not a.help:
            miss.append(f"{path}: {'/'.join(a.option_strings) or a.dest}")
    return miss


def test_every_command_and_flag_has_a_help_line():
    assert _walk(build_parser()) == []


def _printed(capsys, *argv):
    with pytest.raises(SystemExit) as e:
        main(list(argv))
    assert e.value.code == 0
    return capsys.readouterr().out


def test_print_config_placerec(capsys):
    from placerec.config import Config, config_from_dict
    from placerec.config_doc import DOCS
    from sim.config_doc import missing_docs

    text = _printed(capsys, "placerec", "train", "--print-config")
    fields = [ln for ln in text.splitlines() if ln.startswith("  ")]
    assert len(fields) >= 45 and all("  # " in ln and ln.split("  # ", 1)[1].strip() for ln in fields)
    assert config_from_dict(yaml.safe_load(text)).to_dict() == config_from_dict({}).to_dict()  # the default, loadable
    assert missing_docs(Config().to_dict(), DOCS) == []


def test_print_config_segmentation(capsys):
    from dataclasses import asdict

    from segmentation.train import DataConfig, ModelConfig, TrainConfig

    text = _printed(capsys, "seg", "train", "--print-config")
    d = yaml.safe_load(text)
    assert d["data"] == asdict(DataConfig()) and d["model"] == asdict(ModelConfig()) and d["train"] == asdict(TrainConfig())
    body = [ln for ln in text.splitlines() if ln and not ln.startswith("#") and not ln.endswith(":")]
    assert all("  # " in ln and ln.split("  # ", 1)[1].strip() for ln in body), body


def test_seg_and_placerec_commands_are_symmetric_and_old_spellings_say_the_new(capsys):
    import placerec.cli as pc
    import segmentation.cli as sc

    ap = build_parser()
    assert ap.parse_args(["seg", "demo"]).fn is sc.cmd_demo
    assert ap.parse_args(["seg", "sweep-mix", "--real-counts", "1", "--sim-counts", "0"]).fn is sc.cmd_sweep
    assert ap.parse_args(["placerec", "demo"]).fn is pc.cmd_demo_mix
    for argv, new in ((["demo-seg"], "simgen seg demo"), (["placerec", "demo-mix"], "simgen placerec demo"),
                      (["sweep-mix", "--real-counts", "1", "--sim-counts", "0"], "simgen seg sweep-mix")):
        fn = ap.parse_args(argv).fn
        inner = [c.cell_contents for c in fn.__closure__ if callable(c.cell_contents)]
        assert inner and inner[0] in (sc.cmd_demo, sc.cmd_sweep, pc.cmd_demo_mix)
    ran = []
    wrapped = sc.alias(lambda a: ran.append(a) or 0, "simgen demo-seg", "simgen seg demo")
    assert wrapped("x") == 0 and ran == ["x"]
    assert "'simgen demo-seg' is now 'simgen seg demo'" in capsys.readouterr().err


def test_version_scenes_and_scene_show_json(capsys):
    import sim

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"simgen {sim.__version__}"
    assert main(["scenes"]) == 0
    out = capsys.readouterr().out
    for name in sim.list_scenes():
        assert name in out
    assert main(["scene", "show", "yard", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    scene = sim.load_scene("yard", 0)
    wm = scene.world_mesh()
    assert d["name"] == "yard" and d["objects"] == len(scene.instances) and d["triangles"] == wm.n_faces
    assert d["bounds_min"] == pytest.approx(wm.vertices.min(axis=0).tolist(), abs=1e-3)


def test_ctrl_c_exits_130_and_a_broken_pipe_quietly(monkeypatch, capsys):
    import sim.cli as cli

    def interrupted(args):
        raise KeyboardInterrupt

    def broken(args):
        raise BrokenPipeError

    monkeypatch.setattr(cli, "cmd_scenes", interrupted)
    assert main(["scenes"]) == 130
    err = capsys.readouterr().err
    assert err.strip() == "simgen: interrupted" and "Traceback" not in err
    monkeypatch.setattr(cli, "cmd_scenes", broken)
    assert main(["scenes"]) == 0
    assert "Traceback" not in capsys.readouterr().err


def test_user_error_is_one_line_through_main(capsys, tmp_path):
    """D5: the no-traceback path is main's own, not a copy of it."""
    rc = main(["dataset", "import-real", "--kitti", str(tmp_path / "nope"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and err.startswith("simgen: error: ") and "Traceback" not in err


def test_sensors_sources_explains_every_tag_and_cameras_list_size_and_fov(capsys):
    import math
    import re

    from sim.sensors.camera import CAMERA_PRESETS
    from sim.sensors.presets import LIDAR_PRESETS

    assert main(["sensors", "--sources"]) == 0
    out = capsys.readouterr().out
    legend = out.split("source tags")[1]
    used = set()
    for p in LIDAR_PRESETS.values():
        used |= set(re.findall(r"\[([A-Z0-9_]+)\]", p.source + p.make(**{k: v[0] for k, v in p.options.items()}).source))
    for cp in CAMERA_PRESETS.values():
        used |= set(re.findall(r"\[([A-Z0-9_]+)\]", cp.source))
    for tag in used:
        assert re.search(rf"^  \[{tag}\] \S", legend, re.M), tag
    for name, cp in CAMERA_PRESETS.items():
        c = cp.make()
        vfov = math.degrees(2 * math.atan(c.height / 2 / c.intrinsics[1]))
        assert re.search(rf"^{name}\s+camera {c.width} x {c.height} px, fov \d+\.\d x {vfov:.1f} deg", out, re.M)


def test_a_cast_with_no_return_warns(tmp_path, capsys):
    rc = main(["lidar", "--scene", "yard", "--sensor", "os1-64", "--columns", "512", "--pose", "0,0,5000,0",
               "--out", str(tmp_path / "s")])
    cap = capsys.readouterr()
    assert rc == 0 and "0.0% returns" in cap.out
    assert "simgen: warning: no ray" in cap.err and "0%" in cap.err


def test_render_command_writes_a_frame_and_binary_class_is_the_group_mask(tmp_path, capsys):
    """Issue 18 D6: `simgen render` end to end. The --binary-class image is exactly the full
    segmentation's pixels in that group's layers; the same command twice gives the same bytes."""
    import numpy as np

    from sim.io.atomic import read_png
    from sim.layers import LayerTable

    base = ["render", "--scene", "yard", "--camera", "rgb-320x240", "--appearance-seed", "1"]
    assert main(base + ["--out", str(tmp_path / "full")]) == 0
    assert main(base + ["--binary-class", "tree", "--out", str(tmp_path / "tree")]) == 0
    assert main(base + ["--out", str(tmp_path / "again")]) == 0
    out = capsys.readouterr().out
    assert "320x240" in out and "layers visible" in out
    full, tree = tmp_path / "full", tmp_path / "tree"
    for name in ("rgb.png", "semantic.png", "instance.png", "depth.npy", "meta.json"):
        assert (full / name).read_bytes() == (tmp_path / "again" / name).read_bytes(), name
    assert (full / "rgb.png").read_bytes() == (tree / "rgb.png").read_bytes()
    sem, binary = read_png(full / "semantic.png"), read_png(tree / "semantic.png")
    meta = json.loads((full / "meta.json").read_text())
    layers = LayerTable.from_json(meta["layers"])
    want = np.isin(sem, layers.group_ids("tree")).astype(np.uint8)
    assert sem.shape == (240, 320) and want.any() and not want.all()
    assert np.array_equal(binary, want)
    depth = np.load(full / "depth.npy")
    assert depth.shape == (240, 320) and np.all(depth[sem > 0] > 0)
