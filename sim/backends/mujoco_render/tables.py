"""The compiled scene: MuJoCo model plus per-geom label tables, and the raw view of MuJoCo's
scene geom buffer used for frustum culling."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ._mj import _mujoco


@dataclass
class CompiledScene:
    """A scene compiled to a static MuJoCo model plus the per-geom label tables.

    geom_layer (G,) uint16 and geom_instance (G,) uint32 are indexed by MuJoCo geom id;
    geom_material (G,) int32 indexes ``material_names``; ``material_variants[name]`` lists the model
    material ids of a scene material's texture variants (one id for untextured materials).
    """

    model: Any
    geom_layer: np.ndarray
    geom_instance: np.ndarray
    geom_material: np.ndarray
    material_names: list[str]
    material_colors: np.ndarray  # (M, 4) model rgba (brightened for textured materials)
    material_variants: dict[str, list[int]]
    sky_texid: int
    fingerprint: str
    texture_size: int
    n_meshes: int
    n_faces: int
    build_s: float
    compile_s: float
    center: np.ndarray
    extent: float

    def __getstate__(self) -> dict:
        # the model as MuJoCo's binary model file (MJB): unpickling an MjModel takes ~3x as long as
        # loading the same bytes with :func:`model_from_bytes` (the set-up cache's mjmodel entries)
        return {**self.__dict__, "model": ("mjb", model_bytes(self.model))}

    def __setstate__(self, state: dict) -> None:
        m = state.get("model")
        if isinstance(m, tuple) and len(m) == 2 and m[0] == "mjb":
            state = {**state, "model": model_from_bytes(m[1])}
        self.__dict__.update(state)

    @property
    def ngeom(self) -> int:
        return int(self.model.ngeom)

    @property
    def direct_codes(self) -> bool:
        """True when label colours encode (layer, instance) directly (layers <= 255, instances <= 65535)."""
        return (self.ngeom == 0 or (int(self.geom_layer.max()) <= 255 and int(self.geom_instance.max()) <= 65535))

    def world_vertices(self, geom: int) -> np.ndarray:
        """(V, 3) world-frame vertices of a geom as MuJoCo holds them (for placement tests)."""
        m = self.model
        mid = int(m.geom_dataid[geom])
        a, n = int(m.mesh_vertadr[mid]), int(m.mesh_vertnum[mid])
        v = np.asarray(m.mesh_vert[a:a + n], np.float64)
        mj = _mujoco()
        R = np.zeros(9)
        mj.mju_quat2Mat(R, np.asarray(m.geom_quat[geom], np.float64))
        return v @ R.reshape(3, 3).T + np.asarray(m.geom_pos[geom], np.float64)


def model_bytes(model) -> bytes:
    """MuJoCo's binary model file (MJB) of ``model`` (``mj_saveModel``: every model array, so
    :func:`model_from_bytes` gives back an identical model)."""
    mj = _mujoco()
    buf = np.empty(mj.mj_sizeModel(model), np.uint8)
    mj.mj_saveModel(model, None, buf)
    return buf.tobytes()


def model_from_bytes(data: bytes):
    """The ``MjModel`` of MJB bytes (:func:`model_bytes`): loaded by MuJoCo from an in-memory file
    (a Linux ``memfd``: ~0.05 CPU s for the town's 29 MB) or, where there is none, from MuJoCo's
    virtual file system (~0.11 s; unpickling an ``MjModel`` takes ~0.13-0.15 s)."""
    import os

    mj = _mujoco()
    fd = None
    try:
        fd = os.memfd_create("simgen-model.mjb", getattr(os, "MFD_CLOEXEC", 0))
        with os.fdopen(os.dup(fd), "wb") as f:
            f.write(data)
        path = f"/proc/self/fd/{fd}"
        if os.path.exists(path):
            return mj.MjModel.from_binary_path(path)
    except (AttributeError, OSError):
        pass
    finally:
        if fd is not None:
            os.close(fd)
    return mj.MjModel.from_binary_path("model.mjb", {"model.mjb": bytes(data)})


def _geom_buffer_view(scn) -> np.ndarray | None:
    """(maxgeom, sizeof(mjvGeom)) uint8 view of ``scn.geoms``' memory, or None if its layout is
    not the expected one (then culling is simply off)."""
    import ctypes

    try:
        g = scn.geoms
        if len(g) < 2 or scn.ngeom < 1:
            return None
        a0 = g[0].size.ctypes.data
        stride = g[1].size.ctypes.data - a0
        start = a0 - 40  # 10 ints precede size[3] in mjvGeom
        if stride < 200 or stride > 1024 or g[0].pos.ctypes.data - a0 != 12 or g[0].rgba.ctypes.data - a0 != 60:
            return None
        buf = (ctypes.c_ubyte * (stride * len(g))).from_address(start)
        raw = np.frombuffer(buf, np.uint8).reshape(len(g), stride)
        n = scn.ngeom
        ints = raw[:n, :40].copy().view(np.int32).reshape(n, 10)
        if not (np.array_equal(ints[:, 3], [x.objid for x in g[:n]]) and
                np.array_equal(ints[:, 5], [x.matid for x in g[:n]]) and
                np.array_equal(ints[:, 9], [x.segid for x in g[:n]]) and
                np.array_equal(raw[:n, 52:64].copy().view(np.float32).reshape(n, 3), np.array([x.pos for x in g[:n]]))):
            return None
        return raw
    except Exception:
        return None


# -- renderer ---------------------------------------------------------------------------------
