"""The front door's docstrings, in the style of python-control's docstrings_test.py: every name
of ``nc.__all__`` has a numpydoc docstring whose Parameters match its signature (every
parameter documented, nothing documented that is not one), with Returns (functions), Raises
and an Examples section; the examples run here as doctests. Every field of ``Scenario`` is
documented. The data names (``BUILTINS``, ``CONTROLLERS``, ``__version__``) are described in the
front door's own docstring.

A planted docstring with each fault is seen (the checker can fail)."""

import dataclasses
import doctest
import inspect
import re
import warnings

import numpydoc.docscrape as npd
import pytest

import nwmr_cosim as nc

OPTIONS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE


def _callables():
    return [n for n in nc.__all__ if callable(getattr(nc, n))]


def _documented_names(items):
    """Parameter names of numpydoc entries ("a, b : float" documents a and b; "**params")."""
    out = set()
    for p in items:
        for name in p.name.split(","):
            name = name.strip().lstrip("*")
            if name:
                out.add(name)
    return out


def _signature_names(obj):
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):
        return []
    return [n for n, p in sig.parameters.items() if n != "self" and not n.startswith("_")]


def docstring_faults(obj, name=None):
    """What the docstring of a public function or class lacks (list of str, empty when none)."""
    name = name or getattr(obj, "__name__", repr(obj))
    if not (obj.__doc__ or "").strip():
        return [f"{name}: no docstring"]
    is_class = inspect.isclass(obj)
    is_exc = is_class and issubclass(obj, BaseException)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            doc = npd.ClassDoc(obj, config={"show_class_members": False}) if is_class else npd.FunctionDoc(obj)
        except Exception as exc:          # numpydoc refuses a malformed section
            return [f"{name}: docstring does not parse as numpydoc ({exc})"]
    faults = []
    if not doc["Summary"]:
        faults.append(f"{name}: no one-line summary")
    params = _signature_names(obj) if not is_exc else []
    documented = _documented_names(doc["Parameters"]) | _documented_names(doc["Other Parameters"])
    if is_class and dataclasses.is_dataclass(obj):     # a dataclass's fields are its parameters
        documented |= _documented_names(doc["Attributes"])
    if params and not (doc["Parameters"] or documented):
        faults.append(f"{name}: no Parameters section")
    for p in params:
        if p not in documented:
            faults.append(f"{name}: parameter {p!r} is not documented")
    if params or doc["Parameters"]:
        for p in sorted(_documented_names(doc["Parameters"]) - set(params)):
            faults.append(f"{name}: documents {p!r}, which is not a parameter")
    if not is_class and not doc["Returns"] and not doc["Yields"]:
        faults.append(f"{name}: no Returns section")
    if not is_exc and not doc["Raises"]:
        faults.append(f"{name}: no Raises section")
    if not any(">>>" in line for line in doc["Examples"]):
        faults.append(f"{name}: no Examples section with an example")
    return faults


@pytest.mark.parametrize("name", _callables())
def test_every_public_callable_has_a_full_numpydoc_docstring(name):
    assert docstring_faults(getattr(nc, name), name) == []


@pytest.mark.parametrize("name", _callables())
def test_the_examples_of_every_public_name_run(name):
    obj = getattr(nc, name)
    module = __import__("importlib").import_module(obj.__module__)   # a deferred name's too
    globs = {**vars(module), "nc": nc}        # as the module's own doctests see it
    tests = doctest.DocTestFinder(recurse=False).find(obj, name, globs=globs)
    runner = doctest.DocTestRunner(optionflags=OPTIONS)
    for t in tests:
        runner.run(t)
    res = runner.summarize(verbose=False)
    assert res.attempted > 0 and res.failed == 0


def test_every_scenario_field_is_documented():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        doc = npd.ClassDoc(nc.Scenario, config={"show_class_members": False})
    documented = _documented_names(doc["Parameters"]) | _documented_names(doc["Attributes"])
    fields = [f.name for f in dataclasses.fields(nc.Scenario)]
    assert fields and [f for f in fields if f not in documented] == []
    entries = {p.name: p for p in doc["Parameters"] + doc["Attributes"]}
    assert [f for f in fields if not "".join(entries[f].desc).strip()] == [], "fields without a description"


def test_the_data_names_are_described_at_the_door():
    data = [n for n in nc.__all__ if not callable(getattr(nc, n))]
    assert "BUILTINS" in data and "__version__" in data
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        doc = npd.NumpyDocString(nc.__doc__)
    assert sorted(set(data) - _documented_names(doc["Attributes"])) == []


@pytest.mark.xfail(strict=True, reason="nc.AnalysisResult is defined in analysis.pipeline, whose "
                   "package imports python-control (and with it matplotlib) at import: issue 27 "
                   "item 7 is open until the class lives in a module that imports neither")
def test_help_imports_no_plotting_library():
    """``help(nc)`` and every public name's docstring load no matplotlib (2.4 s before)."""
    import subprocess
    import sys
    code = ("import io, contextlib, sys\n"
            "import nwmr_cosim as nc\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    help(nc)\n"
            "docs = [getattr(nc, n).__doc__ for n in nc.__all__]\n"
            "assert all(d for n, d in zip(nc.__all__, docs) if callable(getattr(nc, n)))\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('matplotlib', 'PIL', 'pandas', 'casadi', 'dask', 'distributed')))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       env={**__import__("os").environ, "PYTHONPATH": str(__import__("pathlib").Path(
                           __file__).resolve().parents[1]), "PAGER": "cat"})
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]"


# ---------------------------------------------------------------------------------------------
# the checker fails on planted faults

def _planted(a, b=1, **params):
    """Do a thing.

    Parameters
    ----------
    a : int
        One.
    c : int
        Not a parameter.

    Returns
    -------
    int
    """


def test_planted_faults_are_found():
    assert docstring_faults(_planted, "f") == [
        "f: parameter 'b' is not documented", "f: parameter 'params' is not documented",
        "f: documents 'c', which is not a parameter", "f: no Raises section",
        "f: no Examples section with an example"]

    def nothing(x):
        pass
    assert docstring_faults(nothing, "g") == ["g: no docstring"]

    def good(x, *, y=2, **params):
        """Add.

        Parameters
        ----------
        x, y : float
            Terms.
        **params
            Ignored.

        Returns
        -------
        float

        Raises
        ------
        TypeError
            Not numbers.

        Examples
        --------
        >>> good(1)
        3
        """
        return x + y
    assert docstring_faults(good, "good") == []
    runner = doctest.DocTestRunner(optionflags=OPTIONS)
    for t in doctest.DocTestFinder(recurse=False).find(good, "good", globs={"good": good}):
        runner.run(t, out=lambda s: None)
    assert runner.summarize(verbose=False) == (0, 1)


def test_the_deferred_names_have_the_real_docstring_and_signature():
    """The analysis names reach the door as stand-ins (their module imports python-control and
    with it matplotlib); each has its function's docstring and parameters and calls it."""
    import importlib
    for name in nc._DEFERRED:
        stub = getattr(nc, name)
        module, attr = nc._API[name]
        real = getattr(importlib.import_module(module), attr)
        assert inspect.getdoc(stub) == inspect.getdoc(real), name
        a, b = inspect.signature(stub).parameters, inspect.signature(real).parameters
        assert [(p.name, p.kind) for p in a.values()] == [(p.name, p.kind) for p in b.values()], name
        assert [p.default for p in a.values() if isinstance(p.default, (int, float, str, type(None)))] == \
            [p.default for p in b.values() if isinstance(p.default, (int, float, str, type(None)))
             and not isinstance(a[p.name].default, nc._Default)], name
    import control as ct
    L = ct.tf([2.0], [1.0, 1.0, 0.0])
    from nwmr_cosim.analysis.loops import loop_margins
    assert nc.loop_margins(L) == loop_margins(L)
