"""Controllers and the error model against independent numpy references and finite differences.

The references here are written from the paper's matrices with numpy (rotation matrix for
(14), a numerical Jacobian of (22) for H, matrix products for (30)) and share no code with
nwmr_cosim.laws.tracking. s' is obtained by propagating the nominal model (11)+(4) with RK4 over
+-h under a held torque and differencing s, never from the controller's own formulas.
"""

import math
import pickle

import numpy as np
import pytest

from nwmr_cosim.laws import tracking as tk
from nwmr_cosim.controllers import (AFNTSMDC, CKC, CONTROLLERS, CSMDC, RSMKC, PIVelocityLoop,
                                    make_controller)
from nwmr_cosim.core.errors import UserError, UserTypeError
from nwmr_cosim.laws.trajectories import Circle, FigureEight

M0, I0, R, B = 4.5, 0.56, 0.042, 0.186
M0_MAT = np.diag([M0, I0])
B_MAT = np.array([[1.0, 1.0], [B, -B]]) / R


# ---------------------------------------------------------------- independent references

def np_wrap(a):
    w = math.atan2(math.sin(a), math.cos(a))
    return w if w != -math.pi else math.pi


def np_pe(p, pr):
    c, s = math.cos(p[2]), math.sin(p[2])
    Rm = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    e = Rm @ (np.asarray(pr, float) - np.asarray(p, float))
    e[2] = np_wrap(e[2])
    return e


def np_F(pe, vr, wr):
    return np.array([vr * math.cos(pe[2]), vr * math.sin(pe[2]), wr])


def np_G(pe):
    return np.array([[-1.0, pe[1]], [0.0, -pe[0]], [0.0, -1.0]])


def np_xi(pe, rho):
    return np.array([pe[0], pe[2] + rho / (abs(pe[0]) + rho) * math.atan(pe[1])])


def np_H(pe, rho, h=1e-6):
    """d xi / d p_e by central differences (2x3)."""
    J = np.zeros((2, 3))
    for j in range(3):
        d = np.zeros(3)
        d[j] = h
        J[:, j] = (np_xi(pe + d, rho) - np_xi(pe - d, rho)) / (2 * h)
    return J


def np_sig(x, a):
    return np.sign(x) * np.abs(x) ** a


def np_sat(x, layer):
    return np.where(np.abs(x) > layer, np.sign(x), x / np.asarray(layer))


def ref_tuple(ref):
    return np.array([ref.x, ref.y, ref.phi]), ref.v, ref.omega


def s_afnt(state, ref, alpha, beta, gamma, rho):
    """(27) from the state [x, y, phi, v, omega] and the reference."""
    pr, vr, wr = ref_tuple(ref)
    pe = np_pe(state[:3], pr)
    z = np.asarray(state[3:])
    dpe = np_F(pe, vr, wr) + np_G(pe) @ z
    xi = np_xi(pe, rho)
    dxi = np_H(pe, rho) @ dpe
    return dxi + np.asarray(alpha) * xi + np.asarray(beta) * np_sig(xi, gamma)


def s_csm(state, ref, lam, rho):
    pr, vr, wr = ref_tuple(ref)
    pe = np_pe(state[:3], pr)
    z = np.asarray(state[3:])
    dpe = np_F(pe, vr, wr) + np_G(pe) @ z
    return np.asarray(lam) * np_xi(pe, rho) + np_H(pe, rho) @ dpe


def nominal_rhs(state, tau, m=M0, I=I0, h=0.0):
    """(4) + (11) with delta = 0 (h = 0), or the plant with the h-terms of design.md."""
    x, y, phi, v, w = state
    F = (tau[0] + tau[1]) / R + m * h * w * w
    T = B * (tau[0] - tau[1]) / R - m * h * v * w
    return np.array([v * math.cos(phi), v * math.sin(phi), w, F / m, T / I])


def propagate(state, tau, dt, n=8, **kw):
    s = np.array(state, float)
    hh = dt / n
    for _ in range(n):
        k1 = nominal_rhs(s, tau, **kw)
        k2 = nominal_rhs(s + hh / 2 * k1, tau, **kw)
        k3 = nominal_rhs(s + hh / 2 * k2, tau, **kw)
        k4 = nominal_rhs(s + hh * k3, tau, **kw)
        s = s + hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return s


def sdot_fd(sfun, traj, t, state, tau, h=1e-5):
    """ds/dt along the nominal model under a held torque (central difference)."""
    sp = sfun(propagate(state, tau, h), traj.sample(t + h))
    sm = sfun(propagate(state, tau, -h), traj.sample(t - h))
    return (sp - sm) / (2 * h)


def random_states(traj, n, seed, pos=0.15, ang=0.3, dv=0.15, dw=0.4, t_max=20.0):
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        t = float(rng.uniform(0, t_max))
        ref = traj.sample(t)
        st = [ref.x + rng.uniform(-pos, pos), ref.y + rng.uniform(-pos, pos),
              ref.phi + rng.uniform(-ang, ang) + 2 * math.pi * rng.integers(-1, 2),
              ref.v + rng.uniform(-dv, dv), ref.omega + rng.uniform(-dw, dw)]
        pe = np_pe(st[:3], ref_tuple(ref)[0])
        if abs(pe[0]) < 1e-3:
            continue                    # |x_e| is not differentiable at 0
        out.append((t, st, ref))
    return out


TRAJS = [Circle(), FigureEight(size=0.8, omega=0.4)]


# ---------------------------------------------------------------- error model (14)-(26)

class RobotPath:
    """A robot obeying (4) with smooth random v(t), omega(t), near a reference."""

    def __init__(self, traj, seed):
        rng = np.random.default_rng(seed)
        self.traj = traj
        self.t0 = float(rng.uniform(0, 15))
        ref = traj.sample(self.t0)
        self.p0 = np.array([ref.x + rng.uniform(-.2, .2), ref.y + rng.uniform(-.2, .2),
                            ref.phi + rng.uniform(-.5, .5)])
        self.a = rng.uniform(-0.2, 0.2, 2)
        self.w = rng.uniform(0.5, 3.0, 2)
        self.c = rng.uniform(0, 2 * math.pi, 2)
        self.zbar = np.array([ref.v, ref.omega]) + rng.uniform(-0.1, 0.1, 2)

    def z(self, t):
        return self.zbar + self.a * np.sin(self.w * t + self.c)

    def zdot(self, t):
        return self.a * self.w * np.cos(self.w * t + self.c)

    def p(self, t, n=16):
        p = self.p0.copy()
        hh = (t - self.t0) / n
        tt = self.t0

        def f(tq, pq):
            v, w = self.z(tq)
            return np.array([v * math.cos(pq[2]), v * math.sin(pq[2]), w])
        for _ in range(n):
            k1 = f(tt, p)
            k2 = f(tt + hh / 2, p + hh / 2 * k1)
            k3 = f(tt + hh / 2, p + hh / 2 * k2)
            k4 = f(tt + hh, p + hh * k3)
            p = p + hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            tt += hh
        return p

    def quantities(self, t, rho):
        """Everything as plain arrays from nwmr_cosim.laws.tracking's small functions."""
        ref = self.traj.sample(t)
        p = self.p(t)
        v, w = self.z(t)
        pe = np.array(tk.tracking_error(p[0], p[1], p[2], ref.x, ref.y, ref.phi))
        dpe = np.array(tk.pe_dot(*pe, v, w, ref.v, ref.omega))
        return dict(
            ref=ref, p=p, z=np.array([v, w]), pe=pe, dpe=dpe,
            F=np.array(tk.F_vec(pe[2], ref.v, ref.omega)), G=np.array(tk.G_mat(pe[0], pe[1])),
            H=np.array(tk.H_mat(pe[0], pe[1], rho)), xi=np.array(tk.xi_vec(*pe, rho)),
            dxi=np.array(tk.xi_dot(pe[0], pe[1], rho, dpe)),
            Fd=np.array(tk.F_dot(pe[2], dpe[2], ref.v, ref.omega, ref.dv, ref.domega)),
            Gd=np.array(tk.G_dot(dpe[0], dpe[1])),
            Hd=np.array(tk.H_dot(pe[0], pe[1], dpe[0], dpe[1], rho)),
            terms=tk.error_terms(p[0], p[1], p[2], v, w, ref, rho))


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize("traj", TRAJS, ids=["circle", "figure_eight"])
def test_error_model_derivatives_by_central_differences(traj, seed):
    rho = 0.8
    path = RobotPath(traj, seed)
    t = path.t0
    h = 1e-5
    a, m, b = path.quantities(t - h, rho), path.quantities(t, rho), path.quantities(t + h, rho)
    if abs(m["pe"][0]) < 1e-3 or abs(m["pe"][2]) > 3.0:
        pytest.skip("too close to a non-differentiable point")

    def fd(key):
        return (b[key] - a[key]) / (2 * h)
    np.testing.assert_allclose(fd("pe"), m["dpe"], atol=1e-8)               # (18)
    np.testing.assert_allclose(fd("pe"), m["F"] + m["G"] @ m["z"], atol=1e-8)
    np.testing.assert_allclose(fd("F"), m["Fd"], atol=1e-8)                 # F'
    np.testing.assert_allclose(fd("G"), m["Gd"], atol=1e-8)                 # G'
    np.testing.assert_allclose(fd("H"), m["Hd"], atol=1e-7)                 # H'
    np.testing.assert_allclose(fd("xi"), m["dxi"], atol=1e-8)               # (23)
    # (20): p_e'' = F' + G' z + G z'
    zd = path.zdot(t)
    np.testing.assert_allclose(fd("dpe"), m["Fd"] + m["Gd"] @ m["z"] + m["G"] @ zd, atol=1e-7)
    # (25)-(26) via error_terms: xi'' = d + H G z'
    e = m["terms"]
    HG = np.array([[e.a11, e.a12], [e.a21, e.a22]])
    np.testing.assert_allclose(fd("dxi"), np.array([e.d1, e.d2]) + HG @ zd, atol=1e-7)


@pytest.mark.parametrize("seed", range(5))
def test_error_terms_agree_with_numpy_reference(seed):
    rho = 0.8
    for t, st, ref in random_states(FigureEight(), 20, seed):
        e = tk.error_terms(*st, ref, rho)
        pr, vr, wr = ref_tuple(ref)
        pe = np_pe(st[:3], pr)
        np.testing.assert_allclose([e.xe, e.ye, e.phie], pe, atol=1e-12)
        H = np_H(pe, rho)
        np.testing.assert_allclose(np.array(tk.H_mat(*pe[:2], rho)), H, atol=1e-8)
        assert H.shape == (2, 3)
        np.testing.assert_allclose([e.xi1, e.xi2], np_xi(pe, rho), atol=1e-12)
        dpe = np_F(pe, vr, wr) + np_G(pe) @ np.array(st[3:])
        np.testing.assert_allclose([e.dxi1, e.dxi2], H @ dpe, atol=1e-8)
        HG = H @ np_G(pe)
        np.testing.assert_allclose([[e.a11, e.a12], [e.a21, e.a22]], HG, atol=1e-8)


def test_wrap_angle():
    for a in np.linspace(-20, 20, 4001):
        w = tk.wrap_angle(a)
        assert -math.pi < w <= math.pi
        assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
        assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)
    assert tk.wrap_angle(math.pi) == math.pi
    assert tk.wrap_angle(-math.pi) == math.pi


# ---------------------------------------------------------------- (52)

def det52(xe, ye, rho, r=R, printed=False):
    """(52); the printed version has r where det(B) gives r^2."""
    rr = r if printed else r * r
    return -2 * B / (rr * M0 * I0) * (rho / ((abs(xe) + rho) * (1 + ye * ye)) * xe + 1)


def test_det_HGM0iB_equals_52():
    rng = np.random.default_rng(7)
    for _ in range(300):
        rho = float(rng.uniform(0.05, 0.95))
        pe = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-3, 3)])
        H = np_H(pe, rho)
        d = np.linalg.det(H @ np_G(pe) @ np.linalg.inv(M0_MAT) @ B_MAT)
        assert d == pytest.approx(det52(pe[0], pe[1], rho), rel=1e-7)
        # the printed (52) is off by the factor r (1/r^2 from det B is printed as 1/r)
        assert d == pytest.approx(det52(pe[0], pe[1], rho, printed=True) / R, rel=1e-7)


def test_det_52_from_controller_diagnostics():
    for t, st, ref in random_states(Circle(), 50, 3, pos=1.0):
        c = AFNTSMDC()
        c.step(t, *st, ref)
        d = c.diagnostics()
        assert d["det"] == pytest.approx(det52(d["xe"], d["ye"], 0.8), rel=1e-10)


def test_det_52_never_zero_for_rho_in_0_1():
    rng = np.random.default_rng(11)
    rho = rng.uniform(1e-3, 1 - 1e-3, 20000)
    xe = rng.uniform(-1e3, 1e3, 20000) * rng.choice([1e-3, 1, 1e3], 20000)
    ye = rng.uniform(-5, 5, 20000) * rng.choice([1e-3, 1, 1e2], 20000)
    factor = rho / ((np.abs(xe) + rho) * (1 + ye ** 2)) * xe + 1
    # rho x_e / (|x_e| + rho) lies in (-1, 1), 1 / (1 + y_e^2) in (0, 1]: factor > 0
    assert np.all(factor > 0)
    assert np.all(factor >= 1 - np.abs(xe) / (np.abs(xe) + rho) - 1e-15)


# ---------------------------------------------------------------- AFNTSMDC, (30)-(42)

AF = dict(alpha=(7.0, 7.0), beta=(7.0, 6.0), gamma=1.67, rho=0.8)


def sfun_af(state, ref):
    return s_afnt(state, ref, **AF)


@pytest.mark.parametrize("traj", TRAJS, ids=["circle", "figure_eight"])
def test_tau_eq_gives_sdot_zero(traj):
    """(30) with delta = 0 and tau = tau_eq (31, parenthesis corrected): s' = 0."""
    for t, st, ref in random_states(traj, 25, 21):
        c = AFNTSMDC()
        c.step(t, *st, ref)
        d = c.diagnostics()
        s = sfun_af(np.array(st), ref)
        assert (d["s1"], d["s2"]) == pytest.approx(tuple(s), abs=1e-8)
        sd = sdot_fd(sfun_af, traj, t, st, (d["tau_eq_R"], d["tau_eq_L"]))
        np.testing.assert_allclose(sd, 0.0, atol=2e-5)


def _robust(d, v, w, varrho=(0.04, 0.04)):
    L = np_sat(np.array([d["s1"], d["s2"]]), np.array(varrho))
    C = np.array([d["c_hat1"] + d["c_hat3"] * abs(v), d["c_hat2"] + d["c_hat4"] * abs(w)])
    return L * C


def _reaching(d, K1=(9.0, 4.0), K2=(15.0, 5.0), mu=0.8):
    s = np.array([d["s1"], d["s2"]])
    return -np.array(K1) * s - np.array(K2) * np_sig(s, mu)


@pytest.mark.parametrize("traj", TRAJS, ids=["circle", "figure_eight"])
def test_full_law_closed_loop_sdot(traj):
    """Nominal closed loop with the corrected (32): s' = -K1 s - K2 sig(s)^mu - L C_hat."""
    for t, st, ref in random_states(traj, 25, 22):
        c = AFNTSMDC()
        tau = c.step(t, *st, ref)
        d = c.diagnostics()
        sd = sdot_fd(sfun_af, traj, t, st, tau)
        expect = _reaching(d) - _robust(d, st[3], st[4])
        np.testing.assert_allclose(sd, expect, atol=5e-5)
        # reaching + robust is exactly what tau_r adds to tau_eq
        assert tau == pytest.approx((d["tau_eq_R"] + d["tau_r_R"], d["tau_eq_L"] + d["tau_r_L"]))


@pytest.mark.parametrize("traj", TRAJS, ids=["circle", "figure_eight"])
def test_literal_32_closed_loop_is_42(traj):
    """Printed (32): s' = -K1 s - K2 sig(s)^mu - H G L C_hat, as in (42) with delta = 0."""
    for t, st, ref in random_states(traj, 15, 23):
        c = AFNTSMDC(robust_term="literal")
        tau = c.step(t, *st, ref)
        d = c.diagnostics()
        pe = np_pe(st[:3], ref_tuple(ref)[0])
        HG = np_H(pe, 0.8) @ np_G(pe)
        sd = sdot_fd(sfun_af, traj, t, st, tau)
        np.testing.assert_allclose(sd, _reaching(d) - HG @ _robust(d, st[3], st[4]), atol=5e-5)


def _near_origin_states(traj, n, seed):
    """Small posture errors, velocity errors that put s outside the boundary layer."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        t = float(rng.uniform(0, 20))
        ref = traj.sample(t)
        st = [ref.x + rng.uniform(-0.002, 0.002), ref.y + rng.uniform(-0.002, 0.002),
              ref.phi + rng.uniform(-0.002, 0.002),
              ref.v + rng.choice([-1, 1]) * rng.uniform(0.1, 0.2),
              ref.omega + rng.choice([-1, 1]) * rng.uniform(0.1, 0.3)]
        out.append((t, st, ref))
    return out


@pytest.mark.parametrize("traj", TRAJS, ids=["circle", "figure_eight"])
def test_robust_term_sign_corrected_vs_literal(traj):
    n_literal_bad = 0
    for t, st, ref in _near_origin_states(traj, 30, 5):
        s = sfun_af(np.array(st), ref)
        assert np.all(np.abs(s) > 0.04)                 # outside the boundary layer
        good = AFNTSMDC()
        sd = sdot_fd(sfun_af, traj, t, st, good.step(t, *st, ref))
        assert np.all(s * sd < 0)                       # s_i s_i' < 0 for both i
        bad = AFNTSMDC(robust_term="literal")
        sd_l = sdot_fd(sfun_af, traj, t, st, bad.step(t, *st, ref))
        if np.all(s * sd_l > 0):
            n_literal_bad += 1                          # pushed away from s = 0
    assert n_literal_bad == 30


def test_dead_zone_freezes_and_integrates():
    traj = Circle()
    t = 1.3
    ref = traj.sample(t)
    on = [ref.x, ref.y, ref.phi]
    c = AFNTSMDC()
    T = c.period
    zeta = (0.3, 0.4, 0.4, 0.5)
    # on the reference, s1 = v_r - v, s2 = omega_r - omega (p_e = 0): both inside eps = 0.05
    for dv, dw in [(0.0, 0.0), (0.045, -0.03), (-0.049, 0.049)]:
        before = list(c.c_hat)
        c.step(t, *on, ref.v - dv, ref.omega - dw, ref)
        d = c.diagnostics()
        assert (d["s1"], d["s2"]) == pytest.approx((dv, dw), abs=1e-12)
        assert c.c_hat == before and d["adapt1"] == d["adapt2"] == 0.0
    # s1 outside, s2 inside: c1, c3 integrate (37)-(38) by forward Euler, c2, c4 frozen
    before = list(c.c_hat)
    v, w = ref.v - 0.2, ref.omega - 0.01
    c.step(t, *on, v, w, ref)
    d = c.diagnostics()
    s1 = d["s1"]
    assert s1 == pytest.approx(0.2)
    assert [d[f"c_hat{i}"] for i in range(1, 5)] == before        # the value used at this step
    assert c.c_hat[0] == pytest.approx(before[0] + T * zeta[0] * abs(s1), rel=1e-14)
    assert c.c_hat[2] == pytest.approx(before[2] + T * zeta[2] * abs(v) * abs(s1), rel=1e-14)
    assert (c.c_hat[1], c.c_hat[3]) == (before[1], before[3])
    # s2 outside too: both pairs integrate, the sum over steps is the rectangle rule
    c.reset()
    acc = np.array(c.c_hat0)
    v, w = ref.v + 0.1, ref.omega + 0.3
    for k in range(20):
        c.step(t, *on, v, w, ref)
        d = c.diagnostics()
        s = np.abs([d["s1"], d["s2"]])
        assert np.all(s > 0.05)
        acc = acc + T * np.array([zeta[0] * s[0], zeta[1] * s[1],
                                  zeta[2] * abs(v) * s[0], zeta[3] * abs(w) * s[1]])
    np.testing.assert_allclose(c.c_hat, acc, rtol=1e-13)


def test_switching_sgn_literal_33():
    traj = Circle()
    for t, st, ref in random_states(traj, 10, 31):
        c = AFNTSMDC(switching="sgn")
        tau = c.step(t, *st, ref)
        d = c.diagnostics()
        s = np.array([d["s1"], d["s2"]])
        C = np.array([d["c_hat1"] + d["c_hat3"] * abs(st[3]), d["c_hat2"] + d["c_hat4"] * abs(st[4])])
        sd = sdot_fd(sfun_af, traj, t, st, tau)
        np.testing.assert_allclose(sd, _reaching(d) - np.sign(s) * C, atol=5e-5)


# ---------------------------------------------------------------- CSMDC (60)

@pytest.mark.parametrize("switching", ["sat", "sgn"])
@pytest.mark.parametrize("traj", TRAJS, ids=["circle", "figure_eight"])
def test_csmdc_closed_loop(traj, switching):
    lam, kc = (3.0, 4.0), (21.0, 16.0)

    def sf(state, ref):
        return s_csm(state, ref, lam, 0.8)
    for t, st, ref in random_states(traj, 15, 41):
        c = CSMDC(switching=switching)
        tau = c.step(t, *st, ref)
        d = c.diagnostics()
        s = sf(np.array(st), ref)
        assert (d["s1"], d["s2"]) == pytest.approx(tuple(s), abs=1e-8)
        np.testing.assert_allclose(sdot_fd(sf, traj, t, st, (d["tau_eq_R"], d["tau_eq_L"])),
                                   0.0, atol=2e-5)
        sw = np_sat(s, np.array([0.04, 0.04])) if switching == "sat" else np.sign(s)
        np.testing.assert_allclose(sdot_fd(sf, traj, t, st, tau), -np.array(kc) * sw, atol=5e-5)


# ---------------------------------------------------------------- CKC (56)-(57), RSMKC (58)

def test_ckc_outer_loop_against_matrices():
    for t, st, ref in random_states(FigureEight(), 20, 51):
        c = CKC()
        c.step(t, *st, ref)
        d = c.diagnostics()
        pe = np_pe(st[:3], ref_tuple(ref)[0])
        KE = np.array([[1.7, 0, 0], [0, ref.v * 1.7, 0]])
        KD = np.array([ref.v * math.cos(pe[2]), ref.v * 1.5 * math.sin(pe[2]) + ref.omega])
        np.testing.assert_allclose([d["v_d"], d["omega_d"]], KE @ pe + KD, atol=1e-12)


def _rsmkc_zd(pe, ref, k=(0.40, 0.02, 0.02)):
    xe, ye, phie = pe
    vr, wr = ref.v, ref.omega
    s_r = np.array([k[0] * phie + vr * math.atan(ye), xe])
    Ar = np.array([[0, vr / (1 + ye ** 2), k[0]], [1, 0, 0]])
    Br = np.array([[0, -(k[0] + vr * xe / (1 + ye ** 2))], [-1, ye]])
    Fr = np.array([vr * math.cos(phie), vr * math.sin(phie), wr])
    Dr = np.array([vr * math.atan(ye), 0])
    Kr = np.diag(k[1:])
    return -np.linalg.solve(Br, Ar @ Fr + Dr + Kr @ np.sign(s_r)), s_r, Dr, Kr


def test_rsmkc_outer_loop_against_matrices_and_sliding_dynamics():
    traj = Circle()           # constant v_r: (58) has no dv_r term
    for t, st, ref in random_states(traj, 20, 52):
        c = RSMKC()
        c.step(t, *st, ref)
        d = c.diagnostics()
        pe = np_pe(st[:3], ref_tuple(ref)[0])
        zd, s_r, Dr, Kr = _rsmkc_zd(pe, ref)
        np.testing.assert_allclose([d["v_d"], d["omega_d"]], zd, atol=1e-10)
        np.testing.assert_allclose([d["s_r1"], d["s_r2"]], s_r, atol=1e-12)
        # kinematics (4) driven by z = z_d: s_r' = -D_r - K_r sgn(s_r)
        h = 1e-6

        def sr_at(sign):
            p = np.array(st[:3], float)
            for _ in range(4):
                p = p + sign * h / 4 * np.array([zd[0] * math.cos(p[2]), zd[0] * math.sin(p[2]), zd[1]])
            rf = traj.sample(t + sign * h)
            q = np_pe(p, ref_tuple(rf)[0])
            return np.array([0.40 * q[2] + rf.v * math.atan(q[1]), q[0]])
        np.testing.assert_allclose((sr_at(1) - sr_at(-1)) / (2 * h), -Dr - Kr @ np.sign(s_r),
                                   atol=1e-5)


def test_rsmkc_singularity_guard():
    traj = Circle()
    ref = traj.sample(0.0)          # heading +x, v_r = 0.42
    # x_e = -k_r1 (1 + y_e^2) / v_r makes det B_r = 0: put the robot ahead of the reference
    xe = -0.40 / 0.42
    c = RSMKC()
    tau = c.step(0.0, ref.x - xe, ref.y, ref.phi, 0.42, 0.7, ref)
    d = c.diagnostics()
    assert abs(d["det_Br"]) < 1e-12 and d["singular"] == 1.0
    assert all(math.isfinite(x) for x in tau)
    c2 = RSMKC()
    c2.step(0.0, ref.x + 0.1, ref.y, ref.phi, 0.42, 0.7, ref)
    assert c2.diagnostics()["singular"] == 0.0


# ---------------------------------------------------------------- PI inner loop (59)

@pytest.mark.parametrize("output", ["acceleration", "force"])
def test_pi_zero_steady_state_error_on_double_integrator(output):
    """Plant M0 z' = B tau + d (z = position rates: a double integrator in position)."""
    pi = PIVelocityLoop(output=output)
    T = pi.period
    z = np.zeros(2)
    pos = np.zeros(2)
    d = np.array([1.5, -0.2])        # constant disturbance force / torque (N, N.m)
    cmd = (0.42, 0.7)
    hist = []
    for k in range(800):
        tau = pi.step(*cmd, *z)
        acc = np.linalg.solve(M0_MAT, B_MAT @ np.array(tau) + d)
        pos = pos + T * z + 0.5 * T * T * acc            # exact over the held step
        z = z + T * acc
        hist.append(z.copy())
    hist = np.array(hist)
    np.testing.assert_allclose(hist[-1], cmd, atol=1e-9)
    np.testing.assert_allclose(hist[-100:], np.tile(cmd, (100, 1)), atol=1e-8)
    # the integral carries the disturbance: I = -M0^-1 d / kI (acceleration) or -d / kI
    expect = -d / pi.kI / (np.array([M0, I0]) if output == "acceleration" else 1.0)
    np.testing.assert_allclose([pi.int_v, pi.int_w], expect, rtol=1e-6)


def test_pi_discrete_rule_and_poles():
    pi = PIVelocityLoop()
    T = pi.period
    e = [0.3, -0.1, 0.05, 0.2]
    integ = 0.0
    for ek in e:
        pi.step(ek, 0.0, 0.0, 0.0)
        integ += T * ek                  # the integral at step k includes e[k]
        assert pi.u1 == pytest.approx(30.0 * ek + 250.0 * integ)
    num, den = pi.discrete_tf()
    assert num == pytest.approx([30.0 + 250.0 * T, -30.0]) and den == [1.0, -1.0]
    # closed loop with the ZOH integrator T / (z - 1): (z - 1)^2 + T (num) = 0, inside |z| < 1
    poles = np.roots(np.polyadd(np.polymul([1, -1], [1, -1]), T * np.array(num)))
    assert np.all(np.abs(poles) < 1)


def test_pi_torques_are_nominal_computed_torque():
    pi = PIVelocityLoop()
    tau = pi.step(0.5, -0.2, 0.1, 0.3)
    u = np.array([pi.u1, pi.u2])
    np.testing.assert_allclose(tau, np.linalg.solve(B_MAT, M0_MAT @ u), atol=1e-12)


# ---------------------------------------------------------------- API contract

def test_names_and_factory():
    assert CONTROLLERS == ("CKC", "RSMKC", "CSMDC", "AFNTSMDC")
    for n in CONTROLLERS:
        c = make_controller(n)
        assert c.name == n and c.period == 0.01
        assert make_controller(n.lower()).name == n
    assert make_controller("AFNTSMDC", rho=0.5).rho == 0.5
    with pytest.raises(UserError) as exc:
        make_controller("PID")
    assert all(n in str(exc.value) for n in CONTROLLERS)
    with pytest.raises(UserError, match="unknown parameter kp.*allowed"):
        make_controller("CKC", kp=3)


BAD = [
    ("AFNTSMDC", "rho", 1.0, "< 1"), ("AFNTSMDC", "rho", 0.0, "> 0"),
    ("AFNTSMDC", "gamma", 2.0, "< 2"), ("AFNTSMDC", "gamma", 1.0, "> 1"),
    ("AFNTSMDC", "mu", 1.0, "< 1"), ("AFNTSMDC", "mu", -0.1, "> 0"),
    ("AFNTSMDC", "alpha", (7.0, -1.0), "2 values"), ("AFNTSMDC", "alpha", (1, 2, 3), "2 values"),
    ("AFNTSMDC", "beta", 0.0, "> 0"), ("AFNTSMDC", "K1", (9, 0), "> 0"),
    ("AFNTSMDC", "K2", "abc", "2 values"), ("AFNTSMDC", "c_hat0", (1, 1, -1, 1), ">= 0"),
    ("AFNTSMDC", "zeta", (0, 0, 0, -0.1), ">= 0"), ("AFNTSMDC", "epsilon", -0.01, ">= 0"),
    ("AFNTSMDC", "varrho", (0.04, 0.0), "> 0"), ("AFNTSMDC", "robust_term", "printed", "corrected"),
    ("AFNTSMDC", "switching", "tanh", "sat"), ("AFNTSMDC", "m0", -4.5, "> 0"),
    ("AFNTSMDC", "period", 0.0, "> 0"), ("AFNTSMDC", "I0", float("nan"), "> 0"),
    ("CSMDC", "kc", (21, -16), "> 0"), ("CSMDC", "lambda_c", (0, 4), "> 0"),
    ("CSMDC", "rho", 1.2, "< 1"), ("CSMDC", "switching", "x", "sgn"),
    ("CKC", "ke1", 0.0, "> 0"), ("CKC", "ke3", -1, "> 0"), ("CKC", "kP", 0, "> 0"),
    ("CKC", "kI", -250, ">= 0"), ("CKC", "pi_output", "voltage", "acceleration"),
    ("CKC", "r", 0, "> 0"), ("RSMKC", "kr1", 0, "> 0"), ("RSMKC", "kr2", -0.02, "> 0"),
    ("RSMKC", "det_min", 0, "> 0"), ("RSMKC", "b", -0.186, "> 0"),
]


@pytest.mark.parametrize("name, param, value, fragment", BAD)
def test_bad_parameters_raise_usererror_naming_param_and_range(name, param, value, fragment):
    with pytest.raises(UserError) as exc:
        make_controller(name, **{param: value})
    msg = str(exc.value)
    assert msg.startswith(f"{param} = ") and ("is out of range; allowed:" in msg or (
        "nan is not allowed (NaN is not a number); allowed:" in msg and math.isnan(value)) or (
        # a value of the wrong type (a string where numbers belong): UserTypeError, also a TypeError
        isinstance(exc.value, UserTypeError) and " not 2 numbers; allowed:" in msg))
    assert fragment in msg


def _run(ctrl, states):
    out = []
    for t, st, ref in states:
        out.append(ctrl.step(t, *st, ref))
    return out


@pytest.mark.parametrize("name", CONTROLLERS)
def test_pickle_reset_and_diagnostics(name):
    states = random_states(Circle(), 30, 61)
    fresh = make_controller(name)
    assert set(fresh.diagnostics()) == set(fresh.DIAGNOSTICS)
    assert all(math.isnan(v) for v in fresh.diagnostics().values())
    c = make_controller(name)
    first = _run(c, states[:10])
    clone = pickle.loads(pickle.dumps(c))             # mid-run state travels with it
    assert _run(clone, states[10:]) == _run(c, states[10:])
    c.reset()
    assert _run(c, states) == _run(make_controller(name), states)
    assert _run(make_controller(name), states)[:10] == first
    d = c.diagnostics()
    assert all(isinstance(v, float) for v in d.values())
    again = make_controller(name, **c.params())
    assert _run(again, states) == _run(make_controller(name), states)


RETUNE = {"CKC": {"ke1": 2.5, "kP": 20.0}, "RSMKC": {"kr2": 1.5, "kI": 200.0},
          "CSMDC": {"kc": (3.0, 4.0)}, "AFNTSMDC": {"K1": (5.0, 2.0), "alpha": (6.0, 5.0)}}


def _by_hand(name, old, changes):
    """What retuned must give, written out per controller: a fresh controller with the new
    gains whose integrators / estimates are copied attribute by attribute from the old one."""
    new = make_controller(name, **{**old.params(), **changes})
    if name in ("CKC", "RSMKC"):
        new.pi.int_v, new.pi.int_w = old.pi.int_v, old.pi.int_w
        new.pi.u1, new.pi.u2 = old.pi.u1, old.pi.u2
    if name == "AFNTSMDC":
        new.c_hat = list(old.c_hat)
    new._last = old._last
    return new


@pytest.mark.parametrize("name", CONTROLLERS)
def test_retuned_carries_the_state_and_applies_the_gains(name):
    states = random_states(Circle(), 40, 62)
    c = make_controller(name)
    _run(c, states[:20])
    got = c.retuned(**RETUNE[name])
    want = _by_hand(name, c, RETUNE[name])
    assert got.params() == want.params() != c.params()
    assert got.diagnostics() == c.diagnostics()
    a, b = _run(got, states[20:]), _run(want, states[20:])
    assert a == b
    # the state did carry over (a reset controller with the new gains differs; CSMDC (60)
    # is memoryless, so there it must not) ...
    fresh = _run(make_controller(name, **got.params()), states[20:])
    assert (a == fresh) if name == "CSMDC" else (a != fresh)
    # ... and the old controller is untouched and differs from the retuned one
    same = c.retuned()
    assert _run(same, states[20:]) == _run(c, states[20:]) != a


def test_retuned_refuses_unknown_and_out_of_range():
    c = AFNTSMDC()
    with pytest.raises(UserError, match="no parameter bogus"):
        c.retuned(bogus=1.0)
    with pytest.raises(UserError, match="rho"):
        c.retuned(rho=1.5)


# ---------------------------------------------------------------- closed loop sanity (no FMU)

def closed_loop(ctrl, traj, T=15.0, offset=(-0.10, -0.10, 0.0), **plant):
    r0 = traj.sample(0.0)
    st = np.array([r0.x + offset[0], r0.y + offset[1], r0.phi + offset[2], 0.0, 0.0])
    errs = []
    for k in range(int(round(T / ctrl.period))):
        t = k * ctrl.period
        tau = ctrl.step(t, *st, traj.sample(t))
        d = ctrl.diagnostics()
        errs.append((t, d["xe"], d["ye"], d["phie"]))
        st = propagate(st, tau, ctrl.period, n=2, **plant)
        if not np.all(np.isfinite(st)) or np.max(np.abs(st[:3] - [r0.x, r0.y, 0])) > 50:
            break
    return np.array(errs)


@pytest.mark.parametrize("plant", [{}, pytest.param(dict(m=M0 + 3.6, I=I0 + 0.01, h=0.110),
                                                   marks=pytest.mark.slow)],
                         ids=["nominal", "payload_and_h_terms"])
@pytest.mark.parametrize("name", CONTROLLERS)
def test_closed_loop_converges_on_circle_from_paper_offset(name, plant):
    e = closed_loop(make_controller(name), Circle(), **plant)
    assert len(e) == 1500
    tail = np.abs(e[e[:, 0] > 10.0, 1:])
    assert tail[:, 0].max() < 0.01 and tail[:, 1].max() < 0.03 and tail[:, 2].max() < 0.03


def test_literal_32_diverges_on_circle():
    e = closed_loop(AFNTSMDC(robust_term="literal"), Circle(), T=20.0)
    assert len(e) < 2000 or np.max(np.abs(e[-100:, 1:3])) > 0.5


def test_recorded_errors_are_the_controllers_formula():
    """metrics.tracking_errors (arrays, ops.NUMPY) is tracking.tracking_error (floats): one
    implementation of (14) and of the wrap, equal element for element, +-pi edges included."""
    from nwmr_cosim.laws.metrics import tracking_errors
    rng = np.random.default_rng(0)
    n = 20000
    cols = [rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), rng.uniform(-20, 20, n),
            rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), rng.uniform(-20, 20, n)]
    edges = np.array([math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 0.0, 2 * math.pi, 1e-300])
    cols[5][:len(edges)] = cols[2][:len(edges)] + edges
    arr = tracking_errors(*cols)
    ref = np.array([tk.tracking_error(*(float(c[i]) for c in cols)) for i in range(n)]).T
    for k in range(3):
        np.testing.assert_array_equal(arr[k], ref[k])
    assert np.all(arr[2] > -math.pi) and np.all(arr[2] <= math.pi)
