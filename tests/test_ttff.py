"""Time-to-first-frame work (issue 17 item 7) against independent references: visible 2D boxes
equal scipy.ndimage.find_objects; a compiled scene round-trips through its MJB pickle (memfd and
VFS paths) to the same model bytes; an Embree BVH committed through ctypes gives the hits of
embreex's own commit; a closest-point BVH built ahead gives the same distances and the same
sampled poses as one built on first use; the concurrent set-up of `generate` writes the same
bytes as the serial one and reports errors in the serial order."""
from __future__ import annotations

import hashlib
import pickle

import numpy as np
import pytest

from test_dataset import make_town

RIG = {"name": "ttff-rig",
       "sensors": [
           {"name": "lidar", "spec": {"name": "l16", "beams": {"min_deg": -15, "max_deg": 15, "count": 16},
                                      "columns": 256, "min_range": 0.3, "max_range": 80,
                                      "noise": {"range_sigma_m": 0.02, "dropout_base": 0.05}}, "xyz": [0.0, 0.0, 1.8]},
           {"name": "cam", "spec": {"name": "tiny", "width": 96, "height": 64, "fovy_deg": 60}, "xyz": [1.5, 0, 1.5]},
       ]}
RULES = {"region": {"x": [-30, 30], "y": [-30, 30]}, "height_min": 1.0, "height_max": 2.5, "clearance_min": 1.0,
         "pitch_deg": [-5, 15], "max_sky_fraction": 0.5, "min_distinct_layers": 2}


# -- visible boxes ------------------------------------------------------------------------------
def _find_objects_boxes(m: np.ndarray, ids: np.ndarray) -> np.ndarray:
    from scipy import ndimage

    sl = ndimage.find_objects(m.astype(np.int32), max_label=int(m.max()))
    return np.array([[sl[i - 1][1].start, sl[i - 1][0].start, sl[i - 1][1].stop, sl[i - 1][0].stop]
                     for i in ids], np.int64).reshape(-1, 4)


def test_visible_boxes_equal_ndimage_find_objects():
    from sim.labelers.boxes2d import visible_boxes

    rng = np.random.default_rng(7)
    masks = [np.zeros((5, 7), np.uint32), np.full((4, 6), 3, np.uint32), np.eye(6, dtype=np.uint32) * 9,
             rng.integers(0, 6, (9, 13)).astype(np.uint32), np.array([[0, 2, 0, 2]], np.uint32),
             np.array([[5], [0], [5]], np.uint16)]
    for _ in range(40):  # blocky id images (rendered instance masks), ids with gaps, blocks over edges
        H, W = (int(x) for x in rng.integers(1, 50, 2))
        m = np.zeros((H, W), np.uint32)
        for _k in range(int(rng.integers(1, 12))):
            i, r0, c0 = int(rng.integers(1, 70)), int(rng.integers(0, H)), int(rng.integers(0, W))
            m[r0:r0 + int(rng.integers(1, 25)), c0:c0 + int(rng.integers(1, 25))] = i
        masks.append(m)
    for m in masks:
        ids, boxes, npix = visible_boxes(m)
        seen = np.unique(m)
        assert ids.tolist() == seen[seen > 0].tolist()
        assert npix.tolist() == [int((m == i).sum()) for i in ids]
        if len(ids):
            assert np.array_equal(boxes, _find_objects_boxes(m, ids))
        else:
            assert boxes.shape == (0, 4)


# -- MuJoCo model pickle ------------------------------------------------------------------------
def _mjb_sha(model) -> str:
    from sim.backends.mujoco_render.tables import model_bytes

    return hashlib.sha256(model_bytes(model)).hexdigest()


@pytest.fixture(scope="module")
def compiled(gl_ok):
    from sim.backends.mujoco_render.mjcf import _compile, scene_fingerprint

    sc = make_town()
    return _compile(sc, scene_fingerprint(sc), 16)  # no set-up cache: a fresh compile


def test_compiled_scene_pickle_keeps_the_model(compiled, monkeypatch):
    import os

    want = _mjb_sha(compiled.model)
    blob = pickle.dumps(compiled)
    back = pickle.loads(blob)  # memfd path
    assert _mjb_sha(back.model) == want and back.fingerprint == compiled.fingerprint
    assert np.array_equal(back.geom_layer, compiled.geom_layer) and back.material_names == compiled.material_names

    def no_memfd(*a, **k):
        raise OSError("no memfd here")
    monkeypatch.setattr(os, "memfd_create", no_memfd)
    assert _mjb_sha(pickle.loads(blob).model) == want  # MuJoCo's VFS path
    # the state holds MJB bytes, not an MjModel pickle
    st = compiled.__getstate__()
    assert st["model"][0] == "mjb" and isinstance(st["model"][1], bytes)


# -- Embree commit through ctypes ---------------------------------------------------------------
@pytest.mark.needs_embree
def test_ctypes_commit_gives_embreex_hits():
    from embreex import rtcore_scene as rtcs

    from sim.backends import _embree_fast

    wm = make_town().world_mesh()
    V, F = np.ascontiguousarray(wm.vertices, np.float32), np.ascontiguousarray(wm.faces, np.int32)
    rng = np.random.default_rng(3)
    o = (rng.uniform(-40, 40, (20000, 3)) + [0, 0, 3]).astype(np.float32)
    d = rng.normal(size=(20000, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ref = rtcs.EmbreeScene()
    assert _embree_fast.add_triangle_mesh(ref, V, F)
    r0 = ref.run(o, d, output=1)  # embreex commits inside its first run
    sc = rtcs.EmbreeScene()
    assert _embree_fast.add_triangle_mesh(sc, V, F)
    assert _embree_fast.commit_scene(sc) and sc.is_committed == 1
    assert not _embree_fast.commit_scene(sc)  # already committed: left to embreex
    r1 = sc.run(o, d, output=1)
    assert (r0["primID"] >= 0).mean() > 0.3
    assert np.array_equal(r0["primID"], r1["primID"]) and np.array_equal(r0["tfar"], r1["tfar"])


@pytest.mark.needs_embree
def test_staged_caster_casts_like_a_plain_one():
    import sim
    from sim.backends import get_raycaster, get_raycaster_staged

    sc = make_town()
    plain, staged = get_raycaster(sc, "embree"), get_raycaster_staged(sc, "embree")
    assert type(staged) is type(plain) and staged.backend == "embree"
    assert np.array_equal(staged.vertices, plain.vertices) and np.array_equal(staged.face_normal_refl,
                                                                             plain.face_normal_refl)
    spec = sim.lidar_preset("os1-64", columns=512)
    P = np.stack([sim.pose_from_xyzyaw(x, 2.0, 1.8, yaw) for x, yaw in ((0, 0), (-12, 90), (15, 200))])
    a, b = plain.cast(spec, P, seed=2), staged.cast(spec, P, seed=2)
    for f in ("range", "intensity", "label", "instance", "hit"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    assert a.hit.mean() > 0.3
    # a moved instance: both rebuild the same BVH
    iid = 1
    T = staged.instance_pose(iid)
    T[:3, 3] += [0.5, -0.25, 0.0]
    for rc in (plain, staged):
        rc.set_instance_pose(iid, T)
    a, b = plain.cast(spec, P, seed=2), staged.cast(spec, P, seed=2)
    assert np.array_equal(a.range, b.range) and np.array_equal(a.instance, b.instance)


# -- closest-point BVH built ahead --------------------------------------------------------------
@pytest.mark.needs_embree
def test_point_queries_built_ahead_give_the_same_distances_and_poses():
    from sim.backends.embree_raycast import EmbreeRaycaster
    from sim.capture.rules import PoseSampler
    from sim.generation.inputs import load_rules

    sc = make_town()
    lazy, ahead = EmbreeRaycaster(sc), EmbreeRaycaster(sc)
    ahead.prepare_point_queries()
    assert ahead._wmesh is not None and lazy._wmesh is None
    pts = np.random.default_rng(5).uniform(-35, 35, (500, 3)) + [0, 0, 1.5]
    for a, b in zip(lazy.closest_point(pts, 5.0), ahead.closest_point(pts, 5.0)):
        assert np.array_equal(a, b)
    # brute force: the distance to the nearest vertex bounds the distance to the mesh from above
    dv = np.min(np.linalg.norm(pts[:60, None, :] - sc.world_mesh().vertices[None], axis=2), axis=1)
    d = lazy.closest_point(pts[:60])[0]
    assert np.all(d <= dv + 1e-4) and np.all(d >= 0)
    rules = load_rules(RULES)
    s1, s2 = PoseSampler(sc, rules, raycaster=EmbreeRaycaster(sc)), PoseSampler(sc, rules, raycaster=ahead)
    for k in range(3):
        a, b = s1.sample(seed=11, frame=k), s2.sample(seed=11, frame=k)
        assert np.array_equal(a.pose, b.pose) and a.attempts == b.attempts and a.rejected == b.rejected


# -- concurrent set-up --------------------------------------------------------------------------
def _dataset_hash(root) -> str:
    h = hashlib.sha256()
    for p in sorted(q for q in root.rglob("*") if q.is_file()):
        h.update(str(p.relative_to(root)).encode() + b"\0" + hashlib.sha256(p.read_bytes()).digest())
    return h.hexdigest()


@pytest.mark.needs_embree
def test_concurrent_setup_writes_the_serial_bytes(tmp_path, monkeypatch, gl_ok):
    from sim.capture.rig import rig_from_dict
    from sim.generate import generate
    from sim.generation import frames

    calls = []
    real = frames._prepare_concurrent
    monkeypatch.setattr(frames, "_prepare_concurrent", lambda *a: calls.append(1) or real(*a))
    out = {}
    for mode in ("serial", "concurrent"):
        monkeypatch.setenv("SIMGEN_SETUP", mode)
        out[mode] = generate(make_town(), "random", rig_from_dict(RIG), frames=3, out=tmp_path / mode, seed=4,
                             rules=RULES, progress=False, backend="embree")
    assert calls == [1]  # the concurrent path ran once (one context), the serial one not at all
    assert _dataset_hash(out["concurrent"]) == _dataset_hash(out["serial"])


def test_concurrent_setup_reports_errors_in_serial_order(monkeypatch):
    import sim.backends as B
    import sim.backends.cameras as C
    from sim.capture.rig import rig_from_dict
    from sim.errors import ConfigError, SimgenError
    from sim.generation import frames
    from sim.generation.plan import _Context

    sc = make_town()
    made = []

    def ctx():
        return _Context(name="random", index=0, scene=sc, rig=rig_from_dict(RIG), appearance=None)

    def bad_caster(scene, backend="auto", device=None, prepared=None):
        raise ConfigError(None, "backend", "no caster")

    def bad_renderer(scene, spec, appearance=None, **kw):
        raise SimgenError("no GL")

    class Caster:
        def prepare_point_queries(self):
            made.append("points")

    monkeypatch.setenv("SIMGEN_SETUP", "concurrent")
    monkeypatch.setattr(C, "get_camera_renderer", lambda *a, **k: made.append("renderer") or "R")
    monkeypatch.setattr(B, "get_raycaster", bad_caster)
    with pytest.raises(ConfigError, match="no caster"):
        frames._prepare(ctx(), "embree")
    assert made == ["renderer"]  # the renderer thread's work finished before the error came out
    made.clear()
    monkeypatch.setattr(C, "get_camera_renderer", bad_renderer)
    monkeypatch.setattr(B, "get_raycaster", lambda scene, backend="auto", device=None, prepared=None: Caster())
    c = ctx()
    c.needs_point_queries = True
    with pytest.raises(SimgenError, match="no GL"):
        frames._prepare(c, "embree")
    assert isinstance(c.caster, Caster) and made == ["points"]  # kept on the context: ctx.close() frees it
    both = ctx()
    monkeypatch.setattr(B, "get_raycaster", bad_caster)
    with pytest.raises(ConfigError, match="no caster"):  # both fail: the caster's error, as serially
        frames._prepare(both, "embree")
    made.clear()
    monkeypatch.setattr(C, "get_camera_renderer", lambda *a, **k: made.append("renderer") or "R")
    with pytest.raises(ConfigError, match="unknown ray-casting backend"):  # before any renderer is made
        frames._prepare(ctx(), "nope")
    assert made == []


# -- GL probe started ahead ---------------------------------------------------------------------
def test_gl_probe_started_ahead_is_the_one_used(monkeypatch):
    import subprocess
    import sys

    from sim.backends import gl

    class FakeProbe:
        returncode = 0

        def communicate(self, timeout=None):
            return "OK fake renderer\n", ""

    spawned = []
    monkeypatch.setenv("SIMGEN_NO_CACHE", "1")  # no cached answer: a probe is needed
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.delitem(sys.modules, "OpenGL.platform", raising=False)
    monkeypatch.setattr(gl, "_chosen", None)
    monkeypatch.setattr(gl, "_early", {})
    monkeypatch.setattr(gl, "_spawn_probe", lambda b: spawned.append(b) or FakeProbe())
    assert gl.start_probe() and spawned == [gl.CANDIDATES[0]]
    assert not gl.start_probe() and len(spawned) == 1  # one at a time
    assert gl.probe(gl.CANDIDATES[0]) == (True, "fake renderer") and len(spawned) == 1  # taken, not spawned again
    assert gl._early == {}
    assert gl.probe(gl.CANDIDATES[0]) == (True, "fake renderer") and len(spawned) == 2  # later probes spawn
    monkeypatch.setenv("MUJOCO_GL", "egl")  # the user's choice: nothing to probe
    assert not gl.start_probe() and len(spawned) == 2
    # a probe never collected is ended (at exit)
    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    gl._early["egl"] = p
    gl._end_early_probes()
    assert p.poll() is not None and gl._early == {}


def test_setup_mode_switch(monkeypatch):
    import os

    from sim import cpuload

    from sim.errors import ConfigError
    from sim.backends import concurrent_setup

    monkeypatch.setenv("SIMGEN_SETUP", "serial")
    assert concurrent_setup() is False
    monkeypatch.setenv("SIMGEN_SETUP", "concurrent")
    assert concurrent_setup() is True
    monkeypatch.setenv("SIMGEN_SETUP", "auto")  # concurrent only with a second CPU to spare
    n = len(os.sched_getaffinity(0))
    monkeypatch.setattr(cpuload, "other_load", lambda: 0.0)
    assert concurrent_setup() is (n >= 2)
    monkeypatch.setattr(cpuload, "other_load", lambda: n + 2.0)
    assert concurrent_setup() is False
    monkeypatch.setenv("SIMGEN_SETUP", "fast")
    with pytest.raises(ConfigError, match="SIMGEN_SETUP: expected auto, serial or concurrent, got 'fast'"):
        concurrent_setup()


_LIDAR_SCRIPT = r"""
import hashlib, sys, threading
sys.path.insert(0, sys.argv[1])
import numpy as np
import sim, sim.backends as B
from _scenes import box_mesh, plane_scene
from sim.scene import Instance, Part, Prefab
seen = []
real = B.prepare_caster
B.prepare_caster = lambda *a, **k: seen.append(threading.current_thread().name) or real(*a, **k)
sc = plane_scene(size=60.0)
sc.add_prefab(Prefab("box", [Part("main", box_mesh((2, 3, 4)))], layer="building", material="paint"))
sc.add_instance(Instance("box", pose=sim.pose_from_xyzyaw(6, 1, 2, 30)))
assert "warp" not in sys.modules
scan = sim.lidar_preset("os1-64", columns=512).cast(sc, sim.pose_from_xyzyaw(0, 0, 1.8, 0)[None], seed=1, backend="embree")
h = hashlib.sha256(b"".join(np.ascontiguousarray(getattr(scan, f)).tobytes() for f in ("range", "intensity", "label", "instance")))
print(h.hexdigest(), ",".join(seen) or "-", round(float(scan.hit.mean()), 3))
"""


@pytest.mark.needs_embree
def test_first_lidar_caster_staged_or_serial_casts_the_same(tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path

    tests = str(Path(__file__).resolve().parent)
    out = {}
    for mode in ("serial", "concurrent"):
        env = {**os.environ, "SIMGEN_SETUP": mode}
        p = subprocess.run([sys.executable, "-c", _LIDAR_SCRIPT, tests], capture_output=True, text=True, env=env,
                           timeout=120)
        assert p.returncode == 0, p.stderr[-2000:]
        out[mode] = p.stdout.split()
    assert out["serial"][0] == out["concurrent"][0] and float(out["serial"][2]) > 0.2
    assert out["serial"][1] == "-" and out["concurrent"][1].startswith("simgen-setup")  # the BVH beside the Warp import


def test_bad_setup_switch_is_one_line_before_anything_is_written(monkeypatch, capsys, tmp_path):
    from sim.cli import main

    monkeypatch.setenv("SIMGEN_SETUP", "fast")
    out = tmp_path / "ds"
    assert main(["generate", "--scene", "town", "--frames", "1", "--quiet", "--out", str(out)]) == 2
    assert capsys.readouterr().err == "simgen: error: SIMGEN_SETUP: expected auto, serial or concurrent, got 'fast'\n"
    assert not out.exists()
