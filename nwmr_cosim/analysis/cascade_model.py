"""The linearised CKC / RSMKC cascade: error kinematics (18) at p_e = 0 on the circle, the
outer law, the PI inner loop on the FMU's velocity linearisation; its decay rate."""

from __future__ import annotations

import math
from dataclasses import dataclass

import control as ct
import numpy as np

from ..controllers.ckc import CKC
from ..core.errors import UserError
from .linear import (
    finite,
    input_map,
    pi_controller,
    plant_models,
    poles_json,
)
from .settings import CIRCLE, SETTLING_BAND


# --------------------------------------------------------------------------------------------
# cascade
# --------------------------------------------------------------------------------------------
def outer_gain(controller, v_r, omega_r):
    """Jacobian K_o = d z_d / d p_e (2x3) of a kinematic outer law at p_e = 0 on a circle.

    Parameters
    ----------
    controller : CKC or RSMKC
        Its gains are used; RSMKC is linearised with its boundary layer
        sat(s/varrho) ~ s/varrho, whatever its ``switching`` setting.
    v_r : float
        The reference speed, m/s.
    omega_r : float
        The reference yaw rate, rad/s.

    Returns
    -------
    numpy.ndarray
        [[d v_d/d x_e, d v_d/d y_e, d v_d/d phi_e], [d omega_d/...]] (1/s, m/s, ...).

    Notes
    -----
    CKC (57): v_d = k_e1 x_e + v_r cos phi_e, omega_d = omega_r + v_r (k_e2 y_e + k_e3 sin phi_e).
    RSMKC (58) at p_e = 0 (B_r = [[0, -k_r1], [-1, 0]], A_r F_r + D_r = [k_r1 omega_r, v_r]):
        d v_d     = (k_r3/varrho_2) x_e + omega_r y_e
        d omega_d = -(omega_r v_r / k_r1) x_e + (v_r/k_r1)(1 + k_r2/varrho_1) y_e
                    + (v_r^2/k_r1 + k_r2/varrho_1) phi_e
    """
    name = getattr(controller, "name", "")
    if name == "CKC":
        c = controller
        return np.array([[c.ke1, 0.0, 0.0], [0.0, v_r * c.ke2, v_r * c.ke3]])
    if name == "RSMKC":
        c = controller
        k1, k2, k3 = c.kr1, c.kr2 / c.varrho[0], c.kr3 / c.varrho[1]
        return np.array([[k3, omega_r, 0.0],
                         [-omega_r * v_r / k1, v_r / k1 * (1.0 + k2), v_r * v_r / k1 + k2]])
    raise UserError(f"controller {name!r} has no linear outer loop here; allowed: CKC, RSMKC")


def error_kinematics(v_r, omega_r):
    """(A_e, B_e) of the error model (18) linearised at p_e = 0, z = z_r.

    p_e' = A_e p_e + B_e dz with A_e = [[0, omega_r, 0], [-omega_r, 0, v_r], [0, 0, 0]],
    B_e = [[-1, 0], [0, 0], [0, -1]] (v_r in m/s, omega_r in rad/s).
    """
    return (np.array([[0.0, omega_r, 0.0], [-omega_r, 0.0, v_r], [0.0, 0.0, 0.0]]),
            np.array([[-1.0, 0.0], [0.0, 0.0], [0.0, -1.0]]))


@dataclass
class Cascade:
    """Linearised cascade (outer law + PI inner loop + plant) along the circle.

    Attributes
    ----------
    closed_loop : control.StateSpace
        Input w (2: added to z_d, m/s and rad/s), outputs p_e (x_e, y_e, phi_e; m, m, rad)
        and (v, omega; m/s, rad/s); states p_e, plant velocity states, PI states.
    plant : control.StateSpace
        The augmented open-loop plant u -> (p_e, dz) (continuous or ZOH-sampled).
    K_outer : numpy.ndarray
        The outer-law Jacobian (2x3; units as ``outer_gain``).
    sampled : bool
        Discrete or not.
    dt : float
        Sampling time, s (0 for continuous).
    controller : str
        Name of the outer law ("CKC" or "RSMKC").
    """
    closed_loop: object
    plant: object
    K_outer: np.ndarray
    sampled: bool
    dt: float
    controller: str


def cascade(controller=None, plant_velocity=None, v_r=None, omega_r=None, sampled=False,
            computation_delay=False, parameters=None, fmu=None):
    """The CKC / RSMKC cascade linearised on the circle, with the PI inner loop closed.

    Parameters
    ----------
    controller : CKC or RSMKC or None
        ``CKC()`` (default) or ``RSMKC()`` (its PI is used for the inner loop).
    plant_velocity : control.StateSpace or None
        Velocity linearisation tau (N.m) -> (v, omega) (m/s, rad/s) at the circle (default:
        trimmed on the FMU with ``parameters``).
    v_r, omega_r : float or None
        Reference speed (m/s) and yaw rate (rad/s) (default: the paper's circle).
    sampled : bool
        ZOH-sample the plant and use the discrete PI (the co-simulation); else
        continuous.
    computation_delay : bool
        One sample of delay at the PI output.
    parameters : dict or None
        FMU parameters (SI units) of the trim when ``plant_velocity`` is None.
    fmu : str or pathlib.Path or None
        Plant FMU of that trim (default: bundled).

    Returns
    -------
    Cascade

    Examples
    --------
    >>> cas = cascade(CKC(), sampled=True)                    # doctest: +SKIP
    >>> cascade_metrics(cas)["decay_rate"]                    # 1/s
    """
    if controller is None:
        controller = CKC()
    v_r = CIRCLE["radius"] * CIRCLE["omega"] if v_r is None else v_r
    omega_r = CIRCLE["omega"] if omega_r is None else omega_r
    if plant_velocity is None:
        plant_velocity = plant_models(parameters, "circle", v_r, omega_r, fmu=fmu,
                                      fd_check=False)["velocity"]
    pi = controller.pi
    Ko = outer_gain(controller, v_r, omega_r)
    Ae, Be = error_kinematics(v_r, omega_r)
    Bu = input_map(pi)
    Ap, Bp, Cp = (np.asarray(plant_velocity.A), np.asarray(plant_velocity.B), np.asarray(plant_velocity.C))
    n = Ap.shape[0]
    # augmented plant: states [p_e; plant states], input u, outputs [p_e; dz]
    A = np.block([[Ae, Be @ Cp], [np.zeros((n, 3)), Ap]])
    B = np.vstack([np.zeros((3, 2)), Bp @ Bu])
    C = np.block([[np.eye(3), np.zeros((3, n))], [np.zeros((2, 3)), Cp]])
    states = ["x_e", "y_e", "phi_e"] + list(plant_velocity.state_labels)
    Gc = ct.ss(A, B, C, np.zeros((5, 2)), states=states, inputs=["u_v", "u_omega"],
               outputs=["x_e", "y_e", "phi_e", "v", "omega"], name="cascade_plant")
    T = pi.period
    G = ct.c2d(Gc, T, "zoh") if sampled else Gc
    dt = T if sampled else 0
    Csiso = ct.ss(pi_controller(pi, sampled, computation_delay))
    Kpi = ct.append(Csiso, Csiso)
    # u = K_pi e,  e = w + K_o p_e - dz = w + M y  (positive feedback through M = [K_o, -I])
    M = ct.ss(np.zeros((0, 0)), np.zeros((0, 5)), np.zeros((2, 0)), np.hstack([Ko, -np.eye(2)]), dt)
    loop = ct.feedback(ct.series(Kpi, G), M, sign=+1)
    loop = ct.ss(loop.A, loop.B, loop.C, loop.D, dt, inputs=["w_v", "w_omega"],
                 outputs=["x_e", "y_e", "phi_e", "v", "omega"], name=f"cascade_{controller.name}")
    return Cascade(loop, G, Ko, bool(sampled), dt, controller.name)


def cascade_metrics(cas, band=SETTLING_BAND, horizon=60.0):
    """Eigenvalues, decay rate and settling time of the linearised cascade.

    Parameters
    ----------
    cas : Cascade
    band : float
        Settling band as a fraction of the initial error norm (dimensionless).
    horizon : float
        Simulated time, s, for the settling time from the linear initial response.

    Returns
    -------
    dict
        ``eigenvalues`` ([re, im], continuous-equivalent s = log(z)/T when sampled; also
        ``eigenvalues_z``), ``stable``, ``decay_rate`` (1/s: -max Re s, the slowest mode),
        ``slowest`` ([re, im]), ``time_constant`` (s), ``settling_time_rule`` (s: ln(1/band) /
        decay rate, the slowest mode alone), ``settling_time_linear`` (s: last time the
        tracking-error norm ||p_e|| of the linear response from p_e(0) = (1, 1, 0) mm (as the
        co-simulation check) is above band * ||p_e(0)||), ``band``.
    """
    sys = cas.closed_loop
    p = ct.poles(sys)
    s = np.log(p.astype(complex)) / cas.dt if cas.sampled else p.astype(complex)
    k = int(np.argmax(s.real))
    rate = float(-s[k].real)
    stable = bool(np.all(s.real < 0))
    out = {"stable": stable, "eigenvalues": poles_json(s), "decay_rate": rate,
           "slowest": [float(s[k].real), float(abs(s[k].imag))],
           "time_constant": finite(1.0 / rate) if rate > 0 else None,
           "settling_time_rule": finite(math.log(1.0 / band) / rate) if rate > 0 else None,
           "band": band}
    if cas.sampled:
        out["eigenvalues_z"] = poles_json(p)
    if stable:
        # initial state: p_e = (1, 1, 0) mm in the robot frame (at phi = 0 the global offset
        # (-1, -1) mm of the check equals p_e = (1, 1)), everything else at trim
        x0 = np.zeros(sys.nstates)
        pe_idx = _pe_state_indices(sys)
        x0[pe_idx] = [1e-3, 1e-3, 0.0]
        dt = cas.dt if cas.sampled else 0.005
        t = np.arange(0.0, horizon + dt / 2, dt)
        resp = ct.initial_response(sys, t, x0)
        y = np.asarray(resp.outputs)[:3]
        nrm = np.linalg.norm(y, axis=0)
        above = np.nonzero(nrm > band * nrm[0])[0]
        out["settling_time_linear"] = float(t[above[-1] + 1]) if len(above) and above[-1] + 1 < len(t) else None
    else:
        out["settling_time_linear"] = None
    return out


def _pe_state_indices(sys):
    """Indices of the p_e states in a cascade closed loop (found through C: outputs 0..2)."""
    C = np.asarray(sys.C)[:3]
    idx = []
    for i in range(3):
        j = int(np.argmax(np.abs(C[i])))
        if abs(C[i, j] - 1.0) > 1e-12 or np.count_nonzero(C[i]) != 1:
            raise RuntimeError("p_e is not a state of the cascade")
        idx.append(j)
    return idx
