"""The ``*_vis.png`` images of a frame for previews, stored or made from the frame's arrays.

v1 frames store ``depth_vis.png`` / ``label_vis.png`` (LiDAR) and ``semantic_vis.png`` (camera);
compact frames (:mod:`sim.io.compact`) store them only with ``--outputs vis``. :func:`vis_image`
returns the stored image, or makes it from the decoded arrays with the functions the v1 writer
uses (:func:`~sim.io.lidar_export.depth_to_png8`, :func:`~sim.io.lidar_export.colorize`,
:func:`~sim.io.lidar_export.label_colors`, the dataset's layer palette), so a preview looks the
same for either format.
"""
from __future__ import annotations

import numpy as np

__all__ = ["VIS_FILES", "vis_image"]

VIS_FILES = ("depth_vis.png", "label_vis.png", "semantic_vis.png")


def vis_image(ds, frame, sensor: str, fname: str, *, derive: bool = False) -> np.ndarray | None:
    """(H, W, 3) uint8 ``fname`` of ``sensor`` in ``frame`` (a :class:`~sim.io.dataset.Frame` of
    ``ds``): the stored PNG if there is one (and not ``derive``), else made from the arrays; None
    when neither is possible (e.g. no such sensor, or a camera without segmentation)."""
    from .atomic import read_png
    from .lidar_export import DEPTH_VIS_CMAP, _vis_scale, colorize, depth_to_png8, label_colors

    if sensor not in frame.sensors:
        return None
    sd = frame[sensor]
    if fname in sd and not derive:
        return read_png(sd.path(fname))
    if fname == "semantic_vis.png" and "semantic" in sd:
        sem = np.asarray(sd.semantic)
        lut = ds.layers.palette()
        return np.ascontiguousarray(lut[np.minimum(sem, len(lut) - 1)])
    if fname in ("depth_vis.png", "label_vis.png") and "range" in sd:
        rng = np.asarray(sd.range, np.float32)
        hit = rng > 0  # the writers store 0 where there is no return
        scale = _vis_scale(rng.shape, "auto")
        if fname == "depth_vis.png":
            d8 = depth_to_png8(rng, float(ds.spec(sensor).max_range), no_return_value=0, hit=hit)
            return colorize(d8, hit, DEPTH_VIS_CMAP, scale)
        if "label" in sd:
            return label_colors(np.asarray(sd.label).astype(np.uint16), ds.layers.palette(), scale)
    return None
