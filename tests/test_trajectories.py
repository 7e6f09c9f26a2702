"""Reference trajectories: (15)-(17), analytic derivatives, continuity, refusals, factory."""

import math
import pickle
from pathlib import Path

import numpy as np
import pytest

from nwmr_cosim.core.errors import UserError
from nwmr_cosim.laws.trajectories import (TRAJECTORIES, Circle, FigureEight, Line, RefSample, Spline,
                                     make_trajectory)

WAYPOINTS = [(0.0, 0.0), (1.0, 0.4), (1.6, 1.5), (0.7, 2.2), (-0.5, 1.6), (-0.2, 0.6)]


def all_trajectories():
    return [Circle(), Circle(radius=0.8, omega=-0.5, x0=1.0, y0=-2.0, phi0=2.0), Line(),
            Line(speed=0.5, phi0=-2.5), FigureEight(), FigureEight(size=1.0, omega=0.6, x0=0.3),
            Spline(), Spline(WAYPOINTS, speed=0.4),
            Spline(WAYPOINTS, times=[0.0, 2.0, 5.0, 7.0, 10.0, 12.5])]


def _unwrap_diff(a, b):
    return (a - b + math.pi) % (2 * math.pi) - math.pi


@pytest.mark.parametrize("traj", all_trajectories(), ids=repr)
def test_kinematics_15_to_17_by_central_differences(traj):
    """x_r', y_r', phi_r' = v_r cos phi_r, v_r sin phi_r, omega_r; v_r', omega_r' = dv, domega."""
    rng = np.random.default_rng(1)
    h = 1e-5
    knots = getattr(traj, "times", [])
    t_hi = traj.times[-1] + 3.0 if knots else 25.0
    checked = 0
    for t in rng.uniform(-2.0 if knots else 0.0, t_hi, 60):
        if any(abs(t - k) < 10 * h for k in knots):
            continue   # x''' of a cubic spline jumps at the knots
        a, m, b = traj.sample(t - h), traj.sample(t), traj.sample(t + h)
        assert m.v > 0
        # phi_r must be continuous: its difference quotient is the raw one, not off by 2 pi
        assert (b.x - a.x) / (2 * h) == pytest.approx(m.v * math.cos(m.phi), abs=1e-7)
        assert (b.y - a.y) / (2 * h) == pytest.approx(m.v * math.sin(m.phi), abs=1e-7)
        assert (b.phi - a.phi) / (2 * h) == pytest.approx(m.omega, abs=1e-6)
        assert (b.v - a.v) / (2 * h) == pytest.approx(m.dv, abs=1e-6)
        assert (b.omega - a.omega) / (2 * h) == pytest.approx(m.domega, abs=1e-5)
        # (16)-(17) from finite differences of the position alone
        xd = (b.x - a.x) / (2 * h)
        yd = (b.y - a.y) / (2 * h)
        xdd = (b.x - 2 * m.x + a.x) / h ** 2
        ydd = (b.y - 2 * m.y + a.y) / h ** 2
        assert math.hypot(xd, yd) == pytest.approx(m.v, abs=1e-7)
        assert (xd * ydd - xdd * yd) / (xd ** 2 + yd ** 2) == pytest.approx(m.omega, abs=2e-3)
        checked += 1
    assert checked > 40


@pytest.mark.parametrize("traj", all_trajectories(), ids=repr)
def test_phi_continuous_and_matches_direction(traj):
    t_end = traj.times[-1] + 2 if hasattr(traj, "times") else 40.0
    ts = np.linspace(-1.0 if hasattr(traj, "times") else 0.0, t_end, 8001)
    s = [traj.sample(t) for t in ts]
    phis = np.array([q.phi for q in s])
    dt = ts[1] - ts[0]
    wmax = max(abs(q.omega) for q in s)
    assert np.max(np.abs(np.diff(phis))) <= wmax * dt * 1.01 + 1e-12
    # the heading points along the motion
    for a, b in zip(s[:-1:50], s[1::50]):
        assert abs(_unwrap_diff(math.atan2(b.y - a.y, b.x - a.x), a.phi)) < 0.05


def test_circle_start_direction_and_geometry():
    c = Circle()
    s0 = c.sample(0.0)
    assert (s0.x, s0.y, s0.phi) == (0.0, 0.0, 0.0)
    assert (s0.v, s0.omega) == pytest.approx((0.42, 0.70))
    for t in np.linspace(0, 20, 101):
        s = c.sample(t)
        assert math.hypot(s.x - 0.0, s.y - 0.60) == pytest.approx(0.60, abs=1e-12)
    # counter-clockwise: a quarter period later the robot is at (R, R) heading +y
    q = c.sample(c.period / 4)
    assert (q.x, q.y, q.phi) == pytest.approx((0.6, 0.6, math.pi / 2))
    # one lap later phi_r has grown by 2 pi (unwrapped) and the point is back
    lap = c.sample(c.period)
    assert lap.phi == pytest.approx(2 * math.pi)
    assert (lap.x, lap.y) == pytest.approx((0.0, 0.0), abs=1e-12)


def test_clockwise_circle_centre_on_the_right():
    c = Circle(radius=0.5, omega=-1.0)
    for t in np.linspace(0, 7, 50):
        s = c.sample(t)
        assert math.hypot(s.x, s.y + 0.5) == pytest.approx(0.5, abs=1e-12)
        assert s.v == pytest.approx(0.5)


def test_figure_eight_is_gerono_and_closed():
    f = FigureEight(size=0.6, omega=0.35)
    per = 2 * math.pi / 0.35
    for t in np.linspace(0, per, 37):
        s = f.sample(t)
        # Gerono: y^2 = x^2 (a^2 - x^2) / a^2 * ... i.e. (y/(a/2))^2 = 4 (x/a)^2 (1 - (x/a)^2)
        assert (2 * s.y / 0.6) ** 2 == pytest.approx(4 * (s.x / 0.6) ** 2 * (1 - (s.x / 0.6) ** 2),
                                                       abs=1e-12)
    a, b = f.sample(1.0), f.sample(1.0 + per)
    assert (a.x, a.y, a.v, a.omega) == pytest.approx((b.x, b.y, b.v, b.omega))
    assert b.phi == pytest.approx(a.phi)          # figure eight: zero net turning per loop


def test_spline_interpolates_and_is_natural_c2():
    sp = Spline(WAYPOINTS, speed=0.4)
    for (x, y), t in zip(WAYPOINTS, sp.times):
        s = sp.sample(t)
        assert (s.x, s.y) == pytest.approx((x, y), abs=1e-12)
    eps = 1e-9
    for t in sp.times[1:-1]:
        a, b = sp.sample(t - eps), sp.sample(t + eps)
        # v, omega (hence x', y', x'', y'') continuous across the knots
        assert (a.v, a.omega, a.phi) == pytest.approx((b.v, b.omega, b.phi), abs=1e-6)
    # natural end conditions: zero curvature at both ends, straight continuation outside
    assert sp.sample(sp.times[0]).omega == pytest.approx(0.0, abs=1e-12)
    assert sp.sample(sp.times[-1]).omega == pytest.approx(0.0, abs=1e-12)
    e = sp.sample(sp.times[-1])
    later = sp.sample(sp.times[-1] + 2.0)
    assert (later.x, later.y) == pytest.approx((e.x + 2 * e.v * math.cos(e.phi),
                                                e.y + 2 * e.v * math.sin(e.phi)))
    assert later.phi == pytest.approx(e.phi) and later.v == pytest.approx(e.v)
    # knot times from chord lengths at the nominal speed
    chords = np.hypot(*np.diff(np.array(WAYPOINTS), axis=0).T)
    assert np.diff(sp.times) == pytest.approx(chords / 0.4)


def test_spline_matches_independent_natural_spline():
    """Against the natural spline written as one dense linear system in numpy."""
    pts = np.array(WAYPOINTS)
    ts = np.array(Spline(WAYPOINTS, speed=0.4).times)
    n = len(ts) - 1
    # unknowns: 4 coefficients per segment of x(t); conditions: interpolation (2n),
    # C1 and C2 at interior knots (2(n-1)), natural ends (2)
    A = np.zeros((4 * n, 4 * n))
    rhs = np.zeros(4 * n)
    row = 0
    for i in range(n):
        h = ts[i + 1] - ts[i]
        A[row, 4 * i:4 * i + 4] = [1, 0, 0, 0]; rhs[row] = pts[i, 0]; row += 1
        A[row, 4 * i:4 * i + 4] = [1, h, h ** 2, h ** 3]; rhs[row] = pts[i + 1, 0]; row += 1
    for i in range(n - 1):
        h = ts[i + 1] - ts[i]
        A[row, 4 * i:4 * i + 4] = [0, 1, 2 * h, 3 * h ** 2]; A[row, 4 * i + 5] = -1; row += 1
        A[row, 4 * i:4 * i + 4] = [0, 0, 2, 6 * h]; A[row, 4 * i + 6] = -2; row += 1
    A[row, 2] = 2; row += 1
    A[row, 4 * (n - 1):4 * n] = [0, 0, 2, 6 * (ts[-1] - ts[-2])]
    c = np.linalg.solve(A, rhs).reshape(n, 4)
    sp = Spline(WAYPOINTS, speed=0.4)
    for t in np.linspace(ts[0], ts[-1], 97):
        i = min(np.searchsorted(ts, t, side="right") - 1, n - 1)
        u = t - ts[i]
        assert sp.sample(t).x == pytest.approx(np.polyval(c[i][::-1], u), abs=1e-10)


@pytest.mark.parametrize("pts", [
    [(0, 0), (1, 0), (0, 0)],                      # straight back: v_r = 0 at the turn-back
    [(0, 0), (1, 0), (2, 0), (1, 0)],
])
def test_spline_refuses_paths_that_stop_or_reverse(pts):
    with pytest.raises(UserError, match="stops or reverses"):
        Spline(pts)


def test_spline_refuses_when_speed_dips_below_min_speed():
    Spline([(0, 0), (1, 0), (0, 0.01)])                      # tight but moving
    with pytest.raises(UserError, match="min_speed"):
        Spline([(0, 0), (1, 0), (0, 0.01)], min_speed=0.05)


@pytest.mark.parametrize("factory, param", [
    (lambda: Circle(radius=-1), "radius"), (lambda: Circle(radius=0), "radius"),
    (lambda: Circle(omega=0), "omega"), (lambda: Circle(omega=float("nan")), "omega"),
    (lambda: Line(speed=0), "speed"), (lambda: Line(speed=-0.2), "speed"),
    (lambda: FigureEight(size=0), "size"), (lambda: FigureEight(omega=-1), "omega"),
    (lambda: Spline([(0, 0)]), "waypoints"), (lambda: Spline([(0, 0), (0, 0)]), "waypoints"),
    (lambda: Spline([(0, 0), (1, 1)], speed=0), "speed"),
    (lambda: Spline([(0, 0), (1, 1), (2, 0)], times=[0, 1, 1]), "times"),
    (lambda: Spline([(0, 0), (1, 1)], times=[0]), "times"),
    (lambda: Spline("abc"), "waypoints"),
])
def test_bad_parameters_name_the_parameter(factory, param):
    with pytest.raises(UserError) as exc:
        factory()
    msg = str(exc.value)
    assert msg.startswith(f"{param} = ") and "allowed" in msg


def test_factory_and_names():
    assert set(TRAJECTORIES) == {"circle", "line", "figure_eight", "spline"}
    assert isinstance(make_trajectory("circle"), Circle)
    assert isinstance(make_trajectory("Figure-Eight", size=0.5), FigureEight)
    assert make_trajectory("spline", waypoints=WAYPOINTS).waypoints[2] == (1.6, 1.5)
    with pytest.raises(UserError) as exc:
        make_trajectory("square")
    assert all(n in str(exc.value) for n in TRAJECTORIES)
    with pytest.raises(UserError, match="allowed parameters"):
        make_trajectory("circle", radius_m=1.0)


@pytest.mark.parametrize("traj", all_trajectories(), ids=repr)
def test_pickle_round_trip_and_params(traj):
    other = pickle.loads(pickle.dumps(traj))
    assert other.sample(3.21) == traj.sample(3.21)
    again = make_trajectory(traj.name, **traj.params())
    assert again.sample(4.5) == traj.sample(4.5)


def test_refsample_is_frozen_slots():
    s = Circle().sample(1.0)
    assert isinstance(s, RefSample)
    with pytest.raises(AttributeError):
        s.x = 1.0
    assert not hasattr(s, "__dict__")


# -- issue 28 item 9: a linear-cost spline, bounded at load ---------------------------------------

def _dense_natural_x(ts, xs):
    """The natural spline's coefficients of x(t) as one dense 4n system (independent)."""
    n = len(ts) - 1
    A, rhs, row = np.zeros((4 * n, 4 * n)), np.zeros(4 * n), 0
    for i in range(n):
        h = ts[i + 1] - ts[i]
        A[row, 4 * i:4 * i + 4] = [1, 0, 0, 0]; rhs[row] = xs[i]; row += 1
        A[row, 4 * i:4 * i + 4] = [1, h, h ** 2, h ** 3]; rhs[row] = xs[i + 1]; row += 1
    for i in range(n - 1):
        h = ts[i + 1] - ts[i]
        A[row, 4 * i:4 * i + 4] = [0, 1, 2 * h, 3 * h ** 2]; A[row, 4 * i + 5] = -1; row += 1
        A[row, 4 * i:4 * i + 4] = [0, 0, 2, 6 * h]; A[row, 4 * i + 6] = -2; row += 1
    A[row, 2] = 2; row += 1
    A[row, 4 * (n - 1):4 * n] = [0, 0, 2, 6 * (ts[-1] - ts[-2])]
    return np.linalg.solve(A, rhs).reshape(n, 4)


@pytest.mark.parametrize("n", [1, 2, 3, 7, 40])
def test_tridiagonal_solve_equals_the_dense_solve(n):
    from nwmr_cosim.laws.trajectories import tridiagonal_solve
    rng = np.random.default_rng(n)
    lower, upper = rng.uniform(0.1, 2.0, n), rng.uniform(0.1, 2.0, n)
    diag = 2.0 * (lower + upper) + rng.uniform(0.0, 1.0, n)        # as a spline's: dominant
    rhs = rng.normal(size=n)
    A = np.diag(diag) + np.diag(lower[1:], -1) + np.diag(upper[:-1], 1)
    assert tridiagonal_solve(lower, diag, upper, rhs) == pytest.approx(np.linalg.solve(A, rhs),
                                                                       rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_random_spline_matches_the_dense_natural_spline(seed):
    rng = np.random.default_rng(seed)
    n = 30
    ts = np.cumsum(rng.uniform(0.5, 2.0, n))
    pts = np.stack([np.cumsum(rng.uniform(0.3, 1.0, n)), rng.uniform(-0.2, 0.2, n)], 1)
    sp = Spline(pts.tolist(), times=ts.tolist(), min_speed=1e-9)
    cx, cy = _dense_natural_x(ts, pts[:, 0]), _dense_natural_x(ts, pts[:, 1])
    assert np.array(sp._cx) == pytest.approx(cx, rel=1e-9, abs=1e-9)
    assert np.array(sp._cy) == pytest.approx(cy, rel=1e-9, abs=1e-9)


def test_a_long_spline_solves_no_dense_system(monkeypatch):
    def dense(*a, **k):
        raise AssertionError("the spline solves a dense system")
    monkeypatch.setattr(np.linalg, "solve", dense)
    x = np.arange(3000) * 0.1
    sp = Spline(np.stack([x, np.sin(0.3 * x)], 1).tolist(), speed=0.3)
    assert sp.sample(sp.times[1500]).x == pytest.approx(150.0, abs=1e-9)


@pytest.mark.slow
def test_a_long_spline_costs_linear_memory_and_no_dense_solve(monkeypatch):
    # before: a dense (n-1)^2 solve: 6,000 waypoints took 39 s and 660 MB, 300,000 asked 671 GiB
    import tracemalloc

    from nwmr_cosim.laws import trajectories as tr

    def dense(*a, **k):
        raise AssertionError("the spline solves a dense system")
    monkeypatch.setattr(np.linalg, "solve", dense)
    peaks = {}
    for n in (2000, 6000):
        x = np.arange(n) * 0.1
        pts = np.stack([x, np.sin(0.3 * x)], 1).tolist()
        tracemalloc.start()
        try:
            sp = Spline(pts, speed=0.3)
            peaks[n] = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
    per_waypoint = (peaks[6000] - peaks[2000]) / 4000        # the cost of one more waypoint
    assert per_waypoint < tr.SPLINE_BYTES_PER_WAYPOINT, per_waypoint
    assert peaks[6000] < 6000 * tr.SPLINE_BYTES_PER_WAYPOINT + 16e6, peaks
    for i in (0, 1234, n - 1):                          # it still interpolates
        s = sp.sample(sp.times[i])
        assert (s.x, s.y) == pytest.approx(tuple(pts[i]), abs=1e-9)
    m = tr._natural_cubic(np.array(sp.times), np.array(pts)[:, 1])
    assert m[0] == 0.0 and m[-1] == 0.0                  # natural ends


def test_the_waypoint_limit_keeps_a_spline_within_the_memory_of_the_longest_run():
    from nwmr_cosim.laws import trajectories as tr
    from nwmr_cosim.scenario import rules
    assert tr.MAX_WAYPOINTS * tr.SPLINE_BYTES_PER_WAYPOINT <= rules.MAX_STEPS * rules.RUN_BYTES_PER_STEP


@pytest.mark.parametrize("where", ["constructor", pytest.param("scenario", marks=pytest.mark.slow)])
def test_more_waypoints_than_the_limit_are_refused_at_load(where):
    from nwmr_cosim.laws.trajectories import MAX_WAYPOINTS
    from nwmr_cosim.scenario.files import scenario_from_dict
    pts = np.stack([0.001 * np.arange(MAX_WAYPOINTS + 1), np.zeros(MAX_WAYPOINTS + 1)], 1)
    with pytest.raises(UserError) as e:
        if where == "constructor":
            Spline(pts)
        else:
            scenario_from_dict({"trajectory": {"name": "spline",
                                               "params": {"waypoints": pts.tolist()}}})
    msg = str(e.value)
    assert f"({MAX_WAYPOINTS + 1} of them)" in msg and f"2 to {MAX_WAYPOINTS}" in msg, msg
    assert len(msg) < 700 and "\n" not in msg


# -- issue 28 item 18: physically meaningful ranges, refused at load -----------------------------

@pytest.mark.parametrize("name,params,key", [
    ("circle", {"x0": 1e300}, "x0"), ("circle", {"y0": -2e6}, "y0"),
    ("circle", {"phi0": 1e4}, "phi0"), ("circle", {"radius": 1e5}, "radius"),
    ("circle", {"omega": 1e3}, "omega"), ("circle", {"omega": -1e3}, "omega"),
    ("line", {"speed": 1e9}, "speed"), ("line", {"x0": 1e300}, "x0"),
    ("figure_eight", {"size": 1e300}, "size"), ("figure_eight", {"omega": 1e200}, "omega"),
    ("spline", {"waypoints": [[0.0, 0.0], [1e300, 0.0]]}, "waypoints"),
    ("spline", {"waypoints": [[0.0, 0.0], [1.0, 0.0]], "speed": 1e-300}, "speed"),
    ("spline", {"waypoints": [[0.0, 0.0], [1.0, 0.0]], "times": [0.0, 1e300]}, "times"),
    ("spline", {"waypoints": [[0.0, 0.0], [1.0, 0.0]], "min_speed": 1e9}, "min_speed"),
])
def test_a_trajectory_parameter_beyond_its_physical_range_is_refused(name, params, key):
    from nwmr_cosim.scenario.files import scenario_from_dict
    with pytest.raises(UserError) as e:
        scenario_from_dict({"trajectory": {"name": name, "params": params}})
    msg = str(e.value)
    assert key in msg and "allowed" in msg and "\n" not in msg, msg


def test_the_position_and_heading_limits_are_the_plants_own():
    from fmu_build.plant_variables import RANGES
    from nwmr_cosim.laws import trajectories as tr
    assert RANGES["x0"] == RANGES["y0"] == (-tr.POSITION_LIMIT, tr.POSITION_LIMIT)
    assert RANGES["phi0"] == (-tr.HEADING_LIMIT, tr.HEADING_LIMIT)


def test_a_trajectory_at_x0_1e300_exits_2_at_load(tmp_path):
    # before: exit 1 (the run failed)
    import subprocess
    import sys
    f = tmp_path / "far.toml"
    f.write_text('duration = 0.1\n[trajectory]\nname = "circle"\nparams = {x0 = 1e300}\n')
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, "-m", "nwmr_cosim.cli", "run", str(f), "-o",
                        str(tmp_path / "o"), "--no-plots"], capture_output=True, text=True,
                       timeout=120, cwd=root)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "x0 = 1e+300" in r.stderr and "[-1e+06, 1e+06]" in r.stderr, r.stderr
    assert not (tmp_path / "o").exists()
