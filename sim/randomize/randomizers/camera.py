"""Camera randomizers: field of view, pose jitter and image effects.

- ``camera_fov`` (rig, per iteration): every camera's vertical FOV times a drawn factor.
- ``camera_pose`` (per frame): a small rotation (roll/pitch/yaw, deg) and shift (m) of each
  camera's world_from_camera; labels and depth follow the pose (they are rendered from it).
- ``camera_effects`` (per frame): pixel effects applied to the rendered RGB only -- exposure
  (EV stops), gamma, white balance (per-channel gains), linear motion blur (px, random
  direction), Gaussian sensor noise (std in 8-bit levels) and JPEG compression (quality; 100 =
  off). Labels and depth are never touched.
"""
from __future__ import annotations

import io
from dataclasses import replace

import numpy as np

from ...transforms import rot_rpy
from ..base import Randomizer, register
from ..parameters import Param


@register
class CameraFov(Randomizer):
    type_name = "camera_fov"
    group = "camera"
    sensor_kinds = ("camera",)
    default_scope = "iteration"
    params = {"fov_scale": Param("fov_scale", "float", {"uniform": [0.9, 1.12]}, 0.1, 5, doc="x the vertical FOV")}

    def rig(self, rig, values, rng, env):
        from ...capture.rig import Rig, RigSensor

        out = []
        for s in rig.sensors:
            spec = s.spec
            if s.kind == "camera":
                if spec.fovy_deg is not None:
                    spec = spec.with_(fovy_deg=float(np.clip(spec.fovy_deg * values["fov_scale"], 1.0, 170.0)))
                else:
                    f = 1.0 / values["fov_scale"]
                    spec = spec.with_(fx=spec.fx * f, fy=spec.fy * f)
            out.append(RigSensor(s.name, s.kind, spec, s.rig_from_sensor, s.outputs))
        return Rig(out, rig.name, dict(rig.vehicle), rig.source)


@register
class CameraPose(Randomizer):
    type_name = "camera_pose"
    group = "camera"
    sensor_kinds = ("camera",)
    params = {"roll_deg": Param("roll_deg", "float", {"truncated_normal": [0, 1.0, -5, 5]}, -30, 30, unit="deg"),
              "pitch_deg": Param("pitch_deg", "float", {"truncated_normal": [0, 2.0, -8, 8]}, -45, 45, unit="deg"),
              "yaw_deg": Param("yaw_deg", "float", {"truncated_normal": [0, 2.0, -8, 8]}, -180, 180, unit="deg"),
              "shift_m": Param("shift_m", "float", {"truncated_normal": [0, 0.05, -0.2, 0.2]}, -5, 5, unit="m",
                               doc="along each camera axis")}

    def pose(self, sensor, T, values, rng, env):
        if sensor.kind != "camera":
            return T
        J = np.eye(4)
        J[:3, :3] = rot_rpy(*np.radians([values["roll_deg"], values["pitch_deg"], values["yaw_deg"]]))
        J[:3, 3] = values["shift_m"]
        return T @ J


def _blur(img: np.ndarray, length: float, angle: float) -> np.ndarray:
    """Linear motion blur: the mean of ``length`` px shifted copies along ``angle`` (rad)."""
    n = int(round(length))
    if n < 2:
        return img
    acc = np.zeros(img.shape, np.float32)
    pad = n + 1
    p = np.pad(np.asarray(img, np.float32), ((pad, pad), (pad, pad), (0, 0)), mode="edge")
    H, W = img.shape[:2]
    for k in range(n):
        t = k - (n - 1) / 2
        dy, dx = int(round(t * np.sin(angle))), int(round(t * np.cos(angle)))
        acc += p[pad + dy:pad + dy + H, pad + dx:pad + dx + W]
    return acc / n


def _tone_table(exposure_ev: float, wb: np.ndarray, gamma: float) -> np.ndarray:
    """(3, 256) float32: each channel's 8-bit levels after exposure (EV), white balance (the
    three gains), clipping to [0, 1] and gamma, back on the 0-255 scale -- the float32
    arithmetic of a pixel, done once per level instead of once per pixel (the same bits)."""
    x = np.arange(256, dtype=np.float32)[:, None] / 255.0
    x = x * (2.0 ** exposure_ev) * wb.astype(np.float32)
    x = np.clip(x, 0, 1) ** (1.0 / gamma)
    return np.ascontiguousarray((x * 255.0).T)


@register
class CameraEffects(Randomizer):
    type_name = "camera_effects"
    group = "camera"
    sensor_kinds = ("camera",)
    params = {"exposure_ev": Param("exposure_ev", "float", {"truncated_normal": [0, 0.35, -1.2, 1.2]}, -10, 10, unit="EV"),
              "gamma": Param("gamma", "float", {"uniform": [0.85, 1.2]}, 0.1, 10),
              "white_balance": Param("white_balance", "float", {"truncated_normal": [0, 0.05, -0.15, 0.15]}, -0.9, 0.9,
                                     each=True, doc="per RGB channel gain - 1"),
              "blur_px": Param("blur_px", "float", {"categorical": [0, 0, 2, 3, 5]}, 0, 100, unit="px"),
              "noise_std": Param("noise_std", "float", {"uniform": [0, 5]}, 0, 255, unit="8-bit levels"),
              "jpeg_quality": Param("jpeg_quality", "int", {"int_range": [40, 100]}, 1, 100, doc="100 = no JPEG")}

    def image(self, frames, values, rng, env):
        if frames.rgb is None:
            return frames
        wb = 1.0 + self.draw_many("white_balance", rng, 3)
        angle = rng.uniform(0, np.pi)
        values["white_balance_rgb"] = [round(float(w), 6) for w in wb]
        table = _tone_table(values["exposure_ev"], wb, values["gamma"])
        out = []
        for img in frames.rgb:
            x = np.empty(img.shape, np.float32)
            for c in range(img.shape[-1]):  # (the tone curve depends only on a pixel's level and channel)
                x[..., c] = table[c][img[..., c]]
            x = _blur(x, values["blur_px"], angle)
            if values["noise_std"] > 0:  # normal(0, std): std x the standard normals, the same stream
                z = rng.standard_normal(x.shape)
                z *= values["noise_std"]
                x += z.astype(np.float32)
            np.rint(x, out=x)
            x = np.clip(x, 0, 255, out=x).astype(np.uint8)
            q = int(values["jpeg_quality"])
            if q < 100:
                from PIL import Image

                buf = io.BytesIO()
                Image.fromarray(x).save(buf, format="JPEG", quality=q)
                x = np.asarray(Image.open(io.BytesIO(buf.getvalue())).convert("RGB"))
            out.append(x)
        return replace(frames, rgb=np.stack(out))
