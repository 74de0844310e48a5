"""The simgen dataset folder: writer (atomic, resumable), verifier, KITTI export and the reader.

Layout::

    DIR/
      dataset.json        format, version, scene, seed, config, sensor calibrations (rig),
                          layer table, per-rule statistics, frame count, sha256 of the index
      frames.jsonl        one JSON object per line, one line per frame, in frame order
      frames/000000/      one folder per frame, one sub-folder per sensor:
        frame.json        this frame's index record (what frames.jsonl lists) + fingerprint
        lidar/...         LiDAR scan files (sim.io.lidar_export: range.npy, label.npy, points.bin ...)
        camera/...        camera files (sim.io.camera_export: rgb.png, semantic.png, depth.npy ...)
      kitti/              optional KITTI odometry layout (:func:`export_kitti`)

A frame record (a line of ``frames.jsonl``)::

    {"frame": 12, "id": "000012", "sequence": "train", "sequence_index": 12,
     "timestamp_s": 6.0,                       # seconds from the sequence start
     "pose": [[4x4]],                          # true world_from_rig (vehicle: rear axle, x forward, z up)
     "pose_noisy": [[4x4]] | null,             # the ground-truth-error model's pose (traversals)
     "sensors": {"lidar": {"kind": "lidar", "dir": "frames/000012/lidar",
                           "world_from_sensor": [[4x4]]}, ...},
     "files": {"frames/000012/lidar/range.npy": {"bytes": 262272, "sha256": "..."}, ...},
     "state": {...}}                           # speed/steering (drive) or sampling attempts (random)

Poses are row-major 4x4 nested lists, world frame z-up, metres. JSON is deterministic (sorted
keys, shortest float repr), so the same seed and config give byte-identical files.

Writing (:class:`DatasetWriter`): every frame folder is written atomically (temp folder +
rename) together with its ``frame.json``; a re-run with the same config skips frames whose
``frame.json`` matches and whose files all have the recorded size and sha256, regenerates the
rest, then rebuilds ``frames.jsonl`` from the ``frame.json`` files in frame order, so a resumed
run ends byte-identical to an uninterrupted one. ``dataset.json`` says ``"complete": false`` until
the last frame is written.

Reading (what trainers import, also as :mod:`sim.dataset`)::

    import sim.dataset
    ds = sim.dataset.open("out/town")
    len(ds), ds.sequences                  # frames, traversal names
    poses = ds.poses()                     # (N, 4, 4) true world_from_rig
    noisy = ds.poses(noisy=True)           # the noisy ground truth (true pose where none)
    f = ds[0]                              # a Frame
    f["lidar"].range                       # (H, W) float32, loaded lazily from range.npy
    f["camera"].rgb                        # (H, W, 3) uint8 from rgb.png
    for f in ds.sequence("gallery"): ...
"""
from __future__ import annotations

import builtins
import hashlib
import json
import math
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from ..errors import ConfigError, SimgenError
from .atomic import atomic_dir, atomic_write_bytes, json_bytes, read_png

FORMAT = "simgen-dataset"
FORMAT_VERSION = 1
FRAME_DIGITS = 6

__all__ = ["FORMAT", "FORMAT_VERSION", "DatasetWriter", "Dataset", "Frame", "SensorData", "open",
           "verify", "VerifyReport", "export_kitti", "jsonl_line", "plain", "frame_id"]


# ---------------------------------------------------------------------------------------------
# deterministic JSON
# ---------------------------------------------------------------------------------------------
def plain(obj: Any) -> Any:
    """``obj`` with numpy scalars/arrays, tuples and paths turned into JSON types."""
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return plain(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        if not math.isfinite(x):
            raise ValueError(f"cannot write a non-finite number ({x!r}) to the dataset index")
        return 0.0 if x == 0.0 else x
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    return obj


def jsonl_line(obj: Any) -> bytes:
    """One compact, deterministic JSON line (sorted keys, shortest float repr, trailing newline)."""
    return (json.dumps(plain(obj), sort_keys=True, separators=(",", ":"), ensure_ascii=False,
                       allow_nan=False) + "\n").encode("utf-8")


def _read_json_dict(path: Path) -> dict:
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError):
        return {}
    return d if isinstance(d, dict) else {}


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with builtins.open(path, "rb") as f:
        while True:
            b = f.read(chunk)
            if not b:
                break
            h.update(b)
    return h.hexdigest()


def frame_id(index: int) -> str:
    return f"{int(index):0{FRAME_DIGITS}d}"


def _mat(T) -> list:
    return np.asarray(T, np.float64).reshape(4, 4).tolist()


# ---------------------------------------------------------------------------------------------
# writer
# ---------------------------------------------------------------------------------------------
class DatasetWriter:
    """Writes a dataset folder frame by frame; resumable (see the module docstring).

    header: the ``dataset.json`` content known before generation (scene, seed, config, rig,
    layers, ...). fingerprint_of: the part of it that decides the frames' content (default: all
    of it); a folder holding a dataset with another fingerprint is refused unless ``overwrite``.
    """

    def __init__(self, root: str | os.PathLike, header: dict, *, fingerprint_of: dict | None = None,
                 overwrite: bool = False, check_hashes: bool = True, command: str = "generate",
                 frames: int | None = None):
        import sim

        from .outdir import WriterLock, check_out, is_dataset

        self.target = self.root = Path(root)
        self.header = plain(header)
        # what decides the bytes of a frame: the config, the format and the code version
        self.fingerprint = _sha256(jsonl_line({"format_version": FORMAT_VERSION, "simgen_version": sim.__version__,
                                               "content": self.header if fingerprint_of is None else fingerprint_of}))
        self.check_hashes = check_hashes
        self.staged = False
        policy = dict(command=command, own=is_dataset, overwrite=overwrite, writes_dataset=True)
        check_out(self.target, **policy)  # refuse before taking the lock (nothing written)
        self._lock = WriterLock(self.target, command).acquire()
        try:
            state = check_out(self.target, **policy)  # again, now that no other writer can change it
            if state == "replace":
                self._stage()
            elif state == "own":
                old = _read_json_dict(self.target / "dataset.json")
                if old.get("fingerprint") != self.fingerprint:
                    if not overwrite:
                        raise ConfigError(str(self.target), "dataset.json",
                                          "this folder holds a dataset made with another scene, seed or config; "
                                          "use another --out folder or --overwrite to replace it")
                    self._stage()
                elif frames is not None and self._frames_present(old) > frames:
                    if not overwrite:
                        n = self._frames_present(old)
                        raise ConfigError(None, "--frames", f"{self.target} holds a dataset of {n} frames and this "
                                          f"run asks for {frames}; re-run with --frames {n} or more to resume or "
                                          "extend it, or use --overwrite (or another --out) for a smaller one")
                    self._stage()
            self.root.mkdir(parents=True, exist_ok=True)
            self._write_header(complete=False, n_frames=None, stats=None, index_sha=None)
        except BaseException:
            self.close()
            raise

    def _frames_present(self, info: dict) -> int:
        """Frames the folder holds: the index's count if complete, else frame folders on disk."""
        if info.get("complete") and isinstance(info.get("frames"), int):
            return int(info["frames"])
        fdir = self.root / "frames"
        ids = [int(p.name) for p in fdir.iterdir() if p.is_dir() and p.name.isdigit()] if fdir.is_dir() else []
        return max(ids) + 1 if ids else 0

    def _stage(self) -> None:
        """Write the new dataset beside the old one (``.NAME.simgen-new``, resumable: a re-run of
        the same command continues it); :meth:`finish` swaps it in atomically."""
        from .outdir import is_dataset, staging_path

        st = staging_path(self.target)
        if not (is_dataset(st) and _read_json_dict(st / "dataset.json").get("fingerprint") == self.fingerprint):
            if st.is_dir() and not st.is_symlink():
                shutil.rmtree(st)  # an earlier, other --overwrite's unfinished staging folder (simgen's own)
            elif st.exists() or st.is_symlink():
                st.unlink()
        self.root = st
        self.staged = True

    def close(self) -> None:
        """Release the writer lock (:meth:`finish` does; call this when giving up)."""
        lock = getattr(self, "_lock", None)
        if lock is not None:
            lock.release()

    def _write_header(self, *, complete: bool, n_frames, stats, index_sha, extra: dict | None = None) -> None:
        import sim

        d = {**self.header, "format": FORMAT, "format_version": FORMAT_VERSION,
             "simgen_version": sim.__version__, "fingerprint": self.fingerprint, "complete": complete,
             "frames": n_frames, "stats": stats, "index": {"file": "frames.jsonl", "sha256": index_sha}}
        if extra:
            d.update(plain(extra))
        atomic_write_bytes(self.root / "dataset.json", json_bytes(d))

    def frame_dir(self, index: int) -> Path:
        return self.root / "frames" / frame_id(index)

    def existing(self, index: int, key: dict | None = None) -> dict | None:
        """The record of frame ``index`` if it is complete and intact (and matches ``key``:
        fields such as sequence/sequence_index/timestamp that the record must have), else None."""
        fj = self.frame_dir(index) / "frame.json"
        if not fj.is_file():
            return None
        try:
            rec = json.loads(fj.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        if rec.pop("fingerprint", None) != self.fingerprint or rec.get("frame") != index:
            return None
        if key:
            for k, v in plain(key).items():
                if rec.get(k) != v:
                    return None
        for rel, info in rec.get("files", {}).items():
            p = self.root / rel
            try:
                if p.stat().st_size != info["bytes"]:
                    return None
            except OSError:
                return None
            if self.check_hashes and _sha256_file(p) != info["sha256"]:
                return None
        return rec

    def write_frame(self, index: int, record: dict, files: dict[str, bytes]) -> dict:
        """Write frame ``index``: ``files`` maps paths relative to the frame folder
        (``"lidar/range.npy"``) to their bytes. Fills ``frame``, ``id`` and ``files`` of
        ``record`` and returns it."""
        fid = frame_id(index)
        rel_root = f"frames/{fid}"
        rec = dict(plain(record))
        rec["frame"] = int(index)
        rec["id"] = fid
        rec["files"] = {f"{rel_root}/{name}": {"bytes": len(data), "sha256": _sha256(data)}
                        for name, data in sorted(files.items())}
        body = {**rec, "fingerprint": self.fingerprint}
        with atomic_dir(self.frame_dir(index)) as tmp:
            for name in sorted(files):
                p = tmp / name
                p.parent.mkdir(parents=True, exist_ok=True)
                p.write_bytes(files[name])
            (tmp / "frame.json").write_bytes(json_bytes(body))
        return rec

    def finish(self, n_frames: int, stats: dict | None = None, extra: dict | None = None) -> Path:
        """Rebuild ``frames.jsonl`` from frames 0..n_frames-1 and mark the dataset complete."""
        lines = []
        for k in range(n_frames):
            fj = self.frame_dir(k) / "frame.json"
            if not fj.is_file():
                raise SimgenError(f"{self.root}: frame {k} is missing; re-run the same command to resume")
            rec = json.loads(fj.read_text(encoding="utf-8"))
            rec.pop("fingerprint", None)
            lines.append(jsonl_line(rec))
        index = b"".join(lines)
        atomic_write_bytes(self.root / "frames.jsonl", index)
        self._write_header(complete=True, n_frames=n_frames, stats=stats, index_sha=_sha256(index), extra=extra)
        if self.staged:  # --overwrite: swap the finished new dataset in (one atomic step), then drop the old
            from .outdir import exchange

            if self.target.exists() or self.target.is_symlink():
                exchange(self.root, self.target)
                if self.root.is_dir() and not self.root.is_symlink():
                    shutil.rmtree(self.root)
                else:
                    self.root.unlink()
            else:
                os.replace(self.root, self.target)
            self.root, self.staged = self.target, False
        self.close()
        return self.root


# ---------------------------------------------------------------------------------------------
# verify
# ---------------------------------------------------------------------------------------------
@dataclass
class VerifyReport:
    """What :func:`verify` found: ``problems`` (one line each; empty = all good)."""

    root: Path
    frames: int = 0
    files: int = 0
    bytes: int = 0
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def summary(self) -> str:
        s = f"{self.root}: {self.frames} frames, {self.files} files, {self.bytes / 1e6:.1f} MB checked"
        return s + (": OK" if self.ok else f": {len(self.problems)} problem(s)")


def verify(root: str | os.PathLike, *, hashes: bool = True, progress: bool = False) -> VerifyReport:
    """Check a dataset folder: dataset.json, the index (its recorded sha256) and every listed
    file (size and, with ``hashes``, sha256), plus a KITTI export's manifest if present."""
    root = Path(root)
    rep = VerifyReport(root)
    dsj = root / "dataset.json"
    if not dsj.is_file():
        rep.problems.append(f"{dsj}: missing (not a simgen dataset folder)")
        return rep
    try:
        info = json.loads(dsj.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        rep.problems.append(f"{dsj}: unreadable JSON ({e})")
        return rep
    if not isinstance(info, dict):
        rep.problems.append(f"{dsj}: expected a JSON object, got {type(info).__name__}")
        return rep
    if info.get("format") != FORMAT:
        rep.problems.append(f"{dsj}: format is {info.get('format')!r}, expected {FORMAT!r}")
        return rep
    if not info.get("complete"):
        rep.problems.append(f"{dsj}: incomplete (generation did not finish; re-run the same command to resume)")
    idx = root / "frames.jsonl"
    if not idx.is_file():
        rep.problems.append(f"{idx}: missing")
        return rep
    data = idx.read_bytes()
    want = (info.get("index") or {}).get("sha256")
    if want and _sha256(data) != want:
        rep.problems.append(f"{idx}: sha256 differs from the one recorded in dataset.json")
    recs, lines_of = [], []
    for n, line in enumerate(data.splitlines()):
        try:
            r = json.loads(line)
        except ValueError:
            rep.problems.append(f"{idx}: line {n + 1} is not valid JSON (truncated or damaged)")
            continue
        bad = _record_problem(r)
        if bad:
            rep.problems.append(f"{idx}: line {n + 1}: {bad}")
            continue
        recs.append(r)
        lines_of.append(n)
    rep.frames = len(recs)
    if info.get("frames") is not None and info["frames"] != len(recs):
        rep.problems.append(f"{idx}: {len(recs)} frames listed, dataset.json says {info['frames']}")
    for k, (r, n) in enumerate(zip(recs, lines_of)):
        if r.get("frame") != n:
            rep.problems.append(f"{idx}: line {n + 1} is frame {r.get('frame')!r}, expected {n}")
    items = [(rel, fi if isinstance(fi, dict) else {}) for r in recs for rel, fi in r.get("files", {}).items()]
    kitti = root / "kitti" / "manifest.json"
    if kitti.is_file():
        try:
            man = json.loads(kitti.read_text(encoding="utf-8"))
            items += [(f"kitti/{rel}", fi) for rel, fi in man.get("files", {}).items()]
        except ValueError:
            rep.problems.append(f"{kitti}: unreadable JSON")
    it = items
    if progress:
        from tqdm import tqdm
        it = tqdm(items, desc="verifying", unit="file")
    for rel, fi in it:
        p = root / rel
        rep.files += 1
        try:
            size = p.stat().st_size
        except OSError:
            rep.problems.append(f"{rel}: missing")
            continue
        rep.bytes += size
        if size != fi.get("bytes"):
            rep.problems.append(f"{rel}: {size} bytes, expected {fi.get('bytes')} (truncated or changed)")
            continue
        if hashes and _sha256_file(p) != fi.get("sha256"):
            rep.problems.append(f"{rel}: sha256 mismatch (corrupted or changed)")
    listed = {r.get("id") for r in recs}
    fdir = root / "frames"
    if fdir.is_dir():
        extra = sorted(p.name for p in fdir.iterdir() if p.is_dir() and p.name not in listed)
        if extra:
            rep.notes.append(f"{len(extra)} frame folder(s) not in the index (e.g. {extra[0]}): left from "
                             "an interrupted write or a longer earlier run")
    return rep


# ---------------------------------------------------------------------------------------------
# reader
# ---------------------------------------------------------------------------------------------
def _load_file(path: Path) -> Any:
    """A dataset file's content; a truncated or damaged file is a one-line error naming it."""
    try:
        return _load_file_raw(path)
    except FileNotFoundError:
        raise ConfigError(str(path), None, "missing (listed in the index); run 'simgen dataset verify'") from None
    except (ValueError, EOFError, OSError, SyntaxError) as e:  # truncated .npy / .png / .json
        if isinstance(e, OSError) and e.errno is not None:
            raise  # a real I/O error (permission, disk): the CLI names it
        raise ConfigError(str(path), None, f"truncated or damaged file ({type(e).__name__}: {e}); "
                          "run 'simgen dataset verify' on the dataset") from None


def _load_file_raw(path: Path) -> Any:
    suf = path.suffix.lower()
    if suf == ".npy":
        return np.load(path, allow_pickle=False)
    if suf == ".png":
        return read_png(path)
    if suf == ".bin":
        from .lidar_export import read_kitti_bin
        return read_kitti_bin(path)
    if suf == ".label":
        from .lidar_export import read_semantickitti_label
        return read_semantickitti_label(path)
    if suf == ".json":
        return json.loads(path.read_text(encoding="utf-8"))
    return path.read_bytes()


_COMPACT_LIDAR_KEYS = ("range", "intensity", "label", "instance", "points", "points_layer", "points_instance",
                      "points_pixel")


class SensorData:
    """One sensor's files in one frame, loaded lazily.

    ``data.range`` / ``data["range"]`` loads ``range.npy`` (the key is the file stem; if two files
    share a stem, e.g. ``depth.npy`` and ``depth.png``, the ``.npy`` wins and the other is
    ``"depth.png"``). ``.npy`` -> array, ``.png`` -> uint8/uint16 array, ``points.bin`` -> (N, 4)
    float32, ``points.label`` -> (layer, instance), ``.json`` -> dict. ``pose`` is the true
    world_from_sensor; ``keys()`` lists what can be loaded.
    """

    _PRIORITY = {".npy": 0, ".bin": 1, ".label": 1, ".json": 2, ".png": 3}

    def __init__(self, name: str, kind: str, root: Path, dir_rel: str, pose: np.ndarray, files: Sequence[str]):
        self.name = name
        self.kind = kind
        self.dir = root / dir_rel
        self.pose = pose
        self._files: dict[str, Path] = {}
        for rel in sorted(files, key=lambda r: (self._PRIORITY.get(Path(r).suffix, 9), r)):
            p = root / rel
            self._files.setdefault(p.stem, p)
            self._files[p.name] = p
        # compact frames (sim.io.compact): arrays decoded from the container, stored files win
        self._decoded: dict | None = None
        self._decoded_keys = (_COMPACT_LIDAR_KEYS if "panorama.zst" in self._files
                              else ("depth",) if "depth.zst" in self._files else ())

    def _decode(self, key: str) -> Any:
        if self._decoded is None:
            try:
                if "panorama.zst" in self._files:
                    from .lidar_export import decode_compact
                    self._decoded = decode_compact(self.dir, _load_file(self.path("meta.json")))
                else:
                    from .camera_export import read_depth
                    self._decoded = {"depth": read_depth(self.dir)}
            except SimgenError as e:
                raise SimgenError(f"frame {self.dir.parent.name}, sensor '{self.name}': {e}") from None
        return self._decoded[key]

    def keys(self) -> list[str]:
        """Loadable keys: file stems, plus full file names where two files share a stem (and a
        compact frame's decoded arrays: range, intensity, label, instance, points, ... / depth)."""
        stems = sorted({k for k in self._files if "." not in k} | set(self._decoded_keys))
        shadowed = sorted(k for k in self._files if "." in k and self._files[k.rsplit(".", 1)[0]] != self._files[k])
        return stems + shadowed

    def path(self, key: str) -> Path:
        try:
            return self._files[key]
        except KeyError:
            raise KeyError(f"sensor '{self.name}' has no '{key}' (has: {', '.join(self.keys())})") from None

    def load(self, key: str) -> Any:
        if key in self._decoded_keys and (key not in self._files or self._files[key].suffix == ".zst"):
            return self._decode(key)  # a compact frame's array (stored .npy/.bin files win)
        return _load_file(self.path(key))

    __getitem__ = load

    def __getattr__(self, key: str) -> Any:
        if key.startswith("_"):
            raise AttributeError(key)
        try:
            return self.load(key)
        except KeyError as e:
            raise AttributeError(str(e)) from None

    def __contains__(self, key: str) -> bool:
        return key in self._files or key in self._decoded_keys

    def __repr__(self) -> str:
        return f"SensorData({self.name!r}, {self.kind}, keys={self.keys()})"


class Frame:
    """One frame of a dataset: poses, timestamp, sequence, and its sensors (lazy arrays).

    ``index`` (int), ``id`` (folder name), ``sequence`` (traversal name), ``sequence_index``,
    ``timestamp`` (s), ``pose`` (4x4 true world_from_rig), ``pose_noisy`` (4x4 or None),
    ``record`` (the raw index record). ``frame["lidar"]`` -> :class:`SensorData`.
    """

    def __init__(self, dataset: "Dataset", record: dict):
        self._ds = dataset
        self.record = record
        self.index: int = int(record["frame"])
        self.id: str = record["id"]
        self.sequence: str = record.get("sequence", "")
        self.sequence_index: int = int(record.get("sequence_index", self.index))
        self.timestamp: float = float(record.get("timestamp_s", 0.0))
        self.pose = np.asarray(record["pose"], np.float64)
        pn = record.get("pose_noisy")
        self.pose_noisy = None if pn is None else np.asarray(pn, np.float64)
        self.state: dict = record.get("state") or {}

    @property
    def sensors(self) -> list[str]:
        return sorted(self.record.get("sensors", {}))

    def sensor(self, name: str) -> SensorData:
        s = self.record.get("sensors", {})
        if name not in s:
            raise KeyError(f"frame {self.id} has no sensor '{name}' (sensors: {', '.join(sorted(s))})")
        info = s[name]
        prefix = info["dir"].rstrip("/") + "/"
        files = [rel for rel in self.record.get("files", {}) if rel.startswith(prefix)]
        return SensorData(name, info.get("kind", ""), self._ds.root, info["dir"],
                          np.asarray(info["world_from_sensor"], np.float64), files)

    __getitem__ = sensor

    def sensor_pose(self, name: str, noisy: bool = False) -> np.ndarray:
        """world_from_sensor (4x4); ``noisy`` composes the noisy rig pose with the extrinsic."""
        if not noisy or self.pose_noisy is None:
            return np.asarray(self.record["sensors"][name]["world_from_sensor"], np.float64)
        return self.pose_noisy @ self._ds.extrinsic(name)

    def lidar(self, name: str | None = None) -> SensorData:
        """The (first, or named) LiDAR's data."""
        return self.sensor(name or self._ds._first("lidar"))

    def camera(self, name: str | None = None) -> SensorData:
        """The (first, or named) camera's data."""
        return self.sensor(name or self._ds._first("camera"))

    def __repr__(self) -> str:
        return f"Frame({self.id}, sequence={self.sequence!r}, t={self.timestamp:.3f} s, sensors={self.sensors})"


class Dataset:
    """A dataset folder opened for reading (:func:`open`). Sequence of :class:`Frame`.

    ``info``: dataset.json; ``layers``: the :class:`~sim.layers.LayerTable`; ``rig``: sensor
    calibrations (``dataset.json["rig"]``); ``sequences``: traversal names in order.
    """

    def __init__(self, root: Path, info: dict, records: list[dict], _frames: list[Frame] | None = None):
        self.root = root
        self.info = info
        self._records = records
        self.frames: list[Frame] = _frames if _frames is not None else [Frame(self, r) for r in records]

    # -- container ------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return self._subset(self.frames[i])
        return self.frames[i]

    def __iter__(self) -> Iterator[Frame]:
        return iter(self.frames)

    def _subset(self, frames: list[Frame]) -> "Dataset":
        return Dataset(self.root, self.info, [f.record for f in frames], frames)

    def __repr__(self) -> str:
        return (f"Dataset({str(self.root)!r}, scene={self.scene!r}, frames={len(self)}, "
                f"sequences={self.sequences}, sensors={self.sensor_names})")

    # -- metadata ------------------------------------------------------------------------
    @property
    def scene(self) -> str:
        return (self.info.get("scene") or {}).get("name", "")

    @property
    def rig(self) -> dict:
        return self.info.get("rig") or {"sensors": []}

    @property
    def sensor_names(self) -> list[str]:
        return [s["name"] for s in self.rig.get("sensors", [])]

    def _first(self, kind: str) -> str:
        for s in self.rig.get("sensors", []):
            if s["type"] == kind:
                return s["name"]
        raise KeyError(f"the dataset has no {kind}")

    def sensor_info(self, name: str) -> dict:
        for s in self.rig.get("sensors", []):
            if s["name"] == name:
                return s
        raise KeyError(f"no sensor '{name}' (sensors: {', '.join(self.sensor_names)})")

    def extrinsic(self, name: str) -> np.ndarray:
        """rig_from_sensor (4x4) of a sensor."""
        return np.asarray(self.sensor_info(name)["rig_from_sensor"], np.float64)

    def spec(self, name: str):
        """The sensor's :class:`~sim.sensors.spec.LidarSpec` or :class:`~sim.sensors.camera.CameraSpec`."""
        from ..rigtypes import Rig
        rig = Rig.from_json({"sensors": [self.sensor_info(name)]})
        return rig.sensors[0].spec

    @property
    def layers(self):
        from ..layers import LayerTable
        return LayerTable.from_json(self.info.get("layers") or [])

    @property
    def sequences(self) -> list[str]:
        seen: dict[str, None] = {}
        for f in self.frames:
            seen.setdefault(f.sequence, None)
        return list(seen)

    def sequence(self, name: str) -> "Dataset":
        """The frames of one sequence/traversal (a Dataset view)."""
        fr = [f for f in self.frames if f.sequence == name]
        if not fr:
            raise KeyError(f"no sequence '{name}' (sequences: {', '.join(self.sequences)})")
        return self._subset(fr)

    # -- arrays ---------------------------------------------------------------------------
    def poses(self, sequence: str | None = None, *, noisy: bool = False, sensor: str | None = None) -> np.ndarray:
        """(N, 4, 4) world_from_rig (or world_from_sensor with ``sensor``) of every frame (of one
        sequence); ``noisy`` gives the noisy ground truth where the frame has one."""
        fr = self.frames if sequence is None else self.sequence(sequence).frames
        if sensor is not None:
            return np.array([f.sensor_pose(sensor, noisy) for f in fr]).reshape(-1, 4, 4)
        return np.array([(f.pose_noisy if noisy and f.pose_noisy is not None else f.pose) for f in fr]).reshape(-1, 4, 4)

    def timestamps(self, sequence: str | None = None) -> np.ndarray:
        fr = self.frames if sequence is None else self.sequence(sequence).frames
        return np.array([f.timestamp for f in fr], np.float64)

    def positions(self, sequence: str | None = None, *, noisy: bool = False) -> np.ndarray:
        """(N, 3) rig positions (m)."""
        return self.poses(sequence, noisy=noisy)[:, :3, 3]

    def verify(self, hashes: bool = True) -> VerifyReport:
        return verify(self.root, hashes=hashes)


def open(path: str | os.PathLike) -> Dataset:  # noqa: A001  (sim.dataset.open is the public name)
    """Open a dataset folder for reading (no files but the two index files are read now)."""
    root = Path(path)
    dsj = root / "dataset.json"
    if not dsj.is_file():
        raise ConfigError(str(root), None, "not a simgen dataset folder (no dataset.json)")
    try:
        info = json.loads(dsj.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as e:
        raise ConfigError(str(dsj), None, f"unreadable JSON ({e})") from None
    if not isinstance(info, dict):
        raise ConfigError(str(dsj), None, f"expected a JSON object, got {type(info).__name__}")
    if info.get("format") != FORMAT:
        raise ConfigError(str(dsj), "format", f"expected {FORMAT!r}, got {info.get('format')!r}")
    if int(info.get("format_version", 0)) > FORMAT_VERSION:
        raise ConfigError(str(dsj), "format_version", f"version {info['format_version']} is newer than this "
                          f"simgen reads ({FORMAT_VERSION}); upgrade simgen")
    if not info.get("complete"):
        raise ConfigError(str(dsj), "complete", "the dataset is incomplete (generation did not finish); "
                          "re-run the same command to resume")
    idx = root / "frames.jsonl"
    if not idx.is_file():
        raise ConfigError(str(idx), None, "missing")
    records = []
    try:
        lines = idx.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError as e:
        raise ConfigError(str(idx), None, f"not UTF-8 text ({e}); run 'simgen dataset verify {root}'") from None
    for n, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            r = json.loads(line)
        except ValueError:
            raise ConfigError(str(idx), f"line {n + 1}", "expected a JSON frame record, got a truncated or damaged "
                              f"line; run 'simgen dataset verify {root}'") from None
        bad = _record_problem(r)
        if bad:
            raise ConfigError(str(idx), f"line {n + 1}", f"{bad}; run 'simgen dataset verify {root}'")
        records.append(r)
    if isinstance(info.get("frames"), int) and info["frames"] != len(records):
        raise ConfigError(str(idx), None, f"{len(records)} frames listed, dataset.json says {info['frames']} "
                          f"(truncated?); run 'simgen dataset verify {root}'")
    return Dataset(root, info, records)


def _record_problem(r: Any) -> str | None:
    """What is wrong with a frames.jsonl record (None: it has what the reader needs)."""
    if not isinstance(r, dict):
        return f"expected a JSON object (a frame record), got {type(r).__name__}"
    for k, typ in (("frame", int), ("id", str), ("pose", list), ("sensors", dict), ("files", dict)):
        if not isinstance(r.get(k), typ) or isinstance(r.get(k), bool):
            return f"frame record field '{k}' is missing or not a{'n' if typ is int else ''} {typ.__name__}"
    return None


# ---------------------------------------------------------------------------------------------
# KITTI odometry export
# ---------------------------------------------------------------------------------------------
# camera optical axes (x right, y down, z forward) in simgen's sensor frame (x forward, y left, z up)
SENSOR_FROM_OPTICAL = np.array([[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def _kitti_row(T: np.ndarray) -> str:
    return " ".join(f"{v:.12e}" for v in np.asarray(T, np.float64)[:3, :4].reshape(-1))


def own_kitti(path: str | os.PathLike) -> bool:
    """True if ``path`` holds a KITTI export :func:`export_kitti` wrote (only its manifest's files)."""
    from .outdir import own_tree

    def check(root: Path, rels: list[str]) -> bool:
        man = json.loads((root / "manifest.json").read_text(encoding="utf-8"))
        return man.get("format") == "kitti-odometry" and set(rels) <= set(man["files"]) | {"manifest.json"}

    return own_tree(check)(Path(path))


def export_kitti(root: str | os.PathLike, out: str | os.PathLike | None = None, *, lidar: str | None = None,
                 camera: str | None = None, noisy_poses: bool = False, overwrite: bool = False) -> Path:
    """Write the KITTI odometry layout of a dataset (default ``DIR/kitti``), one sequence per
    traversal (``sequences/00``, ``01``, ... in order; ``sequences.json`` maps them to names)::

        sequences/00/velodyne/000000.bin   (N, 4) float32 x, y, z, intensity (LiDAR frame)
        sequences/00/labels/000000.label   uint32 (instance << 16 | layer)  (SemanticKITTI)
        sequences/00/image_2/000000.png    the camera's rgb.png (if the rig has a camera)
        sequences/00/poses.txt             camera-0 poses relative to the first frame, 3x4 row-major
        sequences/00/calib.txt             P0..P3 (camera K [I|0]) and Tr (cam0_from_velodyne)
        sequences/00/times.txt             seconds since the sequence's first frame

    Camera 0 is the rig's camera (optical axes x right, y down, z forward) or, with no camera,
    the LiDAR with optical axes. So ``inv(Tr) @ P_i @ Tr`` is LiDAR frame i in LiDAR frame 0, as
    SemanticKITTI tools compute it. ``noisy_poses`` writes the noisy ground truth instead.
    The export is written atomically with a ``manifest.json`` (sizes + sha256) that
    ``simgen dataset verify`` checks. An earlier export at ``out`` is replaced; anything else
    there only with ``overwrite`` (:func:`sim.io.outdir.check_out`; never a dataset).
    """
    from .outdir import check_out, claimed

    ds = open(root)
    policy = dict(own=own_kitti, overwrite=overwrite)
    check_out(out if out is not None else ds.root / "kitti", command="dataset export-kitti", **policy)
    lidar = lidar or ds._first("lidar")
    try:
        camera = camera or ds._first("camera")
    except KeyError:
        camera = None
    out = Path(out) if out is not None else ds.root / "kitti"
    rig_from_velo = ds.extrinsic(lidar)
    if camera is not None:
        rig_from_cam0 = ds.extrinsic(camera) @ SENSOR_FROM_OPTICAL
        spec = ds.spec(camera)
        K = spec.K
    else:
        rig_from_cam0 = rig_from_velo @ SENSOR_FROM_OPTICAL
        K = np.eye(3)
    Tr = np.linalg.inv(rig_from_cam0) @ rig_from_velo  # cam0_from_velo
    P = np.hstack([K, np.zeros((3, 1))])
    calib = "".join(f"P{k}: " + " ".join(f"{v:.12e}" for v in P.reshape(-1)) + "\n" for k in range(4))
    calib += "Tr: " + _kitti_row(Tr) + "\n"
    files: dict[str, bytes] = {}
    seqs = {}
    for si, name in enumerate(ds.sequences):
        sq = f"{si:02d}"
        sub = ds.sequence(name)
        seqs[sq] = {"name": name, "frames": [f.id for f in sub]}
        W = sub.poses(noisy=noisy_poses) @ rig_from_cam0  # world_from_cam0
        rel = np.linalg.inv(W[0]) @ W
        files[f"sequences/{sq}/poses.txt"] = "".join(_kitti_row(T) + "\n" for T in rel).encode()
        t = sub.timestamps()
        files[f"sequences/{sq}/times.txt"] = "".join(f"{v:.6e}\n" for v in (t - t[0])).encode()
        files[f"sequences/{sq}/calib.txt"] = calib.encode()
        for k, f in enumerate(sub):
            L = f[lidar]
            if "points.bin" in L:
                files[f"sequences/{sq}/velodyne/{k:06d}.bin"] = L.path("points.bin").read_bytes()
            else:  # a compact frame: points derived from the range image (sim.io.compact)
                files[f"sequences/{sq}/velodyne/{k:06d}.bin"] = np.asarray(L.points, "<f4").tobytes()
            if "points.label" in L:
                files[f"sequences/{sq}/labels/{k:06d}.label"] = L.path("points.label").read_bytes()
            elif "points_layer" in L:
                from .lidar_export import pack_semantickitti_label
                files[f"sequences/{sq}/labels/{k:06d}.label"] = pack_semantickitti_label(
                    L.points_layer, L.points_instance, warn=False).astype("<u4").tobytes()
            if camera is not None and "rgb.png" in f[camera]:
                files[f"sequences/{sq}/image_2/{k:06d}.png"] = f[camera].path("rgb.png").read_bytes()
    files["sequences.json"] = json_bytes({"source": str(ds.root.name), "lidar": lidar, "camera": camera,
                                          "noisy_poses": noisy_poses, "sequences": seqs})
    manifest = {"format": "kitti-odometry", "files": {k: {"bytes": len(v), "sha256": _sha256(v)}
                                                      for k, v in sorted(files.items())}}
    with claimed(out, "dataset export-kitti", **policy), atomic_dir(out) as tmp:
        for rel, data in sorted(files.items()):
            p = tmp / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(data)
        (tmp / "manifest.json").write_bytes(json_bytes(manifest))
    return out
