"""AFNTSMDC: adaptive fast nonsingular terminal sliding mode dynamic control, Sect. 3.

Implements (error model from laws/tracking.py: (14), (18)-(19), (22)-(26)):

    s = xi' + alpha xi + beta sig(xi)^gamma                                           (27)
    s' = H' p_e' + H (F' + G' z + G M0^-1 (B tau - delta)) + alpha xi'
         + beta gamma |xi|^(gamma-1) xi'                                              (30)
    tau_eq = -(H G M0^-1 B)^-1 (H' p_e' + H (F' + G' z) + alpha xi'
                                + beta gamma |xi|^(gamma-1) xi')                      (31)*
    tau_r  = -(H G M0^-1 B)^-1 (K1 s + K2 sig(s)^mu + L C_hat)                        (32)*
    L = diag(sat(s_1), sat(s_2))   (sat of (55), thickness varrho, instead of sgn)    (33), (55)
    C_hat = [c1 + c3 |v|, c2 + c4 |omega|]                                            (34)
    K1 = diag(k1, k2), K2 = diag(k3, k4)                                              (35)-(36)
    c_hat' by (37)-(38) with the dead zone (53)-(54), |s_i| <= epsilon freezes the pair
    tau = tau_eq + tau_r                                                              (39)

Sect. 3.3 values: alpha = diag(7, 7), beta = diag(7, 6), gamma = 1.67, rho = 0.8,
K1 = diag(9, 4), K2 = diag(15, 5), mu = 0.8, c_hat(0) = (14, 14, 8, 6),
zeta = (0.3, 0.4, 0.4, 0.5), epsilon = 0.05, varrho = (0.04, 0.04).

(*) Deviations from the printed paper (see docs/controllers.md):
1. (31): the closing parenthesis is misplaced in print; alpha xi' + beta gamma |xi|^(gamma-1) xi'
   belong inside the bracket multiplied by -(H G M0^-1 B)^-1, which is what s' = 0 in (30)
   requires. Not selectable (the printed form is dimensionally inconsistent: it adds m/s^2
   to N.m).
2. (32): the printed robust term -B^-1 M0 L C_hat enters (30) as -H G L C_hat, and H G is
   close to -I near the origin, so it pushes s away from zero (s_i s_i' > 0): a literal
   implementation diverges. Default ``robust_term="corrected"`` puts L C_hat inside the
   bracket, so the nominal closed loop is s' = -K1 s - K2 sig(s)^mu - L C_hat.
   ``robust_term="literal"`` gives the printed form (and (42)'s closed loop).
3. (33): sgn replaced by sat (55) as Remark 3 prescribes (``switching="sat"``, default);
   ``switching="sgn"`` is the literal (33).
4. H in (24) is 2x3 (d xi / d p_e), printed 2x2.

Discrete time (period T = 0.01 s): the torque at step k uses c_hat[k]; after it the estimate is
advanced by forward Euler, c_hat[k+1] = c_hat[k] + T c_hat'(s[k], v[k], omega[k]), with the dead
zone evaluated at s[k]. c_hat[0] = c_hat0; diagnostics report the c_hat used at the step.
"""

from __future__ import annotations

from ..laws.tracking import error_terms
from .base import (
    COMMON_RANGES,
    ControllerBase,
    Range,
    check_choice,
    nonnegative,
    positive,
)

__all__ = ["AFNTSMDC"]


class AFNTSMDC(ControllerBase):
    """AFNTSMDC (27)-(39), (53)-(55). step(t, x, y, phi, v, omega, ref) -> (tau_R, tau_L) N.m."""

    name = "AFNTSMDC"
    PARAMS = ("alpha", "beta", "gamma", "rho", "K1", "K2", "mu", "c_hat0", "zeta", "epsilon",
              "varrho", "robust_term", "switching", "m0", "I0", "r", "b", "period")
    DIAGNOSTICS = ("xe", "ye", "phie", "xi1", "xi2", "dxi1", "dxi2", "s1", "s2",
                   "c_hat1", "c_hat2", "c_hat3", "c_hat4",
                   "tau_eq_R", "tau_eq_L", "tau_r_R", "tau_r_L", "det", "adapt1", "adapt2")
    ROBUST_TERMS = ("corrected", "literal")
    SWITCHING = ("sat", "sgn")
    RANGES = {"alpha": positive(2), "beta": positive(2), "gamma": Range(None, 1.0, 2.0),
              "rho": Range(None, 0.0, 1.0), "K1": positive(2), "K2": positive(2),
              "mu": Range(None, 0.0, 1.0), "c_hat0": nonnegative(4), "zeta": nonnegative(4),
              "epsilon": nonnegative(), "varrho": positive(2), **COMMON_RANGES}
    STATE_VARS = ("c_hat1", "c_hat2", "c_hat3", "c_hat4")

    def __init__(self, alpha=(7.0, 7.0), beta=(7.0, 6.0), gamma=1.67, rho=0.8,
                 K1=(9.0, 4.0), K2=(15.0, 5.0), mu=0.8, c_hat0=(14.0, 14.0, 8.0, 6.0),
                 zeta=(0.3, 0.4, 0.4, 0.5), epsilon=0.05, varrho=(0.04, 0.04),
                 robust_term="corrected", switching="sat",
                 m0=4.5, I0=0.56, r=0.042, b=0.186, period=0.01):
        self._init_common(m0, I0, r, b, period)
        for name, value in (("alpha", alpha), ("beta", beta), ("gamma", gamma), ("rho", rho),
                            ("K1", K1), ("K2", K2), ("mu", mu), ("c_hat0", c_hat0),
                            ("zeta", zeta), ("epsilon", epsilon), ("varrho", varrho)):
            setattr(self, name, self._check(name, value))
        self.robust_term = check_choice("robust_term", robust_term, self.ROBUST_TERMS)
        self.switching = check_choice("switching", switching, self.SWITCHING)
        self._reset_state()

    STATE = ("c_hat",)

    def _reset_state(self):
        self.c_hat = list(self.c_hat0)

    def get_x(self):
        return list(self.c_hat)

    def set_x(self, xs):
        self.c_hat = list(xs)

    def step(self, t, x, y, phi, v, omega, ref):
        o = self.ops
        sig = o.sig
        e = error_terms(x, y, phi, v, omega, ref, self.rho, o)
        al1, al2 = self.alpha
        be1, be2 = self.beta
        g = self.gamma
        x1, x2, dx1, dx2 = e.xi1, e.xi2, e.dxi1, e.dxi2
        # (27)
        s1 = dx1 + al1 * x1 + be1 * sig(x1, g)
        s2 = dx2 + al2 * x2 + be2 * sig(x2, g)
        # bracket of (31), corrected parenthesis
        q1 = e.d1 + al1 * dx1 + be1 * g * abs(x1) ** (g - 1.0) * dx1
        q2 = e.d2 + al2 * dx2 + be2 * g * abs(x2) ** (g - 1.0) * dx2
        # reaching part of (32)
        mu = self.mu
        w1 = self.K1[0] * s1 + self.K2[0] * sig(s1, mu)
        w2 = self.K1[1] * s2 + self.K2[1] * sig(s2, mu)
        if self.switching == "sat":
            l1, l2 = o.sat(s1, self.varrho[0]), o.sat(s2, self.varrho[1])
        else:
            l1, l2 = o.sgn(s1), o.sgn(s2)
        c1, c2, c3, c4 = self.c_hat
        av, aw = abs(v), abs(omega)
        lc1 = l1 * (c1 + c3 * av)      # (33)-(34): L C_hat
        lc2 = l2 * (c2 + c4 * aw)
        a11, a12, a21, a22 = e.a11, e.a12, e.a21, e.a22
        det = a11 * a22 - a12 * a21
        # tau = -(H G M0^-1 B)^-1 q = B^-1 M0 a with a = -(H G)^-1 q
        ae1 = -(a22 * q1 - a12 * q2) / det
        ae2 = -(a11 * q2 - a21 * q1) / det
        if self.robust_term == "corrected":
            w1 += lc1
            w2 += lc2
            ar1 = -(a22 * w1 - a12 * w2) / det
            ar2 = -(a11 * w2 - a21 * w1) / det
        else:
            # printed (32): -B^-1 M0 L C_hat outside the (H G)^-1
            ar1 = -(a22 * w1 - a12 * w2) / det - lc1
            ar2 = -(a11 * w2 - a21 * w1) / det - lc2
        m0, I0, r, b = self.m0, self.I0, self.r, self.b
        fe, ne = m0 * ae1, I0 * ae2 / b
        fr, nr = m0 * ar1, I0 * ar2 / b
        teR, teL = 0.5 * r * (fe + ne), 0.5 * r * (fe - ne)
        trR, trL = 0.5 * r * (fr + nr), 0.5 * r * (fr - nr)
        # (37)-(38) with the dead zone (53)-(54), forward Euler
        T = self.period
        z = self.zeta
        # indicator 1.0 * (cond): 1.0 / 0.0 on floats, a 0/1 expression when traced; the
        # increment times 1.0 or 0.0 is exact, so this equals the branch bit for bit
        as1, as2 = abs(s1), abs(s2)
        ad1, ad2 = 1.0 * (as1 > self.epsilon), 1.0 * (as2 > self.epsilon)
        self.c_hat = [c1 + T * z[0] * as1 * ad1, c2 + T * z[1] * as2 * ad2,
                      c3 + T * z[2] * av * as1 * ad1, c4 + T * z[3] * aw * as2 * ad2]
        self._last = (e.xe, e.ye, e.phie, x1, x2, dx1, dx2, s1, s2, c1, c2, c3, c4,
                      teR, teL, trR, trL, det * (-2.0 * b / (r * r * m0 * I0)), ad1, ad2)
        return teR + trR, teL + trL
