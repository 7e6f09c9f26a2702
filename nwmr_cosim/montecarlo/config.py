"""Sweep configuration: read and validate a sweep TOML file, and draw its samples.

    cfg = load_config("examples/sweep.toml", samples=50)
    draw_sample(cfg, 7)            # {key: SI value} of sample 7
    sample_scenario(cfg, 7)        # its validated Scenario

Config (every key, unit and range: docs/sweep.md): a base scenario (built-in name, scenario
file or inline `[scenario]` table), `[[distributions]]` of scenario values addressed by dotted
keys ("plant.dm", "initial_offset.x", "disturbances[0].amplitude", "sensor.noise_pos", ...),
the controllers to compare, `samples` and the master `seed`.

Determinism: sample i draws from ``default_rng(SeedSequence([seed, i]))`` (core/sampling.py), the
distributions in file order; the sensor-noise seed of sample i (when the scenario has sensor
noise and `sensor.seed` is not itself a distribution) is drawn from
``SeedSequence([seed, i, 1])``. So a sample's values and results depend on (config, i) only,
not on the number of workers or on the order in which samples finish.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..controllers import CONTROLLERS
from ..core import args
from ..core.errors import UserError
from ..core.io import check_depth, read_toml
from ..core.sampling import make_distribution, sample_rng
from ..laws.metrics import METRICS
from ..scenario.scenario import BUILTINS, PLANT_PARAMETERS, builtin, scenario_to_dict
from ..scenario.files import load_scenario, scenario_from_dict

__all__ = ["SweepConfig", "load_config", "config_from_dict", "parse_key", "draw_sample",
           "sample_scenario", "DEFAULT_HEADLINE", "jsonable"]

DEFAULT_HEADLINE = ("x_e_rms", "y_e_rms", "phi_e_rms", "y_e_max")

_TOP_KEYS = {"base", "scenario", "samples", "seed", "controllers", "distributions", "fmu",
             "fmi_version", "summary", "backend"}
# values that must stay a whole number of steps: only a `choice` of such values can vary them
_DISCRETE_ONLY = {"duration"}


@dataclass
class SweepConfig:
    """A validated sweep config. `base` is the scenario document (scenario_to_dict form)."""
    base: dict
    distributions: list            # [(key, path, Distribution)]
    controllers: list
    samples: int
    seed: int
    fmu: str | None = None
    fmi_version: int = 2
    fmu_names: dict = field(default_factory=dict)
    headline: tuple = DEFAULT_HEADLINE
    source: str = "<config>"
    sensor_seed_per_sample: bool = False
    backend: str = "python"        # "python" or "native" controllers (native_backend)
    # False: neither the file nor --backend named one; run_sweep then chooses (issue 29:
    # native_controllers.default_backend, or the recorded sweep's on --resume). Not identity.
    backend_given: bool = True

    @property
    def keys(self):
        return [k for k, _, _ in self.distributions]

    def normalised(self):
        """Everything that determines the results, except the number of samples."""
        return {"base": self.base, "controllers": list(self.controllers), "seed": self.seed,
                "distributions": [{"key": k, **d.describe()} for k, _, d in self.distributions],
                "fmu": self.fmu or "bundled", "fmi_version": self.fmi_version,
                "fmu_names": dict(self.fmu_names),
                "sensor_seed_per_sample": self.sensor_seed_per_sample,
                # the native controllers are expected bit-identical, but a resume never mixes
                # two backends' results (absent for python: earlier sweeps keep their token)
                **({"backend": self.backend} if self.backend != "python" else {})}

    def token(self):
        text = json.dumps(jsonable(self.normalised()), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def jsonable(obj):
    """obj with str keys, lists for tuples and non-finite floats as None / "inf" / "-inf"."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
    return obj


def load_config(path, samples=None, backend=None):
    """Read and validate a sweep TOML file (docs/sweep.md lists its keys).

    Parameters
    ----------
    path : str or Path
        The config, e.g. examples/sweep.toml.
    samples : int or None
        Override its number of samples N.
    backend : {"python", "native"} or None
        Override its controller backend.

    Returns
    -------
    SweepConfig
        An error raises UserError naming the file, key and allowed range.

    Raises
    ------
    UserError
        The file does not exist or a key or value of it is refused.

    Examples
    --------
    >>> nc.load_sweep_config("missing.toml")
    Traceback (most recent call last):
    ...
    nwmr_cosim.core.errors.UserError: sweep config 'missing.toml' does not exist
    """
    p = args.path("path", path, "a sweep TOML file")
    args.optional(args.integer, "samples", samples, 1, 10**8)
    if backend is not None:
        args.choice("backend", backend, ("python", "native"))
    doc = read_toml(p, "sweep config")
    try:
        return config_from_dict(doc, base_dir=p.parent, source=str(p), samples=samples,
                                backend=backend)
    except UserError as exc:
        raise UserError(f"{p}: {exc}") from None


def _int(key, v, lo, hi):
    if isinstance(v, bool) or not isinstance(v, int):
        raise UserError(f"{key} = {v!r} is not an integer")
    if not lo <= v <= hi:
        raise UserError(f"{key} = {v!r} is out of range; allowed: [{lo}, {hi}]")
    return int(v)


def _deep_merge(a, b):
    out = copy.deepcopy(a)
    for k, v in b.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def config_from_dict(doc, base_dir=".", source="<config>", samples=None, backend=None):
    """Validate the TOML document of a sweep config; returns a SweepConfig (backend, if
    given, overrides the document's ``backend``)."""
    if not isinstance(doc, dict):
        raise UserError("the sweep config must be a table")
    check_depth(doc, "sweep config")   # bounds the deep merge below (and every repr, copy)
    for k in doc:
        if k not in _TOP_KEYS:
            raise UserError(f"{k} is an unknown key; allowed: {', '.join(sorted(_TOP_KEYS))}")
    # base scenario --------------------------------------------------------------------------
    base = doc.get("base")
    inline = doc.get("scenario")
    if base is None and inline is None:
        raise UserError("base is missing; allowed: a built-in scenario "
                        f"({', '.join(BUILTINS)}), a scenario .toml file, or a [scenario] table")
    if base is not None:
        if not isinstance(base, str):
            raise UserError(f"base = {base!r} must be a built-in name ({', '.join(BUILTINS)}) or a .toml path")
        if base in BUILTINS:
            sc = builtin(base)
        else:
            bp = Path(base)
            if not bp.is_absolute():
                bp = Path(base_dir) / bp
            try:
                sc = load_scenario(str(bp))
            except UserError as exc:
                raise UserError(f"base: {exc}") from None
        base_doc = scenario_to_dict(sc.validate())
    else:
        base_doc = {}
    if inline is not None:
        if not isinstance(inline, dict):
            raise UserError("scenario must be a table (an inline scenario, keys as in a scenario file)")
        base_doc = _deep_merge(base_doc, inline)
    if "controllers" in doc:
        ctrls = doc["controllers"]
        if not isinstance(ctrls, list) or not ctrls:
            raise UserError(f"controllers = {ctrls!r} must be a non-empty list of names")
        base_doc["controllers"] = list(ctrls)
    try:
        sc = scenario_from_dict(base_doc)
    except UserError as exc:
        raise UserError(f"scenario: {exc}") from None
    if sc.fmu_path is not None and not Path(sc.fmu_path).is_absolute():
        sc.fmu_path = str((Path(base_dir) / sc.fmu_path).resolve())
    base_doc = scenario_to_dict(sc)
    controllers = list(sc.controllers)

    # run options ----------------------------------------------------------------------------
    if samples is None:
        if "samples" not in doc:
            raise UserError("samples is missing; allowed: an integer >= 1 (or --samples N)")
        samples = doc["samples"]
        n = _int("samples", samples, 1, 10**8)
    else:
        n = _int(args.arg("samples"), samples, 1, 10**8)
    if "seed" not in doc:
        raise UserError("seed is missing; allowed: an integer in [0, 2^63 - 1] (every draw comes from it)")
    seed = _int("seed", doc["seed"], 0, 2**63 - 1)
    fmi_version = doc.get("fmi_version", 2)
    if fmi_version not in (2, 3) or isinstance(fmi_version, bool):
        raise UserError(f"fmi_version = {fmi_version!r} is out of range; allowed: 2 or 3")
    fmu = doc.get("fmu", sc.fmu_path)
    if fmu is not None:
        if not isinstance(fmu, str):
            raise UserError(f"fmu = {fmu!r} must be the path of a plant FMU")
        fp = Path(fmu)
        fmu = str(fp if fp.is_absolute() else (Path(base_dir) / fp).resolve())
    headline = DEFAULT_HEADLINE
    if "summary" in doc:
        s = doc["summary"]
        if not isinstance(s, dict):
            raise UserError("summary must be a table")
        for k in s:
            if k != "metrics":
                raise UserError(f"summary.{k} is an unknown key; allowed: metrics")
        hm = s.get("metrics", list(DEFAULT_HEADLINE))
        if not isinstance(hm, list) or not hm:
            raise UserError(f"summary.metrics = {hm!r} must be a non-empty list; allowed: {', '.join(METRICS)}")
        for m in hm:
            if m not in METRICS:
                raise UserError(f"summary.metrics: {m!r} is unknown; allowed: {', '.join(METRICS)}")
        headline = tuple(hm)

    # distributions --------------------------------------------------------------------------
    dists = doc.get("distributions", [])
    if not isinstance(dists, list):
        raise UserError("distributions must be an array of tables ([[distributions]])")
    out, seen = [], set()
    for j, t in enumerate(dists):
        where = f"distributions[{j}]."
        if not isinstance(t, dict):
            raise UserError(f"distributions[{j}] must be a table")
        key = t.get("key")
        if not isinstance(key, str) or not key:
            raise UserError(f"{where}key is missing; allowed: a dotted scenario key such as "
                            "'plant.dm', 'initial_offset.x', 'disturbances[0].amplitude'")
        path = parse_key(key, where)
        canon = _canon(path)
        if canon in seen:
            raise UserError(f"{where}key = {key!r} is given twice")
        seen.add(canon)
        si = _target_unit(path, base_doc, where + f"key = {key!r}: ")
        try:
            d = make_distribution(t, where=where, si_unit=si)
        except UserError as exc:
            raise UserError(f"{exc} (the distribution of {key!r})") from None
        if canon in _DISCRETE_ONLY and d.kind != "choice":
            # a drawn duration is almost never a whole number of steps: every sample would fail
            raise UserError(f"{where}dist = {d.kind!r} is refused for {key!r}; allowed: 'choice' "
                            "of values that are whole multiples of step (a continuous draw is "
                            "almost never a whole number of steps)")
        # a typical value must make a valid scenario (catches keys that exist but cannot vary)
        typical = d.mean() if d.kind != "choice" else d.params["values"][0]
        if typical is None:
            typical = d.params["values"][0]
        trial = copy.deepcopy(base_doc)
        _set_path(trial, path, d.to_si(typical), where + f"key = {key!r}: ")
        try:
            scenario_from_dict(trial)
        except UserError as exc:
            raise UserError(f"{where}key = {key!r}: at its typical value {typical!r} {d.unit} the "
                            f"scenario is invalid: {exc}") from None
        out.append((canon, path, d))
    noise = base_doc.get("sensor", {})
    noisy = any(noise.get(k, 0) for k in ("noise_pos", "noise_phi", "noise_v", "noise_omega")) or \
        any(c.startswith("sensor.noise") for c, _, _ in out)
    per_sample_seed = noisy and "sensor.seed" not in seen
    if backend is None:
        backend = doc.get("backend")
    given = backend is not None
    backend = "python" if backend is None else backend
    if backend not in ("python", "native"):
        raise UserError(f"backend = {backend!r} is unknown; allowed: 'python', 'native'")
    return SweepConfig(base=base_doc, distributions=out, controllers=controllers, samples=n,
                       seed=seed, fmu=fmu, fmi_version=int(fmi_version),
                       fmu_names=dict(sc.fmu_names), headline=headline, source=source,
                       sensor_seed_per_sample=per_sample_seed, backend=backend,
                       backend_given=given)


_SEG = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$")


def parse_key(key, where=""):
    """'disturbances[0].amplitude' / 'disturbances.0.amplitude' -> ['disturbances', 0, 'amplitude']."""
    path = []
    for part in key.split("."):
        if part.isdigit():
            path.append(int(part))
            continue
        m = _SEG.match(part)
        if not m:
            raise UserError(f"{where}key = {key!r} is malformed; allowed: dotted names with "
                            "optional [index], e.g. 'plant.dm' or 'disturbances[0].amplitude'")
        path.append(m.group(1))
        path += [int(x) for x in re.findall(r"\[(\d+)\]", m.group(2))]
    return path


def _canon(path):
    s = ""
    for p in path:
        s += f"[{p}]" if isinstance(p, int) else (("." if s else "") + p)
    return s


_SENSOR_UNITS = {"noise_pos": "m", "noise_phi": "rad", "noise_v": "m/s", "noise_omega": "rad/s",
                 "encoder_cpr": "1", "delay_steps": "1", "seed": "1"}
_DIST_UNITS = {"t_start": "s", "t_end": "s", "frequency": "Hz", "kind": None, "channel": None}
_REFUSED = {"name", "description", "controllers", "fmu"}


def _target_unit(path, doc, where):
    """The SI unit of the scenario value at path (None: unknown, the unit is a label)."""
    head = path[0]
    if head in _REFUSED:
        raise UserError(f"{where}{head} cannot be a distribution; allowed: numeric scenario values "
                        "(plant.*, initial_offset.*, disturbances[i].*, sensor.*, actuator.*, "
                        "trajectory.params.*, gains.*, duration)")
    n = len(path)
    if head == "plant":
        if n != 2 or not isinstance(path[1], str) or path[1] not in PLANT_PARAMETERS:
            raise UserError(f"{where}plant.{path[1] if n > 1 else ''} is unknown; allowed: "
                            + ", ".join("plant." + k for k in PLANT_PARAMETERS))
        return PLANT_PARAMETERS[path[1]][3]
    if head == "gains":
        if n != 3 or path[1] not in CONTROLLERS or not isinstance(path[2], str):
            raise UserError(f"{where}needs gains.<CONTROLLER>.<parameter>; controllers: {', '.join(CONTROLLERS)}")
        return None
    # everything else must already exist in the base scenario
    node = doc
    for j, p in enumerate(path):
        ok = (isinstance(node, dict) and isinstance(p, str) and p in node) or \
             (isinstance(node, list) and isinstance(p, int) and 0 <= p < len(node))
        if not ok:
            if isinstance(node, dict):
                allowed = ", ".join(sorted(map(str, node)))
            elif isinstance(node, list):
                allowed = f"indices 0..{len(node) - 1}" if node else "none (the list is empty)"
            else:
                allowed = "none (not a table)"
            raise UserError(f"{where}{_canon(path[:j + 1])} does not exist in the base scenario; "
                            f"allowed: {allowed}")
        node = node[p]
    if isinstance(node, (dict, list)):
        raise UserError(f"{where}{_canon(path)} is a table, not a value")
    if head == "initial_offset":
        return "rad" if path[-1] == "phi" else "m"
    if head in ("duration", "step"):
        return "s"
    if head == "actuator":
        return "N.m"
    if head == "sensor":
        return _SENSOR_UNITS.get(path[-1])
    if head == "disturbances" and n == 3:
        if path[2] == "amplitude":
            ch = doc["disturbances"][path[1]].get("channel", "both")
            return {"F_d": "N", "T_d": "N.m"}.get(ch, ("N", "N.m"))
        return _DIST_UNITS.get(path[2])
    if head == "metrics":
        return "m" if path[-1] in ("x_e", "y_e") else ("rad" if path[-1] == "phi_e" else "s")
    return None


def _set_path(doc, path, value, where=""):
    node = doc
    for j, p in enumerate(path[:-1]):
        if isinstance(node, dict) and p not in node and path[0] in ("plant", "gains"):
            node[p] = {}
        node = node[p]
    last = path[-1]
    if isinstance(node, dict) or (isinstance(node, list) and isinstance(last, int)):
        node[last] = value
    else:
        raise UserError(f"{where}{_canon(path)} cannot be set")

# -- one sample --------------------------------------------------------------------------------
# one sample

def draw_sample(cfg, i):
    """{key: value in SI} of sample i (depends on cfg.seed and i only)."""
    rng = sample_rng(cfg.seed, i)
    return {k: d.to_si(d.draw(rng)) for k, _, d in cfg.distributions}


def sample_scenario(cfg, i, draws=None):
    """The validated Scenario of sample i (UserError if a drawn value is out of range)."""
    draws = draw_sample(cfg, i) if draws is None else draws
    doc = copy.deepcopy(cfg.base)
    for k, path, _ in cfg.distributions:
        _set_path(doc, path, draws[k])
    if cfg.sensor_seed_per_sample:
        ss = np.random.SeedSequence([cfg.seed, int(i), 1])
        doc.setdefault("sensor", {})["seed"] = int(ss.generate_state(2, np.uint64)[0] >> np.uint64(1))
    doc["name"] = f"sample{i}"
    return scenario_from_dict(doc)

