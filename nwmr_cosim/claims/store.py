"""DIR/runs.jsonl of `nwmr-cosim claims`: one complete JSON line per finished run.

A line is on disk whole or not at all (one unbuffered write; a failed write is cut back off);
a truncated last line, the trace of a kill -9 during a write, is cut off when the store is
loaded; a record is never changed or dropped. The file is created by the first record.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from ..core.errors import UserError
from ..core.io import read_regular_file
from ..sweep.store import write_failure

__all__ = ["RunStore", "RECORD_SCHEMA"]

RECORD_SCHEMA = 2          # 2: the all-window reading and the settling time per band factor


class RunStore:
    """DIR/runs.jsonl: one complete JSON line per run, flushed and fsync'ed per line."""

    def __init__(self, path):
        self.path = Path(path)
        self.fh = None

    def load(self, provenance=None):
        """{key: record} of the complete lines (a truncated last line, the trace of an
        interrupted write, is cut off the file); the first record of a key wins.

        Parameters
        ----------
        provenance : str or None
            ``provenance.digest`` of this process's code and plant: a record with another one
            (or none) is refused, and the file is then left as it is (None: not checked).
        """
        # a FIFO in its place would block the read forever: refused like a scenario FIFO
        data = read_regular_file(self.path, "claims record store", limit=2**40)
        cut = None
        if data and not data.endswith(b"\n"):
            cut = data.rfind(b"\n") + 1
            data = data[:cut]
        out = {}
        for ln, line in enumerate(data.decode("utf-8", "replace").splitlines(), 1):
            try:
                rec = json.loads(line)
                key = rec["key"]
            except (ValueError, KeyError, TypeError):
                raise UserError(f"'{self.path}' line {ln} is not a run record; the file is "
                                "damaged (move it away to start again)") from None
            if provenance is not None and rec.get("provenance") != provenance:
                raise UserError(f"--resume: '{self.path}' line {ln} was computed by other code or "
                                f"another plant (provenance {rec.get('provenance') or 'none'}, this "
                                f"code and plant: {provenance}); nothing is added to it or "
                                "deleted: resume with the code that made it, or choose another "
                                "output directory")
            if rec.get("schema") == RECORD_SCHEMA:
                out.setdefault(key, rec)
        if cut is not None:          # only once every record is accepted
            with open(self.path, "r+b") as fh:
                fh.truncate(cut)
            print(f"claims: ignored a truncated last line of {self.path}", file=sys.stderr)
        return out

    def append(self, rec):
        """One complete line, or nothing: a failed write (disk full) is cut back off the file
        and raised as an EnvironmentFailure. The file is created by the first record, so a call
        that records nothing (a scheduler that does not answer) leaves no store behind."""
        data = (json.dumps(rec, sort_keys=True, allow_nan=False) + "\n").encode("utf-8")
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
