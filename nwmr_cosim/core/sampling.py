"""Distributions of the Monte Carlo sweep and the per-sample random streams.

    d = make_distribution({"dist": "truncnormal", "mean": 0.0, "std": 0.02,
                           "low": -0.05, "high": 0.05, "unit": "m"}, where="distributions[0].")
    rng = sample_rng(master_seed, i)        # numpy Generator of sample i
    x = d.draw(rng)                         # one value, in the config's unit
    d.to_si(x)                              # the same value in SI

Sample i's generator is ``numpy.random.default_rng(numpy.random.SeedSequence([seed, i]))``: it
depends on the master seed and the sample index only, so a sweep gives the same draws
whatever the number of workers or the order in which samples finish. Inside a sample the
distributions draw one value each, in the order of the config file.

Distributions (parameters in the unit given by ``unit``):

    uniform       low, high                    low < high; U[low, high)
    normal        mean, std                    std > 0
    truncnormal   mean, std, low, high         std > 0, low < high; the normal(mean, std)
                                               conditioned on low <= x <= high (inverse CDF)
    choice        values [, weights]           values non-empty; weights >= 0, same length,
                                               positive sum (default: equal)

Every parameter must be a finite float64, and so must everything computed from it: the
spread high - low, the standardised bounds (low - mean) / std, mean +- Z_MAX std of a normal
(every draw it can make), the sum of the weights, and each value the distribution can draw
converted to SI. A config whose arithmetic would overflow is refused when it is read, so no
sample can fail on it later (issue 21).

Units: each distribution states its ``unit``; it must be the SI unit of the scenario value it
sets or one of the scaled units of ``UNIT_SCALE`` (cm, mm, g, deg, deg/s, ms, ...), which are
converted to SI before the value enters the scenario.

Examples
--------
>>> from nwmr_cosim.core import sampling
>>> d = sampling.make_distribution({"dist": "uniform", "low": 1.0, "high": 2.0, "unit": "kg"},
...                                si_unit="kg")
>>> round(d.draw(sampling.sample_rng(7, 0)), 6)          # kg
1.625095
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import UserError

__all__ = ["DISTRIBUTIONS", "UNIT_SCALE", "Distribution", "make_distribution", "sample_rng",
           "norm_cdf", "norm_ppf", "truncnorm_mean"]

DISTRIBUTIONS = ("uniform", "normal", "truncnormal", "choice")

# unit -> (SI unit, factor to SI)
UNIT_SCALE = {
    "cm": ("m", 1e-2), "mm": ("m", 1e-3), "km": ("m", 1e3),
    "g": ("kg", 1e-3),
    "deg": ("rad", math.pi / 180.0), "mrad": ("rad", 1e-3),
    "deg/s": ("rad/s", math.pi / 180.0),
    "cm/s": ("m/s", 1e-2), "mm/s": ("m/s", 1e-3),
    "ms": ("s", 1e-3),
    "g.m2": ("kg.m2", 1e-3), "kg.cm2": ("kg.m2", 1e-4),
    "mN": ("N", 1e-3), "mN.m": ("N.m", 1e-3), "N.mm": ("N.m", 1e-3),
}

_PARAMS = {"uniform": ("low", "high"), "normal": ("mean", "std"),
           "truncnormal": ("mean", "std", "low", "high"), "choice": ("values",)}
_OPTIONAL = {"choice": ("weights",)}


def sample_rng(seed, index):
    """The generator of sample `index` of a sweep with master seed `seed`."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))


# -- standard normal CDF and its inverse (no scipy needed) --------------------------------------

def norm_cdf(x):
    """Phi(x), accurate in both tails (erfc)."""
    return 0.5 * math.erfc(-x / math.sqrt(2.0))


def norm_pdf(x):
    return math.exp(-0.5 * x * x) / math.sqrt(2.0 * math.pi)


# Acklam's rational approximation (relative error 1.2e-9), refined by one Halley step.
_A = (-3.969683028665376e+01, 2.209460984245205e+02, -2.759285104469687e+02,
      1.383577518672690e+02, -3.066479806614716e+01, 2.506628277459239e+00)
_B = (-5.447609879822406e+01, 1.615858368580409e+02, -1.556989798598866e+02,
      6.680131188771972e+01, -1.328068155288572e+01)
_C = (-7.784894002430293e-03, -3.223964580411365e-01, -2.400758277161838e+00,
      -2.549732539343734e+00, 4.374664141464968e+00, 2.938163982698783e+00)
_D = (7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e+00,
      3.754408661907416e+00)


def norm_ppf(p):
    """Phi^-1(p) for 0 < p < 1."""
    if not 0.0 < p < 1.0:
        if p == 0.0:
            return -math.inf
        if p == 1.0:
            return math.inf
        raise ValueError(f"norm_ppf: p = {p!r} outside [0, 1]")
    plow = 0.02425
    if p < plow:
        q = math.sqrt(-2.0 * math.log(p))
        x = ((((((_C[0] * q + _C[1]) * q + _C[2]) * q + _C[3]) * q + _C[4]) * q + _C[5]) /
             ((((_D[0] * q + _D[1]) * q + _D[2]) * q + _D[3]) * q + 1.0))
    elif p <= 1.0 - plow:
        q = p - 0.5
        r = q * q
        x = ((((((_A[0] * r + _A[1]) * r + _A[2]) * r + _A[3]) * r + _A[4]) * r + _A[5]) * q /
             (((((_B[0] * r + _B[1]) * r + _B[2]) * r + _B[3]) * r + _B[4]) * r + 1.0))
    else:
        q = math.sqrt(-2.0 * math.log1p(-p))
        x = -((((((_C[0] * q + _C[1]) * q + _C[2]) * q + _C[3]) * q + _C[4]) * q + _C[5]) /
              ((((_D[0] * q + _D[1]) * q + _D[2]) * q + _D[3]) * q + 1.0))
    # Halley refinement
    e = norm_cdf(x) - p
    u = e * math.sqrt(2.0 * math.pi) * math.exp(0.5 * x * x)
    return x - u / (1.0 + 0.5 * x * u)


def truncnorm_mean(mean, std, low, high):
    """Analytic mean of normal(mean, std) truncated to [low, high]."""
    a, b = (low - mean) / std, (high - mean) / std
    if a > 0:                       # mirror into the left tail where the CDFs are accurate
        return -truncnorm_mean(-mean, std, -high, -low)
    z = norm_cdf(b) - norm_cdf(a)
    return mean + std * (norm_pdf(a) - norm_pdf(b)) / z


# -- distributions ------------------------------------------------------------------------------

@dataclass(frozen=True)
class Distribution:
    """One distribution of a sweep; parameters in `unit`, `scale` converts to SI."""
    kind: str
    params: dict
    unit: str
    si_unit: str = ""
    scale: float = 1.0
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

    def draw(self, rng):
        """One value (float, or the chosen TOML value for `choice`), in `unit`."""
        p = self.params
        if self.kind == "uniform":
            return float(rng.uniform(p["low"], p["high"]))
        if self.kind == "normal":
            return float(p["mean"] + p["std"] * rng.standard_normal())
        if self.kind == "truncnormal":
            return self._truncnormal(rng.random())
        values = p["values"]
        w = p.get("weights")
        if w is None:
            return values[int(rng.integers(len(values)))]
        return values[int(rng.choice(len(values), p=self._probs()))]

    def _probs(self):
        if "p" not in self._cache:
            w = np.asarray(self.params["weights"], dtype=float)
            self._cache["p"] = w / w.sum()
        return self._cache["p"]

    def _truncnormal(self, u):
        p = self.params
        mu, sd, lo, hi = p["mean"], p["std"], p["low"], p["high"]
        a, b = (lo - mu) / sd, (hi - mu) / sd
        sign = 1.0
        if a > 0:                   # upper tail: sample the mirrored lower tail (accurate CDF)
            a, b, sign = -b, -a, -1.0
        ca, cb = norm_cdf(a), norm_cdf(b)
        q = ca + u * (cb - ca)
        if q <= 0.0:
            z = a
        elif q >= 1.0:
            z = b
        else:
            z = min(max(norm_ppf(q), a), b)
        x = mu + sign * sd * z
        return float(min(max(x, lo), hi))

    def to_si(self, value):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return value
        return float(value) * self.scale if self.scale != 1.0 else value

    def describe(self):
        return {"dist": self.kind, **self.params, "unit": self.unit, "si_unit": self.si_unit,
                "to_si": self.scale}

    def mean(self):
        """The analytic mean in `unit` (None for a non-numeric choice)."""
        p = self.params
        if self.kind == "uniform":
            # halves first: low + high overflows for two large bounds of one sign (the same
            # float as 0.5 * (low + high) whenever that one is finite)
            return 0.5 * p["low"] + 0.5 * p["high"]
        if self.kind == "normal":
            return p["mean"]
        if self.kind == "truncnormal":
            return truncnorm_mean(p["mean"], p["std"], p["low"], p["high"])
        vals = p["values"]
        if not all(_is_num(v) for v in vals):
            return None
        w = self._probs() if p.get("weights") is not None else np.full(len(vals), 1.0 / len(vals))
        return float(np.dot(w, np.asarray(vals, dtype=float)))


def _is_num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


# |z| of a standard normal draw stays below this: numpy's ziggurat tail is -log(U) / 3.65 with
# U of 53 bits, so |z| < 11; a normal whose mean +- Z_MAX std is finite never draws an overflow.
Z_MAX = 40.0


def _as_float(v):
    """float(v), or None if v is not a number or has no finite float64 (TOML integers are
    unbounded: float(10**400) raises OverflowError)."""
    if not _is_num(v):
        return None
    try:
        f = float(v)
    except OverflowError:
        return None
    return f if math.isfinite(f) else None


def _num(where, key, v, positive=False):
    if _as_float(v) is None:
        raise UserError(f"{where}{key} = {v!r} is not a finite number")
    if positive and not v > 0:
        raise UserError(f"{where}{key} = {v!r} is out of range; allowed: > 0")
    return float(v)


def make_distribution(table, where="", si_unit=None):
    """Validate one distribution table (keys: dist, its parameters, unit; `key` is the
    caller's) and return a Distribution. `si_unit`: the SI unit of the target value (a string,
    a tuple of acceptable SI units, or None if the target's unit is not known: then `unit` is
    a label only)."""
    if not isinstance(table, dict):
        raise UserError(f"{where.rstrip('.')} must be a table")
    kind = table.get("dist")
    if kind is None:
        raise UserError(f"{where}dist is missing; allowed: {', '.join(DISTRIBUTIONS)}")
    if kind not in DISTRIBUTIONS:
        raise UserError(f"{where}dist = {kind!r} is unknown; allowed: {', '.join(DISTRIBUTIONS)}")
    allowed = set(_PARAMS[kind]) | set(_OPTIONAL.get(kind, ())) | {"dist", "unit", "key"}
    for k in table:
        if k not in allowed:
            raise UserError(f"{where}{k} is an unknown key for dist = {kind!r}; allowed: "
                            f"{', '.join(sorted(allowed))}")
    for k in _PARAMS[kind]:
        if k not in table:
            raise UserError(f"{where}{k} is missing (dist = {kind!r} needs {', '.join(_PARAMS[kind])})")
    unit = table.get("unit")
    if unit is None:
        raise UserError(f"{where}unit is missing; allowed: " + _unit_hint(si_unit))
    if not isinstance(unit, str) or not unit:
        raise UserError(f"{where}unit = {unit!r} must be a unit string")
    si, scale = _resolve_unit(where, unit, si_unit)

    p = {}
    if kind == "uniform":
        p["low"], p["high"] = _num(where, "low", table["low"]), _num(where, "high", table["high"])
        if not p["low"] < p["high"]:
            raise UserError(f"{where}high = {table['high']!r} is out of range; allowed: > low = {table['low']!r}")
    elif kind == "normal":
        p["mean"] = _num(where, "mean", table["mean"])
        p["std"] = _num(where, "std", table["std"], positive=True)
    elif kind == "truncnormal":
        p["mean"] = _num(where, "mean", table["mean"])
        p["std"] = _num(where, "std", table["std"], positive=True)
        p["low"], p["high"] = _num(where, "low", table["low"]), _num(where, "high", table["high"])
        if not p["low"] < p["high"]:
            raise UserError(f"{where}high = {table['high']!r} is out of range; allowed: > low = {table['low']!r}")
        a, b = (p["low"] - p["mean"]) / p["std"], (p["high"] - p["mean"]) / p["std"]
        if min(abs(a), abs(b)) > 30 and a * b > 0:
            raise UserError(f"{where}low, high = [{p['low']!r}, {p['high']!r}] lie more than 30 std "
                            "from the mean; allowed: an interval the normal distribution reaches")
    else:
        vals = table["values"]
        if not isinstance(vals, list) or not vals:
            raise UserError(f"{where}values = {vals!r} must be a non-empty array")
        for j, v in enumerate(vals):
            if isinstance(v, (dict, list)):
                raise UserError(f"{where}values[{j}] = {v!r} must be a number, string or boolean")
            if _is_num(v) and _as_float(v) is None:
                raise UserError(f"{where}values[{j}] = {v!r} is not finite")
            if isinstance(v, str):
                _check_choice_text(where, j, v)
        p["values"] = list(vals)
        if "weights" in table:
            w = table["weights"]
            if not isinstance(w, list) or len(w) != len(vals):
                raise UserError(f"{where}weights = {w!r} must be an array of {len(vals)} numbers "
                                "(one per value)")
            w = [_num(where, f"weights[{j}]", x) for j, x in enumerate(w)]
            if any(x < 0 for x in w) or not sum(w) > 0:
                raise UserError(f"{where}weights = {table['weights']!r} is out of range; allowed: "
                                "numbers >= 0 with a positive sum")
            p["weights"] = w
    _check_arithmetic(where, kind, p, unit, si, scale)
    return Distribution(kind=kind, params=p, unit=unit, si_unit=si, scale=scale)


def _check_choice_text(where, j, v):
    """A string value of a choice is one printable line that reads as no number or boolean:
    it becomes one cell of results.csv, which must read back as this very string (issue 28:
    a \\n, \\f, \\x85 or \\u2028 once split a row; "1.5" would read back as a number)."""
    shown = repr(v) if len(v) <= 60 else repr(v[:57]) + "..."
    if not v or len(v) > 200 or not v.isprintable():
        raise UserError(f"{where}values[{j}] = {shown} is refused; allowed: a string of 1 to 200 "
                        "printable characters (no line break, tab or control character)")
    try:
        float(v)
        reads_as = "a number"
    except ValueError:
        reads_as = "a boolean" if v in ("true", "false") else None
    if reads_as is not None:
        raise UserError(f"{where}values[{j}] = {shown} is a string that reads as {reads_as}; "
                        "allowed: a name, or the value without quotes")


def _check_arithmetic(where, kind, p, unit, si, scale):
    """Refuse parameters whose draws, SI values, spread or mean overflow float64 (each one
    finite on its own is not enough: U[-1.7e308, 1.7e308) has high - low = inf)."""
    def refuse(what, allowed):
        raise UserError(f"{where}{what} overflows float64; allowed: {allowed}")

    in_si = f" (in {si}: x {scale:g})" if scale != 1.0 else ""
    if kind in ("uniform", "truncnormal"):
        lo, hi = p["low"], p["high"]
        if kind == "uniform" and not math.isfinite(hi - lo):     # numpy draws low + (high - low) u
            refuse(f"high - low = {hi!r} - {lo!r}", "low and high whose difference is a finite "
                   "number (|high - low| < 1.7e308)")
        if not (math.isfinite(lo * scale) and math.isfinite(hi * scale)):
            refuse(f"low, high = [{lo!r}, {hi!r}] {unit}{in_si}", "values finite in SI")
    if kind == "normal":
        mu, sd = p["mean"], p["std"]
        reach = abs(mu) + Z_MAX * sd
        if not (math.isfinite(reach) and math.isfinite(reach * scale)):
            refuse(f"mean +- {Z_MAX:g} std = {mu!r} +- {Z_MAX:g} x {sd!r} {unit}{in_si}",
                   f"mean and std with |mean| + {Z_MAX:g} std finite in SI (the range of the "
                   "draws)")
    if kind == "truncnormal":
        mu, sd, lo, hi = p["mean"], p["std"], p["low"], p["high"]
        a, b = (lo - mu) / sd, (hi - mu) / sd
        if not (math.isfinite(a) and math.isfinite(b)):
            refuse(f"(low - mean) / std, (high - mean) / std = ({lo!r} - {mu!r}) / {sd!r}, "
                   f"({hi!r} - {mu!r}) / {sd!r}", "mean and std for which the truncation bounds "
                   "are a finite number of std from the mean")
    if kind == "choice":
        for j, v in enumerate(p["values"]):
            if not _is_num(v):
                continue
            f = _as_float(v)
            if f is None:
                raise UserError(f"{where}values[{j}] = {v!r} is not a finite number")
            if not math.isfinite(f * scale):
                refuse(f"values[{j}] = {v!r} {unit}{in_si}", "values finite in SI")
        if "weights" in p and not math.isfinite(sum(p["weights"])):
            refuse(f"the sum of weights = {p['weights']!r}", "weights with a finite sum (they "
                   "are normalised by it)")


def _unit_hint(si_unit):
    if si_unit is None:
        return "any unit label (this value has no known unit)"
    sis = (si_unit,) if isinstance(si_unit, str) else tuple(si_unit)
    scaled = [u for u, (s, _) in UNIT_SCALE.items() if s in sis]
    return ", ".join(list(sis) + scaled)


def _resolve_unit(where, unit, si_unit):
    """(SI unit, factor) of `unit` for a target whose SI unit is si_unit."""
    if si_unit is None:
        return unit, 1.0
    sis = (si_unit,) if isinstance(si_unit, str) else tuple(si_unit)
    if unit in sis:
        return unit, 1.0
    if unit in UNIT_SCALE and UNIT_SCALE[unit][0] in sis:
        return UNIT_SCALE[unit]
    raise UserError(f"{where}unit = {unit!r} does not fit this value; allowed: {_unit_hint(si_unit)}")
