"""The dataset writer: atomic frame folders, resumable runs, ``--overwrite`` staging.

Every frame folder is written atomically (temp folder + rename) together with its ``frame.json``;
a re-run with the same config skips frames whose ``frame.json`` matches and whose files all have
the recorded size and sha256, regenerates the rest, then rebuilds ``frames.jsonl`` from the
``frame.json`` files in frame order. The layout is described in :mod:`sim.io.dataset`.
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from ..errors import ConfigError, SimgenError
from .atomic import atomic_dir, atomic_write_bytes, json_bytes
from .dataset_index import FORMAT, FORMAT_VERSION, _read_json_dict, _sha256, _sha256_file, frame_id, jsonl_line, plain

__all__ = ["DatasetWriter"]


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
