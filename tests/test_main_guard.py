"""Scripts without ``if __name__ == "__main__":`` are safe with a local cluster (issue 27, item 4).

dask starts local workers with multiprocessing's spawn, which re-imports the parent's
``__main__`` in every worker: a script's top level ran again in each of them, and a script that
clears its output folder first deleted the live sweep's folder. The study keeps the script
from its workers (``montecarlo.cluster.script_kept_from_workers``); each test runs a real
script in a subprocess and counts how often its top level ran.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

SMALL_SWEEP = """
base = "offset"
controllers = ["CKC", "AFNTSMDC"]
samples = 3
seed = 7
[scenario]
duration = 1.0
[[distributions]]
key = "plant.dm"
dist = "uniform"
low = 0.0
high = 1.0
unit = "kg"
"""

UNGUARDED = """
import os, shutil, pathlib
import nwmr_cosim as nc
out = pathlib.Path({out!r})
shutil.rmtree(out, ignore_errors=True)        # as the issue's script: a fresh folder each time
with open({log!r}, "a") as fh:                # one line per execution of this top level
    fh.write(f"{{os.getpid()}}\\n")
{call}
print("rows", len((out / "{csv}").read_text().splitlines()) - 1)
"""

GUARDED = """
import os, shutil, pathlib
import nwmr_cosim as nc
out = pathlib.Path({out!r})
with open({log!r}, "a") as fh:
    fh.write(f"{{os.getpid()}}\\n")

def main():
    shutil.rmtree(out, ignore_errors=True)
    {call}
    print("rows", len((out / "{csv}").read_text().splitlines()) - 1)

if __name__ == "__main__":
    main()
"""

SWEEP_CALL = "nc.sweep({cfg!r}, out, workers=2)"
CLAIMS_CALL = ("nc.claims_map(out, periods=[0.01], varrho=[0.1], sensing=['exact'], bands=[1.0], "
               "workers=2)")


def _run(tmp_path, template, call, csv):
    cfg = tmp_path / "small.toml"
    cfg.write_text(SMALL_SWEEP)
    out, log = tmp_path / "out", tmp_path / "toplevel.log"
    script = tmp_path / "study.py"
    script.write_text(textwrap.dedent(template.format(
        out=str(out), log=str(log), csv=csv, call=call.format(cfg=str(cfg)))))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True,
                       text=True, timeout=600)
    return p, log.read_text().split() if log.exists() else []


@pytest.mark.slow
@pytest.mark.parametrize("template", [UNGUARDED, GUARDED], ids=["no guard", "guard"])
def test_sweep_script_runs_its_top_level_once(tmp_path, template):
    p, runs = _run(tmp_path, template, SWEEP_CALL, "results.csv")
    assert p.returncode == 0, p.stderr[-2000:]
    assert runs == runs[:1] and len(runs) == 1, f"the top level ran {len(runs)} times: {runs}"
    assert "rows 6" in p.stdout, p.stdout          # 3 samples x 2 controllers, none lost
    assert "Traceback" not in p.stderr, p.stderr[-2000:]


@pytest.mark.exhaustive
@pytest.mark.slow
@pytest.mark.parametrize("template", [UNGUARDED, GUARDED], ids=["no guard", "guard"])
def test_claims_script_runs_its_top_level_once(tmp_path, template):
    p, runs = _run(tmp_path, template, CLAIMS_CALL, "runs.jsonl")
    assert p.returncode == 0, p.stderr[-2000:]
    assert len(runs) == 1, f"the top level ran {len(runs)} times: {runs}"
    assert "Traceback" not in p.stderr, p.stderr[-2000:]


def test_the_script_is_hidden_from_spawn_and_restored():
    """While a local cluster lives, spawn's preparation data names no main file or module;
    afterwards __main__ is as it was."""
    import multiprocessing.spawn as spawn

    from nwmr_cosim.montecarlo.cluster import script_kept_from_workers
    main = sys.modules["__main__"]
    before = {k: main.__dict__.get(k, "absent") for k in ("__file__", "__spec__")}
    with script_kept_from_workers():
        d = spawn.get_preparation_data("probe")
        assert "init_main_from_path" not in d and "init_main_from_name" not in d
    assert {k: main.__dict__.get(k, "absent") for k in ("__file__", "__spec__")} == before


def test_a_spawned_rerun_of_a_script_is_refused(monkeypatch):
    """In a process that re-runs a script's top level for its parent (a user's own spawn
    without the guard), a local cluster is refused with one line naming the guard."""
    import multiprocessing
    import types

    import nwmr_cosim as nc
    from nwmr_cosim.montecarlo.cluster import script_kept_from_workers
    fake = types.ModuleType("__mp_main__")
    monkeypatch.setitem(sys.modules, "__main__", fake)
    monkeypatch.setattr(multiprocessing, "parent_process", lambda: object())
    with pytest.raises(nc.UserError) as info, script_kept_from_workers("sweep"):
        pass
    msg = str(info.value)
    assert "\n" not in msg and 'if __name__ == "__main__":' in msg, msg
