"""The declared schemas of simgen's YAML files (see :mod:`sim.schema` for the spec vocabulary).

Each loader checks the raw YAML against its schema before it reads a field:

- scene files and prefab libraries (:mod:`sim.scenefile`): :data:`SCENE`, :data:`LIBRARY`;
  generator ``params`` against the generator's own signature (:func:`check_generator_params`);
- custom LiDAR files (:func:`sim.sensors.spec.spec_from_dict`): :data:`LIDAR`;
- camera specs (:func:`sim.sensors.camera.camera_from_dict`): :data:`CAMERA`;
- rig files (:mod:`sim.capture.rig`): :data:`RIG`;
- capture rules (:meth:`sim.capture.rules.CaptureRules.from_dict`): :data:`RULES`;
- a training config's streamed sim (``sim: {stream: ...}``, :mod:`sim.stream_spec`): :data:`STREAM`.

Units: metres and degrees. World coordinates and poses are bounded by
:data:`~sim.schema.MAX_COORD` (1e6 m).
"""
from __future__ import annotations

import inspect

from .errors import ConfigError
from .schema import MAX_COORD, AnyValue, Bool, Int, Map, Null, Num, OneOf, Seq, Str, check, Nullable, show

__all__ = ["SCENE", "LIBRARY", "LIDAR", "CAMERA", "RIG", "RULES", "STREAM", "check_generator_params"]

# -- building blocks ---------------------------------------------------------------------------
COORD = Num(-MAX_COORD, MAX_COORD, what="a finite coordinate (m)")
ANGLE = Num(-36000.0, 36000.0, what="a finite angle (deg)")
XYZ = Seq(COORD, length=3, what="3 finite numbers [x, y, z] within +-1e6 m")
RPY = Seq(ANGLE, length=3, what="3 finite angles [roll, pitch, yaw] (deg)")
MATRIX = Seq(Seq(Num(-MAX_COORD, MAX_COORD), length=4), length=4, what="a 4x4 matrix of finite numbers")
POS = Num(1e-6, 1e4, what="a finite number")
SCALE = OneOf((POS, Seq(POS, length=3)), what="a positive number or 3 positive numbers (at most 1e4)")
NAME = Str(nonempty=True)
NAMES = OneOf((NAME, Seq(NAME)), what="a name or a list of names")
LABEL = OneOf((Str(), Int()), what="a name (text or a whole number)")  # str() is applied
ANY_PARAM = AnyValue()

# -- scene files -------------------------------------------------------------------------------
LAYER = Map({"name": NAME, "color": Seq(Int(0, 255), length=3, what="3 integers 0-255"),
             "id": Int(1, 65535), "group": Nullable(Str()), "thing": Bool()}, required=("name",))
MATERIAL = Map({"color": Seq(Num(0.0, 1.0), min_len=3, max_len=4, what="3 or 4 numbers in [0, 1] (RGB(A))"),
                "reflectivity": Num(0.0, 1.0), "texture": Nullable(Str()),
                "texture_scale": Num(0.0, 1e6, lo_open=True)})
_MESH_SOURCE = {"mesh": Str(nonempty=True), "generator": Str(nonempty=True),
                "params": Nullable(Map(values=ANY_PARAM, what="a mapping of generator parameters"))}
PART = Map({**_MESH_SOURCE, "layer": Nullable(Str()), "material": Nullable(Str()), "position": XYZ,
            "rpy_deg": RPY, "matrix": MATRIX, "scale": SCALE})
PREFAB = Map({**_MESH_SOURCE, "layer": Nullable(Str()), "material": Nullable(Str()),
              "parts": Nullable(Map(values=Nullable(PART), what="a mapping of part name -> fields")),
              "description": Str()})
INSTANCE = Map({"prefab": NAME, "position": XYZ, "rpy_deg": RPY, "yaw_deg": ANGLE, "matrix": MATRIX,
                "scale": SCALE, "layer": Nullable(Str()), "material": Nullable(Str()),
                "part_layers": Nullable(Map(values=Str())), "part_materials": Nullable(Map(values=Str())),
                "name": LABEL, "dynamic": Bool()}, required=("prefab",))
REGION2D = Map({"box": Seq(COORD, length=4, what="[xmin, ymin, xmax, ymax] finite numbers"),
                "polygon": Seq(Seq(COORD, length=2), min_len=3, what="a list of at least 3 [x, y] points")},
               what="a region {box: [...]} or {polygon: [...]}")
SCATTER = Map({
    "prefabs": OneOf((NAME, Seq(NAME, min_len=1), Map(values=Num(0.0))),
                     what="a prefab name, a list of names or a {name: weight} mapping"),
    "count": Int(0), "region": REGION2D, "exclude": Nullable(Seq(REGION2D)),
    "min_spacing": Num(0.0, MAX_COORD), "yaw_deg": OneOf((ANGLE, Seq(ANGLE, length=2)), what="[min, max] angles (deg)"),
    "scale": OneOf((POS, Seq(POS, length=2)), what="[min, max] positive numbers"), "z": COORD, "seed": Int(),
    "layer": Nullable(Str()), "material": Nullable(Str()), "dynamic": Bool(), "max_attempts": Int(1, 1e8),
}, required=("prefabs", "count", "region"))
_DEFS = {"layers": Nullable(Seq(LAYER)), "materials": Nullable(Map(values=MATERIAL)),
         "prefabs": Nullable(Map(values=PREFAB)), "description": Str()}
LIBRARY = Map(dict(_DEFS), what="a mapping with layers, materials, prefabs")
SCENE = Map({
    **_DEFS, "name": LABEL, "seed": Int(), "library": OneOf((Str(choices=("builtin", "none")), Seq(Str()), Null(), Bool()),
                                                           what="'builtin', 'none' or a list of files"),
    "instances": Nullable(Seq(INSTANCE)), "scatter": Nullable(Seq(SCATTER)),
    "routes": Nullable(Map(values=Seq(Seq(COORD, min_len=2, max_len=3), min_len=2,
                                      what="a list of at least 2 [x, y] or [x, y, z] points"))),
    "ground_layers": Seq(Str()),
}, what="a mapping (a scene file)")

# -- sensors -----------------------------------------------------------------------------------
NOISE = Map({"range_sigma_m": Num(0.0, 100.0), "dropout_base": Num(0.0, 1.0), "dropout_range": Num(0.0, 1.0),
             "dropout_low_intensity": Num(0.0, 1.0), "range_sigma_per_m": Num(0.0, 1.0),
             "range_sigma_footprint_rad": Num(0.0, 1.0), "detection_range_m": Num(0.0, 1e5),
             "detection_steepness": Num(0.1, 50.0)})
ELEV = Num(-90.0, 90.0, what="a finite elevation (deg)")
LIDAR = Map({
    "name": LABEL, "source": Str(), "base": Str(),
    "elevation_deg": Seq(ELEV, min_len=1, what="a non-empty list of beam elevations in [-90, 90] (deg)"),
    "beams": Map({"min_deg": ELEV, "max_deg": ELEV, "count": Int(1)}, required=("min_deg", "max_deg", "count")),
    "azimuth_offset_deg": Nullable(Seq(Num(-360.0, 360.0))), "columns": Int(1),
    "azimuth": Nullable(Map({"fov_deg": Num(0.0, 360.0, lo_open=True), "resolution_deg": Num(1e-4, 360.0),
                             "start_deg": Num(-720.0, 720.0)})),
    "min_range": Num(0.0, 1e5), "max_range": Num(0.0, 1e5, lo_open=True), "rate_hz": Num(0.0, 1e4, lo_open=True),
    "beam_origin_offset_m": Num(-10.0, 10.0), "lidar_to_sensor": Nullable(Seq(Num(-MAX_COORD, MAX_COORD), length=16)),
    "attenuation_per_m": Num(0.0, 10.0), "noise": Nullable(NOISE), "column_shift": Nullable(Seq(Int(-1e7, 1e7))),
}, what="a mapping of sensor fields")
CAMERA = Map({
    "name": Str(), "source": Str(), "base": Str(), "width": Int(1, 8192), "height": Int(1, 8192),
    "fovy_deg": Nullable(Num(0.0, 180.0, lo_open=True, hi_open=True)),
    "fx": Nullable(Num(0.0, 1e8, lo_open=True)), "fy": Nullable(Num(0.0, 1e8, lo_open=True)),
    "cx": Nullable(Num(-1e5, 1e5)), "cy": Nullable(Num(-1e5, 1e5)),
    "near": Num(0.0, 1e6, lo_open=True), "far": Num(0.0, 1e9, lo_open=True),
    "labels": Str(choices=("render", "raycast")),
}, what="a mapping of camera fields")

# -- rigs --------------------------------------------------------------------------------------
RIG_SENSOR = Map({
    "name": AnyValue(), "type": Str(choices=("lidar", "camera")), "preset": Str(nonempty=True),
    "options": Nullable(Map(values=OneOf((Num(), Str(), Bool())))),
    "noise": OneOf((Bool(), NOISE), what="true/false (the preset's noise model) or a noise mapping"),
    "spec": Nullable(Map(values=ANY_PARAM)), "file": Str(nonempty=True), "xyz": XYZ, "rpy_deg": RPY,
    "matrix": Nullable(MATRIX), "outputs": Nullable(Seq(Str(), min_len=1)), "motion_distortion": Bool(),
    "labels": Str(choices=("render", "raycast")),
}, what="a mapping with name, preset|spec|file, xyz, rpy_deg")
# each sensor is checked against RIG_SENSOR under its name (sensors.NAME.field) by sim.capture.rig
RIG = Map({"name": LABEL, "description": Str(), "sensors": Seq(AnyValue(), min_len=1, what="a non-empty list of sensors"),
           "vehicle": Nullable(Map(values=OneOf((Num(), Str(), Bool()))))},
          required=("sensors",), what="a mapping with sensors: [...]")

# -- capture rules -----------------------------------------------------------------------------
PAIR = Seq(Num(-MAX_COORD, MAX_COORD), length=2, what="[min, max] finite numbers")
FRACTION = Nullable(Num(0.0, 1.0))
RULES = Map({
    "region": Nullable(Map({"x": Nullable(PAIR), "y": Nullable(PAIR), "z": Nullable(PAIR),
                            "box": Seq(COORD, length=4, what="[xmin, ymin, xmax, ymax] finite numbers"),
                            "polygon": Seq(Seq(COORD, length=2), min_len=3, what="a list of at least 3 [x, y] points")})),
    "roll_deg": Nullable(PAIR), "pitch_deg": Nullable(PAIR), "yaw_deg": Nullable(PAIR),
    "height_min": Nullable(Num(-MAX_COORD, MAX_COORD)), "height_max": Nullable(Num(-MAX_COORD, MAX_COORD)),
    "clearance_min": Nullable(Num(0.0, 1e4)), "ground_layers": Nullable(NAMES),
    "max_attempts": Nullable(Int(1, 1e7)), "batch": Nullable(Int(1, 100000)),
    "max_sky_fraction": FRACTION, "max_layer_fraction": FRACTION, "min_target_fraction": FRACTION,
    "min_distinct_layers": Nullable(Int(0, 65535)), "target_layers": Nullable(NAMES),
    "view": Nullable(Map({"width": Nullable(Int(1, 512)), "height": Nullable(Int(1, 512)),
                          "fovy_deg": Nullable(Num(1.0, 179.0)), "max_distance": Nullable(Num(1e-3, 1e7))})),
}, what="a mapping of capture rules")


MAX_LAPS = 1e6  # laps of a drive: a training config's sim.laps and generate's --laps

# -- streamed sim in training configs (sim.stream_spec; a trainer's ``sim:`` section) ------------
STREAM = Map({
    "stream": OneOf((Str(nonempty=True), Map(values=AnyValue())),
                    what="a scenario: a built-in name, a scenario file or a mapping"),
    "share": Num(0.0, 1.0), "mode": Str(choices=("random", "drive")), "scene": Nullable(Str(nonempty=True)),
    "rig": Nullable(Str(nonempty=True)), "frames": Nullable(Int(1, 1e9)), "seed": Int(0, 2 ** 32 - 1), "scene_seed": Int(),
    "rules": Nullable(Str(nonempty=True)), "route": Nullable(Str(nonempty=True)),
    "capture": Nullable(Map({"mode": Str(choices=("time", "distance")), "interval": Num(0.0, 1e6, lo_open=True),
                             "offset": Num(0.0, 1e6)})),
    "laps": Num(0.0, MAX_LAPS, lo_open=True), "disable": Nullable(NAMES), "frames_per_iteration": Nullable(Int(1, 1e9)),
    "backend": Str(choices=("auto", "warp", "embree")), "batch": Int(1, 4096), "group": Int(1, 4096),
    "block": Int(1, 4096), "workers": Int(0, 256), "prefetch": Int(1, 64),
}, required=("stream",), what="a mapping {stream: SCENARIO, share, mode, rig, seed, ...}")

# -- generator parameters ----------------------------------------------------------------------
MAX_GRID_CELLS = 4_000_000      # terrain / ground tiles: (size / cell)^2
_INT_CAPS = {"subdivisions": 6, "detail": 4, "octaves": 12}
_NESTED = Seq(AnyValue())


_TREE_LEAF = Num(-MAX_COORD, MAX_COORD, what="a finite number (nested lists of numbers)")


def _finite_tree(v, src, path, top: bool = True) -> None:
    """Nested lists of finite numbers (a generator's point-list parameters); null at the top."""
    if v is None and top:
        return
    if isinstance(v, (list, tuple)):
        for k, x in enumerate(v):
            _finite_tree(x, src, f"{path}[{k}]", False)
    else:
        check(v, _TREE_LEAF, src, path)


def _param_spec(name: str, p: inspect.Parameter):
    ann, d = p.annotation, p.default
    if ann in ("bool", bool) or isinstance(d, bool):
        return Bool()
    if ann in ("int", int) or (isinstance(d, int) and not isinstance(d, bool)):
        return Int(0, _INT_CAPS.get(name, 1000))
    if ann in ("float", float) or isinstance(d, float):
        if name.endswith("_deg"):
            return Num(-360.0, 360.0, what="a finite angle (deg)")
        if isinstance(d, (int, float)) and d > 0:
            return Num(1e-6, MAX_COORD, what="a finite length (m)")
        return Num(-MAX_COORD, MAX_COORD)
    if ann in ("str", str) or isinstance(d, str):
        return Str()
    if isinstance(d, tuple) and d and all(isinstance(x, (int, float)) for x in d):
        return Seq(Num(1e-6, MAX_COORD), length=len(d),
                   what=f"a list of {len(d)} positive numbers (m)")
    return None  # free-form (lists of points, None defaults): finite numbers only


def check_generator_params(name: str, fn, params: dict, src, path: str) -> None:
    """Check ``params`` of generator ``name`` against its signature: known names, types from the
    defaults and annotations (sizes > 0, counts >= 0), finite numbers, and grid sizes."""
    check(params, Map(values=ANY_PARAM), src, path)
    sig = inspect.signature(fn)
    known = {k: p for k, p in list(sig.parameters.items())[1:]}
    for k, v in params.items():
        fld = f"{path}.{k}"
        if k == "seed":
            check(v, Int(), src, fld)
            continue
        if k not in known:
            raise ConfigError(src, fld, f"expected a parameter of generator '{name}' "
                              f"({', '.join(known) or 'none'}), got an unknown parameter '{k}'")
        spec = _param_spec(k, known[k])
        if spec is None:
            _finite_tree(v, src, fld)
        else:
            check(v, spec, src, fld)
    if "cell" in known:
        size = params.get("size", known["size"].default if "size" in known else None)
        cell = params.get("cell", known["cell"].default)
        try:
            cells = float(size[0]) * float(size[1]) / float(cell) ** 2
        except ZeroDivisionError:
            cells = float("inf")
        except (TypeError, ValueError, IndexError):
            cells = 0.0
        if cells > MAX_GRID_CELLS:
            raise ConfigError(src, f"{path}.cell", f"expected a cell giving at most {MAX_GRID_CELLS:,} grid cells "
                              f"over size {show(list(size))}, got {show(cell)} ({cells:.3g} cells)")
