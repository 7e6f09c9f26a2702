"""Issue 27, item 1: every public name of ``import nwmr_cosim as nc`` keeps its meaning,
whatever was imported before or after it.

A package attribute is shared by a public name and a submodule of the same name: importing
``nwmr_cosim.sweep.store`` used to rebind ``nc.sweep`` from the function to the subpackage. The
check runs in fresh interpreters (the module cache of this test process proves nothing), in
both orders: names first, then every module of the package; every module first, then the names.
"""

import json
import subprocess
import sys

import pytest

from dask_procs import ROOT, env_with

PROBE = r"""
import importlib, json, pkgutil, sys
import nwmr_cosim as nc

def modules():
    out = []
    for m in pkgutil.walk_packages(nc.__path__, "nwmr_cosim."):
        if ".templates." in m.name or m.name.endswith(".templates") or m.name.endswith("__main__"):
            continue        # shipped inside pythonfmu FMUs; imported there, not here
        out.append(m.name)
    return out

def meaning(name):
    v = getattr(nc, name)
    return [type(v).__name__, getattr(v, "__module__", None) or "", getattr(v, "__qualname__", None)
            or getattr(v, "__name__", None) or repr(v)[:80]]

order = sys.argv[1]
names = [n for n in nc.__all__ if n != "__version__"]
before = {}
if order == "names-first":
    before = {n: meaning(n) for n in names}
failed = []
for m in modules():
    try:
        importlib.import_module(m)
    except ImportError as exc:      # an optional heavy dependency: says which
        failed.append([m, str(exc)])
after = {n: meaning(n) for n in names}
table = {n: [type(getattr(importlib.import_module(mod), attr)).__name__] for n, (mod, attr) in nc._API.items()}
print(json.dumps({"before": before, "after": after, "table": table, "failed": failed}))
"""


@pytest.mark.slow
@pytest.mark.parametrize("order", ["names-first", "modules-first"])
def test_every_public_name_is_what_the_table_says_after_every_module_is_imported(order):
    p = subprocess.run([sys.executable, "-c", PROBE, order], capture_output=True, text=True,
                       timeout=300, env=env_with(), cwd=ROOT)
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert res["failed"] == [], res["failed"]
    after = res["after"]
    for name, meaning in after.items():
        assert meaning[0] != "module", f"nc.{name} is a module: {meaning}"
        assert meaning[0] == res["table"][name][0], (name, meaning, res["table"][name])
    if order == "names-first":
        assert res["before"] == after


def test_a_subpackage_named_like_a_public_name_would_be_seen(tmp_path):
    """The probe can fail: a package whose public name `thing` is also a submodule loses the
    function as soon as the submodule is imported."""
    pkg = tmp_path / "pkg"
    (pkg / "thing").mkdir(parents=True)
    (pkg / "__init__.py").write_text(
        "import importlib\n_API = {'thing': ('pkg.impl', 'thing')}\n__all__ = ['thing']\n"
        "def __getattr__(n):\n    m, a = _API[n]\n    v = getattr(importlib.import_module(m), a)\n"
        "    globals()[n] = v\n    return v\n")
    (pkg / "impl.py").write_text("def thing():\n    return 1\n")
    (pkg / "thing" / "__init__.py").write_text("")
    (pkg / "thing" / "store.py").write_text("")
    code = ("import pkg, importlib; f = pkg.thing; importlib.import_module('pkg.thing.store'); "
            "print(type(pkg.thing).__name__)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                       cwd=tmp_path)
    assert p.stdout.strip() == "module", (p.stdout, p.stderr)
