"""pytest plugin of bench/bench_suite.py: for every test phase (setup, call, teardown) the wall
time and the CPU time (user + sys of the worker and of the children it has waited for), one
JSON line per phase into ``$SUITE_PROFILE_DIR/<xdist worker>.jsonl``.

    SUITE_PROFILE_DIR=/tmp/p PYTHONPATH=bench python -m pytest -q -p suite_profile
"""

import json
import os
import resource
import time

import pytest


def _cpu():
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _record(item, phase):
    t0, c0 = time.monotonic(), _cpu()
    yield
    row = {"id": item.nodeid, "phase": phase, "wall": time.monotonic() - t0, "cpu": _cpu() - c0,
           "slow": item.get_closest_marker("slow") is not None}
    name = os.environ.get("PYTEST_XDIST_WORKER", "main")
    with open(os.path.join(os.environ["SUITE_PROFILE_DIR"], f"{name}.jsonl"), "a") as f:
        f.write(json.dumps(row) + "\n")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_setup(item):
    yield from _record(item, "setup")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_call(item):
    yield from _record(item, "call")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_teardown(item):
    yield from _record(item, "teardown")
