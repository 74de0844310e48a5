"""LiDAR randomizers: mounting, noise and returns.

- ``lidar_mount`` (rig, per traversal/iteration): each LiDAR's rig_from_sensor raised by a
  drawn height (m) and tilted by drawn pitch/roll (deg).
- ``lidar_noise`` (per frame): the sensor's :class:`~sim.sensors.spec.NoiseModel` plus drawn
  range noise and dropout -- base, range-dependent and intensity-dependent (``p += x * (1 - I)**4``:
  dark and grazing returns drop first) -- applied by the ray caster's own seeded noise kernel,
  then on the cast
  scan: an intensity gain, ``lost_beams`` whole rows without returns (a dead laser), and rain/dust
  returns -- a drawn fraction of rays returning early from a particle at a uniform range in
  [min_range, ``particle_max_range_m``], with low intensity and layer 0 (none).
Camera outputs are never touched.
"""
from __future__ import annotations

import zlib
from dataclasses import replace

import numpy as np

from ...transforms import rot_rpy
from ..base import Randomizer, register
from ..parameters import Param


@register
class LidarMount(Randomizer):
    type_name = "lidar_mount"
    group = "lidar"
    sensor_kinds = ("lidar",)
    default_scope = "traversal"
    params = {"height_m": Param("height_m", "float", {"truncated_normal": [0, 0.05, -0.15, 0.15]}, -2, 2, unit="m"),
              "pitch_deg": Param("pitch_deg", "float", {"truncated_normal": [0, 0.7, -2, 2]}, -30, 30, unit="deg"),
              "roll_deg": Param("roll_deg", "float", {"truncated_normal": [0, 0.5, -2, 2]}, -30, 30, unit="deg")}

    def rig(self, rig, values, rng, env):
        from ...capture.rig import Rig, RigSensor

        out = []
        for s in rig.sensors:
            T = s.rig_from_sensor
            if s.kind == "lidar":
                T = T.copy()
                T[:3, :3] = rot_rpy(*np.radians([values["roll_deg"], values["pitch_deg"], 0.0])) @ T[:3, :3]
                T[2, 3] += values["height_m"]
            out.append(RigSensor(s.name, s.kind, s.spec, T, s.outputs))
        return Rig(out, rig.name, dict(rig.vehicle), rig.source)


@register
class LidarNoise(Randomizer):
    type_name = "lidar_noise"
    group = "lidar"
    sensor_kinds = ("lidar",)
    params = {"range_sigma_m": Param("range_sigma_m", "float", {"uniform": [0.0, 0.03]}, 0, 10, unit="m", doc="added"),
              "dropout": Param("dropout", "float", {"uniform": [0.0, 0.08]}, 0, 1, doc="added base dropout"),
              "dropout_range": Param("dropout_range", "float", {"uniform": [0.0, 0.2]}, 0, 1, doc="added"),
              "intensity_gain": Param("intensity_gain", "float", {"log_uniform": [0.7, 1.4]}, 0, 100),
              "lost_beams": Param("lost_beams", "int", {"categorical": [0, 0, 0, 1, 2]}, 0, 4096, doc="rows"),
              "particle_fraction": Param("particle_fraction", "float", {"categorical": [0.0, 0.0, 0.002, 0.01]}, 0, 1,
                                         doc="rain/dust returns"),
              "particle_max_range_m": Param("particle_max_range_m", "float", 8.0, 0, 1000, unit="m"),
              "dropout_low_intensity": Param("dropout_low_intensity", "float", 0.0, 0, 1,
                                             doc="added weight of (1 - intensity)**4 in the dropout")}
    # parameters added later draw from their own child stream, so adding one changed neither the
    # other parameters' values nor the scan hook's draws (particles, lost beams) of a scenario
    LATER = ("dropout_low_intensity",)

    def draw(self, rng):
        vals = {k: self.params[k].cast(s.sample(rng)) for k, s in self.samplers.items() if k not in self.LATER}
        ss = rng.bit_generator.seed_seq
        for k in self.LATER:
            child = np.random.SeedSequence(ss.entropy, spawn_key=(*ss.spawn_key, zlib.crc32(k.encode())))
            vals[k] = self.params[k].cast(self.samplers[k].sample(np.random.default_rng(child)))
        return vals

    def lidar_spec(self, spec, values, rng, env):
        b = spec.noise  # replace(): the model's other terms (detection, range growth) carry over
        nm = replace(b, range_sigma_m=b.range_sigma_m + values["range_sigma_m"],
                     dropout_base=min(1.0, b.dropout_base + values["dropout"]),
                     dropout_range=min(1.0, b.dropout_range + values["dropout_range"]),
                     dropout_low_intensity=min(1.0, b.dropout_low_intensity + values["dropout_low_intensity"]))
        return replace(spec, noise=nm)

    def scan(self, scans, values, rng, env):
        spec = scans.spec
        N, H, W = scans.range.shape
        inten = np.where(scans.hit, np.clip(scans.intensity * values["intensity_gain"], 0, 1), 0).astype(np.float32)
        frac = float(values["particle_fraction"])
        k = int(values["lost_beams"])
        if frac <= 0 and k <= 0:  # only the gain: the other arrays are the cast's, shared (never written)
            return replace(scans, intensity=inten)
        rng_ = scans.range.copy()
        pts, nrm = scans.points.copy(), scans.normal.copy()
        lab, ins, hit = scans.label.copy(), scans.instance.copy(), scans.hit.copy()
        if frac > 0:
            o, d = spec.ray_pattern()  # (cached: a new spec every frame, the same pattern)
            n0 = spec.beam_origin_offset_m
            o, d = o.reshape(-1, 3), d.reshape(-1, 3)
            flat = [a.reshape(N, H * W, *a.shape[3:]) for a in (rng_, pts, nrm, inten, lab, ins, hit)]
            for i in range(N):
                m = rng.random((H, W)) < frac
                r = rng.uniform(spec.min_range, max(spec.min_range, values["particle_max_range_m"]), (H, W))
                m &= (~hit[i]) | (r < rng_[i])
                j = np.flatnonzero(m)  # the particle rays, in row-major order (as a boolean mask picks them)
                R = scans.poses[i][:3, :3]
                fr, fp, fn, fi, fl, fs, fh = (a[i] for a in flat)
                rj, dj = r.reshape(-1)[j], d[j]
                fr[j] = rj
                fp[j] = (o[j] + (rj - n0)[:, None] * dj).astype(np.float32)
                fn[j] = (-(dj @ R.T)).astype(np.float32)
                fi[j] = rng.uniform(0.0, 0.08, len(j))
                fl[j], fs[j], fh[j] = 0, 0, True
        if k > 0:
            rows = rng.choice(H, size=min(k, H), replace=False)
            for a in (rng_, inten, lab, ins):
                a[:, rows] = 0
            pts[:, rows] = 0
            nrm[:, rows] = 0
            hit[:, rows] = False
            values["lost_rows"] = sorted(int(r) for r in rows)
        return replace(scans, range=rng_, points=pts, normal=nrm, intensity=inten, label=lab, instance=ins, hit=hit)
