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

# Modules over 600 lines that other work is splitting or growing right now; each is listed, none
# is exempt silently. Remove a line once its module is under the limit.
OVER_600_ALLOWED = {
    "sim/capture/rules.py",       # capture rules + sampler (validation work in progress)
    "sim/capture/vehicle.py",     # route, bicycle model, speed profile, schedules (motion moved out)
    "sim/generate.py",            # generation plans + execution (domain-randomization work in progress)
    "sim/io/dataset.py",          # dataset writer/reader/exports (reliability work in progress)
    "segmentation/train.py",      # config, training loop, evaluation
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
    assert "sim.io.real.kitti" in g["sim.capture.vehicle"] or "sim.io.real" in g["sim.capture.vehicle"]
    assert "sim.rigtypes" in g["sim.io.dataset"] and "sim.capture.rig" not in g["sim.io.dataset"]
    assert "sim.backends._post" in g["sim.backends.embree_raycast"]


def test_no_import_cycle_outside_the_registries():
    found = set(cycles(import_graph()))
    unexpected = [sorted(c) for c in found - REGISTRY_CYCLES]
    assert not unexpected, f"import cycles outside the registries: {unexpected}"
    # the cycles issue 18 named are gone for good
    g = import_graph()
    assert "sim.cli" not in g["sim.capture.cli_commands"]
    assert "sim.generate" not in g["sim.distributed"]
    assert "sim.backends.warp_raycast" not in g["sim.backends.embree_raycast"]
    assert not any(d.startswith("sim.capture") for d in g["sim.io.dataset"] | g["sim.io.real.export"])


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
    new = {k: v for k, v in over.items() if k not in OVER_600_ALLOWED}
    assert not new, f"modules over 600 lines (split them, or list them in OVER_600_ALLOWED with why): {new}"
