"""Export a scene's world mesh (:meth:`sim.scene.Scene.world_mesh`) with its layers and instances.

Coordinates are world metres, z up, in all formats (GLB: see below). Files are written atomically
and byte-deterministically. Formats, chosen by the path's suffix:

``.ply``  binary little-endian. ``vertex``: float x, y, z. ``face``: ``vertex_indices``
          (uchar count, int indices), ``layer`` (ushort layer id), ``instance`` (uint instance
          id, 1-based index into ``scene.instances``, 0 = none), and ``red green blue`` (uchar,
          the layer colour, so viewers show layers). Header comments list the layer table
          (``comment layer <id> <name> <r> <g> <b>``) and instances
          (``comment instance <id> <name>``).
``.obj``  plus ``<stem>.mtl``. One ``o``/``g`` group per instance named after the instance
          (whitespace -> ``_``; a repeated name gets ``_<id>`` appended), with ``usemtl <layer
          name>`` before each run of faces of one layer, so layers survive; the .mtl gives each
          layer its colour (``Kd``) and a ``# layer <id>`` comment.
``.glb``  glTF 2.0 binary. One node per instance (name = instance name, ``extras``:
          ``instance_id``, ``prefab``, ``layer_ids``, ``layer_names``) holding one mesh with one
          primitive per layer of that instance; each layer is a material named after the layer
          (base colour = layer colour, ``extras.layer_id``). The instance nodes are children of
          one root node named after the scene; with ``y_up=True`` (default, as glTF specifies
          +y up) the root node carries the rotation z-up -> y-up (-90 deg about x), which
          viewers such as Blender undo on import; vertex data stay in simgen world coordinates.
          The glTF scene's ``extras`` hold the layer table.
"""
from __future__ import annotations

import json
import os
import re
import struct
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from .atomic import atomic_write_bytes

SUFFIXES = (".ply", ".obj", ".glb")


def _version() -> str:
    import sim
    return sim.__version__


def _clean(name: str) -> str:
    s = re.sub(r"\s+", "_", str(name).strip())
    return s or "unnamed"


def instance_names(scene, ids) -> dict[int, str]:
    """Unique, whitespace-free export names for instance ids (0 -> ``none``)."""
    out, seen = {}, set()
    for iid in sorted(int(i) for i in ids):
        if iid == 0:
            name = "none"
        elif 1 <= iid <= len(scene.instances):
            name = _clean(scene.instances[iid - 1].name or f"instance_{iid}")
        else:
            name = f"instance_{iid}"
        if name in seen:
            name = f"{name}_{iid}"
        seen.add(name)
        out[iid] = name
    return out


def _layer_info(scene, ids) -> dict[int, tuple[str, tuple[int, int, int]]]:
    info = {}
    for lid in sorted(int(i) for i in ids):
        if lid in scene.layers:
            l = scene.layers[lid]
            info[lid] = (_clean(l.name), tuple(int(c) for c in l.color))
        else:
            info[lid] = (f"layer_{lid}", (255, 255, 255))
    return info


def _runs(wm) -> list[tuple[int, int, np.ndarray]]:
    """(instance id, layer id, face indices) runs: faces grouped by instance (stable), then runs of
    consecutive faces of one layer."""
    order = np.argsort(wm.face_instance, kind="stable")
    inst = wm.face_instance[order]
    lay = wm.face_layer[order]
    if order.size == 0:
        return []
    cut = np.flatnonzero((np.diff(inst.astype(np.int64)) != 0) | (np.diff(lay.astype(np.int64)) != 0)) + 1
    bounds = np.concatenate([[0], cut, [order.size]])
    return [(int(inst[a]), int(lay[a]), order[a:b]) for a, b in zip(bounds[:-1], bounds[1:])]


# -- PLY ----------------------------------------------------------------------------------
def ply_bytes(scene) -> bytes:
    wm = scene.world_mesh()
    layers = _layer_info(scene, np.unique(wm.face_layer))
    names = instance_names(scene, range(1, len(scene.instances) + 1))
    head = ["ply", "format binary_little_endian 1.0",
            f"comment simgen {_version()} scene {_clean(scene.name)} seed {int(scene.seed)}",
            "comment frame world, z up, metres; face layer = layer id, instance = instance id (0 = none)"]
    head += [f"comment layer {lid} {n} {c[0]} {c[1]} {c[2]}" for lid, (n, c) in layers.items()]
    head += [f"comment instance {iid} {n}" for iid, n in names.items()]
    head += [f"element vertex {len(wm.vertices)}", "property float x", "property float y", "property float z",
             f"element face {wm.n_faces}", "property list uchar int vertex_indices",
             "property ushort layer", "property uint instance",
             "property uchar red", "property uchar green", "property uchar blue", "end_header"]
    fdt = np.dtype([("n", "u1"), ("v", "<i4", (3,)), ("layer", "<u2"), ("instance", "<u4"),
                    ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    face = np.zeros(wm.n_faces, fdt)
    face["n"] = 3
    face["v"] = wm.faces
    face["layer"] = wm.face_layer
    face["instance"] = wm.face_instance
    pal = np.zeros((int(wm.face_layer.max()) + 1 if wm.n_faces else 1, 3), np.uint8)
    for lid, (_n, c) in layers.items():
        pal[lid] = c
    rgb = pal[wm.face_layer]
    face["red"], face["green"], face["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    return ("\n".join(head) + "\n").encode("ascii", "replace") + \
        np.ascontiguousarray(wm.vertices, "<f4").tobytes() + face.tobytes()


# -- OBJ ----------------------------------------------------------------------------------
def obj_bytes(scene, mtl_name: str) -> tuple[bytes, bytes]:
    """(obj text, mtl text)."""
    wm = scene.world_mesh()
    runs = _runs(wm)
    layers = _layer_info(scene, np.unique(wm.face_layer))
    names = instance_names(scene, sorted({r[0] for r in runs}))
    out = [f"# simgen {_version()} scene {_clean(scene.name)} (seed {int(scene.seed)}): world frame, z up, metres",
           "# one o/g group per instance; usemtl <layer name> per run of faces of one layer",
           f"mtllib {mtl_name}"]
    v = np.asarray(wm.vertices, np.float32).astype(np.float64)
    if len(v):
        out.append((("v %.9g %.9g %.9g\n" * len(v)) % tuple(v.ravel())).rstrip("\n"))
    cur = None
    for iid, lid, fidx in runs:
        if iid != cur:
            cur = iid
            out += [f"o {names[iid]}", f"g {names[iid]}"]
        out.append(f"usemtl {layers[lid][0]}")
        f = wm.faces[fidx].astype(np.int64) + 1
        out.append((("f %d %d %d\n" * len(f)) % tuple(f.ravel())).rstrip("\n"))
    mtl = [f"# simgen {_version()} layer materials of scene {_clean(scene.name)}"]
    for lid, (n, c) in layers.items():
        kd = " ".join(f"{x / 255.0:.6f}" for x in c)
        mtl += ["", f"newmtl {n}", f"# layer {lid}", "Ka 0.000000 0.000000 0.000000", f"Kd {kd}",
                "Ks 0.000000 0.000000 0.000000", "d 1.000000", "illum 1"]
    return ("\n".join(out) + "\n").encode("utf-8"), ("\n".join(mtl) + "\n").encode("utf-8")


# -- GLB ----------------------------------------------------------------------------------
def _f32(x) -> float:
    return float(str(np.float32(x)))


def glb_bytes(scene, *, y_up: bool = True) -> bytes:
    wm = scene.world_mesh()
    runs = _runs(wm)
    layer_ids = sorted({r[1] for r in runs})
    layers = _layer_info(scene, layer_ids)
    mat_index = {lid: k for k, lid in enumerate(layer_ids)}
    names = instance_names(scene, sorted({r[0] for r in runs}))
    materials = [{
        "name": layers[lid][0], "doubleSided": True, "extras": {"layer_id": lid},
        "pbrMetallicRoughness": {"baseColorFactor": [round(c / 255.0, 6) for c in layers[lid][1]] + [1.0],
                                 "metallicFactor": 0.0, "roughnessFactor": 1.0},
    } for lid in layer_ids]

    blob = bytearray()
    views, accessors, meshes, nodes = [], [], [], []

    def add_view(data: bytes, target: int) -> int:
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(data), "target": target})
        blob.extend(data)
        blob.extend(b"\0" * (-len(blob) % 4))
        return len(views) - 1

    by_inst: dict[int, list[tuple[int, np.ndarray]]] = {}
    for iid, lid, fidx in runs:
        by_inst.setdefault(iid, []).append((lid, fidx))
    for iid, parts in by_inst.items():
        prims = []
        for lid, fidx in parts:
            f = wm.faces[fidx]
            used, local = np.unique(f.ravel(), return_inverse=True)
            pos = np.ascontiguousarray(wm.vertices[used], "<f4")
            idx = np.ascontiguousarray(local.reshape(-1), "<u4")
            accessors.append({"bufferView": add_view(pos.tobytes(), 34962), "componentType": 5126,
                              "count": len(pos), "type": "VEC3",
                              "min": [_f32(x) for x in pos.min(0)], "max": [_f32(x) for x in pos.max(0)]})
            accessors.append({"bufferView": add_view(idx.tobytes(), 34963), "componentType": 5125,
                              "count": len(idx), "type": "SCALAR"})
            prims.append({"attributes": {"POSITION": len(accessors) - 2}, "indices": len(accessors) - 1,
                          "material": mat_index[lid], "mode": 4,
                          "extras": {"layer_id": lid, "layer": layers[lid][0]}})
        inst = scene.instances[iid - 1] if 1 <= iid <= len(scene.instances) else None
        meshes.append({"name": names[iid], "primitives": prims, "extras": {"instance_id": iid}})
        nodes.append({"name": names[iid], "mesh": len(meshes) - 1, "extras": {
            "instance_id": iid, "prefab": inst.prefab if inst is not None else None,
            "layer_ids": [lid for lid, _ in parts], "layer_names": [layers[lid][0] for lid, _ in parts]}})
    root = {"name": _clean(scene.name), "children": list(range(len(nodes))),
            "extras": {"simgen_frame": "world, z up, metres",
                       "rotation": "z-up -> y-up (-90 deg about x)" if y_up else "none"}}
    if y_up:
        root["rotation"] = [-0.7071067811865476, 0.0, 0.0, 0.7071067811865476]
    nodes.append(root)
    gltf = {
        "asset": {"version": "2.0", "generator": f"simgen {_version()}"},
        "scene": 0,
        "scenes": [{"name": _clean(scene.name), "nodes": [len(nodes) - 1], "extras": {
            "simgen_version": _version(), "scene": scene.name, "seed": int(scene.seed),
            "layers": scene.layers.to_json(), "up_axis": "z (root node rotates to y-up)" if y_up else "z"}}],
        "nodes": nodes, "meshes": meshes, "materials": materials,
        "accessors": accessors, "bufferViews": views,
    }
    if blob:
        gltf["buffers"] = [{"byteLength": len(blob)}]
    for k in ("meshes", "materials", "accessors", "bufferViews"):
        if not gltf[k]:
            del gltf[k]
    js = json.dumps(gltf, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False).encode()
    js += b" " * (-len(js) % 4)
    chunks = struct.pack("<II", len(js), 0x4E4F534A) + js
    if blob:
        chunks += struct.pack("<II", len(blob), 0x004E4942) + bytes(blob)
    return struct.pack("<III", 0x46546C67, 2, 12 + len(chunks)) + chunks


# -- entry point ----------------------------------------------------------------------------
def check_mesh_path(path: str | os.PathLike) -> Path:
    """``path`` as a Path if its suffix is a supported mesh format, else :class:`ConfigError`."""
    path = Path(path)
    if path.suffix.lower() not in SUFFIXES:
        raise ConfigError(str(path), None, f"unsupported mesh export format '{path.suffix or '(none)'}' "
                                           f"(supported: {', '.join(SUFFIXES)})")
    return path


def export_scene_mesh(scene, path: str | os.PathLike, *, y_up: bool = True, fsync: bool = False) -> Path:
    """Write ``scene.world_mesh()`` to ``path`` (.ply, .obj (+ .mtl) or .glb; see the module doc).

    ``y_up`` applies to .glb only. Unsupported suffixes raise :class:`~sim.errors.ConfigError`.
    """
    path = check_mesh_path(path)
    suffix = path.suffix.lower()
    if suffix == ".ply":
        atomic_write_bytes(path, ply_bytes(scene), fsync=fsync)
    elif suffix == ".obj":
        mtl = path.with_suffix(".mtl")
        obj, mtl_text = obj_bytes(scene, mtl.name)
        atomic_write_bytes(mtl, mtl_text, fsync=fsync)
        atomic_write_bytes(path, obj, fsync=fsync)
    else:
        atomic_write_bytes(path, glb_bytes(scene, y_up=y_up), fsync=fsync)
    return path
