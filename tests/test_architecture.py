"""docs/architecture.md is kept true by this test: the real import graph of `nwmr_cosim` and
`fmu_build`, computed with `ast` from the sources (imports inside functions count, and so
does a string constant that is exactly a module's dotted name, as in the front door's table of
lazy names), must obey four rules:

1. no import cycle between modules;
2. no import cycle between packages, and every import between packages goes down the page's
   layer table (one row per package: a package imports only packages of lower layers);
3. an import inside a function is kept only for a heavy optional dependency (HEAVY) or with a
   one-line reason in a comment on its line;
4. no module imports another module's `_private` name, nor reads a private attribute it does
   not define itself (``plant._vars``: an object another module made), unless the line says
   why (a third-party library's private API);
5. no two modules share a file name (``__init__``/``__main__`` aside), so a file's name says
   which job it is;
6. no module imports a package root (``import nwmr_cosim``, ``from .. import __version__``):
   that arrow goes up through the front door;
7. no public name of ``nc`` is the name of a top-level module or subpackage of ``nwmr_cosim``
   (``nc.sweep`` the function and ``nwmr_cosim.sweep`` the package would share one attribute).

Each rule has a test that it fails on a planted violation.
"""

import ast
import functools
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "architecture.md"
PACKAGES = ("nwmr_cosim", "fmu_build")
# imported where they are used: each costs 0.3-3 s or hundreds of MB, and most commands never
# need it (CasADi only traces controllers, matplotlib only draws, dask only distributes)
HEAVY = {"casadi", "matplotlib", "dask", "distributed", "pythonfmu", "libcosimpy", "rumoca",
         "pymoca", "ecospy", "PIL"}
SHIPPED = ("nwmr_cosim", "export", "templates")   # copied into pythonfmu FMUs, never imported


@functools.cache
def _parse(source):
    # each module is parsed once per session; the rules only read the trees
    return ast.parse(source)


@functools.cache
def _modules():
    """{dotted name: path} of every module of the packages (package __init__ as the package)."""
    mods = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if tuple(parts[:3]) == SHIPPED:
                continue
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = path
    return mods


def _resolve(mod, is_package, node):
    """(absolute dotted names an import statement or module-name string refers to, names)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names], []
    if isinstance(node, ast.Constant):
        return [node.value], []
    base = mod.split(".") if is_package else mod.split(".")[:-1]
    if node.level:
        base = base[:len(base) - node.level + 1]
        prefix = ".".join(base + ([node.module] if node.module else []))
    else:
        prefix = node.module or ""
    return [prefix] + [f"{prefix}.{a.name}" for a in node.names], [a.name for a in node.names]


def _known(name, mods):
    while name and name not in mods:      # the longest known module the name lies in
        name = name.rpartition(".")[0]
    return name


def imports_of(mod, is_package, source, mods):
    """Every import of module `mod` (its source text): dicts with the package modules it
    reaches (`deps`), its top-level external module (`external`), the names it imports,
    whether it sits inside a function, its line and that line's comment."""
    tree = _parse(source)
    lines = source.splitlines()
    inside = set()
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for node in ast.walk(fn):
                if node is not fn:
                    inside.add(id(node))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant):
            if not (isinstance(node.value, str) and node.value in mods):
                continue
        elif not isinstance(node, (ast.Import, ast.ImportFrom)):
            continue
        targets, names = _resolve(mod, is_package, node)
        deps = {k for k in (_known(t, mods) for t in targets) if k and k != mod and k not in PACKAGES}
        external = None
        if not isinstance(node, ast.Constant) and not deps and not getattr(node, "level", 0):
            first = targets[0].split(".")[0]
            if first not in PACKAGES:
                external = first
        line = lines[node.lineno - 1] if not isinstance(node, ast.Constant) else ""
        out.append({"deps": deps, "external": external, "names": names,
                    "function": id(node) in inside and not isinstance(node, ast.Constant),
                    "line": node.lineno, "comment": line.partition("#")[2].strip(),
                    "from_module": targets[0] if isinstance(node, ast.ImportFrom) else None})
    return out


@functools.cache
def _all_imports_cached():
    mods = _modules()
    return {m: imports_of(m, p.name == "__init__.py", p.read_text(encoding="utf-8"), mods)
            for m, p in mods.items()}


def _all_imports():
    return {m: [dict(i) for i in imps] for m, imps in _all_imports_cached().items()}


def import_graph(imports=None):
    """{module: set of package modules it imports}, from the source (any nesting level)."""
    imports = _all_imports() if imports is None else imports
    return {m: set().union(*[i["deps"] for i in imps]) if imps else set()
            for m, imps in imports.items()}


def cycles(graph):
    """The strongly connected components with more than one node (Tarjan), sorted."""
    index, low, stack, on, out, n = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = n[0]
        n[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def package_of(mod):
    """nwmr_cosim.sim.engine -> nwmr_cosim.sim; nwmr_cosim.cli -> nwmr_cosim.cli (a module on
    top); fmu_build.* -> fmu_build; the package faces themselves -> themselves."""
    parts = mod.split(".")
    if parts[0] == "fmu_build":
        return "fmu_build"
    if len(parts) == 1:
        return mod
    return ".".join(parts[:2])


def package_graph(graph):
    pg = {}
    for m, deps in graph.items():
        a = package_of(m)
        pg.setdefault(a, set())
        for d in deps:
            b = package_of(d)
            if b != a:
                pg[a].add(b)
    return pg


def page_layers(text=None):
    """{package: layer} from the page's table rows `| <layer> | `package` | ...`."""
    text = PAGE.read_text(encoding="utf-8") if text is None else text
    rows = re.findall(r"^\|\s*(\d+)\s*\|\s*`([\w.]+)`\s*\|", text, re.M)
    if not rows:
        pytest.fail("docs/architecture.md has no layer table (rows '| <layer> | `package` | ... |')")
    layers = {}
    for n, m in rows:
        assert m not in layers, f"docs/architecture.md lists {m} twice"
        layers[m] = int(n)
    return layers


def edges_against(layers, pgraph):
    """Every import between packages that does not go to a strictly lower layer."""
    return sorted(f"{a} (layer {layers[a]}) imports {b} (layer {layers[b]})"
                  for a, deps in pgraph.items() for b in deps
                  if a in layers and b in layers and layers[b] >= layers[a])


def lazy_without_reason(imports):
    """Imports inside functions that are neither of a HEAVY module nor carry a reason."""
    bad = []
    for m, imps in imports.items():
        for i in imps:
            if not i["function"]:
                continue
            heavy = i["external"] in HEAVY
            if not heavy and not i["comment"]:
                what = ", ".join(sorted(i["deps"])) or i["external"]
                bad.append(f"{m}:{i['line']} imports {what} inside a function without a reason")
    return sorted(bad)


def private_attributes(mod, is_package, source, mods):
    """`alias._name` where alias is a package module this module imported (``import
    fmu_build.sampled_fmu``, ``from . import native``): the same reach into another module's
    private names as an import of them."""
    tree = _parse(source)
    aliases = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:              # import a.b binds a; import a.b as c binds c
                if a.asname:
                    aliases[a.asname] = a.name
                else:
                    aliases[a.name.split(".")[0]] = a.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom):
            targets, names = _resolve(mod, is_package, node)
            for a, full in zip(node.names, targets[1:]):
                if full in mods:
                    aliases[a.asname or a.name] = full
    def dotted(node):
        parts = []
        while isinstance(node, ast.Attribute):
            parts.append(node.attr)
            node = node.value
        return ".".join([node.id] + parts[::-1]) if isinstance(node, ast.Name) else None

    bad = []
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Attribute) and node.attr.startswith("_")
                and not node.attr.startswith("__")):
            continue
        name = dotted(node.value)
        if name is None or name.split(".")[0] not in aliases:
            continue
        first, _, rest = name.partition(".")
        full = aliases[first] + ("." + rest if rest else "")
        if full in mods and full != mod:
            bad.append(f"{mod}:{node.lineno} uses {node.attr} of {full}")
    return bad


def foreign_private_reads(mod, source):
    """`expr._name` where expr is not self / cls and this module never binds `_name` (no def,
    class, assignment, argument or import of it): a private attribute of an object another
    module made. A comment on the line is the reason that keeps it (a library's private API)."""
    tree = _parse(source)
    lines = source.splitlines()
    owned = set()
    for n in ast.walk(tree):
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            owned.add(n.name)
        elif isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store):
            owned.add(n.id)
        elif isinstance(n, ast.Attribute) and isinstance(n.ctx, (ast.Store, ast.Del)):
            owned.add(n.attr)
        elif isinstance(n, ast.arg):
            owned.add(n.arg)
        elif isinstance(n, ast.alias):
            owned.add(n.asname or n.name.split(".")[0])
    # a library module's documented underscore names (os._exit, sys._getframe) are its API
    libraries = {a.asname or a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import)
                 for a in n.names if a.name.split(".")[0] not in PACKAGES}
    bad = []
    for n in ast.walk(tree):
        if not (isinstance(n, ast.Attribute) and n.attr.startswith("_") and not n.attr.startswith("__")):
            continue
        if isinstance(n.value, ast.Name) and n.value.id in ({"self", "cls"} | libraries):
            continue
        if n.attr in owned or lines[n.lineno - 1].partition("#")[2].strip():
            continue
        bad.append(f"{mod}:{n.lineno} reads {ast.unparse(n)}")
    return sorted(set(bad))


def shared_file_names(paths):
    """{file name: [paths]} of the module files that share a name (``__init__``/``__main__``
    aside)."""
    by = {}
    for p in paths:
        if p.name not in ("__init__.py", "__main__.py"):
            by.setdefault(p.name, []).append(p.relative_to(ROOT).as_posix())
    return {k: sorted(v) for k, v in sorted(by.items()) if len(v) > 1}


def root_imports(mod, is_package, source, mods):
    """Import statements of `mod` that reach a package root itself (``import nwmr_cosim``,
    ``from nwmr_cosim import __version__``, ``from .. import x`` where x is no module), not
    one of its modules. (A string naming the package, as importlib.resources' anchor of the
    package data, imports none of its names.)"""
    bad = []
    for node in ast.walk(_parse(source)):
        if isinstance(node, ast.Import):
            hits = [a.name for a in node.names if a.name in PACKAGES]
        elif isinstance(node, ast.ImportFrom):
            targets, names = _resolve(mod, is_package, node)
            if targets[0] not in PACKAGES:
                continue
            hits = [f"{targets[0]}.{n}" for n, full in zip(names, targets[1:]) if full not in mods]
        else:
            continue
        bad += [f"{mod}:{node.lineno} imports {h} (a package root)" for h in hits]
    return bad


def names_that_are_modules(public, mods, package="nwmr_cosim"):
    """Public names of a package (the front door by default) that equal one of its modules or
    subpackages (a lazily loaded name would lose its attribute to the module once imported)."""
    depth = package.count(".") + 1
    tops = {m.split(".")[depth] for m in mods if m.startswith(package + ".")}
    return sorted(set(public) & tops)


def private_imports(imports):
    """`from other_module import _name` of a package module (not the module itself)."""
    bad = []
    for m, imps in imports.items():
        for i in imps:
            if i["from_module"] is None or not i["deps"]:
                continue
            for n in i["names"]:
                if n.startswith("_") and not n.startswith("__"):
                    bad.append(f"{m}:{i['line']} imports {n} from {i['from_module']}")
    return sorted(bad)


# ---------------------------------------------------------------------------------------------
# the rules on the real code

def test_no_module_cycles():
    assert cycles(import_graph()) == []


@pytest.mark.slow
def test_every_package_has_a_row_and_imports_go_down_the_layers():
    layers = page_layers()
    pgraph = package_graph(import_graph())
    assert sorted(set(pgraph) - set(layers)) == [], "packages missing from docs/architecture.md"
    assert sorted(set(layers) - set(pgraph)) == [], "rows of docs/architecture.md name no package"
    assert cycles(pgraph) == []
    assert edges_against(layers, pgraph) == []


@pytest.mark.slow
def test_imports_inside_functions_are_heavy_or_give_a_reason():
    assert lazy_without_reason(_all_imports()) == []


@pytest.mark.slow
def test_no_module_imports_a_private_name_of_another():
    assert private_imports(_all_imports()) == []
    mods = _modules()
    assert sorted(b for m, p in mods.items()
                  for b in private_attributes(m, p.name == "__init__.py", p.read_text(encoding="utf-8"),
                                              mods)) == []


def test_no_module_reads_a_private_attribute_it_does_not_define():
    assert sorted(b for m, p in _modules().items()
                  for b in foreign_private_reads(m, p.read_text(encoding="utf-8"))) == []


def test_no_two_modules_share_a_file_name():
    paths = [p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")]
    assert len(paths) > 50
    assert shared_file_names(paths) == {}


def test_no_module_imports_a_package_root():
    mods = _modules()
    assert sorted(b for m, p in mods.items() if m not in PACKAGES
                  for b in root_imports(m, p.name == "__init__.py", p.read_text(encoding="utf-8"),
                                        mods)) == []


def test_no_public_name_is_a_module_of_the_package():
    import nwmr_cosim as nc
    assert names_that_are_modules(nc.__all__, _modules()) == []
    # nwmr_cosim.analysis loads its names lazily too (its function cascade lives in cascade_model)
    import nwmr_cosim.analysis as an
    assert names_that_are_modules(an.__all__, _modules(), "nwmr_cosim.analysis") == []


def unlisted_modules(text, mods):
    """Modules of nwmr_cosim / fmu_build whose file name the page's tree (the block from
    ``nwmr_cosim/`` to the layer table) does not name, and the folders it does not name."""
    tree = text[text.index("    nwmr_cosim/\n"):text.index("## Packages by layer")]
    words = set(re.findall(r"[\w.]+", tree))
    out = []
    for m in mods:
        parts = m.split(".")
        if len(parts) > 1 and parts[-1] != "__main__" and not {parts[-1], parts[-1] + ".py"} & words:
            out.append(m)
    return sorted(out)


def test_the_page_names_every_module():
    assert unlisted_modules(PAGE.read_text(encoding="utf-8"), _modules()) == []
    assert unlisted_modules("    nwmr_cosim/\n  sim/ engine runner\n## Packages by layer",
                            ["nwmr_cosim.sim", "nwmr_cosim.sim.engine", "nwmr_cosim.sim.loop"]) == [
        "nwmr_cosim.sim.loop"]


def test_the_version_has_one_value():
    import tomllib
    import nwmr_cosim as nc
    from nwmr_cosim.core.version import __version__
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    assert nc.__version__ == __version__ == project["version"]


@pytest.mark.slow
def test_the_named_edges_of_issue_10_and_18_are_gone():
    g = import_graph()
    assert "nwmr_cosim.sim.master" not in g["nwmr_cosim.scenario.scenario"]
    assert not {"nwmr_cosim.controllers", "nwmr_cosim.laws.trajectories"} & g["nwmr_cosim.paper.tables"]
    # what computes never imports what presents; figures never start a simulation
    assert not any(d.startswith("nwmr_cosim.paper") for d in g["nwmr_cosim.sim.runner"])
    for fig in ("nwmr_cosim.paper.figures", "nwmr_cosim.paper.sliding"):
        assert not any(d.startswith(("nwmr_cosim.sim", "nwmr_cosim.paper.study")) for d in g[fig]), fig


# ---------------------------------------------------------------------------------------------
# each check fails on a planted violation

def _planted(mod, src):
    mods = _modules()
    return {mod: imports_of(mod, False, src, mods)}


@pytest.mark.slow
def test_a_planted_module_cycle_is_found():
    g = import_graph()
    low, high = "nwmr_cosim.controllers.base", "nwmr_cosim.sim.runner"
    seen, todo = set(), [high]            # high reaches low today (runner -> controllers -> base)
    while todo:
        for d in g[todo.pop()] - seen:
            seen.add(d)
            todo.append(d)
    assert low in seen
    src = "def f():\n    from ..sim.runner import run_one  # planted\n    return run_one\n"
    g[low] = g[low] | import_graph(_planted(low, src))[low]
    found = cycles(g)
    assert any(low in c and high in c for c in found), found
    # a string that is exactly a module name counts as an import
    g2 = import_graph()
    g2["nwmr_cosim.core.ops"] |= import_graph(_planted("nwmr_cosim.core.ops", 'M = "nwmr_cosim.cli"\n'))["nwmr_cosim.core.ops"]
    assert "nwmr_cosim.cli" in g2["nwmr_cosim.core.ops"]


@pytest.mark.slow
def test_a_planted_package_edge_against_the_layers_is_found():
    layers = page_layers()
    pg = package_graph(import_graph())
    assert edges_against(layers, pg) == []
    pg["nwmr_cosim.laws"].add("nwmr_cosim.paper")
    assert edges_against(layers, pg) == [
        f"nwmr_cosim.laws (layer {layers['nwmr_cosim.laws']}) imports nwmr_cosim.paper "
        f"(layer {layers['nwmr_cosim.paper']})"]
    pg["nwmr_cosim.paper"].add("nwmr_cosim.laws")
    assert any({"nwmr_cosim.laws", "nwmr_cosim.paper"} <= set(c) for c in cycles(pg))


def test_a_planted_lazy_import_without_reason_is_found():
    src = ("import math\n"
           "def f():\n    import json\n    from ..core.errors import UserError\n"
           "    import casadi\n    from .rules import check_name  # the rules import this module\n"
           "    return json, UserError, casadi, check_name\n")
    bad = lazy_without_reason(_planted("nwmr_cosim.scenario.scenario", src))
    assert bad == ["nwmr_cosim.scenario.scenario:3 imports json inside a function without a reason",
                   "nwmr_cosim.scenario.scenario:4 imports nwmr_cosim.core.errors inside a "
                   "function without a reason"]


def test_a_planted_private_import_is_found():
    src = "from ..core.io import json_safe, _tmp_name\nfrom os import _exit\n"
    assert private_imports(_planted("nwmr_cosim.sim.runner", src)) == [
        "nwmr_cosim.sim.runner:1 imports _tmp_name from nwmr_cosim.core.io"]
    src = "import fmu_build.build\nfrom ..core import io\nx = io._tmp(fmu_build.build._guid, io.ok)\n"
    assert sorted(private_attributes("nwmr_cosim.sim.runner", False, src, _modules())) == [
        "nwmr_cosim.sim.runner:3 uses _guid of fmu_build.build",
        "nwmr_cosim.sim.runner:3 uses _tmp of nwmr_cosim.core.io"]


def test_a_planted_foreign_private_read_is_found():
    src = ("class A:\n    def __init__(self):\n        self._mine = 1\n"
           "def f(plant, owner, a):\n    v = plant._vars['m0']\n    owner._log_message(3)\n"
           "    os._exit(0)\n    client.sync(client._run)  # dask's private coroutine: no timeout\n"
           "    return a._mine, self._x, import_module('os')._exit\n"
           "import os\n")
    assert foreign_private_reads("nwmr_cosim.x", src) == [
        "nwmr_cosim.x:5 reads plant._vars", "nwmr_cosim.x:6 reads owner._log_message",
        "nwmr_cosim.x:9 reads import_module('os')._exit"]


def test_planted_shared_file_names_are_found():
    paths = [ROOT / "nwmr_cosim" / "sim" / "report.py", ROOT / "nwmr_cosim" / "paper" / "report.py",
             ROOT / "nwmr_cosim" / "sim" / "__init__.py", ROOT / "nwmr_cosim" / "paper" / "__init__.py",
             ROOT / "fmu_build" / "__main__.py", ROOT / "nwmr_cosim" / "__main__.py",
             ROOT / "nwmr_cosim" / "api.py"]
    assert shared_file_names(paths) == {"report.py": ["nwmr_cosim/paper/report.py",
                                                      "nwmr_cosim/sim/report.py"]}


def test_planted_root_imports_are_found():
    mods = _modules()
    src = ("import nwmr_cosim\nimport nwmr_cosim.core.io\nfrom nwmr_cosim import __version__\n"
           "from .. import core, __version__\nfrom ..core import io\nimport fmu_build\n"
           "from . import runner\n")
    assert root_imports("nwmr_cosim.sim.x", False, src, mods) == [
        "nwmr_cosim.sim.x:1 imports nwmr_cosim (a package root)",
        "nwmr_cosim.sim.x:3 imports nwmr_cosim.__version__ (a package root)",
        "nwmr_cosim.sim.x:4 imports nwmr_cosim.__version__ (a package root)",
        "nwmr_cosim.sim.x:6 imports fmu_build (a package root)"]


def test_a_planted_public_name_that_is_a_module_is_found():
    mods = _modules()
    assert names_that_are_modules(["run", "sweep", "claims", "montecarlo", "Scenario"], mods) == [
        "claims", "montecarlo"]
    assert names_that_are_modules(["cascade", "margins", "linear"], mods, "nwmr_cosim.analysis") == [
        "linear"]


@pytest.mark.slow
def test_a_row_naming_no_package_and_a_missing_row_are_seen():
    layers = page_layers("| 0 | `nwmr_cosim.core` | x |\n| 1 | `nwmr_cosim.nothing` | y |\n")
    pg = package_graph(import_graph())
    assert set(layers) - set(pg) == {"nwmr_cosim.nothing"}
    assert "nwmr_cosim.sim" in set(pg) - set(layers)


def test_every_exhaustive_test_is_also_slow_and_deselected_by_default(request):
    """The tiers (tests/conftest.py, README "Tests"): `--exhaustive` adds tests to the default
    run and never to the fast subset, so every exhaustive test is also marked slow; without the
    flag none of them runs."""
    seen = getattr(request.config, "nwmr_exhaustive", None)
    if seen is None or not any(n.startswith("tests/test_platform_runs.py") for n, _ in seen):
        pytest.skip("run on a part of the suite: the conftest did not see the whole collection")
    assert [n for n, slow in seen if not slow] == []
    if not request.config.getoption("--exhaustive"):
        assert not {i.nodeid for i in request.session.items} & {n for n, _ in seen}
