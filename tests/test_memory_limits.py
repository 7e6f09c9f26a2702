"""Issue 21 item 4: in-range input never exhausts memory. A run longer than MAX_STEPS steps is
refused when the scenario is read, with its estimated size and the limit; a CSV is written in
blocks of rows (its writer's memory does not grow with the rows); a sweep's samples are
iterated lazily (its memory does not grow with --samples)."""

import os
import resource
import subprocess
import sys
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from nwmr_cosim.core.errors import UserError
from nwmr_cosim.core.io import atomic_write_csv
from nwmr_cosim.scenario.scenario import Scenario, builtin

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("duration,step,steps", [(3600, 1e-4, 36000000), (100.0002, 1e-4, 1000002),
                                                  (3600, 0.001, 3600000)])
def test_a_run_beyond_the_step_limit_is_refused_when_read(duration, step, steps):
    sc = Scenario(name="long", duration=duration, step=step, controllers=["CKC"])
    with pytest.raises(UserError) as e:
        sc.validate()
    msg = str(e.value)
    assert "\n" not in msg and f"is {steps} steps per run" in msg
    assert "GB of memory" in msg and "GB CSV per controller" in msg
    assert "allowed: at most 1000000 steps per run" in msg
    # the same rule for --duration on a scenario of that step
    base = Scenario(name="s", duration=1.0, step=step, controllers=["CKC"]).validate()
    with pytest.raises(UserError, match=f"^duration = {duration:g} s at step = {step:g} s is {steps} steps"):
        base.with_duration(duration)          # from Python: the parameter's name
    with pytest.raises(UserError, match=f"--duration = {duration:g} s at step = {step:g} s is {steps} steps"):
        base.with_duration(duration, key="--duration")      # what the CLI names


def test_the_longest_runs_allowed_stay_allowed():
    """The limit refuses nothing the paper, claims or a 3600 s run at the paper's step need."""
    assert Scenario(name="a", duration=3600, step=0.01, controllers=["CKC"]).validate().n_steps == 360000
    assert Scenario(name="b", duration=100, step=1e-4, controllers=["CKC"]).validate().n_steps == 1000000
    assert builtin("offset").with_duration(3600).n_steps == 360000
    assert Scenario(name="c", duration=20, step=1e-4, controllers=["CKC"]).validate().n_steps == 200000


def test_the_cli_refuses_the_reported_run_at_once(tmp_path):
    """`run` with duration = 3600, step = 1e-4: exit 2 and one line, under a 2 GB address-space
    limit (it grew to 6 GB and ended in a MemoryError traceback), and no output folder."""
    sc = tmp_path / "long.toml"
    sc.write_text('name = "long"\nduration = 3600\nstep = 1e-4\ncontrollers = ["CKC"]\n')

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    r = subprocess.run([sys.executable, "-m", "nwmr_cosim.cli", "run", str(sc), "-o",
                        str(tmp_path / "out"), "--no-plots"], capture_output=True, text=True,
                       env=env, preexec_fn=limit, timeout=300, check=False)
    assert r.returncode == 2, r.stderr[-2000:]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "36000000 steps per run" in lines[0] and "Traceback" not in r.stderr
    assert not (tmp_path / "out").exists()


def _csv_peak(path, rows, ncols=20):
    cols = [np.linspace(0.1, 1.0, rows) * (k + 1) / 3.0 for k in range(ncols)]
    tracemalloc.start()
    try:
        atomic_write_csv(path, [f"c{k}" for k in range(ncols)], cols)
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.mark.slow
def test_the_csv_writer_does_not_hold_the_whole_text(tmp_path):
    """Peak memory of writing 4x the rows is about the same (the rows go out in blocks); it
    was ~4.6 kB per row of a run's 46 columns, all of it at once."""
    small = _csv_peak(tmp_path / "a.csv", 8000)
    large = _csv_peak(tmp_path / "b.csv", 32000)
    assert large < 1.3 * small + (1 << 20), (small, large)
    # and the file is every row, lossless
    text = (tmp_path / "b.csv").read_text().splitlines()
    assert len(text) == 32001 and float(text[-1].split(",")[0]) == 1.0 / 3.0


def _sweep_peak(out, samples):
    from nwmr_cosim.montecarlo.config import config_from_dict
    from nwmr_cosim.montecarlo.execute import run_sweep
    cfg = config_from_dict({
        "base": "offset", "samples": samples, "seed": 1, "controllers": ["CKC"],
        "scenario": {"duration": 0.05, "metrics": {"window": [0.0, 0.05]}},
        "distributions": [{"key": "plant.dm", "dist": "uniform", "low": 0.0, "high": 1.0,
                           "unit": "kg"}]})
    tracemalloc.start()
    try:
        run_sweep(cfg, out, workers=0, progress=False, stop_after=1,
                  summary=False)
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_a_sweep_does_not_hold_a_list_of_its_samples(tmp_path):
    """1e6 samples take no more memory than 10 before the first one runs (a list of
    (sample, done) pairs took ~100 bytes each: 100 MB here, 11 GB at the allowed 1e8)."""
    _sweep_peak(tmp_path / "0", 10)               # first use: the FMU, imports
    few = _sweep_peak(tmp_path / "1", 10)
    many = _sweep_peak(tmp_path / "2", 10**6)
    assert many < few + (4 << 20), (few, many)
