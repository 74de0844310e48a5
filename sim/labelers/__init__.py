"""Labelers: pure functions ``(scene, frame) -> records`` computed from what generation already
cast and rendered (no second renderer), stored once per frame in ``frames/NNNNNN/labels.json``
(and a KITTI-style ``calib.txt``).

A labeler is a function ``fn(scene, frame: FrameCapture) -> dict`` registered with
:func:`register_labeler`; its dict's keys become top-level keys of ``labels.json``. Built-in
labelers (one module each, imported on first use): ``boxes2d`` (:mod:`.boxes2d`), ``boxes3d``
(:mod:`.boxes3d`), ``counts`` (:mod:`.counts`), ``calib`` (:mod:`.calib`). Adding one: a module
with a ``@register_labeler("name")`` function and its name in ``_BUILTIN``. ``simgen generate
--labelers LIST|none`` picks some (:func:`parse_labelers`; default all); ``dataset.json`` and
each ``labels.json`` record which ran.

Boxes go to instances whose class layer is a *thing* (:mod:`sim.layers`: cars, people, poles,
trees ...); *stuff* (ground, road, building, fence ...) gets pixel and point counts only.

``labels.json``: compact deterministic columnar JSON (:mod:`._format`, format version 2);
:func:`read_labels` gives it back as one record per box. Boxes and their frames:
:mod:`.boxes2d`, :mod:`.boxes3d`.
"""
from __future__ import annotations

import importlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..errors import ConfigError
from ._format import FORMAT, FORMAT_VERSION, expand, ints

__all__ = ["FrameCapture", "SensorCapture", "register_labeler", "labelers", "label_frame", "label_files",
           "read_labels", "labels_path", "parse_labelers", "LABELS_FILE", "CALIB_FILE", "LABELER_NAMES"]

LABELS_FILE = "labels.json"
CALIB_FILE = "calib.txt"

_BUILTIN = ("boxes2d", "boxes3d", "counts", "calib")
LABELER_NAMES = _BUILTIN  # the built-ins' registered names (= their modules)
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

    def instance_counts(self, s: SensorCapture) -> np.ndarray:
        """``np.bincount`` of sensor ``s``'s instance ids (a LiDAR: over its returns only),
        computed once per frame and sensor for every labeler."""
        cache = self.__dict__.setdefault("_instance_counts", {})
        got = cache.get(s.name)
        if got is None:
            a = np.asarray(s.data.instance[0])
            if s.kind == "lidar":
                a = a[np.asarray(s.data.hit[0])]
            got = cache[s.name] = np.bincount(a.ravel())
        return got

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


def parse_labelers(value, *, field: str = "--labelers") -> list[str]:
    """``--labelers`` / ``labelers=``: None or ``"all"`` -> every labeler; ``"none"`` or ``[]`` ->
    none; else a comma-separated text or a list of registered names (``boxes_2d`` = ``boxes2d``).
    Returned in registration order, each once."""
    known = list(labelers())
    if value is None or value == "all":
        return known
    if isinstance(value, str):
        items = [] if value.strip() == "none" else [x.strip() for x in value.split(",") if x.strip()]
        if not items and value.strip() != "none":
            raise ConfigError(None, field, f"expected a comma-separated list of {', '.join(known)}, or none, got {value!r}")
    else:
        items = [str(x) for x in value]
    bad = [x for x in items if x.replace("_", "") not in known]
    if bad:
        raise ConfigError(None, field, f"expected a comma-separated list of {', '.join(known)}, or none, "
                          f"got unknown labeler {bad[0]!r}")
    want = {x.replace("_", "") for x in items}
    return [k for k in known if k in want]


def instances_in_view(frame: FrameCapture) -> np.ndarray:
    """Sorted ids of the instances with at least one pixel or LiDAR return in the frame (cached
    on ``frame``)."""
    got = getattr(frame, "_in_view", None)
    if got is not None:
        return got
    ids = [np.zeros(0, np.int64)]
    for s in frame.sensors:
        if s.data.instance is not None:
            ids.append(np.flatnonzero(frame.instance_counts(s)))
    u = np.unique(np.concatenate(ids))
    frame._in_view = u[u > 0]
    return frame._in_view


def things_in_view(scene, frame: FrameCapture) -> np.ndarray:
    """:func:`instances_in_view` whose class layer is a thing (these get boxes; cached)."""
    got = getattr(frame, "_things", None)
    if got is None:
        from ._geometry import instance_geometry

        g = instance_geometry(scene)
        ids = instances_in_view(frame)
        ids = ids[ids <= g.count]
        got = frame._things = ids[g.thing[ids]]
    return got


def label_frame(scene, frame: FrameCapture, names: list[str] | None = None) -> dict:
    """The labels of one frame (the ``labels.json`` content) from the labelers ``names``
    (default all registered ones)."""
    from ._geometry import instance_geometry

    g = instance_geometry(scene)
    ids = instances_in_view(frame)
    ids = ids[ids <= g.count]
    todo = labelers()
    names = list(todo) if names is None else names
    out: dict[str, Any] = {"format": FORMAT, "format_version": FORMAT_VERSION, "frame": int(frame.frame),
                           "labelers": list(names),
                           "instances": {"id": ints(ids), "name": [g.names[i] for i in ids],
                                         "prefab": [g.prefabs[i] for i in ids], "layer": ints(g.layer[ids])}}
    for name in names:
        out.update(todo[name](scene, frame))
    return out


def _np_default(o):
    if isinstance(o, np.ndarray):
        return np.round(o, 6).tolist() if o.dtype.kind == "f" else o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"cannot write {type(o).__name__} to labels.json")


def dumps(lab: dict) -> bytes:
    """Compact deterministic JSON of a :func:`label_frame` result (labelers round their numbers,
    :mod:`._format`; a stray array is rounded to 6 decimals)."""
    text = json.dumps(lab, sort_keys=True, separators=(",", ":"), allow_nan=False, default=_np_default)
    return (text + "\n").encode()


def label_files(scene, rig, raw: dict[str, Any], world_from_rig: np.ndarray, frame: int,
                names: list[str] | None = None) -> dict[str, bytes]:
    """``labels.json`` (and ``calib.txt`` when the ``calib`` labeler ran and the rig has a LiDAR
    or a camera) of one frame, as bytes: what generation adds to the frame folder. ``raw``:
    sensor name -> its one-frame output; ``names``: the labelers (default all; ``[]``: no files)."""
    if names is not None and not names:
        return {}
    fc = FrameCapture(int(frame), np.asarray(world_from_rig, np.float64),
                      [SensorCapture(s.name, s.kind, s.spec, np.asarray(s.rig_from_sensor, float), raw[s.name])
                       for s in rig.sensors])
    lab = label_frame(scene, fc, names)
    files = {LABELS_FILE: dumps(lab)}
    kitti = (lab.get("calib") or {}).get("kitti")
    if kitti:
        from .calib import kitti_calib_text
        files[CALIB_FILE] = kitti_calib_text(kitti).encode()
    return files


def labels_path(frame) -> Path:
    """Path of a dataset frame's ``labels.json`` (a :class:`sim.io.dataset.Frame`)."""
    return Path(frame._ds.root) / "frames" / frame.id / LABELS_FILE


def read_labels(frame, *, raw: bool = False) -> dict | None:
    """A dataset frame's labels (``labels.json``) as one record per box (:func:`._format.expand`;
    ``raw``: the file's columnar form), or None for a dataset written without them."""
    p = labels_path(frame)
    if f"frames/{frame.id}/{LABELS_FILE}" not in frame.record.get("files", {}) or not p.is_file():
        return None
    lab = json.loads(p.read_text(encoding="utf-8"))
    return lab if raw else expand(lab, frame._ds.layers)


def dataset_labelers(ds) -> list[str]:
    """The labelers a dataset was generated with: ``dataset.json["labelers"]``, else its first
    frame's ``labels.json["labelers"]``, else (labels from before the flag) every built-in when
    its frames have labels, else none."""
    got = ds.info.get("labelers")
    if got is not None:
        return list(got)
    first = next(iter(ds), None)
    if first is None:
        return []
    lab = read_labels(first, raw=True)
    if lab is None:
        return []
    return list(lab.get("labelers", _BUILTIN))
