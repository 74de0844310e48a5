"""The compact frame encoding: quantised arrays in one zstd-compressed container per sensor.

A container (``panorama.zst`` for a LiDAR scan, ``depth.zst`` for a camera's depth) is a
Zstandard frame (level :data:`ZSTD_LEVEL`, with zstd's content checksum) holding an uncompressed
``.npz`` archive of integer arrays (range, intensity and depth as byte planes of their row-wise
differences, which halves their compressed size; see :func:`pack`); ``meta.json`` next to it states the encoding (``"encoding":
{...}``, see :func:`lidar_encoding`). Quantisation (round to nearest, halves away from zero):

* range: ``q = round(range / step)`` as uint16 when ``max_range / step < 65535`` else uint32,
  ``step`` = :data:`RANGE_STEP_M` (1 mm; error <= 0.5 mm); ``0`` = no return (a return that
  would round to 0 is stored as 1).
* intensity: ``q = round(I * 65535)`` uint16 (error <= 1 / 131070).
* label: uint16 layer id; instance: uint32 instance id (exact).
* camera depth: ``q = round(depth / step)`` like range, 0 = nothing within far.

Points are not stored: :func:`points_from_range` derives them from the range and the sensor's
ray pattern (``ray_o + (range - beam_origin_offset) * ray_d``, float32, as the ray caster makes
them), so they match the cast points within the range precision.

A truncated or damaged container raises :class:`~sim.errors.SimgenError` naming the file (zstd's
checksum catches any flipped bit).
"""
from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from ..errors import SimgenError

ZSTD_LEVEL = 3
RANGE_STEP_M = 0.001
INTENSITY_SCALE = 65535
ENCODING = "simgen-compact-1"

__all__ = ["RANGE_STEP_M", "ENCODING", "pack", "unpack", "read_container", "quantize_range", "dequantize_range",
           "quantize_intensity", "dequantize_intensity", "lidar_encoding", "points_from_range"]


def _delta_shuffle(x: np.ndarray) -> np.ndarray:
    """Unsigned integers -> (itemsize, N) uint8 byte planes of their row-wise differences
    (modular), which zstd compresses about 2x better than the raw range/intensity/depth images."""
    x2 = x.reshape(-1, x.shape[-1]) if x.ndim > 1 else x.reshape(1, -1)
    dl = x2.copy()
    dl[:, 1:] -= x2[:, :-1]  # wraps modulo 2**bits
    return np.ascontiguousarray(dl.view(np.uint8).reshape(-1, x.itemsize).T)


def _undelta_shuffle(planes: np.ndarray, dtype, shape) -> np.ndarray:
    dt = np.dtype(dtype)
    dl = np.ascontiguousarray(planes.T).view(dt).reshape(-1, shape[-1] if len(shape) else 1)
    return np.cumsum(dl, axis=1, dtype=dt).reshape(shape)


def pack(arrays: dict[str, np.ndarray], delta: tuple[str, ...] = ()) -> bytes:
    """A zstd container of named integer arrays (deterministic bytes: npz entries in name
    order); the arrays named in ``delta`` are stored as byte planes of row-wise differences
    (lossless; the ``_header`` entry records dtype, shape and filter of every array)."""
    import json

    import zstandard

    header, store = {}, {}
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        filt = "delta-shuffle" if k in delta and a.dtype.kind == "u" and a.size else "none"
        header[k] = {"dtype": a.dtype.str, "shape": list(a.shape), "filter": filt}
        store[k] = _delta_shuffle(a) if filt != "none" else a
    store["_header"] = np.frombuffer(json.dumps(header, sort_keys=True).encode(), np.uint8)
    buf = io.BytesIO()
    np.savez(buf, **store)
    return zstandard.ZstdCompressor(level=ZSTD_LEVEL, write_checksum=True, write_content_size=True).compress(
        buf.getvalue())


def unpack(data: bytes, source: str = "container") -> dict[str, np.ndarray]:
    """The arrays of a :func:`pack` container; a damaged one raises SimgenError naming ``source``."""
    import json

    import zstandard

    try:
        raw = zstandard.ZstdDecompressor().decompress(data)
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            got = {k: z[k] for k in z.files}
        header = json.loads(got.pop("_header").tobytes().decode()) if "_header" in got else {}
        for k, h in header.items():
            if h["filter"] == "delta-shuffle":
                got[k] = _undelta_shuffle(got[k], h["dtype"], tuple(h["shape"]))
            if got[k].dtype != np.dtype(h["dtype"]) or list(got[k].shape) != h["shape"]:
                raise ValueError(f"array {k!r} is {got[k].dtype} {got[k].shape}, header says {h}")
        return got
    except Exception as e:  # zstd/zip/npy errors: one line, the file named
        msg = str(e).strip().splitlines()[0][:160] if str(e).strip() else type(e).__name__
        raise SimgenError(f"{source}: damaged or truncated compressed file ({msg}); "
                          "`simgen dataset verify` lists every damaged file, re-run the generation to rewrite it") from None


def read_container(path: str | os.PathLike) -> dict[str, np.ndarray]:
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise SimgenError(f"{p}: cannot read ({e.strerror or e})") from None
    return unpack(data, str(p))


def _qdtype(max_value: float, step: float):
    return np.uint16 if max_value / step < 65534.0 else np.uint32


def quantize_range(r: np.ndarray, valid: np.ndarray, max_range: float, step: float = RANGE_STEP_M) -> np.ndarray:
    """Metres -> integer steps (0 = invalid; valid values >= 1)."""
    dt = _qdtype(max_range, step)
    q = np.rint(np.where(valid, np.asarray(r, np.float64), 0.0) / step)
    q = np.clip(q, 1, np.iinfo(dt).max)
    return np.where(valid, q, 0).astype(dt)


def dequantize_range(q: np.ndarray, step: float = RANGE_STEP_M) -> np.ndarray:
    """Integer steps -> float32 metres (0 stays 0)."""
    return (np.asarray(q, np.float64) * step).astype(np.float32)


def quantize_intensity(i: np.ndarray) -> np.ndarray:
    return np.rint(np.clip(np.nan_to_num(np.asarray(i, np.float64)), 0.0, 1.0) * INTENSITY_SCALE).astype(np.uint16)


def dequantize_intensity(q: np.ndarray) -> np.ndarray:
    return (np.asarray(q, np.float64) / INTENSITY_SCALE).astype(np.float32)


def lidar_encoding(max_range: float, step: float = RANGE_STEP_M) -> dict:
    """The ``meta.json["encoding"]`` of a compact LiDAR scan."""
    return {
        "name": ENCODING, "container": "panorama.zst",
        "format": f"zstd (level {ZSTD_LEVEL}, content checksum) of an uncompressed .npz; _header lists each "
                  "array's dtype, shape and filter (delta-shuffle: byte planes of row-wise modular differences)",
        "range": {"array": "range", "dtype": np.dtype(_qdtype(max_range, step)).name, "meters_per_step": step,
                  "decode": "range_m = q * meters_per_step; 0 = no return", "max_error_m": step / 2},
        "intensity": {"array": "intensity", "dtype": "uint16", "decode": f"I = q / {INTENSITY_SCALE}",
                      "max_error": 0.5 / INTENSITY_SCALE},
        "label": {"array": "label", "dtype": "uint16", "decode": "layer id, 0 = none"},
        "instance": {"array": "instance", "dtype": "uint32", "decode": "instance id, 0 = none"},
        "points": "not stored: derived on read from range and the spec's ray pattern "
                  "(ray_o + (range - beam_origin_offset_m) * ray_d, sensor frame)",
    }


def points_from_range(spec, range_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sensor-frame points of the returns of an (H, W) range image of ``spec``: ``(xyz (N, 3)
    float32, flat pixel index (N,))`` in row-major pixel order, computed in float32 exactly as the
    ray caster's post step does (``ray_o + (range - n) * ray_d``)."""
    o, d = spec.ray_pattern()
    o = np.asarray(o, np.float32).reshape(-1, 3)
    d = np.asarray(d, np.float32).reshape(-1, 3)
    r = np.asarray(range_m, np.float32).reshape(-1)
    flat = np.flatnonzero(r > 0)
    t = (r[flat] - np.float32(spec.beam_origin_offset_m)).astype(np.float32)
    pts = (o[flat] + t[:, None] * d[flat]).astype(np.float32)
    return pts, flat
