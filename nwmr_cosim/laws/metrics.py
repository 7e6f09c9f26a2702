"""Tracking metrics of the paper's Tables 2-4 (RMS, MAX, settling time) plus control effort and
chattering, computed on sampled signals (the recorder's samples t_n = n h).

Window: the samples with t0 <= t_n <= t1 (both ends included, with a tolerance of 1e-9 s so
that t = n h lands inside). RMS is the sample RMS sqrt(mean(e^2)) over those samples, MAX is
max |e| over them.

Settling time (the paper does not define it; this is the project's definition, written into
metrics.json's "settling" block and every report):

    Given an absolute band B > 0 (SI units of the component) and a reference time t_ref,
    consider the samples of the window with t_n >= t_ref. If the last of them is outside the
    band (|e| > B) the component has not settled: settling time = null. Otherwise let t_k be
    the first sample after the last sample with |e| > B (t_k = the first considered sample if
    none is outside); the settling time is t_k - t_ref, i.e. the time from t_ref after which
    the error stays within +/-B until the end of the window.

Default bands (DEFAULT_BANDS): 5 mm for x_e and y_e (5 % of the 0.10 m initial offset of the
paper's experiments, the usual 5 % criterion applied to the initial error) and 0.01 rad for
phi_e (the heading error that moves a point 0.5 m ahead, about the 0.6 m circle radius, by
5 mm). The reference time is the window start, except in the disturbance experiment where
it is the shock onset (12 s): the settling time there is the recovery time after the shock.

Examples
--------
>>> import numpy as np
>>> from nwmr_cosim.laws import metrics
>>> round(float(metrics.rms(np.array([3.0, 4.0]))), 6)     # same unit as the signal
3.535534
>>> float(metrics.max_abs(np.array([-2.0, 1.0])))
2.0
"""

from __future__ import annotations

import math

import numpy as np

from ..core.ops import NUMPY
from .tracking import tracking_error

__all__ = ["METRICS", "METRIC_UNITS", "TRACK_KEYS", "EFFORT_KEYS", "COMPONENTS", "DEFAULT_BANDS", "SETTLING_DEFINITION", "window_mask", "rms", "max_abs",
           "settling_time", "total_variation", "component_metrics", "tracking_metrics",
           "effort_metrics", "settling_block", "wrap_angle", "tracking_errors",
           "RESOLUTION_CPR", "resolution", "metric_resolution", "RESOLUTION_DEFINITION",
           "compare"]

COMPONENTS = ("x_e", "y_e", "phi_e")
DEFAULT_BANDS = {"x_e": 0.005, "y_e": 0.005, "phi_e": 0.01}
UNITS = {"x_e": "m", "y_e": "m", "phi_e": "rad"}
_TOL = 1e-9

SETTLING_DEFINITION = (
    "settling time = t_k - t_ref, where t_k is the first sample after the last sample "
    "(within the metrics window and at or after t_ref) whose absolute error exceeds the band "
    "B; t_k = the first considered sample if none exceeds it; null if the last sample of the "
    "window is still outside the band. Bands are absolute, in SI units per component; t_ref "
    "is the window start, or the shock onset in the disturbance experiment.")


def wrap_angle(a):
    """Wrap angles (rad, array-like) to (-pi, pi]: ops.wrap, the formula the controllers use."""
    return NUMPY.wrap(a)


def tracking_errors(x, y, phi, x_r, y_r, phi_r):
    """The paper's (14) over arrays: tracking.tracking_error evaluated with numpy.

    Returns (x_e, y_e, phi_e) (m, m, rad) with phi_e wrapped to (-pi, pi].
    """
    return tracking_error(np.asarray(x, dtype=float), np.asarray(y, dtype=float),
                          np.asarray(phi, dtype=float), np.asarray(x_r, dtype=float),
                          np.asarray(y_r, dtype=float), np.asarray(phi_r, dtype=float), NUMPY)


def window_mask(t, window=None):
    """Boolean mask of the samples inside window = (t0, t1) (None: all samples)."""
    t = np.asarray(t, dtype=float)
    if window is None:
        return np.ones(t.shape, dtype=bool)
    t0, t1 = window
    return (t >= t0 - _TOL) & (t <= t1 + _TOL)


def rms(e):
    e = np.asarray(e, dtype=float)
    return float(math.sqrt(np.mean(e * e))) if e.size else None


def max_abs(e):
    e = np.asarray(e, dtype=float)
    return float(np.max(np.abs(e))) if e.size else None


def settling_time(t, e, band, t_ref=None, window=None):
    """Settling time (s) per the module's definition, or None if not settled in the window."""
    if not band > 0:
        raise ValueError(f"settling band must be > 0, got {band!r}")
    t = np.asarray(t, dtype=float)
    e = np.asarray(e, dtype=float)
    m = window_mask(t, window)
    if t_ref is None:
        t_ref = float(t[m][0]) if m.any() else 0.0
    m &= t >= t_ref - _TOL
    tt, ee = t[m], e[m]
    if tt.size == 0:
        return None
    outside = ~(np.abs(ee) <= band)          # NaN counts as outside
    if outside[-1]:
        return None
    idx = np.flatnonzero(outside)
    k = 0 if idx.size == 0 else int(idx[-1]) + 1
    return max(0.0, float(tt[k] - t_ref))


def total_variation(u):
    """Total variation sum |u_{n+1} - u_n| (the chattering measure), in the unit of u."""
    u = np.asarray(u, dtype=float)
    return float(np.sum(np.abs(np.diff(u)))) if u.size > 1 else 0.0


def component_metrics(t, e, window=None, band=0.005, t_ref=None):
    """{"rms", "max", "settling_time"} of one error component over the window (None if empty)."""
    m = window_mask(t, window)
    if not m.any():
        return {"rms": None, "max": None, "settling_time": None}
    return {"rms": rms(np.asarray(e)[m]), "max": max_abs(np.asarray(e)[m]),
            "settling_time": settling_time(t, e, band, t_ref=t_ref, window=window)}


def tracking_metrics(t, errors, window=None, bands=None, t_ref=None):
    """metrics.json's per-controller block: errors = {"x_e": arr, "y_e": arr, "phi_e": arr}."""
    bands = {**DEFAULT_BANDS, **(bands or {})}
    return {c: component_metrics(t, errors[c], window, bands[c], t_ref) for c in COMPONENTS}


def effort_metrics(t, tau_R, tau_L, window=None):
    """Control effort (RMS and peak torque, N.m) and chattering (total variation, N.m) per wheel."""
    m = window_mask(t, window)
    out = {}
    for name, u in (("tau_R", tau_R), ("tau_L", tau_L)):
        u = np.asarray(u, dtype=float)[m]
        out[name] = {"rms": rms(u), "peak": max_abs(u), "total_variation": total_variation(u)}
    return out


def settling_block(bands=None, reference_times=None):
    """metrics.json's "settling" block."""
    bands = {**DEFAULT_BANDS, **(bands or {})}
    block = {"definition": SETTLING_DEFINITION,
             "band": {c: float(bands[c]) for c in COMPONENTS},
             "band_units": dict(UNITS)}
    if reference_times is not None:
        block["reference_time"] = {k: float(v) for k, v in reference_times.items()}
    return block


# -- the resolution of a comparison ---------------------------------------------------------------
# The paper measured with wheel encoders (Maxon, resolution not stated); this project takes
# 2048 counts per wheel revolution (claims.defaults.ENCODER_CPR) for them. A difference below
# one count cannot be told apart on that hardware, so it decides no claim, whatever the
# sensing of the simulated controllers: with exact sensing the same resolution applies, as
# the claims are the paper's, about what its measurement shows.
RESOLUTION_CPR = 2048

RESOLUTION_DEFINITION = (
    "two values of a metric tie when they differ by less than its resolution: position "
    "(x_e, y_e RMS and MAX) one encoder count at the wheel, 2 pi r / cpr; heading (phi_e) one "
    "count of one wheel, 2 pi r / (cpr 2 b); time (settling) one sample period h of the run "
    "(settling times are whole multiples of h, so only equal ones tie). cpr = the encoder's "
    "counts per revolution with encoder sensing, else 2048 (the project's assumption for the "
    "paper's encoders, also used for exact sensing); r, b = the plant's wheel radius and half "
    "track. A metric that is not reached (settling) or a failed run counts as infinite; two "
    "infinite values tie.")


def resolution(step, encoder_cpr=None, wheel_radius=0.042, half_track=0.186):
    """The resolution of each unit of the metrics, SI: {"m", "rad", "s"} (RESOLUTION_DEFINITION).

    Parameters
    ----------
    step : float
        Sample period h of the run, s.
    encoder_cpr : int or None
        Counts per wheel revolution (None or 0: RESOLUTION_CPR).
    wheel_radius, half_track : float
        r and b of the plant, m (Table 1: 0.042 m, 0.372 / 2 m).

    Examples
    --------
    >>> res = resolution(0.01)
    >>> round(100 * res["m"], 5), round(res["rad"], 7), res["s"]   # cm, rad, s
    (0.01289, 0.0003464, 0.01)
    """
    cpr = int(encoder_cpr or RESOLUTION_CPR)
    count = 2.0 * math.pi / cpr
    return {"m": wheel_radius * count, "rad": wheel_radius * count / (2.0 * half_track),
            "s": float(step)}


def metric_resolution(res, comp, key):
    """The resolution (SI) of metric `key` of component `comp` from ``resolution``'s dict."""
    return res["s"] if key == "settling_time" else res[UNITS[comp]]


def compare(a, b, res):
    """-1 if a is smaller than b by at least res, +1 if larger by at least res, 0 a tie.

    None and nan count as +inf (not reached, failed); two infinite values tie. The test is
    |a - b| < res (1 - 1e-9) for a tie, so that a difference of exactly one resolution (one
    sample in a settling time, computed with rounding) is resolved; res = 0 ties only equal
    values.
    """
    a = math.inf if a is None or math.isnan(a) else a
    b = math.inf if b is None or math.isnan(b) else b
    if a == b:
        return 0
    if math.isinf(a) or math.isinf(b):
        return -1 if a < b else 1
    d = a - b
    if abs(d) < res * (1.0 - 1e-9):
        return 0
    return -1 if d < 0 else 1


# -- the flat per-run metric names and units (sweep rows, claims) ---------------------------------------------
TRACK_KEYS = ("rms", "max", "settling_time")
EFFORT_KEYS = ("rms", "peak", "total_variation")
METRICS = tuple([f"{c}_{k}" for c in ("x_e", "y_e", "phi_e") for k in TRACK_KEYS] +
                [f"{w}_{k}" for w in ("tau_R", "tau_L") for k in EFFORT_KEYS])
METRIC_UNITS = {}
for _c, _u in (("x_e", "m"), ("y_e", "m"), ("phi_e", "rad")):
    METRIC_UNITS.update({f"{_c}_rms": _u, f"{_c}_max": _u, f"{_c}_settling_time": "s"})
for _w in ("tau_R", "tau_L"):
    METRIC_UNITS.update({f"{_w}_{k}": "N.m" for k in EFFORT_KEYS})
