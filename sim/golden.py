"""Golden panoramas: small committed ray-cast results that pin the ray caster's output.

The case table :data:`CASES` lists every golden: a LiDAR preset (at a reduced column count to keep
the files small), a fixed scene and a fixed world_from_sensor pose. Each golden is a compressed
``tests/golden/<case>.npz`` holding ``range`` (float32 m, 0 = no return), ``intensity``
(float32), ``label`` (uint16), ``instance`` (uint32), ``pose`` (4x4) and ``meta`` (JSON text:
case, spec, scene, simgen version, backend). The npz bytes are deterministic (fixed zip
timestamps), so regenerating an unchanged golden leaves git clean.

A fresh cast matches its golden when, with ``n`` pixels and ``allowed = max(1, floor(0.001 n))``
(i.e. >= 99.9% of the pixels must agree; one stray pixel is tolerated in the small 2D scans):

- at most ``allowed`` pixels differ in return/no-return or in range by more than 1e-3 m;
- at most ``allowed`` pixels have a different layer label, and as many a different instance;
- at most ``allowed`` pixels returned in both have intensities more than 1e-3 apart.

These tolerances absorb float and BVH differences between backends and machines. On failure a
diff image ``tests/golden/_diff/<case>.png`` (git-ignored) shows, top to bottom: the golden depth,
the new depth, and the mismatches (white = return/no-return, red = range, green = label,
blue = instance, yellow = intensity).

Regenerate after an intended change with ``simgen golden update`` (the CLI calls
:func:`update_goldens`) or ``python -m sim.golden update [CASE ...]``; ``python -m sim.golden
check`` compares, ``python -m sim.golden list`` lists the cases.
"""
from __future__ import annotations

import argparse
import functools
import io
import json
import sys
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

RANGE_TOL_M = 1e-3
INTENSITY_TOL = 1e-3
MIN_AGREE = 0.999
GOLDEN_DIR = Path(__file__).resolve().parent.parent / "tests" / "golden"  # the source checkout's
REGENERATE_HINT = ("If the change is intended, regenerate the goldens with `simgen golden update` "
                   "(or `python -m sim.golden update {case}`) and commit tests/golden/*.npz.")


@dataclass(frozen=True)
class GoldenCase:
    """One golden panorama: preset ``sensor`` (with ``options``; ``columns`` overrides the column
    count of a 360-degree sensor), built-in scene ``scene`` (``"primitives"`` =
    :func:`primitive_scene`) with ``scene_seed``, and the sensor pose ``(x, y, z, yaw_deg)``."""

    name: str
    sensor: str
    scene: str
    pose: tuple[float, float, float, float]
    columns: int | None = None
    options: dict = field(default_factory=dict)
    scene_seed: int = 0

    def pose_matrix(self) -> np.ndarray:
        from .transforms import pose_from_xyzyaw
        return pose_from_xyzyaw(*self.pose)


# The case table. Town poses lie on its road loop (routes["loop"], 1.8 m above the road): A
# downtown on y = 45 heading west, B on the east ring road heading north. Office poses lie on its
# corridor loop (routes["corridor"]), 0.3 m above the floor. Primitives: the scene above.
TOWN_A = (10.0, 45.0, 1.8, 180.0)
TOWN_B = (200.0, -20.0, 1.8, 90.0)
CASES: list[GoldenCase] = [
    GoldenCase("hdl-32e-town-a", "hdl-32e", "town", TOWN_A, columns=512),
    GoldenCase("hdl-32e-town-b", "hdl-32e", "town", TOWN_B, columns=512),
    GoldenCase("hdl-32e-primitives", "hdl-32e", "primitives", (0.0, 0.0, 1.8, 0.0), columns=512),
    GoldenCase("os1-64-town-a", "os1-64", "town", TOWN_A, columns=512),
    GoldenCase("os1-64-town-b", "os1-64", "town", TOWN_B, columns=512),
    GoldenCase("os1-64-primitives", "os1-64", "primitives", (0.0, 0.0, 1.8, 0.0), columns=512),
    GoldenCase("os1-128-town-a", "os1-128", "town", TOWN_A, columns=256),
    GoldenCase("os1-128-town-b", "os1-128", "town", TOWN_B, columns=256),
    GoldenCase("os1-128-primitives", "os1-128", "primitives", (0.0, 0.0, 1.8, 0.0), columns=256),
    GoldenCase("sick-lms1xx-office", "sick-lms1xx", "office", (2.0, -7.8, 0.3, 0.0)),
    GoldenCase("sick-lms1xx-primitives", "sick-lms1xx", "primitives", (0.0, 0.0, 0.5, 0.0)),
    GoldenCase("sick-lms2xx-office", "sick-lms2xx", "office", (16.8, 0.0, 0.3, 90.0), options={"max_range": 8.0}),
    GoldenCase("sick-lms2xx-primitives", "sick-lms2xx", "primitives", (0.0, 0.0, 0.5, 30.0)),
    GoldenCase("cold-2d-office", "cold-2d", "office", (-8.0, 7.8, 0.3, 180.0)),
    GoldenCase("cold-2d-primitives", "cold-2d", "primitives", (0.0, 0.0, 0.5, 0.0)),
]


def get_case(name: str) -> GoldenCase:
    for c in CASES:
        if c.name == name:
            return c
    from .errors import ConfigError
    raise ConfigError(None, "case", f"unknown golden case '{name}' (cases: {', '.join(c.name for c in CASES)})")


# -- the small fixed primitive scene --------------------------------------------------------
# Its meshes are built here with plain numpy (not with sim.procedural or trimesh), so the golden
# geometry stays fixed when those generators change.
def _mesh(v, f):
    from .scene import MeshData
    return MeshData(np.asarray(v, float), np.asarray(f, np.int32))


def _box(sx: float, sy: float, sz: float):
    """Box on the ground (z from 0 to sz), centred on x = y = 0, outward (CCW) winding."""
    x, y = sx / 2, sy / 2
    v = [[-x, -y, 0], [x, -y, 0], [x, y, 0], [-x, y, 0], [-x, -y, sz], [x, -y, sz], [x, y, sz], [-x, y, sz]]
    f = [[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
         [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]]
    return _mesh(v, f)


def _frustum(r0: float, r1: float, h: float, n: int):
    """Closed cylinder (r1 == r0) or cone (r1 == 0: one apex) from z = 0 to h with n sides."""
    a = 2 * np.pi * np.arange(n) / n
    ring = lambda r, z: np.stack([r * np.cos(a), r * np.sin(a), np.full(n, z)], 1)  # noqa: E731
    k = np.arange(n)
    k1 = (k + 1) % n
    if r1 <= 0:
        v = np.concatenate([ring(r0, 0.0), [[0, 0, 0], [0, 0, h]]])
        f = [np.stack([k, k1, np.full(n, n + 1)], 1), np.stack([np.full(n, n), k1, k], 1)]
    else:
        v = np.concatenate([ring(r0, 0.0), ring(r1, h), [[0, 0, 0], [0, 0, h]]])
        f = [np.stack([k, k1, n + k1], 1), np.stack([k, n + k1, n + k], 1),
             np.stack([np.full(n, 2 * n), k1, k], 1), np.stack([np.full(n, 2 * n + 1), n + k, n + k1], 1)]
    return _mesh(v, np.concatenate(f))


def _sphere(r: float, n_lat: int = 8, n_lon: int = 16):
    """UV sphere of radius r resting on the ground (centre at z = r)."""
    th = np.pi * np.arange(1, n_lat) / n_lat
    ph = 2 * np.pi * np.arange(n_lon) / n_lon
    ring = np.stack([np.outer(np.sin(th), np.cos(ph)), np.outer(np.sin(th), np.sin(ph)),
                     np.outer(np.cos(th), np.ones(n_lon))], -1).reshape(-1, 3)
    v = np.concatenate([[[0, 0, 1]], ring, [[0, 0, -1]]]) * r + [0, 0, r]
    south = len(v) - 1
    f = []
    for j in range(n_lon):
        j1 = (j + 1) % n_lon
        f.append([0, 1 + j, 1 + j1])
        for i in range(n_lat - 2):
            a, b = 1 + i * n_lon + j, 1 + i * n_lon + j1
            c, d = a + n_lon, b + n_lon
            f += [[a, c, d], [a, d, b]]
        base = 1 + (n_lat - 2) * n_lon
        f.append([south, base + j1, base + j])
    return _mesh(v, f)


def primitive_scene():
    """A small hand-placed scene of primitives around the origin (no randomness).

    Ground 60 x 60 m; a 4 x 6 x 3 m building at +x, a wall at -x, a pole, a car-sized box, a crate
    sphere, a cone tree with a trunk (two layers, one instance) and a bench. Everything stands on
    z = 0 and crosses heights 0.3-0.7 m, so horizontal 2D scanners see it as well as 3D ones.
    """
    from .scene import Instance, Material, Part, Prefab, Scene
    from .transforms import pose_from_xyzyaw

    s = Scene("primitives", seed=0)
    s.add_material(Material("concrete", (0.6, 0.6, 0.6), reflectivity=0.35))
    s.add_material(Material("paint", (0.1, 0.1, 0.6), reflectivity=0.8))
    s.add_material(Material("foliage", (0.2, 0.5, 0.1), reflectivity=0.25))
    ground = _mesh([[-30, -30, 0], [30, -30, 0], [30, 30, 0], [-30, 30, 0]], [[0, 1, 2], [0, 2, 3]])
    up = np.eye(4)
    up[2, 3] = 0.6
    prefabs = [
        Prefab("ground", [Part("main", ground)], layer="ground", material="concrete"),
        Prefab("building", [Part("main", _box(4.0, 6.0, 3.0))], layer="building", material="concrete"),
        Prefab("wall", [Part("main", _box(0.2, 12.0, 2.5))], layer="wall"),
        Prefab("pole", [Part("main", _frustum(0.15, 0.15, 4.0, 12))], layer="pole"),
        Prefab("car", [Part("main", _box(4.2, 1.8, 1.5))], layer="car", material="paint"),
        Prefab("crate", [Part("main", _sphere(0.8))], layer="crate"),
        Prefab("tree", [Part("trunk", _frustum(0.2, 0.2, 1.2, 10), layer="tree_trunk"),
                        Part("canopy", _frustum(1.2, 0.0, 3.0, 16), up, layer="tree_canopy", material="foliage")]),
        Prefab("bench", [Part("main", _box(1.8, 0.5, 0.8))], layer="bench"),
    ]
    for p in prefabs:
        s.add_prefab(p)
    for prefab, pose in [("ground", (0.0, 0.0, 0.0, 0.0)), ("building", (9.0, 1.0, 0.0, 0.0)),
                         ("wall", (-8.0, 0.0, 0.0, 0.0)), ("pole", (2.0, 4.0, 0.0, 0.0)),
                         ("car", (4.0, -4.0, 0.0, 20.0)), ("crate", (-3.0, -5.0, 0.0, 0.0)),
                         ("tree", (-4.0, 5.0, 0.0, 0.0)), ("bench", (5.0, 5.0, 0.0, -30.0))]:
        s.add_instance(Instance(prefab, pose_from_xyzyaw(*pose)))
    return s


# -- casting --------------------------------------------------------------------------------
def case_spec(case: GoldenCase):
    from .sensors import lidar_preset

    spec = lidar_preset(case.sensor, **case.options)
    if case.columns is not None and case.columns != spec.columns:
        if abs(abs(spec.azimuth_step_deg) * spec.columns - 360.0) > 1e-6:
            raise ValueError(f"case {case.name}: columns can only be changed for 360-degree sensors")
        step = 360.0 / case.columns * (1 if spec.azimuth_step_deg > 0 else -1)
        spec = spec.with_(columns=case.columns, azimuth_step_deg=step)
    return spec


@functools.lru_cache(maxsize=8)
def case_scene(scene: str, seed: int = 0):
    if scene == "primitives":
        return primitive_scene()
    from .registry import load_scene
    return load_scene(scene, seed)


def unavailable_reason(case: GoldenCase) -> str | None:
    """Why ``case`` cannot be cast here (the ray caster or its scene is missing), else None."""
    try:
        import sim.backends as backends
    except ModuleNotFoundError as e:
        if e.name and e.name.startswith("sim.backends"):
            return "the ray caster (sim.backends) is not available yet"
        return f"the ray caster needs a missing module: {e.name}"
    if not hasattr(backends, "get_raycaster"):
        return "sim.backends has no get_raycaster yet"
    if case.scene != "primitives":
        from .registry import list_scenes
        try:
            known = list_scenes()
        except ModuleNotFoundError as e:
            return f"the built-in scenes are not available: {e}"
        if case.scene not in known:
            return f"the built-in scene '{case.scene}' does not exist yet"
    return None


def cast_case(case: GoldenCase, backend: str = "auto"):
    """Ray-cast ``case``: a one-scan :class:`~sim.scan.ScanBatch`."""
    spec = case_spec(case)
    scene = case_scene(case.scene, case.scene_seed)
    poses = case.pose_matrix()[None]
    if hasattr(spec, "cast"):
        return spec.cast(scene, poses, seed=0, backend=backend)
    from .backends import get_raycaster
    return get_raycaster(scene, backend).cast(spec, poses, seed=0)


def _backend_name(backend: str) -> str:
    try:
        from .backends import resolve_backend
        b, dev = resolve_backend(backend)
        return f"{b} ({dev or 'default device'})"
    except Exception:  # noqa: BLE001 - only informational
        return backend


# -- golden files ---------------------------------------------------------------------------
def default_root() -> Path:
    """``tests/golden`` of the source checkout holding this module, else of the current folder."""
    return GOLDEN_DIR if GOLDEN_DIR.parent.is_dir() else Path.cwd() / "tests" / "golden"


def golden_path(case: GoldenCase | str, root: Path | None = None) -> Path:
    name = case if isinstance(case, str) else case.name
    return Path(root or default_root()) / f"{name}.npz"


def diff_path(case: GoldenCase | str, root: Path | None = None) -> Path:
    name = case if isinstance(case, str) else case.name
    return Path(root or default_root()) / "_diff" / f"{name}.png"


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """A compressed ``.npz`` with deterministic bytes (sorted members, fixed timestamps)."""
    from .io.atomic import npy_bytes

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name in sorted(arrays):
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            z.writestr(info, npy_bytes(arrays[name]), compresslevel=9)
    return buf.getvalue()


def golden_arrays(case: GoldenCase, scan, backend: str = "auto") -> dict[str, np.ndarray]:
    from . import __version__

    hit = np.asarray(scan.hit[0], bool) & (np.asarray(scan.range[0]) > 0)
    meta = {"case": case.name, "sensor": case.sensor, "scene": case.scene, "scene_seed": case.scene_seed,
            "pose_xyz_yaw_deg": list(case.pose), "spec": scan.spec.to_json(), "simgen_version": __version__,
            "backend": _backend_name(backend)}
    return {
        "range": np.where(hit, scan.range[0], 0).astype(np.float32),
        "intensity": np.where(hit, scan.intensity[0], 0).astype(np.float32),
        "label": np.asarray(scan.label[0]).astype(np.uint16),
        "instance": np.asarray(scan.instance[0]).astype(np.uint32),
        "pose": np.asarray(scan.poses[0], np.float64),
        "meta": np.array(json.dumps(meta, sort_keys=True)),
    }


def save_golden(case: GoldenCase, scan, root: Path | None = None, backend: str = "auto") -> Path:
    from .io.atomic import atomic_write_bytes
    return atomic_write_bytes(golden_path(case, root), npz_bytes(golden_arrays(case, scan, backend)))


def load_golden(path: str | Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        out = {k: z[k] for k in z.files}
    out["meta"] = json.loads(str(np.asarray(out["meta"]).reshape(())[()]))
    return out


# -- comparison -----------------------------------------------------------------------------
@dataclass
class Comparison:
    case: str
    ok: bool
    n: int
    allowed: int
    counts: dict
    message: str
    masks: dict = field(default_factory=dict, repr=False)


def compare(golden: dict, new: dict, case: str = "?") -> Comparison:
    """Compare two panoramas (dicts with range, intensity, label, instance) within the tolerances."""
    g_r, n_r = np.asarray(golden["range"], np.float64), np.asarray(new["range"], np.float64)
    if g_r.shape != n_r.shape:
        return Comparison(case, False, g_r.size, 0, {}, f"golden '{case}': panorama shape {n_r.shape} "
                          f"differs from the golden's {g_r.shape}. " + REGENERATE_HINT.format(case=case))
    n = g_r.size
    allowed = max(1, int(np.floor((1.0 - MIN_AGREE) * n + 1e-9)))
    g_hit, n_hit = g_r > 0, n_r > 0
    both = g_hit & n_hit
    masks = {
        "hit": g_hit != n_hit,
        "range": both & (np.abs(g_r - n_r) > RANGE_TOL_M),
        "label": np.asarray(golden["label"]) != np.asarray(new["label"]),
        "instance": np.asarray(golden["instance"]) != np.asarray(new["instance"]),
        "intensity": both & (np.abs(np.asarray(golden["intensity"], np.float64)
                                    - np.asarray(new["intensity"], np.float64)) > INTENSITY_TOL),
    }
    counts = {k: int(m.sum()) for k, m in masks.items()}
    counts["range_total"] = counts["hit"] + counts["range"]
    bad = {"range": counts["range_total"], "label": counts["label"], "instance": counts["instance"],
           "intensity": counts["intensity"]}
    ok = all(v <= allowed for v in bad.values())
    if ok:
        msg = f"golden '{case}' matches ({n} pixels; mismatches {bad}, allowed {allowed} each)"
    else:
        parts = []
        if bad["range"] > allowed:
            parts.append(f"{bad['range']} pixels differ in range by > {RANGE_TOL_M} m or in return/no-return "
                         f"({counts['hit']} return flips)")
        for k in ("label", "instance"):
            if bad[k] > allowed:
                parts.append(f"{bad[k]} pixels have a different {k}")
        if bad["intensity"] > allowed:
            parts.append(f"{bad['intensity']} pixels differ in intensity by > {INTENSITY_TOL}")
        msg = (f"golden '{case}' differs: " + "; ".join(parts) + f" (of {n} pixels; at most {allowed} "
               f"allowed = {MIN_AGREE:.1%} agreement).")
    return Comparison(case, ok, n, allowed, counts, msg, masks)


def write_diff_image(cmp: Comparison, golden: dict, new: dict, path: str | Path, max_range: float | None = None) -> Path:
    """Golden depth / new depth / mismatch map, stacked vertically, as an RGB PNG."""
    from .io.atomic import atomic_save_png
    from .io.lidar_export import colorize, depth_to_png8

    g_r, n_r = np.asarray(golden["range"], np.float32), np.asarray(new["range"], np.float32)
    if max_range is None:
        max_range = float(max(g_r.max(initial=0), n_r.max(initial=0), 1e-3))
    rows = [colorize(depth_to_png8(r, max_range), r > 0, "turbo") for r in (g_r, n_r)] \
        if g_r.shape == n_r.shape else [colorize(depth_to_png8(g_r, max_range), g_r > 0, "turbo")]
    if cmp.masks:
        m = np.zeros(g_r.shape + (3,), np.uint8)
        for key, col in (("intensity", (255, 255, 0)), ("instance", (0, 0, 255)), ("label", (0, 255, 0)),
                         ("range", (255, 0, 0)), ("hit", (255, 255, 255))):
            m[cmp.masks[key]] = col
        rows.append(m)
    h, w = rows[0].shape[:2]
    scale = max(1, int(round(w / (8.0 * h))) if h else 1)
    sep = np.full((max(1, scale // 2), w, 3), 128, np.uint8)
    out = []
    for k, r in enumerate(rows):
        if k:
            out.append(sep)
        out.append(np.repeat(r, scale, axis=0))
    return atomic_save_png(path, np.concatenate(out, axis=0))


def check_case(case: GoldenCase | str, *, backend: str = "auto", root: Path | None = None,
               write_diff: bool = True) -> Comparison:
    """Cast ``case`` and compare it with its golden (writing the diff image on a mismatch)."""
    case = get_case(case) if isinstance(case, str) else case
    path = golden_path(case, root)
    if not path.is_file():
        return Comparison(case.name, False, 0, 0, {}, f"golden file {path} is missing. "
                          + REGENERATE_HINT.format(case=case.name))
    golden = load_golden(path)
    scan = cast_case(case, backend)
    new = golden_arrays(case, scan, backend)
    spec_now = scan.spec.to_json()
    if json.loads(json.dumps(spec_now, sort_keys=True)) != golden["meta"].get("spec"):
        return Comparison(case.name, False, 0, 0, {}, f"golden '{case.name}': the sensor spec changed since "
                          "the golden was made. " + REGENERATE_HINT.format(case=case.name))
    cmp = compare(golden, new, case.name)
    if not cmp.ok:
        msg = cmp.message
        if write_diff:
            d = write_diff_image(cmp, golden, new, diff_path(case, root), scan.spec.max_range)
            msg += f" Diff image: {d}."
        cmp.message = msg + " " + REGENERATE_HINT.format(case=case.name)
    return cmp


def update_goldens(cases: list[str] | None = None, *, backend: str = "auto", root: Path | None = None,
                   verbose: bool = True) -> list[Path]:
    """Re-cast and rewrite the golden files (all cases, or the named ones). Returns their paths."""
    todo = CASES if not cases else [get_case(c) for c in cases]
    out = []
    for case in todo:
        reason = unavailable_reason(case)
        if reason:
            from .errors import SimgenError
            raise SimgenError(f"cannot make golden '{case.name}': {reason}")
        scan = cast_case(case, backend)
        p = save_golden(case, scan, root, backend)
        out.append(p)
        if verbose:
            hits = int((scan.range[0] > 0).sum())
            print(f"{case.name}: {scan.spec.rows} x {scan.spec.columns}, {hits} returns -> {p} "
                  f"({p.stat().st_size / 1024:.1f} KiB)")
    return out


def check_goldens(cases: list[str] | None = None, *, backend: str = "auto", root: Path | None = None,
                  log=print) -> int:
    """Cast and compare the cases (all, or the named ones); print one line each. Returns the
    number of mismatches (a missing golden counts; a case the machine cannot cast is skipped)."""
    bad = 0
    for case in (CASES if not cases else [get_case(c) for c in cases]):
        reason = unavailable_reason(case)
        if reason:
            log(f"{case.name}: skipped ({reason})")
            continue
        r = check_case(case, backend=backend, root=root)
        log(r.message)
        bad += not r.ok
    return bad


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim.golden", description="Golden panoramas of the ray caster.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    for name, helptext in (("update", "re-cast and rewrite golden files"), ("check", "compare with the goldens")):
        p = sub.add_parser(name, help=helptext)
        p.add_argument("cases", nargs="*", help="case names (default: all)")
        p.add_argument("--backend", default="auto")
        p.add_argument("--root", default=None, help="golden folder (default: tests/golden of the checkout)")
    sub.add_parser("list", help="list the cases")
    a = ap.parse_args(argv)
    from .errors import SimgenError
    try:
        if a.cmd == "list":
            for c in CASES:
                print(f"{c.name:28s} {c.sensor:12s} {c.scene:10s} pose {c.pose} columns {c.columns or 'preset'}")
            return 0
        root = Path(a.root) if a.root else None
        if a.cmd == "update":
            update_goldens(a.cases or None, backend=a.backend, root=root)
            return 0
        return 1 if check_goldens(a.cases or None, backend=a.backend, root=root) else 0
    except SimgenError as e:
        print(f"simgen: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
