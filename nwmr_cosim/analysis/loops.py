"""The analysis at the front door: the paper's loops as python-control systems, by name.

``nc.inner_loop()`` is the PI velocity loop (59) on the plant FMU linearised at a trim,
``nc.cascade_loop()`` the CKC / RSMKC cascade closed on the circle, ``nc.loop_margins(L)`` the
margins of a loop transfer as plain numbers (the numbers analysis.json holds). They return
``control.TransferFunction`` / ``control.StateSpace`` objects, so python-control works on them
as on its own (``ct.bode_plot(nc.inner_loop(), display_margins=True)``, ``ct.step_response``,
``ct.poles``). What is modelled is ``nwmr_cosim.analysis``'s account (docs/analysis.md).

Examples
--------
>>> import control as ct
>>> import nwmr_cosim as nc
>>> L = nc.inner_loop("v", sampled=False, trim="straight")   # (kP s + kI) / s^2 on the FMU
>>> isinstance(L, ct.TransferFunction), L.isctime()
(True, True)
>>> round(nc.loop_margins(L)["pm_deg"], 2)                    # deg, hand value 74.98
74.98
>>> nc.cascade_loop("CKC", sampled=True).dt                   # s: the co-simulation's period
0.01
"""

from __future__ import annotations

from ..controllers.ckc import CKC
from ..controllers.pi import PIVelocityLoop
from ..controllers.rsmkc import RSMKC
from ..core import args
from ..core.errors import UserError, UserTypeError
from .settings import CASES, CHANNELS, EPSW, TRIM_KINDS

# python-control imports matplotlib (2-3 s): this module imports it, and the linear models
# that need it, inside the functions, after the arguments are checked, so help(nc) and a bad
# argument load no plotting library.

__all__ = ["inner_loop", "cascade_loop", "loop_margins", "CHANNELS", "OUTER_LAWS"]

# the outer laws with a linearisation: RSMKC with the boundary layer of (55) (sgn has none)
OUTER_LAWS = {"CKC": CKC, "RSMKC": lambda: RSMKC(switching="sat")}


def _case_parameters(case, actuator_lag):
    args.choice("case", case, tuple(CASES))
    actuator_lag = args.real("actuator_lag", actuator_lag, 0.0, 1.0, unit="s (T_act)")
    params = dict(CASES[case])
    if actuator_lag:
        params["T_act"] = actuator_lag
    return params


def _siso_tf(sys, name, inp, out):
    import control as ct  # imports matplotlib: at the first loop, not at help(nc)
    tf = ct.tf(sys)
    return ct.tf(tf.num[0][0], tf.den[0][0], sys.dt, inputs=[inp], outputs=[out], name=name)


def inner_loop(channel="v", closed=False, sampled=True, case="nominal", trim="circle",
               computation_delay=False, actuator_lag=0.0, fmu=None):
    """The PI velocity loop (59) on the plant FMU, as a python-control system.

    The plant FMU is trimmed and linearised at ``trim`` (its directional derivatives); the PI
    maps its output u to torques as the controller does (tau = B^-1 M0 u), continuous
    C(s) = k_P + k_I / s or the controller's own discrete rule with the plant ZOH-sampled.

    Parameters
    ----------
    channel : {"v", "omega"} or None
        One channel: the loop-at-a-time transfer (this channel broken at the PI output, the
        other closed), SISO. None: the MIMO loop (2 x 2).
    closed : bool
        False: the loop transfer L (MIMO: L = G K at the plant output); True: the closed loop
        T, velocity command -> velocity (v_d -> v, omega_d -> omega).
    sampled : bool
        The sampled loop of the co-simulation (period T = 0.01 s), else continuous.
    case : {"nominal", "payload"}
        The plant: nominal, or with the paper's payload (dm = 3.6 kg, dI = 0.01 kg m^2) while
        the controller keeps its nominal m0, I0.
    trim : {"circle", "straight"}
        Operating point: the paper's circle (v = 0.42 m/s, omega = 0.70 rad/s) or straight
        motion at the same speed.
    computation_delay : bool
        One sample of delay at the PI output (a Pade approximant when continuous).
    actuator_lag : float
        The FMU's actuator lag T_act in [0, 1] s (0: none).
    fmu : str or pathlib.Path or None
        A plant FMU with the contract variables (default: the bundled one).

    Returns
    -------
    control.TransferFunction or control.StateSpace
        SISO (channel given): a TransferFunction, input ``e_<channel>`` (L) or
        ``<channel>_d`` (T), output ``<channel>``; MIMO: a StateSpace. Discrete (dt = T)
        when sampled.

    Raises
    ------
    UserError
        A value out of its range or an unknown name (one line naming it); ``UserTypeError``
        (also a ``TypeError``) for a value of the wrong type.

    Examples
    --------
    >>> import control as ct
    >>> import nwmr_cosim as nc
    >>> L = nc.inner_loop("omega")                  # sampled, nominal, on the circle
    >>> L.ninputs, L.noutputs, L.dt
    (1, 1, 0.01)
    >>> cp = ct.bode_plot(L, display_margins=True)
    >>> nc.inner_loop(None, closed=True).noutputs   # MIMO T: (v_d, omega_d) -> (v, omega)
    2
    """
    args.optional(args.choice, "channel", channel, CHANNELS)
    closed, sampled = args.flag("closed", closed), args.flag("sampled", sampled)
    computation_delay = args.flag("computation_delay", computation_delay)
    args.choice("trim", trim, TRIM_KINDS)
    params = _case_parameters(case, actuator_lag)
    fmu = args.optional(args.path, "fmu", fmu, "a plant FMU file")
    import control as ct  # imports matplotlib: at the first call, not at help(nc)
    from .linear import pi_loop, plant_models  # python-control: at the first call, not at help(nc)
    pl = plant_models(params, trim, fmu=fmu, fd_check=False)
    loop = pi_loop(pl["velocity"], PIVelocityLoop(), sampled=sampled,
                   computation_delay=computation_delay)
    if channel is None:
        if closed:
            return loop.T
        L = loop.L
        return ct.ss(L.A, L.B, L.C, L.D, L.dt, inputs=["e_v", "e_omega"], outputs=["v", "omega"],
                     name="L")
    i = CHANNELS.index(channel)
    if closed:
        return _siso_tf(loop.T[i, i], f"T_{channel}", f"{channel}_d", channel)
    return _siso_tf(loop.channels[channel], f"L_{channel}", f"e_{channel}", channel)


def cascade_loop(controller="CKC", sampled=True, case="nominal", computation_delay=False, fmu=None):
    """The kinematic cascade on the circle, closed, as a python-control StateSpace.

    The error kinematics (18) linearised at p_e = 0 on the paper's circle, the outer law
    (CKC (56)-(57); RSMKC (58) with sgn replaced by its boundary layer (55)) and the PI inner
    loop on the FMU's velocity linearisation.

    Parameters
    ----------
    controller : {"CKC", "RSMKC"}
        The outer law (paper gains).
    sampled : bool
        ZOH-sampled plant and the discrete PI (T = 0.01 s), else continuous.
    case : {"nominal", "payload"}
        The plant (see ``inner_loop``).
    computation_delay : bool
        One sample of delay at the PI output.
    fmu : str or pathlib.Path or None
        Plant FMU (default: bundled).

    Returns
    -------
    control.StateSpace
        Inputs ``w_v``, ``w_omega`` (m/s, rad/s, added to the outer law's command), outputs
        ``x_e``, ``y_e`` (m), ``phi_e`` (rad), ``v``, ``omega`` (deviations from the circle);
        its slowest pole is the decay rate of the tracking error.

    Raises
    ------
    UserError
        A value out of its range or an unknown name (one line naming it); ``UserTypeError``
        (also a ``TypeError``) for a value of the wrong type.

    Examples
    --------
    >>> import control as ct
    >>> import nwmr_cosim as nc
    >>> sys = nc.cascade_loop("RSMKC", sampled=False)
    >>> sys.output_labels[:3], bool(max(ct.poles(sys).real) < 0)
    (['x_e', 'y_e', 'phi_e'], True)
    """
    args.choice("controller", controller, tuple(OUTER_LAWS))
    sampled = args.flag("sampled", sampled)
    computation_delay = args.flag("computation_delay", computation_delay)
    params = _case_parameters(case, 0.0)
    fmu = args.optional(args.path, "fmu", fmu, "a plant FMU file")
    from .cascade_model import cascade  # python-control: at the first call, not at help(nc)
    return cascade(OUTER_LAWS[controller](), sampled=sampled, computation_delay=computation_delay,
                   parameters=params, fmu=fmu).closed_loop


def loop_margins(L, epsw=EPSW):
    """Gain, phase and delay margins of a SISO loop transfer, as plain numbers.

    python-control's ``stability_margins`` with every crossing checked on the frequency
    response, the Nyquist-frequency phase crossing of sampled loops added, and crossings below
    ``epsw`` ignored (the sampled double integrator's spurious one at DC).

    Parameters
    ----------
    L : control.LTI
        A SISO loop transfer, continuous or discrete (e.g. ``nc.inner_loop()``).
    epsw : float
        Crossings below this frequency, rad/s, are ignored; > 0.

    Returns
    -------
    dict
        ``pm_deg`` (smallest phase margin, deg) at ``w_gc`` (gain crossover, rad/s), ``gm``
        (gain increase tolerated, > 1; None: infinite) and ``gm_db`` at ``w_pc`` (rad/s),
        ``gm_lower`` / ``gm_lower_db`` / ``w_pc_lower`` (gain decrease tolerated, < 1, when
        the open loop is unstable; None otherwise), ``delay_margin_s`` (s) and ``ms``
        (sensitivity peak): floats or None, as in analysis.json.

    Raises
    ------
    UserError
        L is not SISO, or epsw is not > 0; ``UserTypeError`` (also a ``TypeError``) when L is
        not a python-control system or epsw not a number.

    Examples
    --------
    >>> import control as ct
    >>> import nwmr_cosim as nc
    >>> m = nc.loop_margins(ct.tf([30, 250], [1, 0, 0]))     # integrator + PI (59)
    >>> round(m["pm_deg"], 2), round(m["w_gc"], 2), m["gm"]
    (74.98, 31.06, None)
    """
    epsw = args.real("epsw", epsw, 0.0, lo_open=True, unit="rad/s")
    import control as ct  # imports matplotlib: at the first call, not at help(nc)
    if not isinstance(L, ct.LTI) or isinstance(L, ct.FrequencyResponseData):
        raise UserTypeError(f"{args.arg('L')} = {type(L).__name__} is not a python-control system; "
                            "allowed: a SISO control.TransferFunction or control.StateSpace")
    if (L.ninputs, L.noutputs) != (1, 1):
        raise UserError(f"{args.arg('L')} has {L.ninputs} inputs and {L.noutputs} outputs; allowed: "
                        "SISO (1, 1): pick a channel, e.g. nc.inner_loop('v')")
    from .linear import margins  # python-control: at the first call, not at help(nc)
    return margins(L, epsw)
