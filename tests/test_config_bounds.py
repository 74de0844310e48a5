"""Size limits and the validation layer's finer points (issue 14).

- Refusals of too-large inputs (scatter of 1e8, 1e6 that cannot fit, 1e7 columns, 1e6 beams)
  come within 2 s and under 500 MB: they run in a child process that reports its own peak RSS
  (``VmHWM``).
- Scatter placement with the spacing grid equals a brute-force check against every point.
- Oler's bound is an upper bound that a hexagonal packing nearly reaches.
- Mesh files: NaN vertices refused, zero-area triangles dropped with one warning line.
- YAML: duplicate keys refused, merge keys still allowed.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sim.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]
BOX = "library: none\nprefabs: {a: {generator: box, layer: crate}}\n"


_CHILD = """
import json, sys, time
from sim.cli import main
from sim.assets import generators
import scipy.spatial  # noqa: F401
generators()  # import the procedural generators (trimesh) before the clock starts
for argv in json.loads(sys.argv[1]):
    t = time.perf_counter()
    code = main(argv)
    sys.stderr.write("@@" + json.dumps([code, time.perf_counter() - t]) + "\\n")
hwm = [l for l in open("/proc/self/status") if l.startswith("VmHWM:")][0].split()[1]
sys.stderr.write("##" + hwm + "\\n")
"""

SIZE_CASES = [
    ("scatter-1e8", BOX + "scatter: [{prefabs: a, count: 100000000, region: {box: [-1000, -1000, 1000, 1000]}}]\n",
     "scatter[0].count: expected a count whose instances fit within the memory limit"),
    ("scatter-1e6-no-room", BOX + "scatter: [{prefabs: a, count: 1000000, region: {box: [0, 0, 100, 100]}, min_spacing: 1}]\n",
     "expected at most 11748 instances"),
    ("lidar-1e7-columns", "name: b\nbeams: {min_deg: -10, max_deg: 10, count: 64}\ncolumns: 10000000\nmin_range: 0.1\nmax_range: 50\n",
     "columns: expected beams x columns whose one-frame cast fits"),
    ("lidar-1e6-beams", "name: b\nbeams: {min_deg: -10, max_deg: 10, count: 1000000}\ncolumns: 1024\nmin_range: 0.1\nmax_range: 50\n",
     "beams.count: expected beams x columns whose one-frame cast fits"),
]


def test_size_limits_refuse_fast_and_small(tmp_path):
    """Each refusal: exit 2, one line naming the field, < 2 s for sim.cli.main() itself, and the
    child process (which ran all four, imports included) peaked under 500 MB."""
    argvs = []
    for key, text, _ in SIZE_CASES:
        f = tmp_path / f"{key}.yaml"
        f.write_text(text)
        argvs.append(["scene", "show", str(f)] if key.startswith("scatter")
                     else ["lidar", "--sensor", str(f), "--out", str(tmp_path / "o")])
    p = subprocess.Popen([sys.executable, "-c", _CHILD, json.dumps(argvs)], cwd=REPO, stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE)
    err = p.stderr.read().decode()
    _, status, _ = os.wait4(p.pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0, err
    lines = [l for l in err.splitlines() if l.strip()]
    # the child's own peak RSS (KiB): /proc VmHWM, which exec resets. (ru_maxrss from wait4 or
    # RUSAGE_CHILDREN is not usable here: Linux carries it over exec, so it reports the forked
    # copy of this pytest process, hundreds of MB once torch is imported.)
    rss_mb = int(lines.pop()[2:]) / 1024.0
    assert len(lines) == 2 * len(SIZE_CASES), lines
    for k, (key, _, fragment) in enumerate(SIZE_CASES):
        msg, (code, dt) = lines[2 * k], json.loads(lines[2 * k + 1][2:])
        print(f"{key}: refused in {dt:.3f} s; {msg}")
        assert code == 2 and msg.startswith("simgen: error: ") and fragment in msg, msg
        assert dt < 2.0, f"{key}: {dt:.2f} s"
    print(f"peak RSS of the child: {rss_mb:.0f} MB")
    assert rss_mb < 500
    assert not (tmp_path / "o").exists()


def test_memory_limit_env(monkeypatch):
    from sim.budget import memory_limit

    monkeypatch.setenv("SIMGEN_MEMORY_LIMIT", "1.5G")
    assert memory_limit() == int(1.5 * 2 ** 30)
    monkeypatch.setenv("SIMGEN_MEMORY_LIMIT", "123456")
    assert memory_limit() == 123456
    monkeypatch.delenv("SIMGEN_MEMORY_LIMIT")
    assert memory_limit() == os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2
    for bad in ("0", "-5G", "nan", "lots", "inf"):
        monkeypatch.setenv("SIMGEN_MEMORY_LIMIT", bad)
        with pytest.raises(ConfigError, match="SIMGEN_MEMORY_LIMIT: expected a positive size"):
            memory_limit()


def _brute_force_scatter(scene_seed, d, index=0):
    """The placement rule written out plainly: reject a candidate closer than min_spacing to ANY
    earlier point (the O(n) check the grid replaces)."""
    rng = np.random.default_rng([scene_seed & 0xFFFFFFFF, 7919, d.get("seed", index) & 0xFFFFFFFF])
    b = np.asarray(d["region"]["box"], float)
    count, s = d["count"], d["min_spacing"]
    out, attempts, max_attempts = [], 0, max(1000, 50 * count)
    while len(out) < count and attempts < max_attempts:
        xy = rng.uniform(b[:2], b[2:], size=(256, 2))
        rng.choice(1, size=256, p=[1.0])
        rng.uniform(0, 360, size=256)
        rng.uniform(1, 1, size=256)
        for j in range(256):
            if len(out) >= count or attempts >= max_attempts:
                break
            attempts += 1
            if out and np.min(np.sum((np.asarray(out) - xy[j]) ** 2, axis=1)) < s * s:
                continue
            out.append(xy[j])
    return np.asarray(out)


@pytest.mark.parametrize("count, spacing", [(60, 1.2), (150, 0.7), (40, 0.37)])
def test_spacing_grid_matches_brute_force(tmp_path, count, spacing):
    from sim.scenefile import load_scene_file

    d = {"prefabs": ["a"], "count": count, "region": {"box": [-7.3, -4.1, 9.9, 11.2]}, "min_spacing": spacing,
         "seed": 5}
    p = tmp_path / "s.yaml"
    p.write_text(BOX + f"seed: 11\nscatter: [{{prefabs: [a], count: {count}, region: {{box: [-7.3, -4.1, 9.9, 11.2]}}, "
                       f"min_spacing: {spacing}, seed: 5}}]\n")
    scene = load_scene_file(p)
    got = np.array([inst.pose[:2, 3] for inst in scene.instances])
    ref = _brute_force_scatter(11, d)
    assert len(got) == count
    np.testing.assert_array_equal(got, ref)
    from scipy.spatial.distance import pdist
    assert pdist(got).min() >= spacing


def test_oler_bound_is_an_upper_bound_close_to_hexagonal_packing():
    from sim.scenefile import max_points_at_spacing

    for w, h, s in [(100.0, 100.0, 1.0), (20.0, 7.0, 0.5), (3.0, 3.0, 1.0)]:
        # a hexagonal grid of spacing s inside the box (rows sqrt(3)/2 s apart, odd rows shifted)
        rows = int(np.floor(h / (np.sqrt(3) / 2 * s))) + 1
        n = sum(int(np.floor((w - (r % 2) * s / 2) / s)) + 1 for r in range(rows))
        bound = max_points_at_spacing(w * h, 2 * (w + h), s)
        assert n <= bound <= 1.25 * n + 4, (w, h, s, n, bound)


def test_mesh_nan_refused_and_zero_area_dropped(tmp_path, capsys):
    from sim.scenefile import load_scene_file

    (tmp_path / "m.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\nv 0 0 1\n"
                                    "f 1 2 3\nf 1 2 4\nf 1 3 5\nf 1 1 2\n")
    p = tmp_path / "s.yaml"
    p.write_text("library: none\nprefabs: {a: {mesh: m.obj}}\ninstances: [{prefab: a}]\n")
    wm = load_scene_file(p).world_mesh()
    err = capsys.readouterr().err
    assert wm.n_faces == 2  # (1 2 4) is collinear, (1 1 2) repeats a vertex
    assert err.strip() == f"simgen: warning: {tmp_path / 'm.obj'}: dropped 2 zero-area triangles of 4"
    (tmp_path / "n.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 inf 0\nf 1 2 3\n")
    p.write_text("library: none\nprefabs: {a: {mesh: n.obj}}\ninstances: [{prefab: a}]\n")
    with pytest.raises(ConfigError, match=r"prefabs\.a\.mesh: .*n\.obj: expected finite vertex coordinates, got 1"):
        load_scene_file(p)


def test_yaml_duplicate_keys_refused_merge_keys_kept():
    from sim.yamlio import loads

    assert loads("base: &b {x: 1, y: 2}\nd:\n  <<: *b\n  x: 5\n")["d"] == {"x": 5, "y": 2}
    with pytest.raises(ConfigError, match=r"f.yaml: y: expected each key once in a mapping, got 'y' again at line 4 \(first at line 2\)"):
        loads("a:\n  y: 1\n  z: 2\n  y: 3\n", "f.yaml")
    with pytest.raises(ConfigError, match="got '1' again"):
        loads("- {1: a, 1: b}\n", "f.yaml")


def test_device_check_lists_this_machines_devices():
    from sim.devices import available_devices, check_device

    have = available_devices()
    assert have[0] == "cpu" and all(d.startswith("cuda:") for d in have[1:])
    assert check_device("cpu") == "cpu" and check_device("auto") == "auto"
    with pytest.raises(ConfigError, match=r"--device: expected auto or a device of this machine \(cpu"):
        check_device("tpu")
    with pytest.raises(ConfigError, match="got 'cuda:99'"):
        check_device("cuda:99")


def test_schema_messages():
    from sim.schema import Int, Map, Num, OneOf, Seq, Str, check

    spec = Map({"a": Num(0, 1), "b": Seq(Int(1), length=2), "c": OneOf((Str(), Seq(Str())))}, required=("a",))
    check({"a": 0.5, "b": [1, 2], "c": ["x"]}, spec, "f.yaml")
    cases = [({"a": True}, "f.yaml: a: expected a finite number in [0, 1], got true"),
             ({"a": float("nan")}, "f.yaml: a: expected a finite number in [0, 1], got .nan"),
             ({"a": 0, "b": [1]}, "f.yaml: b: expected a list of 2 (an integer >= 1), got 1 item"),
             ({"a": 0, "b": [1, 0]}, "f.yaml: b[1]: expected an integer >= 1, got 0"),
             ({"a": 0, "c": [3]}, "f.yaml: c[0]: expected a string, got 3"),
             ({"b": [1, 1]}, "f.yaml: a: expected a value (required), got none"),
             ({"a": 0, "d": 1}, "f.yaml: d: expected one of the fields a, b, c, got an unknown field 'd'")]
    for value, msg in cases:
        with pytest.raises(ConfigError) as e:
            check(value, spec, "f.yaml")
        assert str(e.value) == msg
