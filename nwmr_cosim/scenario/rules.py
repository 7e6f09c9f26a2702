"""The value rules of a scenario, shared by the TOML file and the command line: plant keys
and their ranges (from the plant's variable table), durations, names that become file names,
and the kinds of trajectory parameters and controller gains.

Each rule raises UserError with one line naming the key, the value and the allowed range.

Examples
--------
>>> from nwmr_cosim.scenario.rules import check_duration, check_name
>>> check_duration(20.0, step=0.01)
20.0
>>> check_name("offset")
'offset'
"""

from __future__ import annotations

import argparse
import inspect
import math
import unicodedata
from itertools import chain

from fmu_build.plant_variables import BY_NAME as _PLANT_VARS
from fmu_build.plant_variables import RANGES as _PLANT_RANGES

from .. import controllers
from ..core import args
from ..core.errors import UserError, UserTypeError, out_of_range
from ..core.io import TEMP_NAME_EXTRA
from ..laws import trajectories as tr

CONTROLLER_NAMES = ("CKC", "RSMKC", "CSMDC", "AFNTSMDC")

# plant parameters a scenario may set: name -> (kind, lo, hi, unit), derived from the plant's
# variable table (fmu_build/plant_variables.py: the FMU's own inclusive ranges, so a value the FMU
# would refuse is refused when the scenario is loaded). The initial posture x0, y0, phi0 comes
# from the trajectory start plus `initial_offset`.
SET_BY_TRAJECTORY = ("x0", "y0", "phi0")
PLANT_PARAMETERS = {
    name: ("int" if _PLANT_VARS[name].type == "Integer" else "real", lo, hi, _PLANT_VARS[name].unit)
    for name, (lo, hi) in _PLANT_RANGES.items() if name not in SET_BY_TRAJECTORY}


def num(where, key, value, lo=-math.inf, hi=math.inf, lo_open=False, integer=False):
    """A number of a scenario at TOML key `where` + `key` (``args.number``, named by the key)."""
    return args.number(f"{where}{key}", value, lo, hi, lo_open, integer=integer)


def _finite_real(value):
    """True for an int or float (not bool) that is a finite double."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:
        return False


# ---- the rules shared by the TOML file and the command line ------------------------------------

MAX_DURATION = 3600.0          # s, longest run a scenario (or --duration) may ask for
DEFAULT_STEP = 0.01            # s, the paper's controller period (Sect. 4.2)

# A run holds its whole time series in memory (the metrics, the figures and the CSV are made
# from it) and writes one CSV row per step: duration / step is limited so that an in-range
# duration and step never exhaust the machine (issue 21: 3600 s at 1e-4 s grew to 6 GB and
# ended in a MemoryError; it would have needed about 64 GB and a 28 GB CSV per controller).
MAX_STEPS = 1_000_000          # steps per run: e.g. 100 s at 1e-4 s, 3600 s at 0.0036 s
# measured (tracemalloc, AFNTSMDC with its diagnostics, 46 CSV columns), 2026-12-18
RUN_BYTES_PER_STEP = 1800      # peak memory of one run while it runs
CSV_BYTES_PER_STEP = 790       # its CSV


def check_steps(duration, step, key="duration"):
    """Refuse a run of more than MAX_STEPS steps, with its estimated memory and CSV size.

    Parameters
    ----------
    duration, step : float
        s (a whole number of steps, `check_duration`).
    key : str
        the duration's name in the message ("duration", "--duration").

    Raises
    ------
    UserError
        one line: the steps, the estimated sizes and the limit.
    """
    n = round(duration / step)
    if n > MAX_STEPS:
        raise UserError(f"{key or 'duration'} = {duration:g} s at step = {step:g} s is {n} steps "
                        f"per run, about {n * RUN_BYTES_PER_STEP / 1e9:.1f} GB of memory and a "
                        f"{n * CSV_BYTES_PER_STEP / 1e9:.1f} GB CSV per controller; allowed: at "
                        f"most {MAX_STEPS} steps per run (duration / step: here duration <= "
                        f"{MAX_STEPS * step:g} s, or step >= {duration / MAX_STEPS:g} s)")


def check_duration(value, step=None, key="duration"):
    """The one rule for a run length, used by the TOML key and by `--duration`.

    Parameters
    ----------
    value : float
        run length in s (an int or float; a bool or string is refused).
    step : float or None
        communication step in s; None (the step is not known yet, e.g. while parsing the
        command line) checks the range only, the whole-multiple rule is applied later.
    key : str
        the name used in the message ("duration", "--duration"; "": the value alone).

    Returns
    -------
    float
        the duration in s.

    Raises
    ------
    UserError
        one line naming key, value and the allowed range.
    """
    shown = f"{key} = {value!r}" if key else repr(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise UserTypeError(f"{shown} is not a number (s)")
    lo = step if step is not None else 0.0
    if not _finite_real(value) or value > MAX_DURATION or value < lo or value <= 0.0:
        low = f"[{step:g}" if step is not None else "(0"
        allowed = f"{low}, {MAX_DURATION:g}] s"
        if key:
            raise out_of_range(key, value, allowed)
        raise UserError(f"{shown} is out of range; allowed: {allowed}")
    value = float(value)
    if step is not None:
        n = round(value / step)
        if abs(n * step - value) > 1e-9 * max(1.0, value):
            raise UserError(f"{shown} is out of range; allowed: a whole multiple of step = "
                            f"{step:g} s in [{step:g}, {MAX_DURATION:g}] s (e.g. {max(n, 1) * step:g})")
        check_steps(value, step, key)
    return value


def duration_arg(text):
    """argparse type of `--duration`: check_duration without the step (known later)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number (s)") from None
    try:
        return check_duration(value, None, key="")      # argparse names the option
    except UserError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


# The longest file name the tool derives from a scenario name is "<name>_errors_window.png"
# (CSV: "<name>_AFNTSMDC.csv", figures: "_tracking.png", "_inputs.png"); every file is written
# through a temporary "." + file name + ".XXXXXXXX.tmp" (io.TEMP_NAME_EXTRA). With NAME_MAX =
# 255 bytes (ext4, xfs, btrfs, tmpfs) that leaves NAME_MAX_BYTES for the name itself.
NAME_FILE_SUFFIXES = tuple(f"_{c}.csv" for c in CONTROLLER_NAMES) + (
    "_tracking.png", "_inputs.png", "_errors_window.png")
_FS_NAME_MAX = 255
_NAME_FORBIDDEN = '/\\:*?"<>|'      # path separators and what Windows file names refuse


def _name_max_bytes():
    return _FS_NAME_MAX - TEMP_NAME_EXTRA - max(len(s.encode()) for s in NAME_FILE_SUFFIXES)


def check_name(name):
    """A scenario name that can be part of every result file name.

    Parameters
    ----------
    name : str
        1 to NAME_MAX_BYTES (223) bytes of UTF-8, printable, no whitespace, none of
        / \\ : * ? " < > |, not starting with '.'.

    Returns
    -------
    str
        name, unchanged.
    """
    if isinstance(name, str) and name in _GOOD_NAMES:      # nc.run and every sweep sample
        return name                                       # check the same few names
    limit = _name_max_bytes()
    allowed = (f"allowed: 1 to {limit} bytes (UTF-8) of printable characters without spaces, "
               f"without any of {' '.join(_NAME_FORBIDDEN)} and not starting with '.' "
               "(it names the result files)")
    if not isinstance(name, str):
        raise UserError(f"name = {name!r} is not a string; {allowed}")
    bad = (not name or name.startswith(".") or not name.isprintable()
           or any(ch.isspace() or ch in _NAME_FORBIDDEN for ch in name))
    try:
        size = len(name.encode("utf-8"))
    except UnicodeEncodeError:        # a lone surrogate
        bad, size = True, 0
    shown = name if len(name) <= 40 else f"{name[:37]}..."
    if bad:
        raise UserError(f"name = {shown!r} is invalid; {allowed}")
    if size > limit:
        raise UserError(f"name = {shown!r} is {size} bytes long; {allowed}")
    if len(_GOOD_NAMES) >= 256:
        _GOOD_NAMES.clear()
    _GOOD_NAMES.add(name)
    return name


_GOOD_NAMES = set()     # names check_name accepted (the rules are constants of the module)


DESCRIPTION_MAX = 2000      # characters: one line of report.md, README.md of an SSP, a table cell


def check_description(text):
    """A scenario description that can be written into report.md and the SSP's README as is.

    One line of printable text (spaces of any kind allowed): a NUL, a newline, a tab, an
    escape sequence or a Unicode format character (bidirectional overrides) would be written
    raw into the Markdown and change what it shows. At most DESCRIPTION_MAX characters.

    Returns
    -------
    str
        text, unchanged.
    """
    if not isinstance(text, str):
        raise UserError(f"description = {text!r} is not a string")
    for i, ch in enumerate("" if text.isprintable() else text):    # all printable: nothing to find
        if not (ch.isprintable() or unicodedata.category(ch) == "Zs"):
            raise UserError(f"description holds the control character {ch!r} at position {i}; "
                            "allowed: one line of printable text (no NUL, newline, tab or "
                            "escape character)")
    if len(text) > DESCRIPTION_MAX:
        raise UserError(f"description is {len(text)} characters long; allowed: at most "
                        f"{DESCRIPTION_MAX} (one line of the report)")
    return text


def trajectory_class(name):
    by_name = {cls.name: cls for cls in (tr.Circle, tr.Line, tr.FigureEight, tr.Spline)}
    return by_name.get(str(name).lower().replace("-", "_"))     # make_trajectory's lookup


def controller_class(name):
    name = str(name).upper()                                     # make_controller's lookup
    return getattr(controllers, name) if name in controllers.CONTROLLERS else None


def _kind(default):
    """(test, description) of the values a parameter with this default accepts."""
    if isinstance(default, bool):
        return (lambda v: isinstance(v, bool)), "true or false"
    if isinstance(default, (int, float)):
        return _is_number, "a number"
    if isinstance(default, str):
        return (lambda v: isinstance(v, str)), "a string"
    if isinstance(default, (tuple, list)) and default and isinstance(default[0], (tuple, list)):
        inner, what = _kind(default[0])

        def rows(v):
            if not isinstance(v, list):
                return False
            if set(map(type, v)) == {list} and _all_floats(chain.from_iterable(v)):
                return True           # rows of floats: each passes `inner` (at C speed)
            return all(inner(x) for x in v)
        return rows, f"a list of ({what})"
    if isinstance(default, (tuple, list)) or default is None:
        # vectors (a scalar is broadcast by check_vector) and optional lists (Spline.times)
        return (lambda v: _is_number(v) or (
            isinstance(v, list) and (_all_floats(v) or all(_is_number(x) for x in v)))), \
            "a number or a list of numbers"
    return (lambda v: True), "any value"


def _all_floats(items):
    """True when every item is a float (nan and inf too, as _is_number): a spline's 10^5
    waypoints are checked at C speed (a Python test per number took 4 s for the most
    allowed); False sends the caller to the test of each item."""
    return set(map(type, items)) <= {float}


def _is_number(v):
    """int or float, not bool; nan/inf pass (the constructor's range check names them), an
    integer beyond the double range does not (it would be an OverflowError there)."""
    if isinstance(v, float):
        return True
    return _finite_real(v)


def check_parameter_kinds(where, cls, params):
    """Refuse a trajectory parameter or controller gain whose kind differs from its default's.

    The constructors convert with float(), so "0.6" and true (bool is an int) would run
    silently; plant keys refuse them, and so does this.

    Parameters
    ----------
    where : str
        message prefix, e.g. "trajectory.params." or "gains.AFNTSMDC.".
    cls : type or None
        the trajectory or controller class (None: unknown name, reported by its factory).
    params : dict
        parameter name -> value from the TOML file.

    Raises
    ------
    UserError
        "<where><key> = <value> is not <kind>" (the kind of the constructor's default).
    """
    if cls is None:
        return
    sig = inspect.signature(cls).parameters
    for k, v in params.items():
        p = sig.get(k)
        if p is None or p.default is inspect.Parameter.empty:
            continue                  # an unknown name: make_trajectory/make_controller list them
        test, what = _kind(p.default)
        if not test(v):
            raise UserError(f"{where}{k} = {v!r} is not {what}")


def controller_names():
    return tuple(controllers.CONTROLLERS)
