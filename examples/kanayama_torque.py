"""A user's own controller written against the ops layer, so it runs in the Python master AND
traces to C for a native FMU (``nwmr_cosim.export.codegen.controller_model(KanayamaTorque)``).

Law (Kanayama et al. 1990 kinematic law + a direct computed-torque velocity loop; not one of
the paper's controllers):

    v_d     = v_r cos phi_e + k_x x_e
    omega_d = omega_r + v_r (k_y y_e + k_phi sin phi_e)
    a       = z_d' + k_z (z_d - z)           z = [v, omega], z_d' by a backward difference
    tau     = B^-1 M0 a                      (nominal computed torque, controllers.base)

The backward difference needs the previous z_d: that is the discrete state
(STATE_VARS = started, v_d_prev, omega_d_prev), carried between samples and kept through a
gain change. At the first sample (started = 0) the feed-forward is 0: a data-dependent
branch, written with ``o.where``.

What makes a controller traceable (docs/controllers.md):
* math through ``o = self.ops`` (sin, cos, where, sat, ...), never ``math.*`` or ``if`` on a
  signal; builtin ``abs`` and the arithmetic operators are fine;
* every constructor parameter stored under its own name, checked against the class's RANGES;
* state in get_x / set_x (flat, STATE_VARS order), reset in _reset_state;
* last internals in ``self._last`` (DIAGNOSTICS order).

Run it in the project's master like any controller:

    >>> import sys; sys.path.insert(0, "examples")
    >>> from kanayama_torque import KanayamaTorque
    >>> from nwmr_cosim.laws.trajectories import Circle
    >>> c = KanayamaTorque()
    >>> tau_R, tau_L = c.step(0.0, -0.1, -0.1, 0.0, 0.0, 0.0, Circle().sample(0.0))
"""

from nwmr_cosim.controllers.base import (COMMON_RANGES, ControllerBase, nominal_torques,
                                         positive)
from nwmr_cosim.laws.tracking import tracking_error


class KanayamaTorque(ControllerBase):
    """Kanayama kinematic law + computed-torque velocity loop. step(...) -> (tau_R, tau_L) N.m."""

    name = "KanayamaTorque"
    PARAMS = ("kx", "ky", "kphi", "kz", "m0", "I0", "r", "b", "period")
    DIAGNOSTICS = ("xe", "ye", "phie", "v_d", "omega_d", "a_v", "a_omega")
    RANGES = {"kx": positive(), "ky": positive(), "kphi": positive(), "kz": positive(),
              **COMMON_RANGES}
    STATE_VARS = ("started", "v_d_prev", "omega_d_prev")

    def __init__(self, kx=1.5, ky=6.0, kphi=3.0, kz=20.0, m0=4.5, I0=0.56, r=0.042, b=0.186,
                 period=0.01):
        self._init_common(m0, I0, r, b, period)
        for name, value in (("kx", kx), ("ky", ky), ("kphi", kphi), ("kz", kz)):
            setattr(self, name, self._check(name, value))
        self._reset_state()

    def _reset_state(self):
        self.started, self.v_d_prev, self.w_d_prev = 0.0, 0.0, 0.0

    def get_x(self):
        return [self.started, self.v_d_prev, self.w_d_prev]

    def set_x(self, xs):
        self.started, self.v_d_prev, self.w_d_prev = xs[0], xs[1], xs[2]

    def step(self, t, x, y, phi, v, omega, ref):
        o = self.ops
        xe, ye, phie = tracking_error(x, y, phi, ref.x, ref.y, ref.phi, o)
        vr = ref.v
        v_d = vr * o.cos(phie) + self.kx * xe
        w_d = ref.omega + vr * (self.ky * ye + self.kphi * o.sin(phie))
        T = self.period
        first = self.started < 0.5
        dv_ff = o.where(first, 0.0, (v_d - self.v_d_prev) / T)
        dw_ff = o.where(first, 0.0, (w_d - self.w_d_prev) / T)
        a1 = dv_ff + self.kz * (v_d - v)
        a2 = dw_ff + self.kz * (w_d - omega)
        self.started, self.v_d_prev, self.w_d_prev = 1.0, v_d, w_d
        self._last = (xe, ye, phie, v_d, w_d, a1, a2)
        return nominal_torques(a1, a2, self.m0, self.I0, self.r, self.b)
