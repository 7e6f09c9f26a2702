"""models/NWMR.mo, checked with the rumoca Modelica compiler, and compared with the plant FMU.

What is checked
  1. rumoca parses and compiles the package without diagnostics; the plant is structurally
     balanced (equations == unknowns, matched, no algebraic loops) with the FMU's states,
     inputs, outputs, parameter names, units and defaults (fmu_build/plant_variables.py).
  2. The harnesses simulate in rumoca and follow an independent numpy transcription of the
     equations (classic RK4), default and non-default parameters; overrides of tunable
     parameters (dm, dI, c_v) propagate into the derived m = m0 + dm, I = I0 + dI.
  3. Modelica vs FMU (skipped until `nwmr_cosim.fmi.plant` exists):
     a. SampledHarness (torques sampled at t = k*0.01 and held) vs the FMI 2 CS FMU with the
        same torque set at each communication point: identical input signals, so the only
        differences are the two integrators' errors;
     b. OpenLoopHarness (continuous torques) vs the FMI 2 ME FMU's derivatives driven by the
        continuous torques at every RK4 stage.

Tolerances (no fixed fudge numbers): this plant is very sensitive to perturbations (the
m h v omega term drives omega up to ~2 rad/s and phi to ~34 rad in 10 s; a half-step delay of
the input moves x by 0.2 m), so every comparison bounds each side's integration error by
running that side twice at two accuracies and taking the difference:
  - rumoca, explicit RK-like adaptive solver: error of the run at rtol = atol = 1e-12 is
    bounded by |run(1e-10) - run(1e-12)| (error falls with the tolerance, measured ~40x
    per factor 100, so the coarse-fine difference bounds the fine run's error);
  - RK4 (numpy reference, FMU CS internal sub-steps, RK4 over the FMU ME derivatives): error
    of the run at step h/2 is bounded by |run(h) - run(h/2)| (RK4 is 4th order: the error
    falls 16x when h halves, >= ~8x observed where the tanh friction is steep; any ratio
    >= 2 makes this a bound).
  tol(var) = 2 * (bound_A + bound_B) + 1e-10 * (1 + max|var|): factor 2 = safety margin on
  the bounds, the last term is floating-point round-off over ~1e4 steps.
An equation or parameter mismatch shows up as a difference of order 1e-3..1e0, far above these
tolerances (~1e-9 .. 1e-6).
"""

from __future__ import annotations

import ctypes
import math
from pathlib import Path

import numpy as np
import pytest

rm = pytest.importorskip("rumoca")

ROOT = Path(__file__).resolve().parents[1]
MODEL_FILE = ROOT / "models" / "NWMR.mo"

T_END = 10.0
H_COMM = 0.01                      # communication / sampling period of the harnesses
N_COMM = int(round(T_END / H_COMM))
GRID = np.arange(N_COMM + 1) * H_COMM

STATES = ["x", "y", "phi", "v", "omega", "theta_R", "theta_L", "tau_R_lag", "tau_L_lag"]
INPUTS = ["tau_R", "tau_L", "F_d", "T_d"]
OUTPUTS = ["x", "y", "phi", "v", "omega", "theta_R", "theta_L",
           "omega_R", "omega_L", "tau_R_act", "tau_L_act"]
PARAMS = ["m0", "I0", "r", "b", "h", "dm", "dI", "c_v", "c_c", "w_c", "T_act", "tau_max",
          "x0", "y0", "phi0", "v0", "omega0"]

RUMOCA_TOL_FINE, RUMOCA_TOL_COARSE = 1e-12, 1e-10


def tau_R_sig(t):
    return 0.3 + 0.2 * math.sin(2.0 * t)


def tau_L_sig(t):
    return 0.3 + 0.2 * math.cos(3.0 * t)


# ----------------------------------------------------------------------------- rumoca side

@pytest.fixture(scope="module")
def session():
    return rm.Session()


def _load(session, name):
    return session.load(str(MODEL_FILE), model=name)


def _plant_params(model):
    """Plant parameter values of a compiled harness, as rumoca resolved them (modifiers applied)."""
    return {p: model.parameters["plant." + p].value for p in PARAMS}


def _simulate(model, tol, params=None, post_event=True):
    """rumoca run on [0, 10] s; values of the plant's variables on GRID.

    At a sampling event rumoca records the instant twice (before and after the event);
    post_event picks the value after it (the input just set), otherwise the value before it.
    """
    res = model.simulate(t=(0.0, T_END), dt=H_COMM, params=params,
                         config=rm.SimConfig(solver="rk-like", rtol=tol, atol=tol))
    t = np.asarray(res.time)
    side = "right" if post_event else "left"
    idx = np.searchsorted(t, GRID + (1e-9 if post_event else -1e-9), side=side)
    idx = idx - 1 if post_event else idx
    idx = np.clip(idx, 0, len(t) - 1)
    assert np.all(np.abs(t[idx] - GRID) < 1e-9), "rumoca result misses communication points"
    names = dict.fromkeys(STATES + OUTPUTS)
    return {n: np.asarray(res["plant." + n])[idx] for n in names}


def _rumoca_pair(model, params=None, post_event=True):
    """Fine run, and the per-variable bound on its error |coarse - fine|."""
    fine = _simulate(model, RUMOCA_TOL_FINE, params, post_event)
    coarse = _simulate(model, RUMOCA_TOL_COARSE, params, post_event)
    return fine, {n: np.max(np.abs(coarse[n] - fine[n])) for n in fine}


# ------------------------------------------------------------- independent numpy reference

def _sat(u, tau_max):
    return u if tau_max <= 0 else max(-tau_max, min(tau_max, u))


def _rhs(s, u_R, u_L, p):
    """The plant of the contract, transcribed independently of the .mo and of the C model."""
    x, y, phi, v, w, th_R, th_L, l_R, l_L = s
    m, inertia, r, b, h = p["m0"] + p["dm"], p["I0"] + p["dI"], p["r"], p["b"], p["h"]
    lag = p["T_act"] > 0
    a_R = l_R if lag else _sat(u_R, p["tau_max"])
    a_L = l_L if lag else _sat(u_L, p["tau_max"])
    w_R, w_L = (v + b * w) / r, (v - b * w) / r
    tf_R = p["c_v"] * w_R + p["c_c"] * math.tanh(w_R / p["w_c"])
    tf_L = p["c_v"] * w_L + p["c_c"] * math.tanh(w_L / p["w_c"])
    dv = ((a_R - tf_R + a_L - tf_L) / r - m * h * w * w) / m
    dw = (b * ((a_R - tf_R) - (a_L - tf_L)) / r + m * h * v * w) / inertia
    dl_R = (_sat(u_R, p["tau_max"]) - l_R) / p["T_act"] if lag else 0.0
    dl_L = (_sat(u_L, p["tau_max"]) - l_L) / p["T_act"] if lag else 0.0
    return np.array([v * math.cos(phi), v * math.sin(phi), w, dv, dw, w_R, w_L, dl_R, dl_L])


_DONE = {}


def _once(what, p, n_sub, compute):
    """compute() once per process for one `what`, parameter set p and n_sub (the rumoca and the
    pymoca comparisons use the same references and FMU runs); a copy each time."""
    key = (what, tuple(sorted(p.items())), n_sub)
    if key not in _DONE:
        _DONE[key] = compute()
    return {n: v.copy() for n, v in _DONE[key].items()}


def _reference(p, n_sub):
    """Classic RK4 with step H_COMM/n_sub and the continuous torques; states on GRID."""
    return _once("reference", p, n_sub, lambda: _reference_run(p, n_sub))


def _reference_run(p, n_sub):
    hs = H_COMM / n_sub
    s = np.array([p["x0"], p["y0"], p["phi0"], p["v0"], p["omega0"], 0, 0, 0, 0], float)
    out = [s]
    for k in range(N_COMM):
        for j in range(n_sub):
            t = k * H_COMM + j * hs
            f = lambda tt, ss: _rhs(ss, tau_R_sig(tt), tau_L_sig(tt), p)  # noqa: E731
            k1 = f(t, s)
            k2 = f(t + hs / 2, s + hs / 2 * k1)
            k3 = f(t + hs / 2, s + hs / 2 * k2)
            k4 = f(t + hs, s + hs * k3)
            s = s + hs / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(s)
    a = np.array(out)
    return {n: a[:, i] for i, n in enumerate(STATES)}


def test_reference_rhs_is_the_reduction_of_the_papers_matrices():
    """Ties the numpy reference (and so, through the tests below, the .mo) to eq. (1)-(2):
    S^T Mbar S zdot = S^T Bbar tau + d - S^T (Mbar Sdot + Vbar S) z, computed numerically with
    the paper's matrices at random states. This fixes the signs of the h-terms:
    S^T (Mbar Sdot + Vbar S) z = [m h omega^2, -m h v omega] (design.md prints them negated)."""
    rng = np.random.default_rng(2)
    p = dict(m0=4.5, I0=0.56, r=0.042, b=0.186, h=0.110, dm=3.6, dI=0.01, c_v=0.0, c_c=0.0,
             w_c=0.1, T_act=0.0, tau_max=0.0)
    m, inertia, r, b, h = p["m0"] + p["dm"], p["I0"] + p["dI"], p["r"], p["b"], p["h"]
    for _ in range(20):
        phi, v, w = rng.uniform(-4, 4), rng.uniform(-1, 1), rng.uniform(-3, 3)
        tau = rng.uniform(-1, 1, 2)
        c, s_ = math.cos(phi), math.sin(phi)
        m1, m2 = m * h * s_, m * h * c
        Mbar = np.array([[m, 0, m1], [0, m, -m2], [m1, -m2, inertia]])
        Vbar = np.array([[0, 0, m2 * w], [0, 0, m1 * w], [0, 0, 0]])
        Bbar = np.array([[c, c], [s_, s_], [b, -b]]) / r
        S = np.array([[c, 0], [s_, 0], [0, 1]])
        Sdot = np.array([[-s_ * w, 0], [c * w, 0], [0, 0]])
        z = np.array([v, w])
        hterm = S.T @ (Mbar @ Sdot + Vbar @ S) @ z
        np.testing.assert_allclose(hterm, [m * h * w**2, -m * h * v * w], atol=1e-12)
        zdot = np.linalg.solve(S.T @ Mbar @ S, S.T @ Bbar @ tau - hterm)
        d = _rhs(np.array([0, 0, phi, v, w, 0, 0, 0, 0]), tau[0], tau[1], p)
        np.testing.assert_allclose(d[3:5], zdot, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(d[0:3], S @ z, atol=1e-15)


def _tolerance(values, *bounds):
    return 2.0 * sum(bounds) + 1e-10 * (1.0 + np.max(np.abs(values)))


def _assert_close(name_a, a, name_b, b, bounds_a, bounds_b, names):
    report = []
    for n in names:
        diff = np.max(np.abs(a[n] - b[n]))
        tol = _tolerance(b[n], bounds_a[n], bounds_b[n])
        report.append((n, diff, tol))
    lines = "\n".join(f"  {n:10s} max|diff| = {d:.3e}  tol = {t:.3e}" for n, d, t in report)
    print(f"\n{name_a} vs {name_b}:\n{lines}")
    bad = [n for n, d, t in report if not d <= t]
    assert not bad, f"{name_a} vs {name_b} disagree on {bad}:\n{lines}"


# ------------------------------------------------------------------------ 1. structure

def test_validate_has_no_diagnostics():
    diags = rm.validate(str(MODEL_FILE))
    assert [d for d in diags if d.level == "error"] == [], [d.message for d in diags]


@pytest.mark.parametrize("name", ["NWMR.Plant",
                                  "NWMR.Examples.OpenLoopHarness",
                                  "NWMR.Examples.SampledHarness",
                                  "NWMR.Examples.OpenLoopHarnessLoaded",
                                  "NWMR.Examples.SampledHarnessLoaded"])
def test_models_are_balanced(session, name):
    st = _load(session, name).structure()
    assert st.is_balanced and st.is_matched, (st.n_equations, st.n_unknowns)
    assert st.n_equations == st.n_unknowns
    assert st.n_algebraic_loops == 0
    assert st.n_states == len(STATES)


def test_plant_interface_matches_fmu_variable_table(session):
    plant = _load(session, "NWMR.Plant")
    assert plant.states.names == STATES
    assert plant.inputs.names == INPUTS
    assert set(plant.outputs.names) | set(STATES[:7]) == set(OUTPUTS)

    variables = pytest.importorskip("fmu_build.plant_variables")
    table = {v.name: v for v in variables.REALS}
    for p in PARAMS:
        info = plant.parameters[p]
        assert info.value == pytest.approx(table[p].start, abs=0), p
        assert info.unit == table[p].unit, p
        assert table[p].causality == "parameter", p
    for n in INPUTS + OUTPUTS:
        view = plant.inputs if n in INPUTS else plant.states if n in STATES else plant.outputs
        assert view[n].unit == table[n].unit, n
        assert table[n].causality == ("input" if n in INPUTS else "output"), n
    for n in STATES:
        assert plant.states[n].unit == table[n].unit and table[n].state, n
    # every FMU input, output and Real parameter exists in the Modelica plant
    assert set(variables.INPUTS) == set(INPUTS)
    assert set(variables.OUTPUTS) == set(OUTPUTS)
    assert {v.name for v in variables.REALS if v.causality == "parameter"} == set(PARAMS)


def test_time_varying_input_override_is_not_supported():
    """rumoca 0.10.2 cannot drive a top-level input with a time signal: that is why the
    harness models exist. If this starts passing, the Plant can be driven directly."""
    plant = rm.Session().load(str(MODEL_FILE), model="NWMR.Plant")
    with pytest.raises(rm.SimulationError, match="time-varying inputs"):
        plant.simulate(t=(0.0, 1.0), dt=0.1, inputs={"tau_R": tau_R_sig, "tau_L": tau_L_sig,
                                                       "F_d": 0.0, "T_d": 0.0})


# ------------------------------------------------------ 2. rumoca vs numpy reference

@pytest.mark.slow
@pytest.mark.parametrize("name", ["NWMR.Examples.OpenLoopHarness",
                                  "NWMR.Examples.OpenLoopHarnessLoaded"])
def test_harness_matches_independent_reference(session, name):
    model = _load(session, name)
    p = _plant_params(model)
    if name.endswith("Loaded"):     # the non-default set really is non-default
        assert p["dm"] == 3.6 and p["dI"] == 0.01 and p["c_v"] > 0 and p["c_c"] > 0
        assert p["T_act"] > 0 and p["tau_max"] > 0 and p["x0"] != 0 and p["omega0"] != 0
    mo, mo_err = _rumoca_pair(model)
    ref_c, ref_f = _reference(p, 20), _reference(p, 40)
    ref_err = {n: np.max(np.abs(ref_c[n] - ref_f[n])) for n in STATES}
    _assert_close("rumoca " + name, mo, "numpy RK4", ref_f, mo_err, ref_err, STATES)


@pytest.mark.slow
def test_tunable_parameter_overrides_propagate(session):
    """dm, dI, c_v set at simulate time (no recompilation) must reach m = m0 + dm etc."""
    model = _load(session, "NWMR.Examples.OpenLoopHarness")
    over = {"dm": 3.6, "dI": 0.01, "c_v": 0.003}
    p = {**_plant_params(model), **over}
    params = {"plant." + k: v for k, v in over.items()}
    mo, mo_err = _rumoca_pair(model, params=params)
    ref_c, ref_f = _reference(p, 20), _reference(p, 40)
    ref_err = {n: np.max(np.abs(ref_c[n] - ref_f[n])) for n in STATES}
    _assert_close("rumoca OpenLoopHarness+overrides", mo, "numpy RK4", ref_f, mo_err, ref_err,
                  STATES)
    default = _simulate(model, RUMOCA_TOL_COARSE)
    assert np.max(np.abs(default["x"] - mo["x"])) > 1e-2      # the override did change the run
    with pytest.raises(rm.StructuralParamError):              # T_act: change it by a modifier
        model.simulate(t=(0.0, 1.0), dt=0.1, params={"plant.T_act": 0.05})


# --------------------------------------------------------------------- 3. vs the FMU

@pytest.fixture(scope="module")
def fmu2():
    try:
        from nwmr_cosim.fmi.plant import bundled_fmu
    except ImportError as exc:
        pytest.skip(f"plant FMU not available yet (nwmr_cosim.fmi.plant: {exc})")
    fmpy = pytest.importorskip("fmpy")
    path = bundled_fmu(fmi_version=2)
    md = fmpy.read_model_description(path)
    return path, md


def _vr(md):
    return {v.name: v.valueReference for v in md.modelVariables}


def _instantiate(fmpy, path, md, kind, p, n_sub=None):
    from fmpy.fmi2 import FMU2Model, FMU2Slave
    unzipdir = fmpy.extract(path)
    cls = FMU2Slave if kind == "cs" else FMU2Model
    ident = (md.coSimulation if kind == "cs" else md.modelExchange).modelIdentifier
    fmu = cls(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=ident,
              instanceName=f"nwmr_{kind}")
    fmu.instantiate()
    vr = _vr(md)
    fmu.setupExperiment(startTime=0.0, stopTime=T_END)
    fmu.setReal([vr[k] for k in PARAMS], [float(p[k]) for k in PARAMS])
    if n_sub is not None:
        fmu.setInteger([vr["n_substeps"]], [int(n_sub)])
    fmu.enterInitializationMode()
    fmu.setReal([vr["tau_R"], vr["tau_L"], vr["F_d"], vr["T_d"]],
                [tau_R_sig(0.0), tau_L_sig(0.0), 0.0, 0.0])
    fmu.exitInitializationMode()
    return fmu, unzipdir


def _run_cs(fmpy, path, md, p, n_sub):
    """Manual master: at each t_k set the analytic torque, record outputs, doStep(t_k, 0.01)."""
    fmu, _ = _instantiate(fmpy, path, md, "cs", p, n_sub)
    vr = _vr(md)
    out_vr = [vr[n] for n in OUTPUTS]
    rows = []
    for k in range(N_COMM + 1):
        t = k * H_COMM
        fmu.setReal([vr["tau_R"], vr["tau_L"]], [tau_R_sig(t), tau_L_sig(t)])
        rows.append(fmu.getReal(out_vr))
        if k < N_COMM:
            fmu.doStep(currentCommunicationPoint=t, communicationStepSize=H_COMM)
    fmu.terminate()
    fmu.freeInstance()
    a = np.array(rows)
    return {n: a[:, i] for i, n in enumerate(OUTPUTS)}


def _run_me_rk4(fmpy, path, md, p, n_sub):
    """RK4 (step 0.01/n_sub) over the ME FMU's derivatives, torques evaluated at every stage."""
    return _once(("me_rk4", str(path)), p, n_sub, lambda: _me_rk4_run(fmpy, path, md, p, n_sub))


def _me_rk4_run(fmpy, path, md, p, n_sub):
    fmu, _ = _instantiate(fmpy, path, md, "me", p)
    vr = _vr(md)
    while True:                                   # FMI 2 ME: event iteration after init
        r = fmu.newDiscreteStates()
        if not r[0]:                              # newDiscreteStatesNeeded
            break
    fmu.enterContinuousTimeMode()
    nx = md.numberOfContinuousStates
    x = np.zeros(nx)
    dx = np.zeros(nx)
    px = x.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
    pdx = dx.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
    in_vr = [vr["tau_R"], vr["tau_L"]]
    out_vr = [vr[n] for n in OUTPUTS]
    fmu.getContinuousStates(px, nx)

    def f(t, s):
        fmu.setTime(t)
        fmu.setReal(in_vr, [tau_R_sig(t), tau_L_sig(t)])
        x[:] = s
        fmu.setContinuousStates(px, nx)
        fmu.getDerivatives(pdx, nx)
        return dx.copy()

    hs = H_COMM / n_sub
    s = x.copy()
    rows = []
    for k in range(N_COMM + 1):
        t = k * H_COMM
        f(t, s)                                   # sets time, inputs, states for the outputs
        rows.append(fmu.getReal(out_vr))
        if k == N_COMM:
            break
        for j in range(n_sub):
            tt = t + j * hs
            k1 = f(tt, s)
            k2 = f(tt + hs / 2, s + hs / 2 * k1)
            k3 = f(tt + hs / 2, s + hs / 2 * k2)
            k4 = f(tt + hs, s + hs * k3)
            s = s + hs / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    fmu.terminate()
    fmu.freeInstance()
    a = np.array(rows)
    return {n: a[:, i] for i, n in enumerate(OUTPUTS)}


def _pair(run, *args, n_sub):
    fine, coarse = run(*args, n_sub=2 * n_sub), run(*args, n_sub=n_sub)
    return fine, {n: np.max(np.abs(coarse[n] - fine[n])) for n in fine}


@pytest.mark.parametrize("name,n_sub", [("NWMR.Examples.SampledHarness", 4),
                                        ("NWMR.Examples.SampledHarnessLoaded", 16)])
def test_sampled_harness_matches_fmu_cs(session, fmu2, name, n_sub):
    """Same piecewise-constant torques on both sides; FMU CS sub-steps n_sub and 2*n_sub."""
    import fmpy
    path, md = fmu2
    model = _load(session, name)
    p = _plant_params(model)
    mo, mo_err = _rumoca_pair(model)
    fmu, fmu_err = _pair(_run_cs, fmpy, path, md, p, n_sub=n_sub)
    _assert_close("rumoca " + name, mo, "FMI2 CS", fmu, mo_err, fmu_err, OUTPUTS)


def test_sampled_harness_matches_fmpy_simulate_fmu(session, fmu2):
    """fmpy.simulate_fmu with an input table on the 0.01 s grid: fmpy applies the table value
    at each communication point (zero-order hold) and records the outputs after doStep, i.e.
    before the next input is set, so compare with rumoca's pre-event values."""
    import fmpy
    path, md = fmu2
    model = _load(session, "NWMR.Examples.SampledHarness")
    mo, mo_err = _rumoca_pair(model, post_event=False)
    sig = np.array([(t, tau_R_sig(t), tau_L_sig(t), 0.0, 0.0) for t in GRID],
                   dtype=[("time", float), ("tau_R", float), ("tau_L", float),
                          ("F_d", float), ("T_d", float)])
    runs = {}
    for n_sub in (4, 8):
        res = fmpy.simulate_fmu(path, fmi_type="CoSimulation", start_time=0.0, stop_time=T_END,
                                output_interval=H_COMM, input=sig, output=OUTPUTS,
                                start_values={"n_substeps": n_sub})
        assert len(res) == N_COMM + 1 and np.allclose(res["time"], GRID, atol=1e-9)
        runs[n_sub] = {n: np.asarray(res[n]) for n in OUTPUTS}
    fmu_err = {n: np.max(np.abs(runs[4][n] - runs[8][n])) for n in OUTPUTS}
    _assert_close("rumoca SampledHarness (pre-event)", mo, "fmpy.simulate_fmu CS", runs[8],
                  mo_err, fmu_err, OUTPUTS)


@pytest.mark.slow
@pytest.mark.parametrize("name,n_sub", [("NWMR.Examples.OpenLoopHarness", 5),
                                        ("NWMR.Examples.OpenLoopHarnessLoaded", 20)])
def test_continuous_harness_matches_fmu_me(session, fmu2, name, n_sub):
    """Continuous torques on both sides: rumoca vs RK4 over the FMU's ME derivatives."""
    import fmpy
    path, md = fmu2
    model = _load(session, name)
    p = _plant_params(model)
    mo, mo_err = _rumoca_pair(model)
    fmu, fmu_err = _pair(_run_me_rk4, fmpy, path, md, p, n_sub=n_sub)
    _assert_close("rumoca " + name, mo, "FMI2 ME + RK4", fmu, mo_err, fmu_err, OUTPUTS)
