"""Lighting and sky: time of day, sun elevation/azimuth/colour/intensity, ambient, sky colours,
and fog.

Lighting is an :class:`~sim.sensors.camera.Appearance` (what the MuJoCo renderer reads: sun
direction, colour and intensity, ambient, sky zenith/horizon). Within a time of day the sun
elevation is drawn as a fraction of that time's elevation range and the colours start from its
canonical values (:data:`sim.sensors.camera._TOD`). Fog is a pixel effect applied after rendering
from the depth: ``rgb' = rgb t + horizon (1 - t)``, ``t = exp(-density d)`` (d = depth, m;
no depth = the sky, fully fogged); labels and depth are unchanged.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from ...sensors.camera import _TOD, TIMES_OF_DAY
from ..base import Randomizer, register
from ..parameters import Param
from .appearance import as_random


@register
class SunSky(Randomizer):
    type_name = "sun_sky"
    group = "lighting"
    params = {
        "time_of_day": Param("time_of_day", "str", {"categorical": ["dawn", "noon", "dusk"], "weights": [1, 3, 1]},
                             choices=TIMES_OF_DAY),
        "sun_elevation_frac": Param("sun_elevation_frac", "float", {"uniform": [0, 1]}, 0, 1,
                                    doc="position in the time of day's elevation range"),
        "sun_azimuth_deg": Param("sun_azimuth_deg", "float", {"uniform": [0, 360]}, -720, 720, unit="deg"),
        "sun_intensity_scale": Param("sun_intensity_scale", "float", {"uniform": [0.75, 1.2]}, 0, 10),
        "sun_tint": Param("sun_tint", "float", {"truncated_normal": [0, 0.04, -0.2, 0.2]}, -1, 1,
                          each=True, doc="per RGB channel, relative"),
        "ambient_scale": Param("ambient_scale", "float", {"uniform": [0.75, 1.3]}, 0, 10),
        "sky_scale": Param("sky_scale", "float", {"uniform": [0.8, 1.15]}, 0, 10),
        "sky_hue_shift": Param("sky_hue_shift", "float", {"uniform": [-0.03, 0.03]}, -1, 1, doc="turns"),
    }

    def appearance(self, app, values, rng, env):
        import colorsys

        (el_lo, el_hi), sun_c, (i_lo, i_hi), amb, zen, hor = _TOD[values["time_of_day"]]
        el = np.radians(el_lo + values["sun_elevation_frac"] * (el_hi - el_lo))
        az = np.radians(values["sun_azimuth_deg"])
        to_sun = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        tint = 1.0 + self.draw_many("sun_tint", rng, 3)

        def sky(c):
            h, s, v = colorsys.rgb_to_hsv(*np.clip(np.asarray(c) * values["sky_scale"], 0, 1))
            return tuple(float(x) for x in colorsys.hsv_to_rgb((h + values["sky_hue_shift"]) % 1.0, s, v))

        values["sun_tint_rgb"] = [round(float(t), 6) for t in tint]
        return replace(as_random(app), time_of_day=values["time_of_day"], sun_dir=tuple(-to_sun),
                       sun_color=tuple(float(x) for x in np.clip(np.asarray(sun_c) * tint, 0, 1)),
                       sun_intensity=float(0.5 * (i_lo + i_hi) * values["sun_intensity_scale"]),
                       ambient=tuple(float(x) for x in np.clip(np.asarray(amb) * values["ambient_scale"], 0, 1)),
                       sky_zenith=sky(zen), sky_horizon=sky(hor))


@register
class Fog(Randomizer):
    """Exponential fog towards the horizon sky colour (``density`` 1/m; 0 = clear). Needs depth,
    which the renderer makes in its label pass anyway; written depth/labels are unchanged."""

    type_name = "fog"
    group = "lighting"
    needs_depth = True
    params = {"density": Param("density", "float", {"categorical": [0.0, 0.004, 0.012, 0.03], "weights": [4, 2, 1, 1]},
                               0, 10, unit="1/m")}

    def image(self, frames, values, rng, env):
        dens = float(values["density"])
        if dens <= 0 or frames.rgb is None or frames.depth is None:
            return frames
        app = env.get("appearance")
        hor = np.asarray(app.sky_horizon if app is not None else (0.72, 0.83, 0.95), np.float32) * 255.0
        d = np.asarray(frames.depth, np.float32)
        t = np.where(d > 0, np.exp(-dens * d), 0.0)
        rgb = frames.rgb.astype(np.float32)  # rgb * t + hor * (1 - t), in place, channel by channel
        rgb *= t[..., None]
        u = 1.0 - t
        for c in range(rgb.shape[-1]):
            rgb[..., c] += hor[c] * u
        np.rint(rgb, out=rgb)
        return replace(frames, rgb=np.clip(rgb, 0, 255, out=rgb).astype(np.uint8))
