"""Building the MuJoCo model (MjSpec) of a scene: meshes, geoms, materials, textures, lights and
sky; cached per scene content and texture size."""
from __future__ import annotations

import functools
import hashlib
import math
import threading
import time
import weakref

import numpy as np

from ...errors import ConfigError, SimgenError
from ...scene import MeshData, Scene
from ._mj import _MODEL_LOCK, _mujoco
from .tables import CompiledScene
from .textures import N_TEXTURE_VARIANTS, _image_texture, _resolve_image, flush_texture_cache, procedural_texture

_CACHE: "weakref.WeakKeyDictionary[Scene, dict]" = weakref.WeakKeyDictionary()
_COMPILE_LOCK = threading.Lock()  # one compile at a time (the shared mesh / texture tables it fills)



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


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 3) ``np.cross(a, b)`` of (N, 3) float arrays, by the same products and differences
    (identical values) without its per-call overhead (called once per mesh)."""
    c = np.empty(a.shape, np.result_type(a, b))
    c[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    c[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    c[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return c


def _box_uv(v: np.ndarray, f: np.ndarray, scale: float, *, tri: np.ndarray | None = None,
            cross: np.ndarray | None = None) -> np.ndarray:
    """(F*3, 2) per-corner texture coordinates: each face projected on the plane most facing it.
    ``tri`` = ``v[f]`` and ``cross`` = its edge cross products, if already computed."""
    tri = v[f] if tri is None else tri  # (F, 3, 3)
    n = np.abs(_cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]) if cross is None else cross)
    axis = np.argmax(n, axis=1)[:, None]
    uv = np.empty((len(f), 3, 2))  # (u, v) = the face's corners' (y, z) / (x, z) / (x, y)
    np.copyto(uv[:, :, 0], tri[:, :, 1], where=axis == 0)
    np.copyto(uv[:, :, 0], tri[:, :, 0], where=axis != 0)
    np.copyto(uv[:, :, 1], tri[:, :, 1], where=axis == 2)
    np.copyto(uv[:, :, 1], tri[:, :, 2], where=axis != 2)
    uv *= scale
    return uv.reshape(-1, 2).astype(np.float32)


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


def _det3(R: np.ndarray) -> float:
    """``np.linalg.det`` of a 3x3 where its sign is not in doubt (cofactor expansion), else numpy's."""
    (a, b, c), (d, e, f), (g, h, i) = R.tolist()
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    if abs(det) > 1e-9 * max(abs(a), abs(b), abs(c), abs(d), abs(e), abs(f), abs(g), abs(h), abs(i)) ** 3:
        return det
    return float(np.linalg.det(R))


def _prepare_mesh(md: MeshData, uv_scale: float | None, T: np.ndarray | None = None) -> tuple:
    """(float32 vertices, int32 faces, texcoords, face texcoords, n_faces) as MuJoCo takes them
    (vertices None for a mesh without area) of ``md`` (transformed by ``T`` first, as
    :meth:`MeshData.transformed` does, if given)."""
    if T is not None:
        R = T[:3, :3]
        v = md.vertices @ R.T + T[:3, 3]
        f = md.faces[:, ::-1] if _det3(R) < 0 else md.faces  # a mirroring transform flips winding
    else:
        v, f = md.vertices, md.faces
    tri = v[f]
    cr = _cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    if 0.5 * np.sqrt(np.add.reduce(cr * cr, axis=1)).sum() < 1e-10:  # (np.linalg.norm's sum)
        return None, None, None, None, len(f)
    if len(v) < 4:  # MuJoCo wants >= 4 vertices: pad with unreferenced ones next to the first
        v = np.vstack([v, v[0] + 1e-6 * np.eye(3)[: 4 - len(v)]])
    tc = ftc = None
    if uv_scale is not None:
        if md.uv is not None:
            tc = md.uv.astype(np.float32).ravel()
            ftc = f.astype(np.int32).ravel()
        else:
            tc = _box_uv(v, f, uv_scale, tri=tri, cross=cr).ravel()
            ftc = np.arange(3 * len(f), dtype=np.int32)
    return v.astype(np.float32).ravel(), f.astype(np.int32).ravel(), tc, ftc, len(f)


# (id(mesh), transform bytes, uv scale) -> (weakref to the mesh, prepared arrays): derived
# (randomized) scenes share the prefab meshes of unchanged prefabs, so one iteration's arrays
# serve the next. Entries are checked against the live mesh object (ids can be reused).
_PREP: dict = {}
_PREP_MAX = 20000


def _prepared_mesh(mesh: MeshData, T: np.ndarray, uv_scale: float | None) -> tuple:
    key = (id(mesh), np.ascontiguousarray(T, np.float64).tobytes(), uv_scale)
    hit = _PREP.get(key)
    if hit is not None and hit[0]() is mesh:
        return hit[1]
    prep = _prepare_mesh(mesh, uv_scale, T)
    if len(_PREP) >= _PREP_MAX:
        _PREP.clear()
    _PREP[key] = (weakref.ref(mesh), prep)
    return prep


def _rigid_batch(poses: list, tol: float) -> np.ndarray:
    """:func:`sim.transforms.is_rigid` of many 4x4 poses at once (same tests, same tolerances)."""
    if not poses:
        return np.zeros(0, bool)
    P = np.asarray(poses, np.float64)
    R = P[:, :3, :3]
    eye = np.eye(3)
    ok = np.isfinite(P).all(axis=(1, 2))
    ok &= (np.abs(R @ R.transpose(0, 2, 1) - eye) <= tol + 1e-5 * eye).all(axis=(1, 2))
    ok &= np.abs(np.linalg.det(R) - 1) < tol
    last = np.array([0.0, 0.0, 0.0, 1.0])
    ok &= (np.abs(P[:, 3] - last) <= tol + 1e-5 * last).all(axis=1)
    return ok


def _check_texture_size(texture_size) -> None:
    if not isinstance(texture_size, int) or not 4 <= texture_size <= 4096:
        raise ConfigError(None, "texture_size", f"expected an integer in 4..4096, got {texture_size!r}")


def _compiled(scene: Scene, fp: str, texture_size: int) -> CompiledScene | None:
    """The in-memory compiled model of this scene content and texture size, if there is one."""
    with _MODEL_LOCK:
        hit = _CACHE.get(scene, {}).get(texture_size)
        return hit if hit is not None and hit.fingerprint == fp else None


def compile_scene(scene: Scene, *, texture_size: int = 256) -> CompiledScene:
    """The scene's MuJoCo model and geom tables (cached per scene content and texture size)."""
    _check_texture_size(texture_size)
    fp = scene_fingerprint(scene)
    with _MODEL_LOCK:
        hit = _compiled(scene, fp, texture_size)
        if hit is not None:
            return hit
        with _COMPILE_LOCK:
            cs = _cached_compile(scene, fp, texture_size)
        _CACHE.setdefault(scene, {})[texture_size] = cs
        return cs


def precompile_scene(scene: Scene, *, texture_size: int = 256) -> None:
    """:func:`compile_scene` for a later call (e.g. on a set-up thread: the next randomized
    scene's model while this one renders): the same compile, without holding the model lock
    (which frames being rendered meanwhile take) while it runs."""
    _check_texture_size(texture_size)
    fp = scene_fingerprint(scene)
    if _compiled(scene, fp, texture_size) is not None:
        return
    with _COMPILE_LOCK:
        cs = _cached_compile(scene, fp, texture_size)
    with _MODEL_LOCK:
        _CACHE.setdefault(scene, {})[texture_size] = cs


def _cached_compile(scene: Scene, fingerprint: str, texture_size: int) -> CompiledScene:
    """:func:`_compile` through the set-up cache (:mod:`sim.cache`): keyed by the scene's content
    fingerprint and the texture size, stale when this package's code, MuJoCo or an image texture
    file changes."""
    from ... import cache

    if scene.meta.get("one_off"):  # a randomized scene (sim.randomize): never seen again, not worth disk
        return _compile(scene, fingerprint, texture_size)
    key = {"fingerprint": fingerprint, "texture_size": int(texture_size)}
    hit = cache.load("mjmodel", scene.name, key)
    if isinstance(hit, CompiledScene) and hit.fingerprint == fingerprint:
        return hit
    cs = _compile(scene, fingerprint, texture_size)
    images = [_resolve_image(m.texture, scene) for m in scene.materials.values() if m.texture]
    cache.store("mjmodel", scene.name, key, cs,  # pickled now, hashed and written off this thread
                cache.module_files(("sim.backends.mujoco_render", "sim.backends.gl", "sim.transforms"))
                + cache.dist_files(("mujoco",)) + [p for p in images if p is not None], background=True)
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
                mean = (_procedural_mean(m.texture, var, texture_size) / 255.0
                        if _resolve_image(m.texture, scene) is None else 1.0)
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

    flush_texture_cache()  # the next process's compiles read the textures made here

    # meshes and geoms
    mesh_names: dict[tuple, str] = {}
    g_layer, g_inst, g_mat, g_pos, g_R, g_mesh = [], [], [], [], [], []
    layer_id = {}
    n_faces = 0

    reuse = bool(scene.meta.get("one_off"))  # derived scenes share most prefab meshes: reuse their arrays

    def add_mesh(mesh: MeshData, T: np.ndarray, uv_scale: float | None) -> tuple[str | None, int]:
        prep = _prepared_mesh(mesh, T, uv_scale) if reuse else _prepare_mesh(mesh, uv_scale, T)
        if prep[0] is None:
            return None, prep[4]  # no area (MuJoCo refuses it; no camera or LiDAR ray can hit it either)
        me = spec.add_mesh()
        me.name = f"mesh{len(mesh_names)}"
        # (lists: the bindings convert Python numbers about twice as fast as numpy scalars; same values)
        me.uservert = prep[0].tolist()
        me.userface = prep[1].tolist()
        me.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
        if uv_scale is not None:
            me.usertexcoord = prep[2].tolist()
            me.userfacetexcoord = prep[3].tolist()
        return me.name, prep[4]

    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    sphere_of: dict = {}  # (id(mesh), scale bytes) -> (centre, radius); the meshes live through this call
    rigid_all = _rigid_batch([inst.pose for inst in scene.instances], tol=1e-6)
    for iid, inst in enumerate(scene.instances, start=1):
        prefab = scene.prefabs[inst.prefab]
        rigid = bool(rigid_all[iid - 1])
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
                    mesh_names[key], nf = add_mesh(part.mesh, T, uv_scale)
                    n_faces += nf
                pos, R = inst.pose[:3, 3], inst.pose[:3, :3]
            else:
                key = ("__inst", iid, k, uv_scale)
                mesh_names[key], nf = add_mesh(part.mesh, inst.world_from_part(part), uv_scale)
                n_faces += nf
                pos, R = np.zeros(3), np.eye(3)
            if mesh_names[key] is None:
                continue
            g_mesh.append(mesh_names[key])
            g_pos.append(pos)
            g_R.append(R)
            g_layer.append(layer_id[lname])
            g_inst.append(iid)
            g_mat.append(mat_index[mname])
            if rigid:  # bounding sphere per (mesh, scale): instances share prefab meshes
                bk = (id(part.mesh), inst.scale.tobytes())
                cr = sphere_of.get(bk)
                if cr is None:
                    pv = part.mesh.vertices  # (MeshData.bounds without its stack)
                    b0, b1 = (pv.min(0), pv.max(0)) if len(pv) else (np.zeros(3), np.zeros(3))
                    cr = sphere_of[bk] = ((b0 + b1) / 2 * inst.scale,
                                          np.linalg.norm((b1 - b0) / 2 * inst.scale))
                c, r = cr
                wc = inst.pose[:3, :3] @ c + inst.pose[:3, 3]
                lo = np.minimum(lo, wc - r)
                hi = np.maximum(hi, wc + r)
    if g_pos:
        quats = _mat2quat_batch(np.asarray(g_R))
        geom_type = mujoco.mjtGeom.mjGEOM_MESH
        wb = spec.worldbody
        pos_l, quat_l = np.asarray(g_pos, np.float64).tolist(), quats.tolist()
        for j in range(len(g_pos)):
            g = wb.add_geom()
            g.type = geom_type
            g.meshname = g_mesh[j]
            g.pos = pos_l[j]
            g.quat = quat_l[j]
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


_MEANS: dict = {}  # (name, variant, size) -> (the texture array, its mean)


def _procedural_mean(name: str, variant: int, size: int) -> float:
    """Mean byte value of a procedural texture, kept while ``procedural_texture`` serves the same
    array (a randomized scene's compile asks for ~150 of them)."""
    img = procedural_texture(name, variant, size)
    key = (name, variant, size)
    hit = _MEANS.get(key)
    if hit is not None and hit[0] is img:
        return hit[1]
    if len(_MEANS) > 4096:
        _MEANS.clear()
    mean = float(img.mean())
    _MEANS[key] = (img, mean)
    return mean


@functools.lru_cache(maxsize=4)
def _sky_weights(size: int) -> tuple[np.ndarray, np.ndarray]:
    """(alpha, 1 - alpha), each (3, size, size, 1) float64: the weight of the zenith colour in
    every pixel of MuJoCo's skybox gradient builtin on a side face (right, left, front and back
    are the same), the up face and the down face, with the builtin's own arithmetic
    (``BuiltinCube`` and ``interp`` of MuJoCo's user_texture.cc: normalized pixel coordinates,
    the elevation through ``asin`` / ``acos``, a sigmoid clamped to [0, 1]; Python's ``math`` is
    the C library's). ``tests/test_render.py`` checks the bytes against MuJoCo's own compile of
    the builtin."""
    corr = 1.0 / math.sqrt(2)

    def alpha(pos: float) -> float:
        al = 0.5 * (1 + pos / math.sqrt(1 + pos * pos) / corr)
        return 0.0 if al < 0 else (1.0 if al > 1 else al)

    side, up, down = (np.empty((size, size)) for _ in range(3))
    for r in range(size):
        for c in range(size):
            x = 2 * c / float(size - 1) - 1
            y = 1 - 2 * r / float(size - 1)
            elside = math.asin(y / math.sqrt(1 + x * x + y * y)) / (0.5 * math.pi)
            elup = 1 - math.acos(1.0 / math.sqrt(1 + x * x + y * y)) / (0.5 * math.pi)
            side[r, c], up[r, c], down[r, c] = alpha(elside), alpha(elup), alpha(-elup)
    a = np.stack([side, up, down])[..., None]
    return a, 1 - a


@functools.lru_cache(maxsize=32)
def _sky_data(zenith: tuple, horizon: tuple, size: int) -> bytes:
    """Skybox texture bytes of MuJoCo's gradient builtin from ``zenith`` (its rgb1) to
    ``horizon`` (its rgb2), each channel ``(mjtByte)(255 * (alpha * rgb1 + (1 - alpha) * rgb2))``
    (a truncating cast), without compiling a model for it (a new sky every frame)."""
    a, b = _sky_weights(int(size))
    v = a * np.asarray(zenith, np.float64)
    v += b * np.asarray(horizon, np.float64)
    v *= 255
    return v.astype(np.uint8)[[0, 0, 1, 2, 0, 0]].tobytes()  # faces right, left, up, down, front, back
