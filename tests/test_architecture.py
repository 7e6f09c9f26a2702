"""docs/architecture.md is kept true by this test: its layer table is the allowed import
direction, read from the page itself, and the real import graph of the package must obey it.

A module may import modules of its own layer or of lower layers (lower numbers), never of a
higher one; every module of the packages must have a row, and every row a module. A new
module, or a new import against the direction, fails here with the edge named. Imports inside
functions count (a lazy import is still a dependency), and so does a string constant that is
exactly a module's dotted name (the CLI's importlib dispatch table).
"""

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "architecture.md"
PACKAGES = ("nwmr_cosim", "fmu_build")


def _modules():
    """{dotted name: path} of every module of the packages (package __init__ as the package)."""
    mods = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            if "fmu_templates" in parts:      # shipped inside FMUs, never imported by the package
                continue
            mods[".".join(parts)] = path
    return mods


def _resolve(mod, is_package, node):
    """Absolute dotted names an import statement (or a module-name string) refers to."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    if isinstance(node, ast.Constant):
        return [node.value]
    base = mod.split(".") if is_package else mod.split(".")[:-1]
    if node.level:
        base = base[:len(base) - node.level + 1]
        prefix = ".".join(base + ([node.module] if node.module else []))
    else:
        prefix = node.module or ""
    return [prefix] + [f"{prefix}.{a.name}" for a in node.names]


def edges_of(mod, is_package, source, mods):
    """Package modules that module `mod` (its source text) imports."""
    deps = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Constant) and not (isinstance(node.value, str) and node.value in mods):
            continue
        if not isinstance(node, (ast.Import, ast.ImportFrom, ast.Constant)):
            continue
        for name in _resolve(mod, is_package, node):
            while name and name not in mods:      # the longest known module the name lies in
                name = name.rpartition(".")[0]
            if name and name != mod and name not in PACKAGES:
                deps.add(name)
    return deps


def import_graph():
    """{module: set of package modules it imports}, from the source (any nesting level)."""
    mods = _modules()
    return {m: edges_of(m, p.name == "__init__.py", p.read_text(encoding="utf-8"), mods)
            for m, p in mods.items()}


def page_layers(text=None):
    """{module: layer} from the page's table rows `| <layer> | `module` | ...`."""
    text = PAGE.read_text(encoding="utf-8") if text is None else text
    rows = re.findall(r"^\|\s*(\d+)\s*\|\s*`([\w.]+)`\s*\|", text, re.M)
    if not rows:
        pytest.fail("docs/architecture.md has no layer table (rows '| <layer> | `module` | ... |')")
    layers = {}
    for n, m in rows:
        assert m not in layers, f"docs/architecture.md lists {m} twice"
        layers[m] = int(n)
    return layers


def edges_against(layers, graph):
    """Every import from a lower layer to a higher one, as readable lines."""
    return sorted(f"{m} (layer {layers[m]}) imports {d} (layer {layers[d]})"
                  for m, deps in graph.items() for d in deps
                  if m in layers and d in layers and layers[d] > layers[m])


def test_every_module_has_a_layer_and_every_row_a_module():
    layers, mods = page_layers(), set(_modules())
    assert sorted(mods - set(layers)) == [], "modules missing from docs/architecture.md's table"
    assert sorted(set(layers) - mods) == [], "rows of docs/architecture.md name no module"


def test_imports_follow_the_layers():
    assert edges_against(page_layers(), import_graph()) == []


def test_the_named_edges_of_issue_10_are_gone():
    # the first stage does not reach into the master, the report does not rebuild upstream objects
    g = import_graph()
    assert "nwmr_cosim.sim.master" not in g["nwmr_cosim.scenario.scenario"]
    assert not {"nwmr_cosim.controllers", "nwmr_cosim.laws.trajectories"} & g["nwmr_cosim.paper.report"]


def test_the_checker_sees_a_new_edge_against_the_direction():
    # the check must be able to fail: a lazy relative import of a higher layer from a lower
    # module, and an importlib string, are both found and reported with the edge named
    layers, mods = page_layers(), _modules()
    low, high = "nwmr_cosim.controllers.base", "nwmr_cosim.sim.runner"
    assert layers[high] > layers[low]
    src = "def f():\n    from ..runner import run_one\n    return run_one\n"
    graph = {low: edges_of(low, False, src, mods)}
    assert graph[low] == {high}
    assert edges_against(layers, graph) == [
        f"{low} (layer {layers[low]}) imports {high} (layer {layers[high]})"]
    graph = {"nwmr_cosim.core.ops": edges_of("nwmr_cosim.core.ops", False, 'M = "nwmr_cosim.paper.study"\n', mods)}
    assert edges_against(layers, graph) != []
    # a same-layer or downward edge is allowed
    assert edges_against(layers, {high: {low}}) == []


def test_a_row_naming_no_module_and_a_missing_row_are_seen():
    layers = page_layers("| 0 | `nwmr_cosim.core.errors` | x |\n| 1 | `nwmr_cosim.nothing` | y |\n")
    assert set(layers) - set(_modules()) == {"nwmr_cosim.nothing"}
    assert "nwmr_cosim.sim.runner" in set(_modules()) - set(layers)
