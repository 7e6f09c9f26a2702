"""Whole native runs in one C call (issue 19): ``--backend native`` runs each run of the
bundled plant with a traceable reference through the closed-loop FMU of ``export.closed_loop``.

    res = run_native(scenario, "AFNTSMDC", fmi_version=2)      # a RunResult, as Master.run's

One FMU per structure (controller and its structural choices, trajectory kind, disturbance
kinds and channels, FMI version), cached beside the controller FMUs
(``fmi.plant.native_cache_dir()``) under its GUID; every numeric value (plant, offset, gains,
trajectory and disturbance parameters, sensor, torque limit) is a parameter set at each reset.
One instance per FMU per process (a forked child opens its own). The run is one call of
``nwmr_closed_loop_run`` in the FMU's binary: all N periods, every recorded value written into
the arrays the master records (``sim.master.assemble_result`` makes the RunResult from them),
bit-identical to the master's loop with the native controller FMU (tests/test_closed_loop_fmu.py).
"""

from __future__ import annotations

import atexit
import ctypes
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import fmu_build.loop_fmu
from fmu_build.loop_fmu import generate_casadi, guid

from ..core.errors import FMUError
from ..core.signals import ForkSafeRLock
from ..export import codegen
from ..export.closed_loop import loop_model, loop_values, noisy, source_values, supports
from ..fmi.description import read_description
from ..fmi.instance import open_fmu
from ..fmi.log import format_message
from ..fmi.trampoline import address
from ..laws.metrics import tracking_errors
from ..scenario.scenario import run_gains
from . import native_controllers
from .master import OUTPUTS, STIFF_HINT, assemble_result, state_blew_up
from .scoring import run_metrics
from .sensors import SensorModel

__all__ = ["supports", "batchable", "prepare", "prepare_all", "run_native", "run_native_row",
           "run_native_batch", "BATCH_RUNS", "RunView", "release_all", "built_paths", "adopt",
           "LAST_CALL"]

_LOCK = ForkSafeRLock()
_BUILT = {}           # (structure key, fmi_version) -> Path
_LOOPS = {"pid": None, "by_path": {}}
_INHERITED = []       # instances inherited over fork(): kept alive so __del__ never frees them
# s, wall time ("s") and this thread's CPU time ("cpu") of the last run's one C call
# (bench/bench_closed_loop.py, bench/bench_studies.py)
LAST_CALL = {"s": 0.0, "cpu": 0.0}
# the codes of nwmr_closed_loop_run (closed_loop_model.c)
CL_OK, CL_DIVERGED, CL_TORQUE, CL_CONTROLLER, CL_PLANT = range(5)


def _memo(table, key, make, size=64):
    """make() memoised in table under key (the last `size` keys): the per-run set-up of a sweep
    repeats the same gains and trajectory for every sample (the constructors' checks and the
    variable tables cost ~1 ms a run otherwise)."""
    with _LOCK:
        hit = table.get(key)
    if hit is None:
        hit = make()
        with _LOCK:
            if len(table) >= size:
                table.pop(next(iter(table)))
            table[key] = hit
    return hit


_CTRL_MEMO, _SRC_MEMO = {}, {}


def _controller_part(sc, ctrl_name):
    """(structural choices, {controller.<p>: value}) of the scenario's gains, memoised."""
    gains = run_gains(sc, ctrl_name)

    def make():
        ctrl, values, choices = codegen.split_gains(ctrl_name, gains)
        return choices, {f"controller.{k}": v
                         for k, v in codegen.flat_parameters(values, type(ctrl)).items()}
    return _memo(_CTRL_MEMO, (ctrl_name, repr(sorted(gains.items()))), make)


def _source_part(sc):
    """{reference.<p>, disturbance.<p>: value} of the scenario, memoised."""
    key = (sc.trajectory, repr(sorted(sc.trajectory_params.items())), repr(sc.disturbances))
    return _memo(_SRC_MEMO, key, lambda: source_values(sc))


def _structure(sc, ctrl_name, part=None):
    """What the whole-run FMU of (sc, ctrl_name) is built from, as a hashable key (part: the
    ``_controller_part`` of (sc, ctrl_name), if the caller has it)."""
    choices, _ = part or _controller_part(sc, ctrl_name)
    return (ctrl_name, choices, sc.trajectory,
            tuple((d.kind, d.channel) for d in sc.disturbances))


def _fmu_for(sc, ctrl_name, fmi_version, part=None):
    """The cached whole-run FMU file of the structure of (sc, ctrl_name) (built on a miss)."""
    skey = (_structure(sc, ctrl_name, part), int(fmi_version))
    with _LOCK:
        path = _BUILT.get(skey)
        if path is not None and path.is_file():
            return path
        model = loop_model(sc, ctrl_name, structure_only=True)
        casadi_c, _ = generate_casadi(model)
        key = guid(model, casadi_c).strip("{}")[:18]
        # beside the controller FMUs; through the module attribute: the tests replace the builder
        path = native_controllers.build_cached(model, key, int(fmi_version), lambda m, p, v:
                                   fmu_build.loop_fmu.build_closed_loop_fmu(m, p, fmi_version=v,
                                                                                      platforms="host"))
        _BUILT[skey] = path
        return path


class _Loop:
    """One instance of a whole-run FMU, reset between runs."""

    def __init__(self, path):
        self.path = str(path)
        md = read_description(self.path)
        self.inst = open_fmu(self.path, "cs", "closed_loop", model_description=md, logging_on=False)
        self.used = False
        self.names = {v.name for v in md.modelVariables}
        self.n_ctrl = 2 + sum(1 for v in md.modelVariables if v.name.startswith("diag_"))
        self.diag_names = [v.name[5:] for v in md.modelVariables if v.name.startswith("diag_")]
        self.info = (ctypes.c_int * 4)()          # the C's outcome and message, read under _LOCK
        self.msg = ctypes.create_string_buffer(1024)
        self.c_plans = {}                         # _run_in_c's arrays by parameter names
        self._bind()

    def _bind(self):
        f = self.inst.fmu.dll["nwmr_closed_loop_run"]
        vp, dp, ip = ctypes.c_void_p, ctypes.c_void_p, ctypes.POINTER(ctypes.c_int)
        f.argtypes = [vp, ctypes.c_int, dp, dp, dp, dp, dp, dp, dp, ip, ctypes.c_char_p, ctypes.c_size_t]
        f.restype = ctypes.c_int
        self.fn = f
        try:
            b = self.inst.fmu.dll["nwmr_closed_loop_batch"]
        except (AttributeError, KeyError):
            b = None                 # an FMU of an older build: one run a call
        if b is not None:
            sz, ui, = ctypes.c_size_t, ctypes.c_int
            b.argtypes = [vp, ui, ui, ctypes.c_double, sz, vp, vp, sz, vp, vp, ui, ui,
                          vp, vp, vp, vp, vp, ip, ctypes.c_char_p, sz]
            b.restype = ctypes.c_int
        self.batch_fn = b
        self.fmu = self.inst.fmu

    def close(self):
        if self.inst is not None:
            self.inst.close()
            self.inst = None


def prepare(sc, ctrl_name, fmi_version=2):
    """Build (or find) the whole-run FMU of (sc, ctrl_name) in this process, before workers fork
    (``prepare_all``); nothing when ``supports(sc)`` does not hold.

    Returns
    -------
    Path or None
    """
    return _fmu_for(sc, ctrl_name, fmi_version) if supports(sc) else None


def built_paths(runs, fmi_version=2):
    """{structure key: path (str)} of the whole-run FMUs of `runs` (built or found here, as
    ``prepare``), for ``adopt`` in the local workers of this machine: the keys ``_fmu_for``
    computes by tracing each controller with CasADi.

    Parameters
    ----------
    runs : iterable of (Scenario, str)
        (validated scenario, controller); those ``supports`` refuses are left out.
    fmi_version : int

    Returns
    -------
    dict
    """
    out = {}
    for sc, c in runs:
        if supports(sc):
            skey = (_structure(sc, c), int(fmi_version))
            if skey not in out:
                out[skey] = str(_fmu_for(sc, c, fmi_version))
    return out


def adopt(paths):
    """Take another process's ``built_paths`` of this machine and open each FMU's instance: a
    local worker then runs its first run of each structure without tracing the controller
    again and without loading the FMU (~50 ms of CasADi and ~20 ms of loading a structure,
    paid in each worker's first task otherwise; issue 29). A path that is not a file is left
    out: its structure is traced and built as before.

    Parameters
    ----------
    paths : dict
        {structure key: path}.
    """
    for k, p in paths.items():
        path = Path(p)
        if not path.is_file():
            continue
        with _LOCK:
            _BUILT.setdefault(k, path)
        _loop(_BUILT[k])


def _loop(path):
    with _LOCK:
        if _LOOPS["pid"] != os.getpid():      # inherited over fork: not ours to use or free
            _INHERITED.extend(_LOOPS["by_path"].values())
            _LOOPS.update(pid=os.getpid(), by_path={})
        lp = _LOOPS["by_path"].get(str(path))
        if lp is None:
            lp = _LOOPS["by_path"][str(path)] = _Loop(path)
        return lp


def release_all():
    """Free this process's whole-run instances."""
    with _LOCK:
        if _LOOPS["pid"] == os.getpid():
            for lp in _LOOPS["by_path"].values():
                lp.close()
        _LOOPS.update(pid=os.getpid(), by_path={})


def _ptr(a):
    return None if a is None else address(a)


def _run_values(sc, part):
    """{FMU parameter: value} of one run of scenario sc (part: its ``_controller_part``)."""
    values = loop_values(sc)
    values.update(part[1])
    values.update(_source_part(sc))
    return values


# Runs per C call of a batch (``run_native_batch``): its arrays (~25 columns of N + 1 doubles a
# run) stay a few MB, kept from call to call in this process (no page faults of fresh memory)
BATCH_RUNS = 16
_SCRATCH = {}


def _scratch(name, shape):
    """This thread's float array `name` of `shape`, reused from call to call (its content is
    whatever the last call left: every value read is written by the C first)."""
    key = (threading.get_ident(), name, shape)
    a = _SCRATCH.get(key)
    if a is None:
        if len(_SCRATCH) >= 16:
            _SCRATCH.clear()
        a = _SCRATCH[key] = np.empty(shape)
    return a


def batchable(sc):
    """True when a run of sc can be one of a batch (``run_native_batch``): a whole native run
    (``supports``) without sensor noise (the noise samples are the master's, drawn in Python)."""
    return supports(sc) and not noisy(sc)


def run_native_batch(scs, ctrl_name, score, fmi_version=2):
    """Runs of controller ctrl_name on the scenarios scs (one structure, one number of steps:
    those of one sweep sample batch or claims batch), up to ``BATCH_RUNS`` in one C call
    (``nwmr_closed_loop_batch``: reset, parameters, initialisation and the run, all in C).

    Parameters
    ----------
    scs : list of Scenario
        validated; ``batchable(sc)`` must hold for each.
    ctrl_name : str
    score : callable
        ``score(k, sc, view)`` of each run that ended ok (scs[k] = sc), called at once (the view's arrays are
        reused by the next call): view is a ``RunView`` of the run (ok, t, errors, inputs: what
        ``run_native``'s RunResult holds of them, bit for bit, the last command held) with
        ``wall`` and ``cpu`` (s, its share of the call's wall and CPU time).
    fmi_version : int

    Returns
    -------
    list
        Per scenario score's value, or None where the run did not end ok (or the FMU has no
        batch entry point): the caller runs it again on the one-run path (``run_native`` /
        ``run_native_row``), which gives its outcome and its words. Each run's values depend
        on its scenario only (the instance is reset before each), so a run gives the same
        numbers in a batch and alone (tests/test_closed_loop_fmu.py).
    """
    groups = {}                # runs that can share a C call: one FMU, N, parameter names
    for k, sc in enumerate(scs):
        part = _controller_part(sc, ctrl_name)
        values = _run_values(sc, part)
        key = (_fmu_for(sc, ctrl_name, fmi_version, part), sc.n_steps, tuple(values))
        groups.setdefault(key, []).append((k, sc, values))
    out = [None] * len(scs)
    for (path, N, names), runs in groups.items():
        for i in range(0, len(runs), BATCH_RUNS):
            chunk = runs[i:i + BATCH_RUNS]
            for (k, sc, _), v in zip(chunk, _batch_call(path, N, names, [r[2] for r in chunk])):
                if v is not None:
                    out[k] = score(k, sc, v)
    return out


def _batch_call(path, N, names, values):
    """RunViews (None: not ok) of the runs with parameter values `values` ({name: value} each,
    the keys `names`) of N steps on the whole-run FMU at path: one C call."""
    K, t0 = len(values), 0.0
    S = N + 1
    with _LOCK:
        lp = _loop(path)
        if lp.batch_fn is None:
            return [None] * K
        inst = lp.inst
        if inst.fmu is not lp.fmu:          # a Fatal instance was instantiated anew
            lp._bind()
        reals, real_vrs, others = inst.value_plan(names)
        if any(typ == "Boolean" for typ, _ in others):
            return [None] * K              # no Boolean parameter in a closed loop: not batched
        ints = [(i, v.valueReference) for _, items in others for i, v in items]
        rv = np.array([[v[names[i]] for i in reals] for v in values], dtype=float).reshape(K, len(reals))
        iv = np.array([[int(v[names[i]]) for i, _ in ints] for v in values], dtype=np.intc).reshape(K, len(ints))
        r_vr = np.array(real_vrs, dtype=np.uintc)
        i_vr = np.array([vr for _, vr in ints], dtype=np.uintc)
        ny, nd = len(OUTPUTS), lp.n_ctrl
        T, Y, U = _scratch("T", (K, S)), _scratch("Y", (K, ny, S)), _scratch("U", (K, 4, S))
        D, REF = _scratch("D", (K, nd, S)), _scratch("REF", (K, 7, S))
        info = (ctypes.c_int * (4 * K))()
        msg = ctypes.create_string_buffer(1024)
        inst.clear_log()
        lp.used = True
        wall0, cpu0 = time.perf_counter(), time.process_time()
        got = lp.batch_fn(inst.component, K, N, t0, len(reals), _ptr(r_vr), _ptr(rv), len(ints),
                          _ptr(i_vr) if ints else None, _ptr(iv) if ints else None, ny, nd,
                          _ptr(T), _ptr(Y), _ptr(U), _ptr(D), _ptr(REF), info, msg, len(msg))
        wall, cpu = (time.perf_counter() - wall0) / K, (time.process_time() - cpu0) / K
        if got < 0:
            raise FMUError(f"closed loop: {msg.value.decode(errors='replace')}")
        inst.clear_log()                   # a failed run's messages: its one-run path logs them again
    ok = [info[4 * k + 2] == CL_OK for k in range(K)]
    res = [None] * K
    if not any(ok):
        return res
    m = N + 1
    U[:, :2, m - 1] = U[:, :2, m - 2]       # the last row holds the last command (assemble_result)
    # the errors (14) of all the batch's runs in one numpy evaluation: elementwise, so each
    # run's values are those of its own evaluation (run_native_row's) bit for bit
    xe, ye, pe = tracking_errors(Y[:, _IX], Y[:, _IY], Y[:, _IPHI], REF[:, 0], REF[:, 1], REF[:, 2])
    for k in range(K):
        if ok[k]:
            res[k] = RunView(True, T[k], {"x_e": xe[k], "y_e": ye[k], "phi_e": pe[k]},
                             {"tau_R": U[k, 0], "tau_L": U[k, 1]}, wall, cpu)
    return res


def _call(sc, ctrl_name, fmi_version):
    """One whole run in one C call: the recorder arrays as C wrote them and the outcome,
    (T, Y, U, D, REF, M, n_done, rows, fail_time, reason, wall, diagnostic names)."""
    part = _controller_part(sc, ctrl_name)
    path = _fmu_for(sc, ctrl_name, fmi_version, part)
    N, h = sc.n_steps, float(sc.step)
    values = _run_values(sc, part)
    with _LOCK:
        lp = _loop(path)
        inst = lp.inst
        wall0 = time.perf_counter()
        # column after column (C writes each column contiguously): the RunResult's columns are
        # views of these, not copies (issue 29); .T gives the master's (row, column) indexing.
        # One block for T, Y, U, D and REF: one allocation and one address (numpy's a.ctypes
        # costs ~3 us an array). Y and REF are not prefilled: the C writes every output and
        # reference of rows 0..n_done, whatever the outcome (closed_loop_model.c), and only
        # those rows are read; U is zeroed as before
        S, ny, nd = N + 1, len(OUTPUTS), lp.n_ctrl
        block = np.empty((1 + ny + 4 + nd + 7, S))
        T, Y, U = block[0], block[1:1 + ny], block[1 + ny:5 + ny]
        D, REF = block[5 + ny:5 + ny + nd], block[5 + ny + nd:]
        U.fill(0.0)
        base, col = address(block), 8 * S
        sensor = sc.sensor if sc.sensor.active else None
        if sensor is None and _run_in_c(lp, N, values, base, col, ny, nd):
            wall = time.perf_counter() - wall0
            return T, Y, U, D, REF, None, N, N, None, None, wall, lp.diag_names
        if lp.used:                     # also after a run _run_in_c did not end ok
            inst.reset()
            if inst.fmu is not lp.fmu:      # a Fatal instance was instantiated anew
                lp._bind()
        inst.clear_log()
        lp.used = True
        M = np.full((5, N + 1), np.nan) if sensor is not None else None
        noise = None
        if sensor is not None:
            sm = SensorModel(sensor, N, h, encoder_index=(0, 1))    # its noise draw: the master's samples
            if sm.noise is not None:
                noise = np.ascontiguousarray(sm.noise, dtype=float)
        info, msg = lp.info, lp.msg       # read before _LOCK is let go
        n_done, fail_time, reason, rows = N, None, None, N
        try:
            inst.initialize(0.0, N * h, values)
        except FMUError as exc:
            n_done, fail_time, reason, rows = -1, 0.0, str(exc), 0
        else:
            t_call, c_call = time.perf_counter(), time.thread_time()
            code = lp.fn(inst.component, N, base, base + col, base + (1 + ny) * col,
                         base + (5 + ny) * col, _ptr(M), base + (5 + ny + nd) * col, _ptr(noise),
                         info, msg, len(msg))
            LAST_CALL["s"], LAST_CALL["cpu"] = time.perf_counter() - t_call, time.thread_time() - c_call
            if code < 0:
                raise FMUError(f"closed loop: {msg.value.decode(errors='replace')}")
            n_done, rows, n_at = info[0], info[1], info[3]
            if code != CL_OK:
                t = n_at * h
                text = msg.value.decode(errors="replace")
                line = format_message(3, "logStatusError", text)
                if code == CL_CONTROLLER:      # the master's words for a failed FMU sample
                    reason = f"{ctrl_name}: fmi{fmi_version}DoStep at t = {t!r} returned error: {line}"
                elif code == CL_PLANT:
                    reason = f"fmi{fmi_version}DoStep returned error at t = {t:.6g} s: {line}"
                else:
                    reason = text
                fail_time = t
                if n_done <= 0 and state_blew_up(reason):
                    reason += STIFF_HINT
        wall = time.perf_counter() - wall0
    return T, Y, U, D, REF, M, n_done, rows, fail_time, reason, wall, lp.diag_names


def _run_in_c(lp, N, values, base, col, ny, nd):
    """The run of `values` through ``nwmr_closed_loop_batch`` as a batch of one: reset,
    parameters, initialisation and the run in one C call, instead of the FMI calls from Python
    (~0.1 ms of the door's 4 ms run, issue 29), into the block at `base` (columns of `col`
    bytes: T, Y, U, D, REF, as ``_call`` lays them out). The same values bit for bit: the
    batch's C does what the FMI path does (tests/test_closed_loop_fmu.py).

    Returns
    -------
    bool
        True: the run ended ok and its rows are written. False: the FMU has no batch entry
        point, a parameter is a Boolean, or the run did not end ok; the caller
        runs it on the FMI path, which gives its outcome and its words (the instance is reset
        first, so the run is the same).
    """
    inst = lp.inst
    if lp.batch_fn is None or inst.fmu is not lp.fmu:
        return False
    names = tuple(values)
    plan = lp.c_plans.get(names)
    if plan is None:
        reals, real_vrs, others = inst.value_plan(names)
        if any(typ == "Boolean" for typ, _ in others):
            return False              # the batch sets Reals and integers (no Boolean in a closed loop)
        ints = [i for _, items in others for i, _ in items]
        i_vr = np.array([v.valueReference for _, items in others for _, v in items], dtype=np.uintc)
        plan = (reals, np.array(real_vrs, dtype=np.uintc), ints, i_vr)
        if len(lp.c_plans) >= 16:
            lp.c_plans.clear()
        lp.c_plans[names] = plan
    reals, r_vr, ints, i_vr = plan
    vals = list(values.values())
    try:
        rv = np.array([float(vals[i]) for i in reals])
        iv = np.array([int(vals[i]) for i in ints], dtype=np.intc)
    except (TypeError, ValueError, OverflowError):
        return False                  # the FMI path's conversions refuse it in their words
    info, msg = lp.info, lp.msg
    inst.clear_log()
    lp.used = True
    t_call, c_call = time.perf_counter(), time.thread_time()
    got = lp.batch_fn(inst.component, 1, N, 0.0, len(rv), address(r_vr), address(rv), len(iv),
                      address(i_vr) if len(iv) else None, address(iv) if len(iv) else None, ny, nd,
                      base, base + col, base + (1 + ny) * col, base + (5 + ny) * col,
                      base + (5 + ny + nd) * col, info, msg, len(msg))
    LAST_CALL["s"], LAST_CALL["cpu"] = time.perf_counter() - t_call, time.thread_time() - c_call
    if got == 1 and info[2] == CL_OK:
        return True
    inst.clear_log()                  # its messages: the FMI path logs them again
    return False


def run_native(sc, ctrl_name, fmi_version=2):
    """One run of scenario sc with controller ctrl_name, all of it in one C call.

    Parameters
    ----------
    sc : Scenario
        validated; ``supports(sc)`` must hold.
    ctrl_name : str
    fmi_version : int
        2 or 3 (of the closed-loop FMU).

    Returns
    -------
    master.RunResult
        bit-identical to ``Master.run`` with the native controller FMU (runner.run_one with
        backend "native" before issue 19): outputs, torques, reference, errors, measurements
        and diagnostics; status "failed" with fail_time and reason as the master's.
    """
    T, Y, U, D, REF, M, n_done, rows, fail_time, reason, wall, diag_names = _call(sc, ctrl_name, fmi_version)
    diag = {}
    if rows > 0:            # the result's columns are views of D: the rows after the last
        m = n_done + 1      # command hold it (assemble_result's rule for diagnostics)
        if m > rows:
            D[:, rows:m] = D[:, rows - 1:rows]
        diag = {k: D[2 + i, :m] for i, k in enumerate(diag_names)}
    cols = {"x_r": REF[0], "y_r": REF[1], "phi_r": REF[2], "v_r": REF[3], "omega_r": REF[4]}
    return assemble_result(ctrl_name, "failed" if reason is not None else "ok", T, Y.T, U.T, n_done,
                           OUTPUTS, cols, diag, None if M is None else M.T, fail_time, reason,
                           wall, sc.n_steps, int(fmi_version), diag_columns=True)


_IX, _IY, _IPHI = (OUTPUTS.index(k) for k in ("x", "y", "phi"))


def run_native_row(sc, ctrl_name, fmi_version=2):
    """``run_native`` for what a sweep row keeps: the outcome and the flat metrics, without
    building the RunResult (its columns, diagnostics and measurements: ~0.3 ms of a 6 ms run,
    issue 29). The metrics are ``scoring.run_metrics`` of ``run_native``'s result, bit for bit
    (the same arrays: the run's rows, the last command held as ``assemble_result`` holds it,
    the errors (14) of ``laws.metrics.tracking_errors``; tests/test_closed_loop_fmu.py).

    Returns
    -------
    (status, fail_time, fail_reason, wall_time, metrics)
        metrics: {metric in METRICS: value or None} (``scoring.run_metrics``).
    """
    T, Y, U, _, REF, _, n_done, _, fail_time, reason, wall, _ = _call(sc, ctrl_name, fmi_version)
    m = n_done + 1
    status = "failed" if reason is not None else "ok"
    if m >= 2:
        U[:2, m - 1] = U[:2, m - 2]      # the last row holds the last command (assemble_result)
    xe, ye, pe = tracking_errors(Y[_IX, :m], Y[_IY, :m], Y[_IPHI, :m], REF[0, :m], REF[1, :m], REF[2, :m])
    res = RunView(status == "ok", T[:m], {"x_e": xe, "y_e": ye, "phi_e": pe},
                  {"tau_R": U[0, :m], "tau_L": U[1, :m]})
    return status, fail_time, reason, wall, run_metrics(sc, ctrl_name, res)


@dataclass(frozen=True, slots=True)
class RunView:
    """What ``scoring.run_metrics`` reads of a RunResult (ok, t, errors, inputs)."""
    ok: bool
    t: np.ndarray
    errors: dict
    inputs: dict
    wall: float = 0.0          # s of the run (``run_native_batch``: its share of the call)
    cpu: float = 0.0           # s of the process's CPU time, the same way


def prepare_all(scenarios, fmi_version=2):
    """Build (or find) every native FMU the scenarios' runs need, in this process, before
    workers fork (so they do not race to build): the controller FMUs (``native_controllers.prepare``) and
    the whole-run closed-loop FMUs.

    Parameters
    ----------
    scenarios : list of Scenario
    fmi_version : int

    Returns
    -------
    dict
        {controller: controller FMU path (str)}, as ``native_controllers.prepare``.
    """
    out = native_controllers.prepare(scenarios, fmi_version)
    for sc in scenarios:
        for c in sc.controllers:
            prepare(sc, c, fmi_version)
    return out


atexit.register(release_all)
