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

Speed: the per-step path calls the FMU's C functions directly (ctypes function objects with
void-pointer argument types, made once per instance) with value-reference arrays prepared
once; getReal writes straight into the preallocated recorder row, setReal reads straight
from it, so a step allocates nothing but the controller's own objects.
"""

from __future__ import annotations

import collections
import ctypes
import math
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field

import numpy as np

from . import fmi2_log
from .errors import FMUError, UserError

__all__ = ["Master", "RunResult", "time_at", "CONTRACT", "INPUTS", "OUTPUTS", "PARAMETERS",
           "REQUIRED", "ZeroController"]

INPUTS = ("tau_R", "tau_L", "F_d", "T_d")
OUTPUTS = ("x", "y", "phi", "v", "omega", "theta_R", "theta_L", "omega_R", "omega_L",
           "tau_R_act", "tau_L_act")
PARAMETERS = ("m0", "I0", "r", "b", "h", "dm", "dI", "c_v", "c_c", "w_c", "T_act", "tau_max",
              "x0", "y0", "phi0", "v0", "omega0", "n_substeps")
CONTRACT = INPUTS + OUTPUTS + PARAMETERS
# without these the loop cannot run; the rest is recorded / settable when the FMU has it
REQUIRED = INPUTS + ("x", "y", "phi", "v", "omega") + ("x0", "y0", "phi0")
_ENCODER = ("theta_R", "theta_L")
_DIVERGED = 1e12     # |x + y + phi + v + omega| beyond this counts as diverged (as non-finite does)


def time_at(n, h, t0=0.0):
    """Communication point n: t0 + n*h (one rounding per point, no accumulated drift)."""
    return t0 + n * h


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


@dataclass
class RunResult:
    """What one run recorded. Arrays have one row per communication point t_n (n = 0..N)."""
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
    wall_time: float = 0.0
    n_steps: int = 0
    fmi_version: int = 2

    @property
    def ok(self):
        return self.status == "ok"

    def columns(self):
        """(header, columns) for a CSV: time, outputs, phi wrapped, inputs, reference, errors,
        measurements and diagnostics."""
        from .metrics import wrap_angle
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

    Args:
        fmu: path of a plant FMU with the contract variables (None: the bundled plant).
        fmi_version: 2 or 3 (used for the bundled plant; a user FMU's own version is read from
            its modelDescription.xml).
        names: optional map contract name -> variable name in the FMU.
        instance_name: FMI instance name.
    """

    def __init__(self, fmu=None, fmi_version=2, names=None, instance_name="plant"):
        from fmpy import extract, read_model_description
        if fmu is None:
            from .plant import bundled_fmu
            fmu = bundled_fmu(fmi_version=fmi_version)
        self.path = str(fmu)
        if os.path.isdir(self.path):
            raise UserError(f"FMU '{self.path}' is a directory; give the .fmu file")
        if not os.path.isfile(self.path):
            raise UserError(f"FMU '{self.path}' does not exist")
        try:
            md = read_model_description(self.path)
        except Exception as exc:  # fmpy raises plain Exceptions for broken archives / XML
            raise UserError(f"FMU '{self.path}' cannot be read: {exc}") from None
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
        self._unzip = extract(self.path)
        self._log = collections.deque(maxlen=200)
        self._fmu = None
        self._used = False
        self._instantiate(instance_name)

    # -- FMU lifecycle -----------------------------------------------------------------------
    def _instantiate(self, instance_name):
        md = self.model_description
        cs = md.coSimulation
        if self.fmi_version == 2:
            from fmpy import fmi2
            fmu = fmi2.FMU2Slave(guid=md.guid, unzipDirectory=self._unzip,
                                 modelIdentifier=cs.modelIdentifier, instanceName=instance_name)
            # one process-wide logger routes this instance's messages back to this Master
            cb, self._log_key = fmi2_log.callbacks(self)
            self._callbacks = cb
            self._guard("fmi2Instantiate", lambda: fmu.instantiate(callbacks=cb, loggingOn=False))
            names = {"set": "fmi2SetReal", "get": "fmi2GetReal", "step": "fmi2DoStep"}
            argt = {"set": [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p],
                    "get": [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p],
                    "step": [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]}
        else:
            from fmpy import fmi3
            fmu = fmi3.FMU3Slave(guid=md.instantiationToken, unzipDirectory=self._unzip,
                                 modelIdentifier=cs.modelIdentifier, instanceName=instance_name)
            self._guard("fmi3InstantiateCoSimulation",
                        lambda: fmu.instantiate(loggingOn=False, logMessage=self._logger3))
            names = {"set": "fmi3SetFloat64", "get": "fmi3GetFloat64", "step": "fmi3DoStep"}
            vp = ctypes.c_void_p
            argt = {"set": [vp, vp, ctypes.c_size_t, vp, ctypes.c_size_t],
                    "get": [vp, vp, ctypes.c_size_t, vp, ctypes.c_size_t],
                    "step": [vp, ctypes.c_double, ctypes.c_double, ctypes.c_bool, vp, vp, vp, vp]}
        self._fmu = fmu
        # private ctypes function objects (dll[name] makes a new one; fmpy's stay untouched)
        self._raw = {}
        for k, n in names.items():
            f = fmu.dll[n]
            f.argtypes = argt[k]
            f.restype = ctypes.c_int
            self._raw[k] = f
        vrt = ctypes.c_uint32
        self._in_vr = (vrt * 4)(*[self.vars[k].valueReference for k in INPUTS])
        self._out_vr = (vrt * len(self.outputs))(*[self.vars[k].valueReference for k in self.outputs])
        self._step_flags = [ctypes.c_bool() for _ in range(3)] + [ctypes.c_double()]
        self._used = False

    def _logger3(self, env, status, category, message):
        self._log_message(status, category, message)

    def _log_message(self, status, category, message):
        self._log.append(fmi2_log.format_message(status, category, message))

    def log_text(self):
        """The FMU's log messages captured since the last run started."""
        return "\n".join(self._log)

    def _guard(self, what, fn):
        """Run an fmpy call; an FMI error status becomes FMUError with the FMU's log."""
        try:
            return fn()
        except FMUError:
            raise
        except Exception as exc:
            raise FMUError(f"{what} failed ({exc})", log=self.log_text()) from None

    def _status(self, what, st, t=None):
        if st > 1:   # Discard, Error, Fatal (Warning is fine)
            label = {2: "discard", 3: "error", 4: "fatal"}.get(st, f"status {st}")
            at = f" at t = {t:.6g} s" if t is not None else ""
            raise FMUError(f"{what} returned {label}{at}", log=self.log_text())

    def _setup(self, t0, stop, params):
        """Reset (if used before), set parameters, initialise at t0."""
        fmu = self._fmu
        v3 = self.fmi_version == 3
        if self._used:
            try:
                self._guard("reset", fmu.reset)
            except FMUError:
                # an instance in the Fatal state cannot be reset: start a fresh one
                self._free()
                self._instantiate(self._fmu_instance_name)
        self._used = True
        self._log.clear()
        fmu = self._fmu
        if not v3:
            self._guard("fmi2SetupExperiment", lambda: fmu.setupExperiment(startTime=t0, stopTime=stop))
        reals, ints = [], []
        for k, val in params.items():
            var = self.vars[k]
            (ints if var.type in ("Integer", "Int32", "Int64", "UInt32") else reals).append((var, val))
        if reals:
            vr = [v.valueReference for v, _ in reals]
            vals = [float(x) for _, x in reals]
            self._guard("set parameters", lambda: (fmu.setFloat64 if v3 else fmu.setReal)(vr, vals))
        for var, val in ints:
            setter = fmu.setInteger if not v3 else getattr(fmu, "set" + var.type)
            self._guard(f"set parameter {var.name}", lambda: setter([var.valueReference], [int(val)]))
        if v3:
            self._guard("fmi3EnterInitializationMode",
                        lambda: fmu.enterInitializationMode(startTime=t0, stopTime=stop))
        else:
            self._guard("fmi2EnterInitializationMode", fmu.enterInitializationMode)
        self._guard("exitInitializationMode", fmu.exitInitializationMode)

    @property
    def _fmu_instance_name(self):
        return self._fmu.instanceName if self._fmu is not None else "plant"

    def _free(self):
        if self._fmu is not None:
            try:
                self._fmu.freeInstance()
            except Exception:
                pass
            self._fmu = None
        fmi2_log.release(getattr(self, "_log_key", None))

    def close(self):
        """Free the instance and remove the extracted FMU."""
        self._free()
        if getattr(self, "_unzip", None):
            shutil.rmtree(self._unzip, ignore_errors=True)
            self._unzip = None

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
            record_diagnostics=True, t0=0.0):
        """One closed-loop run; returns a RunResult (status "failed" on divergence/FMU error).

        Args:
            controller: object with step(t, x, y, phi, v, omega, ref) -> (tau_R, tau_L), reset().
            trajectory: object with sample(t) -> RefSample.
            duration: run length (s); N = round(duration / step) steps.
            step: communication step = controller period (s).
            parameters: plant parameters {contract name: value} (x0, y0, phi0 come from offset).
            offset: initial posture minus the reference posture at t0 (m, m, rad).
            disturbance: None or (F_d, T_d) arrays of length N+1 sampled at t_n (N, N.m).
            sensor: None or an object with noise_pos, noise_phi, noise_v, noise_omega, seed,
                encoder_cpr and delay_steps (see scenarios.SensorSpec).
            torque_limit: > 0 clips each commanded torque to +/- torque_limit (N.m).
        """
        h = float(step)
        if not (h > 0 and math.isfinite(h)):
            raise UserError(f"step = {step!r} is out of range; allowed: > 0")
        N = int(round(duration / h))
        if N < 1:
            raise UserError(f"duration = {duration!r} is out of range; allowed: at least one step of {h:g} s")
        params = dict(parameters or {})
        for k in params:
            if k not in self.vars:
                raise UserError(f"plant parameter {k!r} is not in the FMU '{os.path.basename(self.path)}'; "
                                f"allowed: {', '.join(k for k in PARAMETERS if k in self.vars)}")
        ref0 = trajectory.sample(t0)
        params["x0"] = ref0.x + offset[0]
        params["y0"] = ref0.y + offset[1]
        params["phi0"] = ref0.phi + offset[2]
        if sensor is not None and getattr(sensor, "encoder_cpr", 0) and not all(k in self.vars for k in _ENCODER):
            raise UserError(f"encoder quantisation needs the outputs theta_R, theta_L, which the FMU lacks")

        # preallocated recorder ---------------------------------------------------------------
        no = len(self.outputs)
        T = np.empty(N + 1)
        Y = np.full((N + 1, no), np.nan)
        U = np.zeros((N + 1, 4))
        if disturbance is not None:
            F_d, T_d = disturbance
            U[:, 2] = np.asarray(F_d, dtype=float)[:N + 1]
            U[:, 3] = np.asarray(T_d, dtype=float)[:N + 1]
        refs = [trajectory.sample(time_at(n, h, t0)) for n in range(N + 1)]

        controller.reset()
        wall0 = time.perf_counter()
        status, fail_time, reason = "ok", None, None
        n_done = N
        diag_rows = []
        measured = None
        self._fail_n, self._fail_t = -1, t0      # an initialisation failure leaves no samples
        try:
            self._setup(t0, time_at(N, h, t0), params)
            # outputs at t0
            st = self._get(Y, 0)
            self._status("getReal", st, t0)
            sensing = sensor is not None and _sensor_active(sensor)
            if sensing:
                measured, n_done, fail_time, reason = self._loop_sensor(
                    controller, refs, T, Y, U, N, h, t0, float(torque_limit), record_diagnostics,
                    diag_rows, sensor, params)
            else:
                n_done, fail_time, reason = self._loop(
                    controller, refs, T, Y, U, N, h, t0, float(torque_limit), record_diagnostics,
                    diag_rows)
        except FMUError as exc:
            n_done, fail_time, reason = self._fail_n, self._fail_t, str(exc)
        if reason is not None:
            status = "failed"
        wall = time.perf_counter() - wall0

        # results ---------------------------------------------------------------------------
        m = n_done + 1                       # rows 0..n_done hold valid outputs
        T = T[:m]                            # written by the loop: the t passed to doStep
        Y = Y[:m]
        U = U[:m]
        if m >= 2:
            U[m - 1, :2] = U[m - 2, :2]      # the last row holds the last command (ZOH)
        outputs = {k: Y[:, i].copy() for i, k in enumerate(self.outputs)}
        inputs = {k: U[:, i].copy() for i, k in enumerate(INPUTS)}
        rr = refs[:m]
        reference = {"x_r": np.fromiter((r.x for r in rr), float, m),
                     "y_r": np.fromiter((r.y for r in rr), float, m),
                     "phi_r": np.fromiter((r.phi for r in rr), float, m),
                     "v_r": np.fromiter((r.v for r in rr), float, m),
                     "omega_r": np.fromiter((r.omega for r in rr), float, m)}
        from .metrics import tracking_errors
        xe, ye, pe = tracking_errors(outputs["x"], outputs["y"], outputs["phi"],
                                     reference["x_r"], reference["y_r"], reference["phi_r"])
        diags = {}
        if diag_rows:
            keys = list(diag_rows[0].keys())
            k_rows = len(diag_rows)
            for k in keys:
                col = np.full(m, np.nan)
                vals = np.fromiter((float(d.get(k, np.nan)) for d in diag_rows), float, k_rows)
                col[:min(k_rows, m)] = vals[:m]
                if k_rows < m and k_rows:
                    col[k_rows:] = col[k_rows - 1]
                diags[k] = col
        meas = None
        if measured is not None:
            meas = {k: measured[:m, i].copy() for i, k in enumerate(("x", "y", "phi", "v", "omega"))}
        return RunResult(controller=getattr(controller, "name", type(controller).__name__),
                         status=status, t=T, outputs=outputs, inputs=inputs, reference=reference,
                         errors={"x_e": xe, "y_e": ye, "phi_e": pe}, measured=meas,
                         diagnostics=diags, fail_time=fail_time, fail_reason=reason,
                         wall_time=wall, n_steps=N, fmi_version=self.fmi_version)

    def _get(self, Y, row):
        base = Y.ctypes.data + row * Y.strides[0]
        if self.fmi_version == 3:
            return self._raw["get"](self._fmu.component, ctypes.addressof(self._out_vr),
                                    len(self.outputs), base, len(self.outputs))
        return self._raw["get"](self._fmu.component, ctypes.addressof(self._out_vr),
                                len(self.outputs), base)

    def _loop(self, controller, refs, T, Y, U, N, h, t0, lim, record_diag, diag_rows):
        """The ideal-sensor loop. Returns (n_done, fail_time, reason)."""
        comp = self._fmu.component
        v3 = self.fmi_version == 3
        set_in, do_step, get_out = self._raw["set"], self._raw["step"], self._raw["get"]
        in_vr, out_vr = ctypes.addressof(self._in_vr), ctypes.addressof(self._out_vr)
        fl = [ctypes.addressof(f) for f in self._step_flags]
        f0, f1, f2, f3 = fl
        term = self._step_flags[1]
        no = len(self.outputs)
        oi = self._out_index
        ix, iy, ip, iv, iw = oi["x"], oi["y"], oi["phi"], oi["v"], oi["omega"]
        Yv = memoryview(Y).cast("B").cast("d")
        Uv = memoryview(U).cast("B").cast("d")
        Tv = memoryview(T)
        y_base, y_row = Y.ctypes.data, Y.strides[0]
        u_base, u_row = U.ctypes.data, U.strides[0]
        ctrl_step = controller.step
        diag = controller.diagnostics if record_diag else None
        append = diag_rows.append
        LIM = _DIVERGED
        self._fail_n, self._fail_t = 0, t0
        for n in range(N):
            t = t0 + n * h
            i = n * no
            x = Yv[i + ix]; y = Yv[i + iy]; ph = Yv[i + ip]; v = Yv[i + iv]; w = Yv[i + iw]
            s = x + y + ph + v + w
            if not -LIM < s < LIM:
                return n - 1, t, f"non-finite or diverged plant state at t = {t:.6g} s"
            Tv[n] = t
            tR, tL = ctrl_step(t, x, y, ph, v, w, refs[n])
            tR = float(tR); tL = float(tL)
            if not -LIM < tR + tL < LIM:
                return n, t, f"controller returned non-finite torque at t = {t:.6g} s"
            if lim > 0.0:
                tR = lim if tR > lim else (-lim if tR < -lim else tR)
                tL = lim if tL > lim else (-lim if tL < -lim else tL)
            j = 4 * n
            Uv[j] = tR; Uv[j + 1] = tL
            if diag is not None:
                append(diag())
            self._fail_n, self._fail_t = n, t
            if v3:
                st = set_in(comp, in_vr, 4, u_base + n * u_row, 4)
                if st > 1:
                    self._status("fmi3SetFloat64", st, t)
                st = do_step(comp, t, h, True, f0, f1, f2, f3)
                if st > 1:
                    self._status("fmi3DoStep", st, t)
                if term.value:
                    return n, t, f"FMU requested termination at t = {t:.6g} s"
                st = get_out(comp, out_vr, no, y_base + (n + 1) * y_row, no)
                if st > 1:
                    self._status("fmi3GetFloat64", st, t)
            else:
                st = set_in(comp, in_vr, 4, u_base + n * u_row)
                if st > 1:
                    self._status("fmi2SetReal", st, t)
                st = do_step(comp, t, h, 1)
                if st > 1:
                    self._status("fmi2DoStep", st, t)
                st = get_out(comp, out_vr, no, y_base + (n + 1) * y_row)
                if st > 1:
                    self._status("fmi2GetReal", st, t)
        i = N * no
        t = t0 + N * h
        Tv[N] = t
        if not -LIM < Yv[i + ix] + Yv[i + iy] + Yv[i + ip] + Yv[i + iv] + Yv[i + iw] < LIM:
            return N - 1, t, f"non-finite or diverged plant state at t = {t:.6g} s"
        return N, None, None

    def _loop_sensor(self, controller, refs, T, Y, U, N, h, t0, lim, record_diag, diag_rows,
                     sensor, params):
        """The loop with the sensor model (noise, encoder odometry, one-sample delay).

        Returns (measured array, n_done, fail_time, reason).
        """
        comp = self._fmu.component
        v3 = self.fmi_version == 3
        set_in, do_step, get_out = self._raw["set"], self._raw["step"], self._raw["get"]
        in_vr, out_vr = ctypes.addressof(self._in_vr), ctypes.addressof(self._out_vr)
        f0, f1, f2, f3 = [ctypes.addressof(f) for f in self._step_flags]
        term = self._step_flags[1]
        no = len(self.outputs)
        oi = self._out_index
        ix, iy, ip, iv, iw = oi["x"], oi["y"], oi["phi"], oi["v"], oi["omega"]
        Yv = memoryview(Y).cast("B").cast("d")
        y_base, y_row = Y.ctypes.data, Y.strides[0]
        u_base, u_row = U.ctypes.data, U.strides[0]
        M = np.full((N + 1, 5), np.nan)
        std = np.array([sensor.noise_pos, sensor.noise_pos, sensor.noise_phi, sensor.noise_v,
                        sensor.noise_omega], dtype=float)
        noise = None
        if np.any(std > 0):
            rng = np.random.default_rng(sensor.seed)
            noise = (rng.standard_normal((N + 1, 5)) * std).tolist()
        cpr = int(sensor.encoder_cpr or 0)
        delay = int(sensor.delay_steps or 0)
        if cpr:
            q = 2.0 * math.pi / cpr
            r = float(params.get("r", self.start_value("r") or 0.042))
            b = float(params.get("b", self.start_value("b") or 0.186))
            itR, itL = oi["theta_R"], oi["theta_L"]
        ctrl_step = controller.step
        diag = controller.diagnostics if record_diag else None
        LIM = _DIVERGED
        meas = []                      # per-sample measurement tuples (x, y, phi, v, omega)
        est = None
        self._fail_n, self._fail_t = 0, t0
        for n in range(N + 1):
            t = t0 + n * h
            i = n * no
            x = Yv[i + ix]; y = Yv[i + iy]; ph = Yv[i + ip]; v = Yv[i + iv]; w = Yv[i + iw]
            if not -LIM < x + y + ph + v + w < LIM:
                M[:len(meas)] = meas
                return M, n - 1, t, f"non-finite or diverged plant state at t = {t:.6g} s"
            T[n] = t
            # sensor model on sample n
            if cpr:
                qR = q * math.floor(Yv[i + itR] / q)
                qL = q * math.floor(Yv[i + itL] / q)
                if est is None:
                    est = [x, y, ph]
                    mv, mw = v, w
                else:
                    dR, dL = qR - qR_prev, qL - qL_prev
                    mv = r * (dR + dL) / (2.0 * h)
                    mw = r * (dR - dL) / (2.0 * b * h)
                    a = est[2] + 0.5 * mw * h
                    est[0] += mv * h * math.cos(a)
                    est[1] += mv * h * math.sin(a)
                    est[2] += mw * h
                qR_prev, qL_prev = qR, qL
                mx, my, mp = est
            else:
                mx, my, mp, mv, mw = x, y, ph, v, w
            if noise is not None:
                e = noise[n]
                mx += e[0]; my += e[1]; mp += e[2]; mv += e[3]; mw += e[4]
            meas.append((mx, my, mp, mv, mw))
            if n == N:
                break
            mx, my, mp, mv, mw = meas[n - delay] if n >= delay else meas[0]
            tR, tL = ctrl_step(t, mx, my, mp, mv, mw, refs[n])
            tR = float(tR); tL = float(tL)
            if not -LIM < tR + tL < LIM:
                M[:len(meas)] = meas
                return M, n, t, f"controller returned non-finite torque at t = {t:.6g} s"
            if lim > 0.0:
                tR = min(max(tR, -lim), lim)
                tL = min(max(tL, -lim), lim)
            U[n, 0] = tR; U[n, 1] = tL
            if diag is not None:
                diag_rows.append(diag())
            self._fail_n, self._fail_t = n, t
            try:
                if v3:
                    self._status("fmi3SetFloat64", set_in(comp, in_vr, 4, u_base + n * u_row, 4), t)
                    self._status("fmi3DoStep", do_step(comp, t, h, True, f0, f1, f2, f3), t)
                    if term.value:
                        M[:len(meas)] = meas
                        return M, n, t, f"FMU requested termination at t = {t:.6g} s"
                    self._status("fmi3GetFloat64", get_out(comp, out_vr, no, y_base + (n + 1) * y_row, no), t)
                else:
                    self._status("fmi2SetReal", set_in(comp, in_vr, 4, u_base + n * u_row), t)
                    self._status("fmi2DoStep", do_step(comp, t, h, 1), t)
                    self._status("fmi2GetReal", get_out(comp, out_vr, no, y_base + (n + 1) * y_row), t)
            except FMUError as exc:
                M[:len(meas)] = meas
                return M, n, t, str(exc)
        M[:len(meas)] = meas
        return M, N, None, None


def _sensor_active(sensor):
    return bool(getattr(sensor, "noise_pos", 0) or getattr(sensor, "noise_phi", 0)
                or getattr(sensor, "noise_v", 0) or getattr(sensor, "noise_omega", 0)
                or getattr(sensor, "encoder_cpr", 0) or getattr(sensor, "delay_steps", 0))
