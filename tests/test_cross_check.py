"""`nwmr-cosim cross-check -o DIR` (nwmr_cosim.sim.cross_check, issue 26 item 6): the native
exports in the Modelica FMI cross-check repository's layout.

- fmpy's own checker of a vendor repository (fmpy.cross_check.validate_vendor_repo.validate_repo)
  reports no problem; it reads FMI 1.0/2.0 and the x86/Windows/macOS platform names only, so every
  other model folder (FMI 3.0, aarch64) gets its per-model check (validate_test_fmu) directly;
- every platform the FMUs hold has its folder, each with the same FMU and reference;
- fmpy, run as fmpy.cross_check runs a test FMU (the _in.csv as input, the _ref.opt's step and
  stop time, the _ref.csv's columns), reproduces each _ref.csv within the cross-check rules
  (fmpy.cross_check.validate_result) on x86_64 Linux, and in fact to 1e-9 (the plant, the
  controller against the Python controller, the reference against laws.trajectories, the loop
  against the project's master). The project's tests use no other importer with an input file
  (tests/importer_runs.py: fmpy, libcosim, ecos without inputs; no fmusim), so fmpy is the one.
"""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = [pytest.mark.slow, pytest.mark.exhaustive]     # a 10 s run and 8 exports (~1.5 min)


def platforms():
    """Every platform whose compiler is here (the suite's default is the host's only)."""
    import shutil

    from fmu_build.build import PLATFORMS, compiler_for
    return [p.name for p in PLATFORMS if shutil.which(compiler_for(p))]


@pytest.fixture(scope="module")
def repo(tmp_path_factory):
    from nwmr_cosim.sim.cross_check import cross_check
    return cross_check(tmp_path_factory.mktemp("xc") / "repo", platforms=platforms())


def model_dirs(repo):
    return sorted(p.parent for p in Path(repo, "fmus").rglob("*.fmu"))


def test_validate_repo_finds_no_problem(repo):
    from fmpy.cross_check.validate_vendor_repo import validate_repo, validate_test_fmu
    fmu_count, result_count, problems = validate_repo(str(repo))
    assert problems == [] and result_count == 0
    here = platforms()
    # it counts every model folder, and checks those of FMI 2.0 in linux64 and win64
    assert fmu_count == len(model_dirs(repo)) == 4 * 2 * len(here)
    others = [d for d in model_dirs(repo) if d.parts[-6] != "2.0" or d.parts[-4] == "aarch64-linux"]
    assert len(others) == 4 * len(here) + 4 * ("aarch64-linux" in here)   # FMI 3.0; FMI 2.0 aarch64
    for d in others:
        assert validate_test_fmu(str(d)) == [], d


def test_layout_has_every_platform_the_fmus_hold(repo):
    import zipfile

    from nwmr_cosim.core.version import __version__
    dirs = model_dirs(repo)
    by_model = {}
    for d in dirs:
        version, kind, platform, tool, tool_version, model = d.parts[-6:]
        assert (kind, tool, tool_version) == ("cs", "nwmr-cosim", __version__)
        by_model.setdefault((version, model), set()).add(platform)
        files = {p.name for p in d.iterdir()}
        assert {f"{model}.fmu", f"{model}_ref.csv", f"{model}_ref.opt", "ReadMe.txt"} <= files
        assert (f"{model}_in.csv" in files) == (model in ("NWMRPlant", "NWMR_AFNTSMDC"))
        with zipfile.ZipFile(d / f"{model}.fmu") as z:
            held = {n.split("/")[1] for n in z.namelist() if n.startswith("binaries/") and n.count("/") == 2}
        assert platform in held
    for (version, model), platforms in by_model.items():
        d = next(x for x in dirs if x.parts[-6] == version and x.name == model)
        with zipfile.ZipFile(d / f"{model}.fmu") as z:
            held = {n.split("/")[1] for n in z.namelist() if n.startswith("binaries/") and n.count("/") == 2}
        assert platforms == held, (version, model)
        refs = {(x / f"{model}_ref.csv").read_bytes() for x in dirs if x.parts[-6] == version and x.name == model}
        assert len(refs) == 1
    assert len(by_model) == 8


def simulate_like_fmpy_cross_check(d):
    """fmpy.cross_check's simulate() on one model folder: (result, reference, opts)."""
    import fmpy
    from fmpy.cross_check.validate_vendor_repo import read_csv
    from fmpy.util import read_csv as read_input, read_ref_opt_file
    model = d.name
    opts = read_ref_opt_file(str(d / f"{model}_ref.opt"))
    reference = read_csv(str(d / f"{model}_ref.csv"))
    inp = d / f"{model}_in.csv"
    result = fmpy.simulate_fmu(str(d / f"{model}.fmu"), validate=False, step_size=opts["StepSize"],
                               stop_time=opts["StopTime"], input=read_input(str(inp)) if inp.exists() else None,
                               output=list(reference.dtype.names[1:]))
    return result, reference, opts


def test_fmpy_reproduces_each_reference(repo):
    from fmpy.cross_check import validate_result
    checked = 0
    for d in model_dirs(repo):
        if d.parts[-4] not in ("linux64", "x86_64-linux"):
            continue
        result, reference, opts = simulate_like_fmpy_cross_check(d)
        assert len(result) == len(reference) == 1000      # 9.99 s at the period
        assert np.array_equal(result["time"], reference["time"])
        for name in reference.dtype.names[1:]:
            scale = max(np.max(np.abs(reference[name])), 1e-300)
            err = np.abs(result[name] - reference[name])
            assert np.max(err) <= 1e-9 * scale, (d, name, int(np.argmax(err)), float(np.max(err)))
        assert validate_result(result=result, reference=reference, t_start=opts["StartTime"],
                               t_stop=opts["StopTime"]) is None, d
        checked += 1
    assert checked == 8


def test_cli_refuses_an_existing_folder(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep").write_text("a result")
    res = subprocess.run([sys.executable, "-m", "nwmr_cosim.cli", "cross-check", "-o", str(tmp_path / "x")],
                         capture_output=True, text=True, timeout=120,
                         env=dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1])))
    assert res.returncode == 2, res.stderr
    assert res.stderr.count("\n") == 1 and "exists and is not an empty folder" in res.stderr
    assert (tmp_path / "x" / "keep").read_text() == "a result"
