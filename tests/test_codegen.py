"""nwmr_cosim.export.codegen: the traced CasADi functions and their generated C against the Python
float path (the second implementation is the Python code itself, evaluated on floats).

Exact equality is asserted everywhere (design.md found bit-for-bit agreement of the SX trace
and the float code); the worst relative difference is printed (pytest -s) for the report.
"""

import math
import random
import zlib

import numpy as np
import pytest

casadi = pytest.importorskip("casadi")

from codegen_c import STANDARD_HEADERS, CFunction, compile_functions, have_gcc, includes  # noqa: E402

from nwmr_cosim.export import codegen
from nwmr_cosim.controllers import CONTROLLERS, make_controller  # noqa: E402
from nwmr_cosim.laws.disturbance import DisturbanceSource  # noqa: E402
from nwmr_cosim.core.errors import UserError  # noqa: E402
from nwmr_cosim.export.fmus import controller_variables, reference_variables  # noqa: E402
from nwmr_cosim.laws.trajectories import FigureEight, make_trajectory  # noqa: E402

# every controller with every choice it has (structure constants of the trace)
CONFIGS = [("CKC", {}), ("CKC", {"pi_output": "force"}),
           ("RSMKC", {}), ("RSMKC", {"switching": "sat"}), ("RSMKC", {"pi_output": "force"}),
           ("CSMDC", {}), ("CSMDC", {"switching": "sgn"}),
           ("AFNTSMDC", {}), ("AFNTSMDC", {"switching": "sgn"}),
           ("AFNTSMDC", {"robust_term": "literal"}),
           ("AFNTSMDC", {"robust_term": "literal", "switching": "sgn"})]
IDS = [n + "".join(f"-{v}" for v in kw.values()) for n, kw in CONFIGS]
N_SAMPLES = 3000
WORST = {}


def _pvec(model, **changes):
    return np.array([changes.get(q.name, q.start) for q in model.parameters])


def _samples(n, nx, name, seed):
    """Closed-loop-like inputs plus edge rows (x_e = y_e = 0, s inside the layer)."""
    rng = random.Random(seed)
    traj = FigureEight()
    rows, xs = [], []
    for i in range(n):
        t = rng.uniform(0, 40)
        r = traj.sample(t)
        if i % 10 == 0:       # robot exactly on the reference: x_e = y_e = 0
            d = (0.0, 0.0, 0.0 if i % 20 == 0 else rng.uniform(-0.2, 0.2))
        elif i % 10 == 5:     # far off: RSMKC's det B_r guard, large errors
            d = (rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-3, 3))
        else:
            sc = 10 ** rng.uniform(-4, -0.5)
            d = (rng.uniform(-sc, sc), rng.uniform(-sc, sc), rng.uniform(-3 * sc, 3 * sc))
        if i % 10 == 3:       # next to RSMKC's singularity det B_r = -(k_r1 + v_r x_e) = 0
            xe = -(0.40 + rng.uniform(-2e-3, 2e-3)) / r.v
            d = (-xe * math.cos(r.phi), -xe * math.sin(r.phi), 0.0)
        u = [r.x + d[0], r.y + d[1], r.phi + d[2] + (2 * math.pi * rng.randint(-2, 2)),
             r.v + rng.uniform(-.2, .2), r.omega + rng.uniform(-.5, .5),
             r.x, r.y, r.phi, r.v, r.omega, r.dv, r.domega]
        rows.append((t, u))
        if name == "AFNTSMDC":
            xs.append([rng.uniform(0, 30) for _ in range(nx)])
        else:
            xs.append([rng.uniform(-0.5, 0.5) for _ in range(nx)])
    return rows, xs


def _python_step(ctrl, t, u, x):
    from nwmr_cosim.laws.trajectories import RefSample
    ctrl.set_x(list(x))
    tau = ctrl.step(t, *u[:5], RefSample(t, *u[5:]))
    d = ctrl.diagnostics()
    return list(tau) + [d[k] for k in ctrl.DIAGNOSTICS], ctrl.get_x()


def _record(key, a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    rel = np.abs(a - b) / np.maximum(np.abs(a), 1e-300)
    WORST[key] = max(WORST.get(key, 0.0), float(np.max(rel, initial=0.0)))
    print(f"{key}: worst relative difference {WORST[key]:.3g}")


@pytest.mark.parametrize("name,kw", CONFIGS, ids=IDS)
def test_sx_function_equals_float_path(name, kw):
    model = codegen.controller_model(name, **kw)
    ctrl = make_controller(name, **kw)
    nx = len(model.states)
    # crc32, not hash(): str hashes are salted per process, and a failure must be replayable
    seed = zlib.crc32(IDS[CONFIGS.index((name, kw))].encode())
    rows, xs = _samples(N_SAMPLES, nx, name, seed=seed)
    T = np.array([[t for t, _ in rows]])
    U = np.array([u for _, u in rows]).T
    P = np.tile(_pvec(model)[:, None], (1, len(rows)))
    X = np.array(xs).T.reshape(nx, len(rows))
    Y, XN = (np.array(m) for m in model.step.map(len(rows))(T, U, P, X))
    ref_y, ref_x = zip(*(_python_step(ctrl, t, u, x) for (t, u), x in zip(rows, xs)))
    ref_y, ref_x = np.array(ref_y).T, np.array(ref_x).T.reshape(nx, len(rows))
    _record(f"SX {'/'.join(IDS[CONFIGS.index((name, kw))].split('-'))}", ref_y, Y)
    np.testing.assert_array_equal(Y, ref_y, err_msg=f"outputs, _samples seed={seed}")
    np.testing.assert_array_equal(XN, ref_x, err_msg=f"next states, _samples seed={seed}")
    # init(p) is the Python reset state
    ctrl.reset()
    np.testing.assert_array_equal(np.array(model.init(_pvec(model))).ravel(), ctrl.get_x())


def test_sx_uses_parameters_not_constants():
    """A gain given to the traced function as p acts like the same gain in the constructor."""
    model = codegen.controller_model("AFNTSMDC")
    rows, xs = _samples(200, 4, "AFNTSMDC", seed=5)
    gains = {"K1[1]": 5.0, "gamma": 1.4, "rho": 0.6, "varrho[2]": 0.1, "m0": 5.5, "zeta[3]": 0.9}
    ctrl = make_controller("AFNTSMDC", K1=(5.0, 4.0), gamma=1.4, rho=0.6, varrho=(0.04, 0.1),
                           m0=5.5, zeta=(0.3, 0.4, 0.9, 0.5))
    p = _pvec(model, **gains)
    for (t, u), x in zip(rows, xs):
        y, xn = model.step(t, u, p, x)
        ref_y, ref_x = _python_step(ctrl, t, u, x)
        assert np.array(y).ravel().tolist() == ref_y
        assert np.array(xn).ravel().tolist() == ref_x


def test_variables_match_the_pythonfmu_fmus():
    for name in CONTROLLERS:
        model = codegen.controller_model(name)
        vs = controller_variables(name)
        assert [q.name for q in model.inputs] == vs["inputs"]
        assert [q.name for q in model.outputs] == vs["outputs"]
        assert {q.name: q.start for q in model.parameters} == vs["parameters"]
        assert model.model_identifier == f"NWMR_{name}" and model.kind == "sampled"
        assert model.period == 0.01
        # same units and descriptions as the pythonfmu FMU's variables
        from nwmr_cosim.export.interfaces import controller_config
        config, _ = controller_config(name, {})
        table = {v["name"]: v for v in config["variables"]}
        for q in model.inputs + model.outputs + model.parameters:
            assert q.description == table[q.name]["description"]
            assert q.unit == (table[q.name].get("unit") or "1")
        tunable = {q.name for q in model.parameters if q.tunable}
        assert tunable == {v["name"] for v in config["variables"]
                           if v.get("variability") == "tunable"}
    for name in codegen.TRACEABLE_REFERENCES:
        model = codegen.reference_model(name)
        vs = reference_variables(name)
        assert [q.name for q in model.outputs] == vs["outputs"] and not model.inputs
        assert {q.name: q.start for q in model.parameters} == vs["parameters"]


def test_parameter_ranges_are_the_constructors():
    """Each Param's declared range refuses exactly what the constructor refuses."""
    model = codegen.controller_model("AFNTSMDC")
    by = {q.name: q for q in model.parameters}
    assert (by["gamma"].lo, by["gamma"].hi, by["gamma"].lo_open, by["gamma"].hi_open) == \
        (1.0, 2.0, True, True)
    assert (by["c_hat0[1]"].lo, by["c_hat0[1]"].lo_open, by["c_hat0[1]"].tunable) == \
        (0.0, False, False)
    assert by["switching"].integer and by["switching"].lo == by["switching"].hi == 0.0
    for name in CONTROLLERS:
        model = codegen.controller_model(name)
        for q in model.parameters:
            if q.integer:
                continue
            base = q.name.split("[")[0]
            for edge, ok in ((q.lo, not q.lo_open), (q.hi, not q.hi_open)):
                if edge is None:
                    continue
                kw = _kwargs_with(name, model, q.name, edge)
                if ok:
                    make_controller(name, **kw)
                else:
                    with pytest.raises(UserError, match=f"^{base} = "):
                        make_controller(name, **kw)


def _kwargs_with(name, model, var, value):
    ctrl = make_controller(name)
    base = var.split("[")[0]
    cur = getattr(ctrl, base)
    if "[" in var:
        i = int(var.split("[")[1].rstrip("]")) - 1
        cur = tuple(value if j == i else c for j, c in enumerate(cur))
        return {base: cur}
    return {base: value}


def _ref_rows(traj, n, seed):
    rng = random.Random(seed)
    ts = [rng.uniform(-10, 300) for _ in range(n)] + [k * 0.01 for k in range(0, 3000, 7)]
    return ts


@pytest.mark.parametrize("name,kw", [("circle", {}), ("circle", {"omega": -1.1, "phi0": 0.4}),
                                     ("line", {"phi0": 2.0}), ("figure_eight", {}),
                                     ("figure_eight", {"size": 1.5, "omega": 1.2})])
def test_reference_function_equals_sample(name, kw):
    model = codegen.reference_model(name, **kw)
    traj = make_trajectory(name, **kw)
    ts = _ref_rows(traj, 3000, 1)
    p = np.tile(_pvec(model)[:, None], (1, len(ts)))
    f = model.step.map(len(ts))
    Y = np.array(f(np.array([ts]), np.zeros((0, len(ts))), p, np.zeros((0, len(ts))))[0])
    ref = np.array([[r.x, r.y, r.phi, r.v, r.omega, r.dv, r.domega]
                    for r in map(traj.sample, ts)]).T
    _record(f"SX reference {name}", ref, Y)
    np.testing.assert_array_equal(Y, ref)


def _sources():
    from nwmr_cosim.scenario.scenario import builtin
    return [("paper shock", builtin("disturbance").disturbances),
            ("steps", DisturbanceSource(kinds=("step", "constant", "halfsine"),
                                        channels=("F_d", "T_d", "both"),
                                        amplitude=(1.5, -0.7, 2.0), t_start=(1.0, 0.0, 3.0),
                                        t_end=(2.5, math.inf, 3.75), frequency=(0.0, 0.0, 2.0)))]


@pytest.mark.parametrize("label,dist", _sources(), ids=["shock", "steps"])
def test_disturbance_function_equals_sample(label, dist):
    from nwmr_cosim.scenario.scenario import disturbance_source
    model = codegen.disturbance_model(dist)
    src = dist if isinstance(dist, DisturbanceSource) else disturbance_source(dist)
    ts = _ref_rows(None, 2000, 2) + [e + d for it in src.items for e in it[3:5]
                                     if math.isfinite(e) for d in (-2e-9, -1e-9, 0.0, 1e-9, 2e-9)]
    p = _pvec(model)
    Y = np.array([np.array(model.step(t, [], p, [])[0]).ravel() for t in ts])
    ref = np.array([src.sample(t) for t in ts])
    _record(f"SX disturbance {label}", ref, Y)
    np.testing.assert_array_equal(Y, ref)


def test_untraceable_is_refused_with_one_line():
    with pytest.raises(UserError, match="reference = 'spline' cannot be traced"):
        codegen.reference_model("spline")
    with pytest.raises(UserError, match="gamma = 3"):
        codegen.controller_model("AFNTSMDC", gamma=3)


# ---------------------------------------------------------------------------------------------
# generated C

def _plant_step(s, tau, h=0.01, m=4.5, I=0.56, r=0.042, b=0.186):
    """Nominal (11) + kinematics (4), Euler: a closed-loop-like input sequence."""
    x, y, phi, v, w = s
    dv = (tau[0] + tau[1]) / (r * m)
    dw = b * (tau[0] - tau[1]) / (r * I)
    return [x + h * v * math.cos(phi), y + h * v * math.sin(phi), phi + h * w,
            v + h * dv, w + h * dw]


@pytest.mark.slow
@pytest.mark.skipif(not have_gcc(), reason="gcc not available")
@pytest.mark.parametrize("name,kw", CONFIGS, ids=IDS)
def test_generated_c_equals_python_in_closed_loop(name, kw, tmp_path):
    model = codegen.controller_model(name, **kw)
    lib, src = compile_functions([model.init, model.step], tmp_path, stem="ctrl")
    assert set(includes(src)) <= STANDARD_HEADERS, includes(src)
    assert "math.h" in includes(src)
    init, step = CFunction(lib, model.init), CFunction(lib, model.step)
    ctrl = make_controller(name, **kw)
    traj = make_trajectory("circle")
    p = _pvec(model)
    (x_c,) = init(p)
    np.testing.assert_array_equal(x_c, ctrl.get_x())
    r0 = traj.sample(0.0)
    s = [r0.x - 0.1, r0.y - 0.1, r0.phi, 0.0, 0.0]
    tuned = {"CKC": ("ke2", 2.5), "RSMKC": ("kr1", 0.5), "CSMDC": ("kc[1]", 15.0),
             "AFNTSMDC": ("K1[1]", 6.0)}[name]
    worst = 0.0
    for n in range(1500):
        t = n * 0.01
        if n == 700:                  # a gain change mid-run keeps the state (retuned)
            pname, val = tuned
            base = pname.split("[")[0]
            new = (val,) + tuple(getattr(ctrl, base))[1:] if "[" in pname else val
            ctrl = ctrl.retuned(**{base: new})
            p = _pvec(model, **{pname: val})
        r = traj.sample(t)
        u = s + [r.x, r.y, r.phi, r.v, r.omega, r.dv, r.domega]
        y_c, x_c = step([t], u, p, x_c)
        tau = ctrl.step(t, *s, r)
        d = ctrl.diagnostics()
        y_py = np.array(list(tau) + [d[k] for k in ctrl.DIAGNOSTICS])
        worst = max(worst, float(np.max(np.abs(y_c - y_py) / np.maximum(np.abs(y_py), 1e-300))))
        np.testing.assert_array_equal(y_c, y_py, err_msg=f"sample {n}")
        np.testing.assert_array_equal(x_c, ctrl.get_x(), err_msg=f"state after sample {n}")
        s = _plant_step(s, tau)
    print(f"C {name} {kw}: worst relative difference {worst:.3g} over 1500 closed-loop samples")
    if kw.get("robust_term") != "literal":    # the literal (32) diverges (design.md)
        assert abs(s[0] - traj.sample(15.0).x) < 0.2     # the loop really tracked


@pytest.mark.slow
@pytest.mark.skipif(not have_gcc(), reason="gcc not available")
def test_generated_c_sources_equal_python(tmp_path):
    models = [(codegen.reference_model(n), make_trajectory(n)) for n in codegen.TRACEABLE_REFERENCES]
    label, dist = _sources()[1]
    lib, src = compile_functions([m.step for m, _ in models]
                                 + [codegen.disturbance_model(dist).step], tmp_path, "src")
    assert set(includes(src)) <= STANDARD_HEADERS
    for model, traj in models:
        f = CFunction(lib, model.step)
        p = _pvec(model)
        for n in range(0, 4000, 3):
            t = n * 0.01
            r = traj.sample(t)
            (y,), _ = f([t], [], p, [])[:1], None
            np.testing.assert_array_equal(y, [r.x, r.y, r.phi, r.v, r.omega, r.dv, r.domega])
    dm = codegen.disturbance_model(dist)
    f = CFunction(lib, dm.step)
    p = _pvec(dm)
    for n in range(0, 600):
        t = n * 0.01
        np.testing.assert_array_equal(f([t], [], p, [])[0], dist.sample(t))


# ---------------------------------------------------------------------------------------------
# a user's own controller (examples/kanayama_torque.py)

def _example_class():
    import importlib.util
    from pathlib import Path
    path = Path(__file__).resolve().parents[1] / "examples" / "kanayama_torque.py"
    spec = importlib.util.spec_from_file_location("kanayama_torque", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.KanayamaTorque


def test_example_controller_runs_in_the_master():
    from nwmr_cosim.sim.master import Master
    cls = _example_class()
    with Master() as m:
        r = m.run(cls(), make_trajectory("circle"), duration=10.0, offset=(-0.10, -0.10, 0.0))
    assert r.ok
    tail = slice(-200, None)
    assert max(np.abs(r.errors[k][tail]).max() for k in ("x_e", "y_e")) < 0.01


@pytest.mark.slow
@pytest.mark.skipif(not have_gcc(), reason="gcc not available")
def test_example_controller_traces_and_its_c_matches_python(tmp_path):
    cls = _example_class()
    with pytest.raises(UserError, match="^kz = -1"):
        codegen.controller_model(cls, kz=-1)
    model = codegen.controller_model(cls(kx=2.0))       # an instance: its values are defaults
    assert model.model_identifier == "NWMR_KanayamaTorque"
    assert model.states == ("started", "v_d_prev", "omega_d_prev")
    by = {q.name: q for q in model.parameters}
    assert by["kx"].start == 2.0 and by["kx"].lo == 0.0 and by["kx"].lo_open and by["kx"].tunable
    assert not by["period"].tunable
    assert [q.name for q in model.outputs] == ["tau_R", "tau_L", *cls.DIAGNOSTICS]
    lib, src = compile_functions([model.init, model.step], tmp_path, "user")
    assert set(includes(src)) <= STANDARD_HEADERS
    init, step = CFunction(lib, model.init), CFunction(lib, model.step)
    ctrl = cls(kx=2.0)
    traj = make_trajectory("figure_eight")
    p = _pvec(model)
    (x_c,) = init(p)
    r0 = traj.sample(0.0)
    s = [r0.x - 0.05, r0.y + 0.05, r0.phi + 0.1, 0.0, 0.0]
    for n in range(2000):
        t = n * 0.01
        if n == 900:
            ctrl = ctrl.retuned(kz=12.0)
            p = _pvec(model, kz=12.0)
        r = traj.sample(t)
        y_c, x_c = step([t], s + [r.x, r.y, r.phi, r.v, r.omega, r.dv, r.domega], p, x_c)
        tau = ctrl.step(t, *s, r)
        d = ctrl.diagnostics()
        np.testing.assert_array_equal(y_c, list(tau) + [d[k] for k in cls.DIAGNOSTICS],
                                      err_msg=f"sample {n}")
        np.testing.assert_array_equal(x_c, ctrl.get_x())
        s = _plant_step(s, tau)
    assert abs(s[0] - traj.sample(20.0).x) < 0.05


def test_source_parameter_ranges_are_the_constructors():
    model = codegen.reference_model("figure_eight")
    by = {q.name: q for q in model.parameters}
    assert (by["size"].lo, by["size"].lo_open, by["omega"].lo) == (0.0, True, 0.0)
    # the physical bounds (issue 28 item 18) are declared too, so the FMU refuses what the
    # constructor refuses
    assert (by["size"].hi, by["omega"].hi) == (1e4, 100.0)
    assert (by["x0"].lo, by["x0"].hi) == (-1e6, 1e6)
    assert (by["time_grid"].lo, by["time_grid"].lo_open) == (0.0, False)
    with pytest.raises(UserError, match=r"^size = 0.0 is out of range; allowed: \(0, 10000\]"):
        make_trajectory("figure_eight", size=0.0)
    with pytest.raises(UserError, match=r"^x0 = 2000000.0 is out of range; allowed: a number "
                                        r"in \[-1e\+06, 1e\+06\]"):
        make_trajectory("figure_eight", x0=2e6)
    circle = {q.name: q for q in codegen.reference_model("circle").parameters}
    assert (circle["omega"].lo, circle["omega"].hi, circle["omega"].nonzero) == (-100.0, 100.0, True)
    dm = codegen.disturbance_model(_sources()[1][1])
    assert {q.name: q.start for q in dm.parameters}["t_end[2]"] == 1e300   # inf -> T_END_NEVER


def test_code_bypassing_the_ops_layer_is_refused():
    """math.cos of a symbol silently gives NaN; the build-time self-check catches it."""
    import math as _m
    cls = _example_class()

    class Sloppy(cls):
        name = "Sloppy"

        def step(self, t, x, y, phi, v, omega, ref):
            tau = super().step(t, x, y, phi, v, omega, ref)
            return tau[0] + 0.0 * _m.cos(phi), tau[1]

    class Branchy(cls):
        name = "Branchy"

        def step(self, t, x, y, phi, v, omega, ref):
            tau = super().step(t, x, y, phi, v, omega, ref)
            return (tau[0] if x > 0 else -tau[0]), tau[1]

    with pytest.raises(UserError, match=r"^Sloppy: the traced function differs .*tau_R = nan"):
        codegen.controller_model(Sloppy)
    with pytest.raises(UserError, match="^Branchy: the code branches on a signal"):
        codegen.controller_model(Branchy)


def test_reference_time_grid_snap():
    """time_grid as in the pythonfmu reference FMU: a t within 1e-9 grid steps of k * grid is
    evaluated at k * grid; time_grid = 0 turns the snap off."""
    model = codegen.reference_model("figure_eight")
    traj = make_trajectory("figure_eight")
    names = [q.name for q in model.parameters]
    p = _pvec(model)
    p_off = p.copy()
    p_off[names.index("time_grid")] = 0.0
    for k in (0, 1, 250, 1999):
        t = k * 0.01
        exact = [getattr(traj.sample(t), a) for a in ("x", "y", "phi", "v", "omega", "dv",
                                                      "domega")]
        for dt in (3e-12, -3e-12):
            y = np.array(model.step(t + dt, [], p, [])[0]).ravel()
            np.testing.assert_array_equal(y, exact)
            y_off = np.array(model.step(t + dt, [], p_off, [])[0]).ravel()
            r = traj.sample(t + dt)
            np.testing.assert_array_equal(y_off, [r.x, r.y, r.phi, r.v, r.omega, r.dv, r.domega])
        # outside the tolerance: not snapped
        y = np.array(model.step(t + 1e-6, [], p, [])[0]).ravel()
        assert y[0] == traj.sample(t + 1e-6).x
