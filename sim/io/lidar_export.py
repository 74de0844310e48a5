"""LiDAR scan export: one folder per scan, written atomically and byte-deterministically.

Folder layout (every panorama is H x W in the convention of :mod:`sim.sensors.spec`: row 0 = the
highest beam, column 0 = azimuth +180 deg (straight behind), azimuth decreasing with the column
index, i.e. clockwise seen from above; column W/2 looks forward along +x)::

    range.npy          (H, W) float32 metres from the lidar origin, 0 = no return
    intensity.npy      (H, W) float32 in [0, 1], 0 = no return
    label.npy          (H, W) uint16 semantic layer id, 0 = none (ids: meta.json "layers")
    instance.npy       (H, W) uint32 instance id, 0 = none
    depth.png          8-bit greyscale depth, linear (see below)
    intensity.png      8-bit greyscale intensity: round(I * 255)
    depth_vis.png      colourised depth for people (turbo colormap, black = no return)
    intensity_vis.png  colourised intensity (viridis, black = no return)
    label_vis.png      layer colours from the layer table (black = none)
    points.bin         KITTI velodyne: (N, 4) float32 x, y, z, intensity, sensor frame
    points.label       SemanticKITTI: (N,) uint32 = (instance & 0xFFFF) << 16 | layer
    points_pixel.npy   (N,) uint32 flat pixel index (row * W + column) of each point
    meta.json          sensor, spec, pose, angles, encodings, seed, version, layer table

Points are the returns only (``hit``), in row-major pixel order (row 0 first, then by column),
so ``points_pixel`` is strictly increasing and ``range.ravel()[points_pixel]`` are their ranges.

**8-bit depth (depth.png)**, as in the reference thesis (section 2.6.2: "the 32 bit float
distances can be quantized down to 8 bits, so that the biggest value 255 is scaled to the maximum
real-world range of the LiDAR sensor"; its COLD example, Fig. 4.3, shows black = 0 m and white =
distances at and above the 8 m maximum): ``v = floor(range / max_range * 255 + 0.5)`` (round to
nearest, halves up), clipped to [0, 255], so 0 = 0 m and 255 = ``max_range`` (and beyond).
Decoding is ``range = v / 255 * max_range``; the round-trip error is at most
``max_range / 510``. Pixels with no return get ``no_return_value``: **0 by default** (black, as
"no data"; the thesis does not say), or 255 (white, "nothing within max range", which is what the
COLD images show for open doorways). The no-return code is reserved: a real return that would
round to it is stored one step away (1, resp. 254), so every return decodes to a positive range;
for those few pixels (ranges below ``max_range / 510``, resp. at or above
``max_range * 254.5 / 255``) the error is at most ``max_range / 255``. Returns beyond
``max_range`` (the ray caster reports none) saturate.
"""
from __future__ import annotations

import functools
import os
import warnings
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from ..scan import ScanBatch
from .atomic import atomic_dir, json_bytes, npy_bytes, png_bytes, read_png

FORMAT = "simgen-lidar-scan"
FORMAT_VERSION = 1

PANORAMA_CONVENTION = (
    "H x W panorama in the sensor frame (x forward, y left, z up). Row 0 = the highest beam, rows "
    "in descending elevation (row_elevation_deg). Column 0 = azimuth +180 deg (straight behind); "
    "azimuth decreases with the column index (clockwise seen from above): column W/4 looks left "
    "(+y), W/2 forward (+x), 3W/4 right (-y); column_azimuth_deg gives each column's mean "
    "sensor-frame azimuth. Ouster panoramas are destaggered (pixel (i, j) = the shot of beam i at "
    "encoder column j - column_shift[i]), so Ouster's per-beam azimuth offsets shift every column "
    "by a few degrees (each file's meta.json says by how much: panorama_convention). range is metres "
    "from the lidar origin, 0 = no return."
)



def panorama_convention(spec) -> str:
    """:data:`PANORAMA_CONVENTION` with this spec's actual numbers: the elevation of the first and
    last row, the sensor-frame azimuth of columns 0, W/4, W/2 and 3W/4 and the step per column
    (per-beam azimuth offsets and ``lidar_to_sensor`` included), and the destagger note for
    specs with a ``column_shift``."""
    az = spec.column_azimuth_deg()
    el = spec.row_elevation_deg()
    H, W = spec.shape
    step = float(spec.azimuth_step_deg)
    cols = ", ".join(f"column {j} looks at {az[j]:+.2f} deg" for j in sorted({0, W // 4, W // 2, 3 * W // 4}) if j < W)
    text = (f"{H} x {W} panorama in the sensor frame (x forward, y left, z up). Row 0 = the highest beam "
            f"({el[0]:+.2f} deg), rows in descending elevation to {el[-1]:+.2f} deg (row_elevation_deg). "
            f"Azimuth {'decreases' if step < 0 else 'increases'} with the column index by {abs(step):.4g} deg a column "
            f"({'clockwise' if step < 0 else 'counter-clockwise'} seen from above): {cols} "
            f"(+90 = left, 0 = forward, -90 = right); column_azimuth_deg gives each column's mean sensor-frame azimuth.")
    if spec.column_shift is not None:
        a = np.deg2rad(spec.azimuth_start_deg)
        v = spec.lidar_to_sensor_matrix[:3, :3] @ np.array([np.cos(a), np.sin(a), 0.0])
        enc = float(np.degrees(np.arctan2(v[1], v[0])))
        enc = 180.0 if np.isclose(enc, -180.0) else enc
        text += (f" Destaggered (pixel (i, j) = the shot of beam i at encoder column j - column_shift[i]); the "
                 f"per-beam azimuth offsets put column 0 at {az[0]:+.2f} deg instead of the encoder's "
                 f"{enc:+.2f} deg.")
    return text + " range is metres from the lidar origin, 0 = no return."


SEMANTICKITTI_LABEL = ("uint32 per point = (instance & 0xFFFF) << 16 | layer; instance ids above "
                       "65535 wrap (only their lower 16 bits are kept)")

FILES = {
    "range.npy": "(H, W) float32 metres, 0 = no return",
    "intensity.npy": "(H, W) float32 [0, 1], 0 = no return",
    "label.npy": "(H, W) uint16 layer id, 0 = none",
    "instance.npy": "(H, W) uint32 instance id, 0 = none",
    "depth.png": "8-bit greyscale depth (depth_png)",
    "intensity.png": "8-bit greyscale intensity (intensity_png)",
    "depth_vis.png": "colourised depth, for people (not data)",
    "intensity_vis.png": "colourised intensity, for people (not data)",
    "label_vis.png": "layer colours, for people (not data)",
    "points.bin": "KITTI velodyne: (N, 4) float32 little-endian x, y, z, intensity; sensor frame; returns only, row-major pixel order",
    "points.label": "SemanticKITTI: (N,) uint32 little-endian, " + SEMANTICKITTI_LABEL,
    "points_pixel.npy": "(N,) uint32 flat pixel index row * W + column of each point",
    "meta.json": "this file",
}

DEPTH_VIS_CMAP = "turbo"
INTENSITY_VIS_CMAP = "viridis"


# -- 8-bit encodings ------------------------------------------------------------------------
def _check_no_return_value(v: int) -> int:
    if v not in (0, 255):
        raise ValueError(f"no_return_value must be 0 or 255, got {v!r}")
    return int(v)


def depth_to_png8(range_m: np.ndarray, max_range: float, *, no_return_value: int = 0,
                  hit: np.ndarray | None = None) -> np.ndarray:
    """Quantise ranges (metres) to uint8: 0 = 0 m, 255 = ``max_range`` (and beyond), linear.

    ``v = floor(r / max_range * 255 + 0.5)``; no-return pixels (``hit`` False, or where ``hit`` is
    not given: range <= 0 or not finite) get ``no_return_value`` (0 or 255) and returns are kept
    one step away from that code (see the module docstring).
    """
    nr = _check_no_return_value(no_return_value)
    if not max_range > 0:
        raise ValueError(f"max_range must be > 0, got {max_range!r}")
    r = np.asarray(range_m, np.float64)
    valid = np.isfinite(r) & (r > 0)
    if hit is not None:
        valid &= np.asarray(hit, bool)
    q = np.floor(np.where(valid, r, 0.0) / float(max_range) * 255.0 + 0.5)
    lo, hi = (1.0, 255.0) if nr == 0 else (0.0, 254.0)
    q = np.clip(q, lo, hi)
    return np.where(valid, q, nr).astype(np.uint8)


def png8_to_range(png: np.ndarray, max_range: float, *, no_return_value: int = 0) -> np.ndarray:
    """Inverse of :func:`depth_to_png8`: float32 metres, 0 where the pixel is ``no_return_value``."""
    nr = _check_no_return_value(no_return_value)
    v = np.asarray(png)
    r = v.astype(np.float64) / 255.0 * float(max_range)
    return np.where(v == nr, 0.0, r).astype(np.float32)


def intensity_to_png8(intensity: np.ndarray) -> np.ndarray:
    """[0, 1] -> uint8 ``floor(clip(I, 0, 1) * 255 + 0.5)``; NaN -> 0. Error <= 1/510."""
    i = np.nan_to_num(np.asarray(intensity, np.float64), nan=0.0)
    return np.floor(np.clip(i, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def png8_to_intensity(png: np.ndarray) -> np.ndarray:
    return (np.asarray(png).astype(np.float64) / 255.0).astype(np.float32)


# -- KITTI / SemanticKITTI ------------------------------------------------------------------
def pack_semantickitti_label(layer: np.ndarray, instance: np.ndarray, *, warn: bool = True) -> np.ndarray:
    """``(instance & 0xFFFF) << 16 | layer`` as uint32 (warns once if an instance id > 65535)."""
    layer = np.asarray(layer)
    inst = np.asarray(instance).astype(np.uint64)
    if layer.size and int(layer.max()) > 0xFFFF:
        raise ValueError("layer ids must fit 16 bits for SemanticKITTI labels")
    if warn and inst.size and int(inst.max()) > 0xFFFF:
        warnings.warn(f"instance ids above 65535 (max {int(inst.max())}) do not fit the SemanticKITTI "
                      "label's 16 instance bits and wrap (lower 16 bits kept)", RuntimeWarning, stacklevel=2)
    return (((inst & 0xFFFF) << 16) | layer.astype(np.uint64)).astype(np.uint32)


def unpack_semantickitti_label(label: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lab = np.asarray(label, np.uint32)
    return (lab & 0xFFFF).astype(np.uint16), (lab >> 16).astype(np.uint32)


def read_kitti_bin(path: str | os.PathLike) -> np.ndarray:
    """A KITTI velodyne ``.bin``: (N, 4) float32 x, y, z, intensity."""
    raw = np.fromfile(path, dtype="<f4")
    if raw.size % 4:
        raise ValueError(f"{path}: size is not a multiple of 16 bytes (not a KITTI .bin)")
    return raw.reshape(-1, 4).astype(np.float32)


def read_semantickitti_label(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """A SemanticKITTI ``.label``: (layer uint16, instance uint32) per point."""
    return unpack_semantickitti_label(np.fromfile(path, dtype="<u4"))


# -- visualisation --------------------------------------------------------------------------
@functools.lru_cache(maxsize=16)
def _lut(cmap: str) -> np.ndarray:
    """(256, 3) uint8 colours of a matplotlib colormap (through the set-up cache, :mod:`sim.cache`:
    importing matplotlib costs more than writing a scan)."""
    from .. import cache

    def build() -> np.ndarray:
        import matplotlib

        return (np.asarray(matplotlib.colormaps[cmap].resampled(256)(np.arange(256)))[:, :3] * 255.0
                + 0.5).astype(np.uint8)

    lut = cache.get_or_build("lut", cmap, {"cmap": cmap}, build, lambda: cache.dist_files(("matplotlib",)))
    lut = np.array(lut, np.uint8).reshape(256, 3)
    lut.flags.writeable = False
    return lut


def _vis_scale(shape: tuple[int, int], vis_scale: int | str) -> int:
    if vis_scale == "auto":
        h, w = shape
        return max(1, int(round(w / (8.0 * h))))
    s = int(vis_scale)
    if s < 1:
        raise ValueError(f"vis_scale must be a positive integer or 'auto', got {vis_scale!r}")
    return s


def colorize(values8: np.ndarray, valid: np.ndarray, cmap: str, scale: int = 1) -> np.ndarray:
    """(H, W) uint8 codes -> (H * scale, W, 3) uint8 colours through a matplotlib colormap."""
    rgb = _lut(cmap)[np.asarray(values8, np.uint8)]
    rgb[~np.asarray(valid, bool)] = 0
    return np.repeat(rgb, scale, axis=0) if scale > 1 else rgb


def label_colors(label: np.ndarray, palette: np.ndarray | None = None, scale: int = 1) -> np.ndarray:
    """Layer ids -> RGB through ``palette`` (``LayerTable.palette()``; default: built-in layers).

    Ids outside the palette get a fixed pseudo-random colour (same id, same colour); id 0 is black.
    """
    if palette is None:
        from ..layers import LayerTable
        palette = LayerTable.builtin().palette()
    lab = np.asarray(label).astype(np.int64)
    n = int(lab.max()) + 1 if lab.size else 1
    lut = np.zeros((max(n, len(palette)), 3), np.uint8)
    lut[:len(palette)] = palette
    extra = np.arange(len(palette), len(lut), dtype=np.uint64)
    if extra.size:  # hash unknown ids to colours
        h = (extra * np.uint64(2654435761)) & np.uint64(0xFFFFFF)
        lut[len(palette):] = np.stack([(h >> np.uint64(s)) & np.uint64(0xFF) for s in (16, 8, 0)], -1) | 64
    lut[0] = 0
    rgb = lut[lab]
    return np.repeat(rgb, scale, axis=0) if scale > 1 else rgb


# -- writing --------------------------------------------------------------------------------
def _version() -> str:
    import sim
    return sim.__version__


LIDAR_EXTRAS = ("points", "float", "images", "vis")
"""Extra products of a compact scan (``outputs``): KITTI/SemanticKITTI points + pixel index,
float ``.npy`` panoramas, the 8-bit depth/intensity PNGs, the colourised previews."""


def scan_arrays(scan: ScanBatch, i: int) -> dict[str, np.ndarray]:
    """Scan ``i`` of a batch as a dataset stores it: ``hit`` (bool, a finite positive range),
    ``range`` / ``intensity`` float32 (0 where no return; m and [0, 1]), ``label`` uint16 and
    ``instance`` uint32, each (H, W)."""
    rng = np.asarray(scan.range[i], np.float32)
    hit = np.asarray(scan.hit[i], bool) & np.isfinite(rng) & (rng > 0)
    return {"hit": hit, "range": np.where(hit, rng, np.float32(0)).astype(np.float32),
            "intensity": np.where(hit, np.asarray(scan.intensity[i], np.float32), np.float32(0)).astype(np.float32),
            "label": np.asarray(scan.label[i]).astype(np.uint16),
            "instance": np.asarray(scan.instance[i]).astype(np.uint32)}


def scan_files(scan: ScanBatch, i: int = 0, *, scene=None, seed: int | None = None,
               extra_meta: dict | None = None, no_return_value: int = 0, vis: bool = True,
               vis_scale: int | str = "auto", pixel_index: bool = True,
               warn_instance_overflow: bool = True, compact: bool = False,
               outputs: Iterable[str] = ()) -> dict[str, bytes]:
    """The file name -> bytes of one scan folder (what :func:`write_scan` writes).

    ``compact``: the compact encoding (:mod:`sim.io.compact`: ``panorama.zst`` + a small
    meta.json; points derived on read) plus the extras named in ``outputs`` (:data:`LIDAR_EXTRAS`).
    """
    if compact:
        return _compact_scan_files(scan, i, scene=scene, seed=seed, extra_meta=extra_meta,
                                   no_return_value=no_return_value, vis_scale=vis_scale, outputs=outputs,
                                   warn_instance_overflow=warn_instance_overflow)
    spec = scan.spec
    n = len(scan)
    if not (-n <= i < n):
        raise IndexError(f"scan index {i} out of range for a batch of {n}")
    i = int(i) % n
    H, W = spec.shape
    if scan.range.shape[1:] != (H, W):
        raise ValueError(f"scan range shape {scan.range.shape[1:]} does not match the spec's {H} x {W}")
    a = scan_arrays(scan, i)
    rng, inten, label, inst, hit = a["range"], a["intensity"], a["label"], a["instance"], a["hit"]
    max_range = float(spec.max_range)
    nr = _check_no_return_value(no_return_value)

    depth8 = depth_to_png8(rng, max_range, no_return_value=nr, hit=hit)
    inten8 = intensity_to_png8(inten)
    files: dict[str, bytes] = {
        "range.npy": npy_bytes(rng),
        "intensity.npy": npy_bytes(inten),
        "label.npy": npy_bytes(label),
        "instance.npy": npy_bytes(inst),
        "depth.png": png_bytes(depth8),
        "intensity.png": png_bytes(inten8),
    }
    scale = _vis_scale((H, W), vis_scale)
    if vis:
        palette = scene.layers.palette() if scene is not None else None
        dvis = depth_to_png8(rng, max_range, no_return_value=0, hit=hit)
        files["depth_vis.png"] = png_bytes(colorize(dvis, hit, DEPTH_VIS_CMAP, scale))
        files["intensity_vis.png"] = png_bytes(colorize(inten8, hit, INTENSITY_VIS_CMAP, scale))
        files["label_vis.png"] = png_bytes(label_colors(label, palette, scale))

    flat = np.flatnonzero(hit.ravel())  # row-major pixel order
    pts = np.asarray(scan.points[i], np.float32).reshape(-1, 3)[flat]
    kitti = np.empty((len(flat), 4), "<f4")
    kitti[:, :3] = pts
    kitti[:, 3] = inten.ravel()[flat]
    overflow = bool(flat.size and int(inst.ravel()[flat].max()) > 0xFFFF)
    files["points.bin"] = kitti.tobytes()
    files["points.label"] = pack_semantickitti_label(label.ravel()[flat], inst.ravel()[flat],
                                                     warn=warn_instance_overflow).astype("<u4").tobytes()
    if pixel_index:
        files["points_pixel.npy"] = npy_bytes(flat.astype(np.uint32))

    meta: dict[str, Any] = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "simgen_version": _version(),
        "index": i, "seed": int(scan.seed if seed is None else seed),
        "sensor": spec.name, "spec": spec.to_json(), "shape": [H, W],
        "world_from_sensor": np.asarray(scan.poses[i], np.float64).tolist(),
        "row_elevation_deg": spec.row_elevation_deg().tolist(),
        "column_azimuth_deg": spec.column_azimuth_deg().tolist(),
        "min_range": float(spec.min_range), "max_range": max_range,
        "panorama_convention": panorama_convention(spec),
        "returns": int(flat.size),
        "depth_png": {
            "file": "depth.png", "bits": 8, "encoding": "linear", "max_range_m": max_range,
            "meters_per_step": max_range / 255.0,
            "encode": "v = clip(floor(range / max_range * 255 + 0.5), 0, 255): 0 = 0 m, 255 = max_range and beyond",
            "decode": "range = v / 255 * max_range (pixels equal to no_return_value: no return)",
            "rounding": "nearest, halves up",
            "no_return_value": nr,
            "returns_clipped_to": [1, 255] if nr == 0 else [0, 254],
            "reference": "thesis section 2.6.2 (255 = the sensor's maximum real-world range)",
        },
        "intensity_png": {
            "file": "intensity.png", "bits": 8, "encode": "v = floor(clip(I, 0, 1) * 255 + 0.5)",
            "decode": "I = v / 255", "no_return_value": 0,
        },
        "vis": ({"depth_cmap": DEPTH_VIS_CMAP, "intensity_cmap": INTENSITY_VIS_CMAP,
                 "vertical_scale": scale, "no_return_color": [0, 0, 0]} if vis else None),
        "points": {"count": int(flat.size), "frame": "sensor", "order": "row-major pixel order",
                   "kitti_bin": FILES["points.bin"], "semantickitti_label": SEMANTICKITTI_LABEL,
                   "instance_overflow": overflow},
        "layers": scene.layers.to_json() if scene is not None else None,
        "scene": ({"name": scene.name, "seed": int(scene.seed)} if scene is not None else None),
        "files": {k: FILES[k] for k in sorted(files) + ["meta.json"]},
    }
    files["meta.json"] = json_bytes(_with_extra(meta, extra_meta))
    return files


def _with_extra(meta: dict, extra_meta: dict | None) -> dict:
    """``meta`` with the caller's ``extra_meta`` fields added (a clash with a meta field is a bug)."""
    if extra_meta:
        clash = sorted(set(extra_meta) & set(meta))
        if clash:
            raise ValueError(f"extra_meta keys clash with meta.json fields: {', '.join(clash)}")
        meta.update(extra_meta)
    return meta


def _compact_scan_files(scan: ScanBatch, i: int, *, scene, seed, extra_meta, no_return_value, vis_scale,
                        outputs, warn_instance_overflow) -> dict[str, bytes]:
    from . import compact as cz

    outputs = set(outputs)
    bad = sorted(outputs - set(LIDAR_EXTRAS))
    if bad:
        raise ValueError(f"unknown LiDAR outputs {bad} (expected a subset of {list(LIDAR_EXTRAS)})")
    full = scan_files(scan, i, scene=scene, seed=seed, no_return_value=no_return_value, vis="vis" in outputs,
                      vis_scale=vis_scale, pixel_index=True, warn_instance_overflow=warn_instance_overflow) \
        if outputs & {"points", "float", "images", "vis"} else {}
    spec = scan.spec
    n = len(scan)
    i = int(i) % n
    H, W = spec.shape
    a = scan_arrays(scan, i)
    hit = a["hit"]
    max_range = float(spec.max_range)
    arrays = {"range": cz.quantize_range(a["range"], hit, max_range),
              "intensity": cz.quantize_intensity(a["intensity"]), "label": a["label"], "instance": a["instance"]}
    files: dict[str, bytes] = {"panorama.zst": cz.pack(arrays, delta=("range", "intensity"))}
    keep = set()
    if "points" in outputs:
        keep |= {"points.bin", "points.label", "points_pixel.npy"}
    if "float" in outputs:
        keep |= {"range.npy", "intensity.npy", "label.npy", "instance.npy"}
    if "images" in outputs:
        keep |= {"depth.png", "intensity.png"}
    if "vis" in outputs:
        keep |= {"depth_vis.png", "intensity_vis.png", "label_vis.png"}
    files.update({k: v for k, v in full.items() if k in keep})
    described = {**FILES, "panorama.zst": "range, intensity, label, instance (see encoding)"}
    meta: dict[str, Any] = {
        "format": FORMAT, "format_version": 2, "simgen_version": _version(),
        "index": i, "seed": int(scan.seed if seed is None else seed),
        "sensor": spec.name, "spec": spec.to_json(), "shape": [H, W],
        "world_from_sensor": np.asarray(scan.poses[i], np.float64).tolist(),
        "min_range": float(spec.min_range), "max_range": max_range, "returns": int(hit.sum()),
        "encoding": cz.lidar_encoding(max_range),
        "tables": "row_elevation_deg / column_azimuth_deg: LidarSpec.from_json(spec) (sim.io.lidar_export.spec_from_meta); "
                  "panorama layout: see PANORAMA_CONVENTION in sim.io.lidar_export",
        "scene": ({"name": scene.name, "seed": int(scene.seed)} if scene is not None else None),
        "outputs": sorted(outputs),
        "files": {k: described[k] for k in sorted(files) + ["meta.json"]},
    }
    files["meta.json"] = json_bytes(_with_extra(meta, extra_meta))
    return files


def decode_compact(folder: str | os.PathLike, meta: dict) -> dict[str, Any]:
    """The arrays of a compact scan folder: ``range``, ``intensity`` (float32), ``label``,
    ``instance`` (H, W) and the derived ``points`` (N, 4: x, y, z, intensity, as points.bin),
    ``points_layer``, ``points_instance``, ``points_pixel``. A damaged container raises
    :class:`~sim.errors.SimgenError` naming the file."""
    from . import compact as cz

    d = Path(folder)
    enc = meta.get("encoding") or {}
    arr = cz.read_container(d / enc.get("container", "panorama.zst"))
    step = float((enc.get("range") or {}).get("meters_per_step", cz.RANGE_STEP_M))
    H, W = meta["shape"]
    rng = cz.dequantize_range(arr["range"], step).reshape(H, W)
    inten = cz.dequantize_intensity(arr["intensity"]).reshape(H, W)
    label = arr["label"].astype(np.uint16).reshape(H, W)
    inst = arr["instance"].astype(np.uint32).reshape(H, W)
    xyz, flat = cz.points_from_range(spec_from_meta(meta), rng)
    pts = np.empty((len(flat), 4), np.float32)
    pts[:, :3] = xyz
    pts[:, 3] = inten.ravel()[flat]
    return {"range": rng, "intensity": inten, "label": label, "instance": inst, "points": pts,
            "points_layer": label.ravel()[flat], "points_instance": inst.ravel()[flat],
            "points_pixel": flat.astype(np.uint32)}


def write_scan(scan: ScanBatch, i: int, out_dir: str | os.PathLike, *, scene=None,
               seed: int | None = None, extra_meta: dict | None = None, no_return_value: int = 0,
               vis: bool = True, vis_scale: int | str = "auto", pixel_index: bool = True,
               fsync: bool = False, overwrite: bool = True) -> Path:
    """Write scan ``i`` of ``scan`` as the folder ``out_dir`` (atomically; layout: module doc).

    ``scene`` adds the layer table to meta.json and colours label_vis.png with it; ``seed``
    defaults to ``scan.seed``; ``extra_meta`` adds top-level meta.json fields (must not clash);
    ``no_return_value`` (0 or 255) is depth.png's no-return code; ``vis=False`` skips the
    ``*_vis.png`` images; ``vis_scale`` repeats each row of the vis images (an int, or ``"auto"``:
    about W / (8 H), so a 2048 x 128 panorama is shown 256 rows tall and a 361 x 1 scan 45 rows);
    ``pixel_index=False`` skips points_pixel.npy. Returns the folder path.
    """
    files = scan_files(scan, i, scene=scene, seed=seed, extra_meta=extra_meta,
                       no_return_value=no_return_value, vis=vis, vis_scale=vis_scale,
                       pixel_index=pixel_index)
    out_dir = Path(out_dir)
    with atomic_dir(out_dir, overwrite=overwrite, fsync=fsync) as tmp:
        for name in sorted(files):
            (tmp / name).write_bytes(files[name])
    return out_dir


def write_scans(batch: ScanBatch, out_root: str | os.PathLike, names: Iterable[str] | None = None, *,
                scene=None, progress: bool | None = None, **kwargs) -> list[Path]:
    """Write every scan of ``batch`` to ``out_root/<name>`` (default names ``000000``, ...).

    ``progress``: a tqdm bar (default: only for more than 20 scans). Other keywords go to
    :func:`write_scan`. Returns the folder paths.
    """
    out_root = Path(out_root)
    n = len(batch)
    names = [f"{k:06d}" for k in range(n)] if names is None else [str(x) for x in names]
    if len(names) != n:
        raise ValueError(f"got {len(names)} names for {n} scans")
    if len(set(names)) != n:
        raise ValueError("scan folder names must be unique")
    it = range(n)
    if progress or (progress is None and n > 20):
        from tqdm import tqdm
        it = tqdm(it, desc="writing scans", unit="scan")
    return [write_scan(batch, k, out_root / names[k], scene=scene, **kwargs) for k in it]


# -- reading --------------------------------------------------------------------------------
def read_scan(path: str | os.PathLike, *, vis: bool = False) -> dict[str, Any]:
    """Read a scan folder: arrays by file stem plus ``meta`` (the parsed meta.json).

    Keys: ``range``, ``intensity``, ``label``, ``instance``, ``depth_png``, ``intensity_png``,
    ``points`` (N, 4), ``points_layer``, ``points_instance``, ``points_pixel`` (if written),
    ``depth_png_range`` (depth.png decoded to metres), ``meta``; with ``vis=True`` also the
    ``*_vis`` RGB images.
    """
    import json

    d = Path(path)
    if not (d / "meta.json").is_file():
        raise FileNotFoundError(f"{d} is not a scan folder (no meta.json)")
    meta = json.loads((d / "meta.json").read_text(encoding="utf-8"))
    out: dict[str, Any] = {"meta": meta}
    if (meta.get("encoding") or {}).get("container"):
        out.update(decode_compact(d, meta))
    for name in ("range", "intensity", "label", "instance", "points_pixel"):
        f = d / f"{name}.npy"
        if f.is_file():
            out[name] = np.load(f, allow_pickle=False)
    for name in ("depth", "intensity"):
        f = d / f"{name}.png"
        if f.is_file():
            out[f"{name}_png"] = read_png(f)
    if "depth_png" in out:
        enc = meta.get("depth_png", {})
        out["depth_png_range"] = png8_to_range(out["depth_png"], enc.get("max_range_m", meta["max_range"]),
                                               no_return_value=enc.get("no_return_value", 0))
    if (d / "points.bin").is_file():  # stored points (a compact scan's ``outputs: points``) win
        out["points"] = read_kitti_bin(d / "points.bin")
    if (d / "points.label").is_file():
        out["points_layer"], out["points_instance"] = read_semantickitti_label(d / "points.label")
    if vis:
        for name in ("depth_vis", "intensity_vis", "label_vis"):
            f = d / f"{name}.png"
            if f.is_file():
                out[name] = read_png(f)
    return out


def spec_from_meta(meta: dict):
    """The :class:`~sim.sensors.spec.LidarSpec` stored in a scan's meta.json."""
    from ..sensors.spec import LidarSpec
    return LidarSpec.from_json(meta["spec"])


def own_scan(path: str | os.PathLike) -> bool:
    """True if ``path`` is a scan folder :func:`write_scan` wrote (only its files; meta.json's
    format says so): what ``simgen lidar --out`` may replace without ``--overwrite``."""
    from .outdir import own_scan_folder
    return own_scan_folder(FORMAT, FILES)(Path(path))
