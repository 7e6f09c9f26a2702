"""Ctrl-C and SIGTERM stop an export within seconds, with one line, no temporary file in
$TMPDIR and no compiler left running (issue 21, item 8).

A real `export-controller` of a very large user controller (its C takes gcc minutes) gets
SIGINT or SIGTERM while CasADi traces it and while gcc compiles it. Before: SIGTERM killed it
silently (exit 143) and left the build folders and gcc's .s file in $TMPDIR with cc1 still
compiling; SIGINT while gcc ran left cc1 running and its temporaries; SIGINT during CasADi's
code generation was lost (the export ran to its end).
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

BIG = '''
import os
import sys
sys.path.insert(0, {examples!r})
from kanayama_torque import KanayamaTorque


class Big(KanayamaTorque):
    """20,000 chained sines: seconds of tracing, minutes of gcc."""
    name = "Big"

    def step(self, t, x, y, phi, v, omega, ref):
        open({flag!r}, "w").close()           # the trace has started (in whatever process)
        o = self.ops
        a, b = super().step(t, x, y, phi, v, omega, ref)
        s = 0.0
        for k in range(20000):
            s = s + 1e-12 * o.sin(x * (k + 1) + s * 1e-3)
        return a + s, b
'''


def _processes_of(marker):
    """Live processes whose command line or environment names marker (the private TMPDIR)."""
    out = []
    for q in os.listdir("/proc"):
        if not q.isdigit():
            continue
        try:
            with open(f"/proc/{q}/cmdline", "rb") as f:
                blob = f.read()
            with open(f"/proc/{q}/environ", "rb") as f:
                blob += f.read()
            with open(f"/proc/{q}/stat") as f:
                state = f.read().rsplit(") ", 1)[1].split()[0]
        except OSError:
            continue
        if marker.encode() in blob and state != "Z":
            with open(f"/proc/{q}/cmdline", "rb") as f:
                out.append((int(q), f.read().replace(b"\0", b" ").decode(errors="replace")))
    return out


def _wait_for(cond, timeout, what):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.05)
    pytest.fail(f"{what} did not happen within {timeout} s")


@pytest.mark.exhaustive
@pytest.mark.slow
@pytest.mark.parametrize("phase", ["trace", "gcc"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_stops_an_export_cleanly(tmp_path, sig, phase):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    flag = tmp_path / "traced"
    user = tmp_path / "big.py"
    user.write_text(BIG.format(examples=str(ROOT / "examples"), flag=str(flag)))
    out = tmp_path / "out"
    # the compiler must really run (an object from the cache would leave no gcc to stop)
    env = {**os.environ, "TMPDIR": str(tmp), "PYTHONPATH": str(ROOT), "NWMR_COSIM_OBJECT_CACHE": "off"}
    p = subprocess.Popen([sys.executable, "-m", "nwmr_cosim.cli", "export-controller",
                          f"{user}:Big", "-o", str(out / "Big.fmu")], env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)     # our own Ctrl-C never reaches it
    try:
        if phase == "trace":
            _wait_for(flag.exists, 120, "the trace")
            time.sleep(0.5)
        else:
            _wait_for(lambda: any("cc1" in c and "sampled_casadi.c" in c
                                  for _, c in _processes_of(str(tmp))), 180,
                      "gcc compiling the generated C")
            time.sleep(0.5)
        assert p.poll() is None, p.communicate()
        t0 = time.monotonic()
        p.send_signal(sig)
        _, err = p.communicate(timeout=30)
        took = time.monotonic() - t0
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
            for pid, _ in _processes_of(str(tmp)):
                os.kill(pid, signal.SIGKILL)
    left = []
    end = time.monotonic() + 2.0       # an orphan gcc would still be there after 2 s
    while time.monotonic() < end:
        left = _processes_of(str(tmp))
        if not left:
            break
        time.sleep(0.1)
    for pid, _ in left:                # never leave them running after the test either
        os.kill(pid, signal.SIGKILL)
    assert p.returncode == 130, (p.returncode, err)
    assert err == "nwmr-cosim: interrupted\n", err
    assert took < 5.0, took
    assert not left, left
    assert os.listdir(tmp) == [], os.listdir(tmp)
    assert not out.exists() or not [f for f in out.iterdir()], list(out.iterdir())
