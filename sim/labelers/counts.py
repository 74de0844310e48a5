"""Labeler ``counts``: per sensor, pixels (camera) or returns (LiDAR) per layer and per instance.

``{"counts": {SENSOR: {"kind", "total", "layers": {layer id: n}, "instances": {instance id: n}}}}``
with zero counts left out; id 0 (none: sky, background, no return) is counted under layers
only, as ``"0"``. ``total`` = pixels of the image, or rays of the scan.
"""
from __future__ import annotations

import numpy as np

from . import register_labeler


def _nonzero(c: np.ndarray, skip_zero: bool) -> dict[str, int]:
    """The non-zero entries of a bincount ``c`` as ``{id: n}``."""
    idx = np.flatnonzero(c)
    if skip_zero:
        idx = idx[idx != 0]
    return dict(zip(map(str, idx.tolist()), c[idx].tolist()))


@register_labeler("counts")
def counts(scene, frame) -> dict:
    """``{"counts": {sensor: ...}}`` (see the module docstring); instance counts shared with the
    box labelers (:meth:`~sim.labelers.FrameCapture.instance_counts`)."""
    out = {}
    for s in frame.sensors:
        d = s.data
        if s.kind == "lidar":
            hit = np.asarray(d.hit[0])
            lab = np.where(hit, d.label[0], 0)
            out[s.name] = {"kind": "lidar", "total": int(hit.size), "returns": int(hit.sum()),
                           "layers": _nonzero(np.bincount(lab.ravel()), False),
                           "instances": _nonzero(frame.instance_counts(s), True)}
        else:
            rec = {"kind": "camera", "total": int(s.spec.width * s.spec.height)}
            if d.semantic is not None:
                rec["layers"] = _nonzero(np.bincount(np.asarray(d.semantic[0]).ravel()), False)
            if d.instance is not None:
                rec["instances"] = _nonzero(frame.instance_counts(s), True)
            out[s.name] = rec
    return {"counts": out}
