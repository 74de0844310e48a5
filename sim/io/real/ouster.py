"""Ouster pcap/OSF recordings through ouster-sdk, and the spec from Ouster metadata JSON."""
from __future__ import annotations

import json
import os
import re
import warnings
from pathlib import Path

import numpy as np

from ...errors import ConfigError, SimgenError
from ...sensors.spec import LidarSpec
from .frames import RealFrame, RealSequence
from .kitti import read_kitti_poses


def _ouster_meta_dict(meta) -> dict:
    if isinstance(meta, (str, os.PathLike)):
        p = Path(meta)
        if not p.is_file():
            raise ConfigError(str(p), None, "file not found")
        try:
            return json.loads(p.read_text(encoding="utf-8"))
        except ValueError as e:
            raise ConfigError(str(p), None, f"unreadable JSON ({e})") from None
    if isinstance(meta, dict):
        return meta
    # an ouster.sdk SensorInfo
    return json.loads(meta.to_json_string()) if hasattr(meta, "to_json_string") else json.loads(meta.updated_metadata_string())


# Range limits per Ouster product family (prod_line prefix): (min m, max m, source). Real returns
# are never clipped by these (the projection keeps every point); they set the spec's range limits
# (depth PNG scale, simulation). [ISSUE2]: simgen issue 2 (Ouster 0.3-120 m, the OS1 class);
# [ISSUE18]: simgen issue 18 (an OS-2 returns up to about 330 m); [ASSUMED]: no datasheet at hand.
OUSTER_RANGE_LIMITS: dict[str, tuple[float, float, str]] = {
    "OS-0": (0.3, 100.0, "[ASSUMED] OS-0 short-range class (about 100 m max); min 0.3 m [ISSUE2]"),
    "OS-1": (0.3, 120.0, "[ISSUE2] OS-1 0.3-120 m"),
    "OS-2": (0.3, 350.0, "[ISSUE18] OS-2 returns up to about 330 m; max 350 m [ASSUMED]; min 0.3 m [ISSUE2]"),
}
_DEFAULT_LIMITS = (0.3, 120.0, "[ISSUE2] Ouster 0.3-120 m (product line not in the table)")


def ouster_range_limits(meta) -> tuple[float, float, str]:
    """(min_range m, max_range m, source) for Ouster metadata: ``config_params.min_range_threshold_cm``
    where the metadata has it (fw >= 3), else :data:`OUSTER_RANGE_LIMITS` by product line."""
    d = _ouster_meta_dict(meta)
    prod = re.sub(r"^OS-?", "OS-", str(d.get("prod_line") or (d.get("sensor_info") or {}).get("prod_line") or "").upper())
    lo, hi, src = next((v for k, v in OUSTER_RANGE_LIMITS.items() if prod.startswith(k)), _DEFAULT_LIMITS)
    thr = (d.get("config_params") or {}).get("min_range_threshold_cm")
    if isinstance(thr, (int, float)) and thr > 0:
        lo, src = float(thr) / 100.0, src + f"; min {float(thr) / 100.0:g} m from metadata min_range_threshold_cm"
    return float(lo), float(hi), src


def spec_from_ouster_metadata(meta, *, min_range: float | None = None, max_range: float | None = None) -> LidarSpec:
    """A :class:`LidarSpec` from Ouster sensor metadata (a JSON path, its dict, or an
    ``ouster.sdk`` SensorInfo): beam altitude/azimuth angles, beam origin offset (mm -> m),
    lidar_to_sensor_transform (mm -> m), columns per frame and frame rate. Both the flat (fw 2.x)
    and the nested (``beam_intrinsics``, ``lidar_data_format``, ``config_params``) layouts work.
    Range limits default to :func:`ouster_range_limits` (per product line, with the source in
    ``spec.source``)."""
    d = _ouster_meta_dict(meta)
    lo, hi, range_src = ouster_range_limits(d)
    if min_range is not None or max_range is not None:
        range_src = "given"
    min_range = lo if min_range is None else float(min_range)
    max_range = hi if max_range is None else float(max_range)
    bi = d.get("beam_intrinsics", d)
    try:
        alt = [float(a) for a in bi["beam_altitude_angles"]]
        az = [float(a) for a in bi["beam_azimuth_angles"]]
    except (KeyError, TypeError, ValueError):
        raise ConfigError(None, "beam_intrinsics", "Ouster metadata without beam_altitude_angles / beam_azimuth_angles") from None
    n_mm = float(bi.get("lidar_origin_to_beam_origin_mm", d.get("lidar_origin_to_beam_origin_mm", 0.0)))
    l2s = bi.get("lidar_to_sensor_transform") or d.get("lidar_to_sensor_transform") \
        or (d.get("lidar_intrinsics") or {}).get("lidar_to_sensor_transform")
    T = np.eye(4) if l2s is None else np.asarray(l2s, float).reshape(4, 4).copy()
    T[:3, 3] *= 1e-3
    fmt = d.get("lidar_data_format") or d.get("data_format") or {}
    cols = fmt.get("columns_per_frame")
    mode = d.get("lidar_mode") or (d.get("config_params") or {}).get("lidar_mode") or ""
    if cols is None and "x" in str(mode):
        cols = int(str(mode).split("x")[0])
    if cols is None:
        raise ConfigError(None, "lidar_mode", "Ouster metadata without columns_per_frame / lidar_mode")
    rate = float(str(mode).split("x")[1]) if "x" in str(mode) else 10.0
    order = np.argsort(-np.asarray(alt), kind="stable")
    prod = str(d.get("prod_line") or (d.get("sensor_info") or {}).get("prod_line") or "ouster").lower()
    if not np.all(order == np.arange(len(alt))):
        raise ConfigError(None, "beam_altitude_angles", "expected beams in descending elevation (Ouster order)")
    shift = fmt.get("pixel_shift_by_row")
    if shift is None or len(shift) != len(alt):  # older metadata: derive it as Ouster does
        from ...sensors.presets import ouster_pixel_shift
        shift = ouster_pixel_shift(az, int(cols))
    return LidarSpec(name=prod.replace(" ", "-"), elevation_deg=tuple(alt), azimuth_offset_deg=tuple(-a for a in az),
                     column_shift=tuple(int(v) for v in shift), columns=int(cols), azimuth_start_deg=0.0, azimuth_step_deg=-360.0 / int(cols),
                     min_range=min_range, max_range=max_range, rate_hz=rate,
                     beam_origin_offset_m=n_mm * 1e-3, lidar_to_sensor=tuple(T.ravel().tolist()),
                     source=f"Ouster metadata; range {min_range:g}-{max_range:g} m: {range_src}").validate()


def _ouster_sdk():
    try:
        from ouster.sdk import core, open_source
    except ImportError:
        raise SimgenError("reading Ouster recordings needs ouster-sdk: pip install ouster-sdk") from None
    return core, open_source


def _lidar_packet(info_json: dict, core) -> tuple[str, int | None, int]:
    """(description, lidar packet bytes or None, UDP port) the metadata implies."""
    fmt = info_json.get("lidar_data_format") or info_json.get("data_format") or {}
    cfg = info_json.get("config_params") or {}
    prof = str(fmt.get("udp_profile_lidar") or "LEGACY")
    H = int(fmt.get("pixels_per_column") or len((info_json.get("beam_intrinsics") or info_json).get("beam_altitude_angles", [])))
    W = fmt.get("columns_per_frame") or (info_json.get("lidar_mode") or cfg.get("lidar_mode") or "?").split("x")[0]
    cpp = int(fmt.get("columns_per_packet") or 16)
    port = int(cfg.get("udp_port_lidar") or info_json.get("udp_port_lidar") or 7502)
    size = None
    if prof == "LEGACY":  # 16-byte column header, 12 bytes per pixel, 4-byte column status
        size = cpp * (16 + 12 * H + 4)
    else:
        try:
            size = int(core.PacketFormat(core.SensorInfo(json.dumps(info_json))).lidar_packet_size)
        except Exception:
            size = None
    prod = info_json.get("prod_line") or (info_json.get("sensor_info") or {}).get("prod_line") or "Ouster"
    what = f"{prod} ({H} beams, {W} columns, profile {prof})"
    return what + (f" sending {size}-byte lidar packets" if size else "") + f" on UDP port {port}", size, port


def _disagreement(meta_path, info_json: dict, rec: Path, summary, core) -> str | None:
    """Why the metadata and the pcap's packets disagree, or None if the lidar packets match."""
    desc, size, port = _lidar_packet(info_json, core)
    if size is None or not summary.udp:
        return None
    if summary.udp.get((port, size)):
        return None
    return (f"{meta_path} and {rec} disagree: the metadata describes an {desc}; the pcap holds "
            f"{summary.describe_ports()}")


def read_ouster(recording: str | os.PathLike, meta: str | os.PathLike | None = None, *,
                poses: str | os.PathLike | np.ndarray | None = None, spec: LidarSpec | None = None,
                name: str | None = None, timestamps: str = "auto") -> RealSequence:
    """An Ouster pcap/OSF recording via ouster-sdk (frames are read once, on first access).

    Points: ouster-sdk's ``XYZLut`` (sensor frame, metres) of every pixel with ``RANGE > 0``;
    intensity: ``REFLECTIVITY / 255`` (or ``SIGNAL`` scaled, if no reflectivity);
    ``meta["valid_returns"]``: the number of pixels with RANGE > 0, ``meta["complete"]``: every
    column of the frame arrived. ``poses``: KITTI-format pose file (or (N, 4, 4)) for the frames.
    ``spec`` defaults to :func:`spec_from_ouster_metadata` of the recording's metadata.

    Timestamps (s; ``seq.timestamps`` and each frame's): ``"column"`` = the first valid column's
    measurement timestamp (the sensor clock, ``timestamp_mode``); ``"packet"`` = the capture time of
    the frame's first valid packet (the recording host's clock, UNIX time); ``"auto"`` = column
    where every frame has one, else packet. ``seq.timestamp_source`` says which was taken.

    A pcap that ends inside a packet, or whose last frame is incomplete, is read as far as it goes
    and ``seq.notes`` says how many packets and frames were read; metadata that does not match the
    packets (packet size or UDP port) raises a :class:`SimgenError` saying how they disagree.
    """
    if timestamps not in ("auto", "column", "packet"):
        raise ConfigError(None, "--timestamps", f"expected auto, column or packet, got {timestamps!r}")
    core, open_source = _ouster_sdk()
    rec = Path(recording)
    if not rec.is_file():
        raise ConfigError(str(rec), None, "file not found")
    summary = None
    if rec.suffix.lower() == ".pcap":
        from .pcap import scan_pcap
        summary = scan_pcap(rec)
    if meta is not None and summary is not None:
        why = _disagreement(meta, _ouster_meta_dict(meta), rec, summary, core)
        if why:
            raise SimgenError(why)
    kw = {"meta": [str(meta)]} if meta is not None else {}
    try:
        src = open_source(str(rec), **kw)
    except Exception as e:  # ouster-sdk raises many types on bad files
        raise SimgenError(f"{rec}: cannot open with ouster-sdk ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})") from None
    info = src.sensor_info[0] if hasattr(src, "sensor_info") else src.metadata
    if meta is None and summary is not None:
        why = _disagreement("the metadata found next to it", _ouster_meta_dict(info), rec, summary, core)
        if why:
            raise SimgenError(why)
    if spec is None:
        spec = spec_from_ouster_metadata(meta if meta is not None else info)
    lut = core.XYZLut(info)
    frames: list[RealFrame] = []
    col_t: list[float | None] = []
    pkt_t: list[float | None] = []
    for k, scans in enumerate(src):
        # ouster-sdk >= 0.14 yields a FrameSet/list per frame (one scan per sensor), older a LidarScan
        scan = scans[0] if (isinstance(scans, (list, tuple)) or type(scans).__name__ == "FrameSet") else scans
        if scan is None:
            continue
        fields = list(scan.fields)
        rng_mm = scan.field(core.ChanField.RANGE)
        valid = rng_mm > 0
        xyz = lut(scan)
        inten = None
        if "REFLECTIVITY" in fields:
            inten = scan.field(core.ChanField.REFLECTIVITY).astype(np.float32) / 255.0
        elif "SIGNAL" in fields:
            sig = scan.field(core.ChanField.SIGNAL).astype(np.float32)
            inten = np.clip(sig / max(float(sig.max()), 1.0), 0, 1)
        ts = np.asarray(scan.timestamp)
        tv = ts[ts > 0]
        col_t.append(float(tv[0]) * 1e-9 if tv.size else None)
        pt = np.asarray(getattr(scan, "packet_timestamp", np.zeros(0)))
        pv = pt[pt > 0]
        pkt_t.append(float(pv[0]) * 1e-9 if pv.size else None)
        status = np.asarray(getattr(scan, "status", np.ones(scan.w)))
        cols_in = int(np.count_nonzero(status & 1)) if status.size else scan.w
        frames.append(RealFrame(len(frames), f"{len(frames):06d}", xyz[valid].astype(np.float32), spec,
                                intensity=None if inten is None else inten[valid],
                                meta={"valid_returns": int(np.count_nonzero(valid)), "frame_id": int(scan.frame_id),
                                      "staggered_pixel": np.flatnonzero(valid.ravel()).astype(np.int64),
                                      "complete": cols_in == scan.w, "columns_received": cols_in,
                                      "source": str(rec)}))
    if hasattr(src, "close"):
        src.close()
    if timestamps == "auto":
        timestamps = "column" if col_t and all(t is not None for t in col_t) else "packet"
    chosen = col_t if timestamps == "column" else pkt_t
    stamps = None
    if chosen and all(t is not None for t in chosen):
        stamps = np.asarray(chosen, np.float64)
        for f, t in zip(frames, chosen):
            f.timestamp = t
    P = None
    if poses is not None:
        P = read_kitti_poses(poses) if isinstance(poses, (str, os.PathLike)) else np.asarray(poses, float)
        if len(P) < len(frames):
            raise ConfigError(str(poses), None, f"{len(P)} poses for {len(frames)} frames")
    seq = RealSequence(name or rec.stem, spec, len(frames), lambda i: frames[i], P, stamps, str(rec))
    seq.timestamp_source = None if stamps is None else (
        "column: the first valid column's measurement timestamp (sensor clock)" if timestamps == "column"
        else "packet: the capture time of the frame's first valid packet (recording host clock)")
    partial = [f for f in frames if not f.meta["complete"]]
    if summary is not None and summary.truncated:
        seq.notes.append(f"{rec}: the file ended early (inside packet {summary.packets + 1}, {summary.trailing_bytes} "
                         f"bytes of it present): read {summary.packets} complete packets, {len(frames)} frames"
                         f" ({len(partial)} of them incomplete)")
    elif partial:
        seq.notes.append(f"{rec}: {len(partial)} of {len(frames)} frames are incomplete (frames "
                         f"{', '.join(str(f.index) for f in partial[:5])}: "
                         f"{', '.join(str(f.meta['columns_received']) for f in partial[:5])} of {spec.columns} columns)")
    for n in seq.notes:
        warnings.warn(n, stacklevel=2)
    return seq
