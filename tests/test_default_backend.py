"""sweep and claims without --backend (issue 29, item 5): native where a C compiler is, python
with one line where none is or the native FMUs cannot be built; a resume keeps the backend the
directory was made with, so no results of two backends are ever mixed."""

import json

import pytest

from nwmr_cosim.claims import map as claims_map_mod
from nwmr_cosim.core.errors import NativeBuildError
from nwmr_cosim.montecarlo import execute
from nwmr_cosim.montecarlo.result_store import recorded_backend
from nwmr_cosim.montecarlo.sweep import load_config, read_results, run_sweep
from nwmr_cosim.sim import native_controllers
from sweep_configs import sweep_toml, without_wall_time as _key

CONFIG = sweep_toml(samples=4, seed=3, controllers=('CKC',), duration=0.3)


@pytest.fixture
def cfg_path(tmp_path):
    p = tmp_path / "sweep.toml"
    p.write_text(CONFIG)
    return p


def test_the_default_is_native_with_a_compiler_and_python_with_one_line_without(monkeypatch, capsys):
    monkeypatch.setattr(native_controllers.shutil, "which", lambda name: "/usr/bin/gcc")
    assert native_controllers.default_backend("sweep") == "native"
    assert capsys.readouterr().err == ""
    monkeypatch.setattr(native_controllers.shutil, "which", lambda name: None)
    assert native_controllers.default_backend("sweep") == "python"
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no C compiler" in err and err.startswith("sweep: ")


def test_a_config_without_backend_is_chosen_at_run_time(cfg_path, tmp_path, monkeypatch, capsys):
    cfg = load_config(cfg_path)
    assert not cfg.backend_given
    monkeypatch.setattr(native_controllers.shutil, "which", lambda name: None)
    out = run_sweep(cfg, tmp_path / "o", scheduler="sequential", progress=False, figures=False)
    assert out.backend == "python" and recorded_backend(tmp_path / "o") == "python"
    assert "no C compiler" in capsys.readouterr().err


def test_a_failed_native_build_falls_back_with_one_line(cfg_path, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(native_controllers.shutil, "which", lambda name: "/usr/bin/gcc")

    def no_build(*a, **k):
        raise NativeBuildError("--backend native: the FMU cannot be built into /x: gcc failed")
    monkeypatch.setattr(execute, "prepare", no_build)
    out = run_sweep(load_config(cfg_path), tmp_path / "o", scheduler="sequential", progress=False,
                    figures=False)
    assert out.backend == "python" and out.runs_this_call == 4
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot be built" in err
    # an explicit --backend native is not rescued: its failure is the user's answer
    with pytest.raises(NativeBuildError):
        run_sweep(load_config(cfg_path, backend="native"), tmp_path / "p", scheduler="sequential",
                  progress=False, figures=False)


def test_a_resume_without_backend_keeps_the_sweeps_backend(cfg_path, tmp_path):
    out = tmp_path / "o"
    run_sweep(load_config(cfg_path, backend="python"), out, scheduler="sequential", progress=False,
              figures=False, stop_after=2)
    ident = json.loads((out / execute.CONFIG_FILE).read_text())
    resumed = run_sweep(load_config(cfg_path), out, scheduler="sequential", resume=True, progress=False,
                        figures=False)
    assert resumed.backend == "python" and resumed.runs_this_call == 2
    assert json.loads((out / execute.CONFIG_FILE).read_text()) == ident      # the same sweep
    clean = tmp_path / "clean"
    run_sweep(load_config(cfg_path, backend="python"), clean, scheduler="sequential", progress=False,
              figures=False)
    assert _key(read_results(out / "results.csv")[0]) == _key(read_results(clean / "results.csv")[0])


def test_a_claims_resume_without_backend_keeps_the_maps_backend(tmp_path, monkeypatch):
    small = dict(periods=(0.01,), varrho=(0.1,), sensing=("exact",))
    grid = claims_map_mod.ClaimsGrid(**small)
    out = tmp_path / "c"
    claims_map_mod.run_claims(grid, out, workers=0, progress=False, figures=False, stop_after=1)
    assert claims_map_mod.recorded_backend(grid, out) == "python"
    assert claims_map_mod.recorded_backend(grid, tmp_path / "none") is None
    seen = []
    monkeypatch.setattr(claims_map_mod, "run_claims", lambda g, *a, **k: seen.append((g.backend, k["auto"])))
    monkeypatch.setattr(native_controllers.shutil, "which", lambda name: "/usr/bin/gcc")
    claims_map_mod.claims_map(out, resume=True, workers=0, **small)
    claims_map_mod.claims_map(tmp_path / "fresh", workers=0, **small)
    claims_map_mod.claims_map(tmp_path / "fresh", workers=0, backend="python", **small)
    assert seen == [("python", True), ("native", True), ("python", False)]
