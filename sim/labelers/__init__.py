"""Labelers: pure functions ``(scene, frame) -> records`` computed from what generation already
cast and rendered (no second renderer), stored once per frame in ``frames/NNNNNN/labels.json``
(and a KITTI-style ``calib.txt``).

A labeler is a function ``fn(scene, frame: FrameCapture) -> dict`` registered with
:func:`register_labeler`; its dict's keys become top-level keys of ``labels.json``. Built-in
labelers (one module each, imported on first use): ``boxes_2d`` (:mod:`.boxes2d`), ``boxes_3d``
(:mod:`.boxes3d`), ``counts`` (:mod:`.counts`), ``calib`` (:mod:`.calib`). Adding one: a module
with a ``@register_labeler("name")`` function and its name in ``_BUILTIN``.

``labels.json`` (compact deterministic JSON, vectors and matrices rounded to 6 decimals)::

    {"format": "simgen-labels", "format_version": 1, "frame": 12,
     "instances": {"7": {"name", "prefab", "layer", "layer_name"}},   # every instance in view
     "boxes_2d": {CAMERA: [{"instance", "layer", "visible_box", "amodal_box", ...}]},
     "boxes_3d": [{"instance", "layer", "world": {...}, "sensors": {...}, "kitti": {...}}],
     "counts": {SENSOR: {"layers": {id: n}, "instances": {id: n}}},
     "calib": {...}}

Boxes and their frames: :mod:`.boxes2d`, :mod:`.boxes3d`; reading: :func:`read_labels`.
"""
from __future__ import annotations

import importlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

__all__ = ["FrameCapture", "SensorCapture", "register_labeler", "labelers", "label_frame", "label_files",
           "read_labels", "labels_path", "LABELS_FILE", "CALIB_FILE"]

FORMAT = "simgen-labels"
FORMAT_VERSION = 1
LABELS_FILE = "labels.json"
CALIB_FILE = "calib.txt"

_BUILTIN = ("boxes2d", "boxes3d", "counts", "calib")
_LABELERS: dict[str, Callable] = {}


@dataclass
class SensorCapture:
    """One sensor's output in one frame: ``data`` is a one-scan :class:`~sim.scan.ScanBatch`
    (LiDAR) or one-frame :class:`~sim.sensors.camera.Frames` (camera)."""

    name: str
    kind: str
    spec: Any
    rig_from_sensor: np.ndarray
    data: Any

    @property
    def world_from_sensor(self) -> np.ndarray:
        return np.asarray(self.data.poses[0], np.float64)


@dataclass
class FrameCapture:
    """Everything a labeler sees of one frame: ``world_from_rig`` (4x4), the sensors in rig order."""

    frame: int
    world_from_rig: np.ndarray
    sensors: list[SensorCapture]

    @property
    def lidars(self) -> list[SensorCapture]:
        return [s for s in self.sensors if s.kind == "lidar"]

    @property
    def cameras(self) -> list[SensorCapture]:
        return [s for s in self.sensors if s.kind == "camera"]


def register_labeler(name: str) -> Callable[[Callable], Callable]:
    """Decorator: register ``fn(scene, frame) -> dict`` as labeler ``name``."""
    def deco(fn: Callable) -> Callable:
        _LABELERS[name] = fn
        return fn
    return deco


def labelers() -> dict[str, Callable]:
    """The registered labelers (built-ins imported on first call), in registration order."""
    for mod in _BUILTIN:
        importlib.import_module(f"{__name__}.{mod}")
    return dict(_LABELERS)


def instances_in_view(frame: FrameCapture) -> np.ndarray:
    """Sorted ids of the instances with at least one pixel or LiDAR return in the frame (cached
    on ``frame``)."""
    got = getattr(frame, "_in_view", None)
    if got is not None:
        return got
    ids = [np.zeros(0, np.int64)]
    for s in frame.sensors:
        a = s.data.instance
        if a is not None:
            ids.append(np.flatnonzero(np.bincount(np.asarray(a[0]).ravel())))
    u = np.unique(np.concatenate(ids))
    frame._in_view = u[u > 0]
    return frame._in_view


def label_frame(scene, frame: FrameCapture) -> dict:
    """Every registered labeler's records for one frame (the ``labels.json`` content)."""
    from ._geometry import instance_geometry

    g = instance_geometry(scene)
    ids = instances_in_view(frame)
    lt = scene.layers
    out: dict[str, Any] = {"format": FORMAT, "format_version": FORMAT_VERSION, "frame": int(frame.frame),
                           "instances": {str(int(i)): {"name": g.names[i], "prefab": g.prefabs[i],
                                                       "layer": int(g.layer[i]),
                                                       "layer_name": lt[int(g.layer[i])].name if int(g.layer[i]) in lt
                                                       else str(int(g.layer[i]))} for i in ids}}
    for fn in labelers().values():
        out.update(fn(scene, frame))
    return out


def _np_default(o):
    if isinstance(o, np.ndarray):
        return np.round(o, 6).tolist() if o.dtype.kind == "f" else o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"cannot write {type(o).__name__} to labels.json")


def dumps(lab: dict) -> bytes:
    """Compact deterministic JSON of a :func:`label_frame` result (arrays rounded to 6 decimals)."""
    text = json.dumps(lab, sort_keys=True, separators=(",", ":"), allow_nan=False, default=_np_default)
    return (text + "\n").encode()


def label_files(scene, rig, raw: dict[str, Any], world_from_rig: np.ndarray, frame: int) -> dict[str, bytes]:
    """``labels.json`` (and ``calib.txt`` when the rig has a LiDAR or a camera) of one frame, as
    bytes: what generation adds to the frame folder. ``raw``: sensor name -> its one-frame output."""
    fc = FrameCapture(int(frame), np.asarray(world_from_rig, np.float64),
                      [SensorCapture(s.name, s.kind, s.spec, np.asarray(s.rig_from_sensor, float), raw[s.name])
                       for s in rig.sensors])
    lab = label_frame(scene, fc)
    files = {LABELS_FILE: dumps(lab)}
    kitti = (lab.get("calib") or {}).get("kitti")
    if kitti:
        from .calib import kitti_calib_text
        files[CALIB_FILE] = kitti_calib_text(kitti).encode()
    return files


def labels_path(frame) -> Path:
    """Path of a dataset frame's ``labels.json`` (a :class:`sim.io.dataset.Frame`)."""
    return Path(frame._ds.root) / "frames" / frame.id / LABELS_FILE


def read_labels(frame) -> dict | None:
    """A dataset frame's labels (``labels.json``), or None for a dataset written without them."""
    p = labels_path(frame)
    if f"frames/{frame.id}/{LABELS_FILE}" not in frame.record.get("files", {}) or not p.is_file():
        return None
    return json.loads(p.read_text(encoding="utf-8"))
