"""The claims map's grid and its runs: `ClaimsGrid` (controller periods x boundary layers x
sensing x settling-band factors), the scenario of one grid run (``grid_scenario``) and the runs
of a grid, each once, keyed by everything that determines it (``grid_jobs``).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass

from ..core.errors import UserError, UserTypeError, arg, interval_text, out_of_range
from ..core.io import json_safe
from ..fmi.plant import fmu_digest
from ..laws.paper_claims import PAPER_CONTROLLERS
from ..paper.study import PAPER_EXPERIMENTS
from ..scenario.scenario import builtin, scenario_to_dict
from ..sim.backends import check_backend
from .defaults import (
    DEFAULT_BAND_FACTORS,
    DEFAULT_PERIODS,
    DEFAULT_VARRHO,
    ENCODER_CPR,
    LAYER_CONTROLLERS,
    SENSING,
)
from .run_records import RECORD_SCHEMA as _RECORD_SCHEMA

__all__ = ["ClaimsGrid", "grid_scenario", "fmu_identity", "band_key", "grid_jobs", "job_of"]


# =============================================================================================
# the grid

@dataclass(frozen=True)
class ClaimsGrid:
    """The grid of a claims map.

    Parameters
    ----------
    periods : tuple of float
        Controller periods = communication steps, s; each in [1e-4, 0.1] and dividing the run.
    varrho : tuple of float
        Boundary-layer thicknesses of CSMDC and AFNTSMDC (both components), in (0, 10].
    sensing : tuple of str
        "exact" and/or "encoder".
    encoder_cpr : int
        Encoder counts per wheel revolution for "encoder", >= 1.
    duration : float or None
        Run length, s; None: each experiment's own (the paper's 20 s). Shorter: claims null.
    fmu : str or None
        Plant FMU path (None: the bundled one).
    fmi_version : int
        The plant FMU's FMI version, 2 or 3.
    backend : str
        "python" or "native" (runner.run_one: the whole run through the closed-loop FMU).
    bands : tuple of float
        Factors of the scenarios' settling bands, each in (0, 100]: the band dimension (every
        run's settling times are taken with each; the runs do not depend on it). The map's
        main verdicts are at factor 1, which is always computed.

    Raises
    ------
    UserError
        From ``validate()``: an empty dimension, a value out of its range, a period that does
        not divide the run, an unknown sensing or backend, a bad plant FMU.

    Examples
    --------
    >>> import nwmr_cosim as nc
    >>> g = nc.ClaimsGrid(periods=(0.01, 0.005), varrho=(0.04,), sensing=("exact",)).validate()
    >>> g.periods, g.bands
    ((0.01, 0.005), (0.5, 1.0, 2.0))
    >>> nc.ClaimsGrid(periods=(0.0,)).validate()
    Traceback (most recent call last):
    ...
    nwmr_cosim.core.errors.UserError: periods 0.0 is out of range; allowed: [0.0001, 0.1]
    """
    periods: tuple = DEFAULT_PERIODS
    varrho: tuple = DEFAULT_VARRHO
    sensing: tuple = SENSING
    encoder_cpr: int = ENCODER_CPR
    duration: float | None = None
    fmu: str | None = None
    fmi_version: int = 2
    backend: str = "python"
    bands: tuple = DEFAULT_BAND_FACTORS

    def validate(self):
        """A normalised copy (floats, duplicates removed, order kept); raises UserError."""
        periods = _unique([_number(arg("periods"), p, 1e-4, 0.1) for p in _seq(arg("periods"), self.periods)])
        varrho = _unique([_number(arg("varrho"), v, 0.0, 10.0, lo_open=True)
                          for v in _seq(arg("varrho"), self.varrho)])
        sensing = _unique(list(_seq(arg("sensing"), self.sensing, strings=True)))
        for s in sensing:
            if s not in SENSING:
                raise UserError(f"{arg('sensing')} {s!r} is unknown; allowed: {', '.join(SENSING)}")
        cpr = self.encoder_cpr
        if isinstance(cpr, bool) or not isinstance(cpr, int) or not 1 <= cpr <= 10**9:
            raise UserError(f"encoder_cpr = {cpr!r} is out of range; allowed: an integer in [1, 1e9]")
        dur = None if self.duration is None else _number("duration", self.duration, 0.0, 3600.0,
                                                         lo_open=True)
        for p in periods:
            for e in PAPER_EXPERIMENTS:
                d = dur if dur is not None else builtin(e).duration
                n = round(d / p)
                if n < 1 or abs(n * p - d) > 1e-9 * max(1.0, d):
                    raise UserError(f"{arg('periods')} {p:g}: the {e} run of {d:g} s is not a whole "
                                    "number of such periods; allowed: a period that divides it")
        if self.fmi_version not in (2, 3) or isinstance(self.fmi_version, bool):
            raise UserError(f"fmi_version = {self.fmi_version!r} is out of range; allowed: 2 or 3")
        bands = _unique([_number(arg("bands"), f, 0.0, 100.0, lo_open=True)
                         for f in _seq(arg("bands"), self.bands)])
        return ClaimsGrid(tuple(periods), tuple(varrho), tuple(sensing), int(cpr), dur,
                          None if self.fmu is None else str(self.fmu), int(self.fmi_version),
                          check_backend(self.backend), tuple(bands))

    def points(self):
        """[(period, varrho, sensing)] in output order (sensing, then period, then varrho)."""
        return [(p, v, s) for s in self.sensing for p in self.periods for v in self.varrho]

    def identity(self):
        """Everything the grid's results depend on (JSON)."""
        return {"periods": list(self.periods), "varrho": list(self.varrho),
                "sensing": list(self.sensing), "encoder_cpr": self.encoder_cpr,
                "duration": self.duration, "fmu": self.fmu or "bundled",
                "fmi_version": self.fmi_version, "bands": list(self.bands),
                **({"backend": self.backend} if self.backend != "python" else {})}

    def band_factors(self):
        """The band factors evaluated: the grid's, with 1 (the main verdicts) first if absent."""
        return self.bands if 1.0 in self.bands else (1.0,) + tuple(self.bands)


def _seq(name, v, strings=False):
    """v as a non-empty tuple (a single number is one value; a string is refused where
    numbers belong, and is one value of a list of names)."""
    if isinstance(v, (str, bytes)) and not strings:
        raise UserTypeError(f"{name} = {v!r} is not a list of numbers; allowed: one or more numbers")
    if isinstance(v, (str, bytes, dict)) or not hasattr(v, "__iter__"):
        v = (v,)
    v = tuple(v)
    if not v:
        raise UserError(f"{name} is empty; allowed: one or more values")
    return v


def _number(name, v, lo, hi, lo_open=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise UserTypeError(f"{name} {v!r} is not a number; allowed: numbers in "
                            f"{'(' if lo_open else '['}{lo:g}, {hi:g}]")
    if isinstance(v, int) and abs(v) > 1e300:     # float() of it would raise OverflowError
        raise UserError(f"{name}: an integer beyond the float range is out of range; allowed: "
                        f"{interval_text(lo, hi, lo_open)}")
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
            or v < lo or v > hi or (lo_open and v == lo):
        if isinstance(v, float) and math.isnan(v):
            raise out_of_range(name, v, interval_text(lo, hi, lo_open))
        raise UserError(f"{name} {v!r} is out of range; allowed: {interval_text(lo, hi, lo_open)}")
    return float(v)


def _unique(xs):
    out = []
    for x in xs:
        if x not in out:
            out.append(x)
    return out


# =============================================================================================
# jobs: one run of one experiment with one controller

def grid_scenario(experiment, controllers, period, varrho, sensing, grid):
    """The validated Scenario of `experiment` at one grid point for `controllers`.

    Parameters
    ----------
    experiment : str
        offset, load or disturbance.
    controllers : list of str
        The controllers it lists; only CSMDC / AFNTSMDC get `varrho` (and their period) as gains.
    period : float
        Controller period = communication step, s.
    varrho : float or None
        Boundary-layer thickness (None only when no layer controller is listed).
    sensing : str
        "exact" or "encoder" (``grid.encoder_cpr`` counts per revolution).
    grid : ClaimsGrid

    Returns
    -------
    Scenario
    """
    sc = builtin(experiment)
    sc.step = period
    if grid.duration is not None:
        sc.duration = grid.duration
    sc.controllers = list(controllers)
    # the period is written into the gains so that scenarios.sampled_layer_gains sees it too
    sc.gains = {c: {"period": period, "varrho": [varrho, varrho]}
                for c in controllers if c in LAYER_CONTROLLERS}
    if sensing == "encoder":
        sc.sensor.encoder_cpr = grid.encoder_cpr
    if grid.fmu:
        sc.fmu_path = grid.fmu
    return sc.validate()


def fmu_identity(grid):
    """The plant FMU's content (``plant.fmu_digest``): a rebuilt plant or another file at the
    same path never reuses the records of the old one."""
    return fmu_digest(grid.fmu or None)


def band_key(f):
    """A band factor as the records' and files' key: "0.5", "1", "2"."""
    return f"{f:g}"


def _job_key(sc, controller, grid, fmu_id=None):
    # the record holds the settling times for these factors: another set is another record
    doc = {"record_schema": _RECORD_SCHEMA, "scenario": scenario_to_dict(sc),
           "bands": [band_key(f) for f in sorted(grid.band_factors())],
           "controller": controller, "fmu": grid.fmu or "bundled", "fmi_version": grid.fmi_version,
           "fmu_content": fmu_id if fmu_id is not None else fmu_identity(grid)}
    if grid.backend != "python":      # python keys as before: existing records stay valid
        doc["backend"] = grid.backend
    text = json.dumps(json_safe(doc), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def grid_jobs(grid):
    """The runs of the grid, each once: [{key, experiment, controller, period, varrho (None for
    CKC and RSMKC), sensing, scenario, fmu, fmi_version}], the longest (shortest period) first
    so that workers finish together."""
    jobs, fmu_id = [], fmu_identity(grid)
    for s in grid.sensing:
        for p in sorted(grid.periods):
            for e in PAPER_EXPERIMENTS:
                for c in PAPER_CONTROLLERS:
                    for v in (grid.varrho if c in LAYER_CONTROLLERS else (None,)):
                        sc = grid_scenario(e, [c], p, v, s, grid)
                        jobs.append({"key": _job_key(sc, c, grid, fmu_id), "experiment": e, "controller": c,
                                     "period": p, "varrho": v, "sensing": s, "scenario": sc,
                                     "fmu": grid.fmu, "fmi_version": grid.fmi_version,
                                     "backend": grid.backend,
                                     "bands": tuple(grid.band_factors())})
    return jobs


def job_of(jobs, period, varrho, sensing, experiment, controller):
    v = varrho if controller in LAYER_CONTROLLERS else None
    for j in jobs:
        if (j["period"], j["varrho"], j["sensing"], j["experiment"], j["controller"]) == \
                (period, v, sensing, experiment, controller):
            return j
    raise KeyError((period, varrho, sensing, experiment, controller))
