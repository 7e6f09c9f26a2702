"""What ``help(nc)`` costs (issue 27, item 7): the CPU time (user + sys of the child, from
``resource.getrusage``) of ``python -c "import nwmr_cosim as nc; help(nc)"`` in a fresh
interpreter, against the same with python-control imported first, which is what the door cost
while ``nc.AnalysisResult`` and the analysis functions' modules imported python-control (and
with it matplotlib and scipy). Alternating, median of each; ``python -c pass`` is the floor.

    python bench/bench_help.py [--repeat 7] [--before DIR]

``--before DIR`` also times a checkout of another version (its repository root) the same way,
e.g. the commit before the change.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HELP = "import io, contextlib\nimport nwmr_cosim as nc\nwith contextlib.redirect_stdout(io.StringIO()):\n    help(nc)\n"


def cpu(code, root):
    """CPU seconds (user + sys) of one child running `code` with `root` first on sys.path."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    # cwd = root: `-c` puts the working directory first on sys.path
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, timeout=300, cwd=root,
                   env=dict(os.environ, PYTHONPATH=str(root), PAGER="cat"))
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--before", type=Path, default=None, help="another checkout's root")
    a = ap.parse_args(argv)
    print(time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "bench/bench_help.py")
    print("load average before:", " ".join(f"{x:.2f}" for x in os.getloadavg()))
    cases = {"python -c pass": ("pass", ROOT),
             "help(nc)": (HELP, ROOT),
             "import control; help(nc)": ("import control\n" + HELP, ROOT)}
    if a.before is not None:
        cases[f"help(nc) of {a.before}"] = (HELP, a.before.resolve())
    times = {k: [] for k in cases}
    for _ in range(a.repeat):
        for k, (code, root) in cases.items():      # alternating: one of each per round
            times[k].append(cpu(code, root))
    med = {k: statistics.median(v) for k, v in times.items()}
    for k, m in med.items():
        print(f"{k:>40}: {m:6.3f} s CPU (median of {a.repeat}; min {min(times[k]):.3f})")
    print(f"ratio help(nc) / (import control; help(nc)): {med['help(nc)'] / med['import control; help(nc)']:.3f}")
    if a.before is not None:
        k = f"help(nc) of {a.before}"
        print(f"ratio help(nc) / before: {med['help(nc)'] / med[k]:.3f}")


if __name__ == "__main__":
    main()
