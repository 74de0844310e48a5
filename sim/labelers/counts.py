"""Labeler ``counts``: per sensor, pixels (camera) or returns (LiDAR) per layer and per instance.

``{"counts": {SENSOR: {"kind", "total", "layers": {layer id: n}, "instances": {instance id: n}}}}``
with zero counts left out; id 0 (none: sky, background, no return) is counted under layers
only, as ``"0"``. ``total`` = pixels of the image, or rays of the scan.
"""
from __future__ import annotations

import numpy as np

from . import register_labeler


def _nonzero(a: np.ndarray, skip_zero: bool) -> dict[str, int]:
    c = np.bincount(np.asarray(a).ravel())
    idx = np.flatnonzero(c)
    return {str(int(i)): int(c[i]) for i in idx if not (skip_zero and i == 0)}


@register_labeler("counts")
def counts(scene, frame) -> dict:
    out = {}
    for s in frame.sensors:
        d = s.data
        if s.kind == "lidar":
            hit = np.asarray(d.hit[0])
            lab = np.where(hit, d.label[0], 0)
            inst = np.asarray(d.instance[0])[hit]
            out[s.name] = {"kind": "lidar", "total": int(hit.size), "returns": int(hit.sum()),
                           "layers": _nonzero(lab, False), "instances": _nonzero(inst, True)}
        else:
            rec = {"kind": "camera", "total": int(s.spec.width * s.spec.height)}
            if d.semantic is not None:
                rec["layers"] = _nonzero(d.semantic[0], False)
            if d.instance is not None:
                rec["instances"] = _nonzero(d.instance[0], True)
            out[s.name] = rec
    return {"counts": out}
