"""COCO panoptic export (``simgen dataset export-coco DIR --panoptic --out OUT``), beside the
instances files of :mod:`.coco`.

Layout (the COCO panoptic / panopticapi convention)::

    OUT/annotations/panoptic_CAMERA.json       images, annotations (segments_info), categories
    OUT/annotations/panoptic_CAMERA/000012.png one RGB PNG per image: segment id = R + 256 G + 256^2 B

Segments of one image (every pixel belongs to at most one; id 0 = void):

- a **thing** segment per instance with pixels whose class layer is a thing (the labels'
  ``boxes_2d``): its pixels in ``instance.png``; ``id`` = the instance id, ``category_id`` = its
  class layer;
- a **stuff** segment per stuff layer: the pixels of that layer in ``semantic.png`` that are not
  in a thing segment; ``id`` = :data:`STUFF_ID_BASE` + layer id, ``category_id`` = the layer;
- void: layer 0 (sky, background) and the rare pixel of a thing layer on no thing instance.

Each ``segments_info`` entry: ``id``, ``category_id``, ``iscrowd`` 0, ``area`` (pixels), ``bbox``
``[x, y, w, h]`` (the mask's extremes, pixel edges). ``categories``: the layer table (id 0 left
out) with ``isthing`` 1 / 0 (:mod:`sim.layers`), ``color`` the layer's colour. ``classes``:
segments of other layers become void.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ...errors import ConfigError

STUFF_ID_BASE = 0xFF0000  # stuff segment ids: 16711680 + layer id (< 2^24); thing ids = instance ids below it


def check(ds, cameras: list[str]) -> None:
    """One-line refusal unless every camera has the semantic and instance outputs."""
    for c in cameras:
        outs = ds.sensor_info(c).get("outputs") or []
        if "semantic" not in outs or "instance" not in outs:
            raise ConfigError(str(ds.root), f"rig.{c}.outputs", "the panoptic export needs the camera's semantic "
                              "and instance outputs, and the dataset was generated without them")


def categories(ds) -> list[dict]:
    return [{"id": l.id, "name": l.name, "supercategory": l.group or l.name, "isthing": int(l.thing),
             "color": list(l.color)} for l in ds.layers if l.id != 0]


def panoptic_ids(inst: np.ndarray, sem: np.ndarray, things: dict[int, int], stuff_layers: np.ndarray,
                 all_things=None) -> np.ndarray:
    """(H, W) int64 segment ids of one image: ``things`` = instance id -> category (the thing
    instances to keep), ``stuff_layers`` = the stuff layer ids to keep, ``all_things`` = every
    thing instance of the image (default ``things``: their pixels are never stuff)."""
    if things and max(things) >= STUFF_ID_BASE:
        raise ConfigError(None, "instance", f"the panoptic export needs instance ids below {STUFF_ID_BASE}, "
                          f"got {max(things)}")
    every = np.fromiter(things if all_things is None else all_things, np.int64)
    ids = np.zeros(inst.shape, np.int64)
    kept = np.isin(inst, np.fromiter(things, np.int64, len(things)))
    ids[kept] = inst[kept]
    lut = np.zeros(max(int(sem.max(initial=0)), int(stuff_layers.max(initial=0))) + 1, bool)
    lut[stuff_layers] = True
    stuff = ~np.isin(inst, every) & lut[sem]
    ids[stuff] = STUFF_ID_BASE + sem[stuff].astype(np.int64)
    return ids


def segments(ids: np.ndarray, things: dict[int, int]) -> list[dict]:
    """The ``segments_info`` of a segment-id image (ascending ids; void left out)."""
    from scipy import ndimage

    u, inv, area = np.unique(ids, return_inverse=True, return_counts=True)
    lab = inv.reshape(ids.shape).astype(np.int32) + 1
    boxes = ndimage.find_objects(lab, max_label=len(u))
    out = []
    for k, sid in enumerate(u.tolist()):
        if sid == 0:
            continue
        sl = boxes[k]
        cat = things[sid] if sid < STUFF_ID_BASE else sid - STUFF_ID_BASE
        out.append({"id": int(sid), "category_id": int(cat), "iscrowd": 0, "area": int(area[k]),
                    "bbox": [int(sl[1].start), int(sl[0].start), int(sl[1].stop - sl[1].start),
                             int(sl[0].stop - sl[0].start)]})
    return out


def to_rgb(ids: np.ndarray) -> np.ndarray:
    """Segment ids -> the panoptic PNG's (H, W, 3) uint8: id = R + 256 G + 256^2 B."""
    return np.stack([ids % 256, ids // 256 % 256, ids // 65536 % 256], axis=-1).astype(np.uint8)


def write(ds, tmp: Path, camera: str, keep: set[int] | None, images: list[dict]) -> int:
    """Write one camera's panoptic JSON and PNGs (``images``: the instances file's image records,
    in dataset order); returns the number of segments."""
    from ...labelers import read_labels
    from ..atomic import png_bytes, read_png

    lt = ds.layers
    stuff_layers = np.array(sorted(l.id for l in lt if not l.thing and l.id != 0
                                   and (keep is None or l.id in keep)), np.int64)
    folder = tmp / "annotations" / f"panoptic_{camera}"
    folder.mkdir(parents=True, exist_ok=True)
    anns, n = [], 0
    for f, im in zip(ds, images):
        lab = read_labels(f) or {}
        recs = (lab.get("boxes_2d") or {}).get(camera, [])
        things = {r["instance"]: r["layer"] for r in recs if keep is None or r["layer"] in keep}
        sd = f[camera]
        ids = panoptic_ids(read_png(sd.path("instance.png")).astype(np.int64), read_png(sd.path("semantic.png")),
                           things, stuff_layers, [r["instance"] for r in recs])
        name = f"{f.id}.png"
        (folder / name).write_bytes(png_bytes(to_rgb(ids)))
        segs = segments(ids, things)
        n += len(segs)
        anns.append({"image_id": im["id"], "file_name": name, "segments_info": segs})
    doc = {"info": {"description": f"simgen dataset {ds.root.name} (scene {ds.scene}), camera {camera}, panoptic"},
           "licenses": [], "images": images, "annotations": anns, "categories": categories(ds)}
    (tmp / "annotations" / f"panoptic_{camera}.json").write_bytes(
        (json.dumps(doc, sort_keys=True, separators=(",", ":")) + "\n").encode())
    return n
