"""Bad-input rows (issue 14) for size limits: scenes, casts and frames too large for memory, and
placements that cannot fit. Each is refused from the config alone (the estimate is in the message);
tests/test_config_bounds.py measures that such refusals take < 2 s and < 500 MB."""
from __future__ import annotations

from bad_inputs._case import BadCase
from bad_inputs.cases_config import BOX, TINY, files

_LIDAR = "name: big\nbeams: {min_deg: -10, max_deg: 10, count: %d}\ncolumns: %d\nmin_range: 0.1\nmax_range: 50\n"


def _scatter(count, box, spacing=0, extra=""):
    return BOX + f"scatter: [{{prefabs: a, count: {count}, region: {{box: {box}}}, min_spacing: {spacing}{extra}}}]\n"


def _lidar_case(key, beams, columns, fragment, env=None):
    return BadCase(f"bounds-{key}", "bounds", ("lidar", "--sensor", "{tmp}/l.yaml", "--out", "{tmp}/o"), fragment,
                   files(l_yaml=_LIDAR % (beams, columns)), env=env or {})


CASES = [
    BadCase("bounds-scatter-1e8", "bounds", ("scene", "show", "{tmp}/s.yaml"),
            "scatter[0].count: expected a count whose instances fit within the memory limit",
            files(s_yaml=_scatter(100_000_000, "[-1000, -1000, 1000, 1000]"))),
    BadCase("bounds-scatter-1e6-no-room", "bounds", ("scene", "show", "{tmp}/s.yaml"),
            "scatter[0].count: expected at most 11748 instances (the most that fit 1e+04 m^2 at min_spacing 1 m), "
            "got 1000000", files(s_yaml=_scatter(1_000_000, "[0, 0, 100, 100]", 1))),
    BadCase("bounds-scatter-attempts", "bounds", ("scene", "show", "{tmp}/s.yaml"),
            "scatter[0].count: expected a count that fits the region at min_spacing 1 m, got 500: only 2",
            files(s_yaml=_scatter(500, "[0, 0, 20, 20]", 1, ", max_attempts: 2000"))),
    _lidar_case("lidar-1e7-columns", 64, 10_000_000, "l.yaml: columns: expected beams x columns whose one-frame cast fits"),
    _lidar_case("lidar-1e6-beams", 1_000_000, 1024, "l.yaml: beams.count: expected beams x columns whose one-frame cast "
                "fits within the memory limit"),
    _lidar_case("lidar-low-limit", 64, 1024, "l.yaml: columns: expected beams x columns whose one-frame cast fits within "
                "the memory limit of 1.0 MB (SIMGEN_MEMORY_LIMIT=1M), got 64 x 1024 = 65,536 rays: about 15.0 MB",
                env={"SIMGEN_MEMORY_LIMIT": "1M"}),
    BadCase("bounds-preset-low-limit", "bounds", ("lidar", "--sensor", "os1-128", "--out", "{tmp}/o"),
            "--sensor: expected beams x columns whose one-frame cast fits", env={"SIMGEN_MEMORY_LIMIT": "4M"}),
    BadCase("bounds-camera-frame", "bounds", ("generate", "--rig", "{tmp}/r.yaml", "--scene", "{tmp}/s.yaml",
                                               "--frames", "1", "--out", "{tmp}/o", "--quiet"),
            "r.yaml: sensors.cam.spec.width: expected an image whose frame fits within the memory limit of 1.0 GB",
            files(r_yaml="sensors:\n  - {name: cam, spec: {width: 8192, height: 8192, fovy_deg: 60}}\n", s_yaml=TINY),
            env={"SIMGEN_MEMORY_LIMIT": "1G"}),
    BadCase("bounds-terrain-grid", "bounds", ("scene", "show", "{tmp}/s.yaml"),
            "prefabs.t.params.cell: expected a cell giving at most 4,000,000 grid cells",
            files(s_yaml="library: none\nprefabs: {t: {generator: terrain, params: {size: [1000, 1000], cell: 0.01}}}\n")),
    BadCase("bounds-sphere-subdivisions", "bounds", ("scene", "show", "{tmp}/s.yaml"),
            "prefabs.b.params.subdivisions: expected an integer in [0, 6], got 12",
            files(s_yaml="library: none\nprefabs: {b: {generator: sphere, params: {subdivisions: 12}}}\n")),
    BadCase("bounds-generate-batch", "bounds", ("generate", "--scene", "{tmp}/s.yaml", "--frames", "1", "--batch", "100000",
                                                 "--out", "{tmp}/o", "--quiet"),
            "--batch: expected frames per batch whose casts and renders fit within the memory limit",
            files(s_yaml=TINY)),
    BadCase("bounds-generate-batch-zero", "bounds", ("generate", "--scene", "{tmp}/s.yaml", "--frames", "1", "--batch", "0",
                                                      "--out", "{tmp}/o", "--quiet"),
            "--batch: expected an integer >= 1, got 0", files(s_yaml=TINY)),
    BadCase("bounds-scene-triangles", "bounds", ("scene", "show", "{tmp}/s.yaml"),
            "s.yaml: instances: expected a scene whose triangles fit within the memory limit of 100.0 KB "
            "(SIMGEN_MEMORY_LIMIT=100K), got 600 triangles",
            files(s_yaml=BOX + "instances: [" + ", ".join(f"{{prefab: a, position: [{3 * k}, 0, 0]}}" for k in range(50)) + "]\n"),
            env={"SIMGEN_MEMORY_LIMIT": "100K"}),
    # session 9: 10**8 frames were planned (one record each) for minutes in silence before the first frame, and
    # placerec demo's --frames 10**8 became the whole lap (740 per traversal) after as long a start
    BadCase("bounds-generate-frames-plan", "bounds", ("generate", "--scene", "{tmp}/s.yaml", "--frames", "100000000",
                                                       "--out", "{tmp}/o", "--quiet"),
            "--frames: expected a frame count whose plan (made before the first frame) fits within the memory limit of "
            "1.0 GB (SIMGEN_MEMORY_LIMIT=1G), got 100000000 frames: about 29.8 GB", files(s_yaml=TINY),
            env={"SIMGEN_MEMORY_LIMIT": "1G"}),
    BadCase("bounds-demo-frames-plan", "bounds", ("demo", "--frames", "100000000", "--out", "{tmp}/o"),
            "--frames: expected a frame count whose plan (made before the first frame) fits within the memory limit",
            env={"SIMGEN_MEMORY_LIMIT": "1G"}),
    BadCase("bounds-placerec-demo-frames", "bounds", ("placerec", "demo", "--frames", "100000000", "--out", "{tmp}/o"),
            "--frames: expected at most 740 (frames per traversal: one lap of the 1479 m town loop, one every 2 m), "
            "got 100000000"),
    # session 10: --laps -1 / nan / 0 were reported as "<config>: distance_m: nothing to drive", and --laps 100000
    # ended in a NumPy traceback (the drive's step record preallocated 2 TiB)
    BadCase("bounds-placerec-laps-negative", "bounds", ("generate-placerec", "--traversals", "train", "--laps", "-1",
                                                         "--out", "{tmp}/o", "--quiet"),
            "--laps: expected a number of laps in (0, 1e+06], got -1.0"),
    BadCase("bounds-generate-laps-nan", "bounds", ("generate", "--mode", "drive", "--laps", "nan", "--out", "{tmp}/o",
                                                    "--quiet"),
            "--laps: expected a number of laps in (0, 1e+06], got nan"),
    BadCase("bounds-placerec-laps-plan", "bounds", ("generate-placerec", "--traversals", "train,q1", "--laps", "100000",
                                                     "--out", "{tmp}/o", "--quiet"),
            "--laps: expected a frame count whose plan (made before the first frame) fits within the memory limit of "
            "1.0 GB (SIMGEN_MEMORY_LIMIT=1G), got 100000 laps of route 'loop'", env={"SIMGEN_MEMORY_LIMIT": "1G"},
            slow=True),
    BadCase("bounds-placerec-laps-drive", "bounds", ("generate-placerec", "--traversals", "train", "--laps", "300",
                                                      "--out", "{tmp}/o", "--quiet"),
            "--laps: expected a drive whose trajectory fits within the memory limit of 1.0 GB (SIMGEN_MEMORY_LIMIT=1G), "
            "got 300 laps of route 'loop'", env={"SIMGEN_MEMORY_LIMIT": "1G"}, slow=True),
    BadCase("bounds-limit-env-bad", "bounds", ("lidar", "--sensor", "os1-64", "--out", "{tmp}/o"),
            "SIMGEN_MEMORY_LIMIT: expected a positive size such as 8G or 500M, got 'lots'",
            env={"SIMGEN_MEMORY_LIMIT": "lots"}),
]
