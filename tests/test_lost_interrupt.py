"""Issue 21 item 9: a Ctrl-C is never lost. Two windows lost it:

- during the dask LocalCluster start this process ignored SIGINT (so that the workers inherit
  SIG_IGN): a Ctrl-C then was discarded and the sweep ran all its samples, exit 0;
- a KeyboardInterrupt raised inside a ``__del__`` (a dask Future's runs in the main thread after
  every result) is dropped by Python ("Exception ignored in ..."), and the sweep went on.
"""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from nwmr_cosim.core.signals import raise_if_interrupted, sigterm_as_interrupt
from nwmr_cosim.montecarlo.cluster import completed
from sweep_configs import sweep_toml

ROOT = Path(__file__).resolve().parents[1]

CONFIG = sweep_toml(samples=40, seed=5)

# The sweep CLI with the LocalCluster start paused (the flag file written, then 2 s) so that
# Ctrl-C lands inside it.
DRIVER = r"""
import os, sys, time
from pathlib import Path
import dask.distributed as dd
real = dd.LocalCluster
def slow(*a, **k):
    Path(os.environ["T_FLAG"]).write_text("")
    time.sleep(2.0)
    return real(*a, **k)
dd.LocalCluster = slow
from nwmr_cosim.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.slow
def test_ctrl_c_during_the_cluster_start_stops_the_sweep(tmp_path):
    cfg = tmp_path / "s.toml"
    cfg.write_text(CONFIG)
    out = tmp_path / "o"
    env = dict(os.environ, T_FLAG=str(tmp_path / "flag"),
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, "-c", DRIVER, "sweep", str(cfg), "-o", str(out),
                             "--workers", "1"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        t0 = time.monotonic()
        while not (tmp_path / "flag").exists():
            assert proc.poll() is None, proc.communicate()[1][-2000:]
            assert time.monotonic() - t0 < 120
            time.sleep(0.02)
        time.sleep(0.3)
        os.killpg(proc.pid, signal.SIGINT)        # Ctrl-C: the terminal's whole group
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    assert proc.returncode == 130, err[-2000:]
    assert err.strip().splitlines()[-1] == "nwmr-cosim: interrupted"
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err[-2000:]
    rows = (out / "results.csv").read_text().splitlines()[1:] if (out / "results.csv").exists() else []
    assert len(rows) < 80                          # not every sample run after the Ctrl-C


class _Swallowed:
    """Its __del__ receives a Ctrl-C: the KeyboardInterrupt raised there is dropped."""

    def __del__(self):
        signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)
        t = time.monotonic()
        while time.monotonic() - t < 0.2:          # the handler runs here, inside __del__
            pass


class _AsCompleted:
    """as_completed stand-in: one item per batch; a finalizer runs at each."""

    def __init__(self, n):
        self.items = list(range(n))

    def is_empty(self):
        return not self.items

    def next_batch(self, block=False):
        _Swallowed()
        return [self.items.pop(0)]


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")   # the dropped one
def test_a_ctrl_c_a_finalizer_swallowed_still_stops_the_wait_loop():
    got = []
    with pytest.raises(KeyboardInterrupt), sigterm_as_interrupt():
        for x in completed(None, _AsCompleted(5), 1.0):
            got.append(x)  # noqa: PERF402 - the items seen before the interrupt
    assert len(got) < 5
    # the record ends with the command: a later command is not interrupted by it
    with sigterm_as_interrupt():
        raise_if_interrupted()
