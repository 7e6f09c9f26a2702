"""PI inner velocity loop (59) used under the kinematic controllers CKC and RSMKC.

    u = k_P z_e(T) + k_I int_0^T z_e dt,   z_e = z_d - z,   per channel (v and omega)   (59)

The paper does not say what u is. Here (default ``output="acceleration"``) u is the commanded
acceleration of z = [v, omega] (m/s^2, rad/s^2) and the wheel torques are the nominal computed
torque tau = B^-1 M0 u, so on the nominal model (11) each channel is z' = u: an integrator
under a PI, closed-loop characteristic s^2 + k_P s + k_I (k_P = 30, k_I = 250: poles at
-15 +/- 5j in continuous time, well damped). ``output="force"`` reads u as the generalised
force/torque [F (N), T (N.m)] and maps it by tau = B^-1 u (characteristic m0 s^2 + k_P s + k_I
for v, I0 s^2 + k_P s + k_I for omega).

Discrete time, period T = 0.01 s: the integral used at step k includes the error of step k
(rectangle rule, backward Euler on the integrator state):

    I_k = I_{k-1} + T z_e[k],   u_k = k_P z_e[k] + k_I I_k,   I_{-1} = 0

so U(z)/E(z) = ((k_P + k_I T) z - k_P) / (z - 1) (``discrete_tf``).
"""

from __future__ import annotations

from .base import (
    COMMON_RANGES,
    check_choice,
    check_param,
    nominal_torques,
    nonnegative,
    positive,
)

__all__ = ["PIVelocityLoop"]


class PIVelocityLoop:
    """Two decoupled discrete PI loops on v and omega, output mapped to wheel torques.

    kP (1/s), kI (1/s^2) per channel for output="acceleration" (N.s/m, N/m for "force"),
    period T (s), nominal m0 (kg), I0 (kg.m^2), r (m), b (m, half the wheel track).
    """

    OUTPUTS = ("acceleration", "force")
    RANGES = {"kP": positive(), "kI": nonnegative(), **COMMON_RANGES}

    def __init__(self, kP=30.0, kI=250.0, period=0.01, m0=4.5, I0=0.56, r=0.042, b=0.186,
                 output="acceleration"):
        rg = self.RANGES
        self.kP = check_param("kP", kP, rg["kP"])
        self.kI = check_param("kI", kI, rg["kI"])
        self.period = check_param("period", period, rg["period"])
        self.m0 = check_param("m0", m0, rg["m0"])
        self.I0 = check_param("I0", I0, rg["I0"])
        self.r = check_param("r", r, rg["r"])
        self.b = check_param("b", b, rg["b"])
        self.output = check_choice("pi_output", output, self.OUTPUTS)
        self.reset()

    def reset(self):
        self.int_v = 0.0     # m   (integral of the v error)
        self.int_w = 0.0     # rad (integral of the omega error)
        self.u1 = 0.0
        self.u2 = 0.0

    def get_state(self):
        """Integrators and last outputs as a dict (see ControllerBase.retuned)."""
        return {"int_v": self.int_v, "int_w": self.int_w, "u1": self.u1, "u2": self.u2}

    def set_state(self, state):
        self.int_v, self.int_w = state["int_v"], state["int_w"]
        self.u1, self.u2 = state["u1"], state["u2"]

    def discrete_tf(self):
        """(num, den) of U(z)/E(z) per channel, coefficients in descending powers of z."""
        T = self.period
        return [self.kP + self.kI * T, -self.kP], [1.0, -1.0]

    def step(self, v_d, w_d, v, w):
        """Wheel torques (tau_R, tau_L) in N.m from commanded (v_d, w_d) and measured (v, w)."""
        ev = v_d - v
        ew = w_d - w
        T = self.period
        self.int_v += T * ev
        self.int_w += T * ew
        u1 = self.kP * ev + self.kI * self.int_v
        u2 = self.kP * ew + self.kI * self.int_w
        self.u1, self.u2 = u1, u2
        if self.output == "acceleration":
            return nominal_torques(u1, u2, self.m0, self.I0, self.r, self.b)
        # force: tau = B^-1 [F, T]
        return nominal_torques(u1, u2, 1.0, 1.0, self.r, self.b)
