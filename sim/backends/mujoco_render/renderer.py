"""The MuJoCo camera renderer (RGB, segmentation, depth) and a thread pool of renderers
(see :mod:`sim.backends.mujoco_render` for the conventions)."""
from __future__ import annotations

import atexit
import math
import threading
import weakref

import numpy as np

from ...errors import ConfigError, SimgenError
from ...scene import Scene
from ...sensors.camera import Appearance, CameraSpec, Frames, check_poses
from .. import gl
from ._mj import _MODEL_LOCK, _mujoco
from .mjcf import _sky_data, compile_scene
from .tables import _geom_buffer_view

_SKY_FAR_FACTOR = 0.7  # MuJoCo draws the skybox at 0.7 x frustum far
_MATID, _RGBA = 20, 100  # byte offsets of mjvGeom.matid and .rgba (checked by _geom_buffer_view)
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
    gl.free_idle_contexts()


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
            self._ctx = gl.acquire_context(bw, bh)
            self._ctx_size = (bw, bh)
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
        mat_factor = app.material_factors(names)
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
            if self._raw is not None:  # straight into the scene's geom buffer (same bytes as the loop)
                n = self._ngeom_all
                gid = self._scn_geom[:n]
                self._raw[:n, _RGBA:_RGBA + 16] = np.ascontiguousarray(rgba[gid]).view(np.uint8).reshape(n, 16)
                self._raw[:n, _MATID:_MATID + 4] = matid[gid].astype(np.int32).view(np.uint8).reshape(n, 4)
            else:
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
        freed = con is None
        if con is not None:
            try:
                if ctx is not None:
                    with ctx.as_current():
                        con.free()
                else:
                    con.free()
                freed = True
            except Exception:
                pass
        if ctx is not None:
            try:
                if freed:  # an empty context: the next renderer of this size reuses it
                    gl.release_context(ctx, *self._ctx_size)
                else:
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
