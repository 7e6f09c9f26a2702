"""Result-file helpers (nwmr_cosim.io): JSON cleaning, TOML errors, atomic writes."""

import json
import math

import numpy as np
import pytest

from nwmr_cosim.errors import UserError
from nwmr_cosim.io import atomic_write_json, json_safe, read_toml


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


def test_atomic_write_leaves_no_partial_file(tmp_path):
    target = tmp_path / "m.json"
    atomic_write_json(target, {"a": 1})
    with pytest.raises(Exception):
        atomic_write_json(target, {"bad": object()})      # not serialisable: fails mid-way
    assert json.loads(target.read_text()) == {"a": 1}      # the old file stands
    assert [p.name for p in tmp_path.iterdir()] == ["m.json"]   # no temporary left behind
