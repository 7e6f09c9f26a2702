"""The closed loop of a scenario as one native FMU of the project's own (issue 19), and whole
native runs in one C call through it.

    export_closed_loop("offset", "offset.fmu", controller="AFNTSMDC", fmi_version=3)
    res = run_native(scenario, "AFNTSMDC", fmi_version=2)      # a RunResult, as Master.run's

The FMU (``fmu_build.closed_loop``) holds the plant's C, the CasADi-generated C of the
controller, the reference and the disturbance (traced by ``codegen`` from the Python code, as
the native controller / reference / disturbance FMUs are) and the deterministic sensor stage;
doStep of one controller period is one iteration of the master's loop (``loop.ClosedLoop``),
Gauss-Seidel by default, so an exported closed loop reproduces ``nwmr-cosim run`` of the same
scenario bit for bit (tests/test_closed_loop_fmu.py). ``coupling="jacobi"`` gives the Jacobi
coupling with one step of delay of fmpy's container and the SSP masters
(``ssp.delayed_loop(coupling="container")``).

Not covered (refused with one line): sensor noise in an exported FMU (the FMU has no random
generator; the whole-run path below takes the master's own noise samples), a user plant FMU
(the plant is compiled in), the spline reference (not traceable).

Whole native runs (``run_native``; ``runner.run_one`` with ``backend="native"``): one FMU per
structure (controller and its structural choices, trajectory kind, disturbance kinds and
channels, FMI version), cached beside the controller FMUs (``native_backend._cache_root()``) under its GUID; every numeric value (plant, offset, gains, trajectory and disturbance
parameters, sensor, torque limit) is a parameter set at each reset. One instance per FMU per
process (a forked child opens its own). The run is one call of ``nwmr_closed_loop_run`` in the
FMU's binary: all N periods, every recorded value written into the arrays the master records
(``master.assemble_result`` makes the RunResult from them).
"""

from __future__ import annotations

import ctypes
import math
import os
import tempfile
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from nwmr_cosim.errors import EnvironmentFailure, FMUError, UserError

__all__ = ["loop_model", "export_closed_loop", "run_native", "supports", "prepare", "COUPLINGS",
           "release_all", "cli_export_container"]

COUPLINGS = ("gauss-seidel", "jacobi")
_LOCK = threading.RLock()
_BUILT = {}           # (structure key, fmi_version) -> Path
_LOOPS = {"pid": None, "by_path": {}}
_INHERITED = []       # instances inherited over fork(): kept alive so __del__ never frees them
LAST_CALL = {"s": 0.0}    # s, wall time of the last run's one C call (bench/bench_closed_loop.py)
# the codes of nwmr_closed_loop_run (closed_loop_model.c)
CL_OK, CL_DIVERGED, CL_TORQUE, CL_CONTROLLER, CL_PLANT = range(5)


def _traceable_reference(sc):
    from nwmr_cosim.codegen import TRACEABLE_REFERENCES
    return sc.trajectory in TRACEABLE_REFERENCES


def supports(sc, fmu=None):
    """True when a run of scenario sc can go through the closed-loop FMU (bundled plant,
    traceable reference); else the master's loop runs it.

    Parameters
    ----------
    sc : Scenario
    fmu : str or None
        A user plant FMU (the master's ``fmu``), None for the bundled plant.

    Returns
    -------
    bool
    """
    return fmu is None and not sc.fmu_path and not sc.fmu_names and _traceable_reference(sc)


def _controller_model(sc, ctrl_name):
    """(controller SampledModel, its FMU parameter values) with the scenario's gains."""
    from nwmr_cosim.native_backend import _flat, _split_gains, _trace
    from nwmr_cosim.runner import run_gains
    ctrl, values, choices = _split_gains(ctrl_name, run_gains(sc, ctrl_name))
    flat = _flat(values, type(ctrl))
    model, _ = _trace(ctrl_name, choices)
    if not set(flat) <= {p.name for p in model.parameters}:
        full = tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in values.items()))
        model, _ = _trace(ctrl_name, choices, full)
    return model, flat


def _normalised_disturbances(disturbances):
    """The scenario's disturbances with their values replaced by fixed ones: the structure
    (kinds, channels) of the FMU, whose numbers are parameters."""
    return [SimpleNamespace(kind=d.kind, channel=d.channel, amplitude=0.0, t_start=0.0,
                            t_end=math.inf, frequency=1.0) for d in disturbances]


def _source_values(sc):
    """{FMU parameter: value} of the scenario's reference and disturbance."""
    from nwmr_cosim.export_fmu import _disturbance_config, _reference_config
    from nwmr_cosim.trajectories import make_trajectory
    traj = make_trajectory(sc.trajectory, **sc.trajectory_params)
    out = {}
    config, _ = _reference_config(traj.name, traj.params())
    for v in config["variables"]:
        if v["causality"] == "parameter" and v["name"] != "time_grid":
            out[f"reference.{v['name']}"] = v["start"]
    if sc.disturbances:
        config, _ = _disturbance_config(sc.disturbances)
        for v in config["variables"]:
            if v["causality"] == "parameter" and v["name"] != "time_grid":
                out[f"disturbance.{v['name']}"] = v["start"]
    return out


def _loop_values(sc, coupling="gauss-seidel"):
    """{FMU parameter: value} of the loop's own parameters for scenario sc."""
    if coupling not in COUPLINGS:
        raise UserError(f"coupling = {coupling!r} is unknown; allowed: {', '.join(COUPLINGS)}")
    v = dict(sc.plant)
    v.update(offset_x=sc.initial_offset[0], offset_y=sc.initial_offset[1],
             offset_phi=sc.initial_offset[2], torque_limit=sc.torque_limit,
             coupling=COUPLINGS.index(coupling))
    v["sensor.encoder_cpr"] = int(sc.sensor.encoder_cpr or 0)
    v["sensor.delay_steps"] = int(sc.sensor.delay_steps or 0)
    return v


def _noisy(sc):
    s = sc.sensor
    return bool(s.noise_pos or s.noise_phi or s.noise_v or s.noise_omega)


def loop_model(sc, ctrl_name, coupling="gauss-seidel", structure_only=False):
    """The ClosedLoopModel of scenario sc with controller ctrl_name.

    Parameters
    ----------
    sc : Scenario
        validated.
    ctrl_name : str
        CKC, RSMKC, CSMDC or AFNTSMDC.
    coupling : {"gauss-seidel", "jacobi"}
    structure_only : bool
        True: the start values are the defaults of the structure (the whole-run cache: one
        build serves every scenario of that structure, the values are set at each reset);
        False: the scenario's values are the start values (the exported FMU).

    Returns
    -------
    fmu_build.closed_loop.ClosedLoopModel
    """
    from fmu_build.closed_loop import ClosedLoopModel
    from nwmr_cosim import codegen
    from nwmr_cosim.trajectories import make_trajectory
    if not _traceable_reference(sc):
        raise UserError(f"trajectory = {sc.trajectory!r} cannot be compiled into the closed-loop FMU; "
                        f"allowed: {', '.join(codegen.TRACEABLE_REFERENCES)}")
    ctrl, flat = _controller_model(sc, ctrl_name)
    if structure_only:
        ref = codegen.reference_model(sc.trajectory)
        dist = codegen.disturbance_model(_normalised_disturbances(sc.disturbances)) if sc.disturbances else None
        values = {"coupling": COUPLINGS.index(coupling)}
        ident = f"NWMRLoop_{ctrl_name}"
    else:
        ref = codegen.reference_model(make_trajectory(sc.trajectory, **sc.trajectory_params))
        dist = codegen.disturbance_model(sc.disturbances) if sc.disturbances else None
        values = _loop_values(sc, coupling)
        ctrl = _with_starts(ctrl, flat)
        ident = f"NWMRLoop_{''.join(c if c.isalnum() else '_' for c in sc.name)}_{ctrl_name}"
    return ClosedLoopModel(
        model_identifier=ident,
        description=(f"nwmr-cosim closed loop: {ctrl_name} on the {sc.trajectory} reference"
                     + ("" if structure_only else f", scenario {sc.name!r}")
                     + f", {coupling} coupling, plant, controller, reference, disturbance and sensor "
                       "stage in one binary"),
        controller=ctrl, reference=ref, disturbance=dist, values=values,
        stop_time=float(sc.duration) if not structure_only else 20.0)


def _with_starts(model, values):
    import dataclasses
    return dataclasses.replace(model, parameters=tuple(
        dataclasses.replace(p, start=float(values[p.name])) if p.name in values else p
        for p in model.parameters))


def export_closed_loop(scenario="offset", output=None, controller="AFNTSMDC", fmi_version=3,
                       coupling="gauss-seidel"):
    """Write a scenario's closed loop as one native co-simulation FMU.

    Parameters
    ----------
    scenario : str
        Built-in name or TOML path.
    output : str or Path, optional
        The .fmu to write (default ``<scenario>.fmu``).
    controller : str
        CKC, RSMKC, CSMDC, AFNTSMDC.
    fmi_version : {2, 3}
    coupling : {"gauss-seidel", "jacobi"}
        The loop's coupling (a parameter of the FMU: 0 / 1); gauss-seidel reproduces
        ``nwmr-cosim run``, jacobi ``ssp.delayed_loop(coupling="container")``.

    Returns
    -------
    Path
    """
    from fmu_build.build import BuildError
    from fmu_build.closed_loop import build_closed_loop_fmu
    from nwmr_cosim.io import ensure_output_dir
    from nwmr_cosim.scenarios import CONTROLLER_NAMES, load_scenario
    if fmi_version not in (2, 3):
        raise UserError(f"fmi_version = {fmi_version!r} is not supported; allowed: 2, 3")
    controller = str(controller).upper()
    if controller not in CONTROLLER_NAMES:
        raise UserError(f"controller = {controller!r} is unknown; allowed: {', '.join(CONTROLLER_NAMES)}")
    sc = load_scenario(scenario) if isinstance(scenario, (str, Path)) else scenario
    sc.validate()
    if _noisy(sc):
        raise UserError(f"scenario {sc.name!r} has sensor noise, which the closed-loop FMU does not "
                        "generate; allowed: noise_pos = noise_phi = noise_v = noise_omega = 0 (or "
                        "export-container --container fmpy)")
    if sc.fmu_path:
        raise UserError(f"scenario {sc.name!r} uses the plant FMU {sc.fmu_path!r}; the closed-loop FMU "
                        "compiles the bundled plant in (use export-container --container fmpy)")
    output = Path(output or f"{sc.name}.fmu")
    if output.suffix.lower() != ".fmu":
        raise UserError(f"output '{output}' must end in .fmu")
    if output.is_dir():
        raise UserError(f"output '{output}' is a directory")
    ensure_output_dir(output.parent if str(output.parent) else ".")
    model = loop_model(sc, controller, coupling)
    try:
        return build_closed_loop_fmu(model, output, fmi_version=fmi_version)
    except BuildError as exc:
        first = (str(exc).splitlines() or [""])[0]
        raise EnvironmentFailure(f"building {model.model_identifier} failed: {first}") from None
    except OSError as exc:
        raise UserError(f"output '{output}' cannot be written: {exc.strerror or exc}") from None


def cli_export_container(args):
    """`nwmr-cosim export-container [SCENARIO] [-o FILE] [--controller NAME] [--container C]
    [--coupling K] [--backend B] [--fmi-version V]`: the project's closed-loop FMU
    (closed_loop_fmu, default) or fmpy's container FMU (``--container fmpy``)."""
    container = getattr(args, "container", "fmpy")
    coupling = getattr(args, "coupling", None)
    if container == "native":
        if args.backend != "native":
            raise UserError(f"--backend {args.backend} needs --container fmpy (the native closed-loop "
                            "FMU compiles every component into one C binary)")
        print(export_closed_loop(args.scenario, args.output, args.controller,
                                 fmi_version=args.fmi_version, coupling=coupling or "gauss-seidel"))
        return 0
    if coupling not in (None, "jacobi"):
        raise UserError(f"--coupling {coupling} is not available with --container fmpy; allowed: jacobi "
                        "(fmpy's container always couples its FMUs with one step of delay)")
    from nwmr_cosim.container import export_container
    print(export_container(args.scenario, args.output, args.controller,
                           fmi_version=args.fmi_version, backend=args.backend))
    return 0


# ---- whole native runs ----------------------------------------------------------------------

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
    from nwmr_cosim.native_backend import _flat, _split_gains
    from nwmr_cosim.runner import run_gains
    gains = run_gains(sc, ctrl_name)

    def make():
        ctrl, values, choices = _split_gains(ctrl_name, gains)
        return choices, {f"controller.{k}": v for k, v in _flat(values, type(ctrl)).items()}
    return _memo(_CTRL_MEMO, (ctrl_name, repr(sorted(gains.items()))), make)


def _source_part(sc):
    """{reference.<p>, disturbance.<p>: value} of the scenario, memoised."""
    key = (sc.trajectory, repr(sorted(sc.trajectory_params.items())), repr(sc.disturbances))
    return _memo(_SRC_MEMO, key, lambda: _source_values(sc))


def _structure(sc, ctrl_name):
    """What the whole-run FMU of (sc, ctrl_name) is built from, as a hashable key."""
    choices, _ = _controller_part(sc, ctrl_name)
    return (ctrl_name, choices, sc.trajectory,
            tuple((d.kind, d.channel) for d in sc.disturbances))


def _fmu_for(sc, ctrl_name, fmi_version):
    """The cached whole-run FMU file of the structure of (sc, ctrl_name) (built on a miss)."""
    from fmu_build.build import BuildError
    from fmu_build.closed_loop import build_closed_loop_fmu, generate_casadi, guid
    from nwmr_cosim.native_backend import NativeBuildError, _cache_root
    skey = (_structure(sc, ctrl_name), int(fmi_version))
    with _LOCK:
        path = _BUILT.get(skey)
        if path is not None and path.is_file():
            return path
        model = loop_model(sc, ctrl_name, structure_only=True)
        casadi_c, _ = generate_casadi(model)
        key = guid(model, casadi_c).strip("{}")[:18]
        d = _cache_root()                 # the native controller FMUs' directory
        path = d / f"{model.model_identifier}-{key}-fmi{fmi_version}.fmu"
        if not path.is_file():
            try:
                d.mkdir(parents=True, exist_ok=True)
                fd, tmp = tempfile.mkstemp(prefix=f".{model.model_identifier}-", suffix=".fmu", dir=d)
                os.close(fd)
            except OSError as exc:
                raise NativeBuildError(f"the native FMU cache {d} cannot be written ({exc.strerror or exc}); "
                                       "set NWMR_COSIM_CACHE to a writable directory") from None
            try:
                build_closed_loop_fmu(model, tmp, fmi_version=int(fmi_version))
                os.replace(tmp, path)   # atomic: a concurrent builder's identical file may win
            except BuildError as exc:
                raise NativeBuildError(f"--backend native: the {model.model_identifier} FMU cannot be "
                                       f"built into {d}: {exc}") from None
            finally:
                if os.path.exists(tmp):
                    os.unlink(tmp)
        _BUILT[skey] = path
        return path


class _Loop:
    """One instance of a whole-run FMU, reset between runs."""

    def __init__(self, path):
        from nwmr_cosim.fmu_instance import open_fmu, read_description
        self.path = str(path)
        md = read_description(self.path)
        self.inst = open_fmu(self.path, "cs", "closed_loop", model_description=md, logging_on=False)
        self.used = False
        self.names = {v.name for v in md.modelVariables}
        self.n_ctrl = 2 + sum(1 for v in md.modelVariables if v.name.startswith("diag_"))
        self.diag_names = [v.name[5:] for v in md.modelVariables if v.name.startswith("diag_")]
        self._bind()

    def _bind(self):
        f = self.inst.fmu.dll["nwmr_closed_loop_run"]
        vp, dp, ip = ctypes.c_void_p, ctypes.c_void_p, ctypes.POINTER(ctypes.c_int)
        f.argtypes = [vp, ctypes.c_int, dp, dp, dp, dp, dp, dp, dp, ip, ctypes.c_char_p, ctypes.c_size_t]
        f.restype = ctypes.c_int
        self.fn = f
        self.fmu = self.inst.fmu

    def close(self):
        if self.inst is not None:
            self.inst.close()
            self.inst = None


def prepare(sc, ctrl_name, fmi_version=2):
    """Build (or find) the whole-run FMU of (sc, ctrl_name) in this process, before workers fork
    (``native_backend.prepare``); nothing when ``supports(sc)`` does not hold.

    Returns
    -------
    Path or None
    """
    return _fmu_for(sc, ctrl_name, fmi_version) if supports(sc) else None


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
    return None if a is None else a.ctypes.data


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
    from nwmr_cosim.fmi2_log import format_message
    from nwmr_cosim.master import OUTPUTS, _STIFF_HINT, _state_blew_up, assemble_result
    from nwmr_cosim.sensors import SensorModel
    path = _fmu_for(sc, ctrl_name, fmi_version)
    N, h = sc.n_steps, float(sc.step)
    values = _loop_values(sc)
    values.update(_controller_part(sc, ctrl_name)[1])
    values.update(_source_part(sc))
    with _LOCK:
        lp = _loop(path)
        inst = lp.inst
        wall0 = time.perf_counter()
        if lp.used:
            inst.reset()
            if inst.fmu is not lp.fmu:      # a Fatal instance was instantiated anew
                lp._bind()
        inst.clear_log()
        lp.used = True
        T = np.empty(N + 1)
        Y = np.full((N + 1, len(OUTPUTS)), np.nan)
        U = np.zeros((N + 1, 4))
        D = np.empty((N, lp.n_ctrl))
        REF = np.full((N + 1, 7), np.nan)
        sensor = sc.sensor if sc.sensor.active else None
        M = np.full((N + 1, 5), np.nan) if sensor is not None else None
        noise = None
        if sensor is not None:
            sm = SensorModel(sensor, N, h, encoder_index=(0, 1))    # its noise draw: the master's samples
            if sm.noise is not None:
                noise = np.ascontiguousarray(sm.noise, dtype=float)
        info = (ctypes.c_int * 4)()
        msg = ctypes.create_string_buffer(1024)
        n_done, fail_time, reason, rows = N, None, None, N
        try:
            inst.initialize(0.0, N * h, values)
        except FMUError as exc:
            n_done, fail_time, reason, rows = -1, 0.0, str(exc), 0
        else:
            t_call = time.perf_counter()
            code = lp.fn(inst.component, N, _ptr(T), _ptr(Y), _ptr(U), _ptr(D), _ptr(M), _ptr(REF), _ptr(noise),
                         info, msg, len(msg))
            LAST_CALL["s"] = time.perf_counter() - t_call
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
                if n_done <= 0 and _state_blew_up(reason):
                    reason += _STIFF_HINT
        wall = time.perf_counter() - wall0
    diag_rows = {k: D[:rows, 2 + i] for i, k in enumerate(lp.diag_names)} if rows > 0 else {}
    cols = {"x_r": REF[:, 0], "y_r": REF[:, 1], "phi_r": REF[:, 2], "v_r": REF[:, 3], "omega_r": REF[:, 4]}
    return assemble_result(ctrl_name, "failed" if reason is not None else "ok", T, Y, U, n_done,
                           OUTPUTS, cols, diag_rows, M, fail_time, reason, wall, N, int(fmi_version))


import atexit  # noqa: E402 - registered after the definitions it calls

atexit.register(release_all)
