"""Shared fixtures: the plant FMUs (built once per session) and a small fmpy wrapper that
instantiates one of them with its log captured.

    def test_x(plant):
        p = plant(2, "cs", params={"dm": 3.6})   # instantiated and initialised
        p.step(0.0, 0.01); x, = p.get("x")
"""

import os
import signal
from ctypes import CDLL, c_double

import numpy as np
import pytest

# Native exports default to every platform whose compiler is installed (issue 26). The suite
# builds hundreds of FMUs and only tests/test_platforms.py (and the cross-platform runs) read
# the other platforms' binaries: their builds name the platforms they need, the test of the
# default removes this variable, and every other build makes this machine's binary only.
os.environ.setdefault("NWMR_COSIM_PLATFORMS", "host")

# A machine with PYTHONDONTWRITEBYTECODE set (the development machine of this project is) compiles every
# module from source in every process: each of the suite's hundreds of commands and workers,
# and pytest's assertion rewriting of every test module in every xdist worker (measured: 38 %
# of the CPU of tests/test_small_refusals.py and test_load_refusals.py). The byte code goes to
# a cache of its own instead, outside the source tree, kept from run to run
# (PYTHONPYCACHEPREFIX, read by the tests' children too; README, "Tests").
def _seed_pycache(prefix):
    """A byte-code prefix ignores the interpreter's own `__pycache__` folders (the standard
    library's, site-packages'), so a first run would compile numpy, scipy, python-control, dask
    ... again in every process that starts before they are written (8 CPU-s for the first one).
    Once per interpreter, link those files into the prefix under the names Python looks for
    there (``prefix + <folder of the source>``); Python checks each against its source as
    always, and replaces (never writes into) a stale one."""
    import hashlib
    import sys
    import sysconfig
    tag = hashlib.sha256(f"{sys.prefix}\0{sys.version}".encode()).hexdigest()[:16]
    marker = os.path.join(prefix, f".seeded-{tag}")
    if os.path.exists(marker):
        return
    roots = {sysconfig.get_paths()[k] for k in ("stdlib", "platstdlib", "purelib", "platlib")}
    suffix = f".{sys.implementation.cache_tag}.pyc"
    for root in sorted(r for r in roots if os.path.isdir(r)):
        for folder, dirs, files in os.walk(root):
            if os.path.basename(folder) != "__pycache__":
                continue
            target = prefix + os.path.abspath(os.path.dirname(folder))
            os.makedirs(target, exist_ok=True)
            for name in files:
                if not name.endswith(suffix):
                    continue
                dst = os.path.join(target, name)
                if not os.path.exists(dst):
                    try:
                        os.link(os.path.join(folder, name), dst)
                    except OSError:
                        pass          # another filesystem or a race: compiled as before
    with open(marker, "w"):
        pass


_OWN_PYCACHE = None
if os.environ.get("PYTHONDONTWRITEBYTECODE") and not os.environ.get("PYTHONPYCACHEPREFIX"):
    import sys
    from fmu_build.cache import cache_dir
    _prefix = _OWN_PYCACHE = str(cache_dir() / "pycache")
    del os.environ["PYTHONDONTWRITEBYTECODE"]
    os.environ["PYTHONPYCACHEPREFIX"] = _prefix
    sys.dont_write_bytecode = False
    sys.pycache_prefix = _prefix
    _seed_pycache(_prefix)


def pytest_unconfigure(config):
    """The byte code of the tests' temporary scripts (user controllers, drivers in tmp_path)
    is not kept: its part of the byte-code cache goes with the run (the controller process)."""
    prefix = _OWN_PYCACHE
    if prefix and not hasattr(config, "workerinput"):
        import shutil
        import tempfile
        tmp = os.path.realpath(tempfile.gettempdir()).lstrip(os.sep)
        shutil.rmtree(os.path.join(prefix, tmp), ignore_errors=True)


def pytest_addoption(parser):
    parser.addoption("--exhaustive", action="store_true", default=False,
                     help="also run the tests marked exhaustive (the same checks at more points and "
                          "in more tools; what CI runs) and draw 30 kill instants per command")


def pytest_configure(config):
    if config.getoption("--exhaustive"):
        os.environ.setdefault("NWMR_KILL_INSTANTS", "30")
    # a suite started in the background of a non-interactive shell (nohup, `cmd &`) inherits
    # SIGINT (and SIGHUP) ignored, and so would every command the tests start and interrupt:
    # give the tests' children the default disposition back (a Python handler is reset to the
    # default at exec)
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if signal.getsignal(signal.SIGHUP) is signal.SIG_IGN:
        signal.signal(signal.SIGHUP, signal.SIG_DFL)


@pytest.hookimpl(tryfirst=True)        # before -m / -k deselect anything: it sees every test
def pytest_collection_modifyitems(config, items):
    """Without ``--exhaustive`` the tests marked exhaustive are deselected (README: the suite a
    newcomer runs; CI runs them all). The modules that hold slow tests run first, each module's
    tests together and in their order: under xdist (``--dist worksteal``, pyproject.toml) each
    worker starts with long tests and a module's fixtures are built by one worker, and the fast
    tests fill in at the end, where an idle worker steals what is left."""
    # every collected test marked exhaustive, with whether it is slow too (test_architecture)
    config.nwmr_exhaustive = [(item.nodeid, item.get_closest_marker("slow") is not None)
                              for item in items if item.get_closest_marker("exhaustive")]
    if not config.getoption("--exhaustive"):
        left = [item for item in items if item.get_closest_marker("exhaustive")]
        if left:
            config.hook.pytest_deselected(items=left)
            items[:] = [item for item in items if not item.get_closest_marker("exhaustive")]

    def module(item):
        return item.nodeid.split("::", 1)[0]
    position, slow = {}, set()
    for i, item in enumerate(items):
        position.setdefault(module(item), i)
        if item.get_closest_marker("slow"):
            slow.add(module(item))
    items.sort(key=lambda item: (module(item) not in slow, position[module(item)]))


@pytest.fixture
def disk_full_at(monkeypatch):
    """disk_full_at(suffix): from now on, an atomic write of a file whose name ends in suffix
    fails with ENOSPC (the rest are written), as a full disk would fail it."""
    import errno
    import nwmr_cosim.core.io as io_mod
    real = io_mod.atomic_write_bytes

    def arm(suffix):
        def full(path, data):
            if str(path).endswith(suffix):
                raise OSError(errno.ENOSPC, "No space left on device", str(path))
            return real(path, data)
        monkeypatch.setattr(io_mod, "atomic_write_bytes", full)
    return arm


@pytest.fixture(scope="session")
def plant_fmu_paths():
    """{2: path of NWMRPlant-fmi2.fmu, 3: path of NWMRPlant-fmi3.fmu}: the bundled build (made on
    first use), or the two FMUs in $NWMR_TEST_FMU_DIR when set (to test another build)."""
    import os
    from pathlib import Path
    if os.environ.get("NWMR_TEST_FMU_DIR"):
        return {v: Path(os.environ["NWMR_TEST_FMU_DIR"]) / f"NWMRPlant-fmi{v}.fmu" for v in (2, 3)}
    from nwmr_cosim.fmi.plant import bundled_fmu
    return {v: bundled_fmu(v) for v in (2, 3)}


@pytest.fixture(scope="session")
def fmi2_log_proxy(tmp_path_factory):
    """A C logger for FMI 2 that formats the printf-style message and hands it to the Python
    callable whose C pointer is the componentEnvironment: one per instance, no global state.

    (fmpy.logging.addLoggerProxy keeps the Python logger in one process-global variable: all
    FMI 2 instances then log to the last one registered, and to freed memory once that
    callback object is garbage-collected.)"""
    import subprocess
    d = tmp_path_factory.mktemp("log_proxy")
    (d / "proxy.c").write_text(r'''
#include <stdarg.h>
#include <stdio.h>
typedef void (*sink_t)(void *, const char *, int, const char *, const char *);
void log_proxy(void *env, const char *name, int status, const char *category, const char *fmt, ...) {
    char buf[4096];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt ? fmt : "", ap);
    va_end(ap);
    if (env) ((sink_t)env)(NULL, name, status, category, buf);
}
''')
    subprocess.run(["gcc", "-shared", "-fPIC", "-O1", "-o", str(d / "proxy.so"), str(d / "proxy.c")], check=True)
    return CDLL(str(d / "proxy.so")).log_proxy


@pytest.fixture(scope="session")
def plant_unzipped(plant_fmu_paths, tmp_path_factory):
    """{version: (unzip directory, ModelDescription)}: each FMU extracted once per session."""
    from fmpy import extract, read_model_description
    out = {}
    for v, path in plant_fmu_paths.items():
        d = extract(str(path), unzipdir=str(tmp_path_factory.mktemp(f"plant_fmi{v}")))
        out[v] = (d, read_model_description(d))
    return out


class PlantInstance:
    """One instance of a plant FMU through fmpy: FMI 2 or 3, "cs" or "me".

    Everything the FMU logs goes to `self.log` as (status, category, message). Variables are
    addressed by name (value references from modelDescription.xml).
    """

    def __init__(self, version, kind, unzipdir, md, log_proxy=None, name="plant", logging_on=False,
                 guid=None):
        from fmpy.fmi2 import FMU2Model, FMU2Slave
        from fmpy.fmi3 import FMU3Model, FMU3Slave
        self.version, self.kind, self.md = version, kind, md
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.type = {v.name: v.type for v in md.modelVariables}
        self.states = [u.variable.derivative.name for u in md.derivatives]  # ME state order
        self.log = []
        cls = {(2, "cs"): FMU2Slave, (2, "me"): FMU2Model, (3, "cs"): FMU3Slave, (3, "me"): FMU3Model}[version, kind]
        iface = md.coSimulation if kind == "cs" else md.modelExchange
        self.fmu = cls(guid=guid or md.guid, unzipDirectory=unzipdir, modelIdentifier=iface.modelIdentifier,
                       instanceName=name)
        if version == 2:
            from ctypes import c_void_p, cast
            from fmpy import calloc, free
            from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                                   fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
            self._sink = fmi2CallbackLoggerTYPE(self._log2)  # kept alive with the instance
            cb = fmi2CallbackFunctions()
            cb.logger = fmi2CallbackLoggerTYPE(cast(log_proxy, c_void_p).value)
            cb.componentEnvironment = cast(self._sink, c_void_p)
            cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
            cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
            self._callbacks = cb
        self.logging_on = logging_on
        self.nx = len(self.states)
        self.instantiated = self.freed = False

    def instantiate(self):
        if self.version == 2:
            self.fmu.instantiate(callbacks=self._callbacks, loggingOn=self.logging_on)
        else:
            self.fmu.instantiate(loggingOn=self.logging_on, logMessage=self._log3)
        self.instantiated = True
        return self

    def _log2(self, env, instance_name, status, category, message):
        self.log.append((status, category.decode(), message.decode()))

    def _log3(self, env, status, category, message):
        self.log.append((status, category.decode(), message.decode()))

    def messages(self):
        return "\n".join(m for _, _, m in self.log)

    @staticmethod
    def status(call, *args, **kwargs):
        """Run an fmpy call; return the FMI status: 0 (or 1) if it passed, else what fmpy raised."""
        from fmpy.fmi1 import FMICallException
        try:
            call(*args, **kwargs)
            return 0
        except FMICallException as exc:
            return exc.status

    # ---- life cycle
    def enter_init(self, start_time=0.0):
        if self.version == 2:
            self.fmu.setupExperiment(startTime=start_time)
            return self.fmu.enterInitializationMode()
        return self.fmu.enterInitializationMode(startTime=start_time)

    def exit_init(self):
        return self.fmu.exitInitializationMode()

    def initialize(self, params=None, start_time=0.0):
        """Set parameters (before initialisation), initialise; ME ends in continuous-time mode."""
        if params:
            self.set(**params)
        self.enter_init(start_time)
        self.exit_init()
        if self.kind == "me":
            if self.version == 2:
                self.fmu.newDiscreteStates()
            else:
                self.fmu.updateDiscreteStates()
            self.fmu.enterContinuousTimeMode()
        return self

    def free(self):
        if not self.freed:
            if self.instantiated:
                self.fmu.freeInstance()
            else:
                self.fmu.freeLibrary()
            self.freed = True

    # ---- variables
    def set(self, **values):
        for name, value in values.items():
            if self.type[name] in ("Real", "Float64"):
                (self.fmu.setReal if self.version == 2 else self.fmu.setFloat64)([self.vr[name]], [float(value)])
            else:
                (self.fmu.setInteger if self.version == 2 else self.fmu.setInt32)([self.vr[name]], [int(value)])

    def get(self, *names):
        vrs = [self.vr[n] for n in names]
        return (self.fmu.getReal if self.version == 2 else self.fmu.getFloat64)(vrs)

    def step(self, t, h):
        return self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)

    # ---- model exchange
    def set_states(self, x):
        buf = (c_double * self.nx)(*[float(v) for v in x])
        self.fmu.setContinuousStates(buf, self.nx)

    def get_states(self):
        buf = (c_double * self.nx)()
        self.fmu.getContinuousStates(buf, self.nx)
        return np.array(buf[:])

    def derivatives(self):
        buf = (c_double * self.nx)()
        if self.version == 2:
            self.fmu.getDerivatives(buf, self.nx)
        else:
            self.fmu.getContinuousStateDerivatives(buf, self.nx)
        return np.array(buf[:])

    def directional(self, unknowns, knowns, seed):
        return np.array(self.fmu.getDirectionalDerivative([self.vr[n] for n in unknowns],
                                                          [self.vr[n] for n in knowns], list(seed)))


@pytest.fixture
def plant(plant_unzipped, fmi2_log_proxy):
    """Factory plant(version, kind, params=None, init=True, unzipped=None, instantiate=True, **kw)
    -> PlantInstance, instantiated, parameters set and (init=True) initialised; unzipped=
    (directory, ModelDescription) selects another extracted FMU. All are freed after the test."""
    made = []

    def make(version, kind, params=None, init=True, unzipped=None, instantiate=True, **kw):
        d, md = unzipped or plant_unzipped[version]
        p = PlantInstance(version, kind, d, md, log_proxy=fmi2_log_proxy, **kw)
        made.append(p)
        if not instantiate:
            return p
        p.instantiate()
        if init:
            p.initialize(params)
        elif params:
            p.set(**params)
        return p

    yield make
    for p in made:
        p.free()


@pytest.fixture(autouse=True, scope="module")
def _close_figures():
    """Each test module starts with no pyplot figure left by another (plots reuses a figure
    per kind within a process; across modules they would pile up past matplotlib's 20)."""
    yield
    import sys
    if "nwmr_cosim.paper.canvas" in sys.modules:
        sys.modules["nwmr_cosim.paper.canvas"].CACHE.clear()
    if "matplotlib.pyplot" in sys.modules:
        sys.modules["matplotlib.pyplot"].close("all")


@pytest.fixture(scope="session")
def exported(tmp_path_factory):
    """Every exported FMU and SSP but the container, FMI 2 and 3 (tests/exported.py), written
    once per run and shared by the xdist workers (tests/shared_builds.py; read-only): list of
    exported.Artefact."""
    from exported import export_all
    from shared_builds import shared
    return shared(tmp_path_factory, "exported", export_all)


@pytest.fixture(scope="session")
def offset_container_fmus(tmp_path_factory):
    """{2: path, 3: path}: the offset experiment's closed loop with AFNTSMDC as fmpy container
    FMUs (``export_fmpy_container``), FMI 2 and 3, written once per run and shared by the xdist
    workers (tests/shared_builds.py; read-only)."""
    from shared_builds import shared

    def build(d):
        from nwmr_cosim.export.container import export_fmpy_container
        return {v: export_fmpy_container("offset", d / f"offset-fmi{v}.fmu", "AFNTSMDC", fmi_version=v)
                for v in (2, 3)}
    return shared(tmp_path_factory, "offset_containers", build)
