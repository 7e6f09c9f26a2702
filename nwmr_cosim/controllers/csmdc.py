"""CSMDC: conventional sliding mode dynamic control, Sect. 4.1.

Implements (error model from laws/tracking.py: (14), (18)-(19), (22)-(26)):

    s_csm  = lambda_c xi + xi'                                                       (60)
    tau_eq2 = -(H G M0^-1 B)^-1 (lambda_c xi' + H' p_e' + H (F' + G' z))             (60)
    tau_r2  = -(H G M0^-1 B)^-1 K_c sgn(s_csm)                                       (60)
    tau_2   = tau_eq2 + tau_r2                                                       (60)

with xi from (22) (rho = 0.8, the value of Sect. 3.3), K_c = diag(21, 16), lambda_c = diag(3, 4).
On the nominal model with delta = 0 this gives s_csm' = -K_c sgn(s_csm).

Reading of the printed equation and choices:
* "V" in tau_eq2 is the velocity vector z (the printed H(F' + G' V) is (26)'s H(F' + G' z)).
* sgn: by default (``switching="sat"``) replaced by the boundary layer (55) with the same
  thickness varrho = (0.04, 0.04) the paper uses for AFNTSMDC (Remark 3), so that the two
  dynamic sliding-mode controllers are compared on the same footing. Note that with
  K_c / varrho * T = 5.25 > 2 the discrete-time loop inside the layer is not contractive, so
  at 100 Hz the layer reduces but does not remove chattering. ``switching="sgn"`` is the
  literal (60).
* (H G M0^-1 B)^-1 = B^-1 M0 (H G)^-1 is evaluated in closed form (2x2); det(HG) = 1 + H_22 x_e
  is never zero for 0 < rho < 1 (Remark 1, (52)).
"""

from __future__ import annotations

from ..laws.tracking import error_terms
from .base import COMMON_RANGES, ControllerBase, Range, check_choice, positive

__all__ = ["CSMDC"]


class CSMDC(ControllerBase):
    """CSMDC (60). step(t, x, y, phi, v, omega, ref) -> (tau_R, tau_L) in N.m."""

    name = "CSMDC"
    PARAMS = ("kc", "lambda_c", "rho", "switching", "varrho", "m0", "I0", "r", "b", "period")
    DIAGNOSTICS = ("xe", "ye", "phie", "xi1", "xi2", "dxi1", "dxi2", "s1", "s2",
                   "tau_eq_R", "tau_eq_L", "tau_r_R", "tau_r_L", "det")
    SWITCHING = ("sat", "sgn")
    RANGES = {"kc": positive(2), "lambda_c": positive(2), "rho": Range(None, 0.0, 1.0),
              "varrho": positive(2), **COMMON_RANGES}

    def __init__(self, kc=(21.0, 16.0), lambda_c=(3.0, 4.0), rho=0.8, switching="sat",
                 varrho=(0.04, 0.04), m0=4.5, I0=0.56, r=0.042, b=0.186, period=0.01):
        self._init_common(m0, I0, r, b, period)
        self.kc = self._check("kc", kc)
        self.lambda_c = self._check("lambda_c", lambda_c)
        self.rho = self._check("rho", rho)
        self.switching = check_choice("switching", switching, self.SWITCHING)
        self.varrho = self._check("varrho", varrho)

    def step(self, t, x, y, phi, v, omega, ref):
        o = self.ops
        e = error_terms(x, y, phi, v, omega, ref, self.rho, o)
        lc1, lc2 = self.lambda_c
        s1 = lc1 * e.xi1 + e.dxi1
        s2 = lc2 * e.xi2 + e.dxi2
        if self.switching == "sat":
            l1, l2 = o.sat(s1, self.varrho[0]), o.sat(s2, self.varrho[1])
        else:
            l1, l2 = o.sgn(s1), o.sgn(s2)
        q1 = lc1 * e.dxi1 + e.d1
        q2 = lc2 * e.dxi2 + e.d2
        k1, k2 = self.kc
        w1, w2 = k1 * l1, k2 * l2
        a11, a12, a21, a22 = e.a11, e.a12, e.a21, e.a22
        det = a11 * a22 - a12 * a21
        # accelerations a = -(HG)^-1 (.), then tau = B^-1 M0 a
        ae1 = -(a22 * q1 - a12 * q2) / det
        ae2 = -(-a21 * q1 + a11 * q2) / det
        ar1 = -(a22 * w1 - a12 * w2) / det
        ar2 = -(-a21 * w1 + a11 * w2) / det
        m0, I0, r, b = self.m0, self.I0, self.r, self.b
        fe, ne = m0 * ae1, I0 * ae2 / b
        fr, nr = m0 * ar1, I0 * ar2 / b
        teR, teL = 0.5 * r * (fe + ne), 0.5 * r * (fe - ne)
        trR, trL = 0.5 * r * (fr + nr), 0.5 * r * (fr - nr)
        self._last = (e.xe, e.ye, e.phie, e.xi1, e.xi2, e.dxi1, e.dxi2, s1, s2,
                      teR, teL, trR, trL, det * (-2.0 * b / (r * r * m0 * I0)))
        return teR + trR, teL + trL
