"""Dataset exporters to the field's formats: one module each, registered by name.

Built-ins (``simgen dataset export-NAME DIR --out OUT``): ``coco`` (:mod:`.coco`; ``--panoptic``:
:mod:`.coco_panoptic`), ``kitti``
(odometry layout, :mod:`.kitti`), ``kitti_objects`` (``export-kitti --objects``,
:mod:`.kitti_objects`), ``rosbag`` (:mod:`.rosbag`), ``pcd`` (:mod:`.pcd`), ``las``
(:mod:`.las`), ``rerun`` (:mod:`.rerun`). An exporter module defines ``NAME``, ``FORMAT`` (the
``manifest.json`` format tag), ``REQUIRES`` (modules of the ``exports`` extra it imports),
``check(ds, **opts)`` (raise :class:`~sim.errors.SimgenError` in one line when the dataset
lacks what the format needs: nothing is written) and ``write(ds, tmp, **opts) -> str`` (write
into the temp folder ``tmp``; returns a one-line summary). Adding one: a module and its name in
``_BUILTIN``.

:func:`export` applies the output policy of every writing command (:mod:`sim.io.outdir`): the
output is checked before any work (a new or empty folder; this exporter's own earlier output;
anything else only with ``overwrite``, a dataset never), the writer lock is held while writing,
everything is written into a temp folder beside ``--out`` and swapped in at the end with a
``manifest.json`` (size + sha256 of every file) -- so a failed export leaves the old output.
"""
from __future__ import annotations

import importlib
import json
import os
from pathlib import Path
from types import ModuleType

from ...errors import ConfigError
from ..dataset_index import sha256_file

__all__ = ["export", "exporter", "names", "EXTRA"]

EXTRA = "exports"
_BUILTIN = ("coco", "kitti", "kitti_objects", "rosbag", "pcd", "las", "rerun")


def names() -> list[str]:
    return list(_BUILTIN)


def exporter(name: str) -> ModuleType:
    """The exporter module ``name``."""
    if name not in _BUILTIN:
        raise ConfigError(None, "exporter", f"expected one of {', '.join(_BUILTIN)}, got {name!r}")
    return importlib.import_module(f"{__name__}.{name}")


def require(modules) -> None:
    """Import each module; a missing one raises ModuleNotFoundError (the CLI names the extra)."""
    for m in modules:
        importlib.import_module(m)


def _manifest(root: Path, fmt: str, source: str) -> dict:
    files = {}
    for dirpath, _dirs, fs in os.walk(root):
        for f in fs:
            p = Path(dirpath, f)
            rel = p.relative_to(root).as_posix()
            if rel != "manifest.json":
                files[rel] = {"bytes": p.stat().st_size, "sha256": sha256_file(p)}
    return {"format": fmt, "source": source, "files": dict(sorted(files.items()))}


def _own(fmt: str):
    from ..outdir import own_tree

    def check(root: Path, rels: list[str]) -> bool:
        m = json.loads((root / "manifest.json").read_text(encoding="utf-8"))
        return m.get("format") == fmt and sorted(rels) == sorted([*m["files"], "manifest.json"])

    return own_tree(check)


def export(name: str, root: str | os.PathLike, out: str | os.PathLike, *, overwrite: bool = False, **opts) -> tuple[Path, str]:
    """Export dataset ``root`` with exporter ``name`` into the folder ``out``; returns (out, summary)."""
    from ..atomic import atomic_dir, json_bytes
    from ..dataset import open as open_dataset
    from ..outdir import check_out, claimed

    mod = exporter(name)
    ds = open_dataset(root)
    mod.check(ds, **opts)
    require(mod.REQUIRES)
    command = f"dataset export-{name.replace('_', '-')}"
    policy = dict(command=command, own=_own(mod.FORMAT), overwrite=overwrite)
    check_out(out, **policy)
    out = Path(out)
    with claimed(out, **policy):
        with atomic_dir(out) as tmp:
            summary = mod.write(ds, tmp, **opts)
            (tmp / "manifest.json").write_bytes(json_bytes(_manifest(tmp, mod.FORMAT, ds.root.name)))
    return out, summary


def need_labels(ds, what: str, labeler: str | tuple[str, ...] | None = None) -> None:
    """One-line error unless every frame of ``ds`` has a ``labels.json`` made by ``labeler``
    (``what``: what it gives, for the message)."""
    from ...labelers import dataset_labelers

    ran = dataset_labelers(ds)
    missing = [x for x in ((labeler,) if isinstance(labeler, str) else (labeler or ())) if x not in ran]
    if missing and (ran or ds.info.get("labelers") is not None):
        raise ConfigError(str(ds.root), "labelers", f"the dataset has no {what} (generated with --labelers "
                          f"{','.join(ran) or 'none'}); regenerate it with --labelers including {','.join(missing)}")
    for f in ds:
        if f"frames/{f.id}/labels.json" not in f.record.get("files", {}):
            raise ConfigError(str(ds.root), "labels", f"frame {f.id} has no labels.json, so no {what} "
                              "(the dataset was generated without labelers); regenerate it with this simgen")


def sensors_of(ds, kind: str) -> list[str]:
    return [s["name"] for s in ds.rig.get("sensors", []) if s["type"] == kind]
