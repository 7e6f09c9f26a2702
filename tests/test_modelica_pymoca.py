"""models/NWMR.mo through a second Modelica front end, pymoca (Modelica -> CasADi), simulated
with CasADi's CVODES integrator and compared with the plant FMU as tests/test_modelica.py does
for rumoca (its FMU drivers and tolerance rule are reused from there).

What is compiled: pymoca turns NWMR.Plant and the harnesses OpenLoopHarness /
OpenLoopHarnessLoaded (torques as functions of time) into implicit DAEs F(der(x), x, z, u, p,
t) = 0. Here the derivatives and algebraic variables are solved from F exactly, one equation
at a time (F is triangular in them and affine in each: ``_solve_triangular``), and the states
integrated with CVODES. pymoca 0.12 cannot compile the SampledHarness (it has no ``sample()``), so the
zero-order hold of that harness is done by the driver: NWMR.Plant's torque inputs are held at
tau(t_k) over [t_k, t_k + 0.01] (the signal the SampledHarness produces).

pymoca 0.12 predates CasADi 3.8 in two places, bridged here and nowhere else: it names the
CasADi function of the Modelica function ``NWMR.sat`` with the dot CasADi 3.8 refuses, and it
maps ``/`` to MX.__div__ (Python 2), which CasADi 3.8 no longer has.

Comparisons (tolerance as in test_modelica.py: each side's integration error is bounded by
running it at two accuracies; tol = 2 (bound_A + bound_B) + 1e-10 (1 + max|var|)):
  a. NWMR.Plant with held torques vs the FMI 2 CS FMU (same torque set at each communication
     point), default and OpenLoopHarnessLoaded parameters;
  b. OpenLoopHarness(Loaded) vs RK4 over the FMI 2 ME FMU's derivatives with the continuous
     torques;
  c. OpenLoopHarness(Loaded) vs the independent numpy transcription of test_modelica.py.
CVODES error bound: |run(rtol = atol = 1e-10) - run(1e-12)|.
"""

from __future__ import annotations

import re
import types

import numpy as np
import pytest

pymoca = pytest.importorskip("pymoca", reason="pymoca not installed (pip install pymoca)")
ca = pytest.importorskip("casadi")
pytest.importorskip("rumoca", reason="test_modelica.py's helpers need rumoca")

import test_modelica as TM  # noqa: E402  (FMU drivers, numpy reference, tolerance rule)

TOL_FINE, TOL_COARSE = 1e-12, 1e-10
pytestmark = [pytest.mark.slow, pytest.mark.exhaustive]


def _compile(name):
    """pymoca's CasADi model of class `name` of models/NWMR.mo."""
    import pymoca.parser
    import pymoca.backends.casadi.generator as gen

    class CasadiNames(types.ModuleType):
        """casadi, with Function names CasADi 3.8 accepts ("NWMR.sat" -> "NWMR_sat")."""
        def __getattr__(self, k):
            return getattr(ca, k)

        @staticmethod
        def Function(fname, *args, **kw):
            return ca.Function(re.sub(r"\W", "_", fname) if isinstance(fname, str) else fname, *args, **kw)

    saved_ca, saved_div = gen.ca, gen.OP_MAP["/"]
    gen.ca, gen.OP_MAP["/"] = CasadiNames("casadi"), "__truediv__"
    try:
        return gen.generate(pymoca.parser.parse(TM.MODEL_FILE.read_text()), name)
    finally:
        gen.ca, gen.OP_MAP["/"] = saved_ca, saved_div


def _solve_triangular(eqs, unknowns):
    """Solve residuals eqs = 0 for unknowns when they can be ordered so that each equation, in
    turn, holds one unknown not yet solved, affinely (pymoca's DAE of NWMR.mo is of this kind:
    explicit algebraic equations, derivatives times a mass or an inertia). Exact: no iteration.
    Returns the unknowns' expressions in the known symbols, in the order of `unknowns`."""
    eqs, todo, sol = list(eqs), list(range(len(unknowns))), {}
    while todo:
        for ei, e in enumerate(eqs):
            hit = [j for j in todo if ca.depends_on(e, unknowns[j])]
            if len(hit) != 1:
                continue
            w = unknowns[hit[0]]
            a = ca.jacobian(e, w)
            assert not ca.depends_on(a, w), f"{w.name()} enters its equation nonlinearly"
            value = -ca.substitute(e, w, ca.MX(0)) / a
            sol[hit[0]] = value
            todo.remove(hit[0])
            eqs = [ca.substitute(q, w, value) for k, q in enumerate(eqs) if k != ei]
            break
        else:
            raise AssertionError(f"no equation left with one unknown: {[unknowns[j].name() for j in todo]}")
    assert not eqs or all(ca.is_zero(ca.simplify(q)) for q in eqs), "more equations than unknowns"
    return [sol[j] for j in range(len(unknowns))]


class Compiled:
    """A pymoca model as dx = f(x, u, t; p) and outputs y = g(x, u, t; p), names without the
    'plant.' prefix."""

    def __init__(self, model, overrides=None):
        sym = lambda vs: [v.symbol for v in vs]  # noqa: E731
        strip = lambda s: s.name().removeprefix("plant.")  # noqa: E731
        self.x, self.dx, self.z = sym(model.states), sym(model.der_states), sym(model.alg_states)
        self.u, self.t = sym(model.inputs), model.time
        self.state_names = [strip(s) for s in self.x]
        self.alg_names = [strip(s) for s in self.z]
        self.input_names = [strip(s) for s in self.u]
        P = sym(model.parameters)
        self.params = {strip(p): v.value for p, v in zip(P, model.parameters)}
        vals = [ca.MX(float((overrides or {}).get(strip(p), v.value)))
                if not isinstance(v.value, ca.MX) else v.value for p, v in zip(P, model.parameters)]
        for _ in range(3):                         # m = m0 + dm, I = I0 + dI
            vals = ca.substitute(vals, P, vals)
        self.p = {strip(p): float(ca.evalf(v)) for p, v in zip(P, vals)}
        eqs = ca.substitute(list(model.equations), P, vals)
        nu = len(self.u)
        xs, us, ts = ca.MX.sym("x", len(self.x)), ca.MX.sym("u", max(nu, 1)), ca.MX.sym("t")
        known = ca.vertcat(*self.x, *self.u, self.t)
        eqs = ca.substitute(eqs, [known], [ca.vertcat(xs, *([us[:nu]] if nu else []), ts)])
        sol = _solve_triangular(eqs, [*self.dx, *self.z])
        n = len(self.x)
        self.f = ca.Function("f", [xs, us, ts], [ca.vertcat(*sol[:n])])
        self.g = ca.Function("g", [xs, us, ts], [ca.vertcat(*sol[n:])])
        self.xs, self.us, self.ts = xs, us, ts

    def x0(self):
        """Initial states from the initial equations of NWMR.Plant (x = x0, ..., lags 0)."""
        p = self.p
        return np.array([p["x0"], p["y0"], p["phi0"], p["v0"], p["omega0"], 0, 0, 0, 0], float)

    def integrator(self, h, tol):
        """CVODES over [0, h] from the state x0 with p = (u, t0): the model sees time t0 + t."""
        nu = self.us.numel()
        q = ca.MX.sym("q", nu + 1)
        dae = {"x": self.xs, "p": q, "t": self.ts,
               "ode": self.f(self.xs, q[:nu], q[nu] + self.ts)}
        return ca.integrator("I", "cvodes", dae, 0.0, h, {"abstol": tol, "reltol": tol,
                                                         "max_num_steps": 100000})

    def outputs(self, x, u, t):
        z = np.asarray(self.g(x, u, t)).ravel()
        row = dict(zip(self.state_names, x))
        row.update(zip(self.alg_names, z))
        return row


def _run(model, tol, held):
    """Values of the plant's outputs on TM.GRID; held=True: torques held at tau(t_k) (the
    SampledHarness), else the harness's own continuous torques."""
    assert model.state_names == TM.STATES
    integ = model.integrator(TM.H_COMM, tol)
    x, rows = model.x0(), []
    for k in range(TM.N_COMM + 1):
        t = k * TM.H_COMM
        u = [TM.tau_R_sig(t), TM.tau_L_sig(t), 0.0, 0.0] if held else [0.0]
        rows.append(model.outputs(x, u, t))
        if k < TM.N_COMM:
            x = np.asarray(integ(x0=x, p=[*u, t])["xf"]).ravel()
    return {n: np.array([r[n] for r in rows]) for n in dict.fromkeys(TM.STATES + TM.OUTPUTS)}


def _pair(model, held):
    fine, coarse = _run(model, TOL_FINE, held), _run(model, TOL_COARSE, held)
    return fine, {n: float(np.max(np.abs(coarse[n] - fine[n]))) for n in fine}


@pytest.fixture(scope="module")
def loaded_params():
    """The OpenLoopHarnessLoaded plant modifiers, as pymoca resolved them."""
    m = Compiled(_compile("NWMR.Examples.OpenLoopHarnessLoaded"))
    p = {k: m.p[k] for k in TM.PARAMS}
    assert p["dm"] == 3.6 and p["T_act"] == 0.02 and p["tau_max"] == 0.45 and p["x0"] == 0.5
    return p


def test_pymoca_compiles_the_plant_balanced():
    m = _compile("NWMR.Plant")
    assert [s.symbol.name() for s in m.states] == TM.STATES
    assert [s.symbol.name() for s in m.inputs] == TM.INPUTS
    assert len(m.equations) == len(m.der_states) + len(m.alg_states)
    values = {p.symbol.name(): p.value for p in m.parameters}
    from fmu_build.plant_variables import REALS
    table = {v.name: v for v in REALS}
    for k in TM.PARAMS:                      # defaults identical to the FMU's
        assert float(values[k]) == table[k].start, k


@pytest.mark.parametrize("loaded,n_sub", [(False, 4), (True, 16)])
def test_plant_with_held_torques_matches_fmu_cs(fmu2, loaded_params, loaded, n_sub):
    import fmpy
    path, md = fmu2
    plant = _compile("NWMR.Plant")
    params = loaded_params if loaded else None
    model = Compiled(plant, params)
    p = {k: model.p[k] for k in TM.PARAMS}
    mo, mo_err = _pair(model, held=True)
    fmu, fmu_err = TM._pair(TM._run_cs, fmpy, path, md, p, n_sub=n_sub)
    TM._assert_close(f"pymoca Plant (held torques{', loaded' if loaded else ''})", mo, "FMI2 CS", fmu,
                     mo_err, fmu_err, TM.OUTPUTS)


def test_a_one_percent_mass_error_fails_the_comparison(fmu2):
    """The tolerance is tight enough to see a model error: the pymoca plant with m0 1 % off
    disagrees with the FMU run with the true m0."""
    import fmpy
    path, md = fmu2
    model = Compiled(_compile("NWMR.Plant"), {"m0": 4.5 * 1.01})
    p = {**{k: model.p[k] for k in TM.PARAMS}, "m0": 4.5}
    mo, mo_err = _pair(model, held=True)
    fmu, fmu_err = TM._pair(TM._run_cs, fmpy, path, md, p, n_sub=4)
    with pytest.raises(AssertionError, match="disagree"):
        TM._assert_close("pymoca Plant (m0 + 1 %)", mo, "FMI2 CS", fmu, mo_err, fmu_err, TM.STATES[:5])


@pytest.mark.parametrize("name,n_sub", [("NWMR.Examples.OpenLoopHarness", 5),
                                        ("NWMR.Examples.OpenLoopHarnessLoaded", 20)])
def test_continuous_harness_matches_fmu_me_and_the_numpy_reference(fmu2, name, n_sub):
    import fmpy
    path, md = fmu2
    model = Compiled(_compile(name))
    assert model.input_names == []           # the harness drives the plant itself
    p = {k: model.p[k] for k in TM.PARAMS}
    mo, mo_err = _pair(model, held=False)
    fmu, fmu_err = TM._pair(TM._run_me_rk4, fmpy, path, md, p, n_sub=n_sub)
    TM._assert_close("pymoca " + name, mo, "FMI2 ME + RK4", fmu, mo_err, fmu_err, TM.OUTPUTS)
    ref_c, ref_f = TM._reference(p, 20), TM._reference(p, 40)
    ref_err = {n: np.max(np.abs(ref_c[n] - ref_f[n])) for n in TM.STATES}
    TM._assert_close("pymoca " + name, mo, "numpy RK4", ref_f, mo_err, ref_err, TM.STATES)


@pytest.fixture(scope="module")
def fmu2():
    from fmpy import read_model_description
    from nwmr_cosim.fmi.plant import bundled_fmu
    path = bundled_fmu(fmi_version=2)
    return path, read_model_description(path)
