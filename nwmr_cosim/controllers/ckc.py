"""CKC: classic kinematic control [19] (Kanayama) + PI inner velocity loop.

Implements, Sect. 4.1:

    p_e (14), phi_e wrapped
    z_d = K_E p_e + K_D                                                     (56)
    K_E = [[k_e1, 0, 0], [0, v_r k_e2, 0]],  K_D = [v_r cos phi_e, v_r k_e3 sin phi_e + omega_r]   (57)
      i.e. v_d = k_e1 x_e + v_r cos phi_e,  omega_d = omega_r + v_r (k_e2 y_e + k_e3 sin phi_e)
    inner loop (59): see pi.py (u = commanded acceleration, tau = B^-1 M0 u)

Gains k_e1, k_e2, k_e3 = 1.7, 1.7, 1.5 (Sect. 4.1); PI k_P = 30, k_I = 250.
No deviation from the printed equations.
"""

from __future__ import annotations

from ..laws.tracking import tracking_error
from .base import COMMON_RANGES, ControllerBase, positive
from .pi import PIVelocityLoop

__all__ = ["CKC"]


class CKC(ControllerBase):
    """CKC (56)-(57) + PI (59). step(t, x, y, phi, v, omega, ref) -> (tau_R, tau_L) in N.m."""

    name = "CKC"
    PARAMS = ("ke1", "ke2", "ke3", "kP", "kI", "pi_output", "m0", "I0", "r", "b", "period")
    DIAGNOSTICS = ("xe", "ye", "phie", "v_d", "omega_d", "u1", "u2", "int_v", "int_omega")
    RANGES = {"ke1": positive(), "ke2": positive(), "ke3": positive(),
              **PIVelocityLoop.RANGES, **COMMON_RANGES}
    STATE_VARS = ("int_v", "int_omega")

    def __init__(self, ke1=1.7, ke2=1.7, ke3=1.5, kP=30.0, kI=250.0, pi_output="acceleration",
                 m0=4.5, I0=0.56, r=0.042, b=0.186, period=0.01):
        self._init_common(m0, I0, r, b, period)
        self.ke1 = self._check("ke1", ke1)
        self.ke2 = self._check("ke2", ke2)
        self.ke3 = self._check("ke3", ke3)
        self.pi = PIVelocityLoop(kP, kI, self.period, self.m0, self.I0, self.r, self.b, pi_output)
        self.kP, self.kI, self.pi_output = self.pi.kP, self.pi.kI, self.pi.output

    def _reset_state(self):
        self.pi.reset()

    def step(self, t, x, y, phi, v, omega, ref):
        o = self.ops
        xe, ye, phie = tracking_error(x, y, phi, ref.x, ref.y, ref.phi, o)     # (14)
        vr = ref.v
        v_d = self.ke1 * xe + vr * o.cos(phie)
        w_d = vr * self.ke2 * ye + vr * self.ke3 * o.sin(phie) + ref.omega
        pi = self.pi
        tau = pi.step(v_d, w_d, v, omega)
        self._last = (xe, ye, phie, v_d, w_d, pi.u1, pi.u2, pi.int_v, pi.int_w)
        return tau
