"""The result stores are read strictly (issue 28, items 4 and 5, "Stores are read strictly"):
results.csv and runs.jsonl read back exactly what their writers wrote, hostile strings
included, and a duplicated key, a value that does not read back as it stands or a record the
writer could not have written is refused with the file, line and reason."""

import json
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nwmr_cosim.claims.run_records import RunStore
from nwmr_cosim.core.errors import UserError
from nwmr_cosim.laws.metrics import METRICS
from nwmr_cosim.montecarlo.config import config_from_dict
from nwmr_cosim.montecarlo.result_store import (
    ResultWriter,
    read_results,
    results_header,
    row_values,
)

# hostile text: every code point but the surrogates (which UTF-8 cannot hold), line breaks of
# every other kind (\f \v \x1c-\x1e \x85 \u2028 \u2029), quotes, commas, NUL; \n and \r
# are never written into a cell (one row is one line: test_a_cell_with_a_newline_...)
CHARS = st.characters(exclude_categories=("Cs",), exclude_characters="\n\r")
TEXT = st.text(CHARS, max_size=40)
ANY_TEXT = st.text(st.characters(exclude_categories=("Cs",)), max_size=40)   # JSON escapes all
HOSTILE = ["a\fb", "a\vb", "a\x85b", "a\u2028b", "a\u2029b", "a\x1cb",
           '"', '","', "a,b", " 1_0.5 ", "\x00", "", "\ufeffx", "1.5"]


def _cfg(values=("both",), samples=3):
    return config_from_dict({
        "base": "disturbance", "controllers": ["CKC", "AFNTSMDC"], "samples": samples, "seed": 1,
        "distributions": [
            {"key": "disturbances[0].channel", "dist": "choice", "values": list(values),
             "unit": "1"},
            {"key": "plant.dm", "dist": "uniform", "low": 0.0, "high": 4.0, "unit": "kg"}]})


def _ok_row(controller, **kw):
    row = {"controller": controller, "status": "ok", "fail_time": None, "reason": "",
           "wall_time": 0.25, **{m: 0.125 for m in METRICS}}
    row.update(kw)
    return row


def _write(path, cfg, rows):
    """rows: [(sample, values, row, provenance)] through the writer the sweep uses."""
    w = ResultWriter(path, results_header(cfg), fresh=True)
    for sample, values, row, prov in rows:
        w.write(row_values(cfg, sample, values, row, prov))
    w.close()


# -- everything the writer writes reads back identically ----------------------------------------

@settings(max_examples=60, derandomize=True, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(reason=TEXT, provenance=TEXT, dm=st.floats(0.0, 4.0, allow_subnormal=True),
       channel=st.text(st.characters(exclude_categories=("Cs",)), min_size=1, max_size=30))
def test_results_csv_round_trip_of_hostile_strings(tmp_path_factory, reason, provenance, dm,
                                                   channel):
    # a failed row's reason and a row's provenance are free text: any string comes back
    values = ["both", channel]
    try:
        cfg = _cfg(values)
    except UserError as exc:          # refused at load: a line break, a number's text, ...
        assert "\n" not in str(exc) and "values[1]" in str(exc)
        cfg, values = _cfg(), ["both"]
        channel = "both"
    path = tmp_path_factory.mktemp("rt") / "results.csv"
    failed = {"controller": "CKC", "status": "failed", "fail_time": 0.5,
              "reason": reason or "x", "wall_time": 0.1, **{m: None for m in METRICS}}
    written = [(0, {"disturbances[0].channel": channel, "plant.dm": dm}, failed, provenance),
               (0, {"disturbances[0].channel": channel, "plant.dm": dm},
                _ok_row("AFNTSMDC", x_e_rms=dm), provenance)]
    _write(path, cfg, written)
    rows, ignored = read_results(path, cfg=cfg)
    assert ignored == 0 and len(rows) == 2
    for (sample, vals, row, prov), got in zip(written, rows):
        assert got["sample"] == sample and got["provenance"] == prov
        assert got["disturbances[0].channel"] == vals["disturbances[0].channel"]
        assert type(got["plant.dm"]) is float and got["plant.dm"] == dm
        for k in ("controller", "status", "reason", "fail_time", "wall_time", *METRICS):
            assert got[k] == row[k], k


@pytest.mark.parametrize("text", HOSTILE)
def test_results_csv_round_trip_of_each_line_break(tmp_path, text):
    # before: str.splitlines broke the row at \f, \x85, \u2028 ... ("line 3 has 4 fields")
    cfg = _cfg()
    path = tmp_path / "results.csv"
    failed = {"controller": "CKC", "status": "failed", "fail_time": None, "reason": text or "r",
              "wall_time": None, **{m: None for m in METRICS}}
    _write(path, cfg, [(0, {"disturbances[0].channel": "both", "plant.dm": 1.0}, failed, text),
                       (1, {"disturbances[0].channel": "both", "plant.dm": 2.0},
                        _ok_row("CKC"), text)])
    rows, _ = read_results(path, cfg=cfg)
    assert [r["reason"] for r in rows] == [text or "r", ""]
    assert [r["provenance"] for r in rows] == [text, text]
    assert [r["sample"] for r in rows] == [0, 1]


@pytest.mark.parametrize("text", ["a\nb", "a\rb", "a\fb", "a\x85b", "a\u2028b", "a\u2029b",
                                  "a\tb", "a\x1eb", "", "1.5", "true", "nan", "1_0"])
def test_a_choice_string_that_would_not_read_back_is_refused_at_load(text):
    # before: the sweep ran every sample, then refused its own results.csv for ever
    with pytest.raises(UserError) as e:
        _cfg(["both", text])
    msg = str(e.value)
    assert "values[1]" in msg and "\n" not in msg and "allowed" in msg, msg


@pytest.mark.parametrize("text", ["a\nb", "a\rb", "\r\n"])
def test_a_cell_with_a_newline_is_never_written(tmp_path, text):
    # one row is one line, so a truncated write is always the last line alone
    cfg = _cfg()
    path = tmp_path / "results.csv"
    _write(path, cfg, [])
    before = path.read_bytes()
    w = ResultWriter(path, results_header(cfg), fresh=False)
    with pytest.raises(ValueError, match="line break"):
        w.write(row_values(cfg, 0, {"disturbances[0].channel": "both", "plant.dm": 1.0},
                           _ok_row("CKC"), text))
    w.close()
    assert path.read_bytes() == before


def test_a_truncated_last_row_with_an_open_quote_is_cut_off(tmp_path):
    cfg = _cfg()
    path = tmp_path / "results.csv"
    v = {"disturbances[0].channel": "both", "plant.dm": 1.0}
    _write(path, cfg, [(0, v, _ok_row("CKC"), 'p,"q')])
    whole = path.read_bytes()
    path.write_bytes(whole + whole.splitlines(keepends=True)[1][:-3])   # ends inside "p,""q"
    rows, ignored = read_results(path, cfg=cfg, repair=True)
    assert ignored == 1 and len(rows) == 1 and rows[0]["provenance"] == 'p,"q'
    assert path.read_bytes() == whole


# -- refused: duplicated key, a value that does not read back, an impossible row ----------------

def _store(tmp_path):
    cfg = _cfg()
    path = tmp_path / "results.csv"
    v = {"disturbances[0].channel": "both", "plant.dm": 1.0}
    _write(path, cfg, [(0, v, _ok_row("CKC"), "P"), (0, v, _ok_row("AFNTSMDC"), "P"),
                       (1, v, _ok_row("CKC"), "P")])
    return cfg, path


def _damage(path, line, old, new):
    lines = path.read_text().splitlines(keepends=True)
    assert old in lines[line - 1]
    lines[line - 1] = lines[line - 1].replace(old, new, 1)
    path.write_text("".join(lines))


@pytest.mark.parametrize("damage,line,needle", [
    # a duplicated (sample, controller): before, the first copy won and the genuine row went
    (lambda p: p.write_text(p.read_text() + p.read_text().splitlines(keepends=True)[1]), 5,
     "sample 0, controller CKC is recorded twice (first on line 2)"),
    # before: float(" 1_0.5 ") = 10.5 was accepted
    (lambda p: _damage(p, 3, ",0.25,", ", 1_0.5 ,"), 3, "wall_time = ' 1_0.5 '"),
    (lambda p: _damage(p, 3, ",0.25,", ",2.5e-1,"), 3, "wall_time = '2.5e-1'"),
    (lambda p: _damage(p, 3, ",0.25,", ",1,"), 3, "wall_time = '1'"),
    (lambda p: _damage(p, 2, ",1.0,", ",1.00,"), 2, "plant.dm = '1.00'"),
    (lambda p: _damage(p, 2, ",1.0,", ",01,"), 2, "plant.dm = '01'"),
    (lambda p: _damage(p, 2, "both", '"both"'), 2, "not written as this program writes a row"),
    (lambda p: _damage(p, 2, "\n", "\r\n"), 2, "not written as this program writes a row"),
    (lambda p: _damage(p, 4, ",,P", ",oops,P"), 4, "status ok with reason = 'oops'"),
    (lambda p: _damage(p, 4, ",ok,", ",failed,"), 4, "status failed without a reason"),
    (lambda p: p.write_bytes(p.read_bytes().replace(b"both", b"b\xffh", 1)), 2,
     "not UTF-8 text"),
    (lambda p: _damage(p, 2, ",P\n", ',"P\n'), 2, "not a CSV record"),
])
def test_a_results_csv_the_writer_could_not_have_written_is_refused(tmp_path, damage, line,
                                                                     needle):
    cfg, path = _store(tmp_path)
    damage(path)
    before = path.read_bytes()
    with pytest.raises(UserError) as e:
        read_results(path, cfg=cfg, repair=True)
    msg = str(e.value)
    assert f"results.csv' line {line}: " in msg and needle in msg and "damaged" in msg, msg
    assert "\n" not in msg
    assert path.read_bytes() == before


def test_a_duplicated_row_is_refused_by_resume(tmp_path):
    from nwmr_cosim.montecarlo.result_store import open_store, output_lock
    cfg = _cfg()
    out = tmp_path / "s"
    out.mkdir()
    with output_lock(out):
        open_store(out, cfg, resume=False)
    v = {"disturbances[0].channel": "both", "plant.dm": 1.0}
    _write(out / "results.csv", cfg, [(0, v, _ok_row("CKC", x_e_rms=0.5), None),
                                      (0, v, _ok_row("CKC", x_e_rms=0.01), None)])
    with output_lock(out), pytest.raises(UserError, match="line 3: sample 0, controller CKC is "
                                                           "recorded twice"):
        open_store(out, cfg, resume=True)


# -- runs.jsonl ---------------------------------------------------------------------------------

def _record(key, **kw):
    block = {c: {"rms": 0.1, "max": 0.2, "settling_time": None} for c in ("x_e", "y_e", "phi_e")}
    rec = {"key": key, "schema": 2, "experiment": "offset", "controller": "CKC", "period": 0.01,
           "varrho": None, "sensing": "ideal", "status": "ok", "fail_time": None,
           "fail_reason": None, "metrics": block, "wall_time_s": 0.5, "cpu_time_s": 0.25,
           "n_steps": 10, "settling_by_band": {"1": {"x_e": 1.0, "y_e": None, "phi_e": 2.0}},
           "provenance": "P"}
    rec.update(kw)
    return rec


@settings(max_examples=60, derandomize=True, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(reason=ANY_TEXT, key=ANY_TEXT.filter(bool), prov=ANY_TEXT,
       x=st.floats(0.0, 1e300, allow_nan=False, allow_infinity=False))
def test_runs_jsonl_round_trip_of_hostile_strings(tmp_path_factory, reason, key, prov, x):
    path = tmp_path_factory.mktemp("rj") / "runs.jsonl"
    recs = [_record(key, status="failed", fail_time=x, fail_reason=reason, provenance=prov),
            _record(key + "2", wall_time_s=x, provenance=prov)]
    store = RunStore(path)
    for r in recs:
        store.append(r)
    store.close()
    got = RunStore(path).load()
    assert got == {r["key"]: r for r in recs}
    assert all(type(got[r["key"]]["wall_time_s"]) is type(r["wall_time_s"]) for r in recs)


def _jsonl(tmp_path, lines):
    path = tmp_path / "runs.jsonl"
    path.write_bytes(b"".join(lines))
    return path


def _line(rec):
    return (json.dumps(rec, sort_keys=True) + "\n").encode()


@pytest.mark.parametrize("lines,line,needle", [
    # a duplicated key: before, the first copy won
    ([_line(_record("k")), _line(_record("j")), _line(_record("k", wall_time_s=9.0))], 3,
     "key k is recorded twice (first on line 1)"),
    ([_line(_record("k")).replace(b'"wall_time_s": 0.5', b'"wall_time_s": 5e-1')], 1,
     "not written as this program writes a record"),
    ([_line(_record("k")).replace(b'"n_steps": 10', b'"n_steps": 10, "n_steps": 11')], 1,
     "the name 'n_steps' is given twice"),
    ([_line(_record("k")).replace(b'"wall_time_s": 0.5', b'"wall_time_s": NaN')], 1,
     "NaN is not a JSON number"),
    ([_line(_record("k")).replace(b", ", b",")], 1, "not written as this program writes"),
    ([_line(_record("k")).replace(b'"offset"', b'"off\xffset"')], 1, "not UTF-8 text"),
    ([_line(_record("k", extra=1))], 1, "extra is not a field of a run record"),
    ([_line(_record("k", fail_reason="boom"))], 1, "status ok with a fail_time or fail_reason"),
    ([_line(_record("k", status="failed"))], 1, "status failed without a fail_reason"),
])
def test_a_runs_jsonl_the_writer_could_not_have_written_is_refused(tmp_path, lines, line, needle):
    path = _jsonl(tmp_path, lines)
    with pytest.raises(UserError) as e:
        RunStore(path).load()
    msg = str(e.value)
    assert f"runs.jsonl' line {line}" in msg and needle in msg and "damaged" in msg, msg
    assert "\n" not in msg


def test_a_key_of_another_schema_may_be_recorded_again():
    # a record of an older schema is kept, not read: its key is run again and appended
    import tempfile
    from pathlib import Path
    with tempfile.TemporaryDirectory() as d:
        old = dict(_record("k"), schema=1)
        path = _jsonl(Path(d), [_line(old), _line(_record("k"))])
        assert RunStore(path).load() == {"k": _record("k")}


def test_finite_floats_keep_their_type_and_value(tmp_path):
    # the strict number parser accepts exactly what repr(float) writes
    from nwmr_cosim.montecarlo.result_store import _number
    for x in (0.0, -0.0, 5e-324, 1e300, 0.1, 1 / 3, 123456789.0, 1e16):
        assert _number(repr(x)) == x and math.copysign(1, _number(repr(x))) == math.copysign(1, x)
    for s in (" 1", "1_0.5", "+1.0", "1e3", "0x10", "1.", ".5", "1.50", "-0", "00", "inf ", "Infinity"):
        assert _number(s) is None, s
