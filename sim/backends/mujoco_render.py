"""Camera rendering with MuJoCo: RGB, semantic and instance segmentation, and depth.

A :class:`~sim.scene.Scene` is compiled once into a static MuJoCo model (:func:`compile_scene`,
cached per scene content and texture size) and rendered with MuJoCo's OpenGL renderer through
:class:`MujocoRenderer`. The renderer reads the scene and never mutates it.

Model. One mesh asset per (prefab, part, instance scale): the part's vertices in the *prefab*
frame times the instance scale, so all equally scaled instances of a prefab share their assets;
one geom per (instance, part) in the world body, placed at the instance pose (rigid), with
``contype = conaffinity = 0`` (no physics). Instances whose pose is not rigid get their own
world-frame asset. MuJoCo re-centres each mesh to its inertial frame and compensates in the geom
pose, so the rendered triangles are exactly :meth:`Scene.world_mesh`'s (tested). Textured
materials get box-projected texture coordinates (``texture_scale`` repeats per metre, in the
prefab frame) unless the mesh brings its own ``uv``. Per geom the model keeps its layer id,
instance id and material: :attr:`CompiledScene.geom_layer` / ``geom_instance``.

Textures. ``Material.texture`` names a procedural texture (:data:`TEXTURE_NAMES`: ``checker``,
``brick``, ``grass``, ``asphalt``, ``concrete``, ``wood``, ``tiles``, ``roof_tiles``, ``paving``,
``gravel``, ``stone``, ``plaster``, ``bark``, ``birch_bark``, ``leaves``, ``fabric``, ``carpet``,
``books``, ``corrugated``, ``metal``, ``sand``, ``noise``; ``texture_size`` pixels square), or an
image file (``.png``/``.jpg``; relative paths resolve against the scene's ``source`` folder and
the assets folder). Other names render with a seeded ``noise`` texture. Textures are near-white
patterns multiplied by the material colour; each has three variants (index 0 canonical) between
which :class:`~sim.sensors.camera.Appearance` may swap.

Frames. Per pose up to two OpenGL passes: a lit pass (RGB) and a flat-colour segmentation pass
whose colour buffer carries the labels and whose depth buffer gives the depth. Labels: each
scene geom's MuJoCo ``segid`` is set so that the id colour *is* the label -- red/green = instance
id (16 bits), blue = layer id (8 bits) -- when all layer ids are <= 255 and instance ids <= 65535;
otherwise the colour is the geom index + 1 and numpy looks the labels up. Multisampling is off
(``offsamples = 0``), so no pixel blends two ids. Depth is read from the float depth buffer
(MuJoCo's reversed-Z projection) and converted to metres along the optical axis; 0 where nothing
lies within ``far``. Back faces are not culled (the LiDAR ray caster hits both sides too).

Sky. In the RGB pass MuJoCo draws its skybox as a cylinder of radius ``0.7 x frustum far``
around the camera; the RGB pass therefore uses ``far / 0.7`` so that geometry up to ``far``
shows in RGB like in the labels (beyond about ``far`` it fades into the sky).

Speed. The scene's geoms are handed to MuJoCo once (``mjv_updateScene``); per pose only the
camera changes, and (``cull=True``) only the geoms whose bounding sphere meets the view frustum
are drawn. Labels and depth are read with ``mjr_readPixels`` into reused buffers and decoded with
numpy (no per-frame Python loop over geoms). ``tiles`` renders several poses into one offscreen
buffer per readback; :class:`RendererPool` runs several renderers (one GL context each) in
threads -- MuJoCo releases the GIL while it renders.

Usage::

    from sim.backends.mujoco_render import MujocoRenderer
    from sim.sensors.camera import Appearance, camera_preset

    with MujocoRenderer(scene, camera_preset("rgb-640x480"), Appearance.from_seed(3)) as r:
        frames = r.render(poses)          # (N, 4, 4) world_from_camera, x forward, y left, z up
    frames.rgb, frames.semantic, frames.instance, frames.depth

GL. :mod:`sim.backends.gl` picks EGL/OSMesa before mujoco is imported. Each renderer owns one GL
context and is used from one thread at a time; :meth:`MujocoRenderer.close` (or ``with``) frees
it, and renderers still open at interpreter exit are closed before the EGL display goes away.
"""
from __future__ import annotations

import atexit
import functools
import hashlib
import math
import threading
import time
import weakref
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError, SimgenError
from ..scene import MeshData, Scene
from ..sensors.camera import Appearance, CameraSpec, Frames, check_poses
from ..transforms import is_rigid
from . import gl

TEXTURE_NAMES = ("checker", "brick", "grass", "asphalt", "concrete", "wood", "tiles", "noise", "sand",
                 "leaves", "metal", "roof_tiles", "paving", "gravel", "stone", "plaster", "bark", "birch_bark",
                 "fabric", "carpet", "books", "corrugated")
N_TEXTURE_VARIANTS = 3
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")
_SKY_FAR_FACTOR = 0.7  # MuJoCo draws the skybox at 0.7 x frustum far
_MODEL_LOCK = threading.RLock()


def _mujoco():
    gl.gl_backend()  # decide MUJOCO_GL before mujoco is imported anywhere in this process
    import mujoco
    return mujoco


# -- procedural textures ----------------------------------------------------------------------
def _value_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """Tileable (size, size) value noise in [0, 1] with ``cells`` lattice cells per side."""
    cells = max(1, min(cells, size))
    g = rng.random((cells, cells))
    x = np.arange(size) * cells / size
    i0 = np.floor(x).astype(int) % cells
    i1 = (i0 + 1) % cells
    f = x - np.floor(x)
    f = f * f * (3 - 2 * f)
    a = g[i0][:, i0] * (1 - f)[None, :] + g[i0][:, i1] * f[None, :]
    b = g[i1][:, i0] * (1 - f)[None, :] + g[i1][:, i1] * f[None, :]
    return a * (1 - f)[:, None] + b * f[:, None]


def _fbm(rng: np.random.Generator, size: int, base: int, octaves: int = 4) -> np.ndarray:
    out = np.zeros((size, size))
    amp, tot = 1.0, 0.0
    for o in range(octaves):
        out += amp * _value_noise(rng, size, base * 2 ** o)
        tot += amp
        amp *= 0.5
    return out / tot


@functools.lru_cache(maxsize=64)
def procedural_texture(name: str, variant: int = 0, size: int = 256) -> np.ndarray:
    """(size, size, 3) uint8 tileable texture (near white; multiplied by the material colour)."""
    key = name if name in TEXTURE_NAMES else "noise"
    seed = zlib.crc32(f"{name}/{variant}".encode())
    rng = np.random.default_rng(seed)
    s = size
    yy, xx = np.mgrid[0:s, 0:s] / s
    tint = np.ones(3)
    if key == "checker":
        n = (8, 4, 16)[variant % 3]
        c = ((np.floor(xx * n) + np.floor(yy * n)) % 2)
        v = 1.0 - (0.45, 0.3, 0.55)[variant % 3] * c
    elif key == "brick":
        nr, nc = (8, 10, 6)[variant % 3], (4, 5, 3)[variant % 3]
        r = np.floor(yy * nr)
        xs = xx * nc + 0.5 * (r % 2)
        cx, cy = xs - np.floor(xs), yy * nr - r
        mortar = (cx < 0.05) | (cy < 0.1)
        bid = (np.floor(xs) % nc + r * nc).astype(int)
        shade = 0.72 + 0.18 * rng.random(int(nr * nc) + nc + 1)[bid]
        v = np.where(mortar, 0.97, shade * (0.9 + 0.1 * _fbm(rng, s, 8)))
        tint = (np.ones(3), np.array([0.85, 0.8, 0.8]), np.array([1.0, 0.92, 0.85]))[variant % 3]
    elif key == "grass":
        v = 0.62 + 0.38 * (0.6 * _value_noise(rng, s, 64) + 0.4 * _fbm(rng, s, 4))
        tint = (np.ones(3), np.array([1.0, 0.93, 0.7]), np.array([0.85, 1.0, 0.85]))[variant % 3]
    elif key == "asphalt":
        v = 0.72 + 0.2 * _value_noise(rng, s, 128) + 0.08 * _fbm(rng, s, 4)
        speck = rng.random((s, s)) < 0.01
        v = np.where(speck, 1.0, v)
        if variant % 3 == 1:  # worn: lighter blotches
            v = np.clip(v + 0.15 * (_fbm(rng, s, 2) > 0.55), 0, 1)
        elif variant % 3 == 2:  # patched
            v = v * (0.85 + 0.15 * (_value_noise(rng, s, 3) > 0.5))
    elif key == "concrete":
        v = 0.8 + 0.2 * _fbm(rng, s, (4, 2, 8)[variant % 3])
        tint = (np.ones(3), np.array([0.95, 0.93, 0.88]), np.array([0.9, 0.92, 0.95]))[variant % 3]
    elif key == "wood":
        w = np.sin((xx * (12, 8, 18)[variant % 3] + 2.5 * _fbm(rng, s, 2)) * 2 * np.pi)
        v = 0.78 + 0.16 * w + 0.06 * _value_noise(rng, s, 64)
    elif key == "tiles":
        n = (6, 4, 10)[variant % 3]
        cx, cy = (xx * n) % 1.0, (yy * n) % 1.0
        grout = (cx < 0.04) | (cy < 0.04)
        tid = (np.floor(xx * n) + n * np.floor(yy * n)).astype(int)
        v = np.where(grout, 0.6, 0.88 + 0.12 * rng.random(n * n + n + 1)[tid])
    elif key == "sand":
        v = 0.82 + 0.12 * _value_noise(rng, s, 128) + 0.06 * _fbm(rng, s, 4)
    elif key == "leaves":
        v = 0.55 + 0.45 * _fbm(rng, s, 16, 3)
        tint = (np.ones(3), np.array([1.0, 0.85, 0.6]), np.array([0.9, 1.0, 0.8]))[variant % 3]
    elif key == "roof_tiles":
        nr, nc = (10, 8, 12)[variant % 3], (8, 6, 10)[variant % 3]
        r = np.floor(yy * nr)
        xs = xx * nc + 0.5 * (r % 2)
        fy_, fx_ = yy * nr - r, xs - np.floor(xs)
        tid = (np.floor(xs) % nc + r * nc).astype(int)
        v = (0.65 + 0.3 * fy_) * (0.85 + 0.15 * rng.random(int(nr * nc) + nc + 1)[tid])
        v = np.where(fx_ < 0.04, 0.55, v)
    elif key == "paving":
        n = (5, 4, 7)[variant % 3]
        r = np.floor(yy * n)
        xs = xx * n + 0.5 * (r % 2)
        joint = ((xs % 1.0) < 0.05) | ((yy * n % 1.0) < 0.05)
        tid = (np.floor(xs) % n + r * n).astype(int)
        v = np.where(joint, 0.62, (0.85 + 0.12 * rng.random(n * n + n + 1)[tid]) * (0.92 + 0.08 * _value_noise(rng, s, 64)))
    elif key == "gravel":
        v = 0.55 + 0.45 * (0.7 * _value_noise(rng, s, 96) + 0.3 * _value_noise(rng, s, 32))
    elif key == "stone":
        v = 0.7 + 0.3 * np.abs(2 * _fbm(rng, s, (4, 6, 3)[variant % 3]) - 1) ** 0.5
    elif key == "plaster":
        v = 0.88 + 0.12 * _fbm(rng, s, (6, 4, 10)[variant % 3])
    elif key == "bark":
        streak = _value_noise(rng, s, 48)
        ridges = np.sin((xx * (24, 16, 32)[variant % 3] + 1.5 * _fbm(rng, s, 3)) * 2 * np.pi) * 0.5 + 0.5
        v = 0.55 + 0.45 * (0.5 * ridges + 0.5 * streak)
    elif key == "birch_bark":
        dash = (_value_noise(rng, s, 40) > 0.72) & (np.sin(yy * 60 * np.pi + 3 * _fbm(rng, s, 4)) > 0.6)
        v = np.where(dash, 0.25, 0.92 + 0.08 * _fbm(rng, s, 8))
    elif key == "fabric":
        n = (64, 48, 96)[variant % 3]
        v = 0.8 + 0.1 * np.sin(xx * n * np.pi) * np.sin(yy * n * np.pi) + 0.1 * _value_noise(rng, s, 16)
    elif key == "carpet":
        v = 0.72 + 0.28 * _value_noise(rng, s, 128) * (0.7 + 0.3 * _fbm(rng, s, 4))
    elif key == "books":
        nb, nrow = (24, 18, 32)[variant % 3], 4
        row = np.floor(yy * nrow)
        bid = (np.floor(xx * nb) + row * nb).astype(int)
        pal = 0.45 + 0.55 * rng.random((nb * nrow + nb + 1, 3))
        gap = (yy * nrow % 1.0) < 0.08
        v = np.where(gap, 0.35, 1.0)
        tint3 = np.where(gap[..., None], 1.0, pal[bid])
        rgb = np.clip(v[..., None] * tint3, 0.0, 1.0)
        return np.ascontiguousarray(np.round(rgb * 255).astype(np.uint8))
    elif key == "corrugated":
        v = 0.78 + 0.2 * np.sin(xx * (24, 16, 32)[variant % 3] * 2 * np.pi) + 0.02 * _value_noise(rng, s, 64)
    elif key == "metal":
        v = 0.85 + 0.1 * _value_noise(rng, s, 4)[:, :1].repeat(s, 1) + 0.05 * _value_noise(rng, s, 128)
    else:  # noise
        v = 0.65 + 0.35 * _fbm(rng, s, 4 * (1 + variant))
    rgb = np.clip(v[..., None] * tint[None, None, :], 0.0, 1.0)
    return np.ascontiguousarray(np.round(rgb * 255).astype(np.uint8))


def _resolve_image(tex: str, scene: Scene) -> Path | None:
    p = Path(tex)
    if p.suffix.lower() not in IMAGE_SUFFIXES:
        return None
    cands = [p]
    if not p.is_absolute():
        if scene.source:
            cands.append(Path(scene.source).parent / p)
        try:
            from ..assets import assets_dir
            cands.append(assets_dir() / p)
        except Exception:
            pass
    for c in cands:
        if c.is_file():
            return c
    raise ConfigError(scene.source or None, "materials.texture", f"texture image not found: {tex}")


@functools.lru_cache(maxsize=64)
def _image_texture(path: str, mtime: float, size: int) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as img:
        img = img.convert("RGB")
        if max(img.size) > size:
            scale = size / max(img.size)
            img = img.resize((max(1, round(img.width * scale)), max(1, round(img.height * scale))),
                             Image.Resampling.BILINEAR)
        return np.ascontiguousarray(np.asarray(img, np.uint8))


# -- compiled scene ---------------------------------------------------------------------------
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


_CACHE: "weakref.WeakKeyDictionary[Scene, dict]" = weakref.WeakKeyDictionary()


def scene_fingerprint(scene: Scene) -> str:
    """A content hash of everything that changes the compiled model (meshes, poses, layers, materials)."""
    h = hashlib.blake2b(digest_size=16)
    h.update(repr(scene.layers.to_json()).encode())
    for name in sorted(scene.materials):
        m = scene.materials[name]
        h.update(repr((name, m.color, m.texture, m.texture_scale)).encode())
    seen: set[int] = set()
    for name in sorted(scene.prefabs):
        pf = scene.prefabs[name]
        h.update(repr((name, pf.layer, pf.material, len(pf.parts))).encode())
        for p in pf.parts:
            h.update(repr((p.name, p.layer, p.material)).encode())
            h.update(np.ascontiguousarray(p.transform, np.float64).tobytes())
            if id(p.mesh) not in seen:
                seen.add(id(p.mesh))
                h.update(p.mesh.vertices.tobytes())
                h.update(p.mesh.faces.tobytes())
                if p.mesh.uv is not None:
                    h.update(p.mesh.uv.tobytes())
    if scene.instances:
        h.update(np.stack([i.pose for i in scene.instances]).tobytes())
        h.update(np.stack([i.scale for i in scene.instances]).tobytes())
        h.update(repr([(i.prefab, i.layer, i.material, sorted(i.part_layers.items()),
                        sorted(i.part_materials.items())) for i in scene.instances]).encode())
    return h.hexdigest()


def _box_uv(v: np.ndarray, f: np.ndarray, scale: float) -> np.ndarray:
    """(F*3, 2) per-corner texture coordinates: each face projected on the plane most facing it."""
    tri = v[f]  # (F, 3, 3)
    n = np.abs(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]))
    axis = np.argmax(n, axis=1)
    u_idx = np.where(axis == 0, 1, 0)
    v_idx = np.where(axis == 2, 1, 2)
    rows = np.arange(len(f))[:, None]
    uu = tri[rows, np.arange(3)[None, :], u_idx[:, None]]
    vv = tri[rows, np.arange(3)[None, :], v_idx[:, None]]
    return (np.stack([uu, vv], axis=-1).reshape(-1, 2) * scale).astype(np.float32)


def _mat2quat_batch(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations -> (N, 4) unit quaternions (w, x, y, z)."""
    N = len(R)
    q = np.empty((N, 4))
    tr = R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2]
    m0 = tr > 0
    s = np.sqrt(np.maximum(tr + 1.0, 1e-300)) * 2
    q[:, 0] = 0.25 * s
    q[:, 1] = (R[:, 2, 1] - R[:, 1, 2]) / s
    q[:, 2] = (R[:, 0, 2] - R[:, 2, 0]) / s
    q[:, 3] = (R[:, 1, 0] - R[:, 0, 1]) / s
    for i in np.flatnonzero(~m0):
        r = R[i]
        if r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
            s2 = math.sqrt(max(1.0 + r[0, 0] - r[1, 1] - r[2, 2], 1e-300)) * 2
            q[i] = [(r[2, 1] - r[1, 2]) / s2, 0.25 * s2, (r[0, 1] + r[1, 0]) / s2, (r[0, 2] + r[2, 0]) / s2]
        elif r[1, 1] > r[2, 2]:
            s2 = math.sqrt(max(1.0 + r[1, 1] - r[0, 0] - r[2, 2], 1e-300)) * 2
            q[i] = [(r[0, 2] - r[2, 0]) / s2, (r[0, 1] + r[1, 0]) / s2, 0.25 * s2, (r[1, 2] + r[2, 1]) / s2]
        else:
            s2 = math.sqrt(max(1.0 + r[2, 2] - r[0, 0] - r[1, 1], 1e-300)) * 2
            q[i] = [(r[1, 0] - r[0, 1]) / s2, (r[0, 2] + r[2, 0]) / s2, (r[1, 2] + r[2, 1]) / s2, 0.25 * s2]
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def compile_scene(scene: Scene, *, texture_size: int = 256) -> CompiledScene:
    """The scene's MuJoCo model and geom tables (cached per scene content and texture size)."""
    if not isinstance(texture_size, int) or not 4 <= texture_size <= 4096:
        raise ConfigError(None, "texture_size", f"expected an integer in 4..4096, got {texture_size!r}")
    fp = scene_fingerprint(scene)
    with _MODEL_LOCK:
        per_scene = _CACHE.get(scene)
        if per_scene is not None:
            hit = per_scene.get(texture_size)
            if hit is not None and hit.fingerprint == fp:
                return hit
        cs = _compile(scene, fp, texture_size)
        if per_scene is None:
            per_scene = {}
            _CACHE[scene] = per_scene
        per_scene[texture_size] = cs
        return cs


def _compile(scene: Scene, fingerprint: str, texture_size: int) -> CompiledScene:
    mujoco = _mujoco()
    t0 = time.perf_counter()
    spec = mujoco.MjSpec()
    spec.modelname = "simgen_" + "".join(c if c.isalnum() else "_" for c in scene.name)[:40]
    spec.compiler.usethread = True
    vis = spec.visual
    vis.quality.offsamples = 0       # no MSAA: label pixels must never blend two ids
    vis.quality.shadowsize = 2048
    vis.headlight.active = 1         # ambient only; the sun and sky lights are set per appearance
    vis.headlight.ambient = [0.3, 0.3, 0.3]
    vis.headlight.diffuse = [0.0, 0.0, 0.0]
    vis.headlight.specular = [0.0, 0.0, 0.0]
    vis.global_.offwidth = 640
    vis.global_.offheight = 480

    # sky (texture data replaced per appearance) -- first texture, so its id is 0
    sky = spec.add_texture()
    sky.name = "sky"
    sky.type = mujoco.mjtTexture.mjTEXTURE_SKYBOX
    sky.builtin = mujoco.mjtBuiltin.mjBUILTIN_GRADIENT
    sky.rgb1 = [0.26, 0.46, 0.80]
    sky.rgb2 = [0.72, 0.83, 0.95]
    sky.width = sky.height = 64

    # textures and materials
    mat_names = sorted(scene.materials)
    mat_index = {n: k for k, n in enumerate(mat_names)}
    tex_cache: dict[tuple[str, int], str] = {}

    def texture(name: str, variant: int) -> str:
        key = (name, variant)
        if key in tex_cache:
            return tex_cache[key]
        path = _resolve_image(name, scene)
        if path is not None:
            img = _image_texture(str(path.resolve()), path.stat().st_mtime, texture_size)
        else:
            img = procedural_texture(name, variant, texture_size)
        t = spec.add_texture()
        t.name = f"tex{len(tex_cache)}"
        t.type = mujoco.mjtTexture.mjTEXTURE_2D
        t.width, t.height = int(img.shape[1]), int(img.shape[0])
        t.nchannel = 3
        t.data = img.tobytes()
        tex_cache[key] = t.name
        return t.name

    model_mats: list[str] = []
    variants: dict[str, list[int]] = {}
    colors: list[np.ndarray] = []
    for name in mat_names:
        m = scene.materials[name]
        ids = []
        if m.texture:
            nvar = 1 if _resolve_image(m.texture, scene) is not None else N_TEXTURE_VARIANTS
        else:
            nvar = 1
        rgba = np.array(m.color, float)
        for var in range(nvar):
            mm = spec.add_material()
            mm.name = f"mat{len(model_mats)}"
            c = rgba.copy()
            if m.texture:
                tname = texture(m.texture, var)
                mm.textures[int(mujoco.mjtTextureRole.mjTEXROLE_RGB)] = tname
                img = (procedural_texture(m.texture, var, texture_size) if _resolve_image(m.texture, scene) is None
                       else None)
                mean = float(img.mean()) / 255.0 if img is not None else 1.0
                c[:3] = np.clip(c[:3] / max(mean, 0.5), 0.0, 1.0)  # keep the average colour
            c[3] = max(c[3], 0.02)  # MuJoCo skips fully transparent geoms; the LiDAR does not
            mm.rgba = c.tolist()
            mm.specular = 0.15
            mm.shininess = 0.2
            mm.reflectance = 0.0
            ids.append(len(model_mats))
            model_mats.append(mm.name)
            if var == 0:
                colors.append(c)
        variants[name] = ids

    # meshes and geoms
    mesh_names: dict[tuple, str] = {}
    g_layer, g_inst, g_mat, g_pos, g_R, g_mesh = [], [], [], [], [], []
    layer_id = {}
    n_faces = 0

    def add_mesh(md: MeshData, uv_scale: float | None) -> str | None:
        tri = md.vertices[md.faces]
        if 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum() < 1e-10:
            return None  # no area (MuJoCo refuses it; no camera or LiDAR ray can hit it either)
        me = spec.add_mesh()
        me.name = f"mesh{len(mesh_names)}"
        v = md.vertices
        if len(v) < 4:  # MuJoCo wants >= 4 vertices: pad with unreferenced ones next to the first
            v = np.vstack([v, v[0] + 1e-6 * np.eye(3)[: 4 - len(v)]])
        me.uservert = v.astype(np.float32).ravel()
        me.userface = md.faces.astype(np.int32).ravel()
        me.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
        if uv_scale is not None:
            if md.uv is not None:
                me.usertexcoord = md.uv.astype(np.float32).ravel()
                me.userfacetexcoord = md.faces.astype(np.int32).ravel()
            else:
                me.usertexcoord = _box_uv(md.vertices, md.faces, uv_scale).ravel()
                me.userfacetexcoord = np.arange(3 * md.n_faces, dtype=np.int32)
        return me.name

    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for iid, inst in enumerate(scene.instances, start=1):
        prefab = scene.prefabs[inst.prefab]
        rigid = is_rigid(inst.pose, tol=1e-6)
        for k, part in enumerate(prefab.parts):
            if part.mesh.n_faces == 0:
                continue
            lname = scene.part_layer(inst, part)
            if lname not in layer_id:
                layer_id[lname] = scene.layers.id_of(lname)
            mname = scene.part_material(inst, part)
            mat = scene.materials[mname]
            uv_scale = float(mat.texture_scale) if mat.texture else None
            if rigid:
                key = (inst.prefab, k, inst.scale.tobytes(), uv_scale)
                if key not in mesh_names:
                    T = np.diag([*inst.scale, 1.0]) @ part.transform
                    md = part.mesh.transformed(T)
                    mesh_names[key] = add_mesh(md, uv_scale)
                    n_faces += md.n_faces
                pos, R = inst.pose[:3, 3], inst.pose[:3, :3]
            else:
                key = ("__inst", iid, k, uv_scale)
                md = part.mesh.transformed(inst.world_from_part(part))
                mesh_names[key] = add_mesh(md, uv_scale)
                n_faces += md.n_faces
                pos, R = np.zeros(3), np.eye(3)
            if mesh_names[key] is None:
                continue
            g_mesh.append(mesh_names[key])
            g_pos.append(pos)
            g_R.append(R)
            g_layer.append(layer_id[lname])
            g_inst.append(iid)
            g_mat.append(mat_index[mname])
            wb = part.mesh.bounds() if rigid else None
            if wb is not None:
                c = (wb[0] + wb[1]) / 2 * inst.scale
                r = np.linalg.norm((wb[1] - wb[0]) / 2 * inst.scale)
                wc = inst.pose[:3, :3] @ c + inst.pose[:3, 3]
                lo = np.minimum(lo, wc - r)
                hi = np.maximum(hi, wc + r)
    if g_pos:
        quats = _mat2quat_batch(np.asarray(g_R))
        geom_type = mujoco.mjtGeom.mjGEOM_MESH
        wb = spec.worldbody
        for j in range(len(g_pos)):
            g = wb.add_geom()
            g.type = geom_type
            g.meshname = g_mesh[j]
            g.pos = g_pos[j]
            g.quat = quats[j]
            g.contype = 0
            g.conaffinity = 0
            g.material = model_mats[variants[mat_names[g_mat[j]]][0]]
    if not np.all(np.isfinite(lo)):
        lo, hi = np.full(3, -1.0), np.full(3, 1.0)
    center = (lo + hi) / 2
    extent = float(max(np.linalg.norm(hi - lo) / 2, 1.0))
    spec.stat.center = center.tolist()
    spec.stat.extent = extent
    # the sun and a soft sky fill light (directional; directions set per appearance)
    for name in ("sun", "fill"):
        li = spec.worldbody.add_light()
        li.name = name
        li.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
        li.dir = [0.0, 0.0, -1.0]
        li.pos = (center + [0, 0, extent]).tolist()
        li.castshadow = name == "sun"
    t1 = time.perf_counter()
    try:
        model = spec.compile()
    except Exception as e:
        raise SimgenError(f"MuJoCo could not compile scene '{scene.name}': {str(e).strip().splitlines()[0]}") from None
    t2 = time.perf_counter()
    return CompiledScene(
        model=model,
        geom_layer=np.asarray(g_layer, np.uint16),
        geom_instance=np.asarray(g_inst, np.uint32),
        geom_material=np.asarray(g_mat, np.int32),
        material_names=mat_names,
        material_colors=np.asarray(colors, np.float64).reshape(-1, 4),
        material_variants=variants,
        sky_texid=0,
        fingerprint=fingerprint,
        texture_size=texture_size,
        n_meshes=sum(v is not None for v in mesh_names.values()),
        n_faces=n_faces,
        build_s=t1 - t0,
        compile_s=t2 - t1,
        center=center,
        extent=extent,
    )


@functools.lru_cache(maxsize=32)
def _sky_data(zenith: tuple, horizon: tuple, size: int) -> bytes:
    """Skybox texture bytes from MuJoCo's own gradient builtin (compiled in a tiny model)."""
    mujoco = _mujoco()
    spec = mujoco.MjSpec()
    t = spec.add_texture()
    t.name = "sky"
    t.type = mujoco.mjtTexture.mjTEXTURE_SKYBOX
    t.builtin = mujoco.mjtBuiltin.mjBUILTIN_GRADIENT
    t.rgb1 = list(zenith)
    t.rgb2 = list(horizon)
    t.width = t.height = size
    m = spec.compile()
    return bytes(m.tex_data[: int(m.tex_width[0]) * int(m.tex_height[0]) * int(m.tex_nchannel[0])])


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
                np.array_equal(ints[:, 9], [x.segid for x in g[:n]]) and
                np.array_equal(raw[:n, 52:64].copy().view(np.float32).reshape(n, 3), np.array([x.pos for x in g[:n]]))):
            return None
        return raw
    except Exception:
        return None


# -- renderer ---------------------------------------------------------------------------------
_LIVE: "weakref.WeakSet[MujocoRenderer]" = weakref.WeakSet()
_POOLS: "weakref.WeakSet[RendererPool]" = weakref.WeakSet()
_ATEXIT_DONE = False


def _close_all() -> None:
    for pool in list(_POOLS):
        try:
            pool.close()
        except Exception:
            pass
    for r in list(_LIVE):
        try:
            r.close()
        except Exception:
            pass


class MujocoRenderer:
    """Renders RGB, semantic/instance segmentation and depth of a scene for one camera spec.

    ``appearance`` (default: :meth:`Appearance.default`) sets lighting, sky and colour/texture
    variation; it never changes labels or depth. ``shadows`` turns on the sun's shadow map (about
    2-3x the RGB cost on a CPU). ``skybox=False`` renders a black background instead of the sky
    gradient. ``texture_size`` is the procedural texture resolution. ``tiles`` renders that many
    poses side by side into one offscreen buffer and reads them back with one call (fewer GPU
    synchronisations; no gain on a CPU renderer). ``cull`` (default on; off with ``shadows``)
    hands MuJoCo only the geoms whose bounding sphere meets the view frustum of each pose, which
    roughly halves the time of a vertex-bound (CPU) renderer on a street scene; it never changes
    a pixel.
    """

    def __init__(self, scene: Scene, camera_spec: CameraSpec, appearance: Appearance | None = None, *,
                 shadows: bool = False, skybox: bool = True, texture_size: int = 256, tiles: int = 1,
                 cull: bool = True):
        self._con = None
        self._ctx = None
        if not isinstance(camera_spec, CameraSpec):
            raise ConfigError(None, "camera", f"expected a CameraSpec, got {type(camera_spec).__name__}")
        camera_spec.validate()
        if not isinstance(tiles, int) or not 1 <= tiles <= 64:
            raise ConfigError(None, "tiles", f"expected an integer in 1..64, got {tiles!r}")
        self.scene = scene
        self.spec = camera_spec
        self.shadows = bool(shadows)
        self.skybox = bool(skybox)
        self.compiled = compile_scene(scene, texture_size=texture_size)
        mujoco = _mujoco()
        self._mj = mujoco
        m = self.compiled.model
        W, H = camera_spec.width, camera_spec.height
        tx = min(tiles, max(1, 8192 // W))
        ty = max(1, min(math.ceil(tiles / tx), 8192 // H))
        self.tiles = min(tiles, tx * ty)
        self._tx = tx if self.tiles > 1 else 1
        self._ty = math.ceil(self.tiles / self._tx)
        bw, bh = W * self._tx, H * self._ty
        with _MODEL_LOCK:
            m.vis.global_.offwidth = max(int(m.vis.global_.offwidth), bw)
            m.vis.global_.offheight = max(int(m.vis.global_.offheight), bh)
            self._ctx = gl.create_context(bw, bh)
            try:
                self._con = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_100)
            except Exception as e:
                self._ctx.free()
                self._ctx = None
                raise SimgenError(f"cannot create a MuJoCo render context: {str(e).strip().splitlines()[0]}") from None
        global _ATEXIT_DONE
        if not _ATEXIT_DONE:  # after mujoco.egl registered its display teardown: runs before it
            atexit.register(_close_all)
            _ATEXIT_DONE = True
        _LIVE.add(self)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._con.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR  # 1 = near, 0 = far/background
        if self._con.currentBuffer != mujoco.mjtFramebuffer.mjFB_OFFSCREEN:
            self.close()
            raise SimgenError("the OpenGL context has no offscreen framebuffer support")
        self.gl_renderer = gl.renderer_string()
        self.backend = gl.gl_backend()

        # the scene's geoms, once: geometry is static, only the camera moves between frames
        self._data = mujoco.MjData(m)
        mujoco.mj_kinematics(m, self._data)
        self._scn = mujoco.MjvScene(m, maxgeom=max(m.ngeom + 16, 16))
        self._opt = mujoco.MjvOption()
        cam = mujoco.MjvCamera()
        mujoco.mjv_defaultFreeCamera(m, cam)
        mujoco.mjv_updateScene(m, self._data, self._opt, None, cam, mujoco.mjtCatBit.mjCAT_ALL, self._scn)
        scn = self._scn
        geoms = scn.geoms[: scn.ngeom]
        objid = np.array([g.objid for g in geoms], np.int64)
        objtype = np.array([g.objtype for g in geoms], np.int64)
        is_geom = objtype == int(mujoco.mjtObj.mjOBJ_GEOM)
        cs = self.compiled
        self._direct = cs.direct_codes
        if self._direct:
            code = (cs.geom_instance.astype(np.int64) & 0xFFFF) | (cs.geom_layer.astype(np.int64) << 16)
        else:
            if cs.ngeom + 1 >= (1 << 24):
                raise SimgenError(f"scene has {cs.ngeom} geoms; segmentation supports at most {(1 << 24) - 2}")
            code = np.arange(cs.ngeom, dtype=np.int64) + 1
            self._lut_layer = np.concatenate([[0], cs.geom_layer]).astype(np.uint16)
            self._lut_inst = np.concatenate([[0], cs.geom_instance]).astype(np.uint32)
        self._scn_geom = objid  # scene geom k draws model geom objid[k]
        for k, g in enumerate(geoms):
            g.segid = int(code[objid[k]] - 1) if is_geom[k] else -1
        self._geoms = geoms
        self._ngeom_all = int(scn.ngeom)
        # view culling: per frame only the geoms whose bounding sphere meets the view frustum are
        # handed to mjr_render (through a raw view of the scene's geom buffer; off if the layout
        # of mjvGeom is not the one checked here)
        # (off with shadows: geoms outside the view still cast shadows into it)
        self._raw = _geom_buffer_view(scn) if cull and not self.shadows else None
        self._master = None
        sg = np.maximum(objid, 0)
        self._cull_center = np.asarray(self._data.geom_xpos, np.float64)[sg]
        self._cull_radius = np.asarray(m.geom_rbound, np.float64)[sg]
        self._cull_always = ~is_geom | (self._cull_radius <= 0)
        self.last_drawn = self._ngeom_all
        flags = scn.flags
        F = mujoco.mjtRndFlag
        flags[F.mjRND_SHADOW] = self.shadows
        flags[F.mjRND_REFLECTION] = 0
        flags[F.mjRND_SKYBOX] = self.skybox
        flags[F.mjRND_FOG] = 0
        flags[F.mjRND_HAZE] = 0
        flags[F.mjRND_CULL_FACE] = 0
        flags[F.mjRND_POST_PROCESSING] = 0
        flags[F.mjRND_SEGMENT] = 0
        flags[F.mjRND_IDCOLOR] = 0
        self._F = F
        # frustum at the near plane from the intrinsics (OpenCV pixel convention)
        fx, fy, cx, cy = camera_spec.intrinsics
        n, f = float(camera_spec.near), float(camera_spec.far)
        left, right = n * (-0.5 - cx) / fx, n * (W - 0.5 - cx) / fx
        top, bottom = n * (cy + 0.5) / fy, -n * (H - 0.5 - cy) / fy
        self._frustum = ((left + right) / 2, (right - left) / 2, bottom, top, n)
        self._near, self._far = n, f
        self._far_rgb = f / _SKY_FAR_FACTOR * 1.001 if self.skybox else f
        self._rect = mujoco.MjrRect(0, 0, W, H)
        self._full = mujoco.MjrRect(0, 0, bw, bh)
        self._rgb_buf = np.empty((bh, bw, 3), np.uint8)
        self._seg_buf = np.empty((bh, bw, 3), np.uint8)
        self._depth_buf = np.empty((bh, bw), np.float32)
        self.appearance = None
        self.set_appearance(appearance if appearance is not None else Appearance.default())

    # -- appearance -------------------------------------------------------------------------
    def set_appearance(self, appearance: Appearance) -> None:
        """Apply lighting, sky, colour jitter and texture swaps (labels are unaffected)."""
        if not isinstance(appearance, Appearance):
            raise ConfigError(None, "appearance", f"expected an Appearance, got {type(appearance).__name__}")
        self._require_open()
        self._uncull()
        cs = self.compiled
        mujoco = self._mj
        m = cs.model
        app = appearance
        names = cs.material_names
        mat_factor = np.array([app.material_factor(nm) for nm in names]).reshape(-1, 3)
        inst_factor = app.instance_factors(len(self.scene.instances))
        variant_id = np.array([cs.material_variants[nm][app.texture_variant(nm, len(cs.material_variants[nm]))]
                               for nm in names], np.int64)
        if cs.ngeom:
            gm = cs.geom_material
            base = np.asarray(m.mat_rgba, np.float64)[variant_id[gm]]
            rgba = base.copy()
            rgba[:, :3] = np.clip(base[:, :3] * mat_factor[gm] * inst_factor[cs.geom_instance][:, None], 0, 1)
            rgba = rgba.astype(np.float32)
            matid = variant_id[gm]
            for k, g in enumerate(self._geoms):
                gid = self._scn_geom[k]
                g.rgba[:] = rgba[gid]
                g.matid = int(matid[gid])
        # lights: [headlight (ambient only), sun, fill]
        scn = self._scn
        sun = np.asarray(app.sun_dir, float)
        pos = cs.center - sun * 2 * cs.extent
        amb = np.asarray(app.ambient, np.float32)
        sky = 0.5 * (np.asarray(app.sky_zenith) + np.asarray(app.sky_horizon))
        first = 1 if m.vis.headlight.active else 0
        for i in range(scn.nlight):
            L = scn.lights[i]
            if i < first:
                L.ambient[:] = amb
                L.diffuse[:] = 0
                L.specular[:] = 0
                continue
            if i == first:
                L.dir[:] = sun
                L.pos[:] = pos
                L.diffuse[:] = np.asarray(app.sun_color) * app.sun_intensity
                L.specular[:] = np.asarray(app.sun_color) * app.sun_intensity * 0.3
                L.ambient[:] = 0
                L.castshadow = self.shadows
            else:  # fill: soft light from the sky, straight down
                L.dir[:] = (0.0, 0.0, -1.0)
                L.pos[:] = cs.center + [0, 0, 2 * cs.extent]
                L.diffuse[:] = np.clip(sky * 0.25 * (0.4 + app.sun_intensity), 0, 1)
                L.specular[:] = 0
                L.ambient[:] = 0
                L.castshadow = False
        # sky texture: MuJoCo's gradient with this appearance's colours, uploaded to this context
        if self.skybox:
            w = int(m.tex_width[cs.sky_texid])
            # MuJoCo's gradient runs from rgb1 (zenith) to rgb2 (nadir); the horizon gets their mean
            zen = np.asarray(app.sky_zenith)
            nadir = np.clip(2 * np.asarray(app.sky_horizon) - zen, 0, 1)
            data = _sky_data(tuple(zen.tolist()), tuple(nadir.tolist()), w)
            adr = int(m.tex_adr[cs.sky_texid])
            with _MODEL_LOCK:
                self._ctx.make_current()
                keep = np.array(m.tex_data[adr:adr + len(data)])
                m.tex_data[adr:adr + len(data)] = np.frombuffer(data, np.uint8)
                try:
                    mujoco.mjr_uploadTexture(m, self._con, cs.sky_texid)
                finally:
                    m.tex_data[adr:adr + len(data)] = keep
        self.appearance = app
        if self._raw is not None:
            self._master = self._raw[: self._ngeom_all].copy()

    # -- rendering --------------------------------------------------------------------------
    def _require_open(self) -> None:
        if self._con is None:
            raise SimgenError("this MujocoRenderer is closed")

    def _uncull(self) -> None:
        if self._raw is not None and self._master is not None and self._scn.ngeom != self._ngeom_all:
            self._raw[: self._ngeom_all] = self._master
            self._scn.ngeom = self._ngeom_all

    def _cull(self, T: np.ndarray) -> None:
        """Keep only the geoms whose bounding sphere intersects the view frustum of pose T."""
        if self._raw is None or self._master is None:
            return
        fx, fy, cx, cy = self.spec.intrinsics
        W, H = self.spec.width, self.spec.height
        d = self._cull_center - T[:3, 3]
        z = d @ T[:3, 0]            # along the optical axis
        xr = -(d @ T[:3, 1])         # image right
        yd = -(d @ T[:3, 2])         # image down
        r = self._cull_radius
        keep = (z > self._near - r) & (z < self._far_rgb + r)
        for a, coord, sign in (((-0.5 - cx) / fx, xr, -1.0), ((W - 0.5 - cx) / fx, xr, 1.0),
                               ((-0.5 - cy) / fy, yd, -1.0), ((H - 0.5 - cy) / fy, yd, 1.0)):
            # outside if sign * (coord - a z) / sqrt(1 + a^2) > r
            keep &= sign * (coord - a * z) <= r * math.sqrt(1.0 + a * a)
        keep |= self._cull_always
        idx = np.flatnonzero(keep)
        self._raw[: len(idx)] = self._master[idx]
        self._scn.ngeom = len(idx)
        self.last_drawn = len(idx)

    def _set_camera(self, T: np.ndarray, far: float) -> None:
        c0, cw, b, t, n = self._frustum
        for cam in (self._scn.camera[0], self._scn.camera[1]):
            cam.pos[:] = T[:3, 3]
            cam.forward[:] = T[:3, 0]
            cam.up[:] = T[:3, 2]
            cam.frustum_center = c0
            cam.frustum_width = cw
            cam.frustum_bottom = b
            cam.frustum_top = t
            cam.frustum_near = n
            cam.frustum_far = far
            cam.orthographic = 0

    def _pass(self, poses: np.ndarray, segment: bool, want_color: bool, want_depth: bool) -> None:
        mj = self._mj
        scn, con = self._scn, self._con
        scn.flags[self._F.mjRND_SEGMENT] = segment
        scn.flags[self._F.mjRND_IDCOLOR] = segment
        W, H = self.spec.width, self.spec.height
        rect = self._rect
        far = self._far if segment else self._far_rgb
        for j, T in enumerate(poses):
            rect.left = (j % self._tx) * W
            rect.bottom = (j // self._tx) * H
            self._cull(T)
            self._set_camera(T, far)
            mj.mjr_render(rect, scn, con)
        buf = self._seg_buf if segment else self._rgb_buf
        mj.mjr_readPixels(buf if want_color else None, self._depth_buf if want_depth else None, self._full, con)

    def _tile(self, a: np.ndarray, j: int) -> np.ndarray:
        """Tile j of a bottom-up buffer, flipped to top-down."""
        W, H = self.spec.width, self.spec.height
        x0, y0 = (j % self._tx) * W, (j // self._tx) * H
        return a[y0:y0 + H, x0:x0 + W][::-1]

    def render(self, poses, *, rgb: bool = True, segmentation: bool = True, depth: bool = True) -> Frames:
        """Render N poses (``(N, 4, 4)`` or one ``(4, 4)`` world_from_camera; x forward, y left,
        z up). Returns :class:`~sim.sensors.camera.Frames` with the requested outputs."""
        self._require_open()
        P = check_poses(poses)
        N = len(P)
        W, H = self.spec.width, self.spec.height
        out_rgb = np.empty((N, H, W, 3), np.uint8) if rgb else None
        out_sem = np.empty((N, H, W), np.uint16) if segmentation else None
        out_inst = np.empty((N, H, W), np.uint32) if segmentation else None
        out_depth = np.empty((N, H, W), np.float32) if depth else None
        self._ctx.make_current()
        n, f = self._near, self._far
        k = self.tiles
        for s in range(0, N, k):
            chunk = P[s:s + k]
            if rgb:
                self._pass(chunk, False, True, False)
                for j in range(len(chunk)):
                    np.copyto(out_rgb[s + j], self._tile(self._rgb_buf, j))
            if segmentation or depth:
                self._pass(chunk, True, segmentation, depth)
                for j in range(len(chunk)):
                    if segmentation:
                        self._decode(self._tile(self._seg_buf, j), out_sem[s + j], out_inst[s + j])
                    if depth:
                        b = self._tile(self._depth_buf, j)
                        d = out_depth[s + j]
                        # reversed Z: window depth 1 = near, 0 = far; z = n f / (b (f - n) + n)
                        np.multiply(b, np.float32(f - n), out=d)
                        d += np.float32(n)
                        np.divide(np.float32(n * f), d, out=d)
                        d[b <= 0] = 0.0
        return Frames(spec=self.spec, poses=P, rgb=out_rgb, depth=out_depth, semantic=out_sem,
                      instance=out_inst, layers=self.scene.layers, appearance=self.appearance,
                      seed=self.appearance.seed, scene_name=self.scene.name, scene_seed=self.scene.seed)

    def _decode(self, seg: np.ndarray, sem: np.ndarray, inst: np.ndarray) -> None:
        if self._direct:
            np.copyto(sem, seg[..., 2])
            np.left_shift(seg[..., 1], 8, out=inst, dtype=np.uint32)
            np.bitwise_or(inst, seg[..., 0], out=inst)
        else:
            code = seg[..., 0].astype(np.int64)
            code |= seg[..., 1].astype(np.int64) << 8
            code |= seg[..., 2].astype(np.int64) << 16
            np.take(self._lut_layer, code, out=sem)
            np.take(self._lut_inst, code, out=inst)

    # -- lifetime ---------------------------------------------------------------------------
    def close(self) -> None:
        """Free the GL context and MuJoCo render context (idempotent)."""
        con, ctx = self._con, self._ctx
        self._con = None
        self._ctx = None
        if con is not None:
            try:
                if ctx is not None:
                    with ctx.as_current():
                        con.free()
                else:
                    con.free()
            except Exception:
                pass
        if ctx is not None:
            try:
                ctx.free()
            except Exception:
                pass
        _LIVE.discard(self)

    def __enter__(self) -> "MujocoRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass


def render(scene: Scene, camera_spec: CameraSpec, poses, appearance: Appearance | None = None, **kw) -> Frames:
    """One-shot convenience: render ``poses`` with a temporary :class:`MujocoRenderer`."""
    with MujocoRenderer(scene, camera_spec, appearance, **kw) as r:
        return r.render(poses)


class RendererPool:
    """``workers`` renderers, each with its own GL context in its own thread, rendering
    contiguous chunks of one pose batch concurrently (MuJoCo releases the GIL while it renders,
    and numpy while it decodes). Pays off with a GPU and several CPU cores, where one renderer is
    bound by issuing GL calls and decoding; on a CPU-only machine llvmpipe already uses every
    core. Same interface and outputs as :class:`MujocoRenderer`."""

    def __init__(self, scene: Scene, camera_spec: CameraSpec, appearance: Appearance | None = None, *,
                 workers: int = 2, **kw):
        import queue

        if not isinstance(workers, int) or not 1 <= workers <= 64:
            raise ConfigError(None, "workers", f"expected an integer in 1..64, got {workers!r}")
        compile_scene(scene, texture_size=kw.get("texture_size", 256))  # once, before the threads
        self.spec = camera_spec
        self.scene = scene
        self._queues = [queue.Queue() for _ in range(workers)]
        self._threads = []
        self._errors: list[BaseException] = []
        ready = [queue.Queue() for _ in range(workers)]
        for k in range(workers):
            t = threading.Thread(target=self._work, args=(self._queues[k], ready[k], scene, camera_spec, appearance, kw),
                                 name=f"simgen-render-{k}", daemon=True)
            t.start()
            self._threads.append(t)
        errs = [e for e in (q.get() for q in ready) if e is not None]
        if errs:
            self.close()
            raise errs[0]
        _POOLS.add(self)

    @staticmethod
    def _work(q, ready, scene, spec, appearance, kw) -> None:
        try:
            r = MujocoRenderer(scene, spec, appearance, **kw)
        except BaseException as e:  # reported to the constructor
            ready.put(e)
            return
        ready.put(None)
        try:
            while True:
                job = q.get()
                if job is None:
                    break
                fn, args, reply = job
                try:
                    reply.put((True, getattr(r, fn)(*args[0], **args[1])))
                except BaseException as e:
                    reply.put((False, e))
        finally:
            r.close()

    def _call(self, jobs):
        import queue

        replies = []
        for q, (fn, a, k) in zip(self._queues, jobs):
            rq = queue.Queue()
            q.put((fn, (a, k), rq))
            replies.append(rq)
        out = []
        for rq in replies:
            ok, v = rq.get()
            if not ok:
                raise v
            out.append(v)
        return out

    def set_appearance(self, appearance: Appearance) -> None:
        self._call([("set_appearance", (appearance,), {})] * len(self._queues))

    def render(self, poses, **kw) -> Frames:
        P = check_poses(poses)
        n = len(self._queues)
        bounds = np.linspace(0, len(P), n + 1).round().astype(int)
        jobs = [("render", (P[a:b],), kw) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
        parts = self._call(jobs)
        cat = (lambda name: None if getattr(parts[0], name) is None
               else np.concatenate([getattr(p, name) for p in parts]))
        f0 = parts[0]
        return Frames(spec=f0.spec, poses=P, rgb=cat("rgb"), depth=cat("depth"), semantic=cat("semantic"),
                      instance=cat("instance"), layers=f0.layers, appearance=f0.appearance, seed=f0.seed,
                      scene_name=f0.scene_name, scene_seed=f0.scene_seed)

    def close(self) -> None:
        for q in self._queues:
            q.put(None)
        for t in self._threads:
            t.join(timeout=30)
        self._queues = []
        self._threads = []

    def __enter__(self) -> "RendererPool":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
