"""Linear models of the analysis: the plant linearised at a trim, the PI inner loop (59)
(continuous and sampled), margins, bandwidth, loop metrics and the parameter sweep.

See ``nwmr_cosim.analysis`` for what is modelled."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import control as ct
import numpy as np
from scipy.optimize import brentq

from ..controllers.pi import PIVelocityLoop
from .linearize import PlantME, trim, velocity_subsystem
from .settings import CIRCLE, EPSW, GM_LOWER_FLOOR, SETTLING_BAND


def _pi_default(pi):
    return pi if pi is not None else PIVelocityLoop()


# --------------------------------------------------------------------------------------------
# plant
# --------------------------------------------------------------------------------------------
def plant_models(parameters=None, kind="circle", v=None, omega=None, fmu=None, plant=None,
                 fd_check=True):
    """Trim and linearise the plant FMU.

    Parameters
    ----------
    parameters : dict or None
        FMU parameters (SI units), e.g. ``CASES["payload"]`` or ``{"T_act": 0.02}``.
    kind : str
        "circle" (default: the paper's circle, v = 0.42 m/s, omega = 0.70 rad/s) or
        "straight" (v = 0.42 m/s, omega = 0).
    v, omega : float or None
        Override the trim speed (m/s) and yaw rate (rad/s).
    fmu : str or pathlib.Path or None
        Path of the plant FMU (default: bundled).
    plant : PlantME or None
        An open ``PlantME`` to reuse (its parameters are set to ``parameters``).
    fd_check : bool
        Also linearise by central finite differences and report the difference.

    Returns
    -------
    dict
        ``op`` (OperatingPoint), ``full`` (control.StateSpace, all states, inputs
        tau_R, tau_L, F_d, T_d, all outputs), ``fd`` (the same by finite differences, or None),
        ``fd_error`` (max abs difference of A, B, C, D), ``velocity`` (StateSpace tau -> (v,
        omega)).

    Examples
    --------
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

    Parameters
    ----------
    pi : PIVelocityLoop or None
        Default: the paper's, output="acceleration".

    Returns
    -------
    numpy.ndarray
        2x2, column j = (tau_R, tau_L) for u = e_j (N.m per m/s^2 and per rad/s^2 for
        "acceleration"; per N and per N.m for "force").
    """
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

    Parameters
    ----------
    pi : PIVelocityLoop or None
        Gains kP, kI, period T, s (default: the paper's).
    sampled : bool
        False: C(s) = kP + kI/s; True: the controller's discrete rule
        ``pi.discrete_tf()`` with sampling time T.
    computation_delay : bool
        Append one sample of delay (z^-1, or a Pade approximant of
        e^{-sT} of order ``pade_order`` in continuous time).
    pade_order : int
        Order of that Pade approximant.

    Returns
    -------
    control.TransferFunction
        e -> u (unit of u per m/s or rad/s of velocity error).
    """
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

    Attributes
    ----------
    G : control.StateSpace
        Loop plant u -> (v, omega) (m/s, rad/s; discrete if sampled).
    K : control.StateSpace
        Diagonal PI controller e -> u.
    L : control.StateSpace
        MIMO loop G K at the plant output.
    S, T : control.StateSpace
        Output sensitivity and complementary sensitivity (T: (v_d, omega_d) -> (v, omega)).
    channels : dict
        "v"/"omega" -> SISO loop-at-a-time transfer (other channel closed).
    sampled : bool
        Whether discrete.
    dt : float
        The sampling time, s (0 for continuous).
    description : dict
        Describes the case (computation delay, lag, pi output).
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


def pi_loop(plant_velocity, pi=None, sampled=False, computation_delay=False, pade_order=3):
    """Build the PI inner loop on a linearised velocity plant.

    Parameters
    ----------
    plant_velocity : control.StateSpace
        Continuous, tau (tau_R, tau_L; N.m) -> (v, omega; m/s, rad/s), from
        ``plant_models(...)["velocity"]`` (includes the lag states if T_act > 0).
    pi : PIVelocityLoop or None
        Default: paper gains kP = 30, kI = 250, T = 0.01 s, u = acceleration.
    sampled : bool
        ZOH-sample the plant (``control.c2d``) and use the discrete PI.
    computation_delay : bool
        One sample of delay at the controller output.
    pade_order : int
        Order of the Pade approximant of that delay in continuous time (``pi_controller``).

    Returns
    -------
    InnerLoop

    Examples
    --------
    >>> loop = pi_loop(pl["velocity"], sampled=True)      # doctest: +SKIP
    >>> control.poles(loop.T)                                # closed-loop poles (z-plane)
    """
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
def finite(x):
    x = float(x)
    return x if math.isfinite(x) else None


def _stable(sys):
    p = ct.poles(sys)
    if sys.isdtime(strict=True):
        return bool(np.all(np.abs(p) < 1.0)), p
    return bool(np.all(p.real < 0.0)), p


def margins(L, epsw=EPSW):
    """Gain, phase and delay margins of a SISO loop transfer.

    Parameters
    ----------
    L : control.LTI
        SISO loop transfer (continuous or discrete).
    epsw : float
        Crossings below this frequency (rad/s) are ignored (as static gain).

    Returns
    -------
    dict
        gm (gain increase tolerated, >1, None = infinite), gm_db, w_pc (rad/s) of it;
        gm_lower (gain decrease tolerated, <1, None if none) and w_pc_lower; pm_deg (smallest
        phase margin), w_gc (rad/s, the crossover of that margin), delay_margin_s
        (min PM / w_gc over crossovers, s), ms (sensitivity peak 1/min|1 + L|, from
        python-control's sm and a frequency grid). Lower gain margins below GM_LOWER_FLOOR
        (-60 dB) are dropped (DC artefacts of the double integrator in the sampled loop).

    Examples
    --------
    >>> margins(control.tf([30, 250], [1, 0, 0]))["pm_deg"]   # integrator + PI
    74.98...
    """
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
    return {"gm": finite(g_up), "gm_db": finite(20 * math.log10(g_up)) if math.isfinite(g_up) else None,
            "w_pc": finite(w_up),
            "gm_lower": finite(g_lo), "gm_lower_db": finite(20 * math.log10(g_lo)) if math.isfinite(g_lo) else None,
            "w_pc_lower": finite(w_lo),
            "pm_deg": finite(pm_min), "w_gc": finite(w_gc), "delay_margin_s": finite(dm),
            "ms": finite(1.0 / sm_min) if sm_min > 0 else None}


def bandwidth(sys, dbdrop=-3.0):
    """-3 dB bandwidth (rad/s) of a SISO closed loop, continuous or discrete.

    Continuous: ``control.bandwidth``. Discrete: first frequency below Nyquist where the gain
    is dbdrop below the DC gain, from ``frequency_response`` (control.bandwidth evaluates
    discrete systems at s = j w in python-control 0.10.2). None if the gain never drops.
    """
    if not sys.isdtime(strict=True):
        bw = float(ct.bandwidth(sys, dbdrop))
        return finite(bw)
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


def poles_json(p):
    p = sorted(np.atleast_1d(p), key=lambda z: (z.real, z.imag))
    return [[float(z.real), float(z.imag)] for z in p]


def _step_info(sys, dt):
    kw = {"timepts": np.arange(0.0, 3.0 + dt / 2, dt)} if dt else {}
    info = ct.step_info(sys, SettlingTimeThreshold=SETTLING_BAND, **kw)
    return {k: finite(v) for k, v in info.items()}


def loop_metrics(loop, omega=None):
    """Every number of one inner-loop case.

    Parameters
    ----------
    loop : InnerLoop
    omega : array_like or None
        Frequencies (rad/s) for the singular values (default logspace(-2, 3) and,
        for a sampled loop, up to the Nyquist frequency pi/T).

    Returns
    -------
    dict
        ``stable``, ``closed_loop_poles`` ([re, im] pairs; z-plane if sampled, with
        ``closed_loop_poles_s`` = log(z)/T), per channel (``channels`` "v", "omega": margins,
        crossover ``w_gc``, ``bandwidth`` (rad/s), ``step`` = control.step_info of T_ii),
        ``mimo``: peak singular values of L, S (= MIMO Ms), T and the frequencies of the
        peaks.
    """
    stable, p = _stable(loop.T)
    out = {"stable": stable, "closed_loop_poles": poles_json(p)}
    if loop.sampled:
        out["closed_loop_poles_s"] = poles_json(np.log(p.astype(complex)) / loop.dt)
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
    m0, I0 = plant.variables["m0"].start, plant.variables["I0"].start
    m0, I0 = float(m0), float(I0)
    # the mass / inertia scaled through m0, I0: dm, dI are a payload, >= 0 (fmu_build/plant_variables.py)
    pl = plant_models({"m0": fm * m0, "I0": fI * I0}, kind=kind, plant=plant,
                      fd_check=False)
    loop = pi_loop(pl["velocity"], pi, sampled=sampled)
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

    Parameters
    ----------
    factors : array_like or None
        Grid of factors, dimensionless (default logspace(-1.5, 1.5, 31): 0.03 ... 32).
    pi : PIVelocityLoop or None
        Default: the paper's.
    sampled : bool
        Discrete (default) or continuous loop.
    pm_min : float
        Smallest acceptable phase margin, deg.
    kind : str
        Operating point ("circle" or "straight").
    fmu : str or pathlib.Path or None
        Plant FMU (default: bundled); not used when ``plant`` is given.
    refine : int
        Bisection steps.
    plant : PlantME or None
        An open ``PlantME`` to reuse (default: one opened and closed here).

    Returns
    -------
    dict
        For "mass" and "inertia": ``grid`` (factor, stable, pm_deg rows) and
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
                rows.append([float(f), st, finite(pm) if st else None])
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
