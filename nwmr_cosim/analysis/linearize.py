"""Trim and linearisation of the plant FMU (FMI 2.0 model exchange, through fmpy).

The plant FMU exports its analytic Jacobian through ``fmi2GetDirectionalDerivative``
(knowns: the continuous states and the inputs; unknowns: the state derivatives and the
outputs). This module

* finds operating points (*trim*): steady straight motion (v = v_r, omega = 0) and the
  steady circle (v = v_r, omega = omega_r), i.e. the wheel torques that make v' = omega' = 0
  (and, with an actuator lag, the lag states equal to the torques);
* linearises the FMU at an operating point, column by column with unit seeds of the
  directional derivative, or by central finite differences of fmi2GetDerivatives /
  fmi2GetReal (the check), and returns a ``control.StateSpace`` with named states, inputs and
  outputs;
* extracts the velocity subsystem (v, omega [, tau_R_lag, tau_L_lag]) from torques to (v,
  omega), which is what the PI inner loop sees.

The kinematic states x, y, phi and the encoder angles theta_R, theta_L are not at
equilibrium on a trim (the robot moves); the linearisation is taken at the posture given in
the operating point (phi enters only the x, y rows). The lag states tau_R_lag, tau_L_lag are
frozen (derivative 0, no effect on anything) when the FMU parameter T_act = 0: they are
dropped from the linear model then and kept when T_act > 0.

Examples
--------
>>> from nwmr_cosim.analysis.linearize import PlantME, trim
>>> with PlantME() as plant:                                 # doctest: +SKIP
...     op = trim(plant, "circle", v=0.42, omega=0.70)
...     sys = plant.linearize(op)                            # control.StateSpace
...     sys_fd = plant.linearize(op, method="fd")
>>> op.inputs["tau_R"], sys.A.shape                          # doctest: +SKIP
(0.0116..., (7, 7))
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass, field

import control as ct
import numpy as np

from fmu_build import plant_variables as _variables

from ..core.errors import FMUError, UserError
from ..fmi.description import read_description
from ..fmi.instance import open_fmu
from ..fmi.plant import bundled_fmu
from .settings import TRIM_KINDS

__all__ = ["PlantME", "OperatingPoint", "trim", "velocity_subsystem", "INPUTS", "OUTPUTS"]

INPUTS = tuple(_variables.INPUTS)        # names from the plant's variable table
OUTPUTS = tuple(_variables.OUTPUTS)
LAG_STATES = ("tau_R_lag", "tau_L_lag")


@dataclass
class OperatingPoint:
    """A trim of the plant.

    Attributes
    ----------
    kind : str
        "straight" or "circle".
    states : dict
        State name -> value (SI: m, rad, m/s, rad/s, N.m).
    inputs : dict
        Input name -> value (tau_R, tau_L in N.m, F_d in N, T_d in N.m).
    parameters : dict
        The FMU parameters the trim was computed for (only those changed; SI units).
    residual : float
        max |v'|, |omega'| (and lag derivatives) at the trim (m/s^2, rad/s^2).
    iterations : int
        Newton iterations used.
    """
    kind: str
    states: dict
    inputs: dict
    parameters: dict = field(default_factory=dict)
    residual: float = 0.0
    iterations: int = 0

    def to_json(self):
        return {"kind": self.kind, "states": dict(self.states), "inputs": dict(self.inputs),
                "parameters": dict(self.parameters), "residual": self.residual,
                "iterations": self.iterations}


def _as_parray(a):
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


class PlantME:
    """The plant FMU instantiated for model exchange, for evaluation and linearisation.

    Use as a context manager (or call ``close()``) so the instance is freed and the extracted
    FMU directory removed. ``set_parameters`` re-initialises the instance with new parameters.

    Parameters
    ----------
    fmu : str or pathlib.Path or None
        Path of the FMI 2.0 plant FMU (default: the bundled one, ``fmi.plant.bundled_fmu(fmi_version=2)``).
    parameters : dict or None
        FMU parameter values (SI units), e.g. ``{"dm": 3.6, "dI": 0.01}``.

    Attributes
    ----------
    variables : dict
        {name: fmpy ModelVariable} of the FMU's modelDescription (start values, causality).
    state_names : list of str
        The continuous states in the FMU's order.

    Examples
    --------
    >>> with PlantME(parameters={"dm": 3.6, "dI": 0.01}) as p:      # doctest: +SKIP
    ...     p.derivatives({"v": 0.4}, {"tau_R": 0.0})["v"]
    0.0
    """

    def __init__(self, fmu=None, parameters=None):
        if fmu is None:
            fmu = bundled_fmu(2)
        self.fmu = str(fmu)
        self.md = read_description(self.fmu)
        if self.md.modelExchange is None:
            raise UserError(f"FMU {self.fmu} does not support model exchange")
        if not self.md.modelExchange.providesDirectionalDerivative:
            raise UserError(f"FMU {self.fmu} does not provide directional derivatives")
        self.variables = {v.name: v for v in self.md.modelVariables}
        self.state_names = [d.variable.derivative.name for d in self.md.derivatives]
        self._state_vr = [self.variables[n].valueReference for n in self.state_names]
        self._der_vr = [d.variable.valueReference for d in self.md.derivatives]
        self.nx = len(self.state_names)
        self._inst = open_fmu(self.fmu, "me", "plant_me", model_description=self.md)
        self.parameters = {}
        self.set_parameters(parameters or {})

    # -- life cycle -------------------------------------------------------------------------
    @property
    def _model(self):
        # the fmpy FMU2Model (ME calls: states, derivatives, directional derivatives)
        return self._inst.fmu

    def log_text(self):
        """The FMU's messages since the last ``set_parameters``."""
        return self._inst.log_text()

    def _call(self, what, fn, *args):
        return self._inst.call(what, fn, *args)

    def set_parameters(self, parameters):
        """Reset the instance, set parameters (dict name -> value, SI; each with the setter of
        its type in the modelDescription) and initialise."""
        for name in parameters:
            v = self.variables.get(name)
            if v is None or v.causality != "parameter":
                allowed = ", ".join(x.name for x in self.md.modelVariables if x.causality == "parameter")
                raise UserError(f"unknown plant parameter {name!r}; allowed: {allowed}")
        self._inst.reset()
        self._inst.initialize(0.0, None, parameters)
        self.parameters = dict(parameters)
        self.T_act = self.get("T_act")

    def close(self):
        inst = getattr(self, "_inst", None)
        if inst is not None and inst.alive:
            try:
                inst.terminate()
            except Exception:
                pass
        if inst is not None:
            inst.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        self.close()

    # -- evaluation -------------------------------------------------------------------------
    def vr(self, name):
        """Value reference of a variable, by name."""
        try:
            return self.variables[name].valueReference
        except KeyError:
            raise UserError(f"unknown plant variable {name!r}") from None

    def get(self, name):
        """Current value of a real variable (parameter, output, ...)."""
        return self._call(f"get {name}", self._model.getReal, [self.vr(name)])[0]

    def state_vector(self, states):
        """State vector (FMU order) from a dict; missing states are 0."""
        unknown = set(states) - set(self.state_names)
        if unknown:
            raise UserError(f"unknown plant state {sorted(unknown)[0]!r}; allowed: "
                            + ", ".join(self.state_names))
        return np.array([float(states.get(n, 0.0)) for n in self.state_names])

    def _set(self, x, u):
        x = np.ascontiguousarray(x, dtype=float)
        self._call("fmi2SetContinuousStates", self._model.setContinuousStates, _as_parray(x), self.nx)
        names = list(u)
        self._call("set inputs", self._model.setReal, [self.vr(n) for n in names],
                   [float(u[n]) for n in names])

    def derivatives(self, states, inputs):
        """State derivatives (dict name -> value) at states (dict) and inputs (dict)."""
        x = self.state_vector(states)
        u = {n: float(inputs.get(n, 0.0)) for n in INPUTS}
        dx = self._derivs(x, u)
        return dict(zip(self.state_names, dx))

    def _derivs(self, x, u):
        self._set(x, u)
        dx = np.zeros(self.nx)
        self._call("fmi2GetDerivatives", self._model.getDerivatives, _as_parray(dx), self.nx)
        return dx

    def _outputs(self, x, u, outputs):
        self._set(x, u)
        return np.array(self._call("get outputs", self._model.getReal,
                                   [self.vr(n) for n in outputs]))

    def _dd(self, x, u, unknowns, knowns):
        """Jacobian d unknowns / d knowns (value references) by unit seeds."""
        self._set(x, u)
        J = np.zeros((len(unknowns), len(knowns)))
        for j in range(len(knowns)):
            seed = [0.0] * len(knowns)
            seed[j] = 1.0
            J[:, j] = self._call("fmi2GetDirectionalDerivative",
                                 self._model.getDirectionalDerivative, unknowns, knowns, seed)
        return J

    # -- linearisation ----------------------------------------------------------------------
    def linear_states(self):
        """Names of the states kept in the linear model (lag states only if T_act > 0)."""
        if self.T_act > 0.0:
            return list(self.state_names)
        return [n for n in self.state_names if n not in LAG_STATES]

    def jacobians(self, op, method="directional", inputs=INPUTS, outputs=OUTPUTS, states=None,
                  eps=1e-6):
        """(A, B, C, D) as numpy arrays at operating point op.

        Parameters
        ----------
        op : OperatingPoint or dict
            The operating point (a dict needs "states" and "inputs").
        method : str
            "directional" (fmi2GetDirectionalDerivative, exact) or "fd" (central
            finite differences of fmi2GetDerivatives / fmi2GetReal, step
            eps * max(1, |value|)).
        inputs, outputs : sequence of str
            Input and output names.
        states : sequence of str or None
            State names kept (default ``linear_states()``).
        eps : float
            Relative finite-difference step, dimensionless (only for "fd").

        Returns
        -------
        (numpy.ndarray, numpy.ndarray, numpy.ndarray, numpy.ndarray)
            A (n x n, 1/s), B (n x m), C (p x n), D (p x m) in SI units.
        """
        states = list(states) if states is not None else self.linear_states()
        st, inp = (op.states, op.inputs) if isinstance(op, OperatingPoint) else (op["states"], op["inputs"])
        x0 = self.state_vector(st)
        u0 = {n: float(inp.get(n, 0.0)) for n in INPUTS}
        idx = [self.state_names.index(n) for n in states]
        if method == "directional":
            known = [self._state_vr[i] for i in idx] + [self.vr(n) for n in inputs]
            unknown = [self._der_vr[i] for i in idx] + [self.vr(n) for n in outputs]
            J = self._dd(x0, u0, unknown, known)
            n = len(states)
            return J[:n, :n], J[:n, n:], J[n:, :n], J[n:, n:]
        if method != "fd":
            raise UserError(f"method = {method!r} is out of range; allowed: 'directional', 'fd'")

        def f(x, u):
            return np.concatenate([self._derivs(x, u)[idx], self._outputs(x, u, outputs)])

        n, m = len(states), len(inputs)
        J = np.zeros((n + len(outputs), n + m))
        for j, i in enumerate(idx):
            d = eps * max(1.0, abs(x0[i]))
            xp, xm = x0.copy(), x0.copy()
            xp[i] += d
            xm[i] -= d
            J[:, j] = (f(xp, u0) - f(xm, u0)) / (2 * d)
        for j, name in enumerate(inputs):
            d = eps * max(1.0, abs(u0[name]))
            up, um = dict(u0), dict(u0)
            up[name] += d
            um[name] -= d
            J[:, n + j] = (f(x0, up) - f(x0, um)) / (2 * d)
        f(x0, u0)   # leave the instance at the operating point
        return J[:n, :n], J[:n, n:], J[n:, :n], J[n:, n:]

    def linearize(self, op, method="directional", inputs=INPUTS, outputs=OUTPUTS, states=None,
                  eps=1e-6, name=None):
        """The plant linearised at op as a ``control.StateSpace`` with named signals.

        Parameters
        ----------
        op, method, inputs, outputs, states, eps
            As ``jacobians``.
        name : str or None
            System name (default "plant_<kind>_<method>").

        Returns
        -------
        control.StateSpace
            Continuous time: d(dx)/dt = A dx + B du, dy = C dx + D du,
            states/inputs/outputs named after the FMU variables (SI units).

        Examples
        --------
        >>> sys = plant.linearize(op)                          # doctest: +SKIP
        >>> sys.state_labels[:5]                               # doctest: +SKIP
        ['x', 'y', 'phi', 'v', 'omega']
        """
        states = list(states) if states is not None else self.linear_states()
        A, B, C, D = self.jacobians(op, method, inputs, outputs, states, eps)
        kind = op.kind if isinstance(op, OperatingPoint) else "op"
        return ct.ss(A, B, C, D, states=states, inputs=list(inputs), outputs=list(outputs),
                     name=name or f"plant_{kind}_{method}")


def trim(plant, kind="circle", v=0.42, omega=0.70, phi=0.0, tol=1e-12, max_iter=50):
    """Trim torques for steady motion of the plant.

    Solves v' = 0, omega' = 0 (and tau_lag' = 0 when the FMU has an actuator lag) for the
    wheel torques tau_R, tau_L by Newton's method with the FMU's directional derivatives, at
    constant forward speed v and yaw rate omega (F_d = T_d = 0).

    Parameters
    ----------
    plant : PlantME
        Its parameters (e.g. payload dm/dI) apply.
    kind : str
        "straight" (omega forced to 0) or "circle".
    v : float
        Forward speed, m/s.
    omega : float
        Yaw rate, rad/s (ignored for "straight").
    phi : float
        Heading, rad, at which the posture states are set (x = y = 0).
    tol : float
        Residual tolerance on |v'|, |omega'| (m/s^2, rad/s^2).
    max_iter : int
        Newton iterations before the trim is given up (FMUError).

    Returns
    -------
    OperatingPoint
        With states (x, y, phi, v, omega, theta_R = theta_L = 0 and the lag
        states) and inputs (tau_R, tau_L in N.m, F_d = T_d = 0).

    Examples
    --------
    >>> op = trim(plant, "circle", v=0.42, omega=0.70)        # doctest: +SKIP
    >>> op.inputs["tau_R"] + op.inputs["tau_L"]               # = r m h omega^2 (N.m)
    """
    if kind not in TRIM_KINDS:
        raise UserError(f"trim kind = {kind!r} is out of range; allowed: 'straight', 'circle'")
    for nm, val in (("v", v), ("omega", omega), ("phi", phi)):
        if not math.isfinite(float(val)):
            raise UserError(f"{nm} = {val!r} is out of range; allowed: a finite number")
    if kind == "straight":
        omega = 0.0
    lag = plant.T_act > 0.0
    states = {n: 0.0 for n in plant.state_names}
    states.update(phi=float(phi), v=float(v), omega=float(omega))
    tau = np.zeros(2)
    res_vr = [plant._der_vr[plant.state_names.index(n)] for n in ("v", "omega")]
    known = [plant.vr("tau_R"), plant.vr("tau_L")]
    lag_vr = [plant._state_vr[plant.state_names.index(n)] for n in LAG_STATES]
    it = 0
    res = math.inf
    for it in range(1, max_iter + 1):
        if lag:
            states["tau_R_lag"], states["tau_L_lag"] = tau
        u = {"tau_R": tau[0], "tau_L": tau[1], "F_d": 0.0, "T_d": 0.0}
        d = plant.derivatives(states, u)
        r = np.array([d["v"], d["omega"]])
        res = float(np.max(np.abs(r)))
        if res <= tol:
            break
        x = plant.state_vector(states)
        J = plant._dd(x, u, res_vr, known)
        if lag:   # the lag states follow the torques at equilibrium
            J = J + plant._dd(x, u, res_vr, lag_vr)
        try:
            tau = tau - np.linalg.solve(J, r)
        except np.linalg.LinAlgError:
            raise FMUError("trim failed: singular Jacobian d(v', omega')/d(tau)") from None
    else:
        raise FMUError(f"trim did not converge: residual {res:.3g} after {max_iter} iterations")
    if lag:
        states["tau_R_lag"], states["tau_L_lag"] = tau
    return OperatingPoint(kind, dict(states),
                          {"tau_R": float(tau[0]), "tau_L": float(tau[1]), "F_d": 0.0, "T_d": 0.0},
                          dict(plant.parameters), res, it)


def velocity_subsystem(sys, inputs=("tau_R", "tau_L"), outputs=("v", "omega")):
    """The (v, omega) dynamics of a plant linearisation: torques -> velocities.

    The velocity (and lag) states do not depend on the posture or encoder states (checked:
    the corresponding block of A must be zero), so they form a subsystem of their own.

    Parameters
    ----------
    sys : control.StateSpace
        The linearisation of ``PlantME.linearize`` (named states).
    inputs : sequence of str
        Input names kept.
    outputs : sequence of str
        Output names kept (states v, omega and their outputs).

    Returns
    -------
    control.StateSpace
        States v, omega (+ tau_R_lag, tau_L_lag if present); SI units.
    """
    names = list(sys.state_labels)
    keep = [n for n in names if n in ("v", "omega") + LAG_STATES]
    drop = [n for n in names if n not in keep]
    ik = [names.index(n) for n in keep]
    idr = [names.index(n) for n in drop]
    A = np.asarray(sys.A)
    if idr and np.max(np.abs(A[np.ix_(ik, idr)])) > 0.0:
        raise ValueError("velocity states depend on posture states; not a subsystem")
    iu = [list(sys.input_labels).index(n) for n in inputs]
    iy = [list(sys.output_labels).index(n) for n in outputs]
    C = np.asarray(sys.C)[np.ix_(iy, idr)] if idr else np.zeros((len(iy), 0))
    if idr and np.max(np.abs(C)) > 0.0:
        raise ValueError("velocity outputs depend on posture states")
    return ct.ss(A[np.ix_(ik, ik)], np.asarray(sys.B)[np.ix_(ik, iu)],
                 np.asarray(sys.C)[np.ix_(iy, ik)], np.asarray(sys.D)[np.ix_(iy, iu)],
                 states=keep, inputs=list(inputs), outputs=list(outputs),
                 name=f"{sys.name}_velocity")
