"""Every FMI tool that installs here (PyPI, Debian) runs every exported FMU and SSP, FMI 2.0 and
3.0: fmpy, libcosim (libcosimpy), ecos (ecospy, needs Debian libtbb12) and the checker of
fmu-manipulation-toolbox (``fmutool -check``). Each run is compared with the project's own
loop in the tool's mode:

- an FMU alone (tests/importer_runs.py: constant inputs, 2 s): the project's driver
  (nwmr_cosim.fmi.instance) at the tool's communication points (fmpy and ecos n h, libcosim
  integer nanoseconds). Measured: bit-identical (0.0) in every output, every FMU;
- an SSP: ``sim.delayed.delayed_loop`` with the master's coupling, over the 20 s experiment: fmpy ->
  "fmpy" (connections start at 0), libcosim -> "libcosim" (initial outputs exchanged,
  nanosecond clock), ecos -> "container" (initial outputs exchanged, t_n = n h). Measured:
  bit-identical (0.0) in x, y, phi, v, omega.

The results are the table CELLS; docs/export.md shows the same table (test_docs_table), so a
cell that stops being true fails here. What a tool cannot load is asserted as refused.
A tool whose package or system library is missing skips with a one-line reason.
"""

import csv
import subprocess
import zipfile
from xml.etree import ElementTree as ET

import numpy as np
import pytest

import importer_runs as R
from nwmr_cosim.core.errors import FMUError

SIGNALS = ("x", "y", "phi", "v", "omega")
MODE = {"fmpy": "fmpy", "libcosim": "libcosim", "ecos": "container"}   # delayed_loop coupling
ROWS = [("plant", "plant (NWMRPlant)"),
        ("controller", "controllers CKC, RSMKC, CSMDC, AFNTSMDC"),
        ("user-controller", "user controller (examples/kanayama_torque.py)"),
        ("reference", "references circle, line, figure_eight"),
        ("disturbance", "disturbance source (NWMRDisturbance)"),
        ("ssp:offset", "SSP `export-ssp offset`"),
        ("ssp:disturbance", "SSP `export-ssp disturbance`")]
COLUMNS = [(t, v) for t in ("fmpy", "libcosim", "ecos", "fmutool") for v in (2, 3)]
EQUAL, PASS = "= (0)", "pass"
REFUSED_LIBCOSIM = "not loaded (FMI 1/2 only)"
REFUSED_FMPY_SSP = "not loaded (FMI 1/2 only)"
PASS_SSP = "pass (its FMUs)"


def _cell(row, tool, version):
    ssp = row.startswith("ssp:")
    if tool == "fmutool":
        return PASS_SSP if ssp else PASS
    if tool == "libcosim" and version == 3:
        return REFUSED_LIBCOSIM
    if tool == "fmpy" and version == 3 and ssp:
        return REFUSED_FMPY_SSP
    return EQUAL


CELLS = {(row, t, v): _cell(row, t, v) for row, _ in ROWS for t, v in COLUMNS}


def table():
    """The tool x artefact table of docs/export.md, as Markdown."""
    head = "| artefact | " + " | ".join(f"{t} FMI {v}" for t, v in COLUMNS) + " |"
    lines = [head, "|" + " --- |" * (len(COLUMNS) + 1)]
    for row, label in ROWS:
        lines.append(f"| {label} | " + " | ".join(CELLS[row, t, v] for t, v in COLUMNS) + " |")
    return "\n".join(lines)


def _row(a):
    return f"ssp:{a.name}" if a.kind == "ssp" else a.kind


def _need(tool):
    if tool == "libcosim":
        pytest.importorskip("libcosimpy", reason="libcosimpy not installed (pip install libcosimpy)")
    elif tool == "ecos":
        from nwmr_cosim.export.ssp_ecos import ecos_unavailable
        reason = ecos_unavailable()
        if reason:
            pytest.skip(reason)
    elif tool == "fmutool":
        pytest.importorskip("fmu_manipulation_toolbox",
                            reason="fmu-manipulation-toolbox not installed (pip install fmu-manipulation-toolbox)")


def test_a_missing_ecos_library_is_one_line(monkeypatch):
    """Without libtbb12 (or ecospy) the ecos tests skip with this reason, and the runner raises it."""
    import builtins
    import sys
    from nwmr_cosim.core.errors import EnvironmentFailure
    from nwmr_cosim.export.ssp_ecos import ecos_unavailable, run_ssp_ecos
    real = builtins.__import__

    def no_tbb(name, *args, **kw):
        if name == "ecospy":
            raise OSError("libtbb.so.12: cannot open shared object file: No such file or directory")
        return real(name, *args, **kw)
    monkeypatch.delitem(sys.modules, "ecospy", raising=False)
    monkeypatch.setattr(builtins, "__import__", no_tbb)
    reason = ecos_unavailable()
    assert reason == ("ecospy cannot load its library (libtbb.so.12: cannot open shared object file: "
                      "No such file or directory); Debian: apt-get install libtbb12")
    with pytest.raises(EnvironmentFailure, match="apt-get install libtbb12"):
        run_ssp_ecos("any.ssp")
    monkeypatch.setattr(builtins, "__import__", real)
    monkeypatch.setitem(sys.modules, "ecospy", None)
    assert ecos_unavailable() == "ecospy is not installed (pip install ecospy)"


def test_docs_table():
    text = (R.ROOT / "docs" / "export.md").read_text()
    assert table() in text, "docs/export.md's importer table differs from tests/test_importers.py:\n" + table()


# ---------------------------------------------------------------------------------------------
# FMUs alone

@pytest.mark.exhaustive
@pytest.mark.slow
@pytest.mark.parametrize("tool", ["fmpy", "libcosim", "ecos"])
def test_every_fmu_in_every_importer(exported, tool):
    _need(tool)
    run = getattr(R, f"run_{tool}")
    seen = 0
    for a in exported:
        if a.kind == "ssp":
            continue
        cell = CELLS[_row(a), tool, a.version]
        if cell == REFUSED_LIBCOSIM:
            with pytest.raises(R.LibcosimRefused):
                run(a.path, a.kind)
            continue
        assert cell == EQUAL
        outs, Y = run(a.path, a.kind)
        outs_p, P = R.run_project(a.path, a.kind, clock_of=tool)
        assert outs == outs_p
        first = 1 if tool == "libcosim" else 0      # libcosim: nothing to read before step 1
        assert np.all(np.isfinite(Y[first:])), a.label
        assert np.any(P[first:] != 0.0), f"{a.label}: every output is 0, the comparison is empty"
        diff = float(np.max(np.abs(Y[first:] - P[first:])))
        assert diff == 0.0, f"{a.label} in {tool}: differs from the project's driver by {diff:.3g}"
        seen += 1
    assert seen == (20 if tool != "libcosim" else 10)


@pytest.mark.exhaustive
@pytest.mark.slow
def test_fmutool_checks_every_fmu_and_every_ssp_member(exported, tmp_path):
    _need("fmutool")
    todo = []
    for a in exported:
        members = R.ssp_members(a.path, tmp_path / a.label.replace(":", "_")).values() if a.kind == "ssp" else [a.path]
        assert members, a.label
        todo += [(a, m) for m in members]
    for (a, m), (passed, text) in zip(todo, R.fmutool_check_all([m for _, m in todo]), strict=True):
        assert passed, f"{a.label} {m.name}:\n{text}"
        assert f"compliant with FMI-{a.version}.0" in text
    assert len(todo) == 20 + 2 * (3 + 4)      # 20 FMUs; SSPs: 3 (offset) and 4 (disturbance) members


@pytest.mark.exhaustive
@pytest.mark.slow
def test_fmutool_check_can_fail(exported, tmp_path):
    """The pass criterion reads fmutool's output: an FMU with two variables of one name fails."""
    _need("fmutool")
    src = next(a for a in exported if a.kind == "reference" and a.version == 2).path
    bad = tmp_path / "dup.fmu"
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(bad, "w") as zo:
        for item in zi.namelist():
            data = zi.read(item)
            if item == "modelDescription.xml":
                data = data.replace(b'name="y_r"', b'name="x_r"', 1)
            zo.writestr(item, data)
    passed, text = R.fmutool_check(bad)
    assert not passed and "used by several variables" in text


# ---------------------------------------------------------------------------------------------
# SSPs

_RUNS = {}


def _ssp_run(tool, a):
    key = (tool, a.label)
    if key not in _RUNS:
        from nwmr_cosim.export.ssp import run_ssp_fmpy, run_ssp_libcosim
        if tool == "ecos":
            from nwmr_cosim.export.ssp_ecos import run_ssp_ecos as f
        else:
            f = {"fmpy": run_ssp_fmpy, "libcosim": run_ssp_libcosim}[tool]
        _RUNS[key] = f(a.path)
    return _RUNS[key]


_LOOPS = {}


def _project_loop(scenario, coupling):
    """sim.delayed.delayed_loop: the project's controller and FMI 2 plant with a master's coupling."""
    if (scenario, coupling) not in _LOOPS:
        from nwmr_cosim.controllers import make_controller
        from nwmr_cosim.scenario.scenario import builtin
        from nwmr_cosim.sim.delayed import delayed_loop
        from nwmr_cosim.laws.trajectories import make_trajectory
        sc = builtin(scenario)
        traj = make_trajectory(sc.trajectory, **sc.trajectory_params)
        ctrl = make_controller("AFNTSMDC", **sc.gains.get("AFNTSMDC", {}))
        _LOOPS[scenario, coupling] = delayed_loop(ctrl, traj, sc.duration, step=sc.step,
                                                  offset=sc.initial_offset, coupling=coupling,
                                                  parameters=dict(sc.plant),
                                                  disturbances=sc.disturbances or None)
    return _LOOPS[scenario, coupling]


@pytest.mark.exhaustive
@pytest.mark.slow
@pytest.mark.parametrize("tool", ["fmpy", "libcosim", "ecos"])
def test_every_ssp_in_every_master(exported, tool):
    _need(tool)
    seen = 0
    for a in exported:
        if a.kind != "ssp":
            continue
        cell = CELLS[_row(a), tool, a.version]
        if cell != EQUAL:
            with pytest.raises(FMUError):
                _ssp_run(tool, a)
            continue
        r = _ssp_run(tool, a)
        ref = _project_loop(a.name, MODE[tool])
        assert len(r.t) == len(ref.t) == 2001
        assert (r.outputs["x"][0], r.outputs["y"][0]) == (-0.1, -0.1), a.label
        for k in SIGNALS:
            diff = float(np.max(np.abs(r.outputs[k] - ref.outputs[k])))
            assert diff == 0.0, f"{a.label} in {tool}: {k} differs from delayed_loop({MODE[tool]!r}) by {diff:.3g}"
        seen += 1
    assert seen == {"fmpy": 2, "libcosim": 2, "ecos": 4}[tool]


@pytest.mark.exhaustive
@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 3])
def test_ecos_offset_run_starts_at_the_offset_and_equals_libcosim(exported, version):
    """The ecos run of `export-ssp offset --controller AFNTSMDC` (FMI 2 and 3) against libcosim's
    (FMI 2: libcosim loads no FMI 3). They differ only by libcosim's clock: it counts integer
    nanoseconds (t_n = n * 1e7 / 1e9), ecos passes t_n = n h; each equals the project's loop
    with its own clock bit for bit (test_every_ssp_in_every_master). Measured over 20 s:
    x 4.4e-10 m, y 3.3e-10 m, phi 1.4e-8 rad (1.0e-9 of |phi| <= 14 rad, which grows with the
    circle), v and omega below 1e-8: the bound is 1e-9 in x, y and 1e-9 relative in phi."""
    _need("ecos")
    _need("libcosim")
    e = _ssp_run("ecos", next(a for a in exported if a.kind == "ssp" and a.name == "offset" and a.version == version))
    lc = _ssp_run("libcosim", next(a for a in exported if a.kind == "ssp" and a.name == "offset" and a.version == 2))
    assert (e.outputs["x"][0], e.outputs["y"][0], e.outputs["phi"][0]) == (-0.1, -0.1, 0.0)
    assert e.t[-1] == 20.0 and len(e.t) == len(lc.t)
    for k in ("x", "y"):
        assert float(np.max(np.abs(e.outputs[k] - lc.outputs[k]))) < 1e-9, k
    phi = float(np.max(np.abs(e.outputs["phi"] - lc.outputs["phi"])))
    assert phi < 1e-9 * float(np.max(np.abs(lc.outputs["phi"]))), phi
    assert phi > 0.0     # the clocks differ: were this 0, the explanation above would be wrong


@pytest.mark.exhaustive
@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 3])
def test_ecos_command_line_needs_the_parameter_set(exported, tmp_path, version):
    """The command line docs/export.md gives (ecos_command) starts at (-0.1, -0.1) and matches the
    ecospy run to the CSV's 6 decimals; the same command without --parameterSet applies no
    value (the robot starts at the FMU default (0, 0)) though the SSP has one set only."""
    _need("ecos")
    from nwmr_cosim.export.ssp_ecos import ecos_command, ecos_executable
    a = next(a for a in exported if a.kind == "ssp" and a.name == "offset" and a.version == version)
    exe = ecos_executable(tmp_path)
    cmd = ecos_command(a.path, exe)
    assert cmd[-2:] == ["--parameterSet", "offset"]
    api = _ssp_run("ecos", a)

    def run(args, where):
        where.mkdir()
        res = subprocess.run(args, cwd=where, capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stdout + res.stderr
        rows = list(csv.reader(open(where / "offset.csv")))
        head = [c.strip() for c in rows[0]]
        return {k: np.array([float(r[head.index(f"plant::{k}[REAL]")]) for r in rows[1:]])
                for k in ("x", "y", "phi")}
    with_set = run(cmd, tmp_path / "with")
    assert (with_set["x"][0], with_set["y"][0]) == (-0.1, -0.1)
    n = len(with_set["x"])
    assert n >= 1999
    for k in ("x", "y", "phi"):
        assert float(np.max(np.abs(with_set[k] - api.outputs[k][:n]))) <= 5e-7 + 1e-12, k
    without = run(cmd[:-2], tmp_path / "without")
    assert (without["x"][0], without["y"][0]) == (0.0, 0.0)


# ---------------------------------------------------------------------------------------------
# the parameter set

@pytest.mark.exhaustive
@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 3])
def test_ssp_has_one_parameter_set_typed_as_the_fmus_declare(exported, version):
    from fmpy import read_model_description
    from nwmr_cosim.export.ssp import NS, parameter_set_name
    for a in exported:
        if a.kind != "ssp" or a.version != version:
            continue
        assert parameter_set_name(a.path) == a.name
        with zipfile.ZipFile(a.path) as z:
            ssd = ET.fromstring(z.read("SystemStructure.ssd"))
            checked = 0
            for comp in ssd.iter(f"{{{NS['ssd']}}}Component"):
                fmu = z.open(comp.get("source"))
                tmp = R.tmpdir() / "m.fmu"
                tmp.write_bytes(fmu.read())
                md = read_model_description(str(tmp))
                assert md.fmiVersion == f"{version}.0"
                types = {v.name: v.type for v in md.modelVariables}
                for pb in comp.iter(f"{{{NS['ssd']}}}ParameterBinding"):
                    ps = ET.fromstring(z.read(pb.get("source")))
                    assert ps.get("name") == a.name
                    for p in ps.iter(f"{{{NS['ssv']}}}Parameter"):
                        (elem,) = list(p)
                        want = {"Real": "Real", "Float64": "Real", "Integer": "Integer", "Int32": "Integer",
                                "Boolean": "Boolean"}[types[p.get("name")]]
                        assert elem.tag == f"{{{NS['ssv']}}}{want}", (a.label, p.get("name"))
                        checked += 1
            assert checked > 30, a.label


@pytest.mark.exhaustive
@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 3])
def test_ecos_applies_every_bound_value(exported, version, capfd):
    """Every value of the set reaches its FMU in ecos (read back after initialisation), the
    Integer codes included, and ecos reports no variable it could not set (it dropped switching
    and robust_term while the FMI 3 SSP wrote them as Real)."""
    _need("ecos")
    from ecospy import EcosLib, EcosSimulation
    from nwmr_cosim.export.ssp import read_ssv_files
    for a in exported:
        if a.kind != "ssp" or a.version != version:
            continue
        vals, _, h = read_ssv_files(a.path)
        EcosLib.set_log_level("warn")
        sim = EcosSimulation(ssp_path=str(a.path), step_size=h)
        try:
            assert sim.init(parameter_set=a.name)
            n_int = 0
            for comp, d in vals.items():
                for k, v in d.items():
                    if isinstance(v, int):
                        assert sim.get_integer(f"{comp}::{k}") == v, (a.label, comp, k)
                        n_int += 1
                    else:
                        assert sim.get_real(f"{comp}::{k}") == v, (a.label, comp, k)
            assert n_int >= 2         # switching, robust_term
            sim.terminate()
        finally:
            sim.free()
            EcosLib.set_log_level("err")
        out = capfd.readouterr()
        assert "No variable named" not in out.out + out.err, out.out + out.err
