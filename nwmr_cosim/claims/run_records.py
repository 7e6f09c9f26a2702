"""DIR/runs.jsonl of `nwmr-cosim claims`: one complete JSON line per finished run.

A line is on disk whole or not at all (one unbuffered write; a failed write is cut back off);
a truncated last line, the trace of a kill -9 during a write, is cut off when the store is
loaded; a record is never changed or dropped. The file is created by the first record.
"""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path

from ..core.errors import given
from ..core.errors import UserError
from ..core.io import read_regular_file
from ..laws.metrics import COMPONENTS, TRACK_KEYS
from ..montecarlo.result_store import write_failure

__all__ = ["RunStore", "RECORD_SCHEMA", "IDENTITY_FIELDS", "record_problem"]

RECORD_SCHEMA = 2          # 2: the all-window reading and the settling time per band factor
# the fields a record copies from its job (map.run_job): with the key they name the run
IDENTITY_FIELDS = ("experiment", "controller", "period", "varrho", "sensing")
_STATUSES = ("ok", "failed")
# every field map.run_job writes (window_reading only where the scenario reads otherwise)
_FIELDS = frozenset(("key", "schema", *IDENTITY_FIELDS, "status", "fail_time", "fail_reason",
                     "metrics", "wall_time_s", "cpu_time_s", "n_steps", "window_reading",
                     "settling_by_band", "provenance"))


def _is_num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _nonneg(v, none=False):
    return (none and v is None) or (_is_num(v) and math.isfinite(v) and v >= 0)


def _block_problem(name, m):
    """What is wrong with a metrics block {x_e, y_e, phi_e: {rms, max, settling_time}}."""
    if not isinstance(m, dict) or set(m) != set(COMPONENTS):
        return (f"{name} = {repr(m)[:80]} is not a table of {', '.join(COMPONENTS)}"
                if not isinstance(m, dict) else
                f"{name} has the components {', '.join(sorted(map(str, m)))}; allowed: "
                f"{', '.join(COMPONENTS)}")
    for c in COMPONENTS:
        b = m[c]
        if not isinstance(b, dict) or set(b) != set(TRACK_KEYS):
            return f"{name}.{c} = {repr(b)[:80]} is not a table of {', '.join(TRACK_KEYS)}"
        for k in TRACK_KEYS:
            if not _nonneg(b[k], none=True):
                return f"{name}.{c}.{k} = {b[k]!r} is not null or a number >= 0"
    return None


def record_problem(rec):
    """What is wrong with one decoded line of runs.jsonl as a record of RECORD_SCHEMA (None:
    nothing). Every field the map reads is checked, with its type and range, so a damaged
    record is refused where it is read, not met as a TypeError or KeyError later."""
    if not isinstance(rec, dict):
        return f"a {type(rec).__name__}, not a record (a JSON object)"
    key = rec.get("key")
    if not isinstance(key, str) or not key:
        return f"key = {key!r} is not a run key (a non-empty string)"
    if rec.get("schema") != RECORD_SCHEMA:
        return None                  # another schema's record: kept, not read (load)
    for f in ("experiment", "controller", "sensing"):
        if not isinstance(rec.get(f), str) or not rec[f]:
            return f"{f} = {rec.get(f)!r} is not a name (a non-empty string)"
    if not (_nonneg(rec.get("period")) and rec["period"] > 0):
        return f"period = {rec.get('period')!r} is not a number > 0 (s)"
    if not _nonneg(rec.get("varrho"), none=True):
        return f"varrho = {rec.get('varrho')!r} is not null or a number >= 0"
    extra = sorted(set(rec) - _FIELDS)
    if extra:
        return f"{extra[0]} is not a field of a run record (allowed: {', '.join(sorted(_FIELDS))})"
    if rec.get("status") not in _STATUSES:
        return f"status = {rec.get('status')!r} is not one of {', '.join(_STATUSES)}"
    if not _nonneg(rec.get("fail_time"), none=True):
        return f"fail_time = {rec.get('fail_time')!r} is not null or a number >= 0 (s)"
    if not (rec.get("fail_reason") is None or isinstance(rec["fail_reason"], str)):
        return f"fail_reason = {rec['fail_reason']!r} is not null or a string"
    if rec["status"] == "ok" and (rec.get("fail_time") is not None
                                  or rec.get("fail_reason") is not None):
        return "status ok with a fail_time or fail_reason (an ok run has none)"
    if rec["status"] == "failed" and not isinstance(rec.get("fail_reason"), str):
        return "status failed without a fail_reason (every failure names one)"
    for f in ("wall_time_s", "cpu_time_s"):
        if not _nonneg(rec.get(f)):
            return f"{f} = {rec.get(f)!r} is not a number >= 0 (s)"
    n = rec.get("n_steps")
    if not (isinstance(n, int) and not isinstance(n, bool) and n >= 0):
        return f"n_steps = {n!r} is not an integer >= 0"
    m = rec.get("metrics")
    why = _block_problem("metrics", m)
    if why is not None:
        return why
    if "window_reading" in rec:
        why = _block_problem("window_reading", rec["window_reading"])
        if why is not None:
            return why
    sb = rec.get("settling_by_band")
    if not isinstance(sb, dict):
        return f"settling_by_band = {repr(sb)[:80]} is not a table of band factors"
    for f, t in sb.items():
        if not isinstance(t, dict) or set(t) != set(COMPONENTS):
            return (f"settling_by_band.{f} = {repr(t)[:80]} is not a table of "
                    f"{', '.join(COMPONENTS)}")
        for c in COMPONENTS:
            if not _nonneg(t[c], none=True):
                return f"settling_by_band.{f}.{c} = {t[c]!r} is not null or a number >= 0"
    prov = rec.get("provenance")
    if not (prov is None or isinstance(prov, str)):
        return f"provenance = {prov!r} is not a string"
    return None


def _encode(rec):
    """The line ``append`` writes for rec (bytes, with its newline)."""
    return (json.dumps(rec, sort_keys=True, allow_nan=False) + "\n").encode("utf-8")


def _no_twice(pairs):
    names = [k for k, _ in pairs]
    if len(set(names)) != len(names):
        twice = next(k for k in names if names.count(k) > 1)
        raise ValueError(f"the name {twice!r} is given twice")
    return dict(pairs)


def _no_constant(name):
    raise ValueError(f"{name} is not a JSON number")


def _decode(raw):
    """(record, None) of one line of runs.jsonl (bytes without its newline), or (None,
    reason) when it is not a line ``append`` writes."""
    try:
        rec = json.loads(raw.decode("utf-8"), object_pairs_hook=_no_twice,
                         parse_constant=_no_constant)
    except UnicodeDecodeError:
        return None, "not UTF-8 text"
    except ValueError as exc:
        return None, str(exc).split("\n")[0][:120]
    try:
        same = _encode(rec) == raw + b"\n"
    except (TypeError, ValueError):
        same = False
    if not same:
        return None, ("not written as this program writes a record: a value does not read "
                      "back as it stands, or the spacing or order of its names differs")
    return rec, None


class RunStore:
    """DIR/runs.jsonl: one complete JSON line per run, written whole per line and fsync'ed per
    line or per batch of lines."""

    def __init__(self, path):
        self.path = Path(path)
        self.fh = None

    def load(self, provenance=None, expected=None):
        """{key: record} of the complete lines (a truncated last line, the trace of an
        interrupted write, is cut off the file).

        The file is read strictly (issue 28): every complete line must be one ``append``
        writes (UTF-8, JSON with no NaN or duplicated name, byte for byte the text
        ``json.dumps(record, sort_keys=True)`` gives, so a number reads back as the number
        written) of a record ``record_problem`` accepts, and no key twice (of one schema). A
        damaged line is refused with a UserError naming the file, line and reason, and the
        file is then left as it is.

        Parameters
        ----------
        provenance : str or None
            ``provenance.digest`` of this process's code and plant: a record with another one
            (or none) is refused, and the file is then left as it is (None: not checked).
        expected : dict or None
            {key: job} of the runs this call wants: a record of such a key must carry the job's
            IDENTITY_FIELDS (a key is a digest of its job, so anything else is damage).
        """
        # a FIFO in its place would block the read forever: refused like a scenario FIFO
        data = read_regular_file(self.path, "claims record store", limit=2**40)
        cut = None
        if data and not data.endswith(b"\n"):
            cut = data.rfind(b"\n") + 1
            data = data[:cut]
        out, first = {}, {}
        for ln, raw in enumerate(data.split(b"\n")[:-1], 1):
            rec, why = _decode(raw)
            if rec is None:
                raise UserError(f"'{self.path}' line {ln} is not a run record ({why}); the file "
                                "is damaged (move it away to start again)") from None
            why = record_problem(rec)
            if why is None and (rec["key"], rec.get("schema")) in first:
                # a record of another schema may be followed by this schema's of its key
                why = (f"key {rec['key']} is recorded twice (first on line "
                       f"{first[rec['key'], rec.get('schema')]})")
            if why is None and expected is not None and rec.get("schema") == RECORD_SCHEMA \
                    and rec["key"] in expected:
                job = expected[rec["key"]]
                bad = [f for f in IDENTITY_FIELDS if rec[f] != job[f]]
                if bad:
                    why = (f"{bad[0]} = {rec[bad[0]]!r} is not that of the run its key "
                           f"{rec['key']} names ({job[bad[0]]!r})")
            if why is not None:
                raise UserError(f"'{self.path}' line {ln}: {why}; the file is damaged (a "
                                "record is never changed: move it away to start again, or "
                                "choose another output directory)")
            key = rec["key"]
            first[key, rec.get("schema")] = ln
            if provenance is not None and rec.get("provenance") != provenance:
                raise UserError(f"{given('resume')}: '{self.path}' line {ln} was computed by other code or "
                                f"another plant (provenance {rec.get('provenance') or 'none'}, this "
                                f"code and plant: {provenance}); nothing is added to it or "
                                "deleted: resume with the code that made it, or choose another "
                                "output directory")
            if rec.get("schema") == RECORD_SCHEMA:
                out[key] = rec
        if cut is not None:          # only once every record is accepted
            with open(self.path, "r+b") as fh:
                fh.truncate(cut)
            print(f"claims: ignored a truncated last line of {self.path}", file=sys.stderr)
        return out

    def keys(self):
        """The keys of the complete lines that parse, without validating or repairing anything
        (which backend a resume without --backend continues, issue 29); empty without a file."""
        if not self.path.is_file():
            return set()
        data = read_regular_file(self.path, "claims record store", limit=2**40)
        out = set()
        for line in data.split(b"\n")[:-1]:
            try:
                rec = json.loads(line)
            except ValueError:
                continue
            if isinstance(rec, dict) and isinstance(rec.get("key"), str):
                out.add(rec["key"])
        return out

    def append(self, rec, sync=True):
        """One complete line, or nothing: a failed write (disk full) is cut back off the file
        and raised as an EnvironmentFailure. The file is created by the first record, so a call
        that records nothing (a scheduler that does not answer) leaves no store behind.
        sync=False leaves the fsync to ``sync()`` (once per batch of records, issue 29).
        Returns the line written (bytes): what a ``load`` reads back of it."""
        data = _encode(rec)
        try:
            if self.fh is None:
                self.fh = open(self.path, "ab", buffering=0)
            size = os.fstat(self.fh.fileno()).st_size
            try:
                n = _os_write(self.fh.fileno(), data)
                if n != len(data):
                    raise OSError(28, "No space left on device (short write)")
            except OSError:
                try:
                    os.ftruncate(self.fh.fileno(), size)     # never leave half a record
                except OSError:
                    pass
                raise
        except OSError as exc:
            raise write_failure(self.path, exc) from None
        if sync:
            self.sync()
        return data

    def sync(self):
        """Make the records written so far durable (fsync)."""
        if self.fh is None:
            return
        try:
            os.fsync(self.fh.fileno())
        except OSError:
            pass

    def close(self):
        if self.fh is not None:
            self.fh.close()
            self.fh = None


def _os_write(fd, data):
    # one indirection, so a test can make the disk "full" for the store only
    return os.write(fd, data)
