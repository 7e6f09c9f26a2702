"""RSMKC: robust sliding mode kinematic control [15] + PI inner velocity loop.

Implements, Sect. 4.1:

    p_e (14), phi_e wrapped
    s_r = [k_r1 phi_e + v_r atan(y_e), x_e]                                  (58)
    z_d = -B_r^-1 (A_r F_r + D_r + K_r sgn(s_r))                             (58)
    A_r = [[0, v_r/(1+y_e^2), k_r1], [1, 0, 0]],  B_r = [[0, -(k_r1 + v_r x_e/(1+y_e^2))], [-1, y_e]]
    F_r = [v_r cos phi_e, v_r sin phi_e, omega_r],  D_r = [v_r atan(y_e), 0],  K_r = diag(k_r2, k_r3)
    inner loop (59): see pi.py

With z = z_d, s_r' = A_r F_r + B_r z (+ dv_r atan y_e, which (58) omits) = -D_r - K_r sgn(s_r).
Gains k_r1, k_r2, k_r3 = 0.40, 0.02, 0.02; PI k_P = 30, k_I = 250.

Choices:
* sgn is kept literal by default (``switching="sgn"``): K_r is only 0.02 m/s / 0.02 rad/s, so
  the switching part of z_d is tiny and the PI loop filters it; ``switching="sat"`` uses the
  boundary layer (55) with thickness ``varrho`` instead.
* det B_r = -(k_r1 + v_r x_e / (1 + y_e^2)) vanishes at x_e = -k_r1 (1 + y_e^2) / v_r (about
  -0.95 m on the paper's circle): the singularity the paper attributes to kinematic SMC. The
  implementation keeps |det B_r| >= ``det_min`` (sign kept) so the output stays finite, and
  reports ``singular`` = 1 in the diagnostics of any step where the guard acted. Far from the
  singularity (all of the paper's experiments) the guard is inactive and (58) is literal.
"""

from __future__ import annotations

from ..laws.tracking import tracking_error
from .base import COMMON_RANGES, ControllerBase, check_choice, positive
from .pi import PIVelocityLoop

__all__ = ["RSMKC"]


class RSMKC(ControllerBase):
    """RSMKC (58) + PI (59). step(t, x, y, phi, v, omega, ref) -> (tau_R, tau_L) in N.m."""

    name = "RSMKC"
    PARAMS = ("kr1", "kr2", "kr3", "switching", "varrho", "det_min", "kP", "kI", "pi_output",
              "m0", "I0", "r", "b", "period")
    DIAGNOSTICS = ("xe", "ye", "phie", "s_r1", "s_r2", "v_d", "omega_d", "det_Br", "singular",
                   "u1", "u2", "int_v", "int_omega")
    SWITCHING = ("sgn", "sat")
    RANGES = {"kr1": positive(), "kr2": positive(), "kr3": positive(), "varrho": positive(2),
              "det_min": positive(), **PIVelocityLoop.RANGES, **COMMON_RANGES}
    STATE_VARS = ("int_v", "int_omega")

    def __init__(self, kr1=0.40, kr2=0.02, kr3=0.02, switching="sgn", varrho=(0.04, 0.04),
                 det_min=1e-3, kP=30.0, kI=250.0, pi_output="acceleration",
                 m0=4.5, I0=0.56, r=0.042, b=0.186, period=0.01):
        self._init_common(m0, I0, r, b, period)
        self.kr1 = self._check("kr1", kr1)
        self.kr2 = self._check("kr2", kr2)
        self.kr3 = self._check("kr3", kr3)
        self.switching = check_choice("switching", switching, self.SWITCHING)
        self.varrho = self._check("varrho", varrho)
        self.det_min = self._check("det_min", det_min)
        self.pi = PIVelocityLoop(kP, kI, self.period, self.m0, self.I0, self.r, self.b, pi_output)
        self.kP, self.kI, self.pi_output = self.pi.kP, self.pi.kI, self.pi.output

    def _reset_state(self):
        self.pi.reset()

    def step(self, t, x, y, phi, v, omega, ref):
        o = self.ops
        xe, ye, phie = tracking_error(x, y, phi, ref.x, ref.y, ref.phi, o)     # (14)
        vr, wr = ref.v, ref.omega
        kr1 = self.kr1
        q = 1.0 + ye * ye
        at = o.atan(ye)
        s1 = kr1 * phie + vr * at
        s2 = xe
        if self.switching == "sgn":
            l1, l2 = o.sgn(s1), o.sgn(s2)
        else:
            l1, l2 = o.sat(s1, self.varrho[0]), o.sat(s2, self.varrho[1])
        # w = A_r F_r + D_r + K_r sgn(s_r)
        w1 = vr / q * vr * o.sin(phie) + kr1 * wr + vr * at + self.kr2 * l1
        w2 = vr * o.cos(phie) + self.kr3 * l2
        # B_r = [[0, b12], [-1, ye]], B_r^-1 = [[ye, -b12], [1, 0]] / det, det = b12
        b12 = -(kr1 + vr * xe / q)
        # singularity guard: |det| >= det_min, sign kept (a primitive of the layer: one call)
        det, singular = o.guard(b12, self.det_min)
        v_d = -(ye * w1 - b12 * w2) / det
        w_d = -w1 / det
        pi = self.pi
        tau = pi.step(v_d, w_d, v, omega)
        self._last = (xe, ye, phie, s1, s2, v_d, w_d, b12, singular,
                      pi.u1, pi.u2, pi.int_v, pi.int_w)
        return tau
