"""Repeated traversals of one route under changed conditions (place-recognition datasets).

Each :class:`Traversal` (e.g. ``train``, ``gallery``, ``q1`` ...) can change, relative to the
base scene and vehicle:

- ``lane_offset_m`` (m, + = left) and ``speed_scale`` (x the vehicle's max speed and lateral
  acceleration limit);
- the look: ``time_of_day`` and ``appearance_seed`` (:class:`~sim.sensors.camera.Appearance`);
- parked cars and people (:class:`ObjectChanges`): moved, removed, added -- a new scene derived
  deterministically from the traversal seed; the rest of the scene is untouched;
- LiDAR noise and dropout: ``rain`` in [0, 1] (:func:`rain_noise`) or an explicit ``lidar_noise``;
- the ground-truth pose error (:class:`PoseErrorModel`, GPS/INS-like drift), stored apart from
  the true pose.

Every random draw comes from ``np.random.default_rng`` seeded with the traversal seed (derived
from the dataset seed and the traversal index unless given).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from ..errors import ConfigError
from ..scene import Instance, Scene
from ..sensors.spec import NoiseModel

__all__ = ["PoseErrorModel", "ObjectChanges", "Traversal", "default_traversals", "traversals_from_config",
           "apply_object_changes", "rain_noise", "traversal_seed"]


# ---------------------------------------------------------------------------------------------
# ground-truth pose error
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PoseErrorModel:
    """GPS/INS-like ground-truth error, applied to true world_from_rig poses.

    Position error per axis and heading error are first-order Gauss-Markov processes (the usual
    model of GNSS/INS drift): ``b_k = phi b_{k-1} + sqrt(1 - phi^2) sigma eps``,
    ``phi = exp(-dt / tau_s)``, stationary standard deviation ``sigma`` (``sigma_xy_m`` per
    horizontal axis, ``sigma_z_m``, ``sigma_yaw_deg``) and correlation time ``tau_s``; plus a
    random walk (``random_walk_xy_m_per_sqrt_s``: the std grows as that times sqrt(t), as an
    unaided INS drifts) and white noise per fix (``white_xy_m``). All zero = perfect ground truth.
    The noisy pose is ``T' = [Rz(e_yaw) R | t + e]``.
    """

    sigma_xy_m: float = 0.0
    sigma_z_m: float = 0.0
    sigma_yaw_deg: float = 0.0
    tau_s: float = 30.0
    random_walk_xy_m_per_sqrt_s: float = 0.0
    white_xy_m: float = 0.0

    @property
    def enabled(self) -> bool:
        return any(getattr(self, f.name) > 0 for f in fields(self) if f.name != "tau_s")

    def validate(self, source=None, prefix="pose_error.") -> "PoseErrorModel":
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(source, prefix + f.name, f"expected a finite number >= 0, got {v!r}")
        if self.tau_s <= 0:
            raise ConfigError(source, prefix + "tau_s", f"expected a correlation time > 0 s, got {self.tau_s}")
        return self

    @classmethod
    def from_dict(cls, d, source=None, prefix="pose_error.") -> "PoseErrorModel":
        if d is None:
            return cls()
        if not isinstance(d, dict):
            raise ConfigError(source, prefix.rstrip("."), "expected a mapping of pose error parameters")
        known = {f.name for f in fields(cls)}
        for k in d:
            if k not in known:
                raise ConfigError(source, prefix + k, f"unknown field (expected one of: {', '.join(sorted(known))})")
        return cls(**d).validate(source, prefix)

    def errors(self, times: np.ndarray, seed: int) -> np.ndarray:
        """(N, 4) errors (dx, dy, dz m, dyaw rad) at increasing ``times`` (s)."""
        t = np.asarray(times, float)
        n = len(t)
        rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x67707365]))
        eps = rng.standard_normal((n, 4))
        rw = rng.standard_normal((n, 2))
        wn = rng.standard_normal((n, 2))
        sig = np.array([self.sigma_xy_m, self.sigma_xy_m, self.sigma_z_m, math.radians(self.sigma_yaw_deg)])
        e = np.zeros((n, 4))
        if n == 0:
            return e
        dt = np.diff(t, prepend=t[0])
        phi = np.exp(-np.maximum(dt, 0.0) / self.tau_s)
        e[0] = sig * eps[0]
        walk = np.zeros((n, 2))
        for k in range(1, n):
            e[k] = phi[k] * e[k - 1] + np.sqrt(1.0 - phi[k] ** 2) * sig * eps[k]
            walk[k] = walk[k - 1] + self.random_walk_xy_m_per_sqrt_s * math.sqrt(max(dt[k], 0.0)) * rw[k]
        e[:, :2] += walk + self.white_xy_m * wn
        return e

    def apply(self, poses: np.ndarray, times: np.ndarray, seed: int) -> np.ndarray:
        """Noisy copies (N, 4, 4) of true poses (N, 4, 4) at ``times`` (s)."""
        P = np.array(poses, float).reshape(-1, 4, 4)
        e = self.errors(times, seed)
        c, s = np.cos(e[:, 3]), np.sin(e[:, 3])
        Rz = np.zeros((len(P), 3, 3))
        Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s, s, c, 1.0
        P[:, :3, :3] = Rz @ P[:, :3, :3]
        P[:, :3, 3] += e[:, :3]
        return P

    def to_json(self) -> dict:
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}


# ---------------------------------------------------------------------------------------------
# object changes
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ObjectChanges:
    """How the movable objects (instances with a part in ``classes``: layers or groups, default
    vehicles and people) change: each is removed with probability ``remove_fraction``, else moved
    with probability ``move_fraction`` by up to ``move_m`` along its own x axis (a parked car
    along the curb) and turned by up to ``turn_deg``; then ``add`` new ones are placed beside
    randomly chosen existing ones (``add_gap_m`` to ``add_gap_m + add_spread_m`` ahead/behind,
    along the anchor's axis). New and moved objects keep ``clearance_m`` from the route and do
    not overlap other movable objects (bounding circles)."""

    move_fraction: float = 0.0
    move_m: float = 3.0
    turn_deg: float = 10.0
    remove_fraction: float = 0.0
    add: int = 0
    add_gap_m: float = 1.0
    add_spread_m: float = 8.0
    clearance_m: float = 2.0
    classes: tuple[str, ...] = ("vehicle", "person")

    @property
    def enabled(self) -> bool:
        return self.move_fraction > 0 or self.remove_fraction > 0 or self.add > 0

    @classmethod
    def from_dict(cls, d, source=None, prefix="objects.") -> "ObjectChanges":
        if d is None:
            return cls()
        if not isinstance(d, dict):
            raise ConfigError(source, prefix.rstrip("."), "expected a mapping (move_fraction, remove_fraction, add, ...)")
        known = {f.name for f in fields(cls)}
        for k in d:
            if k not in known:
                raise ConfigError(source, prefix + k, f"unknown field (expected one of: {', '.join(sorted(known))})")
        d = dict(d)
        if "classes" in d:
            c = d["classes"]
            if isinstance(c, str):
                c = [c]
            if not isinstance(c, (list, tuple)) or not all(isinstance(x, str) for x in c):
                raise ConfigError(source, prefix + "classes", f"expected layer or group names, got {c!r}")
            d["classes"] = tuple(c)
        for k, v in d.items():
            if k == "classes":
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(source, prefix + k, f"expected a number >= 0, got {v!r}")
            if k.endswith("_fraction") and v > 1:
                raise ConfigError(source, prefix + k, f"expected a fraction in [0, 1], got {v}")
            if k == "add" and int(v) != v:
                raise ConfigError(source, prefix + k, f"expected an integer, got {v!r}")
        if "add" in d:
            d["add"] = int(d["add"])
        return cls(**d)

    def to_json(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["classes"] = list(self.classes)
        return d


def _class_ids(scene: Scene, classes) -> set[int]:
    ids: set[int] = set()
    for name in classes:
        grp = [l.id for l in scene.layers if l.group == name]
        if grp:
            ids.update(grp)
        elif name in scene.layers:
            ids.add(scene.layers.id_of(name))
    return ids


def _radius(scene: Scene, inst: Instance) -> float:
    """Horizontal bounding radius (m) of an instance around its origin."""
    r = 0.0
    for part in scene.prefabs[inst.prefab].parts:
        T = np.diag([*inst.scale, 1.0]) @ part.transform
        v = part.mesh.vertices @ T[:3, :3].T + T[:3, 3]
        if len(v):
            r = max(r, float(np.sqrt((v[:, :2] ** 2).sum(1)).max()))
    return r


def apply_object_changes(scene: Scene, changes: ObjectChanges, seed: int, route=None) -> tuple[Scene, dict]:
    """A new scene with the movable objects changed (the input scene is not modified).

    Returns (scene, report) where the report lists removed/moved/added instance names.
    ``route`` (a :class:`~sim.capture.vehicle.Route`) keeps changed objects off the road.
    """
    new = Scene(scene.name, scene.seed, scene.layers)
    new.materials = dict(scene.materials)
    new.prefabs = dict(scene.prefabs)
    new.routes = dict(scene.routes)
    new.ground_layers = list(scene.ground_layers)
    new.source = scene.source
    new.meta = dict(scene.meta)
    report: dict[str, Any] = {"removed": [], "moved": [], "added": [], "movable": 0}
    ids = _class_ids(scene, changes.classes)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x6F626A73]))

    def movable(inst: Instance) -> bool:
        return any(scene.layers.id_of(scene.part_layer(inst, p)) in ids for p in scene.prefabs[inst.prefab].parts)

    mov_flags = [movable(i) for i in scene.instances]
    report["movable"] = int(sum(mov_flags))
    placed: list[tuple[np.ndarray, float]] = []  # (xy, radius) of kept movable objects
    # the same centres and radii as arrays, for a vectorised first pass of the overlap test
    cap = len(scene.instances) + max(0, int(changes.add))
    pxy = np.empty((cap, 2))
    prad = np.empty(cap)
    radii: dict[str, float] = {}

    def rad(inst: Instance) -> float:
        key = (inst.prefab, tuple(np.round(inst.scale, 6)))
        if key not in radii:
            radii[key] = _radius(scene, inst)
        return radii[key]

    def route_dist(xy: np.ndarray) -> float:
        return float("inf") if route is None else abs(float(route.project(xy[None])[1][0]))

    def free(xy: np.ndarray, r: float, skip: int | None = None, near=None) -> bool:
        """No overlap with other movable objects, and at least ``r + clearance_m`` from the
        route (or as far as ``near()``, where the object already stood, if that is closer;
        ``near`` is called only when needed: route distances are pure, so the answer is the
        same as comparing with ``min(r + clearance_m, near())``)."""
        n = len(placed)
        if n:
            # vectorised pass with a margin (a superset of the overlaps), then the exact scalar
            # test on those few: the same decisions as testing every pair with np.linalg.norm
            d = xy[None, :] - pxy[:n]
            near_k = np.flatnonzero(np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
                                    < (r + prad[:n]) * (1 + 1e-9) + 1e-9)
            for k in near_k.tolist():
                q, rq = placed[k]
                if k != skip and np.linalg.norm(xy - q) < r + rq:
                    return False
        d, need = route_dist(xy), r + changes.clearance_m
        if d >= need - 1e-6 or near is None:  # min(need, near) - 1e-6 <= need - 1e-6
            return d >= need - 1e-6
        return d >= min(need, near()) - 1e-6

    kept: list[Instance] = []
    anchors: list[int] = []  # indices into kept of the movable objects
    draws = []
    changed: set[int] = set()  # id() of the moved and added instances (validated when added)
    for inst, mv in zip(scene.instances, mov_flags):
        c = _copy_instance(inst)
        if not mv or not changes.enabled:
            kept.append(c)
            continue
        u_remove, u_move, shift, turn = rng.random(), rng.random(), rng.uniform(-1, 1), rng.uniform(-1, 1)
        if u_remove < changes.remove_fraction:
            report["removed"].append(inst.name)
            continue
        anchors.append(len(kept))
        placed.append((c.pose[:2, 3].copy(), rad(c)))
        pxy[len(placed) - 1], prad[len(placed) - 1] = placed[-1]
        draws.append((u_move, shift, turn))
        kept.append(c)
    for slot, (ki, (u_move, shift, turn)) in enumerate(zip(anchors, draws)):
        if u_move >= changes.move_fraction:
            continue
        c = kept[ki]
        T = c.pose.copy()
        T[:3, 3] += T[:3, 0] * (shift * changes.move_m)
        a = math.radians(turn * changes.turn_deg)
        Rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
        T[:3, :3] = Rz @ T[:3, :3]
        if free(T[:2, 3], placed[slot][1], skip=slot, near=lambda: route_dist(c.pose[:2, 3])):  # else it stays
            c.pose = T
            changed.add(id(c))
            placed[slot] = (T[:2, 3].copy(), placed[slot][1])
            pxy[slot] = placed[slot][0]
            report["moved"].append(c.name)
    anchors = [kept[k] for k in anchors]
    n_add = changes.add if anchors else 0
    if changes.add and not anchors:
        report["note"] = "no movable objects of the given classes in the scene to add copies of"
    near_anchor: dict[int, float] = {}  # route distance of each anchor (its pose is final now)

    def near_of(i: int):
        def f() -> float:
            if i not in near_anchor:
                near_anchor[i] = route_dist(anchors[i].pose[:2, 3])
            return near_anchor[i]
        return f

    for k in range(n_add):
        for _try in range(20):
            ai = int(rng.integers(len(anchors)))
            a = anchors[ai]
            r = rad(a)
            side = 1.0 if rng.random() < 0.5 else -1.0
            dist = 2 * r + changes.add_gap_m + rng.uniform(0, changes.add_spread_m)
            T = a.pose.copy()
            T[:3, 3] += T[:3, 0] * side * dist
            if free(T[:2, 3], r, near=near_of(ai)):
                name = f"{a.name}+add{k}"
                kept.append(replace(a, pose=T, scale=a.scale.copy(), name=name,
                                    part_layers=dict(a.part_layers), part_materials=dict(a.part_materials)))
                changed.add(id(kept[-1]))
                placed.append((T[:2, 3].copy(), r))
                pxy[len(placed) - 1], prad[len(placed) - 1] = placed[-1]
                report["added"].append(name)
                break
    for inst in kept:
        if id(inst) in changed or not inst.name:
            new.add_instance(inst)
        else:  # an unchanged copy of an instance ``scene`` already holds (validated there)
            new.instances.append(inst)
    return new, report


def _copy_instance(i: Instance) -> Instance:
    """``dataclasses.replace(i, pose=copy, scale=copy, part dicts copied)`` without re-running
    ``__post_init__`` (the fields of an instance are already normalized)."""
    c = object.__new__(type(i))
    c.__dict__.update(i.__dict__)
    c.pose, c.scale = i.pose.copy(), i.scale.copy()
    c.part_layers, c.part_materials = dict(i.part_layers), dict(i.part_materials)
    return c


# ---------------------------------------------------------------------------------------------
# weather
# ---------------------------------------------------------------------------------------------
def rain_noise(rain: float, base: NoiseModel | None = None) -> NoiseModel:
    """LiDAR noise for rain intensity ``rain`` in [0, 1] on top of ``base``. [ASSUMED]
    magnitudes: range sigma +2 cm, base dropout +20 %, range-dependent dropout +30 % (at max
    range) and low-intensity dropout +40 % at ``rain = 1`` (rain scatters and absorbs returns of
    far and dark targets first)."""
    if not (isinstance(rain, (int, float)) and 0.0 <= rain <= 1.0):
        raise ConfigError(None, "rain", f"expected a number in [0, 1], got {rain!r}")
    b = base or NoiseModel()
    return replace(b, range_sigma_m=b.range_sigma_m + 0.02 * rain,
                   dropout_base=min(1.0, b.dropout_base + 0.2 * rain),
                   dropout_range=min(1.0, b.dropout_range + 0.3 * rain),
                   dropout_low_intensity=min(1.0, b.dropout_low_intensity + 0.4 * rain))


# ---------------------------------------------------------------------------------------------
# traversals
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Traversal:
    """One drive of the route (see the module docstring). ``seed`` None = derived from the
    dataset seed and the traversal's index (:func:`traversal_seed`). The look: neither
    ``time_of_day`` nor ``appearance_seed`` = the neutral default; otherwise
    ``Appearance.from_seed(appearance_seed or seed, time_of_day)`` (a random time of day if None)."""

    name: str
    lane_offset_m: float = 0.0
    speed_scale: float = 1.0
    time_of_day: str | None = None
    appearance_seed: int | None = None
    objects: ObjectChanges = field(default_factory=ObjectChanges)
    rain: float = 0.0
    lidar_noise: NoiseModel | None = None
    pose_error: PoseErrorModel = field(default_factory=PoseErrorModel)
    start_m: float = 0.0
    seed: int | None = None

    def appearance(self):
        """The :class:`~sim.sensors.camera.Appearance` of this traversal."""
        from ..sensors.camera import Appearance

        if self.appearance_seed is None and self.time_of_day is None:
            return Appearance.default()
        seed = self.appearance_seed if self.appearance_seed is not None else (self.seed or 0)
        return Appearance.from_seed(int(seed), self.time_of_day)

    def noise_for(self, base: NoiseModel) -> NoiseModel:
        """The LiDAR noise model of this traversal given the sensor's own."""
        if self.lidar_noise is not None:
            return self.lidar_noise
        return rain_noise(self.rain, base) if self.rain > 0 else base

    def to_json(self) -> dict:
        return {"name": self.name, "lane_offset_m": self.lane_offset_m, "speed_scale": self.speed_scale,
                "time_of_day": self.time_of_day, "appearance_seed": self.appearance_seed,
                "objects": self.objects.to_json(), "rain": self.rain,
                "lidar_noise": None if self.lidar_noise is None else
                {f.name: getattr(self.lidar_noise, f.name) for f in fields(NoiseModel)},
                "pose_error": self.pose_error.to_json(), "start_m": self.start_m, "seed": self.seed}


def traversal_seed(dataset_seed: int, index: int) -> int:
    """The seed of traversal ``index`` of a dataset (a 32-bit integer)."""
    return int(np.random.SeedSequence([int(dataset_seed) & 0xFFFFFFFF, int(index), 0x74726176]).generate_state(1)[0])


_TRAV_KEYS = {f.name for f in fields(Traversal)}


def traversal_from_dict(d: dict, source=None, prefix="traversals[0].") -> Traversal:
    if not isinstance(d, dict) or "name" not in d:
        raise ConfigError(source, prefix.rstrip("."), "expected a mapping with at least a name")
    for k in d:
        if k not in _TRAV_KEYS:
            raise ConfigError(source, prefix + k, f"unknown field (expected one of: {', '.join(sorted(_TRAV_KEYS))})")
    name = d["name"]
    if not isinstance(name, str) or not name or any(c in name for c in "/\\ \n"):
        raise ConfigError(source, prefix + "name", f"expected a name without spaces or slashes, got {name!r}")
    kw: dict[str, Any] = {"name": name}
    for k in ("lane_offset_m", "speed_scale", "rain", "start_m"):
        if k in d:
            v = d[k]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(source, prefix + k, f"expected a number, got {v!r}")
            kw[k] = float(v)
    if kw.get("speed_scale", 1.0) <= 0:
        raise ConfigError(source, prefix + "speed_scale", f"expected > 0, got {kw['speed_scale']}")
    if not 0 <= kw.get("rain", 0.0) <= 1:
        raise ConfigError(source, prefix + "rain", f"expected a number in [0, 1], got {kw['rain']}")
    for k in ("appearance_seed", "seed"):
        if d.get(k) is not None:
            if isinstance(d[k], bool) or not isinstance(d[k], int):
                raise ConfigError(source, prefix + k, f"expected an integer, got {d[k]!r}")
            kw[k] = int(d[k])
    if d.get("time_of_day") is not None:
        from ..sensors.camera import TIMES_OF_DAY
        if d["time_of_day"] not in TIMES_OF_DAY:
            raise ConfigError(source, prefix + "time_of_day", f"expected one of {', '.join(TIMES_OF_DAY)}, got {d['time_of_day']!r}")
        kw["time_of_day"] = d["time_of_day"]
    kw["objects"] = ObjectChanges.from_dict(d.get("objects"), source, prefix + "objects.")
    kw["pose_error"] = PoseErrorModel.from_dict(d.get("pose_error"), source, prefix + "pose_error.")
    if d.get("lidar_noise") is not None:
        ln = d["lidar_noise"]
        try:
            nm = NoiseModel(**ln)
        except TypeError:
            raise ConfigError(source, prefix + "lidar_noise", f"unknown field; expected {', '.join(NoiseModel.__dataclass_fields__)}") from None
        nm.validate(source)
        kw["lidar_noise"] = nm
    return Traversal(**kw)


def traversals_from_config(items, source=None) -> list[Traversal]:
    """Traversals from a list of mappings (a placerec YAML's ``traversals:``) or of names."""
    if not isinstance(items, (list, tuple)) or not items:
        raise ConfigError(source, "traversals", "expected a non-empty list")
    out = []
    for k, d in enumerate(items):
        out.append(traversal_from_dict({"name": d} if isinstance(d, str) else d, source, f"traversals[{k}]."))
    names = [t.name for t in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(source, "traversals", f"traversal names must be unique, repeated: {', '.join(dup)}")
    return out


def default_traversals(names: list[str], seed: int = 0, *, lane_offset_max_m: float = 1.0,
                       speed_range: tuple[float, float] = (0.8, 1.2), pose_error: PoseErrorModel | None = None
                       ) -> list[Traversal]:
    """Conditions for named traversals, derived from ``seed``: the first (``train``) is the
    baseline (route centre, nominal speed, noon, scene as built); every later one gets a lane
    offset in ``+-lane_offset_max_m``, a speed scale in ``speed_range``, its own appearance seed
    (time of day cycling noon, dusk, dawn, night), 30 % of the cars/people moved, 15 % removed
    and 3 added; every second one from the third on also rain 0.5. ``pose_error`` (if given)
    applies to every traversal after the first.
    """
    if not names:
        raise ConfigError(None, "--traversals", "expected at least one traversal name")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(None, "--traversals", f"traversal names must be unique, repeated: {', '.join(dup)}")
    tods = ("noon", "dusk", "dawn", "night")
    out = []
    for k, name in enumerate(names):
        ts = traversal_seed(seed, k)
        if k == 0:
            out.append(Traversal(name=name, seed=ts))
            continue
        rng = np.random.default_rng(ts)
        out.append(Traversal(
            name=name, lane_offset_m=float(rng.uniform(-lane_offset_max_m, lane_offset_max_m)),
            speed_scale=float(rng.uniform(*speed_range)), time_of_day=tods[(k - 1) % len(tods)],
            appearance_seed=int(rng.integers(2 ** 31)),
            objects=ObjectChanges(move_fraction=0.3, remove_fraction=0.15, add=3),
            rain=0.5 if (k >= 2 and k % 2 == 0) else 0.0,
            pose_error=pose_error or PoseErrorModel(), seed=ts))
    return out
