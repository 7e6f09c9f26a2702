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
    module = __import__("importlib").import_module(obj.__module__)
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


PLOTTING = ("matplotlib", "PIL", "pandas", "casadi", "dask", "distributed", "control")


def plotting_modules_after_help(before=""):
    """The plotting (and other heavy) libraries loaded by ``help(nc)`` and reading every public
    name's docstring, in a fresh interpreter that first runs `before` (sorted list of str)."""
    import os
    import subprocess
    import sys
    from pathlib import Path
    code = (f"{before}\n"
            "import io, contextlib, sys\n"
            "import nwmr_cosim as nc\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    help(nc)\n"
            "docs = [getattr(nc, n).__doc__ for n in nc.__all__]\n"
            "assert all(d for n, d in zip(nc.__all__, docs) if callable(getattr(nc, n)))\n"
            f"print(sorted(m for m in sys.modules if m.split('.')[0] in {PLOTTING!r}))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1]),
                            "PAGER": "cat"})
    assert r.returncode == 0, r.stderr
    return eval(r.stdout.strip().splitlines()[-1])     # the list the child printed


def test_help_imports_no_plotting_library():
    """``help(nc)`` and every public name's docstring load no matplotlib, nor python-control
    (which imports it), pandas, casadi or dask (2.4 s before issue 27's item 7)."""
    assert plotting_modules_after_help() == []


def test_a_planted_plotting_import_is_seen():
    """The probe sees a plotting library that something loaded (the check can fail)."""
    assert "PIL" in plotting_modules_after_help("import PIL")


def test_the_analysis_names_are_the_functions_themselves():
    """No stand-ins at the door: ``nc.inner_loop`` is the function (its signature, source and
    pickling are python's own), and reaching it loads no python-control."""
    import pickle
    import nwmr_cosim.analysis.loops as loops
    import nwmr_cosim.analysis.pipeline as pipeline
    import nwmr_cosim.analysis.result as result
    assert (nc.inner_loop, nc.cascade_loop, nc.loop_margins) == \
        (loops.inner_loop, loops.cascade_loop, loops.loop_margins)
    assert (nc.analyze, nc.write_analysis, nc.AnalysisResult) == \
        (pipeline.analyze, pipeline.write_analysis, result.AnalysisResult)
    assert pickle.loads(pickle.dumps(nc.loop_margins)) is nc.loop_margins
    assert inspect.signature(nc.loop_margins).parameters["epsw"].default == 0.01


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
