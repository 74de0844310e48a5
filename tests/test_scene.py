"""Scene model: layer inheritance, materials, scene files, scatter, validation."""
import textwrap

import numpy as np
import pytest

import sim
from sim.errors import ConfigError
from sim.scene import Instance, Material, Part, Prefab, Scene
from sim.scenefile import load_scene_file
from sim.procedural.primitives import box_mesh


def two_part_scene() -> Scene:
    s = Scene("t", 0)
    s.add_material(Material("bark", (0.4, 0.3, 0.2, 1), 0.2))
    s.add_material(Material("leaf", (0.1, 0.6, 0.1, 1), 0.4))
    s.add_prefab(Prefab("tree", [Part("trunk", box_mesh((0.3, 0.3, 2), (0, 0, 1)), layer="tree_trunk", material="bark"),
                                 Part("canopy", box_mesh((2, 2, 2), (0, 0, 3)))],
                        layer="tree_canopy", material="leaf"))
    return s


def test_layer_inheritance_prefab_part_instance():
    s = two_part_scene()
    a = s.add_instance(Instance("tree"))
    b = s.add_instance(Instance("tree", layer="vegetation"))
    c = s.add_instance(Instance("tree", part_layers={"trunk": "pole"}))
    wm = s.world_mesh()
    L = s.layers.id_of

    def layers_of(iid, part_index):
        f0, f1 = wm.instance_faces[iid - 1]
        n_trunk = s.prefabs["tree"].parts[0].mesh.n_faces
        sl = slice(f0, f0 + n_trunk) if part_index == 0 else slice(f0 + n_trunk, f1)
        return set(wm.face_layer[sl].tolist())

    assert layers_of(a, 0) == {L("tree_trunk")} and layers_of(a, 1) == {L("tree_canopy")}
    # the instance override applies to parts without their own layer, the trunk keeps its own
    assert layers_of(b, 0) == {L("tree_trunk")} and layers_of(b, 1) == {L("vegetation")}
    # a per-part instance override wins over the part's own layer
    assert layers_of(c, 0) == {L("pole")} and layers_of(c, 1) == {L("tree_canopy")}
    assert set(wm.face_instance.tolist()) == {1, 2, 3}


def test_world_mesh_transforms_and_reflectivity():
    s = two_part_scene()
    T = sim.pose_matrix((10, 5, 0), (0, 0, 90))
    s.add_instance(Instance("tree", pose=T, scale=2.0))
    wm = s.world_mesh()
    # canopy box centre at (0,0,3) scaled by 2 -> (0,0,6), then rotated/translated
    n_trunk = s.prefabs["tree"].parts[0].mesh.n_faces
    canopy = wm.vertices[wm.faces[n_trunk:]].reshape(-1, 3)
    assert np.allclose(canopy.mean(0), [10, 5, 6], atol=1e-5)
    refl = wm.face_reflectivity
    assert np.allclose(refl[:n_trunk], 0.2) and np.allclose(refl[n_trunk:], 0.4)


def test_material_validation():
    with pytest.raises(ConfigError, match="reflectivity"):
        Material("x", reflectivity=1.5)
    with pytest.raises(ConfigError, match="color"):
        Material("x", color=(2, 0, 0))


def test_unknown_layer_names_field():
    s = two_part_scene()
    with pytest.raises(ConfigError, match=r"instances.*layer.*unknown layer 'nope'"):
        s.add_instance(Instance("tree", layer="nope"))


def test_nan_pose_rejected():
    s = two_part_scene()
    T = np.eye(4)
    T[0, 3] = np.nan
    with pytest.raises(ConfigError, match="NaN"):
        s.add_instance(Instance("tree", pose=T))


SCENE = """
name: yard
library: none
layers: [{name: puddle, color: [10, 20, 200]}]
materials: {steel: {color: [0.6, 0.6, 0.65], reflectivity: 0.8}}
prefabs:
  lamp:
    layer: pole
    material: steel
    parts:
      post: {generator: cylinder, params: {radius: 0.1, height: 4}}
      light: {generator: box, params: {size: [0.4, 0.4, 0.2]}, position: [0, 0, 4], layer: sign}
  ground: {generator: plane, params: {size: [60, 60]}, layer: ground}
  pool: {generator: box, params: {size: [2, 2, 0.1]}, layer: puddle}
instances:
  - {prefab: ground}
  - {prefab: pool, position: [5, 5, 0]}
  - {prefab: lamp, position: [3, 0, 0], yaw_deg: 45}
  - {prefab: lamp, matrix: [[1,0,0,-3],[0,1,0,0],[0,0,1,0],[0,0,0,1]], layer: tree_canopy}
scatter:
  - prefabs: {lamp: 1}
    count: 12
    region: {polygon: [[-25, -25], [25, -25], [25, 25], [-25, 25]]}
    exclude: [{box: [-6, -6, 6, 6]}]
    min_spacing: 4
    seed: 3
routes: {loop: [[-20, -20], [20, -20], [20, 20], [-20, 20]]}
"""


def write(tmp_path, text, name="scene.yaml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def test_scene_file_and_scatter(tmp_path):
    p = write(tmp_path, SCENE)
    s = load_scene_file(p, seed=0)
    assert len(s.instances) == 4 + 12
    assert "puddle" in s.layers
    xy = np.array([i.pose[:2, 3] for i in s.instances[4:]])
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(xy)) * 1e9
    assert d.min() >= 4.0
    assert np.all(np.abs(xy) <= 25) and not np.any(np.all(np.abs(xy) < 6, axis=1))
    assert s.routes["loop"].shape == (4, 3)
    wm = s.world_mesh()
    lamp4 = s.instances[3]
    assert s.part_layer(lamp4, s.prefabs["lamp"].part("post")) == "tree_canopy"
    assert s.part_layer(lamp4, s.prefabs["lamp"].part("light")) == "sign"
    # same seed: same scene; other seed: other scatter
    s2 = load_scene_file(p, seed=0)
    assert np.array_equal(wm.vertices, s2.world_mesh().vertices)
    s3 = load_scene_file(p, seed=1)
    assert not np.array_equal(wm.vertices, s3.world_mesh().vertices)


def test_mesh_file_prefab(tmp_path):
    import trimesh

    trimesh.creation.box(extents=(1, 2, 3)).export(tmp_path / "crate.obj")
    p = write(tmp_path, """
        library: none
        prefabs: {crate: {mesh: crate.obj, layer: crate}}
        instances: [{prefab: crate, position: [0, 0, 1.5]}]
    """)
    s = load_scene_file(p)
    wm = s.world_mesh()
    assert wm.n_faces == 12
    assert np.allclose(wm.vertices.min(0), [-0.5, -1, 0]) and np.allclose(wm.vertices.max(0), [0.5, 1, 3])


@pytest.mark.parametrize("text, match", [
    ("library: none\nprefabs: {a: {generator: box, layer: nosuchlayer}}\n", r"prefabs\.a\.layer.*unknown layer 'nosuchlayer'"),
    ("library: none\nprefabs: {a: {mesh: missing.obj}}\n", r"prefabs\.a\.mesh.*mesh file not found"),
    ("library: none\nprefabs: {a: {generator: box}}\ninstances: [{prefab: a, position: [0, .nan, 0]}]\n",
     r"instances\[0\]\.position\[1\]: expected a finite .*, got \.nan"),
    ("library: none\nprefabs: [a, b\n", r"malformed YAML: line"),
    ("library: none\nprefabz: {}\n", r"scene.yaml: prefabz: expected one of the fields .*, got an unknown field 'prefabz'"),
    ("library: none\nprefabs: {a: {generator: box}}\ninstances: [{prefab: b}]\n", r"instances\[0\]\.prefab.*unknown prefab 'b'"),
    ("library: none\nprefabs: {a: {generator: nosuch}}\n", r"unknown generator 'nosuch'"),
    ("library: none\nprefabs: {a: {generator: box}}\nscatter: [{prefabs: [a], count: 50, region: {box: [0, 0, 2, 2]}, min_spacing: 5}]\n",
     r"scatter\[0\]\.count: expected at most 1 instances .*, got 50"),
    ("library: none\nmaterials: {m: {reflectivity: 3}}\n", r"materials\.m\.reflectivity"),
])
def test_bad_scene_files_name_file_and_field(tmp_path, text, match):
    p = write(tmp_path, text)
    with pytest.raises(ConfigError, match=match) as e:
        load_scene_file(p)
    assert str(p) in str(e.value) and "\n" not in str(e.value)


def test_load_scene_unknown_name():
    with pytest.raises(ConfigError, match="expected a built-in scene"):
        sim.load_scene("no-such-scene")


def test_pure_modules_do_not_import_backends():
    import subprocess
    import sys

    code = ("import sys, sim, sim.scene, sim.scenefile, sim.sensors, sim.layers; "
            "bad = [m for m in ('warp', 'mujoco', 'torch', 'embreex', 'open3d') if m in sys.modules]; "
            "print(','.join(bad)); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, f"heavy backends imported at import time: {r.stdout} {r.stderr}"


def test_trainers_never_import_the_ray_caster_or_renderer():
    """segmentation/ and placerec/ read data through sim.dataset only (one direction of imports)."""
    import subprocess
    import sys

    code = ("import importlib, pkgutil, sys, segmentation, placerec\n"
            "for pkg in (segmentation, placerec):\n"
            "    for m in pkgutil.iter_modules(pkg.__path__):\n"
            "        importlib.import_module(pkg.__name__ + '.' + m.name)\n"
            "bad = [m for m in sys.modules if m.startswith('sim.backends') or m in ('warp', 'mujoco', 'embreex')]\n"
            "print(','.join(bad)); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, f"trainer modules import backends: {r.stdout} {r.stderr[-2000:]}"
