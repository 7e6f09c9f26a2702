"""Result-file helpers: every file is written atomically (temporary file in the same directory,
flushed and fsync'ed, then ``os.replace``), so an interrupted command never leaves a
half-written metrics.json, CSV or PNG behind. An output directory that cannot be created or
written raises UserError with a one-line message.

Examples
--------
>>> from nwmr_cosim.core.io import json_safe
>>> json_safe({"a": float("nan"), "c": (1, 2)})
{'a': None, 'c': [1, 2]}
"""

from __future__ import annotations

import errno
import hashlib
import io as _io
import json
import math
import os
import re
import stat
import tempfile
import tomllib
from itertools import chain as _chain
from pathlib import Path

import numpy as np
import orjson

from . import args
from .errors import EnvironmentFailure, UserError

__all__ = ["ensure_output_dir", "atomic_write_bytes", "atomic_write_text", "atomic_write_json",
           "atomic_write_csv", "atomic_savefig", "read_toml", "read_regular_file", "json_safe",
           "TEMP_NAME_EXTRA", "check_regular_file", "check_depth", "MAX_DEPTH", "write_failure",
           "framed", "unframed"]

# atomic_write_bytes writes "." + name + "." + 8 random characters (tempfile's) + ".tmp"
# first: a result file name may be at most NAME_MAX (255 bytes) minus this.
_TMP_RANDOM = 8
TEMP_NAME_EXTRA = len(".") + len(".") + _TMP_RANDOM + len(".tmp")


def json_safe(obj):
    """obj with non-finite floats replaced by None (JSON null), numpy scalars by Python
    numbers and numpy arrays by (nested) lists, recursively through dicts, lists and tuples
    (tuples become lists).

    Examples
    --------
    >>> import numpy as np
    >>> json_safe({"a": float("nan"), "b": (1.0, np.float64(2.0)), "c": np.array([3, 4])})
    {'a': None, 'b': [1.0, 2.0], 'c': [3, 4]}
    """
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, float):
        return float(obj) if math.isfinite(obj) else None
    if type(obj).__module__ == "numpy":
        if hasattr(obj, "tolist") and getattr(obj, "ndim", 0) > 0:     # arrays
            return json_safe(obj.tolist())
        if hasattr(obj, "item"):                                       # scalars
            return json_safe(obj.item())
    return obj


MAX_TOML_BYTES = 16 * 2**20      # a scenario or sweep config is a few kB; refuse a runaway file

_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
          (stat.S_ISSOCK, "a socket"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"))


def _not_regular(mode):
    """'a FIFO (named pipe)' etc. for a mode that is not a regular file, else None."""
    if stat.S_ISREG(mode):
        return None
    return next((what for test, what in _KINDS if test(mode)), "not a regular file")


def check_regular_file(path, what="file"):
    """Refuse, with one line, a path that does not exist or is not a regular file (a FIFO, a
    device such as /dev/zero, a directory, a socket: each named, never "does not exist"),
    without opening it.

    Raises
    ------
    UserError
    """
    p = Path(path)
    try:
        kind = _not_regular(os.stat(p).st_mode)
    except FileNotFoundError:
        raise UserError(f"{what} '{p}' does not exist") from None
    except OSError as exc:
        raise UserError(f"{what} '{p}' cannot be read: {exc.strerror or exc}") from None
    if kind:
        raise UserError(f"{what} '{p}' is {kind}; allowed: a regular file")


def read_regular_file(path, what="file", limit=MAX_TOML_BYTES) -> bytes:
    """The bytes of a regular file; anything else is refused before it is opened.

    A FIFO would block open() forever and a device may never end, so the path is stat'ed
    first, opened non-blocking, and checked again on the open descriptor (it may have been
    replaced in between).

    Parameters
    ----------
    path : str or Path
        the file.
    what : str
        what it is, for the messages ("scenario file", "sweep config").
    limit : int
        largest accepted size in bytes.

    Returns
    -------
    bytes
        the content.

    Raises
    ------
    UserError
        one line: missing, not a regular file (which kind), too large, unreadable.
    """
    p = Path(path)
    allowed = f"allowed: a regular file of at most {limit // 2**20} MiB"
    try:
        kind = _not_regular(os.stat(p).st_mode)
        if kind:
            raise UserError(f"{what} '{p}' is {kind}; allowed: a regular file")
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise UserError(f"{what} '{p}' does not exist") from None
    except OSError as exc:
        raise UserError(f"{what} '{p}' cannot be read: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        kind = _not_regular(st.st_mode)
        if kind:
            raise UserError(f"{what} '{p}' is {kind}; allowed: a regular file")
        if st.st_size > limit:
            raise UserError(f"{what} '{p}' is {st.st_size} bytes; {allowed}")
        with os.fdopen(fd, "rb") as fh:
            fd = None
            # in chunks: read(limit + 1) allocates limit bytes up front (a MemoryError for
            # the result stores' large limits)
            chunks, n = [], 0
            while n <= limit:
                b = fh.read(min(1 << 24, limit + 1 - n))
                if not b:
                    break
                chunks.append(b)
                n += len(b)
            data = b"".join(chunks)
    except OSError as exc:
        raise UserError(f"{what} '{p}' cannot be read: {exc.strerror or exc}") from None
    finally:
        if fd is not None:
            os.close(fd)
    if len(data) > limit:             # grew while being read
        raise UserError(f"{what} '{p}' is more than {limit} bytes; {allowed}")
    return data


# A scenario or sweep document nests at most a few levels (gains.AFNTSMDC.rho, the waypoints
# of a spline in the scenario of a sweep): anything deeper is refused before a recursive walk
# (repr, deepcopy, a merge) meets it (issue 28: 4 kB of dotted keys ended in a RecursionError).
MAX_DEPTH = 32


def check_depth(doc, what="document", limit=MAX_DEPTH):
    """Refuse (UserError, one line naming the key path) a document of tables and arrays nested
    deeper than `limit` levels; a table or array that contains itself (a Python object
    only) is refused the same way. Iterative: any depth is measured without recursion.

    Parameters
    ----------
    doc : dict or list
        The parsed document (TOML, JSON or a Python dict).
    what : str
        What it is, for the message.
    limit : int
        The deepest nesting allowed (a flat table is depth 1).
    """
    stack = [(doc, 1)]
    while stack:                 # depth first, paths left out (one tuple per container)
        node, depth = stack.pop()
        if depth > limit:
            path = _deep_path(doc, limit)
            shown = ".".join(str(k) for k in path[:6]) + (" ..." if len(path) > 6 else "")
            raise UserError(f"{what}: {shown} nests tables or arrays more than {limit} levels "
                            f"deep; allowed: at most {limit} levels")
        values = node.values() if isinstance(node, dict) else node
        kinds = set(map(type, values))            # at C speed: a spline's 10^5 waypoints
        if not any(issubclass(k, _CONTAINERS) for k in kinds):
            continue                              # only scalars below
        if kinds == {list} and depth + 1 <= limit and not any(
                issubclass(k, _CONTAINERS) for k in set(map(type, _chain.from_iterable(values)))):
            continue                              # arrays of scalars (rows of numbers)
        stack.extend((v, depth + 1) for v in values if isinstance(v, _CONTAINERS))


_CONTAINERS = (dict, list, tuple)


def _deep_path(doc, limit):
    """The keys down to the first container deeper than limit (check_depth found one)."""
    stack = [(doc, 1, ())]
    while stack:
        node, depth, path = stack.pop()
        if depth > limit:
            return path
        items = node.items() if isinstance(node, dict) else enumerate(node)
        stack.extend((v, depth + 1, path + (k,)) for k, v in items
                     if isinstance(v, (dict, list, tuple)))
    return ()


def read_toml(path, what="file"):
    """Parse a TOML file; every problem is a one-line UserError naming the file (and for a
    syntax error the line and column), e.g. "s.toml: malformed TOML at line 2, column 7: ...".

    A UTF-8 byte order mark at the start is accepted (editors on Windows write one); only a
    regular file is read (`read_regular_file`).

    Parameters
    ----------
    path : str or Path
        the file.
    what : str
        what it is, for the messages ("scenario file", "sweep config").

    Returns
    -------
    dict
        the document.
    """
    p = Path(path)
    data = read_regular_file(p, what)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise UserError(f"{what} '{p}' cannot be read: not UTF-8 text (byte "
                        f"0x{data[exc.start]:02x} at offset {exc.start})") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc).splitlines()[0]
        m = re.search(r"\s*\(at line (\d+), column (\d+)\)", msg)
        if m:
            where, msg = f"line {m.group(1)}, column {m.group(2)}", msg[:m.start()] + msg[m.end():]
        else:   # "(at end of document)": the last line
            where = f"line {len(text.splitlines()) or 1} (end of file)"
            msg = re.sub(r"\s*\(at end of document\)", "", msg)
        raise UserError(f"{p}: malformed TOML at {where}: {msg.strip()}") from None
    except RecursionError:            # thousands of nested arrays
        raise UserError(f"{p}: malformed TOML: nested too deeply") from None
    check_depth(doc, str(p))
    return doc


def ensure_output_dir(path, name="output") -> Path:
    """Create `path` (with parents) and check that a file can be written into it; `name` is
    the argument's name in the messages (a path of the wrong type is a UserTypeError)."""
    p = args.path(name, path, "a directory")
    if p.exists() and not p.is_dir():
        raise UserError(f"{args.arg(name)} = '{p}' is not a directory; allowed: a directory "
                        "(created if missing)")
    try:
        p.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".nwmr-probe-", dir=p)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        reason = exc.strerror or exc.__class__.__name__
        raise UserError(f"output directory '{p}' cannot be written: {reason}") from None
    return p


def framed(magic, payload):
    """A cache file's bytes: `magic` (a line naming the kind and its version), the payload's
    sha256, the payload (the cache's own format, e.g. a pickle).

    Parameters
    ----------
    magic, payload : bytes

    Returns
    -------
    bytes
    """
    return magic + hashlib.sha256(payload).digest() + payload


def unframed(magic, data):
    """The payload of `framed(magic, payload)`'s bytes whose sha256 is still its own, else
    None: a damaged cache file (a flipped bit in it would unpickle without a complaint and be
    used) or one of another kind or version is never read, as a cached FMU whose digest
    changed is rebuilt (issue 28).

    Parameters
    ----------
    magic, data : bytes

    Returns
    -------
    bytes or None
    """
    head = len(magic)
    if data[:head] != magic or len(data) < head + 32:
        return None
    digest, payload = data[head:head + 32], data[head + 32:]
    return payload if hashlib.sha256(payload).digest() == digest else None


def atomic_write_bytes(path, data) -> Path:
    """Write `data` (bytes, or an iterable of bytes chunks written one after the other: a
    large file never held whole in memory) to `path` via a temporary file and os.replace
    (atomic on POSIX)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            if isinstance(data, (bytes, bytearray, memoryview)):
                fh.write(data)
            else:
                for chunk in data:
                    fh.write(chunk)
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


_CSV_BLOCK = 4096          # rows formatted at a time


def _csv_rows(block):
    """The CSV lines of a 2-D float block, each value the bytes of Python's ``repr``.

    ``repr`` costs about 1 us a float (most of a run's CSV). orjson writes the same shortest
    round-trip digits about 20 times faster and in the same form for 0 and for magnitudes in
    [1e-4, 1e16); outside (1e-05 against 0.00001, 1e+16 against 1e16, nan and inf as null)
    the value is written by ``repr`` (2 % of a paper run's values). tests/test_io.py compares
    the bytes with ``repr``'s over millions of doubles and the edges."""
    block = np.ascontiguousarray(block, dtype=np.float64)
    flat = block.ravel()
    with np.errstate(invalid="ignore"):
        mag = np.abs(flat)
        other = ~((mag >= 1e-4) & (mag < 1e16)) & (flat != 0)     # nan, inf included
    body = orjson.dumps(block, option=orjson.OPT_SERIALIZE_NUMPY)[2:-2]   # b"[[a,b],[c,d]]"
    if not other.any():
        return body.replace(b"],[", b"\n") + b"\n"
    # only the rows holding such a value are split into values (a few of a run's 2,000: the
    # split and join of every value cost three times orjson's writing)
    lines = body.split(b"],[")
    split = {}                       # row -> its values, for the rows holding such a value
    for i in np.flatnonzero(other).tolist():
        row, col = divmod(i, block.shape[1])
        if row not in split:
            split[row] = lines[row].split(b",")
        split[row][col] = repr(float(flat[i])).encode("ascii")
    for row, values in split.items():
        lines[row] = b",".join(values)
    return b"\n".join(lines) + b"\n"


def _csv_chunks(header, cols):
    yield (",".join(header) + "\n").encode("utf-8")
    n = len(cols[0]) if cols else 0
    for a in range(0, n, _CSV_BLOCK):
        yield _csv_rows(np.column_stack([c[a:a + _CSV_BLOCK] for c in cols]))


def atomic_write_csv(path, header, columns) -> Path:
    """Write equally long 1-D columns as CSV with a one-line header; floats as repr (the
    shortest string that reads back to the same double, so the file is lossless). Formatted
    and written in blocks of rows: the text of a long run is never held whole in memory (at
    its peak it took about 4.6 kB per row, six times the arrays)."""
    cols = [np.asarray(c, dtype=float) for c in columns]
    if any(c.ndim != 1 or len(c) != len(cols[0]) for c in cols):
        raise ValueError(f"CSV columns must be equally long 1-D arrays, got {[c.shape for c in cols]}")
    return atomic_write_bytes(path, _csv_chunks(header, cols))


def atomic_savefig(fig, path, **kwargs) -> Path:
    """Save a matplotlib figure as PNG atomically."""
    buf = _io.BytesIO()
    fig.savefig(buf, format="png", **kwargs)
    return atomic_write_bytes(path, buf.getvalue())


# the machine's failures while writing, whatever the path: not the user's input
_MACHINE_ERRNOS = (errno.ENOSPC, errno.EIO, errno.EDQUOT, errno.EROFS, errno.ENOMEM)


def write_failure(exc, output):
    """The one-line error for an OSError raised while an export builds or writes `output`.

    A full disk, a quota, an I/O error (``_MACHINE_ERRNOS``) is the machine's failure
    (EnvironmentFailure, exit 1); any other refusal is about the path (UserError, exit 2). The
    message names the path the error is about: the output, or the temporary folder (TMPDIR)
    when the build's scratch space is what failed, so a full /tmp is not blamed on the output.

    Parameters
    ----------
    exc : OSError
    output : Path
        The output (file or directory) the command writes.

    Returns
    -------
    EnvironmentFailure or UserError
        To be raised by the caller (``raise write_failure(exc, out) from None``).

    Examples
    --------
    >>> import errno, tempfile
    >>> e = write_failure(OSError(errno.ENOSPC, "No space left on device",
    ...                           tempfile.gettempdir() + "/x.c"), Path("out/CKC.fmu"))
    >>> type(e).__name__, str(e).startswith("the temporary folder")
    ('EnvironmentFailure', True)
    """
    reason = exc.strerror or str(exc)
    where = Path(exc.filename) if isinstance(exc.filename, (str, bytes, os.PathLike)) else None
    out_dir = Path(os.path.abspath(output if Path(output).is_dir() else Path(output).parent))
    tmp = Path(os.path.abspath(tempfile.gettempdir()))
    if where is not None and not Path(os.path.abspath(where)).is_relative_to(out_dir) \
            and Path(os.path.abspath(where)).is_relative_to(tmp):
        what = f"the temporary folder '{tmp}' (TMPDIR) cannot be written"
    else:
        what = f"output '{output}' cannot be written"
    if exc.errno in _MACHINE_ERRNOS:
        return EnvironmentFailure(f"{what}: {reason}")
    return UserError(f"{what}: {reason}")
