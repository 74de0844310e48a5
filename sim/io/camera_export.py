"""Camera frame export: one folder per frame, written atomically and byte-deterministically.

Folder layout (images H x W, row 0 = top; see :mod:`sim.sensors.camera` for the frames)::

    rgb.png           8-bit RGB
    depth.npy         (H, W) float32 metres along the optical axis (z-depth), 0 = nothing within far
    semantic.png      8-bit greyscale layer ids, 0 = background/sky (the reference's segmentation
                      training format); with ``binary_class``: 0/1 (or 0/``binary_value``) for the
                      layers of that group or layer
    instance.png      16-bit greyscale instance ids (1-based index into the scene's instances), 0 = none
    semantic_vis.png  layer colours from the scene's layer table (black = background)
    meta.json         intrinsics (fx fy cx cy width height, K), world_from_camera, frame/depth/pixel
                      conventions, layer table (ids, names, colours, groups), seed, appearance,
                      simgen version

Each frame folder is built in a temp folder next to it and renamed into place
(:func:`sim.io.atomic.atomic_dir`); with ``atomic_folder=False`` (adding camera files to an
existing frame folder) every file is still written to a temp file in the same folder and moved
into place with ``os.replace``. PNGs are written by Pillow with fixed options and no metadata
chunks, so the same pixels give the same bytes. Everything is checked before anything is
written: a layer id above 255 (8-bit ``semantic.png``) or an instance id above 65535
(16-bit ``instance.png``) raises :class:`~sim.errors.ConfigError`.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..layers import LayerTable
from ..sensors.camera import (CAMERA_FRAME_CONVENTION, DEPTH_CONVENTION, PIXEL_CONVENTION, Appearance,
                              CameraSpec, Frames)
from .atomic import atomic_dir, atomic_write_bytes, json_bytes, npy_bytes, png_bytes, read_png

# OpenCV camera axes (x right, y down, z forward) in simgen's camera frame (x forward, y left, z up)
BODY_FROM_OPTICAL = np.array([[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
OPENCV_FRAME_CONVENTION = ("world_from_camera_opencv = world_from_camera @ [[0,0,1,0],[-1,0,0,0],[0,-1,0,0],[0,0,0,1]]: "
                           "x right, y down, z forward; pixel = (K @ p)[:2] / p[2], no distortion")

FORMAT = "simgen-camera-frame"
FORMAT_VERSION = 1
FILES = {
    "rgb.png": "8-bit RGB image, row 0 = top",
    "depth.npy": "float32 (H, W) metres along the optical axis (z-depth), 0 = nothing within far",
    "semantic.png": "8-bit greyscale layer ids (see layers), 0 = background/sky",
    "instance.png": "16-bit greyscale instance ids (1-based index into the scene's instances), 0 = none",
    "semantic_vis.png": "layer colours from the layer table, black = background",
}


def _layers(frames: Frames) -> LayerTable:
    return frames.layers if isinstance(frames.layers, LayerTable) else LayerTable.builtin()


def _binary_ids(frames: Frames, binary_class: str | None) -> list[int] | None:
    if binary_class is None:
        return None
    if not isinstance(binary_class, str) or not binary_class:
        raise ConfigError(None, "binary_class", f"expected a layer or group name, got {binary_class!r}")
    return _layers(frames).group_ids(binary_class)


def check_exportable(frames: Frames, binary_class: str | None = None, binary_value: int = 1) -> None:
    """Raise ConfigError if the frames cannot be written in this format (nothing is written)."""
    if not isinstance(frames, Frames):
        raise ConfigError(None, "frames", f"expected Frames, got {type(frames).__name__}")
    if isinstance(binary_value, bool) or not isinstance(binary_value, (int, np.integer)) or not 1 <= binary_value <= 255:
        raise ConfigError(None, "binary_value", f"expected an integer in 1..255, got {binary_value!r}")
    _binary_ids(frames, binary_class)
    if frames.semantic is not None and binary_class is None and frames.semantic.size:
        top = int(frames.semantic.max())
        if top > 255:
            lt = _layers(frames)
            name = lt[top].name if top in lt else "?"
            raise ConfigError(None, "semantic", f"semantic.png is 8-bit but layer '{name}' has id {top} > 255 "
                              "(renumber the layer, or export one class with binary_class=...)")
    if frames.instance is not None and frames.instance.size:
        top = int(frames.instance.max())
        if top > 65535:
            raise ConfigError(None, "instance", f"instance.png is 16-bit but instance id {top} > 65535")


def frame_meta(frames: Frames, i: int, *, binary_class: str | None = None, binary_value: int = 1) -> dict:
    """The meta.json content of frame i."""
    from .. import __version__

    spec = frames.spec
    fx, fy, cx, cy = spec.intrinsics
    ids = _binary_ids(frames, binary_class)
    app = frames.appearance if isinstance(frames.appearance, Appearance) else Appearance.default()
    files = {k: v for k, v in FILES.items() if
             (k == "rgb.png" and frames.rgb is not None) or (k == "depth.npy" and frames.depth is not None)
             or (k not in ("rgb.png", "depth.npy") and frames.semantic is not None)}
    if ids is not None and "semantic.png" in files:
        files["semantic.png"] = (f"8-bit greyscale, {binary_value} = class '{binary_class}' (layer ids {ids}), "
                                 "0 = everything else")
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "simgen_version": __version__,
        "scene": frames.scene_name,
        "scene_seed": frames.scene_seed,
        "frame_index": int(i),
        "camera": spec.to_json(),
        "intrinsics": {"fx": fx, "fy": fy, "cx": cx, "cy": cy, "width": spec.width, "height": spec.height,
                       "K": spec.K.tolist(), "fovy_deg": spec.fovy, "fovx_deg": spec.fovx,
                       "near": spec.near, "far": spec.far, "pixel_convention": PIXEL_CONVENTION},
        "world_from_camera": np.asarray(frames.poses[i], np.float64).tolist(),
        "camera_frame": CAMERA_FRAME_CONVENTION,
        # the same camera in the OpenCV convention (x right, y down, z forward), K above, no distortion
        "world_from_camera_opencv": (np.asarray(frames.poses[i], np.float64) @ BODY_FROM_OPTICAL).tolist(),
        "camera_frame_opencv": OPENCV_FRAME_CONVENTION,
        "distortion": {"model": "plumb_bob", "coefficients": [0.0, 0.0, 0.0, 0.0, 0.0]},
        "depth_convention": DEPTH_CONVENTION,
        "files": files,
        "layers": _layers(frames).to_json(),
        "binary_class": None if ids is None else {"name": binary_class, "layer_ids": ids, "value": int(binary_value)},
        "seed": frames.seed,
        "appearance": app.to_json(),
    }


DEPTH_CONTAINER = "depth.zst"


def depth_encoding(spec: CameraSpec) -> dict:
    """meta.json ``encoding`` of a compact frame's depth (:mod:`sim.io.compact`)."""
    from . import compact as cz

    dt = "uint16" if float(spec.far) / cz.RANGE_STEP_M < 65534.0 else "uint32"
    return {"name": cz.ENCODING, "container": DEPTH_CONTAINER,
            "depth": {"array": "depth", "dtype": dt, "meters_per_step": cz.RANGE_STEP_M,
                      "decode": "depth_m = q * meters_per_step; 0 = nothing within far",
                      "max_error_m": cz.RANGE_STEP_M / 2}}


def read_depth(folder: str | os.PathLike) -> np.ndarray:
    """(H, W) float32 depth of a camera frame folder: ``depth.npy``, or a compact frame's
    ``depth.zst`` decoded (a damaged one raises SimgenError naming it)."""
    from . import compact as cz

    p = Path(folder)
    if (p / "depth.npy").is_file():
        return np.load(p / "depth.npy", allow_pickle=False)
    arr = cz.read_container(p / DEPTH_CONTAINER)
    return cz.dequantize_range(arr["depth"], cz.RANGE_STEP_M)


COMPACT_PNG_LEVEL = 1  # zlib level of a compact frame's PNGs: ~3x faster than 6, ~20 % larger


def frame_files(frames: Frames, i: int = 0, binary_class: str | None = None, binary_value: int = 1, *,
                compact: bool = False, float_depth: bool = False, vis: bool | None = None) -> dict[str, bytes]:
    """File name -> content of frame i's folder (what :func:`write_frame` writes; for dataset
    writers that place the files themselves). Call :func:`check_exportable` first. ``compact``
    stores the depth quantised in ``depth.zst`` (:func:`depth_encoding`) instead of
    ``depth.npy`` (kept too with ``float_depth``), writes its PNGs at zlib level
    :data:`COMPACT_PNG_LEVEL` (lossless either way) and skips ``semantic_vis.png`` unless
    ``vis`` (default: on for v1 frames, off for compact ones)."""
    vis = (not compact) if vis is None else bool(vis)
    lvl = {"compress_level": COMPACT_PNG_LEVEL} if compact else {}
    out: dict[str, bytes] = {}
    if frames.rgb is not None:
        out["rgb.png"] = png_bytes(np.ascontiguousarray(frames.rgb[i], np.uint8), **lvl)
    if frames.depth is not None and compact:
        from . import compact as cz

        dep = np.asarray(frames.depth[i], np.float32)
        valid = np.isfinite(dep) & (dep > 0)
        out[DEPTH_CONTAINER] = cz.pack({"depth": cz.quantize_range(dep, valid, float(frames.spec.far))}, delta=("depth",))
    if frames.depth is not None and (not compact or float_depth):
        out["depth.npy"] = npy_bytes(np.ascontiguousarray(frames.depth[i], np.float32))
    if frames.semantic is not None:
        sem = frames.semantic[i]
        ids = _binary_ids(frames, binary_class)
        lut = _layers(frames).palette()
        if ids is not None:
            mask = np.isin(sem, ids)
            out["semantic.png"] = png_bytes(mask.astype(np.uint8) * np.uint8(binary_value), **lvl)
            colours = np.zeros(sem.shape + (3,), np.uint8)
            colours[mask] = lut[ids[0]] if ids[0] < len(lut) else 255
        else:
            out["semantic.png"] = png_bytes(sem.astype(np.uint8), **lvl)
            colours = lut[np.minimum(sem, len(lut) - 1)]
        if vis:
            out["semantic_vis.png"] = png_bytes(np.ascontiguousarray(colours), **lvl)
    if frames.instance is not None:
        out["instance.png"] = png_bytes(frames.instance[i].astype(np.uint16), **lvl)
    meta = frame_meta(frames, i, binary_class=binary_class, binary_value=binary_value)
    if "semantic_vis.png" not in out:
        meta["files"].pop("semantic_vis.png", None)
    if compact and frames.depth is not None:
        meta["encoding"] = depth_encoding(frames.spec)
        meta["files"] = {k: v for k, v in meta["files"].items() if k != "depth.npy" or "depth.npy" in out}
        meta["files"][DEPTH_CONTAINER] = "depth quantised (see encoding)"
    out["meta.json"] = json_bytes(meta)
    return out


_frame_files = frame_files  # older name


def write_frame(path: str | os.PathLike, frames: Frames, i: int = 0, *, binary_class: str | None = None,
                binary_value: int = 1, atomic_folder: bool = True, fsync: bool = False) -> Path:
    """Write frame i of ``frames`` to the folder ``path`` (see the module docstring)."""
    check_exportable(frames[i], binary_class, binary_value)
    files = frame_files(frames, i, binary_class, binary_value)
    path = Path(path)
    if atomic_folder:
        with atomic_dir(path, fsync=fsync) as tmp:
            for name, data in files.items():
                atomic_write_bytes(tmp / name, data)
    else:
        for name, data in files.items():
            atomic_write_bytes(path / name, data, fsync=fsync)
    return path


def write_frames(out_dir: str | os.PathLike, frames: Frames, *, start: int = 0, binary_class: str | None = None,
                 binary_value: int = 1, fsync: bool = False) -> Path:
    """Write every frame to ``out_dir/NNNNNN/`` (numbered from ``start``); returns ``out_dir``.
    All frames are checked before the first is written."""
    check_exportable(frames, binary_class, binary_value)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for i in range(len(frames)):
        write_frame(out / f"{start + i:06d}", frames, i, binary_class=binary_class, binary_value=binary_value,
                    fsync=fsync)
    return out


def read_frame(path: str | os.PathLike) -> Frames:
    """Read a frame folder back as a one-frame :class:`Frames` (semantic as uint16, instance uint32)."""
    p = Path(path)
    meta = json.loads((p / "meta.json").read_text())
    if meta.get("format") != FORMAT:
        raise ConfigError(str(p / "meta.json"), "format", f"not a simgen camera frame (format {meta.get('format')!r})")
    spec = CameraSpec(**meta["camera"]).validate(str(p / "meta.json"))
    rd = (lambda name, f: f(p / name)[None] if (p / name).is_file() else None)
    rgb = rd("rgb.png", read_png)
    depth = read_depth(p)[None] if (p / "depth.npy").is_file() or (p / DEPTH_CONTAINER).is_file() else None
    sem = rd("semantic.png", read_png)
    inst = rd("instance.png", read_png)
    app = meta.get("appearance") or {}
    return Frames(spec=spec, poses=np.asarray(meta["world_from_camera"], np.float64)[None], rgb=rgb, depth=depth,
                  semantic=None if sem is None else sem.astype(np.uint16),
                  instance=None if inst is None else inst.astype(np.uint32),
                  layers=LayerTable.from_json(meta["layers"]),
                  appearance=Appearance(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in app.items()}),
                  seed=meta.get("seed"), scene_name=meta.get("scene", ""), scene_seed=meta.get("scene_seed"))


def own_frame(path: str | os.PathLike) -> bool:
    """True if ``path`` is a frame folder :func:`write_frame` wrote (only its files; meta.json's
    format says so): what ``simgen render --out`` may replace without ``--overwrite``."""
    from .outdir import own_scan_folder
    return own_scan_folder(FORMAT, FILES)(Path(path))
