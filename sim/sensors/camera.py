"""Pinhole cameras: spec, presets, rendered frame batches and seeded appearance (numpy only).

Camera frame (simgen body convention, like every other sensor): **x forward along the optical
axis, y left, z up**. A camera pose is ``world_from_camera`` (4x4, rigid). The image's rows run
top to bottom (row 0 = top), its columns left to right, so image "right" is the camera's -y and
image "down" its -z. The renderer converts this to MuJoCo's/OpenGL's camera frame (looking along
-z, y up) internally; users never see that frame.

Intrinsics (``K``) use the OpenCV pixel convention: pixel centres sit at integer coordinates,
(0, 0) is the *centre* of the top-left pixel, the image spans ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``.
A point ``(x, y, z)`` in the camera frame (x forward) projects to::

    u = cx + fx * (-y / x)      # column
    v = cy + fy * (-z / x)      # row

A spec given by ``fovy_deg`` (MuJoCo's ``fovy``: the *vertical full* angle between the top edge of
the top row and the bottom edge of the bottom row) has square pixels and a centred principal
point: ``fy = fx = (H / 2) / tan(fovy / 2)``, ``cx = W / 2 - 0.5``, ``cy = H / 2 - 0.5`` -- exactly
MuJoCo's own camera model. Specs may instead give ``fx, fy, cx, cy`` (any pinhole; the renderer
sets an off-centre OpenGL frustum).

Depth (every simgen camera output): metres **along the optical axis** (z-depth, the x coordinate
of the surface point in the camera frame, not the ray length), float32; **0 where nothing lies
within ``far``** (sky, background). Ray length = depth * ||(1, (u - cx) / fx, (v - cy) / fy)||.

Sources of the preset numbers:
- [THESIS] the reference thesis, Publication I: "The images and the segmentation maps were all 960
  by 540 pixels" (simulated with Unity).
- [UNITY] Unity's default camera field of view: 60 degrees, vertical (Unity's ``Camera.fieldOfView``
  is the vertical angle); the thesis does not state its FOV, so the Unity default is assumed.
- [VGA] 640 x 480 is the common VGA machine-vision format; its 60 deg vertical FOV is [ASSUMED].
- [ASSUMED] near/far clip planes (0.05 m / 1000 m) and the small test camera.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from typing import Callable

import numpy as np

from ..errors import ConfigError

CAMERA_FRAME_CONVENTION = (
    "camera frame: x forward along the optical axis, y left, z up (simgen body convention); "
    "pose = world_from_camera (4x4). Image row 0 = top, column 0 = left; image right = -y, "
    "image down = -z."
)
DEPTH_CONVENTION = (
    "depth.npy: float32 metres along the optical axis (z-depth: the camera-frame x coordinate of "
    "the surface point, not the ray length); 0 = nothing within far (sky/background)."
)
PIXEL_CONVENTION = (
    "OpenCV: pixel centres at integer coordinates, (0, 0) = centre of the top-left pixel; "
    "u = cx + fx * (-y / x), v = cy + fy * (-z / x) for a camera-frame point (x forward, y left, z up)."
)
MAX_IMAGE_SIZE = 8192
# "render": MuJoCo's flat-colour pass gives labels and depth (a second OpenGL pass per frame);
# "raycast": one ray per pixel centre on the LiDAR's ray caster (sim.backends.camera_raycast),
# MuJoCo renders RGB only
LABEL_MODES = ("render", "raycast")


@dataclass(frozen=True)
class CameraSpec:
    """A pinhole camera. Give either ``fovy_deg`` (square pixels, centred principal point) or all
    of ``fx, fy`` (and optionally ``cx, cy``; default the image centre). Distances in metres."""

    name: str
    width: int
    height: int
    fovy_deg: float | None = None
    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None
    near: float = 0.05
    far: float = 1000.0
    source: str = ""
    labels: str = "render"  # how segmentation/instance/depth are made: "render" | "raycast" (LABEL_MODES)

    # -- derived ------------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return (self.height, self.width)

    @property
    def intrinsics(self) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy) in pixels, OpenCV convention (see the module docstring)."""
        if self.fovy_deg is not None:
            f = (self.height / 2.0) / math.tan(math.radians(self.fovy_deg) / 2.0)
            return (f, f, self.width / 2.0 - 0.5, self.height / 2.0 - 0.5)
        cx = self.width / 2.0 - 0.5 if self.cx is None else float(self.cx)
        cy = self.height / 2.0 - 0.5 if self.cy is None else float(self.cy)
        return (float(self.fx), float(self.fy), cx, cy)

    @property
    def K(self) -> np.ndarray:
        fx, fy, cx, cy = self.intrinsics
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    @property
    def fovy(self) -> float:
        """Vertical full field of view in degrees (MuJoCo's fovy when the principal point is centred)."""
        fx, fy, cx, cy = self.intrinsics
        return math.degrees(math.atan((cy + 0.5) / fy) + math.atan((self.height - 0.5 - cy) / fy))

    @property
    def fovx(self) -> float:
        fx, fy, cx, cy = self.intrinsics
        return math.degrees(math.atan((cx + 0.5) / fx) + math.atan((self.width - 0.5 - cx) / fx))

    def ray_directions(self) -> np.ndarray:
        """(H, W, 3) float64 directions through the pixel centres in the camera frame (x forward),
        *not* normalised: the x component is 1, so ``depth * d`` is the surface point."""
        fx, fy, cx, cy = self.intrinsics
        u = np.arange(self.width, dtype=np.float64)
        v = np.arange(self.height, dtype=np.float64)
        uu, vv = np.meshgrid(u, v)
        return np.stack([np.ones_like(uu), -(uu - cx) / fx, -(vv - cy) / fy], axis=-1)

    def project(self, points_camera: np.ndarray) -> np.ndarray:
        """(..., 3) camera-frame points -> (..., 2) pixel coordinates (u, v); NaN behind the camera."""
        p = np.asarray(points_camera, float)
        fx, fy, cx, cy = self.intrinsics
        with np.errstate(divide="ignore", invalid="ignore"):
            x = np.where(p[..., 0] > 0, p[..., 0], np.nan)
            return np.stack([cx + fx * (-p[..., 1] / x), cy + fy * (-p[..., 2] / x)], axis=-1)

    def with_(self, **changes) -> "CameraSpec":
        spec = replace(self, **changes)
        return spec.validate()

    def to_json(self) -> dict:
        """The spec's fields as given (``CameraSpec(**d)`` rebuilds it); derived values: :attr:`intrinsics`.
        ``labels`` is listed only when it is not the default ``"render"``."""
        d = asdict(self)
        if d.get("labels") == "render":
            del d["labels"]
        return d

    # -- validation ---------------------------------------------------------------------------
    def validate(self, source: str | None = None) -> "CameraSpec":
        src = source
        for name in ("width", "height"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or not 1 <= v <= MAX_IMAGE_SIZE:
                raise ConfigError(src, name, f"expected an integer pixel count in 1..{MAX_IMAGE_SIZE}, got {v!r}")
        have_fov = self.fovy_deg is not None
        have_f = self.fx is not None or self.fy is not None
        if have_fov and (have_f or self.cx is not None or self.cy is not None):
            raise ConfigError(src, "fovy_deg", "expected either fovy_deg or fx/fy/cx/cy, got both")
        if not have_fov and not (self.fx is not None and self.fy is not None):
            raise ConfigError(src, "fovy_deg", "expected fovy_deg (vertical degrees) or both fx and fy (pixels), got neither")
        for name in ("fovy_deg", "fx", "fy", "cx", "cy", "near", "far"):
            v = getattr(self, name)
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
                raise ConfigError(src, name, f"expected a finite number, got {v!r}")
        if have_fov and not 0.0 < self.fovy_deg < 180.0:
            raise ConfigError(src, "fovy_deg", f"expected a vertical field of view in (0, 180) degrees, got {self.fovy_deg}")
        for name in ("fx", "fy"):
            v = getattr(self, name)
            if v is not None and v <= 0:
                raise ConfigError(src, name, f"expected a focal length > 0 pixels, got {v}")
        fx, fy, cx, cy = self.intrinsics
        if not -0.5 <= cx <= self.width - 0.5:
            raise ConfigError(src, "cx", f"principal point must lie inside the image [-0.5, {self.width - 0.5}], got {cx}")
        if not -0.5 <= cy <= self.height - 0.5:
            raise ConfigError(src, "cy", f"principal point must lie inside the image [-0.5, {self.height - 0.5}], got {cy}")
        if self.near <= 0:
            raise ConfigError(src, "near", f"expected a near clip distance > 0 m, got {self.near}")
        if self.far <= self.near:
            raise ConfigError(src, "far", f"far ({self.far}) must be larger than near ({self.near})")
        if self.labels not in LABEL_MODES:
            raise ConfigError(src, "labels", f"expected one of {', '.join(LABEL_MODES)}, got {self.labels!r}")
        if self.far / self.near > 1e7:
            raise ConfigError(src, "near", f"far/near ratio {self.far / self.near:.3g} is too large for a depth "
                              "buffer (max 1e7): raise near or lower far")
        from ..budget import BYTES_PER_PIXEL, check_memory

        check_memory(float(self.width) * self.height * BYTES_PER_PIXEL, src, "width",
                     "an image whose frame fits", f"{self.width} x {self.height} pixels")
        return self


def camera_from_dict(d: dict, source: str | None = None) -> CameraSpec:
    """A camera spec from a mapping (``base`` names a preset whose fields the others replace)."""
    from ..schema import check
    from ..schemas import CAMERA

    if not isinstance(d, dict):
        raise ConfigError(source, None, f"expected a mapping of camera fields, got {type(d).__name__}")
    check(d, CAMERA, source)
    fields = set(CameraSpec.__dataclass_fields__)
    for k in d:
        if k not in fields | {"base"}:
            raise ConfigError(source, k, f"unknown camera field (expected one of: {', '.join(sorted(fields | {'base'}))})")
    rest = {k: v for k, v in d.items() if k != "base"}
    if "base" in d:
        base = camera_preset(d["base"])
        if "fovy_deg" not in rest and any(k in rest for k in ("fx", "fy", "cx", "cy")):
            rest["fovy_deg"] = None
        spec = replace(base, **rest)
    else:
        rest.setdefault("name", "custom")
        for k in ("width", "height"):
            if k not in rest:
                raise ConfigError(source, k, "missing (required)")
        spec = CameraSpec(**rest)
    return spec.validate(source)


# -- presets ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class CameraPreset:
    name: str
    description: str
    make: Callable[[], CameraSpec]
    source: str


def _rgb(name: str, w: int, h: int, fovy: float, src: str) -> Callable[[], CameraSpec]:
    def make() -> CameraSpec:
        return CameraSpec(name=name, width=w, height=h, fovy_deg=fovy, near=0.05, far=1000.0, source=src)
    return make


CAMERA_PRESETS: dict[str, CameraPreset] = {p.name: p for p in [
    CameraPreset("rgb-960x540", "960x540 RGB/segmentation/depth, 60 deg vertical FOV (the reference's simulated images)",
                 _rgb("rgb-960x540", 960, 540, 60.0, "[THESIS] 960x540; [UNITY] 60 deg vertical FOV; [ASSUMED] clip 0.05-1000 m"),
                 "[THESIS] [UNITY]"),
    CameraPreset("rgb-640x480", "640x480 (VGA) RGB/segmentation/depth, 60 deg vertical FOV",
                 _rgb("rgb-640x480", 640, 480, 60.0, "[VGA] 640x480; [ASSUMED] 60 deg vertical FOV, clip 0.05-1000 m"),
                 "[VGA] [ASSUMED]"),
    CameraPreset("rgb-320x240", "320x240 small camera for tests and previews, 60 deg vertical FOV",
                 _rgb("rgb-320x240", 320, 240, 60.0, "[ASSUMED] small test camera, 60 deg vertical FOV, clip 0.05-1000 m"),
                 "[ASSUMED]"),
]}


def list_camera_presets() -> list[str]:
    return list(CAMERA_PRESETS)


def camera_preset(name: str, **changes) -> CameraSpec:
    """A camera spec from the preset table; keywords replace :class:`CameraSpec` fields
    (e.g. ``far=200``; giving ``fx``/``fy`` replaces the preset's ``fovy_deg``)."""
    key = str(name).lower()
    if key not in CAMERA_PRESETS:
        raise ConfigError(None, "camera", f"expected a camera preset ({', '.join(CAMERA_PRESETS)}), got '{name}'")
    spec = CAMERA_PRESETS[key].make()
    bad = [k for k in changes if k not in CameraSpec.__dataclass_fields__]
    if bad:
        raise ConfigError(None, bad[0], f"not a CameraSpec field (fields: {', '.join(CameraSpec.__dataclass_fields__)})")
    if changes:
        if "fovy_deg" not in changes and any(k in changes for k in ("fx", "fy", "cx", "cy")):
            changes["fovy_deg"] = None
        spec = replace(spec, **changes)
    return spec.validate()


# -- poses ------------------------------------------------------------------------------------
def check_poses(poses, field: str = "poses") -> np.ndarray:
    """(N, 4, 4) float64 world_from_camera poses, validated (finite, rigid); a single 4x4 is accepted."""
    try:
        P = np.array(poses, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(None, field, "expected (N, 4, 4) world_from_camera matrices of numbers") from None
    if P.shape == (4, 4):
        P = P[None]
    if P.ndim != 3 or P.shape[1:] != (4, 4):
        raise ConfigError(None, field, f"expected shape (N, 4, 4) or (4, 4), got {P.shape}")
    if not np.all(np.isfinite(P)):
        bad = int(np.flatnonzero(~np.isfinite(P).all(axis=(1, 2)))[0])
        raise ConfigError(None, f"{field}[{bad}]", "pose contains NaN or infinity")
    R = P[:, :3, :3]
    err = np.abs(R @ R.transpose(0, 2, 1) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    bottom = np.abs(P[:, 3] - [0, 0, 0, 1]).max(axis=1)
    bad = np.flatnonzero((err > 1e-4) | (np.abs(det - 1) > 1e-4) | (bottom > 1e-9))
    if bad.size:
        raise ConfigError(None, f"{field}[{int(bad[0])}]", "pose is not rigid (rotation must be orthonormal with "
                          "det +1, last row 0 0 0 1)")
    return P


# -- appearance -------------------------------------------------------------------------------
TIMES_OF_DAY = ("dawn", "noon", "dusk", "night")

# time of day -> (sun elevation range deg, sun colour, sun intensity range, ambient, sky zenith, sky horizon)
_TOD = {
    "dawn": ((4.0, 15.0), (1.0, 0.72, 0.48), (0.55, 0.8), (0.27, 0.25, 0.29), (0.30, 0.38, 0.62), (0.98, 0.66, 0.45)),
    "noon": ((40.0, 75.0), (1.0, 0.98, 0.92), (0.75, 0.95), (0.32, 0.33, 0.36), (0.26, 0.46, 0.80), (0.72, 0.83, 0.95)),
    "dusk": ((3.0, 12.0), (1.0, 0.55, 0.32), (0.5, 0.75), (0.26, 0.21, 0.25), (0.20, 0.18, 0.40), (0.95, 0.45, 0.28)),
    "night": ((20.0, 50.0), (0.55, 0.62, 0.85), (0.15, 0.25), (0.07, 0.08, 0.12), (0.01, 0.02, 0.05), (0.05, 0.07, 0.14)),
}


_CANON_FIELDS = ("sun_dir", "sun_color", "sun_intensity", "ambient", "sky_zenith", "sky_horizon")


@dataclass(frozen=True)
class Appearance:
    """How a scene looks (never what it is: labels and depth do not depend on it).

    ``sun_dir`` is the direction the sunlight travels (world frame, unit, pointing down);
    colours are linear RGB in [0, 1]; lighting fields left ``None`` take the canonical values of
    ``time_of_day`` (so ``Appearance(time_of_day="dusk")`` is a plain dusk). ``material_jitter`` /
    ``instance_jitter`` are the standard deviations of multiplicative colour factors drawn per
    material (per RGB channel) and per instance (brightness); ``texture_swap`` is the probability
    that a textured material uses another variant of its texture. The draws depend only on
    ``seed`` and the material name / instance id, so they are stable when unrelated objects are
    added to a scene. :meth:`default` is a neutral noon with no jitter; :meth:`from_seed` draws
    everything from ``np.random.default_rng(seed)``.
    """

    seed: int | None = None
    time_of_day: str = "noon"
    sun_dir: tuple[float, float, float] | None = None
    sun_color: tuple[float, float, float] | None = None
    sun_intensity: float | None = None
    ambient: tuple[float, float, float] | None = None
    sky_zenith: tuple[float, float, float] | None = None
    sky_horizon: tuple[float, float, float] | None = None
    material_jitter: float = 0.0
    instance_jitter: float = 0.0
    texture_swap: float = 0.0

    def __post_init__(self) -> None:
        if self.time_of_day not in TIMES_OF_DAY:
            raise ConfigError(None, "appearance.time_of_day",
                              f"expected one of {', '.join(TIMES_OF_DAY)}, got {self.time_of_day!r}")
        if any(getattr(self, name) is None for name in _CANON_FIELDS):  # (a scenario's replace() sets them all)
            (el_lo, el_hi), sun_c, (i_lo, i_hi), amb, zen, hor = _TOD[self.time_of_day]
            el, az = np.radians((el_lo + el_hi) / 2), np.radians(215.0)
            sun_dir = tuple(-np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]))
            for name, v in zip(_CANON_FIELDS, (sun_dir, sun_c, (i_lo + i_hi) / 2, amb, zen, hor)):
                if getattr(self, name) is None:
                    object.__setattr__(self, name, v)
        d = np.asarray(self.sun_dir, float)
        finite = d.shape == (3,) and bool(np.all(np.isfinite(d)))
        norm = np.linalg.norm(d) if finite else 0.0
        if not finite or norm < 1e-9:
            raise ConfigError(None, "appearance.sun_dir", f"expected a non-zero 3-vector, got {self.sun_dir!r}")
        object.__setattr__(self, "sun_dir", tuple(float(v) for v in d / norm))
        for name in ("sun_color", "ambient", "sky_zenith", "sky_horizon"):
            c = np.asarray(getattr(self, name), float)
            if c.shape != (3,) or not np.all((c >= 0) & (c <= 1)):
                raise ConfigError(None, f"appearance.{name}", f"expected 3 values in [0, 1], got {getattr(self, name)!r}")
            object.__setattr__(self, name, tuple(float(v) for v in c))
        for name in ("sun_intensity", "material_jitter", "instance_jitter", "texture_swap"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(None, f"appearance.{name}", f"expected a finite number >= 0, got {v!r}")
        if self.texture_swap > 1:
            raise ConfigError(None, "appearance.texture_swap", f"expected a probability in [0, 1], got {self.texture_swap}")

    @classmethod
    def default(cls) -> "Appearance":
        return cls()

    @classmethod
    def from_seed(cls, seed: int, time_of_day: str | None = None, *, material_jitter: float = 0.12,
                  instance_jitter: float = 0.08, texture_swap: float = 0.5) -> "Appearance":
        """A random look: time of day (unless given), sun azimuth/elevation/colour/intensity, and
        the jitter settings; all from ``np.random.default_rng(seed)``."""
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise ConfigError(None, "appearance.seed", f"expected an integer, got {seed!r}")
        rng = np.random.default_rng(int(seed))
        tod = TIMES_OF_DAY[int(rng.integers(len(TIMES_OF_DAY)))]
        if time_of_day is not None:
            tod = time_of_day
        if tod not in _TOD:
            raise ConfigError(None, "appearance.time_of_day", f"expected one of {', '.join(TIMES_OF_DAY)}, got {tod!r}")
        (el_lo, el_hi), sun_c, (i_lo, i_hi), amb, zen, hor = _TOD[tod]
        az = rng.uniform(0.0, 2 * np.pi)
        el = np.radians(rng.uniform(el_lo, el_hi))
        to_sun = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        tint = np.clip(1.0 + rng.normal(0.0, 0.03, 3), 0.0, None)
        return cls(
            seed=int(seed), time_of_day=tod, sun_dir=tuple(-to_sun),
            sun_color=tuple(np.clip(np.asarray(sun_c) * tint, 0, 1)),
            sun_intensity=float(rng.uniform(i_lo, i_hi)),
            ambient=tuple(np.clip(np.asarray(amb) * rng.uniform(0.85, 1.15), 0, 1)),
            sky_zenith=tuple(np.clip(np.asarray(zen) * rng.uniform(0.9, 1.1), 0, 1)),
            sky_horizon=tuple(np.clip(np.asarray(hor) * rng.uniform(0.9, 1.1), 0, 1)),
            material_jitter=float(material_jitter), instance_jitter=float(instance_jitter),
            texture_swap=float(texture_swap),
        )

    def material_factor(self, name: str) -> np.ndarray:
        """(3,) multiplicative RGB factor of a material (ones without a seed or jitter)."""
        if self.seed is None or self.material_jitter == 0:
            return np.ones(3)
        rng = np.random.default_rng([int(self.seed) & 0xFFFFFFFF, _stable_hash(name), 1])
        return np.clip(1.0 + rng.normal(0.0, self.material_jitter, 3), 0.3, 1.7)

    def material_factors(self, names) -> np.ndarray:
        """(len(names), 3) :meth:`material_factor` of each material name, in order."""
        return np.array([self.material_factor(nm) for nm in names], float).reshape(-1, 3)

    def instance_factors(self, n: int) -> np.ndarray:
        """(n + 1,) brightness factor per instance id (index 0 unused)."""
        if self.seed is None or self.instance_jitter == 0:
            return np.ones(n + 1)
        rng = np.random.default_rng([int(self.seed) & 0xFFFFFFFF, 2])
        return np.clip(1.0 + rng.normal(0.0, self.instance_jitter, n + 1), 0.4, 1.6)

    def texture_variant(self, name: str, n_variants: int) -> int:
        """Which variant (0 = the canonical one) of a material's texture to use."""
        if self.seed is None or self.texture_swap == 0 or n_variants <= 1:
            return 0
        rng = np.random.default_rng([int(self.seed) & 0xFFFFFFFF, _stable_hash(name), 3])
        if rng.random() >= self.texture_swap:
            return 0
        return 1 + int(rng.integers(n_variants - 1))

    def to_json(self) -> dict:
        return asdict(self)


def _stable_hash(s: str) -> int:
    import zlib
    return zlib.crc32(s.encode("utf-8")) & 0xFFFFFFFF


# -- frames -----------------------------------------------------------------------------------
@dataclass
class Frames:
    """N rendered frames of one camera, batched over poses (arrays are ``None`` if not rendered).

    poses: (N, 4, 4) float64 world_from_camera (x forward, y left, z up).
    rgb: (N, H, W, 3) uint8. depth: (N, H, W) float32 metres along the optical axis, 0 = nothing
    within far. semantic: (N, H, W) uint16 layer ids of ``layers`` (0 = background/sky).
    instance: (N, H, W) uint32 instance ids (1-based index into ``Scene.instances``, 0 = none).
    """

    spec: CameraSpec
    poses: np.ndarray
    rgb: np.ndarray | None = None
    depth: np.ndarray | None = None
    semantic: np.ndarray | None = None
    instance: np.ndarray | None = None
    layers: object = None  # the scene's LayerTable
    appearance: Appearance = field(default_factory=Appearance)
    seed: int | None = None
    scene_name: str = ""
    scene_seed: int | None = None

    def __len__(self) -> int:
        return len(self.poses)

    def __getitem__(self, i) -> "Frames":
        sl = slice(i, i + 1) if isinstance(i, (int, np.integer)) else i
        pick = (lambda a: None if a is None else a[sl])
        return Frames(self.spec, self.poses[sl], pick(self.rgb), pick(self.depth), pick(self.semantic),
                      pick(self.instance), self.layers, self.appearance, self.seed, self.scene_name,
                      self.scene_seed)

    def points_world(self, i: int = 0) -> np.ndarray:
        """(H, W, 3) world points of frame i from its depth (NaN where depth is 0)."""
        if self.depth is None:
            raise ValueError("these frames have no depth")
        d = self.depth[i].astype(np.float64)
        p = self.spec.ray_directions() * d[..., None]
        T = self.poses[i]
        w = p @ T[:3, :3].T + T[:3, 3]
        w[d == 0] = np.nan
        return w
