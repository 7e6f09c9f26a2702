"""The Examples sections of the public API run as doctests (no +SKIP): each module below must
have at least one example, and every example must pass."""

import doctest
import importlib

import nwmr_cosim

import pytest

MODULES = ["nwmr_cosim.laws.trajectories", "nwmr_cosim.controllers", "nwmr_cosim.controllers.base",
           "nwmr_cosim.laws.tracking", "nwmr_cosim.laws.metrics", "nwmr_cosim.core.ops", "nwmr_cosim.export.codegen",
           "nwmr_cosim.scenario.scenario", "nwmr_cosim.scenario.files", "nwmr_cosim.scenario.rules", "nwmr_cosim.fmi.plant", "nwmr_cosim.fmi.instance",
           "nwmr_cosim.sim.engine", "nwmr_cosim.sim.sensors", "nwmr_cosim.sim.master", "nwmr_cosim.analysis",
           "nwmr_cosim.core.sampling", "nwmr_cosim.core.io", "nwmr_cosim.paper.tables", "nwmr_cosim.laws.paper_claims",
           "nwmr_cosim.claims.verdicts",
           "nwmr_cosim.fmi.trampoline", "nwmr_cosim.api", "nwmr_cosim.core.frames",
           "nwmr_cosim.analysis.loops", "nwmr_cosim.core.version", "nwmr_cosim.core.args",
           "nwmr_cosim.core.errors", "nwmr_cosim"]


@pytest.mark.parametrize("name", MODULES)
def test_examples_run(name):
    mod = importlib.import_module(name)
    # ``nc`` is in every example's namespace, as python-control's doctests have ``ct``
    res = doctest.testmod(mod, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE,
                          verbose=False, report=True, extraglobs={"nc": nwmr_cosim})
    assert res.attempted > 0, f"{name} has no Examples"
    assert res.failed == 0


@pytest.mark.slow       # runs, exports and analyses; the api module's own examples stay fast
def test_docs_python_md_runs():
    """docs/python.md: the three jobs from Python, as the page shows them."""
    from pathlib import Path
    page = Path(__file__).resolve().parents[1] / "docs" / "python.md"
    res = doctest.testfile(str(page), module_relative=False, verbose=False, report=True,
                           optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert res.attempted >= 15 and res.failed == 0


def test_the_front_door_reaches_every_public_name():
    import nwmr_cosim as nc
    assert all(hasattr(nc, n) for n in nc.__all__)
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        nc.nothing


def test_a_failing_example_is_reported():
    # the runner above must be able to fail: a wrong expected value counts as a failure
    import types
    mod = types.ModuleType("fake")
    mod.__doc__ = ">>> 1 + 1\n3\n"
    res = doctest.testmod(mod, report=False)
    assert (res.attempted, res.failed) == (1, 1)
