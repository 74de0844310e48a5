"""Unit primitive meshes (box, cylinder, cone, icosphere) as ``trimesh.creation`` makes them,
stored once in ``templates.npz`` so that making primitives does not import trimesh (~2-5 s).

Every array in the file is trimesh's own output (``python -m sim.procedural.templates`` writes
it again; ``tests/test_procedural_templates.py`` checks it byte for byte against trimesh and
checks that the primitives built from it equal trimesh's for random sizes). A parameter the
file lacks is made with trimesh (imported then). Frames: prefab frame, metres, z up.
"""
from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

FILE = Path(__file__).with_name("templates.npz")
CYLINDER_SECTIONS = tuple(range(3, 33))
SPHERE_SUBDIVISIONS = (0, 1, 2, 3)


@functools.lru_cache(maxsize=1)
def _stored() -> dict[str, np.ndarray]:
    try:
        with np.load(FILE, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError):  # missing or unreadable: trimesh makes everything
        return {}


def _get(key: str, make) -> tuple[np.ndarray, ...]:
    d = _stored()
    n = sum(1 for k in d if k.startswith(key + ":"))
    if n:
        return tuple(d[f"{key}:{i}"] for i in range(n))
    return tuple(np.array(a) for a in make())


def _trimesh_arrays(key: str) -> tuple[np.ndarray, ...]:
    """``key``'s arrays made with trimesh: ``box``, ``cylinder/S``, ``cone/S``, ``icosphere/N``
    (vertices, faces) and ``ico_levels/N`` (icosahedron vertices and faces, then per
    subdivision level the unique-edge pairs whose midpoints are appended and the new faces)."""
    import trimesh

    kind, _, p = key.partition("/")
    if kind == "box":
        m = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    elif kind == "cylinder":
        m = trimesh.creation.cylinder(radius=1.0, height=1.0, sections=int(p))
    elif kind == "cone":
        m = trimesh.creation.cone(radius=1.0, height=1.0, sections=int(p))
    elif kind == "icosphere":
        m = trimesh.creation.icosphere(subdivisions=int(p), radius=1.0)
    elif kind == "ico_levels":
        from trimesh import grouping
        from trimesh.geometry import faces_to_edges

        ico = trimesh.creation.icosahedron()
        out = [np.array(ico.vertices), np.array(ico.faces)]
        faces = np.array(ico.faces)
        for _ in range(int(p)):  # trimesh.remesh.subdivide's topology (independent of the vertices)
            edges = np.sort(faces_to_edges(faces), axis=1)
            unique, inverse = grouping.unique_rows(edges)
            nv = int(faces.max()) + 1
            mid_idx = inverse.reshape((-1, 3)) + nv
            f = np.column_stack([faces[:, 0], mid_idx[:, 0], mid_idx[:, 2], mid_idx[:, 0], faces[:, 1], mid_idx[:, 1],
                                 mid_idx[:, 2], mid_idx[:, 1], faces[:, 2], mid_idx[:, 0], mid_idx[:, 1],
                                 mid_idx[:, 2]]).reshape((-1, 3))
            out += [edges[unique], f]
            faces = f
        return tuple(out)
    else:
        raise KeyError(key)
    return np.array(m.vertices), np.array(m.faces)


def arrays(key: str) -> tuple[np.ndarray, ...]:
    """The stored arrays of ``key`` (see :func:`_trimesh_arrays`), else trimesh's. Read-only use."""
    return _get(key, lambda: _trimesh_arrays(key))


def icosphere(subdivisions: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, faces) of ``trimesh.creation.icosphere(subdivisions, radius)``, by its own
    arithmetic (midpoints, then every vertex moved onto the sphere after each level)."""
    a = arrays(f"ico_levels/{int(subdivisions)}")
    v, faces = np.array(a[0], np.float64), a[1]
    radius = float(radius)
    for lvl in range(int(subdivisions)):
        edges, faces = a[2 + 2 * lvl], a[3 + 2 * lvl]
        v = np.vstack((v, v[edges].mean(axis=1)))
        scalar = np.sqrt(np.dot(v ** 2, [1, 1, 1]))
        v += (v / scalar.reshape((-1, 1))) * (radius - scalar).reshape((-1, 1))
    if int(subdivisions) <= 0:
        scalar = np.sqrt(np.dot(v ** 2, [1, 1, 1]))
        v += (v / scalar.reshape((-1, 1))) * (radius - scalar).reshape((-1, 1))
    return v, np.array(faces)


def all_keys() -> list[str]:
    return (["box"] + [f"{k}/{s}" for k in ("cylinder", "cone") for s in CYLINDER_SECTIONS]
            + [f"{k}/{n}" for k in ("icosphere", "ico_levels") for n in SPHERE_SUBDIVISIONS])


def write(path: Path = FILE) -> None:
    """(Re)write the template file from trimesh."""
    from ..io.atomic import atomic_write_bytes
    import io

    d = {f"{k}:{i}": a for k in all_keys() for i, a in enumerate(_trimesh_arrays(k))}
    buf = io.BytesIO()
    np.savez_compressed(buf, **d)
    atomic_write_bytes(Path(path), buf.getvalue())


if __name__ == "__main__":
    write()
    print(f"wrote {FILE}")
