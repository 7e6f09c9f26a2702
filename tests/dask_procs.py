"""A dask scheduler and workers as real subprocesses on 127.0.0.1, for the tests of external
clusters (worker provenance, TLS). Every wait is bounded and every process is stopped (its
whole process group) by `Procs.close`.

    with Procs(tmp_path) as procs:
        addr = procs.scheduler()
        procs.worker(addr, name="w1")
        procs.wait_workers(addr, 1)
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import nwmr_cosim

ROOT = Path(nwmr_cosim.__file__).resolve().parents[1]   # the checkout under test


def env_with(pythonpath=ROOT, **extra):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(pythonpath)
    env.update({k: str(v) for k, v in extra.items()})
    return env


class Procs:
    """The subprocesses of one test; each in its own session, so a stop reaches its children
    (the nanny's worker process)."""

    def __init__(self, tmp):
        self.tmp = Path(tmp)
        self.procs = []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def start(self, name, argv, env=None):
        out = open(self.tmp / f"{name}.log", "w")
        p = subprocess.Popen([sys.executable, *argv], stdout=out, stderr=subprocess.STDOUT,
                             env=env or env_with(), start_new_session=True, cwd=self.tmp)
        p.log_path, p.name = self.tmp / f"{name}.log", name
        out.close()
        self.procs.append(p)
        return p

    def log(self, p):
        return Path(p.log_path).read_text(errors="replace")

    def scheduler(self, *extra, protocol="tcp", env=None, timeout=60):
        """Start `dask scheduler` on 127.0.0.1 (a free port); return its address."""
        f = self.tmp / f"scheduler-{len(self.procs)}.json"
        p = self.start(f"scheduler-{len(self.procs)}",
                       ["-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port",
                        "0", "--no-dashboard", "--dashboard-address", "127.0.0.1:0",
                        "--protocol", protocol, "--scheduler-file", str(f),
                        *extra], env=env)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if p.poll() is not None:
                raise RuntimeError(f"the scheduler exited: {self.log(p)[-2000:]}")
            try:
                return json.loads(f.read_text())["address"]
            except (OSError, ValueError, KeyError):
                time.sleep(0.1)
        raise RuntimeError(f"no scheduler file within {timeout} s: {self.log(p)[-2000:]}")

    def worker(self, address, *extra, name="w", env=None):
        return self.start(f"worker-{name}", ["-m", "distributed.cli.dask_worker", address,
                                             "--nthreads", "1", "--nworkers", "1", "--host",
                                             "127.0.0.1", "--no-dashboard", "--dashboard-address",
                                             "127.0.0.1:0", "--name", name,
                                             "--death-timeout", "60", *extra], env=env)

    def wait_workers(self, address, n, timeout=90, security=None):
        """{name: address} of the scheduler's workers once there are n (bounded)."""
        from dask.distributed import Client
        with Client(address, timeout="20s", security=security) as c:
            c.wait_for_workers(n, timeout=timeout)
            return {w["name"]: a for a, w in c.scheduler_info(n_workers=-1)["workers"].items()}

    def stop(self, p):
        try:
            os.killpg(p.pid, signal.SIGTERM)
        except ProcessLookupError:
            return
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait(timeout=10)
        try:                        # the nanny's child shares the group: none may outlive it
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass

    def close(self):
        for p in reversed(self.procs):
            self.stop(p)
        self.procs = []
