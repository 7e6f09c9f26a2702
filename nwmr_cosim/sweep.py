"""Monte Carlo robustness studies on dask: `nwmr-cosim sweep CONFIG.toml -o DIR`.

    cfg = load_config("examples/sweep.toml", samples=50)
    outcome = run_sweep(cfg, "out/sweep", workers=2)            # local cluster of 2 processes
    outcome = run_sweep(cfg, "out/sweep", scheduler="tcp://host:8786")   # existing cluster
    outcome = run_sweep(cfg, "out/sweep", scheduler="sequential")        # in this process

Config (every key, unit and range: docs/sweep.md): a base scenario (built-in name, scenario
file or inline `[scenario]` table), `[[distributions]]` of scenario values addressed by dotted
keys ("plant.dm", "initial_offset.x", "disturbances[0].amplitude", "sensor.noise_pos", ...),
the controllers to compare, `samples` and the master `seed`.

Determinism: sample i draws from ``default_rng(SeedSequence([seed, i]))`` (sampling.py), the
distributions in file order; the sensor-noise seed of sample i (when the scenario has sensor
noise and `sensor.seed` is not itself a distribution) is drawn from
``SeedSequence([seed, i, 1])``. So a sample's values and results depend on (config, i) only,
not on the number of workers or on the order in which samples finish.

Execution: each task is one sample (all controllers on the same drawn scenario). A worker
process keeps one `Master` in a module-level cache (`_PROCESS`): the FMU is loaded
once per worker and reset between runs (an fmpy FMU cannot be pickled; the main process never
ships one). Any error inside a sample (an invalid drawn value, an FMU error, a divergence, an
exception of a controller) is recorded as status "failed" with its reason and the sweep goes on.

Files in DIR: `results.csv` (one row per sample and controller, streamed as samples finish,
one complete line per write, flushed per row; sorted by sample at the end), `sweep_config.json`
(the normalised config, checked on --resume), `summary.json`, `summary.md` and PNG figures
(all written atomically).
"""

from __future__ import annotations

import copy
import csv
import hashlib
import io as _io
import json
import math
import os
import re
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import UserError
from .io import json_safe
from .sampling import make_distribution, sample_rng

__all__ = ["SweepConfig", "load_config", "config_from_dict", "draw_sample", "sample_scenario", "run_metrics",
           "run_sample", "run_sweep", "read_results", "summarize", "write_summary", "cli_sweep",
           "METRICS", "METRIC_UNITS", "results_header"]

# -- metrics recorded per run ------------------------------------------------------------------
_TRACK = (("rms", "rms"), ("max", "max"), ("settling_time", "settling_time"))
_EFFORT = ("rms", "peak", "total_variation")
METRICS = tuple([f"{c}_{k}" for c in ("x_e", "y_e", "phi_e") for k, _ in _TRACK] +
                [f"{w}_{k}" for w in ("tau_R", "tau_L") for k in _EFFORT])
METRIC_UNITS = {}
for _c, _u in (("x_e", "m"), ("y_e", "m"), ("phi_e", "rad")):
    METRIC_UNITS.update({f"{_c}_rms": _u, f"{_c}_max": _u, f"{_c}_settling_time": "s"})
for _w in ("tau_R", "tau_L"):
    METRIC_UNITS.update({f"{_w}_{k}": "N.m" for k in _EFFORT})
DEFAULT_HEADLINE = ("x_e_rms", "y_e_rms", "phi_e_rms", "y_e_max")

_TOP_KEYS = {"base", "scenario", "samples", "seed", "controllers", "distributions", "fmu",
             "fmi_version", "summary"}


# =============================================================================================
# config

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

    @property
    def keys(self):
        return [k for k, _, _ in self.distributions]

    def normalised(self):
        """Everything that determines the results, except the number of samples."""
        return {"base": self.base, "controllers": list(self.controllers), "seed": self.seed,
                "distributions": [{"key": k, **d.describe()} for k, _, d in self.distributions],
                "fmu": self.fmu or "bundled", "fmi_version": self.fmi_version,
                "fmu_names": dict(self.fmu_names),
                "sensor_seed_per_sample": self.sensor_seed_per_sample}

    def token(self):
        text = json.dumps(_jsonable(self.normalised()), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
    return obj


def load_config(path, samples=None):
    """Read and validate a sweep TOML file; `samples` overrides its N."""
    from .io import read_toml
    p = Path(path)
    doc = read_toml(p, "sweep config")
    try:
        return config_from_dict(doc, base_dir=p.parent, source=str(p), samples=samples)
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


def config_from_dict(doc, base_dir=".", source="<config>", samples=None):
    """Validate the TOML document of a sweep config; returns a SweepConfig."""
    from .scenarios import BUILTINS, builtin, load_scenario, scenario_from_dict, scenario_to_dict
    if not isinstance(doc, dict):
        raise UserError("the sweep config must be a table")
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
        n = _int("--samples", samples, 1, 10**8)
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
    return SweepConfig(base=base_doc, distributions=out, controllers=controllers, samples=n,
                       seed=seed, fmu=fmu, fmi_version=int(fmi_version),
                       fmu_names=dict(sc.fmu_names), headline=headline, source=source,
                       sensor_seed_per_sample=per_sample_seed)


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
    from .scenarios import PLANT_PARAMETERS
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
        from .controllers import CONTROLLERS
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


# =============================================================================================
# one sample

def draw_sample(cfg, i):
    """{key: value in SI} of sample i (depends on cfg.seed and i only)."""
    rng = sample_rng(cfg.seed, i)
    return {k: d.to_si(d.draw(rng)) for k, _, d in cfg.distributions}


def sample_scenario(cfg, i, draws=None):
    """The validated Scenario of sample i (UserError if a drawn value is out of range)."""
    from .scenarios import scenario_from_dict
    draws = draw_sample(cfg, i) if draws is None else draws
    doc = copy.deepcopy(cfg.base)
    for k, path, _ in cfg.distributions:
        _set_path(doc, path, draws[k])
    if cfg.sensor_seed_per_sample:
        ss = np.random.SeedSequence([cfg.seed, int(i), 1])
        doc.setdefault("sensor", {})["seed"] = int(ss.generate_state(2, np.uint64)[0] >> np.uint64(1))
    doc["name"] = f"sample{i}"
    return scenario_from_dict(doc)


def run_metrics(sc, ctrl_name, res):
    """Flat {metric: value or None} of one run (the paper's metrics via report.build_metrics)."""
    from .report import build_metrics
    metrics, extra = build_metrics([sc], {sc.name: {ctrl_name: res}})
    block = metrics["experiments"][sc.name]["controllers"][ctrl_name]
    out = {}
    for c in ("x_e", "y_e", "phi_e"):
        for k, src in _TRACK:
            out[f"{c}_{k}"] = block[c][src]
    eff = extra["experiments"][sc.name]["controllers"][ctrl_name].get("effort") or {}
    for w in ("tau_R", "tau_L"):
        for k in _EFFORT:
            out[f"{w}_{k}"] = (eff.get(w) or {}).get(k)
    return out


# per-process state of a worker: one Master per FMU, shared by the threads of the process
# under a lock (fmpy's FMI 2 logger proxy is process-global: a second instance in the same
# process would take over the first one's log). Counted so tests can check it.
_PROCESS = {"masters": {}, "loads": 0, "runs": 0}
_LOCK = threading.RLock()


def _master(cfg):
    """The process's Master for cfg's FMU (created on first use). Call with _LOCK held."""
    from .master import Master
    key = (cfg.fmu, cfg.fmi_version, tuple(sorted(cfg.fmu_names.items())))
    m = _PROCESS["masters"].get(key)
    if m is None:
        for old in _PROCESS["masters"].values():     # another FMU: only one instance at a time
            old.close()
        _PROCESS["masters"].clear()
        m = Master(cfg.fmu, fmi_version=cfg.fmi_version, names=cfg.fmu_names or None)
        _PROCESS["masters"][key] = m
        _PROCESS["loads"] += 1
    return m


def _one_line(text, limit=2000):
    s = " ".join(str(text).split())
    return s if len(s) <= limit else s[:limit - 3] + "..."


def run_sample(cfg, i, skip=()):
    """Run every controller of cfg on sample i in this process (with the cached Master).

    Returns {"sample", "values", "rows": [{controller, status, fail_time, reason, wall_time,
    metrics...}], "pid", "loads"}. Never raises for a problem of the sample itself.
    """
    from .paper import run_one
    draws = draw_sample(cfg, i)
    rows = []
    todo = [c for c in cfg.controllers if c not in skip]
    try:
        sc = sample_scenario(cfg, i, draws)
    except UserError as exc:
        sc, why = None, f"invalid sample: {exc}"
    except Exception as exc:  # noqa: BLE001 - recorded, never aborts the sweep
        sc, why = None, f"invalid sample: {type(exc).__name__}: {exc}"
    for c in todo:
        row = {"controller": c, "status": "failed", "fail_time": None, "reason": "", "wall_time": None}
        row.update({m: None for m in METRICS})
        if sc is None:
            row["reason"] = _one_line(why)
            rows.append(row)
            continue
        t0 = time.perf_counter()
        try:
            with _LOCK:
                res = run_one(_master(cfg), sc, c)
                _PROCESS["runs"] += 1
            if res.ok:
                row.update(run_metrics(sc, c, res))
                row["status"] = "ok"
            else:
                row["fail_time"] = res.fail_time
                row["reason"] = _one_line(res.fail_reason or "failed")
        except UserError as exc:
            row["reason"] = _one_line(f"invalid run: {exc}")
        except Exception as exc:  # noqa: BLE001 - any error of one run is a result, not a crash
            row["reason"] = _one_line(f"{type(exc).__name__}: {exc}")
        row["wall_time"] = time.perf_counter() - t0
        rows.append(row)
    return {"sample": int(i), "values": draws, "rows": rows, "pid": os.getpid(),
            "loads": _PROCESS["loads"]}


def _dask_task(cfg, i, skip):
    return run_sample(cfg, i, skip)


# =============================================================================================
# results.csv

_FIXED_HEAD = ("sample", "controller", "status")
_TAIL = ("fail_time", "wall_time", "reason")


def results_header(cfg):
    return list(_FIXED_HEAD) + cfg.keys + list(METRICS) + list(_TAIL)


def _fmt(v):
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, np.floating):
        return repr(float(v))
    return str(v)


def _csv_line(values):
    buf = _io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([_fmt(v) for v in values])
    return buf.getvalue()


def _row_values(cfg, sample, values, row):
    return ([sample, row["controller"], row["status"]] + [values.get(k) for k in cfg.keys]
            + [row.get(m) for m in METRICS] + [row.get("fail_time"), row.get("wall_time"),
                                               row.get("reason", "")])


def _parse(v):
    if v == "":
        return None
    try:
        return int(v) if re.fullmatch(r"-?\d+", v) else float(v)
    except ValueError:
        return {"true": True, "false": False}.get(v, v)


def read_results(path, header=None, repair=False):
    """Rows of results.csv as dicts (complete lines only). With repair=True a truncated last
    line (an interrupted write) is cut off the file. Returns (rows, n_ignored_lines)."""
    p = Path(path)
    data = p.read_bytes()
    ignored = 0
    if data and not data.endswith(b"\n"):
        cut = data.rfind(b"\n") + 1
        data = data[:cut]
        ignored = 1
        if repair:
            with open(p, "r+b") as fh:
                fh.truncate(cut)
    lines = data.decode("utf-8", "replace").splitlines()
    if not lines:
        return [], ignored
    head = next(csv.reader([lines[0]]))
    if header is not None and head != list(header):
        raise UserError(f"'{p}' has other columns than this sweep config writes; use another "
                        "output directory or the config that made it")
    rows = []
    for ln, rec in enumerate(csv.reader(lines[1:]), 2):
        if len(rec) != len(head):
            raise UserError(f"'{p}' line {ln} has {len(rec)} fields, expected {len(head)}; "
                            "the file is damaged")
        r = {k: (_parse(v) if k not in ("controller", "status", "reason") else v)
             for k, v in zip(head, rec)}
        rows.append(r)
    return rows, ignored


class _Writer:
    """Appends complete CSV lines to results.csv, one write + flush per row."""

    def __init__(self, path, header, fresh):
        self.path = Path(path)
        self.fh = open(self.path, "w" if fresh else "a", encoding="utf-8", newline="")
        if fresh:
            self.fh.write(_csv_line(header))
            self.fh.flush()

    def write(self, values):
        self.fh.write(_csv_line(values))
        self.fh.flush()

    def sync(self):
        try:
            os.fsync(self.fh.fileno())
        except OSError:
            pass

    def close(self):
        if self.fh is not None:
            self.sync()
            self.fh.close()
            self.fh = None


# =============================================================================================
# progress

class Progress:
    """A text progress bar on stderr: samples done, failed runs, throughput, ETA."""

    def __init__(self, total, done=0, stream=None, enabled=True, label="sweep"):
        self.total, self.done, self.start_done = total, done, done
        self.runs = self.failed = 0
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.label = label
        self.t0 = time.perf_counter()
        self._last = 0.0
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def update(self, runs, failed):
        self.done += 1
        self.runs += runs
        self.failed += failed
        now = time.perf_counter()
        if not self.enabled:
            return
        step = 0.1 if self.tty else 5.0
        if now - self._last >= step or self.done == self.total:
            self._last = now
            self._show(now)
            self._shown = self.done

    def line(self, now=None):
        now = time.perf_counter() if now is None else now
        dt = max(now - self.t0, 1e-9)
        new = self.done - self.start_done
        rate = new / dt
        eta = (self.total - self.done) / rate if rate > 0 else float("nan")
        w = 24
        fill = int(w * self.done / self.total) if self.total else w
        bar = "#" * fill + "-" * (w - fill)
        eta_s = f"{eta:5.0f} s" if math.isfinite(eta) else "    ? s"
        return (f"{self.label} [{bar}] {self.done}/{self.total} samples | {self.runs} runs, "
                f"{self.failed} failed | {self.runs / dt:.1f} runs/s | ETA {eta_s}")

    def _show(self, now):
        if self.tty:
            self.stream.write("\r" + self.line(now))
        else:
            self.stream.write(self.line(now) + "\n")
        self.stream.flush()

    def close(self):
        if self.enabled:
            if getattr(self, "_shown", None) != self.done:
                self._show(time.perf_counter())
            if self.tty:
                self.stream.write("\n")
            self.stream.flush()

    @property
    def elapsed(self):
        return time.perf_counter() - self.t0


# =============================================================================================
# drivers

class _Sequential:
    """Runs the samples in this process, in index order."""
    nworkers = 0
    description = "sequential (this process)"

    def __init__(self, cfg):
        self.cfg = cfg

    def results(self, todo):
        for i, skip in todo:
            yield run_sample(self.cfg, i, skip)

    def close(self):
        pass


class _Dask:
    """A dask.distributed client: a LocalCluster of processes, or an existing scheduler."""

    def __init__(self, cfg, workers=None, scheduler=None):
        import logging
        from dask.distributed import Client, LocalCluster
        self.cfg = cfg
        self.cluster = None
        if scheduler:
            try:
                self.client = Client(scheduler, timeout="15s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise UserError(f"--scheduler {scheduler}: cannot connect ({exc}); start one with "
                                "`dask scheduler` and workers with `dask worker ADDRESS`") from None
            self.description = f"dask scheduler {scheduler}"
        else:
            k = int(workers) if workers else (os.cpu_count() or 1)
            self.cluster = LocalCluster(n_workers=k, threads_per_worker=1, processes=True,
                                        dashboard_address=None, silence_logs=logging.ERROR)
            self.client = Client(self.cluster)
            self.description = f"dask LocalCluster, {k} worker processes"
        self.nworkers = sum(self.client.nthreads().values()) or 1

    def results(self, todo):
        from dask.distributed import as_completed
        client, cfg = self.client, self.cfg
        [cfg_future] = client.scatter([cfg], broadcast=True, hash=False)
        token = cfg.token()
        it = iter(todo)
        window = max(4 * self.nworkers, 8)
        pending = {}
        ac = as_completed()

        def submit():
            try:
                i, skip = next(it)
            except StopIteration:
                return False
            f = client.submit(_dask_task, cfg_future, i, skip, key=f"nwmr-sample-{token}-{i}",
                              pure=False, retries=1)
            pending[f.key] = i
            ac.add(f)
            return True

        for _ in range(window):
            if not submit():
                break
        for fut in ac:
            i = pending.pop(fut.key)
            try:
                yield fut.result()
            except Exception as exc:  # noqa: BLE001 - a lost worker: not a result, retried on --resume
                yield {"sample": i, "lost": _one_line(f"{type(exc).__name__}: {exc}")}
            fut.release()
            submit()

    def close(self):
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()


@dataclass
class SweepOutcome:
    outdir: Path
    files: list
    summary: dict
    runs_this_call: int
    failed_this_call: int
    lost_samples: list
    elapsed_s: float
    workers: dict              # pid -> {"samples", "fmu_loads"}


def run_sweep(cfg, outdir, workers=None, scheduler=None, resume=False, progress=True,
              stop_after=None, summary=True, figures=True):
    """Run (or resume) a sweep into outdir.

    workers: local worker processes for a dask LocalCluster (None: one per core; 0: run in
    this process); scheduler: address of an existing dask scheduler, or "sequential".
    stop_after: stop after that many samples of this call (simulates an interruption; tests).
    summary / figures: write summary.json + summary.md / the PNG figures at the end.
    """
    from .io import ensure_output_dir
    out = ensure_output_dir(outdir)
    with _dir_lock(out):
        return _run_sweep(cfg, out, workers, scheduler, resume, progress, stop_after, summary,
                          figures)


class _dir_lock:
    """An exclusive lock on DIR/.sweep.lock: two sweeps never append to one results.csv."""

    def __init__(self, out):
        self.path = Path(out) / ".sweep.lock"
        self.fh = None

    def __enter__(self):
        import fcntl
        self.fh = open(self.path, "a+")
        try:
            fcntl.flock(self.fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self.fh.close()
            raise UserError(f"another sweep is writing into '{self.path.parent}'; wait for it to "
                            "end or choose another output directory") from None
        return self

    def __exit__(self, *exc):
        self.fh.close()          # releases the lock


def _run_sweep(cfg, out, workers, scheduler, resume, progress, stop_after, summary, figures):
    from .io import atomic_write_json
    csv_path = out / "results.csv"
    cfg_path = out / "sweep_config.json"
    header = results_header(cfg)
    norm = _jsonable(cfg.normalised())
    done = {}
    if csv_path.exists() and not resume:
        raise UserError(f"'{csv_path}' already exists; pass --resume to continue that sweep, "
                        "or choose another output directory")
    if resume and csv_path.exists():
        if cfg_path.exists():
            try:
                old = json.loads(cfg_path.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                old = None
            if old is not None and old.get("config") != norm:
                changed = sorted(k for k in set(norm) | set(old.get("config", {}))
                                 if norm.get(k) != old.get("config", {}).get(k))
                raise UserError(f"--resume: '{out}' was made by a different sweep config "
                                f"(differs in: {', '.join(changed)}); use the same config or "
                                "another output directory")
        rows, ignored = read_results(csv_path, header, repair=True)
        if ignored and progress:
            print(f"sweep: ignored a truncated last line of {csv_path}", file=sys.stderr)
        for r in rows:
            done.setdefault(int(r["sample"]), set()).add(r["controller"])
        fresh = not rows and csv_path.stat().st_size == 0
    else:
        fresh = True
    atomic_write_json(cfg_path, {"schema": 1, "config": norm, "token": cfg.token()})

    todo = []
    for i in range(cfg.samples):
        have = done.get(i, set())
        if not set(cfg.controllers) <= have:
            todo.append((i, tuple(sorted(have))))
    n_done_before = cfg.samples - len(todo)
    if stop_after is not None:
        todo = todo[:int(stop_after)]

    driver = None
    writer = None
    bar = Progress(cfg.samples, n_done_before, enabled=progress)
    lost, workers_seen, runs, failed = [], {}, 0, 0
    t0 = time.perf_counter()
    try:
        if todo:
            _check_fmu(cfg)
            if scheduler == "sequential" or (scheduler is None and workers == 0):
                driver = _Sequential(cfg)
            else:
                driver = _Dask(cfg, workers=min(workers or (os.cpu_count() or 1), len(todo))
                               if scheduler is None else None, scheduler=scheduler)
            bar.t0 = t0 = time.perf_counter()      # throughput without the cluster start-up
            if progress:
                print(f"sweep: {len(todo)} of {cfg.samples} samples to run x "
                      f"{len(cfg.controllers)} controllers on {driver.description}", file=sys.stderr)
        writer = _Writer(csv_path, header, fresh)
        if driver is not None:
            for res in driver.results(todo):
                if "lost" in res:
                    lost.append((res["sample"], res["lost"]))
                    bar.update(0, 0)
                    continue
                nf = 0
                for row in res["rows"]:
                    writer.write(_row_values(cfg, res["sample"], res["values"], row))
                    nf += row["status"] != "ok"
                writer.sync()
                runs += len(res["rows"])
                failed += nf
                w = workers_seen.setdefault(res["pid"], {"samples": 0, "fmu_loads": 0})
                w["samples"] += 1
                w["fmu_loads"] = max(w["fmu_loads"], res["loads"])
                bar.update(len(res["rows"]), nf)
    finally:
        if writer is not None:
            writer.close()
        if driver is not None:
            driver.close()
        if todo:
            bar.close()
    elapsed = time.perf_counter() - t0
    files = [csv_path, cfg_path]
    summ = {}
    if summary:
        rows, _ = read_results(csv_path, header)
        complete = _sort_rows(cfg, rows)
        if stop_after is None:
            _rewrite_sorted(csv_path, header, cfg, complete)
        run_info = {"elapsed_s": round(elapsed, 3), "runs": runs, "failed_runs": failed,
                    "runs_per_s": round(runs / elapsed, 3) if elapsed > 0 and runs else None,
                    "executor": driver.description if driver else "none (all samples done)",
                    "workers": {str(k): v for k, v in workers_seen.items()},
                    "lost_samples": [{"sample": i, "error": e} for i, e in lost]}
        summ = summarize(cfg, complete, run_info)
        files += write_summary(out, cfg, summ, complete, figures=figures)
    return SweepOutcome(out, files, summ, runs, failed, lost, elapsed, workers_seen)


def _check_fmu(cfg):
    """Open the FMU once here so a bad FMU is a UserError before any worker starts (this also
    builds the bundled FMU into its cache, so local workers never race to build it)."""
    with _LOCK:
        _master(cfg)          # kept: the sequential path and the next sweep reuse it


def _sort_rows(cfg, rows):
    """One row per (sample, controller) (the first written wins), sorted by sample and the
    config's controller order."""
    order = {c: k for k, c in enumerate(cfg.controllers)}
    seen, out = set(), []
    for r in rows:
        key = (int(r["sample"]), r["controller"])
        if key in seen or r["controller"] not in order or key[0] >= cfg.samples:
            continue
        seen.add(key)
        out.append(r)
    out.sort(key=lambda r: (int(r["sample"]), order[r["controller"]]))
    return out


def _rewrite_sorted(path, header, cfg, rows):
    from .io import atomic_write_text
    text = _csv_line(header) + "".join(_csv_line([r.get(k) for k in header]) for r in rows)
    atomic_write_text(path, text)


# =============================================================================================
# summary

def _quantile(sorted_vals, q):
    """Linear-interpolated quantile of sorted values that may contain +inf."""
    n = len(sorted_vals)
    pos = q * (n - 1)
    lo, hi = int(math.floor(pos)), int(math.ceil(pos))
    a, b = sorted_vals[lo], sorted_vals[hi]
    f = pos - lo
    if f == 0.0 or a == b:
        return a
    if math.isinf(b):
        return math.inf
    return a + f * (b - a)


def _ranks(x):
    """Average ranks (ties share their mean rank)."""
    x = np.asarray(x, dtype=float)
    order = np.argsort(x, kind="mergesort")
    ranks = np.empty(len(x))
    xs = x[order]
    i = 0
    while i < len(x):
        j = i
        while j + 1 < len(x) and xs[j + 1] == xs[i]:
            j += 1
        ranks[order[i:j + 1]] = 0.5 * (i + j)
        i = j + 1
    return ranks


def _corr(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    if len(a) < 3 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return None
    a, b = a - a.mean(), b - b.mean()
    return float(np.dot(a, b) / math.sqrt(np.dot(a, a) * np.dot(b, b)))


def spearman(a, b):
    return _corr(_ranks(a), _ranks(b))


def _metric_value(r, m):
    v = r.get(m)
    if v is None and m.endswith("settling_time") and r["status"] == "ok":
        return math.inf          # not settled within the window: worse than any settling time
    return v if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def summarize(cfg, rows, run_info=None):
    """The summary.json document from the (sorted, de-duplicated) result rows."""
    from .metrics import settling_block
    from .scenarios import scenario_from_dict
    sc = scenario_from_dict(cfg.base)
    numeric = [k for k in cfg.keys
               if any(isinstance(r.get(k), (int, float)) and not isinstance(r.get(k), bool) for r in rows)]
    per = {}
    explained = {m: {} for m in METRICS}
    for c in cfg.controllers:
        rc = [r for r in rows if r["controller"] == c]
        ok = [r for r in rc if r["status"] == "ok"]
        reasons = {}
        for r in rc:
            if r["status"] != "ok":
                key = re.sub(r"[-+]?\d+(\.\d+)?(e[-+]?\d+)?", "#", r["reason"] or "failed")[:160]
                reasons[key] = reasons.get(key, 0) + 1
        block = {"runs": len(rc), "ok": len(ok), "failed": len(rc) - len(ok),
                 "failure_rate": (len(rc) - len(ok)) / len(rc) if rc else None,
                 "failure_reasons": dict(sorted(reasons.items(), key=lambda kv: -kv[1])[:10]),
                 "metrics": {}}
        for m in METRICS:
            vals = sorted(v for v in (_metric_value(r, m) for r in ok) if v is not None)
            st = {"n": len(vals), "median": None, "p95": None, "worst": None}
            if m.endswith("settling_time"):
                st["not_settled"] = sum(1 for v in vals if math.isinf(v))
            if vals:
                st["median"], st["p95"], st["worst"] = (_quantile(vals, 0.5), _quantile(vals, 0.95),
                                                        vals[-1])
            block["metrics"][m] = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                                   for k, v in st.items()}
            # the parameter that explains this metric best (|Spearman| over the ok runs)
            best = None
            corr = {}
            for k in numeric:
                pairs = [(r[k], _metric_value(r, m)) for r in ok
                         if isinstance(r.get(k), (int, float)) and _metric_value(r, m) is not None]
                if len(pairs) < 3:
                    continue
                xs, ys = zip(*pairs)
                rho = spearman(xs, ys)
                if rho is None:
                    continue
                fin = [(x, y) for x, y in pairs if math.isfinite(y)]
                pr = _corr(*zip(*fin)) if len(fin) >= 3 else None
                corr[k] = {"spearman": rho, "pearson": pr}
                if best is None or abs(rho) > abs(corr[best]["spearman"]):
                    best = k
            if best is not None:
                explained[m][c] = {"parameter": best, **corr[best], "all": corr}
        per[c] = block
    units = {k: d.si_unit for k, _, d in cfg.distributions}
    return {"schema": 1, "config": cfg.source, "samples": cfg.samples, "seed": cfg.seed,
            "controllers": list(cfg.controllers),
            "parameters": {k: {**d.describe()} for k, _, d in cfg.distributions},
            "parameter_units_in_results": units,
            "metric_units": dict(METRIC_UNITS),
            "statistics": "over the runs with status ok: median and p95 (linear interpolation), "
                          "worst = largest value; a settling time that is not reached counts as "
                          "+infinity (null in JSON, counted in not_settled)",
            "settling": settling_block(sc.bands(), {"base": sc.settling_reference()}),
            "window": list(sc.metrics_window() or (0.0, sc.duration)),
            "rows": len(rows),
            "per_controller": per, "explained_by": explained,
            "run": run_info or {}}


def _cell(v, m):
    if v is None:
        return "-"
    u = METRIC_UNITS[m]
    if u == "m":
        return f"{100 * v:.3f}"
    return f"{v:.4g}"


def write_summary(out, cfg, summ, rows, figures=True):
    """summary.json, summary.md and the figures (atomic writes); returns their paths."""
    from .io import atomic_write_json, atomic_write_text
    files = []
    figs = []
    try:
        figs = _figures(out, cfg, summ, rows) if figures else []
    except Exception as exc:  # noqa: BLE001 - a plotting problem must not lose the summary
        print(f"sweep: figures not written: {type(exc).__name__}: {exc}", file=sys.stderr)
    summ["figures"] = [p.name for p in figs]
    files.append(atomic_write_json(out / "summary.json", json_safe(summ)))
    lines = [f"# Sweep summary", "",
             f"Config `{cfg.source}`, {cfg.samples} samples, master seed {cfg.seed}, "
             f"controllers {', '.join(cfg.controllers)}; {summ['rows']} runs recorded in `results.csv`.", ""]
    if cfg.distributions:
        lines += ["| parameter | distribution | unit |", "|---|---|---|"]
        for k, _, d in cfg.distributions:
            ps = ", ".join(f"{a} = {b}" for a, b in d.params.items())
            lines.append(f"| `{k}` | {d.kind}({ps}) | {d.unit}"
                         + (f" (results in {d.si_unit})" if d.si_unit and d.si_unit != d.unit else "") + " |")
        lines.append("")
    lines += ["## Failures", "", "| controller | runs | failed | failure rate | most frequent reason |",
              "|---|---|---|---|---|"]
    for c in cfg.controllers:
        b = summ["per_controller"][c]
        rate = "-" if b["failure_rate"] is None else f"{100 * b['failure_rate']:.1f} %"
        top = next(iter(b["failure_reasons"]), "")
        lines.append(f"| {c} | {b['runs']} | {b['failed']} | {rate} | {top.replace('|', '/')} |")
    lines += ["", "## Metrics (runs with status ok)", "",
              "x_e, y_e in cm; phi_e in rad; settling times in s; torques in N.m. "
              "p95 = 95th percentile, worst = largest value; `inf` = not settled "
              "(the settling definition is below).", "",
              "| metric | controller | median | p95 | worst | n | best explained by (Spearman) |",
              "|---|---|---|---|---|---|---|"]
    for m in METRICS:
        unit = "cm" if METRIC_UNITS[m] == "m" else METRIC_UNITS[m]
        for c in cfg.controllers:
            st = summ["per_controller"][c]["metrics"][m]
            cells = []
            for k in ("median", "p95", "worst"):
                v = st[k]
                if v is None and st.get("not_settled") and st["n"]:
                    cells.append("inf")
                else:
                    cells.append(_cell(v, m))
            ex = summ["explained_by"][m].get(c)
            exs = f"`{ex['parameter']}` ({ex['spearman']:+.2f})" if ex else "-"
            lines.append(f"| {m} [{unit}] | {c} | {' | '.join(cells)} | {st['n']} | {exs} |")
    lines += ["", "## Settling time", "", summ["settling"]["definition"], "",
              "Bands: " + ", ".join(f"{k} {v:g} {summ['settling']['band_units'][k]}"
                                    for k, v in summ["settling"]["band"].items()), ""]
    if figs:
        lines += ["## Figures", ""] + [f"![{p.stem}]({p.name})" for p in figs] + [""]
    run = summ.get("run") or {}
    if run.get("runs"):
        lines += [f"This call: {run['runs']} runs ({run['failed_runs']} failed) in "
                  f"{run['elapsed_s']:.1f} s on {run['executor']} ({run['runs_per_s']} runs/s).", ""]
    files.append(atomic_write_text(out / "summary.md", "\n".join(lines)))
    return files + figs


def _figures(out, cfg, summ, rows):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from .io import atomic_savefig
    figs = []
    ctrls = cfg.controllers
    # 1. distributions of every metric per controller ------------------------------------------
    ncol = 3
    nrow = int(math.ceil(len(METRICS) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 2.8 * nrow), squeeze=False)
    for ax, m in zip(axes.flat, METRICS):
        data = []
        for c in ctrls:
            v = [_metric_value(r, m) for r in rows if r["controller"] == c and r["status"] == "ok"]
            v = [x for x in v if x is not None and math.isfinite(x)]
            if METRIC_UNITS[m] == "m":
                v = [100 * x for x in v]
            data.append(v if v else [np.nan])
        ax.boxplot(data, showfliers=True)
        ax.set_xticks(range(1, len(ctrls) + 1), ctrls, fontsize=7)
        unit = "cm" if METRIC_UNITS[m] == "m" else METRIC_UNITS[m]
        ax.set_title(f"{m} [{unit}]", fontsize=9)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(METRICS):]:
        ax.axis("off")
    fig.suptitle(f"Metric distributions over {cfg.samples} samples (runs with status ok)")
    fig.subplots_adjust(left=0.05, right=0.98, bottom=0.04, top=0.94, wspace=0.25, hspace=0.45)
    figs.append(atomic_savefig(fig, out / "metric_distributions.png", dpi=80))
    plt.close(fig)
    # 2. headline metrics against the parameter that explains them best ------------------------
    if cfg.distributions:
        fig, axes = plt.subplots(1, len(cfg.headline), figsize=(4.5 * len(cfg.headline), 3.8),
                                 squeeze=False)
        for ax, m in zip(axes.flat, cfg.headline):
            ex = summ["explained_by"][m]
            score = {}
            for c, e in ex.items():
                for k, v in e["all"].items():
                    score.setdefault(k, []).append(abs(v["spearman"]))
            if not score:
                ax.set_title(f"{m}: no numeric parameter varies")
                continue
            best = max(score, key=lambda k: np.mean(score[k]))
            unit = "cm" if METRIC_UNITS[m] == "m" else METRIC_UNITS[m]
            f = 100.0 if METRIC_UNITS[m] == "m" else 1.0
            for c in ctrls:
                pts = [(r[best], _metric_value(r, m)) for r in rows
                       if r["controller"] == c and r["status"] == "ok"
                       and isinstance(r.get(best), (int, float)) and _metric_value(r, m) is not None
                       and math.isfinite(_metric_value(r, m))]
                if pts:
                    xs, ys = zip(*pts)
                    rho = ex.get(c, {}).get("all", {}).get(best, {}).get("spearman")
                    lab = c + (f" (rho {rho:+.2f})" if rho is not None else "")
                    ax.scatter(xs, [f * y for y in ys], s=10, alpha=0.7, label=lab)
            su = summ["parameter_units_in_results"].get(best) or ""
            ax.set_xlabel(f"{best} [{su}]" if su else best)
            ax.set_ylabel(f"{m} [{unit}]")
            ax.set_title(f"{m} vs {best}", fontsize=9)
            ax.legend(fontsize=7)
        fig.subplots_adjust(left=0.06, right=0.98, bottom=0.14, top=0.92, wspace=0.3)
        figs.append(atomic_savefig(fig, out / "metric_vs_parameter.png", dpi=90))
        plt.close(fig)
    return figs


# =============================================================================================
# CLI

def cli_sweep(args):
    """`nwmr-cosim sweep CONFIG.toml -o DIR [--samples N] [--workers K] [--scheduler ADDR] [--resume]`."""
    samples = getattr(args, "samples", None)
    if samples is not None and samples < 1:
        raise UserError(f"--samples = {samples!r} is out of range; allowed: >= 1")
    cfg = load_config(args.config, samples=samples)
    workers = getattr(args, "workers", None)
    scheduler = getattr(args, "scheduler", None)
    if workers is not None and workers < 0:
        raise UserError(f"--workers = {workers!r} is out of range; allowed: >= 0 (0: in this process)")
    if scheduler and workers:
        print("sweep: --workers is ignored with --scheduler (the cluster's workers are used)",
              file=sys.stderr)
    outcome = run_sweep(cfg, args.output, workers=workers, scheduler=scheduler,
                        resume=bool(getattr(args, "resume", False)))
    s = outcome.summary
    print(f"{'controller':<10s} {'runs':>5s} {'failed':>6s} {'y_e_rms median/p95/worst [cm]':>32s}")
    for c in cfg.controllers:
        b = s["per_controller"][c]
        st = b["metrics"]["y_e_rms"]
        cells = "/".join("-" if st[k] is None else f"{100 * st[k]:.3f}" for k in ("median", "p95", "worst"))
        print(f"{c:<10s} {b['runs']:>5d} {b['failed']:>6d} {cells:>32s}")
    print(f"{outcome.runs_this_call} runs in {outcome.elapsed_s:.1f} s; "
          f"{len(outcome.files)} files in {outcome.outdir}")
    if outcome.lost_samples:
        print(f"sweep: {len(outcome.lost_samples)} samples lost to worker errors (first: "
              f"{outcome.lost_samples[0][1]}); run again with --resume to retry them", file=sys.stderr)
        return 1
    return 0
