"""Procedural generators, the built-in prefab library and the built-in scenes."""
from __future__ import annotations

import time

import numpy as np
import pytest

import sim
from sim.assets import generators
from sim.scene import Scene, route_length
from sim.scenefile import load_builtin_library

# parameters for generators whose defaults make no geometry, plus alternative styles
GEN_PARAMS: dict[str, list[dict]] = {
    "road_network": [{"lines": [[[-50, 0], [50, 0]], [[0, -40], [0, 40]]], "extent": [-60, -50, 60, 50]},
                     {"loops": [[[-30, -20], [30, -20], [30, 20], [-30, 20]]]}],
    "wall_plan": [{"segments": [[0, 0, 6, 0], [6, 0, 6, 4, 0.3]], "openings": [[0, 3, 1, 2.1, 0], [1, 2, 1.2, 1.2, 1]]}],
    "car": [{"style": s} for s in ("sedan", "hatchback", "suv", "van")],
    "machine": [{"kind": k} for k in ("cnc", "press", "lathe", "robot", "tank")],
    "sign": [{"shape": s} for s in ("rect", "circle", "triangle", "octagon", "diamond")],
    "crate": [{"style": s} for s in ("wood", "box", "pallet")],
    "column": [{"shape": s, "guard": True} for s in ("ibeam", "square", "round")],
    "chair": [{"style": "office"}, {"style": "simple"}],
    "door": [{}, {"open_deg": 70}, {"style": "glass"}, {"style": "roller", "width": 4, "height": 4}],
    "fence": [{"style": s} for s in ("rail", "picket", "mesh")],
    "wall": [{}, {"openings": [[0, 1.2, 1.0, 0.5]]}],
    "building_block": [{}, {"shop_front": True, "doors": 2}],
    "building_tower": [{}, {"tiers": 2, "floors": 15}],
    "tree_birch": [{}, {"stems": 2}],
    "conveyor": [{"load": 6}],
    "industrial_hall": [{"length": 40, "width": 20, "height": 6, "doors": [["west", 0, 4, 4]],
                         "window_band": [3.5, 5]}],
    "terrain": [{"size": [40, 40], "cell": 4}],
}
ROUTE = {"town": "loop", "office": "corridor", "factory": "loop", "park": "path"}


def _cases():
    for name in sorted(generators()):
        for k, params in enumerate(GEN_PARAMS.get(name, [{}])):
            yield pytest.param(name, params, id=f"{name}-{k}")


def _check_mesh(m, where):
    v, f = m.vertices, m.faces
    assert len(f) > 0 and len(v) > 0, f"{where}: empty"
    assert np.all(np.isfinite(v)), f"{where}: non-finite vertices"
    assert f.min() >= 0 and f.max() < len(v), f"{where}: face index out of range"
    t = v[f]
    area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    assert np.mean(area < 1e-8) <= 0.01, f"{where}: {np.sum(area < 1e-8)} degenerate triangles of {len(f)}"


@pytest.mark.parametrize("name,params", list(_cases()))
def test_generator_valid_and_deterministic(name, params):
    fn = generators()[name]
    parts = fn(np.random.default_rng(3), **params)
    assert parts and all(isinstance(k, str) for k in parts)
    for pname, m in parts.items():
        _check_mesh(m, f"{name}.{pname}")
    again = fn(np.random.default_rng(3), **params)
    assert list(again) == list(parts)
    for pname in parts:
        assert np.array_equal(parts[pname].vertices, again[pname].vertices), f"{name}.{pname} not deterministic"
        assert np.array_equal(parts[pname].faces, again[pname].faces)
    lo = min(m.bounds()[0, 2] for m in parts.values())
    if name not in ("terrain", "plane", "cone", "road_network", "road_straight"):
        assert lo > -0.25, f"{name}: geometry {lo:.2f} m below its base"
    if name in ("box", "sphere", "cylinder", "cone"):
        return
    n = sum(m.n_faces for m in parts.values())
    if name not in ("road_network", "terrain", "industrial_hall", "wall_plan", "ground_tile", "plane", "road_straight"):
        assert 8 <= n <= 6000, f"{name}: {n} triangles"


@pytest.mark.parametrize("name", ["tree_oak", "tree_pine", "tree_birch", "bush", "building_house", "rack", "shelf"])
def test_seed_varies_random_generators(name):
    fn = generators()[name]
    a, b = fn(np.random.default_rng(0)), fn(np.random.default_rng(1))
    assert any(not np.array_equal(a[p].vertices, b[p].vertices) for p in a if p in b)


# -- the prefab library -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def library() -> Scene:
    return load_builtin_library(Scene("lib"))


def test_library_loads_fast():
    load_builtin_library(Scene("warm"))
    t = time.perf_counter()
    s = load_builtin_library(Scene("lib"))
    assert time.perf_counter() - t < 2.0
    assert len(s.prefabs) >= 50


def test_library_materials_plausible(library):
    m = library.materials
    for mat in m.values():
        assert 0.0 <= mat.reflectivity <= 1.0 and len(mat.color) == 4
    assert m["asphalt"].reflectivity <= 0.15
    assert m["glass"].reflectivity <= 0.1
    assert m["sign_white_retro"].reflectivity >= 0.8
    assert 0.25 <= m["concrete"].reflectivity <= 0.45
    assert 0.3 <= m["leaves"].reflectivity <= 0.5
    assert 0.4 <= m["car_paint_red"].reflectivity <= 0.6


def _part_layer(pf, part):
    return part.layer or pf.layer


def test_tree_prefabs_have_trunk_and_canopy(library):
    trees = [p for n, p in library.prefabs.items() if n.startswith("tree_")]
    assert len({n.split("_")[1] for n in library.prefabs if n.startswith("tree_")}) >= 3
    assert len(trees) >= 9
    for pf in trees:
        layers = {p.name: _part_layer(pf, p) for p in pf.parts}
        assert layers.get("trunk") == "tree_trunk", pf.name
        assert layers.get("canopy") == "tree_canopy", pf.name


def test_buildings_have_window_and_door_parts(library):
    blds = [p for n, p in library.prefabs.items() if n.startswith(("building_", "house_", "tower_"))]
    assert len(blds) >= 6
    for pf in blds:
        layers = {p.name: _part_layer(pf, p) for p in pf.parts}
        assert layers.get("windows") == "window", pf.name
        assert layers.get("doors") == "door", pf.name
        assert layers.get("roof") == "roof", pf.name
        assert layers.get("walls") == "building", pf.name


def test_car_parts(library):
    cars = [p for n, p in library.prefabs.items() if n.startswith("car_")]
    assert len(cars) >= 3
    for pf in cars:
        layers = {p.name: _part_layer(pf, p) for p in pf.parts}
        assert layers["wheels"] == "wheel" and layers["body"] == "car", pf.name


# -- the built-in scenes ------------------------------------------------------------------------
_CACHE: dict = {}


def scene_of(name: str, seed: int = 0) -> Scene:
    if (name, seed) not in _CACHE:
        _CACHE[(name, seed)] = sim.load_scene(name, seed)
    return _CACHE[(name, seed)]


SCENES = sorted(sim.list_scenes())


def test_registry_lists_builtin_scenes():
    assert {"town", "office", "factory", "park", "yard"} <= set(SCENES)


@pytest.mark.parametrize("name", SCENES)
def test_scene_deterministic_and_seeded(name):
    a = scene_of(name, 0).world_mesh()
    b = sim.load_scene(name, 0).world_mesh()
    for f in ("vertices", "faces", "face_layer", "face_instance", "face_material"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f"{name}: {f} differs between builds"
    c = scene_of(name, 1).world_mesh()
    assert a.vertices.shape != c.vertices.shape or not np.array_equal(a.vertices, c.vertices), \
        f"{name}: seed 1 gives the same scene as seed 0"


@pytest.mark.parametrize("name", SCENES)
def test_scene_layers_known_and_ground(name):
    s = scene_of(name)
    wm = s.world_mesh()
    ids = np.unique(wm.face_layer)
    assert all(int(i) in s.layers for i in ids)
    assert 0 not in ids, f"{name}: unlabelled geometry"
    for iid, inst, part, _ in s.iter_parts():
        assert s.part_layer(inst, part) in s.layers
        assert s.part_material(inst, part) in s.materials
    assert s.ground_layers and all(g in s.layers for g in s.ground_layers)
    gids = {s.layers.id_of(g) for g in s.ground_layers}
    assert gids & set(ids.tolist()), f"{name}: no ground geometry"
    assert 1000 <= wm.n_faces <= 450_000, f"{name}: {wm.n_faces} triangles"
    assert np.all(np.isfinite(wm.vertices))
    s.summary()


@pytest.mark.parametrize("name", sorted(ROUTE))
def test_routes_closed_and_dense(name):
    s = scene_of(name)
    r = s.routes[ROUTE[name]]
    assert r.ndim == 2 and r.shape[1] == 3 and len(r) > 20
    seg = np.linalg.norm(np.diff(np.vstack([r, r[:1]]), axis=0), axis=1)
    assert seg.max() <= 5.0 and seg.min() > 1e-6  # closed, first point not repeated
    assert np.linalg.norm(r[0] - r[-1]) <= 5.0


def test_town_loop():
    s = scene_of("town")
    r = s.routes["loop"]
    assert route_length(r, closed=True) >= 1000.0
    assert s.meta["lane_width"] > 2.5
    assert np.allclose(r[:, 2], 0.0)  # the road surface
    # the centreline and both lane centres lie on road-layer triangles
    wm = s.world_mesh()
    tri = wm.triangles()[wm.face_layer == s.layers.id_of("road")][:, :, :2]
    t = np.gradient(r[:, :2], axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    n = np.column_stack([-t[:, 1], t[:, 0]])
    lw = s.meta["lane_width"]
    for off in (0.0, lw / 2, -lw / 2):
        p = r[:, :2] + n * off
        assert _inside_any(p, tri).all(), f"lane offset {off}: off the road"


def _inside_any(p, tri):
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    out = np.zeros(len(p), bool)
    for k in range(0, len(p), 64):
        q = p[k:k + 64, None, :]
        cr = lambda u, w: u[..., 0] * w[..., 1] - u[..., 1] * w[..., 0]
        d1, d2, d3 = cr(b - a, q - a), cr(c - b, q - b), cr(a - c, q - c)
        neg = (d1 < -1e-9) | (d2 < -1e-9) | (d3 < -1e-9)
        pos = (d1 > 1e-9) | (d2 > 1e-9) | (d3 > 1e-9)
        out[k:k + 64] = np.any(~(neg & pos), axis=1)
    return out


def _route_blockers(s: Scene, r: np.ndarray, half: float, zmax: float) -> list[str]:
    """Names of instances with geometry within ``half`` metres (horizontally) of the route,
    between 0.15 m and ``zmax`` above it (ground, ceiling and roof layers ignored). Triangles
    are probed at their corners, centroid and edge midpoints."""
    from scipy.spatial import cKDTree

    from sim.procedural.primitives import resample_polyline

    wm = s.world_mesh()
    skip = [s.layers.id_of(n) for n in tuple(s.ground_layers) + ("ceiling", "roof")]
    tri = wm.vertices[wm.faces]
    keep = ~np.isin(wm.face_layer, skip) & (tri[:, :, 2].min(1) < r[:, 2].max() + zmax)
    tri = tri[keep].astype(float)
    pts = np.concatenate([tri, tri.mean(1, keepdims=True), (tri + np.roll(tri, 1, axis=1)) / 2], axis=1)
    owner = np.repeat(wm.face_instance[keep], pts.shape[1])
    pts = pts.reshape(-1, 3)
    dense = resample_polyline(r, 0.5, closed=True)
    d, idx = cKDTree(dense[:, :2]).query(pts[:, :2], distance_upper_bound=half)
    near = np.isfinite(d)
    dz = pts[near, 2] - dense[idx[near], 2]
    bad = owner[near][(dz > 0.15) & (dz < zmax)]
    return sorted({s.instances[i - 1].name for i in np.unique(bad)})


@pytest.mark.parametrize("name,half,zmax", [("town", 3.0, 2.5), ("factory", 1.8, 2.5), ("office", 0.5, 2.0),
                                            ("park", 1.0, 2.0)])
def test_routes_clear_of_objects(name, half, zmax):
    """Nothing stands in the drivable corridor around the route (below zmax above it)."""
    s = scene_of(name)
    blockers = _route_blockers(s, s.routes[ROUTE[name]], half, zmax)
    assert not blockers, f"{name}: {blockers[:5]} block the route"


def test_town_layout_buildings_trees_roads():
    from scenes.town import network
    import shapely

    s = scene_of("town")
    road = network().road
    b_id = s.layers.id_of("building")
    wm = s.world_mesh()
    buildings = []
    for i, inst in enumerate(s.instances):
        f0, f1 = wm.instance_faces[i]
        if f1 > f0 and (wm.face_layer[f0:f1] == b_id).any():
            v = wm.vertices[slice(*wm.instance_vertices[i])]
            buildings.append(shapely.box(*v.min(0)[:2], *v.max(0)[:2]))
    assert len(buildings) >= 40
    assert all(road.intersection(b).area < 0.01 for b in buildings), "a building stands on the road"
    union = shapely.union_all([b.buffer(-0.5) for b in buildings])
    trees = [inst for inst in s.instances if inst.prefab.startswith("tree_")]
    assert len(trees) >= 100
    pts = np.array([t.pose[:2, 3] for t in trees])
    assert not shapely.contains_xy(union, pts[:, 0], pts[:, 1]).any(), "a tree grows inside a building"
    assert not shapely.contains_xy(road, pts[:, 0], pts[:, 1]).any(), "a tree grows on the road"


def test_park_has_all_tree_types_on_terrain():
    s = scene_of("park")
    kinds = {i.prefab.split("_")[1] for i in s.instances if i.prefab.startswith("tree_")}
    assert {"oak", "pine", "birch"} <= kinds
    assert sum(i.prefab.startswith("tree_") for i in s.instances) >= 100
    z = s.routes["path"][:, 2]
    assert np.ptp(z) > 0.2  # the terrain undulates


def test_scene_yaml_yard():
    s = scene_of("yard")
    assert s.source.endswith("yard.yaml")
    assert any(i.name.startswith("tree_") and "_s0_" in i.name for i in s.instances)  # scattered
