"""Random sensor poses under rules (the reference's random-camera capture, Publication I, II.C).

A candidate pose is drawn inside the position limits with roll/pitch/yaw inside the rotation
limits, then checked rule by rule (cheapest first); the first candidate that passes every rule
is taken. The rules and their config form are in :mod:`sim.capture.rule_defs` (re-exported here):
``region``, ``roll_deg`` / ``pitch_deg`` / ``yaw_deg``, ``height_min`` / ``height_max``,
``clearance_min`` and the view-quality filters of a low-resolution label image.

Candidates are drawn in batches of ``batch`` from ``np.random.default_rng`` seeded with
``(seed, frame)``, so each frame's pose depends only on the seed, its index and the config.
Per-rule statistics count, for every rejected candidate, the first rule it failed (rules are
checked in the order of :data:`RULE_ORDER`). After ``max_attempts`` candidates without success
:class:`CaptureRulesError` names the rule that rejected most of them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ConfigError
from ..transforms import rot_rpy
from .rule_defs import (_RULE_TEXT, RULE_ORDER, CaptureRules, CaptureRulesError, Region, ViewFilter,
                        check_region_in_scene, point_in_polygon)

__all__ = ["Region", "ViewFilter", "CaptureRules", "PoseSampler", "Sample", "CaptureRulesError",
           "RULE_ORDER", "point_in_polygon", "get_raycaster", "check_region_in_scene", "new_stats", "add_stats"]


def get_raycaster(scene, backend: str = "auto"):
    """The project's ray caster for ``scene`` (lazy import: warp/embree load only here)."""
    from ..backends import get_raycaster as _get
    return _get(scene, backend)


@dataclass
class Sample:
    """One accepted pose: ``pose`` (4x4 world_from_rig), how many candidates it took, and the
    first-failing-rule count of the candidates rejected before it."""

    pose: np.ndarray
    attempts: int
    rejected: dict[str, int]
    measures: dict[str, Any]


class PoseSampler:
    """Rejection sampler of poses that satisfy :class:`CaptureRules` in ``scene``.

    ``view_camera`` (a :class:`~sim.sensors.camera.CameraSpec`, optional) sets the view filter's
    field of view; ``rig_from_view`` (4x4) places the view camera relative to the sampled pose
    (the rules other than the view filters are checked at the sampled pose itself).
    ``raycaster``: an existing caster of ``scene`` (else one is made with ``backend``).
    """

    def __init__(self, scene, rules: CaptureRules, *, view_camera=None, rig_from_view: np.ndarray | None = None,
                 raycaster=None, backend: str = "auto"):
        self.scene = scene
        self.rules = rules
        self.caster = raycaster if raycaster is not None else get_raycaster(scene, backend)
        src = rules.source
        names = rules.ground_layers if rules.ground_layers is not None else tuple(scene.ground_layers)
        ids = [scene.layers.id_of(n, source=src, field="rules.ground_layers") for n in names if n in scene.layers
               or rules.ground_layers is not None]
        if not ids:
            raise ConfigError(src, "rules.ground_layers", f"none of the ground layers {list(names)} is in the scene's layer table")
        self.ground_ids = np.array(sorted(set(ids)), np.uint16)
        self.target_ids = np.array(sorted({i for n in rules.view.target_layers
                                           for i in _group_or_layer(scene.layers, n, src)}), np.uint16)
        self.rig_from_view = np.eye(4) if rig_from_view is None else np.asarray(rig_from_view, float)
        self._view_dirs = self._make_view_dirs(view_camera)
        wm = scene.world_mesh()
        if wm.n_faces == 0:
            raise ConfigError(src, "scene", "the scene has no geometry to sample poses in")
        b = wm.bounds() if hasattr(wm, "bounds") else np.stack([wm.vertices.min(0), wm.vertices.max(0)])
        check_region_in_scene(rules, scene)
        self._top = float(b[1][2]) + 1.0
        self._depth = float(b[1][2] - b[0][2]) + 2.0

    # -- geometry helpers -------------------------------------------------------------
    def _make_view_dirs(self, cam) -> np.ndarray:
        v = self.rules.view
        fovy = v.fovy_deg
        if fovy is None:
            fovy = float(cam.fovy) if cam is not None else 60.0
        aspect = (cam.width / cam.height) if cam is not None else v.width / v.height
        H = v.height
        W = v.width
        f = (H / 2.0) / math.tan(math.radians(fovy) / 2.0)
        # the low-res image keeps the camera's aspect ratio: W pixels span the horizontal FOV
        fx = (W / 2.0) / ((H / 2.0) / f * aspect)
        u = np.arange(W) - (W / 2.0 - 0.5)
        w = np.arange(H) - (H / 2.0 - 0.5)
        uu, ww = np.meshgrid(u, w)
        d = np.stack([np.ones_like(uu), -uu / fx, -ww / f], -1).reshape(-1, 3)
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def ground_below(self, xyz: np.ndarray, max_layers: int = 16) -> np.ndarray:
        """Distance (m) straight down from each point (N, 3) to the first ground-layer surface,
        passing through other layers; inf where no ground is below."""
        o = np.array(xyz, float).reshape(-1, 3)
        n = len(o)
        dist = np.full(n, np.inf)
        travelled = np.zeros(n)
        active = np.arange(n)
        down = np.zeros((n, 3), np.float32)
        down[:, 2] = -1.0
        for _ in range(max_layers):
            if active.size == 0:
                break
            # (cast_rays' t and layers, without the rest)
            t32, lay = self.caster.cast_layers(o[active], down[:active.size], self._depth + 1e3)
            t = np.asarray(t32, float)
            hit = np.isfinite(t)
            gnd = hit & np.isin(np.asarray(lay), self.ground_ids)
            dist[active[gnd]] = travelled[active[gnd]] + t[gnd]
            cont = hit & ~gnd
            nxt = active[cont]
            step = t[cont] + 1e-4  # continue just past the non-ground surface
            o[nxt, 2] -= step
            travelled[nxt] += step
            active = nxt
        return dist

    def view_labels(self, poses: np.ndarray) -> np.ndarray:
        """(N, view.height, view.width) uint16 layer ids seen from the view camera of each pose
        (0 = sky: nothing within view.max_distance)."""
        P = np.asarray(poses, float).reshape(-1, 4, 4) @ self.rig_from_view
        d = np.einsum("nij,mj->nmi", P[:, :3, :3], self._view_dirs).reshape(-1, 3)
        o = np.repeat(P[:, :3, 3], len(self._view_dirs), axis=0)
        d = d / np.linalg.norm(d, axis=1, keepdims=True)  # (the unit directions cast_rays would make)
        lab = self.caster.cast_layers(o, d, self.rules.view.max_distance)[1].astype(np.uint16)
        return lab.reshape(len(P), self.rules.view.height, self.rules.view.width)

    @staticmethod
    def view_measures(labels: np.ndarray, target_ids: np.ndarray) -> dict[str, np.ndarray]:
        """Per image: sky fraction, largest single-layer fraction, distinct layers, target fraction."""
        L = labels.reshape(len(labels), -1).astype(np.int64)
        n = L.shape[1]
        sky = (L == 0).mean(1)
        counts = np.zeros((len(L), int(L.max(initial=0)) + 1), np.int64)
        np.add.at(counts, (np.repeat(np.arange(len(L)), n), L.ravel()), 1)
        counts[:, 0] = 0
        return {"sky_fraction": sky, "max_layer_fraction": counts.max(1) / n,
                "distinct_layers": (counts > 0).sum(1),
                "target_fraction": np.isin(L, target_ids).mean(1) if len(target_ids) else np.zeros(len(L))}

    # -- sampling ---------------------------------------------------------------------
    def _candidates(self, rng: np.random.Generator, k: int) -> tuple[np.ndarray, np.ndarray]:
        """k candidate poses (k, 4, 4) and a 'z could be placed' flag (k,)."""
        r = self.rules
        (x0, x1), (y0, y1) = r.region.xy_bounds()
        x = rng.uniform(x0, x1, k)
        y = rng.uniform(y0, y1, k)
        u = rng.uniform(0.0, 1.0, k)
        roll = rng.uniform(*np.radians(r.roll_deg), k)
        pitch = rng.uniform(*np.radians(r.pitch_deg), k)
        yaw = rng.uniform(*np.radians(r.yaw_deg), k)
        placed = np.ones(k, bool)
        if r.height_min is not None and r.height_max is not None:
            g = self.ground_below(np.stack([x, y, np.full(k, self._top)], -1))
            placed = np.isfinite(g)
            z = np.where(placed, self._top - np.where(placed, g, 0.0), 0.0) + r.height_min + u * (r.height_max - r.height_min)
        else:
            z = r.region.z[0] + u * (r.region.z[1] - r.region.z[0])
        T = np.tile(np.eye(4), (k, 1, 1))
        for i in range(k):
            T[i, :3, :3] = rot_rpy(roll[i], pitch[i], yaw[i])
        T[:, :3, 3] = np.stack([x, y, z], -1)
        return T, placed

    def evaluate(self, poses: np.ndarray, placed: np.ndarray | None = None, *, short_circuit: bool = True,
                 view: bool = True) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """First failing rule per pose ('' = passes all) and the measured values.

        Returns (names (N,) object array, measures: height (m above ground, inf = none),
        clearance (m), and the view measures). With ``short_circuit`` (default) a pose's later
        rules are not measured once one fails (their measures are NaN).
        """
        r = self.rules
        P = np.asarray(poses, float).reshape(-1, 4, 4)
        n = len(P)
        fail = np.full(n, "", dtype=object)
        m: dict[str, np.ndarray] = {k: np.full(n, np.nan) for k in
                                    ("height", "clearance", "sky_fraction", "max_layer_fraction",
                                     "distinct_layers", "target_fraction")}
        pos = P[:, :3, 3]

        def mark(mask, name):
            sel = (fail == "") & mask
            fail[sel] = name

        def live():
            return np.flatnonzero(fail == "") if short_circuit else np.arange(n)

        mark(~r.region.contains(pos) | (np.zeros(n, bool) if placed is None else ~placed), "region")
        if r.height_min is not None or r.height_max is not None:
            idx = live()
            if idx.size:
                h = self.ground_below(pos[idx])
                m["height"][idx] = h
                bad = np.zeros(n, bool)
                bad[idx] = ~np.isfinite(h)
                mark(bad, "no_ground")
                if r.height_min is not None:
                    bad = np.zeros(n, bool)
                    bad[idx] = np.isfinite(h) & (h < r.height_min)
                    mark(bad, "height_min")
                if r.height_max is not None:
                    bad = np.zeros(n, bool)
                    bad[idx] = np.isfinite(h) & (h > r.height_max)
                    mark(bad, "height_max")
        if r.clearance_min is not None and r.clearance_min > 0:
            idx = live()
            if idx.size:
                d, _ = self.caster.closest_point(pos[idx], max_dist=float(r.clearance_min) * 4 + 1.0)
                m["clearance"][idx] = d
                bad = np.zeros(n, bool)
                bad[idx] = np.asarray(d, float) < r.clearance_min
                mark(bad, "clearance_min")
        v = r.view
        if v.enabled and view:
            idx = live()
            if idx.size:
                meas = self.view_measures(self.view_labels(P[idx]), self.target_ids)
                for k2, val in meas.items():
                    m[k2][idx] = val
                for name, key, op in (("max_sky_fraction", "sky_fraction", "le"),
                                      ("max_layer_fraction", "max_layer_fraction", "le"),
                                      ("min_distinct_layers", "distinct_layers", "ge"),
                                      ("min_target_fraction", "target_fraction", "ge")):
                    lim = getattr(v, name)
                    if lim is None:
                        continue
                    bad = np.zeros(n, bool)
                    val = meas[key]
                    bad[idx] = (val > lim + 1e-12) if op == "le" else (val < lim - 1e-12)
                    mark(bad, name)
        return fail, m

    def sample(self, seed: int, frame: int = 0) -> Sample:
        """The pose of ``frame``: deterministic in (seed, frame, rules, scene).

        Candidates come in batches of ``rules.batch``; the cheap rules are checked on the whole
        batch, the view filters (a low-res image each) only on the survivors, in order, until one
        passes -- the same pose and statistics as checking every rule on every candidate.
        """
        r = self.rules
        rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(frame), 0x72756C65]))
        rejected = {k: 0 for k in RULE_ORDER}
        tried = 0
        while tried < r.max_attempts:
            k = min(r.batch, r.max_attempts - tried)
            T, placed = self._candidates(rng, k)
            fail, meas = self.evaluate(T, placed, view=False)
            cand = np.flatnonzero(fail == "")
            ok = None
            if r.view.enabled:
                for a in range(0, len(cand), 4):
                    idx = cand[a:a + 4]
                    f2, m2 = self.evaluate(T[idx], view=True)
                    fail[idx] = f2
                    for kk in ("sky_fraction", "max_layer_fraction", "distinct_layers", "target_fraction"):
                        meas[kk][idx] = m2[kk]
                    good = idx[f2 == ""]
                    if good.size:
                        ok = int(good[0])
                        break
            elif cand.size:
                ok = int(cand[0])
            stop = ok if ok is not None else k
            for name in fail[:stop]:
                rejected[name] += 1
            if ok is not None:
                return Sample(T[ok], tried + ok + 1, rejected, {kk: float(vv[ok]) for kk, vv in meas.items()})
            tried += k
        worst = max(RULE_ORDER, key=lambda kk: rejected[kk])
        parts = ", ".join(f"{kk} {rejected[kk]}" for kk in RULE_ORDER if rejected[kk])
        raise CaptureRulesError(
            r.source, f"rules.{'region' if worst in ('region', 'no_ground') else worst}",
            f"no pose met the capture rules in {tried} attempts (frame {frame}): rule '{worst}' "
            f"({_RULE_TEXT[worst]}) rejected most candidates, {rejected[worst]} of {tried} "
            f"(rejections by rule: {parts}); relax it or raise max_attempts",
            {"attempts": tried, "accepted": 0, "rejected": rejected})

    def sample_many(self, n: int, seed: int, start: int = 0) -> tuple[np.ndarray, dict]:
        """Poses of frames ``start .. start + n - 1`` (n, 4, 4) and summed statistics."""
        poses, stats = [], new_stats()
        for f in range(start, start + n):
            s = self.sample(seed, f)
            poses.append(s.pose)
            add_stats(stats, s)
        return np.array(poses).reshape(-1, 4, 4), stats


def new_stats() -> dict:
    """Empty per-rule statistics: attempts, accepted, rejected per rule."""
    return {"attempts": 0, "accepted": 0, "rejected": {k: 0 for k in RULE_ORDER}}


def add_stats(stats: dict, s: "Sample | dict") -> dict:
    """Add one accepted sample (or a frame record's ``{attempts, rejected}``) to ``stats``."""
    att = s.attempts if isinstance(s, Sample) else int(s["attempts"])
    rej = s.rejected if isinstance(s, Sample) else s["rejected"]
    stats["attempts"] += int(att)
    stats["accepted"] += 1
    for k, v in rej.items():
        stats["rejected"][k] = stats["rejected"].get(k, 0) + int(v)
    return stats


def _group_or_layer(layers, name: str, src) -> list[int]:
    ids = [l.id for l in layers if l.group == name]
    if ids:
        return ids
    return [layers.id_of(name, source=src, field="rules.target_layers")]
