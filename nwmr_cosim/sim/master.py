"""Co-simulation master: a Python controller steps a plant FMU (FMI 2 or 3 co-simulation)
through fmpy.

    with Master() as m:                       # the bundled plant FMU (FMI 2), instantiated once
        res = m.run(make_controller("AFNTSMDC"), make_trajectory("circle"), duration=20.0,
                    offset=(-0.10, -0.10, 0.0), parameters={"dm": 3.6, "dI": 0.01})

Loop (one iteration per controller period h, communication points t_n = t0 + n*h computed
from the integer step count, never accumulated):

    outputs y(t_n) -> sensor model -> controller.step(t_n, ...) -> saturation -> inputs
    (zero-order hold over [t_n, t_n + h]) -> doStep(t_n, h) -> outputs y(t_{n+1})

Variables are looked up by name in modelDescription.xml (optionally through a name map
contract name -> FMU name); value references are never hard-coded. The FMU is instantiated
once and reset (fmi2Reset / fmi3Reset) between runs; parameters are set after the reset, before
initialisation. An FMU call that returns Error/Fatal raises FMUError carrying the FMU's log
(captured with a logger callback). A run whose state becomes non-finite, or whose FMU call
fails, ends early and is returned with status "failed", the time and the reason.

The FMU lifecycle is ``fmi.instance`` (extraction, logger, reset, errors), the loop is
``loop.LoopEngine`` (Gauss-Seidel coupling here) and the sensor model ``sensors.SensorModel``,
a stage of that loop. Speed: the loop calls the FMU's C functions directly with value-reference
arrays prepared once and the recorder rows as buffers (see sim/engine.py).

Examples
--------
>>> from nwmr_cosim.sim.master import Master
>>> from nwmr_cosim.fmi.plant import bundled_fmu
>>> from nwmr_cosim.controllers import make_controller
>>> from nwmr_cosim.laws.trajectories import make_trajectory
>>> m = Master(bundled_fmu(2))
>>> res = m.run(make_controller("CKC"), make_trajectory("circle"), 0.1)   # 0.1 s, h = 0.01 s
>>> res.ok, res.n_steps
(True, 10)
>>> m.close()
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field

import numpy as np

from fmu_build import plant_variables as _variables

from ..core.errors import FMUError, UserError
from ..core.frames import require_pandas
from ..fmi import instance as fmu_instance
from ..fmi.description import read_description
from ..fmi.plant import bundled_fmu
from ..laws.metrics import tracking_errors, wrap_angle
from ..scenario.rules import check_steps
from .engine import LoopEngine, uniform_clock
from .sensors import SensorModel
from .sensors import sensor_active as _sensor_active

__all__ = ["Master", "RunResult", "assemble_result", "ReferenceGrid", "reference_grid", "time_at", "CONTRACT",
           "INPUTS", "OUTPUTS", "PARAMETERS", "REQUIRED", "ZeroController"]

# the contract lists come from the plant's variable table (fmu_build/plant_variables.py)
INPUTS = tuple(_variables.INPUTS)
OUTPUTS = tuple(_variables.OUTPUTS)
PARAMETERS = tuple(_variables.PARAMETERS)
CONTRACT = tuple(_variables.CONTRACT)
# without these the loop cannot run; the rest is recorded / settable when the FMU has it
REQUIRED = INPUTS + ("x", "y", "phi", "v", "omega") + ("x0", "y0", "phi0")
_ENCODER = ("theta_R", "theta_L")
STIFF_HINT = ("; a stiff plant (large friction c_v or c_c, small w_c, small wheel radius r) "
               "may need more RK4 sub-steps: raise the plant parameter n_substeps")


def time_at(n, h, t0=0.0):
    """Communication point n: t0 + n*h (one rounding per point, no accumulated drift)."""
    return t0 + n * h


@dataclass(frozen=True)
class ReferenceGrid:
    """A trajectory sampled on a run's clock, reusable by every run on that clock.

    Attributes
    ----------
    samples : tuple of RefSample
        the reference at t_n = t0 + n h, n = 0..n_steps.
    columns : dict
        x_r, y_r, phi_r (m, m, rad), v_r, omega_r (m/s, rad/s): read-only float64 arrays.
    n_steps : int
    step : float
        h (s).
    t0 : float
        s.
    source : str
        repr of the trajectory sampled (Master.run refuses the grid for another one).
    rows : numpy.ndarray or None
        the samples as an (n_steps + 1) x 7 read-only float64 array (x, y, phi, v, omega, dv,
        domega): the loop in C reads them (``engine.LoopEngine.run``'s ref_rows).
    """
    samples: tuple
    columns: dict
    n_steps: int
    step: float
    t0: float
    source: str
    rows: object = None


def reference_grid(trajectory, n_steps, step, t0=0.0):
    """Sample ``trajectory`` at t_n = t0 + n h (n = 0..n_steps) for ``Master.run``.

    Parameters
    ----------
    trajectory : object
        ``sample(t) -> RefSample`` (laws/trajectories.py).
    n_steps : int
    step : float
        h (s).
    t0 : float
        s.

    Returns
    -------
    ReferenceGrid

    Examples
    --------
    >>> from nwmr_cosim.laws.trajectories import make_trajectory
    >>> g = reference_grid(make_trajectory("circle"), 2, 0.01)
    >>> len(g.samples), float(g.columns["v_r"][0])        # n_steps + 1 samples; m/s
    (3, 0.42)
    """
    n_steps = int(n_steps)
    refs = tuple(trajectory.sample(time_at(n, step, t0)) for n in range(n_steps + 1))
    m = len(refs)
    cols = {"x_r": np.fromiter((r.x for r in refs), float, m),
            "y_r": np.fromiter((r.y for r in refs), float, m),
            "phi_r": np.fromiter((r.phi for r in refs), float, m),
            "v_r": np.fromiter((r.v for r in refs), float, m),
            "omega_r": np.fromiter((r.omega for r in refs), float, m)}
    rows = np.array([(r.x, r.y, r.phi, r.v, r.omega, r.dv, r.domega) for r in refs], dtype=float)
    for c in (*cols.values(), rows):
        c.flags.writeable = False          # shared by the runs that reuse the grid
    return ReferenceGrid(refs, cols, n_steps, float(step), float(t0), repr(trajectory), rows)


class ZeroController:
    """Zero torques: the master's own cost in bench/bench_master.py."""
    name = "ZERO"
    period = 0.01

    def reset(self):
        pass

    def step(self, t, x, y, phi, v, omega, ref):
        return 0.0, 0.0

    def diagnostics(self):
        return {}


# the signals .plot() draws when none are named: the tracking errors (14) and the torques
PLOT_SIGNALS = ("x_e", "y_e", "phi_e", "tau_R", "tau_L")


@dataclass(repr=False)
class RunResult:
    """What one run recorded: numpy arrays, one row per communication point t_n (n = 0..N).

    A run reads like python-control's ``TimeResponseData``: ``run.time`` (= ``run.t``, s) is the
    time vector and every recorded signal has a name (``run.signal_names``) and is reached as
    ``run["x_e"]`` or ``run.x_e`` (the recorded array itself, no copy). The names are those of
    the groups below: outputs (``x``, ``y`` [m], ``phi`` [rad, continuous], ``v`` [m/s],
    ``omega`` [rad/s], wheel angles and speeds, ``tau_R_act``, ``tau_L_act``), inputs
    (``tau_R``, ``tau_L`` [N.m] as commanded after saturation, ``F_d`` [N], ``T_d`` [N.m]),
    reference (``x_r`` .. ``omega_r``), errors (``x_e``, ``y_e`` [m], ``phi_e`` [rad], (14)),
    what a sensor model gave the controller as ``<name>_meas`` and the controller's
    diagnostics as ``diag_<name>``, as in the run's CSV (which adds wrapped ``phi``, ``phi_r``).

    Attributes
    ----------
    controller : str
        The controller's name.
    status : {"ok", "failed"}
        "failed": the run stopped early at ``fail_time`` (s) for ``fail_reason``.
    t : numpy.ndarray
        t_n, s.
    outputs, inputs, reference, errors : dict of numpy.ndarray
        The signal groups above, by name.
    measured : dict of numpy.ndarray or None
        x, y, phi, v, omega as the controller saw them (only with a sensor model).
    diagnostics : dict of numpy.ndarray
        The controller's ``diagnostics()`` per step.
    fail_time : float or None
    fail_reason : str or None
    wall_time : float
        s: set-up and the steps (not the recording into columns).
    n_steps : int
        Steps run.
    fmi_version : int
        The plant FMU's FMI version.

    Examples
    --------
    >>> import nwmr_cosim as nc
    >>> run = nc.run("offset", controllers=["CKC"], duration=0.5)["CKC"]
    >>> run
    RunResult('CKC', ok, t = 0 .. 0.5 s, 51 samples, ... signals)
    >>> float(run["x_e"][0]) == float(run.x_e[0]) == float(run.errors["x_e"][0])
    True
    >>> df = run.to_pandas()                  # wide: one row per sample, one column per signal
    >>> df.index.name, df.shape[0], "tau_R" in df.columns
    ('t', 51, True)

    Raises
    ------
    UserError
        ``run[name]`` of a signal it did not record (``AttributeError`` for ``run.name``).
    """
    controller: str
    status: str                       # "ok" or "failed"
    t: np.ndarray
    outputs: dict                     # plant output name -> array (true plant values)
    inputs: dict                      # tau_R, tau_L (commanded, after saturation), F_d, T_d
    reference: dict                   # x_r, y_r, phi_r, v_r, omega_r
    errors: dict                      # x_e, y_e, phi_e of (14) on the true posture
    measured: dict | None = None      # what the controller saw (when a sensor model is on)
    diagnostics: dict = field(default_factory=dict)
    fail_time: float | None = None
    fail_reason: str | None = None
    wall_time: float = 0.0            # s: set-up and the steps (not the recording into columns)
    n_steps: int = 0
    fmi_version: int = 2

    def __repr__(self):
        n = len(self.t)
        span = f"t = {self.t[0]:g} .. {self.t[-1]:g} s" if n else "no samples"
        state = "ok" if self.ok else f"failed at t = {self.fail_time} s: {self.fail_reason}"
        return (f"RunResult({self.controller!r}, {state}, {span}, {n} samples, "
                f"{len(self.signal_names)} signals)")

    @property
    def time(self):
        """The time vector t_n, s (python-control's name for ``t``)."""
        return self.t

    def signals(self):
        """{name: array} of every recorded signal, in the run CSV's order (the arrays
        themselves, not copies; built on each call, nothing is stored)."""
        out = {**self.outputs, **self.inputs, **self.reference, **self.errors}
        out.update({k + "_meas": v for k, v in (self.measured or {}).items()})
        out.update({"diag_" + k: v for k, v in self.diagnostics.items()})
        return out

    @property
    def signal_names(self):
        """The names ``run[name]`` accepts (list of str)."""
        return list(self.signals())

    def __getitem__(self, name):
        sig = self.signals()
        if name not in sig:
            raise UserError(f"signal {name!r} is not recorded in this run; allowed: {', '.join(sig)}")
        return sig[name]

    def __getattr__(self, name):
        # only reached when normal lookup fails; the guard keeps copy/pickle (no fields yet) sane
        if name.startswith("_") or "outputs" not in self.__dict__:
            raise AttributeError(name)
        sig = self.signals()
        if name in sig:
            return sig[name]
        raise AttributeError(f"'RunResult' object has no attribute or signal {name!r}")

    def to_pandas(self):
        """The run as one wide pandas DataFrame.

        Returns
        -------
        pandas.DataFrame
            Indexed by ``t`` (s), one row per communication point and one column per signal
            (``signal_names``, SI units). pandas is imported here (optional dependency).
        """
        pd = require_pandas("RunResult.to_pandas")
        return pd.DataFrame(self.signals(), index=pd.Index(self.t, name="t"))

    def plot(self, signals=None, **kwargs):
        """A time-response plot of named signals (python-control's ``time_response_plot``).

        Parameters
        ----------
        signals : sequence of str or None
            Names from ``signal_names``, one subplot each (None: x_e, y_e, phi_e, tau_R,
            tau_L).
        **kwargs
            Passed on to ``control.time_response_plot`` (e.g. ``ax``, ``title``).

        Returns
        -------
        control.ControlPlot
            ``.figure``, ``.axes`` (one row per signal), ``.lines``.
        """
        names = list(PLOT_SIGNALS if signals is None else
                     ([signals] if isinstance(signals, str) else signals))
        if not names:
            raise UserError("signals = [] is empty; allowed: names from run.signal_names")
        data = np.vstack([np.asarray(self[n], dtype=float) for n in names])
        import control as ct  # the plot only: control costs ~0.5 s, runs never need it
        kwargs.setdefault("title", f"{self.controller}: " + ", ".join(names))
        resp = ct.TimeResponseData(self.t, data, output_labels=names, sysname=self.controller,
                                    issiso=False, plot_inputs=False)
        return resp.plot(**kwargs)

    @property
    def ok(self):
        return self.status == "ok"

    def columns(self):
        """(header, columns) for a CSV: time, outputs, phi wrapped, inputs, reference, errors,
        measurements and diagnostics."""
        head, cols = ["t"], [self.t]
        for k, v in self.outputs.items():
            if k == "phi":
                head += ["phi", "phi_unwrapped"]
                cols += [wrap_angle(v), v]
            else:
                head.append(k)
                cols.append(v)
        for group in (self.inputs, self.reference, self.errors):
            for k, v in group.items():
                if k == "phi_r":
                    head += ["phi_r", "phi_r_unwrapped"]
                    cols += [wrap_angle(v), v]
                else:
                    head.append(k)
                    cols.append(v)
        for k, v in (self.measured or {}).items():
            head.append(k + "_meas")
            cols.append(v)
        for k, v in self.diagnostics.items():
            head.append("diag_" + k)
            cols.append(v)
        return head, cols


class Master:
    """Loads a plant FMU once and runs closed loops on it.

    Parameters
    ----------
    fmu : str or pathlib.Path or None
        Path of a plant FMU with the contract variables (None: the bundled plant).
    fmi_version : int
        2 or 3 (used for the bundled plant; a user FMU's own version is read from
        its modelDescription.xml).
    names : dict or None
        Optional map contract name -> variable name in the FMU.
    instance_name : str
        FMI instance name.
    """

    def __init__(self, fmu=None, fmi_version=2, names=None, instance_name="plant"):
        self.bundled = fmu is None and not names     # the plant sim.whole_run compiles in
        if fmu is None:
            fmu = bundled_fmu(fmi_version=fmi_version)
        self.path = str(fmu)
        md = read_description(self.path)
        if md.coSimulation is None:
            raise UserError(f"FMU '{self.path}' does not support co-simulation")
        self.model_description = md
        self.fmi_version = int(md.fmiVersion.split(".")[0])
        if self.fmi_version not in (2, 3):
            raise UserError(f"FMU '{self.path}' is FMI {md.fmiVersion}; allowed: FMI 2.0 or 3.0")
        names = dict(names or {})
        bad = [k for k in names if k not in CONTRACT]
        if bad:
            raise UserError(f"name map: {', '.join(bad)} not contract variables; allowed: {', '.join(CONTRACT)}")
        clash = _variables.shared_target(names)
        if clash is not None:
            raise UserError(f"name map: {' and '.join(clash[1])} are all mapped onto the FMU "
                            f"variable {clash[0]!r}; allowed: one contract variable per FMU variable")
        self.names = {k: names.get(k, k) for k in CONTRACT}
        by_name = {v.name: v for v in md.modelVariables}
        missing = [f"{k}" + (f" (as '{self.names[k]}')" if self.names[k] != k else "")
                   for k in REQUIRED if self.names[k] not in by_name]
        if missing:
            raise UserError(f"FMU '{self.path}' lacks the contract variables {', '.join(missing)}")
        # right names are not enough: the loop sets inputs and parameters and reads outputs
        want = {**dict.fromkeys(INPUTS, "input"), **dict.fromkeys(OUTPUTS, "output"),
                **dict.fromkeys(PARAMETERS, "parameter")}
        wrong = [f"{k} ('{self.names[k]}' is {by_name[self.names[k]].causality}, needs {want[k]})"
                 for k in CONTRACT if self.names[k] in by_name
                 and by_name[self.names[k]].causality != want[k]]
        if wrong:
            raise UserError(f"FMU '{self.path}' has contract variables of the wrong causality: "
                            + ", ".join(wrong))
        self.vars = {k: by_name[self.names[k]] for k in CONTRACT if self.names[k] in by_name}
        self.outputs = tuple(k for k in OUTPUTS if k in self.vars)
        self._out_index = {k: i for i, k in enumerate(self.outputs)}
        self._inst = None
        self._used = False
        self._inst = fmu_instance.open_fmu(self.path, "cs", instance_name, model_description=md)
        oi = self._out_index
        self._loop = LoopEngine(self._inst, [self.vars[k].valueReference for k in INPUTS],
                                [self.vars[k].valueReference for k in self.outputs],
                                [oi[k] for k in ("x", "y", "phi", "v", "omega")])

    # -- FMU lifecycle -----------------------------------------------------------------------
    @property
    def instance(self):
        """The plant's fmu_instance.FMUInstance."""
        return self._inst

    @property
    def _fmu(self):
        # the fmpy object (tests poke at it)
        return self._inst.fmu if self._inst is not None else None

    def log_text(self):
        """The FMU's log messages captured since the last run started."""
        return self._inst.log_text() if self._inst is not None else ""

    def _status(self, what, st, t=None):
        self._inst.check(what, st, t)

    def _setup(self, t0, stop, params):
        """Reset (if used before), set parameters (contract names), initialise at t0."""
        inst = self._inst
        if self._used:
            inst.reset()        # a Fatal instance is instantiated anew there
        else:
            inst.clear_log()
        self._used = True
        inst.initialize(t0, stop, {self.names[k]: v for k, v in params.items()})

    def close(self):
        """Free the instance and release the extracted FMU."""
        if getattr(self, "_inst", None) is not None:
            self._inst.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    def start_value(self, name):
        """The FMU's start value of a contract variable (float) or None."""
        var = self.vars.get(name)
        if var is None or var.start is None:
            return None
        return float(var.start)

    # -- the loop ----------------------------------------------------------------------------
    def run(self, controller, trajectory, duration, step=0.01, parameters=None,
            offset=(0.0, 0.0, 0.0), disturbance=None, sensor=None, torque_limit=0.0,
            record_diagnostics=True, t0=0.0, references=None):
        """One closed-loop run; returns a RunResult (status "failed" on divergence/FMU error).

        Parameters
        ----------
        controller : object
            With step(t, x, y, phi, v, omega, ref) -> (tau_R, tau_L) (N.m), reset().
        trajectory : object
            With sample(t) -> RefSample (t in s).
        duration : float
            Run length, s; N = round(duration / step) steps.
        step : float
            Communication step = controller period, s.
        parameters : dict or None
            Plant parameters {contract name: value} in the FMU's units (x0, y0, phi0 come
            from offset).
        offset : (float, float, float)
            Initial posture minus the reference posture at t0 (m, m, rad).
        disturbance : (numpy.ndarray, numpy.ndarray) or None
            (F_d, T_d) arrays of length N+1 sampled at t_n (N, N.m).
        sensor : object or None
            An object with noise_pos, noise_phi, noise_v, noise_omega, seed,
            encoder_cpr and delay_steps (see ``scenario.scenario.SensorSpec``).
        torque_limit : float
            > 0 clips each commanded torque to +/- torque_limit (N.m); 0: no limit.
        record_diagnostics : bool
            Record the controller's diagnostics as columns of the result.
        t0 : float
            Start time, s.
        references : ReferenceGrid or None
            None, or ``reference_grid(trajectory, N, step, t0)`` made earlier (the
            runs of one scenario share it: sampling 2,001 points costs milliseconds).

        Returns
        -------
        RunResult
            Status "failed" on divergence or an FMU error.
        """
        h = float(step)
        if not (h > 0 and math.isfinite(h)):
            raise UserError(f"step = {step!r} is out of range; allowed: > 0")
        N = int(round(duration / h))
        if N < 1:
            raise UserError(f"duration = {duration!r} is out of range; allowed: at least one step of {h:g} s")
        check_steps(N * h, h)        # the recorder below holds every step (a Scenario checks it too)
        params = dict(parameters or {})
        for k in params:
            if k not in self.vars:
                raise UserError(f"plant parameter {k!r} is not in the FMU '{os.path.basename(self.path)}'; "
                                f"allowed: {', '.join(k for k in PARAMETERS if k in self.vars)}")
        if references is None:
            references = reference_grid(trajectory, N, h, t0)
        elif (references.n_steps, references.step, references.t0) != (N, h, float(t0)):
            raise UserError(f"references: grid of {references.n_steps} steps of "
                            f"{references.step:g} s from {references.t0:g} s; this run needs "
                            f"{N} steps of {h:g} s from {float(t0):g} s")
        elif references.source != repr(trajectory):
            raise UserError(f"references: sampled from {references.source}, not from the run's "
                            f"trajectory {trajectory!r}")
        refs = references.samples
        ref0 = refs[0]
        params["x0"] = ref0.x + offset[0]
        params["y0"] = ref0.y + offset[1]
        params["phi0"] = ref0.phi + offset[2]
        if sensor is not None and getattr(sensor, "encoder_cpr", 0) and not all(k in self.vars for k in _ENCODER):
            raise UserError("encoder quantisation needs the outputs theta_R, theta_L, which the FMU lacks")

        # preallocated recorder ---------------------------------------------------------------
        no = len(self.outputs)
        T = np.empty(N + 1)
        Y = np.full((N + 1, no), np.nan)
        U = np.zeros((N + 1, 4))
        if disturbance is not None:
            F_d, T_d = disturbance
            U[:, 2] = np.asarray(F_d, dtype=float)[:N + 1]
            U[:, 3] = np.asarray(T_d, dtype=float)[:N + 1]

        controller.reset()
        wall0 = time.perf_counter()
        status, fail_time, reason = "ok", None, None
        n_done = N
        diag_rows = {}
        measured = None
        post = 0.0           # s after the steps (the diagnostics' columns): not in wall_time
        try:
            self._setup(t0, time_at(N, h, t0), params)
            self._loop.read_outputs(Y, 0, t0)          # outputs at t0
        except FMUError as exc:                        # an initialisation failure: no samples
            n_done, fail_time, reason = -1, t0, str(exc)
        else:
            stage = None
            if sensor is not None and _sensor_active(sensor):
                r = float(params.get("r", self.start_value("r") or 0.042))
                b = float(params.get("b", self.start_value("b") or 0.186))
                enc = tuple(self._out_index[k] for k in _ENCODER) if sensor.encoder_cpr else None
                stage = SensorModel(sensor, N, h, r, b, enc)
            times, steps = uniform_clock(N, h, t0)
            t_loop = time.perf_counter()
            out = self._loop.run(controller, refs, T, Y, U, times, steps, stage=stage,
                                 torque_limit=float(torque_limit),
                                 record_diagnostics=record_diagnostics, ref_rows=references.rows)
            post = time.perf_counter() - t_loop - out.elapsed
            n_done, fail_time, reason, diag_rows = out.n_done, out.fail_time, out.reason, out.diagnostics
            if stage is not None:
                measured = stage.recorded()
            if reason is not None and n_done <= 0 and state_blew_up(reason):
                reason += STIFF_HINT
        if reason is not None:
            status = "failed"
        wall = time.perf_counter() - wall0 - post

        return assemble_result(getattr(controller, "name", type(controller).__name__), status,
                               T, Y, U, n_done, self.outputs, references.columns, diag_rows,
                               measured, fail_time, reason, wall, N, self.fmi_version)


def assemble_result(name, status, T, Y, U, n_done, output_names, reference_columns, diag_rows,
                    measured, fail_time, reason, wall, n_steps, fmi_version, diag_columns=False):
    """The RunResult of one run from the recorder arrays (the master's, and the closed-loop
    FMU's whole native run, nwmr_cosim.sim.whole_run, which fills the same arrays in C).

    Parameters
    ----------
    name, status : str
    T, Y, U : numpy arrays
        t_n (s), plant outputs (columns ``output_names``), tau_R, tau_L, F_d, T_d applied over
        step n; rows 0..n_done valid.
    n_done : int
        last valid row (-1: none).
    reference_columns : dict
        x_r .. omega_r over the whole grid (sliced here).
    diag_rows : dict
        {diagnostic: values of the steps whose command reached the plant}.
    measured : array (N + 1, 5) or None
    fail_time, reason, wall, n_steps, fmi_version
        as in RunResult.
    diag_columns : bool
        diag_rows are already the result's columns (n_done + 1 values each, the last rows
        filled, arrays of this run only: the whole native run's), kept as they are.

    Returns
    -------
    RunResult
    """
    m = n_done + 1                       # rows 0..n_done hold valid outputs
    T = T[:m]                            # written by the loop: the t passed to doStep
    Y = Y[:m]
    U = U[:m]
    if m >= 2:
        U[m - 1, :2] = U[m - 2, :2]      # the last row holds the last command (ZOH)
    # a column the caller wrote contiguously (Y, U in column-major order: the whole native
    # run's) is taken as it is; the master's rows are copied into columns
    outputs = {k: np.ascontiguousarray(Y[:, i]) for i, k in enumerate(output_names)}
    inputs = {k: np.ascontiguousarray(U[:, i]) for i, k in enumerate(INPUTS)}
    # the master's reference columns are the shared read-only grid's: copied
    reference = {k: c[:m] if c.flags.writeable else c[:m].copy() for k, c in reference_columns.items()}
    xe, ye, pe = tracking_errors(outputs["x"], outputs["y"], outputs["phi"],
                                 reference["x_r"], reference["y_r"], reference["phi_r"])
    diags = dict(diag_rows) if diag_columns else {}
    if not diag_columns:
        for k, vals in diag_rows.items():      # one value per step; the last row holds the last
            k_rows = len(vals)
            col = np.full(m, np.nan)
            col[:min(k_rows, m)] = vals[:m]
            if k_rows < m:
                col[k_rows:] = col[k_rows - 1]
            diags[k] = col
    meas = None
    if measured is not None:
        meas = {k: np.ascontiguousarray(measured[:m, i]) for i, k in enumerate(("x", "y", "phi", "v", "omega"))}
    return RunResult(controller=name,
                     status=status, t=T, outputs=outputs, inputs=inputs, reference=reference,
                     errors={"x_e": xe, "y_e": ye, "phi_e": pe}, measured=meas,
                     diagnostics=diags, fail_time=fail_time, fail_reason=reason,
                     wall_time=wall, n_steps=n_steps, fmi_version=fmi_version)


def state_blew_up(reason):
    """The plant state (not the controller's torque) became non-finite / diverged."""
    return "diverged plant state" in reason or "became non-finite" in reason
