"""Which backend gives the first result of a fresh install sooner (issue 29, item 5): the wall
time of `nwmr-cosim run offset` and of `nwmr-cosim paper` in a new process with an empty cache
($NWMR_COSIM_CACHE: the plant FMU, the trampoline, the native FMUs are all built on that first
call), then again with the cache warm, for --backend python and native, alternating.

    python bench/bench_first_run.py [--repeat 2] [--no-paper]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def once(cmd, backend, cache, out):
    env = dict(os.environ, NWMR_COSIM_CACHE=str(cache), PYTHONPATH=str(ROOT))
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "nwmr_cosim.cli", *cmd, "-o", str(out), "--backend", backend],
                   env=env, check=True, capture_output=True, timeout=900)
    return time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--no-paper", dest="paper", action="store_false")
    a = ap.parse_args(argv)
    print(time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "bench/bench_first_run.py")
    print("load average before:", " ".join(f"{x:.2f}" for x in os.getloadavg()))
    cmds = [("run", ["run", "offset"])] + ([("paper", ["paper"])] if a.paper else [])
    for name, cmd in cmds:
        best = {}
        for _ in range(a.repeat):
            for backend in ("python", "native"):
                with tempfile.TemporaryDirectory() as d:
                    cache = Path(d) / "cache"
                    cold = once(cmd, backend, cache, Path(d) / "o1")
                    warm = once(cmd, backend, cache, Path(d) / "o2")
                b = best.setdefault(backend, [cold, warm])
                b[0], b[1] = min(b[0], cold), min(b[1], warm)
        for backend, (cold, warm) in best.items():
            print(f"{name} --backend {backend:6s}: empty cache {cold:6.1f} s, warm cache {warm:5.1f} s "
                  f"(best of {a.repeat})")
        faster = min(best, key=lambda k: best[k][0])
        print(f"{name}: the first run of a fresh install is faster with --backend {faster}")
    print("load average after:", " ".join(f"{x:.2f}" for x in os.getloadavg()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
