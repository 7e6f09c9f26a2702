"""The Examples sections of the public API run as doctests (no +SKIP): each module below must
have at least one example, and every example must pass."""

import doctest
import importlib

import pytest

MODULES = ["nwmr_cosim.trajectories", "nwmr_cosim.controllers", "nwmr_cosim.controllers.base",
           "nwmr_cosim.tracking", "nwmr_cosim.metrics", "nwmr_cosim.ops", "nwmr_cosim.codegen",
           "nwmr_cosim.scenarios", "nwmr_cosim.scenario_rules", "nwmr_cosim.plant", "nwmr_cosim.fmu_instance",
           "nwmr_cosim.loop", "nwmr_cosim.sensors", "nwmr_cosim.master", "nwmr_cosim.analysis",
           "nwmr_cosim.sampling", "nwmr_cosim.io", "nwmr_cosim.report", "nwmr_cosim.claims",
           "nwmr_cosim.trampoline"]


@pytest.mark.parametrize("name", MODULES)
def test_examples_run(name):
    mod = importlib.import_module(name)
    res = doctest.testmod(mod, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE,
                          verbose=False, report=True)
    assert res.attempted > 0, f"{name} has no Examples"
    assert res.failed == 0


def test_a_failing_example_is_reported():
    # the runner above must be able to fail: a wrong expected value counts as a failure
    import types
    mod = types.ModuleType("fake")
    mod.__doc__ = ">>> 1 + 1\n3\n"
    res = doctest.testmod(mod, report=False)
    assert (res.attempted, res.failed) == (1, 1)
