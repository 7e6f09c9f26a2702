"""Nonlinear checks of the linear analysis: co-simulations of the plant FMU on the closed-loop
engine (``loop.LoopEngine``) against the linear predictions."""

from __future__ import annotations

import copy

import control as ct
import numpy as np

from ..controllers.ckc import CKC
from ..controllers.pi import PIVelocityLoop
from ..core.errors import FMUError, UserError
from ..fmi.plant import bundled_fmu
from ..laws.metrics import tracking_errors
from ..laws.trajectories import Circle
from ..sim.engine import plant_loop, uniform_clock
from .cascade_model import cascade, cascade_metrics
from .linear import input_map, pi_loop, plant_models, poles_json
from .settings import CIRCLE


# --------------------------------------------------------------------------------------------
# nonlinear co-simulation (on the closed-loop engine, loop.LoopEngine)
# --------------------------------------------------------------------------------------------
class _VelocityCommand:
    """Adapter: a PIVelocityLoop driven by a fixed velocity command (for the step check)."""

    def __init__(self, pi, v_d, w_d):
        self.pi, self.v_d, self.w_d = pi, v_d, w_d

    def step(self, t, x, y, phi, v, omega, ref):
        return self.pi.step(self.v_d, self.w_d, v, omega)


def cosimulate(controller, trajectory, duration, initial=None, parameters=None, fmu=None,
               step=0.01):
    """Plain fixed-step co-simulation of the plant FMU (FMI 2 CS via fmpy) with a controller.

    At t_n = n h: read outputs, ``tau = controller.step(t_n, x, y, phi, v, omega, ref(t_n))``,
    set tau_R, tau_L (held over the step), ``doStep(t_n, h)``.

    Parameters
    ----------
    controller : object
        With ``step(t, x, y, phi, v, omega, ref) -> (tau_R, tau_L)`` (N.m).
    trajectory : object or None
        With ``sample(t)`` (RefSample), or None (ref passed as None).
    duration : float
        Run length, s.
    initial : dict or None
        FMU start parameters (x0, y0, phi0, v0, omega0; m, m, rad, m/s, rad/s).
    parameters : dict or None
        Other FMU parameters (SI units).
    fmu : str or pathlib.Path or None
        Plant FMU (default: the bundled FMI 2 one).
    step : float
        h, s.

    Returns
    -------
    dict
        numpy arrays t (s), x, y (m), phi (rad), v (m/s), omega (rad/s), tau_R, tau_L (N.m)
        at the communication points, n = 0 .. N.
    """
    if fmu is None:
        fmu = bundled_fmu(2)
    names = ("x", "y", "phi", "v", "omega")
    loop = plant_loop(str(fmu), names, "plant_cs")
    try:
        params = dict(initial or {})
        params.update(parameters or {})
        for k in params:
            if k not in loop.instance.vars:
                raise UserError(f"unknown plant parameter {k!r}")
        N = int(round(duration / step))
        T = np.empty(N + 1)
        Y = np.full((N + 1, 5), np.nan)
        U = np.zeros((N + 1, 4))
        try:
            loop.instance.initialize(0.0, None, params)
            loop.read_outputs(Y, 0, 0.0)
        except FMUError as exc:
            raise FMUError(f"co-simulation failed: {exc}") from None
        times, steps = uniform_clock(N, step)
        refs = [trajectory.sample(t) if trajectory is not None else None for t in times]
        out = loop.run(controller, refs, T, Y, U, times, steps)
        if out.reason is not None:
            raise FMUError(f"co-simulation failed: {out.reason}")
        # the torque at t_N too (the controller's answer to the last sample; not applied)
        U[N, :2] = controller.step(times[N], *map(float, Y[N]), refs[N])
        loop.instance.terminate()
    finally:
        loop.instance.close()
    res = {n: Y[:, i] for i, n in enumerate(names)}
    res.update(t=np.arange(N + 1) * step, tau_R=U[:, 0].copy(), tau_L=U[:, 1].copy())
    return res


def _trim_integrators(pi, op):
    """Preset the PI integrators so that u = Bu^-1 tau_trim at zero error (bumpless start)."""
    Bu = input_map(pi)
    u = np.linalg.solve(Bu, [op.inputs["tau_R"], op.inputs["tau_L"]])
    pi.reset()
    pi.int_v = float(u[0]) / pi.kI if pi.kI else 0.0
    pi.int_w = float(u[1]) / pi.kI if pi.kI else 0.0
    return u


def nonlinear_velocity_step(dv=0.01, domega=0.0, duration=1.0, parameters=None, pi=None,
                            kind="circle", fmu=None):
    """Small velocity-command step through the PI loop: FMU co-simulation vs linear model.

    The FMU starts on the trim (v0, omega0 of the circle or straight motion) with the PI
    integrators preset to the trim torques; at t = 0 the command steps to (v_r + dv,
    omega_r + domega). The linear prediction is the step response of the sampled closed loop
    T (``pi_loop(..., sampled=True)``) at the same sample times.

    Parameters
    ----------
    dv : float
        Step of the speed command, m/s.
    domega : float
        Step of the yaw-rate command, rad/s.
    duration : float
        Run length, s.
    parameters : dict or None
        FMU parameters (SI units).
    pi : PIVelocityLoop or None
        The PI (a copy is used; default: the paper's).
    kind : str
        Trim: "circle" or "straight".
    fmu : str or pathlib.Path or None
        Plant FMU (default: bundled).

    Returns
    -------
    dict
        t (s), v_nl, omega_nl, v_lin, omega_lin (deviations from trim, arrays, m/s and
        rad/s) and ``max_error`` (max |nonlinear - linear| over both channels, m/s or rad/s),
        ``rel_error`` (max_error / step size), ``step``, ``kind``.
    """
    pi = copy.deepcopy(pi) if pi is not None else PIVelocityLoop()
    pl = plant_models(parameters, kind, fmu=fmu, fd_check=False)
    op = pl["op"]
    v0, w0 = op.states["v"], op.states["omega"]
    _trim_integrators(pi, op)
    ctrl = _VelocityCommand(pi, v0 + dv, w0 + domega)
    res = cosimulate(ctrl, None, duration, initial={"v0": v0, "omega0": w0},
                     parameters=parameters, fmu=fmu, step=pi.period)
    loop = pi_loop(pl["velocity"], pi, sampled=True)
    t = res["t"]
    resp = ct.forced_response(loop.T, t, np.vstack([np.full_like(t, dv), np.full_like(t, domega)]))
    y = np.asarray(resp.outputs)
    out = {"t": t, "v_nl": res["v"] - v0, "omega_nl": res["omega"] - w0,
           "v_lin": y[0], "omega_lin": y[1], "step": [dv, domega], "kind": kind}
    err = max(np.max(np.abs(out["v_nl"] - out["v_lin"])), np.max(np.abs(out["omega_nl"] - out["omega_lin"])))
    out["max_error"] = float(err)
    out["rel_error"] = float(err / max(abs(dv), abs(domega)))
    return out


def fit_decay_rate(t, signals, t0, t1, order=3, stride=10):
    """Decay rate (1/s) of the slowest mode in sampled free-response data (Prony's method).

    The free response of an LTI system is a sum of modes, so every component satisfies the
    same linear recurrence y[k + n s] = a_1 y[k + (n-1) s] + ... + a_n y[k] (stride s samples);
    the a_i are fitted by least squares over all components in the window [t0, t1], the roots
    z_i of z^n - a_1 z^(n-1) - ... - a_n are the modes' multipliers over s samples, and the
    slowest one gives sigma = -ln|z| / (s dt). The fit uses the data only (no model). A
    log-linear fit of the norm over the window is returned too: its slope is biased by the
    ripple a complex pair puts on the norm, the Prony estimate is not.

    Parameters
    ----------
    t : array_like
        Uniformly spaced times, s.
    signals : array_like
        (n_components, len(t)) or 1-D.
    t0, t1 : float
        The window, s.
    order : int
        Recurrence order (modes fitted).
    stride : int
        Samples per lag.

    Returns
    -------
    dict
        sigma (1/s, slowest mode), omega (rad/s, its frequency, 0 if real),
        sigma_loglinear (1/s, slope of log ||signals|| over the window), roots (s-plane,
        [re, im] in 1/s and rad/s).
    """
    t = np.asarray(t, float)
    Y = np.atleast_2d(np.asarray(signals, float))
    w = np.nonzero((t >= t0) & (t <= t1))[0]
    dt = t[1] - t[0]
    Yw = Y[:, w]
    rows, rhs = [], []
    for y in Yw:
        for k in range(len(y) - order * stride):
            rows.append([y[k + (order - 1 - i) * stride] for i in range(order)])
            rhs.append(y[k + order * stride])
    a, *_ = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)
    z = np.roots(np.concatenate([[1.0], -a]))
    s = np.log(z.astype(complex)) / (stride * dt)
    k = int(np.argmax(s.real))
    nrm = np.linalg.norm(Yw, axis=0)
    sl = np.polyfit(t[w], np.log(nrm), 1)[0]
    return {"sigma": float(-s[k].real), "omega": float(abs(s[k].imag)),
            "sigma_loglinear": float(-sl), "roots": poles_json(s)}


def nonlinear_circle_decay(controller=None, offset=1e-3, duration=20.0, window=None,
                           parameters=None, fmu=None, sampled=True):
    """CKC (or RSMKC) on the paper's circle from a small offset: co-simulated decay rate of
    the tracking error vs the slowest eigenvalue of the linearised cascade.

    The robot starts at the reference posture shifted by (-offset, -offset) m (global frame;
    at phi_r(0) = 0 that is p_e = (offset, offset, 0)), at the trim speed, with the PI
    integrators preset to the trim torques. The decay rate is fitted on ||p_e|| (x_e, y_e in
    m, phi_e in rad) over ``window`` (default: from 5 time constants of the second-slowest
    mode to 90 % of the run) by ``fit_decay_rate`` (Prony fit of x_e, y_e, phi_e; the
    log-linear slope of ||p_e|| is reported beside it).

    Parameters
    ----------
    controller : CKC or RSMKC or None
        The law (a copy is used; default ``CKC()``).
    offset : float
        Initial offset, m.
    duration : float
        Run length, s.
    window : (float, float) or None
        Fit window, s (default above).
    parameters : dict or None
        FMU parameters (SI units).
    fmu : str or pathlib.Path or None
        Plant FMU (default: bundled).
    sampled : bool
        Predict from the sampled (ZOH) cascade, else from the continuous one.

    Returns
    -------
    dict
        predicted (decay rate of the slowest cascade eigenvalue, 1/s) and
        predicted_omega (its frequency, rad/s), measured / measured_omega (Prony fit of the
        co-simulated p_e), measured_loglinear, rel_error (of the decay rate), window, t,
        e_norm (arrays), eigenvalues.
    """
    ctrl = copy.deepcopy(controller) if controller is not None else CKC()
    traj = Circle(**CIRCLE)
    pl = plant_models(parameters, "circle", fmu=fmu, fd_check=False)
    cas = cascade(ctrl, pl["velocity"], sampled=sampled)
    cm = cascade_metrics(cas)
    pred = cm["decay_rate"]
    ctrl.reset()
    _trim_integrators(ctrl.pi, pl["op"])
    r0 = traj.sample(0.0)
    res = cosimulate(ctrl, traj, duration,
                     initial={"x0": r0.x - offset, "y0": r0.y - offset, "phi0": r0.phi,
                              "v0": r0.v, "omega0": r0.omega},
                     parameters=parameters, fmu=fmu, step=ctrl.period)
    t = res["t"]
    refs = [traj.sample(tk) for tk in t]
    pe = np.array(tracking_errors(res["x"], res["y"], res["phi"], [r.x for r in refs],
                                  [r.y for r in refs], [r.phi for r in refs]))      # (14)
    e = np.sqrt((pe * pe).sum(axis=0))
    if window is None:
        rates = sorted({round(-z[0], 9) for z in cm["eigenvalues"]})
        second = next((r for r in rates if r > pred * 1.5), 10 * pred)
        t0 = 5.0 / second
        t1 = 0.9 * duration
        window = (t0, t1)
    fit = fit_decay_rate(t, pe, *window)
    meas = fit["sigma"]
    return {"predicted": pred, "predicted_omega": cm["slowest"][1], "measured": meas,
            "measured_omega": fit["omega"], "measured_loglinear": fit["sigma_loglinear"],
            "rel_error": abs(meas - pred) / pred, "window": list(window), "t": t, "e_norm": e,
            "eigenvalues": cm["eigenvalues"], "offset": offset, "controller": ctrl.name}


# --------------------------------------------------------------------------------------------
