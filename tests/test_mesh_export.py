"""Scene mesh export: PLY / OBJ / GLB keep faces, layers and instances; read back two ways."""
from __future__ import annotations

import json
import re
import struct

import numpy as np
import pytest
import trimesh

import sim
from sim.golden import primitive_scene
from sim.io import export_scene_mesh
from sim.scene import Instance


@pytest.fixture()
def scene():
    s = primitive_scene()
    # a second tree with a name containing a space and an overridden canopy layer
    s.add_instance(Instance("tree", sim.pose_from_xyzyaw(-6.0, 7.0, 0.0), name="old tree",
                            part_layers={"canopy": "vegetation"}))
    return s


# -- a tiny independent PLY reader (binary little-endian, no trimesh) -------------------------
_PLY_TYPES = {"char": "i1", "uchar": "u1", "short": "<i2", "ushort": "<u2", "int": "<i4", "uint": "<u4",
              "float": "<f4", "double": "<f8"}


def read_ply(path):
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    lines = data[:end].decode("ascii").splitlines()
    assert lines[0] == "ply" and lines[1] == "format binary_little_endian 1.0"
    elements, comments = [], []
    for ln in lines[2:]:
        t = ln.split()
        if t[0] == "comment":
            comments.append(ln[8:])
        elif t[0] == "element":
            elements.append((t[1], int(t[2]), []))
        elif t[0] == "property":
            if t[1] == "list":
                assert t[2] == "uchar"
                elements[-1][2].append((t[4], "u1", _PLY_TYPES[t[3]]))
            else:
                elements[-1][2].append((t[2], _PLY_TYPES[t[1]], None))
    out, off = {}, end
    for name, count, props in elements:
        fields = []
        for pname, dt, item in props:
            if item is None:
                fields.append((pname, dt))
            else:  # fixed-length triangle lists
                fields += [(pname + "_n", dt), (pname, item, (3,))]
        dtype = np.dtype(fields)
        out[name] = np.frombuffer(data, dtype, count, off)
        off += dtype.itemsize * count
    assert off == len(data), "trailing bytes"
    return out, comments


def test_ply_roundtrip(tmp_path, scene):
    wm = scene.world_mesh()
    p = export_scene_mesh(scene, tmp_path / "scene.ply")
    el, comments = read_ply(p)
    np.testing.assert_array_equal(np.column_stack([el["vertex"][k] for k in "xyz"]), wm.vertices)
    f = el["face"]
    assert len(f) == wm.n_faces and np.all(f["vertex_indices_n"] == 3)
    np.testing.assert_array_equal(f["vertex_indices"], wm.faces)
    np.testing.assert_array_equal(f["layer"], wm.face_layer)
    np.testing.assert_array_equal(f["instance"], wm.face_instance)
    np.testing.assert_array_equal(np.column_stack([f["red"], f["green"], f["blue"]]),
                                  scene.layers.palette()[wm.face_layer])
    assert f"layer {scene.layers.id_of('vegetation')} vegetation 152 251 152" in comments
    assert f"instance {len(scene.instances)} old_tree" in comments
    # and trimesh reads the same file
    m = trimesh.load(p, process=False)
    assert len(m.faces) == wm.n_faces
    np.testing.assert_array_equal(m.faces, wm.faces)
    raw = m.metadata["_ply_raw"]["face"]["data"]
    np.testing.assert_array_equal(raw["layer"], wm.face_layer)
    np.testing.assert_array_equal(raw["instance"], wm.face_instance)


def test_obj_roundtrip(tmp_path, scene):
    wm = scene.world_mesh()
    p = export_scene_mesh(scene, tmp_path / "scene.obj")
    mtl = (tmp_path / "scene.mtl").read_text()
    text = p.read_text()
    assert "mtllib scene.mtl" in text
    # independent parse: o/g groups, usemtl runs, faces
    group_of, mat_of, faces, verts = [], [], [], 0
    group = mat = None
    groups = []
    for ln in text.splitlines():
        t = ln.split()
        if not t or t[0] == "#":
            continue
        if t[0] == "v":
            verts += 1
        elif t[0] == "o":
            group = t[1]
            groups.append(group)
        elif t[0] == "g":
            assert t[1] == group
        elif t[0] == "usemtl":
            mat = t[1]
        elif t[0] == "f":
            faces.append([int(x) - 1 for x in t[1:]])
            group_of.append(group)
            mat_of.append(mat)
    assert verts == len(wm.vertices) and len(faces) == wm.n_faces
    assert len(groups) == len(scene.instances) == len(set(groups)), "one group per instance"
    order = np.argsort(wm.face_instance, kind="stable")
    np.testing.assert_array_equal(np.array(faces), wm.faces[order])
    name_to_iid = {("old_tree" if inst.name == "old tree" else inst.name): k + 1 for k, inst in enumerate(scene.instances)}
    np.testing.assert_array_equal([name_to_iid[g] for g in group_of], wm.face_instance[order])
    np.testing.assert_array_equal([scene.layers.id_of(m) for m in mat_of], wm.face_layer[order])
    # the .mtl defines every used layer with its colour
    for lid in np.unique(wm.face_layer):
        layer = scene.layers[int(lid)]
        kd = " ".join(f"{c / 255:.6f}" for c in layer.color)
        assert re.search(rf"newmtl {layer.name}\n# layer {lid}\n.*\nKd {kd}\n", mtl), layer.name
    # trimesh: faces per material (= per layer) survive
    sc = trimesh.load(p, process=False, force="scene", group_material=True)
    per_layer = {scene.layers[int(l)].name: int(n) for l, n in zip(*np.unique(wm.face_layer, return_counts=True))}
    got = {}
    for g in sc.geometry.values():
        got[g.visual.material.name] = got.get(g.visual.material.name, 0) + len(g.faces)
    assert got == per_layer
    sc = trimesh.load(p, process=False, force="scene", split_object=True, group_material=False)
    assert sum(len(g.faces) for g in sc.geometry.values()) == wm.n_faces


def _read_glb(path):
    data = path.read_bytes()
    magic, version, length = struct.unpack_from("<III", data, 0)
    assert magic == 0x46546C67 and version == 2 and length == len(data)
    jlen, jtype = struct.unpack_from("<II", data, 12)
    assert jtype == 0x4E4F534A and jlen % 4 == 0
    gltf = json.loads(data[20:20 + jlen])
    blen, btype = struct.unpack_from("<II", data, 20 + jlen)
    assert btype == 0x004E4942
    return gltf, data[28 + jlen:28 + jlen + blen]


def test_glb_roundtrip(tmp_path, scene):
    wm = scene.world_mesh()
    p = export_scene_mesh(scene, tmp_path / "scene.glb")
    gltf, blob = _read_glb(p)
    n_inst = len(scene.instances)
    assert len(gltf["nodes"]) == n_inst + 1, "one node per instance + the root"
    root = gltf["nodes"][gltf["scenes"][0]["nodes"][0]]
    assert sorted(root["children"]) == list(range(n_inst))
    assert gltf["scenes"][0]["extras"]["layers"] == scene.layers.to_json()
    # rebuild per-face layer/instance from nodes -> mesh primitives -> material
    faces_total = 0
    for node in gltf["nodes"][:n_inst]:
        iid = node["extras"]["instance_id"]
        assert node["name"] == ("old_tree" if scene.instances[iid - 1].name == "old tree" else scene.instances[iid - 1].name)
        mesh = gltf["meshes"][node["mesh"]]
        lo, hi = wm.instance_faces[iid - 1]
        want_layers = wm.face_layer[lo:hi]
        got_layers = []
        for prim in mesh["primitives"]:
            mat = gltf["materials"][prim["material"]]
            lid = mat["extras"]["layer_id"]
            assert mat["name"] == scene.layers[lid].name == prim["extras"]["layer"]
            acc = gltf["accessors"][prim["indices"]]
            view = gltf["bufferViews"][acc["bufferView"]]
            idx = np.frombuffer(blob, "<u4", acc["count"], view["byteOffset"]).reshape(-1, 3)
            pacc = gltf["accessors"][prim["attributes"]["POSITION"]]
            pview = gltf["bufferViews"][pacc["bufferView"]]
            pos = np.frombuffer(blob, "<f4", pacc["count"] * 3, pview["byteOffset"]).reshape(-1, 3)
            np.testing.assert_array_equal(pos.min(0), np.float32(pacc["min"]))
            # the primitive's triangles are the instance's triangles of that layer
            tri = pos[idx]
            sel = np.flatnonzero(want_layers == lid) + lo
            np.testing.assert_array_equal(tri, wm.vertices[wm.faces[sel]])
            got_layers += [lid] * len(idx)
            faces_total += len(idx)
        assert sorted(got_layers) == sorted(want_layers.tolist())
        assert node["extras"]["layer_ids"] == [pr["extras"]["layer_id"] for pr in mesh["primitives"]]
    assert faces_total == wm.n_faces
    # trimesh reads it: faces, instance ids, the z-up -> y-up root rotation
    sc = trimesh.load(p, process=False)
    assert sum(len(g.faces) for g in sc.geometry.values()) == wm.n_faces
    assert len(sc.geometry) == sum(len(np.unique(wm.face_layer[a:b])) for a, b in wm.instance_faces)
    assert {g.metadata["instance_id"] for g in sc.geometry.values()} == set(range(1, n_inst + 1))
    world = np.concatenate([trimesh.transform_points(sc.geometry[g].vertices, sc.graph[n][0])
                            for n in sc.graph.nodes_geometry for g in [sc.graph[n][1]]])
    zup = world[:, [0, 2, 1]] * [1, -1, 1]  # y-up back to z-up
    np.testing.assert_allclose(zup.min(0), wm.vertices.min(0), atol=1e-5)
    np.testing.assert_allclose(zup.max(0), wm.vertices.max(0), atol=1e-5)
    # y_up=False: raw world coordinates
    sc = trimesh.load(export_scene_mesh(scene, tmp_path / "raw.glb", y_up=False), process=False)
    np.testing.assert_allclose(sc.bounds, np.stack([wm.vertices.min(0), wm.vertices.max(0)]), atol=1e-5)


@pytest.mark.parametrize("suffix", [".ply", ".obj", ".glb"])
def test_deterministic_and_atomic(tmp_path, scene, suffix):
    a = export_scene_mesh(scene, tmp_path / f"a{suffix}")
    b = export_scene_mesh(primitive_scene_with_tree(), tmp_path / f"b{suffix}")
    if suffix == ".obj":
        assert a.read_text().replace("mtllib a.mtl", "") == b.read_text().replace("mtllib b.mtl", "")
        assert (tmp_path / "a.mtl").read_bytes() == (tmp_path / "b.mtl").read_bytes()
    else:
        assert a.read_bytes() == b.read_bytes()
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name]


def primitive_scene_with_tree():
    s = primitive_scene()
    s.add_instance(Instance("tree", sim.pose_from_xyzyaw(-6.0, 7.0, 0.0), name="old tree",
                            part_layers={"canopy": "vegetation"}))
    return s


def test_unsupported_suffix(tmp_path, scene):
    with pytest.raises(sim.ConfigError) as e:
        export_scene_mesh(scene, tmp_path / "scene.fbx")
    msg = str(e.value)
    assert "\n" not in msg and ".fbx" in msg and ".ply" in msg and ".glb" in msg
    assert not list(tmp_path.iterdir())


def test_empty_scene(tmp_path):
    s = sim.Scene("empty")
    for suffix in (".ply", ".obj", ".glb"):
        p = export_scene_mesh(s, tmp_path / f"e{suffix}")
        assert p.stat().st_size > 0
    el, _ = read_ply(tmp_path / "e.ply")
    assert len(el["face"]) == 0 and len(el["vertex"]) == 0
