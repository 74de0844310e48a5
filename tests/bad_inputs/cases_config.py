"""Bad-input rows (issue 14) for config files: scene, sensor, rig and capture-rules YAML, plus the
classes "silent" (accepted silently before) and "wording" (the message's file, field and flag).

Every scene here uses ``library: none`` and tiny generators, so a row runs in milliseconds.
"""
from __future__ import annotations

from pathlib import Path

from bad_inputs._case import BadCase


def files(**texts: str):
    """A setup writing ``name.ext`` files (keyword ``s_yaml`` -> ``s.yaml``)."""
    def setup(tmp: Path) -> None:
        for key, text in texts.items():
            name = key[::-1].replace("_", ".", 1)[::-1]
            (tmp / name).write_text(text)
    return setup


BOX = "library: none\nprefabs: {a: {generator: box, layer: crate}}\n"
TINY = "library: none\nprefabs: {g: {generator: plane, params: {size: [40, 40]}, layer: ground}}\ninstances: [{prefab: g}]\n"
LIDAR = "name: t\nelevation_deg: [2, 0, -2]\ncolumns: 64\nmin_range: 0.1\nmax_range: 50\n"
RULES = "region: {x: [-5, 5], y: [-5, 5], z: [1, 2]}\n"


def scene(key: str, text: str, fragment: str, klass: str = "config") -> BadCase:
    return BadCase(f"scene-{key}", klass, ("scene", "show", "{tmp}/s.yaml"), fragment, files(s_yaml=text))


def sensor(key: str, text: str, fragment: str, klass: str = "config") -> BadCase:
    return BadCase(f"sensor-{key}", klass, ("lidar", "--sensor", "{tmp}/l.yaml", "--scene", "{tmp}/s.yaml",
                                           "--out", "{tmp}/o"), fragment, files(l_yaml=text, s_yaml=TINY))


def rig(key: str, text: str, fragment: str, klass: str = "config", **more: str) -> BadCase:
    return BadCase(f"rig-{key}", klass, ("generate", "--rig", "{tmp}/r.yaml", "--scene", "{tmp}/s.yaml",
                                        "--frames", "1", "--out", "{tmp}/o", "--quiet"), fragment,
                   files(r_yaml=text, s_yaml=TINY, **more))


def rules(key: str, text: str, fragment: str, klass: str = "config", slow: bool = False) -> BadCase:
    return BadCase(f"rules-{key}", klass, ("generate", "--rules", "{tmp}/q.yaml", "--scene", "{tmp}/s.yaml",
                                          "--frames", "1", "--out", "{tmp}/o", "--quiet", "--backend", "embree"),
                   fragment, files(q_yaml=text, s_yaml=TINY), slow=slow)


LIDAR_RIG = "sensors:\n  - {name: lidar, preset: os1-64, options: {columns: 512}}\n"

CASES = [
    # -- scene files: a string (or NaN, a wrong length, ...) where a number belongs -------------
    scene("layer-id-string", "library: none\nlayers: [{name: puddle, id: '5'}]\n",
          "s.yaml: layers[0].id: expected an integer in [1, 65535], got '5'"),
    scene("layer-color-4", "library: none\nlayers: [{name: puddle, color: [1, 2, 3, 4]}]\n",
          "layers[0].color: expected 3 integers 0-255, got 4 items"),
    scene("layer-name-number", "library: none\nlayers: [{name: 7}]\n", "layers[0].name: expected a non-empty string, got 7"),
    scene("scatter-z-string", BOX + "scatter: [{prefabs: a, count: 2, region: {box: [0, 0, 9, 9]}, z: high}]\n",
          "scatter[0].z: expected a finite coordinate (m) in [-1e+06, 1e+06], got 'high'"),
    scene("scatter-spacing-string", BOX + "scatter: [{prefabs: a, count: 2, region: {box: [0, 0, 9, 9]}, min_spacing: far}]\n",
          "scatter[0].min_spacing: expected a finite number in [0, 1e+06], got 'far'"),
    scene("scatter-count-string", BOX + "scatter: [{prefabs: a, count: '30', region: {box: [0, 0, 9, 9]}}]\n",
          "scatter[0].count: expected an integer >= 0, got '30'"),
    scene("scatter-count-negative", BOX + "scatter: [{prefabs: a, count: -3, region: {box: [0, 0, 9, 9]}}]\n",
          "scatter[0].count: expected an integer >= 0, got -3"),
    scene("scatter-region-missing", BOX + "scatter: [{prefabs: a, count: 3}]\n",
          "scatter[0].region: expected a value (required), got none"),
    scene("scatter-box-inf", BOX + "scatter: [{prefabs: a, count: 3, region: {box: [0, 0, .inf, 9]}}]\n",
          "scatter[0].region.box[2]: expected a finite coordinate"),
    scene("scatter-weight-negative", BOX + "scatter: [{prefabs: {a: -1}, count: 3, region: {box: [0, 0, 9, 9]}}]\n",
          "scatter[0].prefabs.a: expected a finite number >= 0, got -1"),
    scene("generator-size-string", "library: none\nprefabs: {a: {generator: box, params: {size: big}}}\n",
          "prefabs.a.params.size: expected a list of 3 positive numbers (m), got 'big'"),
    scene("generator-size-short", "library: none\nprefabs: {a: {generator: box, params: {size: [1, 1]}}}\n",
          "prefabs.a.params.size: expected a list of 3 positive numbers (m), got 2 items"),
    scene("generator-unknown-param", "library: none\nprefabs: {a: {generator: box, params: {sise: [1, 1, 1]}}}\n",
          "prefabs.a.params.sise: expected a parameter of generator 'box'"),
    scene("generator-sections-float", "library: none\nprefabs: {a: {generator: cylinder, params: {sections: 12.5}}}\n",
          "prefabs.a.params.sections: expected an integer in [0, 1000], got 12.5"),
    scene("instance-position-nan", BOX + "instances: [{prefab: a, position: [0, .nan, 0]}]\n",
          "instances[0].position[1]: expected a finite coordinate (m) in [-1e+06, 1e+06], got .nan"),
    scene("instance-scale-negative", BOX + "instances: [{prefab: a, scale: -2}]\n",
          "instances[0].scale: expected a finite number in [1e-06, 10000], got -2"),
    scene("instance-yaw-string", BOX + "instances: [{prefab: a, yaw_deg: north}]\n",
          "instances[0].yaw_deg: expected a finite angle (deg)"),
    scene("instance-prefab-missing", BOX + "instances: [{position: [0, 0, 0]}]\n",
          "instances[0].prefab: expected a value (required), got none"),
    scene("instance-matrix-3x3", BOX + "instances: [{prefab: a, matrix: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}]\n",
          "instances[0].matrix: expected a 4x4 matrix of finite numbers, got 3 items"),
    scene("instance-unknown-key", BOX + "instances: [{prefab: a, positon: [0, 0, 0]}]\n",
          "instances[0].positon: expected one of the fields"),
    scene("seed-float", "library: none\nseed: 1.5\n", "s.yaml: seed: expected an integer, got 1.5"),
    scene("material-color-inf", "library: none\nmaterials: {m: {color: [.inf, 0, 0]}}\n",
          "materials.m.color[0]: expected a finite number in [0, 1], got .inf"),
    scene("material-reflectivity-string", "library: none\nmaterials: {m: {reflectivity: shiny}}\n",
          "materials.m.reflectivity: expected a finite number in [0, 1], got 'shiny'"),
    scene("route-one-point", "library: none\nroutes: {loop: [[0, 0]]}\n",
          "routes.loop: expected a list of at least 2 [x, y] or [x, y, z] points, got 1 item"),
    scene("parts-list", "library: none\nprefabs: {a: {generator: box, parts: [x]}}\n",
          "prefabs.a.parts: expected a mapping of part name -> fields or null, got ['x']"),
    scene("top-level-list", "- a\n- b\n", "s.yaml: expected a mapping at the top level of a scene file, got list"),
    scene("unknown-top-key", "library: none\nprefabz: {}\n", "s.yaml: prefabz: expected one of the fields"),
    scene("number-as-1e-string", BOX + "instances: [{prefab: a, scale: 1e-1}]\n",
          "write 1.0e-4"),
    # -- custom LiDAR files ------------------------------------------------------------------
    sensor("columns-string", LIDAR.replace("columns: 64", "columns: many"), "l.yaml: columns: expected an integer >= 1, got 'many'"),
    sensor("column-shift-string", LIDAR + "column_shift: [a, 0, 0]\n",
           "l.yaml: column_shift[0]: expected an integer in [-1e+07, 1e+07], got 'a'"),
    sensor("elevation-95", LIDAR.replace("[2, 0, -2]", "[95, 0, -2]"),
           "l.yaml: elevation_deg[0]: expected a finite elevation (deg) in [-90, 90], got 95"),
    sensor("min-range-negative", LIDAR.replace("min_range: 0.1", "min_range: -1"), "l.yaml: min_range: expected a finite number in [0, 100000], got -1"),
    sensor("rate-inf", LIDAR + "rate_hz: .inf\n", "l.yaml: rate_hz: expected a finite number in (0, 10000], got .inf"),
    sensor("dropout-2", LIDAR + "noise: {dropout_base: 2}\n", "l.yaml: noise.dropout_base: expected a finite number in [0, 1], got 2"),
    sensor("lidar-to-sensor-15", LIDAR + "lidar_to_sensor: [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0]\n",
           "l.yaml: lidar_to_sensor: expected a list of 16"),
    sensor("unknown-key", LIDAR + "colums: 12\n", "l.yaml: colums: expected one of the fields"),
    sensor("beams-count-missing", "name: t\nbeams: {min_deg: -1, max_deg: 1}\ncolumns: 8\nmin_range: 0.1\nmax_range: 5\n",
           "l.yaml: beams.count: expected a value (required), got none"),
    # -- rig files ---------------------------------------------------------------------------
    rig("camera-width-string", LIDAR_RIG + "  - {name: cam, spec: {width: wide, height: 48, fovy_deg: 60}}\n",
        "r.yaml: sensors.cam.spec.width: expected an integer in [1, 8192], got 'wide'"),
    rig("xyz-string", "sensors:\n  - {name: lidar, preset: os1-64, xyz: [0, 0, up]}\n",
        "r.yaml: sensors.lidar.xyz[2]: expected a finite coordinate (m)"),
    rig("rpy-two", "sensors:\n  - {name: lidar, preset: os1-64, rpy_deg: [0, 0]}\n",
        "r.yaml: sensors.lidar.rpy_deg: expected 3 finite angles"),
    rig("unknown-key", "sensors:\n  - {name: lidar, preset: os1-64, pos: [0, 0, 1]}\n", "r.yaml: sensors[0].pos: "),
    rig("sensors-empty", "sensors: []\n", "r.yaml: sensors: expected a non-empty list of sensors, got 0 items"),
    rig("outputs-bad", LIDAR_RIG + "  - {name: cam, preset: rgb-320x240, outputs: [rgb, heat]}\n",
        "r.yaml: sensors.cam.outputs: expected a non-empty subset"),
    rig("noise-string", "sensors:\n  - {name: lidar, preset: os1-64, noise: 'yes'}\n",
        "r.yaml: sensors.lidar.noise: expected true/false (the preset's noise model) or a noise mapping, got 'yes'"),
    rig("noise-mapping-sigma", "sensors:\n  - {name: lidar, preset: os1-64, noise: {range_sigma_m: -1}}\n",
        "r.yaml: sensors.lidar.noise.range_sigma_m: expected a finite number in [0"),
    rig("vehicle-list", LIDAR_RIG + "vehicle: [1, 2]\n", "r.yaml: vehicle: expected a mapping"),
    # -- capture rules -----------------------------------------------------------------------
    rules("height-min-string", RULES + "height_min: low\n", "q.yaml: rules.height_min: expected a finite number"),
    rules("sky-fraction-2", RULES + "max_sky_fraction: 2\n", "q.yaml: rules.max_sky_fraction: expected a finite number in [0, 1], got 2"),
    rules("view-width-huge", RULES + "view: {width: 1000000}\n", "q.yaml: rules.view.width: expected an integer in [1, 512], got 1000000"),
    rules("yaw-three", RULES + "yaw_deg: [0, 1, 2]\n", "q.yaml: rules.yaw_deg: expected [min, max] finite numbers, got 3 items"),
    rules("unknown", RULES + "max_sky: 0.5\n", "q.yaml: rules.max_sky: expected one of the fields"),
    rules("max-attempts-zero", RULES + "max_attempts: 0\n", "q.yaml: rules.max_attempts: expected an integer in [1, 1e+07], got 0"),
    # -- accepted silently before ------------------------------------------------------------
    scene("duplicate-yaml-key", "library: none\nseed: 1\nseed: 2\n",
          "s.yaml: seed: expected each key once in a mapping, got 'seed' again at line 3 (first at line 2)", "silent"),
    sensor("duplicate-yaml-key", LIDAR + "columns: 128\n", "l.yaml: columns: expected each key once", "silent"),
    scene("duplicate-instance-name", BOX + "instances: [{prefab: a, name: one}, {prefab: a, name: one, position: [3, 0, 0]}]\n",
          "instances[0].name: expected a name used by one instance only, got 'one' (2 instances have it)", "silent"),
    scene("negative-box-size", "library: none\nprefabs: {a: {generator: box, params: {size: [1, -2, 1]}}}\n",
          "prefabs.a.params.size[1]: expected a finite number in [1e-06, 1e+06], got -2", "silent"),
    sensor("lidar-fov-zero", LIDAR.replace("columns: 64\n", "") + "azimuth: {fov_deg: 0, resolution_deg: 0.5}\n",
           "l.yaml: azimuth.fov_deg: expected a finite number in (0, 360], got 0", "silent"),
    rig("camera-fov-zero", LIDAR_RIG + "  - {name: cam, spec: {width: 64, height: 48, fovy_deg: 0}}\n",
        "r.yaml: sensors.cam.spec.fovy_deg: expected a finite number in (0, 180), got 0", "silent"),
    BadCase("pose-empty", "silent", ("lidar", "--pose", "", "--sensor", "{tmp}/l.yaml", "--out", "{tmp}/o"),
            "--pose: expected x,y,z[,yaw_deg] numbers, got ''", files(l_yaml=LIDAR)),
    BadCase("pose-1e300", "silent", ("lidar", "--pose", "1e300,0,1.8", "--sensor", "{tmp}/l.yaml", "--out", "{tmp}/o"),
            "--pose: expected x, y, z within +-1e+06 m", files(l_yaml=LIDAR)),
    BadCase("mesh-nan-vertices", "silent", ("scene", "show", "{tmp}/s.yaml"),
            "expected finite vertex coordinates, got 1 vertices with NaN or infinity",
            files(s_yaml="library: none\nprefabs: {a: {mesh: m.obj}}\ninstances: [{prefab: a}]\n",
                  m_obj="v 0 0 0\nv 1 0 0\nv 0 nan 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\n")),
    BadCase("mesh-all-zero-area", "silent", ("scene", "show", "{tmp}/s.yaml"),
            "expected triangles with a non-zero area, got 1 that all have zero area",
            files(s_yaml="library: none\nprefabs: {a: {mesh: m.obj}}\ninstances: [{prefab: a}]\n",
                  m_obj="v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")),
    rules("region-outside-scene", "region: {x: [500, 600], y: [500, 600], z: [1, 2]}\n",
          "q.yaml: rules.region: expected a region overlapping the scene (x -20.0..20.0, y -20.0..20.0 m), got x 500..600",
          "silent", slow=True),
    # -- wording: the file and field path, or the flag ---------------------------------------
    BadCase("flag-scene", "wording", ("lidar", "--scene", "atlantis", "--sensor", "{tmp}/l.yaml", "--out", "{tmp}/o"),
            "simgen: error: --scene: expected a built-in scene", files(l_yaml=LIDAR)),
    BadCase("flag-columns", "wording", ("lidar", "--sensor", "os1-64", "--columns", "777", "--out", "{tmp}/o"),
            "simgen: error: --columns: expected one of [1024, 512, 2048] (preset 'os1-64'), got 777"),
    BadCase("flag-camera", "wording", ("render", "--camera", "rgb-1x1", "--out", "{tmp}/o"),
            "simgen: error: --camera: expected a camera preset (rgb-960x540, rgb-640x480, rgb-320x240), got 'rgb-1x1'"),
    BadCase("positional-scene-name", "wording", ("scene", "show", "atlantis"),
            "simgen: error: NAME: expected a built-in scene ("),
    BadCase("flag-sensor", "wording", ("lidar", "--sensor", "vlp-999", "--out", "{tmp}/o"),
            "simgen: error: --sensor: expected a LiDAR preset (hdl-32e, "),
    scene("scatter-z-is-not-a-pose", BOX + "scatter: [{prefabs: a, count: 1, region: {box: [0, 0, 9, 9]}, z: '1 m'}]\n",
          "s.yaml: scatter[0].z: expected a finite coordinate (m) in [-1e+06, 1e+06], got '1 m'", "wording"),
    rig("camera-file-width", LIDAR_RIG + "  - {name: cam, type: camera, file: cam.yaml}\n",
        "cam.yaml: width: expected an integer in [1, 8192], got '640px'", "wording",
        cam_yaml="width: 640px\nheight: 480\nfovy_deg: 60\n"),
]
