"""Bad command-line and scenario-file input through `nwmr-cosim` (issue 12): one line,
exit 2, never a hang."""

import json
import os
import subprocess
import sys
import textwrap

import pytest

from nwmr_cosim.cli import main

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _one_line(capsys, argv, *needles):
    rc = main(argv)                                 # argparse's exit is returned as the code
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.startswith("nwmr-cosim: error:") and err.count("\n") == 1, err
    for n in needles:
        assert n in err, err


def test_bad_options_are_one_line(capsys, tmp_path):
    out = str(tmp_path / "o")
    _one_line(capsys, ["paper", "--duration", "abc", "-o", out], "argument --duration", "'abc' is not a number")
    _one_line(capsys, ["paper", "--duration", "nan", "-o", out], "nan is out of range; allowed: (0, 3600] s")
    _one_line(capsys, ["run", "offset", "--duration", "inf", "-o", out], "inf is out of range")
    _one_line(capsys, ["paper", "--bogus"], "unrecognized arguments: --bogus", "--help")
    _one_line(capsys, ["paper", "--fmi-version", "4"], "invalid choice")
    _one_line(capsys, [], "required")
    assert main(["--help"]) == 0 and "build-fmu" in capsys.readouterr().out
    assert not os.path.exists(out)


def test_paper_duration_not_a_whole_number_of_steps_is_refused(capsys, tmp_path):
    rc = main(["paper", "--no-plots", "--duration", "1.234", "-o", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1, err
    assert "--duration = 1.234 is out of range; allowed: a whole multiple of step = 0.01 s" in err
    assert not (tmp_path / "o").exists()                    # refused before any run


@pytest.mark.slow
def test_a_fifo_as_scenario_file_does_not_block(tmp_path):
    fifo = tmp_path / "s.toml"
    os.mkfifo(fifo)
    env = {**os.environ, "PYTHONPATH": ROOT}
    p = subprocess.run([sys.executable, "-m", "nwmr_cosim.cli", "run", str(fifo), "-o",
                        str(tmp_path / "o")], capture_output=True, text=True, timeout=120, env=env)
    assert p.returncode == 2, p.stderr
    assert p.stderr.count("\n") == 1 and "is a FIFO (named pipe); allowed: a regular file" in p.stderr


def test_a_scenario_file_with_a_bom_runs(capsys, tmp_path):
    sc = tmp_path / "bom.toml"
    sc.write_bytes(b'\xef\xbb\xbfname = "bom"\nduration = 0.05\ncontrollers = ["CKC"]\n')
    rc = main(["run", str(sc), "--no-plots", "-o", str(tmp_path / "o")])
    assert rc == 0, capsys.readouterr().err
    assert (tmp_path / "o" / "bom_CKC.csv").exists()


_LEAVE = """
import atexit, sys, threading
sys.argv[0] = "nwmr-cosim"                     # the command itself, as its console script
from nwmr_cosim import cli
atexit.register(lambda: print("exit handler ran", flush=True))
print("buffered before the command", end="")   # in stdout's buffer, not yet written
go = threading.Event()
if sys.argv[1] == "thread":                     # runs until main has come back
    threading.Thread(target=go.wait, args=(60,)).start()
rc = cli.main(["paper", "--duration", "-1"])
print("back from main")                         # only when main could not end the process
go.set()
sys.exit(rc)
"""


@pytest.mark.parametrize("case", ["alone", "thread"])
def test_the_command_ends_with_its_code_its_output_and_its_exit_handlers(case):
    """cli.main as the command ends the process itself (cli._leave, no interpreter teardown):
    its exit code, everything written to the streams, the atexit handlers run; with another
    thread still running it returns, and the interpreter's exit waits for that thread."""
    p = subprocess.run([sys.executable, "-c", _LEAVE, case], capture_output=True, text=True,
                       timeout=120, env={**os.environ, "PYTHONPATH": ROOT})
    assert p.returncode == 2, p.stderr
    assert p.stdout.startswith("buffered before the command")
    assert p.stdout.rstrip().endswith("exit handler ran")
    assert ("back from main" in p.stdout) == (case == "thread")
    assert "--duration" in p.stderr and "Traceback" not in p.stderr


_SPAWNED = """
import multiprocessing as mp, gc, signal, sys
from nwmr_cosim.cli import main                 # what the console script runs at its top


def probe(q):
    q.put((gc.isenabled(), signal.getsignal(signal.SIGINT) == signal.SIG_IGN))


if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # as a LocalCluster's start (workers inherit it)
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=probe, args=(q,))
    p.start()
    print(q.get(timeout=60))
    p.join(60)
"""


def test_a_spawned_child_of_the_command_keeps_the_collector_and_its_signals(tmp_path):
    """multiprocessing's spawn (dask's local workers of sweep and claims) runs the console
    script `nwmr-cosim` again as __mp_main__ with the command's argv: that child is not the
    command, so cli's start-up must not turn its cyclic collector off (the child never calls
    _lib, which turns it on again: thousands of runs with no cycle collected) nor replace the
    SIGINT disposition it inherited (a worker ignores ^C; the command stops it)."""
    script = tmp_path / "nwmr-cosim"
    script.write_text(_SPAWNED)
    p = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                       timeout=120, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "(True, True)", p.stdout


def test_the_command_loads_its_modules_without_the_cyclic_collector_then_runs_with_it(tmp_path):
    """`nwmr-cosim CMD`: no collector pass while the command's modules load (numpy, fmpy, the
    project's: ~13 ms of passes at every start), the collector on again once they are in."""
    code = textwrap.dedent("""
        import atexit, gc, json, runpy, sys
        passes = []
        gc.callbacks.append(lambda phase, info: phase == "start" and passes.append(
            "numpy" in sys.modules and "nwmr_cosim.paper.study" not in sys.modules))
        atexit.register(lambda: print(json.dumps([passes.count(True), gc.isenabled()])))
        sys.argv = ["nwmr-cosim", "paper", "--fmu", sys.argv[1], "-o", sys.argv[2]]
        runpy.run_module("nwmr_cosim.cli", run_name="__main__")
    """)
    p = subprocess.run([sys.executable, "-c", code, str(tmp_path / "none.fmu"),
                        str(tmp_path / "out")], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.returncode == 2 and "none.fmu" in p.stderr, p.stderr       # refused after the load
    assert json.loads(p.stdout.strip().splitlines()[-1]) == [0, True]
