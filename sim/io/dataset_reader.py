"""The dataset reader (what trainers import, also as :mod:`sim.dataset`): :func:`open` ->
:class:`Dataset` of :class:`Frame` s, each sensor's files as lazily loaded :class:`SensorData`.
Usage is shown in :mod:`sim.io.dataset`.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from ..errors import ConfigError, SimgenError
from .atomic import read_png
from .dataset_index import FORMAT, FORMAT_VERSION, _record_problem
from .dataset_verify import VerifyReport, verify

__all__ = ["Dataset", "Frame", "SensorData", "open"]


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
