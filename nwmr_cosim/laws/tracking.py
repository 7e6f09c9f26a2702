"""The paper's tracking-error model, shared by CSMDC and AFNTSMDC (and the error of CKC/RSMKC).

Equations (numbers of ../shared/paper.txt):

    p_e = R(phi) (p_r - p),  phi_e wrapped to (-pi, pi]                        (14)
    p_e' = F + G z                                                           (18)
    F = [v_r cos phi_e, v_r sin phi_e, omega_r],  G = [[-1, y_e], [0, -x_e], [0, -1]]   (19)
    p_e'' = F' + G' z + G z'                                                 (20)
    xi = [x_e, phi_e + w(x_e) atan(y_e)],  w(x_e) = rho / (|x_e| + rho)      (22)
    xi' = H p_e'                                                             (23)
    H = d xi / d p_e  (2x3; the paper prints it 2x2)                         (24)
      = [[1, 0, 0],
         [-rho sgn(x_e) atan(y_e) / (|x_e| + rho)^2,  rho / ((|x_e| + rho)(1 + y_e^2)),  1]]

and the time derivatives, all exact along a trajectory with x_e != 0 (|x_e| is not
differentiable at 0; there sgn(0) = 0 is used, a set of measure zero along a trajectory):

    F' = [dv_r cos phi_e - v_r sin phi_e phi_e', dv_r sin phi_e + v_r cos phi_e phi_e', domega_r]
    G' = [[0, y_e'], [0, -x_e'], [0, 0]]
    H'_21 = -rho sgn(x_e) y_e' / ((1 + y_e^2)(|x_e| + rho)^2) + 2 rho atan(y_e) x_e' / (|x_e| + rho)^3
    H'_22 = -rho sgn(x_e) x_e' / ((|x_e| + rho)^2 (1 + y_e^2)) - 2 rho y_e y_e' / ((|x_e| + rho)(1 + y_e^2)^2)
    (H'_1j = H'_23 = 0)

Matrices are returned as tuples of row tuples of floats; the controllers use ``error_terms``,
which evaluates everything one step needs in closed form with Python floats (no numpy: a
controller call must stay far below 50 us). Units: m, rad, s throughout.

Examples
--------
>>> from nwmr_cosim.laws.tracking import tracking_error
>>> tracking_error(0.0, 0.0, 0.0, 1.0, 2.0, 0.5)   # x_e (m), y_e (m), phi_e (rad) of (14)
(1.0, 2.0, 0.5)
"""

from __future__ import annotations

from ..core.ops import FLOAT, sgn, wrap_angle

__all__ = ["wrap_angle", "sgn", "tracking_error", "F_vec", "G_mat", "H_mat", "xi_vec",
           "pe_dot", "xi_dot", "F_dot", "G_dot", "H_dot", "ErrorTerms", "error_terms"]


def tracking_error(x, y, phi, xr, yr, phir, o=FLOAT):
    """(14): (x_e, y_e, phi_e) in the robot frame (m, m, rad), phi_e wrapped to (-pi, pi].

    o: the ops namespace (FLOAT, NUMPY for arrays, SX for tracing).
    """
    c, s = o.cos(phi), o.sin(phi)
    dx, dy = xr - x, yr - y
    return (c * dx + s * dy, -s * dx + c * dy, o.wrap(phir - phi))


def F_vec(phie, vr, wr, o=FLOAT):
    """(19) F (m/s, m/s, rad/s)."""
    return (vr * o.cos(phie), vr * o.sin(phie), wr)


def G_mat(xe, ye):
    """(19) G, 3x2."""
    return ((-1.0, ye), (0.0, -xe), (0.0, -1.0))


def pe_dot(xe, ye, phie, v, omega, vr, wr, o=FLOAT):
    """(18) p_e' = F + G z (m/s, m/s, rad/s)."""
    return (vr * o.cos(phie) - v + ye * omega, vr * o.sin(phie) - xe * omega, wr - omega)


def xi_vec(xe, ye, phie, rho, o=FLOAT):
    """(22) xi (m, rad)."""
    return (xe, phie + rho / (abs(xe) + rho) * o.atan(ye))


def H_mat(xe, ye, rho, o=FLOAT):
    """(24) H = d xi / d p_e, 2x3."""
    a = abs(xe) + rho
    return ((1.0, 0.0, 0.0),
            (-rho * o.sgn(xe) * o.atan(ye) / (a * a), rho / (a * (1.0 + ye * ye)), 1.0))


def xi_dot(xe, ye, rho, dpe, o=FLOAT):
    """(23) xi' = H p_e' (m/s, rad/s)."""
    H = H_mat(xe, ye, rho, o)[1]
    return (dpe[0], H[0] * dpe[0] + H[1] * dpe[1] + dpe[2])


def F_dot(phie, dphie, vr, wr, dvr, dwr, o=FLOAT):
    """Time derivative of F (m/s^2, m/s^2, rad/s^2)."""
    c, s = o.cos(phie), o.sin(phie)
    return (dvr * c - vr * s * dphie, dvr * s + vr * c * dphie, dwr)


def G_dot(dxe, dye):
    """Time derivative of G, 3x2 (1/s... entries are rates of x_e, y_e in m/s)."""
    return ((0.0, dye), (0.0, -dxe), (0.0, 0.0))


def H_dot(xe, ye, dxe, dye, rho, o=FLOAT):
    """Time derivative of H, 2x3."""
    a = abs(xe) + rho
    q = 1.0 + ye * ye
    sx = o.sgn(xe)
    h21 = -rho * sx * dye / (q * a * a) + 2.0 * rho * o.atan(ye) * dxe / (a * a * a)
    h22 = -rho * sx * dxe / (a * a * q) - 2.0 * rho * ye * dye / (a * q * q)
    return ((0.0, 0.0, 0.0), (h21, h22, 0.0))


class ErrorTerms:
    """Everything of the error model one controller step needs (see ``error_terms``).

    Attributes (SI): xe, ye, phie (14); dxe, dye, dphie (18); xi1, xi2 (22); dxi1, dxi2 (23);
    h21, h22 (H row 2; row 1 is [1, 0, 0], H_23 = 1); a11, a12, a21, a22 = H G (2x2);
    d1, d2 = H' p_e' + H (F' + G' z), the drift of xi'' in (26) with delta = 0 and tau = 0.
    """

    __slots__ = ("xe", "ye", "phie", "dxe", "dye", "dphie", "xi1", "xi2", "dxi1", "dxi2",
                 "h21", "h22", "a11", "a12", "a21", "a22", "d1", "d2")


def error_terms(x, y, phi, v, omega, ref, rho, o=FLOAT):
    """Evaluate (14), (18)-(19), (22)-(26) at one sample.

    x, y (m), phi (rad), v (m/s), omega (rad/s): measured posture and velocity;
    ref: RefSample; rho: the weight of (22), 0 < rho < 1; o: ops namespace (FLOAT, SX).
    Returns ErrorTerms.
    """
    e = ErrorTerms()
    xe, ye, phie = tracking_error(x, y, phi, ref.x, ref.y, ref.phi, o)
    vr, wr = ref.v, ref.omega
    ce, se = o.cos(phie), o.sin(phie)
    # (18)
    dxe = vr * ce - v + ye * omega
    dye = vr * se - xe * omega
    dphie = wr - omega
    # (22)-(24)
    a = abs(xe) + rho
    q = 1.0 + ye * ye
    at = o.atan(ye)
    sx = o.sgn(xe)
    h21 = -rho * sx * at / (a * a)
    h22 = rho / (a * q)
    # H' (row 2 only; row 1 is constant)
    hd21 = -rho * sx * dye / (q * a * a) + 2.0 * rho * at * dxe / (a * a * a)
    hd22 = -rho * sx * dxe / (a * a * q) - 2.0 * rho * ye * dye / (a * q * q)
    # F' + G' z
    fd1 = ref.dv * ce - vr * se * dphie + dye * omega
    fd2 = ref.dv * se + vr * ce * dphie - dxe * omega
    fd3 = ref.domega
    e.xe, e.ye, e.phie = xe, ye, phie
    e.dxe, e.dye, e.dphie = dxe, dye, dphie
    e.xi1 = xe
    e.xi2 = phie + rho / a * at
    e.dxi1 = dxe
    e.dxi2 = h21 * dxe + h22 * dye + dphie
    e.h21, e.h22 = h21, h22
    # H G with G = [[-1, ye], [0, -xe], [0, -1]]
    e.a11, e.a12 = -1.0, ye
    e.a21, e.a22 = -h21, h21 * ye - h22 * xe - 1.0
    # H' p_e' + H (F' + G' z)
    e.d1 = fd1
    e.d2 = hd21 * dxe + hd22 * dye + h21 * fd1 + h22 * fd2 + fd3
    return e
