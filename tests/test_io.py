"""Result-file helpers (nwmr_cosim.core.io): JSON cleaning, TOML errors, atomic writes."""

import errno
import json
import math
import tomllib

import numpy as np
import pytest

import nwmr_cosim.core.io as io_mod
from nwmr_cosim.core.errors import UserError
from nwmr_cosim.core.io import atomic_write_json, json_safe, read_toml


def test_json_safe_cleans_recursively_and_round_trips():
    obj = {"nan": math.nan, "inf": -math.inf, "np": np.float64(2.5), "i": np.int64(7),
           "arr": np.array([[1.0, np.nan], [3.0, 4.0]]), "t": (1, np.float32(0.5)), "s": "x",
           "nested": [{"a": np.array([np.inf])}], "none": None, "b": True}
    out = json_safe(obj)
    assert out == {"nan": None, "inf": None, "np": 2.5, "i": 7, "arr": [[1.0, None], [3.0, 4.0]],
                   "t": [1, 0.5], "s": "x", "nested": [{"a": [None]}], "none": None, "b": True}
    assert json.loads(json.dumps(out, allow_nan=False)) == out      # strict JSON


def test_read_toml_names_file_line_and_column(tmp_path):
    p = tmp_path / "x.toml"
    p.write_text('a = 1\nb = = 2\n')
    with pytest.raises(UserError, match=r"x.toml: malformed TOML at line 2, column 5"):
        read_toml(p, "thing")
    p.write_text('a = [1,\n')
    with pytest.raises(UserError, match=r"line 1 \(end of file\)"):
        read_toml(p, "thing")
    with pytest.raises(UserError, match=r"thing '.*missing.toml' does not exist"):
        read_toml(tmp_path / "missing.toml", "thing")
    p.write_bytes(b"a = '\xff'\n")
    with pytest.raises(UserError, match="cannot be read"):
        read_toml(p, "thing")
    p.write_text('a = 1\n[t]\nb = "c"\n')
    assert read_toml(p) == {"a": 1, "t": {"b": "c"}}


def test_atomic_write_leaves_no_partial_file(tmp_path, monkeypatch):
    target = tmp_path / "m.json"
    atomic_write_json(target, {"a": 1})
    with pytest.raises(TypeError, match="Object of type object is not JSON serializable"):
        atomic_write_json(target, {"bad": object()})      # not serialisable: fails before writing
    assert json.loads(target.read_text()) == {"a": 1}      # the old file stands
    assert [p.name for p in tmp_path.iterdir()] == ["m.json"]
    # a failure mid-way: the temporary file is written, then the disk fails before the rename

    def no_space(fd):
        raise OSError(errno.ENOSPC, "No space left on device")
    with monkeypatch.context() as m:
        m.setattr(io_mod.os, "fsync", no_space)
        with pytest.raises(OSError, match="No space left on device"):
            atomic_write_json(target, {"b": 2})
    assert json.loads(target.read_text()) == {"a": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["m.json"]   # no temporary left behind


def _read_in_thread(path, timeout=20.0):
    """read_toml(path) in a thread; a read that blocks (a FIFO opened for reading waits for
    a writer) is unblocked by opening the FIFO for writing and reported as a failure."""
    import os
    import threading
    out = {}

    def target():
        try:
            out["value"] = read_toml(path, "scenario file")
        except BaseException as exc:       # noqa: BLE001 - handed to the test
            out["error"] = exc
    th = threading.Thread(target=target, daemon=True)
    th.start()
    th.join(timeout)
    if th.is_alive():
        os.close(os.open(path, os.O_WRONLY | os.O_NONBLOCK))
        th.join(5)
        pytest.fail(f"read_toml({path}) blocked")
    return out


def test_read_toml_refuses_what_is_not_a_regular_file(tmp_path):
    import os
    import socket
    fifo = tmp_path / "s.toml"
    os.mkfifo(fifo)
    got = _read_in_thread(fifo)
    assert isinstance(got.get("error"), UserError), got
    assert "is a FIFO (named pipe); allowed: a regular file" in str(got["error"])
    d = tmp_path / "d.toml"
    d.mkdir()
    with pytest.raises(UserError, match="is a directory"):
        read_toml(d, "sweep config")
    with pytest.raises(UserError, match="is a character device"):
        read_toml("/dev/null", "scenario file")
    sock = socket.socket(socket.AF_UNIX)
    try:
        sock.bind(str(tmp_path / "k.toml"))
        with pytest.raises(UserError, match="is a socket"):
            read_toml(tmp_path / "k.toml")
    finally:
        sock.close()
    link = tmp_path / "link.toml"           # a symlink is followed: to a FIFO it is refused
    link.symlink_to(fifo)
    with pytest.raises(UserError, match="FIFO"):
        read_toml(link)


def test_read_toml_accepts_a_byte_order_mark_and_names_binary_content(tmp_path):
    p = tmp_path / "b.toml"
    body = 'name = "bom"\n[t]\nx = 1.5\n'
    p.write_bytes(b"\xef\xbb\xbf" + body.encode())
    assert read_toml(p) == tomllib.loads(body) == {"name": "bom", "t": {"x": 1.5}}
    p.write_bytes(b"a = 1\n\x80\x81\n")
    with pytest.raises(UserError, match=r"not UTF-8 text \(byte 0x80 at offset 6\)"):
        read_toml(p, "thing")
    p.write_text("a = " + "[" * 4000 + "]" * 4000 + "\n")
    with pytest.raises(UserError, match="nested too deeply|malformed TOML"):
        read_toml(p)


def test_read_regular_file_refuses_a_file_above_the_limit(tmp_path):
    from nwmr_cosim.core.io import read_regular_file
    p = tmp_path / "big.toml"
    p.write_bytes(b"#" * 11)
    assert read_regular_file(p, limit=11) == b"#" * 11
    with pytest.raises(UserError, match="is 11 bytes; allowed: a regular file of at most"):
        read_regular_file(p, "scenario file", limit=10)


def test_temp_name_extra_is_what_atomic_writes_add(tmp_path):
    """A name of NAME_MAX - TEMP_NAME_EXTRA bytes is writable, one byte more is not (the
    temporary file's name passes NAME_MAX): the constant the scenario name limit uses."""
    import os
    from nwmr_cosim.core.io import TEMP_NAME_EXTRA, atomic_write_text
    if os.pathconf(tmp_path, "PC_NAME_MAX") != 255:
        pytest.skip("file system with NAME_MAX != 255")
    ok = "a" * (255 - TEMP_NAME_EXTRA)
    atomic_write_text(tmp_path / ok, "x")
    assert (tmp_path / ok).read_text() == "x"
    with pytest.raises(OSError):
        atomic_write_text(tmp_path / (ok + "b"), "x")
    assert [p.name for p in tmp_path.iterdir()] == [ok]


def _repr_csv(header, cols):
    """The CSV as Python's repr writes each float (the reference of core.io's writer)."""
    rows = zip(*[np.asarray(c, dtype=float).tolist() for c in cols])
    return (",".join(header) + "\n" + "".join(",".join(map(repr, r)) + "\n" for r in rows)).encode()


def test_csv_floats_are_the_bytes_of_repr_over_every_magnitude_and_the_edges(tmp_path):
    """core.io writes a CSV's floats with orjson where its text is repr's ([1e-4, 1e16) and 0)
    and with repr elsewhere: the file is byte for byte what repr writes, for random bit patterns
    (every magnitude, subnormals), short decimals, the edges of that range, signed zeros, nan and
    inf, a row longer than the block, one column, and blocks with and without values outside."""
    from nwmr_cosim.core import io as cio
    rng = np.random.default_rng(29)
    n = 20_000
    bits = rng.integers(0, 2 ** 64, n, dtype=np.uint64).view(np.float64)
    dec = np.array([round(x, d) for x, d in zip((rng.uniform(-1, 1, n) * 10.0 ** rng.integers(-6, 18, n))
                    .tolist(), rng.integers(0, 12, n).tolist())])
    edges = np.array([1e-4, np.nextafter(1e-4, 0), np.nextafter(1e-4, 1), 1e16, np.nextafter(1e16, 0),
                      -1e-4, -1e16, 0.0, -0.0, 5e-324, -5e-324, 2.2250738585072014e-308,
                      1.7976931348623157e308, np.nan, np.inf, -np.inf, 1e-5, 1e-10, 1e22, 2.0 ** 53,
                      0.1, 0.30000000000000004, 100.0, 1.0] * 5)
    cols = [bits, dec, np.resize(edges, n), np.linspace(0, 20, n), bits[::-1].copy()]
    header = ["a", "b", "c", "t", "d"]
    path = cio.atomic_write_csv(tmp_path / "x.csv", header, cols)
    assert path.read_bytes() == _repr_csv(header, cols)
    inside = [np.linspace(0.001, 3, 5000), np.full(5000, -0.0)]     # no value outside the range
    assert cio.atomic_write_csv(tmp_path / "y.csv", ["p", "q"], inside).read_bytes() == \
        _repr_csv(["p", "q"], inside)
    sparse = [np.linspace(0.5, 3, 5000), np.linspace(-2, -1, 5000), np.linspace(1, 9, 5000)]
    for row, col, v in ((0, 0, 1e-7), (17, 2, 1e20), (17, 0, -3e-9), (4095, 1, np.nan),
                        (4096, 1, np.inf), (4999, 2, 0.0), (4999, 0, 5e-324)):
        sparse[col][row] = v         # a few rows of a run's block hold a value outside
    assert cio.atomic_write_csv(tmp_path / "w.csv", ["u", "v", "w"], sparse).read_bytes() == \
        _repr_csv(["u", "v", "w"], sparse)
    one = [np.array([1e-7, 2.5, np.nan])]
    assert cio.atomic_write_csv(tmp_path / "z.csv", ["s"], one).read_bytes() == b"s\n1e-07\n2.5\nnan\n"
