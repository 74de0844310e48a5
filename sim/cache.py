"""On-disk cache of deterministic set-up work (built scenes, compiled MuJoCo models, the GL probe).

Where: ``$SIMGEN_CACHE`` if set, else ``$XDG_CACHE_HOME/simgen``, else ``~/.cache/simgen``.
Disable it with ``SIMGEN_NO_CACHE=1`` (or ``SIMGEN_CACHE=off``): every lookup then misses and
nothing is written (the cold path, for tests that need it).

An entry is one file ``<kind>/<name>-<key digest>.bin``: a 64-byte header (magic, the sha256 of
the rest), a manifest (the sha256 of every source file the entry was computed from: the modules
that built it, the scene files and assets) and the payload (a pickle). The key digest covers a
dict (what the entry depends on: scene name, seed, ...), simgen's, Python's and numpy's versions;
other libraries enter through their installed ``METADATA`` files in the manifest
(:func:`dist_files`). A lookup checks the digest, then re-hashes the manifest's files, before
unpickling: an entry that is truncated, damaged, or stale (made by other code) reads as a miss,
and the caller rebuilds it and overwrites it in place. Writes are temp file + rename
(:func:`sim.io.atomic.atomic_write_bytes`), so a reader never sees half an entry and two
processes making the same entry are harmless.

The cache holds only what simgen computed from its own code and the key; nothing a user wrote.
At most :data:`MAX_ENTRIES` entries are kept per kind (the oldest written are removed).
Pickles are loaded only from this folder (the user's own cache) and only after the hash check.
"""
from __future__ import annotations

import hashlib
import os
import pickle
import sys
import threading
from pathlib import Path
from typing import Any, Callable

_MAGIC = b"SIMGENCACHE1\n"
_HEADER = 64  # magic + 32-byte sha256 + padding

__all__ = ["enabled", "cache_dir", "entry_path", "load", "store", "flush", "get_or_build", "manifest",
           "module_files", "tree_files", "dist_files"]


def enabled() -> bool:
    """False when ``SIMGEN_NO_CACHE`` is set (to anything but ``0``/empty) or ``SIMGEN_CACHE=off``."""
    no = os.environ.get("SIMGEN_NO_CACHE", "").strip().lower()
    if no not in ("", "0", "false", "no"):
        return False
    return os.environ.get("SIMGEN_CACHE", "").strip().lower() not in ("off", "0", "none", "false")


def cache_dir() -> Path:
    """The cache folder (not created here)."""
    d = os.environ.get("SIMGEN_CACHE", "").strip()
    if d and d.lower() not in ("off", "0", "none", "false"):
        return Path(d).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME", "").strip()
    return (Path(xdg) if xdg else Path.home() / ".cache") / "simgen"


def dist_files(names) -> list[Path]:
    """The ``METADATA`` files of the installed distributions ``names`` (their version lines make
    an entry stale when a library is upgraded); found by a glob of ``sys.path``, nothing imported."""
    out = []
    for name in names:
        stem = name.replace("-", "_").lower()
        for d in sys.path:
            base = Path(d or ".")
            if not base.is_dir():
                continue
            hits = [p for p in base.glob("*.dist-info") if p.name.split("-")[0].lower().replace("-", "_") == stem]
            if hits:
                out += [p / "METADATA" for p in hits if (p / "METADATA").is_file()]
                break
    return out


def _file_sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def module_files(prefixes: tuple[str, ...]) -> list[Path]:
    """Source files of the imported modules whose name starts with one of ``prefixes``."""
    out = set()
    for name, mod in list(sys.modules.items()):
        if name.startswith(prefixes) and getattr(mod, "__file__", None):
            p = Path(mod.__file__)
            if p.suffix == ".py" and p.is_file():
                out.add(p.resolve())
    return sorted(out)


def tree_files(root: Path, suffixes: tuple[str, ...] | None = None) -> list[Path]:
    """Every file under ``root`` (or those ending in ``suffixes``), no caches."""
    if not root.is_dir():
        return []
    return sorted(p.resolve() for p in root.rglob("*") if p.is_file() and "__pycache__" not in p.parts
                  and (suffixes is None or p.suffix in suffixes))


def manifest(files) -> dict[str, str]:
    """``{path: sha256}`` of the files an entry was computed from."""
    return {str(p): _file_sha(Path(p)) for p in sorted({Path(f).resolve() for f in files})}


def _fresh(man: dict[str, str]) -> bool:
    for p, sha in man.items():
        try:
            if _file_sha(Path(p)) != sha:
                return False
        except OSError:
            return False
    return True


def _key_digest(key: dict) -> str:
    import json

    import sim

    import numpy

    # the checkout's folder is part of the key: an entry is checked against the files it was built
    # from, so one built by another checkout (other sources) must never be found from this one
    root = str(Path(sim.__file__).resolve().parent.parent)
    blob = json.dumps({"key": key, "simgen": sim.__version__, "python": sys.version, "numpy": numpy.__version__,
                       "root": root}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:32]


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in str(name))[:64] or "x"


def entry_path(kind: str, name: str, key: dict) -> Path:
    """The file an entry of ``kind`` (``scene``, ``mjmodel``, ...) named ``name`` with ``key`` lives in."""
    return cache_dir() / _safe(kind) / f"{_safe(name)}-{_key_digest(key)}.bin"


def load(kind: str, name: str, key: dict) -> Any | None:
    """The cached object, or None: disabled, missing, truncated or damaged (digest), stale (a
    source file it was computed from changed) or unreadable."""
    if not enabled():
        return None
    import json

    p = entry_path(kind, name, key)
    if _WRITERS:
        flush(p)  # this process is still writing it
    try:
        data = p.read_bytes()
    except OSError:
        return None
    if len(data) < _HEADER + 8 or not data.startswith(_MAGIC):
        return None
    want = data[len(_MAGIC):len(_MAGIC) + 32]
    body = memoryview(data)[_HEADER:]
    if hashlib.sha256(body).digest() != want:
        return None
    try:
        n = int.from_bytes(body[:8], "little")
        man = json.loads(bytes(body[8:8 + n]).decode("utf-8"))
        if not _fresh(man):
            return None
        return pickle.loads(body[8 + n:])
    except Exception:
        return None


def store(kind: str, name: str, key: dict, obj: Any, depends=(), *, background: bool = False) -> Path | None:
    """Write ``obj`` as the entry (atomically), with the sha256 of every file in ``depends``
    (checked by :func:`load`); returns its path, or None when disabled or the folder cannot be
    written (the cache is an optimisation: failing to write it is not an error).

    ``background``: ``obj`` is pickled (and the manifest hashed) now, so later changes to it do
    not reach the entry; the payload's sha256 and the file write run on a writer thread (both
    release the GIL) that the interpreter joins before it exits (:func:`flush` waits for it
    sooner; a :func:`load` of that entry waits for it first). Returns the path it will have."""
    if not enabled():
        return None
    import json

    man = json.dumps(manifest(depends), sort_keys=True).encode("utf-8")
    payload = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    p = entry_path(kind, name, key)
    if not background:
        return _write(p, man, payload)
    t = threading.Thread(target=_write_quietly, args=(p, man, payload), name="simgen-cache-write", daemon=False)
    with _WRITERS_LOCK:
        _WRITERS.setdefault(p, []).append(t)
    t.start()
    return p


def _write_quietly(p: Path, man: bytes, payload: bytes) -> None:
    try:
        _write(p, man, payload)
    except Exception:  # a background write that fails leaves no entry (a later run rebuilds it), no traceback
        pass


def _write(p: Path, man: bytes, payload: bytes) -> Path | None:
    from .io.atomic import atomic_write_bytes

    body = len(man).to_bytes(8, "little") + man + payload
    head = _MAGIC + hashlib.sha256(body).digest()
    head += b"\0" * (_HEADER - len(head))
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(p, head + body)
        _evict(p.parent, keep=p)
    except OSError:
        return None
    return p


_WRITERS: dict[Path, list] = {}  # entry path -> its writer threads (store(background=True))
_WRITERS_LOCK = threading.Lock()


def flush(path: Path | None = None) -> None:
    """Wait for the background writes of :func:`store` (of ``path`` only, if given) to end."""
    with _WRITERS_LOCK:
        items = [(q, t) for q, ts in _WRITERS.items() if path is None or q == path for t in ts]
    for q, t in items:
        t.join()
        with _WRITERS_LOCK:
            ts = _WRITERS.get(q, [])
            if t in ts:
                ts.remove(t)
            if not ts:
                _WRITERS.pop(q, None)


MAX_ENTRIES = 24
"""Entries kept per kind: beyond it the least recently written are removed (randomized scenes
each make a new MuJoCo model entry of tens of MB; the cache must not grow without bound)."""


def _evict(folder: Path, keep: Path) -> None:
    entries = [q for q in folder.glob("*.bin") if q.is_file()]
    if len(entries) <= MAX_ENTRIES:
        return
    entries.sort(key=lambda q: q.stat().st_mtime)
    for q in entries[: len(entries) - MAX_ENTRIES]:
        if q != keep:
            q.unlink(missing_ok=True)


def get_or_build(kind: str, name: str, key: dict, build: Callable[[], Any], depends=()) -> Any:
    """The cached object, or ``build()`` (then stored with ``depends``; a callable is called
    after ``build`` so that it sees the modules the build imported)."""
    hit = load(kind, name, key)
    if hit is not None:
        return hit
    obj = build()
    store(kind, name, key, obj, depends() if callable(depends) else depends)
    return obj
