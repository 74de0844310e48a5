"""Traversal randomizers: the per-traversal changes of :mod:`sim.capture.traversals` (objects
moved/removed/added, lane offset, speed, ground-truth pose error) drawn from samplers, so place-
recognition traversals vary through the same mechanism as everything else.

They act in ``generate-placerec`` (scope ``traversal``: one draw per traversal; applied on top of
each traversal's own conditions). ``object_changes`` also works in ``generate`` (a scene change
per iteration; with no driven route, changed objects keep clear of every route of the scene);
``traversal_drive`` and ``pose_error`` only affect driven traversals.
"""
from __future__ import annotations

from dataclasses import replace

from ..base import Randomizer, register
from ..parameters import Param


class _SceneRoutes:
    """All of a scene's route polylines, answering :meth:`sim.capture.vehicle.Route.project`'s
    lateral distance (m, unsigned: to the nearest route) -- what :func:`apply_object_changes`
    reads to keep objects off the road when no single route is driven."""

    def __init__(self, scene):
        self.scene = scene

    def project(self, xy):
        import numpy as np

        from ._util import route_distance

        xy = np.asarray(xy, float).reshape(-1, 2)
        d = np.array([route_distance(self.scene, p) for p in xy])
        return None, d


@register
class ObjectChangesR(Randomizer):
    """Parked cars and people moved (along their own axis), turned, removed and added
    (:func:`sim.capture.traversals.apply_object_changes`, seeded from this randomizer's stream)."""

    type_name = "object_changes"
    group = "traversal"
    default_scope = "traversal"
    params = {"move_fraction": Param("move_fraction", "float", {"uniform": [0.1, 0.4]}, 0, 1),
              "remove_fraction": Param("remove_fraction", "float", {"uniform": [0.05, 0.2]}, 0, 1),
              "add": Param("add", "int", {"int_range": [0, 5]}, 0, 10000),
              "move_m": Param("move_m", "float", 3.0, 0, 1000, unit="m"),
              "turn_deg": Param("turn_deg", "float", 10.0, 0, 180, unit="deg")}

    def scene(self, scene, values, rng, env):
        from ...capture.traversals import ObjectChanges, apply_object_changes

        ch = ObjectChanges(move_fraction=values["move_fraction"], remove_fraction=values["remove_fraction"],
                           add=int(values["add"]), move_m=values["move_m"], turn_deg=values["turn_deg"])
        if not ch.enabled:
            return scene, {"moved": 0, "removed": 0, "added": 0}
        route = env.get("route")
        if route is None and scene.routes:  # generate (no driven route): keep off every route of the scene
            route = _SceneRoutes(scene)
        sc, rep = apply_object_changes(scene, ch, int(rng.integers(2 ** 31)), route)
        return sc, {"moved": len(rep["moved"]), "removed": len(rep["removed"]), "added": len(rep["added"])}


@register
class TraversalDrive(Randomizer):
    """Lane offset (m, + = left, added to the traversal's) and speed scale (multiplied)."""

    type_name = "traversal_drive"
    group = "traversal"
    default_scope = "traversal"
    params = {"lane_offset_m": Param("lane_offset_m", "float", {"uniform": [-1.0, 1.0]}, -10, 10, unit="m"),
              "speed_scale": Param("speed_scale", "float", {"uniform": [0.8, 1.2]}, 0.05, 20)}

    def drive(self, trav, values, rng, env):
        return replace(trav, lane_offset_m=trav.lane_offset_m + values["lane_offset_m"],
                       speed_scale=trav.speed_scale * values["speed_scale"])


@register
class PoseError(Randomizer):
    """Ground-truth pose error (GPS/INS-like: :class:`~sim.capture.traversals.PoseErrorModel`)."""

    type_name = "pose_error"
    group = "traversal"
    default_scope = "traversal"
    params = {"sigma_xy_m": Param("sigma_xy_m", "float", {"uniform": [0.0, 1.0]}, 0, 1000, unit="m"),
              "sigma_yaw_deg": Param("sigma_yaw_deg", "float", {"uniform": [0.0, 1.0]}, 0, 360, unit="deg"),
              "tau_s": Param("tau_s", "float", 30.0, 1e-3, 1e6, unit="s")}

    def drive(self, trav, values, rng, env):
        from ...capture.traversals import PoseErrorModel

        pe = PoseErrorModel(sigma_xy_m=values["sigma_xy_m"], sigma_yaw_deg=values["sigma_yaw_deg"],
                            tau_s=values["tau_s"]).validate(self.source, f"{self.field}.")
        return replace(trav, pose_error=pe)
