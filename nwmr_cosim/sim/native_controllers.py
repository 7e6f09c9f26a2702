"""``--backend native`` of paper, run and sweep: the scenario's controllers as native FMUs.

    fc = controller_for(scenario, "AFNTSMDC", fmi_version=2)   # a cached FMUController
    res = master.run(fc, trajectory, scenario.duration, ...)   # the same loop as Python

Each controller is traced by ``export.codegen.controller_model`` (the Python controller is the only
source of the law) and built by ``fmu_build.sampled_fmu.build_native_fmu`` into the plant's cache
directory (``plant.cache_dir()/native``, moved by $NWMR_COSIM_CACHE), once per machine:

- **What is built**: one FMU per (controller, structural choices, FMI version). The choices
  (``switching``, ``robust_term``, ``pi_output``) are constants of the trace; every numeric
  gain (and the period) is an FMU parameter, set from the scenario's gains at every reset. So a
  sweep over gains builds nothing after the first sample.
- **Cache key**: the FMU's GUID, a hash of the generated C (CasADi's and the variable table)
  and of the fixed C sources (``fmu_build.sampled_fmu.model_guid``): an edited controller or builder is
  rebuilt, an unchanged one is not. File ``NWMR_<NAME>-<key>-fmi<v>.fmu``.
- **Concurrency**: a build goes to a private temporary file in the cache directory and is
  renamed into place (``os.replace``, atomic on one file system): processes building the same
  FMU at once each write their own file and the last rename wins with identical content; a
  reader never sees a partial FMU.
- **Per process**: the trace and key are memoised, and one ``FMUController`` per FMU file is
  kept (instantiated once, reset between runs), like the plant's Master in ``sim.runner``; a
  forked child drops the inherited ones (never frees the parent's instances) and opens its own.

A controller that cannot be traced (a Python branch on a signal, a matrix parameter, math
outside the ops layer) is a one-line UserError naming it.
"""

from __future__ import annotations

import atexit
import os
import shutil
import sys
import tempfile

import fmu_build.sampled_fmu
from fmu_build.build import HOST, BuildError

from ..core.errors import arg
from ..core.errors import NativeBuildError, UserError
from ..core.signals import ForkSafeRLock
from ..export import codegen
from ..fmi import plant
from ..fmi.controller import FMUController
from ..scenario.scenario import run_gains

__all__ = ["NativeBuildError", "default_backend", "fall_back", "native_fmu", "fmu_parameters",
           "controller_for", "prepare", "release_all", "build_cached"]

_LOCK = ForkSafeRLock()
_BUILT = {}          # (model key, fmi_version) -> Path
_CTRL = {"pid": None, "by_path": {}}
_INHERITED = []      # controllers inherited over fork(): kept alive so __del__ never frees them


def default_backend(what):
    """The backend of a study (``sweep``, ``claims``) that names none: "native" where a C
    compiler is on PATH (the built-in controllers' native FMUs give the Python laws' results
    bit for bit, tests/test_back_to_back.py, and each build is paid once per machine, in the
    cache), else "python" with one line on stderr saying so.

    Parameters
    ----------
    what : str
        The command, for the line.

    Returns
    -------
    str
    """
    if shutil.which("gcc") is not None:
        return "native"
    print(f"{what}: no C compiler (gcc) on PATH: running the Python controllers "
          "(the same results, slower; --backend python chooses them without this line)",
          file=sys.stderr)
    return "python"


def fall_back(what, exc):
    """"python" after the native FMUs of a study without --backend could not be built (one
    line on stderr naming why)."""
    print(f"{what}: the native controllers cannot be built here ({' '.join(str(exc).split())[:300]}): "
          "running the Python controllers (the same results, slower)", file=sys.stderr)
    return "python"


def _build(model, key, fmi_version):
    """The cached controller FMU file of a traced model (built on a miss, atomically)."""
    # through the module attribute: the tests replace the builder there
    return build_cached(model, key, fmi_version,
                        lambda m, path, v: fmu_build.sampled_fmu.build_native_fmu(m, path, fmi_version=v,
                                                                                  platforms="host"))


def build_cached(model, key, fmi_version, build):
    """The file ``<model_identifier>-<key>-fmi<v>-<host platform>.fmu`` in the native cache, built
    on a miss (``build`` must build this machine's binary only).

    A build goes to a private temporary file in the cache directory and is renamed into place
    (``os.replace``, atomic on one file system), under a lock of the entry, and its sha256 is
    recorded beside it (``fmi.plant.verified_build``): an entry whose content no longer has
    that digest (damaged on disk) is built again, never used.

    Parameters
    ----------
    model : object
        What ``build`` builds; its ``model_identifier`` names the file.
    key : str
        The content key (from the model's GUID).
    fmi_version : int
    build : callable
        ``build(model, path, fmi_version)``; raises fmu_build's BuildError.

    Returns
    -------
    Path
        A failure of the machine (no compiler, the cache not writable) raises NativeBuildError.
    """
    d = plant.native_cache_dir()
    # the platform set is part of the key: these FMUs hold this machine's binary only
    path = d / f"{model.model_identifier}-{key}-fmi{fmi_version}-{HOST}.fmu"
    if plant.is_verified(path):     # a damaged entry (issue 28) is rebuilt, as the plant's is
        return path
    tmp = None

    def build_here():
        nonlocal tmp
        fd, tmp = tempfile.mkstemp(prefix=f".{model.model_identifier}-", suffix=".fmu", dir=d)
        os.close(fd)
        build(model, tmp, fmi_version)
        os.replace(tmp, path)        # atomic
    try:
        plant.verified_build(path, build_here)
    except BuildError as exc:
        raise NativeBuildError(f"{arg('backend')} native: the {model.model_identifier} FMU cannot be built "
                        f"into {d}: {exc}") from None
    except OSError as exc:
        raise NativeBuildError(f"the native FMU cache {d} cannot be written ({exc.strerror or exc}); "
                        "set NWMR_COSIM_CACHE to a writable directory") from None
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
    return path


_SPLIT = {}          # (name, gains by value) -> (values, choices, flat): the last 64


def _split(name, gains):
    """(values, structural choices, FMU parameter values) of the controller with the gains,
    memoised by value: the constructor's checks, its signature and the variable table cost
    about 0.45 ms a run, and a study (or nc.run called again) repeats the same gains."""
    key = (name, repr(sorted(gains.items())))
    with _LOCK:
        hit = _SPLIT.get(key)
    if hit is None:
        ctrl, values, choices = codegen.split_gains(name, gains)     # UserError: not memoised
        hit = (values, choices, codegen.flat_parameters(values, type(ctrl)))
        with _LOCK:
            if len(_SPLIT) >= 64:
                _SPLIT.pop(next(iter(_SPLIT)))
            _SPLIT[key] = hit
    return hit


def _resolve(name, gains, fmi_version):
    """(FMU path, FMU parameter values) for controller name with the gains (the values are
    shared by the runs with these gains: read them, do not change them)."""
    values, choices, flat = _split(name, gains)
    model, key = codegen.trace_controller(name, choices)
    have = {p.name for p in model.parameters}
    if not set(flat) <= have:          # the table depends on the values: build them in
        full = tuple(sorted((k, tuple(v) if isinstance(v, list) else v)
                            for k, v in values.items()))
        model, key = codegen.trace_controller(name, choices, full)
    with _LOCK:
        bkey = (key, int(fmi_version))
        path = _BUILT.get(bkey)
        if path is None or not path.is_file():
            path = _BUILT[bkey] = _build(model, key, int(fmi_version))
    return path, flat


def native_fmu(name, gains=None, fmi_version=2):
    """The cached native FMU of controller ``name`` (built on first use).

    Parameters
    ----------
    name : str
        CKC, RSMKC, CSMDC or AFNTSMDC.
    gains : dict, optional
        Constructor parameters; only the structural choices go into the build (the numeric
        gains are FMU parameters, see ``fmu_parameters``).
    fmi_version : int
        2 or 3.

    Returns
    -------
    Path
    """
    if fmi_version not in (2, 3):
        raise UserError(f"fmi_version = {fmi_version!r} is out of range; allowed: 2 or 3")
    return _resolve(name, dict(gains or {}), fmi_version)[0]


def fmu_parameters(name, gains=None):
    """FMU parameter values (SI, vector elements as ``K1[1]``) of the controller with gains:
    every numeric constructor parameter (defaults included), no choice.

    Parameters
    ----------
    name : str
    gains : dict, optional

    Returns
    -------
    dict
    """
    ctrl, values, _ = codegen.split_gains(name, dict(gains or {}))
    return codegen.flat_parameters(values, type(ctrl))


def controller_for(sc, ctrl_name, fmi_version=2):
    """This process's FMUController of the native FMU of ctrl_name, set up for scenario sc.

    Parameters
    ----------
    sc : Scenario
    ctrl_name : str
    fmi_version : int
        2 or 3 (the plant's, so one run uses one FMI version).

    Returns
    -------
    FMUController
        Its ``parameters`` are the scenario's gains (set at the master's reset); ``name`` is
        the controller's name, as a Python controller's.
    """
    path, params = _resolve(ctrl_name, run_gains(sc, ctrl_name), fmi_version)
    with _LOCK:
        if _CTRL["pid"] != os.getpid():      # inherited over fork: not ours to use or free
            _INHERITED.extend(_CTRL["by_path"].values())
            _CTRL.update(pid=os.getpid(), by_path={})
        fc = _CTRL["by_path"].get(str(path))
        if fc is None:
            fc = FMUController(path, instance_name=f"controller_{ctrl_name}")
            fc.name = ctrl_name            # the run's label, as with the Python controller
            _CTRL["by_path"][str(path)] = fc
    fc.use_parameters(params)
    return fc


def prepare(scenarios, fmi_version=2):
    """Build (or find) every native FMU the scenarios' controllers need, in this process
    (before workers fork, so they do not race to build), and return what ran.

    Parameters
    ----------
    scenarios : list of Scenario
    fmi_version : int

    Returns
    -------
    dict
        {controller: FMU path (str)} (the last scenario's, when they differ).
    """
    out = {}
    for sc in scenarios:
        for c in sc.controllers:
            out[c] = str(_resolve(c, run_gains(sc, c), fmi_version)[0])
    return out


def release_all():
    """Free this process's cached controller instances."""
    with _LOCK:
        if _CTRL["pid"] == os.getpid():
            for fc in _CTRL["by_path"].values():
                fc.close()
        _CTRL.update(pid=os.getpid(), by_path={})


atexit.register(release_all)
