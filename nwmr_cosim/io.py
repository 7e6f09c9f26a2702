"""Result-file helpers: every file is written atomically (temporary file in the same directory,
flushed and fsync'ed, then ``os.replace``), so an interrupted command never leaves a
half-written metrics.json, CSV or PNG behind. An output directory that cannot be created or
written raises UserError with a one-line message.
"""

from __future__ import annotations

import io as _io
import json
import os
import tempfile
from pathlib import Path

from .errors import UserError

__all__ = ["ensure_output_dir", "atomic_write_bytes", "atomic_write_text", "atomic_write_json",
           "atomic_write_csv", "atomic_savefig"]


def ensure_output_dir(path) -> Path:
    """Create `path` (with parents) and check that a file can be written into it."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".nwmr-probe-", dir=p)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        reason = exc.strerror or exc.__class__.__name__
        raise UserError(f"output directory '{p}' cannot be written: {reason}") from None
    return p


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write `data` to `path` via a temporary file and os.replace (atomic on POSIX)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def atomic_write_text(path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path, obj) -> Path:
    """JSON with NaN/inf refused (the files hold finite numbers or null only)."""
    return atomic_write_text(path, json.dumps(obj, indent=2, allow_nan=False) + "\n")


def atomic_write_csv(path, header, columns) -> Path:
    """Write equally long 1-D columns as CSV with a one-line header; floats as repr (the
    shortest string that reads back to the same double, so the file is lossless)."""
    import numpy as np
    rows = np.column_stack([np.asarray(c, dtype=float) for c in columns]).tolist() if columns else []
    lines = [",".join(header)]
    lines += [",".join(map(repr, r)) for r in rows]
    return atomic_write_text(path, "\n".join(lines) + "\n")


def atomic_savefig(fig, path, **kwargs) -> Path:
    """Save a matplotlib figure as PNG atomically."""
    buf = _io.BytesIO()
    fig.savefig(buf, format="png", **kwargs)
    return atomic_write_bytes(path, buf.getvalue())
