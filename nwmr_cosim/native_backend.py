"""``--backend native`` of paper, run and sweep: the scenario's controllers as native FMUs.

    fc = controller_for(scenario, "AFNTSMDC", fmi_version=2)   # a cached FMUController
    res = master.run(fc, trajectory, scenario.duration, ...)   # the same loop as Python

Each controller is traced by ``codegen.controller_model`` (the Python controller is the only
source of the law) and built by ``fmu_build.native.build_native_fmu`` into the plant's cache
directory (``plant.cache_dir()/native``, moved by $NWMR_COSIM_CACHE), once per machine:

- **What is built**: one FMU per (controller, structural choices, FMI version). The choices
  (``switching``, ``robust_term``, ``pi_output``) are constants of the trace; every numeric
  gain (and the period) is an FMU parameter, set from the scenario's gains at every reset. So a
  sweep over gains builds nothing after the first sample.
- **Cache key**: the FMU's GUID, a hash of the generated C (CasADi's and the variable table)
  and of the fixed C sources (``fmu_build.native._guid``): an edited controller or builder is
  rebuilt, an unchanged one is not. File ``NWMR_<NAME>-<key>-fmi<v>.fmu``.
- **Concurrency**: a build goes to a private temporary file in the cache directory and is
  renamed into place (``os.replace``, atomic on one file system): processes building the same
  FMU at once each write their own file and the last rename wins with identical content; a
  reader never sees a partial FMU.
- **Per process**: the trace and key are memoised, and one ``FMUController`` per FMU file is
  kept (instantiated once, reset between runs), like the plant's Master in ``runner``; a
  forked child drops the inherited ones (never frees the parent's instances) and opens its own.

A controller that cannot be traced (a Python branch on a signal, a matrix parameter, math
outside the ops layer) is a one-line UserError naming it.
"""

from __future__ import annotations

import inspect
import os
import tempfile
import threading
from pathlib import Path

from .errors import UserError

__all__ = ["BACKENDS", "NativeBuildError", "check_backend", "native_fmu", "fmu_parameters",
           "controller_for", "prepare", "describe", "release_all"]

BACKENDS = ("python", "native")

_LOCK = threading.RLock()
_MODELS = {}         # (name, choices, full gains or None) -> (model, key)
_BUILT = {}          # (model key, fmi_version) -> Path
_CTRL = {"pid": None, "by_path": {}}
_INHERITED = []      # controllers inherited over fork(): kept alive so __del__ never frees them


class NativeBuildError(UserError):
    """A traced controller's FMU cannot be built or cached on this machine (no compiler, the
    cache not writable): the machine's failure, not the scenario's. A UserError (exit 2) where
    the user runs it (`run`, `paper`, the sweep's check before any worker); on a sweep worker
    ``sweep_exec.run_sample`` turns it into an EnvironmentFailure (not a sample's result)."""


def check_backend(backend):
    """The backend name, or UserError naming the allowed ones.

    Parameters
    ----------
    backend : str

    Returns
    -------
    str
    """
    if backend not in BACKENDS:
        raise UserError(f"--backend = {backend!r} is unknown; allowed: {', '.join(BACKENDS)}")
    return backend


def _split_gains(name, gains):
    """(controller instance with the gains, structural choices as a sorted tuple)."""
    from .controllers import make_controller
    ctrl = make_controller(name, **gains)          # validates names and ranges (UserError)
    cls = type(ctrl)
    values = {k: getattr(ctrl, k) for k in inspect.signature(cls).parameters}
    choices = tuple(sorted((k, v) for k, v in values.items() if isinstance(v, str)))
    return ctrl, values, choices


def _trace(name, choices, full=None):
    """(SampledModel, key) memoised; full: gains to build in (when the variable table of the
    default build does not cover the scenario's parameters)."""
    from fmu_build.native import _guid, generate_casadi
    from .codegen import controller_model
    mkey = (name, choices, full)
    with _LOCK:
        hit = _MODELS.get(mkey)
        if hit is not None:
            return hit
        params = dict(full) if full is not None else dict(choices)
        try:
            model = controller_model(name, **params)
            casadi_c, _ = generate_casadi(model)
        except UserError as exc:
            raise UserError(f"--backend native: controller {name} cannot be traced to C: "
                            f"{exc}") from None
        except Exception as exc:  # noqa: BLE001 - CasADi raises RuntimeError / NotImplemented...
            raise UserError(f"--backend native: controller {name} cannot be traced to C ("
                            f"{' '.join(str(exc).split())[:300] or type(exc).__name__}); use "
                            "--backend python") from None
        key = _guid(model, casadi_c).strip("{}")[:18]
        _MODELS[mkey] = (model, key)
        return model, key


def _cache_root():
    from .plant import cache_dir
    return cache_dir() / "native"


def _build(model, key, fmi_version):
    """The cached FMU file of a traced model (built on a miss, atomically)."""
    from fmu_build.build import BuildError
    from fmu_build.native import build_native_fmu
    d = _cache_root()
    path = d / f"{model.model_identifier}-{key}-fmi{fmi_version}.fmu"
    if path.is_file():
        return path
    try:
        d.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{model.model_identifier}-", suffix=".fmu", dir=d)
        os.close(fd)
    except OSError as exc:
        raise NativeBuildError(f"the native FMU cache {d} cannot be written ({exc.strerror or exc}); "
                        "set NWMR_COSIM_CACHE to a writable directory") from None
    try:
        build_native_fmu(model, tmp, fmi_version=fmi_version)
        os.replace(tmp, path)        # atomic: a concurrent builder's identical file may win
    except BuildError as exc:
        raise NativeBuildError(f"--backend native: the {model.model_identifier} FMU cannot be built "
                        f"into {d}: {exc}") from None
    except OSError as exc:
        raise NativeBuildError(f"the native FMU cache {d} cannot be written ({exc.strerror or exc}); "
                        "set NWMR_COSIM_CACHE to a writable directory") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def _flat(values, cls):
    from .export_fmu import _flatten_params
    _, pvars = _flatten_params(cls, values, tunable=True)
    return {v["name"]: v["start"] for v in pvars if v.get("type") != "Integer"}


def _resolve(name, gains, fmi_version):
    """(FMU path, FMU parameter values) for controller name with the gains."""
    ctrl, values, choices = _split_gains(name, gains)
    flat = _flat(values, type(ctrl))
    model, key = _trace(name, choices)
    have = {p.name for p in model.parameters}
    if not set(flat) <= have:          # the table depends on the values: build them in
        full = tuple(sorted((k, tuple(v) if isinstance(v, list) else v)
                            for k, v in values.items()))
        model, key = _trace(name, choices, full)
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
    ctrl, values, _ = _split_gains(name, dict(gains or {}))
    return _flat(values, type(ctrl))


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
    from .fmu_controller import FMUController
    from .runner import run_gains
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
    from .closed_loop_fmu import prepare as prepare_loop
    from .runner import run_gains
    out = {}
    for sc in scenarios:
        for c in sc.controllers:
            out[c] = str(_resolve(c, run_gains(sc, c), fmi_version)[0])
            prepare_loop(sc, c, fmi_version)       # the whole-run FMU (closed_loop_fmu)
    return out


def describe(backend, fmus=None, fmi_version=2):
    """The ``controller_backend`` entry of metrics_extra.json / the report.

    Parameters
    ----------
    backend : str
    fmus : dict or None
        {controller: FMU path} (native).
    fmi_version : int

    Returns
    -------
    dict
    """
    if backend == "python":
        return {"name": "python", "what": "the Python controllers (nwmr_cosim.controllers)"}
    return {"name": "native", "fmi_version": int(fmi_version),
            "what": "native C generated from the Python controllers by CasADi (codegen): each "
                    "run of the bundled plant in one C call through the closed-loop FMU "
                    "(closed_loop_fmu), else the controller FMUs below in the master loop",
            "fmus": dict(fmus or {})}


def release_all():
    """Free this process's cached controller instances."""
    with _LOCK:
        if _CTRL["pid"] == os.getpid():
            for fc in _CTRL["by_path"].values():
                fc.close()
        _CTRL.update(pid=os.getpid(), by_path={})


import atexit  # noqa: E402 - registered after the definitions it calls

atexit.register(release_all)
