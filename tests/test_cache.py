"""The set-up cache (sim.cache): built scenes come back identical, damaged or stale entries are
rebuilt, user-registered scenes and SIMGEN_NO_CACHE bypass it."""
from __future__ import annotations

import numpy as np
import pytest

import sim
from sim import cache
from sim.registry import _SCENES, register_scene
from sim.scene import Instance, MeshData, Part, Prefab, Scene

SCENE = "yard"  # the smallest built-in scene (a scene file); the code path is the one of every factory


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("SIMGEN_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("SIMGEN_NO_CACHE", raising=False)
    return tmp_path / "cache"


def _fingerprint(scene: Scene) -> tuple:
    wm = scene.world_mesh()
    arrays = tuple(np.asarray(getattr(wm, k)).tobytes() for k in
                   ("vertices", "faces", "face_layer", "face_instance", "face_material", "reflectivity",
                    "instance_faces", "instance_vertices"))
    inst = [(i.prefab, i.name, i.pose.tobytes(), i.scale.tobytes(), i.layer, i.material,
             sorted(i.part_layers.items())) for i in scene.instances]
    routes = {k: np.asarray(v).tobytes() for k, v in scene.routes.items()}
    return arrays, inst, routes, scene.summary(), scene.name, scene.seed, sorted(scene.prefabs)


def _entry(seed: int = 3):
    return cache.entry_path("scene", SCENE, {"scene": SCENE, "seed": seed})


def test_cached_scene_equals_cold_build(cache_dir, monkeypatch):
    monkeypatch.setenv("SIMGEN_NO_CACHE", "1")
    cold = sim.load_scene(SCENE, 3)
    assert not cache_dir.exists()  # disabled: nothing written
    monkeypatch.delenv("SIMGEN_NO_CACHE")
    first = sim.load_scene(SCENE, 3)  # builds and stores
    assert _entry().is_file()
    warm = sim.load_scene(SCENE, 3)  # from the file
    assert warm is not first
    assert _fingerprint(cold) == _fingerprint(first) == _fingerprint(warm)
    # a different seed is a different entry, and a different scene
    other = sim.load_scene(SCENE, 4)
    assert _entry(4).is_file() and _entry(4) != _entry(3)
    assert _fingerprint(other)[0] != _fingerprint(cold)[0]


@pytest.mark.parametrize("damage", ["flip", "truncate", "garbage"])
def test_damaged_entry_is_rebuilt(cache_dir, monkeypatch, damage):
    ref = _fingerprint(sim.load_scene(SCENE, 3))
    p = _entry()
    data = bytearray(p.read_bytes())
    if damage == "flip":
        data[len(data) // 2] ^= 0xFF
    elif damage == "truncate":
        data = data[: len(data) // 3]
    else:
        data = bytearray(b"not a cache entry")
    p.write_bytes(bytes(data))
    assert cache.load("scene", SCENE, {"scene": SCENE, "seed": 3}) is None
    again = sim.load_scene(SCENE, 3)
    assert _fingerprint(again) == ref
    # ... and the entry was rewritten whole
    assert isinstance(cache.load("scene", SCENE, {"scene": SCENE, "seed": 3}), Scene)


def test_stale_entry_misses_when_a_source_changes(cache_dir, tmp_path):
    src = tmp_path / "source.py"
    src.write_text("A = 1\n")
    key = {"what": "x"}
    cache.store("test", "x", key, {"value": 1}, [src])
    assert cache.load("test", "x", key) == {"value": 1}
    src.write_text("A = 2\n")
    assert cache.load("test", "x", key) is None
    src.unlink()
    assert cache.load("test", "x", key) is None
    # the manifest of a real scene entry lists the factory's code and the scene files
    sim.load_scene(SCENE, 3)
    body = _entry().read_bytes()[64:]
    n = int.from_bytes(body[:8], "little")
    listed = body[8:8 + n].decode()
    for needle in ("sim/scene.py", "sim/scenefile.py", "scenes/yard.yaml", "assets/"):
        assert needle in listed


def _listed(entry) -> dict:
    import json

    body = entry.read_bytes()[64:]
    n = int.from_bytes(body[:8], "little")
    return json.loads(body[8:8 + n].decode())


def test_scene_manifest_lists_what_the_build_uses(cache_dir, monkeypatch):
    """The scene build no longer uses trimesh (sim.procedural.earcut, templates.npz) nor scipy: their
    METADATA made every scene entry stale on an upgrade of either. Listed now: the libraries a
    fresh process imports for the build, and templates.npz (the primitives' meshes: not listed
    before, so a changed file was not noticed); trimesh again where the process imported it."""
    import subprocess
    import sys
    import types

    code = ("import sys, sim; from sim import cache; sim.load_scene('yard', 3); cache.flush(); "
            "print(sorted(m for m in ('trimesh', 'scipy', 'shapely', 'mapbox_earcut', 'yaml') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**__import__("os").environ, "SIMGEN_CACHE": str(cache_dir)}).stdout
    assert out.split("\n")[-2] == "['mapbox_earcut', 'shapely', 'yaml']"  # what the build imported
    listed = _listed(_entry())
    dists = sorted(p.split("/")[-2].split("-")[0].lower() for p in listed if p.endswith("/METADATA"))
    assert dists == ["mapbox_earcut", "pyyaml", "shapely"]
    assert any(p.endswith("sim/procedural/templates.npz") for p in listed)
    assert isinstance(cache.load("scene", SCENE, {"scene": SCENE, "seed": 3}), Scene)  # a fresh entry hits
    from sim.registry import scene_sources
    monkeypatch.setitem(sys.modules, "trimesh", types.ModuleType("trimesh"))  # a build that imported it
    assert any("/trimesh-" in str(p) and p.name == "METADATA" for p in scene_sources())


def test_user_registered_scene_is_not_cached(cache_dir):
    calls = []

    @register_scene("test_cache_user_scene", "a scene made by user code")
    def _factory(seed: int) -> Scene:
        calls.append(seed)
        s = Scene("test_cache_user_scene", seed)
        v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
        s.add_prefab(Prefab("tri", [Part("main", MeshData(v, np.array([[0, 1, 2]])))], layer="ground"))
        s.add_instance(Instance("tri"))
        return s

    try:
        sim.load_scene("test_cache_user_scene", 0)
        sim.load_scene("test_cache_user_scene", 0)
    finally:
        _SCENES.pop("test_cache_user_scene", None)
    assert calls == [0, 0]
    assert not (cache_dir / "scene").exists()


def test_disable_switches(monkeypatch, tmp_path):
    monkeypatch.setenv("SIMGEN_CACHE", str(tmp_path / "c"))
    monkeypatch.delenv("SIMGEN_NO_CACHE", raising=False)
    assert cache.enabled() and cache.cache_dir() == tmp_path / "c"
    monkeypatch.setenv("SIMGEN_NO_CACHE", "1")
    assert not cache.enabled()
    assert cache.store("test", "x", {}, 1) is None and cache.load("test", "x", {}) is None
    monkeypatch.delenv("SIMGEN_NO_CACHE")
    monkeypatch.setenv("SIMGEN_CACHE", "off")
    assert not cache.enabled()


def test_cached_mujoco_model_equals_fresh_compile(cache_dir, monkeypatch):
    pytest.importorskip("mujoco")
    from sim.backends.mujoco_render.mjcf import compile_scene

    monkeypatch.setenv("SIMGEN_NO_CACHE", "1")
    fresh = compile_scene(sim.load_scene(SCENE, 3), texture_size=16)
    monkeypatch.delenv("SIMGEN_NO_CACHE")
    compile_scene(sim.load_scene(SCENE, 3), texture_size=16)  # stores (written in the background)
    cache.flush()
    assert list((cache_dir / "mjmodel").glob("*.bin"))
    cached = compile_scene(sim.load_scene(SCENE, 3), texture_size=16)  # another scene object: from disk
    assert cached is not fresh and cached.fingerprint == fresh.fingerprint
    for k in ("mesh_vert", "mesh_face", "geom_pos", "geom_quat", "geom_dataid", "mat_rgba", "tex_data"):
        assert np.array_equal(getattr(cached.model, k), getattr(fresh.model, k)), k
    for k in ("geom_layer", "geom_instance", "geom_material", "material_colors"):
        assert np.array_equal(getattr(cached, k), getattr(fresh, k)), k
    assert cached.material_variants == fresh.material_variants


def test_entries_per_kind_are_bounded(cache_dir, monkeypatch):
    monkeypatch.setattr(cache, "MAX_ENTRIES", 3)
    import os
    import time

    paths = []
    for k in range(5):
        paths.append(cache.store("test", f"e{k}", {"k": k}, k, []))
        os.utime(paths[-1], (time.time() - 100 + k, time.time() - 100 + k))  # distinct, increasing mtimes
    left = sorted(p.name for p in (cache_dir / "test").glob("*.bin"))
    assert len(left) == 3 and paths[-1].name in left and paths[0].name not in left
    assert cache.load("test", "e4", {"k": 4}) == 4


def test_entry_of_another_checkout_is_not_found(cache_dir, monkeypatch, tmp_path):
    """Two checkouts share one cache folder: an entry built by the other one (whose own source
    files are unchanged, so its manifest is fresh) must not be returned for this checkout's sources."""
    key = {"scene": SCENE, "seed": 5}
    src = tmp_path / "other_checkout_source.py"
    src.write_text("x = 1\n")
    monkeypatch.setattr(sim, "__file__", str(tmp_path / "other" / "sim" / "__init__.py"))
    cache.store("scene", SCENE, key, "built by the other checkout", [src])
    assert cache.load("scene", SCENE, key) == "built by the other checkout"
    monkeypatch.undo()
    monkeypatch.setenv("SIMGEN_CACHE", str(cache_dir))
    assert cache.load("scene", SCENE, key) is None
