"""One closed-loop run of a scenario, and the process's one plant `Master`: shared by
`nwmr-cosim paper`, `run` and `sweep` (and any later driver, e.g. `claims`).

    m = master_for(None, fmi_version=2)          # this process's Master (loaded once, cached)
    res = run_one(m, scenario, "AFNTSMDC")       # RunResult
    row = run_metrics(scenario, "AFNTSMDC", res) # {"x_e_rms": ..., ...} (SI)

The cache holds the last few Masters (``MASTERS_KEPT``, keyed by FMU, FMI version and name
map; fmi/log.py routes each FMI 2 instance's messages to its owner, so several instances per
process are safe): a caller that alternates between the bundled plant and a user's FMU does
not extract and instantiate the FMU again at every call (about 10 ms of CPU and a directory
removed and written each time; issue 29). A Master is never shared across a fork: a child
process that inherits the cache drops it (without freeing the parent's instances or removing
their extracted files) and loads its own.

What goes wrong while *getting* the Master (the FMU cannot be built, extracted or loaded on
this machine, an import fails) is an environment failure of this process, not a property of
the scenario; drivers that record results use `EnvironmentFailure` to keep the two apart.
"""

from __future__ import annotations

import atexit
import os
import socket
import threading

import numpy as np

from ..controllers import make_controller
from ..core.errors import EnvironmentFailure, FMUError, UserError
from ..core.signals import ForkSafeRLock
from ..fmi.plant import cache_dir
from ..laws.trajectories import make_trajectory
from ..scenario.scenario import disturbance_signals, run_gains
from .master import Master, reference_grid
from .backends import check_backend
from .scoring import run_metrics

__all__ = ["master_for", "release_master", "process_stats",
           "make_run_objects", "run_one", "run_master", "run_controller", "open_master", "MASTER_LOCK"]

# -- the per-process Master cache --------------------------------------------------------------
# Threads of one process share the Master under MASTER_LOCK. `loads` and `runs` are counted so
# the sweep can report (and the tests check) that the FMU is loaded once per worker process.
_CACHE = {"pid": None, "masters": {}, "loads": 0, "runs": 0}     # masters: {key: Master}, oldest first
MASTERS_KEPT = 4
_INHERITED = []          # Masters inherited over fork(): kept alive so __del__ never frees them
MASTER_LOCK = ForkSafeRLock()


def open_master(fmu=None, fmi_version=2, names=None):
    """A new Master (not cached): every failure to load the FMU is a one-line UserError.

    Parameters
    ----------
    fmu : str or None
        Plant FMU path (None: the bundled plant, built into its cache on first use).
    fmi_version : int
        2 or 3 (the bundled plant's version).
    names : dict or None
        Contract name -> FMU variable name.

    Returns
    -------
    Master
    """
    cwd = os.getcwd()
    try:
        return Master(fmu, fmi_version=fmi_version, names=names or None)
    except (UserError, FMUError):
        raise
    except Exception as exc:  # noqa: BLE001 - fmpy raises plain Exceptions for a missing binary
        where = fmu if fmu is not None else f"bundled FMI {fmi_version}"
        raise UserError(f"FMU '{where}' cannot be loaded on this machine: "
                        f"{' '.join(str(exc).split()) or type(exc).__name__}") from None
    finally:
        # fmpy (0.3.x, fmi1._FMU.__init__) chdirs into the extracted binaries/ directory and
        # does not come back when dlopen fails; that directory is then removed, leaving this
        # process in a deleted working directory
        try:
            moved = os.getcwd() != cwd
        except FileNotFoundError:
            moved = True
        if moved:
            os.chdir(cwd)


def _file_identity(path):
    """What tells one file at `path` from another written there later: a user who rebuilds
    their FMU at the same path between two runs gets the new FMU, never the cached old one."""
    try:
        st = os.stat(path)
    except OSError:
        return None            # open_master reports the missing file in the caller's words
    return (st.st_ino, st.st_size, st.st_mtime_ns)


def master_for(fmu=None, fmi_version=2, names=None):
    """This process's Master for the FMU (created on first use, then reset between runs).

    Parameters
    ----------
    fmu, fmi_version, names
        As for `open_master`.

    Returns
    -------
    Master
        The cached instance; call with MASTER_LOCK held when threads share the process.

    Raises
    ------
    UserError
        The FMU cannot be built or loaded (see `open_master`).
    """
    if fmu is None:       # the bundled FMU lives in the cache directory of this moment
        where = ("bundled", str(cache_dir()))
    else:
        where = (str(fmu), _file_identity(fmu))
    key = (where, int(fmi_version), tuple(sorted((names or {}).items())))
    with MASTER_LOCK:
        if _CACHE["pid"] != os.getpid():          # inherited over fork: not ours to use or free
            _INHERITED.extend(_CACHE["masters"].values())
            _CACHE.update(pid=os.getpid(), masters={}, loads=0, runs=0)
        masters = _CACHE["masters"]
        m = masters.pop(key, None)
        if m is None:
            while len(masters) >= MASTERS_KEPT:     # the least recently used goes
                masters.pop(next(iter(masters))).close()
            m = open_master(fmu, fmi_version, names)
            _CACHE["loads"] += 1
        masters[key] = m                            # the most recently used is last
        return m


def release_master():
    """Close the cached Masters (if this process owns them)."""
    with MASTER_LOCK:
        masters = list(_CACHE["masters"].values())
        _CACHE["masters"] = {}
        if _CACHE["pid"] == os.getpid():
            for m in masters:
                m.close()


# a process that ends normally frees its instance and removes its extracted FMU directory
atexit.register(release_master)


def process_stats():
    """{"pid", "loads", "runs"} of this process's cache (loads: FMU loads so far)."""
    return {"pid": os.getpid(), "loads": _CACHE["loads"] if _CACHE["pid"] == os.getpid() else 0,
            "runs": _CACHE["runs"] if _CACHE["pid"] == os.getpid() else 0}


def count_run():
    _CACHE["runs"] += 1


# -- one run -----------------------------------------------------------------------------------
def make_run_objects(sc, ctrl_name, backend="python", fmi_version=2):
    """(controller, trajectory) for one run of scenario sc.

    Parameters
    ----------
    sc : Scenario
        A validated scenario.
    ctrl_name : str
        CKC, RSMKC, CSMDC or AFNTSMDC.
    backend : {"python", "native"}
        python: the Python controller; native: this process's FMUController of the
        controller's native FMU (native_backend), with the scenario's gains.
    fmi_version : int
        FMI version of the native controller FMU (2 or 3).

    Returns
    -------
    tuple
        (controller with period = sc.step [s], reference trajectory)
    """
    traj = make_trajectory(sc.trajectory, **sc.trajectory_params)
    if backend == "native":
        from .native_controllers import controller_for  # the native backend's modules: ~40 ms of a Python-backend command's start
        return controller_for(sc, ctrl_name, fmi_version), traj
    if backend != "python":
        check_backend(backend)
    return make_controller(ctrl_name, **run_gains(sc, ctrl_name)), traj


def run_one(master, sc, ctrl_name, backend="python"):
    """One run of scenario sc with controller ctrl_name on an open Master.

    Parameters
    ----------
    master : Master
    sc : Scenario
    ctrl_name : str
    backend : {"python", "native"}
        The Python controller, or native: with the bundled plant and a traceable reference the
        whole run in one C call through the closed-loop FMU (sim.whole_run, issue 19; the
        same results bit for bit), else the native controller FMU in the master's loop (of the
        plant's FMI version).

    Returns
    -------
    RunResult
        status "failed" with fail_time [s] and reason if the run diverged or the FMU failed.
    """
    if backend == "native" and getattr(master, "bundled", False):
        from .whole_run import run_native, supports  # the native backend's modules: ~40 ms of a Python-backend command's start
        if supports(sc):
            return run_native(sc, ctrl_name, master.fmi_version)
    return run_master(master, sc, ctrl_name, backend)


def run_one_row(master, sc, ctrl_name, backend="python"):
    """``run_one`` for a sweep row: (status, fail_time, fail_reason, wall_time, metrics) with
    metrics = ``scoring.run_metrics`` of the run ({} for a failed run). A whole native run
    skips building the RunResult (``whole_run.run_native_row``: the same values)."""
    if backend == "native" and getattr(master, "bundled", False):
        from .whole_run import run_native_row, supports  # the native backend's modules: ~40 ms of a Python-backend command's start
        if supports(sc):
            status, fail_time, reason, wall, metrics = run_native_row(sc, ctrl_name,
                                                                      master.fmi_version)
            return status, fail_time, reason, wall, (metrics if status == "ok" else {})
    res = run_one(master, sc, ctrl_name, backend)
    return (res.status, res.fail_time, res.fail_reason, res.wall_time,
            run_metrics(sc, ctrl_name, res) if res.ok else {})


def run_master(master, sc, ctrl_name, backend="python"):
    """``run_one`` in the master's loop (Master.run), whatever the backend: the Python
    controller or the native controller FMU stepped through FMUController."""
    ctrl, traj = make_run_objects(sc, ctrl_name, backend, master.fmi_version)
    return run_controller(master, sc, ctrl, traj)


def run_controller(master, sc, controller, trajectory=None):
    """One run of scenario sc with a controller object (a user's class, ``nc.run``).

    Parameters
    ----------
    master : Master
    sc : Scenario
        A validated scenario; its step must equal the controller's period.
    controller : object
        ``step(t, x, y, phi, v, omega, ref) -> (tau_R, tau_L)`` [N.m], ``reset()``, ``name``.
    trajectory : object or None
        The reference (None: the scenario's).

    Returns
    -------
    RunResult
    """
    traj = trajectory or make_trajectory(sc.trajectory, **sc.trajectory_params)
    refs, dist = _run_inputs(sc, traj)
    # a user's controller need not report diagnostics (the built-in ones do)
    return master.run(controller, traj, sc.duration, step=sc.step, parameters=sc.plant,
                      offset=sc.initial_offset, disturbance=dist,
                      sensor=sc.sensor if sc.sensor.active else None,
                      torque_limit=sc.torque_limit, references=refs,
                      record_diagnostics=hasattr(controller, "diagnostics"))


# The controllers of one scenario run on the same reference and disturbance samples (a sweep
# sample runs four controllers, paper three experiments x four): they are sampled once, keyed
# by value (repr of floats round-trips), for the last few scenarios of this process.
_INPUTS = {}
_INPUTS_MAX = 8
_INPUTS_LOCK = threading.Lock()


def _run_inputs(sc, traj):
    """(master.ReferenceGrid, (F_d, T_d) or None) of scenario sc, sampled once per value."""
    key = (repr(traj), sc.n_steps, sc.step, repr(sc.disturbances))
    with _INPUTS_LOCK:
        hit = _INPUTS.get(key)
    if hit is None:
        refs = reference_grid(traj, sc.n_steps, sc.step)
        dist = None
        if sc.disturbances:
            t = sc.step * np.arange(sc.n_steps + 1)
            dist = disturbance_signals(sc.disturbances, t)
            for a in dist:
                a.flags.writeable = False
        hit = (refs, dist)
        with _INPUTS_LOCK:            # threads of a dask worker share the memo
            if len(_INPUTS) >= _INPUTS_MAX:
                _INPUTS.pop(next(iter(_INPUTS)))
            _INPUTS[key] = hit
    return hit


def environment_failure(exc, what="loading the plant FMU"):
    """An EnvironmentFailure naming this worker (host and pid) for an exception.

    Parameters
    ----------
    exc : BaseException
    what : str
        What was being done.

    Returns
    -------
    EnvironmentFailure
    """
    msg = " ".join(str(exc).split()) or type(exc).__name__
    return EnvironmentFailure(f"worker {socket.gethostname()} pid {os.getpid()}: {what} failed: {msg}",
                              worker=f"{socket.gethostname()}:{os.getpid()}")
