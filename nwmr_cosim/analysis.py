"""Linearised analysis of the PI inner loops (59) and of the CKC / RSMKC cascades, with
python-control.

What is modelled (docs/analysis.md has the engineer's account):

* **Plant.** The plant FMU linearised at a trim (``linearize.py``): steady straight motion or
  the paper's steady circle, A, B, C, D from the FMU's directional derivatives. The (v, omega)
  subsystem is what the inner loop sees; at the circle it is coupled through the h-terms and
  locally unstable (I omega' = ... + m h v omega).
* **Controller interpretation of u.** ``PIVelocityLoop`` maps its output u to wheel torques by
  a static matrix (u = commanded acceleration, tau = B^-1 M0 u, by default; ``output="force"``:
  tau = B^-1 u). The matrix is obtained by probing the controller object itself, so the loop
  model follows the code. The loop plant is G(s) = P_tau->z(s) Bu.
* **PI.** Continuous C(s) = k_P + k_I / s per channel; sampled: the controller's own
  discrete rule ``PIVelocityLoop.discrete_tf()``, C(z) = ((k_P + k_I T) z - k_P) / (z - 1), with
  the plant sampled by ``control.c2d(G, T, "zoh")`` (the co-simulation holds the torques over
  a step). Optional: one-sample computation delay (z^-1 in the sampled loop, a Pade
  approximant of e^{-sT} in the continuous one) and the FMU's actuator lag (FMU parameter
  T_act > 0, whose lag states then come with the linearisation).
* **Loops.** MIMO L = G K (broken at the plant output), S = (I + L)^-1, T = L (I + L)^-1
  (``control.feedback``); per channel the loop-at-a-time transfer: channel i broken at its
  controller output with the other channel closed.
* **Cascade.** Error kinematics (18) linearised at p_e = 0 on the circle (v_r, omega_r
  constant: an LTI system), the outer law (CKC (56)-(57); RSMKC (58) with sgn replaced by its
  boundary layer (55), i.e. sat(s/varrho) ~ s/varrho) and the PI inner loop on the FMU's
  velocity linearisation, closed continuous and sampled.

Margins are those of ``control.stability_margins`` (frequencies below ``EPSW`` = 0.01 rad/s are
ignored: the double integrator gives a spurious phase crossing at DC in the sampled loop).
Gain margins above 1 are reported as ``gm`` (gain increase tolerated), below 1 as
``gm_lower`` (gain decrease tolerated, present when the open loop is unstable); the delay
margin is min over gain crossovers of PM / w_gc. Stability is decided from the closed-loop
poles, not from the margins. Sampled-loop bandwidth: ``control.bandwidth`` evaluates
discrete systems at s = j w instead of z = e^{j w T} in python-control 0.10.2 (it fails or is
wrong), so for discrete systems the -3 dB frequency is found on ``frequency_response`` here.

Example:
    >>> from nwmr_cosim import analysis as an
    >>> pl = an.plant_models()                                   # doctest: +SKIP
    >>> loop = an.inner_loop(pl["velocity"], sampled=True)       # doctest: +SKIP
    >>> an.loop_metrics(loop)["channels"]["v"]["pm_deg"]         # doctest: +SKIP
    67.0...
"""

from __future__ import annotations

import copy
import math
import os
from dataclasses import dataclass, field

import numpy as np

from .errors import FMUError, UserError
from .linearize import PlantME, trim, velocity_subsystem

__all__ = ["CASES", "EPSW", "plant_models", "input_map", "pi_controller", "inner_loop", "InnerLoop",
           "loop_metrics", "margins", "bandwidth", "stability_sweep", "outer_gain", "cascade",
           "Cascade", "cascade_metrics", "cosimulate", "nonlinear_velocity_step",
           "nonlinear_circle_decay", "fit_decay_rate", "analyze", "cli_analyze"]

CASES = {"nominal": {}, "payload": {"dm": 3.6, "dI": 0.01}}
EPSW = 1e-2            # rad/s: crossings below this are treated as static (DC)
GM_LOWER_FLOOR = 1e-3  # lower gain margins below -60 dB are DC artefacts of the double integrator
CIRCLE = dict(radius=0.60, omega=0.70)   # the paper's circle, Sect. 4.3
SETTLING_BAND = 0.02   # step_info / cascade settling band (fraction)


def _ct():
    import control as ct
    return ct


def _pi_default(pi):
    from .controllers.pi import PIVelocityLoop
    return pi if pi is not None else PIVelocityLoop()


# --------------------------------------------------------------------------------------------
# plant
# --------------------------------------------------------------------------------------------
def plant_models(parameters=None, kind="circle", v=None, omega=None, fmu=None, plant=None,
                 fd_check=True):
    """Trim and linearise the plant FMU.

    Args:
        parameters: FMU parameters (dict, SI), e.g. ``CASES["payload"]`` or ``{"T_act": 0.02}``.
        kind: "circle" (default: the paper's circle, v = 0.42 m/s, omega = 0.70 rad/s) or
            "straight" (v = 0.42 m/s, omega = 0).
        v, omega: override the trim speed (m/s) and yaw rate (rad/s).
        fmu: path of the plant FMU (default: bundled); plant: an open ``PlantME`` to reuse
            (its parameters are set to ``parameters``).
        fd_check: also linearise by central finite differences and report the difference.

    Returns:
        dict: ``op`` (OperatingPoint), ``full`` (control.StateSpace, all states, inputs
        tau_R, tau_L, F_d, T_d, all outputs), ``fd`` (the same by finite differences, or None),
        ``fd_error`` (max abs difference of A, B, C, D), ``velocity`` (StateSpace tau -> (v,
        omega)).

    Example:
        >>> pl = plant_models(CASES["payload"])                   # doctest: +SKIP
        >>> pl["velocity"].A                                      # 1/s
    """
    v = CIRCLE["radius"] * CIRCLE["omega"] if v is None else v
    omega = CIRCLE["omega"] if omega is None else omega
    own = plant is None
    p = PlantME(fmu, parameters or {}) if own else plant
    try:
        if not own:
            p.set_parameters(parameters or {})
        op = trim(p, kind, v=v, omega=omega)
        full = p.linearize(op)
        fd = fd_err = None
        if fd_check:
            fd = p.linearize(op, method="fd")
            fd_err = {M: float(np.max(np.abs(np.asarray(getattr(full, M)) - np.asarray(getattr(fd, M)))))
                      for M in "ABCD"}
        return {"op": op, "full": full, "fd": fd, "fd_error": fd_err,
                "velocity": velocity_subsystem(full)}
    finally:
        if own:
            p.close()


def input_map(pi=None):
    """Bu (2x2): wheel torques (N.m) per unit controller output u, probed from the PI object.

    Args:
        pi: ``PIVelocityLoop`` (default: the paper's, output="acceleration").

    Returns:
        numpy array, column j = (tau_R, tau_L) for u = e_j (N.m per m/s^2 and per rad/s^2 for
        "acceleration"; per N and per N.m for "force").
    """
    from .controllers.pi import PIVelocityLoop
    pi = _pi_default(pi)
    probe = PIVelocityLoop(kP=1.0, kI=0.0, period=pi.period, m0=pi.m0, I0=pi.I0, r=pi.r, b=pi.b,
                           output=pi.output)
    cols = []
    for e in ((1.0, 0.0), (0.0, 1.0)):
        probe.reset()
        cols.append(probe.step(e[0], e[1], 0.0, 0.0))
    return np.array(cols, dtype=float).T


def pi_controller(pi=None, sampled=False, computation_delay=False, pade_order=3):
    """One channel of the PI (59) as a transfer function e -> u.

    Args:
        pi: ``PIVelocityLoop`` (gains kP, kI, period T).
        sampled: False: C(s) = kP + kI/s; True: the controller's discrete rule
            ``pi.discrete_tf()`` with sampling time T.
        computation_delay: append one sample of delay (z^-1, or a Pade approximant of
            e^{-sT} of order ``pade_order`` in continuous time).

    Returns:
        control.TransferFunction.
    """
    ct = _ct()
    pi = _pi_default(pi)
    T = pi.period
    if sampled:
        num, den = pi.discrete_tf()
        C = ct.tf(num, den, T)
        if computation_delay:
            C = C * ct.tf([1.0], [1.0, 0.0], T)
    else:
        C = ct.tf([pi.kP, pi.kI], [1.0, 0.0])
        if computation_delay:
            C = C * ct.tf(*ct.pade(T, pade_order))
    return C


@dataclass
class InnerLoop:
    """The PI inner loop as python-control objects.

    Attributes:
        G: loop plant u -> (v, omega) (StateSpace; discrete if sampled).
        K: diagonal PI controller e -> u (StateSpace).
        L: MIMO loop G K at the plant output.
        S, T: output sensitivity and complementary sensitivity (T: (v_d, omega_d) -> (v, omega)).
        channels: dict "v"/"omega" -> SISO loop-at-a-time transfer (other channel closed).
        sampled, dt: whether discrete, and the sampling time (s; 0 for continuous).
        description: dict describing the case (computation delay, lag, pi output).
    """
    G: object
    K: object
    L: object
    S: object
    T: object
    channels: dict
    sampled: bool
    dt: float
    description: dict = field(default_factory=dict)


def inner_loop(plant_velocity, pi=None, sampled=False, computation_delay=False, pade_order=3):
    """Build the PI inner loop on a linearised velocity plant.

    Args:
        plant_velocity: continuous StateSpace tau (tau_R, tau_L) -> (v, omega), from
            ``plant_models(...)["velocity"]`` (includes the lag states if T_act > 0).
        pi: ``PIVelocityLoop`` (default: paper gains kP = 30, kI = 250, T = 0.01 s,
            u = acceleration).
        sampled: ZOH-sample the plant (``control.c2d``) and use the discrete PI.
        computation_delay: one sample of delay at the controller output.

    Returns:
        InnerLoop.

    Example:
        >>> loop = inner_loop(pl["velocity"], sampled=True)      # doctest: +SKIP
        >>> control.poles(loop.T)                                # closed-loop poles (z-plane)
    """
    ct = _ct()
    pi = _pi_default(pi)
    Bu = input_map(pi)
    Gc = ct.series(ct.ss(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((2, 0)), Bu), plant_velocity)
    Gc = ct.ss(Gc.A, Gc.B, Gc.C, Gc.D, inputs=["u_v", "u_omega"], outputs=["v", "omega"],
               states=list(plant_velocity.state_labels), name="G")
    T = pi.period
    G = ct.c2d(Gc, T, "zoh") if sampled else Gc
    dt = T if sampled else 0
    C = ct.ss(pi_controller(pi, sampled, computation_delay, pade_order))
    zero = ct.ss(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[0.0]], dt)
    K = ct.append(C, C)
    K = ct.ss(K.A, K.B, K.C, K.D, dt, inputs=["e_v", "e_omega"], outputs=["u_v", "u_omega"], name="K")
    L = ct.series(K, G)
    I2 = np.eye(2)
    Tcl = ct.feedback(L, I2)
    Tcl = ct.ss(Tcl.A, Tcl.B, Tcl.C, Tcl.D, dt, inputs=["v_d", "omega_d"], outputs=["v", "omega"], name="T")
    S = ct.feedback(ct.ss(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((2, 0)), I2, dt), L)
    chans = {}
    for i, name in enumerate(("v", "omega")):
        other = [zero, zero]
        other[1 - i] = C
        G_other_closed = ct.feedback(G, ct.append(*other))
        chans[name] = ct.ss(C * G_other_closed[i, i])
    desc = {"sampled": bool(sampled), "period_s": T, "computation_delay": bool(computation_delay),
            "actuator_lag_states": [s for s in plant_velocity.state_labels if s.endswith("_lag")],
            "pi_output": pi.output, "kP": pi.kP, "kI": pi.kI}
    return InnerLoop(G, K, L, S, Tcl, chans, bool(sampled), dt, desc)


# --------------------------------------------------------------------------------------------
# metrics
# --------------------------------------------------------------------------------------------
def _finite(x):
    x = float(x)
    return x if math.isfinite(x) else None


def _stable(sys):
    p = _ct().poles(sys)
    if sys.isdtime(strict=True):
        return bool(np.all(np.abs(p) < 1.0)), p
    return bool(np.all(p.real < 0.0)), p


def margins(L, epsw=EPSW):
    """Gain, phase and delay margins of a SISO loop transfer.

    Args:
        L: SISO loop transfer (continuous or discrete).
        epsw: crossings below this frequency (rad/s) are ignored (as static gain).

    Returns:
        dict: gm (gain increase tolerated, >1, None = infinite), gm_db, w_pc (rad/s) of it;
        gm_lower (gain decrease tolerated, <1, None if none) and w_pc_lower; pm_deg (smallest
        phase margin), w_gc (rad/s, the crossover of that margin), delay_margin_s
        (min PM / w_gc over crossovers, s), ms (sensitivity peak 1/min|1 + L|, from
        python-control's sm and a frequency grid). Lower gain margins below GM_LOWER_FLOOR
        (-60 dB) are dropped (DC artefacts of the double integrator in the sampled loop).

    Example:
        >>> margins(control.tf([30, 250], [1, 0, 0]))["pm_deg"]   # integrator + PI
        74.98...
    """
    import warnings
    ct = _ct()
    with warnings.catch_warnings():
        # 'best' may fall back to 'frd' for discrete loops and says so; the result is checked below
        warnings.simplefilter("ignore", UserWarning)
        gm, pm, sm, wpc, wgc, wms = ct.stability_margins(L, returnall=True, epsw=epsw)
    gm, pm, sm = np.atleast_1d(gm), np.atleast_1d(pm), np.atleast_1d(sm)
    wpc, wgc = np.atleast_1d(wpc), np.atleast_1d(wgc)
    # Every crossing is verified on the frequency response: for discrete loops with lightly
    # damped, nearly cancelling pole/zero pairs the polynomial method of python-control 0.10.2
    # returns crossings where |L| is far from 1 (seen in the mass sweep); those are dropped.
    Ltf = ct.tf(L)
    disc = L.isdtime(strict=True)

    def val(w):
        return complex(Ltf(np.exp(1j * w * L.dt) if disc else 1j * w))

    ok_g = [abs(abs(val(w)) - 1.0) < 1e-3 for w in wgc]
    pm, wgc = pm[ok_g] if len(pm) else pm, wgc[ok_g] if len(wgc) else wgc
    ok_p = []
    for g, w in zip(gm, wpc):
        z = val(w)
        ok_p.append(z.real < 0 and abs(z.imag) < 1e-3 * abs(z) and abs(abs(z) * g - 1.0) < 1e-3)
    gm, wpc = (gm[ok_p], wpc[ok_p]) if len(gm) else (gm, wpc)
    if disc:
        # stability_margins does not report a phase crossover exactly at the Nyquist frequency
        # (z = -1, the end of the frequency axis), where a sampled real-rational loop is real;
        # the integrator + PI loop crosses there. Added by hand: L(-1) < 0 -> gm = -1/L(-1).
        zN = complex(Ltf(-1.0))
        wN = math.pi / L.dt
        if zN.real < 0 and not np.any(np.isclose(wpc, wN, rtol=1e-6)):
            gm, wpc = np.append(gm, -1.0 / zN.real), np.append(wpc, wN)
    up = [(g, w) for g, w in zip(gm, wpc) if g > 1.0]
    lo = [(g, w) for g, w in zip(gm, wpc) if GM_LOWER_FLOOR <= g < 1.0]
    g_up, w_up = min(up) if up else (math.inf, math.nan)
    g_lo, w_lo = max(lo) if lo else (math.nan, math.nan)
    if len(pm):
        k = int(np.argmin(pm))
        pm_min, w_gc = float(pm[k]), float(wgc[k])
        dms = [math.radians(p) / w for p, w in zip(pm, wgc) if w > 0]
        dm = max(0.0, min(dms)) if dms else math.inf
    else:
        pm_min, w_gc, dm = math.inf, math.nan, math.inf
    # Ms: python-control's sm (local minima of |1 + L|) and the sup of |1/(1 + L)| on a grid
    # (for a strictly proper continuous loop the sup can be the limit 1 at high frequency)
    hi = math.pi / L.dt if L.isdtime(strict=True) else 1e5
    w = np.logspace(-3, math.log10(hi), 2000)
    if L.isdtime(strict=True):
        w = w[:-1]
    d = np.abs(1.0 + Ltf.frequency_response(w).complex.ravel())
    sm_min = min(float(np.min(sm)) if len(sm) else math.inf, float(np.min(d)),
                 1.0 if not L.isdtime(strict=True) else math.inf)
    return {"gm": _finite(g_up), "gm_db": _finite(20 * math.log10(g_up)) if math.isfinite(g_up) else None,
            "w_pc": _finite(w_up),
            "gm_lower": _finite(g_lo), "gm_lower_db": _finite(20 * math.log10(g_lo)) if math.isfinite(g_lo) else None,
            "w_pc_lower": _finite(w_lo),
            "pm_deg": _finite(pm_min), "w_gc": _finite(w_gc), "delay_margin_s": _finite(dm),
            "ms": _finite(1.0 / sm_min) if sm_min > 0 else None}


def bandwidth(sys, dbdrop=-3.0):
    """-3 dB bandwidth (rad/s) of a SISO closed loop, continuous or discrete.

    Continuous: ``control.bandwidth``. Discrete: first frequency below Nyquist where the gain
    is dbdrop below the DC gain, from ``frequency_response`` (control.bandwidth evaluates
    discrete systems at s = j w in python-control 0.10.2). None if the gain never drops.
    """
    ct = _ct()
    if not sys.isdtime(strict=True):
        bw = float(ct.bandwidth(sys, dbdrop))
        return _finite(bw)
    from scipy.optimize import brentq
    sys = ct.tf(sys)     # polynomial evaluation: much faster than StateSpace.horner per point
    T = sys.dt
    target = abs(float(np.real(sys.dcgain()))) * 10 ** (dbdrop / 20)
    w = np.logspace(-3, math.log10(math.pi / T), 4000)
    mag = np.abs(sys.frequency_response(w).complex).ravel()
    idx = np.nonzero(mag < target)[0]
    if len(idx) == 0:
        return None
    i = idx[0]
    if i == 0:
        return float(w[0])
    f = lambda x: abs(complex(sys(np.exp(1j * x * T)))) - target
    return float(brentq(f, w[i - 1], w[i]))


def _poles_json(p):
    p = sorted(np.atleast_1d(p), key=lambda z: (z.real, z.imag))
    return [[float(z.real), float(z.imag)] for z in p]


def _step_info(sys, dt):
    ct = _ct()
    kw = {"timepts": np.arange(0.0, 3.0 + dt / 2, dt)} if dt else {}
    info = ct.step_info(sys, SettlingTimeThreshold=SETTLING_BAND, **kw)
    return {k: _finite(v) for k, v in info.items()}


def loop_metrics(loop, omega=None):
    """Every number of one inner-loop case.

    Args:
        loop: InnerLoop.
        omega: frequencies (rad/s) for the singular values (default logspace(-2, 3) and,
            for a sampled loop, up to the Nyquist frequency pi/T).

    Returns:
        dict: ``stable``, ``closed_loop_poles`` ([re, im] pairs; z-plane if sampled, with
        ``closed_loop_poles_s`` = log(z)/T), per channel (``channels`` "v", "omega": margins,
        crossover ``w_gc``, ``bandwidth`` (rad/s), ``step`` = control.step_info of T_ii),
        ``mimo``: peak singular values of L, S (= MIMO Ms), T and the frequencies of the
        peaks.
    """
    ct = _ct()
    stable, p = _stable(loop.T)
    out = {"stable": stable, "closed_loop_poles": _poles_json(p)}
    if loop.sampled:
        out["closed_loop_poles_s"] = _poles_json(np.log(p.astype(complex)) / loop.dt)
    out["channels"] = {}
    for i, name in enumerate(("v", "omega")):
        Li = loop.channels[name]
        m = margins(Li)
        Tii = loop.T[i, i]
        m["bandwidth"] = bandwidth(Tii)
        m["step"] = _step_info(Tii, loop.dt) if stable else None
        out["channels"][name] = m
    if omega is None:
        hi = math.pi / loop.dt * 0.999 if loop.sampled else 1e3
        omega = np.logspace(-2, math.log10(hi), 600)
    mimo = {}
    for key, sys in (("L", loop.L), ("S", loop.S), ("T", loop.T)):
        # (as transfer functions: the frequency response is evaluated far faster)
        sv = ct.singular_values_response(ct.tf(sys), omega).magnitude   # (2, 1, n) or (2, n)
        sv = np.asarray(sv).reshape(2, -1)
        k = int(np.argmax(sv[0]))
        mimo[f"sigma_max_{key}"] = float(sv[0, k])
        mimo[f"w_sigma_max_{key}"] = float(omega[k])
    mimo["ms"] = mimo["sigma_max_S"]
    out["mimo"] = mimo
    out["pm_min_deg"] = min((c["pm_deg"] for c in out["channels"].values() if c["pm_deg"] is not None),
                            default=None)
    return out


# --------------------------------------------------------------------------------------------
# sweep
# --------------------------------------------------------------------------------------------
def _criterion(plant, fm, fI, pi, sampled, pm_min, kind):
    m0, I0 = plant._vars["m0"].start, plant._vars["I0"].start
    m0, I0 = float(m0), float(I0)
    pl = plant_models({"dm": (fm - 1.0) * m0, "dI": (fI - 1.0) * I0}, kind=kind, plant=plant,
                      fd_check=False)
    loop = inner_loop(pl["velocity"], pi, sampled=sampled)
    stable, _ = _stable(loop.T)
    pms = [margins(loop.channels[c])["pm_deg"] for c in ("v", "omega")]
    pm = min(p for p in pms if p is not None) if any(p is not None for p in pms) else math.inf
    return stable, pm, stable and pm >= pm_min


def stability_sweep(factors=None, pi=None, sampled=True, pm_min=30.0, kind="circle", fmu=None,
                    refine=10, plant=None):
    """Sweep the true mass and inertia (controller keeps its nominal m0, I0).

    The plant is m = f_m m0, I = f_I I0 (FMU parameters dm = (f_m - 1) m0, dI = (f_I - 1) I0),
    one factor varied at a time with the other at 1, each point trimmed and linearised on the
    FMU. Along each direction the first factor (going outward from 1) where the loop is
    unstable or min PM < pm_min is located by bisection in log f.

    Args:
        factors: grid of factors (default logspace(-1.5, 1.5, 31): 0.03 ... 32).
        pi: PIVelocityLoop; sampled: discrete (default) or continuous loop; pm_min: deg.
        kind: operating point ("circle" or "straight"); refine: bisection steps.

    Returns:
        dict with, for "mass" and "inertia": ``grid`` (factor, stable, pm_deg rows) and
        ``limits``: ``pm_below_min_low`` / ``pm_below_min_high`` (the factor below / above
        which PM < pm_min or unstable; None if not within the grid), ``unstable_low`` /
        ``unstable_high`` (where stability is lost; None if not within the grid).
    """
    factors = np.logspace(-1.5, 1.5, 31) if factors is None else np.asarray(factors, float)
    own = plant is None
    p = PlantME(fmu) if own else plant
    try:
        out = {"pm_min_deg": pm_min, "sampled": bool(sampled), "operating_point": kind}
        for which in ("mass", "inertia"):
            def ev(f):
                return _criterion(p, f, 1.0, pi, sampled, pm_min, kind) if which == "mass" else \
                    _criterion(p, 1.0, f, pi, sampled, pm_min, kind)
            rows = []
            for f in factors:
                st, pm, ok = ev(float(f))
                rows.append([float(f), st, _finite(pm) if st else None])
            lim = {}
            for key, idx in (("pm", 2), ("stab", 1)):
                for side in ("low", "high"):
                    order = [r for r in rows if (r[0] <= 1.0 if side == "low" else r[0] >= 1.0)]
                    order.sort(key=lambda r: abs(math.log(r[0])))
                    test = (lambda r: r[1] and r[2] is not None and r[2] >= pm_min) if key == "pm" \
                        else (lambda r: r[1])
                    good, bad = None, None
                    for r in order:
                        if test(r):
                            good = r[0]
                        else:
                            bad = r[0]
                            break
                    name = ("pm_below_min_" if key == "pm" else "unstable_") + side
                    if bad is None or good is None:
                        lim[name] = None
                        continue
                    a, b = math.log(good), math.log(bad)
                    for _ in range(refine):
                        c = 0.5 * (a + b)
                        st, pm, ok = ev(math.exp(c))
                        if (ok if key == "pm" else st):
                            a = c
                        else:
                            b = c
                    lim[name] = float(math.exp(0.5 * (a + b)))
            out[which] = {"grid": rows, "limits": lim}
        return out
    finally:
        if own:
            p.close()


# --------------------------------------------------------------------------------------------
# cascade
# --------------------------------------------------------------------------------------------
def outer_gain(controller, v_r, omega_r):
    """Jacobian K_o = d z_d / d p_e (2x3) of a kinematic outer law at p_e = 0 on a circle.

    Args:
        controller: a ``CKC`` or ``RSMKC`` (its gains are used; RSMKC is linearised with its
            boundary layer sat(s/varrho) ~ s/varrho, whatever its ``switching`` setting).
        v_r (m/s), omega_r (rad/s): the reference speed and yaw rate.

    Returns:
        numpy array [[d v_d/d x_e, d v_d/d y_e, d v_d/d phi_e], [d omega_d/...]] (1/s, m/s, ...).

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

    Attributes:
        closed_loop: StateSpace, input w (2: added to z_d, m/s and rad/s), outputs p_e
            (x_e, y_e, phi_e) and (v, omega); states p_e, plant velocity states, PI states.
        plant: the augmented open-loop plant u -> (p_e, dz) (continuous or ZOH-sampled).
        K_outer: the outer-law Jacobian (2x3).
        sampled, dt: discrete or not; sampling time (s).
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

    Args:
        controller: ``CKC()`` (default) or ``RSMKC()`` (its PI is used for the inner loop).
        plant_velocity: velocity linearisation tau -> (v, omega) at the circle (default:
            trimmed on the FMU with ``parameters``).
        v_r, omega_r: reference speed (m/s) and yaw rate (rad/s) (default: the paper's circle).
        sampled: ZOH-sample the plant and use the discrete PI (the co-simulation); else
            continuous.
        computation_delay: one sample of delay at the PI output.

    Returns:
        Cascade.

    Example:
        >>> cas = cascade(CKC(), sampled=True)                    # doctest: +SKIP
        >>> cascade_metrics(cas)["decay_rate"]                    # 1/s
    """
    ct = _ct()
    if controller is None:
        from .controllers.ckc import CKC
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

    Args:
        cas: Cascade.
        band: settling band as a fraction of the initial error norm.
        horizon: simulated time (s) for the settling time from the linear initial response.

    Returns:
        dict: ``eigenvalues`` ([re, im], continuous-equivalent s = log(z)/T when sampled; also
        ``eigenvalues_z``), ``stable``, ``decay_rate`` (1/s: -max Re s, the slowest mode),
        ``slowest`` ([re, im]), ``time_constant`` (s), ``settling_time_rule`` (s: ln(1/band) /
        decay rate, the slowest mode alone), ``settling_time_linear`` (s: last time the
        tracking-error norm ||p_e|| of the linear response from p_e(0) = (1, 1, 0) mm (as the
        co-simulation check) is above band * ||p_e(0)||), ``band``.
    """
    ct = _ct()
    sys = cas.closed_loop
    p = ct.poles(sys)
    s = np.log(p.astype(complex)) / cas.dt if cas.sampled else p.astype(complex)
    k = int(np.argmax(s.real))
    rate = float(-s[k].real)
    stable = bool(np.all(s.real < 0))
    out = {"stable": stable, "eigenvalues": _poles_json(s), "decay_rate": rate,
           "slowest": [float(s[k].real), float(abs(s[k].imag))],
           "time_constant": _finite(1.0 / rate) if rate > 0 else None,
           "settling_time_rule": _finite(math.log(1.0 / band) / rate) if rate > 0 else None,
           "band": band}
    if cas.sampled:
        out["eigenvalues_z"] = _poles_json(p)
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


# --------------------------------------------------------------------------------------------
# nonlinear co-simulation (on the closed-loop engine, loop.ClosedLoop)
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

    Args:
        controller: object with ``step(t, x, y, phi, v, omega, ref) -> (tau_R, tau_L)``.
        trajectory: object with ``sample(t)`` (RefSample), or None (ref passed as None).
        duration: s; initial: dict of FMU start parameters (x0, y0, phi0, v0, omega0);
        parameters: other FMU parameters; step: h (s).

    Returns:
        dict of numpy arrays: t, x, y, phi, v, omega, tau_R, tau_L (at the communication
        points, n = 0 .. N).
    """
    from .loop import plant_loop, uniform_clock
    if fmu is None:
        from .plant import bundled_fmu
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
    T (``inner_loop(..., sampled=True)``) at the same sample times.

    Returns:
        dict: t, v_nl, omega_nl, v_lin, omega_lin (deviations from trim, arrays) and
        ``max_error`` (max |nonlinear - linear| over both channels, m/s or rad/s),
        ``rel_error`` (max_error / step size), ``step``.
    """
    ct = _ct()
    from .controllers.pi import PIVelocityLoop
    pi = copy.deepcopy(pi) if pi is not None else PIVelocityLoop()
    pl = plant_models(parameters, kind, fmu=fmu, fd_check=False)
    op = pl["op"]
    v0, w0 = op.states["v"], op.states["omega"]
    _trim_integrators(pi, op)
    ctrl = _VelocityCommand(pi, v0 + dv, w0 + domega)
    res = cosimulate(ctrl, None, duration, initial={"v0": v0, "omega0": w0},
                     parameters=parameters, fmu=fmu, step=pi.period)
    loop = inner_loop(pl["velocity"], pi, sampled=True)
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

    Args:
        t: uniformly spaced times (s); signals: array (n_components, len(t)) or 1-D;
        t0, t1: window (s); order: recurrence order (modes fitted); stride: samples per lag.

    Returns:
        dict: sigma (1/s, slowest mode), omega (rad/s, its frequency, 0 if real),
        sigma_loglinear (1/s, slope of log ||signals|| over the window), roots (s-plane).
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
            "sigma_loglinear": float(-sl), "roots": _poles_json(s)}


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

    Returns:
        dict: predicted (decay rate of the slowest cascade eigenvalue, 1/s) and
        predicted_omega (its frequency, rad/s), measured / measured_omega (Prony fit of the
        co-simulated p_e), measured_loglinear, rel_error (of the decay rate), window, t,
        e_norm (arrays), eigenvalues.
    """
    from .controllers.ckc import CKC
    from .trajectories import Circle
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
    e = np.empty_like(t)
    pe = np.empty((3, len(t)))
    for k, tk in enumerate(t):
        r = traj.sample(tk)
        c, s = math.cos(res["phi"][k]), math.sin(res["phi"][k])
        dx, dy = r.x - res["x"][k], r.y - res["y"][k]
        xe, ye = c * dx + s * dy, -s * dx + c * dy
        phe = math.remainder(r.phi - res["phi"][k], 2 * math.pi)
        pe[:, k] = xe, ye, phe
        e[k] = math.sqrt(xe * xe + ye * ye + phe * phe)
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
# the whole analysis and the CLI
# --------------------------------------------------------------------------------------------
def _ss_json(sys):
    return {"states": list(sys.state_labels), "inputs": list(sys.input_labels),
            "outputs": list(sys.output_labels),
            "A": np.asarray(sys.A).tolist(), "B": np.asarray(sys.B).tolist(),
            "C": np.asarray(sys.C).tolist(), "D": np.asarray(sys.D).tolist()}


LOOP_VARIANTS = {
    "continuous": dict(sampled=False, computation_delay=False),
    "sampled": dict(sampled=True, computation_delay=False),
    "sampled_delay": dict(sampled=True, computation_delay=True),
}


def analyze(actuator_lag=0.02, sweep_factors=None, sweep_refine=10, validate=True, fmu=None):
    """Run the whole analysis; return (results dict for analysis.json, objects dict).

    Args:
        actuator_lag: T_act (s) of the "with actuator lag" variant (FMU parameter T_act).
        sweep_factors, sweep_refine: grid and bisection steps for ``stability_sweep``
            (default: its own).
        validate: run the two nonlinear co-simulation checks.

    Returns:
        (results, objects): results holds only JSON-able numbers; objects holds the
        python-control systems (plants, loops, cascades) keyed like results.
    """
    from .controllers.ckc import CKC
    from .controllers.rsmkc import RSMKC
    from .controllers.pi import PIVelocityLoop
    pi = PIVelocityLoop()
    res = {"schema": 1,
           "settings": {"period_s": pi.period, "kP": pi.kP, "kI": pi.kI, "pi_output": pi.output,
                        "input_map_Bu": input_map(pi).tolist(),
                        "nominal_m0_kg": pi.m0, "nominal_I0_kg_m2": pi.I0,
                        "circle": {"radius_m": CIRCLE["radius"], "omega_rad_s": CIRCLE["omega"],
                                   "v_m_s": CIRCLE["radius"] * CIRCLE["omega"]},
                        "epsw_rad_s": EPSW, "settling_band": SETTLING_BAND,
                        "actuator_lag_variant_T_act_s": actuator_lag,
                        "cases": CASES},
           "plant": {}, "inner_loop": {}, "cascade": {}}
    obj = {"plant": {}, "inner_loop": {}, "cascade": {}}
    with PlantME(fmu) as plant:
        for case, params in CASES.items():
            res["plant"][case], obj["plant"][case] = {}, {}
            res["inner_loop"][case], obj["inner_loop"][case] = {}, {}
            for kind in ("straight", "circle"):
                pl = plant_models(params, kind, plant=plant)
                obj["plant"][case][kind] = pl
                res["plant"][case][kind] = {
                    "trim": pl["op"].to_json(), "linear": _ss_json(pl["full"]),
                    "fd_max_abs_difference": pl["fd_error"],
                    "velocity_eigenvalues": _poles_json(np.linalg.eigvals(pl["velocity"].A))}
                r, o = {}, {}
                for var, kw in LOOP_VARIANTS.items():
                    loop = inner_loop(pl["velocity"], pi, **kw)
                    o[var] = loop
                    r[var] = loop_metrics(loop)
                    r[var]["description"] = loop.description
                pl_lag = plant_models(dict(params, T_act=actuator_lag), kind, plant=plant,
                                      fd_check=False)
                loop = inner_loop(pl_lag["velocity"], pi, sampled=True)
                o["sampled_lag"] = loop
                r["sampled_lag"] = loop_metrics(loop)
                r["sampled_lag"]["description"] = loop.description
                res["inner_loop"][case][kind] = r
                obj["inner_loop"][case][kind] = o
        res["sweep"] = {var: stability_sweep(pi=pi, sampled=smp, plant=plant, factors=sweep_factors,
                                             refine=sweep_refine)
                        for var, smp in (("sampled", True), ("continuous", False))}
    rsmkc = RSMKC(switching="sat")
    for case in CASES:
        pv = obj["plant"][case]["circle"]["velocity"]
        res["cascade"][case], obj["cascade"][case] = {}, {}
        for name, ctrl in (("CKC", CKC()), ("RSMKC_sat", rsmkc)):
            r, o = {}, {}
            for var, sampled in (("continuous", False), ("sampled", True)):
                cas = cascade(ctrl, pv, sampled=sampled)
                o[var] = cas
                r[var] = cascade_metrics(cas)
                r[var]["K_outer"] = cas.K_outer.tolist()
            res["cascade"][case][name] = r
            obj["cascade"][case][name] = o
    res["cascade"]["notes"] = (
        "RSMKC_sat: sgn in (58) replaced by the boundary layer sat(s/varrho) with varrho = "
        f"{list(rsmkc.varrho)} (RSMKC(switching='sat')); RSMKC's default switching='sgn' "
        "is discontinuous at s_r = 0 and has no linearisation there.")
    if validate:
        st = nonlinear_velocity_step(0.01, 0.0, 1.0, fmu=fmu)
        st2 = nonlinear_velocity_step(0.0, 0.01, 1.0, fmu=fmu)
        dec = nonlinear_circle_decay(fmu=fmu)
        res["validation"] = {
            "velocity_step_v": {"step": st["step"], "max_error": st["max_error"],
                                "rel_error": st["rel_error"], "operating_point": "circle"},
            "velocity_step_omega": {"step": st2["step"], "max_error": st2["max_error"],
                                    "rel_error": st2["rel_error"], "operating_point": "circle"},
            "ckc_circle_decay": {k: dec[k] for k in ("predicted", "predicted_omega", "measured",
                                                     "measured_omega", "measured_loglinear",
                                                     "rel_error", "window", "offset")}}
        obj["validation"] = {"velocity_step_v": st, "velocity_step_omega": st2, "ckc_circle_decay": dec}
    return res, obj


def _fig(title=None):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    plt.close("all")
    return plt


def write_plots(out, res, obj):
    """Bode, Nyquist, singular-value, step, sweep and cascade-decay PNGs (atomic writes).

    Args:
        out: output directory (pathlib.Path); res, obj: the two dicts of ``analyze``.

    Returns:
        list of file names written.
    """
    ct = _ct()
    from .io import atomic_savefig
    files = []
    loops = obj["inner_loop"]

    def save(fig, name):
        fig.tight_layout()
        atomic_savefig(fig, out / name, dpi=110)
        files.append(name)

    T = res["settings"]["period_s"]
    wn = math.pi / T
    w = np.logspace(-1, math.log10(wn * 0.999), 400)
    # Bode: loop-at-a-time transfers, circle, nominal/payload, continuous/sampled
    for ch in ("v", "omega"):
        plt = _fig()
        systems, labels = [], []
        for case in CASES:
            for var in ("continuous", "sampled", "sampled_delay"):
                systems.append(loops[case]["circle"][var].channels[ch])
                labels.append(f"{case} {var}")
        cp = ct.bode_plot(systems, omega=w, label=labels, display_margins=False,
                          title=f"Loop transfer L_{ch} (channel {ch} broken, other closed), circle")
        cp.figure.set_size_inches(8, 6)
        save(cp.figure, f"bode_L_{ch}.png")
    # Nyquist of the sampled loops
    plt = _fig()
    systems = [loops[c]["circle"]["sampled"].channels[ch] for c in CASES for ch in ("v", "omega")]
    labels = [f"{c} L_{ch}" for c in CASES for ch in ("v", "omega")]
    cp = ct.nyquist_plot(systems, label=labels, title="Nyquist, sampled PI loops at the circle")
    cp.figure.set_size_inches(7, 6)
    save(cp.figure, "nyquist_sampled.png")
    # the same, zoomed on the critical point, with the unit circle (Ms and PM read off here)
    plt = _fig()
    cp = ct.nyquist_plot(systems, label=labels, title="Nyquist near -1, sampled PI loops")
    ax = cp.axes[0, 0]
    th = np.linspace(0, 2 * math.pi, 200)
    ax.plot([-1.0], [0.0], "r+")
    ax.plot(np.cos(th), np.sin(th), "k:", lw=0.8)
    ax.set_xlim(-3, 1)
    ax.set_ylim(-2, 2)
    ax.set_aspect("equal")
    cp.figure.set_size_inches(7, 6)
    save(cp.figure, "nyquist_sampled_zoom.png")
    # singular values
    for case in CASES:
        plt = _fig()
        lp = loops[case]["circle"]["sampled"]
        cp = ct.singular_values_plot([lp.L, lp.S, lp.T], omega=w, label=["L = G K", "S", "T"],
                                     title=f"Singular values, sampled MIMO loop, {case}, circle")
        cp.figure.set_size_inches(8, 5)
        save(cp.figure, f"singular_values_{case}.png")
    # step responses: linear closed loop T_ii, and the nonlinear co-simulation check
    plt = _fig()
    fig, axs = plt.subplots(1, 2, figsize=(10, 4))
    for i, ch in enumerate(("v", "omega")):
        ax = axs[i]
        for case in CASES:
            for var, ls in (("continuous", "-"), ("sampled", "--"), ("sampled_delay", ":")):
                lp = loops[case]["circle"][var]
                tt = np.arange(0, 1.0 + T / 2, T) if lp.sampled else np.linspace(0, 1.0, 1001)
                r = ct.step_response(lp.T[i, i], tt)
                ax.plot(r.time, np.asarray(r.outputs).ravel(), ls, label=f"{case} {var}",
                        drawstyle="steps-post" if lp.sampled else "default")
        val = obj.get("validation", {}).get(f"velocity_step_{ch}")
        if val is not None:
            stp = val["step"][i]
            ax.plot(val["t"], val[f"{ch}_nl"] / stp, "k.", ms=3, label="FMU co-sim (nominal)")
        ax.set_xlabel("t (s)")
        ax.set_ylabel(f"{ch} / {ch}_d step")
        ax.set_title(f"Closed-loop step, channel {ch}")
        ax.grid(True)
        ax.legend(fontsize=7)
    save(fig, "step_inner.png")
    # sweep
    plt = _fig()
    fig, axs = plt.subplots(1, 2, figsize=(10, 4))
    for i, which in enumerate(("mass", "inertia")):
        ax = axs[i]
        for var in ("continuous", "sampled"):
            g = res["sweep"][var][which]["grid"]
            f = [r[0] for r in g]
            pm = [r[2] if r[1] and r[2] is not None else np.nan for r in g]
            ax.semilogx(f, pm, "o-", ms=3, label=var)
        ax.axhline(res["sweep"]["sampled"]["pm_min_deg"], color="r", lw=0.8)
        ax.set_xlabel(f"{which} factor (plant / controller nominal)")
        ax.set_ylabel("min phase margin (deg); gaps: unstable")
        ax.grid(True, which="both")
        ax.legend()
    save(fig, "sweep_pm.png")
    # cascade decay
    dec = obj.get("validation", {}).get("ckc_circle_decay")
    if dec is not None:
        plt = _fig()
        fig, ax = plt.subplots(figsize=(7, 4))
        ax.semilogy(dec["t"], dec["e_norm"], label="FMU co-sim ||p_e||")
        t0 = dec["window"][0]
        k0 = int(np.searchsorted(dec["t"], t0))
        ax.semilogy(dec["t"], dec["e_norm"][k0] * np.exp(-dec["predicted"] * (dec["t"] - dec["t"][k0])),
                    "--", label=f"exp(-{dec['predicted']:.3f} t), slowest cascade eigenvalue")
        ax.axvspan(*dec["window"], color="0.9", label="fit window")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("||p_e|| (m, rad)")
        ax.set_title("CKC on the circle from a 1 mm offset")
        ax.grid(True, which="both")
        ax.legend(fontsize=8)
        save(fig, "cascade_decay.png")
    return files


def _f(x, fmt="{:.3g}", none="n/a"):
    return none if x is None else fmt.format(x)


def markdown(res):
    """analysis.md: the engineer's note, every number taken from ``res`` (this run)."""
    S = res["settings"]
    L = res["inner_loop"]
    m0, I0 = S["nominal_m0_kg"], S["nominal_I0_kg_m2"]
    lines = []
    a = lines.append
    a("# PI inner loop and cascade: linearised analysis")
    a("")
    a("Generated by `nwmr-cosim analyze`; every number below was computed in this run "
      "(analysis.json holds them all). Method: docs/analysis.md.")
    a("")
    a("## Set-up")
    a("")
    a(f"- PI (59): k_P = {S['kP']:g}, k_I = {S['kI']:g}, period T = {S['period_s']:g} s, "
      f"u read as **{S['pi_output']}** (tau = B^-1 M0 u, so the nominal loop is an integrator "
      "under a PI).")
    a(f"- Operating points: the paper's circle (R = {S['circle']['radius_m']:g} m, "
      f"omega_r = {S['circle']['omega_rad_s']:g} rad/s, v_r = {S['circle']['v_m_s']:.3g} m/s) "
      "and straight motion at the same speed, trimmed on the FMU; A, B, C, D from the FMU's "
      "directional derivatives.")
    a("- Sampled loop: plant ZOH-sampled (control.c2d), the controller's own discrete PI "
      "rule. `sampled_delay` adds one sample of computation delay; `sampled_lag` adds the "
      f"FMU actuator lag T_act = {S['actuator_lag_variant_T_act_s']:g} s.")
    a("- Margins: loop-at-a-time (one channel broken at the PI output, the other closed), "
      "control.stability_margins; delay margin = PM / w_gc.")
    a("")
    a("## Plant linearisation")
    a("")
    for case in CASES:
        pc = res["plant"][case]["circle"]
        tr = pc["trim"]["inputs"]
        fd = pc["fd_max_abs_difference"]
        eig = ", ".join(f"{re:.3g}{im:+.3g}j" for re, im in pc["velocity_eigenvalues"])
        a(f"- {case}: circle trim tau_R = {tr['tau_R']:.4g} N.m, tau_L = {tr['tau_L']:.4g} N.m; "
          f"(v, omega) open-loop eigenvalues {eig} 1/s (the h-terms make omega locally "
          f"unstable); directional derivative vs central differences: max |dA| = {fd['A']:.1e}, "
          f"|dB| = {fd['B']:.1e}.")
    a("")
    a("## Inner loop margins (circle)")
    a("")
    a("| case | model | channel | PM (deg) | w_gc (rad/s) | GM up | GM down | delay margin (ms) "
      "| Ms | bandwidth (rad/s) | settling (s) | overshoot (%) |")
    a("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for case in CASES:
        for var in ("continuous", "sampled", "sampled_delay", "sampled_lag"):
            m = L[case]["circle"][var]
            for ch in ("v", "omega"):
                c = m["channels"][ch]
                st = c["step"] or {}
                gmu = "inf" if c["gm"] is None else f"{c['gm']:.3g} ({c['gm_db']:.1f} dB)"
                gml = "-" if c["gm_lower"] is None else f"{c['gm_lower']:.3g} ({c['gm_lower_db']:.1f} dB)"
                a(f"| {case} | {var} | {ch} | {_f(c['pm_deg'], '{:.1f}')} | {_f(c['w_gc'], '{:.1f}')} "
                  f"| {gmu} | {gml} | {_f(c['delay_margin_s'] and c['delay_margin_s'] * 1e3, '{:.1f}')} "
                  f"| {_f(c['ms'], '{:.2f}')} | {_f(c['bandwidth'], '{:.1f}')} "
                  f"| {_f(st.get('SettlingTime'), '{:.3f}')} | {_f(st.get('Overshoot'), '{:.1f}')} |")
    a("")
    nc = L["nominal"]["circle"]
    pc_ = nc["continuous"]["channels"]["v"]["pm_deg"]
    pd_ = nc["sampled"]["channels"]["v"]["pm_deg"]
    wg = nc["sampled"]["channels"]["v"]["w_gc"]
    a(f"Sampling costs phase as theory says: the ZOH delays by T/2, i.e. w_gc T/2 = "
      f"{math.degrees(wg * S['period_s'] / 2):.1f} deg at w_gc = {wg:.1f} rad/s; the v-channel PM "
      f"drops from {pc_:.1f} to {pd_:.1f} deg. A one-sample computation delay costs another "
      f"w_gc T = {math.degrees(wg * S['period_s']):.1f} deg and gives the loop a finite upper gain margin. "
      "The lower gain margin of the omega channel exists because the open loop is unstable "
      "there (h-terms): the loop gain must not fall below that fraction of nominal.")
    a("")
    ms_ch = max(c["ms"] for c in nc["sampled"]["channels"].values())
    a(f"MIMO (sampled, nominal, circle): max sigma(S) = {nc['sampled']['mimo']['ms']:.3f} against "
      f"the largest per-channel Ms {ms_ch:.3f}, max sigma(T) = {nc['sampled']['mimo']['sigma_max_T']:.3f}. "
      "Closed-loop poles (s-plane equivalent of the z-plane poles): "
      + ", ".join(f"{re:.2f}{im:+.2f}j" for re, im in nc["sampled"]["closed_loop_poles_s"]) + ".")
    a("")
    a("## Mass / inertia sweep")
    a("")
    a("Plant mass and inertia scaled by a factor (controller keeps m0, I0), one at a time, "
      "trimmed and linearised on the FMU at the circle. Limits found by bisection (None: not "
      "reached on the grid 0.03 ... 32):")
    a("")
    a("| model | parameter | unstable below | PM < 30 deg below | PM < 30 deg above | unstable above |")
    a("|---|---|---|---|---|---|")
    for var in ("continuous", "sampled"):
        for which in ("mass", "inertia"):
            lim = res["sweep"][var][which]["limits"]
            a(f"| {var} | {which} | {_f(lim['unstable_low'])} | {_f(lim['pm_below_min_low'])} "
              f"| {_f(lim['pm_below_min_high'])} | {_f(lim['unstable_high'])} |")
    a("")
    a("A lighter plant raises the loop gain (u = acceleration is scaled by m0/m): the sampled "
      "loop runs out of gain margin; a heavier plant lowers the crossover until the PI zero no "
      "longer lifts the phase. The paper's payload (factor "
      f"{(m0 + CASES['payload']['dm']) / m0:.2f} in mass, {(I0 + CASES['payload']['dI']) / I0:.3f} "
      "in inertia) lies inside both limits.")
    a("")
    a("## Cascade on the circle")
    a("")
    a("| case | outer law | model | slowest eigenvalue (1/s) | decay rate (1/s) | settling 2 % rule (s) | settling 2 % linear sim (s) |")
    a("|---|---|---|---|---|---|---|")
    for case in CASES:
        for name in ("CKC", "RSMKC_sat"):
            for var in ("continuous", "sampled"):
                c = res["cascade"][case][name][var]
                a(f"| {case} | {name} | {var} | {c['slowest'][0]:.4f} +/- {c['slowest'][1]:.4f}j "
                  f"| {c['decay_rate']:.4f} | {_f(c['settling_time_rule'], '{:.2f}')} "
                  f"| {_f(c['settling_time_linear'], '{:.2f}')} |")
    a("")
    a(res["cascade"]["notes"])
    a("")
    v = res.get("validation")
    if v:
        a("## Linear prediction vs nonlinear co-simulation")
        a("")
        for ch in ("v", "omega"):
            s_ = v[f"velocity_step_{ch}"]
            a(f"- Velocity-command step {s_['step']} on the circle trim through the PI on the FMU: "
              f"max |nonlinear - linear (sampled T)| = {s_['max_error']:.2e} "
              f"({100 * s_['rel_error']:.4f} % of the step) over 1 s.")
        d = v["ckc_circle_decay"]
        a(f"- CKC on the circle from a {d['offset'] * 1e3:g} mm offset: fitted decay rate of p_e "
          f"{d['measured']:.4f} 1/s over t = {d['window'][0]:.2f} ... {d['window'][1]:.2f} s vs "
          f"{d['predicted']:.4f} 1/s predicted by the slowest sampled-cascade eigenvalue "
          f"({100 * d['rel_error']:.2f} % apart; Prony fit of x_e, y_e, phi_e; its frequency "
          f"{d['measured_omega']:.4f} vs {d['predicted_omega']:.4f} rad/s predicted). A plain "
          f"log-linear fit of ||p_e|| gives {d['measured_loglinear']:.4f} 1/s, biased by the ripple "
          "the complex pair puts on the norm.")
        a("")
    a("## Figures")
    a("")
    for f in res.get("figures", []):
        a(f"- {f}")
    a("")
    return "\n".join(lines)


def cli_analyze(args):
    """`nwmr-cosim analyze -o DIR`: analysis.json, analysis.md and PNG plots into DIR.

    Raises UserError (one line) if DIR cannot be created or written.
    """
    from .io import ensure_output_dir, atomic_write_json, atomic_write_text
    out = ensure_output_dir(args.output)
    res, obj = analyze()
    res["figures"] = write_plots(out, res, obj)
    atomic_write_json(out / "analysis.json", res)
    atomic_write_text(out / "analysis.md", markdown(res))
    print(out / "analysis.json")
    print(out / "analysis.md")
    for f in res["figures"]:
        print(out / f)
    return 0
