"""Small SampledModels built with CasADi for the native-FMU tests (no controller knowledge):
a discrete integrator with a tunable gain, a bounded parameter and an integer choice, and a
source y = A sin(w t) with a time grid."""

import casadi as ca

from fmu_build.sampled import Param, Port, SampledModel

PERIOD = 0.01


def integrator():
    """x_{n+1} = x_n + T k u_n (sign flipped when flip = 1); y_n = (x_n, k u_n)."""
    t, u, p, x = ca.SX.sym("t"), ca.SX.sym("u", 1), ca.SX.sym("p", 4), ca.SX.sym("x", 1)
    k, x_start, flip, T = p[0], p[1], p[2], p[3]
    sign = ca.if_else(flip > 0.5, -1.0, 1.0)
    step = ca.Function("integrator_step", [t, u, p, x], [ca.vertcat(x[0], k * u[0]), x + sign * T * k * u])
    init = ca.Function("integrator_init", [p], [p[1]])
    return SampledModel(
        model_identifier="Test_Integrator", description="discrete integrator (test model)", kind="sampled",
        period=PERIOD,
        inputs=(Port("u", "m/s", "rate"),),
        outputs=(Port("y", "m", "integral"), Port("ku", "m/s", "gain times input")),
        parameters=(Param("k", "1", "gain", 2.0, lo=0.0, hi=10.0, lo_open=True, hi_open=False),
                    Param("x_start", "m", "initial state", 0.5, tunable=False),
                    Param("flip", "1", "0: integrate, 1: integrate -u", 0, lo=0, hi=1, tunable=False, integer=True),
                    Param("T", "s", "sample period", PERIOD, lo=0.0, lo_open=True, tunable=False)),
        states=("x",), init=init, step=step, stop_time=1.0)


def sine():
    """y = A sin(w t) and its derivative, at the FMU's time (a source)."""
    t, u, p, x = ca.SX.sym("t"), ca.SX.sym("u", 0), ca.SX.sym("p", 3), ca.SX.sym("x", 0)
    A, w = p[0], p[1]
    step = ca.Function("sine_step", [t, u, p, x], [ca.vertcat(A * ca.sin(w * t), A * w * ca.cos(w * t)), x])
    init = ca.Function("sine_init", [p], [ca.SX(0, 1)])
    return SampledModel(
        model_identifier="Test_Sine", description="y = A sin(w t) (test model)", kind="source", period=PERIOD,
        inputs=(), outputs=(Port("y", "m", "A sin(w t)"), Port("dy", "m/s", "A w cos(w t)")),
        parameters=(Param("A", "m", "amplitude", 1.5, lo=0.0),
                    Param("w", "rad/s", "angular frequency", 3.0, lo=0.0, lo_open=True, tunable=False),
                    Param("time_grid", "s", "grid the output times snap to (0: off)", PERIOD, lo=0.0, tunable=False)),
        states=(), init=init, step=step, stop_time=2.0, time_grid="time_grid")
