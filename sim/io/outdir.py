"""The one output-folder policy of every simgen command that writes (issue 14).

* :func:`check_out` looks at what is at ``--out`` *before anything is written*: nothing (or an
  empty folder) -> ``"new"``; this command's own output (``own(path)`` says so: a dataset of the
  same kind to resume, a scan folder the command wrote) -> ``"own"``; anything else is refused
  with one line saying what is there and that ``--overwrite`` replaces it. ``--overwrite`` on a
  simgen dataset is refused for commands that do not write datasets (a dataset folder is never
  replaced by a non-dataset). ``--out .`` (or the folder above the working folder), a path
  under a file and an unwritable parent (read-only file system, no permission) are refused too.
* :class:`WriterLock` is the writer lock on an output: ``.<name>.lock`` *beside* the output (so
  it is never part of the output's bytes), holding the holder's pid, host and command. A second
  writer is refused with a line naming the holder. The lock is an ``fcntl`` advisory lock on the
  file, so the kernel drops it when the holder dies: a lock file left by a killed process
  (``kill -9``) is stale, detected as such and taken over by the next run. The file is removed
  when the lock is released.
* :func:`exchange` swaps two paths atomically (Linux ``renameat2(RENAME_EXCHANGE)``; elsewhere
  two renames), which is how ``--overwrite`` and :func:`sim.io.atomic.atomic_dir` replace an
  old output: the new one is written beside it, swapped in, then the old one is removed, so a
  crash leaves the old or the new output, never neither and never a mix.

Nothing here imports numpy/torch; a refusal raises :class:`~sim.errors.SimgenError`.
"""
from __future__ import annotations

import contextlib
import errno
import json
import os
import socket
import sys
import time
from pathlib import Path
from typing import Callable

from ..errors import SimgenError

__all__ = ["check_out", "describe", "is_dataset", "WriterLock", "exchange", "lock_path", "staging_path",
           "own_scan_folder", "own_tree", "os_error_line"]

LOCK_SUFFIX = ".lock"


# -- what is there --------------------------------------------------------------------------
def is_dataset(path: str | os.PathLike) -> bool:
    """True if ``path`` is a folder holding a simgen dataset (its dataset.json says so)."""
    p = Path(path) / "dataset.json"
    try:
        info = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError):
        return False
    return isinstance(info, dict) and info.get("format") == "simgen-dataset"


def _count(path: Path, limit: int = 10000) -> tuple[int, str | None]:
    n, first = 0, None
    for dirpath, dirs, files in os.walk(path):
        dirs.sort()
        for f in sorted(files):
            n += 1
            if first is None:
                first = os.path.relpath(os.path.join(dirpath, f), path)
            if n >= limit:
                return n, first
    return n, first


def describe(path: str | os.PathLike) -> str:
    """What is at ``path`` in a few words (for the refusal line)."""
    p = Path(path)
    if p.is_symlink() and not p.exists():
        return "a broken symbolic link"
    if p.is_file():
        return f"a file ({p.stat().st_size} bytes)"
    if not p.is_dir():
        return "something that is not a file or folder"
    if is_dataset(p):
        try:
            info = json.loads((p / "dataset.json").read_text(encoding="utf-8"))
            n = info.get("frames")
        except (OSError, ValueError):
            n = None
        state = "complete" if info.get("complete") else "incomplete"
        return f"a simgen dataset ({n if n is not None else 'unknown number of'} frames, {state})"
    n, first = _count(p)
    if n == 0:
        return "a folder with only empty sub-folders"
    return f"a folder with {n}{'+' if n >= 10000 else ''} file(s) (e.g. '{first}')"


def _is_empty_dir(p: Path) -> bool:
    try:
        return p.is_dir() and not p.is_symlink() and not any(p.iterdir())
    except OSError:
        return False


# -- the policy -----------------------------------------------------------------------------
def check_out(path: str | os.PathLike, *, command: str, own: Callable[[Path], bool] | None = None,
              overwrite: bool = False, kind: str = "folder", writes_dataset: bool = False,
              flag: str = "--out") -> str:
    """Decide what writing ``command``'s output to ``path`` may do; nothing is written.

    Returns ``"new"`` (nothing there, or an empty folder), ``"own"`` (``own(path)`` is true: the
    command's own earlier output, to resume or to replace by a new run of the command) or
    ``"replace"`` (something else is there and ``overwrite`` is set). ``kind``: ``"folder"`` or
    ``"file"`` (a file output: an existing folder there is refused even with ``--overwrite``).
    Raises :class:`SimgenError` (one line) for anything else.
    """
    p = Path(path)
    _check_location(p, flag)
    if not (p.exists() or p.is_symlink()):
        return "new"
    if kind == "file":
        if p.is_dir():
            raise SimgenError(f"{flag}: {p} is a folder; name a file inside it (e.g. {p / ('out' + _ext(command))})")
        if own is not None and own(p):
            return "own"
        if not overwrite:
            raise SimgenError(f"{flag}: {p} already exists ({describe(p)}); use another path, or --overwrite to "
                              "replace it")
        return "replace"
    if _is_empty_dir(p):
        return "new"
    if own is not None and p.is_dir() and own(p):
        return "own"
    what = describe(p)
    if is_dataset(p) and not writes_dataset:
        raise SimgenError(f"{flag}: {p} holds {what}; simgen {command} never replaces a dataset, even with "
                          "--overwrite: use another --out folder")
    if not overwrite:
        raise SimgenError(f"{flag}: {p} already holds {what}, not an output of simgen {command}; use another "
                          "--out folder, or --overwrite to replace it")
    return "replace"


def _ext(command: str) -> str:
    return ".ply" if "export" in command else ""


def _check_location(p: Path, flag: str) -> None:
    try:
        full = p.resolve()
        cwd = Path.cwd().resolve()
    except OSError as e:
        raise SimgenError(f"{flag}: {p}: {os_error_line(e)}") from None
    if full == cwd or full in cwd.parents:
        raise SimgenError(f"{flag}: '{p}' is the working folder{'' if full == cwd else ' or above it'}; an output "
                          "goes into a folder of its own (e.g. --out ./out)")
    anc = full.parent
    while not anc.exists():
        if anc.is_symlink() or anc == anc.parent:
            break
        anc = anc.parent
    if anc.exists() and not anc.is_dir():
        raise SimgenError(f"{flag}: {p}: {anc} is a file, not a folder")
    if anc.is_dir() and not os.access(anc, os.W_OK | os.X_OK):
        # access() also reports a read-only file system (EROFS)
        why = "it is on a read-only file system" if _read_only_fs(anc) else "no permission to write there"
        raise SimgenError(f"{flag}: {p}: cannot write in {anc} ({why})")


def _read_only_fs(p: Path) -> bool:
    try:
        return bool(os.statvfs(p).f_flag & os.ST_RDONLY)
    except (OSError, AttributeError):
        return False


def own_scan_folder(fmt: str, names) -> Callable[[Path], bool]:
    """``own`` for a one-folder output (a scan, a camera frame): only regular files named as the
    writer names them, and a ``meta.json`` whose ``format`` is ``fmt``."""
    allowed = set(names) | {"meta.json"}

    def own(p: Path) -> bool:
        try:
            entries = list(p.iterdir())
            if not entries or any(not e.is_file() or e.is_symlink() or e.name not in allowed for e in entries):
                return False
            meta = json.loads((p / "meta.json").read_text(encoding="utf-8"))
        except (OSError, ValueError, UnicodeDecodeError):
            return False
        return isinstance(meta, dict) and meta.get("format") == fmt

    return own


def own_tree(check: Callable[[Path, list[str]], bool]) -> Callable[[Path], bool]:
    """``own`` from ``check(root, relative file paths)`` (for exports with a manifest)."""
    def own(p: Path) -> bool:
        rels = []
        for dirpath, _dirs, files in os.walk(p):
            for f in files:
                q = Path(dirpath, f)
                if q.is_symlink():
                    return False
                rels.append(q.relative_to(p).as_posix())
        try:
            return check(p, rels)
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            return False

    return own


def staging_path(path: str | os.PathLike) -> Path:
    """Where a resumable ``--overwrite`` writes its new output before the swap (beside ``path``)."""
    p = Path(path)
    return p.with_name(f".{p.name}.simgen-new")


# -- atomic swap ----------------------------------------------------------------------------
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _renameat2():
    if not sys.platform.startswith("linux"):
        return None
    import ctypes
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        f = libc.renameat2
    except (OSError, AttributeError):
        return None
    f.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    f.restype = ctypes.c_int
    return f


_EXCH = _renameat2()


def exchange(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """Swap ``a`` and ``b`` (both exist) in one atomic step where the OS allows (Linux); else by
    two renames (a crash between them leaves ``b``'s content at ``a`` missing until the next
    run). Returns True if the swap was atomic."""
    a, b = os.fspath(a), os.fspath(b)
    if _EXCH is not None:
        import ctypes
        if _EXCH(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
            return True
        err = ctypes.get_errno()
        if err not in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, errno.EXDEV):
            raise OSError(err, os.strerror(err), a)
    side = f"{a}.swap-{os.getpid()}"
    os.rename(a, side)
    os.rename(b, a)
    os.rename(side, b)
    return False


# -- the writer lock ------------------------------------------------------------------------
def lock_path(path: str | os.PathLike) -> Path:
    """The lock file of output ``path``: ``.<name>.lock`` in the same parent folder."""
    p = Path(path)
    return p.with_name(f".{p.name}{LOCK_SUFFIX}")


def _holder_text(command: str) -> bytes:
    return json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "command": command,
                       "since": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}).encode() + b"\n"


def _read_holder(fd: int) -> dict:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        d = json.loads(os.read(fd, 4096).decode("utf-8", "replace") or "{}")
        return d if isinstance(d, dict) else {}
    except (OSError, ValueError):
        return {}


class WriterLock:
    """An exclusive writer lock on output ``path`` (see the module docstring)::

        with WriterLock(out, "generate"):
            ...write...

    Raises :class:`SimgenError` when another live process holds it. ``stale`` is the holder
    record a killed earlier writer left (taken over), else None.
    """

    def __init__(self, path: str | os.PathLike, command: str, *, flag: str = "--out"):
        self.path = Path(path)
        self.file = lock_path(self.path)
        self.command = command
        self.flag = flag
        self.fd: int | None = None
        self.stale: dict | None = None

    def acquire(self) -> "WriterLock":
        import fcntl

        made, d = [], self.file.parent
        while not d.exists() and d != d.parent:
            made.append(d)
            d = d.parent
        self._made = made  # folders made for the lock only: removed again on release if still empty
        self.file.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._acquire(fcntl)
        except BaseException:
            self._rmdirs()
            raise
        return self

    def _rmdirs(self) -> None:
        for d in getattr(self, "_made", []):
            try:
                d.rmdir()
            except OSError:
                break

    def _acquire(self, fcntl) -> None:
        while True:
            fd = os.open(self.file, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as e:
                if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    os.close(fd)
                    raise
                h = _read_holder(fd)
                os.close(fd)
                who = (f"pid {h.get('pid', '?')} on host {h.get('host', '?')} (simgen {h.get('command', '?')}, "
                       f"since {h.get('since', '?')})") if h else "another process"
                raise SimgenError(f"{self.flag}: {self.path} is being written by {who}; wait for it to finish "
                                  "or use another --out") from None
            # the file may have been removed by a holder releasing between our open and flock
            try:
                same = os.fstat(fd).st_ino == os.stat(self.file).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        old = _read_holder(fd)
        if old:
            self.stale = old
            print(f"simgen: note: {self.path}: taking over the lock left by pid {old.get('pid', '?')} on host "
                  f"{old.get('host', '?')} (simgen {old.get('command', '?')}), which is no longer running",
                  file=sys.stderr)
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, _holder_text(self.command))
        os.fsync(fd)
        self.fd = fd

    def release(self) -> None:
        if self.fd is None:
            return
        with contextlib.suppress(OSError):
            os.unlink(self.file)  # while still held: a waiting writer re-checks the inode
        with contextlib.suppress(OSError):
            os.close(self.fd)  # closing drops the flock
        self.fd = None
        self._rmdirs()

    @property
    def held(self) -> bool:
        return self.fd is not None

    def __enter__(self) -> "WriterLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


# -- OS errors as one line ------------------------------------------------------------------
_OS_WHY = {errno.ENOSPC: "no space left on the device; free some space and re-run the same command (it resumes)",
           errno.EROFS: "the file system is read-only",
           errno.EACCES: "permission denied",
           errno.EPERM: "operation not permitted",
           errno.EDQUOT: "disk quota exceeded; free some space and re-run the same command (it resumes)",
           errno.ENOTDIR: "a part of the path is a file, not a folder",
           errno.EISDIR: "is a folder, expected a file",
           errno.ENOENT: "no such file or folder",
           errno.ENAMETOOLONG: "the name is too long",
           errno.EIO: "input/output error (a damaged disk or medium?)"}

USER_ERRNOS = frozenset(_OS_WHY)


def os_error_line(e: OSError) -> str:
    """``<file>: <what went wrong>`` for an OS error (no traceback material)."""
    why = _OS_WHY.get(e.errno or -1, e.strerror or str(e))
    name = e.filename if e.filename is not None else ""
    return f"{name}: {why}" if name else why


@contextlib.contextmanager
def claimed(path: str | os.PathLike, command: str, **check):
    """Hold the writer lock on ``path`` and re-check it (:func:`check_out` with ``check``) for
    the duration of the write: call :func:`check_out` once before the work, this around the
    write."""
    with WriterLock(path, command, flag=check.get("flag", "--out")):
        yield check_out(path, command=command, **check)


@contextlib.contextmanager
def run_folder(path: str | os.PathLike, command: str, *, own: Callable[[Path], bool], overwrite: bool = False,
               lock: bool = True):
    """The folder a resumable run (training, a sweep, an evaluation) writes into, under the writer
    lock: ``path`` itself when it is new or the command's own (resumed), else, with ``overwrite``,
    the staging folder :func:`staging_path` (itself resumable), swapped in atomically when the
    block ends without an exception. ``lock=False`` (a torchrun rank other than 0): no lock."""
    path = Path(path)
    check_out(path, command=command, own=own, overwrite=overwrite)
    with (WriterLock(path, command) if lock else contextlib.nullcontext()):
        state = check_out(path, command=command, own=own, overwrite=overwrite)
        if state != "replace" or not lock:
            yield path
            return
        st = staging_path(path)
        if (st.exists() or st.is_symlink()) and not (st.is_dir() and own(st)):
            if st.is_dir() and not st.is_symlink():
                import shutil
                shutil.rmtree(st)  # another --overwrite's unfinished staging folder (simgen's own)
            else:
                st.unlink()
        yield st
        if st.exists():
            exchange(st, path)
            import shutil
            if st.is_dir() and not st.is_symlink():
                shutil.rmtree(st)
            else:
                st.unlink()
