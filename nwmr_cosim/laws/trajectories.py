"""Reference trajectories p_r(t) = (x_r, y_r, phi_r) with z_r = (v_r, omega_r) and their rates.

Each trajectory is a plain picklable object with ``sample(t) -> RefSample``. The velocities
follow the paper's (16)-(17) and the time derivatives are analytic (no finite differences):

    v_r     = sqrt(x'^2 + y'^2)                                        (16)
    omega_r = (x' y'' - x'' y') / (x'^2 + y'^2)                        (17)
    dv_r    = (x' x'' + y' y'') / v_r
    domega_r= ((x' y''' - x''' y') v_r^2 - 2 (x' y'' - x'' y')(x' x'' + y' y'')) / v_r^4

phi_r = atan2(y', x') is returned unwrapped (continuous in t): the branch is chosen next to a
coarse heading table built once at construction, so sample(t) stays stateless and exact.
A path along which v_r would reach zero (stop or reverse) is refused with UserError, because
the paper's error model (15) and the finite-time argument (49)-(51) need v_r > 0.

Built-ins (names in TRAJECTORIES, built by ``make_trajectory``):

* ``circle``: the paper's Sect. 4.3 circle, radius 0.60 m at 0.70 rad/s. It starts at
  (x0, y0) = (0, 0) heading phi0 = 0 (+x) and runs counter-clockwise (omega > 0; a negative
  omega runs clockwise), so its centre is (x0 - R sin phi0, y0 + R cos phi0) = (0, 0.60).
  The paper's offset experiment starts the robot at sample(0) + (-0.10, -0.10, 0).
* ``line``: constant speed along a fixed heading.
* ``figure_eight``: lemniscate of Gerono x = a sin(w t), y = (a/2) sin(2 w t), shifted so it
  starts at (x0, y0); its speed never vanishes.
* ``spline``: natural cubic spline through user waypoints, x(t) and y(t) piecewise cubic in
  time, knot times from the chord lengths at a nominal speed (or given). The derivatives are
  those of the spline itself; outside [t_0, t_end] the path continues along the end tangents
  as straight lines (C2 there because a natural spline has zero curvature at its ends).

Examples
--------
>>> from nwmr_cosim.laws.trajectories import make_trajectory
>>> ref = make_trajectory("circle").sample(0.0)
>>> ref.v, ref.omega          # m/s, rad/s: (16)-(17)
(0.42, 0.7)
"""

from __future__ import annotations

import bisect
import inspect
import math
from dataclasses import dataclass

import numpy as np

from ..core.errors import UserError, UserTypeError, out_of_range
from ..core.ops import FLOAT

__all__ = ["RefSample", "Circle", "Line", "FigureEight", "Spline", "TRAJECTORIES",
           "make_trajectory", "range_of", "tridiagonal_solve", "LIMITS", "MAX_WAYPOINTS"]

_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True, slots=True)
class RefSample:
    """One reference sample (docs/architecture.md)."""
    t: float        # s
    x: float        # m
    y: float        # m
    phi: float      # rad, unwrapped (continuous along the path)
    v: float        # m/s, (16)
    omega: float    # rad/s, (17)
    dv: float       # m/s^2, d v_r / dt
    domega: float   # rad/s^2, d omega_r / dt


# Physically meaningful bounds of the trajectory parameters (issue 28: x0 = 1e300 passed the
# load and failed in the run). A position is bounded by the plant's own x0, y0 range and a
# heading by its phi0 range (fmu_build/plant_variables.py; the reference's start is the
# plant's initial posture), a length (radius, size) by 10 km, a speed by 100 m/s and a turn
# rate by 100 rad/s (far beyond a wheeled robot: the plant's own v0, omega0 ranges are 10 m/s
# and 50 rad/s), a knot time by 1e6 s.
POSITION_LIMIT = 1e6     # m
HEADING_LIMIT = 1e3      # rad
LENGTH_LIMIT = 1e4       # m
SPEED_LIMIT = 100.0      # m/s
RATE_LIMIT = 100.0       # rad/s
TIME_LIMIT = 1e6         # s
LIMITS = {"x0": POSITION_LIMIT, "y0": POSITION_LIMIT, "phi0": HEADING_LIMIT,
          "radius": LENGTH_LIMIT, "size": LENGTH_LIMIT, "speed": SPEED_LIMIT,
          "omega": RATE_LIMIT, "min_speed": SPEED_LIMIT}


def _finite(name, value, limit=None):
    """value as a float in [-limit, limit] (limit: LIMITS[name], None: any finite number)."""
    limit = LIMITS.get(name) if limit is None else limit
    allowed = f"a number in [{-limit:g}, {limit:g}]" if limit else "a finite number"
    try:
        f = float(value)
    except (TypeError, ValueError):
        raise UserError(f"{name} = {value!r} is out of range; allowed: {allowed}") from None
    if not math.isfinite(f) or (limit and abs(f) > limit):
        raise out_of_range(name, f if math.isnan(f) else value, allowed)
    return f


def _positive(name, value):
    f = _finite(name, value)
    if f <= 0.0:
        limit = LIMITS.get(name)
        raise UserError(f"{name} = {value!r} is out of range; allowed: "
                        + (f"(0, {limit:g}]" if limit else "> 0"))
    return f


def _from_derivatives(t, x, y, d1x, d1y, d2x, d2y, d3x, d3y, phi, o=FLOAT):
    """RefSample from the Cartesian derivatives (m, m/s, m/s^2, m/s^3) and the heading (rad)."""
    v2 = d1x * d1x + d1y * d1y
    v = o.sqrt(v2)
    cross = d1x * d2y - d2x * d1y
    dot = d1x * d2x + d1y * d2y
    omega = cross / v2
    dv = dot / v
    domega = ((d1x * d3y - d3x * d1y) * v2 - 2.0 * cross * dot) / (v2 * v2)
    return RefSample(t, x, y, phi, v, omega, dv, domega)


def _nonzero(name, value):
    f = _finite(name, value)
    if f == 0.0:
        raise UserError(f"{name} = {value!r} is out of range; allowed: non-zero (> 0 "
                        "counter-clockwise, < 0 clockwise)")
    return f


def range_of(kind, name):
    """(lo, hi, lo_open) of a RANGES kind for parameter name, with its LIMITS bound: what the
    constructor accepts, declared by codegen in the exported FMU too."""
    limit = LIMITS.get(name, math.inf)
    return (0.0 if kind == "positive" else -limit), limit, kind == "positive"


_CHECKS = {"finite": _finite, "positive": _positive, "nonzero": _nonzero}
# the one range table of each traceable trajectory: "finite" (any finite number), "positive"
# (> 0) or "nonzero" (!= 0: the circle's omega, whose sign is the direction); the constructors
# check through it, codegen declares it in the FMU, whose setter refuses the same values
RANGES_CIRCLE = {"radius": "positive", "omega": "nonzero", "x0": "finite", "y0": "finite",
                 "phi0": "finite"}
RANGES_LINE = {"speed": "positive", "x0": "finite", "y0": "finite", "phi0": "finite"}
RANGES_FIGURE_EIGHT = {"size": "positive", "omega": "positive", "x0": "finite",
                       "y0": "finite"}


def _check(obj, name, value):
    return _CHECKS[type(obj).RANGES[name]](name, value)


def _near_branch(raw, guess):
    """raw + 2 pi k closest to guess (rad)."""
    return raw + _TWO_PI * round((guess - raw) / _TWO_PI)


class _HeadingTable:
    """Coarse unwrapped heading on a uniform time grid, to pick atan2's branch in sample(t).

    Exact as long as the heading turns by less than pi between neighbouring grid points
    and between a grid point and any t (the grid is built fine enough for that).
    """

    def __init__(self, t0, dt, phis, period=None):
        self.t0 = t0
        self.dt = dt
        self.phis = np.asarray(phis, dtype=float)      # 8 bytes a sample (a spline has many)
        self.period = period          # s; heading advances by phis[-1]-phis[0] per period
        self.turn = float(self.phis[-1] - self.phis[0]) if period else 0.0

    def guess(self, t):
        shift = 0.0
        if self.period:
            k = math.floor((t - self.t0) / self.period)
            t = t - k * self.period
            shift = k * self.turn
        i = (t - self.t0) / self.dt
        n = len(self.phis) - 1
        j = min(max(int(round(i)), 0), n)
        return float(self.phis[j]) + shift


class Circle:
    """The paper's circle (Sect. 4.3): radius (m), omega (rad/s, > 0 counter-clockwise).

    Starts at (x0, y0) heading phi0: x_r = x0 + R (sin(phi0 + w t) - sin phi0),
    y_r = y0 - R (cos(phi0 + w t) - cos phi0), phi_r = phi0 + w t, v_r = R |w|, omega_r = w.
    """

    RANGES = RANGES_CIRCLE
    name = "circle"

    def __init__(self, radius=0.60, omega=0.70, x0=0.0, y0=0.0, phi0=0.0):
        self.radius = _check(self, "radius", radius)
        self.omega = _check(self, "omega", omega)
        self.x0 = _check(self, "x0", x0)
        self.y0 = _check(self, "y0", y0)
        self.phi0 = _check(self, "phi0", phi0)

    def params(self):
        return dict(radius=self.radius, omega=self.omega, x0=self.x0, y0=self.y0, phi0=self.phi0)

    @property
    def period(self):
        """Time of one lap (s)."""
        return _TWO_PI / abs(self.omega)

    def sample(self, t, o=FLOAT):
        """RefSample at t (s); o: ops namespace (FLOAT, or SX when traced)."""
        R, w = self.radius, self.omega
        a = self.phi0 + w * t
        # signed radius: the centre lies to the left for w > 0, to the right for w < 0
        rs = R * (w / abs(w))           # = +-R exactly, branch-free (traceable, no select call)
        sin, cos = o.sin, o.cos
        x = self.x0 + rs * (sin(a) - sin(self.phi0))
        y = self.y0 - rs * (cos(a) - cos(self.phi0))
        return RefSample(float(t) if o is FLOAT else t, x, y, a, R * abs(w), w, 0.0, 0.0)

    def __repr__(self):
        return f"Circle({', '.join(f'{k}={v!r}' for k, v in self.params().items())})"


class Line:
    """Straight line from (x0, y0) along heading phi0 (rad) at constant speed (m/s)."""

    RANGES = RANGES_LINE
    name = "line"

    def __init__(self, speed=0.30, x0=0.0, y0=0.0, phi0=0.0):
        self.speed = _check(self, "speed", speed)
        self.x0 = _check(self, "x0", x0)
        self.y0 = _check(self, "y0", y0)
        self.phi0 = _check(self, "phi0", phi0)

    def params(self):
        return dict(speed=self.speed, x0=self.x0, y0=self.y0, phi0=self.phi0)

    def sample(self, t, o=FLOAT):
        """RefSample at t (s); o: ops namespace (FLOAT, or SX when traced)."""
        d = self.speed * t
        return RefSample(float(t) if o is FLOAT else t, self.x0 + d * o.cos(self.phi0),
                         self.y0 + d * o.sin(self.phi0), self.phi0, self.speed, 0.0, 0.0, 0.0)

    def __repr__(self):
        return f"Line({', '.join(f'{k}={v!r}' for k, v in self.params().items())})"


class FigureEight:
    """Lemniscate of Gerono: x = x0 + a sin(w t), y = y0 + (a/2) sin(2 w t).

    size a (m) is the half-width, omega w (rad/s) the phase rate (one loop takes 2 pi / w).
    Speed a w sqrt(cos^2(wt) + cos^2(2wt)) never vanishes (cos wt = 0 forces cos 2wt = -1).
    Starts at (x0, y0) heading atan2(1, 1) = pi/4 for w > 0.

    Heading branch: the continuous heading stays in [-5 pi/4, pi/4] (pi/4 at w t = 0 mod 2 pi,
    -5 pi/4 at pi), so atan2 of the tangent turned by +pi/2, minus pi/2, never crosses its
    cut; it picks the 2 pi branch of atan2(y', x') in closed form (no table, traceable).
    """

    RANGES = RANGES_FIGURE_EIGHT
    name = "figure_eight"

    def __init__(self, size=0.60, omega=0.35, x0=0.0, y0=0.0):
        self.size = _check(self, "size", size)
        self.omega = _check(self, "omega", omega)
        self.x0 = _check(self, "x0", x0)
        self.y0 = _check(self, "y0", y0)

    def params(self):
        return dict(size=self.size, omega=self.omega, x0=self.x0, y0=self.y0)

    def sample(self, t, o=FLOAT):
        """RefSample at t (s); o: ops namespace (FLOAT, or SX when traced)."""
        a, w = self.size, self.omega
        th = w * t
        sin, cos, atan2 = o.sin, o.cos, o.atan2
        s1, c1 = sin(th), cos(th)
        s2, c2 = sin(2 * th), cos(2 * th)
        x = self.x0 + a * s1
        y = self.y0 + 0.5 * a * s2
        d1x, d1y = a * w * c1, a * w * c2
        d2x, d2y = -a * w * w * s1, -2.0 * a * w * w * s2
        w3 = w * w * w      # not w ** 3: CasADi folds integer powers into products
        d3x, d3y = -a * w3 * c1, -4.0 * a * w3 * c2
        raw = atan2(d1y, d1x)
        guess = atan2(d1x, -d1y) - 0.5 * math.pi
        phi = raw + _TWO_PI * o.rnd((guess - raw) / _TWO_PI)
        return _from_derivatives(float(t) if o is FLOAT else t, x, y, d1x, d1y, d2x, d2y, d3x,
                                 d3y, phi, o)

    def __repr__(self):
        return f"FigureEight({', '.join(f'{k}={v!r}' for k, v in self.params().items())})"


def _short(value, limit=200):
    """repr(value) cut to limit characters (a message names a long list by its start)."""
    if isinstance(value, np.ndarray):
        value = value[:limit].tolist()
    if isinstance(value, (list, tuple)) and len(value) > limit:
        value = list(value[:limit])          # never the repr of a million waypoints
    r = " ".join(repr(value).split())        # one line
    return r if len(r) <= limit else r[:limit - 3] + "..."


def tridiagonal_solve(lower, diag, upper, rhs):
    """x with lower[i] x[i-1] + diag[i] x[i] + upper[i] x[i+1] = rhs[i] (lower[0] and
    upper[-1] unused): the Thomas algorithm, O(n) time and memory (issue 28: the dense
    (n-1)^2 solve asked 671 GiB for 300,000 waypoints). No pivoting: stable for the strictly
    diagonally dominant system of a natural cubic spline, 2 (h_{i-1} + h_i) > h_{i-1} + h_i.

    Parameters
    ----------
    lower, diag, upper, rhs : sequences of n floats

    Returns
    -------
    numpy.ndarray
        x, n floats.
    """
    a, b, c, d = (np.asarray(v, dtype=float).tolist() for v in (lower, diag, upper, rhs))
    n = len(b)
    cp, dp = [0.0] * n, [0.0] * n
    cp[0], dp[0] = c[0] / b[0], d[0] / b[0]
    for i in range(1, n):                  # forward elimination
        den = b[i] - a[i] * cp[i - 1]
        cp[i] = c[i] / den
        dp[i] = (d[i] - a[i] * dp[i - 1]) / den
    x = dp
    for i in range(n - 2, -1, -1):         # back substitution, in place
        x[i] = dp[i] - cp[i] * x[i + 1]
    return np.array(x)


def _natural_cubic(ts, vals):
    """Second derivatives at the knots of the natural cubic spline through (ts, vals): m_0 =
    m_n = 0 and, for 0 < i < n, h_{i-1} m_{i-1} + 2 (h_{i-1} + h_i) m_i + h_i m_{i+1}
    = 6 (slope_i - slope_{i-1}), a tridiagonal system."""
    ts, vals = np.asarray(ts, dtype=float), np.asarray(vals, dtype=float)
    n = len(ts) - 1
    m = np.zeros(n + 1)
    if n == 1:
        return m
    h = np.diff(ts)
    slope = np.diff(vals) / h
    m[1:n] = tridiagonal_solve(h[:-1], 2.0 * (h[:-1] + h[1:]), h[1:],
                               6.0 * (slope[1:] - slope[:-1]))
    return m


def _cubic_coeffs(ts, vals, m):
    """Per segment [c0, c1, c2, c3] of c0 + c1 u + c2 u^2 + c3 u^3 with u = t - t_i (a list of
    lists of floats: sample(t) indexes one per call)."""
    ts, vals = np.asarray(ts, dtype=float), np.asarray(vals, dtype=float)
    h = np.diff(ts)
    c1 = (vals[1:] - vals[:-1]) / h - h * (2.0 * m[:-1] + m[1:]) / 6.0
    c3 = (m[1:] - m[:-1]) / (6.0 * h)
    return np.stack([vals[:-1], c1, m[:-1] / 2.0, c3], axis=1).tolist()


def _speed_minima(cx, cy, h):
    """(v_min, u_min) per segment: the least speed |(x', y')(u)| over u in [0, h_i], found at
    u = 0, h_i or a real root in (0, h_i) of d(speed^2)/du. speed^2 is a quartic, its
    derivative a cubic whose roots are the eigenvalues of its companion matrix (what
    numpy.roots computes), here for every segment at once."""
    cx, cy = np.asarray(cx, dtype=float), np.asarray(cy, dtype=float)
    p = np.stack([cx[:, 1], 2.0 * cx[:, 2], 3.0 * cx[:, 3]], axis=1)      # x'(u), ascending
    q = np.stack([cy[:, 1], 2.0 * cy[:, 2], 3.0 * cy[:, 3]], axis=1)
    s = np.zeros((len(h), 5))                                              # speed^2, ascending
    for i in range(3):
        for j in range(3):
            s[:, i + j] += p[:, i] * p[:, j] + q[:, i] * q[:, j]
    d = s[:, 1:] * np.arange(1.0, 5.0)                                     # its derivative
    roots = np.full((len(h), 3), np.nan)
    cubic = d[:, 3] != 0.0
    if np.any(cubic):
        dc = d[cubic]
        comp = np.zeros((len(dc), 3, 3))
        comp[:, 0, :] = -dc[:, 2::-1] / dc[:, 3:4]
        comp[:, 1, 0] = comp[:, 2, 1] = 1.0
        r = np.linalg.eigvals(comp)
        roots[cubic] = np.where(np.abs(r.imag) < 1e-12, r.real, np.nan)
    for k in np.flatnonzero(~cubic):       # lower degree: a straight or uniform segment
        c = np.trim_zeros(d[k, ::-1], "f")
        r = np.atleast_1d(np.roots(c)) if len(c) > 1 else np.array([])
        r = [x.real for x in r if abs(x.imag) < 1e-12]
        roots[k, :len(r)] = r
    inside = (roots > 0.0) & (roots < h[:, None])
    U = np.concatenate([np.zeros((len(h), 1)), h[:, None], np.where(inside, roots, 0.0)], axis=1)
    V = (((s[:, 4:5] * U + s[:, 3:4]) * U + s[:, 2:3]) * U + s[:, 1:2]) * U + s[:, 0:1]
    j = np.argmin(V, axis=1)
    rows = np.arange(len(h))
    return np.sqrt(np.maximum(V[rows, j], 0.0)), U[rows, j]


# A spline holds per waypoint its heading table (HEADING_SAMPLES floats per segment), its
# coefficients and its knots: at the peak of its construction 2,231 bytes per waypoint more
# for each waypoint (tracemalloc, 3,000 to 30,000 waypoints, 2026-12-21; about 7 MB of block
# temporaries besides; tests/test_trajectories.py measures it again). Its waypoints are
# limited so that a spline never needs more memory than the longest run is allowed
# (scenario.rules: MAX_STEPS x RUN_BYTES_PER_STEP = 1.8 GB): MAX_WAYPOINTS. Building one takes
# about 0.2 ms per waypoint (the heading table), so the limit takes a few minutes at most.
HEADING_SAMPLES = 200
SPLINE_BYTES_PER_WAYPOINT = 2300
MAX_WAYPOINTS = 1_000_000 * 1800 // SPLINE_BYTES_PER_WAYPOINT      # 782,608


class Spline:
    """Natural cubic spline through waypoints [(x, y), ...] (m), parametrised by time.

    Knot times: ``times`` (s, strictly increasing, same length as waypoints) if given, else
    t_0 = 0 and t_{i+1} - t_i = chord length / ``speed`` (m/s). The path must keep v_r above
    ``min_speed`` (m/s) everywhere on [t_0, t_end]; this is checked exactly (speed^2 is a
    quartic on each segment) and a path that stops or reverses raises UserError.
    Outside [t_0, t_end] the reference continues straight along the end tangent at the end
    speed, so sample(t) is defined for every t.
    """

    name = "spline"

    def __init__(self, waypoints=((0.0, 0.0), (1.0, 0.5), (2.0, 0.0), (3.0, -0.5), (4.0, 0.0)),
                 speed=0.30, times=None, min_speed=1e-3):
        try:
            pts = np.array(waypoints, dtype=float)
        except (TypeError, ValueError):
            raise UserError(f"waypoints = {_short(waypoints)} is out of range; allowed: a list "
                            "of (x, y) pairs in m") from None
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2 or not np.all(np.isfinite(pts)) \
                or pts.shape[0] > MAX_WAYPOINTS or np.any(np.abs(pts) > POSITION_LIMIT):
            n = pts.shape[0] if pts.ndim else 0
            raise UserError(f"waypoints = {_short(waypoints)} ({n} of them) is out of range; allowed: 2 to "
                            f"{MAX_WAYPOINTS} (x, y) pairs in m, each in [{-POSITION_LIMIT:g}, "
                            f"{POSITION_LIMIT:g}] (at most {MAX_WAYPOINTS}: a spline's memory, "
                            f"about {SPLINE_BYTES_PER_WAYPOINT} bytes per waypoint, stays "
                            "within that of the longest run)")
        self.min_speed = _positive("min_speed", min_speed)
        chords = np.hypot(*np.diff(pts, axis=0).T)
        if np.any(chords <= 0.0):
            i = int(np.argmin(chords))
            raise UserError(f"waypoints = {_short(waypoints)} is out of range; allowed: consecutive "
                            f"waypoints distinct (waypoints {i} and {i + 1} coincide)")
        if times is None:
            self.speed = _positive("speed", speed)
            ts = np.concatenate(([0.0], np.cumsum(chords / self.speed)))
        else:
            self.speed = None
            try:
                ts = np.array(times, dtype=float)
            except (TypeError, ValueError):
                ts = None
            if ts is None or ts.shape != (len(pts),) or not np.all(np.isfinite(ts)) \
                    or np.any(np.diff(ts) <= 0.0) or np.any(np.abs(ts) > TIME_LIMIT):
                raise UserError(f"times = {_short(times)} is out of range; allowed: {len(pts)} strictly "
                                f"increasing values in s, one per waypoint, each in "
                                f"[{-TIME_LIMIT:g}, {TIME_LIMIT:g}]")
        if times is None and (ts[-1] - ts[0] > TIME_LIMIT or not np.all(np.diff(ts) > 0.0)):
            raise UserError(f"speed = {self.speed!r} makes the path last {ts[-1] - ts[0]:.6g} s; "
                            f"allowed: a path of at most {TIME_LIMIT:g} s (a larger speed)")
        self.waypoints = [tuple(map(float, p)) for p in pts]
        self.times = [float(t) for t in ts]
        self._cx = _cubic_coeffs(ts, pts[:, 0], _natural_cubic(ts, pts[:, 0]))
        self._cy = _cubic_coeffs(ts, pts[:, 1], _natural_cubic(ts, pts[:, 1]))
        self._check_speed()
        self._build_heading_table()

    @property
    def duration(self):
        """t_end - t_0 (s)."""
        return self.times[-1] - self.times[0]

    def params(self):
        d = dict(waypoints=[list(p) for p in self.waypoints], min_speed=self.min_speed)
        if self.speed is None:
            d["times"] = list(self.times)
        else:
            d["speed"] = self.speed
        return d

    def _check_speed(self):
        v, u = _speed_minima(self._cx, self._cy, np.diff(self.times))
        bad = np.flatnonzero(v <= self.min_speed)
        if len(bad):
            i = int(bad[0])
            v_min, u_min = float(v[i]), float(u[i])
            raise UserError(
                f"waypoints = {_short(self.waypoints)} give a path that stops or reverses "
                f"(v_r = {v_min:.3g} m/s at t = {self.times[i] + u_min:.3f} s, between waypoints "
                f"{i} and {i + 1}); allowed: v_r > min_speed = {self.min_speed} m/s everywhere; "
                "space the waypoints more evenly or avoid sharp turn-backs")

    def _build_heading_table(self):
        t0, t1 = self.times[0], self.times[-1]
        n = max(64, HEADING_SAMPLES * (len(self.times) - 1))
        knots = np.asarray(self.times)
        cx, cy = np.asarray(self._cx), np.asarray(self._cy)
        phis = np.empty(n + 1)
        last = None
        for j0 in range(0, n + 1, 1 << 16):    # in blocks: the temporaries stay small
            ts = t0 + (t1 - t0) / n * np.arange(j0, min(j0 + (1 << 16), n + 1))
            ts[ts > t1] = t1
            i = np.clip(np.searchsorted(knots, ts, side="right") - 1, 0, len(cx) - 1)
            u = ts - knots[i]
            d1x = cx[i, 1] + u * (2 * cx[i, 2] + 3 * cx[i, 3] * u)
            d1y = cy[i, 1] + u * (2 * cy[i, 2] + 3 * cy[i, 3] * u)
            raw = np.arctan2(d1y, d1x)
            block = np.unwrap(raw if last is None else np.concatenate(([last], raw)))
            block = block if last is None else block[1:]
            phis[j0:j0 + len(block)] = block
            last = block[-1]
        self._table = _HeadingTable(t0, (t1 - t0) / n, phis)
        # the heading of the straight continuations
        self._phi_start = float(self._table.phis[0])
        self._phi_end = float(self._table.phis[-1])

    def _eval(self, t):
        """x, y and their first three derivatives at t inside [t_0, t_end]."""
        i = bisect.bisect_right(self.times, t) - 1
        i = min(max(i, 0), len(self._cx) - 1)
        u = t - self.times[i]
        a0, a1, a2, a3 = self._cx[i]
        b0, b1, b2, b3 = self._cy[i]
        return (a0 + u * (a1 + u * (a2 + u * a3)), b0 + u * (b1 + u * (b2 + u * b3)),
                a1 + u * (2 * a2 + 3 * a3 * u), b1 + u * (2 * b2 + 3 * b3 * u),
                2 * a2 + 6 * a3 * u, 2 * b2 + 6 * b3 * u, 6 * a3, 6 * b3)

    def sample(self, t):
        t = float(t)
        t0, t1 = self.times[0], self.times[-1]
        if t < t0 or t > t1:
            te = t0 if t < t0 else t1
            x, y, d1x, d1y, _, _, _, _ = self._eval(te)
            dt = t - te
            phi = self._phi_start if t < t0 else self._phi_end
            return RefSample(t, x + d1x * dt, y + d1y * dt, phi, math.hypot(d1x, d1y),
                             0.0, 0.0, 0.0)
        x, y, d1x, d1y, d2x, d2y, d3x, d3y = self._eval(t)
        phi = _near_branch(math.atan2(d1y, d1x), self._table.guess(t))
        return _from_derivatives(t, x, y, d1x, d1y, d2x, d2y, d3x, d3y, phi)

    def __repr__(self):
        return f"Spline({', '.join(f'{k}={v!r}' for k, v in self.params().items())})"


_CLASSES = {"circle": Circle, "line": Line, "figure_eight": FigureEight, "spline": Spline}
TRAJECTORIES = tuple(_CLASSES)


def make_trajectory(name, **params):
    """Build a reference trajectory by name.

    Parameters
    ----------
    name : str
        One of TRAJECTORIES: circle, line, figure_eight, spline (case-insensitive).
    **params
        Its parameters (radius in m, omega in rad/s for the circle, ...).

    Returns
    -------
    object
        ``sample(t) -> RefSample`` (m, rad, m/s, rad/s and their rates). An unknown name or
        parameter raises UserError.
    """
    if not isinstance(name, str):
        raise UserTypeError(f"name = {name!r:.60} is not a string; allowed: {', '.join(TRAJECTORIES)}")
    cls = _CLASSES.get(name.lower().replace("-", "_"))
    if cls is None:
        raise UserError(f"trajectory = {name!r} is unknown; allowed: {', '.join(TRAJECTORIES)}")
    try:
        return cls(**params)
    except UserError:
        raise
    except TypeError as exc:
        allowed = [p for p in inspect.signature(cls).parameters]
        raise UserError(f"{cls.__name__}: {exc}; allowed parameters: {', '.join(allowed)}") from None
