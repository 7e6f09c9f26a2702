"""The analysis at the front door (issue 27, item 6): nc.inner_loop, nc.cascade_loop and
nc.loop_margins return python-control systems and plain numbers, checked against independent
computations: the closed-form PI loop of the paper's equations (59) on straight motion, and
frequency responses and eigenvalues assembled here with numpy and scipy from the plant's
linearisation (no control.feedback, series or c2d)."""

import math

import control as ct
import numpy as np
import pytest
from scipy.linalg import expm

import nwmr_cosim as nc
from nwmr_cosim import analysis as an
from nwmr_cosim.analysis.cascade_model import error_kinematics, outer_gain
from nwmr_cosim.controllers.ckc import CKC
from nwmr_cosim.controllers.pi import PIVelocityLoop

KP, KI, T = 30.0, 250.0, 0.01
M0 = 4.5
W = np.logspace(-1, math.log10(0.9 * math.pi / T), 25)      # rad/s, below Nyquist


def _fr(sys, w):
    return np.asarray(sys.frequency_response(w).complex).ravel()


@pytest.fixture(scope="module")
def circle():
    return an.plant_models(None, "circle", fd_check=False)["velocity"]


def _zoh(A, B, h):
    """ZOH discretisation through the block matrix exponential (Van Loan)."""
    n, m = B.shape
    E = expm(np.block([[A, B], [np.zeros((m, n + m))]]) * h)
    return E[:n, :n], E[:n, n:]


def _loops_by_hand(pv, w, sampled):
    """Per frequency: (L_v, L_omega, T) of the PI loop, loop-at-a-time as the analysis defines
    it (channel i broken at its PI output, the other closed), from A, B, C of the plant."""
    A, B, C = (np.asarray(m, float) for m in (pv.A, pv.B, pv.C))
    Bu = an.input_map(PIVelocityLoop())
    if sampled:
        A, Bd = _zoh(A, B @ Bu, T)
    else:
        Bd = B @ Bu
    out = []
    for wk in w:
        s = np.exp(1j * wk * T) if sampled else 1j * wk
        G = C @ np.linalg.solve(s * np.eye(len(A)) - A, Bd)
        c = ((KP + KI * T) * s - KP) / (s - 1) if sampled else KP + KI / s
        Ls = []
        for i in (0, 1):
            Ko = np.zeros((2, 2), complex)
            Ko[1 - i, 1 - i] = c                    # the other channel closed
            Gi = np.linalg.solve(np.eye(2) + G @ Ko, G)
            Ls.append(c * Gi[i, i])
        L = G * c
        out.append((Ls[0], Ls[1], np.linalg.solve(np.eye(2) + L, L)))
    return out


def test_inner_loop_on_straight_motion_is_the_closed_form_pi_loop():
    """(59) with tau = B^-1 M0 u on straight motion: v' = (m0 / m) u, so L_v = k (kP s + kI) / s^2,
    k = 1 nominal and 4.5 / 8.1 with the payload; sampled: L_v(z) = C(z) k T / (z - 1)."""
    for case, k in (("nominal", 1.0), ("payload", M0 / (M0 + 3.6))):
        L = nc.inner_loop("v", sampled=False, case=case, trim="straight")
        assert isinstance(L, ct.TransferFunction) and L.isctime()
        assert (L.input_labels, L.output_labels) == (["e_v"], ["v"])
        np.testing.assert_allclose(_fr(L, W), k * (KP * 1j * W + KI) / (1j * W) ** 2, rtol=1e-6)
        Ld = nc.inner_loop("v", case=case, trim="straight")
        assert Ld.dt == T
        z = np.exp(1j * W * T)
        np.testing.assert_allclose(_fr(Ld, W), ((KP + KI * T) * z - KP) / (z - 1) * k * T / (z - 1),
                                   rtol=1e-6)


@pytest.mark.parametrize("sampled", [False, True], ids=["continuous", "sampled"])
def test_inner_loop_on_the_circle_matches_a_numpy_frequency_response(circle, sampled):
    hand = _loops_by_hand(circle, W, sampled)
    for i, ch in enumerate(("v", "omega")):
        L = nc.inner_loop(ch, sampled=sampled)
        np.testing.assert_allclose(_fr(L, W), [h[i] for h in hand], rtol=1e-6)
        Tc = nc.inner_loop(ch, closed=True, sampled=sampled)
        assert Tc.input_labels == [f"{ch}_d"]
        np.testing.assert_allclose(_fr(Tc, W), [h[2][i, i] for h in hand], rtol=1e-6)
    Lm = nc.inner_loop(None, sampled=sampled)
    assert isinstance(Lm, ct.StateSpace) and (Lm.ninputs, Lm.noutputs) == (2, 2)
    resp = Lm.frequency_response(W).complex          # (2, 2, n)
    Bu = an.input_map(PIVelocityLoop())
    A, B, C = (np.asarray(m, float) for m in (circle.A, circle.B, circle.C))
    if sampled:
        A, Bd = _zoh(A, B @ Bu, T)
    else:
        Bd = B @ Bu
    for k, wk in enumerate(W):
        s = np.exp(1j * wk * T) if sampled else 1j * wk
        c = ((KP + KI * T) * s - KP) / (s - 1) if sampled else KP + KI / s
        np.testing.assert_allclose(resp[:, :, k], C @ np.linalg.solve(s * np.eye(len(A)) - A, Bd) * c,
                                   rtol=1e-6)


@pytest.mark.slow      # matplotlib's first figure
def test_python_control_works_on_the_inner_loop():
    L = nc.inner_loop()
    cp = ct.bode_plot(L, display_margins=True)
    assert isinstance(cp, ct.ControlPlot)
    gm, pm, wpc, wgc = ct.margin(L)
    m = nc.loop_margins(L)
    assert m["pm_deg"] == pytest.approx(pm, rel=1e-6) and m["w_gc"] == pytest.approx(wgc, rel=1e-6)
    # the sampled integrator + PI crosses -180 deg at the Nyquist frequency: GM = 4 / (T (2 kP + kI T))
    assert nc.loop_margins(nc.inner_loop(trim="straight"))["gm"] == pytest.approx(
        4.0 / (T * (2 * KP + KI * T)), rel=1e-6)
    r = ct.step_response(nc.inner_loop(closed=True), np.arange(0, 1.0, T))
    assert abs(float(np.asarray(r.outputs)[-1]) - 1.0) < 1e-3       # PI: no steady-state error


def test_loop_margins_are_the_hand_derived_ones():
    """L = (kP s + kI) / s^2: w_c^2 = (kP^2 + sqrt(kP^4 + 4 kI^2)) / 2, PM = atan(kP w_c / kI)."""
    wc = math.sqrt((KP ** 2 + math.sqrt(KP ** 4 + 4 * KI ** 2)) / 2)
    pm = math.degrees(math.atan(KP * wc / KI))
    m = nc.loop_margins(nc.inner_loop("v", sampled=False, trim="straight"))
    assert m["w_gc"] == pytest.approx(wc, rel=1e-6) and m["pm_deg"] == pytest.approx(pm, abs=1e-5)
    assert m["gm"] is None and m["delay_margin_s"] == pytest.approx(math.radians(pm) / wc, rel=1e-5)
    assert all(v is None or isinstance(v, float) for v in m.values())


def test_cascade_loop_poles_match_a_hand_built_closed_loop(circle):
    """CKC (57) + PI (59) + the plant's velocity linearisation + (18), continuous, assembled
    here: p_e' = A_e p_e + B_e z, x' = A x + B Bu u, q' = e, u = kP e + kI q, e = K_o p_e - z."""
    v_r, w_r = 0.42, 0.70
    Ae, Be = error_kinematics(v_r, w_r)
    Ko = outer_gain(CKC(), v_r, w_r)
    A, B, C = (np.asarray(m, float) for m in (circle.A, circle.B, circle.C))
    Bu = an.input_map(PIVelocityLoop())
    n = len(A)
    E = np.hstack([Ko, -C])                            # e = E [p_e; x]
    Bx = B @ Bu
    Acl = np.block([[Ae, Be @ C, np.zeros((3, 2))],
                    [Bx @ (KP * E[:, :3]), A + Bx @ (KP * E[:, 3:]), KI * Bx],
                    [E[:, :3], E[:, 3:], np.zeros((2, 2))]])
    sys = nc.cascade_loop("CKC", sampled=False)
    assert isinstance(sys, ct.StateSpace) and sys.nstates == 3 + n + 2
    key = lambda z: (round(z.real, 6), round(z.imag, 6))
    np.testing.assert_allclose(sorted(ct.poles(sys), key=key), sorted(np.linalg.eigvals(Acl), key=key),
                               rtol=1e-6, atol=1e-9)
    d = nc.cascade_loop("CKC")
    assert d.dt == T and np.all(np.abs(ct.poles(d)) < 1)
    # the sampled cascade's slowest mode is the continuous one's within the sampling's O(T) shift
    s_cont = max(ct.poles(sys).real)
    s_samp = max(np.log(ct.poles(d).astype(complex)).real / T)
    assert s_samp == pytest.approx(s_cont, rel=0.05)


@pytest.mark.parametrize("call, match", [
    (lambda: nc.inner_loop("x"), r"channel = 'x' is unknown; allowed: v, omega"),
    (lambda: nc.inner_loop(case="heavy"), r"case = 'heavy' is unknown; allowed: nominal, payload"),
    (lambda: nc.inner_loop(trim="square"), r"trim = 'square' is unknown; allowed: straight, circle"),
    (lambda: nc.inner_loop(actuator_lag=-1.0), r"actuator_lag = -1.0 is out of range"),
    (lambda: nc.inner_loop(actuator_lag=float("nan")), r"actuator_lag = nan is not allowed"),
    (lambda: nc.inner_loop(sampled="yes"), r"sampled = 'yes' is not a bool"),
    (lambda: nc.cascade_loop("AFNTSMDC"), r"controller = 'AFNTSMDC' is unknown; allowed: CKC, RSMKC"),
    (lambda: nc.cascade_loop(case=None), r"case = None is not a str; allowed: nominal, payload"),
    (lambda: nc.cascade_loop(sampled=1), r"sampled = 1 is not a bool"),
    (lambda: nc.loop_margins("L"), r"L = str is not a python-control system"),
    (lambda: nc.loop_margins(ct.ss(np.eye(2) * -1, np.eye(2), np.eye(2), 0)), r"L has 2 inputs"),
    (lambda: nc.loop_margins(ct.tf([1], [1, 0]), epsw=0), r"epsw = 0 is out of range"),
    (lambda: nc.loop_margins(ct.tf([1], [1, 0]), epsw="1"), r"epsw = '1' is not a number"),
    (lambda: nc.inner_loop(fmu=3), r"fmu = 3 is not a path"),
])
def test_bad_arguments_are_refused_in_one_line(call, match):
    with pytest.raises(nc.UserError, match=match) as exc:
        call()
    assert "\n" not in str(exc.value)
