"""The ``labels.json`` file format: compact columnar writing (fixed decimals) and reading back
as one record per box (numpy only; imports nothing of :mod:`sim.labelers`).

**Version 2** (written now): every table is *columnar* -- one list per field, entry ``k`` of
every list belongs to box (or instance) ``k`` -- and numbers carry fixed decimals: metres
:data:`M_DECIMALS` (0.1 mm), rotation matrices and angles (rad) :data:`ROT_DECIMALS`, pixel
coordinates :data:`PX_DECIMALS`, areas (px) :data:`AREA_DECIMALS`, shares (0..1)
:data:`SHARE_DECIMALS`. Nothing derivable is repeated: no layer names (``dataset.json``'s layer
table has them), no occlusion (= 1 - visible fraction), the KITTI camera is named once in
``calib.kitti.camera``::

    {"format": "simgen-labels", "format_version": 2, "frame": 12, "labelers": ["boxes2d", ...],
     "instances": {"id": [..], "name": [..], "prefab": [..], "layer": [..]},      # all in view
     "boxes_2d": {CAMERA: {"instance": [..], "layer": [..], "visible_box": [[x0, y0, x1, y1], ..],
                           "pixels", "amodal_box", "amodal_box_unclipped", "amodal_area",
                           "visible_fraction", "occlusion_level", "truncation"}},
     "boxes_3d": {"instance": [..], "layer": [..],
                  "world": {"center": [[x, y, z], ..], "size", "rotation": [3x3, ..], "yaw"},
                  "sensors": {SENSOR: {"center", "rotation", "yaw"[, LiDAR: "points_in_box",
                                       "instance_points", "rays_on_box", "visible_share"]}},
                  "kitti": {"dimensions", "location", "rotation_y", "alpha"}},
     "counts": {SENSOR: {"kind", "total"[, "returns"], "layers": {id: n}, "instances": {id: n}}},
     "calib": {"cameras_opencv": {..}, "kitti": {"camera", "lidar", P0.., Tr_..}}}

:func:`expand` turns a version-2 file into the per-record form of version 1 (what the exporters,
statistics and previews read through :func:`sim.labelers.read_labels`): ``instances`` as
``{id: {"name", "prefab", "layer", "layer_name"}}``, ``boxes_2d`` as ``{camera: [record]}``,
``boxes_3d`` as ``[record]`` with ``kitti`` holding ``type``, ``camera``, ``center`` and
``rotation`` (the box in camera 0's optical frame) again.
"""
from __future__ import annotations

import numpy as np

FORMAT = "simgen-labels"
FORMAT_VERSION = 2

M_DECIMALS = 4       # metres: 0.1 mm
ROT_DECIMALS = 5     # rotation matrix entries, angles (rad)
PX_DECIMALS = 2      # pixel coordinates
AREA_DECIMALS = 1    # pixel areas
SHARE_DECIMALS = 4   # fractions 0..1

# optical (x right, y down, z forward) axes in the body frame (x forward, y left, z up)
_OPTICAL_IN_BODY = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def q(a, decimals: int) -> list:
    """``a`` (array-like) rounded to ``decimals`` as nested Python lists (-0.0 written as 0.0)."""
    return (np.round(np.asarray(a, np.float64), decimals) + 0.0).tolist()


def ints(a) -> list:
    return np.asarray(a, np.int64).tolist()


def _rows(cols: dict, n: int, skip=()) -> list[dict]:
    keys = [k for k in cols if k not in skip]
    return [{k: cols[k][i] for k in keys} for i in range(n)]


def expand(lab: dict, layers=None) -> dict:
    """A version-2 labels dict in the per-record form of version 1 (``layers``: the dataset's
    :class:`~sim.layers.LayerTable`, for the layer names). Version 1 is returned unchanged."""
    if lab.get("format_version", 1) < 2:
        return lab
    out = dict(lab)

    def lname(lid: int) -> str:
        return layers[lid].name if layers is not None and lid in layers else str(lid)

    inst = lab.get("instances") or {}
    out["instances"] = {str(i): {"name": n, "prefab": p, "layer": l, "layer_name": lname(l)}
                        for i, n, p, l in zip(inst.get("id", []), inst.get("name", []), inst.get("prefab", []),
                                              inst.get("layer", []))}
    if "boxes_2d" in lab:
        out["boxes_2d"] = {}
        for cam, cols in lab["boxes_2d"].items():
            recs = _rows(cols, len(cols.get("instance", [])))
            for r in recs:
                r["occlusion"] = round(1.0 - r["visible_fraction"], SHARE_DECIMALS)
            out["boxes_2d"][cam] = recs
    if "boxes_3d" in lab:
        b = lab["boxes_3d"]
        n = len(b.get("instance", []))
        kcam = ((lab.get("calib") or {}).get("kitti") or {}).get("camera")
        recs = []
        for k in range(n):
            r = {"instance": b["instance"][k], "layer": b["layer"][k],
                 "world": {f: b["world"][f][k] for f in b["world"]},
                 "sensors": {s: {f: v[k] for f, v in cols.items()} for s, cols in (b.get("sensors") or {}).items()}}
            if "kitti" in b:
                kb = {f: v[k] for f, v in b["kitti"].items()}
                kb["type"] = lname(r["layer"])
                kb["camera"] = kcam
                sc = r["sensors"].get(kcam)
                if sc is not None:  # the box in camera 0's optical frame, from its body-frame record
                    kb["center"] = q(_OPTICAL_IN_BODY.T @ np.asarray(sc["center"]), M_DECIMALS)
                    kb["rotation"] = q(_OPTICAL_IN_BODY.T @ np.asarray(sc["rotation"]), ROT_DECIMALS)
                r["kitti"] = kb
            recs.append(r)
        out["boxes_3d"] = recs
    return out
