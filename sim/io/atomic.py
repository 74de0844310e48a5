"""Atomic, byte-deterministic file writers.

Every writer builds the complete file content in memory, writes it to a temporary file *in the
same folder* (``.<name>.tmp-XXXXXXXX``) and moves it into place with :func:`os.replace`, so a
reader never sees a half-written file and an interrupted write leaves the old file (or none).
``fsync=True`` also flushes the file and its folder to disk before returning (slower; use it when
a power cut must not lose a completed write).

:func:`atomic_dir` does the same for a whole folder: everything is written into
``<path>.tmp-XXXXXXXX`` and the folder is renamed into place when the ``with`` block ends without
an exception. A temp folder left behind by a killed process is removed on the next
``atomic_dir(path)`` for the same path. Two writers must not write the *same* target at once.

Determinism: the same input gives the same bytes on every run (no timestamps, no metadata, fixed
zlib compression level, fixed JSON formatting). PNG bytes depend on the zlib build only.
"""
from __future__ import annotations

import contextlib
import io
import math
import os
import secrets
import shutil
from pathlib import Path
from typing import Any, Iterator

import numpy as np

PNG_COMPRESS_LEVEL = 6
_TMP_TAG = ".tmp-"
_OLD_TAG = ".old-"


# -- encoders (bytes in memory) -------------------------------------------------------------
def npy_bytes(array: np.ndarray) -> bytes:
    """The ``.npy`` file content of ``array`` (C order, no pickles)."""
    a = np.asarray(array)
    if not a.flags.c_contiguous:  # (np.ascontiguousarray would turn a 0-d array into 1-d)
        a = a.copy(order="C")
    if a.dtype.hasobject:
        raise TypeError("refusing to save an object array (it would need pickle)")
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=False)
    return buf.getvalue()


def _json_float(x: float) -> str:
    if not math.isfinite(x):
        raise ValueError(f"cannot write a non-finite float ({x!r}) to JSON")
    if x == 0.0:
        return "0.0"  # also folds -0.0
    return repr(float(x))  # shortest round-trip repr: platform independent


def _json_scalar(v: Any) -> str | None:
    """JSON text of a scalar, or None if ``v`` is not a scalar."""
    if v is None:
        return "null"
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (np.float16, np.float32)):
        # shortest repr of the *float32* value: 0.1f is written "0.1", not 0.10000000149011612
        return _json_float(float(str(v)))
    if isinstance(v, (float, np.floating)):
        return _json_float(float(v))
    if isinstance(v, (str, os.PathLike)):
        import json
        return json.dumps(os.fspath(v), ensure_ascii=False)
    return None


def _json_lines(obj: Any, indent: int, level: int) -> str:
    s = _json_scalar(obj)
    if s is not None:
        return s
    pad, pad_in = " " * (indent * level), " " * (indent * (level + 1))
    if isinstance(obj, np.ndarray):
        if obj.ndim == 0:
            return _json_lines(obj[()], indent, level)
        obj = list(obj)
    if isinstance(obj, dict):
        if not obj:
            return "{}"
        keys = sorted(obj, key=str)
        items = [f"{_json_scalar(str(k))}: {_json_lines(obj[k], indent, level + 1)}" for k in keys]
        return "{\n" + ",\n".join(pad_in + it for it in items) + "\n" + pad + "}"
    if isinstance(obj, (list, tuple)):
        if not obj:
            return "[]"
        scalars = [_json_scalar(x) for x in obj]
        if all(x is not None for x in scalars):  # a list of numbers/strings stays on one line
            return "[" + ", ".join(scalars) + "]"
        return "[\n" + ",\n".join(pad_in + _json_lines(x, indent, level + 1) for x in obj) + "\n" + pad + "]"
    raise TypeError(f"cannot write {type(obj).__name__} to JSON")


def json_bytes(obj: Any, indent: int = 2) -> bytes:
    """Deterministic JSON (UTF-8, trailing newline).

    Keys are sorted; lists of scalars are written on one line; floats use Python's shortest
    round-trip ``repr`` (numpy float32 values: the shortest repr of the float32) and ``-0.0`` is
    written ``0.0``; NaN and infinity are refused. numpy arrays, tuples and paths are accepted.
    """
    return (_json_lines(obj, indent, 0) + "\n").encode("utf-8")


def csv_bytes(rows: list[dict], columns: list[str] | None = None) -> bytes:
    """CSV of ``rows`` (dicts) with a header; ``columns`` None: every key in first-seen order.
    Keys not in ``columns`` are left out; ``\n`` line ends."""
    import csv

    if columns is None:
        columns = []
        for r in rows:
            columns += [k for k in r if k not in columns]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue().encode()


def figure_png_bytes(fig) -> bytes:
    """A matplotlib figure as PNG at its own dpi, without the (version-dependent) Software tag."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=fig.dpi, metadata={"Software": None})
    return buf.getvalue()


def png_bytes(array: np.ndarray, compress_level: int = PNG_COMPRESS_LEVEL) -> bytes:
    """PNG content of an image array; no metadata chunks (no time, no dpi, no text).

    (H, W) uint8 -> 8-bit greyscale ``L``; (H, W) uint16 -> 16-bit greyscale ``I;16``;
    (H, W, 3) uint8 -> ``RGB``; (H, W, 4) uint8 -> ``RGBA``; bool -> ``L`` 0/255.
    """
    from PIL import Image

    a = np.asarray(array)
    if a.dtype == np.bool_:
        a = a.astype(np.uint8) * 255
    if a.ndim == 2 and a.dtype == np.uint8:
        img = Image.frombytes("L", (a.shape[1], a.shape[0]), np.ascontiguousarray(a).tobytes())
    elif a.ndim == 2 and a.dtype == np.uint16:
        img = Image.frombytes("I;16", (a.shape[1], a.shape[0]), np.ascontiguousarray(a, "<u2").tobytes())
    elif a.ndim == 3 and a.shape[2] in (3, 4) and a.dtype == np.uint8:
        mode = "RGB" if a.shape[2] == 3 else "RGBA"
        img = Image.frombytes(mode, (a.shape[1], a.shape[0]), np.ascontiguousarray(a).tobytes())
    else:
        raise TypeError(f"cannot save a {a.dtype} array of shape {a.shape} as PNG "
                        "(expected (H, W) uint8/uint16 or (H, W, 3|4) uint8)")
    if a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"cannot save an empty image of shape {a.shape} as PNG")
    buf = io.BytesIO()
    img.save(buf, format="PNG", compress_level=int(compress_level), optimize=False)
    return buf.getvalue()


def read_png(path: str | os.PathLike) -> np.ndarray:
    """Read a PNG written by :func:`atomic_save_png` back to its array (uint8 or uint16)."""
    from PIL import Image

    try:
        with Image.open(path) as img:
            if img.mode in ("I;16", "I;16B", "I;16L"):
                return np.frombuffer(img.tobytes("raw", "I;16"), "<u2").reshape(img.height, img.width).copy()
            if img.mode == "I":
                return np.asarray(img).astype(np.uint16)
            return np.asarray(img).copy()
    except (OSError, ValueError, SyntaxError) as e:  # PIL: truncated / not a PNG (OSError without errno)
        if isinstance(e, OSError) and e.errno is not None:
            raise
        from ..errors import ConfigError
        raise ConfigError(os.fspath(path), None, f"truncated or damaged image ({e})") from None


# -- atomic file writes ---------------------------------------------------------------------
def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # not supported on this platform (Windows)
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: str | os.PathLike, data: bytes, *, fsync: bool = False) -> Path:
    """Write ``data`` to ``path`` atomically (temp file in the same folder + ``os.replace``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}{_TMP_TAG}{secrets.token_hex(4)}")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            if fsync:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    if fsync:
        _fsync_dir(path.parent)
    return path


def atomic_save_npy(path: str | os.PathLike, array: np.ndarray, *, fsync: bool = False) -> Path:
    return atomic_write_bytes(path, npy_bytes(array), fsync=fsync)


def atomic_write_json(path: str | os.PathLike, obj: Any, *, indent: int = 2, fsync: bool = False) -> Path:
    """Write ``obj`` as deterministic JSON (see :func:`json_bytes`)."""
    return atomic_write_bytes(path, json_bytes(obj, indent), fsync=fsync)


def atomic_write_csv(path: str | os.PathLike, rows: list[dict], columns: list[str] | None = None, *,
                     fsync: bool = False) -> Path:
    """Write ``rows`` as CSV (see :func:`csv_bytes`)."""
    return atomic_write_bytes(path, csv_bytes(rows, columns), fsync=fsync)


def atomic_merge_csv(path: str | os.PathLike, rows: list[dict], key: tuple[str, ...] | list[str], *,
                     fsync: bool = False) -> list[dict]:
    """Merge ``rows`` into the CSV at ``path`` (made when missing) and write it atomically: a row
    replaces the earlier one with the same ``key`` columns (compared as the CSV text, None as an
    empty cell), every other earlier row is kept, in its place; new keys are appended in order.
    Columns: the earlier header, then new ones in first-seen order. Returns the merged rows (the
    earlier ones as read: strings)."""
    import csv

    path = Path(path)
    old: list[dict] = []
    columns: list[str] = []
    if path.is_file():
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            old = list(reader)
            columns = list(reader.fieldnames or [])

    def k(r: dict) -> tuple:
        return tuple("" if r.get(c) is None else str(r.get(c)) for c in key)

    new = {k(r): r for r in rows}
    merged = [new.get(k(r), r) for r in old]
    seen = {k(r) for r in old}
    merged += [r for r in rows if k(r) not in seen and new[k(r)] is r]
    for r in rows:
        columns += [c for c in r if c not in columns]
    atomic_write_csv(path, merged, columns, fsync=fsync)
    return merged


def atomic_save_figure(path: str | os.PathLike, fig, *, fsync: bool = False) -> Path:
    """Save a matplotlib figure as PNG (see :func:`figure_png_bytes`)."""
    return atomic_write_bytes(path, figure_png_bytes(fig), fsync=fsync)


def atomic_save_png(path: str | os.PathLike, array: np.ndarray, *, fsync: bool = False,
                    compress_level: int = PNG_COMPRESS_LEVEL) -> Path:
    """Save an image array as PNG atomically (modes: see :func:`png_bytes`)."""
    return atomic_write_bytes(path, png_bytes(array, compress_level), fsync=fsync)


# -- atomic folders -------------------------------------------------------------------------
def stale_temps(path: str | os.PathLike) -> list[Path]:
    """Temp/old folders that an interrupted :func:`atomic_dir` for ``path`` left behind."""
    path = Path(path)
    if not path.parent.is_dir():
        return []
    out = []
    for tag in (_TMP_TAG, _OLD_TAG):
        out += sorted(path.parent.glob(f"{path.name}{tag}*"))
    return out


def _fsync_tree(root: Path) -> None:
    for dirpath, _dirs, files in os.walk(root):
        for name in files:
            fd = os.open(os.path.join(dirpath, name), os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        _fsync_dir(Path(dirpath))


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike, *, overwrite: bool = True, fsync: bool = False) -> Iterator[Path]:
    """Write a whole folder atomically::

        with atomic_dir(out / "000012") as tmp:
            (tmp / "range.npy").write_bytes(...)

    Yields a fresh temp folder ``<path>.tmp-XXXXXXXX`` next to ``path``. When the block ends
    normally the temp folder replaces ``path``: an existing ``path`` is swapped with it in one
    atomic step (:func:`sim.io.outdir.exchange`), then the old content is deleted, so a crash
    leaves the old or the new folder; with ``overwrite=False`` an existing ``path`` raises
    :class:`FileExistsError`. This is the writer's primitive: which ``--out`` a command may
    replace is decided by :func:`sim.io.outdir.check_out` before anything is written. When the block raises, the temp folder is deleted
    and ``path`` is left as it was. Leftover temp/old folders of earlier, interrupted writes to the
    same ``path`` are deleted on entry.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    for stale in stale_temps(path):
        shutil.rmtree(stale, ignore_errors=True)
    if not overwrite and path.exists():
        raise FileExistsError(f"{path} already exists")
    tmp = path.with_name(f"{path.name}{_TMP_TAG}{secrets.token_hex(4)}")
    tmp.mkdir()
    try:
        yield tmp
        if fsync:
            _fsync_tree(tmp)
        if path.exists() or path.is_symlink():
            if not overwrite:
                raise FileExistsError(f"{path} already exists")
            from .outdir import exchange

            exchange(tmp, path)  # one atomic step: ``path`` is the old or the new folder, never neither
            if tmp.is_dir() and not tmp.is_symlink():  # tmp now holds the old content
                shutil.rmtree(tmp, ignore_errors=True)
            else:
                tmp.unlink()
        else:
            os.replace(tmp, path)
        if fsync:
            _fsync_dir(path.parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)  # the unfinished new folder (or, after the swap, the old one)
        raise
