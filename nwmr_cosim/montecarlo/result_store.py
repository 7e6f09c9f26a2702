"""The sweep's result store: DIR/results.csv (one row per sample and controller), its
identity DIR/sweep_config.json, and the lock that keeps two writers out of one directory.

Rules kept here (docs/sweep.md, "Output files"):
- the identity (the normalised config and its hash) is written atomically before the first
  row, and never overwritten; a directory whose identity is missing, unreadable or different
  is never appended to;
- rows are appended as complete lines, one write + flush per row; a truncated last line (an
  interrupted write) is cut off on resume; a recorded row is never dropped;
- the final rewrite (sorted by sample and controller) is atomic.
"""

from __future__ import annotations

import csv
import io as _io
import json
import math
import os
import re
from pathlib import Path

import numpy as np

from ..core.errors import arg, given
from ..core.errors import EnvironmentFailure, UserError
from ..core.io import atomic_write_json, atomic_write_text, read_regular_file
from ..core.outputs import output_lock  # noqa: F401 - re-exported: the sweep takes its lock here
from ..fmi.plant import fmu_digest
from ..laws.metrics import METRICS
from .config import jsonable

__all__ = ["recorded_backend", "results_header", "row_values", "read_results", "ResultWriter", "output_lock",
           "open_store", "sort_rows", "rewrite_sorted", "CONFIG_FILE", "RESULTS_FILE"]

RESULTS_FILE = "results.csv"
CONFIG_FILE = "sweep_config.json"
_FIXED_HEAD = ("sample", "controller", "status")
_TAIL = ("fail_time", "wall_time", "reason", "provenance")   # provenance: the code + plant digest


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


def csv_line(values):
    """One row as the store writes it: one physical line, cells quoted where they hold a comma
    or a quote (QUOTE_MINIMAL). A cell holding \\n or \\r is never written (ValueError): one
    row is one line, so a truncated row is always the last line alone (every text cell is one
    line already: a reason is made one line, a choice's string is refused at load)."""
    cells = [_fmt(v) for v in values]
    for c in cells:
        if "\n" in c or "\r" in c:
            raise ValueError(f"results.csv: a cell holds a line break ({c[:80]!r})")
    buf = _io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(cells)
    return buf.getvalue()


def row_values(cfg, sample, values, row, provenance=None):
    """The cells of one row in header order; provenance: ``provenance.digest`` of the code and
    plant that computed it."""
    return ([sample, row["controller"], row["status"]] + [values.get(k) for k in cfg.keys]
            + [row.get(m) for m in METRICS] + [row.get("fail_time"), row.get("wall_time"),
                                               row.get("reason", ""), provenance])


def _parse(v):
    """The value of a cell of a column of unknown type, read back exactly: an integer or a
    float only when the writer writes that number as this very text (so " 1_0.5 ", which
    float() reads as 10.5, stays the string it is)."""
    if v == "":
        return None
    if v in ("true", "false"):
        return v == "true"
    x = _number(v)
    return v if x is None else x


def _number(v):
    """The int or float whose cell text (``_fmt``) is exactly v, else None."""
    if _INT.fullmatch(v):
        return int(v)
    try:
        x = float(v)
    except ValueError:
        return None
    return x if _fmt(x) == v else None


_STATUSES = ("ok", "failed")
_SAMPLE = re.compile(r"0|[1-9]\d*")
_INT = re.compile(r"0|-?[1-9]\d*")
_TEXT_COLUMNS = ("controller", "status", "reason", "provenance")


def _finite_or_empty(v, allowed):
    """None if the cell v is empty or a finite number >= 0 as the writer writes it, else the
    complaint."""
    if v == "":
        return None
    x = _number(v)
    if x is None or isinstance(x, int) or not (math.isfinite(x) and x >= 0):
        return f"{v!r} is not {allowed}"
    return None


def _draw_check(key, d):
    """(check, read) of one parameter cell: check(cell) -> complaint or None against what
    distribution d can draw (in SI), read(cell) -> the value drawn."""
    if d.kind == "choice":
        # a choice's values read back as themselves (a string value "1.5" stays a string)
        cells = {_fmt(d.to_si(v)): d.to_si(v) for v in d.params["values"]}
        shown = ", ".join(sorted(cells))[:200]

        def check(v):
            return None if v in cells else f"{v!r} is not one of the values drawn ({shown})"
        return check, cells.__getitem__
    lo, hi = -math.inf, math.inf
    if d.kind in ("uniform", "truncnormal"):
        # the draw x in [low, high] times the scale: rounding is monotonic, so x * scale lies
        # in [low * scale, high * scale] exactly
        lo, hi = d.to_si(d.params["low"]), d.to_si(d.params["high"])

    def check(v):
        x = _number(v)
        if isinstance(x, int) or x is None or not (math.isfinite(x) and lo <= x <= hi):
            rng = "a finite number" if d.kind == "normal" else f"a number in [{lo!r}, {hi!r}]"
            return (f"{v!r} is not {rng} written as this program writes it (what {key} draws, "
                    f"{d.si_unit or d.unit})")
        return None
    return check, float


def _row_checks(head, cfg):
    """{column: check(cell) -> complaint or None} for the columns of head this module knows
    (every column the writer writes; with cfg the parameters and controllers too), and
    {column: read(cell) -> value} of the parameters with cfg."""
    checks, reads = {}, {}
    for k in head:
        if k == "sample":
            checks[k] = lambda v: None if _SAMPLE.fullmatch(v) else \
                f"{v!r} is not a sample index (an integer >= 0)"
        elif k == "status":
            checks[k] = lambda v: None if v in _STATUSES else \
                f"{v!r} is not a status ({', '.join(_STATUSES)})"
        elif k in METRICS or k in ("fail_time", "wall_time"):
            checks[k] = lambda v: _finite_or_empty(v, "empty or a finite number >= 0")
        elif k == "controller":
            names = tuple(cfg.controllers) if cfg is not None else None
            checks[k] = lambda v, names=names: None if (v in names if names else v) else \
                f"{v!r} is not a controller of this sweep ({', '.join(names or ('a name',))})"
    if cfg is not None:
        for key, _, d in cfg.distributions:
            if key in checks or key not in head:
                continue
            checks[key], reads[key] = _draw_check(key, d)
    return checks, reads


def _impossible(r):
    """What makes the row r (cells as read) one the writer never writes, or None."""
    if "status" not in r:
        return None
    if r["status"] == "ok":
        for k in ("fail_time", "reason"):
            if r.get(k):
                return f"status ok with {k} = {r[k]!r} (an ok row has none)"
        if r.get("wall_time") == "":
            return "status ok without a wall_time (every run is timed)"
    else:
        if "reason" in r and not r["reason"]:
            return "status failed without a reason (every failure names one)"
        full = [m for m in METRICS if r.get(m)]
        if full:
            return f"status failed with {full[0]} = {r[full[0]]!r} (a failed row has no metrics)"
    return None


def _csv_text(cells):
    buf = _io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(cells)
    return buf.getvalue()


def _records(text):
    """The records of text as [(line number, raw line, cells)], one per line ending in "\\n"
    (the writer writes no line break inside a cell), and whether a last line without its
    "\\n" (a truncated write) was left out. Lines are split at "\\n" only, never by
    str.splitlines, which also breaks at \\f, \\x85, \\u2028 ... inside a cell (issue 28).
    Raises ValueError((line, reason)) for a line csv cannot read as one record."""
    lines = text.split("\n")
    out = []
    for ln, line in enumerate(lines[:-1], 1):
        try:
            recs = list(csv.reader([line], strict=True))
        except csv.Error as exc:
            raise ValueError(ln, f"not a CSV record ({exc})") from None
        if len(recs) != 1:
            raise ValueError(ln, "not one CSV record")
        out.append((ln, line + "\n", recs[0]))
    return out, lines[-1] != ""


def read_results(path, header=None, repair=False, cfg=None):
    """Rows of results.csv as dicts (complete lines only). With repair=True a truncated last
    line (an interrupted write) is cut off the file. Returns (rows, n_ignored_lines).

    The file is read strictly (issues 21, 28): every complete record must be one the writer
    writes, cell for cell: a sample index, a known status and controller, metrics and times
    empty or a finite number >= 0 written as ``repr(float)`` writes it (a cell " 1_0.5 ",
    which float() reads as 10.5, is refused), with cfg (the SweepConfig of the store) each
    parameter a value its distribution draws, a status its other cells agree with (an ok row
    has no failure, a failed row a reason and no metrics), no (sample, controller) twice,
    UTF-8 text. Anything else is refused with a UserError naming the file, line and reason;
    the file is then not changed (a truncated last line stays too). Every row the writer
    writes reads back as the values it was given (a choice's string stays a string).
    """
    p = Path(path)
    data = read_regular_file(p, "sweep results", limit=2**40)   # a FIFO would block forever
    if header is None and cfg is not None:
        header = results_header(cfg)

    def damaged(ln, why):
        return UserError(f"'{p}' line {ln}: {why}; the file is damaged (a recorded row is never "
                         "changed: move the file away, or choose another output directory)")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise damaged(data.count(b"\n", 0, exc.start) + 1, "not UTF-8 text") from None
    try:
        recs, truncated = _records(text)
    except ValueError as exc:
        raise damaged(*exc.args) from None
    ignored = 1 if truncated else 0
    rows = []
    if recs:
        head = recs[0][2]
        if header is not None and head != list(header):
            raise UserError(f"'{p}' has other columns than this sweep config writes; use "
                            "another output directory or the config that made it")
        checks, reads = _row_checks(head, cfg)
        seen = {}
        for ln, raw, rec in recs[1:]:
            if len(rec) != len(head):
                raise UserError(f"'{p}' line {ln} has {len(rec)} fields, expected {len(head)}; "
                                "the file is damaged")
            if _csv_text(rec) != raw:
                raise damaged(ln, "not written as this program writes a row (its quoting or "
                                  "line end differs)")
            for k, v in zip(head, rec):
                why = checks[k](v) if k in checks else None
                if why is not None:
                    raise damaged(ln, f"{k} = {why}")
            cells = dict(zip(head, rec))
            why = _impossible(cells)
            if why is not None:
                raise damaged(ln, why)
            if "sample" in cells and "controller" in cells:
                key = (cells["sample"], cells["controller"])
                if key in seen:
                    raise damaged(ln, f"sample {key[0]}, controller {key[1]} is recorded twice "
                                      f"(first on line {seen[key]})")
                seen[key] = ln
            rows.append({k: (v if k in _TEXT_COLUMNS else
                             reads[k](v) if k in reads else _parse(v)) for k, v in cells.items()})
    if truncated and repair:       # only once every complete row is accepted
        cut = len("".join(raw for _, raw, _ in recs).encode("utf-8"))
        with open(p, "r+b") as fh:
            fh.truncate(cut)
    return rows, ignored


def _os_write(fd, data):
    # one indirection, so a test can make the disk "full" for this writer only
    return os.write(fd, data)


class ResultWriter:
    """Appends complete CSV lines to results.csv: one unbuffered write per row, so a row is on
    disk whole or not at all (a failed write is cut back off the file).

    Parameters
    ----------
    path : path
        results.csv.
    header : list of str
        Written first when `fresh`.
    fresh : bool
        Create the file (else append).
    """

    def __init__(self, path, header, fresh):
        self.path = Path(path)
        self.fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND | (os.O_TRUNC if fresh else 0),
                          0o644)
        if fresh:
            self.write_line(csv_line(header))

    def write_line(self, line):
        data = line.encode("utf-8")
        size = os.fstat(self.fd).st_size
        try:
            n = _os_write(self.fd, data)
            if n != len(data):
                raise OSError(28, "No space left on device (short write)")
        except OSError:
            try:
                os.ftruncate(self.fd, size)      # never leave half a row behind
            except OSError:
                pass
            raise

    def write(self, values):
        """Append one row (a list of cell values in header order)."""
        self.write_line(csv_line(values))

    def sync(self):
        try:
            os.fsync(self.fd)
        except OSError:
            pass

    def close(self):
        if self.fd is not None:
            self.sync()
            os.close(self.fd)
            self.fd = None


# -- identity and resume -------------------------------------------------------------------------
def _identity(cfg):
    # the FMU's content too: the config names it by path ("bundled" or a file), and a rebuilt
    # plant or another file at that path must not add its rows to the old plant's
    return {"schema": 1, "config": jsonable(cfg.normalised()), "token": cfg.token(),
            "fmu_content": fmu_digest(cfg.fmu or None)}


def _read_identity(path):
    if not os.path.lexists(path):
        return None, "is missing"
    try:
        doc = json.loads(read_regular_file(path, "sweep identity", limit=2**30).decode("utf-8"))
    except UserError as exc:                 # not a regular file (a FIFO would block), unreadable
        msg, head = str(exc), f"sweep identity '{path}' "
        return None, msg[len(head):] if msg.startswith(head) else f"cannot be read ({msg})"
    except ValueError as exc:
        return None, f"cannot be read ({type(exc).__name__})"
    if not isinstance(doc, dict) or not isinstance(doc.get("config"), dict) or "token" not in doc:
        return None, "is not a sweep identity (no config and token)"
    return doc, None


def open_store(out, cfg, resume, provenance=None):
    """Check DIR against cfg and prepare it for appending.

    Writes DIR/sweep_config.json (atomically) if the directory holds no sweep yet; on resume
    requires it to exist and match cfg. Never overwrites it, never appends to a results.csv
    of another config, never drops a recorded row.

    Parameters
    ----------
    out : Path
        The locked output directory.
    cfg : SweepConfig
    resume : bool
    provenance : str or None
        ``provenance.digest`` of this process's code and plant: on resume every recorded row
        must carry it (None: not checked).

    Returns
    -------
    tuple
        (done, fresh, ignored): done = {sample: set of controllers on disk}; fresh = True when
        results.csv must be created (header written); ignored = 1 if a truncated last line
        was cut off.

    Raises
    ------
    UserError
        Another sweep's directory, an identity that is missing or does not match, fewer
        samples asked for than are on disk, or a row computed by other code or another plant
        (nothing is changed then: a truncated last line stays too).
    """
    csv_path, cfg_path = out / RESULTS_FILE, out / CONFIG_FILE
    ident = _identity(cfg)
    if csv_path.exists() and not resume:
        raise UserError(f"'{csv_path}' already exists; pass {given('resume')} to continue that sweep, "
                        "or choose another output directory")
    old, why = _read_identity(cfg_path)
    if old is not None and old["config"] != ident["config"]:
        changed = sorted(k for k in set(ident["config"]) | set(old["config"])
                         if ident["config"].get(k) != old["config"].get(k))
        raise UserError(f"{given('resume') + ': ' if resume else ''}'{out}' was made by a different sweep "
                        f"config (differs in: {', '.join(changed)}); use the same config or "
                        "another output directory")
    if old is not None and old.get("fmu_content", ident["fmu_content"]) != ident["fmu_content"]:
        # (an identity written before the content was recorded has none: accepted)
        raise UserError(f"{given('resume') + ': ' if resume else ''}the plant FMU "
                        f"'{cfg.fmu or 'bundled'}' is not the one '{out}' was made with (its "
                        f"content differs: {ident['fmu_content'][:23]} against "
                        f"{str(old['fmu_content'])[:23]}); use that FMU or another output directory")
    if old is None and cfg_path.exists():
        raise UserError(f"'{cfg_path}' {why}; this directory's sweep identity is unknown, so "
                        "nothing is added to it: choose another output directory")
    if not csv_path.exists():
        if old is None:
            atomic_write_json(cfg_path, ident)        # the identity comes before the first row
        return {}, True, 0
    if old is None:
        raise UserError(f"{given('resume')}: '{cfg_path}' {why}, so '{csv_path}' cannot be matched to "
                        "this config; nothing is added to it: choose another output directory")
    header = results_header(cfg)
    if provenance is not None:
        _check_provenance(csv_path, header, provenance)
    rows, ignored = read_results(csv_path, header, repair=True, cfg=cfg)
    done = {}
    for r in rows:
        done.setdefault(int(r["sample"]), set()).add(r["controller"])
    beyond = sorted(i for i in done if i >= cfg.samples)
    if beyond:
        raise UserError(f"{given('resume')}: '{csv_path}' holds {max(done) + 1} samples (rows up to sample "
                        f"{beyond[-1]}); {given('samples', cfg.samples)} would drop recorded rows; "
                        f"allowed: {arg('samples')} >= {beyond[-1] + 1}")
    fresh = not rows and csv_path.stat().st_size == 0
    return done, fresh, ignored


def _check_provenance(csv_path, header, provenance):
    """Refuse a results.csv holding a row of other code or another plant (issue 21)."""
    head = read_regular_file(csv_path, "sweep results", limit=2**40).split(b"\n", 1)[0]
    if next(csv.reader([head.decode("utf-8", "replace")]), None) == \
            [h for h in header if h != "provenance"]:
        raise UserError(f"{given('resume')}: '{csv_path}' was written by an nwmr-cosim that did not "
                        "record which code computed its rows (no provenance column), so they "
                        f"cannot be matched to this code ({provenance}); nothing is added to it "
                        "or deleted: choose another output directory")
    rows, _ = read_results(csv_path, header)
    for ln, r in enumerate(rows, 2):
        if r.get("provenance") != provenance:
            raise UserError(f"{given('resume')}: '{csv_path}' line {ln} was computed by other code or "
                            f"another plant (provenance {r.get('provenance') or 'empty'!s}, this "
                            f"code and plant: {provenance}); nothing is added to it or deleted: "
                            "resume with the code that made it, or choose another output directory")


def sort_rows(cfg, rows):
    """One row per (sample, controller) (the first written wins), sorted by sample and the
    config's controller order."""
    order = {c: k for k, c in enumerate(cfg.controllers)}
    seen, out = set(), []
    for r in rows:
        key = (int(r["sample"]), r["controller"])
        if key in seen or r["controller"] not in order:
            continue
        seen.add(key)
        out.append(r)
    out.sort(key=lambda r: (int(r["sample"]), order[r["controller"]]))
    return out


def rewrite_sorted(path, header, rows):
    """Rewrite results.csv atomically with the given (sorted) rows."""
    text = csv_line(header) + "".join(csv_line([r.get(k) for k in header]) for r in rows)
    atomic_write_text(path, text)


def write_failure(path, exc):
    """EnvironmentFailure for an OSError while writing a result file (disk full, I/O error)."""
    reason = getattr(exc, "strerror", None) or str(exc)
    return EnvironmentFailure(f"'{path}' cannot be written ({reason}); the rows and files "
                              f"already written are whole; free space and run again with {given('resume')}")


def recorded_backend(out):
    """The controller backend of the sweep recorded in DIR ("python" or "native"), or None
    when DIR holds no readable sweep identity: a resume without --backend keeps it (issue 29:
    the default became native; a sweep begun with the Python controllers goes on with them)."""
    old, _ = _read_identity(Path(out) / CONFIG_FILE)
    if old is None or not isinstance(old.get("config"), dict):
        return None
    return old["config"].get("backend", "python")
