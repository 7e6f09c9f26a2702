"""Loop analysis (nwmr_cosim.analysis): hand-derived margins, sampling theory, the outer-law
linearisation against the controllers' own code, and the linear predictions against the
nonlinear FMU co-simulation."""

import json
import math

import control as ct
import numpy as np
import pytest

from nwmr_cosim import analysis as an
from nwmr_cosim.controllers.ckc import CKC
from nwmr_cosim.controllers.pi import PIVelocityLoop
from nwmr_cosim.controllers.rsmkc import RSMKC
from nwmr_cosim.core.errors import UserError
from nwmr_cosim.laws.tracking import pe_dot
from nwmr_cosim.laws.trajectories import RefSample

KP, KI, T = 30.0, 250.0, 0.01


def _hand_pm(kP, kI):
    """Integrator + PI, L = (kP s + kI) / s^2: |L(j w)| = 1 gives
    w^4 = kP^2 w^2 + kI^2, w_c^2 = (kP^2 + sqrt(kP^4 + 4 kI^2)) / 2, and
    arg L = -180 deg + atan(kP w / kI), so PM = atan(kP w_c / kI)."""
    wc = math.sqrt((kP ** 2 + math.sqrt(kP ** 4 + 4 * kI ** 2)) / 2)
    return wc, math.degrees(math.atan(kP * wc / kI))


@pytest.fixture(scope="module")
def plants():
    return {"straight": an.plant_models(None, "straight", fd_check=False),
            "circle": an.plant_models(None, "circle", fd_check=False)}


def test_margins_integrator_pi_hand_derived():
    wc, pm = _hand_pm(KP, KI)          # 31.06 rad/s, 74.98 deg
    m = an.margins(ct.tf([KP, KI], [1, 0, 0]))
    assert m["w_gc"] == pytest.approx(wc, rel=1e-9)
    assert m["pm_deg"] == pytest.approx(pm, rel=1e-9)
    assert m["gm"] is None                       # phase never reaches -180 deg
    assert m["delay_margin_s"] == pytest.approx(math.radians(pm) / wc, rel=1e-9)
    # another gain pair, to rule out a lucky constant
    wc2, pm2 = _hand_pm(5.0, 40.0)
    m2 = an.margins(ct.tf([5.0, 40.0], [1, 0, 0]))
    assert m2["pm_deg"] == pytest.approx(pm2, rel=1e-9) and m2["w_gc"] == pytest.approx(wc2, rel=1e-9)


def test_fmu_loop_straight_v_channel_is_integrator_pi(plants):
    """On straight motion the v channel on the FMU linearisation is exactly z' = u (u =
    acceleration, tau = B^-1 M0 u): its margins are the hand-derived ones."""
    wc, pm = _hand_pm(KP, KI)
    loop = an.pi_loop(plants["straight"]["velocity"])
    m = an.margins(loop.channels["v"])
    assert m["pm_deg"] == pytest.approx(pm, abs=1e-6)
    assert m["w_gc"] == pytest.approx(wc, rel=1e-8)


def test_sampled_gain_margin_hand_derived(plants):
    """Sampled: L(z) = C(z) T/(z - 1) with C(z) = ((kP + kI T) z - kP)/(z - 1). At z = -1
    L = -T (2 kP + kI T) / 4, so GM = 4 / (T (2 kP + kI T)) = 6.4 at the Nyquist frequency."""
    gm = 4.0 / (T * (2 * KP + KI * T))
    Ld = ct.tf([KP + KI * T, -KP], [1, -1], T) * ct.c2d(ct.tf([1], [1, 0]), T)
    m = an.margins(Ld)
    assert m["gm"] == pytest.approx(gm, rel=1e-9)
    assert m["w_pc"] == pytest.approx(math.pi / T)
    loop = an.pi_loop(plants["straight"]["velocity"], sampled=True)
    assert an.margins(loop.channels["v"])["gm"] == pytest.approx(gm, rel=1e-6)


@pytest.mark.slow
def test_sampling_shrinks_margins(plants):
    """ZOH adds a lag of about w T / 2 at the crossover; one computation delay another w T."""
    for kind in ("straight", "circle"):
        pv = plants[kind]["velocity"]
        mc = an.loop_metrics(an.pi_loop(pv))
        md = an.loop_metrics(an.pi_loop(pv, sampled=True))
        mdd = an.loop_metrics(an.pi_loop(pv, sampled=True, computation_delay=True))
        for ch in ("v", "omega"):
            c, d, dd = mc["channels"][ch], md["channels"][ch], mdd["channels"][ch]
            assert d["pm_deg"] < c["pm_deg"]
            assert d["delay_margin_s"] < c["delay_margin_s"]
            assert c["gm"] is None and d["gm"] is not None        # inf -> finite
            zoh = math.degrees(d["w_gc"] * T / 2)
            # the discrete PI integrator leads a little: loss slightly below w T / 2
            assert 0.6 * zoh < c["pm_deg"] - d["pm_deg"] < 1.1 * zoh
            assert d["pm_deg"] - dd["pm_deg"] == pytest.approx(math.degrees(dd["w_gc"] * T), abs=0.5)
            assert dd["gm"] < d["gm"]
            assert d["ms"] > c["ms"] and dd["ms"] > d["ms"]
        assert md["stable"] and mc["stable"] and mdd["stable"]


def test_discrete_pi_model_matches_controller_code():
    """The sampled model's PI (discrete_tf) reproduces PIVelocityLoop.step sample by sample,
    and the input map is the controller's tau = B^-1 M0 u."""
    pi = PIVelocityLoop()
    e = np.sin(np.arange(50) * 0.3) * 0.01
    u_code = []
    probe = PIVelocityLoop(kP=KP, kI=KI)
    for ek in e:
        probe.step(ek, 0.0, 0.0, 0.0)
        u_code.append(probe.u1)
    C = an.pi_controller(pi, sampled=True)
    r = ct.forced_response(C, np.arange(50) * T, e)
    np.testing.assert_allclose(np.asarray(r.outputs).ravel(), u_code, rtol=1e-12, atol=1e-15)
    Bu = an.input_map(pi)
    Bmat = np.array([[1, 1], [0.186, -0.186]]) / 0.042
    np.testing.assert_allclose(Bmat @ Bu, np.diag([4.5, 0.56]), rtol=1e-12, atol=1e-14)


def test_payload_lowers_v_crossover(plants):
    pl = an.plant_models(an.CASES["payload"], "straight", fd_check=False)
    mn = an.margins(an.pi_loop(plants["straight"]["velocity"]).channels["v"])
    mp = an.margins(an.pi_loop(pl["velocity"]).channels["v"])
    # loop gain scaled by m0 / m = 4.5 / 8.1: hand result for kP, kI scaled by that factor
    k = 4.5 / 8.1
    wc, pm = _hand_pm(KP * k, KI * k)
    assert mp["w_gc"] == pytest.approx(wc, rel=1e-6) and mp["pm_deg"] == pytest.approx(pm, abs=1e-5)
    assert mp["w_gc"] < mn["w_gc"]


@pytest.mark.slow
def test_sweep_finds_sampled_gain_limit():
    """Lighter plant = higher loop gain: the sampled loop goes unstable at f_m = 1 / GM = 1/6.4.
    A coarse grid with a few bisection steps must bracket it."""
    sw = an.stability_sweep(factors=[0.1, 1.0], sampled=True, refine=6)
    lim = sw["mass"]["limits"]["unstable_low"]
    assert lim == pytest.approx(1 / 6.4, rel=0.05)
    assert sw["mass"]["limits"]["pm_below_min_low"] > lim


def _posture_for(pe, ref):
    xe, ye, phie = pe
    phi = ref.phi - phie
    c, s = math.cos(phi), math.sin(phi)
    return ref.x - (c * xe - s * ye), ref.y - (s * xe + c * ye), phi


@pytest.mark.parametrize("ctrl", [CKC(), RSMKC(switching="sat")], ids=["CKC", "RSMKC_sat"])
def test_outer_gain_matches_controller_code(ctrl):
    """K_o = d z_d / d p_e against central differences of the controller's own v_d, omega_d."""
    vr, wr = 0.42, 0.70
    ref = RefSample(0.0, 0.3, -0.2, 0.4, vr, wr, 0.0, 0.0)
    K = an.outer_gain(ctrl, vr, wr)
    h = 1e-6
    J = np.zeros((2, 3))
    for j in range(3):
        zs = []
        for sgn in (1, -1):
            pe = np.zeros(3)
            pe[j] = sgn * h
            ctrl.reset()
            ctrl.step(0.0, *_posture_for(pe, ref), vr, wr, ref)
            d = ctrl.diagnostics()
            zs.append(np.array([d["v_d"], d["omega_d"]]))
        J[:, j] = (zs[0] - zs[1]) / (2 * h)
    np.testing.assert_allclose(K, J, rtol=1e-6, atol=1e-7)


def test_error_kinematics_matches_tracking_model():
    vr, wr = 0.42, 0.70
    Ae, Be = an.error_kinematics(vr, wr)
    h = 1e-7
    f = lambda p, z: np.array(pe_dot(p[0], p[1], p[2], z[0], z[1], vr, wr))
    p0, z0 = np.zeros(3), np.array([vr, wr])
    for j in range(3):
        dp = np.zeros(3)
        dp[j] = h
        np.testing.assert_allclose((f(p0 + dp, z0) - f(p0 - dp, z0)) / (2 * h), Ae[:, j], atol=1e-8)
    for j in range(2):
        dz = np.zeros(2)
        dz[j] = h
        np.testing.assert_allclose((f(p0, z0 + dz) - f(p0, z0 - dz)) / (2 * h), Be[:, j], atol=1e-8)


def test_cascade_slow_modes_approach_kinematic_loop(plants):
    """With a much faster inner loop the cascade's slow eigenvalues tend to those of the
    kinematic loop A_e + B_e K_o (perfect velocity tracking), computed here directly."""
    vr, wr = 0.42, 0.70
    fast = CKC(kP=600.0, kI=90000.0)
    cas = an.cascade(fast, plants["circle"]["velocity"])
    Ae, Be = an.error_kinematics(vr, wr)
    kin = np.sort_complex(np.linalg.eigvals(Ae + Be @ an.outer_gain(fast, vr, wr)))
    p = ct.poles(cas.closed_loop)
    slow = np.sort_complex(p[np.abs(p) < 5])
    np.testing.assert_allclose(slow, kin, rtol=0.02)
    m = an.cascade_metrics(an.cascade(CKC(), plants["circle"]["velocity"], sampled=True))
    assert m["stable"] and 0.3 < m["decay_rate"] < 0.6


def test_nonlinear_velocity_step_matches_linear():
    """(i) 1 cm/s and 0.01 rad/s command steps on the circle trim through the PI on the FMU
    (nonlinear, co-simulated at 0.01 s): the linear sampled closed loop predicts every sample
    within 1e-3 of the step size (measured: about 4e-6 for v, 3e-5 for omega; the residual is
    second order in the step, e.g. m h omega^2)."""
    for dv, dw in ((0.01, 0.0), (0.0, 0.01)):
        r = an.nonlinear_velocity_step(dv, dw, duration=0.6)
        assert r["rel_error"] < 1e-3, r["rel_error"]
        # and the response is not trivially zero
        assert np.max(np.abs(r["v_nl" if dv else "omega_nl"])) > 0.9 * max(dv, dw)


def test_nonlinear_circle_decay_matches_slowest_eigenvalue():
    """(ii) CKC on the circle from (1, 1) mm, co-simulated 20 s: decay rate of the tracking
    error after the fast modes (window from 5 time constants of the second-slowest mode) vs
    the slowest eigenvalue of the sampled cascade, within 10 %. Two fits of the same data:
    Prony (x_e, y_e, phi_e share the modes; measured about 0.01 % off, and the frequency
    agrees too) and the plain slope of log ||p_e|| (about 1.5 % off, biased by the ripple of
    the complex pair)."""
    r = an.nonlinear_circle_decay(offset=1e-3, duration=20.0)
    assert r["rel_error"] < 0.10, (r["measured"], r["predicted"])
    assert abs(r["measured_loglinear"] - r["predicted"]) < 0.10 * r["predicted"]
    assert r["measured_omega"] == pytest.approx(r["predicted_omega"], rel=0.10)
    assert r["e_norm"][-1] < 0.01 * r["e_norm"][0]


def test_fit_decay_rate_known_signal():
    t = np.arange(0, 20, 0.01)
    y = np.vstack([np.exp(-0.3 * t) * np.cos(2 * t) + 0.2 * np.exp(-2 * t),
                   np.exp(-0.3 * t) * np.sin(2 * t + 0.4)])
    fit = an.fit_decay_rate(t, y, 2, 18)
    assert fit["sigma"] == pytest.approx(0.3, rel=1e-6)
    assert fit["omega"] == pytest.approx(2.0, rel=1e-6)


def test_cli_bad_output_dir(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(UserError) as exc:
        an.write_analysis(str(f / "sub"))
    assert "\n" not in str(exc.value) and "cannot be written" in str(exc.value)
    from nwmr_cosim.cli import main
    assert main(["analyze", "-o", str(f / "sub")]) == 2


@pytest.mark.slow
def test_cli_writes_results(tmp_path, monkeypatch):
    """The CLI writes analysis.json (finite numbers / null only), analysis.md and the PNGs;
    a reduced sweep and no co-simulation keep it short."""
    real = an.analyze
    monkeypatch.setattr(an.pipeline, "analyze", lambda: real(sweep_factors=[0.1, 1.0, 20.0], sweep_refine=2,
                                                    validate=False))
    assert an.write_analysis(str(tmp_path))
    res = json.loads((tmp_path / "analysis.json").read_text())
    c = res["inner_loop"]["nominal"]["circle"]
    for var in ("continuous", "sampled", "sampled_delay", "sampled_lag"):
        ch = c[var]["channels"]["v"]
        for key in ("pm_deg", "w_gc", "delay_margin_s", "ms", "bandwidth"):
            assert ch[key] is not None
        assert ch["step"]["SettlingTime"] > 0
        assert c[var]["mimo"]["ms"] >= 1.0 - 1e-3
    wc, pm = _hand_pm(KP, KI)
    assert res["inner_loop"]["nominal"]["straight"]["continuous"]["channels"]["v"]["pm_deg"] == \
        pytest.approx(pm, abs=1e-6)
    assert res["cascade"]["nominal"]["CKC"]["sampled"]["decay_rate"] > 0
    assert res["sweep"]["sampled"]["mass"]["limits"]["unstable_low"] is not None
    for f in res["figures"]:
        assert (tmp_path / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # every figure of the list but the co-simulation's (validate=False), in its order
    from nwmr_cosim.analysis.loop_figures import FIGURES
    assert res["figures"] == [f for f in FIGURES if f != "cascade_decay.png"]
    md = (tmp_path / "analysis.md").read_text()
    assert f"{c['sampled']['channels']['v']['pm_deg']:.1f}" in md
    assert not list(tmp_path.glob(".*.tmp"))
