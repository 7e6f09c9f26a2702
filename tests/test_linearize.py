"""Trim and linearisation of the plant FMU (nwmr_cosim.analysis.linearize).

References independent of the FMU's C code:
* central finite differences of the FMU's own derivatives (fmi2GetDerivatives);
* the analytic Jacobian of the reduced model, derived here by hand from the paper's matrices
  (1)-(2) reduced by S(p) (see ``_paper_rhs``; the reduction itself is also evaluated
  numerically from the matrices and compared with the FMU's derivatives).
"""

import math

import numpy as np
import pytest

from nwmr_cosim.core.errors import UserError
from nwmr_cosim.analysis.linearize import PlantME, trim, velocity_subsystem

M0, I0, R, B, H = 4.5, 0.56, 0.042, 0.186, 0.110


@pytest.fixture(scope="module")
def plant():
    p = PlantME()
    yield p
    p.close()


def _paper_rhs(z_state, tau, m, I, h=H, r=R, b=B):
    """[x', y', phi', v', omega'] from the paper's (1)-(2) reduced by S: S^T (7).

    M z' = S^T Bbar tau - S^T (Mbar Sdot + Vbar S) z with M = S^T Mbar S (friction-free,
    tau_d = 0); evaluated with the matrices as printed in (2).
    """
    x, y, phi, v, w = z_state
    c, s = math.cos(phi), math.sin(phi)
    m1, m2 = m * h * s, m * h * c
    Mbar = np.array([[m, 0, m1], [0, m, -m2], [m1, -m2, I]])
    Vbar = np.array([[0, 0, m2 * w], [0, 0, m1 * w], [0, 0, 0]])
    Bbar = np.array([[c, c], [s, s], [b, -b]]) / r
    S = np.array([[c, 0], [s, 0], [0, 1]])
    Sdot = np.array([[-s * w, 0], [c * w, 0], [0, 0]])
    z = np.array([v, w])
    M = S.T @ Mbar @ S
    rhs = S.T @ Bbar @ np.asarray(tau) - S.T @ (Mbar @ Sdot + Vbar @ S) @ z
    zdot = np.linalg.solve(M, rhs)
    return np.array([v * c, v * s, w, zdot[0], zdot[1]])


def _analytic_jacobian(v, w, phi, m, I, h=H, r=R, b=B):
    """Hand-derived Jacobian of the reduced model (states x, y, phi, v, omega, theta_R,
    theta_L; inputs tau_R, tau_L, F_d, T_d).

    From S^T (Mbar Sdot + Vbar S) z = [m h w^2, -m h v w] (worked out from (2)):
        m v' = (tau_R + tau_L)/r - m h w^2 + F_d,   I w' = b (tau_R - tau_L)/r + m h v w + T_d
    """
    c, s = math.cos(phi), math.sin(phi)
    A = np.zeros((7, 7))
    A[0, 2], A[0, 3] = -v * s, c
    A[1, 2], A[1, 3] = v * c, s
    A[2, 4] = 1.0
    A[3, 4] = -2.0 * h * w
    A[4, 3], A[4, 4] = m * h * w / I, m * h * v / I
    A[5, 3], A[5, 4] = 1.0 / r, b / r
    A[6, 3], A[6, 4] = 1.0 / r, -b / r
    Bm = np.zeros((7, 4))
    Bm[3, :] = [1 / (m * r), 1 / (m * r), 1 / m, 0]
    Bm[4, :] = [b / (I * r), -b / (I * r), 0, 1 / I]
    return A, Bm


def test_fmu_derivatives_equal_paper_reduction(plant):
    """The FMU's v', omega' equal the reduction of the paper's matrices (2) at random points."""
    rng = np.random.default_rng(1)
    for params, (m, I) in (({}, (M0, I0)), ({"dm": 3.6, "dI": 0.01}, (M0 + 3.6, I0 + 0.01))):
        plant.set_parameters(params)
        for _ in range(5):
            xs = rng.uniform([-1, -1, -3, -1, -2], [1, 1, 3, 1, 2])
            tau = rng.uniform(-0.5, 0.5, 2)
            st = dict(zip(("x", "y", "phi", "v", "omega"), xs))
            d = plant.derivatives(st, {"tau_R": tau[0], "tau_L": tau[1]})
            ref = _paper_rhs(xs, tau, m, I)
            got = np.array([d[n] for n in ("x", "y", "phi", "v", "omega")])
            np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
    plant.set_parameters({})


@pytest.mark.parametrize("params,kind", [({}, "circle"), ({"dm": 3.6, "dI": 0.01}, "circle"),
                                          ({}, "straight")])
def test_directional_jacobian_equals_fd_and_analytic(plant, params, kind):
    plant.set_parameters(params)
    op = trim(plant, kind, v=0.42, omega=0.70, phi=0.9)
    dd = plant.linearize(op)
    fd = plant.linearize(op, method="fd")
    assert list(dd.state_labels) == ["x", "y", "phi", "v", "omega", "theta_R", "theta_L"]
    assert list(dd.input_labels) == ["tau_R", "tau_L", "F_d", "T_d"]
    for M in "ABCD":
        np.testing.assert_allclose(getattr(dd, M), getattr(fd, M), rtol=1e-6, atol=1e-7)
    m, I = M0 + params.get("dm", 0.0), I0 + params.get("dI", 0.0)
    w = 0.70 if kind == "circle" else 0.0
    A, Bm = _analytic_jacobian(0.42, w, 0.9, m, I)
    np.testing.assert_allclose(dd.A, A, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(dd.B, Bm, rtol=1e-12, atol=1e-13)
    # outputs: states are outputs, wheel speeds, actuated torques = inputs (no lag)
    outs = list(dd.output_labels)
    C, D = np.asarray(dd.C), np.asarray(dd.D)
    np.testing.assert_allclose(C[outs.index("omega_R")], A[5], atol=1e-13)
    assert D[outs.index("tau_R_act"), 0] == 1.0 and D[outs.index("tau_L_act"), 1] == 1.0
    plant.set_parameters({})


def test_jacobian_with_friction_and_lag_matches_fd(plant):
    """Friction (smooth Coulomb) and an actuator lag: the lag states are kept, FD agrees."""
    plant.set_parameters({"c_v": 0.01, "c_c": 0.02, "w_c": 0.5, "T_act": 0.02})
    op = trim(plant, "circle", v=0.42, omega=0.70)
    d = plant.derivatives(op.states, op.inputs)
    assert abs(d["v"]) < 1e-10 and abs(d["omega"]) < 1e-10
    assert abs(d["tau_R_lag"]) < 1e-10 and abs(d["tau_L_lag"]) < 1e-10
    dd = plant.linearize(op)
    fd = plant.linearize(op, method="fd")
    assert "tau_R_lag" in dd.state_labels
    for M in "ABCD":
        np.testing.assert_allclose(getattr(dd, M), getattr(fd, M), rtol=1e-6, atol=1e-6)
    vs = velocity_subsystem(dd)
    assert list(vs.state_labels) == ["v", "omega", "tau_R_lag", "tau_L_lag"]
    eig = np.linalg.eigvals(vs.A)
    assert np.sum(np.isclose(eig, -1 / 0.02)) == 2
    plant.set_parameters({})


def test_trim_torques_analytic(plant):
    """(tau_R + tau_L)/r = m h w^2 and b (tau_R - tau_L)/r = -m h v w on the circle."""
    for params in ({}, {"dm": 3.6, "dI": 0.01}):
        plant.set_parameters(params)
        m = M0 + params.get("dm", 0.0)
        op = trim(plant, "circle", v=0.42, omega=0.70)
        tR, tL = op.inputs["tau_R"], op.inputs["tau_L"]
        assert (tR + tL) / R == pytest.approx(m * H * 0.7 ** 2, rel=1e-12)
        assert B * (tR - tL) / R == pytest.approx(-m * H * 0.42 * 0.7, rel=1e-12)
        op = trim(plant, "straight", v=0.42)
        assert op.states["omega"] == 0.0
        assert abs(op.inputs["tau_R"]) < 1e-15 and abs(op.inputs["tau_L"]) < 1e-15
    plant.set_parameters({})


def test_velocity_subsystem_shape(plant):
    op = trim(plant, "circle")
    vs = velocity_subsystem(plant.linearize(op))
    assert list(vs.state_labels) == ["v", "omega"]
    assert list(vs.input_labels) == ["tau_R", "tau_L"]
    # the h-terms: the omega dynamics are locally unstable for v omega > 0
    assert np.max(np.linalg.eigvals(vs.A).real) > 0


def test_refusals(plant):
    with pytest.raises(UserError, match="unknown plant parameter 'mass'"):
        plant.set_parameters({"mass": 1.0})
    plant.set_parameters({})
    op = trim(plant, "straight")
    with pytest.raises(UserError, match="method"):
        plant.linearize(op, method="complex-step")
    with pytest.raises(UserError, match="trim kind"):
        trim(plant, "spiral")
    with pytest.raises(UserError, match="unknown plant state"):
        plant.derivatives({"z": 1.0}, {})
