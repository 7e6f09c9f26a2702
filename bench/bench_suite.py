"""How long a newcomer waits for the suite (issue 27 item 9): the README's test command
(`python -m pytest -q`, -n auto from pyproject.toml) and its fast subset (-m "not slow"), each
timed as a whole (wall, and CPU: user + sys of pytest and every process it waited for) beside
its target (full 300 s, fast 60 s on a quiet 2-core machine), with the share of fixture setup
and the slowest modules and tests (CPU per test phase, bench/suite_profile.py).

    python bench/bench_suite.py                 # the fast subset, then the full suite
    python bench/bench_suite.py --only fast     # or --only full
    python bench/bench_suite.py --top 30        # longer lists

Wall time is what the targets are about; on a shared machine it is only an upper figure (the
load average is printed before and after), CPU time is the part that does not depend on it.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGETS = {"fast": 60.0, "full": 300.0}


def _children_cpu():
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run(which, extra, top, save=None):
    """Run one subset; print its figures (and write its per-phase rows, JSON lines, to
    `save`); return (wall, cpu, passed)."""
    with tempfile.TemporaryDirectory(prefix="nwmr-bench-suite-") as d:
        env = dict(os.environ, SUITE_PROFILE_DIR=d,
                   PYTHONPATH=os.pathsep.join([str(ROOT / "bench"), str(ROOT), os.environ.get("PYTHONPATH", "")]))
        cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "suite_profile",
               *(["-m", "not slow"] if which == "fast" else []), *extra]
        c0, t0 = _children_cpu(), time.monotonic()
        res = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=7200)
        wall, cpu = time.monotonic() - t0, _children_cpu() - c0
        last = (res.stdout.strip().splitlines() or ["(no output)"])[-1]
        rows = [json.loads(line) for f in Path(d).glob("*.jsonl") for line in f.open()]
    if save:
        Path(save).write_text("".join(json.dumps(r) + "\n" for r in rows))
    setup = sum(r["cpu"] for r in rows if r["phase"] != "call")
    in_tests = sum(r["cpu"] for r in rows)
    print(f"{which}: {wall:.0f} s wall (target {TARGETS[which]:.0f} s: ratio "
          f"{wall / TARGETS[which]:.2f}), {cpu:.0f} s CPU; {last}")
    print(f"  CPU in the tests {in_tests:.0f} s, of which fixture setup / teardown {setup:.0f} s "
          f"({100 * setup / max(in_tests, 1e-9):.0f} %); outside them (start, collection) "
          f"{cpu - in_tests:.0f} s")
    by_module, by_test = collections.Counter(), collections.Counter()
    for r in rows:
        by_module[r["id"].split("::", 1)[0]] += r["cpu"]
        by_test[f'{r["phase"]:8s} {r["id"]}'] += r["cpu"]
    print("  slowest modules (CPU s):")
    for m, c in by_module.most_common(top):
        print(f"    {c:7.1f}  {m}")
    print("  slowest test phases (CPU s):")
    for t, c in by_test.most_common(top):
        print(f"    {c:7.1f}  {t}")
    if res.returncode != 0:
        print(res.stdout[-3000:], res.stderr[-2000:], sep="\n")
    return wall, cpu, res.returncode == 0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=sorted(TARGETS))
    ap.add_argument("--top", type=int, default=15)
    ap.add_argument("--save", metavar="PREFIX", help="write each subset's rows to PREFIX-<subset>.jsonl")
    ap.add_argument("pytest_args", nargs="*", help="more pytest arguments (after --)")
    a = ap.parse_args(argv)
    print(time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "bench/bench_suite.py,", os.cpu_count(), "cores")
    print("load average before:", " ".join(f"{x:.2f}" for x in os.getloadavg()))
    ok = True
    for which in ([a.only] if a.only else ["fast", "full"]):
        ok &= run(which, a.pytest_args, a.top, a.save and f"{a.save}-{which}.jsonl")[2]
    print("load average after:", " ".join(f"{x:.2f}" for x in os.getloadavg()))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
