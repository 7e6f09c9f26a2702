"""Physics of the plant FMU against references that do not come from its C code.

The references are (i) closed-form solutions of special cases, (ii) invariants (nonholonomic
constraint, energy balance), (iii) the paper's own matrices (2), (5) evaluated in numpy and
reduced by S(p) as in (6)-(8), integrated with scipy where a trajectory is needed, and
(iv) the FMU against itself in other modes (FMI 2/3, CS/ME) and at other RK4 resolutions.

Finding (pure rotation): opposite torques from rest do NOT keep v = 0 when h != 0. The reduced
dynamics give m v' = -m h omega^2 (the axle midpoint O_l drifts backwards, v ~ -h alpha^2 t^3/3
for small t, alpha = 2 b tau/(r I)) and I omega' = 2 b tau/r + m h v omega, so omega is not
exactly linear either. What is exact is the energy identity 0.5 m v^2 + 0.5 I omega^2 =
(2 b tau / r)(phi - phi0) (the h-terms do no work); with h = 0 the closed form omega = alpha t,
v = 0 holds. Both are tested, plus the full trajectory against an independent solve.

Finding (reduction): the paper's matrices give S^T (Mbar Sdot + Vbar S) z = [m h omega^2,
-m h v omega], i.e. m v' = (tau_R+tau_L)/r - m h omega^2 + F_d and I omega' = b(tau_R-tau_L)/r
+ m h v omega + T_d (the signs in the C model; shared/design.md prints the opposite ones). The
paper's Mbar puts O_m at distance h *behind* O_l (Fig. 1: O_l is between the front driving wheels),
and for that geometry these are the physical signs.
"""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

OUT = ["x", "y", "phi", "v", "omega", "theta_R", "theta_L"]
IN = ["tau_R", "tau_L", "F_d", "T_d"]
TABLE1 = dict(m0=4.5, I0=0.56, r=0.042, b=0.186, h=0.110)
H = 0.01  # communication step of the paper (Sect. 4.2)


# ---------------------------------------------------------------- the paper's matrices, in numpy

def S_of(phi):
    """S(p) of (5)."""
    return np.array([[np.cos(phi), 0.0], [np.sin(phi), 0.0], [0.0, 1.0]])


def paper_matrices(phi, phidot, m, I, r, b, h):
    """Mbar, Vbar, Bbar, A^T of (2) and S, Sdot of (5)-(6) at heading phi, heading rate phidot.

    Sdot is dS/dphi * phidot, dS/dphi taken by a complex-step derivative of S (exact to rounding,
    no hand differentiation)."""
    s, c = np.sin(phi), np.cos(phi)
    m1, m2 = m * h * s, m * h * c
    Mbar = np.array([[m, 0.0, m1], [0.0, m, -m2], [m1, -m2, I]])
    Vbar = np.array([[0.0, 0.0, m2 * phidot], [0.0, 0.0, m1 * phidot], [0.0, 0.0, 0.0]])
    Bbar = np.array([[c, c], [s, s], [b, -b]]) / r
    AT = np.array([[-s], [c], [0.0]])
    eps = 1e-30
    dS = np.imag(S_of(phi + 1j * eps)) / eps
    return Mbar, Vbar, Bbar, AT, S_of(phi), dS * phidot


def paper_zdot(phi, v, omega, tau, d, m, I, r, b, h):
    """z' from S^T of (7): S^T Mbar S z' = S^T Bbar tau - S^T (Mbar Sdot + Vbar S) z + d, with
    tau_d = -S d so that d = -S^T tau_d as in (9) (the A^T lambda term drops: S^T A^T = 0)."""
    z = np.array([v, omega])
    Mbar, Vbar, Bbar, AT, S, Sd = paper_matrices(phi, omega, m, I, r, b, h)
    tau_d = -S @ np.asarray(d, float)
    lhs = S.T @ Mbar @ S
    rhs = S.T @ Bbar @ np.asarray(tau, float) - S.T @ (Mbar @ Sd + Vbar @ S) @ z - S.T @ tau_d
    return np.linalg.solve(lhs, rhs)


def paper_rhs(params, u):
    """RHS of [x, y, phi, v, omega, theta_R, theta_L] from (4) and paper_zdot (friction off).
    Wheel angles: rolling without slip, theta_R' = (v + b omega)/r, theta_L' = (v - b omega)/r."""
    m, I = params["m0"] + params.get("dm", 0.0), params["I0"] + params.get("dI", 0.0)
    r, b, h = params["r"], params["b"], params["h"]

    def f(t, q):
        x, y, phi, v, omega = q[:5]
        tau, d = u(t)
        pdot = S_of(phi) @ [v, omega]
        zd = paper_zdot(phi, v, omega, tau, d, m, I, r, b, h)
        return [*pdot, *zd, (v + b * omega) / r, (v - b * omega) / r]
    return f


# ---------------------------------------------------------------- helpers

def run_cs(p, inputs, n_steps, h=H, t0=0.0):
    """Step a CS instance n_steps times; inputs(k) -> dict of inputs held over step k.
    Returns (t, Y) with Y[k] = outputs OUT at t_k (k = 0..n_steps)."""
    Y = [p.get(*OUT)]
    for k in range(n_steps):
        t = t0 + k * h
        p.set(**inputs(k))
        p.step(t, h)
        Y.append(p.get(*OUT))
    return t0 + h * np.arange(n_steps + 1), np.array(Y)


def me_eval(p, state, inputs):
    """ME derivatives and outputs at a state (dict name -> value, missing = 0) and inputs."""
    p.set(**inputs)
    p.set_states([state.get(n, 0.0) for n in p.states])
    return dict(zip(p.states, p.derivatives())), dict(zip(OUT + ["omega_R", "omega_L"],
                                                          p.get(*OUT, "omega_R", "omega_L")))


def random_params(rng):
    return dict(m0=rng.uniform(2, 8), I0=rng.uniform(0.1, 1.0), r=rng.uniform(0.02, 0.1),
                b=rng.uniform(0.1, 0.3), h=rng.uniform(-0.2, 0.2), dm=rng.uniform(0, 4),
                dI=rng.uniform(0, 0.05))


def random_state_inputs(rng):
    state = dict(x=rng.normal(), y=rng.normal(), phi=rng.uniform(-7, 7), v=rng.normal(0, 0.6),
                 omega=rng.normal(0, 1.5))
    inputs = dict(tau_R=rng.normal(0, 0.1), tau_L=rng.normal(0, 0.1), F_d=rng.normal(0, 0.5),
                  T_d=rng.normal(0, 0.05))
    return state, inputs


# ---------------------------------------------------------------- the reduction (h-terms)

def test_reduction_identities_of_the_paper():
    """S^T Mbar S = diag(m, I), S^T A^T = 0 (lambda drops) and S^T Bbar = B of (9)."""
    rng = np.random.default_rng(11)
    for _ in range(20):
        m, I, r, b, h = rng.uniform(1, 9), rng.uniform(0.1, 1), rng.uniform(0.02, 0.1), rng.uniform(0.1, 0.3), rng.uniform(-0.2, 0.2)
        Mbar, Vbar, Bbar, AT, S, Sd = paper_matrices(rng.uniform(-7, 7), rng.normal(), m, I, r, b, h)
        np.testing.assert_allclose(S.T @ Mbar @ S, np.diag([m, I]), rtol=0, atol=1e-13 * m)
        np.testing.assert_allclose(S.T @ AT, 0.0, atol=1e-15)
        np.testing.assert_allclose(S.T @ Bbar, np.array([[1, 1], [b, -b]]) / r, rtol=1e-14)


@pytest.mark.parametrize("version", [2, 3])
def test_h_terms_match_paper_matrices(plant, version):
    """FMU ME derivatives (v', omega') = diag(m, I)^-1 (S^T Bbar tau - S^T (Mbar Sdot + Vbar S) z + d)
    from numpy, at random parameters, states and inputs; (x', y', phi') = S z."""
    rng = np.random.default_rng(version)
    worst, design_md_gap = 0.0, 0.0
    for trial in range(6):
        params = random_params(rng)
        p = plant(version, "me", params=params)
        m, I = params["m0"] + params["dm"], params["I0"] + params["dI"]
        for _ in range(10):
            st, u = random_state_inputs(rng)
            der, _ = me_eval(p, st, u)
            zd = paper_zdot(st["phi"], st["v"], st["omega"], [u["tau_R"], u["tau_L"]], [u["F_d"], u["T_d"]],
                            m, I, params["r"], params["b"], params["h"])
            scale = np.array([abs(u["tau_R"]) + abs(u["tau_L"]) + m * abs(params["h"]) * st["omega"] ** 2 + abs(u["F_d"]),
                              abs(u["tau_R"]) + abs(u["tau_L"]) + m * abs(params["h"] * st["v"] * st["omega"]) + abs(u["T_d"])])
            scale /= np.array([m, I])
            err = np.abs(np.array([der["v"], der["omega"]]) - zd) / (scale + 1e-300)
            worst = max(worst, err.max())
            # the signs printed in design.md (+m h omega^2, -m h v omega) differ from the matrices
            hterm = np.array([2 * params["h"] * st["omega"] ** 2, -2 * m * params["h"] * st["v"] * st["omega"] / I])
            design_md_gap = max(design_md_gap, np.max(np.abs(hterm) / scale))
            pd = S_of(st["phi"]) @ [st["v"], st["omega"]]
            np.testing.assert_allclose([der["x"], der["y"], der["phi"]], pd, rtol=0, atol=1e-15 * (1 + abs(st["v"])))
    assert worst < 1e-13, f"FMU (v', omega') differ from the paper's reduction by {worst:.2e} (relative)"
    assert design_md_gap > 0.1  # the check discriminates between the two sign conventions


def test_lagrange_multiplier_printed_in_2_omits_an_h_term():
    """Documented, not a plant defect: the lateral row A (7) gives lambda = -m v omega + m h omega',
    the paper's (2) prints lambda = -m v omega; they agree only for h = 0 or omega' = 0. lambda
    leaves the reduced model (S^T A^T = 0), so the plant is unaffected."""
    rng = np.random.default_rng(5)
    m, I, r, b, h = 4.5, 0.56, 0.042, 0.186, 0.11
    for _ in range(10):
        phi, v, omega = rng.uniform(-3, 3), rng.normal(), rng.normal()
        tau, d = rng.normal(0, 0.1, 2), rng.normal(0, 0.1, 2)
        zd = paper_zdot(phi, v, omega, tau, d, m, I, r, b, h)
        Mbar, Vbar, Bbar, AT, S, Sd = paper_matrices(phi, omega, m, I, r, b, h)
        pdd = S @ zd + Sd @ [v, omega]
        resid = Mbar @ pdd + Vbar @ (S @ [v, omega]) + (-S @ d) - Bbar @ tau  # = -A^T lambda
        lam = -(AT.T @ resid).item()
        assert lam == pytest.approx(-m * v * omega + m * h * zd[1], rel=1e-12, abs=1e-13)
        np.testing.assert_allclose(resid + AT[:, 0] * lam, 0.0, atol=1e-12)


# ---------------------------------------------------------------- closed-form special cases

@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("payload", [False, True])
def test_straight_line_equal_torques(plant, version, payload):
    """tau_R = tau_L = tau from rest: v = (2 tau / r + F_d) t / m, s = 0.5 a t^2 along phi0,
    omega = 0, wheel angles = s / r. RK4 integrates this polynomial motion exactly."""
    tau, F_d, phi0 = 0.035, (0.1 if payload else 0.0), 2.4
    params = dict(phi0=phi0, x0=0.3, y0=-1.2, **({"dm": 3.6, "dI": 0.01} if payload else {}))
    m = 4.5 + params.get("dm", 0.0)
    p = plant(version, "cs", params=params)
    t, Y = run_cs(p, lambda k: dict(tau_R=tau, tau_L=tau, F_d=F_d), 300)
    a = (2 * tau / 0.042 + F_d) / m
    s = 0.5 * a * t ** 2
    ref = np.column_stack([0.3 + s * math.cos(phi0), -1.2 + s * math.sin(phi0), np.full_like(t, phi0), a * t,
                           0 * t, s / 0.042, s / 0.042])
    np.testing.assert_allclose(Y, ref, rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("version", [2, 3])
def test_pure_rotation_h0_closed_form(plant, version):
    """h = 0, tau_R = -tau_L = tau from rest: omega = alpha t with alpha = 2 b tau / (r I),
    v = 0, x and y fixed, phi = phi0 + 0.5 alpha t^2, theta_R = -theta_L = b (phi - phi0) / r."""
    tau = 0.02
    p = plant(version, "cs", params=dict(h=0.0, phi0=-0.7, dI=0.01))
    t, Y = run_cs(p, lambda k: dict(tau_R=tau, tau_L=-tau), 300)
    alpha = 2 * 0.186 * tau / (0.042 * 0.57)
    ref = np.column_stack([0 * t, 0 * t, -0.7 + 0.5 * alpha * t ** 2, 0 * t, alpha * t,
                           0.186 * 0.5 * alpha * t ** 2 / 0.042, -0.186 * 0.5 * alpha * t ** 2 / 0.042])
    np.testing.assert_allclose(Y, ref, rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("version", [2, 3])
def test_pure_rotation_with_h(plant, version):
    """Table 1 (h = 0.11), tau_R = -tau_L = tau from rest. v does not stay 0 (m v' = -m h omega^2):
    - energy: 0.5 m v^2 + 0.5 I omega^2 = (2 b tau / r) (phi - phi0) at every step;
    - v < 0 after t = 0 and v ~ -h alpha^2 t^3 / 3 for small t;
    - the whole trajectory equals an independent solve of the paper's reduced model."""
    tau, m, I, r, b, h = 0.02, 4.5, 0.56, 0.042, 0.186, 0.11
    p = plant(version, "cs", params=dict(phi0=0.4))
    t, Y = run_cs(p, lambda k: dict(tau_R=tau, tau_L=-tau), 400)
    x, y, phi, v, omega = Y[:, :5].T
    E = 0.5 * m * v ** 2 + 0.5 * I * omega ** 2
    np.testing.assert_allclose(E, 2 * b * tau / r * (phi - 0.4), rtol=1e-10, atol=1e-15)
    assert np.all(v[1:] < 0)
    alpha = 2 * b * tau / (r * I)
    early = (t > 0) & (t <= 0.2)
    np.testing.assert_allclose(v[early], -h * alpha ** 2 * t[early] ** 3 / 3, rtol=1e-3)
    assert np.max(np.abs(omega - alpha * t)) > 1e-4  # omega is not linear when h != 0
    sol = solve_ivp(paper_rhs(dict(TABLE1), lambda s: ([tau, -tau], [0.0, 0.0])), (0, t[-1]),
                    [0, 0, 0.4, 0, 0, 0, 0], t_eval=t, method="DOP853", rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(Y, sol.y.T, rtol=0, atol=1e-9)


def test_random_run_matches_independent_solve_of_paper_model(plant):
    """FMI 2 CS under piecewise-constant random torques and disturbances, payload on, against
    scipy DOP853 (rtol 1e-12) on the paper's matrices; agreement within 1e-8 (RK4 + DOP853 error)."""
    rng = np.random.default_rng(7)
    n_seg, hold = 10, 30
    U = np.column_stack([rng.normal(0.01, 0.03, n_seg), rng.normal(0.01, 0.03, n_seg),
                         rng.normal(0, 0.2, n_seg), rng.normal(0, 0.02, n_seg)])
    params = dict(TABLE1, dm=3.6, dI=0.01, phi0=1.0, v0=0.2, omega0=-0.3)
    p = plant(2, "cs", params={k: params[k] for k in ("dm", "dI", "phi0", "v0", "omega0")})
    t, Y = run_cs(p, lambda k: dict(zip(IN, U[k // hold])), n_seg * hold)
    q = np.array([0, 0, 1.0, 0.2, -0.3, 0, 0])
    rows = [q]
    for j in range(n_seg):  # one solve per input segment (the RHS is smooth inside)
        tt = t[j * hold:(j + 1) * hold + 1]
        sol = solve_ivp(paper_rhs(params, lambda s, u=U[j]: (u[:2], u[2:])), (tt[0], tt[-1]), q,
                        t_eval=tt, method="DOP853", rtol=1e-12, atol=1e-14)
        q = sol.y[:, -1]
        rows.extend(sol.y.T[1:])
    np.testing.assert_allclose(Y, np.array(rows), rtol=0, atol=1e-8)


# ---------------------------------------------------------------- invariants

def test_nonholonomic_constraint_along_random_run(plant):
    """x' sin(phi) - y' cos(phi) = 0 (and x' cos(phi) + y' sin(phi) = v) with x', y' from
    5-point central differences of the CS outputs, away from the input switching times (the
    path is only C^1 there). FD truncation ~ h^4 / 30 |x^(5)| ~ 1e-10 m/s."""
    rng = np.random.default_rng(3)
    hold, n_seg = 50, 8
    U = np.column_stack([rng.normal(0.01, 0.03, n_seg), rng.normal(0.01, 0.03, n_seg),
                         rng.normal(0, 0.2, n_seg), rng.normal(0, 0.02, n_seg)])
    p = plant(2, "cs", params=dict(phi0=0.5, v0=0.3, omega0=0.8))
    t, Y = run_cs(p, lambda k: dict(zip(IN, U[k // hold])), hold * n_seg)
    x, y, phi, v = Y[:, 0], Y[:, 1], Y[:, 2], Y[:, 3]
    # point i's stencil spans steps i-2 .. i+1: keep it inside one input segment
    k = np.array([i for i in range(2, len(t) - 2) if (i - 2) // hold == (i + 1) // hold])
    assert len(k) > 200

    def d(f):
        return (f[k - 2] - 8 * f[k - 1] + 8 * f[k + 1] - f[k + 2]) / (12 * H)
    xd, yd = d(x), d(y)
    lateral = xd * np.sin(phi[k]) - yd * np.cos(phi[k])
    assert np.max(np.abs(lateral)) < 1e-8, np.max(np.abs(lateral))
    np.testing.assert_allclose(xd * np.cos(phi[k]) + yd * np.sin(phi[k]), v[k], atol=1e-8)
    assert np.max(np.abs(v)) > 0.2 and np.ptp(phi) > 1.0  # the run actually moves and turns


@pytest.mark.parametrize("version", [2, 3])
def test_energy_balance_pointwise(plant, version):
    """Friction off: d/dt (0.5 m v^2 + 0.5 I omega^2) = tau_R omega_R + tau_L omega_L + F_d v
    + T_d omega, with omega_R,L = (v +- b omega)/r, from the ME derivatives at random states."""
    rng = np.random.default_rng(20 + version)
    for _ in range(5):
        params = random_params(rng)
        m, I, r, b = params["m0"] + params["dm"], params["I0"] + params["dI"], params["r"], params["b"]
        p = plant(version, "me", params=params)
        for _ in range(10):
            st, u = random_state_inputs(rng)
            der, out = me_eval(p, st, u)
            wR, wL = (st["v"] + b * st["omega"]) / r, (st["v"] - b * st["omega"]) / r
            assert (out["omega_R"], out["omega_L"]) == pytest.approx((wR, wL), rel=1e-14)
            dE = m * st["v"] * der["v"] + I * st["omega"] * der["omega"]
            P = u["tau_R"] * wR + u["tau_L"] * wL + u["F_d"] * st["v"] + u["T_d"] * st["omega"]
            scale = abs(u["tau_R"] * wR) + abs(u["tau_L"] * wL) + abs(u["F_d"] * st["v"]) + abs(u["T_d"] * st["omega"]) \
                + m * abs(params["h"] * st["v"]) * st["omega"] ** 2
            assert dE == pytest.approx(P, abs=1e-13 * scale)


def test_energy_balance_integrated_along_random_run(plant):
    """CS, friction off, F_d = 0, piecewise-constant torques: over each step the kinetic energy
    changes by the work tau_R dtheta_R + tau_L dtheta_L + T_d dphi (wheel angles are states).
    Exact for the ODE; the FMU must match to RK4 accuracy."""
    rng = np.random.default_rng(9)
    U = np.column_stack([rng.normal(0, 0.05, 300), rng.normal(0, 0.05, 300), 0 * np.ones(300), rng.normal(0, 0.02, 300)])
    p = plant(2, "cs", params=dict(dm=1.0, v0=0.1, omega0=0.5))
    t, Y = run_cs(p, lambda k: dict(zip(IN, U[k])), 300)
    m, I = 5.5, 0.56
    E = 0.5 * m * Y[:, 3] ** 2 + 0.5 * I * Y[:, 4] ** 2
    W = U[:, 0] * np.diff(Y[:, 5]) + U[:, 1] * np.diff(Y[:, 6]) + U[:, 3] * np.diff(Y[:, 2])
    np.testing.assert_allclose(np.diff(E), W, rtol=0, atol=1e-13)
    np.testing.assert_allclose(E[-1] - E[0], W.sum(), rtol=0, atol=1e-11)
    assert np.max(np.abs(W)) > 1e-4


# ---------------------------------------------------------------- friction, lag, saturation

def friction_power(c_v, c_c, w_c, wR, wL):
    return sum(c_v * w * w + c_c * math.tanh(w / w_c) * w for w in (wR, wL))


@pytest.mark.parametrize("version", [2, 3])
def test_friction_removes_exactly_the_friction_power(plant, version):
    """c_v, c_c > 0: dE/dt = input power - sum_i (c_v w_i + c_c tanh(w_i / w_c)) w_i (ME)."""
    rng = np.random.default_rng(40 + version)
    for _ in range(4):
        params = dict(random_params(rng), c_v=rng.uniform(0, 0.01), c_c=rng.uniform(0, 0.02), w_c=rng.uniform(0.05, 1))
        m, I, r, b = params["m0"] + params["dm"], params["I0"] + params["dI"], params["r"], params["b"]
        p = plant(version, "me", params=params)
        for _ in range(10):
            st, u = random_state_inputs(rng)
            der, _ = me_eval(p, st, u)
            wR, wL = (st["v"] + b * st["omega"]) / r, (st["v"] - b * st["omega"]) / r
            dE = m * st["v"] * der["v"] + I * st["omega"] * der["omega"]
            P = u["tau_R"] * wR + u["tau_L"] * wL + u["F_d"] * st["v"] + u["T_d"] * st["omega"]
            Pf = friction_power(params["c_v"], params["c_c"], params["w_c"], wR, wL)
            assert Pf > 0
            scale = abs(P) + Pf + m * abs(params["h"] * st["v"]) * st["omega"] ** 2 + 1e-3
            assert dE == pytest.approx(P - Pf, abs=1e-13 * scale)


@pytest.mark.parametrize("version", [2, 3])
def test_viscous_coasting_closed_form(plant, version):
    """No torque, c_v > 0: from v0 with omega0 = 0, v = v0 exp(-2 c_v t / (r^2 m)) and omega = 0;
    with h = 0 from omega0, omega = omega0 exp(-2 b^2 c_v t / (r^2 I)) and v = 0."""
    c_v = 0.002
    p = plant(version, "cs", params=dict(c_v=c_v, v0=0.5, dm=1.0))
    t, Y = run_cs(p, lambda k: {}, 300)
    np.testing.assert_allclose(Y[:, 3], 0.5 * np.exp(-2 * c_v * t / (0.042 ** 2 * 5.5)), rtol=1e-10)
    np.testing.assert_allclose(Y[:, 4], 0.0, atol=1e-15)
    q = plant(version, "cs", params=dict(c_v=c_v, omega0=1.5, h=0.0))
    t, Y = run_cs(q, lambda k: {}, 300)
    np.testing.assert_allclose(Y[:, 4], 1.5 * np.exp(-2 * 0.186 ** 2 * c_v * t / (0.042 ** 2 * 0.56)), rtol=1e-10)
    np.testing.assert_allclose(Y[:, 3], 0.0, atol=1e-15)


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("T_act", [0.05, 0.01, 0.001, 1e-5, 1e-9])
def test_actuator_lag_step_response(plant, version, T_act):
    """T_act > 0, torque steps at t = 0: tau_act = tau (1 - exp(-t / T_act)), the closed form
    the FMU integrates the lag with (every sub-step, command held), so to rounding at every
    communication point, for slow and for tiny lags alike."""
    p = plant(version, "cs", params=dict(T_act=T_act))
    acts = [p.get("tau_R_act", "tau_L_act")]
    for k in range(100):
        p.set(tau_R=0.04, tau_L=-0.01)
        p.step(k * H, H)
        acts.append(p.get("tau_R_act", "tau_L_act"))
    acts = np.array(acts)
    exact = -np.expm1(-H * np.arange(101) / T_act)
    np.testing.assert_allclose(acts[:, 0], 0.04 * exact, rtol=1e-13, atol=1e-17)
    np.testing.assert_allclose(acts[:, 1], -0.01 * exact, rtol=1e-13, atol=1e-17)


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("T_act", [0.0, 1e-9, 1e-7, 1e-5, 1e-3, 0.05])
def test_actuator_lag_straight_run_analytic(plant, version, T_act):
    """Equal torques tau held from t = 0, no friction: omega = 0 and m v' = 2 tau_lag / r, so
    v(t) = 2 tau / (r m) (t - T_act (1 - exp(-t / T_act))) (T_act = 0: the bracket is t). RK4
    sees the lag as a forcing; the FMU's first-stage value makes its Simpson weights integrate
    the exponential exactly, so v is exact to rounding for every T_act. x = int v (x(t) = 2 tau /
    (r m) (t^2/2 - T_act t + T_act^2 (1 - exp(-t/T_act)))) is within 2 a T_act^2 (a = 2 tau / (r m);
    measured: a T_act^2 at T_act << h_sub, from RK4's mid-stage velocity prediction; it vanishes as
    T_act -> 0) plus rounding."""
    tau, m, r = 0.04, 4.5, 0.042
    p = plant(version, "cs", params=dict(T_act=T_act))
    t, Y = run_cs(p, lambda k: dict(tau_R=tau, tau_L=tau), 200)
    a = 2 * tau / (r * m)
    lag = T_act * -np.expm1(-t / T_act) if T_act > 0 else 0.0 * t
    np.testing.assert_allclose(Y[:, OUT.index("v")], a * (t - lag), rtol=1e-12, atol=1e-15)
    x = a * (t ** 2 / 2 - T_act * t + T_act * lag)
    np.testing.assert_allclose(Y[:, OUT.index("x")], x, rtol=1e-12, atol=2 * a * T_act ** 2 + 1e-14)
    np.testing.assert_allclose(Y[:, OUT.index("omega")], 0.0, atol=1e-15)


def _open_loop_20s(plant, version, T_act):
    """20 s open loop (smooth torques, ZOH at 0.01 s) from rest; outputs at each step."""
    p = plant(version, "cs", params=dict(T_act=T_act))
    return run_cs(p, smooth_inputs, 2000)[1]


@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 3])
def test_tiny_actuator_lag_runs_and_converges_to_no_lag(plant, version):
    """Issue 12 item 5: T_act = 1e-9 s (below 2e-8 s RK4's sub-step cap made a false divergence
    at t = 0), 1e-7 and 1e-5 s (a 20 s run took minutes to hours) run the default sub-steps,
    stay finite, and converge to the T_act = 0 run as T_act -> 0, linearly in T_act (the lag
    delays the torque by T_act). The run time is in bench/bench_plant.py, not asserted here."""
    ref = _open_loop_20s(plant, version, 0.0)
    errs = {}
    for T_act in (1e-5, 1e-7, 1e-9):
        Y = _open_loop_20s(plant, version, T_act)
        assert np.all(np.isfinite(Y))
        errs[T_act] = np.max(np.abs(Y - ref) / (1.0 + np.max(np.abs(ref), axis=0)))
    assert 0 < errs[1e-9] < 1e-8 and errs[1e-9] < errs[1e-7] < errs[1e-5] < 1e-3
    assert errs[1e-5] / errs[1e-7] == pytest.approx(100, rel=0.05)   # first order in T_act
    assert errs[1e-7] / errs[1e-9] == pytest.approx(100, rel=0.05)


@pytest.mark.parametrize("version", [2, 3])
def test_saturation(plant, version):
    """tau_max > 0: tau_act = clip(tau, -tau_max, tau_max), and the dynamics see the clipped
    torque: commands 0.5 and 0.9 with tau_max = 0.03 drive a straight line at a = 2 tau_max/(r m)."""
    p = plant(version, "cs", params=dict(tau_max=0.03))
    for tau_R, tau_L in [(0.5, -2.0), (0.01, -0.02), (0.03, -0.03), (-0.1, 0.1)]:
        p.set(tau_R=tau_R, tau_L=tau_L)
        assert p.get("tau_R_act", "tau_L_act") == [np.clip(tau_R, -0.03, 0.03), np.clip(tau_L, -0.03, 0.03)]
    q = plant(version, "cs", params=dict(tau_max=0.03))
    t, Y = run_cs(q, lambda k: dict(tau_R=0.5, tau_L=0.9), 100)
    np.testing.assert_allclose(Y[:, 3], 2 * 0.03 / (0.042 * 4.5) * t, rtol=1e-12)
    np.testing.assert_allclose(Y[:, 4], 0.0, atol=1e-15)
    # with a lag, the lag follows the clipped command
    s = plant(version, "cs", params=dict(tau_max=0.03, T_act=0.02))
    run_cs(s, lambda k: dict(tau_R=0.5, tau_L=-0.5), 100)
    assert s.get("tau_R_act", "tau_L_act") == pytest.approx([0.03, -0.03], rel=1e-9)


# ---------------------------------------------------------------- numerics: RK4, FMI 2/3, CS/ME

def smooth_inputs(k):
    t = k * H
    return dict(tau_R=0.04 * math.sin(1.3 * t) + 0.01, tau_L=0.03 * math.sin(0.8 * t + 1.0),
                F_d=0.2 * math.sin(2.1 * t), T_d=0.02 * math.cos(1.7 * t))


def test_rk4_default_substeps_converged(plant, plant_unzipped):
    """5 s of smooth inputs (ZOH at the 0.01 s step, realistic speeds: |v| < 1 m/s,
    |omega| < 1.5 rad/s): the default n_substeps (read from modelDescription.xml) is within 1e-9
    of n_substeps = 64 (itself within ~1e-12 of 128), and the error falls as h_sub^4."""
    _, md = plant_unzipped[2]
    default = int(next(v.start for v in md.modelVariables if v.name == "n_substeps"))
    runs = {}
    for n in sorted({1, 2, 4, default, 64, 128}):
        runs[n] = run_cs(plant(2, "cs", params=dict(n_substeps=n)), smooth_inputs, 500)[1]
    ref = runs[64]
    err = {n: np.max(np.abs(Y - ref)) for n, Y in runs.items()}
    print("RK4 max abs error vs n_substeps=64 over 5 s:", {n: f"{e:.2e}" for n, e in err.items()})
    assert err[128] < 1e-11
    assert err[default] < 1e-9
    assert 10 < err[1] / err[2] < 22  # 4th order: ratio ~ 16 (finer ones reach the rounding floor)
    assert np.max(np.abs(ref[:, 3])) < 1.0 and np.max(np.abs(ref[:, 4])) < 1.5


def _me_input_signal(U, hold, n_steps):
    """fmpy input table: U[j] held on [j hold H, (j+1) hold H], a repeated time row per switch."""
    rows = []
    for j in range(n_steps // hold):
        rows.append((j * hold * H, *U[j]))
        rows.append(((j + 1) * hold * H, *U[j]))
    return np.array(rows, dtype=[("time", float)] + [(n, float) for n in IN])


def test_fmi2_fmi3_cs_me_agree(plant, plant_fmu_paths):
    """The same piecewise-constant input sequence (switching at communication points only) into
    FMI 2 CS, FMI 3 CS, FMI 2 ME and FMI 3 ME (fmpy simulate_fmu, CVode).

    - FMI 2 CS == FMI 3 CS bit for bit: one C core (fmu_core.c, nwmr_model.c), same compiler.
    - FMI 2 ME == FMI 3 ME bit for bit: same core, same fmpy CVode driver and call sequence.
    - ME vs CS: CS is within ~1e-11 of the exact solution (test above), so the difference is
      CVode's global error: bounded by 1e-9 (1 + |y|max) at rtol = 1e-12 (abstol = rtol * nominal
      = 1e-12 in fmpy), and it must shrink with the tolerance (at rtol 1e-8 it is ~1e-5): an input
      timing mismatch (e.g. one step shift) would give ~1e-4 and not shrink.
    """
    from fmpy import simulate_fmu
    rng = np.random.default_rng(13)
    hold, n_steps = 5, 500
    U = np.array([[smooth_inputs(j * hold)[n] for n in IN] for j in range(n_steps // hold)])
    U += rng.normal(0, [0.005, 0.005, 0.02, 0.002], U.shape)
    cs = {v: run_cs(plant(v, "cs"), lambda k: dict(zip(IN, U[k // hold])), n_steps)[1] for v in (2, 3)}
    assert np.array_equal(cs[2], cs[3])
    sig = _me_input_signal(U, hold, n_steps)
    me = {}
    for v in (2, 3):
        for rtol in (1e-8, 1e-12):
            res = simulate_fmu(str(plant_fmu_paths[v]), fmi_type="ModelExchange", stop_time=n_steps * H,
                               output_interval=H, relative_tolerance=rtol, input=sig, output=OUT,
                               record_events=False)
            assert np.allclose(res["time"], H * np.arange(n_steps + 1), rtol=0, atol=1e-12)
            me[v, rtol] = np.column_stack([res[n] for n in OUT])
    assert np.array_equal(me[2, 1e-12], me[3, 1e-12])
    scale = 1 + np.max(np.abs(cs[2]), axis=0)
    diff = {rtol: np.max(np.abs(me[2, rtol] - cs[2]) / scale) for rtol in (1e-8, 1e-12)}
    print("ME (CVode) vs CS, max |diff| / (1 + max|y|):", {k: f"{d:.2e}" for k, d in diff.items()})
    assert diff[1e-12] < 1e-9
    assert diff[1e-12] < diff[1e-8] / 100
