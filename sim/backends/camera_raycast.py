"""The ray-traced camera: segmentation, instance and depth by casting one ray through every
pixel centre on the LiDAR's own ray caster (same BVH, same per-face layer/instance tables), RGB
from MuJoCo alone (one lit pass; no second render for labels).

Rays. Pixel ``(u, v)`` (OpenCV centres, :mod:`sim.sensors.camera`) looks along the camera-frame
direction ``(1, -(u - cx) / fx, -(v - cy) / fy)`` (x forward), which is exactly where MuJoCo's
frustum (built from the same intrinsics) puts that pixel's centre, so RGB and labels align. The
direction is normalised once per spec (float64, stored float32: ``dir``); per pose the ray is
traced exactly as a LiDAR beam: origin ``transform_point(T, 0)``, direction
``normalize(transform_vector(T, dir))``, the backend's closest-hit query. A camera pixel and a
LiDAR beam with the same origin and direction therefore hit the same face at the same ``t``
(bit for bit), and read the same layer/instance from the same tables.

Depth. ``z = t * dir.x``: metres along the optical axis (the x coordinate of the hit in the
camera frame), like MuJoCo's depth product. As in the OpenGL frustum, a hit with ``z < near`` is
clipped (the ray is traced on from the near plane and shows what lies behind), and nothing with
``z > far`` is seen (depth 0, layer 0, instance 0: sky/background).

Backends. Warp (CUDA or CPU): one fused kernel per cast (ray, trace, labels, depth), on CUDA a
single launch over all pixels of all poses, launched before MuJoCo renders RGB so the two
overlap. Embree (CPU): per chunk of pixel rows a Warp ray kernel, Embree's trace (8-pixel
packets of one row, :mod:`sim.backends._embree_packets`, as the LiDAR's) and a Warp finish kernel, chunks spread over the caster's threads (as its LiDAR cast does). Any other
:class:`~sim.backends.RaycasterBase` goes through its ``trace``.
"""
from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Callable

import numpy as np

import warp as wp

from ..errors import ConfigError
from ..scene import Scene
from ..sensors.camera import Appearance, CameraSpec, Frames, check_poses
from . import _post
from ._common import RaycasterBase

wp.set_module_options({"enable_backward": False})

LABEL_MODES = ("render", "raycast")


@wp.struct
class CameraOut:
    """Flat (N * H * W) outputs, index ``pose * H * W + row * W + col``."""

    depth: wp.array(dtype=wp.float32)
    layer: wp.array(dtype=wp.uint16)
    instance: wp.array(dtype=wp.uint32)


@wp.func
def write_pixel(i: int, t: float, face: int, cos_x: float, far: float,
                layer_tab: wp.array(dtype=wp.uint16), inst_tab: wp.array(dtype=wp.uint32), out: CameraOut):
    """Pixel ``i`` from its closest hit ``(t, face)`` (t along the unit ray, < 0 = none)."""
    z = t * cos_x
    if face < 0 or t < 0.0 or z > far:
        out.depth[i] = 0.0
        out.layer[i] = wp.uint16(0)
        out.instance[i] = wp.uint32(0)
    else:
        out.depth[i] = z
        out.layer[i] = layer_tab[face]
        out.instance[i] = inst_tab[face]


@wp.kernel
def camera_cast_kernel(
    mesh: wp.uint64,
    start: int,
    n_pix: int,
    max_t: float,
    near: float,
    far: float,
    poses: wp.array(dtype=wp.mat44),
    dirs: wp.array(dtype=wp.vec3),
    faces: _post.FaceData,
    out: CameraOut,
):
    """Warp backend, fused: flat pixel ``i = start + tid`` = pixel ``r`` of pose ``p``; the ray
    exactly as :data:`sim.backends.warp_raycast.scan_kernel` makes a beam's."""
    i = start + wp.tid()
    p = i // n_pix
    r = i - p * n_pix
    T = poses[p]
    dc = dirs[r]
    o = wp.transform_point(T, wp.vec3(0.0, 0.0, 0.0))
    d = wp.normalize(wp.transform_vector(T, dc))
    t = float(-1.0)
    face = int(-1)
    q = wp.mesh_query_ray(mesh, o, d, max_t)
    if q.result:
        t = q.t
        face = q.face
        if t * dc[0] < near:  # in front of the near plane: clipped, trace on from the plane
            t0 = near / dc[0]
            t = float(-1.0)
            face = int(-1)
            q2 = wp.mesh_query_ray(mesh, o + d * t0, d, max_t - t0)
            if q2.result:
                t = t0 + q2.t
                face = q2.face
    write_pixel(i, t, face, dc[0], far, faces.layer, faces.instance, out)


@wp.kernel
def camera_rays_kernel(
    p: int,
    r0: int,
    poses: wp.array(dtype=wp.mat44),
    dirs: wp.array(dtype=wp.vec3),
    out_o: wp.array(dtype=wp.vec3),
    out_d: wp.array(dtype=wp.vec3),
):
    """World origin / unit direction of pixel ``r0 + tid`` of pose ``p`` (the expressions of
    :data:`sim.backends._post.world_rays_kernel`), written at ``tid``."""
    k = wp.tid()
    T = poses[p]
    out_o[k] = wp.transform_point(T, wp.vec3(0.0, 0.0, 0.0))
    out_d[k] = wp.normalize(wp.transform_vector(T, dirs[r0 + k]))


@wp.kernel
def camera_finish_kernel(
    i0: int,
    r0: int,
    near: float,
    far: float,
    dirs: wp.array(dtype=wp.vec3),
    hit_t: wp.array(dtype=wp.float32),
    hit_face: wp.array(dtype=wp.int32),
    faces: _post.FaceData,
    clipped: wp.array(dtype=wp.uint8),
    out: CameraOut,
):
    """Labels/depth of pixels ``r0 + tid`` (outputs at ``i0 + tid``) from hits found elsewhere;
    ``clipped[tid] = 1`` where the hit lies in front of the near plane (traced again later)."""
    k = wp.tid()
    cos_x = dirs[r0 + k][0]
    t = hit_t[k]
    face = hit_face[k]
    clipped[k] = wp.uint8(0)
    if face >= 0 and t >= 0.0 and t * cos_x < near:
        clipped[k] = wp.uint8(1)
    write_pixel(i0 + k, t, face, cos_x, far, faces.layer, faces.instance, out)


# -- host side ---------------------------------------------------------------------------------
_dirs_cache: dict = {}
_dirs_lock = threading.Lock()


def pixel_directions(spec: CameraSpec) -> np.ndarray:
    """(H * W, 3) float32 unit camera-frame directions through the pixel centres (x forward,
    row-major), normalised in float64: what the kernels trace."""
    d = spec.ray_directions().reshape(-1, 3)
    return np.ascontiguousarray(d / np.linalg.norm(d, axis=1, keepdims=True), np.float32)


def _dirs_array(spec: CameraSpec, device) -> wp.array:
    key = (spec.width, spec.height, spec.intrinsics, str(device))
    with _dirs_lock:
        a = _dirs_cache.get(key)
        if a is None:
            a = wp.array(pixel_directions(spec), dtype=wp.vec3, device=device)
            if len(_dirs_cache) > 16:
                _dirs_cache.clear()
            _dirs_cache[key] = a
    return a


def _max_t(spec: CameraSpec, dirs: np.ndarray) -> float:
    """Longest ray worth tracing (m): ``far`` z-depth at the most oblique pixel (plus 1 ulp-ish)."""
    return float(spec.far / float(dirs[:, 0].min()) * (1 + 1e-6))


class _Clipped:
    """Per-pixel "hit before the near plane" flags (n,) uint8 with a zero-copy Warp view."""

    def __init__(self, n: int):
        self.n = n
        self.flags = np.empty(n, np.uint8)
        self.wflags = wp.array(self.flags, dtype=wp.uint8, device="cpu", copy=False)


class CameraCaster:
    """Casts a camera spec's pixel rays on a LiDAR ray caster: ``cast(poses)`` ->
    ``(depth, layer, instance)``, each (N, H, W) (float32 m z-depth, uint16, uint32; 0 = none).

    caster: a :class:`~sim.backends.RaycasterBase` (share the LiDAR's to share its BVH).
    """

    def __init__(self, caster: RaycasterBase, spec: CameraSpec):
        if not isinstance(spec, CameraSpec):
            raise ConfigError(None, "camera", f"expected a CameraSpec, got {type(spec).__name__}")
        spec.validate()
        _post.init_warp()
        self.caster = caster
        self.spec = spec
        self.n_pix = spec.width * spec.height
        self.kind = caster.backend if caster.backend in ("warp", "embree") else "generic"
        self.device = caster.device if self.kind == "warp" else wp.get_device("cpu")
        self.is_cuda = self.kind == "warp" and caster.is_cuda
        self._dirs_np = pixel_directions(spec)
        self._dirs = _dirs_array(spec, self.device)
        self._max_t = _max_t(spec, self._dirs_np)
        self._faces = _post.face_data(caster.face_normal_refl, caster.face_layer, caster.face_instance, self.device)
        self._clipped: _Clipped | None = None

    # -- casting -------------------------------------------------------------------------------
    def cast(self, poses) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Depth, layer and instance images of N world_from_camera poses ((N, 4, 4) or (4, 4))."""
        return self.start(poses)()

    def start(self, poses) -> Callable[[], tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Begin a cast; the returned function finishes it and gives the images. On CUDA the
        kernel runs asynchronously meanwhile (the caller may render RGB); on the CPU the work
        happens inside the returned function."""
        P = check_poses(poses)
        N, H, W = len(P), self.spec.height, self.spec.width
        total = N * self.n_pix
        if self.is_cuda:
            out, arrs = self._device_out(total)
            launched = [self._launch_warp(P, total, out)]  # its poses array stays alive until the copy

            def finish_cuda():
                res = tuple(a.numpy().reshape(N, H, W) for a in arrs)  # waits for the kernel
                launched.clear()
                return res

            return finish_cuda

        def finish():
            depth = np.empty((N, H, W), np.float32)
            layer = np.empty((N, H, W), np.uint16)
            inst = np.empty((N, H, W), np.uint32)
            out = CameraOut()
            out.depth = wp.array(depth.reshape(-1), dtype=wp.float32, device="cpu", copy=False)
            out.layer = wp.array(layer.reshape(-1), dtype=wp.uint16, device="cpu", copy=False)
            out.instance = wp.array(inst.reshape(-1), dtype=wp.uint32, device="cpu", copy=False)
            if self.caster.n_faces == 0 or total == 0:
                depth.fill(0)
                layer.fill(0)
                inst.fill(0)
            elif self.kind == "warp":
                self._launch_warp(P, total, out)
            elif self.kind == "embree":
                self._cast_embree(P, out, depth, layer, inst)
            else:
                self._cast_generic(P, depth, layer, inst)
            return depth, layer, inst

        return finish

    def _device_out(self, total: int):
        arrs = (wp.empty(total, dtype=wp.float32, device=self.device),
                wp.empty(total, dtype=wp.uint16, device=self.device),
                wp.empty(total, dtype=wp.uint32, device=self.device))
        out = CameraOut()
        out.depth, out.layer, out.instance = arrs
        if self.caster.n_faces == 0:
            for a in arrs:
                a.zero_()
        return out, arrs

    def _launch_warp(self, P: np.ndarray, total: int, out: CameraOut):
        """Launch the fused kernel (CPU: chunks on the caster's threads; CUDA: one asynchronous
        launch); returns the device poses array, which must outlive the launch."""
        rc = self.caster
        if rc.mesh is None:
            return None
        Pw = _post.poses_array(P, self.device)
        near, far = float(self.spec.near), float(self.spec.far)
        rc._launch(camera_cast_kernel, total, lambda s: [rc.mesh.id, s, self.n_pix, self._max_t, near, far, Pw,
                                                          self._dirs, self._faces, out])
        return Pw

    def _cast_embree(self, P: np.ndarray, out: CameraOut, depth, layer, inst) -> None:
        """Embree path: per chunk (a band of pixel rows of one pose) rays, trace, finish on the
        caster's thread pool, under its lock (the BVH is current while we trace)."""
        rc = self.caster
        n_pix = self.n_pix
        total = len(P) * n_pix
        if self._clipped is None or self._clipped.n < total:
            self._clipped = _Clipped(total)
        clipped = self._clipped
        cpu = wp.get_device("cpu")
        Pw = _post.poses_array(P, cpu)
        near, far = float(self.spec.near), float(self.spec.far)
        W = self.spec.width
        rows = max(1, int(rc.chunk_rays) // W)
        parts = [(p, r0, min(n_pix, r0 + rows * W) - r0) for p in range(len(P)) for r0 in range(0, n_pix, rows * W)]

        def work(part):
            p, r0, n = part
            s = p * n_pix + r0
            wp.launch(camera_rays_kernel, dim=n, device=cpu, inputs=[p, r0, Pw, self._dirs, buf.wo[s:s + n], buf.wd[s:s + n]])
            rc._trace_into(buf, s, n, self._max_t, W, packets)  # whole rows: 8-pixel packets of one row
            wp.launch(camera_finish_kernel, dim=n, device=cpu,
                      inputs=[s, r0, near, far, self._dirs, buf.wt[s:s + n], buf.wf[s:s + n], self._faces,
                              clipped.wflags[s:s + n], out])

        with rc._lock:
            rc._build()
            packets = rc._packet_tracer()
            buf = rc._buffer(total)  # the caster's own reusable ray/hit buffer, ours while we hold its lock
            pool = rc._thread_pool() if total >= rc.min_parallel_rays else None
            if pool is None:
                for part in parts:
                    work(part)
            else:
                list(pool.map(work, parts))
            idx = np.flatnonzero(clipped.flags[:total])
            if idx.size:  # hits in front of the near plane: trace on from the plane
                self._retrace_clipped(idx, buf.o[idx], buf.d[idx], rc._trace_built, depth, layer, inst)

    def _retrace_clipped(self, idx, o, d, trace, depth, layer, inst) -> None:
        cos_x = self._dirs_np[idx % self.n_pix, 0]
        t0 = (np.float32(self.spec.near) / cos_x).astype(np.float32)
        t2, f2 = trace(np.ascontiguousarray(o + d * t0[:, None], np.float32), np.ascontiguousarray(d),
                       self._max_t - float(t0.min()))
        t = np.where(f2 >= 0, t0 + t2, np.float32(-1.0)).astype(np.float32)
        self._write(idx, t, f2, cos_x, depth, layer, inst)

    def _write(self, idx, t, face, cos_x, depth, layer, inst) -> None:
        z = (t * cos_x).astype(np.float32)
        ok = (face >= 0) & (t >= 0) & (z <= np.float32(self.spec.far))
        f = np.where(ok, face, 0)
        depth.reshape(-1)[idx] = np.where(ok, z, np.float32(0))
        layer.reshape(-1)[idx] = np.where(ok, self.caster.face_layer[f], 0)
        inst.reshape(-1)[idx] = np.where(ok, self.caster.face_instance[f], 0)

    def _cast_generic(self, P: np.ndarray, depth, layer, inst) -> None:
        """Any caster: world rays in numpy (float32, the kernels' expressions), its ``trace``."""
        rc = self.caster
        d_cam = self._dirs_np
        for p, T in enumerate(P.astype(np.float32)):
            o = np.broadcast_to(T[:3, 3], d_cam.shape).astype(np.float32)
            d = d_cam @ T[:3, :3].T
            d = np.ascontiguousarray(d / np.linalg.norm(d, axis=1, keepdims=True), np.float32)
            t, face = rc.trace(o, d, self._max_t)
            idx = np.arange(p * self.n_pix, (p + 1) * self.n_pix)
            cos_x = d_cam[:, 0]
            self._write(idx, t, face, cos_x, depth, layer, inst)
            clip = np.flatnonzero((face >= 0) & (t * cos_x < np.float32(self.spec.near)))
            if clip.size:
                self._retrace_clipped(idx[clip], o[clip], d[clip], rc.trace, depth, layer, inst)


class RaycastCamera:
    """A camera whose labels and depth are ray cast (:class:`CameraCaster`) and whose RGB is
    MuJoCo's lit pass: the interface of :class:`~sim.backends.mujoco_render.MujocoRenderer`
    (``render``, ``set_appearance``, ``close``, context manager), the same :class:`Frames`.

    caster: the ray caster to share (the LiDAR's); default the scene's cached one for
    ``backend``/``device`` (:func:`sim.backends.cached_raycaster`). ``overlap`` (CPU): cast in a
    worker thread while MuJoCo renders RGB. Other keywords go to the MuJoCo renderer, which is
    made on the first frame that asks for RGB.
    """

    labels = "raycast"

    def __init__(self, scene: Scene, camera_spec: CameraSpec, appearance: Appearance | None = None, *,
                 caster: RaycasterBase | None = None, backend: str = "auto", device=None,
                 overlap: bool = True, **render_kw):
        if caster is None:
            from . import cached_raycaster

            caster = cached_raycaster(scene, backend, device)
        self.scene = scene
        self.spec = camera_spec
        self.cameracaster = CameraCaster(caster, camera_spec)
        self.caster = caster
        self.overlap = bool(overlap)
        self._render_kw = render_kw
        self._rgb = None
        self._exec: ThreadPoolExecutor | None = None
        self.appearance = None
        self.set_appearance(appearance if appearance is not None else Appearance.default())

    def set_appearance(self, appearance: Appearance) -> None:
        """Lighting, sky and colours of the RGB pass (labels and depth never depend on it)."""
        if not isinstance(appearance, Appearance):
            raise ConfigError(None, "appearance", f"expected an Appearance, got {type(appearance).__name__}")
        if self._rgb is not None:
            self._rgb.set_appearance(appearance)
        self.appearance = appearance

    def _renderer(self):
        if self._rgb is None:
            from .mujoco_render import MujocoRenderer

            self._rgb = MujocoRenderer(self.scene, self.spec, self.appearance, **self._render_kw)
        return self._rgb

    def render(self, poses, *, rgb: bool = True, segmentation: bool = True, depth: bool = True) -> Frames:
        """N poses (``(N, 4, 4)`` or ``(4, 4)`` world_from_camera) -> :class:`Frames`; one MuJoCo
        pass (RGB) and one ray cast (labels + depth) per frame."""
        P = check_poses(poses)
        cast = segmentation or depth
        finish = None
        if cast:
            if self.cameracaster.is_cuda or not (rgb and self.overlap):
                finish = self.cameracaster.start(P)  # CUDA: already running on the device
            else:
                if self._exec is None:
                    self._exec = ThreadPoolExecutor(1, thread_name_prefix="simgen-camcast")
                fut = self._exec.submit(self.cameracaster.cast, P)
                finish = fut.result
        try:
            colour = self._renderer().render(P, rgb=True, segmentation=False, depth=False).rgb if rgb else None
        finally:
            res = finish() if finish is not None else None
        d, lay, ins = res if res is not None else (None, None, None)
        return Frames(spec=self.spec, poses=P, rgb=colour, depth=d if depth else None,
                      semantic=lay if segmentation else None, instance=ins if segmentation else None,
                      layers=self.scene.layers, appearance=self.appearance, seed=self.appearance.seed,
                      scene_name=self.scene.name, scene_seed=self.scene.seed)

    def close(self) -> None:
        """Free the MuJoCo renderer and the worker thread (idempotent); the caster is shared."""
        if self._rgb is not None:
            self._rgb.close()
            self._rgb = None
        if self._exec is not None:
            self._exec.shutdown(wait=True)
            self._exec = None

    def __enter__(self) -> "RaycastCamera":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
