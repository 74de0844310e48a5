"""COCO instances export (``simgen dataset export-coco DIR --out OUT``).

Layout::

    OUT/annotations/instances_CAMERA.json   one COCO file per camera
    OUT/images/CAMERA/000012.png            the frames' rgb.png (file_name is relative to OUT/images)

One image per frame and camera; one annotation per instance with visible pixels (the labels'
``boxes_2d``): ``segmentation`` = the instance's mask from ``instance.png`` as compressed RLE
(``pycocotools.mask.encode``), ``area`` = its pixel count, ``bbox`` = ``[x, y, w, h]`` of the
visible box (pixel edges, = the mask's extremes), ``iscrowd`` 0, ``category_id`` = the
instance's class layer id; ``categories`` = the dataset's layer table (``supercategory`` =
the layer's group, else its name; id 0 "none" left out). Extra per-annotation fields (ignored by
COCO tools): ``instance_id``, ``amodal_bbox``, ``visible_fraction``, ``truncation``.
``classes``: only these layer names (default all). Only *thing* instances have boxes and
annotations (stuff -- ground, road, building ... -- has none; :mod:`sim.layers`).

``panoptic``: also the COCO panoptic files (:mod:`.coco_panoptic`): per camera
``annotations/panoptic_CAMERA.json`` and its PNGs, things and stuff segments.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ...errors import ConfigError
from . import need_labels, sensors_of

NAME = "coco"
FORMAT = "simgen-export-coco"
REQUIRES = ("pycocotools",)


def check(ds, classes=None, camera=None, panoptic=False) -> None:
    cams = sensors_of(ds, "camera")
    if not cams:
        raise ConfigError(str(ds.root), "rig", "COCO needs a camera, and the dataset has none")
    if camera is not None and camera not in cams:
        raise ConfigError(None, "--camera", f"expected one of {', '.join(cams)}, got {camera!r}")
    for c in ([camera] if camera else cams):
        outs = ds.sensor_info(c).get("outputs") or []
        if "instance" not in outs:
            raise ConfigError(str(ds.root), f"rig.{c}.outputs", "COCO masks need the camera's instance output, "
                              "and the dataset was generated without it")
    need_labels(ds, "2D boxes", labeler="boxes2d")
    if panoptic:
        from .coco_panoptic import check as check_panoptic
        check_panoptic(ds, [camera] if camera else cams)
    _class_ids(ds, classes)


def _class_ids(ds, classes) -> set[int] | None:
    if not classes:
        return None
    lt = ds.layers
    names = classes.split(",") if isinstance(classes, str) else list(classes)
    return {lt.id_of(n.strip(), source=None, field="--classes") for n in names if n.strip()}


def categories(ds) -> list[dict]:
    return [{"id": l.id, "name": l.name, "supercategory": l.group or l.name} for l in ds.layers if l.id != 0]


def build(ds, camera: str, classes=None) -> tuple[dict, dict[str, Path]]:
    """The COCO dict of one camera and the image files to copy (file_name -> source path)."""
    from pycocotools import mask as mask_util

    from ...labelers import read_labels
    from ..atomic import read_png

    keep = _class_ids(ds, classes)
    spec = ds.spec(camera)
    images, anns, copy = [], [], {}
    for f in ds:
        lab = read_labels(f) or {}
        sd = f[camera]
        img_id = len(images) + 1
        name = f"{camera}/{f.id}.png"
        images.append({"id": img_id, "file_name": name, "width": spec.width, "height": spec.height,
                       "frame": f.index, "sequence": f.sequence, "timestamp_s": f.timestamp})
        if "rgb.png" in sd:
            copy[name] = sd.path("rgb.png")
        recs = (lab.get("boxes_2d") or {}).get(camera, [])
        if not recs:
            continue
        inst = read_png(sd.path("instance.png"))
        for r in recs:
            if keep is not None and r["layer"] not in keep:
                continue
            m = np.asfortranarray((inst == r["instance"]).astype(np.uint8))
            rle = mask_util.encode(m)
            rle["counts"] = rle["counts"].decode("ascii")
            x0, y0, x1, y1 = r["visible_box"]
            anns.append({"id": len(anns) + 1, "image_id": img_id, "category_id": int(r["layer"]),
                         "segmentation": rle, "area": float(mask_util.area(rle)),
                         "bbox": [float(x0), float(y0), float(x1 - x0), float(y1 - y0)], "iscrowd": 0,
                         "instance_id": int(r["instance"]), "amodal_bbox": r["amodal_box"],
                         "visible_fraction": r["visible_fraction"], "truncation": r["truncation"]})
    info = {"description": f"simgen dataset {ds.root.name} (scene {ds.scene}), camera {camera}",
            "version": str(ds.info.get("simgen_version", "")), "year": 0, "contributor": "simgen", "url": "",
            "date_created": ""}
    return {"info": info, "licenses": [], "images": images, "annotations": anns,
            "categories": categories(ds)}, copy


def write(ds, tmp: Path, classes=None, camera=None, panoptic=False) -> str:
    import json
    import shutil

    n_img = n_ann = n_seg = 0
    for c in ([camera] if camera else sensors_of(ds, "camera")):
        coco, copy = build(ds, c, classes)
        if panoptic:
            from .coco_panoptic import write as write_panoptic
            n_seg += write_panoptic(ds, tmp, c, _class_ids(ds, classes), coco["images"])
        p = tmp / "annotations" / f"instances_{c}.json"
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes((json.dumps(coco, sort_keys=True, separators=(",", ":")) + "\n").encode())
        for rel, src in copy.items():
            q = tmp / "images" / rel
            q.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, q)
        n_img += len(coco["images"])
        n_ann += len(coco["annotations"])
    return f"{n_img} images, {n_ann} instance annotations" + (f", {n_seg} panoptic segments" if panoptic else "")
