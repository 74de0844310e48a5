"""Scene and prefab-library YAML files -> :class:`~sim.scene.Scene`.

A scene file (see README "Scene files")::

    name: yard
    seed: 0                      # scene seed; scatter rngs derive from it
    library: builtin             # builtin (default) | none | [list of prefab-library YAML files]
    layers: [{name: puddle, color: [40, 40, 200], group: null, thing: false}]   # thing: boxes (default true)
    materials: {steel: {color: [0.6, 0.6, 0.65], reflectivity: 0.8, texture: null}}
    prefabs:                     # same format as a library file's prefabs
      crate: {mesh: meshes/crate.obj, layer: crate, material: wood}
      lamp:
        layer: pole
        parts:
          post: {generator: cylinder, params: {radius: 0.08, height: 4}}
          light: {generator: box, params: {size: [0.4, 0.4, 0.2]}, position: [0, 0, 4], layer: sign}
    instances:
      - {prefab: crate, position: [1, 2, 0], rpy_deg: [0, 0, 30], scale: 1.5, layer: machine}
      - {prefab: lamp, matrix: [[1,0,0,5],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}
    scatter:
      - prefabs: {tree_oak: 2, tree_pine: 1}   # or a list (equal weights)
        count: 30
        region: {box: [-50, -50, 50, 50]}     # or {polygon: [[x, y], ...]}
        exclude: [{box: [-5, -60, 5, 60]}]
        min_spacing: 4.0
        yaw_deg: [0, 360]
        scale: [0.8, 1.2]
        z: 0.0
        seed: 7
    routes: {loop: [[x, y, z], ...]}

A prefab takes its mesh from ``mesh`` (a file, relative to the YAML file; ``assets:`` prefix
means the built-in assets folder) or ``generator`` + ``params``; ``parts`` either refine the
parts that source produced (by name) or define parts with their own mesh/generator and pose.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .assets import assets_dir, generate, load_mesh_file
from .errors import ConfigError
from .layers import LayerTable
from .schema import check
from .scene import Instance, Material, Part, Prefab, Scene
from .transforms import pose_matrix
from .yamlio import read_yaml

_SCENE_KEYS = {"name", "seed", "library", "layers", "materials", "prefabs", "instances", "scatter",
               "routes", "ground_layers", "description"}
_PREFAB_KEYS = {"mesh", "generator", "params", "layer", "material", "parts", "description"}
_PART_KEYS = {"mesh", "generator", "params", "layer", "material", "position", "rpy_deg", "matrix", "scale"}
_INSTANCE_KEYS = {"prefab", "position", "rpy_deg", "yaw_deg", "matrix", "scale", "layer", "material",
                  "part_layers", "part_materials", "name", "dynamic"}
_SCATTER_KEYS = {"prefabs", "count", "region", "exclude", "min_spacing", "yaw_deg", "scale", "z",
                 "seed", "layer", "material", "dynamic", "max_attempts"}


def _check_keys(d, allowed, source, field):
    if not isinstance(d, dict):
        raise ConfigError(source, field, f"expected a mapping, got {type(d).__name__}")
    for k in d:
        if k not in allowed:
            raise ConfigError(source, f"{field}.{k}" if field else str(k),
                              f"unknown field (expected one of: {', '.join(sorted(allowed))})")


def _floats(v, n, source, field) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigError(source, field, f"expected {n} numbers, got {v!r}") from None
    if a.size != n:
        raise ConfigError(source, field, f"expected {n} numbers, got {a.size}")
    if not np.all(np.isfinite(a)):
        raise ConfigError(source, field, f"expected finite numbers, got {v!r}")
    return a


def _pose_of(d: dict, source, field, allow_yaw=True) -> np.ndarray:
    if "matrix" in d:
        try:
            M = np.asarray(d["matrix"], dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(source, f"{field}.matrix", "expected a 4x4 list of numbers") from None
        if M.shape != (4, 4):
            raise ConfigError(source, f"{field}.matrix", f"expected a 4x4 matrix, got shape {M.shape}")
        if not np.all(np.isfinite(M)):
            raise ConfigError(source, f"{field}.matrix", "expected finite numbers, got NaN or infinity")
        R = M[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
            raise ConfigError(source, f"{field}.matrix", "expected a rigid matrix (a proper rotation; use scale for scaling), got another 3x3 part")
        return M
    xyz = _floats(d.get("position", [0, 0, 0]), 3, source, f"{field}.position")
    if "rpy_deg" in d:
        rpy = _floats(d["rpy_deg"], 3, source, f"{field}.rpy_deg")
    elif allow_yaw and "yaw_deg" in d:
        rpy = np.array([0.0, 0.0, _floats(d["yaw_deg"], 1, source, f"{field}.yaw_deg")[0]])
    else:
        rpy = np.zeros(3)
    return pose_matrix(xyz, rpy)


def _scale_of(v, source, field) -> np.ndarray:
    a = np.asarray(v, dtype=float) if not isinstance(v, (str, dict)) else None
    if a is None or a.size not in (1, 3) or not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise ConfigError(source, field, f"expected a positive number or 3 positive numbers, got {v!r}")
    return np.full(3, float(a.reshape(-1)[0])) if a.size == 1 else a.reshape(3)


def _resolve_path(p: str, base: Path) -> Path:
    if p.startswith("assets:"):
        return assets_dir() / p[len("assets:"):].lstrip("/")
    q = Path(p)
    return q if q.is_absolute() else base / q


def _mesh_source(d: dict, base: Path, source, field) -> dict | None:
    if "mesh" in d and "generator" in d:
        raise ConfigError(source, field, "expected either 'mesh' or 'generator', got both")
    if "mesh" in d:
        if not isinstance(d["mesh"], str):
            raise ConfigError(source, f"{field}.mesh", f"expected a file path, got {d['mesh']!r}")
        return load_mesh_file(_resolve_path(d["mesh"], base), source=source, field=f"{field}.mesh")
    if "generator" in d:
        params = d.get("params") or {}
        if not isinstance(params, dict):
            raise ConfigError(source, f"{field}.params", "expected a mapping")
        from .assets import generators
        from .schemas import check_generator_params

        gens = generators()
        if str(d["generator"]) in gens:
            check_generator_params(str(d["generator"]), gens[str(d["generator"])], params, source, f"{field}.params")
        return generate(str(d["generator"]), params, source=source, field=f"{field}.generator")
    if "params" in d:
        raise ConfigError(source, f"{field}.params", "expected a 'generator' with 'params', got none")
    return None


def parse_material(name: str, d, source) -> Material:
    field = f"materials.{name}"
    _check_keys(d, {"color", "reflectivity", "texture", "texture_scale"}, source, field)
    try:
        return Material(name, tuple(d.get("color", (0.7, 0.7, 0.7, 1.0))), d.get("reflectivity", 0.5),
                        d.get("texture"), float(d.get("texture_scale", 1.0)))
    except ConfigError as e:
        raise ConfigError(source, e.field, e.problem) from None
    except (TypeError, ValueError) as e:
        raise ConfigError(source, field, f"bad material: {e}") from None


def parse_prefab(name: str, d, base: Path, source) -> Prefab:
    field = f"prefabs.{name}"
    _check_keys(d, _PREFAB_KEYS, source, field)
    meshes = _mesh_source(d, base, source, field) or {}
    parts_spec = d.get("parts") or {}
    if not isinstance(parts_spec, dict):
        raise ConfigError(source, f"{field}.parts", "expected a mapping of part name -> fields")
    parts: list[Part] = []
    for pname, m in meshes.items():
        spec = parts_spec.get(pname, {}) or {}
        _check_keys(spec, _PART_KEYS, source, f"{field}.parts.{pname}")
        parts.append(Part(pname, m, _part_transform(spec, source, f"{field}.parts.{pname}"),
                          spec.get("layer"), spec.get("material")))
    for pname, spec in parts_spec.items():
        if pname in meshes:
            continue
        spec = spec or {}
        _check_keys(spec, _PART_KEYS, source, f"{field}.parts.{pname}")
        own = _mesh_source(spec, base, source, f"{field}.parts.{pname}")
        if own is None:
            have = ", ".join(meshes) or "none"
            raise ConfigError(source, f"{field}.parts.{pname}",
                              f"part has no mesh/generator and the prefab's source has no part of that name (parts: {have})")
        T = _part_transform(spec, source, f"{field}.parts.{pname}")
        for sub, m in own.items():
            parts.append(Part(pname if len(own) == 1 else f"{pname}.{sub}", m, T,
                              spec.get("layer"), spec.get("material")))
    if not parts:
        raise ConfigError(source, field, "expected 'mesh', 'generator' or 'parts' (some geometry), got none")
    return Prefab(name, parts, d.get("layer"), d.get("material"), source or "")


def _part_transform(spec: dict, source, field) -> np.ndarray:
    T = _pose_of(spec, source, field, allow_yaw=False)
    if "scale" in spec:
        T = T @ np.diag([*_scale_of(spec["scale"], source, f"{field}.scale"), 1.0])
    return T


def load_library(scene: Scene, path: Path) -> None:
    """Add the layers, materials and prefabs of a prefab-library YAML file to ``scene``."""
    from .schemas import LIBRARY

    data = read_yaml(path) or {}
    check(data, LIBRARY, str(path))
    _apply_defs(scene, data, Path(path).parent, str(path))


def _apply_defs(scene: Scene, data: dict, base: Path, source: str) -> None:
    for k, row in enumerate(data.get("layers") or []):
        _check_keys(row, {"name", "color", "id", "group", "thing"}, source, f"layers[{k}]")
        scene.layers.add(row.get("name"), row.get("color"), row.get("id"), row.get("group"),
                         source=source, field=f"layers[{k}]", thing=row.get("thing"))
    mats = data.get("materials") or {}
    _check_keys(mats, set(mats), source, "materials")
    for name, d in mats.items():
        scene.add_material(parse_material(name, d, source))
    prefabs = data.get("prefabs") or {}
    _check_keys(prefabs, set(prefabs), source, "prefabs")
    for name, d in prefabs.items():
        pf = parse_prefab(name, d, base, source)
        try:
            scene.add_prefab(pf)
        except ConfigError as e:
            raise ConfigError(source, e.field, e.problem) from None


def builtin_library_files() -> list[Path]:
    d = assets_dir() / "prefabs"
    return sorted(d.glob("*.yaml")) if d.is_dir() else []


def load_builtin_library(scene: Scene) -> Scene:
    for f in builtin_library_files():
        load_library(scene, f)
    return scene


def load_scene_file(path: str | Path, seed: int | None = None) -> Scene:
    """Build a :class:`Scene` from a scene YAML file. ``seed`` overrides the file's ``seed``."""
    path = Path(path)
    source = str(path)
    from .schemas import SCENE

    data = read_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError(source, None, f"expected a mapping at the top level of a scene file, got {type(data).__name__}")
    check(data, SCENE, source)
    s = data.get("seed", 0) if seed is None else seed
    if not isinstance(s, int) or isinstance(s, bool):
        raise ConfigError(source, "seed", f"expected an integer, got {s!r}")
    scene = Scene(str(data.get("name", path.stem)), s, LayerTable.builtin())
    scene.source = source
    lib = data.get("library", "builtin")
    if lib == "builtin":
        load_builtin_library(scene)
    elif isinstance(lib, list):
        for k, f in enumerate(lib):
            load_library(scene, _resolve_path(str(f), path.parent))
    elif lib not in ("none", None, False):
        raise ConfigError(source, "library", f"expected 'builtin', 'none' or a list of files, got {lib!r}")
    _apply_defs(scene, data, path.parent, source)
    if "ground_layers" in data:
        gl = data["ground_layers"]
        if not isinstance(gl, list):
            raise ConfigError(source, "ground_layers", "expected a list of layer names")
        for k, n in enumerate(gl):
            scene.layers.id_of(n, source=source, field=f"ground_layers[{k}]")
        scene.ground_layers = list(gl)
    for k, d in enumerate(data.get("instances") or []):
        add_instance_from_dict(scene, d, source, f"instances[{k}]")
    for k, d in enumerate(data.get("scatter") or []):
        scatter(scene, d, source=source, field=f"scatter[{k}]", index=k)
    _check_unique_names(scene, data, source)
    routes = data.get("routes") or {}
    _check_keys(routes, set(routes), source, "routes")
    for name, pts in routes.items():
        try:
            a = np.asarray(pts, float)
        except (TypeError, ValueError):
            a = np.zeros((0,))
        if a.ndim != 2 or a.shape[1] not in (2, 3) or len(a) < 2 or not np.all(np.isfinite(a)):
            raise ConfigError(source, f"routes.{name}", "expected a list of at least 2 [x, y] or [x, y, z] points")
        if a.shape[1] == 2:
            a = np.hstack([a, np.zeros((len(a), 1))])
        scene.routes[name] = a
    return scene


def _check_unique_names(scene: Scene, data: dict, source) -> None:
    """Instance names given in the file must differ from each other and from generated names."""
    from collections import Counter

    uses = Counter(inst.name for inst in scene.instances)
    for k, d in enumerate(data.get("instances") or []):
        name = d.get("name")
        if name is None or name == "":
            continue
        name = str(name)
        if uses[name] > 1:
            raise ConfigError(source, f"instances[{k}].name", f"expected a name used by one instance only, got "
                              f"'{name}' ({uses[name]} instances have it)")


def add_instance_from_dict(scene: Scene, d, source, field) -> int:
    _check_keys(d, _INSTANCE_KEYS, source, field)
    if "prefab" not in d:
        raise ConfigError(source, f"{field}.prefab", "expected a value (required), got none")
    for key in ("part_layers", "part_materials"):
        if key in d and not isinstance(d[key], dict):
            raise ConfigError(source, f"{field}.{key}", "expected a mapping of part name -> name")
    inst = Instance(
        prefab=str(d["prefab"]), pose=_pose_of(d, source, field),
        scale=_scale_of(d.get("scale", 1.0), source, f"{field}.scale"),
        layer=d.get("layer"), material=d.get("material"),
        part_layers=dict(d.get("part_layers") or {}), part_materials=dict(d.get("part_materials") or {}),
        name=str(d.get("name", "")), dynamic=bool(d.get("dynamic", False)),
    )
    return scene.add_instance(inst, source=source, field=field)


# -- scatter ----------------------------------------------------------------------------------
def _region(d, source, field):
    """(bbox, contains(xy)->bool mask) of a {box: [...]} or {polygon: [...]} region."""
    _check_keys(d, {"box", "polygon"}, source, field)
    if "box" in d:
        b = _floats(d["box"], 4, source, f"{field}.box")
        if b[0] >= b[2] or b[1] >= b[3]:
            raise ConfigError(source, f"{field}.box", "expected [xmin, ymin, xmax, ymax] with min < max")
        return b, lambda xy: (xy[:, 0] >= b[0]) & (xy[:, 0] <= b[2]) & (xy[:, 1] >= b[1]) & (xy[:, 1] <= b[3])
    if "polygon" in d:
        try:
            P = np.asarray(d["polygon"], float)
        except (TypeError, ValueError):
            P = np.zeros(0)
        if P.ndim != 2 or P.shape[1] != 2 or len(P) < 3 or not np.all(np.isfinite(P)):
            raise ConfigError(source, f"{field}.polygon", "expected at least 3 [x, y] points")
        from matplotlib.path import Path as MplPath

        mp = MplPath(P)
        return (np.array([*P.min(0), *P.max(0)]), lambda xy: mp.contains_points(xy))
    raise ConfigError(source, field, "expected 'box' or 'polygon'")


def _range_of(v, default, source, field, positive=False) -> tuple[float, float]:
    if v is None:
        return default
    a = np.asarray(v, float).reshape(-1) if not isinstance(v, (str, dict)) else np.zeros(0)
    if a.size == 1:
        a = np.array([a[0], a[0]])
    if a.size != 2 or not np.all(np.isfinite(a)) or a[0] > a[1] or (positive and a[0] <= 0):
        raise ConfigError(source, field, f"expected [min, max] with min <= max{' > 0' if positive else ''}, got {v!r}")
    return float(a[0]), float(a[1])


def scatter(scene: Scene, d: dict, *, source=None, field="scatter", index: int = 0) -> list[int]:
    """Place ``count`` random instances in a region with a minimum spacing (rejection sampling).

    The rng is seeded from (scene seed, scatter seed or index), so the same scene seed gives the
    same placement. Spacing is also kept to instances placed by earlier scatters of the scene.
    Returns the new instance ids.
    """
    from .schemas import SCATTER

    _check_keys(d, _SCATTER_KEYS, source, field)
    check(d, SCATTER, source, field)
    choices = d.get("prefabs")
    if isinstance(choices, dict):
        names, weights = list(choices), np.asarray(list(choices.values()), float)
    elif isinstance(choices, list) and choices:
        names, weights = [str(c) for c in choices], np.ones(len(choices))
    elif isinstance(choices, str):
        names, weights = [choices], np.ones(1)
    else:
        raise ConfigError(source, f"{field}.prefabs", "expected a prefab name, a list or a {name: weight} mapping")
    for n in names:
        if n not in scene.prefabs:
            raise ConfigError(source, f"{field}.prefabs", f"expected a known prefab ({', '.join(sorted(scene.prefabs)) or 'none'}), got unknown prefab '{n}'")
    if np.any(weights < 0) or weights.sum() <= 0 or not np.all(np.isfinite(weights)):
        raise ConfigError(source, f"{field}.prefabs", f"expected weights >= 0 with a positive sum, got {weights.tolist()}")
    count = d.get("count")
    if not isinstance(count, int) or isinstance(count, bool) or count < 0:
        raise ConfigError(source, f"{field}.count", f"expected an integer >= 0, got {count!r}")
    if "region" not in d:
        raise ConfigError(source, f"{field}.region", "expected a value (required), got none")
    bbox, inside = _region(d["region"], source, f"{field}.region")
    excludes = [_region(e, source, f"{field}.exclude[{k}]")[1] for k, e in enumerate(d.get("exclude") or [])]
    spacing = float(d.get("min_spacing", 0.0))
    if not np.isfinite(spacing) or spacing < 0:
        raise ConfigError(source, f"{field}.min_spacing", f"expected a number >= 0, got {d.get('min_spacing')!r}")
    yaw = _range_of(d.get("yaw_deg"), (0.0, 360.0), source, f"{field}.yaw_deg")
    scl = _range_of(d.get("scale"), (1.0, 1.0), source, f"{field}.scale", positive=True)
    z = float(d.get("z", 0.0))
    seed = d.get("seed", index)
    if not isinstance(seed, int) or isinstance(seed, bool):
        raise ConfigError(source, f"{field}.seed", f"expected an integer, got {seed!r}")
    _check_scatter_budget(scene, names, count, d["region"], bbox, spacing, source, field)
    rng = np.random.default_rng([scene.seed & 0xFFFFFFFF, 7919, seed & 0xFFFFFFFF])
    max_attempts = int(d.get("max_attempts", max(1000, 50 * count)))
    existing = _scattered_xy(scene)
    grid = _SpacingGrid(spacing, existing)
    placed: list[np.ndarray] = []
    ids: list[int] = []
    attempts = 0
    stalled = 0   # attempts since the last placement: a full region stops early
    probs = weights / weights.sum()
    batch = 256
    while len(ids) < count and attempts < max_attempts and stalled < STALL_ATTEMPTS:
        xy = rng.uniform(bbox[:2], bbox[2:], size=(batch, 2))
        k = rng.choice(len(names), size=batch, p=probs)
        yaws = rng.uniform(*yaw, size=batch)
        scales = rng.uniform(*scl, size=batch)
        ok = inside(xy)
        for ex in excludes:
            ok &= ~ex(xy)
        for j in range(batch):
            if len(ids) >= count or attempts >= max_attempts or stalled >= STALL_ATTEMPTS:
                break
            attempts += 1
            stalled += 1
            if not ok[j]:
                continue
            if spacing > 0 and grid.too_close(xy[j]):
                continue
            stalled = 0
            grid.add(xy[j])
            placed.append(xy[j][None])
            inst = Instance(names[k[j]], pose_matrix((xy[j, 0], xy[j, 1], z), (0.0, 0.0, yaws[j])),
                            scale=scales[j], layer=d.get("layer"), material=d.get("material"),
                            dynamic=bool(d.get("dynamic", False)))
            inst.name = f"{names[k[j]]}_s{index}_{len(ids)}"
            ids.append(scene.add_instance(inst, source=source, field=field))
    if len(ids) < count:
        why = (f"{attempts} attempts" if stalled < STALL_ATTEMPTS
               else f"{attempts} attempts, the last {STALL_ATTEMPTS} without a free spot")
        raise ConfigError(source, f"{field}.count",
                          f"expected a count that fits the region at min_spacing {spacing:g} m, got {count}: "
                          f"only {len(ids)} fit in {why}")
    scene.meta.setdefault("scattered_xy", []).extend(np.vstack(placed).tolist() if placed else [])
    return ids


STALL_ATTEMPTS = 200_000


class _SpacingGrid:
    """Points in square cells of side ``spacing``: "is any point closer than spacing?" looks at
    the 5 x 5 cells around a candidate only (the same squared-distance test as against all points)."""

    def __init__(self, spacing: float, pts: np.ndarray):
        self.s = float(spacing)
        self.cell = max(self.s, 1e-6)  # cells no smaller than a micrometre (p / cell stays finite)
        self.cells: dict[tuple[int, int], list[np.ndarray]] = {}
        if self.s > 0:
            for p in pts:
                self.add(p)

    def _key(self, p) -> tuple[int, int]:
        return (int(np.floor(p[0] / self.cell)), int(np.floor(p[1] / self.cell)))

    def add(self, p: np.ndarray) -> None:
        if self.s > 0:
            self.cells.setdefault(self._key(p), []).append(np.asarray(p, float))

    def too_close(self, p: np.ndarray) -> bool:
        cx, cy = self._key(p)
        near = [q for dx in range(-2, 3) for dy in range(-2, 3) for q in self.cells.get((cx + dx, cy + dy), ())]
        if not near:
            return False
        return bool(np.min(np.sum((np.asarray(near) - p) ** 2, axis=1)) < self.s * self.s)


def _region_area_perimeter(region: dict, bbox) -> tuple[float, float]:
    """Area (m^2) and perimeter (m) of the convex hull of a scatter region."""
    if "polygon" in region:
        from scipy.spatial import ConvexHull, QhullError

        try:
            h = ConvexHull(np.asarray(region["polygon"], float))
            return float(h.volume), float(h.area)
        except (QhullError, ValueError):
            return 0.0, 0.0
    w, h = float(bbox[2] - bbox[0]), float(bbox[3] - bbox[1])
    return w * h, 2 * (w + h)


def max_points_at_spacing(area: float, perimeter: float, spacing: float) -> float:
    """Oler's bound: at most 2A/(sqrt(3) s^2) + P/(2s) + 1 points with pairwise distances >= s
    fit in a convex region of area A and perimeter P (an upper bound, reached by a hexagonal grid)."""
    if spacing <= 0:
        return float("inf")
    with np.errstate(divide="ignore", over="ignore"):
        return float(2.0 * area / (np.sqrt(3.0) * np.float64(spacing) ** 2) + perimeter / (2.0 * np.float64(spacing)) + 1.0)


def _check_scatter_budget(scene: Scene, names, count: int, region: dict, bbox, spacing: float, source, field) -> None:
    """Refuse, before placing anything, a count that cannot fit the region at min_spacing or
    whose instances and triangles would not fit in memory (:mod:`sim.budget`)."""
    from .budget import BYTES_PER_FACE, BYTES_PER_INSTANCE, check_memory, fmt_bytes

    area, perim = _region_area_perimeter(region, bbox)
    most = max_points_at_spacing(area, perim, spacing)
    if count > most:
        raise ConfigError(source, f"{field}.count",
                          f"expected at most {int(most)} instances (the most that fit {area:.4g} m^2 at min_spacing "
                          f"{spacing:g} m), got {count}")
    faces = max(scene.prefabs[n].n_faces for n in names)
    est = count * (BYTES_PER_INSTANCE + BYTES_PER_FACE * faces)
    check_memory(est, source, f"{field}.count", "a count whose instances fit", f"{count} instances of up to "
                 f"{faces} triangles ({fmt_bytes(BYTES_PER_INSTANCE + BYTES_PER_FACE * faces)} each)")


def _scattered_xy(scene: Scene) -> np.ndarray:
    return np.asarray(scene.meta.get("scattered_xy", []), float).reshape(-1, 2)
