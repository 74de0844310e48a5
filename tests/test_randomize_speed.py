"""The fast paths of domain randomization (issue 15 speed) give what the plain code gives: the
placement surface of a scene with instances appended (extended, not rebuilt), the vectorized
per-material colour draw, the renderer's appearance written straight into MuJoCo's geom
buffer, and the image effects' tone table and in-place fog (bit for bit the per-pixel arithmetic).
Uses test_dataset's mini town."""
import colorsys
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_dataset import make_town  # noqa: E402

from sim.randomize.randomizers import _util as U  # noqa: E402
from sim.randomize.scenario import ScenarioRun, load_scenario  # noqa: E402

PLACE = {"trees": {"type": "scatter", "params": {"prefab": "tree", "count": 6, "region": [-40, -40, 40, 40],
                                                 "route_clearance_m": 1.0, "min_spacing_m": 0.5}},
         "dis": {"type": "distractors", "params": {"count": 5, "route_clearance_m": 1.0, "min_spacing_m": 0.5}}}


def test_extended_surface_equals_a_full_rebuild():
    town = make_town()
    run = ScenarioRun(load_scenario({"randomizers": PLACE}), 4)
    s = town
    on = ("ground", "sidewalk")
    for r in run.scenario.randomizers:
        vals, rng = run.draws(r, (0, 0, 0))
        s, _ = r.scene(s, vals, rng, {"rig": None})
        ext = U.surface_of(s, on)
        assert ext.world is None  # extended from the scene it was placed into, not rebuilt
        assert s._world is None  # ... and the derived scene was never flattened for it
        full = U.Surface(s, on)
        for a in ("lo", "hi", "kind", "obst", "surf"):
            assert np.array_equal(getattr(ext, a), getattr(full, a)), (r.label, a)
        assert ext.region() == U.scene_region(s)
        g = np.random.default_rng(1)
        for xy in g.uniform(-45, 45, (200, 2)):
            assert ext.height(xy) == full.height(xy)
    # a changed scene is not served a stale surface
    s.instances[-1].pose[:3, 3] += 5.0
    s.invalidate()
    s.world_mesh()
    assert U.surface_of(s, on).world is s._world


def test_material_color_equals_per_material_colorsys():
    town = make_town()
    run = ScenarioRun(load_scenario({"randomizers": {"mc": {"type": "material_color", "scope": "frame"}}}), 9)
    r = run.scenario.randomizers[0]
    from sim.sensors.camera import Appearance

    for f in range(5):
        vals, rng = run.draws(r, (f, 0, 0))
        got = dict(r.appearance(Appearance.default(), dict(vals), rng, {"scene": town}).rgb_factors)
        vals, rng = run.draws(r, (f, 0, 0))
        names = [n for n in sorted(town.materials) if n != "default"]
        h, s, v = (r.draw_many(p, rng, len(names)) for p in ("hue_shift", "saturation_scale", "value_scale"))
        for k, nm in enumerate(names):  # the reference: one material at a time
            c = np.asarray(town.materials[nm].color[:3], float)
            hh, ss, vv = colorsys.rgb_to_hsv(*c)
            new = np.asarray(colorsys.hsv_to_rgb((hh + h[k]) % 1.0, min(ss * s[k], 1.0), min(vv * v[k], 1.0)))
            want = np.clip(np.where(c > 1e-3, new / np.maximum(c, 1e-3), 1.0 + (new - c)), 0.0, 3.0)
            assert np.asarray(got[nm]).tobytes() == want.tobytes(), nm


def test_set_appearance_buffer_write_equals_per_geom_loop():
    pytest.importorskip("mujoco")
    from sim.backends.mujoco_render import MujocoRenderer
    from sim.sensors.camera import Appearance, CameraSpec

    town = make_town()
    try:
        r = MujocoRenderer(town, CameraSpec("cam", 32, 24, fovy_deg=60.0), Appearance.default())
    except Exception as e:  # pragma: no cover  (no OpenGL here)
        pytest.skip(f"no renderer: {e}")
    try:
        if r._raw is None:
            pytest.skip("geom buffer layout not recognised: the loop is the only path")
        run = ScenarioRun(load_scenario({"randomizers": {"mc": {"type": "material_color", "scope": "frame"},
                                                         "ic": {"type": "instance_color", "scope": "frame"}}}), 2)
        for f in range(3):
            app = run.appearance(Appearance.default(), (f, 0, 0), {"scene": town}, {})
            r.set_appearance(app)
            fast = [(np.array(g.rgba), int(g.matid)) for g in r._geoms]
            raw, r._raw = r._raw, None
            try:
                for g in r._geoms:
                    g.rgba[:] = 0
                    g.matid = -5
                r.set_appearance(app)
                slow = [(np.array(g.rgba), int(g.matid)) for g in r._geoms]
            finally:
                r._raw = raw
            assert len(fast) == len(slow) > 0
            for (a, ma), (b, mb) in zip(fast, slow):
                assert a.tobytes() == b.tobytes() and ma == mb
    finally:
        r.close()


def test_world_mesh_equals_its_parts_flattened_one_by_one():
    """Scene.world_mesh (pose @ S once per instance, per-face tables by np.repeat) against the
    plain per-part loop over iter_parts."""
    town = make_town()
    run = ScenarioRun(load_scenario({"randomizers": {**PLACE, "vs": {"type": "vehicle_shape"}}}), 5)
    derived, _ = run.derive(town, None, (0, 0, 0), {}, {})
    for s in (town, derived):
        s.invalidate()
        wm = s.world_mesh()
        mats = sorted(s.materials)
        v, f, lay, ins, mat = [], [], [], [], []
        nv = 0
        for iid, inst, part, T in s.iter_parts():
            m = part.mesh.transformed(T)
            v.append(m.vertices)
            f.append(m.faces + nv)
            nv += len(m.vertices)
            lay += [s.layers.id_of(s.part_layer(inst, part))] * m.n_faces
            ins += [iid] * m.n_faces
            mat += [mats.index(s.part_material(inst, part))] * m.n_faces
        assert wm.vertices.tobytes() == np.concatenate(v).astype(np.float32).tobytes()
        assert wm.faces.tobytes() == np.concatenate(f).astype(np.int32).tobytes()
        assert wm.face_layer.tolist() == lay and wm.face_instance.tolist() == ins and wm.face_material.tolist() == mat
        for k, i in enumerate(s.instances):
            f0, f1 = wm.instance_faces[k]
            assert set(wm.face_instance[f0:f1].tolist()) <= {k + 1}


def test_procedural_textures_come_back_identical_from_the_set_up_cache(tmp_path, monkeypatch):
    from sim.backends.mujoco_render import textures as T

    monkeypatch.setenv("SIMGEN_CACHE", str(tmp_path))
    monkeypatch.delenv("SIMGEN_NO_CACHE", raising=False)
    monkeypatch.setattr(T, "_DISK", {})
    monkeypatch.setattr(T, "_DIRTY", set())
    want = {(n, v): T._make_texture(n, v, 16) for n in ("brick", "noise", "my_facade") for v in range(3)}
    T.procedural_texture.cache_clear()
    try:
        for (n, v), img in want.items():
            assert T.procedural_texture(n, v, 16).tobytes() == img.tobytes()
        T.flush_texture_cache()
        assert list(tmp_path.glob("textures/*.bin"))
        monkeypatch.setattr(T, "_DISK", {})  # a new process: everything read back from the entry
        T.procedural_texture.cache_clear()
        made = []
        monkeypatch.setattr(T, "_make_texture", lambda *a: made.append(a))
        for (n, v), img in want.items():
            got = T.procedural_texture(n, v, 16)
            assert got.dtype == np.uint8 and got.tobytes() == img.tobytes()
        assert made == []
    finally:
        T.procedural_texture.cache_clear()


def test_reused_gl_context_renders_what_a_fresh_one_renders(monkeypatch):
    """A closed renderer hands its (emptied) GL context to the next renderer of the same size on
    the main thread (sim.backends.gl.acquire_context): same pixels, labels and depth as a fresh
    context, for another scene and camera too; the idle pool stays bounded; contexts closed
    off the main thread are freed, not kept."""
    pytest.importorskip("mujoco")
    import threading

    from sim.backends import gl
    from sim.backends.mujoco_render import MujocoRenderer
    from sim.sensors.camera import Appearance, CameraSpec

    town = make_town()
    run = ScenarioRun(load_scenario({"randomizers": {**PLACE, "vs": {"type": "vehicle_shape"}}}), 5)
    derived, _ = run.derive(town, None, (0, 0, 0), {}, {})
    P = np.eye(4)
    P[:3, 3] = [-20.0, 1.0, 2.0]
    specs = (CameraSpec("cam", 32, 24, fovy_deg=60.0), CameraSpec("cam", 32, 24, fovy_deg=75.0))

    def frames(scene, spec):
        r = MujocoRenderer(scene, spec, Appearance.default())
        try:
            f = r.render(P, rgb=True, depth=True, segmentation=True)
            return r._ctx, [f.rgb.tobytes(), f.depth.tobytes(), f.semantic.tobytes(), f.instance.tobytes()]
        finally:
            r.close()

    monkeypatch.setattr(gl, "_IDLE", {})
    monkeypatch.setattr(gl, "_IDLE_MAX", 0)  # every renderer on a fresh context: the reference
    try:
        want = [frames(s, c)[1] for s, c in ((town, specs[0]), (derived, specs[1]), (town, specs[0]))]
    except Exception as e:  # pragma: no cover  (no OpenGL here)
        pytest.skip(f"no renderer: {e}")
    assert gl._IDLE == {} or all(not v for v in gl._IDLE.values())
    monkeypatch.setattr(gl, "_IDLE_MAX", 2)
    ctxs = []
    for (s, c), w in zip(((town, specs[0]), (derived, specs[1]), (town, specs[0])), want):
        ctx, got = frames(s, c)
        ctxs.append(ctx)
        assert got == w
    assert ctxs[0] is ctxs[1] is ctxs[2]  # one context served all three
    assert sum(len(v) for v in gl._IDLE.values()) == 1
    # a renderer closed off the main thread frees its context
    box = []
    t = threading.Thread(target=lambda: box.append(frames(town, specs[0])))
    t.start()
    t.join()
    assert box and box[0][1] == want[0]
    assert sum(len(v) for v in gl._IDLE.values()) == 1 and box[0][0] is not ctxs[0]
    gl.free_idle_contexts()
    assert all(not v for v in gl._IDLE.values())


def test_fast_embree_geometry_gives_embreex_triangle_mesh_hits(monkeypatch):
    """sim.backends._embree_fast fills Embree's buffers with numpy copies: every hit (face, t,
    u, v, normal) equals embreex's TriangleMesh on the same mesh; the caster's cast is the same
    either way; it declines (and the caller falls back) for a committed scene, an object of
    another layout, bad indices or when switched off."""
    pytest.importorskip("embreex")
    from embreex import rtcore_scene as rtcs
    from embreex.mesh_construction import TriangleMesh

    from sim.backends import _embree_fast as E
    from sim.backends.embree_raycast import EmbreeRaycaster

    town = make_town()
    wm = town.world_mesh()
    V = np.ascontiguousarray(wm.vertices, np.float32)
    F = np.ascontiguousarray(wm.faces, np.int32)
    g = np.random.default_rng(3)
    lo, hi = V.min(0), V.max(0)
    o = g.uniform(lo, hi, (20000, 3)).astype(np.float32)
    d = g.normal(size=(20000, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ref = rtcs.EmbreeScene()
    TriangleMesh(ref, V, F)
    fast = rtcs.EmbreeScene()
    if not E.add_triangle_mesh(fast, V, F):
        pytest.skip("the Embree library embreex loaded was not found")
    a, b = ref.run(o, d, output=1), fast.run(o, d, output=1)
    assert (a["primID"] >= 0).sum() > 1000
    for k in ("primID", "geomID", "tfar", "u", "v", "Ng"):
        assert np.array_equal(a[k], b[k]), k
    assert not E.add_triangle_mesh(fast, V, F)  # committed by run: declined
    assert not E.add_triangle_mesh(object(), V, F)
    bad = F.copy()
    bad[0, 0] = len(V)
    assert not E.add_triangle_mesh(rtcs.EmbreeScene(), V, bad)
    casts = []
    for on in (True, False):
        monkeypatch.setattr(E, "enabled", on)
        c = EmbreeRaycaster(town, threads=1)
        h = c.cast_rays(o, d, 200.0)
        casts.append((h.t.tobytes(), h.face.tobytes(), h.normal.tobytes(), h.layer.tobytes(), h.instance.tobytes()))
        c.close()
    assert casts[0] == casts[1]


def test_face_normals_equal_numpy_cross_and_norm():
    """sim.backends._common.face_normals (component products in np.cross's order) against the
    plain np.cross / np.linalg.norm formula, bit for bit, degenerate faces and wide scales included."""
    from sim.backends._common import face_normals

    g = np.random.default_rng(5)
    V = (g.normal(size=(3000, 3)) * g.choice([1e-6, 1.0, 1e4], (3000, 1))).astype(np.float32)
    F = g.integers(0, 3000, (50000, 3)).astype(np.int32)
    F[:50, 1] = F[:50, 0]  # two equal corners
    F[50:100] = F[50:100, :1]  # a point
    tri = V[F].astype(np.float64)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    want = np.where(ln > 0, n / np.where(ln > 0, ln, 1.0), 0.0).astype(np.float32)
    got = face_normals(V, F)
    assert got.dtype == np.float32 and got.tobytes() == want.tobytes()
    assert np.all(got[:100] == 0)


def test_procedural_texture_mean_is_kept_only_for_the_same_texture(monkeypatch):
    """mjcf._procedural_mean (the material colour's texture mean, kept across compiles) equals the
    array's mean, and is recomputed when procedural_texture serves another array."""
    from sim.backends.mujoco_render import mjcf

    monkeypatch.setattr(mjcf, "_MEANS", {})
    want = float(mjcf.procedural_texture("brick", 1, 16).mean())
    assert mjcf._procedural_mean("brick", 1, 16) == want
    assert mjcf._procedural_mean("brick", 1, 16) == want
    other = np.full((16, 16, 3), 7, np.uint8)
    monkeypatch.setattr(mjcf, "procedural_texture", lambda n, v, s: other)
    assert mjcf._procedural_mean("brick", 1, 16) == 7.0


def _prepare_mesh_reference(md, T, uv_scale):
    """The MuJoCo mesh arrays as mjcf made them before the fused transform: MeshData.transformed,
    np.linalg.norm / np.linalg.det, box UVs by fancy indexing."""
    t = md.transformed(T)
    tri = t.vertices[t.faces]
    cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    if 0.5 * np.linalg.norm(cr, axis=1).sum() < 1e-10:
        return None, None, None, None, t.n_faces
    v = t.vertices
    if len(v) < 4:
        v = np.vstack([v, v[0] + 1e-6 * np.eye(3)[: 4 - len(v)]])
    tc = ftc = None
    if uv_scale is not None:
        if t.uv is not None:
            tc, ftc = t.uv.astype(np.float32).ravel(), t.faces.astype(np.int32).ravel()
        else:
            axis = np.argmax(np.abs(cr), axis=1)
            rows, cols = np.arange(len(t.faces))[:, None], np.arange(3)[None, :]
            uu = tri[rows, cols, np.where(axis == 0, 1, 0)[:, None]]
            vv = tri[rows, cols, np.where(axis == 2, 1, 2)[:, None]]
            tc = (np.stack([uu, vv], axis=-1).reshape(-1, 2) * uv_scale).astype(np.float32).ravel()
            ftc = np.arange(3 * t.n_faces, dtype=np.int32)
    return v.astype(np.float32).ravel(), t.faces.astype(np.int32).ravel(), tc, ftc, t.n_faces


def test_fused_mesh_preparation_equals_transform_then_prepare():
    """mjcf._prepare_mesh with the transform fused in (cofactor determinant, no MeshData copy,
    box UVs by masked copies) gives the arrays of the plain formulation byte for byte: rotations,
    non-uniform and mirroring scales, a singular scale, a 3-vertex and a zero-area mesh, with
    and without UVs."""
    from sim.backends.mujoco_render import mjcf
    from sim.scene import MeshData
    from sim.transforms import rot_rpy

    g = np.random.default_rng(11)
    meshes = [MeshData(g.normal(size=(60, 3)) * 3, g.integers(0, 60, (120, 3))),
              MeshData(g.normal(size=(40, 3)), g.integers(0, 40, (70, 3)), g.random((40, 2))),
              MeshData(np.eye(3), [[0, 1, 2]]),
              MeshData(np.zeros((4, 3)), [[0, 1, 2], [1, 2, 3]])]
    scales = [(1, 1, 1), (0.7, 1.3, 2.0), (-1, 1, 1), (1.2, -0.8, -1.5), (1, 0, 1), (1e-4, 1e3, 1)]
    n = 0
    for md in meshes:
        for s in scales:
            for _ in range(3):
                T = np.eye(4)
                T[:3, :3] = rot_rpy(*g.uniform(-np.pi, np.pi, 3)) @ np.diag(s)
                T[:3, 3] = g.normal(size=3) * 10
                for uv in (None, 0.37):
                    got, want = mjcf._prepare_mesh(md, uv, T), _prepare_mesh_reference(md, T, uv)
                    assert got[4] == want[4]
                    for a, b in zip(got[:4], want[:4]):
                        assert (a is None) == (b is None)
                        if a is not None:
                            assert a.dtype == b.dtype and a.tobytes() == b.tobytes()
                    n += got[0] is not None
    assert n > 100
    R = g.normal(size=(2000, 3, 3)) * g.choice([1e-5, 1.0, 1e5], (2000, 1, 1))
    R[:200, 2] = R[:200, 0] + R[:200, 1]  # singular: the sign comes from numpy's det
    R[200:220] = 0
    assert [mjcf._det3(r) < 0 for r in R] == [np.linalg.det(r) < 0 for r in R]


def test_derive_takes_up_the_placement_check_and_gives_the_same_scene():
    """ScenarioRun.derive starts from the scene check_placements made for that iteration (same
    base scene, rig and draws): the derived scene and its records equal a fresh run's, the
    placement hooks are not run again, and another base scene or iteration is not served it."""
    town = make_town()
    sc = load_scenario({"randomizers": {**PLACE, "refl": {"type": "reflectivity", "scope": "iteration"}}})
    calls = []
    for r in sc.randomizers:
        if r.group == "placement":
            f = r.scene
            object.__setattr__(r, "scene", lambda *a, f=f, lab=r.label: (calls.append(lab), f(*a))[1])

    def fingerprint(s):
        return ([(i.name, i.prefab, i.pose.tobytes(), i.scale.tobytes(), i.layer, i.material,
                  sorted(i.part_materials.items())) for i in s.instances],
                sorted((k, m.reflectivity, m.color) for k, m in s.materials.items()), sorted(s.prefabs))

    fresh_rec: dict = {}
    fresh, _ = ScenarioRun(sc, 4).derive(town, None, (0, 2, 0), {}, fresh_rec)
    n_fresh = len(calls)
    run = ScenarioRun(sc, 4)
    run.check_placements(town, None, [(48, 2, 0), (72, 3, 0)], {})
    calls.clear()
    rec: dict = {}
    got, _ = run.derive(town, None, (0, 2, 0), {}, rec)
    assert calls == [] and n_fresh == 2  # the placements came from the check
    assert rec == fresh_rec and list(rec) == list(fresh_rec)
    assert fingerprint(got) == fingerprint(fresh)
    assert len(run._placed) == 1  # iteration 3's is still kept; iteration 2's was used once
    run.derive(town, None, (0, 2, 0), {}, {})
    assert calls == ["trees", "dis"]  # ... so a second derive of it runs the hooks
    calls.clear()
    run.derive(make_town(), None, (0, 3, 0), {}, {})  # another (equal) base scene: not served it
    assert calls == ["trees", "dis"] and len(run._placed) == 1


def test_placement_checks_of_traversals_at_one_scope_index_are_each_taken_up():
    """generate-placerec checks every traversal's placements at iteration 0 (the same scope
    indices) with its own env and rig: each traversal's derive is served its own check (the
    cache held only the last one, so the others ran the placement hooks twice), and equals a
    fresh derive."""
    town = make_town()
    sc = load_scenario({"randomizers": PLACE})
    calls = []
    for r in sc.randomizers:
        f = r.scene
        object.__setattr__(r, "scene", lambda *a, f=f, lab=r.label: (calls.append(lab), f(*a))[1])
    run = ScenarioRun(sc, 4)
    envs = [{"route": None} for _ in range(3)]
    for t, env in enumerate(envs):
        run.check_placements(town, None, [(0, 0, t)], env)
    calls.clear()
    for t, env in enumerate(envs):
        rec: dict = {}
        got, _ = run.derive(town, None, (0, 0, t), env, rec)
        fresh_rec: dict = {}
        n = len(calls)
        fresh, _ = ScenarioRun(sc, 4).derive(town, None, (0, 0, t), env, fresh_rec)
        assert len(calls) == n + 2  # the fresh one ran both placements ...
        assert rec == fresh_rec
        assert [(i.name, i.pose.tobytes()) for i in got.instances] == [(i.name, i.pose.tobytes()) for i in fresh.instances]
        del calls[n:]
    assert calls == []  # ... the checked run none


def test_copied_draws_equal_deepcopy_and_share_nothing_mutable():
    """ScenarioRun's draw cache copies values with _copy_values: equal to copy.deepcopy's copy
    (same types), and changing the copy's lists or dicts leaves the kept values as they were."""
    import copy

    from hypothesis import given, settings
    from hypothesis import strategies as st

    from sim.randomize.scenario import _copy_values

    leaves = st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=4)
    values = st.recursive(leaves, lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=3), c, max_size=4)
                          | st.tuples(c, c), max_leaves=20)

    def mutate(v):
        if isinstance(v, dict):
            for x in v.values():
                mutate(x)
            v["__new"] = 1
        elif isinstance(v, list):
            for x in v:
                mutate(x)
            v.append("__new")
        elif isinstance(v, tuple):
            for x in v:
                mutate(x)

    @settings(max_examples=200, deadline=None)
    @given(st.dictionaries(st.text(max_size=5), values, max_size=6))
    def check(d):
        ref = copy.deepcopy(d)
        got = _copy_values(d)
        assert got == ref and repr(got) == repr(ref)
        mutate(got)
        assert d == ref and repr(d) == repr(ref)

    check()


def _camera_effects_per_pixel(rgb, values, rng, draw_wb):
    """camera_effects' image arithmetic written per pixel, as it was before the tone table."""
    import io

    from PIL import Image

    from sim.randomize.randomizers.camera import _blur

    wb = 1.0 + draw_wb(rng)
    angle = rng.uniform(0, np.pi)
    out = []
    for img in rgb:
        x = img.astype(np.float32) / 255.0
        x = x * (2.0 ** values["exposure_ev"]) * wb.astype(np.float32)
        x = np.clip(x, 0, 1) ** (1.0 / values["gamma"])
        x = _blur(x * 255.0, values["blur_px"], angle)
        if values["noise_std"] > 0:
            x = x + rng.normal(0, values["noise_std"], x.shape).astype(np.float32)
        x = np.clip(np.rint(x), 0, 255).astype(np.uint8)
        if values["jpeg_quality"] < 100:
            buf = io.BytesIO()
            Image.fromarray(x).save(buf, format="JPEG", quality=int(values["jpeg_quality"]))
            x = np.asarray(Image.open(io.BytesIO(buf.getvalue())).convert("RGB"))
        out.append(x)
    return np.stack(out)


def test_camera_effects_tone_table_equals_the_per_pixel_arithmetic():
    from sim.randomize.randomizers.camera import CameraEffects, _tone_table
    from sim.sensors.camera import CameraSpec, Frames

    fx = CameraEffects()
    g = np.random.default_rng(7)
    levels = np.arange(256, dtype=np.uint8)
    for case in range(60):
        values = {"exposure_ev": float(g.uniform(-3, 3)), "gamma": float(g.uniform(0.3, 3.0)),
                  "blur_px": float(g.choice([0, 1, 2, 3, 5, 8])), "noise_std": float(g.choice([0, g.uniform(0, 9)])),
                  "jpeg_quality": int(g.choice([100, int(g.integers(20, 100))]))}
        if case == 0:  # the edges: levels clipped at both ends, no effect but the tone curve
            values.update(exposure_ev=2.5, gamma=1.0, blur_px=0, noise_std=0.0, jpeg_quality=100)
        h, w = (int(g.integers(1, 40)), int(g.integers(1, 40))) if case % 3 else (17, 23)
        rgb = g.integers(0, 256, (int(g.integers(1, 3)), h, w, 3), dtype=np.uint8)
        rgb[0, 0, 0] = (0, 128, 255)
        seed = int(g.integers(1 << 31))
        frames = Frames(CameraSpec("t", w, h, fovy_deg=60), np.tile(np.eye(4), (len(rgb), 1, 1)), rgb=rgb.copy())
        got = fx.image(frames, dict(values), np.random.default_rng(seed), {})
        assert np.array_equal(frames.rgb, rgb)  # (the rendered frames are not written to)
        want = _camera_effects_per_pixel(rgb, values, np.random.default_rng(seed),
                                         lambda r: fx.draw_many("white_balance", r, 3))
        assert got.rgb.dtype == np.uint8 and np.array_equal(got.rgb, want), (case, values)
        # the table itself is the per-pixel arithmetic of every level (a full 256-level image)
        wb = 1.0 + fx.draw_many("white_balance", np.random.default_rng(seed), 3)
        x = np.repeat(levels[:, None], 3, 1).astype(np.float32) / 255.0
        x = x * (2.0 ** values["exposure_ev"]) * wb.astype(np.float32)
        x = (np.clip(x, 0, 1) ** (1.0 / values["gamma"])) * 255.0
        assert np.array_equal(_tone_table(values["exposure_ev"], wb, values["gamma"]).T.view(np.uint32),
                              x.view(np.uint32))


def test_fog_in_place_equals_the_blend_formula():
    from types import SimpleNamespace

    from sim.randomize.randomizers.lighting import Fog
    from sim.sensors.camera import CameraSpec, Frames

    fog = Fog()
    g = np.random.default_rng(3)
    for case in range(30):
        n, h, w = int(g.integers(1, 3)), int(g.integers(1, 30)), int(g.integers(1, 30))
        rgb = g.integers(0, 256, (n, h, w, 3), dtype=np.uint8)
        depth = np.where(g.random((n, h, w)) < 0.2, 0.0, g.uniform(0.1, 300, (n, h, w))).astype(np.float32)
        dens = float(g.choice([0.004, 0.012, 0.03, g.uniform(0, 1)]))
        hor_rgb = tuple(g.random(3)) if case % 2 else None
        env = {"appearance": SimpleNamespace(sky_horizon=hor_rgb)} if hor_rgb else {}
        frames = Frames(CameraSpec("t", w, h, fovy_deg=60), np.tile(np.eye(4), (n, 1, 1)), rgb=rgb.copy(), depth=depth)
        got = fog.image(frames, {"density": dens}, None, env)
        hor = np.asarray(hor_rgb or (0.72, 0.83, 0.95), np.float32) * 255.0
        t = np.where(depth > 0, np.exp(-dens * depth), 0.0)[..., None]
        want = np.clip(np.rint(rgb.astype(np.float32) * t + hor * (1.0 - t)), 0, 255).astype(np.uint8)
        assert np.array_equal(got.rgb, want), case
        assert np.array_equal(frames.rgb, rgb) and got.depth is depth
