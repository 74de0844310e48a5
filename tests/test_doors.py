"""Doors are never coplanar with walls (issue 18 B7): a door face sharing a plane with a wall or
building face flickers between the two labels. Checked on the built-in scenes by sampling every
door surface and looking 5 mm either side along its normal for a parallel wall face within 1 mm
(the ray caster is trimesh's Embree intersector, independent of simgen's)."""
import numpy as np
import pytest

pytestmark = pytest.mark.needs_embree


def coplanar_fraction(scene, n: int = 20000) -> float:
    import trimesh
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    wm, L = scene.world_mesh(), scene.layers
    door = wm.face_layer == L.id_of("door")
    wall = np.isin(wm.face_layer, [L.id_of("wall"), L.id_of("building")])
    V = wm.vertices.astype(np.float64)
    dm = trimesh.Trimesh(V, wm.faces[door], process=False)
    wmesh = trimesh.Trimesh(V, wm.faces[wall], process=False)
    pts, fi = trimesh.sample.sample_surface(dm, n, seed=0)
    nrm = dm.face_normals[fi]
    # a door's underside at the foot of its instance stands on the ground: never seen, not counted
    inst = wm.face_instance[np.flatnonzero(door)[fi]] - 1
    base = np.array([wm.vertices[a:b, 2].min() for a, b in wm.instance_vertices])[inst]
    visible = ~((nrm[:, 2] < -0.999) & (pts[:, 2] < base + 1e-3))
    ri = RayMeshIntersector(wmesh)
    hit = np.zeros(len(pts), bool)
    for s in (1, -1):
        o = pts + s * 0.005 * nrm
        loc, ir, it = ri.intersects_location(o, -s * nrm, multiple_hits=False)
        d = np.linalg.norm(loc - o[ir], axis=1)
        par = np.abs((wmesh.face_normals[it] * nrm[ir]).sum(1)) > 0.999
        hit[ir[(np.abs(d - 0.005) < 1e-3) & par]] = True
    return float((hit & visible).sum() / visible.sum())


def test_the_check_finds_a_coplanar_door():
    """The check itself: a door panel flush with a wall face is found (about half its surface:
    the face on the wall, and none of the others)."""
    from sim.procedural.primitives import box_between
    from sim.scene import Instance, MeshData, Part, Prefab, Scene

    sc = Scene("t")
    wall = box_between((-2, 0, 0), (2, 0.2, 3))
    door = box_between((-0.5, -0.04, 0.5), (0.5, 0.0, 2.5))  # its back face lies on the wall's y = 0 face
    sc.add_prefab(Prefab("w", [Part("main", MeshData(wall.vertices, wall.faces))], layer="wall"))
    sc.add_prefab(Prefab("d", [Part("main", MeshData(door.vertices, door.faces))], layer="door"))
    sc.add_instance(Instance("w", np.eye(4)))
    sc.add_instance(Instance("d", np.eye(4)))
    f = coplanar_fraction(sc, 4000)
    area_back = 1.0 * 2.0
    total = 2 * (1.0 * 2.0 + 1.0 * 0.04 + 2.0 * 0.04)
    assert f == pytest.approx(area_back / total, abs=0.03)


@pytest.mark.parametrize("name", ["town", "office", "factory"])
def test_no_door_face_is_coplanar_with_a_wall(name):
    from sim.registry import load_scene

    assert coplanar_fraction(load_scene(name, 0)) == 0.0
