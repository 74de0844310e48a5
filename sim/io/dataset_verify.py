"""``simgen dataset verify``: check a dataset folder's index and every listed file (size, sha256)."""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from .dataset_index import FORMAT, _record_problem, _sha256, _sha256_file

__all__ = ["VerifyReport", "verify"]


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
