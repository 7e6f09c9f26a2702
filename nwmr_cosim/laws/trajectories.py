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

from ..core.errors import UserError, UserTypeError
from ..core.ops import FLOAT

__all__ = ["RefSample", "Circle", "Line", "FigureEight", "Spline", "TRAJECTORIES",
           "make_trajectory"]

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


def _finite(name, value):
    try:
        f = float(value)
    except (TypeError, ValueError):
        raise UserError(f"{name} = {value!r} is out of range; allowed: a finite number") from None
    if not math.isfinite(f):
        raise UserError(f"{name} = {value!r} is out of range; allowed: a finite number")
    return f


def _positive(name, value):
    f = _finite(name, value)
    if f <= 0.0:
        raise UserError(f"{name} = {value!r} is out of range; allowed: > 0")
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
        self.phis = [float(p) for p in phis]
        self.period = period          # s; heading advances by phis[-1]-phis[0] per period
        self.turn = self.phis[-1] - self.phis[0] if period else 0.0

    def guess(self, t):
        shift = 0.0
        if self.period:
            k = math.floor((t - self.t0) / self.period)
            t = t - k * self.period
            shift = k * self.turn
        i = (t - self.t0) / self.dt
        n = len(self.phis) - 1
        j = min(max(int(round(i)), 0), n)
        return self.phis[j] + shift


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


def _natural_cubic(ts, vals):
    """Second derivatives at the knots of the natural cubic spline through (ts, vals)."""
    n = len(ts) - 1
    h = np.diff(ts)
    if n == 1:
        return np.zeros(2)
    A = np.zeros((n - 1, n - 1))
    rhs = np.zeros(n - 1)
    for i in range(1, n):
        A[i - 1, i - 1] = 2.0 * (h[i - 1] + h[i])
        if i > 1:
            A[i - 1, i - 2] = h[i - 1]
        if i < n - 1:
            A[i - 1, i] = h[i]
        rhs[i - 1] = 6.0 * ((vals[i + 1] - vals[i]) / h[i] - (vals[i] - vals[i - 1]) / h[i - 1])
    m = np.zeros(n + 1)
    m[1:n] = np.linalg.solve(A, rhs)
    return m


def _cubic_coeffs(ts, vals, m):
    """Per segment (c0, c1, c2, c3) of c0 + c1 u + c2 u^2 + c3 u^3 with u = t - t_i."""
    out = []
    for i in range(len(ts) - 1):
        h = ts[i + 1] - ts[i]
        c0 = vals[i]
        c1 = (vals[i + 1] - vals[i]) / h - h * (2.0 * m[i] + m[i + 1]) / 6.0
        c2 = m[i] / 2.0
        c3 = (m[i + 1] - m[i]) / (6.0 * h)
        out.append((float(c0), float(c1), float(c2), float(c3)))
    return out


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
            raise UserError(f"waypoints = {waypoints!r} is out of range; allowed: a list of "
                            "(x, y) pairs in m") from None
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2 or not np.all(np.isfinite(pts)):
            raise UserError(f"waypoints = {waypoints!r} is out of range; allowed: at least two "
                            "finite (x, y) pairs in m")
        self.min_speed = _positive("min_speed", min_speed)
        chords = np.hypot(*np.diff(pts, axis=0).T)
        if np.any(chords <= 0.0):
            i = int(np.argmin(chords))
            raise UserError(f"waypoints = {waypoints!r} is out of range; allowed: consecutive "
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
                    or np.any(np.diff(ts) <= 0.0):
                raise UserError(f"times = {times!r} is out of range; allowed: {len(pts)} strictly "
                                "increasing finite values in s, one per waypoint")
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
        for i, ((_, a1, a2, a3), (_, b1, b2, b3)) in enumerate(zip(self._cx, self._cy)):
            h = self.times[i + 1] - self.times[i]
            # speed^2(u) = (a1 + 2 a2 u + 3 a3 u^2)^2 + (b1 + ...)^2, a quartic in u
            px = np.poly1d([3 * a3, 2 * a2, a1])
            py = np.poly1d([3 * b3, 2 * b2, b1])
            sp2 = px * px + py * py
            cand = [0.0, h] + [float(u.real) for u in sp2.deriv().roots
                               if abs(u.imag) < 1e-12 and 0.0 < u.real < h]
            u_min = min(cand, key=lambda u: sp2(u))
            v_min = math.sqrt(max(sp2(u_min), 0.0))
            if v_min <= self.min_speed:
                raise UserError(
                    f"waypoints = {self.waypoints!r} give a path that stops or reverses "
                    f"(v_r = {v_min:.3g} m/s at t = {self.times[i] + u_min:.3f} s); allowed: "
                    f"v_r > min_speed = {self.min_speed} m/s everywhere; space the waypoints "
                    "more evenly or avoid sharp turn-backs")

    def _build_heading_table(self):
        t0, t1 = self.times[0], self.times[-1]
        n = max(64, 200 * (len(self.times) - 1))
        ts = np.linspace(t0, t1, n + 1)
        raw = []
        for t in ts:
            _, _, d1x, d1y, _, _, _, _ = self._eval(float(t))
            raw.append(math.atan2(d1y, d1x))
        self._table = _HeadingTable(t0, (t1 - t0) / n, np.unwrap(raw))
        # the heading of the straight continuations
        self._phi_start = self._table.phis[0]
        self._phi_end = self._table.phis[-1]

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
