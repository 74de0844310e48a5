"""Mesh sources: files through trimesh, procedural generators, and the prefab library.

A *generator* is a function ``fn(rng: np.random.Generator, **params) -> dict[str, MeshData]``
returning named parts in the prefab frame (z-up, metres, origin at the base centre on the
ground). It must be deterministic for a given rng seed and params. Register one with
:func:`generator`. Generators live in :mod:`sim.procedural`; the prefab *definitions* (which
generator, which params, layers and materials) are data under the ``assets/`` folder.
"""
from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Callable

import numpy as np

from .errors import ConfigError
from .scene import MeshData

GeneratorFn = Callable[..., dict[str, MeshData]]
_GENERATORS: dict[str, GeneratorFn] = {}
MESH_SUFFIXES = {".obj", ".glb", ".gltf", ".ply", ".stl", ".off"}


def generator(name: str) -> Callable[[GeneratorFn], GeneratorFn]:
    """Decorator registering a procedural mesh generator under ``name``."""
    def deco(fn: GeneratorFn) -> GeneratorFn:
        _GENERATORS[name] = fn
        return fn
    return deco


def generators() -> dict[str, GeneratorFn]:
    from . import procedural  # noqa: F401  (registers the built-in generators)
    return dict(_GENERATORS)


def assets_dir() -> Path:
    """The installed ``assets/`` data folder."""
    here = Path(__file__).resolve().parent.parent / "assets"
    if here.is_dir():
        return here
    import importlib.resources
    return Path(str(importlib.resources.files("assets")))


def _freeze(params: dict) -> str:
    return json.dumps(params, sort_keys=True, default=str)


@functools.lru_cache(maxsize=512)
def _run_generator(name: str, frozen: str) -> dict[str, MeshData]:
    params = json.loads(frozen)
    seed = int(params.pop("seed", 0))
    return generators()[name](np.random.default_rng(seed), **params)


def generate(name: str, params: dict | None = None, *, source: str | None = None,
             field: str = "generator") -> dict[str, MeshData]:
    """Run a registered generator (results cached per name and params)."""
    gens = generators()
    if name not in gens:
        raise ConfigError(source, field, f"unknown generator '{name}' (known: {', '.join(sorted(gens))})")
    try:
        parts = _run_generator(name, _freeze(params or {}))
    except TypeError as e:
        raise ConfigError(source, f"{field}.params", f"bad parameters for generator '{name}': {e}") from None
    except (ValueError, IndexError, ZeroDivisionError, OverflowError) as e:  # geometry the params cannot make
        raise ConfigError(source, f"{field}.params", f"expected parameters generator '{name}' can build, got "
                          f"{_freeze(params or {})[:120]} ({e.__class__.__name__}: {e})") from None
    return parts


@functools.lru_cache(maxsize=256)
def _load_mesh_cached(path: str, mtime: float) -> dict[str, MeshData]:
    import trimesh

    loaded = trimesh.load(path, force=None, process=False)
    out: dict[str, MeshData] = {}
    if isinstance(loaded, trimesh.Scene):
        for node in loaded.graph.nodes_geometry:
            T, gname = loaded.graph[node]
            g = loaded.geometry[gname]
            if not isinstance(g, trimesh.Trimesh) or len(g.faces) == 0:
                continue
            m = MeshData(g.vertices, g.faces).transformed(np.asarray(T, float))
            out[str(node)] = m
    elif isinstance(loaded, trimesh.Trimesh):
        uv = None
        vis = getattr(loaded, "visual", None)
        if vis is not None and getattr(vis, "uv", None) is not None and len(vis.uv) == len(loaded.vertices):
            uv = vis.uv
        out["main"] = MeshData(loaded.vertices, loaded.faces, uv)
    if not out or sum(m.n_faces for m in out.values()) == 0:
        raise ValueError("no triangles in file")
    return _clean_parts(out, path)


class MeshProblem(ValueError):
    """A mesh file whose geometry cannot be used (the message says what was expected)."""


def _clean_parts(parts: dict[str, MeshData], path: str) -> dict[str, MeshData]:
    """Refuse NaN/inf vertices; drop zero-area triangles with one warning line on stderr."""
    import sys

    dropped = total = 0
    out: dict[str, MeshData] = {}
    for name, m in parts.items():
        bad = ~np.isfinite(m.vertices).all(axis=1)
        if bad.any():
            raise MeshProblem(f"expected finite vertex coordinates, got {int(bad.sum())} vertices with NaN or "
                              f"infinity (first: vertex {int(np.flatnonzero(bad)[0])} of part '{name}')")
        t = m.vertices[m.faces]
        area2 = np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
        keep = area2 > 0
        total += len(keep)
        if not keep.all():
            dropped += int((~keep).sum())
            m = MeshData(m.vertices, m.faces[keep], m.uv)
        if m.n_faces:
            out[name] = m
    if not out:
        raise MeshProblem(f"expected triangles with a non-zero area, got {total} that all have zero area")
    if dropped:
        print(f"simgen: warning: {path}: dropped {dropped} zero-area triangles of {total}", file=sys.stderr)
    return out


def load_mesh_file(path: str | Path, *, source: str | None = None, field: str = "mesh") -> dict[str, MeshData]:
    """Load a mesh file (OBJ, GLB/GLTF, PLY, STL, OFF) through trimesh.

    Returns named parts: one ``main`` part for a single mesh, one per geometry node for a scene
    file (node transforms applied).
    """
    p = Path(path)
    if p.suffix.lower() not in MESH_SUFFIXES:
        raise ConfigError(source, field, f"unsupported mesh format '{p.suffix}' for {p} "
                          f"(expected one of {', '.join(sorted(MESH_SUFFIXES))})")
    if not p.is_file():
        raise ConfigError(source, field, f"mesh file not found: {p}")
    try:
        return _load_mesh_cached(str(p.resolve()), p.stat().st_mtime)
    except MeshProblem as e:
        raise ConfigError(source, field, f"{p}: {e}") from None
    except Exception as e:  # trimesh raises many kinds on broken files
        raise ConfigError(source, field, f"cannot read mesh file {p}: {e}") from None
