"""The package layout (issue 18 C2): no import cycle outside the registries, modules under 600 lines.

The import graph is built from the source (every ``import`` / ``from ... import`` of every module
under ``sim/``, inside functions too: a lazy import is still an arrow), not by importing anything.
"""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# Cycles that are registries: a package's __init__ (or registry module) imports its plug-ins so
# that one module + one line adds one, and the plug-ins import the registry. Exact member sets:
# a new cycle, or a module joining one of these, fails the test.
REGISTRY_CYCLES = {
    # ray-caster backends: sim.backends picks embree/warp; LidarSpec.cast() asks it for a caster
    frozenset({"sim.backends", "sim.backends._common", "sim.backends._post", "sim.backends.embree_raycast",
               "sim.backends.warp_raycast", "sim.scan", "sim.sensors.spec"}),
    # procedural generators register into sim.assets' generator table
    frozenset({"sim.assets", "sim.procedural", "sim.procedural.buildings", "sim.procedural.indoor",
               "sim.procedural.industrial", "sim.procedural.primitives", "sim.procedural.roads",
               "sim.procedural.street", "sim.procedural.terrain", "sim.procedural.vegetation"}),
    # labelers register into sim.labelers
    frozenset({"sim.labelers", "sim.labelers.calib"}),
    # randomizers register into sim.randomize's scenario registry
    frozenset({"sim.randomize", "sim.randomize.randomizers", "sim.randomize.randomizers.appearance",
               "sim.randomize.randomizers.lighting", "sim.randomize.randomizers.placement",
               "sim.randomize.scenario"}),
}

def _modules(pkg: str = "sim") -> dict[str, Path]:
    out = {}
    for p in (ROOT / pkg).rglob("*.py"):
        parts = list(p.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def import_graph(pkg: str = "sim") -> dict[str, set[str]]:
    """module -> the modules of ``pkg`` it imports (function-level imports included). ``from P
    import name`` is an arrow to ``P.name`` when that is a module, else to ``P``. Arrows to the root
    package itself (``import sim`` for ``sim.__version__``) are left out: it is the facade."""
    mods = _modules(pkg)
    graph = {}
    for m, p in mods.items():
        is_pkg = p.name == "__init__.py"
        deps = set()
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = m.split(".") if is_pkg else m.split(".")[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    prefix = ".".join(base + ([node.module] if node.module else []))
                else:
                    prefix = node.module or ""
                subs = [f"{prefix}.{a.name}" for a in node.names if f"{prefix}.{a.name}" in mods]
                targets = subs + ([prefix] if len(subs) < len(node.names) else [])
            for t in targets:
                while t and t not in mods:
                    t = t.rpartition(".")[0]
                if t and t != m and t != pkg:
                    deps.add(t)
        graph[m] = deps
    return graph


def cycles(graph: dict[str, set[str]]) -> list[frozenset]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index, low, on, stack, out = {}, {}, set(), [], []
    counter = 0
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = set()
                while True:
                    x = stack.pop()
                    on.discard(x)
                    comp.add(x)
                    if x == v:
                        break
                if len(comp) > 1:
                    out.append(frozenset(comp))
    return out


def test_cycle_finder_finds_a_cycle():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert cycles(g) == [frozenset("abc")]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_graph_sees_function_level_and_relative_imports():
    g = import_graph()
    # the route reader's lazy KITTI import (sim.capture.route._read_kitti_route)
    assert "sim.io.real.kitti" in g["sim.capture.route"] or "sim.io.real" in g["sim.capture.route"]
    assert "sim.rigtypes" in g["sim.io.dataset_reader"] and "sim.capture.rig" not in g["sim.io.dataset_reader"]
    assert "sim.backends._post" in g["sim.backends.embree_raycast"]


def test_no_import_cycle_outside_the_registries():
    found = set(cycles(import_graph()))
    unexpected = [sorted(c) for c in found - REGISTRY_CYCLES]
    assert not unexpected, f"import cycles outside the registries: {unexpected}"
    # the cycles issue 18 named are gone for good
    g = import_graph()
    assert "sim.cli" not in g["sim.capture.cli_commands"]
    assert "sim.generate" not in g["sim.distributed"]
    assert not any(d.startswith("sim.generation") for d in g["sim.distributed"])
    # sim.generate is the facade over sim.generation: nothing there imports it back
    assert not any("sim.generate" in deps for m, deps in g.items() if m.startswith("sim.generation"))
    assert "sim.backends.warp_raycast" not in g["sim.backends.embree_raycast"]
    io_dataset = [m for m in g if m == "sim.io.dataset" or m.startswith("sim.io.dataset_")]
    assert len(io_dataset) >= 6  # the facade + its modules (index, writer, verify, reader, kitti)
    assert not any(d.startswith(("sim.capture", "sim.generat")) for m in io_dataset + ["sim.io.real.export"]
                   for d in g[m])


def test_segmentation_and_placerec_never_import_the_ray_caster_or_renderer():
    for pkg in ("segmentation", "placerec"):
        for m, deps in import_graph(pkg).items():
            src = (ROOT / Path(*m.split("."))).with_suffix(".py")
            src = src if src.exists() else ROOT / Path(*m.split(".")) / "__init__.py"
            text = src.read_text(encoding="utf-8")
            for bad in ("sim.backends", "warp_raycast", "embree_raycast", "mujoco_render"):
                assert f"import {bad}" not in text and f"from {bad}" not in text, (m, bad)


def test_no_module_over_600_lines():
    over = {}
    for pkg in ("sim", "placerec", "segmentation", "scenes"):
        for p in (ROOT / pkg).rglob("*.py"):
            n = len(p.read_text(encoding="utf-8").splitlines())
            if n > 600:
                over[str(p.relative_to(ROOT))] = n
    assert not over, f"modules over 600 lines (split them by concern): {over}"


def test_split_modules_keep_their_old_import_paths():
    """sim.generate and sim.io.dataset were split (issue 18 C); every name they had is still there,
    the same object as in its new module (callers, tests and Ray's pickled references keep working)."""
    import importlib

    moved = {
        "sim.generate": {
            "sim.generation.inputs": ["sensor_seed", "load_rules", "default_rules", "_check_frames", "_check_workers",
                                      "_frame_format", "_scene", "_rig", "_scene_json", "_portable_scene"],
            "sim.generation.plan": ["Plan", "_Context", "_Job"],
            "sim.generation.drive": ["_drive_setup", "_drive_jobs", "_drive_stats"],
            "sim.generation.frames": ["_camera_files", "encode_workers", "_cast_chunk", "encode_frame", "run_chunk",
                                      "_prepare"],
            "sim.generation.execute": ["build_plan", "_run_serial", "_execute", "_write_jobs", "_write_scenario"],
            "sim.generation.plan_generate": ["_plan_generate"],
            "sim.generation.plan_placerec": ["_plan_placerec"]},
        "sim.io.dataset": {
            "sim.io.dataset_index": ["FORMAT", "FORMAT_VERSION", "FRAME_DIGITS", "plain", "jsonl_line", "frame_id",
                                     "_read_json_dict", "_sha256", "_sha256_file", "_record_problem"],
            "sim.io.dataset_writer": ["DatasetWriter"],
            "sim.io.dataset_verify": ["VerifyReport", "verify"],
            "sim.io.dataset_reader": ["SensorData", "Frame", "Dataset", "open", "_load_file", "_load_file_raw"],
            "sim.io.dataset_kitti": ["SENSOR_FROM_OPTICAL", "own_kitti", "export_kitti", "_kitti_row"]},
    }
    for old, parts in moved.items():
        o = importlib.import_module(old)
        for new, names in parts.items():
            n = importlib.import_module(new)
            for name in names:
                assert getattr(o, name) is getattr(n, name), (old, new, name)
    import sim.generate as G
    assert callable(G.generate) and callable(G.generate_placerec)
